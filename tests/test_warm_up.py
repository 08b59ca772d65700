"""The warm-up compiles every kernel the flight calls, with the argument types it calls them with.

A kernel called with a type the warm-up did not make (a read-only array, another layout) compiles, or
loads from numba's cache, inside the tick that called it: about 10 ms once, in flight. A chained
interception did so with the vehicle estimate's read-only position until chain._vec3 copied it.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from gcs.jit import JIT_ENABLED

pytestmark = pytest.mark.skipif(not JIT_ENABLED, reason="nothing is compiled with the JIT off")

_FLY = """
import json, sys, tempfile
from gcs.cli.sitl import profile_path
from gcs.config import config_with
from gcs.harness.lockstep import run_lockstep
from gcs.planning import warm_up
from gcs.planning.warm import compiled_since_warm_up
from sim_bridge.config import load_sitl_config
warm_up(progress=None)
out = {}
for profile, throws in (("bursts", 2), ("arena_markers_hard", 2)):
    with tempfile.TemporaryDirectory() as tlogs:
        cfg = config_with(load_sitl_config(profile_path(profile)), mavlink__tlog_dir=tlogs)
        s = run_lockstep(cfg, throws, 3, 60.0, None, True)
    out[profile] = dict(attempted=s["attempted"], late=compiled_since_warm_up())
print(json.dumps(out))
"""


def test_flights_compile_nothing_after_the_warm_up():
    """A fresh process: the warm-up, then a burst (a chain planned and flown) and marker-ball throws;
    no entry kernel gains a signature after the warm-up."""
    done = subprocess.run([sys.executable, "-c", _FLY], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    assert out["bursts"]["attempted"] >= 1 and out["arena_markers_hard"]["attempted"] >= 1, out
    assert out["bursts"]["late"] == [] and out["arena_markers_hard"]["late"] == [], out


def test_a_kernel_compiled_after_the_warm_up_is_reported(capsys):
    """The check itself: a call with a read-only array after the warm-up is a new signature, named once."""
    from gcs.planning import batch
    from gcs.planning.warm import compiled_since_warm_up, warm_up, warn_compiled_in_flight

    warm_up(progress=None)
    ro = np.zeros(3)
    ro.flags.writeable = False
    rest = (np.zeros(3), np.zeros(3), np.full(3, 0.5), np.full(3, -4.0), np.full(3, 6.0), np.full(3, 50.0))
    signatures = len(batch.reach_batch.signatures)
    batch.reach_batch(ro, *rest)
    if len(batch.reach_batch.signatures) == signatures:
        pytest.skip("this process had compiled the read-only signature before the warm-up")
    assert compiled_since_warm_up() == ["gcs.planning.batch.reach_batch"]
    assert warn_compiled_in_flight("test")
    assert "gcs.planning.batch.reach_batch" in capsys.readouterr().err
    assert not warn_compiled_in_flight("test")  # said once: the next task of a campaign worker is quiet
    assert capsys.readouterr().err == ""
    warm_up(progress=None)
    assert compiled_since_warm_up() == []
