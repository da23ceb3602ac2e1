"""The allocation gives bit-identical results to the code before its speed-up (issue 14).

A seeded sequence of allocate() calls (qp and rule; oversteer, understeer, neutral; with
and without hub forces; lateral and longitudinal demands; zero demands; resets) is run
and every field of every result is hashed, in chunks. The digests were recorded from the
allocation as it was before the speed-up (commit 50355d8) with `python
tests/test_allocation_sequence.py --record`; a mismatch names the first chunk that
differs. The allocation is a pure function of its call sequence, so any change of a bit
in a pressure shows here, before it shows in a golden run. (Since issue 16 it runs with the
tyre-utilisation weights off: with them on, the weights are meant to differ.)
"""
from __future__ import annotations

import hashlib
import json
import math
import struct
import sys
from pathlib import Path

import numpy as np
import pytest

from rcp_gateway.algorithms import AllocationConfig, ControlAllocator, ControllerVehicleParams
from rcp_gateway.wire.codec import SteerState

DIGESTS = Path(__file__).parent / "data" / "allocation_sequence.json"
# The calibration the digests were recorded with: the default vehicle at commit 50355d8, which
# is now the rigid-steer variant (issue 12 made the K&C car the default).
RECORDED_VEHICLE = Path(__file__).resolve().parents[1] / "sim_plant" / "vehicles" / "suv_thesis_rigid.toml"
CALLS = 3000
CHUNK = 250


def _calls(seed: int):
    rng = np.random.default_rng(seed)
    dt = 0.005
    for k in range(CALLS):
        t = k * dt
        phase = (k // 400) % 5
        mz = 7000.0 * math.sin(2 * math.pi * 0.7 * t) + float(rng.normal(0, 500.0))
        if phase == 4 or k % 97 < 6:
            mz = 0.0                                  # no demand: the allocator releases
        steer = 0.08 * math.sin(2 * math.pi * 0.5 * t) + float(rng.normal(0, 0.002))
        st = (SteerState.OVERSTEER, SteerState.UNDERSTEER, SteerState.NEUTRAL)[int(rng.integers(3))]
        err = 0.25 * math.sin(2 * math.pi * 0.7 * t + 0.5)
        fz = fy = None
        if phase in (1, 2, 3):
            fz = tuple(float(x) for x in rng.normal(4500.0, 1500.0, 4))     # wheel lift: < 0 possible
            fy = tuple(float(x) for x in rng.normal(1500.0, 2500.0, 4)) if phase != 3 else None
        fx_dem = float(rng.normal(0.0, 2000.0)) if phase == 2 and k % 3 == 0 else None
        fy_dem = float(rng.normal(0.0, 2000.0)) if phase == 2 and k % 5 == 0 else None
        yield k, mz, steer, dt * (0.5 + float(rng.random())), st, err, fz, fy, fx_dem, fy_dem


def _pack(res) -> bytes:
    floats = (*res.pressure_bar, res.yaw_moment, res.longitudinal_force, *res.lower_bar, *res.upper_bar)
    return struct.pack(f"<{len(floats)}d", *floats) + res.status.encode() + struct.pack("<q", res.iterations)


def digests(method: str, seed: int) -> list[str]:
    # utilisation_weight 0: the weights as they were recorded (one brake weight for all four
    # wheels); the tyre-utilisation term (issue 16) is the one change on purpose since, tested
    # in test_algorithms_allocation.py. The rates are the rigid car's [hcu], 300 / 600 bar/s,
    # the constants the digests were recorded with.
    alloc = ControlAllocator(ControllerVehicleParams.from_toml(RECORDED_VEHICLE),
                             AllocationConfig(method=method, utilisation_weight=0.0))
    last = (0.0,) * 4
    out, h = [], hashlib.sha256()
    for k, mz, steer, dt, st, err, fz, fy, fx_dem, fy_dem in _calls(seed):
        if k % 701 == 700:
            alloc.reset()                              # a reset starts the solver cold
            last = (0.0,) * 4
        res = alloc.allocate(mz, steer, last, dt, st, yaw_rate_error=err, normal_force=fz,
                             lateral_force=fy, longitudinal_demand=fx_dem, lateral_demand=fy_dem)
        h.update(_pack(res))
        last = res.pressure_bar
        if k % CHUNK == CHUNK - 1:
            out.append(h.hexdigest()[:16])
            h = hashlib.sha256()
    return out


CASES = [("qp", 0), ("qp", 1), ("rule", 0)]


@pytest.mark.parametrize("method,seed", CASES)
def test_allocation_is_bit_identical_to_the_recorded_sequence(method, seed):
    recorded = json.loads(DIGESTS.read_text())[f"{method}:{seed}"]
    now = digests(method, seed)
    first = next((i for i, (a, b) in enumerate(zip(recorded, now)) if a != b), None)
    assert first is None, f"{method} seed {seed}: results differ from call {first * CHUNK} on"
    assert len(now) == len(recorded) == CALLS // CHUNK


def test_the_sequence_exercises_every_path():
    # the digests would prove little if the sequence never reached a branch
    alloc = ControlAllocator(ControllerVehicleParams.from_toml(RECORDED_VEHICLE))
    statuses, last = set(), (0.0,) * 4
    for k, mz, steer, dt, st, err, fz, fy, fx_dem, fy_dem in _calls(0):
        res = alloc.allocate(mz, steer, last, dt, st, yaw_rate_error=err, normal_force=fz,
                             lateral_force=fy, longitudinal_demand=fx_dem, lateral_demand=fy_dem)
        statuses.add(res.status)
        last = res.pressure_bar
    assert {"solved", "fixed"} <= statuses


if __name__ == "__main__":
    if "--record" in sys.argv:
        DIGESTS.parent.mkdir(exist_ok=True)
        DIGESTS.write_text(json.dumps({f"{m}:{s}": digests(m, s) for m, s in CASES}, indent=1) + "\n")
        print(f"wrote {DIGESTS}")
