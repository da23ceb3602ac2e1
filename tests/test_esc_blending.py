"""The ESCs on a car with electric machines (issue 16), in the closed loop (lockstep).

On suv-in-wheel-motors the ESC allocates its yaw moment over the friction brakes and the
in-wheel machines (allocation.BlendedAllocator) and the gateway sends the machines' torque
targets in 0x3A1 every cycle. Checked here: the machines really deliver part of the moment
during an intervention; every safe state (passive ESC, stale input, gateway silent) means
zero machine torque; the measured machine torque 0x120 is not an input (stopping it changes
no command); a car without machines gets none of this.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.interface import passive_command
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.codec import COMMAND_FRAME, MOTOR_COMMAND_FRAME, MOTOR_STATUS_FRAME, WHEELS, Codec
from sim_plant.params import load_vehicle

CODEC = Codec()
CMD_ID, MOT_ID = CODEC.frame_id(COMMAND_FRAME), CODEC.frame_id(MOTOR_COMMAND_FRAME)
CAR = "suv-in-wheel-motors"
SWD = {"amplitude_deg": 270.0}


def _run(algorithm="yaw-rate", vehicle=CAR, faults=()):
    """The run and every gateway command frame on the bus: [(t, id, payload)]."""
    seen = []

    def listen(msg):
        if msg.arbitration_id in (CMD_ID, MOT_ID):
            seen.append((round(msg.timestamp, 9), msg.arbitration_id, bytes(msg.data)))
    r = simulate("sine-with-dwell", algorithm, vehicle=vehicle, maneuver_params=SWD,
                 bus_listeners=(listen,), faults=faults)
    return r, seen


@functools.lru_cache(maxsize=None)
def _clean():
    return _run()


def _torques(seen):
    """(t, four torque targets) of every 0x3A1 on the bus."""
    out = []
    for t, fid, data in seen:
        if fid == MOT_ID:
            v = CODEC.decode_raw(MOT_ID, data).values
            out.append((t, tuple(v[f"motor_target_torque_{w}"] for w in WHEELS)))
    return out


def test_the_machines_deliver_part_of_the_esc_yaw_moment():
    r, seen = _clean()
    tr, gw = r.truth, r.gateway
    d = r.to_dict()
    print("FMVSS 126 at 270 deg, in-wheel-motor SUV, yaw-rate ESC:", d["fmvss126"]["pass"],
          "interventions", d["interventions"], "peak yaw rate", d["peak_yaw_rate_dps"])
    assert isinstance(d["fmvss126"]["pass"], bool)
    assert d["interventions"] >= 1
    # during the intervention the machines carry torque, and the brakes too ("partly")
    active_t = gw["t"][gw["active"]]
    during = (tr["t"] >= active_t.min()) & (tr["t"] <= active_t.max())
    em = np.array([tr[f"em_torque_{w}"] for w in WHEELS]).T
    assert np.abs(em[during]).max() > 100.0
    pressure = np.array([tr[f"wheel_pressure_{w}_bar"] for w in WHEELS]).T
    assert pressure[during].max() > 5.0
    # the machines' yaw moment: left/right torque differences; it has the demand's sign
    # most of the time it is large
    tw = load_vehicle(CAR)
    mz_em = ((em[:, 1] - em[:, 0]) * 0.5 * tw.body.track_front + (em[:, 3] - em[:, 2]) * 0.5 * tw.body.track_rear) / tw.wheel.rolling_radius
    assert np.abs(mz_em[during]).max() > 1000.0
    # 0x3A1 every cycle (5 ms, the DBC's cycle time), one per 0x3A0
    mot = _torques(seen)
    assert len(mot) == sum(1 for _, fid, _ in seen if fid == CMD_ID) == len(gw["t"])
    assert np.allclose(np.diff([t for t, _ in mot]), CODEC.cycle_time(MOTOR_COMMAND_FRAME))
    assert r.counters["plant_node"]["motor_commands_rejected"] == 0
    assert r.evaluation["sae_criteria"]["em_consumed_kj"] > 0


def test_passive_esc_and_stale_inputs_command_zero_machine_torque():
    # no ESC: every 0x3A1 carries zero torque
    _, seen = _run("none")
    mot = _torques(seen)
    assert mot and all(t == (0.0,) * 4 for _, t in mot)
    # the gyro frame lost during the intervention: passive, and zero torque, while it is stale
    clean, clean_seen = _clean()
    active_t = clean.gateway["t"][clean.gateway["active"]]
    t0 = float(active_t.min()) + 0.1
    r, seen = _run(faults=(f"drop:0x0D0@{t0:.3f}-{t0 + 0.3:.3f}",))
    gw = r.gateway
    passive = gw["control_mode"] == 0
    stale_window = (gw["t"] > t0 + 0.05) & (gw["t"] < t0 + 0.3)
    assert passive[stale_window].all()
    mot = dict(_torques(seen))
    assert all(mot[round(t, 9)] == (0.0,) * 4 for t in gw["t"][passive])
    assert any(any(x != 0.0 for x in v) for v in mot.values())     # it did command torque otherwise
    # the safe state of the controller itself
    assert passive_command("x").motor_torque == (0.0,) * 4


def test_the_gateway_stopped_leaves_the_machines_at_zero_torque_within_the_timeout():
    clean, _ = _clean()
    tr = clean.truth
    em = np.abs(np.array([tr[f"em_torque_{w}"] for w in WHEELS])).max(axis=0)
    t_stop = float(tr["t"][np.argmax(em)])          # when the machines work hardest
    m = load_vehicle(CAR).motors
    r, seen = _run(faults=(f"stop:0x3A0,0x3A1,0x3B0@{t_stop:.3f}",))
    tr = r.truth
    em = np.array([tr[f"em_torque_{w}"] for w in WHEELS]).T
    assert np.abs(em[np.abs(tr["t"] - t_stop) < 0.003]).max() > 100.0     # it was working
    last = max(t for t, fid, _ in seen if fid == MOT_ID)
    assert last < t_stop + 1e-9
    bound = last + m.command_timeout + 2e-3 + m.max_torque / m.rate_limit + 20 * m.lag
    assert np.all(np.abs(em[tr["t"] >= bound]) < 1e-3)
    nonzero = tr["t"][np.abs(em).max(axis=1) >= 1e-3]
    print(f"machines at zero torque {nonzero.max() - last:.4f} s after the last 0x3A1 "
          f"(timeout {m.command_timeout} s, bound {bound - last:.3f} s)")


def test_the_measured_machine_torque_is_no_input_stopping_0x120_changes_no_command():
    """The allocation uses its own actuator model, not 0x120; no controller declares it."""
    _, clean = _clean()
    _, stopped = _run(faults=(f"stop:0x{CODEC.frame_id(MOTOR_STATUS_FRAME):03X}",))
    assert any(fid == MOT_ID and data[:6] != bytes(6) for _, fid, data in clean)
    assert stopped == clean


def test_a_car_without_machines_gets_the_brakes_only_allocator_and_no_0x3a1():
    veh = ControllerVehicleParams.from_toml(load_vehicle("suv-thesis").source)
    assert not veh.has_motors
    c = make_controller("yaw-rate", veh)
    assert c._blender(0.005) is None
    motor_car = ControllerVehicleParams.from_toml(load_vehicle(CAR).source)
    assert motor_car.has_motors and make_controller("yaw-rate", motor_car)._blender(0.005) is not None
    _, seen = _run(vehicle="suv-thesis")
    assert seen and not any(fid == MOT_ID for _, fid, _ in seen)


@pytest.mark.parametrize("algorithm", ["lateral-force", "combined"])
def test_every_esc_blends_on_the_motor_car(algorithm):
    r, _ = _run(algorithm)
    tr = r.truth
    assert r.to_dict()["interventions"] >= 1
    assert np.abs(np.array([tr[f"em_torque_{w}"] for w in WHEELS])).max() > 50.0
