"""The motor torque frames on the bus (0x3A1 command, 0x120 measured torque), in lockstep.

A sender on the lockstep bus commands the in-wheel machines of suv-in-wheel-motors through
0x3A1 (encoded by the codec, E2E counter and CRC) and then falls silent: the machines must
follow while it talks and release to zero torque within their command timeout plus the ramp
down at their rate limit (the same rule as the HCU's release). The plant answers with 0x120.
"""
from __future__ import annotations

import itertools

import numpy as np
import pytest

from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.bus import INPROCESS, BusConfig, open_bus
from rcp_gateway.wire.codec import MOTOR_COMMAND_FRAME, MOTOR_STATUS_FRAME, WHEELS, Codec
from sim_plant.params import load_vehicle

_ids = itertools.count()
TARGET = (300.0, -300.0, 120.0, -120.0)     # N m: a yaw moment from the machines, net drive 0


def _run(t_loss, duration=1.0, corrupt=False):
    channel = f"motor-frames-{next(_ids)}"
    codec = Codec()
    sender = open_bus(BusConfig(interface=INPROCESS, channel=channel), preserve_timestamps=True)
    listener = open_bus(BusConfig(interface=INPROCESS, channel=channel), preserve_timestamps=True)
    status_id = codec.frame_id(MOTOR_STATUS_FRAME)
    rec = {"t": [], "torque": [], "released": [], "status": []}
    counter = itertools.count()
    period = codec.cycle_time(MOTOR_COMMAND_FRAME)

    def hook(t, node, gateway):
        k = round(t / 1e-3)
        if t < t_loss and k % round(period / 1e-3) == 0:
            values = dict(zip((f"motor_target_torque_{w}" for w in WHEELS), TARGET))
            values["mot_counter"] = next(counter) % 16
            msg = codec.message(MOTOR_COMMAND_FRAME, values, timestamp=t)
            if corrupt:
                msg.data[7] ^= 0xFF                # a wrong CRC: the machines must not take it
            sender.send(msg)
        rec["t"].append(t)
        rec["torque"].append(node.plant.motor_torque)
        rec["released"].append(node.plant.motors_released)
        while (m := listener.recv(timeout=0.0)) is not None:
            if m.arbitration_id == status_id:
                rec["status"].append((t, codec.decode(m).values))

    try:
        result = simulate("straight", "none", vehicle="suv-in-wheel-motors",
                          maneuver_params={"speed_kph": 60.0, "duration": duration},
                          tick_hooks=(hook,), channel=channel,
                          # the gateway's own 0x3A1 (zero torque: no ESC) kept off the bus: this
                          # test's sender is the one commanding the machines
                          faults=(f"stop:0x{codec.frame_id(MOTOR_COMMAND_FRAME):03X}",))
    finally:
        sender.shutdown()
        listener.shutdown()
    return result, {k: np.array(v) if k != "status" else v for k, v in rec.items()}


def test_losing_the_motor_frame_releases_the_machines_to_zero_torque_within_the_timeout():
    t_loss = 0.5
    m = load_vehicle("suv-in-wheel-motors").motors
    result, rec = _run(t_loss)
    t, torque = rec["t"], rec["torque"]
    on = (t > 0.2) & (t < t_loss)
    assert np.allclose(torque[on], TARGET, atol=0.5)            # followed while the frame came
    assert not rec["released"][on].any()
    last_cmd = max(t[(t < t_loss) & (np.round(t / 1e-3) % 5 == 0)])
    # released exactly when the timeout has run out after the last valid frame (+1 ms: received next tick)
    first_released = t[(t > t_loss) & rec["released"]][0]
    assert last_cmd + m.command_timeout < first_released <= last_cmd + 1e-3 + m.command_timeout + 1e-3 + 1e-9
    # zero torque within the timeout + dead time + the ramp at the rate limit + the lag's tail
    bound = last_cmd + 1e-3 + m.command_timeout + 1e-3 + max(map(abs, TARGET)) / m.rate_limit + 20 * m.lag
    assert np.all(np.abs(torque[t >= bound]) < 1e-3)
    assert np.all(np.abs(torque[(t > t_loss) & (t < last_cmd + m.command_timeout)] - TARGET) < 0.5)  # not before
    c = result.counters["plant_node"]
    assert c["motor_commands_received"] == pytest.approx(t_loss / 0.005, abs=1)
    assert c["motor_commands_rejected"] == 0
    # the machines' energy is in the run's evaluation (eq. 26): the front-left drives, the
    # front-right regenerates
    sc = result.evaluation["sae_criteria"]
    assert sc["em_consumed_kj"] > 0 and sc["em_recuperated_kj"] > 0
    # 0x120 carries the measured torque at its cycle time
    st_t = np.array([s[0] for s in rec["status"]])
    assert len(st_t) == pytest.approx(1.0 / 0.010, abs=2)
    mid = [s[1] for s in rec["status"] if 0.3 < s[0] < 0.45]
    assert mid and all(abs(v["motor_torque_fl"] - TARGET[0]) <= 0.5 for v in mid)


def test_a_corrupted_motor_frame_is_not_obeyed():
    result, rec = _run(0.3, duration=0.4, corrupt=True)
    assert np.all(rec["torque"] == 0.0) and rec["released"].all()
    c = result.counters["plant_node"]
    assert c["motor_commands_received"] == 0 and c["motor_commands_rejected"] >= 55


def test_a_car_without_machines_neither_takes_nor_sends_motor_frames():
    channel = f"motor-frames-{next(_ids)}"
    codec = Codec()
    listener = open_bus(BusConfig(interface=INPROCESS, channel=channel), preserve_timestamps=True)
    seen = set()

    def hook(t, node, gateway):
        while (m := listener.recv(timeout=0.0)) is not None:
            seen.add(m.arbitration_id)
    try:
        result = simulate("straight", "none", maneuver_params={"speed_kph": 60.0, "duration": 0.2},
                          tick_hooks=(hook,), channel=channel)
    finally:
        listener.shutdown()
    assert codec.frame_id(MOTOR_STATUS_FRAME) not in seen and codec.frame_id("WHL_SPD") in seen
    assert result.evaluation["sae_criteria"]["em_energy_kj"] is None
    assert "electric machines" in result.evaluation["omitted"]["sae_criteria.em_energy_kj"]
    assert result.counters["plant_node"]["motor_commands_received"] == 0


def test_the_motor_frames_fit_the_bus_budget():
    from rcp_gateway.wire.budget import LOAD_LIMIT, bus_budget
    codec = Codec()
    rows = {r.name: r for r in bus_budget(codec)}
    assert rows[MOTOR_COMMAND_FRAME].cycle_time_s == 0.005 and rows[MOTOR_STATUS_FRAME].cycle_time_s == 0.010
    total = sum(r.bits_per_s for r in rows.values()) / 500_000
    without = sum(r.bits_per_s for r in bus_budget(codec, motors=False)) / 500_000
    assert total < LOAD_LIMIT
    assert total - without == pytest.approx(135 * (200 + 100) / 500_000)
