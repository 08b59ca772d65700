"""Ball estimator on synthetic throws with a known drag coefficient.

The truth is integrated here with a fine fixed-step RK4 on numpy vectors
(0.5 ms), independent of the estimator's float-RK4 grid integrator.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from gcs.config import default_config
from gcs.estimation.ball import BallEstimator, NoTrackError, UpdateStatus, propagate_ball

G = 9.81
P0 = np.array([3.0, 0.5, 1.3])
V0 = np.array([-3.5, -0.3, 5.5])


def truth_path(p0, v0, k, times, h=5e-4, g=G):
    """(N, 6) true (position, velocity) at ``times`` (sorted, >= 0), fine RK4 from t = 0."""
    def f(s):
        v = s[3:]
        a = -k * np.linalg.norm(v) * v
        a[2] -= g
        return np.concatenate([v, a])

    s = np.concatenate([p0, v0]).astype(float)
    t = 0.0
    out = np.empty((len(times), 6))
    for i, T in enumerate(times):
        while t < T - 1e-12:
            hh = min(h, T - t)
            k1 = f(s)
            k2 = f(s + hh / 2 * k1)
            k3 = f(s + hh / 2 * k2)
            k4 = f(s + hh * k3)
            s = s + hh / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
            t += hh
        out[i] = s
    return out


def flight(k, times, p0=P0, v0=V0):
    """True path up to (not including) the landing (z < 0.05 m)."""
    tr = truth_path(p0, v0, k, times)
    below = np.nonzero(tr[:, 2] < 0.05)[0]
    n = below[0] if below.size else len(times)
    return times[:n], tr[:n]


def est0(**overrides):
    cfg = dataclasses.replace(default_config().ball, **overrides)
    return BallEstimator(cfg, mocap_latency_s=0.0)


def feed(est, times, positions):
    return [est.update(t, p) for t, p in zip(times, positions)]


def state_tuple(est):
    s = est.state
    if s is None:
        return None
    return (s.t_s, s.position.tobytes(), s.velocity.tobytes(), s.drag, s.covariance.tobytes(),
            est._ekf.x.tobytes(), est._ekf.P.tobytes(), est._t_last, est._mode, est.outliers, est.reinits)


# --------------------------------------------------------------------- accuracy


@pytest.mark.parametrize("k", [0.05, 0.1, 0.2, 0.3])
@pytest.mark.parametrize("seed", range(3))
def test_drag_within_10_percent_at_0p3s_and_prediction_within_2cm(k, seed):
    rng = np.random.default_rng(seed)
    times = np.arange(0.0, 1.6, 0.005)                      # 200 Hz
    ts, tr = flight(k, times)
    est = est0()
    k_at_03 = None
    pred_err = None
    t_land = ts[-1]
    for i, (t, p) in enumerate(zip(ts, tr[:, :3])):
        r = est.update(t, p + rng.normal(0.0, 0.001, 3))
        assert r.status is not UpdateStatus.OUTLIER
        if t >= 0.15:
            assert est.in_flight, t
        if k_at_03 is None and t >= 0.3 - 1e-9:
            k_at_03 = est.state.drag
        if pred_err is None and t >= t_land - 0.4 - 1e-9:
            j = i + 80                                        # 0.4 s ahead
            pred_err = float(np.linalg.norm(est.predict([ts[j]])[0] - tr[j, :3]))
    assert abs(k_at_03 - k) / k < 0.10, (k, k_at_03)
    assert pred_err < 0.02, pred_err
    assert est.outliers == 0 and est.reinits == 0


def test_predict_matches_fine_reference_integration():
    """The estimator's integrator alone (no filter): micrometre agreement over 1 s, either direction."""
    k = 0.2
    times = np.linspace(0.0, 1.0, 101)
    tr = truth_path(P0, V0, k, times, h=1e-4)
    p, v = propagate_ball(P0, V0, k, times, G, 0.005)
    assert np.max(np.abs(p - tr[:, :3])) < 1e-6
    assert np.max(np.abs(v - tr[:, 3:])) < 1e-6
    # backwards from the end state recovers the start
    pb, vb = propagate_ball(tr[-1, :3], tr[-1, 3:], k, [-1.0, 0.0], G, 0.005)
    assert np.allclose(pb[0], P0, atol=1e-6) and np.allclose(vb[0], V0, atol=1e-6)
    assert np.allclose(pb[1], tr[-1, :3], atol=0)


def test_predict_is_vectorised_and_order_free():
    times = np.arange(0.0, 0.3, 0.005)
    ts, tr = flight(0.1, times)
    est = est0()
    feed(est, ts, tr[:, :3])
    q = np.array([1.0, 0.31, 0.5, ts[-1], 0.2])
    many = est.predict(q)
    assert many.shape == (5, 3)
    for i, t in enumerate(q):
        assert np.allclose(est.predict(t)[0], many[i], atol=1e-12)
    p, v = est.predict_states(q)
    assert np.allclose(p, many) and v.shape == (5, 3)
    assert np.allclose(est.predict(est.state.t_s)[0], est.state.position)


# --------------------------------------------------------------------- robustness


@pytest.mark.parametrize("seed", range(3))
def test_outliers_and_dropouts_do_not_derail(seed):
    rng = np.random.default_rng(10 + seed)
    k = 0.15
    times = np.arange(0.0, 1.6, 0.005)
    ts, tr = flight(k, times)
    keep = np.ones(len(ts), bool)
    keep[rng.random(len(ts)) < 0.07] = False                  # random drops
    for start in rng.choice(np.arange(10, len(ts) - 20), 3, replace=False):
        keep[start:start + 10] = False                         # three 50 ms bursts
    assert 0.1 < 1 - keep.mean() < 0.25
    meas = tr[:, :3] + rng.normal(0.0, 0.001, (len(ts), 3))
    bad = rng.random(len(ts)) < 0.01
    bad[[20, 60]] = True                                       # at least a couple, after start-up
    dirs = rng.normal(size=(len(ts), 3))
    meas[bad] += 0.3 * dirs[bad] / np.linalg.norm(dirs[bad], axis=1, keepdims=True)
    est = est0()
    statuses = {}
    for t, z, kp in zip(ts, meas, keep):
        if kp:
            statuses[t] = est.update(t, z).status
    n_bad = int((bad & keep).sum())
    assert est.outliers == n_bad
    assert all(statuses[t] is UpdateStatus.OUTLIER for t in ts[bad & keep])
    assert est.reinits == 0
    st = est.state
    j = int(np.searchsorted(ts, st.t_s))
    assert np.linalg.norm(st.position - tr[j, :3]) < 0.005
    assert np.linalg.norm(st.velocity - tr[j, 3:]) < 0.05
    assert abs(st.drag - k) / k < 0.05


@pytest.mark.parametrize("k", [0.05, 0.3])
@pytest.mark.parametrize("seed", range(3))
def test_irregular_steps_100_to_360_hz(seed, k):
    rng = np.random.default_rng(20 + seed)
    dts = rng.uniform(1 / 360, 1 / 100, 600)
    times = np.cumsum(dts)
    times = times[times < 1.6]
    ts, tr = flight(k, np.concatenate([[0.0], times]))
    est = est0()
    k_03 = None
    for t, p in zip(ts, tr[:, :3]):
        r = est.update(t, p + rng.normal(0, 0.001, 3))
        assert r.status is not UpdateStatus.OUTLIER
        if k_03 is None and t >= 0.3:
            k_03 = est.state.drag
    assert abs(k_03 - k) / k < 0.10
    j = len(ts) - 1
    assert np.linalg.norm(est.state.position - tr[j, :3]) < 0.003


def test_second_throw_after_landing_reinitialises():
    rng = np.random.default_rng(3)
    times = np.arange(0.0, 1.6, 0.005)
    ts, tr = flight(0.1, times)
    est = est0()
    feed(est, ts, tr[:, :3] + rng.normal(0, 0.001, (len(ts), 3)))
    assert est.in_flight
    # the ball lands and rests on the floor for a while
    t = ts[-1]
    rest = np.array([tr[-1, 0], tr[-1, 1], 0.02])
    for _ in range(40):
        t += 0.005
        r = est.update(t, rest + rng.normal(0, 0.001, 3))
        assert r.status is not UpdateStatus.REINITIALISED
    assert est.landed and not est.in_flight
    assert est.reinits == 0
    # a new throw from elsewhere, with a different drag, right away (no gap)
    v2 = np.array([2.0, 1.0, 6.0])
    p2 = np.array([-2.0, 0.0, 1.0])
    ts2, tr2 = flight(0.25, np.arange(0.0, 1.6, 0.005), p0=p2, v0=v2)
    results = feed(est, t + 0.005 + ts2, tr2[:, :3] + rng.normal(0, 0.001, (len(ts2), 3)))
    assert results[0].status is UpdateStatus.REINITIALISED and "landing" in results[0].reason
    assert est.reinits == 1 and est.outliers == 0
    assert abs(est.state.drag - 0.25) / 0.25 < 0.05


def test_gap_longer_than_reinit_after_s_starts_a_new_track():
    times = np.arange(0.0, 0.6, 0.005)
    ts, tr = flight(0.1, times)
    est = est0()
    feed(est, ts[:40], tr[:40, :3])
    assert est.in_flight
    r = est.update(ts[40] + est.config.reinit_after_s + 0.01, tr[100, :3])
    assert r.status is UpdateStatus.REINITIALISED and "gap" in r.reason
    assert est.reinits == 1 and est.state is None and not est.in_flight
    with pytest.raises(NoTrackError):
        est.predict([1.0])


def test_velocity_initialised_from_first_samples():
    ts, tr = flight(0.1, np.arange(0.0, 0.1, 0.005))
    est = est0()
    feed(est, ts[:4], tr[:4, :3])
    assert est.state is not None
    assert np.linalg.norm(est.state.velocity - tr[3, 3:]) < 0.05


def test_drag_stays_non_negative_without_drag():
    rng = np.random.default_rng(5)
    ts, tr = flight(0.0, np.arange(0.0, 1.6, 0.005))
    est = est0()
    for t, p in zip(ts, tr[:, :3]):
        est.update(t, p + rng.normal(0, 0.001, 3))
        if est.state is not None:
            assert est.state.drag >= 0.0
    assert est.state.drag < 0.01


def test_held_ball_is_not_in_flight():
    """A ball held still at 1.2 m does not look like free flight."""
    rng = np.random.default_rng(6)
    est = est0()
    for i in range(200):
        est.update(i * 0.005, np.array([0.0, 0.0, 1.2]) + rng.normal(0, 0.001, 3))
        assert not est.in_flight


def test_mocap_latency_shifts_the_state_time():
    ts, tr = flight(0.1, np.arange(0.0, 0.3, 0.005))
    est = BallEstimator(dataclasses.replace(default_config().ball), mocap_latency_s=0.005)
    feed(est, ts + 0.005, tr[:, :3])                          # arrive 5 ms after capture
    assert est.state.t_s == pytest.approx(ts[-1])
    assert np.linalg.norm(est.predict([ts[-1]])[0] - tr[-1, :3]) < 0.003


# --------------------------------------------------------------------- bad input


@pytest.mark.parametrize("t, p", [
    (0.2, [np.nan, 0.0, 1.0]),
    (0.2, [0.0, np.inf, 1.0]),
    (0.2, [1e5, 0.0, 1.0]),           # beyond any arena
    (0.2, [0.0, 1.0]),
    (0.2, [[0.0, 1.0, 2.0]]),
    (0.2, "abc"),
    (math.nan, [0.0, 0.0, 1.0]),
    (math.inf, [0.0, 0.0, 1.0]),
    ("LAST", [0.0, 0.0, 1.0]),        # equal to the last accepted time
    ("EARLIER", [0.0, 0.0, 1.0]),
])
def test_bad_input_raises_and_leaves_state_bit_identical(t, p):
    ts, tr = flight(0.1, np.arange(0.0, 0.2, 0.005))
    est = est0()
    feed(est, ts, tr[:, :3])
    before = state_tuple(est)
    rejected = est.rejected
    if t == "LAST":
        t = ts[-1]
    elif t == "EARLIER":
        t = ts[-1] - 0.001
    with pytest.raises(ValueError):
        est.update(t, p)
    assert state_tuple(est) == before
    assert est.rejected == rejected + 1
    # and it carries on normally
    assert est.update(ts[-1] + 0.005, truth_path(P0, V0, 0.1, [ts[-1] + 0.005])[0, :3]).status \
        is UpdateStatus.ACCEPTED


def test_outlier_leaves_state_bit_identical():
    ts, tr = flight(0.1, np.arange(0.0, 0.2, 0.005))
    est = est0()
    feed(est, ts[:-1], tr[:-1, :3])
    before = state_tuple(est)[:-2]
    r = est.update(ts[-1], tr[-1, :3] + np.array([0.0, 0.3, 0.0]))
    assert r.status is UpdateStatus.OUTLIER and r.mahalanobis > est.config.gate_sigma
    assert state_tuple(est)[:-2] == before
    assert est.outliers == 1


def test_predict_rejects_bad_times():
    ts, tr = flight(0.1, np.arange(0.0, 0.2, 0.005))
    est = est0()
    feed(est, ts, tr[:, :3])
    with pytest.raises(ValueError):
        est.predict([0.3, np.nan])
    with pytest.raises(ValueError):
        est.predict(np.zeros((2, 2)))


def test_state_arrays_are_read_only():
    ts, tr = flight(0.1, np.arange(0.0, 0.2, 0.005))
    est = est0()
    feed(est, ts, tr[:, :3])
    with pytest.raises(ValueError):
        est.state.position[0] = 1.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        est.state.drag = 1.0


def test_first_sample_outlier_recovers():
    rng = np.random.default_rng(8)
    ts, tr = flight(0.1, np.arange(0.0, 1.0, 0.005))
    meas = tr[:, :3] + rng.normal(0, 0.001, (len(ts), 3))
    meas[0] += np.array([0.3, 0.0, 0.0])
    est = est0()
    feed(est, ts, meas)
    assert est.reinits <= 1 and est.in_flight
    assert np.linalg.norm(est.state.position - tr[-1, :3]) < 0.003
    assert abs(est.state.drag - 0.1) < 0.01


def test_fuzzed_input_raises_only_value_error_and_state_stays_finite():
    """Arbitrary numbers (huge, non-finite, shuffled times) never crash and never poison the state."""
    from hypothesis import given, settings, strategies as st

    num = st.floats(allow_nan=True, allow_infinity=True, width=64) | st.floats(-5.0, 5.0)

    @settings(max_examples=60, deadline=None, derandomize=True)
    @given(st.lists(st.tuples(st.floats(-1.0, 3.0) | num, st.lists(num, min_size=2, max_size=4)),
                    min_size=1, max_size=40))
    def check(seq):
        est = est0()
        ts, tr = flight(0.1, np.arange(0.0, 0.1, 0.005))
        feed(est, ts, tr[:, :3])
        for t, p in seq:
            try:
                est.update(t, p)
            except ValueError:
                pass
            s = est.state
            if s is not None:
                assert np.all(np.isfinite(s.position)) and np.all(np.isfinite(s.velocity))
                assert math.isfinite(s.drag) and s.drag >= 0.0

    check()


# --------------------------------------------------------------------- expiry


def test_a_ball_that_leaves_the_stream_stops_being_in_flight():
    """Issue 8 item 1: the stream stops just above the landed height; in_flight and the track expire."""
    rng = np.random.default_rng(31)
    ts, tr = flight(0.1, np.arange(0.0, 1.6, 0.005))
    keep = tr[:, 2] > 0.1
    feed(est := est0(), ts[keep], tr[keep, :3] + rng.normal(0, 0.001, (int(keep.sum()), 3)))
    assert est.in_flight and not est.landed
    t_last = ts[keep][-1]
    assert not est.expire(t_last + est.config.reinit_after_s - 0.01) and est.in_flight
    assert est.expire(t_last + est.config.reinit_after_s + 0.01)
    assert not est.in_flight and est.state is None and est.expired == 1
    assert not est.expire(t_last + 10.0)  # nothing left to expire


def test_a_ball_on_the_floor_does_not_expire_while_it_is_seen():
    ts, tr = flight(0.1, np.arange(0.0, 1.6, 0.005))
    est = est0()
    feed(est, ts, tr[:, :3])
    t = ts[-1]
    for _ in range(200):  # 1 s on the floor, still streamed
        t += 0.005
        est.update(t, np.array([tr[-1, 0], tr[-1, 1], 0.02]))
        assert not est.expire(t + 0.001)
    assert est.landed


def test_in_flight_verdict_survives_a_short_occlusion_without_flicker():
    rng = np.random.default_rng(32)
    ts, tr = flight(0.1, np.arange(0.0, 1.6, 0.005))
    meas = tr[:, :3] + rng.normal(0, 0.001, (len(ts), 3))
    est = est0()
    gap = (ts > 0.4) & (ts < 0.6)  # 0.2 s occlusion, below reinit_after_s
    seen = []
    for t, z, hidden in zip(ts, meas, gap):
        if not hidden:
            est.update(t, z)
            if t > 0.15:
                seen.append(est.in_flight)
    assert all(seen) and est.reinits == 0


def test_a_restart_inside_a_flight_keeps_the_drag_estimate_and_a_new_throw_does_not():
    rng = np.random.default_rng(33)
    k = 0.03  # far from the prior (0.1): a restart that forgot it would be plain to see
    ts, tr = flight(k, np.arange(0.0, 1.6, 0.005))
    meas = tr[:, :3] + rng.normal(0, 0.001, (len(ts), 3))
    est = est0()
    gap = (ts > 0.6) & (ts < 0.95)  # 0.35 s > reinit_after_s: the filter restarts
    restarted_at = None
    for t, z, hidden in zip(ts, meas, gap):
        if hidden:
            continue
        r = est.update(t, z)
        if r.status is UpdateStatus.REINITIALISED and t > 0.5:
            restarted_at = t
        if restarted_at is not None and est.state is not None and restarted_at < t:
            break
    assert est.reinits == 1
    assert abs(est.state.drag - k) < 0.02, est.state.drag  # inherited, not the 0.1 prior
    assert est.state.covariance[6, 6] < est.config.drag_prior_std_per_m ** 2 / 4
    # a landing in between: the next flight is a new throw and starts from the prior
    t = ts[-1]
    for _ in range(10):
        t += 0.005
        est.update(t, np.array([tr[-1, 0], tr[-1, 1], 0.02]))
    assert est.landed
    ts2, tr2 = flight(k, np.arange(0.0, 0.05, 0.005))
    feed(est, t + 0.005 + ts2, tr2[:, :3])
    assert est.state.drag == pytest.approx(est.config.drag_prior_per_m, abs=0.02)


def test_the_compiled_prediction_grid_is_the_float_rk4():
    """propagate_ball's grid (compiled) equals the same RK4 step iterated on Python floats, both signs."""
    from gcs.estimation.ball import _rk4_floats, propagate_ball

    rng = np.random.default_rng(9)
    for _ in range(20):
        p, v, k = rng.uniform(-2, 2, 3), rng.uniform(-8, 8, 3), float(rng.uniform(0.0, 0.2))
        step = 0.01
        for sign, n in ((1.0, 81), (-1.0, 21)):  # backwards the drag model diverges: a short span
            dt = sign * np.arange(0, n) * step  # on grid points: no partial step
            got_p, got_v = propagate_ball(p, v, k, dt, 9.81, step)
            s = (*map(float, p), *map(float, v))
            for j in range(n):
                assert np.allclose(got_p[j], s[:3], rtol=1e-12, atol=1e-12)
                assert np.allclose(got_v[j], s[3:], rtol=1e-12, atol=1e-12)
                s = _rk4_floats(*s, k, 9.81, sign * step)


def test_off_grid_offsets_are_one_partial_float_rk4_step_from_the_grid_point_before():
    """Between grid points (and mixed signs in one call) the prediction is the grid state before the
    offset carried by one RK4 step of the remainder, as the float step computes it."""
    from gcs.estimation.ball import _rk4_floats, propagate_ball

    rng = np.random.default_rng(10)
    step = 0.01
    for _ in range(20):
        p, v, k = rng.uniform(-2, 2, 3), rng.uniform(-8, 8, 3), float(rng.uniform(0.0, 0.2))
        dt = np.concatenate([rng.uniform(0.0, 1.2, 30), -rng.uniform(0.0, 0.2, 10)])
        rng.shuffle(dt)
        got_p, got_v = propagate_ball(p, v, k, dt, 9.81, step)
        for d, gp, gv in zip(dt, got_p, got_v):
            sign = 1.0 if d >= 0 else -1.0
            n_all = int(np.ceil(np.max(np.abs(dt[(dt >= 0) == (d >= 0)])) / step))
            j = min(int(abs(d) / step), max(n_all - 1, 0))
            s = (*map(float, p), *map(float, v))
            for _ in range(j):
                s = _rk4_floats(*s, k, 9.81, sign * step)
            s = _rk4_floats(*s, k, 9.81, sign * (abs(d) - j * step))
            assert np.allclose(gp, s[:3], rtol=1e-12, atol=1e-12)
            assert np.allclose(gv, s[3:], rtol=1e-12, atol=1e-12)


def test_a_track_the_marker_tracker_vouches_for_is_in_flight_at_once_and_still_judged_later():
    """vouch_flight: a ball the marker tracker judged ballistic on its own window is in flight one
    sample after its backlog, not after the estimator's own window has filled (ball.flight_window_s);
    once that window is long enough, the window test judges it as any track, and a track that then
    moves like a hand (a steady 15 m/s^2 push) is no longer in flight."""
    rng = np.random.default_rng(3)
    times = np.arange(0.0, 0.4, 0.005)
    _, tr = flight(0.08, times)
    z = tr[:, :3] + rng.normal(0.0, 0.001, tr[:, :3].shape)
    plain, vouched = est0(), est0()
    feed(plain, times[:5], z[:5])
    feed(vouched, times[:5], z[:5])
    vouched.vouch_flight()
    feed(plain, times[5:6], z[5:6])
    feed(vouched, times[5:6], z[5:6])
    assert vouched.in_flight and not plain.in_flight
    feed(plain, times[6:40], z[6:40])
    feed(vouched, times[6:40], z[6:40])
    assert vouched.in_flight and plain.in_flight  # the window test agrees once it can judge
    # a vouched track that stops being ballistic: a push the drag model does not have
    hand = est0()
    t = np.arange(0.0, 0.3, 0.005)
    p = np.column_stack([1.0 + 2.0 * t + 7.5 * t * t, np.zeros_like(t), 1.5 + 0.5 * t]) + rng.normal(0, 0.001, (len(t), 3))
    feed(hand, t[:5], p[:5])
    hand.vouch_flight()
    feed(hand, t[5:], p[5:])
    assert not hand.in_flight
