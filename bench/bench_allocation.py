"""Solve time of the control allocation (osqp WLS), per call, on this machine.

    cd /work/main && /tmp/venv/bin/python bench/bench_allocation.py

Prints median / p99 of ControlAllocator.allocate() (the whole call: effectiveness, bounds,
Hessian update, osqp solve, clipping), of the osqp solve alone (through osqp's public Python
`OSQP.solve()`, which builds a results namespace each call, and through the compiled solver's own
`solve()`, the call allocate() makes) and of BlendedAllocator.step()
on the suv-in-wheel-motors car (brakes + machines), next to a baseline of a
tiny numpy operation (a 3x4 @ 4 product) measured in the same run, so the figures can be
compared across machines. Target (issue 14): allocate() median <= 25 us.
"""
from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from rcp_gateway.algorithms import AllocationConfig, ControlAllocator, ControllerVehicleParams  # noqa: E402
from rcp_gateway.algorithms.allocation import BlendedAllocator  # noqa: E402
from rcp_gateway.wire.codec import SteerState  # noqa: E402

MOTOR_CAR = Path(__file__).resolve().parents[1] / "sim_plant" / "vehicles" / "suv_in_wheel_motors.toml"


def _stats(samples):
    a = np.array(samples) * 1e6
    return float(np.median(a)), float(np.percentile(a, 99))


def demand_sequence(n: int, seed: int = 0, dt: float = 0.005):
    """A realistic call sequence: demands as a yaw-rate ESC issues them (smooth, sign changes),
    steering, yaw-rate error, hub forces. Yields (demand, steer, steer_state, error, fz, fy)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * dt
    demand = 6000.0 * np.sin(2 * math.pi * 0.7 * t) + rng.normal(0, 300.0, n)
    steer = 0.06 * np.sin(2 * math.pi * 0.7 * t)
    err = 0.2 * np.sin(2 * math.pi * 0.7 * t + 0.5)
    fz = (5200.0, 4800.0, 3700.0, 3300.0)
    for k in range(n):
        st = SteerState.OVERSTEER if demand[k] * steer[k] < 0 else SteerState.UNDERSTEER
        fy = tuple(float(x) for x in rng.normal(2000.0, 700.0, 4))
        yield float(demand[k]), float(steer[k]), st, float(err[k]), fz, fy


def run_sequence(alloc: ControlAllocator, n: int, seed: int = 0, dt: float = 0.005, timed: bool = True):
    """allocate() over demand_sequence, the allocator's own last command fed back.
    Returns (seconds per call, iterations, results)."""
    last = (0.0,) * 4
    calls, iters, results = [], [], []
    for mz, steer, st, err, fz, fy in demand_sequence(n, seed, dt):
        t0 = time.perf_counter()
        res = alloc.allocate(mz, steer, last, dt, st, yaw_rate_error=err, normal_force=fz, lateral_force=fy)
        calls.append(time.perf_counter() - t0)
        iters.append(res.iterations)
        results.append(res)
        last = res.pressure_bar
    return calls, iters, results


def measure(n: int = 20000, seed: int = 0) -> dict:
    """Figures in microseconds: allocate() per method, osqp solve() alone, the numpy baseline."""
    vehicle = ControllerVehicleParams.from_toml()
    dt = 0.005
    out: dict = {"calls": n}
    for method in ("qp", "rule"):
        alloc = ControlAllocator(vehicle, AllocationConfig(method=method))
        calls, iters, _ = run_sequence(alloc, n, seed, dt)
        out[f"{method}_median_us"], out[f"{method}_p99_us"] = _stats(calls[100:])   # skip the lazy setup
        if method == "qp":
            out["qp_iterations_median"], out["qp_iterations_max"] = float(np.median(iters)), int(max(iters))
            solver = alloc._solver
            solves = []
            for _ in range(n // 4):
                t0 = time.perf_counter()
                solver.solve(raise_error=False)
                solves.append(time.perf_counter() - t0)
            out["osqp_median_us"], out["osqp_p99_us"] = _stats(solves)
            ext = alloc._ext    # osqp's compiled solver: what allocate() itself calls
            if ext is not None:
                solves = []
                for _ in range(n // 4):
                    t0 = time.perf_counter()
                    ext.solve()
                    solves.append(time.perf_counter() - t0)
                out["osqp_ext_median_us"], out["osqp_ext_p99_us"] = _stats(solves)
    # BlendedAllocator.step() (brakes + in-wheel machines, 8 actuators) on the car that has them,
    # the same demands and angles, a quarter as many steps (each is several times longer)
    blend = BlendedAllocator(ControllerVehicleParams.from_toml(MOTOR_CAR), None, dt)
    state = blend.initial_state()
    steps = []
    for mz, steer, st, err, fz, fy in demand_sequence(max(n // 4, 200), seed, dt):
        t0 = time.perf_counter()
        _, state = blend.step(state, mz, steer, err)
        steps.append(time.perf_counter() - t0)
    out["blend_median_us"], out["blend_p99_us"] = _stats(steps[100:])
    B = np.ones((3, 4))
    x = np.ones(4)
    base = []
    for _ in range(n):
        t0 = time.perf_counter()
        B @ x
        base.append(time.perf_counter() - t0)
    out["baseline_median_us"], out["baseline_p99_us"] = _stats(base)
    return out


def main(n: int = 20000, seed: int = 0) -> None:
    r = measure(n, seed)
    for method in ("qp", "rule"):
        print(f"allocate() [{method}]  median {r[f'{method}_median_us']:7.1f} us   p99 {r[f'{method}_p99_us']:7.1f} us"
              + (f"   osqp iterations median {r['qp_iterations_median']:.0f} max {r['qp_iterations_max']}"
                 if method == "qp" else ""))
        if method == "qp":
            print(f"osqp solve() alone     median {r['osqp_median_us']:7.1f} us   p99 {r['osqp_p99_us']:7.1f} us")
            if "osqp_ext_median_us" in r:
                print(f"osqp compiled solve()  median {r['osqp_ext_median_us']:7.1f} us   p99 {r['osqp_ext_p99_us']:7.1f} us")
    print(f"blended step() [suv-in-wheel-motors] median {r['blend_median_us']:7.1f} us   p99 {r['blend_p99_us']:7.1f} us")
    print(f"baseline numpy 3x4 @ 4 median {r['baseline_median_us']:7.1f} us   p99 {r['baseline_p99_us']:7.1f} us")


if __name__ == "__main__":
    main()
