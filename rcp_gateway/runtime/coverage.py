"""Coverage: how much of a run an algorithm could actually see.

An intervention count is only as good as its coverage. A controller that was in the safe
state (passive, zero pressure) because an input it needs was stale, implausible, missing or
invalid could not have intervened, so "0 interventions" over a log it could barely see
means nothing. Every place that reports a count (compare, run, simulate, the reports)
reports it with this summary beside it:

- coverage: the share of the gateway's cycles in which the algorithm could act, i.e. its
  command carried no fault (all its inputs fresh and plausible, no controller exception);
- safe_state_s: the time it spent in the safe state, by named fault (cycles x period);
- status: `covered` (coverage >= COVERED_THRESHOLD), `partial` (below it), `uncovered`
  (not one cycle), or `not applicable` (the car/bus does not have an input it needs; no
  coverage then).

The threshold is 95 % of the cycles: a few start-up cycles before the first frames and the
odd late frame stay "covered"; a logger that dropped the yaw-rate frames for a tenth of the
drive does not.

A live run (`rcp-gateway run`) starts before the plant does: until the first complete set of
inputs (every frame the gateway expects received once) it waits, and those cycles are not
counted at all (InputWait: neither as cycles nor as missing inputs; the summary says how long
it waited). A gap after the inputs arrived counts as missing, as everywhere. A log's comparison
(`rcp-gateway compare`) leaves out the same wait at the log's start, by the same rule, so that
a recording gives the same coverage offline as it did live (a car's ECUs do not all start
sending in the same cycle); a log that never carries a complete set is counted from its first
frame. A lockstep run has no such wait (the plant starts with the gateway): it counts every
cycle.
"""
from __future__ import annotations

from typing import Mapping

COVERED_THRESHOLD = 0.95
COVERED, PARTIAL, UNCOVERED, NOT_APPLICABLE = "covered", "partial", "uncovered", "not applicable"
STATUSES = (COVERED, PARTIAL, UNCOVERED, NOT_APPLICABLE)


def status_of(coverage: float | None, threshold: float = COVERED_THRESHOLD) -> str:
    if coverage is None:
        return NOT_APPLICABLE
    if coverage >= threshold:
        return COVERED
    return PARTIAL if coverage > 0.0 else UNCOVERED


def coverage_summary(cycles: int, fault_cycles: Mapping[str, int], period: float,
                     threshold: float = COVERED_THRESHOLD) -> dict:
    """The coverage of one algorithm from the gateway's cycle count and its safe-state
    cycles by fault (Gateway.fault_cycles[name])."""
    safe = sum(fault_cycles.values())
    coverage = (cycles - safe) / cycles if cycles > 0 else 0.0
    coverage = min(max(coverage, 0.0), 1.0)
    return {"coverage": coverage, "status": status_of(coverage, threshold),
            "covered_cycles": cycles - safe, "cycles": cycles, "threshold": threshold,
            "safe_state_s": {k: round(n * period, 9) for k, n in
                             sorted(fault_cycles.items(), key=lambda kv: (-kv[1], kv[0]))}}


def not_applicable_summary(missing: tuple[str, ...] | list[str]) -> dict:
    return {"coverage": None, "status": NOT_APPLICABLE, "covered_cycles": 0, "cycles": 0,
            "threshold": COVERED_THRESHOLD, "safe_state_s": {}, "missing_inputs": list(missing)}


class InputWait:
    """The gateway's wait for its first complete set of inputs, watched after every cycle
    (`observe(gateway)`, e.g. as run_realtime's on_cycle): the cycles until then and their
    safe-state cycles by fault, which gateway_coverage (a live run) and compare's
    shadow_results (a log) then leave out (`counted`). "Complete": every frame
    the gateway expects (its snapshot's `expected`) has been received at least once; what
    happens after that (a gap, a late frame) is counted as usual."""

    def __init__(self):
        self.complete = False            # the first complete set of inputs has arrived
        self.cycles = 0                  # the gateway's cycles before it
        self.fault_cycles: dict[str, dict[str, int]] = {}   # their safe-state cycles, by algorithm and fault
        self.period = 0.0

    def observe(self, gateway) -> None:
        if self.complete:
            return
        snap = gateway.snapshot
        received = snap.received_at
        if all(f in received for f in snap.expected):
            self.complete = True          # this cycle had them all: it counts, and so on from here
            return
        self.cycles = gateway.counters.cycles
        self.fault_cycles = {name: dict(c) for name, c in gateway.fault_cycles.items()}
        self.period = gateway.config.period

    def counted(self, name: str, cycles: int, fault_cycles: Mapping[str, int]) -> tuple[int, dict[str, int]]:
        """(cycles, safe-state cycles by fault) of algorithm `name` without the wait's: the
        gateway's counts (cycles, fault_cycles[name]) less those of the cycles before the first
        complete set of inputs (faults left with no cycle dropped)."""
        before = self.fault_cycles.get(name, {})
        return cycles - self.cycles, {k: n - before.get(k, 0) for k, n in fault_cycles.items()
                                      if n - before.get(k, 0) > 0}

    @property
    def waited_s(self) -> float:
        return round(self.cycles * self.period, 9)

    def to_dict(self) -> dict:
        return {"waited_s": self.waited_s, "cycles": self.cycles, "complete": self.complete}

    def describe(self, log: bool = False) -> str:
        """'waited 1.23 s (246 cycles) for the first inputs, not counted as missing' (or: none
        came); see describe_input_wait."""
        return describe_input_wait(self.to_dict(), log)


def describe_input_wait(wait: Mapping, log: bool = False) -> str:
    """An InputWait.to_dict() in words. log: the wait at a recorded log's start (compare),
    where no complete set means the cycles are counted from the first frame."""
    waited_s, cycles = wait["waited_s"], wait["cycles"]
    if log:
        if not wait["complete"]:
            return (f"no complete set of inputs in the log ({cycles} cycles): not every expected "
                    f"frame is in it; counted from the first frame")
        return (f"waited {waited_s:.2f} s ({cycles} cycles) for the first inputs "
                f"(the log not yet carrying them all): not counted as missing")
    if not wait["complete"]:
        return (f"no complete set of inputs in {waited_s:.2f} s ({cycles} cycles): "
                f"the plant or the car never sent every frame")
    return (f"waited {waited_s:.2f} s ({cycles} cycles) for the first inputs "
            f"(the plant or the car not yet sending them all): not counted as missing")


def gateway_coverage(gateway, wait: InputWait | None = None) -> dict[str, dict]:
    """Coverage of every algorithm the gateway ran (active and shadows). wait (default: the
    gateway's `input_wait`, set by `rcp-gateway run`): the cycles before the first complete set
    of inputs are left out (InputWait); without one every cycle counts (lockstep; compare
    leaves out its own wait in lockstep.compare.shadow_results)."""
    if wait is None:
        wait = getattr(gateway, "input_wait", None)   # (getattr: any object with interventions)
    cycles, period = gateway.counters.cycles, gateway.config.period
    out = {}
    for name in gateway.interventions:
        faults = gateway.fault_cycles[name]
        if wait is not None and wait.cycles:
            out[name] = coverage_summary(*wait.counted(name, cycles, faults), period)
            out[name]["waited_for_inputs_s"] = wait.waited_s
        else:
            out[name] = coverage_summary(cycles, faults, period)
    return out


def format_count(count: int | None, cov: Mapping | None) -> str:
    """A count as it may be printed: clean only when covered. Never a bare number for a run
    the algorithm could barely see."""
    if cov is None:
        return "-" if count is None else str(count)
    status = cov["status"]
    if status == NOT_APPLICABLE:
        return "not applicable"
    if status == COVERED:
        return str(count)
    return (f"{count} ({status}: coverage {100.0 * cov['coverage']:.1f} % of cycles, "
            f"< {100.0 * cov['threshold']:.0f} %)")


def format_safe_state(cov: Mapping, limit: int = 3) -> str:
    """'yaw_rate_stale 12.34 s, ...' (the longest first)."""
    items = list(cov.get("safe_state_s", {}).items())
    text = ", ".join(f"{k} {v:.2f} s" for k, v in items[:limit])
    return text + (f", ... {len(items) - limit} more" if len(items) > limit else "")


def total_by_status(entries) -> dict:
    """Totals over several runs/logs of one algorithm, keeping covered and partial apart.
    entries: iterable of (count or None, coverage summary)."""
    out = {s: {"logs": 0, "interventions": 0} for s in STATUSES}
    cycles = covered = 0
    for count, cov in entries:
        s = out[cov["status"]]
        s["logs"] += 1
        if count is not None and cov["status"] != NOT_APPLICABLE:
            s["interventions"] += count
        cycles += cov.get("cycles", 0)
        covered += cov.get("covered_cycles", 0)
    out[NOT_APPLICABLE].pop("interventions")
    return {"coverage": covered / cycles if cycles else None, "cycles": cycles,
            "covered_cycles": covered, "threshold": COVERED_THRESHOLD, **out}
