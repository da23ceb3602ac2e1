"""Our IDs in a foreign log (issue 19, 3): 0x3A0/0x3B0 are the gateway's own only if they
decode strictly and behave like ours (cycle time, counter); else foreign, reported once."""
from __future__ import annotations

import math

import can
import numpy as np

from rcp_gateway.lockstep.compare import compare_log, format_log_comparison, summarize
from rcp_gateway.evaluation.maneuver import ideal_sine_with_dwell
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.codec import Codec
from rcp_gateway.wire.own_frames import gateway_output_ids, judge_gateway_frames

from test_maneuver_detect import _native_log

CODEC = Codec()


def _status(t, counter):
    return CODEC.message("GW_Status", {**{s: 0 for s in CODEC.signal_names("GW_Status")},
                                       "cycle_counter": counter % 65536}, t)


def _climate(t, k):
    return can.Message(timestamp=t, arbitration_id=0x3B0, is_extended_id=False,
                       data=bytes([0x80 | (k % 64), 0x22, 0, 0, 0, 0, 0, 0xFF]))


def test_our_status_frames_are_ours():
    v = judge_gateway_frames([_status(0.005 * k, k + 7) for k in range(100)], CODEC)[0x3B0]
    assert v.ours and v.frames_judged == 40 and "cycle counter counting" in v.reason


def test_frames_that_do_not_decode_are_foreign():
    v = judge_gateway_frames([_climate(0.1 * k, k) for k in range(20)], CODEC)[0x3B0]
    assert not v.ours and "does not decode under our DBC" in v.reason


def test_valid_frames_at_a_foreign_cycle_or_without_counting_are_foreign():
    slow = judge_gateway_frames([_status(0.1 * k, k) for k in range(20)], CODEC)[0x3B0]
    assert not slow.ours and "every 100.0 ms" in slow.reason
    frozen = judge_gateway_frames([_status(0.005 * k, 3) for k in range(50)], CODEC)[0x3B0]
    assert not frozen.ours and "cycle_counter" in frozen.reason
    few = judge_gateway_frames([_status(0.005 * k, k) for k in range(2)], CODEC)[0x3B0]
    assert not few.ours and "only 2 frame(s)" in few.reason


def test_a_recorded_gateway_is_ours_and_aligns_the_comparison(tmp_path):
    rec = []
    simulate("sine-with-dwell", "yaw-rate", maneuver_params={"amplitude_deg": 100, "speed_kph": 50},
             bus_listeners=(rec.append,))
    path = tmp_path / "own.log"
    with can.CanutilsLogWriter(str(path), channel="vcan0") as w:
        for m in rec:
            w.on_message_received(m)
    res = compare_log(path, ("yaw-rate",))
    assert res.aligned_to_status and res.output_frames["GW_Status"] > 100
    # every frame the DBC says the gateway sends, but the motor frame (a car without machines)
    assert {v["id"]: v["ours"] for v in res.gateway_id_verdicts} == \
        {f"0x{i:03X}": True for i in gateway_output_ids(CODEC) - {CODEC.frame_id("GW_MotorTorque")}}
    assert res.foreign_on_gateway_ids == {}


def test_another_cars_0x3b0_is_not_taken_for_our_status_frame(tmp_path):
    t = np.arange(0.0, 6.0, 0.005)
    base = _native_log(tmp_path / "car.log", ideal_sine_with_dwell(t - 1.0, 0.3), 10.0, 0.0 * t)
    lines = base.read_text().splitlines(keepends=True)
    lines += [f"({1000.0 + 0.1 * k + 0.003:.6f}) vcan0 3B0#{_climate(0, k).data.hex().upper()}\n"
              for k in range(60)]
    lines.sort(key=lambda ln: float(ln[1:ln.index(")")]))
    path = tmp_path / "car_with_climate.log"
    path.write_text("".join(lines))
    res = compare_log(path, ("yaw-rate",))
    assert not res.aligned_to_status                                   # not aligned to a stranger
    assert res.foreign_on_gateway_ids == {"0x3B0": 60} and "GW_Status" not in res.output_frames
    assert res.rejected == 0 and res.algorithms["yaw-rate"].status == "covered"
    table = format_log_comparison(summarize([res.to_dict()], ("yaw-rate",), 200.0, None))
    assert table.count("0x3B0: 60 frames of another sender on the gateway's GW_Status ID") == 1
    assert "aligned to the log GW_Status" not in table
    assert math.isfinite(res.algorithms["yaw-rate"].coverage["coverage"])


def _motor(t, counter):
    vals = {s: 0 for s in CODEC.signal_names("GW_MotorTorque")}
    return CODEC.message("GW_MotorTorque", {**vals, CODEC.counter_signal("GW_MotorTorque"): counter % 16}, t)


def test_the_motor_torque_frame_is_judged_as_the_others():
    # a car with electric machines: the gateway also sends 0x3A1 (E2E protected, alive counter)
    v = judge_gateway_frames([_motor(0.005 * k, k) for k in range(60)], CODEC)[0x3A1]
    assert v.ours and v.frames_judged == 40 and "alive counter counting" in v.reason
    stuck = judge_gateway_frames([_motor(0.005 * k, 5) for k in range(60)], CODEC)[0x3A1]
    assert not stuck.ours and "counts up by one in only 0 %" in stuck.reason
    other = [can.Message(timestamp=0.005 * k, arbitration_id=0x3A1, is_extended_id=False, data=bytes(8))
             for k in range(60)]                                      # another node's frame on 0x3A1
    assert not judge_gateway_frames(other, CODEC)[0x3A1].ours


def test_a_motor_cars_recording_drops_all_the_gateway_frames_on_replay(tmp_path):
    from rcp_gateway.logs.player import own_gateway_ids
    rec = []
    simulate("sine-with-dwell", "yaw-rate", vehicle="suv-in-wheel-motors",
             maneuver_params={"amplitude_deg": 100, "speed_kph": 50}, bus_listeners=(rec.append,))
    assert any(m.arbitration_id == 0x3A1 for m in rec)
    path = tmp_path / "motors.log"
    with can.CanutilsLogWriter(str(path), channel="vcan0") as w:
        for m in rec:
            w.on_message_received(m)
    drop, verdicts = own_gateway_ids(path)
    assert drop == gateway_output_ids(CODEC) and 0x3A1 in drop, {i: str(v) for i, v in verdicts.items()}
    res = compare_log(path, ("yaw-rate",))
    assert {v["id"]: v["ours"] for v in res.gateway_id_verdicts} == {f"0x{i:03X}": True for i in drop}
    assert res.output_frames["GW_MotorTorque"] > 100 and res.foreign_on_gateway_ids == {}
