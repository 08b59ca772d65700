"""Warm-up: compile (or load from the on-disk cache) every compiled kernel (the planner's, the
ball predictor's) before arming.

The first call of a numba kernel compiles it (seconds on a cold cache, milliseconds from numba's
on-disk cache, see :func:`gcs.jit.kernel`); :func:`warm_up` makes those first calls, through the public API with the
argument types the flight code uses, so that no compilation ever happens inside the flight loop.
"""

from __future__ import annotations

import sys
import threading
import time
from dataclasses import dataclass
from typing import Callable, TextIO

import numpy as np

from gcs.jit import JIT_ENABLED, cache_location, entries, signature_counts

PROGRESS_AFTER_S = 1.0
"""A warm-up taking longer than this [s] is compiling, not loading from the cache: it shows its progress."""

_AT_WARM_UP: dict[str, int] | None = None
"""The entry kernels' signature counts when the last warm-up ended (None: none ran in this process)."""


@dataclass(frozen=True)
class WarmUp:
    """What :func:`warm_up` did: how long it took [s], how many entry kernels, compiled or not."""

    seconds: float
    kernels: int
    jit: bool

    def __str__(self) -> str:
        jit = "on" if self.jit else "off"
        return f"planner warm-up {self.seconds:.2f} s ({self.kernels} entry kernels, jit {jit})"


def warm_up(progress: TextIO | bool | None = True) -> WarmUp:
    """Run every public planner entry point once (compiling each kernel, or loading it from the cache).

    A warm-up that compiles (the first run after an install or a change, tens of seconds) says so on
    ``progress`` (True, the default: stderr; a stream; None or False: silent): once it has taken longer
    than :data:`PROGRESS_AFTER_S`, a flushed line as each step starts, with the share done; one that
    loads from the cache is silent.

    Raises RuntimeError if an entry kernel was not compiled by it (a path the warm-up misses
    would compile in flight).
    """
    from gcs.estimation.ball import filter_warm_up, position_covariance_warm_up, propagate_ball, propagate_fan
    from gcs.planning import axis, chain, finish, spatial
    from gcs.planning.limits import VehicleLimits, Volume

    if progress is True:
        progress = sys.stderr
    progress = progress or None
    t0 = time.perf_counter()
    z = np.zeros(3)
    lim = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(60.0, 60.0, 60.0), omega_max=12.0, tilt_max=1.0)
    vol = Volume((-3.0, -3.0, 0.2), (3.0, 3.0, 4.0))
    p0 = np.array([0.0, 0.0, 1.5])
    made: dict = {}

    def interceptions() -> None:
        for criterion in spatial.CRITERIA:
            spatial.plan_interception(p0, z, z, p0 + [0.5, 0.3, 0.2], 0.6, lim, vol, criterion)
            spatial.plan_interception(p0, z, z, p0 + [1.2, 0.3, -0.4], 0.5, lim, None, criterion)
        spatial.plan_interception(p0, z, z, p0 + [5.0, 0.0, 0.0], 0.3, lim)

    def stop_checks() -> None:
        plan = spatial.plan_interception(p0, z, z, p0 + [0.5, 0.3, 0.2], 0.6, lim, vol)
        finish.stop_after_interception(plan, lim, vol)  # spatial.stopping_point's compiled stop_displacement
        finish.stop_verdict(plan, lim, vol)

    def chains() -> None:
        # a leg starting with an acceleration outside its split's bounds (10 m/s^2 along x, where the
        # split gives x less): its bring-back arc is checked against the thrust cone (the kernel runs)
        plan = spatial.plan_interception(p0, z, np.array([10.0, 0.0, 0.0]), p0 + [0.2, 0.8, 0.1], 0.6, lim, vol)
        chain.junction_violation(plan, lim)
        chain.plan_chain(p0, z, z, [chain.Interception(tuple(p0 + [0.3, 0.2, 0.1]), 0.5),
                                    chain.Interception(tuple(p0 + [-0.2, 0.4, 0.0]), 1.2)], lim, vol)
        chain.plan_chain(p0, z, z, [chain.Interception(tuple(p0 + [0.3, 0.2, 0.1]), 0.5)], lim, vol)  # of one
        chain.ChainScorer(p0, z, z, lim, vol).score_many([[p0 + [0.3, 0.2, 0.1], p0 + [-0.2, 0.4, 0.0]]], [[0.5, 1.2]],
                                                         [[[0.0, 0.3, 0.0]]])  # a time sweep's row

    steps: list[tuple[str, Callable[[], object]]] = [
        ("axis.to_rest", lambda: axis.to_rest(0.0, 1.0, 0.5, 2.0, -4.0, 6.0, 50.0)),
        ("axis.intercept", lambda: axis.intercept(0.0, 0.0, 0.0, 0.2, 0.5, -4.0, 6.0, 50.0)),
        ("axis.reachable_interval", lambda: axis.reachable_interval(0.0, 0.0, 0.0, 0.5, -4.0, 6.0, 50.0)),
        ("axis.reachable_interval (batch)",
         lambda: axis.reachable_interval(np.zeros(2), 0.0, 0.0, 0.5, -4.0, 6.0, 50.0)),
        ("axis.to_rest_duration", lambda: axis.to_rest_duration(np.zeros(2), 0.0, 0.0, 1.0, -4.0, 6.0, 50.0)),
        ("axis.intercept_batch",
         lambda: made.update(res=axis.intercept_batch(np.zeros(2), 0.0, 0.0, 0.2, 0.5, -4.0, 6.0, 50.0))),
        ("axis.maneuver_from_batch", lambda: axis.maneuver_from_batch(made["res"], 0, 0.0, 0.0, 0.0, 50.0)),
        ("spatial.plan_interception", interceptions),
        ("spatial.plan_to_rest",
         lambda: made.update(rest=spatial.plan_to_rest(p0, np.array([1.0, 0.0, 0.0]), z, p0, lim, vol))),
        ("spatial.plan_with_bounds",
         lambda: spatial.plan_with_bounds(p0, z, z, p0 + [0.5, 0.3, 0.2], 0.6, spatial.axis_bounds(0.7, 0.6, lim),
                                          lim, vol)),
        ("spatial.plan_nearest",
         lambda: spatial.plan_nearest(p0, z, z, p0 + [0.5, 0.3, 0.2], 0.6, lim, vol)),
        ("spatial.split_feasible",
         lambda: spatial.split_feasible(p0, z, z, np.array([0.5, 0.6]), np.array([p0, p0 + 0.3]), lim)),
        ("spatial.reach_screen",
         lambda: spatial.reach_screen(p0, z, z, np.array([0.5, 0.6]), np.array([p0, p0 + 0.3]), lim)),
        ("ball predictor",  # the ball predictor's kernel
         lambda: propagate_ball(p0, np.array([1.0, 0.0, 3.0]), 0.05, np.array([0.3, -0.1]))),
        ("ball predictor's differences",  # the first look's gate (ThrowStatus.position_std_m)
         lambda: propagate_fan(p0, np.array([1.0, 0.0, 3.0]), 0.05, 0.3, 1e-3, 1e-3)),
        ("ball covariance", position_covariance_warm_up),  # the flight log's (ThrowStatus.position_covariances)
        ("ball filter", filter_warm_up),  # the ball estimator's prediction step and free-flight check
        ("spatial.max_body_rate", lambda: spatial.max_body_rate(made["rest"].axes, lim.g, 0.3)),
        ("finish.stop_verdict", stop_checks),  # the stop after t_hat: compiled, and its Python oracle
        ("chain.plan_chain", chains),  # a chain of two; a later leg's bring-back arc
    ]
    n = len(steps)
    lock = threading.Lock()
    state = {"said": False, "done": False, "i": 0}

    def say(line: str) -> None:
        print(f"planner warm-up: {line}", file=progress, flush=True)

    def step_line() -> str:
        i = state["i"]
        return f"{100 * i // n:3d} % ({i}/{n} done) compiling {steps[i][0]}, {time.perf_counter() - t0:.1f} s so far"

    def compiling() -> None:  # still running after PROGRESS_AFTER_S: compiling, not loading; say so
        with lock:
            if not state["done"] and not state["said"]:
                state["said"] = True
                say(f"compiling the planner kernels (the first run after an install or a change, tens of seconds; "
                    f"cached in {cache_location()} for the next runs)")
                say(step_line())

    timer = threading.Timer(PROGRESS_AFTER_S, compiling)
    timer.daemon = True
    if progress is not None:
        timer.start()
    try:
        for i, (_name, step) in enumerate(steps):
            with lock:
                state["i"] = i
                if state["said"] and i:
                    say(step_line())
            step()
    finally:
        timer.cancel()
        with lock:
            state["done"] = True
            if state["said"]:
                say(f"100 % compiled in {time.perf_counter() - t0:.1f} s")
    missing = [k.py_func.__qualname__ for k in entries() if JIT_ENABLED and not k.signatures]
    if missing:
        raise RuntimeError(f"planner warm-up left kernels uncompiled: {missing}")
    global _AT_WARM_UP
    _AT_WARM_UP = signature_counts()
    return WarmUp(time.perf_counter() - t0, len(entries()), JIT_ENABLED)


def compiled_since_warm_up() -> list[str]:
    """The entry kernels compiled again since the last warm-up: each was called with argument types
    (dtype, layout, writability) the warm-up did not make, so it compiled (or loaded from the cache,
    about 10 ms) inside the loop. Empty where no warm-up ran or the JIT is off. Flights report it."""
    if _AT_WARM_UP is None:
        return []
    return sorted(name for name, n in signature_counts().items() if n > _AT_WARM_UP.get(name, 0))


_SAID: dict[str, int] = {}
"""Signature counts of the kernels already named by :func:`warn_compiled_in_flight` (a campaign worker
flies many tasks in one process: each compilation is said once, by the task it happened in)."""


def warn_compiled_in_flight(prog: str, out: TextIO | None = None) -> bool:
    """Say on stderr (or ``out``) which entry kernels compiled after the warm-up and since this was last
    said, if any (a bug: a tick that took the compilation's time); True if it said so."""
    counts = signature_counts()
    late = [name for name in compiled_since_warm_up() if counts[name] > _SAID.get(name, 0)]
    _SAID.update({name: counts[name] for name in late})
    if late:
        print(f"{prog}: warning: kernels compiled during the flight, not in the warm-up (a tick waited for "
              f"each): {', '.join(late)}", file=out or sys.stderr, flush=True)
    return bool(late)
