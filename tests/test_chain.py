"""The chained planner (gcs.planning.chain): a chain of one is the single-ball plan, the search
against brute force over its free parameters, the per-axis family against a brute force over the
intermediate state, and the limits along random chains (hypothesis)."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from gcs.planning import PlanStatus, VehicleLimits, Volume, intercept
from gcs.planning.chain import (MARGIN_STEP, MAX_STOP_CHECKS, WARM_STEP, ChainScore, ChainScorer, Interception,
                                SearchWork, plan_chain, plan_chain_steps, plan_chain_with_frames,
                                score_chain_with_frames)
from gcs.planning.finish import plan_interception_with_stop

LIM = VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, g=9.81,
                    tilt_max=math.radians(60))
VOL = Volume((-2.95, -2.95, 0.35), (2.95, 2.95, 3.95))
HOVER = np.array([0.0, 0.0, 1.5])
Z = np.zeros(3)


def random_chain(rng, count, t_first=(0.4, 0.8), gap=(0.3, 1.0), spread=0.8):
    """(p0, v0, interceptions): ``count`` points near the hover point, ``gap`` s apart."""
    p0 = HOVER + rng.uniform(-0.3, 0.3, 3)
    v0 = rng.uniform(-1.0, 1.0, 3) * (rng.uniform() < 0.5)
    t = rng.uniform(*t_first)
    items = []
    for i in range(count):
        target = HOVER + np.array([rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-0.3, 0.4)])
        items.append(Interception(tuple(target), t, f"b{i + 1}"))
        t += rng.uniform(*gap)
    return p0, v0, items


def flyable_alone(p0, v0, items):
    """Each interception flyable by itself (the first from (p0, v0), the others from rest at hover)."""
    return all(plan_interception_with_stop(p0 if i == 0 else HOVER, v0 if i == 0 else Z, Z, it.target_m, it.t_s,
                                           LIM, VOL).ok for i, it in enumerate(items))


def heading(items):
    return (np.array(items[1].target_m) - np.array(items[0].target_m)) / (items[1].t_s - items[0].t_s)


# --------------------------------------------------------------------------- a chain of one


@pytest.mark.parametrize("seed", range(3))
def test_a_chain_of_one_is_plan_interception_with_stop(seed):
    rng = np.random.default_rng(seed)
    statuses = set()
    for _ in range(20):
        p0, v0, items = random_chain(rng, 1, t_first=(0.2, 1.0), spread=1.5)
        single = plan_interception_with_stop(p0, v0, Z, items[0].target_m, items[0].t_s, LIM, VOL)
        chain = plan_chain(p0, v0, Z, items, LIM, VOL)
        statuses.add(single.status)
        assert chain.status is single.status
        if not single.ok:
            assert single.reason in chain.reason and chain.failed_leg == 0 and not chain.legs
            continue
        (leg,) = chain.legs
        assert leg.plan.axes == single.axes and leg.plan.time_to_rest == single.time_to_rest
        assert chain.time_to_rest_s == single.time_to_rest
        t = np.linspace(0.0, single.time_to_rest, 7)
        for a, b in zip(chain.sample(t), single.sample(t)):
            np.testing.assert_array_equal(a, b)
    assert PlanStatus.OK in statuses and len(statuses) > 1  # both kinds were seen


# --------------------------------------------------------------------------- the search against brute force


def test_the_gain_search_matches_a_brute_force_over_the_gain():
    """Pairs flyable ball by ball: the search's chain has the brute force's number of legs and margin
    (41 gains from 0 to 2), and its time to rest is within 10 % (1 % at the median)."""
    rng = np.random.default_rng(11)
    ratios, cases, flyable = [], 0, 0
    while cases < 14:
        p0, v0, items = random_chain(rng, 2)
        if not flyable_alone(p0, v0, items):
            continue
        cases += 1
        d = heading(items)
        found = plan_chain(p0, v0, Z, items, LIM, VOL, check_stop=False)
        brute = max((plan_chain_with_frames(p0, v0, Z, items, [b * d], LIM, VOL, check_stop=False)
                     for b in np.linspace(0.0, 2.0, 41)), key=lambda c: c.score)
        assert found.score.legs_ok == brute.score.legs_ok, (found.reason, brute.reason)
        assert found.score.margin_key >= brute.score.margin_key - MARGIN_STEP / 2
        if brute.ok:
            flyable += 1
            ratios.append(found.time_to_rest_s / brute.time_to_rest_s)
    assert flyable >= 7
    assert max(ratios) <= 1.10 and np.median(ratios) <= 1.01, ratios


def test_the_shared_gain_against_a_brute_force_over_each_axis_frame_velocity():
    """The frame velocity along the next leg's mean velocity, against a grid over each axis's own
    frame gain (5^3): never fewer legs or less margin, time to rest within 10 %."""
    rng = np.random.default_rng(5)
    cases = 0
    grid = np.linspace(0.0, 1.6, 5)
    while cases < 6:
        p0, v0, items = random_chain(rng, 2)
        if not flyable_alone(p0, v0, items):
            continue
        cases += 1
        d = heading(items)
        found = plan_chain(p0, v0, Z, items, LIM, VOL, check_stop=False)
        brute = max((plan_chain_with_frames(p0, v0, Z, items, [np.array([gx, gy, gz]) * d], LIM, VOL,
                                            check_stop=False)
                     for gx in grid for gy in grid for gz in grid), key=lambda c: c.score)
        assert found.score.legs_ok >= brute.score.legs_ok
        if brute.ok:
            assert found.score.margin_key >= brute.score.margin_key - MARGIN_STEP / 2
            assert found.time_to_rest_s <= 1.10 * brute.time_to_rest_s, (found.reason, brute.reason)


ruckig = pytest.importorskip("ruckig")


class ExactTime:
    """Ruckig as the oracle of one axis: can (q1, v1, a1) be reached from (q0, v0, a0) in exactly t [s]?"""

    def __init__(self):
        self.otg, self.inp, self.traj = ruckig.Ruckig(1), ruckig.InputParameter(1), ruckig.Trajectory(1)

    def __call__(self, s0, s1, t, lo, hi, J):
        inp = self.inp
        inp.current_position, inp.current_velocity, inp.current_acceleration = [s0[0]], [s0[1]], [s0[2]]
        inp.target_position, inp.target_velocity = [s1[0]], [s1[1]]
        inp.target_acceleration = [min(max(s1[2], lo), hi)]
        inp.max_velocity, inp.max_acceleration, inp.min_acceleration, inp.max_jerk = [1e4], [hi], [lo], [J]
        inp.minimum_duration = t
        res = self.otg.calculate(inp, self.traj)
        return res in (ruckig.Result.Working, ruckig.Result.Finished) and abs(self.traj.duration - t) < 1e-7


def test_one_axis_the_frame_family_is_as_good_as_a_grid_over_the_intermediate_state():
    """One axis at fixed bounds: the best over frame velocities u of the second leg's time to rest,
    against the best over a grid of intermediate (v1, a1) that Ruckig can reach at exactly t1. The
    family finds a chain whenever the grid does and is at most 2 % slower (measured: within about
    1 % either way; the grid is coarse, so the family is often the faster)."""
    rng = np.random.default_rng(0)
    exact = ExactTime()
    both = 0
    for _ in range(30):
        lo, hi, J = -rng.uniform(3, 8), rng.uniform(3, 8), rng.uniform(30, 80)
        s0 = (0.0, rng.uniform(-1, 1), 0.0)
        t1, dT = rng.uniform(0.4, 0.8), rng.uniform(0.3, 1.0)
        q1 = rng.uniform(-0.8, 0.8)
        q2 = q1 + rng.uniform(-1.2, 1.2)
        family = np.inf
        for u in np.linspace(-3.0, 3.0, 61):
            m = intercept(s0[0], s0[1] - u, s0[2], q1 - u * t1, t1, lo, hi, J)
            if m is None:
                continue
            q, v, a, _ = m.sample(t1)
            m2 = intercept(q + u * t1, v + u, a, q2, dT, lo, hi, J)
            if m2 is not None:
                family = min(family, m2.duration)
        grid = np.inf
        for v1 in np.linspace(-4.0, 4.0, 81):
            for a1 in np.linspace(lo, hi, 21):
                m2 = intercept(q1, v1, a1, q2, dT, lo, hi, J)
                if m2 is not None and m2.duration < grid and exact(s0, (q1, v1, a1), t1, lo, hi, J):
                    grid = m2.duration
        if math.isfinite(grid):
            both += 1
            assert family <= grid + 0.02 * (t1 + grid), (family, grid)
    assert both >= 12


def test_the_state_a_leg_hands_on_is_reached_by_a_maneuver_within_the_bounds():
    """One axis: the leg in the frame moving at u, seen in the arena frame, is a jerk-bounded maneuver
    within the acceleration bounds through q1 at t1 (so its state at t1 is reachable: this is the
    construction's proof, checked). Ruckig is no oracle here: the leg is often time-optimal to the
    state it reaches, which then lies on the edge of what is reachable at t1, and there Ruckig's
    tolerances can call it unreachable (seen: 0.69 s for a state this maneuver reaches in 0.43 s)."""
    rng = np.random.default_rng(3)
    checked = 0
    for _ in range(20):
        lo, hi, J = -rng.uniform(3, 8), rng.uniform(3, 8), rng.uniform(30, 80)
        v0 = rng.uniform(-1, 1)
        t1, q1 = rng.uniform(0.4, 0.8), rng.uniform(-0.5, 0.5)
        for u in (-1.0, 0.0, 0.7, 1.5):
            m = intercept(0.0, v0 - u, 0.0, q1 - u * t1, t1, lo, hi, J)
            if m is None:
                continue
            t = np.linspace(0.0, t1, 2001)
            q, v, a, j = m.sample(t)
            assert abs(q[-1] + u * t1 - q1) < 1e-9 and abs(v[0] + u - v0) < 1e-12
            assert a.min() >= lo - 1e-9 and a.max() <= hi + 1e-9 and np.abs(j).max() <= J + 1e-9
            # the arena-frame position is the integral of its velocity: q + u t, v + u
            np.testing.assert_allclose(np.diff(q + u * t), 0.5 * (v[1:] + v[:-1] + 2 * u) * np.diff(t), atol=1e-9)
            checked += 1
    assert checked >= 50


# --------------------------------------------------------------------------- the limits along the chain


def _check_limits(chain, lim, vol):
    """Through every target at its time; state continuous across the legs; thrust, tilt, jerk and
    body rates within the limits and positions inside the volume on the flown part (to the last
    interception), the junctions included (where a leg brings the acceleration back into its own
    split's bounds)."""
    for item in chain.interceptions:
        np.testing.assert_allclose(chain.sample(item.t_s)[0], item.target_m, atol=1e-7)
    for leg in chain.legs[:-1]:
        before = leg.plan.sample(leg.end_s - leg.start_s)
        after = chain.sample(np.array([leg.end_s]))
        for k in range(3):
            np.testing.assert_allclose(before[k], after[k][0], atol=1e-7)
    t_end = chain.interceptions[-1].t_s
    t = np.linspace(0.0, t_end, 4001)[:-1]  # at t_end itself the plan is on its tail (not flown, no rate limit)
    p, v, a, j = chain.sample(t)
    f = a + np.array([0.0, 0.0, lim.g])
    nf = np.linalg.norm(f, axis=1)
    assert nf.min() >= lim.a_min - 1e-7 and nf.max() <= lim.a_max + 1e-7
    tilt = np.arccos(np.clip(f[:, 2] / nf, -1.0, 1.0))
    assert tilt.max() <= lim.tilt_max + 1e-7
    assert np.all(np.abs(j) <= np.asarray(lim.j_max) + 1e-7)
    w = np.linalg.norm(np.cross(f, j), axis=1) / nf ** 2
    assert w.max() <= lim.omega_max + 1e-7
    assert np.all(p >= np.asarray(vol.lo) - 1e-7) and np.all(p <= np.asarray(vol.hi) + 1e-7)


@settings(max_examples=40, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), count=st.sampled_from([2, 2, 3]))
def test_random_chains_hold_every_limit(seed, count):
    p0, v0, items = random_chain(np.random.default_rng(seed), count)
    chain = plan_chain(p0, v0, Z, items, LIM, VOL)
    if not chain.ok:
        assert chain.failed_leg >= 0 and f"interception {chain.failed_leg + 1} of {count}" in chain.reason
        assert len(chain.legs) == chain.failed_leg
        return
    assert len(chain.legs) == count and chain.failed_leg == -1
    _check_limits(chain, LIM, VOL)
    assert chain.max_body_rate <= LIM.omega_max + 1e-9


def test_chains_are_found_for_most_pairs_flyable_ball_by_ball():
    """Not a timed target: pairs 0.3-1 s apart that the single-ball planner flies one by one are
    mostly flyable as one chain (measured 70 %: the rest cannot be, close in time and far apart)."""
    rng = np.random.default_rng(21)
    ok = n = 0
    while n < 30:
        p0, v0, items = random_chain(rng, 2)
        if flyable_alone(p0, v0, items):
            n += 1
            ok += plan_chain(p0, v0, Z, items, LIM, VOL).ok
    assert ok >= 15


# --------------------------------------------------------------------------- replanning, failures, input


def test_a_warm_replan_keeps_the_gain_within_a_step_and_scores_no_worse_from_the_same_state():
    rng = np.random.default_rng(8)
    done = 0
    while done < 5:
        p0, v0, items = random_chain(rng, 2)
        full = plan_chain(p0, v0, Z, items, LIM, VOL)
        if not full.ok:
            continue
        done += 1
        warm = plan_chain(p0, v0, Z, items, LIM, VOL, warm_gains=full.gains)
        assert warm.ok and warm.score >= full.score
        assert abs(warm.gains[0] - full.gains[0]) <= WARM_STEP + 1e-12
        assert warm.evaluations <= 3 < full.evaluations


@pytest.mark.parametrize("count", [1, 2, 3])
def test_a_chain_planned_step_by_step_is_the_chain_planned_at_once_one_step_per_evaluation(count):
    rng = np.random.default_rng(40 + count)
    for _ in range(12):
        p0, v0, items = random_chain(rng, count)
        at_once = plan_chain(p0, v0, Z, items, LIM, VOL)
        steps, n = plan_chain_steps(p0, v0, Z, items, LIM, VOL), 0
        while True:
            try:
                next(steps)
                n += 1
            except StopIteration as done:
                stepped = done.value
                break
        assert (stepped.status, stepped.reason, stepped.gains, stepped.score) == (
            at_once.status, at_once.reason, at_once.gains, at_once.score)
        # each evaluation is a step, and so is each stop checked (a chain of one: its one plan, stop included)
        stops = n - stepped.evaluations
        assert stops == 0 if count == 1 else 0 <= stops <= MAX_STOP_CHECKS
        assert stops >= 1 or count == 1 or not stepped.ok  # a chain that flies had its stop checked


def test_an_unreachable_second_ball_is_named_and_the_first_leg_kept():
    items = [Interception((0.3, 0.2, 1.7), 0.6, "a"), Interception((2.8, -2.8, 1.5), 0.8, "b")]
    chain = plan_chain(HOVER, Z, Z, items, LIM, VOL)
    assert not chain.ok and chain.failed_leg == 1 and len(chain.legs) == 1
    assert chain.status in (PlanStatus.XY_UNREACHABLE, PlanStatus.Z_UNREACHABLE)
    assert chain.reason.startswith("interception 2 of 2 (ball b) at 0.800 s")
    assert chain.score == ChainScore(1, chain.score.margin_key, -math.inf) and chain.score.margin_key < 0.0


def test_an_unreachable_first_ball_ends_the_search_at_once():
    items = [Interception((2.9, 2.9, 3.9), 0.2, "a"), Interception((0.0, 0.0, 1.6), 1.0, "b")]
    chain = plan_chain(HOVER, Z, Z, items, LIM, VOL)
    assert not chain.ok and chain.failed_leg == 0 and chain.evaluations == 1
    assert "interception 1 of 2 (ball a)" in chain.reason


def test_scores_order_legs_first_then_margin_then_time_to_rest():
    assert ChainScore(2, 0.0, -9.0) > ChainScore(1, 0.3, -1.0)
    assert ChainScore(2, 0.3, -2.0) > ChainScore(2, 0.28, -1.0)
    assert ChainScore(2, 0.3, -1.0) > ChainScore(2, 0.3, -2.0)


def test_sampling_arrays_and_scalars_agree_across_the_legs():
    items = [Interception((0.4, 0.3, 1.8), 0.6, "a"), Interception((-0.4, 0.5, 1.6), 1.4, "b")]
    chain = plan_chain(HOVER, Z, Z, items, LIM, VOL)
    assert chain.ok, chain.reason
    ts = np.array([0.0, 0.3, 0.6, 0.61, 1.0, 1.4, 2.5])
    arr = chain.sample(ts)
    for i, t in enumerate(ts):
        one = chain.sample(float(t))
        for k in range(4):
            np.testing.assert_allclose(arr[k][i], one[k], atol=1e-12)
    assert chain.leg_at(0.59) == 0 and chain.leg_at(0.6) == 1 and chain.leg_at(5.0) == 1
    assert chain.path(20).shape == (20, 3)
    thrust, rates = chain.command(0.1, np.eye(3))
    assert LIM.a_min <= thrust <= LIM.a_max and rates.shape == (3,)


def test_bad_input_is_refused_with_the_argument_named():
    a = Interception((0.0, 0.0, 1.5), 0.5)
    with pytest.raises(ValueError, match="increase strictly"):
        plan_chain(HOVER, Z, Z, [a, Interception((0.0, 0.0, 1.5), 0.5)], LIM, VOL)
    with pytest.raises(ValueError, match="at least one"):
        plan_chain(HOVER, Z, Z, [], LIM, VOL)
    with pytest.raises(ValueError, match="p0"):
        plan_chain([0.0, math.nan, 1.0], Z, Z, [a], LIM, VOL)
    for k, bad in ((0, math.nan), (2, math.nan), (0, math.inf), (1, -math.inf), (2, math.inf)):
        x = [0.1, 0.2, 0.3]
        x[k] = bad
        for name, args in (("p0", (x, Z, Z)), ("v0", (HOVER, x, Z)), ("a0", (HOVER, Z, x))):
            with pytest.raises(ValueError, match=f"{name} must be a finite 3-vector"):
                plan_chain(*args, [a], LIM, VOL)
    with pytest.raises(ValueError, match="a0 must be a finite 3-vector"):
        plan_chain(HOVER, Z, [0.0, 0.0], [a], LIM, VOL)
    with pytest.raises(ValueError, match="frames_mps must be a finite 3-vector"):
        plan_chain_with_frames(HOVER, Z, Z, [a, Interception((0.0, 0.0, 1.5), 0.9)], [[0.0, -math.inf, 0.0]],
                               LIM, VOL)
    with pytest.raises(ValueError, match="target_m"):
        Interception((0.0, math.inf, 1.0), 0.5)
    with pytest.raises(ValueError, match="t_s"):
        Interception((0.0, 0.0, 1.0), -0.1)
    with pytest.raises(ValueError, match="warm_gains"):
        plan_chain(HOVER, Z, Z, [a, Interception((0.0, 0.0, 1.5), 0.9)], LIM, VOL, warm_gains=(0.1, 0.2))


def test_the_junction_check_is_the_exact_maximum_of_the_sampled_violation():
    """Legs that start with an acceleration outside their split's bounds (the state another leg hands
    on): junction_violation against thrust and tilt sampled densely over the bring-back arcs."""
    from gcs.planning import plan_interception
    from gcs.planning.chain import junction_violation

    rng = np.random.default_rng(146)
    seen = 0
    tan = math.tan(LIM.tilt_max)
    for _ in range(600):
        tilt, heading, size = rng.uniform(0.8, 1.0) * LIM.tilt_max, rng.uniform(-np.pi, np.pi), rng.uniform(6.0, 14.0)
        a0 = size * np.array([math.sin(tilt) * math.cos(heading), math.sin(tilt) * math.sin(heading),
                              math.cos(tilt)]) - np.array([0.0, 0.0, LIM.g])  # near the edge of the thrust cone
        target = HOVER + rng.uniform(-0.8, 0.8, 3) * np.array([1.0, 1.0, 0.4])
        plan = plan_interception(HOVER, rng.uniform(-1, 1, 3), a0, target, rng.uniform(0.3, 0.9), LIM, None)
        if not plan.ok:
            continue
        exact = junction_violation(plan, LIM)
        out = [k for k in range(3) if not plan.bounds.lo[k] <= a0[k] <= plan.bounds.hi[k]]
        if not out:
            assert exact == 0.0
            continue
        t_back = max(plan.axes[k].switch_times[0] for k in out)
        t = np.linspace(0.0, t_back, 2001)
        f = plan.sample(t)[2] + np.array([0.0, 0.0, LIM.g])
        nf = np.linalg.norm(f, axis=1)
        sampled = np.max(np.maximum.reduce([LIM.a_min - nf, nf - LIM.a_max,
                                             np.hypot(f[:, 0], f[:, 1]) - tan * f[:, 2]]))
        assert exact >= sampled - 1e-9
        assert exact <= max(sampled, 0.0) + 1e-3
        seen += sampled > 0.0
    assert seen >= 3


def _chain_leg_by_leg(p0, v0, a0, items, frames, lim, vol):
    """The chain restated leg by leg from the public planners, as the planner read before its legs were
    one compiled call: (the legs that fly as (plan, frame velocity), the failing leg or -1)."""
    from gcs.planning import plan_interception, plan_with_bounds
    from gcs.planning.chain import JUNCTION_TOL, chain_margin, junction_violation

    p, v, a = (np.array(x, dtype=float) for x in (p0, v0, a0))
    ts = [it.t_s for it in items]
    dts = [ts[0]] + [b - a_ for a_, b in zip(ts, ts[1:])]
    legs, bounds = [], None
    for k, (it, dt) in enumerate(zip(items, dts)):
        target, last = np.array(it.target_m), k == len(items) - 1
        if chain_margin(p, v, a, target, dt, lim) < 0.0:
            return legs, k
        u = np.zeros(3) if last else np.asarray(frames[k], dtype=float)
        plan = plan_interception(p, v - u, a, target - u * dt, dt, lim, vol if last else None)
        if k > 0 and plan.ok and junction_violation(plan, lim) > JUNCTION_TOL:
            plan, shift = plan_with_bounds(p, v - u, a, target - u * dt, dt, bounds, lim, vol if last else None)
            if not (plan.ok and shift <= 1e-9):
                return legs, k
        if not plan.ok:
            return legs, k
        legs.append((plan, u))
        bounds = plan.bounds
        if not last:
            q, w, acc, _ = plan.sample(float(dt))
            p, v, a = q + u * dt, w + u, acc
    return legs, -1


@pytest.mark.parametrize("count", [2, 3])
def test_the_compiled_chain_is_the_chain_of_the_public_planners_leg_by_leg(count):
    """Every leg of a chain is one compiled call (chain._chain_kernel); restated leg by leg from
    plan_interception, plan_with_bounds, junction_violation and the plans' own sampling, the same legs
    to the last bit (arcs, bounds, rates), the same failing leg, over random states (moving, accelerating)
    and random frame velocities: bring-back junctions, fixed-split legs and every kind of failure."""
    rng = np.random.default_rng(40 + count)
    kinds = set()
    for _ in range(250):
        p0, v0, items = random_chain(rng, count, spread=1.2)
        a0 = rng.uniform(-6.0, 6.0, 3) * (rng.uniform() < 0.5)
        frames = [rng.uniform(-2.0, 2.0, 3) for _ in range(count - 1)]
        chain = plan_chain_with_frames(p0, v0, a0, items, frames, LIM, VOL, check_stop=False)
        legs, failed = _chain_leg_by_leg(p0, v0, a0, items, frames, LIM, VOL)
        assert chain.failed_leg in (failed, *range(len(legs)))  # or a later check: the volume of a leg
        assert len(chain.legs) == (len(legs) if chain.failed_leg == failed else chain.failed_leg)
        for leg, (plan, u) in zip(chain.legs, legs):
            assert [ax.kernel_tuple for ax in leg.plan.axes] == [ax.kernel_tuple for ax in plan.axes]
            assert (leg.plan.bounds, leg.plan.max_body_rate, leg.plan.status) == (plan.bounds, plan.max_body_rate,
                                                                                  plan.status)
            assert leg.frame_velocity_mps == tuple(u)
            kinds.add("fixed split" if "fixed split" in plan.reason else "planned")
        kinds.add("ok" if chain.ok else chain.status.name)
    assert {"ok", "planned", "XY_UNREACHABLE"} <= kinds and len(kinds) >= 4, kinds


@pytest.mark.parametrize("count", [1, 2, 3])
def test_the_scorer_of_many_chains_scores_each_as_its_plan_does(count):
    """ChainScorer (the chain choice's cheap chains: one state, many chains, no Interception each) gives
    every chain the score of plan_chain_with_frames without its stop, and of score_chain_with_frames, and
    adds the same search evaluations to its work: random states (moving, accelerating), random
    frames, with and without a volume, over every kind of outcome."""
    rng = np.random.default_rng(70 + count)
    outcomes, searched = set(), 0
    for i in range(150):
        p0, v0, items = random_chain(rng, count, spread=1.2)
        a0 = rng.uniform(-6.0, 6.0, 3) * (rng.uniform() < 0.5)
        vol = VOL if i % 3 else None
        frames = np.array([rng.uniform(-2.0, 2.0, 3) for _ in range(count - 1)]).reshape(count - 1, 3)
        work = SearchWork()
        got = ChainScorer(p0, v0, a0, LIM, vol, work=work).score([x.target_m for x in items], [x.t_s for x in items],
                                                                 frames)
        want = plan_chain_with_frames(p0, v0, a0, items, list(frames), LIM, vol, check_stop=False)
        ref_work = SearchWork()
        assert got == want.score == score_chain_with_frames(p0, v0, a0, items, list(frames), LIM, vol, work=ref_work)
        assert work.evaluations == ref_work.evaluations
        searched += work.evaluations
        outcomes.add("ok" if want.ok else want.status.name)
    assert searched > 150 and "ok" in outcomes and len(outcomes) >= (2 if count == 1 else 3), outcomes


@pytest.mark.parametrize("count", [2, 3])
def test_the_scorer_scores_a_row_of_chains_in_one_call_as_each_alone(count):
    """ChainScorer.score_many (a time sweep's row of cheap chains in one compiled call) gives each chain
    the score of its own ChainScorer.score and of plan_chain_with_frames without the stop, to the last
    bit, and each chain's own search evaluations, leaving the scorer's work alone: rows of 1-5 chains
    from one random state (moving, accelerating), random frames, with and without a volume."""
    rng = np.random.default_rng(90 + count)
    outcomes, rows, searched = set(), 0, 0
    for i in range(60):
        p0, v0, _ = random_chain(rng, count, spread=1.2)
        a0 = rng.uniform(-6.0, 6.0, 3) * (rng.uniform() < 0.5)
        vol = VOL if i % 3 else None
        chains = [random_chain(rng, count, spread=1.2)[2] for _ in range(rng.integers(1, 6))]
        frames = [np.array([rng.uniform(-2.0, 2.0, 3) for _ in range(count - 1)]) for _ in chains]
        work = SearchWork()
        row = ChainScorer(p0, v0, a0, LIM, vol, work=work).score_many(
            [[x.target_m for x in items] for items in chains], [[x.t_s for x in items] for items in chains], frames)
        assert work.evaluations == 0 and len(row) == len(chains)
        for (score, evaluations), items, fr in zip(row, chains, frames):
            alone = SearchWork()
            assert score == ChainScorer(p0, v0, a0, LIM, vol, work=alone).score(
                [x.target_m for x in items], [x.t_s for x in items], fr)
            want = plan_chain_with_frames(p0, v0, a0, items, list(fr), LIM, vol, check_stop=False)
            assert score == want.score and evaluations == alone.evaluations
            outcomes.add("ok" if want.ok else want.status.name)
            searched += evaluations
        rows += len(chains) > 1
    assert rows > 30 and searched > 100 and "ok" in outcomes and len(outcomes) >= 3, outcomes


def test_the_scorer_refuses_a_bad_row_with_what_is_wrong():
    scorer = ChainScorer(HOVER, Z, Z, LIM, VOL)
    good_t, good_ts, good_f = [[(0.2, 0.1, 1.6), (0.4, 0.0, 1.5)]], [[0.5, 0.9]], [[[0.1, 0.0, 0.0]]]
    assert len(scorer.score_many(good_t, good_ts, good_f)) == 1
    for ts in ([[0.9, 0.5]], [[0.5, 0.5]], [[-0.1, 0.5]], [[0.5, math.inf]]):
        with pytest.raises(ValueError, match="strictly increasing"):
            scorer.score_many(good_t, ts, good_f)
    for ts in ([0.5, 0.9], [[0.5]], []):
        with pytest.raises(ValueError, match="n >= 2"):
            scorer.score_many(good_t, ts, good_f)
    for t in ([[(0.2, math.nan, 1.6), (0.4, 0.0, 1.5)]], [[(0.2, 0.1, 1.6)]], good_t * 2):
        with pytest.raises(ValueError, match="targets_m"):
            scorer.score_many(t, good_ts, good_f)
    for fr in ([[[0.1, 0.0]]], [[[0.1, math.nan, 0.0]]], [[[0.0] * 3, [0.0] * 3]], []):
        with pytest.raises(ValueError, match="frames_mps"):
            scorer.score_many(good_t, good_ts, fr)


def test_the_scorer_refuses_bad_chains_with_what_is_wrong():
    scorer = ChainScorer(HOVER, Z, Z, LIM, VOL)
    good_t, good_f = [(0.2, 0.1, 1.6), (0.4, 0.0, 1.5)], [[0.1, 0.0, 0.0]]
    assert isinstance(scorer.score(good_t, [0.5, 0.9], good_f), ChainScore)
    with pytest.raises(ValueError, match="targets_m"):
        scorer.score([(0.2, math.nan, 1.6), (0.4, 0.0, 1.5)], [0.5, 0.9], good_f)
    with pytest.raises(ValueError, match="targets_m"):
        scorer.score([(0.2, 0.1, 1.6)], [0.5, 0.9], good_f)
    with pytest.raises(ValueError, match="targets_m"):
        scorer.score([], [], [])
    for ts in ([0.9, 0.5], [0.5, 0.5], [-0.1, 0.5], [0.5, math.inf]):
        with pytest.raises(ValueError, match="times_s"):
            scorer.score(good_t, ts, good_f)
    for fr in ([[0.1, 0.0]], [[0.1, math.nan, 0.0]], [[0.0] * 3, [0.0] * 3], []):
        with pytest.raises(ValueError, match="frame velocities"):
            scorer.score(good_t, [0.5, 0.9], fr)
    with pytest.raises(ValueError, match="p0 must be a finite 3-vector"):
        ChainScorer([0.0, math.nan, 1.0], Z, Z, LIM, VOL)
    with pytest.raises(ValueError, match="criterion"):
        ChainScorer(HOVER, Z, Z, LIM, VOL, criterion="fastest")


def test_the_volume_check_of_a_leg_is_its_exact_extent():
    """The intermediate legs' check against the volume (chain._leaves_kernel, the extremes of a
    piecewise cubic in closed form, in the arena frame) against the legs sampled densely."""
    from gcs.planning.chain import _leaves_kernel

    rng = np.random.default_rng(77)
    box = np.array([1.0, -0.4, -0.4, 1.2, 0.4, 0.4, 1.8])  # a small volume, so that legs leave it
    seen = 0
    for _ in range(120):
        p0, v0, items = random_chain(rng, 2)
        chain = plan_chain_with_frames(p0, v0, Z, items, [rng.uniform(-1.5, 1.5, 3)], LIM, None, check_stop=False)
        if not chain.legs:
            continue
        leg = chain.legs[0]
        T = leg.end_s - leg.start_s
        arcs = np.array([ax.kernel_tuple for ax in leg.plan.axes])
        out, axis = _leaves_kernel(arcs, np.array(leg.frame_velocity_mps), T, box)
        q = leg.plan.sample(np.linspace(0.0, T, 4001))[0]
        past = np.maximum(box[1:4] - q, q - box[4:7]).max(axis=0)
        assert out >= max(past.max(), 0.0) - 1e-12
        assert out <= max(past.max(), 0.0) + 1e-5
        if out > 0.0:
            assert axis == int(np.argmax(past))
            seen += 1
    assert seen >= 20


# --------------------------------------------------------------------------- the choice and how it degrades

from gcs.mission.chain_choice import BallWindow, choose_chain  # noqa: E402


def ballistic(ball_id, p_release, v_release, t_release, floor=0.5, step=0.02, committed_at=None):
    """A drag-free ball's candidate times [s] and positions from its release until below ``floor``."""
    t = np.arange(0.0, 3.0, step)
    p = np.asarray(p_release) + np.outer(t, v_release) + np.outer(0.5 * t * t, [0.0, 0.0, -9.81])
    live = p[:, 2] >= floor
    times, pos = t[live] + t_release, p[live]
    if committed_at is not None:
        committed_at = float(times[np.argmin(np.abs(times - committed_at))])
    return BallWindow(ball_id, times, pos, committed_at)


def toward(aim, p_release, flight_s):
    """Release velocity [m/s] that reaches ``aim`` after ``flight_s`` (no drag)."""
    return (np.asarray(aim) - np.asarray(p_release)) / flight_s + np.array([0.0, 0.0, 0.5 * 9.81 * flight_s])


def test_a_pair_thrown_0_8_s_apart_is_caught_together_in_time_order():
    a = ballistic("a", (3.5, 0.0, 1.8), toward((0.3, 0.2, 1.7), (3.5, 0.0, 1.8), 0.9), 0.0)
    b = ballistic("b", (-3.5, 1.0, 1.8), toward((-0.3, 0.2, 1.6), (-3.5, 1.0, 1.8), 0.9), 0.8)
    choice = choose_chain(0.3, HOVER, Z, Z, [b, a], LIM, VOL)
    assert choice.ok and choice.order == ("a", "b") and not choice.dropped, choice.reason
    assert choice.times_s[0] < choice.times_s[1]
    for ball, t in zip((a, b), choice.times_s):
        i = int(np.argmin(np.abs(ball.times_s - t)))
        np.testing.assert_allclose(choice.plan.sample(t - 0.3)[0], ball.positions_m[i], atol=1e-7)
    assert choice.reason.startswith("chain of 2 (a, b): ok")


def test_a_ball_being_intercepted_is_kept_and_the_newcomer_dropped_with_the_reason():
    a = ballistic("a", (3.5, 0.0, 1.8), toward((0.3, 0.0, 1.7), (3.5, 0.0, 1.8), 0.9), 0.0, committed_at=0.9)
    far = ballistic("c", (-3.5, -3.0, 1.8), toward((-2.6, -2.6, 1.5), (-3.5, -3.0, 1.8), 0.6), 0.5)
    choice = choose_chain(0.3, HOVER, Z, Z, [a, far], LIM, VOL)
    assert choice.ok and choice.order == ("a",)
    assert choice.times_s == (a.committed_t_s,)
    assert choice.reason_for("c").startswith("no chain with a, c flies: interception 2 of 2 (ball c)")


def test_a_ball_being_intercepted_is_dropped_only_when_no_chain_with_it_flies():
    lost = ballistic("a", (3.5, 3.0, 3.0), toward((2.9, 2.9, 3.9), (3.5, 3.0, 3.0), 0.4), 0.0, committed_at=0.5)
    b = ballistic("b", (-3.5, 1.0, 1.8), toward((-0.3, 0.2, 1.6), (-3.5, 1.0, 1.8), 0.9), 0.5)
    choice = choose_chain(0.3, HOVER, Z, Z, [lost, b], LIM, VOL)
    assert choice.ok and choice.order == ("b",)
    assert choice.reason_for("a").startswith("being intercepted, no chain with")
    assert "dropped a although being intercepted" in choice.reason


def test_keeping_the_ball_being_intercepted_comes_before_catching_more():
    """a is being intercepted; b and c could be caught together, but not with a: a alone is chosen."""
    def still(ball_id, where, t, committed=False):
        return BallWindow(ball_id, np.array([t]), np.array([where]), t if committed else None)

    a = still("a", (-1.4, 0.0, 1.5), 0.9, committed=True)
    b = still("b", (1.4, 0.0, 1.5), 1.2)
    c = still("c", (1.5, 0.3, 1.6), 1.5)
    assert choose_chain(0.0, HOVER, Z, Z, [b, c], LIM, VOL).order == ("b", "c")  # b and c fly together
    choice = choose_chain(0.0, HOVER, Z, Z, [a, b, c], LIM, VOL)
    assert choice.order == ("a",), choice.subsets
    assert {bid for bid, _ in choice.dropped} == {"b", "c"}
    assert all("no chain with a," in why for _, why in choice.dropped)


def test_a_time_sweep_s_row_scored_at_once_changes_no_step_of_the_choice(monkeypatch):
    """The cheap chains of a time sweep's row are scored in one compiled call (_Search.score_ahead); each
    still takes its own step with its own search evaluations, so the choice and its work per step are
    those of the chains scored one by one: random pairs and triples, balls being intercepted or not."""
    from support.choice_steps import run_tallied

    from gcs.mission import chain_choice
    from gcs.mission.chain_choice import choose_chain_steps

    rows = []
    score_many = ChainScorer.score_many
    monkeypatch.setattr(ChainScorer, "score_many", lambda self, *a: rows.append(len(a[1])) or score_many(self, *a))
    ahead = chain_choice._Search.score_ahead
    rng = np.random.default_rng(5)
    kept = 0
    for case in range(24):
        count = 2 + case % 2
        balls, t_release = [], 0.0
        for k in range(count):
            side = rng.choice([-1.0, 1.0])
            release = np.array([3.5 * side, rng.uniform(-2.0, 2.0), 1.8])
            aim = np.array([rng.uniform(-1.0, 1.0), rng.uniform(-1.0, 1.0), rng.uniform(1.3, 1.9)])
            committed = 0.9 if (k == 0 and case % 3 == 0) else None
            balls.append(ballistic(f"b{k}", release, toward(aim, release, 0.9), t_release, committed_at=committed))
            t_release += rng.uniform(0.5, 0.9)
        results = []
        for score_ahead in (ahead, lambda self, chains: None):
            monkeypatch.setattr(chain_choice._Search, "score_ahead", score_ahead)
            work = SearchWork()
            results.append(run_tallied(choose_chain_steps(0.3, HOVER, Z, Z, balls, LIM, VOL, work=work), work))
        (a, tally_a), (b, tally_b) = results
        assert tally_a == tally_b
        assert (a.order, a.times_s, a.reason, a.dropped, a.chains_planned, a.subsets) == (
            b.order, b.times_s, b.reason, b.dropped, b.chains_planned, b.subsets)
        assert (a.plan.score, a.plan.gains) == (b.plan.score, b.plan.gains) if a.plan else b.plan is None
        kept += a.ok and len(a.order) == count
    assert len(rows) >= 24 and max(rows) >= 4 and kept >= 6, (rows, kept)


def test_one_ball_is_the_single_ball_plan_and_no_ball_is_said():
    a = ballistic("a", (3.5, 0.0, 1.8), toward((0.3, 0.2, 1.7), (3.5, 0.0, 1.8), 0.9), 0.0)
    choice = choose_chain(0.3, HOVER, Z, Z, [a], LIM, VOL)
    (t,) = choice.times_s
    i = int(np.argmin(np.abs(a.times_s - t)))
    single = plan_interception_with_stop(HOVER, Z, Z, a.positions_m[i], t - 0.3, LIM, VOL)
    assert choice.ok and choice.plan.legs[0].plan.axes == single.axes
    gone = ballistic("x", (3.5, 3.0, 3.0), toward((2.9, 2.9, 3.9), (3.5, 3.0, 3.0), 0.4), 0.0)
    none = choose_chain(0.3, HOVER, Z, Z, [gone], LIM, VOL)
    assert not none.ok and none.plan is None and none.reason == "no ball can be caught"
    assert none.reason_for("x")
    with pytest.raises(ValueError, match="unique"):
        choose_chain(0.3, HOVER, Z, Z, [a, a], LIM, VOL)
