"""The SAE 2013-01-0712 allocation study (issue 16): fixed weights vs the dynamic weights.

Two loops, both reported:
- the DIRECT loop (run_point, below): plant <-> allocation with a simple yaw-moment law on
  true states, no bus, no ESC: what the paper studies, the allocation alone;
- the ESC loop (esc_point): the project's closed loop, gateway + plant in lockstep on the
  bus, the yaw-rate ESC with its allocation (BlendedAllocator on the motor car, sending the
  machines' targets in 0x3A1; the brakes-only allocator on suv-thesis), fixed vs dynamic
  weights, with the ESC's interventions of each.

Sine with Dwell at 80 km/h, 150 deg (the paper's maneuver), on the in-wheel-motor SUV
(suv-in-wheel-motors) and, for comparison, the same car with friction brakes only
(suv-thesis). Each point: the plant (sim_plant, 1 kHz) in a DIRECT loop with the blended
allocation (allocation.BlendedAllocator) every 5 ms, no bus and no ESC: the ESCs of the
direct loop isolates what the paper studies, the allocation. High level: the paper's is a PI on the
yaw-rate and sideslip errors; ours a P law on the yaw-rate error against the project's driver
reference (lockstep.simulate.driver_reference's model), Mz = K_P (r_ref - r), K_P below, with
true (noise-free) states. Criteria: evaluation's `sae_criteria` (eq. 22-27) of each run.

Grid of fixed weights (friction brake w_b, machine w_m, each 0.1 .. 0.9) and the dynamic
schedule (brake 0.5 -> 0.1 with |yaw-rate error| up to 10 deg/s, machine 0.1 constant, the
paper's section on dynamic weights). The "best fixed" point minimises the paper's complex
criterion in our reading: safety first (yaw-rate RMSE + sideslip RMS, normalised by the grid's
means), energy second (net battery energy), as its eq. 30-32 weigh them; the weights of that sum
are ours (below).
"""
from __future__ import annotations

import math
import time
import tomllib
from dataclasses import dataclass

import numpy as np

from rcp_gateway.algorithms.allocation import BlendedAllocator, BlendingConfig, actuator_models
from rcp_gateway.algorithms.reference import ReferenceConfig, ReferenceModel
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.evaluation.metrics import evaluate_run
from sim_plant.maneuvers import make_maneuver
from sim_plant.params import load_vehicle
from sim_plant.plant import Plant, PlantConfig
from sim_plant.truth import truth_keys

TS = 0.005                 # s, the allocation's sample time (the gateway's 200 Hz)
K_P = 40000.0              # N m per rad/s of yaw-rate error (our choice: Iz ~ 4000 kg m2 / 0.1 s)
PAPER = {                  # SAE 2013-01-0712 Table 2: var#1 best fixed (complex criterion), var#4 dynamic
    "best_fixed": {"yaw_rate_rmse_dps": 2.21, "sideslip_rms_deg": 1.18, "final_speed_kmh": 69.1,
                   "em_energy_kj": -13.6, "tyre_energy_dissipation_kj": 29.1},
    "dynamic": {"yaw_rate_rmse_dps": 2.50, "sideslip_rms_deg": 1.30, "final_speed_kmh": 70.0,
                "em_energy_kj": -16.1, "tyre_energy_dissipation_kj": 30.7},
}
SAFETY_WEIGHT, ENERGY_WEIGHT = 0.8, 0.2      # our reading of "stability more important than energy"
GRID = (0.1, 0.3, 0.5, 0.7, 0.9)


@dataclass(frozen=True)
class Point:
    label: str
    vehicle: str
    dynamic: bool
    brake_weight: float | None = None
    motor_weight: float | None = None


def run_point(point: Point, amplitude_deg: float = 150.0, speed_kph: float = 80.0) -> dict:
    vp = load_vehicle(point.vehicle)
    raw = tomllib.loads(open(vp.source, encoding="utf-8").read())
    veh = ControllerVehicleParams.from_toml(vp.source)
    cfg = BlendingConfig(dynamic=point.dynamic,
                         fixed_brake_weight=point.brake_weight if point.brake_weight is not None else 0.3,
                         fixed_motor_weight=point.motor_weight if point.motor_weight is not None else 0.1)
    al = BlendedAllocator(veh, actuator_models(raw, vp.source), TS, cfg)
    man = make_maneuver("sine-with-dwell", amplitude_deg=amplitude_deg, speed_kph=speed_kph)
    plant = Plant(vp, man, PlantConfig())
    ref = ReferenceModel(veh, ReferenceConfig())
    keys = truth_keys(vp)
    rows = [[plant.truth()[k] for k in keys]]
    state = al.initial_state()
    v0 = float(plant.truth()["speed"])
    gains = veh.torque_per_bar
    n = int(round(man.duration / TS))
    mz_abs = 0.0
    share = {"brake": 0.0, "motor": 0.0}
    t0 = time.perf_counter()
    for k in range(n):
        tr = plant.truth()
        r_ref = ref.update(tr["steering_wheel_angle"] / veh.steering_ratio, v0, TS).yaw_rate_ref
        err = r_ref - tr["yaw_rate"]
        mz = K_P * err
        res, state = al.step(state, mz, tr["road_wheel_angle_fl"], err)
        plant.command(tuple(tb / g for tb, g in zip(res.brake_torque, gains)), 1, plant.t)
        if vp.motors is not None:
            plant.command_motors(res.motor_torque, plant.t)
        share["brake"] += sum(res.brake_torque) * TS
        share["motor"] += sum(abs(x) for x in res.motor_torque) * TS
        mz_abs += abs(res.realised[2]) * TS
        for j in range(1, int(round(TS / plant.dt)) + 1):
            plant.advance_to((k * TS) + j * plant.dt)
            tr = plant.truth()
            rows.append([tr[kk] for kk in keys])
    arr = np.array(rows)
    hist = {kk: arr[:, i] for i, kk in enumerate(keys)}
    from rcp_gateway.lockstep.simulate import driver_reference
    hist["yaw_rate_ref"] = driver_reference(hist, veh)
    ev = evaluate_run(hist, maneuver="sine-with-dwell")
    sc = ev["sae_criteria"]
    return {"label": point.label, "vehicle": point.vehicle, "dynamic": point.dynamic,
            "brake_weight": point.brake_weight, "motor_weight": point.motor_weight,
            "yaw_rate_rmse_dps": sc["yaw_rate_rmse_dps"], "sideslip_rms_deg": sc["sideslip_rms_deg"],
            "final_speed_kmh": float(hist["speed"][-1]) * 3.6, "speed_loss_kmh": sc["speed_loss_kmh"],
            "em_energy_kj": sc["em_energy_kj"], "em_recuperated_kj": sc["em_recuperated_kj"],
            "em_consumed_kj": sc["em_consumed_kj"],
            "tyre_energy_dissipation_kj": sc["tyre_energy_dissipation_kj"],
            "dynamic_tyre_load_factor": sc["dynamic_tyre_load_factor"],
            "brake_torque_integral_knms": 1e-3 * share["brake"],
            "motor_torque_integral_knms": 1e-3 * share["motor"],
            "yaw_moment_integral_knms": 1e-3 * mz_abs,
            "fmvss126_pass": ev["fmvss126"]["pass"],
            "wall_s": time.perf_counter() - t0}


@dataclass(frozen=True)
class EscPoint(Point):
    """A point of the ESC loop: the same weights, run through the project's ESC."""
    algorithm: str = "yaw-rate"


def esc_point(point: EscPoint, amplitude_deg: float = 150.0, speed_kph: float = 80.0) -> dict:
    """One lockstep run of the project's ESC (gateway + plant on the bus) with fixed or dynamic
    allocation weights: the criteria, FMVSS 126 and the ESC's interventions."""
    from rcp_gateway.algorithms.allocation import AllocationConfig
    from rcp_gateway.lockstep.simulate import simulate
    from rcp_gateway.wire.ids import WHEELS
    vp = load_vehicle(point.vehicle)
    veh = ControllerVehicleParams.from_toml(vp.source)
    if veh.has_motors:
        b = point.brake_weight if point.brake_weight is not None else 0.3
        m = point.motor_weight if point.motor_weight is not None else 0.1
        opts = {"blending_config": BlendingConfig(dynamic=point.dynamic, fixed_brake_weight=b, fixed_motor_weight=m)}
    elif point.dynamic:
        opts = {}
    else:        # brakes only, fixed: the brake weight held at one value
        b = point.brake_weight if point.brake_weight is not None else 0.3
        opts = {"allocation_config": AllocationConfig(dynamic=False, fixed_brake_weight=b)}
    t0 = time.perf_counter()
    r = simulate("sine-with-dwell", point.algorithm, vehicle=point.vehicle,
                 maneuver_params={"amplitude_deg": amplitude_deg, "speed_kph": speed_kph},
                 controller_options=opts)
    tr, ev = r.truth, r.evaluation
    sc = ev["sae_criteria"]
    dt = float(tr["t"][1] - tr["t"][0])
    gains = veh.torque_per_bar
    brake = sum(float(np.sum(tr[f"wheel_pressure_{w}_bar"])) * g for w, g in zip(WHEELS, gains)) * dt
    motor = sum(float(np.sum(np.abs(tr[f"em_torque_{w}"]))) for w in WHEELS) * dt if vp.motors is not None else 0.0
    d = r.to_dict()
    return {"label": point.label, "vehicle": point.vehicle, "algorithm": point.algorithm,
            "dynamic": point.dynamic, "brake_weight": point.brake_weight, "motor_weight": point.motor_weight,
            "interventions": d["interventions"], "intervention_episodes": d["intervention_episodes"],
            "fmvss126_pass": ev["fmvss126"]["pass"], "peak_yaw_rate_dps": d["peak_yaw_rate_dps"],
            "yaw_rate_rmse_dps": sc["yaw_rate_rmse_dps"], "sideslip_rms_deg": sc["sideslip_rms_deg"],
            "final_speed_kmh": float(tr["speed"][-1]) * 3.6, "speed_loss_kmh": sc["speed_loss_kmh"],
            "em_energy_kj": sc["em_energy_kj"], "em_recuperated_kj": sc["em_recuperated_kj"],
            "em_consumed_kj": sc["em_consumed_kj"],
            "tyre_energy_dissipation_kj": sc["tyre_energy_dissipation_kj"],
            "brake_torque_integral_knms": 1e-3 * brake, "motor_torque_integral_knms": 1e-3 * motor,
            "wall_s": time.perf_counter() - t0}


def esc_points(best: dict | None = None) -> list[EscPoint]:
    """The ESC loop's points: dynamic weights, the dynamic's calm end held fixed, the direct
    loop's best fixed point (if given), and brakes only fixed and dynamic."""
    pts = [EscPoint("ESC dynamic", "suv-in-wheel-motors", True),
           EscPoint("ESC fixed b=0.5 m=0.1", "suv-in-wheel-motors", False, 0.5, 0.1)]
    if best is not None and (best["brake_weight"], best["motor_weight"]) != (0.5, 0.1):
        pts.append(EscPoint(f"ESC fixed b={best['brake_weight']:g} m={best['motor_weight']:g}",
                            "suv-in-wheel-motors", False, best["brake_weight"], best["motor_weight"]))
    pts += [EscPoint("ESC brakes only, fixed b=0.3", "suv-thesis", False, 0.3),
            EscPoint("ESC brakes only, dynamic", "suv-thesis", True)]
    return pts


def _complex(rows: list[dict]) -> None:
    """The complex criterion of every row, normalised by the grid's means (our weights)."""
    mean = {k: float(np.mean([abs(r[k]) for r in rows])) or 1.0
            for k in ("yaw_rate_rmse_dps", "sideslip_rms_deg")}
    e = [r["em_energy_kj"] for r in rows]
    span = (max(e) - min(e)) or 1.0
    for r in rows:
        safety = 0.5 * (r["yaw_rate_rmse_dps"] / mean["yaw_rate_rmse_dps"]
                        + r["sideslip_rms_deg"] / mean["sideslip_rms_deg"])
        energy = (r["em_energy_kj"] - min(e)) / span       # 0 = the most recuperated
        r["complex_criterion"] = SAFETY_WEIGHT * safety + ENERGY_WEIGHT * energy


def allocation_study(grid=GRID, amplitude_deg: float = 150.0, progress=lambda line: None,
                     esc: bool = True) -> dict:
    motor_pts = [Point(f"fixed b={b:g} m={m:g}", "suv-in-wheel-motors", False, b, m) for b in grid for m in grid]
    pts = motor_pts + [Point("dynamic", "suv-in-wheel-motors", True),
                       Point("brakes only, fixed b=0.3", "suv-thesis", False, 0.3, None),
                       Point("brakes only, dynamic", "suv-thesis", True)]
    rows = []
    for p in pts:
        rows.append(run_point(p, amplitude_deg))
        progress(f"{p.label}: {rows[-1]['yaw_rate_rmse_dps']:.2f} deg/s, {rows[-1]['em_energy_kj']} kJ")
    fixed = [r for r in rows if r["vehicle"] == "suv-in-wheel-motors" and not r["dynamic"]]
    _complex(fixed)
    best = min(fixed, key=lambda r: r["complex_criterion"])
    dyn = next(r for r in rows if r["label"] == "dynamic")
    esc_rows = []
    for p in (esc_points(best) if esc else ()):
        esc_rows.append(esc_point(p, amplitude_deg))
        e = esc_rows[-1]
        progress(f"{p.label}: {e['interventions']} interventions, FMVSS 126 {'pass' if e['fmvss126_pass'] else 'FAIL'}")
    return {"esc_loop": esc_rows,"maneuver": {"name": "sine-with-dwell", "speed_kph": 80.0, "amplitude_deg": amplitude_deg},
            "k_p": K_P, "ts": TS, "rows": rows, "best_fixed": best, "dynamic": dyn,
            "brakes_only": [r for r in rows if r["vehicle"] == "suv-thesis"], "paper": PAPER,
            "complex_weights": {"safety": SAFETY_WEIGHT, "energy": ENERGY_WEIGHT}}


COLUMNS = (("yaw_rate_rmse_dps", "RMSE r deg/s", "{:.2f}"), ("sideslip_rms_deg", "RMS beta deg", "{:.2f}"),
           ("final_speed_kmh", "V end km/h", "{:.1f}"), ("em_energy_kj", "E_em kJ", "{:.1f}"),
           ("tyre_energy_dissipation_kj", "E_tyre kJ", "{:.1f}"),
           ("brake_torque_integral_knms", "brake kN m s", "{:.2f}"),
           ("motor_torque_integral_knms", "|motor| kN m s", "{:.2f}"))


ESC_COLUMNS = (("interventions", "interventions", "{:d}"), ("fmvss126_pass", "FMVSS 126", "{}"),
               ("peak_yaw_rate_dps", "peak r deg/s", "{:.1f}")) + COLUMNS


def format_study(out: dict) -> str:
    def fmt(v, f):
        return "-" if v is None else f.format(v)
    head = f"{'point':<28}" + "".join(f"{c[1]:>16}" for c in COLUMNS)
    lines = [head]
    for r in out["rows"]:
        lines.append(f"{r['label']:<28}" + "".join(f"{fmt(r[c[0]], c[2]):>16}" for c in COLUMNS))
    lines.append("")
    lines.append(f"{'side by side':<28}" + "".join(f"{c[1]:>16}" for c in COLUMNS[:5]))
    for name, r in (("ours: best fixed " + out["best_fixed"]["label"][6:], out["best_fixed"]),
                    ("ours: dynamic", out["dynamic"]),
                    ("paper var#1 best fixed", out["paper"]["best_fixed"]),
                    ("paper var#4 dynamic", out["paper"]["dynamic"])):
        lines.append(f"{name:<28}" + "".join(f"{fmt(r.get(c[0]), c[2]):>16}" for c in COLUMNS[:5]))
    if out.get("esc_loop"):
        lines += ["", "the project's ESC loop (gateway + plant in lockstep, yaw-rate ESC):",
                  f"{'point':<32}" + "".join(f"{c[1]:>16}" for c in ESC_COLUMNS)]
        for r in out["esc_loop"]:
            lines.append(f"{r['label']:<32}" + "".join(f"{fmt(r[c[0]], c[2]):>16}" for c in ESC_COLUMNS))
    return "\n".join(lines)
