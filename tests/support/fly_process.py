"""`gcs fly` and sim-bridge as processes over real UDP: the YAML that points them at each other, the sim's start,
and the commands gcs sent as its .tlog tells them."""

from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import yaml

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402

from gcs.config import config_to_mapping, config_with  # noqa: E402
from gcs.io.transport import free_udp_port  # noqa: E402
from sim_bridge.config import default_sitl_config  # noqa: E402

#: PX4's own defaults for the parameters that matter (the sim's defaults are a vehicle set up for us).
PX4_DEFAULTS = dict(sim__autopilot__com_of_loss_t_s=1.0, sim__autopilot__com_obl_rc_act=0,
                    sim__autopilot__com_rc_in_mode=3, sim__autopilot__ekf2_ev_ctrl=0,
                    sim__autopilot__mc_rollrate_max_degps=220.0, sim__autopilot__mc_pitchrate_max_degps=220.0)


def arena_config(tmp_path: Path, **overrides) -> tuple[Path, object]:
    """A YAML file pointing gcs fly and sim-bridge at each other on free ports (as a user would write it)."""
    mav, mocap = free_udp_port(), free_udp_port()
    cfg = config_with(default_sitl_config(), sim__link__gcs_address=f"127.0.0.1:{mav}",
                      sim__mocap__command_port=mocap, natnet__command_port=mocap,
                      mavlink__url=f"udpin:127.0.0.1:{mav}", mavlink__tlog_dir=str(tmp_path / "runs"), **overrides)
    path = tmp_path / "arena.yaml"
    path.write_text(yaml.safe_dump(config_to_mapping(cfg)))
    return path, cfg


def start_sim(path: Path, duration_s: float = 30.0) -> subprocess.Popen:
    """sim-bridge as a process; returns once it says where it sends MAVLink."""
    sim = subprocess.Popen([sys.executable, "-m", "sim_bridge", "--config", str(path), "--duration", str(duration_s),
                            "--throws", "0"], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    deadline = time.monotonic() + 30.0
    assert sim.stdout is not None
    while time.monotonic() < deadline:
        line = sim.stdout.readline()
        if "MAVLink 2 from" in line:
            return sim
        if not line and sim.poll() is not None:
            break
    sim.kill()
    raise AssertionError("sim-bridge did not start")


def sent_commands(tlog_dir: Path) -> list[int]:
    """MAV_CMDs gcs sent, from its .tlog."""
    out = []
    for path in tlog_dir.glob("*.tlog"):
        conn = mavutil.mavlink_connection(str(path), dialect="common")
        try:
            while (m := conn.recv_match(type="COMMAND_LONG")) is not None:
                if m.get_srcSystem() == 255:
                    out.append(int(m.command))
        finally:
            conn.close()
    return out
