"""rcp_gateway: rapid-control-prototyping gateway for ESC on CAN."""
import sys as _sys

__version__ = "0.1.0"


def _import_python_can_without_asammdf() -> None:
    """Import python-can with asammdf hidden.

    python-can imports asammdf (and with it pandas) at `import can` whenever asammdf is
    installed, for its MF4 reader and writer: about 0.45 s of every command's start-up on a
    quiet machine, 1.4 s on a busy one (`python -X importtime -c "import can"`), paid by every
    command although only .mf4 files need it. logs/mdf.py loads python-can's MF4 support with
    asammdf when a .mf4 file is read or written. Does nothing where python-can or asammdf is
    already imported (then there is nothing to save)."""
    if "can" in _sys.modules or "asammdf" in _sys.modules:
        return
    _sys.modules["asammdf"] = None          # `import asammdf` raises ImportError meanwhile
    try:
        import can  # noqa: F401
    finally:
        if _sys.modules.get("asammdf", 0) is None:
            del _sys.modules["asammdf"]


_import_python_can_without_asammdf()
