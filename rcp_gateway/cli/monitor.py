"""`rcp-gateway monitor`: the live view, one more node on the bus (docs/monitor.md).

    rcp-gateway monitor --interface udp_multicast --channel 239.74.163.2   # a live bus
    rcp-gateway monitor --channel vcan0 --plain --duration 10 --json v.json
    rcp-gateway monitor --log out/swd.log --speed 4                          # a recording

Receive-only (the bus is wrapped so that send() raises), in a process of its own, at idle CPU
priority by default (SCHED_IDLE) so that on a busy host the gateway's loop gets the CPU first.
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from rcp_gateway.cli.common import CliError, add_bus_args, bus_config, write_json

MISSING_TEXTUAL = ("the terminal view needs textual (the optional extra `monitor`): "
                   "pip install 'rcp-gateway[monitor]'; or use --plain for text lines")
_BUS_KEYS = ("channel", "interface", "bitrate", "fd", "data_bitrate", "timing", "bus_kwargs", "can_config")


def _textual_app():
    """The app class, or one line saying how to get textual."""
    try:
        from rcp_gateway.monitor.app import MonitorApp
    except ImportError as err:
        if "textual" in str(err) or getattr(err, "name", "") and err.name.startswith("textual"):
            raise CliError(MISSING_TEXTUAL) from None
        raise
    return MonitorApp


def lower_priority(how: str) -> str:
    """idle: SCHED_IDLE (the monitor runs only on CPU time no other process wants: the gateway
    and the plant always preempt it) and nice 19; low: nice 19; normal: unchanged. What was
    done, for the line the command prints."""
    if how == "normal":
        return "normal (unchanged)"
    done = []
    if how == "idle" and hasattr(os, "SCHED_IDLE"):
        try:
            os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
            done.append("SCHED_IDLE")
        except OSError as err:
            done.append(f"SCHED_IDLE refused ({err.strerror})")
    try:
        os.nice(19 - os.nice(0))
        done.append("nice 19")
    except OSError as err:
        done.append(f"nice refused ({err.strerror})")
    return ", ".join(done)


def make_feed(args):
    """The feed (started by the caller) and the line that says what it reads."""
    from rcp_gateway.monitor.feed import BusFeed, LogFeed
    from rcp_gateway.monitor.state import MonitorState
    decode = None
    if args.map:
        from rcp_gateway.inputs.signal_map import load_map
        from rcp_gateway.maps import resolve_map
        source = load_map(resolve_map(args.map))
        decode = source.frames
    state = MonitorState(decode=decode)
    given_bus = [k for k in _BUS_KEYS if getattr(args, k, None) not in (None, False)]
    if args.log is not None:
        if given_bus:
            raise CliError(f"--log replays a file into the view; not with bus options (--{given_bus[0].replace('_', '-')})")
        if not args.log.is_file():
            raise CliError(f"--log {args.log}: no such file")
        feed = LogFeed(state, args.log, speed=args.speed)
        return feed, f"log {args.log} at " + ("full speed" if args.speed == 0 else f"{args.speed:g}x")
    if args.speed != 1.0:
        raise CliError("--speed is for --log")
    bus = bus_config(args)
    from rcp_gateway.wire.bus import open_bus
    raw = open_bus(bus)           # one-line CanInitializationError (main prints it)
    return BusFeed(state, raw, bus.describe()), f"bus {bus.describe()} (receive-only)"


def cmd_monitor(args) -> int:
    if args.headless and (args.plain or args.duration is None):
        raise CliError("--headless draws the terminal app without a terminal: with --duration, not --plain")
    if args.refresh_hz is not None and not 0.2 <= args.refresh_hz <= 50:
        raise CliError(f"--refresh-hz must be 0.2..50, got {args.refresh_hz:g}")
    app_class = None if args.plain else _textual_app()   # before the bus opens: nothing to undo
    feed, what = make_feed(args)
    if args.log is None:
        # live: the gateway's loop goes first on a shared host (a replay disturbs no one)
        print(f"monitor: cpu priority {lower_priority(args.cpu_priority)}", file=sys.stderr)
    print(f"monitor: {what}", file=sys.stderr if not args.plain else sys.stdout, flush=True)
    try:
        if args.plain:
            view = _run_plain(feed, args, what)
        else:
            app = app_class(feed, what, refresh_hz=args.refresh_hz or 5.0)
            _run_app(app, args.duration, headless=args.headless)
            view = feed.view()
    finally:
        feed.stop()
    if args.json:
        from rcp_gateway.monitor.state import view_to_dict
        write_json(args.json, {"source": what, "error": feed.error, **view_to_dict(view)})
    if feed.error:
        raise CliError(feed.error)
    return 0


def _run_app(app, duration: float | None, headless: bool = False) -> None:
    app.exit_after = duration
    app.run(headless=headless)


def _run_plain(feed, args, what: str):
    from rcp_gateway.monitor.text import format_view
    feed.start()
    start = time.monotonic()
    every = args.status_every
    next_print = start + every if every else None
    try:
        while True:
            if args.duration is not None and time.monotonic() - start >= args.duration:
                break
            if feed.done.is_set() and (args.log is not None or feed.error):
                break
            time.sleep(0.05)
            if next_print is not None and time.monotonic() >= next_print:
                print(format_view(feed.view(), what), flush=True)
                next_print += every
    except KeyboardInterrupt:
        pass
    view = feed.view()
    print(format_view(view, what), flush=True)
    return view


def add_parsers(sub) -> None:
    m = sub.add_parser("monitor", help="live view of the bus (receive-only): signals, yaw rate vs reference, "
                                       "pressures, intervention and faults, loop lateness, frame rates")
    add_bus_args(m)
    m.add_argument("--log", type=Path, metavar="FILE",
                   help="replay a recorded log into the view instead of a bus (its original timing, x --speed)")
    m.add_argument("--speed", type=float, default=1.0,
                   help="with --log: replay speed factor (0: as fast as the file reads; default 1)")
    m.add_argument("--map", help="a foreign car's signal map (shipped name or TOML): decode its frames into "
                                 "the gateway's inputs (monitor shows what the map makes of the bus)")
    m.add_argument("--plain", action="store_true",
                   help="text lines instead of the terminal app (no textual needed; for logs and pipes)")
    m.add_argument("--duration", type=float, help="stop after S s of wall time (default: until q / Ctrl-C, "
                                                  "or the end of --log with --plain)")
    m.add_argument("--status-every", type=float, default=1.0,
                   help="with --plain: seconds between views (0: only the last)")
    m.add_argument("--refresh-hz", type=float, help="terminal app refreshes per second (default 5)")
    m.add_argument("--cpu-priority", choices=("idle", "low", "normal"), default="idle",
                   help="on a live bus: idle (default) runs the monitor under SCHED_IDLE and nice 19, so the "
                        "gateway and the plant always get the CPU first; low: nice 19 only; normal: unchanged")
    m.add_argument("--json", type=Path, help="write the last view as JSON (- for stdout)")
    # the terminal app drawn without a terminal (bench/bench_monitor.py: its full cost, no tty)
    m.add_argument("--headless", action="store_true", help=argparse.SUPPRESS)
    m.set_defaults(func=cmd_monitor)
