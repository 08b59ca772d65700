"""Fixtures shared by several test files: things a test starts and that must end with it.

Plain helpers (rigs, peers, oracles, readers) are in ``tests/support/`` and imported as ``support.<module>``;
pytest puts this folder on ``sys.path`` (it has no ``__init__.py``, so the conftest's folder is prepended),
also under pytest-xdist's workers. The fixtures import them when first used, not here: a conftest is
imported before any test file, and pymavlink reads ``MAVLINK20`` when it is first imported, which several
test files set before they import it.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

import pytest

if TYPE_CHECKING:
    from support.lockstep_rig import Rig


@pytest.hookimpl(tryfirst=True)
def pytest_cmdline_main(config: pytest.Config) -> None:
    """Under ``-n N`` without ``--dist`` the tests marked ``xdist_group`` run in one worker, in file
    order (xdist's ``loadgroup``; the others are spread as by its default ``load``):
    test_fault_reactions.py flies one flight through all its faults. Set here (before xdist's own
    hook picks ``load``), not in addopts, so that ``-p no:xdist`` still runs."""
    if getattr(config.option, "numprocesses", None) and getattr(config.option, "dist", None) == "no":
        config.option.dist = "loadgroup"


@pytest.hookimpl(optionalhook=True)
def pytest_configure_node(node) -> None:
    """xdist, controller side: tell each worker that the run is ``loadgroup`` (a worker parses the
    command line afresh and would not know, so it would send no group names)."""
    node.workerinput["gcs_loadgroup"] = node.config.getvalue("dist") == "loadgroup"


def pytest_configure(config: pytest.Config) -> None:
    """xdist, worker side: send the group names when the controller schedules by group. The option is
    the one xdist's worker set-up derives from ``--dist`` (xdist 3.x); were it gone, the grouping would
    silently stop, so its absence is an error."""
    if getattr(config, "workerinput", {}).get("gcs_loadgroup"):
        if not hasattr(config.option, "loadgroup"):
            raise pytest.UsageError("this pytest-xdist has no worker option 'loadgroup': tests/conftest.py "
                                    "cannot group test_fault_reactions.py; run with --dist loadgroup")
        config.option.loadgroup = True


@pytest.fixture
def lockstep_rig() -> Iterator[Rig]:
    """The lockstep controller and simulator with no throws of the simulator's own, closed after the test."""
    from support.lockstep_rig import Rig

    r = Rig()
    yield r
    r.close()


@pytest.fixture
def sim_bridge() -> Iterator[Callable[..., subprocess.Popen]]:
    """Starts sim-bridge processes (``sim_bridge(config_path, duration_s=30.0)``, returning once the sim says where
    it sends MAVLink) and ends each after the test, so none outlives a failed assertion."""
    from support.fly_process import start_sim

    started: list[subprocess.Popen] = []

    def start(path: Path, duration_s: float = 30.0) -> subprocess.Popen:
        sim = start_sim(path, duration_s)
        started.append(sim)
        return sim

    yield start
    for sim in started:
        sim.terminate()
        sim.wait(10)
