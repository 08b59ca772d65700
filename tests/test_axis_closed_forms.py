"""Per-axis planner against hand-derived closed forms.

Notation: J = j_max, d = q_f - q0 (rest to rest), A = acceleration bound.

Symmetric rest-to-rest, bound not reached (d <= 2 A^3 / J^2): jerk +J, -J, +J
for T1, 2 T1, T1. Each half covers J T1^3, so d = 2 J T1^3 and
    T = 4 T1 = 4 (d / (2J))^(1/3),     peak velocity J T1^2,  peak acc J T1.
Symmetric rest-to-rest, bound reached (d >= 2 A^3 / J^2): with Ta = A/J and
hold Tc: +J Ta, hold A Tc, -J 2Ta, hold -A Tc, +J Ta. The velocity profile of
each half is point-symmetric about its midpoint, so d = v_peak * (2 Ta + Tc)
with v_peak = A (Ta + Tc); solving the quadratic in x = Ta + Tc gives
    T = 4 Ta + 2 Tc = A/J + sqrt(A^2/J^2 + 4 d / A).
Both give T = 4 A / J at d = 2 A^3 / J^2.

Asymmetric bounds (accelerate with B1, brake with B2): a phase that changes the
velocity by V lasts 2 sqrt(V/J) if V <= B^2/J, else B/J + V/B, and covers
V * (its duration) / 2, so d = V (T1(V) + T2(V)) / 2, increasing in V. With both
bounds reached this is the quadratic s V^2 + c V - 2 d = 0, c = (B1+B2)/J,
s = 1/B1 + 1/B2. The mixed case is solved here by bracketing V (independently
of the planner).

Reachable set from rest: jerk +J until a_hi at t1 = a_hi/J, then hold:
    q_hi(t) = J t^3 / 6                                      (t <= t1)
    q_hi(t) = a_hi t^2/2 - a_hi^2 t/(2J) + a_hi^3/(6 J^2)    (t >= t1)
and the mirror image with a_lo for q_lo.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.optimize import brentq

from gcs.planning import AxisManeuver, intercept, reachable_interval, to_rest, to_rest_duration

# --------------------------------------------------------------------------- helpers


def arcs_nonzero(m: AxisManeuver, tol: float = 1e-12):
    """(jerk, length) of the arcs with non-zero length, neighbours of equal jerk merged."""
    out: list[list[float]] = []
    t_prev = 0.0
    for j, t_end in zip(m.jerks, m.switch_times):
        h = t_end - t_prev
        t_prev = t_end
        if h <= tol * (1.0 + m.duration):
            continue
        if out and out[-1][0] == j:
            out[-1][1] += h
        else:
            out.append([j, h])
    return [(j, h) for j, h in out]


def reconstruct(m: AxisManeuver, t):
    """Integrate the arcs (jerk, switch_times) from (q0, v0, a0) exactly; (q, v, a, j) at t."""
    t = np.atleast_1d(np.asarray(t, dtype=float))
    q = np.empty_like(t)
    v = np.empty_like(t)
    a = np.empty_like(t)
    jj = np.zeros_like(t)
    qs, vs, as_ = float(m.q0), float(m.v0), float(m.a0)
    t_start = 0.0
    done = np.zeros(t.shape, dtype=bool)
    for j, t_end in zip(m.jerks, m.switch_times):
        sel = (~done) & (t < t_end)
        h = t[sel] - t_start
        q[sel] = qs + h * (vs + h * (as_ / 2 + h * j / 6))
        v[sel] = vs + h * (as_ + h * j / 2)
        a[sel] = as_ + h * j
        jj[sel] = j
        done |= sel
        h = t_end - t_start
        qs, vs, as_ = (
            qs + h * (vs + h * (as_ / 2 + h * j / 6)),
            vs + h * (as_ + h * j / 2),
            as_ + h * j,
        )
        t_start = t_end
    q[~done], v[~done], a[~done] = qs, vs, as_
    return q, v, a, jj, (qs, vs, as_)


def assert_close(actual, expected, abs_tol, rel_tol=0.0, what=""):
    actual = np.asarray(actual, dtype=float)
    expected = np.asarray(expected, dtype=float)
    err = np.abs(actual - expected)
    lim = abs_tol + rel_tol * np.abs(expected)
    assert np.all(err <= lim), f"{what}: got {actual!r}, expected {expected!r}, err {err!r} > {lim!r}"


def t_sym_not_reached(d, J):
    return 4.0 * (abs(d) / (2.0 * J)) ** (1.0 / 3.0)


def t_sym_reached(d, J, A):
    return A / J + math.sqrt(A * A / (J * J) + 4.0 * abs(d) / A)


def phase_time(V, B, J):
    return 2.0 * math.sqrt(V / J) if V <= B * B / J else B / J + V / B


def t_rest_to_rest_asym(d, a_lo, a_hi, J):
    """Independent rest-to-rest reference for asymmetric bounds (see module docstring)."""
    if d == 0:
        return 0.0
    b1, b2 = (a_hi, -a_lo) if d > 0 else (-a_lo, a_hi)
    dist = abs(d)

    def covered(V):
        return V * (phase_time(V, b1, J) + phase_time(V, b2, J)) / 2.0 - dist

    hi = 1.0
    while covered(hi) < 0:
        hi *= 2.0
    V = brentq(covered, 0.0, hi, xtol=1e-15, rtol=4 * np.finfo(float).eps, maxiter=500)
    return phase_time(V, b1, J) + phase_time(V, b2, J)


TOL_T = 1e-9  # s; plus 1e-9 relative


def check_duration(args, expected):
    m = to_rest(*args)
    assert_close(m.duration, expected, TOL_T, 1e-9, f"to_rest{args}.duration")
    d = to_rest_duration(*args)
    assert np.shape(d) == ()
    assert_close(d, expected, TOL_T, 1e-9, f"to_rest_duration{args}")
    assert_close(m.switch_times[-1] if m.switch_times else 0.0, m.duration, 0.0, 0.0, "last switch time")
    return m


# --------------------------------------------------------------------------- rest to rest

NOT_REACHED = [  # (q0, q_f, A, J) with |d| < 2 A^3 / J^2
    (0.0, 1.0, 100.0, 2.0),
    (0.0, 0.001, 5.0, 50.0),
    (3.0, 7.5, 20.0, 10.0),
    (-12.0, -19.0, 9.0, 3.0),
    (5.0, 5.0 + 1e-6, 1.0, 1.0),
]

REACHED = [  # |d| > 2 A^3 / J^2
    (0.0, 10.0, 2.0, 5.0),
    (0.0, 1.0, 0.5, 500.0),
    (-20.0, 20.0, 9.8, 40.0),
    (4.0, -3.0, 3.0, 100.0),
    (1.0, 1.5, 1.0, 30.0),
]


@pytest.mark.parametrize("q0,q_f,A,J", NOT_REACHED)
def test_symmetric_rest_to_rest_bound_not_reached(q0, q_f, A, J):
    d = q_f - q0
    assert abs(d) < 2 * A**3 / J**2
    T = t_sym_not_reached(d, J)
    m = check_duration((q0, 0.0, 0.0, q_f, -A, A, J), T)
    s = math.copysign(1.0, d)
    T1 = T / 4
    arcs = arcs_nonzero(m)
    assert [j for j, _ in arcs] == pytest.approx([s * J, -s * J, s * J], rel=1e-12)
    assert [h for _, h in arcs] == pytest.approx([T1, 2 * T1, T1], rel=1e-9, abs=1e-12)
    q, v, a, _ = m.sample(np.array([T1, T / 2, 3 * T1]))
    assert_close(a, [s * J * T1, 0.0, -s * J * T1], 1e-9 * (1 + J * T1), 0, "acc at T1, T/2, 3T1")
    assert_close(v[1], s * J * T1**2, 1e-9, 1e-9, "peak velocity")
    assert_close(q[1], q0 + d / 2, 1e-9 * (1 + abs(q0) + abs(q_f)), 0, "midpoint position")
    assert_close(m.q_f, q_f, 1e-9 * (1 + abs(q_f)), 0, "q_f")


@pytest.mark.parametrize("q0,q_f,A,J", REACHED)
def test_symmetric_rest_to_rest_bound_reached(q0, q_f, A, J):
    d = q_f - q0
    assert abs(d) > 2 * A**3 / J**2
    T = t_sym_reached(d, J, A)
    m = check_duration((q0, 0.0, 0.0, q_f, -A, A, J), T)
    s = math.copysign(1.0, d)
    Ta = A / J
    Tc = (T - 4 * Ta) / 2
    assert Tc > 0
    arcs = arcs_nonzero(m)
    assert [j for j, _ in arcs] == pytest.approx([s * J, 0.0, -s * J, 0.0, s * J], rel=1e-12, abs=1e-12)
    assert [h for _, h in arcs] == pytest.approx([Ta, Tc, 2 * Ta, Tc, Ta], rel=1e-9, abs=1e-12)
    q, v, a, j = m.sample(np.array([Ta + Tc / 2, T / 2, T - Ta - Tc / 2]))
    assert_close(a, [s * A, 0.0, -s * A], 1e-9 * (1 + A), 0, "acc on the holds and at T/2")
    assert_close(j, [0.0, -s * J, 0.0], 1e-9 * J, 0, "jerk on the holds and at T/2")
    assert_close(v[1], s * A * (Ta + Tc), 1e-9, 1e-9, "peak velocity")
    assert_close(q[1], q0 + d / 2, 1e-9 * (1 + abs(q0) + abs(q_f)), 0, "midpoint position")


@pytest.mark.parametrize("A,J", [(2.0, 5.0), (9.8, 40.0), (0.5, 1.0), (30.0, 500.0)])
def test_symmetric_rest_to_rest_at_the_bound(A, J):
    d = 2 * A**3 / J**2
    assert t_sym_not_reached(d, J) == pytest.approx(4 * A / J, rel=1e-14)
    assert t_sym_reached(d, J, A) == pytest.approx(4 * A / J, rel=1e-14)
    for sgn in (1.0, -1.0):
        check_duration((0.0, 0.0, 0.0, sgn * d, -A, A, J), 4 * A / J)
        # just either side of the case boundary: the duration is continuous
        check_duration((0.0, 0.0, 0.0, sgn * d * (1 - 1e-6), -A, A, J), t_sym_not_reached(d * (1 - 1e-6), J))
        check_duration((0.0, 0.0, 0.0, sgn * d * (1 + 1e-6), -A, A, J), t_sym_reached(d * (1 + 1e-6), J, A))


ASYM = [  # (q0, q_f, a_lo, a_hi, J): both, one, none of the bounds reached, both directions
    (0.0, 10.0, -2.0, 8.0, 5.0),
    (0.0, -10.0, -2.0, 8.0, 5.0),
    (0.0, 20.0, -9.8, 0.5, 3.0),
    (0.0, -20.0, -9.8, 0.5, 3.0),
    (1.0, 1.3, -0.5, 30.0, 10.0),
    (1.0, 0.7, -0.5, 30.0, 10.0),
    (0.0, 2.0, -4.0, 6.0, 8.0),  # one reached (b2=4: V up to 4^2/8 = 2 triangular on the 6 side)
    (0.0, 0.01, -4.0, 6.0, 8.0),  # none reached
    (-5.0, 15.0, -9.8, 30.0, 500.0),  # both reached
]


@pytest.mark.parametrize("q0,q_f,a_lo,a_hi,J", ASYM)
def test_asymmetric_rest_to_rest(q0, q_f, a_lo, a_hi, J):
    T = t_rest_to_rest_asym(q_f - q0, a_lo, a_hi, J)
    m = check_duration((q0, 0.0, 0.0, q_f, a_lo, a_hi, J), T)
    _, _, a, _ = m.sample(np.linspace(0, m.duration, 2001))
    assert a.max() <= a_hi + 1e-9 and a.min() >= a_lo - 1e-9


def test_asymmetric_both_bounds_reached_closed_form():
    # quadratic s V^2 + c V - 2 d = 0 (module docstring), checked against the reference too
    d, a_lo, a_hi, J = 12.0, -3.0, 5.0, 20.0
    b1, b2 = a_hi, -a_lo
    c = (b1 + b2) / J
    s = 1 / b1 + 1 / b2
    V = (-c + math.sqrt(c * c + 8 * s * d)) / (2 * s)
    assert V >= max(b1, b2) ** 2 / J
    T = (b1 + b2) / J + V * s
    assert T == pytest.approx(t_rest_to_rest_asym(d, a_lo, a_hi, J), rel=1e-13)
    check_duration((0.0, 0.0, 0.0, d, a_lo, a_hi, J), T)
    # mirrored problem: accelerate with |a_lo| first, brake with a_hi
    check_duration((0.0, 0.0, 0.0, -d, -a_hi, -a_lo, J), T)


# --------------------------------------------------------------------------- at rest at the target


@pytest.mark.parametrize("q", [0.0, 3.25, -19.5, 1e-3])
def test_already_at_rest_at_the_target(q):
    m = to_rest(q, 0.0, 0.0, q, -2.0, 7.0, 30.0)
    assert m.duration == 0.0
    assert float(to_rest_duration(q, 0.0, 0.0, q, -2.0, 7.0, 30.0)) == 0.0
    assert m.q_f == q
    assert m.extrema() == (q, q)
    for t in (0.0, 1.0, 100.0):
        assert tuple(map(float, m.sample(t))) == (q, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------- bring-back of an out-of-bound a0


@pytest.mark.parametrize(
    "a0,J,a_lo,a_hi,q0",
    [
        (6.0, 6.0, -3.0, 2.0, 0.0),  # tau = 1, v0 = -3, q_f = q0 - 1: every number exact in binary
        (6.0, 6.0, -3.0, 0.5, 10.0),
        (12.0, 12.0, -1.0, 4.0, -2.0),  # tau = 1, v0 = -6, q_f = q0 - 2
        (-6.0, 6.0, -2.0, 3.0, 0.0),  # mirror: a0 below a_lo
        (-12.0, 12.0, -4.0, 1.0, 5.0),
    ],
)
def test_bring_back_is_the_whole_maneuver(a0, J, a_lo, a_hi, q0):
    """A single full-jerk arc from a0 to a = 0 that ends at rest: first the bring-back
    to the violated bound, then the final arc of a time-optimal maneuver, same jerk sign.
    With jerk -s J (s = sign a0) over tau = |a0|/J: v0 = -s a0^2/(2J), q_f = q0 - a0^3/(6 J^2).
    Every input and the answer are exact binary numbers. The state after the bring-back lies on the
    final switching curve, where the time to rest is only Hoelder-1/3 in the state: a planner that
    re-derives the post-bring-back state with rounding sees an off-curve state and adds a spurious
    correction of ~(ulp)^(1/3) s. That is the failure mode this case exists to expose."""
    assert a0 > a_hi or a0 < a_lo
    s = math.copysign(1.0, a0)
    tau = abs(a0) / J
    v0 = -s * a0 * a0 / (2 * J)
    q_f = q0 - a0**3 / (6 * J * J)
    m = check_duration((q0, v0, a0, q_f, a_lo, a_hi, J), tau)
    assert arcs_nonzero(m) == [(pytest.approx(-s * J, rel=1e-12), pytest.approx(tau, rel=1e-9))]
    _, _, _, _, end = reconstruct(m, [])
    assert_close(end, (q_f, 0.0, 0.0), 1e-9 * (1 + abs(q_f)), 0, "end state")


@pytest.mark.parametrize("sign", [1.0, -1.0])
@pytest.mark.parametrize("frac_hold,excess", [(0.5, 3.0), (0.1, 0.2), (0.9, 25.0)])
def test_bring_back_onto_a_hold_arc(sign, frac_hold, excess):
    """Start so that the bring-back (full jerk towards the violated bound) lands on the
    first hold arc of a known symmetric rest-to-rest maneuver. By the principle of
    optimality the rest is that maneuver's tail: duration tb + (T - t1)."""
    A, J, d, q_start = 3.0, 12.0, 15.0, -2.0
    T = t_sym_reached(d, J, A)
    Ta = A / J
    Tc = (T - 4 * Ta) / 2
    assert Tc > 0
    h = frac_hold * Tc  # time into the hold
    t1 = Ta + h
    v1 = A * A / (2 * J) + A * h
    q1 = q_start + A**3 / (6 * J * J) + (A * A / (2 * J)) * h + A * h * h / 2
    tb = excess / J
    a0 = A + J * tb  # jerk -J for tb brings it to A
    v0 = v1 - a0 * tb + J * tb * tb / 2
    q0 = q1 - v0 * tb - a0 * tb * tb / 2 + J * tb**3 / 6
    args = (sign * q0, sign * v0, sign * a0, sign * (q_start + d), -A, A, J)
    m = check_duration(args, tb + (T - t1))
    q, v, a, j = m.sample(np.array([0.5 * tb, tb + 0.5 * (Tc - h)]))
    assert_close(j, [-sign * J, 0.0], 1e-9 * J, 0, "jerk during the bring-back, then on the hold")
    assert_close(a[1], sign * A, 1e-9 * A, 0, "acc on the hold")


# --------------------------------------------------------------------------- mirror and translation


MIRROR_CASES = [
    (0.0, 2.0, 1.0, 5.0, -2.0, 8.0, 30.0),
    (3.0, -7.0, 15.0, -4.0, -9.8, 1.0, 4.0),
    (-1.0, 0.5, -12.0, 40.0, -0.5, 30.0, 200.0),  # a0 above a_hi
    (2.0, -9.0, 0.0, 2.0, -3.0, 3.0, 1.0),
    (0.0, 0.0, -3.0, 0.0, -1.0, 2.0, 10.0),  # a0 below a_lo, v0 = 0
]


@pytest.mark.parametrize("q0,v0,a0,q_f,a_lo,a_hi,J", MIRROR_CASES)
def test_mirrored_problem_is_the_mirrored_maneuver(q0, v0, a0, q_f, a_lo, a_hi, J):
    m = to_rest(q0, v0, a0, q_f, a_lo, a_hi, J)
    mm = to_rest(-q0, -v0, -a0, -q_f, -a_hi, -a_lo, J)
    assert_close(mm.duration, m.duration, 1e-12, 1e-12, "mirrored duration")
    t = np.linspace(0, m.duration * 1.1, 501)
    s, sm = m.sample(t), mm.sample(t)
    scale = 1 + abs(q0) + abs(q_f) + abs(v0) * m.duration
    for k, name in enumerate("qvaj"):
        tol = 1e-9 * (scale if k == 0 else 1 + abs(v0) + abs(a0) + J * m.duration)
        assert_close(sm[k], -s[k], tol, 0, f"mirrored {name}(t)")
    lo, hi = m.extrema()
    lom, him = mm.extrema()
    assert_close((lom, him), (-hi, -lo), 1e-9 * scale, 0, "mirrored extrema")


@pytest.mark.parametrize("q0,v0,a0,q_f,a_lo,a_hi,J", MIRROR_CASES)
def test_translated_problem_has_the_same_duration(q0, v0, a0, q_f, a_lo, a_hi, J):
    T = to_rest(q0, v0, a0, q_f, a_lo, a_hi, J).duration
    for c in (0.375, -10.0, 8.0):
        assert_close(to_rest(q0 + c, v0, a0, q_f + c, a_lo, a_hi, J).duration, T, 1e-9, 1e-9, "translated")


# --------------------------------------------------------------------------- reachable interval


def q_hi_from_rest(t, a_hi, J):
    t = np.asarray(t, dtype=float)
    t1 = a_hi / J
    return np.where(t <= t1, J * t**3 / 6, a_hi * t**2 / 2 - a_hi**2 * t / (2 * J) + a_hi**3 / (6 * J**2))


@pytest.mark.parametrize("a_lo,a_hi,J,q0", [(-2.0, 8.0, 5.0, 0.0), (-9.8, 0.5, 3.0, 1.5), (-1.0, 1.0, 500.0, -20.0)])
def test_reachable_interval_from_rest(a_lo, a_hi, J, q0):
    t1_hi, t1_lo = a_hi / J, -a_lo / J
    t = np.array(sorted({0.0, 0.25 * t1_hi, t1_hi, 0.5 * t1_lo, t1_lo, 2 * t1_hi, 3 * t1_lo, 1.0, 5.0}))
    lo, hi = reachable_interval(q0, 0.0, 0.0, t, a_lo, a_hi, J)
    assert np.shape(lo) == t.shape and np.shape(hi) == t.shape
    scale = 1e-9 * (1 + abs(q0) + (a_hi - a_lo) * t**2)
    assert_close(hi, q0 + q_hi_from_rest(t, a_hi, J), scale, 0, "q_hi")
    assert_close(lo, q0 - q_hi_from_rest(t, -a_lo, J), scale, 0, "q_lo")
    # scalar t_hat gives the same numbers
    for k in (2, len(t) - 1):
        l1, h1 = reachable_interval(q0, 0.0, 0.0, float(t[k]), a_lo, a_hi, J)
        assert_close((float(l1), float(h1)), (lo[k], hi[k]), 1e-12 * (1 + abs(hi[k]) + abs(lo[k])), 0, "scalar")


def test_reachable_interval_general_state_closed_form():
    # a0 inside: jerk +J until a_hi, hold; a0 above a_hi: q_hi brings a down to a_hi with -J, q_lo keeps -J to a_lo
    q0, v0, a_lo, a_hi, J = 1.0, -2.0, -4.0, 6.0, 10.0
    for a0 in (1.0, 9.0, -7.0):
        t = np.array([0.0, 0.05, 0.2, 0.5, 1.0, 2.0])
        lo, hi = reachable_interval(q0, v0, a0, t, a_lo, a_hi, J)
        for bound, got in ((a_hi, hi), (a_lo, lo)):
            s = 1.0 if bound > a0 else -1.0
            t1 = (bound - a0) / (s * J)
            h = np.minimum(t, t1)
            r = np.maximum(t - t1, 0)
            q1 = q0 + v0 * h + a0 * h**2 / 2 + s * J * h**3 / 6
            v1 = v0 + a0 * h + s * J * h**2 / 2
            expected = q1 + v1 * r + bound * r**2 / 2
            assert_close(got, expected, 1e-9 * (1 + np.abs(expected)), 0, f"a0={a0} bound={bound}")


# --------------------------------------------------------------------------- sampling, continuity, extrema

SAMPLE_CASES = MIRROR_CASES + [
    (0.0, 0.0, 0.0, 10.0, -2.0, 5.0, 5.0),
    (0.0, 14.0, 20.0, -3.0, -9.8, 30.0, 50.0),
    (0.0, -15.0, -20.0, 20.0, -9.8, 0.5, 1.5),
]


@pytest.mark.parametrize("case", SAMPLE_CASES)
def test_samples_agree_with_the_arcs_and_are_continuous(case):
    q0, v0, a0, q_f, a_lo, a_hi, J = case
    m = to_rest(*case)
    assert len(m.jerks) == len(m.switch_times) >= 1
    assert np.all(np.diff((0.0,) + tuple(m.switch_times)) >= 0), m.switch_times
    assert m.switch_times[-1] == m.duration
    assert (m.q0, m.v0, m.a0) == (q0, v0, a0)
    T = m.duration
    t = np.concatenate([np.linspace(0, 1.2 * T, 3001), m.switch_times])
    qs, vs, as_, js = m.sample(t)
    qr, vr, ar, jr, end = reconstruct(m, t)
    qscale = 1 + abs(q0) + abs(q_f) + abs(v0) * T + abs(a0) * T * T
    vscale = 1 + abs(v0) + abs(a0) * T + J * T * T
    ascale = 1 + abs(a0) + J * T
    assert_close(qs, qr, 1e-9 * qscale, 0, "q(t) vs arcs")
    assert_close(vs, vr, 1e-9 * vscale, 0, "v(t) vs arcs")
    assert_close(as_, ar, 1e-9 * ascale, 0, "a(t) vs arcs")
    inner = ~np.isin(t, m.switch_times)
    assert np.all(js[inner] == jr[inner]), "jerk(t) vs arcs"
    assert_close(end, (q_f, 0.0, 0.0), 1e-9 * qscale, 0, "arcs end state")
    assert_close(m.q_f, q_f, 1e-9 * (1 + abs(q_f)), 0, "q_f property")
    # after the end: the rest state, j = 0
    after = m.sample(np.array([T, T + 1e-9, T + 1.0, T + 1e6]))
    assert_close(after[0], q_f, 1e-9 * qscale, 0, "q after end")
    assert_close(after[1], 0.0, 1e-9 * vscale, 0, "v after end")
    assert_close(after[2], 0.0, 1e-9 * ascale, 0, "a after end")
    assert np.all(after[3][1:] == 0.0)
    # continuity: left and right of every switch time
    for ts in m.switch_times[:-1]:
        eps = 1e-9 * (1 + ts)
        L = m.sample(ts - eps)
        R = m.sample(ts + eps)
        assert abs(R[0] - L[0]) <= 2 * eps * (abs(L[1]) + 1) + 1e-12 * qscale
        assert abs(R[1] - L[1]) <= 2 * eps * (abs(L[2]) + 1) + 1e-12 * vscale
        assert abs(R[2] - L[2]) <= 2 * eps * J * 1.0001 + 1e-12 * ascale
    # scalar and array sampling agree
    for tk in (0.0, 0.3 * T, T):
        sc = m.sample(tk)
        assert all(np.ndim(x) == 0 for x in sc)
        ar_ = m.sample(np.array([tk]))
        assert_close([float(x) for x in sc], [float(x[0]) for x in ar_], 1e-15 * qscale, 0, "scalar vs array")


@pytest.mark.parametrize("case", SAMPLE_CASES)
def test_extrema_match_dense_sampling(case):
    m = to_rest(*case)
    T = m.duration
    n = 200001
    t = np.linspace(0.0, T, n)
    q, v, a, _ = m.sample(t)
    lo, hi = m.extrema()
    qscale = 1 + np.max(np.abs(q))
    # never less extreme than any sample (incl. start and end)
    assert lo <= q.min() + 1e-12 * qscale and hi >= q.max() - 1e-12 * qscale
    assert lo <= min(m.q0, m.q_f) and hi >= max(m.q0, m.q_f)
    # and not more extreme than the samples allow: between grid points at spacing dt the position
    # can exceed the samples by at most max|a| (dt/2)^2 / 2 + J (dt/2)^3 / 6 near a zero of v
    dt = T / (n - 1)
    J = case[-1]
    slack = np.max(np.abs(a)) * (dt / 2) ** 2 / 2 + J * (dt / 2) ** 3 / 6 + 1e-12 * qscale
    assert lo >= q.min() - slack and hi <= q.max() + slack


# --------------------------------------------------------------------------- the fastest stop (intercept at t_hat = 0)

FASTEST_STOPS = [
    # (v0, a0, a_lo, a_hi, J, T, derivation)
    # push +J for t1 to a0 + J t1, then -J to 0: v0 + a0 t1 + J t1^2/2 + (a0 + J t1)^2 / (2J) = 0,
    # here t1^2 + 4 t1 - 1 = 0, t1 = sqrt(5) - 2, T = t1 + (a0 + t1) = 2 sqrt(5) - 2
    (-3.0, 2.0, -2.0, 5.0, 1.0, 2.0 * math.sqrt(5.0) - 2.0),
    # a0 on a_hi: hold h, then -J for a_hi/J: -1.5 + 2 h + 2^2/20 = 0, h = 0.65, T = 0.85
    (-1.5, 2.0, -1.0, 2.0, 10.0, 0.85),
    # v0 = 1 at rest acceleration, bounds +-1, J = 1: -J for 1 s to a = -1, +J for 1 s: dv = -1, T = 2
    (1.0, 0.0, -1.0, 1.0, 1.0, 2.0),
    # bound reached: v0 = 3, a in [-1, 1], J = 1 (derivation in the test's docstring)
    (3.0, 0.0, -1.0, 1.0, 1.0, 4.0),
]


@pytest.mark.parametrize("v0,a0,a_lo,a_hi,J,T", FASTEST_STOPS)
def test_intercept_at_time_zero_is_the_fastest_stop(v0, a0, a_lo, a_hi, J, T):
    """q_hat = q0 at t_hat = 0 constrains nothing: the answer is the fastest stop (v = a = 0, position
    free). Hand-derived durations; for the last case: -J for 1 s (dv = -0.5), hold -1 for h, +J for
    1 s (dv = -0.5): 3 = 1 + h, h = 2, T = 4."""
    for q0 in (0.0, 7.25):
        m = intercept(q0, v0, a0, q0, 0.0, a_lo, a_hi, J)
        assert m is not None
        assert_close(m.duration, T, TOL_T, 1e-9, f"fastest stop from v0={v0} a0={a0}")
        # and no to-rest maneuver to any end point is shorter
        q_f = np.linspace(m.q_f - 3, m.q_f + 3, 601)
        assert np.min(to_rest_duration(q0, v0, a0, q_f, a_lo, a_hi, J)) >= T - TOL_T - 1e-9 * T
