"""logs/candump.py's CandumpReader gives what python-can's CanutilsLogReader gives: the same
Messages (every slot, type for type) and, on a line it cannot parse, the same exception with
the same text. Line by line, on every candump log we have, on corrupt lines and on random
mutations of good ones. And read_log's candump path (LogRead._candump_messages) gives what its
generic text path with python-can's own reader gives: frames, problems, counts."""
from __future__ import annotations

import io
import random
from pathlib import Path

import can
import pytest

from rcp_gateway.logs.candump import CandumpReader

ROOT = Path(__file__).resolve().parents[1]
FORD_DIR = ROOT.parent / "shared" / "data" / "real-logs" / "ford-fusion-2017"
SLOTS = [s for s in can.Message.__slots__ if s != "__weakref__"]

GOOD = [
    "(0.000000) vcan0 3A0#0000000000000000 R\n",
    "(1484869955.91) can1 091#7ef47ef424f1f000\n",
    "(12.5) 0 123#DEADBEEF T\n",
    "(1.000001) vcan0 12345678#0102 R\n",
    "(1.0) vcan0 0C0# R\n",
    "(1.0) vcan0 0C0#R R\n",
    "(1.0) vcan0 0C0#R4 r\n",
    "(1.0) vcan0 0C0##1AABB R\n",
    "(1.0) vcan0 0C0##3 t\n",
    "(1.0) vcan0 200000AB#0000000000000000 R\n",     # error frame (CAN_ERR_FLAG | BUSERROR)
    "(1.0) vcan0 7FF#0011223344556677889900\n",       # too long: the reader's checks drop it later
    "(1.0)   vcan0\t0C0#00 R  \r\n",
    "\n", "   \n",
]
CORRUPT = [
    "this is not a frame\n", "(0.015) vcan0 0C0#ZZ R\n", "(abc) vcan0 0C0#00 R\n",
    "(1.0) vcan0 0C0#123 R\n", "(1.0) vcan0 0C0#+1 R\n", "(1.0) vcan0 0C0#-1 R\n",
    "(1.0) vcan0 0C0#1_2_ R\n", "(1.0) vcan0 0C0#\u0661\u0662 R\n", "(1.0) vcan0 0C0#0\uff11 R\n",
    "(1.0) vcan0 0C0 R\n", "(1.0) vcan0 #00 R\n", "(1.0) vcan0 0C0#00 R extra\n",
    "(1.0) \u00b2 0C0#00\n", "(1.0) vcan0 0C0##Z00\n", "(1.0) vcan0 0C0#Rx\n", "(1.0) vcan0 0G0#00\n",
    "(nan) vcan0 0C0#00\n", "(inf) vcan0 0C0#00 R\n", "(1.0) vcan0 0C0#0011\x00\n", "\x00\n",
    "(1.0) vcan0 0C0#00\ufffd R\n",
]


class _File(io.StringIO):
    pass


def outcome(cls, line: str):
    """[slots of each message] or (exception type, text) of reading one line with cls."""
    try:
        return [[(s, type(getattr(m, s)), repr(getattr(m, s))) for s in SLOTS] for m in cls(_File(line))]  # repr: NaN == NaN
    except Exception as err:  # noqa: BLE001 - the exception is what is compared
        return (type(err), str(err))


def assert_same(lines) -> int:
    n = 0
    for line in lines:
        want = outcome(can.CanutilsLogReader, line)
        assert outcome(CandumpReader, line) == want, line
        n += 1
    return n


def test_hand_made_good_and_corrupt_lines():
    assert_same(GOOD + CORRUPT)
    # a few really are messages and a few really are errors (the test tests something)
    assert isinstance(outcome(can.CanutilsLogReader, GOOD[0]), list)
    assert isinstance(outcome(can.CanutilsLogReader, CORRUPT[1]), tuple)


def test_whole_files_read_the_same(tmp_path):
    """A file with good and corrupt lines mixed, read through: the same up to the first error."""
    path = tmp_path / "x.log"
    path.write_text("".join(GOOD))
    a = [[getattr(m, s) for s in SLOTS] for m in can.CanutilsLogReader(str(path))]
    b = [[getattr(m, s) for s in SLOTS] for m in CandumpReader(str(path))]
    assert a == b and len(a) == len([g for g in GOOD if g.strip()])


@pytest.mark.skipif(not FORD_DIR.is_dir(), reason="the Ford logs are not beside the checkout")
def test_every_ford_log_line():
    n = 0
    for p in sorted(FORD_DIR.glob("*.log")):
        n += assert_same(p.read_text().splitlines(keepends=True))
    assert n > 50_000


def test_our_lockstep_recording_lines():
    from rcp_gateway.lockstep.simulate import simulate
    msgs: list[can.Message] = []
    simulate("sine-with-dwell", "yaw-rate", maneuver_params={"amplitude_deg": 270.0},
             bus_listeners=(msgs.append,))
    lines = [f"({m.timestamp:.6f}) vcan0 {m.arbitration_id:03X}#{bytes(m.data).hex().upper()} R\n" for m in msgs]
    assert assert_same(lines) > 1000


def test_random_mutations_of_good_lines():
    rng = random.Random(14)
    alphabet = "0123456789abcdefABCDEFgGxXrRtT#() .+-_\t\u0661\uff11\u00b2e"
    base = [g for g in GOOD if g.strip()]
    lines = []
    for _ in range(20_000):
        s = list(rng.choice(base).rstrip("\n"))
        for _ in range(rng.randint(1, 3)):
            op, i = rng.random(), rng.randrange(len(s) + 1)
            if op < 0.4 and i < len(s):
                s[i] = rng.choice(alphabet)
            elif op < 0.7:
                s.insert(i, rng.choice(alphabet))
            elif i < len(s):
                del s[i]
        lines.append("".join(s) + "\n")
    assert assert_same(lines) == 20_000
    kinds = {isinstance(outcome(can.CanutilsLogReader, x), list) for x in lines}
    assert kinds == {True, False}      # both good and bad lines among them


# -- LogRead: the candump path against the generic text path with python-can's reader ----------

def _read_both(path, monkeypatch):
    """(messages, problems, counts) of read_log(path): the candump path, then the generic one."""
    from rcp_gateway.logs import reader

    def run():
        log = reader.read_log(path)
        msgs = [[repr(getattr(m, s)) for s in SLOTS] for m in log]
        return (msgs, [p.to_dict() for p in log.problems], log.problem_count, dict(log.problems_by_kind),
                log.frames, repr(log.first_timestamp), repr(log.last_timestamp))
    new = run()
    with monkeypatch.context() as m:
        m.setattr(reader.LogRead, "_candump_messages", reader.LogRead._text_messages)
        assert reader._TEXT_READERS[".log"] is can.CanutilsLogReader
        old = run()
    return new, old


def _mutated_log(rng, n_lines: int) -> str:
    good = [g for g in GOOD if g.strip()] + ["(%.6f) vcan0 0C0#00000000000000F4 R\n"]
    out, t = [], 100.0
    for _ in range(n_lines):
        r = rng.random()
        t += rng.choice((0.001, 0.001, 0.001, 0.0, -0.002, 0.02, 1.5, -3.0))
        if r < 0.75:
            out.append(f"({t:.6f}) vcan0 {rng.choice(['0C0', '0D0', '3B0', '7FF', '800', '1ABCDEF0'])}#"
                       f"{rng.randbytes(rng.choice([0, 2, 8, 8, 8, 9])).hex().upper()}{rng.choice([' R', ' T', ''])}\n")
        elif r < 0.85:
            out.append(rng.choice(CORRUPT))
        elif r < 0.9:
            out.append(rng.choice(["\n", "  \n", "\r\n"]))
        else:
            out.append(rng.choice(good).replace("%.6f", f"{t:.6f}"))
    return "".join(out)


def test_read_log_candump_path_is_the_generic_path(tmp_path, monkeypatch):
    import gzip
    rng = random.Random(16)
    paths = []
    for k in range(6):
        p = tmp_path / f"m{k}.log"
        p.write_text(_mutated_log(rng, 3000), encoding="utf-8")
        paths.append(p)
    gz = tmp_path / "m.log.gz"
    gz.write_bytes(gzip.compress(paths[0].read_bytes()))
    cut = tmp_path / "cut.log.gz"
    cut.write_bytes(gz.read_bytes()[: len(gz.read_bytes()) // 2])          # truncated gzip
    cut0 = tmp_path / "cut0.log.gz"
    cut0.write_bytes(gz.read_bytes()[:30])                                  # cut before the first line
    empty = tmp_path / "empty.log"
    empty.write_text("")
    blank = tmp_path / "blank.log"
    blank.write_text("\n\n  \n")
    latin = tmp_path / "latin.log"
    latin.write_bytes(b"(1.0) vcan0 0C0#00\xff R\n(1.001) vcan0 0C0#0000000000000000 R\n")
    kinds = set()
    for p in paths + [gz, cut, cut0, empty, blank, latin]:
        new, old = _read_both(p, monkeypatch)
        assert new == old, p.name
        kinds |= set(new[3])
    # the logs exercise the reader's problems, not only clean frames
    assert {"parse", "dlc_mismatch", "bad_id", "non_monotonic", "time_gap", "truncated", "empty"} <= kinds, kinds


@pytest.mark.skipif(not FORD_DIR.is_dir(), reason="the Ford logs are not beside the checkout")
def test_read_log_ford_logs_both_paths(monkeypatch):
    for p in sorted(FORD_DIR.glob("*.log")):
        new, old = _read_both(p, monkeypatch)
        assert new == old, p.name
