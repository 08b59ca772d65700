"""Benchmark: the interception-time scan (issue 3) on realistic throws. Prints figures, asserts nothing.

    python benchmarks/mission.py [--n N] [--seed S]

For each of N seeded throws from the simulator's thrower, the ball estimator
is fed 0.15 s of 1 mm-noise mocap samples, then the full scan runs: candidate
times every 10 ms until the ball falls below the floor height (about 100
candidates), the reachable-set screen, and full 3D plans as needed.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from sim_bridge.config import default_sitl_config
from gcs.estimation.ball import BallEstimator
from gcs.mission.controller import Controller
from gcs.mission.timing import candidate_times, choose_interception_time
from sim_bridge.ball import BallParams, BallState, step_ball
from sim_bridge.thrower import Thrower


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    cfg = default_sitl_config()
    ctl = Controller(cfg)
    mc = cfg.mission
    dt = 1.0 / 1000.0
    thrower = Thrower(cfg.sim.thrower, cfg.arena.hover_point_m, cfg.vehicle.g_mps2, dt, seed=a.seed)
    rng = np.random.default_rng(a.seed)
    hp = np.array(cfg.arena.hover_point_m)
    scan_ms, n_cand, feas = [], [], []
    for _ in range(a.n):
        throw = thrower.draw(0.0)
        est = BallEstimator.from_config(cfg)
        ball = BallState(np.array(throw.release_position_m), np.array(throw.release_velocity_mps), on_floor=False)
        params = BallParams(cfg.vehicle.g_mps2, throw.drag_per_m, cfg.sim.thrower.ball_radius_m)
        t = 0.0
        for k in range(150):  # 0.15 s at 1 kHz, sampled at 200 Hz
            ball = step_ball(params, ball, dt)
            t += dt
            if k % 5 == 4:
                est.update(t + cfg.natnet.latency_s, ball.position_m + rng.normal(0, 0.001, 3))
        t0 = time.perf_counter()
        times, pos = candidate_times(t, est.predict, mc.floor_height_m, mc.candidate_step_s, mc.min_lead_time_s)
        ch = choose_interception_time(t, hp, np.zeros(3), np.zeros(3), times, pos, ctl.choice_limits, ctl.volume,
                                      mc.strategy)
        scan_ms.append((time.perf_counter() - t0) * 1e3)
        n_cand.append(len(times))
        feas.append(ch.t_hat_s is not None)
    s = np.array(scan_ms)
    print(f"interception-time scan ({mc.strategy}): median {np.median(s):.2f} ms, p99 {np.percentile(s, 99):.2f} ms, "
          f"max {s.max():.2f} ms over {a.n} throws; candidates per scan median {int(np.median(n_cand))}; "
          f"feasible {sum(feas)}/{a.n}")


if __name__ == "__main__":
    main()
