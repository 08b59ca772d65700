"""Which balls, in what order, at what times: the chain choice and how it degrades (pure).

Several balls are in the air, each with its candidate interception times (its predicted path until
it falls below the floor height, as for one ball, :mod:`gcs.mission.timing`). The choice is made
together, in this order of preference:

1. every ball already being intercepted (``BallWindow.committed_t_s``: its time is fixed, as one
   ball's is once chosen) stays in the chain unless no chain with it flies: only then is it dropped,
   with the reason;
2. the number of balls caught;
3. the chain's margin, then its time to rest (:class:`gcs.planning.chain.ChainScore`).

Subsets are tried largest first. A ball whose candidates are all out of the reach of every effort
split from the vehicle's state now (:func:`gcs.planning.reach_screen`, a necessary condition: no
maneuver, chained or not, is at a point it cannot reach) is left out at once. For each subset the
order follows from the times; the times are searched by coordinate sweeps over each ball's
candidates (``MAX_TIMES`` of them spread over its reachable ones, the middle first), each chain
planned cheaply (one chain at the gain search's starting gains, the stop not checked), and the
best ``FINALISTS`` are planned in full (:func:`gcs.planning.chain.plan_chain`: the gains searched,
the stop checked), best first, until one flies. What is dropped is said: every ball left out gets one reason.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from typing import Any, Generator, Sequence

import numpy as np

from gcs.planning import VehicleLimits, Volume
from gcs.planning.batch import reach_screen_batch
from gcs.planning.chain import (START_GAIN, ChainPlan, ChainScore, ChainScorer, Interception, SearchWork,
                                plan_chain_steps, run_steps)

__all__ = ["BallWindow", "ChainChoice", "choose_chain", "choose_chain_steps", "ChoiceSteps", "MAX_TIMES", "MIN_GAP_S",
           "SWEEPS", "FINALISTS"]

MAX_TIMES = 5
"""Candidate times per ball the time search looks at (spread over its reachable candidates)."""
MIN_GAP_S = 0.1
"""Two interceptions at least this far apart [s] (closer, one plan would hit both or neither)."""
SWEEPS = 2
"""Coordinate sweeps over the balls' times."""
FINALISTS = 3
"""Chains planned in full (gains searched, stop checked), best first, until one flies."""


@dataclass(frozen=True, eq=False)
class BallWindow:
    """One ball in the air: its candidate interception times ``times_s`` [s, absolute] and predicted
    positions ``positions_m`` [m, (n, 3)]; ``committed_t_s`` [s]: the time it is being intercepted at
    (None: not yet), which its candidates must include."""

    ball_id: str
    times_s: np.ndarray
    positions_m: np.ndarray
    committed_t_s: float | None = None

    def __post_init__(self) -> None:
        t = np.asarray(self.times_s, dtype=float).ravel()
        p = np.asarray(self.positions_m, dtype=float).reshape(-1, 3)
        # the arrays' own .all() and .any(): np.all, np.diff cost twice as much, in every detection tick
        if len(t) != len(p) or not (np.isfinite(t).all() and np.isfinite(p).all()):
            raise ValueError(f"ball {self.ball_id}: times_s and positions_m must be finite and of one length")
        if not (t[1:] > t[:-1]).all():
            raise ValueError(f"ball {self.ball_id}: times_s must increase")
        if self.committed_t_s is not None and not (np.abs(t - self.committed_t_s) < 1e-9).any():
            raise ValueError(f"ball {self.ball_id}: committed_t_s {self.committed_t_s} is not one of its times")
        object.__setattr__(self, "times_s", t)
        object.__setattr__(self, "positions_m", p)

    @property
    def committed(self) -> bool:
        return self.committed_t_s is not None


@dataclass(frozen=True, eq=False)
class ChainChoice:
    """The chosen chain: ``plan`` (None when no ball can be caught), the balls in interception
    order with their times [s, absolute], every ball left out with its reason, and why."""

    plan: ChainPlan | None
    order: tuple[str, ...]
    times_s: tuple[float, ...]
    dropped: tuple[tuple[str, str], ...]
    reason: str
    planned_at_s: float
    chains_planned: int = 0
    subsets: tuple[tuple[tuple[str, ...], str], ...] = field(default=())
    """Every subset tried, largest first, and what became of it (for logs)."""

    @property
    def ok(self) -> bool:
        return self.plan is not None and self.plan.ok

    def reason_for(self, ball_id: str) -> str | None:
        """Why ``ball_id`` was left out (None if it is in the chain)."""
        return dict(self.dropped).get(ball_id)


@dataclass
class _Search:
    """The state of one choice (internal): the problem and what has been planned."""

    now_s: float
    state: tuple[np.ndarray, np.ndarray, np.ndarray]
    limits: VehicleLimits
    volume: Volume | None
    criterion: str
    chains: int = 0
    plans: dict = field(default_factory=dict)
    scores: dict = field(default_factory=dict)
    work: SearchWork = field(default_factory=SearchWork)
    """The search evaluations of every chain planned or scored (the caller's, when it gave one)."""
    scorer: ChainScorer = field(init=False)
    """The cheap chains' scorer: the state, limits and volume checked once a choice."""
    scored_ahead: dict = field(default_factory=dict)
    """Cheap chains scored ahead (:meth:`score_ahead`): key -> (score, search evaluations), each taken, and
    counted, by :meth:`cheap_score`."""

    def __post_init__(self) -> None:
        self.scorer = ChainScorer(*self.state, self.limits, self.volume, self.criterion, self.work)

    def chain(self, picks: Sequence[tuple[BallWindow, int]]) -> ChoiceSteps:
        """The chain through the picked candidates (ball, candidate index), in time order, planned in
        full: the steps of its gain search and its stop (yielding True each); kept."""
        key = tuple((b.ball_id, i) for b, i in picks)
        if key in self.plans:
            return self.plans[key]
        self.chains += 1
        steps = plan_chain_steps(*self.state, self._items(picks), self.limits, self.volume, self.criterion,
                                 work=self.work)
        while True:
            try:
                next(steps)
            except StopIteration as done:
                plan = done.value
                break
            yield True
        self.plans[key] = plan
        return plan

    def cheap_score(self, picks: Sequence[tuple[BallWindow, int]]) -> ChoiceSteps:
        """The score of the chain through ``picks`` at the gain search's starting gains, the stop not
        checked: one step (yielding False)."""
        key = tuple((b.ball_id, i) for b, i in picks)
        if key in self.scores:
            return self.scores[key]
        self.chains += 1
        ahead = self.scored_ahead.pop(key, None)
        if ahead is not None:
            score = ahead[0]
            self.work.evaluations += ahead[1]
        else:
            targets = np.array([b.positions_m[i] for b, i in picks])
            ts = [float(b.times_s[i] - self.now_s) for b, i in picks]
            gaps = np.array([b - a for a, b in zip(ts, ts[1:])]).reshape(-1, 1)  # [s]; np.diff costs more
            frames = START_GAIN * (targets[1:] - targets[:-1]) / gaps
            score = self.scorer.score(targets, ts, frames)
        yield False
        self.scores[key] = score
        return score

    def score_ahead(self, chains: Sequence[Sequence[tuple[BallWindow, int]]]) -> None:
        """Score the cheap chains ``chains`` (picks in time order, of one length) not scored yet in one
        compiled call (:meth:`ChainScorer.score_many`), each kept for :meth:`cheap_score`: a time sweep's
        row at once, its Python paid once. Each chain still counts as a step, with its own search
        evaluations, where cheap_score takes it, so the choice's steps and work per tick are the same."""
        todo = {}
        for picks in chains:
            key = tuple((b.ball_id, i) for b, i in picks)
            if key not in self.scores and key not in self.scored_ahead:
                todo[key] = picks
        if len(todo) < 2 or len(next(iter(todo.values()))) < 2:
            return  # one chain (or chains of one interception): cheap_score's own call
        rows = list(todo.values())
        targets = np.array([[b.positions_m[i] for b, i in picks] for picks in rows])  # (m, n, 3) [m]
        ts = np.array([[b.times_s[i] for b, i in picks] for picks in rows]) - self.now_s  # (m, n) [s]
        gaps = (ts[:, 1:] - ts[:, :-1])[:, :, None]
        frames = START_GAIN * (targets[:, 1:] - targets[:, :-1]) / gaps  # cheap_score's, chain by chain
        for key, scored in zip(todo, self.scorer.score_many(targets, ts, frames)):
            self.scored_ahead[key] = scored

    def _items(self, picks: Sequence[tuple[BallWindow, int]]) -> list[Interception]:
        return [Interception(tuple(b.positions_m[i]), float(b.times_s[i] - self.now_s), b.ball_id) for b, i in picks]


def _spread(idx: np.ndarray, n: int) -> list[int]:
    """Up to n of the indices ``idx``, spread evenly, the middle one first."""
    if len(idx) <= n:
        picked = list(idx)
    else:
        # np.linspace(0, 1, n)'s points without its cost (i * step, the last one 1; 0 alone for n = 1)
        qs = [i * (1.0 / (n - 1)) if i < n - 1 else 1.0 for i in range(n)] if n > 1 else [0.0]
        picked = [int(idx[int(round(q * (len(idx) - 1)))]) for q in qs]
    mid = int(idx[len(idx) // 2])
    out = [mid] + [i for i in dict.fromkeys(int(x) for x in picked) if i != mid]
    return out


def _times_for(search: _Search, ball: BallWindow) -> list[int]:
    """The candidate indices of ``ball`` the time search uses: its committed time alone, or up to
    MAX_TIMES of those within the reach of some split from the state now (none: unreachable)."""
    if ball.committed_t_s is not None:
        return [int(np.argmin(np.abs(ball.times_s - ball.committed_t_s)))]
    dt = ball.times_s - search.now_s
    live = np.flatnonzero(dt >= 0.0)
    if live.size == 0:
        return []
    # reach_screen's compiled loop on inputs checked already (the state by the scorer, the ball by BallWindow)
    ok, _ = reach_screen_batch(search.scorer.start.st0, dt[live], ball.positions_m[live], *search.limits.reach_box)
    return _spread(live[ok], MAX_TIMES) if ok.any() else []


def _ordered(picks: Sequence[tuple[BallWindow, int]]) -> list[tuple[BallWindow, int]] | None:
    """The picks in time order, or None if two are closer than MIN_GAP_S."""
    out = sorted(picks, key=lambda bi: bi[0].times_s[bi[1]])
    ts = [b.times_s[i] for b, i in out]
    if any(t2 - t1 < MIN_GAP_S for t1, t2 in zip(ts, ts[1:])):
        return None
    return out


_NONE = ChainScore(-1, -math.inf, -math.inf)


ChoiceSteps = Generator[bool, None, Any]
"""A choice made step by step: it yields after every chain evaluation (a cheap chain is one, False; a
chain planned in full yields True after each evaluation of its gain search and its stop check) and
returns its result; :func:`choose_chain_steps` spreads a choice over ticks this way, each step about
the same cost (:data:`gcs.planning.chain.PlanSteps`), but for a time sweep's row of cheap chains: they
are scored together in the row's first step (:meth:`_Search.score_ahead`), the same chains and the same
work counted step by step, so a tick that starts a row pays for it at once (the choice's first tick:
its start and its first row, five chains, in one compiled call)."""


def _best_times(search: _Search, subset: Sequence[BallWindow], options: dict[str, list[int]]) -> ChoiceSteps:
    """Coordinate sweeps over the balls' candidate times (cheap chains); every ordered pick planned,
    best first (the generator's return value)."""
    current = {b.ball_id: options[b.ball_id][0] for b in subset}
    seen: dict[tuple, tuple[ChainScore, list[tuple[BallWindow, int]]]] = {}

    def score(choice: dict[str, int]) -> ChoiceSteps:
        picks = _ordered([(b, choice[b.ball_id]) for b in subset])
        if picks is None:
            return _NONE
        key = tuple((b.ball_id, i) for b, i in picks)
        if key not in seen:
            seen[key] = ((yield from search.cheap_score(picks)), picks)
        return seen[key][0]

    def row(b: BallWindow) -> list[list[tuple[BallWindow, int]]]:  # b's sweep: its options, the others at current
        picked = (_ordered([(x, i if x is b else current[x.ball_id]) for x in subset]) for i in options[b.ball_id])
        return [p for p in picked if p is not None]

    # a start in time order: each ball's middle candidate may not be; take, ball by ball in the order
    # of their middles, the first option after the previous ball's time
    first = sorted(subset, key=lambda b: b.times_s[options[b.ball_id][0]])
    t_prev = -math.inf
    for b in first:
        after = [i for i in options[b.ball_id] if b.times_s[i] >= t_prev + MIN_GAP_S]
        if after:
            current[b.ball_id] = after[0] if b.committed else min(after, key=lambda i: abs(i - options[b.ball_id][0]))
            t_prev = b.times_s[current[b.ball_id]]
    swept = [b for b in subset if not b.committed and len(options[b.ball_id]) >= 2]
    if swept:  # the first sweep's first row holds the start: scored with it
        search.score_ahead(row(swept[0]))
    yield from score(current)
    for _ in range(SWEEPS if len(subset) > 1 else 1):
        for b in swept:
            search.score_ahead(row(b))
            best_i, best_s = current[b.ball_id], (yield from score(current))
            for i in options[b.ball_id]:
                s = yield from score({**current, b.ball_id: i})
                if s > best_s:
                    best_i, best_s = i, s
            current[b.ball_id] = best_i
    return sorted(seen.values(), key=lambda sp: sp[0], reverse=True)


def choose_chain(now_s: float, p0: Any, v0: Any, a0: Any, balls: Sequence[BallWindow], limits: VehicleLimits,
                 volume: Volume | None = None, criterion: str = "middle") -> ChainChoice:
    """Choose the balls, their order and their times, and plan the chain (see the module docstring).

    ``now_s``: the planning instant [s, absolute, the clock of the balls' times]; p0, v0, a0 the
    vehicle's state then [m, m/s, m/s^2]. Balls with duplicate ids are a ValueError.
    """
    return run_steps(choose_chain_steps(now_s, p0, v0, a0, balls, limits, volume, criterion))


def choose_chain_steps(now_s: float, p0: Any, v0: Any, a0: Any, balls: Sequence[BallWindow],
                       limits: VehicleLimits, volume: Volume | None = None, criterion: str = "middle",
                       work: SearchWork | None = None) -> ChoiceSteps:
    """:func:`choose_chain` a step at a time (:data:`ChoiceSteps`): a generator that returns the
    :class:`ChainChoice`, the same as choose_chain's; the controller spreads a choice over ticks with it.
    ``work``, given, is added the search evaluations of every chain planned (the controller's budget
    per tick counts them)."""
    ids = [b.ball_id for b in balls]
    if len(set(ids)) != len(ids):
        raise ValueError(f"ball ids must be unique, got {ids}")
    state = tuple(np.asarray(x, dtype=float).reshape(3) for x in (p0, v0, a0))
    search = _Search(float(now_s), state, limits, volume, criterion,  # type: ignore[arg-type]
                     work=SearchWork() if work is None else work)
    options = {b.ball_id: _times_for(search, b) for b in balls}
    dropped: dict[str, str] = {b.ball_id: "no candidate time within reach of the vehicle (every effort split)"
                               for b in balls if not options[b.ball_id]}
    live = [b for b in balls if options[b.ball_id]]
    committed = [b for b in live if b.committed]
    tried: list[tuple[tuple[str, ...], str]] = []
    failure_of: dict[frozenset, str] = {}
    subsets = [sub for size in range(len(live), 0, -1) for sub in itertools.combinations(live, size)]
    # preference: the most balls being intercepted kept, then the most balls; then the chain's score
    groups = itertools.groupby(sorted(subsets, key=lambda sub: (-sum(b.committed for b in sub), -len(sub))),
                               key=lambda sub: (sum(b.committed for b in sub), len(sub)))
    for _, group in groups:
        found = None
        for subset in group:
            names = tuple(b.ball_id for b in subset)
            plan, picks = yield from _plan_subset(search, subset, options, failure_of)
            why = plan.reason if plan is not None else f"no chain flies: {failure_of[frozenset(names)]}"
            tried.append((names, why))
            if plan is not None and (found is None or plan.score > found[0].score):
                found = (plan, picks)
        if found is not None:
            return _choice(search, found[0], found[1], balls, dropped, failure_of, committed, tried)
    return ChainChoice(None, (), (), tuple((b.ball_id, dropped.get(b.ball_id) or _why_out(b, (), failure_of))
                                           for b in balls), "no ball can be caught", search.now_s, search.chains,
                       tuple(tried))


def _plan_subset(search: _Search, subset: Sequence[BallWindow], options: dict[str, list[int]],
                 failure_of: dict[frozenset, str]) -> ChoiceSteps:
    """The best flyable chain through ``subset`` (times searched cheaply, then up to FINALISTS planned in
    full, best first), or (None, None) with the reason kept in ``failure_of`` (the generator's return value)."""
    names = frozenset(b.ball_id for b in subset)
    ranked = yield from _best_times(search, subset, options)
    first_reason = None
    for _, cand in ranked[:FINALISTS]:
        full = yield from search.chain(cand)
        if full.ok:
            return full, cand
        first_reason = first_reason or full.reason
    failure_of[names] = first_reason or f"no candidate times {MIN_GAP_S:.2f} s apart in order"
    return None, None


def _why_out(ball: BallWindow, kept: Sequence[str], failure_of: dict[frozenset, str]) -> str:
    """Why ``ball`` is not in the chain of ``kept``: the failure of the chain with it added, or alone."""
    with_it = failure_of.get(frozenset((*kept, ball.ball_id)))
    if with_it is not None:
        return (f"{'being intercepted, ' if ball.committed else ''}no chain with "
                f"{', '.join((*kept, ball.ball_id))} flies: {with_it}")
    alone = failure_of.get(frozenset((ball.ball_id,)))
    if alone is not None:
        return f"not catchable alone: {alone}"
    return "a chain without it catches as many balls and scores better"


def _choice(search: _Search, plan: ChainPlan, picks: Sequence[tuple[BallWindow, int]], balls: Sequence[BallWindow],
            dropped: dict[str, str], failure_of: dict[frozenset, str], committed: Sequence[BallWindow],
            tried: list) -> ChainChoice:
    order = tuple(b.ball_id for b, _ in picks)
    for b in balls:
        if b.ball_id not in order and b.ball_id not in dropped:
            dropped[b.ball_id] = _why_out(b, order, failure_of)
    lost = [c.ball_id for c in committed if c.ball_id not in order]
    reason = f"chain of {len(order)} ({', '.join(order)}): {plan.reason}"
    if lost:
        reason += f"; dropped {', '.join(lost)} although being intercepted: no chain with it flies"
    return ChainChoice(plan, order, tuple(float(b.times_s[i]) for b, i in picks),
                       tuple((b.ball_id, dropped[b.ball_id]) for b in balls if b.ball_id in dropped), reason,
                       search.now_s, search.chains, tuple(tried))
