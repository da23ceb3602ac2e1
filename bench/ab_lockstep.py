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
import sys

from ab_common import add_tree_args, load_average, run_pairs, trees_of, worker_prelude

RUN = worker_prelude() + r'''
import json, time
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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_tree_args(ap)
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=10.0)
    args = ap.parse_args()
    print(f"load average before: {load_average()}")
    print("pair | CPU ms per simulated s, whole simulate() old -> new (ratio) | loop alone old -> new (ratio) "
          "| real-time factor (CPU) old -> new")

    def pair_done(k, got):
        a, b = got["old"], got["new"]
        print(f"{k + 1} | {a['whole_ms']:.1f} -> {b['whole_ms']:.1f} ({b['whole_ms'] / a['whole_ms']:.3f}) "
              f"| {a['loop_ms']:.1f} -> {b['loop_ms']:.1f} ({b['loop_ms'] / a['loop_ms']:.3f}) "
              f"| {a['rtf_cpu']:.1f}x -> {b['rtf_cpu']:.1f}x (wall {a['rtf']:.1f}x -> {b['rtf']:.1f}x)", flush=True)
    run_pairs(RUN, trees_of(args), args.pairs, argv=[args.runs, args.duration], pair_done=pair_done)
    print(f"load average after: {load_average()}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
