# PYTHON_ARGCOMPLETE_OK
"""`rcp-gateway`: the commands a chassis-control engineer runs.

    rcp-gateway demo                      the three-way Sine-with-Dwell comparison (lockstep)
    rcp-gateway simulate ...              one lockstep closed-loop run
    rcp-gateway run --channel vcan0 ...   the gateway in real time on a CAN channel
    rcp-gateway bus-budget                bus load of the DBC's frames at their cycle times
    rcp-gateway replay LOG --channel vcan0  a recorded log back on a bus, original timing
    rcp-gateway compare LOG [LOG...]      offline: the algorithms in shadow mode on recorded logs
    rcp-gateway sweep CONFIG.toml         parameter sweep, both algorithms per point (local or Dask)
    rcp-gateway study delay               added sensor delays (thesis Table 3.2)
    rcp-gateway worst-case --algorithm A  worst-case steering search (thesis chapter 5)
    rcp-gateway report FILE.json          self-contained HTML report of a run, sweep or study
    rcp-gateway a2l [--algorithm A]       the A2L of the gateway's XCP memory (run --xcp serves it)
    rcp-gateway monitor -c CH | --log F   live view of the bus, receive-only (docs/monitor.md)

Exit status 0 on success; on error, one line on stderr and a non-zero status.
"""
from __future__ import annotations

import argparse
import contextlib
import sys

from rcp_gateway import __version__
from rcp_gateway.cli import live, lockstep, logs, monitor, studies, xcp
from rcp_gateway.cli import common
from rcp_gateway.cli.common import CliError, OneLineParser, check_args, is_stdout
from rcp_gateway.logs.reader import LogError


def build_parser() -> argparse.ArgumentParser:
    p = OneLineParser(prog="rcp-gateway", description=__doc__.split("\n\n")[0])
    p.add_argument("--version", action="version", version=f"rcp-gateway {__version__}")
    sub = p.add_subparsers(dest="command", required=True)
    lockstep.add_parsers(sub)   # simulate, demo
    live.add_parsers(sub)       # run, bus-budget
    logs.add_parsers(sub)       # compare, replay
    studies.add_parsers(sub)    # sweep, study delay, worst-case, report (rcp_gateway/studies/)
    xcp.add_parsers(sub)        # a2l (XCP on CAN: docs/calibration.md)
    monitor.add_parsers(sub)    # monitor: the live view (rcp_gateway/monitor/)
    return p


def complete(parser) -> None:
    """Shell completion when argcomplete is installed (extra `completion`) and the shell asks
    (`eval "$(register-python-argcomplete rcp-gateway)"`); otherwise nothing."""
    try:
        import argcomplete
    except ImportError:
        return
    argcomplete.autocomplete(parser)


def main(argv=None) -> int:
    parser = build_parser()
    complete(parser)
    args = parser.parse_args(argv)
    try:
        check_args(args)
        if is_stdout(getattr(args, "json", None)):
            # `--json -`: stdout carries the JSON alone; what the command prints goes to stderr
            common.json_stdout = sys.stdout
            try:
                with contextlib.redirect_stdout(sys.stderr):
                    return args.func(args)
            finally:
                common.json_stdout = None
        return args.func(args)
    except (CliError, LogError, ValueError, KeyError, OSError) as err:
        msg = err.args[0] if isinstance(err, KeyError) and err.args else err
        print(f"rcp-gateway {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except Exception as err:  # noqa: BLE001 - the promise is one line, not a traceback
        import can
        if isinstance(err, can.CanError):
            print(f"rcp-gateway {args.command}: CAN error: {err}", file=sys.stderr)
            return 2
        raise


if __name__ == "__main__":
    sys.exit(main())
