"""`rcp-gateway replay`: the pure schedule (which frames, when), the player on a simulated
clock (absolute deadlines, send retries, stop), every log format, and the command end to
end on python-can's virtual bus with a second virtual bus receiving in the same process."""
from __future__ import annotations

import errno
import itertools
import json
import os
import signal
import subprocess
import sys
import time

import can
import pytest

from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.cli import main as cli
from rcp_gateway.logs.recorder import Recorder
from rcp_gateway.wire.codec import Codec
from rcp_gateway.logs.player import (IdSet, LogError, PacingStats, ReplayPlan, ReplayResult, Schedule,
                                      gateway_command_ids, log_messages, parse_id, parse_remap, play)


def frame(t, can_id, data=b"\x00" * 8, **kw):
    return can.Message(timestamp=t, arbitration_id=can_id, is_extended_id=can_id > 0x7FF, data=data, **kw)


def sched(msgs, **plan):
    s = Schedule(lambda: iter(msgs), ReplayPlan(**plan))
    return s, list(s)


def periodic_log(n=200, period=0.005, t0=1_700_000_000.0):
    """n frames cycling over the sensor IDs and 0x3A0/0x3B0, every payload different."""
    ids = (0x0C0, 0x0D0, 0x100, 0x2A1, 0x3A0, 0x3B0)
    return [frame(t0 + k * period, ids[k % len(ids)], k.to_bytes(2, "little") + bytes([k % 251] * 6))
            for k in range(n)]


# -- options ------------------------------------------------------------------------------
def test_ids_are_hex_like_candump_with_ranges():
    assert parse_id("3A0") == parse_id("0x3a0") == 0x3A0
    ids = IdSet.parse("0C0, 100-102,0x2A1")
    assert all(i in ids for i in (0x0C0, 0x100, 0x101, 0x102, 0x2A1))
    assert 0x103 not in ids and 0x3A0 not in ids
    assert parse_remap("3A0:3A8,3B0:3B8") == {0x3A0: 0x3A8, 0x3B0: 0x3B8}


@pytest.mark.parametrize("bad, fragment", [("3ZZ", "expected hex"), ("20000000", "outside"),
                                           ("102-100", "below the start"), (",", "no CAN IDs")])
def test_bad_ids_are_rejected_with_the_reason(bad, fragment):
    with pytest.raises(ValueError, match=fragment):
        IdSet.parse(bad)


def test_bad_remaps_are_rejected():
    with pytest.raises(ValueError, match="OLD:NEW"):
        parse_remap("3A0")
    with pytest.raises(ValueError, match="given twice"):
        parse_remap("3A0:1,3A0:2")


def test_the_dbc_decides_which_frames_are_gateway_commands():
    from rcp_gateway.wire.codec import Codec
    from rcp_gateway.wire.own_frames import gateway_output_ids
    # every frame the DBC's gateway node sends (0x3A1: the motor torque command, issue 16; 0x3B1:
    # GW_Reference for the monitor), and nothing else
    codec = Codec()
    assert gateway_command_ids() == gateway_output_ids(codec) == \
        {codec.frame_id(n) for n in codec.frame_names if "GW" in codec.db.get_message_by_name(n).senders}
    assert {0x3A0, 0x3A1, 0x3B0, 0x3B1} <= gateway_command_ids()


@pytest.mark.parametrize("kw", [{"speed": 0}, {"speed": -1}, {"speed": float("nan")}, {"loops": 0},
                                {"skip_gaps": -0.1}, {"loop_gap": float("inf")}])
def test_bad_plans_are_rejected(kw):
    with pytest.raises(ValueError):
        ReplayPlan(**kw)


# -- the schedule (pure) ------------------------------------------------------------------
def test_due_times_are_absolute_log_offsets_divided_by_speed():
    msgs = periodic_log(1000, period=0.001)
    for speed in (1.0, 2.0, 0.25):
        _, out = sched(msgs, speed=speed)
        # exactly (t_i - t_0) / speed: computed from the first frame, never summed gap by gap
        assert [s.due for s in out] == [(m.timestamp - msgs[0].timestamp) / speed for m in msgs]
    assert out[0].due == 0.0


def test_outgoing_frames_are_fresh_identical_payloads_without_the_logs_channel():
    msgs = [frame(0.0, 0x3A0, b"\x01\x02", channel="rcp-lockstep-0-123"),
            frame(0.1, 0x18FF0010, b"\xff" * 8, channel="can0"),
            can.Message(timestamp=0.2, arbitration_id=0x0C0, is_extended_id=False, is_remote_frame=True, dlc=3)]
    _, out = sched(msgs)
    for m, s in zip(msgs, out):
        assert s.msg is not m and s.msg.channel is None
        assert (s.msg.arbitration_id, s.msg.is_extended_id, s.msg.is_remote_frame, s.msg.dlc, bytes(s.msg.data)) == \
            (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.dlc, bytes(m.data))


def test_filter_exclude_drop_and_remap_apply_in_the_documented_order():
    msgs = periodic_log(60)
    s, out = sched(msgs, include=IdSet.parse("0C0,100,3A0-3B0"), exclude=IdSet.parse("100"),
                   drop=frozenset({0x3B0}), remap={0x3A0: 0x3A8, 0x0C0: 0x0C1})
    assert [m.msg.arbitration_id for m in out] == [0x0C1, 0x3A8] * 10
    assert s.filtered == 30 and s.dropped_commands == 10 and s.read == 60 and s.scheduled == 20
    # the kept frames keep their place in time
    assert [m.due for m in out] == [m.timestamp - msgs[0].timestamp for m in msgs
                                    if m.arbitration_id in (0x0C0, 0x3A0)]


def test_remapping_an_11_bit_frame_to_a_29_bit_id_is_an_error():
    with pytest.raises(ValueError, match="29-bit"):
        sched([frame(0.0, 0x3A0)], remap={0x3A0: 0x800})


def test_error_frames_are_never_sent():
    msgs = [frame(0.0, 0x0C0), can.Message(timestamp=0.001, is_error_frame=True, arbitration_id=0x80), frame(0.002, 0x0C0)]
    s, out = sched(msgs)
    assert len(out) == 2 and s.error_frames == 1


def test_skip_gaps_shortens_only_the_long_silences():
    ts = [0.0, 0.01, 0.02, 10.02, 10.03, 10.04, 70.04]
    s, out = sched([frame(t, 0x0C0) for t in ts], skip_gaps=0.5)
    assert [o.due for o in out] == pytest.approx([0.0, 0.01, 0.02, 0.52, 0.53, 0.54, 1.04], abs=1e-9)
    _, out = sched([frame(t, 0x0C0) for t in ts], skip_gaps=0.5, speed=2.0)
    assert out[-1].due == pytest.approx(0.52)     # speed applies after the gaps are shortened


def test_a_log_whose_time_runs_backwards_sends_those_frames_at_once_in_file_order():
    ts = [10.0, 10.1, 5.0, 5.05, 10.2]
    _, out = sched([frame(t, 0x0C0, bytes([i])) for i, t in enumerate(ts)])
    assert [o.due for o in out] == pytest.approx([0.0, 0.1, 0.1, 0.15, 5.3])
    assert [o.msg.data[0] for o in out] == [0, 1, 2, 3, 4]


def test_loops_follow_each_other_on_the_logs_own_time_grid():
    msgs = periodic_log(10, period=0.005)
    s, out = sched(msgs, loops=3)
    assert len(out) == 30 and [o.loop for o in out] == [0] * 10 + [1] * 10 + [2] * 10
    # loop k starts k * (span + smallest gap): the 5 ms grid continues across the seam
    assert [o.due for o in out] == pytest.approx([k * 0.005 for k in range(30)], abs=1e-6)  # epoch floats: 0.2 us
    assert s.loops_completed == 3 and s.log_span_s == pytest.approx(0.045, abs=1e-6)
    _, out = sched(msgs, loops=2, loop_gap=1.0, speed=2.0)
    assert out[10].due == pytest.approx((0.045 + 1.0) / 2.0)


def test_infinite_loops_reopen_the_log_each_time():
    opened = []

    def source():
        opened.append(1)
        return iter(periodic_log(4))
    out = list(itertools.islice(Schedule(source, ReplayPlan(loops=None)), 4 * 50 + 1))
    assert len(opened) == 51 and out[-1].loop == 50
    assert all(b.due > a.due for a, b in zip(out, out[1:]))


def test_an_empty_log_is_an_error_and_a_fully_filtered_log_schedules_nothing():
    with pytest.raises(LogError, match="no CAN frames"):
        sched([])
    s, out = sched(periodic_log(12), include=IdSet.parse("7FF"), loops=None)   # must not spin forever
    assert out == [] and s.filtered == 12


# -- the player on a simulated clock ------------------------------------------------------------
class FakeBus:
    """Records (clock time, frame); a send may cost time or fail, as scripted."""

    def __init__(self, clock, cost=lambda i: 0.0, fail=lambda i: None):
        self.clock, self.cost, self.fail = clock, cost, fail
        self.sent, self.calls = [], 0

    def send(self, msg, timeout=None):
        i, self.calls = self.calls, self.calls + 1
        err = self.fail(i)
        if err is not None:
            raise err
        self.clock.sleep_until(self.clock.now() + self.cost(i))
        self.sent.append((self.clock.now(), msg))


def test_frames_go_out_at_their_absolute_due_times_and_a_late_one_does_not_shift_the_rest():
    clock = SimulatedClock(tick=1e-4)
    clock.sleep_until(3.0)                                    # the replay starts at t=3 s
    msgs = periodic_log(100, period=0.002)
    bus = FakeBus(clock, cost=lambda i: 0.05 if i == 10 else 0.0)   # one send blocks for 50 ms
    result = play(bus, Schedule(lambda: iter(msgs), ReplayPlan()), clock=clock)
    due = [3.0 + m.timestamp - msgs[0].timestamp for m in msgs]
    sent = [t for t, _ in bus.sent]
    assert sent[:10] == pytest.approx(due[:10], abs=1e-9)
    assert sent[10] == pytest.approx(due[10] + 0.05)
    # the frames that fell due meanwhile go out at once, then the schedule is back on time
    back = next(i for i in range(11, 100) if due[i] > sent[10])
    assert all(t == pytest.approx(sent[10]) for t in sent[11:back])
    assert sent[back:] == pytest.approx(due[back:], abs=1e-9)
    assert result.frames_sent == 100 and result.send_errors == 0
    assert result.pacing.max == pytest.approx(0.05) and result.pacing.count == 100
    d = result.to_dict()
    assert d["pacing_p50_ms"] == pytest.approx(0.0, abs=1e-6) and d["pacing_max_ms"] == pytest.approx(50.0)


def test_enobufs_is_retried_briefly_then_counted_and_the_replay_goes_on():
    clock = SimulatedClock(tick=1e-4)
    enobufs = can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
    # frame 0: two ENOBUFS then accepted; frame 1 (calls 3..): ENOBUFS for longer than the retry budget
    script = {0: enobufs, 1: enobufs}

    def fail(i):
        if i in script:
            return script[i]
        return enobufs if 3 <= i < 3 + 1000 and clock.now() < 0.5 else None
    bus = FakeBus(clock, fail=fail)
    msgs = [frame(0.0, 0x0C0, b"\x00"), frame(0.001, 0x0C0, b"\x01"), frame(1.0, 0x0C0, b"\x02")]
    result = play(bus, Schedule(lambda: iter(msgs), ReplayPlan()), clock=clock)
    assert [m.data[0] for _, m in bus.sent] == [0, 2]
    assert result.frames_sent == 2 and result.send_errors == 1 and result.send_retries >= 2 + 30
    assert "No buffer space" in result.last_send_error


def test_a_bus_that_refuses_everything_stops_the_replay():
    clock = SimulatedClock(tick=1e-4)
    bus = FakeBus(clock, fail=lambda i: can.CanOperationError("Failed to transmit: Network is down", errno.ENETDOWN))
    result = ReplayResult()
    with pytest.raises(can.CanOperationError, match="in a row"):
        play(bus, Schedule(lambda: iter(periodic_log(1000)), ReplayPlan()), clock=clock, result=result)
    assert result.send_errors == 200 and result.frames_sent == 0


def test_a_stop_request_is_seen_during_a_long_gap():
    clock = SimulatedClock(tick=1e-3)
    msgs = [frame(0.0, 0x0C0), frame(3600.0, 0x0C0)]
    bus = FakeBus(clock)
    result = play(bus, Schedule(lambda: iter(msgs), ReplayPlan()), clock=clock,
                  should_stop=lambda: clock.now() > 1.0)
    assert result.interrupted and result.frames_sent == 1
    assert clock.now() < 1.2                                 # not an hour


def test_pacing_memory_is_bounded_and_the_max_exact():
    p = PacingStats(capacity=1000)
    for k in range(20000):
        p.add((k % 100) * 1e-5)
    p.add(0.25)
    assert len(p.samples) == 1000 and p.count == 20001 and p.max == 0.25
    d = p.to_dict()
    assert d["pacing_max_ms"] == 250.0 and d["pacing_p50_ms"] == pytest.approx(0.5, abs=0.1)


# -- log formats ------------------------------------------------------------------------------
@pytest.mark.parametrize("suffix", [".log", ".asc", ".blf", ".trc", ".csv", ".log.gz"])
def test_every_format_python_can_writes_is_read_back_identically(tmp_path, suffix):
    path = tmp_path / f"run{suffix}"
    msgs = periodic_log(50)
    if suffix == ".log.gz":
        with can.Logger(str(path)) as w:
            for m in msgs:
                w.on_message_received(m)
    else:
        rec = Recorder(path)
        for m in msgs:
            rec(m)
        rec.stop()
    got = list(log_messages(path))
    assert [(g.arbitration_id, bytes(g.data)) for g in got] == [(m.arbitration_id, bytes(m.data)) for m in msgs]
    t0 = got[0].timestamp
    # .trc keeps 0.1 ms, the others 1 us or better
    assert [g.timestamp - t0 for g in got] == pytest.approx([m.timestamp - msgs[0].timestamp for m in msgs], abs=1.1e-4)


def test_the_recorder_writes_interface_names_canplayer_accepts(tmp_path):
    rec = Recorder(tmp_path / "run.log")
    rec(frame(0.0, 0x0C0, channel="rcp-lockstep-0-140190326178192"))   # longer than IFNAMSIZ - 1
    rec(frame(0.0, 0x0C0, channel="can1"))
    rec.stop()
    assert [line.split()[1] for line in (tmp_path / "run.log").read_text().splitlines()] == ["vcan0", "can1"]


@pytest.mark.parametrize("content, fragment", [
    (None, "no such file"),
    ("garbage\n", "no CAN frames"),
    ("", "no CAN frames"),
])
def test_bad_logs_are_one_line_errors(tmp_path, capsys, content, fragment):
    path = tmp_path / "bad.log"
    if content is not None:
        path.write_text(content)
    assert cli.main(["replay", str(path), "--channel", "rcp-bad-log", "--interface", "virtual"]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and "\n" not in err and "Traceback" not in err, err


def test_a_damaged_line_is_reported_and_the_replay_goes_on(tmp_path, capsys):
    """As compare: the one log reader skips the damaged line, names it, and every good frame is
    sent; the exit status says a frame was lost (issue 15: a truncated BLF exited 0)."""
    path = tmp_path / "damaged.log"
    path.write_text("(0.000000) vcan0 0C0#00\n(0.001000) vcan0 0C0#ZZ\n(0.002000) vcan0 0D0#01\n")
    out = tmp_path / "replay.json"
    assert cli.main(["replay", str(path), "--channel", "rcp-damaged-log", "--interface", "virtual",
                     "--json", str(out)]) == 1
    err = capsys.readouterr().err
    assert f"{path}:2:" in err, err
    summary = json.loads(out.read_text())
    assert summary["frames_sent"] == 2 and summary["log_problems"] == 1
    assert summary["log_problem_list"][0]["line"] == 2


@pytest.mark.parametrize("argv, fragment", [
    (["--speed", "0"], "--speed"),
    (["--filter", "7FF"], "nothing to replay"),
    (["--remap", "0C0:800"], "29-bit"),
])
def test_bad_options_are_one_line_errors(tmp_path, capsys, argv, fragment):
    path = tmp_path / "run.log"
    rec = Recorder(path)
    for m in periodic_log(12):
        rec(m)
    rec.stop()
    assert cli.main(["replay", str(path), "--channel", "rcp-bad-opt", "--interface", "virtual", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert fragment in err and "\n" not in err and "Traceback" not in err, err


def test_unknown_format_and_bad_loop_count_fail_cleanly(tmp_path):
    (tmp_path / "run.xyz").write_text("x")
    for argv in (["run.xyz"], ["run.xyz", "--loop", "0"]):
        out = subprocess.run([sys.executable, "-m", "rcp_gateway.cli.main", "replay", *argv, "--channel", "x"],
                             cwd=tmp_path, capture_output=True, text=True, timeout=60)
        assert out.returncode == 2 and "Traceback" not in out.stderr
        assert ("unknown log format" in out.stderr) or ("--loop must be >= 1" in out.stderr), out.stderr


# -- end to end on the virtual bus ---------------------------------------------------------------
def _record(path, msgs):
    rec = Recorder(path)
    for m in msgs:
        rec(m)
    rec.stop()


def _inter_frame_deviation(received, logged):
    """(r_i - r_0) - (t_i - t_0), seconds: how far each frame's spacing from the first moved."""
    return [(r.timestamp - received[0].timestamp) - (m.timestamp - logged[0].timestamp)
            for r, m in zip(received, logged)]


def test_replay_onto_the_virtual_bus_is_received_identically_and_on_time(tmp_path, capsys):
    log = tmp_path / "run.log"
    msgs = periodic_log(400, period=0.0025)                 # 1 s at 400 frames/s
    _record(log, msgs)
    channel = f"rcp-replay-test-{os.getpid()}"
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        assert cli.main(["replay", str(log), "--channel", channel, "--interface", "virtual",
                         "--no-drop-commands", "--json", str(tmp_path / "r.json")]) == 0
        got = []
        while (m := rx.recv(timeout=0.5)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    print(capsys.readouterr().out)
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["frames_sent"] == 400 and summary["send_errors"] == 0 and not summary["interrupted"]
    assert [(g.arbitration_id, bytes(g.data)) for g in got] == [(m.arbitration_id, bytes(m.data)) for m in msgs]
    dev = [abs(d) for d in _inter_frame_deviation(got, msgs)]
    # the virtual bus stamps time.time() inside send(), between the due time and the moment the
    # player measured the send: so |deviation| <= the reported max pacing error (+0.5 ms for
    # the two clocks, wall and monotonic, read at slightly different moments)
    figures = {k: round(summary[k], 3) for k in ("pacing_p50_ms", "pacing_p99_ms", "pacing_max_ms")}
    figures["deviation_max_ms"] = round(max(dev) * 1e3, 3)
    print("virtual bus pacing:", figures)
    assert max(dev) <= summary["pacing_max_ms"] * 1e-3 + 0.5e-3, figures
    assert summary["wall_s"] == pytest.approx(msgs[-1].timestamp - msgs[0].timestamp, abs=0.05 + summary["pacing_max_ms"] * 1e-3)


def _replay_and_receive(log, name: str, *options: str) -> list[can.Message]:
    """`rcp-gateway replay LOG` onto a virtual bus; what a receiver there got."""
    channel = f"rcp-replay-{name}-{os.getpid()}"
    rx = can.Bus(interface="virtual", channel=channel)
    try:
        assert cli.main(["replay", str(log), "--channel", channel, "--interface", "virtual", *options]) == 0
        got = []
        while (m := rx.recv(timeout=0.2)) is not None:
            got.append(m)
    finally:
        rx.shutdown()
    return got


def gateway_like_log(n=60, period=0.001, t0=1_700_000_000.0):
    """periodic_log, with 0x3A0/0x3B0 as our gateway sends them: valid frames, counter counting."""
    codec = Codec()
    out, counter = [], 0
    for m in periodic_log(n, period, t0):
        if m.arbitration_id == 0x3A0:
            m = codec.command_message((1.0, 2.0, 0.0, 0.0), 1, m.timestamp)
        elif m.arbitration_id == 0x3B0:
            counter += 1
            m = codec.message("GW_Status", {**{s: 0 for s in codec.signal_names("GW_Status")},
                                            "cycle_counter": counter}, m.timestamp)
        out.append(m)
    return out


def test_by_default_the_logs_gateway_commands_are_not_replayed(tmp_path, capsys):
    log = tmp_path / "run.log"
    msgs = gateway_like_log(60, period=0.001)
    _record(log, msgs)
    got = _replay_and_receive(log, "drop", "--speed", "4", "--loop", "2")
    out = capsys.readouterr().out
    assert "not replaying the log's gateway frames 0x3A0, 0x3B0" in out and "40 gateway commands" in out
    assert len(got) == 80 and not {m.arbitration_id for m in got} & {0x3A0, 0x3B0}


def test_another_cars_frames_on_a_gateway_id_are_replayed_and_reported_once(tmp_path, capsys):
    """A climate-control message on 0x3B0 every 100 ms (issue 19): not ours, so replayed."""
    log = tmp_path / "car.log"
    t0 = 1_700_000_000.0
    msgs = sorted([frame(t0 + 0.01 * k, 0x0C0, bytes([k % 256] * 8)) for k in range(100)]
                  + [frame(t0 + 0.1 * k + 0.003, 0x3B0, bytes([0x80 | k, 0x22, 0, 0, 0, 0, 0, 0xFF]))
                     for k in range(10)], key=lambda m: m.timestamp)
    _record(log, msgs)
    got = _replay_and_receive(log, "foreign", "--speed", "8", "--json", str(tmp_path / "r.json"))
    out = capsys.readouterr().out
    assert out.count("0x3B0 (GW_Status): NOT the gateway's") == 1 and "replaying them" in out
    assert "does not decode under our DBC" in out
    assert len(got) == 110 and sum(m.arbitration_id == 0x3B0 for m in got) == 10
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["dropped_ids"] == [] and summary["gateway_id_verdicts"][0]["ours"] is False


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_stop_cleanly_with_the_summary(tmp_path, sig):
    log = tmp_path / "run.log"
    _record(log, periodic_log(100, period=0.01))
    proc = subprocess.Popen([sys.executable, "-u", "-m", "rcp_gateway.cli.main", "replay", str(log),
                             "--channel", "rcp-sig", "--interface", "virtual", "--loop", "inf",
                             "--json", str(tmp_path / "r.json")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert "replaying" in proc.stdout.readline()
        time.sleep(0.5)
        proc.send_signal(sig)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, err
    assert "interrupted" in out and "Traceback" not in err
    summary = json.loads((tmp_path / "r.json").read_text())
    assert summary["interrupted"] and summary["frames_sent"] > 10 and summary["loops_requested"] is None
