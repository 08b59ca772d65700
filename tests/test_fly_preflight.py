"""`gcs fly`'s preflight end to end: a sim-bridge process whose PX4 parameters rule the flight out, and a
scripted ArduPilot Copter (tests/support/scripted_copter.py) whose defaults do.

The refusal reads parameters over real UDP and exits before arming, so it is
quick; flying with allowed parameters (and with --skip-preflight) is in
test_fly_realtime.py.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as m2  # noqa: E402

from support.fly_process import PX4_DEFAULTS, arena_config, sent_commands  # noqa: E402
from support.scripted_copter import ScriptedCopter  # noqa: E402

def test_gcs_fly_refuses_to_arm_a_vehicle_with_px4_default_parameters(tmp_path, sim_bridge):
    path, cfg = arena_config(tmp_path, **PX4_DEFAULTS)
    sim_bridge(path)
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), "--duration", "20"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]
    # the parameters beside the config's limits (the rate limits are no rule: they limit no offboard setpoint)
    assert "preflight (PX4): reading COM_OF_LOSS_T, COM_OBL_RC_ACT, COM_RC_IN_MODE, EKF2_EV_CTRL" in r.stdout
    table = {line.split()[0]: line for line in r.stdout.splitlines() if line.startswith("  ")}
    assert "MC_ROLLRATE_MAX" not in table and "MC_PITCHRATE_MAX" not in table
    assert "1 s" in table["COM_OF_LOSS_T"] and "0.1 .. 0.1 s" in table["COM_OF_LOSS_T"]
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
    """No vehicle: the HEARTBEAT wait runs out; with the autopilot given, every parameter of its table is
    reported missing; with auto, not even the autopilot is known. Nothing is guessed."""
    path, cfg = arena_config(tmp_path, preflight__link_wait_s=0.5)
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), "--autopilot", "px4"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3
    assert "no HEARTBEAT from system 1 within 0.5 s" in r.stdout
    assert r.stdout.count("(not reported)") == 4
    assert "did not report COM_OF_LOSS_T" in r.stderr and "and 3 more problems" in r.stderr
    r = subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path)],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and "(not reported)" not in r.stdout
    assert "no vehicle answered, so its autopilot (mavlink.autopilot: auto) and its parameters are unknown" in r.stderr


# --------------------------------------------------------------------------- ArduPilot Copter

COPTER_DEFAULTS = {"GUID_OPTIONS": (0, m2.MAV_PARAM_TYPE_INT32), "GUID_TIMEOUT": (3.0, m2.MAV_PARAM_TYPE_REAL32),
                   "FS_GCS_ENABLE": (5, m2.MAV_PARAM_TYPE_INT8), "FS_GCS_TIMEOUT": (5.0, m2.MAV_PARAM_TYPE_REAL32),
                   "SYSID_MYGCS": (255, m2.MAV_PARAM_TYPE_INT16),
                   "ATC_ANGLE_BOOST": (1, m2.MAV_PARAM_TYPE_INT8), "ATC_RATE_FF_ENAB": (1, m2.MAV_PARAM_TYPE_INT8),
                   "ATC_ACCEL_R_MAX": (110000.0, m2.MAV_PARAM_TYPE_REAL32),
                   "ATC_ACCEL_P_MAX": (110000.0, m2.MAV_PARAM_TYPE_REAL32)}
"""A Copter's values (the GCS failsafe already on Land) as PARAM_VALUE types them."""


class CopterThread:
    """The scripted copter, sending to gcs fly's udpin port from a thread."""

    def __init__(self, port: int) -> None:
        self.copter = ScriptedCopter(f"udpout:127.0.0.1:{port}")
        self.copter.params = dict(COPTER_DEFAULTS)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        next_beat = 0.0
        while not self._stop.is_set():
            if time.monotonic() >= next_beat:
                self.copter.heartbeat()
                next_beat = time.monotonic() + 0.2
            self.copter.pump()
            time.sleep(0.002)

    def __enter__(self) -> "CopterThread":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)
        self.copter.close()


def fly(path: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "gcs.cli.main", "fly", "--config", str(path), *args],
                          capture_output=True, text=True, timeout=90)


def test_gcs_fly_refuses_an_ardupilot_copter_with_its_defaults_and_says_how_to_set_it(tmp_path):
    path, cfg = arena_config(tmp_path)
    with CopterThread(int(cfg.mavlink.url.rsplit(":", 1)[1])) as c:
        r = fly(path)  # auto: the heartbeat says ArduPilot
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]
    assert "preflight (ArduPilot Copter): reading GUID_OPTIONS, GUID_TIMEOUT" in r.stdout
    table = {line.split()[0]: line for line in r.stdout.splitlines() if line.startswith("  ")}
    assert "0 (bit 3 clear)" in table["GUID_OPTIONS"] and "REFUSE" in table["GUID_OPTIONS"]
    assert "REFUSE" in table["ATC_ANGLE_BOOST"] and "OK" in table["FS_GCS_ENABLE"] and "OK" in table["SYSID_MYGCS"]
    err = [line for line in r.stderr.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("gcs fly: Refusing to arm: GUID_OPTIONS is 0: bit 3 (8) is clear")
    assert "set GUID_OPTIONS to 8" in err[0] and "--set-params writes the fixes above" in err[0]
    cmds = [m.command for m in c.copter.of_type("COMMAND_LONG")]
    assert m2.MAV_CMD_COMPONENT_ARM_DISARM not in cmds and m2.MAV_CMD_DO_SET_MODE not in cmds
    assert not c.copter.of_type("PARAM_SET")


def test_gcs_fly_set_params_writes_the_fixes_says_so_and_judges_again(tmp_path):
    path, cfg = arena_config(tmp_path)
    with CopterThread(int(cfg.mavlink.url.rsplit(":", 1)[1])) as c:
        r = fly(path, "--autopilot", "ardupilot", "--set-params")
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]  # GUID_TIMEOUT 3 s has no automatic fix
    assert "--set-params: GUID_OPTIONS 0 -> 8: confirmed by the vehicle" in r.stdout
    assert "--set-params: ATC_ANGLE_BOOST 1 -> 0: confirmed by the vehicle" in r.stdout
    assert {(m.param_id, m.param_value) for m in c.copter.of_type("PARAM_SET")} == {("GUID_OPTIONS", 8.0),
                                                                                    ("ATC_ANGLE_BOOST", 0.0)}
    assert c.copter.params["GUID_OPTIONS"][0] == 8 and c.copter.params["GUID_TIMEOUT"][0] == 3.0
    second = r.stdout.split("--set-params: ATC_ANGLE_BOOST")[1]  # the table read again
    assert "8 (bit 3 set)" in second and "GUID_TIMEOUT" in second
    assert "Refusing to arm: GUID_TIMEOUT is 3 s, longer than preflight.offboard_loss_max_s = 0.1 s" in r.stderr


def test_gcs_fly_refuses_a_vehicle_of_another_autopilot_than_configured(tmp_path):
    path, cfg = arena_config(tmp_path, preflight__link_wait_s=3.0)
    with CopterThread(int(cfg.mavlink.url.rsplit(":", 1)[1])) as c:
        r = fly(path, "--autopilot", "px4")
    assert r.returncode == 3, r.stdout[-2000:] + r.stderr[-2000:]
    assert "Refusing to arm: the vehicle (system 1) says it runs MAV_AUTOPILOT_ARDUPILOTMEGA (3), not PX4 " \
           "(mavlink.autopilot is px4)" in r.stderr
    assert not c.copter.of_type("PARAM_REQUEST_READ") and not c.copter.of_type("COMMAND_LONG")
