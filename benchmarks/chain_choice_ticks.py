"""Chain-choice ticks pooled over several lockstep bursts flights: the figure of issue 21's tick target.

    python benchmarks/chain_choice_ticks.py [--profile bursts] [--seeds 3,2] [--throws 40] [--rounds 3]
                                            [--also SEED:THROWS ...]

Flies ``gcs sitl --lockstep --profile P --throws N --seed S --quiet`` for every seed, ``--rounds``
times, then each ``--also`` flight once, all in this process (the planner warmed up once), and keeps
the controller's time of every tick that ran a step of a chain choice: the quantity of the summary's
``chain_choice_tick_ms`` (``FlightLoop.stats.replan_ms`` as the harness's tally notes it). Prints each
flight's p50 / p99 / max with its interception ticks' p50 (a gauge of the machine's speed at the
time), and the percentiles over every tick pooled. A run's p99 rests on some 60-300 ticks, so one slow
moment moves it; the pooled figure is steadier. Figures, not a verdict: run it with nothing else
running.
"""

from __future__ import annotations

import argparse
import contextlib
import io

import numpy as np

from gcs.cli.main import main as gcs_main
from gcs.harness.tally import ThrowTally


def fly(profile: str, seed: int, throws: int) -> tuple[list[float], list[float]]:
    """One flight: (chain-choice tick times, interception tick times) [ms]."""
    choice: list[float] = []
    intercept: list[float] = []
    note = ThrowTally.note_tick

    def noted(self, out, controller_ms, *args, **kwargs):  # the tally's own figure, kept per tick
        if controller_ms is not None:
            if out.chain_choice:
                choice.append(controller_ms)
            elif out.mode.value == "intercept" and not out.scan_step:
                intercept.append(controller_ms)
        return note(self, out, controller_ms, *args, **kwargs)

    ThrowTally.note_tick = noted  # type: ignore[method-assign]
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            rc = gcs_main(["sitl", "--lockstep", "--profile", profile, "--throws", str(throws), "--seed", str(seed),
                           "--quiet"])
    finally:
        ThrowTally.note_tick = note  # type: ignore[method-assign]
    if rc not in (0, None):
        raise SystemExit(f"gcs sitl exited {rc} (seed {seed})")
    return choice, intercept


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="bursts")
    ap.add_argument("--seeds", default="3,2", help="comma-separated seeds flown each round")
    ap.add_argument("--throws", type=int, default=40)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--also", nargs="*", default=["1:160"], help="SEED:THROWS flights flown once after the rounds")
    a = ap.parse_args(argv)
    flights = [(int(s), a.throws) for _ in range(a.rounds) for s in a.seeds.split(",")]
    flights += [(int(x.split(":")[0]), int(x.split(":")[1])) for x in a.also]
    pooled: list[float] = []
    for seed, throws in flights:
        choice, intercept = fly(a.profile, seed, throws)
        pooled += choice
        if choice:
            c = np.array(choice)
            print(f"seed {seed}, {throws} throws: {len(c)} chain-choice ticks, p50 {np.median(c):.2f} ms, "
                  f"p99 {np.percentile(c, 99):.2f} ms, max {c.max():.2f} ms (interception ticks p50 "
                  f"{np.median(intercept):.2f} ms)", flush=True)
        else:
            print(f"seed {seed}, {throws} throws: no chain-choice tick", flush=True)
    if pooled:
        p = np.array(pooled)
        print(f"pooled: {len(p)} chain-choice ticks, p50 {np.median(p):.2f} ms, p90 {np.percentile(p, 90):.2f} ms, "
              f"p99 {np.percentile(p, 99):.2f} ms, max {p.max():.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
