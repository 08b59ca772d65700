"""3D plan properties (hypothesis): thrust bounds, body rates, interception residual, status reasons."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from gcs.planning import (PlanStatus, VehicleLimits, Volume, axis_bounds, plan_interception, plan_to_rest,
                          thrust_and_rates)

LIM = VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, g=9.81,
                    tilt_max=math.radians(60))
VOL = Volume((-3.0, -3.0, 0.3), (3.0, 3.0, 4.0))

vec = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(3)))


def _dense_check(plan, lim):
    """Thrust within bounds all along; body rates within the limit on the flown part (up to t_hat
    for an interception, all of a to-rest plan), and the exact per-arc maxima bound every sample."""
    T = plan.time_to_rest
    t = np.linspace(0.0, T, 3001)
    if plan.t_hat is not None:
        t = np.union1d(t, np.linspace(0.0, plan.t_hat, 3001))
    p, v, a, j = plan.sample(t)
    f = a + np.array([0.0, 0.0, lim.g])
    nf = np.linalg.norm(f, axis=1)
    assert nf.min() >= lim.a_min - 1e-9 and nf.max() <= lim.a_max + 1e-9
    w = np.linalg.norm(np.cross(f, j), axis=1) / nf ** 2
    # an interception flies [0, t_hat): at t_hat itself a sample reads the jerk of the arc that starts there,
    # the tail's (where an axis switches exactly at t_hat), which max_body_rate_tail bounds
    flown = t < plan.t_hat if plan.t_hat is not None else t <= T
    assert w[flown].max() <= lim.omega_max + 1e-9
    assert w[flown].max() <= plan.max_body_rate + 1e-9  # the exact per-arc maximum bounds every sample
    if plan.t_hat is not None and (~flown).any():
        assert w[~flown].max() <= plan.max_body_rate_tail + 1e-9
    return p


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dp=vec, v0=vec, t_hat=st.floats(0.3, 1.5))
def test_interception_plans_respect_limits(dp, v0, t_hat):
    p0 = np.array([0.0, 0.0, 1.5])
    target = p0 + 1.5 * np.array(dp)
    plan = plan_interception(p0, np.array(v0), np.zeros(3), target, t_hat, LIM, VOL)
    if not plan.ok:
        assert plan.status in PlanStatus and plan.reason
        return
    p = _dense_check(plan, LIM)
    assert np.all(p >= np.array(VOL.lo) - 1e-9) and np.all(p <= np.array(VOL.hi) + 1e-9)
    hit = plan.sample(t_hat)[0]
    assert np.max(np.abs(hit - target)) <= 1e-9


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dp=vec, v0=vec)
def test_to_rest_plans_reach_the_target_at_rest(dp, v0):
    p0 = np.array([0.0, 0.0, 1.5]) + 2.0 * np.array(dp)
    plan = plan_to_rest(p0, np.array(v0), np.zeros(3), [0.0, 0.0, 1.5], LIM)
    assert plan.ok, plan.reason
    _dense_check(plan, LIM)
    p, v, a, _ = plan.sample(plan.time_to_rest + 0.1)
    assert np.allclose(p, [0.0, 0.0, 1.5], atol=1e-9) and np.allclose(v, 0) and np.allclose(a, 0)


def test_unreachable_targets_get_precise_status():
    p0, z = np.array([0.0, 0.0, 1.5]), np.zeros(3)
    assert plan_interception(p0, z, z, [0.0, 0.0, 3.5], 0.3, LIM).status is PlanStatus.Z_UNREACHABLE
    assert plan_interception(p0, z, z, [2.5, 0.0, 1.5], 0.3, LIM).status is PlanStatus.XY_UNREACHABLE
    # reachable in time, but the overshoot after it leaves the box
    out = plan_interception(p0, z, z, [2.5, 0.0, 1.5], 0.75, LIM, VOL)
    assert plan_interception(p0, z, z, [2.5, 0.0, 1.5], 0.75, LIM).ok
    assert out.status is PlanStatus.XY_LEAVES_VOLUME, out.reason
    assert "unreachable" in plan_interception(p0, z, z, [0.0, 0.0, 3.5], 0.3, LIM).reason


def test_effort_split_keeps_thrust_in_bounds():
    for cz in np.linspace(LIM.g / LIM.a_max + 1e-3, 1 - 1e-3, 15):
        for cx in np.linspace(0.01, 0.99, 15):
            b = axis_bounds(cx, cz, LIM)
            for sx in (-1, 1):
                for sy in (-1, 1):
                    for zz in (b.lo[2], b.hi[2]):
                        f = np.array([b.hi[0] * sx, b.hi[1] * sy, zz + LIM.g])
                        assert LIM.a_min - 1e-9 <= np.linalg.norm(f) <= LIM.a_max + 1e-9
                        assert math.atan2(np.hypot(f[0], f[1]), f[2]) <= LIM.tilt_max + 1e-9


def test_command_signs_and_hover():
    # hover: thrust g, no rates
    a, w = thrust_and_rates(np.zeros(3), np.zeros(3), np.eye(3), 9.81)
    assert a == pytest.approx(9.81) and np.allclose(w, 0)
    # jerk towards +x (forward) needs the thrust axis to tip forward: nose down = positive FLU pitch rate
    a, w = thrust_and_rates(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.eye(3), 9.81)
    assert w[1] > 0 and abs(w[0]) < 1e-12
    # jerk towards +y (left) needs a roll to the left: negative FLU roll rate
    a, w = thrust_and_rates(np.zeros(3), np.array([0.0, 1.0, 0.0]), np.eye(3), 9.81)
    assert w[0] < 0 and abs(w[1]) < 1e-12
    # attitude feedback turns a tilted thrust axis back up
    from scipy.spatial.transform import Rotation
    R = Rotation.from_euler("x", 0.2).as_matrix()  # rolled left-side-up: thrust axis towards -y
    _, w = thrust_and_rates(np.zeros(3), np.zeros(3), R, 9.81, attitude_gain=10.0)
    assert w[0] < 0


def test_command_agrees_with_the_vector_form_of_eqs_5_to_8():
    """thrust_and_rates (written on floats) against eqs. (5)-(8) in vector form, with the attitude term."""
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(3)
    for _ in range(500):
        R = Rotation.from_rotvec(rng.normal(size=3) * 0.6).as_matrix()
        acc, jerk, k = rng.normal(size=3) * 5.0, rng.normal(size=3) * 50.0, float(rng.uniform(0.0, 20.0))
        f = acc + np.array([0.0, 0.0, 9.81])
        fb = f / np.linalg.norm(f)
        body = R.T @ ((jerk - fb * (fb @ jerk)) / np.linalg.norm(f))  # = (omega_y, -omega_x, 0) in FLU
        err = R.T @ np.cross(R[:, 2], fb)
        want = np.array([-body[1] + k * err[0], body[0] + k * err[1], 0.0])
        a, w = thrust_and_rates(acc, jerk, R, 9.81, k)
        assert a == pytest.approx(np.linalg.norm(f), rel=1e-14)
        assert np.allclose(w, want, rtol=1e-12, atol=1e-12)


def test_bad_input_names_the_argument():
    z = np.zeros(3)
    with pytest.raises(ValueError, match="p0"):
        plan_interception([np.nan, 0, 0], z, z, z, 1.0, LIM)
    with pytest.raises(ValueError, match="t_hat"):
        plan_interception(z, z, z, z, -1.0, LIM)
    with pytest.raises(ValueError, match="target"):
        plan_to_rest(z, z, z, [0, 0], LIM)
    with pytest.raises(ValueError, match="criterion"):
        plan_to_rest(z, z, z, z, LIM, criterion="best")
    with pytest.raises(ValueError, match="a_min"):
        VehicleLimits(a_min=-1.0, a_max=18.0, j_max=(1, 1, 1), omega_max=1.0)


def test_vectorised_split_search_agrees_with_the_planner():
    """split_feasible (the scan's screen) says yes exactly when plan_interception finds a split."""
    from gcs.planning.spatial import split_feasible
    rng = np.random.default_rng(11)
    p0 = np.array([0.0, 0.0, 1.5])
    for _ in range(5):
        v0, a0 = rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3)
        t = rng.uniform(0.2, 1.4, 60)
        tg = p0 + rng.uniform(-1.8, 1.8, (60, 3))
        ok = split_feasible(p0, v0, a0, t, tg, LIM)
        for i in range(60):
            plan = plan_interception(p0, v0, a0, tg[i], t[i], LIM)
            found = plan.status not in (PlanStatus.Z_UNREACHABLE, PlanStatus.XY_UNREACHABLE)
            assert ok[i] == found, (i, plan.status, plan.reason)


def test_volume_shrunk_and_grown_to():
    vol = Volume((-3.0, -2.0, 0.3), (3.0, 2.0, 4.0))
    inner = vol.shrunk(0.05)
    assert inner.lo == pytest.approx((-2.95, -1.95, 0.35)) and inner.hi == pytest.approx((2.95, 1.95, 3.95))
    assert vol.shrunk(0.0) == vol
    with pytest.raises(ValueError, match="margin"):
        vol.shrunk(-0.1)
    with pytest.raises(ValueError):
        vol.shrunk(2.0)  # nothing left in y
    assert inner.grown_to((0.0, 0.0, 1.0)) is inner
    grown = inner.grown_to((2.98, 0.0, 0.0))
    assert grown.lo == pytest.approx((-2.95, -1.95, 0.0)) and grown.hi == pytest.approx((2.98, 1.95, 3.95))
    with pytest.raises(ValueError, match="finite"):
        inner.grown_to((np.nan, 0.0, 0.0))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(v0=st.floats(-8.0, 8.0), a0=st.floats(-25.0, 25.0), lo=st.floats(-15.0, -0.5), hi=st.floats(0.5, 15.0),
       J=st.floats(5.0, 200.0))
def test_the_quickest_stop_is_to_rest_s_shortest_maneuver_and_a_pure_brake(v0, a0, lo, hi, J):
    """stop_displacement (closed form) against to_rest itself: no rest position on a fine grid around
    it is reached sooner (from accelerations inside and outside the bounds); where the motion need not
    reverse, to_rest's maneuver to it never passes it (a brake, no overshoot)."""
    from gcs.planning import to_rest, to_rest_duration
    from gcs.planning.spatial import stop_displacement
    d = stop_displacement(v0, a0, lo, hi, J)
    T = float(to_rest_duration(0.0, v0, a0, d, lo, hi, J))
    span = 0.05 + abs(d)
    from gcs.jit import JIT_ENABLED
    # interpreted (test_planner_nojit runs this file without numba), a coarser grid: the same checks
    grid = d + span * np.linspace(-1.0, 1.0, 4001 if JIT_ENABLED else 401)
    Tg = to_rest_duration(0.0, v0, a0, grid, lo, hi, J)
    assert np.all(np.isfinite(Tg)) and math.isfinite(T)
    assert T <= Tg.min() + 1e-9 * (1.0 + T)
    if lo <= a0 <= hi and v0 * (v0 + a0 * abs(a0) / (2.0 * J)) >= 0.0:
        # (else the motion must reverse before the acceleration is back: to zero, or into the bounds)
        m = to_rest(0.0, v0, a0, d, lo, hi, J)
        q = m.sample(np.linspace(0.0, m.duration, 2001))[0]
        assert np.all(np.sign(d) * (q - d) <= 1e-9 * (1.0 + abs(d)))


def test_stopping_point_brakes_each_axis_with_the_stop_split():
    from gcs.planning import stopping_point, to_rest
    from gcs.planning.spatial import CZ_REST, stop_displacement
    p0, v0, a0 = np.array([0.48, -0.08, 2.27]), np.array([0.62, 0.65, 1.73]), np.array([-2.1, -6.6, 2.1])
    sp = stopping_point(p0, v0, a0, LIM)
    lo_cz = LIM.g / LIM.a_max
    b = axis_bounds(math.sqrt(0.5), lo_cz + CZ_REST * (1.0 - lo_cz), LIM)
    for k in range(3):
        assert sp[k] == p0[k] + stop_displacement(v0[k], a0[k], b.lo[k], b.hi[k], LIM.j_max[k])
    assert np.linalg.norm(sp - p0) < 0.7  # the replay's recovery rest point was 2.4 m away
    assert np.allclose(stopping_point(p0, np.zeros(3), np.zeros(3), LIM), p0)
    with pytest.raises(ValueError, match="v0"):
        stopping_point(p0, [0.0, math.nan, 0.0], a0, LIM)


# --------------------------------------------------------------------------- the maneuver continued

def _continue_from_along(plan, tgt, t_hat, d, lim, vol=None):
    """``plan`` planned again from its own state ``d`` seconds along it, at its split and jerk bounds."""
    from gcs.planning import plan_continued

    p, v, a, _ = plan.sample(d)
    return plan_continued(p, v, a, tgt, t_hat - d, plan.bounds, plan.jerk_scales, lim, vol)


def test_a_plan_continued_from_a_state_along_it_is_its_own_remainder():
    """Seeded interception problems in bulk: from states 5 ms, 50 ms and 200 ms along an accepted plan,
    the same split and jerk bounds give the same plan (principle of optimality, per axis): the aim
    on the target, the same path and no higher peak body rate, to machine precision.
    A fresh search from the same states is a new maneuver on some of them (another split or jerk)."""
    rng = np.random.default_rng(3)
    checked = fresh_differs = 0
    for _ in range(600):
        p0 = np.array([0.0, 0.0, 1.5]) + rng.normal(0, 0.05, 3)
        v0, a0 = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
        tgt = np.array([rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5), rng.uniform(0.6, 2.8)])
        t_hat = float(rng.uniform(0.3, 1.0))
        plan = plan_interception(p0, v0, a0, tgt, t_hat, LIM, VOL)
        if not plan.ok:
            continue
        for d in (0.005, 0.05, 0.2):
            if d >= t_hat - 0.02:
                continue
            same, shift = _continue_from_along(plan, tgt, t_hat, d, LIM, VOL)
            assert same.ok, (same.reason, plan.jerk_scales)
            assert shift < 1e-9
            assert same.jerk_scales == plan.jerk_scales
            assert same.max_body_rate <= plan.max_body_rate + 1e-9
            q_new = np.column_stack([ax.sample(np.linspace(0.0, t_hat - d, 80))[0] for ax in same.axes])
            q_old = plan.sample(np.linspace(d, t_hat, 80))[0]
            np.testing.assert_allclose(q_new, q_old, atol=1e-9)
            fresh = plan_interception(*plan.sample(d)[:3], tgt, t_hat - d, LIM, VOL)
            fresh_differs += fresh.ok and (fresh.bounds != plan.bounds or fresh.jerk_scales != plan.jerk_scales)
            checked += 1
    assert checked > 300
    assert fresh_differs > 0  # the fresh search is not the continuation: the test tells them apart


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dp=vec, v0=vec, t_hat=st.floats(0.3, 1.2), d=st.floats(0.001, 0.25), move=vec)
def test_a_continued_plan_aims_at_the_target_while_its_bounds_reach_it(dp, v0, t_hat, d, move):
    """Property: continued from a state along its plan towards a target that moved by up to 2 cm, the
    plan aims at the new target whenever that lies in the kept bounds' reach; otherwise its aim is
    the nearest reachable point and the shift says how far (never negative, never NaN)."""
    p0 = np.array([0.0, 0.0, 1.5])
    tgt = p0 + np.array(dp) * np.array([2.0, 2.0, 0.8])
    plan = plan_interception(p0, np.array(v0), np.zeros(3), tgt, t_hat, LIM, VOL)
    if not plan.ok or d >= t_hat - 0.01:
        return
    moved = tgt + 0.02 * np.array(move)
    same, shift = _continue_from_along(plan, moved, t_hat, d, LIM, VOL)
    assert math.isfinite(shift) and shift >= 0.0
    if same.axes is not None:
        aim = np.array(same.target)
        assert math.dist(aim, moved) == pytest.approx(shift, abs=1e-9)
        np.testing.assert_allclose(same.sample(t_hat - d)[0], aim, atol=1e-6)


def test_plan_continued_refuses_jerk_scales_outside_0_1():
    from gcs.planning import plan_continued

    plan = plan_interception([0, 0, 1.5], [0, 0, 0], [0, 0, 0], [1.0, 0.5, 2.0], 0.7, LIM, VOL)
    assert plan.ok
    for bad in ((0.0, 1.0, 1.0), (1.0, 1.5, 1.0), (1.0, float("nan"), 1.0), (1.0, 1.0)):
        with pytest.raises(ValueError, match="jerk_scales"):
            plan_continued([0, 0, 1.5], [0, 0, 0], [0, 0, 0], [1.0, 0.5, 2.0], 0.7, plan.bounds, bad, LIM, VOL)


# --------------------------------------------------------------------------- the c_z slack (mission.cz_margin)


def test_the_cz_slack_sets_where_c_z_lies_above_its_lowest_feasible_value():
    """``VehicleLimits.cz_margin`` (``mission.cz_margin``) reaches the compiled search: a plan's c_z is
    one of the search's candidates for the slack m, z + m (hi - z) first (the paper's), then
    z + m/4 (hi - z), z, z + (hi - z)/2, ... (z the lowest feasible c_z, hi the top of its range); the
    first one wins in most plans, so the slack moves c_z; the plan's words say the slack."""
    import dataclasses

    from gcs.planning.search import cz_min_search, cz_range

    fast = dataclasses.replace(LIM, omega_max=30.0)  # no rate loop: full jerk
    hi = cz_range(fast.a_max, fast.g)[1]
    rng = np.random.default_rng(5)
    first = {0.05: 0, 0.1: 0, 0.35: 0}
    n = 0
    for _ in range(200):
        p0 = np.array([0.0, 0.0, 1.5])
        target = p0 + rng.uniform(-0.8, 0.8, 3) * np.array([1.0, 1.0, 0.4])
        t = rng.uniform(0.4, 0.9)
        plans = {m: plan_interception(p0, np.zeros(3), np.zeros(3), target, t,
                                      dataclasses.replace(fast, cz_margin=m), VOL) for m in first}
        if not all(p.ok and p.jerk_scales == (1.0, 1.0, 1.0) for p in plans.values()):
            continue
        ok, z = cz_min_search(p0[2], 0.0, 0.0, target[2], t, fast.a_min, fast.a_max, fast.g,
                              math.tan(fast.tilt_max), fast.j_max[2])
        assert ok
        n += 1
        for m, p in plans.items():
            candidates = [z + (hi - z) * f for f in (m, 0.25 * m, 0.0, 0.5, 0.25, 0.75, 0.95)]
            assert min(abs(p.c_z - c) for c in candidates) < 1e-12, (m, p.c_z, candidates)
            first[m] += abs(p.c_z - candidates[0]) < 1e-12
            assert f"lowest feasible + {m:.0%} margin" in p.criterion
    assert n >= 50 and all(k >= 0.5 * n for k in first.values()), (n, first)


@pytest.mark.parametrize("bad", [-0.1, 1.0, float("nan")])
def test_a_cz_slack_outside_0_1_is_refused(bad):
    with pytest.raises(ValueError, match="cz_margin"):
        VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, cz_margin=bad)
