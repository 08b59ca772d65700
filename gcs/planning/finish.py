"""What follows and what ends an interception: the stop after t_hat, and arrival at rest before it.

Two finishes of an interception plan (paper Section IV-C and V-A plan *through* the point at
``t_hat``, then to rest; the part after ``t_hat`` is planned without the body-rate limit and is
never flown: the controller plans to rest afresh there):

* :func:`stop_after_interception`: the stop the controller actually flies after ``t_hat``
  (RECOVER: ``Controller._stop_intercept`` sets the rest point to the vehicle's quickest stop,
  :func:`gcs.planning.spatial.stopping_point` clipped into the planning volume
  (``Controller._quickest_rest``), and ``Controller._go_to`` flies ``plan_to_rest`` to it with no
  volume (``use_volume=False``), the body-rate limit held by plan_to_rest's jerk loop), planned
  from the interception plan's own state at ``t_hat`` and checked against the volume at its
  extremal points (:meth:`gcs.planning.maneuver.AxisManeuver.extrema`, the planner's check).
  :func:`plan_interception_with_stop` refuses an interception plan whose stop leaves the volume.
* :func:`plan_arrival`: instead of passing through the point at speed, arrive there *at rest*
  ``lead_s`` before ``t_hat`` and wait (forgives timing and along-track errors): the product's
  plan_to_rest, accepted only if it ends in time; the result is an ``InterceptionPlan`` flown like
  any other (``t_hat`` set, so the interception lifecycle still ends at ``t_hat``).
  :func:`plan_arrival_along` arrives at the point at ``t_hat`` moving at a small velocity along a
  direction: a to-rest plan in the frame moving at that velocity (no velocity bound, so the frame
  change is exact; acceleration and jerk, hence thrust and body rates, are the same in both frames).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.jit import entry
from gcs.planning.axis import _to_rest_kernel
from gcs.planning.limits import VehicleLimits, Volume
from gcs.planning.maneuver import N_ARCS, AxisManeuver, arc_extrema, sample_arcs
from gcs.planning.search import MAX_JERK_REDUCTIONS, max_rate, z_bounds
from gcs.planning.spatial import (CZ_REST, InterceptionPlan, PlanStatus, plan_interception, plan_to_rest,
                                  stop_displacement, stopping_point)

__all__ = ["StopCheck", "stop_after_interception", "stop_verdict", "simulate_stop", "plan_interception_with_stop",
           "plan_arrival", "plan_arrival_along", "AlongPlan", "overshoot"]


def overshoot(axes: Any, volume: Volume) -> tuple[float, int]:
    """(largest distance [m] past a face of ``volume``, axis index or -1) over three maneuvers,
    from their extremal points (per-axis, so the distance is the L-infinity one; 0 when inside)."""
    worst, k_worst = 0.0, -1
    for k, ax in enumerate(axes):
        lo, hi = ax.extrema()
        out = max(volume.lo[k] - lo, hi - volume.hi[k])
        if out > worst:
            worst, k_worst = out, k
    return worst, k_worst


# --------------------------------------------------------------------------- Task A: the stop


@dataclass(frozen=True)
class StopCheck:
    """The stop the controller flies after ``t_hat`` of an interception plan, checked.

    ``inside``: the stop's extremal points are all in the volume (and the stop could be planned
    within the body-rate limit); ``overshoot_m``: its largest distance past a face [m] (per axis,
    0 if inside; nan if no stop could be planned); ``stop_point_m``: the rest point it flies to (the
    quickest stop, clipped into the volume like the controller's); ``duration_s``: its duration
    from ``t_hat`` [s]; ``max_body_rate``: its peak roll/pitch rate [rad/s]; ``axis``: the axis
    of the overshoot (0, 1, 2; -1 if none); ``stop_plan``: the stop itself (times from ``t_hat``).
    """

    inside: bool
    overshoot_m: float
    stop_point_m: tuple[float, float, float]
    duration_s: float
    reason: str
    max_body_rate: float = float("nan")
    axis: int = -1
    stop_plan: InterceptionPlan | None = dataclasses.field(default=None, compare=False, repr=False)


def stop_after_interception(plan: InterceptionPlan, limits: VehicleLimits, volume: Volume | None) -> StopCheck:
    """The rate-limited quickest stop from ``plan``'s state at ``t_hat``, checked against ``volume``.

    As RECOVER flies it: goal = ``stopping_point`` of the state (position, velocity, acceleration
    of the plan at ``t_hat``) clipped into ``volume``; ``plan_to_rest`` to it with no volume (its
    jerk loop holds ``limits.omega_max``); extremal points of the three axes against ``volume``.
    ``volume=None`` checks nothing (inside). A plan with no axes or no ``t_hat`` is a ValueError.
    """
    if plan.axes is None or plan.t_hat is None:
        raise ValueError(f"stop_after_interception needs an interception plan with axes, got: {plan.reason}")
    p, v, a, _ = plan.sample(float(plan.t_hat))
    goal = stopping_point(p, v, a, limits)
    if volume is not None:
        goal = np.clip(goal, volume.lo, volume.hi)
    sp = (float(goal[0]), float(goal[1]), float(goal[2]))
    stop = plan_to_rest(p, v, a, goal, limits, None)
    if not stop.ok:
        return StopCheck(False, float("nan"), sp, float("inf"), f"no stop after interception: {stop.reason}",
                         stop.max_body_rate, -1, stop)
    if volume is None:
        return StopCheck(True, 0.0, sp, stop.time_to_rest, "no volume to check", stop.max_body_rate, -1, stop)
    out, k = overshoot(stop.axes, volume)
    if out > 0.0:
        return StopCheck(False, out, sp, stop.time_to_rest,
                         f"stop after interception leaves the volume by {out:.3f} m ({'xyz'[k]})",
                         stop.max_body_rate, k, stop)
    return StopCheck(True, 0.0, sp, stop.time_to_rest, "stop after interception stays in the volume",
                     stop.max_body_rate, -1, stop)


def stop_verdict(plan: InterceptionPlan, limits: VehicleLimits, volume: Volume | None) -> StopCheck:
    """:func:`stop_after_interception`'s verdict, compiled (:func:`_stop_kernel`): the same
    arithmetic, the same fields, without the stop plan itself (``stop_plan`` None). What the
    detection scan and the chain planner check on every candidate (the check in Python cost six times
    the interception plan it checks); tests/test_plan_finish.py compares the two on random plans."""
    if volume is None or plan.axes is None or plan.t_hat is None:
        chk = stop_after_interception(plan, limits, volume)
        return dataclasses.replace(chk, stop_plan=None)
    arcs = np.array([ax.kernel_tuple for ax in plan.axes], dtype=float)
    code, out, k, gx, gy, gz, duration, rate = _stop_kernel(arcs, float(plan.t_hat), limits.as_array,
                                                             volume.as_array, MAX_JERK_REDUCTIONS, CZ_REST)
    sp = (gx, gy, gz)
    if code == _STOP_BAD:  # not seen: a valid plan's state and limits always make a stop
        raise ValueError(f"stop_verdict: to_rest refused the stop from the plan's state at t_hat (limits {limits})")
    if code == _STOP_RATE:
        return StopCheck(False, float("nan"), sp, float("inf"), f"no stop after interception: body rate {rate:.2f} "
                         f"rad/s > {limits.omega_max:.2f} after {MAX_JERK_REDUCTIONS} jerk reductions", rate, -1)
    if code == _STOP_OUT:
        return StopCheck(False, out, sp, duration,
                         f"stop after interception leaves the volume by {out:.3f} m ({'xyz'[int(k)]})", rate, int(k))
    assert code == _STOP_INSIDE, code
    return StopCheck(True, 0.0, sp, duration, "stop after interception stays in the volume", rate, -1)


_STOP_INSIDE, _STOP_OUT, _STOP_RATE, _STOP_BAD = 0, 1, 2, 3  # _stop_kernel's codes


@entry
def _stop_kernel(arcs: np.ndarray, t_hat: float, lim: np.ndarray, vol: np.ndarray, max_reductions: int,
                 cz_rest: float) -> tuple[int, float, int, float, float, float, float, float]:
    """The quickest rate-limited stop from the state of three axis maneuvers ``arcs`` (3, 16: their
    kernel tuples) at ``t_hat`` [s], checked against the volume ``vol`` (Volume.as_array), as
    :func:`stop_after_interception` makes it in Python: the goal ``stopping_point`` clipped into the
    volume, ``plan_to_rest`` to it without a volume (the split by the remaining displacement, c_z at
    ``cz_rest`` of its range, the jerk bounds lowered until the body rate is within ``lim``'s
    omega_max, at most ``max_reductions`` times), then the stop's extremal points per axis.
    (code, overshoot [m], axis, goal x, y, z [m], duration [s], peak body rate [rad/s]); code 0
    inside, 1 out of the volume (by overshoot, along axis), 2 no stop within the rate limit, 3 an axis
    that to_rest refused as bad input (where the Python check raises)."""
    a_min, a_max, g, tan_tilt, omega_max = lim[0], lim[1], lim[2], lim[3], lim[4]
    p = np.empty(3)
    v = np.empty(3)
    a = np.empty(3)
    for k in range(3):  # the state at t_hat
        p[k], v[k], a[k], _ = sample_arcs(arcs[k], t_hat)
    lo_cz = g / a_max
    cz = lo_cz + cz_rest * (1.0 - lo_cz)
    z_lo, z_hi, L = z_bounds(cz, a_min, a_max, g, tan_tilt)
    c = math.sqrt(0.5)
    c_y = math.sqrt(max(1.0 - c * c, 0.0))
    lo = (-c * L, -c_y * L, z_lo)
    hi = (c * L, c_y * L, z_hi)
    goal = np.empty(3)
    for k in range(3):  # stopping_point, clipped into the volume
        gk = p[k] + stop_displacement(v[k], a[k], lo[k], hi[k], lim[5 + k])
        goal[k] = min(max(gk, vol[1 + k]), vol[4 + k])
    n_out = np.zeros(3, dtype=np.int64)
    jerks = np.zeros((3, N_ARCS))
    ends = np.zeros((3, N_ARCS))
    a0s = np.empty(3)
    rs = np.zeros((3, 16))
    scale = 1.0
    rate = 0.0
    for _ in range(max_reductions + 1):  # plan_to_rest with no volume
        J = (scale * lim[5], scale * lim[6], math.sqrt(scale) * lim[7]) if scale != 1.0 else (lim[5], lim[6], lim[7])
        s0 = v[0] * abs(v[0]) / (2.0 * max(L, 1e-9))
        s1 = v[1] * abs(v[1]) / (2.0 * max(L, 1e-9))
        d0 = abs(goal[0] - p[0] - s0) + 1e-3
        d1 = abs(goal[1] - p[1] - s1) + 1e-3
        theta = min(max(math.atan2(d1, d0), 0.05), math.pi / 2 - 0.05)
        cx = math.cos(theta)
        cy = math.sqrt(max(1.0 - cx * cx, 0.0))
        blo = (-cx * L, -cy * L, z_lo)
        bhi = (cx * L, cy * L, z_hi)
        duration = 0.0
        for k in range(3):
            r = _to_rest_kernel(p[k], v[k], a[k], goal[k], blo[k], bhi[k], J[k])
            nk = int(r[0])
            if nk < 0:
                return 3, math.nan, k, goal[0], goal[1], goal[2], math.inf, math.nan
            n_out[k] = nk
            a0s[k] = r[3]
            row = (float(r[0]), r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11], r[12],
                   r[13], r[14], r[15])  # a tuple of one type: indexed in the loop below
            for i in range(16):
                rs[k, i] = row[i]
            for i in range(N_ARCS):
                jerks[k, i] = rs[k, 4 + i]
                ends[k, i] = rs[k, 4 + N_ARCS + i]
            if nk > 0:
                duration = max(duration, ends[k, nk - 1])
        rate = max_rate(a0s, n_out, jerks, ends, g, 0.0, duration)[0]
        if rate <= omega_max:
            worst, k_worst = 0.0, -1
            for k in range(3):  # AxisManeuver.extrema against the volume (overshoot)
                qlo, qhi = arc_extrema(rs[k])
                out = max(vol[1 + k] - qlo, qhi - vol[4 + k])
                if out > worst:
                    worst, k_worst = out, k
            if worst > 0.0:
                return 1, worst, k_worst, goal[0], goal[1], goal[2], duration, rate
            return 0, 0.0, -1, goal[0], goal[1], goal[2], duration, rate
        scale *= max(0.3, min(0.9, 0.95 * omega_max / rate))  # spatial._rate_step
    return 2, math.nan, -1, goal[0], goal[1], goal[2], math.inf, rate


RECOVER_END_SPEED = 0.3  # m/s: Controller._recover hands over to HOVER below this speed


def simulate_stop(plan: InterceptionPlan, limits: VehicleLimits, volume: Volume, tick_s: float = 0.005,
                  max_s: float = 5.0, samples_per_tick: int = 8) -> StopCheck:
    """The stop after ``t_hat`` as the controller flies it tick by tick, with perfect tracking: an
    offline oracle for :func:`stop_after_interception` (milliseconds per call, not for a tick).

    From the plan's state at ``t_hat``, with the goal fixed once (the clipped quickest stop, as
    ``_stop_intercept`` sets it), every ``tick_s`` a new ``plan_to_rest`` from the previous plan's
    state (``_go_to``; position and velocity as reached, acceleration the reference's), until the
    speed is below ``RECOVER_END_SPEED`` (RECOVER hands over to HOVER) or ``max_s``. The overshoot
    is from positions sampled ``samples_per_tick`` times a tick (so it can miss a hair of it);
    ``duration_s`` the time flown, ``max_body_rate`` the largest of the plans' peaks, ``stop_plan``
    the first plan (the one :func:`stop_after_interception` checks). The controller's replans are
    not time-consistent (the split follows the remaining displacement, the jerk scale is chosen
    afresh), so this can differ from the first plan's extremal points.
    """
    first = stop_after_interception(plan, limits, volume)
    if first.stop_plan is None or not first.stop_plan.ok:
        return first
    goal = np.asarray(first.stop_point_m)
    lo, hi = np.asarray(volume.lo), np.asarray(volume.hi)
    cur, worst, k_worst, rate, t = first.stop_plan, 0.0, -1, first.max_body_rate, 0.0
    ts = np.linspace(0.0, tick_s, samples_per_tick + 1)
    while t < max_s:
        p = cur.sample(ts)[0]
        out = np.maximum(lo - p, p - hi).max(axis=0)
        k = int(np.argmax(out))
        if out[k] > worst:
            worst, k_worst = float(out[k]), k
        P, V, A, _ = cur.sample(float(tick_s))
        t += tick_s
        if float(np.linalg.norm(V)) < RECOVER_END_SPEED:
            break
        cur = plan_to_rest(P, V, A, goal, limits, None)
        if not cur.ok:
            return StopCheck(False, float("nan"), first.stop_point_m, t, f"replanned stop failed: {cur.reason}",
                             cur.max_body_rate, -1, first.stop_plan)
        rate = max(rate, cur.max_body_rate)
    if worst > 0.0:
        return StopCheck(False, worst, first.stop_point_m, t, f"stop after interception, replanned every "
                         f"{tick_s * 1e3:.0f} ms, leaves the volume by {worst:.3f} m ({'xyz'[k_worst]})", rate,
                         k_worst, first.stop_plan)
    return StopCheck(True, 0.0, first.stop_point_m, t, f"stop after interception, replanned every "
                     f"{tick_s * 1e3:.0f} ms, stays in the volume", rate, -1, first.stop_plan)


def plan_interception_with_stop(p0: Any, v0: Any, a0: Any, target: Any, dt: float, limits: VehicleLimits,
                                volume: Volume | None = None, criterion: str = "middle") -> InterceptionPlan:
    """:func:`gcs.planning.spatial.plan_interception`, and an OK plan whose stop after ``t_hat``
    (:func:`stop_after_interception`) leaves ``volume`` is returned not OK: status
    ``Z_LEAVES_VOLUME`` (the overshoot is in z) or ``XY_LEAVES_VOLUME``, reason
    ``"<status>: stop after interception leaves the volume by X m"``, axes dropped like every
    out-of-volume refusal's. A stop that cannot be planned within the rate limit (not seen) is
    ``BODY_RATES`` with no axes (so it is not ``flyable_over_rate``)."""
    plan = plan_interception(p0, v0, a0, target, dt, limits, volume, criterion)
    if not plan.ok or volume is None:
        return plan
    chk = stop_verdict(plan, limits, volume)
    if chk.inside:
        return plan
    if math.isnan(chk.overshoot_m):
        status = PlanStatus.BODY_RATES
        reason = f"{status.value}: {chk.reason}"
    else:
        status = PlanStatus.Z_LEAVES_VOLUME if chk.axis == 2 else PlanStatus.XY_LEAVES_VOLUME
        reason = f"{status.value}: stop after interception leaves the volume by {chk.overshoot_m:.3f} m"
    return dataclasses.replace(plan, status=status, reason=reason, axes=None, time_to_rest=float("inf"))


# --------------------------------------------------------------------------- Task B: arrival


def _too_late(rest: InterceptionPlan, budget: float, lead_s: float) -> InterceptionPlan:
    """Not OK: the to-rest plan ends after ``t_hat - lead_s``; the status names the slowest axis."""
    assert rest.axes is not None
    k = max(range(3), key=lambda i: rest.axes[i].duration)  # type: ignore[index]
    status = PlanStatus.Z_UNREACHABLE if k == 2 else PlanStatus.XY_UNREACHABLE
    return InterceptionPlan(status, f"{status.value}: at rest in {rest.time_to_rest:.3f} s ({'xyz'[k]}), "
                            f"{budget:.3f} s to t_hat - {lead_s:.3f} s", rest.target, None, g=rest.g)


def _arrival_args(t_hat_dt: Any, lead_s: Any) -> tuple[float, float]:
    t, lead = float(t_hat_dt), float(lead_s)
    if not (math.isfinite(t) and t >= 0.0):
        raise ValueError(f"t_hat_dt must be finite and >= 0 s, got {t_hat_dt!r}")
    if not (math.isfinite(lead) and lead >= 0.0):
        raise ValueError(f"lead_s must be finite and >= 0 s, got {lead_s!r}")
    return t, lead


def plan_arrival(p0: Any, v0: Any, a0: Any, target: Any, t_hat_dt: float, lead_s: float, limits: VehicleLimits,
                 volume: Volume | None = None, explain: bool = False) -> InterceptionPlan | None:
    """Arrive at ``target`` [m] at rest by ``t_hat_dt - lead_s`` [s from now] and wait there.

    The product's ``plan_to_rest`` (its effort split, body-rate loop and volume check), accepted
    when OK and ``time_to_rest <= t_hat_dt - lead_s``. Returned as that plan with ``t_hat =
    t_hat_dt`` (the lifecycle ends at ``t_hat``; sampling after the rest holds it at the target),
    ``max_body_rate`` its peak over all of it, ``max_body_rate_tail`` 0 (it waits at rest),
    ``jerk_scales`` the factors of its jerk bounds, ``criterion`` saying it is an arrival.
    None when no such plan exists (too late, out of the volume, over the rate limit); with
    ``explain=True`` a not-OK plan with the reason instead (too late: ``Z_UNREACHABLE`` if z is the
    slowest axis, else ``XY_UNREACHABLE``; otherwise plan_to_rest's own status).
    """
    t, lead = _arrival_args(t_hat_dt, lead_s)
    rest = plan_to_rest(p0, v0, a0, target, limits, volume)
    if not rest.ok:
        return rest if explain else None
    budget = t - lead
    if not rest.time_to_rest <= budget:
        return _too_late(rest, budget, lead) if explain else None
    s = rest.jerk_scale
    return dataclasses.replace(rest, t_hat=t, max_body_rate_tail=0.0, jerk_scales=(s, s, math.sqrt(s)),
                               criterion=f"arrival at rest {lead:.3f} s before t_hat ({rest.criterion})",
                               reason=f"ok: at rest at the target {t - rest.time_to_rest:.3f} s before t_hat")


@dataclass(frozen=True)
class AlongPlan(InterceptionPlan):
    """An :class:`InterceptionPlan` in a frame moving at ``v_frame`` [m/s]: ``axes`` are to-rest
    maneuvers of ``p - v_frame t`` (starting at ``p0``), the plan is their sum with ``v_frame t``.
    Acceleration and jerk are the axes' own (the command is the same as theirs); position and
    velocity add the frame's motion, also after the axes' end (constant velocity ``v_frame``)."""

    v_frame: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        p, v, a, j = InterceptionPlan.sample(self, t)
        vf = np.asarray(self.v_frame)
        tt = np.asarray(t, dtype=float)[..., None]
        return p + vf * tt, v + vf, a, j

    def path(self, n: int = 50) -> np.ndarray:
        """(n, 3) positions over [0, t_hat] (it never comes to rest)."""
        return self.sample(np.linspace(0.0, float(self.t_hat or 0.0), n))[0]


def plan_arrival_along(p0: Any, v0: Any, a0: Any, target: Any, t_hat_dt: float, lead_s: float,
                       limits: VehicleLimits, volume: Volume | None = None, v_along_mps: float = 0.0,
                       direction: Any = (1.0, 0.0, 0.0), explain: bool = False) -> AlongPlan | None:
    """Be at ``target`` [m] at ``t_hat_dt`` [s from now] with velocity ``v_along_mps * d`` (d the unit
    ``direction``, e.g. the ball's velocity), after ``lead_s`` [s] or more of flying at that velocity.

    Exact by a change of frame (the axes have no velocity bound): in the frame moving at
    ``u = v_along_mps d``, the product's ``plan_to_rest`` from ``(p0, v0 - u, a0)`` to
    ``target - u t_hat_dt`` ending by ``t_hat_dt - lead_s`` is, in the arena frame, a maneuver
    that ends moving at ``u`` and reaches ``target`` at ``t_hat_dt``. Acceleration, jerk and
    hence thrust and body rates are the same in both frames (the rate loop holds the limit);
    the volume is checked in the arena frame (extremal points of the maneuver, then the straight
    run to the target). ``v_along_mps = 0`` is :func:`plan_arrival`. None when it does not fit
    (``explain=True``: a not-OK plan with the reason).
    """
    t, lead = _arrival_args(t_hat_dt, lead_s)
    d = np.asarray(direction, dtype=float).reshape(3)
    nd = float(np.linalg.norm(d))
    if not (math.isfinite(nd) and nd > 0.0 and math.isfinite(float(v_along_mps))):
        raise ValueError(f"direction must be a finite non-zero 3-vector and v_along_mps finite, got "
                         f"{direction!r}, {v_along_mps!r}")
    u = float(v_along_mps) * d / nd
    p0 = np.asarray(p0, dtype=float)
    v0 = np.asarray(v0, dtype=float)
    tg = np.asarray(target, dtype=float)
    rest = plan_to_rest(p0, v0 - u, a0, tg - u * t, limits, None)
    tgt = (float(tg[0]), float(tg[1]), float(tg[2]))
    if not rest.ok:
        return (dataclasses.replace(_along(rest, u), target=tgt) if explain else None)  # type: ignore[return-value]
    budget = t - lead
    if not rest.time_to_rest <= budget:
        return (dataclasses.replace(_along(_too_late(rest, budget, lead), u), target=tgt)  # type: ignore[return-value]
                if explain else None)
    if volume is not None:
        assert rest.axes is not None
        arena = tuple(AxisManeuver(ax.q0, ax.v0 + u[k], ax.a0, ax.jerks, ax.switch_times)
                      for k, ax in enumerate(rest.axes))
        out, k = overshoot(arena, volume)
        for i in range(3):  # the straight run from the end of the maneuver to the target at t_hat
            q_end = arena[i].knots()[1][-1]
            out_i = max(volume.lo[i] - min(q_end, tg[i]), max(q_end, tg[i]) - volume.hi[i])
            if out_i > out:
                out, k = out_i, i
        if out > 0.0:
            status = PlanStatus.Z_LEAVES_VOLUME if k == 2 else PlanStatus.XY_LEAVES_VOLUME
            bad = InterceptionPlan(status, f"{status.value}: arrival along leaves the volume by {out:.3f} m",
                                   tgt, None, g=limits.g)
            return _along(bad, u) if explain else None  # type: ignore[return-value]
    s = rest.jerk_scale
    plan = _along(rest, u)
    return dataclasses.replace(plan, target=tgt, t_hat=t, max_body_rate_tail=0.0, jerk_scales=(s, s, math.sqrt(s)),
                               time_to_rest=rest.time_to_rest,
                               criterion=f"arrival at {float(v_along_mps):.3f} m/s along, {lead:.3f} s or more "
                                         f"before t_hat ({rest.criterion})",
                               reason=f"ok: at {float(v_along_mps):.3f} m/s along {t - rest.time_to_rest:.3f} s "
                                      f"before t_hat")


def _along(plan: InterceptionPlan, u: np.ndarray) -> AlongPlan:
    fields = {f.name: getattr(plan, f.name) for f in dataclasses.fields(InterceptionPlan)}
    return AlongPlan(**fields, v_frame=(float(u[0]), float(u[1]), float(u[2])))
