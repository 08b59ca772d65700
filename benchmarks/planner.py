"""Planner benchmark: per-axis planner against Ruckig on the same random problems.

    python benchmarks/planner.py [--n N] [--seed S] [--repeats R] [--only NAME ...]

Prints figures, asserts nothing. Each section is a named function in
BENCHMARKS taking the shared Context and returning printable lines; add new
sections (e.g. the ball estimator) by appending to that list.
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

ARGS = ("q0", "v0", "a0", "q_f", "a_lo", "a_hi", "j_max")


# --------------------------------------------------------------------------- shared problems


def axis_problems(n: int, seed: int) -> dict[str, np.ndarray]:
    """Random to-rest / interception problems (same ranges as tests/test_axis_bulk.py)."""
    rng = np.random.default_rng(seed)
    p = dict(
        q0=rng.uniform(-20, 20, n),
        q_f=rng.uniform(-20, 20, n),
        v0=rng.uniform(-15, 15, n),
        a_lo=rng.uniform(-9.8, -0.5, n),
        a_hi=rng.uniform(0.5, 30, n),
        j_max=np.exp(rng.uniform(0.0, np.log(500.0), n)),
    )
    a0 = p["a_lo"] + (p["a_hi"] - p["a_lo"]) * rng.uniform(0, 1, n)
    kind = rng.uniform(0, 1, n)
    above, below = kind > 0.85, kind < 0.10
    a0[above] = p["a_hi"][above] + rng.uniform(0, 20, above.sum())
    a0[below] = p["a_lo"][below] - rng.uniform(0, 15, below.sum())
    p["a0"] = a0
    # interception: t_hat after the bring-back, q_hat inside the reachable interval
    tb = np.maximum(np.maximum(a0 - p["a_hi"], p["a_lo"] - a0), 0.0) / p["j_max"]
    p["t_hat"] = tb + rng.uniform(0.05, 2.5, n)
    p["u"] = rng.uniform(0.02, 0.98, n)
    return p


def row(p, i, keys=ARGS):
    return tuple(float(p[k][i]) for k in keys)


@dataclass
class Context:
    n: int
    seed: int
    repeats: int
    problems: dict[str, np.ndarray]
    results: dict[str, float] = field(default_factory=dict)  # figures later sections may compare to


def per_call_us(fn, items, passes: int = 2) -> np.ndarray:
    """Wall time of each call fn(*item) in microseconds, the best of `passes` runs per item
    (so a scheduler stall on a shared machine does not land in the p99)."""
    out = np.full(len(items), np.inf)
    clock = time.perf_counter_ns
    for _ in range(passes):
        for k, item in enumerate(items):
            t0 = clock()
            fn(*item)
            out[k] = min(out[k], (clock() - t0) / 1e3)
    return out


def fmt(us: np.ndarray) -> str:
    return f"median {np.median(us):8.2f} us   p99 {np.percentile(us, 99):8.2f} us   (n={len(us)}, best of 2 each)"


# --------------------------------------------------------------------------- Ruckig reference


class RuckigAxis:
    """Ruckig 1-DoF position interface with target v = a = 0 and velocity limits that never bind."""

    V_LIMIT = 1e4

    def __init__(self):
        import ruckig

        self.rk = ruckig
        self.otg = ruckig.Ruckig(1)
        self.inp = ruckig.InputParameter(1)
        self.traj = ruckig.Trajectory(1)
        self.inp.target_velocity = [0.0]
        self.inp.target_acceleration = [0.0]
        self.inp.max_velocity = [self.V_LIMIT]
        self.inp.min_velocity = [-self.V_LIMIT]
        self.calls = 0

    def _set(self, q0, v0, a0, a_lo, a_hi, j_max):
        inp = self.inp
        inp.current_position = [q0]
        inp.current_velocity = [v0]
        inp.current_acceleration = [a0]
        inp.max_acceleration = [a_hi]
        inp.min_acceleration = [a_lo]
        inp.max_jerk = [j_max]

    def to_rest(self, q0, v0, a0, q_f, a_lo, a_hi, j_max):
        self._set(q0, v0, a0, a_lo, a_hi, j_max)
        self.inp.target_position = [q_f]
        self.otg.calculate(self.inp, self.traj)
        self.calls += 1
        return self.traj.duration

    def position_at(self, q0, v0, a0, q_f, t, a_lo, a_hi, j_max):
        self.to_rest(q0, v0, a0, q_f, a_lo, a_hi, j_max)
        return self.traj.at_time(t)[0][0] if t < self.traj.duration else q_f

    def fastest_stop(self, q0, v0, a0, a_lo, a_hi, j_max):
        self._set(q0, v0, a0, a_lo, a_hi, j_max)
        self.inp.control_interface = self.rk.ControlInterface.Velocity
        self.otg.calculate(self.inp, self.traj)
        self.calls += 1
        q = self.traj.at_time(self.traj.duration)[0][0]
        self.inp.control_interface = self.rk.ControlInterface.Position
        return q

    def intercept(self, q0, v0, a0, q_hat, t_hat, a_lo, a_hi, j_max):
        """Bisection over q_f from the fastest stop outwards; returns (q_f, duration)."""

        def Q(qf):
            return self.position_at(q0, v0, a0, qf, t_hat, a_lo, a_hi, j_max)

        q_s = self.fastest_stop(q0, v0, a0, a_lo, a_hi, j_max)
        Qs = Q(q_s)
        if Qs == q_hat:
            return q_s, self.to_rest(q0, v0, a0, q_s, a_lo, a_hi, j_max)
        s = 1.0 if q_hat > Qs else -1.0
        a, step = q_s, 1.0
        b = q_s + s * step
        while s * (Q(b) - q_hat) < 0 and step < 1e4:
            a, step = b, 2 * step
            b = q_s + s * step
        for _ in range(200):
            mid = 0.5 * (a + b)
            if mid == a or mid == b or abs(b - a) <= 1e-12 * (1 + abs(b)):
                break
            if s * (Q(mid) - q_hat) < 0:
                a = mid
            else:
                b = mid
        return b, self.to_rest(q0, v0, a0, b, a_lo, a_hi, j_max)


# --------------------------------------------------------------------------- sections


def bench_to_rest_scalar(ctx: Context) -> list[str]:
    from gcs.planning import to_rest

    items = [row(ctx.problems, i) for i in range(ctx.n)]
    per_call_us(to_rest, items[:50])  # warm-up
    us = per_call_us(to_rest, items)
    ctx.results["ours.to_rest.us"] = float(np.median(us))
    return [f"to_rest (scalar, ours)            {fmt(us)}"]


def bench_to_rest_duration(ctx: Context) -> list[str]:
    from gcs.planning import to_rest_duration

    big = axis_problems(10_000, ctx.seed + 1)
    args = [big[k] for k in ARGS]
    to_rest_duration(*args)
    times = []
    for _ in range(ctx.repeats):
        t0 = time.perf_counter_ns()
        to_rest_duration(*args)
        times.append((time.perf_counter_ns() - t0) / 10_000)
    ctx.results["ours.to_rest_duration.ns"] = float(np.median(times))
    return [
        f"to_rest_duration (10,000 problems) median {np.median(times):8.1f} ns/problem "
        f"(min {min(times):.1f}, max {max(times):.1f}, {ctx.repeats} repeats)"
    ]


def _intercept_items(ctx: Context):
    from gcs.planning import reachable_interval

    p = ctx.problems
    items = []
    for i in range(ctx.n):
        q0, v0, a0, _, a_lo, a_hi, J = row(p, i)
        t_hat = float(p["t_hat"][i])
        lo, hi = (float(x) for x in reachable_interval(q0, v0, a0, t_hat, a_lo, a_hi, J))
        items.append((q0, v0, a0, lo + float(p["u"][i]) * (hi - lo), t_hat, a_lo, a_hi, J))
    return items


def bench_intercept(ctx: Context) -> list[str]:
    from gcs.planning import intercept

    items = _intercept_items(ctx)
    per_call_us(intercept, items[:50])
    us = per_call_us(intercept, items)
    ctx.results["ours.intercept.us"] = float(np.median(us))
    ctx.results["ours.intercept.p99"] = float(np.percentile(us, 99))
    return [f"intercept (scalar, ours)          {fmt(us)}"]


def bench_plan_interception(ctx: Context) -> list[str]:
    from gcs.planning import VehicleLimits, plan_interception

    rng = np.random.default_rng(ctx.seed + 2)
    n = min(ctx.n, 1000)
    lines = []
    # (name, limits, problems): the benchmark's own moving starts, and the acceptance test's targets from rest
    fast = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(200.0, 200.0, 200.0), omega_max=20.0, g=9.81)
    issue = VehicleLimits(a_min=2.0, a_max=20.0, j_max=(60.0, 60.0, 60.0), omega_max=12.0, g=9.81)
    moving, rest = [], []
    z = np.zeros(3)
    for _ in range(n):
        p0 = np.array([0.0, 0.0, 1.5]) + rng.uniform(-1, 1, 3)
        v0 = rng.uniform(-1, 1, 3)
        a0 = rng.uniform(-1, 1, 3)
        moving.append((p0, v0, a0, p0 + rng.uniform(-1.5, 1.5, 3), float(rng.uniform(0.6, 1.5)), fast))
        rest.append((z, z, z, rng.uniform(-1, 1, 3) * np.array([2.5, 2.5, 1.5]), float(rng.uniform(0.3, 1.3)), issue))
    for name, items in (("moving start, j 200, omega 20", moving), ("from rest, j 60, omega 12  ", rest)):
        outcomes: dict[str, int] = {}

        def run(*a):
            key = plan_interception(*a).status.name
            outcomes[key] = outcomes.get(key, 0) + 1

        per_call_us(run, items[:20], passes=1)
        outcomes.clear()
        us = per_call_us(run, items, passes=1)  # outcomes counted once per problem
        us = np.minimum(us, per_call_us(plan_interception, items, passes=1))
        if not lines:
            ctx.results["ours.plan_interception.us"] = float(np.median(us))
            ctx.results["ours.plan_interception.p99"] = float(np.percentile(us, 99))
        counts = ", ".join(f"{k} {v}" for k, v in sorted(outcomes.items()))
        lines += [f"plan_interception ({name}) {fmt(us)}", f"  outcomes: {counts}"]
    return lines


def bench_ruckig_to_rest(ctx: Context) -> list[str]:
    try:
        ra = RuckigAxis()
    except ImportError as e:
        return [f"ruckig                            skipped: {e}"]
    items = [row(ctx.problems, i) for i in range(ctx.n)]
    per_call_us(ra.to_rest, items[:50])
    us = per_call_us(ra.to_rest, items)
    med = float(np.median(us))
    ctx.results["ruckig.to_rest.us"] = med
    lines = [f"to_rest (scalar, Ruckig binding)  {fmt(us)}"]
    ours = ctx.results.get("ours.to_rest.us")
    if ours:
        lines.append(f"  ratio to_rest ours/ruckig        {ours / med:8.2f}")
    ours_vec = ctx.results.get("ours.to_rest_duration.ns")
    if ours_vec:
        lines.append(f"  ratio to_rest_duration per problem / ruckig per call {ours_vec / (med * 1e3):8.3f}")
    # agreement on these problems (a figure, the tests hold the verdict)
    from gcs.planning import to_rest_duration

    T_ours = to_rest_duration(*(ctx.problems[k] for k in ARGS))
    T_r = np.array([ra.to_rest(*it) for it in items])
    rel = np.abs(T_ours - T_r) / np.maximum(T_r, 1e-300)
    lines.append(f"  |T_ours - T_ruckig| / T_ruckig   max {rel.max():.2e}, median {np.median(rel):.2e}")
    return lines


def bench_ruckig_intercept(ctx: Context) -> list[str]:
    try:
        ra = RuckigAxis()
    except ImportError as e:
        return [f"ruckig                            skipped: {e}"]
    items = _intercept_items(ctx)
    n = min(len(items), max(200, ctx.n // 4))  # each is ~100 Ruckig calls
    items = items[:n]
    ra.calls = 0
    us = per_call_us(ra.intercept, items, passes=1)
    calls = ra.calls / n
    us = np.minimum(us, per_call_us(ra.intercept, items, passes=1))
    med = float(np.median(us))
    lines = [f"intercept (bisection around Ruckig) {fmt(us)}, {calls:.0f} Ruckig calls each"]
    ours = ctx.results.get("ours.intercept.us")
    if ours:
        lines.append(f"  ratio intercept ours/ruckig      {ours / med:8.3f} (median), "
                     f"{ctx.results['ours.intercept.p99'] / np.percentile(us, 99):.3f} (p99)")
    from gcs.planning import intercept

    d = []
    for it in items:
        m = intercept(*it)
        qf, T = ra.intercept(*it)
        d.append(abs(m.duration - T) / T)
    d = np.array(d)
    lines.append(f"  |T_ours - T_ruckig| / T_ruckig   max {d.max():.2e}, median {np.median(d):.2e}, "
                 f"> 1e-9: {(d > 1e-9).sum()} of {n}")
    return lines


BENCHMARKS: list[tuple[str, Callable[[Context], list[str]]]] = [
    ("axis.to_rest", bench_to_rest_scalar),
    ("axis.to_rest_duration", bench_to_rest_duration),
    ("axis.intercept", bench_intercept),
    ("planning.plan_interception", bench_plan_interception),
    ("ruckig.to_rest", bench_ruckig_to_rest),
    ("ruckig.intercept", bench_ruckig_intercept),
    # ("estimation.ball", bench_ball_estimator),  # to be added with gcs.estimation
]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=2000, help="random problems per section (default 2000)")
    ap.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    ap.add_argument("--repeats", type=int, default=7, help="repeats of the vectorised batch (default 7)")
    ap.add_argument("--only", nargs="*", default=None, help="run only the named sections")
    a = ap.parse_args(argv)
    ctx = Context(n=a.n, seed=a.seed, repeats=a.repeats, problems=axis_problems(a.n, a.seed))
    import platform

    print(f"planner benchmark: n={a.n} seed={a.seed} python {platform.python_version()} numpy {np.__version__}"
          f" on {platform.machine()}")
    try:
        import ruckig

        print(f"ruckig {getattr(ruckig, '__version__', '?')}")
    except ImportError:
        pass
    from gcs.planning import warm_up

    w = warm_up()  # compile or load every kernel first, as the CLI does before arming
    print(f"warm-up: {w['seconds']:.2f} s for {w['kernels']} entry kernels (jit {'on' if w['jit'] else 'off'})")
    for name, fn in BENCHMARKS:
        if a.only and name not in a.only:
            continue
        print(f"[{name}]")
        t0 = time.perf_counter()
        try:
            lines = fn(ctx)
        except Exception as e:  # a benchmark prints, it does not fail
            lines = [f"error: {type(e).__name__}: {e}"]
        for line in lines:
            print("  " + line)
        print(f"  ({time.perf_counter() - t0:.1f} s)")
        sys.stdout.flush()
    return 0


if __name__ == "__main__":
    sys.exit(main())
