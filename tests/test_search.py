"""The compiled interception search's pieces against independent references, and its best effort.

* The closed-form split edges (the reach inverted by a cube root) against bisection on the reach
  itself (the first compiled version's method, written again here).
* plan_with_bounds, the controller's best effort: through its aim at t_hat, the aim as close to the
  target as the (lowered) reach allows, and within the body-rate limit on [0, t_hat] (dense check).
* plan_nearest, the best effort over the splits: a valid plan through its aim, and measured against a
  dense grid of splits (it is a heuristic grid, not an exact search); on a state recorded in flight it
  aims centimetres off where the kept split aims 18 cm off.
* The scalar entry points call one compiled specialisation whatever the argument types.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import pytest

from gcs.planning import (AxisBounds, PlanStatus, VehicleLimits, Volume, axis_bounds, intercept, plan_interception,
                          plan_nearest, plan_with_bounds, reachable_interval, to_rest)
from gcs.planning import axis, search
from gcs.jit import JIT_ENABLED
from gcs.planning.family import reach, upper_bound_to_reach

LIM = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(60.0, 80.0, 50.0), omega_max=8.0, g=9.81)
TILTED = VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, g=9.81,
                       tilt_max=math.radians(50))


def bisect(ok, lo: float, hi: float, want_low: bool, steps: int = 200) -> float:
    """The edge of a monotone predicate on [lo, hi] (ok at hi if want_low, else ok at lo)."""
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if mid in (lo, hi):
            break
        if ok(mid) == want_low:
            hi = mid
        else:
            lo = mid
    return hi if want_low else lo


def random_axis(rng):
    return (float(rng.uniform(-2, 2)), float(rng.uniform(-3, 3)), float(rng.uniform(-8, 8)),
            float(rng.uniform(0.05, 1.5)), float(np.exp(rng.uniform(np.log(5.0), np.log(300.0)))))


def test_upper_bound_to_reach_inverts_the_reach():
    rng = np.random.default_rng(5)
    seen = set()
    for _ in range(3000):
        p, v, a, t, J = random_axis(rng)
        top = reach(p, v, a, t, -1e6, 1e6, J)[1]  # no bound reached within t
        q = float(top + rng.uniform(-1.2, 0.1) * (abs(top - p) + 1.0))
        lo = -float(rng.uniform(0.5, 20.0))
        B = upper_bound_to_reach(p, v, a, t, J, q)
        if B == math.inf:
            seen.add("none")
            assert q > top
        elif B == -math.inf or B <= 1e-6:
            seen.add("any")
            assert reach(p, v, a, t, lo, 1e-6, J)[1] >= q - 1e-12 * (1 + abs(q))
        else:
            seen.add("finite")
            # at B the reach is the target (forward residual, well conditioned even where the reach is
            # flat in B), and a bound a little lower falls short (where it is not flat)
            assert reach(p, v, a, t, min(lo, -B), B, J)[1] == pytest.approx(q, rel=1e-12, abs=1e-12)
            assert reach(p, v, a, t, min(lo, -B), 0.999999 * B, J)[1] <= q + 1e-12 * (1 + abs(q))
    assert seen == {"none", "any", "finite"}


@pytest.mark.parametrize("lim", [LIM, TILTED], ids=["no tilt cap", "tilt cap"])
def test_split_edges_agree_with_bisection_on_the_reach(lim):
    rng = np.random.default_rng(6)
    a_min, a_max, g, tan_tilt = lim.as_array[:4]
    Jx, Jy, Jz = lim.j_max
    lo_end, hi_end = search.cz_range(a_max, g)
    counts = dict(z=0, z_none=0, theta=0, theta_none=0)
    for _ in range(600):
        st = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-2, 2, 3), rng.uniform(-4, 4, 3)])
        tgt = st[:3] + rng.uniform(-2.0, 2.0, 3)
        t = float(rng.uniform(0.2, 1.4))

        def z_ok(cz):
            zl, zh, _ = search.z_bounds(cz, a_min, a_max, g, tan_tilt)
            q_lo, q_hi = reach(st[2], st[5], st[8], t, zl, zh, Jz)
            return q_lo <= tgt[2] <= q_hi

        ok, cz = search.cz_min_search(st[2], st[5], st[8], tgt[2], t, a_min, a_max, g, tan_tilt, Jz)
        assert ok == z_ok(hi_end)
        if not ok:
            counts["z_none"] += 1
            continue
        # reachable at the closed-form edge, and no reach lost against the bisection (which stops
        # within rounding of the reach, where the reach is flat in c_z both may stop a little apart)
        assert z_ok(cz)
        ref = lo_end if z_ok(lo_end) else bisect(z_ok, lo_end, hi_end, True)
        assert cz <= ref + 1e-12 and cz == pytest.approx(ref, abs=1e-6)
        counts["z"] += 1
        L = search.z_bounds(cz, a_min, a_max, g, tan_tilt)[2]

        def lat_ok(th, k, J):
            b = (math.cos(th) if k == 0 else math.sin(th)) * L
            q_lo, q_hi = reach(st[k], st[3 + k], st[6 + k], t, -b, b, J)
            return q_lo <= tgt[k] <= q_hi

        t_lo, t_hi = search.EDGE, math.pi / 2 - search.EDGE
        feas, th_a, th_b = search.theta_interval(st[0], st[3], st[6], tgt[0], st[1], st[4], st[7], tgt[1], t, L, Jx,
                                                 Jy)
        th_x = t_hi if lat_ok(t_hi, 0, Jx) else bisect(lambda th: not lat_ok(th, 0, Jx), t_lo, t_hi, True)
        th_y = t_lo if lat_ok(t_lo, 1, Jy) else bisect(lambda th: lat_ok(th, 1, Jy), t_lo, t_hi, True)
        ref_feas = lat_ok(t_lo, 0, Jx) and lat_ok(t_hi, 1, Jy) and th_y <= th_x
        assert feas == ref_feas or abs(th_x - th_y) < 1e-9  # an empty-or-not interval of rounding width
        if feas and ref_feas:
            counts["theta"] += 1
            assert lat_ok(th_a, 1, Jy) and lat_ok(th_b, 0, Jx)
            assert th_a <= th_y + 1e-12 and th_b >= th_x - 1e-12  # no reach lost
            assert th_a == pytest.approx(th_y, abs=1e-6) and th_b == pytest.approx(th_x, abs=1e-6)
        else:
            counts["theta_none"] += 1
    assert min(counts.values()) >= 20, counts  # every branch is exercised


def _rates_on(plan, t_end: float, g: float) -> float:
    """Largest |omega_xy| = |f x j| / |f|^2 on a dense grid of [0, t_end) plus every switch time in it
    (at t_end itself the jerk is already the next arc's, the first instant of the part not flown)."""
    t = np.linspace(0.0, t_end, 4001)[:-1]
    sw = np.concatenate([np.asarray(ax.switch_times) for ax in plan.axes])
    t = np.union1d(t, sw[sw < t_end])
    _, _, a, j = plan.sample(t)
    f = a + np.array([0.0, 0.0, g])
    return float((np.linalg.norm(np.cross(f, j), axis=1) / np.linalg.norm(f, axis=1) ** 2).max())


def _best_effort_problem(rng: np.random.Generator, lim: VehicleLimits) -> tuple:
    """A seeded best-effort case: (p0, v0, a0, target, t_hat, split bounds), often out of reach."""
    p0 = np.array([0.0, 0.0, 1.5]) + rng.uniform(-1, 1, 3)
    v0, a0 = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
    target = p0 + rng.uniform(-2.5, 2.5, 3)
    t_hat = float(rng.uniform(0.2, 1.2))
    bounds = axis_bounds(float(rng.uniform(0.1, 0.95)), float(rng.uniform(0.6, 0.95)), lim)
    return p0, v0, a0, target, t_hat, bounds


@pytest.mark.parametrize("omega_max", [8.0, 2.0], ids=["limit 8", "limit 2"])
def test_best_effort_goes_through_the_nearest_point_within_the_rate_limit(omega_max):
    lim = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(120.0, 120.0, 120.0), omega_max=omega_max, g=9.81)
    rng = np.random.default_rng(7)
    moved = over_at_full_jerk = 0
    for _ in range(150):
        p0, v0, a0, target, t_hat, bounds = _best_effort_problem(rng, lim)
        plan, shift = plan_with_bounds(p0, v0, a0, target, t_hat, bounds, lim)
        assert plan.ok, plan.reason
        aim = np.array(plan.target)
        assert np.max(np.abs(plan.sample(t_hat)[0] - aim)) <= 1e-9
        assert shift == pytest.approx(float(np.linalg.norm(aim - target)), abs=1e-12)
        assert plan.max_body_rate <= omega_max
        assert _rates_on(plan, t_hat, lim.g) <= omega_max + 1e-9
        for k in range(3):
            # the aim is the target clamped into the reach at this axis's (possibly lowered) jerk
            J = lim.j_max[k] * plan.jerk_scales[k]
            q_lo, q_hi = reachable_interval(p0[k], v0[k], a0[k], t_hat, bounds.lo[k], bounds.hi[k], J)
            assert aim[k] == pytest.approx(min(max(target[k], q_lo), q_hi), abs=1e-9)
        full = plan_with_bounds(p0, v0, a0, target, t_hat, bounds, VehicleLimits(2.0, 20.0, lim.j_max, 1e3))[0]
        if full.max_body_rate > omega_max:
            over_at_full_jerk += 1
            assert min(plan.jerk_scales) < 1.0  # the limit was met by lowering the jerk, not by luck
        moved += shift > 1e-9
    assert over_at_full_jerk >= 20 and moved >= 20  # both mechanisms are exercised


def test_best_effort_reports_a_target_in_reach_unmoved():
    z = np.zeros(3)
    p0 = np.array([0.0, 0.0, 1.5])
    bounds = axis_bounds(0.7, 0.8, LIM)
    plan, shift = plan_with_bounds(p0, z, z, p0 + [0.2, 0.1, 0.05], 0.8, bounds, LIM)
    assert plan.ok and shift == 0.0 and plan.target == tuple(p0 + [0.2, 0.1, 0.05])
    with pytest.raises(ValueError, match="bounds"):
        plan_with_bounds(p0, z, z, p0, 0.8, AxisBounds((1.0, -1.0, -1.0), (1.0, 1.0, 1.0)), LIM)
    assert plan_with_bounds(p0, z, z, p0 + [9.0, 0.0, 0.0], 0.8, bounds, LIM)[0].status is PlanStatus.OK


def _in_box(plan, t_end: float, vol: Volume) -> bool:
    q = np.array([plan.sample(t)[0] for t in np.linspace(0.0, t_end, 200)])
    return bool(np.all(q >= np.array(vol.lo) - 1e-9) and np.all(q <= np.array(vol.hi) + 1e-9))


@pytest.mark.skipif(not JIT_ENABLED, reason="48,000 grid plans: compiled only (the recorded state's test runs "
                                           "interpreted too)")
def test_nearest_split_is_a_valid_plan_and_near_the_best_of_a_dense_grid():
    """Every plan is within the rate limit and the volume and goes through its aim at t_hat; against
    600 splits (20 c_z x 30 c_x) by plan_with_bounds it finds a plan where the grid does in at least
    90 % of the cases and aims within 1 cm of the grid's best in at least 75 % (measured on these cases:
    53 of 56 and 82 %, and nearer than the grid in 21 of the 56)."""
    lim = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(120.0, 120.0, 120.0), omega_max=8.0, g=9.81)
    vol = Volume((-3.0, -3.0, 0.3), (3.0, 3.0, 4.0))
    rng = np.random.default_rng(11)
    grid_found = found = near = nearer = 0
    for _ in range(80):
        p0 = np.array([0.0, 0.0, 1.5]) + rng.uniform(-1, 1, 3)
        v0, a0 = rng.uniform(-2, 2, 3), rng.uniform(-2, 2, 3)
        target = p0 + rng.uniform(-2.5, 2.5, 3)
        t_hat = float(rng.uniform(0.2, 1.2))
        plan, shift = plan_nearest(p0, v0, a0, target, t_hat, lim, vol)
        if plan.ok:
            aim = np.array(plan.target)
            assert np.max(np.abs(plan.sample(t_hat)[0] - aim)) <= 1e-9
            assert shift == pytest.approx(float(np.linalg.norm(aim - target)), abs=1e-12)
            assert plan.max_body_rate <= lim.omega_max
            assert _rates_on(plan, t_hat, lim.g) <= lim.omega_max + 1e-9
            assert _in_box(plan, plan.time_to_rest, vol)
            b = axis_bounds(plan.c_x, plan.c_z, lim)  # the split it names is the one it flies
            assert np.allclose(b.lo, plan.bounds.lo, atol=1e-9) and np.allclose(b.hi, plan.bounds.hi, atol=1e-9)
        else:
            assert shift == math.inf
        grid = math.inf
        for cz in np.linspace(0.5, 0.999, 20):
            for cx in np.linspace(0.001, 0.999, 30):
                q, s = plan_with_bounds(p0, v0, a0, target, t_hat, axis_bounds(cx, cz, lim), lim, vol)
                if q.ok:
                    grid = min(grid, s)
        if grid < math.inf:
            grid_found += 1
            found += plan.ok
            near += shift <= grid + 0.01
            nearer += shift < grid - 1e-9
    assert grid_found >= 40
    assert found >= 0.9 * grid_found and near >= 0.75 * grid_found and nearer >= 5


def test_nearest_split_on_a_state_recorded_in_flight():
    """sim_hard seed 143, 0.365 s before t_hat (eighth session's code): the vehicle a little too fast
    for the target, every split of the search refused it, and the kept split's best effort, holding the
    rate, aimed 18 cm off (then t_hat was chosen again and the ball missed by 11 cm). Another split
    reaches within about 2 cm, within the rate limit."""
    lim = VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, g=9.81,
                        tilt_max=1.0471975511965976, cz_margin=0.1)
    vol = Volume((-2.95, -2.95, 0.35), (2.95, 2.95, 3.95))
    p0 = [0.018808844270950666, 0.3745726155743349, 1.4422252800283697]
    v0 = [-0.11245501322923024, 2.8207880675888357, -0.05325264068076838]
    a0 = [-0.32185187992609876, 10.064490142812344, 0.8596640500986652]
    target = [0.024136947959207136, 1.5670569111640384, 1.456046773627388]
    dt = 0.365
    kept = AxisBounds((-1.0095989378309942, -14.461638186691113, -1.4402475333688987),
                      (1.0095989378309942, 14.461638186691113, 0.8596640500986652))
    assert not plan_interception(p0, v0, a0, target, dt, lim, vol).ok
    k_plan, k_shift = plan_with_bounds(p0, v0, a0, target, dt, kept, lim, vol)
    assert k_plan.ok and k_shift > 0.15
    plan, shift = plan_nearest(p0, v0, a0, target, dt, lim, vol)
    assert plan.ok and shift < 0.03 and plan.max_body_rate <= lim.omega_max
    # no split gives y more than the tilt cap's lateral budget, 0.9 g tan(tilt_max): y's reach at that
    # bound ends short of the target by a lower bound on any split's shift
    b = 0.9 * lim.g * math.tan(lim.tilt_max)
    y_lo = reachable_interval(p0[1], v0[1], a0[1], dt, -b, b, lim.j_max[1])[0]
    assert y_lo > target[1] and shift >= y_lo - target[1] and shift < y_lo - target[1] + 0.01


@pytest.mark.skipif(not JIT_ENABLED, reason="specialisations exist only with the compiler on")
def test_scalar_calls_use_one_compiled_specialisation_whatever_the_argument_types():
    for args in [(0, 1, 0, 2, -4, 6, 50), (np.float64(0.5), 1.0, np.float32(0.25), 2, -4.0, 6, 50.0),
                 (True, 0, 0, 1, -1, 1, 1)]:
        m = to_rest(*args)
        ref = to_rest(*(float(x) for x in args))
        assert m == ref and type(m.q0) is float
        assert intercept(*args[:4], 0.3, *args[4:]) == intercept(*(float(x) for x in args[:4]), 0.3,
                                                                  *(float(x) for x in args[4:]))
    assert axis._to_rest_kernel.signatures == [(numba.float64,) * 7]
    assert len(axis._intercept_kernel.signatures) == 1


def test_best_effort_at_full_jerk_aims_nearest_and_says_when_it_is_over_the_rate_limit():
    """hold_rate=False (the nearest aim the split reaches at all, whatever the rate): full jerk bounds, the aim the target clamped into that reach, never farther than the aim
    within the limit; OK within the limit, else the body-rate status with axes (flyable over the rate)."""
    lim = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(120.0, 120.0, 120.0), omega_max=8.0, g=9.81)
    rng = np.random.default_rng(11)
    over = 0
    for _ in range(150):
        p0, v0, a0, target, t_hat, bounds = _best_effort_problem(rng, lim)
        held, held_shift = plan_with_bounds(p0, v0, a0, target, t_hat, bounds, lim)
        free, free_shift = plan_with_bounds(p0, v0, a0, target, t_hat, bounds, lim, hold_rate=False)
        assert free.jerk_scales == (1.0, 1.0, 1.0)
        assert free_shift <= held_shift + 1e-12
        aim = np.array(free.target)
        for k in range(3):
            q_lo, q_hi = reachable_interval(p0[k], v0[k], a0[k], t_hat, bounds.lo[k], bounds.hi[k], lim.j_max[k])
            assert aim[k] == pytest.approx(min(max(target[k], q_lo), q_hi), abs=1e-9)
        if free.max_body_rate <= lim.omega_max:
            assert free.ok and held.ok and held_shift == free_shift
        else:
            over += 1
            assert free.flyable_over_rate and not free.ok
    assert over >= 20


def _brute_force_within_rate(p0, v0, a0, tgt, t_hat, lim: VehicleLimits) -> bool:
    """An independent reference for the rate-limited search: a plain grid over the split (c_z, theta)
    and the three axes' jerk scales, each axis planned alone (``intercept``) and the body rate of the
    three together checked exactly (``max_body_rate``)."""
    from gcs.planning.spatial import max_body_rate

    A = lim.as_array
    scales = (1.0, 0.7, 0.5, 0.35)
    for cz in np.linspace(lim.g / lim.a_max + 1e-6, 1.0 - 1e-6, 12):
        zl, zh, L = search.z_bounds(float(cz), A[0], A[1], A[2], A[3])
        for sz in scales:
            az = intercept(p0[2], v0[2], a0[2], tgt[2], t_hat, zl, zh, lim.j_max[2] * sz)
            if az is None:
                continue
            for th in np.linspace(1e-6, math.pi / 2 - 1e-6, 12):
                bx, by = math.cos(th) * L, math.sin(th) * L
                for sx in scales:
                    ax = intercept(p0[0], v0[0], a0[0], tgt[0], t_hat, -bx, bx, lim.j_max[0] * sx)
                    if ax is None:
                        continue
                    for sy in scales:
                        ay = intercept(p0[1], v0[1], a0[1], tgt[1], t_hat, -by, by, lim.j_max[1] * sy)
                        if ay is not None and max_body_rate((ax, ay, az), lim.g, t_hat) <= lim.omega_max:
                            return True
    return False


def _hover_problem(rng):
    """A seeded interception problem from near a hover (the first look at a throw): p0, v0, a0, target, t_hat."""
    p0 = np.array([0.0, 0.0, 1.5]) + rng.normal(0, 0.05, 3)
    v0, a0 = rng.normal(0, 0.3, 3), rng.normal(0, 0.3, 3)
    tgt = np.array([rng.uniform(-2.5, 2.5), rng.uniform(-2.5, 2.5), rng.uniform(0.6, 2.8)])
    return p0, v0, a0, tgt, float(rng.uniform(0.3, 1.0))


def test_the_search_finds_a_plan_within_the_rate_limit_wherever_a_brute_force_grid_does():
    """Seeded problems from a hover (the first look at a throw): of the problems that the search solves
    or the brute-force grid solves within the rate limit, the search solves at least 99 % (the
    blamed jerk reductions alone solved 97.2 % of these: they lower the axes carrying the peak's
    ``|f x j|``, while the peak also moves with ``|f|``, which the z jerk sets), and every plan it
    returns holds the limit, checked again from its axes."""
    from gcs.config import default_config
    from gcs.planning.spatial import max_body_rate

    lim = VehicleLimits.from_config(default_config().vehicle)
    rng = np.random.default_rng(7)
    solved = missed = refused = 0
    for _ in range(1200):
        p0, v0, a0, tgt, t_hat = _hover_problem(rng)
        plan = plan_interception(p0, v0, a0, tgt, t_hat, lim)
        if plan.ok:
            solved += 1
            assert plan.max_body_rate <= lim.omega_max + 1e-9
            assert max_body_rate(plan.axes, lim.g, t_hat) <= lim.omega_max + 1e-9
            assert np.allclose(plan.sample(t_hat)[0], tgt, atol=1e-6)
        elif plan.status is PlanStatus.BODY_RATES:
            refused += 1
            missed += _brute_force_within_rate(p0, v0, a0, tgt, t_hat, lim)
    assert refused > 0 and solved > 400
    assert solved >= 0.99 * (solved + missed), f"{missed} problems solvable within the rate limit refused"


def test_a_jerk_hint_is_validated_and_a_replan_at_the_hint_finds_the_same_kind_of_plan():
    from gcs.config import default_config

    lim = VehicleLimits.from_config(default_config().vehicle)
    rng = np.random.default_rng(11)
    checked = 0
    for _ in range(3000):
        p0, v0, a0, tgt, t_hat = _hover_problem(rng)
        plan = plan_interception(p0, v0, a0, tgt, t_hat, lim)
        if not (plan.ok and plan.n_candidates > search.TRIAL_EVALS_MAX // 4 and plan.jerk_scale < 1.0):
            continue
        # the same problem a tick later along its own plan: the hint (its jerk scales) is found at once
        dt = 0.005
        p, v, a, _ = plan.sample(dt)
        again = plan_interception(p, v, a, tgt, t_hat - dt, lim, jerk_hint=plan.jerk_scales)
        blind = plan_interception(p, v, a, tgt, t_hat - dt, lim)
        assert again.ok and again.max_body_rate <= lim.omega_max + 1e-9
        if not blind.ok or blind.n_candidates > again.n_candidates:
            assert again.jerk_scales == pytest.approx(plan.jerk_scales)  # found at the hint, before phase 4
        checked += 1
        if checked >= 5:
            break
    assert checked >= 3
    for bad in ((0.0, 1.0, 1.0), (1.0, 1.2, 1.0), (1.0, float("nan"), 1.0), (1.0, 1.0)):
        with pytest.raises(ValueError, match="jerk_hint"):
            plan_interception([0, 0, 1.5], [0, 0, 0], [0, 0, 0], [1, 1, 2], 0.6, lim, jerk_hint=bad)
