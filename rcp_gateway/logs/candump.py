"""python-can's candump (.log) line parser, with its two slow steps made fast.

`parse_line` is the body of python-can's `CanutilsLogReader.__iter__` (can/io/canutils.py,
python-can 4.x) for one line, line for line, except:

- the data bytes: `bytearray.fromhex(data)` instead of one `int(data[i:i + 2], 16)` per
  byte. Why it is the same: `data` comes out of `str.split()`, so it holds no whitespace,
  and then `fromhex` succeeds only on an even number of ASCII hex digits, where it gives
  exactly the bytes of the pairwise loop. Anything else (odd digits, junk, "+1", Unicode
  digits that int() would take) makes fromhex raise, and python-can's own loop runs, with
  its own result or its own error message;
- the Message: built with positional arguments (python-can's order: timestamp,
  arbitration_id, is_extended_id, is_remote_frame, is_error_frame, channel, dlc, data,
  is_fd, is_rx, bitrate_switch, error_state_indicator), the same values as python-can's
  keyword call; keywords cost 3x as much in CPython 3.11 (0.9 vs 0.3 us a frame).

Together 2-3x cheaper per line. `CandumpReader` is python-can's reader with it;
logs/reader.py calls it line by line. tests/test_logs_candump.py reads every log we have (and
corrupt ones) with both and asserts the same Messages, the same exceptions and messages.
"""
from __future__ import annotations

from collections.abc import Generator

from can.io.canutils import CAN_ERR_BUSERROR, CAN_ERR_FLAG, CANFD_BRS, CANFD_ESI, CanutilsLogReader
from can.message import Message


def parse_line(line: str) -> Message | None:
    """One candump line as python-can's CanutilsLogReader reads it (module docstring): its
    Message, None for a blank line (python-can skips those), or python-can's exception."""
    # skip empty lines
    temp = line.strip()
    if not temp:
        return None

    if temp[-2:].lower() in (" r", " t"):
        timestamp_string, channel_string, frame, is_rx_string = temp.split()
        is_rx = is_rx_string.strip().lower() == "r"
    else:
        timestamp_string, channel_string, frame = temp.split()
        is_rx = True
    timestamp = float(timestamp_string[1:-1])
    can_id_string, data = frame.split("#", maxsplit=1)

    if channel_string.isdigit():
        channel = int(channel_string)
    else:
        channel = channel_string

    is_extended = len(can_id_string) > 3
    can_id = int(can_id_string, 16)

    is_fd = False
    brs = False
    esi = False

    if data and data[0] == "#":
        is_fd = True
        fd_flags = int(data[1])
        brs = bool(fd_flags & CANFD_BRS)
        esi = bool(fd_flags & CANFD_ESI)
        data = data[2:]

    if data and data[0].lower() == "r":
        is_remote_frame = True

        if len(data) > 1:
            dlc = int(data[1:])
        else:
            dlc = 0

        data_bin = None
    else:
        is_remote_frame = False

        dlc = len(data) // 2
        try:
            data_bin = bytearray.fromhex(data)   # even ASCII hex digits only (docstring)
        except ValueError:
            data_bin = bytearray()               # python-can's loop: its result, its error
            for i in range(0, len(data), 2):
                data_bin.append(int(data[i : (i + 2)], 16))

    if can_id & CAN_ERR_FLAG and can_id & CAN_ERR_BUSERROR:
        return Message(timestamp=timestamp, is_error_frame=True)
    # positional, in Message.__init__'s order (docstring)
    return Message(timestamp, can_id & 0x1FFFFFFF, is_extended, is_remote_frame, False,
                   channel, dlc, data_bin, is_fd, is_rx, brs, esi)


class CandumpReader(CanutilsLogReader):
    """python-can's CanutilsLogReader with the faster parse_line (module docstring)."""

    def __iter__(self) -> Generator[Message, None, None]:
        for line in self.file:
            msg = parse_line(line)
            if msg is not None:
                yield msg
        self.stop()
