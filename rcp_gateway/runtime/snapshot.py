"""The gateway's view of the bus: the latest value of every input signal, and its age.

Frames are folded in as they are decoded; `inputs(now)` turns the snapshot into the
controllers' `EscInputs`, with a named fault for every expected frame that is missing or
older than its timeout (a few cycle times of that frame). A stale value is handed over
as NaN, so a controller that ignored the fault still could not act on it. Each sample of
yaw rate, steering angle and wheel speed is also checked against the one before it
(`runtime.plausibility`): a jump no car can make gives `<field>_implausible` and NaN, until
the signal has been plausible again for the recovery time.

The time of a frame is its arrival time (the bus message's timestamp, on the gateway's
clock: see `Gateway._arrival`), not the time of the cycle that drained it, so a frame that
waited in the queue through a stall is as old as it really is. E2E-protected frames (alive
counter + CRC, wire.codec) are judged by `runtime.e2e`: a repeated counter does not refresh
the input, a wrong sequence or a CRC error makes the frame invalid (NaN + `<input>_e2e`)
until enough frames in sequence have come.
"""
from __future__ import annotations

import math
from dataclasses import fields

from rcp_gateway.algorithms.interface import SCALAR_FIELDS, WHEEL_FIELDS, EscInputs
from rcp_gateway.frozen import dict_fill_is_init
from rcp_gateway.runtime.e2e import AliveCounterCheck
from rcp_gateway.runtime.plausibility import PlausibilityCheck, PlausibilityLimits
from rcp_gateway.runtime.redundancy import INCONSISTENT_FIELD, RedundancyCheck, RedundancyParams
from rcp_gateway.wire.codec import E2E_FAULTS, INPUT_FRAMES, WHEELS, Codec, Frame

# EscInputs field -> the signals that fill it (code names, see wire.codec.SIGNAL_NAMES)
# Inputs that a bus without the sensor simply lacks (None), rather than a fault.
OPTIONAL_FIELDS = ("lateral_force", "longitudinal_force", "normal_force", "wheel_pressure_bar",
                   "steering_wheel_rate")


class SensorSnapshot:
    def __init__(self, codec: Codec, expected_frames=None, timeout_factor: float = 4.0,
                 timeout_margin: float = 0.0, frame_timeouts=None, missing_inputs=frozenset(),
                 plausibility: PlausibilityLimits | None = PlausibilityLimits(),
                 redundancy: RedundancyParams | None = None):
        """expected_frames: input frames this bus carries (default: every input frame of the DBC).
        A frame's timeout is timeout_factor * its cycle time + timeout_margin (the margin
        covers the reader's own period: a frame is seen at the next cycle, not when it lands).
        frame_timeouts: {frame: seconds} replaces timeout_factor * cycle time for those frames
        (a foreign bus fills our frames at its own rates); the margin is still added.
        missing_inputs: EscInputs fields this bus never has: handed over as None (no such
        sensor), not NaN (which the controllers read as a broken pipeline).
        plausibility: jump limits of the checked signals (None: no check).
        redundancy: the analytical-redundancy cross-check, with the vehicle filled in
        (RedundancyParams().for_vehicle(vehicle); None: no check)."""
        if not timeout_factor >= 1.0:
            raise ValueError(f"timeout_factor must be >= 1 cycle time, got {timeout_factor}")
        self.expected = tuple(expected_frames) if expected_frames is not None else tuple(INPUT_FRAMES)
        unknown = [f for f in self.expected if f not in INPUT_FRAMES]
        if unknown:
            raise ValueError(f"not input frames of the DBC: {unknown}")
        overrides = dict(frame_timeouts or {})
        bad = [f for f in overrides if f not in self.expected]
        if bad:
            raise ValueError(f"frame_timeouts for frames not expected on this bus: {bad}")
        for f, v in overrides.items():
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v > 0):
                raise ValueError(f"frame_timeouts[{f!r}] must be a positive number of seconds, got {v!r}")
        self.timeouts = {f: overrides.get(f, timeout_factor * codec.cycle_time(f)) + timeout_margin
                         for f in self.expected}
        self._signals_of = {f: codec.signal_names(f) for f in self.expected}
        self.missing_inputs = frozenset(missing_inputs)
        unknown_fields = self.missing_inputs - set(SCALAR_FIELDS) - set(WHEEL_FIELDS)
        if unknown_fields:
            raise ValueError(f"missing_inputs are not EscInputs fields: {sorted(unknown_fields)}")
        self.values: dict[str, float] = {}
        self.received_at: dict[str, float] = {}
        self.plausibility = PlausibilityCheck(plausibility) if plausibility is not None else None
        self._cycle = {f: codec.cycle_time(f) for f in self.expected}
        self._counter_of = {f: codec.counter_signal(f) for f in self.expected if codec.is_protected(f)}
        self.e2e = AliveCounterCheck({f: self.timeouts[f] for f in self._counter_of},
                                     recovery_frames=max(1, math.ceil(timeout_factor)))
        self._plan = self._input_plan()
        self._fill = _fill_of(self._plan)
        self.redundancy = RedundancyCheck(redundancy) if redundancy is not None else None
        self._timeout_list = tuple(self.timeouts.items())
        # frame -> (its alive counter signal or None, its cycle time, {its signals in the order
        # they come: those with a plausibility rule}): what update() needs, looked up once a frame
        self._update_plan = {f: (self._counter_of.get(f), self._cycle[f], {}) for f in self.expected}
        # every EscInputs field, in the class's order (inputs() fills a copy of it)
        self._template = dict.fromkeys(_ESC_INPUT_FIELDS)

    def _input_plan(self) -> tuple:
        """What inputs() fills each EscInputs field with, decided once (the frames this bus
        carries do not change): (field, None) for an absent sensor, (field, signal) for a
        scalar, (field, (4 signals)) for a per-wheel field."""
        carried = {sig for f in self.expected for sig in self._signals_of[f]}
        plan = []
        for name in SCALAR_FIELDS:
            plan.append((name, name if name in carried or name not in OPTIONAL_FIELDS else None))
        for name, pattern in WHEEL_FIELDS.items():
            sigs = tuple(pattern.format(w) for w in WHEELS)
            plan.append((name, None if name in OPTIONAL_FIELDS and not any(s in carried for s in sigs) else sigs))
        plan = [(name, None if name in self.missing_inputs else what) for name, what in plan]
        return tuple(plan)

    def update(self, frame: Frame, t: float) -> None:
        """Fold in a decoded frame that arrived at t (gateway clock)."""
        name = frame.name
        plan = self._update_plan.get(name)
        if plan is None:
            return         # not a frame this bus is expected to carry
        counter_signal, cycle, checked_of = plan
        values = frame.values
        if counter_signal is not None:
            counter = values.get(counter_signal)
            # (a frame filled from a foreign bus through a signal map carries no counter of ours)
            if counter is not None and not self.e2e.accept(name, int(counter), t):
                return     # repeated or out of sequence: not used (runtime.e2e)
        self.values.update(values)
        self.received_at[name] = t
        if self.plausibility is not None:
            # only the signals with a rule (check() passes any other at once), in the frame's
            # order: found once per frame and order of its signals (a frame of a given name
            # always carries the same ones), most frames carry none
            keys = tuple(values)
            checked = checked_of.get(keys)
            if checked is None:
                rule = self.plausibility.limits.rule
                checked = tuple(sig for sig in keys if rule(sig) is not None)
                if len(checked_of) < 64:       # (bounded, whatever a source sends)
                    checked_of[keys] = checked
            if checked:
                # the sample's own time if it has one (spacing as sampled), else the arrival
                stamp = frame.timestamp if frame.timestamp else t
                self.plausibility.check_frame(checked, values, stamp, t, cycle)

    def integrity_error(self, frame_name: str, t: float) -> None:
        """A frame of this name failed its CRC (the codec rejected it): E2E hysteresis."""
        if frame_name in self._counter_of:
            self.e2e.crc_error(frame_name, t)

    def ages(self, now: float) -> dict[str, float]:
        """Age of every expected frame in seconds (inf if never received)."""
        return {f: now - self.received_at[f] if f in self.received_at else math.inf
                for f in self.expected}

    def stale_frames(self, now: float) -> tuple[str, ...]:
        return tuple(f for f, age in self.ages(now).items() if not age <= self.timeouts[f])

    def inputs(self, now: float) -> EscInputs:
        received_at, inf = self.received_at, math.inf
        stale = ()
        for f, timeout in self._timeout_list:     # (a loop: nothing is built while all are fresh)
            if not (now - received_at[f] if f in received_at else inf) <= timeout:
                stale += (f,)
        invalid = self.e2e.invalid_frames()
        hidden = {sig for f in (*stale, *invalid) for sig in self._signals_of[f]} if stale or invalid else None
        implausible = _NONE
        plausibility = self.plausibility
        if plausibility is not None:
            bad = plausibility.implausible_signals(now)
            if bad:
                hidden = set(bad) if hidden is None else hidden | bad
            implausible = plausibility.faults(now)
        get, nan = self.values.get, math.nan
        if not hidden:
            # nothing hidden (nearly every cycle): the plan below as one dict display, built once
            # from the plan (_fill_of): the same keys in the same order, the same values
            kw = self._fill(get, nan)
        else:
            kw = self._template.copy()         # the fields in EscInputs' order, filled below
            for name, what in self._plan:
                if what is None:
                    kw[name] = None          # this bus has no such sensor
                elif what.__class__ is str:
                    kw[name] = nan if what in hidden else get(what, nan)
                else:
                    kw[name] = tuple(nan if sig in hidden else get(sig, nan) for sig in what)
        if stale or implausible:
            kw["faults"] = frozenset(INPUT_FRAMES[f] for f in stale) | implausible
        else:
            kw["faults"] = _NONE         # (what the line above gives then: the empty frozenset)
        if invalid:
            kw["faults"] |= frozenset(E2E_FAULTS[f] for f in invalid if f not in stale)
        if self.redundancy is not None:
            # on what the controllers would get (a hidden signal is NaN: its estimate is left out)
            inconsistent = self.redundancy.step(now, kw["steering_wheel_angle"], kw["yaw_rate"],
                                                kw["lateral_accel"], kw["longitudinal_accel"],
                                                kw["wheel_speed"], kw["wheel_pressure_bar"])
            if inconsistent:
                kw["faults"] |= inconsistent
                for fault in inconsistent:     # the named sensor's value is not handed over
                    name = INCONSISTENT_FIELD[fault]
                    kw[name] = (nan,) * 4 if name == "wheel_speed" else nan
        return _esc_inputs(kw)


_NONE: frozenset[str] = frozenset()
_ESC_INPUT_FIELDS = tuple(f.name for f in fields(EscInputs))
# EscInputs is a frozen dataclass: its __init__ sets its 11 fields one by one through
# object.__setattr__ (2.7 us, about a tenth of inputs()). Built every cycle from a dict that
# already holds every field in the class's order, the instance's __dict__ is filled in one
# go instead (0.4 us): the same immutable value (equal, hashed, printed and pickled alike, the
# fields in the same order; tests/test_runtime_snapshot_inputs.py). Only while the class has
# no __post_init__ and no __slots__ (nothing else its __init__ would do); otherwise __init__.
_PLAIN_INIT = dict_fill_is_init(EscInputs, _ESC_INPUT_FIELDS)


def _fill_of(plan: tuple):
    """fill(get, nan): the dict of every EscInputs field in the class's order that inputs() fills
    from the plan when no signal is hidden ('faults' None, set after): None for an absent sensor,
    get(signal, nan) for a scalar, the 4-tuple of get(signal, nan) for a per-wheel field. Made
    once per plan as one dict display (tests/test_perf_runtime5.py: the same dict as the loop)."""
    what_of = dict(plan)
    # (as the template's copy filled in the plan's order: its keys first, then any other)
    names = [*_ESC_INPUT_FIELDS, *(n for n in what_of if n not in _ESC_INPUT_FIELDS)]
    items = []
    for name in names:
        what = what_of.get(name)
        if what is None:
            value = "None"
        elif what.__class__ is str:
            value = f"get({what!r}, nan)"
        else:
            value = "(" + ", ".join(f"get({sig!r}, nan)" for sig in what) + ("," if len(what) == 1 else "") + ")"
        items.append(f"{name!r}: {value}")
    namespace: dict = {}
    exec(compile("def fill(get, nan):\n    return {" + ", ".join(items) + "}\n", "<snapshot fill>", "exec"),
         namespace)
    return namespace["fill"]


def _esc_inputs(kw: dict) -> EscInputs:
    if not _PLAIN_INIT:
        return EscInputs(**kw)
    inputs = object.__new__(EscInputs)
    inputs.__dict__.update(kw)
    return inputs
