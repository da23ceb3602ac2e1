"""Control allocation: WLS with osqp (SAE 2013-01-0712 eq. 19-21) and the single-wheel rule."""
from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from rcp_gateway.algorithms import AllocationConfig, ControlAllocator, ControllerVehicleParams
from rcp_gateway.algorithms.allocation import effectiveness
from rcp_gateway.wire.codec import SteerState

FL, FR, RL, RR = range(4)
VEHICLE = ControllerVehicleParams.from_toml()
FAST = AllocationConfig(build_rate_bar_per_s=1e7, release_rate_bar_per_s=1e7)
DT = 0.005

demand = st.floats(-12000.0, 12000.0, allow_nan=False)
steer = st.floats(-0.35, 0.35, allow_nan=False)
state = st.sampled_from(list(SteerState))
pressure = st.floats(0.0, VEHICLE.max_pressure_bar, allow_nan=False)
pressures = st.tuples(pressure, pressure, pressure, pressure)


def capacity(alloc, mz, delta, steer_state, fz=None, fy=None):
    """Best achievable |Mz| in the demand's direction: every useful wheel at its upper bound."""
    eff = effectiveness(VEHICLE, delta)[2]
    up = alloc.static_upper(steer_state, fz, fy)
    return sum(max(0.0, math.copysign(1.0, mz) * e) * u for e, u in zip(eff, up))


def test_effectiveness_signs_and_magnitude():
    B = effectiveness(VEHICLE, 0.0)
    # Straight wheels: braking a left wheel yaws left, by (t/2) * torque_per_bar / r_w per bar.
    assert B[2, FL] == pytest.approx(VEHICLE.track_front / 2 * VEHICLE.torque_per_bar_front
                                     / VEHICLE.rolling_radius)
    assert B[2, FR] == pytest.approx(-B[2, FL])
    assert B[2, RL] > 0 > B[2, RR]
    assert np.all(B[0] < 0)                      # brakes only retard
    # Steered left: the front-left lever shrinks, the front-right one grows (eq. 15).
    Bs = effectiveness(VEHICLE, 0.2)
    assert 0 < Bs[2, FL] < B[2, FL] and Bs[2, FR] < B[2, FR] < 0


@settings(max_examples=150, deadline=None)
@given(mz=demand, delta=steer, steer_state=state, err=st.floats(-0.3, 0.3))
def test_feasible_demand_is_met(mz, delta, steer_state, err):
    alloc = ControlAllocator(VEHICLE, FAST)
    cap = capacity(alloc, mz, delta, steer_state)
    target = math.copysign(min(abs(mz), 0.95 * cap), mz)
    res = alloc.allocate(target, delta, (0.0,) * 4, DT, steer_state, yaw_rate_error=err)
    assert res.yaw_moment == pytest.approx(target, rel=5e-3, abs=5.0)
    assert all(p >= 0.0 for p in res.pressure_bar)


@settings(max_examples=200, deadline=None)
@given(mz=demand, delta=steer, steer_state=state, last=pressures,
       fz=st.one_of(st.none(), st.tuples(*[st.floats(0.0, 9000.0)] * 4)),
       fy=st.tuples(*[st.floats(-8000.0, 8000.0)] * 4), method=st.sampled_from(["qp", "rule"]))
def test_bounds_and_rate_limits_never_violated(mz, delta, steer_state, last, fz, fy, method):
    alloc = ControlAllocator(VEHICLE, AllocationConfig(method=method))
    cfg = alloc.cfg                 # the rates: the vehicle file's HCU model
    assert (cfg.build_rate_bar_per_s, cfg.release_rate_bar_per_s) == (300.0, 600.0)   # suv_thesis.toml [hcu]
    res = alloc.allocate(mz, delta, last, DT, steer_state, normal_force=fz,
                         lateral_force=fy if fz is not None else None)
    p = np.array(res.pressure_bar)
    last = np.array(last)
    assert np.all(p >= 0.0) and np.all(p <= VEHICLE.max_pressure_bar)
    assert np.all(p - last <= cfg.build_rate_bar_per_s * DT + 1e-9)
    assert np.all(last - p <= cfg.release_rate_bar_per_s * DT + 1e-9)
    # Never braking against the demand beyond what the release rate forces.
    eff = effectiveness(VEHICLE, delta)[2]
    against = eff * mz <= 0
    assert np.all(p[against] <= np.maximum(0.0, last[against] - cfg.release_rate_bar_per_s * DT) + 1e-9)


@settings(max_examples=100, deadline=None)
@given(mz=st.floats(20000.0, 1e6), sign=st.sampled_from([1.0, -1.0]), delta=steer,
       steer_state=state, method=st.sampled_from(["qp", "rule"]))
def test_infeasible_demand_saturates_with_the_right_sign(mz, sign, delta, steer_state, method):
    alloc = ControlAllocator(VEHICLE, AllocationConfig(method=method, build_rate_bar_per_s=1e7,
                                                       release_rate_bar_per_s=1e7))
    res = alloc.allocate(sign * mz, delta, (0.0,) * 4, DT, steer_state)
    assert res.yaw_moment * sign > 0
    if method == "qp":   # best achievable: all useful wheels at their bounds
        cap = capacity(alloc, sign * mz, delta, steer_state)
        assert abs(res.yaw_moment) == pytest.approx(cap, rel=2e-3)


def test_rate_limited_demand_gives_best_step():
    alloc = ControlAllocator(VEHICLE)
    res = alloc.allocate(-5000.0, 0.0, (0.0,) * 4, DT, SteerState.OVERSTEER)
    step = alloc.cfg.build_rate_bar_per_s * DT
    assert res.pressure_bar == pytest.approx((0.0, step, 0.0, 0.0), abs=1e-6)


@pytest.mark.parametrize("method", ["qp", "rule"])
@pytest.mark.parametrize("turn", [1.0, -1.0], ids=["left", "right"])
def test_wheel_choice(method, turn):
    alloc = ControlAllocator(VEHICLE, AllocationConfig(method=method, build_rate_bar_per_s=1e7,
                                                       release_rate_bar_per_s=1e7))
    delta = 0.05 * turn
    # Oversteer in a left turn: clockwise demand -> outer front = front right.
    over = alloc.allocate(-3000.0 * turn, delta, (0.0,) * 4, DT, SteerState.OVERSTEER).pressure_bar
    outer_front = FR if turn > 0 else FL
    assert over[outer_front] > 0 and sum(over) == pytest.approx(over[outer_front])
    # Understeer in a left turn: counter-clockwise demand -> inner rear = rear left (most).
    under = alloc.allocate(2000.0 * turn, delta, (0.0,) * 4, DT, SteerState.UNDERSTEER).pressure_bar
    inner_rear, inner_front = (RL, FL) if turn > 0 else (RR, FR)
    assert under[inner_rear] > 0 and under[inner_rear] >= under[inner_front]
    assert under[inner_rear] + under[inner_front] == pytest.approx(sum(under))
    if method == "rule":
        assert under[inner_front] == 0.0


def test_tyre_bound_from_hub_forces():
    alloc = ControlAllocator(VEHICLE, FAST)
    fz = (5000.0, 5000.0, 3500.0, 3500.0)
    # Rear-left tyre already uses all its grip laterally: no brake force left there.
    fy = (1000.0, 1000.0, 3500.0, 500.0)
    res = alloc.allocate(3000.0, 0.0, (0.0,) * 4, DT, SteerState.UNDERSTEER, normal_force=fz,
                         lateral_force=fy)
    assert res.upper_bar[RL] == 0.0 and res.pressure_bar[RL] == 0.0
    assert res.pressure_bar[FL] > 0.0          # the allocator moves to the wheel that has grip
    # Front-left: friction circle, sqrt(5000^2 - 1000^2) * margin * r_w / gain.
    expect = alloc.cfg.tyre_margin * math.sqrt(5000.0 ** 2 - 1000.0 ** 2) * VEHICLE.rolling_radius \
        / VEHICLE.torque_per_bar_front
    assert res.upper_bar[FL] == pytest.approx(min(expect, VEHICLE.max_pressure_bar))


def test_dynamic_weight_schedule():
    alloc = ControlAllocator(VEHICLE)
    cfg = alloc.cfg
    assert alloc.brake_weight(0.0) == pytest.approx(cfg.brake_weight_calm)
    assert alloc.brake_weight(-2 * cfg.weight_full_error) == pytest.approx(cfg.brake_weight_urgent)
    w = [alloc.brake_weight(e) for e in np.linspace(0, cfg.weight_full_error, 7)]
    assert all(a > b for a, b in zip(w, w[1:]))


def test_zero_demand_releases():
    alloc = ControlAllocator(VEHICLE)
    res = alloc.allocate(0.0, 0.0, (20.0, 10.0, 2.0, 0.0), DT, SteerState.NEUTRAL)
    rel = alloc.cfg.release_rate_bar_per_s * DT
    assert res.pressure_bar == pytest.approx((20.0 - rel, 10.0 - rel, 0.0, 0.0))


def test_lateral_demand_changes_front_use():
    """With a lateral demand (W_v Fy = 1), a steered braked front wheel's side force counts."""
    a = ControlAllocator(VEHICLE, FAST)
    b = ControlAllocator(VEHICLE, FAST)
    base = a.allocate(2000.0, 0.2, (0.0,) * 4, DT, SteerState.NEUTRAL)
    with_fy = b.allocate(2000.0, 0.2, (0.0,) * 4, DT, SteerState.NEUTRAL, lateral_demand=0.0)
    assert with_fy.pressure_bar[FL] < base.pressure_bar[FL]


def test_unknown_method_rejected():
    with pytest.raises(ValueError):
        ControlAllocator(VEHICLE, AllocationConfig(method="magic"))


def _vehicle_with(**hcu):
    import tomllib
    from importlib import resources
    data = tomllib.loads((resources.files("sim_plant.vehicles") / "suv_thesis.toml").read_text())
    data["hcu"].update(hcu)
    return ControllerVehicleParams.from_mapping(data, "edited suv_thesis.toml")


def test_rate_limits_are_the_vehicle_files_hcu_model():
    """Not constants of the allocation: another [hcu] gives other bounds; a calibration value
    (XCP) still overrides; a vehicle without [hcu] rates is refused with its name."""
    fast = ControlAllocator(_vehicle_with(build_rate_bar_per_s=1200.0, release_rate_bar_per_s=900.0))
    assert (fast.cfg.build_rate_bar_per_s, fast.cfg.release_rate_bar_per_s) == (1200.0, 900.0)
    lo, up = fast.bounds((10.0,) * 4, DT, SteerState.NEUTRAL)
    assert np.allclose(up, 10.0 + 1200.0 * DT) and np.allclose(lo, 10.0 - 900.0 * DT)
    compact = ControllerVehicleParams.from_toml(
        __import__("sim_plant.params", fromlist=["x"]).load_vehicle("compact-brake-blending").source)
    assert ControlAllocator(compact).cfg.build_rate_bar_per_s == 150.0
    assert ControlAllocator(VEHICLE, AllocationConfig(build_rate_bar_per_s=50.0)).cfg.build_rate_bar_per_s == 50.0
    with pytest.raises(ValueError, match="build_rate_bar_per_s"):
        _vehicle_with(build_rate_bar_per_s=-1.0)


def test_the_esc_releases_at_the_hcu_models_rate():
    from rcp_gateway.algorithms import make_controller
    c = make_controller("yaw-rate", _vehicle_with(release_rate_bar_per_s=900.0))
    assert c.allocator.cfg.release_rate_bar_per_s == 900.0
    c.retune(allocation=AllocationConfig())          # a fresh config: the HCU model's rates again
    assert c.allocator.cfg.release_rate_bar_per_s == 900.0


def test_tyre_utilisation_weights_spare_the_working_tyre_and_the_schedule_acts():
    """Brakes only, the weights still mean something: a wheel whose tyre already works hard
    costs more (calm), and the SAE's dynamic schedule changes the split with the error."""
    fz = (5000.0, 5000.0, 4000.0, 4000.0)
    fy = (4000.0, 500.0, 500.0, 500.0)          # the front-left tyre at 80 % of its grip
    # the brake weight's level held at 0.5 (calm = urgent) so that only the utilisation's
    # share moves with the error (a lower level is a looser problem for osqp: its split then
    # depends on the solver's tolerance as much as on the weights)
    cfg = replace(FAST, brake_weight_urgent=0.5)
    alloc = ControlAllocator(VEHICLE, cfg)
    util = alloc.utilisation((0.0,) * 4, fz, fy)
    assert util[FL] == pytest.approx(0.8) and util[FR] == pytest.approx(0.1)

    def split(config, err):
        # counter-clockwise demand on straight wheels: the left wheels (FL, RL) give it
        p = ControlAllocator(VEHICLE, config).allocate(1500.0, 0.0, (0.0,) * 4, DT, SteerState.NEUTRAL,
                                                       yaw_rate_error=err, normal_force=fz,
                                                       lateral_force=fy).pressure_bar
        assert p[FR] == p[RR] == 0.0
        return p[FL] / (p[FL] + p[RL])
    calm, urgent = split(cfg, 0.0), split(cfg, 1.0)
    uniform = split(replace(cfg, utilisation_weight=0.0), 0.0)
    fixed = split(replace(cfg, dynamic=False, fixed_brake_weight=0.5), 1.0)
    print({"calm": calm, "urgent": urgent, "uniform": uniform, "fixed": fixed})
    assert calm < uniform - 0.1                 # calm: the working tyre spared
    assert urgent == pytest.approx(uniform, abs=0.02)   # urgent: utilisation counts no more
    assert fixed == pytest.approx(calm, abs=0.02)       # fixed: the error changes nothing
    # without the loads nothing is known: no utilisation term
    assert alloc.utilisation((50.0,) * 4, None, None) == [0.0] * 4
