"""Where the time goes: cProfile of the three hot paths, grouped by area.

    python bench/profile_paths.py [--path lockstep|compare|allocation|all] [--top 25]

- lockstep: one `simulate()` of a 10 s Sine with Dwell 270 deg, lateral-force ESC;
- compare: `compare_log` with both ESCs on a 1 min tiled candump log (bench_compare's);
- allocation: 5000 `ControlAllocator.allocate()` calls (bench_allocation's sequence).

Prints, per path, the share of the profiled time (own time, "tottime"; a builtin's or the standard library's own time is charged
to its callers) by area (the
module's package: codec/cantools, python-can bus, snapshot, controllers, allocation/osqp,
plant, ...) and the top functions by own time. cProfile adds a cost per Python call, so
it over-weights code made of many small calls; the shares are for finding the cost, the
figures in bench/run.py are the measurement.
"""
from __future__ import annotations

import argparse
import cProfile
import os
import pstats
import sys
import tempfile
from collections import defaultdict

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

# (substring of the file path or function name, area) -- first match wins
AREAS = (
    ("cantools", "cantools (per-frame decode/encode)"),
    ("bitstruct", "cantools (per-frame decode/encode)"),
    ("wire/layout", "codec (compiled layout)"),
    ("<layout", "codec (compiled layout)"),     # the functions wire/layout.py generates (their file name)
    ("wire/codec", "codec"),
    ("wire/dbc", "codec"),
    ("/can/", "python-can (bus, Message, LogReader)"),
    ("lockstep_bus", "in-process bus"),
    ("runtime/snapshot", "snapshot + plausibility"),
    ("runtime/plausibility", "snapshot + plausibility"),
    ("runtime/gateway", "gateway cycle (own code)"),
    ("runtime/redundancy", "redundancy check"),
    ("runtime/e2e", "E2E check, bus health"),
    ("runtime/bushealth", "E2E check, bus health"),
    ("runtime/", "clock, ratekeeper"),
    ("algorithms/allocation", "allocation (own code)"),
    ("osqp", "osqp"),
    ("scipy", "osqp"),
    ("numpy", "numpy"),
    ("algorithms/interface", "input screening (interface.py)"),
    ("algorithms/controllers", "controllers"),
    ("algorithms/reference", "controllers"),
    ("algorithms/interventions", "intervention counting"),
    ("sim_plant/", "plant (node, sensors, kernel)"),
    ("logs", "log reading"),
    ("compare", "compare (own code)"),
    ("simulate", "lockstep harness"),
    ("lockstep/", "lockstep harness"),
    ("evaluation", "evaluation"),
)


GENERIC = "generic"     # builtins and the standard library: charged to whoever called them


def _within_package(key: str) -> str:
    """The path from the package on ("/can/bus.py", "/rcp_gateway/runtime/gateway.py"), so a
    checkout's own folder name (/work/wt-runtime/...) cannot match an area's needle."""
    for root in ("site-packages/", "/rcp_gateway/", "/sim_plant/", "/bench/"):
        at = key.rfind(root)
        if at >= 0:
            return "/" + key[at + len(root):] if root == "site-packages/" else key[at:]
    return key


def area_of(filename: str, func: str) -> str:
    key = f"{filename}:{func}".replace("\\", "/")
    if filename == "~" or "/lib/python3" in key and "site-packages" not in key or key.startswith("<"):
        return GENERIC
    key = _within_package(key)
    for needle, area in AREAS:
        if needle in key:
            return area
    return "other"


def summarize(prof: cProfile.Profile, top: int) -> tuple[list[tuple[str, float]], list[tuple[str, float, int]], float]:
    """Own time by area; the own time of builtins and stdlib functions (dict methods,
    isinstance, copy.deepcopy, queue.get, ...) is charged to their callers' areas in
    proportion to the time spent under each caller, recursively."""
    st = pstats.Stats(prof)
    stats = st.stats
    total = sum(v[2] for v in stats.values())
    by_area: dict[str, float] = defaultdict(float)

    def charge(func, amount: float, depth: int = 0) -> None:
        area = area_of(func[0], func[2])
        callers = stats[func][4] if func in stats else {}
        if area != GENERIC or depth > 20 or not callers:
            by_area[area if area != GENERIC else "builtins/stdlib (no caller)"] += amount
            return
        weights = {c: v[3] for c, v in callers.items()}      # cumulative time under each caller
        wsum = sum(weights.values()) or 1.0
        for c, w in weights.items():
            charge(c, amount * w / wsum, depth + 1)

    funcs = []
    for func, (cc, nc, tt, ct, callers) in stats.items():
        charge(func, tt)
        fn, line, name = func
        funcs.append((f"{os.path.relpath(fn) if fn.startswith('/') else fn}:{line}({name})", tt, nc))
    funcs.sort(key=lambda r: -r[1])
    areas = sorted(by_area.items(), key=lambda kv: -kv[1])
    return [(a, t / total) for a, t in areas], [(f, t / total, n) for f, t, n in funcs[:top]], total


def profile_lockstep():
    from rcp_gateway.lockstep.simulate import simulate
    params = {"amplitude_deg": 270.0, "duration": 10.0}
    simulate("sine-with-dwell", "lateral-force", maneuver_params=params)    # warm-up: numba, imports
    prof = cProfile.Profile()
    prof.enable()
    simulate("sine-with-dwell", "lateral-force", maneuver_params=params)
    prof.disable()
    return prof


def profile_compare():
    import bench_compare
    from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
    from rcp_gateway.lockstep.compare import compare_log
    msgs, _ = bench_compare.record_swd()
    with tempfile.TemporaryDirectory() as tmp:
        path = os.path.join(tmp, "long.log")
        bench_compare.write_tiled(path, msgs, 1.0)
        vehicle = ControllerVehicleParams.from_toml()
        compare_log(path, ("yaw-rate", "lateral-force"), vehicle=vehicle)     # warm-up
        prof = cProfile.Profile()
        prof.enable()
        compare_log(path, ("yaw-rate", "lateral-force"), vehicle=vehicle)
        prof.disable()
    return prof


def profile_allocation():
    import bench_allocation
    from rcp_gateway.algorithms import ControlAllocator, ControllerVehicleParams
    alloc = ControlAllocator(ControllerVehicleParams.from_toml())
    bench_allocation.run_sequence(alloc, 100)                    # warm-up: the lazy osqp setup
    prof = cProfile.Profile()
    prof.enable()
    bench_allocation.run_sequence(alloc, 5000, seed=1)
    prof.disable()
    return prof


PATHS = {"lockstep": profile_lockstep, "compare": profile_compare, "allocation": profile_allocation}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--path", default="all", choices=("all", *PATHS))
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    for name in PATHS if args.path == "all" else (args.path,):
        prof = PATHS[name]()
        areas, funcs, total = summarize(prof, args.top)
        print(f"\n== {name}: {total:.2f} s profiled (own time; cProfile overhead included)")
        print("| area | share of own time |\n|---|---|")
        for a, share in areas:
            if share >= 0.005:
                print(f"| {a} | {share:.1%} |")
        print(f"\ntop {args.top} functions by own time:")
        for f, share, n in funcs:
            print(f"  {share:6.1%}  {n:>9} calls  {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
