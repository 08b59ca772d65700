"""PX4 as the autopilot behind the MAVLink link: its custom modes and how offboard is asked for.

PX4 packs HEARTBEAT.custom_mode as the union ``px4_custom_mode`` of PX4-Autopilot's
``src/modules/commander/px4_custom_mode.h``: a little-endian uint32 whose bits 0-15 are reserved,
16-23 the main mode and 24-31 the sub mode (used by AUTO). Offboard is main mode 6.

- Offboard is asked for with MAV_CMD_DO_SET_MODE: param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
  param2 = main mode 6, param3 = sub mode 0. PX4 casts param1..3 to uint8, so the unused ones are 0,
  not NaN. It accepts offboard only while setpoints stream (> 2 Hz).
- SET_ATTITUDE_TARGET with type_mask 128 (ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE) flies the body
  rates (FRD [rad/s]) and the thrust field as collective thrust normalised 0..1, which is what the
  link's thrust map makes of the mass-normalised thrust.
- MAV_CMD_NAV_LAND switches to AUTO.LAND (main mode 4, sub mode 6): PX4's own estimator lands it.
- Telemetry: nothing is requested. PX4's MAVLink instances stream ATTITUDE, ATTITUDE_TARGET and
  LOCAL_POSITION_NED on their own (ATTITUDE_QUATERNION too in onboard mode: configure_streams in
  src/modules/mavlink/mavlink_main.cpp), and the loop flies on the mocap, not on this telemetry.
- Parameters: integers travel bytewise in PARAM_VALUE's float (PX4 reports
  MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE).
- Body-rate limits: nothing in PX4 limits an offboard body-rate setpoint.
  MulticopterRateControl::Run (src/modules/mc_rate_control) takes vehicle_rates_setpoint as it comes
  (a non-finite axis replaced by the measured rate); MC_ACRO_R/P/Y_MAX scale the sticks in Acro only,
  and MC_ROLLRATE_MAX / MC_PITCHRATE_MAX go to AttitudeControl::setRateLimit
  (MulticopterAttitudeControl::parameters_updated, src/modules/mc_att_control), which clamps the
  attitude loop's output: PX4's own modes, not offboard rates. The preflight has no rule on them.
"""

from __future__ import annotations

import struct
import types

from pymavlink.dialects.v20 import common as mav2

from gcs.io.vehicle import AutopilotDialect, ParamEncoding

MAIN_MODE_MANUAL = 1
MAIN_MODE_ALTCTL = 2
MAIN_MODE_POSCTL = 3
MAIN_MODE_AUTO = 4
MAIN_MODE_ACRO = 5
MAIN_MODE_OFFBOARD = 6
MAIN_MODE_STABILIZED = 7
MAIN_MODE_RATTITUDE = 8

SUB_MODE_AUTO_READY = 1
SUB_MODE_AUTO_TAKEOFF = 2
SUB_MODE_AUTO_LOITER = 3
SUB_MODE_AUTO_MISSION = 4
SUB_MODE_AUTO_RTL = 5
SUB_MODE_AUTO_LAND = 6

_CUSTOM_MODE = struct.Struct("<HBB")  # px4_custom_mode: reserved, main_mode, sub_mode


def custom_mode(main_mode: int, sub_mode: int = 0) -> int:
    """HEARTBEAT.custom_mode for a PX4 main and sub mode (the px4_custom_mode union's ``data``)."""
    return int.from_bytes(_CUSTOM_MODE.pack(0, main_mode, sub_mode), "little")


MODE_NAMES = types.MappingProxyType({
    (MAIN_MODE_MANUAL, 0): "MANUAL", (MAIN_MODE_ALTCTL, 0): "ALTCTL", (MAIN_MODE_POSCTL, 0): "POSCTL",
    (MAIN_MODE_AUTO, 0): "AUTO", (MAIN_MODE_AUTO, SUB_MODE_AUTO_READY): "AUTO.READY",
    (MAIN_MODE_AUTO, SUB_MODE_AUTO_TAKEOFF): "AUTO.TAKEOFF", (MAIN_MODE_AUTO, SUB_MODE_AUTO_LOITER): "AUTO.LOITER",
    (MAIN_MODE_AUTO, SUB_MODE_AUTO_MISSION): "AUTO.MISSION", (MAIN_MODE_AUTO, SUB_MODE_AUTO_RTL): "AUTO.RTL",
    (MAIN_MODE_AUTO, SUB_MODE_AUTO_LAND): "AUTO.LAND", (MAIN_MODE_ACRO, 0): "ACRO",
    (MAIN_MODE_OFFBOARD, 0): "OFFBOARD", (MAIN_MODE_STABILIZED, 0): "STABILIZED",
    (MAIN_MODE_RATTITUDE, 0): "RATTITUDE"})
"""(main mode, sub mode) -> the name px4_custom_mode.h gives it (AUTO's sub modes as AUTO.<sub>)."""


PX4 = AutopilotDialect(
    name="PX4",
    mav_autopilot=mav2.MAV_AUTOPILOT_PX4,
    setpoint_mode_name="offboard",
    main_mode_shift=16, main_mode_bits=8, sub_mode_shift=24, sub_mode_bits=8,
    setpoint_main_modes=frozenset({MAIN_MODE_OFFBOARD}),
    set_mode_params=(float(mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(MAIN_MODE_OFFBOARD), 0.0),
    attitude_target_type_mask=mav2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE,
    telemetry_hz=types.MappingProxyType({}),
    key="px4",
    param_encoding=ParamEncoding.BYTEWISE,
    mode_names=MODE_NAMES,
)
"""The PX4 dialect (the link's default)."""

__all__ = ["PX4", "MODE_NAMES", "custom_mode", "MAIN_MODE_MANUAL", "MAIN_MODE_ALTCTL", "MAIN_MODE_POSCTL",
           "MAIN_MODE_AUTO", "MAIN_MODE_ACRO", "MAIN_MODE_OFFBOARD", "MAIN_MODE_STABILIZED", "MAIN_MODE_RATTITUDE",
           "SUB_MODE_AUTO_READY", "SUB_MODE_AUTO_TAKEOFF", "SUB_MODE_AUTO_LOITER", "SUB_MODE_AUTO_MISSION",
           "SUB_MODE_AUTO_RTL", "SUB_MODE_AUTO_LAND"]
