"""Clocks the loops run on. The loop code never calls `time` itself: it asks its clock.

- `MonotonicClock`: real time (optionally slowed by `time_scale`, so an emulated CPU can
  run the same code path at a slower but honest pace).
- `SimulatedClock`: lockstep time. `sleep_until` does not sleep: it advances simulated
  time in fixed ticks and calls the tick callbacks (the plant) on the way, so a gateway
  loop that sleeps until its next deadline steps the world up to it.
"""
from __future__ import annotations

import time
from typing import Callable, Protocol


class Clock(Protocol):
    """A clock may also have bus_time(timestamp) -> its own time, when the bus stamps frames
    in another time base (the kernel's wall clock); without it, bus time is clock time
    (lockstep, logs)."""
    def now(self) -> float: ...
    def sleep_until(self, t: float) -> None: ...


MAX_TIME_SCALE = 100.0   # a 5 ms cycle then sleeps 0.5 s: SIGTERM is still served within that


class MonotonicClock:
    """Seconds since construction, on time.monotonic (never jumps), divided by time_scale."""

    def __init__(self, time_scale: float = 1.0):
        if not time_scale >= 1.0:
            raise ValueError(f"time_scale must be >= 1 (1 = real time), got {time_scale}")
        if not time_scale <= MAX_TIME_SCALE:   # inf overflowed the sleep; 1e9 slept through SIGTERM
            raise ValueError(f"time_scale must be <= {MAX_TIME_SCALE:g}, got {time_scale}")
        self.time_scale = time_scale
        self._t0 = time.monotonic()

    def now(self) -> float:
        return (time.monotonic() - self._t0) / self.time_scale

    def bus_time(self, timestamp: float) -> float:
        """A frame's bus timestamp (SocketCAN's kernel stamp and python-can's virtual bus are
        on the wall clock, time.time()) on this clock: how long ago it was, scaled."""
        return self.now() - (time.time() - timestamp) / self.time_scale

    def sleep_until(self, t: float) -> None:
        remaining = (t - self.now()) * self.time_scale
        if remaining > 0:
            time.sleep(remaining)


class SimulatedClock:
    """Lockstep time on a fixed tick grid (k * tick, no accumulated float error)."""

    def __init__(self, tick: float = 1e-3):
        if not tick > 0:
            raise ValueError(f"tick must be positive, got {tick}")
        self.tick = tick
        self._k = 0
        self._t = 0.0
        self._on_tick: list[Callable[[float], None]] = []
        self._idle: list[Callable[[float], bool] | None] = []

    def on_tick(self, callback: Callable[[float], None], idle: Callable[[float], bool] | None = None) -> None:
        """Call `callback(t)` at every tick, in registration order.

        idle(t), optional: a cheap stand-in for callback(t) at a tick where the callback has
        nothing to do (a plant node with nothing to receive, to check or to send): it returns
        True having done all that callback(t) would have done there, or False having done
        nothing, and the clock then calls callback(t). Used only while the callback is the
        only one: no other callback runs between its ticks that could give it something to do."""
        self._on_tick.append(callback)
        self._idle.append(idle)

    def now(self) -> float:
        return self._t

    def sleep_until(self, t: float) -> None:
        eps = 1e-9 * self.tick
        if len(self._on_tick) == 1 and self._idle[0] is not None:
            callback, idle = self._on_tick[0], self._idle[0]
            tick = self.tick
            while (self._k + 1) * tick <= t + eps:
                self._k += 1
                self._t = self._k * tick
                if not idle(self._t):
                    callback(self._t)
        else:
            while (self._k + 1) * self.tick <= t + eps:
                self._k += 1
                self._t = self._k * self.tick
                for callback in self._on_tick:
                    callback(self._t)
        if t > self._t:  # a deadline between ticks (rate not a divisor of the tick rate)
            self._t = t
