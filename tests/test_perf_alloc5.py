"""BlendedAllocator.step()'s and advance()'s compiled path (_allocation_kernel's blended part)
against the general code it stands in for (_step_general, _advance_general: the code before it):
the same results and states to the last bit (every float packed as its bytes, every field's repr,
so the types too: a command entry the clip kept is a numpy scalar in both), the same errors, for
seeded sequences on both motor cars and a brakes-only car, with release cycles (advance()), resets,
reused older states and foreign states, and for the odd inputs the fast path hands to the general
code."""
from __future__ import annotations

import math
import struct
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from rcp_gateway.algorithms import ControllerVehicleParams
from rcp_gateway.algorithms import allocation as A
from rcp_gateway.algorithms import _allocation_kernel as K
from rcp_gateway.algorithms.allocation import BlendedAllocator, BlendingConfig, BlendState

VEHICLES = Path(__file__).resolve().parents[1] / "sim_plant" / "vehicles"
MOTOR_CARS = ("suv_in_wheel_motors.toml", "compact_brake_blending.toml")

pytestmark = pytest.mark.skipif(K.numba is None, reason="numba not installed: the general code only")


def _floats(x):
    out = []
    for v in x:
        out.extend(_floats(v) if isinstance(v, tuple) else [v])
    return out


def _bits(obj) -> bytes:
    """Every float of a BlendResult or BlendState as its bytes, and the repr of every field."""
    fl = [float(v) for v in _floats(tuple(v for v in obj.__dict__.values() if isinstance(v, tuple)))]
    return struct.pack(f"<{len(fl)}d", *fl) + repr(obj.__dict__).encode() + type(obj).__name__.encode()


def _pair(vehicle, cfg=None, ts=0.005, actuators=None):
    fast, general = (BlendedAllocator(vehicle, actuators, ts, cfg), BlendedAllocator(vehicle, actuators, ts, cfg))
    assert fast._bfast is not None
    general._bfast = None                    # the reference: the general code only
    return fast, general


def _script(seed, n):
    """(kind, args) per call: a step (demand, angle, error, fx, fy demands), a release (advance()
    with a brakes-releasing command), a reset, or a step from an older state."""
    rng = np.random.default_rng(seed)
    out = []
    for k in range(n):
        t = k * 0.005
        if k % 97 == 96:
            out.append(("reset", None))
            continue
        if k % 37 < 5:
            out.append(("advance", tuple(float(x) for x in rng.uniform(-200.0, 1500.0, 8))))
            continue
        mz = 7000.0 * math.sin(2 * math.pi * 0.7 * t) + float(rng.normal(0, 600.0))
        if k % 41 < 3:
            mz = 0.0 if k % 2 else -0.0
        steer = 0.08 * math.sin(2 * math.pi * 0.5 * t) + float(rng.normal(0, 0.003))
        if k % 53 < 4:
            steer = (0.0, -0.0, -0.0, 0.0)[k % 53]
        err = 0.25 * math.sin(2 * math.pi * 0.7 * t + 0.5) + (0.0 if k % 11 else 1.0)
        fxd = float(rng.normal(0.0, 3000.0)) if k % 3 == 0 else None
        fyd = float(rng.normal(0.0, 3000.0)) if k % 4 == 0 else None
        old = k % 29 == 28                               # from the state two samples back
        out.append(("step", (mz, steer, err, fxd, fyd, old)))
    return out


def _run(alloc, script):
    A._forget_effectiveness()
    state = alloc.initial_state()
    states, out = [state], []
    for kind, args in script:
        if kind == "reset":
            alloc.reset()
            state = alloc.initial_state()
        elif kind == "advance":
            state = alloc.advance(state, list(args[:alloc.n]) + [0.0] * (alloc.n - len(args[:alloc.n])))
        else:
            mz, steer, err, fxd, fyd, old = args
            start = states[-3] if old and len(states) >= 3 else state
            res, state = alloc.step(start, mz, steer, err, fxd, fyd)
            out.append(res)
        states.append(state)
        out.append(state)
    return out


def _run_both(vehicle, cfg=None, seed=0, n=1200, actuators=None, ts=0.005):
    script = _script(seed, n)
    fast, general = _pair(vehicle, cfg, ts, actuators)
    rf, rg = _run(fast, script), _run(general, script)
    assert len(rf) == len(rg)
    for k, (a, b) in enumerate(zip(rf, rg)):
        assert _bits(a) == _bits(b), (k, a, b)
    return {r.status for r in rg if not isinstance(r, BlendState)}


@pytest.mark.parametrize("name", MOTOR_CARS)
@pytest.mark.parametrize("seed", [0, 1])
def test_blended_fast_path_is_bit_identical_to_the_general_code(name, seed):
    statuses = _run_both(ControllerVehicleParams.from_toml(VEHICLES / name), seed=seed)
    assert "solved" in statuses


@pytest.mark.parametrize("name,cfg", [
    ("suv_in_wheel_motors.toml", BlendingConfig(dynamic=False)),
    ("compact_brake_blending.toml", BlendingConfig(weight_full_error=0.0, motor_weight=0.4, zeta=0.01)),
    ("compact_brake_blending.toml", BlendingConfig(eps=1e-4, max_iter=25, weight_fy=0.0)),
    ("suv_thesis.toml", None),                           # brakes only: four actuators
])
def test_blended_fast_path_is_bit_identical_for_other_cars_and_calibrations(name, cfg):
    _run_both(ControllerVehicleParams.from_toml(VEHICLES / name), cfg, seed=3, n=700)


def test_other_actuator_sets_pinned_bounds_and_sample_times():
    v = ControllerVehicleParams.from_toml(VEHICLES / MOTOR_CARS[0])
    acts = v.actuators
    # every actuator pinned (lower == upper): every step "fixed"
    pinned = tuple(replace(m, lower=0.0, upper=0.0) for m in acts)
    assert _run_both(v, seed=4, n=300, actuators=pinned) == {"fixed"}
    # some pinned, machines at two wheels only, out of order, another sample time (other pipelines)
    mixed = (replace(acts[5], lower=-1.0, upper=1.0), acts[0], acts[6], acts[1], acts[2], acts[3])
    assert "solved" in _run_both(v, seed=5, n=500, actuators=mixed, ts=0.002)
    _run_both(v, seed=6, n=300, actuators=acts[:4], ts=0.001)
    _run_both(v, seed=7, n=300, ts=0.02)                 # no dead-time pipeline longer than 1
    # an actuator of range 0 beside others: the general code's ZeroDivisionError
    zero = (replace(acts[5], lower=0.0, upper=0.0),) + acts[:4]
    fast, general = _pair(v, actuators=zero)
    errors = []
    for alloc in (fast, general):
        with pytest.raises(ZeroDivisionError) as e:
            alloc.step(alloc.initial_state(), 3000.0, 0.02, 0.0)
        errors.append(repr(e.value))
    assert errors[0] == errors[1]


def test_the_fast_path_keeps_the_general_codes_numpy_scalars():
    # the general code's clip leaves x * s (a numpy scalar) where it is inside the bounds
    fast, general = _pair(ControllerVehicleParams.from_toml(VEHICLES / MOTOR_CARS[0]))
    sf = sg = fast.initial_state()
    kinds = set()
    for k in range(60):
        rf, sf = fast.step(sf, 3000.0 + 50.0 * k, 0.05, 0.01)
        rg, sg = general.step(sg, 3000.0 + 50.0 * k, 0.05, 0.01)
        assert _bits(rf) == _bits(rg) and _bits(sf) == _bits(sg)
        kinds |= {type(c) for c in rf.command}
    assert kinds == {float, np.float64}


# (a NaN demand among the odd inputs: numpy says so in the general code, which is the point)
@pytest.mark.filterwarnings("ignore:invalid value encountered in matmul:RuntimeWarning")
def test_odd_inputs_take_the_general_code_with_its_results_and_errors():
    v = ControllerVehicleParams.from_toml(VEHICLES / MOTOR_CARS[0])
    cases = [
        (3000, 0.05, 0.01, None, None), (3000.0, 0, 0.0, None, None), (np.float64(3000.0), 0.05, 0.01, None, None),
        (3000.0, np.float64(0.05), 0.01, None, None), (3000.0, 0.05, 0.01, 100, None),
        (3000.0, 0.05, 0.01, None, np.float64(5.0)), (3000.0, 0.05, True, None, None),
        (math.nan, 0.05, 0.01, None, None), (3000.0, math.inf, 0.01, None, None),
        (3000.0, 0.05, -math.inf, None, None), (3000.0, 0.05, 0.01, math.nan, None),
        (3000.0, 0.05, 0.01, None, math.inf), (3000.0, 0.05, 0.01, 1e308, -1e308),
        (1e308, 0.05, 0.01, None, None), (3000.0, 0.05, 0.01, None, 1e300), ("3000", 0.05, 0.01, None, None),
    ]
    for case in cases:
        fast, general = _pair(v)
        sf = sg = fast.initial_state()
        for k in range(3):                   # set up the solver first, then the odd call
            rf, sf = fast.step(sf, 2000.0 * k, 0.02, 0.0)
            rg, sg = general.step(sg, 2000.0 * k, 0.02, 0.0)
        outs = []
        for alloc, s in ((fast, sf), (general, sg)):
            try:
                r, s2 = alloc.step(s, *case)
                outs.append(_bits(r) + _bits(s2))
            except Exception as e:           # noqa: BLE001 - the same error either way
                outs.append(repr(e).encode())
        assert outs[0] == outs[1], case


def test_foreign_and_odd_states_and_commands():
    v = ControllerVehicleParams.from_toml(VEHICLES / MOTOR_CARS[1])
    fast, general = _pair(v)
    base = fast.initial_state()
    n, dead = fast.n, fast._dead
    states = [
        BlendState(tuple(100.0 * i for i in range(n)), tuple(tuple(50.0 * j for j in range(d)) for d in dead)),
        BlendState(tuple([0] * n), base.pipeline),                             # ints
        BlendState(base.output, tuple(tuple(0.0 for _ in range(d + 1)) for d in dead)),   # longer pipelines
        BlendState(tuple([math.nan] + [0.0] * (n - 1)), base.pipeline),
        BlendState(base.output, tuple((math.inf,) * d for d in dead)),
        BlendState(list(base.output), base.pipeline),
    ]
    for st in states:
        for cmd in ([500.0] * n, [500] * n, tuple([500.0] * n), np.full(n, 500.0), [500.0] * (n - 1)):
            outs = []
            for alloc in (fast, general):
                try:
                    r, s2 = alloc.step(st, 4000.0, 0.03, 0.02)
                    s3 = alloc.advance(s2, cmd)
                    s4 = alloc.advance(st, cmd)
                    outs.append(_bits(r) + _bits(s2) + _bits(s3) + _bits(s4))
                except Exception as e:       # noqa: BLE001
                    outs.append(repr(e).encode())
            assert outs[0] == outs[1], (st, cmd)


def test_a_solver_failure_falls_back_as_the_general_code(monkeypatch):
    v = ControllerVehicleParams.from_toml(VEHICLES / MOTOR_CARS[0])
    fast, general = _pair(v)
    sf = sg = fast.initial_state()
    for k in range(4):
        rf, sf = fast.step(sf, 2500.0 * (k + 1), 0.02, 0.0)
        rg, sg = general.step(sg, 2500.0 * (k + 1), 0.02, 0.0)

    class Sol:
        x = np.array([math.nan] * 8)

    class Ext:
        def __init__(self, ext):
            self._e, self.info, self.solution = ext, ext.info, Sol()

        def __getattr__(self, name):
            return getattr(self._e, name)

    for mz in (6000.0, 0.0, -0.0, 6000.0):
        fast._ext, general._ext = Ext(fast._ext), Ext(general._ext)
        rf, sf = fast.step(sf, mz, 0.02, 0.0)
        rg, sg = general.step(sg, mz, 0.02, 0.0)
        fast._ext, general._ext = fast._ext._e, general._ext._e
        assert _bits(rf) == _bits(rg) and _bits(sf) == _bits(sg)
    assert rf.status.startswith("fallback:")


def test_effectiveness_and_an_int_calibration():
    v = ControllerVehicleParams.from_toml(VEHICLES / MOTOR_CARS[0])
    fast, general = _pair(v)
    for steer in (0.0, -0.0, 0.1, -0.31, 1e-300):
        A._forget_effectiveness()
        a = fast.effectiveness(steer)
        A._forget_effectiveness()
        b = general.effectiveness(steer)
        assert a.tobytes() == b.tobytes() and a.shape == b.shape and a.strides == b.strides
        assert not a.flags.writeable and fast._eff_cols == general._eff_cols
    assert BlendedAllocator(v, None, 0.005, BlendingConfig(motor_weight=1))._bfast is None
    assert BlendedAllocator(v, None, 0.005, replace(BlendingConfig(), dynamic=1))._bfast is None


def test_without_the_jit_the_general_code_runs():
    import os
    import subprocess
    import sys
    script = ("from rcp_gateway.algorithms import ControllerVehicleParams;"
              "from rcp_gateway.algorithms.allocation import BlendedAllocator;"
              "v = ControllerVehicleParams.from_toml('sim_plant/vehicles/suv_in_wheel_motors.toml');"
              "print(BlendedAllocator(v, None, 0.005)._bfast is None)")
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    out = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, timeout=120,
                         check=True, cwd=Path(__file__).resolve().parents[1])
    assert out.stdout.strip() == "True"


def test_a_new_config_is_taken_by_the_brakes_only_compiled_path_too():
    # ControlAllocator.cfg = ... (ESC.retune(), a calibration write) works its constants out again:
    # the compiled path then is the general code of the new config, and a cold allocator's
    from rcp_gateway.algorithms import AllocationConfig, ControlAllocator
    from rcp_gateway.wire.codec import SteerState
    v = ControllerVehicleParams.from_toml()
    fast, general = ControlAllocator(v), ControlAllocator(v)
    general._fast = None
    new = replace(fast.cfg, weight_mz=0.4, zeta=0.5, build_rate_bar_per_s=60.0, brake_weight_calm=0.2)
    lf = lg = (0.0,) * 4
    for k in range(120):
        if k == 60:
            fast.cfg = general.cfg = new
            assert fast._fast is not None and fast._wv_floats == ControlAllocator(v, new)._wv_floats
        args = (3000.0 + 40.0 * k, 0.04, None, 0.005, SteerState.UNDERSTEER if k % 3 else SteerState.OVERSTEER)
        rf = fast.allocate(*args[:2], lf, *args[3:], yaw_rate_error=0.01 * k)
        rg = general.allocate(*args[:2], lg, *args[3:], yaw_rate_error=0.01 * k)
        assert repr(rf) == repr(rg)
        lf, lg = rf.pressure_bar, rg.pressure_bar
    fast.reset()
    cold = ControlAllocator(v, new)
    assert repr(fast.allocate(5000.0, 0.04, lf, 0.005)) == repr(cold.allocate(5000.0, 0.04, lf, 0.005))
    with pytest.raises(ValueError, match="method"):
        fast.cfg = replace(new, method="lp")
    assert AllocationConfig().method == "qp"


@pytest.mark.parametrize("name", MOTOR_CARS + ("suv_thesis.toml",))
def test_moment_capacity_compiled_is_the_general_sum(name):
    v = ControllerVehicleParams.from_toml(VEHICLES / name)
    fast, general = _pair(v)
    rng = np.random.default_rng(11)
    angles = [0.0, -0.0, 1e-300, -0.6, 0.6, *rng.uniform(-0.5, 0.5, 300).tolist()]
    for steer in angles:
        for sign in (1.0, -1.0, 0.0, -0.0, 2.5, 1):
            a, b = fast.moment_capacity(sign, steer), general.moment_capacity(sign, steer)
            assert struct.pack("<d", a) == struct.pack("<d", b) and type(a) is type(b) is float, (steer, sign)
    # with an actuator whose range is one-sided and a custom set
    acts = (replace(v.actuators[0], lower=-50.0),) + v.actuators[1:]
    fast, general = _pair(v, actuators=acts)
    for steer in angles[:50]:
        assert struct.pack("<d", fast.moment_capacity(-1.0, steer)) == struct.pack("<d", general.moment_capacity(-1.0, steer))
