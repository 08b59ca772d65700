"""The package list in pyproject.toml is explicit (configs/ and benchmarks/ ship inside gcs): every
sub-package of the source tree must be on it, or an installed gcs misses it."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.skipif(sys.version_info < (3, 11), reason="tomllib is 3.11+")
def test_every_source_package_is_in_the_pyproject_list():
    import tomllib
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]
    listed = set(cfg["packages"])
    found = {".".join(p.parent.relative_to(ROOT).parts) for top in ("gcs", "sim_bridge")
             for p in (ROOT / top).rglob("__init__.py")}
    assert found <= listed, f"add to [tool.setuptools] packages: {sorted(found - listed)}"
    for pkg, folder in cfg["package-dir"].items():
        assert pkg in listed and (ROOT / folder).is_dir()


def test_the_configs_the_package_reads_are_the_repositorys():
    from gcs.config import CONFIGS_DIR, DEFAULT_CONFIG_PATH
    assert DEFAULT_CONFIG_PATH.parent == CONFIGS_DIR and DEFAULT_CONFIG_PATH.is_file()
    assert {p.name for p in (ROOT / "configs").glob("*.yaml")} <= {p.name for p in CONFIGS_DIR.glob("*.yaml")}


def test_the_ardupilot_script_the_simulator_runs_is_the_repositorys():
    from sim_bridge.ardupilot_scripting import LINK_STOP_SCRIPT
    assert LINK_STOP_SCRIPT.is_file()
    assert LINK_STOP_SCRIPT.read_bytes() == (ROOT / "ardupilot" / "scripts" / LINK_STOP_SCRIPT.name).read_bytes()
