"""The simulated ArduPilot Copter's parameters: both name sets, their types, and ArduPilot's plain floats.

One table maps each parameter to its ``sim.ardupilot`` field, with its name
in Copter 4.6 and earlier and in 4.7 (``sim.ardupilot.parameter_names``;
a parameter missing from one set has no name there), its MAV_PARAM_TYPE
(the AP_Int8 / AP_Int16 / AP_Int32 / AP_Float it is in ArduPilot) and the
factor from the field's unit to the reported one (ANGLE_MAX is centidegrees
in 4.6, ATC_ANGLE_MAX degrees in 4.7). Indices follow the table.

ArduPilot puts every value into PARAM_VALUE's float field as a plain number,
whatever its type (GCS_MAVLINK::send_parameter_value, AP_Param::cast_to_float),
and a PARAM_SET's float is written into the parameter's own type whatever
param_type the message claims (GCS_MAVLINK::handle_param_set,
AP_Param::set_float: NaN and infinity ignored, 0.01 added towards the sign
before an integer truncates, then held to the type's range). ArduPilot does
not check a parameter's documented range on PARAM_SET, and neither does this
store; the autopilot holds values to what it can use where ArduPilot does.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Mapping

from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.config import SimArduPilotConfig

INT8, INT16, INT32, REAL32 = (mavlink2.MAV_PARAM_TYPE_INT8, mavlink2.MAV_PARAM_TYPE_INT16,
                              mavlink2.MAV_PARAM_TYPE_INT32, mavlink2.MAV_PARAM_TYPE_REAL32)
INT_RANGE = {INT8: (-128, 127), INT16: (-32768, 32767), INT32: (-2**31, 2**31 - 1)}
"""The value range of each integer type (AP_Param::set_float holds a value to it)."""
ROUNDING_ADDITION = 0.01
"""Added towards the value's sign before a float is cast to an integer parameter (AP_Param::set_float)."""
NAME_SETS = ("v4.6", "v4.7")

_F32 = struct.Struct("<f")


def float32(x: float) -> float:
    """x as the float32 ArduPilot stores and MAVLink carries."""
    return _F32.unpack(_F32.pack(x))[0]


@dataclass(frozen=True)
class ParamRow:
    """One parameter: its names in 4.6 and 4.7 (None: not in that set), type, field and field-to-reported factor."""

    name_46: str | None
    name_47: str | None
    param_type: int
    field: str
    scale: float = 1.0


SCRIPT_FIELD_PREFIX = "script:"
"""The field name of a scripting parameter (no ``sim.ardupilot`` field: the script adds it at boot)."""

#: SYSID_THISMAV / MAV_SYSID is the vehicle's system id (sim.link.system_id); ArduPilot applies a change
#: after a reboot, and so the simulator only reports it.
THIS_MAV_FIELD = "system_id"

ROWS: tuple[ParamRow, ...] = (
    ParamRow("GUID_OPTIONS", "GUID_OPTIONS", INT32, "guid_options"),
    ParamRow("GUID_TIMEOUT", "GUID_TIMEOUT", REAL32, "guid_timeout_s"),
    ParamRow("FS_GCS_ENABLE", "FS_GCS_ENABLE", INT8, "fs_gcs_enable"),
    ParamRow("FS_GCS_TIMEOUT", "FS_GCS_TIMEOUT", REAL32, "fs_gcs_timeout_s"),
    ParamRow("FS_OPTIONS", "FS_OPTIONS", INT32, "fs_options"),
    ParamRow("SYSID_MYGCS", "MAV_GCS_SYSID", INT16, "sysid_mygcs"),
    ParamRow("SYSID_THISMAV", "MAV_SYSID", INT16, THIS_MAV_FIELD),
    ParamRow("FS_THR_ENABLE", "FS_THR_ENABLE", INT8, "fs_thr_enable"),
    ParamRow("ARMING_CHECK", None, INT32, "arming_check"),
    ParamRow(None, "ARMING_SKIPCHK", INT32, "arming_skipchk"),
    ParamRow("ANGLE_MAX", None, INT16, "angle_max_deg", 100.0),
    ParamRow(None, "ATC_ANGLE_MAX", REAL32, "angle_max_deg"),
    ParamRow("ATC_ANGLE_BOOST", "ATC_ANGLE_BOOST", INT8, "atc_angle_boost"),
    ParamRow("ATC_RATE_R_MAX", "ATC_RATE_R_MAX", REAL32, "atc_rate_r_max_degps"),
    ParamRow("ATC_RATE_P_MAX", "ATC_RATE_P_MAX", REAL32, "atc_rate_p_max_degps"),
    ParamRow("ATC_RATE_Y_MAX", "ATC_RATE_Y_MAX", REAL32, "atc_rate_y_max_degps"),
    ParamRow("ATC_ACCEL_R_MAX", "ATC_ACCEL_R_MAX", REAL32, "atc_accel_r_max_cdegps2"),
    ParamRow("ATC_ACCEL_P_MAX", "ATC_ACCEL_P_MAX", REAL32, "atc_accel_p_max_cdegps2"),
    ParamRow("ATC_ACCEL_Y_MAX", "ATC_ACCEL_Y_MAX", REAL32, "atc_accel_y_max_cdegps2"),
    ParamRow("ATC_RATE_FF_ENAB", "ATC_RATE_FF_ENAB", INT8, "atc_rate_ff_enab"),
    ParamRow("ATC_ANG_RLL_P", "ATC_ANG_RLL_P", REAL32, "atc_ang_rll_p"),
    ParamRow("ATC_ANG_PIT_P", "ATC_ANG_PIT_P", REAL32, "atc_ang_pit_p"),
    ParamRow("ATC_ANG_YAW_P", "ATC_ANG_YAW_P", REAL32, "atc_ang_yaw_p"),
    ParamRow("WPNAV_SPEED_UP", "WPNAV_SPEED_UP", REAL32, "wpnav_speed_up_cmps"),
    ParamRow("WPNAV_SPEED_DN", "WPNAV_SPEED_DN", REAL32, "wpnav_speed_dn_cmps"),
    ParamRow("WPNAV_ACCEL", "WPNAV_ACCEL", REAL32, "wpnav_accel_cmps2"),
    ParamRow("WPNAV_ACCEL_Z", "WPNAV_ACCEL_Z", REAL32, "wpnav_accel_z_cmps2"),
    ParamRow("LAND_SPEED", "LAND_SPEED", INT16, "land_speed_cmps"),
    ParamRow("DISARM_DELAY", "DISARM_DELAY", INT8, "disarm_delay_s"),
    ParamRow("MOT_THST_HOVER", "MOT_THST_HOVER", REAL32, "mot_thst_hover"),
    ParamRow("MOT_HOVER_LEARN", "MOT_HOVER_LEARN", INT8, "mot_hover_learn"),
    ParamRow("MOT_SPOOL_TIME", "MOT_SPOOL_TIME", REAL32, "mot_spool_time_s"),
    ParamRow("INITIAL_MODE", "INITIAL_MODE", INT8, "initial_mode"),
    ParamRow("SCR_ENABLE", "SCR_ENABLE", INT8, "scr_enable"),
)


@dataclass(frozen=True)
class ParamSpec:
    """A parameter as one name set reports it."""

    name: str
    param_type: int
    field: str
    scale: float

    @property
    def is_int(self) -> bool:
        return self.param_type != REAL32


def specs_for(name_set: str) -> tuple[ParamSpec, ...]:
    """The parameters of one name set ('v4.6' or 'v4.7'), in table order."""
    if name_set not in NAME_SETS:
        raise ValueError(f"parameter name set must be one of {NAME_SETS}, got {name_set!r}")
    out = []
    for row in ROWS:
        name = row.name_46 if name_set == "v4.6" else row.name_47
        if name is not None:
            out.append(ParamSpec(name, row.param_type, row.field, row.scale))
    return tuple(out)


def stored_value(value: float, param_type: int) -> int | float:
    """What a float written into a parameter of ``param_type`` becomes (AP_Param::set_float's casts)."""
    v = float32(value)
    if param_type == REAL32:
        return v
    lo, hi = INT_RANGE[param_type]
    v = float32(v + math.copysign(ROUNDING_ADDITION, v)) if v != 0.0 else 0.0
    return int(min(max(v, float(lo)), float(hi)))  # int() truncates towards zero, as the C cast does


class ArduParamStore:
    """The live values of one name set, by reported name (PARAM_SET changes them; the config file is not touched)."""

    def __init__(self, name_set: str, field_values: Mapping[str, float]) -> None:
        self.name_set = name_set
        self._specs = specs_for(name_set)
        self._index = {s.name: i for i, s in enumerate(self._specs)}
        self._by_field = {s.field: s for s in self._specs}
        missing = {s.field for s in self._specs} - set(field_values)
        if missing:
            raise ValueError(f"no value for parameter field(s) {sorted(missing)}")
        self._values: dict[str, int | float] = {}
        for s in self._specs:
            self._values[s.name] = stored_value(float(field_values[s.field]) * s.scale, s.param_type)

    @classmethod
    def from_config(cls, cfg: SimArduPilotConfig, system_id: int) -> "ArduParamStore":
        values = {row.field: getattr(cfg, row.field) for row in ROWS if row.field != THIS_MAV_FIELD}
        values[THIS_MAV_FIELD] = system_id
        return cls(cfg.parameter_names, values)

    @property
    def count(self) -> int:
        return len(self._specs)

    def spec(self, name: str) -> ParamSpec | None:
        i = self._index.get(name)
        return None if i is None else self._specs[i]

    def index(self, name: str) -> int:
        return self._index[name]

    def at(self, index: int) -> ParamSpec | None:
        return self._specs[index] if 0 <= index < len(self._specs) else None

    def get(self, name: str) -> int | float:
        """The value as reported, in the parameter's own unit and type."""
        return self._values[name]

    def field(self, field: str) -> float:
        """The value of a ``sim.ardupilot`` field, in the field's unit (what the autopilot computes with)."""
        spec = self._by_field[field]
        return self._values[spec.name] / spec.scale

    def set_float(self, name: str, value: float) -> bool:
        """A PARAM_SET's float written into the parameter (False: ignored, as ArduPilot ignores NaN and infinity)."""
        if not math.isfinite(value):
            return False
        spec = self._specs[self._index[name]]
        self._values[name] = stored_value(value, spec.param_type)
        return True

    def add_script_param(self, name: str, default: float) -> bool:
        """A scripting parameter (param:add_param: an AP_Float in the script's table), reported after the table's
        others; False when the name exists already."""
        if name in self._index:
            return False
        spec = ParamSpec(name, REAL32, SCRIPT_FIELD_PREFIX + name, 1.0)
        self._specs = self._specs + (spec,)
        self._index[name] = len(self._specs) - 1
        self._by_field[spec.field] = spec
        self._values[name] = stored_value(default, REAL32)
        return True

    def set_field(self, field: str, value: float) -> None:
        """The autopilot's own change of a parameter (MOT_THST_HOVER learned in flight)."""
        spec = self._by_field[field]
        self._values[spec.name] = stored_value(value * spec.scale, spec.param_type)


__all__ = ["ArduParamStore", "ParamSpec", "ParamRow", "ROWS", "NAME_SETS", "INT8", "INT16", "INT32", "REAL32",
           "specs_for", "stored_value", "float32"]
