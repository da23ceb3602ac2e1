"""A/B of the plant side of the lockstep loop alone: two source trees, alternating, in subprocesses.

    python bench/ab_plant_node.py OLD_TREE [NEW_TREE] [--pairs 4] [--runs 3]

Each subprocess imports one tree, records the gateway's frames (0x3A0, 0x3B0) of one lockstep
run (Sine with Dwell 270 deg, lateral-force ESC, 10 s), then replays them onto an in-process bus
at the 5 ms cycles they were sent in, to a PlantNode on a SimulatedClock (as simulate() wires
them: defer_steps, the clock's idle stand-in), and times the best of `--runs` in CPU ms per
simulated second (`time.process_time`): what the plant node, its sensors and physics, its codec
calls, the bus and the clock cost without the gateway. Every frame the node sends is hashed
(ID, bytes, timestamp) with its counters: both trees must give the same digest. Old and new
alternate so that both see the same minutes of a shared machine.
"""
from __future__ import annotations

import argparse
import sys

from ab_common import add_tree_args, load_average, pair_order, run_worker, trees_of, worker_prelude

RUN = worker_prelude() + r'''
import hashlib, json, time
import can
from rcp_gateway.lockstep.simulate import simulate
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.wire.bus import BusConfig, open_bus
from rcp_gateway.wire.codec import Codec
from sim_plant.maneuvers import make_maneuver
from sim_plant.node import PlantNode
from sim_plant.params import load_vehicle
from sim_plant.plant import Plant, PlantConfig
runs = int(sys.argv[2])
rec = []
simulate("sine-with-dwell", "lateral-force", maneuver_params={"amplitude_deg": 270.0, "duration": 10.0},
         bus_listeners=(rec.append,))
gw = [(m.arbitration_id, bytes(m.data), m.timestamp) for m in rec if m.arbitration_id in (0x3A0, 0x3B0)]

def one(n_run):
    cfg = BusConfig(interface="inprocess", channel=f"ab5-plant-{n_run}")
    a, b = open_bus(cfg, preserve_timestamps=True), open_bus(cfg, preserve_timestamps=True)
    plant = Plant(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=270.0, duration=10.0),
                  PlantConfig(seed=0))
    node = PlantNode(b, Codec(), plant, defer_steps=True)
    clock = SimulatedClock(1e-3)
    clock.on_tick(node.tick, idle=node.idle)
    msgs = [can.Message(arbitration_id=i, data=d, is_extended_id=False, timestamp=t) for i, d, t in gw]
    sent, queue, send = [], a._queue, a.send
    i, n = 0, len(msgs)
    c0 = time.process_time()
    for k in range(1, 2001):
        t = k * 0.005
        while i < n and msgs[i].timestamp <= t - 0.005 + 1e-9:
            send(msgs[i])
            i += 1
        clock.sleep_until(t)
        sent.extend(queue)
        queue.clear()
    node.catch_up()
    c = time.process_time() - c0
    a.shutdown(); b.shutdown()
    h = hashlib.sha256()
    for m in sent:
        h.update(m.arbitration_id.to_bytes(4, "little")); h.update(bytes(m.data)); h.update(repr(m.timestamp).encode())
    h.update(repr(sorted(node.counters.to_dict().items())).encode()); h.update(plant.state.tobytes())
    return c, h.hexdigest(), len(sent)

one(-1)
res = [one(r) for r in range(runs)]
assert len({d for _, d, _ in res}) == 1
print(json.dumps({"ms": 1e3 * min(c for c, _, _ in res) / 10.0, "digest": res[0][1], "frames": res[0][2]}))
'''


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_tree_args(ap)
    ap.add_argument("--pairs", type=int, default=4)
    ap.add_argument("--runs", type=int, default=3)
    args = ap.parse_args()
    trees = trees_of(args)
    print(f"load average before: {load_average()}")
    ratios, digests = [], set()
    for k in range(args.pairs):
        got = {tag: run_worker(RUN, trees[tag], (args.runs,), tag) for tag in pair_order(k)}
        a, b = got["old"], got["new"]
        digests |= {a["digest"], b["digest"]}
        ratios.append(b["ms"] / a["ms"])
        print(f"pair {k + 1}: old {a['ms']:.2f} ms, new {b['ms']:.2f} ms per simulated s "
              f"(new/old {ratios[-1]:.3f}; {a['frames']} frames sent)", flush=True)
    ratios.sort()
    print(f"new/old median {ratios[len(ratios) // 2]:.3f}; frames sent "
          f"{'IDENTICAL' if len(digests) == 1 else 'DIFFERENT'}")
    print(f"load average after: {load_average()}")
    return 0 if len(digests) == 1 else 1


if __name__ == "__main__":
    sys.exit(main())
