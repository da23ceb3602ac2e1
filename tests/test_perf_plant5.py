"""Issue 14, fifth round: the plant node's fast paths against the general code they replace
(same frames, values, counts, errors and runs, bit for bit; no timing here).

- PlantNode._decode (the codec's fused decode of 0x3A0 / 0x3B0, counted by the node) against
  Codec.decode, on the fuzz oracle's frames of those IDs;
- the fused encode the node calls through Codec.message_from_function (and counts) against
  Codec.message_from;
- CommandSourceMonitor.check written out against the loop it was (the old body, below);
- whole lockstep runs with the node's fast paths switched off (the codec offering no fused
  function: the node then asks decode() and message() as before), clean, with a rogue 0x3A0
  sender (the command source's episodes), with damaged commands and on the motor car.
"""
from __future__ import annotations

import random

import can
import numpy as np
import pytest

from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.wire.codec import COMMAND_FRAME, STATUS_FRAME, Codec, ControlMode, FrameError
from rcp_gateway.wire.fuzz import FrameOracle
from rcp_gateway.wire.inprocess import InProcessBus
from sim_plant import node as N
from sim_plant.command_source import CommandSourceMonitor, Episode
from sim_plant.maneuvers import make_maneuver
from sim_plant.params import load_vehicle
from sim_plant.plant import Plant

from test_wire_lockstep_neutral import _same_run   # truth, gateway arrays and JSON, bit for bit

CODEC = Codec()
ORACLE = FrameOracle(CODEC)
HCU_IDS = (CODEC.frame_id(COMMAND_FRAME), CODEC.frame_id(STATUS_FRAME))


def _outcome(call, msg):
    try:
        f = call(msg)
    except FrameError as err:
        return ("rejected", err.reason, str(err))
    return ("ok", type(f), f.name, f.frame_id, f.timestamp, type(f.values), [(k, v, type(v)) for k, v in f.values.items()])


def _node(codec: Codec, channel: str):
    plant = Plant(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=100.0))
    bus = InProcessBus(channel)
    return N.PlantNode(bus, codec, plant), bus


@pytest.mark.parametrize("seed", range(3))
def test_node_decode_equals_codec_decode_for_the_hcus_frames(seed):
    rng = random.Random(seed)
    node_codec, plain = Codec(), Codec()
    node, bus = _node(node_codec, f"perf-plant5-decode-{seed}")
    try:
        assert all(f is not None for f, _ in (node._fast_command, node._fast_status))
        seen = set()
        for _ in range(3000):
            msg = ORACLE.any_frame(rng)
            if msg.is_extended_id:
                continue                     # the node takes standard IDs only
            if msg.arbitration_id not in HCU_IDS:
                if rng.random() < 0.5:
                    continue
                frame_id = rng.choice(HCU_IDS)   # oracle damage (DLC, reserved bits, CRC, flags) on our IDs
                good = ORACLE.valid_payload(rng, frame_id)
                data = bytearray(good if rng.random() < 0.6 else bytes(rng.randrange(256) for _ in range(len(good))))
                if rng.random() < 0.2:
                    data = data[:rng.randrange(len(data))]
                msg = can.Message(arbitration_id=frame_id, data=data, is_extended_id=False,
                                  is_remote_frame=rng.random() < 0.05, is_error_frame=rng.random() < 0.05,
                                  is_fd=rng.random() < 0.05, timestamp=rng.random())
            fast = node._fast_command if msg.arbitration_id == HCU_IDS[0] else node._fast_status
            a = _outcome(lambda m: node._decode(m, fast), msg)
            b = _outcome(plain.decode, msg)
            assert a == b
            seen.add(a[0] if a[0] == "ok" else a[1])
        assert node_codec.stats == plain.stats
        assert {"ok", "wrong_dlc", "out_of_range", "not_a_data_frame", "not_classic_can"} <= seen
    finally:
        bus.shutdown()


def test_node_decode_without_a_fused_function_is_decode():
    codec = Codec()
    node, bus = _node(codec, "perf-plant5-nofused")
    try:
        msg = codec.command_message((1.0, 2.0, 3.0, 4.0), int(ControlMode.PRESSURE_CONTROL), 0.5)
        assert _outcome(lambda m: node._decode(m, (None, COMMAND_FRAME)), msg) == _outcome(Codec().decode, msg)
        assert codec.stats.decoded[COMMAND_FRAME] == 1
    finally:
        bus.shutdown()


def test_frame_function_of_an_unknown_id_is_none():
    assert CODEC.frame_function(0x7FF) is None
    with pytest.raises(KeyError):
        CODEC.message_from_function("NoSuchFrame")


@pytest.mark.parametrize("seed", range(3))
def test_message_from_function_counted_equals_message_from(seed):
    rng = random.Random(seed)
    fast, plain = Codec(), Codec()
    names = [m.name for m in CODEC.db.messages]
    for _ in range(2000):
        name = rng.choice(names)
        spec = CODEC._by_name[name]
        source = {}
        for s in spec.signals:
            v = rng.uniform(s.minimum, s.maximum) * (rng.choice((1.0, 1.0, 1.0, 3.0, -2.0)))
            source[s.name] = int(round(v)) if s.to_si is None else v * s.to_si
        if rng.random() < 0.1:
            source.pop(rng.choice(list(source)))
        if rng.random() < 0.05:
            source[rng.choice(list(source))] = rng.choice((float("nan"), None, "x", float("inf")))
        count = rng.randrange(16)
        fn = fast.message_from_function(name)
        assert fn is spec.fast_message_from or fn is fast._by_name[name].fast_message_from
        got = fn(source, count, 0.25) if fn is not None else None
        if got is not None:
            fast.stats.encoded[name] += 1       # what the node does for a Message it gets
        want = plain.message_from(name, source, count, 0.25)
        assert (got is None) == (want is None)
        if got is not None:
            assert (got.arbitration_id, bytes(got.data), got.timestamp, got.dlc) == \
                (want.arbitration_id, bytes(want.data), want.timestamp, want.dlc)
    assert fast.stats == plain.stats


class _LoopCheck(CommandSourceMonitor):
    """check() as it was before it was written out (the reference)."""
    def check(self, t):
        edge = t - self.window
        if self._settled:
            c, s, k = self._commands, self._statuses, self._conflicts
            if not ((c and c[0] <= edge) or (s and s[0] <= edge) or (k and k[0] <= edge)):
                return self.ambiguous
        for q in (self._commands, self._statuses, self._conflicts):
            while q and q[0] <= edge:
                q.popleft()
        self._settled = True
        expected = max(self.WINDOW_CYCLES, len(self._statuses))
        reason = ("conflict" if len(self._conflicts) >= self.CONFLICT_CYCLES
                  else "rate" if len(self._commands) > self.RATE_FACTOR * expected else None)
        if not self.ambiguous:
            if reason:
                self.episodes.append(Episode(t, reason))
        elif not self._conflicts and len(self._commands) <= self.RATE_FACTOR * expected:
            self.episodes[-1].end = t
        return self.ambiguous


def _state(m):
    return (list(m._commands), list(m._statuses), list(m._conflicts), m._settled, m.duplicates,
            m.conflict_cycles, [e.to_dict() for e in m.episodes])


@pytest.mark.parametrize("seed", range(6))
def test_command_source_check_written_out_equals_the_loop(seed):
    # irregular arrival times (gaps that empty the window), repeats, skipped cycle counters
    rng = random.Random(seed)
    a, b = CommandSourceMonitor(0.005), _LoopCheck(0.005)
    t, counter = 0.0, 0
    for _ in range(8000):
        t += rng.choice((0.001, 0.001, 0.0005, 0.003, 0.2 if rng.random() < 0.003 else 0.001))
        r = rng.random()
        burst = int(t / 0.7) % 3 == 0          # phases of many commands and few statuses: "rate"
        if r < (0.6 if burst else 0.2):
            cmd = (rng.choice((0.0, 1.0, 2.0)),) if not burst else (float(rng.randrange(1000)),)
            a.command(cmd, t)
            b.command(cmd, t)
        elif r < (0.62 if burst else 0.32):
            counter += rng.choice((1, 1, 1, 2))
            a.status(counter % 65536, t)
            b.status(counter % 65536, t)
        assert a.check(t) == b.check(t)
        assert _state(a) == _state(b)
    assert {e.reason for e in a.episodes} == {"conflict", "rate"}


@pytest.mark.parametrize("seed", range(4))
def test_command_source_same_traffic_same_episodes(seed):
    # the same events into both (the test above draws the content per monitor)
    rng = np.random.default_rng(seed)
    a, b = CommandSourceMonitor(0.005), _LoopCheck(0.005)
    counter = 0
    for k in range(6000):
        t = k * 1e-3
        for _ in range(int(rng.integers(0, 3))):
            if rng.random() < 0.6:
                cmd = (float(rng.integers(0, 3)),) * 4 + (1,)
                a.command(cmd, t)
                b.command(cmd, t)
            else:
                counter = (counter + int(rng.integers(1, 3))) % 65536
                a.status(counter, t)
                b.status(counter, t)
            assert a.check(t) == b.check(t)
        assert a.check(t) == b.check(t)
        assert _state(a) == _state(b)
    assert a.episodes


def _run(monkeypatch=None, plain=False, **kw):
    if plain:          # the codec offers the node no fused function: decode() and message() as before
        monkeypatch.setattr(Codec, "frame_function", lambda self, frame_id: None)
        monkeypatch.setattr(Codec, "message_from_function", lambda self, name: None)
        monkeypatch.setattr(Codec, "message_at_function", lambda self, name, positions: None)
    frames = []
    r = simulate(bus_listeners=(lambda m: frames.append((m.arbitration_id, bytes(m.data), repr(m.timestamp))),), **kw)
    return r, frames


_ROGUE = CODEC.command_message((60.0, 0.0, 0.0, 0.0), int(ControlMode.PRESSURE_CONTROL)).data.hex()


@pytest.mark.parametrize("kw", [
    dict(maneuver="sine-with-dwell", algorithm="lateral-force", maneuver_params={"amplitude_deg": 270.0}),
    dict(maneuver="sine-with-dwell", algorithm="yaw-rate", seed=1, maneuver_params={"amplitude_deg": 200.0},
         faults=(f"flood:0x3A0:200/s:data={_ROGUE}@1.0-1.5",)),
    dict(maneuver="sine-with-dwell", algorithm="yaw-rate", seed=2, maneuver_params={"amplitude_deg": 200.0},
         faults=("corrupt:0x3A0:bits=1@2.0-2.3", "corrupt:0x3B0:bits=1@2.5-2.7")),
    dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="suv-in-wheel-motors",
         maneuver_params={"amplitude_deg": 200.0}),
    dict(maneuver="sine-with-dwell", algorithm="combined", seed=3, maneuver_params={"amplitude_deg": 200.0},
         sensor_faults=("offset:yaw_rate:5deg/s@1.0-2.0", "stuck:steering_wheel_angle@1.5-2.5")),
], ids=["lf270", "rogue-sender", "damaged-commands", "motors", "sensor-faults"])
def test_node_fast_paths_give_the_run_of_the_general_ones(monkeypatch, kw):
    fast, f1 = _run(**kw)
    with monkeypatch.context() as m:
        plain, f2 = _run(m, plain=True, **kw)
    assert f1 == f2 and len(f1) > 5000
    _same_run(fast, plain)
    node = fast.counters["plant_node"]
    if "faults" in kw and "flood" in kw["faults"][0]:
        assert node["command_source_episodes"] and node["commands_ignored"] > 0
    if "faults" in kw and "corrupt" in kw["faults"][0]:
        assert node["commands_rejected"] > 0
    if "sensor_faults" in kw:
        assert fast.counters["sensor_faults"] == plain.counters["sensor_faults"] and fast.counters["sensor_faults"]


# -- the sensor frames from the plant's list of measurements ---------------------------------
def _junk(rng):
    return rng.choice((float("nan"), float("inf"), -float("inf"), None, "x", 1e300, -1e300, True, 3, -0.0))


@pytest.mark.parametrize("seed", range(4))
def test_message_at_function_equals_message_from_of_the_dict(seed):
    rng = random.Random(seed)
    names = [m.name for m in CODEC.db.messages]
    fast, plain = Codec(), Codec()
    made = 0
    for _ in range(1500):
        name = rng.choice(names)
        spec = CODEC._by_name[name]
        signals = [s for s in spec.signals if s.name != spec.counter]
        # the signals at random places of a longer list, the rest of it other numbers
        slots = rng.sample(range(len(signals) + 5), len(signals))
        positions = {s.name: i for s, i in zip(signals, slots)}
        source = [rng.uniform(-1e4, 1e4) for _ in range(len(signals) + 5)]
        for s, i in zip(signals, slots):
            v = rng.uniform(s.minimum, s.maximum) * rng.choice((1.0, 1.0, 1.0, 2.5, -1.5))
            source[i] = int(round(v)) if s.to_si is None else v * s.to_si
        if rng.random() < 0.1:
            source[rng.choice(slots)] = _junk(rng)
        at = fast.message_at_function(name, positions)
        assert at is not None
        assert fast.message_at_function(name, dict(positions)) is at       # generated once
        mapping = {s.name: source[i] for s, i in zip(signals, slots)}
        count = rng.randrange(16) if rng.random() < 0.9 else _junk(rng)
        got = at(source, count, 0.125)
        if got is not None:
            fast.stats.encoded[name] += 1
        want = plain.message_from(name, mapping, count, 0.125)
        assert (got is None) == (want is None)
        if got is not None:
            made += 1
            assert (type(got), got.arbitration_id, bytes(got.data), got.timestamp, got.dlc, got.is_extended_id) == \
                (type(want), want.arbitration_id, bytes(want.data), want.timestamp, want.dlc, want.is_extended_id)
        short = source[:max(slots)]                    # a list too short: None, as a missing key
        assert at(short, 0, 0.0) is None
    assert fast.stats == plain.stats and made > 300


def test_message_at_function_without_every_position_is_none():
    spec = CODEC._by_name["HUB_LateralForce"]
    positions = {s.name: i for i, s in enumerate(spec.signals) if s.name != spec.counter}
    assert CODEC.message_at_function("HUB_LateralForce", positions) is not None
    positions.pop(next(iter(positions)))
    assert CODEC.message_at_function("HUB_LateralForce", positions) is None
    with pytest.raises(KeyError):
        CODEC.message_at_function("NoSuchFrame", positions)


class _OwnMeasurements(Plant):
    def measurements(self):
        m = super().measurements()
        m["yaw_rate"] = 0.125
        return m


def test_node_encodes_from_the_list_only_where_measurements_is_the_plants_own():
    plant = Plant(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=100.0))
    own = _OwnMeasurements(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=100.0))
    buses = [InProcessBus("perf-plant5-own"), InProcessBus("perf-plant5-own"), InProcessBus("perf-plant5-own")]
    try:
        a, b = N.PlantNode(buses[0], Codec(), plant), N.PlantNode(buses[1], Codec(), own)
        assert all(e[7] is not None for e in a._schedule if e[5])
        assert all(e[7] is None for e in b._schedule)
        for node in (a, b):
            node.tick(0.01)
        got = {}
        while (m := buses[2].recv()) is not None:
            got.setdefault(m.arbitration_id, []).append(m)
        imu = CODEC.frame_id("IMU_YawRateAccel")
        values = [CODEC.decode(m).values["yaw_rate"] for m in got[imu]]
        assert len(values) == 2 and values[1] != values[0] and abs(values[1] - 0.125) < 1e-3
    finally:
        for bus in buses:
            bus.shutdown()
