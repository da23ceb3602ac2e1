"""Record bus traffic with python-can's own writers (format chosen by the file extension).

Beside the log, `stop()` writes a JSON sidecar (`run.log` -> `run.log.json`): the run's
configuration (algorithm, seed, maneuver, ... as given by the caller), the versions of
rcp-gateway, python-can and cantools, the frame counts by ID, and a verification: the log
is read back (rcp_gateway.logs.reader) and compared with what was written, frame by frame
(count, IDs and payloads as a SHA-256 over the sequence, timestamps), and with the number
of frames the bus carried if the caller knows it.

Timestamps are compared relative to the first frame, within the format's resolution
(TIMESTAMP_RESOLUTION_S): candump .log, .asc and .trc store microseconds (.trc as
milliseconds with 3 decimals), .blf nanoseconds after a start time it keeps to the
millisecond, .csv the exact float. .asc timestamps read back relative to the start of
measurement (python-can's default), so the sidecar also records the offset between written
and read-back absolute times. `rcp-gateway compare` copes with the microsecond rounding by
taking a frame stamped within 5 us after a cycle's deadline as arrived by it.
"""
from __future__ import annotations

import contextlib
import copy
import hashlib
import heapq
import json
import os
import platform
import time
from array import array
from collections import Counter
from pathlib import Path

import can

from rcp_gateway.logs.atomic import write_text_atomic
from rcp_gateway.wire.bus import BusWrapper

# python-can writes these with timestamps and lossless payloads; readers across the ecosystem read them
# (.mf4: ASAM MDF 4, through python-can's MF4Writer, which needs asammdf: extra `mdf`)
FORMATS = (".log", ".asc", ".blf", ".csv", ".trc", ".mf4")
IFNAMSIZ = 16                  # Linux interface names are at most 15 characters
FALLBACK_CHANNEL = "vcan0"     # what a frame from a bus with no interface name is recorded as
# what each format keeps of a timestamp (relative to the first frame), s
# (.mf4: its journal is candump, microseconds; MDF keeps float64 seconds from the first frame)
TIMESTAMP_RESOLUTION_S = {".log": 1e-6, ".asc": 1e-6, ".trc": 1e-6, ".blf": 1e-9, ".csv": 0.0, ".mf4": 1e-6}
# An MDF file is written whole when python-can's MF4Writer stops (until then the frames are in
# asammdf's temporary file), so a killed run would leave nothing: an .mf4 recording goes to a
# candump journal FILE.mf4.part.log first (flushed like every recording), converted at the end and
# then removed. A run killed with SIGKILL leaves the journal, which compare and replay read.
JOURNAL_SUFFIX = ".part.log"
FLUSH_EVERY = 200              # frames between flushes to the disk: what a SIGKILL can lose


def is_interface_name(channel) -> bool:
    return isinstance(channel, str) and 0 < len(channel) < IFNAMSIZ and not any(
        c.isspace() or c in "/:" for c in channel)


class Recorder:
    """A listener that writes every frame it is given to `path` and counts them.

    A frame whose channel is not a possible interface name (the lockstep run's virtual
    buses are called e.g. `rcp-lockstep-0-140190326178192`) is recorded as `channel`
    (default vcan0): can-utils' canplayer rejects a log interface name of 16 characters
    or more, so otherwise `canplayer -I run.log` could not play our own recordings."""

    def __init__(self, path: str | Path, channel: str = FALLBACK_CHANNEL, metadata: dict | None = None,
                 sidecar: bool = True, overwrite: bool = False):
        path = Path(path)
        if path.suffix.lower() not in FORMATS:
            raise ValueError(f"cannot record to {path.name}: use one of {', '.join(FORMATS)}")
        sidecar_path = Path(str(path) + ".json")
        self.journal_path = Path(str(path) + JOURNAL_SUFFIX) if path.suffix.lower() == ".mf4" else None
        if self.journal_path is not None:
            require_asammdf(path)
        for p in (path, *((sidecar_path,) if sidecar else ()), *((self.journal_path,) if self.journal_path else ())):
            if p.exists() and not overwrite:   # was: overwritten silently
                raise ValueError(f"{p} exists; --overwrite replaces it")
        if not is_interface_name(channel):
            raise ValueError(f"cannot record as channel {channel!r}: not an interface name (1-15 characters)")
        self.path = path
        self.channel = channel
        self.count = 0
        self.metadata = dict(metadata or {})
        self.sidecar_path = Path(str(path) + ".json") if sidecar else None
        self.sidecar: dict | None = None
        self.sidecar_error: str | None = None   # the sidecar could not be written (why)
        self.by_id: Counter = Counter()
        self._digest = hashlib.sha256()
        self._timestamps = array("d")
        path.parent.mkdir(parents=True, exist_ok=True)   # `--record out/run.log` in a fresh folder
        if sidecar and not os.access(path.parent, os.W_OK):
            raise ValueError(f"cannot write the sidecar {self.sidecar_path}: {path.parent} is not writable")
        if self.journal_path is not None and not os.access(path.parent, os.W_OK):
            raise ValueError(f"cannot write {path}: {path.parent} is not writable")
        # opened now: an unwritable file fails before the run
        self._writer = can.Logger(str(self.journal_path or path))
        self.conversion_error: str | None = None
        self.interrupted: str | None = None
        # A write that failed (full disk: ENOSPC, a size limit: EFBIG, an I/O error): the
        # recording stops there, the run goes on; what reached the disk stays readable.
        self.write_error: OSError | None = None
        self.frames_not_recorded = 0     # frames the bus carried after the write error

    def __call__(self, msg: can.Message) -> None:
        if self.write_error is not None:
            self.frames_not_recorded += 1
            return
        if isinstance(msg.channel, str) and not is_interface_name(msg.channel):
            msg = copy.copy(msg)         # other listeners may hold the same object
            msg.channel = self.channel
        try:
            self._writer.on_message_received(msg)
        except OSError as err:
            self._failed(err)
            self.frames_not_recorded += 1
            return
        self.count += 1
        self.by_id[msg.arbitration_id] += 1
        self._digest.update(_frame_key(msg))
        self._timestamps.append(msg.timestamp)
        if self.count % FLUSH_EVERY == 0:
            try:
                self.flush()
            except OSError as err:
                self._failed(err)

    def _failed(self, err: OSError) -> None:
        """The disk refused a write: close the log without another flush into a full disk
        (what is on it is what a reader gets), count the rest as not recorded."""
        self.write_error = err
        with contextlib.suppress(Exception):
            self._writer.stop()

    @property
    def write_error_text(self) -> str | None:
        err = self.write_error
        return None if err is None else (err.strerror or str(err))

    def flush(self) -> None:
        """Put what was recorded on the disk, so a killed process leaves it readable. (BLF
        keeps a container in memory until it is full: python-can's writer has no public
        call for it, `_flush` writes the container.)"""
        w = self._writer
        if getattr(w, "_flush", None) is not None:
            w._flush()
        f = getattr(w, "file", None)
        if f is not None and not f.closed:
            f.flush()

    def discard(self) -> None:
        """Nothing was recorded (the run never started): close and remove the files."""
        self._writer.stop()
        for p in (self.path, self.journal_path):
            if p is not None and p.exists():
                p.unlink()

    def abort(self, reason: str, **metadata) -> dict | None:
        """The run ended early (signal, error): close the log (what was recorded is kept and
        readable) and write the sidecar with `interrupted`, verified against what was written."""
        self.interrupted = reason
        return self.stop(interrupted=True, interrupted_by=reason, **metadata)

    def stop(self, bus_frames: int | None = None, **metadata) -> dict | None:
        """Close the log; write and return the sidecar (None if disabled). bus_frames: the
        frames the bus carried by its senders' counts, checked against those recorded."""
        if self.write_error is None:
            try:
                self._writer.stop()
            except OSError as err:       # the last flush found the disk full
                self._failed(err)
        if self.journal_path is not None:
            self._write_mf4()            # (what the journal holds; a failure is a conversion_error)
        if self.sidecar_path is None:
            return None
        self.metadata.update(metadata)
        if self.write_error is not None:
            self.metadata.update(write_error=self.write_error_text,
                                 frames_not_recorded=self.frames_not_recorded)
        self.sidecar = {
            "file": self.path.name,
            "format": self.path.suffix.lower(),
            "configuration": self.metadata,
            "versions": versions(),
            "frames_recorded": self.count,
            "frames_by_id": {f"0x{i:03X}": n for i, n in sorted(self.by_id.items())},
            "first_timestamp": self._timestamps[0] if self._timestamps else None,
            "last_timestamp": self._timestamps[-1] if self._timestamps else None,
            "verification": self.verify(bus_frames),
        }
        try:   # complete or absent, never half (the disk may still be full)
            write_text_atomic(self.sidecar_path, json.dumps(self.sidecar, indent=2, sort_keys=True, default=str) + "\n")
        except OSError as err:
            self.sidecar_error = err.strerror or str(err)
        return self.sidecar

    def _write_mf4(self) -> None:
        """The journal (candump) as the MDF 4 file; the journal is removed once the MDF file holds
        every frame it has, else kept (and named in the sidecar's verification)."""
        from rcp_gateway.logs.reader import LogError, read_log
        try:
            write_mf4(self.journal_path, self.path,
                      first_timestamp=self._timestamps[0] if self._timestamps else None)
        except Exception as err:  # noqa: BLE001 - asammdf raises anything; the journal keeps the frames
            self.conversion_error = f"writing {self.path.name} failed ({type(err).__name__}: {err}); " \
                                    f"the frames are in {self.journal_path}"
            return
        try:
            n = sum(1 for _ in read_log(self.path))
        except LogError as err:
            self.conversion_error = f"{err}; the frames are in {self.journal_path}"
            return
        if n == self.count:
            self.journal_path.unlink()
        else:
            self.conversion_error = f"{self.path.name} holds {n} frames, the journal {self.count}; " \
                                    f"the journal {self.journal_path} is kept"

    @property
    def verified(self) -> bool:
        return bool(self.sidecar and self.sidecar["verification"]["ok"])

    def verify(self, bus_frames: int | None = None) -> dict:
        """Read the closed log back and compare it with what was written."""
        from rcp_gateway.logs.reader import LogError, read_log
        resolution = TIMESTAMP_RESOLUTION_S[self.path.suffix.lower()]
        out: dict = {"frames_written": self.count, "bus_frames": bus_frames,
                     "timestamp_resolution_s": resolution}
        errors = []
        digest, by_id, n, worst = hashlib.sha256(), Counter(), 0, 0.0
        t0_written = self._timestamps[0] if self._timestamps else 0.0
        t0_read = None
        try:
            log = read_log(self.path)
            for msg in log:
                digest.update(_frame_key(msg))
                by_id[msg.arbitration_id] += 1
                if t0_read is None:
                    t0_read = msg.timestamp
                if n < len(self._timestamps):
                    err = abs((msg.timestamp - t0_read) - (self._timestamps[n] - t0_written))
                    worst = max(worst, err)
                n += 1
            problems = [str(p) for p in log.problems[:10]]
        except LogError as err:
            problems = [str(err)]
        out.update(frames_read_back=n, log_problems=problems,
                   payloads_identical=digest.digest() == self._digest.digest(),
                   counts_by_id_identical=by_id == self.by_id,
                   max_timestamp_error_s=worst,
                   start_offset_s=(t0_read - t0_written) if t0_read is not None else None)
        if n != self.count:
            errors.append(f"read back {n} frames, wrote {self.count}")
        if bus_frames is not None and bus_frames != self.count:
            errors.append(f"recorded {self.count} frames, the bus carried {bus_frames}")
        if not out["payloads_identical"]:
            errors.append("IDs or payloads differ from those written")
        # one unit (blf truncates, text formats round), plus float noise of the relative time
        if worst > resolution + 1e-9:
            errors.append(f"timestamps differ by up to {worst:.3g} s (format resolution {resolution:g} s)")
        errors.extend(problems)
        if getattr(self, "conversion_error", None):
            errors.append(self.conversion_error)
        out["errors"] = errors
        out["ok"] = not errors
        return out


def require_asammdf(path) -> None:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        raise ValueError(f"cannot record to {Path(path).name}: MDF 4 needs the asammdf package "
                         f"(pip install 'rcp-gateway[mdf]')") from None


def write_mf4(source, path, first_timestamp: float | None = None) -> int:
    """Write the frames of the log `source` to the MDF 4 file `path` with python-can's MF4Writer;
    returns the number of frames. The file's start time is the first frame's (python-can's
    writer takes the wall clock at its creation, which puts a simulated run's frames at times
    like -1.8e9 s in an MDF viewer)."""
    from datetime import datetime, timezone
    from rcp_gateway.logs.mdf import python_can_mf4
    MF4Writer = python_can_mf4().MF4Writer
    from rcp_gateway.logs.reader import read_log
    writer = MF4Writer(str(path))
    n = 0
    try:
        if first_timestamp is not None and hasattr(writer, "_start_time"):
            start = datetime.fromtimestamp(first_timestamp, timezone.utc)
            writer._mdf.header.start_time = start
            writer._start_time = writer.last_timestamp = start.timestamp()
        for msg in read_log(source):
            writer.on_message_received(msg)
            n += 1
    finally:
        writer.stop()
    return n


class LiveTap:
    """`rcp-gateway run --record`: every frame the gateway receives and sends, to a Recorder, in
    time order. A received frame keeps its bus timestamp; a sent one is stamped with the wall
    clock as it leaves (time.time(): the time base of SocketCAN's and python-can's receive
    stamps). The gateway reads its bus once a cycle, so a frame can be received after one it
    sent later: frames wait REORDER_S before they are written, and go out in timestamp order."""

    REORDER_S = 0.05

    def __init__(self, recorder: "Recorder", channel: str, reorder_s: float | None = None):
        self.recorder = recorder
        self.channel = channel
        # a slowed clock (--time-scale) reads the bus less often in wall time: a longer wait
        self.reorder_s = self.REORDER_S if reorder_s is None else max(self.REORDER_S, reorder_s)
        self.received = 0
        self.sent = 0
        self._heap: list = []
        self._seq = 0
        self._newest = float("-inf")

    def wrap(self, bus: can.BusABC) -> can.BusABC:
        return TapBus(bus, self)

    def on_received(self, msg: can.Message) -> None:
        self.received += 1
        # the log's direction (candump R/T, ASC Rx/Tx) is the gateway's: SocketCAN marks a frame
        # sent by another process on the same host is_rx=False (MSG_DONTROUTE: "created on the
        # local host"), so on vcan every plant frame would be logged as transmitted
        if msg.channel is None or not msg.is_rx:
            msg = copy.copy(msg)
            msg.channel = self.channel if msg.channel is None else msg.channel
            msg.is_rx = True
        self._push(msg)

    def on_sent(self, msg: can.Message) -> None:
        self.sent += 1
        m = copy.copy(msg)              # the gateway's own object is not ours to change
        m.timestamp, m.is_rx, m.channel = time.time(), False, self.channel
        self._push(m)

    def _push(self, msg: can.Message) -> None:
        heapq.heappush(self._heap, (msg.timestamp, self._seq, msg))
        self._seq += 1
        self._newest = max(self._newest, msg.timestamp)
        while self._heap and self._heap[0][0] <= self._newest - self.reorder_s:
            self.recorder(heapq.heappop(self._heap)[2])

    def close(self) -> None:
        while self._heap:
            self.recorder(heapq.heappop(self._heap)[2])


class TapBus(BusWrapper):
    """A bus that shows a LiveTap every frame it receives and every frame it sends."""

    def __init__(self, bus: can.BusABC, tap: LiveTap, **kwargs):
        self.tap = tap
        super().__init__(bus, "recorded", **kwargs)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)    # only what the bus took is recorded
        self.tap.on_sent(msg)

    def _recv_internal(self, timeout: float | None):
        msg = self.inner.recv(timeout=timeout)
        if msg is not None:
            self.tap.on_received(msg)
        return msg, False



def _frame_key(msg: can.Message) -> bytes:
    """What must survive a round trip through any format: ID, kind and payload."""
    flags = (msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame)
    return (msg.arbitration_id.to_bytes(4, "little") + bytes(flags) + bytes([msg.dlc])
            + bytes(msg.data))


def versions() -> dict:
    from rcp_gateway import __version__
    from rcp_gateway.wire.dbc import CANTOOLS_VERSION
    return {"rcp-gateway": __version__, "python-can": can.__version__,
            "cantools": CANTOOLS_VERSION, "python": platform.python_version()}
