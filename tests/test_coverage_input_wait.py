"""A live run's coverage (`rcp-gateway run`) leaves out the wait for the plant's first complete
set of inputs (runtime.coverage.InputWait) and says how long it waited; a gap after the inputs
arrived is still missing inputs."""
from __future__ import annotations

import json
import threading
import time
import uuid
from collections import Counter
from types import SimpleNamespace

import can
import pytest

from rcp_gateway.cli import main as cli
from rcp_gateway.runtime.coverage import InputWait, coverage_summary, gateway_coverage
from rcp_gateway.wire.fuzz import Scenario

FRAMES = ("A", "B")


def _fake_gateway():
    """What gateway_coverage and InputWait read of a Gateway, driven by hand."""
    return SimpleNamespace(snapshot=SimpleNamespace(expected=FRAMES, received_at={}),
                           counters=SimpleNamespace(cycles=0), config=SimpleNamespace(period=0.005),
                           interventions={"yaw-rate": None, "none": None},
                           fault_cycles={"yaw-rate": Counter(), "none": Counter()})


def _cycle(gw, wait, received=(), fault=None):
    gw.snapshot.received_at.update(dict.fromkeys(received, 0.0))
    gw.counters.cycles += 1
    if fault:
        gw.fault_cycles["yaw-rate"][fault] += 1
    wait.observe(gw)


def test_cycles_before_the_first_complete_inputs_are_left_out_and_a_later_gap_counts():
    gw, wait = _fake_gateway(), InputWait()
    for _ in range(300):                      # nothing yet
        _cycle(gw, wait, fault="stale_yaw_rate")
    for _ in range(50):                       # A only: still waiting (B's sensor not yet sending)
        _cycle(gw, wait, ("A",), fault="stale_wheel_speed")
    assert not wait.complete and wait.cycles == 350
    _cycle(gw, wait, ("B",))                  # the first complete set: this cycle counts
    assert wait.complete and wait.cycles == 350 and wait.waited_s == 1.75
    for _ in range(649):
        _cycle(gw, wait)
    cov = gateway_coverage(gw, wait)["yaw-rate"]
    assert cov["status"] == "covered" and cov["coverage"] == 1.0 and cov["cycles"] == 650
    assert cov["safe_state_s"] == {} and cov["waited_for_inputs_s"] == 1.75
    # the same run counted without the wait (what a live run reported before): partial
    assert gateway_coverage(gw, None) == {n: coverage_summary(1000, gw.fault_cycles[n], 0.005)
                                           for n in gw.interventions}
    assert gateway_coverage(gw, None)["yaw-rate"]["status"] == "partial"
    for _ in range(100):                      # a gap after the inputs arrived: missing
        _cycle(gw, wait, fault="stale_yaw_rate")
    cov = gateway_coverage(gw, wait)["yaw-rate"]
    assert cov["cycles"] == 750 and cov["covered_cycles"] == 650 and cov["status"] == "partial"
    assert cov["safe_state_s"] == {"stale_yaw_rate": 0.5}
    assert "waited 1.75 s (350 cycles) for the first inputs" in wait.describe()


def test_inputs_that_never_come_complete_are_uncovered():
    gw, wait = _fake_gateway(), InputWait()
    for _ in range(200):
        _cycle(gw, wait, ("A",), fault="stale_wheel_speed")
    cov = gateway_coverage(gw, wait)["yaw-rate"]
    assert cov["status"] == "uncovered" and cov["cycles"] == 0
    assert wait.describe().startswith("no complete set of inputs in 1.00 s")


def test_a_gateway_without_a_wait_counts_every_cycle():
    gw = _fake_gateway()
    gw.counters.cycles = 10
    gw.fault_cycles["yaw-rate"]["stale_yaw_rate"] = 3
    assert gateway_coverage(gw)["yaw-rate"] == coverage_summary(10, {"stale_yaw_rate": 3}, 0.005)


class LateFeeder(threading.Thread):
    """A plant on the virtual bus: every input frame each 10 ms, from `start_s` after the
    gateway's first 0x3A0 on, none in [gap_from_s, gap_to_s) of that time, until stopped."""

    def __init__(self, channel: str, start_s: float, gap=None):
        super().__init__(daemon=True)
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.start_s, self.gap = start_s, gap
        self.stop = threading.Event()
        self.sent = 0
        self.error = None

    def run(self):
        try:
            scenario = Scenario(speed=25.0, steering_deg=0.0, yaw_rate_dps=0.0)
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline and not self.stop.is_set():
                m = self.bus.recv(timeout=0.1)
                if m is not None and m.arbitration_id == 0x3A0:
                    break
            t0 = time.monotonic()
            k = 0
            while not self.stop.is_set():
                t = time.monotonic() - t0
                if t >= self.start_s and not (self.gap and self.gap[0] <= t < self.gap[1]):
                    for msg in scenario.frames(k, time.time()):
                        self.bus.send(msg)
                    self.sent += 1
                    k += 1
                self.stop.wait(0.01)
                while self.bus.recv(timeout=0.0) is not None:
                    pass
        except Exception as err:  # noqa: BLE001 - reported by the test
            self.error = err


def _live_run(tmp_path, capsys, start_s, gap=None, duration=3.0):
    channel = f"input-wait-{uuid.uuid4().hex[:8]}"
    out_json = tmp_path / "run.json"
    feeder = LateFeeder(channel, start_s, gap)
    feeder.start()
    try:
        rc = cli.main(["run", "-i", "virtual", "-c", channel, "--algorithm", "yaw-rate", "--duration", str(duration),
                       "--status-every", "0", "--json", str(out_json)])
    finally:
        feeder.stop.set()
        feeder.join(timeout=30)
        feeder.bus.shutdown()
    out = capsys.readouterr().out
    assert feeder.error is None and rc == 0 and feeder.sent > 50, out
    return json.loads(out_json.read_text()), out


def test_live_run_with_a_late_plant_is_covered_and_says_how_long_it_waited(tmp_path, capsys):
    data, out = _live_run(tmp_path, capsys, start_s=1.2)
    yr = data["interventions"]["yaw-rate"]
    assert yr["status"] == "covered", (yr, out)
    wait = data["input_wait"]
    assert wait["complete"] and 1.0 < wait["waited_s"] < 2.5, wait
    assert f"waited {wait['waited_s']:.2f} s ({wait['cycles']} cycles) for the first inputs" in out
    assert "interventions=yaw-rate:0" in out and "(partial" not in out


def test_live_run_with_a_gap_after_the_inputs_arrived_is_partial(tmp_path, capsys):
    data, out = _live_run(tmp_path, capsys, start_s=0.5, gap=(1.2, 1.8))
    yr = data["interventions"]["yaw-rate"]
    assert yr["status"] == "partial", (yr, out)
    assert sum(yr["safe_state_s"].values()) >= 0.4, yr          # the gap's 0.6 s, less the timeouts
    assert data["input_wait"]["complete"] and data["input_wait"]["waited_s"] >= 0.3
    assert "(partial" in out
