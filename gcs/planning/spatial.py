"""Three axes: effort split, the 3D interception / to-rest plan, body rates and the command.

Paper Sections II, III and V-C. The axes are planned independently with acceleration bounds that
come from the thrust limits through ``c_z`` and ``c_x`` (eqs. 28-31), so any per-axis plan keeps
``a_min <= |f| <= a_max``. The interception search (split, body rates and jerk bounds together)
is compiled and documented in :mod:`gcs.planning.search`; this module validates, assembles the
result and holds the to-rest plan and the command.

Choices the paper leaves open, made here:

* ``c_z``: a margin (``VehicleLimits.cz_margin``) above its lowest feasible value (paper V-C step 1): lower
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
  reach lost does not matter). The best effort at a fixed split (:func:`plan_with_bounds`) holds
  the limit on ``[0, t_hat]`` as well.
* Speed: the kernels validate the values (a BAD_INPUT status, the error named here only then),
  results come back as one vector read with one ``.tolist()``, and plans are built without the
  dataclass ``__init__``: the Python side of a plan costs a few microseconds.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from gcs.jit import entry, kernel
from gcs.planning import batch, search
from gcs.planning.axis import AxisManeuver, to_rest
from gcs.planning.maneuver import from_kernel
from gcs.planning.search import MAX_JERK_REDUCTIONS
from gcs.planning.limits import VehicleLimits, Volume
from gcs.planning.status import STATUS_BY_CODE, PlanStatus

CRITERIA = ("middle", "min_time_to_rest")  # in the order of search.MIDDLE, search.MIN_TIME


@dataclass(frozen=True)
class AxisBounds:
    """Per-axis acceleration bounds [m/s^2] for one effort split."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]


def axis_bounds(c_x: float, c_z: float, limits: VehicleLimits) -> AxisBounds:
    """Per-axis acceleration bounds from the effort split (eqs. 28-31, plus the tilt cap; the search's
    own formula, :func:`gcs.planning.search.z_bounds`)."""
    lim = limits.as_array
    z_lo, z_hi, L = search.z_bounds(float(c_z), lim[0], lim[1], lim[2], lim[3])
    c_x = float(c_x)
    c_y = math.sqrt(max(1.0 - c_x * c_x, 0.0))
    return AxisBounds((-c_x * L, -c_y * L, z_lo), (c_x * L, c_y * L, z_hi))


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
        return self.status is _OK_STATUS

    @property
    def flyable_over_rate(self) -> bool:
        """Intercepts, but only above the body-rate limit (axes present): for throws already under way."""
        return self.status is _RATE_STATUS and self.axes is not None

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a, j), each (..., 3), at time(s) t [s] after planning."""
        if self.axes is None:
            raise ValueError(f"no plan: {self.reason}")
        if type(t) is float or type(t) is int:  # the controller's path: no numpy until the end
            tf = float(t)
            x, y, z = (ax.sample(tf) for ax in self.axes)
            return (np.array((x[0], y[0], z[0])), np.array((x[1], y[1], z[1])), np.array((x[2], y[2], z[2])),
                    np.array((x[3], y[3], z[3])))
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


_PLAN_DEFAULTS = {f.name: f.default for f in dataclasses.fields(InterceptionPlan)
                  if f.default is not dataclasses.MISSING}
_OK_STATUS = PlanStatus.OK  # enum member look-ups cost about 0.5 us each (Python 3.11): once, here
_RATE_STATUS = PlanStatus.BODY_RATES


def _plan(status: PlanStatus, reason: str, target: tuple[float, float, float], t_hat: float | None,
          **fields: Any) -> InterceptionPlan:
    """InterceptionPlan without its generated __init__ (which sets 16 frozen fields one by one, a few
    microseconds per plan): the same fields, filled in one go. For the planner's own results only,
    whose fields are already of the right types."""
    p = object.__new__(InterceptionPlan)
    d = p.__dict__
    d.update(_PLAN_DEFAULTS)
    d.update(fields, status=status, reason=reason, target=target, t_hat=t_hat)
    return p


def _float_triple(v: Any) -> bool:
    """A tuple of three Python floats (taken as it is: the loop's answer to a frame passes these)."""
    return type(v) is tuple and len(v) == 3 and type(v[0]) is float and type(v[1]) is float and type(v[2]) is float


def _float_rows(R: Any) -> bool:
    return type(R) is tuple and len(R) == 3 and _float_triple(R[0]) and _float_triple(R[1]) and _float_triple(R[2])


def thrust_and_rates(acc: np.ndarray, jerk: np.ndarray, R: Any, g: float,
                     attitude_gain: float = 0.0) -> tuple[float, np.ndarray]:
    """Eqs. (5)-(8) for one instant: planned acceleration and jerk [arena] to thrust and FLU rates.

    On Python floats (every tick calls this; numpy on 3-vectors costs a hundred microseconds here).
    """
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R if _float_rows(R) else np.asarray(R, dtype=float).tolist()
    ax, ay, az = acc if _float_triple(acc) else np.asarray(acc, dtype=float).tolist()
    jx, jy, jz = jerk if _float_triple(jerk) else np.asarray(jerk, dtype=float).tolist()
    fz = az + g
    a = math.sqrt(ax * ax + ay * ay + fz * fz)
    bx, by, bz = ax / a, ay / a, fz / a  # the planned thrust axis f / |f|
    d = bx * jx + by * jy + bz * jz
    dx, dy, dz = (jx - bx * d) / a, (jy - by * d) / a, (jz - bz * d) / a  # its rate of change
    # body = R^T (f/|f|)' = (omega_y, -omega_x, 0) in FLU
    w_x = -(r01 * dx + r11 * dy + r21 * dz)
    w_y = r00 * dx + r10 * dy + r20 * dz
    if attitude_gain > 0.0:
        # the rotation axis taking the measured thrust axis R e_z to the planned one, in the body frame
        ex, ey, ez = r12 * bz - r22 * by, r22 * bx - r02 * bz, r02 * by - r12 * bx
        w_x += attitude_gain * (r00 * ex + r10 * ey + r20 * ez)
        w_y += attitude_gain * (r01 * ex + r11 * ey + r21 * ez)
    return a, np.array((w_x, w_y, 0.0))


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

_CRITERION_CODE = {c: i for i, c in enumerate(CRITERIA)}


@functools.lru_cache(maxsize=64)
def criterion_text(criterion: str, cz_margin: float) -> str:
    """How a plan's split was chosen, in words (its ``criterion``)."""
    return f"c_z: lowest feasible + {cz_margin:.0%} margin; c_x: {criterion}"
_NO_VOLUME = np.zeros(7)
_NO_HINT = np.ones(3)  # plan_search: no jerk scales from a previous plan (never written)


def _state_target(p0: Any, v0: Any, a0: Any, target: Any) -> tuple[np.ndarray, np.ndarray] | None:
    """(st, target) as the kernels take them (9 and 3 contiguous float64), or None where a shape is
    wrong (the caller then names the argument). Finite values are checked by the kernels."""
    try:
        st = np.concatenate((p0, v0, a0), dtype=np.float64)
        tg = np.array(target, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if st.shape != (9,) or tg.shape != (3,) or not len(p0) == len(v0) == 3:
        return None
    return st, tg


def _kernel_args(p0: Any, v0: Any, a0: Any, target: Any, t_hat: Any, limits: Any, volume: Any,
                 criterion: str) -> tuple[np.ndarray, np.ndarray, float, np.ndarray, np.ndarray]:
    """(st, target, t_hat, limits vector, volume vector) for the search kernels; bad input raises
    ValueError naming the argument (values are checked by the kernel, see :func:`_bad_input`)."""
    args = _state_target(p0, v0, a0, target)
    if (args is None or not isinstance(limits, VehicleLimits) or criterion not in _CRITERION_CODE
            or not (volume is None or isinstance(volume, Volume))):
        _check_common(p0, v0, a0, target, limits, volume, criterion)
        raise AssertionError("the validators accept what the fast path refused")  # pragma: no cover
    try:
        t = float(t_hat)
    except (TypeError, ValueError):
        raise ValueError(f"t_hat must be finite and >= 0 s, got {t_hat!r}") from None
    return args[0], args[1], t, limits.as_array, _NO_VOLUME if volume is None else volume.as_array


def _bad_input(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, limits: Any, volume: Any,
               criterion: str) -> None:
    """Raise the ValueError naming what the kernel found non-finite (status BAD_INPUT)."""
    _check_common(p0, v0, a0, target, limits, volume, criterion)
    raise ValueError(f"t_hat must be finite and >= 0 s, got {t_hat!r}")


def _jerk_hint(h: Any) -> np.ndarray:
    a = np.array(h, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a <= 0.0) or np.any(a > 1.0):
        raise ValueError(f"jerk_hint must be 3 jerk scales in (0, 1], got {h!r}")
    return a


def plan_interception(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, limits: VehicleLimits,
                      volume: Volume | None = None, criterion: str = "middle",
                      jerk_hint: tuple[float, float, float] | None = None) -> InterceptionPlan:
    """Plan through ``target`` [m] at ``t_hat`` [s from now], then to rest as early as possible.

    p0, v0, a0: current position [m], velocity [m/s], acceleration [m/s^2]
    (arena frame, z up). ``jerk_hint``: the jerk scales of the plan flown before this one (its
    ``jerk_scales``): where the search's own reductions find nothing within the rate limit, those
    bounds are tried before the costlier trial search (a replan of the same maneuver then finds
    the same kind of plan). Failure is a status with a reason, never an exception;
    bad input raises ValueError naming the argument. The search (split, body rates
    and jerk bounds) is :func:`gcs.planning.search.plan_search`.
    """
    st, tg, t, lim, vol = _kernel_args(p0, v0, a0, target, t_hat, limits, volume, criterion)
    hint = _NO_HINT if jerk_hint is None else _jerk_hint(jerk_hint)
    o = search.plan_search(st, tg, t, lim, vol, _CRITERION_CODE[criterion], hint).tolist()
    if o[search.O_STATUS] == search.BAD_INPUT:
        _bad_input(p0, v0, a0, target, t_hat, limits, volume, criterion)
    return _plan_from(o, st, t, limits, criterion_text(criterion, limits.cz_margin))


def _plan_from(o: list, st: np.ndarray, t_hat: float, limits: VehicleLimits, criterion: str, ok_reason: str = "ok",
               where: str = "every feasible split") -> InterceptionPlan:
    """InterceptionPlan from the output vector (as a list) of the search kernels (layout search.O_*)."""
    S = search
    code = int(o[S.O_STATUS])
    status = STATUS_BY_CODE[code]
    aim = (o[S.O_AIM], o[S.O_AIM + 1], o[S.O_AIM + 2])
    scales = (o[S.O_SCALE], o[S.O_SCALE + 1], o[S.O_SCALE + 2])
    common = dict(jerk_scale=min(scales), jerk_scales=scales, g=limits.g, n_candidates=int(o[S.O_EVALS]))
    if code == S.Z_UNREACHABLE:
        return _plan(status, f"{status.value}: z target {aim[2]:.3f} m vs reach [{o[S.O_ZLO]:.3f}, "
                             f"{o[S.O_ZHI]:.3f}] m", aim, t_hat, **common)
    cz_min = o[S.O_CZMIN]
    if code == S.XY_UNREACHABLE:
        return _plan(status, f"{status.value}: no split of {o[S.O_L]:.2f} m/s^2 lateral thrust reaches "
                             f"({aim[0]:.3f}, {aim[1]:.3f}) m (c_z={cz_min:.3f})", aim, t_hat, c_z=cz_min, **common)
    if code in (S.Z_LEAVES_VOLUME, S.XY_LEAVES_VOLUME):
        return _plan(status, f"{status.value}: {where} leaves the volume", aim, t_hat, c_z=cz_min, **common)
    axes = []
    for k in range(3):
        r = o[S.O_AXES + S.AXIS_LEN * k:S.O_AXES + S.AXIS_LEN * (k + 1)]
        r[0] = int(r[0])
        axes.append(from_kernel(tuple(r)))
    rate = o[S.O_RATE]
    if code == S.OK:
        reason = ok_reason
    else:
        reason = (f"body rate {rate:.2f} rad/s > {limits.omega_max:.2f} up to t_hat with the jerk bounds lowered "
                  f"to x({scales[0]:.3f}, {scales[1]:.3f}, {scales[2]:.3f}), no split fits")
    bounds = AxisBounds((o[S.O_LO], o[S.O_LO + 1], o[S.O_LO + 2]), (o[S.O_HI], o[S.O_HI + 1], o[S.O_HI + 2]))
    return _plan(status, reason, aim, t_hat, c_x=o[S.O_CX], c_z=o[S.O_CZ], criterion=criterion,
                 axes=(axes[0], axes[1], axes[2]), time_to_rest=max(axes[0].duration, axes[1].duration,
                                                                     axes[2].duration),
                 max_body_rate=rate, bounds=bounds, max_body_rate_tail=o[S.O_TAIL], **common)


def plan_with_bounds(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, bounds: AxisBounds,
                     limits: VehicleLimits, volume: Volume | None = None,
                     hold_rate: bool = True, criterion: str = "fixed split (best effort)"
                     ) -> tuple[InterceptionPlan, float]:
    """Best effort at a fixed split: each axis aims at the point of its reach nearest the target.

    For a throw already under way whose target drifted just out of reach: with the split kept
    fixed, every axis is feasible by construction (the aim is clamped into its reachable
    interval), and where the body rate binds up to t_hat the jerk bounds of the axes that cause
    the peak are lowered, the aim following the reach (:func:`gcs.planning.search.fixed_split_search`).
    Returns the plan (``target`` is the aim) and how far [m] the aim moved from the target. The
    plan's status is OK only if it stays in the volume and within the rate limit.
    ``hold_rate=False`` keeps the full jerk bounds: the aim nearest the target, and a plan over the
    rate limit has the body-rate status (``flyable_over_rate``). ``criterion`` names the use in
    the plan (best effort; the controller's kept split).
    """
    st, tg, t, lim, vol = _kernel_args(p0, v0, a0, target, t_hat, limits, volume, "middle")
    if not isinstance(bounds, AxisBounds):
        raise ValueError("bounds must be an AxisBounds")
    lo = np.array(bounds.lo, dtype=np.float64)
    hi = np.array(bounds.hi, dtype=np.float64)
    o = search.fixed_split_search(st, tg, t, lim, vol, lo, hi,
                                  search.MAX_JERK_REDUCTIONS if hold_rate else 0).tolist()
    if o[search.O_STATUS] == search.BAD_INPUT:
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < 0.0) and np.all(hi > 0.0)):
            raise ValueError(f"bounds need finite lo < 0 < hi, got {bounds!r}")
        _bad_input(p0, v0, a0, target, t_hat, limits, volume, "middle")
    shift = math.dist(o[search.O_AIM:search.O_AIM + 3], tg.tolist())
    return _plan_from(o, st, t, limits, criterion, f"fixed split, aim moved {100 * shift:.1f} cm "
                      "into reach", "the fixed split"), shift


def plan_nearest(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, limits: VehicleLimits,
                 volume: Volume | None = None) -> tuple[InterceptionPlan, float]:
    """Best effort over the splits: of :func:`plan_with_bounds` at candidate splits, the plan within
    the volume and the rate limit whose aim is nearest the target
    (:func:`gcs.planning.search.nearest_split_search`: a heuristic set of splits, not the nearest
    point of the joint reach). Returns the plan and how far [m] its aim is from the target (inf with a
    status that is not OK when no candidate split fits)."""
    st, tg, t, lim, vol = _kernel_args(p0, v0, a0, target, t_hat, limits, volume, "middle")
    o = search.nearest_split_search(st, tg, t, lim, vol, search.MAX_JERK_REDUCTIONS).tolist()
    if o[search.O_STATUS] == search.BAD_INPUT:
        _bad_input(p0, v0, a0, target, t_hat, limits, volume, "middle")
    if o[search.O_STATUS] != search.OK:
        return _plan(PlanStatus.XY_UNREACHABLE, f"{PlanStatus.XY_UNREACHABLE.value}: no candidate split reaches "
                     "near the target within the volume and the rate limit", tuple(tg.tolist()), t, g=limits.g), math.inf
    shift = math.dist(o[search.O_AIM:search.O_AIM + 3], tg.tolist())
    return _plan_from(o, st, t, limits, "the nearest split (best effort)",
                      f"nearest split, aim moved {100 * shift:.1f} cm into reach", "the candidate splits"), shift


def plan_continued(p0: Any, v0: Any, a0: Any, target: Any, t_hat: float, bounds: AxisBounds,
                   jerk_scales: tuple[float, float, float], limits: VehicleLimits,
                   volume: Volume | None = None) -> tuple[InterceptionPlan, float]:
    """The maneuver being flown, planned again from a state along it: the same split and the same
    per-axis jerk bounds (``jerk_scales`` of ``limits.j_max``), no search.

    Each axis's plan through its point at ``t_hat`` and then to rest soonest is time-optimal for its
    bounds, so from any state along it the same bounds give its own remainder (the principle of
    optimality): the same target, the same body rates, to machine precision (tested). A fresh search
    from that state may pick another split and other jerk bounds, a new maneuver. Returns the plan
    (OK only within the volume and the rate limit; ``jerk_scales`` as given) and how far [m] its aim
    lies from ``target`` (0 while the target is inside the kept bounds' reach)."""
    scales = tuple(float(x) for x in jerk_scales)
    if len(scales) != 3 or not all(0.0 < x <= 1.0 for x in scales):
        raise ValueError(f"jerk_scales must be three factors in (0, 1], got {jerk_scales!r}")
    kept = dataclasses.replace(limits, j_max=tuple(j * x for j, x in zip(limits.j_max, scales)))
    plan, shift = plan_with_bounds(p0, v0, a0, target, t_hat, bounds, kept, volume, hold_rate=False,
                                   criterion="the maneuver continued")
    return dataclasses.replace(plan, jerk_scales=scales, jerk_scale=min(scales)), shift


def reach_screen(p0: Any, v0: Any, a0: Any, dt_s: np.ndarray, targets: np.ndarray,
                 limits: VehicleLimits) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised necessary check for many (dt, target) pairs: (reachable mask, normalised margin).

    Each axis alone at the accelerations no effort split can exceed (lateral sqrt(a_max^2 - g^2),
    vertical a_min - g .. a_max - g) and full jerk: a target outside that box is out of reach for
    any split. The margin is the smallest per-axis distance to the box's faces over its width.
    One compiled loop (:func:`gcs.planning.batch.reach_screen_batch`) for all candidates.
    """
    st = np.concatenate([np.asarray(x, dtype=float).reshape(3) for x in (p0, v0, a0)])
    dt = np.ascontiguousarray(np.asarray(dt_s, dtype=float).ravel())
    tg = np.ascontiguousarray(np.asarray(targets, dtype=float).reshape(-1, 3))
    if tg.shape[0] != dt.shape[0]:
        raise ValueError(f"reach_screen: {dt.shape[0]} times and {tg.shape[0]} targets")
    # the arrays' own .all(): np.all costs twice as much, on every scan's screen
    if not (np.isfinite(st).all() and np.isfinite(dt).all() and np.isfinite(tg).all() and (dt >= 0.0).all()):
        raise ValueError("reach_screen: finite state and targets, times >= 0 s")
    return batch.reach_screen_batch(st, dt, tg, *limits.reach_box)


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
    return search.split_feasible_batch(st, t, tg, limits.as_array)


def _rate_step(omega_max: float, omega: float) -> float:
    """Factor for the jerk bounds after a to-rest plan whose largest body rate was omega [rad/s].

    Proportional: the rate scales about like the jerk; a step of at least 10% and at
    most 70% per replan.
    """
    return max(0.3, min(0.9, 0.95 * omega_max / omega))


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


@kernel
def _ramp(q: float, v: float, a: float, j: float, t: float) -> tuple[float, float, float]:
    """(q, v, a) after t [s] at constant jerk j."""
    # t ** 3.0, not t ** 3: compiled, an integer power is multiplied out and rounds otherwise than
    # the pow() that Python calls for either (the stop check and the controller keep the same bits)
    return q + v * t + a * t * t / 2.0 + j * t ** 3.0 / 6.0, v + a * t + j * t * t / 2.0, a + j * t


@entry
def stop_displacement(v0: float, a0: float, lo: float, hi: float, J: float) -> float:
    """Displacement [m] of one axis's quickest stop from velocity v0 [m/s] and acceleration a0 [m/s^2]
    to v = a = 0 (position free), with acceleration bounds lo < 0 < hi and jerk bound J.

    An acceleration outside the bounds is first brought back with full jerk, as in to_rest (DESIGN
    section 3). Then, mirrored so that the velocity left by ramping the acceleration straight to zero,
    v + a |a| / 2J, is positive: full jerk down to the peak -sqrt(J v + a^2 / 2) (or to ``lo``,
    held as long as it takes), and full jerk back to zero, where v reaches zero too. No to_rest
    maneuver comes to rest sooner (tested against to_rest's durations over a grid of rest positions).
    Compiled: the stop check's kernel (gcs.planning.finish.stop_verdict) calls it too."""
    q, v, a = 0.0, v0, a0
    if a > hi:
        q, v, a = _ramp(q, v, a, -J, (a - hi) / J)
        a = hi
    elif a < lo:
        q, v, a = _ramp(q, v, a, J, (lo - a) / J)
        a = lo
    sign = 1.0
    if v + a * abs(a) / (2.0 * J) < 0.0:  # mirror: always brake towards negative acceleration
        sign, v, a, lo, hi = -1.0, -v, -a, -hi, -lo
    peak = -math.sqrt(max(J * v + a * a / 2.0, 0.0))
    hold = 0.0
    if peak < lo:
        peak = lo
        hold = max((-v - a * a / (2.0 * J) + lo * lo / J) / lo, 0.0)
    q1, v1, _ = _ramp(0.0, v, a, -J, max(a - peak, 0.0) / J)
    q2, v2, _ = _ramp(q1, v1, peak, 0.0, hold)
    q3, _, _ = _ramp(q2, v2, peak, J, -peak / J)
    return q + sign * q3


def stopping_point(p0: Any, v0: Any, a0: Any, limits: VehicleLimits) -> np.ndarray:
    """Where the vehicle comes to rest soonest from (p0 [m], v0 [m/s], a0 [m/s^2]): per axis,
    :func:`stop_displacement` with plan_to_rest's effort split for a stop (c_z mid-range, the lateral
    budget shared equally). The goal of "coming to rest" after an interception: braking where the
    vehicle is, instead of flying to the rest point of a plan made for the throw (a best effort's
    slow axis may rest metres away)."""
    p0, v0, a0, _ = _check_common(p0, v0, a0, p0, limits, None, "middle")
    lo_cz = limits.g / limits.a_max
    bounds = axis_bounds(math.sqrt(0.5), lo_cz + CZ_REST * (1.0 - lo_cz), limits)
    return np.array([p0[k] + stop_displacement(float(v0[k]), float(a0[k]), bounds.lo[k], bounds.hi[k],
                                               float(limits.j_max[k])) for k in range(3)])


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
    L = axis_bounds(1.0, cz, limits).hi[0]
    stop = v0[:2] * np.abs(v0[:2]) / (2.0 * max(L, 1e-9))
    d = np.abs(target[:2] - p0[:2] - stop) + 1e-3
    theta = min(max(math.atan2(d[1], d[0]), 0.05), math.pi / 2 - 0.05)
    bounds = axis_bounds(math.cos(theta), cz, limits)
    axes = tuple(to_rest(p0[k], v0[k], a0[k], target[k], bounds.lo[k], bounds.hi[k], limits.j_max[k])
                 for k in range(3))
    bad = [k for k in range(3) if not _in_volume(axes[k], k, volume)]
    if bad:
        reason = PlanStatus.Z_LEAVES_VOLUME if bad == [2] else PlanStatus.XY_LEAVES_VOLUME
        return InterceptionPlan(reason, f"{reason.value} on the way to rest", tgt, None, jerk_scale=jerk_scale,
                                g=limits.g)
    return InterceptionPlan(PlanStatus.OK, "ok", tgt, None, c_x=math.cos(theta), c_z=cz,
                            criterion="split by remaining displacement; c_z mid-range", axes=axes,  # type: ignore
                            time_to_rest=max(ax.duration for ax in axes), max_body_rate=max_body_rate(axes, limits.g),
                            jerk_scale=jerk_scale, bounds=bounds, g=limits.g)
