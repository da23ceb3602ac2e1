"""The long fuzz run (not in CI): random and mutated frames through the codec and the gateway.

    python bench/bench_fuzz.py [--frames 1000000] [--gateway-frames 1000000] [--seed 0] [--json FILE]

1. decode: `--frames` frames from `rcp_gateway.wire.fuzz.FrameOracle.any_frame` (random IDs
   11/29 bit, classic and FD lengths, remote and error frames, bit flips and extreme values
   of valid frames of every DBC frame) into `Codec.decode`; every verdict against the
   independent oracle.
2. gateway: `--gateway-frames` such frames on a python-can virtual bus, mixed into steady
   sensor frames of a car in a turn (a new scenario, algorithm and garbage rate every 200
   cycles; some scenarios are oversteer, so the ESC brakes), through `Gateway.cycle` at
   200 Hz simulated time. Every cycle: no exception, pressures finite and within
   [0, max_pressure_bar], control mode 0/1, zero pressure and passive whenever an input the
   active controller needs is faulty, the status frame's implausible bit as the inputs say.
   At the end: rejected by reason == the oracle's count of bad frames fed.

Prints counts by outcome and reason, frames/s, the largest commanded pressure and the
violations (must all be 0; exit status 1 otherwise).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import random
import sys
import time
from collections import Counter

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import can  # noqa: E402

from rcp_gateway.algorithms.interface import fields_concerned  # noqa: E402
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams  # noqa: E402
from rcp_gateway.runtime.clock import SimulatedClock  # noqa: E402
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig  # noqa: E402
from rcp_gateway.wire.codec import WHEELS, Codec, ControlMode, FrameError  # noqa: E402
from rcp_gateway.wire.fuzz import FrameOracle, Scenario  # noqa: E402
from rcp_gateway.wire.own_frames import gateway_output_ids  # noqa: E402

OWN_IDS = gateway_output_ids()   # every frame the DBC's gateway node sends (wire.own_frames)
ALGORITHMS = ("yaw-rate", "lateral-force", "none")


def fuzz_decode(n: int, rng: random.Random, oracle: FrameOracle) -> dict:
    codec = Codec()
    mismatches = 0
    examples = []
    t0 = time.perf_counter()
    for _ in range(n):
        msg = oracle.any_frame(rng)
        want = oracle.reason(msg)
        try:
            codec.decode(msg)
            got = None
        except FrameError as err:
            got = err.reason
        if got != want:
            mismatches += 1
            if len(examples) < 5:
                examples.append(f"{msg}: codec {got}, oracle {want}")
    wall = time.perf_counter() - t0
    return {"frames": n, "wall_s": wall, "frames_per_s": n / wall,
            "decoded_by_frame": dict(codec.stats.decoded), "rejected_by_reason": dict(codec.stats.rejected),
            "decoded": sum(codec.stats.decoded.values()), "rejected": codec.stats.rejected_total,
            "oracle_mismatches": mismatches, "mismatch_examples": examples}


def fuzz_gateway(n: int, rng: random.Random, oracle: FrameOracle) -> dict:
    vehicle = ControllerVehicleParams.from_toml()
    listen = Codec()
    expected = Counter()
    violations = Counter()
    totals = Counter()
    faults = Counter()
    max_p = 0.0
    fed = own = 0
    rejected_by_reason = Counter()
    t0 = time.perf_counter()
    segment = 0
    while fed < n:
        # one segment: a fresh gateway, scenario, algorithm and garbage rate
        algorithm = ALGORITHMS[segment % 3]
        scenario = Scenario(speed=rng.uniform(0.0, 45.0), steering_deg=rng.uniform(-300.0, 300.0),
                            yaw_rate_dps=rng.choice((rng.uniform(-80.0, 80.0), 40.0, -40.0)), mass=vehicle.mass)
        garbage_rate = rng.choice((0.05, 0.3, 1.0, 4.0, 10.0, 20.0))   # low rates: the ESC gets to brake
        channel = f"bench-fuzz-{os.getpid()}-{segment}"
        segment += 1
        gw_bus = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        tx = can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
        gw = Gateway(gw_bus, Codec(), GatewayConfig(algorithm=algorithm, record_history=False),
                     SimulatedClock(1e-3), vehicle=vehicle)
        seg_expected = Counter()
        seg_sent = seg_own = 0
        try:
            for k in range(200):
                now = 0.005 * (k + 1)
                garbage = [oracle.any_frame(rng) for _ in range(min(60, int(rng.expovariate(1.0 / garbage_rate))))]
                for msg in scenario.frames(k, now) + garbage:
                    tx.send(msg)
                    seg_sent += 1
                for msg in garbage:
                    fed += 1
                    if (msg.arbitration_id in OWN_IDS and not msg.is_extended_id
                            and not msg.is_error_frame and not msg.is_remote_frame):
                        seg_own += 1
                    elif (reason := oracle.reason(msg)) is not None:
                        seg_expected[reason] += 1
                try:
                    cmd = gw.cycle(now)
                    inputs = gw.snapshot.inputs(now)
                except Exception as err:  # noqa: BLE001 - counted, it is what we look for
                    violations[f"exception:{type(err).__name__}"] += 1
                    continue
                totals["cycles"] += 1
                p = cmd.target_pressure_bar
                if not all(math.isfinite(x) and 0.0 <= x <= vehicle.max_pressure_bar for x in p):
                    violations["pressure_outside_limits"] += 1
                if cmd.control_mode not in (ControlMode.PASSIVE, ControlMode.PRESSURE_CONTROL):
                    violations["control_mode"] += 1
                needed = {f for f in inputs.faults if fields_concerned(f) & gw.controller.required_inputs}
                if (needed or cmd.fault) and (any(p) or cmd.control_mode != ControlMode.PASSIVE):
                    violations["pressure_with_faulty_input"] += 1
                if any(x > 0 for x in p):
                    totals["cycles_braking"] += 1
                if cmd.fault:
                    faults[cmd.fault.split(":")[0]] += 1
                max_p = max(max_p, *p)
                while (msg := tx.recv(timeout=0.0)) is not None:
                    if msg.arbitration_id == 0x3B0:
                        bit = listen.decode(msg).values["fault_implausible"]
                        if bit != int(any(f.endswith("_implausible") for f in inputs.faults)):
                            violations["status_implausible_bit"] += 1
                    elif msg.arbitration_id == 0x3A0:
                        v = listen.decode(msg).values
                        if any(v[f"target_pressure_{w}_bar"] > vehicle.max_pressure_bar + 0.05 for w in WHEELS):
                            violations["wire_pressure_outside_limits"] += 1
        finally:
            gw_bus.shutdown()
            tx.shutdown()
        c = gw.counters
        if c.frames_received != seg_sent:
            violations["frames_not_received"] += seg_sent - c.frames_received
        if c.frames_foreign_command != seg_own:
            violations["foreign_command_count"] += 1
        if gw.codec.stats.rejected != seg_expected or c.frames_rejected != sum(seg_expected.values()):
            violations["rejected_count_mismatch"] += 1
        violations["controller_exceptions"] += c.controller_exceptions
        expected += seg_expected
        own += seg_own
        rejected_by_reason += gw.codec.stats.rejected
    wall = time.perf_counter() - t0
    violations = +violations   # drop zero counts
    return {"fuzz_frames": fed, "segments": segment, "cycles": totals["cycles"],
            "cycles_braking": totals["cycles_braking"], "wall_s": wall, "fuzz_frames_per_s": fed / wall,
            "cycles_per_s": totals["cycles"] / wall, "own_id_frames": own,
            "rejected_by_reason": dict(rejected_by_reason), "expected_by_reason": dict(expected),
            "accepted_fuzz_frames": fed - own - sum(expected.values()),
            "fault_cycles": dict(faults.most_common()), "max_commanded_pressure_bar": max_p,
            "max_pressure_limit_bar": vehicle.max_pressure_bar, "violations": dict(violations)}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=1_000_000, help="frames into Codec.decode (default %(default)s)")
    ap.add_argument("--gateway-frames", type=int, default=1_000_000,
                    help="fuzz frames through Gateway.cycle (default %(default)s)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", help="write the figures as JSON")
    args = ap.parse_args(argv)
    rng = random.Random(args.seed)
    oracle = FrameOracle(Codec())
    dec = fuzz_decode(args.frames, rng, oracle)
    print(f"decode: {dec['frames']} frames in {dec['wall_s']:.1f} s = {dec['frames_per_s']:.0f} frames/s; "
          f"decoded {dec['decoded']}, rejected {dec['rejected']}, oracle mismatches {dec['oracle_mismatches']}")
    print("  rejected by reason: " + ", ".join(f"{k} {v}" for k, v in sorted(dec["rejected_by_reason"].items())))
    print("  decoded by frame:   " + ", ".join(f"{k} {v}" for k, v in sorted(dec["decoded_by_frame"].items())))
    for e in dec["mismatch_examples"]:
        print("  MISMATCH " + e)
    gw = fuzz_gateway(args.gateway_frames, rng, oracle)
    print(f"gateway: {gw['fuzz_frames']} fuzz frames in {gw['cycles']} cycles ({gw['segments']} scenarios), "
          f"{gw['wall_s']:.1f} s = {gw['fuzz_frames_per_s']:.0f} fuzz frames/s, {gw['cycles_per_s']:.0f} cycles/s")
    print("  rejected by reason: " + ", ".join(f"{k} {v}" for k, v in sorted(gw["rejected_by_reason"].items()))
          + f"; accepted {gw['accepted_fuzz_frames']}; own-ID frames (foreign sender) {gw['own_id_frames']}")
    print(f"  cycles braking {gw['cycles_braking']}; max commanded pressure {gw['max_commanded_pressure_bar']:.1f} bar "
          f"(limit {gw['max_pressure_limit_bar']:.0f})")
    print("  passive cycles by fault: " + ", ".join(f"{k} {v}" for k, v in gw["fault_cycles"].items()))
    print(f"  violations: {gw['violations'] or 'none'}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"decode": dec, "gateway": gw, "seed": args.seed}, f, indent=1)
    return 1 if dec["oracle_mismatches"] or gw["violations"] else 0


if __name__ == "__main__":
    sys.exit(main())
