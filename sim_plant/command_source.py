"""Does 0x3A0 come from one gateway? The HCU's check for a second (rogue) command sender.

CAN has no sender address: a second node sending 0x3A0 (a replayed log, a forgotten bench
tool, a faulty ECU) is indistinguishable frame by frame from the gateway. Two signs give it
away, and either one makes the command source *ambiguous*:

- rate: more valid commands in the last WINDOW (20 cycles of 0x3A0, 100 ms) than
  RATE_FACTOR (1.5) times the expected count. Expected is the DBC's cycle time, or the
  gateway's own status rate (0x3B0 goes out once per gateway cycle) if that is higher, so
  a gateway run at 1 kHz is not taken for two. Exact repeats within a quarter cycle (a
  frame received twice) do not count: they command nothing new.
- conflict: two different commands within one gateway cycle, i.e. between two 0x3B0
  whose cycle counters follow each other (one gateway sends one 0x3A0 per cycle, and the
  bus keeps one sender's order; a lost or repeated status frame is not judged).
  CONFLICT_CYCLES (3) such cycles within the window, so one glitch is not enough.

Both are counted over arrival times, so a late plant tick that reads several queued frames
at once cannot fake them. The source is unambiguous again when neither holds over a whole
window. What the HCU does while it is ambiguous is the node's decision (sim_plant.node).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

CONDITION = "command_source_ambiguous"


@dataclass
class Episode:
    start: float
    reason: str                 # "conflict" or "rate": what tripped it
    end: float | None = None    # None: still ambiguous

    def to_dict(self) -> dict:
        return dict(self.__dict__)


class CommandSourceMonitor:
    WINDOW_CYCLES = 20
    RATE_FACTOR = 1.5
    CONFLICT_CYCLES = 3

    def __init__(self, cycle_s: float):
        if not cycle_s > 0:
            raise ValueError(f"command cycle time must be positive, got {cycle_s}")
        self.cycle = cycle_s
        self.window = self.WINDOW_CYCLES * cycle_s
        self._commands: deque[float] = deque()    # arrival times of counted commands
        self._statuses: deque[float] = deque()    # arrival times of status frames
        self._conflicts: deque[float] = deque()   # times of cycles with contradictory commands
        self._last: tuple | None = None
        self._last_t = -1.0
        self._in_cycle: set[tuple] = set()        # distinct commands since the last status
        self._counter: int | None = None
        self._settled = False                     # check() found nothing to do since the last arrival
        self.duplicates = 0
        self.conflict_cycles = 0
        self.episodes: list[Episode] = []

    @property
    def ambiguous(self) -> bool:
        return bool(self.episodes) and self.episodes[-1].end is None

    def command(self, content: tuple, t: float) -> None:
        if content == self._last and t - self._last_t < 0.25 * self.cycle:
            self.duplicates += 1
        else:
            self._commands.append(t)
        self._last, self._last_t = content, t
        self._in_cycle.add(content)
        self._settled = False

    def status(self, cycle_counter: int, t: float) -> None:
        self._statuses.append(t)
        if self._counter is not None and cycle_counter == (self._counter + 1) % 65536 \
                and len(self._in_cycle) >= 2:
            self.conflict_cycles += 1
            self._conflicts.append(t)
        self._counter = cycle_counter
        self._in_cycle = set()
        self._settled = False

    def quiet(self, t: float) -> bool:
        """Would check(t) return at once, changing nothing (the shortcut below)?"""
        if not self._settled:
            return False
        edge = t - self.window
        c, s, k = self._commands, self._statuses, self._conflicts
        return not ((c and c[0] <= edge) or (s and s[0] <= edge) or (k and k[0] <= edge))

    def check(self, t: float) -> bool:
        """Update and return the condition at time t."""
        edge = t - self.window
        c, s, k = self._commands, self._statuses, self._conflicts
        if self._settled:
            # Nothing arrived since the last check: unless a time leaves the window, the
            # queues are as the last check left them, and a second check on the same queues
            # changes nothing (an episode it starts or ends would have been started or ended
            # by the first). This is most ticks of the plant node.
            if not ((c and c[0] <= edge) or (s and s[0] <= edge) or (k and k[0] <= edge)):
                episodes = self.episodes
                return bool(episodes) and episodes[-1].end is None       # self.ambiguous
        # (the three queues one after the other, as a loop over them did)
        while c and c[0] <= edge:
            c.popleft()
        while s and s[0] <= edge:
            s.popleft()
        while k and k[0] <= edge:
            k.popleft()
        self._settled = True
        expected = max(self.WINDOW_CYCLES, len(s))
        reason = ("conflict" if len(k) >= self.CONFLICT_CYCLES
                  else "rate" if len(c) > self.RATE_FACTOR * expected else None)
        episodes = self.episodes
        if not (episodes and episodes[-1].end is None):           # not self.ambiguous
            if reason:
                episodes.append(Episode(t, reason))
        elif not k and len(c) <= self.RATE_FACTOR * expected:
            episodes[-1].end = t      # a whole window without either sign
        return bool(episodes) and episodes[-1].end is None


def print_command_source(node: dict) -> None:
    """The plant's view of 0x3A0's sender(s): printed whenever it was not one gateway."""
    episodes = node.get("command_source_episodes") or []
    if episodes:
        spans = ", ".join(f"{e['start']:.3f}-{'end' if e['end'] is None else format(e['end'], '.3f')} s ({e['reason']})"
                          for e in episodes)
        print(f"HCU: command source AMBIGUOUS (a second 0x3A0 sender?) {len(episodes)}x: {spans}; "
              f"{node['commands_ignored']} commands ignored, released to driver pressure; "
              f"{node['command_conflict_cycles']} gateway cycles with two different commands")
