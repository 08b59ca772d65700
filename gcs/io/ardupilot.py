"""ArduPilot Copter as the autopilot behind the MAVLink link: body rates + thrust in GUIDED_NOGPS.

Read from ArduPilot's source (docs/ardupilot.md has the whole reading, the parameters and how to set
up a vehicle for this GCS):

- HEARTBEAT: autopilot MAV_AUTOPILOT_ARDUPILOTMEGA (3); custom_mode is the mode number itself
  (GCS_Copter::custom_mode returns flightmode->mode_number(), ArduCopter/GCS_MAVLink_Copter.cpp), no
  sub modes, base_mode always with MAV_MODE_FLAG_CUSTOM_MODE_ENABLED (GCS_MAVLINK_Copter::base_mode).
  The numbers are enum Mode::Number of ArduCopter/mode.h.
- Modes are asked for with MAV_CMD_DO_SET_MODE, param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = the
  mode number (GCS_MAVLINK::_set_mode_common, libraries/GCS_MAVLink/GCS_Common.cpp), answered with
  COMMAND_ACK ACCEPTED, or FAILED when Copter::set_mode refuses. We ask for GUIDED_NOGPS (20): its
  init and run are ModeGuided's angle controller (ModeGuidedNoGPS::init/run,
  ArduCopter/mode_guided_nogps.cpp), and unlike GUIDED (4) it needs no position estimate to be entered.
  Both fly SET_ATTITUDE_TARGET (in_guided_mode()), so both count as flying our setpoints.
- SET_ATTITUDE_TARGET (GCS_MAVLINK_Copter::handle_message_set_attitude_target): ignored outside the
  guided modes; THROTTLE_IGNORE or only some of the three rate bits set re-initialises GUIDED instead;
  type_mask 128 (ATTITUDE_IGNORE, all three rates used) makes the attitude quaternion zero, so
  ModeGuided::angle_control_run flies the body rates (FRD [rad/s]) through
  AC_AttitudeControl::input_rate_bf_roll_pitch_yaw_rads. The thrust field is throttle (constrained to
  -1..1) only with GUID_OPTIONS bit 3 (value 8, ModeGuided::Option::SetAttitudeTarget_ThrustAsThrust);
  without it, it is a climb-rate demand: 0.5 holds altitude, 1 climbs at WPNAV_SPEED_UP, 0 descends at
  WPNAV_SPEED_DN. The throttle then goes to AC_AttitudeControl_Multi::set_throttle_out with angle
  boost on, and get_throttle_boosted divides it by the cosine of the thrust angle unless
  ATC_ANGLE_BOOST is 0. The preflight refuses both (gcs/mission/preflight.py).
- GUID_TIMEOUT [s] (ModeGuided::get_timeout_ms, at least 0.1 s): no setpoint for that long and
  angle_control_run levels the vehicle, zeroes the rates and holds altitude on a climb rate of 0, in
  the mode and without a message; the next setpoint takes over again.
- Arming: MAV_CMD_COMPONENT_ARM_DISARM (GCS_Common); a refusal is a COMMAND_ACK FAILED after
  STATUSTEXTs "PreArm: <reason>" or "Arm: <reason>" (AP_Arming::check_failed), which the link
  collects (:meth:`gcs.io.mavlink.MavlinkLink.arming_refusal`). GUIDED allows arming from a GCS
  (ModeGuided::allows_arming). A positive thrust then takes off (angle_control_run); landed and
  spooled down, it disarms by itself after DISARM_DELAY [s] (Copter::auto_disarm_check).
- MAV_CMD_NAV_LAND switches to LAND (9) (GCS_MAVLINK_Copter::handle_command_int_packet).
- Telemetry: nothing but HEARTBEAT is counted on; the link asks for :data:`TELEMETRY_HZ` with
  MAV_CMD_SET_MESSAGE_INTERVAL (GCS_MAVLINK::set_message_interval) at the vehicle's first HEARTBEAT,
  after it restarts, and again while none of it arrives (gcs.io.mavlink.link.TELEMETRY_RETRY_S).
  REQUEST_DATA_STREAM is not sent: it sets the SRn_ stream-rate parameters.
- Parameters: integers travel as plain floats (C cast), 4 as 4.0.
"""

from __future__ import annotations

import types

from pymavlink.dialects.v20 import common as mav2

from gcs.io.vehicle import AutopilotDialect, ParamEncoding

MODE_STABILIZE = 0
MODE_ACRO = 1
MODE_ALT_HOLD = 2
MODE_AUTO = 3
MODE_GUIDED = 4
MODE_LOITER = 5
MODE_RTL = 6
MODE_CIRCLE = 7
MODE_LAND = 9
MODE_DRIFT = 11
MODE_SPORT = 13
MODE_FLIP = 14
MODE_AUTOTUNE = 15
MODE_POSHOLD = 16
MODE_BRAKE = 17
MODE_THROW = 18
MODE_AVOID_ADSB = 19
MODE_GUIDED_NOGPS = 20
MODE_SMART_RTL = 21
MODE_FLOWHOLD = 22
MODE_FOLLOW = 23
MODE_ZIGZAG = 24
MODE_SYSTEMID = 25
MODE_AUTOROTATE = 26
MODE_AUTO_RTL = 27
MODE_TURTLE = 28

MODE_NAMES = types.MappingProxyType({(number, 0): name for name, number in (
    ("STABILIZE", MODE_STABILIZE), ("ACRO", MODE_ACRO), ("ALT_HOLD", MODE_ALT_HOLD), ("AUTO", MODE_AUTO),
    ("GUIDED", MODE_GUIDED), ("LOITER", MODE_LOITER), ("RTL", MODE_RTL), ("CIRCLE", MODE_CIRCLE),
    ("LAND", MODE_LAND), ("DRIFT", MODE_DRIFT), ("SPORT", MODE_SPORT), ("FLIP", MODE_FLIP),
    ("AUTOTUNE", MODE_AUTOTUNE), ("POSHOLD", MODE_POSHOLD), ("BRAKE", MODE_BRAKE), ("THROW", MODE_THROW),
    ("AVOID_ADSB", MODE_AVOID_ADSB), ("GUIDED_NOGPS", MODE_GUIDED_NOGPS), ("SMART_RTL", MODE_SMART_RTL),
    ("FLOWHOLD", MODE_FLOWHOLD), ("FOLLOW", MODE_FOLLOW), ("ZIGZAG", MODE_ZIGZAG), ("SYSTEMID", MODE_SYSTEMID),
    ("AUTOROTATE", MODE_AUTOROTATE), ("AUTO_RTL", MODE_AUTO_RTL), ("TURTLE", MODE_TURTLE))})
"""(mode number, 0) -> its name in enum Mode::Number (ArduCopter/mode.h)."""

TELEMETRY_HZ = types.MappingProxyType({
    mav2.MAVLINK_MSG_ID_ATTITUDE: 50.0,
    mav2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25.0,
    mav2.MAVLINK_MSG_ID_ATTITUDE_TARGET: 25.0,
})
"""What the link asks a Copter to stream [Hz] (the loop flies on the mocap; this is for the logs)."""

ARMING_REFUSAL_PREFIXES = ("PreArm:", "Arm:")
"""AP_Arming::check_failed's prefixes: pre-arm checks, and the checks run while arming."""

ARDUPILOT_COPTER = AutopilotDialect(
    name="ArduPilot Copter",
    mav_autopilot=mav2.MAV_AUTOPILOT_ARDUPILOTMEGA,
    setpoint_mode_name="GUIDED_NOGPS",
    main_mode_shift=0, main_mode_bits=32, sub_mode_shift=0, sub_mode_bits=0,
    setpoint_main_modes=frozenset({MODE_GUIDED, MODE_GUIDED_NOGPS}),
    set_mode_params=(float(mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MODE_GUIDED_NOGPS)),
    attitude_target_type_mask=mav2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    telemetry_hz=TELEMETRY_HZ,
    telemetry_at_link_up=True,
    key="ardupilot",
    param_encoding=ParamEncoding.C_CAST,
    arming_refusal_prefixes=ARMING_REFUSAL_PREFIXES,
    mode_names=MODE_NAMES,
)
"""The ArduPilot Copter dialect."""

__all__ = ["ARDUPILOT_COPTER", "ARMING_REFUSAL_PREFIXES", "MODE_NAMES", "TELEMETRY_HZ"] + [
    n for n in dir() if n.startswith("MODE_") and n != "MODE_NAMES"]
