"""Several interceptions in one maneuver: the chained plan (pure, no I/O).

The method and its argument are in docs/multi_interception.md; in short:

* Per axis, after the last interception the optimal chain is the paper's single interception
  (Section IV-C: the time-optimal to-rest maneuver through the point); before it, only the
  state reached at each intermediate interception matters to what follows, and its velocity
  and acceleration there are free.
* Leg k (from the state at t_{k-1} through q_k at t_k) is the paper's interception maneuver
  *in a frame moving at a constant velocity* u_k: the 3D plan (effort split, body-rate loop) of
  ``(p, v - u_k, a)`` through ``q_k - u_k dt_k``. The axes have no velocity bound, so the frame
  change is exact: acceleration and jerk, hence thrust and body rates, are the same in both
  frames, and a target is reachable in one frame iff it is in the other. Every u_k gives a leg
  that is feasible exactly when the single interception is; u_k only shapes the state the leg
  hands on (u_k = 0 is the single-ball plan, which brakes towards rest after q_k; large u_k
  heads on towards u_k).
* u_k = beta_k d_k with d_k = (q_{k+1} - q_k) / (t_{k+1} - t_k), the next leg's mean velocity:
  one gain per intermediate interception, searched on a grid and refined. The last leg is
  :func:`gcs.planning.finish.plan_interception_with_stop` (u = 0, to rest, the stop checked
  against the volume), so a chain of one *is* that plan.
* Chains are ranked by :class:`ChainScore`: the legs that fly (in order), then the margin (the
  tightest interception's depth inside its reach, capped at ``MARGIN_ENOUGH``, in steps of
  ``MARGIN_STEP``), then the time to rest.

Times are relative to the planning instant, as in :func:`gcs.planning.plan_interception`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Generator, Sequence

import numpy as np

from gcs.jit import entry
from gcs.planning import batch
from gcs.planning.finish import AlongPlan, plan_interception_with_stop, stop_verdict
from gcs.planning.limits import VehicleLimits, Volume
from gcs.planning.maneuver import N_ARCS, AxisManeuver, sample_arcs
from gcs.planning.spatial import (AxisBounds, InterceptionPlan, PlanStatus, plan_interception, plan_with_bounds,
                                  thrust_and_rates)

__all__ = ["Interception", "ChainLeg", "ChainPlan", "ChainScore", "plan_chain", "plan_chain_steps", "PlanSteps",
           "run_steps", "plan_chain_with_frames", "chain_margin", "reach_margins", "junction_violation", "GAIN_GRID",
           "MARGIN_ENOUGH", "MARGIN_STEP"]

GAIN_GRID = (0.0, 0.6, 1.2, 1.8)
"""Frame gains beta tried for each intermediate interception (then refined around the best)."""
REFINE_STEPS = 1
"""Halvings of the grid spacing around the best gain (two evaluations each)."""
WARM_STEP = 0.1
"""Replanning from the last tick's gains: the gains one step either side are tried."""
SWEEPS = 2
"""Three or more interceptions: coordinate sweeps over the gains."""
MARGIN_ENOUGH = 0.3
"""A reach margin (fraction of the reach width on the tightest axis; 0.5 is the middle) above which more
counts for nothing: chains this deep inside every reach compete on time to rest alone."""
MARGIN_STEP = 0.02
"""Margins are compared in steps of this, so that noise in the margin never outweighs time to rest."""
START_GAIN = 0.6
"""The gains the search starts from (on the grid: the first chain evaluated is one of its points)."""
JUNCTION_TOL = 1e-9
"""Thrust [m/s^2] past its bounds at a junction that still counts as within them (rounding)."""
MAX_STOP_CHECKS = 2
"""The stop after the last interception is checked on at most this many of the best chains."""
_UNREACHABLE = (PlanStatus.Z_UNREACHABLE, PlanStatus.XY_UNREACHABLE)


@dataclass(frozen=True)
class Interception:
    """One ball to meet: ``target_m`` [m, arena] at ``t_s`` [s after the planning instant]; ``label``
    names it in reasons (a ball id)."""

    target_m: tuple[float, float, float]
    t_s: float
    label: str = ""

    def __post_init__(self) -> None:
        tg = tuple(float(x) for x in self.target_m)
        if len(tg) != 3 or not all(math.isfinite(x) for x in tg):
            raise ValueError(f"Interception target_m must be a finite 3-vector, got {self.target_m!r}")
        t = float(self.t_s)
        if not (math.isfinite(t) and t >= 0.0):
            raise ValueError(f"Interception t_s must be finite and >= 0 s, got {self.t_s!r}")
        object.__setattr__(self, "target_m", tg)
        object.__setattr__(self, "t_s", t)


@dataclass(frozen=True)
class ChainLeg:
    """One leg of a chain: ``plan`` (times from ``start_s``, sampled in the arena frame; for an
    intermediate leg an :class:`~gcs.planning.finish.AlongPlan` in the frame moving at
    ``frame_velocity_mps``) flown from ``start_s`` to its interception at ``end_s`` [s after the
    chain's planning instant]; the last leg is flown on past ``end_s`` to rest."""

    plan: InterceptionPlan
    start_s: float
    end_s: float
    frame_velocity_mps: tuple[float, float, float]
    margin: float
    """Reach margin of this leg's interception from its start state (see :func:`chain_margin`)."""


@dataclass(frozen=True, order=True)
class ChainScore:
    """How good a chain is, compared lexicographically: ``legs_ok`` (legs that fly, counted from the
    first), then ``margin_key`` (the tightest margin, capped and stepped; for a chain that fails, the
    failing leg's margin, negative outside its reach: how far from flying), then ``-time_to_rest``."""

    legs_ok: int
    margin_key: float
    neg_time_to_rest_s: float


@dataclass(frozen=True, eq=False)
class ChainPlan:
    """A chained plan through several interceptions, then to rest, or the reason there is none.

    ``legs``: the legs that fly, in order (all of them when ``ok``; up to the failing one
    otherwise). ``gains``: the frame gain beta of each intermediate interception. ``margin``: the
    tightest leg's reach margin; ``time_to_rest_s``: when the last leg comes to rest [s after the
    planning instant] (inf if not ok). ``failed_leg``: index of the interception that cannot be
    flown (-1 when ok). ``stop``: the stop after the last interception, as checked.
    """

    status: PlanStatus
    reason: str
    interceptions: tuple[Interception, ...]
    legs: tuple[ChainLeg, ...]
    gains: tuple[float, ...]
    score: ChainScore
    margin: float = float("nan")
    time_to_rest_s: float = float("inf")
    failed_leg: int = -1
    g: float = 9.81
    evaluations: int = 0

    @property
    def ok(self) -> bool:
        return self.status is PlanStatus.OK

    @property
    def max_body_rate(self) -> float:
        """Largest roll/pitch rate [rad/s] along the flown parts: each leg up to its interception."""
        return max((leg.plan.max_body_rate for leg in self.legs), default=float("nan"))

    def leg_at(self, t: float) -> int:
        """Index of the leg flown at time t [s after planning] (the last one from its start on)."""
        for i, leg in enumerate(self.legs[:-1]):
            if t < leg.end_s:
                return i
        return len(self.legs) - 1

    def sample(self, t: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(p, v, a, j), each (..., 3), at time(s) t [s after planning], leg by leg."""
        if not self.legs:
            raise ValueError(f"no plan: {self.reason}")
        if type(t) is float or type(t) is int:
            leg = self.legs[self.leg_at(float(t))]
            return leg.plan.sample(float(t) - leg.start_s)
        tt = np.asarray(t, dtype=float)
        out = [np.zeros(tt.shape + (3,)) for _ in range(4)]
        edges = [leg.end_s for leg in self.legs[:-1]]
        idx = np.searchsorted(np.asarray(edges), tt, side="right") if edges else np.zeros(tt.shape, dtype=int)
        for i, leg in enumerate(self.legs):
            mask = idx == i
            if np.any(mask):
                parts = leg.plan.sample(tt[mask] - leg.start_s)
                for k in range(4):
                    out[k][mask] = parts[k]
        return out[0], out[1], out[2], out[3]

    def command(self, t: float, R: Any, attitude_gain: float = 0.0) -> tuple[float, np.ndarray]:
        """(thrust a [m/s^2], body rates FLU [rad/s]) at time t for the measured attitude R, as
        :meth:`gcs.planning.InterceptionPlan.command`."""
        _, _, acc, jerk = self.sample(float(t))
        return thrust_and_rates(acc, jerk, R, self.g, attitude_gain)

    def path(self, n: int = 80) -> np.ndarray:
        """(n, 3) positions evenly spaced in time from now to rest (for logs and plots)."""
        T = self.time_to_rest_s if math.isfinite(self.time_to_rest_s) else (
            self.legs[-1].end_s if self.legs else 0.0)
        return self.sample(np.linspace(0.0, T, n))[0]


# --------------------------------------------------------------------------- the legs


def _extent(ax: AxisManeuver, u: float, T: float) -> tuple[float, float]:
    """(min, max) [m] over [0, T] of the arena-frame position q(t) + u t of a moving-frame axis
    maneuver (piecewise cubic: the ends and the zeros of the velocity inside each piece; after the
    maneuver's end it rests in the moving frame, so it moves at u in the arena)."""
    q, v, a = ax.q0, ax.v0 + u, ax.a0
    lo = hi = q
    t0 = 0.0
    for j, end in zip(ax.jerks + (0.0,), ax.switch_times + (math.inf,)):
        if t0 >= T:
            break
        if end == math.inf:
            v, a = u, 0.0  # at rest in the moving frame
        span = min(end, T) - t0
        taus = [span]
        if j == 0.0:
            if a != 0.0:
                taus.append(-v / a)
        else:
            disc = a * a - 2.0 * j * v
            if disc >= 0.0:
                r = math.sqrt(disc)
                taus += [(-a - r) / j, (-a + r) / j]
        for tau in taus:
            if 0.0 < tau <= span:
                x = q + tau * (v + tau * (a / 2.0 + tau * j / 6.0))
                lo, hi = min(lo, x), max(hi, x)
        if end < math.inf:
            q, v, a = (q + span * (v + span * (a / 2.0 + span * j / 6.0)), v + span * (a + span * j / 2.0),
                       a + j * span)
        t0 = end
    return lo, hi


def _leaves(plan: InterceptionPlan, u: np.ndarray, T: float, volume: Volume) -> tuple[float, int]:
    """(largest distance [m] past a face of ``volume`` over [0, T] in the arena frame, its axis or -1)."""
    assert plan.axes is not None
    worst, k_worst = 0.0, -1
    for k, ax in enumerate(plan.axes):
        lo, hi = _extent(ax, float(u[k]), T)
        out = max(volume.lo[k] - lo, hi - volume.hi[k])
        if out > worst:
            worst, k_worst = out, k
    return worst, k_worst


def junction_violation(plan: InterceptionPlan, limits: VehicleLimits) -> float:
    """How far [m/s^2 of thrust, or of |f_xy| - tan(tilt_max) f_z] the thrust leaves its bounds while a
    leg brings an acceleration from outside its split's bounds back in (0 when it does not).

    Inside the bounds of an effort split every thrust is allowed by construction (eqs. 28-31 and the
    tilt cap); a leg that starts where the previous one left the acceleration, outside its own
    split, first brings each such axis back with full jerk, and on the way the vector can leave
    the thrust cone. Exact: on each interval between switches of any axis f is affine in time, so
    |f|^2 and |f_xy|^2 - tan^2 f_z^2 are quadratics whose extremes are closed form
    (:func:`_junction_kernel`, compiled: every later leg of every chain evaluated is checked)."""
    assert plan.axes is not None and plan.bounds is not None
    lo, hi = plan.bounds.lo, plan.bounds.hi
    t_back = 0.0  # when every axis is back inside its bounds
    for k, ax in enumerate(plan.axes):
        if ax.a0 > hi[k] or ax.a0 < lo[k]:
            t_back = max(t_back, ax.switch_times[0] if ax.switch_times else 0.0)
    if t_back <= 0.0:
        return 0.0
    tan2 = math.tan(limits.tilt_max) ** 2 if limits.tilt_max is not None else math.inf
    arcs = np.array([ax.kernel_tuple for ax in plan.axes], dtype=np.float64)
    return float(_junction_kernel(arcs, t_back, limits.a_min, limits.a_max, limits.g, tan2))


@entry
def _junction_kernel(arcs: np.ndarray, t_back: float, a_min: float, a_max: float, g: float, tan2: float) -> float:
    """:func:`junction_violation` over [0, t_back] of the three axis maneuvers ``arcs`` (3, 16: their
    kernel tuples): on each interval between switches (of any axis) the jerk is constant, so the
    thrust vector f = a + (0, 0, g) is affine there; its norm against [a_min, a_max] and its tilt
    against tan2 = tan(tilt_max)^2 (inf: none) at the interval's ends and interior extremes."""
    cuts = np.empty(2 + 3 * N_ARCS)
    cuts[0], cuts[1] = 0.0, t_back
    m = 2
    for k in range(3):
        for i in range(int(arcs[k, 0])):
            t = arcs[k, 4 + N_ARCS + i]
            if 0.0 < t < t_back:
                cuts[m] = t
                m += 1
    cuts = np.sort(cuts[:m])
    worst = 0.0
    f0 = np.empty(3)
    j = np.empty(3)
    tan = math.sqrt(tan2)
    for c in range(m - 1):
        t0, t1 = cuts[c], cuts[c + 1]
        if t1 == t0:  # a switch time two axes share: one cut
            continue
        mid = 0.5 * (t0 + t1)
        for k in range(3):
            _, _, a, jk = sample_arcs(arcs[k], mid)
            j[k] = jk
            f0[k] = (g if k == 2 else 0.0) + (a - jk * (mid - t0))  # f at t0 on this interval's own arc
        span = t1 - t0
        jj2 = j[0] * j[0] + j[1] * j[1] + j[2] * j[2]
        fj = f0[0] * j[0] + f0[1] * j[1] + f0[2] * j[2]
        for w in range(3):
            if w == 0:
                tau = 0.0
            elif w == 1:
                tau = span
            elif jj2 > 0.0:
                tau = min(max(-fj / jj2, 0.0), span)
            else:
                break
            fx, fy, fz = f0[0] + j[0] * tau, f0[1] + j[1] * tau, f0[2] + j[2] * tau
            norm = math.sqrt(fx * fx + fy * fy + fz * fz)
            worst = max(worst, a_min - norm, norm - a_max)
        if tan2 < math.inf:
            # h(tau) = |f_xy|^2 - tan^2 f_z^2 = A tau^2 + B tau + C; its largest value on [0, span]
            A = j[0] ** 2 + j[1] ** 2 - tan2 * j[2] ** 2
            B = 2.0 * (f0[0] * j[0] + f0[1] * j[1] - tan2 * f0[2] * j[2])
            for w in range(3):
                if w == 0:
                    tau = 0.0
                elif w == 1:
                    tau = span
                elif A < 0.0 and 0.0 < -B / (2.0 * A) < span:
                    tau = -B / (2.0 * A)
                else:
                    break
                fx, fy, fz = f0[0] + j[0] * tau, f0[1] + j[1] * tau, f0[2] + j[2] * tau
                worst = max(worst, math.hypot(fx, fy) - tan * fz)
    return worst


def _as_along(plan: InterceptionPlan, u: np.ndarray, target: tuple[float, float, float]) -> AlongPlan:
    """The moving-frame plan as an AlongPlan in the arena frame, aimed at the arena ``target``: the
    planner's own fields taken over in one go (as :func:`gcs.planning.spatial._plan` builds plans;
    the generated __init__ of 18 frozen fields costs more than the leg's search)."""
    along = object.__new__(AlongPlan)
    along.__dict__.update(plan.__dict__, target=target, v_frame=(float(u[0]), float(u[1]), float(u[2])))
    return along


def _state_at(plan: InterceptionPlan, u: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p, v, a) [arena] at t [s] of a moving-frame plan: each axis sampled (:meth:`AxisManeuver.sample`'s
    arithmetic, compiled: the next leg of every chain evaluated starts there), the frame's motion added."""
    assert plan.axes is not None
    pva = _state_kernel(np.array([ax.kernel_tuple for ax in plan.axes], dtype=np.float64), u, float(t))
    return pva[0], pva[1], pva[2]


@entry
def _state_kernel(arcs: np.ndarray, u: np.ndarray, t: float) -> np.ndarray:
    """(3, 3): rows p, v, a at t of the three axis maneuvers ``arcs`` (3, 16: kernel tuples) in a frame
    moving at u [m/s], in the arena frame; at rest (in the frame) after an axis's end."""
    out = np.empty((3, 3))
    for k in range(3):
        q, v, a, _ = sample_arcs(arcs[k], t)
        out[0, k] = q + u[k] * t
        out[1, k] = v + u[k]
        out[2, k] = a
    return out


def reach_margins(p: np.ndarray, v: np.ndarray, a: np.ndarray, target: Sequence[float], dt: float,
                  limits: VehicleLimits) -> np.ndarray:
    """Per axis (3,): the distance of ``target`` [m] to the nearer end of the axis's reach at ``dt``
    [s] from the state (p, v, a), over the reach's width (0.5 in the middle, negative outside), each
    axis at the largest bounds any effort split gives it (:func:`gcs.planning.reach_screen`'s box)."""
    lo, hi = batch.reach_batch(np.asarray(p, dtype=np.float64), np.asarray(v, dtype=np.float64),
                               np.asarray(a, dtype=np.float64), np.full(3, float(dt)), _max_lo(limits),
                               _max_hi(limits), np.asarray(limits.j_max, dtype=np.float64))
    x = np.asarray(target, dtype=np.float64)
    return np.minimum(x - lo, hi - x) / np.maximum(hi - lo, 1e-9)


def chain_margin(p: np.ndarray, v: np.ndarray, a: np.ndarray, target: Sequence[float], dt: float,
                 limits: VehicleLimits) -> float:
    """Reach margin of an interception: the smallest of :func:`reach_margins`. It says how far the
    ball's predicted point can move before this interception is lost."""
    return float(reach_margins(p, v, a, target, dt, limits).min())


def _max_hi(limits: VehicleLimits) -> np.ndarray:
    lateral = math.sqrt(max(limits.a_max ** 2 - limits.g ** 2, 0.0))
    return np.array([lateral, lateral, limits.a_max - limits.g])


def _max_lo(limits: VehicleLimits) -> np.ndarray:
    lateral = math.sqrt(max(limits.a_max ** 2 - limits.g ** 2, 0.0))
    return np.array([-lateral, -lateral, limits.a_min - limits.g])


@dataclass(frozen=True)
class _Trial:
    """One evaluated chain (internal): its score, the legs that fly, and why it stops where it does."""

    score: ChainScore
    gains: tuple[float, ...]
    legs: tuple[ChainLeg, ...]
    failed: int
    reason: str
    status: PlanStatus
    margin: float
    time_to_rest_s: float


class _Problem:
    """A chain with its times fixed: evaluates the legs for given frame gains (internal)."""

    def __init__(self, p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception], limits: VehicleLimits,
                 volume: Volume | None, criterion: str) -> None:
        self.state = tuple(_vec3(name, x) for name, x in (("p0", p0), ("v0", v0), ("a0", a0)))
        self.items = tuple(interceptions)
        if not self.items:
            raise ValueError("plan_chain needs at least one interception")
        if not all(isinstance(x, Interception) for x in self.items):
            raise ValueError("interceptions must be Interception values")
        ts = [x.t_s for x in self.items]
        if any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"interception times must increase strictly, got {ts}")
        if not isinstance(limits, VehicleLimits):
            raise ValueError("limits must be a VehicleLimits")
        if volume is not None and not isinstance(volume, Volume):
            raise ValueError("volume must be a Volume or None")
        self.limits, self.volume, self.criterion = limits, volume, criterion
        self.targets = [np.asarray(x.target_m) for x in self.items]
        self.dts = [ts[0]] + [b - a for a, b in zip(ts, ts[1:])]
        self.heading = [(self.targets[k + 1] - self.targets[k]) / self.dts[k + 1] for k in range(len(ts) - 1)]
        self.evaluations = 0
        self.cache: dict[tuple[float, ...], _Trial] = {}
        self._legs: dict[tuple[float, ...], tuple[ChainLeg, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._reach = (_max_lo(limits), _max_hi(limits), np.asarray(limits.j_max, dtype=np.float64))
        self.first_margin = self.margin(*self.state, 0)  # no gain changes it

    def margin(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, k: int) -> float:
        """:func:`chain_margin` of interception k from (p, v, a), in one compiled call."""
        st = np.concatenate((p, v, a))
        return float(batch.reach_screen_batch(st, np.array([self.dts[k]]), self.targets[k][None, :],
                                              *self._reach)[1][0])

    def _fail(self, k: int, start: float, why: str, status: PlanStatus, m: float, gains: tuple[float, ...],
              legs: Sequence[ChainLeg], margins: Sequence[float]) -> _Trial:
        item, n = self.items[k], len(self.items)
        label = f" (ball {item.label})" if item.label else ""
        reason = f"interception {k + 1} of {n}{label} at {start + self.dts[k]:.3f} s: {why}"
        return _Trial(ChainScore(k, _step(m), -math.inf), gains, tuple(legs), k, reason, status,
                      min(list(margins) + [m]), math.inf)

    def _at_split(self, p: np.ndarray, v: np.ndarray, a: np.ndarray, u: np.ndarray, k: int,
                  bounds: AxisBounds | None, volume: Volume | None) -> InterceptionPlan:
        """Leg k at the previous leg's split (``bounds``), which holds the acceleration it starts with
        (no bring-back arc, so the thrust stays in its bounds), in the frame moving at u: the plan if
        it reaches the target exactly, else a refusal that says why."""
        dt, target = self.dts[k], self.targets[k]
        assert bounds is not None
        plan, shift = plan_with_bounds(p, v - u, a, target - u * dt, dt, bounds, self.limits, volume)
        if plan.ok and shift <= 1e-9:
            return plan
        status = plan.status if not plan.ok else (
            PlanStatus.Z_UNREACHABLE if abs(plan.target[2] - (target[2] - u[2] * dt)) > 1e-9
            else PlanStatus.XY_UNREACHABLE)
        why = plan.reason if not plan.ok else f"{status.value}: {100 * shift:.1f} cm out of reach"
        return dataclasses.replace(plan, status=status, axes=None,
                                   reason=f"{why} at the previous leg's split (its own split's thrust leaves the "
                                          f"bounds while the acceleration comes back into them)")

    def evaluate(self, gains: tuple[float, ...], frames: Sequence[np.ndarray] | None = None) -> _Trial:
        """The chain flown with these frame gains (or, given, these frame velocities [m/s]): every leg
        planned and scored. The intermediate legs' volume and the stop are checked by :meth:`verify`,
        only for the chains that rank high enough to be flown (they rarely fail, and cost as much as
        the rest of the evaluation)."""
        self.evaluations += 1
        p, v, a = self.state
        lim = self.limits
        legs: list[ChainLeg] = []
        margins: list[float] = []
        start = 0.0
        n = len(self.items)
        for k, item in enumerate(self.items):
            dt, target = self.dts[k], self.targets[k]
            m = self.first_margin if k == 0 else self.margin(p, v, a, k)
            if m < 0.0:  # outside the reach of every effort split: no plan needed to say so
                worst = int(np.argmin(reach_margins(p, v, a, target, dt, lim)))
                status = PlanStatus.Z_UNREACHABLE if worst == 2 else PlanStatus.XY_UNREACHABLE
                return self._fail(k, start, f"{status.value}: out of the reach of every effort split (margin "
                                  f"{m:.3f})", status, m, gains, legs, margins)
            if k == n - 1:
                u = np.zeros(3)
                plan = plan_interception(p, v, a, target, dt, lim, self.volume, self.criterion)
                if k > 0 and plan.ok and junction_violation(plan, lim) > JUNCTION_TOL:
                    plan = self._at_split(p, v, a, u, k, legs[-1].plan.bounds, self.volume)
                leg_plan: InterceptionPlan = plan
            else:
                prefix = gains[:k + 1] if frames is None else None
                known = self._legs.get(prefix) if prefix is not None else None
                if known is not None:  # the same gains up to here: the same leg (a coordinate sweep)
                    leg, p, v, a = known
                    margins.append(m)
                    legs.append(leg)
                    start += dt
                    continue
                u = frames[k] if frames is not None else gains[k] * self.heading[k]
                plan = plan_interception(p, v - u, a, target - u * dt, dt, lim, None, self.criterion)
                if k > 0 and plan.ok and junction_violation(plan, lim) > JUNCTION_TOL:
                    plan = self._at_split(p, v, a, u, k, legs[-1].plan.bounds, None)
                leg_plan = _as_along(plan, u, item.target_m)
            if not plan.ok:
                return self._fail(k, start, plan.reason, plan.status, m, gains, legs, margins)
            margins.append(m)
            legs.append(ChainLeg(leg_plan, start, start + dt, _t3(u), m))
            if k < n - 1:
                p, v, a = _state_at(plan, u, float(dt))
                start += dt
                if prefix is not None:
                    self._legs[prefix] = (legs[-1], p, v, a)
        margin = min(margins)
        ttr = start + legs[-1].plan.time_to_rest
        return _Trial(ChainScore(n, _step(min(margin, MARGIN_ENOUGH)), -ttr), gains, tuple(legs), -1, "ok",
                      PlanStatus.OK, margin, ttr)

    def verify(self, trial: _Trial, check_stop: bool) -> _Trial:
        """``trial`` if its intermediate legs stay in the volume up to their interceptions (arena frame)
        and, with ``check_stop``, the stop after the last one does too; else the failure it turns into."""
        vol, lim, n = self.volume, self.limits, len(self.items)
        if trial.failed >= 0 or vol is None:
            return trial
        margins = [leg.margin for leg in trial.legs]
        for k, leg in enumerate(trial.legs[:-1]):
            out, axis = _leaves(leg.plan, np.asarray(leg.frame_velocity_mps), leg.end_s - leg.start_s, vol)
            if out > 0.0:
                status = PlanStatus.Z_LEAVES_VOLUME if axis == 2 else PlanStatus.XY_LEAVES_VOLUME
                return self._fail(k, leg.start_s, f"{status.value}: the leg leaves the volume by {out:.3f} m "
                                  f"before the interception", status, leg.margin, trial.gains, trial.legs[:k],
                                  margins[:k])
        if check_stop:
            last = trial.legs[-1]
            chk = stop_verdict(last.plan, lim, vol)
            if not chk.inside:
                status = (PlanStatus.BODY_RATES if math.isnan(chk.overshoot_m) else
                          PlanStatus.Z_LEAVES_VOLUME if chk.axis == 2 else PlanStatus.XY_LEAVES_VOLUME)
                return self._fail(n - 1, last.start_s, f"{status.value}: {chk.reason}", status, last.margin,
                                  trial.gains, trial.legs[:-1], margins[:-1])
        return trial

    def by_gains(self, gains: Sequence[float]) -> PlanSteps:
        """The chain with these gains, evaluated once (a step) and then kept."""
        key = tuple(round(float(b), 12) for b in gains)
        trial = self.cache.get(key)
        if trial is None:
            trial = self.evaluate(key)
            self.cache[key] = trial
            yield
        return trial


def _step(m: float) -> float:
    return math.floor(m / MARGIN_STEP) * MARGIN_STEP if math.isfinite(m) else m


def _t3(u: Any) -> tuple[float, float, float]:
    return (float(u[0]), float(u[1]), float(u[2]))


def _vec3(name: str, x: Any) -> np.ndarray:
    """``x`` as a new writable float64 3-vector: the compiled kernels it is passed to are typed by
    writability, and the vehicle estimate's arrays are read-only (a view would compile in flight)."""
    a = np.array(x, dtype=np.float64)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3-vector, got {x!r}")
    return a


# --------------------------------------------------------------------------- the search


def _line_search(prob: _Problem, gains: list[float], k: int, grid: Sequence[float], refine: int) -> PlanSteps:
    """Gain k: the best of ``grid`` (the others fixed), then ``refine`` halvings around it; in place."""
    def score(b: float) -> PlanSteps:
        g = list(gains)
        g[k] = b
        return (yield from prob.by_gains(g)).score

    pts = sorted(set(float(b) for b in grid))
    scores = []
    for b in pts:
        scores.append((yield from score(b)))
    i = max(range(len(pts)), key=lambda j: scores[j])
    best, best_score = pts[i], scores[i]
    step = min([abs(pts[j] - best) for j in (i - 1, i + 1) if 0 <= j < len(pts)], default=WARM_STEP) / 2.0
    for _ in range(refine):
        for cand in (best - step, best + step):
            if cand >= 0.0 and (s := (yield from score(cand))) > best_score:
                best, best_score = cand, s
        step /= 2.0
    gains[k] = best


def _choose(prob: _Problem, trials: Sequence[_Trial], check_stop: bool) -> PlanSteps:
    """The best chain that passes :meth:`_Problem.verify` (at most ``MAX_STOP_CHECKS`` stops checked, in
    rank order, each a step), as a ChainPlan; the best failure if none does."""
    ranked = sorted(trials, key=lambda t: t.score, reverse=True)
    failures: list[_Trial] = []
    checks = 0
    for trial in ranked:
        if trial.failed >= 0:
            failures.append(trial)
            break  # the rest rank lower still
        if checks >= MAX_STOP_CHECKS:
            break
        checks += check_stop
        done = prob.verify(trial, check_stop)
        if check_stop:
            yield
        if done.failed < 0:
            return _plan(prob, done)
        failures.append(done)
    return _plan(prob, max(failures, key=lambda t: t.score))


def _plan(prob: _Problem, trial: _Trial) -> ChainPlan:
    n, g = len(prob.items), prob.limits.g
    if trial.failed >= 0:
        return ChainPlan(trial.status, trial.reason, prob.items, trial.legs, trial.gains, trial.score, trial.margin,
                         math.inf, trial.failed, g, prob.evaluations)
    gains = f", frame gains ({', '.join(f'{b:.3f}' for b in trial.gains)})" if trial.gains else ""
    reason = (f"ok: {n} interception{'s' if n > 1 else ''}{gains}, margin {trial.margin:.3f}, at rest "
              f"{trial.time_to_rest_s:.3f} s")
    return ChainPlan(PlanStatus.OK, reason, prob.items, trial.legs, trial.gains, trial.score, trial.margin,
                     trial.time_to_rest_s, -1, g, prob.evaluations)


PlanSteps = Generator[None, None, Any]
"""A chain planned step by step: it yields after every chain evaluation (two or more 3D plans) and
every stop checked, and returns its result; a caller with a budget per tick stops between steps."""


def plan_chain(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception], limits: VehicleLimits,
               volume: Volume | None = None, criterion: str = "middle",
               warm_gains: Sequence[float] | None = None, check_stop: bool = True) -> ChainPlan:
    """:func:`plan_chain_steps` done at once: see there."""
    return run_steps(plan_chain_steps(p0, v0, a0, interceptions, limits, volume, criterion, warm_gains, check_stop))


def plan_chain_steps(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception], limits: VehicleLimits,
                     volume: Volume | None = None, criterion: str = "middle",
                     warm_gains: Sequence[float] | None = None, check_stop: bool = True) -> PlanSteps:
    """Plan through every interception in order (times fixed), then to rest, best first by ChainScore.

    p0, v0, a0: the vehicle's state now [m, m/s, m/s^2]. One interception is exactly
    :func:`gcs.planning.finish.plan_interception_with_stop`. With more, the frame gain of each
    intermediate interception is searched (``GAIN_GRID`` and ``REFINE_STEPS`` halvings; three or
    more: ``SWEEPS`` coordinate sweeps); ``warm_gains`` (the last tick's ``ChainPlan.gains``)
    tries only those and one ``WARM_STEP`` either side, the cheap replan of a chain under way.
    ``check_stop=False`` leaves out the check of the stop after the last interception (the
    single-ball controller's per-tick replan, :func:`gcs.planning.plan_interception`, does not
    check it either: the choice of the interceptions did). Failure is a status with a reason
    naming the interception that cannot be flown, never an exception; bad input raises ValueError
    (at the first step). A generator (:data:`PlanSteps`); :func:`plan_chain` runs it at once.
    """
    prob = _Problem(p0, v0, a0, interceptions, limits, volume, criterion)
    n = len(prob.items)
    if n == 1:
        single = plan_interception_with_stop if check_stop else plan_interception
        plan = single(*prob.state, prob.targets[0], prob.dts[0], limits, volume, criterion)
        prob.evaluations = 1
        yield
        if not plan.ok:
            return _plan(prob, prob._fail(0, 0.0, plan.reason, plan.status, prob.first_margin, (), (), ()))
        leg = ChainLeg(plan, 0.0, prob.dts[0], (0.0, 0.0, 0.0), prob.first_margin)
        m = prob.first_margin
        return _plan(prob, _Trial(ChainScore(1, _step(min(m, MARGIN_ENOUGH)), -plan.time_to_rest), (), (leg,), -1,
                                  "ok", PlanStatus.OK, m, plan.time_to_rest))
    if warm_gains is not None:
        gains = [float(b) for b in warm_gains]
        if len(gains) != n - 1 or not all(math.isfinite(b) and b >= 0.0 for b in gains):
            raise ValueError(f"warm_gains must be {n - 1} finite gains >= 0, got {warm_gains!r}")
        for k in range(n - 1):
            b = gains[k]
            yield from _line_search(prob, gains, k, (max(b - WARM_STEP, 0.0), b, b + WARM_STEP), 0)
    else:
        gains = [START_GAIN] * (n - 1)
        first = yield from prob.by_gains(gains)
        if not (first.failed == 0 and first.status in _UNREACHABLE):  # else no gain can help: leg 1 is out of reach
            for _ in range(1 if n == 2 else SWEEPS):
                for k in range(n - 1):
                    yield from _line_search(prob, gains, k, GAIN_GRID, REFINE_STEPS if n == 2 else 1)
    return (yield from _choose(prob, list(prob.cache.values()), check_stop))


def plan_chain_with_frames(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception],
                           frames_mps: Sequence[Sequence[float]], limits: VehicleLimits,
                           volume: Volume | None = None, criterion: str = "middle",
                           check_stop: bool = True) -> ChainPlan:
    """The chain flown with the given frame velocities [m/s] (a 3-vector per intermediate
    interception, any direction), checked like :func:`plan_chain`'s but with no search: for
    brute-force comparisons and frames chosen elsewhere (``gains`` of the result are empty)."""
    prob = _Problem(p0, v0, a0, interceptions, limits, volume, criterion)
    frames = [_vec3("frames_mps", u) for u in frames_mps]
    if len(frames) != len(prob.items) - 1:
        raise ValueError(f"need {len(prob.items) - 1} frame velocities, got {len(frames)}")
    if len(prob.items) == 1:
        return plan_chain(p0, v0, a0, interceptions, limits, volume, criterion, check_stop=check_stop)
    return run_steps(_choose(prob, [prob.evaluate((), frames)], check_stop))


def run_steps(steps: Generator[Any, None, Any]) -> Any:
    """A computation made step by step (:data:`PlanSteps`, a chain choice's steps) done at once: its result."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value
