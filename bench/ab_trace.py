"""Bit-exact A/B of two source trees: every frame on the lockstep bus (id + bytes + timestamp),
every truth and gateway array (raw bytes), and the run JSON without timing, hashed per run.

    git archive REV | tar -x -C /tmp/old && python bench/ab_trace.py /tmp/old [NEW_TREE] [--motors]
    (NEW: the cwd)

--motors: also six runs of the two motor cars (suv-in-wheel-motors, compact-brake-blending) under
the three ESCs (the blended allocation: their 0x3A1 torque commands are among the frames), and how
many blended steps the new tree took on its general (not compiled) code.
Prints one line per run: same / DIFFERENT (and the first differing frame index)."""
import os, sys
from ab_common import run_worker, worker_prelude
RUN = worker_prelude() + r'''
import hashlib, json
import numpy as np
from rcp_gateway.lockstep.simulate import simulate
MOTORS = "--motors" in sys.argv[2:]
CNT = {"step": 0, "general": 0}
if MOTORS:   # count the blended steps, and those on the general code
    from rcp_gateway.algorithms import allocation as _A
    def _counted(f, key):
        def g(*a, **k):
            CNT[key] += 1
            return f(*a, **k)
        return g
    _A.BlendedAllocator.step = _counted(_A.BlendedAllocator.step, "step")
    if hasattr(_A.BlendedAllocator, "_step_general"):
        _A.BlendedAllocator._step_general = _counted(_A.BlendedAllocator._step_general, "general")
CASES = [
  ("lf270+shadows", dict(maneuver="sine-with-dwell", algorithm="lateral-force", shadows=("yaw-rate", "combined"), maneuver_params={"amplitude_deg": 270.0})),
  ("yr270", dict(maneuver="sine-with-dwell", algorithm="yaw-rate", maneuver_params={"amplitude_deg": 270.0})),
  ("comb150-seed3", dict(maneuver="sine-with-dwell", algorithm="combined", seed=3, maneuver_params={"amplitude_deg": 150.0})),
  ("yr270-motors", dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 270.0})),
  ("lf-faults", dict(maneuver="sine-with-dwell", algorithm="lateral-force", maneuver_params={"amplitude_deg": 200.0}, faults=("drop:0x0D0@2.0-2.5",))),
]
MOTOR_CASES = [
  ("yr270-suv-motors", dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 270.0})),
  ("comb200-suv-motors-seed2", dict(maneuver="sine-with-dwell", algorithm="combined", seed=2, vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 200.0})),
  ("lf270-suv-motors+shadows", dict(maneuver="sine-with-dwell", algorithm="lateral-force", shadows=("yaw-rate",), vehicle="suv-in-wheel-motors", maneuver_params={"amplitude_deg": 270.0})),
  ("yr270-compact", dict(maneuver="sine-with-dwell", algorithm="yaw-rate", vehicle="compact-brake-blending", maneuver_params={"amplitude_deg": 270.0})),
  ("comb150-compact-seed4", dict(maneuver="sine-with-dwell", algorithm="combined", seed=4, vehicle="compact-brake-blending", maneuver_params={"amplitude_deg": 150.0})),
  ("lf200-compact", dict(maneuver="sine-with-dwell", algorithm="lateral-force", vehicle="compact-brake-blending", maneuver_params={"amplitude_deg": 200.0})),
]
out = {}
for name, kw in CASES + (MOTOR_CASES if MOTORS else []):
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
motors = "--motors" in sys.argv[1:]
args = [a for a in sys.argv[1:] if a != "--motors"]
old = os.path.abspath(args[0]); new = os.path.abspath(args[1] if len(args) > 1 else os.getcwd())
res = {}
for tag, tree in (("old", old), ("new", new)):
    res[tag] = run_worker(RUN, tree, ("--motors",) if motors else (), tag=f"{tag} tree")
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
          f"arrays+json {'same' if same_a else 'DIFFERENT'}"
          + (f"; blended steps {n['steps']['step']}, of them general code {n['steps']['general']}"
             if n.get("steps", {}).get("step") else ""))
    bad += not (same_a and same_f)
print("ALL IDENTICAL" if not bad else f"{bad} run(s) differ"); sys.exit(1 if bad else 0)
