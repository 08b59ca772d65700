"""Choice of the interception time (paper Section VI-B), pure logic with time as an argument.

When a throw is detected the ball's path is predicted at discrete times up to
the moment it falls below the floor height. Each candidate is screened with
the vectorised reachable-set check (a necessary condition, with the largest
per-axis bounds any effort split can give), then checked with the full 3D
plan (volume and body rates included). The interception time is then fixed
by ``strategy``:

* ``middle``: the middle of the feasible range (the paper's choice);
* ``earliest``: the first feasible time;
* ``lowest_speed``: the feasible time with the lowest vehicle speed at impact;
* ``largest_margin``: the feasible time whose target lies deepest inside the
  reachable set (smallest normalised distance to a bound, maximised).

Candidates that pass the screen get the planner's split search, vectorised
over all of them (``split_feasible``: the same closed-form reach test the 3D
plan uses); the full plan (with the volume and body rates) is then made for
the preferred candidates in order until one is flyable. ``lowest_speed``
needs the speed of every feasible candidate, so it plans them all (slow).
The candidates and their feasibility are returned for plots (Figure 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from gcs.planning import InterceptionPlan, VehicleLimits, Volume, plan_interception, reachable_interval
from gcs.planning.spatial import split_feasible

STRATEGIES = ("middle", "earliest", "lowest_speed", "largest_margin")


@dataclass(frozen=True)
class Candidate:
    """One candidate interception time and what the planner says of it."""

    t_s: float                     # absolute time [s]
    position: tuple[float, float, float]  # predicted ball position [m]
    reachable: bool                # passed the reachable-set screen
    planned: bool                  # a full plan was made
    feasible: bool                 # the full plan is OK
    status: str                    # plan status value, or the screen's verdict
    margin: float                  # normalised margin to the reachable bounds (>0 inside)
    speed_mps: float               # vehicle speed at the candidate time (nan if not planned)


@dataclass(frozen=True)
class TimingChoice:
    """The chosen interception time (absolute) or None, with every candidate."""

    t_hat_s: float | None
    plan: InterceptionPlan | None
    strategy: str
    reason: str
    candidates: tuple[Candidate, ...]

    @property
    def feasible_times(self) -> list[float]:
        return [c.t_s for c in self.candidates if c.feasible]


def candidate_times(now_s: float, predict: Callable[[np.ndarray], np.ndarray], floor_height_m: float,
                    step_s: float, min_lead_s: float, horizon_s: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] from now+min_lead until the predicted ball falls below the floor height, and positions."""
    if not (math.isfinite(now_s) and step_s > 0 and horizon_s > 0 and min_lead_s >= 0):
        raise ValueError("candidate_times: now_s finite, step_s > 0, horizon_s > 0, min_lead_s >= 0")
    times = now_s + min_lead_s + np.arange(0.0, horizon_s, step_s)
    pos = np.asarray(predict(times), dtype=float)
    below = np.flatnonzero(pos[:, 2] < floor_height_m)
    end = int(below[0]) if below.size else len(times)
    return times[:end], pos[:end]


def _outer_bounds(limits: VehicleLimits) -> tuple[np.ndarray, np.ndarray]:
    """Per-axis acceleration bounds no effort split can exceed (for the screen)."""
    lateral = math.sqrt(limits.a_max ** 2 - limits.g ** 2)
    lo = np.array([-lateral, -lateral, limits.a_min - limits.g])
    hi = np.array([lateral, lateral, limits.a_max - limits.g])
    return lo, hi


def screen(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, dt_s: np.ndarray, targets: np.ndarray,
           limits: VehicleLimits) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised necessary check: (reachable mask, normalised margin) for targets at dt_s from now."""
    lo, hi = _outer_bounds(limits)
    margin = np.full(len(dt_s), np.inf)
    ok = np.ones(len(dt_s), dtype=bool)
    for k in range(3):
        q_lo, q_hi = reachable_interval(p0[k], v0[k], a0[k], dt_s, lo[k], hi[k], limits.j_max[k])
        span = np.maximum(q_hi - q_lo, 1e-9)
        m = np.minimum(targets[:, k] - q_lo, q_hi - targets[:, k]) / span
        margin = np.minimum(margin, m)
        ok &= (targets[:, k] >= q_lo) & (targets[:, k] <= q_hi)
    return ok, margin


def choose_interception_time(now_s: float, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray,
                             times_s: np.ndarray, positions: np.ndarray, limits: VehicleLimits,
                             volume: Volume | None, strategy: str = "middle",
                             plan_criterion: str = "min_time_to_rest") -> TimingChoice:
    """Fix the interception time among ``times_s`` (absolute) with predicted ball ``positions``.

    The vehicle state (p0, v0, a0) is at ``now_s``.
    """
    if strategy not in STRATEGIES:
        raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
    times_s = np.asarray(times_s, dtype=float)
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    if len(times_s) != len(positions):
        raise ValueError("times_s and positions must have the same length")
    if not (np.all(np.isfinite(times_s)) and np.all(np.isfinite(positions))):
        raise ValueError("times_s and positions must be finite")
    dt = times_s - now_s
    valid = dt > 0.0
    times_s, positions, dt = times_s[valid], positions[valid], dt[valid]
    n = len(times_s)
    if n == 0:
        return TimingChoice(None, None, strategy, "no candidate time ahead", ())
    reach, margin = screen(p0, v0, a0, dt, positions, limits)
    plans: dict[int, InterceptionPlan] = {}

    def plan(i: int) -> InterceptionPlan:
        if i not in plans:
            plans[i] = plan_interception(p0, v0, a0, positions[i], dt[i], limits, volume, plan_criterion)
        return plans[i]

    idx = np.flatnonzero(reach)
    split_ok = np.zeros(n, dtype=bool)
    if idx.size:
        split_ok[idx] = split_feasible(p0, v0, a0, dt[idx], positions[idx], limits)
    if strategy == "lowest_speed":
        # needs the speed at impact of every feasible candidate: a full plan each
        feas_idx = [int(i) for i in np.flatnonzero(split_ok) if plan(int(i)).ok]
    else:
        feas_idx = [int(i) for i in np.flatnonzero(split_ok)]
    cands = []
    for i in range(n):
        p = plans.get(i)
        speed = float("nan")
        if p is not None and p.ok:
            speed = float(np.linalg.norm(p.sample(dt[i])[1]))
        status = p.status.value if p is not None else ("screened out" if not reach[i] else "not planned")
        ok = bool(split_ok[i]) if p is None else p.ok
        if p is None and reach[i]:
            status = "reachable (split found)" if split_ok[i] else "no effort split reaches it"
        cands.append(Candidate(float(times_s[i]), tuple(map(float, positions[i])), bool(reach[i]), p is not None,
                               ok, status, float(margin[i]), speed))
    if not feas_idx:
        reasons = sorted({p.reason.split(":")[0] for p in plans.values()}) or ["outside the reachable set"]
        return TimingChoice(None, None, strategy, "no feasible interception time: " + "; ".join(reasons),
                            tuple(cands))
    if strategy == "middle":
        t_mid = 0.5 * (times_s[feas_idx[0]] + times_s[feas_idx[-1]])
        order = sorted(feas_idx, key=lambda i: abs(times_s[i] - t_mid))
    elif strategy == "earliest":
        order = list(feas_idx)
    elif strategy == "lowest_speed":
        order = sorted(feas_idx, key=lambda i: cands[i].speed_mps)
    else:
        order = sorted(feas_idx, key=lambda i: -margin[i])
    for i in order:  # the full plan (volume, body rates) for the preferred ones only
        if plan(i).ok:
            return TimingChoice(float(times_s[i]), plan(i), strategy,
                                f"{strategy}: t_hat {times_s[i] - now_s:.3f} s ahead, feasible "
                                f"{times_s[feas_idx[0]] - now_s:.3f}..{times_s[feas_idx[-1]] - now_s:.3f} s",
                                tuple(cands))
    return TimingChoice(None, None, strategy, "no feasible interception time after refinement", tuple(cands))
