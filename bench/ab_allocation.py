"""A/B of the allocation per call: the allocation module of two source trees, in one process,
interleaved in blocks, so both see the same machine load.

    python bench/ab_allocation.py OLD_TREE [NEW_TREE] [--calls 20000] [--block 500] [--rounds 3]

OLD's rcp_gateway/algorithms/allocation.py is loaded beside NEW's (its relative imports, the
vehicle and the codec, are NEW's: allocation.py is the file compared). Each runs
bench_allocation's demand sequence through ControlAllocator.allocate() (the `allocate() qp
median` row's sequence, its own last command fed back) and through BlendedAllocator.step() on
the suv-in-wheel-motors car (the same demands and angles, 5 ms). The sequence is cut into
blocks, old and new alternate block by block, each allocator continuing its own sequence.
Printed: the median wall and CPU time (thread_time) per call, and whether every result of the
two is the same (repr of every field, so the types too).
"""
from __future__ import annotations

import argparse
import os
import sys
import time

from ab_common import add_tree_args, load_average, load_file_module


def main() -> None:
    ap = argparse.ArgumentParser()
    add_tree_args(ap)
    ap.add_argument("--calls", type=int, default=20000)
    ap.add_argument("--block", type=int, default=500)
    ap.add_argument("--rounds", type=int, default=3)
    a = ap.parse_args()
    new = os.path.abspath(a.new)
    sys.path.insert(0, new)
    sys.path.insert(0, os.path.join(new, "bench"))
    import numpy as np
    import rcp_gateway
    assert rcp_gateway.__file__.startswith(new), rcp_gateway.__file__
    import bench_allocation as ba
    from rcp_gateway.algorithms import allocation as new_mod
    from rcp_gateway.algorithms import ControllerVehicleParams
    old_mod = load_file_module(a.old, "rcp_gateway/algorithms/allocation.py", "rcp_gateway.algorithms._ab_old_allocation")
    mods = {"old": old_mod, "new": new_mod}
    veh = ControllerVehicleParams.from_toml()
    motors = ControllerVehicleParams.from_toml(os.path.join(new, "sim_plant/vehicles/suv_in_wheel_motors.toml"))
    seq = list(ba.demand_sequence(a.calls))
    print(f"load average at start: {load_average()}")
    for rnd in range(a.rounds):
        st = {}
        for tag, m in mods.items():
            st[tag] = {"alloc": m.ControlAllocator(veh), "last": (0.0,) * 4,
                       "rule": m.ControlAllocator(veh, m.AllocationConfig(method="rule")), "rlast": (0.0,) * 4,
                       "blend": m.BlendedAllocator(motors, None, 0.005), "res": [], "bres": [], "rres": [],
                       "wall": [], "cpu": [], "bwall": [], "bcpu": [], "rwall": []}
            st[tag]["state"] = st[tag]["blend"].initial_state()
        for start in range(0, len(seq), a.block):
            for tag in (("old", "new") if (start // a.block) % 2 == 0 else ("new", "old")):
                s = st[tag]
                alloc, blend = s["alloc"], s["blend"]
                for mz, steer, ss, err, fz, fy in seq[start:start + a.block]:
                    c0 = time.thread_time(); t0 = time.perf_counter()
                    r = alloc.allocate(mz, steer, s["last"], 0.005, ss, yaw_rate_error=err, normal_force=fz, lateral_force=fy)
                    t1 = time.perf_counter(); c1 = time.thread_time()
                    s["wall"].append(t1 - t0); s["cpu"].append(c1 - c0); s["res"].append(r)
                    s["last"] = r.pressure_bar
                    t0 = time.perf_counter()
                    r = s["rule"].allocate(mz, steer, s["rlast"], 0.005, ss, yaw_rate_error=err, normal_force=fz,
                                           lateral_force=fy)
                    s["rwall"].append(time.perf_counter() - t0); s["rres"].append(r)
                    s["rlast"] = r.pressure_bar
                    c0 = time.thread_time(); t0 = time.perf_counter()
                    b, s["state"] = blend.step(s["state"], mz, steer, err)
                    t1 = time.perf_counter(); c1 = time.thread_time()
                    s["bwall"].append(t1 - t0); s["bcpu"].append(c1 - c0); s["bres"].append(b)
        med = {tag: {k: float(np.median(s[k][100:])) * 1e6 for k in ("wall", "cpu", "bwall", "bcpu", "rwall")} for tag, s in st.items()}
        same = repr([r.__dict__ for r in st["old"]["res"]]) == repr([r.__dict__ for r in st["new"]["res"]])
        rsame = repr([r.__dict__ for r in st["old"]["rres"]]) == repr([r.__dict__ for r in st["new"]["rres"]])
        bsame = repr([r.__dict__ for r in st["old"]["bres"]]) == repr([r.__dict__ for r in st["new"]["bres"]])
        o, n = med["old"], med["new"]
        print(f"round {rnd + 1}: allocate() median {o['wall']:6.1f} -> {n['wall']:6.1f} us (ratio {n['wall'] / o['wall']:.3f}), "
              f"CPU {o['cpu']:6.1f} -> {n['cpu']:6.1f} us ({n['cpu'] / o['cpu']:.3f}), results {'IDENTICAL' if same else 'DIFFERENT'}; "
              f"rule {o['rwall']:6.1f} -> {n['rwall']:6.1f} us ({n['rwall'] / o['rwall']:.3f}), "
              f"results {'IDENTICAL' if rsame else 'DIFFERENT'}; "
              f"blended step() {o['bwall']:6.1f} -> {n['bwall']:6.1f} us ({n['bwall'] / o['bwall']:.3f}), "
              f"CPU {o['bcpu']:6.1f} -> {n['bcpu']:6.1f} us ({n['bcpu'] / o['bcpu']:.3f}), results {'IDENTICAL' if bsame else 'DIFFERENT'}",
              flush=True)
    print(f"load average at end: {load_average()}")


if __name__ == "__main__":
    main()
