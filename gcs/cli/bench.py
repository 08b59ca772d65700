"""`gcs bench`: run the planner, estimator and interception-time-scan benchmarks (figures only, no pass/fail).

    gcs bench                 planner, estimation and mission, with their defaults, one after the other
    gcs bench NAME [ARGS]     one benchmark with its own options (gcs bench NAME --help)

The benchmarks are the source tree's benchmarks/ (NAME is a file name there without .py); an installed
wheel ships them as gcs/benchmarks/ (pyproject.toml), so this works from any folder.
"""

from __future__ import annotations

import runpy
import sys
from pathlib import Path

from gcs.config import shipped_dir

DEFAULT = ("planner", "estimation", "mission")


def _run(path: Path, args: list[str]) -> int:
    sys.argv = [str(path), *args]
    try:
        runpy.run_path(str(path), run_name="__main__")
    except SystemExit as exc:  # a benchmark's sys.exit(main()) or argparse: not the end of the others
        if exc.code not in (None, 0):
            if not isinstance(exc.code, int):
                print(exc.code, file=sys.stderr)
                return 2
            return exc.code
    return 0


def main(argv: list[str] | None = None) -> int:
    argv = list(argv or [])
    folder = shipped_dir("benchmarks")
    known = sorted(p.stem for p in folder.glob("*.py")) if folder.is_dir() else []
    if not known:
        print(f"gcs bench: no benchmarks in {folder} (they ship in the source tree's benchmarks/ and, installed, "
              f"as gcs/benchmarks/: reinstall the package)", file=sys.stderr)
        return 2
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__.strip())
        print(f"\nbenchmarks ({folder}): {', '.join(known)}")
        return 0
    if argv and argv[0].removesuffix(".py") in known:
        return _run(folder / f"{argv[0].removesuffix('.py')}.py", argv[1:])
    if argv:
        print(f"gcs bench: {argv[0]!r} is not a benchmark (known: {', '.join(known)}); options go to one "
              f"benchmark, e.g. gcs bench planner --n 200", file=sys.stderr)
        return 2
    for name in DEFAULT:
        rc = _run(folder / f"{name}.py", [])
        if rc:
            return rc
    return 0
