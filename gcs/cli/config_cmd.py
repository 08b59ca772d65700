"""`gcs config`: validate a config file, print the default file or the field reference."""

from __future__ import annotations

import argparse
import sys

from gcs.config import ConfigError, config_reference, default_yaml
from sim_bridge.config import SitlConfig, load_sitl_config


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="gcs config", description=__doc__)
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--check", metavar="FILE", help="validate FILE and say what is wrong")
    g.add_argument("--defaults", action="store_true", help="print configs/default.yaml as generated")
    g.add_argument("--reference", action="store_true", help="print the field reference (Markdown)")
    a = p.parse_args(argv)
    if a.defaults:
        sys.stdout.write(default_yaml(SitlConfig))
        return 0
    if a.reference:
        print(config_reference(SitlConfig))
        return 0
    try:
        load_sitl_config(a.check)
    except ConfigError as exc:
        print(f"gcs config: {exc}", file=sys.stderr)
        return 2
    print(f"{a.check}: ok")
    return 0
