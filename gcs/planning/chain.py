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
import functools
import math
from dataclasses import dataclass
from typing import Any, Generator, Sequence

import numpy as np

from gcs.jit import entry, kernel
from gcs.planning import batch, search
from gcs.planning.family import advance
from gcs.planning.finish import AlongPlan, plan_interception_with_stop, stop_verdict
from gcs.planning.limits import VehicleLimits, Volume
from gcs.planning.maneuver import N_ARCS, sample_arcs
from gcs.planning.spatial import (_CRITERION_CODE, _NO_VOLUME, CRITERIA, InterceptionPlan, PlanStatus, _plan_from,
                                  criterion_text, plan_interception, thrust_and_rates)
from gcs.planning.status import STATUS_BY_CODE

__all__ = ["Interception", "ChainLeg", "ChainPlan", "ChainScore", "plan_chain", "plan_chain_steps", "PlanSteps",
           "run_steps", "SearchWork", "plan_chain_with_frames", "score_chain_with_frames", "ChainScorer",
           "chain_margin", "reach_margins", "junction_violation", "GAIN_GRID", "MARGIN_ENOUGH", "MARGIN_STEP"]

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


@dataclass
class SearchWork:
    """The 3D plan search evaluations the chain planner has made (``InterceptionPlan.n_candidates`` of
    the search kept for every leg it planned; a leg planned again at the previous leg's split counts that
    search only): a tally the caller shares with it, so that a budget per tick can count work, not steps.
    A step is one chain evaluation, and its cost follows the searches inside it: a flyable leg's search
    makes under 10, a failing one 60-200 (mutable; the caller owns it)."""

    evaluations: int = 0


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


@kernel
def _extent(r: np.ndarray, u: float, T: float) -> tuple[float, float]:
    """(min, max) [m] over [0, T] of the arena-frame position q(t) + u t of a moving-frame axis
    maneuver ``r`` (its kernel tuple; piecewise cubic: the ends and the zeros of the velocity inside
    each piece; after the maneuver's end it rests in the moving frame, so it moves at u in the arena)."""
    n = int(r[0])
    q, v, a = r[1], r[2] + u, r[3]
    lo = hi = q
    t0 = 0.0
    for i in range(n + 1):
        if t0 >= T:
            break
        j, end = (r[4 + i], r[4 + N_ARCS + i]) if i < n else (0.0, math.inf)
        if i == n:
            v, a = u, 0.0  # at rest in the moving frame
        span = min(end, T) - t0
        if 0.0 < span:
            x = advance(q, v, a, j, span)[0]
            lo, hi = min(lo, x), max(hi, x)
        if j == 0.0:
            if a != 0.0 and 0.0 < -v / a <= span:
                x = advance(q, v, a, j, -v / a)[0]
                lo, hi = min(lo, x), max(hi, x)
        else:
            disc = a * a - 2.0 * j * v
            if disc >= 0.0:
                rt = math.sqrt(disc)
                for tau in ((-a - rt) / j, (-a + rt) / j):
                    if 0.0 < tau <= span:
                        x = advance(q, v, a, j, tau)[0]
                        lo, hi = min(lo, x), max(hi, x)
        if i < n:
            q, v, a = advance(q, v, a, j, span)
        t0 = end
    return lo, hi


@kernel
def _leaves_kernel(arcs: np.ndarray, u: np.ndarray, T: float, vol: np.ndarray) -> tuple[float, int]:
    """(largest distance [m] past a face of the volume ``vol`` (its ``as_array``) over [0, T] in the arena
    frame, its axis or -1) of the three moving-frame axis maneuvers ``arcs`` (3, 16), frame velocity u."""
    worst, k_worst = 0.0, -1
    for k in range(3):
        lo, hi = _extent(arcs[k], u[k], T)
        out = max(vol[1 + k] - lo, hi - vol[4 + k])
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
    arcs = np.array([ax.kernel_tuple for ax in plan.axes], dtype=np.float64)
    return float(_junction_kernel(arcs, np.array(plan.bounds.lo, dtype=np.float64),
                                  np.array(plan.bounds.hi, dtype=np.float64), limits.a_min, limits.a_max,
                                  limits.g, _tan2(limits)))


def _tan2(limits: VehicleLimits) -> float:
    return math.tan(limits.tilt_max) ** 2 if limits.tilt_max is not None else math.inf


@entry
def _junction_kernel(arcs: np.ndarray, lo: np.ndarray, hi: np.ndarray, a_min: float, a_max: float, g: float,
                     tan2: float) -> float:
    """:func:`junction_violation` of the three axis maneuvers ``arcs`` (3, 16: their kernel tuples) whose
    split has the acceleration bounds ``lo``, ``hi`` (3 each), up to t_back, when every axis that
    starts outside them is back (0 if none does): on each interval between switches (of any axis) the
    jerk is constant, so the thrust vector f = a + (0, 0, g) is affine there; its norm against
    [a_min, a_max] and its tilt against tan2 = tan(tilt_max)^2 (inf: none) at the interval's ends and
    interior extremes."""
    t_back = 0.0
    for k in range(3):
        if arcs[k, 3] > hi[k] or arcs[k, 3] < lo[k]:
            t_back = max(t_back, arcs[k, 4 + N_ARCS] if arcs[k, 0] > 0 else 0.0)
    if t_back <= 0.0:
        return 0.0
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


@kernel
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
                               np.asarray(a, dtype=np.float64), np.full(3, float(dt)), *limits.reach_box)
    x = np.asarray(target, dtype=np.float64)
    return np.minimum(x - lo, hi - x) / np.maximum(hi - lo, 1e-9)


def chain_margin(p: np.ndarray, v: np.ndarray, a: np.ndarray, target: Sequence[float], dt: float,
                 limits: VehicleLimits) -> float:
    """Reach margin of an interception: the smallest of :func:`reach_margins`. It says how far the
    ball's predicted point can move before this interception is lost."""
    return float(reach_margins(p, v, a, target, dt, limits).min())


# the leg outcomes of _chain_kernel (its info[k, _I_KIND])
_LEG_PLANNED, _LEG_AT_SPLIT, _LEG_OUT_OF_REACH, _LEG_FAILED, _LEG_SPLIT_FAILED, _LEG_BAD_INPUT = range(6)
_I_MARGIN, _I_KIND, _I_SHIFT, _I_WORST = range(4)
_S = search
_ZERO3 = np.zeros(3)


@entry
def _chain_kernel(st0: np.ndarray, targets: np.ndarray, dts: np.ndarray, frames: np.ndarray, lim: np.ndarray,
                  vol: np.ndarray, criterion: int, tan2: float, reach_lo: np.ndarray, reach_hi: np.ndarray,
                  reach_j: np.ndarray, tol: float, k0: int, st_k0: np.ndarray, lo_k0: np.ndarray, hi_k0: np.ndarray,
                  start_k0: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Every leg of a chain, in one compiled call (what :meth:`_Problem.evaluate` asks for each gain).

    st0 (9): the state now; targets (n, 3) [m] and dts (n) [s]: each interception and the time from the
    one before; frames (n - 1, 3) [m/s]: each intermediate leg's frame velocity; lim, vol, criterion as
    :func:`gcs.planning.search.plan_search` takes them; tan2: tan(tilt_max)^2 (inf: none); reach_*:
    the largest per-axis bounds any split gives (:func:`chain_margin`); tol: the junction tolerance;
    k0: the first leg planned here, from the state st_k0 at start_k0 [s] (the legs before it known, their
    rows left zero; lo_k0, hi_k0: the acceleration bounds of the leg before it).

    Leg k: its reach margin from its start state (below 0: out of reach, no plan made), then the 3D
    plan in its frame (the last leg at rest in the arena, in the volume); a later leg whose thrust
    leaves its bounds at the junction is planned again at the previous leg's split, and kept only if
    that reaches its target exactly. Returns (outs (n, O_LEN): each leg's plan vector, info (n, 4):
    margin, outcome (_LEG_*), the at-split aim's shift [m] and the margin's worst axis, starts (n, 9):
    each leg's start state, the failed leg or -1, the time to rest [s] or inf).
    """
    n = dts.shape[0]
    outs = np.zeros((n, _S.O_LEN))
    info = np.zeros((n, 4))
    starts = np.zeros((n, 9))
    lo_prev = lo_k0.copy()
    hi_prev = hi_k0.copy()
    st = st_k0.copy() if k0 > 0 else st0.copy()
    start = start_k0
    for k in range(k0, n):
        starts[k] = st
        dt = dts[k]
        last = k == n - 1
        _, m, worst = batch.reach_margin_one(st, dt, targets[k], reach_lo, reach_hi, reach_j)
        info[k, _I_MARGIN] = m
        info[k, _I_WORST] = worst
        if m < 0.0:  # outside the reach of every effort split: no plan needed to say so
            info[k, _I_KIND] = _LEG_OUT_OF_REACH
            return outs, info, starts, k, math.inf
        if last:
            u = np.zeros(3)
            sv = st
            tg = targets[k].copy()
            vk = vol
        else:
            u = frames[k].copy()
            sv = st.copy()
            sv[3:6] = st[3:6] - u
            tg = targets[k] - u * dt
            vk = np.zeros(7)
        o = _S.plan_search(sv, tg, dt, lim, vk, criterion, np.ones(3))
        kind = _LEG_PLANNED
        if o[_S.O_STATUS] == _S.BAD_INPUT:
            info[k, _I_KIND] = _LEG_BAD_INPUT
            return outs, info, starts, k, math.inf
        if k > 0 and o[_S.O_STATUS] == _S.OK:
            arcs = o[_S.O_AXES:_S.O_AXES + 3 * _S.AXIS_LEN].copy().reshape((3, _S.AXIS_LEN))
            if _junction_kernel(arcs, o[_S.O_LO:_S.O_LO + 3].copy(), o[_S.O_HI:_S.O_HI + 3].copy(), lim[0], lim[1],
                                lim[2], tan2) > tol:
                o = _S.fixed_split_search(sv, tg, dt, lim, vk, lo_prev, hi_prev, _S.MAX_JERK_REDUCTIONS)
                d0, d1, d2 = o[_S.O_AIM] - tg[0], o[_S.O_AIM + 1] - tg[1], o[_S.O_AIM + 2] - tg[2]
                shift = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
                info[k, _I_SHIFT] = shift
                kind = _LEG_AT_SPLIT
                if o[_S.O_STATUS] == _S.BAD_INPUT:
                    info[k, _I_KIND] = _LEG_BAD_INPUT
                    return outs, info, starts, k, math.inf
                if not (o[_S.O_STATUS] == _S.OK and shift <= 1e-9):
                    outs[k] = o
                    info[k, _I_KIND] = _LEG_SPLIT_FAILED
                    return outs, info, starts, k, math.inf
        outs[k] = o
        if o[_S.O_STATUS] != _S.OK:
            info[k, _I_KIND] = _LEG_FAILED
            return outs, info, starts, k, math.inf
        info[k, _I_KIND] = kind
        lo_prev[:] = o[_S.O_LO:_S.O_LO + 3]
        hi_prev[:] = o[_S.O_HI:_S.O_HI + 3]
        arcs = o[_S.O_AXES:_S.O_AXES + 3 * _S.AXIS_LEN].copy().reshape((3, _S.AXIS_LEN))
        if last:
            rest = 0.0
            for i in range(3):
                na = int(arcs[i, 0])
                rest = max(rest, arcs[i, 3 + N_ARCS + na] if na > 0 else 0.0)
            return outs, info, starts, -1, start + rest
        pva = _state_kernel(arcs, u, dt)
        st = np.empty(9)
        st[0:3] = pva[0]
        st[3:6] = pva[1]
        st[6:9] = pva[2]
        start += dt
    return outs, info, starts, -1, math.inf  # not reached: the last leg returns


@entry
def _scores_kernel(st0: np.ndarray, targets: np.ndarray, dts: np.ndarray, frames: np.ndarray, lim: np.ndarray,
                   vol: np.ndarray, criterion: int, tan2: float, reach_lo: np.ndarray, reach_hi: np.ndarray,
                   reach_j: np.ndarray, tol: float, check_volume: bool) -> tuple[np.ndarray, np.ndarray,
                                                                                 np.ndarray, np.ndarray, np.ndarray]:
    """Many chains of one length from one state, in one compiled call (:meth:`ChainScorer.score_many`):
    for each chain r, :func:`_chain_kernel` on targets[r] (n, 3) [m], dts[r] (n) [s], frames[r] (n - 1, 3)
    [m/s], then, where it flies and ``check_volume``, :meth:`_Problem.verify`'s check of the
    intermediate legs against the volume (without the stop), in its order and with its arithmetic.

    Returns (margins (m, n): each leg's reach margin, failed (m): the failed leg or -1, kind (m): the
    failed leg's outcome (_LEG_*), time to rest (m) [s] or inf, evaluations (m): the legs' search
    evaluations), with ``failed`` the first leg that leaves the volume where one does (kind -1)."""
    m, n = dts.shape[0], dts.shape[1]
    margins = np.zeros((m, n))
    failed = np.full(m, -1, dtype=np.int64)
    kind = np.full(m, -1, dtype=np.int64)
    ttr = np.full(m, math.inf)
    evals = np.zeros(m, dtype=np.int64)
    for r in range(m):
        outs, info, _, f, t = _chain_kernel(st0, targets[r], dts[r], frames[r], lim, vol, criterion, tan2, reach_lo,
                                            reach_hi, reach_j, tol, 0, st0, np.zeros(3), np.zeros(3), 0.0)
        margins[r] = info[:, _I_MARGIN]
        evals[r] = int(outs[:, _S.O_EVALS].sum())
        if f >= 0:
            failed[r] = f
            kind[r] = int(info[f, _I_KIND])
            continue
        ttr[r] = t
        if check_volume:
            k, _, _ = _first_leaving(outs, frames[r], dts[r], vol)
            if k >= 0:
                failed[r] = k
                ttr[r] = math.inf
    return margins, failed, kind, ttr, evals


@entry
def _first_leaving(outs: np.ndarray, frames: np.ndarray, dts: np.ndarray, vol: np.ndarray) -> tuple[int, float, int]:
    """The first intermediate leg of a chain that leaves the volume ``vol`` before its interception, in
    the arena frame: (leg or -1, how far past a face [m], its axis). outs (n, O_LEN): the legs' plan
    vectors (:func:`_chain_kernel`'s), frames (n - 1, 3) [m/s], dts (n) [s]; each leg over its own time,
    (start + dt) - start with start the sum of the times before it, as :meth:`_Problem.verify` had it."""
    start = 0.0
    for k in range(dts.shape[0] - 1):
        arcs = outs[k, _S.O_AXES:_S.O_AXES + 3 * _S.AXIS_LEN].copy().reshape((3, _S.AXIS_LEN))
        out, axis = _leaves_kernel(arcs, frames[k], (start + dts[k]) - start, vol)
        if out > 0.0:
            return k, out, axis
        start += dts[k]
    return -1, 0.0, -1


@dataclass(frozen=True, eq=False)
class _Trial:
    """One evaluated chain (internal): its score, how far it flies, and the kernel's outputs its legs
    and reason are made from (:meth:`_Problem.legs`, :meth:`_Problem.reason`) for the chains kept."""

    score: ChainScore
    gains: tuple[float, ...]
    failed: int
    """The interception that cannot be flown (-1: none); the legs before it fly."""
    status: PlanStatus
    margin: float
    time_to_rest_s: float
    frames: np.ndarray
    outs: np.ndarray
    info: np.ndarray
    why: str | None = None
    """The failure's own words where :meth:`_Problem.verify` found it (else made from the outputs)."""

    @property
    def flying(self) -> int:
        return len(self.info) if self.failed < 0 else self.failed


@dataclass(frozen=True, eq=False)
class _Start:
    """What every chain planned from one instant shares (internal): the vehicle's state now, its limits,
    the volume and the criterion, checked, and the arrays the kernels read them from (made once)."""

    state: tuple[np.ndarray, np.ndarray, np.ndarray]
    limits: VehicleLimits
    volume: Volume | None
    criterion: str
    st0: np.ndarray
    """(9,): p0, v0, a0."""
    vol: np.ndarray
    tan2: float
    reach: tuple[np.ndarray, np.ndarray, np.ndarray]

    @classmethod
    def checked(cls, p0: Any, v0: Any, a0: Any, limits: VehicleLimits, volume: Volume | None,
                criterion: str) -> "_Start":
        state = tuple(_vec3(name, x) for name, x in (("p0", p0), ("v0", v0), ("a0", a0)))
        if not isinstance(limits, VehicleLimits):
            raise ValueError("limits must be a VehicleLimits")
        if volume is not None and not isinstance(volume, Volume):
            raise ValueError("volume must be a Volume or None")
        if criterion not in CRITERIA:
            raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
        return cls(state, limits, volume, criterion, np.concatenate(state),  # type: ignore[arg-type]
                   _NO_VOLUME if volume is None else volume.as_array, _tan2(limits), limits.reach_box)


def _checked_items(interceptions: Sequence[Interception]) -> tuple[Interception, ...]:
    items = tuple(interceptions)
    if not items:
        raise ValueError("plan_chain needs at least one interception")
    if not all(isinstance(x, Interception) for x in items):
        raise ValueError("interceptions must be Interception values")
    ts = [x.t_s for x in items]
    if any(b <= a for a, b in zip(ts, ts[1:])):
        raise ValueError(f"interception times must increase strictly, got {ts}")
    return items


class _Problem:
    """A chain with its times fixed: evaluates the legs for given frame gains (internal).

    Made from a checked :class:`_Start` and the interceptions' targets (n, 3) [m, a new float64 array]
    and times ``ts`` [s after the start, strictly increasing, >= 0], taken as they are: :meth:`checked`
    checks them first (the public planners' way in); :class:`ChainScorer` checks its own, cheaper."""

    def __init__(self, start: _Start, targets: np.ndarray, ts: Sequence[float], work: SearchWork | None = None,
                 items: tuple[Interception, ...] | None = None) -> None:
        self.work = SearchWork() if work is None else work
        self.state = start.state
        self.limits, self.volume, self.criterion = start.limits, start.volume, start.criterion
        self._given_items = items
        self.targets = list(targets)
        self.ts = list(ts)
        self.dts = [self.ts[0]] + [b - a for a, b in zip(self.ts, self.ts[1:])]
        self.starts_s = [0.0]
        for dt in self.dts[:-1]:
            self.starts_s.append(self.starts_s[-1] + dt)
        self.evaluations = 0
        self.cache: dict[tuple[float, ...], _Trial] = {}
        self._prefix: dict[tuple[float, ...], tuple[np.ndarray, ...]] = {}
        """Gains up to an intermediate leg that flies -> (outs and info rows up to it, the next leg's start
        state, its acceleration bounds lo, hi)."""
        self._reach = start.reach
        self._args = (start.st0, targets, np.array(self.dts, dtype=np.float64))
        self._vol = start.vol
        self._tan2 = start.tan2

    @classmethod
    def checked(cls, p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception], limits: VehicleLimits,
                volume: Volume | None, criterion: str, work: SearchWork | None = None) -> "_Problem":
        """The problem with every argument checked (bad input: ValueError)."""
        start = _Start.checked(p0, v0, a0, limits, volume, criterion)
        items = _checked_items(interceptions)
        return cls(start, np.array([x.target_m for x in items], dtype=np.float64), [x.t_s for x in items], work,
                   items)

    @functools.cached_property
    def items(self) -> tuple[Interception, ...]:
        """The interceptions (as given, or made from the targets and times, unlabelled)."""
        if self._given_items is not None:
            return self._given_items
        return tuple(Interception(tuple(x), t) for x, t in zip(self.targets, self.ts))  # type: ignore[arg-type]

    @functools.cached_property
    def heading(self) -> list[np.ndarray]:
        """Each intermediate leg's direction to the next target over its time [m/s]: gain 1's frame."""
        return [(self.targets[k + 1] - self.targets[k]) / self.dts[k + 1] for k in range(len(self.ts) - 1)]

    @functools.cached_property
    def first_margin(self) -> float:
        """:func:`chain_margin` of the first interception from the state now (no gain changes it), in one
        compiled call (a chain of one; longer chains have the kernel's)."""
        return float(batch.reach_screen_batch(self._args[0], self._args[2][:1], self._args[1][:1], *self._reach)[1][0])

    def evaluate(self, gains: tuple[float, ...], frames: Sequence[np.ndarray] | None = None) -> _Trial:
        """The chain flown with these frame gains (or, given, these frame velocities [m/s]): every leg
        planned and scored (:func:`_chain_kernel`). The intermediate legs' volume and the stop are
        checked by :meth:`verify`, only for the chains that rank high enough to be flown (they rarely
        fail, and cost as much as the rest of the evaluation)."""
        self.evaluations += 1
        n = len(self.ts)
        us = frames if frames is not None else [gains[k] * self.heading[k] for k in range(n - 1)]
        fr = np.array(us, dtype=np.float64).reshape(n - 1, 3)
        k0, known = 0, None
        if frames is None:  # the same gains up to leg k: the same legs (a coordinate sweep), planned once
            for k in range(n - 2, -1, -1):
                known = self._prefix.get(gains[:k + 1])
                if known is not None:
                    k0 = k + 1
                    break
        st_k0, lo_k0, hi_k0 = (known[2], known[3], known[4]) if known is not None else (self._args[0], _ZERO3,
                                                                                         _ZERO3)
        outs, info, starts, failed, ttr = _chain_kernel(*self._args, fr, self.limits.as_array, self._vol,
                                                        _CRITERION_CODE[self.criterion], self._tan2, *self._reach,
                                                        JUNCTION_TOL, k0, st_k0, lo_k0, hi_k0, self.starts_s[k0])
        self.work.evaluations += int(outs[k0:, _S.O_EVALS].sum())  # the legs planned in this call
        if known is not None:
            outs[:k0], info[:k0] = known[0], known[1]
        if frames is None:
            for k in range(k0, min(n - 1, failed if failed >= 0 else n)):
                o = outs[k]
                self._prefix[gains[:k + 1]] = (outs[:k + 1].copy(), info[:k + 1].copy(), starts[k + 1].copy(),
                                               o[_S.O_LO:_S.O_LO + 3].copy(), o[_S.O_HI:_S.O_HI + 3].copy())
        margins = info[:, _I_MARGIN].tolist()
        if failed < 0:
            margin = min(margins)
            return _Trial(_flying_score(n, margin, ttr), gains, -1, PlanStatus.OK, margin, ttr, fr, outs, info)
        kind = int(info[failed, _I_KIND])
        if kind == _LEG_BAD_INPUT:
            raise _bad_input(failed, n)
        code = int(outs[failed, _S.O_STATUS])
        if kind == _LEG_OUT_OF_REACH:
            status = PlanStatus.Z_UNREACHABLE if info[failed, _I_WORST] == 2 else PlanStatus.XY_UNREACHABLE
        elif kind == _LEG_SPLIT_FAILED and code == _S.OK:  # the fixed split flies, but not through the target
            tz = self.targets[failed][2] - (fr[failed, 2] if failed < n - 1 else 0.0) * self.dts[failed]
            status = PlanStatus.Z_UNREACHABLE if abs(outs[failed, _S.O_AIM + 2] - tz) > 1e-9 else \
                PlanStatus.XY_UNREACHABLE
        else:
            status = STATUS_BY_CODE[code]
        return _Trial(_failing_score(failed, margins[failed]), gains, failed, status, min(margins[:failed + 1]),
                      math.inf, fr, outs, info)

    def _leg_plan(self, trial: _Trial, k: int) -> InterceptionPlan:
        """Leg k's plan as the kernel left it (in its own frame), with the words of its path."""
        o = trial.outs[k].tolist()
        if int(trial.info[k, _I_KIND]) in (_LEG_AT_SPLIT, _LEG_SPLIT_FAILED):
            shift = float(trial.info[k, _I_SHIFT])
            return _plan_from(o, trial.outs[k], self.dts[k], self.limits, "fixed split (best effort)",
                              f"fixed split, aim moved {100 * shift:.1f} cm into reach", "the fixed split")
        words = criterion_text(self.criterion, self.limits.cz_margin)
        return _plan_from(o, trial.outs[k], self.dts[k], self.limits, words)

    def legs(self, trial: _Trial) -> tuple[ChainLeg, ...]:
        """The legs of ``trial`` that fly (each intermediate one as an AlongPlan in the arena frame)."""
        n = len(self.ts)
        out = []
        for k in range(trial.flying):
            plan = self._leg_plan(trial, k)
            start, dt, m = self.starts_s[k], self.dts[k], float(trial.info[k, _I_MARGIN])
            if k < n - 1:
                u = trial.frames[k]
                out.append(ChainLeg(_as_along(plan, u, self.items[k].target_m), start, start + dt, _t3(u), m))
            else:
                out.append(ChainLeg(plan, start, start + dt, (0.0, 0.0, 0.0), m))
        return tuple(out)

    def reason(self, trial: _Trial) -> str:
        """Why ``trial`` stops at its failed interception (its first), in words."""
        k, n = trial.failed, len(self.ts)
        why = trial.why
        if why is None:
            kind = int(trial.info[k, _I_KIND])
            if kind == _LEG_OUT_OF_REACH:
                why = (f"{trial.status.value}: out of the reach of every effort split (margin "
                       f"{trial.info[k, _I_MARGIN]:.3f})")
            elif kind == _LEG_SPLIT_FAILED:
                plan = self._leg_plan(trial, k)
                shift = float(trial.info[k, _I_SHIFT])
                why = (f"{plan.reason if not plan.ok else f'{trial.status.value}: {100 * shift:.1f} cm out of reach'}"
                       f" at the previous leg's split (its own split's thrust leaves the bounds while the "
                       f"acceleration comes back into them)")
            else:
                why = self._leg_plan(trial, k).reason
        item = self.items[k]
        label = f" (ball {item.label})" if item.label else ""
        return f"interception {k + 1} of {n}{label} at {self.starts_s[k] + self.dts[k]:.3f} s: {why}"

    def _fail(self, trial: _Trial, k: int, status: PlanStatus, why: str) -> _Trial:
        return dataclasses.replace(trial, score=_failing_score(k, float(trial.info[k, _I_MARGIN])), failed=k,
                                   status=status, margin=min(trial.info[:k + 1, _I_MARGIN].tolist()),
                                   time_to_rest_s=math.inf, why=why)

    def verify(self, trial: _Trial, check_stop: bool) -> _Trial:
        """``trial`` if its intermediate legs stay in the volume up to their interceptions (arena frame)
        and, with ``check_stop``, the stop after the last one does too; else the failure it turns into."""
        vol, lim, n = self.volume, self.limits, len(self.ts)
        if trial.failed >= 0 or vol is None:
            return trial
        k, out, axis = _first_leaving(trial.outs, trial.frames, self._args[2], self._vol)
        if k >= 0:
            status = PlanStatus.Z_LEAVES_VOLUME if axis == 2 else PlanStatus.XY_LEAVES_VOLUME
            return self._fail(trial, k, status, f"{status.value}: the leg leaves the volume by {out:.3f} m "
                                                f"before the interception")
        if check_stop:
            chk = stop_verdict(self._leg_plan(trial, n - 1), lim, vol)
            if not chk.inside:
                status = (PlanStatus.BODY_RATES if math.isnan(chk.overshoot_m) else
                          PlanStatus.Z_LEAVES_VOLUME if chk.axis == 2 else PlanStatus.XY_LEAVES_VOLUME)
                return self._fail(trial, n - 1, status, f"{status.value}: {chk.reason}")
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


def _flying_score(n: int, margin: float, time_to_rest_s: float) -> ChainScore:
    """The score of a chain of n that flies: its tightest margin (capped, stepped), then its time to rest."""
    return ChainScore(n, _step(min(margin, MARGIN_ENOUGH)), -time_to_rest_s)


def _failing_score(k: int, margin: float) -> ChainScore:
    """The score of a chain whose interception k (from 0) fails, the legs before it flying: that leg's margin."""
    return ChainScore(k, _step(margin), -math.inf)


def _bad_input(k: int, n: int) -> ValueError:
    return ValueError(f"plan_chain: a non-finite state or target at interception {k + 1} of {n}")


def _t3(u: Any) -> tuple[float, float, float]:
    return (float(u[0]), float(u[1]), float(u[2]))


def _vec3(name: str, x: Any) -> np.ndarray:
    """``x`` as a new writable float64 3-vector: the compiled kernels it is passed to are typed by
    writability, and the vehicle estimate's arrays are read-only (a view would compile in flight)."""
    a = np.array(x, dtype=np.float64)
    # math.isfinite per element: np.all(np.isfinite(a)) costs several times more, in every cheap chain
    if a.shape != (3,) or not (math.isfinite(a[0]) and math.isfinite(a[1]) and math.isfinite(a[2])):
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
    legs = prob.legs(trial)
    if trial.failed >= 0:
        return ChainPlan(trial.status, prob.reason(trial), prob.items, legs, trial.gains, trial.score, trial.margin,
                         math.inf, trial.failed, g, prob.evaluations)
    gains = f", frame gains ({', '.join(f'{b:.3f}' for b in trial.gains)})" if trial.gains else ""
    reason = (f"ok: {n} interception{'s' if n > 1 else ''}{gains}, margin {trial.margin:.3f}, at rest "
              f"{trial.time_to_rest_s:.3f} s")
    return ChainPlan(PlanStatus.OK, reason, prob.items, legs, trial.gains, trial.score, trial.margin,
                     trial.time_to_rest_s, -1, g, prob.evaluations)


def _single(prob: _Problem, plan: InterceptionPlan) -> ChainPlan:
    """A chain of one: ``plan`` (the single-ball plan) as a ChainPlan."""
    m, g = prob.first_margin, prob.limits.g
    item = prob.items[0]
    if not plan.ok:
        label = f" (ball {item.label})" if item.label else ""
        return ChainPlan(plan.status, f"interception 1 of 1{label} at {prob.dts[0]:.3f} s: {plan.reason}", prob.items,
                         (), (), ChainScore(0, _step(m), -math.inf), m, math.inf, 0, g, prob.evaluations)
    leg = ChainLeg(plan, 0.0, prob.dts[0], (0.0, 0.0, 0.0), m)
    return ChainPlan(PlanStatus.OK, f"ok: 1 interception, margin {m:.3f}, at rest {plan.time_to_rest:.3f} s",
                     prob.items, (leg,), (), ChainScore(1, _step(min(m, MARGIN_ENOUGH)), -plan.time_to_rest), m,
                     plan.time_to_rest, -1, g, prob.evaluations)


PlanSteps = Generator[None, None, Any]
"""A chain planned step by step: it yields after every chain evaluation (two or more 3D plans) and
every stop checked, and returns its result; a caller with a budget per tick stops between steps."""


def plan_chain(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception], limits: VehicleLimits,
               volume: Volume | None = None, criterion: str = "middle",
               warm_gains: Sequence[float] | None = None, check_stop: bool = True,
               work: SearchWork | None = None) -> ChainPlan:
    """:func:`plan_chain_steps` done at once: see there."""
    return run_steps(plan_chain_steps(p0, v0, a0, interceptions, limits, volume, criterion, warm_gains, check_stop,
                                      work))


def plan_chain_steps(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception], limits: VehicleLimits,
                     volume: Volume | None = None, criterion: str = "middle",
                     warm_gains: Sequence[float] | None = None, check_stop: bool = True,
                     work: SearchWork | None = None) -> PlanSteps:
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
    (at the first step). ``work``, given, is added the search evaluations of every leg planned. A
    generator (:data:`PlanSteps`); :func:`plan_chain` runs it at once.
    """
    prob = _Problem.checked(p0, v0, a0, interceptions, limits, volume, criterion, work)
    n = len(prob.items)
    if n == 1:
        single = plan_interception_with_stop if check_stop else plan_interception
        plan = single(*prob.state, prob.targets[0], prob.dts[0], limits, volume, criterion)
        prob.evaluations = 1
        prob.work.evaluations += plan.n_candidates
        yield
        return _single(prob, plan)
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
    prob, frames = _with_frames(p0, v0, a0, interceptions, frames_mps, limits, volume, criterion)
    if len(prob.items) == 1:
        return plan_chain(p0, v0, a0, interceptions, limits, volume, criterion, check_stop=check_stop)
    return run_steps(_choose(prob, [prob.evaluate((), frames)], check_stop))


def score_chain_with_frames(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception],
                            frames_mps: Sequence[Sequence[float]], limits: VehicleLimits,
                            volume: Volume | None = None, criterion: str = "middle",
                            work: SearchWork | None = None) -> ChainScore:
    """The score of :func:`plan_chain_with_frames` (``check_stop=False``) without the plan: what a
    search over the interception times compares (the chain choice's cheap chains). ``work`` as
    :func:`plan_chain_steps` takes it."""
    items = _checked_items(interceptions)
    return ChainScorer(p0, v0, a0, limits, volume, criterion, work).score([x.target_m for x in items],
                                                                          [x.t_s for x in items], frames_mps)


class ChainScorer:
    """The scores of many chains from one state (a search over the interception times: the chain choice's
    cheap chains; :func:`score_chain_with_frames` is one): the state, limits, volume and criterion are
    checked once, each chain's targets, times and frames as arrays, without an :class:`Interception`
    each. The score of :func:`plan_chain_with_frames` (``check_stop=False``), to the last bit (the same
    compiled legs and volume check: :func:`_scores_kernel`); ``work`` as :func:`plan_chain_steps` takes it."""

    def __init__(self, p0: Any, v0: Any, a0: Any, limits: VehicleLimits, volume: Volume | None = None,
                 criterion: str = "middle", work: SearchWork | None = None) -> None:
        self.start = _Start.checked(p0, v0, a0, limits, volume, criterion)
        self.work = SearchWork() if work is None else work

    def score(self, targets_m: Any, times_s: Sequence[float], frames_mps: Any) -> ChainScore:
        """The score of the chain through ``targets_m`` (n, 3) [m] at ``times_s`` (n) [s after the state,
        >= 0, strictly increasing] with the frame velocities ``frames_mps`` (n - 1, 3) [m/s]; its search
        evaluations are added to ``work``. Bad input is a ValueError."""
        T = np.array(targets_m, dtype=np.float64)
        ts = [float(t) for t in times_s]
        n = len(ts)
        if n == 0 or T.shape != (n, 3) or not np.isfinite(T).all():
            raise ValueError(f"targets_m must be finite, one 3-vector per time, got {targets_m!r} for {n} times")
        if not all(math.isfinite(t) for t in ts) or ts[0] < 0.0 or any(b <= a for a, b in zip(ts, ts[1:])):
            raise ValueError(f"times_s must be finite, >= 0 s and strictly increasing, got {ts}")
        st = self.start
        if n == 1:
            return plan_chain(*st.state, [Interception(tuple(T[0]), ts[0])], st.limits, st.volume,  # type: ignore
                              st.criterion, check_stop=False, work=self.work).score
        F = np.array(frames_mps, dtype=np.float64)
        if F.shape != (n - 1, 3) or not np.isfinite(F).all():
            raise ValueError(f"need {n - 1} finite frame velocities (3-vectors), got {frames_mps!r}")
        (score, evaluations), = self._scored(T[None], np.array([ts]), F[None])
        self.work.evaluations += evaluations
        return score

    def score_many(self, targets_m: Any, times_s: Any, frames_mps: Any) -> list[tuple[ChainScore, int]]:
        """m chains of one length n >= 2 in one compiled call: ``targets_m`` (m, n, 3) [m], ``times_s``
        (m, n) [s after the state, >= 0, strictly increasing along each chain], ``frames_mps``
        (m, n - 1, 3) [m/s]. Each chain's :meth:`score` and its search evaluations, which are not added
        to ``work``: the caller counts each chain's where it takes it (the chain choice, in the step that
        takes the chain). Bad input is a ValueError."""
        T = np.array(targets_m, dtype=np.float64)
        ts = np.array(times_s, dtype=np.float64)
        F = np.array(frames_mps, dtype=np.float64)
        if ts.ndim != 2 or ts.shape[0] == 0 or ts.shape[1] < 2:
            raise ValueError(f"times_s must be (m, n) with m >= 1 chains of n >= 2, got shape {ts.shape}")
        m, n = ts.shape
        if not (np.isfinite(ts).all() and (ts[:, 0] >= 0.0).all() and (ts[:, 1:] > ts[:, :-1]).all()):
            raise ValueError(f"times_s must be finite, >= 0 s and strictly increasing along each chain, got {ts}")
        if T.shape != (m, n, 3) or not np.isfinite(T).all():
            raise ValueError(f"targets_m must be finite, ({m}, {n}, 3), got shape {T.shape}")
        if F.shape != (m, n - 1, 3) or not np.isfinite(F).all():
            raise ValueError(f"frames_mps must be finite, ({m}, {n - 1}, 3), got shape {F.shape}")
        return self._scored(T, ts, F)

    def _scored(self, T: np.ndarray, ts: np.ndarray, F: np.ndarray) -> list[tuple[ChainScore, int]]:
        """The chains' scores and evaluations (arguments checked: float64, C order)."""
        st = self.start
        dts = ts.copy()
        dts[:, 1:] = ts[:, 1:] - ts[:, :-1]  # as _Problem makes them, the same subtraction
        margins, failed, kind, ttr, evals = _scores_kernel(
            st.st0, T, dts, F, st.limits.as_array, st.vol, _CRITERION_CODE[st.criterion], st.tan2, *st.reach,
            JUNCTION_TOL, st.volume is not None)
        n = ts.shape[1]
        out = []
        for ms, k, what, t, w in zip(margins.tolist(), failed.tolist(), kind.tolist(), ttr.tolist(), evals.tolist()):
            if k < 0:
                out.append((_flying_score(n, min(ms), t), w))
            elif what == _LEG_BAD_INPUT:
                raise _bad_input(k, n)
            else:
                out.append((_failing_score(k, ms[k]), w))
        return out


def _with_frames(p0: Any, v0: Any, a0: Any, interceptions: Sequence[Interception],
                 frames_mps: Sequence[Sequence[float]], limits: VehicleLimits, volume: Volume | None,
                 criterion: str, work: SearchWork | None = None) -> tuple[_Problem, list[np.ndarray]]:
    """The problem and its frame velocities, checked (one per intermediate interception)."""
    prob = _Problem.checked(p0, v0, a0, interceptions, limits, volume, criterion, work)
    frames = [_vec3("frames_mps", u) for u in frames_mps]
    if len(frames) != len(prob.items) - 1:
        raise ValueError(f"need {len(prob.items) - 1} frame velocities, got {len(frames)}")
    return prob, frames


def run_steps(steps: Generator[Any, None, Any]) -> Any:
    """A computation made step by step (:data:`PlanSteps`, a chain choice's steps) done at once: its result."""
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return done.value
