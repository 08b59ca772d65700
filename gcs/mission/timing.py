"""Choice of the interception time (paper Section VI-B), pure logic with time as an argument.

When a throw is detected the ball's path is predicted at discrete times up to
the moment it falls below the floor height. The interception time is then
fixed by ``strategy`` among the feasible candidates:

* ``middle``: the middle of the feasible range (the paper's choice), or with
  ``window_fraction`` another point of it (0 its start, 1 its end);
* ``earliest``: the first feasible time;
* ``lowest_speed``: the feasible time with the lowest vehicle speed at impact;
* ``largest_margin``: the feasible time whose target lies deepest inside the
  reachable set (smallest normalised distance to a bound, maximised).

The scan never stalls a controller tick: :class:`TimingScan` does it in
steps (the caller runs ``mission.scan_steps_per_tick`` of them per tick),
each bounded by about one 3D plan:

1. the candidates: the ball's predicted path until it falls below the floor
   height, and in the same step
2. the vectorised reachable-set screen (a necessary condition, with the
   largest per-axis bounds any effort split can give) and the planner's
   vectorised split search over what passes it (``split_feasible``: the same
   reach test the 3D plan uses), first with the choice limits (a margin below
   the vehicle's), and only if nothing passes, in the next step, with the
   full limits;
3. full 3D plans (volume and body rates) of the preferred candidates, one
   per step, until one is flyable (at most ``max_tries`` per limit set). With
   ``fallback_each`` (the controller's choice), a candidate whose plan fails
   with one limit set is planned with the next set at the very next step, and
   taken if flyable: the preference is per candidate (margin first), not per
   limit set, because every tick spent searching the margin set shrinks what
   the full set can still reach (a throw whose middle candidates fail with the
   margin by body rate was still flyable at full limits on the first plan
   step, and no longer 30 ms later, long before the margin set had been
   tried to the end). Candidates already planned with a set are not planned
   again with it. A plan is flyable only if the stop that follows it, the rate-limited quickest stop
   from its state at ``t_hat`` as RECOVER flies it, stays in the volume
   (``gcs.planning.finish.plan_interception_with_stop``): the plan's own tail
   after ``t_hat`` keeps no rate limit and is never flown. ``lowest_speed`` needs the speed at impact, which only a
   plan gives: it plans ``speed_samples`` candidates spread over the feasible
   range, then refines around the slowest by halving the spacing.

A re-choice during an interception (``nearest_to_s``: the time being flown) takes,
whatever the strategy, the feasible candidate nearest that time, so that the
maneuver under way changes least.

The screen judges the candidates on the prediction of its step; each plan
step predicts its candidate afresh. With ``rescreen_moved_m``, a candidate
whose fresh prediction moved farther than that from the screened one (a young
track's drag estimate moves the predicted ball tens of centimetres a tick)
makes that step a re-screen instead: the same candidate times, predicted
afresh, screened again from the first stage, what was planned before
forgotten (at most ``max_rescreens`` times). Without it a first look kept
planning the candidates its first, worst estimate had passed, and refused a
throw the estimate of its last steps could have taken.

The plan that settles the choice is made from the state passed to that step,
so the controller can fly it in the same tick. :func:`choose_interception_time`
runs a scan to the end at one instant (tests, benchmarks). The candidates and
their verdicts are kept for plots (Figure 3).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from functools import cached_property
from typing import Callable, Sequence

import numpy as np

from gcs.planning import InterceptionPlan, VehicleLimits, Volume, reach_screen
from gcs.planning.finish import plan_interception_with_stop
from gcs.planning.spatial import split_feasible

STRATEGIES = ("middle", "earliest", "lowest_speed", "largest_margin")
Predictor = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True)
class Candidate:
    """One candidate interception time and what the scan says of it."""

    t_s: float                     # absolute time [s]
    position: tuple[float, float, float]  # predicted ball position [m]
    reachable: bool                # passed the reachable-set screen
    planned: bool                  # a full plan was made
    feasible: bool                 # the full plan is OK, or (not planned) an effort split reaches it
    status: str                    # plan status value, or the screen's verdict
    margin: float                  # normalised margin to the reachable bounds (>0 inside)
    speed_mps: float               # vehicle speed at the candidate time (nan if not planned)


@dataclass(frozen=True, eq=False)
class TimingChoice:
    """The chosen interception time (absolute) or None, with every candidate's verdict."""

    t_hat_s: float | None
    plan: InterceptionPlan | None
    strategy: str
    reason: str
    times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    reach: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    margin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    split_ok: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    plans: dict = field(default_factory=dict)    # candidate index -> (ok, status, speed at impact)
    limits_label: str = ""                      # which limit set settled it ("margin", "full limits")
    planned_at_s: float | None = None           # the instant ``plan`` was made from
    steps: int = 0                              # scan steps (ticks) it took
    reachable_found: bool = False               # some candidate passed the split search

    @cached_property
    def candidates(self) -> tuple[Candidate, ...]:
        out = []
        for i in range(len(self.times_s)):
            p = self.plans.get(i)
            reach = bool(self.reach[i])
            if p is not None:
                ok, status, speed = p
            else:
                ok = bool(self.split_ok[i])
                status = ("screened out" if not reach else
                          "reachable (split found)" if ok else "no effort split reaches it")
                speed = float("nan")
            out.append(Candidate(float(self.times_s[i]), tuple(map(float, self.positions[i])), reach, p is not None,
                                 ok, status, float(self.margin[i]), speed))
        return tuple(out)

    @property
    def feasible_times(self) -> list[float]:
        return [c.t_s for c in self.candidates if c.feasible]


def candidate_times(now_s: float, predict: Predictor, floor_height_m: float, step_s: float, min_lead_s: float,
                    horizon_s: float = 3.0) -> tuple[np.ndarray, np.ndarray]:
    """Times [s] from now+min_lead until the predicted ball falls below the floor height, and positions.

    The prediction is asked for 1 s at a time (a throw seldom has more left), up to ``horizon_s``.
    """
    if not (math.isfinite(now_s) and step_s > 0 and horizon_s > 0 and min_lead_s >= 0):
        raise ValueError("candidate_times: now_s finite, step_s > 0, horizon_s > 0, min_lead_s >= 0")
    times = now_s + min_lead_s + np.arange(0.0, horizon_s, step_s)
    chunk = max(1, int(round(1.0 / step_s)))
    n = 0
    while True:
        n = min(len(times), n + chunk)
        pos = np.asarray(predict(times[:n]), dtype=float).reshape(-1, 3)
        below = np.flatnonzero(pos[:, 2] < floor_height_m)
        if below.size or n == len(times):
            end = int(below[0]) if below.size else n
            return times[:end], pos[:end]


def screen(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray, dt_s: np.ndarray, targets: np.ndarray,
           limits: VehicleLimits) -> tuple[np.ndarray, np.ndarray]:
    """Vectorised necessary check: (reachable mask, normalised margin) for targets at dt_s from now
    (:func:`gcs.planning.reach_screen`, one compiled loop)."""
    return reach_screen(p0, v0, a0, dt_s, targets, limits)


def _check_candidates(times_s: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    times_s = np.asarray(times_s, dtype=float).ravel()
    positions = np.asarray(positions, dtype=float).reshape(-1, 3)
    if len(times_s) != len(positions):
        raise ValueError("times_s and positions must have the same length")
    if not (np.all(np.isfinite(times_s)) and np.all(np.isfinite(positions))):
        raise ValueError("times_s and positions must be finite")
    return times_s, positions


class TimingScan:
    """The interception-time choice as a sequence of bounded steps (pure: the caller owns the tick).

    ``stages`` are (label, limits) tried in order: a stage is used only when the
    ones before it found nothing flyable. Call :meth:`step` once per tick with
    the current time and vehicle state (p0, v0, a0 at ``now_s``) until it
    returns a :class:`TimingChoice` (``t_hat_s`` None: nothing feasible, with
    the reason).
    """

    def __init__(self, strategy: str, stages: Sequence[tuple[str, VehicleLimits]], volume: Volume | None,
                 plan_criterion: str = "min_time_to_rest", max_tries: int = 8, speed_samples: int = 5,
                 nearest_to_s: float | None = None, fallback_each: bool = False,
                 window_fraction: float = 0.5, rescreen_moved_m: float = math.inf, max_rescreens: int = 3) -> None:
        if strategy not in STRATEGIES:
            raise ValueError(f"strategy must be one of {STRATEGIES}, got {strategy!r}")
        if not 0.0 <= window_fraction <= 1.0:
            raise ValueError(f"window_fraction must be in [0, 1], got {window_fraction!r}")
        self.window_fraction = window_fraction  # middle: where in the feasible range (0.5 its middle)
        if not stages:
            raise ValueError("TimingScan needs at least one (label, limits) stage")
        if max_tries < 1 or speed_samples < 2:
            raise ValueError("max_tries >= 1 and speed_samples >= 2")
        if not rescreen_moved_m > 0.0 or max_rescreens < 0:
            raise ValueError(f"rescreen_moved_m must be > 0 and max_rescreens >= 0, got {rescreen_moved_m!r}, "
                             f"{max_rescreens!r}")
        # a candidate whose fresh prediction moved this far [m] from the one the screen judged: the screen is stale
        # (a young track's drag estimate moves the predicted ball tens of cm a tick), and the scan starts again
        # from its first stage on fresh predictions, at most max_rescreens times
        self.rescreen_moved_m = float(rescreen_moved_m)
        self.max_rescreens = int(max_rescreens)
        self.rescreens = 0
        self.strategy = strategy
        self.nearest_to_s = nearest_to_s  # a re-choice: the feasible time nearest this one [s] (strategy aside)
        self._by_speed = strategy == "lowest_speed" and nearest_to_s is None  # plans spread, the slowest wins
        self.stages = list(stages)
        self.volume = volume
        self.criterion = plan_criterion
        self.max_tries = int(max_tries)
        self.speed_samples = int(speed_samples)
        self.steps = 0
        self.evaluations = 0  # search evaluations of the plans made so far (their cost: a failing plan 60-200)
        self.result: TimingChoice | None = None
        self._times: np.ndarray | None = None
        self._pos = np.zeros((0, 3))
        self._reach: dict[int, np.ndarray] = {}    # per stage: passed the reachable-set screen
        self._margin: dict[int, np.ndarray] = {}   # per stage: normalised margin to the reach bounds
        self._stage = 0
        self._split: np.ndarray | None = None       # split_feasible of the current stage
        self._queue: list[int] = []                  # candidates still to plan in this stage
        self._tried: set[int] = set()                # candidates planned in this stage
        self._plans: dict[int, tuple[bool, str, float]] = {}  # latest plan verdict per candidate (plots)
        self._spacing = 0                            # lowest_speed: refinement spacing [candidates]
        self._best: tuple | None = None              # lowest_speed: (index, plan, planned at, speed)
        self._reachable_found = False
        self._reasons: list[str] = []
        # fallback_each: a candidate that failed with stage k is planned next with stage k + 1
        self._fallback_each = bool(fallback_each) and not self._by_speed
        self._fallback: int | None = None            # candidate to plan with the next stage, next step
        self._tried_at: dict[int, set[int]] = {}     # stage -> candidates planned with it (as a fallback too)

    # ------------------------------------------------------------------ input

    def set_candidates(self, times_s: np.ndarray, positions: np.ndarray) -> None:
        """Fix the candidates (absolute times [s], predicted ball positions [m]) before the first step."""
        self._times, self._pos = _check_candidates(times_s, positions)

    @property
    def done(self) -> bool:
        return self.result is not None

    @property
    def next_step(self) -> str:
        """What the next step does: "candidates" (with the screen and split search), "split", "plan" or "done"."""
        if self.result is not None:
            return "done"
        if self._times is None:
            return "candidates"
        return "split" if self._split is None else "plan"

    # ------------------------------------------------------------------ steps

    def step(self, now_s: float, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray,
             predict: Predictor | None = None, floor_height_m: float | None = None, candidate_step_s: float = 0.01,
             min_lead_s: float = 0.05) -> TimingChoice | None:
        """One bounded part of the scan. Without candidates yet, ``predict`` makes them from ``now_s``."""
        if self.result is not None:
            return self.result
        self.steps += 1
        p0, v0, a0 = (np.asarray(x, dtype=float) for x in (p0, v0, a0))
        if self._times is None:
            if predict is None or floor_height_m is None:
                raise ValueError("TimingScan.step: no candidates; pass predict and floor_height_m")
            self.set_candidates(*candidate_times(now_s, predict, floor_height_m, candidate_step_s, min_lead_s))
            if not np.any(self._times > now_s):
                return self._finish(None, None, "no candidate time ahead", now_s)
            # the screen and split search follow in the same step: both together cost less than one plan
        if self._split is None:
            return self._split_step(now_s, p0, v0, a0)
        return self._plan_step(now_s, p0, v0, a0, predict)

    def _split_step(self, now_s, p0, v0, a0) -> TimingChoice | None:
        """The reachable-set screen and the split search of the current stage."""
        assert self._times is not None
        label, lim = self.stages[self._stage]
        dt = self._times - now_s
        ahead = dt > 0.0
        if not np.any(ahead):
            return self._finish(None, None, "no candidate time ahead", now_s)
        ok, margin = screen(p0, v0, a0, np.maximum(dt, 0.0), self._pos, lim)
        self._reach[self._stage], self._margin[self._stage] = ok & ahead, margin
        idx = np.flatnonzero(ok & ahead)
        split = np.zeros(len(dt), dtype=bool)
        done_here = self._tried_at.get(self._stage, set())  # planned with this stage already, as fallbacks
        if idx.size:
            split[idx] = split_feasible(p0, v0, a0, dt[idx], self._pos[idx], lim)
        self._split = split
        feas = np.flatnonzero(split)
        if feas.size:
            self._reachable_found = True
            self._queue = [i for i in self._order(feas) if i not in done_here]
            self._tried = set(done_here) & set(feas.tolist())
            return self._stage_goes_on(now_s)
        self._reasons.append(f"{label}: " + ("outside the reachable set" if not idx.size
                                             else "no effort split reaches it"))
        return self._next_stage(now_s)

    def _order(self, feas: np.ndarray) -> list[int]:
        """Candidates to plan, most preferred first (for lowest_speed: the first spread sample)."""
        t = self._times
        assert t is not None
        if self.nearest_to_s is not None or self.strategy == "middle":
            # nearest an anchor: the time being flown (a re-choice), else the middle of the feasible range
            # (or the point window_fraction along it)
            lo, hi = t[feas[0]], t[feas[-1]]
            anchor = self.nearest_to_s if self.nearest_to_s is not None else lo + self.window_fraction * (hi - lo)
            return sorted(feas.tolist(), key=lambda i: (abs(t[i] - anchor), i))
        if self.strategy == "earliest":
            return feas.tolist()
        if self.strategy == "largest_margin":
            m = self._margin[self._stage]
            return sorted(feas.tolist(), key=lambda i: (-m[i], i))
        n = min(self.speed_samples, feas.size)
        pick = np.unique(np.round(np.linspace(0, feas.size - 1, n)).astype(int))
        self._spacing = max(1, int(round((feas[-1] - feas[0]) / max(n - 1, 1))))
        self._best = None
        return [int(feas[j]) for j in pick]

    def _next_stage(self, now_s: float) -> TimingChoice | None:
        self._stage += 1
        self._split = None
        self._queue = []
        if self._stage < len(self.stages):
            return None
        counts: dict[str, int] = {}
        for r in self._reasons:
            counts[r] = counts.get(r, 0) + 1
        why = "; ".join(r + (f" (x{n})" if n > 1 else "") for r, n in counts.items()) or "nothing flyable"
        if self.rescreens:
            why += f" (on fresh predictions: screened again {self.rescreens}x as the prediction moved)"
        return self._finish(None, None, "no feasible interception time: " + why, now_s)

    def _target(self, i: int, predict: Predictor | None) -> np.ndarray:
        """Candidate ``i``'s ball position: the fresh prediction, else the one it was screened on [m]."""
        assert self._times is not None
        if predict is None:
            return self._pos[i]
        return np.asarray(predict(np.array([self._times[i]])), dtype=float).reshape(3)

    def _stale(self, i: int, target: np.ndarray) -> bool:
        """Whether candidate ``i``'s screen is stale: its fresh prediction moved past rescreen_moved_m, with
        a re-screen left."""
        return (self.rescreens < self.max_rescreens
                and float(np.linalg.norm(target - self._pos[i])) > self.rescreen_moved_m)

    def _rescreen(self, now_s, p0, v0, a0, predict: Predictor) -> TimingChoice | None:
        """The scan again from its first stage, the same candidate times on fresh predictions: what was
        screened and planned on the old ones is forgotten (the plot's verdicts stay, overwritten as
        candidates are planned again)."""
        assert self._times is not None
        self.rescreens += 1
        self._pos = np.asarray(predict(self._times), dtype=float).reshape(-1, 3).copy()
        self._stage = 0
        self._split = None
        self._queue, self._tried, self._tried_at = [], set(), {}
        self._fallback, self._best = None, None
        self._reasons = []
        return self._split_step(now_s, p0, v0, a0)

    def _plan(self, i: int, stage: int, now_s, p0, v0, a0, target: np.ndarray) -> InterceptionPlan:
        """Candidate ``i`` planned from (p0, v0, a0) at ``now_s`` to ``target`` with ``stage``'s limits; its
        verdict kept."""
        assert self._times is not None
        label, lim = self.stages[stage]
        dt = float(self._times[i] - now_s)
        plan = plan_interception_with_stop(p0, v0, a0, target, dt, lim, self.volume, self.criterion)
        self.evaluations += plan.n_candidates
        self._tried_at.setdefault(stage, set()).add(i)
        speed = float(np.linalg.norm(plan.sample(dt)[1])) if plan.ok else float("nan")
        self._plans[i] = (plan.ok, plan.status.value, speed)
        if not plan.ok:
            self._reasons.append(f"{label}: {plan.reason.split(':')[0]}")
        return plan

    def _plan_step(self, now_s, p0, v0, a0, predict) -> TimingChoice | None:
        assert self._times is not None
        label = self.stages[self._stage][0]
        nxt = self._stage + 1
        j, self._fallback = self._fallback, None
        if j is not None and self._times[j] > now_s:
            target = self._target(j, predict)
            if predict is not None and self._stale(j, target):
                return self._rescreen(now_s, p0, v0, a0, predict)
            plan = self._plan(j, nxt, now_s, p0, v0, a0, target)
            if plan.ok:
                return self._finish(j, plan, self._why(j, now_s, self.stages[nxt][0], nxt), now_s, nxt)
            return self._stage_goes_on(now_s)
        i = self._pop_live(now_s)
        if i is not None:
            target = self._target(i, predict)
            if predict is not None and self._stale(i, target):
                return self._rescreen(now_s, p0, v0, a0, predict)
            plan = self._plan(i, self._stage, now_s, p0, v0, a0, target)
            self._tried.add(i)
            if not plan.ok:
                if self._fallback_each and nxt < len(self.stages) and i not in self._tried_at.get(nxt, ()):
                    self._fallback = i
                    return None
            elif not self._by_speed:
                return self._finish(i, plan, self._why(i, now_s, label), now_s)
            elif self._best is None or self._plans[i][2] < self._best[3]:
                self._best = (i, plan, now_s, self._plans[i][2])
        if self._by_speed:
            return self._refine_speed(now_s, label)
        return self._stage_goes_on(now_s)

    def _stage_goes_on(self, now_s: float) -> TimingChoice | None:
        """None while the stage has candidates to plan and tries left, else the next stage (or the end)."""
        if self._queue and len(self._tried) < self.max_tries:
            return None
        return self._next_stage(now_s)

    def _pop_live(self, now_s: float) -> int | None:
        assert self._times is not None
        while self._queue:
            i = self._queue.pop(0)
            if self._times[i] > now_s and i not in self._tried:
                return i
        return None

    def _refine_speed(self, now_s: float, label: str) -> TimingChoice | None:
        """lowest_speed: after the spread sample, plan the neighbours of the slowest at half the spacing."""
        if self._queue:
            return None
        if self._best is None:
            return self._next_stage(now_s)
        split = self._split
        assert split is not None
        best = self._best[0]
        while self._spacing > 1 and not self._queue:
            self._spacing //= 2
            self._queue = [j for j in (best - self._spacing, best + self._spacing)
                           if 0 <= j < len(split) and split[j] and j not in self._tried]
        if self._queue:
            return None
        i, plan, t_plan, _ = self._best
        return self._finish(i, plan, self._why(i, t_plan, label), t_plan)

    def _why(self, i: int, now_s: float, label: str, stage: int | None = None) -> str:
        assert self._times is not None and self._split is not None
        feas = np.flatnonzero(self._split)
        t = self._times
        extra = "" if (self._stage if stage is None else stage) == 0 else f" (only at {label}: no margin)"
        return (f"{self.strategy}: t_hat {t[i] - now_s:.3f} s ahead, feasible {t[feas[0]] - now_s:.3f}.."
                f"{t[feas[-1]] - now_s:.3f} s{extra}")

    def _finish(self, i: int | None, plan: InterceptionPlan | None, reason: str, now_s: float,
                stage: int | None = None) -> TimingChoice:
        times = self._times if self._times is not None else np.zeros(0)
        stage = min(self._stage if stage is None else stage, len(self.stages) - 1)
        screened = stage if stage in self._reach else min(self._stage, len(self.stages) - 1)  # a fallback's stage
        n = len(times)
        self.result = TimingChoice(
            None if i is None else float(times[i]), plan, self.strategy, reason, times, self._pos,
            self._reach.get(screened, np.zeros(n, bool)), self._margin.get(screened, np.full(n, np.nan)),
            self._split if self._split is not None else np.zeros(n, bool), dict(self._plans),
            self.stages[stage][0] if i is not None else "", now_s if plan is not None else None, self.steps,
            self._reachable_found)
        return self.result


def choose_interception_time(now_s: float, p0: np.ndarray, v0: np.ndarray, a0: np.ndarray,
                             times_s: np.ndarray, positions: np.ndarray, limits: VehicleLimits,
                             volume: Volume | None, strategy: str = "middle",
                             plan_criterion: str = "min_time_to_rest", window_fraction: float = 0.5) -> TimingChoice:
    """Fix the interception time among ``times_s`` (absolute) with predicted ball ``positions``.

    The whole scan at one instant (the vehicle state p0, v0, a0 is at ``now_s``).
    """
    scan = TimingScan(strategy, [("limits", limits)], volume, plan_criterion, window_fraction=window_fraction)
    scan.set_candidates(times_s, positions)
    while True:
        out = scan.step(now_s, p0, v0, a0)
        if out is not None:
            return out
