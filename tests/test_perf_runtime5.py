"""The fast paths of the runtime's fifth performance round against the general code they replace:
the same results to the last bit (signed zeros and ties included), the same state, the same
counts. No timing here (bench/ab_redundancy.py, ab_gateway_replay.py, ab_gateway_own.py)."""
from __future__ import annotations

import math
import random
from collections import Counter

import can
import pytest

from rcp_gateway.algorithms.interface import (INPUT_FAULTS, SCALAR_FIELDS, WHEEL_FIELDS, EscCommand,
                                             passive_command)
from rcp_gateway.runtime import gateway as G
from rcp_gateway.runtime import redundancy as R
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.e2e import COUNTER_MODULO, MAX_DELTA, AliveCounterCheck
from rcp_gateway.runtime.plausibility import PlausibilityCheck, PlausibilityLimits
from rcp_gateway.runtime.snapshot import _ESC_INPUT_FIELDS, _NONE, SensorSnapshot
from rcp_gateway.wire.codec import E2E_FAULTS, INPUT_FRAMES, WHEELS, Codec, ControlMode, Frame, SteerState

from test_perf_runtime import P, _bits, _EagerStuck, _sensor_sequence, _Traced


# -- redundancy: the vote of four written out --------------------------------------------------------

_TIES = (0.0, -0.0, 0.1, -0.1, 1.0, math.inf, -math.inf, 5e-324, 2.0 * R.DEG)


def test_vote4_is_the_general_vote_with_ties_signed_zeros_and_infinities():
    rng = random.Random(51)
    keys = list(R.ESTIMATES)
    named = 0
    for _ in range(40_000):
        rng.shuffle(keys)
        vals = [rng.choice(_TIES) if rng.random() < 0.6 else rng.gauss(0.0, 0.2) for _ in keys]
        est = dict(zip(keys, vals))
        vx = rng.choice((8.0, 17.5, 40.0, math.inf))
        args = [x for kv in est.items() for x in kv]
        fast, general = R._vote4(P, vx, *args), R._vote_general(P, est, vx)
        assert _bits(fast) == _bits(general), (est, vx, fast, general)
        named += fast[1] is not None
    assert 500 < named < 39_000


# -- redundancy: the stuck ranges built when first asked ----------------------------------------------

def _dense(seq, factor: int):
    """The same sensor sequence at `factor` times the cycle rate (each sample held): holds of
    hundreds of cycles that are not stuck_time old yet, the kept raws trimmed under them."""
    out = []
    for i in range(1, len(seq)):
        t0, t1 = seq[i - 1][0], seq[i][0]
        for k in range(factor):
            out.append((t0 + (t1 - t0) * k / factor, *seq[i - 1][1:]))
    return out


@pytest.mark.parametrize("seed, factor", [(4, 1), (5, 1), (6, 10), (7, 3)])
def test_redundancy_step_with_lazy_stuck_ranges_is_the_eager_one(seed, factor):
    seq = _sensor_sequence(seed)
    if factor > 1:
        seq = _dense(seq[:900], factor)
    new, old = _Traced(P), _EagerStuck(P)
    new.trace, old.trace = [], []
    longest = 0
    for args in seq:
        new.step(*args)
        old.step(*args)
        longest = max(longest, len(new._raws))
        assert len(new._raws) <= 32 or any(h[3] is None and h[2] == new._raws_base for h in new._held.values())
    assert [_bits(x) for x in new.trace] == [_bits(x) for x in old.trace]
    assert new.report() == old.report()
    assert {k: _bits(list(v[:2])) for k, v in new._held.items()} == \
        {k: _bits(list(v[:2])) for k, v in old._held.items()}
    for k, v in new._held.items():            # the ranges, where built, are the eager ones
        if v[3] is not None:
            assert _bits(v[3]) == _bits(old._held[k][2])
    if factor == 10:
        assert longest > 32                   # a hold kept its raws past the trimming bound


# -- plausibility: one frame's signals at once --------------------------------------------------------

_SIGNALS = ("yaw_rate", "steering_wheel_angle", "wheel_speed_fl", "wheel_speed_rr", "lateral_accel",
            "wheel_speed_xx")


def _value(rng):
    u = rng.random()
    if u < 0.05:
        return rng.choice((math.nan, math.inf, -math.inf, True, 3, "x", None))
    if u < 0.15:
        return rng.choice((0.0, -0.0, 100.0))
    return rng.gauss(0.0, 0.3)


def test_check_frame_is_check_of_each_signal_in_order():
    rng = random.Random(52)
    fast, slow = PlausibilityCheck(PlausibilityLimits()), PlausibilityCheck(PlausibilityLimits())
    t = 0.0
    for _ in range(20_000):
        t += rng.choice((0.0, 0.001, 0.01, 0.02, -0.005))
        sigs = tuple(rng.sample(_SIGNALS, rng.randint(1, 4)))
        values = {s: _value(rng) for s in sigs}
        stamp = rng.choice((t, t, math.nan, t - 0.003))
        fast.check_frame(sigs, values, stamp, t, 0.01)
        for s in sigs:
            slow.check(s, values[s], stamp, t, 0.01)
        assert _bits(list(fast._last.items())) == _bits(list(slow._last.items()))
    assert list(fast._bad_at.items()) == list(slow._bad_at.items()) and fast._bad_at
    assert list(fast._fault_of.items()) == list(slow._fault_of.items())
    assert list(fast.rejected.items()) == list(slow.rejected.items())
    assert fast.faults(t) == slow.faults(t)


# -- e2e: the in-sequence frame ---------------------------------------------------------------------

class _OldAccept(AliveCounterCheck):
    """accept() as it was, every in-sequence frame through _advance."""

    def accept(self, frame, counter, t):
        st = self._state[frame]
        prev, prev_t = st.counter, st.last_t
        if counter == prev:
            self.counts[f"{frame}:repeated"] += 1
            return False
        if prev is None or prev_t is None or t - prev_t > self.timeouts[frame]:
            if prev is not None:
                self.counts[f"{frame}:resync"] += 1
            self._advance(frame, st, counter, t)
            return True
        delta = (counter - prev) % COUNTER_MODULO
        if delta == 0:
            self.counts[f"{frame}:repeated"] += 1
            return False
        if delta <= MAX_DELTA:
            if delta > 1:
                self.counts[f"{frame}:lost"] += delta - 1
            self._advance(frame, st, counter, t)
            return True
        self.counts[f"{frame}:wrong_sequence"] += 1
        st.counter, st.last_t = counter, t
        st.good_needed = self.recovery_frames
        self._invalid.add(frame)
        return False


def test_accept_in_sequence_is_the_old_accept():
    rng = random.Random(53)
    timeouts = {"A": 0.04, "B": 0.02}
    new, old = AliveCounterCheck(timeouts), _OldAccept(timeouts)
    counters, t = {"A": 0, "B": 0}, 0.0
    for _ in range(30_000):
        f = rng.choice("AB")
        t += rng.choice((0.01, 0.01, 0.01, 0.05))
        u = rng.random()
        counters[f] = (counters[f] + (1 if u < 0.8 else rng.randint(0, 15))) % 16
        if rng.random() < 0.02:
            new.crc_error(f, t)
            old.crc_error(f, t)
        assert new.accept(f, counters[f], t) == old.accept(f, counters[f], t)
        assert new._invalid == old._invalid and new.invalid_frames() == old.invalid_frames()
        assert vars(new._state[f]) == vars(old._state[f])
    assert list(new.counts.items()) == list(old.counts.items()) and new.counts["A:wrong_sequence"]


# -- snapshot: the inputs' dict in one display ------------------------------------------------------

def _old_inputs(snap: SensorSnapshot, now: float):
    """inputs() as it was (without the redundancy check): the template copied and filled field
    by field; the dict it hands to EscInputs."""
    received_at, inf = snap.received_at, math.inf
    stale = ()
    for f, timeout in snap._timeout_list:
        if not (now - received_at[f] if f in received_at else inf) <= timeout:
            stale += (f,)
    invalid = snap.e2e.invalid_frames()
    hidden = {sig for f in (*stale, *invalid) for sig in snap._signals_of[f]} if stale or invalid else set()
    implausible = _NONE
    if snap.plausibility is not None:
        hidden |= snap.plausibility.implausible_signals(now)
        implausible = snap.plausibility.faults(now)
    get, nan = snap.values.get, math.nan
    kw = snap._template.copy()
    for name, what in snap._plan:
        if what is None:
            kw[name] = None
        elif what.__class__ is str:
            kw[name] = nan if what in hidden else get(what, nan)
        elif hidden:
            kw[name] = tuple(nan if sig in hidden else get(sig, nan) for sig in what)
        else:
            kw[name] = (get(what[0], nan), get(what[1], nan), get(what[2], nan), get(what[3], nan))
    if stale or implausible:
        kw["faults"] = frozenset(INPUT_FRAMES[f] for f in stale) | implausible
    else:
        kw["faults"] = _NONE
    if invalid:
        kw["faults"] |= frozenset(E2E_FAULTS[f] for f in invalid if f not in stale)
    return kw


@pytest.mark.parametrize("kw", [
    {}, {"missing_inputs": frozenset({"yaw_rate", "wheel_pressure_bar"})},
    {"expected_frames": ("SAS_Steering", "WHL_SPD", "IMU_YawRateAccel")}, {"plausibility": None}])
def test_inputs_fill_is_the_field_by_field_fill(kw):
    codec = Codec()
    snap = SensorSnapshot(codec, **kw)
    rng = random.Random(54)
    counters = Counter()
    hidden = Counter()
    t = 0.0
    for i in range(3000):
        t += 0.005
        for name in snap.expected:
            if rng.random() < 0.45:
                continue                  # frames missing for a while: stale, then back
            values = {}
            for sig in codec.signal_names(name):
                if sig == codec.counter_signal(name):
                    counters[name] += 1 if rng.random() < 0.995 else 7     # now and then out of sequence
                    values[sig] = counters[name] % 16
                else:
                    jump = 1000 < i < 1200 and rng.random() < 0.05          # implausible for a while
                    values[sig] = rng.choice((0.0, -0.0, 0.05, math.nan)) if rng.random() < 0.02 else \
                        rng.gauss(0.05, 50.0 if jump else 0.005)
            snap.update(Frame(name, codec.frame_id(name), values, t), t)
        if i % 7 == 0:
            for sig in ("yaw_rate", "wheel_speed_fl"):
                snap.values.pop(sig, None)          # a signal never filled: NaN
        now = t + (0.2 if rng.random() < 0.02 else rng.choice((0.0, 0.003)))
        old = _old_inputs(snap, now)
        got = snap.inputs(now)
        hidden[bool(got.faults)] += 1
        assert list(vars(got)) == list(old) == list(_ESC_INPUT_FIELDS)
        assert _bits(list(vars(got).items())) == _bits(list(old.items())), i
    assert hidden[True] > 100 and hidden[False] > 1000      # both paths taken


def test_fill_of_an_unusual_plan_keeps_the_template_order():
    from rcp_gateway.runtime.snapshot import _fill_of
    plan = (("wheel_speed", ("a", "b", "c", "d")), ("yaw_rate", "y"), ("extra", "e"), ("lateral_force", None))
    got = _fill_of(plan)({"a": 1.0, "y": -0.0, "e": 2.0}.get, math.nan)
    want = dict.fromkeys(_ESC_INPUT_FIELDS)
    want.update(wheel_speed=(1.0, math.nan, math.nan, math.nan), yaw_rate=-0.0, extra=2.0, lateral_force=None)
    assert _bits(list(got.items())) == _bits(list(want.items()))


# -- gateway: the status frame's values without input faults -------------------------------------------

def _old_status_values(gw, command, input_faults, lateness):
    overrun = gw._ratekeeper is not None and gw._ratekeeper.overruns > gw._overrun_seen
    if gw._ratekeeper is not None:
        gw._overrun_seen = gw._ratekeeper.overruns
    values = gw._status_template.copy()
    unnamed = False
    for f in input_faults:
        spec = INPUT_FAULTS.get(f)
        bit = spec.status_bit if spec else None
        if bit in G._FAULT_BITS:
            values[bit] = 1
        else:
            unnamed = True
    values["fault_invalid_input"] = int((command.fault not in G._NOT_INVALID_INPUT and not input_faults) or unnamed)
    values["fault_overrun"] = int(overrun)
    values["fault_bus_error"] = int(gw._bus_error or gw._overflow or gw.bus_health.state is not None)
    gw._bus_error = False
    values["algorithm"] = int(gw.controller.algorithm)
    values["esc_active"] = int(command.active)
    values["steer_state"] = int(command.steer_state)
    values["cycle_counter"] = gw.counters.cycles % 65536
    lo, hi = gw._yaw_moment_range
    x = command.yaw_moment_demand
    x = lo if lo > x else x
    values["yaw_moment_demand"] = hi if hi < x else x
    lo, hi = gw._lateness_range
    x = lo if lo > lateness else lateness
    values["cycle_lateness"] = hi if hi < x else x
    return values


class _Overruns:
    overruns = 0


def _message_fields(msg: can.Message) -> tuple:
    return (msg.arbitration_id, bytes(msg.data), repr(msg.timestamp), msg.is_extended_id, msg.is_remote_frame,
            msg.is_error_frame, msg.is_fd, msg.dlc, msg.channel, msg.is_rx, msg.bitrate_switch,
            msg.error_state_indicator)


def test_status_frame_without_input_faults_is_the_template_filled_and_encoded():
    codec, plain = Codec(), Codec()
    bus = can.Bus(interface="virtual", channel="perf5-status", receive_own_messages=False)
    try:
        gw = G.Gateway(bus, codec, G.GatewayConfig(algorithm="yaw-rate"), SimulatedClock())
        assert gw._status_at is not None
        rng = random.Random(55)
        faults = (None, "bus_down", "rx_overflow", "bus_off", "controller_output_invalid", "yaw_rate_stale")
        errors = 0
        for i in range(3000):
            cmd = EscCommand((0.0,) * 4, rng.choice(list(ControlMode)), rng.random() < 0.5,
                             rng.choice(list(SteerState)), rng.choice((0.0, -0.0, 1e9, -1e9, math.nan, 123.4)),
                             rng.choice(faults))
            if rng.random() < 0.1:
                cmd = passive_command(rng.choice(faults))
            input_faults = () if rng.random() < 0.8 else frozenset(rng.sample(sorted(INPUT_FAULTS), 1))
            lateness = rng.choice((0.0, -0.0, 0.001, 1e6, -1.0, math.nan))
            gw.counters.cycles = rng.randint(0, 200_000)
            gw._ratekeeper = rng.choice((None, _Overruns()))
            bus_error, overflow = rng.random() < 0.3, rng.random() < 0.2
            gw.bus_health.state = rng.choice((None, None, "bus_off"))
            if gw._ratekeeper is not None:
                gw._ratekeeper.overruns = rng.randint(0, 3)
            overrun_seen = rng.randint(0, 3)
            gw._bus_error, gw._overflow, gw._overrun_seen = bus_error, overflow, overrun_seen
            values = _old_status_values(gw, cmd, input_faults, lateness)
            want_state = (gw._bus_error, gw._overrun_seen)
            try:
                want = _message_fields(plain.message(G.STATUS_FRAME, values, 0.25 * i))
            except Exception as err:                # (NaN: the general path rejects it)
                want = (type(err), str(err))
            gw._bus_error, gw._overflow, gw._overrun_seen = bus_error, overflow, overrun_seen
            try:
                got = _message_fields(gw._status_message(cmd, input_faults, lateness, 0.25 * i))
            except Exception as err:
                got = (type(err), str(err))
                errors += 1
            assert got == want, (cmd, input_faults, lateness)
            assert (gw._bus_error, gw._overrun_seen) == want_state
            assert codec.stats == plain.stats
        assert 0 < errors < 2000
    finally:
        bus.shutdown()


def test_status_row_is_the_template_in_its_order():
    row = G._status_row_of(G._STATUS_TEMPLATE)(1, 2, 3, 4, 5.0, 6.0, 7, 8, 9)
    want = dict(G._STATUS_TEMPLATE, algorithm=1, esc_active=2, steer_state=3, cycle_counter=4, yaw_moment_demand=5.0,
                cycle_lateness=6.0, fault_invalid_input=7, fault_overrun=8, fault_bus_error=9)
    assert list(zip(G._STATUS_TEMPLATE, row)) == list(want.items())
    with pytest.raises(ValueError):
        G._status_row_of({"algorithm": 0})


# -- gateway: the command frame through the codec's tuple encoder ------------------------------------

def test_command_frame_is_command_message():
    import numpy as np
    codec, plain = Codec(), Codec()
    bus = can.Bus(interface="virtual", channel="perf5-command", receive_own_messages=False)
    try:
        gw = G.Gateway(bus, codec, G.GatewayConfig(algorithm="yaw-rate"), SimulatedClock())
        assert gw._command_at is not None
        rng = random.Random(56)
        pool = (0.0, -0.0, 5.0, 199.99, 200.0, 250.0, 1e300, -1.0, math.nan, math.inf, 3, np.float64(7.5), True)
        kinds = Counter()
        for i in range(5000):
            tp = tuple(rng.choice(pool) if rng.random() < 0.3 else rng.uniform(0.0, 200.0) for _ in range(4))
            shape = rng.random()
            if shape < 0.05:
                tp = list(tp)
            elif shape < 0.08:
                tp = tp[:3]
            cmd = EscCommand(tp, rng.choice(list(ControlMode)), False, SteerState(0), 0.0, None)
            try:
                want = _message_fields(plain.command_message(cmd.target_pressure_bar, cmd.control_mode, 0.005 * i))
            except Exception as err:
                want = (type(err), str(err))
            try:
                got = _message_fields(gw._command_message(cmd, 0.005 * i))
                kinds["sent"] += 1
            except Exception as err:
                got = (type(err), str(err))
                kinds[type(err).__name__] += 1
            assert got == want, tp
            assert codec.stats == plain.stats
        assert kinds["sent"] > 1000 and kinds["FrameError"] > 100 and kinds["ValueError"] > 10
    finally:
        bus.shutdown()


# -- NativeSource: the codec's fused decode asked directly -------------------------------------------

def _random_message(rng, codec, good):
    u = rng.random()
    msg = rng.choice(good)
    data = bytearray(msg.data)
    kw = dict(arbitration_id=msg.arbitration_id, data=bytes(data), is_extended_id=False, timestamp=rng.random())
    if u < 0.1:
        data[rng.randrange(len(data))] ^= 1 << rng.randrange(8)        # a bit flipped: CRC, range
        kw["data"] = bytes(data)
    elif u < 0.15:
        kw["data"] = bytes(data[:-1])                                 # wrong DLC
    elif u < 0.2:
        kw["is_extended_id"] = True
    elif u < 0.23:
        kw.update(is_remote_frame=True, data=b"", dlc=len(data))
    elif u < 0.26:
        kw.update(is_error_frame=True)
    elif u < 0.29:
        kw.update(is_fd=True)
    elif u < 0.33:
        kw["arbitration_id"] = rng.choice((0x3A0, 0x3B0, 0x3A1, 0x7FF, 0x123, 0x000))
    return can.Message(**kw)


def test_native_source_frames_are_codec_decode():
    from rcp_gateway.inputs.sources import NativeSource
    from rcp_gateway.lockstep.simulate import simulate
    from rcp_gateway.wire.own_frames import is_gateway_output
    good = []
    simulate("sine-with-dwell", "yaw-rate", maneuver_params={"amplitude_deg": 100.0},
             bus_listeners=(lambda m: good.append(m) if len(good) < 3000 else None,))
    fast_codec, plain = Codec(), Codec()
    source = NativeSource(fast_codec)
    rng = random.Random(57)
    outcomes = Counter()
    for _ in range(20_000):
        msg = _random_message(rng, plain, good)
        if msg.arbitration_id in source.output_ids and is_gateway_output(msg, source.output_ids):
            want = []
        else:
            try:
                want = [plain.decode(msg)]
            except Exception as err:
                want = (type(err), getattr(err, "reason", None), str(err))
        try:
            got = source.frames(msg)
        except Exception as err:
            got = (type(err), getattr(err, "reason", None), str(err))
        if isinstance(want, list):
            assert isinstance(got, list) and len(got) == len(want)
            assert [(f.name, f.frame_id, _bits(list(f.values.items())), repr(f.timestamp)) for f in got] == \
                [(f.name, f.frame_id, _bits(list(f.values.items())), repr(f.timestamp)) for f in want]
            assert all(type(f) is Frame for f in got)
            outcomes["frames" if want else "ours"] += 1
        else:
            assert got == want
            outcomes[want[1]] += 1
        assert fast_codec.stats == plain.stats
    assert outcomes["frames"] > 5000 and outcomes["ours"] > 100 and outcomes["bad_crc"] > 100
    assert {"wrong_dlc", "unknown_id", "not_a_data_frame", "not_classic_can"} <= set(outcomes)


# -- gateway: the active controller alone, without the loop over shadows --------------------------------

def test_active_controllers_counting_without_shadows_is_the_loops():
    """The interventions and fault cycles of the active controller: counted by the loop over
    every controller (a run with a shadow, which commands nothing) and by the no-shadow path."""
    from rcp_gateway.lockstep.simulate import simulate
    kw = dict(maneuver_params={"amplitude_deg": 270.0}, faults=("drop:0x0D0@2.0-2.5",))
    gws = []
    hook = lambda t, node, gw: gws.append(gw) if not any(g is gw for g in gws) else None     # noqa: E731
    alone = simulate("sine-with-dwell", "lateral-force", tick_hooks=(hook,), **kw)
    with_shadow = simulate("sine-with-dwell", "lateral-force", shadows=("yaw-rate",), tick_hooks=(hook,), **kw)
    assert alone.interventions["lateral-force"] == with_shadow.interventions["lateral-force"]
    assert alone.interventions["lateral-force"]["count"] > 0
    a, b = (g.interventions["lateral-force"] for g in (gws[0], gws[-1]))
    assert _bits([(e.start, e.end, e.wheels, e.peak_pressure_per_wheel_bar) for e in a.episodes]) == \
        _bits([(e.start, e.end, e.wheels, e.peak_pressure_per_wheel_bar) for e in b.episodes])
    assert a.pressure_cycles == b.pressure_cycles and a.activations == b.activations
    assert gws[0].fault_cycles["lateral-force"] == gws[-1].fault_cycles["lateral-force"]
    assert len(gws) == 2 and not gws[0].shadows and gws[1].shadows
    assert sum(gws[0].fault_cycles["lateral-force"].values()) >= 1     # a fault counted (the start)
