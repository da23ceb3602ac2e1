"""The study subcommands of `rcp-gateway`: sweep, study delay, worst-case, report.

Registered by `rcp_gateway.cli.main.build_parser` through `add_parsers(sub)`; errors are
ValueError (one line on stderr, exit status 2, as every command).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def _workers(v: str) -> int:
    n = int(v)
    if n < 1:
        raise argparse.ArgumentTypeError("must be >= 1")
    return n


def _write(path: Path | None, data: dict) -> None:
    if path:
        from rcp_gateway.studies.sweep import plain
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        Path(path).write_text(json.dumps(data, indent=2, default=plain) + "\n")
        print(f"wrote {path}")


def _progress(args):
    from rcp_gateway.studies.sweep import stderr_sweep_progress
    return None if args.quiet else stderr_sweep_progress()


def cmd_sweep(args) -> int:
    from rcp_gateway.studies.sweep import format_table, load_sweep, run_sweep, to_csv
    sweep = load_sweep(args.config)
    n = len(sweep.points)
    where = f"Dask cluster {args.scheduler}" if args.scheduler else f"{args.workers} local worker(s)"
    print(f"sweep {sweep.source}: {n} points x {len(sweep.algorithms)} algorithms = {n * len(sweep.algorithms)} "
          f"runs on {where}", file=sys.stderr)
    try:
        data = run_sweep(sweep, workers=args.workers, scheduler=args.scheduler, progress=_progress(args))
    except RuntimeError as e:
        raise ValueError(str(e)) from None
    print(format_table(data))
    ex = data["execution"]
    print(f"{ex['runs']} runs in {ex['wall_s']:.1f} s ({ex['executor']})")
    _write(args.json, data)
    if args.csv:
        Path(args.csv).parent.mkdir(parents=True, exist_ok=True)
        Path(args.csv).write_text(to_csv(data))
        print(f"wrote {args.csv}")
    return 1 if any(r.get("error") for r in data["rows"]) else 0


def _floats(v: str) -> tuple[float, ...]:
    try:
        out = tuple(float(x) for x in v.split(",") if x.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated numbers, got {v!r}") from None
    if not out:
        raise argparse.ArgumentTypeError("empty list")
    return out


def cmd_study_delay(args) -> int:
    from rcp_gateway.studies.delay import format_delay_table, run_delay_study
    cases = tuple(c.strip() for c in args.cases.split(",") if c.strip())
    from sim_plant.maneuvers import make_maneuver
    make_maneuver("sine-with-dwell", amplitude_deg=args.amplitude_deg)   # bad values: one line now, not an ERROR per row
    data = run_delay_study(args.delays_ms, cases, amplitude_deg=args.amplitude_deg, seed=args.seed,
                           workers=args.workers, scheduler=args.scheduler, progress=_progress(args))
    print(format_delay_table(data))
    print(f"{data['execution']['runs']} runs in {data['execution']['wall_s']:.1f} s")
    _write(args.json, data)
    if args.plot:
        from rcp_gateway.studies.plots import plot_delay
        print(f"wrote {plot_delay(data, args.plot)}")
    return 0


def cmd_study_equal_brake(args) -> int:
    from rcp_gateway.studies.equal_brake import equal_brake, format_equal_brake
    from sim_plant.maneuver_args import describe_amplitude, resolve_amplitude
    amp = resolve_amplitude(args.amplitude, args.vehicle)
    progress = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    data = equal_brake(args.reference, args.scaled, amplitude_deg=amp["amplitude_deg"], seed=args.seed,
                       vehicle=args.vehicle, mu=args.mu, tolerance=args.tolerance / 100.0,
                       progress=progress)
    data["amplitude"] = amp
    print(f"amplitude: {describe_amplitude(amp)}")
    print(format_equal_brake(data))
    _write(args.json, data)
    return 0 if data["converged"] else 1


def cmd_study_claims(args) -> int:
    from rcp_gateway.studies.claims import DEFAULT_ROADS, claims_study, format_claims
    roads = {k: DEFAULT_ROADS[k] for k in args.roads.split(",")} if args.roads else None
    progress = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    data = claims_study(tuple(a.strip() for a in args.amplitudes.split(",")), roads, args.seeds,
                        args.vehicle, args.workers, args.max_runs, progress)
    print(format_claims(data))
    _write(args.json, data)
    return 0


def cmd_study_allocation(args) -> int:
    from rcp_gateway.studies.allocation import allocation_study, format_study
    progress = None if args.quiet else (lambda line: print(line, file=sys.stderr))
    data = allocation_study(tuple(args.grid), amplitude_deg=args.amplitude_deg,
                            progress=progress or (lambda line: None))
    print(format_study(data))
    _write(args.json, data)
    return 0


def cmd_worst_case(args) -> int:
    from rcp_gateway.studies.worst_case import (Bounds, decode, format_worst_case, steering_table,
                                                worst_case_study)
    algorithms = ("yaw-rate", "lateral-force") if args.algorithm == "both" else (args.algorithm,)
    bounds = Bounds(angle_max_deg=args.angle_max_deg, rate_max_dps=args.rate_max_dps)
    data = worst_case_study(algorithms, budget=args.budget, starts=args.starts, local=args.local,
                            seed=args.seed, bounds=bounds, workers=args.workers, progress=_progress(args))
    print(format_worst_case(data))
    _write(args.json, data)
    if args.steering_csv:
        a = algorithms[0]
        Path(args.steering_csv).write_text(steering_table(decode(data["searches"][a]["best"]["x"], bounds)))
        print(f"wrote {args.steering_csv} (the worst case for {a}; "
              f"rcp-gateway simulate --maneuver csv --steering-csv {args.steering_csv})")
    if args.plot:
        from rcp_gateway.studies.plots import plot_worst_case
        print(f"wrote {plot_worst_case(data, args.plot)}")
    return 0


def cmd_report(args) -> int:
    from rcp_gateway.studies.report_html import write_report
    out = write_report(args.input, args.html, interactive=args.interactive)
    print(f"wrote {out}")
    return 0


def add_parsers(sub) -> None:
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument("--workers", type=_workers, default=1,
                        help="local worker processes (default: %(default)s; the machine has "
                             f"{os.cpu_count()} cores)")
    common.add_argument("--quiet", action="store_true", help="no progress lines on stderr")

    s = sub.add_parser("sweep", parents=[common],
                       help="a grid or seeded random sample of closed-loop runs, both algorithms per point",
                       description="Run a parameter sweep (TOML config: see rcp_gateway/studies/*.toml and "
                                   "docs/studies.md) and print one table; CSV and JSON on request.")
    s.add_argument("config", help="sweep config (TOML), or the name of a shipped example "
                                  "(robustness, allocation-weights, split-mu)")
    s.add_argument("--scheduler", metavar="ADDRESS",
                   help="run on this Dask scheduler (e.g. tcp://host:8786) instead of local processes; "
                        "needs pip install 'rcp-gateway[cluster]'")
    s.add_argument("--json", type=Path, help="write config, points, rows and timing as JSON")
    s.add_argument("--csv", type=Path, help="write the results table as CSV")
    s.set_defaults(func=cmd_sweep)

    st = sub.add_parser("study", help="the thesis' studies (delay: Table 3.2, equal-brake: Table 3.5)")
    ssub = st.add_subparsers(dest="study", required=True)
    d = ssub.add_parser("delay", parents=[common],
                        help="added yaw-rate and force sensor delays (thesis Table 3.2)",
                        description="Sine with Dwell with added sensor delays for both ESCs: where does "
                                    "each stop passing FMVSS 126?")
    d.add_argument("--delays-ms", type=_floats, default=(0.0, 20.0, 40.0, 60.0, 80.0, 100.0),
                   help="comma-separated added delays in ms (default: 0,20,40,60,80,100)")
    d.add_argument("--cases", default="imu,hub,both",
                   help="which sensors get the delay: imu (yaw rate), hub (forces), both (default: %(default)s)")
    d.add_argument("--amplitude-deg", type=float, default=270.0)
    d.add_argument("--seed", type=int, default=0)
    d.add_argument("--scheduler", metavar="ADDRESS", help="run on this Dask scheduler")
    d.add_argument("--json", type=Path, help="write the table as JSON")
    d.add_argument("--plot", type=Path, help="write a PNG of the results per delay")
    d.set_defaults(func=cmd_study_delay)

    sw = argparse.ArgumentParser(add_help=False)     # Sine-with-Dwell studies of one vehicle
    sw.add_argument("--vehicle", default="suv-thesis", help="vehicle file name or path (default: %(default)s)")
    sw.add_argument("--json", type=Path, help="write the result as JSON")
    e = ssub.add_parser("equal-brake", parents=[common, sw],
                        help="scale one controller's gain to the other's total brake input (thesis Table 3.5)",
                        description="Scale one documented gain of one controller until the pair's total "
                                    "brake input in the Sine with Dwell agrees within --tolerance, then "
                                    "print every metric side by side. Exit 1 if it did not converge.")
    e.add_argument("--amplitude", default="270", metavar="DEG|FACTORx",
                   help="degrees (270) or a factor of delta(0.3 g) (6.5x) (default: %(default)s)")
    e.add_argument("--reference", default="yaw-rate", help="runs at its calibrated gains (default: %(default)s)")
    e.add_argument("--scaled", default="lateral-force",
                   help="its gain is scaled: lateral-force force_gain, combined moment_gain, yaw-rate kp "
                        "(default: %(default)s)")
    e.add_argument("--tolerance", type=float, default=2.0, help="percent (default: %(default)s)")
    e.add_argument("--seed", type=int, default=0)
    e.add_argument("--mu", type=float, help="road friction (default: the vehicle file's)")
    e.set_defaults(func=cmd_study_equal_brake)

    c = ssub.add_parser("claims", parents=[common, sw],
                        help="share of sweep points where each thesis claim holds (equal brake input)",
                        description="Sine with Dwell over amplitudes, roads and seeds; the force-based ESCs "
                                    "at the yaw-rate ESC's brake input; the share of points where each claim "
                                    "of the thesis holds (rcp_gateway/studies/claims.py).")
    c.add_argument("--amplitudes", default="4x,5x,6x,6.5x,7x,7.5x,270",
                   help="comma-separated, degrees or factors of delta(0.3 g) (default: %(default)s)")
    c.add_argument("--roads", default="dry,wet", help="dry (mu 1.0), wet (mu 0.6) (default: %(default)s)")
    c.add_argument("--seeds", type=int, default=10, help="sensor-noise seeds per point (default: %(default)s)")
    c.add_argument("--max-runs", type=int, default=10, help="equal-brake search runs per gain (default: %(default)s)")
    c.set_defaults(func=cmd_study_claims)

    a = ssub.add_parser("allocation", parents=[common],
                        help="SAE 2013-01-0712: fixed vs dynamic allocation weights, brakes + in-wheel machines",
                        description="Sine with Dwell 80 km/h on the in-wheel-motor SUV: a grid of fixed "
                                    "brake / machine weights and the dynamic weights, the SAE criteria of "
                                    "each, the best fixed point and the dynamic one beside the paper's "
                                    "Table 2; plus brakes only (rcp_gateway/studies/allocation.py).")
    a.add_argument("--grid", type=_floats, default=(0.1, 0.3, 0.5, 0.7, 0.9),
                   help="comma-separated fixed weights for both actuator types (default: 0.1,0.3,0.5,0.7,0.9)")
    a.add_argument("--amplitude-deg", type=float, default=150.0)
    a.add_argument("--json", type=Path, help="write every point and the comparison as JSON")
    a.set_defaults(func=cmd_study_allocation)

    w = sub.add_parser("worst-case", parents=[common],
                       help="search the steering input that is worst for a controller (thesis chapter 5)",
                       description="Maximise a cost of roll angle, sideslip angle and yaw-rate error over a "
                                   "generalised Sine-with-Dwell steering input (bounded angle and rate), "
                                   "then run the other controller on the same input.")
    w.add_argument("--algorithm", choices=("yaw-rate", "lateral-force", "both"), default="yaw-rate")
    w.add_argument("--budget", type=_workers, default=60,
                   help="closed-loop runs per search, starts included (default: %(default)s; ~2-5 s each)")
    w.add_argument("--starts", type=_workers, default=6,
                   help="start points: the SwD plus a seeded Latin hypercube sample (default: %(default)s)")
    w.add_argument("--local", type=int, default=2, help="Nelder-Mead searches from the best starts (default: 2)")
    w.add_argument("--seed", type=int, default=0, help="seed of the start sample")
    w.add_argument("--angle-max-deg", type=float, default=270.0, help="steering angle bound (default: 270)")
    w.add_argument("--rate-max-dps", type=float, default=1200.0, help="steering rate bound (default: 1200 deg/s)")
    w.add_argument("--json", type=Path, help="write searches, cross evaluations and histories as JSON")
    w.add_argument("--steering-csv", type=Path, help="write the worst input as a steering table (CSV)")
    w.add_argument("--plot", type=Path, help="write a PNG: the worst inputs and the responses")
    w.set_defaults(func=cmd_worst_case)

    r = sub.add_parser("report", help="a self-contained HTML report of any JSON the tool writes")
    r.add_argument("input", type=Path, help="JSON of simulate, demo, compare, sweep, a study, worst-case, bus-budget, "
                                            "replay, map-check, run, a recording's sidecar, sim-plant run/characterize")
    r.add_argument("--html", type=Path, help="output file (default: the input with .html)")
    r.add_argument("--interactive", action="store_true",
                   help="time histories of simulate/demo JSON as zoomable plotly figures with one hover for every "
                        "trace (still one self-contained file, ~5 MB: plotly.js inlined); needs the extra "
                        "'interactive' (plotly)")
    r.set_defaults(func=cmd_report)
