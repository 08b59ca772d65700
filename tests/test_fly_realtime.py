"""`gcs fly` (the real-vehicle command) against a sim-bridge process, configured only through YAML:
MAVLink URL, NatNet address and ports, as a user would point it at a real arena."""

import json
import subprocess
import sys

import pytest

from support.fly_process import PX4_DEFAULTS, arena_config, sent_commands

pytestmark = pytest.mark.realtime


def fly(path, log, *extra: str, duration_s: float = 9.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), "--duration",
                           str(duration_s), "--log", str(log), *extra], capture_output=True, text=True, timeout=90)


def test_gcs_fly_passes_the_preflight_takes_off_and_hovers_from_its_config(tmp_path, sim_bridge):
    path, cfg = arena_config(tmp_path)
    sim_bridge(path)
    log = tmp_path / "flight.jsonl"
    r = fly(path, log, duration_s=14.0)  # generous: a loaded 2-core machine ticks both slowly
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "gcs fly: preflight passed" in r.stdout and "0.1 .. 0.1 s (preflight.offboard_loss_*)" in r.stdout
    assert "vehicle mode: OFFBOARD" in r.stdout  # the vehicle's mode, by its autopilot's name
    modes = [json.loads(line)["mode"] for line in log.read_text().splitlines()]
    assert "takeoff" in modes and modes[-1] == "hover", sorted(set(modes))
    last = json.loads(log.read_text().splitlines()[-1])
    assert abs(last["p"][2] - cfg.arena.hover_point_m[2]) < 0.1
    assert list((tmp_path / "runs").glob("*.tlog"))
    assert "offboard" in r.stdout and "ticks" in r.stdout


def test_skip_preflight_flies_a_vehicle_the_preflight_refuses(tmp_path, sim_bridge):
    """--skip-preflight: the same refusing parameters are shown, then it arms and takes off anyway."""
    path, cfg = arena_config(tmp_path, **PX4_DEFAULTS)
    sim_bridge(path)
    log = tmp_path / "flight.jsonl"
    r = fly(path, log, "--skip-preflight", duration_s=10.0)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "--skip-preflight: flying although the preflight says: refusing to arm: COM_OF_LOSS_T" in r.stdout
    modes = {json.loads(line)["mode"] for line in log.read_text().splitlines()}
    assert "takeoff" in modes, sorted(modes)
    assert 400 in sent_commands(tmp_path / "runs")
