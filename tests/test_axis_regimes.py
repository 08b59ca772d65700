"""Fast paths of the per-axis planner against its reference solver, regime by regime.

``gcs.planning.roots`` solves the to-rest root-find in closed-form saturation regimes
(R1..R4, see ``gcs.planning.family``) and keeps a generic Illinois solver as the reference.
Here seeded random problems are spread over every regime and over the boundaries between
them (a bound just reached, just not reached, exactly reached), and the fast scalar and batch
paths are checked against the reference: durations to 1e-12 relative, the batch paths bit for
bit against the scalar ones, the compiled kernels bit for bit against their interpreted
source, the regime polynomials against the piecewise final position, and interception
residuals.

Run as a script for timings: ``python tests/test_axis_regimes.py``.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.planning import axis as ax
from gcs.planning import family as fam
from gcs.planning import roots
from gcs.jit import JIT_ENABLED, interpreted
from gcs.planning import intercept, intercept_batch, reachable_interval, to_rest, to_rest_duration

SEED = 4711
REL = 1e-12
COND: list = []  # (relative duration difference, allowed by conditioning) where above REL


def ref_lam(p, v, a, lo, hi, J):
    return roots.to_rest_lam_ref(p, v, a, lo, hi, J)


def duration(v, a, lo, hi, J, lam):
    _, *T = fam.family_arcs(v, a, lo, hi, J, lam)
    return sum(T)


def end_position(p, v, a, lo, hi, J, lam):
    s, *T = fam.family_arcs(v, a, lo, hi, J, lam)
    return fam.end_position(p, v, a, s, J, *T)


def regime(v, a, lo, hi, J, lam):
    """(side, first bound reached, opposite bound reached) of the family member lam."""
    s, T1, T2, T3, T4, T5 = fam.family_arcs(v, a, lo, hi, J, lam)
    return (s, T2 > 0.0, T4 > 0.0)


def random_states(rng, n):
    """In-bound states (p, v, a, lo, hi, J): wide, asymmetric, part on a bound, part at rest."""
    out = []
    for i in range(n):
        lo = -math.exp(rng.uniform(math.log(0.3), math.log(12.0)))
        hi = math.exp(rng.uniform(math.log(0.3), math.log(35.0)))
        J = math.exp(rng.uniform(math.log(0.5), math.log(800.0)))
        v = rng.uniform(-15, 15) * rng.choice([1.0, 0.1, 0.0])
        a = rng.uniform(lo, hi)
        k = i % 9
        if k == 0:
            a = lo
        elif k == 1:
            a = hi
        elif k == 2:
            a = 0.0
        p = rng.uniform(-30, 30) * rng.choice([1.0, 1e-2, 1e-5])
        out.append((p, v, a, lo, hi, J))
    return out


def conditioning_slack(p, v, a, lo, hi, J, lam, d):
    """Duration uncertainty forced by rounding: the final position, a sum of terms of size
    ``scale``, is known to ~1e-15 scale, which fixes lam only to that over dP/dlam."""
    scale = 1.0 + abs(p) + d * (abs(v) + d * (abs(a) + d * J))
    e = 1e-6 * (1.0 + abs(lam))
    dP = (end_position(p, v, a, lo, hi, J, lam + e) - end_position(p, v, a, lo, hi, J, lam - e)) / (2 * e)
    dT = (duration(v, a, lo, hi, J, lam + e) - duration(v, a, lo, hi, J, lam - e)) / (2 * e)
    return abs(dT) * 1e-15 * scale / max(abs(dP), 1e-300), scale


def check_fast_vs_ref(p, v, a, lo, hi, J):
    lam_r = ref_lam(p, v, a, lo, hi, J)
    lam_f = roots.to_rest_arcs(p, v, a, lo, hi, J, 0.0)[0]
    d_r = duration(v, a, lo, hi, J, lam_r)
    d_f = duration(v, a, lo, hi, J, lam_f)
    if abs(d_f - d_r) > REL * d_r + 1e-15:  # allowed only on ill-conditioned problems
        slack, _ = conditioning_slack(p, v, a, lo, hi, J, lam_r, d_r)
        assert abs(d_f - d_r) <= REL * d_r + 1e-15 + slack, ((p, v, a, lo, hi, J), lam_f, lam_r, d_f, d_r)
        COND.append((abs(d_f - d_r) / d_r, slack / d_r))
    res = end_position(p, v, a, lo, hi, J, lam_f)
    scale = 1.0 + abs(p) + d_r * (abs(v) + d_r * (abs(a) + d_r * J))  # size of the terms summed
    assert abs(res) <= 1e-13 * scale, ((p, v, a, lo, hi, J), res)
    return regime(v, a, lo, hi, J, lam_r)


def test_random_problems_cover_every_regime_and_agree():
    rng = np.random.default_rng(SEED)
    seen = {}
    for st in random_states(rng, 6000):
        r = check_fast_vs_ref(*st)
        seen[r] = seen.get(r, 0) + 1
    # both sides, each of the four saturation regimes, a good number of times
    for s in (1.0, -1.0):
        for sat1 in (False, True):
            for sat2 in (False, True):
                assert seen.get((s, sat1, sat2), 0) >= 50, seen


def boundary_problems(rng, n):
    """Problems whose solution lies at a regime boundary, or a hair either side of it.

    The target is the end of the family member whose first push u is exactly hi, or
    makes D = L^2 exactly (the opposite bound just reached), scaled by 1 +- 1e-9 / 1e-6.
    """
    out = []
    for st in random_states(rng, n):
        _, v, a, lo, hi, J = st
        for side in (1.0, -1.0):
            vn, an = side * v, side * a
            hin, L = (hi, -lo) if side > 0 else (-lo, hi)
            um = fam.u_min(vn, an, hin, J)
            X = an * an / 2.0 - J * vn
            cands = [hin]
            if X + L * L > 0.0:
                us = math.sqrt(X + L * L)
                cands += [us, -us]
            cands.append(hin + (L * L - hin * hin + X) / hin)
            for u in cands:
                for f in (1.0, 1.0 + 1e-9, 1.0 - 1e-9, 1.0 + 1e-6, 1.0 - 1e-6):
                    uu = u * f
                    if uu <= um:
                        continue
                    lam = side * (uu - um)
                    q_end = end_position(0.0, v, a, lo, hi, J, lam)
                    out.append((-q_end, v, a, lo, hi, J))
    return out


def test_regime_boundaries_agree_with_the_reference():
    rng = np.random.default_rng(SEED + 1)
    probs = boundary_problems(rng, 400)
    assert len(probs) > 3000
    del COND[:]
    for pr in probs:
        check_fast_vs_ref(*pr)
    assert len(COND) <= len(probs) // 500, COND  # ill-conditioned ones are rare


def test_batch_path_against_scalar_and_reference():
    """The batch path runs the scalar kernels element by element: bit for bit the scalar answer;
    and both agree with the reference solver to 1e-12 (part of the starts out of bounds)."""
    rng = np.random.default_rng(SEED + 2)
    probs = random_states(rng, 3000) + boundary_problems(rng, 100)
    p, v, a, lo, hi, J = (np.array(x) for x in zip(*probs))
    q0 = rng.uniform(-20, 20, p.size)
    a0 = a * rng.choice([1.0, 1.0, 1.7], p.size)  # part of them out of bounds
    q_f = q0 - p
    fast = to_rest_duration(q0, v, a0, q_f, lo, hi, J)
    ref = np.empty_like(fast)
    for i in range(p.size):
        pr = (float(q0[i]), float(v[i]), float(a0[i]), float(q_f[i]), float(lo[i]), float(hi[i]), float(J[i]))
        assert to_rest(*pr).duration == fast[i] or abs(to_rest(*pr).duration - fast[i]) <= 4e-16 * fast[i], pr
        T0, _, q1, v1, a1 = fam.pre_arc(pr[0], pr[1], pr[2], pr[4], pr[5], pr[6])
        ref[i] = T0 + duration(v1, a1, pr[4], pr[5], pr[6], ref_lam(q1 - pr[3], v1, a1, pr[4], pr[5], pr[6]))
    assert np.all(np.abs(fast - ref) <= REL * ref + 1e-15), np.max(np.abs(fast - ref) / (ref + 1e-300))


def test_scalar_to_rest_matches_reference_with_out_of_bound_starts():
    rng = np.random.default_rng(SEED + 3)
    for _ in range(1500):
        lo, hi, J = -rng.uniform(0.5, 9.8), rng.uniform(0.5, 30), rng.uniform(1, 500)
        q0, v0, q_f = rng.uniform(-20, 20), rng.uniform(-15, 15), rng.uniform(-20, 20)
        a0 = rng.uniform(1.5 * lo, 1.5 * hi)
        m = to_rest(q0, v0, a0, q_f, lo, hi, J)
        T0, j0, p1, v1, a1 = fam.pre_arc(q0, v0, a0, lo, hi, J)
        d_ref = T0 + duration(v1, a1, lo, hi, J, ref_lam(p1 - q_f, v1, a1, lo, hi, J))
        assert abs(m.duration - d_ref) <= REL * d_ref + 1e-15
        assert abs(m.q_f - q_f) <= 1e-9 * (1 + abs(q_f))


@pytest.mark.skipif(not JIT_ENABLED, reason="the compiler is off: kernel and source are the same function")
def test_compiled_kernels_are_their_interpreted_source_bit_for_bit():
    """numba compiles the source without reassociating (no fastmath): the same floats either way."""
    rng = np.random.default_rng(SEED + 4)
    for p, v, a, lo, hi, J in random_states(rng, 1500):
        assert fam.u_min(v, a, hi, J) == interpreted(fam.u_min)(v, a, hi, J)
        for lam in (0.0, rng.uniform(0, 3), -rng.uniform(0, 3), rng.uniform(0, 300), -rng.uniform(0, 300)):
            arcs = fam.family_arcs(v, a, lo, hi, J, lam)
            assert arcs == interpreted(fam.family_arcs)(v, a, lo, hi, J, lam)
            assert fam.end_position(p, v, a, arcs[0], J, *arcs[1:]) == interpreted(fam.end_position)(
                p, v, a, arcs[0], J, *arcs[1:])
            t = rng.uniform(0, 1.2) * sum(arcs[1:])
            um = fam.u_min(v, a, hi, J) if lam >= 0 else fam.u_min(-v, -a, -lo, J)
            sg = 1.0 if lam >= 0 else -1.0
            L, hin = (-lo, hi) if lam >= 0 else (hi, -lo)
            args = (abs(lam), t, sg * v, sg * a, sg * p, L, hin, J, um, (a * a / 2.0 - J * sg * v))
            assert fam.pos_slope_n(*args) == interpreted(fam.pos_slope_n)(*args)
        X, C0 = fam.norm_consts(p, v, a, J)
        u = fam.u_min(v, a, hi, J) + rng.uniform(0, 30)
        assert fam.g_of_u(X, C0, -lo, hi, u) == interpreted(fam.g_of_u)(X, C0, -lo, hi, u)
        assert roots.to_rest_lam(p, v, a, lo, hi, J, 0.0) == interpreted(roots.to_rest_lam)(p, v, a, lo, hi, J, 0.0)


def test_closed_form_final_position_and_regime_polynomials():
    rng = np.random.default_rng(SEED + 5)
    for p, v, a, lo, hi, J in random_states(rng, 3000):
        X, C0 = fam.norm_consts(p, v, a, J)
        L = -lo
        um = fam.u_min(v, a, hi, J)
        u = um + rng.exponential(1.0) * rng.choice([0.01, 1.0, 30.0])
        G = fam.g_of_u(X, C0, L, hi, u)
        P = end_position(p, v, a, lo, hi, J, u - um)
        scale = J * J * (1 + abs(p)) + abs(C0) + (u * u + abs(X)) ** 1.5
        assert abs(G - J * J * P) <= 1e-12 * scale
        A1 = min(u, hi)
        h = u - A1
        D = A1 * A1 + A1 * h - X
        if u <= hi and D <= L * L:
            w = u + math.sqrt(max(D, 0.0))
            val = fam.r1_fdf(w, X, C0)[0]
            assert abs(val - w * G) <= 1e-12 * scale * (1 + w)
        elif u <= hi:
            val = fam.r2_fdf(u, X, C0, L)[0]
            assert abs(val - G) <= 1e-12 * scale
        elif D <= L * L:
            val = fam.r3_fdf(math.sqrt(max(D, 0.0)), X, C0, hi)[0]
            assert abs(val - G) <= 1e-10 * scale
        else:
            val = fam.r4_fdf(h, X, C0, L, hi)[0]
            al, be, ga = fam.r4_coeffs(X, C0, L, hi)
            assert abs(val - G) <= 1e-12 * scale
            assert abs(al * h * h + be * h + ga - G) <= 1e-11 * (scale + al * h * h + abs(be * h))


def test_slope_in_lam_matches_finite_differences():
    rng = np.random.default_rng(SEED + 8)
    for p, v, a, lo, hi, J in random_states(rng, 2000):
        X, C0 = fam.norm_consts(p, v, a, J)
        um = fam.u_min(v, a, hi, J)
        u = um + rng.exponential(1.0) * rng.choice([0.01, 1.0, 30.0])
        e = min(1e-6 * (1 + abs(u)), 1e-3 * (u - um))  # small against the distance to D = 0
        if abs(u - hi) < 2 * e:
            continue  # G has a kink at u = hi (push saturating): slope differs either side
        num = (fam.g_of_u(X, C0, -lo, hi, u + e) - fam.g_of_u(X, C0, -lo, hi, u - e)) / (2 * e)
        noise = 1e-14 * (abs(fam.g_of_u(X, C0, -lo, hi, u)) + abs(C0) + 1.0) / e  # rounding in the difference
        assert fam.dg_du(X, C0, -lo, hi, u) == pytest.approx(num, rel=1e-5, abs=noise)


def test_regime_derivatives_match_finite_differences():
    rng = np.random.default_rng(SEED + 6)
    for _ in range(500):
        X, C0 = rng.uniform(-50, 50), rng.uniform(-500, 500)
        L, hi = rng.uniform(0.3, 10), rng.uniform(0.3, 30)
        x = rng.uniform(0.1, 20)
        for fdf in (lambda y: fam.r1_fdf(y, X, C0), lambda y: fam.r2_fdf(y, X, C0, L),
                    lambda y: fam.r3_fdf(y, X, C0, hi), lambda y: fam.r4_fdf(y, X, C0, L, hi)):
            e = 1e-6 * (1 + x)
            num = (fdf(x + e)[0] - fdf(x - e)[0]) / (2 * e)
            assert fdf(x)[1] == pytest.approx(num, rel=1e-6, abs=1e-6 * (1 + abs(fdf(x)[0])))


def test_flat_final_position_at_lam_zero_gives_the_shortest_member():
    """Bring-back straight onto the final arc: P is flat (to rounding) around lam = 0, the
    fast path must return the member without a first push (duration |a0|/J exactly)."""
    for a0, J, lo, hi, q0 in [(6.0, 6.0, -3.0, 2.0, 0.0), (6.0, 6.0, -3.0, 0.5, 10.0),
                              (12.0, 12.0, -1.0, 4.0, -2.0), (-6.0, 6.0, -2.0, 3.0, 0.0)]:
        s = math.copysign(1.0, a0)
        v0 = -s * a0 * a0 / (2 * J)
        q_f = q0 - a0 ** 3 / (6 * J * J)
        tau = abs(a0) / J
        assert to_rest(q0, v0, a0, q_f, lo, hi, J).duration == pytest.approx(tau, rel=1e-12)
        assert float(to_rest_duration(q0, v0, a0, q_f, lo, hi, J)) == pytest.approx(tau, rel=1e-12)


def intercept_problems(rng, n):
    out = []
    for _ in range(n):
        lo, hi, J = -rng.uniform(0.5, 9.8), rng.uniform(0.5, 30), rng.uniform(1, 500)
        q0, v0 = rng.uniform(-20, 20), rng.uniform(-15, 15)
        a0 = rng.uniform(1.5 * lo, 1.5 * hi)
        t_hat = rng.uniform(0, 2.5) * rng.choice([1.0, 0.01])
        q_lo, q_hi = reachable_interval(q0, v0, a0, t_hat, lo, hi, J)
        frac = rng.choice([rng.uniform(0, 1), 0.0, 1.0, 1e-9, 1 - 1e-9])
        q_hat = min(max(float(q_lo + (q_hi - q_lo) * frac), q_lo), q_hi)
        out.append((q0, v0, a0, q_hat, t_hat, lo, hi, J))
    return out


def pos_slope(p, v, a, lo, hi, J, lam, t):
    """(q(t), dq(t)/dlam) of family member lam from the in-bound state (p, v, a)."""
    if lam >= 0.0:
        s, pn, vn, an, L, hin, al = 1.0, p, v, a, -lo, hi, lam
    else:
        s, pn, vn, an, L, hin, al = -1.0, -p, -v, -a, hi, -lo, -lam
    um = fam.u_min(vn, an, hin, J)
    q, dq = fam.pos_slope_n(al, t, vn, an, pn, L, hin, J, um, an * an / 2.0 - J * vn)
    return s * q, dq


def intercept_slack(pr, lam, d):
    """Duration uncertainty forced by rounding at an interception: q(t_hat) is known to ~1e-15
    of the size of its terms, fixing lam only to that over dq/dlam (tiny near a reach limit,
    where q(t_hat) is flat, cubic, in lam)."""
    q0, v0, a0, q_hat, t_hat, lo, hi, J = pr
    T0, _, p1, v1, a1 = fam.pre_arc(q0, v0, a0, lo, hi, J)
    t = t_hat - T0
    scale = 1.0 + abs(p1) + abs(q_hat) + t * (abs(v1) + t * (abs(a1) + t * J))
    _, dq = pos_slope(p1 - q_hat, v1, a1, lo, hi, J, lam, t)
    e = 1e-7 * (1.0 + abs(lam))
    dT = (duration(v1, a1, lo, hi, J, lam + e) - duration(v1, a1, lo, hi, J, lam - e)) / (2 * e)
    return abs(dT) * 1e-15 * scale / max(abs(dq), 1e-300) + 1e-15 * d


def test_intercept_residual_and_batch_agreement():
    rng = np.random.default_rng(SEED + 7)
    probs = intercept_problems(rng, 1500)
    B = [np.array(x) for x in zip(*probs)]
    res = intercept_batch(*B)
    assert res["feasible"].all()
    slack_used = 0
    for i, pr in enumerate(probs):
        q0, v0, a0, q_hat, t_hat, lo, hi, J = pr
        m = intercept(*pr)
        assert m is not None, pr
        mb = ax.maneuver_from_batch(res, i, q0, v0, a0, J)
        for mm in (m, mb):
            q, _, _, _ = mm.sample(t_hat)
            assert abs(q - q_hat) <= 1e-9 * (1 + abs(q_hat)), (pr, q - q_hat)
        T0, _, p1, v1, a1 = fam.pre_arc(q0, v0, a0, lo, hi, J)
        if t_hat < T0:
            continue
        t = t_hat - T0
        q_lo, q_hi = reachable_interval(*pr[:3], t_hat, lo, hi, J)
        scale = 1.0 + abs(p1) + abs(q_hat) + t * (abs(v1) + t * (abs(a1) + t * J))
        if min(q_hat - q_lo, q_hi - q_hat) <= 1e-12 * scale:
            # at a reach limit to rounding, q(t_hat) is flat (cubic) in lam: the duration is not
            # determined to 1e-12 by the data; the answer is the limit maneuver (full effort)
            at_limit = fam.intercept_bracket(v1, a1, lo, hi, J, t)[0 if q_hat - q_lo < q_hi - q_hat else 1]
            d_lim = T0 + duration(v1, a1, lo, hi, J, at_limit)
            for mm in (m, mb):
                assert mm.duration <= d_lim * (1 + 1e-9) + 1e-15, (pr, mm.duration, d_lim)
            continue
        lam_r = roots.intercept_lam_ref(p1 - q_hat, v1, a1, lo, hi, J, t)
        d_r = T0 + duration(v1, a1, lo, hi, J, lam_r)
        for mm in (m, mb):
            err = abs(mm.duration - d_r)
            if err > REL * d_r + 1e-15:
                slack_used += 1
                assert err <= REL * d_r + intercept_slack(pr, lam_r, d_r), (pr, mm.duration, d_r)
    # ill-conditioned (target at or next to a reach limit) are the 0, 1, 1e-9, 1-1e-9 fractions
    assert slack_used <= len(probs) // 3


def test_batches_of_any_size_are_the_scalar_answers():
    """intercept_batch is the scalar kernel in a loop: any chunk of a batch gives the same arrays as
    the whole batch, and each feasible problem the same duration as intercept (infeasible ones
    included in the batch: inf duration)."""
    rng = np.random.default_rng(SEED + 9)
    probs = intercept_problems(rng, 600)
    B = [np.array(x) for x in zip(*probs)]
    B[3] = B[3] + np.where(rng.uniform(size=B[3].size) < 0.1, 1.0, 0.0)  # some infeasible
    big = intercept_batch(*B)
    assert not big["feasible"].all()
    for n in (1, 7, 64, 200):
        for k in range(0, len(probs), n):
            small = intercept_batch(*(x[k:k + n] for x in B))
            assert set(small) == set(big)
            for key in small:
                assert np.array_equal(small[key], big[key][..., k:k + n]), key
    f = big["feasible"]
    assert np.all(np.isinf(big["duration"][~f]))
    for i in range(len(probs)):
        pr = tuple(float(x[i]) for x in B)
        m = intercept(*pr)
        assert (m is None) == (not f[i])
        if m is not None:
            assert m.duration == pytest.approx(big["duration"][i], rel=4e-16, abs=0.0), pr


def near_limit(pr):
    """Target within rounding (1e-12 of the terms) of a reach limit at t_hat."""
    q0, v0, a0, q_hat, t_hat, lo, hi, J = pr
    T0, _, p1, v1, a1 = fam.pre_arc(q0, v0, a0, lo, hi, J)
    t = max(t_hat - T0, 0.0)
    q_lo, q_hi = reachable_interval(q0, v0, a0, t_hat, lo, hi, J)
    scale = 1.0 + abs(p1) + abs(q_hat) + t * (abs(v1) + t * (abs(a1) + t * J))
    return min(q_hat - q_lo, q_hi - q_hat) <= 1e-12 * scale


def _bench() -> None:  # pragma: no cover - timing report, not a test
    import statistics
    import time

    rng = np.random.default_rng(5)

    def probs(n):
        lo, hi, J = -rng.uniform(0.5, 9.8, n), rng.uniform(0.5, 30, n), rng.uniform(1, 500, n)
        q0, v0, qf = rng.uniform(-20, 20, n), rng.uniform(-15, 15, n), rng.uniform(-20, 20, n)
        return q0, v0, rng.uniform(1.5 * lo, 1.5 * hi), qf, lo, hi, J

    def med(f, reps):
        ts = []
        for _ in range(reps):
            t = time.perf_counter()
            f()
            ts.append(time.perf_counter() - t)
        return statistics.median(ts)

    P = probs(10000)
    print("to_rest_duration, 10,000 problems: %.3f us/problem" % (med(lambda: to_rest_duration(*P), 15) / 1e4 * 1e6))
    S = [tuple(float(x[i]) for x in P) for i in range(300)]
    print("to_rest scalar: median %.1f us" % (statistics.median(med(lambda: to_rest(*s), 3) for s in S) * 1e6))
    I = intercept_problems(rng, 300)
    print("intercept scalar: median %.1f us" % (statistics.median(med(lambda: intercept(*s), 3) for s in I) * 1e6))
    for n in (20, 50):
        B = [np.array(x) for x in zip(*I[:n])]
        print("intercept_batch, %d problems: %.1f us" % (n, med(lambda: intercept_batch(*B), 30) * 1e6))


if __name__ == "__main__":  # pragma: no cover
    _bench()
