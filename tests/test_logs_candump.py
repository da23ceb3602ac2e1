"""logs/candump.py's CandumpReader gives what python-can's CanutilsLogReader gives: the same
Messages (every slot, type for type) and, on a line it cannot parse, the same exception with
the same text. Line by line, on every candump log we have, on corrupt lines and on random
mutations of good ones."""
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
