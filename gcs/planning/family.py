"""The family of one-axis maneuvers: its arcs, end position, reach and closed-form regimes.

The axis is a triple integrator ``q''' = j`` with ``|j| <= J`` and ``lo <= q'' <= hi``
(``lo < 0 < hi``), no velocity bound (paper Section III and IV; Hehn & D'Andrea 2011).

An initial acceleration outside the bounds is first brought back to the violated bound with full
jerk (Ruckig's convention, :func:`pre_arc`). From there every candidate optimal maneuver ends at
rest with the bang-singular jerk sequence ``s*J, 0, -s*J, 0, s*J`` (``s = +-1``; zero-length arcs
allowed). These candidates form one family with a scalar parameter ``lam``:

* ``lam >= 0``: ``s = +1``, the first arc pushes the acceleration up to ``A1 = min(u, hi)`` and
  holds it for ``(u - A1)/J``, where ``u = u_min + lam`` ("jerk-time" spent on the first push);
* ``lam < 0``: the mirror image with ``s = -1`` and ``u = u_min + |lam|``;

after which the second part (``-s*J``, hold at the opposite bound if reached, ``s*J``) is fixed by
the end velocity being zero. ``u_min`` is the smallest push for which that second part exists; the
two halves meet at ``lam = 0`` in the same maneuver. The final position ``P(lam)`` grows strictly
with ``lam``, so the to-rest problem is the 1-D root-find ``P(lam) = q_f`` and interception the
root-find ``q(t_hat; lam) = q_hat`` (paper Section IV-C: the optimal interception maneuver is the
to-rest maneuver to some ``q_f``); both are in :mod:`gcs.planning.roots`. The reachable interval at
``t_hat`` is the family's two limits (full effort up to ``t_hat``), in closed form (:func:`reach`).

Closed forms. In the normalised coordinates (first push up, s = +1; state (p, v, a) relative to the
target, lo <= a <= hi, L = -lo), with ``X = a^2/2 - J v`` and ``C0 = J^2 p + a^3/3 - J v a``, the
member with first push u (A1 = min(u, hi) held for h = u - A1) has D = A1^2 + A1 h - X (= A2^2
while the opposite bound is not reached) and final position P = G / J^2, where

    G = C0 - X A1 + (A1^2/2 - X) h + A1 h^2/2 + Y,
    Y = D^(3/2) + A1 D                                          if D <= L^2,
    Y = L^3 + A1 L^2 + E (A1 + 3L/2) + E^2/(2L),  E = D - L^2    otherwise.

Per saturation regime this is a polynomial in a suitable variable (R1..R4 below), which the
to-rest root-find uses. Every function here is a compiled kernel on Python floats (see
:mod:`gcs.jit`); the batch paths loop over them, so each formula exists once.
"""

from __future__ import annotations

import math

from gcs.jit import kernel


@kernel
def advance(p: float, v: float, a: float, j: float, T: float) -> tuple[float, float, float]:
    """State after constant jerk j [m/s^3] for T [s]."""
    return (p + T * (v + T * (a / 2.0 + T * j / 6.0)),
            v + T * (a + T * j / 2.0),
            a + j * T)


@kernel
def pre_arc(q0: float, v0: float, a0: float, lo: float, hi: float, J: float) -> tuple[float, float, float, float,
                                                                                      float]:
    """Bring an out-of-bound acceleration back to the violated bound: (T0 [s], j0, q1, v1, a1)."""
    if a0 > hi:
        T0, j0, a1 = (a0 - hi) / J, -J, hi
    elif a0 < lo:
        T0, j0, a1 = (lo - a0) / J, J, lo
    else:
        return 0.0, 0.0, q0, v0, a0
    q1, v1, _ = advance(q0, v0, a0, j0, T0)
    return T0, j0, q1, v1, a1


@kernel
def u_min(v: float, a: float, hi: float, J: float) -> float:
    """Smallest first push (jerk-time, m/s^2) for which an up-first maneuver can end at rest.

    In normalised coordinates (the first arc pushes the acceleration up).
    """
    if v + a * abs(a) / (2.0 * J) >= 0.0:  # velocity once a is brought to zero at once
        return a
    X = a * a / 2.0 - J * v
    r = math.sqrt(X) if X > 0.0 else 0.0
    if r <= hi:
        return r
    return hi + (X - hi * hi) / max(hi, 1e-300)


@kernel
def d_from_push(v: float, a: float, hi: float, J: float, u: float, al: float) -> float:
    """D = A2^2 of the member with first push u = u_min + al, where u_min ends exactly at rest
    with a = 0 (v + a|a|/(2J) < 0). Written as a multiple of al, so that D is 0 at al = 0
    exactly: through the sqrt, rounding of order eps in D would become sqrt(eps) in the arcs."""
    X = a * a / 2.0 - J * v
    r = math.sqrt(X) if X > 0.0 else 0.0
    if r <= hi:
        return al * (u + r) if u <= hi else r * (hi - r) + hi * al
    return hi * al


@kernel
def family_arcs(v: float, a: float, lo: float, hi: float, J: float, lam: float) -> tuple[float, float, float,
                                                                                         float, float, float]:
    """Arc durations of the family member ``lam`` from an in-bound state (v, a).

    Returns (s, T1, T2, T3, T4, T5): jerks are s*J, 0, -s*J, 0, s*J.
    """
    if lam >= 0.0:
        s, vn, an, lon, hin, al = 1.0, v, a, lo, hi, lam
    else:
        s, vn, an, lon, hin, al = -1.0, -v, -a, -hi, -lo, -lam
    u = u_min(vn, an, hin, J) + al
    A1 = min(u, hin)
    T1 = max((A1 - an) / J, 0.0)
    T2 = (u - A1) / J
    if vn + an * abs(an) / (2.0 * J) >= 0.0:
        v1 = vn + (A1 * A1 - an * an) / (2.0 * J) + A1 * T2
        D = max(A1 * A1 / 2.0 + J * v1, 0.0)
    else:
        D = d_from_push(vn, an, hin, J, u, al)
    A2 = -math.sqrt(D) if D > 0.0 else 0.0
    if A2 < lon:
        T4 = (D - lon * lon) / (J * (-lon))
        A2 = lon
    else:
        T4 = 0.0
    T3 = max((A1 - A2) / J, 0.0)
    T5 = max(-A2 / J, 0.0)
    return s, T1, T2, T3, T4, T5


@kernel
def end_position(p: float, v: float, a: float, s: float, J: float, T1: float, T2: float, T3: float, T4: float,
                 T5: float) -> float:
    """Final position after the five family arcs (arc by arc)."""
    j = s * J
    p, v, a = advance(p, v, a, j, T1)
    p, v, a = advance(p, v, a, 0.0, T2)
    p, v, a = advance(p, v, a, -j, T3)
    p, v, a = advance(p, v, a, 0.0, T4)
    return advance(p, v, a, j, T5)[0]


@kernel
def end_residual_scale(v: float, a: float, J: float, d: float) -> float:
    """Size of the terms that cancel in the end position of a maneuver of duration d [s] (for the
    residual checks: rounding in the end position is about eps times this)."""
    return d * (abs(v) + d * (abs(a) + d * J))


@kernel
def position_at(p: float, v: float, a: float, s: float, J: float, T1: float, T2: float, T3: float, T4: float,
                T5: float, t: float) -> float:
    """Position at time t (from the family's start) along the five arcs; rest after the end."""
    j = s * J
    rem = t
    dt = min(max(rem, 0.0), T1)
    p, v, a = advance(p, v, a, j, dt)
    rem -= T1
    dt = min(max(rem, 0.0), T2)
    p, v, a = advance(p, v, a, 0.0, dt)
    rem -= T2
    dt = min(max(rem, 0.0), T3)
    p, v, a = advance(p, v, a, -j, dt)
    rem -= T3
    dt = min(max(rem, 0.0), T4)
    p, v, a = advance(p, v, a, 0.0, dt)
    rem -= T4
    dt = min(max(rem, 0.0), T5)
    return advance(p, v, a, j, dt)[0]


# --------------------------------------------------------------------------- reach


@kernel
def full_effort(p: float, v: float, a: float, t: float, bound: float, J: float) -> float:
    """Position at t under jerk towards ``bound`` until reached, then holding it."""
    j = J if bound >= a else -J
    t_reach = abs(bound - a) / J
    t1 = min(t, t_reach)
    p1, v1, _ = advance(p, v, a, j, t1)
    t2 = max(t - t_reach, 0.0)
    return p1 + t2 * (v1 + t2 * bound / 2.0)


@kernel
def reach(q0: float, v0: float, a0: float, t_hat: float, lo: float, hi: float, J: float) -> tuple[float, float]:
    """(q_lo, q_hi): the positions reachable at t_hat, full effort after the bring-back arc."""
    T0, j0, _, _, _ = pre_arc(q0, v0, a0, lo, hi, J)
    t0 = min(t_hat, T0)
    p1, v1, a1 = advance(q0, v0, a0, j0, t0)
    rem = t_hat - t0
    return full_effort(p1, v1, a1, rem, lo, J), full_effort(p1, v1, a1, rem, hi, J)


@kernel
def upper_bound_to_reach(p: float, v: float, a: float, t: float, J: float, q: float) -> float:
    """Smallest upper acceleration bound B [m/s^2] whose upper reach at t (:func:`reach`) is >= q:
    -inf if every bound reaches q, inf if none does (the inverse of the reach, in closed form).

    The upper reach depends on the upper bound only (an acceleration below the lower bound is
    brought back with the same jerk +J that then goes on to B). Jerk +-J for tau = |B - a|/J
    (towards B), then B held, gives q(B) = p + v t + a t^2/2 +- J (t^3 - s^3)/6 with s = t - tau,
    increasing in B, flat once tau >= t (then B is never reached). Solved for s: a cube root.
    """
    d = q - (p + t * (v + 0.5 * a * t))
    c = J * t * t * t / 6.0
    if d > c:
        return math.inf
    if d <= -c:
        return -math.inf
    x = t * t * t - 6.0 * abs(d) / J  # s^3, in [0, t^3] up to rounding
    s = x ** (1.0 / 3.0) if x > 0.0 else 0.0
    return a + J * (t - s) if d >= 0.0 else a - J * (t - s)


@kernel
def intercept_bracket(v: float, a: float, lo: float, hi: float, J: float, t_rel: float) -> tuple[float, float]:
    """lam values whose maneuvers apply full effort (down, up) for t_rel seconds from the family start."""
    tr = max(t_rel, 0.0)
    lam_lo = -max(-a + J * tr - u_min(-v, -a, -lo, J), 0.0)
    lam_hi = max(a + J * tr - u_min(v, a, hi, J), 0.0)
    return lam_lo, lam_hi


# --------------------------------------------------------------------------- closed forms


@kernel
def norm_consts(p: float, v: float, a: float, J: float) -> tuple[float, float]:
    """(X, C0) of the normalised state."""
    return a * a / 2.0 - J * v, J * J * p + a * (a * a / 3.0 - J * v)


@kernel
def g_of_u(X: float, C0: float, L: float, hi: float, u: float) -> float:
    """G (= J^2 P) of the normalised member with first push u (any regime)."""
    if u <= hi:
        A1, h = u, 0.0
        base = C0 - X * u
        D = u * u - X
    else:
        A1, h = hi, u - hi
        base = C0 - X * hi + h * (0.5 * hi * hi - X + 0.5 * hi * h)
        D = hi * hi + hi * h - X
    L2 = L * L
    if D <= L2:
        d = D if D > 0.0 else 0.0
        return base + (d * math.sqrt(d) + A1 * d)
    E = D - L2
    return base + (L2 * L + A1 * L2 + E * (A1 + 1.5 * L + E / (2.0 * L)))


@kernel
def dg_du(X: float, C0: float, L: float, hi: float, u: float) -> float:
    """dG/du of the normalised member with first push u (any regime)."""
    A1 = min(u, hi)
    h = u - A1
    D = A1 * A1 + A1 * h - X
    L2 = L * L
    E = D - L2
    m = math.sqrt(D) if D > 0.0 else 0.0
    # u <= hi: d/du [C0 - X u + Y(u^2 - X, u)];  u > hi: d/dh [base(h) + Y(hi^2 + hi h - X, hi)]
    if u <= hi:
        if D <= L2:
            return 3.0 * u * (u + m) - 2.0 * X
        return L2 - X + E + 2.0 * u * (u + 1.5 * L + E / L)
    if D <= L2:
        return 0.5 * hi * hi - X + hi * h + hi * (1.5 * m + hi)
    return 0.5 * hi * hi - X + hi * h + hi * (hi + 1.5 * L + E / L)


@kernel
def r1_fdf(w: float, X: float, C0: float) -> tuple[float, float]:
    """R1 (u <= hi, D <= L^2): (w G, d(w G)/dw) with w = u + sqrt(u^2 - X); same sign as G for w > 0.

    w^4/4 - X w^2 + C0 w - X^2/4 = w G."""
    w2 = w * w
    return w2 * (0.25 * w2 - X) + C0 * w - 0.25 * X * X, w * (w2 - 2.0 * X) + C0


@kernel
def r2_fdf(u: float, X: float, C0: float, L: float) -> tuple[float, float]:
    """R2 (u <= hi, D >= L^2): (G, dG/du), a quartic in u."""
    L2 = L * L
    E = u * u - X - L2
    uL = u + 1.5 * L
    G = C0 - X * u + L2 * L + u * L2 + E * (uL + E / (2.0 * L))
    dG = L2 - X + E + 2.0 * u * (uL + E / L)
    return G, dG


@kernel
def r3_fdf(m: float, X: float, C0: float, hi: float) -> tuple[float, float]:
    """R3 (u >= hi, D <= L^2): (G, dG/dm), a quartic in m = sqrt(D)."""
    h = (m * m - (hi * hi - X)) / hi
    k = 0.5 * hi * hi - X
    G = C0 - X * hi + h * (k + 0.5 * hi * h) + m * m * (m + hi)
    dG = (k + hi * h) * (2.0 * m / hi) + m * (3.0 * m + 2.0 * hi)
    return G, dG


@kernel
def r4_fdf(h: float, X: float, C0: float, L: float, hi: float) -> tuple[float, float]:
    """R4 (u >= hi, D >= L^2): (G, dG/dh), a quadratic in h."""
    L2 = L * L
    E = hi * hi + hi * h - X - L2
    hL = hi + 1.5 * L
    G = C0 - X * hi + h * (0.5 * hi * hi - X + 0.5 * hi * h) + L2 * L + hi * L2 + E * (hL + E / (2.0 * L))
    dG = 0.5 * hi * hi - X + hi * h + hi * (hL + E / L)
    return G, dG


@kernel
def r4_coeffs(X: float, C0: float, L: float, hi: float) -> tuple[float, float, float]:
    """R4 as alpha h^2 + beta h + gamma (the same polynomial as :func:`r4_fdf`)."""
    L2 = L * L
    e0 = hi * hi - X - L2
    hL = hi + 1.5 * L
    alpha = 0.5 * hi + hi * hi / (2.0 * L)
    beta = 0.5 * hi * hi - X + hi * hL + e0 * hi / L
    gamma = C0 - X * hi + L2 * L + hi * L2 + e0 * (hL + e0 / (2.0 * L))
    return alpha, beta, gamma


# --------------------------------------------------------------------------- position at t and its slope
#
# q(t; lam) along the family and its slope in lam. With switch times S_k (cumulative ends of the
# five arcs) and the jerk steps dj_k = (J, J, -J, -J, J) at them (normalised side), a change of the
# first push moves the switch times only, so dq(t)/du = sum over S_k < t of
# dj_k * dS_k/du * (t - S_k)^2 / 2. On both sides df/dlam = dq_n/du of the normalised problem.


@kernel
def pos_slope_n(al: float, t: float, vn: float, an: float, pn: float, L: float, hin: float, J: float, um: float,
                X: float) -> tuple[float, float]:
    """(q, dq/du) at time t of the normalised member with first push u = um + al (side fixed).

    Jerk J(1 - H(t-S1) - H(t-S2) + H(t-S3) + H(t-S4) - H(t-S5)) with the switch times S_k; the
    position is taken at min(t, S5) (rest after the end), so the S5 term drops out of both.
    """
    u = um + al
    A1 = min(u, hin)
    h = u - A1
    if vn + an * abs(an) / (2.0 * J) >= 0.0:
        D = A1 * A1 + A1 * h - X
    else:
        D = d_from_push(vn, an, hin, J, u, al)
    m = math.sqrt(D) if D > 0.0 else 0.0
    sat = m > L
    me = L if sat else m
    S1 = max((A1 - an) / J, 0.0)
    S2 = S1 + h / J
    S3 = S2 + (A1 + me) / J
    S4 = S3 + ((D - L * L) / (J * L) if sat else 0.0)
    te = min(t, S4 + me / J)
    d1 = max(te - S1, 0.0)
    d2 = max(te - S2, 0.0)
    d3 = max(te - S3, 0.0)
    d4 = max(te - S4, 0.0)
    q = pn + te * (vn + te * (an / 2.0 + te * J / 6.0)) + J / 6.0 * (
        d3 * d3 * d3 + d4 * d4 * d4 - d1 * d1 * d1 - d2 * d2 * d2)
    if u < hin:
        dS1 = 1.0 / J
        dD = 2.0 * A1
    else:
        dS1 = 0.0
        dD = A1
    dS2 = 1.0 / J
    dm = 0.0 if (sat or m <= 0.0) else dD / (2.0 * max(m, 1e-300))
    dS3 = dS2 + (dS1 * J + dm) / J
    dS4 = dS3 + (dD / (J * L) if sat else 0.0)
    slope = 0.5 * J * (dS1 * d1 * d1 + dS2 * d2 * d2 - dS3 * d3 * d3 - dS4 * d4 * d4)
    return q, slope
