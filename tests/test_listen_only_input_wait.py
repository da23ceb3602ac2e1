"""`rcp-gateway run --listen-only` (lockstep.listen) leaves out the wait for the car's first
complete set of inputs, as `run` does (runtime.coverage.InputWait): a car whose yaw-rate sensor
starts sending 0.5 s after its other ECUs is covered (was: those 0.5 s counted as missing
inputs, partial), a gap after every frame arrived still counts (partial), and inputs that never
come complete count from the first frame as before. The car waits for the gateway's bus."""
from __future__ import annotations

import threading
import time
import uuid

import can
import can.interfaces.virtual as can_virtual

from rcp_gateway.lockstep.listen import listen_only
from rcp_gateway.wire.bus import BusConfig
from rcp_gateway.wire.fuzz import Scenario

IMU = 0x0D0   # IMU_YawRateAccel (checked below against the DBC's frames)
VERTICAL = 0x102   # HUB_VerticalForce: the yaw-rate controller does not need it


class Car(threading.Thread):
    """Every input frame each 10 ms from `start_s` to `end_s` after the gateway opened its bus,
    the `late` frame's only from `late_from_s` (None: never), none in the gap [gap_from_s, gap_to_s)."""

    def __init__(self, channel, start_s, end_s, late_from_s, gap=None, late=IMU):
        super().__init__(daemon=True)
        self.channel = channel
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.start_s, self.end_s, self.late_from_s, self.gap, self.late = start_s, end_s, late_from_s, gap, late
        self.sent = 0
        self.error = None

    def run(self):
        try:
            scenario = Scenario(speed=25.0, steering_deg=0.0, yaw_rate_dps=0.0)
            names = [m.arbitration_id for m in scenario.frames(0, 0.0)]
            assert self.late in names, [hex(i) for i in names]
            deadline = time.monotonic() + 60       # the gateway's bus on the channel (its start-up takes a while)
            while len(can_virtual.channels.get(self.channel, ())) < 2 and time.monotonic() < deadline:
                time.sleep(0.005)
            t0, k = time.monotonic(), 0
            while (t := time.monotonic() - t0) < self.end_s:
                if t >= self.start_s and not (self.gap and self.gap[0] <= t < self.gap[1]):
                    late = self.late_from_s is not None and t >= self.late_from_s
                    for msg in scenario.frames(k, time.time()):
                        if msg.arbitration_id != self.late or late:
                            self.bus.send(msg)
                            self.sent += 1
                    k += 1
                time.sleep(0.01)
        except Exception as err:  # noqa: BLE001 - reported by the test
            self.error = err
        finally:
            self.bus.shutdown()


def _listen(start_s, end_s, late_from_s, gap=None, late=IMU, idle_exit=0.4):
    channel = f"listen-wait-{uuid.uuid4().hex[:8]}"
    car = Car(channel, start_s, end_s, late_from_s, gap, late)
    car.start()
    data = listen_only(BusConfig("virtual", channel), ("yaw-rate",), duration=end_s + 5.0,
                       status_every=0, idle_exit=idle_exit, out=None)
    car.join(timeout=30)
    assert car.error is None and car.sent > 100, car.error
    return data, data["logs"][0]["algorithms"]["yaw-rate"]


def test_a_car_whose_sensor_starts_late_is_covered_and_the_wait_is_reported():
    data, yr = _listen(start_s=0.5, end_s=2.5, late_from_s=1.0)
    wait = data["input_wait"]
    assert wait["complete"] and 0.9 < wait["waited_s"] < 1.5, wait
    assert yr["status"] == "covered" and yr["coverage"] > 0.98, yr
    # the cycles counted: from the IMU's first frame to the last frame (1.5 s), not from the first frame
    assert yr["cycles"] * 0.005 < 1.5 + 0.15, (yr["cycles"], wait)


def test_a_gap_after_every_input_arrived_is_partial():
    data, yr = _listen(start_s=0.3, end_s=2.6, late_from_s=0.3, gap=(1.0, 1.6), idle_exit=1.0)
    assert data["input_wait"]["complete"]
    assert yr["status"] == "partial", yr
    assert sum(yr["safe_state_s"].values()) >= 0.4, yr        # the gap's 0.6 s, less the timeouts


def test_inputs_that_never_come_complete_count_from_the_first_frame():
    # a frame the yaw-rate controller does not need never comes: the set is never complete, the
    # window starts at the first frame, as before; that frame missing costs yaw-rate nothing
    data, yr = _listen(start_s=0.3, end_s=1.8, late_from_s=None, late=VERTICAL)
    assert data["input_wait"]["complete"] is False
    assert yr["status"] == "covered" and yr["cycles"] * 0.005 > 1.5 - 0.1, yr   # every cycle of the traffic
