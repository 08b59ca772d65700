"""Throws: detection, judgement (and judging again), the interception tick and its finish.

A throw is detected the first tick its predicted ball is above ``mission.detect_height_m``; the
interception time is then chosen by a scan spread over ticks (``gcs.mission.timing.TimingScan``)
while the vehicle keeps flying its mode's command, so that no tick stalls. A refusal is judged again
while the throw flies and a candidate time is left (``mission.rejudge``).

Interception: ``plan_interception`` towards the ball position predicted at the fixed interception
time; the time stays fixed while the point moves and while it is feasible. If the fixed time becomes
infeasible the time is chosen again (the same spread scan, flying best effort meanwhile: the kept
split's nearest reachable aim, or another split's where that is 8 cm or more off); if nothing
is feasible, the attempt is abandoned and said so. A prediction that moved is judged afresh and its
time taken when clearly better (``mission.rechoose_*``); ``mission.finish`` may end the maneuver
with an arrival instead of the paper's pass through the point.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Callable

import numpy as np

from gcs.mission.boundary import ThrowRecord, TickInput, TickOutput, VehicleEstimate, with_event
from gcs.mission.chaining import MultiBall
from gcs.mission.modes import Mode
from gcs.mission.throw import EndReason, ThrowStatus, ThrowTracker
from gcs.mission.timing import TimingChoice, TimingScan
from gcs.planning import (AxisBounds, InterceptionPlan, PlanStatus, Volume, plan_continued, plan_interception,
                          plan_nearest, plan_with_bounds)
from gcs.planning.finish import plan_arrival, plan_arrival_along
from gcs.streaming_stats import RecentLog

if TYPE_CHECKING:
    from gcs.mission.controller import Controller

Hold = Callable[[str], TickOutput]
"""A mode's own command for a reason, flown while a throw is judged."""

THROWS_KEPT = 10000  # throw records remembered; bounded for long flights
RECORDS_SEARCHED = 8  # newest records searched for a throw's own (several balls in the air interleave them)
CHOICE_MARGIN = 0.85  # fraction of thrust-above-hover and jerk used when choosing t_hat
BEST_EFFORT_MAX_M = 0.08  # aim shifts up to this are flown at the fixed split (below the hit radius) ...
BEST_EFFORT_HORIZON_S = 0.25  # ... and any shift this close to impact (re-choosing then is pointless)
KEEP_SPLIT_AIM_M = 0.005  # mission.keep_split: the kept split's plan is flown when its aim is this near the target

FINISH_TEXT = {"arrive_hold": "arriving at rest before it", "arrive_along": "arriving along the ball's path"}
"""How an interception ends where mission.finish's arrival can be flown (else: through the point at t_hat)."""

MARGIN_LABEL = "margin"
"""The scan's first limit set: the choice's, a margin below the vehicle's (Controller.choice_limits)."""

NO_TIME_LEFT = "no candidate time ahead"
"""The scan's verdict when no candidate interception time is left: a refusal that is final."""


@dataclass(slots=True)  # a misspelt field is an AttributeError, not a silent new one
class ThrowTally:
    """What became of the throws so far (mutable, inside the controller only)."""

    detected: int = 0
    attempted: int = 0
    declined: int = 0
    feasible: int = 0
    rechosen: int = 0
    """Times an accepted t_hat was chosen again as clearly better."""
    log: RecentLog = field(default_factory=lambda: RecentLog(THROWS_KEPT))
    """One :class:`ThrowRecord` per detected throw, oldest first (bounded)."""


@dataclass(slots=True)  # a misspelt field is an AttributeError, not a silent new one
class JudgingState:
    """The throw being judged (mutable, inside the controller only)."""

    handled_throw: int | None = None
    """The last throw detected (judged, or being judged)."""
    judgements: int = 0
    """Scans of the handled throw so far (it is judged again while refused and time is left)."""
    rejudge_reason: str = ""
    """The handled throw's last refusal, while it waits to be judged again."""
    passed_by: int | None = None
    """A throw seen while the vehicle could not take it (below the floor), said once."""
    detect_mode: str = ""
    """The mode the handled throw was detected in."""
    scan: TimingScan | None = None
    """The detection scan in progress."""
    scan_start_s: float = 0.0
    """Tick at which the detection scan in progress started [s]."""
    tick_scan_step: int = 0
    """Scan step made in this tick (0: none)."""


@dataclass(slots=True)  # a misspelt field is an AttributeError, not a silent new one
class InterceptState:
    """The interception being flown (mutable, inside the controller only)."""

    t_hat_s: float | None = None
    intercept_throw: int | None = None
    """The throw being intercepted."""
    bounds: AxisBounds | None = None
    """Per-axis acceleration bounds (the effort split) of the last interception plan flown: the next
    tick continues it (mission.keep_split) or keeps it for best effort."""
    jerk_mps3: tuple[float, float, float] | None = None
    """Per-axis jerk bounds [m/s^3] of the last interception plan flown: the next tick continues the
    maneuver with them (mission.keep_split), and a fresh search tries them as its hint where its own
    reductions find nothing within the rate limit (``plan_interception(jerk_hint=...)``)."""
    choice_target: np.ndarray | None = None
    """The predicted point at t_hat when t_hat was last judged [m]."""
    rescan: TimingScan | None = None
    """A re-choice in progress during an interception."""
    better: TimingScan | None = None
    """A fresh judgement of a moved prediction (mission.rechoose_*)."""
    abandoned: tuple[int, float] | None = None
    """(throw, t_hat) of an interception given up before its time."""


class Interception:
    """Watching for throws, judging them, and flying the interception."""

    def __init__(self, ctl: Controller, tracker: ThrowTracker) -> None:
        self.ctl = ctl
        self.tracker = tracker
        self.throw: ThrowStatus = tracker.update(None, 0.0)
        """The throw lifecycle as of this tick."""
        self.tally = ThrowTally()
        self.judging = JudgingState()
        self.state = InterceptState()
        self.multi = MultiBall(self)
        """Several balls in the air: their lifecycles, the focus and the chain (idle with one ball source)."""

    # ------------------------------------------------------------------ the throw lifecycle

    def begin_tick(self, inp: TickInput) -> None:
        """The throw lifecycle first (every ball's, with several); an interception given up early still
        ends its throw at its time."""
        if not self.multi.begin_tick(inp):
            self.note_throw(self.tracker.update(inp.ball, inp.t_s))
        s = self.state
        ab = s.abandoned
        if ab is not None and (self.throw.throw_id != ab[0] or not self.throw.in_flight):
            s.abandoned = None
        elif ab is not None and inp.t_s >= ab[1]:
            # an interception given up early still ends its throw at its time: the ball may have been
            # knocked by the vehicle anyway, and its new flight is not a new throw
            s.abandoned = None
            self.note_throw(self.tracker.end(inp.t_s, EndReason.INTERCEPTION_PASSED, "after an abandoned attempt"))
        self.judging.tick_scan_step = 0

    def note_throw(self, st: ThrowStatus) -> None:
        self.throw = st
        self.note_ends(st)

    def note_ends(self, st: ThrowStatus) -> None:
        """A lifecycle's status (the focus's, or with several balls any other's): its events logged, the
        moment an interception time passed noted, and each end in its throw's record."""
        self.multi.note_passed(st)
        self.ctl.events.extend(st.events)
        log = self.tally.log
        for tid, reason in st.ended:  # the end reason goes into the record of that throw
            i = self.record_index(tid)
            if i is not None and not log[i].ended:
                log[i] = dataclasses.replace(log[i], ended=reason.value)

    def record_index(self, tid: int | None) -> int | None:
        """Index (negative, from the newest) of the record of throw ``tid`` among the newest few (with
        several balls in the air their records interleave), None without one."""
        log = self.tally.log
        for i in range(-1, -min(len(log), RECORDS_SEARCHED) - 1, -1):
            if log[i].throw_id == tid:
                return i
        return None

    def why_ended(self, tid: int | None) -> str:
        st = self.throw
        reason = next((r for i, r in st.ended if i == tid), st.end_reason)
        return reason.value if reason is not None else "ended earlier"

    # ------------------------------------------------------------------ judging

    @property
    def busy(self) -> bool:
        """A throw is being judged, or waits to be judged again."""
        return self.judging.scan is not None or bool(self.judging.rejudge_reason)

    def watch(self, inp: TickInput, hold: Hold, idle_reason: str) -> TickOutput:
        """Watch for throws in an airborne mode (take-off, hover, recover): detect, judge (the scan,
        spread over ticks), judge again after a refusal while time is left, and intercept once a time is
        chosen. ``hold(reason)`` is the mode's own command, flown meanwhile.

        A throw is judged once the vehicle is above the flight volume's floor (a throw seen before
        that, during take-off, waits, and is said once) and once the throw's predicted position at the
        candidate times is known to within mission.judge_position_std_m (or the throw has been seen for
        mission.judge_wait_max_s). A refusal is not final: while the throw flies and a candidate time is
        left, the next tick judges it again on the estimate as it converges (mission.rejudge), with the
        same scan budget per tick as the first look (:meth:`_scan_step`)."""
        ctl = self.ctl
        j = self.judging
        mode = ctl.modes.state.mode
        t = inp.t_s
        st = self.throw
        v = inp.vehicle
        assert v is not None
        mc = ctl.cfg.mission
        if j.rejudge_reason and not (st.in_flight and st.throw_id == j.handled_throw):
            self.refuse_finally(t, f"{j.rejudge_reason} (the throw ended: {self.why_ended(j.handled_throw)})")
        if j.scan is None and j.rejudge_reason:
            j.scan = self._new_scan()  # judged again from this tick's estimate
        if (j.scan is None and st.in_flight and j.handled_throw != st.throw_id
                and st.throw_id not in self.multi.knocked  # the ball just hit, knocked away: not a throw
                and (not ctl.throws_wanted or self.tally.detected < ctl.throws_wanted
                     or st.throw_id in self.multi.counted)
                and (float(st.predict(np.array([t]))[0, 2]) > mc.detect_height_m
                     or st.throw_id in self.multi.counted)):  # seen above it while another was intercepted
            if not ctl.modes.above_floor(v):
                if j.passed_by != st.throw_id:
                    j.passed_by = st.throw_id
                    ctl.events.append(f"throw {st.throw_id} seen while the vehicle is below the flight volume's "
                                      f"floor ({mode.value}): judged once it is inside")
            elif self.estimate_ready(st, t):
                # detected: the scan starts now and runs over the next ticks while the mode's command flies
                j.handled_throw = st.throw_id
                self.tally.detected += self.multi.count_detection(st.throw_id) if self.multi.several else 1
                j.judgements = 0
                j.rejudge_reason = ""
                j.detect_mode = mode.value
                j.scan = self._new_scan()
                j.scan_start_s = t
        if j.scan is not None:
            return self._scan_tick(inp, hold)
        return hold(idle_reason)

    def estimate_ready(self, st: ThrowStatus, t: float) -> bool:
        """Whether the throw's prediction is good enough to judge it: its position std at the middle
        of the candidate times below mission.judge_position_std_m, or the throw seen for
        mission.judge_wait_max_s already (a throw must not wait past its chance)."""
        mc = self.ctl.cfg.mission
        if st.snapshot is None:
            return False
        if t - st.started_s >= mc.judge_wait_max_s:
            return True
        return st.position_std_m(t, mc.floor_height_m, mc.min_lead_time_s) <= mc.judge_position_std_m

    def _new_scan(self, rechoice_from_s: float | None = None, volume: Volume | None = None) -> TimingScan:
        """The detection scan: the strategy's time, with the margin limits, then the full ones (a throw
        feasible only at full limits is still taken; a candidate the margin refuses is planned at full
        limits on the next step, before time shrinks what they reach). A re-choice during an interception takes the
        feasible time nearest the current one: the maneuver under way changes least (the middle of the
        feasible range, ticks into a maneuver, asked for a new one that tracking error then lost).

        Only the detection scan (a first look or a re-judgement) screens again where the prediction moved
        (mission.rescreen_moved_m): a young track's estimate moves most then. A re-choice during the
        interception (``rechoice_from_s`` or ``volume`` given) keeps its first screen and ends sooner
        (screening them again too left 2 truth-feasible throws unattempted in 5 campaigns of 200, against
        0: docs/results.md)."""
        ctl = self.ctl
        detection = rechoice_from_s is None and volume is None
        return TimingScan(ctl.cfg.mission.strategy, [(MARGIN_LABEL, ctl.choice_limits), ("full limits", ctl.limits)],
                          ctl.plan_volume if volume is None else volume, ctl.cfg.mission.split_criterion,
                          nearest_to_s=rechoice_from_s,
                          fallback_each=True, window_fraction=ctl.cfg.mission.window_fraction,
                          rescreen_moved_m=ctl.cfg.mission.rescreen_moved_m if detection else math.inf)

    def _scan_step(self, scan: TimingScan, inp: TickInput) -> TimingChoice | None:
        v = inp.vehicle
        assert v is not None
        mc = self.ctl.cfg.mission
        a0 = self.ctl.hover_law.a0(v)
        out = None
        work = scan.evaluations
        for _ in range(mc.scan_steps_per_tick):
            makes_candidates = scan.next_step == "candidates"
            out = scan.step(v.t_s, v.position, v.velocity, a0, self.throw.predict, mc.floor_height_m,
                            mc.candidate_step_s, mc.min_lead_time_s)
            # the candidates step ends its tick (it comes with a confirmation's replay, the costliest tick),
            # and so does a tick's plan work past the bound (a plan's search evaluations track its time)
            if out is not None or makes_candidates or scan.evaluations - work >= mc.scan_evaluations_per_tick:
                break
        self.judging.tick_scan_step = scan.steps
        return out

    def _scan_tick(self, inp: TickInput, hold: Hold) -> TickOutput:
        """One step of the detection scan; the mode's command (``hold``) meanwhile, intercept once a
        time is chosen. A refusal waits to be judged again (see :meth:`watch`), unless no candidate
        time is left."""
        ctl = self.ctl
        j, s, ms = self.judging, self.state, ctl.modes.state
        t = inp.t_s
        st = self.throw
        scan = j.scan
        assert scan is not None
        tid = j.handled_throw
        if not (st.in_flight and st.throw_id == tid):
            j.scan = None
            if j.rejudge_reason:
                self.refuse_finally(t, f"{j.rejudge_reason} (the throw ended: {self.why_ended(tid)})")
                return hold("hovering" if ms.mode is Mode.HOVER else ms.reason)
            why = f"throw {tid} ended during the scan ({self.why_ended(tid)})"
            self.record(tid, t, "lost", why, None, scan)
            return with_event(hold(ms.reason if ms.mode is not Mode.HOVER else "hovering"), why)
        choice = self._scan_step(scan, inp)
        if choice is None:
            return hold(f"{ms.mode.value}; choosing the interception time for throw {tid} (scan step {scan.steps}"
                        + (f", judgement {j.judgements + 1}" if j.judgements else "") + ")")
        j.scan = None
        j.judgements += 1
        accepted = choice.t_hat_s is not None
        self.record(tid, t, "accepted" if accepted else "refused", choice.reason, choice, scan)
        if accepted:
            self.tally.attempted += 1
            self.tally.feasible += 1
            s.bounds = None
            s.jerk_mps3 = None
            s.t_hat_s = choice.t_hat_s
            s.intercept_throw = tid
            j.rejudge_reason = ""
            s.choice_target = None if choice.plan is None else np.asarray(choice.plan.target, dtype=float)
            s.rescan = None
            s.better = None
            text = (f"throw {tid} accepted: {choice.reason}"
                    + (f" (judgement {j.judgements}, {t - j.scan_start_s:.3f} s after the first)"
                       if j.judgements > 1 else ""))
            ctl.modes.enter(Mode.INTERCEPT, t, text)
            return with_event(self.intercept(inp, timing=choice), text)
        out = hold("hovering" if ms.mode is Mode.HOVER else ms.reason)
        if ctl.cfg.mission.rejudge and not choice.reason.startswith(NO_TIME_LEFT):
            first = not j.rejudge_reason
            j.rejudge_reason = choice.reason
            if first:
                return with_event(out, f"throw {tid} not accepted at the first look: {choice.reason}; judged again "
                                       f"as its estimate converges", timing=choice)
            return out
        self.refuse_finally(t, choice.reason)
        return dataclasses.replace(out, timing=choice)

    def refuse_finally(self, t: float, reason: str) -> None:
        """The handled throw is refused for good (no time left, the throw ended, or mission.rejudge off)."""
        j = self.judging
        self.tally.declined += 1
        j.rejudge_reason = ""
        j.scan = None
        n = j.judgements
        self.ctl.events.append(f"throw {j.handled_throw} refused: {reason}"
                               + (f" (after {n} judgements over {t - j.scan_start_s:.3f} s)" if n > 1 else ""))

    def record(self, tid: int | None, t: float, decision: str, reason: str, choice: TimingChoice | None,
               scan: TimingScan) -> None:
        """The throw's record, made at its first judgement and brought up to date by the later ones."""
        j = self.judging
        log = self.tally.log
        tid = int(tid or 0)
        i = self.record_index(tid)
        prev = log[i] if i is not None else None
        rec = ThrowRecord(
            tid, j.scan_start_s, decision, reason,
            (choice is not None and choice.t_hat_s is not None) or (prev is not None and prev.feasible),
            (choice is not None and choice.reachable_found) or (prev is not None and prev.reachable),
            None if choice is None else choice.t_hat_s, scan.steps, judgements=max(j.judgements, 1), decided_s=t,
            first_reason=prev.first_reason if prev is not None else reason, mode_at_detection=j.detect_mode)
        if i is not None:
            log[i] = dataclasses.replace(rec, dropped=log[i].dropped)
        else:
            log.append(rec)

    def leave_watching(self, t: float, reason: str) -> None:
        """The mission leaves the modes that take throws (mid-scan, or with a refusal waiting): the
        throw is not flown. Called before the mode changes (the record names the mode left)."""
        j = self.judging
        left = self.ctl.modes.state.mode.value
        if j.scan is not None and not j.rejudge_reason:
            self.record(j.handled_throw, t, "lost", f"left {left} during the scan: {reason}", None, j.scan)
        elif j.rejudge_reason:
            self.refuse_finally(t, f"{j.rejudge_reason} (left {left}: {reason})")
        j.scan = None

    def lose_scan(self, t: float, why: str) -> None:
        """A FAILSAFE during a first look: the throw's record says it was lost to it."""
        j = self.judging
        if j.scan is not None and not j.rejudge_reason:
            self.record(j.handled_throw, t, "lost", f"failsafe during the scan: {why}", None, j.scan)
            j.scan = None

    # ------------------------------------------------------------------ the interception

    def give_up(self, t: float) -> None:
        """Stop flying the interception (its throw still ends at its time: see :meth:`begin_tick`)."""
        s = self.state
        if s.t_hat_s is not None and s.intercept_throw is not None and s.t_hat_s > t:
            s.abandoned = (s.intercept_throw, s.t_hat_s)
        s.t_hat_s = None
        s.intercept_throw = None
        s.rescan = None
        s.better = None
        self.multi.chain = None
        self.multi.pending = None

    def intercept(self, inp: TickInput, timing: TimingChoice | None = None) -> TickOutput:
        """INTERCEPT: the plan to the ball at the fixed t_hat (or its finish), best effort, choosing the
        time again, or abandoning the attempt (see the module docstring). With several balls in the air,
        a chain through them where one is chosen (``gcs.mission.chaining``)."""
        chained = self.multi.intercept(inp)
        if chained is not None:
            return chained
        ctl = self.ctl
        law = ctl.hover_law
        s = self.state
        v = inp.vehicle
        st = self.throw
        assert v is not None and s.t_hat_s is not None
        dt = s.t_hat_s - v.t_s
        if not (st.in_flight and st.throw_id == s.intercept_throw):
            return ctl.recovery.stop_intercept(inp, f"throw {s.intercept_throw} ended "
                                                    f"({self.why_ended(s.intercept_throw)}); coming to rest")
        if dt <= 0.0:
            self.note_throw(self.tracker.end(inp.t_s, EndReason.INTERCEPTION_PASSED))
            return ctl.recovery.stop_intercept(inp, "interception time passed; coming to rest")
        a0 = law.a0(v)
        vol = ctl.plan_volume_at(v)  # one volume for every plan of this tick
        limits = ctl.limits
        over_rate_factor = ctl.cfg.controller.over_rate_factor
        arrival = None
        if timing is not None and timing.plan is not None and timing.planned_at_s == v.t_s:
            target = np.asarray(timing.plan.target)
            arrival = self._arrival(v, a0, target, dt, vol)
            plan = timing.plan if arrival is None else arrival  # made by the scan from this very state
        else:
            target = np.asarray(st.predict(np.array([s.t_hat_s])), dtype=float).reshape(3)
            arrival = self._arrival(v, a0, target, dt, vol)
            plan = arrival if arrival is not None else self._replan(v, a0, target, dt, vol)
        event = ""
        best = shift = None
        split = plan.bounds if plan.flyable_over_rate else s.bounds
        if not plan.ok and split is not None:
            # the throw is under way and the target drifted out of reach at the fixed time (or is
            # reachable only over the rate limit): keep a split and aim at the nearest point reachable
            # within the rate limit (the hit radius forgives centimetres)
            best, shift = plan_with_bounds(v.position, v.velocity, a0, target, dt, split, limits, vol)
            if not (best.ok and shift < BEST_EFFORT_MAX_M):
                # the kept split aims too far off: another split may reach within centimetres (its
                # lateral budget was set for the prediction it was made on). sim_hard seed 143: the
                # kept split's aim 18 cm off, another split's 2.1 cm, both within the rate limit
                near, near_shift = plan_nearest(v.position, v.velocity, a0, target, dt, limits, vol)
                if near.ok and (not best.ok or near_shift < shift):
                    best, shift = near, near_shift
            if best.ok and shift >= BEST_EFFORT_MAX_M and over_rate_factor > 1.0:
                # within the rate limit the aim moves past what the hit radius forgives. A miss within
                # the limit is worth less than a hit slightly over it: where the full jerk bounds still
                # reach with a peak rate at most controller.over_rate_factor times the limit (rates the
                # autopilot still nearly follows), fly over the limit, said so; farther over, the miss
                # within it. sim_hard, 200 throws: with 1.25, 1.5 % of interception ticks over the
                # limit and 177/177 hits; with 1.1 (the default), 0.6 % and 177/179; with 1.0 (the
                # limit held), 0.1 % and 175/177 (docs/design.md: controller decisions)
                if not plan.flyable_over_rate:
                    free, free_shift = plan_with_bounds(v.position, v.velocity, a0, target, dt, split,
                                                        limits, vol, hold_rate=False)
                    if free_shift < BEST_EFFORT_MAX_M and self._slightly_over(free):
                        plan, event = free, f"target {100 * shift:.1f} cm out of reach within the rate limit"
                if self._slightly_over(plan):
                    best = None  # flown over the limit below, unless another time is found
            if best is not None and best.ok and (shift < BEST_EFFORT_MAX_M or dt < BEST_EFFORT_HORIZON_S
                                                 or plan.flyable_over_rate):
                why = "only over the rate limit" if plan.flyable_over_rate else "out of reach"
                plan, event = best, f"target {100 * shift:.1f} cm {why} at the fixed time: best effort"
        if plan.ok:
            s.rescan = None
        else:
            # choose the time again (not this close to impact), spread over ticks like the detection scan;
            # fly best effort, or on the last plan, meanwhile
            choice = None
            if s.rescan is None and dt >= BEST_EFFORT_HORIZON_S:
                s.rescan = self._new_scan(rechoice_from_s=s.t_hat_s, volume=vol)
            if s.rescan is not None:
                choice = self._scan_step(s.rescan, inp)
                if choice is not None:
                    s.rescan = None
            if choice is not None and choice.t_hat_s is not None and choice.plan is not None:
                event = f"fixed time became infeasible ({plan.reason}); new {choice.reason}"
                s.t_hat_s = choice.t_hat_s
                s.choice_target = np.asarray(choice.plan.target, dtype=float)
                s.better = None
                timing = choice
                if choice.planned_at_s == v.t_s:
                    plan, target = choice.plan, np.asarray(choice.plan.target)
                else:
                    target = np.asarray(st.predict(np.array([s.t_hat_s])), dtype=float).reshape(3)
                    plan = plan_interception(v.position, v.velocity, a0, target, s.t_hat_s - v.t_s, limits, vol,
                                             jerk_hint=self._jerk_hint())
            elif best is not None and best.ok:
                # no other time is feasible (yet): keep flying at the nearest reachable point, the
                # prediction may still come back (the paper saw the point move by 0.55 m)
                plan, event = best, (f"target {100 * shift:.1f} cm out of reach; "
                                     + ("choosing the time again" if s.rescan is not None
                                        else "no other time feasible") + ": best effort")
            elif plan.flyable_over_rate:
                pass  # flown below: over the rate limit, closed loop on the prediction
            elif law.state.ref_plan is not None and law.state.ref_plan.t_hat is not None and (
                    s.rescan is not None or dt < BEST_EFFORT_HORIZON_S):
                # nothing to plan this tick: the last interception plan still leads to the ball's
                # neighbourhood; flown open loop while the time is chosen again or impact is this close
                thrust, rates = law.command_from_ref(v)
                return TickOutput(inp.t_s, Mode.INTERCEPT, f"intercepting at t_hat {s.t_hat_s:.3f}: on the last "
                                  f"plan", True, thrust, rates, t_hat_s=s.t_hat_s,
                                  target_m=tuple(map(float, target)),
                                  event=f"no plan at the fixed time ({plan.reason}): flying the last plan")
            else:
                why = choice.reason if choice is not None else "no plan to fly"
                s.rescan = None
                return with_event(ctl.recovery.stop_intercept(inp, f"interception abandoned: {plan.reason}; {why}"),
                                  f"interception abandoned: {plan.reason}; {why}")
        if plan.flyable_over_rate:
            # committed to this throw and nothing within the rate limit intercepts: flying over it
            # beats abandoning the throw (the autopilot clamps the rates it cannot follow); logged
            event = f"flying over the rate limit: {plan.reason}" + (f" ({event})" if event else "")
            plan = dataclasses.replace(plan, status=PlanStatus.OK)
        if not plan.ok:
            s.rescan = None
            return with_event(ctl.recovery.stop_intercept(inp, f"interception abandoned: {plan.reason}"),
                              f"interception abandoned: {plan.reason}")
        if plan.bounds is not None:
            s.bounds = plan.bounds
        if plan.axes is None:
            s.jerk_mps3 = None
        else:  # the scan's plans are made at the choice's limits, every other one at the vehicle's
            made_with = ctl.choice_limits if timing is not None and plan is timing.plan and \
                timing.limits_label == MARGIN_LABEL else limits
            s.jerk_mps3 = tuple(float(x * j) for x, j in zip(plan.jerk_scales, made_with.j_max))
        if s.rescan is None:
            event = "; ".join(x for x in (event, self._choose_better(inp, target, vol)) if x)
        thrust, rates = law.command_from_plan(plan, v)
        finish = "pass_through" if plan is not arrival else ctl.cfg.mission.finish
        how = "" if plan is not arrival else f": {FINISH_TEXT[finish]}"
        return TickOutput(inp.t_s, Mode.INTERCEPT, f"intercepting at t_hat {s.t_hat_s:.3f}{how}", True, thrust,
                          rates, plan=plan, t_hat_s=s.t_hat_s, target_m=tuple(map(float, target)), timing=timing,
                          event=event, finish=finish)

    def _choose_better(self, inp: TickInput, target: np.ndarray, vol: Volume) -> str:
        """Choose t_hat again when the prediction has moved: once the predicted point at t_hat is
        mission.rechoose_shift_m from where it was when the time was chosen, a scan of the strategy's
        own (one step per tick, beside the interception) judges the throw afresh; its time replaces
        t_hat only if it is clearly better: the time being flown lies within mission.rechoose_edge_s of
        an end of the new feasible range (or outside it) and the new time is that far from it. Not in
        the last BEST_EFFORT_HORIZON_S x 2. The event text, or ""."""
        s, mc = self.state, self.ctl.cfg.mission
        assert s.t_hat_s is not None
        if mc.rechoose_shift_m <= 0.0 or s.t_hat_s - inp.t_s < 2.0 * BEST_EFFORT_HORIZON_S:
            s.better = None
            return ""
        if s.better is None:
            if s.choice_target is None or float(np.linalg.norm(target - s.choice_target)) < mc.rechoose_shift_m:
                return ""
            s.better = self._new_scan(volume=vol)
        choice = self._scan_step(s.better, inp)
        if choice is None:
            return ""
        s.better = None
        moved = float(np.linalg.norm(target - s.choice_target)) if s.choice_target is not None else 0.0
        s.choice_target = np.asarray(target, dtype=float)  # judged for this prediction: again after a new move
        feas = choice.feasible_times
        if choice.t_hat_s is None or not feas:
            return ""
        edge = mc.rechoose_edge_s
        marginal = not (feas[0] + edge <= s.t_hat_s <= feas[-1] - edge)
        if not marginal or abs(choice.t_hat_s - s.t_hat_s) < edge:
            return ""
        old, s.t_hat_s = s.t_hat_s, choice.t_hat_s
        self.tally.rechosen += 1
        if choice.plan is not None:
            s.choice_target = np.asarray(choice.plan.target, dtype=float)
        return (f"t_hat chosen again: the prediction moved {100 * moved:.0f} cm, t_hat {old - inp.t_s:.3f} s ahead "
                f"lay at the edge of the feasible {feas[0] - inp.t_s:.3f}..{feas[-1] - inp.t_s:.3f} s; now "
                f"{choice.reason}")

    def _arrival(self, v: VehicleEstimate, a0: np.ndarray, target: np.ndarray, dt: float,
                 vol: Volume) -> InterceptionPlan | None:
        """The finish (mission.finish) where it can be flown, else None (the paper's plan through the
        point at t_hat). ``arrive_hold``: at rest at the interception point mission.finish_lead_s
        before t_hat, then wait (forgives timing and along-track error); ``arrive_along``: at the
        point at t_hat moving at mission.finish_along_mps along the ball's predicted velocity, after
        at least the lead at that velocity. Inside the lead the arrival is asked only to end by t_hat."""
        mc = self.ctl.cfg.mission
        limits = self.ctl.limits
        if mc.finish == "pass_through":
            return None
        lead = mc.finish_lead_s if dt > mc.finish_lead_s else 0.0
        if mc.finish == "arrive_hold":
            return plan_arrival(v.position, v.velocity, a0, target, dt, lead, limits, vol)
        assert self.state.t_hat_s is not None
        _, vb = self.throw.predict_states(np.array([self.state.t_hat_s]))
        if not float(np.linalg.norm(vb[0])) > 0.0:
            return None
        return plan_arrival_along(v.position, v.velocity, a0, target, dt, lead, limits, vol,
                                  v_along_mps=mc.finish_along_mps, direction=vb[0])

    def _replan(self, v: VehicleEstimate, a0: np.ndarray, target: np.ndarray, dt: float,
                vol: Volume) -> InterceptionPlan:
        """This tick's plan through the point at the fixed t_hat, from the estimated state.

        With mission.keep_split: first the maneuver being flown, continued (the last flown plan's
        split and jerk bounds, ``plan_continued``), then that split with the rate held (the jerk
        lowered where it binds), each taken when it is within the volume and the rate limit and aims
        within KEEP_SPLIT_AIM_M of the target. Else, and without keep_split, the search afresh (the
        paper's replan: a new split and new jerk bounds each tick, a new maneuver each tick, whose
        patchwork used up the choice's margin near the edge of the reach: docs/design.md)."""
        s = self.state
        limits = self.ctl.limits
        scales = self._jerk_hint()
        if self.ctl.cfg.mission.keep_split and s.bounds is not None and scales is not None:
            same, shift = plan_continued(v.position, v.velocity, a0, target, dt, s.bounds, scales, limits, vol)
            if same.ok and shift < KEEP_SPLIT_AIM_M:
                return same
            kept, shift = plan_with_bounds(v.position, v.velocity, a0, target, dt, s.bounds, limits, vol,
                                           criterion="the split kept")
            if kept.ok and shift < KEEP_SPLIT_AIM_M:
                return kept
        return plan_interception(v.position, v.velocity, a0, target, dt, limits, vol, jerk_hint=scales)

    def _jerk_hint(self) -> tuple[float, float, float] | None:
        """The last flown plan's jerk bounds as factors of the vehicle's (the search's hint and the
        continued maneuver's), or None."""
        j = self.state.jerk_mps3
        if j is None:
            return None
        return tuple(min(x / jm, 1.0) for x, jm in zip(j, self.ctl.limits.j_max))

    def _slightly_over(self, plan: InterceptionPlan) -> bool:
        """Flyable only over the rate limit, by at most controller.over_rate_factor."""
        return (plan.flyable_over_rate
                and plan.max_body_rate <= self.ctl.cfg.controller.over_rate_factor * self.ctl.limits.omega_max)
