"""The simulated plant: vehicle + HCU + sensors, advanced in fixed steps.

    plant = Plant(load_vehicle("suv-thesis"), make_maneuver("sine-with-dwell", amplitude_deg=270))
    plant.advance_to(0.005); m = plant.measurements(); plant.command((0, 0, 0, 0), 1, plant.t)

Deterministic: the same vehicle, maneuver, config and call sequence give identical results;
noise depends only on the seed (one noise row per plant step, drawn in fixed blocks).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import motors as M
from . import vehicle as V
from .hydraulics import C_MODE, C_TIME, H_TIMEOUT, MODE_PASSIVE, MODE_PRESSURE_CONTROL, buffer_length, new_cmd, pack_hcu
from .kernel import D_DRIVER_BAR, D_HOLD, D_KP, D_MU_L, D_MU_R, D_VREF, NT, TRUTH_INDEX, TRUTH_NAMES, run_steps, fill_truth
from .maneuvers import Maneuver
from .params import VehicleParams
from .sensors import CHANNELS, MEASUREMENT_NAMES, SensorConfig, build_sensor_arrays

__all__ = ["Plant", "PlantConfig", "SensorConfig", "simulate_open_loop", "TRUTH_NAMES", "MEASUREMENT_NAMES"]

_BLOCK = 2048          # steps per noise / steering block
_REC_ROWS = 4096       # rows of record_truth()'s buffer: the kernel fills it, full ones are kept
_NUMBER = (int, float, np.floating, np.integer)


@dataclass(frozen=True)
class PlantConfig:
    dt: float = 1e-3                       # s, fixed step of vehicle, HCU and sensors
    seed: int = 0                          # sensor noise (and hub-force error) seed
    sensors: SensorConfig = field(default_factory=SensorConfig)
    driver_pressure_bar: float = 0.0       # what the fail-safe releases to
    speed_hold_gain: float = 2.0           # 1/s, driver's speed P gain in hold_speed maneuvers

    def __post_init__(self):
        if not (isinstance(self.dt, (int, float)) and 0.0 < self.dt <= 2e-3):
            raise ValueError(f"PlantConfig.dt must be in (0, 0.002] s (RK4 stability of the wheel/tyre modes), got {self.dt!r}")
        if not (self.driver_pressure_bar >= 0.0):
            raise ValueError(f"PlantConfig.driver_pressure_bar must be >= 0, got {self.driver_pressure_bar!r}")
        if not isinstance(self.seed, (int, np.integer)):
            raise ValueError(f"PlantConfig.seed must be an integer, got {self.seed!r}")


class Plant:
    def __init__(self, vehicle: VehicleParams, maneuver: Maneuver, config: PlantConfig = PlantConfig()):
        self.vehicle = vehicle
        self.maneuver = maneuver
        self.config = config
        dt = config.dt
        self.dt = dt
        self._p = V.pack_params(vehicle)
        self._hp = pack_hcu(vehicle, dt)
        self._x = V.initial_state(vehicle, maneuver.initial_speed)
        pd = float(config.driver_pressure_bar)
        self._pressure = np.full(4, min(pd, vehicle.hcu.max_pressure_bar))
        self._hbuf = np.full((4, buffer_length(vehicle, dt)), pd)
        self._cmd = new_cmd()
        self._mp = M.pack_motors(vehicle, dt)
        self._mtorque = np.zeros(4)
        self._mbuf = np.zeros((4, M.buffer_length(vehicle, dt)))
        self._mcmd = M.new_motor_cmd()
        self._motor_wheels = M.motor_wheels(vehicle)
        mu = vehicle.tyre.friction
        self._drv = np.zeros(6)
        self._drv[D_HOLD] = 1.0 if maneuver.hold_speed else 0.0
        self._drv[D_VREF] = maneuver.initial_speed
        self._drv[D_KP] = config.speed_hold_gain
        self._drv[D_MU_L] = mu if maneuver.mu_left is None else maneuver.mu_left
        self._drv[D_MU_R] = mu if maneuver.mu_right is None else maneuver.mu_right
        self._drv[D_DRIVER_BAR] = pd
        axle = vehicle.drivetrain.driven_axle
        self._drive_share = np.array({"front": [0.5, 0.5, 0, 0], "rear": [0, 0, 0.5, 0.5],
                                      "all": [0.25] * 4}[axle], dtype=float)
        self._i = 0
        # truth at t = 0
        self._truth = np.zeros(NT)
        swa0 = float(maneuver.steering_wheel_angle(0.0))
        u = V.make_inputs(swa0, mu_left=self._drv[D_MU_L], mu_right=self._drv[D_MU_R])
        aux = np.empty(V.NAUX)
        V.evaluate(self._x, u, self._p, aux)
        fill_truth(0.0, self._x, u, aux, self._pressure, self._cmd, self._pressure * 0.0,
                   0.0, True, self._p, self._truth)
        self._rng = np.random.default_rng(config.seed)
        self._s = build_sensor_arrays(config.sensors, dt, TRUTH_INDEX, self._truth, self._rng)
        self._blk_start = -_BLOCK     # no block yet
        self._swa = np.zeros(2 * _BLOCK + 1)
        self._noise = np.zeros((_BLOCK, len(CHANNELS)))
        self._no_rec = (np.zeros((0, NT)), np.zeros((0, len(CHANNELS))), np.zeros(1, dtype=np.int64))
        self._last_eval = np.zeros(2 * V.NX + V.NU + 1)   # run_steps' reuse of its last output evaluation
        self._rec_index = None        # record_truth(): which truth entries to keep after every step
        self._rec_rows: list[np.ndarray] = []

    # --- time ---------------------------------------------------------------------------
    @property
    def t(self) -> float:
        return self._i * self.dt

    def _new_block(self, start: int) -> None:
        self._blk_start = start
        times = (2 * start + np.arange(2 * _BLOCK + 1)) * (0.5 * self.dt)
        self._swa[:] = self.maneuver.steering_wheel_angle(times)
        # blocks are drawn in order, so the noise of step i depends only on the seed
        self._noise[:] = self._rng.standard_normal((_BLOCK, len(CHANNELS)))

    def advance_to(self, t: float, _rec=None, _rec_every=0) -> None:
        """Integrate in fixed dt steps up to t (the last step ending at or before t)."""
        if not math.isfinite(t):
            raise ValueError(f"advance_to: t must be finite, got {t!r}")
        target = int(math.floor(t / self.dt + 1e-6))
        if target < self._i:
            raise ValueError(f"advance_to: t = {t} is before the plant time {self.t}")
        keep = self._rec_index is not None and _rec is None
        if keep:     # record_truth(): the kernel copies the truth of every step into the buffer
            rt, rm, rp = self._rec_buf
            _rec_every = 1
        else:
            rt, rm, rp = self._no_rec if _rec is None else _rec
        s = self._s
        while self._i < target:
            if self._i >= self._blk_start + _BLOCK:
                self._new_block(self._i)
            n = min(target, self._blk_start + _BLOCK) - self._i
            if keep:
                n = min(n, _REC_ROWS)
                if rp[0] + n > _REC_ROWS:
                    self._keep_recorded()
            run_steps(self._i, n, self.dt, self._x, self._p, self._drive_share, self._drv,
                      self._swa, self._blk_start, self._noise, self._blk_start,
                      self._pressure, self._hbuf, self._cmd, self._hp,
                      self._mtorque, self._mbuf, self._mcmd, self._mp, self._truth,
                      s.ch_int, s.ch_f, s.ch_state, s.ch_ring, s.held, s.g_f, s.g_delay_steps,
                      _rec_every, rt, rm, rp, self._last_eval)
            self._i += n

    # --- HCU ----------------------------------------------------------------------------
    def command(self, target_pressure_bar, control_mode: int, t: float) -> None:
        """A valid 0x3A0 arrived at time t: target pressures FL, FR, RL, RR (bar) and the
        control mode (0 passive, 1 pressure control). Resets the HCU's command timeout."""
        tp = tuple(target_pressure_bar)
        if len(tp) != 4:
            raise ValueError(f"command: need 4 target pressures (FL, FR, RL, RR), got {len(tp)}")
        for v in tp:           # a loop, not all(generator): this runs every gateway cycle
            if not (isinstance(v, _NUMBER) and math.isfinite(v)):
                raise ValueError(f"command: target pressures must be finite numbers, got {tp!r}")
        if control_mode not in (MODE_PASSIVE, MODE_PRESSURE_CONTROL):
            raise ValueError(f"command: control_mode must be 0 (passive) or 1 (pressure control), got {control_mode!r}")
        if not math.isfinite(t):
            raise ValueError(f"command: t must be finite, got {t!r}")
        cmd = self._cmd
        cmd[0], cmd[1], cmd[2], cmd[3] = tp
        cmd[C_MODE] = control_mode
        cmd[C_TIME] = t

    def command_motors(self, target_torque, t: float) -> None:
        """A valid motor torque command arrived at time t: wheel torques FL, FR, RL, RR (N m,
        + drive, - regenerative). Resets the machines' command timeout (zero torque after it).
        Wheels without a machine ignore theirs; with an "axle" arrangement both wheels of an
        axle get the mean of their two targets (an open differential)."""
        if self.vehicle.motors is None:
            raise ValueError(f"command_motors: vehicle {self.vehicle.name!r} has no [motors]")
        tt = tuple(target_torque)
        if len(tt) != 4:
            raise ValueError(f"command_motors: need 4 wheel torques (FL, FR, RL, RR), got {len(tt)}")
        for v in tt:
            if not (isinstance(v, _NUMBER) and math.isfinite(v)):
                raise ValueError(f"command_motors: torques must be finite numbers, got {tt!r}")
        if not math.isfinite(t):
            raise ValueError(f"command_motors: t must be finite, got {t!r}")
        c = self._mcmd
        for w in range(4):
            c[w] = float(tt[w]) if w in self._motor_wheels else 0.0
        if self.vehicle.motors.arrangement == "axle":
            for a, b in ((0, 1), (2, 3)):
                c[a] = c[b] = 0.5 * (c[a] + c[b])
        c[M.MC_TIME] = t

    @property
    def motors_released(self) -> bool:
        """True while the machines are in their safe state (no valid torque command within
        the timeout): their request is zero torque. Always True without [motors]."""
        return (self.vehicle.motors is None
                or (self.t - self._mcmd[M.MC_TIME]) > self._mp[M.M_TIMEOUT] + 1e-9)

    @property
    def motor_torque(self) -> tuple:
        """The machines' torques now, N m at each wheel FL, FR, RL, RR."""
        return tuple(float(v) for v in self._mtorque)

    @property
    def hcu_released(self) -> bool:
        """True while the HCU is in fail-safe release (passive mode or command timeout)."""
        return bool(self._cmd[C_MODE] != MODE_PRESSURE_CONTROL
                    or (self.t - self._cmd[C_TIME]) > self._hp[H_TIMEOUT] + 1e-9)

    # --- outputs ------------------------------------------------------------------------
    def measurements(self) -> dict:
        """Latest sensor outputs (SI; pressures in bar), keys as sensors.MEASUREMENT_NAMES."""
        return dict(zip(MEASUREMENT_NAMES, self._s.held.tolist()))

    def measurement_values(self) -> list:
        """measurements()' values as a list, in sensors.MEASUREMENT_NAMES order (no dict)."""
        return self._s.held.tolist()

    def truth(self) -> dict:
        """True state at self.t, keys as kernel.TRUTH_NAMES."""
        return dict(zip(TRUTH_NAMES, self._truth.tolist()))

    def record_truth(self, index) -> None:
        """From now on keep the true state after every step, at the positions `index` of
        kernel.TRUTH_NAMES (recorded_truth() returns them): the same rows as truth_values()
        after each step, copied by the compiled loop, so that advance_to() may cover many
        steps in one call (the lockstep node's deferred steps) and still record each one."""
        self._rec_index = np.asarray(index, dtype=np.intp)
        self._rec_rows = []
        self._rec_buf = (np.empty((_REC_ROWS, NT)), np.empty((_REC_ROWS, len(CHANNELS))), np.zeros(1, dtype=np.int64))

    def _keep_recorded(self) -> None:
        """Move the buffer's rows (the kernel's rec_pos of them) to the kept ones, their `index` columns."""
        rt, _rm, rp = self._rec_buf
        if rp[0]:
            self._rec_rows.append(rt[:rp[0], self._rec_index])   # (a copy: the buffer is reused)
            rp[0] = 0

    def recorded_truth(self) -> np.ndarray:
        """The rows kept since record_truth(): one per step, (steps, len(index))."""
        self._keep_recorded()
        if not self._rec_rows:
            return np.zeros((0, len(self._rec_index)))
        return np.concatenate(self._rec_rows)

    def truth_values(self, index) -> np.ndarray:
        """The true state at self.t at the positions `index` of kernel.TRUTH_NAMES (a new
        array): what a recorder of every step wants, without a dict per step."""
        return self._truth[index]

    @property
    def state(self) -> np.ndarray:
        """Copy of the vehicle state vector (layout vehicle.STATE_NAMES)."""
        return self._x.copy()

    @property
    def force_sensor_errors(self) -> dict:
        """The constant hub-force errors drawn for this seed (zero unless force_error is on)."""
        return {k: v for k, v in self._s.bias_by_name.items() if v != 0.0}


def simulate_open_loop(vehicle: VehicleParams, maneuver: Maneuver, config: PlantConfig = PlantConfig(),
                       t_end: float | None = None, record_every: int = 1) -> dict:
    """Run the maneuver with no ESC and no bus (HCU passive). Returns histories sampled every
    `record_every` steps from t = 0: truth signals under their truth() names (incl. "t"), and
    sensor outputs under "meas_" + their measurements() name."""
    if not (isinstance(record_every, int) and record_every >= 1):
        raise ValueError(f"record_every must be an integer >= 1, got {record_every!r}")
    plant = Plant(vehicle, maneuver, config)
    t_end = maneuver.duration if t_end is None else float(t_end)
    n_steps = int(math.floor(t_end / config.dt + 1e-6))
    n_rec = n_steps // record_every + 1
    rt = np.zeros((n_rec, NT))
    rm = np.zeros((n_rec, len(CHANNELS)))
    rp = np.zeros(1, dtype=np.int64)
    rt[0] = plant._truth
    rm[0] = plant._s.held
    rp[0] = 1
    plant.advance_to(t_end, _rec=(rt, rm, rp), _rec_every=record_every)
    k = int(rp[0])
    out = {name: rt[:k, i].copy() for i, name in enumerate(TRUTH_NAMES)
           if vehicle.motors is not None or not name.startswith("em_")}   # no machines: no em series
    out.update({"meas_" + name: rm[:k, i].copy() for i, name in enumerate(MEASUREMENT_NAMES)})
    return out
