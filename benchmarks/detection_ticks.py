"""Where a detection tick's time goes: the real FlightLoop in lockstep, its parts timed in place.

    python benchmarks/detection_ticks.py [--profile arena_markers_hard] [--throws 30] [--seed 1]

Flies ``--throws`` throws of a profile in lockstep (in-memory network, virtual clock, tlog on as
``gcs sitl`` writes it, no flight log) and times, in thread CPU time, every part of each tick that
ran a step of the interception-time scan: NatNet decode, the marker tracker, the ball and vehicle
estimators, the controller, MAVLink, the tlog. A nested part counts in the innermost one only. The
first throw's ticks are left out (cold caches after take-off). It prints p50 / mean / p99 per part,
three figures for the whole tick, and the parts of the slowest ticks. These are figures, not a
verdict: the 2 ms target is on the controller's tick (``detection_tick_ms``), and docs/results.md
says what the whole tick holds besides.
"""

from __future__ import annotations

import argparse
import tempfile

import numpy as np

from gcs.cli.sitl import profile_path
from gcs.config import config_with
from gcs.harness.lockstep import LockstepFlight
from gcs.harness.part_times import PartTimes
from gcs.planning import warm_up
from sim_bridge.config import load_sitl_config

#: parts that are I/O or logging: the tick without them is what the detection itself costs
IO_PARTS = ("MAVLink poll", "heartbeat", "tlog write", "MAVLink encode + sendto", "NatNet receive")


def detection_ticks(profile: str, throws: int, seed: int) -> list[dict[str, float]]:
    """Per detection tick (after the first throw): {part: thread CPU [s]}, plus "whole tick"."""
    with tempfile.TemporaryDirectory(prefix="gcs-detection-ticks-") as tlogs:
        cfg = config_with(load_sitl_config(profile_path(profile)), mavlink__tlog_dir=tlogs)
        flight = LockstepFlight(cfg, throws, seed, tlog_prefix="detection-ticks")
        loop, world = flight.loop, flight.world
        times = PartTimes()
        parts = [("NatNet receive", flight.natnet, "receive"), ("NatNet peek", flight.natnet, "peek"),
                 ("NatNet decode + handle", flight.natnet, "take"), ("answer (command first)", loop, "_answer"),
                 ("frame intake (the rest)", loop, "_ingest"), ("vehicle estimator update", loop.vehicle, "update_pose"),
                 ("tick input", loop, "_tick_input"), ("state prediction", loop.vehicle, "state_at"),
                 ("controller", loop.controller, "tick"), ("MAVLink encode + sendto", flight.link, "send_attitude_target"),
                 ("tlog write", flight.tlog, "write"), ("MAVLink poll", flight.link, "poll"),
                 ("heartbeat", flight.link, "send_heartbeat")]
        if loop.markers is not None:
            parts.append(("marker tracker", loop.markers, "update"))
        parts += [(f"ball estimator {i} update", b, "update") for i, b in enumerate(loop.balls)]
        times.wrap(parts)
        rows = []
        try:
            while world.results.total < throws and flight.t < 60.0 + 30.0 * throws:
                times.clear()
                out = flight.tick()
                if out.scan_step and world.results.total >= 1:
                    rows.append(dict(times.cpu, **{"whole tick": flight.last_tick.cpu_s}))
        finally:
            flight.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="arena_markers_hard", help="configs/NAME.yaml")
    ap.add_argument("--throws", type=int, default=30)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--slowest", type=int, default=5, help="ticks whose parts are listed")
    a = ap.parse_args()
    print(f"benchmark: {warm_up()}", flush=True)
    rows = detection_ticks(a.profile, a.throws, a.seed)
    if not rows:
        print("no detection tick after the first throw")
        return
    ms = {k: np.array([r.get(k, 0.0) for r in rows]) * 1e3 for k in {k for r in rows for k in r}}
    print(f"{a.profile}, seed {a.seed}: {len(rows)} detection ticks after the first throw, thread CPU [ms]")
    for k in sorted(ms, key=lambda k: -ms[k].mean()):
        if k != "whole tick":
            print(f"  {k:32s} p50 {np.median(ms[k]):6.3f}  mean {ms[k].mean():6.3f}  p99 {np.percentile(ms[k], 99):6.3f}")
    whole = ms["whole tick"]
    no_io = whole - sum(ms.get(k, 0.0) for k in IO_PARTS)
    for name, xs in (("controller", ms["controller"]), ("tick without MAVLink I/O and tlog", no_io),
                     ("whole loop tick", whole)):
        print(f"{name:34s} p50 {np.median(xs):.3f}  p99 {np.percentile(xs, 99):.3f}  max {xs.max():.3f} ms")
    print(f"the {a.slowest} slowest ticks, their largest parts [ms]:")
    for i in np.argsort(-whole)[:a.slowest]:
        top = sorted(((k, ms[k][i]) for k in ms if k != "whole tick"), key=lambda kv: -kv[1])[:5]
        print(f"  {whole[i]:6.2f}: " + ", ".join(f"{k} {v:.2f}" for k, v in top))


if __name__ == "__main__":
    main()
