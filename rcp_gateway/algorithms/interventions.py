"""The one definition of each ESC intervention count, for every algorithm, live and offline.

Three counts, because each answers a different question (docs/algorithms.md, "Interventions"):

* **episodes** (also reported as `interventions`): an episode is a time in which the
  commanded target pressure of any wheel is above `threshold_bar`. Episodes separated by
  gaps shorter than `merge_gap` are one episode (a pressure dip inside one correction is
  not a new intervention); episodes shorter than `min_duration` after merging are chatter
  and not counted. An episode starts at the first sample above the threshold and ends at
  the first sample back at or below it (or at the last sample seen, if the record ends
  inside it). What a driver would call "the ESC stepped in".
* **activations**: the controller's own entry-to-exit spans (its state machine, reported by
  the caller as `engaged`; the commanded pressures when the controller reports none). No
  merging and no minimum length: every entry counts. What the control logic decided.
* **pressure_cycles**: per wheel, each build-up above `threshold_bar` and release back to at
  or below `threshold_bar - cycle_hysteresis_bar`, summed over the four wheels (a cycle still
  open at the end of the record counts). The unit the HCU's durability is rated in (thesis
  Table 4.5: control cycles of the hydraulic unit).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from rcp_gateway.wire.codec import WHEELS


@dataclass
class InterventionEpisode:
    start: float
    end: float
    wheels: tuple[str, ...]                    # wheels that were above the threshold
    peak_pressure_bar: float
    peak_pressure_per_wheel_bar: tuple[float, float, float, float]
    trigger: Any = None                        # what the controller said started it

    @property
    def duration(self) -> float:
        return self.end - self.start

    def to_dict(self) -> dict:
        trig = self.trigger
        if isinstance(trig, Mapping):
            trig = {str(k): (float(v) if isinstance(v, (int, float)) else str(v))
                    for k, v in trig.items()}
        elif trig is not None and not isinstance(trig, (int, float, str)):
            trig = str(trig)
        return {"start": float(self.start), "end": float(self.end),
                "duration": float(self.duration), "wheels": list(self.wheels),
                "peak_pressure_bar": float(self.peak_pressure_bar),
                "peak_pressure_per_wheel_bar": dict(zip(WHEELS,
                                                        map(float, self.peak_pressure_per_wheel_bar))),
                "trigger": trig}


@dataclass
class _Open:
    start: float
    last_above: float
    end: float | None            # first time back below (None while above)
    peaks: list[float]
    trigger: Any


@dataclass
class InterventionCounter:
    """Streaming counter: call update() once per sample, finish() at the end of the record."""
    threshold_bar: float = 5.0
    min_duration: float = 0.05     # s: shorter (after merging) is chatter
    merge_gap: float = 0.20        # s: shorter gaps join two episodes
    cycle_hysteresis_bar: float = 1.0   # a wheel's cycle ends at <= threshold - this (no chatter count at 5 bar)
    episodes: list[InterventionEpisode] = field(default_factory=list)
    activations: int = 0           # controller entries (entry-to-exit spans begun)
    pressure_cycles: list[int] = field(default_factory=lambda: [0, 0, 0, 0])   # per wheel FL FR RL RR
    _open: _Open | None = field(default=None, repr=False)
    _t_last: float | None = field(default=None, repr=False)
    _engaged: bool = field(default=False, repr=False)
    _building: list[bool] = field(default_factory=lambda: [False] * 4, repr=False)

    def update(self, t: float, target_pressure_bar: Sequence[float],
               trigger: Any = None, engaged: bool | None = None) -> InterventionEpisode | None:
        """Feed one sample. engaged: the controller's entry/exit state this sample (None: the
        controller does not say; any target pressure > 0 then stands for it). Returns an
        episode when one is final (so the caller can log it)."""
        if self._t_last is not None and t < self._t_last:
            raise ValueError(f"time went backwards: {t} < {self._t_last}")
        self._t_last = t
        four = target_pressure_bar.__class__ is tuple and len(target_pressure_bar) == 4
        if four:
            p0, p1, p2, p3 = target_pressure_bar
        if engaged is None:
            # (a 4-tuple: any() over it as an or-chain, which stops where any() stops)
            engaged = (p0 > 0.0 or p1 > 0.0 or p2 > 0.0 or p3 > 0.0) if four else any(
                p > 0.0 for p in target_pressure_bar)
        if engaged and not self._engaged:
            self.activations += 1
        self._engaged = bool(engaged)
        threshold = self.threshold_bar
        building = self._building
        if four:
            # (the commands' 4-tuple: any(above) from the same four comparisons, all made, no list)
            a0, a1, a2, a3 = p0 > threshold, p1 > threshold, p2 > threshold, p3 > threshold
            any_above = bool(a0 or a1 or a2 or a3)
            if not any_above and self._open is None and not any(building):
                return None          # idle: nothing above, nothing building, no episode open
        else:
            any_above = any([p > threshold for p in target_pressure_bar])
        if any_above or any(building):
            # (with no wheel above the threshold and none building up, this loop changes nothing:
            # skipped in the idle cycles, most of them)
            release = threshold - self.cycle_hysteresis_bar
            for i, p in enumerate(target_pressure_bar):
                if not building[i] and p > threshold:
                    building[i] = True
                    self.pressure_cycles[i] += 1
                elif building[i] and p <= release:
                    building[i] = False
        done = None
        ep = self._open
        if any_above:
            if ep is not None and ep.end is not None and t - ep.end >= self.merge_gap:
                done = self._close()
                ep = None
            if ep is None:
                self._open = ep = _Open(t, t, None, [0.0] * 4, trigger)
            ep.end = None
            ep.last_above = t
            for i, p in enumerate(target_pressure_bar):
                if p > ep.peaks[i]:
                    ep.peaks[i] = float(p)
        elif ep is not None:
            if ep.end is None:
                ep.end = t
            if t - ep.end >= self.merge_gap:
                done = self._close()
        return done

    def finish(self, t: float | None = None) -> InterventionEpisode | None:
        """End of record: close an open episode (at t, or the last sample time)."""
        if self._open is None:
            return None
        if self._open.end is None:
            self._open.end = t if t is not None else self._t_last
        return self._close()

    def _close(self) -> InterventionEpisode | None:
        ep, self._open = self._open, None
        assert ep is not None and ep.end is not None
        if ep.end - ep.start < self.min_duration:
            return None
        wheels = tuple(w for w, p in zip(WHEELS, ep.peaks) if p > self.threshold_bar)
        out = InterventionEpisode(ep.start, ep.end, wheels, max(ep.peaks), tuple(ep.peaks),
                                  ep.trigger)
        self.episodes.append(out)
        return out

    @property
    def count(self) -> int:
        return len(self.episodes)

    def counts(self) -> dict:
        """The three counts (`intervention_counts` in every JSON that reports an algorithm)."""
        return {"episodes": self.count, "activations": self.activations,
                "pressure_cycles": sum(self.pressure_cycles),
                "pressure_cycles_per_wheel": dict(zip(WHEELS, self.pressure_cycles))}

    def to_dict(self) -> dict:
        return {"threshold_bar": self.threshold_bar, "min_duration": self.min_duration,
                "merge_gap": self.merge_gap, "cycle_hysteresis_bar": self.cycle_hysteresis_bar,
                "count": self.count, "counts": self.counts(),
                "episodes": [e.to_dict() for e in self.episodes]}


COUNT_NAMES = ("episodes", "activations", "pressure_cycles")


def engaged_of(command) -> bool | None:
    """The controller's entry/exit state from its command's diagnostics ('intervention'),
    None if it reports none (then the counter falls back to the commanded pressures)."""
    v = command.diagnostics.get("intervention")
    return None if v is None else v > 0.5


def count_all(times: Iterable[float], pressures: Iterable[Sequence[float]],
              triggers: Iterable[Any] | None = None, engaged: Iterable[bool | None] | None = None,
              **options) -> InterventionCounter:
    """Offline: the same counter over a whole record. pressures: per sample FL FR RL RR, bar;
    engaged: the controller's entry/exit state per sample (optional)."""
    counter = InterventionCounter(**options)
    trig_iter = iter(triggers) if triggers is not None else None
    eng_iter = iter(engaged) if engaged is not None else None
    for t, p in zip(times, pressures, strict=True):
        counter.update(float(t), tuple(float(x) for x in p),
                       next(trig_iter) if trig_iter is not None else None,
                       next(eng_iter) if eng_iter is not None else None)
    counter.finish()
    return counter


def count_interventions(times: Iterable[float], pressures: Iterable[Sequence[float]],
                        triggers: Iterable[Any] | None = None,
                        **options) -> list[InterventionEpisode]:
    """Offline episodes (see count_all for all three counts)."""
    return count_all(times, pressures, triggers, **options).episodes
