"""`rcp-gateway compare` and `replay`: recorded logs, offline through the gateway or back onto a bus."""
from __future__ import annotations

import argparse
import json
import signal
import sys
from pathlib import Path

import can

from rcp_gateway.algorithms.registry import AlgorithmError, check_algorithm, describe_algorithms
from rcp_gateway.cli.common import CliError, add_bus_args, bus_config, write_json
from rcp_gateway.logs.player import (IdSet, LogError, LogSource, ReplayPlan, ReplayResult, Schedule, check_log,
                                     format_summary, gateway_command_ids, own_gateway_ids, parse_remap, play)
from rcp_gateway.wire.bus import open_bus

MAX_PROBLEMS_PRINTED = 10


def _loops(text: str) -> int | None:
    if text.lower() in ("i", "inf", "infinite"):      # canplayer spells it i
        return None
    try:
        n = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"--loop: expected a count or inf, got {text!r}") from None
    if n < 1:
        raise argparse.ArgumentTypeError(f"--loop must be >= 1 (or inf), got {n}")
    return n


def _arg(parse):
    """argparse shows an ArgumentTypeError's text; a plain ValueError becomes 'invalid value'."""
    def wrapped(text):
        try:
            return parse(text)
        except ValueError as err:
            raise argparse.ArgumentTypeError(str(err)) from None
    wrapped.__name__ = parse.__name__
    return wrapped


def add_parsers(sub) -> None:
    c = sub.add_parser("compare", help="offline: the algorithms in shadow mode on recorded logs, "
                                       "interventions with their coverage per log and in total")
    c.add_argument("logs", nargs="+", metavar="LOG_DIR_OR_GLOB",
                   help="recorded logs, folders of logs (recursively) or globs (quoted: 'drives/**/*.blf'): "
                        ".log (candump), .asc, .blf, .trc, .csv, .db, .mf4 (with asammdf); text formats also .gz")
    c.add_argument("--workers", type=int, default=1,
                   help="compare the logs on N local processes (default: %(default)s, in this process)")
    c.add_argument("--scheduler", metavar="ADDR",
                   help="compare the logs on the Dask cluster at ADDR (e.g. tcp://10.0.0.5:8786), as sweeps do")
    c.add_argument("--source-channel", metavar="CH",
                   help="only this channel of a multi-channel log is the car's (as python-can reads it: can0, or "
                        "the channel number of an ASC/BLF log; default: the map's channel, else every frame)")
    c.add_argument("--algorithms", default="yaw-rate,lateral-force,combined",
                   help="comma-separated (default: %(default)s); " + describe_algorithms())
    c.add_argument("--rate-hz", type=float, default=200.0, help="gateway cycle rate, 50-1000 Hz (default: %(default)s)")
    c.add_argument("--time-scale", type=float, metavar="N",
                   help="the logs were recorded with `run --time-scale N` (1-100): compare them on the plant's "
                        "time (default: each log's sidecar LOG.json says, else 1)")
    c.add_argument("--map", help="signal map for a log of another car's bus: a shipped map's name "
                                 "(e.g. ford_fusion_2017) or the path of a TOML file")
    c.add_argument("--vehicle-file", type=Path, help="vehicle TOML for the controllers' calibration")
    c.add_argument("--json", type=Path, help="write the results as JSON")
    c.add_argument("--progress", action="store_true", help="progress on stderr (default: only on a terminal)")
    c.set_defaults(func=cmd_compare)

    r = sub.add_parser(
        "replay", help="put a recorded CAN log on a bus with its original timing",
        description="Replay a CAN log (candump .log, .asc, .blf, .trc, .csv) on an absolute schedule "
                    "from its timestamps; report the pacing error at the end. By default the log's "
                    "own gateway frames (every frame the DBC says the gateway sends: 0x3A0, 0x3B0, "
                    "0x3B1, 0x3A1) are NOT replayed, so a live gateway on the bus answers instead; "
                    "--no-drop-commands replays every frame.")
    r.add_argument("log", type=Path, help="the log file")
    add_bus_args(r)
    r.add_argument("--loop", type=_loops, default=1, metavar="N",
                   help="play the log N times; inf (or i, as canplayer) until stopped (default: 1)")
    r.add_argument("--speed", type=float, default=1.0, metavar="FACTOR",
                   help="time factor: 2 plays twice as fast, 0.5 at half speed (default: 1)")
    r.add_argument("--skip-gaps", type=float, metavar="SECONDS",
                   help="shorten silences longer than SECONDS (log time) to SECONDS")
    r.add_argument("--loop-gap", type=float, metavar="SECONDS",
                   help="log seconds between the end of one loop and the next "
                        "(default: the log's smallest inter-frame gap)")
    r.add_argument("--filter", type=_arg(IdSet.parse), metavar="IDS",
                   help="only these IDs (hex, ranges allowed: 0C0,100-102,2A1)")
    r.add_argument("--exclude", type=_arg(IdSet.parse), metavar="IDS", help="never these IDs")
    r.add_argument("--remap", action="append", type=_arg(parse_remap), default=[], metavar="OLD:NEW",
                   help="send frames logged as OLD with ID NEW (hex); repeatable or comma-separated")
    r.add_argument("--drop-commands", action=argparse.BooleanOptionalAction, default=True,
                   help="drop the log's gateway frames (0x3A0 target pressures, 0x3B0 status) so a "
                        "live gateway answers instead (default: drop; --no-drop-commands replays them)")
    r.add_argument("--json", type=Path, help="write frames sent, send errors and pacing here")
    r.add_argument("--source-channel", metavar="CH",
                   help="replay only this channel of a multi-channel log (as python-can reads it: can0, "
                        "or the channel number of an ASC/BLF log)")
    r.set_defaults(func=cmd_replay)

    m = sub.add_parser("map-check", help="what a signal map makes of a log: per-input statistics and "
                                         "sign/unit cross-checks (yaw rate x speed vs lateral acceleration)")
    m.add_argument("logs", nargs="+", metavar="LOG_DIR_OR_GLOB", help="logs of the car (as for compare)")
    m.add_argument("--map", required=True, help="the signal map: a shipped name or a TOML path")
    m.add_argument("--source-channel", metavar="CH", help="only this channel's frames (default: the map's)")
    m.add_argument("--vehicle-file", type=Path, help="vehicle TOML (its wheelbase, for the steering ratio)")
    m.add_argument("--json", type=Path, help="write the statistics as JSON")
    m.set_defaults(func=cmd_map_check)


def cmd_compare(args) -> int:
    from rcp_gateway.lockstep.compare import format_log_comparison
    from rcp_gateway.lockstep.fleet import compare_fleet, expand_paths
    algorithms = tuple(a.strip() for a in args.algorithms.split(",") if a.strip())
    if not algorithms:
        raise CliError("--algorithms is empty")
    for a in algorithms:                     # before the paths: the cheaper mistake first
        try:
            check_algorithm(a)
        except AlgorithmError as err:
            raise CliError(str(err)) from None
    if args.workers < 1:
        raise CliError(f"--workers must be >= 1, got {args.workers}")
    if args.workers > 1 and args.scheduler:
        raise CliError("give --workers (local processes) or --scheduler (a Dask cluster), not both")
    if args.time_scale is not None:
        from rcp_gateway.lockstep.compare import check_time_scale
        try:
            check_time_scale(args.time_scale)
        except ValueError as err:
            raise CliError(f"--time-scale: {err}") from None
    paths = expand_paths(args.logs)          # every path checked before the first log runs
    map_file = None
    if args.map:
        from rcp_gateway.maps import resolve_map
        map_file = resolve_map(args.map)
    progress = None
    if args.progress or sys.stderr.isatty():
        def progress(done, total, entry):
            what = entry.get("error") or f"{entry['frames']} frames in {entry['wall_s']:.1f} s"
            print(f"[{done}/{total}] {entry['path']}: {what}", file=sys.stderr, flush=True)
    data = compare_fleet(paths, algorithms, rate_hz=args.rate_hz, map_file=map_file,
                         vehicle_file=args.vehicle_file, workers=args.workers,
                         scheduler=args.scheduler, progress=progress, source_channel=args.source_channel,
                         time_scale=args.time_scale)
    print(format_log_comparison(data))
    ex = data["timing"]
    if len(paths) > 1:
        print(f"{len(paths)} logs in {ex['wall_s']:.1f} s ({ex['logs_per_min']:.1f} logs/min, {ex['executor']}"
              + (f", {ex['workers']} workers" if ex.get("workers", 1) > 1 else "")
              + (f", {ex['dask_workers']} Dask workers at {ex['scheduler']}" if ex["executor"] == "dask" else "")
              + ")")
    if args.json:
        write_json(args.json, data)
    if data["failed"]:
        first = data["failed"][0]
        raise CliError(f"{len(data['failed'])} of {len(paths)} log(s) could not be compared "
                       f"(the others' results are above): {first['error']}"
                       + (f"; and {len(data['failed']) - 1} more" if len(data["failed"]) > 1 else ""))
    empty = [lg["path"] for lg in data["logs"] if not lg["frames"]]
    if empty:   # nothing was compared there: a result of 0 interventions would be no result
        print(f"rcp-gateway compare: no CAN frames in {', '.join(empty)}", file=sys.stderr)
        return 1
    return 0


def cmd_map_check(args) -> int:
    """map-check: what a signal map makes of a log (signs, units, rates), before a comparison."""
    from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
    from rcp_gateway.inputs.check import format_map_statistics, map_statistics
    from rcp_gateway.inputs.signal_map import load_map
    from rcp_gateway.lockstep.fleet import expand_paths
    from rcp_gateway.maps import resolve_map
    paths = expand_paths(args.logs)
    source = load_map(resolve_map(args.map))
    vehicle = ControllerVehicleParams.from_toml(args.vehicle_file) if args.vehicle_file else ControllerVehicleParams.from_toml()
    results = []
    for path in paths:
        d = map_statistics(path, source, vehicle.wheelbase, source_channel=args.source_channel)
        results.append(d)
        print(format_map_statistics(d))
    if args.json:
        write_json(args.json, {"map": str(source.map_path), "source": source.name, "logs": results})
    empty = [str(d["path"]) for d in results if not d["frames"]]
    if empty:   # statistics of nothing are no check of the map (as compare: exit 1, one line)
        print(f"rcp-gateway map-check: no CAN frames in {', '.join(empty)}", file=sys.stderr)
        return 1
    return 0


def cmd_replay(args) -> int:
    remap: dict[int, int] = {}
    for m in args.remap:
        for old, new in m.items():
            if remap.get(old, new) != new:
                raise ValueError(f"--remap {old:03X} given twice ({remap[old]:X} and {new:X})")
            remap[old] = new
    check_log(args.log)                       # a bad file fails before the bus is touched
    drop, verdicts = frozenset(), {}
    if args.drop_commands:                    # only our gateway's own frames (wire.own_frames)
        drop, verdicts = own_gateway_ids(args.log, args.source_channel)
        for v in verdicts.values():
            if not v.ours:                    # reported once, and replayed
                print(f"replay: {args.log}: {v}; replaying them", flush=True)
    plan = ReplayPlan(speed=args.speed, loops=args.loop, skip_gaps=args.skip_gaps,
                      loop_gap=args.loop_gap, include=args.filter, exclude=args.exclude,
                      remap=remap, drop=drop)
    bus_cfg = bus_config(args)
    source = LogSource(args.log)
    channel = args.source_channel
    # one channel of a multi-channel log (the car's bus, not another tool's frames)
    feed = source if channel is None else (lambda: (m for m in source() if str(m.channel) == channel))
    schedule = Schedule(feed, plan)
    loops = "until stopped" if plan.loops is None else f"{plan.loops} loop{'s' * (plan.loops != 1)}"
    print(f"replaying {args.log} on {bus_cfg.describe()}: speed {plan.speed:g}, {loops}, "
          + (f"not replaying the log's gateway frames {', '.join(f'0x{i:03X}' for i in sorted(drop))} "
             "(--no-drop-commands replays them)" if drop else
             "every frame" + (" (gateway commands included)" if not args.drop_commands else
                              " (no frames of our gateway in the log)")),
          flush=True)

    stop = {"flag": False}

    def request_stop(signum, frame):
        stop["flag"] = True

    old = {s: signal.signal(s, request_stop) for s in (signal.SIGINT, signal.SIGTERM)}
    error: Exception | None = None
    bus = open_bus(bus_cfg)
    result = ReplayResult()
    try:
        play(bus, schedule, should_stop=lambda: stop["flag"], result=result)
    except (LogError, ValueError, can.CanError) as err:   # mid-replay: report what was sent, then fail
        error = err
    finally:
        bus.shutdown()
        for s, handler in old.items():
            signal.signal(s, handler)
    summary = {"log": str(args.log), "interface": bus_cfg.interface, "channel": str(bus_cfg.channel),
               "speed": plan.speed, "loops_requested": plan.loops, "drop_commands": args.drop_commands,
               "dropped_ids": [f"0x{i:03X}" for i in sorted(drop)],
               "gateway_id_verdicts": [v.to_dict() for v in verdicts.values()],
               **schedule.counts(), **result.to_dict(), "error": str(error) if error else None,
               "log_problems": source.problem_count, "log_problem_list": [p.to_dict() for p in source.problems]}
    for problem in source.problems[:MAX_PROBLEMS_PRINTED]:     # skipped, the replay went on (as compare)
        print(f"log problem: {problem}", file=sys.stderr)
    if source.problem_count > MAX_PROBLEMS_PRINTED:
        print(f"... {source.problem_count - MAX_PROBLEMS_PRINTED} more log problems (--json lists them)", file=sys.stderr)
    print(format_summary(summary))
    if args.json:
        write_json(args.json, summary)
    if error is not None:
        raise error
    if summary["frames_scheduled"] == 0:
        raise LogError(f"nothing to replay: all {summary['frames_read']} frames of {args.log} were filtered out")
    lost = {k: n for k, n in source.problems_by_kind.items() if k in FRAME_LOSING_PROBLEMS}
    if lost:   # every good frame went out, but the log was not whole: say so in the exit status
        print(f"rcp-gateway replay: {args.log}: frames lost to log problems "
              f"({', '.join(f'{k} {n}' for k, n in sorted(lost.items()))}); exit 1", file=sys.stderr)
        return 1
    return 0


# log problems that cost frames (the others keep the frame: non_monotonic, time_gap, ...)
FRAME_LOSING_PROBLEMS = frozenset({"parse", "dlc_mismatch", "bad_id", "bad_timestamp", "truncated", "corrupt"})
