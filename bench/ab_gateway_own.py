"""A/B of the gateway's own cost per cycle: Gateway.cycle minus the active controller's step
(whose code is another helper's), two checkouts in subprocesses, alternating. Lockstep SwD
270 deg with the lateral-force ESC (plant steps excluded); per cycle by the wall clock
(perf_counter) and in CPU time (thread_time); medians over the run's 2001 cycles.

    git archive REV | tar -x -C /tmp/old && python bench/ab_gateway_own.py /tmp/old [NEW_TREE] [--pairs 3]

Not part of run.py: a tool for a behaviour-neutral change of rcp_gateway/runtime."""
import argparse, statistics

from ab_common import CHECKOUT, add_tree_args, run_pairs, trees_of, worker_prelude
RUN = worker_prelude() + r'''
import json, time
import numpy as np
from rcp_gateway.lockstep.simulate import simulate
wall, cpu, cwall, ccpu = [], [], [], []
def hook(t, node, gw):
    if getattr(gw, "_w", False): return
    inner, step = gw.cycle, gw.controller.step
    def timed_step(inputs, dt):
        c0 = time.thread_time(); t0 = time.perf_counter()
        cmd = step(inputs, dt)
        cwall[-1] += time.perf_counter() - t0; ccpu[-1] += time.thread_time() - c0
        return cmd
    def timed(now, lateness=0.0):
        cwall.append(0.0); ccpu.append(0.0)
        c0 = time.thread_time(); t0 = time.perf_counter()
        cmd = inner(now, lateness)
        wall.append(time.perf_counter() - t0); cpu.append(time.thread_time() - c0)
        return cmd
    gw.cycle = timed; gw.controller.step = timed_step; gw._w = True
p = {"amplitude_deg": 270.0, "duration": 10.0}
simulate("sine-with-dwell", "lateral-force", maneuver_params=p)
simulate("sine-with-dwell", "lateral-force", maneuver_params=p, tick_hooks=(hook,))
w, c = (np.array(wall) - np.array(cwall)) * 1e6, (np.array(cpu) - np.array(ccpu)) * 1e6
print(json.dumps({"wall": float(np.median(w)), "cpu": float(np.median(c)),
                  "cycle": float(np.median(wall)) * 1e6, "n": len(w)}))
'''
ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
add_tree_args(ap, CHECKOUT)
ap.add_argument("--pairs", type=int, default=3)
args = ap.parse_args()
res = run_pairs(RUN, trees_of(args), args.pairs, report=lambda k, name, r, load: print(
    f"{name}: own (cycle - controller step) median wall {r['wall']:.1f} us, CPU {r['cpu']:.1f} us; "
    f"whole cycle median {r['cycle']:.1f} us ({r['n']} cycles), load {load:.2f}", flush=True))
o, n = (statistics.median(x["cpu"] for x in res[k]) for k in ("old", "new"))
print(f"median of the runs' CPU medians: old {o:.1f} us, new {n:.1f} us, new/old {n / o:.3f}")
