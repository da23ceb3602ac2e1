"""Lockstep closed loop: the gateway and the plant on one virtual bus, every frame encoded and decoded.

These runs are the project's headline numbers; they are printed beside the thesis'
(run pytest with -s to see them) and asserted only on what the mission requires:
no control fails FMVSS 126 at 270 deg, both ESCs pass, runs are deterministic, and
faults drive the system to its safe state.
"""
import json
import math

import numpy as np
import pytest

from rcp_gateway.evaluation.thesis import THESIS_RESULTS
from rcp_gateway.lockstep.report import format_beside_thesis
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.codec import MOTOR_STATUS_FRAME, WHEELS, Codec, ControlMode
from rcp_gateway.wire.own_frames import frames_sent_in


def swd(algorithm, **kw):
    return simulate("sine-with-dwell", algorithm, maneuver_params={"amplitude_deg": 270.0}, **kw)


@pytest.fixture(scope="module")
def swd_runs():
    return {name: swd(name, seed=1)
            for name in ("none", "yaw-rate", "lateral-force")}


def test_sine_with_dwell_270_no_control_fails_and_both_escs_pass(swd_runs):
    print("\n" + format_beside_thesis(swd_runs, THESIS_RESULTS))
    none = swd_runs["none"].to_dict()["fmvss126"]
    assert not none["pass"], "the uncontrolled SUV must fail the 270 deg Sine with Dwell"
    for name in ("yaw-rate", "lateral-force"):
        fm = swd_runs[name].to_dict()["fmvss126"]
        assert fm["pass"], f"{name} ESC fails FMVSS 126: {fm}"
        assert swd_runs[name].to_dict()["interventions"] >= 1


def test_no_control_commands_nothing_and_escs_brake(swd_runs):
    none = swd_runs["none"]
    assert all(np.all(none.gateway[f"target_pressure_{w}_bar"] == 0.0) for w in WHEELS)
    assert np.all(none.gateway["control_mode"] == int(ControlMode.PASSIVE))
    assert none.interventions["none"]["count"] == 0
    for name in ("yaw-rate", "lateral-force"):
        gw = swd_runs[name].gateway
        peak = max(np.max(gw[f"target_pressure_{w}_bar"]) for w in WHEELS)
        assert peak > 5.0
        # the HCU really built pressure from the frames it received
        assert max(np.max(swd_runs[name].truth[f"wheel_pressure_{w}_bar"]) for w in WHEELS) > 5.0


def test_every_frame_went_through_the_codec(swd_runs):
    r = swd_runs["yaw-rate"]
    c = r.counters
    cycles = c["gateway"]["cycles"]
    # 0x3A0 + status each cycle, GW_Reference every 4: every frame of the DBC's gateway node
    assert c["gateway"]["frames_sent"] == sum(frames_sent_in(cycles, 200.0).values())
    assert c["plant_node"]["commands_received"] >= cycles - 2  # all but the last in flight
    assert c["gateway"]["frames_rejected"] == 0
    assert c["plant_node"]["commands_rejected"] == 0
    # every sensor frame at its DBC cycle time reached the gateway
    codec = Codec()
    plant_frames = [f for f in codec.frames_not_sent_by("GW") if f != MOTOR_STATUS_FRAME]  # no machines on this car
    per_s = sum(1.0 / codec.cycle_time(f) for f in plant_frames)
    expected = per_s * r.timing["simulated_s"]
    assert abs(c["gateway"]["frames_received"] - expected) <= 0.01 * expected + len(plant_frames)
    # all but the last tick's frames, still in flight when the run ended
    assert 0 <= c["plant_node"]["frames_sent"] - c["gateway"]["frames_received"] <= len(plant_frames)


def test_same_seed_gives_identical_json_apart_from_timing():
    a = swd("lateral-force", seed=7, shadows=("yaw-rate",))
    b = swd("lateral-force", seed=7, shadows=("yaw-rate",))
    da, db = a.to_dict(), b.to_dict()
    da.pop("timing"), db.pop("timing")
    assert json.dumps(da, sort_keys=True, default=float) == json.dumps(db, sort_keys=True, default=float)
    for k in a.truth:
        assert np.array_equal(a.truth[k], b.truth[k]), k
    c = swd("lateral-force", seed=8, shadows=("yaw-rate",))
    assert not np.array_equal(a.truth["yaw_rate"], c.truth["yaw_rate"]), "the seed must reach the sensor noise"


def test_shadow_commands_nothing():
    """The shadow's decisions are logged; only the active algorithm's pressures reach the HCU."""
    r = swd("none", shadows=("yaw-rate",), seed=1)
    assert r.interventions["yaw-rate"]["count"] >= 1
    assert max(np.max(r.truth[f"wheel_pressure_{w}_bar"]) for w in WHEELS) == 0.0
    assert not r.to_dict()["fmvss126"]["pass"]


def _silence(frame_names, after):
    """A tick hook that makes the plant node stop sending some frames from `after` on."""
    def hook(t, node, gateway):
        if t >= after and not getattr(hook, "done", False):
            node.frames = tuple(f for f in node.frames if f not in frame_names)
            hook.done = True
    return hook


def test_sensor_dropout_drives_the_gateway_passive_within_the_timeout():
    stop_at = 2.0     # mid-maneuver: the ESC is intervening around here
    r = swd("yaw-rate", seed=1,
                 tick_hooks=(_silence({"IMU_YawRateAccel"}, stop_at),))
    gw = r.gateway
    t = gw["t"]
    timeout = 4 * 0.010 + 0.005          # 4 cycle times of the 10 ms frame + one gateway period
    after = t >= stop_at + timeout + 0.005
    assert np.all(gw["control_mode"][after] == int(ControlMode.PASSIVE))
    assert all(np.all(gw[f"target_pressure_{w}_bar"][after] == 0.0) for w in WHEELS)
    # it went passive because of the stale yaw rate, and the status frame said so
    assert r.counters["gateway"]["faults"].get("stale_yaw_rate", 0) > 0
    # and the HCU followed: pressure released after its own dead time + lag
    late = r.truth["t"] >= stop_at + timeout + 0.3
    assert max(np.max(r.truth[f"wheel_pressure_{w}_bar"][late]) for w in WHEELS) < 1.0


def test_gateway_recovers_when_frames_return():
    every_frame = []

    def gap(t, node, gateway):
        every_frame[:] = every_frame or node.frames
        node.frames = tuple(f for f in every_frame if f != "WHL_SPD") if 1.0 <= t < 1.3 else tuple(every_frame)
    r = swd("yaw-rate", seed=1, tick_hooks=(gap,))
    gw = r.gateway
    in_gap = (gw["t"] > 1.1) & (gw["t"] < 1.3)
    assert np.all(gw["control_mode"][in_gap] == int(ControlMode.PASSIVE))
    assert r.counters["gateway"]["faults"].get("stale_wheel_speed", 0) > 0
    # fresh frames again: the ESC works and the maneuver still passes
    assert r.to_dict()["fmvss126"]["pass"]
    assert np.any(gw["control_mode"][gw["t"] > 1.4] == int(ControlMode.PRESSURE_CONTROL))


def test_killed_gateway_hcu_releases_within_its_command_timeout():
    """The gateway falls silent mid-intervention: the HCU must release by itself."""
    state = {}

    def kill(t, node, gateway):
        # the first time the HCU holds real pressure, cut the gateway off the bus for good
        if "t_kill" not in state and max(node.plant.truth()[f"wheel_pressure_{w}_bar"] for w in WHEELS) > 10.0:
            state["t_kill"] = t
            gateway.bus.send = lambda *a, **k: None
    r = swd("yaw-rate", seed=1, tick_hooks=(kill,))
    t_kill = state["t_kill"]
    tr = r.truth
    # command timeout 50 ms, then the HCU's release rate: below 1 bar well within 0.3 s
    late = tr["t"] > t_kill + 0.05 + 0.3
    assert max(np.max(tr[f"wheel_pressure_{w}_bar"][late]) for w in WHEELS) < 1.0
    still = (tr["t"] > t_kill) & (tr["t"] < t_kill + 0.04)
    assert max(np.max(tr[f"wheel_pressure_{w}_bar"][still]) for w in WHEELS) > 1.0, \
        "before the timeout the HCU still holds the last command"


def test_corrupted_command_frames_are_rejected_by_the_plant_not_obeyed():
    """0x3A0 with a reserved bit set is not a valid command: the HCU ignores it and times out."""
    def corrupt(t, node, gateway, _orig={}):
        if "send" not in _orig:
            _orig["send"] = gateway.bus.send
            def send(msg, timeout=None):
                if msg.arbitration_id == 0x3A0 and msg.timestamp > 1.5:
                    msg = msg.__class__(arbitration_id=msg.arbitration_id, is_extended_id=False,
                                        data=bytes([msg.data[0], msg.data[1] | 0x80, *msg.data[2:]]),
                                        timestamp=msg.timestamp)
                _orig["send"](msg, timeout)
            gateway.bus.send = send
    r = swd("yaw-rate", seed=1, tick_hooks=(corrupt,))
    assert r.counters["plant_node"]["commands_rejected"] > 0
    late = r.truth["t"] > 1.5 + 0.05 + 0.3
    assert max(np.max(r.truth[f"wheel_pressure_{w}_bar"][late]) for w in WHEELS) < 1.0
