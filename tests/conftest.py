"""Test session set-up: the planner is compiled once, before the xdist workers start.

numba caches the compiled kernels on disk next to the sources (gcs/planning/__pycache__), but on a
cold cache (a fresh checkout, as in CI) every worker that reaches a planner test would compile the
same kernels itself. Compiling them here, in the controlling process, lets the workers load them
from the cache instead (see the closing note of issue 10 for the figures).
"""

from __future__ import annotations

import sys


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput") or not config.getoption("numprocesses", None):
        return  # an xdist worker (the controller did it), or no workers: the tests compile what they use
    from gcs.planning import warm_up

    sys.stderr.write(f"conftest: {warm_up()}, before the workers start\n")
