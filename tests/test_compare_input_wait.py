"""Offline `compare` leaves out the wait for the log's first complete set of inputs, as a live
run does (runtime.coverage.InputWait, the same object): a recording whose yaw-rate sensor starts
0.5 s after its other ECUs is covered offline as live (the same figure; was: partial offline),
a gap after every frame arrived is still partial, and a log that never carries a complete set
is counted from its first frame as before."""
from __future__ import annotations

import threading
import time
import uuid
from pathlib import Path

import can
import can.interfaces.virtual as can_virtual
import pytest

from rcp_gateway.lockstep import compare as compare_module
from rcp_gateway.lockstep.compare import compare_log, compare_logs, format_log_comparison
from rcp_gateway.lockstep.listen import listen_only
from rcp_gateway.runtime.coverage import InputWait, coverage_summary
from rcp_gateway.wire.bus import BusConfig
from rcp_gateway.wire.fuzz import Scenario

IMU = 0x0D0        # IMU_YawRateAccel: the yaw rate
VERTICAL = 0x102   # HUB_VerticalForce: the yaw-rate controller does not need it
T0 = 1000.0


def _frames(end_s, late=IMU, late_from_s=0.0, gap=None):
    """Every input frame each 10 ms for end_s, the `late` frame only from late_from_s (None:
    never), none in the gap [gap[0], gap[1])."""
    scenario = Scenario(speed=25.0, steering_deg=0.0, yaw_rate_dps=0.0)
    out = []
    for k in range(int(round(end_s / 0.01))):
        t = k * 0.01
        if gap and gap[0] <= t < gap[1]:
            continue
        for msg in scenario.frames(k, T0 + t):
            if msg.arbitration_id == late and (late_from_s is None or t < late_from_s):
                continue
            out.append(msg)
    return out


def _write(path: Path, msgs) -> Path:
    path.write_text("".join(f"({m.timestamp:.6f}) can0 {m.arbitration_id:03X}#{m.data.hex().upper()}\n"
                            for m in msgs))
    return path


class _NoWait(InputWait):
    """A wait that never sees a complete set: compare as it counted before (from the first frame)."""

    def observe(self, gateway) -> None:
        self.cycles = gateway.counters.cycles


def _compare(path):
    res = compare_log(path, ("yaw-rate",)).to_dict()
    return res, res["algorithms"]["yaw-rate"]


def test_a_late_sensor_is_left_out_offline_and_reported(tmp_path):
    res, yr = _compare(_write(tmp_path / "late.log", _frames(2.5, late_from_s=0.5)))
    wait = res["input_wait"]
    assert wait["complete"] and 95 <= wait["cycles"] <= 101 and wait["waited_s"] == wait["cycles"] * 0.005, wait
    assert yr["status"] == "covered" and yr["coverage"] == 1.0 and yr["safe_state_s"] == {}, yr
    assert yr["fault_cycles"] == {}
    # the gateway ran every cycle of the log; coverage counts from the end of the wait
    assert yr["cycles"] == res["cycles"] - wait["cycles"] and yr["covered_cycles"] == yr["cycles"]
    # counted from the first frame (what compare reported before) it was partial
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(compare_module, "InputWait", _NoWait)
        before, old = _compare(tmp_path / "late.log")
    assert before["input_wait"]["complete"] is False
    assert old["status"] == "partial" and old["cycles"] == res["cycles"], old
    assert old["fault_cycles"]["stale_yaw_rate"] >= wait["cycles"] - 1
    assert (old["interventions"], old["episodes"]) == (yr["interventions"], yr["episodes"])
    data = compare_logs([tmp_path / "late.log"], ("yaw-rate",))
    assert data["totals"]["yaw-rate"]["covered"]["logs"] == 1
    text = format_log_comparison(data)
    assert (f"coverage: waited {wait['waited_s']:.2f} s ({wait['cycles']} cycles) for the first inputs "
            "(the log not yet carrying them all): not counted as missing") in text


def test_a_gap_after_every_input_arrived_is_partial(tmp_path):
    res, yr = _compare(_write(tmp_path / "gap.log", _frames(2.6, late_from_s=0.3, gap=(1.0, 1.6))))
    wait = res["input_wait"]
    assert wait["complete"] and 55 <= wait["cycles"] <= 61, wait
    assert yr["status"] == "partial", yr
    assert sum(yr["safe_state_s"].values()) >= 0.4, yr          # the gap's 0.6 s, less the timeouts
    assert yr["cycles"] == res["cycles"] - wait["cycles"]
    assert yr["covered_cycles"] == yr["cycles"] - sum(yr["fault_cycles"].values())


def test_a_log_that_never_completes_counts_from_the_first_frame(tmp_path):
    # a frame the yaw-rate controller does not need never comes: the set is never complete,
    # every cycle counts as before (and the missing frame costs yaw-rate nothing)
    res, yr = _compare(_write(tmp_path / "never.log", _frames(1.8, late=VERTICAL, late_from_s=None)))
    wait = res["input_wait"]
    assert wait == {"waited_s": round(res["cycles"] * 0.005, 9), "cycles": res["cycles"], "complete": False}
    assert yr["cycles"] == res["cycles"] and yr["status"] == "covered"
    # the old figure: every cycle and every safe-state cycle of the gateway
    old = coverage_summary(res["cycles"], yr["fault_cycles"], 0.005)
    assert (yr["coverage"], yr["covered_cycles"], yr["safe_state_s"]) == (
        old["coverage"], old["covered_cycles"], old["safe_state_s"])
    text = format_log_comparison(compare_logs([tmp_path / "never.log"], ("yaw-rate",)))
    assert (f"coverage: no complete set of inputs in the log ({res['cycles']} cycles): not every "
            "expected frame is in it; counted from the first frame") in text


def test_a_log_complete_from_its_first_cycle_is_as_before(tmp_path):
    res, yr = _compare(_write(tmp_path / "full.log", _frames(1.0)))
    assert res["input_wait"] == {"waited_s": 0.0, "cycles": 0, "complete": True}
    assert yr["cycles"] == res["cycles"]
    assert "coverage: " not in format_log_comparison(compare_logs([tmp_path / "full.log"], ("yaw-rate",))).replace(
        "coverage 100.0 %", "").replace("; coverage ", "")


class Player(threading.Thread):
    """The log's frames on a virtual bus at their own pace, once the gateway's bus is open."""

    def __init__(self, channel, msgs):
        super().__init__(daemon=True)
        self.channel, self.msgs = channel, msgs
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.sent = 0
        self.error = None

    def run(self):
        try:
            deadline = time.monotonic() + 60
            while len(can_virtual.channels.get(self.channel, ())) < 2 and time.monotonic() < deadline:
                time.sleep(0.005)
            w0 = time.monotonic()
            for m in self.msgs:
                delay = (m.timestamp - T0) - (time.monotonic() - w0)
                if delay > 0:
                    time.sleep(delay)
                self.bus.send(can.Message(arbitration_id=m.arbitration_id, data=m.data, is_extended_id=False))
                self.sent += 1
        except Exception as err:  # noqa: BLE001 - reported by the test
            self.error = err
        finally:
            self.bus.shutdown()


def test_a_late_sensor_gives_the_same_coverage_offline_and_live(tmp_path):
    msgs = _frames(2.5, late_from_s=0.5)
    res, offline = _compare(_write(tmp_path / "late.log", msgs))
    channel = f"compare-wait-{uuid.uuid4().hex[:8]}"
    player = Player(channel, msgs)
    player.start()
    data = listen_only(BusConfig("virtual", channel), ("yaw-rate",), duration=10.0, status_every=0,
                       idle_exit=0.4, out=None)
    player.join(timeout=30)
    assert player.error is None and player.sent == len(msgs), player.error
    live = data["logs"][0]["algorithms"]["yaw-rate"]
    assert "input_wait" not in data["logs"][0] and data["input_wait"]["complete"]   # live: at the top level
    # the same figure: covered, every counted cycle covered, offline and live
    assert offline["coverage"] == 1.0 and offline["status"] == "covered", offline
    assert live["status"] == "covered" and live["coverage"] == offline["coverage"], live
    # the waits agree to a few cycles (live, the cycle grid is not aligned to the frames)
    assert abs(data["input_wait"]["waited_s"] - res["input_wait"]["waited_s"]) < 0.1, (data["input_wait"],
                                                                                       res["input_wait"])
    assert live["interventions"] == offline["interventions"] == 0
