"""One axis, the public API: time-optimal to-rest maneuvers, reachable sets, interception.

The axis is a triple integrator ``q''' = j`` with ``|j| <= j_max`` and ``a_lo <= q'' <= a_hi``
(``a_lo < 0 < a_hi``), no velocity bound (paper Sections III-IV). The maths lives in one place
each, as compiled kernels (:mod:`gcs.jit`):

* :mod:`gcs.planning.family`: the family of candidate maneuvers, its arcs, reach and closed forms;
* :mod:`gcs.planning.roots`: the to-rest and interception root-finds (and their references);
* :mod:`gcs.planning.batch`: the same kernels looped over arrays;
* :mod:`gcs.planning.maneuver`: :class:`AxisManeuver`.

This module validates input (a ValueError naming the argument), converts, and assembles results.
Validation runs inside the kernels on the scalar paths (the named error is then built here), and
the scalar paths call the compiled code without numba's type dispatch (``gcs.jit.FloatEntries``), so
a good call costs one compiled call and one small object that keeps the kernel's tuple.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.planning import batch
from gcs.jit import FloatEntries, entry, kernel
from gcs.planning.maneuver import AxisManeuver, compact_arcs, from_kernel
from gcs.planning.roots import intercept_solution, to_rest_solution

__all__ = [
    "AxisManeuver",
    "to_rest",
    "to_rest_duration",
    "reachable_interval",
    "intercept",
    "intercept_batch",
    "maneuver_from_batch",
]

_BAD = (-1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
_NONE = (-2, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@kernel
def _args_ok(q0: float, v0: float, a0: float, q: float, lo: float, hi: float, J: float) -> bool:
    return (math.isfinite(q0) and math.isfinite(v0) and math.isfinite(a0) and math.isfinite(q)
            and math.isfinite(lo) and math.isfinite(hi) and math.isfinite(J) and lo < 0.0 < hi and J > 0.0)


@entry
def _maneuver_tuple(q0: float, v0: float, a0: float, T0: float, j0: float, s: float, J: float, T1: float, T2: float,
                    T3: float, T4: float, T5: float):
    """(n, q0, v0, a0, jerks[6], ends[6]): what :func:`gcs.planning.maneuver.from_kernel` keeps."""
    r = compact_arcs(T0, j0, s, J, T1, T2, T3, T4, T5)
    return (r[0], q0, v0, a0, r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11], r[12])


@entry
def _to_rest_kernel(q0: float, v0: float, a0: float, q_f: float, lo: float, hi: float, J: float):
    if not _args_ok(q0, v0, a0, q_f, lo, hi, J):
        return _BAD
    T0, j0, _, s, T1, T2, T3, T4, T5 = to_rest_solution(q0, v0, a0, q_f, lo, hi, J)
    return _maneuver_tuple(q0, v0, a0, T0, j0, s, J, T1, T2, T3, T4, T5)


@entry
def _intercept_kernel(q0: float, v0: float, a0: float, q_hat: float, t_hat: float, lo: float, hi: float,
                      J: float):
    if not (_args_ok(q0, v0, a0, q_hat, lo, hi, J) and math.isfinite(t_hat) and t_hat >= 0.0):
        return _BAD
    feasible, _, _, T0, j0, _, s, T1, T2, T3, T4, T5 = intercept_solution(q0, v0, a0, q_hat, t_hat, lo, hi, J)
    if not feasible:
        return _NONE
    return _maneuver_tuple(q0, v0, a0, T0, j0, s, J, T1, T2, T3, T4, T5)


# the scalar paths call the compiled code directly: no type dispatch, arguments converted like float()
_calls = FloatEntries(to_rest=(_to_rest_kernel, 7), intercept=(_intercept_kernel, 8))


def to_rest(q0: float, v0: float, a0: float, q_f: float, a_lo: float, a_hi: float,
            j_max: float) -> AxisManeuver:
    """Time-optimal maneuver from (q0 [m], v0 [m/s], a0 [m/s^2]) to q_f [m] at rest.

    Bounds: a_lo < 0 < a_hi [m/s^2], j_max > 0 [m/s^3]. An a0 outside the
    bounds is first brought back to the violated bound with full jerk.
    """
    try:
        r = _calls.to_rest(q0, v0, a0, q_f, a_lo, a_hi, j_max)
    except TypeError:
        r = None  # not a real number
    if r is None or r[0] < 0:
        _check_state(q0, v0, a0)
        _finite("q_f", q_f)
        _check_bounds(a_lo, a_hi, j_max)
        _not_real("to_rest", r)
    return from_kernel(r)


def intercept(q0: float, v0: float, a0: float, q_hat: float, t_hat: float, a_lo: float, a_hi: float,
              j_max: float) -> AxisManeuver | None:
    """The maneuver through q_hat [m] at t_hat [s] that then comes to rest earliest.

    None when q_hat lies outside :func:`reachable_interval` at t_hat.
    """
    try:
        r = _calls.intercept(q0, v0, a0, q_hat, t_hat, a_lo, a_hi, j_max)
    except TypeError:
        r = None  # not a real number
    if r is None or r[0] < 0:
        if r is not None and r[0] == -2:
            return None
        _check_state(q0, v0, a0)
        _finite("q_hat", q_hat)
        _finite("t_hat", t_hat)
        _check_bounds(a_lo, a_hi, j_max)
        if r is not None and t_hat < 0.0:
            raise ValueError(f"t_hat must be >= 0 s, got {t_hat!r}")
        _not_real("intercept", r)
    return from_kernel(r)


def _flat(*xs: Any) -> tuple[tuple[int, ...], list[np.ndarray]]:
    """Broadcast to one shape; (shape, contiguous 1-D float64 arrays)."""
    arrs = np.broadcast_arrays(*(np.asarray(x, dtype=float) for x in xs))
    shape = arrs[0].shape
    return shape, [np.ascontiguousarray(a).ravel() for a in arrs]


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
    shape, args = _flat(q0, v0, a0, t_hat, a_lo, a_hi, j_max)
    q_lo, q_hi = batch.reach_batch(*args)
    if shape == ():
        return float(q_lo[0]), float(q_hi[0])
    return q_lo.reshape(shape), q_hi.reshape(shape)


def to_rest_duration(q0: Any, v0: Any, a0: Any, q_f: Any, a_lo: Any, a_hi: Any, j_max: Any) -> np.ndarray:
    """Durations [s] of the time-optimal to-rest maneuvers, vectorised with numpy broadcasting."""
    _check_state(q0, v0, a0)
    _finite("q_f", q_f)
    _check_bounds(a_lo, a_hi, j_max)
    shape, args = _flat(q0, v0, a0, q_f, a_lo, a_hi, j_max)
    return batch.to_rest_duration_batch(*args).reshape(shape)


def intercept_batch(q0: Any, v0: Any, a0: Any, q_hat: Any, t_hat: Any, a_lo: Any, a_hi: Any,
                    j_max: Any) -> dict[str, np.ndarray]:
    """Vectorised interception for many problems at once (the 3D planner's searches, the timing scan).

    Returns arrays: ``feasible`` (bool), ``duration`` [s] (inf where infeasible),
    ``q_f`` [m], the arc description ``T0, j0, s, T`` (T: 5 rows) to rebuild maneuvers
    (:func:`maneuver_from_batch`), ``lam`` and the reach ``q_lo, q_hi`` [m].
    Inputs must already be validated by the caller.
    """
    _, args = _flat(q0, v0, a0, q_hat, t_hat, a_lo, a_hi, j_max)
    feas, out = batch.intercept_batch_arrays(*args)
    return dict(feasible=feas, duration=out[0], q_f=out[1], T0=out[2], j0=out[3], s=out[4], T=out[5:10],
                lam=out[10], q_lo=out[11], q_hi=out[12])


def maneuver_from_batch(res: dict[str, np.ndarray], i: int, q0: float, v0: float, a0: float,
                        j_max: float) -> AxisManeuver:
    """Rebuild problem i of an :func:`intercept_batch` result as an AxisManeuver."""
    T = [float(x) for x in res["T"][:, i]]
    return from_kernel(_maneuver_tuple(float(q0), float(v0), float(a0), float(res["T0"][i]), float(res["j0"][i]),
                                       float(res["s"][i]), float(j_max), *T))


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
    if np.any(np.asarray(a_lo) >= 0.0):
        raise ValueError(f"a_lo must be < 0 m/s^2, got {a_lo!r}")
    if np.any(np.asarray(a_hi) <= 0.0):
        raise ValueError(f"a_hi must be > 0 m/s^2, got {a_hi!r}")
    if np.any(np.asarray(j_max) <= 0.0):
        raise ValueError(f"j_max must be > 0 m/s^3, got {j_max!r}")


def _not_real(fn: str, r: tuple | None) -> None:
    """After the validators passed: the arguments were not all real numbers (r None), or the kernel
    refused what the validators accept (a bug)."""
    if r is None:
        raise TypeError(f"{fn} takes real numbers (float, int or numpy scalars)")
    raise AssertionError(f"{fn}: the kernel refused arguments the validators accept")  # pragma: no cover


def _check_state(q0: Any, v0: Any, a0: Any) -> None:
    _finite("q0", q0)
    _finite("v0", v0)
    _finite("a0", a0)
