"""allocate()'s compiled path (rcp_gateway/algorithms/_allocation_kernel.py) against the general
code it stands in for (ControlAllocator._allocate_general, the code before it): the same results
to the last bit (every float packed as its bytes, every field's repr, so the types too), the
same errors, for seeded call sequences over every branch, and for the odd inputs the fast path
hands to the general code. Also the result built through its __dict__ against the constructor's,
and numba's float semantics (NaN, -0.0, overflow, min/max as comparisons) in the bounds against
the Python code on 10^5 random cases."""
from __future__ import annotations

import math
import pickle
import struct
from dataclasses import FrozenInstanceError, replace
from pathlib import Path

import numpy as np
import pytest

from rcp_gateway.algorithms import AllocationConfig, ControlAllocator, ControllerVehicleParams
from rcp_gateway.algorithms import allocation as A
from rcp_gateway.algorithms import _allocation_kernel as K
from rcp_gateway.wire.codec import SteerState

VEHICLES = Path(__file__).resolve().parents[1] / "sim_plant" / "vehicles"
STATES = (SteerState.OVERSTEER, SteerState.UNDERSTEER, SteerState.NEUTRAL)

pytestmark = pytest.mark.skipif(K.numba is None, reason="numba not installed: the general code only")


def _bits(res) -> bytes:
    floats = (*res.pressure_bar, res.yaw_moment, res.longitudinal_force, *res.lower_bar, *res.upper_bar)
    return struct.pack(f"<{len(floats)}d", *floats) + repr(res.__dict__).encode()


def _pair(vehicle, cfg):
    fast, general = ControlAllocator(vehicle, cfg), ControlAllocator(vehicle, cfg)
    assert fast._fast is not None
    general._fast = None                     # the reference: the general code only
    return fast, general


def _calls(seed, n, extreme=False):
    rng = np.random.default_rng(seed)
    dt = 0.005
    for k in range(n):
        t = k * dt
        mz = 8000.0 * math.sin(2 * math.pi * 0.7 * t) + float(rng.normal(0, 800.0))
        if k % 41 < 3:
            mz = 0.0 if k % 2 else -0.0
        steer = 0.1 * math.sin(2 * math.pi * 0.5 * t) + float(rng.normal(0, 0.003))
        if k % 53 < 4:
            steer = (0.0, -0.0, -0.0, 0.0)[k % 53] if k % 2 else (-0.0, 0.0, 0.0, -0.0)[k % 53]
        st = STATES[int(rng.integers(3))]
        err = 0.3 * math.sin(2 * math.pi * 0.7 * t + 0.5)
        kind = int(rng.integers(4))
        fz = fy = None
        if kind >= 1:
            fz = tuple(float(x) for x in rng.normal(4500.0, 2000.0, 4))        # < 0: a lifted wheel
            if k % 7 == 0:
                fz = (0.0, -0.0, fz[2], 1e-300)
            if extreme and k % 5 == 0:
                fz = (1e200, fz[1], -1e200, 1e155)                           # grip^2 overflows
            if kind >= 2:
                fy = tuple(float(x) for x in rng.normal(1500.0, 3000.0, 4))
                if extreme and k % 5 == 0:
                    fy = (1e200, -1e200, 0.0, -0.0)
        fxd = float(rng.normal(0.0, 2000.0)) if k % 3 == 0 else None
        fyd = float(rng.normal(0.0, 2000.0)) if k % 4 == 0 else None
        ddt = dt * (0.5 + float(rng.random()))
        yield k, mz, steer, ddt, st, err, fz, fy, fxd, fyd


def _run(alloc, vehicle, seq, hit_every):
    """allocate() over seq, its own last command fed back; effectiveness()'s cache as it
    evolves (every hit_every-th call a controller's effectiveness() first, as a step does)."""
    A._last_effectiveness = None
    last, out = (0.0,) * 4, []
    for k, mz, steer, dt, st, err, fz, fy, fxd, fyd in seq:
        if k % 500 == 499:
            alloc.reset()
            last = (0.0,) * 4
        if hit_every and k % hit_every == 0:
            A.effectiveness(vehicle, steer)
        r = alloc.allocate(mz, steer, last, dt, st, yaw_rate_error=err, normal_force=fz, lateral_force=fy,
                           longitudinal_demand=fxd, lateral_demand=fyd)
        out.append(r)
        last = r.pressure_bar
    return out


def _run_both(vehicle, cfg, seed, n=1500, extreme=False):
    seq = list(_calls(seed, n, extreme))
    statuses = set()
    for hit_every in (0, 3):
        fast, general = _pair(vehicle, cfg)
        rf, rg = _run(fast, vehicle, seq, hit_every), _run(general, vehicle, seq, hit_every)
        for k, (a, b) in enumerate(zip(rf, rg)):
            assert _bits(a) == _bits(b), (k, a, b)
        statuses |= {r.status for r in rg}
    return statuses


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_fast_path_is_bit_identical_to_the_general_code(seed):
    statuses = _run_both(ControllerVehicleParams.from_toml(), AllocationConfig(), seed)
    assert {"solved", "fixed"} <= statuses


@pytest.mark.parametrize("seed", [0, 1])
def test_the_rule_method_on_the_compiled_bounds_is_bit_identical(seed):
    statuses = _run_both(ControllerVehicleParams.from_toml(), AllocationConfig(method="rule"), seed)
    assert {"rule", "fixed"} <= statuses


@pytest.mark.parametrize("name,cfg", [
    ("suv_thesis_rigid.toml", AllocationConfig(utilisation_weight=0.0)),
    ("suv_thesis.toml", AllocationConfig(dynamic=False, rear_in_oversteer=True)),
    ("compact_brake_blending.toml", AllocationConfig(weight_full_error=0.0, eps=1e-7, max_iter=30)),
    ("suv_thesis.toml", AllocationConfig(build_rate_bar_per_s=1e7, release_rate_bar_per_s=1e7)),
    ("suv_thesis.toml", AllocationConfig(method="rule", rear_in_oversteer=True)),
])
def test_fast_path_is_bit_identical_for_other_cars_and_calibrations(name, cfg):
    _run_both(ControllerVehicleParams.from_toml(VEHICLES / name), cfg, seed=5, n=800)


@pytest.mark.parametrize("method", ["qp", "rule"])
def test_fast_path_is_bit_identical_where_the_floats_overflow(method):
    _run_both(ControllerVehicleParams.from_toml(), AllocationConfig(method=method), seed=7, n=800, extreme=True)


def test_odd_inputs_take_the_general_code_with_its_results_and_errors():
    v = ControllerVehicleParams.from_toml()
    fz, fy = (5200.0, 4800.0, 3700.0, 3300.0), (2100.0, 1900.0, 1500.0, 1400.0)
    last = (10.0, 0.0, 3.0, 0.0)
    cases = [
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=tuple(np.array(fz)))),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=list(fz))),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.OVERSTEER), kw=dict(normal_force=fz, lateral_force=tuple(np.float32(fy)))),
        dict(args=(3000, 0.05, (10, 0, 3, 0), 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=(5200, 4800, 3700, 3300))),
        dict(args=(np.float64(3000.0), 0.05, last, np.float64(0.005), SteerState.UNDERSTEER), kw={}),
        dict(args=(3000.0, 0.05, np.array(last), 0.005, SteerState.UNDERSTEER), kw={}),
        dict(args=(3000.0, 0.05, [10.0, 0.0, 3.0, 0.0], 0.005, SteerState.UNDERSTEER), kw={}),
        dict(args=(3000.0, 0.05, (np.float32(10.0), 0.0, 3.0, 0.0), 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=fz)),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(yaw_rate_error=np.float32(0.05))),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(longitudinal_demand=np.float64(500.0))),
        dict(args=(math.nan, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=fz)),
        dict(args=(3000.0, math.nan, last, 0.005, SteerState.UNDERSTEER), kw={}),
        dict(args=(3000.0, 0.05, (math.inf, 0.0, 3.0, 0.0), 0.005, SteerState.UNDERSTEER), kw={}),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=(math.nan, 1.0, 2.0, 3.0))),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=fz, lateral_force=(0.0, math.inf, 0.0, 0.0))),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(lateral_force=fy)),       # fy without fz
        dict(args=(3000.0, 0.05, last, 0.005, 2), kw={}),                                              # a plain int state
        dict(args=(3000.0, math.inf, last, 0.005, SteerState.UNDERSTEER), kw={}),                     # ValueError
        dict(args=(3000.0, 0.05, (1.0, 2.0, 3.0), 0.005, SteerState.UNDERSTEER), kw={}),               # ValueError
        dict(args=(3000.0, 0.05, ("1", 0.0, 0.0, 0.0), 0.005, SteerState.UNDERSTEER), kw={}),
        dict(args=(3000.0, 0.05, last, 0.005, SteerState.UNDERSTEER), kw=dict(normal_force=(1.0, 2.0, 3.0))),
    ]
    for case in cases:
        fast, general = _pair(v, AllocationConfig())
        out = []
        for alloc in (fast, general):
            A._last_effectiveness = None
            try:
                out.append(_bits(alloc.allocate(*case["args"], **case["kw"])))
            except Exception as err:                       # noqa: BLE001 - the error itself is compared
                out.append((type(err), str(err)))
        assert out[0] == out[1], case


def test_a_calibration_with_an_int_keeps_to_the_general_code():
    v = ControllerVehicleParams.from_toml()
    assert ControlAllocator(v, AllocationConfig(zeta=1))._fast is None
    fast, general = ControlAllocator(v), ControlAllocator(v, AllocationConfig(friction=1))
    assert fast._fast is not None and general._fast is None
    a = fast.allocate(3000.0, 0.05, (0.0,) * 4, 0.005, SteerState.UNDERSTEER, normal_force=(5e3,) * 4)
    b = general.allocate(3000.0, 0.05, (0.0,) * 4, 0.005, SteerState.UNDERSTEER, normal_force=(5e3,) * 4)
    assert _bits(a) == _bits(b)


def test_a_solver_failure_falls_back_to_the_rule_as_the_general_code():
    v = ControllerVehicleParams.from_toml()
    fast, general = _pair(v, AllocationConfig())
    out = []
    for alloc in (fast, general):
        alloc.allocate(3000.0, 0.05, (0.0,) * 4, 0.005, SteerState.UNDERSTEER)      # sets the solver up
        real = alloc._ext

        class NaNSolution:                      # osqp's interface, its solution not finite
            def __getattr__(self, name):
                return getattr(real, name)
            solution = type("S", (), {"x": np.array([np.nan, 0.0, 0.0, 0.0])})()
            info = real.info
        alloc._ext = NaNSolution()
        alloc._ext_views = None
        out.append(_bits(alloc.allocate(3000.0, 0.05, (0.0,) * 4, 0.005, SteerState.UNDERSTEER)))
    assert out[0] == out[1] and b"fallback:" in out[0]


def test_the_result_built_through_its_dict_is_the_constructors():
    args = ((1.0, -0.0, 2.5, 0.0), 12.5, -3.0, (0.0,) * 4, (5.0, 6.0, 7.0, 8.0), "solved", 7)
    a, b = A._result(*args), A.AllocationResult(*args)
    assert A._RESULT_PLAIN
    assert type(a) is A.AllocationResult and a == b and hash(a) == hash(b) and repr(a) == repr(b)
    assert list(a.__dict__) == list(b.__dict__)
    assert pickle.loads(pickle.dumps(a)) == b and replace(a, status="x") == replace(b, status="x")
    with pytest.raises(FrozenInstanceError):
        a.status = "x"


def test_the_compiled_bounds_are_the_python_bounds_on_random_cases():
    # numba's sqrt, comparisons, NaN and -0.0 against the Python code (_static_upper, _bounds
    # and the wheel mask), with zeros of both signs, tiny and huge values, overflow to inf
    v = ControllerVehicleParams.from_toml()
    alloc = ControlAllocator(v)
    prepare, w = alloc._fast[0], alloc._fast[3]
    B = np.zeros((3, 4))
    rng = np.random.default_rng(11)
    special = np.array([0.0, -0.0, 1e-310, -1e-310, 1e300, -1e300, 1e160, 200.0, 1.0])

    def draw(scale, n=4):
        x = rng.normal(0.0, scale, n)
        pick = rng.random(n) < 0.15
        x[pick] = rng.choice(special, int(pick.sum()))
        return tuple(float(e) for e in x)

    for k in range(100_000):
        last = tuple(abs(e) if k % 3 else e for e in draw(60.0))
        fz = draw(5000.0) if k % 4 else None
        fy = draw(4000.0) if fz is not None and k % 5 else None
        st = STATES[k % 3]
        mz = draw(5000.0, 1)[0]
        dt = 0.005 if k % 7 else draw(0.01, 1)[0]
        steer = draw(0.1, 1)[0]
        flags = ((0 if fz is None else 1) + (0 if fy is None else 2) + (4 if st == SteerState.OVERSTEER else 0)
                 + (8 if st == SteerState.UNDERSTEER else 0))
        code = prepare(w, B, B, flags, (mz, math.cos(steer), math.sin(steer), dt, 0.0, 0.0, 0.0),
                       last, fz or (0.0,) * 4, fy or (0.0,) * 4)
        lo, up = alloc._bounds(last, dt, st, fz, fy)
        A._last_effectiveness = None
        rows = A._effectiveness(v, steer)[1]
        up = [low if e * mz <= 0.0 else u for e, low, u in zip(rows[2], lo, up)]
        assert B.tobytes() == np.array(rows).tobytes()
        got = struct.pack("<8d", *w[K.LO:K.LO + 4], *w[K.UP:K.UP + 4])
        assert got == struct.pack("<8d", *lo, *up), (k, last, fz, fy, st, mz, dt)
        assert code == (1 if any(u > low for u, low in zip(up, lo)) else 0)


def test_blas_products_do_not_depend_on_where_their_arrays_start():
    # the compiled path hands numpy views into one work array (64-byte aligned): the BLAS
    # products must give the bits of the general code's fresh arrays wherever an array starts
    rng = np.random.default_rng(3)
    buf = np.zeros(64)
    for _ in range(2000):
        WB = rng.normal(0.0, 1e3, (3, 4)) * rng.choice([1e-9, 1e-3, 1.0], (3, 1))
        vec = rng.normal(0.0, 10.0, 3)
        ref_m, ref_q = WB.T @ WB, -2.0 * WB.T @ vec
        for off in range(0, 8):
            view = buf[off:off + 12].reshape(3, 4)
            view[...] = WB
            n2 = buf[off + 16:off + 28].reshape(3, 4)
            n2[...] = -2.0 * WB
            v = buf[off + 32:off + 35]
            v[...] = vec
            assert (view.T @ view).tobytes() == ref_m.tobytes()
            assert (n2.T @ v).tobytes() == ref_q.tobytes()


def test_without_the_jit_the_general_code_runs():
    import os
    import subprocess
    import sys
    script = ("from rcp_gateway.algorithms import ControlAllocator, ControllerVehicleParams;"
              "print(ControlAllocator(ControllerVehicleParams.from_toml())._fast is None)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "True"
