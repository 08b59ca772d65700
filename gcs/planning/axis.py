"""One axis: time-optimal to-rest maneuvers, reachable sets, interception, extrema.

The axis is a triple integrator ``q''' = j`` with ``|j| <= j_max`` and
``a_lo <= q'' <= a_hi`` (``a_lo < 0 < a_hi``), no velocity bound (paper
Section III and IV; Hehn & D'Andrea 2011).

How it is solved
----------------
An initial acceleration outside the bounds is first brought back to the
violated bound with full jerk (Ruckig's convention). From there every
candidate optimal maneuver ends at rest with the bang-singular jerk sequence
``s*J, 0, -s*J, 0, s*J`` (``s = +-1``; zero-length arcs allowed). These
candidates form one family with a scalar parameter ``lam``:

* ``lam >= 0``: ``s = +1``, first arc pushes the acceleration up to
  ``A1 = min(u, a_hi)`` and holds it for ``(u - A1)/J``, where
  ``u = u_min + lam`` ("jerk-time" spent on the first push);
* ``lam < 0``: the mirror image with ``s = -1`` and ``u = u_min + |lam|``;

after which the second part (``-s*J``, hold at the opposite bound if
reached, ``s*J``) is fixed by the end velocity being zero. ``u_min`` is the
smallest push for which that second part exists; the two halves meet at
``lam = 0`` in the same maneuver. The final position ``P(lam)`` grows
strictly with ``lam``, so the to-rest problem is a safeguarded 1-D root-find
``P(lam) = q_f`` (regula falsi, Illinois variant, with bisection fallback),
and interception is the same root-find on ``q(t_hat; lam) = q_hat``: the
paper's Section IV-C result that the optimal interception maneuver is the
to-rest maneuver to some ``q_f``, with one root-find instead of two nested
ones. The reachable interval at ``t_hat`` is the family's two limits (full
effort up to ``t_hat``), in closed form.

Fast paths
----------
The to-rest root is found per saturation regime in closed form (see the
"closed forms" section below: the final position is a quartic or quadratic
in a regime variable, the regime is read off the sign of P at the regime
boundaries, and a safeguarded Newton iteration finishes it); the scalar path
then polishes with one Newton step on the arc-by-arc end position, and both
paths fall back to the reference solver if the end residual is ever off.
Interception uses Newton on ``q(t_hat; lam)`` with its slope in closed form
(switch-time sensitivities). Rounding is handled explicitly where the problem
is ill-conditioned: where ``P(0)`` or ``q(t_hat; 0)`` is within rounding of
the target, lam = 0 (P can be flat there, and the duration goes like
sqrt(lam)); where the target is within rounding of a reach limit, the limit
(full effort); and the second part's ``A2^2`` is formed as a multiple of lam
where the shortest member ends exactly at a = 0, so that no sqrt(eps) error
enters the arcs.

The generic formulas are written once, against a tiny ``ops`` namespace, and
run on Python floats and on numpy arrays (batches, no per-problem Python
loop). The fast paths duplicate a few of them in plain Python
(``*_s`` functions, bit for bit the same arithmetic) and keep the generic
ones and the Illinois solver as the reference; tests/test_axis_regimes.py
checks one against the other.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

__all__ = [
    "AxisManeuver",
    "to_rest",
    "to_rest_duration",
    "reachable_interval",
    "intercept",
    "intercept_batch",
]

_MAX_ITER = 200  # hard cap on every iterative loop: nothing may loop forever
_LAM_TOL = 1e-15  # absolute tolerance on lam, relative to the acceleration span a_hi - a_lo


# --------------------------------------------------------------------------- ops


class _ScalarOps:
    """Python-float backend."""

    @staticmethod
    def where(c: bool, x: float, y: float) -> float:
        return x if c else y

    @staticmethod
    def sqrt(x: float) -> float:
        return math.sqrt(x) if x > 0.0 else 0.0

    minimum = staticmethod(min)
    maximum = staticmethod(max)
    abs = staticmethod(abs)


class _ArrayOps:
    """numpy backend (elementwise, broadcasting)."""

    where = staticmethod(np.where)

    @staticmethod
    def sqrt(x: np.ndarray) -> np.ndarray:
        return np.sqrt(np.maximum(x, 0.0))

    minimum = staticmethod(np.minimum)
    maximum = staticmethod(np.maximum)
    abs = staticmethod(np.abs)


_S = _ScalarOps()
_A = _ArrayOps()


# --------------------------------------------------------------------------- family


def _pre_arc(v: Any, a: Any, lo: Any, hi: Any, J: Any, ops: Any) -> tuple[Any, Any, Any]:
    """Bring an out-of-bound acceleration back to the violated bound: (T0 [s], j0 [m/s^3], a after)."""
    above = a > hi
    below = a < lo
    T0 = ops.where(above, (a - hi) / J, ops.where(below, (lo - a) / J, 0.0 * a))
    j0 = ops.where(above, -J, ops.where(below, J, 0.0 * J))
    a1 = ops.where(above, hi, ops.where(below, lo, a))
    return T0, j0, a1


def _advance(p: Any, v: Any, a: Any, j: Any, T: Any) -> tuple[Any, Any, Any]:
    """State after constant jerk j for T seconds."""
    return (p + T * (v + T * (a / 2.0 + T * j / 6.0)),
            v + T * (a + T * j / 2.0),
            a + j * T)


def _u_min(v: Any, a: Any, hi: Any, J: Any, ops: Any) -> Any:
    """Smallest first push (jerk-time, m/s^2) for which an up-first maneuver can end at rest.

    In normalised coordinates (the first arc pushes the acceleration up).
    """
    vza = v + a * ops.abs(a) / (2.0 * J)  # velocity once a is brought to zero at once
    X = a * a / 2.0 - J * v
    r = ops.sqrt(X)
    hi_safe = ops.maximum(hi, 1e-300)
    sat = hi + (X - hi * hi) / hi_safe
    return ops.where(vza >= 0.0, a, ops.where(r <= hi, r, sat))


def _d_from_push(v: Any, a: Any, hi: Any, J: Any, u: Any, al: Any, ops: Any) -> Any:
    """D = A2^2 of the member with first push u = u_min + al, where u_min ends exactly at rest
    with a = 0 (v + a|a|/(2J) < 0). Written as a multiple of al, so that D is 0 at al = 0
    exactly: through the sqrt, rounding of order eps in D would become sqrt(eps) in the arcs."""
    X = a * a / 2.0 - J * v
    r = ops.sqrt(X)
    return ops.where(r <= hi, ops.where(u <= hi, al * (u + r), r * (hi - r) + hi * al), hi * al)


def _family_arcs(v: Any, a: Any, lo: Any, hi: Any, J: Any, lam: Any, ops: Any) -> tuple:
    """Arc durations of the family member ``lam`` from an in-bound state (v, a).

    Returns (s, T1, T2, T3, T4, T5): jerks are s*J, 0, -s*J, 0, s*J.
    """
    s = ops.where(lam >= 0.0, 1.0, -1.0)
    vn = s * v
    an = s * a
    lon = ops.where(lam >= 0.0, lo, -hi)
    hin = ops.where(lam >= 0.0, hi, -lo)
    al = ops.abs(lam)
    u = _u_min(vn, an, hin, J, ops) + al
    A1 = ops.minimum(u, hin)
    T1 = ops.maximum((A1 - an) / J, 0.0 * J)
    T2 = (u - A1) / J
    v1 = vn + (A1 * A1 - an * an) / (2.0 * J) + A1 * T2
    D = ops.where(vn + an * ops.abs(an) / (2.0 * J) >= 0.0, ops.maximum(A1 * A1 / 2.0 + J * v1, 0.0 * J),
                  _d_from_push(vn, an, hin, J, u, al, ops))
    A2f = -ops.sqrt(D)
    sat = A2f < lon
    A2 = ops.where(sat, lon, A2f)
    T4 = ops.where(sat, (D - lon * lon) / (J * (-lon)), 0.0 * J)
    T3 = ops.maximum((A1 - A2) / J, 0.0 * J)
    T5 = ops.maximum(-A2 / J, 0.0 * J)
    return s, T1, T2, T3, T4, T5


def _end_position(p: Any, v: Any, a: Any, s: Any, J: Any, T: Sequence[Any]) -> Any:
    """Final position after the five family arcs."""
    jerks = (s * J, 0.0 * J, -s * J, 0.0 * J, s * J)
    for j, Ti in zip(jerks, T):
        p, v, a = _advance(p, v, a, j, Ti)
    return p


def _end_position_sw(p: Any, v: Any, a: Any, s: Any, J: Any, T: Sequence[Any]) -> Any:
    """(final position, size of the cancelling terms) from the switch times: q = p + v S + a S^2/2
    + sum of the jerk steps dj_k (S - S_k)^3 / 6 (fewer operations than :func:`_end_position`;
    for residual checks)."""
    S1 = T[0]
    S2 = S1 + T[1]
    S3 = S2 + T[2]
    S4 = S3 + T[3]
    S = S4 + T[4]
    d1, d2, d3, d4 = S - S1, S - S2, S - S3, S - S4
    sJ6 = s * J / 6.0
    S3J = S * S * S * J
    return (p + S * (v + S * (a / 2.0 + S * sJ6)) + sJ6 * (d3 * d3 * d3 + d4 * d4 * d4 - d1 * d1 * d1 - d2 * d2 * d2),
            S * abs(v) + S * S * abs(a) + S3J)


def _position_at(p: Any, v: Any, a: Any, s: Any, J: Any, T: Sequence[Any], t: Any, ops: Any) -> Any:
    """Position at time t (from the family's start) along the five arcs; rest after the end."""
    jerks = (s * J, 0.0 * J, -s * J, 0.0 * J, s * J)
    start = 0.0 * t
    for j, Ti in zip(jerks, T):
        dt = ops.minimum(ops.maximum(t - start, 0.0 * t), Ti)
        p, v, a = _advance(p, v, a, j, dt)
        start = start + Ti
    return p


# --------------------------------------------------------------------------- closed forms (fast path)
#
# In the family's normalised coordinates (first push up, s = +1; state (p, v, a) relative to the
# target, lo <= a <= hi, L = -lo), with
#
#     X = a^2/2 - J v,        C0 = J^2 p + a^3/3 - J v a,
#
# the member with first push u (A1 = min(u, hi) held for h = u - A1, in jerk-time m/s^2) has
# D = A1^2 + A1 h - X (= A2^2 while the opposite bound is not reached) and final position
# P = G / J^2, where
#
#     G = C0 - X A1 + (A1^2/2 - X) h + A1 h^2/2 + Y,
#     Y = D^(3/2) + A1 D                                          if D <= L^2,
#     Y = L^3 + A1 L^2 + E (A1 + 3L/2) + E^2/(2L),  E = D - L^2    otherwise.
#
# Per saturation regime this is a polynomial in a suitable variable:
#   R1  u <= hi, D <= L^2:  w^4 - 4X w^2 + 4 C0 w - X^2 = 0 (= 4 w G) in w = u + sqrt(D);
#   R2  u <= hi, D >= L^2:  a quartic in u;
#   R3  u >= hi, D <= L^2:  a quartic in m = sqrt(D) (h = (m^2 - hi^2 + X)/hi);
#   R4  u >= hi, D >= L^2:  a quadratic in h (closed form).
# The regime is read off the sign of G at the regime boundaries u = hi, D = L^2 (closed forms);
# inside it a safeguarded Newton iteration from the secant point converges in a few steps.
# The regime polynomials below are plain arithmetic and serve floats and arrays alike; the
# generic ``_family_arcs``/``_end_position`` and the Illinois solver remain as the reference
# (tests/test_axis_regimes.py checks the fast paths against them).


def _r1_fdf(w: Any, X: Any, C0: Any) -> tuple[Any, Any]:
    """R1: (w G, d(w G)/dw) with w = u + sqrt(u^2 - X); same sign as G for w > 0."""
    w2 = w * w
    return w2 * (0.25 * w2 - X) + C0 * w - 0.25 * X * X, w * (w2 - 2.0 * X) + C0


def _r2_fdf(u: Any, X: Any, C0: Any, L: Any) -> tuple[Any, Any]:
    """R2: (G, dG/du), first push below hi, opposite bound reached."""
    L2 = L * L
    E = u * u - X - L2
    uL = u + 1.5 * L
    G = C0 - X * u + L2 * L + u * L2 + E * (uL + E / (2.0 * L))
    dG = L2 - X + E + 2.0 * u * (uL + E / L)
    return G, dG


def _r3_fdf(m: Any, X: Any, C0: Any, hi: Any) -> tuple[Any, Any]:
    """R3: (G, dG/dm), first push held at hi, opposite bound not reached; m = sqrt(D)."""
    h = (m * m - (hi * hi - X)) / hi
    k = 0.5 * hi * hi - X
    G = C0 - X * hi + h * (k + 0.5 * hi * h) + m * m * (m + hi)
    dG = (k + hi * h) * (2.0 * m / hi) + m * (3.0 * m + 2.0 * hi)
    return G, dG


def _r4_fdf(h: Any, X: Any, C0: Any, L: Any, hi: Any) -> tuple[Any, Any]:
    """R4: (G, dG/dh), first push held at hi, opposite bound reached."""
    L2 = L * L
    E = hi * hi + hi * h - X - L2
    hL = hi + 1.5 * L
    G = C0 - X * hi + h * (0.5 * hi * hi - X + 0.5 * hi * h) + L2 * L + hi * L2 + E * (hL + E / (2.0 * L))
    dG = 0.5 * hi * hi - X + hi * h + hi * (hL + E / L)
    return G, dG


def _r4_coeffs(X: Any, C0: Any, L: Any, hi: Any) -> tuple[Any, Any, Any]:
    """R4 as alpha h^2 + beta h + gamma (the same polynomial as :func:`_r4_fdf`)."""
    L2 = L * L
    e0 = hi * hi - X - L2
    hL = hi + 1.5 * L
    alpha = 0.5 * hi + hi * hi / (2.0 * L)
    beta = 0.5 * hi * hi - X + hi * hL + e0 * hi / L
    gamma = C0 - X * hi + L2 * L + hi * L2 + e0 * (hL + e0 / (2.0 * L))
    return alpha, beta, gamma


def _g_free_s(D: float, A1: float) -> float:
    d = D if D > 0.0 else 0.0
    return d * math.sqrt(d) + A1 * d


def _g_s(X: float, C0: float, L: float, hi: float, u: float) -> float:
    """G (= J^2 P) of the normalised member with first push u (scalar, any regime)."""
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
        return base + _g_free_s(D, A1)  # same association as _g_a
    E = D - L2
    return base + (L2 * L + A1 * L2 + E * (A1 + 1.5 * L + E / (2.0 * L)))


def _dg_du(X: Any, C0: Any, L: Any, hi: Any, u: Any, ops: Any) -> Any:
    """dG/du of the normalised member with first push u (any regime; floats or arrays)."""
    A1 = ops.minimum(u, hi)
    h = u - A1
    D = A1 * A1 + A1 * h - X
    L2 = L * L
    E = D - L2
    m = ops.sqrt(D)
    free = D <= L2
    # u <= hi: d/du [C0 - X u + Y(u^2 - X, u)];  u > hi: d/dh [base(h) + Y(hi^2 + hi h - X, hi)]
    low = ops.where(free, 3.0 * u * (u + m) - 2.0 * X,
                    L2 - X + E + 2.0 * u * (u + 1.5 * L + E / L))
    high = ops.where(free, 0.5 * hi * hi - X + hi * h + hi * (1.5 * m + hi),
                     0.5 * hi * hi - X + hi * h + hi * (hi + 1.5 * L + E / L))
    return ops.where(u <= hi, low, high)


def _polish_lam_s(p: float, v: float, a: float, lo: float, hi: float, J: float, lam: float,
                  res: float) -> float:
    """One Newton step on the arc-by-arc final position (residual res at lam), slope in closed form.

    The closed forms lose digits where J^2 p dominates G; the arc-by-arc position does not.
    """
    if lam >= 0.0:
        vn, an, pn, lon, hin = v, a, p, lo, hi
    else:
        vn, an, pn, lon, hin = -v, -a, -p, -hi, -lo
    um = _u_min_s(vn, an, hin, J)
    X, C0 = _norm_consts(pn, vn, an, J)
    dG = _dg_du(X, C0, -lon, hin, um + abs(lam), _S)
    if not dG > 0.0:
        return lam
    return lam - res * J * J / dG


def _u_min_s(v: float, a: float, hi: float, J: float) -> float:
    """Scalar :func:`_u_min` (same arithmetic)."""
    if v + a * abs(a) / (2.0 * J) >= 0.0:
        return a
    X = a * a / 2.0 - J * v
    r = math.sqrt(X) if X > 0.0 else 0.0
    if r <= hi:
        return r
    return hi + (X - hi * hi) / max(hi, 1e-300)


def _newton_s(fdf: Any, xl: float, xh: float, fl: float, fh: float, tol: float,
              x0: float | None = None, ftol: float = 0.0) -> float:
    """Root of F, increasing on [xl, xh] with F(xl) <= 0 <= F(xh): Newton from the secant point,
    bisection whenever a step would leave the (shrinking) bracket; at most _MAX_ITER steps."""
    if fl >= 0.0:
        return xl
    if fh <= 0.0:
        return xh
    x = xl - fl * (xh - xl) / (fh - fl) if x0 is None else x0
    if not xl < x < xh:
        x = 0.5 * (xl + xh)
    f_prev = math.inf
    for _ in range(_MAX_ITER):
        f, df = fdf(x)
        if f < 0.0:
            xl = x
        elif f > 0.0:
            xh = x
        else:
            return x
        af = abs(f)
        if af <= ftol:  # at the rounding level of f: further steps would only chase noise
            return x
        stalled = af > 0.5 * f_prev  # Newton not converging here: bisect instead
        f_prev = af
        if df > 0.0 and not stalled:
            step = f / df
            if abs(step) <= 1e-13 * abs(x) + tol:  # quadratic convergence: the error left is ~step^2
                return x - step
            xn = x - step
            if not xl < xn < xh:
                xn = 0.5 * (xl + xh)
        else:
            xn = 0.5 * (xl + xh)
        if xh - xl <= 4e-16 * max(abs(xl), abs(xh)) + tol:
            return xn
        x = xn
    return x


def _root_u_s(X: float, C0: float, L: float, hi: float, um: float, G0: float, tol: float) -> float:
    """First push u >= um of the normalised member with G(u) = 0, given G(um) = G0 < 0."""
    L2 = L * L
    if um < hi:
        Ghi = _g_s(X, C0, L, hi, hi)
        if Ghi >= 0.0:  # A1 = u; D = u^2 - X >= L^2 for |u| >= us (u < 0 only when X <= 0)
            XL = X + L2
            us = math.sqrt(XL) if XL > 0.0 else 0.0
            if XL <= 0.0 or um >= us:
                return _newton_s(lambda x: _r2_fdf(x, X, C0, L), um, hi, G0, Ghi, tol)
            ul, Gl = um, G0
            if um < -us:
                Gs = C0 + X * us + L2 * L - us * L2
                if Gs >= 0.0:
                    return _newton_s(lambda x: _r2_fdf(x, X, C0, L), um, -us, G0, Gs, tol)
                ul, Gl = -us, Gs
            if us < hi:
                Gs = C0 - X * us + L2 * L + us * L2
                if Gs < 0.0:
                    return _newton_s(lambda x: _r2_fdf(x, X, C0, L), us, hi, Gs, Ghi, tol)
                ur, Gr = us, Gs
            else:
                ur, Gr = hi, Ghi
            d = ul * ul - X
            wl = ul + (math.sqrt(d) if d > 0.0 else 0.0)
            d = ur * ur - X
            wr = ur + (math.sqrt(d) if d > 0.0 else 0.0)
            w = _newton_s(lambda x: _r1_fdf(x, X, C0), wl, wr, Gl, Gr, tol)
            return max(0.5 * (w + X / w), ul) if w > 0.0 else ul
        hl, Gl = 0.0, Ghi
    else:
        hl, Gl = um - hi, G0
    c = hi * hi - X
    hs = (L2 - c) / hi  # D = L^2
    if hs > hl:
        Gs = C0 - X * hi + hs * (0.5 * hi * hi - X + 0.5 * hi * hs) + L2 * L + hi * L2
        if Gs >= 0.0:
            d = c + hi * hl
            ml = math.sqrt(d) if d > 0.0 else 0.0
            m = _newton_s(lambda x: _r3_fdf(x, X, C0, hi), ml, L, Gl, Gs, tol)
            return hi + max((m * m - c) / hi, hl)
        hl = hs
    alpha, beta, gamma = _r4_coeffs(X, C0, L, hi)
    disc = beta * beta - 4.0 * alpha * gamma
    r = math.sqrt(disc) if disc > 0.0 else 0.0
    h = -2.0 * gamma / (beta + r) if beta > 0.0 else (r - beta) / (2.0 * alpha)
    G, dG = _r4_fdf(h, X, C0, L, hi)  # one polishing Newton step on the unexpanded form
    if dG > 0.0:
        h -= G / dG
    return hi + max(h, hl)


def _norm_consts(p: Any, v: Any, a: Any, J: Any) -> tuple[Any, Any]:
    """(X, C0) of the normalised state."""
    return a * a / 2.0 - J * v, J * J * p + a * (a * a / 3.0 - J * v)


def _g_noise(ps: Any, v: Any, a: Any, J: Any, X: Any, um: Any) -> Any:
    """Rounding-noise level of G at lam = 0 (ps: magnitude of the positions subtracted into p).

    Where |G(lam = 0)| is below it, lam = 0 is taken as the root: P can be flat there (a start
    on the final-arc switching curve, or at an acceleration bound), where the root in lam is
    ill-conditioned but lam = 0, the shortest member, is the answer.
    """
    d = um * um + abs(X)
    return 1e-15 * (J * J * ps + abs(a) * (a * a + J * abs(v)) + d * (d ** 0.5 + abs(um)))


def _to_rest_lam_s(p: float, v: float, a: float, lo: float, hi: float, J: float,
                   ps: float = 0.0) -> float:
    """lam of the to-rest maneuver from relative position p (target at 0), closed-form regimes.

    ps: magnitude of the positions whose difference is p (sets the noise level of lam = 0).
    """
    tol = 1e-16 * (hi - lo)
    um = _u_min_s(v, a, hi, J)
    X, C0 = _norm_consts(p, v, a, J)
    G0 = _g_s(X, C0, -lo, hi, um)
    if abs(G0) <= _g_noise(ps + abs(p), v, a, J, X, um):
        return 0.0
    if G0 < 0.0:
        u = _root_u_s(X, C0, -lo, hi, um, G0, tol)
        return max(u - um, 0.0)
    um = _u_min_s(-v, -a, -lo, J)
    X, C0 = _norm_consts(-p, -v, -a, J)
    G0 = _g_s(X, C0, hi, -lo, um)
    if G0 >= 0.0:
        return 0.0
    u = _root_u_s(X, C0, hi, -lo, um, G0, tol)
    return -max(u - um, 0.0)


def _d_from_push_s(v: float, a: float, hi: float, J: float, u: float, al: float) -> float:
    """Scalar :func:`_d_from_push` (same arithmetic)."""
    X = a * a / 2.0 - J * v
    r = math.sqrt(X) if X > 0.0 else 0.0
    if r <= hi:
        return al * (u + r) if u <= hi else r * (hi - r) + hi * al
    return hi * al


def _family_arcs_s(v: float, a: float, lo: float, hi: float, J: float, lam: float) -> tuple:
    """Scalar :func:`_family_arcs` in plain Python (same arithmetic, same results)."""
    if lam >= 0.0:
        s, vn, an, lon, hin, al = 1.0, v, a, lo, hi, lam
    else:
        s, vn, an, lon, hin, al = -1.0, -v, -a, -hi, -lo, -lam
    u = _u_min_s(vn, an, hin, J) + al
    A1 = hin if hin < u else u  # min(u, hin), max(x, 0.0) below: written out, same results
    T1 = (A1 - an) / J
    if 0.0 > T1:
        T1 = 0.0
    T2 = (u - A1) / J
    if vn + an * abs(an) / (2.0 * J) >= 0.0:
        v1 = vn + (A1 * A1 - an * an) / (2.0 * J) + A1 * T2
        D = A1 * A1 / 2.0 + J * v1
        if 0.0 > D:
            D = 0.0
    else:
        D = _d_from_push_s(vn, an, hin, J, u, al)
    A2 = -math.sqrt(D) if D > 0.0 else 0.0
    if A2 < lon:
        T4 = (D - lon * lon) / (J * (-lon))
        A2 = lon
    else:
        T4 = 0.0
    T3 = (A1 - A2) / J
    if 0.0 > T3:
        T3 = 0.0
    T5 = -A2 / J
    if 0.0 > T5:
        T5 = 0.0
    return s, T1, T2, T3, T4, T5


def _end_position_s(p: float, v: float, a: float, s: float, J: float, T: Sequence[float]) -> float:
    """Scalar :func:`_end_position` in plain Python (unrolled, same arithmetic)."""
    j = s * J
    T1, T2, T3, T4, T5 = T
    p, v, a = p + T1 * (v + T1 * (a / 2.0 + T1 * j / 6.0)), v + T1 * (a + T1 * j / 2.0), a + j * T1
    p, v = p + T2 * (v + T2 * (a / 2.0 + T2 * 0.0 / 6.0)), v + T2 * (a + T2 * 0.0 / 2.0)
    p, v, a = p + T3 * (v + T3 * (a / 2.0 + T3 * -j / 6.0)), v + T3 * (a + T3 * -j / 2.0), a - j * T3
    p, v = p + T4 * (v + T4 * (a / 2.0 + T4 * 0.0 / 6.0)), v + T4 * (a + T4 * 0.0 / 2.0)
    return p + T5 * (v + T5 * (a / 2.0 + T5 * j / 6.0))


def _g_a(X: np.ndarray, C0: np.ndarray, L: np.ndarray, hi: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Vectorised :func:`_g_s` (same arithmetic)."""
    A1 = np.minimum(u, hi)
    h = u - A1
    base = C0 - X * A1 + h * (0.5 * A1 * A1 - X + 0.5 * A1 * h)
    D = A1 * A1 + A1 * h - X
    L2 = L * L
    E = D - L2
    d = np.maximum(D, 0.0)
    return base + np.where(D <= L2, d * np.sqrt(d) + A1 * d,
                           L2 * L + A1 * L2 + E * (A1 + 1.5 * L + E / (2.0 * L)))


def _newton_a(fdf: Any, prm: list, xl: np.ndarray, xh: np.ndarray, fl: np.ndarray, fh: np.ndarray,
              tol: np.ndarray, ftol: Any = 0.0) -> np.ndarray:
    """Vectorised :func:`_newton_s` (``fdf(x, *prm)``); iterates only on the unconverged elements."""
    n = xl.shape[0]
    out = np.where(fl >= 0.0, xl, xh)
    act = np.flatnonzero((fl < 0.0) & (fh > 0.0))
    if act.size == 0:
        return out
    ftol = np.broadcast_to(np.asarray(ftol, dtype=float), xl.shape)
    if act.size < n:
        xl, xh, fl, fh, tol, ftol = xl[act], xh[act], fl[act], fh[act], tol[act], ftol[act]
        prm = [q[act] for q in prm]
    x = xl - fl * (xh - xl) / (fh - fl)
    x = np.where((xl < x) & (x < xh), x, 0.5 * (xl + xh))
    f_prev = np.full(x.shape, np.inf)
    for _ in range(_MAX_ITER):
        f, df = fdf(x, *prm)
        neg = f < 0.0
        xl = np.where(neg, x, xl)
        xh = np.where(neg, xh, x)
        step = f / df  # callers run under np.errstate(all="ignore")
        xn = x - step
        af = np.abs(f)
        ok = (df > 0.0) & (af <= 0.5 * f_prev)  # else Newton is not converging here: bisect
        f_prev = af
        conv = (ok & (np.abs(step) <= 1e-13 * np.abs(x) + tol)) | (af <= ftol)
        bis = ~(conv | (ok & (xl < xn) & (xn < xh)))
        if bis.any():
            xn = np.where(bis, 0.5 * (xl + xh), xn)
            conv |= bis & (xh - xl <= 4e-16 * np.maximum(np.abs(xl), np.abs(xh)) + tol)
        if conv.any():
            out[act[conv]] = xn[conv]
            keep = ~conv
            act = act[keep]
            if act.size == 0:
                return out
            x, xl, xh, tol, ftol, f_prev = xn[keep], xl[keep], xh[keep], tol[keep], ftol[keep], f_prev[keep]
            prm = [q[keep] for q in prm]
        else:
            x = xn
    out[act] = x
    return out


def _rmix_fdf(x, code, X, C0, L, hi):
    """R1 (code 1, x = w), R2 (code 2, x = u) or R3 (code 3, x = m) per element: one Newton
    loop for all three (numpy's per-call overhead dominates on these small subsets)."""
    f1, d1 = _r1_fdf(x, X, C0)
    f2, d2 = _r2_fdf(x, X, C0, L)
    f3, d3 = _r3_fdf(x, X, C0, hi)
    c1, c3 = code == 1, code == 3
    return np.where(c1, f1, np.where(c3, f3, f2)), np.where(c1, d1, np.where(c3, d3, d2))


def _root_u_a(X, C0, L, hi, um, Gl, tol):
    """Vectorised :func:`_root_u_s` (all elements have Gl = G(um) < 0); run under np.errstate."""
    L2 = L * L
    Ghi = _g_a(X, C0, L, hi, hi)
    inA = (um < hi) & (Ghi >= 0.0)
    # ---- A1 = hi: R4 in closed form on the whole array (cheaper than gathering)
    below = um < hi
    hl = np.where(below, 0.0, um - hi)
    c = hi * hi - X
    hs = (L2 - c) / hi  # D = L^2
    Gs = C0 - X * hi + hs * (0.5 * hi * hi - X + 0.5 * hi * hs) + L2 * L + hi * L2
    has = hs > hl
    alpha, beta, gamma = _r4_coeffs(X, C0, L, hi)
    r = np.sqrt(np.maximum(beta * beta - 4.0 * alpha * gamma, 0.0))
    h = np.where(beta > 0.0, -2.0 * gamma / (beta + r), (r - beta) / (2.0 * alpha))
    G, dG = _r4_fdf(h, X, C0, L, hi)  # one polishing Newton step on the unexpanded form
    h = np.where(dG > 0.0, h - G / dG, h)
    u = hi + np.maximum(h, np.where(has, hs, hl))
    # ---- the Newton regimes, gathered: (indices, code, xl, xh, fl, fh, extra for recovering u)
    parts = []
    ia = np.flatnonzero(inA)
    if ia.size:  # A1 = u: R2 where D >= L^2 on the bracket, else R1
        Xa, Ca, La, ha, uma, Gla, Gha, L2a = X[ia], C0[ia], L[ia], hi[ia], um[ia], Gl[ia], Ghi[ia], L2[ia]
        XL = Xa + L2a
        us = np.sqrt(np.maximum(XL, 0.0))
        all2 = (XL <= 0.0) | (uma >= us)
        lft = ~all2 & (uma < -us)
        Gneg = Ca + Xa * us + L2a * La - us * L2a
        Gpos = Ca - Xa * us + L2a * La + us * L2a
        left2 = lft & (Gneg >= 0.0)
        ul = np.where(lft, -us, uma)
        Gl1 = np.where(lft, Gneg, Gla)
        right = ~all2 & ~left2 & (us < ha)
        right2 = right & (Gpos < 0.0)
        r2 = all2 | left2 | right2
        j = np.flatnonzero(r2)
        if j.size:
            parts.append((ia[j], 2, np.where(right2, us, uma)[j], np.where(left2, -us, ha)[j],
                          np.where(right2, Gpos, Gla)[j], np.where(left2, Gneg, Gha)[j], None))
        j = np.flatnonzero(~r2)
        if j.size:
            ur = np.where(right, us, ha)[j]
            ulj, Xj = ul[j], Xa[j]
            wl = ulj + np.sqrt(np.maximum(ulj * ulj - Xj, 0.0))
            wr = ur + np.sqrt(np.maximum(ur * ur - Xj, 0.0))
            parts.append((ia[j], 1, wl, wr, Gl1[j], np.where(right, Gpos, Gha)[j], ulj))
    j = np.flatnonzero(~inA & has & (Gs >= 0.0))
    if j.size:  # R3: A1 = hi, D <= L^2 on [h_lo, hs]
        ml = np.sqrt(np.maximum(c[j] + hi[j] * hl[j], 0.0))
        parts.append((j, 3, ml, L[j], np.where(below[j], Ghi[j], Gl[j]), Gs[j], None))
    if parts:
        idx = np.concatenate([q[0] for q in parts])
        code = np.concatenate([np.full(q[0].size, q[1]) for q in parts])
        xl, xh, fl, fh = (np.concatenate([q[k] for q in parts]) for k in (2, 3, 4, 5))
        x = _newton_a(_rmix_fdf, [code, X[idx], C0[idx], L[idx], hi[idx]], xl, xh, fl, fh, tol[idx])
        k = 0
        for ind, cd, _, _, _, _, ulj in parts:
            xs = x[k:k + ind.size]
            k += ind.size
            if cd == 2:
                u[ind] = xs
            elif cd == 1:
                Xj = X[ind]
                u[ind] = np.where(xs > 0.0, np.maximum(0.5 * (xs + Xj / xs), ulj), ulj)
            else:
                hj, hlj = hi[ind], hl[ind]
                u[ind] = hj + np.maximum((xs * xs - c[ind]) / hj, hlj)
    return u


def _to_rest_lam_a(p, v, a, lo, hi, J, ps):
    """Vectorised :func:`_to_rest_lam_s` (a within the bounds)."""
    with np.errstate(all="ignore"):
        return _to_rest_lam_a_(p, v, a, lo, hi, J, ps)


def _to_rest_lam_a_(p, v, a, lo, hi, J, ps):
    um = _u_min(v, a, hi, J, _A)
    X, C0 = _norm_consts(p, v, a, J)
    G0 = _g_a(X, C0, -lo, hi, um)
    zero = np.abs(G0) <= _g_noise(ps + np.abs(p), v, a, J, X, um)
    L, hin = -lo, hi
    k = np.flatnonzero((G0 > 0.0) & ~zero)  # root on the mirrored side (lam < 0)
    if k.size:
        hin = hi.copy()
        vk, ak, hk, Lk, Jk = -v[k], -a[k], -lo[k], hi[k], J[k]
        um[k] = _u_min(vk, ak, hk, Jk, _A)
        X[k], C0[k] = _norm_consts(-p[k], vk, ak, Jk)
        G0[k] = -G0[k]  # lam = 0 is the same maneuver on both sides: G at u_min is -G0 there
        L[k] = Lk
        hin[k] = hk
    lam = np.zeros_like(p)
    go = (G0 < 0.0) & ~zero
    tol = 1e-16 * (hi - lo)
    if go.all():
        u = _root_u_a(X, C0, L, hin, um, G0, tol)
        lam = np.maximum(u - um, 0.0)
    else:
        go = np.flatnonzero(go)
        if go.size == 0:
            return lam
        u = _root_u_a(X[go], C0[go], L[go], hin[go], um[go], G0[go], tol[go])
        lam[go] = np.maximum(u - um[go], 0.0)
    if k.size:
        lam[k] = -lam[k]
    return lam


# --------------------------------------------------------------------------- interception (fast path)
#
# q(t; lam) along the family and its slope in lam. With switch times S_k (cumulative ends of the
# five arcs) and the jerk steps dj_k = (J, J, -J, -J, J) at them (normalised side), a change of the
# first push moves the switch times only, so dq(t)/du = sum over S_k < t of
# dj_k * dS_k/du * (t - S_k)^2 / 2; after the end it is dP/du = G'(u)/J^2 (closed form). On both
# sides df/dlam = dq_n/du of the normalised problem.


def _pos_slope_s(p: float, v: float, a: float, lo: float, hi: float, J: float, lam: float,
                 t: float) -> tuple[float, float]:
    """(q(t), dq(t)/dlam) of family member lam from the in-bound state (p, v, a) (plain Python)."""
    if lam >= 0.0:
        s, pn, vn, an, lon, hin, al = 1.0, p, v, a, lo, hi, lam
    else:
        s, pn, vn, an, lon, hin, al = -1.0, -p, -v, -a, -hi, -lo, -lam
    um = _u_min_s(vn, an, hin, J)
    u = um + al
    A1 = min(u, hin)
    T1 = max((A1 - an) / J, 0.0)
    T2 = (u - A1) / J
    if vn + an * abs(an) / (2.0 * J) >= 0.0:
        v1 = vn + (A1 * A1 - an * an) / (2.0 * J) + A1 * T2
        D = max(A1 * A1 / 2.0 + J * v1, 0.0)
    else:
        D = _d_from_push_s(vn, an, hin, J, u, al)
    m = math.sqrt(D) if D > 0.0 else 0.0
    L = -lon
    if -m < lon:
        T4 = (D - lon * lon) / (J * L)
        m_end = L
    else:
        T4 = 0.0
        m_end = m
    T3 = max((A1 + m_end) / J, 0.0)
    T5 = max(m_end / J, 0.0)
    S1 = T1
    S2 = S1 + T2
    S3 = S2 + T3
    S4 = S3 + T4
    S5 = S4 + T5
    # position at t, arc by arc (same arithmetic as _position_at)
    q, vv, aa = pn, vn, an
    rem = t
    for j, T in ((J, T1), (0.0, T2), (-J, T3), (0.0, T4), (J, T5)):
        dt = min(max(rem, 0.0), T)
        q, vv, aa = (q + dt * (vv + dt * (aa / 2.0 + dt * j / 6.0)), vv + dt * (aa + dt * j / 2.0), aa + j * dt)
        rem = rem - T
    if t >= S5:
        X, C0 = _norm_consts(pn, vn, an, J)
        return s * q, _dg_du(X, C0, L, hin, u, _S) / (J * J)
    up = u < hin
    dA = 1.0 if up else 0.0
    dS1 = dA / J
    dS2 = 1.0 / J
    dD = A1 * (1.0 + dA)
    if T4 > 0.0:
        dS3 = dS2 + dA / J
        dS4 = dS3 + dD / (J * L)
    else:
        dm = dD / (2.0 * m) if m > 0.0 else 0.0
        dS3 = dS2 + (dA + dm) / J
        dS4 = dS3
    slope = 0.0
    if t > S1:
        slope += dS1 * (t - S1) ** 2
        if t > S2:
            slope += dS2 * (t - S2) ** 2
            if t > S3:
                slope -= dS3 * (t - S3) ** 2
                if t > S4:
                    slope -= dS4 * (t - S4) ** 2
    return s * q, 0.5 * J * slope


def _full_effort_s(p: float, v: float, a: float, t: float, bound: float, J: float) -> float:
    """Scalar :func:`_full_effort_position` in plain Python (same arithmetic)."""
    j = J if bound >= a else -J
    t_reach = abs(bound - a) / J
    t1 = min(t, t_reach)
    p1 = p + t1 * (v + t1 * (a / 2.0 + t1 * j / 6.0))
    v1 = v + t1 * (a + t1 * j / 2.0)
    t2 = max(t - t_reach, 0.0)
    return p1 + t2 * (v1 + t2 * bound / 2.0)


def _reach_s(q0: float, v0: float, a0: float, t_hat: float, lo: float, hi: float, J: float) -> tuple[float, float]:
    """Scalar :func:`_reach` in plain Python (same arithmetic)."""
    T0, j0, _, _, _ = _scalar_setup(q0, v0, a0, lo, hi, J)
    t0 = min(t_hat, T0)
    p1, v1, a1 = _advance(q0, v0, a0, j0, t0)
    rem = t_hat - t0
    return _full_effort_s(p1, v1, a1, rem, lo, J), _full_effort_s(p1, v1, a1, rem, hi, J)


def _intercept_bracket_s(v: float, a: float, lo: float, hi: float, J: float, t_rel: float) -> tuple[float, float]:
    """Scalar :func:`_intercept_bracket` in plain Python (same arithmetic)."""
    tr = max(t_rel, 0.0)
    lam_lo = -max(-a + J * tr - _u_min_s(-v, -a, -lo, J), 0.0)
    lam_hi = max(a + J * tr - _u_min_s(v, a, hi, J), 0.0)
    return lam_lo, lam_hi


def _pos_slope_n(al: Any, t: Any, vn: Any, an: Any, pn: Any, L: Any, hin: Any, J: Any, um: Any,
                 X: Any, ops: Any) -> tuple[Any, Any]:
    """(q, dq/du) at time t of the normalised member with first push u = um + al (side fixed).

    Jerk J(1 - H(t-S1) - H(t-S2) + H(t-S3) + H(t-S4) - H(t-S5)) with the switch times S_k; the
    position is taken at min(t, S5) (rest after the end), so the S5 term drops out of both.
    """
    u = um + al
    A1 = ops.minimum(u, hin)
    h = u - A1
    D = ops.where(vn + an * ops.abs(an) / (2.0 * J) >= 0.0, A1 * A1 + A1 * h - X,
                  _d_from_push(vn, an, hin, J, u, al, ops))
    m = ops.sqrt(D)
    me = ops.minimum(m, L)
    sat = m > L
    S1 = ops.maximum((A1 - an) / J, 0.0 * J)
    S2 = S1 + h / J
    S3 = S2 + (A1 + me) / J
    S4 = S3 + ops.where(sat, (D - L * L) / (J * L), 0.0 * J)
    te = ops.minimum(t, S4 + me / J)
    d1 = ops.maximum(te - S1, 0.0 * J)
    d2 = ops.maximum(te - S2, 0.0 * J)
    d3 = ops.maximum(te - S3, 0.0 * J)
    d4 = ops.maximum(te - S4, 0.0 * J)
    q = pn + te * (vn + te * (an / 2.0 + te * J / 6.0)) + J / 6.0 * (
        d3 * d3 * d3 + d4 * d4 * d4 - d1 * d1 * d1 - d2 * d2 * d2)
    up = u < hin
    dS1 = ops.where(up, 1.0 / J, 0.0 * J)
    dS2 = 1.0 / J
    dD = ops.where(up, 2.0 * A1, A1)
    dm = ops.where(sat | (m <= 0.0), 0.0 * J, dD / (2.0 * ops.maximum(m, 1e-300)))
    dS3 = dS2 + (dS1 * J + dm) / J
    dS4 = dS3 + ops.where(sat, dD / (J * L), 0.0 * J)
    slope = 0.5 * J * (dS1 * d1 * d1 + dS2 * d2 * d2 - dS3 * d3 * d3 - dS4 * d4 * d4)
    return q, slope


def _pos_slope_ns(al: float, t: float, vn: float, an: float, pn: float, L: float, hin: float, J: float,
                  um: float, X: float) -> tuple[float, float]:
    """Scalar :func:`_pos_slope_n` in plain Python (same arithmetic; min/max written out as the
    builtins define them, which is faster)."""
    u = um + al
    A1 = hin if hin < u else u
    h = u - A1
    if vn + an * abs(an) / (2.0 * J) >= 0.0:
        D = A1 * A1 + A1 * h - X
    else:
        D = _d_from_push_s(vn, an, hin, J, u, al)
    m = math.sqrt(D) if D > 0.0 else 0.0
    sat = m > L
    me = L if sat else m
    S1 = (A1 - an) / J
    if 0.0 > S1:
        S1 = 0.0
    S2 = S1 + h / J
    S3 = S2 + (A1 + me) / J
    S4 = S3 + ((D - L * L) / (J * L) if sat else 0.0)
    te = S4 + me / J
    if not te < t:
        te = t
    d1 = te - S1
    d2 = te - S2
    d3 = te - S3
    d4 = te - S4
    if 0.0 > d1:
        d1 = 0.0
    if 0.0 > d2:
        d2 = 0.0
    if 0.0 > d3:
        d3 = 0.0
    if 0.0 > d4:
        d4 = 0.0
    q = pn + te * (vn + te * (an / 2.0 + te * J / 6.0)) + J / 6.0 * (
        d3 * d3 * d3 + d4 * d4 * d4 - d1 * d1 * d1 - d2 * d2 * d2)
    if u < hin:
        dS1 = 1.0 / J
        dD = 2.0 * A1
    else:
        dS1 = 0.0
        dD = A1
    dS2 = 1.0 / J
    dm = 0.0 if (sat or m <= 0.0) else dD / (2.0 * (m if m > 1e-300 else 1e-300))
    dS3 = dS2 + (dS1 * J + dm) / J
    dS4 = dS3 + (dD / (J * L) if sat else 0.0)
    slope = 0.5 * J * (dS1 * d1 * d1 + dS2 * d2 * d2 - dS3 * d3 * d3 - dS4 * d4 * d4)
    return q, slope


def _intercept_lam_a(p, v, a, lo, hi, J, t_rel, ps, early, below, above, d_lo, d_hi):
    """Vectorised :func:`_intercept_lam_s`; early: lam = 0, below / above the reach: its limit;
    d_lo, d_hi: the reach limits relative to the target."""
    zero = np.zeros_like(p)
    um = _u_min(v, a, hi, J, _A)
    X = a * a / 2.0 - J * v
    f0, _ = _pos_slope_n(zero, t_rel, v, a, p, -lo, hi, J, um, X, _A)
    lam_lo, lam_hi = _intercept_bracket(v, a, lo, hi, J, t_rel, _A)
    lam = np.where(below, lam_lo, np.where(above, lam_hi, zero))
    noise = 1e-15 * (ps + np.abs(p) + t_rel * (np.abs(v) + t_rel * (np.abs(a) + t_rel * J)))
    idx = np.flatnonzero(~(early | below | above) & (np.abs(f0) > noise))
    if idx.size == 0:
        return np.where(early, 0.0, lam)
    p, v, a, lo, hi, J, t, noise, um, X, f0 = (x[idx] for x in (p, v, a, lo, hi, J, t_rel, noise, um, X, f0))
    neg = f0 > 0.0
    sg = np.where(neg, -1.0, 1.0)
    pn, vn, an = sg * p, sg * v, sg * a
    hin = np.where(neg, -lo, hi)
    L = np.where(neg, hi, -lo)
    if neg.any():
        um = np.where(neg, _u_min(vn, an, hin, J, _A), um)
        X = an * an / 2.0 - J * vn
    al_end = np.where(neg, -lam_lo[idx], lam_hi[idx])
    q_end = np.where(neg, -d_lo[idx], d_hi[idx])  # q(t_rel) at the bracket end, normalised
    clamp = q_end <= noise  # target at the reach limit to rounding: the limit itself
    al = al_end.copy()
    k = np.flatnonzero(~clamp)
    if k.size:
        prm = [x[k] for x in (t, vn, an, pn, L, hin, J, um, X)]
        al[k] = _newton_a(_pos_slope_n_a, prm, zero[idx][k], al_end[k], -np.abs(f0[k]), q_end[k],
                          1e-16 * (hi[k] - lo[k]), 0.25 * noise[k])
    lam[idx] = sg * al
    return lam


def _pos_slope_n_a(al, t, vn, an, pn, L, hin, J, um, X):
    return _pos_slope_n(al, t, vn, an, pn, L, hin, J, um, X, _A)


def _intercept_lam_s(p: float, v: float, a: float, lo: float, hi: float, J: float, t_rel: float,
                     ps: float = 0.0, limits: tuple[float, float] | None = None) -> float:
    """lam of the interception maneuver through relative position 0 at t_rel: safeguarded Newton
    on q(t_rel; lam) (increasing in lam) with the slope in closed form, in the normalised
    coordinates of the side the root lies on (same steps as :func:`_intercept_lam_a`).

    limits: (q_lo, q_hi) - target, the reach limits relative to the target when known (they are
    q(t_rel) at the two ends of the bracket, saving an evaluation)."""
    um = _u_min_s(v, a, hi, J)
    X = a * a / 2.0 - J * v
    f0, d0 = _pos_slope_ns(0.0, t_rel, v, a, p, -lo, hi, J, um, X)
    # rounding level of q(t_rel); within it of 0, lam = 0 (the duration goes like sqrt(lam) there
    # when the shortest member ends with a = 0 exactly) and of a reach limit, the limit itself
    # (q is flat, cubic, in lam there)
    noise = 1e-15 * (ps + abs(p) + t_rel * (abs(v) + t_rel * (abs(a) + t_rel * J)))
    if abs(f0) <= noise:
        return 0.0
    lam_lo, lam_hi = _intercept_bracket_s(v, a, lo, hi, J, t_rel)
    if f0 > 0.0:
        sg, pn, vn, an, hin, L, al_end = -1.0, -p, -v, -a, -lo, hi, -lam_lo
        um = _u_min_s(vn, an, hin, J)
        X = an * an / 2.0 - J * vn
        x0 = None
    else:
        sg, pn, vn, an, hin, L, al_end = 1.0, p, v, a, hi, -lo, lam_hi
        x0 = -f0 / d0 if d0 > 0.0 else None
    if limits is None:
        q_end = _pos_slope_ns(al_end, t_rel, vn, an, pn, L, hin, J, um, X)[0]
    else:
        q_end = -limits[0] if sg < 0.0 else limits[1]
    if q_end <= noise:
        return sg * al_end
    al = _newton_s(lambda x: _pos_slope_ns(x, t_rel, vn, an, pn, L, hin, J, um, X), 0.0, al_end,
                   -abs(f0), q_end, 1e-16 * (hi - lo), x0, 0.25 * noise)
    return sg * al


# --------------------------------------------------------------------------- root finding


def _solve_scalar(f: Any, lo_lam: float, hi_lam: float, f_lo: float, f_hi: float, tol: float) -> float:
    """Root of increasing f on [lo_lam, hi_lam] with f_lo <= 0 <= f_hi (Illinois + bisection).

    Stops when the bracket is a few ulps wide (relative) or narrower than tol (absolute).
    """
    a, b, fa, fb = lo_lam, hi_lam, f_lo, f_hi
    side = 0
    width_prev = b - a
    for it in range(_MAX_ITER):
        if fa == 0.0:
            return a
        if fb == 0.0:
            return b
        width = b - a
        if width <= 4e-16 * max(abs(a), abs(b)) + tol:
            break
        if it % 3 == 2 and width > 0.5 * width_prev:
            c = 0.5 * (a + b)  # regula falsi stalled: bisect
            width_prev = width
        else:
            c = b - fb * (b - a) / (fb - fa)
            if not a < c < b:
                c = 0.5 * (a + b)
            if it % 3 == 2:
                width_prev = width
        fc = f(c)
        if fc < 0.0:
            a, fa = c, fc
            if side == -1:
                fb *= 0.5
            side = -1
        else:
            b, fb = c, fc
            if side == 1:
                fa *= 0.5
            side = 1
    return a if abs(fa) <= abs(fb) else b


def _solve_array(f: Any, a: np.ndarray, b: np.ndarray, fa: np.ndarray, fb: np.ndarray,
                 tol: np.ndarray) -> np.ndarray:
    """Vectorised :func:`_solve_scalar`: all problems advance together, each until it converges."""
    a, b, fa, fb = a.copy(), b.copy(), fa.copy(), fb.copy()
    side = np.zeros(a.shape, dtype=np.int8)
    width_prev = b - a
    done = (fa == 0.0) | (fb == 0.0)
    for it in range(_MAX_ITER):
        width = b - a
        done |= width <= 4e-16 * np.maximum(np.abs(a), np.abs(b)) + tol
        if done.all():
            break
        with np.errstate(all="ignore"):
            c = b - fb * (b - a) / (fb - fa)
        bad = ~((a < c) & (c < b))
        if it % 3 == 2:
            bad |= width > 0.5 * width_prev
            width_prev = width
        c = np.where(bad, 0.5 * (a + b), c)
        c = np.where(done, a, c)
        fc = f(c)
        neg = (fc < 0.0) & ~done
        pos = (fc >= 0.0) & ~done
        fb = np.where(neg & (side == -1), 0.5 * fb, fb)
        fa = np.where(pos & (side == 1), 0.5 * fa, fa)
        a = np.where(neg, c, a)
        fa = np.where(neg, fc, fa)
        b = np.where(pos, c, b)
        fb = np.where(pos, fc, fb)
        side = np.where(neg, -1, np.where(pos, 1, side)).astype(np.int8)
        done |= (fc == 0.0)
    return np.where(np.abs(fa) <= np.abs(fb), a, b)


def _bracket_scalar(f: Any, f0: float, step: float) -> tuple[float, float, float, float]:
    """Bracket the root of increasing f given f(0) = f0, by doubling away from 0."""
    direction = 1.0 if f0 < 0.0 else -1.0
    prev, fprev = 0.0, f0
    lam = direction * step
    for _ in range(_MAX_ITER):
        fl = f(lam)
        if not math.isfinite(fl):
            raise ValueError("problem too large to solve in floating point")
        if (fl >= 0.0) if direction > 0 else (fl <= 0.0):
            return (prev, lam, fprev, fl) if direction > 0 else (lam, prev, fl, fprev)
        prev, fprev = lam, fl
        lam *= 2.0
    raise ValueError("could not bracket the solution")  # pragma: no cover - unreachable for finite input


# --------------------------------------------------------------------------- validation


def _finite(name: str, x: Any) -> None:
    if isinstance(x, float):  # fast path for Python floats (and numpy float64)
        if math.isfinite(x):
            return
        raise ValueError(f"{name} must be finite, got {x!r}")
    arr = np.asarray(x, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} must be finite, got {x!r}")


def _check_bounds(a_lo: Any, a_hi: Any, j_max: Any) -> None:
    _finite("a_lo", a_lo)
    _finite("a_hi", a_hi)
    _finite("j_max", j_max)
    if isinstance(a_lo, float) and isinstance(a_hi, float) and isinstance(j_max, float):
        if a_lo < 0.0 and a_hi > 0.0 and j_max > 0.0:
            return
    if np.any(np.asarray(a_lo) >= 0.0):
        raise ValueError(f"a_lo must be < 0 m/s^2, got {a_lo!r}")
    if np.any(np.asarray(a_hi) <= 0.0):
        raise ValueError(f"a_hi must be > 0 m/s^2, got {a_hi!r}")
    if np.any(np.asarray(j_max) <= 0.0):
        raise ValueError(f"j_max must be > 0 m/s^3, got {j_max!r}")


def _check_state(q0: Any, v0: Any, a0: Any) -> None:
    _finite("q0", q0)
    _finite("v0", v0)
    _finite("a0", a0)


# --------------------------------------------------------------------------- maneuver


@dataclass(frozen=True)
class AxisManeuver:
    """A piecewise-constant-jerk maneuver of one axis, starting at t = 0.

    ``jerks[i]`` [m/s^3] acts until ``switch_times[i]`` [s] (cumulative end
    times, non-decreasing; the last equals ``duration``). After the end the
    axis rests at ``q_f`` with zero velocity and acceleration.
    """

    q0: float
    v0: float
    a0: float
    jerks: tuple[float, ...]
    switch_times: tuple[float, ...]

    @property
    def duration(self) -> float:
        """Time to rest [s]."""
        return self.switch_times[-1] if self.switch_times else 0.0

    def _knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        cached = self.__dict__.get("_knots_cache")
        if cached is not None:
            return cached
        n = len(self.jerks)
        starts = np.zeros(n + 1)
        q = np.empty(n + 1)
        v = np.empty(n + 1)
        a = np.empty(n + 1)
        q[0], v[0], a[0] = self.q0, self.v0, self.a0
        prev = 0.0
        for i, (j, t_end) in enumerate(zip(self.jerks, self.switch_times)):
            T = t_end - prev
            q[i + 1], v[i + 1], a[i + 1] = _advance(q[i], v[i], a[i], j, T)
            starts[i + 1] = t_end
            prev = t_end
        jerk = np.array(self.jerks + (0.0,))
        cached = (starts, q, v, a, jerk)
        object.__setattr__(self, "_knots_cache", cached)
        return cached

    @property
    def q_f(self) -> float:
        """Final (rest) position [m]."""
        return float(self._knots()[1][-1])

    def sample(self, t: Any) -> tuple[Any, Any, Any, Any]:
        """(q [m], v [m/s], a [m/s^2], j [m/s^3]) at time(s) t [s]; holds the rest state after the end."""
        if type(t) is float or type(t) is int:
            return self._sample_scalar(float(t))
        starts, q, v, a, jerk = self._knots()
        tt = np.asarray(t, dtype=float)
        n = len(self.jerks)
        idx = np.clip(np.searchsorted(starts, tt, side="right") - 1, 0, n)
        dt = np.maximum(tt - starts[idx], 0.0)
        rest = idx >= n
        dt = np.where(rest, 0.0, dt)
        j = jerk[idx]
        qs, vs, as_ = _advance(q[idx], v[idx], a[idx], j, dt)
        vs = np.where(rest, 0.0, vs)
        as_ = np.where(rest, 0.0, as_)
        j = np.where(rest, 0.0, j)
        if tt.ndim == 0:
            return float(qs), float(vs), float(as_), float(j)
        return qs, vs, as_, j

    def _sample_scalar(self, t: float) -> tuple[float, float, float, float]:
        """:meth:`sample` for one Python float, without numpy (the controller's hot path)."""
        lists = self.__dict__.get("_knots_lists")
        if lists is None:
            starts, q, v, a, jerk = self._knots()
            lists = (starts.tolist(), q.tolist(), v.tolist(), a.tolist(), jerk.tolist())
            object.__setattr__(self, "_knots_lists", lists)
        starts, q, v, a, jerk = lists
        n = len(self.jerks)
        i = min(max(bisect.bisect_right(starts, t) - 1, 0), n)
        if i >= n:
            return q[n], 0.0, 0.0, 0.0
        dt = max(t - starts[i], 0.0)
        qs, vs, as_ = _advance(q[i], v[i], a[i], jerk[i], dt)
        return qs, vs, as_, jerk[i]

    def extrema(self) -> tuple[float, float]:
        """(q_min, q_max) [m] over the whole maneuver, from the piecewise-cubic form."""
        starts, q, v, a, jerk = self._knots()
        cands = [float(q[0]), float(q[-1])]
        for i in range(len(self.jerks)):
            T = starts[i + 1] - starts[i]
            if T <= 0.0:
                continue
            j, ai, vi, qi = jerk[i], a[i], v[i], q[i]
            cands.append(float(q[i + 1]))
            # v(tau) = vi + ai tau + j tau^2 / 2 = 0 inside the arc
            if j == 0.0:
                roots = [-vi / ai] if ai != 0.0 else []
            else:
                disc = ai * ai - 2.0 * j * vi
                if disc < 0.0:
                    roots = []
                else:
                    r = math.sqrt(disc)
                    roots = [(-ai - r) / j, (-ai + r) / j]
            for tau in roots:
                if 0.0 < tau < T:
                    cands.append(float(_advance(qi, vi, ai, j, tau)[0]))
        return min(cands), max(cands)

    def state_at(self, t: float) -> tuple[float, float, float]:
        """(q, v, a) at scalar time t [s]."""
        q, v, a, _ = self.sample(float(t))
        return q, v, a


def _maneuver(q0: float, v0: float, a0: float, T0: float, j0: float, s: float, J: float,
              T: Sequence[float]) -> AxisManeuver:
    """Assemble the arcs (dropping zero-length ones) into an AxisManeuver."""
    jerks: list[float] = []
    ends: list[float] = []
    t = 0.0
    for j, Ti in zip((j0, s * J, 0.0, -s * J, 0.0, s * J), (T0, *T)):
        if Ti > 0.0:
            t += Ti
            jerks.append(float(j))
            ends.append(t)
    return AxisManeuver(float(q0), float(v0), float(a0), tuple(jerks), tuple(ends))


# --------------------------------------------------------------------------- to rest


def _scalar_setup(q0: float, v0: float, a0: float, a_lo: float, a_hi: float, J: float):
    """Scalar :func:`_pre_arc` and the state after it: (T0, j0, p1, v1, a1)."""
    if a0 > a_hi:
        T0, j0, a1 = (a0 - a_hi) / J, -J, a_hi
    elif a0 < a_lo:
        T0, j0, a1 = (a_lo - a0) / J, J, a_lo
    else:
        return 0.0, 0.0, q0, v0, a0
    p1, v1, _ = _advance(q0, v0, a0, j0, T0)
    return T0, j0, p1, v1, a1


def to_rest(q0: float, v0: float, a0: float, q_f: float, a_lo: float, a_hi: float,
            j_max: float) -> AxisManeuver:
    """Time-optimal maneuver from (q0 [m], v0 [m/s], a0 [m/s^2]) to q_f [m] at rest.

    Bounds: a_lo < 0 < a_hi [m/s^2], j_max > 0 [m/s^3]. An a0 outside the
    bounds is first brought back to the violated bound with full jerk.
    """
    _check_state(q0, v0, a0)
    _finite("q_f", q_f)
    _check_bounds(a_lo, a_hi, j_max)
    q0, v0, a0, q_f = float(q0), float(v0), float(a0), float(q_f)
    lo, hi, J = float(a_lo), float(a_hi), float(j_max)
    T0, j0, p1, v1, a1 = _scalar_setup(q0, v0, a0, lo, hi, J)
    _, s, T = _to_rest_arcs_s(p1 - q_f, v1, a1, lo, hi, J, abs(p1) + abs(q_f))
    return _maneuver(q0, v0, a0, T0, j0, s, J, T)


def _to_rest_arcs_s(p: float, v: float, a: float, lo: float, hi: float, J: float,
                    ps: float = 0.0) -> tuple[float, float, tuple]:
    """(lam, s, T) of the to-rest maneuver from relative position p: closed-form regimes, one
    polishing Newton step on the arc-by-arc final position, reference solver as safeguard."""
    lam = _to_rest_lam_s(p, v, a, lo, hi, J, ps)
    s, *T = _family_arcs_s(v, a, lo, hi, J, lam)
    res = _end_position_s(p, v, a, s, J, T)
    if abs(res) > 1e-15 * (1.0 + abs(p) + ps) and lam != 0.0:
        lam2 = _polish_lam_s(p, v, a, lo, hi, J, lam, res)
        s2, *T2 = _family_arcs_s(v, a, lo, hi, J, lam2)
        res2 = _end_position_s(p, v, a, s2, J, T2)
        if abs(res2) < abs(res):
            lam, s, T, res = lam2, s2, T2, res2
    d = T[0] + T[1] + T[2] + T[3] + T[4]
    if not abs(res) <= 1e-9 * (1.0 + abs(p)) + 1e-12 * d * (abs(v) + d * (abs(a) + d * J)):
        # safeguard (not expected to trigger): the reference root-find
        lam = _solve_to_rest_scalar(p, v, a, lo, hi, J)
        s, *T = _family_arcs_s(v, a, lo, hi, J, lam)
    return lam, s, T


def _solve_to_rest_scalar(p: float, v: float, a: float, lo: float, hi: float, J: float) -> float:
    """lam of the to-rest maneuver from relative position p (target at 0).

    The reference solver (generic formulas, bracketing by doubling, Illinois): the safeguard of
    the fast path :func:`_to_rest_lam_s` and the yardstick of its tests.
    """

    def f(lam: float) -> float:
        s, *T = _family_arcs(v, a, lo, hi, J, lam, _S)
        return _end_position(p, v, a, s, J, T)

    f0 = f(0.0)
    if f0 == 0.0:
        return 0.0
    step = _initial_step(p, hi - lo, J)
    lo_l, hi_l, flo, fhi = _bracket_scalar(f, f0, step)
    return _solve_scalar(f, lo_l, hi_l, flo, fhi, _LAM_TOL * (hi - lo))


def _initial_step(p: Any, a_span: Any, J: Any) -> Any:
    """A first guess for |lam| that is of the right size: push long enough to cover p."""
    # with a hold at a ~ a_span/2, T2 ~ sqrt(2|p|/(a_span/2)) and lam ~ a_span + J*T2
    return a_span + J * np.sqrt(4.0 * np.abs(p) / a_span) * 0.5


def to_rest_duration(q0: Any, v0: Any, a0: Any, q_f: Any, a_lo: Any, a_hi: Any, j_max: Any) -> np.ndarray:
    """Durations [s] of the time-optimal to-rest maneuvers, vectorised with numpy broadcasting."""
    _check_state(q0, v0, a0)
    _finite("q_f", q_f)
    _check_bounds(a_lo, a_hi, j_max)
    q0, v0, a0, q_f, lo, hi, J = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in
                                                       (q0, v0, a0, q_f, a_lo, a_hi, j_max)))
    shape = q0.shape
    q0, v0, a0, q_f, lo, hi, J = (x.ravel() for x in (q0, v0, a0, q_f, lo, hi, J))
    T0, lam, s, T = _solve_to_rest_array(q0, v0, a0, q_f, lo, hi, J)
    total = T0 + T[0] + T[1] + T[2] + T[3] + T[4]
    return total.reshape(shape)


def _solve_to_rest_array(q0, v0, a0, q_f, lo, hi, J):
    """(T0, lam, s, T) of the to-rest maneuvers: closed-form regimes, reference solver as safeguard."""
    with np.errstate(all="ignore"):
        T0, j0, a1 = _pre_arc(v0, a0, lo, hi, J, _A)
        p1, v1, _ = _advance(q0 - q_f, v0, a0, j0, T0)
        ps = np.abs(q0) + np.abs(q_f) + np.abs(v0 * T0)
        lam = _to_rest_lam_a_(p1, v1, a1, lo, hi, J, ps)
        s, *T = _family_arcs(v1, a1, lo, hi, J, lam, _A)
        res, size = _end_position_sw(p1, v1, a1, s, J, T)
        bad = np.flatnonzero(~(np.abs(res) <= 1e-9 * (1.0 + np.abs(p1)) + 1e-12 * size))
    if bad.size:  # not expected to trigger: the reference root-find on those problems
        _, lam_b, _, _ = _solve_to_rest_array_ref(*(x[bad] for x in (q0, v0, a0, q_f, lo, hi, J)))
        lam[bad] = lam_b
        with np.errstate(all="ignore"):
            s, *T = _family_arcs(v1, a1, lo, hi, J, lam, _A)
    return T0, lam, s, T


def _solve_to_rest_array_ref(q0, v0, a0, q_f, lo, hi, J):
    """Reference (generic formulas, doubling bracket, Illinois on the whole array)."""
    with np.errstate(all="ignore"):
        T0, j0, a1 = _pre_arc(v0, a0, lo, hi, J, _A)
        p1, v1, _ = _advance(q0 - q_f, v0, a0, j0, T0)

        def f(lam: np.ndarray, idx: Any = slice(None)) -> np.ndarray:
            s, *T = _family_arcs(v1[idx], a1[idx], lo[idx], hi[idx], J[idx], lam, _A)
            return _end_position(p1[idx], v1[idx], a1[idx], s, J[idx], T)

        zero = np.zeros_like(p1)
        f0 = f(zero)
        direction = np.where(f0 < 0.0, 1.0, -1.0)
        step = _initial_step(p1, hi - lo, J)
        prev, fprev = zero.copy(), f0.copy()
        lam = direction * step
        flam = f(lam)
        found = (f0 == 0.0) | np.where(direction > 0, flam >= 0.0, flam <= 0.0)
        for _ in range(_MAX_ITER):
            if found.all():
                break
            grow = ~found
            prev = np.where(grow, lam, prev)
            fprev = np.where(grow, flam, fprev)
            lam = np.where(grow, lam * 2.0, lam)
            flam = np.where(grow, f(lam), flam)
            found |= np.where(direction > 0, flam >= 0.0, flam <= 0.0)
        a = np.where(direction > 0, prev, lam)
        b = np.where(direction > 0, lam, prev)
        fa = np.where(direction > 0, fprev, flam)
        fb = np.where(direction > 0, flam, fprev)
        a = np.where(f0 == 0.0, 0.0, a)
        b = np.where(f0 == 0.0, 0.0, b)
        fa = np.where(f0 == 0.0, 0.0, fa)
        fb = np.where(f0 == 0.0, 0.0, fb)
        root = _solve_array(f, a, b, fa, fb, _LAM_TOL * (hi - lo))
        s, *T = _family_arcs(v1, a1, lo, hi, J, root, _A)
    return T0, root, s, T


# --------------------------------------------------------------------------- reach + intercept


def _full_effort_position(p: Any, v: Any, a: Any, t: Any, bound: Any, J: Any, ops: Any) -> Any:
    """Position at t under jerk towards ``bound`` until reached, then holding it."""
    up = bound >= a
    j = ops.where(up, J, -J)
    t_reach = ops.abs(bound - a) / J
    t1 = ops.minimum(t, t_reach)
    p1, v1, a1 = _advance(p, v, a, j, t1)
    t2 = ops.maximum(t - t_reach, 0.0 * t)
    return p1 + t2 * (v1 + t2 * bound / 2.0)


def reachable_interval(q0: Any, v0: Any, a0: Any, t_hat: Any, a_lo: Any, a_hi: Any,
                       j_max: Any) -> tuple[Any, Any]:
    """(q_lo, q_hi) [m]: the positions reachable at time t_hat [s] (vectorised in every argument).

    Full effort: jerk towards a bound until it is reached, then hold it; an
    out-of-bound a0 is first brought back to the violated bound, as always.
    """
    _check_state(q0, v0, a0)
    _finite("t_hat", t_hat)
    _check_bounds(a_lo, a_hi, j_max)
    if np.any(np.asarray(t_hat) < 0.0):
        raise ValueError(f"t_hat must be >= 0 s, got {t_hat!r}")
    scalar = all(np.ndim(x) == 0 for x in (q0, v0, a0, t_hat, a_lo, a_hi, j_max))
    ops = _S if scalar else _A
    if scalar:
        q0, v0, a0, t_hat, a_lo, a_hi, j_max = map(float, (q0, v0, a0, t_hat, a_lo, a_hi, j_max))
    else:
        q0, v0, a0, t_hat, a_lo, a_hi, j_max = (np.asarray(x, dtype=float) for x in
                                               (q0, v0, a0, t_hat, a_lo, a_hi, j_max))
    return _reach(q0, v0, a0, t_hat, a_lo, a_hi, j_max, ops)


def _reach(q0, v0, a0, t_hat, lo, hi, J, ops):
    T0, j0, a1 = _pre_arc(v0, a0, lo, hi, J, ops)
    t0 = ops.minimum(t_hat, T0)
    p1, v1, _ = _advance(q0, v0, a0, j0, t0)
    a1 = a0 + j0 * t0
    rem = t_hat - t0
    q_lo = _full_effort_position(p1, v1, a1, rem, lo, J, ops)
    q_hi = _full_effort_position(p1, v1, a1, rem, hi, J, ops)
    return q_lo, q_hi


def _intercept_bracket(v1: Any, a1: Any, lo: Any, hi: Any, J: Any, t_rel: Any, ops: Any) -> tuple[Any, Any]:
    """lam values whose maneuvers apply full effort (down, up) for t_rel seconds from the family start."""
    out = []
    for sign in (-1.0, 1.0):
        vn, an = sign * v1, sign * a1
        hin = hi if sign > 0 else -lo
        u_ext = an + J * ops.maximum(t_rel, 0.0 * t_rel)
        lam = ops.maximum(u_ext - _u_min(vn, an, hin, J, ops), 0.0 * t_rel)
        out.append(sign * lam)
    return out[0], out[1]


def intercept(q0: float, v0: float, a0: float, q_hat: float, t_hat: float, a_lo: float, a_hi: float,
              j_max: float) -> AxisManeuver | None:
    """The maneuver through q_hat [m] at t_hat [s] that then comes to rest earliest.

    None when q_hat lies outside :func:`reachable_interval` at t_hat.
    """
    _check_state(q0, v0, a0)
    _finite("q_hat", q_hat)
    _finite("t_hat", t_hat)
    _check_bounds(a_lo, a_hi, j_max)
    if t_hat < 0.0:
        raise ValueError(f"t_hat must be >= 0 s, got {t_hat!r}")
    q0, v0, a0, q_hat, t_hat = float(q0), float(v0), float(a0), float(q_hat), float(t_hat)
    lo, hi, J = float(a_lo), float(a_hi), float(j_max)
    q_lo, q_hi = _reach_s(q0, v0, a0, t_hat, lo, hi, J)
    if not q_lo <= q_hat <= q_hi:
        return None
    T0, j0, p1, v1, a1 = _scalar_setup(q0, v0, a0, lo, hi, J)
    if t_hat < T0:
        # interception during the bring-back arc: the reach interval is one point; afterwards
        # come to rest as early as possible, which is the family member without a first push
        lam = 0.0
    else:
        t_rel = t_hat - T0
        lam = _intercept_lam_s(p1 - q_hat, v1, a1, lo, hi, J, t_rel, abs(p1) + abs(q_hat),
                               (q_lo - q_hat, q_hi - q_hat))
    s, *T = _family_arcs_s(v1, a1, lo, hi, J, lam)
    return _maneuver(q0, v0, a0, T0, j0, s, J, T)


def _solve_intercept_scalar(p: float, v: float, a: float, lo: float, hi: float, J: float,
                            t_rel: float) -> float:
    def f(lam: float) -> float:
        s, *T = _family_arcs(v, a, lo, hi, J, lam, _S)
        return _position_at(p, v, a, s, J, T, t_rel, _S)

    lam_lo, lam_hi = _intercept_bracket(v, a, lo, hi, J, t_rel, _S)
    f_lo, f_hi = f(lam_lo), f(lam_hi)
    if f_lo >= 0.0:
        return lam_lo
    if f_hi <= 0.0:
        return lam_hi
    f0 = f(0.0)
    if f0 == 0.0:
        return 0.0
    # the root lies on one side of lam = 0; the shortest maneuver is the root closest to 0
    tol = _LAM_TOL * (hi - lo)
    if f0 > 0.0:
        return _solve_scalar(f, lam_lo, 0.0, f_lo, f0, tol)
    return _solve_scalar(f, 0.0, lam_hi, f0, f_hi, tol)


def intercept_batch(q0: Any, v0: Any, a0: Any, q_hat: Any, t_hat: Any, a_lo: Any, a_hi: Any,
                    j_max: Any) -> dict[str, np.ndarray]:
    """Vectorised interception for many problems at once (used by the 3D planner's searches).

    Returns arrays: ``feasible`` (bool), ``duration`` [s] (inf where infeasible),
    ``q_f`` [m], and the arc description ``T0, j0, s, T`` to rebuild maneuvers.
    Inputs must already be validated by the caller.
    """
    q0, v0, a0, q_hat, t_hat, lo, hi, J = np.broadcast_arrays(
        *(np.asarray(x, dtype=float) for x in (q0, v0, a0, q_hat, t_hat, a_lo, a_hi, j_max)))
    q0, v0, a0, q_hat, t_hat, lo, hi, J = (np.ravel(x) for x in (q0, v0, a0, q_hat, t_hat, lo, hi, J))
    if q0.size <= _BATCH_LOOP_MAX:
        return _intercept_batch_loop(q0, v0, a0, q_hat, t_hat, lo, hi, J)
    with np.errstate(all="ignore"):
        q_lo, q_hi = _reach(q0, v0, a0, t_hat, lo, hi, J, _A)
        feasible = (q_lo <= q_hat) & (q_hat <= q_hi)
        T0, j0, a1 = _pre_arc(v0, a0, lo, hi, J, _A)
        p1, v1, _ = _advance(q0 - q_hat, v0, a0, j0, T0)
        t_rel = np.maximum(t_hat - T0, 0.0)
        early = t_hat < T0

        ps = np.abs(q0) + np.abs(q_hat) + np.abs(v0 * T0)
        lam = _intercept_lam_a(p1, v1, a1, lo, hi, J, t_rel, ps, early, q_hat < q_lo, q_hat > q_hi,
                               q_lo - q_hat, q_hi - q_hat)
        s, *T = _family_arcs(v1, a1, lo, hi, J, lam, _A)
        duration = T0 + T[0] + T[1] + T[2] + T[3] + T[4]
        q_f = _end_position(p1, v1, a1, s, J, T) + q_hat
    return dict(feasible=feasible, duration=np.where(feasible, duration, np.inf), q_f=q_f,
                T0=T0, j0=j0, s=s, T=np.stack(T), lam=lam, q_lo=q_lo, q_hi=q_hi)


_BATCH_LOOP_MAX = 64  # up to this many problems, plain Python beats numpy's per-call overhead


def _intercept_batch_loop(q0, v0, a0, q_hat, t_hat, lo, hi, J) -> dict[str, np.ndarray]:
    """:func:`intercept_batch` for few problems: the scalar fast path problem by problem (same
    formulas and bring-back convention as the vectorised branch)."""
    n = q0.size
    out = np.empty((13, n))
    feas = np.empty(n, dtype=bool)
    for i, (q0i, v0i, a0i, qh, th, loi, hii, Ji) in enumerate(
            zip(*(x.tolist() for x in (q0, v0, a0, q_hat, t_hat, lo, hi, J)))):
        q_lo, q_hi = _reach_s(q0i, v0i, a0i, th, loi, hii, Ji)
        T0, j0, _, _, a1 = _scalar_setup(q0i, v0i, a0i, loi, hii, Ji)
        p1, v1, _ = _advance(q0i - qh, v0i, a0i, j0, T0)
        if th < T0:
            lam = 0.0
        elif qh < q_lo or qh > q_hi:
            lam = _intercept_bracket_s(v1, a1, loi, hii, Ji, th - T0)[0 if qh < q_lo else 1]
        else:
            ps = abs(q0i) + abs(qh) + abs(v0i * T0)
            lam = _intercept_lam_s(p1, v1, a1, loi, hii, Ji, th - T0, ps, (q_lo - qh, q_hi - qh))
        s, *T = _family_arcs_s(v1, a1, loi, hii, Ji, lam)
        feas[i] = q_lo <= qh <= q_hi
        out[:, i] = (T0 + T[0] + T[1] + T[2] + T[3] + T[4], _end_position_s(p1, v1, a1, s, Ji, T) + qh,
                     T0, j0, s, *T, lam, q_lo, q_hi)
    return dict(feasible=feas, duration=np.where(feas, out[0], np.inf), q_f=out[1], T0=out[2], j0=out[3],
                s=out[4], T=out[5:10], lam=out[10], q_lo=out[11], q_hi=out[12])


def maneuver_from_batch(batch: dict[str, np.ndarray], i: int, q0: float, v0: float, a0: float,
                        j_max: float) -> AxisManeuver:
    """Rebuild problem i of an :func:`intercept_batch` result as an AxisManeuver."""
    T = batch["T"][:, i]
    return _maneuver(q0, v0, a0, float(batch["T0"][i]), float(batch["j0"][i]), float(batch["s"][i]),
                     float(j_max), [float(x) for x in T])
