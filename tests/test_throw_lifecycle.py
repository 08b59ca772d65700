"""The throw lifecycle on a virtual clock: one test per transition (pure, no simulator).

The ball estimator is stood in for by what it would say (BallView), built from a
ballistic truth integrated here with a fine numpy RK4, independent of the
lifecycle's own prediction.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import pytest

from gcs.config import default_config
from gcs.estimation.ball import BallState
from gcs.mission.throw import BallView, EndReason, ThrowPhase, ThrowRules, ThrowTracker

G = 9.81
K = 0.08
DT = 0.005
RULES = ThrowRules(prediction_worth_s=0.5, track_match_m=0.3, floor_z_m=0.05, arena_lo_m=(-6.0, -6.0),
                   arena_hi_m=(6.0, 6.0), g_mps2=G, step_s=0.01)
P0 = np.array([4.0, 0.3, 1.5])
V0 = np.array([-4.5, -0.3, 4.0])


@functools.lru_cache(maxsize=16)
def _table(p0: tuple, v0: tuple, k: float, t_end: float = 3.0, h: float = 1e-4, every: int = 10) -> np.ndarray:
    """(N, 6) states every 1 ms from t = 0, fine fixed-step RK4 on floats (independent of the lifecycle's)."""
    def f(s):
        vx, vy, vz = s[3:]
        c = -k * math.sqrt(vx * vx + vy * vy + vz * vz)
        return (vx, vy, vz, c * vx, c * vy, c * vz - G)

    def add(s, d, w):
        return tuple(a + w * b for a, b in zip(s, d))

    s = tuple(p0) + tuple(v0)
    out = [s]
    for i in range(1, int(round(t_end / h)) + 1):
        k1 = f(s)
        k2 = f(add(s, k1, h / 2))
        k3 = f(add(s, k2, h / 2))
        k4 = f(add(s, k3, h))
        s = tuple(x + h / 6 * (a + 2 * b + 2 * c + d) for x, a, b, c, d in zip(s, k1, k2, k3, k4))
        if i % every == 0:
            out.append(s)
    return np.array(out)


def truth(t, p0=P0, v0=V0, k=K):
    """(position, velocity) at time t (a whole number of ms, >= 0) of the drag model."""
    row = _table(tuple(map(float, p0)), tuple(map(float, v0)), float(k))[int(round(t * 1000))]
    return row[:3], row[3:]


def state(t, **kw) -> BallState:
    p, v = truth(t, **kw)
    return BallState(t_s=t, position=p, velocity=v, drag=kw.get("k", K), covariance=np.eye(7) * 1e-6)


def view(t, in_flight=True, landed=False, track=1, st=None, **kw) -> BallView:
    return BallView(t, in_flight, landed, st if st is not None else state(t, **kw), track)


def fly(tr: ThrowTracker, t0: float, t1: float, **kw):
    """Ticks every 5 ms from t0 to t1 with the estimator tracking the ball in free flight."""
    out = None
    for t in np.arange(t0, t1 - 1e-9, DT):
        out = tr.update(view(float(t), **kw), float(t))
    return out


def test_no_throw_until_the_estimator_judges_free_flight():
    tr = ThrowTracker(RULES)
    for t in np.arange(0.0, 0.5, DT):  # tracked, but held: not in flight
        st = tr.update(view(float(t), in_flight=False), float(t))
        assert st.phase is ThrowPhase.NONE and st.throw_id == 0 and st.snapshot is None
    st = tr.update(view(0.5), 0.5)
    assert st.phase is ThrowPhase.IN_FLIGHT and st.throw_id == 1
    assert any("throw 1 in flight" in e for e in st.events)
    p, _ = truth(0.7)
    assert np.linalg.norm(st.predict(np.array([0.7]))[0] - p) < 1e-3


@pytest.mark.parametrize("kind", ["estimator bridges it", "no view at all", "track not judged"])
def test_an_occlusion_of_0p2_s_keeps_the_throw_and_its_prediction(kind):
    tr = ThrowTracker(RULES)
    fly(tr, 0.1, 0.3)
    frozen = state(0.295)
    for t in np.arange(0.3, 0.5, DT):  # 0.2 s without a sample
        t = float(t)
        v = {"estimator bridges it": view(t, st=frozen), "no view at all": None,
             "track not judged": view(t, in_flight=False, st=frozen)}[kind]
        st = tr.update(v, t)
        assert st.phase is ThrowPhase.IN_FLIGHT and st.throw_id == 1 and not st.events
        p, _ = truth(t)
        assert np.linalg.norm(st.predict(np.array([t]))[0] - p) < 2e-3
    st = fly(tr, 0.5, 0.6)
    assert st.throw_id == 1 and st.snapshot.t_s == pytest.approx(0.595)


def test_a_filter_restart_inside_a_throw_keeps_its_id():
    tr = ThrowTracker(RULES)
    fly(tr, 0.1, 0.3, track=1)
    for t in np.arange(0.3, 0.42, DT):  # track 2 starting up: not yet judged in flight
        st = tr.update(view(float(t), in_flight=False, track=2), float(t))
        assert st.in_flight and st.throw_id == 1
    st = tr.update(view(0.42, track=2), 0.42)
    assert st.in_flight and st.throw_id == 1 and st.snapshot.t_s == 0.42
    assert any("restarted" in e and "same throw" in e for e in st.events)


def test_seen_landed_ends_the_throw_and_the_next_flight_is_a_new_throw():
    tr = ThrowTracker(RULES)
    fly(tr, 0.1, 0.9)
    st = tr.update(view(0.9, in_flight=False, landed=True, track=1), 0.9)
    assert st.phase is ThrowPhase.ENDED and st.end_reason is EndReason.LANDED and st.snapshot is None
    assert any("throw 1 ended: seen landed" in e for e in st.events)
    st = tr.update(view(1.0, track=2), 1.0)  # thrown again at once
    assert st.in_flight and st.throw_id == 2


def test_interception_passed_ends_it_and_the_same_ball_flying_on_is_not_a_new_throw():
    tr = ThrowTracker(RULES)
    fly(tr, 0.1, 0.6)
    st = tr.end(0.6, EndReason.INTERCEPTION_PASSED)
    assert st.phase is ThrowPhase.ENDED and st.end_reason is EndReason.INTERCEPTION_PASSED
    assert any("interception time passed" in e for e in st.events)
    # the ball flies on (a miss), then its track restarts (knocked by the vehicle): still throw 1's ball
    st = fly(tr, 0.6, 0.8, track=1)
    assert st.phase is ThrowPhase.ENDED and st.throw_id == 1
    st = fly(tr, 0.8, 1.0, track=2)
    assert st.phase is ThrowPhase.ENDED and st.throw_id == 1
    st = tr.update(view(1.0, in_flight=False, landed=True, track=2), 1.0)
    assert st.throw_id == 1
    st = tr.update(view(1.5, track=3), 1.5)  # the next throw
    assert st.in_flight and st.throw_id == 2


def test_after_an_end_in_the_air_a_ball_out_of_flight_for_its_worth_frees_the_next_throw():
    tr = ThrowTracker(RULES)
    fly(tr, 0.1, 0.6)
    tr.end(0.6, EndReason.INTERCEPTION_PASSED)
    for t in np.arange(0.6, 0.6 + RULES.prediction_worth_s, DT):  # nothing heard of the ball
        assert tr.update(None, float(t)).phase is ThrowPhase.ENDED
    st = tr.update(view(1.2, track=2), 1.2)
    assert st.in_flight and st.throw_id == 2


def test_a_ball_lost_near_the_floor_ends_as_predicted_below_the_floor():
    """Issue 8 item 1: the stream stops just above the landed height; the throw does not live on."""
    tr = ThrowTracker(RULES)
    t_floor = next(float(t) for t in np.arange(0.0, 3.0, 0.005) if truth(t)[0][2] < 0.1)
    last = fly(tr, 0.1, t_floor)
    assert last.in_flight
    t_last = float(np.arange(0.1, t_floor - 1e-9, DT)[-1])
    ends = []
    for t in np.arange(t_last + DT, t_last + 0.3, DT):
        st = tr.update(view(float(t), st=state(t_last)), float(t))  # the estimator still says "in flight"
        ends += [e for e in st.events if "ended" in e]
        if st.phase is ThrowPhase.ENDED:
            break
    assert st.end_reason is EndReason.LEFT_ARENA and "below the floor" in ends[0]
    assert t - t_last < 0.1  # long before the prediction would have gone stale


def test_a_ball_flying_out_of_the_arena_ends_the_throw():
    tr = ThrowTracker(RULES)
    p0, v0 = np.array([5.0, 0.0, 1.5]), np.array([6.0, 0.0, 4.0])  # away from the volume, 6 m/s
    st = fly(tr, 0.0, 0.1, p0=p0, v0=v0)
    assert st.in_flight
    st = fly(tr, 0.1, 0.3, p0=p0, v0=v0)
    assert st.phase is ThrowPhase.ENDED and st.end_reason is EndReason.LEFT_ARENA
    # coming back in from outside is no end: a throw from 7 m towards the volume is a throw
    tr2 = ThrowTracker(RULES)
    st = fly(tr2, 0.0, 0.3, p0=np.array([7.0, 0.0, 1.5]), v0=np.array([-6.0, 0.0, 4.0]))
    assert st.in_flight


def test_no_in_flight_sample_for_longer_than_the_prediction_is_worth_ends_the_throw():
    tr = ThrowTracker(RULES)
    lob = dict(p0=np.array([3.0, 0.0, 1.5]), v0=np.array([-1.0, 0.0, 9.0]))  # 2 s in the air
    fly(tr, 0.0, 0.3, **lob)
    frozen = state(0.295, **lob)
    for t in np.arange(0.3, 0.295 + RULES.prediction_worth_s - 1e-6, DT):
        assert tr.update(view(float(t), in_flight=False, st=frozen, track=2), float(t)).in_flight
    st = tr.update(view(0.3 + RULES.prediction_worth_s, in_flight=False, st=frozen, track=2),
                   0.3 + RULES.prediction_worth_s)
    assert st.phase is ThrowPhase.ENDED and st.end_reason is EndReason.STALE
    st = tr.update(view(0.9, track=3, **lob), 0.9)  # seen flying again: a new throw (worth is spent)
    assert st.in_flight and st.throw_id == 2


def test_a_flight_the_prediction_does_not_explain_replaces_the_throw():
    """A hand that looked ballistic for a moment, then the real release elsewhere: the real flight is a throw."""
    tr = ThrowTracker(RULES)
    fly(tr, 0.0, 0.2)
    other = dict(p0=np.array([-4.0, 1.0, 1.2]), v0=np.array([5.0, -1.0, 4.0]))
    st = tr.update(view(0.2, track=2, **other), 0.2)
    assert st.in_flight and st.throw_id == 2
    assert any("throw 1 ended: a new ball flight" in e for e in st.events)
    assert any("throw 2 in flight" in e for e in st.events)


def test_rules_from_the_config():
    cfg = default_config()
    r = ThrowRules.from_config(cfg)
    assert r.prediction_worth_s == cfg.ball.prediction_worth_s and r.track_match_m == cfg.mission.track_match_m
    assert r.arena_lo_m == (cfg.arena.volume_min_m[0] - cfg.mission.ball_arena_margin_m,
                            cfg.arena.volume_min_m[1] - cfg.mission.ball_arena_margin_m)
    with pytest.raises(ValueError):
        ThrowTracker(ThrowRules(0.0, 0.3, 0.05, (-6, -6), (6, 6)))


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_the_judging_std_agrees_with_monte_carlo_propagation(seed):
    """ThrowStatus.position_std_m (the first look's gate) against sampling: states drawn from the
    snapshot's covariance over position, velocity and drag, each propagated with the drag model to the
    middle of the candidate times; the root of the sample covariance's trace agrees within 15 %."""
    from gcs.estimation.ball import propagate_ball
    from gcs.mission.throw import ThrowStatus
    rng = np.random.default_rng(seed)
    p0 = np.array([4.0, 0.3, 1.6]) + rng.normal(0.0, 0.2, 3)
    v0 = np.array([-4.5, -0.5, 5.5]) + rng.normal(0.0, 0.5, 3)
    k = 0.08
    A = rng.normal(size=(7, 7))
    scale = np.array([0.003, 0.003, 0.003, 0.05, 0.05, 0.05, 0.06])
    P = (A @ A.T / 7.0) * np.outer(scale, scale)  # a young track: the drag k least known
    st = BallState(0.0, p0, v0, k, P)
    status = ThrowStatus(0.0, ThrowPhase.IN_FLIGHT, 1, st)
    floor, lead = 0.5, 0.05
    sigma = status.position_std_m(0.0, floor, lead)
    # the same middle time the gate uses (drag-free fall to the floor height from the snapshot)
    t_end = (v0[2] + math.sqrt(v0[2] ** 2 + 2 * 9.81 * (p0[2] - floor))) / 9.81
    t_mid = 0.5 * (lead + t_end)
    x = rng.multivariate_normal(np.concatenate([p0, v0, [k]]), P, size=4000)
    ends = np.array([propagate_ball(s[:3], s[3:6], max(s[6], 0.0), np.array([t_mid]), 9.81, 0.01)[0][0]
                     for s in x])
    mc = math.sqrt(float(np.trace(np.cov(ends.T))))
    assert sigma == pytest.approx(mc, rel=0.15), (sigma, mc)
