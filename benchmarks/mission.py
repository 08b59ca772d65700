"""Benchmark: the interception-time scan on realistic throws, step by step. Prints figures, asserts nothing.

    python benchmarks/mission.py [--n N] [--seed S] [--strategy NAME] [--hard]

For each of N seeded throws from the simulator's thrower (``--hard``: the
sim_hard envelope), the ball estimator is fed 0.15 s of 1 mm-noise mocap
samples, then the controller's scan runs (candidates every 10 ms until the
ball falls below the floor height, about 100 of them): once as a whole at one
instant (what one tick once did), and once as the controller runs
it, step by step, one step per tick (candidates with the screen and split
search; one full plan per step). Each step is timed (wall and thread CPU
time), next to its peer measured in the same run: one ``plan_interception``
to the chosen point, which is what every interception tick does anyway.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from gcs.estimation.ball import BallEstimator
from gcs.mission.controller import Controller
from gcs.mission.timing import STRATEGIES, TimingScan, candidate_times
from gcs.planning import plan_interception
from sim_bridge.ball import BallParams, BallState, step_ball
from sim_bridge.config import default_sitl_config, load_sitl_config
from sim_bridge.thrower import Thrower


def _timed(fn):
    w, c = time.perf_counter(), time.thread_time()
    out = fn()
    return out, (time.perf_counter() - w) * 1e3, (time.thread_time() - c) * 1e3


def _fmt(xs: list[float]) -> str:
    a = np.asarray(xs, dtype=float)
    return f"median {np.median(a):.2f} p99 {np.percentile(a, 99):.2f} max {a.max():.2f} ms" if a.size else "n/a"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--strategy", choices=STRATEGIES, default=None, help="default: all four")
    ap.add_argument("--hard", action="store_true", help="throws from configs/sim_hard.yaml")
    a = ap.parse_args()
    from gcs.config import DEFAULT_CONFIG_PATH
    from gcs.planning import warm_up
    warm_up()  # compiled planner kernels loaded first, as the CLI does before flying
    cfg = load_sitl_config(DEFAULT_CONFIG_PATH.parent / "sim_hard.yaml") if a.hard else default_sitl_config()
    ctl = Controller(cfg)
    mc = cfg.mission
    dt = 1.0 / 1000.0
    hp = np.array(cfg.arena.hover_point_m)
    z = np.zeros(3)
    stages = [("margin", ctl.choice_limits), ("full limits", ctl.limits)]
    for strategy in ([a.strategy] if a.strategy else STRATEGIES):
        thrower = Thrower(cfg.sim.thrower, cfg.arena.hover_point_m, cfg.vehicle.g_mps2, dt, seed=a.seed)
        rng = np.random.default_rng(a.seed)
        whole, steps, steps_cpu, peer, peer_cpu, n_steps, n_cand, chosen = [], [], [], [], [], [], [], 0
        kinds: dict[str, list[float]] = {"candidates": [], "split": [], "plan": []}
        for _ in range(a.n):
            throw = thrower.draw(0.0)
            est = BallEstimator.from_config(cfg)
            ball = BallState(np.array(throw.release_position_m), np.array(throw.release_velocity_mps), False)
            params = BallParams(cfg.vehicle.g_mps2, throw.drag_per_m, cfg.sim.thrower.ball_radius_m)
            t = 0.0
            for k in range(150):  # 0.15 s at 1 kHz, sampled at 200 Hz
                ball = step_ball(params, ball, dt)
                t += dt
                if k % 5 == 4:
                    est.update(t + cfg.natnet.latency_s, ball.position_m + rng.normal(0, 0.001, 3))

            def all_at_once():
                scan = TimingScan(strategy, stages, ctl.plan_volume)
                while (out := scan.step(t, hp, z, z, est.predict, mc.floor_height_m, mc.candidate_step_s,
                                        mc.min_lead_time_s)) is None:
                    pass
                return out

            _, w_all, _ = _timed(all_at_once)
            whole.append(w_all)
            scan = TimingScan(strategy, stages, ctl.plan_volume)
            out = None
            while out is None:
                kind = scan.next_step
                out, w, c = _timed(lambda: scan.step(t, hp, z, z, est.predict, mc.floor_height_m,
                                                     mc.candidate_step_s, mc.min_lead_time_s))
                steps.append(w)
                steps_cpu.append(c)
                kinds[kind].append(w)
            n_steps.append(scan.steps)
            n_cand.append(len(candidate_times(t, est.predict, mc.floor_height_m, mc.candidate_step_s,
                                              mc.min_lead_time_s)[0]))
            if out.t_hat_s is not None:
                chosen += 1
                target = est.predict(np.array([out.t_hat_s]))[0]
                _, w, c = _timed(lambda: plan_interception(hp, z, z, target, out.t_hat_s - t, ctl.limits, ctl.plan_volume,
                                                           "min_time_to_rest"))
                peer.append(w)
                peer_cpu.append(c)
        p99_step, p99_peer = np.percentile(steps, 99), np.percentile(peer, 99) if peer else float("nan")
        print(f"{strategy:14s} whole scan in one tick: {_fmt(whole)}")
        print(f"{'':14s} one scan step per tick: {_fmt(steps)} (CPU {_fmt(steps_cpu)}); "
              f"steps per scan median {int(np.median(n_steps))} max {max(n_steps)}")
        print(f"{'':14s}   by step: candidates {_fmt(kinds['candidates'])}; screen + split search "
              f"{_fmt(kinds['split'])}; "
              f"plan {_fmt(kinds['plan'])}")
        print(f"{'':14s} peer, one plan_interception (an interception tick's plan): {_fmt(peer)} "
              f"(CPU {_fmt(peer_cpu)})")
        print(f"{'':14s} ratios: step p99 / plan p99 = {p99_step / p99_peer:.2f}, whole-scan median / plan median "
              f"= {np.median(whole) / np.median(peer):.1f}; candidates per scan median {int(np.median(n_cand))}; "
              f"chosen {chosen}/{a.n}", flush=True)


if __name__ == "__main__":
    main()
