"""gcs.planning.finish: the stop after t_hat (checked against dense sampling) and the arrival at rest.

Review figure (printed with ``-s``): 1,000 seeded random cases like a hard throw (vehicle at rest or
moving near hover, target displacement uniform in +-2.5 m (x, y) and +-1.2 m (z) clipped 5 cm inside
the volume, t_hat uniform in [0.4, 1.3] s, volume 6 x 6 x 3 m, the config's default limits): how many
plans plan_interception accepts and how many of them the rate-limited stop after t_hat takes out of
the volume, the checker validated against densely sampled stop maneuvers.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from gcs.planning import PlanStatus, VehicleLimits, Volume, plan_interception, plan_to_rest, stopping_point
from gcs.planning.finish import (AlongPlan, StopCheck, plan_arrival, plan_arrival_along,
                                 plan_interception_with_stop, simulate_stop, stop_after_interception, stop_verdict)

LIM = VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, g=9.81,
                    tilt_max=math.radians(60))
VOL = Volume((-3.0, -3.0, 0.5), (3.0, 3.0, 3.5))  # 6 x 6 x 3 m
LO, HI = np.array(VOL.lo), np.array(VOL.hi)
HOVER = np.array([0.0, 0.0, 2.0])
SEED = 2012
N = 1000
LEAD = 0.15


def throw_case(rng: np.random.Generator):
    """(p0, v0, a0, target, t_hat): at rest or moving near hover, a hard throw's target and time."""
    p0 = HOVER + rng.uniform(-0.5, 0.5, 3)
    moving = rng.uniform() < 0.5
    v0 = rng.normal(0.0, 0.6, 3) if moving else np.zeros(3)
    a0 = rng.normal(0.0, 1.0, 3) if moving else np.zeros(3)
    target = np.clip(p0 + rng.uniform(-1.0, 1.0, 3) * np.array([2.5, 2.5, 1.2]), LO + 0.05, HI - 0.05)
    return p0, v0, a0, target, float(rng.uniform(0.4, 1.3))


def sample_times(plan, T: float, n: int = 4001) -> np.ndarray:
    """n times evenly over [0, T] and every switch time of every axis."""
    knots = [t for ax in plan.axes for t in ax.switch_times if t <= T]
    return np.union1d(np.linspace(0.0, T, n), np.asarray(knots, dtype=float))


def sampled_overshoot(plan) -> float:
    """Largest distance past a face (per axis) over densely sampled positions of a to-rest plan."""
    p = plan.sample(sample_times(plan, plan.time_to_rest))[0]
    return float(max(np.max(LO - p), np.max(p - HI), 0.0))


def sampled_rate(plan, T: float, lim: VehicleLimits = LIM) -> float:
    _, _, a, j = plan.sample(sample_times(plan, T))
    f = a + np.array([0.0, 0.0, lim.g])
    return float(np.max(np.linalg.norm(np.cross(f, j), axis=1) / np.sum(f * f, axis=1)))


# --------------------------------------------------------------------------- the stop after t_hat


@pytest.fixture(scope="module")
def review():
    rng = np.random.default_rng(SEED)
    rows = []
    for _ in range(N):
        case = throw_case(rng)
        plan = plan_interception(*case, LIM, VOL)
        if plan.ok:
            rows.append((case, plan, stop_after_interception(plan, LIM, VOL)))
    return rows


def test_review_the_checker_flags_exactly_the_stops_that_leave(review):
    flagged = [r for r in review if not r[2].inside]
    worst = max((c.overshoot_m for _, _, c in flagged), default=0.0)
    print(f"\nreview: {N} cases, {len(review)} accepted by plan_interception, {len(flagged)} whose rate-limited "
          f"stop after t_hat leaves the {VOL.lo}..{VOL.hi} volume, max overshoot {worst:.3f} m; peak stop rate "
          f"{max(c.max_body_rate for _, _, c in review):.3f} rad/s (limit {LIM.omega_max})")
    assert len(review) > 400 and flagged  # the finding reproduces on this seed
    for case, plan, chk in review:
        assert isinstance(chk, StopCheck) and chk.stop_plan is not None and chk.stop_plan.ok, chk.reason
        # the stop is the controller's: from the plan's state at t_hat to its quickest stop, clipped in
        p, v, a, _ = plan.sample(plan.t_hat)
        assert np.array_equal(chk.stop_plan.axes[0].sample(0.0)[:3], (p[0], v[0], a[0]))
        assert np.array_equal(chk.stop_point_m, np.clip(stopping_point(p, v, a, LIM), LO, HI))
        assert chk.duration_s == chk.stop_plan.time_to_rest
        # rate-limited, and the reported peak bounds every sample
        assert chk.max_body_rate <= LIM.omega_max
        assert sampled_rate(chk.stop_plan, chk.duration_s) <= chk.max_body_rate + 1e-9
        # the checker against dense sampling: flagged iff the sampled path leaves, same depth
        out = sampled_overshoot(chk.stop_plan)
        if chk.inside:
            assert chk.overshoot_m == 0.0 and out == 0.0, (case, out)
        else:
            assert chk.overshoot_m > 0.0 and abs(out - chk.overshoot_m) <= 1e-5, (case, out, chk)
            assert "leaves the volume by" in chk.reason


def test_the_compiled_stop_verdict_is_the_python_check_bit_for_bit(review):
    """stop_verdict (one kernel: the state at t_hat, the quickest stop, plan_to_rest's jerk loop, the
    extremal points) gives every field of stop_after_interception exactly, on the review's plans and
    on plans from a tighter volume (more stops leave it) and lower rate limits (more jerk reductions)."""
    tight = Volume((-1.6, -1.6, 0.9), (1.6, 1.6, 3.1))
    slow = dataclasses.replace(LIM, omega_max=3.0)
    rows = [(plan, LIM, VOL) for _, plan, _ in review]
    rng = np.random.default_rng(SEED + 1)
    for _ in range(400):
        case = throw_case(rng)
        for lim, vol in ((LIM, tight), (slow, VOL)):
            plan = plan_interception(*case, lim, VOL)
            if plan.ok:
                rows.append((plan, lim, vol))
    kinds = set()
    for plan, lim, vol in rows:
        want, got = stop_after_interception(plan, lim, vol), stop_verdict(plan, lim, vol)
        assert got.stop_plan is None
        assert dataclasses.replace(want, stop_plan=None) == got or (
            math.isnan(want.overshoot_m) and math.isnan(got.overshoot_m)
            and dataclasses.replace(want, stop_plan=None, overshoot_m=0.0) == dataclasses.replace(got, overshoot_m=0.0)), \
            (want, got)
        kinds.add("inside" if want.inside else "no stop" if math.isnan(want.overshoot_m) else "out")
        if want.stop_plan is not None and want.stop_plan.jerk_scale < 1.0:
            kinds.add("jerk lowered")
    assert {"inside", "out", "jerk lowered"} <= kinds, kinds  # a stop beyond the jerk loop is not seen


def test_review_the_stop_replanned_every_tick(review):
    """The controller replans the stop every tick (``_go_to``): with perfect tracking that flight is
    not the first stop plan (the split and jerk scale are chosen afresh), so the first plan's check
    and the flown stop can differ. Measured (printed) on the flagged plans and every 5th other one;
    asserted: the oracle's own bookkeeping, and the rate limit on every replan."""
    flagged = [r for r in review if not r[2].inside]
    some = flagged + [r for r in review if r[2].inside][::5]
    agree = first_only = flown_only = 0
    worst_flown_only = 0.0
    for case, plan, chk in some:
        sim = simulate_stop(plan, LIM, VOL)
        assert sim.stop_plan.axes == chk.stop_plan.axes and sim.max_body_rate <= LIM.omega_max
        assert sim.inside == (sim.overshoot_m == 0.0) and sim.duration_s > 0.0
        if sim.inside == chk.inside:
            agree += 1
        elif chk.inside:
            flown_only += 1
            worst_flown_only = max(worst_flown_only, sim.overshoot_m)
        else:
            first_only += 1
    print(f"\nreplanned every 5 ms ({len(some)} plans: the {len(flagged)} flagged, every 5th other): {agree} agree "
          f"with the first-plan check, {first_only} flagged but the flown stop stays in, {flown_only} passed but the "
          f"flown stop leaves (by up to {worst_flown_only:.3f} m)")
    assert agree >= 0.9 * len(some)


def test_plan_interception_with_stop_refuses_the_flagged_plans(review):
    for case, plan, chk in review[::3] + [r for r in review if not r[2].inside]:
        guarded = plan_interception_with_stop(*case, LIM, VOL)
        if chk.inside:
            assert guarded.ok and guarded == plan
        else:
            assert not guarded.ok and guarded.axes is None
            assert guarded.status in (PlanStatus.XY_LEAVES_VOLUME, PlanStatus.Z_LEAVES_VOLUME)
            assert (guarded.status is PlanStatus.Z_LEAVES_VOLUME) == (chk.axis == 2)
            assert f"stop after interception leaves the volume by {chk.overshoot_m:.3f} m" in guarded.reason
            assert guarded.reason.split(":")[0] == guarded.status.value  # timing groups reasons by this
    # not-ok plans and no volume pass through unchanged
    p0, v0, a0 = HOVER, np.zeros(3), np.zeros(3)
    far = plan_interception_with_stop(p0, v0, a0, HOVER + [2.9, 0.0, 0.0], 0.2, LIM, VOL)
    assert not far.ok and far.status is PlanStatus.XY_UNREACHABLE
    case = next(r[0] for r in review if not r[2].inside)
    assert plan_interception_with_stop(*case, LIM, None).ok


def test_stop_check_of_an_arrival_or_a_plan_without_axes():
    arr = plan_arrival(HOVER, np.zeros(3), np.zeros(3), HOVER + [0.5, 0.2, 0.1], 1.0, LEAD, LIM, VOL)
    chk = stop_after_interception(arr, LIM, VOL)
    assert chk.inside and chk.duration_s == 0.0 and np.allclose(chk.stop_point_m, arr.target, atol=1e-9)
    bad = plan_interception(HOVER, np.zeros(3), np.zeros(3), HOVER + [2.9, 0.0, 0.0], 0.2, LIM, VOL)
    with pytest.raises(ValueError, match="axes"):
        stop_after_interception(bad, LIM, VOL)
    with pytest.raises(ValueError):
        stop_after_interception(plan_to_rest(HOVER, np.zeros(3), np.zeros(3), HOVER, LIM), LIM, VOL)


vec = st.tuples(*(st.floats(-1.0, 1.0) for _ in range(3)))


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(dp0=vec, v0=vec, a0=vec, dt=vec, t_hat=st.floats(0.3, 1.4))
def test_a_stop_said_inside_stays_inside(dp0, v0, a0, dt, t_hat):
    p0 = HOVER + 0.6 * np.array(dp0)
    target = np.clip(p0 + np.array(dt) * np.array([2.8, 2.8, 1.4]), LO, HI)
    plan = plan_interception(p0, 1.5 * np.array(v0), 3.0 * np.array(a0), target, t_hat, LIM, VOL)
    if not plan.ok:
        return
    chk = stop_after_interception(plan, LIM, VOL)
    if not chk.inside:
        assert chk.overshoot_m > 0.0
        return
    p = chk.stop_plan.sample(sample_times(chk.stop_plan, chk.duration_s, 3001))[0]
    assert np.all(p >= LO - 1e-6) and np.all(p <= HI + 1e-6)


# --------------------------------------------------------------------------- arrival at rest


def arrival_case(rng: np.random.Generator):
    p0 = rng.uniform(LO + 0.3, HI - 0.3)
    moving = rng.uniform() < 0.6
    v0 = rng.normal(0.0, 0.8, 3) if moving else np.zeros(3)
    a0 = rng.normal(0.0, 1.5, 3) if moving else np.zeros(3)
    target = rng.uniform(LO + 0.1, HI - 0.1)
    return p0, v0, a0, target, float(rng.uniform(0.3, 2.0))


@pytest.fixture(scope="module")
def arrivals():
    rng = np.random.default_rng(15)
    rows = []
    for _ in range(300):
        case = arrival_case(rng)
        p0, v0, a0, target, t_hat = case
        rows.append((case, plan_arrival(p0, v0, a0, target, t_hat, LEAD, LIM, VOL),
                     plan_to_rest(p0, v0, a0, target, LIM, VOL)))
    return rows


def test_arrivals_end_at_rest_in_time_in_the_volume_within_the_rate_limit(arrivals):
    n_ok = n_late = n_refused = 0
    for (p0, v0, a0, target, t_hat), arr, rest in arrivals:
        if not rest.ok:
            n_refused += 1
            assert arr is None
            continue
        if rest.time_to_rest > t_hat - LEAD:
            n_late += 1
            assert arr is None
            late = plan_arrival(p0, v0, a0, target, t_hat, LEAD, LIM, VOL, explain=True)
            assert not late.ok and late.status in (PlanStatus.XY_UNREACHABLE, PlanStatus.Z_UNREACHABLE)
            assert "to t_hat" in late.reason
            continue
        n_ok += 1
        assert arr is not None and arr.ok and arr.t_hat == t_hat and arr.time_to_rest == rest.time_to_rest
        assert arr.axes == rest.axes and arr.bounds == rest.bounds and np.array_equal(arr.target, target)
        for t in (arr.time_to_rest, t_hat - LEAD, t_hat):
            p, v, a, _ = arr.sample(float(t))
            assert np.max(np.abs(p - target)) <= 1e-9 and np.max(np.abs(v)) <= 1e-9 and np.max(np.abs(a)) <= 1e-9
        assert all(LO[k] <= ax.extrema()[0] and ax.extrema()[1] <= HI[k] for k, ax in enumerate(arr.axes))
        p = arr.sample(sample_times(arr, arr.time_to_rest))[0]
        assert np.all(p >= LO - 1e-9) and np.all(p <= HI + 1e-9)
        assert sampled_rate(arr, arr.time_to_rest) <= LIM.omega_max + 1e-9
        assert arr.max_body_rate <= LIM.omega_max and arr.max_body_rate_tail == 0.0
    print(f"\narrivals: {n_ok} in time, {n_late} too late (None), {n_refused} refused by plan_to_rest")
    assert n_ok > 50 and n_late > 20


def test_arrival_is_flown_like_an_interception_plan():
    """What the controller reads: target, t_hat, bounds, max_body_rate, command, path; lead 0 arrives
    exactly at t_hat; negative or non-finite times are refused by name."""
    p0, v0, a0 = HOVER, np.array([0.3, -0.2, 0.1]), np.zeros(3)
    arr = plan_arrival(p0, v0, a0, HOVER + [1.0, 0.5, -0.3], 1.2, LEAD, LIM, VOL)
    assert arr is not None and arr.ok and not arr.flyable_over_rate and arr.bounds is not None
    thrust, rates = arr.command(0.01, np.eye(3).tolist())
    assert LIM.a_min <= thrust <= LIM.a_max and np.all(np.isfinite(rates))
    assert arr.path(20).shape == (20, 3)
    exact = plan_arrival(p0, v0, a0, HOVER + [1.0, 0.5, -0.3], arr.time_to_rest, 0.0, LIM, VOL)
    assert exact is not None and exact.time_to_rest == arr.time_to_rest
    assert plan_arrival(p0, v0, a0, HOVER + [1.0, 0.5, -0.3], arr.time_to_rest - 1e-6, 0.0, LIM, VOL) is None
    for bad in (-0.1, math.nan):
        with pytest.raises(ValueError, match="t_hat_dt"):
            plan_arrival(p0, v0, a0, HOVER, bad, LEAD, LIM, VOL)
        with pytest.raises(ValueError, match="lead_s"):
            plan_arrival(p0, v0, a0, HOVER, 1.0, bad, LIM, VOL)


def test_arrival_axis_durations_agree_with_ruckig(arrivals):
    ruckig = pytest.importorskip("ruckig")
    otg, inp, traj = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)
    inp.target_velocity, inp.target_acceleration = [0.0], [0.0]
    inp.max_velocity, inp.min_velocity = [1e4], [-1e4]
    checked = 0
    for (p0, v0, a0, target, _), arr, rest in arrivals:
        if not rest.ok:
            continue
        jerk = LIM.scaled_jerk(rest.jerk_scale).j_max if rest.jerk_scale != 1.0 else LIM.j_max
        for k in range(3):
            inp.current_position, inp.current_velocity, inp.current_acceleration = [p0[k]], [v0[k]], [a0[k]]
            inp.min_acceleration, inp.max_acceleration = [rest.bounds.lo[k]], [rest.bounds.hi[k]]
            inp.max_jerk, inp.target_position = [jerk[k]], [target[k]]
            assert otg.calculate(inp, traj) in (ruckig.Result.Working, ruckig.Result.Finished)
            T = rest.axes[k].duration
            assert abs(T - traj.duration) <= 1e-9 + 1e-9 * traj.duration, (k, T, traj.duration)
            checked += 1
    assert checked > 300


# --------------------------------------------------------------------------- arrival along a direction


def test_arrival_along_reaches_the_point_at_t_hat_with_the_velocity():
    rng = np.random.default_rng(21)
    n_ok = 0
    for _ in range(150):
        p0, v0, a0, target, t_hat = arrival_case(rng)
        d = rng.normal(size=3)
        u = 0.3 * d / np.linalg.norm(d)
        plan = plan_arrival_along(p0, v0, a0, target, t_hat, LEAD, LIM, VOL, 0.3, d)
        if plan is None:
            why = plan_arrival_along(p0, v0, a0, target, t_hat, LEAD, LIM, VOL, 0.3, d, explain=True)
            assert not why.ok and why.reason
            continue
        n_ok += 1
        assert isinstance(plan, AlongPlan) and plan.ok and plan.t_hat == t_hat
        assert plan.time_to_rest <= t_hat - LEAD
        p, v, a, j = plan.sample(float(t_hat))
        assert np.max(np.abs(p - target)) <= 1e-9 and np.max(np.abs(v - u)) <= 1e-9
        assert np.max(np.abs(a)) <= 1e-9 and np.max(np.abs(j)) == 0.0
        p, v, a, j = plan.sample(float(plan.time_to_rest))  # constant velocity from the end of the maneuver
        assert np.max(np.abs(v - u)) <= 1e-9 and np.max(np.abs(p + u * (t_hat - plan.time_to_rest) - target)) <= 1e-9
        ps = plan.sample(sample_times(plan, t_hat))[0]
        assert np.all(ps >= LO - 1e-9) and np.all(ps <= HI + 1e-9)
        assert np.array_equal(plan.sample(0.0)[0], p0) and np.allclose(plan.sample(0.0)[1], v0, atol=1e-15)
        assert sampled_rate(plan, t_hat) <= LIM.omega_max + 1e-9
        chk = stop_after_interception(plan, LIM, VOL)  # the stop from the moving arrival is checkable too
        assert chk.stop_plan is not None
    assert n_ok > 25


def test_arrival_along_at_zero_speed_is_the_arrival():
    p0, v0, a0 = HOVER, np.array([0.3, -0.2, 0.1]), np.zeros(3)
    tgt = HOVER + [1.0, 0.5, -0.3]
    a = plan_arrival(p0, v0, a0, tgt, 1.2, LEAD, LIM, VOL)
    b = plan_arrival_along(p0, v0, a0, tgt, 1.2, LEAD, LIM, VOL, 0.0, (1.0, 0.0, 0.0))
    assert b.axes == a.axes and b.time_to_rest == a.time_to_rest
    with pytest.raises(ValueError, match="direction"):
        plan_arrival_along(p0, v0, a0, tgt, 1.2, LEAD, LIM, VOL, 0.3, (0.0, 0.0, 0.0))


def test_the_compiled_stop_check_reports_bad_input_instead_of_a_verdict():
    """A jerk bound that is no number (limits are validated before they get here) makes to_rest refuse
    an axis: the kernel returns its bad-input code (stop_verdict raises on it), not a verdict."""
    from gcs.planning import finish

    plan = plan_interception(HOVER, np.zeros(3), np.zeros(3), HOVER + [1.0, 0.5, 0.2], 0.7, LIM, VOL)
    assert plan.ok
    lim = LIM.as_array.copy()
    lim[5] = float("nan")
    arcs = np.array([ax.kernel_tuple for ax in plan.axes], dtype=float)
    out = finish._stop_kernel(arcs, float(plan.t_hat), lim, VOL.as_array, 12, 0.5)
    assert out[0] == finish._STOP_BAD and out[2] == 0
    assert finish._stop_kernel(arcs, float(plan.t_hat), LIM.as_array, VOL.as_array, 12, 0.5)[0] == finish._STOP_INSIDE
