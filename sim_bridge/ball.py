"""The ball: ballistic flight with quadratic drag, dv/dt = -g e_z - k |v| v.

Pure: :func:`step_ball` maps (state, dt) to the next state. RK4 at the physics
rate (the thrower solves its aim with the same integrator, so aim and flight
agree to round-off). The floor stops it: it lands and rests there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class BallParams:
    g_mps2: float = 9.81
    drag_per_m: float = 0.05
    """k in dv/dt = -g e_z - k|v|v [1/m]."""
    radius_m: float = 0.02
    """The centre rests this high on the floor [m]."""


@dataclass(frozen=True)
class BallState:
    position_m: np.ndarray
    """Centre, arena frame z up [m]."""
    velocity_mps: np.ndarray
    on_floor: bool = False


def acceleration(v: np.ndarray, k_per_m: float, g_mps2: float) -> np.ndarray:
    """Gravity plus quadratic drag [m/s^2]."""
    return np.array(_acc(float(v[0]), float(v[1]), float(v[2]), k_per_m, g_mps2))


def _acc(vx: float, vy: float, vz: float, k: float, g: float) -> tuple[float, float, float]:
    s = -k * math.sqrt(vx * vx + vy * vy + vz * vz)
    return s * vx, s * vy, s * vz - g


def _rk4(p: tuple, v: tuple, k: float, g: float, h: float) -> tuple[tuple, tuple]:
    """Classical RK4 on plain floats (3-vectors as tuples): ~10x faster than numpy at this size."""
    vx, vy, vz = v
    a1 = _acc(vx, vy, vz, k, g)
    v2 = (vx + 0.5 * h * a1[0], vy + 0.5 * h * a1[1], vz + 0.5 * h * a1[2])
    a2 = _acc(*v2, k, g)
    v3 = (vx + 0.5 * h * a2[0], vy + 0.5 * h * a2[1], vz + 0.5 * h * a2[2])
    a3 = _acc(*v3, k, g)
    v4 = (vx + h * a3[0], vy + h * a3[1], vz + h * a3[2])
    a4 = _acc(*v4, k, g)
    h6 = h / 6.0
    p1 = tuple(p[i] + h6 * (v[i] + 2.0 * v2[i] + 2.0 * v3[i] + v4[i]) for i in range(3))
    v1 = tuple(v[i] + h6 * (a1[i] + 2.0 * a2[i] + 2.0 * a3[i] + a4[i]) for i in range(3))
    return p1, v1


def rk4(p: np.ndarray, v: np.ndarray, k_per_m: float, g_mps2: float, h_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step of (p, v) without the floor."""
    p1, v1 = _rk4(tuple(map(float, p)), tuple(map(float, v)), k_per_m, g_mps2, h_s)
    return np.array(p1), np.array(v1)


def step_ball(params: BallParams, s: BallState, dt_s: float) -> BallState:
    """Advance dt_s; on reaching the floor the ball stops where it crossed (no bounce)."""
    if s.on_floor:
        return s
    p1, v1 = rk4(s.position_m, s.velocity_mps, params.drag_per_m, params.g_mps2, dt_s)
    if p1[2] <= params.radius_m:
        z0 = s.position_m[2]
        frac = 1.0 if z0 <= p1[2] else min(max((z0 - params.radius_m) / (z0 - p1[2]), 0.0), 1.0)
        at = s.position_m + frac * (p1 - s.position_m)
        return BallState(np.array([at[0], at[1], params.radius_m]), np.zeros(3), on_floor=True)
    return BallState(p1, v1, False)


def propagate(p0_m, v0_mps, params: BallParams, duration_s: float, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Free flight (no floor) over duration_s in steps of dt_s plus one partial step,
    exactly as the world integrates it from a release on its step grid."""
    p = tuple(map(float, p0_m))
    v = tuple(map(float, v0_mps))
    k, g = params.drag_per_m, params.g_mps2
    n = int(math.floor(duration_s / dt_s + 1e-9))
    for _ in range(n):
        p, v = _rk4(p, v, k, g, dt_s)
    rest = duration_s - n * dt_s
    if rest > 1e-12:
        p, v = _rk4(p, v, k, g, rest)
    return np.array(p), np.array(v)
