"""Bit-exact A/B of two source trees on the motor cars (the blended allocation): lockstep runs of
suv-in-wheel-motors and compact-brake-blending under the three ESCs: every frame on the lockstep
bus (id + bytes + timestamp, so the 0x3A0 pressure and 0x3A1 motor-torque commands), every truth
and gateway array (raw bytes: the command arrays among them), and the run JSON without timing,
hashed per run. bench/ab_trace.py's machinery with motor-car cases (ab_trace has one).

    python bench/ab5_alloc_lockstep.py OLD_TREE [NEW_TREE]   (NEW: the cwd)
    python bench/ab5_alloc_lockstep.py OLD_TREE [NEW_TREE] --time   (timing instead: simulate() CPU time)

Prints one line per run: same / DIFFERENT (and the first differing frame index), and how many
blended steps the new tree's allocators took on the compiled path."""
import json, os, subprocess, sys
RUN = r'''
import hashlib, json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np, rcp_gateway
assert rcp_gateway.__file__.startswith(sys.argv[1]), rcp_gateway.__file__
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.algorithms import allocation as _A
CNT = {"step": 0, "general": 0}
def _counted(f, key):
    def g(*a, **k):
        CNT[key] += 1
        return f(*a, **k)
    return g
_A.BlendedAllocator.step = _counted(_A.BlendedAllocator.step, "step")
if hasattr(_A.BlendedAllocator, "_step_general"):
    _A.BlendedAllocator._step_general = _counted(_A.BlendedAllocator._step_general, "general")
CASES = [
  ("yr270-suv-motors", dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 270.0})),
  ("comb200-suv-motors-seed2", dict(maneuver="sine-with-dwell", algorithm="combined", seed=2, vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 200.0})),
  ("lf270-suv-motors+shadows", dict(maneuver="sine-with-dwell", algorithm="lateral-force", shadows=("yaw-rate",), vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 270.0})),
  ("yr270-compact", dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="compact-brake-blending", maneuver_params={"amplitude_deg": 270.0})),
  ("comb150-compact-seed4", dict(maneuver="sine-with-dwell", algorithm="combined", seed=4, vehicle="compact-brake-blending", maneuver_params={"amplitude_deg": 150.0})),
  ("lf200-compact", dict(maneuver="sine-with-dwell", algorithm="lateral-force", vehicle="compact-brake-blending", maneuver_params={"amplitude_deg": 200.0})),
]
out = {}
for name, kw in CASES:
    frames = []
    CNT.update(step=0, general=0)
    kw = dict(kw)
    try:
        r = simulate(bus_listeners=(lambda m: frames.append((m.arbitration_id, bytes(m.data), repr(m.timestamp))),), **kw)
    except Exception as e:
        out[name] = {"error": repr(e)}; continue
    h = hashlib.sha256()
    for k in sorted(r.truth): h.update(k.encode()); h.update(np.ascontiguousarray(r.truth[k]).tobytes())
    for k in sorted(r.gateway): h.update(k.encode()); h.update(np.ascontiguousarray(r.gateway[k]).tobytes())
    d = r.to_dict(); d.pop("timing", None)
    h.update(json.dumps(d, sort_keys=True, default=repr).encode())
    fh = [hashlib.sha256(repr(f).encode()).hexdigest()[:12] for f in frames]
    out[name] = {"steps": dict(CNT), "arrays+json": h.hexdigest()[:16], "frames": hashlib.sha256("".join(fh).encode()).hexdigest()[:16], "fh": fh}
print(json.dumps(out))
'''
RUN_T = r'''
import sys, time
sys.path.insert(0, sys.argv[1])
import rcp_gateway
assert rcp_gateway.__file__.startswith(sys.argv[1]), rcp_gateway.__file__
from rcp_gateway.lockstep.simulate import simulate
kw = dict(maneuver="sine-with-dwell", algorithm=sys.argv[3], vehicle=sys.argv[2], maneuver_params={"amplitude_deg": 270.0})
simulate(**kw)   # warm-up
best = min((lambda t0: (simulate(**kw), time.process_time() - t0)[1])(time.process_time()) for _ in range(3))
print(best)
'''
timing = "--time" in sys.argv
if timing:
    sys.argv.remove("--time")
old = os.path.abspath(sys.argv[1]); new = os.path.abspath(sys.argv[2] if len(sys.argv) > 2 else os.getcwd())
if timing:
    # CPU time of one whole simulate() of a SwD 270 (best of 3, after a warm-up), old and new
    # alternating in subprocesses, 3 pairs per car and ESC
    print(f"load average at start: {' '.join(open('/proc/loadavg').read().split()[:3])}")
    for car in ("suv-in-wheel-motors", "compact-brake-blending"):
        for alg in ("yaw-rate", "lateral-force"):
            t = {"old": [], "new": []}
            for _ in range(3):
                for tag, tree in (("old", old), ("new", new)):
                    p = subprocess.run([sys.executable, "-c", RUN_T, tree, car, alg], capture_output=True, text=True)
                    if p.returncode: sys.exit(p.stderr[-2000:])
                    t[tag].append(float(p.stdout.strip().splitlines()[-1]))
            o, n = min(t["old"]), min(t["new"])
            print(f"{car} {alg}: simulate() CPU {o * 1e3:.0f} -> {n * 1e3:.0f} ms (ratio {n / o:.3f})", flush=True)
    print(f"load average at end: {' '.join(open('/proc/loadavg').read().split()[:3])}")
    sys.exit(0)
res = {}
for tag, tree in (("old", old), ("new", new)):
    p = subprocess.run([sys.executable, "-c", RUN, tree], capture_output=True, text=True)
    if p.returncode: sys.exit(f"{tag} tree failed:\n{p.stderr[-3000:]}")
    res[tag] = json.loads(p.stdout.strip().splitlines()[-1])
bad = 0
for name, o in res["old"].items():
    n = res["new"].get(name, {})
    if "error" in o or "error" in n:
        print(f"{name}: error old={o.get('error')} new={n.get('error')}"); bad += 1; continue
    same_a, same_f = o["arrays+json"] == n["arrays+json"], o["frames"] == n["frames"]
    first = next((i for i, (a, b) in enumerate(zip(o["fh"], n["fh"])) if a != b), None)
    if first is None and len(o["fh"]) != len(n["fh"]): first = min(len(o["fh"]), len(n["fh"]))
    total = len(o["fh"])
    print(f"{name}: frames {'same' if same_f else f'DIFFERENT (first at frame {first} of {total})'}; "
          f"arrays+json {'same' if same_a else 'DIFFERENT'}; blended steps {n['steps']['step']}, "
          f"of them general code {n['steps']['general']}")
    bad += not (same_a and same_f)
print("ALL IDENTICAL" if not bad else f"{bad} run(s) differ"); sys.exit(1 if bad else 0)
