"""A/B of whole lockstep runs on the motor cars (the blended allocation), by CPU time: one
simulate() of a SwD 270 deg (best of 3 after a warm-up) per car and ESC, the two trees
alternating in fresh processes, 3 pairs each. The bit-for-bit check of the same runs is
`python bench/ab_trace.py OLD [NEW] --motors`.

    python bench/ab_motor_lockstep.py OLD_TREE [NEW_TREE]   (NEW: the cwd)
"""
import sys

from ab_common import add_tree_args, load1, pair_order, run_worker, trees_of, worker_prelude

RUN = worker_prelude() + r'''
import time
from rcp_gateway.lockstep.simulate import simulate
kw = dict(maneuver="sine-with-dwell", algorithm=sys.argv[3], vehicle=sys.argv[2], maneuver_params={"amplitude_deg": 270.0})
simulate(**kw)   # warm-up (numba, osqp set-up)
best = min((lambda t0: (simulate(**kw), time.process_time() - t0)[1])(time.process_time()) for _ in range(3))
print(best)
'''


def main() -> int:
    import argparse
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_tree_args(ap)
    trees = trees_of(ap.parse_args())
    print(f"load average at start: {load1():.2f}")
    for car in ("suv-in-wheel-motors", "compact-brake-blending"):
        for alg in ("yaw-rate", "lateral-force"):
            t = {"old": [], "new": []}
            for k in range(3):
                for tag in pair_order(k):
                    t[tag].append(float(run_worker(RUN, trees[tag], (car, alg), tag)))
            o, n = min(t["old"]), min(t["new"])
            print(f"{car} {alg}: simulate() CPU {o * 1e3:.0f} -> {n * 1e3:.0f} ms (ratio {n / o:.3f})", flush=True)
    print(f"load average at end: {load1():.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
