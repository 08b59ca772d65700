"""AxisManeuver: one axis's piecewise-constant-jerk maneuver, and its assembly from the family's arcs."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from gcs.jit import entry, interpreted, kernel
from gcs.planning.family import advance as _advance_kernel

_advance = interpreted(_advance_kernel)  # the same formula, run on numpy arrays and single floats here

N_ARCS = 6  # the bring-back arc and the family's five


@kernel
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


_new = object.__new__


def from_kernel(r: tuple) -> "AxisManeuver":
    """AxisManeuver from a kernel's (n, q0, v0, a0, jerks[6], ends[6]) (floats, checked by the kernel
    that made them): the tuple is kept as it is, nothing is copied or converted."""
    m = _new(AxisManeuver)
    m._r = r
    m._cache = None
    return m


class AxisManeuver:
    """A piecewise-constant-jerk maneuver of one axis, starting at t = 0 (immutable).

    ``jerks[i]`` [m/s^3] acts until ``switch_times[i]`` [s] (cumulative end
    times, non-decreasing; the last equals ``duration``). After the end the
    axis rests at ``q_f`` with zero velocity and acceleration.

    Not a dataclass: a scalar plan is one compiled call and one of these, and building a frozen
    dataclass costs about as much as the call itself. This keeps the kernel's output tuple
    ``(n, q0, v0, a0, jerks[6], ends[6])`` as it is and reads the fields from it. Immutable like a
    frozen dataclass (slots, read-only properties; only the private slots can be written) and
    compared and hashed by value.
    """

    __slots__ = ("_r", "_cache")

    def __init__(self, q0: float, v0: float, a0: float, jerks: tuple[float, ...],
                 switch_times: tuple[float, ...]) -> None:
        js = tuple(float(j) for j in jerks)
        ts = tuple(float(t) for t in switch_times)
        if len(js) != len(ts) or len(js) > N_ARCS:
            raise ValueError(f"need as many jerks as switch times, at most {N_ARCS}: got {len(js)} and {len(ts)}")
        pad = (0.0,) * (N_ARCS - len(js))
        self._r = (len(js), float(q0), float(v0), float(a0)) + js + pad + ts + pad
        self._cache = None

    q0 = property(lambda self: self._r[1], doc="Initial position [m].")
    v0 = property(lambda self: self._r[2], doc="Initial velocity [m/s].")
    a0 = property(lambda self: self._r[3], doc="Initial acceleration [m/s^2].")

    @property
    def jerks(self) -> tuple[float, ...]:
        """Jerk of each arc [m/s^3]."""
        return self._r[4:4 + self._r[0]]

    @property
    def switch_times(self) -> tuple[float, ...]:
        """End time of each arc [s], cumulative from t = 0."""
        return self._r[4 + N_ARCS:4 + N_ARCS + self._r[0]]

    def __eq__(self, other: object) -> bool:
        return type(other) is AxisManeuver and self._r == other._r  # type: ignore[attr-defined]

    def __hash__(self) -> int:
        return hash(self._r)

    def __repr__(self) -> str:
        return (f"AxisManeuver(q0={self.q0!r}, v0={self.v0!r}, a0={self.a0!r}, jerks={self.jerks!r}, "
                f"switch_times={self.switch_times!r})")

    @property
    def kernel_tuple(self) -> tuple:
        """(n, q0, v0, a0, jerks[6], ends[6]): the maneuver as the compiled kernels read it (see
        :func:`from_kernel`; e.g. :func:`gcs.planning.finish.stop_verdict`)."""
        return self._r

    @property
    def duration(self) -> float:
        """Time to rest [s]."""
        n = self._r[0]
        return self._r[3 + N_ARCS + n] if n else 0.0

    def knots(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(starts, q, v, a, jerk): arc start times [s] and the state at each (n + 1 entries, the last
        the end state), and each arc's jerk (a 0 appended for the rest after the end). Cached."""
        if self._cache is not None:
            return self._cache
        n = self._r[0]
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
        self._cache = (starts, q, v, a, jerk)
        return self._cache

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
        n = self._r[0]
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
        """:meth:`sample` for one Python float: the arcs stepped through on floats (the controller's
        hot path, a sample or two per plan: cheaper than building the knots)."""
        r = self._r
        q, v, a = r[1], r[2], r[3]
        prev = 0.0
        for i in range(r[0]):
            j, end = r[4 + i], r[4 + N_ARCS + i]
            if t < end:
                q, v, a = _advance(q, v, a, j, max(t - prev, 0.0))
                return q, v, a, j
            q, v, a = _advance(q, v, a, j, end - prev)
            prev = end
        return q, 0.0, 0.0, 0.0

    def extrema(self) -> tuple[float, float]:
        """(q_min, q_max) [m] over the whole maneuver, from the piecewise-cubic form (:func:`arc_extrema`)."""
        lo, hi = arc_extrema(np.array(self._r, dtype=float))
        return float(lo), float(hi)

    def state_at(self, t: float) -> tuple[float, float, float]:
        """(q, v, a) at scalar time t [s]."""
        q, v, a, _ = self.sample(float(t))
        return q, v, a


@kernel
def sample_arcs(r: np.ndarray, t: float) -> tuple[float, float, float, float]:
    """(q, v, a, j) at t [s] of the maneuver whose kernel tuple is ``r`` (16,), the rest state after its
    end: :meth:`AxisManeuver._sample_scalar`'s arithmetic, for the kernels that read maneuvers."""
    q, v, a = r[1], r[2], r[3]
    prev = 0.0
    for i in range(int(r[0])):
        j, end = r[4 + i], r[4 + N_ARCS + i]
        if t < end:
            q, v, a = _advance_kernel(q, v, a, j, max(t - prev, 0.0))
            return q, v, a, j
        q, v, a = _advance_kernel(q, v, a, j, end - prev)
        prev = end
    return q, 0.0, 0.0, 0.0


@entry
def arc_extrema(r: np.ndarray) -> tuple[float, float]:
    """(q_min, q_max) [m] of the maneuver whose kernel tuple is ``r`` (16,): the arc ends and the zeros of
    the velocity inside each arc (:meth:`AxisManeuver.extrema`; the stop check's kernel calls it too)."""
    n = int(r[0])
    q, v, a = r[1], r[2], r[3]
    lo = hi = q
    prev = 0.0
    for i in range(n):
        j, end = r[4 + i], r[4 + N_ARCS + i]
        T = end - prev
        q1, v1, a1 = _advance_kernel(q, v, a, j, T)
        if T > 0.0:
            lo, hi = min(lo, q1), max(hi, q1)
            if j == 0.0:
                if a != 0.0:
                    tau = -v / a
                    if 0.0 < tau < T:
                        x = _advance_kernel(q, v, a, j, tau)[0]
                        lo, hi = min(lo, x), max(hi, x)
            else:
                disc = a * a - 2.0 * j * v
                if disc >= 0.0:
                    rt = math.sqrt(disc)
                    for tau in ((-a - rt) / j, (-a + rt) / j):
                        if 0.0 < tau < T:
                            x = _advance_kernel(q, v, a, j, tau)[0]
                            lo, hi = min(lo, x), max(hi, x)
        q, v, a = q1, v1, a1
        prev = end
    return min(lo, q), max(hi, q)
