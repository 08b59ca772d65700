"""Estimator timings on this machine: prints, never asserts.

    /tmp/venv/bin/python benchmarks/estimation.py [--throws N]

BallEstimator.update (filter updates only, start-up excluded), BallEstimator.predict
over 100 times spread across the rest of the flight, VehicleEstimator.update_pose
and state_at (latency prediction over the command history), MarkerTracker.update
(~5 markers, ~5 candidates, with and without a ball in flight).
"""

from __future__ import annotations

import argparse
import math
import os
import platform
import time
import timeit

import numpy as np

from gcs.estimation.ball import BallEstimator, UpdateStatus, propagate_ball
from gcs.estimation.markers import MarkerTracker
from gcs.estimation.vehicle import VehicleEstimator


def _stats_us(samples_s: list[float]) -> str:
    a = np.array(samples_s) * 1e6
    return f"median {np.median(a):8.1f} us   p99 {np.percentile(a, 99):8.1f} us   (n={a.size})"


def bench_ball(throws: int, seed: int = 0) -> None:
    rng = np.random.default_rng(seed)
    upd, pred = [], []
    clock = time.perf_counter
    for n in range(throws):
        k = rng.uniform(0.05, 0.3)
        p0 = np.array([3.0, 0.5, 1.3]) + rng.normal(0, 0.2, 3)
        v0 = np.array([-3.5, -0.3, 5.5]) + rng.normal(0, 0.3, 3)
        times = np.arange(0.0, 1.5, 0.005)
        p, _ = propagate_ball(p0, v0, k, times, step_s=0.0005)   # truth, fine step
        m = int(np.argmax(p[:, 2] < 0.05)) or len(times)
        est = BallEstimator(mocap_latency_s=0.0)
        for i in range(m):
            z = p[i] + rng.normal(0, 0.001, 3)
            t0 = clock()
            r = est.update(times[i], z)
            dt = clock() - t0
            if r.status is UpdateStatus.ACCEPTED and r.reason == "filter update":
                upd.append(dt)
            if i % 10 == 5 and est.state is not None and i < m - 1:
                q = np.linspace(times[i], times[m - 1], 100)
                t0 = clock()
                est.predict(q)
                pred.append(clock() - t0)
    print(f"BallEstimator.update          {_stats_us(upd)}")
    a = np.array(pred) * 1e3
    print(f"BallEstimator.predict(100 t)  median {np.median(a):8.3f} ms   p99 {np.percentile(a, 99):8.3f} ms   "
          f"(n={a.size}, horizons up to 1.2 s, RK4 step 5 ms)")


def bench_vehicle(seconds: float = 5.0) -> None:
    """update_pose and state_at (to the command-effect time, as the loop asks) at 200 Hz poses and commands,
    with the lean filter and with filterpy's KalmanFilter (the reference) in the same run."""
    medians = {}
    for kalman in ("lean", "filterpy"):
        est = VehicleEstimator(mocap_latency_s=0.005, command_latency_s=0.010, kalman=kalman)
        rng = np.random.default_rng(1)
        upd, st = [], []
        clock = time.perf_counter
        for i in range(int(seconds / 0.005)):
            t = i * 0.005
            z = np.array([0.0, 0.0, 1.5]) + rng.normal(0, 0.0005, 3)
            t0 = clock()
            est.update_pose(t + 0.0001, z, np.eye(3))
            t1 = clock()
            est.state_at(t + 0.0002 + 0.010)
            t2 = clock()
            est.note_command(t + 0.0003, 9.81 + math.sin(t), [0.5 * math.sin(3 * t), 0.2, 0.0])
            upd.append(t1 - t0)
            st.append(t2 - t1)
        print(f"VehicleEstimator.update_pose  ({kalman:8s}) {_stats_us(upd)}")
        print(f"VehicleEstimator.state_at     ({kalman:8s}) {_stats_us(st)}")
        medians[kalman] = float(np.median(upd))
    print(f"update_pose: filterpy / lean median ratio {medians['filterpy'] / medians['lean']:.1f}")


def bench_markers(seconds: float = 5.0, seed: int = 2) -> None:
    """MarkerTracker.update at 200 Hz: 4 static strays + a wobbling hand (~5 markers, ~5-6 candidates) with
    no ball, then the same with a ball in flight (its window refit every frame)."""
    rng = np.random.default_rng(seed)
    strays = rng.uniform([-3, -3, 0], [3, 3, 3], size=(4, 3))
    hand = np.array([2.5, 0.0, 1.3])
    p0, v0 = np.array([2.5, 0.0, 1.4]), np.array([-3.0, 0.2, 6.0])
    clock = time.perf_counter
    for label, ball in (("no ball", False), ("ball in flight", True)):
        tr = MarkerTracker()
        out = []
        n = int(seconds / 0.005)
        for i in range(n):
            t = i * 0.005
            pts = [*strays, hand + 0.03 * math.sin(4 * math.pi * t) * np.array([1.0, 0.0, 0.0])]
            if ball:
                tb = t % 1.0           # a throw a second, 1 s of flight (no floor in this bench)
                pts.append(p0 + v0 * tb + np.array([0.0, 0.0, -0.5 * 9.81 * tb * tb]))
            f = np.array(pts) + rng.normal(0, 0.001, (len(pts), 3))
            t0 = clock()
            u = tr.update(t, f)
            dt = clock() - t0
            if not ball or (u.ball_track_id is not None and not u.new_ball):
                out.append(dt)
        print(f"MarkerTracker.update ({label:14s}) {_stats_us(out)}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--throws", type=int, default=20)
    args = ap.parse_args()
    calib = min(timeit.repeat("sum(range(1000))", number=2000, repeat=5)) / 2000 * 1e6
    print(f"# {platform.processor() or platform.machine()}, Python {platform.python_version()}, "
          f"numpy {np.__version__}; sum(range(1000)) {calib:.1f} us, load {os.getloadavg()[0]:.1f}")
    bench_ball(args.throws)
    bench_vehicle()
    bench_markers()


if __name__ == "__main__":
    main()
