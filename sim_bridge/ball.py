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
    a = -k_per_m * math.sqrt(float(v @ v)) * v
    a[2] -= g_mps2
    return a


def rk4(p: np.ndarray, v: np.ndarray, k_per_m: float, g_mps2: float, h_s: float) -> tuple[np.ndarray, np.ndarray]:
    """One classical Runge-Kutta step of (p, v) without the floor."""
    a1 = acceleration(v, k_per_m, g_mps2)
    v2 = v + 0.5 * h_s * a1
    a2 = acceleration(v2, k_per_m, g_mps2)
    v3 = v + 0.5 * h_s * a2
    a3 = acceleration(v3, k_per_m, g_mps2)
    v4 = v + h_s * a3
    a4 = acceleration(v4, k_per_m, g_mps2)
    p1 = p + (h_s / 6.0) * (v + 2.0 * v2 + 2.0 * v3 + v4)
    v1 = v + (h_s / 6.0) * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
    return p1, v1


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
    p = np.array(p0_m, dtype=float)
    v = np.array(v0_mps, dtype=float)
    n = int(math.floor(duration_s / dt_s + 1e-9))
    for _ in range(n):
        p, v = rk4(p, v, params.drag_per_m, params.g_mps2, dt_s)
    rest = duration_s - n * dt_s
    if rest > 1e-12:
        p, v = rk4(p, v, params.drag_per_m, params.g_mps2, rest)
    return p, v
