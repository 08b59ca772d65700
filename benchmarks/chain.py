"""Chained-plan benchmark: a chain of two (and of three) next to one single-ball plan, same run.

    python benchmarks/chain.py [--n N] [--seed S] [--passes P]

Prints figures, asserts nothing. The problems are pairs (and triples) of interception points near
the hover point, 0.3-1.0 s apart, each flyable alone (the first from a vehicle at rest or moving,
the others from rest at the hover point): the situations of a burst of throws. Each call is timed
``--passes`` times and the best kept (a scheduler stall on a shared machine is not the planner's
time); the single-ball plans
(:func:`gcs.planning.finish.plan_interception_with_stop` of the first point, as the timing scan
makes them) are timed interleaved with the chains, so that both see the same machine.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gcs.planning import VehicleLimits, Volume
from gcs.planning.chain import Interception, plan_chain
from gcs.planning.finish import plan_interception_with_stop

LIMITS = VehicleLimits(a_min=3.0, a_max=18.0, j_max=(60.0, 60.0, 60.0), omega_max=8.0, g=9.81,
                       tilt_max=np.radians(60.0))
VOLUME = Volume((-2.95, -2.95, 0.35), (2.95, 2.95, 3.95))  # the default arena less the plan margin
HOVER = np.array([0.0, 0.0, 1.5])


def problems(n: int, seed: int, count: int) -> list[tuple[np.ndarray, np.ndarray, list[Interception]]]:
    """``n`` random (p0, v0, interceptions) with ``count`` interceptions each, every one of them
    flyable alone (the first from (p0, v0), each later one from rest at the hover point): a burst
    whose balls the single-ball planner would each catch."""
    rng = np.random.default_rng(seed)
    z = np.zeros(3)
    out = []
    while len(out) < n:
        p0 = HOVER + rng.uniform(-0.3, 0.3, 3)
        v0 = rng.uniform(-1.0, 1.0, 3) * (rng.uniform() < 0.5)
        t = rng.uniform(0.4, 0.8)
        items = []
        for i in range(count):
            target = HOVER + np.array([rng.uniform(-0.8, 0.8), rng.uniform(-0.8, 0.8), rng.uniform(-0.3, 0.4)])
            items.append(Interception(tuple(target), t, f"b{i + 1}"))
            t += rng.uniform(0.3, 1.0)
        alone = [plan_interception_with_stop(p0 if i == 0 else HOVER, v0 if i == 0 else z, z, it.target_m, it.t_s,
                                             LIMITS, VOLUME).ok for i, it in enumerate(items)]
        if all(alone):
            out.append((p0, v0, items))
    return out


def best_us(fn, passes: int) -> float:
    best = np.inf
    for _ in range(passes):
        t0 = time.perf_counter_ns()
        fn()
        best = min(best, (time.perf_counter_ns() - t0) / 1e3)
    return best


def figures(name: str, us: np.ndarray) -> str:
    return (f"{name:<34} p50 {np.median(us):8.1f} us   p99 {np.percentile(us, 99):8.1f} us   "
            f"max {us.max():8.1f} us   (n={len(us)})")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="problems per chain length")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--passes", type=int, default=3, help="timings per call, the best kept")
    a = ap.parse_args()
    z = np.zeros(3)
    plan_chain(HOVER, z, z, problems(1, a.seed, 2)[0][2], LIMITS, VOLUME)  # compile or load the kernels
    print(f"chained planner: {a.n} problems per length, best of {a.passes} timings per call")
    for count in (2, 3):
        single, full, warm, ok, evals = [], [], [], 0, []
        for p0, v0, items in problems(a.n, a.seed + count, count):
            single.append(best_us(lambda: plan_interception_with_stop(p0, v0, z, items[0].target_m, items[0].t_s,
                                                                      LIMITS, VOLUME), a.passes))
            chain = plan_chain(p0, v0, z, items, LIMITS, VOLUME)
            full.append(best_us(lambda: plan_chain(p0, v0, z, items, LIMITS, VOLUME), a.passes))
            ok += chain.ok
            evals.append(chain.evaluations)
            if chain.ok:
                g = chain.gains
                warm.append(best_us(lambda: plan_chain(p0, v0, z, items, LIMITS, VOLUME, warm_gains=g,
                                                       check_stop=False), a.passes))
        print(f"-- chains of {count}: {ok}/{a.n} flyable, {np.median(evals):.0f} chains evaluated per plan (median)")
        print(figures("single-ball plan (with its stop)", np.array(single)))
        print(figures(f"chain of {count}, full search + stop", np.array(full)))
        if warm:
            print(figures(f"chain of {count}, warm replan", np.array(warm)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
