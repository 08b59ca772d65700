"""The 3D interception search, compiled: effort split, body rates and the jerk bounds together.

Paper Sections III and V-C. The axes are planned independently with acceleration bounds that come
from the thrust limits through ``c_z`` and ``c_x`` (eqs. 28-31), so any per-axis plan keeps
``a_min <= |f| <= a_max``. Reachability of each axis is monotone in its bound (a larger bound
reaches further both ways), so the feasible ``c_z`` are an interval ``[c_z_min, 1)`` and the
feasible ``theta`` (x gets ``L cos(theta)``, y ``L sin(theta)`` of the lateral budget L) an
interval. Both ends are in closed form: the reach at ``t_hat`` is a cubic in the time spent
jerking towards the bound, so the smallest bound that reaches a target is a cube root
(:func:`gcs.planning.family.upper_bound_to_reach`); each end is then checked against the reach
itself and nudged inwards where rounding put it a hair outside. The ranges are the whole open
ones: ``c_z`` from ``g/a_max`` (z cannot climb, all thrust beyond hover goes sideways) to 1,
``theta`` from 0 to pi/2, each only a hair (``EDGE``) inside.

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
blame), the jerk bound of each axis that carries at least ``BLAME_SHARE`` of the peak
(``|j_k| |f x e_k| / |f|^2`` at the peak) is lowered in proportion to the excess, the others are
kept. The search runs in four phases, the first plan within the rate limit wins:

1. descent: the paper's split (``c_z`` a margin above its lowest feasible value, ``theta`` by the
   criterion) at full jerk, then, while the rate is over the limit, the same rule for the split at
   the jerk bounds lowered by blame, at most ``DESCENT_STEPS`` times. The rate goes about like the
   jerk of the blamed axes, so one or two steps usually fit: this is the common case, a handful of
   plans;
2. if the descent ends without a plan (the paper's split unreachable, or leaving the volume, at
   the lowered jerk; or the rate not coming down, which happens where lowering the jerk moves the
   peak), every candidate split at the jerk bounds where the descent came closest: the paper's
   split and the others of the feasible region (other ``c_z``, other ``theta``: a different split
   moves the switches and the thrust at them);
3. if that fails too, the full search from full jerk again: every candidate split, then the blamed
   jerk bounds lowered (by the best candidate's blame) and every split again at the new bounds, at
   most ``MAX_JERK_REDUCTIONS`` times. So the jerk scale and the split are searched together;
4. if that fails too, the previous plan's jerk bounds (``hint``: an interception replanned tick after
   tick finds the same kind of plan at once), then the jerk bound to lower chosen by trial
   (:func:`_lower_by_trial`): from full jerk, each step lowers each axis's bound alone, and the
   blamed ones together, scans every split for each, and goes on from the lowest rate, within
   ``TRIAL_EVALS_MAX`` plan evaluations. The blame misses where the peak moves with ``|f|`` (the z
   jerk moves it): on random problems that phase 3 refused for body rates, from a hover and from
   moving starts, this finds a plan within the limit for 61-74 % (the cost: up to four split scans
   per step, only for problems phases 1-3 refuse).

Phase 3 alone was the search of the first compiled version: phases 1 and 2 only return plans that
meet every limit, so they never refuse a target phase 3 would reach, they only answer most problems
with far fewer candidate plans (on the benchmark's moving starts, where
full jerk is always over the limit, a median of 2 against 48 for phase 3 alone). If nothing fits,
the plan with the lowest rate that intercepts is returned with status BODY_RATES (for a throw
already under way, see ``InterceptionPlan.flyable_over_rate``).

Best effort (:func:`fixed_split_search`): at a fixed split each axis aims at the point of its reach
nearest the target; where the rate binds, the blamed jerk bounds are lowered the same way (the aim
moves with the reach), so a best-effort plan also holds the rate limit on ``[0, t_hat]``: along
any plan ``|omega| <= |j| / a_min``, so lowering the jerk always ends within the limit, and the
aim, clamped into the reach, is always reachable. :func:`nearest_split_search` runs that best
effort at a grid of candidate splits and keeps the aim nearest the target (a throw under way whose
kept split no longer suits the prediction).
"""

from __future__ import annotations

import math

import numpy as np

from gcs.jit import entry, kernel
from gcs.planning.family import advance, reach, upper_bound_to_reach
from gcs.planning.maneuver import N_ARCS, compact_arcs
from gcs.planning.roots import intercept_solution
from gcs.planning.status import PlanStatus

EDGE = 1e-12            # split parameters stay this far (relative) inside their open ranges
DESCENT_STEPS = 4       # phase 1: jerk reductions at the paper's split
MAX_JERK_REDUCTIONS = 12  # phase 3 (and best effort): jerk reductions, each with every candidate split
BLAME_SHARE = 0.2       # an axis whose share of the peak rate is at least this gets its jerk lowered
RATE_AIM = 0.9          # a reduction aims the rate at this fraction of the limit
TRIAL_FACTOR = 0.7      # phase 4: a trial lowers one axis's jerk bound by this factor
MIN_JERK_SCALE = 0.1    # phase 4: no jerk bound below this fraction of the vehicle's
TRIAL_EVALS_MAX = 160   # phase 4 starts no trial once the search has evaluated this many plans (about 1 ms)
N_MIN_TIME = 9          # theta grid of the "min_time_to_rest" criterion
NUDGES = 8              # attempts to move a closed-form edge inwards past rounding

# status codes: gcs.planning.status.PlanStatus's, as the plain ints the kernels return; BAD_INPUT (no
# status: non-finite input, the caller names it)
OK, Z_UNREACHABLE, XY_UNREACHABLE, Z_LEAVES_VOLUME, XY_LEAVES_VOLUME, BODY_RATES = (
    PlanStatus.OK.code, PlanStatus.Z_UNREACHABLE.code, PlanStatus.XY_UNREACHABLE.code,
    PlanStatus.Z_LEAVES_VOLUME.code, PlanStatus.XY_LEAVES_VOLUME.code, PlanStatus.BODY_RATES.code)
BAD_INPUT = -1
MIDDLE, MIN_TIME = 0, 1

# The output vector of the search kernels: one flat float64 array (one allocation, one boxing and
# one .tolist() on the Python side), each field starting where the previous one ends.
O_STATUS = 0                    # status code (above)
O_CX = O_STATUS + 1             # c_x = cos(theta) of the split
O_CZ = O_CX + 1                 # c_z of the split
O_CZMIN = O_CZ + 1              # lowest feasible c_z at the jerk bounds of the plan (or of the refusal)
O_L = O_CZMIN + 1               # lateral budget L [m/s^2]
O_RATE = O_L + 1                # peak body rate on [0, t_hat] [rad/s]
O_TAIL = O_RATE + 1             # peak body rate after t_hat [rad/s]
O_SCALE = O_TAIL + 1            # jerk scale of x, y, z (3)
O_LO = O_SCALE + 3              # acceleration lower bounds x, y, z [m/s^2] (3)
O_HI = O_LO + 3                 # acceleration upper bounds (3)
O_AXES = O_HI + 3               # the three maneuvers, one block of AXIS_LEN each:
AXIS_LEN = 4 + 2 * N_ARCS       # n, q0, v0, a0, jerks[N_ARCS], ends[N_ARCS] (AxisManeuver's own tuple)
O_ZLO = O_AXES + 3 * AXIS_LEN   # z reach at t_hat (for Z_UNREACHABLE) [m]
O_ZHI = O_ZLO + 1
O_EVALS = O_ZHI + 1             # candidate plans evaluated
O_AIM = O_EVALS + 1             # where the plan goes through at t_hat (3) [m]
O_LEN = O_AIM + 3


@entry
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
def lateral_bound_needed(q: float, v: float, a: float, tq: float, t_hat: float, J: float) -> float:
    """Smallest b [m/s^2] whose bounds +-b reach tq at t_hat (<= 0: any b > 0 does; inf: none)."""
    return max(upper_bound_to_reach(q, v, a, t_hat, J, tq), upper_bound_to_reach(-q, -v, -a, t_hat, J, -tq))


@kernel
def cz_min_search(qz: float, vz: float, az: float, tz: float, t_hat: float, a_min: float, a_max: float, g: float,
                  tan_tilt: float, Jz: float) -> tuple[bool, float]:
    """(z reachable at some c_z, the lowest such c_z) (reach grows with c_z).

    From the smallest upper bound and the largest lower bound that reach tz (closed form): the
    upper bound c_z a_max - g gives c_z directly; the lower bound f_z,min - g is a_min - g, or with
    a tilt cap L/tan(tilt) - g where L falls with c_z."""
    lo, hi = cz_range(a_max, g)
    z_up = upper_bound_to_reach(qz, vz, az, t_hat, Jz, tz)          # z_hi must be >= this
    z_down = -upper_bound_to_reach(-qz, -vz, -az, t_hat, Jz, -tz)   # z_lo must be <= this
    if z_down + g < a_min or z_up == math.inf:
        return False, hi
    cz = max(lo, (z_up + g) / a_max)
    if tan_tilt > 0.0:
        L_cap = tan_tilt * (z_down + g)  # L must be <= this
        if L_cap < 0.9 * g * tan_tilt:
            r = L_cap / a_max
            cz = max(cz, math.sqrt(max(1.0 - r * r, 0.0)))
    cz = min(cz, hi)
    step = 1e-15 * (hi - lo)
    for _ in range(NUDGES):  # the closed form is exact up to rounding: check it against the reach
        if _z_ok(cz, qz, vz, az, tz, t_hat, a_min, a_max, g, tan_tilt, Jz):
            return True, cz
        if cz >= hi:
            break
        cz = min(cz + step, hi)
        step *= 16.0
    return False, hi


@kernel
def theta_interval(qx: float, vx: float, ax: float, tx: float, qy: float, vy: float, ay: float, ty: float,
                   t_hat: float, L: float, Jx: float, Jy: float) -> tuple[bool, float, float]:
    """(some theta reaches both, th_a, th_b): the feasible theta interval for lateral budget L.

    x needs L cos(theta) >= bx, y needs L sin(theta) >= by (the smallest bounds that reach, closed
    form): theta in [asin(by/L), acos(bx/L)], within [EDGE, pi/2 - EDGE]."""
    t_lo, t_hi = EDGE, math.pi / 2 - EDGE
    bx = lateral_bound_needed(qx, vx, ax, tx, t_hat, Jx)
    by = lateral_bound_needed(qy, vy, ay, ty, t_hat, Jy)
    if not (bx <= math.cos(t_lo) * L and by <= math.sin(t_hi) * L):
        return False, 0.0, 0.0
    th_x = t_hi if bx <= math.cos(t_hi) * L else math.acos(bx / L)  # largest theta with x reachable
    th_y = t_lo if by <= math.sin(t_lo) * L else math.asin(by / L)  # smallest theta with y reachable
    step = 1e-15
    for _ in range(NUDGES):
        ok_x = _lat_ok(th_x, False, qx, vx, ax, tx, t_hat, L, Jx)
        ok_y = _lat_ok(th_y, True, qy, vy, ay, ty, t_hat, L, Jy)
        if ok_x and ok_y:
            return th_y <= th_x, th_y, th_x
        if not ok_x:
            th_x = max(th_x - step, t_lo)
        if not ok_y:
            th_y = min(th_y + step, t_hi)
        step *= 16.0
    return False, 0.0, 0.0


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



@kernel
def _xy_into(st: np.ndarray, tgt: np.ndarray, t_hat: float, th: float, L: float, Jx: float, Jy: float,
             n: np.ndarray, jerks: np.ndarray, ends: np.ndarray, vol: np.ndarray) -> int:
    """The x and y maneuvers of the split theta into rows 0 and 1: OK, XY_UNREACHABLE or XY_LEAVES_VOLUME."""
    bx, by = math.cos(th) * L, math.sin(th) * L
    fx, _ = _axis_into(0, st, tgt[0], t_hat, -bx, bx, Jx, n, jerks, ends)
    fy, _ = _axis_into(1, st, tgt[1], t_hat, -by, by, Jy, n, jerks, ends)
    if not (fx and fy):
        return XY_UNREACHABLE
    if not (_in_volume(0, st, n, jerks, ends, vol) and _in_volume(1, st, n, jerks, ends, vol)):
        return XY_LEAVES_VOLUME
    return OK


@kernel
def _lower_blamed(sc: np.ndarray, b0: float, b1: float, b2: float, rate: float, omega_max: float) -> None:
    """Lower the jerk scale of each axis carrying at least BLAME_SHARE of the peak, by the excess."""
    r = max(0.3, min(0.9, RATE_AIM * omega_max / rate))
    top = max(b0, max(b1, b2))
    if b0 >= BLAME_SHARE * top:
        sc[0] *= r
    if b1 >= BLAME_SHARE * top:
        sc[1] *= r
    if b2 >= BLAME_SHARE * top:
        sc[2] *= r


@kernel
def _keep(par: np.ndarray, cx: float, cz: float, L: float, sc: np.ndarray, lo0: float, lo1: float, lo2: float,
          hi0: float, hi1: float, hi2: float, n: np.ndarray, jerks: np.ndarray, ends: np.ndarray,
          best_n: np.ndarray, best_j: np.ndarray, best_e: np.ndarray) -> None:
    """Copy a candidate plan and its split (par: c_x, c_z, L, scales x3, lo x3, hi x3) into the best slot."""
    par[0], par[1], par[2] = cx, cz, L
    par[3], par[4], par[5] = sc[0], sc[1], sc[2]
    par[6], par[7], par[8] = lo0, lo1, lo2
    par[9], par[10], par[11] = hi0, hi1, hi2
    best_n[:] = n
    best_j[:, :] = jerks
    best_e[:, :] = ends


@kernel
def _workspace() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Scratch of the searches: a candidate plan (n, jerks, ends) and the best so far (best_n, best_j,
    best_e, best_par: see :func:`_keep`)."""
    return (np.zeros(3, dtype=np.int64), np.zeros((3, N_ARCS)), np.zeros((3, N_ARCS)), np.zeros(3, dtype=np.int64),
            np.zeros((3, N_ARCS)), np.zeros((3, N_ARCS)), np.zeros(12))


@kernel
def _finite(x: np.ndarray) -> bool:
    for i in range(x.shape[0]):
        if not math.isfinite(x[i]):
            return False
    return True


# what a scan of every split at fixed jerk bounds found (see _scan)
FOUND, NO_Z, NONE, OVER = 0, 1, 2, 3


@kernel
def _scan(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray, criterion: int,
          sc: np.ndarray, n: np.ndarray, jerks: np.ndarray, ends: np.ndarray, best_n: np.ndarray, best_j: np.ndarray,
          best_e: np.ndarray, best_par: np.ndarray, best_rate: float
          ) -> tuple[int, float, float, float, float, float, float, int, int]:
    """Every candidate split at the jerk scales sc, first within the rate limit wins (phases 2 and 3).

    The plan with the lowest rate so far is kept in the best_* arrays. Returns (what: FOUND, NO_Z
    (z unreachable), NONE (no split intercepts in the volume) or OVER (all over the limit),
    cz_min, this scan's lowest rate and each axis's share of it, the lowest rate so far, plans
    evaluated, and for NONE the status: XY_UNREACHABLE, Z_LEAVES_VOLUME or XY_LEAVES_VOLUME).
    """
    a_min, a_max, g, tan_tilt, omega_max = lim[0], lim[1], lim[2], lim[3], lim[4]
    Jx, Jy, Jz = lim[5] * sc[0], lim[6] * sc[1], lim[7] * sc[2]
    ok, cz_min = cz_min_search(st[2], st[5], st[8], tgt[2], t_hat, a_min, a_max, g, tan_tilt, Jz)
    if not ok:
        return NO_Z, cz_min, math.inf, 0.0, 0.0, 0.0, best_rate, 0, Z_UNREACHABLE
    d = cz_range(a_max, g)[1] - cz_min
    rate = math.inf  # this scan's best rate, and each axis's share of it
    b0 = b1 = b2 = 0.0
    status = Z_LEAVES_VOLUME
    xy_seen = False
    evals = 0
    for ci in range(7):
        # the paper's choice first (a margin above the lowest c_z), then the rest of the region
        cz = cz_min + d * (lim[8], 0.25 * lim[8], 0.0, 0.5, 0.25, 0.75, 0.95)[ci]
        if ci >= 4 and rate == math.inf:
            break  # the extra c_z are for the body rates only
        zl, zh, L = z_bounds(cz, a_min, a_max, g, tan_tilt)
        feas_th, th_a, th_b = theta_interval(st[0], st[3], st[6], tgt[0], st[1], st[4], st[7], tgt[1], t_hat, L, Jx,
                                             Jy)
        if not feas_th:
            continue
        xy_seen = True
        fz, _ = _axis_into(2, st, tgt[2], t_hat, zl, zh, Jz, n, jerks, ends)
        if not fz or not _in_volume(2, st, n, jerks, ends, vol):
            continue
        mid = 0.5 * (th_a + th_b)
        first = _min_time_theta(st, tgt, t_hat, L, Jx, Jy, th_a, th_b) if criterion == MIN_TIME else mid
        for ti in range(8 if rate < math.inf else 6):
            if ti == 1 and criterion == MIDDLE:
                continue  # same as the first
            # first, middle, the quarters, the edges, the eighths
            th = (first, mid, 0.5 * (th_a + mid), 0.5 * (mid + th_b), th_a + 1e-9 * (th_b - th_a),
                  th_b - 1e-9 * (th_b - th_a), 0.875 * th_a + 0.125 * th_b, 0.125 * th_a + 0.875 * th_b)[ti]
            res = _xy_into(st, tgt, t_hat, th, L, Jx, Jy, n, jerks, ends, vol)
            if res != OK:
                if res == XY_LEAVES_VOLUME:
                    status = XY_LEAVES_VOLUME
                continue
            evals += 1
            w, s0, s1, s2 = max_rate(st[6:9], n, jerks, ends, g, 0.0, t_hat)
            if w < rate:
                rate, b0, b1, b2 = w, s0, s1, s2
            if w <= omega_max or w < best_rate:
                best_rate = w
                bx, by = math.cos(th) * L, math.sin(th) * L
                _keep(best_par, math.cos(th), cz, L, sc, -bx, -by, zl, bx, by, zh, n, jerks, ends, best_n, best_j,
                      best_e)
            if w <= omega_max:
                return FOUND, cz_min, rate, b0, b1, b2, best_rate, evals, OK
    if rate == math.inf:
        return NONE, cz_min, rate, b0, b1, b2, best_rate, evals, XY_UNREACHABLE if not xy_seen else status
    return OVER, cz_min, rate, b0, b1, b2, best_rate, evals, BODY_RATES


@entry
def plan_search(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray,
                criterion: int, hint: np.ndarray) -> np.ndarray:
    """The interception plan (layout O_*): see the module docstring for the phases.

    st: (p0, v0, a0) as 9 floats; lim: a_min, a_max, g, tan_tilt (<= 0: none), omega_max, jx, jy, jz, c_z slack;
    vol: (1, lo x3, hi x3) or (0, ...) for no volume; hint: the jerk scales (x, y, z) of the plan
    flown before this one, tried with every split before phase 4 (ones: no hint). Status BAD_INPUT
    for a non-finite st, tgt, t_hat or hint, or t_hat < 0.
    """
    out = np.zeros(O_LEN)
    if not (_finite(st) and _finite(tgt) and math.isfinite(t_hat) and t_hat >= 0.0 and _finite(hint)):
        out[O_STATUS] = BAD_INPUT
        return out
    out[O_AIM:O_AIM + 3] = tgt
    a_min, a_max, g, tan_tilt, omega_max = lim[0], lim[1], lim[2], lim[3], lim[4]
    a0 = st[6:9]
    sc = np.ones(3)
    n, jerks, ends, best_n, best_j, best_e, best_par = _workspace()
    best_rate = math.inf
    evals = 0
    cz_hi_end = cz_range(a_max, g)[1]

    # phase 1: the paper's split, the blamed jerk bounds lowered until the rate fits
    best_sc = np.ones(3)  # the scales of the descent's lowest rate (phase 2)
    for step in range(DESCENT_STEPS + 1):
        Jx, Jy, Jz = lim[5] * sc[0], lim[6] * sc[1], lim[7] * sc[2]
        ok, cz_min = cz_min_search(st[2], st[5], st[8], tgt[2], t_hat, a_min, a_max, g, tan_tilt, Jz)
        if not ok:
            break
        cz = cz_min + lim[8] * (cz_hi_end - cz_min)
        zl, zh, L = z_bounds(cz, a_min, a_max, g, tan_tilt)
        feas_th, th_a, th_b = theta_interval(st[0], st[3], st[6], tgt[0], st[1], st[4], st[7], tgt[1], t_hat, L,
                                             Jx, Jy)
        if not feas_th:
            break
        fz, _ = _axis_into(2, st, tgt[2], t_hat, zl, zh, Jz, n, jerks, ends)
        if not fz or not _in_volume(2, st, n, jerks, ends, vol):
            break
        th = _min_time_theta(st, tgt, t_hat, L, Jx, Jy, th_a, th_b) if criterion == MIN_TIME else 0.5 * (th_a + th_b)
        if _xy_into(st, tgt, t_hat, th, L, Jx, Jy, n, jerks, ends, vol) != OK:
            break
        evals += 1
        w, b0, b1, b2 = max_rate(a0, n, jerks, ends, g, 0.0, t_hat)
        if w < best_rate:
            best_rate = w
            best_sc[:] = sc
            bx, by = math.cos(th) * L, math.sin(th) * L
            _keep(best_par, math.cos(th), cz, L, sc, -bx, -by, zl, bx, by, zh, n, jerks, ends, best_n, best_j, best_e)
        if w <= omega_max:
            return _write(out, OK, best_par, best_rate, best_n, best_j, best_e, st, g, t_hat, cz_min, evals)
        _lower_blamed(sc, b0, b1, b2, w, omega_max)

    # phase 2: every split at the jerk bounds where the descent came closest (full jerk: phase 3 does that)
    if best_sc[0] < 1.0 or best_sc[1] < 1.0 or best_sc[2] < 1.0:
        what, _, _, _, _, _, best_rate, k, _ = _scan(st, tgt, t_hat, lim, vol, criterion, best_sc, n, jerks, ends,
                                                     best_n, best_j, best_e, best_par, best_rate)
        evals += k
        if what == FOUND:
            return _write(out, OK, best_par, best_rate, best_n, best_j, best_e, st, g, t_hat, cz_min, evals)

    # phase 3: every split at every jerk bound, from full jerk
    sc[:] = 1.0
    full_rate = full_b0 = full_b1 = full_b2 = 0.0  # the full-jerk scan's lowest rate and blame (phase 4 starts there)
    for attempt in range(MAX_JERK_REDUCTIONS + 1):
        what, cz_min, rate, b0, b1, b2, best_rate, k, status = _scan(st, tgt, t_hat, lim, vol, criterion, sc, n,
                                                                     jerks, ends, best_n, best_j, best_e, best_par,
                                                                     best_rate)
        evals += k
        if attempt == 0:
            full_rate, full_b0, full_b1, full_b2 = rate, b0, b1, b2
        if what == FOUND:
            return _write(out, OK, best_par, best_rate, best_n, best_j, best_e, st, g, t_hat, cz_min, evals)
        if what == NO_Z and attempt == 0:
            zl, zh, _ = z_bounds(cz_hi_end, a_min, a_max, g, tan_tilt)
            out[O_STATUS] = Z_UNREACHABLE
            out[O_ZLO], out[O_ZHI] = reach(st[2], st[5], st[8], t_hat, zl, zh, lim[7])
            out[O_SCALE:O_SCALE + 3] = sc
            return out
        if what == NONE and attempt == 0 and best_rate == math.inf:
            out[O_STATUS] = status
            out[O_CZMIN] = cz_min
            out[O_L] = z_bounds(cz_min, a_min, a_max, g, tan_tilt)[2]
            out[O_SCALE:O_SCALE + 3] = sc
            out[O_EVALS] = evals
            return out
        if what != OVER or attempt == MAX_JERK_REDUCTIONS:
            break
        _lower_blamed(sc, b0, b1, b2, rate, omega_max)

    # the previous plan's jerk bounds, then phase 4: which jerk bound to lower, chosen by trial
    if MIN_JERK_SCALE <= min(hint[0], min(hint[1], hint[2])) and max(hint[0], max(hint[1], hint[2])) <= 1.0 and (
            hint[0] < 1.0 or hint[1] < 1.0 or hint[2] < 1.0):
        sc[:] = hint
        what, cz_min, _, _, _, _, best_rate, k, _ = _scan(st, tgt, t_hat, lim, vol, criterion, sc, n, jerks, ends,
                                                          best_n, best_j, best_e, best_par, best_rate)
        evals += k
        if what == FOUND:
            return _write(out, OK, best_par, best_rate, best_n, best_j, best_e, st, g, t_hat, cz_min, evals)
    found, cz_min, best_rate, k = _lower_by_trial(st, tgt, t_hat, lim, vol, criterion, n, jerks, ends, best_n,
                                                  best_j, best_e, best_par, best_rate, TRIAL_EVALS_MAX - evals,
                                                  full_rate, full_b0, full_b1, full_b2)
    evals += k
    if found:
        return _write(out, OK, best_par, best_rate, best_n, best_j, best_e, st, g, t_hat, cz_min, evals)
    return _write(out, BODY_RATES, best_par, best_rate, best_n, best_j, best_e, st, g, t_hat, cz_hi_end, evals)


@kernel
def _lower_by_trial(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray, criterion: int,
                    n: np.ndarray, jerks: np.ndarray, ends: np.ndarray, best_n: np.ndarray, best_j: np.ndarray,
                    best_e: np.ndarray, best_par: np.ndarray, best_rate: float, budget: int, rate: float,
                    b0: float, b1: float, b2: float) -> tuple[bool, float, float, int]:
    """Phase 4, after the blamed reductions failed: from full jerk (``rate`` and the blame ``b0..b2``:
    phase 3's scan there), each step tries lowering each axis's jerk bound alone by TRIAL_FACTOR, and
    the blamed ones together, with every split (:func:`_scan`), and goes on from the trial with the
    lowest rate, at most MAX_JERK_REDUCTIONS steps; no trial starts once ``budget`` plans have been
    evaluated (one scan may go past it). The first trial within the rate limit wins. (found, cz_min,
    best_rate, plans evaluated).

    Why: the blame is each axis's share of ``|f x j|`` at the peak, but the peak also depends on ``|f|``
    there, which the z jerk (and the axes' timing) moves. On random problems the blamed reductions
    refused for body rates, a brute-force grid over the split and the three jerk scales found a plan
    within the limit for about half; lowering z (or the axis not blamed) alone is what most of them
    needed. Each trial is a whole split scan, so this runs only where phases 1-3 found nothing."""
    omega_max = lim[4]
    sc = np.ones(3)
    trial = np.ones(3)
    evals = 0
    cz_min = 0.0
    if budget <= 0 or not math.isfinite(rate):
        return False, cz_min, best_rate, evals
    for _ in range(MAX_JERK_REDUCTIONS):
        next_rate = math.inf
        nb0 = nb1 = nb2 = 0.0
        nsc0, nsc1, nsc2 = sc[0], sc[1], sc[2]
        for m in range(4):
            trial[:] = sc
            if m < 3:
                trial[m] *= TRIAL_FACTOR
            else:
                _lower_blamed(trial, b0, b1, b2, rate, omega_max)
            if trial[0] < MIN_JERK_SCALE or trial[1] < MIN_JERK_SCALE or trial[2] < MIN_JERK_SCALE:
                continue
            if evals >= budget:
                return False, cz_min, best_rate, evals
            what, czm, w, t0, t1, t2, best_rate, k, _ = _scan(st, tgt, t_hat, lim, vol, criterion, trial, n, jerks,
                                                              ends, best_n, best_j, best_e, best_par, best_rate)
            evals += k
            cz_min = czm
            if what == FOUND:
                return True, czm, best_rate, evals
            if what == OVER and w < next_rate:
                next_rate, nb0, nb1, nb2 = w, t0, t1, t2
                nsc0, nsc1, nsc2 = trial[0], trial[1], trial[2]
        if next_rate == math.inf:
            break  # every trial lost the target (or the volume): lowering further only loses more reach
        sc[0], sc[1], sc[2] = nsc0, nsc1, nsc2
        rate, b0, b1, b2 = next_rate, nb0, nb1, nb2
    return False, cz_min, best_rate, evals


@entry
def fixed_split_search(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray,
                       lo: np.ndarray, hi: np.ndarray, max_reductions: int) -> np.ndarray:
    """Best effort at the fixed split (acceleration bounds lo, hi): each axis aims at the point of its
    reach nearest the target (O_AIM); where the rate binds on [0, t_hat] the blamed jerk bounds are
    lowered up to ``max_reductions`` times (the aim moves with the reach), as in :func:`plan_search`;
    ``max_reductions=0`` keeps the full jerk bounds (the aim nearest the target, whatever the rate).

    Status OK, Z_/XY_LEAVES_VOLUME, BODY_RATES (only if MAX_JERK_REDUCTIONS do not fit), or
    BAD_INPUT (non-finite input, t_hat < 0, or not lo < 0 < hi).
    """
    out = np.zeros(O_LEN)
    bounds_ok = True
    for k in range(3):
        bounds_ok = bounds_ok and lo[k] < 0.0 < hi[k]
    if not (_finite(st) and _finite(tgt) and math.isfinite(t_hat) and t_hat >= 0.0 and bounds_ok):
        out[O_STATUS] = BAD_INPUT
        return out
    g, omega_max = lim[2], lim[4]
    a0 = st[6:9]
    sc = np.ones(3)
    aim = np.empty(3)
    n, jerks, ends, best_n, best_j, best_e, best_par = _workspace()
    best_aim = np.empty(3)
    best_rate = math.inf
    evals = 0
    for _ in range(max(0, min(max_reductions, MAX_JERK_REDUCTIONS)) + 1):
        evals += 1
        for k in range(3):
            J = lim[5 + k] * sc[k]
            q_lo, q_hi = reach(st[k], st[3 + k], st[6 + k], t_hat, lo[k], hi[k], J)
            aim[k] = min(max(tgt[k], q_lo), q_hi)
            f, _ = _axis_into(k, st, aim[k], t_hat, lo[k], hi[k], J, n, jerks, ends)
            if not f:  # rounding at the very edge of the interval: the limit itself
                aim[k] = q_hi if aim[k] >= 0.5 * (q_lo + q_hi) else q_lo
                _axis_into(k, st, aim[k], t_hat, lo[k], hi[k], J, n, jerks, ends)
        if not _in_volume(2, st, n, jerks, ends, vol):
            out[O_STATUS] = Z_LEAVES_VOLUME
            return out
        if not (_in_volume(0, st, n, jerks, ends, vol) and _in_volume(1, st, n, jerks, ends, vol)):
            out[O_STATUS] = XY_LEAVES_VOLUME
            return out
        w, b0, b1, b2 = max_rate(a0, n, jerks, ends, g, 0.0, t_hat)
        if w < best_rate:
            best_rate = w
            best_aim[:] = aim
            _keep(best_par, math.nan, math.nan, math.nan, sc, lo[0], lo[1], lo[2], hi[0], hi[1], hi[2], n, jerks, ends,
                  best_n, best_j, best_e)
        if w <= omega_max:
            break
        _lower_blamed(sc, b0, b1, b2, w, omega_max)
    out[O_AIM:O_AIM + 3] = best_aim
    return _write(out, OK if best_rate <= omega_max else BODY_RATES, best_par, best_rate, best_n, best_j, best_e, st,
                  g, t_hat, math.nan, evals)


N_NEAREST_THETA = 9     # nearest_split_search: theta candidates spread over (0, pi/2) per c_z
N_NEAREST_CZ = 5        # ... and c_z candidates spread over its range
N_NEAREST_REFINE = 3    # ... then halvings of both steps around the best candidate


@kernel
def _nearest_try(best: np.ndarray, split: np.ndarray, st: np.ndarray, tgt: np.ndarray, t_hat: float,
                 lim: np.ndarray, vol: np.ndarray, cz: float, th: float, max_reductions: int) -> None:
    """One candidate split of :func:`nearest_split_search`: kept in ``best`` (and its c_z, theta and
    squared aim shift in ``split``) when it is within the volume and the rate limit and aims nearer the
    target (equal aims: the lower rate)."""
    c_lo, c_hi = cz_range(lim[1], lim[2])
    cz = min(max(cz, c_lo), c_hi)
    th = min(max(th, EDGE), math.pi / 2 - EDGE)
    zl, zh, L = z_bounds(cz, lim[0], lim[1], lim[2], lim[3])
    bx, by = math.cos(th) * L, math.sin(th) * L
    lo = np.array((-bx, -by, zl))
    hi = np.array((bx, by, zh))
    o = fixed_split_search(st, tgt, t_hat, lim, vol, lo, hi, max_reductions)
    evals = best[O_EVALS] + o[O_EVALS]
    if o[O_STATUS] == OK:
        d = 0.0
        for k in range(3):
            d += (o[O_AIM + k] - tgt[k]) ** 2
        if best[O_STATUS] != OK or d < split[2] or (d == split[2] and o[O_RATE] < best[O_RATE]):
            best[:] = o
            best[O_CX], best[O_CZ], best[O_L] = math.cos(th), cz, L
            split[0], split[1], split[2] = cz, th, d
    best[O_EVALS] = evals


@entry
def nearest_split_search(st: np.ndarray, tgt: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray,
                         max_reductions: int) -> np.ndarray:
    """Best effort over the splits: :func:`fixed_split_search` at candidate splits, and of the plans within
    the volume and the rate limit the one whose aim is nearest the target (the lower rate among equals).

    Where a throw under way drifts out of reach, the kept split's best effort can aim far off (its
    lateral budget set for the prediction it was made on) while another split reaches within a few
    centimetres. The candidates: ``c_z`` at its lowest value reaching the z target and the slack above
    it (where z can reach), and N_NEAREST_CZ spread over its range; for each, ``theta`` where x just
    reaches, where y just reaches, and N_NEAREST_THETA spread over (0, pi/2); then N_NEAREST_REFINE
    times both steps halved around the best so far. A heuristic grid, not the nearest point of the
    joint reach (tests/test_search.py measures it against a dense grid). Status OK, or XY_UNREACHABLE
    where no candidate is within the volume and the rate limit (BAD_INPUT as
    :func:`fixed_split_search`)."""
    best = np.zeros(O_LEN)
    best[O_STATUS] = XY_UNREACHABLE
    best[O_CZMIN] = math.nan
    split = np.zeros(3)  # the best candidate's c_z, theta, squared aim shift
    if not (_finite(st) and _finite(tgt) and math.isfinite(t_hat) and t_hat >= 0.0):
        best[O_STATUS] = BAD_INPUT
        return best
    a_min, a_max, g, tan_tilt, slack = lim[0], lim[1], lim[2], lim[3], lim[8]
    c_lo, c_hi = cz_range(a_max, g)
    z_ok, cz_min = cz_min_search(st[2], st[5], st[8], tgt[2], t_hat, a_min, a_max, g, tan_tilt, lim[7])
    czs = np.empty(N_NEAREST_CZ + 2)
    for i in range(N_NEAREST_CZ):
        czs[i] = c_lo + (c_hi - c_lo) * (i + 0.5) / N_NEAREST_CZ
    n_cz = N_NEAREST_CZ
    if z_ok:
        czs[n_cz], czs[n_cz + 1] = cz_min, cz_min + slack * (c_hi - cz_min)
        n_cz += 2
    t_lo, t_hi = EDGE, math.pi / 2 - EDGE
    bx = lateral_bound_needed(st[0], st[3], st[6], tgt[0], t_hat, lim[5])
    by = lateral_bound_needed(st[1], st[4], st[7], tgt[1], t_hat, lim[6])
    for i in range(n_cz):
        if best[O_STATUS] == OK and split[2] == 0.0:
            break  # the target itself is reached
        cz = czs[i]
        L = z_bounds(cz, a_min, a_max, g, tan_tilt)[2]
        th_x = t_hi if bx <= 0.0 else (math.acos(bx / L) if bx < L else t_lo)  # x just reaches
        th_y = t_lo if by <= 0.0 else (math.asin(by / L) if by < L else t_hi)  # y just reaches
        _nearest_try(best, split, st, tgt, t_hat, lim, vol, cz, th_x, max_reductions)
        _nearest_try(best, split, st, tgt, t_hat, lim, vol, cz, th_y, max_reductions)
        for k in range(N_NEAREST_THETA):
            _nearest_try(best, split, st, tgt, t_hat, lim, vol, cz, t_lo + (t_hi - t_lo) * (k + 0.5) / N_NEAREST_THETA,
                         max_reductions)
    d_cz, d_th = 0.5 * (c_hi - c_lo) / N_NEAREST_CZ, 0.5 * (t_hi - t_lo) / N_NEAREST_THETA
    for _ in range(N_NEAREST_REFINE):
        if best[O_STATUS] != OK or split[2] == 0.0:
            break
        cz0, th0 = split[0], split[1]
        for dc in (-d_cz, 0.0, d_cz):
            for dt in (-d_th, 0.0, d_th):
                if dc != 0.0 or dt != 0.0:
                    _nearest_try(best, split, st, tgt, t_hat, lim, vol, cz0 + dc, th0 + dt, max_reductions)
        d_cz, d_th = 0.5 * d_cz, 0.5 * d_th
    return best


@kernel
def _write(out: np.ndarray, status: int, par: np.ndarray, rate: float, n: np.ndarray, jerks: np.ndarray,
           ends: np.ndarray, st: np.ndarray, g: float, t_hat: float, cz_min: float, evals: int) -> np.ndarray:
    """Fill the output vector with a plan (par: see :func:`_keep`); the tail rate is computed here."""
    out[O_STATUS] = status
    out[O_CX], out[O_CZ], out[O_L] = par[0], par[1], par[2]
    out[O_CZMIN] = cz_min
    out[O_RATE] = rate
    t_end = 0.0
    for k in range(3):
        if n[k] > 0:
            t_end = max(t_end, ends[k, n[k] - 1])
    out[O_TAIL] = max_rate(st[6:9], n, jerks, ends, g, t_hat, t_end)[0] if t_end > t_hat else 0.0
    for k in range(3):
        out[O_SCALE + k] = par[3 + k]
        out[O_LO + k] = par[6 + k]
        out[O_HI + k] = par[9 + k]
        b = O_AXES + AXIS_LEN * k
        out[b], out[b + 1], out[b + 2], out[b + 3] = n[k], st[k], st[3 + k], st[6 + k]
        for i in range(N_ARCS):
            out[b + 4 + i] = jerks[k, i]
            out[b + 4 + N_ARCS + i] = ends[k, i]
    out[O_EVALS] = evals
    return out


@entry
def split_feasible_batch(st: np.ndarray, t_hat: np.ndarray, tgt: np.ndarray, lim: np.ndarray) -> np.ndarray:
    """:func:`split_feasible_one` for each (t_hat[i], tgt[i])."""
    out = np.empty(t_hat.shape[0], dtype=np.bool_)
    for i in range(t_hat.shape[0]):
        out[i] = split_feasible_one(st, tgt[i], t_hat[i], lim)
    return out
