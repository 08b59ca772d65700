"""Batch paths of one axis: loops over the scalar kernels, compiled (no per-problem Python work).

Each batch function runs exactly the scalar solution kernels of :mod:`gcs.planning.roots` and
:mod:`gcs.planning.family` element by element, so a batch answer is bit for bit the scalar one.
Inputs are 1-D float64 arrays of one length (the public wrappers in :mod:`gcs.planning.axis`
broadcast and validate).
"""

from __future__ import annotations

import numpy as np

from gcs.jit import entry, kernel
from gcs.planning.family import end_position, pre_arc, reach
from gcs.planning.roots import intercept_solution, to_rest_solution


@entry
def to_rest_duration_batch(q0, v0, a0, q_f, lo, hi, J):
    """Durations [s] of the to-rest maneuvers."""
    n = q0.shape[0]
    out = np.empty(n)
    for i in range(n):
        r = to_rest_solution(q0[i], v0[i], a0[i], q_f[i], lo[i], hi[i], J[i])
        out[i] = r[0] + r[4] + r[5] + r[6] + r[7] + r[8]
    return out


@entry
def intercept_batch_arrays(q0, v0, a0, q_hat, t_hat, lo, hi, J):
    """(feasible, out (13, n)), out's rows: duration (inf where infeasible), q_f, T0, j0, s, T1..T5,
    lam, q_lo, q_hi (see :func:`gcs.planning.axis.intercept_batch`)."""
    n = q0.shape[0]
    feas = np.empty(n, dtype=np.bool_)
    out = np.empty((13, n))
    for i in range(n):
        f, q_lo, q_hi, T0, j0, lam, s, T1, T2, T3, T4, T5 = intercept_solution(
            q0[i], v0[i], a0[i], q_hat[i], t_hat[i], lo[i], hi[i], J[i])
        feas[i] = f
        d = T0 + T1 + T2 + T3 + T4 + T5
        out[0, i] = d if f else np.inf
        _, _, q1, v1, a1 = pre_arc(q0[i], v0[i], a0[i], lo[i], hi[i], J[i])
        out[1, i] = end_position(q1, v1, a1, s, J[i], T1, T2, T3, T4, T5)
        out[2, i], out[3, i], out[4, i] = T0, j0, s
        out[5, i], out[6, i], out[7, i], out[8, i], out[9, i] = T1, T2, T3, T4, T5
        out[10, i], out[11, i], out[12, i] = lam, q_lo, q_hi
    return feas, out


@entry
def reach_batch(q0, v0, a0, t_hat, lo, hi, J):
    """(q_lo, q_hi) arrays: the reachable intervals at t_hat."""
    n = q0.shape[0]
    q_lo = np.empty(n)
    q_hi = np.empty(n)
    for i in range(n):
        q_lo[i], q_hi[i] = reach(q0[i], v0[i], a0[i], t_hat[i], lo[i], hi[i], J[i])
    return q_lo, q_hi


@kernel
def reach_margin_one(st, dt, x, lo, hi, J):
    """(ok, margin, worst axis) of one target x (3) at dt from state st (9): see
    :func:`reach_screen_batch`; the worst axis is the first of the smallest per-axis margins."""
    ok = True
    margin = np.inf
    worst = -1
    for k in range(3):
        q_lo, q_hi = reach(st[k], st[3 + k], st[6 + k], dt, lo[k], hi[k], J[k])
        span = max(q_hi - q_lo, 1e-9)
        m = min(x[k] - q_lo, q_hi - x[k]) / span
        if m < margin:
            margin = m
            worst = k
        if not (q_lo <= x[k] <= q_hi):
            ok = False
    return ok, margin, worst


@entry
def reach_screen_batch(st, dt, targets, lo, hi, J):
    """(ok, margin) per candidate: is targets[i] inside the reachable box at dt[i] from state st
    (9: p, v, a) with per-axis acceleration bounds lo, hi (3) and jerks J (3); margin is the
    smallest per-axis distance to the box's faces over the box's width (negative outside)."""
    n = dt.shape[0]
    ok = np.ones(n, dtype=np.bool_)
    margin = np.full(n, np.inf)
    for i in range(n):
        ok[i], margin[i], _ = reach_margin_one(st, dt[i], targets[i], lo, hi, J)
    return ok, margin
