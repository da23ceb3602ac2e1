"""python-can's MF4 reader and writer, loaded with asammdf on first use.

rcp_gateway/__init__.py imports python-can with asammdf hidden (it costs every command 0.45 s
of start-up otherwise); this module reloads python-can's `can.io.mf4` once asammdf is wanted
and puts the reloaded classes where python-can looks them up (`can.MF4Reader`,
`can.MF4Writer`, the Logger's and LogReader's suffix tables), so `.mf4` works the same for our
code and for python-can's own `can.Logger` / `can.LogReader` in the same process."""
from __future__ import annotations

import importlib
from types import ModuleType


def python_can_mf4() -> ModuleType:
    """`can.io.mf4` with asammdf loaded where it is installed (its `asammdf` is None where it
    is not: callers check `have_asammdf()` first and give their own one-line error)."""
    import can
    import can.io.logger
    import can.io.mf4 as mf4
    import can.io.player
    if mf4.asammdf is None and have_asammdf():
        mf4 = importlib.reload(mf4)
        can.MF4Reader = can.io.MF4Reader = mf4.MF4Reader
        can.MF4Writer = can.io.MF4Writer = mf4.MF4Writer
        can.io.logger.MESSAGE_WRITERS[".mf4"] = mf4.MF4Writer
        can.io.player.MESSAGE_READERS[".mf4"] = mf4.MF4Reader
    return mf4


def have_asammdf() -> bool:
    try:
        import asammdf  # noqa: F401
    except ImportError:
        return False
    return True
