"""Benchmark: an hour of flight in lockstep with throws, in bounded memory. Prints figures, asserts nothing.

    python benchmarks/soak.py [--sim-minutes 60] [--seed 1] [--config F] [--signing] [--log] [--json OUT]

Runs `gcs sitl --lockstep` (run_lockstep: the real controller, estimators,
codecs and simulator over an in-memory network; .tlog written) for the given
simulated time with the thrower's automatic throws, and reports:

- resident memory (VmRSS from /proc/self/status) at the first tick (after the
  planner's warm-up), after the first simulated minute (warm: caches, lazily
  built tables) and at the end;
- the tick time (wall time of FlightLoop.tick: read both links, estimate,
  decide, send) p50/p99/max in the first and in the last simulated minute, and
  every --every minutes in between; also the tick's CPU time (this thread's),
  which a machine shared with other work disturbs less than the wall time.

--signing: MAVLink signing on at both ends (keys made in a temporary folder).
--log: the per-tick flight log too, rotated by the config (log.flight_log_max_mb).
Targets (long flights): RSS grows by less than 10 MB over the hour; the tick p99 does not grow.
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import secrets
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from gcs.config import config_with
from gcs.harness.lockstep import run_lockstep
from gcs.planning import warm_up
from sim_bridge.config import load_sitl_config


def rss_mb() -> float:
    """Current resident set size [MB] from /proc/self/status (Linux)."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no VmRSS in /proc/self/status: this benchmark needs Linux")


class Minutes:
    """Per simulated minute: exact tick-time quantiles (one minute is 12 000 ticks at 200 Hz), RSS, objects."""

    def __init__(self, every: int) -> None:
        self.every = every
        self.rows: list[dict] = []
        self._ticks: list[float] = []
        self._cpu: list[float] = []
        self._minute = 0
        self.wall0 = time.monotonic()
        self.rss_first_tick: float | None = None

    def __call__(self, t_s: float, tick_s: float, cpu_s: float, loop, world) -> None:
        if self.rss_first_tick is None:
            self.rss_first_tick = rss_mb()
        minute = int(t_s // 60.0)
        if minute != self._minute:
            self._close(loop, world)
            self._minute = minute
        self._ticks.append(tick_s * 1e3)
        self._cpu.append(cpu_s * 1e3)

    def _close(self, loop, world) -> None:
        a, c = np.asarray(self._ticks), np.asarray(self._cpu)
        self._ticks, self._cpu = [], []
        row = dict(minute=self._minute + 1, ticks=int(a.size), p50_ms=float(np.percentile(a, 50)),
                   p99_ms=float(np.percentile(a, 99)), max_ms=float(a.max()),
                   cpu_p50_ms=float(np.percentile(c, 50)), cpu_p99_ms=float(np.percentile(c, 99)), rss_mb=rss_mb(),
                   objects=len(gc.get_objects()), throws=world.results.total, hits=world.hits,
                   wall_s=time.monotonic() - self.wall0)
        self.rows.append(row)
        if row["minute"] == 1 or row["minute"] % self.every == 0:
            print(f"  minute {row['minute']:3d}: tick p50 {row['p50_ms']:.2f} ms, p99 {row['p99_ms']:.2f} ms, "
                  f"max {row['max_ms']:.1f} ms (CPU p50 {row['cpu_p50_ms']:.2f}, p99 {row['cpu_p99_ms']:.2f}); RSS {row['rss_mb']:.1f} MB; {row['objects']} objects; "
                  f"{row['throws']} throws, {row['hits']} hits; wall {row['wall_s']:.0f} s", flush=True)

    def finish(self, loop, world) -> None:
        """The last minute counts only if it is at least half full (a run ends on a minute boundary)."""
        if len(self._ticks) >= 0.5 * max((r["ticks"] for r in self.rows), default=0):
            self._close(loop, world)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sim-minutes", type=float, default=60.0, help="simulated flight time [min] (default 60)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--config", default=None)
    ap.add_argument("--signing", action="store_true", help="MAVLink signing at both ends")
    ap.add_argument("--log", action="store_true", help="write the per-tick flight log (rotated)")
    ap.add_argument("--every", type=int, default=5, help="print a line every this many simulated minutes")
    ap.add_argument("--json", dest="json_out", help="write the figures here")
    ap.add_argument("--keep", action="store_true", help="keep the temporary folder (.tlog, flight log, key)")
    a = ap.parse_args()
    tmp = tempfile.mkdtemp(prefix="gcs-soak-")
    cfg = config_with(load_sitl_config(a.config), mavlink__tlog_dir=os.path.join(tmp, "runs"))
    if a.signing:
        key = Path(tmp, "soak.key")
        key.write_text(secrets.token_hex(32) + "\n")
        key.chmod(0o600)
        cfg = config_with(cfg, mavlink__signing_key_file=str(key), sim__link__signing_key_file=str(key))
    warm = warm_up()  # the planner's kernels compiled before "start", as a GCS does before arming
    gc.collect()
    rss_before = rss_mb()
    minutes = Minutes(a.every)
    print(f"soak: {a.sim_minutes:g} simulated minutes in lockstep, seed {a.seed}, signing "
          f"{'on' if a.signing else 'off'}, flight log {'on' if a.log else 'off'}; planner warm-up "
          f"{warm.seconds:.1f} s; RSS before {rss_before:.1f} MB",
          flush=True)
    holder: dict = {}

    def hook(t_s, tick_s, cpu_s, loop, world):
        holder["loop"], holder["world"] = loop, world
        minutes(t_s, tick_s, cpu_s, loop, world)

    wall0 = time.monotonic()
    summary = run_lockstep(cfg, throws=100000, seed=a.seed, timeout_s=a.sim_minutes * 60.0,
                           log_path=os.path.join(tmp, "flight.jsonl") if a.log else None, quiet=True, on_tick=hook)
    wall = time.monotonic() - wall0
    minutes.finish(holder["loop"], holder["world"])
    rows = minutes.rows
    first, last = rows[0], rows[-1]
    second = rows[1] if len(rows) > 1 else rows[0]
    keys = ("p50_ms", "p99_ms", "max_ms", "cpu_p50_ms", "cpu_p99_ms", "ticks")
    end_rss = rss_mb()
    out = dict(sim_minutes=a.sim_minutes, seed=a.seed, signing=a.signing, flight_log=a.log, wall_s=wall,
               wall_per_sim_s=wall / (a.sim_minutes * 60.0),
               rss_mb=dict(before=rss_before, first_tick=minutes.rss_first_tick, after_first_minute=first["rss_mb"],
                           end=end_rss, growth_from_first_tick=end_rss - minutes.rss_first_tick,
                           growth_after_first_minute=end_rss - first["rss_mb"]),
               tick_ms=dict(first_minute={k: first[k] for k in keys}, last_minute={k: last[k] for k in keys},
                            p99_last_over_first=last["p99_ms"] / first["p99_ms"],
                            cpu_p99_last_over_first=last["cpu_p99_ms"] / first["cpu_p99_ms"],
                            p99_second_over_first=second["p99_ms"] / first["p99_ms"]),
               objects=dict(after_first_minute=first["objects"], end=last["objects"]),
               throws=summary["throws"], hits=summary["hits"], attempted=summary["attempted"],
               tick_latency_ms=summary["tick_latency_ms"], replan_ms=summary["replan_ms"],
               signing_counters=summary["signing"], minutes=rows)
    r, tk = out["rss_mb"], out["tick_ms"]
    print(f"soak: {out['throws']} throws, {out['hits']} hits ({out['attempted']} attempted) in {a.sim_minutes:g} "
          f"simulated minutes; wall {wall:.0f} s ({out['wall_per_sim_s']:.2f} s per simulated s)")
    print(f"soak: RSS first tick {r['first_tick']:.1f} MB, after minute 1 {r['after_first_minute']:.1f} MB, "
          f"end {r['end']:.1f} MB: growth {r['growth_from_first_tick']:+.1f} MB from the first tick, "
          f"{r['growth_after_first_minute']:+.1f} MB after the first minute (target < 10 MB)")
    print(f"soak: tick p99 first minute {tk['first_minute']['p99_ms']:.2f} ms, last minute "
          f"{tk['last_minute']['p99_ms']:.2f} ms (ratio {tk['p99_last_over_first']:.2f}; CPU p99 "
          f"{tk['first_minute']['cpu_p99_ms']:.2f} -> {tk['last_minute']['cpu_p99_ms']:.2f} ms, ratio "
          f"{tk['cpu_p99_last_over_first']:.2f}); p50 "
          f"{tk['first_minute']['p50_ms']:.2f} -> {tk['last_minute']['p50_ms']:.2f} ms; Python objects "
          f"{out['objects']['after_first_minute']} -> {out['objects']['end']}")
    if a.json_out:
        Path(a.json_out).write_text(json.dumps(out, indent=1))
    if a.keep:
        print(f"soak: files kept in {tmp}")
    else:
        shutil.rmtree(tmp, ignore_errors=True)
    sys.stdout.flush()


if __name__ == "__main__":
    main()
