"""Seeded ball thrower: random throws through a random aim point near the hover point.

Each throw draws a release point (``distance_m`` away from the hover point in
a random horizontal direction, at ``release_height_m``), an aim point within
``aim_radius_m`` of the hover point (height within +-aim_height_span_m), a
flight time and a drag coefficient k the controller cannot know. The release
velocity is solved *with* the drag by Newton iterations on the same RK4 the
world integrates, so the ball passes the aim point at the drawn time.

Bursts (``burst`` > 1): the first ball of a burst is the throw a burst of one
makes (the same draws from the same stream); the others, and the gaps between
their releases, come from a stream of their own, so bursts change nothing of
the first balls' sequence.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sim_bridge.config import SimThrowerConfig
from sim_bridge.ball import BallParams, propagate


@dataclass(frozen=True)
class Throw:
    """One planned throw (arena frame, z up)."""

    index: int
    """1-based throw counter."""
    release_time_s: float
    release_position_m: tuple[float, float, float]
    release_velocity_mps: tuple[float, float, float]
    aim_point_m: tuple[float, float, float]
    flight_time_s: float
    """Time from release to the aim point [s]."""
    drag_per_m: float
    aim_error_m: float
    """Residual of the velocity solve at the aim point [m]."""
    burst_index: int | None = None
    """1-based burst counter (None: a throw of one ball, sim.thrower.burst 1)."""
    ball_in_burst: int | None = None
    """1-based place of the ball in its burst (None: not a burst)."""

    @property
    def aim_time_s(self) -> float:
        return self.release_time_s + self.flight_time_s


def solve_release_velocity(p0_m, aim_m, flight_time_s: float, params: BallParams, dt_s: float,
                           iterations: int = 8, tol_m: float = 1e-9) -> tuple[np.ndarray, float]:
    """Release velocity [m/s] that reaches aim_m after flight_time_s under drag, and the residual [m].

    Newton from the drag-free solution, residual on the fine (world) step, finite-difference
    Jacobian on a coarse one; the map is smooth and nearly linear, so 2-4 iterations
    reach round-off.
    """
    p0 = np.asarray(p0_m, dtype=float)
    aim = np.asarray(aim_m, dtype=float)
    T = float(flight_time_s)
    v = (aim - p0) / T
    v[2] += 0.5 * params.g_mps2 * T
    err = np.inf
    for _ in range(iterations):
        r = propagate(p0, v, params, T, dt_s)[0] - aim
        err = float(np.linalg.norm(r))
        if err < tol_m:
            break
        # The Jacobian only steers the iteration: a coarse integration is plenty.
        coarse = min(0.01, T / 20.0)
        base = propagate(p0, v, params, T, coarse)[0]
        J = np.empty((3, 3))
        h = 1e-6
        for i in range(3):
            dv = np.zeros(3)
            dv[i] = h
            J[:, i] = (propagate(p0, v + dv, params, T, coarse)[0] - base) / h
        v = v - np.linalg.solve(J, r)
    r = propagate(p0, v, params, T, dt_s)[0] - aim
    return v, float(np.linalg.norm(r))


class Thrower:
    """Draws throws from a seeded generator (same seed, same sequence of throws)."""

    def __init__(self, cfg: SimThrowerConfig, hover_point_m, g_mps2: float, dt_s: float,
                 seed: int | None = None) -> None:
        self.cfg = cfg
        self.hover_point_m = np.asarray(hover_point_m, dtype=float)
        self.g_mps2 = float(g_mps2)
        self.dt_s = float(dt_s)
        base = cfg.seed if seed is None else seed
        self._rng = np.random.default_rng(base)
        self._burst_rng = np.random.default_rng([base, 5])  # the later balls of bursts: their own stream
        self.count = 0
        self.bursts = 0

    def draw(self, release_time_s: float) -> Throw:
        """The next throw (a burst's first ball when ``burst`` > 1)."""
        return self._draw(self._rng, release_time_s)

    def draw_burst(self, release_time_s: float, max_balls: int | None = None) -> list[Throw]:
        """A burst of ``cfg.burst`` balls (at most ``max_balls``: the last burst of a run with a number of
        throws), the first released at ``release_time_s`` [s] and each next one a gap from
        ``burst_gap_s`` later; for ``burst`` 1, ``[draw(release_time_s)]`` unmarked."""
        first = self.draw(release_time_s)
        if self.cfg.burst <= 1:
            return [first]
        self.bursts += 1
        balls = [dataclasses.replace(first, burst_index=self.bursts, ball_in_burst=1)]
        t = release_time_s
        n = self.cfg.burst if max_balls is None else max(1, min(self.cfg.burst, int(max_balls)))
        for i in range(2, n + 1):
            t += float(self._burst_rng.uniform(*self.cfg.burst_gap_s))
            t = round(t / self.dt_s) * self.dt_s  # on the physics step grid, like every release
            balls.append(dataclasses.replace(self._draw(self._burst_rng, t), burst_index=self.bursts, ball_in_burst=i))
        return balls

    def _draw(self, rng: np.random.Generator, release_time_s: float) -> Throw:
        c = self.cfg
        self.count += 1
        heading = rng.uniform(-math.pi, math.pi)
        dist = rng.uniform(*c.distance_m)
        p0 = self.hover_point_m + dist * np.array([math.cos(heading), math.sin(heading), 0.0])
        p0[2] = rng.uniform(*c.release_height_m)
        r = c.aim_radius_m * math.sqrt(rng.uniform(0.0, 1.0))  # uniform over the disc
        phi = rng.uniform(-math.pi, math.pi)
        aim = self.hover_point_m + np.array([r * math.cos(phi), r * math.sin(phi),
                                             rng.uniform(-c.aim_height_span_m, c.aim_height_span_m)])
        T = rng.uniform(*c.flight_time_s)
        k = rng.uniform(*c.drag_per_m)
        params = BallParams(self.g_mps2, k, c.ball_radius_m)
        v0, err = solve_release_velocity(p0, aim, T, params, self.dt_s)
        return Throw(self.count, float(release_time_s), tuple(map(float, p0)), tuple(map(float, v0)),
                     tuple(map(float, aim)), float(T), float(k), err)

    def idle_position_m(self) -> np.ndarray:
        """Where the (hidden) ball is before the first throw: in the thrower's hand."""
        c = self.cfg
        return self.hover_point_m + np.array([c.distance_m[0], 0.0, c.release_height_m[0] - self.hover_point_m[2]])
