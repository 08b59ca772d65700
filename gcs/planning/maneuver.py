"""AxisManeuver: one axis's piecewise-constant-jerk maneuver, and its assembly from the family's arcs."""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcs.planning._jit import entry, interpreted
from gcs.planning.family import advance as _advance_kernel

_advance = interpreted(_advance_kernel)  # the same formula, run on numpy arrays and single floats here

N_ARCS = 6  # the bring-back arc and the family's five


@entry
def compact_arcs(T0: float, j0: float, s: float, J: float, T1: float, T2: float, T3: float, T4: float,
                 T5: float) -> tuple[int, float, float, float, float, float, float, float, float, float, float,
                                     float, float]:
    """(n, jerks[6], ends[6]): the arcs of a solution with the zero-length ones dropped (the first n
    entries are used), ends cumulative from t = 0."""
    js = (j0, s * J, 0.0, -s * J, 0.0, s * J)
    Ts = (T0, T1, T2, T3, T4, T5)
    jo = [0.0] * 6
    eo = [0.0] * 6
    n = 0
    t = 0.0
    for i in range(6):
        if Ts[i] > 0.0:
            t += Ts[i]
            jo[n] = js[i]
            eo[n] = t
            n += 1
    return (n, jo[0], jo[1], jo[2], jo[3], jo[4], jo[5], eo[0], eo[1], eo[2], eo[3], eo[4], eo[5])


def from_compact(q0: float, v0: float, a0: float, r: tuple) -> "AxisManeuver":
    """AxisManeuver from the (n, jerks[6], ends[6]) of :func:`compact_arcs` (floats, checked by the
    kernel that made them). Fills the fields directly: the dataclass __init__ is most of the cost
    of a scalar plan otherwise."""
    n = r[0]
    m = object.__new__(AxisManeuver)
    m.__dict__.update(q0=q0, v0=v0, a0=a0, jerks=r[1:1 + n], switch_times=r[7:7 + n])
    return m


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

    def knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(starts, q, v, a, jerk): arc start times [s] and the state at each (n + 1 entries, the last
        the end state), and each arc's jerk (a 0 appended for the rest after the end). Cached."""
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
        return float(self.knots()[1][-1])

    def sample(self, t: Any) -> tuple[Any, Any, Any, Any]:
        """(q [m], v [m/s], a [m/s^2], j [m/s^3]) at time(s) t [s]; holds the rest state after the end."""
        if type(t) is float or type(t) is int:
            return self._sample_scalar(float(t))
        starts, q, v, a, jerk = self.knots()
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
            starts, q, v, a, jerk = self.knots()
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
        starts, q, v, a, jerk = self.knots()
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
