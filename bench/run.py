"""Every benchmark, one table: `python bench/run.py [--quick] [--json FILE]`.

Each figure is printed beside a baseline measured in the same run on the same machine, and
as the ratio of the two: these machines are shared and preempted, so the ratio travels
between machines and runs, the absolute figure much less.

| benchmark   | figure                                      | baseline (same run)                     |
|-------------|---------------------------------------------|-----------------------------------------|
| loop        | gateway loop lateness p50/p99/max, 200 and 1000 Hz | bare sleep loop, same schedule, concurrently |
| cycle       | Gateway.cycle min/median (all, intervening) | the cycle period (ratio = share of it)  |
| lockstep    | closed-loop real-time factor, SwD 10 s      | the plant alone, same maneuver          |
| compare     | `compare` frames/s on a tiled candump log   | bare LogReader + cantools decode        |
| allocation  | allocate() and osqp solve() median          | a 3x4 @ 4 numpy product                 |
| plant       | real-time factor (CPU), open loop and 5 ms slices | real time (1 s per s)             |
| xcp         | 200 Hz loop lateness p99 and Gateway.cycle median with a 4-ODT DAQ list | same without XCP |

The individual scripts (bench_*.py) print more detail; this one imports their measure().
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import bench_allocation  # noqa: E402
import bench_compare  # noqa: E402
import bench_lockstep  # noqa: E402
import bench_loop  # noqa: E402
import bench_plant  # noqa: E402
import bench_xcp  # noqa: E402

FULL = {"loop_s": 10.0, "cycle_s": 10.0, "lockstep_runs": 3, "compare_min": 10.0, "alloc_n": 20000, "plant_reps": 7,
        "xcp_s": 10.0, "xcp_reps": 3}
QUICK = {"loop_s": 3.0, "cycle_s": 6.0, "lockstep_runs": 1, "compare_min": 1.0, "alloc_n": 3000, "plant_reps": 2,
         "xcp_s": 3.0, "xcp_reps": 1}


def machine() -> dict:
    model = "?"
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return {"nproc": os.cpu_count(), "cpu": model, "python": platform.python_version(),
            "platform": platform.platform(), "loadavg_start": _loadavg()}


def _loadavg():
    try:
        return tuple(float(x) for x in open("/proc/loadavg").read().split()[:3])
    except OSError:
        return None


def run(sizes: dict, progress=print) -> tuple[list[dict], dict]:
    rows, raw = [], {}

    def row(bench, figure, value, unit, baseline, baseline_what, ratio=None):
        rows.append({"benchmark": bench, "figure": figure, "value": value, "unit": unit,
                     "baseline": baseline, "baseline_what": baseline_what,
                     "ratio": ratio if ratio is not None else (value / baseline if baseline else float("nan"))})

    # loop timing first: the figure most sensitive to what else runs; each rate without and
    # with --realtime (gc frozen and off, SCHED_FIFO where permitted: both loops set up so)
    for rate in (200.0, 1000.0):
        for rt in (False, True):
            tag, base = (" --realtime", "bare sleep loop, --realtime") if rt else ("", "bare sleep loop")
            progress(f"loop timing {rate:g} Hz{tag}, {sizes['loop_s']:g} s ...")
            r = raw[f"loop_{rate:g}{'_rt' if rt else ''}"] = bench_loop.measure_loop(rate, sizes["loop_s"], realtime=rt)
            for q in ("p50", "p99", "max"):
                k = f"lateness_{q}_ms"
                row("loop", f"{rate:g} Hz{tag} lateness {q}", r["gateway"][k], "ms", r["bare"][k], base)
            row("loop", f"{rate:g} Hz{tag} overruns", r["gateway"]["overruns"], "cycles", r["bare"]["overruns"], base)
        plain, rtd = raw[f"loop_{rate:g}"]["gateway"], raw[f"loop_{rate:g}_rt"]["gateway"]
        for q in ("p99", "max"):
            k = f"lateness_{q}_ms"
            row("loop", f"{rate:g} Hz lateness {q}, --realtime", rtd[k], "ms", plain[k], "same loop without --realtime")

    progress(f"cycle compute, lockstep SwD {sizes['cycle_s']:g} s ...")
    c = raw["cycle"] = bench_loop.measure_compute(duration=sizes["cycle_s"])
    for label, key in (("min", "min_us"), ("median", "median_us"), ("median intervening", "active_median_us")):
        if key in c:
            row("cycle", f"Gateway.cycle {label}", c[key], "us", 5000.0, "5 ms period (200 Hz)")
    if "active_median_us" in c:
        row("cycle", "Gateway.cycle median intervening", c["active_median_us"], "us", 1000.0, "1 ms period (1000 Hz)")

    progress(f"lockstep, best of {sizes['lockstep_runs']} ...")
    lk = raw["lockstep"] = bench_lockstep.measure("lateral-force", sizes["lockstep_runs"], 10.0)
    row("lockstep", "closed loop SwD 10 s, real-time factor", lk["loop_rtf"], "x", lk["plant_rtf"], "plant alone")
    row("lockstep", "closed loop SwD 10 s, real-time factor (CPU)", lk["loop_rtf_cpu"], "x", lk["plant_rtf_cpu"],
        "plant alone, CPU")
    row("lockstep", "closed loop, in-process bus", lk["loop_rtf"], "x", lk["loop_virtual_rtf"],
        "same loop on python-can virtual")

    progress(f"compare, {sizes['compare_min']:g} min log ...")
    cp = raw["compare"] = bench_compare.measure(sizes["compare_min"])
    row("compare", "compare, both ESCs", cp["compare_fps"], "frames/s", cp["bare_fps"], "bare LogReader+cantools")
    row("compare", "compare, algorithm none", cp["pipeline_fps"], "frames/s", cp["bare_fps"], "bare LogReader+cantools")

    progress(f"allocation, {sizes['alloc_n']} calls ...")
    al = raw["allocation"] = bench_allocation.measure(sizes["alloc_n"])
    for label, key in (("allocate() qp median", "qp_median_us"), ("allocate() qp p99", "qp_p99_us"),
                       ("osqp solve() median", "osqp_median_us"), ("allocate() rule median", "rule_median_us")):
        base = al["baseline_p99_us"] if key.endswith("p99_us") else al["baseline_median_us"]
        row("allocation", label, al[key], "us", base, "numpy 3x4 @ 4")
    if "osqp_ext_median_us" in al:   # the call allocate() makes (the row above: osqp's Python wrapper)
        row("allocation", "osqp compiled solve() median", al["osqp_ext_median_us"], "us",
            al["baseline_median_us"], "numpy 3x4 @ 4")
    row("allocation", "allocate() qp median", al["qp_median_us"], "us", 5000.0, "5 ms period (200 Hz)")
    row("allocation", "blended step() median (in-wheel motors)", al["blend_median_us"], "us",
        al["baseline_median_us"], "numpy 3x4 @ 4")

    progress(f"plant, best of {sizes['plant_reps']} ...")
    pl = raw["plant"] = bench_plant.measure(sizes["plant_reps"])
    row("plant", "open loop 10 s SwD, real-time factor (CPU)", pl["open_loop_rtf_cpu"], "x", 1.0, "real time")
    row("plant", "5 ms slices, real-time factor (CPU)", pl["sliced_rtf_cpu"], "x", 1.0, "real time")
    row("plant", "5 ms slices, real-time factor (wall)", pl["sliced_rtf_wall"], "x", 1.0, "real time")

    progress(f"xcp, loop {sizes['xcp_s']:g} s per mode, cycle best of {sizes['xcp_reps']} ...")
    xc = raw["xcp"] = bench_xcp.measure(sizes["xcp_s"], sizes["cycle_s"], sizes["xcp_reps"])
    off = xc["loop_off"]["gateway"]
    for mode in ("idle", "daq"):
        g = xc[f"loop_{mode}"]["gateway"]
        for q in ("p99", "max"):
            k = f"lateness_{q}_ms"
            row("xcp", f"200 Hz lateness {q}, XCP {mode}", g[k], "ms", off[k], "same loop without XCP")
    row("xcp", "Gateway.cycle median, 4-ODT DAQ", xc["cycle_daq"]["median_us"], "us", xc["cycle_off"]["median_us"],
        "same without XCP")
    row("xcp", "XCP service per cycle, median", xc["cycle_daq"]["xcp_median_us"], "us", 5000.0, "5 ms period (200 Hz)")
    return rows, raw


def _fmt(v) -> str:
    if isinstance(v, int):
        return str(v)
    if v != v:
        return "-"
    a = abs(v)
    return f"{v:.0f}" if a >= 1000 else f"{v:.1f}" if a >= 10 else f"{v:.3f}" if a >= 0.01 else f"{v:.2g}"


def format_table(rows: list[dict]) -> str:
    head = ("benchmark", "figure", "value", "baseline (same run)", "ratio")
    lines = [(r["benchmark"], r["figure"], f"{_fmt(r['value'])} {r['unit']}",
              f"{_fmt(r['baseline'])} {r['unit'] if r['unit'] not in ('x',) else 'x'} ({r['baseline_what']})",
              _fmt(r["ratio"])) for r in rows]
    widths = [max(len(h), *(len(line[i]) for line in lines)) for i, h in enumerate(head)]
    out = ["| " + " | ".join(h.ljust(w) for h, w in zip(head, widths)) + " |",
           "|" + "|".join("-" * (w + 2) for w in widths) + "|"]
    out += ["| " + " | ".join(c.ljust(w) for c, w in zip(line, widths)) + " |" for line in lines]
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="short runs (about a minute), for a smoke test")
    ap.add_argument("--json", help="also write the rows, raw figures and machine to this file")
    args = ap.parse_args(argv)
    sizes = QUICK if args.quick else FULL
    info = machine()
    t0 = time.perf_counter()
    rows, raw = run(sizes, progress=lambda s: print(s, file=sys.stderr, flush=True))
    info["loadavg_end"] = _loadavg()
    info["wall_s"] = round(time.perf_counter() - t0, 1)
    print(f"machine: {info['nproc']} CPUs, {info['cpu']}, Python {info['python']}, "
          f"load average {info['loadavg_start']} at start, {info['loadavg_end']} at end; "
          f"{'quick' if args.quick else 'full'} run, {info['wall_s']:.0f} s")
    print(format_table(rows))
    rt = raw.get("loop_200_rt", {}).get("realtime")
    if rt:
        print(f"--realtime in the loop rows: {rt}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"machine": info, "sizes": sizes, "rows": rows, "raw": raw}, f, indent=2, default=str)
            f.write("\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
