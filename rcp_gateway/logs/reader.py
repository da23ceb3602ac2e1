"""Read recorded CAN logs robustly, in every format python-can reads.

    log = read_log("run.blf")       # raises LogError if the file cannot be read at all
    for msg in log: ...             # can.Message, in file order
    log.problems                    # what was wrong, by file and line (text) or frame index (binary)

python-can's readers stop at the first line they cannot parse (or skip it silently), so a
single garbage line would lose the rest of a recording. Here python-can still does the
parsing, but the file is fed to its reader through a numbered line iterator: when the
reader raises, the line is reported and the reader is restarted after it; lines the reader
skipped silently are looked at and reported unless they are the format's headers, comments
or events. BLF is read container by container with python-can's own object parser, so a
file cut in the middle keeps every complete frame before the cut.

What is a log problem (reported here, the frame dropped unless said otherwise):
  parse          a line python-can cannot parse, or that is not a frame line
  dlc_mismatch   the DLC and the number of data bytes disagree (a corrupt line; in candump
                 an odd number of hex digits, which python-can reads as one byte more)
  bad_id         an 11-bit ID above 0x7FF, a 29-bit ID above 0x1FFFFFFF
  bad_timestamp  NaN / inf
  non_monotonic  a timestamp earlier than the previous frame's (frame kept: file order is
                 the arrival order; the consumer decides what to do with its time)
  time_gap       more than TIME_GAP_S without any frame (frame kept)
  time_outlier   a lone timestamp more than OUTLIER_S ahead of both neighbours (the next frame
                 is back in line with the previous one): frame kept, at the previous frame's
                 time, and the line that is wrong is named (was: the next line was blamed, and
                 every frame up to the outlier's time piled up behind it)
  time_restart   time runs back by more than TIME_GAP_S: the file holds a second recording
                 (files concatenated). Frame kept; from here on the timestamps are shifted to
                 continue after the previous frame, so the second recording is read as more
                 driving, not as one burst at the end of the first
  truncated      the file ends inside a record (BLF container, gzip stream)
  corrupt        a binary record that cannot be decoded; the reader skips what it must
  empty          no frames at all
What is not: an unknown ID, a DLC the DBC does not expect, error and remote frames. Those
are well-formed log entries; the decode step rejects and counts them.

Timestamps are python-can's: absolute where the format stores them (candump .log, .csv,
.blf to the millisecond of its start time plus nanosecond offsets, .trc to the
microsecond), relative to the start of measurement for .asc (python-can's default; the
header date is locale-dependent text). Text formats round: .log, .asc and .trc to 1 us.
"""
from __future__ import annotations

import gzip
import math
import struct
import zlib
from collections import Counter
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import can
from can.io import blf as _blf
from rcp_gateway.logs.candump import parse_line
from rcp_gateway.logs.mdf import have_asammdf, python_can_mf4

TEXT_FORMATS = (".log", ".asc", ".trc", ".csv")
BINARY_FORMATS = (".blf", ".mf4", ".db")
FORMATS = TEXT_FORMATS + BINARY_FORMATS     # also .log.gz, .asc.gz, .trc.gz, .csv.gz
TIME_GAP_S = 1.0              # no frame for this long: a logger pause or lost data
OUTLIER_S = 0.010             # a lone frame this far ahead of both neighbours has a wrong time
MAX_PROBLEMS_KEPT = 200       # all are counted; the first ones are kept with their text

# (.log is read by _candump_messages; python-can's reader stays here as the reference the
# tests compare it with)
_TEXT_READERS = {".log": can.CanutilsLogReader, ".asc": can.ASCReader,
                 ".trc": can.TRCReader, ".csv": can.CSVReader}
# What python-can's text readers raise on a line they cannot parse.
_PARSE_ERRORS = (ValueError, IndexError, KeyError, TypeError, AttributeError, struct.error)
_UNSUPPORTED = (NotImplementedError,)     # e.g. a TRC file version python-can cannot read


class LogError(Exception):
    """The log cannot be read at all: missing, unreadable, unknown or unsupported format."""


@dataclass(frozen=True)
class LogProblem:
    path: str
    kind: str
    message: str
    line: int | None = None          # text formats: 1-based line number
    frame_index: int | None = None   # binary formats: index of the frame it concerns / frames read before it

    def __str__(self) -> str:
        if self.line is not None:
            return f"{self.path}:{self.line}: {self.message}"
        if self.frame_index is not None:
            return f"{self.path}: frame {self.frame_index}: {self.message}"
        return f"{self.path}: {self.message}"

    def to_dict(self) -> dict:
        return {"kind": self.kind, "line": self.line, "frame_index": self.frame_index,
                "message": self.message, "text": str(self)}


def log_format(path: str | Path) -> tuple[str, bool]:
    """(format suffix, gzip-compressed) of a log path; LogError if python-can cannot read it."""
    suffixes = [s.lower() for s in Path(path).suffixes]
    gz = bool(suffixes) and suffixes[-1] == ".gz"
    fmt = suffixes[-2] if gz and len(suffixes) >= 2 else (suffixes[-1] if suffixes and not gz else "")
    if fmt not in FORMATS or (gz and fmt not in TEXT_FORMATS):
        known = ", ".join(FORMATS) + " (text formats also .gz)"
        raise LogError(f"{path}: unknown log format {''.join(Path(path).suffixes) or '(no extension)'!r}; "
                       f"python-can reads {known}")
    return fmt, gz


def read_log(path: str | Path) -> "LogRead":
    """Open a recorded log. Raises LogError (one line, naming the file) if it cannot be read."""
    return LogRead(Path(path))


class _Lines:
    """A text file's lines for a python-can reader: numbered, with the lines consumed since
    the last frame kept (to find the ones the reader skipped without saying so)."""

    def __init__(self, f):
        self._f = f
        self.lineno = 0
        self.since: list[tuple[int, str]] = []

    def __iter__(self):
        return self

    def __next__(self) -> str:
        line = next(self._f)
        self.lineno += 1
        self.since.append((self.lineno, line))
        return line

    def close(self) -> None:   # the readers close their file when they finish
        pass

    def really_close(self) -> None:
        self._f.close()


class LogRead:
    """One pass over a log's frames in file order; problems accumulate as it is read."""

    def __init__(self, path: Path):
        self.path = path
        self.format, self.gzipped = log_format(path)
        if not path.exists():
            raise LogError(f"{path}: no such file")
        if not path.is_file():
            raise LogError(f"{path}: not a file")
        try:
            self.size = path.stat().st_size
            with open(path, "rb") as f:
                f.read(1)
        except OSError as err:
            raise LogError(f"{path}: cannot read: {err.strerror or err}") from None
        self.problems: list[LogProblem] = []
        self.problem_count = 0
        self.problems_by_kind: Counter = Counter()
        self.frames = 0                 # frames handed out
        self.first_timestamp: float | None = None
        self.last_timestamp: float | None = None
        self._out_prev: float | None = None   # running maximum of the times handed out
        self._shift = 0.0                     # added to every timestamp after a time_restart
        self._where_line: int | None = None
        self._iterated = False
        if self.format == ".mf4":
            if not have_asammdf():
                raise LogError(f"{path}: reading .mf4 needs the asammdf package "
                               f"(pip install asammdf), which is not installed")
        if self.format == ".blf" and self.size:
            with open(path, "rb") as f:
                head = f.read(_blf.FILE_HEADER_STRUCT.size)
            if len(head) < 4 or head[:4] != b"LOGG":
                raise LogError(f"{path}: not a BLF file (no LOGG signature)")

    # -- problems ---------------------------------------------------------------------
    def _problem(self, kind: str, message: str, line: int | None = None,
                 frame_index: int | None = None) -> None:
        self.problem_count += 1
        self.problems_by_kind[kind] += 1
        if len(self.problems) < MAX_PROBLEMS_KEPT:
            if line is None and frame_index is None:
                line = self._where_line
                if line is None:
                    frame_index = self.frames
            self.problems.append(LogProblem(str(self.path), kind, message, line, frame_index))

    # -- iteration --------------------------------------------------------------------
    def __iter__(self) -> Iterator[can.Message]:
        if self._iterated:
            raise RuntimeError(f"{self.path}: a LogRead is read once; call read_log() again")
        self._iterated = True
        if self.format == ".log":
            raw = self._candump_messages()
        elif self.format in TEXT_FORMATS:
            raw = self._text_messages()
        elif self.format == ".blf":
            raw = self._blf_messages()
        else:
            raw = self._other_messages()
        held = None               # one frame of look-ahead: an outlier is known by its successor
        held_line = None
        for msg in raw:
            # _check's common case first: a finite float time, a classic 11-bit data frame
            # whose data fills its DLC (<= 8) passes every test of _check; any other frame is
            # judged there (tests/test_perf_runtime.py: the same frames, the same problems)
            t = msg.timestamp
            if not (t.__class__ is float and t - t == 0.0
                    and not (msg.is_error_frame or msg.is_extended_id or msg.is_fd or msg.is_remote_frame)
                    and 0 <= msg.arbitration_id <= 0x7FF and len(msg.data) == msg.dlc <= 8):
                if not self._check(msg):
                    continue
            self.frames += 1
            if held is not None:
                # _judge's common case written in: no later than OUTLIER_S after the running
                # maximum and not before it, no time rule applies (none of its tests holds)
                prev = self._out_prev
                ht = held.timestamp + self._shift
                if prev is not None and 0.0 <= ht - prev <= OUTLIER_S:
                    last = self.last_timestamp
                    if last is None or ht > last:
                        self.last_timestamp = ht
                    held.timestamp = ht
                    if ht > prev:
                        self._out_prev = ht
                    yield held
                else:
                    yield self._judge(held, held_line, msg)
            held, held_line = msg, self._where_line
        if held is not None:
            yield self._judge(held, held_line, None)
        if self.frames == 0:
            self._where_line = None
            self._problem("empty", "file is empty" if self.size == 0 else "no CAN frames in the file",
                          frame_index=0 if self.format not in TEXT_FORMATS else None)

    def _judge(self, msg: can.Message, line: int | None, nxt: can.Message | None) -> can.Message:
        """Time rules that need the neighbours (time_outlier, time_restart)."""
        prev, t = self._out_prev, msg.timestamp + self._shift
        if prev is not None:
            nt = None if nxt is None else nxt.timestamp + self._shift
            if t - prev > OUTLIER_S and nt is not None and prev - OUTLIER_S <= nt < t - OUTLIER_S:
                self._problem("time_outlier", f"timestamp {msg.timestamp:.6f} s is {t - prev:.6f} s ahead of the "
                                              f"previous frame and {t - nt:.6f} s ahead of the next; taken as the "
                                              f"previous frame's time", line=line)
                t = prev
            elif prev - t > TIME_GAP_S:
                self._problem("time_restart", f"time runs back {prev - t:.3f} s (to {msg.timestamp:.6f} s): a second "
                                              f"recording in the file? its times continue after the previous frame",
                              line=line)
                self._shift += prev - t
                t = prev
            elif t < prev:
                self._problem("non_monotonic", f"timestamp {t:.6f} s is {prev - t:.6f} s before the "
                                               f"previous frame's ({prev:.6f} s); frame kept", line=line)
            elif t - prev > TIME_GAP_S:
                self._problem("time_gap", f"no frame for {t - prev:.3f} s (from {prev:.6f} to "
                                          f"{t:.6f} s); frame kept", line=line)
        if self.first_timestamp is None:
            self.first_timestamp = t
        # running maxima; max(a, t) written out (a builtin call per frame; t is finite here)
        last = self.last_timestamp
        self.last_timestamp = t if last is None or t > last else last
        msg.timestamp = t
        self._out_prev = t if prev is None or t > prev else prev
        return msg

    def _check(self, msg: can.Message) -> bool:
        """Frame-level sanity python-can's readers do not check. False: drop the frame."""
        t = msg.timestamp
        if not isinstance(t, (int, float)) or not math.isfinite(t):
            self._problem("bad_timestamp", f"timestamp {t!r} is not a finite number; frame dropped")
            return False
        if not msg.is_error_frame:
            limit = 0x1FFFFFFF if msg.is_extended_id else 0x7FF
            if not 0 <= msg.arbitration_id <= limit:
                self._problem("bad_id", f"ID 0x{msg.arbitration_id:X} is not a "
                                        f"{'29' if msg.is_extended_id else '11'}-bit CAN ID; frame dropped")
                return False
            if len(msg.data) > (64 if msg.is_fd else 8):    # was: a 10 MB "frame" from one candump line
                self._problem("dlc_mismatch", f"ID 0x{msg.arbitration_id:X}: {len(msg.data)} data bytes "
                                              f"(a {'CAN FD' if msg.is_fd else 'classic CAN'} frame holds at most "
                                              f"{64 if msg.is_fd else 8}); frame dropped")
                return False
            if not msg.is_remote_frame and not msg.is_fd and len(msg.data) != msg.dlc:
                self._problem("dlc_mismatch", f"ID 0x{msg.arbitration_id:X}: DLC {msg.dlc} but "
                                              f"{len(msg.data)} data bytes; frame dropped")
                return False
        return True

    # -- text formats -----------------------------------------------------------------
    def _open_text(self):
        if self.gzipped:
            return gzip.open(self.path, "rt", encoding="utf-8", errors="replace")
        return open(self.path, "r", encoding="utf-8", errors="replace")

    def _text_messages(self) -> Iterator[can.Message]:
        f = self._open_text()
        lines = _Lines(f)
        reader = _TEXT_READERS[self.format](lines)
        first = True
        restarted_at = -1
        try:
            while True:
                if lines.lineno == restarted_at:   # the reader raised without reading a line
                    self._problem("parse", "the reader cannot continue; the rest of the file is skipped")
                    break
                restarted_at = lines.lineno
                gen = iter(reader)
                try:
                    for msg in gen:
                        since = lines.since
                        lineno = since[-1][0]
                        if len(since) > 1:
                            self._skipped(since[:-1], first)
                        lines.since = []
                        first = False
                        self._where_line = lineno
                        yield msg
                    break                                   # the reader reached the end of the file
                except _PARSE_ERRORS as err:
                    lineno, text = lines.since[-1] if lines.since else (lines.lineno, "")
                    if len(lines.since) > 1:
                        self._skipped(lines.since[:-1], first)
                    lines.since = []
                    first = False
                    self._where_line = lineno
                    self._problem("parse", f"cannot parse {text.strip()[:80]!r} "
                                           f"({type(err).__name__}: {err}); line skipped")
                    _prepare_restart(reader, lines)
                except _UNSUPPORTED as err:
                    raise LogError(f"{self.path}: python-can cannot read this {self.format} file: "
                                   f"{err or type(err).__name__}") from None
                except (EOFError, OSError, zlib.error) as err:   # gzip cut short, I/O error
                    self._where_line = lines.lineno or None
                    self._problem("truncated", f"file ends early ({type(err).__name__}: {err}); "
                                               f"frames after line {lines.lineno} lost")
                    break
            if lines.since:
                self._skipped(lines.since, first)
                lines.since = []
        finally:
            lines.really_close()
            self._where_line = None

    def _candump_messages(self) -> Iterator[can.Message]:
        """_text_messages for candump, line by line, without the reader-restart machinery:
        python-can's candump reader is stateless per line and skips only blank lines
        silently, so calling its per-line parse (logs/candump.py) gives the same frames and
        the same problems, at less cost per frame (no numbered-line wrapper, no restarts).
        tests/test_logs_candump.py reads logs, corrupt ones too, both ways."""
        f = self._open_text()
        lineno = 0
        try:
            for line in f:
                lineno += 1
                try:
                    msg = parse_line(line)
                except _PARSE_ERRORS as err:
                    self._where_line = lineno
                    self._problem("parse", f"cannot parse {line.strip()[:80]!r} "
                                           f"({type(err).__name__}: {err}); line skipped")
                    continue
                if msg is None:
                    continue                                # blank: python-can skips it, so do we
                self._where_line = lineno
                yield msg
        except (EOFError, OSError, zlib.error) as err:     # gzip cut short, I/O error
            self._where_line = lineno or None
            self._problem("truncated", f"file ends early ({type(err).__name__}: {err}); "
                                       f"frames after line {lineno} lost")
        finally:
            f.close()
            self._where_line = None

    def _skipped(self, since: list[tuple[int, str]], at_start: bool) -> None:
        """Lines python-can skipped silently: report those that are not headers, comments or events."""
        for lineno, text in since:
            s = text.strip()
            if not s or _benign_line(self.format, s, at_start and lineno == 1):
                continue
            self._where_line = lineno
            self._problem("parse", f"not a frame line, ignored: {s[:80]!r}")

    # -- BLF --------------------------------------------------------------------------
    def _blf_messages(self) -> Iterator[can.Message]:
        if self.size == 0:
            return
        try:
            reader = can.BLFReader(str(self.path))
        except (_blf.BLFParseError, struct.error, ValueError) as err:
            raise LogError(f"{self.path}: not a readable BLF file ({err or type(err).__name__})") from None
        f = reader.file
        self._blf_resync = False
        truncated_reported = False
        try:
            while True:
                offset = f.tell()
                head = f.read(_blf.OBJ_HEADER_BASE_STRUCT.size)
                if not head:
                    break
                if len(head) < _blf.OBJ_HEADER_BASE_STRUCT.size:
                    self._problem("truncated", f"file ends inside an object header at byte {offset}; "
                                               f"frames after frame {self.frames} lost")
                    truncated_reported = True
                    break
                signature, _, _, obj_size, obj_type = _blf.OBJ_HEADER_BASE_STRUCT.unpack(head)
                if signature != b"LOBJ" or obj_size < len(head):
                    self._problem("corrupt", f"no valid object at byte {offset}; the rest of the file "
                                             f"(after frame {self.frames}) is skipped")
                    break
                want = obj_size - len(head)
                # never ask for more than the file has: a damaged size (0xFFFFFFF0) would be a
                # 4 GiB read (MemoryError); the rest of the file is what there is
                body = f.read(min(want, max(self.size - f.tell(), 0)))
                f.read(obj_size % 4)                         # padding
                short = len(body) < want
                if obj_type == _blf.LOG_CONTAINER:
                    yield from self._blf_container(reader, body, offset)
                if short:
                    self._problem("truncated", f"file ends inside a log container at byte {offset} "
                                               f"({len(body)} of {want} bytes); frames after frame "
                                               f"{self.frames} lost")
                    truncated_reported = True
                    break
            if reader._tail and not truncated_reported:
                self._problem("truncated", f"the last object is incomplete ({len(reader._tail)} bytes); "
                                           f"frames after frame {self.frames} lost")
                truncated_reported = True
            if not truncated_reported and reader.file_size > self.size:
                self._problem("truncated", f"the header says {reader.file_size} bytes, the file has "
                                           f"{self.size}: cut short after frame {self.frames}")
            elif not truncated_reported and reader.file_size < self.size:
                # python-can writes the file size into the header when it closes the file: a
                # header that still says its own size is a writer that never closed (killed)
                self._problem("truncated", f"the header was never finalised (says {reader.file_size} bytes, "
                                           f"the file has {self.size}): the writer did not close it; "
                                           f"{self.frames} frames up to its last flush read")
        finally:
            f.close()

    def _blf_container(self, reader, body: bytes, offset: int) -> Iterator[can.Message]:
        try:
            method, _ = _blf.LOG_CONTAINER_STRUCT.unpack_from(body)
        except struct.error:
            return                                           # reported as truncated by the caller
        payload = body[_blf.LOG_CONTAINER_STRUCT.size:]
        if method == _blf.NO_COMPRESSION:
            data = payload
        elif method == _blf.ZLIB_DEFLATE:
            try:
                data = zlib.decompressobj().decompress(payload)   # a cut stream gives its prefix
            except zlib.error as err:
                self._problem("corrupt", f"log container at byte {offset}: {err}; its frames are lost")
                reader._tail, self._blf_resync = b"", True
                return
        else:
            self._problem("corrupt", f"log container at byte {offset}: unknown compression {method}; skipped")
            return
        if self._blf_resync:
            # objects run on across containers: after a lost one, start at the next object
            i = data.find(b"LOBJ")
            if i < 0:
                return
            data, reader._tail, self._blf_resync = data[i:], b"", False
        try:
            yield from reader._parse_container(data)         # python-can's own object parser
        except (_blf.BLFParseError, struct.error, ValueError) as err:
            self._problem("corrupt", f"log container at byte {offset}: {err or type(err).__name__}; "
                                     f"the rest of the container is lost")
            reader._tail, self._blf_resync = b"", True

    # -- MF4, SQLite: python-can's reader as a whole ----------------------------------
    def _other_messages(self) -> Iterator[can.Message]:
        if self.size == 0:
            return
        cls = python_can_mf4().MF4Reader if self.format == ".mf4" else can.SqliteReader
        try:
            reader = cls(str(self.path))
        except Exception as err:  # noqa: BLE001 - any reader failure is one line
            raise LogError(f"{self.path}: cannot read as {self.format}: {err}") from None
        try:
            yield from reader
        except Exception as err:  # noqa: BLE001
            self._problem("corrupt", f"{type(err).__name__}: {err}; frames after frame {self.frames} lost")
        finally:
            try:
                reader.stop()
            except Exception:  # noqa: BLE001
                pass


def _prepare_restart(reader, lines: _Lines) -> None:
    """Let a python-can reader continue after the line that made it raise."""
    if isinstance(reader, can.ASCReader):
        reader._extract_header = lambda: None          # the header was read; do not eat a line
    elif isinstance(reader, can.TRCReader):
        reader._extract_header = lambda: None          # columns and version are known; no first line
    elif isinstance(reader, can.CSVReader):
        # the CSV reader skips one header line each time it starts
        lines._f = _prepend("timestamp,arbitration_id,extended,remote,error,dlc,data\n", lines._f)
        lines.lineno -= 1


def _prepend(first: str, rest):
    yield first
    yield from rest


_ASC_HEADER = ("date ", "base ", "internal events logged", "no internal events logged",
               "begin triggerblock", "end triggerblock", "//")


def _benign_line(fmt: str, s: str, first_line: bool) -> bool:
    """A line a reader skips that is part of the format, not damage."""
    if fmt == ".asc":
        low = s.lower()
        if low.startswith(_ASC_HEADER):
            return True
        # timestamped events (statistics, chip status, J1939 TP, ...): skipped by python-can by design
        head = s.split(None, 1)[0]
        try:
            float(head)
            return "." in head
        except ValueError:
            return False
    if fmt == ".trc":
        return s.startswith(";")
    if fmt == ".csv":
        return s.startswith("timestamp,")   # the header (also the one fed in to restart the reader)
    return False
