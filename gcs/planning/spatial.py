"""Three axes: effort split, the 3D interception / to-rest plan, body rates and the command.

Paper Sections II, III and V-C. The axes are planned independently with
acceleration bounds that come from the thrust limits through ``c_z`` and
``c_x`` (eqs. 28-31), so any per-axis plan keeps ``a_min <= |f| <= a_max``.

Choices the paper leaves open, made here:

* ``c_z``: the lowest value on a grid (``N_CZ`` points over
  ``(g/a_max, 1)``) for which z intercepts and stays in the volume (paper
  V-C step 1). Lower ``c_z`` leaves the most thrust for x and y.
* ``c_x``: x gets ``L cos(theta)``, y gets ``L sin(theta)`` of the lateral
  budget ``L``; among the grid values of ``theta`` for which both axes
  intercept and stay in the volume, ``criterion`` picks one:
  ``"min_time_to_rest"`` (default: the shortest time to rest over all axes)
  or ``"middle"`` (the middle of the feasible range: most slack on both).
* Tilt: when ``limits.tilt_max`` is set, the z lower bound is raised so
  that ``|f_xy| <= tan(tilt_max) f_z`` always holds, and the lateral budget
  is capped at ``0.9 g tan(tilt_max)`` so that z can still descend.
* Body rates: eq. (8) along the plan. Within an arc every jerk is constant
  and ``f`` is affine in time, so ``|omega_xy| = |f x j| / |f|^2`` and its
  maximum on the arc is closed form (smallest ``|f|``). When it exceeds
  ``omega_max``, all jerk bounds are lowered and the plan is made again
  (paper Section III), at most ``MAX_JERK_REDUCTIONS`` times.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from gcs.planning.axis import AxisManeuver, intercept, intercept_batch, reachable_interval, to_rest
from gcs.planning.family import reach as _reach_s
from gcs.planning.limits import VehicleLimits, Volume

N_CZ = 24
N_THETA = 24
MAX_JERK_REDUCTIONS = 8
_EDGE = 1e-3  # keep every axis bound strictly away from zero
CRITERIA = ("min_time_to_rest", "middle")


class PlanStatus(enum.Enum):
    """Why a plan is (not) flyable."""

    OK = "ok"
    Z_UNREACHABLE = "z unreachable at t_hat"
    XY_UNREACHABLE = "x/y unreachable at t_hat"
    Z_LEAVES_VOLUME = "z maneuver leaves the volume"
    XY_LEAVES_VOLUME = "x/y maneuver leaves the volume"
    BODY_RATES = "body rates above the limit even with reduced jerk"


@dataclass(frozen=True)
class AxisBounds:
    """Per-axis acceleration bounds [m/s^2] for one effort split."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def axis_bounds(c_x: float, c_z: float, limits: VehicleLimits) -> AxisBounds:
    """Per-axis acceleration bounds from the effort split (eqs. 28-31, plus the tilt cap)."""
    lo, hi = _bounds_arrays(np.asarray(c_x, float), np.asarray(c_z, float), limits)
    return AxisBounds(tuple(float(x) for x in lo), tuple(float(x) for x in hi))


def _lateral_budget(c_z: np.ndarray, limits: VehicleLimits) -> np.ndarray:
    L = np.sqrt(np.maximum(limits.a_max ** 2 - (c_z * limits.a_max) ** 2, 0.0))
    if limits.tilt_max is not None:
        L = np.minimum(L, 0.9 * limits.g * math.tan(limits.tilt_max))
    return L


def _z_lo(L: np.ndarray, limits: VehicleLimits) -> np.ndarray:
    fz_min = np.full_like(L, limits.a_min)
    if limits.tilt_max is not None:
        fz_min = np.maximum(fz_min, L / math.tan(limits.tilt_max))
    return fz_min - limits.g


def _bounds_arrays(c_x: np.ndarray, c_z: np.ndarray, limits: VehicleLimits) -> tuple[np.ndarray, np.ndarray]:
    L = _lateral_budget(c_z, limits)
    cy = np.sqrt(np.maximum(1.0 - c_x * c_x, 0.0))
    hi = np.stack([c_x * L, cy * L, c_z * limits.a_max - limits.g])
    lo = np.stack([-c_x * L, -cy * L, _z_lo(L, limits)])
    return lo, hi


def _cz_grid(limits: VehicleLimits) -> np.ndarray:
    lo = limits.g / limits.a_max
    span = 1.0 - lo
    return np.linspace(lo + 1e-9 * span, 1.0 - 1e-9 * span, N_CZ)


_THETA = np.linspace(_EDGE, math.pi / 2 - _EDGE, N_THETA)


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class InterceptionPlan:
    """A 3D plan: three axis maneuvers from the current state, or the reason there is none.

    Times are relative to the planning instant. ``t_hat`` is None for a
    to-rest plan. ``max_body_rate`` [rad/s] is the largest roll/pitch rate of
    eq. (8) along the plan; ``jerk_scale`` the factor the jerk bounds were
    lowered by to respect ``omega_max``.
    """

    status: PlanStatus
    reason: str
    target: tuple[float, float, float]
    t_hat: float | None
    c_x: float = float("nan")
    c_z: float = float("nan")
    criterion: str = ""
    axes: tuple[AxisManeuver, AxisManeuver, AxisManeuver] | None = None
    time_to_rest: float = float("inf")
    max_body_rate: float = float("nan")
    jerk_scale: float = 1.0
    bounds: AxisBounds | None = None
    g: float = 9.81
    n_candidates: int = 0

    @property
    def ok(self) -> bool:
        return self.status is PlanStatus.OK

    @property
    def flyable_over_rate(self) -> bool:
        """Intercepts, but only above the body-rate limit (axes present): for throws already under way."""
        return self.status is PlanStatus.BODY_RATES and self.axes is not None

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a, j), each (..., 3), at time(s) t [s] after planning."""
        if self.axes is None:
            raise ValueError(f"no plan: {self.reason}")
        cols = [ax.sample(t) for ax in self.axes]
        return tuple(np.stack([np.asarray(c[k]) for c in cols], axis=-1) for k in range(4))  # type: ignore

    def command(self, t: float, R: Any, attitude_gain: float = 0.0) -> tuple[float, np.ndarray]:
        """(thrust a [m/s^2], body rates FLU [rad/s]) at time t for measured attitude R (FLU in arena).

        Equations (5)-(8); ``attitude_gain`` [1/s] adds a term turning the
        measured thrust axis ``R e_z`` towards the planned ``f/|f|``. Yaw rate
        is 0: yaw does not enter the translational dynamics and is held by a
        separate law.
        """
        _, _, acc, jerk = self.sample(float(t))
        return thrust_and_rates(acc, jerk, R, self.g, attitude_gain)

    def path(self, n: int = 50) -> np.ndarray:
        """(n, 3) positions evenly spaced in time over the plan (for logs and plots)."""
        T = self.time_to_rest if math.isfinite(self.time_to_rest) else 0.0
        return self.sample(np.linspace(0.0, T, n))[0]


def thrust_and_rates(acc: np.ndarray, jerk: np.ndarray, R: Any, g: float,
                     attitude_gain: float = 0.0) -> tuple[float, np.ndarray]:
    """Eqs. (5)-(8) for one instant: planned acceleration and jerk [arena] to thrust and FLU rates."""
    R = np.asarray(R, dtype=float)
    f = np.asarray(acc, dtype=float) + np.array([0.0, 0.0, g])
    a = float(np.linalg.norm(f))
    fb = f / a
    jv = np.asarray(jerk, dtype=float)
    fbar_dot = (jv - fb * float(fb @ jv)) / a
    body = R.T @ fbar_dot  # = (omega_y, -omega_x, 0) in FLU
    omega = np.array([-body[1], body[0], 0.0])
    if attitude_gain > 0.0:
        z_meas = R[:, 2]
        err_world = np.cross(z_meas, fb)  # rotation axis taking the measured thrust axis to the planned
        err_body = R.T @ err_world
        omega[0] += attitude_gain * err_body[0]
        omega[1] += attitude_gain * err_body[1]
    return a, omega


def max_body_rate(axes: Sequence[AxisManeuver], g: float, t_end: float = math.inf) -> float:
    """Exact max of |omega_xy| (eq. 8) along three axis maneuvers.

    On each interval between switch times jerk is constant and f affine in
    time, so |omega| = |f x j| / |f|^2, largest where |f| is smallest.
    Plain Python: a plan has at most ~18 such intervals.
    """
    knots = sorted({0.0, *(t for ax in axes for t in ax.switch_times)})
    # per axis: arc end times, jerks, and the state at each arc start
    per_axis = []
    for ax in axes:
        starts, q, v, a, jerk = ax.knots()
        per_axis.append((ax.switch_times, ax.jerks, starts, a, jerk))
    best = 0.0
    idx = [0, 0, 0]
    for t0, t1 in zip(knots[:-1], knots[1:]):
        if t0 >= t_end:
            break
        t1 = min(t1, t_end)
        T = t1 - t0
        if T <= 0.0:
            continue
        f = [0.0, 0.0, 0.0]
        j = [0.0, 0.0, 0.0]
        for k, (ends, jerks, starts, acc, _) in enumerate(per_axis):
            i = idx[k]
            while i < len(ends) and ends[i] <= t0:
                i += 1
            idx[k] = i
            if i < len(ends):
                j[k] = jerks[i]
                f[k] = acc[i] + jerks[i] * (t0 - starts[i])
            else:
                j[k] = 0.0
                f[k] = 0.0  # at rest
        f[2] += g
        jj = j[0] * j[0] + j[1] * j[1] + j[2] * j[2]
        if jj == 0.0:
            continue
        tau = -(f[0] * j[0] + f[1] * j[1] + f[2] * j[2]) / jj
        tau = min(max(tau, 0.0), T)
        fm = (f[0] + j[0] * tau, f[1] + j[1] * tau, f[2] + j[2] * tau)
        cx = f[1] * j[2] - f[2] * j[1]
        cy = f[2] * j[0] - f[0] * j[2]
        cz = f[0] * j[1] - f[1] * j[0]
        w = math.sqrt(cx * cx + cy * cy + cz * cz) / (fm[0] * fm[0] + fm[1] * fm[1] + fm[2] * fm[2])
        if w > best:
            best = w
    return best


# --------------------------------------------------------------------------- validation


def _vec3(name: str, x: Any) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.shape != (3,):
        raise ValueError(f"{name} must be a 3-vector, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be finite, got {a.tolist()}")
    return a


def _check_common(p0: Any, v0: Any, a0: Any, target: Any, limits: Any, volume: Any, criterion: str):
    if not isinstance(limits, VehicleLimits):
        raise ValueError("limits must be a VehicleLimits")
    if volume is not None and not isinstance(volume, Volume):
        raise ValueError("volume must be a Volume or None")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    return _vec3("p0", p0), _vec3("v0", v0), _vec3("a0", a0), _vec3("target", target)


def _in_volume(m: AxisManeuver, k: int, volume: Volume | None) -> bool:
    if volume is None:
        return True
    lo, hi = m.extrema()
    return volume.lo[k] <= lo and hi <= volume.hi[k]


# --------------------------------------------------------------------------- interception


def plan_interception(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, limits: VehicleLimits,
                      volume: Volume | None = None, criterion: str = "middle",
                      jerk_scale_start: float = 1.0) -> InterceptionPlan:
    """Plan through ``target`` [m] at ``t_hat`` [s from now], then to rest as early as possible.

    p0, v0, a0: current position [m], velocity [m/s], acceleration [m/s^2]
    (arena frame, z up). Failure is a status with a reason, never an exception;
    bad input raises ValueError naming the argument. ``jerk_scale_start`` in
    (0, 1] starts the body-rate loop at a lowered jerk (a replanning caller
    passes the last scale that worked); if nothing intercepts there, the loop
    starts over at full jerk.
    """
    js = float(jerk_scale_start)
    if not (math.isfinite(js) and 0.0 < js <= 1.0):
        raise ValueError(f"jerk_scale_start must be in (0, 1], got {jerk_scale_start!r}")
    if js < 1.0:
        plan = _plan_interception_scaled(p0, v0, a0, target, t_hat, limits, volume, criterion, js)
        if plan.ok or plan.flyable_over_rate:
            return plan
    return _plan_interception_scaled(p0, v0, a0, target, t_hat, limits, volume, criterion, 1.0)


def _plan_interception_scaled(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, limits: VehicleLimits,
                              volume: Volume | None, criterion: str, scale: float) -> InterceptionPlan:
    """The body-rate loop of :func:`plan_interception`, from jerk scale ``scale``."""
    p0, v0, a0, target = _check_common(p0, v0, a0, target, limits, volume, criterion)
    t_hat = float(t_hat)
    if not math.isfinite(t_hat) or t_hat < 0.0:
        raise ValueError(f"t_hat must be finite and >= 0 s, got {t_hat!r}")
    last: InterceptionPlan | None = None
    for _ in range(MAX_JERK_REDUCTIONS + 1):
        plan = _plan_interception_once(p0, v0, a0, target, t_hat, limits.scaled_jerk(scale) if scale != 1.0
                                       else limits, volume, criterion, scale)
        if not plan.ok:
            if last is None:
                return plan
            # the last plan that intercepts is kept (axes included) so that a caller already
            # committed to this throw can still fly it, knowingly over the rate limit
            return dataclasses.replace(
                last, status=PlanStatus.BODY_RATES,
                reason=f"body rate {last.max_body_rate:.2f} rad/s > {limits.omega_max:.2f} at jerk "
                       f"x{last.jerk_scale:.3f}; lower jerk gives: {plan.reason}")
        if plan.max_body_rate <= limits.omega_max:
            return plan
        last = plan
        scale *= _rate_step(limits.omega_max, plan.max_body_rate)
    assert last is not None
    return dataclasses.replace(last, status=PlanStatus.BODY_RATES,
                               reason=f"body rate {last.max_body_rate:.2f} rad/s > {limits.omega_max:.2f} after "
                                      f"{MAX_JERK_REDUCTIONS} jerk reductions")


def _rate_step(omega_max: float, omega: float) -> float:
    """Factor for the jerk bounds after a plan whose largest body rate was omega [rad/s].

    Proportional: the rate scales about like the jerk; a step of at least 10% and at
    most 70% per replan.
    """
    return max(0.3, min(0.9, 0.95 * omega_max / omega))


_BISECT = 40          # bisection steps on a split parameter (closed-form reach checks only)
CZ_MARGIN = 0.1       # c_z above its lowest feasible value, as a fraction of the rest of its range


def _reach_axis(k: int, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, t_hat: float, lo: float, hi: float,
                J: float) -> tuple[float, float]:
    return _reach_s(float(p0[k]), float(v0[k]), float(a0[k]), t_hat, lo, hi, J)


def _bisect_bool(ok, lo: float, hi: float, want_low: bool) -> float:
    """Boundary of a monotone predicate on [lo, hi]: the smallest (want_low) or largest x with ok(x)."""
    for _ in range(_BISECT):
        mid = 0.5 * (lo + hi)
        if ok(mid):
            if want_low:
                hi = mid
            else:
                lo = mid
        else:
            if want_low:
                lo = mid
            else:
                hi = mid
    return hi if want_low else lo


def _plan_interception_once(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, target: np.ndarray, t_hat: float,
                            limits: VehicleLimits, volume: Volume | None, criterion: str,
                            jerk_scale: float) -> InterceptionPlan:
    """One plan at fixed jerk bounds: c_z then c_x, each found by bisection on closed-form reach.

    Reachability of each axis is monotone in its split parameter (a larger bound reaches
    further both ways), so the feasible c_z are an interval [c_z_min, 1) and the feasible
    theta (x gets L cos(theta), y gets L sin(theta)) an interval; only the chosen split
    is then planned with the (more expensive) interception solver.
    """
    tgt = tuple(float(x) for x in target)
    jx, jy, jz = limits.j_max
    g, a_max = limits.g, limits.a_max
    cz_grid = _cz_grid(limits)
    cz_lo_end, cz_hi_end = float(cz_grid[0]), float(cz_grid[-1])

    tan_tilt = math.tan(limits.tilt_max) if limits.tilt_max is not None else None

    def z_bounds(cz: float) -> tuple[float, float, float]:
        """(z_lo, z_hi, lateral budget L) for c_z: scalar twin of _bounds_arrays."""
        L = math.sqrt(max(a_max * a_max - (cz * a_max) ** 2, 0.0))
        fz_min = limits.a_min
        if tan_tilt is not None:
            L = min(L, 0.9 * g * tan_tilt)
            fz_min = max(fz_min, L / tan_tilt)
        return fz_min - g, cz * a_max - g, L

    def z_ok(cz: float) -> bool:
        zl, zh, _ = z_bounds(cz)
        q_lo, q_hi = _reach_axis(2, p0, v0, a0, t_hat, zl, zh, jz)
        return q_lo <= target[2] <= q_hi

    if not z_ok(cz_hi_end):
        zl, zh, _ = z_bounds(cz_hi_end)
        q_lo, q_hi = _reach_axis(2, p0, v0, a0, t_hat, zl, zh, jz)
        return InterceptionPlan(PlanStatus.Z_UNREACHABLE,
                                f"{PlanStatus.Z_UNREACHABLE.value}: z target {target[2]:.3f} m vs reach "
                                f"[{q_lo:.3f}, {q_hi:.3f}] m", tgt, t_hat, jerk_scale=jerk_scale, g=g)
    cz_min = cz_lo_end if z_ok(cz_lo_end) else _bisect_bool(z_ok, cz_lo_end, cz_hi_end, want_low=True)

    def theta_interval(L: float) -> tuple[float, float] | None:
        t_lo, t_hi = float(_THETA[0]), float(_THETA[-1])

        def x_ok(th: float) -> bool:
            b = math.cos(th) * L
            q_lo, q_hi = _reach_axis(0, p0, v0, a0, t_hat, -b, b, jx)
            return q_lo <= target[0] <= q_hi

        def y_ok(th: float) -> bool:
            b = math.sin(th) * L
            q_lo, q_hi = _reach_axis(1, p0, v0, a0, t_hat, -b, b, jy)
            return q_lo <= target[1] <= q_hi

        if not (x_ok(t_lo) and y_ok(t_hi)):
            return None
        th_x = t_hi if x_ok(t_hi) else _bisect_bool(x_ok, t_lo, t_hi, want_low=False)
        th_y = t_lo if y_ok(t_lo) else _bisect_bool(y_ok, t_lo, t_hi, want_low=True)
        return (th_y, th_x) if th_y <= th_x else None

    # c_z: a little above the lowest feasible value when x/y still fit there (slack for tracking)
    z_reason = PlanStatus.Z_LEAVES_VOLUME
    xy_seen = False
    for cz in (cz_min + CZ_MARGIN * (cz_hi_end - cz_min), cz_min + 0.25 * CZ_MARGIN * (cz_hi_end - cz_min), cz_min,
               cz_min + 0.5 * (cz_hi_end - cz_min)):
        zl, zh, L = z_bounds(cz)
        interval = theta_interval(L)
        if interval is None:
            continue
        xy_seen = True
        mz = intercept(p0[2], v0[2], a0[2], target[2], t_hat, zl, zh, jz)
        if mz is None or not _in_volume(mz, 2, volume):
            continue
        th_a, th_b = interval
        mid = 0.5 * (th_a + th_b)
        tries = (mid, 0.5 * (th_a + mid), 0.5 * (mid + th_b), th_a + 1e-9, th_b - 1e-9)
        if criterion == "min_time_to_rest":
            tries = (_min_time_theta(p0, v0, a0, target, t_hat, L, jx, jy, th_a, th_b),) + tries
        for th in tries:
            bx, by = math.cos(th) * L, math.sin(th) * L
            mx = intercept(p0[0], v0[0], a0[0], target[0], t_hat, -bx, bx, jx)
            my = intercept(p0[1], v0[1], a0[1], target[1], t_hat, -by, by, jy)
            if mx is None or my is None:
                continue
            if _in_volume(mx, 0, volume) and _in_volume(my, 1, volume):
                axes = (mx, my, mz)
                cx = math.cos(th)
                return InterceptionPlan(
                    PlanStatus.OK, "ok", tgt, t_hat, c_x=cx, c_z=cz,
                    criterion=f"c_z: lowest feasible + {CZ_MARGIN:.0%} margin; c_x: {criterion}", axes=axes,
                    time_to_rest=max(ax.duration for ax in axes), max_body_rate=max_body_rate(axes, g, t_hat),
                    jerk_scale=jerk_scale, bounds=AxisBounds((-bx, -by, zl), (bx, by, zh)), g=g)
            z_reason = PlanStatus.XY_LEAVES_VOLUME
    if not xy_seen:
        L = z_bounds(cz_min)[2]
        return InterceptionPlan(PlanStatus.XY_UNREACHABLE,
                                f"{PlanStatus.XY_UNREACHABLE.value}: no split of {L:.2f} m/s^2 lateral thrust "
                                f"reaches ({target[0]:.3f}, {target[1]:.3f}) m (c_z={cz_min:.3f})", tgt, t_hat,
                                c_z=cz_min, jerk_scale=jerk_scale, g=g)
    return InterceptionPlan(z_reason, f"{z_reason.value}: every feasible split leaves the volume", tgt, t_hat,
                            c_z=cz_min, jerk_scale=jerk_scale, g=g)


def plan_with_bounds(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, bounds: AxisBounds,
                     limits: VehicleLimits, volume: Volume | None = None) -> tuple[InterceptionPlan, float]:
    """Best effort at a fixed split: each axis aims at the point of its reach nearest the target.

    For a throw already under way whose target drifted just out of reach: with the
    split kept fixed, every axis is feasible by construction (the aim is clamped into
    its reachable interval). Returns the plan and how far [m] the aim moved from the
    target. The plan's status is OK only if it also stays in the volume.
    """
    p0, v0, a0, target = _check_common(p0, v0, a0, target, limits, volume, "middle")
    t_hat = float(t_hat)
    aim = np.array(target, dtype=float)
    axes = []
    for k in range(3):
        lo, hi, J = bounds.lo[k], bounds.hi[k], limits.j_max[k]
        q_lo, q_hi = _reach_s(float(p0[k]), float(v0[k]), float(a0[k]), t_hat, lo, hi, J)
        aim[k] = min(max(aim[k], q_lo), q_hi)
        m = intercept(p0[k], v0[k], a0[k], aim[k], t_hat, lo, hi, J)
        if m is None:  # rounding at the very edge of the interval: take the limit itself
            aim[k] = q_hi if aim[k] >= 0.5 * (q_lo + q_hi) else q_lo
            m = intercept(p0[k], v0[k], a0[k], aim[k], t_hat, lo, hi, J)
        if m is None:
            return InterceptionPlan(PlanStatus.XY_UNREACHABLE if k < 2 else PlanStatus.Z_UNREACHABLE,
                                    "no maneuver even at the reach limit", tuple(map(float, target)), t_hat,
                                    g=limits.g), math.inf
        axes.append(m)
    shift = float(np.linalg.norm(aim - target))
    out = [k for k in range(3) if not _in_volume(axes[k], k, volume)]
    status = PlanStatus.OK if not out else (PlanStatus.Z_LEAVES_VOLUME if out == [2] else PlanStatus.XY_LEAVES_VOLUME)
    axes_t = (axes[0], axes[1], axes[2])
    return InterceptionPlan(status, f"fixed split, aim moved {100 * shift:.1f} cm into reach" if not out
                            else f"{status.value} at the fixed split", tuple(map(float, aim)), t_hat,
                            c_x=float("nan"), c_z=float("nan"), criterion="fixed split (best effort)", axes=axes_t,
                            time_to_rest=max(ax.duration for ax in axes_t), max_body_rate=max_body_rate(axes_t, limits.g),
                            bounds=bounds, g=limits.g), shift


def split_feasible(p0: Any, v0: Any, a0: Any, t_hat: np.ndarray, targets: np.ndarray,
                   limits: VehicleLimits) -> np.ndarray:
    """Vectorised: for many (t_hat, target) pairs, does some effort split reach the target?

    The same test as :func:`plan_interception`'s search (closed-form reach, bisection on
    c_z then on theta), for all candidates at once; the volume and body rates are not
    checked here (the full plan does that for the candidate finally chosen).
    """
    p0, v0, a0 = (np.asarray(x, dtype=float) for x in (p0, v0, a0))
    t = np.asarray(t_hat, dtype=float).ravel()
    tg = np.asarray(targets, dtype=float).reshape(-1, 3)
    n = len(t)
    jx, jy, jz = limits.j_max
    cz_grid = _cz_grid(limits)
    lo_end, hi_end = float(cz_grid[0]), float(cz_grid[-1])

    def z_ok(cz: np.ndarray) -> np.ndarray:
        L = _lateral_budget(cz, limits)
        q_lo, q_hi = reachable_interval(p0[2], v0[2], a0[2], t, _z_lo(L, limits), cz * limits.a_max - limits.g, jz)
        return (q_lo <= tg[:, 2]) & (tg[:, 2] <= q_hi)

    feasible = z_ok(np.full(n, hi_end))
    cz = _bisect_mask(z_ok, np.full(n, lo_end), np.full(n, hi_end), want_low=True)
    L = _lateral_budget(cz, limits)

    def ax_ok(k: int, bound: np.ndarray, J: float) -> np.ndarray:
        q_lo, q_hi = reachable_interval(p0[k], v0[k], a0[k], t, -bound, bound, J)
        return (q_lo <= tg[:, k]) & (tg[:, k] <= q_hi)

    th_lo, th_hi = float(_THETA[0]), float(_THETA[-1])
    feasible &= ax_ok(0, np.cos(th_lo) * L, jx) & ax_ok(1, np.sin(th_hi) * L, jy)
    # largest theta with x reachable, smallest with y reachable
    th_x = _bisect_mask(lambda th: ax_ok(0, np.cos(th) * L, jx), np.full(n, th_lo), np.full(n, th_hi),
                        want_low=False)
    th_y = _bisect_mask(lambda th: ax_ok(1, np.sin(th) * L, jy), np.full(n, th_lo), np.full(n, th_hi),
                        want_low=True)
    return feasible & (th_y <= th_x)


def _bisect_mask(ok, lo: np.ndarray, hi: np.ndarray, want_low: bool) -> np.ndarray:
    """Vectorised :func:`_bisect_bool`: the boundary of a monotone predicate, element by element.

    An end that already satisfies the predicate (lo when want_low, hi otherwise) is returned as is.
    """
    end_ok = ok(lo if want_low else hi)
    a, b = lo.copy(), hi.copy()
    for _ in range(_BISECT):
        mid = 0.5 * (a + b)
        m = ok(mid)
        if want_low:
            b, a = np.where(m, mid, b), np.where(m, a, mid)
        else:
            a, b = np.where(m, mid, a), np.where(m, b, mid)
    return np.where(end_ok, lo if want_low else hi, b if want_low else a)


def _min_time_theta(p0, v0, a0, target, t_hat, L, jx, jy, th_a, th_b, n: int = 9) -> float:
    """theta in [th_a, th_b] minimising max(T_x, T_y) on a small grid (one vectorised batch)."""
    th = np.linspace(th_a, th_b, n)
    bx, by = np.cos(th) * L, np.sin(th) * L
    b = intercept_batch(np.r_[np.full(n, p0[0]), np.full(n, p0[1])], np.r_[np.full(n, v0[0]), np.full(n, v0[1])],
                        np.r_[np.full(n, a0[0]), np.full(n, a0[1])],
                        np.r_[np.full(n, target[0]), np.full(n, target[1])], t_hat,
                        -np.r_[bx, by], np.r_[bx, by], np.r_[np.full(n, jx), np.full(n, jy)])
    d = np.maximum(b["duration"][:n], b["duration"][n:])
    return float(th[int(np.argmin(d))])


def plan_to_rest(p0: Any, v0: Any, a0: Any, target: Any, limits: VehicleLimits,
                 volume: Volume | None = None, criterion: str = "middle") -> InterceptionPlan:
    """Time-optimal plan to ``target`` [m] at rest (hover, return). Same status rules as interception.

    The split follows the remaining displacement (see _plan_to_rest_once); the
    body-rate loop is the same as for interception.
    """
    p0, v0, a0, target = _check_common(p0, v0, a0, target, limits, volume, criterion)
    tgt = tuple(float(x) for x in target)
    scale = 1.0
    plan = None
    for _ in range(MAX_JERK_REDUCTIONS + 1):
        lim = limits.scaled_jerk(scale) if scale != 1.0 else limits
        plan = _plan_to_rest_once(p0, v0, a0, target, lim, volume, scale)
        if not plan.ok or plan.max_body_rate <= limits.omega_max:
            return plan
        scale *= _rate_step(limits.omega_max, plan.max_body_rate)
    assert plan is not None
    return InterceptionPlan(PlanStatus.BODY_RATES,
                            f"body rate {plan.max_body_rate:.2f} rad/s > {limits.omega_max:.2f} after "
                            f"{MAX_JERK_REDUCTIONS} jerk reductions", tgt, None,
                            max_body_rate=plan.max_body_rate, jerk_scale=plan.jerk_scale, g=limits.g)


CZ_REST = 0.5  # to rest: c_z at this fraction of its range (climb and descent both well served)


def _plan_to_rest_once(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, target: np.ndarray,
                       limits: VehicleLimits, volume: Volume | None, jerk_scale: float) -> InterceptionPlan:
    """One to-rest plan at fixed jerk bounds, with the split set by the remaining displacement.

    There is no interception time to meet, so no search: the lateral budget is split
    between x and y in proportion to the displacement still to go, counting the
    stopping distance of the current velocity (|v| v / 2 a_lat), so that the two
    horizontal axes take about the same time; c_z sits mid-range.
    """
    tgt = tuple(float(x) for x in target)
    lo_cz = limits.g / limits.a_max
    cz = lo_cz + CZ_REST * (1.0 - lo_cz)
    L = float(_lateral_budget(np.array(cz), limits))
    stop = v0[:2] * np.abs(v0[:2]) / (2.0 * max(L, 1e-9))
    d = np.abs(target[:2] - p0[:2] - stop) + 1e-3
    theta = min(max(math.atan2(d[1], d[0]), 0.05), math.pi / 2 - 0.05)
    lo, hi = _bounds_arrays(np.array(math.cos(theta)), np.array(cz), limits)
    axes = tuple(to_rest(p0[k], v0[k], a0[k], target[k], float(lo[k]), float(hi[k]), limits.j_max[k])
                 for k in range(3))
    bad = [k for k in range(3) if not _in_volume(axes[k], k, volume)]
    if bad:
        reason = PlanStatus.Z_LEAVES_VOLUME if bad == [2] else PlanStatus.XY_LEAVES_VOLUME
        return InterceptionPlan(reason, f"{reason.value} on the way to rest", tgt, None, jerk_scale=jerk_scale,
                                g=limits.g)
    return InterceptionPlan(PlanStatus.OK, "ok", tgt, None, c_x=math.cos(theta), c_z=cz,
                            criterion="split by remaining displacement; c_z mid-range", axes=axes,  # type: ignore
                            time_to_rest=max(ax.duration for ax in axes), max_body_rate=max_body_rate(axes, limits.g),
                            jerk_scale=jerk_scale, bounds=AxisBounds(tuple(map(float, lo)), tuple(map(float, hi))),
                            g=limits.g)
