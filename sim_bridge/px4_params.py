"""The simulated PX4's parameters: names, MAVLink types, values, and checked changes.

One table maps each PX4 parameter to its ``sim.autopilot`` config field; the
range a PARAM_SET may give is that field's declared range (one declaration).
Indices follow the names in sorted order, as ``param_index`` in PARAM_VALUE.
The wire encoding is not done here (see ``sim_bridge.param_encoding`` and the
vehicle link); values are plain ints and floats.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Mapping

from sim_bridge.config import SimAutopilotConfig
from sim_bridge.param_encoding import MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

#: PX4 name -> sim.autopilot field. Enums and bitmasks are INT32 in PX4, the rest REAL32.
_FIELDS = {
    "COM_DISARM_LAND": "com_disarm_land_s",
    "COM_DISARM_PRFLT": "com_disarm_prflt_s",
    "COM_OBL_RC_ACT": "com_obl_rc_act",
    "COM_OF_LOSS_T": "com_of_loss_t_s",
    "COM_RC_IN_MODE": "com_rc_in_mode",
    "EKF2_EV_CTRL": "ekf2_ev_ctrl",
    "MC_PITCHRATE_MAX": "mc_pitchrate_max_degps",
    "MC_ROLLRATE_MAX": "mc_rollrate_max_degps",
    "MC_YAWRATE_MAX": "mc_yawrate_max_degps",
}


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: PX4 name, MAV_PARAM_TYPE, allowed range, unit and the config field it comes from."""

    name: str
    field: str
    param_type: int
    lo: float
    hi: float
    unit: str

    @property
    def is_int(self) -> bool:
        return self.param_type == MAV_PARAM_TYPE_INT32


def _specs() -> tuple[ParamSpec, ...]:
    fields = {f.name: f for f in dataclasses.fields(SimAutopilotConfig)}
    out = []
    for name in sorted(_FIELDS):
        f = fields[_FIELDS[name]]
        ptype = MAV_PARAM_TYPE_INT32 if f.type in (int, "int") else MAV_PARAM_TYPE_REAL32
        out.append(ParamSpec(name, f.name, ptype, float(f.metadata["lo"]), float(f.metadata["hi"]),
                             f.metadata.get("unit", "")))
    return tuple(out)


SPECS: tuple[ParamSpec, ...] = _specs()
_BY_NAME = {s.name: i for i, s in enumerate(SPECS)}


class ParamStore:
    """The live parameter values (PARAM_SET changes them; the config file is not touched)."""

    def __init__(self, values: Mapping[str, int | float]) -> None:
        missing = set(_BY_NAME) - set(values)
        if missing:
            raise ValueError(f"no value for parameter(s) {sorted(missing)}")
        self._values: dict[str, int | float] = {}
        for name, value in values.items():
            err = self.set(name, value)
            if err:
                raise ValueError(err)

    @classmethod
    def from_config(cls, cfg: SimAutopilotConfig) -> "ParamStore":
        return cls({s.name: getattr(cfg, s.field) for s in SPECS})

    @property
    def count(self) -> int:
        return len(SPECS)

    @staticmethod
    def spec(name: str) -> ParamSpec | None:
        i = _BY_NAME.get(name)
        return None if i is None else SPECS[i]

    @staticmethod
    def index(name: str) -> int:
        return _BY_NAME[name]

    @staticmethod
    def at(index: int) -> ParamSpec | None:
        return SPECS[index] if 0 <= index < len(SPECS) else None

    def get(self, name: str) -> int | float:
        return self._values[name]

    def set(self, name: str, value: int | float) -> str | None:
        """Change a value; returns why it was refused (None when set)."""
        spec = self.spec(name)
        if spec is None:
            return f"unknown parameter {name!r}"
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            return f"{name}: value must be a finite number, got {value!r}"
        if spec.is_int and not float(value).is_integer():
            return f"{name}: value must be a whole number, got {value!r}"
        if not spec.lo <= value <= spec.hi:
            return f"{name}: {value:g} outside [{spec.lo:g}, {spec.hi:g}]"
        self._values[name] = int(value) if spec.is_int else float(value)
        return None


__all__ = ["ParamSpec", "ParamStore", "SPECS"]
