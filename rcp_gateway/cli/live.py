"""`rcp-gateway run` and `bus-budget`: the gateway on a real (or virtual) CAN channel (`run --xcp`:
its options in rcp_gateway/cli/xcp.py)."""
from __future__ import annotations

import contextlib
import sys
from pathlib import Path

from rcp_gateway.cli.common import CliError, add_algorithm_args, add_bus_args, bus_config, write_json
from rcp_gateway.cli.xcp import add_run_args as add_xcp_run_args
from rcp_gateway.runtime.ratekeeper import add_realtime_arguments


def cmd_run_listen_only(args) -> int:
    """run --listen-only: shadow algorithms on a (foreign) car's bus, nothing transmitted."""
    from rcp_gateway.lockstep.compare import format_log_comparison
    from rcp_gateway.lockstep.listen import listen_only
    if args.algorithm not in (None, "none"):
        raise CliError("--listen-only commands nothing: give the algorithms to evaluate as --shadow "
                       "(e.g. --shadow yaw-rate,lateral-force), not --algorithm")
    if args.fault:
        raise CliError("--fault is for a gateway that commands; not with --listen-only")
    shadows = tuple(dict.fromkeys(args.shadow)) or ("yaw-rate", "lateral-force")
    source = None
    if args.map:
        from rcp_gateway.inputs.signal_map import load_map
        from rcp_gateway.maps import resolve_map
        source = load_map(resolve_map(args.map))
    vehicle = None
    if args.vehicle_file:
        from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
        vehicle = ControllerVehicleParams.from_toml(args.vehicle_file)
    bus = bus_config(args)
    print(f"bus: {bus.describe()}", flush=True)
    recorder, tap = _live_recorder(args, bus, {"listen_only": True, "shadows": list(shadows),
                                               "map": args.map, "rate_hz": args.rate_hz}) \
        if args.record else (None, None)
    with _recording_closed_on_error(args, recorder, tap):
        data = listen_only(bus, shadows, source=source,
                           rate_hz=args.rate_hz, vehicle=vehicle, duration=args.duration,
                           time_scale=args.time_scale, status_every=args.status_every, idle_exit=args.idle_exit,
                           source_channel=args.source_channel, wrap_bus=(lambda b, _clock: tap.wrap(b)) if tap else None)
    print(format_log_comparison(data))
    print(f"listen-only: {data['timing']['frames_sent']} frames sent, {data['logs'][0]['frames']} received")
    record_error = _finish_recording(args, recorder, tap, data, {}) if recorder else None
    if args.json:
        write_json(args.json, data)
    if record_error:
        raise CliError(record_error)
    return 0


def cmd_run(args) -> int:
    if args.listen_only:
        return cmd_run_listen_only(args)
    if args.map:
        raise CliError("--map (a foreign car's bus) runs only --listen-only: the gateway's commands "
                       "are for our HCU's frames, not that car's")
    if args.idle_exit is not None or args.source_channel is not None:
        raise CliError("--idle-exit and --source-channel are for --listen-only")
    args.algorithm = args.algorithm or "yaw-rate"
    from rcp_gateway.algorithms.registry import is_plugin
    if getattr(args, "xcp", False) and is_plugin(args.algorithm):
        raise CliError(f"--xcp serves the built-ins' gains and states; the plugin {args.algorithm!r} "
                       f"has none in the A2L (run it without --xcp)")
    from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
    from rcp_gateway.runtime.gateway import GatewayConfig
    from rcp_gateway.runtime.realtime import run_realtime
    bus = bus_config(args)
    print(f"bus: {bus.describe()}", flush=True)
    config = GatewayConfig(rate_hz=args.rate_hz, algorithm=args.algorithm, shadows=tuple(args.shadow))
    vehicle = ControllerVehicleParams.from_toml(args.vehicle_file) if args.vehicle_file else None
    from rcp_gateway.wire.faults import FaultyBus, format_fault_summary, parse_faults
    faults = parse_faults(args.fault)
    recorder, tap = _live_recorder(args, bus, {"algorithm": config.algorithm, "shadows": list(config.shadows),
                                               "rate_hz": config.rate_hz, **({"faults": list(args.fault)}
                                                                             if args.fault else {})}) \
        if args.record else (None, None)

    def wrap(b, clock):
        # the recording is the wire at this node: inside the fault layer, which acts on what the
        # gateway receives (sensor faults) and sends (0x3A0 faults)
        if tap is not None:
            b = tap.wrap(b)
        return FaultyBus(b, faults, clock, seed=0, direction="both") if faults else b
    from rcp_gateway.cli.xcp import config_from_args
    try:
        xcp = config_from_args(args)
    except ValueError as err:
        raise CliError(str(err)) from None
    from rcp_gateway.runtime.coverage import InputWait, gateway_coverage
    # the wait for the plant's first complete set of inputs is not counted as missing inputs
    # (runtime.coverage.InputWait); the gateway carries it so that every coverage of this run
    # (the status lines too) leaves it out
    wait = InputWait()

    def watch(gw) -> None:
        gw.input_wait = wait
        wait.observe(gw)
    with _recording_closed_on_error(args, recorder, tap):
        gw = run_realtime(bus, config, vehicle=vehicle, duration=args.duration, time_scale=args.time_scale,
                          status_every=args.status_every, wrap_bus=wrap, realtime=args.realtime,
                          rt_priority=args.rt_priority, rt_cpu=args.rt_cpu, xcp=xcp, on_cycle=watch)
    cov = gateway_coverage(gw, wait)
    summary = {"algorithm": args.algorithm, "interface": bus.interface, "channel": str(bus.channel), "time_scale": args.time_scale,
               "interventions": {k: {"count": d.count, "episodes": [e.to_dict() for e in d.episodes],
                                     "coverage": cov[k]["coverage"], "status": cov[k]["status"],
                                     "safe_state_s": cov[k]["safe_state_s"]}
                                 for k, d in gw.interventions.items()},
               "intervention_counts": {k: d.counts() for k, d in gw.interventions.items()},
               "timing": gw.timing(), "realtime": gw.realtime, "input_wait": wait.to_dict()}
    if gw.xcp is not None:   # XCP session: counters, calibration changes with time and old/new value
        summary["xcp"] = gw.xcp.report()
    if faults:   # counts since the last reconnect (a reopened bus gets a fresh fault layer)
        summary["faults"] = gw.bus.summary()
        print(format_fault_summary(summary["faults"]))
    from rcp_gateway.runtime.realtime import status_line
    if wait.cycles or not wait.complete:
        print(f"coverage: {wait.describe()}")
    print(status_line(gw))
    record_error = _finish_recording(args, recorder, tap, summary,
                                     {k: d.count for k, d in gw.interventions.items()}) if recorder else None
    if args.json:
        write_json(args.json, summary)
    if record_error:
        raise CliError(record_error)
    return 0


def _live_recorder(args, bus, metadata: dict):
    """run --record FILE: a Recorder (checked before the bus opens) and the tap that feeds it."""
    from rcp_gateway.logs.recorder import FALLBACK_CHANNEL, LiveTap, Recorder, is_interface_name
    if args.json is not None and str(args.json) != "-" and Path(args.json).resolve() in (
            Path(args.record).resolve(), Path(str(args.record) + ".json").resolve()):
        raise CliError(f"--json {args.json} would overwrite the recording or its sidecar; give another path")
    channel = str(bus.channel) if is_interface_name(str(bus.channel)) else FALLBACK_CHANNEL
    try:
        recorder = Recorder(args.record, channel=channel, overwrite=args.overwrite, metadata={
            "command": "run", "bus": bus.describe(), "interface": bus.interface, "channel": str(bus.channel),
            "time_scale": args.time_scale, **metadata})
    except ValueError as err:
        raise CliError(str(err)) from None
    # frames wait 4 gateway cycles of wall time (at least 50 ms) to be written in time order
    return recorder, LiveTap(recorder, channel, reorder_s=4.0 * args.time_scale / args.rate_hz)


@contextlib.contextmanager
def _recording_closed_on_error(args, recorder, tap):
    """An error in the run closes the recording with what it has (and its sidecar), then goes on."""
    try:
        yield
    except BaseException as err:
        if recorder is not None and recorder.count == 0 and not tap.received and not tap.sent:
            recorder.discard()       # e.g. the bus did not open: no empty recording left behind
        elif recorder is not None:
            tap.close()
            recorder.abort(type(err).__name__, frames_received=tap.received, frames_sent=tap.sent)
            print(f"recording {args.record} closed after {recorder.count} frames ({type(err).__name__}); "
                  f"sidecar {recorder.sidecar_path}", file=sys.stderr)
        raise


def _finish_recording(args, recorder, tap, summary: dict, interventions: dict) -> str | None:
    """Close the recording, print what it holds; the error text if it does not match the bus."""
    tap.close()
    side = recorder.stop(frames_received=tap.received, frames_sent=tap.sent, interventions=interventions)
    check = side["verification"]
    summary["record"] = {"path": str(args.record), "frames": recorder.count, "received": tap.received,
                         "sent": tap.sent, "verified": check["ok"], "sidecar": str(recorder.sidecar_path)}
    print(f"recorded {recorder.count} frames ({tap.received} received, {tap.sent} sent) to {args.record} "
          f"(read back {check['frames_read_back']}, {'verified' if check['ok'] else 'NOT verified'}); "
          f"sidecar {recorder.sidecar_path}")
    if not check["ok"]:
        return f"recording {args.record} does not match what the bus carried: {'; '.join(check['errors'])}"
    return None


def cmd_bus_budget(args) -> int:
    from rcp_gateway.wire.budget import LOAD_LIMIT, bus_budget, format_budget
    from rcp_gateway.wire.bus import BusConfig
    from rcp_gateway.wire.codec import Codec
    BusConfig(bitrate=args.bitrate)     # 10 kbit/s .. 1 Mbit/s, else one line (was: ZeroDivisionError, negative load)
    rows = bus_budget(Codec(args.dbc))
    if args.xcp_odts is not None:
        from rcp_gateway.cli.xcp import budget_rows
        try:
            rows += budget_rows(args.xcp_odts, args.rate_hz)
        except ValueError as err:
            raise CliError(str(err)) from None
    print(format_budget(rows, args.bitrate))
    load = sum(r.bits_per_s for r in rows) / args.bitrate
    if args.json:
        write_json(args.json, {
            "bitrate": args.bitrate, "load": load, "load_limit": LOAD_LIMIT, "ok": load <= LOAD_LIMIT,
            "frames_per_s": sum(r.frames_per_s for r in rows), "bits_per_s": sum(r.bits_per_s for r in rows),
            "frames": [{"name": r.name, "id": f"0x{r.frame_id:03X}", "dlc": r.dlc, "cycle_time_s": r.cycle_time_s,
                        "bits_worst_case": r.bits, "frames_per_s": r.frames_per_s, "bits_per_s": r.bits_per_s,
                        "load": r.bits_per_s / args.bitrate} for r in rows]})
    return 0 if load <= LOAD_LIMIT else 1


def add_parsers(sub) -> None:
    r = sub.add_parser("run", help="the gateway in real time on a CAN channel")
    add_bus_args(r)
    add_algorithm_args(r, listen_only=True)
    r.add_argument("--listen-only", action="store_true",
                   help="transmit nothing: decode the bus (through --map for another car), run the --shadow "
                        "algorithms (default: yaw-rate,lateral-force), print compare's counts and coverage")
    r.add_argument("--map", help="with --listen-only: signal map of the car's bus (shipped name or TOML path)")
    r.add_argument("--idle-exit", type=float, metavar="S",
                   help="with --listen-only: stop when no frame came for S s (after the first)")
    r.add_argument("--source-channel", metavar="CH",
                   help="with --listen-only: only frames of this channel are the car's (default: the map's channel)")
    r.add_argument("--rate-hz", type=float, default=200.0)
    r.add_argument("--duration", type=float, help="seconds of (scaled) time; default: until SIGINT/SIGTERM")
    r.add_argument("--time-scale", type=float, default=1.0,
                   help="slow the clock by this factor (for emulated CPUs); the plant must use the same")
    r.add_argument("--status-every", type=float, default=1.0, help="seconds between live status lines (0: none)")
    r.add_argument("--vehicle-file", type=Path, help="vehicle TOML for the controller's calibration")
    r.add_argument("--json", type=Path, help="write interventions and timing at exit (- for stdout)")
    r.add_argument("--record", type=Path, metavar="FILE",
                   help="record every frame received and sent (.log candump, .asc, .blf, .trc, .csv, .mf4), "
                        "with the sidecar FILE.json, as simulate --record")
    r.add_argument("--overwrite", action="store_true", help="replace an existing --record file")
    add_xcp_run_args(r)
    r.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a bus fault at this node, repeatable (as for simulate; times in s since start)")
    add_realtime_arguments(r)
    r.set_defaults(func=cmd_run)

    b = sub.add_parser("bus-budget", help="bus load of the DBC at its default cycle times")
    b.add_argument("--dbc", type=Path, help="DBC file (default: the project's)")
    b.add_argument("--bitrate", type=int, default=500_000)
    b.add_argument("--xcp-odts", type=int, metavar="N",
                   help="add an XCP session: a DAQ list of N ODTs (CAN frames) per gateway cycle, one command per cycle")
    b.add_argument("--rate-hz", type=float, default=200.0, help="gateway cycle rate for the XCP rows")
    b.add_argument("--json", type=Path, help="write the rows and the load as JSON (- for stdout)")
    b.set_defaults(func=cmd_bus_budget)
