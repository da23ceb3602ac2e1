"""A live foreign car, listen-only: `rcp-gateway run --map MAP --listen-only --shadow ALG[,ALG]`.

The gateway on any python-can bus, in real time, decoding the car's frames through the
signal map (or our own DBC without --map), every requested algorithm in shadow mode, and
transmitting nothing (GatewayConfig.transmit = False: no 0x3A0, no status frame, not even
the last passive command on the way out). The set-up, the decoder's counts and the
per-algorithm results are compare's own (compare.shadow_setup, CountingSource,
shadow_results), so the table and the JSON are those of `rcp-gateway compare`, with one
"log" whose path is the channel.

Counting window. Offline, the first cycle is at the first frame and the last at the last
frame. Live, the loop runs before the car's first frame arrives and after its last one (until
--duration, SIGINT or --idle-exit); those cycles say nothing about the car. So coverage and
safe-state time are counted up to the last cycle that received a frame, and from the end of
the wait for the car's first complete set of inputs (runtime.coverage.InputWait, as
`rcp-gateway run`: every frame the source expects received once; its ECUs do not all start
sending in the same cycle): those cycles are not counted at all, neither as cycles nor as
missing inputs; the JSON's "input_wait" says how long it was. A gap after that counts as
missing, as everywhere. If no complete set ever arrives, the window starts at the cycle
before the one that received the first frame, and the frames that never came count as
missing (input_wait "complete": false). Offline, compare leaves out the same wait at the
log's start (the same InputWait), so a recording of the car gives the same coverage offline.

What real time changes against an offline compare of the same frames (docs/signal-maps.md):
the cycle grid is not aligned to the frames (a frame lands in the cycle after its arrival,
up to one period later than offline, plus the scheduling latency), and a late wake-up
skips cycles (Ratekeeper). Both shift input ages by up to a period, so a frame near its
timeout may be stale in one run and fresh in the other: coverage differs by a few cycles,
episode starts/ends by a few periods; a count differs only if an episode is on the edge of
the intervention definition (5 bar, 50 ms, 0.2 s merge).
"""
from __future__ import annotations

import sys
import time
from collections import Counter

from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime.coverage import InputWait
from rcp_gateway.runtime.gateway import Gateway
from rcp_gateway.runtime.realtime import run_realtime
from rcp_gateway.lockstep.compare import CountingSource, LogComparison, shadow_results, shadow_setup, summarize
from rcp_gateway.inputs.sources import InputSource, NativeSource
from rcp_gateway.wire.bus import BusConfig


class _Window:
    """The gateway's counters at the start and at the end of the car's traffic, and the wait
    for its first complete set of inputs (`wait`, which the gateway carries as `input_wait` so
    that its status lines leave it out too)."""

    def __init__(self):
        self.start = None          # (cycles, {name: Counter}) just before the first frame's cycle
        self.end = None            # ... after the last cycle that received a frame
        self._prev = (0, {})
        self._frames = 0
        self.first_t = self.last_t = None
        self.last_frame_wall = None
        self.wait = InputWait()

    @staticmethod
    def _snap(gw: Gateway):
        return gw.counters.cycles, {n: Counter(c) for n, c in gw.fault_cycles.items()}

    def __call__(self, gw: Gateway) -> None:
        gw.input_wait = self.wait
        self.wait.observe(gw)
        n = gw.counters.frames_received
        if n != self._frames:
            self._frames = n
            self.last_frame_wall = time.monotonic()
            if self.start is None:
                self.start = self._prev
            self.end = self._snap(gw)
        elif self.start is None:
            self._prev = self._snap(gw)

    def counts(self, gw: Gateway):
        if self.start is None:
            return 0, {n: Counter() for n in gw.fault_cycles}
        (c0, f0), (c1, f1) = self.start, self.end
        if self.wait.complete and self.wait.cycles > c0:
            # from the end of the wait: its last cycle's counters (InputWait), not the first frame's
            c0, f0 = self.wait.cycles, {n: Counter(c) for n, c in self.wait.fault_cycles.items()}
        return c1 - c0, {n: f1[n] - f0.get(n, Counter()) for n in f1}


def listen_only(bus_config: BusConfig, algorithms, *, source: InputSource | None = None,
                rate_hz: float = 200.0, vehicle: ControllerVehicleParams | None = None,
                duration: float | None = None, time_scale: float = 1.0, status_every: float = 1.0,
                idle_exit: float | None = None, out=sys.stderr, source_channel: str | None = None,
                wrap_bus=None) -> dict:
    """Run until duration / signal / idle_exit s (wall) without frames after the first.
    Returns compare's JSON (summarize) for one live "log", with "timing" added. wrap_bus: as
    run_realtime's (e.g. `run --listen-only --record`'s tap)."""
    vehicle = vehicle or ControllerVehicleParams.from_toml()
    source = source or NativeSource()
    setup = shadow_setup(source, algorithms, rate_hz, vehicle)
    source.reset()
    frames_by_id: Counter = Counter()
    times = {"first": None, "last": None}

    def before(msg):          # every frame of the source's channel (the gateway skips the others)
        frames_by_id[msg.arbitration_id] += 1
        if times["first"] is None:
            times["first"] = msg.timestamp
        if time_scale != 1.0:
            # the bus stamps wall time; a slowed clock (--time-scale, emulated CPUs) slows the
            # traffic's time by the same factor, and the map's freshness is in the traffic's time
            msg.timestamp = times["first"] + (msg.timestamp - times["first"]) / time_scale
        times["last"] = msg.timestamp

    decoder = CountingSource(source, source_channel, before)

    window = _Window()

    def idle() -> bool:
        return (idle_exit is not None and window.last_frame_wall is not None
                and time.monotonic() - window.last_frame_wall > idle_exit)

    gw = run_realtime(bus_config, setup.config, vehicle=vehicle, duration=duration, time_scale=time_scale,
                      status_every=status_every, out=out, source=decoder, on_cycle=window, should_stop=idle,
                      wrap_bus=wrap_bus)
    cycles, faults = window.counts(gw)
    res = LogComparison(f"{bus_config.interface}:{bus_config.channel}", "live", source.name, rate_hz)
    res.frames = gw.counters.frames_received
    res.start_s, res.end_s = times["first"], times["last"]
    res.duration_s = (res.end_s - res.start_s) if res.start_s is not None else 0.0
    res.cycles = cycles
    res.frames_by_id = {f"0x{i:03X}": n for i, n in sorted(frames_by_id.items())}
    res.decoded = dict(sorted(decoder.delivered.items()))
    res.ignored_frames = decoder.ignored
    res.rejected = sum(decoder.rejected.values())
    res.rejected_by_reason = dict(sorted(decoder.rejected.items()))
    res.rejected_examples = decoder.examples
    res.algorithms = shadow_results(setup, source, decoder, cycles=cycles, interventions=gw.interventions,
                                    fault_cycles=faults)
    res.source_report = source.report()
    res.evaluation = {"sine_with_dwell": False, "reason": "live: no maneuver evaluation"}
    data = summarize([res.to_dict()], setup.algorithms, rate_hz, source)
    timing = gw.timing()
    timing["frames_sent"] = gw.counters.frames_sent       # 0: listen-only
    data["timing"] = timing
    data["listen_only"] = True
    data["input_wait"] = window.wait.to_dict()
    if out is not None and (window.wait.cycles or not window.wait.complete):
        print(f"coverage: {window.wait.describe()}", file=out, flush=True)
    return data
