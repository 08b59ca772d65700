"""The planner's source with numba switched off (NUMBA_DISABLE_JIT=1) passes a subset of the planner tests.

Every compiled kernel is plain Python decorated by ``gcs.jit.kernel``; with the standard switch set
the decorator returns the function unchanged and the same source runs interpreted. With the switch
set, this test checks that ``gcs.jit.JIT_ENABLED`` is False, then runs in a subprocess the Ruckig
differential test, the closed forms, bad input, the 3D plan properties, the compiled search's
pieces and best effort, two regime checks (random problems cover every regime, batches equal
the scalar answers) and the ball filter's kernels against their matrix forms: both ways of running
the source are tested in every run. The ball predictor's other kernels are not in the subset.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

TESTS = Path(__file__).parent
SUBSET = ["test_axis_ruckig.py", "test_axis_closed_forms.py", "test_axis_bad_input.py", "test_spatial.py",
          "test_search.py", "test_axis_regimes.py::test_random_problems_cover_every_regime_and_agree",
          "test_axis_regimes.py::test_batches_of_any_size_are_the_scalar_answers", "test_ball_kernels.py",
          "test_chain.py::test_the_junction_check_is_the_exact_maximum_of_the_sampled_violation",
          "test_chain.py::test_the_compiled_chain_is_the_chain_of_the_public_planners_leg_by_leg",
          "test_chain.py::test_the_volume_check_of_a_leg_is_its_exact_extent"]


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
