"""`gcs config`: validate a config file or fault profile, print the default file, the field reference or the table of failsafes."""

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
    g.add_argument("--faults", action="store_true",
                   help="print the table of failsafes and the fault profile reference (Markdown)")
    g.add_argument("--check-faults", metavar="PROFILE", help="validate a fault profile (configs/faults_*.yaml)")
    a = p.parse_args(argv)
    if a.defaults:
        sys.stdout.write(default_yaml(SitlConfig))
        return 0
    if a.reference:
        print(config_reference(SitlConfig))
        return 0
    if a.faults:
        from sim_bridge.faults import FaultProfile, failsafe_table
        print(failsafe_table())
        print()
        print(config_reference(FaultProfile))
        return 0
    path = a.check or a.check_faults
    try:
        if a.check_faults:
            from sim_bridge.faults import load_fault_profile, resolve_profile
            path = resolve_profile(path)  # a shipped profile by name, from any folder
            load_fault_profile(path)
        else:
            load_sitl_config(path)
    except ConfigError as exc:
        print(f"gcs config: {exc}", file=sys.stderr)
        return 2
    print(f"{path}: ok")
    return 0
