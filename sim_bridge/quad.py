"""Rigid-body quadrocopter of the paper's eqs. (2)-(3), with the lags a real one has.

Arena frame z up, body FLU (thrust along body +z). Pure and steppable:
:func:`step_quad` maps (state, input, dt) to the next state and does no I/O;
:class:`Quad` adds the command delay line and keeps the current state.

What the controller does not know exactly lives here: first-order body-rate
and thrust lags, a command latency, the *true* thrust map (``a_full`` and
shape may differ from ``vehicle.thrust_map``), a small linear drag, the floor.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass, replace
from typing import Deque

import numpy as np

from sim_bridge.config import SitlConfig
from sim_bridge.sim_frames import yaw_of

E_Z = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class QuadParams:
    """True vehicle dynamics (from ``sim.vehicle`` and ``vehicle.g_mps2``)."""

    g_mps2: float = 9.81
    a_full_mps2: float = 20.6
    """True mass-normalised thrust at throttle 1 [m/s^2]."""
    thrust_map_kind: str = "linear"
    """linear: a = a_full u; quadratic: a = a_full u^2 (u = throttle 0..1)."""
    rate_time_constant_s: float = 0.02
    thrust_time_constant_s: float = 0.02
    command_latency_s: float = 0.010
    linear_drag_per_s: float = 0.05
    hit_offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Hit point in the body frame FLU [m]."""

    @classmethod
    def from_config(cls, cfg: SitlConfig) -> "QuadParams":
        v = cfg.sim.vehicle
        return cls(g_mps2=cfg.vehicle.g_mps2, a_full_mps2=v.a_full_mps2, thrust_map_kind=v.thrust_map_kind,
                   rate_time_constant_s=v.rate_time_constant_s, thrust_time_constant_s=v.thrust_time_constant_s,
                   command_latency_s=v.command_latency_s, linear_drag_per_s=v.linear_drag_per_s,
                   hit_offset_m=tuple(v.hit_offset_m))

    def thrust_from_throttle(self, throttle: float) -> float:
        """True thrust [m/s^2] for a throttle, clamped to [0, 1] -> a in [0, a_full]."""
        u = min(max(float(throttle), 0.0), 1.0)
        return self.a_full_mps2 * (u if self.thrust_map_kind == "linear" else u * u)

    def throttle_from_thrust(self, a_mps2: float) -> float:
        """Inverse of :meth:`thrust_from_throttle` (what a perfect hover-thrust estimator knows)."""
        x = min(max(float(a_mps2) / self.a_full_mps2, 0.0), 1.0)
        return x if self.thrust_map_kind == "linear" else math.sqrt(x)

    @property
    def hover_throttle(self) -> float:
        """True throttle that balances gravity when level."""
        return self.throttle_from_thrust(self.g_mps2)


@dataclass(frozen=True)
class QuadInput:
    """What the autopilot asks of the motors: body rates FLU [rad/s] and throttle 0..1."""

    rates_flu_radps: tuple[float, float, float] = (0.0, 0.0, 0.0)
    throttle: float = 0.0


@dataclass(frozen=True)
class QuadState:
    """True vehicle state. Arrays are never mutated after construction."""

    position_m: np.ndarray
    """Arena frame, z up [m]."""
    velocity_mps: np.ndarray
    """Arena frame [m/s]."""
    R_arena_flu: np.ndarray
    """Attitude: maps body FLU vectors into the arena frame."""
    rates_flu_radps: np.ndarray
    """Actual body rates (after the rate lag) [rad/s]."""
    thrust_mps2: float
    """Actual mass-normalised thrust (after the thrust lag) [m/s^2]."""
    on_floor: bool = False

    @staticmethod
    def at_rest(position_m=(0.0, 0.0, 0.0), yaw_rad: float = 0.0) -> "QuadState":
        c, s = math.cos(yaw_rad), math.sin(yaw_rad)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        p = np.array(position_m, dtype=float)
        return QuadState(p, np.zeros(3), R, np.zeros(3), 0.0, on_floor=bool(p[2] <= 0.0))

    @staticmethod
    def hovering(position_m, g_mps2: float = 9.81, R_arena_flu: np.ndarray | None = None,
                 velocity_mps=(0.0, 0.0, 0.0)) -> "QuadState":
        """Airborne, thrust equal to gravity (for tests and lockstep starts)."""
        R = np.eye(3) if R_arena_flu is None else np.asarray(R_arena_flu, dtype=float)
        return QuadState(np.array(position_m, dtype=float), np.array(velocity_mps, dtype=float), R,
                         np.zeros(3), float(g_mps2), on_floor=False)

    def hit_point_m(self, offset_flu_m) -> np.ndarray:
        """The body point that must touch the ball, in the arena frame [m]."""
        return self.position_m + self.R_arena_flu @ np.asarray(offset_flu_m, dtype=float)


def skew(w: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])


def rotation_exp(phi: np.ndarray) -> np.ndarray:
    """exp(skew(phi)) by Rodrigues: exact rotation for a constant rate over a step."""
    th = math.sqrt(float(phi @ phi))
    K = skew(phi)
    if th < 1e-8:
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (math.sin(th) / th) * K + ((1.0 - math.cos(th)) / (th * th)) * (K @ K)


def _lag(x0, target, tau: float, dt: float):
    """First-order lag over dt with a constant target: (end value, mean value over the step)."""
    if tau <= 0.0:
        return target, target
    e = math.exp(-dt / tau)
    end = target + (x0 - target) * e
    mean = target + (x0 - target) * (tau / dt) * (1.0 - e)
    return end, mean


def _level(R: np.ndarray) -> np.ndarray:
    """The yaw-only part of R (how a vehicle on its legs sits on the floor)."""
    yaw = yaw_of(R)
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def step_quad(p: QuadParams, s: QuadState, u: QuadInput, dt_s: float) -> QuadState:
    """Advance the true state by dt_s with the (already delayed) input u held constant.

    Rates and thrust follow their first-order lags exactly; the attitude turns by
    the mean rate of the step through the exact exponential (eq. 3 on SO(3));
    translation (eq. 2 plus linear drag) uses the step-mean thrust vector.
    """
    w_cmd = np.asarray(u.rates_flu_radps, dtype=float)
    a_cmd = p.thrust_from_throttle(u.throttle)
    w1, w_mean = _lag(s.rates_flu_radps, w_cmd, p.rate_time_constant_s, dt_s)
    a1, a_mean = _lag(s.thrust_mps2, a_cmd, p.thrust_time_constant_s, dt_s)
    R0 = s.R_arena_flu
    R1 = R0 @ rotation_exp(np.asarray(w_mean) * dt_s)
    f = 0.5 * (R0[:, 2] + R1[:, 2]) * a_mean  # specific force, arena frame [m/s^2]
    acc = f - p.g_mps2 * E_Z  # without drag

    if s.on_floor and f[2] <= p.g_mps2:
        # Sitting on the floor without enough thrust to lift off: it stays put, level.
        return QuadState(s.position_m, np.zeros(3), _level(R0), np.zeros(3), float(a1), on_floor=True)

    # dv/dt = acc - c v solved exactly over the step (acc held at its step mean).
    c = p.linear_drag_per_s
    if c > 0.0:
        e1 = -math.expm1(-c * dt_s) / c              # integral of exp(-c t) over the step
        e2 = (dt_s - e1) / c                         # its double integral
        v1 = s.velocity_mps * (1.0 - c * e1) + acc * e1
        p1 = s.position_m + s.velocity_mps * e1 + acc * e2
    else:
        v1 = s.velocity_mps + acc * dt_s
        p1 = s.position_m + s.velocity_mps * dt_s + 0.5 * acc * dt_s * dt_s
    if p1[2] <= 0.0:
        # Touch-down: inelastic contact, no sliding, the legs level it.
        p1 = np.array([p1[0], p1[1], 0.0])
        return QuadState(p1, np.zeros(3), _level(R1), np.zeros(3), float(a1), on_floor=True)
    return QuadState(p1, v1, R1, np.asarray(w1, dtype=float), float(a1), on_floor=False)


def reorthonormalise(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (polar factor): removes round-off drift after many products."""
    U, _, Vt = np.linalg.svd(R)
    out = U @ Vt
    if np.linalg.det(out) < 0:
        U[:, -1] *= -1.0
        out = U @ Vt
    return out


class Quad:
    """The true vehicle with its command delay line. Time is always an argument."""

    def __init__(self, params: QuadParams, state: QuadState) -> None:
        self.params = params
        self.state = state
        self._queue: Deque[tuple[float, QuadInput]] = collections.deque()
        self._effective = QuadInput()
        self._steps = 0

    def command(self, t_s: float, u: QuadInput) -> None:
        """Queue an input issued at t_s; it takes effect at t_s + command_latency_s."""
        if self._queue and self._queue[-1][1] == u:
            return  # unchanged: nothing new to delay
        self._queue.append((t_s + self.params.command_latency_s, u))

    def effective_input(self, t_s: float) -> QuadInput:
        """The input acting on the vehicle at t_s (the newest one whose delay has passed)."""
        while self._queue and self._queue[0][0] <= t_s + 1e-12:
            self._effective = self._queue.popleft()[1]
        return self._effective

    def step(self, t_s: float, dt_s: float) -> QuadState:
        """Advance from t_s to t_s + dt_s."""
        self.state = step_quad(self.params, self.state, self.effective_input(t_s), dt_s)
        self._steps += 1
        if self._steps % 1000 == 0:
            self.state = replace(self.state, R_arena_flu=reorthonormalise(self.state.R_arena_flu))
        return self.state

    def reset(self, state: QuadState, u: QuadInput | None = None) -> None:
        """Teleport (tests, lockstep starts); u, if given, acts from now on without delay."""
        self.state = state
        self._queue.clear()
        if u is not None:
            self._effective = u
