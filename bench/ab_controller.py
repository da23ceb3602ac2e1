"""A/B of the ESC controllers' step alone: the inputs of lockstep SwD runs recorded once, then
replayed through each tree's controllers; one worker process per tree, the replays alternating
between them (old, new, then new, old, ...) so both see the same minutes of a shared machine.
Per replay the median step by the wall clock (perf_counter) and in CPU time (thread_time), for
all steps, for the intervening ones and (wall clock) for the others (a record whose ESC
intervenes in more than half its steps has an intervening step as its median of all); printed: the median of those over the replays, old ->
new. Each worker also digests every command (pressures, mode, steer state, demand, fault, motor
torque, every diagnostic as repr) before and after the timed replays: the two trees' controllers
must give the same commands, bit for bit.

    git archive REV | tar -x -C /tmp/old && python bench/ab_controller.py /tmp/old [NEW_TREE] [--rounds 15]

The inputs: one closed-loop SwD 270 deg run per ESC with that ESC in the loop (so its own
interventions are in the record), plus the yaw-rate ESC on the in-wheel-motor car (the blended
allocation), recorded with OLD's code into --record (reused when it exists).
NEW_TREE defaults to this checkout. Not part of run.py: a tool for a behaviour-neutral change."""
import argparse, os, subprocess, sys

from ab_common import CHECKOUT, Worker, add_tree_args, median as med, pair_order, trees_of, worker_prelude

CASES = (("yaw-rate", "suv-thesis"), ("lateral-force", "suv-thesis"), ("combined", "suv-thesis"),
         ("yaw-rate", "suv-in-wheel-motors"))

RECORD = worker_prelude() + r'''
import pickle
from dataclasses import fields
from rcp_gateway.lockstep.simulate import simulate
cases = eval(sys.argv[3])
out = {}
for algo, vehicle in cases:
    rec = []
    def hook(t, node, gw, rec=rec):
        if getattr(gw, "_w", False): return
        inner = gw.controller.step
        def step(inputs, dt):
            rec.append(({f.name: getattr(inputs, f.name) for f in fields(inputs)}, dt))
            return inner(inputs, dt)
        gw.controller.step = step; gw._w = True
    simulate("sine-with-dwell", algo, vehicle=vehicle, maneuver_params={"amplitude_deg": 270.0},
             tick_hooks=(hook,))
    out[f"{algo}@{vehicle}"] = (algo, vehicle, rec)
with open(sys.argv[2], "wb") as f:
    pickle.dump(out, f)
'''

WORKER = worker_prelude() + r'''
import hashlib, json, pickle, time
from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.interface import EscInputs
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from sim_plant.params import load_vehicle
with open(sys.argv[2], "rb") as f:
    data = pickle.load(f)
runs = {}
for key, (algo, vehicle, rec) in data.items():
    veh = ControllerVehicleParams.from_toml(load_vehicle(vehicle).source)
    runs[key] = (make_controller(algo, veh), [(EscInputs(**d), dt) for d, dt in rec])

def digest(ctrl, seq, acts=None):
    ctrl.reset()
    h = hashlib.sha256()
    for inp, dt in seq:
        c = ctrl.step(inp, dt)
        if acts is not None:
            acts.append(c.active)
        h.update(repr((c.target_pressure_bar, int(c.control_mode), c.active, int(c.steer_state),
                       c.yaw_moment_demand, c.fault, sorted(c.diagnostics.items()),
                       c.motor_torque)).encode())
    return h.hexdigest()[:16]

act = {}
for key, (ctrl, seq) in runs.items():
    act[key] = []
    d = digest(ctrl, seq, act[key])
    print(json.dumps({"key": key, "digest": d, "n": len(seq), "na": sum(act[key])}), flush=True)
print("ready", flush=True)
pc, tt = time.perf_counter, time.thread_time
def med(xs):
    xs = sorted(xs); return xs[len(xs) // 2] * 1e6 if xs else float("nan")
for line in sys.stdin:
    key = line.strip()
    if key == "digest":      # the same commands after all the timed replays?
        print(json.dumps({k: digest(c, s) for k, (c, s) in runs.items()}), flush=True); continue
    ctrl, seq = runs[key]
    ctrl.reset()
    wall, cpu = [], []
    for inp, dt in seq:
        c0 = tt(); t0 = pc()
        ctrl.step(inp, dt)
        wall.append(pc() - t0); cpu.append(tt() - c0)
    a = act[key]
    print(json.dumps({"wall": med(wall), "wall_act": med([x for x, y in zip(wall, a) if y]),
                      "wall_idle": med([x for x, y in zip(wall, a) if not y]),
                      "cpu": med(cpu), "cpu_act": med([x for x, y in zip(cpu, a) if y])}), flush=True)
'''

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
add_tree_args(ap, CHECKOUT)
ap.add_argument("--rounds", type=int, default=15, help="alternating replays per record and tree")
ap.add_argument("--record", default="/tmp/ab_controller_inputs.pkl")
args = ap.parse_args()
trees = trees_of(args)
if not os.path.exists(args.record):
    subprocess.run([sys.executable, "-c", RECORD, trees["old"], args.record, repr(CASES)], check=True)
workers = {name: Worker(WORKER, tree, [args.record]) for name, tree in trees.items()}
info = {name: {d["key"]: d for d in w.preamble} for name, w in workers.items()}
keys = list(info["old"])
load0 = os.getloadavg()
res = {k: {"old": [], "new": []} for k in keys}
for r in range(args.rounds):
    for key in keys:
        for name in pair_order(r):
            res[key][name].append(workers[name].ask(key))
final = {}
for name, w in workers.items():
    final[name] = w.ask("digest")
    w.close()
load1 = os.getloadavg()
print(f"{args.rounds} alternating replays per record and tree; load average {load0[0]:.2f} / {load0[1]:.2f} "
      f"at the start, {load1[0]:.2f} / {load1[1]:.2f} at the end (1 / 5 min)")
print("per step, median over the replays of each replay's median, us: old -> new (old/new)")
bad = 0
for key in keys:
    o, n = res[key]["old"], res[key]["new"]
    cells = []
    for f, label in (("wall", "wall"), ("wall_idle", "wall not intervening"), ("wall_act", "wall intervening"),
                     ("cpu", "CPU"), ("cpu_act", "CPU intervening")):
        a, b = med([x[f] for x in o]), med([x[f] for x in n])
        cells.append(f"{label} {a:.1f} -> {b:.1f} ({a / b:.2f}x)")
    io, inn = info["old"][key], info["new"][key]
    same = io["digest"] == inn["digest"] == final["old"][key] == final["new"][key]
    bad += not same
    print(f"{key:28s} ({io['n']} steps, {io['na']} intervening): {'; '.join(cells)}; commands "
          f"{'IDENTICAL' if same else 'DIFFERENT'} ({io['digest']} / {inn['digest']})")
print("ALL COMMANDS IDENTICAL" if not bad else f"{bad} record(s) give different commands")
sys.exit(1 if bad else 0)
