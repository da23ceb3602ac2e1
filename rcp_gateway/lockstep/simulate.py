"""Lockstep closed loop: the gateway and the plant node in one process, on one bus.

Both nodes sit on one in-process bus (wire/inprocess.py, a python-can bus without the
threads, locks and copies of python-can's `virtual`, which stays available with
`bus_interface="virtual"`); every frame is really encoded, sent, received and decoded. Time is simulated: the gateway's loop sleeps until its next
deadline on a `SimulatedClock`, which steps the plant node at every plant tick on the
way. The gateway code is the same as in real time; only the clock and the bus differ.
Same seed -> same frames -> bit-identical results.
"""
from __future__ import annotations

import itertools
import time
from dataclasses import dataclass, field

import numpy as np

from rcp_gateway.algorithms import make_controller
from rcp_gateway.algorithms.reference import ReferenceConfig, ReferenceModel
from rcp_gateway.algorithms.vehicle import ControllerVehicleParams
from rcp_gateway.runtime.clock import SimulatedClock
from rcp_gateway.runtime.coverage import gateway_coverage
from rcp_gateway.runtime.gateway import Gateway, GatewayConfig
from rcp_gateway.evaluation.metrics import evaluate_run
from rcp_gateway.wire.bus import BusConfig, open_bus
from rcp_gateway.wire.codec import WHEELS, Codec
from rcp_gateway.wire.inprocess import InProcessBus
from sim_plant.kernel import TRUTH_INDEX
from sim_plant.maneuvers import Maneuver, make_maneuver
from sim_plant.node import PlantNode
from sim_plant.params import VehicleParams, load_vehicle
from sim_plant.plant import Plant, PlantConfig
from sim_plant.truth import truth_keys

_run_ids = itertools.count()
MAX_LOCKSTEP_S = 600.0     # simulated seconds of one lockstep run (a --maneuver csv table of 1e7 s grew 20 MB/s)

# truth() series kept for evaluation and plots
@dataclass
class RunResult:
    algorithm: str
    shadows: tuple[str, ...]
    maneuver: str
    maneuver_params: dict
    seed: int
    truth: dict[str, np.ndarray]          # plant truth at every plant tick
    gateway: dict[str, np.ndarray]        # gateway cycles: t, target pressures, mode, ...
    evaluation: dict
    interventions: dict                   # algorithm -> {"count", "episodes", "coverage", "status", "safe_state_s"}
    timing: dict = field(default_factory=dict)
    counters: dict = field(default_factory=dict)
    xcp: dict | None = None               # XCP session: counters, calibration changes (simulate(xcp=...))
    inputs: dict = field(default_factory=dict)   # what a re-run needs besides the above (run_inputs)

    def to_dict(self) -> dict:
        """The JSON of a run (`--json`). Everything but `timing` is deterministic."""
        ev = self.evaluation
        fm = ev.get("fmvss126")
        idx = ev.get("thesis_indexes", {})
        return {
            "algorithm": self.algorithm,
            "shadows": list(self.shadows),
            "maneuver": self.maneuver,
            "maneuver_params": self.maneuver_params,
            "seed": self.seed,
            **self.inputs,
            "fmvss126": fm,
            "interventions": self.interventions[self.algorithm]["count"],
            "intervention_counts": self.interventions[self.algorithm]["counts"],
            "intervention_episodes": self.interventions[self.algorithm]["episodes"],
            "coverage": self.interventions[self.algorithm].get("coverage"),
            "status": self.interventions[self.algorithm].get("status"),
            "shadow_interventions": {k: v for k, v in self.interventions.items() if k != self.algorithm},
            "peak_yaw_rate_dps": idx.get("peak_yaw_rate_dps"),
            "path_departure_m": idx.get("path_departure_m"),
            "yaw_angle_deg": idx.get("yaw_angle_deg"),
            "evaluation": ev,
            "counters": self.counters,
            "timing": self.timing,
            **({"xcp": self.xcp} if self.xcp is not None else {}),
        }


def simulate(maneuver: str | Maneuver = "sine-with-dwell", algorithm: str = "yaw-rate", *,
             shadows: tuple[str, ...] = (), seed: int = 0, vehicle: str | VehicleParams = "suv-thesis",
             rate_hz: float = 200.0, maneuver_params: dict | None = None,
             plant_config: PlantConfig | None = None, controller_options: dict | None = None,
             evaluate_as: str | None = None, bus_listeners=(), tick_hooks=(), faults=(),
             bus_interface: str = "inprocess", xcp=None, channel: str | None = None,
             sensor_faults=(), gateway_config: GatewayConfig | None = None) -> RunResult:
    """One lockstep closed-loop run.

    maneuver: a registered name (built with maneuver_params) or a ready `Maneuver`
    (maneuver_params are then only recorded). vehicle: a vehicle file name/path or a
    `VehicleParams` (e.g. `load_vehicle().replace(body={"mass": 2000.0})`); the plant runs
    that vehicle, the controller keeps the calibration of the vehicle's source file (an ESC
    is not re-calibrated when the car is loaded). plant_config: sensor delays / noise
    (`PlantConfig(seed=..., sensors=SensorConfig().with_extra_delay(imu=0.05))`; its seed
    then replaces `seed` for the noise). controller_options: gain overrides for
    `make_controller` (shadows run with their defaults). evaluate_as: the maneuver type
    whose evaluation applies (default: the maneuver's name; "sine-with-dwell" gives the
    FMVSS 126 processing to any input with its steer-reversal shape).
    bus_listeners: callables(msg) that see every frame on the bus (recording).
    tick_hooks: callables(t, node, gateway) called at every plant tick after the node
    (fault injection in tests).
    faults: `wire.faults.Fault`s (or their specs) on the bus, in simulated time. Each node's
    frames are faulted where they leave it (so a recording shows the faulted traffic); the
    flood frames come from the plant's side. Seeded from `seed`: a faulted run is reproducible.
    No faults: the buses are not wrapped at all (the clean run is untouched).
    sensor_faults: `sim_plant.sensors.SensorFault`s (or specs): a sensor stuck or offset inside
    its range, sending valid frames (the analytical-redundancy check's faults).
    gateway_config: replaces the GatewayConfig built from rate_hz, algorithm and shadows
    (those must then agree with it).
    bus_interface: "inprocess" (default) or python-can's "virtual": the same frames, the
    same results; virtual costs a deep copy and a locked queue per frame and receiver.
    xcp: an `rcp_gateway.xcp.XcpConfig`: the gateway serves XCP on CAN on the lockstep bus,
    then python-can's "virtual" (a master such as pyxcp joins it there, on `channel`, which
    is then given, not generated); the session's counters and calibration log are in the result.
    """
    maneuver_params = dict(maneuver_params or {})
    inputs = run_inputs(maneuver, vehicle, rate_hz, faults, sensor_faults, plant_config=plant_config,
                        controller_options=controller_options, evaluate_as=evaluate_as,
                        gateway_config=gateway_config)
    vehicle_params = vehicle if isinstance(vehicle, VehicleParams) else load_vehicle(vehicle)
    man = maneuver if isinstance(maneuver, Maneuver) else make_maneuver(maneuver, **maneuver_params)
    if not man.duration <= MAX_LOCKSTEP_S:   # the truth is kept per 1 ms tick: ~20 MB per simulated minute
        raise ValueError(f"maneuver {man.name!r} lasts {man.duration:g} s; a lockstep run is at most "
                         f"{MAX_LOCKSTEP_S:g} s of simulated time")
    maneuver = man.name if isinstance(maneuver, Maneuver) else maneuver
    config = plant_config or PlantConfig(seed=seed)
    plant = Plant(vehicle_params, man, config)
    if gateway_config is None:
        gateway_config = GatewayConfig(rate_hz=rate_hz, algorithm=algorithm, shadows=tuple(shadows))
    elif (gateway_config.rate_hz, gateway_config.algorithm, gateway_config.shadows) != (rate_hz, algorithm, tuple(shadows)):
        raise ValueError("gateway_config disagrees with rate_hz / algorithm / shadows")
    controller_vehicle = ControllerVehicleParams.from_toml(vehicle_params.source)

    channel = channel or f"rcp-lockstep-{next(_run_ids)}-{id(plant)}"   # channels are process-global
    bus_cfg = BusConfig(interface="virtual" if xcp is not None else bus_interface, channel=channel)
    gw_bus = open_bus(bus_cfg, preserve_timestamps=True)
    plant_bus = open_bus(bus_cfg, preserve_timestamps=True)
    tap = open_bus(bus_cfg, preserve_timestamps=True) if bus_listeners else None
    try:
        clock = SimulatedClock(tick=config.dt)
        fault_buses = {}
        if faults:
            from rcp_gateway.wire.faults import FaultyBus, parse_fault
            faults = tuple(parse_fault(f) if isinstance(f, str) else f for f in faults)
            fault_buses = {
                "gateway": FaultyBus(gw_bus, faults, clock, seed=f"{seed}:gateway", direction="tx", inject=False),
                "plant": FaultyBus(plant_bus, faults, clock, seed=f"{seed}:plant", direction="tx", inject=True)}
            gw_bus, plant_bus = fault_buses["gateway"], fault_buses["plant"]
        # Without tick hooks nothing reads the plant but through the bus, so the node may run the
        # steps of ticks with nothing to send in one call, later (PlantNode: same steps, same bits).
        node = PlantNode(plant_bus, Codec(), plant, sensor_faults=sensor_faults, defer_steps=not tick_hooks)
        controller = make_controller(algorithm, controller_vehicle, **(controller_options or {}))
        service = None
        if xcp is not None:
            from rcp_gateway.xcp import Registry, XcpService
            service = XcpService(Registry(controller, vehicle=controller_vehicle), xcp, rate_hz=rate_hz)
        gateway = Gateway(gw_bus, Codec(), gateway_config, clock, vehicle=controller_vehicle,
                          controller=controller, xcp=service)
        keys = truth_keys(vehicle_params)
        plant.record_truth([TRUTH_INDEX[k] for k in keys])    # one row per plant step = per tick

        def on_tick(t: float) -> None:
            node.tick(t)
            for hook in tick_hooks:
                hook(t, node, gateway)
            if tap is not None:
                while (msg := tap.recv(timeout=0.0)) is not None:
                    for listener in bus_listeners:
                        listener(msg)

        # nothing but the node at a tick (no hooks, no recording): the clock calls it directly.
        # Without hooks, a tick where the node has nothing to do is node.idle(t) (nothing has
        # arrived on either bus, so the recording has nothing to read either)
        if tick_hooks:
            clock.on_tick(on_tick)
        elif tap is not None:
            tap_queue = tap._queue if isinstance(tap, InProcessBus) else None
            clock.on_tick(on_tick, idle=None if tap_queue is None else (lambda t: not tap_queue and node.idle(t)))
        else:
            clock.on_tick(node.tick, idle=node.idle)
        for fb in fault_buses.values():   # delayed frames leave on the 1 ms tick, not the sender's next call
            clock.on_tick(lambda t, fb=fb: fb.pump())
        wall0, cpu0 = time.perf_counter(), time.process_time()
        gateway.run(duration=man.duration)
        node.catch_up()       # the steps of the last ticks
        wall, cpu = time.perf_counter() - wall0, time.process_time() - cpu0
    finally:
        for bus in (gw_bus, plant_bus, tap):
            if bus is not None:
                bus.shutdown()

    rows = plant.recorded_truth()
    truth = {k: rows[:, i].copy() for i, k in enumerate(keys)} if len(rows) else {}
    gw = _gateway_history(gateway)
    history = dict(truth)
    history["yaw_rate_ref"] = driver_reference(truth, controller_vehicle)
    evaluation = evaluate_run(history, maneuver=evaluate_as or maneuver)
    coverage = gateway_coverage(gateway)
    interventions = {name: {"count": det.count, "counts": det.counts(),
                            "episodes": [e.to_dict() for e in det.episodes],
                            "coverage": coverage[name]["coverage"], "status": coverage[name]["status"],
                            "safe_state_s": coverage[name]["safe_state_s"]}
                     for name, det in gateway.interventions.items()}
    timing = gateway.timing()
    timing.update(wall_s=wall, simulated_s=man.duration, real_time_factor=man.duration / wall if wall > 0 else None,
                  cpu_s=cpu, real_time_factor_cpu=man.duration / cpu if cpu > 0 else None)
    counters = {"gateway": gateway.counters.to_dict(), "plant_node": node.counters.to_dict(),
                "gateway_rejected_by_reason": dict(gateway.codec.stats.rejected),
                "gateway_e2e": dict(gateway.snapshot.e2e.counts)}
    if fault_buses:
        counters["faults"] = {side: fb.summary() for side, fb in fault_buses.items()}
    if node.sensor_faults is not None:
        counters["sensor_faults"] = dict(node.sensor_faults.samples)
    return RunResult(algorithm, tuple(shadows), maneuver, maneuver_params, seed, truth, gw,
                     evaluation, interventions, timing, counters,
                     service.report() if service is not None else None, inputs)


def _fault_spec(f, parse) -> tuple[str, bool]:
    """(the spec of a fault as the JSON keeps it, whether parsing it back gives the same fault)."""
    if isinstance(f, str):
        return f, True
    spec = str(f)
    try:
        return spec, parse(spec) == f
    except ValueError:
        return spec, False


def run_inputs(maneuver, vehicle, rate_hz: float, faults=(), sensor_faults=(), *, plant_config=None,
               controller_options=None, evaluate_as=None, gateway_config=None) -> dict:
    """What a run used besides maneuver, maneuver_params, algorithm, shadows and seed, as its JSON
    keeps it, so that `rerun` (the report's plots) runs the same closed loop again:
    vehicle (the name or path given), rate_hz, faults and sensor_faults (their specs),
    controller_options and evaluate_as where given. An input a JSON cannot hold (a Maneuver or
    a changed VehicleParams object, a PlantConfig, a GatewayConfig beyond rate and algorithms, a
    fault whose spec does not parse back to it) is named in "not_recorded": a re-run differs there."""
    from rcp_gateway.wire.faults import parse_fault
    from sim_plant.sensors import parse_sensor_fault
    not_recorded = []
    if isinstance(vehicle, VehicleParams):
        name = vehicle.name
        try:
            same = load_vehicle(name) == vehicle
        except (ValueError, OSError):
            same = False
        if not same and vehicle.source:
            try:
                name, same = vehicle.source, load_vehicle(vehicle.source) == vehicle
            except (ValueError, OSError):
                same = False
        if not same:
            not_recorded.append("vehicle (a VehicleParams that no vehicle file gives)")
        vehicle = name
    out = {"vehicle": str(vehicle), "rate_hz": float(rate_hz), "faults": [], "sensor_faults": []}
    for key, given, parse in (("faults", faults, parse_fault), ("sensor_faults", sensor_faults, parse_sensor_fault)):
        for i, f in enumerate(given):
            spec, exact = _fault_spec(f, parse)
            out[key].append(spec)
            if not exact:
                not_recorded.append(f"{key}[{i}] ({spec!r} does not parse back to the fault run)")
    if controller_options:
        out["controller_options"] = dict(controller_options)
    if evaluate_as is not None:
        out["evaluate_as"] = evaluate_as
    if isinstance(maneuver, Maneuver):
        not_recorded.append("maneuver (a Maneuver object: only its name and maneuver_params are kept)")
    if plant_config is not None:
        not_recorded.append("plant_config")
    if gateway_config is not None and gateway_config != GatewayConfig(
            rate_hz=gateway_config.rate_hz, algorithm=gateway_config.algorithm, shadows=gateway_config.shadows):
        not_recorded.append("gateway_config (beyond rate_hz, algorithm and shadows)")
    if not_recorded:
        out["not_recorded"] = not_recorded
    return out


DEFAULT_VEHICLE = "suv-thesis"
DEFAULT_RATE_HZ = 200.0


def rerun_assumed(run: dict) -> list[str]:
    """The inputs of a run JSON that a re-run takes as the defaults because the JSON does not
    have them (a JSON written before simulate recorded them): vehicle, rate_hz, faults."""
    return [k for k in ("vehicle", "rate_hz", "faults", "sensor_faults") if k not in run]


def rerun(run: dict) -> RunResult:
    """The closed loop of one `simulate --json` run (a RunResult.to_dict()) again, from its
    recorded inputs: every run is deterministic, so the same results. What the JSON does not
    have is the default (rerun_assumed: vehicle suv-thesis, 200 Hz, no faults)."""
    return simulate(run["maneuver"], run["algorithm"], shadows=tuple(run.get("shadows") or ()),
                    seed=run.get("seed", 0), maneuver_params=run.get("maneuver_params") or {},
                    vehicle=run.get("vehicle", DEFAULT_VEHICLE), rate_hz=float(run.get("rate_hz", DEFAULT_RATE_HZ)),
                    faults=tuple(run.get("faults") or ()), sensor_faults=tuple(run.get("sensor_faults") or ()),
                    controller_options=run.get("controller_options") or None,
                    evaluate_as=run.get("evaluate_as"))


def driver_reference(truth: dict, vehicle: ControllerVehicleParams) -> np.ndarray:
    """The driver-intended yaw rate of every run, from the true steering at the entry speed.

    The same reference model as the controllers', but fed the truth and the speed at the
    start of the record (the driver's intended speed; a coasting SwD loses ~1 % of it before
    BOS): so that the path departure and the yaw-rate RMSE of every run, uncontrolled
    included, are measured against one and the same intended path, not against each
    controller's estimate nor against a path that a braking or spinning car shortens.
    """
    model = ReferenceModel(vehicle, ReferenceConfig())
    t = truth["t"]
    out = np.empty_like(t)
    t_prev = 0.0
    v0 = float(truth["speed"][0])
    steer = truth["steering_wheel_angle"]
    if t.dtype == np.float64 and steer.dtype == np.float64:
        # Python floats instead of numpy scalars (.tolist(): the same doubles): the same IEEE
        # operations in the same order, half the time (numpy scalar arithmetic is slow);
        # tests/test_simulate_inputs.py checks the array bit for bit against the numpy-scalar loop
        ratio, update = vehicle.steering_ratio, model.update
        for i, (ti, swa) in enumerate(zip(t.tolist(), steer.tolist())):
            out[i] = update(swa / ratio, v0, ti - t_prev if i else t[1] - t[0]).yaw_rate_ref
            t_prev = ti
        return out
    for i, (ti, swa) in enumerate(zip(t, steer)):
        vx = v0
        out[i] = model.update(swa / vehicle.steering_ratio, vx, ti - t_prev if i else t[1] - t[0]).yaw_rate_ref
        t_prev = ti
    return out


def _gateway_history(gateway: Gateway) -> dict[str, np.ndarray]:
    rows = gateway.history
    out = {"t": np.array([r[0] for r in rows])}
    for i, w in enumerate(WHEELS):
        out[f"target_pressure_{w}_bar"] = np.array([r[1].target_pressure_bar[i] for r in rows])
    out["control_mode"] = np.array([int(r[1].control_mode) for r in rows])
    out["active"] = np.array([bool(r[1].active) for r in rows])
    out["yaw_moment_demand"] = np.array([r[1].yaw_moment_demand for r in rows])
    for key in ("yaw_rate_ref",):
        vals = [r[1].diagnostics.get(key) for r in rows]
        if any(v is not None for v in vals):
            out[key] = np.array([np.nan if v is None else v for v in vals], dtype=float)
    for j, shadow in enumerate(gateway.shadows):
        for i, w in enumerate(WHEELS):
            out[f"{shadow.name}:target_pressure_{w}_bar"] = np.array([r[2][j].target_pressure_bar[i] for r in rows])
    return out
