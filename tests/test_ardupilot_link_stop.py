"""The on-vehicle link stop (ardupilot/scripts/gcs_link_stop.lua), the shipped script itself running in Lua 5.3.

The simulated Copter (sim.ardupilot.scr_enable 1) runs the script through lupa with the bindings it uses
(sim_bridge/ardupilot_scripting.py); a pymavlink ground station on loopback streams setpoints and stops.
What is asserted is the simulator's true vehicle state and what goes over the wire.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from gcs.harness.loopback import LoopbackRig as Rig, merge  # noqa: E402  (sets MAVLINK20 before pymavlink)
from gcs.mission.preflight import ARDUPILOT_RULES, Level, check_parameters
from pymavlink.dialects.v20 import common as mav2
from sim_bridge.ardupilot import CopterMode
from sim_bridge.ardupilot_scripting import LINK_STOP_SCRIPT, LuaScript, ScriptError
from sim_bridge.config import sitl_config_from_mapping

ACCEPTED, ARM, SET_MODE, GUIDED_NOGPS = 0, 400, 176, 20
REAL32, INT8 = mav2.MAV_PARAM_TYPE_REAL32, mav2.MAV_PARAM_TYPE_INT8
FAST = {"sim": {"autopilot": {"kind": "ardupilot"}, "vehicle": {"physics_rate_hz": 250.0},
                "mocap": {"rate_hz": 20.0}}}
STOP_ON = {"scr_enable": 1, "guid_timeout_s": 0.1, "guid_options": 8}


def rig(ardupilot: dict) -> Rig:
    return Rig(merge(FAST, {"sim": {"ardupilot": ardupilot}}))


def command(r: Rig, cmd: int, *params: float):
    return r.command(cmd, *params, wait_s=0.02, keep_streaming=False)


def take_off_and_move(r: Rig, height_m: float = 1.5) -> float:
    """GUIDED_NOGPS, armed, up to height_m on the climb-rate reading (GUID_OPTIONS 0) and held there, then
    (GUID_OPTIONS back to the rig's) rolled to fly sideways: the horizontal speed [m/s]."""
    options = int(r.world.autopilot.parameters.get("GUID_OPTIONS"))
    r.param_set("GUID_OPTIONS", 0.0, mav2.MAV_PARAM_TYPE_INT32)
    assert command(r, SET_MODE, 1, GUIDED_NOGPS).result == ACCEPTED
    assert command(r, ARM, 1).result == ACCEPTED
    for _ in range(400):
        r.stream(0.1, thrust=0.6)  # a 0.5 m/s climb demand
        if r.world.vehicle.position_m[2] > height_m - 0.3:
            break
    r.stream(3.0, thrust=0.5)  # hold
    r.param_set("GUID_OPTIONS", float(options), mav2.MAV_PARAM_TYPE_INT32)
    hover = r.world.params.hover_throttle
    r.stream(0.3, rates_frd=(1.0, 0.0, 0.0), thrust=hover)
    r.stream(1.0, thrust=hover / math.cos(0.3))
    v = r.world.vehicle.velocity_mps
    return math.hypot(v[0], v[1])


def horizontal(v) -> np.ndarray:
    return np.asarray(v[:2], dtype=float)


def fly_then_lose_the_link(ardupilot: dict, quiet_s: float) -> tuple[Rig, float, np.ndarray]:
    """Flying sideways, then no setpoint (and no heartbeat) for quiet_s: the rig, the speed at the loss, where."""
    r = rig(ardupilot)
    speed = take_off_and_move(r)
    start = horizontal(r.world.vehicle.position_m)
    r.step(quiet_s)
    return r, speed, start


def test_the_script_loads_in_lua_5_3_and_adds_its_parameters():
    r = rig(STOP_ON)
    try:
        r.step(0.1)
        assert "GLS: gcs_link_stop running" in r.texts()
        got = {name: r.param_read(name) for name in ("SCR_ENABLE", "GLS_ENABLE", "GLS_TIMEOUT", "GLS_ANGLE",
                                                      "GLS_GAIN", "GLS_LAND")}
        assert got["SCR_ENABLE"].param_value == 1.0 and got["SCR_ENABLE"].param_type == INT8
        assert {n: round(m.param_value, 3) for n, m in got.items() if n != "SCR_ENABLE"} == {
            "GLS_ENABLE": 1.0, "GLS_TIMEOUT": 0.1, "GLS_ANGLE": 45.0, "GLS_GAIN": 2.5, "GLS_LAND": 3.0}
        assert all(m.param_type == REAL32 for n, m in got.items() if n != "SCR_ENABLE")
        assert got["GLS_LAND"].param_count == r.world.autopilot.parameters.count
    finally:
        r.close()


def test_without_scr_enable_no_script_runs_and_no_gls_parameter_exists():
    r = rig({"guid_timeout_s": 0.1})
    try:
        r.step(0.1)
        assert r.world.autopilot.scripting is None and r.param_read("GLS_TIMEOUT") is None
        assert r.param_read("SCR_ENABLE").param_value == 0.0
    finally:
        r.close()


def test_setpoints_stopping_mid_flight_stop_the_vehicle_on_the_vehicle():
    on, speed, start = fly_then_lose_the_link(STOP_ON, 3.0)
    off, speed_off, start_off = fly_then_lose_the_link({**STOP_ON, "scr_enable": 0}, 3.0)
    try:
        assert speed > 1.5 and speed_off == pytest.approx(speed, rel=0.05)
        travelled = float(np.linalg.norm(horizontal(on.world.vehicle.position_m) - start))
        drifted = float(np.linalg.norm(horizontal(off.world.vehicle.position_m) - start_off))
        # stopped: within the reaction (GLS_TIMEOUT plus one 20 ms run), the attitude's turn from the roll
        # into the 30 deg lean against the motion (0.5 s here) and a stop at that lean's deceleration;
        # without the script GUID_TIMEOUT only levels it
        a_max = on.world.params.g_mps2 * math.tan(math.radians(30.0))
        assert travelled < speed * (0.1 + 0.04 + 0.5) + speed ** 2 / (2.0 * a_max)
        assert float(np.linalg.norm(horizontal(on.world.vehicle.velocity_mps))) < 0.15
        assert drifted > 2.5 * travelled and float(np.linalg.norm(horizontal(off.world.vehicle.velocity_mps))) > \
            0.6 * speed_off
        ap = on.world.autopilot
        assert ap.mode is CopterMode.GUIDED_NOGPS and ap.armed and ap.guided.R_target is not None
        assert abs(on.world.vehicle.position_m[2] - 1.5) < 0.5  # the stop holds altitude (climb rate 0)
        said = [t for t in on.texts() if t.startswith("GLS:")]
        assert said[1].startswith("GLS: no setpoint for 0.1") and said[1].endswith("s, stopping")
    finally:
        on.close()
        off.close()


def test_our_next_setpoint_takes_over_from_the_stop():
    r, _, _ = fly_then_lose_the_link(STOP_ON, 1.0)
    try:
        assert r.world.autopilot.guided.R_target is not None  # the script's level-and-stop target
        t0 = r.world.t_s
        r.stream(0.2, rates_frd=(0.0, 0.5, 0.0))
        ap = r.world.autopilot
        assert ap.guided.R_target is None and ap.guided.rates_flu_radps[1] == pytest.approx(-0.5)  # ours again
        assert "GLS: setpoints back, stop ended" in r.texts(t0)
    finally:
        r.close()


def test_setpoints_gone_for_gls_land_land_the_vehicle():
    r, _, _ = fly_then_lose_the_link(STOP_ON, 2.9)
    try:
        assert r.world.autopilot.mode is CopterMode.GUIDED_NOGPS
        t0 = r.world.t_s
        r.step(0.3)
        assert r.world.autopilot.mode is CopterMode.LAND and "GLS: setpoints still gone, LAND" in r.texts(t0)
    finally:
        r.close()


def test_without_a_velocity_estimate_the_script_only_levels_and_then_lands():
    r = rig(STOP_ON)
    try:
        speed = take_off_and_move(r)
        r.world.autopilot.position_estimate = False  # ahrs:get_velocity_NED() is nil
        r.step(1.0)
        assert math.acos(r.world.vehicle.R_arena_flu[2, 2]) < 0.05
        assert float(np.linalg.norm(horizontal(r.world.vehicle.velocity_mps))) > 0.6 * speed  # drifting on
        r.step(2.5)
        assert r.world.autopilot.mode is CopterMode.LAND
    finally:
        r.close()


def test_gls_enable_0_watches_but_never_acts():
    r = rig(STOP_ON)
    try:
        r.param_set("GLS_ENABLE", 0.0, REAL32)
        speed = take_off_and_move(r)
        r.step(1.0)
        assert float(np.linalg.norm(horizontal(r.world.vehicle.velocity_mps))) > 0.6 * speed
        assert r.world.autopilot.guided.R_target is not None and not any("stopping" in t for t in r.texts())
    finally:
        r.close()


def test_nothing_happens_on_the_ground_or_before_the_first_setpoint():
    r = rig(STOP_ON)
    try:
        assert command(r, SET_MODE, 1, GUIDED_NOGPS).result == ACCEPTED
        assert command(r, ARM, 1).result == ACCEPTED
        r.step(2.0)  # armed, no setpoint yet
        r.stream(0.5, thrust=0.0)  # setpoints on the ground, then none
        r.step(2.0)
        assert r.world.autopilot.mode is CopterMode.GUIDED_NOGPS
        assert not any(t.startswith("GLS: no setpoint") for t in r.texts())
    finally:
        r.close()


def test_a_full_script_queue_drops_setpoints_and_the_newest_arrival_counts():
    r = rig(STOP_ON)
    try:
        script = r.world.autopilot.scripting
        for k in range(15):  # more than the script's queue (10) between two of its runs
            script.on_message(82, b"", 1.0 + 0.001 * k)
        assert script.rx_dropped == 5
    finally:
        r.close()


def test_a_script_error_stops_the_flight_with_the_scripts_words():
    cfg = sitl_config_from_mapping(merge(FAST, {"sim": {"ardupilot": STOP_ON}}))
    from sim_bridge.ardupilot import ArduCopter
    from sim_bridge.quad import QuadParams
    copter = ArduCopter.from_config(QuadParams(), cfg.sim.ardupilot, 1)
    with pytest.raises(ScriptError, match="no_such_binding"):
        LuaScript(copter, "no_such_binding:call()", "broken.lua", np.eye(3))
    script = LuaScript.load(copter, LINK_STOP_SCRIPT, np.eye(3))
    assert script.running and copter.parameters.get("GLS_TIMEOUT") == pytest.approx(0.1)


# ---------------------------------------------------------------------- the preflight's rows

AP_GOOD = {"GUID_OPTIONS": 8, "GUID_TIMEOUT": 0.1, "FS_GCS_ENABLE": 5, "FS_GCS_TIMEOUT": 1.5, "SYSID_MYGCS": 255,
           "ATC_ANGLE_BOOST": 0, "ATC_RATE_FF_ENAB": 1, "ATC_ACCEL_R_MAX": 0.0, "ATC_ACCEL_P_MAX": 0.0}
GLS_GOOD = {"SCR_ENABLE": 1, "GLS_ENABLE": 1.0, "GLS_TIMEOUT": 0.1, "WPNAV_ACCEL_Z": 500.0}
CFG = sitl_config_from_mapping({"mavlink": {"heartbeat_period_s": 0.25}})


def verdicts(params: dict) -> dict:
    return {v.name: v for v in check_parameters(params, CFG, ARDUPILOT_RULES)}


def test_preflight_passes_the_link_stop_as_installed():
    got = verdicts({**AP_GOOD, **GLS_GOOD})
    assert all(got[n].level is Level.OK for n in GLS_GOOD)


def test_preflight_says_what_is_missing_for_the_link_stop_and_flies_without_it():
    fresh = verdicts({**AP_GOOD, "WPNAV_ACCEL_Z": 500.0})  # firmware without scripting: nothing reported
    assert {n: fresh[n].level for n in ("SCR_ENABLE", "GLS_ENABLE", "GLS_TIMEOUT")} == dict.fromkeys(
        ("SCR_ENABLE", "GLS_ENABLE", "GLS_TIMEOUT"), Level.WARN)
    assert "firmware without Lua scripting" in fresh["SCR_ENABLE"].reason
    off = verdicts({**AP_GOOD, "SCR_ENABLE": 0})
    assert off["SCR_ENABLE"].level is Level.WARN and "set SCR_ENABLE 1 and reboot" in off["SCR_ENABLE"].reason
    assert "the script is not running" in off["GLS_ENABLE"].reason
    not_loaded = verdicts({**AP_GOOD, "SCR_ENABLE": 1})
    assert "did not add its parameters" in not_loaded["GLS_ENABLE"].reason
    assert "APM/scripts/" in not_loaded["GLS_TIMEOUT"].reason
    assert all(v.level is not Level.REFUSE for v in not_loaded.values())


@pytest.mark.parametrize("timeout_s, level, words", [(0.05, Level.WARN, "stall"), (0.1, Level.OK, "on the vehicle"),
                                                      (0.5, Level.WARN, "set GLS_TIMEOUT to 0.1 s")])
def test_preflight_judges_gls_timeout_against_the_offboard_loss_window(timeout_s, level, words):
    v = verdicts({**AP_GOOD, **GLS_GOOD, "GLS_TIMEOUT": timeout_s})["GLS_TIMEOUT"]
    assert v.level is level and words in v.reason


def test_preflight_warns_when_gls_enable_is_0():
    v = verdicts({**AP_GOOD, **GLS_GOOD, "GLS_ENABLE": 0.0})["GLS_ENABLE"]
    assert v.level is Level.WARN and "never acts" in v.reason


# ---------------------------------------------------------------------- in the fault campaign


def test_an_uplink_loss_mid_interception_is_stopped_by_the_script_and_judged_met():
    from pathlib import Path

    from gcs.config import config_with
    from gcs.harness.faults import Campaign
    from sim_bridge import faults as F
    from sim_bridge.config import load_sitl_config
    cfg = config_with(load_sitl_config(Path(__file__).resolve().parents[1] / "configs" / "fault_campaign_flight.yaml"),
                      sim__vehicle__physics_rate_hz=500.0, sim__autopilot__kind="ardupilot",
                      mavlink__autopilot="ardupilot", sim__ardupilot__scr_enable=1)
    profile = F.FaultProfile(faults=(F.FaultEntry(fault="mavlink_loss_1s"),), observe_s=4.0)
    c = Campaign(cfg, profile, "ardupilot", throws=10 ** 6, seed=3)
    try:
        inj = c.inject("mavlink_loss_1s", "up", "intercept")
        said = [text for _, _, text in c.world.link.texts_sent]
        assert not c.crashes, c.crashes
        assert inj.met and "setpoints flown again" in inj.seen and not inj.departed, inj.seen
        assert any(t.startswith("GLS: no setpoint for 0.1") for t in said)
        assert "GLS: setpoints back, stop ended" in said
        assert "link-stop script" in c.summary()["faults"]["mavlink_loss_1s/up"]["stated_reaction"]
    finally:
        c.close()


@pytest.mark.parametrize("accel_cmps2, level, words", [(100.0, Level.WARN, "rises 2.0 m more"),
                                                        (500.0, Level.OK, "within 0.4 m"),
                                                        (0.0, Level.REFUSE, "not an acceleration")])
def test_preflight_judges_how_fast_a_climb_is_stopped_after_an_uplink_loss(accel_cmps2, level, words):
    v = verdicts({**AP_GOOD, **GLS_GOOD, "WPNAV_ACCEL_Z": accel_cmps2})["WPNAV_ACCEL_Z"]
    assert v.level is level and words in v.reason
