"""Several balls in the air: one throw lifecycle per ball estimator, and the chained interception.

With one ball source (one estimator) nothing here runs: the controller is the single-ball one, tick
for tick. With several (``ball_markers.max_balls``, a list in ``natnet.ball_body``) each estimator
has its own lifecycle (:class:`gcs.mission.throw.ThrowTracker`, throw ids in one sequence), and
the single-ball code works on one of them at a time, the *focus*: the throw it judges and
intercepts. The focus moves to another ball in flight once its own throw is neither judged nor
intercepted (it ended, or was refused for good).

While the focus is intercepted, a ball newly detected in another lifecycle (the single-ball
detection rule: above ``mission.detect_height_m``, its estimate ready) is judged together with
it: :func:`gcs.mission.chain_choice.choose_chain` (docs/multi_interception.md), the focus ball at
its fixed time, the new ball over its candidate times, at the choice's margin limits and, where
that drops a ball, at the full ones. The choice is spread over ticks (``choose_chain_steps``, a
budget of chain evaluations per tick, CHOICE_BUDGET_PER_TICK) from the state of its first tick, while the
focus ball is flown alone; a choice that took more than one tick is replanned from the state now
before it is flown. A chain that keeps the focus ball and catches more is flown:
every tick :func:`gcs.planning.chain.plan_chain` from the vehicle's state with each interception
time fixed (from the last tick's frame gains; the full gain search where that fails), its first
leg flown as the single-ball plan is. When no chain with the fixed times flies, the choice runs
again with the first interception's time fixed and the later ones free (the single-ball code
chooses a time again where its fixed one fails): a ball under interception is dropped only when
no chain with it flies, said in the log and in its throw record (``ThrowRecord.dropped``). When
the first interception time passes, that throw ends (interception passed) and the chain goes on
with the next; the last ball is handed to the single-ball code (its time fixed, as if it had chosen
it), which flies it to the end and recovers. A ball the choice leaves out stays in flight
unhandled: once the focus is free, the single-ball code judges it like any throw.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Sequence

import numpy as np

from gcs.mission.boundary import ThrowRecord, TickInput, TickOutput
from gcs.mission.chain_choice import BallWindow, ChainChoice, ChoiceSteps, choose_chain_steps
from gcs.mission.modes import Mode
from gcs.mission.throw import EndReason, ThrowStatus, ThrowTracker
from gcs.mission.timing import candidate_times
from gcs.planning.chain import ChainPlan, Interception as ChainTarget, SearchWork, plan_chain

if TYPE_CHECKING:
    from gcs.mission.interception import Interception

__all__ = ["ChainItem", "KNOCKED_RADIUS_M", "KNOCKED_WITHIN_S", "MultiBall", "ThrowIds"]

KNOCKED_RADIUS_M = 1.0
KNOCKED_WITHIN_S = 1.0
"""A throw that starts within KNOCKED_RADIUS_M of the vehicle and KNOCKED_WITHIN_S after an interception
time passed is the ball just hit, knocked away (the single-ball lifecycle waits for it to come to rest;
with several lifecycles it would open one of its own): not a new throw. A thrown ball is released
metres away."""


RIDE_HORIZON_S = 0.3
"""A chain that stops flying this close [s] to its first interception may be flown on along its last plan
(MultiBall._ride_last)."""

MOVE_FAILED_LEG_S = (-0.03, 0.03, -0.06, 0.06, -0.1, 0.1)
"""The moves [s] tried for the time of a later interception of a chain that stopped flying, nearest
first (MultiBall._move_later)."""

ALONE_HORIZON_S = 0.25
"""A chain that stopped flying this close [s] to its first interception is not tried again before it
(the single-ball code's best-effort horizon, ``interception.BEST_EFFORT_HORIZON_S``)."""

CHOICE_LEAD_S = 0.1
"""A chain is chosen only while the interception under way is at least this far ahead [s] (a choice
takes a few ticks, and the chain needs time to change what the vehicle does); a ball detected later
is judged by the single-ball code once that interception is done."""

MOVE_FIRST_S = 0.15
"""Where no chain with the time of the ball under way fixed catches the new ball too, its time may
move by up to this [s] for a chain that does (MultiBall._advance)."""

CHOICE_BUDGET_PER_TICK = 6
FIRST_TICK_BUDGET = 5
CONCLUDE_COST = 3
"""A chain choice is spread over ticks: each tick spends up to CHOICE_BUDGET_PER_TICK steps of it
(``ChoiceSteps``: a chain evaluation or a stop check, about 0.08 ms at the median for a chain of two,
0.5 ms at p99), the tick that starts it FIRST_TICK_BUDGET (it has judged the new ball and predicted every
ball's window), and a tick's steps stop once they have made mission.scan_evaluations_per_tick search
evaluations (``SearchWork``: a step's cost follows the 3D searches inside it, under 10 for a flyable
leg, 60-200 for a failing one), as the single-ball scan's do; a choice done in a tick concludes in it
only where CONCLUDE_COST more steps fit and the work is under that bound (its replan from the state now:
a warm chain, three evaluations), else on the next tick. Counted, not timed, so that a lockstep flight
is the same on any machine. Half the budget (3, 1) held the ticks nearer 2 ms but chose later and lost
pairs (docs/multi_interception.md)."""


@dataclass
class PendingChoice:
    """A chain choice under way (mutable, inside the controller only)."""

    windows: tuple[BallWindow, ...]
    keep: str
    """The ball under way (its label)."""
    new: tuple[int, ...]
    """Slots of the balls newly detected."""
    committed_t_s: float | None
    focus_throw: int
    started_s: float
    state: tuple
    """(t [s], p, v, a, volume) the choice plans from: the vehicle at its first tick."""
    steps: ChoiceSteps
    work: SearchWork = field(default_factory=SearchWork)
    """The search evaluations of the choice's steps so far (its budget per tick counts them)."""
    done: ChainChoice | None = None
    """The choice, made in a tick with no room left to conclude it (see CONCLUDE_COST)."""
    best: ChainChoice | None = None
    """The best choice of the stages done (see MultiBall._advance)."""
    stage: int = 0
    ticks: int = 0


class ThrowIds:
    """One sequence of throw ids for several lifecycles."""

    def __init__(self, last: int) -> None:
        self.last = last

    def __call__(self) -> int:
        self.last += 1
        return self.last


@dataclass(frozen=True)
class ChainItem:
    """One interception of the chain flown: the lifecycle (slot) and throw, at ``t_s`` [s, absolute]."""

    slot: int
    throw_id: int
    t_s: float

    @property
    def label(self) -> str:
        return f"throw {self.throw_id}"


class MultiBall:
    """The lifecycles of every ball estimator, the focus, and the chain under way (see the module)."""

    def __init__(self, ic: Interception) -> None:
        self.ic = ic
        self.trackers: list[ThrowTracker] = [ic.tracker]
        """One lifecycle per ball estimator, slot 0 first (slot 0 is the single-ball one)."""
        self.statuses: list[ThrowStatus] = [ic.throw]
        """Each lifecycle's status as of this tick (the focus's: ``ic.throw``)."""
        self.focus = 0
        self.ids: ThrowIds | None = None
        self.alone = False
        """This tick the single-ball code flies the chain's first ball (the chain does not fly now)."""
        self.riding = False
        """The chain does not fly and its last plan is flown on to its first interception (:meth:`_ride_last`)."""
        self.failing: str = ""
        """Why the chain under way does not fly (since the tick it stopped), "" while it flies."""
        self.pending: PendingChoice | None = None
        """A chain choice under way (spread over ticks)."""
        self.chain: list[ChainItem] | None = None
        """The interceptions of the chain flown, in time order (None: no chain)."""
        self.gains: tuple[float, ...] | None = None
        """The frame gains of the last chain flown (the next tick's warm start)."""
        self.last_aim: tuple[int, float, np.ndarray] | None = None
        """(throw id, time [s], point [m]) of the first interception of the last chain that flew (where its
        last plan, flown on by :meth:`_ride_last`, leads)."""
        self.judged: set[int] = set()
        """Throws judged for a chain while another was intercepted (each once)."""
        self.tick_choice = False
        """This tick ran a chain choice."""
        self.counted: set[int] = set()
        """Throws counted as detected (ThrowTally.detected)."""
        self.knocked: set[int] = set()
        """Throws that are a ball just hit, knocked away (never judged)."""
        self.passed_s = -float("inf")
        """The last time an interception time passed [s]."""
        self.choices = 0

    def count_detection(self, tid: int) -> int:
        """1 the first time throw ``tid`` is detected, else 0 (a ball judged for a chain and left out
        is detected again by the single-ball code: one throw, counted once)."""
        if tid in self.counted:
            return 0
        self.counted.add(tid)
        return 1

    @property
    def several(self) -> bool:
        return len(self.trackers) > 1

    def others_in_flight(self) -> bool:
        """A throw other than the focus's is in flight (and is not a ball knocked away)."""
        return any(st.in_flight and st.throw_id not in self.knocked
                   for k, st in enumerate(self.statuses) if k != self.focus)

    def status(self, slot: int) -> ThrowStatus:
        return self.ic.throw if slot == self.focus else self.statuses[slot]

    def in_flight(self) -> tuple[ThrowStatus, ...]:
        """Every lifecycle's status, slot by slot (for the tick's output)."""
        return tuple(self.status(k) for k in range(len(self.trackers)))

    # ------------------------------------------------------------------ lifecycles

    def begin_tick(self, inp: TickInput) -> bool:
        """Every lifecycle updated with its estimator's view and the focus moved where it is free.
        False (nothing done) with one ball source: the single-ball code updates its own."""
        self.tick_choice = False
        if not inp.other_balls and not self.several:
            return False
        views = (inp.ball, *inp.other_balls)
        while len(self.trackers) < len(views):
            if self.ids is None:
                self.ids = ThrowIds(max(tr.throw_id for tr in self.trackers))
                for tr in self.trackers:
                    tr.share_ids(self.ids)
                    tr.end_wait_on_new_track()
            tr = ThrowTracker(self.trackers[0].rules)
            tr.share_ids(self.ids)
            tr.end_wait_on_new_track()
            self.trackers.append(tr)
            self.statuses.append(tr.update(None, inp.t_s))
        for k, tr in enumerate(self.trackers):
            before = self.status(k).throw_id
            st = tr.update(views[k] if k < len(views) else None, inp.t_s)
            self.statuses[k] = st
            if k == self.focus:
                self.ic.note_throw(st)
            else:
                self.ic.note_ends(st)  # a lifecycle other than the focus
            if st.in_flight and st.throw_id != before:
                self._check_knocked(k, st, inp)
        self._refocus()
        return True

    def _check_knocked(self, slot: int, st: ThrowStatus, inp: TickInput) -> None:
        """A new throw next to the vehicle just after an interception: the ball it hit (see KNOCKED_*)."""
        v = inp.vehicle
        if v is None or inp.t_s - self.passed_s > KNOCKED_WITHIN_S or st.snapshot is None:
            return
        d = float(np.linalg.norm(np.asarray(st.snapshot.position) - v.position))
        if d <= KNOCKED_RADIUS_M:
            self.knocked.add(st.throw_id)
            if slot == self.focus and self._focus_free():
                self.ic.judging.handled_throw = st.throw_id  # the single-ball code does not judge it
            self.ic.ctl.events.append(f"throw {st.throw_id}: {d:.2f} m from the vehicle "
                                      f"{inp.t_s - self.passed_s:.2f} s after an interception: the ball knocked "
                                      f"away, not a new throw")

    def note_passed(self, st: ThrowStatus) -> None:
        """An interception time passed in ``st`` (its ends): the moment a knocked ball may start a throw."""
        if any(r is EndReason.INTERCEPTION_PASSED for _, r in st.ended):
            self.passed_s = st.t_s

    def _focus_free(self) -> bool:
        ic = self.ic
        st, j, s = ic.throw, ic.judging, ic.state
        given_up = s.abandoned is not None and st.in_flight and s.abandoned[0] == st.throw_id
        return (self.chain is None and self.pending is None and j.scan is None and not j.rejudge_reason
                and s.intercept_throw is None and not given_up
                and (not st.in_flight or j.handled_throw == st.throw_id))

    def _refocus(self) -> None:
        if not self._focus_free():
            return
        ic = self.ic
        waiting = [k for k in range(len(self.trackers)) if k != self.focus and self.statuses[k].in_flight
                   and self.statuses[k].throw_id != ic.judging.handled_throw
                   and self.statuses[k].throw_id not in self.knocked]
        if waiting:
            self._set_focus(min(waiting, key=lambda k: (self.statuses[k].started_s, k)))

    def _set_focus(self, slot: int) -> None:
        ic = self.ic
        if slot == self.focus:
            return
        self.statuses[self.focus] = ic.throw
        self.focus = slot
        ic.tracker = self.trackers[slot]
        ic.throw = self.statuses[slot]

    def end_throw(self, slot: int, t_s: float, reason: EndReason, detail: str = "") -> None:
        """End a lifecycle's throw (the focus's through the single-ball code's own note)."""
        st = self.trackers[slot].end(t_s, reason, detail)
        self.statuses[slot] = st
        if slot == self.focus:
            self.ic.note_throw(st)
        else:
            self.ic.note_ends(st)  # a lifecycle other than the focus

    # ------------------------------------------------------------------ the chain

    def intercept(self, inp: TickInput) -> TickOutput | None:
        """INTERCEPT with several balls: the chain under way, or a chain chosen for a ball newly
        detected; None: the single-ball interception flies (nothing to chain)."""
        if not self.several:
            return None
        if self.alone:
            return None  # the chain's first ball flown by the single-ball code this tick
        if self.chain is not None:
            return self._fly(inp, "")
        if self.pending is not None:
            return self._continue(inp)
        new = self._detected(inp)
        if not new:
            return None
        return self._begin(inp, new)

    def _detected(self, inp: TickInput) -> list[int]:
        """Slots whose throw is newly detected while the focus is intercepted (the single-ball rule)."""
        ic = self.ic
        s, st = ic.state, ic.throw
        v = inp.vehicle
        if v is None or s.t_hat_s is None or not (st.in_flight and st.throw_id == s.intercept_throw) \
                or s.t_hat_s - v.t_s < CHOICE_LEAD_S:
            return []
        mc = ic.ctl.cfg.mission
        out = []
        for k in range(len(self.trackers)):
            o = self.statuses[k]
            if (k == self.focus or not o.in_flight or o.throw_id in self.judged or o.throw_id in self.knocked
                    or o.throw_id == ic.judging.handled_throw):
                continue
            if float(o.predict(np.array([inp.t_s]))[0, 2]) > mc.detect_height_m and ic.estimate_ready(o, inp.t_s):
                out.append(k)
        return out

    def _window(self, slot: int, now_s: float, committed_t_s: float | None = None) -> BallWindow | None:
        """A ball's candidate times and points (its fixed time alone when ``committed_t_s``)."""
        st = self.status(slot)
        label = f"throw {st.throw_id}"
        if committed_t_s is not None:
            t = np.array([committed_t_s])
            return BallWindow(label, t, st.predict(t), committed_t_s=committed_t_s)
        mc = self.ic.ctl.cfg.mission
        times, pos = candidate_times(now_s, st.predict, mc.floor_height_m, mc.candidate_step_s, mc.min_lead_time_s)
        return BallWindow(label, times, pos) if len(times) else None

    def _choice(self, inp: TickInput, windows: Sequence[BallWindow], keep: str) -> ChainChoice:
        """choose_chain at the margin limits, and at the full ones where that leaves out ``keep`` or a
        ball, all in this tick (a re-choice of a chain that stopped flying)."""
        pending = self._start_choice(inp, windows, keep, (), None)
        while True:
            done = self._advance(pending, budget=None)
            if done is not None:
                return done

    def _start_choice(self, inp: TickInput, windows: Sequence[BallWindow], keep: str, new: Sequence[int],
                      committed_t_s: float | None) -> PendingChoice:
        ctl = self.ic.ctl
        v = inp.vehicle
        assert v is not None
        state = (v.t_s, v.position, v.velocity, ctl.hover_law.a0(v), ctl.plan_volume_at(v))
        self.choices += 1
        work = SearchWork()
        steps = choose_chain_steps(state[0], *state[1:4], windows, ctl.choice_limits, state[4], work=work)
        return PendingChoice(tuple(windows), keep, tuple(new), committed_t_s, self.status(self.focus).throw_id,
                             inp.t_s, state, steps, work)

    def _advance(self, pending: PendingChoice, budget: int | None = CHOICE_BUDGET_PER_TICK) -> ChainChoice | None:
        """Spend up to ``budget`` steps (None: no limit) of this tick on the choice. The choice when it is
        done and CONCLUDE_COST more steps fit in this tick (or none was spent), else None.

        In stages, each only where the ones before left out the ball under way or a ball: the margin
        limits; the full limits; the full limits with the time of the ball under way free within
        MOVE_FIRST_S of its own (at least CHOICE_LEAD_S ahead): a chain that catches one more ball is
        what makes another time clearly better, as a moved prediction does for the single-ball code.
        A later stage is taken only where it keeps the ball under way and catches more."""
        self.tick_choice = True
        if pending.done is not None:
            return pending.done
        ctl = self.ic.ctl
        spent = 0
        work0, bound = pending.work.evaluations, ctl.cfg.mission.scan_evaluations_per_tick

        def room() -> bool:  # steps and work left in this tick
            return budget is None or (spent < budget and pending.work.evaluations - work0 < bound)

        while room():
            try:
                next(pending.steps)
                spent += 1
                continue
            except StopIteration as done:
                result: ChainChoice = done.value
            keep, n = pending.keep, len(pending.windows)
            rank = lambda c: (keep in c.order, len(c.order))  # noqa: E731
            if pending.best is None or rank(result) > rank(pending.best):
                pending.best = result
            best = pending.best
            t, p, vv, a, vol = pending.state
            pending.stage += 1
            if rank(best) != (True, n):
                if pending.stage == 1:
                    pending.steps = choose_chain_steps(t, p, vv, a, pending.windows, ctl.limits, vol,
                                                       work=pending.work)
                    continue
                if pending.stage == 2 and pending.committed_t_s is not None:
                    free = self._window_near(self.focus, t, pending.committed_t_s)
                    if free is not None:
                        windows = (free, *pending.windows[1:])
                        pending.steps = choose_chain_steps(t, p, vv, a, windows, ctl.limits, vol, work=pending.work)
                        continue
            if (budget is None or spent == 0
                    or (spent + CONCLUDE_COST <= budget and pending.work.evaluations - work0 < bound)):
                return best
            pending.done = best
            break
        pending.ticks += 1
        return None

    def _window_near(self, slot: int, now_s: float, t_s: float) -> BallWindow | None:
        """The ball's candidate times within MOVE_FIRST_S of ``t_s`` and CHOICE_LEAD_S or more ahead."""
        w = self._window(slot, now_s)
        if w is None:
            return None
        keep = (np.abs(w.times_s - t_s) <= MOVE_FIRST_S + 1e-9) & (w.times_s >= now_s + CHOICE_LEAD_S)
        if not keep.any():
            return None
        return BallWindow(w.ball_id, w.times_s[keep], w.positions_m[keep])

    def _begin(self, inp: TickInput, new: list[int]) -> TickOutput | None:
        """Balls newly detected while the focus is intercepted: the chain choice starts, spread over ticks
        (the focus flown alone meanwhile); its first part in this tick."""
        ic = self.ic
        s = ic.state
        v = inp.vehicle
        assert v is not None and s.t_hat_s is not None
        windows = [self._window(self.focus, v.t_s, s.t_hat_s)]
        for k in new:
            windows.append(self._window(k, v.t_s))
        self.pending = self._start_choice(inp, [w for w in windows if w is not None],
                                          f"throw {ic.throw.throw_id}", new, s.t_hat_s)
        return self._continue(inp, FIRST_TICK_BUDGET)

    def _continue(self, inp: TickInput, budget: int = CHOICE_BUDGET_PER_TICK) -> TickOutput | None:
        """The choice under way: on, or given up where what it was asked changed (the ball under way, its
        time); once done, concluded (see :meth:`_conclude`)."""
        pending = self.pending
        assert pending is not None
        ic = self.ic
        st, s = ic.throw, ic.state
        v = inp.vehicle
        if not (st.in_flight and st.throw_id == pending.focus_throw and s.intercept_throw == st.throw_id
                and s.t_hat_s == pending.committed_t_s and v is not None and s.t_hat_s - v.t_s > 0.0):
            self.pending = None
            ic.ctl.events.append(f"chain choice given up: {pending.keep}'s interception changed or came while "
                                 f"it ran ({pending.ticks} ticks); judged again")
            return None
        choice = self._advance(pending, budget)
        if choice is None:
            return None
        self.pending = None
        return self._conclude(inp, pending, choice)

    def _conclude(self, inp: TickInput, pending: PendingChoice, choice: ChainChoice) -> TickOutput | None:
        """The choice made: the new balls' records (in the chain, or left out and why); a chain that
        keeps the ball under way and catches more is flown from this tick, replanned from the state now
        where the choice took more than this tick."""
        ic = self.ic
        v = inp.vehicle
        assert v is not None
        t = inp.t_s
        keep = pending.keep
        self.judged.add(pending.focus_throw)
        for k in pending.new:
            self.judged.add(self.status(k).throw_id)
            ic.tally.detected += self.count_detection(self.status(k).throw_id)
        ok = choice.ok and keep in choice.order and len(choice.order) >= 2
        plan = None
        slot_of = {f"throw {self.status(k).throw_id}": k for k in (self.focus, *pending.new)}
        items = [ChainItem(slot_of[b], int(b.split()[1]), tt) for b, tt in zip(choice.order, choice.times_s)
                 if b in slot_of] if ok else []
        when = "" if pending.started_s == t else f" (chosen over {pending.ticks + 1} ticks)"
        late = ""
        if ok and len(items) == len(choice.order):
            if choice.planned_at_s == v.t_s:
                plan = choice.plan
            else:
                self.gains = choice.plan.gains if choice.plan is not None else None
                plan = self._replan(inp, items)
                if not plan.ok and items[0].slot != self.focus:
                    ok = False
                    choice = dataclasses.replace(choice, reason=f"the chain chosen{when} no longer flies from the "
                                                                f"state now: {plan.reason}")
                elif not plan.ok and all(it.t_s == pending.committed_t_s for it in items
                                         if it.throw_id == pending.focus_throw):
                    late = plan.reason  # kept, its first ball flown alone until it flies (as under way)
                elif not plan.ok:
                    ok = False  # it moved the time of the ball under way: not without a chain that flies
                    choice = dataclasses.replace(choice, reason=f"the chain chosen{when} no longer flies from the "
                                                                f"state now: {plan.reason}")
        for k in pending.new:
            o = self.status(k)
            label = f"throw {o.throw_id}"
            if ok and label in choice.order:
                self._record(o.throw_id, t, "accepted", f"in a chain with {keep}{when}: {choice.reason}"
                             + (f" (from the state now it does not fly yet: {late})" if late else ""), True,
                             choice.times_s[choice.order.index(label)])
                ic.tally.attempted += 1
                ic.tally.feasible += 1
            else:
                why = (choice.reason_for(label) if ok else None) or choice.reason_for(label) or choice.reason
                text = why if why else "no chain with it keeps the ball being intercepted"
                self._record(o.throw_id, t, "refused", f"while {keep} is intercepted: {text}", False, None)
                ic.ctl.events.append(f"throw {o.throw_id} detected while {keep} is intercepted; left out{when}: "
                                     f"{text} (judged again once {keep} is done)")
        if not ok or plan is None:
            self.gains = None
            return None
        self.chain = items
        self.gains = plan.gains
        self.failing = ""
        text = f"chain chosen{when}: {choice.reason}"
        s = ic.state
        mine = next((it for it in items if it.throw_id == pending.focus_throw), None)
        if mine is not None and s.t_hat_s is not None and mine.t_s != s.t_hat_s:
            text += (f"; {pending.keep}'s time moved {mine.t_s - s.t_hat_s:+.3f} s for it (no chain with its "
                     f"time fixed catches both)")
            s.t_hat_s = mine.t_s
            s.choice_target = np.asarray(ic.throw.predict(np.array([mine.t_s]))[0], dtype=float)
            s.rescan = None
            s.better = None
        if late:
            return self._first_alone(inp, plan, [text])
        return self._fly(inp, text, plan)

    def _fly(self, inp: TickInput, event: str, plan: ChainPlan | None = None) -> TickOutput:
        """One tick of the chain: throws ended or passed taken out, the chain replanned with its times
        fixed, its first leg flown; the last ball handed to the single-ball code."""
        ic = self.ic
        ctl = ic.ctl
        v = inp.vehicle
        assert v is not None and self.chain is not None
        events = [event] if event else []
        items = []
        for it in self.chain:
            o = self.status(it.slot)
            if o.in_flight and o.throw_id == it.throw_id:
                items.append(it)
            else:
                why = ic.why_ended(it.throw_id) if it.slot == self.focus else self._why_ended(it.slot, it.throw_id)
                events.append(f"{it.label} ended ({why}): out of the chain")
        while items and items[0].t_s - v.t_s <= 0.0:
            done = items.pop(0)
            self.end_throw(done.slot, inp.t_s, EndReason.INTERCEPTION_PASSED, "in a chain")
            events.append(f"{done.label}: interception time passed; the chain goes on")
            plan = None
        self.chain = items
        if len(items) >= 2:
            if (plan is None and self.failing and items[0].slot == self.focus
                    and items[0].t_s - v.t_s < ALONE_HORIZON_S):
                # this close to the first interception the chain that stopped flying is not tried again:
                # switching between its leg and the single-ball plan would shake the vehicle before impact
                return self._first_alone(inp, None, events)
            if plan is None:
                plan = self._replan(inp, items)
            if not plan.ok and items[0].slot == self.focus:
                moved = self._move_later(inp, items, plan, events)
                if moved is None:
                    ride = self._ride_last(inp, items, plan, events)
                    return ride if ride is not None else self._first_alone(inp, plan, events)
                plan = moved
            if not plan.ok:
                plan = self._rechoose(inp, items, plan, events)
        if self.chain is None or len(self.chain) < 2:
            return self._hand_over(inp, events)
        assert plan is not None and plan.ok
        if self.failing:
            events.append(f"the chain flies again (it did not: {self.failing})")
            self.failing = ""
        self.gains = plan.gains
        self.riding = False
        first = self.chain[0]
        self.last_aim = (first.throw_id, first.t_s, np.asarray(plan.interceptions[0].target_m, dtype=float))
        leg = plan.legs[0].plan
        if leg.bounds is not None:
            ic.state.bounds = leg.bounds
        ic.state.jerk_mps3 = None
        thrust, rates = ctl.hover_law.command_from_plan(leg, v)
        target = tuple(float(x) for x in plan.interceptions[0].target_m)
        return TickOutput(inp.t_s, Mode.INTERCEPT, self._flying(self.chain), True, thrust, rates, plan=leg,
                          t_hat_s=first.t_s, target_m=target, event="; ".join(events), finish="pass_through",
                          chain=plan)

    def _move_later(self, inp: TickInput, items: Sequence[ChainItem], failed: ChainPlan,
                    events: list[str]) -> ChainPlan | None:
        """A later interception of the chain no longer flies (its ball's prediction moved: lower than
        the volume lets the vehicle go, or over the rate limit): that ball's time moved by
        MOVE_FAILED_LEG_S steps, nearest first, within its window, the others kept; the chain's item
        changed, said so. Only right after the chain flew (at most len(MOVE_FAILED_LEG_S) chain plans a
        failure). None: no such chain flies."""
        k = failed.failed_leg
        if self.failing or self.riding or k < 1 or k >= len(items):
            return None
        ctl = self.ic.ctl
        v = inp.vehicle
        assert v is not None
        mc = ctl.cfg.mission
        targets = self._targets(items, v.t_s)
        st = self.status(items[k].slot)
        lo = max(items[k - 1].t_s, v.t_s + mc.min_lead_time_s)
        hi = items[k + 1].t_s if k + 1 < len(items) else float("inf")
        a0, vol = ctl.hover_law.a0(v), ctl.plan_volume_at(v)
        warm = self._warm_gains(len(items))
        for step in MOVE_FAILED_LEG_S:
            t = items[k].t_s + step
            if not lo < t < hi:
                continue
            point = st.predict(np.array([t]))[0]
            if point[2] <= mc.floor_height_m:
                continue  # past the ball's window
            moved = list(targets)
            moved[k] = ChainTarget(tuple(float(x) for x in point), t - v.t_s, items[k].label)
            plan = plan_chain(v.position, v.velocity, a0, moved, ctl.limits, vol, warm_gains=warm, check_stop=False)
            if plan.ok:
                events.append(f"{items[k].label}'s time moved {step:+.3f} s: the chain with it fixed does not fly "
                              f"({failed.reason})")
                assert self.chain is items
                self.chain[k] = dataclasses.replace(items[k], t_s=t)
                return plan
        return None

    def _ride_last(self, inp: TickInput, items: Sequence[ChainItem], failed: ChainPlan,
                   events: list[str]) -> TickOutput | None:
        """A chain that stops flying within RIDE_HORIZON_S of its first interception, right after it flew,
        is flown on along its last plan (the law's reference, as the single-ball code flies its last plan)
        while the first ball's prediction stays within BEST_EFFORT_MAX_M of the point that plan aims at:
        the vehicle then meets the next ball's leg in the state the chain handed on. Flown alone, the
        single-ball plan's last 0.3 s turned towards a stop and left the next ball half a metre out of
        reach (bursts, seed 3, throws 159/160). None: not so (the first ball is flown alone)."""
        from gcs.mission.interception import BEST_EFFORT_MAX_M  # the single-ball bound (that module imports this)

        ic = self.ic
        law = ic.ctl.hover_law
        v = inp.vehicle
        assert v is not None
        first, aim = items[0], self.last_aim
        if (self.failing and not self.riding) or first.t_s - v.t_s > RIDE_HORIZON_S or law.state.ref_plan is None:
            return None
        if aim is None or aim[0] != first.throw_id or aim[1] != first.t_s:
            return None
        shift = float(np.linalg.norm(self.status(first.slot).predict(np.array([first.t_s]))[0] - aim[2]))
        if shift >= BEST_EFFORT_MAX_M:
            return None
        if not self.riding:
            events.append(f"the chain does not fly ({failed.reason}): flown on its last plan to {first.label}'s "
                          f"interception ({100 * shift:.1f} cm from its point)")
        self.riding = True
        thrust, rates = law.command_from_ref(v)
        return TickOutput(inp.t_s, Mode.INTERCEPT, self._flying(items, " on its last plan"), True, thrust, rates,
                          t_hat_s=first.t_s, target_m=tuple(float(x) for x in aim[2]), event="; ".join(events),
                          finish="pass_through")

    def _first_alone(self, inp: TickInput, failed: ChainPlan | None, events: list[str]) -> TickOutput:
        """No chain with the fixed times flies this tick: the first ball (the focus) is flown alone by the
        single-ball code (best effort, a new time where its own fails, or abandoned, as for one ball), the
        chain kept: it flies again where the predictions come back, and once the first time passes the
        next ball is handed over. Said when it starts."""
        ic = self.ic
        assert self.chain is not None
        if not self.failing and failed is not None:
            self.failing = failed.reason
            events.append(f"the chain does not fly ({failed.reason}): {self.chain[0].label} flown alone until it "
                          f"does")
        self.riding = False
        self.alone = True
        try:
            out = ic.intercept(inp)
        finally:
            self.alone = False
        s = ic.state
        if self.chain is not None and s.t_hat_s is not None and s.intercept_throw == self.chain[0].throw_id \
                and s.t_hat_s != self.chain[0].t_s:
            self.chain[0] = dataclasses.replace(self.chain[0], t_s=s.t_hat_s)  # its time chosen again
        if self.chain is None:  # the single-ball code gave the interception up: the others are judged again
            events.append("the chain is given up with it")
        event = "; ".join(x for x in (*events, out.event) if x)
        return dataclasses.replace(out, event=event)

    def _targets(self, items: Sequence[ChainItem], now_s: float) -> list[ChainTarget]:
        out = []
        for it in items:
            p = self.status(it.slot).predict(np.array([it.t_s]))[0]
            out.append(ChainTarget(tuple(float(x) for x in p), it.t_s - now_s, it.label))
        return out

    def _replan(self, inp: TickInput, items: Sequence[ChainItem]) -> ChainPlan:
        """The chain with its times fixed: from the last gains, the full gain search where that fails."""
        ctl = self.ic.ctl
        v = inp.vehicle
        assert v is not None
        a0 = ctl.hover_law.a0(v)
        vol = ctl.plan_volume_at(v)
        targets = self._targets(items, v.t_s)
        warm = self._warm_gains(len(items))
        plan = plan_chain(v.position, v.velocity, a0, targets, ctl.limits, vol, warm_gains=warm, check_stop=False)
        if not plan.ok and warm is not None:
            plan = plan_chain(v.position, v.velocity, a0, targets, ctl.limits, vol, check_stop=False)
        return plan

    def _warm_gains(self, n_items: int) -> tuple[float, ...] | None:
        """The last chain's frame gains as a warm start for a chain of ``n_items`` (None: they do not fit)."""
        return self.gains if self.gains is not None and len(self.gains) == n_items - 1 else None

    @staticmethod
    def _flying(items: Sequence[ChainItem], how: str = "") -> str:
        """The reason of a tick that flies the chain ``items`` (``how``: appended, e.g. on its last plan)."""
        names = ", ".join(f"{it.label} at {it.t_s:.3f}" for it in items)
        return f"intercepting at t_hat {items[0].t_s:.3f}: chain of {len(items)} ({names}){how}"

    def _rechoose(self, inp: TickInput, items: list[ChainItem], failed: ChainPlan, events: list[str]) -> ChainPlan:
        """No chain with the fixed times flies: the first time kept, the later ones chosen again; what the
        choice leaves out is dropped, said why. Where the first interception itself cannot be flown (no
        frame velocity helps it: no chain through it flies) its ball goes to the single-ball code (best
        effort, a new time, or abandoned), the others dropped until it is done. The plan flown (not ok:
        the chain is given up)."""
        v = inp.vehicle
        assert v is not None
        if failed.failed_leg == 0:
            for it in items[1:]:
                text = (f"{it.label} dropped from the chain: its first interception ({items[0].label}) cannot be "
                        f"flown ({failed.reason}); {items[0].label} flown alone, {it.label} judged again after it")
                events.append(text)
                self._mark_dropped(it.throw_id, text)
            self.chain = [items[0]]
            return failed
        windows = [self._window(items[0].slot, v.t_s, items[0].t_s)]
        windows += [self._window(it.slot, v.t_s) for it in items[1:]]
        by_label = {it.label: it for it in items}
        choice = self._choice(inp, [w for w in windows if w is not None], items[0].label)
        kept = [by_label[b] for b in choice.order] if choice.ok else []
        kept = [dataclasses.replace(it, t_s=tt) for it, tt in zip(kept, choice.times_s)]
        for it in items:
            if any(k.label == it.label for k in kept):
                continue
            why = choice.reason_for(it.label) or choice.reason
            text = f"{it.label} dropped from the chain: the chain with the fixed times fails ({failed.reason}); {why}"
            events.append(text)
            self._mark_dropped(it.throw_id, text)
        if not kept:
            # nothing flies: the first ball goes to the single-ball code (best effort, or abandoned, said why)
            self.chain = [items[0]]
            return failed
        moved = [k.label for k in kept if k.t_s != by_label[k.label].t_s]
        if moved:
            events.append(f"chain times chosen again ({', '.join(moved)}): {choice.reason}")
        self.chain = kept
        if len(kept) < 2 or choice.plan is None:
            return failed
        self.gains = choice.plan.gains
        return choice.plan if choice.planned_at_s == v.t_s else self._replan(inp, kept)

    def _hand_over(self, inp: TickInput, events: list[str]) -> TickOutput:
        """The chain is down to one ball (or none): the single-ball code flies it from here, its time
        fixed (it becomes the focus); with none left, the vehicle comes to rest."""
        ic = self.ic
        items = self.chain or []
        self.chain = None
        self.gains = None
        self.failing = ""
        self.riding = False
        event = "; ".join(events)
        if not items:
            ic.state.intercept_throw = None
            out = ic.ctl.recovery.stop_intercept(inp, "chain done; coming to rest")
            return dataclasses.replace(out, event="; ".join(x for x in (event, out.event) if x))
        last = items[0]
        self._set_focus(last.slot)
        s, j = ic.state, ic.judging
        s.t_hat_s = last.t_s
        s.intercept_throw = last.throw_id
        j.handled_throw = last.throw_id
        j.scan = None
        j.rejudge_reason = ""
        s.choice_target = np.asarray(ic.throw.predict(np.array([last.t_s]))[0], dtype=float)
        s.rescan = None
        s.better = None
        s.jerk_mps3 = None
        out = ic.intercept(inp)
        return dataclasses.replace(out, event="; ".join(x for x in (event, f"{last.label}: the last of the chain",
                                                                    out.event) if x))

    # ------------------------------------------------------------------ records

    def _why_ended(self, slot: int, tid: int) -> str:
        st = self.status(slot)
        reason = next((r for i, r in st.ended if i == tid), st.end_reason)
        return reason.value if reason is not None else "ended earlier"

    def _record(self, tid: int, t: float, decision: str, reason: str, feasible: bool, t_hat: float | None) -> None:
        ic = self.ic
        rec = ThrowRecord(tid, t, decision, reason, feasible, feasible, t_hat, 1, decided_s=t, first_reason=reason,
                          mode_at_detection=Mode.INTERCEPT.value)
        i = ic.record_index(tid)
        if i is None:
            ic.tally.log.append(rec)
        else:
            ic.tally.log[i] = rec

    def _mark_dropped(self, tid: int, why: str) -> None:
        ic = self.ic
        i = ic.record_index(tid)
        if i is not None:
            ic.tally.log[i] = dataclasses.replace(ic.tally.log[i], dropped=why)
