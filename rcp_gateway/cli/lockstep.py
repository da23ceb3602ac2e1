"""`rcp-gateway simulate` and `demo`: lockstep runs of the gateway with the plant."""
from __future__ import annotations

import contextlib
import os
import signal
import sys
from pathlib import Path

from rcp_gateway.cli.common import CliError, add_algorithm_args, write_json
from sim_plant.command_source import print_command_source
from sim_plant.maneuver_args import add_maneuver_args, maneuver_params


def cmd_simulate(args) -> int:
    from rcp_gateway.lockstep.report import format_run
    from rcp_gateway.lockstep.simulate import simulate
    from rcp_gateway.wire.faults import format_fault_summary, parse_faults
    params = maneuver_params(args)
    from sim_plant.sensors import parse_sensor_fault
    faults = parse_faults(args.fault)
    sensor_faults = tuple(parse_sensor_fault(f) for f in args.sensor_fault)
    _check_outputs(args)
    recorder = _recorder(args.record, {
        "command": "simulate", "maneuver": args.maneuver, "maneuver_params": params,
        "algorithm": args.algorithm, "shadows": list(args.shadow), "seed": args.seed,
        "vehicle": args.vehicle, "rate_hz": args.rate_hz,
        **({"faults": [str(f) for f in faults]} if faults else {}),
        **({"sensor_faults": [str(f) for f in sensor_faults]} if sensor_faults else {})},
        overwrite=args.overwrite) if args.record else None
    try:
        with _signals_raise() as stop_hook:
            # the specs as given (simulate parses them as above): the JSON keeps them as written
            result = simulate(args.maneuver, args.algorithm, shadows=tuple(args.shadow), seed=args.seed,
                              vehicle=args.vehicle, rate_hz=args.rate_hz, maneuver_params=params,
                              bus_listeners=(recorder,) if recorder else (), faults=tuple(args.fault),
                              tick_hooks=(stop_hook,), sensor_faults=tuple(args.sensor_fault))
    except BaseException as err:   # SIGINT/SIGTERM or an error: the recording is closed, not lost
        if recorder is not None:
            side = recorder.abort(type(err).__name__ if not isinstance(err, _Stopped) else err.signal_name)
            print(f"recording {args.record} closed after {recorder.count} frames, interrupted "
                  f"({side['configuration']['interrupted_by']}); sidecar {recorder.sidecar_path}", file=sys.stderr)
        if isinstance(err, _Stopped):
            return 128 + err.signum
        raise
    c = result.counters
    record_error = None
    if faults:
        for side, summary in c["faults"].items():
            if any(d["frames"] for d in summary["faults"]):
                print("\n".join(f"{side}: {line}" for line in format_fault_summary(summary).splitlines()
                                 if not line.endswith(": 0 frames")))
        print_command_source(c["plant_node"])
        _print_corruption_caught(faults, c)
    if recorder:
        # with faults the wire carries what the fault layers let through, not what the nodes sent
        bus_frames = (sum(s["wire_frames"] for s in c["faults"].values()) if faults
                      else c["plant_node"]["frames_sent"] + c["gateway"]["frames_sent"])
        side = recorder.stop(bus_frames=bus_frames,
                             interventions={k: v["count"] for k, v in result.interventions.items()})
        check = side["verification"]
        sidecar = (f"sidecar {recorder.sidecar_path}" if recorder.sidecar_error is None
                   else f"sidecar NOT written ({recorder.sidecar_error})")
        if recorder.write_error is not None:
            # the run itself is whole: its results are printed and its --json written, then the error
            record_error = (f"recording {args.record} stopped by a write error ({recorder.write_error_text}) after "
                            f"{check['frames_read_back']} readable frames; {recorder.frames_not_recorded} later frames "
                            f"not recorded; {sidecar}")
        else:
            print(f"recorded {recorder.count} frames to {args.record} (read back {check['frames_read_back']}, "
                  f"{'verified' if check['ok'] else 'NOT verified'}); {sidecar}")
            if not check["ok"]:
                raise CliError(f"recording {args.record} does not match the bus: {'; '.join(check['errors'])}")
    red = result.timing.get("redundancy")
    if red and (red["faults"] or sensor_faults):
        named = ", ".join(f"{f} at {t:.3f} s" for f, t in sorted(red["faults"].items(), key=lambda x: x[1])) or "nothing"
        print(f"gateway: analytical redundancy named {named} ({red['judged_cycles']} of {red['cycles']} cycles judged)")
    if getattr(args, "amplitude_resolved", None):
        from sim_plant.maneuver_args import describe_amplitude
        print(f"amplitude: {describe_amplitude(args.amplitude_resolved)}")
    print(format_run(result))
    if args.json:
        write_json(args.json, result.to_dict())
    if record_error:
        raise CliError(record_error)
    return 0


def _recorder(path: Path, metadata: dict | None = None, overwrite: bool = False):
    from rcp_gateway.logs.recorder import Recorder
    return Recorder(path, metadata=metadata, overwrite=overwrite)


class _Stopped(BaseException):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum
        self.signal_name = signal.Signals(signum).name


@contextlib.contextmanager
def _signals_raise():
    """SIGINT/SIGTERM end the lockstep run with _Stopped, raised by the tick hook this yields
    at the next plant tick, never inside a frame being recorded (the recording is then closed
    with every frame it counted)."""
    got: list[int] = []

    def stop(signum, frame):
        got.append(signum)

    def hook(t, node, gateway):
        if got:
            raise _Stopped(got[0])
    old = {s: signal.signal(s, stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield hook
    finally:
        for s, handler in old.items():
            signal.signal(s, handler)


def _check_outputs(args) -> None:
    """Before the run: --json and --record are different files, and neither is overwritten
    unless --overwrite (was: `--record a.log --json a.log` overwrote the recording it had
    just verified; existing files were overwritten silently)."""
    outs = [Path(p) for p in (getattr(args, "record", None), getattr(args, "json", None)) if p and str(p) != "-"]
    if len(outs) == 2 and (outs[0].resolve() == outs[1].resolve()
                           or outs[1].resolve() == Path(str(outs[0]) + ".json").resolve()):
        raise CliError(f"--json {outs[1]} would overwrite the recording or its sidecar; give another path")
    json_path = getattr(args, "json", None)
    if json_path is not None and str(json_path) != "-":
        jp = Path(json_path)
        if jp.exists() and not getattr(args, "overwrite", False):
            raise CliError(f"{jp} exists; --overwrite replaces it")
        if not os.access(jp.parent if str(jp.parent) else Path("."), os.W_OK) and jp.parent.exists():
            raise CliError(f"cannot write {jp}: {jp.parent} is not writable")


def _print_corruption_caught(faults, counters: dict) -> None:
    """For each ID a corrupt fault damaged: how many of its frames the gateway rejected by the
    E2E CRC or the alive counter (and by the other DBC rules), of how many were damaged."""
    from rcp_gateway.wire.codec import Codec
    codec = Codec()
    damaged: dict[int, int] = {}
    for i, f in enumerate(faults):
        if f.kind != "corrupt":
            continue
        n = counters["faults"]["plant"]["faults"][i]["frames"] + counters["faults"]["gateway"]["faults"][i]["frames"]
        for frame_id in (f.ids or ()):
            damaged[frame_id] = damaged.get(frame_id, 0) + (n if len(f.ids) == 1 else 0)
    by_frame = counters["gateway"]["rejected_by_frame"]
    for frame_id, n in sorted(damaged.items()):
        try:
            name = codec.frame_name(frame_id)
        except KeyError:
            continue
        crc = by_frame.get(f"0x{frame_id:03X}:bad_crc", 0)
        other = sum(v for k, v in by_frame.items() if k.startswith(f"0x{frame_id:03X}:") and not k.endswith(":bad_crc"))
        e2e = counters.get("gateway_e2e", {})
        seq = e2e.get(f"{name}:repeated", 0) + e2e.get(f"{name}:wrong_sequence", 0)
        if n:
            print(f"gateway: {name} (0x{frame_id:03X}): {n} frames corrupted, rejected {crc} by CRC + {seq} by "
                  f"alive counter = {100.0 * (crc + seq) / n:.1f} %" + (f", {other} by other DBC rules" if other else "")
                  + ("" if codec.is_protected(name) else " (frame not E2E protected)"))


def cmd_demo(args) -> int:
    from rcp_gateway.lockstep.report import DEMO_AMPLITUDES, demo
    demo(out_dir=args.out, amplitudes=tuple(args.amplitude or DEMO_AMPLITUDES), seed=args.seed,
         plot=not args.no_plot)
    return 0


def add_parsers(sub) -> None:
    s = sub.add_parser("simulate", help="one lockstep closed-loop run (no hardware, no vcan)")
    add_maneuver_args(s)
    add_algorithm_args(s)
    s.add_argument("--seed", type=int, default=0)
    s.add_argument("--rate-hz", type=float, default=200.0, help="gateway loop rate, 50-1000 Hz")
    s.add_argument("--json", type=Path, help="write the results as JSON")
    s.add_argument("--record", type=Path, help="record all bus traffic (.log candump, .asc, .blf, .trc, .csv, "
                                                "or .mf4: MDF 4, needs asammdf), with the sidecar FILE.json")
    s.add_argument("--overwrite", action="store_true", help="replace an existing --record / --json file")
    s.add_argument("--fault", action="append", default=[], metavar="SPEC",
                   help="inject a bus fault, repeatable, e.g. drop:0x0D0@2.0-2.5, delay:0x0D0:15ms@2, "
                        "flood:0x000:2000/s@1.0-1.5 (syntax: rcp_gateway/wire/faults.py, docs/reliability.md)")
    s.add_argument("--sensor-fault", action="append", default=[], metavar="SPEC",
                   help="a sensor wrong inside its range (valid frames), repeatable: "
                        "offset:yaw_rate:5deg/s@2.0, stuck:steering_wheel_angle@1.0-3.0 (sim_plant/sensors.py)")
    s.set_defaults(func=cmd_simulate)

    d = sub.add_parser("demo", help="Sine with Dwell: no control vs the yaw-rate, lateral-force and combined ESCs")
    d.add_argument("--amplitude", action="append", metavar="DEG|FACTORx",
                   help="amplitude, repeatable: degrees (270) or a factor of delta(0.3 g) (6.5x); "
                        "default: 6.5x and 270")
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--out", type=Path, default=Path("out"), help="folder for the plot and JSON (default: %(default)s)")
    d.add_argument("--no-plot", action="store_true")
    d.set_defaults(func=cmd_demo)
