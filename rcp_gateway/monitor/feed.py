"""What feeds the monitor's state: a live bus (listen-only) or a recorded log, in a thread.

A feed owns a MonitorState and a lock; the view (terminal or plain text) asks `feed.view()`
at its own pace, so drawing never holds up receiving and receiving never waits for drawing.
Neither ever sends: the live bus is wrapped in `ReceiveOnlyBus`, whose send() raises, so a
monitor cannot put a frame on the gateway's bus even by mistake.

Time. The view is taken at the traffic's time: live, the bus's receive stamps (kernel wall
clock on SocketCAN and udp_multicast; a vendor adapter's own time base) continued by the
monotonic clock between frames, through the smallest offset seen (the least-delayed frame);
in a replay, the log's time advancing at `speed` times real time (speed 0: as fast as the
file reads, the view at the last frame's time).
"""
from __future__ import annotations

import threading
import time
from pathlib import Path

import can

from rcp_gateway.monitor.state import MonitorState, MonitorView
from rcp_gateway.wire.bus import BusWrapper


class ReceiveOnlyBus(BusWrapper):
    """A bus the monitor can only listen on: send() raises, every received frame passes."""

    def __init__(self, bus: can.BusABC):
        super().__init__(bus, "receive-only")

    def send(self, msg, timeout=None):
        raise can.CanOperationError("the monitor is receive-only: it never sends")

    def _recv_internal(self, timeout):
        return self.inner.recv(timeout), False


class Feed:
    """A thread that puts messages into a MonitorState."""

    def __init__(self, state: MonitorState):
        self.state = state
        self.lock = threading.Lock()
        self.error: str | None = None      # why the feed stopped early (one line)
        self.done = threading.Event()      # the source has nothing more (log end, error, stop)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> "Feed":
        self._thread = threading.Thread(target=self._guarded, name=type(self).__name__, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self.close()

    def close(self) -> None:
        pass

    def _guarded(self) -> None:
        try:
            self._run()
        except Exception as err:  # noqa: BLE001 - a dead feed says why on the screen, not as a traceback
            self.error = f"{type(err).__name__}: {err}"
        finally:
            self.done.set()

    def _run(self) -> None:
        raise NotImplementedError

    def now(self) -> float:
        raise NotImplementedError

    def view(self) -> MonitorView:
        with self.lock:
            return self.state.view(self.now())


class BusFeed(Feed):
    """A live bus, receive-only."""

    def __init__(self, state: MonitorState, bus: can.BusABC, description: str = ""):
        super().__init__(state)
        self.bus = bus if isinstance(bus, ReceiveOnlyBus) else ReceiveOnlyBus(bus)
        self.description = description
        self._offset: float | None = None      # bus time - monotonic, least-delayed frame

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.1)
            if msg is None:
                continue
            offset = msg.timestamp - time.monotonic()
            with self.lock:
                if self._offset is None or offset < self._offset:
                    self._offset = offset
                self.state.update(msg)

    def now(self) -> float:
        if self._offset is None:
            return time.time()
        return time.monotonic() + self._offset

    def close(self) -> None:
        self.bus.shutdown()


class LogFeed(Feed):
    """A recorded log, with its original timing scaled by `speed` (0: as fast as it reads)."""

    def __init__(self, state: MonitorState, path: str | Path, speed: float = 1.0):
        from rcp_gateway.logs.reader import read_log
        super().__init__(state)
        if speed < 0:
            raise ValueError(f"--speed must be >= 0 (0: as fast as the file reads), got {speed:g}")
        self.log = read_log(path)          # LogError (one line) if it cannot be read at all
        self.path = Path(path)
        self.speed = speed
        self._t0: float | None = None      # the log's first timestamp
        self._wall0: float | None = None
        self._last_t: float | None = None
        self.frames = 0

    def _run(self) -> None:
        for msg in self.log:
            if self._stop.is_set():
                return
            t = float(msg.timestamp)
            if self._t0 is None:
                self._t0, self._wall0 = t, time.monotonic()
            if self.speed > 0:
                # absolute schedule (as replay's): a late frame never delays the ones after it
                wait = self._wall0 + (t - self._t0) / self.speed - time.monotonic()
                if wait > 0 and self._stop.wait(wait):
                    return
            with self.lock:
                self.state.update(msg)
                self._last_t = t
                self.frames += 1
        if self.frames == 0:
            self.error = f"{self.path}: no frames"

    def now(self) -> float:
        if self._t0 is None:
            return 0.0
        if self.speed == 0 or self.done.is_set():
            # the recording's clock stops with its last frame
            return self._last_t if self._last_t is not None else self._t0
        return self._t0 + (time.monotonic() - self._wall0) * self.speed
