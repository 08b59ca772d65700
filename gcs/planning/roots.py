"""The root-finds of one axis: to-rest and interception parameters of the family (compiled kernels).

To rest: the root ``P(lam) = q_f`` is found per saturation regime of :mod:`gcs.planning.family`'s
closed forms (the regime is read off the sign of G at the regime boundaries u = hi, D = L^2; inside
it a safeguarded Newton iteration from the secant point converges in a few steps), then polished
with one Newton step on the arc-by-arc end position; if the end residual is ever off, the reference
solver (doubling bracket, Illinois regula falsi) takes over.

Interception: safeguarded Newton on ``q(t_rel; lam)`` with its slope in closed form (switch-time
sensitivities), in the normalised coordinates of the side the root lies on.

Rounding is handled explicitly where the problem is ill-conditioned: where ``P(0)`` or
``q(t_hat; 0)`` is within rounding of the target, lam = 0 (P can be flat there, and the duration
goes like sqrt(lam)); where the target is within rounding of a reach limit, the limit (full
effort); and the second part's ``A2^2`` is formed as a multiple of lam where the shortest member
ends exactly at a = 0 (``family.d_from_push``), so that no sqrt(eps) error enters the arcs.

Every loop is capped at ``MAX_ITER`` steps: nothing may loop forever.
"""

from __future__ import annotations

import math

from gcs.jit import kernel
from gcs.planning.family import (dg_du, end_position, end_residual_scale, family_arcs, g_of_u, intercept_bracket,
                                 norm_consts, pos_slope_n, position_at, pre_arc, r1_fdf, r2_fdf, r3_fdf, r4_coeffs,
                                 r4_fdf, reach, u_min)

MAX_ITER = 200  # hard cap on every iterative loop
LAM_TOL = 1e-15  # absolute tolerance on lam of the reference solver, relative to the span hi - lo

# which function a Newton iteration runs on (numba passes no closures: a code selects it)
R1, R2, R3, INTERCEPT = 1, 2, 3, 4


@kernel
def _fdf(code: int, x: float, c0: float, c1: float, c2: float, c3: float, c4: float, c5: float, c6: float,
         c7: float, c8: float) -> tuple[float, float]:
    if code == R1:
        return r1_fdf(x, c0, c1)
    if code == R2:
        return r2_fdf(x, c0, c1, c2)
    if code == R3:
        return r3_fdf(x, c0, c1, c2)
    return pos_slope_n(x, c0, c1, c2, c3, c4, c5, c6, c7, c8)


@kernel
def newton(code: int, xl: float, xh: float, fl: float, fh: float, tol: float, x0: float, ftol: float,
           c0: float, c1: float, c2: float, c3: float, c4: float, c5: float, c6: float, c7: float,
           c8: float) -> float:
    """Root of F (selected by code, parameters c0..c8), increasing on [xl, xh] with F(xl) <= 0 <= F(xh):
    Newton from x0 (NaN: the secant point), bisection whenever a step would leave the (shrinking)
    bracket or stalls; at most MAX_ITER steps; stops at |F| <= ftol (the rounding level of F)."""
    if fl >= 0.0:
        return xl
    if fh <= 0.0:
        return xh
    x = xl - fl * (xh - xl) / (fh - fl) if math.isnan(x0) else x0
    if not xl < x < xh:
        x = 0.5 * (xl + xh)
    f_prev = math.inf
    for _ in range(MAX_ITER):
        f, df = _fdf(code, x, c0, c1, c2, c3, c4, c5, c6, c7, c8)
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


# --------------------------------------------------------------------------- to rest


@kernel
def root_u(X: float, C0: float, L: float, hi: float, um: float, G0: float, tol: float) -> float:
    """First push u >= um of the normalised member with G(u) = 0, given G(um) = G0 < 0."""
    nan = math.nan
    L2 = L * L
    if um < hi:
        Ghi = g_of_u(X, C0, L, hi, hi)
        if Ghi >= 0.0:  # A1 = u; D = u^2 - X >= L^2 for |u| >= us (u < 0 only when X <= 0)
            XL = X + L2
            us = math.sqrt(XL) if XL > 0.0 else 0.0
            if XL <= 0.0 or um >= us:
                return newton(R2, um, hi, G0, Ghi, tol, nan, 0.0, X, C0, L, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            ul, Gl = um, G0
            if um < -us:
                Gs = C0 + X * us + L2 * L - us * L2
                if Gs >= 0.0:
                    return newton(R2, um, -us, G0, Gs, tol, nan, 0.0, X, C0, L, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                ul, Gl = -us, Gs
            if us < hi:
                Gs = C0 - X * us + L2 * L + us * L2
                if Gs < 0.0:
                    return newton(R2, us, hi, Gs, Ghi, tol, nan, 0.0, X, C0, L, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
                ur, Gr = us, Gs
            else:
                ur, Gr = hi, Ghi
            d = ul * ul - X
            wl = ul + (math.sqrt(d) if d > 0.0 else 0.0)
            d = ur * ur - X
            wr = ur + (math.sqrt(d) if d > 0.0 else 0.0)
            w = newton(R1, wl, wr, Gl, Gr, tol, nan, 0.0, X, C0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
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
            m = newton(R3, ml, L, Gl, Gs, tol, nan, 0.0, X, C0, hi, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
            return hi + max((m * m - c) / hi, hl)
        hl = hs
    alpha, beta, gamma = r4_coeffs(X, C0, L, hi)
    disc = beta * beta - 4.0 * alpha * gamma
    r = math.sqrt(disc) if disc > 0.0 else 0.0
    h = -2.0 * gamma / (beta + r) if beta > 0.0 else (r - beta) / (2.0 * alpha)
    G, dG = r4_fdf(h, X, C0, L, hi)  # one polishing Newton step on the unexpanded form
    if dG > 0.0:
        h -= G / dG
    return hi + max(h, hl)


@kernel
def g_noise(ps: float, v: float, a: float, J: float, X: float, um: float) -> float:
    """Rounding-noise level of G at lam = 0 (ps: magnitude of the positions subtracted into p).

    Where |G(lam = 0)| is below it, lam = 0 is taken as the root: P can be flat there (a start
    on the final-arc switching curve, or at an acceleration bound), where the root in lam is
    ill-conditioned but lam = 0, the shortest member, is the answer.
    """
    d = um * um + abs(X)
    return 1e-15 * (J * J * ps + abs(a) * (a * a + J * abs(v)) + d * (math.sqrt(d) + abs(um)))


@kernel
def to_rest_lam(p: float, v: float, a: float, lo: float, hi: float, J: float, ps: float) -> float:
    """lam of the to-rest maneuver from relative position p (target at 0), closed-form regimes.

    ps: magnitude of the positions whose difference is p (sets the noise level of lam = 0).
    """
    tol = 1e-16 * (hi - lo)
    um = u_min(v, a, hi, J)
    X, C0 = norm_consts(p, v, a, J)
    G0 = g_of_u(X, C0, -lo, hi, um)
    if abs(G0) <= g_noise(ps + abs(p), v, a, J, X, um):
        return 0.0
    if G0 < 0.0:
        u = root_u(X, C0, -lo, hi, um, G0, tol)
        return max(u - um, 0.0)
    um = u_min(-v, -a, -lo, J)
    X, C0 = norm_consts(-p, -v, -a, J)
    G0 = g_of_u(X, C0, hi, -lo, um)
    if G0 >= 0.0:
        return 0.0
    u = root_u(X, C0, hi, -lo, um, G0, tol)
    return -max(u - um, 0.0)


@kernel
def polish_lam(p: float, v: float, a: float, lo: float, hi: float, J: float, lam: float, res: float) -> float:
    """One Newton step on the arc-by-arc final position (residual res at lam), slope in closed form.

    The closed forms lose digits where J^2 p dominates G; the arc-by-arc position does not.
    """
    if lam >= 0.0:
        vn, an, pn, lon, hin = v, a, p, lo, hi
    else:
        vn, an, pn, lon, hin = -v, -a, -p, -hi, -lo
    um = u_min(vn, an, hin, J)
    X, C0 = norm_consts(pn, vn, an, J)
    dG = dg_du(X, C0, -lon, hin, um + abs(lam))
    if not dG > 0.0:
        return lam
    return lam - res * J * J / dG


@kernel
def to_rest_arcs(p: float, v: float, a: float, lo: float, hi: float, J: float, ps: float
                 ) -> tuple[float, float, float, float, float, float, float]:
    """(lam, s, T1..T5) of the to-rest maneuver from relative position p: closed-form regimes, one
    polishing Newton step on the arc-by-arc final position, reference solver as safeguard."""
    lam = to_rest_lam(p, v, a, lo, hi, J, ps)
    s, T1, T2, T3, T4, T5 = family_arcs(v, a, lo, hi, J, lam)
    res = end_position(p, v, a, s, J, T1, T2, T3, T4, T5)
    if abs(res) > 1e-15 * (1.0 + abs(p) + ps) and lam != 0.0:
        lam2 = polish_lam(p, v, a, lo, hi, J, lam, res)
        s2, U1, U2, U3, U4, U5 = family_arcs(v, a, lo, hi, J, lam2)
        res2 = end_position(p, v, a, s2, J, U1, U2, U3, U4, U5)
        if abs(res2) < abs(res):
            lam, s, T1, T2, T3, T4, T5, res = lam2, s2, U1, U2, U3, U4, U5, res2
    d = T1 + T2 + T3 + T4 + T5
    if not abs(res) <= 1e-9 * (1.0 + abs(p)) + 1e-12 * end_residual_scale(v, a, J, d):
        # safeguard (not expected to trigger): the reference root-find
        lam = to_rest_lam_ref(p, v, a, lo, hi, J)
        s, T1, T2, T3, T4, T5 = family_arcs(v, a, lo, hi, J, lam)
    return lam, s, T1, T2, T3, T4, T5


# --------------------------------------------------------------------------- reference (Illinois)

END, AT_T = 0, 1  # what the reference root-find zeroes: the end position, or the position at t


@kernel
def _family_f(kind: int, lam: float, p: float, v: float, a: float, lo: float, hi: float, J: float,
              t: float) -> float:
    s, T1, T2, T3, T4, T5 = family_arcs(v, a, lo, hi, J, lam)
    if kind == END:
        return end_position(p, v, a, s, J, T1, T2, T3, T4, T5)
    return position_at(p, v, a, s, J, T1, T2, T3, T4, T5, t)


@kernel
def illinois(kind: int, a_: float, b: float, fa: float, fb: float, tol: float, p: float, v: float, a: float,
             lo: float, hi: float, J: float, t: float) -> float:
    """Root of increasing f on [a_, b] with fa <= 0 <= fb (Illinois + bisection), f the family's
    end position (kind END) or position at t (AT_T). Stops when the bracket is a few ulps wide
    (relative) or narrower than tol (absolute)."""
    side = 0
    width_prev = b - a_
    for it in range(MAX_ITER):
        if fa == 0.0:
            return a_
        if fb == 0.0:
            return b
        width = b - a_
        if width <= 4e-16 * max(abs(a_), abs(b)) + tol:
            break
        if it % 3 == 2 and width > 0.5 * width_prev:
            c = 0.5 * (a_ + b)  # regula falsi stalled: bisect
            width_prev = width
        else:
            c = b - fb * (b - a_) / (fb - fa)
            if not a_ < c < b:
                c = 0.5 * (a_ + b)
            if it % 3 == 2:
                width_prev = width
        fc = _family_f(kind, c, p, v, a, lo, hi, J, t)
        if fc < 0.0:
            a_, fa = c, fc
            if side == -1:
                fb *= 0.5
            side = -1
        else:
            b, fb = c, fc
            if side == 1:
                fa *= 0.5
            side = 1
    return a_ if abs(fa) <= abs(fb) else b


@kernel
def to_rest_lam_ref(p: float, v: float, a: float, lo: float, hi: float, J: float) -> float:
    """lam of the to-rest maneuver from relative position p (target at 0), the reference solver
    (generic arcs, bracketing by doubling away from 0, Illinois): the safeguard of the fast path
    and the yardstick of its tests. Raises ValueError where floating point cannot hold the problem."""
    f0 = _family_f(END, 0.0, p, v, a, lo, hi, J, 0.0)
    if f0 == 0.0:
        return 0.0
    span = hi - lo
    # a first |lam| of the right size: with a hold at ~span/2, T2 ~ sqrt(2|p|/(span/2))
    step = span + J * math.sqrt(4.0 * abs(p) / span) * 0.5
    direction = 1.0 if f0 < 0.0 else -1.0
    prev, fprev = 0.0, f0
    lam = direction * step
    for _ in range(MAX_ITER):
        fl = _family_f(END, lam, p, v, a, lo, hi, J, 0.0)
        if not math.isfinite(fl):
            raise ValueError("problem too large to solve in floating point")
        if (fl >= 0.0) if direction > 0 else (fl <= 0.0):
            if direction > 0:
                return illinois(END, prev, lam, fprev, fl, LAM_TOL * span, p, v, a, lo, hi, J, 0.0)
            return illinois(END, lam, prev, fl, fprev, LAM_TOL * span, p, v, a, lo, hi, J, 0.0)
        prev, fprev = lam, fl
        lam *= 2.0
    raise ValueError("could not bracket the solution")


@kernel
def intercept_lam_ref(p: float, v: float, a: float, lo: float, hi: float, J: float, t_rel: float) -> float:
    """lam of the interception maneuver through relative position 0 at t_rel (reference: Illinois
    on the generic position at t, the root on the side of lam = 0 where it lies)."""
    lam_lo, lam_hi = intercept_bracket(v, a, lo, hi, J, t_rel)
    f_lo = _family_f(AT_T, lam_lo, p, v, a, lo, hi, J, t_rel)
    f_hi = _family_f(AT_T, lam_hi, p, v, a, lo, hi, J, t_rel)
    if f_lo >= 0.0:
        return lam_lo
    if f_hi <= 0.0:
        return lam_hi
    f0 = _family_f(AT_T, 0.0, p, v, a, lo, hi, J, t_rel)
    if f0 == 0.0:
        return 0.0
    tol = LAM_TOL * (hi - lo)
    if f0 > 0.0:
        return illinois(AT_T, lam_lo, 0.0, f_lo, f0, tol, p, v, a, lo, hi, J, t_rel)
    return illinois(AT_T, 0.0, lam_hi, f0, f_hi, tol, p, v, a, lo, hi, J, t_rel)


# --------------------------------------------------------------------------- interception


@kernel
def intercept_lam(p: float, v: float, a: float, lo: float, hi: float, J: float, t_rel: float, ps: float,
                  d_lo: float, d_hi: float) -> float:
    """lam of the interception maneuver through relative position 0 at t_rel: safeguarded Newton
    on q(t_rel; lam) (increasing in lam) with the slope in closed form, in the normalised
    coordinates of the side the root lies on.

    d_lo, d_hi: the reach limits relative to the target (q(t_rel) at the two ends of the bracket).
    """
    um = u_min(v, a, hi, J)
    X = a * a / 2.0 - J * v
    f0, d0 = pos_slope_n(0.0, t_rel, v, a, p, -lo, hi, J, um, X)
    # rounding level of q(t_rel); within it of 0, lam = 0 (the duration goes like sqrt(lam) there
    # when the shortest member ends with a = 0 exactly) and of a reach limit, the limit itself
    # (q is flat, cubic, in lam there)
    noise = 1e-15 * (ps + abs(p) + t_rel * (abs(v) + t_rel * (abs(a) + t_rel * J)))
    if abs(f0) <= noise:
        return 0.0
    lam_lo, lam_hi = intercept_bracket(v, a, lo, hi, J, t_rel)
    if f0 > 0.0:
        sg, pn, vn, an, hin, L, al_end = -1.0, -p, -v, -a, -lo, hi, -lam_lo
        um = u_min(vn, an, hin, J)
        X = an * an / 2.0 - J * vn
        x0 = math.nan
        q_end = -d_lo
    else:
        sg, pn, vn, an, hin, L, al_end = 1.0, p, v, a, hi, -lo, lam_hi
        x0 = -f0 / d0 if d0 > 0.0 else math.nan
        q_end = d_hi
    if q_end <= noise:
        return sg * al_end
    al = newton(INTERCEPT, 0.0, al_end, -abs(f0), q_end, 1e-16 * (hi - lo), x0, 0.25 * noise,
                t_rel, vn, an, pn, L, hin, J, um, X)
    return sg * al


# --------------------------------------------------------------------------- from a raw state


@kernel
def to_rest_solution(q0: float, v0: float, a0: float, q_f: float, lo: float, hi: float, J: float
                     ) -> tuple[float, float, float, float, float, float, float, float, float]:
    """(T0, j0, lam, s, T1..T5) of the time-optimal maneuver from (q0, v0, a0) to q_f at rest:
    the bring-back arc (T0, j0), then the family member lam."""
    T0, j0, q1, v1, a1 = pre_arc(q0, v0, a0, lo, hi, J)
    lam, s, T1, T2, T3, T4, T5 = to_rest_arcs(q1 - q_f, v1, a1, lo, hi, J, abs(q1) + abs(q_f))
    return T0, j0, lam, s, T1, T2, T3, T4, T5


@kernel
def intercept_solution(q0: float, v0: float, a0: float, q_hat: float, t_hat: float, lo: float, hi: float,
                       J: float) -> tuple[bool, float, float, float, float, float, float, float, float, float,
                                          float, float]:
    """(feasible, q_lo, q_hi, T0, j0, lam, s, T1..T5): the maneuver through q_hat at t_hat that then
    comes to rest earliest. Where q_hat is outside the reach [q_lo, q_hi] the maneuver returned
    is the full-effort one towards it (the bracket end), and feasible is False."""
    q_lo, q_hi = reach(q0, v0, a0, t_hat, lo, hi, J)
    T0, j0, q1, v1, a1 = pre_arc(q0, v0, a0, lo, hi, J)
    feasible = q_lo <= q_hat <= q_hi
    if t_hat < T0:
        # interception during the bring-back arc: the reach interval is one point; afterwards
        # come to rest as early as possible, which is the family member without a first push
        lam = 0.0
    elif not feasible:
        lam_lo, lam_hi = intercept_bracket(v1, a1, lo, hi, J, t_hat - T0)
        lam = lam_lo if q_hat < q_lo else lam_hi
    else:
        lam = intercept_lam(q1 - q_hat, v1, a1, lo, hi, J, t_hat - T0, abs(q1) + abs(q_hat), q_lo - q_hat,
                            q_hi - q_hat)
    s, T1, T2, T3, T4, T5 = family_arcs(v1, a1, lo, hi, J, lam)
    return feasible, q_lo, q_hi, T0, j0, lam, s, T1, T2, T3, T4, T5
