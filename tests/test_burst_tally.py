"""The harness's per-ball tally of bursts: each simulator ball result matched to the controller's throw
record for that ball by where the record's track was first seen (not by the order of the results), a
ball the controller never saw counted as not detected; the per-ball and per-burst figures; and on a
lockstep burst flight, the tally against the simulator's own per-ball results."""

from __future__ import annotations

import numpy as np
import pytest

from gcs.estimation.ball import BallState
from gcs.harness.bursts import BurstCounts, describe, merge_figures
from gcs.harness.matching import (BY_ONLY_BALL, BY_TIME, BY_TRACK, MATCH_GATE_M, NO_BALL, TrackSighting,
                                  assign_records)
from gcs.harness.tally import ThrowTally
from gcs.harness.truth import BurstTruthCheck, TruePath
from gcs.mission.boundary import ThrowRecord, TickOutput
from gcs.mission.modes import Mode
from gcs.mission.throw import ThrowPhase, ThrowStatus
from gcs.streaming_stats import RecentLog
from sim_bridge.ball import BallParams, propagate
from sim_bridge.config import sitl_config_from_mapping
from sim_bridge.thrower import solve_release_velocity
from sim_bridge.world import TRUTH_REACTION_S

CFG = sitl_config_from_mapping({})
PATH = TruePath(CFG)


def _ball(index: int, burst: int, ball: int, release_s: float, p0, v0, hit: bool, d: float = 0.05) -> dict:
    return dict(throw_index=index, hit=hit, distance_m=d, time_s=release_s + 1.0, drag_per_m=0.05,
                release_time_s=release_s, aim_point_m=[0.0, 0.0, 1.5], release_position_m=list(p0),
                release_velocity_mps=list(v0), burst_index=burst, ball_in_burst=ball)


def _record(tid: int, t: float, decision: str = "accepted") -> ThrowRecord:
    return ThrowRecord(tid, t, decision, "x", decision == "accepted", True, 0.5, 3)


def _seen(tid: int, t: float, r: dict, offset_m: float = 0.01) -> TickOutput:
    """A tick whose throw status shows ball ``r`` (offset_m off its true position) as throw ``tid``."""
    p = PATH(r, t) + offset_m
    snap = BallState(t, p, np.zeros(3), 0.05, np.eye(7))
    return TickOutput(t, Mode.HOVER, "", False, 0.0, (0.0, 0.0, 0.0),
                      throw=ThrowStatus(t, ThrowPhase.IN_FLIGHT, tid, snap))


class _Records:
    def __init__(self) -> None:
        self.log: RecentLog = RecentLog(100)

    def after(self, count: int) -> tuple[list, int]:
        new = min(self.log.total - count, len(self.log))
        return (list(self.log)[len(self.log) - new:] if new > 0 else []), self.log.total


def _tally(recs: _Records, n: int, burst: int = 2) -> ThrowTally:
    return ThrowTally(n, quiet=True, records=recs.after, by_time=True, ball_position=PATH, balls_per_burst=burst)


# two balls thrown from opposite sides, 0.8 s apart
B1 = _ball(1, 1, 1, 1.0, (3.5, 0.0, 1.4), (-3.0, 0.0, 4.0), hit=True)
B2 = _ball(2, 1, 2, 1.8, (-3.5, 0.5, 1.2), (3.0, -0.3, 4.5), hit=False, d=0.3)
NEXT = _ball(3, 2, 1, 8.0, (3.5, 0.0, 1.4), (-3.0, 0.0, 4.0), hit=False, d=0.9)


def test_results_out_of_order_are_matched_to_their_records_by_the_track():
    recs = _Records()
    c = _tally(recs, 3)
    c.note_tick(_seen(1, 1.05, B1), None)
    recs.log.append(_record(1, 1.1))
    c.note_tick(_seen(2, 1.85, B2), None)
    recs.log.append(_record(2, 1.9, "refused"))
    # ball 1 seen again after ball 2's release (a new track): by time it would be ball 2's
    c.note_tick(_seen(3, 2.0, B1), None)
    recs.log.append(_record(3, 2.05, "refused"))
    # a track seen after both balls came down, far from both free paths (a knocked ball): no ball's
    c.note_tick(_seen(4, 2.9, B1, offset_m=1.0), None)
    recs.log.append(_record(4, 2.95, "refused"))
    c.add(B2)  # the later ball lands first
    c.add(B1)
    assert c.results.total == 0  # a burst waits for the next throw
    c.add(NEXT)
    assert c.results.total == 2
    first, second = c.results
    assert (first["ball_in_burst"], first["decision"], second["ball_in_burst"], second["decision"]) == (
        1, "accepted", 2, "refused")
    assert [m["throw_id"] for m in first["record_matches"]] == [1, 3]
    assert [m["throw_id"] for m in second["record_matches"]] == [2]
    matched = first["record_matches"] + second["record_matches"]
    assert all(m["by"] == BY_TRACK and m["distance_m"] < 0.05 for m in matched)
    assert c.extra_detections == 1 and c.stray_detections == 0
    assert [x["throw_id"] for x in first["no_ball_records"]] == [4] and "no_ball_records" not in second
    c.finish()
    assert c.results[2]["decision"] == "not detected"
    f = c.bursts.figures()
    assert (f["balls"], f["balls_hit"], f["bursts"], f["complete_bursts"], f["bursts_all_hit"]) == (3, 1, 2, 1, 0)
    assert f["complete_bursts_by_hits"] == [0, 1, 0]  # the last burst has one ball: cut short, not complete
    assert [b["thrown"] for b in f["per_ball"]] == [2, 1] and [b["detected"] for b in f["per_ball"]] == [1, 1]
    assert f["no_ball_detections"] == 1


def test_a_ball_the_controller_never_saw_is_not_detected_whatever_arrives_first():
    for order in ((B1, B2), (B2, B1)):
        recs = _Records()
        c = _tally(recs, 2)
        c.note_tick(_seen(7, 1.9, B2), None)  # only the second ball is seen, after both were released
        recs.log.append(_record(7, 1.95))
        for r in order:
            c.add(r)
        c.finish()
        assert [(r["ball_in_burst"], r["decision"]) for r in c.results] == [(1, "not detected"), (2, "accepted")]
        assert c.decisions["not detected"] == 1 and c.attempted == 1


def test_a_record_without_a_sighting_goes_to_the_last_ball_released_before_its_detection():
    recs = _Records()
    c = _tally(recs, 2)
    recs.log.append(_record(1, 1.2))
    recs.log.append(_record(2, 1.81, "refused"))
    c.add(B1)
    c.add(B2)
    c.finish()
    assert [(r["decision"], [m["by"] for m in r["record_matches"]]) for r in c.results] == [
        ("accepted", [BY_TIME]), ("refused", [BY_TIME])]


def test_assign_records_by_track_among_the_balls_released_by_the_sighting():
    balls = [B2, B1]  # any order
    recs = [_record(1, 1.9), _record(2, 1.9), _record(3, 1.5)]
    seen = {1: TrackSighting(1, 1.85, tuple(PATH(B1, 1.85))), 2: TrackSighting(2, 1.85, tuple(PATH(B2, 1.85) + 0.02)),
            3: TrackSighting(3, 1.45, tuple(PATH(B2, 1.85)))}  # 3: where ball 2 will be, but only ball 1 is out
    m = assign_records(recs, balls, seen, PATH)
    assert [x.ball for x in m] == [1, 0, None] and [x.by for x in m] == [BY_TRACK, BY_TRACK, NO_BALL]
    assert m[0].distance_m == pytest.approx(0.0, abs=1e-9) and m[1].distance_m == pytest.approx(0.02 * 3 ** 0.5)
    assert [x.by for x in assign_records(recs, [B1], seen, PATH)] == [BY_ONLY_BALL] * 3
    # a track first seen far from every ball (a knocked ball, a bounce) is no ball's
    far = {1: TrackSighting(1, 1.85, tuple(PATH(B1, 1.85) + (0.0, 0.0, 2 * MATCH_GATE_M)))}
    (m,) = assign_records(recs[:1], balls, far, PATH)
    assert m.ball is None and m.by == NO_BALL and m.distance_m > MATCH_GATE_M
    with pytest.raises(ValueError):
        assign_records(recs, [], seen, PATH)


def test_burst_figures_merge_over_flights_and_read_as_one_line_per_ball():
    a, b = BurstCounts(2), BurstCounts(2)
    ok = dict(decision="accepted", truth_feasible=True)
    a.add_burst([dict(ok, ball_in_burst=1, hit=True), dict(ok, ball_in_burst=2, hit=True)])
    a.add_burst([dict(ok, ball_in_burst=1, hit=True), dict(ball_in_burst=2, hit=False, decision="not detected",
                                                            truth_feasible=None)])
    b.add_burst([dict(ok, ball_in_burst=1, hit=False), dict(ok, ball_in_burst=2, hit=True, truth_feasible=False)])
    m = merge_figures([a.figures(), None, b.figures()])
    assert (m["balls"], m["balls_hit"], m["complete_bursts"], m["bursts_all_hit"]) == (6, 4, 3, 1)
    assert (m["bursts_all_truth_feasible"], m["bursts_all_hit_among_all_truth_feasible"],
            m["bursts_truth_unknown"]) == (1, 1, 1)
    assert m["complete_bursts_by_hits"] == [0, 2, 1]
    assert [(x["hits"], x["truth_feasible"], x["truth_unknown"]) for x in m["per_ball"]] == [(2, 3, 0), (2, 1, 1)]
    lines = describe(m)
    assert len(lines) == 3 and lines[1].strip().startswith("ball 1: 2/3 hit") and "ball 2: 2/3 hit" in lines[2]
    assert "every ball hit in 1 of 3 complete bursts" in lines[0] and "in 1 of 1 whose every ball" in lines[0]
    assert merge_figures([None]) is None
    with pytest.raises(ValueError):
        merge_figures([a.figures(), BurstCounts(3).figures()])


def _thrown(ball: int, release_s: float, p0, aim, flight_s: float) -> dict:
    """A burst ball's result with its truth record: released at ``release_s`` towards ``aim`` (reached
    after ``flight_s``), the vehicle hovering at the hover point at its reaction point."""
    params = BallParams(CFG.vehicle.g_mps2, 0.05, CFG.sim.thrower.ball_radius_m)
    dt = 1.0 / CFG.sim.vehicle.physics_rate_hz
    v0, _ = solve_release_velocity(np.array(p0, float), np.array(aim, float), flight_s, params, dt)
    pb, vb = propagate(p0, v0, params, TRUTH_REACTION_S, dt)
    r = _ball(ball, 1, ball, release_s, p0, v0, hit=False)
    return dict(r, truth_time_s=release_s + TRUTH_REACTION_S, truth_ball_position_m=list(pb),
                truth_ball_velocity_mps=list(vb), truth_vehicle_position_m=list(CFG.arena.hover_point_m),
                truth_vehicle_velocity_mps=[0.0, 0.0, 0.0], truth_vehicle_acceleration_mps2=[0.0, 0.0, 0.0])


def test_a_burst_is_truth_feasible_as_a_chain_only_if_a_chain_through_every_ball_flies():
    check = BurstTruthCheck(CFG)
    h = np.array(CFG.arena.hover_point_m)
    one = _thrown(1, 5.0, (3.5, 0.0, 1.4), h + (0.3, 0.0, 0.0), 1.0)
    two = _thrown(2, 5.8, (-3.5, 0.5, 1.2), h + (-0.2, 0.3, 0.0), 1.0)
    ok, why = check([two, one])  # any order
    assert ok is True and why.startswith("a chain flies: ball 1, ball 2")
    # the second ball released just above the floor, falling: no candidate time, so no chain through both
    low = _thrown(2, 5.8, (-0.5, 0.0, 0.25), (-0.6, 0.0, 0.05), 0.3)
    ok, why = check([one, low])
    assert ok is False and "ball 2: no candidate time" in why
    ok, why = check([one, dict(two, truth_time_s=None)])
    assert ok is None
    # in the tally: every ball of the burst carries the chain's verdict, and the figures count it
    recs = _Records()
    c = ThrowTally(2, quiet=True, records=recs.after, by_time=True, ball_position=PATH, balls_per_burst=2,
                   burst_truth=check)
    c.add(two)
    c.add(one)
    c.finish()
    assert [r["burst_truth_feasible"] for r in c.results] == [True, True]
    f = c.bursts.figures()
    assert (f["bursts_chain_truth_feasible"], f["bursts_all_hit_among_chain_truth_feasible"]) == (1, 0)


def test_a_lockstep_burst_flight_tallies_what_the_simulator_decided_per_ball(tmp_path, monkeypatch):
    """Two pairs and a half on the bursts profile: every ball of the simulator's own results is in the
    tally once, with its hit and distance; each record goes to the ball its track was seen on (sighting
    within centimetres of that ball's true path); a hit ball with a record was planned for its own time."""
    from gcs.cli.sitl import profile_path
    from gcs.harness.lockstep import run_lockstep
    from sim_bridge.config import load_sitl_config

    monkeypatch.chdir(tmp_path)
    cfg = load_sitl_config(profile_path("bursts"))
    worlds = []
    s = run_lockstep(cfg, 6, 1, 150.0, None, True,
                     on_tick=lambda t, w, c, loop, world: worlds or worlds.append(world))
    sim = [r for r in worlds[0].results]
    assert len(sim) == 6 and s["throws"] == 6
    key = lambda r: (r["burst_index"], r["ball_in_burst"])  # noqa: E731
    mine = {key(r): r for r in s["results"]}
    theirs = {(r.burst_index, r.ball_in_burst): r for r in sim}
    assert set(mine) == set(theirs) and len(mine) == 6
    for k, r in theirs.items():
        assert (mine[k]["hit"], mine[k]["distance_m"], mine[k]["throw_index"]) == (r.hit, r.distance_m, r.throw_index)
    matched = [m for r in s["results"] for m in r["record_matches"]]
    n_no_ball = sum(len(r.get("no_ball_records", [])) for r in s["results"])
    assert len(matched) + n_no_ball == len(s["throw_records"]) and len(matched) == sum(len(r["records"])
                                                                                       for r in s["results"])
    assert all(m["by"] == BY_TRACK and m["distance_m"] < 0.1 for m in matched)
    no_ball = [x for r in s["results"] for x in r.get("no_ball_records", [])]
    assert all(x["distance_m"] > MATCH_GATE_M for x in no_ball) and s["bursts"]["no_ball_detections"] == len(no_ball)
    both = [b for b in {r["burst_index"] for r in s["results"]}
            if all(mine[(b, i)]["records"] for i in (1, 2))]
    assert both, "no burst with a record for each ball: the matching between balls is not exercised"
    for r in s["results"]:
        if r["hit"] and r["decision"] == "accepted":
            t_hat = [x["t_hat_s"] for x in r["records"] if x["decision"] == "accepted"][-1]
            assert abs(t_hat - r["time_s"]) < 0.15
    assert all(r["burst_truth_feasible"] in (True, False) and r["burst_truth_reason"] for r in s["results"])
    f = s["bursts"]
    assert f["bursts_chain_truth_feasible"] == sum(mine[(b, 1)]["burst_truth_feasible"] for b in (1, 2, 3))
    assert f["balls"] == 6 and f["balls_hit"] == sum(r.hit for r in sim) == s["hits"]
    assert f["complete_bursts"] == 3
    assert f["bursts_all_hit"] == sum(all(theirs[(b, i)].hit for i in (1, 2)) for b in (1, 2, 3))
    assert [x["hits"] for x in f["per_ball"]] == [sum(theirs[(b, i)].hit for b in (1, 2, 3)) for i in (1, 2)]
    assert [x["detected"] for x in f["per_ball"]] == [
        sum(mine[(b, i)]["decision"] != "not detected" for b in (1, 2, 3)) for i in (1, 2)]
