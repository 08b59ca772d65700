"""Wall time of one small campaign on 1 and on 2 local workers, in the same run; figures, no verdict.

The same runs (default: sim_hard and arena_markers_hard, 10 throws each, seed 1, one flight per run)
through ``gcs.harness.runner`` with ``--workers 1`` (in this process) and ``--workers 2`` (a spawn process
pool), in alternating order over ``--rounds``; prints each wall time, the ratio 2 workers / 1 worker and
whether the per-throw results were the same (they must be: the test asserts it, this only reports it).
The machine's other load counts in the wall time: on a shared machine say so beside the figures.

    python benchmarks/campaign_workers.py --profiles sim_hard,arena_markers_hard --throws 10
"""

from __future__ import annotations

import argparse
import json
import os
import time

from gcs.cli.sitl import profile_path
from gcs.harness import runner
from gcs.planning import warm_up


def campaign(specs: list[runner.RunSpec], workers: int, chunk: int | None) -> tuple[float, dict]:
    t0 = time.perf_counter()
    merged = runner.run_campaign(specs, runner.EngineOptions("local", workers), chunk_throws=chunk)
    return time.perf_counter() - t0, merged


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profiles", default="sim_hard,arena_markers_hard")
    p.add_argument("--throws", type=int, default=10)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--chunk", type=int, default=None, help="throws per task (default: one flight per run)")
    p.add_argument("--rounds", type=int, default=1)
    a = p.parse_args(argv)
    warm_up()
    specs = [runner.RunSpec(n, str(profile_path(n)), a.throws, a.seed) for n in a.profiles.split(",")]
    print(f"{len(specs)} profiles x {a.throws} throws, chunk {a.chunk}, {os.cpu_count()} cores "
          f"(load average {os.getloadavg()[0]:.1f} at the start)")
    times: dict[int, list[float]] = {1: [], 2: []}
    views = {}
    for r in range(a.rounds):
        for w in ((1, 2) if r % 2 == 0 else (2, 1)):
            s, merged = campaign(specs, w, a.chunk)
            times[w].append(s)
            views[w] = json.dumps({k: runner.deterministic_view(v) for k, v in merged.items()}, sort_keys=True)
            print(f"round {r + 1}: {w} worker(s) {s:.1f} s", flush=True)
    one, two = min(times[1]), min(times[2])
    print(f"best wall time: 1 worker {one:.1f} s, 2 workers {two:.1f} s, ratio {two / one:.2f} "
          f"(load average {os.getloadavg()[0]:.1f} at the end); per-throw results "
          f"{'identical' if views[1] == views[2] else 'DIFFERENT'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
