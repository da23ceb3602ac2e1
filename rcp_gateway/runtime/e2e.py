"""End-to-end check of the protected input frames on the receiving side: alive counter and
validity hysteresis (AUTOSAR E2E Profile 1's receiver state machine, in the spirit of
opendbc's CANParser counter check).

The codec has checked each frame's CRC (a mismatch never reaches the snapshot, it is
reported here with `crc_error`). This check judges the alive counter against the previous
accepted frame of the same ID (delta = (counter - previous) mod 16):

- delta 0: **repeated** (a duplicate, or a sender whose counter is stuck): the frame is
  not used, so it does not refresh the input; a sender that only repeats itself goes
  stale by its timeout.
- delta 1: in sequence.
- delta 2..MAX_DELTA: in sequence with delta-1 **lost** frames (counted); the data is
  used, the timeout judges the gap.
- any other delta (a jump, or an older frame overtaken: reordering gives 15): **wrong
  sequence**: not used, the counter is taken as the new reference.
- after a gap longer than the frame's timeout (already reported stale), any other counter
  is accepted as a new start (resync): the timeout has said it all.

Validity hysteresis: a CRC error or a wrong sequence makes the frame invalid. Its signals
are handed over as NaN and the fault `<input>_e2e` (e.g. `yaw_rate_e2e`) is raised until
`recovery_frames` consecutive frames in sequence have arrived (default: as many frames as
the timeout lasts, 4), so one bad frame costs the ESC about one timeout, and a burst of bad
frames keeps it passive until the sender is clean again.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass

COUNTER_MODULO = 16
MAX_DELTA = 3            # up to 2 frames lost in a row is "some lost", more is a wrong sequence
KINDS = ("repeated", "lost", "wrong_sequence", "crc_error", "resync")


@dataclass
class _State:
    counter: int | None = None
    last_t: float | None = None
    good_needed: int = 0          # consecutive in-sequence frames still needed to be valid again


class AliveCounterCheck:
    def __init__(self, timeouts: dict[str, float], recovery_frames: int = 4):
        """timeouts: {frame name: timeout s} of the protected frames this receiver expects."""
        if not (isinstance(recovery_frames, int) and recovery_frames >= 1):
            raise ValueError(f"recovery_frames must be an integer >= 1, got {recovery_frames!r}")
        self.timeouts = dict(timeouts)
        self.recovery_frames = recovery_frames
        self._state = {f: _State() for f in self.timeouts}
        self._invalid: set[str] = set()           # frames with good_needed > 0 (asked every cycle)
        self.counts: Counter = Counter()          # "<frame>:<kind>" -> frames (lost: frames lost)

    def accept(self, frame: str, counter: int, t: float) -> bool:
        """Judge a frame that passed its CRC, received at t. True: use its values."""
        st = self._state[frame]
        prev, prev_t = st.counter, st.last_t
        if counter == prev:      # never new data, even after a gap: a stuck sender stays stale
            self.counts[f"{frame}:repeated"] += 1
            return False
        if prev is None or prev_t is None or t - prev_t > self.timeouts[frame]:
            if prev is not None:
                self.counts[f"{frame}:resync"] += 1
            self._advance(frame, st, counter, t)
            return True
        delta = (counter - prev) % COUNTER_MODULO
        if delta == 1 and not st.good_needed:      # in sequence, valid: _advance written in
            st.counter, st.last_t = counter, t
            return True
        if delta == 0:
            self.counts[f"{frame}:repeated"] += 1
            return False
        if delta <= MAX_DELTA:
            if delta > 1:
                self.counts[f"{frame}:lost"] += delta - 1
            self._advance(frame, st, counter, t)
            return True
        self.counts[f"{frame}:wrong_sequence"] += 1
        st.counter, st.last_t = counter, t     # new reference, but not valid yet
        st.good_needed = self.recovery_frames
        self._invalid.add(frame)
        return False

    def crc_error(self, frame: str, t: float) -> None:
        """A frame of this ID failed its CRC (rejected by the codec)."""
        if frame not in self._state:
            return
        self.counts[f"{frame}:crc_error"] += 1
        self._state[frame].good_needed = self.recovery_frames
        self._invalid.add(frame)

    def _advance(self, frame: str, st: _State, counter: int, t: float) -> None:
        """A frame in sequence: one step towards valid."""
        st.counter, st.last_t = counter, t
        if st.good_needed:
            st.good_needed -= 1
            if not st.good_needed:
                self._invalid.discard(frame)

    def invalid_frames(self) -> tuple[str, ...]:
        return tuple(self._invalid) if self._invalid else ()

    def rejected(self) -> int:
        """Frames not used: CRC errors, repeats and wrong sequences."""
        return sum(n for k, n in self.counts.items() if k.rsplit(":", 1)[1] in ("repeated", "wrong_sequence", "crc_error"))
