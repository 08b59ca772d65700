"""A scripted ArduPilot Copter: the peer a GCS sees, written from ArduPilot's documented behaviour, not from gcs.io.

HEARTBEAT autopilot 3 with the mode number as custom_mode, COMMAND_ACKs, "PreArm:" STATUSTEXTs before a
refused arm, PARAM_VALUE integers as plain floats.
"""

from __future__ import annotations

import os
import threading
from typing import Any

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m2  # noqa: E402

from gcs.io import ardupilot  # noqa: E402

REAL32 = m2.MAV_PARAM_TYPE_REAL32


class ScriptedCopter:
    """An ArduCopter as a GCS sees it, on a pymavlink connection: heartbeats with its mode number, modes by
    MAV_CMD_DO_SET_MODE (GUIDED_NOGPS, LAND; others FAILED), arming refused with "PreArm:" texts while
    ``prearm`` holds reasons, MAV_CMD_SET_MESSAGE_INTERVAL accepted, parameters answered and set as plain
    floats (a C cast)."""

    SETTABLE_MODES = (ardupilot.MODE_STABILIZE, ardupilot.MODE_GUIDED_NOGPS, ardupilot.MODE_LAND)

    def __init__(self, url: str, autopilot: int = m2.MAV_AUTOPILOT_ARDUPILOTMEGA) -> None:
        self.conn = mavutil.mavlink_connection(url, source_system=1, source_component=1, dialect="common")
        self.autopilot = autopilot
        self.mode = ardupilot.MODE_STABILIZE
        self.armed = False
        self.prearm: list[str] = []
        self.params: dict[str, tuple[float, int]] = {}
        self.got: list[Any] = []
        self._lock = threading.Lock()

    def heartbeat(self, mode: int | None = None) -> None:
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_STABILIZE_ENABLED \
            | (m2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.conn.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, self.autopilot, base,
                                     self.mode if mode is None else mode, m2.MAV_STATE_STANDBY)

    def text(self, text: str, severity: int = m2.MAV_SEVERITY_CRITICAL) -> None:
        self.conn.mav.statustext_send(severity, text.encode())

    def param(self, name: str) -> None:
        value, ptype = self.params[name]
        names = sorted(self.params)
        self.conn.mav.param_value_send(name.encode(), float(value), ptype, len(names), names.index(name))

    def pump(self) -> None:
        while (m := self.conn.recv_match(blocking=False)) is not None:
            if m.get_type() == "BAD_DATA":
                continue
            with self._lock:
                self.got.append(m)
            if m.get_type() == "COMMAND_LONG":
                self._command(m)
            elif m.get_type() == "PARAM_REQUEST_READ" and m.param_id in self.params:
                self.param(m.param_id)
            elif m.get_type() == "PARAM_SET" and m.param_id in self.params:
                ptype = self.params[m.param_id][1]
                if ptype == REAL32 or float(m.param_value).is_integer():
                    self.params[m.param_id] = (m.param_value if ptype == REAL32 else int(m.param_value), ptype)
                self.param(m.param_id)

    def _command(self, m: Any) -> None:
        result = m2.MAV_RESULT_ACCEPTED
        if m.command == m2.MAV_CMD_DO_SET_MODE:
            if int(m.param1) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and int(m.param2) in self.SETTABLE_MODES:
                self.mode = int(m.param2)
            else:
                result = m2.MAV_RESULT_FAILED
        elif m.command == m2.MAV_CMD_COMPONENT_ARM_DISARM and m.param1 == 1.0:
            for reason in self.prearm:
                self.text(f"PreArm: {reason}")
            if self.prearm:
                result = m2.MAV_RESULT_FAILED
            else:
                self.armed = True
        elif m.command == m2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = False
        self.conn.mav.command_ack_send(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self.heartbeat()

    def of_type(self, mtype: str) -> list[Any]:
        with self._lock:
            return [m for m in self.got if m.get_type() == mtype]

    def close(self) -> None:
        self.conn.close()
