"""Parameter sweeps: a grid or a seeded random sample of closed-loop runs, one table out.

A sweep config is TOML (examples: `rcp_gateway/studies/*.toml`, `rcp-gateway sweep NAME`
finds them by name):

    [sweep]
    mode = "grid"                        # "grid": every combination; "random": seeded sample
    samples = 8                          # random only: number of points
    seed = 0                             # random only: sampling seed
    algorithms = ["yaw-rate", "lateral-force"]   # each point runs with each of these
    maneuver = "sine-with-dwell"
    vehicle = "suv-thesis"

    [fixed]                              # the same for every point
    maneuver.amplitude_deg = 270

    [vary]                               # grid: lists; random: {min = .., max = ..} or lists (choice)
    maneuver.mu = [0.7, 1.0]
    vehicle.mass = [2039.2, 2339.2]

Parameters (`PARAMS` below): maneuver amplitude / speed / mu / split-mu; vehicle mass (a
payload at the CG: sprung mass changes by the same amount, inertias kept) and CG height;
sensor delays and noise; controller gains; allocation weights (SAE 2013-01-0712 eq. 19);
the run's noise seed. The controller keeps its calibration of the nominal vehicle file:
a sweep over the plant's mass is a robustness study, not a re-calibration.

Every point is run with every algorithm (`run_task`, a module-level function so that a
ProcessPoolExecutor or a Dask worker can run it); rows are returned in (point,
algorithm) order whatever order the runs finish in, and each run is deterministic, so the
table is the same locally, in parallel and on a Dask cluster (only `wall_s` differs).
"""
from __future__ import annotations

import csv
import dataclasses
import io
import itertools
import json
import math
import sys
import time
import tomllib
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path
from typing import Any, Callable, Iterable

import numpy as np

from rcp_gateway.algorithms.registry import ESC_ALGORITHMS, AlgorithmError, check_algorithm
from rcp_gateway.runtime.coverage import COVERED_THRESHOLD, format_count

DEG = math.pi / 180.0


class SweepConfigError(ValueError):
    """A sweep config that cannot be run; the message names the file and the key."""


@dataclass(frozen=True)
class Param:
    kind: str                     # "float", "int", "bool", "choice"
    lo: float | None = None       # inclusive bounds (floats/ints)
    hi: float | None = None
    lo_open: bool = False         # lo excluded
    choices: tuple = ()
    unit: str = ""
    applies_to: tuple[str, ...] = ("yaw-rate", "combined")   # controller options only: the yaw-rate channel
    doc: str = ""

    def check(self, where: str, v) -> Any:
        if self.kind == "bool":
            if not isinstance(v, bool):
                raise SweepConfigError(f"{where}: must be true or false, got {v!r}")
            return v
        if self.kind == "choice":
            if v not in self.choices:
                raise SweepConfigError(f"{where}: must be one of {', '.join(map(str, self.choices))}, got {v!r}")
            return v
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SweepConfigError(f"{where}: must be a number, got {v!r}")
        if self.kind == "int" and not float(v).is_integer():
            raise SweepConfigError(f"{where}: must be an integer, got {v!r}")
        if not math.isfinite(v):
            raise SweepConfigError(f"{where}: must be finite, got {v!r}")
        low_ok = self.lo is None or (v > self.lo if self.lo_open else v >= self.lo)
        if not low_ok or (self.hi is not None and v > self.hi):
            lo = "-inf" if self.lo is None else f"{self.lo:g}"
            hi = "inf" if self.hi is None else f"{self.hi:g}"
            raise SweepConfigError(f"{where}: {v!r} outside {'(' if self.lo_open else '['}{lo}, {hi}]"
                                   f"{' ' + self.unit if self.unit else ''}")
        return int(v) if self.kind == "int" else float(v)


LF = ("lateral-force", "combined")     # the ESCs with a force channel
ALL_ESC = ESC_ALGORITHMS
PARAMS: dict[str, dict[str, Param]] = {
    "maneuver": {
        "amplitude_deg": Param("float", 0.0, 900.0, True, unit="deg", doc="steering wheel amplitude"),
        "speed_kph": Param("float", 0.0, 250.0, True, unit="km/h", doc="entry speed"),
        "mu": Param("float", 0.0, 2.0, True, doc="road friction, both sides"),
        "mu_left": Param("float", 0.0, 2.0, True, doc="split-mu: left side (give mu_right too)"),
        "mu_right": Param("float", 0.0, 2.0, True, doc="split-mu: right side (give mu_left too)"),
        "direction": Param("choice", choices=("left", "right"), doc="first steer"),
    },
    "vehicle": {
        "mass": Param("float", 0.0, 5000.0, True, unit="kg",
                      doc="total mass; the difference to the file is a payload at the CG (sprung mass)"),
        "cg_height": Param("float", 0.0, 2.0, True, unit="m", doc="CG height"),
        "yaw_inertia": Param("float", 0.0, 20000.0, True, unit="kg m2", doc="yaw inertia"),
    },
    "sensors": {
        "imu_delay_ms": Param("float", 0.0, 1000.0, unit="ms", doc="added yaw-rate/acceleration sensor delay"),
        "hub_delay_ms": Param("float", 0.0, 1000.0, unit="ms", doc="added hub-bearing force sensor delay"),
        "steering_delay_ms": Param("float", 0.0, 1000.0, unit="ms", doc="added steering angle sensor delay"),
        "noise_scale": Param("float", 0.0, 100.0, doc="multiplies every sensor's noise sigma"),
        "force_error": Param("bool", doc="constant hub-force errors within +-5 % FS (thesis Table 1.3)"),
    },
    "controller": {
        "kp": Param("float", 0.0, 1e6, True, unit="N m per rad/s", doc="yaw-rate P gain (default Izz/0.15 s)"),
        "response_time_s": Param("float", 0.0, 10.0, True, unit="s", doc="kp = Izz / response_time"),
        "integral_time_s": Param("float", 0.0, 100.0, unit="s", doc="ki = kp / integral_time (0: P only)"),
        "error_base_dps": Param("float", 0.0, 100.0, True, unit="deg/s", doc="entry threshold"),
        "min_on_time_s": Param("float", 0.0, 10.0, unit="s", applies_to=ALL_ESC, doc="minimum intervention time"),
        "moment_gain": Param("float", 0.0, 10.0, applies_to=("combined",), doc="force channel k_M (combined only)"),
        "force_gain": Param("float", 0.0, 100.0, applies_to=("lateral-force",),
                            doc="the force loop's P gain K (lateral-force only)"),
        "force_deadband_factor": Param("float", 0.0, 100.0, True, applies_to=LF,
                                       doc="axle force deadband factor (lateral-force, combined)"),
    },
    "allocation": {
        "method": Param("choice", choices=("qp", "rule"), doc="WLS (osqp) or single-wheel rule"),
        "zeta": Param("float", 0.0, 1e3, True, doc="SAE eq. 19 weight of the actuation term"),
        "brake_weight_calm": Param("float", 0.0, 1e3, True, doc="W_u at zero yaw-rate error"),
        "brake_weight_urgent": Param("float", 0.0, 1e3, True, doc="W_u at full yaw-rate error"),
        "weight_mz": Param("float", 0.0, 1e3, True, doc="W_v entry of the yaw moment"),
        "understeer_front_factor": Param("float", 0.0, 1e3, True, doc="front-wheel weight factor in understeer"),
    },
    "run": {
        "seed": Param("int", 0, 2**31 - 1, doc="sensor noise seed"),
        "rate_hz": Param("float", 50.0, 1000.0, unit="Hz", doc="gateway loop rate"),
    },
}
SWEEP_KEYS = {"mode", "samples", "seed", "algorithms", "maneuver", "vehicle", "description"}
MANEUVER_NAMES = ("sine-with-dwell", "slowly-increasing-steer", "step-steer", "single-lane-change",
                  "double-lane-change")
MAX_POINTS = 100_000


@dataclass
class Sweep:
    """A validated sweep: the points (flat dicts "section.key" -> value) and the settings."""
    points: list[dict]
    algorithms: tuple[str, ...] = ("yaw-rate", "lateral-force")
    maneuver: str = "sine-with-dwell"
    vehicle: str = "suv-thesis"
    mode: str = "grid"
    varied: tuple[str, ...] = ()
    source: str = ""
    raw: dict = field(default_factory=dict)

    def tasks(self) -> list[dict]:
        return [{"point": i, "algorithm": a, "params": p, "maneuver": self.maneuver, "vehicle": self.vehicle}
                for i, p in enumerate(self.points) for a in self.algorithms]


# --------------------------------------------------------------------------- config

def find_config(name_or_path: str | Path) -> tuple[str, str]:
    """(text, source) of a config path, or of a shipped example by name (without .toml)."""
    p = Path(name_or_path)
    if p.is_file():
        return p.read_text(encoding="utf-8"), str(p)
    res = resources.files("rcp_gateway.studies").joinpath(f"{p.stem if p.suffix == '.toml' else p.name}.toml")
    if not p.exists() and p.parent == Path(".") and res.is_file():
        return res.read_text(encoding="utf-8"), f"rcp_gateway/studies/{res.name}"
    examples = ", ".join(sorted(r.name[:-5] for r in resources.files("rcp_gateway.studies").iterdir()
                                if r.name.endswith(".toml")))
    raise SweepConfigError(f"sweep config not found: {name_or_path} (shipped examples: {examples})")


def load_sweep(name_or_path: str | Path) -> Sweep:
    text, source = find_config(name_or_path)
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise SweepConfigError(f"{source}: not valid TOML: {e}") from None
    return parse_sweep(raw, source)


def _flatten(where: str, table) -> dict[str, Any]:
    """{"maneuver": {"mu": ..}} -> {"maneuver.mu": ..}, every key checked against PARAMS."""
    if not isinstance(table, dict):
        raise SweepConfigError(f"{where}: must be a table")
    out = {}
    for section, keys in table.items():
        if section not in PARAMS:
            raise SweepConfigError(f"{where}: unknown section {section!r}; known: {', '.join(PARAMS)}")
        if not isinstance(keys, dict):
            raise SweepConfigError(f"{where}: {section} must be a table of parameters "
                                   f"(e.g. {section}.{next(iter(PARAMS[section]))} = ...)")
        for key, value in keys.items():
            if key not in PARAMS[section]:
                raise SweepConfigError(f"{where}: unknown parameter {section}.{key}; known in {section}: "
                                       f"{', '.join(PARAMS[section])}")
            out[f"{section}.{key}"] = value
    return out


def param(name: str) -> Param:
    section, key = name.split(".", 1)
    return PARAMS[section][key]


def parse_sweep(raw: dict, source: str = "<config>") -> Sweep:
    if not isinstance(raw, dict):
        raise SweepConfigError(f"{source}: top level must be a table")
    unknown = sorted(set(raw) - {"sweep", "fixed", "vary"})
    if unknown:
        raise SweepConfigError(f"{source}: unknown table [{unknown[0]}]; a sweep has [sweep], [fixed], [vary]")
    head = raw.get("sweep", {})
    if not isinstance(head, dict):
        raise SweepConfigError(f"{source}: [sweep] must be a table")
    bad = sorted(set(head) - SWEEP_KEYS)
    if bad:
        raise SweepConfigError(f"{source}: unknown key [sweep] {bad[0]}; known: {', '.join(sorted(SWEEP_KEYS))}")
    mode = head.get("mode", "grid")
    if mode not in ("grid", "random"):
        raise SweepConfigError(f"{source}: [sweep] mode must be \"grid\" or \"random\", got {mode!r}")
    algorithms = head.get("algorithms", ["yaw-rate", "lateral-force"])
    if isinstance(algorithms, str):
        algorithms = [algorithms]
    if not isinstance(algorithms, list) or not algorithms:
        raise SweepConfigError(f"{source}: [sweep] algorithms must be a non-empty list")
    for a in algorithms:
        try:
            check_algorithm(a)      # a built-in, an installed plugin or package.module:Class
        except AlgorithmError as err:
            raise SweepConfigError(f"{source}: [sweep] algorithms: {err}") from None
    if len(set(algorithms)) != len(algorithms):
        raise SweepConfigError(f"{source}: [sweep] algorithms lists one twice")
    maneuver = head.get("maneuver", "sine-with-dwell")
    if maneuver not in MANEUVER_NAMES:
        raise SweepConfigError(f"{source}: [sweep] maneuver must be one of {', '.join(MANEUVER_NAMES)}, "
                               f"got {maneuver!r}")
    vehicle = head.get("vehicle", "suv-thesis")
    if not isinstance(vehicle, str):
        raise SweepConfigError(f"{source}: [sweep] vehicle must be a vehicle name or path")

    fixed = _flatten(f"{source}: [fixed]", raw.get("fixed", {}))
    vary = _flatten(f"{source}: [vary]", raw.get("vary", {}))
    if not vary:
        raise SweepConfigError(f"{source}: [vary] is empty: give at least one parameter to sweep")
    both = sorted(set(fixed) & set(vary))
    if both:
        raise SweepConfigError(f"{source}: {both[0]} is both in [fixed] and in [vary]")
    for k, v in fixed.items():
        fixed[k] = param(k).check(f"{source}: [fixed] {k}", v)

    if mode == "grid":
        for k in ("samples", "seed"):
            if k in head:
                raise SweepConfigError(f"{source}: [sweep] {k} is for mode = \"random\" only")
        axes = {}
        for k, v in vary.items():
            where = f"{source}: [vary] {k}"
            if not isinstance(v, list):
                raise SweepConfigError(f"{where}: a grid needs a list of values, got {v!r}")
            if not v:
                raise SweepConfigError(f"{where}: empty list (the grid would have no points)")
            vals = [param(k).check(f"{where}[{i}]", x) for i, x in enumerate(v)]
            if len(set(map(repr, vals))) != len(vals):
                raise SweepConfigError(f"{where}: a value is listed twice")
            axes[k] = vals
        n = math.prod(len(v) for v in axes.values())
        if n > MAX_POINTS:
            raise SweepConfigError(f"{source}: the grid has {n} points (limit {MAX_POINTS})")
        points = [{**fixed, **dict(zip(axes, combo))} for combo in itertools.product(*axes.values())]
    else:
        samples = head.get("samples")
        if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_POINTS:
            raise SweepConfigError(f"{source}: [sweep] samples must be an integer in [1, {MAX_POINTS}] for "
                                   f"mode = \"random\", got {samples!r}")
        seed = head.get("seed", 0)
        if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
            raise SweepConfigError(f"{source}: [sweep] seed must be an integer >= 0, got {seed!r}")
        draws = {}
        for k, v in vary.items():
            where = f"{source}: [vary] {k}"
            p = param(k)
            if isinstance(v, list):
                if not v:
                    raise SweepConfigError(f"{where}: empty list of choices")
                draws[k] = ("choice", [p.check(f"{where}[{i}]", x) for i, x in enumerate(v)])
            elif isinstance(v, dict):
                extra = sorted(set(v) - {"min", "max"})
                if extra or "min" not in v or "max" not in v:
                    raise SweepConfigError(f"{where}: a random range is {{ min = .., max = .. }}, got {v!r}")
                if p.kind not in ("float", "int"):
                    raise SweepConfigError(f"{where}: {p.kind} parameter: give a list of choices, not a range")
                lo, hi = p.check(f"{where} min", v["min"]), p.check(f"{where} max", v["max"])
                if not lo < hi:
                    raise SweepConfigError(f"{where}: min ({lo:g}) must be less than max ({hi:g})")
                draws[k] = ("int" if p.kind == "int" else "uniform", (lo, hi))
            else:
                raise SweepConfigError(f"{where}: random mode needs {{ min = .., max = .. }} or a list, got {v!r}")
        rng = np.random.default_rng(seed)
        points = []
        for _ in range(samples):
            pt = dict(fixed)
            for k, (how, arg) in draws.items():
                if how == "choice":
                    pt[k] = arg[int(rng.integers(len(arg)))]
                elif how == "int":
                    pt[k] = int(rng.integers(arg[0], arg[1] + 1))
                else:
                    pt[k] = float(rng.uniform(arg[0], arg[1]))
            points.append(pt)

    keys = set(fixed) | set(vary)
    if ("maneuver.mu_left" in keys) != ("maneuver.mu_right" in keys):
        raise SweepConfigError(f"{source}: split-mu needs both maneuver.mu_left and maneuver.mu_right")
    if "maneuver.mu" in keys and "maneuver.mu_left" in keys:
        raise SweepConfigError(f"{source}: give maneuver.mu or the split-mu pair, not both")
    for k in keys:
        p = param(k)
        if k.startswith("controller.") and not set(p.applies_to) & set(algorithms):
            raise SweepConfigError(f"{source}: {k} applies to {', '.join(p.applies_to)} only, which is not "
                                   f"in [sweep] algorithms")
    sweep = Sweep(points, tuple(algorithms), maneuver, vehicle, mode, tuple(vary), source, raw)
    # build every point's inputs now, so that a bad combination fails before any run
    for i, pt in enumerate(points):
        for a in algorithms:
            try:
                build_run(pt, a, maneuver, vehicle)
            except SweepConfigError:
                raise
            except (ValueError, TypeError) as e:
                raise SweepConfigError(f"{source}: point {i} ({_describe(pt, sweep.varied)}), {a}: {e}") from None
    return sweep


def _describe(pt: dict, keys: Iterable[str]) -> str:
    return ", ".join(f"{k}={pt[k]:g}" if isinstance(pt[k], float) else f"{k}={pt[k]}" for k in keys)


# --------------------------------------------------------------------------- one run

def build_run(params: dict, algorithm: str, maneuver: str = "sine-with-dwell", vehicle: str = "suv-thesis") -> dict:
    """simulate() keyword arguments for one point and algorithm (checks every value)."""
    from rcp_gateway.algorithms.allocation import AllocationConfig
    from rcp_gateway.algorithms.controllers import CombinedGains, LateralForceGains, YawRateGains
    from sim_plant.maneuvers import make_maneuver
    from sim_plant.params import load_vehicle
    from sim_plant.plant import PlantConfig
    from sim_plant.sensors import SensorConfig

    by = {s: {} for s in PARAMS}
    for k, v in params.items():
        s, key = k.split(".", 1)
        by[s][key] = v
    man = dict(by["maneuver"])
    if maneuver == "sine-with-dwell":
        man.setdefault("amplitude_deg", 270.0)
    make_maneuver(maneuver, **man)             # raises ValueError on a bad combination

    vp = load_vehicle(vehicle)
    body = {}
    if "mass" in by["vehicle"]:
        dm = by["vehicle"]["mass"] - vp.body.mass
        body.update(mass=by["vehicle"]["mass"], sprung_mass=vp.body.sprung_mass + dm)
    for k in ("cg_height", "yaw_inertia"):
        if k in by["vehicle"]:
            body[k] = by["vehicle"][k]
    if body:
        vp = vp.replace(body=body)

    run = by["run"]
    seed = int(run.get("seed", 0))
    sens = by["sensors"]
    sc = SensorConfig(noise_scale=float(sens.get("noise_scale", 1.0)), force_error=bool(sens.get("force_error", False)))
    delays = {g: sens[f"{g}_delay_ms"] / 1000.0 for g in ("imu", "hub", "steering") if f"{g}_delay_ms" in sens}
    if delays:
        sc = sc.with_extra_delay(**delays)
    plant_config = PlantConfig(seed=seed, sensors=sc)

    options: dict = {}
    if algorithm in ESC_ALGORITHMS:     # the [controller]/[allocation] axes are the built-ins' gains
        gains_type = {"lateral-force": LateralForceGains, "combined": CombinedGains}.get(algorithm, YawRateGains)
        names = {f.name for f in dataclasses.fields(gains_type)}
        conv = {"response_time_s": "response_time", "integral_time_s": "integral_time",
                "min_on_time_s": "min_on_time"}
        for k, v in by["controller"].items():
            if algorithm not in PARAMS["controller"][k].applies_to:
                continue                       # e.g. moment_gain for the yaw-rate ESC
            if k == "error_base_dps":
                options["error_base"] = v * DEG
            else:
                options[conv.get(k, k)] = v
        assert set(options) <= names, set(options) - names
        alloc = dict(by["allocation"])
        method = alloc.pop("method", None)
        if method is not None:
            options["allocation"] = method
        if alloc:
            options["allocation_config"] = AllocationConfig(**alloc)
    return {"maneuver": maneuver, "algorithm": algorithm, "seed": seed, "vehicle": vp,
            "rate_hz": float(run.get("rate_hz", 200.0)), "maneuver_params": man,
            "plant_config": plant_config, "controller_options": options}


ROW_KEYS = ("pass", "yaw_rate_ratio_1_00", "yaw_rate_ratio_1_75", "lateral_displacement_m", "interventions",
            "coverage", "coverage_status", "first_intervention_s", "peak_yaw_rate_dps", "path_departure_m", "yaw_angle_deg",
            "brake_input_bar_s", "yaw_rate_rmse_dps", "sideslip_max_deg", "roll_max_deg", "speed_loss_kmh")


def summarize_run(result) -> dict:
    """The evaluation quantities of one RunResult, flat (None where the maneuver has none)."""
    d = result.to_dict()
    fm = d.get("fmvss126") or {}
    ev = d["evaluation"]
    sc = ev.get("sae_criteria", {})
    eps = d["intervention_episodes"]
    tr = result.truth
    mask = tr["t"] >= (fm.get("bos_s") or 0.0)
    return {
        "pass": fm.get("pass"),
        "yaw_rate_ratio_1_00": fm.get("yaw_rate_ratio_1_00"),
        "yaw_rate_ratio_1_75": fm.get("yaw_rate_ratio_1_75"),
        "lateral_displacement_m": fm.get("lateral_displacement_m"),
        "interventions": d["interventions"],
        "coverage": d.get("coverage"),       # runtime.coverage: the count is clean only when covered
        "coverage_status": d.get("status"),
        "first_intervention_s": eps[0]["start"] if eps else None,
        "peak_yaw_rate_dps": d["peak_yaw_rate_dps"],
        "path_departure_m": d["path_departure_m"],
        "yaw_angle_deg": d["yaw_angle_deg"],
        "brake_input_bar_s": ev.get("brake_input", {}).get("total_bar_s"),
        "yaw_rate_rmse_dps": sc.get("yaw_rate_rmse_dps"),
        "sideslip_max_deg": float(np.max(np.abs(tr["sideslip"][mask]))) / DEG,
        "roll_max_deg": float(np.max(np.abs(tr["roll"][mask]))) / DEG,
        "speed_loss_kmh": sc.get("speed_loss_kmh"),
    }


def plain(v):
    if isinstance(v, np.generic):
        return v.item()
    return v


def run_task(task: dict) -> dict:
    """One (point, algorithm) run -> one table row. Never raises for a failing run: the
    row carries the error, so one bad point does not lose a long sweep."""
    from rcp_gateway.lockstep.simulate import simulate
    t0 = time.perf_counter()
    row = {"point": task["point"], "algorithm": task["algorithm"], **task["params"]}
    try:
        kw = build_run(task["params"], task["algorithm"], task["maneuver"], task["vehicle"])
        result = simulate(kw.pop("maneuver"), kw.pop("algorithm"), **kw)
        row.update({k: plain(v) for k, v in summarize_run(result).items()})
        row["error"] = None
    except Exception as e:  # noqa: BLE001 - reported in the row
        row.update({k: None for k in ROW_KEYS})
        row["error"] = f"{type(e).__name__}: {e}"
    row["wall_s"] = time.perf_counter() - t0
    return row


# --------------------------------------------------------------------------- execution

ProgressFn = Callable[[int, int, dict], None]


def stderr_sweep_progress(stream=None) -> ProgressFn:
    stream = stream or sys.stderr
    t0 = time.perf_counter()

    def report(done: int, total: int, row: dict) -> None:
        if row.get("error"):
            what = f"ERROR {row['error']}"
        else:
            ok = row.get("pass")
            what = (f"{'pass' if ok else 'FAIL' if ok is not None else '-'} "
                    f"YRR {_f(row.get('yaw_rate_ratio_1_00'))}/{_f(row.get('yaw_rate_ratio_1_75'))} % "
                    f"interventions {row.get('interventions')}")
        print(f"[{done}/{total}] point {row['point']} {row['algorithm']}: {what} ({row['wall_s']:.1f} s; "
              f"{time.perf_counter() - t0:.0f} s elapsed)", file=stream, flush=True)
    return report


def _row_coverage(r: dict) -> dict | None:
    if r.get("coverage_status") is None:
        return None
    return {"coverage": r["coverage"], "status": r["coverage_status"], "threshold": COVERED_THRESHOLD}


def _f(v, spec=".2f"):
    return "-" if v is None else format(v, spec)


def run_tasks(tasks: list[dict], fn: Callable[[dict], dict] = run_task, *, workers: int = 1,
              scheduler: str | None = None, progress: ProgressFn | None = None) -> tuple[list, dict]:
    """Run fn over tasks locally (workers processes; 1 = in this process) or on the Dask
    cluster at `scheduler`. Returns (results in task order, execution info)."""
    n = len(tasks)
    out: list = [None] * n
    t0 = time.perf_counter()
    done = 0

    def finished(i, res):
        nonlocal done
        out[i] = res
        done += 1
        if progress:
            progress(done, n, res)

    if scheduler is not None:
        Client, as_completed = _dask()
        with Client(scheduler) as client:
            nworkers = len(client.scheduler_info().get("workers", {}))
            futures = client.map(fn, tasks, pure=False)
            index = {f.key: i for i, f in enumerate(futures)}
            for fut in as_completed(futures):
                finished(index[fut.key], fut.result())
        info = {"executor": "dask", "scheduler": scheduler, "dask_workers": nworkers}
    elif workers <= 1:
        for i, t in enumerate(tasks):
            finished(i, fn(t))
        info = {"executor": "local", "workers": 1}
    else:
        from concurrent.futures import ProcessPoolExecutor, as_completed as cf_completed
        with ProcessPoolExecutor(max_workers=workers) as pool:
            futs = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            for fut in cf_completed(futs):
                finished(futs[fut], fut.result())
        info = {"executor": "processes", "workers": workers}
    info["wall_s"] = time.perf_counter() - t0
    info["runs"] = n
    return out, info


def _dask():
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise RuntimeError("--scheduler needs Dask: pip install 'rcp-gateway[cluster]' "
                           "(or: pip install \"dask[distributed]\")") from None
    return Client, as_completed


def run_sweep(sweep: Sweep, *, workers: int = 1, scheduler: str | None = None,
              progress: ProgressFn | None = None) -> dict:
    rows, info = run_tasks(sweep.tasks(), workers=workers, scheduler=scheduler, progress=progress)
    return {"source": sweep.source, "mode": sweep.mode, "maneuver": sweep.maneuver, "vehicle": sweep.vehicle,
            "algorithms": list(sweep.algorithms), "varied": list(sweep.varied), "config": sweep.raw,
            "points": sweep.points, "rows": rows, "execution": info}


def deterministic_rows(rows: list[dict]) -> list[dict]:
    """The rows without their wall time (for comparing two executions)."""
    return [{k: v for k, v in r.items() if k != "wall_s"} for r in rows]


# --------------------------------------------------------------------------- output

def columns(data: dict) -> list[str]:
    params = list(dict.fromkeys(k for p in data["points"] for k in p))
    return ["point", "algorithm", *params, *ROW_KEYS, "error", "wall_s"]


def to_csv(data: dict) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=columns(data), extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in data["rows"]:
        w.writerow({k: ("" if r.get(k) is None else r.get(k)) for k in columns(data)})
    return buf.getvalue()


def format_table(data: dict) -> str:
    varied = data["varied"]
    head = ["pt", "algorithm", *[v.split(".", 1)[1] for v in varied], "verdict", "YRR1.0%", "YRR1.75%",
            "LD m", "interv", "path m", "yaw deg", "beta deg", "roll deg"]
    lines = []
    for r in data["rows"]:
        if r.get("error"):
            lines.append([str(r["point"]), r["algorithm"], *[_cell(r.get(v)) for v in varied], "ERROR",
                          r["error"][:60]])
            continue
        ok = r.get("pass")
        lines.append([str(r["point"]), r["algorithm"], *[_cell(r.get(v)) for v in varied],
                      "pass" if ok else ("FAIL" if ok is not None else "-"),
                      _f(r["yaw_rate_ratio_1_00"]), _f(r["yaw_rate_ratio_1_75"]), _f(r["lateral_displacement_m"]),
                      format_count(r["interventions"], _row_coverage(r)), _f(r["path_departure_m"]), _f(r["yaw_angle_deg"], ".1f"),
                      _f(r["sideslip_max_deg"], ".1f"), _f(r["roll_max_deg"], ".1f")])
    widths = [max(len(h), *(len(l[i]) for l in lines if i < len(l))) for i, h in enumerate(head)]
    fmt = lambda cells: "  ".join(c.rjust(w) for c, w in zip(cells, widths))  # noqa: E731
    return "\n".join([fmt(head), fmt(["-" * w for w in widths]), *(fmt(l) for l in lines)])


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


def write_outputs(data: dict, json_path: Path | None = None, csv_path: Path | None = None) -> list[str]:
    written = []
    if json_path:
        Path(json_path).write_text(json.dumps(data, indent=2, default=plain) + "\n")
        written.append(str(json_path))
    if csv_path:
        Path(csv_path).write_text(to_csv(data))
        written.append(str(csv_path))
    return written
