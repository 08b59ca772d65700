"""ArduPilot's Lua scripting, as far as the shipped scripts use it: the real script runs on the simulated Copter.

ArduPilot runs a script in Lua 5.3 (libraries/AP_Scripting/lua, LUA_VERSION_NUM 503): the file's chunk runs
once at boot and returns a function and a delay [ms]; the scheduler calls the function after the delay and
again after each delay it returns (AP_Scripting's lua_scripts::run_next_script); returning nothing ends the
script. Here the same script runs in Lua 5.3 through ``lupa`` against the simulated Copter
(:class:`sim_bridge.ardupilot.ArduCopter`), with only the bindings the shipped scripts call (each one as
libraries/AP_Scripting/docs/docs.lua documents it; any other binding is absent, so a script that calls
one fails loudly):

- ``millis()``: the autopilot's clock [ms] as a uint32_t_ud (only ``:tofloat()`` and ``:toint()``).
- ``param:add_table(key, prefix, n)``, ``param:add_param(key, index, name, default)``: scripting parameters
  (floats, reported over MAVLink like any other; AP_Scripting's parameter tables); ``param:get(name)``:
  any parameter's value, nil when there is none.
- ``mavlink:init(depth, n)``, ``mavlink:register_rx_msgid(id)``, ``mavlink:receive_chan()``: a copy of every
  message of a registered id, pushed when the vehicle receives it (AP_Scripting::handle_message, from
  GCS_MAVLINK::packetReceived, before the vehicle's own handler); a full queue drops the new message
  (ObjectBuffer::push); ``receive_chan`` returns the message bytes, the channel and the receive time
  (uint32_t_ud [ms]), or nothing.
- ``vehicle:get_mode()``, ``vehicle:set_mode(n)`` (Copter::set_mode, its refusals included),
  ``vehicle:get_likely_flying()``, ``vehicle:set_target_angle_and_climbrate(roll, pitch, yaw [deg],
  climb [m/s], use_yaw_rate, yaw_rate)`` (Copter::set_target_angle_and_climbrate: false outside the guided
  modes, else ModeGuided::set_angle with the Euler angles' quaternion and a climb rate), ``arming:is_armed()``.
- ``ahrs:get_velocity_NED()`` (nil without a position estimate: ``sim.ardupilot.position_estimate``),
  ``ahrs:get_yaw()`` [rad].
- ``gcs:send_text(severity, text)``: a STATUSTEXT.

Simplified: the script runs in the autopilot's tick when due (ArduPilot runs it in its own thread), and
its instruction budget (SCR_VM_I_COUNT) is not counted. A Lua error stops the flight with the script's
traceback (ArduPilot would stop the script and say so): a fault in the shipped script must not pass
unseen in a campaign.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from gcs.config import shipped_dir
from sim_bridge.autopilot import Severity, Text
from sim_bridge.quad import QuadState
from sim_bridge.sim_frames import R_ned_frd

if TYPE_CHECKING:
    from sim_bridge.ardupilot import ArduCopter

SCRIPTS_DIR = shipped_dir("ardupilot_scripts", "ardupilot/scripts")
"""The repository's ArduPilot scripts (what a user copies to the SD card's APM/scripts/), shipped in the
wheel as gcs/ardupilot_scripts."""
LINK_STOP_SCRIPT = SCRIPTS_DIR / "gcs_link_stop.lua"
"""The on-vehicle stop when our setpoints stop (docs/ardupilot.md)."""
MAX_QUEUE_DEPTH = 25
"""mavlink:init holds the queue depth and the number of ids to 0..25 (lua_mavlink_init)."""

_GLUE = r"""
local py = ...
local U32 = {}
U32.__index = U32
function U32:tofloat() return self.v + 0.0 end
function U32:toint() return self.v end
local function u32(ms) return setmetatable({v = ms}, U32) end
local V3 = {}
V3.__index = V3
function V3:x() return self[1] end
function V3:y() return self[2] end
function V3:z() return self[3] end
function millis() return u32(py.millis()) end
param = {}
function param:add_table(key, prefix, n) return py.add_table(key, prefix, n) end
function param:add_param(key, index, name, default) return py.add_param(key, index, name, default) end
function param:get(name) return py.param_get(name) end
mavlink = {}
function mavlink:init(depth, n) py.mavlink_init(depth, n) end
function mavlink:register_rx_msgid(id) return py.register_rx(id) end
function mavlink:receive_chan()
  local m = py.receive()
  if m == nil then return end
  return m[1], m[2], u32(m[3])
end
vehicle = {}
function vehicle:get_mode() return py.get_mode() end
function vehicle:set_mode(n) return py.set_mode(n) end
function vehicle:get_likely_flying() return py.likely_flying() end
function vehicle:set_target_angle_and_climbrate(roll, pitch, yaw, climb, use_yaw_rate, yaw_rate)
  return py.angle_target(roll, pitch, yaw, climb)
end
arming = {}
function arming:is_armed() return py.armed() end
ahrs = {}
function ahrs:get_velocity_NED()
  local v = py.velocity_ned()
  if v == nil then return nil end
  return setmetatable({v[1], v[2], v[3]}, V3)
end
function ahrs:get_yaw() return py.yaw() end
gcs = {}
function gcs:send_text(severity, text) py.send_text(severity, text) end
"""


def _euler_frd(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """Quaternion::from_euler's rotation (NED from FRD: yaw, then pitch, then roll) [rad]."""
    cr, sr, cp, sp, cy, sy = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw), \
        math.sin(yaw)
    return np.array([[cp * cy, sr * sp * cy - cr * sy, cr * sp * cy + sr * sy],
                     [cp * sy, sr * sp * sy + cr * cy, cr * sp * sy - sr * cy],
                     [-sp, sr * cp, cr * cp]])


class ScriptError(RuntimeError):
    """A shipped script failed (a Lua error, or a call the bindings do not have)."""


class LuaScript:
    """One ArduPilot Lua script running on one simulated Copter. Time is always an argument."""

    def __init__(self, copter: "ArduCopter", source: str, name: str, ned_from_arena: np.ndarray,
                 now_s: float = 0.0, vehicle: QuadState | None = None) -> None:
        """Run the script's chunk now (at boot: ``vehicle`` None, so a chunk that reads the vehicle fails)."""
        self.copter = copter
        self.name = name
        self._N = np.asarray(ned_from_arena, dtype=float)
        self._now_s = now_s
        self._vehicle: QuadState | None = vehicle
        self._texts: list[Text] = []
        self._tables: dict[int, tuple[str, int]] = {}
        self._rx_ids: set[int] = set()
        self._rx_depth = 0
        self._rx: list[tuple[bytes, int, int]] = []
        self.rx_dropped = 0
        """Messages dropped because the script's queue was full."""
        self.runs = 0
        try:
            from lupa import lua53  # only a simulator that runs a script needs Lua ([scripting] and [test] extras)
        except ImportError as exc:
            raise ScriptError(f"{name}: sim.ardupilot.scr_enable 1 runs Lua scripts through lupa, which is not "
                              f"installed (pip install -e '.[scripting]', or pip install lupa)") from exc
        self._lua = lua53.LuaRuntime(unpack_returned_tuples=True, register_eval=False, register_builtins=False)
        self._lua.execute(_GLUE, self._bindings())
        chunk = self._lua.eval("function(src, name) return assert(load(src, '@' .. name)) end")(source, name)
        self._fn, self._due_s = self._scheduled(self._call(chunk), now_s)

    @classmethod
    def load(cls, copter: "ArduCopter", path: Path, ned_from_arena: np.ndarray, now_s: float = 0.0,
             vehicle: QuadState | None = None) -> "LuaScript":
        return cls(copter, path.read_text(encoding="utf-8"), path.name, ned_from_arena, now_s, vehicle)

    # ---------------------------------------------------------------- running

    @property
    def running(self) -> bool:
        return self._fn is not None

    def run_due(self, now_s: float, vehicle: QuadState) -> tuple[Text, ...]:
        """Call the script's function if its delay has passed; what it said."""
        if self._fn is None or now_s < self._due_s - 1e-9:
            return ()
        self._now_s, self._vehicle = now_s, vehicle
        self.runs += 1
        self._fn, self._due_s = self._scheduled(self._call(self._fn), now_s)
        return self.take_texts()

    def take_texts(self) -> tuple[Text, ...]:
        out, self._texts = tuple(self._texts), []
        return out

    def _call(self, fn) -> tuple:
        try:
            out = fn()
        except Exception as exc:  # a Lua error: the flight stops with it (see the module docstring)
            raise ScriptError(f"{self.name}: {exc}") from exc
        return out if isinstance(out, tuple) else (out,)

    def _scheduled(self, returned: tuple, now_s: float):
        """(function, due time) from what the script returned: (fn, delay_ms), or nothing (the script ends)."""
        if not returned or returned[0] is None:
            return None, math.inf
        if len(returned) < 2 or not isinstance(returned[1], (int, float)):
            raise ScriptError(f"{self.name}: returned {returned!r}, not a function and a delay [ms]")
        return returned[0], now_s + max(float(returned[1]), 0.0) * 1e-3

    # ---------------------------------------------------------------- MAVLink in

    def on_message(self, msg_id: int, raw: bytes, now_s: float, channel: int = 0) -> None:
        """A message the vehicle received (AP_Scripting::handle_message): queued if its id is registered."""
        if msg_id not in self._rx_ids:
            return
        if len(self._rx) >= self._rx_depth:
            self.rx_dropped += 1
            return
        self._rx.append((raw, channel, self._ms(now_s)))

    # ---------------------------------------------------------------- bindings

    @staticmethod
    def _ms(now_s: float) -> int:
        return int(math.floor(now_s * 1000.0)) & 0xFFFFFFFF

    def _bindings(self):
        t = self._lua.table_from({
            "millis": lambda: self._ms(self._now_s),
            "add_table": self._add_table, "add_param": self._add_param, "param_get": self._param_get,
            "mavlink_init": self._mavlink_init, "register_rx": self._register_rx, "receive": self._receive,
            "get_mode": lambda: int(self.copter.mode), "set_mode": self._set_mode,
            "likely_flying": lambda: bool(self.copter.armed and not self.copter.land_complete),
            "angle_target": self._angle_target, "armed": lambda: bool(self.copter.armed),
            "velocity_ned": self._velocity_ned, "yaw": self._yaw, "send_text": self._send_text,
        })
        return t

    def _add_table(self, key, prefix, n) -> bool:
        if not (isinstance(key, int) and 0 <= key <= 200 and isinstance(n, int) and 1 <= n <= 63
                and isinstance(prefix, str) and prefix):
            return False
        if key in self._tables or any(p == prefix for p, _ in self._tables.values()):
            return False
        self._tables[key] = (prefix, n)
        return True

    def _add_param(self, key, index, name, default) -> bool:
        table = self._tables.get(key)
        if table is None or not (isinstance(index, int) and 1 <= index <= table[1]):
            return False
        full = table[0] + str(name)
        if len(full) > 16 or not isinstance(default, (int, float)):
            return False
        return self.copter.parameters.add_script_param(full, float(default))

    def _param_get(self, name):
        p = self.copter.parameters
        return None if p.spec(str(name)) is None else float(p.get(str(name)))

    def _mavlink_init(self, depth, n) -> None:
        if not (isinstance(depth, int) and isinstance(n, int) and 0 <= depth <= MAX_QUEUE_DEPTH
                and 0 <= n <= MAX_QUEUE_DEPTH):
            raise ValueError(f"mavlink:init({depth!r}, {n!r}): both must be integers 0..{MAX_QUEUE_DEPTH}")
        self._rx_depth = depth

    def _register_rx(self, msg_id) -> bool:
        if msg_id in self._rx_ids:
            return False
        self._rx_ids.add(int(msg_id))
        return True

    def _receive(self):
        if not self._rx:
            return None
        raw, chan, ms = self._rx.pop(0)
        return self._lua.table_from([raw, chan, ms])

    def _set_mode(self, number) -> bool:
        ok, said = self.copter.script_set_mode(self._now_s, int(number), self._state())
        self._texts.extend(said)
        return ok

    def _angle_target(self, roll_deg, pitch_deg, yaw_deg, climb_mps) -> bool:
        R_ned_frd_target = _euler_frd(math.radians(roll_deg), math.radians(pitch_deg), math.radians(yaw_deg))
        R_arena_flu = self._N.T @ R_ned_frd_target @ np.diag([1.0, -1.0, -1.0])
        return self.copter.script_angle_target(self._now_s, R_arena_flu, float(climb_mps))

    def _state(self) -> QuadState:
        if self._vehicle is None:
            raise ScriptError(f"{self.name}: reads the vehicle's state before its first run")
        return self._vehicle

    def _velocity_ned(self):
        if not self.copter.position_estimate:
            return None
        v = self._N @ np.asarray(self._state().velocity_mps, dtype=float)
        return self._lua.table_from([float(v[0]), float(v[1]), float(v[2])])

    def _yaw(self) -> float:
        R = R_ned_frd(self._state().R_arena_flu, self._N)
        return float(math.atan2(R[1][0], R[0][0]))

    def _send_text(self, severity, text) -> None:
        self._texts.append(Text(Severity(int(severity)), str(text)[:50]))


__all__ = ["LINK_STOP_SCRIPT", "LuaScript", "SCRIPTS_DIR", "ScriptError"]
