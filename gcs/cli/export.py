"""`gcs export FLIGHT.jsonl --mcap OUT`: a flight log as the MCAP recording ``--mcap`` would have made.

The flight log (``--log``, or ``gcs fly``'s default in ``mavlink.tlog_dir``) holds the records; the
config gives what they do not: the flight volume, the hover point, the ball radius and the rate
limit (the one the flight used: ``--config`` or ``--profile``; default configs/default.yaml).
A rotated log is exported whole by naming its files oldest first (``F.jsonl.2 F.jsonl.1 F.jsonl``).
A log from before the records carried the vehicle's attitude and the ball's covariance exports too,
with what :mod:`gcs.live.views` derives in their place (the tilt, the spread of a fit).
"""

from __future__ import annotations

import argparse
import itertools
import sys

from gcs.config import ConfigError, load_config
from gcs.live.errors import LiveSetupError
from gcs.live.options import add_scene_rate_argument


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs export", description=__doc__.splitlines()[0])
    p.add_argument("logs", nargs="+", metavar="FLIGHT.jsonl", help="flight log(s) of one flight, oldest first")
    p.add_argument("--mcap", required=True, metavar="OUT", help="the MCAP file to write (replaced if it exists)")
    p.add_argument("--config", help="the flight's YAML config (default: configs/default.yaml)")
    p.add_argument("--profile", help="the flight's named profile: configs/NAME.yaml (instead of --config)")
    add_scene_rate_argument(p)
    a = p.parse_args(argv)
    if a.profile and a.config:
        print("gcs export: --profile and --config are exclusive", file=sys.stderr)
        return 2
    try:
        from gcs.cli.sitl import profile_path
        cfg = load_config(str(profile_path(a.profile)) if a.profile else a.config)
    except ConfigError as exc:
        print(f"gcs export: {exc}", file=sys.stderr)
        return 2
    try:
        from gcs.live.replay import records_to_mcap
        from gcs.live.views import SceneSettings
    except ModuleNotFoundError as exc:
        if not (exc.name or "").startswith("foxglove"):
            raise
        print("gcs export: needs foxglove-sdk: pip install -e '.[live]'", file=sys.stderr)
        return 2
    from gcs.log import read_flight_log
    try:
        records = list(itertools.chain.from_iterable(read_flight_log(path) for path in a.logs))
    except (OSError, ValueError) as exc:
        print(f"gcs export: {exc}", file=sys.stderr)
        return 2
    if not records:
        print(f"gcs export: no records in {' '.join(a.logs)}", file=sys.stderr)
        return 2
    try:
        result = records_to_mcap(records, SceneSettings.from_config(cfg, a.scene_hz), a.mcap)
    except LiveSetupError as exc:
        print(f"gcs export: {exc}", file=sys.stderr)
        return 2
    if result.failure is not None:
        print(f"gcs export: {a.mcap}: {result.failure}: cut short after {result.records} of {len(records)} records",
              file=sys.stderr)
        return 1
    print(f"gcs export: {result.records} records to {a.mcap}")
    return 0
