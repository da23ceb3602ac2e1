"""The fast paths of the runtime's fourth performance round against the general code they
replace: the same results to the last bit (signed zeros and ties included), the same counts,
the same errors. No timing here (bench/ab_redundancy.py, ab_gateway_replay.py, ab_compare.py)."""
from __future__ import annotations

import math
import random
import struct
from collections import Counter

import can
import pytest

from rcp_gateway.algorithms.interventions import InterventionCounter
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.lockstep.compare import MAX_GAP_S, _columns, counted_times, effective_times
from rcp_gateway.runtime import redundancy as R

P = R.RedundancyParams().for_vehicle(ControllerVehicleParams.from_toml())


def _bits(x):
    """A value compared bit for bit (floats by their bytes: 0.0 is not -0.0)."""
    if isinstance(x, float):
        return struct.pack("<d", x)
    if isinstance(x, (tuple, list)):
        return tuple(_bits(v) for v in x)
    if isinstance(x, dict):
        return tuple((k, _bits(v)) for k, v in x.items())
    return x


# -- redundancy: vote ---------------------------------------------------------------------------

_POOL = (0.0, -0.0, 0.1, -0.1, 0.05, 2.0 * R.DEG, 1e-300, -1e-300, 0.2, 0.3)


def _random_estimates(rng: random.Random, nan_share: float = 0.0) -> dict[str, float]:
    keys = list(R.ESTIMATES)
    rng.shuffle(keys)                      # the filter's dict order changes as estimates drop out
    vals = []
    for _ in keys:
        u = rng.random()
        if u < nan_share:
            vals.append(math.nan)
        elif u < 0.5:
            vals.append(rng.choice(_POOL))  # ties, signed zeros
        else:
            vals.append(rng.gauss(0.0, 0.1))
    return dict(zip(keys, vals))


def test_vote_of_four_estimates_is_the_general_vote_bit_for_bit():
    rng = random.Random(14)
    named = 0
    for _ in range(30_000):
        est = _random_estimates(rng)
        vx = rng.choice((8.0, 10.0, 25.0, 40.0))
        fast, general = R.vote(P, est, vx), R._vote_general(P, est, vx)
        assert _bits(fast) == _bits(general), (est, vx, fast, general)
        named += fast[1] is not None
    assert 1000 < named < 29_000          # both outcomes exercised


def test_vote_with_nan_estimates_or_fewer_is_the_general_vote():
    rng = random.Random(15)
    for _ in range(5000):
        est = _random_estimates(rng, nan_share=0.3)
        if rng.random() < 0.3:
            est.pop(rng.choice(list(est)))
        assert _bits(R.vote(P, est, 20.0)) == _bits(R._vote_general(P, est, 20.0))


def test_sorted3_is_sorted_with_its_stable_order_of_ties():
    vals = (0.0, -0.0, 1.0, -1.0, 0.5)
    for x in vals:
        for y in vals:
            for z in vals:
                assert _bits(R._sorted3(x, y, z)) == _bits(tuple(sorted((x, y, z))))


# -- redundancy: the whole step (lazy stuck ranges, lazy `last`) -----------------------------------

class _EagerStuck(R.RedundancyCheck):
    """The check with _stuck as it was (the others' ranges built whenever a hold starts)."""

    def _stuck(self, now, swa, yaw_rate, ay, wheel_speed, raw):
        p = self.p
        wheels = (wheel_speed[2], wheel_speed[3]) if wheel_speed is not None else None
        held_of = self._held
        found = None
        for i, value in enumerate((yaw_rate, ay, swa, wheels)):
            k = R.ESTIMATES[i]
            held = held_of.get(k)
            if value is None or value != value or (value.__class__ is tuple and value[0] != value[0]):
                held_of.pop(k, None)
                continue
            if held is None or held[0] != value:
                held_of[k] = (value, now, [[j, x, x] for j, x in enumerate(raw) if j != i and x == x])
                continue
            ranges = held[2]
            for r in ranges:
                x = raw[r[0]]
                if x == x:
                    if x < r[1]:
                        r[1] = x
                    if x > r[2]:
                        r[2] = x
            if now - held[1] >= p.stuck_time - 1e-9 and len(ranges) >= 2:
                if R._median([hi - lo for _, lo, hi in ranges]) >= p.stuck_motion:
                    found = found or k
        return found

    def step(self, *args, **kw):
        out = super().step(*args, **kw)
        self.trace.append((out, self.last))
        return out


class _Traced(R.RedundancyCheck):
    def step(self, *args, **kw):
        out = super().step(*args, **kw)
        self.trace.append((out, self.last))
        return out


def _sensor_sequence(seed: int, n: int = 3000):
    """A steady turn with noise, held samples (frames slower than the cycle), a sensor that
    sticks, one that is offset, NaN and None inputs, braked rear wheels: every branch."""
    rng = random.Random(seed)
    t, r, vx = 0.0, 8 * R.DEG, 22.0
    swa = r * (P.wheelbase + P.understeer_gradient * vx * vx) / vx * P.steering_ratio
    held = None
    out = []
    for k in range(n):
        t += 0.005
        if k % 2 == 0 or held is None:
            r_k = r + (0.1 * math.sin(k / 40.0) if k > 1500 else 0.0)
            half = 0.5 * r_k * P.track_rear
            noise = (lambda s: rng.gauss(0.0, s))
            yaw = r_k + noise(0.002)
            if 600 < k < 1100:
                yaw = 0.0 if k > 700 else yaw          # stuck at 0 (a plausible value)
            ay = vx * r_k + noise(0.02) + (1.5 if 1200 < k < 1400 else 0.0)
            wheels = (vx, vx, vx - half + noise(0.02), vx + half + noise(0.02))
            pressure = (0.0, 0.0, 30.0 if 1800 < k < 1900 else 0.0, 0.0)
            held = (swa + noise(0.001), yaw, ay, noise(0.1), wheels, pressure)
        s, y, a, x, w, pr = held
        if rng.random() < 0.01:
            y = math.nan
        if rng.random() < 0.005:
            w = None
        if 2500 < k < 2600:
            w = (vx, vx, 3.0, 3.0)                    # below the minimum speed
        out.append((t, s, y, a, x, w, pr))
        if rng.random() < 0.01:
            out.append((t, s, y, a, x, w, pr))        # the same cycle asked twice
    return out


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_redundancy_step_is_the_eager_one_bit_for_bit(seed):
    new, old = _Traced(P), _EagerStuck(P)
    new.trace, old.trace = [], []
    for args in _sensor_sequence(seed):
        new.step(*args)
        old.step(*args)
    assert len(new.trace) == len(old.trace)
    assert [_bits(x) for x in new.trace] == [_bits(x) for x in old.trace]
    assert new.report() == old.report() and new.latched
    assert {k: _bits(list(v[:2])) for k, v in new._held.items()} == \
        {k: _bits(list(v[:2])) for k, v in old._held.items()}


def test_last_is_empty_before_the_first_step_and_a_fresh_dict_after():
    check = R.RedundancyCheck(P)
    assert check.last == {}
    check.step(0.0, 0.0, 0.0, 0.0, 0.0, (20.0, 20.0, 20.0, 20.0))
    last = check.last
    assert list(last) == ["vx", "voted", "judged", "swa_rate", "yaw_accel", "ax", "steady", "culprit",
                          "worst", "gyro", "accel", "steering", "wheels"]
    last["vx"] = -1.0
    assert check.last["vx"] == 20.0


# -- interventions: the 4-tuple fast path against the general one ---------------------------------

def _pressure_sequence(seed: int, n: int = 4000):
    rng = random.Random(seed)
    t, out = 0.0, []
    level = 0.0
    for k in range(n):
        t += rng.choice((0.005, 0.005, 0.01, 0.0))
        if rng.random() < 0.02:
            level = rng.choice((0.0, 0.0, 3.0, 4.9, 5.0, 5.1, 20.0, math.nan))
        p = tuple(max(0.0, level + rng.gauss(0.0, 1.0)) if rng.random() < 0.7 else rng.choice((0.0, -0.0, 5.0, 4.0))
                  for _ in range(4))
        engaged = rng.choice((None, True, False))
        out.append((t, p, rng.choice((0.0, 1.5, "x")), engaged))
    return out


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
def test_intervention_counter_on_tuples_counts_as_on_lists(seed):
    fast, general = InterventionCounter(), InterventionCounter()
    for t, p, trig, engaged in _pressure_sequence(seed):
        a = fast.update(t, p, trig, engaged)          # a tuple of four: the fast path
        b = general.update(t, list(p), trig, engaged)  # a list: the general path
        assert (a is None) == (b is None) and (a is None or a.to_dict() == b.to_dict())
    a, b = fast.finish(), general.finish()
    assert (a is None) == (b is None) and (a is None or a.to_dict() == b.to_dict())
    assert fast.to_dict() == general.to_dict()
    assert fast.counts()["episodes"] > 0 and fast.activations > 0
    assert fast._building == general._building


def test_intervention_counter_errors_and_odd_lengths_are_the_same_on_both_paths():
    for make in (tuple, list):
        c = InterventionCounter()
        with pytest.raises(TypeError):
            c.update(0.0, make((1.0, None, 3.0, 4.0)), None, True)
    three = [InterventionCounter(), InterventionCounter()]
    for k, p in enumerate(((6.0, 0.0, 0.0), (7.0, 6.0, 0.0), (0.0, 0.0, 0.0))):
        three[0].update(0.1 * k, p)
        three[1].update(0.1 * k, list(p))
    assert three[0].to_dict() == three[1].to_dict() and three[0].pressure_cycles[:2] == [1, 1]
    c = InterventionCounter()
    c.update(1.0, (0.0,) * 4)
    with pytest.raises(ValueError, match="time went backwards"):
        c.update(0.5, (0.0,) * 4)


# -- compare: counted_times against effective_times(counted(...)) ----------------------------------

def _counted_reference(messages, channel, other, frames_by_id, outputs):
    """compare's counting generator as it was (outputs counted for every ID)."""
    for msg in messages:
        if channel is not None and str(msg.channel) != channel:
            other[str(msg.channel)] += 1
            continue
        frames_by_id[msg.arbitration_id] += 1
        if not (msg.is_remote_frame or msg.is_error_frame or msg.is_extended_id):
            outputs[msg.arbitration_id] += 1
        yield msg


def _messages(seed: int, n: int = 3000):
    rng = random.Random(seed)
    t, out = 100.0, []
    for k in range(n):
        u = rng.random()
        if u < 0.01:
            ts = t + rng.choice((2.0, 5.0))          # a lone outlier
        elif u < 0.02:
            t += MAX_GAP_S + rng.random()             # a real gap
            ts = t
        elif u < 0.05:
            ts = t - rng.random() * 0.01              # back in time
        else:
            t += rng.choice((0.0, 0.0008, 0.001, 0.005))
            ts = t
        fid = rng.choice((0x0D0, 0x0D0, 0x1A0, 0x3A0, 0x3B0))
        out.append(can.Message(timestamp=ts, arbitration_id=fid, is_extended_id=rng.random() < 0.05,
                               is_remote_frame=rng.random() < 0.05, channel=rng.choice(("vcan0", "vcan0", "can1")),
                               data=b"" if rng.random() < 0.05 else bytes(8)))
    return out


@pytest.mark.parametrize("channel", [None, "vcan0"])
@pytest.mark.parametrize("seed", [1, 2])
def test_counted_times_gives_effective_times_and_the_counts(seed, channel):
    msgs = _messages(seed)
    output_ids = frozenset({0x3A0, 0x3B0})
    c_new = (Counter(), Counter(), Counter())
    c_old = (Counter(), Counter(), Counter())
    new = list(counted_times(iter(msgs), channel, *c_new, output_ids))
    old = list(effective_times(_counted_reference(iter(msgs), channel, *c_old)))
    assert [(id(m), _bits(t)) for m, t in new] == [(id(m), _bits(t)) for m, t in old]
    assert c_new[0] == c_old[0] and c_new[1] == c_old[1]
    assert c_new[2] == Counter({i: n for i, n in c_old[2].items() if i in output_ids})
    assert sum(c_new[2].values()) > 0 and (channel is None or c_new[0])
    assert list(counted_times(iter(()), None, Counter(), Counter(), Counter(), output_ids)) == []


def test_columns_split_the_rows_as_the_per_signal_arrays_had_them():
    from array import array
    keys = ("a", "b", "c")
    rows = array("d", [1.0, -0.0, math.nan, 2.0, math.inf, 0.0])
    cols = _columns(rows, keys)
    assert {k: v.typecode for k, v in cols.items()} == dict.fromkeys(keys, "d")
    assert cols["a"].tobytes() == array("d", [1.0, 2.0]).tobytes()
    assert cols["b"].tobytes() == array("d", [-0.0, math.inf]).tobytes()
    assert cols["c"].tobytes() == array("d", [math.nan, 0.0]).tobytes()
    assert _columns(array("d"), keys) == {k: array("d") for k in keys}


# -- logs.reader: LogRead.__iter__'s common cases written in, against _check and _judge always ----

def _iter_reference(self):
    """LogRead.__iter__ as it was: _check and _judge for every frame."""
    if self._iterated:
        raise RuntimeError(f"{self.path}: a LogRead is read once; call read_log() again")
    self._iterated = True
    raw = self._candump_messages() if self.format == ".log" else self._text_messages()
    held = None
    held_line = None
    for msg in raw:
        if not self._check(msg):
            continue
        self.frames += 1
        if held is not None:
            yield self._judge(held, held_line, msg)
        held, held_line = msg, self._where_line
    if held is not None:
        yield self._judge(held, held_line, None)
    if self.frames == 0:
        self._where_line = None
        self._problem("empty", "file is empty" if self.size == 0 else "no CAN frames in the file",
                      frame_index=None)


def _timing_log(rng: random.Random, n: int) -> str:
    """candump lines whose times exercise every rule (outliers, restarts, gaps, running back,
    NaN and inf, equal and -0.0 times) and whose frames every test of _check."""
    out, t = [], 0.0
    for _ in range(n):
        t += rng.choice((0.001, 0.001, 0.0, 0.00999, 0.01, 0.01001, -0.002, 1.5, -3.0))
        u = rng.random()
        stamp = (f"{t:.6f}" if u > 0.04 else rng.choice(("nan", "inf", "-0.0", "0.0", f"{t + 0.5:.6f}")))
        fid = rng.choice(("0C0", "0D0", "3B0", "7FF", "12345678", "800", "20000080"))
        data = rng.randbytes(rng.choice((0, 2, 8, 8, 8))).hex().upper()
        frame = rng.choice((f"{fid}#{data}", f"{fid}#{data}", f"{fid}#R", f"{fid}##1{data}", f"{fid}#{data}0"))
        out.append(f"({stamp}) vcan0 {frame}{rng.choice((' R', ' T', ''))}\n")
    return "".join(out)


def test_log_read_fast_iteration_is_check_and_judge_for_every_frame(tmp_path, monkeypatch):
    from rcp_gateway.logs import reader
    slots = [s for s in can.Message.__slots__ if s != "__weakref__"]

    def run(path):
        log = reader.read_log(path)
        msgs = [[repr(getattr(m, s)) for s in slots] for m in log]
        return (msgs, [p.to_dict() for p in log.problems], log.problem_count, dict(log.problems_by_kind),
                log.frames, repr(log.first_timestamp), repr(log.last_timestamp), repr(log._out_prev))
    rng = random.Random(17)
    kinds = set()
    for k in range(5):
        p = tmp_path / f"t{k}.log"
        p.write_text(_timing_log(rng, 4000), encoding="utf-8")
        new = run(p)
        with monkeypatch.context() as m:
            m.setattr(reader.LogRead, "__iter__", _iter_reference)
            old = run(p)
        assert new == old, p.name
        kinds |= set(new[3])
    assert {"bad_timestamp", "bad_id", "dlc_mismatch", "non_monotonic", "time_gap", "time_outlier",
            "time_restart"} <= kinds, kinds


# -- gateway: the status frame's clamps and the output check written out --------------------------

def _gateway():
    from rcp_gateway.lockstep.compare import LogBus
    from rcp_gateway.runtime.clock import SimulatedClock
    from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
    from rcp_gateway.wire.codec import Codec
    return Gateway(LogBus(), Codec(), GatewayConfig(algorithm="yaw-rate"), SimulatedClock())


def test_status_values_clamp_as_clamp_did():
    from dataclasses import replace
    from rcp_gateway.algorithms.interface import passive_command
    from rcp_gateway.runtime.gateway import BUS_FAULTS, _clamp
    gw = _gateway()
    seen = []
    gw.codec.message = lambda name, values, t: seen.append(values)
    gw._status_at = None        # (the values through message(); the tuple encoder: test_perf_runtime5.py)
    extremes = (-1e12, -1e4, -0.0, 0.0, 1.5, 1e4, 1e12, math.inf, -math.inf, math.nan)
    for fault in (None, "yaw_rate_stale", *BUS_FAULTS):
        for y in extremes:
            for late in extremes:
                cmd = replace(passive_command(fault), yaw_moment_demand=y)
                gw._status_message(cmd, frozenset(), late, 1.0)
                v = seen[-1]
                assert _bits(v["yaw_moment_demand"]) == _bits(_clamp(y, gw._yaw_moment_range))
                assert _bits(v["cycle_lateness"]) == _bits(_clamp(late, gw._lateness_range))
                assert v["fault_invalid_input"] == int(fault not in (None, *BUS_FAULTS))
    gw.bus.shutdown()


def test_output_check_of_four_tuples_is_the_loop():
    from dataclasses import replace
    from rcp_gateway.algorithms.interface import passive_command
    gw = _gateway()
    pmax = gw.max_pressure_bar

    class Fixed:
        name, required_inputs = "fixed", frozenset()

        def __init__(self, cmd):
            self.cmd = cmd

        def step(self, inputs, dt):
            return self.cmd
    vals = (0.0, -0.0, 1.0, pmax, pmax + 1e-9, -1e-9, math.nan, math.inf)
    inputs = gw.snapshot.inputs(0.0)
    inputs = replace(inputs, faults=frozenset())
    rng = random.Random(18)
    for _ in range(3000):
        p = tuple(rng.choice(vals) for _ in range(4))
        m = tuple(rng.choice((0.0, -0.0, 1.0, math.nan)) for _ in range(4))
        cmd = replace(passive_command(), target_pressure_bar=p, motor_torque=m)
        fast = gw._step_safely(Fixed(cmd), inputs, 0.005)
        slow = gw._step_safely(Fixed(replace(cmd, target_pressure_bar=list(p), motor_torque=list(m))), inputs, 0.005)
        ok = all(math.isfinite(x) and 0.0 <= x <= pmax for x in p) and all(x == 0.0 for x in m)
        assert (fast is cmd) == ok and (fast.fault == slow.fault if not ok else slow.fault is None)
    gw.bus.shutdown()
