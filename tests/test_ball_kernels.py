"""The ball filter's compiled kernels against their numpy forms, restated here independently.

``_step_kernel`` (the EKF's prediction: RK4 mean, second-order transition, process noise) and
``_window_curvature`` (the free-flight check's quadratic fit to the residuals) are loops on floats
so they compile; the references below are the matrix formulas they implement, in numpy (matrix
products, ``lstsq``), on seeded random states. Also run interpreted (tests/test_planner_nojit.py).
"""

from __future__ import annotations

import math

import numpy as np

from gcs.estimation.ball import _rk4_floats, _step_kernel, _window_curvature, propagate_ball

G = 9.81


def step_reference(x: np.ndarray, dt: float, g: float, step_s: float, q_acc: float, q_drag: float):
    """x_next, F, Q over dt: per sub-step Fi = I + Ah + (Ah)^2/2 of the drag Jacobian, F <- Fi F,
    Q <- Fi Q Fi^T + Qd (white acceleration, drag random walk)."""
    n = max(1, int(math.ceil(dt / step_s - 1e-9)))
    h = dt / n
    s = tuple(float(c) for c in x[:6])
    k = max(float(x[6]), 0.0)
    I3 = np.eye(3)
    qd = np.zeros((7, 7))
    qd[:3, :3] = I3 * (q_acc * h ** 3 / 3.0)
    qd[:3, 3:6] = qd[3:6, :3] = I3 * (q_acc * h * h / 2.0)
    qd[3:6, 3:6] = I3 * (q_acc * h)
    qd[6, 6] = q_drag * h
    F, Q = np.eye(7), np.zeros((7, 7))
    for _ in range(n):
        v = np.array(s[3:6])
        speed = float(np.linalg.norm(v))
        A = np.zeros((7, 7))
        A[:3, 3:6] = I3
        if speed > 1e-9:
            A[3:6, 3:6] = -k * (speed * I3 + np.outer(v, v) / speed)
        A[3:6, 6] = -speed * v
        Fi = np.eye(7) + A * h + 0.5 * (A * h) @ (A * h)
        F = Fi @ F
        Q = Fi @ Q @ Fi.T + qd
        s = _rk4_floats(*s, k, g, h)
    return np.array([*s, x[6]]), F, Q


def curvature_reference(ts, zs, p, v, k, t0, g, step_s) -> float:
    model, _ = propagate_ball(p, v, k, ts - t0, g, step_s)
    tau = ts - ts.mean()
    X = np.column_stack([np.ones_like(tau), tau, 0.5 * tau * tau])
    coef, *_ = np.linalg.lstsq(X, zs - model, rcond=None)
    return float(np.linalg.norm(coef[2]))


def test_the_compiled_filter_step_is_its_matrix_form():
    rng = np.random.default_rng(21)
    for i in range(200):
        x = np.concatenate([rng.uniform(-3, 3, 3), rng.uniform(-9, 9, 3), [rng.uniform(-0.05, 0.3)]])
        if i % 25 == 0:
            x[3:6] = 0.0  # at rest: the drag block is zero
        dt = float(rng.choice([rng.uniform(1e-4, 0.012), rng.uniform(0.012, 0.08)]))
        step_s = float(rng.choice([0.005, 0.01]))
        q_acc, q_drag = float(rng.uniform(0.1, 30)), float(rng.uniform(1e-4, 0.1))
        want = step_reference(x, dt, G, step_s, q_acc, q_drag)
        got = _step_kernel(*map(float, x), dt, G, step_s, q_acc, q_drag)
        for w, g_ in zip(want, got):
            assert np.allclose(g_, w, rtol=1e-12, atol=1e-15), (i, np.max(np.abs(g_ - w)))
        assert np.allclose(got[2], got[2].T, rtol=0, atol=1e-15)  # Q stays symmetric


def test_the_compiled_free_flight_check_is_the_least_squares_fit():
    rng = np.random.default_rng(22)
    for i in range(200):
        m = int(rng.integers(3, 40))
        ts = np.sort(rng.uniform(0.0, 0.15, m))
        ts[-1] = 0.15
        p, v, k = rng.uniform(-3, 3, 3), rng.uniform(-8, 8, 3), float(rng.uniform(0.0, 0.2))
        t0 = float(ts[-1] - rng.choice([0.0, 0.01]))  # the state at the newest sample, or just before it
        path, _ = propagate_ball(p, v, k, ts - t0, G, 0.01)
        extra = rng.uniform(-8, 8, 3) * (i % 2)  # half of them held by a hand: an acceleration of its own
        zs = path + 0.5 * np.outer((ts - ts.mean()) ** 2, extra) + rng.normal(0, 0.002, (m, 3))
        want = curvature_reference(ts, zs, p, v, k, t0, G, 0.01)
        got = _window_curvature(ts, zs, *map(float, p), *map(float, v), k, t0, G, 0.01)
        assert math.isclose(got, want, rel_tol=1e-8, abs_tol=1e-9), (i, got, want)
        if i % 2:
            assert abs(got - float(np.linalg.norm(extra))) < 0.35 * np.linalg.norm(extra) + 3.0, (got, extra)


def test_a_window_with_one_time_is_not_judged_ballistic():
    ts = np.full(4, 0.1)
    zs = np.zeros((4, 3))
    assert _window_curvature(ts, zs, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.1, 0.1, G, 0.01) == math.inf


def test_the_fan_of_differences_is_eight_predictions_to_the_last_bit():
    """propagate_fan (the first look's gate: eight perturbed predictions in one compiled call) equals
    propagate_ball called eight times, bit for bit: offsets of either sign, k at and near zero (k - h_k
    clamped), steps and g as configured."""
    from gcs.estimation.ball import propagate_fan

    rng = np.random.default_rng(8)
    for i in range(400):
        p = rng.uniform(-3, 3, 3)
        v = rng.uniform(-9, 9, 3)
        k = (0.0, 5e-4, 1e-3)[i % 3] if i % 4 == 0 else rng.uniform(0.0, 0.3)
        dt = rng.uniform(-0.3, 1.5) if i % 5 else 0.0
        h_v, h_k = rng.choice([1e-3, 1e-2]), rng.choice([1e-3, 2e-3])
        g, step = rng.choice([9.81, 9.80665]), rng.choice([0.005, 0.002, 0.01])
        got = propagate_fan(p, v, k, dt, h_v, h_k, g, step)
        want = []
        for j in range(3):
            dv = np.zeros(3)
            dv[j] = h_v
            want.append(propagate_ball(p, v + dv, k, [dt], g, step)[0][0])
            want.append(propagate_ball(p, v - dv, k, [dt], g, step)[0][0])
        want.append(propagate_ball(p, v, k + h_k, [dt], g, step)[0][0])
        want.append(propagate_ball(p, v, max(k - h_k, 0.0), [dt], g, step)[0][0])
        assert got.shape == (8, 3)
        assert np.array_equal(got, np.array(want)), (i, got - np.array(want))
