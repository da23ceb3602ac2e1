"""Control allocation: yaw-moment (and optional Fx, Fy) demand -> four wheel brake pressures.

Weighted least squares of SAE 2013-01-0712 eq. 19, solved with OSQP:

    x = argmin_{l <= x <= u} || W_v (B x - v) ||^2 + zeta || W_u x ||^2

x are the wheel pressures scaled by the maximum pressure (x = p / p_max, 0..1),
B the control effectiveness (eq. 15) of a brake pressure on [Fx, Fy, Mz], v the demand.
W_u per wheel: the SAE's dynamic brake weight (falling with the yaw-rate error) times a
term that grows with the wheel's tyre utilisation, whose share falls with the error too
(calm: spare the tyres that already work hardest; urgent: take the moment where it is).
Bounds (eq. 20-21): 0 and p_max, the pressure rate limits of the vehicle file's HCU model
([hcu] build/release rates) around the last command, and
the tyre's remaining longitudinal capacity (friction circle from the measured Fz and Fy,
when the hub-bearing sensors are on the bus). The problem is set up once; each cycle
updates q, l, u and the Hessian values (same sparsity) and warm-starts from the last
solution.

Sign conventions: ISO 8855, x forward, y left, Mz positive counter-clockwise. A brake
pressure only retards its wheel (p >= 0): braking a left wheel turns the car left.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Sequence

import numpy as np
import osqp
import scipy.sparse as sp

from rcp_gateway.frozen import dict_fill_is_init
from rcp_gateway.wire.codec import SteerState

import rcp_gateway.algorithms._allocation_kernel as _K   # (not "from . import": that is an import of the package)
from .vehicle import ActuatorModel, ControllerVehicleParams, actuator_models  # noqa: F401 (re-exported)

FL, FR, RL, RR = range(4)
_OVERSTEER, _UNDERSTEER = SteerState.OVERSTEER, SteerState.UNDERSTEER


@dataclass(frozen=True)
class AllocationConfig:
    method: str = "qp"                 # "qp" (WLS with osqp) or "rule" (single wheel baseline)
    # pressure rate limits, bar/s: None = the vehicle file's HCU model ([hcu] build_rate_bar_per_s,
    # release_rate_bar_per_s), resolved by ControlAllocator; a number overrides it (calibration)
    build_rate_bar_per_s: float | None = None
    release_rate_bar_per_s: float | None = None
    zeta: float = 0.1                  # SAE 2013-01-0712: weight of the actuation term
    weight_fx: float = 1e-9            # SAE: longitudinal demand ignored
    weight_fy: float = 1.0             # SAE: W_v = diag(1e-9, 1, 1); applied only if a lateral demand is given
    weight_mz: float = 1.0
    force_norm: float = 1000.0         # N: Fx, Fy errors in kN (our choice, scaled variables)
    moment_norm: float = 1000.0        # N m: Mz error in kN m (our choice)
    brake_weight_calm: float = 0.5     # SAE dynamic weight: W_u at zero yaw-rate error ...
    brake_weight_urgent: float = 0.1   # ... falling linearly to this ...
    weight_full_error: float = math.radians(10.0)  # ... at this |yaw-rate error| (our choice)
    # W_u of a wheel x (1 + utilisation_weight x share x its tyre's utilisation), share 1 at zero
    # yaw-rate error falling to 0 at weight_full_error (our choice, the issue's "weights from each
    # tyre's utilisation"): utilisation = |(Fx, Fy)| / (mu Fz) from the wheel's last brake force,
    # its side force and its normal load (0 where the loads are not known)
    utilisation_weight: float = 2.0
    dynamic: bool = True               # False: fixed_brake_weight and the full utilisation share held
    fixed_brake_weight: float = 0.3
    understeer_front_factor: float = 2.0  # understeer: prefer the inner rear (ESC practice)
    rear_in_oversteer: bool = False    # oversteer: rear brakes would cut rear grip further
    friction: float = 1.0              # mu for the tyre bound (same assumption as the reference)
    tyre_margin: float = 0.9           # use 90 % of the remaining capacity (Fz, Fy are measured +-5 % FS)
    eps: float = 1e-5                  # OSQP absolute/relative tolerance (scaled problem)
    max_iter: int = 400


@dataclass(frozen=True)
class AllocationResult:
    pressure_bar: tuple[float, float, float, float]
    yaw_moment: float                  # N m, realised by the pressures (B p)
    longitudinal_force: float          # N, realised
    lower_bar: tuple[float, float, float, float]
    upper_bar: tuple[float, float, float, float]
    status: str
    iterations: int


# AllocationResult is a frozen dataclass: its __init__ sets its 7 fields one by one through
# object.__setattr__ (about 1 us). The compiled path fills the instance's __dict__ in one go
# instead: the same immutable value (equal, hashed, printed and pickled alike, the fields in
# the same order; tests/test_perf_alloc.py). Only while the class has no __post_init__ and no
# __slots__ (nothing else its __init__ would do); otherwise __init__.
_RESULT_PLAIN = dict_fill_is_init(AllocationResult, ("pressure_bar", "yaw_moment", "longitudinal_force",
                                                     "lower_bar", "upper_bar", "status", "iterations"))
_ZERO4 = (0.0, 0.0, 0.0, 0.0)


_new, _setattr = object.__new__, object.__setattr__
_isfinite = math.isfinite
_f64 = np.float64


def _result(p, yaw, fx, lo, up, status, iters):
    """AllocationResult(tuple(p), yaw, fx, tuple(lo), tuple(up), status, iters), as allocate()
    builds it (tests/test_perf_alloc.py compares the two)."""
    if not _RESULT_PLAIN:
        return AllocationResult(tuple(p), yaw, fx, tuple(lo), tuple(up), status, iters)
    r = _new(AllocationResult)
    _setattr(r, "__dict__", {"pressure_bar": tuple(p), "yaw_moment": yaw, "longitudinal_force": fx,
                             "lower_bar": tuple(lo), "upper_bar": tuple(up), "status": status, "iterations": iters})
    return r


def effectiveness(vehicle: ControllerVehicleParams, steer_angle: float,
                  rear_steer_angle: float = 0.0) -> np.ndarray:
    """3x4 matrix: [Fx; Fy; Mz] per bar of brake pressure at FL FR RL RR (eq. 15).

    Read-only: the last matrix is kept and handed out again for the same vehicle and
    angles (a controller step asks for it twice: for its saturation and its allocation)."""
    return _effectiveness(vehicle, steer_angle, rear_steer_angle)[0]


def _effectiveness(vehicle, steer_angle, rear_steer_angle=0.0):
    """effectiveness() and the same numbers as rows of Python floats (the allocation reads
    single entries, and numpy's per-call cost is more than the arithmetic on them)."""
    global _last_effectiveness
    last = _last_effectiveness
    if last is not None and last[0] is vehicle and last[1] == steer_angle and last[2] == rear_steer_angle:
        return last[3]
    v = vehicle
    a, b = v.cg_to_front_axle, v.cg_to_rear_axle
    hf, hr = 0.5 * v.track_front, 0.5 * v.track_rear
    gf = v.torque_per_bar_front / v.rolling_radius   # N of brake force per bar
    gr = v.torque_per_bar_rear / v.rolling_radius
    cf, sf = math.cos(steer_angle), math.sin(steer_angle)
    cr, sr = math.cos(rear_steer_angle), math.sin(rear_steer_angle)
    # Brake force -g p along the wheel heading; Mz = x Fy - y Fx at wheel (x, y).
    rows = (
        (-gf * cf, -gf * cf, -gr * cr, -gr * cr),
        (-gf * sf, -gf * sf, -gr * sr, -gr * sr),
        (gf * (hf * cf - a * sf), -gf * (hf * cf + a * sf),
         gr * (hr * cr + b * sr), -gr * (hr * cr - b * sr)),
    )
    B = np.array(rows)
    B.flags.writeable = False
    # NaN angles are not kept (NaN != NaN would never hit, but must not stick either)
    _last_effectiveness = (vehicle, steer_angle, rear_steer_angle, (B, rows)) if steer_angle == steer_angle else None
    return B, rows


_last_effectiveness: tuple | None = None


def _forget_effectiveness():
    global _last_effectiveness
    _last_effectiveness = None


def _compiled_solver(solver: "osqp.OSQP"):
    """osqp >= 1.0's compiled solver object behind the Python interface, if it has the calls
    the allocation uses; None (use the public interface) otherwise, e.g. osqp 0.6."""
    ext = getattr(solver, "_solver", None)
    needed = ("update_data_vec", "update_data_mat", "solve", "info", "solution")
    return ext if ext is not None and all(hasattr(ext, n) for n in needed) else None


class ControlAllocator:
    """Turns generalised demands into wheel pressures. One instance per controller (it keeps
    the solver's warm start); deterministic for a given call sequence."""

    def __init__(self, vehicle: ControllerVehicleParams, config: AllocationConfig | None = None):
        self.vehicle = vehicle
        self._cfg = cfg = self.resolved(config or AllocationConfig())
        if cfg.method not in ("qp", "rule"):
            raise ValueError(f"allocation method {cfg.method!r}: use 'qp' or 'rule'")
        self.p_max = vehicle.max_pressure_bar
        n = 4
        rows, cols = [], []
        for j in range(n):          # full upper triangle, column-major: fixed sparsity
            for i in range(j + 1):
                rows.append(i)
                cols.append(j)
        self._rows = np.array(rows)
        self._cols = np.array(cols)
        self._diag = np.array([k for k, (i, j) in enumerate(zip(rows, cols)) if i == j])
        self._solver = None
        self._fresh = False
        self._ext = None            # osqp's compiled solver, when its interface exposes it
        self._ext_views = None
        self._gains = vehicle.torque_per_bar
        self._configure()

    @property
    def cfg(self) -> AllocationConfig:
        return self._cfg

    @cfg.setter
    def cfg(self, cfg: AllocationConfig) -> None:
        """A new config between two calls (a calibration write: ESC.retune()): what is worked
        out from it is worked out again (W_v, the compiled path's constants); the solver's warm
        start is kept (its settings, eps and max_iter, are the setup's)."""
        if cfg.method not in ("qp", "rule"):
            raise ValueError(f"allocation method {cfg.method!r}: use 'qp' or 'rule'")
        self._cfg = cfg
        self._configure()

    def _configure(self) -> None:
        cfg = self._cfg
        # W_v without / with a lateral demand (without one, the side force is free)
        self._wv = {fy: np.array([cfg.weight_fx / cfg.force_norm, w / cfg.force_norm,
                                  cfg.weight_mz / cfg.moment_norm])
                    for fy, w in ((False, 0.0), (True, cfg.weight_fy))}
        self._wv_floats = {fy: tuple(wv.tolist()) for fy, wv in self._wv.items()}
        self._rule_method = cfg.method == "rule"
        self._fast = self._fast_path()

    def _fast_path(self):
        """The compiled functions, their work array and its views; None (the general code
        only) without numba, or where a constant is not a plain float (an int
        in a calibration keeps Python's int arithmetic and result types in the general code)."""
        cfg, v = self.cfg, self.vehicle
        floats = (cfg.release_rate_bar_per_s, cfg.build_rate_bar_per_s, self.p_max, cfg.friction, cfg.tyre_margin,
                  v.rolling_radius, *self._gains, v.torque_per_bar_front, v.torque_per_bar_rear,
                  v.cg_to_front_axle, v.cg_to_rear_axle, v.track_front, v.track_rear,
                  *self._wv_floats[False], *self._wv_floats[True], cfg.zeta, cfg.weight_full_error,
                  cfg.brake_weight_calm, cfg.brake_weight_urgent, cfg.fixed_brake_weight, cfg.utilisation_weight,
                  cfg.understeer_front_factor)
        if (len(self._gains) != 4 or not all(type(x) is float for x in floats)
                or type(cfg.dynamic) is not bool or type(cfg.rear_in_oversteer) is not bool):
            return None
        compiled = _K.compiled()
        if compiled is None:
            return None
        consts = dict(release=cfg.release_rate_bar_per_s, build=cfg.build_rate_bar_per_s, pmax=self.p_max,
                      friction=cfg.friction, margin=cfg.tyre_margin, radius=v.rolling_radius,
                      g0=self._gains[0], g1=self._gains[1], g2=self._gains[2], g3=self._gains[3],
                      # as _effectiveness() works them out (the rear wheels' angle is 0.0)
                      gf=v.torque_per_bar_front / v.rolling_radius, gr=v.torque_per_bar_rear / v.rolling_radius,
                      a=v.cg_to_front_axle, b=v.cg_to_rear_axle, hf=0.5 * v.track_front, hr=0.5 * v.track_rear,
                      cr=math.cos(0.0), sr=math.sin(0.0),
                      zeta=cfg.zeta, dynamic=1.0 if cfg.dynamic else 0.0, wfe=cfg.weight_full_error,
                      calm=cfg.brake_weight_calm, urgent=cfg.brake_weight_urgent, fixed=cfg.fixed_brake_weight,
                      uw=cfg.utilisation_weight, uff=cfg.understeer_front_factor,
                      rear_in_oversteer=1.0 if cfg.rear_in_oversteer else 0.0)
        for fy, (x, y, z) in self._wv_floats.items():
            consts.update({f"wvx{int(fy)}": x, f"wvy{int(fy)}": y, f"wvz{int(fy)}": z})
        # one work array, 64-byte aligned; what numpy's BLAS reads are views of it shaped and
        # strided as the general code's own arrays (WB 3x4 C order and its transpose, -2 WB's
        # transpose 4x3 F order, the demand vector, the pressures), each on a 64-byte boundary
        buf = np.zeros(_K.WORK_SIZE + 8)
        off = (-buf.ctypes.data % 64) // 8
        w = buf[off:off + _K.WORK_SIZE]
        for i, name in enumerate(_K.CONSTANTS):
            w[_K.CONST + i] = consts[name]
        WB = w[_K.WB:_K.WB + 12].reshape(3, 4)
        N2 = w[_K.N2:_K.N2 + 12].reshape(3, 4)
        return (*_K.entry_points(compiled), w, WB, WB.T, N2.T, w[_K.VEC:_K.VEC + 3], w[_K.P:_K.P + 4],
                w[_K.LO_S:_K.LO_S + 4], w[_K.UP_S:_K.UP_S + 4], w[_K.PX:_K.PX + 10], np.zeros((3, 4)))

    def resolved(self, cfg: AllocationConfig) -> AllocationConfig:
        """cfg with the rate limits the vehicle's HCU model gives wherever cfg leaves them None."""
        if cfg.build_rate_bar_per_s is not None and cfg.release_rate_bar_per_s is not None:
            return cfg
        v = self.vehicle
        build = cfg.build_rate_bar_per_s if cfg.build_rate_bar_per_s is not None else v.build_rate_bar_per_s
        release = cfg.release_rate_bar_per_s if cfg.release_rate_bar_per_s is not None else v.release_rate_bar_per_s
        if not (build > 0 and release > 0):       # also NaN: a vehicle built without [hcu]
            raise ValueError(f"{v.source or 'vehicle'}: no [hcu] build/release rates for the allocation's "
                             f"rate limits (got {build!r}, {release!r})")
        return replace(cfg, build_rate_bar_per_s=build, release_rate_bar_per_s=release)

    def reset(self) -> None:
        """Forget the warm start (and OSQP's adapted rho): the next solve starts cold, so a
        reset controller repeats itself bit for bit."""
        if self._fresh:
            return
        self._solver = None
        self._ext = None

    def _setup(self) -> None:
        n = 4
        H = np.eye(n)
        P = sp.csc_matrix((H[self._rows, self._cols], (self._rows, self._cols)), shape=(n, n))
        A = sp.csc_matrix(np.eye(n))
        self._solver = osqp.OSQP()
        self._solver.setup(P, np.zeros(n), A, np.zeros(n), np.ones(n), verbose=False,
                           polishing=False, eps_abs=self.cfg.eps, eps_rel=self.cfg.eps,
                           warm_starting=True, max_iter=self.cfg.max_iter,
                           # 0 (the default) times the setup to pick the interval: that
                           # would make the result depend on the CPU load. Fixed instead.
                           adaptive_rho_interval=25)
        self._fresh = True
        self._ext = ext = _compiled_solver(self._solver)
        # osqp's info and solution as the live views its binding hands out (the same object at
        # every access: then reading them after a solve is reading the solver's own fields)
        self._ext_views = None
        if ext is not None and ext.info is ext.info and ext.solution is ext.solution:
            self._ext_views = (ext.info, ext.solution)

    # -- bounds ---------------------------------------------------------------
    def bounds(self, last_pressure_bar: Sequence[float], dt: float, steer_state: SteerState,
               normal_force: Sequence[float] | None = None,
               lateral_force: Sequence[float] | None = None) -> tuple[np.ndarray, np.ndarray]:
        lo, up = self._bounds(last_pressure_bar, dt, steer_state, normal_force, lateral_force)
        return np.array(lo), np.array(up)

    def _bounds(self, last_pressure_bar, dt, steer_state, normal_force, lateral_force):
        # Plain floats, four of them: numpy's per-call cost would be most of the work.
        # The same IEEE operations as the array expressions they replace, in the same order.
        cfg = self.cfg
        rel = cfg.release_rate_bar_per_s * dt
        build = cfg.build_rate_bar_per_s * dt
        if len(last_pressure_bar) != 4:
            raise ValueError(f"last_pressure_bar: 4 wheels, got {len(last_pressure_bar)}")
        lo, up = [], []
        for s, p in zip(self._static_upper(steer_state, normal_force, lateral_force), last_pressure_bar):
            p = float(p)
            low = p - rel
            low = 0.0 if 0.0 > low or low != low else low          # np.maximum(0.0, low)
            u = p + build
            u = s if s < u or s != s else u                         # np.minimum(s, u)
            lo.append(low)
            up.append(u if u > low or u != u else low)              # the release rate wins over every other upper bound
        return lo, up

    def static_upper(self, steer_state: SteerState, normal_force: Sequence[float] | None = None,
                     lateral_force: Sequence[float] | None = None) -> np.ndarray:
        """Upper pressure bounds without the rate limit: p_max, tyre capacity, wheel choice."""
        return np.array(self._static_upper(steer_state, normal_force, lateral_force))

    def _static_upper(self, steer_state, normal_force, lateral_force) -> list[float]:
        cfg = self.cfg
        pmax = self.p_max
        oversteer = steer_state == _OVERSTEER
        if normal_force is None:
            up = [pmax] * 4
        else:
            # min()/max() written out as the comparisons the builtins make (the same result,
            # NaN and -0.0 included: max(a, b) is b only if b > a, min(a, b) b only if b < a)
            up = []
            friction, margin, radius = cfg.friction, cfg.tyre_margin, self.vehicle.rolling_radius
            for i, (fz, gain) in enumerate(zip(normal_force, self._gains)):
                grip = friction * (0.0 if 0.0 > fz else fz)                 # max(fz, 0.0)
                if i < 2 and oversteer:
                    # Outer front in oversteer: its lost side force is part of the cure; only
                    # the lock limit (all grip as brake force) applies.
                    fx_left = grip
                else:
                    # Friction circle: brake force left beside the side force in use, so the
                    # brake does not cost side force the car needs (rear: stability).
                    fy = lateral_force[i] if lateral_force is not None else 0.0
                    room = grip * grip - fy * fy
                    fx_left = math.sqrt(0.0 if 0.0 > room else room)        # max(room, 0.0)
                t = margin * fx_left * radius / gain
                up.append(t if t < pmax else pmax)                          # min(pmax, t)
        if oversteer and not cfg.rear_in_oversteer:
            up[RL] = up[RR] = 0.0
        return up

    def brake_weight(self, yaw_rate_error: float) -> float:
        cfg = self.cfg
        if not cfg.dynamic:
            return cfg.fixed_brake_weight
        k = min(abs(yaw_rate_error) / cfg.weight_full_error, 1.0) if cfg.weight_full_error > 0 else 1.0
        return cfg.brake_weight_calm + (cfg.brake_weight_urgent - cfg.brake_weight_calm) * k

    def utilisation_share(self, yaw_rate_error: float) -> float:
        """How much the tyres' utilisation counts in W_u: 1 calm, 0 at the urgent error."""
        cfg = self.cfg
        if not cfg.dynamic:
            return 1.0
        k = min(abs(yaw_rate_error) / cfg.weight_full_error, 1.0) if cfg.weight_full_error > 0 else 1.0
        return 1.0 - k

    def utilisation(self, last_pressure_bar, normal_force, lateral_force) -> list[float]:
        """Each tyre's utilisation 0..1: |(Fx, Fy)| / (mu Fz), Fx the wheel's last brake force,
        Fy its side force in use; 0 everywhere without normal loads (nothing known)."""
        if normal_force is None:
            return [0.0] * 4
        mu, r = self.cfg.friction, self.vehicle.rolling_radius
        hypot = math.hypot
        out = []
        for i, (fz, gain, p) in enumerate(zip(normal_force, self._gains, last_pressure_bar)):
            fx = gain * float(p) / r
            fy = lateral_force[i] if lateral_force is not None else 0.0
            grip = mu * fz
            if grip > 0.0:
                u = hypot(fx, fy) / grip
                out.append(1.0 if 1.0 < u else u)                           # min(u, 1.0)
            else:
                out.append(1.0)
        return out

    # -- allocation -----------------------------------------------------------
    def allocate(self, yaw_moment_demand: float, steer_angle: float,
                 last_pressure_bar: Sequence[float], dt: float,
                 steer_state: SteerState = SteerState.NEUTRAL, yaw_rate_error: float = 0.0,
                 normal_force: Sequence[float] | None = None,
                 lateral_force: Sequence[float] | None = None,
                 longitudinal_demand: float | None = None,
                 lateral_demand: float | None = None) -> AllocationResult:
        """Wheel pressures for the demand (SAE 2013-01-0712 eq. 19-21; the module's docstring).

        The float parts run compiled (_allocation_kernel) when the inputs are plain floats
        (tuples of them) and finite (the rule method: its bounds); everything else takes
        _allocate_general(), the reference the fast path is tested
        against (tests/test_perf_alloc.py): the same results to the bit, the same errors."""
        fast = self._fast
        if fast is None or self._ext is None and self._solver is not None:
            return self._allocate_general(yaw_moment_demand, steer_angle, last_pressure_bar, dt, steer_state,
                                          yaw_rate_error, normal_force, lateral_force,
                                          longitudinal_demand, lateral_demand)
        prepare, hessian, clip, w, WB, WBT, N2T, vec, p, lo_s, up_s, Px, B = fast
        fz, fy, fxd, fyd = normal_force, lateral_force, longitudinal_demand, lateral_demand
        # plain floats only (a numpy scalar, an int, a list... keeps its own arithmetic there).
        # The last pressures the general code takes through float() anyway: any tuple of 4
        # numbers numba's unboxing takes (the same __float__), anything else raises in it.
        if (type(yaw_moment_demand) is not float or type(dt) is not float or type(yaw_rate_error) is not float
                or (fz is not None and (type(fz) is not tuple or len(fz) != 4
                                        or not type(fz[0]) is type(fz[1]) is type(fz[2]) is type(fz[3]) is float))
                or (fy is not None and (fz is None or type(fy) is not tuple or len(fy) != 4
                                        or not type(fy[0]) is type(fy[1]) is type(fy[2]) is type(fy[3]) is float))
                or (fxd is not None and type(fxd) is not float) or (fyd is not None and type(fyd) is not float)):
            return self._allocate_general(yaw_moment_demand, steer_angle, last_pressure_bar, dt, steer_state,
                                          yaw_rate_error, normal_force, lateral_force,
                                          longitudinal_demand, lateral_demand)
        vehicle = self.vehicle
        last = _last_effectiveness
        flags = ((0 if fz is None else 1) + (0 if fy is None else 2) + (4 if steer_state == _OVERSTEER else 0)
                 + (8 if steer_state == _UNDERSTEER else 0) + (0 if fxd is None else 32) + (0 if fyd is None else 64))
        try:
            if last is not None and last[0] is vehicle and last[1] == steer_angle and last[2] == 0.0:
                # effectiveness()'s matrix, kept for this angle: copied into B
                code = prepare(w, B, last[3][0], flags + 16, (yaw_moment_demand, 0.0, 0.0, dt, yaw_rate_error,
                                                             0.0 if fxd is None else fxd, 0.0 if fyd is None else fyd),
                               last_pressure_bar, _ZERO4 if fz is None else fz, _ZERO4 if fy is None else fy)
            else:
                # worked out into B, the allocator's own array. effectiveness()'s cache then
                # changes as the general code changes it, as far as any result can tell: it is
                # keyed on ==, so a kept +0.0 angle serves a -0.0 one (and the other way round);
                # any other angle's matrix is the same whether kept or worked out again.
                zero = steer_angle == 0.0
                if zero:
                    B = np.empty((3, 4))
                code = prepare(w, B, B, flags, (yaw_moment_demand, math.cos(steer_angle), math.sin(steer_angle), dt,
                                                  yaw_rate_error, 0.0 if fxd is None else fxd,
                                                  0.0 if fyd is None else fyd),
                               last_pressure_bar, _ZERO4 if fz is None else fz, _ZERO4 if fy is None else fy)
                if code >= 0:
                    if zero:
                        B.flags.writeable = False
                        self._keep_effectiveness(steer_angle, B)
                    else:
                        _forget_effectiveness()
        except Exception:           # anything odd (a division by zero in a calibration...): the reference
            code = -1
        if code < 0:
            return self._allocate_general(yaw_moment_demand, steer_angle, last_pressure_bar, dt, steer_state,
                                          yaw_rate_error, normal_force, lateral_force,
                                          longitudinal_demand, lateral_demand)
        if code == 0:
            status, iters = "fixed", 0
        elif self._rule_method:
            # the single-wheel rule on the same bounds (numpy arrays as the general code's)
            lo, up = w[_K.LO:_K.LO + 4], w[_K.UP:_K.UP + 4]
            pr = self._rule(yaw_moment_demand, B, lo, up, steer_state)
            realised = (B @ pr).tolist()
            return _result(pr.tolist(), realised[2], realised[0], lo.tolist(), up.tolist(), "rule", 0)
        else:
            if fz is None:
                util = _ZERO4
            else:
                # self.utilisation(): CPython's math.hypot, so here in Python
                p0, p1, p2, p3 = last_pressure_bar
                p0, p1, p2, p3 = float(p0), float(p1), float(p2), float(p3)
                g0, g1, g2, g3 = self._gains
                mu, r = self.cfg.friction, vehicle.rolling_radius
                z0, z1, z2, z3 = fz
                if fy is None:
                    y0 = y1 = y2 = y3 = 0.0
                else:
                    y0, y1, y2, y3 = fy
                hypot = math.hypot
                z0, z1, z2, z3 = mu * z0, mu * z1, mu * z2, mu * z3
                u0 = (hypot(g0 * p0 / r, y0) / z0) if z0 > 0.0 else 1.0
                u1 = (hypot(g1 * p1 / r, y1) / z1) if z1 > 0.0 else 1.0
                u2 = (hypot(g2 * p2 / r, y2) / z2) if z2 > 0.0 else 1.0
                u3 = (hypot(g3 * p3 / r, y3) / z3) if z3 > 0.0 else 1.0
                util = (1.0 if 1.0 < u0 else u0, 1.0 if 1.0 < u1 else u1,
                        1.0 if 1.0 < u2 else u2, 1.0 if 1.0 < u3 else u3)
            if self._solver is None:
                self._setup()
                if self._ext is None:          # osqp without the compiled interface: the general code
                    return self._allocate_general(yaw_moment_demand, steer_angle, last_pressure_bar, dt,
                                                  steer_state, yaw_rate_error, normal_force, lateral_force,
                                                  longitudinal_demand, lateral_demand)
            M = WBT @ WB                        # numpy's BLAS, as the general code
            q = N2T @ vec
            hessian(w, M, util)
            self._fresh = False
            ext = self._ext
            ext.update_data_vec(q, lo_s, up_s)
            ext.update_data_mat(Px, None, None, None)
            ext.solve()
            views = self._ext_views
            info, sol = (ext.info, ext.solution) if views is None else views
            status, iters, x = info.status, int(info.iter), sol.x
            if x is None or clip(w, x) < 0:
                # Never command a solver failure: the single-wheel rule is always defined
                lo, up = w[_K.LO:_K.LO + 4].tolist(), w[_K.UP:_K.UP + 4].tolist()
                B = B.copy()
                pr = self._rule(yaw_moment_demand, B, np.array(lo), np.array(up), steer_state)
                realised = (B @ pr).tolist()
                return AllocationResult(tuple(pr.tolist()), realised[2], realised[0], tuple(lo), tuple(up),
                                        f"fallback:{status}", iters)
        realised = (B @ p).tolist()
        p0, p1, p2, p3, l0, l1, l2, l3, u0, u1, u2, u3 = w[_K.P:_K.P + 12].tolist()
        if not _RESULT_PLAIN:
            return AllocationResult((p0, p1, p2, p3), realised[2], realised[0], (l0, l1, l2, l3),
                                    (u0, u1, u2, u3), status, iters)
        res = _new(AllocationResult)
        _setattr(res, "__dict__", {"pressure_bar": (p0, p1, p2, p3), "yaw_moment": realised[2],
                                   "longitudinal_force": realised[0], "lower_bar": (l0, l1, l2, l3),
                                   "upper_bar": (u0, u1, u2, u3), "status": status, "iterations": iters})
        return res

    def _keep_effectiveness(self, steer_angle, B):
        global _last_effectiveness
        _last_effectiveness = (self.vehicle, steer_angle, 0.0, (B, tuple(tuple(r) for r in B.tolist())))

    def _allocate_general(self, yaw_moment_demand: float, steer_angle: float,
                 last_pressure_bar: Sequence[float], dt: float,
                 steer_state: SteerState = SteerState.NEUTRAL, yaw_rate_error: float = 0.0,
                 normal_force: Sequence[float] | None = None,
                 lateral_force: Sequence[float] | None = None,
                 longitudinal_demand: float | None = None,
                 lateral_demand: float | None = None) -> AllocationResult:
        lo, up = self._bounds(last_pressure_bar, dt, steer_state, normal_force, lateral_force)
        B, rows = _effectiveness(self.vehicle, steer_angle)
        # A wheel whose braking yaws against the demand only releases: cancelling the excess
        # of a slowly releasing wheel with the opposite one would just brake the car.
        up = [low if e * yaw_moment_demand <= 0.0 else u for e, low, u in zip(rows[2], lo, up)]
        if not any(u > low for u, low in zip(up, lo)):
            # Nothing to decide: the bounds pin every wheel (this is also every cycle without
            # a demand: no QP is set up or solved for it, and the warm start is left as it was).
            p, status, iters = np.array(lo), "fixed", 0
        elif self.cfg.method == "rule":
            p, status, iters = self._rule(yaw_moment_demand, B, np.array(lo), np.array(up), steer_state), "rule", 0
        else:
            util = self.utilisation(last_pressure_bar, normal_force, lateral_force)
            p, status, iters = self._qp(yaw_moment_demand, B, lo, up, yaw_rate_error, steer_state,
                                        longitudinal_demand, lateral_demand, util, rows)
        realised = (B @ p).tolist()
        return AllocationResult(tuple(p.tolist()), realised[2], realised[0], tuple(lo), tuple(up),
                                status, iters)

    def _qp(self, mz, B, lo, up, yaw_rate_error, steer_state, fx_dem, fy_dem, util=(0.0,) * 4, rows=None):
        cfg = self.cfg
        pm = self.p_max
        # WB = W_v B p_max, effect per unit scaled pressure, weighted: the products of
        # wv[:, None] * (B * pm) on B's entries as floats (rows), into the same 3x4 C-order array
        wvx, wvy, wvz = self._wv_floats[fy_dem is not None]
        bx, by, bz = B.tolist() if rows is None else rows
        WB = np.array([[wvx * (e * pm) for e in bx], [wvy * (e * pm) for e in by], [wvz * (e * pm) for e in bz]])
        # W_u: brake_weight() and utilisation_share() share their k; the same operations
        if cfg.dynamic:
            k = min(abs(yaw_rate_error) / cfg.weight_full_error, 1.0) if cfg.weight_full_error > 0 else 1.0
            wb = cfg.brake_weight_calm + (cfg.brake_weight_urgent - cfg.brake_weight_calm) * k
            share = 1.0 - k
        else:
            wb, share = cfg.fixed_brake_weight, 1.0
        ku = cfg.utilisation_weight * share
        front = cfg.understeer_front_factor if steer_state == _UNDERSTEER else 1.0
        zeta = cfg.zeta
        dz = []                                           # zeta wu^2 per wheel
        for i, u in enumerate(util):
            x = wb * (1.0 + ku * u) * (front if i < 2 else 1.0)
            dz.append(zeta * (x * x))
        # H = 2 (WB' WB + zeta diag(wu^2)), upper triangle. numpy (BLAS) for the products, as
        # before: a sum in another order or without FMA differs in the last bit, and so would
        # every pressure after it. The rest on the entries as floats: the diagonal term added
        # to the diagonal only (off it, the old full-matrix sum added +0.0 to a nonzero entry:
        # nothing), then times 2, the same two roundings as the array expressions before.
        m0, m1, m2, m3 = (WB.T @ WB).tolist()
        d0, d1, d2, d3 = dz
        Px = np.array([(m0[0] + d0) * 2.0,                                  # column-major upper
                       m0[1] * 2.0, (m1[1] + d1) * 2.0,                     # triangle: the order of
                       m0[2] * 2.0, m1[2] * 2.0, (m2[2] + d2) * 2.0,        # self._rows, self._cols
                       m0[3] * 2.0, m1[3] * 2.0, m2[3] * 2.0, (m3[3] + d3) * 2.0])
        q = -2.0 * WB.T @ np.array([wvx * (0.0 if fx_dem is None else float(fx_dem)),
                                    wvy * (0.0 if fy_dem is None else float(fy_dem)), wvz * float(mz)])
        if self._solver is None:
            self._setup()
        self._fresh = False
        lo_s = np.array([x / pm for x in lo])
        up_s = np.array([x / pm for x in up])
        ext = self._ext
        if ext is not None:
            # osqp's own update() and solve() in a few calls: its Python wrapper clips l/u
            # to +-OSQP_INFTY (ours are in [0, 1]), caches for derivatives and builds a
            # namespace of every info field, which cost more than the solve, for nothing we use.
            ext.update_data_vec(q, lo_s, up_s)
            ext.update_data_mat(Px, None, None, None)
            ext.solve()
            info = ext.info
            status, iters, x = info.status, int(info.iter), ext.solution.x
        else:
            self._solver.update(q=q, l=lo_s, u=up_s, Px=Px)
            res = self._solver.solve(raise_error=False)
            status, iters, x = res.info.status, int(res.info.iter), res.x
        xs = None if x is None else x.tolist()
        if xs is None or not all(map(math.isfinite, xs)):
            # Never command a solver failure: the single-wheel rule is always defined. (An
            # iterate stopped at max_iter is finite and, clipped to the bounds, still safe.)
            return self._rule(mz, B, np.array(lo), np.array(up), steer_state), f"fallback:{status}", iters
        # exact bounds (ADMM meets them to eps)
        p = []
        for v, low, u in zip(xs, lo, up):
            v = v * pm
            v = v if v > low or v != v else low                     # np.maximum(v, low)
            p.append(v if v < u or v != v else u)                   # np.minimum(v, u)
        p = np.array(p)
        return p, status, iters

    @staticmethod
    def _rule(mz, B, lo, up, steer_state):
        """Baseline: one wheel. Oversteer -> the front wheel whose braking yaws against the
        excess (outer front); understeer -> the rear wheel that yaws into the turn (inner rear)."""
        p = lo.copy()                                     # the others release as fast as allowed
        if mz == 0.0:
            return p
        eff = B[2]
        if steer_state == SteerState.UNDERSTEER:
            cands = (RL, RR)
        else:
            cands = (FL, FR)
        i = max(cands, key=lambda k: eff[k] * math.copysign(1.0, mz))
        if eff[i] * mz <= 0:
            return p
        rest = mz - float(eff @ p) + eff[i] * p[i]        # what wheel i must give
        p[i] = min(max(rest / eff[i], lo[i]), up[i])
        return p


# =========================================================================== brakes + motors
#
# Allocation over mixed actuators (issue 16): friction brakes and, where the car has them,
# electric machines, with each actuator's dynamics in the bounds. Separate from the
# brakes-only ControlAllocator above, which the ESCs use unchanged.
#
# Variables: wheel torques in N m, brakes T_b >= 0 (retarding) at FL FR RL RR, then the machines'
# T_m (+ drive, - regenerative) at the wheels that have one. Effectiveness on [Fx, Fy, Mz] per
# N m: a brake torque T_b gives the force -T_b / r_e along the wheel heading, a machine torque
# +T_m / r_e (eq. 15 of SAE 2013-01-0712 with B_emotor = -B_brake for braking, eq. 16).
#
# Bounds (eq. 20-21 and the brake-blending chapter's constraints): each actuator is a pure
# dead time d plus a first-order lag tau with rate limits, as in the plant. A command sent now
# acts only after d; so the bounds are the position limits intersected with the rate limits
# times the sample time Ts around the actuator's PREDICTED state when the command starts to
# act: the modelled output advanced through the commands still in the dead-time pipeline (d
# rounded to whole samples: 15 ms -> 3 samples of 5 ms, 0.5 ms -> 0). The models come from the
# vehicle file ([hcu] + [brakes], [motors]), not from constants here.
#
# W_u per actuator type with the SAE's dynamic scheduling (section "dynamic weights": the
# friction brake's weight falls from 0.5 to 0.1 in direct ratio with the yaw-rate error, the
# electric machine's weight is constant), so the split between brakes and machines moves from
# the "energy" optimum (machines, recuperating) to the "safety" optimum (brakes too) as the
# error grows. A weight scales each actuator's torque normalised by its range.


@dataclass(frozen=True)
class BlendingConfig:
    zeta: float = 0.1                  # SAE 2013-01-0712: weight of the actuation term
    weight_fx: float = 1e-9            # SAE: W_v = diag(1e-9, 1, 1)
    weight_fy: float = 1.0
    weight_mz: float = 1.0
    force_norm: float = 1000.0         # N (scaled problem, as ControlAllocator)
    moment_norm: float = 1000.0        # N m
    brake_weight_calm: float = 0.5     # SAE: friction brake 0.5 at zero yaw-rate error ...
    brake_weight_urgent: float = 0.1   # ... to 0.1 in direct ratio with the error
    motor_weight: float = 0.1          # SAE: "the weight for brake torque of electric motor is constant"
    weight_full_error: float = math.radians(10.0)   # |yaw-rate error| of the urgent weight (our choice, as above)
    dynamic: bool = True               # False: the fixed weights below instead of the schedule
    fixed_brake_weight: float = 0.3
    fixed_motor_weight: float = 0.1
    eps: float = 1e-7
    max_iter: int = 4000


@dataclass(frozen=True)
class BlendState:
    """The allocator's memory between samples: each actuator's modelled output and the
    commands still in its dead-time pipeline (oldest first)."""
    output: tuple[float, ...]
    pipeline: tuple[tuple[float, ...], ...]


@dataclass(frozen=True)
class BlendResult:
    brake_torque: tuple[float, float, float, float]   # N m per wheel (>= 0)
    motor_torque: tuple[float, float, float, float]   # N m per wheel (0 without a machine)
    command: tuple[float, ...]                        # per actuator, in actuator_models order
    lower: tuple[float, ...]                          # this sample's bounds per actuator
    upper: tuple[float, ...]
    predicted: tuple[float, ...]                      # the predicted state the bounds are around
    realised: tuple[float, float, float]              # [Fx, Fy, Mz] of the command (B u)
    weights: tuple[float, ...]                        # W_u diagonal used
    status: str


# BlendState and BlendResult are built on the compiled path by filling their __dict__ (as
# AllocationResult above): only while that is what their __init__ does
_STATE_PLAIN = dict_fill_is_init(BlendState, ("output", "pipeline"))
_BLEND_PLAIN = dict_fill_is_init(BlendResult, ("brake_torque", "motor_torque", "command", "lower", "upper",
                                               "predicted", "realised", "weights", "status"))


def _lag_step(y: float, u: float, m: ActuatorModel, ts: float) -> float:
    """The actuator model's output one sample on (after its dead time): lag, rate limits."""
    dy = (u - y) * (1.0 - math.exp(-ts / m.lag))
    dy = min(max(dy, -m.rate_down * ts), m.rate_up * ts)
    return min(max(y + dy, m.lower), m.upper)


class _LagStep:
    """_lag_step for one actuator and sample time, its constants worked out once: the same
    operations on the same numbers (min()/max() written out as the comparisons the builtins
    make: max(a, b) is b only if b > a, min(a, b) b only if b < a; NaN and -0.0 included)."""
    __slots__ = ("k", "dy_min", "dy_max", "lower", "upper")

    def __init__(self, m: ActuatorModel, ts: float):
        self.k = 1.0 - math.exp(-ts / m.lag)
        self.dy_min, self.dy_max = -m.rate_down * ts, m.rate_up * ts
        self.lower, self.upper = m.lower, m.upper

    def __call__(self, y: float, u: float) -> float:
        dy = (u - y) * self.k
        dy = self.dy_min if self.dy_min > dy else dy
        dy = self.dy_max if self.dy_max < dy else dy
        y = y + dy
        y = self.lower if self.lower > y else y
        return self.upper if self.upper < y else y


class BlendedAllocator:
    """Yaw-moment (and optional Fx, Fy) demand -> brake and machine torques. A pure step:
    `step(state, ...) -> (result, new state)`; the osqp instance is only a warm start (reset()
    makes a rerun bit-identical)."""

    def __init__(self, vehicle: ControllerVehicleParams, actuators: Sequence[ActuatorModel] | None,
                 ts: float, config: BlendingConfig | None = None):
        """actuators: None = the vehicle's own (its file's [hcu], [brakes], [motors])."""
        if not ts > 0:
            raise ValueError(f"sample time must be > 0, got {ts!r}")
        actuators = vehicle.actuators if actuators is None else actuators
        if not actuators:
            raise ValueError(f"{vehicle.source or 'vehicle'}: no actuator models to allocate over")
        self.vehicle, self.actuators, self.ts = vehicle, tuple(actuators), float(ts)
        self._cfg = config or BlendingConfig()
        self.n = len(self.actuators)
        self._dead = [int(round(m.dead_time / self.ts)) for m in self.actuators]
        self._scale = np.array([max(abs(m.lower), abs(m.upper)) for m in self.actuators])
        # full upper triangle, column-major: a fixed sparsity (an exact zero stays an entry)
        self._iu = np.array([(i, j) for j in range(self.n) for i in range(j + 1)]).T
        self._solver = None
        self._ext = None            # osqp's compiled solver, when its interface exposes it
        self._scale_items = tuple(self._scale)          # numpy scalars, as iterating the array gave
        self._scale_floats = tuple(self._scale.tolist())
        self._pairs = tuple(zip(self._iu[0].tolist(), self._iu[1].tolist()))
        self._steps = tuple(_LagStep(m, self.ts) for m in self.actuators)
        self._limits = tuple((m.lower, m.upper, m.rate_down * self.ts, m.rate_up * self.ts) for m in self.actuators)
        # (wheel, per-N-m sign) of each actuator's column in the effectiveness: a brake N m
        # retards, a machine's + N m drives
        gains = self.vehicle.torque_per_bar
        self._columns = tuple((m.wheel, gains[m.wheel], m.kind == "brake") for m in self.actuators)
        self._eff_key = None        # the brake effectiveness the cached matrix was built from
        self._eff = None
        self._eff_cols = None       # the same matrix as its columns of floats
        self._eff_t = None          # its transpose (n x 3, C order), what the compiled code reads
        self._inf = None
        self._configure()

    @property
    def cfg(self) -> BlendingConfig:
        return self._cfg

    @cfg.setter
    def cfg(self, cfg: BlendingConfig) -> None:
        """A new config between two steps (a calibration write, rcp_gateway.xcp.registry): W_v
        and the compiled path's constants are worked out again; the state and the solver's warm
        start are kept (its settings, eps and max_iter, are the setup's)."""
        self._cfg = cfg
        self._configure()

    def _configure(self) -> None:
        c = self._cfg
        self._wv = {fy: np.array([c.weight_fx / c.force_norm, w / c.force_norm, c.weight_mz / c.moment_norm])
                    for fy, w in ((False, 0.0), (True, c.weight_fy))}
        # Per-call work on plain floats (numpy's per-call cost is more than the arithmetic on
        # a few numbers; the BLAS products stay numpy's): the same numbers as float copies.
        self._wv_floats = {fy: tuple(wv.tolist()) for fy, wv in self._wv.items()}
        self._cur = None            # the BlendState whose output and pipelines the work array holds
        self._bfast = self._blend_fast_path()

    def _blend_fast_path(self):
        """The compiled functions (_allocation_kernel's blended part), the work array and its
        views; None (the general code only) without numba or where a number the float work
        uses is not a plain float (an int keeps Python's int arithmetic and result types in
        the general code), or an actuator's wheel is not one of the four."""
        c, n = self.cfg, self.n
        floats = [c.zeta, c.brake_weight_calm, c.brake_weight_urgent, c.motor_weight, c.weight_full_error,
                  c.fixed_brake_weight, c.fixed_motor_weight, *self._wv_floats[False], *self._wv_floats[True],
                  *self._scale_floats]
        for m, st, lim in zip(self.actuators, self._steps, self._limits):
            floats += [m.lower, m.upper, st.k, st.dy_min, st.dy_max, st.lower, st.upper, *lim]
        for wheel, gain, _ in self._columns:
            if type(wheel) is not int or not 0 <= wheel < 4:
                return None
            floats.append(gain)
        if (not all(type(x) is float for x in floats) or type(c.dynamic) is not bool
                or not (_BLEND_PLAIN and _STATE_PLAIN)):
            return None
        compiled = _K.blend_compiled()
        if compiled is None:
            return None
        dmax = max(self._dead)
        off, size = _K.blend_layout(n, dmax)
        buf = np.zeros(size + 8)
        w = buf[(-buf.ctypes.data % 64) // 8:][:size]
        w[0], w[1] = n, dmax
        for k, name in enumerate(_K.B_REGIONS):
            w[2 + k] = off[name]
        for i, (m, st, lim, sc, (wheel, gain, brake), d) in enumerate(zip(
                self.actuators, self._steps, self._limits, self._scale_floats, self._columns, self._dead)):
            w[off["AC"] + _K.B_AC * i:off["AC"] + _K.B_AC * (i + 1)] = (
                st.k, st.dy_min, st.dy_max, st.lower, st.upper, lim[0], lim[1], lim[2], lim[3], sc,
                1.0 if brake else 0.0, wheel, gain)
            w[off["DEAD"] + i] = d
        g = off["G"]
        w[g:g + 14] = (*self._wv_floats[False], *self._wv_floats[True], c.zeta, 1.0 if c.dynamic else 0.0,
                       c.weight_full_error, c.brake_weight_calm, c.brake_weight_urgent, c.motor_weight,
                       c.fixed_brake_weight, c.fixed_motor_weight)
        view = {name: w[off[name]:off[name] + size_] for name, size_ in
                (("U", n), ("PRED", n), ("LO", n), ("UP", n), ("LOS", n), ("UPS", n), ("WU", n),
                 ("PX", n * (n + 1) // 2), ("PICK", n), ("OUT", n), ("VEC", 3))}
        WBT = w[off["WBT"]:off["WBT"] + 3 * n].reshape(n, 3)      # WB' as the general code's: C order, and
        N2T = w[off["N2T"]:off["N2T"] + 3 * n].reshape(n, 3)      # WB its F-order transpose (the same buffer)
        pipe = w[off["PIPE"]:off["PIPE"] + n * max(dmax, 1)].reshape(n, max(dmax, 1))
        # the brakes and machines summed per wheel: the usual layout (4 brakes FL..RR, then
        # none or 4 machines FL..RR) written out, any other one in a loop
        plan = tuple((brake, wheel) for wheel, _, brake in self._columns)
        usual = plan in (tuple((True, k) for k in range(4)),
                         tuple((True, k) for k in range(4)) + tuple((False, k) for k in range(4)))
        return (*_K.entry_points(compiled[:5]), w, WBT, WBT.T, N2T, view["VEC"], view["U"], view["PRED"],
                view["LO"], view["UP"], view["LOS"], view["UPS"], view["WU"], view["PX"], view["PICK"],
                view["OUT"], pipe, plan, usual, _K.entry_points(compiled[5:])[0])

    def _load(self, state) -> bool:
        """Put a BlendState the work array does not hold into it; False (the general code)
        if it is not one of this allocator's shape with plain floats."""
        if type(state) is not BlendState:
            return False
        out, pipes = state.output, state.pipeline
        if type(out) is not tuple or type(pipes) is not tuple or len(out) != self.n or len(pipes) != self.n:
            return False
        for y, p, d in zip(out, pipes, self._dead):
            if type(y) is not float or type(p) is not tuple or len(p) != d or not all(type(u) is float for u in p):
                return False
        fast = self._bfast
        fast[19][:] = out
        pipe = fast[20]
        for i, (p, d) in enumerate(zip(pipes, self._dead)):
            if d:
                pipe[i, :d] = p
        self._cur = state
        return True

    def initial_state(self) -> BlendState:
        return BlendState(tuple(0.0 for _ in self.actuators),
                          tuple(tuple(0.0 for _ in range(d)) for d in self._dead))

    def reset(self) -> None:
        self._solver = None
        self._ext = None

    def weights(self, yaw_rate_error: float) -> np.ndarray:
        return np.array(self._weights(yaw_rate_error))

    def _weights(self, yaw_rate_error: float) -> list[float]:
        c = self.cfg
        if c.dynamic:
            k = min(abs(yaw_rate_error) / c.weight_full_error, 1.0) if c.weight_full_error > 0 else 1.0
            wb, wm = c.brake_weight_calm + (c.brake_weight_urgent - c.brake_weight_calm) * k, c.motor_weight
        else:
            wb, wm = c.fixed_brake_weight, c.fixed_motor_weight
        wb, wm = float(wb), float(wm)               # as np.array() stores them
        return [wb if m.kind == "brake" else wm for m in self.actuators]

    def effectiveness(self, steer_angle: float) -> np.ndarray:
        """3 x n: [Fx; Fy; Mz] per N m of each actuator's torque. Read-only: kept and handed
        out again while the brakes' effectiveness() is the same (the same angle)."""
        key = _effectiveness(self.vehicle, steer_angle)
        if key is not self._eff_key and self._bfast is not None:
            # the same columns, compiled: E = B' (n x 3, C order), B its transpose as before
            E = np.empty((self.n, 3))
            try:
                self._bfast[0](self._bfast[5], key[0], E)
                ok = True
            except Exception:       # a gain of 0...: the general code, its error
                ok = False
            if ok:
                E.flags.writeable = False
                self._eff_key, self._eff, self._eff_cols, self._eff_t = key, E.T, E.tolist(), E
        if key is not self._eff_key:
            rows = key[1]                                     # per bar of brake pressure
            cols = []
            for wheel, gain, brake in self._columns:
                per_nm = [rows[0][wheel] / gain, rows[1][wheel] / gain, rows[2][wheel] / gain]   # a brake N m
                cols.append(per_nm if brake else [-x for x in per_nm])
            B = np.array(cols).T
            B.flags.writeable = False
            self._eff_key, self._eff, self._eff_cols, self._eff_t = key, B, cols, None
        return self._eff

    def predicted(self, state: BlendState) -> list[float]:
        """Each actuator's modelled output once the commands in its pipeline have acted."""
        out = []
        for lag, y, pipe in zip(self._steps, state.output, state.pipeline):
            for u in pipe:
                y = lag(y, u)
            out.append(y)
        return out

    def bounds(self, state: BlendState) -> tuple[list[float], list[float], list[float]]:
        pred = self.predicted(state)
        lo, up = [], []
        for (lower, upper, down, rise), y in zip(self._limits, pred):
            low, high = y - down, y + rise
            lo.append(low if low > lower else lower)                # max(m.lower, low)
            up.append(high if high < upper else upper)              # min(m.upper, high)
        return lo, up, pred

    def step(self, state: BlendState, yaw_moment_demand: float, steer_angle: float = 0.0,
             yaw_rate_error: float = 0.0, longitudinal_demand: float | None = None,
             lateral_demand: float | None = None) -> tuple[BlendResult, BlendState]:
        """One sample: the bounds around the predicted state, the QP, the state advanced by
        the command. The float work runs compiled (_allocation_kernel) for plain finite floats
        and a state of plain floats; everything else takes _step_general(), the reference the
        fast path is tested against (tests/test_perf_alloc5.py): the same results to the bit
        (and the same types: a command entry the clip kept is a numpy scalar there), the same
        errors."""
        fast = self._bfast
        fxd, fyd = longitudinal_demand, lateral_demand
        if (fast is None or type(yaw_moment_demand) is not float or type(steer_angle) is not float
                or type(yaw_rate_error) is not float or (fxd is not None and type(fxd) is not float)
                or (fyd is not None and type(fyd) is not float)
                or not (_isfinite(yaw_moment_demand) and _isfinite(steer_angle) and _isfinite(yaw_rate_error))
                or (state is not self._cur and not self._load(state))):
            return self._step_general(state, yaw_moment_demand, steer_angle, yaw_rate_error, fxd, fyd)
        (_, prepare, hessian, finish, advance, w, WBT, WB, N2T, vec, U, PRED, LO, UP, LOS, UPS, WU, PX, PICK,
         OUT, _, plan, usual, _) = fast
        B = self.effectiveness(steer_angle)
        ext = self._ext
        try:
            code = prepare(w, self._eff_t, (yaw_moment_demand, yaw_rate_error, 0.0 if fxd is None else fxd,
                                            0.0 if fyd is None else fyd, 0.0 if ext is None else self._inf),
                           (0 if fxd is None else 1) + (0 if fyd is None else 2))
        except Exception:           # anything odd (an actuator whose range is 0...): the reference
            code = -1
        if code < 0 or (code == 1 and ext is None):
            # a value not finite, or the solver not set up yet (or without its compiled interface)
            return self._step_general(state, yaw_moment_demand, steer_angle, yaw_rate_error, fxd, fyd)
        if code == 0:
            status = "fixed"
            cmd = U.tolist()
            u = cmd                                       # list(lo): plain floats
        else:
            M = WBT @ WB                                  # numpy's BLAS, as the general code
            q = N2T @ vec
            hessian(w, M)
            ext.update_data_vec(q, LOS, UPS)
            ext.update_data_mat(PX, None, None, None)
            ext.solve()
            status, x = ext.info.status, ext.solution.x
            if x is None or finish(w, x) < 0:
                lo = LO.tolist()
                u = list(lo if yaw_moment_demand == 0 else [min(max(0.0, low), u) for low, u in zip(lo, UP.tolist())])
                return self._result(state, B, u, lo, UP.tolist(), PRED.tolist(), WU.tolist(), f"fallback:{status}")
            cmd = U.tolist()
            # where the clip kept x s, the general code's entry is the numpy scalar x * s
            u = [_f64(v) if k else v for v, k in zip(cmd, PICK.tolist())]
        if usual:
            if len(u) == 8:
                u0, u1, u2, u3, u4, u5, u6, u7 = u
                brake, motor = (0.0 + u0, 0.0 + u1, 0.0 + u2, 0.0 + u3), (0.0 + u4, 0.0 + u5, 0.0 + u6, 0.0 + u7)
            else:
                u0, u1, u2, u3 = u
                brake, motor = (0.0 + u0, 0.0 + u1, 0.0 + u2, 0.0 + u3), _ZERO4
        else:
            brake, motor = [0.0] * 4, [0.0] * 4
            for (is_brake, wheel), ui in zip(plan, u):
                (brake if is_brake else motor)[wheel] += ui
            brake, motor = tuple(brake), tuple(motor)
        realised = tuple((B @ U).tolist())
        # the state one sample on: the array in place, the new BlendState's tuples beside it
        self._cur = None
        advance(w)
        new_state = _new(BlendState)
        _setattr(new_state, "__dict__", {"output": tuple(OUT.tolist()),
                                         "pipeline": tuple([p and p[1:] + (c,) for p, c in zip(state.pipeline, cmd)])})
        self._cur = new_state
        res = _new(BlendResult)
        _setattr(res, "__dict__", {"brake_torque": brake, "motor_torque": motor, "command": tuple(u),
                                   "lower": tuple(LO.tolist()), "upper": tuple(UP.tolist()),
                                   "predicted": tuple(PRED.tolist()), "realised": realised,
                                   "weights": tuple(WU.tolist()), "status": status})
        return res, new_state

    def _result(self, state, B, u, lo, up, pred, wu, status):
        """The general code's tail of step(): the result and the state advanced by u."""
        brake = [0.0] * 4
        motor = [0.0] * 4
        for m, ui in zip(self.actuators, u):
            (brake if m.kind == "brake" else motor)[m.wheel] += ui
        res = BlendResult(tuple(brake), tuple(motor), tuple(u), tuple(lo), tuple(up), tuple(pred),
                          tuple((B @ np.array(u)).tolist()), tuple(wu), status)
        return res, self.advance(state, u)

    def _step_general(self, state: BlendState, yaw_moment_demand: float, steer_angle: float = 0.0,
                      yaw_rate_error: float = 0.0, longitudinal_demand: float | None = None,
                      lateral_demand: float | None = None) -> tuple[BlendResult, BlendState]:
        for name, v in (("yaw_moment_demand", yaw_moment_demand), ("steer_angle", steer_angle),
                        ("yaw_rate_error", yaw_rate_error)):
            if not math.isfinite(v):
                raise ValueError(f"{name} must be finite, got {v!r}")
        lo, up, pred = self.bounds(state)
        B = self.effectiveness(steer_angle)
        wu = self._weights(yaw_rate_error)
        u, status = self._solve(B, wu, lo, up, yaw_moment_demand, longitudinal_demand, lateral_demand)
        brake = [0.0] * 4
        motor = [0.0] * 4
        for m, ui in zip(self.actuators, u):
            (brake if m.kind == "brake" else motor)[m.wheel] += ui
        res = BlendResult(tuple(brake), tuple(motor), tuple(u), tuple(lo), tuple(up), tuple(pred),
                          tuple((B @ np.array(u)).tolist()), tuple(wu), status)
        return res, self.advance(state, u)

    def advance(self, state: BlendState, command: Sequence[float]) -> BlendState:
        """The state one sample on after `command` (per actuator) was sent: every pipeline
        takes its command; its oldest command acts on the modelled output. Also how a caller
        that commands without the QP (a release) keeps the model in step with the actuators.
        Compiled for a list or tuple of plain floats (tests/test_perf_alloc5.py)."""
        fast = self._bfast
        if (fast is not None and (type(command) is list or type(command) is tuple) and len(command) == self.n
                and all([type(c) is float for c in command]) and (state is self._cur or self._load(state))):
            fast[10][:] = command
            self._cur = None
            fast[4](fast[5])
            new_state = _new(BlendState)
            _setattr(new_state, "__dict__", {"output": tuple(fast[19].tolist()), "pipeline": tuple(
                [p and p[1:] + (c,) for p, c in zip(state.pipeline, command)])})
            self._cur = new_state
            return new_state
        return self._advance_general(state, command)

    def _advance_general(self, state: BlendState, command: Sequence[float]) -> BlendState:
        outs, pipes = [], []
        for lag, y, pipe, ui in zip(self._steps, state.output, state.pipeline, command):
            seq = pipe + (float(ui),)
            outs.append(lag(y, seq[0]))
            pipes.append(seq[1:])
        return BlendState(tuple(outs), tuple(pipes))

    def moment_capacity(self, sign: float, steer_angle: float) -> float:
        """Largest |Mz| in direction `sign` the actuators' position limits give (no rate limit):
        the saturation the ESC's back-calculation unwinds against."""
        eff = self.effectiveness(steer_angle)
        fast = self._bfast
        if fast is not None and type(sign) is float and self._eff_t is not None and eff is self._eff:
            return fast[23](fast[5], self._eff_t, sign)      # compiled: the same sum (test_perf_alloc5.py)
        return float(sum(max(sign * e * m.upper, sign * e * m.lower, 0.0)
                         for e, m in zip(eff[2].tolist(), self.actuators)))

    def _solve(self, B, wu, lo, up, mz, fx_dem, fy_dem):
        c = self.cfg
        n = self.n
        if all(u <= low for u, low in zip(up, lo)):
            return list(lo), "fixed"
        # WB = W_v B diag(scale), per unit of each actuator's range: the products of
        # wv[:, None] * (B * self._scale) on the entries as floats, into the same layout (B's:
        # its columns' rows, transposed)
        wvx, wvy, wvz = self._wv_floats[fy_dem is not None]
        cols = self._eff_cols if B is self._eff else B.T.tolist()
        WB = np.array([[wvx * (bx * s), wvy * (by * s), wvz * (bz * s)]
                       for (bx, by, bz), s in zip(cols, self._scale_floats)]).T
        # H = 2 (WB' WB + zeta diag(wu^2)): the product numpy's (BLAS, as before: another order
        # or FMA would move the last bits), the rest on its entries as floats, the same
        # operations (off the diagonal the sum added zeta * 0.0, as it still does)
        M = (WB.T @ WB).tolist()
        zeta = c.zeta
        zoff = zeta * 0.0
        zd = [zeta * (w * w) for w in wu]
        Px = np.array([2.0 * (M[i][j] + (zd[i] if i == j else zoff)) for i, j in self._pairs])
        q = -2.0 * WB.T @ np.array([wvx * (0.0 if fx_dem is None else float(fx_dem)),
                                    wvy * (0.0 if fy_dem is None else float(fy_dem)), wvz * float(mz)])
        lo_s = [low / s for low, s in zip(lo, self._scale_floats)]
        up_s = [u / s for u, s in zip(up, self._scale_floats)]
        if self._solver is None:
            P = sp.csc_matrix((Px, (self._iu[0], self._iu[1])), shape=(n, n))
            self._solver = osqp.OSQP()
            self._solver.setup(P, q, sp.csc_matrix(np.eye(n)), np.array(lo_s), np.array(up_s), verbose=False, polishing=False,
                               eps_abs=c.eps, eps_rel=c.eps, warm_starting=True, max_iter=c.max_iter,
                               adaptive_rho_interval=25)
            self._ext = _compiled_solver(self._solver)
            self._inf = float(self._solver.constant("OSQP_INFTY"))
        elif self._ext is not None:
            # osqp's update() and solve() as its wrapper makes them (l, u clipped to
            # +-OSQP_INFTY: np.maximum / np.minimum, written as their comparisons), without
            # its derivative cache and namespace of every info field
            inf = self._inf
            self._ext.update_data_vec(q, np.array([-inf if x < -inf else x for x in lo_s]),
                                      np.array([inf if x > inf else x for x in up_s]))
            self._ext.update_data_mat(Px, None, None, None)
        else:
            self._solver.update(q=q, l=np.array(lo_s), u=np.array(up_s), Px=Px)
        if self._ext is not None:
            self._ext.solve()
            ext_status, x = self._ext.info.status, self._ext.solution.x
        else:
            res = self._solver.solve(raise_error=False)
            ext_status, x = res.info.status, res.x
        xs = None if x is None else x.tolist()
        if xs is None or not all(map(math.isfinite, xs)):
            return list(lo if mz == 0 else [min(max(0.0, low), u) for low, u in zip(lo, up)]), f"fallback:{ext_status}"
        # exact bounds (ADMM meets them to eps)
        u = [min(max(v * s, low), hi) for v, s, low, hi in zip(xs, self._scale_items, lo, up)]
        return u, ext_status
