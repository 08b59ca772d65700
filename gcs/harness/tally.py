"""The throws of a sitl run, counted: the simulator's results paired with the controller's records.

Memory does not grow with the number of throws: every count covers all throws, the results are
kept for the latest RESULTS_KEPT, distances and tick times go into streaming quantiles.
"""

from __future__ import annotations

import collections
import dataclasses
import math
import time
from typing import Callable

from gcs.harness.bursts import BurstCounts
from gcs.harness.matching import BallPosition, TrackSighting, assign_records
from gcs.mission.controller import Mode, TickOutput
from gcs.streaming_stats import QuantileSketch, RecentLog

RESULTS_KEPT = 1000  # per-throw results listed in the summary (the latest); the aggregates count all


class ThrowTally:
    """Pairs the simulator's per-throw results with the controller's throw records, counts them, keeps
    the body rates while intercepting (planned and commanded, against the limit), prints progress.

    Matching: in lockstep (one clock) a record belongs to the last throw released at or before the tick
    its scan started; in real time (two clocks) record k belongs to throw k. A throw is decided when
    the next throw's first result arrives (or at :meth:`finish`): by then every record of it exists,
    also one written after its own result. More than one record for a ball counts as extra detections.
    A burst (results with a ``burst_index``: several balls a throw, their results in any order) is one
    throw here: its records are shared among its balls by where each record's track was first seen
    (:mod:`gcs.harness.matching`, the sightings noted from every tick's output), a ball without one
    is not detected; each ball is then decided as a throw of its own, in its order in the burst.

    Bounded: results are kept for the latest RESULTS_KEPT throws, tick times and distances go into
    streaming quantiles (0.5 %); every count covers all throws."""

    def __init__(self, n: int, quiet: bool, records: Callable[[int], list] | None = None,
                 by_time: bool = True, omega_max_radps: float = math.inf,
                 truth: Callable[[dict], tuple[bool | None, str]] | None = None,
                 ball_position: BallPosition | None = None, balls_per_burst: int = 1,
                 burst_truth: Callable[[list[dict]], tuple[bool | None, str]] | None = None) -> None:
        self.n = n
        self.burst_truth = burst_truth  # BurstTruthCheck: a burst as one chain (None: not checked)
        self.ball_position = ball_position  # a burst ball's true position at a time (None: bursts by time)
        self.sightings: dict[int, TrackSighting] = {}  # by throw id: where its track was first seen
        self.bursts = BurstCounts(balls_per_burst) if balls_per_burst > 1 else None
        """Per-ball and per-burst figures (None: one ball a throw)."""
        self.truth = truth  # TruthCheck (None: not checked)
        self.truth_feasible = self.hits_among_truth_feasible = 0
        self.truth_feasible_not_attempted = self.truth_feasible_refused_first_look = self.truth_unknown = 0
        self.truth_feasible_lost_to_first_look = 0  # not attempted, refused at its only judgement
        self.quiet = quiet
        self.records = records  # Controller.throw_records_after: (the records after the first k, total made)
        self.by_time = by_time
        self._taken = 0  # records the controller has made so far (read up to here)
        self._ahead: list = []  # records read but not yet matched to a result
        self._pending: list[dict] = []  # the latest throw's results (a burst's balls), decided when the next comes
        self.received = 0  # results received (results.total lags by the one pending)
        self.stray_detections = 0  # lockstep: records before the first release
        self.results: RecentLog = RecentLog(RESULTS_KEPT)
        """The latest results, each with its "decision"; results.total counts every throw."""
        self.decisions: collections.Counter = collections.Counter()
        self.hits = self.attempted = self.hits_among_attempted = 0
        self.feasible = self.feasible_not_attempted = self.extra_detections = 0
        self.closest_m = QuantileSketch()
        self.closest_attempted_m = QuantileSketch()
        self.entry_m = QuantileSketch()
        self.t0 = time.monotonic()
        # ticks that ran a step of an interception-time scan, and their peer: interception ticks without one;
        # "controller" is the controller's tick as the loop times it (wall), "loop" the whole loop tick
        # (lockstep only: wall and thread CPU time)
        self.ticks: dict[str, QuantileSketch] = {k: QuantileSketch() for k in (
            "scan_controller", "scan_loop", "scan_loop_cpu", "intercept_controller", "intercept_loop",
            "intercept_loop_cpu", "chain_choice_controller", "chain_choice_loop", "chain_choice_loop_cpu")}
        self.tick_max_ms: dict[str, float] = {}
        self.omega_max = omega_max_radps
        self.rates = dict(intercept_ticks=0, planned_over_ticks=0, flown_over_limit_ticks=0, best_effort_ticks=0,
                          planned_max_radps=0.0, commanded_max_radps=0.0, commanded_over_ticks=0, arrival_ticks=0)

    def _note_rates(self, out: TickOutput) -> None:
        """On interception ticks: the flown plan's peak rate up to t_hat and the roll/pitch rate
        commanded (plan plus attitude feedback, after the controller's clamp)."""
        if out.mode is not Mode.INTERCEPT or out.plan is None:
            return
        r = self.rates
        r["intercept_ticks"] += 1
        planned = float(out.plan.max_body_rate)
        commanded = math.hypot(out.body_rates_flu_radps[0], out.body_rates_flu_radps[1])
        r["planned_over_ticks"] += planned > self.omega_max + 1e-9
        r["commanded_over_ticks"] += commanded > self.omega_max + 1e-9
        r["flown_over_limit_ticks"] += "flying over the rate limit" in out.event
        r["best_effort_ticks"] += "best effort" in out.event
        r["arrival_ticks"] += out.finish not in ("", "pass_through")  # flown on the mission.finish arrival
        r["planned_max_radps"] = max(r["planned_max_radps"], planned)
        r["commanded_max_radps"] = max(r["commanded_max_radps"], commanded)

    def rate_summary(self) -> dict:
        r = dict(self.rates, omega_max_radps=self.omega_max)
        n = max(r["intercept_ticks"], 1)
        for k in ("planned_over", "commanded_over", "best_effort", "flown_over_limit", "arrival"):
            r[k + "_fraction"] = r[k + "_ticks"] / n
        return r

    def note_tick(self, out, controller_ms: float | None, loop_ms: float | None = None,
                  loop_cpu_ms: float | None = None) -> None:
        self._note_rates(out)
        self._note_sighting(out)
        kind = ("chain_choice" if out.chain_choice else "scan" if out.scan_step
                else ("intercept" if out.mode is Mode.INTERCEPT else None))
        if kind is None or controller_ms is None:
            return
        for part, x in (("controller", controller_ms), ("loop", loop_ms), ("loop_cpu", loop_cpu_ms)):
            if x is not None:
                key = f"{kind}_{part}"
                self.ticks[key].append(x)
                self.tick_max_ms[key] = max(self.tick_max_ms.get(key, x), x)

    def _note_sighting(self, out: TickOutput) -> None:
        """The first in-flight snapshot of each throw id (bursts' records are matched by it; forgotten
        once the throw's records are decided)."""
        for th in out.throws or (out.throw,):   # several balls: every lifecycle's
            if th is None or th.snapshot is None or th.throw_id in self.sightings:
                continue
            snap = th.snapshot
            self.sightings[th.throw_id] = TrackSighting(th.throw_id, float(snap.t_s),
                                                        tuple(float(x) for x in snap.position))

    def _pull(self) -> None:
        """Read the controller's new records (as soon as a result comes: its log is bounded), and the
        records read but not yet matched as they stand now: with several balls in the air a record
        can be read while its ball is still judged (another ball's result came), and is brought up
        to date in place by the controller."""
        if self.records is not None:
            n = len(self._ahead)
            fresh, total = self.records(self._taken - n)
            if n and len(fresh) == n + total - self._taken:  # none of them fell out of the bound
                now = {x.throw_id: x for x in fresh[:n]}
                self._ahead = [now.get(x.throw_id, x) for x in self._ahead]
            # the records made since the last read: the last (total - taken) of fresh, or all of fresh when
            # the controller made more than its bounded log keeps
            if total > self._taken:
                self._ahead.extend(fresh[max(len(fresh) - (total - self._taken), 0):])
            self._taken = total

    def _records_for(self, r: dict, next_release_s: float | None) -> list:
        """The records of a throw (a burst: of all its balls; ``r`` its first ball's result)."""
        self._pull()
        if not self.by_time:
            return [self._ahead.pop(0)] if self._ahead else []
        rel = r["release_time_s"]
        mine = [x for x in self._ahead if x.detected_s >= rel and (next_release_s is None or x.detected_s < next_release_s)]
        self.stray_detections += sum(1 for x in self._ahead if x.detected_s < rel)  # before the first release
        self._ahead = [x for x in self._ahead if next_release_s is not None and x.detected_s >= next_release_s]
        return mine

    @staticmethod
    def decision(recs: list) -> str:
        if not recs:
            return "not detected"
        return "accepted" if any(x.decision == "accepted" for x in recs) else recs[0].decision

    def add(self, r: dict) -> None:
        """A simulator result. The throw before it is decided when this one starts a new throw: all of
        its records exist by the time the next throw's result comes (a scan still running when its ball
        landed writes "lost" a tick after the result). A burst's later balls join their first."""
        self.received += 1
        self._pull()
        if self._pending and not _same_throw(self._pending[0], r):
            self._decide_throw(self._pending, r["release_time_s"])
            self._pending = []
        self._pending.append(r)

    def finish(self) -> None:
        """Decide the last throw (at the end of the run, every record is in)."""
        if self._pending:
            self._decide_throw(self._pending, None)
            self._pending = []

    def _decide_throw(self, balls: list[dict], next_release_s: float | None) -> None:
        """A throw's records shared among its balls (one ball: all of them), each ball decided."""
        balls = sorted(balls, key=_ball_order)
        if not self.by_time:
            for r in balls:
                self._decide(r, self._records_for(r, next_release_s))
            return
        first = min(balls, key=lambda b: b["release_time_s"])
        recs = self._records_for(first, next_release_s)
        matches = assign_records(recs, balls, self.sightings, self.ball_position)
        for rec in recs:
            self.sightings.pop(rec.throw_id, None)
        for tid in [k for k, s in self.sightings.items() if next_release_s is None or s.t_s < next_release_s]:
            del self.sightings[tid]  # tracks seen in this throw's window that made no record
        burst = balls[0].get("burst_index") is not None
        chain: dict = {}
        if burst and len(balls) > 1:
            btf, bwhy = self.burst_truth(balls) if self.burst_truth is not None else (None, "not checked")
            chain = dict(burst_truth_feasible=btf, burst_truth_reason=bwhy)
        no_ball = [dict(dataclasses.asdict(rec), distance_m=m.distance_m) for rec, m in zip(recs, matches)
                   if m.ball is None]  # kept with the burst's first ball
        decided = []
        for i, r in enumerate(balls):
            mine = [(rec, m) for rec, m in zip(recs, matches) if m.ball == i]
            extra = {} if not burst else dict(chain, record_matches=[
                dict(throw_id=rec.throw_id, by=m.by, distance_m=m.distance_m) for rec, m in mine])
            if burst and i == 0:
                extra["no_ball_records"] = no_ball
            decided.append(self._decide(r, [rec for rec, _ in mine], extra))
        if self.bursts is not None and burst:
            self.bursts.add_burst(decided, no_ball_detections=len(no_ball))

    def _decide(self, r: dict, recs: list, extra: dict | None = None) -> dict:
        """One ball decided with its records; the result as kept (with its decision and truth)."""
        dec = self.decision(recs)
        tf, why = self.truth(r) if self.truth is not None else (None, "not checked")
        # every field of every controller record of this throw, whatever fields ThrowRecord has
        r = dict(r, decision=dec, truth_feasible=tf, truth_reason=why,
                 records=[dataclasses.asdict(x) for x in recs], **(extra or {}))
        if tf is None:
            self.truth_unknown += 1
        elif tf:
            self.truth_feasible += 1
            self.hits_among_truth_feasible += bool(r["hit"])
            self.truth_feasible_not_attempted += dec != "accepted"
            # refused at the first look: a record that was judged again, or refused at its one judgement
            first_refused = bool(recs) and (recs[0].judgements > 1 or recs[0].decision == "refused")
            self.truth_feasible_refused_first_look += first_refused
            self.truth_feasible_lost_to_first_look += (dec != "accepted" and bool(recs) and recs[0].judgements == 1
                                                       and recs[0].decision == "refused")
        self.results.append(r)
        self.decisions[dec] += 1
        self.extra_detections += max(0, len(recs) - 1)
        feasible = any(x.feasible for x in recs)
        self.feasible += feasible
        self.feasible_not_attempted += feasible and dec != "accepted"
        self.hits += bool(r["hit"])
        self.attempted += dec == "accepted"
        self.hits_among_attempted += dec == "accepted" and bool(r["hit"])
        self.closest_m.append(r["distance_m"])
        if dec == "accepted":
            self.closest_attempted_m.append(r["distance_m"])
        if r.get("entry_distance_m") is not None:
            self.entry_m.append(r["entry_distance_m"])
        if not self.quiet:
            k = self.results.total
            dist = f"closest {r['distance_m'] * 100:5.1f} cm"
            if r.get("entry_distance_m") is not None:
                dist += f" (entered {r['entry_distance_m'] * 100:.1f} cm)"
            truth = {True: "truth feasible", False: "truth infeasible", None: "truth unknown"}[tf]
            ball = "" if r.get("burst_index") is None else f" burst {r['burst_index']} ball {r['ball_in_burst']}"
            print(f"throw {k:4d}/{self.n}{ball}: {'HIT ' if r['hit'] else 'miss'} {dist}  "
                  f"({dec}, {truth}; drag {r['drag_per_m']:.3f} 1/m)   hits so far {self.hits}/{k}  "
                  f"[{time.monotonic() - self.t0:.0f} s]", flush=True)
        return r

    def tick_stats(self, key: str) -> dict:
        s = self.ticks[key]
        return dict(n=s.count, **s.percentiles((50, 90, 99)), max=self.tick_max_ms.get(key))


def _same_throw(a: dict, b: dict) -> bool:
    """Two results of one throw: balls of the same burst (results without a burst are throws of one)."""
    return a.get("burst_index") is not None and a.get("burst_index") == b.get("burst_index")


def _ball_order(r: dict) -> tuple:
    return (r.get("ball_in_burst") or 0, r["release_time_s"])


def result_dict(r) -> dict:
    """A simulator result (a ThrowResult or a results-file line) as a JSON-ready dict: tuples as lists."""
    d = dataclasses.asdict(r) if dataclasses.is_dataclass(r) else dict(r)
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}
