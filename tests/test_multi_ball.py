"""Several balls in flight at once: the marker tracker keeps more than one ball, each ball feeds its own
estimator (slots), ball rigid bodies as a list, throw ids shared by several lifecycles, and the
controller flying a chain through a pair thrown 0.8 s apart (lockstep, the bursts profile)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from gcs.estimation.ball_slots import BallSlots
from gcs.estimation.markers import MarkerTracker, MarkerTrackerParams
from gcs.io.natnet_client import ball_roles, client_config_from
from gcs.config import default_config
from gcs.mission.throw import BallView, ThrowRules, ThrowTracker
from gcs.estimation.ball import BallEstimator

G = 9.81


def _path(p0, v0, t):
    """Drag-free ballistic positions (N, 3) at times t [s] after release."""
    t = np.asarray(t, dtype=float)[:, None]
    return np.asarray(p0) + np.asarray(v0) * t + 0.5 * np.array([0.0, 0.0, -G]) * t * t


def _two_balls(seed=1, gap_s=0.4, rate_hz=200.0, ghost_off_m=None):
    """Frames (t, (N, 3)) of two balls released gap_s apart from opposite sides, 1 mm noise, a static stray,
    markers shuffled; ``ghost_off_m``: a marker riding that far beside the first ball."""
    rng = np.random.default_rng(seed)
    b1 = (np.array([4.0, 0.3, 1.6]), np.array([-4.0, -0.3, 3.5]))
    b2 = (np.array([-3.8, 2.0, 1.8]), np.array([3.6, -1.8, 3.2]))
    frames = []
    for t in np.arange(0.0, 1.2, 1.0 / rate_hz):
        pts = [np.array([0.5, -1.0, 0.02])]
        for (p0, v0), t0 in ((b1, 0.0), (b2, gap_s)):
            if t >= t0:
                p = _path(p0, v0, [t - t0])[0]
                if p[2] > 0.05:
                    pts.append(p)
                    if ghost_off_m is not None and t0 == 0.0:
                        pts.append(p + np.array([0.0, ghost_off_m, 0.0]))
        pts = np.array(pts) + rng.normal(0.0, 0.001, (len(pts), 3))
        frames.append((float(t), pts[rng.permutation(len(pts))]))
    return frames, b1, b2


def test_two_balls_in_flight_are_both_kept_each_with_its_own_samples():
    frames, b1, b2 = _two_balls()
    tr = MarkerTracker(MarkerTrackerParams(max_balls=2))
    confirmed, samples = [], {}
    for t, pts in frames:
        u = tr.update(t, pts)
        for b in u.balls:
            if b.new:
                confirmed.append((t, b.track_id))
            samples.setdefault(b.track_id, []).extend(b.samples)
        assert len(u.balls) <= 2
    assert len(confirmed) == 2 and confirmed[0][1] != confirmed[1][1]
    assert 0.0 < confirmed[0][0] < 0.2 and 0.4 < confirmed[1][0] < 0.6
    for (_, tid), ((p0, v0), t0) in zip(confirmed, ((b1, 0.0), (b2, 0.4))):
        ts = np.array([s[0] for s in samples[tid]])
        ps = np.array([s[1] for s in samples[tid]])
        err = np.linalg.norm(ps - _path(p0, v0, ts - t0), axis=1)
        assert len(ts) > 60 and err.max() < 0.01, "each ball's samples are its own"


def test_with_one_ball_kept_the_second_stays_a_candidate_as_before():
    frames, _, _ = _two_balls()
    tr = MarkerTracker(MarkerTrackerParams())  # max_balls 1: the tracker of one ball
    ups = [tr.update(t, pts) for t, pts in frames]
    news = [u for u in ups if u.new_ball]
    assert len(news) >= 1 and all(len(u.balls) <= 1 for u in ups)
    assert any("is ballistic too; ball track" in e for u in ups for e in u.events)
    for u in ups:  # the old fields are the one ball's
        assert u.ball_track_id == (u.balls[0].track_id if u.balls else None)
        assert list(u.ball_samples) == (list(u.balls[0].samples) if u.balls else [])


def test_a_ghost_riding_along_the_ball_is_its_double_not_a_second_ball():
    frames, _, _ = _two_balls(gap_s=5.0, ghost_off_m=0.05)
    tr = MarkerTracker(MarkerTrackerParams(max_balls=2))
    ups = [tr.update(t, pts) for t, pts in frames]
    assert sum(b.new for u in ups for b in u.balls) == 1
    assert max(len(u.balls) for u in ups) == 1


def test_ball_slots_keep_a_ball_in_its_slot_and_give_a_new_one_the_slot_free_longest():
    s = BallSlots(3)
    assert s.assign([5], [5]) == {5: 0}
    assert s.assign([5, 7], [7]) == {5: 0, 7: 1}
    assert s.assign([7], []) == {7: 1}           # 5 ended: slot 0 is free, slot 2 never used
    assert s.assign([7, 9], [9]) == {7: 1, 9: 2}  # the slot of the ball just ended waits
    assert s.assign([9], []) == {9: 2}            # 7 ended after 5: slot 0 is free the longest
    assert s.assign([9, 11], [11]) == {9: 2, 11: 0}
    assert s.assign([9, 11, 12, 13], [12, 13]) == {9: 2, 11: 0, 12: 1} and s.refused == 1
    one = BallSlots(1)
    assert [one.assign([t], [t]) for t in (1, 2)] == [{1: 0}, {2: 0}]  # one slot: every ball in it


def test_ball_bodies_as_a_list_are_roles_ball_ball2():
    assert ball_roles("ball") == [("ball", "ball")]
    assert ball_roles("ball, ball2,#9") == [("ball", "ball"), ("ball2", "ball2"), ("ball3", "#9")]
    cfg = default_config()
    nat = cfg.natnet.__class__(**{**cfg.natnet.__dict__, "ball_source": "rigid_body", "ball_body": "ball,#9"})
    bodies = client_config_from(nat).bodies
    assert bodies["ball"] == "ball" and bodies["ball2"] == 9


def test_lifecycles_share_one_sequence_of_throw_ids():
    rules = ThrowRules(0.5, 0.3, 0.1, (-10.0, -10.0), (10.0, 10.0))
    n = [0]

    def next_id():
        n[0] += 1
        return n[0]

    a, b = ThrowTracker(rules), ThrowTracker(rules)
    a.share_ids(next_id)
    b.share_ids(next_id)
    est = BallEstimator.from_config(default_config())
    p0, v0 = np.array([3.0, 0.0, 1.5]), np.array([-3.0, 0.0, 3.0])
    for t in np.arange(0.0, 0.2, 0.01):
        est.update(float(t), _path(p0, v0, [t])[0])
    view = BallView(0.2, True, False, est.state, est.tracks)
    assert est.in_flight
    assert a.update(view, 0.2).throw_id == 1 and b.update(view, 0.2).throw_id == 2


def test_a_pair_thrown_0_8_s_apart_is_flown_as_a_chain(tmp_path, monkeypatch):
    """Lockstep, the bursts profile, two pairs: a chain is chosen while the first ball is intercepted,
    every throw id is named in the ticks' output, and each ball has a record of its own."""
    from gcs.cli.sitl import profile_path
    from gcs.harness.lockstep import run_lockstep
    from sim_bridge.config import load_sitl_config

    monkeypatch.chdir(tmp_path)
    cfg = load_sitl_config(profile_path("bursts"))
    seen: set[int] = set()
    chains: list = []

    def on_tick(t, w, c, loop, world):
        out = loop.last_output
        seen.update(th.throw_id for th in out.throws if th.in_flight)
        if out.chain is not None:
            chains.append(out.chain)

    s = run_lockstep(cfg, 4, 1, 120.0, None, True, on_tick=on_tick)
    assert chains and all(len(c.legs) >= 2 and c.ok for c in chains)
    assert any("chain chosen" in e for _, e in s.get("events", [])) or chains
    recs = s["throw_records"]
    assert len({r["throw_id"] for r in recs}) == len(recs) and len(recs) >= 4
    assert {r["throw_id"] for r in recs} <= seen
    both = [r for r in s["results"] if r["ball_in_burst"] == 2 and r["records"]]
    assert both, "no second ball with a record of its own"


def test_a_ball_knocked_away_is_never_judged_also_after_the_last_ball_of_a_chain(tmp_path, monkeypatch):
    """Rigid bodies keep their names through a hit, so the last ball of a pair, knocked away, comes back
    as a new throw next to the vehicle: it is named as the ball knocked away and never judged (no
    record that no ball's true path explains; before, one refused record per pair)."""
    from gcs.cli.sitl import profile_path
    from gcs.config import config_with
    from gcs.harness.lockstep import run_lockstep
    from sim_bridge.config import load_sitl_config

    monkeypatch.chdir(tmp_path)
    cfg = config_with(load_sitl_config(profile_path("bursts")), sim__mocap__ball_as="rigid_body",
                      natnet__ball_source="rigid_body", natnet__ball_body="ball,ball2,ball3")
    events: list[str] = []

    def on_tick(t, w, c, loop, world):
        if loop.last_output.event:
            events.append(loop.last_output.event)

    s = run_lockstep(cfg, 4, 1, 120.0, None, True, on_tick=on_tick)
    knocked = [e for e in events if "the ball knocked away" in e]
    assert len(knocked) >= 3, knocked  # both balls of a pair, at least once after the last
    assert sum(len(r.get("no_ball_records") or []) for r in s["results"]) == 0
    assert sum(bool(r["hit"]) for r in s["results"]) >= 3


def test_a_choice_made_step_by_step_is_the_choice_made_at_once():
    from gcs.mission.chain_choice import BallWindow, choose_chain, choose_chain_steps
    from gcs.planning import VehicleLimits, Volume

    cfg = default_config()
    limits, vol = VehicleLimits.from_config(cfg.vehicle), Volume.from_config(cfg.arena)
    hover = np.array(cfg.arena.hover_point_m, dtype=float)
    balls = []
    for name, (p0, v0), t0 in (("a", (np.array([4.0, 0.3, 1.6]), np.array([-4.0, -0.3, 3.5])), 0.0),
                               ("b", (np.array([-3.8, 2.0, 1.8]), np.array([3.6, -1.8, 3.2])), 0.8)):
        t = np.arange(1.0, 2.2, 0.01)
        p = _path(p0, v0, t - t0)
        keep = p[:, 2] > 0.5
        balls.append(BallWindow(name, t[keep], p[keep]))
    at_once = choose_chain(0.9, hover, np.zeros(3), np.zeros(3), balls, limits, vol)
    steps = choose_chain_steps(0.9, hover, np.zeros(3), np.zeros(3), balls, limits, vol)
    kinds = []
    while True:
        try:
            kinds.append(next(steps))
        except StopIteration as done:
            spread = done.value
            break
    # a cheap chain is one step (False), a chain planned in full one per evaluation of its gain search and
    # stop check (True each)
    assert len(kinds) >= spread.chains_planned > 1 and any(kinds) and not all(kinds)
    assert kinds.count(False) < spread.chains_planned
    assert (spread.order, spread.times_s, spread.reason, spread.dropped) == (
        at_once.order, at_once.times_s, at_once.reason, at_once.dropped)
    # the work tally given to it: the same choice, and the searches of every chain it planned added up,
    # growing with the steps (a cheap chain's two searches at least, a chain of one a search of its own)
    from support.choice_steps import run_tallied

    from gcs.planning.chain import SearchWork
    work = SearchWork()
    counted, tally = run_tallied(choose_chain_steps(0.9, hover, np.zeros(3), np.zeros(3), balls, limits, vol,
                                                    work=work), work)
    assert (counted.order, counted.times_s, counted.reason) == (at_once.order, at_once.times_s, at_once.reason)
    assert tally == sorted(tally) and tally[0] >= 1 and tally[-1] >= 2 * len(tally) // 2


def test_a_chain_of_one_counts_its_plans_searches_and_a_chain_of_two_at_least_its_legs():
    from gcs.planning import VehicleLimits, Volume
    from gcs.planning.chain import Interception, SearchWork, plan_chain
    from gcs.planning.finish import plan_interception_with_stop

    cfg = default_config()
    limits, vol = VehicleLimits.from_config(cfg.vehicle), Volume.from_config(cfg.arena)
    hover = np.array(cfg.arena.hover_point_m, dtype=float)
    z = np.zeros(3)
    one = [Interception((0.6, -0.4, 1.7), 0.6, "a")]
    work = SearchWork()
    plan = plan_chain(hover, z, z, one, limits, vol, work=work)
    alone = plan_interception_with_stop(hover, z, z, np.array(one[0].target_m), 0.6, limits, vol, "middle")
    assert plan.ok and work.evaluations == alone.n_candidates > 0
    two = [Interception((0.6, -0.4, 1.7), 0.6, "a"), Interception((-0.5, 0.5, 1.4), 1.4, "b")]
    work = SearchWork()
    plan = plan_chain(hover, z, z, two, limits, vol, work=work)
    assert plan.ok and plan.evaluations > 1
    assert work.evaluations >= sum(leg.plan.n_candidates for leg in plan.legs) >= 2


def test_a_choice_s_ticks_stop_at_the_work_bound(tmp_path, monkeypatch):
    """Lockstep, the bursts profile: each tick of a chain choice runs its steps until the step budget or
    until its steps have made mission.scan_evaluations_per_tick search evaluations (the step that crosses
    it is the tick's last); with the bound at 1, every tick of a choice is one step."""
    from gcs.cli.sitl import profile_path
    from gcs.config import config_with
    from gcs.harness.lockstep import run_lockstep
    from gcs.mission import chaining
    from sim_bridge.config import load_sitl_config

    monkeypatch.chdir(tmp_path)
    calls: list[tuple[int | None, list[int]]] = []
    advance = chaining.MultiBall._advance

    current: dict[int, list[int]] = {}  # a choice's work tally -> the tally after each step of this tick
    choose = chaining.choose_chain_steps

    def counted(*a, work, **k):  # every stage's steps, counted as they are taken
        g = choose(*a, work=work, **k)
        while True:
            try:
                next(g)
            except StopIteration as done:
                return done.value
            current[id(work)].append(work.evaluations)
            yield

    def spy(self, pending, budget=chaining.CHOICE_BUDGET_PER_TICK):
        current[id(pending.work)] = seen = [pending.work.evaluations]
        out = advance(self, pending, budget)
        calls.append((budget, seen))
        return out

    monkeypatch.setattr(chaining, "choose_chain_steps", counted)
    monkeypatch.setattr(chaining.MultiBall, "_advance", spy)
    for bound in (100, 1):
        calls.clear()
        cfg = config_with(load_sitl_config(profile_path("bursts")), mission__scan_evaluations_per_tick=bound)
        s = run_lockstep(cfg, 4, 1, 120.0, None, True)
        ticks = [(b, seen) for b, seen in calls if b is not None and len(seen) > 1]
        assert ticks, "no chain choice ran"
        for budget, seen in ticks:
            n = len(seen) - 1  # steps this tick
            assert n <= budget
            # every step but the last began under the bound
            assert all(w - seen[0] < bound for w in seen[:-1]), (bound, seen)
        if bound == 1:
            assert all(len(seen) - 1 == 1 for _, seen in ticks)
        else:
            assert any(len(seen) - 1 > 1 for _, seen in ticks)
        assert sum(bool(r["hit"]) for r in s["results"]) >= 3



def _in_flight(tid, now, p0, v0, released_s, offset_m=np.zeros(3)):
    """A ball lifecycle in flight at ``now``: the drag-free path of (p0, v0) released at ``released_s``
    [s], moved by ``offset_m``."""
    from gcs.estimation.ball import BallState
    from gcs.mission.throw import ThrowPhase, ThrowStatus

    dt = now - released_s
    p = _path(p0, v0, [dt])[0] + np.asarray(offset_m)
    v = np.asarray(v0) + np.array([0.0, 0.0, -G]) * dt
    return ThrowStatus(now, ThrowPhase.IN_FLIGHT, tid, BallState(now, p, v, 0.0, np.eye(7) * 1e-6), started_s=now)


_PAIR = ((np.array([4.0, 0.3, 1.6]), np.array([-3.0, -0.2, 5.5]), 0.0),
         (np.array([-3.8, 2.0, 1.8]), np.array([3.6, -1.8, 3.2]), 0.8))
"""Two balls (p0, v0, release [s]) that a chain from the hover point catches in this order."""


def _pair_on_its_chain():
    """A controller (default config) 0.15 s before the first interception of the chain chosen for _PAIR
    from the hover at 0.5 s (the second ball's path known ahead of its release: only its prediction
    matters), the vehicle on that chain: (ctl, t1, t2, inp). The first leg's reach is small there."""
    from gcs.mission.boundary import TickInput, VehicleEstimate
    from gcs.mission.chain_choice import BallWindow, choose_chain
    from gcs.mission.controller import Controller
    from gcs.planning import VehicleLimits, Volume

    cfg = default_config()
    ctl = Controller(cfg, throws=0)
    limits, vol = VehicleLimits.from_config(cfg.vehicle), Volume.from_config(cfg.arena)
    hover = np.array(cfg.arena.hover_point_m, dtype=float)
    now = 0.5
    windows = []
    for name, (p0, v0, t0) in zip(("throw 1", "throw 2"), _PAIR):
        t = np.arange(now + 0.1, 2.2, 0.01)
        t = t[t > t0]
        p = _path(p0, v0, t - t0)
        keep = p[:, 2] > cfg.mission.floor_height_m
        windows.append(BallWindow(name, t[keep], p[keep]))
    chosen = choose_chain(now, hover, np.zeros(3), np.zeros(3), windows, limits, vol)
    assert chosen.ok and chosen.order == ("throw 1", "throw 2")
    t1, t2 = chosen.times_s
    p, v, a, _ = chosen.plan.sample(t1 - 0.15 - now)
    now = t1 - 0.15
    return ctl, t1, t2, TickInput(now, VehicleEstimate(now, p, v, a, np.eye(3)), True, True, True, True)


def test_a_chain_that_stops_flying_just_before_its_first_interception_is_flown_on_its_last_plan():
    """MultiBall._ride_last: 0.15 s before the first interception the first ball's prediction moves a
    little out of the first leg's reach; the chain's last plan is flown on (the law's reference, said
    once), not the first ball alone; a drift past BEST_EFFORT_MAX_M, a failure farther ahead than
    RIDE_HORIZON_S, or a chain that already stopped flying before, gives nothing."""
    from gcs.mission.boundary import TickInput
    from gcs.mission.chaining import RIDE_HORIZON_S, ChainItem
    from gcs.mission.interception import BEST_EFFORT_MAX_M

    ctl, t1, t2, inp = _pair_on_its_chain()
    ic, mb = ctl.interception, ctl.interception.multi
    b1, b2 = _PAIR
    now = inp.t_s
    second = _in_flight(2, now, *b2)
    assert np.allclose(second.predict(np.array([t2]))[0], _path(b2[0], b2[1], [t2 - 0.8])[0], atol=1e-6)

    away = np.zeros(3)

    def setup(offset_m):
        ic.throw = _in_flight(1, now, *b1, offset_m * away)
        mb.statuses = [ic.throw, second]
        items = [ChainItem(0, 1, t1), ChainItem(1, 2, t2)]
        mb.chain = items
        return items

    # a drift of the first ball (in some direction) at which the chain with its times fixed first fails at its
    # first leg, and the largest drift before it at which it flies
    found = None
    for away in np.vstack([np.eye(3), -np.eye(3)]):
        flies = None
        for cm in range(0, 150):
            items = setup(cm / 100.0)
            plan = mb._replan(inp, items)
            if not plan.ok:
                break
            flies = (cm, plan)
        if not plan.ok and plan.failed_leg == 0 and flies is not None and flies[0] >= 1:
            found = (away, flies, plan)
            break
    assert found is not None, "no drift takes the first leg out of reach first"
    away, (cm_ok, plan_ok), plan = found
    items = setup((cm_ok + 1) / 100.0)
    aim = np.asarray(plan_ok.interceptions[0].target_m)
    law = ctl.hover_law
    law.command_from_plan(plan_ok.legs[0].plan, inp.vehicle)  # the chain flew the tick before
    want = law.command_from_ref(inp.vehicle)
    mb.last_aim = (1, t1, aim)
    assert np.linalg.norm(np.asarray(ic.throw.predict(np.array([t1]))[0]) - aim) < BEST_EFFORT_MAX_M
    events: list[str] = []
    out = mb._ride_last(inp, items, plan, events)
    assert out is not None and mb.riding and "on its last plan" in out.reason
    assert out.thrust_mps2 == pytest.approx(want[0]) and np.allclose(out.body_rates_flu_radps, want[1])
    assert np.allclose(out.target_m, aim) and out.t_hat_s == t1
    assert len(events) == 1 and "flown on its last plan" in events[0] and plan.reason in events[0]
    again: list[str] = []
    assert mb._ride_last(inp, items, plan, again) is not None and again == []  # said once
    # past the hit radius: the first ball goes alone
    far = setup(cm_ok / 100.0 + BEST_EFFORT_MAX_M + 0.01)
    assert mb._ride_last(inp, far, mb._replan(inp, far), []) is None
    # farther ahead than the horizon, or after the chain stopped flying and the first ball went alone
    mb.riding = False
    late = TickInput(t1 - RIDE_HORIZON_S - 0.01, dataclasses.replace(inp.vehicle, t_s=t1 - RIDE_HORIZON_S - 0.01),
                     True, True, True, True)
    assert mb._ride_last(late, setup((cm_ok + 1) / 100.0), plan, []) is None
    mb.failing = plan.reason
    assert mb._ride_last(inp, setup((cm_ok + 1) / 100.0), plan, []) is None


def test_a_later_interception_that_stops_flying_has_its_time_moved():
    """MultiBall._move_later: the second ball's prediction moves so that the chain with its times fixed
    fails at the second leg; the chain with that ball's time moved by one of MOVE_FAILED_LEG_S (the
    nearest that flies) is flown, the chain's item changed and said so; not once the chain has stopped
    flying (the first ball flown alone), and not for a failure at the first leg."""
    from gcs.mission.chaining import MOVE_FAILED_LEG_S, ChainItem
    from gcs.planning.chain import plan_chain

    ctl, t1, t2, inp = _pair_on_its_chain()
    ic, mb = ctl.interception, ctl.interception.multi
    b1, b2 = _PAIR
    now = inp.t_s
    cfg = ctl.cfg
    p, v = inp.vehicle.position, inp.vehicle.velocity
    ic.throw = _in_flight(1, now, *b1)

    def setup(offset_m):
        mb.statuses = [ic.throw, _in_flight(2, now, *b2, offset_m)]
        mb.chain = [ChainItem(0, 1, t1), ChainItem(1, 2, t2)]
        mb.failing, mb.riding = "", False
        return mb.chain

    # a drift of the second ball at which the chain fails at its second leg and a moved time flies
    found = None
    for away in np.vstack([np.eye(3), -np.eye(3)]):
        for cm in range(1, 100):
            items = setup(cm / 100.0 * away)
            plan = mb._replan(inp, items)
            if plan.ok:
                continue
            if plan.failed_leg == 1:
                events: list[str] = []
                moved = mb._move_later(inp, items, plan, events)
                if moved is not None:
                    found = (cm, away, plan, moved, events)
            break
        if found is not None:
            break
    assert found is not None, "no drift of the second ball that a moved time catches"
    cm, away, failed, moved, events = found
    assert moved.ok and mb.chain[0].t_s == t1
    step = mb.chain[1].t_s - t2
    assert any(abs(step - s) < 1e-9 for s in MOVE_FAILED_LEG_S)
    # the nearest move that flies: every nearer one in the order fails from the same state
    nearer = MOVE_FAILED_LEG_S[:[abs(step - s) < 1e-9 for s in MOVE_FAILED_LEG_S].index(True)]
    st2 = mb.statuses[1]
    for s in nearer:
        items = setup(cm / 100.0 * away)
        tt = t2 + s
        if st2.predict(np.array([tt]))[0][2] <= cfg.mission.floor_height_m:
            continue
        ic_targets = mb._targets([items[0], dataclasses.replace(items[1], t_s=tt)], now)
        assert not plan_chain(p, v, ctl.hover_law.a0(inp.vehicle), ic_targets, ctl.limits, ctl.plan_volume_at(inp.vehicle),
                              check_stop=False).ok
    assert np.allclose(moved.interceptions[1].target_m, st2.predict(np.array([t2 + step]))[0])
    assert len(events) == 1 and "throw 2's time moved" in events[0] and failed.reason in events[0]
    # not once the chain stopped flying, nor for a failure at the first leg
    items = setup(cm / 100.0 * away)
    mb.failing = failed.reason
    assert mb._move_later(inp, items, failed, []) is None
    items = setup(cm / 100.0 * away)
    assert mb._move_later(inp, items, dataclasses.replace(failed, failed_leg=0), []) is None
