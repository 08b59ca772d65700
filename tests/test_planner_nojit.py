"""The same planner source with the compiler switched off (NUMBA_DISABLE_JIT=1) passes the tests.

The kernels are plain Python decorated for numba (gcs.planning._jit); with the standard switch
off they run interpreted. A subset of the planner tests -- the Ruckig differential test, the
closed forms, bad input, the regime and batch checks, the 3D plan properties, the search's pieces
and best effort -- runs here in a subprocess with the switch set, so both ways of running the
source are tested in every run.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent
SUBSET = ["test_axis_ruckig.py", "test_axis_closed_forms.py", "test_axis_bad_input.py", "test_spatial.py",
          "test_search.py", "test_axis_regimes.py::test_random_problems_cover_every_regime_and_agree",
          "test_axis_regimes.py::test_batches_of_any_size_are_the_scalar_answers"]


def test_interpreted_source_passes_the_planner_subset():
    env = dict(os.environ, NUMBA_DISABLE_JIT="1")
    probe = subprocess.run([sys.executable, "-c", "from gcs.jit import JIT_ENABLED; print(JIT_ENABLED)"],
                           env=env, capture_output=True, text=True, timeout=120)
    assert probe.stdout.strip() == "False", probe.stderr
    r = subprocess.run([sys.executable, "-m", "pytest", "-x", "-p", "no:cacheprovider", "-p", "no:xdist",
                        *(str(TESTS / s) for s in SUBSET)], env=env, capture_output=True, text=True, timeout=900,
                       cwd=TESTS.parent)
    assert r.returncode == 0, r.stdout[-4000:] + r.stderr[-2000:]
    assert " passed" in r.stdout and " failed" not in r.stdout
