"""The 3D interception search, compiled: effort split, body rates and the jerk bounds together.

Paper Sections III and V-C. The axes are planned independently with acceleration bounds that come
from the thrust limits through ``c_z`` and ``c_x`` (eqs. 28-31), so any per-axis plan keeps
``a_min <= |f| <= a_max``. Reachability of each axis is monotone in its bound (a larger bound
reaches further both ways), so the feasible ``c_z`` are an interval ``[c_z_min, 1)`` and the
feasible ``theta`` (x gets ``L cos(theta)``, y ``L sin(theta)`` of the lateral budget L) an
interval; both are found by bisection on the closed-form reach (``BISECT`` steps, down to rounding
of the split), over the whole open range: ``c_z`` from ``g/a_max`` (z cannot climb, all thrust
beyond hover goes sideways) to 1, ``theta`` from 0 to pi/2, each only a hair (``EDGE``) inside.

Body rates (eq. 8). Within an arc every jerk is constant and ``f`` affine in time, so
``|omega_xy| = |f x j| / |f|^2`` and its maximum on the arc is closed form (:func:`max_rate`). The
rate limit is held on ``[0, t_hat]``, the part of an interception plan that is flown: the
controller replans every tick from the state it reaches, and at ``t_hat`` it stops intercepting
and plans to rest afresh (``plan_to_rest``), so the tail after ``t_hat`` of an interception plan
is never flown as planned. That is enough because the to-rest plan that follows can always meet
the limit: it has no deadline, and along any plan ``|omega| <= |j| / |f| <= |j| / a_min`` (the
split keeps ``|f| >= a_min``), which goes to zero with the jerk bounds. The tail is still kept in
the volume and reported (``max_body_rate_tail``).

Where the rate binds on ``[0, t_hat]``, the peak sits where ``|f|`` is small at a jerk switch, and
it comes from the jerk of the axes across ``f`` (mostly x and y while ``f`` is near vertical).
Rather than lowering every jerk bound together (which costs x/y reach for nothing when z is not to
blame), the search goes in this order, first plan within the rate limit wins:

1. the paper's split (``c_z`` a margin above its lowest feasible value, ``theta`` by the
   criterion), then the other candidate splits of the feasible region (other ``c_z``, other
   ``theta``): a different split moves the switches and the thrust at them;
2. if none fits, the jerk bound of each axis that carries at least ``BLAME_SHARE`` of the peak
   (``|j_k| |f x e_k| / |f|^2`` at the peak of the best candidate) is lowered in proportion to the
   excess, the others are kept, and the split search runs again at the new bounds, at most
   ``MAX_JERK_REDUCTIONS`` times. So the jerk scale and the split are searched together.

If nothing fits, the plan with the lowest rate that intercepts is returned with status
BODY_RATES (for a throw already under way, see ``InterceptionPlan.flyable_over_rate``).
"""

from __future__ import annotations

import math

import numpy as np

from gcs.planning._jit import entry, kernel
from gcs.planning.family import advance, reach
from gcs.planning.maneuver import compact_arcs
from gcs.planning.roots import intercept_solution

BISECT = 48             # bisection steps on a split parameter (closed-form reach checks only)
EDGE = 1e-12            # split parameters stay this far (relative) inside their open ranges
CZ_MARGIN = 0.1         # c_z above its lowest feasible value, as a fraction of the rest of its range
MAX_JERK_REDUCTIONS = 12
BLAME_SHARE = 0.2       # an axis whose share of the peak rate is at least this gets its jerk lowered
N_MIN_TIME = 9          # theta grid of the "min_time_to_rest" criterion

# status codes (spatial.PlanStatus by index)
OK, Z_UNREACHABLE, XY_UNREACHABLE, Z_LEAVES_VOLUME, XY_LEAVES_VOLUME, BODY_RATES = 0, 1, 2, 3, 4, 5
MIDDLE, MIN_TIME = 0, 1

# layout of the output vector of :func:`plan_search`
O_STATUS, O_CX, O_CZ, O_CZMIN, O_L, O_RATE, O_TAIL, O_SCALE, O_LO, O_HI, O_N, O_JERK, O_END = (
    0, 1, 2, 3, 4, 5, 6, 7, 10, 13, 16, 19, 37)
O_ZLO, O_ZHI, O_EVALS, O_LEN = 55, 56, 57, 58


@kernel
def z_bounds(cz: float, a_min: float, a_max: float, g: float, tan_tilt: float) -> tuple[float, float, float]:
    """(z_lo, z_hi, lateral budget L) [m/s^2] for c_z (eqs. 28-31; tan_tilt <= 0: no tilt cap).

    With a tilt cap the z lower bound is raised so that |f_xy| <= tan(tilt_max) f_z always holds,
    and the lateral budget is capped at 0.9 g tan(tilt_max) so that z can still descend."""
    L = math.sqrt(max(a_max * a_max - (cz * a_max) ** 2, 0.0))
    fz_min = a_min
    if tan_tilt > 0.0:
        L = min(L, 0.9 * g * tan_tilt)
        fz_min = max(fz_min, L / tan_tilt)
    return fz_min - g, cz * a_max - g, L


@kernel
def cz_range(a_max: float, g: float) -> tuple[float, float]:
    """The c_z search range: (g/a_max, 1), EDGE inside (z_hi > 0 and L > 0 at both ends)."""
    lo = g / a_max
    span = 1.0 - lo
    return lo + EDGE * span, 1.0 - EDGE * span


@kernel
def _z_ok(cz: float, q: float, v: float, a: float, tz: float, t_hat: float, a_min: float, a_max: float, g: float,
          tan_tilt: float, Jz: float) -> bool:
    zl, zh, _ = z_bounds(cz, a_min, a_max, g, tan_tilt)
    q_lo, q_hi = reach(q, v, a, t_hat, zl, zh, Jz)
    return q_lo <= tz <= q_hi


@kernel
def _lat_ok(th: float, use_sin: bool, q: float, v: float, a: float, tq: float, t_hat: float, L: float,
            J: float) -> bool:
    b = (math.sin(th) if use_sin else math.cos(th)) * L
    q_lo, q_hi = reach(q, v, a, t_hat, -b, b, J)
    return q_lo <= tq <= q_hi


@kernel
def cz_min_search(qz: float, vz: float, az: float, tz: float, t_hat: float, a_min: float, a_max: float, g: float,
                  tan_tilt: float, Jz: float) -> tuple[bool, float]:
    """(z reachable at some c_z, the lowest such c_z) by bisection (reach grows with c_z)."""
    lo, hi = cz_range(a_max, g)
    if not _z_ok(hi, qz, vz, az, tz, t_hat, a_min, a_max, g, tan_tilt, Jz):
        return False, hi
    if _z_ok(lo, qz, vz, az, tz, t_hat, a_min, a_max, g, tan_tilt, Jz):
        return True, lo
    for _ in range(BISECT):
        mid = 0.5 * (lo + hi)
        if _z_ok(mid, qz, vz, az, tz, t_hat, a_min, a_max, g, tan_tilt, Jz):
            hi = mid
        else:
            lo = mid
    return True, hi


@kernel
def theta_interval(qx: float, vx: float, ax: float, tx: float, qy: float, vy: float, ay: float, ty: float,
                   t_hat: float, L: float, Jx: float, Jy: float) -> tuple[bool, float, float]:
    """(some theta reaches both, th_a, th_b): the feasible theta interval for lateral budget L."""
    t_lo, t_hi = EDGE, math.pi / 2 - EDGE
    if not (_lat_ok(t_lo, False, qx, vx, ax, tx, t_hat, L, Jx) and _lat_ok(t_hi, True, qy, vy, ay, ty, t_hat, L, Jy)):
        return False, 0.0, 0.0
    th_x = t_hi  # largest theta with x reachable
    if not _lat_ok(t_hi, False, qx, vx, ax, tx, t_hat, L, Jx):
        a, b = t_lo, t_hi
        for _ in range(BISECT):
            mid = 0.5 * (a + b)
            if _lat_ok(mid, False, qx, vx, ax, tx, t_hat, L, Jx):
                a = mid
            else:
                b = mid
        th_x = a
    th_y = t_lo  # smallest theta with y reachable
    if not _lat_ok(t_lo, True, qy, vy, ay, ty, t_hat, L, Jy):
        a, b = t_lo, t_hi
        for _ in range(BISECT):
            mid = 0.5 * (a + b)
            if _lat_ok(mid, True, qy, vy, ay, ty, t_hat, L, Jy):
                b = mid
            else:
                a = mid
        th_y = b
    return th_y <= th_x, th_y, th_x


@kernel
def split_feasible_one(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray) -> bool:
    """Does some split reach the target at t_hat at full jerk (the first test of :func:`plan_search`)?"""
    a_min, a_max, g, tan_tilt = lim[0], lim[1], lim[2], lim[3]
    ok, cz = cz_min_search(st[2], st[5], st[8], tgt[2], t_hat, a_min, a_max, g, tan_tilt, lim[7])
    if not ok:
        return False
    L = z_bounds(cz, a_min, a_max, g, tan_tilt)[2]
    return theta_interval(st[0], st[3], st[6], tgt[0], st[1], st[4], st[7], tgt[1], t_hat, L, lim[5], lim[6])[0]


# --------------------------------------------------------------------------- along the arcs


@kernel
def arc_states(q0: float, v0: float, a0: float, n: int, jerks: np.ndarray, ends: np.ndarray, k: int,
               q: np.ndarray, v: np.ndarray, a: np.ndarray) -> None:
    """State at each arc start of axis k into q, v, a (n + 1 entries)."""
    q[0], v[0], a[0] = q0, v0, a0
    prev = 0.0
    for i in range(n):
        q[i + 1], v[i + 1], a[i + 1] = advance(q[i], v[i], a[i], jerks[k, i], ends[k, i] - prev)
        prev = ends[k, i]


@kernel
def extrema(q0: float, v0: float, a0: float, n: int, jerks: np.ndarray, ends: np.ndarray,
            k: int) -> tuple[float, float]:
    """(q_min, q_max) of axis k over its whole maneuver (piecewise cubic: ends and v = 0 inside)."""
    q = np.empty(7)
    v = np.empty(7)
    a = np.empty(7)
    arc_states(q0, v0, a0, n, jerks, ends, k, q, v, a)
    lo = min(q[0], q[n])
    hi = max(q[0], q[n])
    prev = 0.0
    for i in range(n):
        T = ends[k, i] - prev
        prev = ends[k, i]
        j = jerks[k, i]
        lo = min(lo, q[i + 1])
        hi = max(hi, q[i + 1])
        # v(tau) = v_i + a_i tau + j tau^2 / 2 = 0 inside the arc
        for r in range(2):
            tau = -1.0
            if j == 0.0:
                if r == 0 and a[i] != 0.0:
                    tau = -v[i] / a[i]
            else:
                disc = a[i] * a[i] - 2.0 * j * v[i]
                if disc >= 0.0:
                    sq = math.sqrt(disc)
                    tau = (-a[i] - sq) / j if r == 0 else (-a[i] + sq) / j
            if 0.0 < tau < T:
                x = advance(q[i], v[i], a[i], j, tau)[0]
                lo = min(lo, x)
                hi = max(hi, x)
    return lo, hi


@entry
def max_rate(a0: np.ndarray, n: np.ndarray, jerks: np.ndarray, ends: np.ndarray, g: float, t_from: float,
             t_to: float) -> tuple[float, float, float, float]:
    """(max |omega_xy| [rad/s] of eq. (8) on [t_from, t_to], and each axis's share of it there).

    On each interval between switch times every jerk is constant and f affine in time, so
    |omega| = |f x j| / |f|^2 is largest where |f| is smallest (closed form). The share of axis k
    is |j_k| |f x e_k| / |f|^2 at that point (what its jerk contributes, before cancellation).
    """
    idx = np.zeros(3, dtype=np.int64)
    acc = np.empty((3, 7))
    for k in range(3):  # acceleration at each arc start
        acc[k, 0] = a0[k]
        prev = 0.0
        for i in range(n[k]):
            acc[k, i + 1] = acc[k, i] + jerks[k, i] * (ends[k, i] - prev)
            prev = ends[k, i]
    best = 0.0
    bx = by = bz = 0.0
    t0 = t_from
    f = np.empty(3)
    j = np.empty(3)
    while t0 < t_to:
        t1 = t_to  # next switch of any axis after t0
        for k in range(3):
            i = idx[k]
            while i < n[k] and ends[k, i] <= t0:
                i += 1
            idx[k] = i
            if i < n[k] and ends[k, i] < t1:
                t1 = ends[k, i]
        for k in range(3):
            i = idx[k]
            if i < n[k]:
                start = ends[k, i - 1] if i > 0 else 0.0
                j[k] = jerks[k, i]
                f[k] = acc[k, i] + jerks[k, i] * (t0 - start)
            else:
                j[k] = 0.0
                f[k] = 0.0  # at rest
        f[2] += g
        jj = j[0] * j[0] + j[1] * j[1] + j[2] * j[2]
        if jj > 0.0:
            tau = -(f[0] * j[0] + f[1] * j[1] + f[2] * j[2]) / jj
            tau = min(max(tau, 0.0), t1 - t0)
            fx, fy, fz = f[0] + j[0] * tau, f[1] + j[1] * tau, f[2] + j[2] * tau
            ff = fx * fx + fy * fy + fz * fz
            cx = f[1] * j[2] - f[2] * j[1]
            cy = f[2] * j[0] - f[0] * j[2]
            cz = f[0] * j[1] - f[1] * j[0]
            w = math.sqrt(cx * cx + cy * cy + cz * cz) / ff
            if w > best:
                best = w
                bx = abs(j[0]) * math.sqrt(fy * fy + fz * fz) / ff
                by = abs(j[1]) * math.sqrt(fx * fx + fz * fz) / ff
                bz = abs(j[2]) * math.sqrt(fx * fx + fy * fy) / ff
        t0 = t1
    return best, bx, by, bz


# --------------------------------------------------------------------------- the search


@kernel
def _axis_into(k: int, st: np.ndarray, tq: float, t_hat: float, lo: float, hi: float, J: float, n: np.ndarray,
               jerks: np.ndarray, ends: np.ndarray) -> tuple[bool, float]:
    """Interception maneuver of axis k into row k of (n, jerks, ends); (feasible, duration)."""
    feas, _, _, T0, j0, _, s, T1, T2, T3, T4, T5 = intercept_solution(st[k], st[3 + k], st[6 + k], tq, t_hat, lo,
                                                                      hi, J)
    if not feas:
        return False, math.inf
    r = compact_arcs(T0, j0, s, J, T1, T2, T3, T4, T5)
    n[k] = r[0]
    jerks[k, 0], jerks[k, 1], jerks[k, 2], jerks[k, 3], jerks[k, 4], jerks[k, 5] = r[1], r[2], r[3], r[4], r[5], r[6]
    ends[k, 0], ends[k, 1], ends[k, 2], ends[k, 3], ends[k, 4], ends[k, 5] = r[7], r[8], r[9], r[10], r[11], r[12]
    return True, T0 + T1 + T2 + T3 + T4 + T5


@kernel
def _in_volume(k: int, st: np.ndarray, n: np.ndarray, jerks: np.ndarray, ends: np.ndarray, vol: np.ndarray) -> bool:
    if vol[0] == 0.0:
        return True
    lo, hi = extrema(st[k], st[3 + k], st[6 + k], n[k], jerks, ends, k)
    return vol[1 + k] <= lo and hi <= vol[4 + k]


@kernel
def _min_time_theta(st: np.ndarray, tgt: np.ndarray, t_hat: float, L: float, Jx: float, Jy: float, th_a: float,
                    th_b: float) -> float:
    """theta in [th_a, th_b] minimising max(T_x, T_y) on a small grid."""
    best, th_best = math.inf, 0.5 * (th_a + th_b)
    for i in range(N_MIN_TIME):
        th = th_a + (th_b - th_a) * i / (N_MIN_TIME - 1)
        bx, by = math.cos(th) * L, math.sin(th) * L
        fx, _, _, T0x, _, _, _, a1, a2, a3, a4, a5 = intercept_solution(st[0], st[3], st[6], tgt[0], t_hat, -bx, bx,
                                                                        Jx)
        fy, _, _, T0y, _, _, _, b1, b2, b3, b4, b5 = intercept_solution(st[1], st[4], st[7], tgt[1], t_hat, -by, by,
                                                                        Jy)
        if fx and fy:
            d = max(T0x + a1 + a2 + a3 + a4 + a5, T0y + b1 + b2 + b3 + b4 + b5)
            if d < best:
                best, th_best = d, th
    return th_best


@entry
def plan_search(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray, criterion: int,
                scale0: float) -> np.ndarray:
    """The interception plan (layout O_*): see the module docstring for the order of the search.

    st: (p0, v0, a0) as 9 floats; lim: a_min, a_max, g, tan_tilt (<= 0: none), omega_max, jx, jy, jz;
    vol: (1, lo x3, hi x3) or (0, ...) for no volume; scale0: jerk scale to start from (all axes).
    """
    out = np.zeros(O_LEN)
    a_min, a_max, g, tan_tilt, omega_max = lim[0], lim[1], lim[2], lim[3], lim[4]
    a0 = st[6:9].copy()
    sc = np.array([scale0, scale0, scale0])
    n = np.zeros(3, dtype=np.int64)
    jerks = np.zeros((3, 6))
    ends = np.zeros((3, 6))
    best_n = np.zeros(3, dtype=np.int64)
    best_j = np.zeros((3, 6))
    best_e = np.zeros((3, 6))
    best_rate = math.inf
    best_par = np.zeros(9)  # cx, cz, L, scales x3, tail rate, ... (for the fallback)
    lo_b = np.zeros(3)
    hi_b = np.zeros(3)
    best_lo = np.zeros(3)
    best_hi = np.zeros(3)
    evals = 0
    cz_lo_end, cz_hi_end = cz_range(a_max, g)
    for attempt in range(MAX_JERK_REDUCTIONS + 1):
        Jx, Jy, Jz = lim[5] * sc[0], lim[6] * sc[1], lim[7] * sc[2]
        ok, cz_min = cz_min_search(st[2], st[5], st[8], tgt[2], t_hat, a_min, a_max, g, tan_tilt, Jz)
        if not ok:
            if attempt == 0:
                zl, zh, _ = z_bounds(cz_hi_end, a_min, a_max, g, tan_tilt)
                q_lo, q_hi = reach(st[2], st[5], st[8], t_hat, zl, zh, Jz)
                out[O_STATUS] = Z_UNREACHABLE
                out[O_ZLO], out[O_ZHI] = q_lo, q_hi
                out[O_SCALE:O_SCALE + 3] = sc
                return out
            break
        d = cz_hi_end - cz_min
        att_rate = math.inf  # this attempt's best rate, and each axis's share of it
        att_blame = np.zeros(3)
        status = Z_LEAVES_VOLUME
        xy_seen = False
        for ci in range(7):
            # the paper's choice first (a margin above the lowest c_z), then the rest of the region
            cz = cz_min + d * (CZ_MARGIN, 0.25 * CZ_MARGIN, 0.0, 0.5, 0.25, 0.75, 0.95)[ci]
            if ci >= 4 and att_rate == math.inf:
                break  # the extra c_z are for the body rates only
            zl, zh, L = z_bounds(cz, a_min, a_max, g, tan_tilt)
            feas_th, th_a, th_b = theta_interval(st[0], st[3], st[6], tgt[0], st[1], st[4], st[7], tgt[1], t_hat,
                                                 L, Jx, Jy)
            if not feas_th:
                continue
            xy_seen = True
            fz, _ = _axis_into(2, st, tgt[2], t_hat, zl, zh, Jz, n, jerks, ends)
            if not fz or not _in_volume(2, st, n, jerks, ends, vol):
                continue
            mid = 0.5 * (th_a + th_b)
            first = _min_time_theta(st, tgt, t_hat, L, Jx, Jy, th_a, th_b) if criterion == MIN_TIME else mid
            n_th = 8 if att_rate < math.inf else 6
            for ti in range(n_th):
                if ti == 0:
                    th = first
                elif ti == 1:
                    th = mid
                elif ti == 2:
                    th = 0.5 * (th_a + mid)
                elif ti == 3:
                    th = 0.5 * (mid + th_b)
                elif ti == 4:
                    th = th_a + 1e-9 * (th_b - th_a)
                elif ti == 5:
                    th = th_b - 1e-9 * (th_b - th_a)
                elif ti == 6:
                    th = 0.875 * th_a + 0.125 * th_b
                else:
                    th = 0.125 * th_a + 0.875 * th_b
                if ti == 1 and criterion == MIDDLE:
                    continue  # same as the first
                bx, by = math.cos(th) * L, math.sin(th) * L
                fx, _ = _axis_into(0, st, tgt[0], t_hat, -bx, bx, Jx, n, jerks, ends)
                fy, _ = _axis_into(1, st, tgt[1], t_hat, -by, by, Jy, n, jerks, ends)
                if not (fx and fy):
                    continue
                if not (_in_volume(0, st, n, jerks, ends, vol) and _in_volume(1, st, n, jerks, ends, vol)):
                    status = XY_LEAVES_VOLUME
                    continue
                evals += 1
                w, b0, b1, b2 = max_rate(a0, n, jerks, ends, g, 0.0, t_hat)
                lo_b[0], lo_b[1], lo_b[2] = -bx, -by, zl
                hi_b[0], hi_b[1], hi_b[2] = bx, by, zh
                if w < att_rate:
                    att_rate = w
                    att_blame[0], att_blame[1], att_blame[2] = b0, b1, b2
                if w <= omega_max or w < best_rate:
                    best_rate = w
                    best_n[:] = n
                    best_j[:, :] = jerks
                    best_e[:, :] = ends
                    best_lo[:] = lo_b
                    best_hi[:] = hi_b
                    best_par[0], best_par[1], best_par[2] = math.cos(th), cz, L
                    best_par[3], best_par[4], best_par[5] = sc[0], sc[1], sc[2]
                if w <= omega_max:
                    return _write(out, OK, best_par, best_rate, best_n, best_j, best_e, best_lo, best_hi, a0, g,
                                  t_hat, cz_min, evals)
        if att_rate == math.inf:
            if attempt == 0:
                out[O_STATUS] = XY_UNREACHABLE if not xy_seen else status
                out[O_CZMIN] = cz_min
                out[O_L] = z_bounds(cz_min, a_min, a_max, g, tan_tilt)[2]
                out[O_SCALE:O_SCALE + 3] = sc
                out[O_EVALS] = evals
                return out
            break
        if attempt == MAX_JERK_REDUCTIONS:
            break
        # lower the jerk of the axes that carry the peak, in proportion to the excess
        r = max(0.3, min(0.9, 0.9 * omega_max / att_rate))
        top = max(att_blame[0], max(att_blame[1], att_blame[2]))
        for k in range(3):
            if att_blame[k] >= BLAME_SHARE * top:
                sc[k] = sc[k] * r
    return _write(out, BODY_RATES, best_par, best_rate, best_n, best_j, best_e, best_lo, best_hi, a0, g, t_hat,
                  cz_hi_end, evals)


@kernel
def _write(out: np.ndarray, status: int, par: np.ndarray, rate: float, n: np.ndarray, jerks: np.ndarray,
           ends: np.ndarray, lo: np.ndarray, hi: np.ndarray, a0: np.ndarray, g: float, t_hat: float, cz_min: float,
           evals: int) -> np.ndarray:
    out[O_STATUS] = status
    out[O_CX], out[O_CZ], out[O_L] = par[0], par[1], par[2]
    out[O_CZMIN] = cz_min
    out[O_RATE] = rate
    t_end = 0.0
    for k in range(3):
        if n[k] > 0:
            t_end = max(t_end, ends[k, n[k] - 1])
    out[O_TAIL] = max_rate(a0, n, jerks, ends, g, t_hat, t_end)[0] if t_end > t_hat else 0.0
    for k in range(3):
        out[O_SCALE + k] = par[3 + k]
        out[O_LO + k] = lo[k]
        out[O_HI + k] = hi[k]
        out[O_N + k] = n[k]
        for i in range(6):
            out[O_JERK + 6 * k + i] = jerks[k, i]
            out[O_END + 6 * k + i] = ends[k, i]
    out[O_EVALS] = evals
    return out


@entry
def split_feasible_batch(st: np.ndarray, t_hat: np.ndarray, tgt: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """:func:`split_feasible_one` for each (t_hat[i], tgt[i])."""
    out = np.empty(t_hat.shape[0], dtype=np.bool_)
    for i in range(t_hat.shape[0]):
        out[i] = split_feasible_one(st, tgt[i], t_hat[i], lim)
    return out
