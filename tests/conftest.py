"""Test session set-up: the planner is compiled once, before the xdist workers start.

numba caches the compiled kernels on disk next to the sources (gcs/planning/__pycache__), but on a
cold cache (a fresh checkout, as in CI) each xdist worker compiles the kernels its tests reach,
and so does every `gcs sitl` subprocess a test starts. Compiling them all here, in the
controlling process, before the workers start, lets everything else load them from the cache
(about 1.5 s of CPU instead of about a minute per process that would compile them).
"""

from __future__ import annotations

import sys


def pytest_configure(config) -> None:
    if hasattr(config, "workerinput") or not config.getoption("numprocesses", None):
        return  # an xdist worker (the controller did it), or no workers: the tests compile what they use
    from gcs.planning import warm_up

    sys.stderr.write(f"conftest: {warm_up()}, before the workers start\n")
