"""`gcs bench`: run the planner, estimator and interception-time-scan benchmarks (figures only, no pass/fail)."""

from __future__ import annotations

import runpy
import sys

from gcs.config import REPO_ROOT


def main(argv: list[str] | None = None) -> int:
    for name in ("planner.py", "estimation.py", "mission.py"):
        path = REPO_ROOT / "benchmarks" / name
        if not path.exists():
            print(f"gcs bench: {path} not found (benchmarks ship with the source tree)", file=sys.stderr)
            return 2
        sys.argv = [str(path), *(argv or [])]
        runpy.run_path(str(path), run_name="__main__")
    return 0
