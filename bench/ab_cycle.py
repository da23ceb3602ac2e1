"""A/B of Gateway.cycle: two checkouts, in subprocesses back to back, alternating; the median per
cycle by the wall clock (perf_counter) and in CPU time (thread_time) in a lockstep SwD 270 deg
with the lateral-force ESC (plant steps excluded, as bench_loop.measure_compute).

    git archive REV | tar -x -C /tmp/old && python bench/ab_cycle.py /tmp/old [NEW_TREE] [--pairs 3]

NEW_TREE defaults to this checkout. Not part of run.py: a tool for a behaviour-neutral change."""
import argparse

from ab_common import CHECKOUT, add_tree_args, run_pairs, trees_of, worker_prelude
RUN = worker_prelude() + r'''
import json, time
import numpy as np
from rcp_gateway.lockstep.simulate import simulate
wall, cpu, act = [], [], []
def hook(t, node, gw):
    if getattr(gw, "_w", False): return
    inner = gw.cycle
    def timed(now, lateness=0.0):
        c0 = time.thread_time(); t0 = time.perf_counter()
        cmd = inner(now, lateness)
        wall.append(time.perf_counter() - t0); cpu.append(time.thread_time() - c0); act.append(cmd.active)
        return cmd
    gw.cycle = timed; gw._w = True
p = {"amplitude_deg": 270.0, "duration": 10.0}
simulate("sine-with-dwell", "lateral-force", maneuver_params=p)
simulate("sine-with-dwell", "lateral-force", maneuver_params=p, tick_hooks=(hook,))
w, c, a = np.array(wall) * 1e6, np.array(cpu) * 1e6, np.array(act, bool)
print(json.dumps({"wall": float(np.median(w)), "wall_act": float(np.median(w[a])),
                  "cpu": float(np.median(c)), "cpu_act": float(np.median(c[a])), "n": len(w), "na": int(a.sum())}))
'''
ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
add_tree_args(ap, CHECKOUT)
ap.add_argument("--pairs", type=int, default=3)
args = ap.parse_args()
run_pairs(RUN, trees_of(args), args.pairs, report=lambda k, name, r, load: print(
    f"{name}: wall median {r['wall']:.1f} / intervening {r['wall_act']:.1f} us; CPU median {r['cpu']:.1f} / "
    f"intervening {r['cpu_act']:.1f} us ({r['n']} cycles, {r['na']} intervening), load {load:.2f}", flush=True))
