"""In-process A/B of Gateway.cycle, two checkouts side by side: the frames one lockstep SwD
270 deg (lateral-force ESC) delivered to the gateway are recorded once per cycle, then each
tree's Gateway replays them on a bus that only hands them over (sends go nowhere), alternating
old / new in the same process, so both suffer the same preemptions. The controller (its own
code, timed inside the cycle) gets the same inputs and steps alike; "own" is the cycle minus it.

    git archive REV | tar -x -C /tmp/old && python bench/ab_gateway_replay.py /tmp/old [NEW_TREE] [--reps 15]

CPU time (thread_time) per cycle: the median over the replays of each replay's mean. Not part of
run.py: a tool for a behaviour-neutral change of rcp_gateway/runtime."""
import argparse, statistics, time

from ab_common import CHECKOUT, add_tree_args, import_tree, load_average, trees_of

ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
add_tree_args(ap, CHECKOUT)
ap.add_argument("--reps", type=int, default=15)
args = ap.parse_args()


MODULES = {"gateway": "rcp_gateway.runtime.gateway", "codec": "rcp_gateway.wire.codec",
           "clock": "rcp_gateway.runtime.clock", "algorithms": "rcp_gateway.algorithms",
           "vehicle": "rcp_gateway.algorithms.vehicle", "simulate": "rcp_gateway.lockstep.simulate"}
# each tree's rcp_gateway (and sim_plant), imported afresh (the other tree's modules stay alive)
mods = {k: import_tree(t, MODULES) for k, t in trees_of(args).items()}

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
load = load_average(" / ")
for what, i in (("Gateway.cycle", 0), ("own (cycle - controller step)", 1)):
    o, n = (statistics.median(r[i] for r in res[k]) for k in ("old", "new"))
    bo, bn = (min(r[i] for r in res[k]) for k in ("old", "new"))
    print(f"{what:32s} old {o:6.1f} us, new {n:6.1f} us per cycle (CPU, median of {args.reps}; best {bo:.1f} / {bn:.1f}): "
          f"new/old {n / o:.3f}")
print(f"{len(cycles)} cycles replayed, {sum(len(c[2]) for c in cycles)} frames; load {load}")
