"""Decisions about a throw can change: a throw is watched in every airborne mode (take-off and
recovery as well as hover), a refusal is judged again as the estimate converges, and an
interception flies on prediction through a short mocap gap.

The whole loop against the simulator in one process on a virtual clock (the real NatNet and
MAVLink codecs over an in-memory network); hits are the simulator's, from true states.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs.config import config_with
from gcs.mission.controller import Mode
from gcs.harness.lockstep import LockstepFlight
from sim_bridge.config import default_sitl_config


def _quiet(**over):
    cfg = default_sitl_config()
    return config_with(cfg, sim__thrower__interval_s=600.0, **over)  # no automatic throws


@pytest.fixture
def flight():
    f = LockstepFlight(_quiet())
    yield f
    f.close()


def test_a_throw_during_take_off_is_taken_once_the_vehicle_is_inside_the_volume(flight):
    floor = flight.cfg.arena.volume_min_m[2]
    out = flight.run(20.0, until=lambda o: o.mode is Mode.TAKEOFF and flight.world.vehicle.position_m[2] > floor + 0.2)
    assert out is not None, "never climbed into the flight volume"
    assert flight.world.vehicle.position_m[2] < flight.cfg.arena.hover_point_m[2] - 0.2  # still climbing
    hp = np.array(flight.cfg.arena.hover_point_m)
    flight.throw_at(hp + np.array([0.3, 0.2, 0.1]), 1.1)
    flight.run(2.5)
    recs = flight.loop.controller.throw_records
    assert len(recs) == 1 and recs[0].decision == "accepted", (recs, flight.events)
    assert recs[0].mode_at_detection == "takeoff"
    res = list(flight.world.results)
    assert len(res) == 1 and res[0].hit, (res, flight.events)


def test_a_throw_seen_below_the_floor_waits_and_is_said_once(flight):
    out = flight.run(20.0, until=lambda o: o.mode is Mode.TAKEOFF and flight.world.vehicle.position_m[2] > 0.05)
    assert out is not None
    assert flight.world.vehicle.position_m[2] < flight.cfg.arena.volume_min_m[2]
    hp = np.array(flight.cfg.arena.hover_point_m)
    flight.throw_at(hp, 1.4, release_m=(3.5, 0.0, 1.6))
    flight.run(2.5)
    said = [e for e in flight.events if "below the flight volume's floor" in e]
    assert len(said) == 1, flight.events
    recs = flight.loop.controller.throw_records
    # once the vehicle climbed inside, the throw was judged (and, if accepted, flown)
    assert len(recs) <= 1
    if recs:
        assert recs[0].mode_at_detection in ("takeoff", "hover")


def _hover(f: LockstepFlight) -> None:
    assert f.run(20.0, until=lambda o: o.mode is Mode.HOVER) is not None, "never reached the hover point"
    f.run(1.0)


def test_the_first_look_waits_for_a_prediction_within_its_bound():
    """A bound the young estimate cannot meet holds the first look back until mission.judge_wait_max_s
    after the throw started; the default bound is met at the start (the marker tracker's confirmation),
    so the default judges at once. The same throw both times; both taken."""
    wait_s = 0.06
    tick_s = 1.0 / default_sitl_config().controller.rate_hz
    delays = {}
    for bound in (1e-3, None):
        over = dict(mission__judge_wait_max_s=wait_s)
        if bound is not None:
            over["mission__judge_position_std_m"] = bound
        f = LockstepFlight(_quiet(**over))
        try:
            _hover(f)
            hp = np.array(f.cfg.arena.hover_point_m)
            f.throw_at(hp + np.array([0.4, -0.3, 0.1]), 1.1)
            assert f.run(1.0, until=lambda o: o.mode is Mode.INTERCEPT) is not None, f.events
            c = f.loop.controller
            started = c.interception.throw.started_s
            recs = c.throw_records
            assert len(recs) == 1 and recs[0].decision == "accepted", recs
            delays[bound] = recs[0].detected_s - started
        finally:
            f.close()
    assert delays[None] <= tick_s + 1e-9, delays   # judged on the tick the throw started, or the next
    assert wait_s - 1e-9 <= delays[1e-3] <= wait_s + 2 * tick_s, delays


def test_a_refused_throw_is_judged_again_while_time_is_left():
    f = LockstepFlight(_quiet())
    try:
        _hover(f)
        hp = np.array(f.cfg.arena.hover_point_m)
        # aimed 2.6 m from the hover point with a long flight: out of reach at the first look, then
        # reachable while the ball still flies? No: the vehicle does not move while it judges. So the
        # refusal stays and the throw is judged until no candidate time is left.
        f.throw_at(hp + np.array([0.0, 5.0, 0.0]), 0.9)
        f.run(2.0)
        c = f.loop.controller
        recs = c.throw_records
        assert len(recs) == 1, recs
        r = recs[0]
        assert r.decision == "refused"
        assert r.judgements > 1, r  # judged again, not once
        assert r.decided_s is not None and r.decided_s > r.detected_s
        assert c.stats["declined"] == 1  # one refusal counted per throw, not per judgement
        assert sum("not accepted at the first look" in e for e in f.events) == 1
        assert sum(" refused: " in e for e in f.events) == 1, f.events
    finally:
        f.close()


def test_rejudge_off_makes_the_first_judgement_final():
    f = LockstepFlight(_quiet(mission__rejudge=False))
    try:
        _hover(f)
        hp = np.array(f.cfg.arena.hover_point_m)
        f.throw_at(hp + np.array([0.0, 5.0, 0.0]), 0.9)
        f.run(2.0)
        recs = f.loop.controller.throw_records
        assert len(recs) == 1 and recs[0].decision == "refused" and recs[0].judgements == 1
    finally:
        f.close()


def test_a_mocap_stall_during_an_interception_is_flown_on_prediction():
    """150 ms without any mocap frame in the middle of an interception: no FAILSAFE, the ball is hit."""
    f = LockstepFlight(_quiet())
    try:
        _hover(f)
        hp = np.array(f.cfg.arena.hover_point_m)
        f.throw_at(hp + np.array([0.5, -0.4, 0.2]), 1.0)
        assert f.run(1.0, until=lambda o: o.mode is Mode.INTERCEPT) is not None, f.events
        f.run(0.15)
        # the stall: the loop ticks on (idle deadline), no frame reaches it for 150 ms
        dt = 1.0 / f.cfg.controller.rate_hz
        real_receive = f.natnet.receive
        f.natnet.receive = lambda now_s: []  # frames lost on the way for the stall (the server keeps sending)
        try:
            end = f.t + 0.15
            while f.t < end:
                f.t += dt
                f.world.step_until(f.t)
                real_receive(f.t)  # drained and dropped
                out = f.loop.tick(f.t)
                if out.event:
                    f.events.append(out.event)
                assert out.mode is not Mode.FAILSAFE, f.events
        finally:
            f.natnet.receive = real_receive
        f.run(1.5)
        assert any("flying on prediction" in e for e in f.events), f.events
        assert not any("FAILSAFE" in e for e in f.events), f.events
        res = list(f.world.results)
        assert len(res) == 1 and res[0].hit, (res, f.events)
    finally:
        f.close()


@pytest.mark.parametrize("keep_split", [True, False])
def test_an_interception_continues_the_maneuver_it_flies(keep_split):
    """mission.keep_split: after the first interception tick each tick plans the maneuver being flown
    again from the estimated state (its split and jerk bounds kept), and plans afresh only where that
    misses the predicted point; off, every tick is a fresh search (the paper's replan). Both hit."""
    f = LockstepFlight(_quiet(mission__keep_split=keep_split), keep_outputs=True)
    try:
        _hover(f)
        hp = np.array(f.cfg.arena.hover_point_m)
        f.throw_at(hp + np.array([0.6, -0.4, 0.2]), 1.0)
        f.run(2.0)
        plans = [o.plan for o in f.outputs if o.mode is Mode.INTERCEPT and o.plan is not None]
        assert len(plans) > 20, f.events
        continued = [p for p in plans[1:] if p.criterion == "the maneuver continued"]
        if keep_split:
            assert len(continued) >= 0.8 * (len(plans) - 1), [p.criterion for p in plans]
            # the same split as the plan before it, every time
            for before, p in zip(plans, plans[1:]):
                if p.criterion == "the maneuver continued":
                    assert p.bounds == before.bounds
        else:
            assert not continued
        res = list(f.world.results)
        assert len(res) == 1 and res[0].hit, (res, f.events)
    finally:
        f.close()


@pytest.mark.parametrize("budget", [100, 100000])
def test_a_tick_runs_several_scan_steps_within_its_work_bound(monkeypatch, budget):
    """Up to mission.scan_steps_per_tick steps a tick: the candidates step ends its tick, and so does a
    tick's plan work past mission.scan_evaluations_per_tick (a plan's search evaluations). A body-rate
    limit no plan meets makes every candidate a failing plan: the scan's costliest case."""
    from gcs.mission import timing
    steps: list[tuple[int, float, str, int, int]] = []
    step = timing.TimingScan.step

    def spy(self, now_s, *a, **k):
        kind, before = self.next_step, self.evaluations
        out = step(self, now_s, *a, **k)
        steps.append((id(self), now_s, kind, before, self.evaluations))
        return out

    monkeypatch.setattr(timing.TimingScan, "step", spy)
    f = LockstepFlight(_quiet(vehicle__body_rate_max_radps=0.5, mission__rejudge=False,
                              mission__scan_evaluations_per_tick=budget))
    try:
        _hover(f)
        hp = np.array(f.cfg.arena.hover_point_m)
        f.throw_at(hp + np.array([1.0, -0.8, 0.2]), 0.8)
        f.run(1.5)
        recs = f.loop.controller.throw_records
        assert len(recs) == 1 and recs[0].decision == "refused" and "body rate" in recs[0].reason, recs
    finally:
        f.close()
    ticks: dict[tuple[int, float], list] = {}
    for sid, t, kind, before, after in steps:
        ticks.setdefault((sid, t), []).append((kind, before, after))
    most = f.cfg.mission.scan_steps_per_tick
    assert most > 1
    assert sum(k == "plan" for x in ticks.values() for k, _, _ in x) >= 8, steps  # the failing plans of a first look
    for tick in ticks.values():
        assert len(tick) <= most
        assert all(k != "candidates" for k, _, _ in tick[:-1]), tick  # the candidates step ends its tick
        start = tick[0][1]
        for k, before, _ in tick[1:]:
            assert before - start < budget, tick  # a further step only while the tick's work is under the bound
    several = max(len(x) for x in ticks.values())
    expensive = max(after - before for x in ticks.values() for _, before, after in x)
    if budget > expensive * most:
        assert several == most, ticks  # nothing bounds the tick but the step count
    else:
        assert expensive >= budget  # failing plans cost more than the bound: one such plan a tick


def test_only_a_throws_judgement_screens_again_where_its_prediction_moved():
    """The first look and a re-judgement take mission.rescreen_moved_m; a re-choice during the
    interception (nearest the time flown, or in the volume grown to hold the vehicle) keeps its first
    screen."""
    f = LockstepFlight(_quiet(mission__rescreen_moved_m=0.07))
    try:
        ic = f.loop.controller.interception
        assert ic._new_scan().rescreen_moved_m == 0.07
        assert ic._new_scan(rechoice_from_s=1.0).rescreen_moved_m == float("inf")
        assert ic._new_scan(volume=f.loop.controller.plan_volume).rescreen_moved_m == float("inf")
    finally:
        f.close()
