"""A/B of the lockstep closed loop: two source trees, alternating, in subprocesses.

    python bench/ab_lockstep.py OLD_TREE [NEW_TREE] [--pairs 3] [--runs 3] [--duration 10]

Each subprocess imports one tree, warms up (numba compile, DBC load), then runs `simulate()`
of a Sine with Dwell 270 deg with the lateral-force ESC `--runs` times and reports the best
CPU time (`time.process_time`) per simulated second, of the whole `simulate()` call and of
the loop alone (`timing["cpu_s"]`, what bench_lockstep's real-time factor measures), and
the real-time factors. Old and new alternate (old, new, old, new, ...) so that both see the
same minutes of a shared machine; the ratios new / old are printed per pair.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

RUN = r'''
import json, sys, time
sys.path.insert(0, sys.argv[1])
import rcp_gateway
assert rcp_gateway.__file__.startswith(sys.argv[1]), rcp_gateway.__file__
from rcp_gateway.lockstep.simulate import simulate
runs, duration = int(sys.argv[2]), float(sys.argv[3])
kw = dict(maneuver="sine-with-dwell", algorithm="lateral-force",
          maneuver_params={"amplitude_deg": 270.0, "duration": duration})
simulate(**kw)   # warm-up
whole, loop, rtf, rtf_cpu = [], [], [], []
for seed in range(runs):
    c0 = time.process_time()
    r = simulate(seed=seed, **kw)
    c = time.process_time() - c0
    sim = r.timing["simulated_s"]
    whole.append(c / sim); loop.append(r.timing["cpu_s"] / sim)
    rtf.append(r.timing["real_time_factor"]); rtf_cpu.append(r.timing["real_time_factor_cpu"])
print(json.dumps({"whole_ms": 1e3 * min(whole), "loop_ms": 1e3 * min(loop),
                  "rtf": max(rtf), "rtf_cpu": max(rtf_cpu)}))
'''


def run(tree: str, runs: int, duration: float) -> dict:
    p = subprocess.run([sys.executable, "-c", RUN, tree, str(runs), str(duration)],
                       capture_output=True, text=True)
    if p.returncode:
        sys.exit(f"{tree} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("old")
    ap.add_argument("new", nargs="?", default=os.getcwd())
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    old, new = os.path.abspath(args.old), os.path.abspath(args.new)
    print(f"load average before: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("pair | CPU ms per simulated s, whole simulate() old -> new (ratio) | loop alone old -> new (ratio) "
          "| real-time factor (CPU) old -> new")
    for k in range(args.pairs):
        a = run(old, args.runs, args.duration)
        b = run(new, args.runs, args.duration)
        print(f"{k + 1} | {a['whole_ms']:.1f} -> {b['whole_ms']:.1f} ({b['whole_ms'] / a['whole_ms']:.3f}) "
              f"| {a['loop_ms']:.1f} -> {b['loop_ms']:.1f} ({b['loop_ms'] / a['loop_ms']:.3f}) "
              f"| {a['rtf_cpu']:.1f}x -> {b['rtf_cpu']:.1f}x (wall {a['rtf']:.1f}x -> {b['rtf']:.1f}x)", flush=True)
    print(f"load average after: {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
