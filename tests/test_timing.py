"""Interception-time choice (paper VI-B) on candidate sets built by hand."""

import math

import numpy as np
import pytest

from gcs.mission.timing import candidate_times, choose_interception_time
from gcs.planning import VehicleLimits, Volume, plan_interception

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
