"""A/B of `compare` between two source trees, in the same minutes: old and new alternate in
subprocesses on the same tiled candump log (bench_compare's, written once by the old tree).

    python bench/ab_compare.py OLD_TREE [NEW_TREE] [--pairs 3] [--minutes 1]

Each subprocess times, in CPU time (`time.process_time`, less sensitive to other jobs than the
wall clock; the best of --reps runs) and per frame of the log: the bare python-can LogReader + cantools decode (the
bench's baseline), our read_log alone, compare with algorithm "none", and compare with both
ESCs. Prints every run, then per figure the median old -> new and the new / old ratio, and
the ratio to the bare baseline of the same run (bench_compare's figure). The compare results
themselves (LogComparison.to_dict() without its timing fields wall_s and frames_per_s, of
"none" and of both ESCs) are hashed in every run: old and new must give the same (printed
as "compare JSON: IDENTICAL", else DIFFERENT and the exit status 1)."""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile

from ab_common import add_tree_args, load_average, load1, run_pairs, trees_of, worker_prelude

RUN = worker_prelude() + r'''
import hashlib, json, time
tree, path, one, reps = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
import can, cantools
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.lockstep.compare import compare_log
from rcp_gateway.logs.reader import read_log
from rcp_gateway.wire.codec import default_dbc_path
vehicle = ControllerVehicleParams.from_toml()
both = ("yaw-rate", "lateral-force")
compare_log(one, both, vehicle=vehicle)          # warm-up: imports, first solves
db = cantools.database.load_file(str(default_dbc_path()))
def bare():
    for msg in can.LogReader(path):
        try:
            db.decode_message(msg.arbitration_id, msg.data)
        except (KeyError, ValueError):
            pass
def reading():
    for msg in read_log(path):
        pass
def digest(r):
    d = r.to_dict()
    d.pop("wall_s"); d.pop("frames_per_s")
    return hashlib.sha256(json.dumps(d, sort_keys=True, default=repr).encode()).hexdigest()[:16]
out = {}
for name, f in (("bare", bare), ("read_log", reading),
                ("none", lambda: compare_log(path, ("none",), vehicle=vehicle)),
                ("both", lambda: compare_log(path, both, vehicle=vehicle))):
    best = None
    for _ in range(reps):                       # the best of reps: other jobs only add time
        c0 = time.process_time()
        r = f()
        dt = time.process_time() - c0
        best = dt if best is None else min(best, dt)
    out[name] = best
    if name in ("none", "both"):
        out["json_" + name] = digest(r)
    if name == "both":
        out["frames"] = r.frames
print(json.dumps(out))
'''


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_tree_args(ap)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--minutes", type=float, default=1.0)
    ap.add_argument("--reps", type=int, default=3, help="each figure the best of this many (default: %(default)s)")
    args = ap.parse_args()
    trees = trees_of(args)
    with tempfile.TemporaryDirectory() as tmp:
        path, one = os.path.join(tmp, "long.log"), os.path.join(tmp, "one.log")
        make = ("import sys; sys.path[:0] = [sys.argv[1], sys.argv[1] + '/bench']\n"
                "import bench_compare\nmsgs, _ = bench_compare.record_swd()\n"
                "bench_compare.write_tiled(sys.argv[2], msgs, float(sys.argv[4]))\n"
                "bench_compare.write_tiled(sys.argv[3], msgs, 0.0)\n")
        subprocess.run([sys.executable, "-c", make, trees["old"], path, one, str(args.minutes)], check=True)

        def report(k, tag, r, _load):
            n = r["frames"]
            print(f"pair {k + 1} {tag}: " + ", ".join(f"{f} {r[f] / n * 1e6:.2f} us/frame"
                                                      for f in ("bare", "read_log", "none", "both"))
                  + f"; ratio both {r['bare'] / r['both']:.3f}, none {r['bare'] / r['none']:.3f}"
                  + f"  (load {load1():.2f})", flush=True)
        runs = run_pairs(RUN, trees, args.pairs, argv=[path, one, args.reps], report=report)
    print("\nmedians, CPU us per frame (old -> new, new/old):")
    for f in ("bare", "read_log", "none", "both"):
        o = statistics.median(r[f] / r["frames"] * 1e6 for r in runs["old"])
        n = statistics.median(r[f] / r["frames"] * 1e6 for r in runs["new"])
        print(f"  {f:9s} {o:7.2f} -> {n:7.2f}  ({n / o:.3f})")
    for f in ("both", "none"):
        o = statistics.median(r["bare"] / r[f] for r in runs["old"])
        n = statistics.median(r["bare"] / r[f] for r in runs["new"])
        print(f"  ratio to bare, {f}: {o:.3f} -> {n:.3f}")
    same = all(r["json_" + f] == runs["old"][0]["json_" + f] for f in ("none", "both")
               for r in runs["old"] + runs["new"])
    print("compare JSON (none, both; timing fields left out): " + ("IDENTICAL" if same else "DIFFERENT")
          + f" (old {runs['old'][0]['json_none']} {runs['old'][0]['json_both']}, new "
          + f"{runs['new'][0]['json_none']} {runs['new'][0]['json_both']})")
    print(f"load average now {load_average(' / ')}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
