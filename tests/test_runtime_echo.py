"""A bus that hands the gateway's own frames back (python-can's udp_multicast: the multicast
loopback, unmarked) must not make them "another node sending our frames"
(counters.frames_foreign_command): the gateway remembers what it sent (runtime.gateway.SentFrames)
and takes one received copy of each for its own echo (Gateway.own_echoes)."""
from __future__ import annotations

import math
import os
import random
import time

import can
import pytest

from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.gateway import (ECHO_WINDOW_S, Gateway, GatewayConfig, SentFrames,
                                         echoes_own_frames)
from rcp_gateway.wire.bus import BusWrapper
from rcp_gateway.wire.codec import Codec
from rcp_gateway.wire.own_frames import frames_sent_in


def _last_cycle(n: int) -> int:
    """The frames the gateway sent in the n-th of its first n cycles (200 Hz), by the DBC."""
    return sum(frames_sent_in(n, 200.0).values()) - sum(frames_sent_in(n - 1, 200.0).values())


def _msg(frame_id: int, data: bytes) -> can.Message:
    return can.Message(arbitration_id=frame_id, data=data, is_extended_id=False)


def test_each_sent_frame_is_matched_once_by_id_and_payload_within_the_window():
    sent = SentFrames()
    a, b = _msg(0x3A0, bytes(8)), _msg(0x3B0, bytes(range(8)))
    sent.sent(a, 1.0)
    sent.sent(b, 1.0)
    sent.sent(a, 1.005)
    assert not sent.take(_msg(0x3A0, bytes(7)), 1.01)          # another payload (its length too)
    assert not sent.take(_msg(0x3A1, bytes(8)), 1.01)          # another ID
    assert sent.take(_msg(0x3A0, bytes(8)), 1.01)              # the first 0x3A0 ...
    assert sent.take(_msg(0x3A0, bytes(8)), 1.01)              # ... and the second, once each
    assert not sent.take(_msg(0x3A0, bytes(8)), 1.01)          # a third copy: not ours
    assert len(sent) == 1
    assert not sent.take(b, 1.0 + ECHO_WINDOW_S + 1e-6)        # too late: forgotten
    assert len(sent) == 0


def test_the_oldest_copy_is_used_up_and_the_memory_is_bounded():
    sent = SentFrames(window_s=1.0, max_frames=4)
    for i in range(6):
        sent.sent(_msg(0x3A0, bytes([i])), float(i) * 0.01)
    assert len(sent) == 4                                       # the two oldest dropped
    assert not sent.take(_msg(0x3A0, bytes([0])), 0.1)
    assert sent.take(_msg(0x3A0, bytes([3])), 0.1)
    assert [d for _, _, d in sent._sent] == [bytes([2]), bytes([4]), bytes([5])]
    sent.sent(_msg(0x3A0, bytes([9])), math.nan)                # a NaN time never matches later
    assert not sent.take(_msg(0x3A0, bytes([9])), 0.2)
    sent.clear()
    assert len(sent) == 0


def test_matching_against_a_plain_list_of_what_was_sent():
    """SentFrames against the plain formulation: a list of (t, id, data), every received copy
    takes the oldest unexpired equal one."""
    rng = random.Random(7)
    fast, plain = SentFrames(window_s=0.05, max_frames=1024), []
    t = 0.0
    for _ in range(20_000):
        t += rng.choice((0.0, 0.001, 0.005, 0.02))
        m = _msg(rng.choice((0x3A0, 0x3B0)), bytes([rng.randint(0, 3)]))
        if rng.random() < 0.5:
            fast.sent(m, t)
            plain.append((t, m.arbitration_id, bytes(m.data)))
        else:
            plain = [e for e in plain if e[0] >= t - 0.05]
            hit = next((i for i, e in enumerate(plain) if e[1:] == (m.arbitration_id, bytes(m.data))), None)
            if hit is not None:
                del plain[hit]
            assert fast.take(m, t) == (hit is not None)
    assert not fast.take(_msg(0x7FF, b""), t)                  # (expires what is too old)
    assert list(fast._sent) == [e for e in plain if e[0] >= t - 0.05]


class _Wrapped(BusWrapper):
    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False


def test_which_buses_echo():
    virtual = can.Bus(interface="virtual", channel="echo-which", receive_own_messages=True)
    try:
        assert not echoes_own_frames(virtual)        # (its own copies are marked is_rx False; off here)
        assert not echoes_own_frames(_Wrapped(virtual, "wrap"))
    finally:
        virtual.shutdown()


def _gateway(bus) -> Gateway:
    return Gateway(bus, Codec(), GatewayConfig(algorithm="yaw-rate"), SimulatedClock())


def test_own_echoes_are_not_another_nodes_frames_but_a_foreign_copy_is():
    """On a bus that echoes (a virtual bus receiving its own messages stands in, with the
    gateway told so): our own 0x3A0/0x3B0 back are echoes, another node's are foreign, also
    when it sends exactly what we sent."""
    channel = f"echo-{os.getpid()}"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    other = can.Bus(interface="virtual", channel=channel)
    try:
        gw = _gateway(bus)
        gw._sent_frames = SentFrames()
        for k in range(20):
            gw.cycle(0.005 * k)
        assert gw.counters.frames_foreign_command == 0
        assert gw.own_echoes == gw.counters.frames_sent - _last_cycle(20)   # the last cycle's: not drained yet
        last = gw.codec.command_message(gw.last_command.target_pressure_bar, gw.last_command.control_mode)
        other.send(last)                                          # a copy of what we sent ...
        other.send(_msg(0x3A0, bytes(8)))                         # ... and another command
        gw.cycle(0.1)
        assert gw.counters.frames_foreign_command == 2
        assert gw.timing()["frames_own_echo"] == gw.own_echoes
    finally:
        bus.shutdown()
        other.shutdown()


def test_without_echo_matching_every_copy_is_foreign():
    """A bus that does not echo (the default): what comes back with our IDs is another node's."""
    channel = f"echo-off-{os.getpid()}"
    bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=True)
    try:
        gw = _gateway(bus)
        assert gw._sent_frames is None
        for k in range(10):
            gw.cycle(0.005 * k)
        assert gw.counters.frames_foreign_command == gw.counters.frames_sent - _last_cycle(10) > 0
        assert gw.own_echoes == 0 and "frames_own_echo" not in gw.timing()
    finally:
        bus.shutdown()


def _udp_pair():
    rnd = random.Random(os.getpid() ^ time.monotonic_ns())
    group, port = f"239.74.{rnd.randint(1, 254)}.{rnd.randint(1, 254)}", rnd.randint(40_000, 60_000)
    try:
        a = can.Bus(interface="udp_multicast", channel=group, port=port, ignore_config=True)
    except Exception as err:                      # (no msgpack, no multicast on this host)
        pytest.skip(f"no udp_multicast bus here: {err}")
    b = can.Bus(interface="udp_multicast", channel=group, port=port, ignore_config=True)
    return a, b


def _cycles(gw, n, t0=0.0):
    for k in range(n):
        gw.cycle(t0 + 0.005 * k)
        time.sleep(0.002)                           # the loopback takes its time


def test_on_a_real_udp_multicast_bus_only_another_nodes_frames_are_foreign():
    bus, other = _udp_pair()
    try:
        bus.send(_msg(0x123, b"\x01"))
        if (b := bus.recv(timeout=2.0)) is None:
            pytest.skip("udp_multicast: no loopback on this host")
        assert b.is_rx                                # python-can marks nothing on the echo
        gw = Gateway(_Wrapped(bus, "tap"), Codec(), GatewayConfig(algorithm="yaw-rate"), SimulatedClock())
        assert echoes_own_frames(gw.bus) and gw._sent_frames is not None
        _cycles(gw, 40)
        time.sleep(0.2)
        gw.cycle(0.2)                                 # drains the last echoes
        assert gw.counters.frames_foreign_command == 0, gw.counters
        assert gw.own_echoes >= gw.counters.frames_sent - _last_cycle(41) - 4 > 60    # (UDP may lose one)
        other.send(_msg(0x3A0, bytes(8)))             # another node's command
        time.sleep(0.2)
        gw.cycle(0.3)
        assert gw.counters.frames_foreign_command == 1
    finally:
        bus.shutdown()
        other.shutdown()
