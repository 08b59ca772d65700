"""`gcs fly` (the real-vehicle command) against a sim-bridge process, configured only through YAML:
MAVLink URL, NatNet address and ports, as a user would point it at a real arena."""

import json
import subprocess
import sys
import time

import pytest
import yaml

from gcs.io.transport import free_udp_port
from gcs.config import config_to_mapping, config_with
from sim_bridge.config import default_sitl_config

pytestmark = pytest.mark.realtime


def test_gcs_fly_takes_off_and_hovers_from_its_config(tmp_path):
    mav, mocap = free_udp_port(), free_udp_port()
    cfg = config_with(default_sitl_config(), sim__link__gcs_address=f"127.0.0.1:{mav}", sim__mocap__command_port=mocap,
                natnet__command_port=mocap, mavlink__url=f"udpin:127.0.0.1:{mav}",
                mavlink__tlog_dir=str(tmp_path / "runs"))
    path = tmp_path / "arena.yaml"
    path.write_text(yaml.safe_dump(config_to_mapping(cfg)))
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--config", str(path), "--duration", "30",
                            "--throws", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        time.sleep(1.0)
        log = tmp_path / "flight.jsonl"
        r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), "--duration", "9",
                            "--log", str(log)], capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
        modes = [json.loads(line)["mode"] for line in log.read_text().splitlines()]
        assert "takeoff" in modes and modes[-1] == "hover", sorted(set(modes))
        last = json.loads(log.read_text().splitlines()[-1])
        assert abs(last["p"][2] - cfg.arena.hover_point_m[2]) < 0.1
        assert list((tmp_path / "runs").glob("*.tlog"))
        assert "offboard" in r.stdout and "ticks" in r.stdout
    finally:
        sim.terminate()
        sim.wait(10)
