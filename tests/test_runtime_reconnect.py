"""The gateway when its bus goes away and comes back, without a kernel: a fake SocketCAN.

`FakeLink` is the interface (up or down) and `FakeSocketcanBus` one socket on it, raising
what python-can's socketcan bus raises (checked in the guest by
tests/vcan/test_vcan_process_faults.py): send on a down interface ->
CanOperationError(ENETDOWN); the first recv after the interface went down ->
CanOperationError(ENETDOWN), later ones just time out; a socket opened while it is down
reports ENETDOWN once too; after `up` the same socket works again; a shut-down bus -> ValueError (fd -1).

The closed-loop tests run the real gateway, controller and plant node in lockstep
(SimulatedClock) on that link, with the real-time loop's Reconnector polled every cycle.
"""
from __future__ import annotations

import errno
import io
import math
from collections import deque

import can
import pytest

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime import realtime
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.gateway import BUS_DOWN_FAULT, Gateway, GatewayConfig, is_link_down
from rcp_gateway.runtime.realtime import Reconnector, run_realtime
from rcp_gateway.wire.bus import BusConfig
from rcp_gateway.wire.codec import COMMAND_FRAME, STATUS_FRAME, Codec, ControlMode
from rcp_gateway.wire.own_frames import frames_sent_in
from sim_plant.maneuvers import make_maneuver
from sim_plant.node import PlantNode
from sim_plant.params import load_vehicle
from sim_plant.plant import Plant, PlantConfig

CODEC = Codec()
CMD_ID, STATUS_ID = CODEC.frame_id(COMMAND_FRAME), CODEC.frame_id(STATUS_FRAME)
def _frames_in(cycles: int, rate_hz: float = GatewayConfig().rate_hz) -> int:
    """The gateway's frames in its first `cycles` cycles, by the DBC (wire.own_frames: every
    frame of its node, on a car without machines)."""
    return sum(frames_sent_in(cycles, rate_hz, CODEC).values())


FIRST_CYCLE = _frames_in(1)       # every one of them goes out in the first cycle


STALE_BITS = ("fault_steering_stale", "fault_yaw_rate_stale", "fault_wheel_speed_stale",
              "fault_hub_force_stale", "fault_pressure_stale")


class FakeLink:
    """One CAN interface: its state and every frame that crossed it (t, sender, msg)."""
    made: list["FakeLink"] = []

    def __init__(self, clock=None):
        self.up = True
        self.sockets: list[FakeSocketcanBus] = []
        self.wire: list[tuple[float, str, can.Message]] = []
        self.clock = clock
        FakeLink.made.append(self)

    def set_up(self, up: bool) -> None:
        if self.up and not up:
            for s in self.sockets:
                s.pending_error = True     # the kernel sets sk_err = ENETDOWN on every socket
        self.up = up

    def open(self, name: str = "gw") -> "FakeSocketcanBus":
        return FakeSocketcanBus(self, name)


class FakeSocketcanBus(can.BusABC):
    def __init__(self, link: FakeLink, name: str):
        super().__init__(channel="fake0")
        self.link, self.name = link, name
        self.queue: deque[can.Message] = deque()
        self.pending_error = not link.up   # bound while down: ENETDOWN once
        self.closed = False
        self.send_calls = 0
        link.sockets.append(self)

    def send(self, msg, timeout=None):
        self.send_calls += 1
        if self.closed:
            raise ValueError("file descriptor cannot be a negative integer (-1)")
        if not self.link.up:
            raise can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN)
        self.link.wire.append((self.link.clock.now() if self.link.clock else 0.0, self.name, msg))
        for s in self.link.sockets:
            if s is not self and not s.closed:
                s.queue.append(msg)

    def _recv_internal(self, timeout):
        if self.closed:
            raise ValueError("file descriptor cannot be a negative integer (-1)")
        if self.pending_error:
            self.pending_error = False
            raise can.CanOperationError("Error receiving: Network is down", errno.ENETDOWN)
        return (self.queue.popleft() if self.queue else None), False

    def shutdown(self):
        self.closed = True
        super().shutdown()


@pytest.fixture(autouse=True)
def _close_fake_buses():
    yield
    for link in FakeLink.made:
        for s in link.sockets:
            if not s.closed:
                s.shutdown()
    FakeLink.made.clear()


# -- the error classification -------------------------------------------------------------------
def test_link_errors_are_told_from_a_full_queue():
    assert is_link_down(can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN))
    assert is_link_down(can.CanOperationError("Failed to transmit: No such device", errno.ENODEV))
    assert is_link_down(can.CanOperationError("Failed to transmit: No such device or address", errno.ENXIO))
    assert not is_link_down(can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS))
    assert not is_link_down(can.CanOperationError("Transmit buffer full"))   # python-can's own, no errno


class _NoBuffers(FakeSocketcanBus):
    def send(self, msg, timeout=None):
        self.send_calls += 1
        raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)


def test_a_full_queue_is_retried_and_is_not_a_lost_link():
    link = FakeLink()
    bus = _NoBuffers(link, "gw")
    gw = Gateway(bus, CODEC, GatewayConfig(send_retries=3), SimulatedClock())
    gw.cycle(0.0)
    assert bus.send_calls == FIRST_CYCLE * 4    # every frame of the cycle, each tried 1 + 3 times
    assert gw.counters.send_errors == FIRST_CYCLE and gw.counters.send_retries == 3 * FIRST_CYCLE
    assert not gw.bus_down and gw.counters.bus_down == 0


def test_link_down_on_send_is_not_retried_and_silences_the_gateway():
    link = FakeLink()
    bus = link.open()
    gw = Gateway(bus, CODEC, GatewayConfig(send_retries=3), SimulatedClock())
    gw.cycle(0.0)
    assert gw.counters.frames_sent == FIRST_CYCLE
    link.set_up(False)
    bus.pending_error = False                   # as if the recv error had gone unread: send finds it
    calls = bus.send_calls
    gw.cycle(0.005)
    assert bus.send_calls == calls + 1          # one try, no retries, status frame not attempted
    assert gw.bus_down and gw.counters.bus_down == 1 and gw.counters.send_errors == 1
    assert "Network is down" in gw.bus_down_reason
    for k in range(2, 50):                      # no reconnect: nothing is sent, nothing raises
        cmd = gw.cycle(0.005 * k)
        assert cmd.control_mode == ControlMode.PASSIVE and cmd.fault == BUS_DOWN_FAULT
        assert max(cmd.target_pressure_bar) == 0.0
    assert bus.send_calls == calls + 1 and gw.counters.send_errors == 1 and gw.counters.bus_down == 1
    assert gw.counters.faults[BUS_DOWN_FAULT] == 48


def test_link_down_seen_on_receive_enters_the_safe_state():
    link = FakeLink()
    bus = link.open()
    gw = Gateway(bus, CODEC, GatewayConfig(), SimulatedClock())
    gw.cycle(0.0)
    link.set_up(False)                          # the gateway's next recv raises ENETDOWN
    sent = len(link.wire)
    assert gw.cycle(0.005).fault == BUS_DOWN_FAULT
    assert gw.bus_down and len(link.wire) == sent and bus.send_calls == FIRST_CYCLE


def test_listen_only_gateway_is_back_when_frames_come_in_again():
    link = FakeLink()
    bus, other = link.open(), link.open("plant")
    gw = Gateway(bus, CODEC, GatewayConfig(transmit=False), SimulatedClock())
    link.set_up(False)
    gw.cycle(0.0)
    assert gw.bus_down
    link.set_up(True)
    gw.cycle(0.005)
    assert gw.bus_down                          # nothing came in yet: still down
    other.send(CODEC.message("SAS_Steering", {s: 0.0 for s in CODEC.signal_names("SAS_Steering")}, 0.01))
    gw.cycle(0.010)
    assert not gw.bus_down and gw.counters.bus_down == 1 and bus.send_calls == 0


def test_pending_frames_of_unknown_age_are_discarded_before_the_loop():
    link = FakeLink()
    bus, other = link.open(), link.open("plant")
    msg = CODEC.message("SAS_Steering", {s: 0.0 for s in CODEC.signal_names("SAS_Steering")}, 0.0)
    for _ in range(5):
        other.send(msg)
    gw = Gateway(bus, CODEC, GatewayConfig(), SimulatedClock())
    assert gw.discard_pending() == 5 and gw.counters.frames_received == 0
    assert gw.discard_pending() == 0


# -- the reconnect backoff --------------------------------------------------------------------
def test_reconnector_backs_off_reports_and_survives_a_missing_interface():
    clock = SimulatedClock(tick=1e-3)
    link = FakeLink(clock)
    opened, out = [], io.StringIO()
    gone = {"flag": True}

    def reopen():
        if gone["flag"]:                        # deleted interface: python-can cannot open it
            raise can.CanInitializationError("cannot open socketcan channel 'fake0': No such device")
        bus = link.open()
        opened.append(clock.now())
        return bus

    gw = Gateway(link.open(), CODEC, GatewayConfig(), clock)
    rc = Reconnector(reopen, clock, first=0.02, longest=0.16, name="bus fake0", out=out)
    attempts = []
    real_reopen = rc.reopen
    rc.reopen = lambda: (attempts.append(clock.now()), real_reopen())[1]
    link.set_up(False)
    for k in range(400):                        # 2 s at 200 Hz
        t = k * 0.005
        clock.sleep_until(t)
        if k == 200:
            gone["flag"] = False                # re-created, but still down
        gw.cycle(t)
        rc.poll(gw)
    gaps = [round(b - a, 3) for a, b in zip(attempts, attempts[1:])]
    assert gaps[:4] == [0.04, 0.08, 0.16, 0.16]   # doubling from `first`, capped at `longest`
    assert all(g == 0.16 for g in gaps[3:])
    assert rc.open_failures == sum(1 for a in attempts if a < 1.0)
    assert gw.counters.bus_reopens == len(opened) > 0
    assert gw.counters.send_errors == len(opened) + 0   # one probe per reopened bus, nothing else
    assert gw.bus_down and "down (Error receiving: Network is down" in out.getvalue()
    assert all(s.closed for s in link.sockets[:-1]), "replaced buses are shut down"
    link.set_up(True)
    for k in range(400, 450):
        t = k * 0.005
        clock.sleep_until(t)
        gw.cycle(t)
        rc.poll(gw)
    assert not gw.bus_down and gw.counters.bus_down == 1
    assert "back after" in out.getvalue() and rc.outages[-1][1] is not None


# -- closed loop: plant, gateway and reconnect in lockstep on the fake link ----------------------
def _closed_loop(down_at=None, up_at=None, duration=3.0, maneuver="sine-with-dwell"):
    clock = SimulatedClock(tick=1e-3)
    link = FakeLink(clock)
    man = make_maneuver(maneuver, amplitude_deg=270.0, duration=duration)
    plant = Plant(load_vehicle("suv-thesis"), man, PlantConfig(seed=0))
    node = PlantNode(link.open("plant"), Codec(), plant)
    gw = Gateway(link.open("gw"), Codec(), GatewayConfig(record_history=False), clock,
                 vehicle=ControllerVehicleParams.from_toml())
    out = io.StringIO()
    rc = Reconnector(lambda: link.open("gw"), clock, name="bus fake0", out=out)
    cycles = []   # (t, bus down?, command, link up?)

    def on_tick(t):
        if down_at is not None and abs(t - down_at) < 5e-4:
            link.set_up(False)
        if up_at is not None and abs(t - up_at) < 5e-4:
            link.set_up(True)
        node.tick(t)

    def on_cycle(g):
        rc.poll(g)
        cycles.append((clock.now(), g.bus_down, g.last_command, link.up))

    clock.on_tick(on_tick)
    gw.run(duration=man.duration, on_cycle=on_cycle)
    return link, gw, node, rc, cycles, out.getvalue()


def _gateway_frames(link, t0=-math.inf, t1=math.inf):
    """The gateway's frames on the wire in [t0, t1): (t, id, decoded values), in order."""
    return [(t, m.arbitration_id, CODEC.decode(m).values) for t, who, m in link.wire
            if who == "gw" and t0 <= t < t1]


def test_bus_down_closed_loop_safe_while_down_then_passive_until_fresh_then_active():
    down_at, up_at = 0.300, 0.600
    link, gw, node, rc, cycles, out = _closed_loop(down_at, up_at)
    # while down: nothing of ours on the wire, every cycle passive with the named fault
    assert _gateway_frames(link, down_at, up_at) == []
    down_cycles = [c for c in cycles if down_at + 0.005 < c[0] < up_at]
    assert down_cycles and all(c[1] and c[2].fault == BUS_DOWN_FAULT
                               and c[2].control_mode == ControlMode.PASSIVE for c in down_cycles)
    # no busy loop: one cycle per period, one failed send per reopen (plus the one that found it)
    assert len(down_cycles) == pytest.approx((up_at - down_at) / 0.005, abs=2)
    assert gw.counters.bus_down == 1 and gw.counters.bus_reopens >= 2
    assert gw.counters.send_errors <= gw.counters.bus_reopens + 1
    # back by itself within one backoff step (longest 0.5 s; here the outage was 0.3 s)
    back = next(c[0] for c in cycles if c[0] > up_at and not c[1])
    assert back - up_at <= rc.longest + 0.01
    assert "down (" in out and "back after" in out
    after = _gateway_frames(link, up_at)
    first_cmd = next(v for _, i, v in after if i == CMD_ID)
    first_status = next(v for _, i, v in after if i == STATUS_ID)
    assert first_cmd["control_mode"] == 0 and all(first_cmd[f"target_pressure_{w}_bar"] == 0.0
                                                  for w in ("fl", "fr", "rl", "rr"))
    assert first_status["fault_bus_error"] == 1, "the first status after the outage names it"
    # in order: passive while any input is stale, fresh (no fault bits), then the ESC acts
    statuses = [(t, v) for t, i, v in after if i == STATUS_ID]
    fresh = next(t for t, v in statuses if not any(v[b] for b in STALE_BITS) and not v["fault_bus_error"])
    active = [t for t, i, v in after if i == CMD_ID and v["control_mode"] == 1]
    assert active, "the ESC never intervened after the outage"
    assert fresh <= active[0]
    assert all(not (v["control_mode"] == 1) for t, i, v in after if i == CMD_ID and t < fresh)
    assert gw.interventions["yaw-rate"].count >= 1
    # the plant's HCU saw the gap and timed out, and the plant itself drove on
    assert node.counters.send_errors > 0 and node.counters.receive_errors >= 1


def test_without_an_outage_nothing_of_this_is_visible():
    link, gw, node, rc, cycles, out = _closed_loop()
    assert out == "" and gw.counters.bus_down == 0 and gw.counters.bus_reopens == 0
    assert gw.counters.send_errors == 0 and BUS_DOWN_FAULT not in gw.counters.faults
    assert len(_gateway_frames(link)) == _frames_in(gw.counters.cycles)


# -- run_realtime wires it together (real clock, fake bus) -----------------------------------------
def test_run_realtime_reconnects_and_reports(monkeypatch):
    link = FakeLink()
    opened = []

    def fake_open(config, **kw):
        bus = link.open("gw")
        opened.append(bus)
        # the link fails after the first gateway's 20 sends and returns at the 4th reopen
        if len(opened) == 1:
            real_send = bus.send

            def send(msg, timeout=None):
                if bus.send_calls >= 20:
                    link.set_up(False)
                real_send(msg, timeout)
            bus.send = send
        if len(opened) == 4:
            link.set_up(True)
        return bus

    monkeypatch.setattr(realtime, "open_bus", fake_open)
    out = io.StringIO()
    gw = run_realtime(BusConfig(channel="fake0"), GatewayConfig(rate_hz=200.0), duration=1.5,
                      status_every=0.0, out=out)
    text = out.getvalue()
    assert "bus fake0 down (Failed to transmit: Network is down" in text
    assert "bus fake0 back after" in text
    assert gw.counters.bus_down == 1 and gw.counters.bus_reopens == 3 and not gw.bus_down
    assert gw.counters.send_errors == 1 + 2     # the failing send, then the probes of reopens 1 and 2
    assert all(b.closed for b in opened), "every bus, the last one too, is shut down"
    # after the return the gateway transmits again, and its last frame is the shutdown command
    last = [m for t, who, m in link.wire if who == "gw"][-1]
    assert last.arbitration_id == CMD_ID and CODEC.decode(last).values["control_mode"] == 0
    assert "bus_down=1" in realtime.status_line(gw)
