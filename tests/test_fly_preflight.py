"""`gcs fly`'s preflight end to end: a sim-bridge process whose PX4 parameters rule the flight out.

The refusal reads parameters over real UDP and exits before arming, so it is
quick; flying with allowed parameters (and with --skip-preflight) is in
test_fly_realtime.py.
"""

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


def test_gcs_fly_refuses_to_arm_a_vehicle_with_px4_default_parameters(tmp_path):
    path, cfg = arena_config(tmp_path, **PX4_DEFAULTS)
    sim = start_sim(path)
    try:
        r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), "--duration", "20"],
                           capture_output=True, text=True, timeout=60)
    finally:
        sim.terminate()
        sim.wait(10)
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]
    # the parameters beside the config's limits
    table = {line.split()[0]: line for line in r.stdout.splitlines() if line.startswith("  ")}
    assert "220 deg/s (3.84 rad/s)" in table["MC_ROLLRATE_MAX"] and ">= 8 rad/s" in table["MC_ROLLRATE_MAX"]
    assert "1 s" in table["COM_OF_LOSS_T"] and "0.1 .. 0.5 s" in table["COM_OF_LOSS_T"]
    assert "0 (Position mode)" in table["COM_OBL_RC_ACT"] and "WARN" in table["COM_OBL_RC_ACT"]
    assert "3 (RC or MAVLink, first)" in table["COM_RC_IN_MODE"]
    assert table["EKF2_EV_CTRL"].split()[1] == "0"
    # one sentence on stderr, and nothing armed: no arm or mode command in the tlog
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("gcs fly: Refusing to arm: COM_OF_LOSS_T is 1 s"), r.stderr
    assert "--skip-preflight" in err[0]
    cmds = sent_commands(tmp_path / "runs")
    assert 400 not in cmds and 176 not in cmds


def test_gcs_fly_reports_a_vehicle_that_does_not_answer(tmp_path):
    """No vehicle: the HEARTBEAT wait runs out, every parameter is reported missing, nothing is guessed."""
    path, cfg = arena_config(tmp_path, preflight__link_wait_s=0.5)
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3
    assert "no HEARTBEAT from system 1 within 0.5 s" in r.stdout
    assert r.stdout.count("(not reported)") == 6
    assert "did not report COM_OF_LOSS_T" in r.stderr and "and 5 more problems" in r.stderr
