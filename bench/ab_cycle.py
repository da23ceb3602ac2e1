"""A/B of Gateway.cycle: two checkouts, in subprocesses back to back, alternating; the median per
cycle by the wall clock (perf_counter) and in CPU time (thread_time) in a lockstep SwD 270 deg
with the lateral-force ESC (plant steps excluded, as bench_loop.measure_compute).

    git archive REV | tar -x -C /tmp/old && python bench/ab_cycle.py /tmp/old [NEW_TREE] [--pairs 3]

NEW_TREE defaults to this checkout. Not part of run.py: a tool for a behaviour-neutral change."""
import argparse, json, os, subprocess, sys
RUN = r'''
import json, sys, time
sys.path.insert(0, sys.argv[1])
import numpy as np, rcp_gateway
assert rcp_gateway.__file__.startswith(sys.argv[1])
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
ap.add_argument("old")
ap.add_argument("new", nargs="?", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ap.add_argument("--pairs", type=int, default=3)
args = ap.parse_args()
trees = {"old": os.path.abspath(args.old), "new": os.path.abspath(args.new)}
for i in range(args.pairs):
    for name in ("old", "new"):
        load = os.getloadavg()[0]
        r = json.loads(subprocess.run([sys.executable, "-c", RUN, trees[name]], capture_output=True, text=True,
                                      check=True).stdout.strip().splitlines()[-1])
        print(f"{name}: wall median {r['wall']:.1f} / intervening {r['wall_act']:.1f} us; CPU median {r['cpu']:.1f} / "
              f"intervening {r['cpu_act']:.1f} us ({r['n']} cycles, {r['na']} intervening), load {load:.2f}", flush=True)
