"""Interception-time choice (paper VI-B) on candidate sets built by hand."""

import dataclasses
import math

import numpy as np
import pytest

from gcs.mission.timing import candidate_times, choose_interception_time
from gcs.planning import VehicleLimits, Volume, plan_interception
from gcs.planning.finish import plan_interception_with_stop

LIM = VehicleLimits(3.0, 18.0, (60.0, 60.0, 60.0), 8.0, 9.81, math.radians(60))
VOL = Volume((-3.0, -3.0, 0.3), (3.0, 3.0, 4.0))
HP = np.array([0.0, 0.0, 1.5])
Z = np.zeros(3)


def _hand_made(t_a, t_b, step=0.01, t_end=1.2):
    """Candidates: reachable target (0.3 m away) inside [t_a, t_b], a point 20 m away outside it."""
    times = np.round(np.arange(0.05, t_end + 1e-9, step), 10)
    pos = np.where(((times >= t_a - 1e-9) & (times <= t_b + 1e-9))[:, None], HP + [0.3, 0.0, 0.0],
                   HP + [20.0, 0.0, 0.0])
    return times, pos


@pytest.mark.parametrize("t_a, t_b", [(0.40, 0.70), (0.45, 1.00), (0.55, 0.61), (0.50, 0.50)])
def test_middle_of_the_feasible_range(t_a, t_b):
    times, pos = _hand_made(t_a, t_b)
    ch = choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "middle")
    assert ch.plan is not None and ch.plan.ok
    feas = ch.feasible_times
    assert feas[0] == pytest.approx(t_a) and feas[-1] == pytest.approx(t_b)
    assert abs(ch.t_hat_s - 0.5 * (t_a + t_b)) <= 0.5 * 0.01 + 1e-9
    # every candidate is reported, with its verdict, for the Figure-3 plot
    assert len(ch.candidates) == len(times)
    assert all(not c.feasible for c in ch.candidates if c.t_s < t_a - 1e-9 or c.t_s > t_b + 1e-9)


@pytest.mark.parametrize("fraction", [0.0, 0.25, 0.5, 0.85, 1.0])
@pytest.mark.parametrize("t_a, t_b", [(0.40, 0.70), (0.45, 1.00), (0.50, 0.50)])
def test_window_fraction_places_the_time_along_the_feasible_range(t_a, t_b, fraction):
    times, pos = _hand_made(t_a, t_b)
    ch = choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "middle", window_fraction=fraction)
    assert ch.plan is not None and ch.plan.ok
    assert abs(ch.t_hat_s - (t_a + fraction * (t_b - t_a))) <= 0.5 * 0.01 + 1e-9


def test_window_fraction_outside_0_1_is_refused():
    times, pos = _hand_made(0.4, 0.7)
    for bad in (-0.1, 1.5, float("nan")):
        with pytest.raises(ValueError, match="window_fraction"):
            choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "middle", window_fraction=bad)


def _exhaustive_speeds(times, pos, now=0.0, p0=HP, v0=Z, a0=Z):
    """Speed at impact of every candidate with a flyable plan: the independent oracle for lowest_speed."""
    out = []
    for t, q in zip(times, pos):
        p = plan_interception(p0, v0, a0, q, t - now, LIM, VOL, "min_time_to_rest")
        if p.ok:
            out.append(float(np.linalg.norm(p.sample(t - now)[1])))
    return out


def test_other_strategies():
    times, pos = _hand_made(0.40, 0.90)
    early = choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "earliest")
    assert early.t_hat_s == pytest.approx(0.40)
    slow = choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "lowest_speed")
    fast_speed = np.linalg.norm(early.plan.sample(early.t_hat_s)[1])
    slow_speed = np.linalg.norm(slow.plan.sample(slow.t_hat_s)[1])
    assert slow_speed <= fast_speed + 1e-12
    planned = [c for c in slow.candidates if c.planned and c.feasible]
    assert len(planned) >= 5 and all(c.speed_mps >= slow_speed - 1e-12 for c in planned)
    assert slow_speed <= min(_exhaustive_speeds(times, pos)) + 1e-9
    margin = choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "largest_margin")
    best = max(c.margin for c in margin.candidates if c.feasible)
    assert next(c for c in margin.candidates if c.t_s == margin.t_hat_s).margin == pytest.approx(best)


def test_nothing_feasible_says_why():
    times = np.arange(0.05, 1.0, 0.01)
    pos = np.tile(HP + [20.0, 0.0, 0.0], (len(times), 1))
    ch = choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL)
    assert ch.t_hat_s is None and ch.plan is None and "no feasible interception time" in ch.reason
    assert not any(c.reachable for c in ch.candidates)


def test_candidate_times_stop_below_the_floor():
    predict = lambda t: np.stack([np.zeros_like(t), np.zeros_like(t), 3.0 - 5.0 * t ** 2], axis=1)
    t, p = candidate_times(10.0, lambda tt: predict(tt - 10.0), floor_height_m=0.5, step_s=0.01, min_lead_s=0.05)
    assert t[0] == pytest.approx(10.05) and np.all(p[:, 2] >= 0.5)
    assert 3.0 - 5.0 * (t[-1] + 0.01 - 10.0) ** 2 < 0.5  # the next one would be below


def test_bad_input():
    times, pos = _hand_made(0.4, 0.7)
    with pytest.raises(ValueError, match="strategy"):
        choose_interception_time(0.0, HP, Z, Z, times, pos, LIM, VOL, "soonest")
    bad = pos.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        choose_interception_time(0.0, HP, Z, Z, times, bad, LIM, VOL)
    with pytest.raises(ValueError, match="same length"):
        choose_interception_time(0.0, HP, Z, Z, times[:-1], pos, LIM, VOL)


# --------------------------------------------------------------------- the scan spread over ticks

from gcs.config import DEFAULT_CONFIG_PATH  # noqa: E402
from gcs.estimation.ball import propagate_ball  # noqa: E402
from gcs.mission import timing as timing_mod  # noqa: E402
from gcs.mission.timing import STRATEGIES, TimingScan  # noqa: E402


def _hard_throws(n, seed=5):
    """Seeded throws from the sim_hard envelope: (now, candidate times, positions), 0.1 s after release."""
    from sim_bridge.config import load_sitl_config
    from sim_bridge.thrower import Thrower
    cfg = load_sitl_config(DEFAULT_CONFIG_PATH.parent / "sim_hard.yaml")
    th = Thrower(cfg.sim.thrower, cfg.arena.hover_point_m, 9.81, 1e-3, seed=seed)
    out = []
    for _ in range(n):
        w = th.draw(0.0)
        (p,), (v,) = propagate_ball(w.release_position_m, w.release_velocity_mps, w.drag_per_m, [0.1], 9.81, 0.001)
        pred = (lambda p, v, k: lambda t: propagate_ball(p, v, k, np.asarray(t) - 0.1, 9.81, 0.01)[0])(p, v,
                                                                                                     w.drag_per_m)
        out.append((0.1, *candidate_times(0.1, pred, 0.5, 0.01, 0.05)))
    return out


def _run(scan, now):
    while (ch := scan.step(now, HP, Z, Z)) is None:
        pass
    return ch


def _oracle(now, times, pos):
    """Every candidate planned in full (with the stop after it checked, as the scan plans them): the
    flyable times and their speed at impact."""
    feas = {}
    for t, q in zip(times, pos):
        p = plan_interception_with_stop(HP, Z, Z, q, t - now, LIM, VOL, "min_time_to_rest")
        if p.ok:
            feas[float(t)] = float(np.linalg.norm(p.sample(t - now)[1]))
    return feas


def test_each_scan_step_does_at_most_one_expensive_thing(monkeypatch):
    """A step is the candidates, or the screen and split search, or one full plan: never more."""
    calls = []
    real_plan, real_split = timing_mod.plan_interception_with_stop, timing_mod.split_feasible
    monkeypatch.setattr(timing_mod, "plan_interception_with_stop",
                        lambda *a, **k: (calls.append("plan"), real_plan(*a, **k))[1])
    monkeypatch.setattr(timing_mod, "split_feasible", lambda *a, **k: (calls.append("split"), real_split(*a, **k))[1])
    for strategy in STRATEGIES:
        for now, times, pos in _hard_throws(4):
            scan = TimingScan(strategy, [("margin", LIM)], VOL)
            scan.set_candidates(times, pos)
            while True:
                calls.clear()
                out = scan.step(now, HP, Z, Z)
                assert len(calls) <= 1, (strategy, scan.steps, calls)
                if out is not None:
                    break
            assert out.t_hat_s is not None and out.planned_at_s == now and out.plan.ok
            assert scan.steps >= 2


def test_the_spread_scan_chooses_what_planning_every_candidate_would():
    cases = _hard_throws(25)
    speed_gap = []
    for now, times, pos in cases:
        feas = _oracle(now, times, pos)
        assert feas
        f = sorted(feas)
        mid = _run(_scan("middle", times, pos), now)
        # the middle of the split-feasible range: its ends can reach a few steps beyond the flyable
        # range where the volume check (full plan only) cuts it
        assert mid.t_hat_s in feas and abs(mid.t_hat_s - 0.5 * (f[0] + f[-1])) <= 0.05
        early = _run(_scan("earliest", times, pos), now)
        assert early.t_hat_s == pytest.approx(f[0])
        slow = _run(_scan("lowest_speed", times, pos), now)
        assert slow.t_hat_s in feas and slow.steps <= 2 + 5 + 2 * 6
        speed_gap.append(feas[slow.t_hat_s] - min(feas.values()))
        margin = _run(_scan("largest_margin", times, pos), now)
        assert margin.t_hat_s in feas
    # the spread sample and its refinement find the slowest time, bar a local minimum now and then
    assert sum(g < 0.05 for g in speed_gap) >= 22, speed_gap


def _scan(strategy, times, pos):
    s = TimingScan(strategy, [("margin", LIM)], VOL)
    s.set_candidates(times, pos)
    return s


def test_a_later_stage_is_used_only_when_the_first_finds_nothing():
    tight = VehicleLimits(3.0, 18.0, (2.0, 2.0, 2.0), 8.0, 9.81, math.radians(60))  # 2 m/s^3: reaches ~0.1 m
    times, pos = _hand_made(0.40, 0.70)
    scan = TimingScan("middle", [("margin", tight), ("full limits", LIM)], VOL)
    scan.set_candidates(times, pos)
    ch = _run(scan, 0.0)
    assert ch.t_hat_s is not None and ch.limits_label == "full limits" and "no margin" in ch.reason
    scan = TimingScan("middle", [("margin", LIM), ("full limits", LIM)], VOL)
    scan.set_candidates(times, pos)
    ch = _run(scan, 0.0)
    assert ch.limits_label == "margin" and scan.steps == 2  # the screen and split search, then one plan


def test_fallback_each_plans_a_refused_candidate_at_full_limits_on_the_next_step():
    """With fallback_each, a candidate the first limit set refuses is planned with the next set at
    once: here the margin set's body-rate limit refuses every plan (its split search, which knows no
    rates, passes), and the full limits fly the first candidate. Without it, the full limits come
    only after the margin set has planned max_tries candidates, one step each."""
    no_rates = dataclasses.replace(LIM, omega_max=0.05)
    times, pos = _hand_made(0.40, 0.70)
    runs = {}
    for fallback in (False, True):
        scan = TimingScan("middle", [("margin", no_rates), ("full limits", LIM)], VOL, fallback_each=fallback)
        scan.set_candidates(times, pos)
        ch = _run(scan, 0.0)
        assert ch.t_hat_s is not None and ch.limits_label == "full limits" and "no margin" in ch.reason
        runs[fallback] = (scan.steps, ch.t_hat_s)
    assert runs[True][0] == 3                      # split search, margin plan (refused), full-limits plan
    assert runs[False][0] == 1 + scan.max_tries + 2  # the margin stage to its end, then split and one plan
    assert runs[True][1] == runs[False][1]          # the same preferred candidate either way


def test_fallback_each_never_plans_a_candidate_twice_with_one_limit_set():
    """Both sets refuse everything: each candidate is planned at most once per set, and the scan ends."""
    no_rates = dataclasses.replace(LIM, omega_max=0.05)
    times, pos = _hand_made(0.40, 0.70)
    scan = TimingScan("middle", [("margin", no_rates), ("full limits", no_rates)], VOL, fallback_each=True)
    scan.set_candidates(times, pos)
    ch = _run(scan, 0.0)
    assert ch.t_hat_s is None and ch.reason.startswith("no feasible interception time")
    # the split search, max_tries margin plans each followed by its full-limits plan, then the full
    # stage's split search finds every candidate it may plan already planned, and the scan ends
    assert scan.steps == 2 + 2 * scan.max_tries


def test_candidates_in_the_past_are_never_chosen():
    times, pos = _hand_made(0.40, 1.00)
    scan = TimingScan("earliest", [("limits", LIM)], VOL, max_tries=100)
    scan.set_candidates(times, pos)
    assert scan.step(0.0, HP, Z, Z) is None    # screened and split-searched at t = 0
    ch = _run(scan, 0.5)                       # planned 0.5 s later: 0.40..0.50 are gone
    assert ch.t_hat_s > 0.5 and ch.planned_at_s == 0.5
    assert all(t > 0.5 for t, (ok, _, _) in ((times[i], p) for i, p in ch.plans.items()))


def test_the_compiled_screen_agrees_with_each_axis_reach_interval():
    """reach_screen (one compiled loop) against the per-axis reachable intervals at the outer bounds,
    on seeded random states and candidates (targets near the edges included)."""
    from gcs.planning import VehicleLimits, reach_screen, reachable_interval

    lim = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(60.0, 80.0, 100.0), omega_max=12.0, g=9.81)
    lateral = float(np.sqrt(lim.a_max ** 2 - lim.g ** 2))
    lo = [-lateral, -lateral, lim.a_min - lim.g]
    hi = [lateral, lateral, lim.a_max - lim.g]
    rng = np.random.default_rng(5)
    inside = 0
    for _ in range(60):
        p0, v0, a0 = rng.uniform(-1, 1, 3) + [0, 0, 1.5], rng.uniform(-3, 3, 3), rng.uniform(-3, 3, 3)
        dt = rng.uniform(0.0, 1.5, 40)
        tg = p0 + rng.uniform(-4, 4, (40, 3))
        ok, margin = reach_screen(p0, v0, a0, dt, tg, lim)
        ref_ok = np.ones(40, dtype=bool)
        ref_m = np.full(40, np.inf)
        for k in range(3):
            q_lo, q_hi = reachable_interval(p0[k], v0[k], a0[k], dt, lo[k], hi[k], lim.j_max[k])
            ref_m = np.minimum(ref_m, np.minimum(tg[:, k] - q_lo, q_hi - tg[:, k]) / np.maximum(q_hi - q_lo, 1e-9))
            ref_ok &= (tg[:, k] >= q_lo) & (tg[:, k] <= q_hi)
        assert np.array_equal(ok, ref_ok)
        np.testing.assert_allclose(margin, ref_m, rtol=0, atol=1e-12)
        inside += int(ok.sum())
    assert 100 < inside < 60 * 40 - 100  # both verdicts exercised
    with pytest.raises(ValueError):
        reach_screen(p0, v0, a0, dt[:3], tg, lim)
    with pytest.raises(ValueError):
        reach_screen(p0, v0, a0, -dt, tg, lim)


@pytest.mark.parametrize("strategy", ["middle", "largest_margin", "earliest", "lowest_speed"])
@pytest.mark.parametrize("near, expected", [(0.30, 0.45), (0.62, 0.62), (1.10, 0.95), (0.775, 0.77)])
def test_a_re_choice_takes_the_feasible_time_nearest_the_current_one(strategy, near, expected):
    """During an interception the time is chosen again nearest the one being flown, whatever the strategy:
    the maneuver under way changes least (feasible range 0.45..0.95 s; a tie goes to the earlier)."""
    times, pos = _hand_made(0.45, 0.95)
    scan = TimingScan(strategy, [("margin", LIM)], VOL, nearest_to_s=near)
    scan.set_candidates(times, pos)
    ch = _run(scan, 0.0)
    assert ch.t_hat_s == pytest.approx(expected, abs=1e-9)
    assert ch.plan is not None and ch.plan.ok


class _MovingPrediction:
    """A predictor over the hand-made candidates whose path the test replaces (a young track's estimate
    moving): each call returns the current path's position at each time; ``drift_m`` moves it further
    along x on every call."""

    def __init__(self, times, pos, drift_m=0.0):
        self.times, self.pos, self.drift_m, self.calls = times, pos, drift_m, 0

    def __call__(self, t):
        self.calls += 1
        idx = np.rint((np.atleast_1d(t) - self.times[0]) / (self.times[1] - self.times[0])).astype(int)
        return self.pos[idx] + [self.drift_m * self.calls, 0.0, 0.0]


def test_a_candidate_whose_prediction_moved_makes_the_scan_screen_again_on_fresh_predictions():
    """The screen passed 0.40..0.70 s on the first estimate; by the plan step the estimate puts the
    reachable stretch at 0.80..1.00 s. With rescreen_moved_m the plan step screens again instead of
    planning a stale candidate, and the scan takes the middle of the new stretch; without it, it plans
    the candidates its first screen passed (now 20 m away) and refuses."""
    times, first = _hand_made(0.40, 0.70)
    _, moved = _hand_made(0.80, 1.00)
    verdicts = {}
    for rescreen in (math.inf, 0.05):
        scan = TimingScan("middle", [("margin", LIM), ("full limits", LIM)], VOL, fallback_each=True,
                          rescreen_moved_m=rescreen)
        scan.set_candidates(times, first)
        assert scan.step(0.0, HP, Z, Z) is None and scan.next_step == "plan"  # screened on the first estimate
        predict = _MovingPrediction(times, moved)
        while (ch := scan.step(0.0, HP, Z, Z, predict)) is None:
            pass
        verdicts[rescreen] = ch
        assert scan.rescreens == (0 if rescreen == math.inf else 1)
    stale, fresh = verdicts[math.inf], verdicts[0.05]
    assert stale.t_hat_s is None and "screened again" not in stale.reason
    assert fresh.t_hat_s == pytest.approx(0.90, abs=1e-9) and fresh.limits_label == "margin"
    np.testing.assert_allclose(fresh.plan.target, HP + [0.3, 0.0, 0.0])
    # what the choice reports is the fresh screen: the feasible range is the new stretch
    assert fresh.feasible_times[0] == pytest.approx(0.80) and fresh.feasible_times[-1] == pytest.approx(1.00)


def test_a_prediction_that_keeps_moving_screens_again_at_most_max_rescreens_times():
    """A prediction that moves 10 cm on every call: the scan screens again max_rescreens times, then
    plans what the last screen passed, and ends (here with a flyable plan: the drift is small against
    the reach); a prediction that holds still is never screened again."""
    times, pos = _hand_made(0.40, 0.70)
    for drift, want in ((0.1, 3), (0.0, 0)):
        scan = TimingScan("middle", [("margin", LIM)], VOL, rescreen_moved_m=0.05, max_rescreens=3)
        scan.set_candidates(times, pos)
        ch = _run_with(scan, _MovingPrediction(times, pos, drift))
        assert scan.rescreens == want
        assert ch.t_hat_s is not None and ch.plan.ok


def test_rescreen_settings_are_checked():
    for bad in (dict(rescreen_moved_m=0.0), dict(rescreen_moved_m=float("nan")), dict(max_rescreens=-1)):
        with pytest.raises(ValueError, match="rescreen"):
            TimingScan("middle", [("margin", LIM)], VOL, **bad)


def _run_with(scan, predict, now=0.0):
    while (ch := scan.step(now, HP, Z, Z, predict, floor_height_m=0.5)) is None:
        pass
    return ch
