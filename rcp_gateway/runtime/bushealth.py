"""The CAN controller's error state, from the error frames it reports (SocketCAN's error
frames, linux/can/error.h, as python-can delivers them: `is_error_frame`, the error class
in the ID, the details in the data) and from python-can's `bus.state` where the interface
has one.

- any error frame: counted, and GW_Fault_BusError is set in that cycle's status frame;
  sporadic errors are normal on a real bus (the frame is retransmitted), so the ESC goes on.
- **error passive** (controller problem, RX or TX passive; or `BusState.PASSIVE`) and
  **bus off** (`CAN_ERR_BUSOFF`; or `BusState.ERROR`): the named faults `bus_error_passive` /
  `bus_off`, and the gateway commands its safe state while they last: an error-passive
  node's frames may be lost, a bus-off node sends nothing, so the HCU would not get what we
  command. They end when the controller says so (`CAN_ERR_CRTL_ACTIVE`, `CAN_ERR_RESTARTED`,
  or the bus state back to ACTIVE), or after `quiet_s` without any error frame.
"""
from __future__ import annotations

from collections import Counter

import can

# linux/can/error.h
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_RESTARTED = 0x00000100
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20
CAN_ERR_CRTL_ACTIVE = 0x40

# python-can's bus states, looked up once (poll() runs every cycle; the same enum members)
_STATE_ERROR, _STATE_PASSIVE = can.BusState.ERROR, can.BusState.PASSIVE

ERROR_PASSIVE = "bus_error_passive"
BUS_OFF = "bus_off"


class BusHealth:
    def __init__(self, quiet_s: float = 1.0):
        self.quiet_s = quiet_s
        self.state: str | None = None           # None (error active), ERROR_PASSIVE or BUS_OFF
        self.error_frames = 0
        self.by_class: Counter = Counter()       # error class bits -> frames
        self.episodes: Counter = Counter()       # fault -> times entered
        self._last_error_t: float | None = None

    def error_frame(self, msg: can.Message, t: float) -> None:
        self.error_frames += 1
        self._last_error_t = t
        cls = msg.arbitration_id
        self.by_class[f"0x{cls:03X}"] += 1
        data = bytes(msg.data)
        crtl = data[1] if len(data) > 1 else 0
        if cls & CAN_ERR_BUSOFF:
            self._enter(BUS_OFF)
        elif cls & CAN_ERR_RESTARTED:
            self.state = None
        elif cls & CAN_ERR_CRTL:
            if crtl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE):
                if self.state != BUS_OFF:
                    self._enter(ERROR_PASSIVE)
            elif crtl & CAN_ERR_CRTL_ACTIVE and self.state == ERROR_PASSIVE:
                self.state = None

    def poll(self, bus: can.BusABC, now: float) -> str | None:
        """The fault to command the safe state for, this cycle (None: healthy)."""
        try:
            state = bus.state
        except (NotImplementedError, AttributeError, can.CanError, OSError, ValueError):
            state = None
        if state == _STATE_ERROR:
            self._enter(BUS_OFF)
        elif state == _STATE_PASSIVE and self.state is None:
            self._enter(ERROR_PASSIVE)
        elif (self.state is not None and self._last_error_t is not None
              and now - self._last_error_t >= self.quiet_s and state != _STATE_PASSIVE):
            self.state = None
        return self.state

    def _enter(self, fault: str) -> None:
        if self.state != fault:
            self.episodes[fault] += 1
        self.state = fault
