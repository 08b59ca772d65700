"""Throws during take-off and settling: the same throws, thrown at different times after take-off.

Each flight is one lockstep ``gcs sitl`` run of one throw (its seed draws the throw), thrown
``sim.thrower.first_throw_after_takeoff_s`` after the vehicle rose above 0.2 m (the take-off to
the hover point takes about 1.5 s; the ball is held ``hold_s`` before release). The same seeds
are flown at every delay, and also with the first throw waiting for the hover (delay "hover").
Prints, per profile and delay, the hits, the throws the simulator's truth says were feasible
0.1 s after release, the hits among those, and how the controller decided (accepted at the first
look, accepted after judging again, refused, passed by). Figures, no verdict.

    python benchmarks/takeoff_throws.py --profiles arena_markers_hard,sim_hard --flights 20
"""

from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
import time
from pathlib import Path

from gcs.cli.sitl import profile_path
from gcs.harness.lockstep import run_lockstep
from gcs.config import config_with, config_with_settings
from gcs.planning import warm_up
from sim_bridge.config import load_sitl_config


def fly(profile: str, delay: float | None, seed: int, settings: tuple[str, ...] = ()) -> dict:
    """One one-throw flight; the throw's summary entry (or {} when the throw never came)."""
    cfg = config_with_settings(load_sitl_config(profile_path(profile)), settings)
    with tempfile.TemporaryDirectory(prefix="takeoff-throws-") as tlogs:  # one tlog a flight: not kept
        cfg = config_with(cfg, sim__thrower__first_throw_after_takeoff_s=-1.0 if delay is None else delay,
                          mavlink__tlog_dir=tlogs)
        s = run_lockstep(cfg, 1, seed, 40.0, None, True)
    return s["results"][0] if s["results"] else {}


def decision(r: dict) -> str:
    recs = r.get("records") or []
    if not recs:
        return "not judged"
    rec = recs[0]
    if rec["decision"] == "accepted":
        return "accepted at the first look" if rec["judgements"] <= 1 else "accepted after judging again"
    return rec["decision"]


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--profiles", default="arena_markers_hard,sim_hard")
    p.add_argument("--delays", default="0.0,0.5,1.0,hover",
                   help="seconds after take-off, comma-separated; 'hover': wait for the hover (default)")
    p.add_argument("--flights", type=int, default=20, help="flights (seeds) per profile and delay")
    p.add_argument("--seed", type=int, default=1, help="first seed")
    p.add_argument("--json", help="write every flight's entry here")
    p.add_argument("--set", dest="settings", action="append", default=[], metavar="SECTION.FIELD=VALUE",
                   help="override a config field of every flight (repeatable), e.g. --set mission.scan_steps_per_tick=2")
    a = p.parse_args(argv)
    delays = [None if d.strip() == "hover" else float(d) for d in a.delays.split(",")]
    print(warm_up(), flush=True)
    out = {}
    for profile in [x.strip() for x in a.profiles.split(",") if x.strip()]:
        for d in delays:
            label = "hover" if d is None else f"{d:.2f} s"
            t0 = time.monotonic()
            rows = [fly(profile, d, a.seed + k, tuple(a.settings)) for k in range(a.flights)]
            hits = sum(bool(r.get("hit")) for r in rows)
            feas = [r for r in rows if r.get("truth_feasible")]
            dec = collections.Counter(decision(r) for r in rows)
            print(f"{profile:20s} first throw {label:>7s} after take-off: {hits:2d}/{len(rows)} hits; truth-feasible "
                  f"{len(feas)}, hits among them {sum(bool(r.get('hit')) for r in feas)}; "
                  + ", ".join(f"{k} {v}" for k, v in sorted(dec.items()))
                  + f"  [{time.monotonic() - t0:.0f} s]", flush=True)
            out[f"{profile}/{label}"] = rows
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
