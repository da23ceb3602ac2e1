"""In-process A/B of Gateway.cycle, two checkouts side by side: the frames one lockstep SwD
270 deg (lateral-force ESC) delivered to the gateway are recorded once per cycle, then each
tree's Gateway replays them on a bus that only hands them over (sends go nowhere), alternating
old / new in the same process, so both suffer the same preemptions. The controller (its own
code, timed inside the cycle) gets the same inputs and steps alike; "own" is the cycle minus it.

    git archive REV | tar -x -C /tmp/old && python bench/ab_gateway_replay.py /tmp/old [NEW_TREE] [--reps 15]

CPU time (thread_time) per cycle: the median over the replays of each replay's mean. Not part of
run.py: a tool for a behaviour-neutral change of rcp_gateway/runtime."""
import argparse, importlib, os, statistics, sys, time

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
ap.add_argument("old")
ap.add_argument("new", nargs="?", default=os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ap.add_argument("--reps", type=int, default=15)
args = ap.parse_args()


def load(tree):
    """That tree's rcp_gateway (and sim_plant), imported afresh (the other tree's modules stay
    alive, out of sys.modules)."""
    for name in [m for m in sys.modules if m.split(".")[0] in ("rcp_gateway", "sim_plant")]:
        del sys.modules[name]
    sys.path.insert(0, tree)
    try:
        pkg = importlib.import_module("rcp_gateway")
        assert pkg.__file__.startswith(tree), pkg.__file__
        return {"gateway": importlib.import_module("rcp_gateway.runtime.gateway"),
                "codec": importlib.import_module("rcp_gateway.wire.codec"),
                "clock": importlib.import_module("rcp_gateway.runtime.clock"),
                "algorithms": importlib.import_module("rcp_gateway.algorithms"),
                "vehicle": importlib.import_module("rcp_gateway.algorithms.vehicle"),
                "simulate": importlib.import_module("rcp_gateway.lockstep.simulate")}
    finally:
        sys.path.remove(tree)


trees = {"old": os.path.abspath(args.old), "new": os.path.abspath(args.new)}
mods = {k: load(t) for k, t in trees.items()}

# record what the gateway's bus held at each cycle (with the new tree: the frames are the same, ab_trace)
cycles = []
def hook(t, node, gw):
    if getattr(gw, "_rec", False):
        return
    inner = gw.cycle
    def rec(now, lateness=0.0):
        cycles.append((now, lateness, tuple(gw.bus._queue)))
        return inner(now, lateness)
    gw.cycle = rec; gw._rec = True
mods["new"]["simulate"].simulate("sine-with-dwell", "lateral-force",
                                 maneuver_params={"amplitude_deg": 270.0, "duration": 10.0}, tick_hooks=(hook,))


class ReplayBus:
    """recv() hands over this cycle's frames, then None; send() drops; state: active."""
    def __init__(self):
        self.pending, self.i = (), 0
        import can
        self.state = can.BusState.ACTIVE
    def recv(self, timeout=None):
        if self.i < len(self.pending):
            self.i += 1
            return self.pending[self.i - 1]
        return None
    def send(self, msg, timeout=None):
        pass


def replay(m):
    vehicle = m["vehicle"].ControllerVehicleParams.from_toml()
    controller = m["algorithms"].make_controller("lateral-force", vehicle)
    bus = ReplayBus()
    gw = m["gateway"].Gateway(bus, m["codec"].Codec(), m["gateway"].GatewayConfig(algorithm="lateral-force"),
                              m["clock"].SimulatedClock(), vehicle=vehicle, controller=controller)
    step, ctl = controller.step, [0.0]
    def timed_step(inputs, dt):
        c0 = time.thread_time(); r = step(inputs, dt); ctl[0] += time.thread_time() - c0; return r
    controller.step = timed_step
    c0 = time.thread_time()
    for now, lateness, pending in cycles:
        bus.pending, bus.i = pending, 0
        gw.cycle(now, lateness)
    total = time.thread_time() - c0
    return total / len(cycles) * 1e6, (total - ctl[0]) / len(cycles) * 1e6, gw


res = {"old": [], "new": []}
replay(mods["old"]); replay(mods["new"])          # warm-up
for _ in range(args.reps):
    for k in ("old", "new"):
        res[k].append(replay(mods[k])[:2])
load = os.getloadavg()
for what, i in (("Gateway.cycle", 0), ("own (cycle - controller step)", 1)):
    o, n = (statistics.median(r[i] for r in res[k]) for k in ("old", "new"))
    bo, bn = (min(r[i] for r in res[k]) for k in ("old", "new"))
    print(f"{what:32s} old {o:6.1f} us, new {n:6.1f} us per cycle (CPU, median of {args.reps}; best {bo:.1f} / {bn:.1f}): "
          f"new/old {n / o:.3f}")
print(f"{len(cycles)} cycles replayed, {sum(len(c[2]) for c in cycles)} frames; load {load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f}")
