"""CAN IDs as users write them, and the names the DBC and every layer share: one spelling
everywhere (`--fault drop:3A0`, `--filter 3A0` and `--remap 3A0:3A1` all mean 0x3A0).

No imports: the evaluation leaf and the plant take WHEELS from here without loading the codec."""
from __future__ import annotations

WHEELS = ("fl", "fr", "rl", "rr")   # the DBC's wheel order (its per-wheel signals, every per-wheel tuple)
GATEWAY_NODE = "GW"            # the DBC node that sends 0x3A0, 0x3B0, 0x3B1 (and 0x3A1)
MAX_ID = 0x1FFFFFFF            # 29-bit
MAX_STD_ID = 0x7FF


def parse_id(text: str) -> int:
    """A CAN ID in hex, as candump and cansend write it: `3A0`, `0x3A0`, `18FF0010`."""
    t = text.strip()
    try:
        value = int(t[2:] if t.lower().startswith("0x") else t, 16)
    except ValueError:
        raise ValueError(f"bad CAN ID {text!r}: expected hex, e.g. 3A0 or 0x3A0") from None
    if not 0 <= value <= MAX_ID:
        raise ValueError(f"CAN ID {text!r} is outside 0..1FFFFFFF")
    return value
