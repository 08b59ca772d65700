"""Warm-up: compile (or load from the on-disk cache) every compiled kernel (the planner's, the
ball predictor's) before arming.

The first call of a numba kernel compiles it (seconds on a cold cache, milliseconds from the cache
next to the sources); :func:`warm_up` makes those first calls, through the public API with the
argument types the flight code uses, so that no compilation ever happens inside the flight loop.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from gcs.jit import JIT_ENABLED, entries


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up` did: how long it took [s], how many entry kernels, compiled or not."""

    seconds: float
    kernels: int
    jit: bool

    def __str__(self) -> str:
        jit = "on" if self.jit else "off"
        return f"planner warm-up {self.seconds:.2f} s ({self.kernels} entry kernels, jit {jit})"


def warm_up() -> WarmUp:
    """Run every public planner entry point once (compiling each kernel, or loading it from the cache).

    Raises RuntimeError if an entry kernel was not compiled by it (a path the warm-up misses
    would compile in flight).
    """
    from gcs.estimation.ball import propagate_ball
    from gcs.planning import axis, spatial
    from gcs.planning.limits import VehicleLimits, Volume

    t0 = time.perf_counter()
    z = np.zeros(3)
    axis.to_rest(0.0, 1.0, 0.5, 2.0, -4.0, 6.0, 50.0)
    axis.intercept(0.0, 0.0, 0.0, 0.2, 0.5, -4.0, 6.0, 50.0)
    axis.reachable_interval(0.0, 0.0, 0.0, 0.5, -4.0, 6.0, 50.0)
    axis.reachable_interval(np.zeros(2), 0.0, 0.0, 0.5, -4.0, 6.0, 50.0)
    axis.to_rest_duration(np.zeros(2), 0.0, 0.0, 1.0, -4.0, 6.0, 50.0)
    res = axis.intercept_batch(np.zeros(2), 0.0, 0.0, 0.2, 0.5, -4.0, 6.0, 50.0)
    axis.maneuver_from_batch(res, 0, 0.0, 0.0, 0.0, 50.0)
    lim = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(60.0, 60.0, 60.0), omega_max=12.0, tilt_max=1.0)
    vol = Volume((-3.0, -3.0, 0.2), (3.0, 3.0, 4.0))
    p0 = np.array([0.0, 0.0, 1.5])
    for criterion in spatial.CRITERIA:
        spatial.plan_interception(p0, z, z, p0 + [0.5, 0.3, 0.2], 0.6, lim, vol, criterion)
        spatial.plan_interception(p0, z, z, p0 + [1.2, 0.3, -0.4], 0.5, lim, None, criterion)
    spatial.plan_interception(p0, z, z, p0 + [5.0, 0.0, 0.0], 0.3, lim)
    rest = spatial.plan_to_rest(p0, np.array([1.0, 0.0, 0.0]), z, p0, lim, vol)
    spatial.plan_with_bounds(p0, z, z, p0 + [0.5, 0.3, 0.2], 0.6, spatial.axis_bounds(0.7, 0.6, lim), lim, vol)
    spatial.split_feasible(p0, z, z, np.array([0.5, 0.6]), np.array([p0, p0 + 0.3]), lim)
    spatial.reach_screen(p0, z, z, np.array([0.5, 0.6]), np.array([p0, p0 + 0.3]), lim)
    propagate_ball(p0, np.array([1.0, 0.0, 3.0]), 0.05, np.array([0.3, -0.1]))  # the ball predictor's kernel
    spatial.max_body_rate(rest.axes, lim.g, 0.3)
    missing = [k.py_func.__qualname__ for k in entries() if JIT_ENABLED and not k.signatures]
    if missing:
        raise RuntimeError(f"planner warm-up left kernels uncompiled: {missing}")
    return WarmUp(time.perf_counter() - t0, len(entries()), JIT_ENABLED)
