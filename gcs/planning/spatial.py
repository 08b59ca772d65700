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

from gcs.planning.axis import (AxisManeuver, intercept_batch, maneuver_from_batch, to_rest,
                               to_rest_duration)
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
    return np.linspace(lo + _EDGE * span, 1.0 - _EDGE * span, N_CZ)


_THETA = np.linspace(_EDGE, math.pi / 2 - _EDGE, N_THETA)
_CX = np.cos(_THETA)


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


def max_body_rate(axes: Sequence[AxisManeuver], g: float) -> float:
    """Exact max of |omega_xy| (eq. 8) along three axis maneuvers.

    On each interval between switch times jerk is constant and f affine in
    time, so |omega| = |f x j| / |f|^2, largest where |f| is smallest.
    """
    knots = sorted({0.0, *(t for ax in axes for t in ax.switch_times)})
    if len(knots) < 2:
        return 0.0
    t0 = np.array(knots[:-1])
    T = np.diff(np.array(knots))
    mid = t0 + 0.5 * T
    f0 = np.empty((len(t0), 3))
    jv = np.empty((len(t0), 3))
    for k, ax in enumerate(axes):
        _, _, a0, _ = ax.sample(t0)
        _, _, _, jm = ax.sample(mid)
        f0[:, k] = a0
        jv[:, k] = jm
    f0[:, 2] += g
    jj = np.einsum("ij,ij->i", jv, jv)
    with np.errstate(all="ignore"):
        tau = np.where(jj > 0.0, -np.einsum("ij,ij->i", f0, jv) / jj, 0.0)
    tau = np.clip(tau, 0.0, T)
    fmin = f0 + jv * tau[:, None]
    cross = np.linalg.norm(np.cross(f0, jv), axis=1)
    nf2 = np.einsum("ij,ij->i", fmin, fmin)
    return float(np.max(cross / nf2))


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
                      volume: Volume | None = None, criterion: str = "min_time_to_rest") -> InterceptionPlan:
    """Plan through ``target`` [m] at ``t_hat`` [s from now], then to rest as early as possible.

    p0, v0, a0: current position [m], velocity [m/s], acceleration [m/s^2]
    (arena frame, z up). Failure is a status with a reason, never an exception;
    bad input raises ValueError naming the argument.
    """
    p0, v0, a0, target = _check_common(p0, v0, a0, target, limits, volume, criterion)
    t_hat = float(t_hat)
    if not math.isfinite(t_hat) or t_hat < 0.0:
        raise ValueError(f"t_hat must be finite and >= 0 s, got {t_hat!r}")
    tgt = tuple(float(x) for x in target)
    scale = 1.0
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
        scale *= max(0.3, min(0.9, 0.95 * limits.omega_max / plan.max_body_rate))
    assert last is not None
    return dataclasses.replace(last, status=PlanStatus.BODY_RATES,
                               reason=f"body rate {last.max_body_rate:.2f} rad/s > {limits.omega_max:.2f} after "
                                      f"{MAX_JERK_REDUCTIONS} jerk reductions")


def _plan_interception_once(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, target: np.ndarray, t_hat: float,
                            limits: VehicleLimits, volume: Volume | None, criterion: str,
                            jerk_scale: float) -> InterceptionPlan:
    tgt = tuple(float(x) for x in target)
    jx, jy, jz = limits.j_max
    # ---- step 1: c_z, the lowest grid value for which z intercepts and stays in the volume
    cz = _cz_grid(limits)
    L = _lateral_budget(cz, limits)
    z_lo = _z_lo(L, limits)
    z_hi = cz * limits.a_max - limits.g
    zb = intercept_batch(p0[2], v0[2], a0[2], target[2], t_hat, z_lo, z_hi, jz)
    z_pick = None
    z_reason = PlanStatus.Z_UNREACHABLE
    for i in np.flatnonzero(zb["feasible"]):
        m = maneuver_from_batch(zb, int(i), p0[2], v0[2], a0[2], jz)
        if _in_volume(m, 2, volume):
            z_pick = (int(i), m)
            break
        z_reason = PlanStatus.Z_LEAVES_VOLUME
    if z_pick is None:
        q_lo, q_hi = zb["q_lo"], zb["q_hi"]
        detail = (f"z target {target[2]:.3f} m vs reach [{q_lo.min():.3f}, {q_hi.max():.3f}] m"
                  if z_reason is PlanStatus.Z_UNREACHABLE else "every feasible c_z leaves the volume in z")
        return InterceptionPlan(z_reason, f"{z_reason.value}: {detail}", tgt, t_hat, jerk_scale=jerk_scale,
                                g=limits.g, n_candidates=N_CZ)
    iz, mz = z_pick
    c_z = float(cz[iz])
    Lz = float(L[iz])
    # ---- step 2: c_x over the lateral budget, x and y in one batch
    bx = _CX * Lz
    by = np.sqrt(1.0 - _CX * _CX) * Lz
    n = len(_CX)
    xy = intercept_batch(np.r_[np.full(n, p0[0]), np.full(n, p0[1])],
                         np.r_[np.full(n, v0[0]), np.full(n, v0[1])],
                         np.r_[np.full(n, a0[0]), np.full(n, a0[1])],
                         np.r_[np.full(n, target[0]), np.full(n, target[1])], t_hat,
                         -np.r_[bx, by], np.r_[bx, by], np.r_[np.full(n, jx), np.full(n, jy)])
    feas = xy["feasible"][:n] & xy["feasible"][n:]
    if not feas.any():
        return InterceptionPlan(PlanStatus.XY_UNREACHABLE,
                                f"{PlanStatus.XY_UNREACHABLE.value}: no split of {Lz:.2f} m/s^2 lateral thrust "
                                f"reaches ({target[0]:.3f}, {target[1]:.3f}) m (c_z={c_z:.3f})", tgt, t_hat,
                                c_z=c_z, jerk_scale=jerk_scale, g=limits.g, n_candidates=N_CZ + n)
    dur = np.maximum(xy["duration"][:n], xy["duration"][n:])
    order = _order(feas, dur, criterion)
    for i in order:
        mx = maneuver_from_batch(xy, int(i), p0[0], v0[0], a0[0], jx)
        my = maneuver_from_batch(xy, int(i) + n, p0[1], v0[1], a0[1], jy)
        if _in_volume(mx, 0, volume) and _in_volume(my, 1, volume):
            axes = (mx, my, mz)
            lo, hi = _bounds_arrays(np.array(_CX[i]), np.array(c_z), limits)
            return InterceptionPlan(
                PlanStatus.OK, "ok", tgt, t_hat, c_x=float(_CX[i]), c_z=c_z,
                criterion=f"c_z: lowest feasible; c_x: {criterion}", axes=axes,
                time_to_rest=max(ax.duration for ax in axes), max_body_rate=max_body_rate(axes, limits.g),
                jerk_scale=jerk_scale, bounds=AxisBounds(tuple(map(float, lo)), tuple(map(float, hi))),
                g=limits.g, n_candidates=N_CZ + n)
    return InterceptionPlan(PlanStatus.XY_LEAVES_VOLUME,
                            f"{PlanStatus.XY_LEAVES_VOLUME.value}: every feasible c_x leaves the volume",
                            tgt, t_hat, c_z=c_z, jerk_scale=jerk_scale, g=limits.g, n_candidates=N_CZ + n)


def _order(feasible: np.ndarray, duration: np.ndarray, criterion: str) -> list[int]:
    """Candidate indices in order of preference under ``criterion``."""
    idx = np.flatnonzero(feasible)
    if criterion == "middle":
        mid = 0.5 * (idx[0] + idx[-1])
        return sorted(idx.tolist(), key=lambda i: (abs(i - mid), i))
    return idx[np.argsort(duration[idx], kind="stable")].tolist()


# --------------------------------------------------------------------------- to rest


def plan_to_rest(p0: Any, v0: Any, a0: Any, target: Any, limits: VehicleLimits,
                 volume: Volume | None = None, criterion: str = "min_time_to_rest") -> InterceptionPlan:
    """Time-optimal plan to ``target`` [m] at rest (hover, return). Same status rules as interception.

    The split is chosen on the (c_z, c_x) grid to minimise the time to rest
    over all axes; the body-rate loop is the same as for interception.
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
        scale *= max(0.3, min(0.9, 0.95 * limits.omega_max / plan.max_body_rate))
    assert plan is not None
    return InterceptionPlan(PlanStatus.BODY_RATES,
                            f"body rate {plan.max_body_rate:.2f} rad/s > {limits.omega_max:.2f} after "
                            f"{MAX_JERK_REDUCTIONS} jerk reductions", tgt, None,
                            max_body_rate=plan.max_body_rate, jerk_scale=plan.jerk_scale, g=limits.g)


_CZ_REST = 8
_CX_REST = 8


def _plan_to_rest_once(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, target: np.ndarray,
                       limits: VehicleLimits, volume: Volume | None, jerk_scale: float) -> InterceptionPlan:
    tgt = tuple(float(x) for x in target)
    jx, jy, jz = limits.j_max
    lo_cz = limits.g / limits.a_max
    cz = np.linspace(lo_cz + 0.05 * (1 - lo_cz), 1 - 0.05 * (1 - lo_cz), _CZ_REST)
    theta = np.linspace(0.05, math.pi / 2 - 0.05, _CX_REST)
    CZ, TH = np.meshgrid(cz, theta, indexing="ij")
    CZ, TH = CZ.ravel(), TH.ravel()
    lo, hi = _bounds_arrays(np.cos(TH), CZ, limits)
    n = CZ.size
    d = to_rest_duration(np.repeat(p0, n), np.repeat(v0, n), np.repeat(a0, n), np.repeat(target, n),
                         lo.ravel(), hi.ravel(), np.repeat([jx, jy, jz], n)).reshape(3, n)
    order = np.argsort(d.max(axis=0), kind="stable")
    reason = PlanStatus.XY_LEAVES_VOLUME
    for i in order[:4]:
        axes = tuple(to_rest(p0[k], v0[k], a0[k], target[k], lo[k, i], hi[k, i], limits.j_max[k]) for k in range(3))
        bad = [k for k in range(3) if not _in_volume(axes[k], k, volume)]
        if not bad:
            return InterceptionPlan(PlanStatus.OK, "ok", tgt, None, c_x=float(np.cos(TH[i])), c_z=float(CZ[i]),
                                    criterion="min time to rest over the (c_z, c_x) grid", axes=axes,  # type: ignore
                                    time_to_rest=max(ax.duration for ax in axes),
                                    max_body_rate=max_body_rate(axes, limits.g), jerk_scale=jerk_scale,
                                    bounds=AxisBounds(tuple(map(float, lo[:, i])), tuple(map(float, hi[:, i]))),
                                    g=limits.g, n_candidates=n)
        reason = PlanStatus.Z_LEAVES_VOLUME if bad == [2] else PlanStatus.XY_LEAVES_VOLUME
    return InterceptionPlan(reason, f"{reason.value} on the way to rest", tgt, None, jerk_scale=jerk_scale,
                            g=limits.g, n_candidates=n)
