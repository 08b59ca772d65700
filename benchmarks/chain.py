"""Chained-plan benchmark: a chain of two (and of three) next to one single-ball plan, same run.

    python benchmarks/chain.py [--n N] [--seed S] [--passes P] [--plot FILE.png]

Prints figures, asserts nothing; also the cost of one step of a stepped chain
(:func:`gcs.planning.chain.plan_chain_steps`: an evaluation, or a stop checked), the unit of a chain
choice's budget per tick (timed once each, not the best of passes). The problems are pairs (and triples) of interception points near
the hover point, 0.3-1.0 s apart, each flyable alone (the first from a vehicle at rest or moving,
the others from rest at the hover point): the situations of a burst of throws. Each call is timed
``--passes`` times and the best kept (a scheduler stall on a shared machine is not the planner's
time); the single-ball plans
(:func:`gcs.planning.finish.plan_interception_with_stop` of the first point, as the timing scan
makes them) are timed interleaved with the chains, so that both see the same machine.

``--plot FILE.png`` also draws a double interception as the paper's Figure 3 draws one: two balls
thrown 0.8 s apart, their predicted paths (dots), the chains planned for the second ball's
candidate times with the first ball's chosen time (dotted; grey where no chain flies), and the
chain chosen by :func:`gcs.mission.chain_choice.choose_chain` (solid), from the vehicle's start (red
cross). The planner's view 0.2 s after the second release, both balls in the air: no flight is
simulated.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gcs.planning import VehicleLimits, Volume
from gcs.planning.chain import Interception, plan_chain, plan_chain_steps
from gcs.mission.chain_choice import choose_chain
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


def pair_0_8_s_apart():
    """Two drag-free balls thrown 0.8 s apart from opposite sides towards the hover point: candidate
    windows (times [s] from the first release, positions) until they fall below 0.5 m."""
    from gcs.mission.chain_choice import BallWindow

    def ball(ball_id, release, aim, t_release, flight_s=0.9):
        v = (np.asarray(aim) - release) / flight_s + np.array([0.0, 0.0, 0.5 * 9.81 * flight_s])
        t = np.arange(0.0, 3.0, 0.02)
        p = np.asarray(release) + np.outer(t, v) + np.outer(0.5 * t * t, [0.0, 0.0, -9.81])
        live = p[:, 2] >= 0.5
        return BallWindow(ball_id, t[live] + t_release, p[live])

    return (ball("a", np.array([3.5, 0.4, 1.8]), (0.4, 0.2, 1.7), 0.0, 1.5),
            ball("b", np.array([-3.2, 1.6, 1.6]), (-0.3, 0.3, 1.5), 0.8, 1.1))


def plot_double_interception(path: str) -> str:
    """The figure described in the module docstring, written to ``path``; returns a one-line summary."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from gcs.mission.chain_choice import choose_chain

    now, z = 1.0, np.zeros(3)  # 0.2 s after the second release: both balls in the air
    a, b = pair_0_8_s_apart()
    choice = choose_chain(now, HOVER, z, z, [a, b], LIMITS, VOLUME)
    if not choice.ok:
        return f"no chain to plot: {choice.reason}"
    t_a = choice.times_s[choice.order.index("a")]
    fig = plt.figure(figsize=(11, 5))
    ax3 = fig.add_subplot(1, 2, 1, projection="3d")
    top = fig.add_subplot(1, 2, 2)
    for w, colour in ((a, "tab:blue"), (b, "tab:cyan")):
        live = w.times_s >= now
        for axis, cols in ((ax3, (0, 1, 2)), (top, (0, 1))):
            axis.scatter(*(w.positions_m[live][:, c] for c in cols), s=4, color=colour)
    flying = 0
    for i in range(0, len(b.times_s), 4):
        if b.times_s[i] < t_a + 0.1:
            continue
        items = [Interception(tuple(a.positions_m[np.argmin(abs(a.times_s - t_a))]), t_a - now, "a"),
                 Interception(tuple(b.positions_m[i]), float(b.times_s[i] - now), "b")]
        cand = plan_chain(HOVER, z, z, items, LIMITS, VOLUME)
        if cand.legs:
            pts = cand.path(60) if cand.ok else cand.legs[0].plan.sample(np.linspace(0.0, items[0].t_s, 30))[0]
            style = dict(color="k" if cand.ok else "0.7", linestyle=":", linewidth=0.8)
            ax3.plot(*pts.T, **style)
            top.plot(pts[:, 0], pts[:, 1], **style)
            flying += cand.ok
    best = choice.plan.path(120)
    for axis, cols in ((ax3, (0, 1, 2)), (top, (0, 1))):
        axis.plot(*(best[:, c] for c in cols), color="tab:red", linewidth=1.8)
        axis.scatter(*(HOVER[c] for c in cols), marker="x", s=60, color="red")
        for item in choice.plan.interceptions:
            axis.scatter(*(item.target_m[c] for c in cols), s=40, facecolors="none", edgecolors="k")
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    top.set_xlabel("x [m]")
    top.set_ylabel("y [m]")
    top.set_aspect("equal")
    top.set_title("from above")
    fig.suptitle(f"Two balls 0.8 s apart: chains for ball b's candidate times (dotted, {flying} fly), the "
                 f"chain chosen (red)\n{choice.reason}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return f"wrote {path}: {choice.reason}"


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


def step_us(p0, v0, items) -> tuple[list[float], int]:
    """The wall time [us] of each step of :func:`plan_chain_steps` (what a chain choice's budget per tick
    counts) and how many of them are chain evaluations (the rest: stops checked)."""
    steps, out = plan_chain_steps(p0, v0, np.zeros(3), items, LIMITS, VOLUME), []
    t0 = time.perf_counter_ns()
    while True:
        try:
            next(steps)
        except StopIteration as done:
            return out, done.value.evaluations
        t1 = time.perf_counter_ns()
        out.append((t1 - t0) / 1e3)
        t0 = t1


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=200, help="problems per chain length")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--passes", type=int, default=3, help="timings per call, the best kept")
    ap.add_argument("--plot", metavar="FILE.png", help="also draw a double interception (the paper's Figure 3)")
    a = ap.parse_args()
    z = np.zeros(3)
    plan_chain(HOVER, z, z, problems(1, a.seed, 2)[0][2], LIMITS, VOLUME)  # compile or load the kernels
    print(f"chained planner: {a.n} problems per length, best of {a.passes} timings per call")
    for count in (2, 3):
        single, full, warm, ok, evals = [], [], [], 0, []
        cases = problems(a.n, a.seed + count, count)
        for p0, v0, items in cases:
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
        evaluation_us, stop_us = [], []
        for p0, v0, items in cases:
            us, n_eval = step_us(p0, v0, items)
            evaluation_us += us[:n_eval]
            stop_us += us[n_eval:]
        print(f"-- chains of {count}: {ok}/{a.n} flyable, {np.median(evals):.0f} chains evaluated per plan (median)")
        print(figures("single-ball plan (with its stop)", np.array(single)))
        print(figures(f"chain of {count}, full search + stop", np.array(full)))
        if warm:
            print(figures(f"chain of {count}, warm replan", np.array(warm)))
        print(figures(f"chain of {count}, a step: an evaluation", np.array(evaluation_us)))
        if stop_us:
            print(figures(f"chain of {count}, a step: a stop checked", np.array(stop_us)))
    a_ball, b_ball = pair_0_8_s_apart()
    choice_us = [best_us(lambda: choose_chain(1.0, HOVER, z, z, [a_ball, b_ball], LIMITS, VOLUME), 1)
                 for _ in range(max(5, a.n // 20))]
    print(figures("choice of a pair (set, order, times)", np.array(choice_us)))
    if a.plot:
        print(plot_double_interception(a.plot))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
