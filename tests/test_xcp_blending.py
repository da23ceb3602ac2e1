"""The blended allocation's weights (BlendingConfig: brakes + electric machines) are XCP
characteristics on a car with machines, like the brakes-only allocation's: in the A2L with their
ranges, checked when written, applied at the next cycle boundary, and they act. Also that a
write of the brakes-only allocation's config acts on its compiled path (it did not before the
allocator re-derived its constants from a new config)."""
from __future__ import annotations

import struct

import numpy as np
import pytest

from rcp_gateway.algorithms import ControllerVehicleParams, make_controller
from rcp_gateway.algorithms.allocation import BlendedAllocator, BlendingConfig
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.xcp import XcpConfig
from rcp_gateway.xcp.a2l import generate_a2l
from rcp_gateway.xcp.protocol import XcpMemoryError
from rcp_gateway.xcp.registry import CAL_BASE, SLOT, Registry

MOTOR_CAR = "sim_plant/vehicles/suv_in_wheel_motors.toml"
SWD = {"amplitude_deg": 270.0}
BLEND_FIELDS = {"zeta", "weight_fx", "weight_fy", "weight_mz", "force_norm", "moment_norm", "brake_weight_calm",
                "brake_weight_urgent", "motor_weight", "weight_full_error", "dynamic", "fixed_brake_weight",
                "fixed_motor_weight"}


def _vehicle(path=MOTOR_CAR):
    return ControllerVehicleParams.from_toml(path)


def test_the_blended_weights_are_characteristics_with_ranges_on_a_motor_car_only():
    reg = Registry(make_controller("yaw-rate", _vehicle()))
    blend = [c for c in reg.characteristics if c.group == "blending"]
    assert {c.field for c in blend} == BLEND_FIELDS          # eps, max_iter: solver settings, not offered
    assert all(c.declared for c in blend) and not [n for n in reg.undeclared() if n.startswith("blending.")]
    mw = reg.by_name["blending.motor_weight"]
    assert (mw.lower, mw.upper, mw.default, mw.kind) == (0.0, 10.0, 0.1, "float")
    assert reg.by_name["blending.dynamic"].kind == "bool"
    assert reg.by_name["blending.force_norm"].lower == 1.0      # never a division by zero
    # appended after the other groups: the brakes-only characteristics keep their addresses
    others = [c for c in reg.characteristics if c.group != "blending"]
    assert max(c.address for c in others) < min(c.address for c in blend)
    assert [c.address for c in reg.characteristics] == [CAL_BASE + SLOT * i for i in range(len(reg.characteristics))]
    a2l = generate_a2l(reg)
    assert "CHARACTERISTIC blending.motor_weight" in a2l and "CHARACTERISTIC blending.eps" not in a2l
    line = next(ln for ln in a2l.splitlines() if "CHARACTERISTIC blending.weight_mz " in ln)
    assert line.endswith(" 0.0 1000.0") and f"0x{reg.by_name['blending.weight_mz'].address:X}" in line
    # a car without machines has no blended allocation to calibrate
    plain = Registry(make_controller("yaw-rate", _vehicle("sim_plant/vehicles/suv_thesis.toml")))
    assert not [c for c in plain.characteristics if c.group == "blending"]


def test_a_blending_write_is_checked_staged_and_applied_at_the_boundary():
    ctl = make_controller("lateral-force", _vehicle())
    reg = Registry(ctl)
    c = reg.by_name["blending.motor_weight"]
    for bad in (11.0, -0.5, float("nan"), float("inf")):
        with pytest.raises(XcpMemoryError):
            reg.write(c.address, struct.pack("<f", bad))
    with pytest.raises(XcpMemoryError):
        reg.stage({"blending.eps": 1e-3})
    with pytest.raises(XcpMemoryError):
        reg.stage({"blending.dynamic": 0.5})
    assert not reg.pending and len(reg.rejected) == 4
    reg.write(c.address, struct.pack("<f", 2.5))
    assert reg.read(c.address, 4) == struct.pack("<f", 2.5)   # reads back while pending
    assert ctl.blending_config.motor_weight == 0.1           # not yet: at the boundary
    log = reg.apply(1.0, 200)
    assert log == [{"t": 1.0, "cycle": 200, "name": "blending.motor_weight", "old": 0.1, "new": 2.5}]
    assert ctl.blending_config.motor_weight == 2.5
    # once the blender is built (the first step), a write goes to it too, its state kept
    from rcp_gateway.xcp.registry import probe_inputs
    ctl.step(probe_inputs(), 0.005)
    blender, state = ctl.blender, ctl._blend_state
    assert blender.cfg.motor_weight == 2.5
    reg.stage({"blending.dynamic": 0, "blending.fixed_motor_weight": 0.7})
    reg.apply(1.005, 201)
    assert ctl.blender is blender and ctl._blend_state is state
    assert (blender.cfg.dynamic, blender.cfg.fixed_motor_weight, blender.cfg.motor_weight) == (False, 0.7, 2.5)
    # the trial's spare controller gets the calibration too
    reg.stage({"blending.weight_mz": 3.0})
    spare = reg.candidate_controller()
    assert spare.blending_config.weight_mz == 3.0 and spare.blending_config.fixed_motor_weight == 0.7


def test_a_retuned_blender_is_the_general_code_and_a_fresh_allocator_of_the_new_config():
    v = _vehicle()
    fast, general, fresh = (BlendedAllocator(v, None, 0.005) for _ in range(3))
    general._bfast = None
    new = BlendingConfig(motor_weight=1.5, weight_mz=2.0, brake_weight_calm=0.3)
    fresh.cfg = new
    sf = sg = fast.initial_state()
    for k in range(80):
        if k == 40:
            fast.cfg = general.cfg = new
            assert fast._bfast is not None
        rf, sf = fast.step(sf, 4000.0 + 60.0 * k, 0.04, 0.02)
        rg, sg = general.step(sg, 4000.0 + 60.0 * k, 0.04, 0.02)
        assert repr(rf) == repr(rg) and repr(sf) == repr(sg)
    # cold starts on the same state: the retuned allocator is an allocator of the new config
    fast.reset()
    fresh2 = BlendedAllocator(v, None, 0.005, new)
    assert repr(fast.step(sf, 5000.0, 0.04, 0.02)) == repr(fresh2.step(sf, 5000.0, 0.04, 0.02))
    assert repr(fresh.step(sf, 5000.0, 0.04, 0.02)) == repr(BlendedAllocator(v, None, 0.005, new).step(
        sf, 5000.0, 0.04, 0.02))


def _download_at(k, name, value):
    """tick hook: a download of `name` through the registry's memory interface before cycle k."""
    def hook(t, node, gateway):
        reg = gateway.xcp.registry
        if gateway.counters.cycles == k and not reg.changes and not reg.pending:
            reg.write(reg.by_name[name].address, struct.pack("<f", value))
    return hook


def _commands(vehicle, hooks=()):
    """The run and the gateway's command frames on the bus (pressures 0x3A0, machine torques 0x3A1)."""
    frames = []
    run = simulate("sine-with-dwell", "yaw-rate", maneuver_params=SWD, vehicle=vehicle,
                   xcp=XcpConfig(trial_writes=False), tick_hooks=hooks,
                   bus_listeners=(lambda m: frames.append((m.arbitration_id, bytes(m.data), m.timestamp))
                                  if m.arbitration_id in (0x3A0, 0x3A1) else None,))
    return run, frames


@pytest.mark.parametrize("vehicle,name,value,within", [
    ("suv-in-wheel-motors", "blending.motor_weight", 2.0, 1),
    ("suv-in-wheel-motors", "blending.brake_weight_calm", 0.05, 1),
    ("suv-in-wheel-motors", "blending.weight_mz", 0.3, 1),
    # the brakes-only allocation's compiled path follows a write too (W_v: its general code did not)
    ("suv-thesis", "allocation.weight_mz", 0.3, 10),
    ("suv-thesis", "allocation.build_rate_bar_per_s", 40.0, 10),   # acts once a wheel builds at the limit
])
def test_a_write_through_the_registry_changes_the_allocation_from_the_boundary_on(vehicle, name, value, within):
    k = 300                                                    # t = 1.5 s: inside the intervention
    base, ref = _commands(vehicle)
    run, ours = _commands(vehicle, (_download_at(k, name, value),))
    changes = run.xcp["calibration_changes"]
    f32 = struct.unpack("<f", struct.pack("<f", value))[0]
    assert [(c["name"], c["new"]) for c in changes] == [(name, f32)] and changes[0]["cycle"] == k
    t_k = run.gateway["t"][k]
    assert len(ours) == len(ref) and {f[0] for f in ref} == ({0x3A0, 0x3A1} if "motors" in vehicle else {0x3A0})
    first = next(i for i, (a, b) in enumerate(zip(ours, ref)) if a != b)
    # every command before the boundary the same; one of cycle k's commands already another (on the
    # motor car the machine torques: the brakes' bounds, rate-limited around their predicted state,
    # let their pressures move a cycle later)
    assert t_k <= ours[first][2] < t_k + 0.005 * within - 1e-9, (first, ours[first], t_k)
