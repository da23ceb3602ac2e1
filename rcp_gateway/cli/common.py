"""What every `rcp-gateway` command shares: one-line errors, JSON output, the bus and algorithm options."""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from rcp_gateway.algorithms.registry import AlgorithmError, check_algorithm, describe_algorithms
from rcp_gateway.logs.atomic import write_text_atomic


class CliError(Exception):
    """An error the user can fix: printed as one line, exit status 2."""


class OneLineParser(argparse.ArgumentParser):
    """argparse, but a usage error is one line (the promise of every command), not usage + error."""

    def error(self, message):
        self.exit(2, f"{self.prog}: error: {message} (see --help)\n")


def check_args(args) -> None:
    """Values argparse cannot check by type, for every command that has them."""
    if getattr(args, "duration", None) is not None and not args.duration > 0:
        raise CliError(f"--duration must be > 0 s, got {args.duration:g}")
    if getattr(args, "status_every", None) is not None and not args.status_every >= 0:
        raise CliError(f"--status-every must be >= 0 s (0: no status lines), got {args.status_every:g}")


def add_bus_args(p: argparse.ArgumentParser) -> None:
    """The CAN bus a command runs on (run, replay): python-can's own options and config files
    (wire/bus.py resolves them; `bus_config(args)` gives the BusConfig)."""
    from rcp_gateway.wire.bus import add_bus_arguments
    add_bus_arguments(p)


def bus_config(args):
    """The BusConfig the bus options and python-can's configuration name (one-line errors)."""
    from rcp_gateway.wire.bus import bus_config_from_args
    try:
        return bus_config_from_args(args)
    except ValueError as err:
        raise CliError(str(err)) from None


def algorithm_list(text: str) -> list[str]:
    """--shadow yaw-rate,lateral-force (repeatable): the names, checked."""
    names = [a.strip() for a in text.split(",") if a.strip()]
    if not names:
        raise argparse.ArgumentTypeError(f"invalid algorithm(s) {text!r} ({describe_algorithms()})")
    for name in names:
        algorithm_name(name)
    return names


def algorithm_name(text: str) -> str:
    """--algorithm NAME: a built-in, an installed plugin or package.module:Class (registry)."""
    try:
        return check_algorithm(text.strip())
    except AlgorithmError as err:
        raise argparse.ArgumentTypeError(str(err)) from None


def add_algorithm_args(p: argparse.ArgumentParser, listen_only: bool = False) -> None:
    """The active algorithm and its shadows (simulate, run), names from algorithms.registry.
    listen_only: the command also runs listen-only (run), so --algorithm has no default here
    (the command sets yaw-rate when it commands)."""
    p.add_argument("--algorithm", type=algorithm_name, default=None if listen_only else "yaw-rate",
                   metavar="ALG", help="the active algorithm, which commands (default: yaw-rate"
                        + ("; not with --listen-only" if listen_only else "") + "); " + describe_algorithms())
    p.add_argument("--shadow", action="extend", default=[], type=algorithm_list, metavar="ALG[,ALG]",
                   help="also run these algorithms in shadow mode (command nothing); repeatable, comma-separated")


STDOUT = "-"
# `--json -`: the JSON goes to the real stdout, everything else the command prints to stderr
# (main() swaps them), so `rcp-gateway simulate --json - | jq .` reads one document
json_stdout = None


def is_stdout(path) -> bool:
    return path is not None and str(path) == STDOUT


def write_json(path: Path, data: dict) -> None:
    text = json.dumps(data, indent=2, sort_keys=True, default=_json_default) + "\n"
    if is_stdout(path):          # was: a file named `-`
        out = json_stdout or sys.stdout
        out.write(text)
        out.flush()
        return
    # serialised first, then written whole or not at all (was: written in place, so a full
    # disk left a 0-byte or half file)
    write_text_atomic(path, text)
    print(f"wrote {path}")


def _json_default(o):
    import numpy as np
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
