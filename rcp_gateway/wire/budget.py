"""Bus-load budget of the DBC's frames at their default cycle times.

Bits per frame use the worst case of bit stuffing for a classic CAN data frame with
an 11-bit ID (Davis, Burns, Bril, Lukkien 2007): 8n + 47 + floor((34 + 8n - 1) / 4),
i.e. 135 bits for 8 data bytes. Interframe space is included in the 47.
"""
from __future__ import annotations

from dataclasses import dataclass

from rcp_gateway.wire.bus import BITRATE_DEFAULT
from rcp_gateway.wire.codec import MOTOR_COMMAND_FRAME, MOTOR_STATUS_FRAME, Codec

LOAD_LIMIT = 0.60  # the project's ceiling for the default configuration


def worst_case_bits(dlc: int) -> int:
    """Bits on the wire of a standard-ID classic CAN frame, worst-case stuffing."""
    if not 0 <= dlc <= 8:
        raise ValueError(f"classic CAN DLC must be 0..8, got {dlc}")
    return 8 * dlc + 47 + (34 + 8 * dlc - 1) // 4


@dataclass(frozen=True)
class FrameLoad:
    name: str
    frame_id: int
    dlc: int
    cycle_time_s: float
    bits: int

    @property
    def frames_per_s(self) -> float:
        return 1.0 / self.cycle_time_s

    @property
    def bits_per_s(self) -> float:
        return self.bits * self.frames_per_s


def bus_budget(codec: Codec, motors: bool = True) -> list[FrameLoad]:
    """Every DBC frame at its cycle time. motors=False: without the electric machines' frames
    (0x3A1, 0x120), the bus of a car without [motors] (its gateway sends no 0x3A1)."""
    skip = () if motors else (MOTOR_COMMAND_FRAME, MOTOR_STATUS_FRAME)
    rows = []
    for message in codec.db.messages:
        if message.name in skip:
            continue
        if not message.cycle_time:
            raise ValueError(f"{message.name} has no GenMsgCycleTime")
        rows.append(FrameLoad(message.name, message.frame_id, message.length,
                              message.cycle_time / 1000.0, worst_case_bits(message.length)))
    return sorted(rows, key=lambda r: r.frame_id)


def format_budget(rows: list[FrameLoad], bitrate: int = BITRATE_DEFAULT) -> str:
    lines = [f"{'frame':<24}{'id':>7}{'dlc':>5}{'cycle ms':>10}{'bits':>6}{'frames/s':>10}{'kbit/s':>9}{'load %':>8}"]
    for r in rows:
        lines.append(f"{r.name:<24}{'0x%03X' % r.frame_id:>7}{r.dlc:>5}{r.cycle_time_s * 1e3:>10.1f}"
                     f"{r.bits:>6}{r.frames_per_s:>10.1f}{r.bits_per_s / 1e3:>9.1f}"
                     f"{100 * r.bits_per_s / bitrate:>8.2f}")
    total = sum(r.bits_per_s for r in rows)
    load = total / bitrate
    lines.append(f"{'total':<24}{'':>7}{'':>5}{'':>10}{'':>6}{sum(r.frames_per_s for r in rows):>10.1f}"
                 f"{total / 1e3:>9.1f}{100 * load:>8.2f}")
    lines.append(f"bus load {100 * load:.1f} % of {bitrate / 1e3:.0f} kbit/s "
                 f"(worst-case stuffing; limit {100 * LOAD_LIMIT:.0f} %): "
                 + ("OK" if load <= LOAD_LIMIT else "OVER BUDGET"))
    return "\n".join(lines)
