"""The float parts of ControlAllocator.allocate()'s qp path, compiled (numba, fastmath off):
the effectiveness entries, the static and rate-limited bounds, the wheel mask, W_v B p_max
and its -2 multiple, the weighted demand, the scaled bounds, the W_u diagonal terms, the
Hessian entries and the exact-bound clip of the solution.

The same IEEE operations in the same order as allocation.py's general code (min()/max() as
the comparisons the builtins make; numba contracts nothing into an FMA without fastmath).
What stays outside, in Python and numpy: cos/sin of the steering angle and math.hypot of the
tyre utilisation (CPython's hypot is not the C library's), and the BLAS products WB' WB,
(-2 WB)' v and the realised B p (numpy's, on arrays of the same shapes and strides as the
general code's). Three functions, one explicit signature each, for the three stretches
between those numpy and osqp calls:

    _prepare(w, B, M, flags, s, last, fz, fy): s = (mz, cos, sin, dt, yaw-rate error,
        fx demand, fy demand), last/fz/fy tuples of 4 plain floats, flags the bits below;
        the effectiveness comes in M (read-only) if HAVE_B, else it is worked out. Writes B
        (a copy of M if given), WB, N2 = -2 WB, the demand vector, lo, up (masked), lo and
        up / p_max, the W_u scalars, and p = lo when nothing is to decide. Returns 0 (fixed:
        every wheel pinned by its bounds), 1 (solve the QP), -1 (a non-finite input: the
        caller takes the general code, the reference for every odd value).
    _hessian(w, M, u): M = WB' WB, u the utilisation; writes the 10 Px entries.
    _clip(w, x): x the solution; writes p; returns 0, or -1 if x is not finite.

w is the allocator's one work array (float64, WORK_SIZE, 64-byte aligned): the slices below,
the constants from CONST on.
"""
from __future__ import annotations

import math

try:
    import numba
    from numba import float64, int64, types
except ImportError:          # pragma: no cover - numba is a dependency; without it, the general code
    numba = None

# flags (mode 0)
HAS_FZ, HAS_FY, OVERSTEER, UNDERSTEER, HAVE_B, HAS_FXD, HAS_FYD = 1, 2, 4, 8, 16, 32, 64
# w's layout (float64 indices); what numpy's BLAS reads starts on a 64-byte boundary
WB, N2, VEC, P, LO, UP, LO_S, UP_S, PX, WU = 0, 16, 32, 40, 44, 48, 52, 56, 60, 70
CONST = 80
CONSTANTS = ("release", "build", "pmax", "friction", "margin", "radius", "g0", "g1", "g2", "g3",
             "gf", "gr", "a", "b", "hf", "hr", "wvx0", "wvy0", "wvz0", "wvx1", "wvy1", "wvz1",
             "zeta", "dynamic", "wfe", "calm", "urgent", "fixed", "uw", "uff", "rear_in_oversteer",
             "cr", "sr")
WORK_SIZE = CONST + 40


def _prepare(w, B, M, flags, s, t1, t2, t3):
    c = CONST
    if True:
        mz, cf, sf, dt, err, fxd, fyd = s
        for v in s:
            if not math.isfinite(v):
                return -1
        for k in range(4):
            if not (math.isfinite(t1[k]) and math.isfinite(t2[k]) and math.isfinite(t3[k])):
                return -1
        over = (flags & 4) != 0
        pmax = w[c + 2]
        if flags & 16:
            for r in range(3):
                for j in range(4):
                    B[r, j] = M[r, j]
        else:
            # effectiveness(): brake force -g p along the wheel heading; Mz = x Fy - y Fx
            gf, gr, a, b, hf, hr = w[c + 10], w[c + 11], w[c + 12], w[c + 13], w[c + 14], w[c + 15]
            cr, sr = w[c + 31], w[c + 32]
            B[0, 0] = -gf * cf
            B[0, 1] = -gf * cf
            B[0, 2] = -gr * cr
            B[0, 3] = -gr * cr
            B[1, 0] = -gf * sf
            B[1, 1] = -gf * sf
            B[1, 2] = -gr * sr
            B[1, 3] = -gr * sr
            B[2, 0] = gf * (hf * cf - a * sf)
            B[2, 1] = -gf * (hf * cf + a * sf)
            B[2, 2] = gr * (hr * cr + b * sr)
            B[2, 3] = -gr * (hr * cr - b * sr)
        # _static_upper()
        friction, margin, radius = w[c + 3], w[c + 4], w[c + 5]
        has_fz, has_fy = (flags & 1) != 0, (flags & 2) != 0
        for i in range(4):
            if not has_fz:
                t = pmax
            else:
                z = t2[i]
                grip = friction * (0.0 if 0.0 > z else z)                  # max(fz, 0.0)
                if i < 2 and over:
                    fx_left = grip
                else:
                    f = t3[i] if has_fy else 0.0
                    room = grip * grip - f * f
                    fx_left = math.sqrt(0.0 if 0.0 > room else room)       # max(room, 0.0)
                t = margin * fx_left * radius / w[c + 6 + i]
                t = t if t < pmax else pmax                                # min(pmax, t)
            w[UP + i] = t
        if over and w[c + 30] == 0.0:
            w[UP + 2] = 0.0
            w[UP + 3] = 0.0
        # _bounds(), then the wheel mask: braking against the demand only releases
        rel = w[c + 0] * dt
        build = w[c + 1] * dt
        free = False
        for i in range(4):
            pl = t1[i]
            st = w[UP + i]
            low = pl - rel
            low = 0.0 if 0.0 > low or low != low else low
            hi = pl + build
            hi = st if st < hi or st != st else hi
            hi = hi if hi > low or hi != hi else low
            if B[2, i] * mz <= 0.0:
                hi = low
            w[LO + i] = low
            w[UP + i] = hi
            if hi > low:
                free = True
        if not free:
            for i in range(4):
                w[P + i] = w[LO + i]
            return 0
        # W_v B p_max (3x4, C order), -2 times it, the weighted demand
        if flags & 64:
            wvx, wvy, wvz = w[c + 19], w[c + 20], w[c + 21]
        else:
            wvx, wvy, wvz = w[c + 16], w[c + 17], w[c + 18]
        for j in range(4):
            e0 = wvx * (B[0, j] * pmax)
            e1 = wvy * (B[1, j] * pmax)
            e2 = wvz * (B[2, j] * pmax)
            w[WB + j] = e0
            w[WB + 4 + j] = e1
            w[WB + 8 + j] = e2
            w[N2 + j] = -2.0 * e0
            w[N2 + 4 + j] = -2.0 * e1
            w[N2 + 8 + j] = -2.0 * e2
        w[VEC] = wvx * (fxd if flags & 32 else 0.0)
        w[VEC + 1] = wvy * (fyd if flags & 64 else 0.0)
        w[VEC + 2] = wvz * mz
        for i in range(4):
            w[LO_S + i] = w[LO + i] / pmax
            w[UP_S + i] = w[UP + i] / pmax
        # W_u: the brake weight and the utilisation share (one k), the understeer front factor
        if w[c + 23] != 0.0:
            wfe = w[c + 24]
            if wfe > 0:
                k = abs(err) / wfe
                k = 1.0 if 1.0 < k else k                                  # min(k, 1.0)
            else:
                k = 1.0
            wb = w[c + 25] + (w[c + 26] - w[c + 25]) * k
            share = 1.0 - k
        else:
            wb, share = w[c + 27], 1.0
        w[WU] = wb
        w[WU + 1] = w[c + 28] * share
        w[WU + 2] = w[c + 29] if flags & 8 else 1.0
        return 1


def _hessian(w, M, t1):
    c = CONST
    if True:
        wb, ku, front, zeta = w[WU], w[WU + 1], w[WU + 2], w[c + 22]
        d0 = wb * (1.0 + ku * t1[0]) * front
        d1 = wb * (1.0 + ku * t1[1]) * front
        d2 = wb * (1.0 + ku * t1[2]) * 1.0
        d3 = wb * (1.0 + ku * t1[3]) * 1.0
        d0 = zeta * (d0 * d0)
        d1 = zeta * (d1 * d1)
        d2 = zeta * (d2 * d2)
        d3 = zeta * (d3 * d3)
        # H = 2 (WB' WB + zeta diag(wu^2)), its upper triangle column by column
        w[PX] = (M[0, 0] + d0) * 2.0
        w[PX + 1] = M[0, 1] * 2.0
        w[PX + 2] = (M[1, 1] + d1) * 2.0
        w[PX + 3] = M[0, 2] * 2.0
        w[PX + 4] = M[1, 2] * 2.0
        w[PX + 5] = (M[2, 2] + d2) * 2.0
        w[PX + 6] = M[0, 3] * 2.0
        w[PX + 7] = M[1, 3] * 2.0
        w[PX + 8] = M[2, 3] * 2.0
        w[PX + 9] = (M[3, 3] + d3) * 2.0
        return 0


def _clip(w, x):
    """The exact bounds (ADMM meets them to eps)."""
    c = CONST
    for i in range(4):
        if not math.isfinite(x[i]):
            return -1
    pmax = w[c + 2]
    for i in range(4):
        v = x[i] * pmax
        low = w[LO + i]
        hi = w[UP + i]
        v = v if v > low or v != v else low                                # np.maximum(v, low)
        w[P + i] = v if v < hi or v != v else hi                           # np.minimum(v, hi)
    return 0


_compiled = None


def compiled():
    """(prepare, hessian, clip), compiled on first use (or loaded from numba's cache), each for
    its one explicit signature; None without numba, or with numba's JIT switched off
    (NUMBA_DISABLE_JIT: the general code then, not these functions as slow Python on numpy
    scalars)."""
    global _compiled
    if _compiled is None and numba is not None and not numba.config.DISABLE_JIT:
        r1, r2 = types.Array(float64, 1, "C", readonly=True), types.Array(float64, 2, "C", readonly=True)
        a1, a2, t4 = float64[::1], float64[:, ::1], types.UniTuple(float64, 4)
        sigs = ((_prepare, int64(a1, a2, r2, int64, types.UniTuple(float64, 7), t4, t4, t4)),
                (_hessian, int64(a1, r2, t4)), (_clip, int64(a1, r1)))
        try:
            _compiled = tuple(numba.njit(sig, cache=True, fastmath=False, error_model="python")(f) for f, sig in sigs)
        except RuntimeError:       # no writable cache location: compile without the cache
            _compiled = tuple(numba.njit(sig, cache=False, fastmath=False, error_model="python")(f) for f, sig in sigs)
    return _compiled


def entry_points(dispatchers):
    """The compiled functions' own entry points (the C wrapper that unboxes the arguments for
    the one signature), without the dispatcher's type matching: the caller passes exactly the
    signature's types. The dispatchers themselves where numba does not expose them."""
    out = []
    for d in dispatchers:
        try:
            out.append(d.overloads[d.signatures[0]].entry_point)
        except (AttributeError, IndexError, KeyError):
            out.append(d)
    return tuple(out)


# =========================================================================== brakes + motors
#
# BlendedAllocator.step()'s and advance()'s float work (allocation.py's general code: bounds(),
# predicted(), _weights(), effectiveness()'s columns, _solve() around its numpy and osqp calls,
# advance()), on one work array per allocator whose layout depends on the number of actuators n
# and the longest dead-time pipeline D: a header (n, D, the regions' offsets, as floats), then
# the regions below, each starting on a 64-byte boundary (what numpy's BLAS reads: WBT, N2T, VEC,
# U). The actuators' dead-time pipelines live here in a fixed-shape n x D block (each row's
# first DEAD[i] entries, oldest first), with their modelled outputs in OUT: the state of the one
# BlendState object the allocator returned last (allocation.py keeps which).
#
#   _blend_columns(w, Bb, E): E (n x 3) = the effectiveness per N m of each actuator from the
#       brakes' effectiveness Bb (3 x 4): Bb[r, wheel] / gain, negated for a machine.
#   _blend_prepare(w, E, s, flags): s = (mz, yaw-rate error, fx demand, fy demand, OSQP_INFTY),
#       flags HAS_FXD | HAS_FYD. The predicted state, the bounds, W_u; 0 if the bounds pin every
#       actuator (U = LO: the command), else WBT, N2T, VEC, the clipped scaled bounds and 1;
#       -1 if a value is not finite (the caller takes the general code).
#   _blend_hessian(w, M): M = WB' WB (numpy's); the n(n+1)/2 Px entries.
#   _blend_finish(w, x): the exact-bound clip of osqp's x into U (PICK[i] 1.0 where x s was
#       kept, which the general code leaves a numpy scalar); -1 if x is not finite (nothing
#       written).
#   _blend_advance(w): the state advanced by the command in U.
#   _blend_capacity(w, E, sign): moment_capacity()'s sum.
B_HEADER = 24         # n, D, the regions' offsets (19 floats), rounded up to 64 bytes
B_REGIONS = ("WBT", "N2T", "VEC", "U", "PRED", "LO", "UP", "LOS", "UPS", "WU", "PX", "PICK", "OUT", "PIPE",
             "DEAD", "AC", "G")
B_AC = 13          # per actuator: k, dy_min, dy_max, lower, upper, lim lower, lim upper, down, rise,
#                    scale, is brake, wheel, gain
B_G = 16           # wv without / with fy (x, y, z), zeta, dynamic, wfe, calm, urgent, motor, fixed brake,
#                    fixed motor
(O_WBT, O_N2T, O_VEC, O_U, O_PRED, O_LO, O_UP, O_LOS, O_UPS, O_WU, O_PX, O_PICK, O_OUT, O_PIPE, O_DEAD, O_AC,
 O_G) = range(2, 2 + len(B_REGIONS))


def blend_layout(n, d):
    """{region: offset} and the work array's size for n actuators and pipelines up to d."""
    sizes = dict(WBT=3 * n, N2T=3 * n, VEC=3, U=n, PRED=n, LO=n, UP=n, LOS=n, UPS=n, WU=n, PX=n * (n + 1) // 2,
                 PICK=n, OUT=n, PIPE=n * max(d, 1), DEAD=n, AC=B_AC * n, G=B_G)
    off, at = {}, B_HEADER
    for name in B_REGIONS:
        off[name] = at
        at += -(-sizes[name] // 8) * 8
    return off, at


def _blend_columns(w, Bb, E):
    n = int(w[0])
    o_ac = int(w[O_AC])
    for i in range(n):
        ac = o_ac + B_AC * i
        wheel = int(w[ac + 11])
        gain = w[ac + 12]
        for r in range(3):
            v = Bb[r, wheel] / gain
            E[i, r] = v if w[ac + 10] != 0.0 else -v
    return 0


def _blend_prepare(w, E, s, flags):
    n, dmax = int(w[0]), int(w[1])
    o_ac, o_g, o_out, o_pipe, o_dead = int(w[O_AC]), int(w[O_G]), int(w[O_OUT]), int(w[O_PIPE]), int(w[O_DEAD])
    o_pred, o_lo, o_up, o_wu = int(w[O_PRED]), int(w[O_LO]), int(w[O_UP]), int(w[O_WU])
    mz, err, fxd, fyd, inf = s
    if not (math.isfinite(fxd) and math.isfinite(fyd)):
        return -1
    # predicted(), bounds()
    for i in range(n):
        ac = o_ac + B_AC * i
        y = w[o_out + i]
        if not math.isfinite(y):
            return -1
        for j in range(int(w[o_dead + i])):
            u = w[o_pipe + dmax * i + j]
            if not math.isfinite(u):
                return -1
            # allocation._LagStep: the lag, the rate limits, the position limits (min/max as
            # the comparisons the builtins make)
            dy = (u - y) * w[ac]
            dy = w[ac + 1] if w[ac + 1] > dy else dy
            dy = w[ac + 2] if w[ac + 2] < dy else dy
            y = y + dy
            y = w[ac + 3] if w[ac + 3] > y else y
            y = w[ac + 4] if w[ac + 4] < y else y
        w[o_pred + i] = y
        low, high = y - w[ac + 7], y + w[ac + 8]
        w[o_lo + i] = low if low > w[ac + 5] else w[ac + 5]                 # max(m.lower, low)
        w[o_up + i] = high if high < w[ac + 6] else w[ac + 6]               # min(m.upper, high)
    # _weights()
    g = o_g
    if w[g + 7] != 0.0:
        wfe = w[g + 8]
        if wfe > 0:
            k = abs(err) / wfe
            k = 1.0 if 1.0 < k else k                                       # min(k, 1.0)
        else:
            k = 1.0
        wb, wm = w[g + 9] + (w[g + 10] - w[g + 9]) * k, w[g + 11]
    else:
        wb, wm = w[g + 12], w[g + 13]
    for i in range(n):
        w[o_wu + i] = wb if w[o_ac + B_AC * i + 10] != 0.0 else wm
    o_u = int(w[O_U])
    fixed = True
    for i in range(n):
        if not w[o_up + i] <= w[o_lo + i]:
            fixed = False
    if fixed:
        for i in range(n):
            w[o_u + i] = w[o_lo + i]
            w[int(w[O_PICK]) + i] = 0.0
        return 0
    # _solve(): WB = W_v B diag(scale) as WB' (n x 3), -2 WB', the weighted demand, the scaled bounds
    if flags & 2:
        wvx, wvy, wvz = w[g + 3], w[g + 4], w[g + 5]
    else:
        wvx, wvy, wvz = w[g], w[g + 1], w[g + 2]
    o_wbt, o_n2t, o_vec = int(w[O_WBT]), int(w[O_N2T]), int(w[O_VEC])
    o_los, o_ups = int(w[O_LOS]), int(w[O_UPS])
    for i in range(n):
        sc = w[o_ac + B_AC * i + 9]
        e0 = wvx * (E[i, 0] * sc)
        e1 = wvy * (E[i, 1] * sc)
        e2 = wvz * (E[i, 2] * sc)
        w[o_wbt + 3 * i] = e0
        w[o_wbt + 3 * i + 1] = e1
        w[o_wbt + 3 * i + 2] = e2
        w[o_n2t + 3 * i] = -2.0 * e0
        w[o_n2t + 3 * i + 1] = -2.0 * e1
        w[o_n2t + 3 * i + 2] = -2.0 * e2
        lo = w[o_lo + i] / sc
        up = w[o_up + i] / sc
        w[o_los + i] = -inf if lo < -inf else lo
        w[o_ups + i] = inf if up > inf else up
    w[o_vec] = wvx * (fxd if flags & 1 else 0.0)
    w[o_vec + 1] = wvy * (fyd if flags & 2 else 0.0)
    w[o_vec + 2] = wvz * mz
    return 1


def _blend_hessian(w, M):
    n = int(w[0])
    o_wu, o_px, zeta = int(w[O_WU]), int(w[O_PX]), w[int(w[O_G]) + 6]
    zoff = zeta * 0.0
    k = 0
    for j in range(n):                  # the full upper triangle, column-major
        for i in range(j + 1):
            if i == j:
                wu = w[o_wu + i]
                w[o_px + k] = 2.0 * (M[i, j] + zeta * (wu * wu))
            else:
                w[o_px + k] = 2.0 * (M[i, j] + zoff)
            k += 1
    return 0


def _blend_advance(w):
    """advance(): every pipeline takes its command from U; its oldest acts on the output."""
    n, dmax = int(w[0]), int(w[1])
    o_ac, o_out, o_pipe, o_dead, o_u = int(w[O_AC]), int(w[O_OUT]), int(w[O_PIPE]), int(w[O_DEAD]), int(w[O_U])
    for i in range(n):
        d = int(w[o_dead + i])
        u = w[o_u + i]
        if d == 0:
            first = u
        else:
            row = o_pipe + dmax * i
            first = w[row]
            for j in range(d - 1):
                w[row + j] = w[row + j + 1]
            w[row + d - 1] = u
        ac = o_ac + B_AC * i
        y = w[o_out + i]
        dy = (first - y) * w[ac]                                            # _LagStep, as above
        dy = w[ac + 1] if w[ac + 1] > dy else dy
        dy = w[ac + 2] if w[ac + 2] < dy else dy
        y = y + dy
        y = w[ac + 3] if w[ac + 3] > y else y
        w[o_out + i] = w[ac + 4] if w[ac + 4] < y else y
    return 0


def _blend_finish(w, x):
    n = int(w[0])
    for i in range(n):
        if not math.isfinite(x[i]):
            return -1
    o_ac, o_lo, o_up, o_u, o_pick = int(w[O_AC]), int(w[O_LO]), int(w[O_UP]), int(w[O_U]), int(w[O_PICK])
    for i in range(n):
        v = x[i] * w[o_ac + B_AC * i + 9]
        low, hi = w[o_lo + i], w[o_up + i]
        kept = 1.0
        if low > v:                                                         # max(v * s, low)
            v = low
            kept = 0.0
        if hi < v:                                                          # min(., hi)
            v = hi
            kept = 0.0
        w[o_u + i] = v
        w[o_pick + i] = kept
    return 0


def _blend_capacity(w, E, sign):
    """moment_capacity(): sum(max(sign e upper, sign e lower, 0.0)) over the actuators, e their
    Mz per N m; max() of three as the builtin (a later one only if greater), the sum from 0."""
    n = int(w[0])
    o_ac = int(w[O_AC])
    total = 0.0
    for i in range(n):
        ac = o_ac + B_AC * i
        se = sign * E[i, 2]
        m = se * w[ac + 4]
        b = se * w[ac + 3]
        if b > m:
            m = b
        if 0.0 > m:
            m = 0.0
        total = total + m
    return total


_blend_compiled = None


def blend_compiled():
    """(columns, prepare, hessian, finish, advance, capacity), compiled on first use (or loaded from
    numba's cache), one explicit signature each; None without numba or with NUMBA_DISABLE_JIT."""
    global _blend_compiled
    if _blend_compiled is None and numba is not None and not numba.config.DISABLE_JIT:
        r1, r2 = types.Array(float64, 1, "C", readonly=True), types.Array(float64, 2, "C", readonly=True)
        a1, a2 = float64[::1], float64[:, ::1]
        sigs = ((_blend_columns, int64(a1, r2, a2)), (_blend_prepare, int64(a1, r2, types.UniTuple(float64, 5), int64)),
                (_blend_hessian, int64(a1, a2)), (_blend_finish, int64(a1, r1)), (_blend_advance, int64(a1)),
                (_blend_capacity, float64(a1, r2, float64)))
        try:
            _blend_compiled = tuple(numba.njit(sig, cache=True, fastmath=False, error_model="python")(f)
                                    for f, sig in sigs)
        except RuntimeError:       # no writable cache location: compile without the cache
            _blend_compiled = tuple(numba.njit(sig, cache=False, fastmath=False, error_model="python")(f)
                                    for f, sig in sigs)
    return _blend_compiled
