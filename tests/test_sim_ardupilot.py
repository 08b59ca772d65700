"""The simulated ArduPilot Copter (sim.autopilot.kind: ardupilot) against independent peers, over real UDP.

pymavlink's own ArduCopter mode table and decoders, a scripted pymavlink
ground station on loopback (the simulator on its virtual clock) and MAVProxy,
the ArduPilot ground station, as a client that switches to GUIDED_NOGPS and
arms. What is asserted is what goes over the wire and the simulator's true
vehicle state, for ArduPilot's rules as its source has them (see
sim_bridge/ardupilot.py and sim_bridge/ardupilot_link.py).
"""

from __future__ import annotations

import math
import shutil
import socket
import subprocess
import sys
import threading
import time

import pytest

from gcs.harness.loopback import LoopbackRig as Rig, merge  # noqa: E402  (sets MAVLINK20 before pymavlink)
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mav2

from gcs.io.transport import free_udp_port
from sim_bridge.ardupilot import CopterMode
from sim_bridge.config import sitl_config_from_mapping
from sim_bridge.world import World

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
ARM, SET_MODE, NAV_LAND, RUN_PREARM, SET_INTERVAL, REQUEST_MESSAGE = 400, 176, 21, 401, 511, 512
GUIDED, LAND, GUIDED_NOGPS, STABILIZE, BRAKE = 4, 9, 20, 0, 17
INT8, INT16, INT32, REAL32 = (mav2.MAV_PARAM_TYPE_INT8, mav2.MAV_PARAM_TYPE_INT16, mav2.MAV_PARAM_TYPE_INT32,
                              mav2.MAV_PARAM_TYPE_REAL32)
NAN = float("nan")
RATES_ONLY = 128  # SET_ATTITUDE_TARGET type_mask: attitude ignored

#: ArduPilot, 250 Hz physics and few mocap frames (nothing here reads them): simulated seconds are cheap.
FAST = {"sim": {"autopilot": {"kind": "ardupilot"}, "vehicle": {"physics_rate_hz": 250.0},
                "mocap": {"rate_hz": 20.0}}}


def ardupilot_rig(ardupilot: dict | None = None, **sim) -> Rig:
    return Rig(merge(FAST, {"sim": {"ardupilot": ardupilot or {}, **sim}}))


@pytest.fixture
def rig():
    r = ardupilot_rig()
    yield r
    r.close()


def command(r: Rig, cmd: int, *params: float, wait_s: float = 0.02):
    """COMMAND_LONG without a setpoint after it; the COMMAND_ACK (None if none came)."""
    return r.command(cmd, *params, wait_s=wait_s, keep_streaming=False)


def texts_since(r: Rig, t0: float) -> list[str]:
    return r.texts(t0)


def said_by(r: Rig, action) -> list[str]:
    """The STATUSTEXTs that arrived while action(r) ran."""
    n = len(r.msgs)
    action(r)
    return [m.text for _, m in r.msgs[n:] if m.get_type() == "STATUSTEXT"]


def hover_throttle(r: Rig) -> float:
    return r.world.params.hover_throttle


def take_off(r: Rig, height_m: float = 1.5) -> None:
    """GUIDED_NOGPS, armed, up to height_m with the climb-rate reading (GUID_OPTIONS 0), held there; then the
    options are put back as the rig's config had them."""
    options = int(r.world.autopilot.parameters.get("GUID_OPTIONS"))
    r.param_set("GUID_OPTIONS", 0.0, INT32)
    assert command(r, SET_MODE, 1, GUIDED_NOGPS).result == ACCEPTED
    assert command(r, ARM, 1).result == ACCEPTED
    for _ in range(400):
        r.stream(0.1, thrust=0.6)  # a 0.5 m/s climb demand
        if r.world.vehicle.position_m[2] > height_m - 0.3:
            break
    r.stream(4.0, thrust=0.5)  # hold
    assert abs(r.world.vehicle.position_m[2] - height_m) < 0.5 and abs(r.world.vehicle.velocity_mps[2]) < 0.05
    r.param_set("GUID_OPTIONS", float(options), INT32)


# ---------------------------------------------------------------------- modes, heartbeat


def test_every_copter_mode_is_named_as_pymavlinks_arducopter_map_names_it():
    acm = mavutil.mode_mapping_acm
    assert {int(m): m.name for m in CopterMode}.items() <= acm.items()
    # pymavlink keeps three numbers ArduCopter/mode.h does not have (8, 10: removed long ago; 29): the vehicle
    # says "No such mode" for them.
    extra = set(acm) - {int(m) for m in CopterMode}
    assert extra and all(n in (8, 10) or n > max(CopterMode) for n in extra)


def test_heartbeat_identifies_an_ardupilot_quadrotor_and_mode_changes_are_acked(rig):
    rig.step(1.1)
    hb = rig.last("HEARTBEAT")
    assert hb.type == mav2.MAV_TYPE_QUADROTOR and hb.autopilot == mav2.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert hb.custom_mode == STABILIZE and mavutil.mode_string_v10(hb) == "STABILIZE"
    assert hb.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.system_status == mav2.MAV_STATE_STANDBY
    # DO_SET_MODE: param1 the base mode, param2 the custom mode; a HEARTBEAT with the new mode at once.
    t0 = rig.world.t_s
    ack = command(rig, SET_MODE, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, GUIDED_NOGPS)
    assert ack.command == SET_MODE and ack.result == ACCEPTED and ack.target_system == 255
    hbs = rig.of_type("HEARTBEAT", t0)
    assert hbs and mavutil.mode_string_v10(hbs[0]) == "GUIDED_NOGPS"
    # The SET_MODE message is acked as command 11, its message id.
    rig.gcs.mav.set_mode_send(rig.sysid, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, LAND)
    rig.step(0.02)
    acks = [m for m in rig.of_type("COMMAND_ACK", t0) if m.command == 11]
    assert acks and acks[-1].result == ACCEPTED and rig.world.autopilot.mode is CopterMode.LAND
    # Unknown numbers, modes not simulated, no custom-mode flag: refused, said.
    t1 = rig.world.t_s
    assert command(rig, SET_MODE, 1, 8).result == FAILED
    assert command(rig, SET_MODE, 1, int(CopterMode.AUTO)).result == FAILED
    assert command(rig, SET_MODE, 0, GUIDED).result == DENIED
    assert command(rig, SET_MODE, 1, NAN).result == DENIED
    said = texts_since(rig, t1)
    assert "No such mode 8" in said and "Mode change to AUTO failed: not simulated" in said
    assert rig.world.autopilot.mode is CopterMode.LAND


def test_only_heartbeat_until_telemetry_is_asked_for(rig):
    rig.step(3.0)
    assert {m.get_type() for _, m in rig.msgs} == {"HEARTBEAT"}
    assert 3 <= len(rig.of_type("HEARTBEAT")) <= 4
    # REQUEST_DATA_STREAM: POSITION gives LOCAL_POSITION_NED, EXTRA1 ATTITUDE, at the rate asked.
    rig.gcs.mav.request_data_stream_send(rig.sysid, 1, mav2.MAV_DATA_STREAM_POSITION, 10, 1)
    rig.gcs.mav.request_data_stream_send(rig.sysid, 1, mav2.MAV_DATA_STREAM_EXTRA1, 25, 1)
    rig.step(0.01)
    t0 = rig.world.t_s
    rig.step(2.0)
    assert 19 <= len(rig.of_type("LOCAL_POSITION_NED", t0)) <= 21
    assert 49 <= len(rig.of_type("ATTITUDE", t0)) <= 51
    assert not rig.of_type("ATTITUDE_QUATERNION") and not rig.of_type("ATTITUDE_TARGET")
    # SET_MESSAGE_INTERVAL in microseconds; -1 stops; a message the simulator has not: FAILED.
    assert command(rig, SET_INTERVAL, mav2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 20000).result == ACCEPTED
    assert command(rig, SET_INTERVAL, mav2.MAVLINK_MSG_ID_ATTITUDE, -1).result == ACCEPTED
    assert command(rig, SET_INTERVAL, mav2.MAVLINK_MSG_ID_SYS_STATUS, 100000).result == FAILED
    t1 = rig.world.t_s
    rig.step(1.0)
    assert 49 <= len(rig.of_type("ATTITUDE_QUATERNION", t1)) <= 51 and not rig.of_type("ATTITUDE", t1 + 0.02)
    # Stopping a stream stops its messages; ALL starts them all.
    rig.gcs.mav.request_data_stream_send(rig.sysid, 1, mav2.MAV_DATA_STREAM_POSITION, 0, 0)
    rig.step(0.05)
    t2 = rig.world.t_s
    rig.step(1.0)
    assert not rig.of_type("LOCAL_POSITION_NED", t2)
    rig.gcs.mav.request_data_stream_send(rig.sysid, 1, mav2.MAV_DATA_STREAM_ALL, 4, 1)
    rig.step(0.01)
    t3 = rig.world.t_s
    rig.step(1.0)
    assert 3 <= len(rig.of_type("LOCAL_POSITION_NED", t3)) <= 5 and 3 <= len(rig.of_type("ATTITUDE", t3)) <= 5


# ---------------------------------------------------------------------- arming


def test_arming_refusals_say_their_reasons():
    r = ardupilot_rig({"fs_thr_enable": 1, "failing_prearm_check": "Compass not calibrated"})
    try:
        # A mode that may not be armed in: arm_checks' reason (pre-arm failures come first).
        assert command(r, SET_MODE, 1, LAND).result == ACCEPTED
        t0 = r.world.t_s
        assert command(r, ARM, 1).result == FAILED
        said = texts_since(r, t0)
        assert "Arm: RC not found" in said and "Arm: Compass not calibrated" in said
        assert not any("not armable" in t for t in said) and not r.world.autopilot.armed
        # MAV_CMD_RUN_PREARM_CHECKS says the same as pre-arm checks.
        acks = []
        said = said_by(r, lambda r: acks.append(command(r, RUN_PREARM)))
        assert acks[0].result == ACCEPTED and set(said) == {"PreArm: RC not found", "PreArm: Compass not calibrated"}
        assert all(m.severity == mav2.MAV_SEVERITY_CRITICAL for m in r.of_type("STATUSTEXT"))
        # With the RC failsafe off and the check gone, LAND itself is the reason.
        r.param_set("FS_THR_ENABLE", 0.0, INT8)
        r.world.autopilot.failing_prearm_check = ""
        assert said_by(r, lambda r: command(r, ARM, 1)) == ["Arm: LAND mode not armable"]
        assert not r.world.autopilot.armed
        # 2989 arms without the checks (mandatory ones only): LAND lets it, and it disarms at once on the ground.
        assert command(r, SET_MODE, 1, STABILIZE).result == ACCEPTED
        r.param_set("FS_THR_ENABLE", 1.0, INT8)
        assert command(r, ARM, 1, 2989).result == ACCEPTED and r.world.autopilot.armed
        assert command(r, ARM, 0).result == ACCEPTED and not r.world.autopilot.armed  # on the ground
        assert command(r, ARM, 7).result == UNSUPPORTED
    finally:
        r.close()


def test_failing_prearm_checks_are_said_every_30_s_while_disarmed():
    r = ardupilot_rig({"fs_thr_enable": 1})
    try:
        r.step(65.0)
        times = [t for t, m in r.msgs if m.get_type() == "STATUSTEXT" and m.text == "PreArm: RC not found"]
        assert len(times) == 2 and 30.0 < times[0] < 30.2 and 60.0 < times[1] < 60.3
    finally:
        r.close()


def test_arming_checks_off_arms_with_a_warning_and_4_7_skips_by_bits():
    r = ardupilot_rig({"fs_thr_enable": 1, "arming_check": 0})
    try:
        t0 = r.world.t_s
        assert command(r, ARM, 1).result == ACCEPTED
        assert texts_since(r, t0) == ["Arming motors", "Warning: Arming Checks Disabled"]
    finally:
        r.close()
    r = ardupilot_rig({"fs_thr_enable": 1, "parameter_names": "v4.7", "arming_skipchk": 64})  # skip RC checks
    try:
        assert command(r, ARM, 1).result == ACCEPTED
    finally:
        r.close()


def test_no_position_estimate_refuses_guided():
    r = ardupilot_rig({"position_estimate": False})
    try:
        assert command(r, SET_MODE, 1, GUIDED).result == ACCEPTED  # disarmed: any mode
        assert said_by(r, lambda r: command(r, ARM, 1)) == ["Arm: Need Position Estimate"]
        assert not r.world.autopilot.armed
        assert command(r, SET_MODE, 1, GUIDED_NOGPS).result == ACCEPTED
        assert command(r, ARM, 1).result == ACCEPTED
        assert said_by(r, lambda r: command(r, SET_MODE, 1, GUIDED)) == ["Mode change to GUIDED failed: requires position"]
        assert r.world.autopilot.mode is CopterMode.GUIDED_NOGPS
        r.gcs.mav.request_data_stream_send(r.sysid, 1, mav2.MAV_DATA_STREAM_POSITION, 10, 1)
        r.step(1.0)
        assert not r.of_type("LOCAL_POSITION_NED")  # no position to send
    finally:
        r.close()


# ---------------------------------------------------------------------- GUIDED_NOGPS setpoints


def test_the_thrust_field_is_a_climb_rate_without_guid_options_bit_3_and_throttle_with_it():
    r = ardupilot_rig({"guid_options": 8})
    try:
        take_off(r)
        hover = hover_throttle(r)
        # Bit 3 set: the true hover throttle holds the (settled) vehicle's height.
        z0 = r.world.vehicle.position_m[2]
        r.stream(3.0, thrust=hover)
        assert abs(r.world.vehicle.position_m[2] - z0) < 0.05
        # A GCS that forgets GUID_OPTIONS sends the same throttle and the vehicle sinks: climb rate
        # (hover - 0.5) * 2 * WPNAV_SPEED_DN.
        r.param_set("GUID_OPTIONS", 0.0, INT32)
        r.stream(2.0, thrust=hover)
        sink = (0.5 - hover) * 2.0 * 1.5
        assert r.world.vehicle.velocity_mps[2] == pytest.approx(-sink, abs=0.02)
        # Thrust 0.5 holds the height, 0.8 climbs at 0.6 * WPNAV_SPEED_UP.
        r.stream(2.0, thrust=0.5)
        z1 = r.world.vehicle.position_m[2]
        r.stream(2.0, thrust=0.5)
        assert abs(r.world.vehicle.position_m[2] - z1) < 0.05
        r.stream(3.0, thrust=0.8)
        assert r.world.vehicle.velocity_mps[2] == pytest.approx(0.6 * 2.5, abs=0.1)
    finally:
        r.close()


def test_body_rates_are_flown_with_the_right_signs_and_not_clipped_by_atc_rate_max():
    r = ardupilot_rig({"guid_options": 8, "atc_rate_r_max_degps": 60.0, "atc_rate_p_max_degps": 60.0})
    try:
        take_off(r)
        hover = hover_throttle(r)
        r.gcs.mav.request_data_stream_send(r.sysid, 1, mav2.MAV_DATA_STREAM_EXTRA1, 50, 1)
        # 3 rad/s of roll (FRD: right side down) for 0.1 s: ATC_RATE_R_MAX (60 deg/s) does not clip it.
        r.stream(0.1, rates_frd=(3.0, 0.0, 0.0), thrust=hover)
        assert max(m.rollspeed for m in r.of_type("ATTITUDE")) > 2.5
        r.stream(0.3, thrust=hover)
        att = r.last("ATTITUDE")
        assert att.roll == pytest.approx(0.3, abs=0.05) and abs(att.pitch) < 0.02
        assert r.world.vehicle.R_arena_flu[2, 1] > 0.2  # body y (left) points up: right side down
    finally:
        r.close()


def test_angle_boost_divides_the_throttle_by_the_cosine_of_the_tilt():
    for boost in (1, 0):
        r = ardupilot_rig({"guid_options": 8, "atc_angle_boost": boost})
        try:
            take_off(r)
            hover = hover_throttle(r)
            assert command(r, SET_INTERVAL, mav2.MAVLINK_MSG_ID_ATTITUDE_TARGET, 20000).result == ACCEPTED
            r.stream(0.2, rates_frd=(0.0, math.radians(30.0) / 0.2, 0.0), thrust=hover)
            r.stream(0.5, thrust=hover)  # pitched 30 deg, the hover throttle sent
            s = r.world.vehicle
            assert math.degrees(math.acos(s.R_arena_flu[2, 2])) == pytest.approx(30.0, abs=2.0)
            vertical = s.thrust_mps2 * s.R_arena_flu[2, 2] - r.world.params.g_mps2
            expected = 0.0 if boost else r.world.params.g_mps2 * (math.cos(math.radians(30.0)) - 1.0)
            assert vertical == pytest.approx(expected, abs=0.25)
            # ATTITUDE_TARGET: the controller's target, nothing ignored, thrust the throttle before the boost.
            tgt = r.last("ATTITUDE_TARGET")
            assert tgt.type_mask == 0 and tgt.thrust == pytest.approx(hover, abs=1e-6)
            assert abs(tgt.q[0] - math.cos(math.radians(15.0))) < 0.02  # 30 deg from level
        finally:
            r.close()


def test_guid_timeout_levels_and_holds_height_in_the_mode_without_a_word():
    r = ardupilot_rig({"guid_options": 8, "guid_timeout_s": 1.0})
    try:
        take_off(r)
        hover = hover_throttle(r)
        r.stream(0.2, rates_frd=(1.0, 0.0, 0.0), thrust=hover)
        r.stream(0.3, thrust=hover / math.cos(0.2))  # rolled 0.2 rad, drifting; then silence
        t_last, z_last = r.world.t_s, r.world.vehicle.position_m[2]
        r.step(0.9)
        assert math.acos(r.world.vehicle.R_arena_flu[2, 2]) > 0.15  # still flying the last setpoint
        r.step(2.1)
        s = r.world.vehicle
        assert math.acos(s.R_arena_flu[2, 2]) < 0.02 and abs(s.velocity_mps[2]) < 0.1
        assert abs(s.position_m[2] - z_last) < 0.4
        assert r.world.autopilot.mode is CopterMode.GUIDED_NOGPS and r.world.autopilot.armed
        assert not texts_since(r, t_last)
    finally:
        r.close()


def test_ill_defined_setpoints_are_not_flown(rig):
    take_off(rig)
    before = rig.world.link.counters.setpoints_accepted
    for mask in (RATES_ONLY | 64, 1):  # thrust ignored; one rate ignored but not all
        rig.setpoint(type_mask=mask, thrust=1.0)
        rig.step(0.02)
    rig.setpoint(thrust=NAN)
    rig.step(0.02)
    c = rig.world.link.counters
    assert c.setpoints_accepted == before and c.setpoints_refused >= 3
    assert abs(rig.world.vehicle.velocity_mps[2]) < 0.2  # nothing of thrust 1.0 was flown


# ---------------------------------------------------------------------- parameters


def test_parameters_are_plain_floats_with_their_own_types(rig):
    by = {m.param_id: m for m in rig.param_list()}
    assert by["GUID_OPTIONS"].param_type == INT32 and by["GUID_OPTIONS"].param_value == 8.0  # not bytewise
    assert by["FS_GCS_ENABLE"].param_type == INT8 and by["FS_GCS_ENABLE"].param_value == 5.0
    assert by["ANGLE_MAX"].param_type == INT16 and by["ANGLE_MAX"].param_value == 3000.0
    assert by["GUID_TIMEOUT"].param_type == REAL32 and by["GUID_TIMEOUT"].param_value == 3.0
    assert {"SYSID_MYGCS", "ARMING_CHECK", "SYSID_THISMAV"} <= set(by) and "ATC_ANGLE_MAX" not in by
    assert [m.param_index for m in by.values()] == list(range(len(by))) and {m.param_count for m in by.values()} == {len(by)}
    # Read by name: the answer's index is -1 (65535 on the wire).
    m = rig.param_read("DISARM_DELAY")
    assert m.param_value == 10.0 and m.param_index == 65535
    # PARAM_SET: the float goes into the parameter's own type whatever param_type says; integers truncate
    # after ArduPilot's 0.01 rounding addition.
    m = rig.param_set("FS_GCS_ENABLE", 2.6, REAL32)
    assert m.param_value == 2.0 and m.param_type == INT8 and m.param_index == 65535
    assert rig.param_set("FS_GCS_ENABLE", 2.996, INT8).param_value == 3.0
    assert rig.param_set("FS_GCS_ENABLE", -2.6, INT8).param_value == -2.0
    assert rig.param_set("ATC_ANGLE_BOOST", 300.0, INT8).param_value == 127.0  # held to the type
    # NaN and unknown names: no answer, nothing changed.
    assert rig.param_set("FS_GCS_ENABLE", NAN, INT8) is None
    assert rig.param_set("NO_SUCH_PARAM", 1.0, REAL32) is None and rig.param_read("NO_SUCH_PARAM") is None
    assert rig.world.autopilot.parameters.get("FS_GCS_ENABLE") == -2
    # AUTOPILOT_VERSION: C-cast encoding, firmware 4.6.
    t0 = rig.world.t_s
    assert command(rig, REQUEST_MESSAGE, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION).result == ACCEPTED
    v = rig.of_type("AUTOPILOT_VERSION", t0)[-1]
    assert v.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert not v.capabilities & mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert v.flight_sw_version >> 16 == 0x0406


def test_the_4_7_names():
    r = ardupilot_rig({"parameter_names": "v4.7", "angle_max_deg": 35.0, "sysid_mygcs": 250})
    try:
        by = {m.param_id: m for m in r.param_list()}
        assert by["ATC_ANGLE_MAX"].param_type == REAL32 and by["ATC_ANGLE_MAX"].param_value == 35.0
        assert by["MAV_GCS_SYSID"].param_value == 250.0 and by["MAV_SYSID"].param_value == 1.0
        assert by["ARMING_SKIPCHK"].param_value == 0.0
        assert not {"ANGLE_MAX", "SYSID_MYGCS", "ARMING_CHECK", "SYSID_THISMAV"} & set(by)
        t0 = r.world.t_s
        command(r, REQUEST_MESSAGE, mav2.MAVLINK_MSG_ID_AUTOPILOT_VERSION)
        assert r.of_type("AUTOPILOT_VERSION", t0)[-1].flight_sw_version >> 16 == 0x0407
    finally:
        r.close()


# ---------------------------------------------------------------------- landing, disarming, failsafe


def test_land_descends_and_disarms_and_disarm_in_the_air_needs_force():
    rig = ardupilot_rig({"guid_options": 0})  # thrust: a climb rate
    try:
        _land_descends_and_disarms(rig)
    finally:
        rig.close()


def _land_descends_and_disarms(rig: Rig) -> None:
    take_off(rig)
    assert command(rig, ARM, 0).result == FAILED and rig.world.autopilot.armed  # flying
    rig.stream(2.0, thrust=0.6)  # 0.5 m/s up: higher
    assert command(rig, NAV_LAND).result == ACCEPTED
    rig.step(1.0)
    z0 = rig.world.vehicle.position_m[2]
    rig.step(1.0)
    assert z0 - rig.world.vehicle.position_m[2] == pytest.approx(0.5, abs=0.1)  # LAND_SPEED 50 cm/s
    for _ in range(80):
        rig.step(0.1)
        if not rig.world.autopilot.armed:
            break
    assert rig.world.vehicle.on_floor and not rig.world.autopilot.armed
    assert "Disarming motors" in rig.texts()


def test_disarm_delay_after_landing_in_guided_nogps():
    r = ardupilot_rig({"guid_options": 8, "disarm_delay_s": 2})
    try:
        take_off(r)
        r.stream(0.6, thrust=0.0)  # drop to the floor, then sit at zero thrust
        for _ in range(100):
            r.stream(0.1, thrust=0.0)
            if r.world.vehicle.on_floor:
                break
        t_floor = r.world.t_s
        while r.world.autopilot.armed and r.world.t_s < t_floor + 6.0:
            r.stream(0.1, thrust=0.0)
        # landed 1 s after touching down (land detector), disarmed DISARM_DELAY later
        assert not r.world.autopilot.armed and 2.9 < r.world.t_s - t_floor < 3.3
    finally:
        r.close()


def _heartbeat(r: Rig) -> None:
    """A GCS heartbeat from the rig's ground station (system 255, SYSID_MYGCS's default)."""
    r.gcs.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0)


def test_gcs_failsafe_disarmed_is_only_said_and_refuses_arming():
    r = ardupilot_rig({"fs_gcs_enable": 5, "fs_gcs_timeout_s": 2.0})
    try:
        r.step(5.0)  # never seen a heartbeat: no failsafe
        assert not r.world.autopilot.gcs_failsafe and not r.texts()
        _heartbeat(r)
        r.step(3.1)
        assert r.world.autopilot.gcs_failsafe and r.texts() == ["GCS Failsafe"]
        assert r.last("HEARTBEAT").system_status == mav2.MAV_STATE_CRITICAL
        assert said_by(r, lambda r: command(r, ARM, 1)) == ["Arm: GCS failsafe on"]
    finally:
        r.close()


def test_gcs_failsafe_lands_when_the_sysid_mygcs_heartbeat_stops():
    r = ardupilot_rig({"fs_gcs_enable": 5, "fs_gcs_timeout_s": 2.0, "guid_options": 0})
    other = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        other.bind(("127.0.0.1", 0))
        enc = mav2.MAVLink(None, srcSystem=254, srcComponent=190)
        _heartbeat(r)
        assert command(r, SET_MODE, 1, GUIDED_NOGPS).result == ACCEPTED
        assert command(r, ARM, 1).result == ACCEPTED
        for _ in range(12):
            _heartbeat(r)
            r.stream(0.5, thrust=0.7)  # climb
        assert r.world.vehicle.position_m[2] > 1.0 and not r.world.autopilot.gcs_failsafe
        # Setpoints and another system's heartbeats are no proof of life for SYSID_MYGCS.
        t0 = r.world.t_s
        while r.world.t_s < t0 + 2.1:
            other.sendto(enc.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 0).pack(enc),
                         r.world.mavlink_address)
            r.stream(0.1, thrust=0.5)  # (our setpoints take the telemetry peer back)
        assert r.world.autopilot.gcs_failsafe and r.world.autopilot.mode is CopterMode.LAND
        assert "GCS Failsafe" in texts_since(r, t0)
        z = r.world.vehicle.position_m[2]
        r.stream(3.5, thrust=0.5)
        assert abs(r.world.vehicle.position_m[2] - z) < 0.2  # a failsafe's LAND waits 4 s ...
        r.stream(1.5, thrust=0.5)
        z = r.world.vehicle.position_m[2]
        r.stream(1.0, thrust=0.5)
        assert z - r.world.vehicle.position_m[2] == pytest.approx(0.5, abs=0.1)  # ... then descends
        _heartbeat(r)
        r.stream(0.4, thrust=0.5)  # the next 3 Hz check sees it
        assert "GCS Failsafe Cleared" in texts_since(r, t0) and r.world.autopilot.mode is CopterMode.LAND
    finally:
        other.close()
        r.close()


def _flying_sideways(r: Rig) -> tuple[float, list[float]]:
    """Taken off, then rolled 0.3 rad for 1 s: the horizontal speed [m/s] and where it is [m]."""
    take_off(r)
    hover = hover_throttle(r)
    r.stream(0.3, rates_frd=(1.0, 0.0, 0.0), thrust=hover)
    r.stream(1.0, thrust=hover / math.cos(0.3))
    v = r.world.vehicle.velocity_mps
    return math.hypot(v[0], v[1]), list(r.world.vehicle.position_m[:2])


def _stopping_distance_m(speed_mps: float, decel_mps2: float, jerk_mps3: float) -> float:
    """From speed, the deceleration ramped up from zero at jerk_mps3 to decel_mps2, then held: the distance [m]."""
    t1 = decel_mps2 / jerk_mps3
    v1 = speed_mps - 0.5 * decel_mps2 * t1
    if v1 <= 0.0:  # stopped while the deceleration still ramps
        return 2.0 / 3.0 * speed_mps * math.sqrt(2.0 * speed_mps / jerk_mps3)
    return speed_mps * t1 - jerk_mps3 * t1 ** 3 / 6.0 + v1 ** 2 / (2.0 * decel_mps2)


@pytest.mark.parametrize("mode, wpnav_accel_cmps2, decel_mps2", [
    (LAND, 250.0, 2.5), (LAND, 500.0, 5.0), (BRAKE, 250.0, 7.5)], ids=["land", "land-wpnav500", "brake"])
def test_land_and_brake_stop_at_their_deceleration_and_hold_where_they_stopped(mode, wpnav_accel_cmps2, decel_mps2):
    r = ardupilot_rig({"guid_options": 8, "wpnav_accel_cmps2": wpnav_accel_cmps2})
    try:
        speed, start = _flying_sideways(r)
        assert speed > 1.5
        assert command(r, SET_MODE, 1, mode).result == ACCEPTED
        farthest = 0.0
        for _ in range(60):
            r.step(0.1)
            p = r.world.vehicle.position_m
            farthest = max(farthest, math.hypot(p[0] - start[0], p[1] - start[1]))
        v, p = r.world.vehicle.velocity_mps, r.world.vehicle.position_m
        stopped = math.hypot(p[0] - start[0], p[1] - start[1])
        assert math.hypot(v[0], v[1]) < 0.1
        # the target's stop (jerk-limited from zero acceleration, the deceleration held to the 30 deg lean
        # limit); the vehicle's attitude lag adds to it; held near there, not brought back to the start
        lean_mps2 = r.world.params.g_mps2 * math.tan(math.radians(30.0))
        want = _stopping_distance_m(speed, min(decel_mps2, lean_mps2), 5.0)
        assert want - 0.1 <= farthest <= want + 0.8
        assert stopped > 0.75 * farthest
    finally:
        r.close()


def test_land_without_a_position_levels_and_drifts_on():
    r = ardupilot_rig({"guid_options": 8})
    try:
        speed, start = _flying_sideways(r)
        r.world.autopilot.position_estimate = False  # the EKF loses its position source in flight
        assert command(r, NAV_LAND).result == ACCEPTED
        r.step(2.0)
        v, p = r.world.vehicle.velocity_mps, r.world.vehicle.position_m
        assert math.acos(r.world.vehicle.R_arena_flu[2, 2]) < 0.05  # level ...
        assert math.hypot(v[0], v[1]) > 0.7 * speed  # ... and still moving (only drag slows it)
        assert math.hypot(p[0] - start[0], p[1] - start[1]) > 1.5 * speed
    finally:
        r.close()


def test_the_gcs_failsafe_is_checked_at_3_hz():
    latencies = []
    for phase_s in (0.0, 0.1, 0.2):
        r = ardupilot_rig({"fs_gcs_enable": 5, "fs_gcs_timeout_s": 1.0})
        try:
            r.step(1.0 + phase_s)
            _heartbeat(r)
            r.step(0.02)
            t_hb = r.world.t_s
            while not r.world.autopilot.gcs_failsafe:
                assert r.world.t_s < t_hb + 2.0
                r.step(0.01)
            latencies.append(r.world.t_s - t_hb)
        finally:
            r.close()
    # failsafe_gcs_check runs in three_hz_loop: after the 1 s timeout, on the 3 Hz grid, not at the next tick
    assert all(1.0 < x <= 1.0 + 1.0 / 3.0 + 0.05 for x in latencies)
    assert max(latencies) - min(latencies) > 0.05


# ---------------------------------------------------------------------- MAVProxy


class RealTime:
    """The world in real time in a thread (a peer process talks to it over UDP)."""

    def __init__(self, world: World) -> None:
        self.world = world
        self._stop = threading.Event()
        self._thread = threading.Thread(target=world.run_realtime,
                                        kwargs=dict(duration_s=90.0, should_stop=self._stop.is_set), daemon=True)

    def __enter__(self) -> "RealTime":
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(10.0)


class Lines:
    """A subprocess's output, read in a thread (so that it never blocks on a full pipe)."""

    def __init__(self, stream) -> None:
        self.lines: list[str] = []
        self._thread = threading.Thread(target=self._read, args=(stream,), daemon=True)
        self._thread.start()

    def _read(self, stream) -> None:
        for line in stream:
            self.lines.append(line)

    def text(self) -> str:
        return "".join(self.lines)


def wait_until(what, timeout_s: float, why: str, proc: subprocess.Popen, out: Lines) -> None:
    deadline = time.monotonic() + timeout_s
    while not what():
        assert proc.poll() is None, f"MAVProxy ended while waiting for {why}:\n{out.text()[-2000:]}"
        assert time.monotonic() < deadline, f"timed out ({timeout_s} s) waiting for {why}:\n{out.text()[-2000:]}"
        time.sleep(0.05)


@pytest.mark.realtime
def test_mavproxy_switches_to_guided_nogps_and_arms():
    """MAVProxy (PyPI MAVProxy) on udpin, as a user runs it. Its --cmd commands run before it has read the
    vehicle's first HEARTBEAT, so over udpin it does not yet know Copter's mode names ("Unknown mode
    GUIDED_NOGPS"); the commands are typed on its console once it says the vehicle is online."""
    mavproxy = shutil.which("mavproxy.py")
    if mavproxy is None:
        pytest.skip("MAVProxy (PyPI MAVProxy, the test extra) is not installed: no mavproxy.py on PATH")
    port = free_udp_port()
    cfg = sitl_config_from_mapping(merge(FAST, {"sim": {"mocap": {"command_port": 0},
                                                        "link": {"gcs_address": f"127.0.0.1:{port}"}}}))
    world = World(cfg, max_throws=0)
    ap = world.autopilot
    proc = subprocess.Popen([sys.executable, mavproxy, f"--master=udpin:127.0.0.1:{port}", "--no-state"],
                            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            bufsize=1)
    out = Lines(proc.stdout)
    try:
        with RealTime(world):
            wait_until(lambda: "online system 1" in out.text(), 60.0, "MAVProxy to see the vehicle", proc, out)
            proc.stdin.write("mode GUIDED_NOGPS\n")
            proc.stdin.flush()
            wait_until(lambda: ap.mode is CopterMode.GUIDED_NOGPS, 20.0, "GUIDED_NOGPS", proc, out)
            proc.stdin.write("arm throttle\n")
            proc.stdin.flush()
            wait_until(lambda: ap.armed, 20.0, "the vehicle to arm", proc, out)
            wait_until(lambda: "ARMED" in out.text(), 10.0, "MAVProxy to see it armed", proc, out)
    finally:
        proc.terminate()
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
        world.close()
    said = out.text()
    assert "GUIDED_NOGPS" in said and "Arming motors" in said  # its mode prompt, and our STATUSTEXT as it shows it
    assert ap.mode is CopterMode.GUIDED_NOGPS and ap.armed and world.vehicle.on_floor
