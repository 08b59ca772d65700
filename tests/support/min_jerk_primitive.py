"""Test oracle: the minimum-jerk motion primitive of Mueller, Hehn & D'Andrea (IEEE T-RO 2015).

Written from the paper for the acceptance test, not product code. Per axis the primitive minimises
the integral of jerk squared from (p0, v0, a0) at t = 0 to a fixed position at t = T. For an
interception the final velocity and acceleration are free (the paper's "position only" case), so
the costates of velocity and acceleration vanish at T, which fixes the polynomial

    s(t) = alpha t^5/120 + beta t^4/24 + gamma t^3/6 + a0 t^2/2 + v0 t + p0,
    alpha = 20 dp / T^5,  beta = -20 dp / T^4,  gamma = 10 dp / T^3,
    dp = p_f - p0 - v0 T - a0 T^2 / 2

(j(T) = 0 and j'(T) = 0, the free-end conditions, and s(T) = p_f are checked in the tests).

Feasibility (paper Section V): the collective thrust f = s'' + g e_z must stay in [f_min, f_max]
and the roll/pitch rates |omega| = |f x j| / |f|^2 at most omega_max along [0, T]. The paper uses a
recursive sufficient test (bounding |omega| <= |j| / |f| on sections); this oracle instead checks
|f| exactly (extremes of |f|^2, a degree-6 polynomial, at the real roots of its derivative) and
|omega| exactly on a fine grid (``N_SAMPLES`` points). A grid can only miss a violation, never invent
one, so the oracle says "flies" at least as often as the exact test: that makes the acceptance test
stricter for the planner, not looser.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

N_SAMPLES = 4001


@dataclass(frozen=True)
class Primitive:
    """Coefficients per axis: rows (alpha, beta, gamma, a0, v0, p0), shape (6, 3)."""

    coeffs: np.ndarray
    T: float

    def state(self, t):
        """(p, v, a, j), each (..., 3), at times t in [0, T]."""
        t = np.asarray(t, dtype=float)[..., None]
        al, be, ga, a0, v0, p0 = self.coeffs
        p = al * t ** 5 / 120 + be * t ** 4 / 24 + ga * t ** 3 / 6 + a0 * t ** 2 / 2 + v0 * t + p0
        v = al * t ** 4 / 24 + be * t ** 3 / 6 + ga * t ** 2 / 2 + a0 * t + v0
        a = al * t ** 3 / 6 + be * t ** 2 / 2 + ga * t + a0
        j = al * t ** 2 / 2 + be * t + ga
        return p, v, a, j


def primitive(p0, v0, a0, p_f, T: float) -> Primitive:
    """The minimum-jerk primitive to position p_f at T with free final velocity and acceleration."""
    p0, v0, a0, p_f = (np.asarray(x, dtype=float) for x in (p0, v0, a0, p_f))
    dp = p_f - p0 - v0 * T - a0 * T * T / 2
    return Primitive(np.stack([20 * dp / T ** 5, -20 * dp / T ** 4, 10 * dp / T ** 3, a0, v0, p0]), float(T))


@dataclass(frozen=True)
class Check:
    f_min: float   # smallest |f| on [0, T] [m/s^2] (exact)
    f_max: float   # largest |f| [m/s^2] (exact)
    omega: float   # largest |omega_xy| on the grid [rad/s]
    jerk: float    # largest per-axis |jerk| [m/s^3] (exact: |j| is largest at an end or the vertex)


def check(pr: Primitive, g: float) -> Check:
    """Thrust, body-rate and jerk extremes of a primitive over [0, T]."""
    T = pr.T
    al, be, ga, a0, _, _ = pr.coeffs
    # f_k(t) = al t^3/6 + be t^2/2 + ga t + a0 (+ g on z): |f|^2 is a degree-6 polynomial
    polys = [np.array([al[k] / 6, be[k] / 2, ga[k], a0[k] + (g if k == 2 else 0.0)]) for k in range(3)]
    f2 = sum(np.polymul(q, q) for q in polys)
    roots = np.roots(np.polyder(f2)) if np.any(np.polyder(f2)) else np.array([])
    ts = [0.0, T] + [r.real for r in roots if abs(r.imag) < 1e-9 and 0.0 < r.real < T]
    fn = np.sqrt(np.maximum([np.polyval(f2, t) for t in ts], 0.0))
    t = np.linspace(0.0, T, N_SAMPLES)
    _, _, a, j = pr.state(t)
    f = a + np.array([0.0, 0.0, g])
    omega = np.linalg.norm(np.cross(f, j), axis=-1) / np.maximum(np.einsum("ij,ij->i", f, f), 1e-300)
    # j_k(t) = al t^2/2 + be t + ga: extremes at the ends or at t = -be/al
    tj = [0.0, T] + [float(-be[k] / al[k]) for k in range(3) if al[k] != 0.0 and 0.0 < -be[k] / al[k] < T]
    jerk = max(float(np.max(np.abs(pr.state(np.array(tj))[3]))), 0.0)
    return Check(float(fn.min()), float(fn.max()), float(omega.max()), jerk)
