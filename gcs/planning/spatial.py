"""Three axes: effort split, the 3D interception / to-rest plan, body rates and the command.

Paper Sections II, III and V-C. The axes are planned independently with acceleration bounds that
come from the thrust limits through ``c_z`` and ``c_x`` (eqs. 28-31), so any per-axis plan keeps
``a_min <= |f| <= a_max``. The interception search (split, body rates and jerk bounds together)
is compiled and documented in :mod:`gcs.planning.search`; this module validates, assembles the
result and holds the to-rest plan and the command.

Choices the paper leaves open, made here:

* ``c_z``: a margin (``CZ_MARGIN``) above its lowest feasible value (paper V-C step 1): lower
  ``c_z`` leaves the most thrust for x and y, the margin some slack for tracking.
* ``c_x``: x gets ``L cos(theta)``, y gets ``L sin(theta)`` of the lateral budget ``L``; among
  the feasible ``theta``, ``criterion`` picks one: ``"min_time_to_rest"`` (the shortest time to
  rest over all axes) or ``"middle"`` (default: the middle of the feasible range, most slack).
* Tilt: when ``limits.tilt_max`` is set, the z lower bound is raised so that
  ``|f_xy| <= tan(tilt_max) f_z`` always holds, and the lateral budget is capped at
  ``0.9 g tan(tilt_max)`` so that z can still descend.
* Body rates (eq. 8): held on ``[0, t_hat]`` of an interception plan (the part that is flown;
  why that is enough: :mod:`gcs.planning.search`), and along the whole of a to-rest plan, where
  all jerk bounds are lowered together until they fit (paper Section III: with no deadline the
  reach lost does not matter).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from gcs.planning import search
from gcs.planning.axis import AxisManeuver, intercept, reachable_interval, to_rest
from gcs.planning.search import CZ_MARGIN, MAX_JERK_REDUCTIONS
from gcs.planning.limits import VehicleLimits, Volume

CRITERIA = ("middle", "min_time_to_rest")  # in the order of search.MIDDLE, search.MIN_TIME


class PlanStatus(enum.Enum):
    """Why a plan is (not) flyable."""

    OK = "ok"
    Z_UNREACHABLE = "z unreachable at t_hat"
    XY_UNREACHABLE = "x/y unreachable at t_hat"
    Z_LEAVES_VOLUME = "z maneuver leaves the volume"
    XY_LEAVES_VOLUME = "x/y maneuver leaves the volume"
    BODY_RATES = "body rates above the limit even with reduced jerk"


_STATUS = (PlanStatus.OK, PlanStatus.Z_UNREACHABLE, PlanStatus.XY_UNREACHABLE, PlanStatus.Z_LEAVES_VOLUME,
           PlanStatus.XY_LEAVES_VOLUME, PlanStatus.BODY_RATES)  # by search's status codes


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


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class InterceptionPlan:
    """A 3D plan: three axis maneuvers from the current state, or the reason there is none.

    Times are relative to the planning instant. ``t_hat`` is None for a
    to-rest plan. ``max_body_rate`` [rad/s] is the largest roll/pitch rate of
    eq. (8) along the part of the plan that is flown (up to ``t_hat`` for an
    interception, all of it to rest), ``max_body_rate_tail`` the largest after
    ``t_hat`` (not flown: the controller plans to rest afresh there);
    ``jerk_scales`` the factors the x, y, z jerk bounds were lowered by to
    respect ``omega_max`` and ``jerk_scale`` the smallest of them.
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
    max_body_rate_tail: float = float("nan")
    jerk_scales: tuple[float, float, float] = (1.0, 1.0, 1.0)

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


def _arc_arrays(axes: Sequence[AxisManeuver]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(a0 (3,), n (3,), jerks (3, 6), ends (3, 6)) of three maneuvers, for the compiled kernels."""
    n = np.array([len(ax.jerks) for ax in axes], dtype=np.int64)
    jerks = np.zeros((3, 6))
    ends = np.zeros((3, 6))
    for k, ax in enumerate(axes):
        jerks[k, :n[k]] = ax.jerks
        ends[k, :n[k]] = ax.switch_times
    return np.array([ax.a0 for ax in axes], dtype=float), n, jerks, ends


def max_body_rate(axes: Sequence[AxisManeuver], g: float, t_end: float = math.inf) -> float:
    """Exact max of |omega_xy| (eq. 8) along three axis maneuvers, up to t_end [s] (default: all).

    On each interval between switch times jerk is constant and f affine in time, so
    |omega| = |f x j| / |f|^2, largest where |f| is smallest (:func:`gcs.planning.search.max_rate`).
    """
    a0, n, jerks, ends = _arc_arrays(axes)
    T = max(ax.duration for ax in axes)
    return float(search.max_rate(a0, n, jerks, ends, float(g), 0.0, min(float(t_end), T))[0])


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
    (0, 1] starts the body-rate search at lowered jerk bounds (a replanning caller
    may pass the last scale that worked); if nothing intercepts there, the search
    starts over at full jerk.
    """
    js = float(jerk_scale_start)
    if not (math.isfinite(js) and 0.0 < js <= 1.0):
        raise ValueError(f"jerk_scale_start must be in (0, 1], got {jerk_scale_start!r}")
    p0, v0, a0, target = _check_common(p0, v0, a0, target, limits, volume, criterion)
    t_hat = float(t_hat)
    if not math.isfinite(t_hat) or t_hat < 0.0:
        raise ValueError(f"t_hat must be finite and >= 0 s, got {t_hat!r}")
    st = np.concatenate([p0, v0, a0])
    lim = _limits_vector(limits)
    vol = _volume_vector(volume)
    crit = CRITERIA.index(criterion)
    out = search.plan_search(st, target, t_hat, lim, vol, crit, js)
    if js < 1.0 and out[search.O_STATUS] not in (search.OK, search.BODY_RATES):
        out = search.plan_search(st, target, t_hat, lim, vol, crit, 1.0)
    return _plan_from(out, p0, v0, a0, target, t_hat, limits, criterion)


def _limits_vector(limits: VehicleLimits) -> np.ndarray:
    tan_tilt = math.tan(limits.tilt_max) if limits.tilt_max is not None else 0.0
    return np.array([limits.a_min, limits.a_max, limits.g, tan_tilt, limits.omega_max, *limits.j_max])


def _volume_vector(volume: Volume | None) -> np.ndarray:
    if volume is None:
        return np.zeros(7)
    return np.array([1.0, *volume.lo, *volume.hi])


def _plan_from(out: np.ndarray, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, target: np.ndarray, t_hat: float,
               limits: VehicleLimits, criterion: str) -> InterceptionPlan:
    """InterceptionPlan from the output vector of :func:`gcs.planning.search.plan_search`."""
    S = search
    status = _STATUS[int(out[S.O_STATUS])]
    tgt = (float(target[0]), float(target[1]), float(target[2]))
    g = limits.g
    scales = (float(out[S.O_SCALE]), float(out[S.O_SCALE + 1]), float(out[S.O_SCALE + 2]))
    common = dict(jerk_scale=min(scales), jerk_scales=scales, g=g, n_candidates=int(out[S.O_EVALS]))
    if status is PlanStatus.Z_UNREACHABLE:
        return InterceptionPlan(status, f"{status.value}: z target {target[2]:.3f} m vs reach "
                                        f"[{out[S.O_ZLO]:.3f}, {out[S.O_ZHI]:.3f}] m", tgt, t_hat, **common)
    cz_min = float(out[S.O_CZMIN])
    if status is PlanStatus.XY_UNREACHABLE:
        return InterceptionPlan(status, f"{status.value}: no split of {out[S.O_L]:.2f} m/s^2 lateral thrust "
                                        f"reaches ({target[0]:.3f}, {target[1]:.3f}) m (c_z={cz_min:.3f})", tgt, t_hat,
                                c_z=cz_min, **common)
    if status in (PlanStatus.Z_LEAVES_VOLUME, PlanStatus.XY_LEAVES_VOLUME):
        return InterceptionPlan(status, f"{status.value}: every feasible split leaves the volume", tgt, t_hat,
                                c_z=cz_min, **common)
    axes = []
    for k in range(3):
        n = int(out[S.O_N + k])
        jerks = tuple(out[S.O_JERK + 6 * k:S.O_JERK + 6 * k + n].tolist())
        ends = tuple(out[S.O_END + 6 * k:S.O_END + 6 * k + n].tolist())
        axes.append(AxisManeuver(float(p0[k]), float(v0[k]), float(a0[k]), jerks, ends))
    rate = float(out[S.O_RATE])
    if status is PlanStatus.OK:
        reason = "ok"
    else:
        reason = (f"body rate {rate:.2f} rad/s > {limits.omega_max:.2f} up to t_hat with the jerk bounds lowered "
                  f"to x({scales[0]:.3f}, {scales[1]:.3f}, {scales[2]:.3f}), no split fits")
    bounds = AxisBounds(tuple(out[S.O_LO:S.O_LO + 3].tolist()), tuple(out[S.O_HI:S.O_HI + 3].tolist()))
    return InterceptionPlan(status, reason, tgt, t_hat, c_x=float(out[S.O_CX]), c_z=float(out[S.O_CZ]),
                            criterion=f"c_z: lowest feasible + {CZ_MARGIN:.0%} margin; c_x: {criterion}",
                            axes=(axes[0], axes[1], axes[2]), time_to_rest=max(ax.duration for ax in axes),
                            max_body_rate=rate, bounds=bounds, max_body_rate_tail=float(out[S.O_TAIL]), **common)


def _rate_step(omega_max: float, omega: float) -> float:
    """Factor for the jerk bounds after a plan whose largest body rate was omega [rad/s].

    Proportional: the rate scales about like the jerk; a step of at least 10% and at
    most 70% per replan.
    """
    return max(0.3, min(0.9, 0.95 * omega_max / omega))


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
        q_lo, q_hi = reachable_interval(float(p0[k]), float(v0[k]), float(a0[k]), t_hat, lo, hi, J)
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
                            time_to_rest=max(ax.duration for ax in axes_t), max_body_rate=max_body_rate(axes_t, limits.g, t_hat),
                            bounds=bounds, g=limits.g), shift


def split_feasible(p0: Any, v0: Any, a0: Any, t_hat: np.ndarray, targets: np.ndarray,
                   limits: VehicleLimits) -> np.ndarray:
    """Vectorised: for many (t_hat, target) pairs, does some effort split reach the target?

    The same test as :func:`plan_interception`'s first step (the same compiled split search at
    full jerk, :func:`gcs.planning.search.split_feasible_one`), for all candidates; the volume
    and body rates are not checked here (the full plan does that for the candidate chosen).
    """
    st = np.concatenate([np.asarray(x, dtype=float).reshape(3) for x in (p0, v0, a0)])
    t = np.ascontiguousarray(np.asarray(t_hat, dtype=float).ravel())
    tg = np.ascontiguousarray(np.asarray(targets, dtype=float).reshape(-1, 3))
    return search.split_feasible_batch(st, t, tg, _limits_vector(limits))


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
