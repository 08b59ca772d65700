"""Seeded bulk runs of the per-axis planner over wide, asymmetric problem ranges.

Over 100,000 random problems in total (most through to_rest_duration and array
sampling). What is checked is what must hold for any correct planner:
feasibility of every maneuver (end state, acceleration and jerk bounds),
agreement of the scalar and vectorised paths, exact symmetries of the problem
(mirror, translation, power-of-two scalings of time and space), consistency
of the reachable interval with every maneuver and with interception, the
intercept residual and the fact that an interception maneuver is the
to-rest maneuver to its own q_f, and monotonicity of q(t_hat) in q_f.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcs.planning import AxisManeuver, intercept, reachable_interval, to_rest, to_rest_duration

SEED = 20121007


def problems(n: int, seed: int) -> dict[str, np.ndarray]:
    """Random to-rest problems: q up to +-20 m, v +-15 m/s, asymmetric bounds, a0 partly outside them."""
    rng = np.random.default_rng(seed)
    q0 = rng.uniform(-20, 20, n)
    q_f = rng.uniform(-20, 20, n)
    v0 = rng.uniform(-15, 15, n)
    a_lo = rng.uniform(-9.8, -0.5, n)
    a_hi = rng.uniform(0.5, 30, n)
    j_max = np.exp(rng.uniform(np.log(1.0), np.log(500.0), n))
    kind = rng.uniform(0, 1, n)
    a0 = a_lo + (a_hi - a_lo) * rng.uniform(0, 1, n)  # inside
    above = (kind > 0.70) & (kind <= 0.82)
    below = (kind > 0.82) & (kind <= 0.92)
    a0[above] = a_hi[above] + rng.uniform(0, 20, above.sum())
    a0[below] = a_lo[below] - rng.uniform(0, 15, below.sum())
    on_hi = (kind > 0.92) & (kind <= 0.94)
    on_lo = (kind > 0.94) & (kind <= 0.96)
    a0[on_hi] = a_hi[on_hi]
    a0[on_lo] = a_lo[on_lo]
    rest = kind > 0.96  # starting at rest, part of them already at the target
    v0[rest] = 0.0
    a0[rest] = 0.0
    same = rest & (rng.uniform(0, 1, n) < 0.25)
    q_f[same] = q0[same]
    small = rng.uniform(0, 1, n) < 0.05  # short moves
    q_f[small] = q0[small] + rng.normal(0, 1e-3, small.sum())
    return dict(q0=q0, v0=v0, a0=a0, q_f=q_f, a_lo=a_lo, a_hi=a_hi, j_max=j_max)


ARGS = ("q0", "v0", "a0", "q_f", "a_lo", "a_hi", "j_max")


def row(p, i):
    return tuple(float(p[k][i]) for k in ARGS)


def vec(p, **override):
    return tuple(override.get(k, p[k]) for k in ARGS)


def arc_table(ms: list[AxisManeuver]):
    """Pad the maneuvers' arcs into arrays: jerk[n, k], start[n, k], end[n, k]."""
    k = max(len(m.jerks) for m in ms)
    jerk = np.zeros((len(ms), k))
    end = np.zeros((len(ms), k))
    for i, m in enumerate(ms):
        n = len(m.jerks)
        jerk[i, :n] = m.jerks
        end[i, :n] = m.switch_times
        end[i, n:] = m.duration
    start = np.concatenate([np.zeros((len(ms), 1)), end[:, :-1]], axis=1)
    return jerk, start, end


def integrate_arcs(q0, v0, a0, jerk, start, end):
    """State at the start of each arc and at the end, integrated exactly arc by arc (n, k+1)."""
    n, k = jerk.shape
    q = np.empty((n, k + 1))
    v = np.empty((n, k + 1))
    a = np.empty((n, k + 1))
    q[:, 0], v[:, 0], a[:, 0] = q0, v0, a0
    for i in range(k):
        h = end[:, i] - start[:, i]
        j = jerk[:, i]
        q[:, i + 1] = q[:, i] + h * (v[:, i] + h * (a[:, i] / 2 + h * j / 6))
        v[:, i + 1] = v[:, i] + h * (a[:, i] + h * j / 2)
        a[:, i + 1] = a[:, i] + h * j
    return q, v, a


def bring_back_time(a0, a_lo, a_hi, j_max):
    return np.maximum(np.maximum(a0 - a_hi, a_lo - a0), 0.0) / j_max


# --------------------------------------------------------------------------- to rest: maneuvers

N_MANEUVERS = 12_000


@pytest.fixture(scope="module")
def maneuvers():
    p = problems(N_MANEUVERS, SEED)
    ms = [to_rest(*row(p, i)) for i in range(N_MANEUVERS)]
    return p, ms


def test_scalar_duration_equals_vectorised(maneuvers):
    p, ms = maneuvers
    d_vec = to_rest_duration(*vec(p))
    assert d_vec.shape == (N_MANEUVERS,)
    d_sc = np.array([m.duration for m in ms])
    bad = ~(np.abs(d_sc - d_vec) <= 1e-12 * np.maximum(np.abs(d_sc), 1e-300))
    i = np.flatnonzero(bad)
    assert not bad.any(), f"{bad.sum()} mismatches, first {row(p, i[0])}: scalar {d_sc[i[0]]!r} vec {d_vec[i[0]]!r}"


def test_maneuver_structure(maneuvers):
    p, ms = maneuvers
    for i, m in enumerate(ms):
        r = row(p, i)
        assert (m.q0, m.v0, m.a0) == r[:3], r
        assert len(m.jerks) == len(m.switch_times), r
        assert len(m.jerks) <= 6, (r, m)  # bring-back + at most five bang-singular arcs
        assert m.duration == 0 or len(m.jerks) >= 1, (r, m)
        st = np.asarray(m.switch_times)
        assert np.all(np.diff(st) >= 0) and (st.size == 0 or st[0] >= 0), (r, m)
        if st.size:
            assert st[-1] == m.duration, (r, m)
        assert np.isfinite(m.duration) and m.duration >= 0, (r, m)
        J = r[6]
        for j in m.jerks:  # bang-singular: every arc has jerk 0 or +-j_max
            assert abs(j) <= J * (1 + 1e-12), (r, m)
            assert j == 0 or abs(abs(j) - J) <= 1e-12 * J, (r, m)


def test_end_state_acceleration_and_jerk_bounds_from_the_arcs(maneuvers):
    p, ms = maneuvers
    jerk, start, end = arc_table(ms)
    q, v, a = integrate_arcs(p["q0"], p["v0"], p["a0"], jerk, start, end)
    T = end[:, -1]
    qs = 1 + np.abs(p["q0"]) + np.abs(p["q_f"]) + np.abs(p["v0"]) * T + np.abs(p["a0"]) * T**2
    vs = 1 + np.abs(p["v0"]) + np.abs(p["a0"]) * T + p["j_max"] * T**2
    as_ = 1 + np.abs(p["a0"]) + p["j_max"] * T

    def fail(mask, what):
        i = np.flatnonzero(mask)
        return f"{what}: {mask.sum()} problems, e.g. {row(p, i[0])} -> {ms[i[0]]}" if i.size else ""

    # end state (q_f, 0, 0): 1e-9, scale-aware
    bad = ~(np.abs(q[:, -1] - p["q_f"]) <= 1e-9 * (1 + np.abs(p["q_f"])) + 1e-12 * qs)
    assert not bad.any(), fail(bad, "end position")
    bad = ~(np.abs(v[:, -1]) <= 1e-9 * vs)
    assert not bad.any(), fail(bad, "end velocity")
    bad = ~(np.abs(a[:, -1]) <= 1e-9 * as_)
    assert not bad.any(), fail(bad, "end acceleration")
    qf_prop = np.array([m.q_f for m in ms])
    bad = ~(np.abs(qf_prop - p["q_f"]) <= 1e-9 * (1 + np.abs(p["q_f"])))
    assert not bad.any(), fail(bad, "q_f property")
    # acceleration at the arc junctions after the bring-back (a is linear on each arc, so junctions suffice)
    tb = bring_back_time(p["a0"], p["a_lo"], p["a_hi"], p["j_max"])
    t_nodes = np.concatenate([np.zeros((len(ms), 1)), end], axis=1)
    after = t_nodes >= tb[:, None] * (1 + 1e-12) + 1e-15
    hi_ex = np.where(after, a - p["a_hi"][:, None], -np.inf).max(axis=1)
    lo_ex = np.where(after, p["a_lo"][:, None] - a, -np.inf).max(axis=1)
    bad = ~((hi_ex <= 1e-9) & (lo_ex <= 1e-9))
    assert not bad.any(), fail(bad, "acceleration outside [a_lo, a_hi] after the bring-back")
    # the bring-back itself: full jerk towards the violated bound until it is reached
    m_out = tb > 0
    first = jerk[np.arange(len(ms)), 0]
    want = np.where(p["a0"] > p["a_hi"], -p["j_max"], p["j_max"])
    bad = m_out & ~(np.abs(first - want) <= 1e-12 * p["j_max"])
    assert not bad.any(), fail(bad, "first jerk of the bring-back")
    bad = m_out & ~(end[:, 0] >= tb * (1 - 1e-12))
    assert not bad.any(), fail(bad, "first arc shorter than the bring-back")
    bad = ~(np.abs(jerk) <= p["j_max"][:, None] * (1 + 1e-12)).all(axis=1)
    assert not bad.any(), fail(bad, "|jerk| > j_max")


def test_sampled_states_match_the_arcs_and_the_bounds(maneuvers):
    p, ms = maneuvers
    rng = np.random.default_rng(SEED + 1)
    nt = 40
    worst = []
    for i, m in enumerate(ms[:6000]):
        q0, v0, a0, q_f, a_lo, a_hi, J = row(p, i)
        T = m.duration
        t = np.sort(np.concatenate([rng.uniform(0, 1.05 * T, nt), [0.0, T, T + 1.0]]))
        q, v, a, j = m.sample(t)
        assert q.shape == v.shape == a.shape == j.shape == t.shape
        tb = bring_back_time(a0, a_lo, a_hi, J)
        late = t >= tb
        assert np.all(a[late] <= a_hi + 1e-9) and np.all(a[late] >= a_lo - 1e-9), (row(p, i), m)
        assert np.all(np.abs(j) <= J * (1 + 1e-12)), (row(p, i), m)
        assert np.all(j[t > T] == 0.0), (row(p, i), m)
        # during the bring-back a moves monotonically from a0 to the bound
        early = ~late
        if early.any():
            b = a_hi if a0 > a_hi else a_lo
            lo_, hi_ = min(a0, b), max(a0, b)
            assert np.all(a[early] >= lo_ - 1e-9) and np.all(a[early] <= hi_ + 1e-9), (row(p, i), m)
        # position within the extrema, and after the end the rest state
        lo, hi = m.extrema()
        sc = 1e-12 * (1 + abs(lo) + abs(hi))
        assert np.all(q >= lo - sc) and np.all(q <= hi + sc), (row(p, i), m)
        assert abs(q[-1] - q_f) <= 1e-9 * (1 + abs(q_f)) and v[-1] == 0.0 and a[-1] == 0.0, (row(p, i), m)
        # position matches a Taylor step from the previous sample (continuity of q, v, a at all times)
        dt = np.diff(t)
        pred = q[:-1] + dt * (v[:-1] + dt * (a[:-1] / 2 + dt * j[:-1] / 6))
        # exact inside one arc; across switch times the error is bounded by the jerk change 2J dt^3/6
        err = np.abs(q[1:] - pred) - (2 * J * dt**3 / 6 + 1e-9 * (1 + np.abs(q[1:])))
        worst.append(err.max())
    assert max(worst) <= 0.0


def test_extrema_match_dense_sampling(maneuvers):
    p, ms = maneuvers
    n = 4001
    for i, m in enumerate(ms[:1500]):
        T = m.duration
        if T == 0:
            assert m.extrema() == (m.q0, m.q0)
            continue
        t = np.linspace(0.0, T, n)
        q, v, a, _ = m.sample(t)
        lo, hi = m.extrema()
        sc = 1e-12 * (1 + np.max(np.abs(q)))
        assert lo <= q.min() + sc and hi >= q.max() - sc, (row(p, i), m, lo, hi, q.min(), q.max())
        dt = T / (n - 1)
        J = p["j_max"][i]
        slack = np.max(np.abs(a)) * (dt / 2) ** 2 / 2 + J * (dt / 2) ** 3 / 6 + sc
        assert lo >= q.min() - slack and hi <= q.max() + slack, (row(p, i), m, lo, hi, q.min(), q.max())


def test_maneuvers_stay_in_the_reachable_interval(maneuvers):
    p, ms = maneuvers
    rng = np.random.default_rng(SEED + 2)
    for i, m in enumerate(ms[:4000]):
        r = row(p, i)
        t = rng.uniform(0, max(m.duration, 1e-3), 8)
        q = m.sample(t)[0]
        lo, hi = reachable_interval(r[0], r[1], r[2], t, r[4], r[5], r[6])
        assert np.shape(lo) == t.shape
        tol = 1e-9 * (1 + np.abs(q))
        assert np.all(q >= lo - tol) and np.all(q <= hi + tol), (r, m, t, q, lo, hi)


# --------------------------------------------------------------------------- to rest: vectorised

N_VEC = 120_000


@pytest.fixture(scope="module")
def vec_problems():
    p = problems(N_VEC, SEED + 10)
    d = to_rest_duration(*vec(p))
    return p, d


def test_vectorised_durations_are_finite_and_at_least_the_bring_back(vec_problems):
    p, d = vec_problems
    assert d.shape == (N_VEC,)
    assert np.all(np.isfinite(d)) and np.all(d >= 0)
    tb = bring_back_time(p["a0"], p["a_lo"], p["a_hi"], p["j_max"])
    assert np.all(d >= tb * (1 - 1e-12))
    at_target = (p["q_f"] == p["q0"]) & (p["v0"] == 0) & (p["a0"] == 0)
    assert at_target.any() and np.all(d[at_target] == 0.0)
    assert np.all(d[~at_target] > 0.0)


def test_vectorised_against_scalar_on_a_subset(vec_problems):
    p, d = vec_problems
    idx = np.random.default_rng(SEED + 11).choice(N_VEC, 3000, replace=False)
    for i in idx:
        T = to_rest(*row(p, i)).duration
        assert abs(T - d[i]) <= 1e-12 * max(abs(T), 1e-300), (row(p, i), T, d[i])


def rel_err_fail(p, got, want, rtol, atol, what):
    bad = ~(np.abs(got - want) <= atol + rtol * np.abs(want))
    i = np.flatnonzero(bad)
    return (
        f"{what}: {bad.sum()} problems, e.g. {tuple(float(p[k][i[0]]) for k in ARGS)}: {got[i[0]]!r} vs {want[i[0]]!r}"
        if i.size
        else ""
    )


def test_mirror_symmetry(vec_problems):
    p, d = vec_problems
    dm = to_rest_duration(-p["q0"], -p["v0"], -p["a0"], -p["q_f"], -p["a_hi"], -p["a_lo"], p["j_max"])
    msg = rel_err_fail(p, dm, d, 1e-9, 1e-9, "mirrored duration")
    assert not msg, msg


def test_translation_invariance(vec_problems):
    p, d = vec_problems
    c = np.random.default_rng(SEED + 12).uniform(-20, 20, N_VEC)
    dt = to_rest_duration(p["q0"] + c, p["v0"], p["a0"], p["q_f"] + c, p["a_lo"], p["a_hi"], p["j_max"])
    # the shifted problem differs by rounding of q0 + c and q_f + c (1e-15 m): duration moves by far less than 1e-9
    msg = rel_err_fail(p, dt, d, 1e-9, 1e-9, "translated duration")
    assert not msg, msg


@pytest.mark.parametrize("lam,mu", [(2.0, 1.0), (0.5, 1.0), (1.0, 4.0), (1.0, 0.25), (4.0, 8.0)])
def test_time_and_space_scaling(vec_problems, lam, mu):
    """q~(t) = mu q(t/lam) solves (mu q0, mu v0/lam, mu a0/lam^2, mu q_f, mu a/lam^2, mu J/lam^3) in lam T.
    Powers of two: the scaled inputs are exact, so only the planner's own rounding enters."""
    p, d = vec_problems
    n = 30_000
    sub = {k: v[:n] for k, v in p.items()}
    ds = to_rest_duration(
        mu * sub["q0"],
        mu * sub["v0"] / lam,
        mu * sub["a0"] / lam**2,
        mu * sub["q_f"],
        mu * sub["a_lo"] / lam**2,
        mu * sub["a_hi"] / lam**2,
        mu * sub["j_max"] / lam**3,
    )
    msg = rel_err_fail(sub, ds, lam * d[:n], 1e-9, 1e-9 * lam, f"scaled duration lam={lam} mu={mu}")
    assert not msg, msg


def test_broadcasting():
    p = problems(50, SEED + 13)
    qf = np.linspace(-5, 5, 7)
    d = to_rest_duration(p["q0"][:, None], p["v0"][:, None], p["a0"][:, None], qf[None, :], -3.0, 4.0, 20.0)
    assert d.shape == (50, 7)
    for i in (0, 17, 49):
        for k in (0, 3, 6):
            want = to_rest(float(p["q0"][i]), float(p["v0"][i]), float(p["a0"][i]), float(qf[k]), -3.0, 4.0, 20.0)
            assert abs(d[i, k] - want.duration) <= 1e-12 * max(want.duration, 1e-300)
    assert np.shape(to_rest_duration(0.0, 0.0, 0.0, 1.0, -1.0, 1.0, 1.0)) == ()


# --------------------------------------------------------------------------- reachable interval


def full_effort(q0, v0, a0, t, bound, J):
    """Jerk towards `bound` at full J until reached, then hold (vectorised reference)."""
    s = np.where(bound > a0, 1.0, -1.0)
    t1 = np.abs(bound - a0) / J
    h = np.minimum(t, t1)
    r = np.maximum(t - t1, 0.0)
    q1 = q0 + h * (v0 + h * (a0 / 2 + h * s * J / 6))
    v1 = v0 + h * (a0 + h * s * J / 2)
    return q1 + r * (v1 + r * bound / 2)


def test_reachable_interval_matches_full_effort():
    p = problems(3000, SEED + 20)
    t = np.array([0.0, 1e-4, 0.01, 0.05, 0.2, 0.5, 1.0, 2.0, 4.0])
    for i in range(3000):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        lo, hi = reachable_interval(q0, v0, a0, t, a_lo, a_hi, J)
        elo = full_effort(q0, v0, a0, t, a_lo, J)
        ehi = full_effort(q0, v0, a0, t, a_hi, J)
        tol = 1e-9 * (1 + np.abs(ehi) + np.abs(elo))
        assert np.all(np.abs(hi - ehi) <= tol) and np.all(np.abs(lo - elo) <= tol), (row(p, i), lo, elo, hi, ehi)
        assert np.all(lo <= hi) and lo[0] == hi[0] == q0


# --------------------------------------------------------------------------- intercept

N_INTERCEPT = 2500


@pytest.fixture(scope="module")
def intercept_problems():
    p = problems(N_INTERCEPT, SEED + 30)
    rng = np.random.default_rng(SEED + 31)
    t_hat = rng.uniform(0.0, 3.0, N_INTERCEPT)
    t_hat[rng.uniform(0, 1, N_INTERCEPT) < 0.05] = 0.0
    u = rng.uniform(0, 1, N_INTERCEPT)
    u[:50] = 0.0  # exactly on the interval ends
    u[50:100] = 1.0
    out = []
    for i in range(N_INTERCEPT):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        lo, hi = (float(x) for x in reachable_interval(q0, v0, a0, t_hat[i], a_lo, a_hi, J))
        q_hat = lo + u[i] * (hi - lo) if 0 < u[i] < 1 else (lo if u[i] == 0 else hi)
        m = intercept(q0, v0, a0, q_hat, float(t_hat[i]), a_lo, a_hi, J)
        out.append((row(p, i), float(t_hat[i]), q_hat, lo, hi, m))
    return out


def test_intercept_inside_the_interval_succeeds_with_small_residual(intercept_problems):
    for r, t_hat, q_hat, lo, hi, m in intercept_problems:
        assert m is not None, (r, t_hat, q_hat, lo, hi)
        assert isinstance(m, AxisManeuver)
        assert (m.q0, m.v0, m.a0) == r[:3]
        q_at = float(m.sample(t_hat)[0])
        assert abs(q_at - q_hat) <= 1e-9, (r, t_hat, q_hat, q_at, m)
        # the same residual through the arcs, not only through sample()
        jerk, start, end = arc_table([m])
        k = int(np.searchsorted(end[0], t_hat, side="right"))
        if k < jerk.shape[1]:
            q, v, a = integrate_arcs(np.array([r[0]]), np.array([r[1]]), np.array([r[2]]), jerk, start, end)
            h = t_hat - start[0, k]
            qk = q[0, k] + h * (v[0, k] + h * (a[0, k] / 2 + h * jerk[0, k] / 6))
            assert abs(qk - q_hat) <= 1e-9, (r, t_hat, q_hat, qk, m)


def well_conditioned(r, t_hat, q_hat, lo, hi):
    """Interceptions whose answer is determined to 1e-9 s in double precision.

    Excluded, with the reason (measured, see the report in the commit history):
    * t_hat within the bring-back (incl. t_hat = 0): the reachable interval is one point and the
      answer is the fastest stop. Its q_f is where T(q_f) is minimal and T has a vertical
      one-sided tangent there, so to_rest(that q_f) moves by ~(ulp)^(1/3) (up to 3e-6 s seen).
      Checked instead against Ruckig's velocity interface (tests/test_axis_ruckig.py).
    * q_hat at an end of the reachable interval: maneuvers that leave full effort a time d before
      t_hat miss q_hat by only J d^3 / 6, so a whole range of q_f (up to 1 m wide) passes q_hat
      to 1e-14 m with durations up to 1e-2 s apart. Checked against Ruckig as full effort then
      the fastest stop.
    """
    q0, v0, a0, _, a_lo, a_hi, J = r
    T0 = bring_back_time(a0, a_lo, a_hi, J)
    w = hi - lo
    return t_hat > T0 + 1e-3 and w > 1e-6 and lo + 0.01 * w <= q_hat <= hi - 0.01 * w


def test_intercept_maneuver_is_feasible(intercept_problems):
    for r, t_hat, q_hat, lo, hi, m in intercept_problems:
        q0, v0, a0, _, a_lo, a_hi, J = r
        jerk, start, end = arc_table([m])
        q, v, a = integrate_arcs(np.array([q0]), np.array([v0]), np.array([a0]), jerk, start, end)
        assert abs(q[0, -1] - m.q_f) <= 1e-9 * (1 + abs(m.q_f)), (r, m)
        assert abs(v[0, -1]) <= 1e-9 * (1 + abs(v0) + J * m.duration**2), (r, m)
        assert abs(a[0, -1]) <= 1e-9 * (1 + abs(a0) + J * m.duration), (r, m)
        tb = bring_back_time(a0, a_lo, a_hi, J)
        nodes = np.concatenate([[0.0], end[0]])
        late = nodes >= tb * (1 + 1e-12) + 1e-15
        assert np.all(a[0][late] <= a_hi + 1e-9) and np.all(a[0][late] >= a_lo - 1e-9), (r, m)
        assert np.all(np.abs(jerk) <= J * (1 + 1e-12))
        # never shorter than the to-rest maneuver to the same end point can be, up to conditioning:
        # the interception is at least as long as the fastest stop at all
        stop = intercept(q0, v0, a0, q0, 0.0, a_lo, a_hi, J)
        assert m.duration >= stop.duration - 1e-9 * (1 + m.duration), (r, m, stop)


def test_intercept_is_the_to_rest_maneuver_to_its_own_end(intercept_problems):
    n = 0
    for r, t_hat, q_hat, lo, hi, m in intercept_problems:
        if not well_conditioned(r, t_hat, q_hat, lo, hi):
            continue
        n += 1
        q0, v0, a0, _, a_lo, a_hi, J = r
        ref = to_rest(q0, v0, a0, m.q_f, a_lo, a_hi, J)
        assert abs(ref.duration - m.duration) <= 1e-9 + 1e-9 * m.duration, (r, t_hat, q_hat, m, ref)
        d_vec = float(to_rest_duration(q0, v0, a0, m.q_f, a_lo, a_hi, J))
        assert abs(d_vec - m.duration) <= 1e-9 + 1e-9 * m.duration, (r, t_hat, q_hat, m, d_vec)
        # same trajectory, not only the same duration
        t = np.linspace(0, max(m.duration, ref.duration), 64)
        assert np.all(np.abs(m.sample(t)[0] - ref.sample(t)[0]) <= 1e-8 * (1 + abs(m.q_f))), (r, m, ref)
    assert n > 1500


def test_intercept_fly_and_wait(intercept_problems):
    """If the to-rest maneuver to q_hat ends by t_hat, that maneuver is the interception."""
    n = 0
    for r, t_hat, q_hat, lo, hi, m in intercept_problems:
        q0, v0, a0, _, a_lo, a_hi, J = r
        T = float(to_rest_duration(q0, v0, a0, q_hat, a_lo, a_hi, J))
        if T < t_hat * (1 - 1e-9) - 1e-9:
            n += 1
            assert abs(m.q_f - q_hat) <= 1e-9 * (1 + abs(q_hat)), (r, t_hat, q_hat, m)
            assert abs(m.duration - T) <= 1e-9 * (1 + T), (r, t_hat, q_hat, m)
        else:
            assert m.duration >= t_hat - 1e-9 * (1 + t_hat), (r, t_hat, q_hat, m)
    assert n > 50  # the draw does contain such cases


def test_no_probe_beats_the_intercept(intercept_problems):
    """Optimality, one-sided and exact up to rounding: every to-rest maneuver to some q_f' passes
    q2 = q(t_hat; q_f') at t_hat, so it is a candidate interception of q2, and intercept(q2) must
    not come to rest later than it. Probes near the problem's own answer and far from it.
    (q2 near an end of the reachable interval is left out: see well_conditioned().)"""
    rng = np.random.default_rng(SEED + 32)
    n = 0
    for r, t_hat, q_hat, lo, hi, m in intercept_problems[:500]:
        if not well_conditioned(r, t_hat, q_hat, lo, hi):
            continue
        q0, v0, a0, _, a_lo, a_hi, J = r
        steps = np.concatenate([[1e-6, 1e-3, 0.1, 1.0], rng.uniform(0, 10, 2)])
        for qf2 in np.concatenate([m.q_f + steps, m.q_f - steps]):
            m2 = to_rest(q0, v0, a0, float(qf2), a_lo, a_hi, J)
            q2 = float(m2.sample(t_hat)[0])
            if not well_conditioned(r, t_hat, q2, lo, hi):
                continue
            n += 1
            ref = intercept(q0, v0, a0, q2, t_hat, a_lo, a_hi, J)
            assert ref is not None, (r, t_hat, q2, lo, hi)
            assert ref.duration <= m2.duration + 1e-9 * (1 + m2.duration), (r, t_hat, q2, ref, m2)
    assert n > 2000


def test_intercept_returns_none_strictly_outside(intercept_problems):
    rng = np.random.default_rng(SEED + 33)
    for r, t_hat, q_hat, lo, hi, m in intercept_problems:
        q0, v0, a0, _, a_lo, a_hi, J = r
        margin = 10 ** rng.uniform(-6, 1) * (1 + max(abs(lo), abs(hi)))
        assert intercept(q0, v0, a0, hi + margin, t_hat, a_lo, a_hi, J) is None, (r, t_hat, hi, margin)
        assert intercept(q0, v0, a0, lo - margin, t_hat, a_lo, a_hi, J) is None, (r, t_hat, lo, margin)


def test_intercept_at_time_zero():
    p = problems(200, SEED + 34)
    for i in range(200):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        m = intercept(q0, v0, a0, q0, 0.0, a_lo, a_hi, J)
        assert m is not None
        # q_hat = q0 at t = 0 constrains nothing: the fastest stop overall (to_rest(m.q_f) is
        # ill-conditioned there, see well_conditioned(); the exact check is against Ruckig)
        d_all = to_rest_duration(q0, v0, a0, m.q_f + np.linspace(-2, 2, 41), a_lo, a_hi, J)
        assert m.duration <= d_all.min() + 1e-9 * (1 + m.duration), (row(p, i), m)
        assert intercept(q0, v0, a0, q0 + 1e-6 * (1 + abs(q0)), 0.0, a_lo, a_hi, J) is None


# --------------------------------------------------------------------------- monotonicity of q(t_hat) in q_f


def test_position_at_t_hat_is_nondecreasing_in_q_f():
    p = problems(250, SEED + 40)
    rng = np.random.default_rng(SEED + 41)
    for i in range(250):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        T0 = float(to_rest_duration(q0, v0, a0, q0, a_lo, a_hi, J))
        t_hat = float(rng.uniform(0, 1.2 * max(T0, 0.1)))
        qf = np.sort(np.concatenate([rng.uniform(-40, 40, 30), q0 + rng.normal(0, 0.5, 10)]))
        qt = np.array([float(to_rest(q0, v0, a0, float(x), a_lo, a_hi, J).sample(t_hat)[0]) for x in qf])
        drop = qt[:-1] - qt[1:]
        assert np.all(drop <= 1e-9 * (1 + np.abs(qt[1:]))), (row(p, i), t_hat, qf, qt)
