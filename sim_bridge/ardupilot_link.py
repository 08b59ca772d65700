"""The simulated ArduPilot Copter's MAVLink endpoint: ArduPilot's wire habits over the shared endpoint.

Sockets, decoding, signing, counters and frame conversions are the PX4
endpoint's (:class:`~sim_bridge.vehicle_link.VehicleLink`); what differs is
said here, from ArduPilot's source:

- HEARTBEAT: MAV_TYPE_QUADROTOR, MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode the
  mode number (GCS_Copter::custom_mode); base_mode STABILIZE_ENABLED |
  MANUAL_INPUT_ENABLED | CUSTOM_MODE_ENABLED, GUIDED_ENABLED while the
  position controller runs, SAFETY_ARMED when armed
  (GCS_MAVLINK_Copter::base_mode); system_status CRITICAL in a failsafe,
  STANDBY landed, ACTIVE flying (vehicle_system_status). A HEARTBEAT follows
  every accepted mode change (Copter::set_mode sends MSG_HEARTBEAT).
- Telemetry: a Copter's stream rates default to 0 (GCS_MAVLink_Parameters.cpp,
  AP_MAV_DEFAULT_STREAM_RATE_* for Copter), so only HEARTBEAT (1 Hz) goes out
  until asked. REQUEST_DATA_STREAM (GCS_MAVLINK::handle_request_data_stream;
  start_stop 0 stops, 1 starts at req_message_rate; MAV_DATA_STREAM_ALL sets
  every stream) sets a stream's messages: POSITION gives LOCAL_POSITION_NED,
  EXTRA1 ATTITUDE (the other messages of those streams are not simulated).
  MAV_CMD_SET_MESSAGE_INTERVAL (set_message_interval: param2 in us, -1 stops, 0
  is the default rate, below 1 ms is 1 ms) sets one message; the simulator
  has HEARTBEAT, ATTITUDE, ATTITUDE_QUATERNION, LOCAL_POSITION_NED and
  ATTITUDE_TARGET, and answers FAILED for others, as ArduPilot does for a
  message id it has no message for. LOCAL_POSITION_NED needs a position.
  ATTITUDE_TARGET is the attitude controller's target, type_mask 0, thrust the
  throttle before angle boost (GCS_MAVLINK_Copter::send_attitude_target).
- Commands (COMMAND_LONG, every reply a COMMAND_ACK): arm/disarm, DO_SET_MODE
  (param1 base mode, param2 custom mode), NAV_LAND, NAV_RETURN_TO_LAUNCH,
  RUN_PREARM_CHECKS, SET_MESSAGE_INTERVAL, REQUEST_MESSAGE (AUTOPILOT_VERSION,
  or one of the simulated messages once; else FAILED) and
  REQUEST_AUTOPILOT_CAPABILITIES (param1 must be 1). Others UNSUPPORTED.
- SET_MODE (the message) is acknowledged with a COMMAND_ACK whose command is
  11, SET_MODE's message id (GCS_MAVLINK::handle_set_mode).
- Parameters as plain floats (GCS_Param.cpp): PARAM_VALUE carries the value as a
  float and the parameter's own MAV_PARAM_TYPE; a read by name is answered with
  param_index -1 (65535 on the wire), as is a PARAM_SET; an unknown name, or a
  PARAM_SET's NaN, gets no answer. AUTOPILOT_VERSION says PARAM_ENCODE_C_CAST.
- HEARTBEATs from the ground station feed the GCS failsafe (its SYSID_MYGCS).
- Scripting: with SCR_ENABLE 1 at boot the shipped ardupilot/scripts/gcs_link_stop.lua runs on the
  vehicle (:mod:`sim_bridge.ardupilot_scripting`); every SET_ATTITUDE_TARGET received is offered to its
  MAVLink queue before the vehicle's own handler, as GCS_MAVLINK::packetReceived does.
"""

from __future__ import annotations

import math

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from sim_bridge.ardupilot import ArduCopter
from sim_bridge.ardupilot_scripting import LINK_STOP_SCRIPT, LuaScript
from sim_bridge.autopilot import MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND, \
    MAV_CMD_NAV_RETURN_TO_LAUNCH, MavResult, Reply
from sim_bridge.ardupilot_params import float32
from sim_bridge.param_encoding import param_id
from sim_bridge.quad import QuadState
from sim_bridge.sim_frames import (R_ned_frd, euler_rpy, frd_from_flu, matrix_from_quat_xyzw, ned_from_arena,
                                   quat_wxyz_from_matrix)
from sim_bridge.vehicle_link import MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES, MAV_CMD_REQUEST_MESSAGE, \
    MSG_ID_AUTOPILOT_VERSION, VehicleLink

MAV_CMD_SET_MESSAGE_INTERVAL = 511
MAV_CMD_RUN_PREARM_CHECKS = 401
MSG_ID_HEARTBEAT, MSG_ID_SET_MODE = 0, 11
MSG_ID_ATTITUDE, MSG_ID_ATTITUDE_QUATERNION, MSG_ID_LOCAL_POSITION_NED, MSG_ID_ATTITUDE_TARGET = 30, 31, 32, 83
MSG_ID_SET_ATTITUDE_TARGET = 82
SIMULATED_MESSAGES = (MSG_ID_HEARTBEAT, MSG_ID_ATTITUDE, MSG_ID_ATTITUDE_QUATERNION, MSG_ID_LOCAL_POSITION_NED,
                      MSG_ID_ATTITUDE_TARGET)
DEFAULT_INTERVAL_S = {MSG_ID_HEARTBEAT: 1.0}
"""A message's interval at boot and after SET_MESSAGE_INTERVAL 0: only HEARTBEAT streams (the rest: None)."""
STREAM_MESSAGES = {mavlink2.MAV_DATA_STREAM_POSITION: (MSG_ID_LOCAL_POSITION_NED,),
                   mavlink2.MAV_DATA_STREAM_EXTRA1: (MSG_ID_ATTITUDE,)}
"""REQUEST_DATA_STREAM stream -> the simulated messages it carries (GCS_MAVLink_Parameters.cpp's stream lists)."""
MIN_INTERVAL_S = 0.001
MAX_INTERVAL_S = 60.0
CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
FIRMWARE_VERSION_TYPE_OFFICIAL = 255
NO_INDEX = -1
"""param_index of a reply to a read by name or to a PARAM_SET."""


def flight_sw_version(name_set: str) -> int:
    """AUTOPILOT_VERSION.flight_sw_version: major, minor, patch, type in the bytes from the top."""
    major, minor = (int(x) for x in name_set.lstrip("v").split("."))
    return (major << 24) | (minor << 16) | FIRMWARE_VERSION_TYPE_OFFICIAL


class ArduPilotLink(VehicleLink):
    """MAVLink endpoint of the simulated ArduPilot Copter. Time is always an argument."""

    autopilot: ArduCopter

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._interval_s: dict[int, float | None] = {m: DEFAULT_INTERVAL_S.get(m) for m in SIMULATED_MESSAGES}
        self._due_s: dict[int, float] = dict.fromkeys(SIMULATED_MESSAGES, 0.0)
        self._heartbeat_now = False
        """A mode change was accepted: a HEARTBEAT goes out at the next telemetry tick."""
        self._last_mode_change_ok = False
        if int(self.autopilot.parameters.field("scr_enable")) and self.autopilot.scripting is None:
            self.autopilot.scripting = LuaScript.load(self.autopilot, LINK_STOP_SCRIPT, self.ned_from_arena)

    # ---------------------------------------------------------------- sending

    def _heartbeat(self) -> object:
        ap = self.autopilot
        base = (mavlink2.MAV_MODE_FLAG_STABILIZE_ENABLED | mavlink2.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
                | mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)
        if ap.navigating:
            base |= mavlink2.MAV_MODE_FLAG_GUIDED_ENABLED
        if ap.armed:
            base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
        if ap.in_failsafe:
            status = mavlink2.MAV_STATE_CRITICAL
        else:
            status = mavlink2.MAV_STATE_STANDBY if ap.land_complete else mavlink2.MAV_STATE_ACTIVE
        return self._tx.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_ARDUPILOTMEGA, base,
                                         ap.custom_mode, status)

    def send_telemetry(self, now_s: float, s: QuadState) -> None:
        """The messages whose interval is due (HEARTBEAT at 1 Hz, the rest as asked)."""
        due = [m for m in SIMULATED_MESSAGES if self._interval_s[m] is not None and now_s >= self._due_s[m] - 1e-9]
        if self._heartbeat_now and MSG_ID_HEARTBEAT not in due:
            due.insert(0, MSG_ID_HEARTBEAT)
        self._heartbeat_now = False
        for m in due:
            interval = self._interval_s[m]
            if interval is not None:
                self._due_s[m] = max(self._due_s[m] + interval, now_s)
            self._send_message(m, now_s, s)

    def _send_message(self, msg_id: int, now_s: float, s: QuadState, addr=None) -> bool:
        """One simulated message now (False: this one cannot be sent now, e.g. no position)."""
        ms = self._ms(now_s)
        if msg_id == MSG_ID_HEARTBEAT:
            self._send(self._heartbeat(), addr)
        elif msg_id in (MSG_ID_ATTITUDE, MSG_ID_ATTITUDE_QUATERNION):
            R = R_ned_frd(s.R_arena_flu, self._ned_from_arena)
            w_frd = frd_from_flu(s.rates_flu_radps)
            if msg_id == MSG_ID_ATTITUDE:
                self._send(self._tx.attitude_encode(ms, *euler_rpy(R), *w_frd), addr)
            else:
                self._send(self._tx.attitude_quaternion_encode(ms, *quat_wxyz_from_matrix(R), *w_frd), addr)
        elif msg_id == MSG_ID_LOCAL_POSITION_NED:
            if not self.autopilot.position_estimate:
                return False
            p = ned_from_arena(s.position_m, self._ned_from_arena)
            v = ned_from_arena(s.velocity_mps, self._ned_from_arena)
            self._send(self._tx.local_position_ned_encode(ms, *p, *v), addr)
        else:
            R_target, rates_flu = self.autopilot.controller_target()
            q = list(quat_wxyz_from_matrix(R_ned_frd(R_target, self._ned_from_arena)))
            self._send(self._tx.attitude_target_encode(ms, 0, q, *frd_from_flu(rates_flu),
                                                       float(self.autopilot.throttle_in)), addr)
        return True

    def _send_autopilot_version(self, addr) -> None:
        sw = flight_sw_version(self.autopilot.parameters.name_set)
        self._send(self._tx.autopilot_version_encode(CAPABILITIES, sw, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                     self.system_id), addr)

    # ---------------------------------------------------------------- receiving

    def _routes(self) -> dict:
        routes = super()._routes()
        routes["REQUEST_DATA_STREAM"] = self._on_request_data_stream
        return routes

    def _on_heartbeat(self, now_s: float, msg, addr, vehicle: QuadState) -> None:
        self.autopilot.gcs_heartbeat(now_s, msg.get_srcSystem())

    def _on_command_long(self, now_s: float, msg, addr, vehicle: QuadState) -> None:
        super()._on_command_long(now_s, msg, addr, vehicle)
        self._heartbeat_after_mode_change(msg.command)

    def _heartbeat_after_mode_change(self, command: int) -> None:
        if command in (MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH, MSG_ID_SET_MODE) \
                and self._last_mode_change_ok:
            self._heartbeat_now = True

    def _on_set_attitude_target(self, now_s: float, msg, addr, vehicle: QuadState) -> None:
        if self.autopilot.scripting is not None:  # packetReceived: the scripts' copy before the vehicle's handler
            self.autopilot.scripting.on_message(MSG_ID_SET_ATTITUDE_TARGET, bytes(msg.get_msgbuf()), now_s)
        q = [float(x) for x in msg.q]
        R_target = None
        if all(math.isfinite(x) for x in q) and abs(math.sqrt(sum(x * x for x in q)) - 1.0) <= 1e-3:
            R_ned = np.array(matrix_from_quat_xyzw((q[1], q[2], q[3], q[0])))
            F = np.diag([1.0, -1.0, -1.0])
            R_target = self.ned_from_arena.T @ R_ned @ F  # R_ned_frd = N R_arena_flu F
        reply = self.autopilot.set_attitude_target(now_s, int(msg.type_mask), R_target, self._rates_flu(msg),
                                                   float(msg.thrust))
        self._count_setpoint(now_s, reply, addr)

    def _on_set_mode(self, now_s: float, msg, addr, vehicle: QuadState) -> None:
        reply = self.autopilot.set_mode(now_s, float(msg.base_mode), float(msg.custom_mode), vehicle)
        self._last_mode_change_ok = reply.accepted
        self._ack(MSG_ID_SET_MODE, reply, msg, addr)
        self._send_texts(now_s, reply.texts, addr)
        self._heartbeat_after_mode_change(MSG_ID_SET_MODE)

    def _on_request_data_stream(self, now_s: float, msg, addr, vehicle: QuadState) -> None:
        if int(msg.start_stop) not in (0, 1):
            return
        rate_hz = float(msg.req_message_rate) if int(msg.start_stop) == 1 else 0.0
        stream = int(msg.req_stream_id)
        streams = STREAM_MESSAGES.values() if stream == mavlink2.MAV_DATA_STREAM_ALL \
            else [STREAM_MESSAGES.get(stream, ())]
        for ids in streams:
            for m in ids:
                self._set_interval(m, 1.0 / rate_hz if rate_hz > 0.0 else None, now_s)

    def _set_interval(self, msg_id: int, interval_s: float | None, now_s: float) -> None:
        self._interval_s[msg_id] = interval_s
        self._due_s[msg_id] = now_s

    def _command(self, now_s: float, msg, vehicle: QuadState) -> Reply:
        ap = self.autopilot
        cmd = msg.command
        self._last_mode_change_ok = False
        if cmd == MAV_CMD_COMPONENT_ARM_DISARM:
            return ap.arm_disarm(now_s, float(msg.param1), float(msg.param2), vehicle)
        if cmd in (MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND, MAV_CMD_NAV_RETURN_TO_LAUNCH):
            if cmd == MAV_CMD_DO_SET_MODE:
                reply = ap.set_mode(now_s, float(msg.param1), float(msg.param2), vehicle)
            elif cmd == MAV_CMD_NAV_LAND:
                reply = ap.land(now_s, vehicle)
            else:
                reply = ap.return_to_launch(now_s, vehicle)
            self._last_mode_change_ok = reply.accepted
            return reply
        if cmd == MAV_CMD_RUN_PREARM_CHECKS:
            return ap.run_prearm_checks(now_s)
        if cmd == MAV_CMD_SET_MESSAGE_INTERVAL:
            return self._set_message_interval(now_s, msg.param1, msg.param2)
        if cmd == MAV_CMD_REQUEST_MESSAGE:
            return self._request_message(now_s, msg.param1, vehicle)
        if cmd == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES:
            ok = math.isfinite(msg.param1) and msg.param1 == 1.0
            return Reply(MavResult.ACCEPTED if ok else MavResult.FAILED, accepted=ok)
        return Reply(MavResult.UNSUPPORTED)

    def _set_message_interval(self, now_s: float, param1: float, param2: float) -> Reply:
        if not (math.isfinite(param1) and math.isfinite(param2)) or int(param1) not in SIMULATED_MESSAGES:
            return Reply(MavResult.FAILED)
        msg_id, interval_us = int(param1), int(param2)
        if interval_us == 0:
            interval: float | None = DEFAULT_INTERVAL_S.get(msg_id)
        elif interval_us == -1:
            interval = None
        elif interval_us < 0:
            return Reply(MavResult.FAILED)
        else:
            interval = min(max(interval_us * 1e-6, MIN_INTERVAL_S), MAX_INTERVAL_S)
        self._set_interval(msg_id, interval, now_s)
        return Reply(MavResult.ACCEPTED, accepted=True)

    def _request_message(self, now_s: float, param1: float, vehicle: QuadState) -> Reply:
        """MAV_CMD_REQUEST_MESSAGE: AUTOPILOT_VERSION is sent after the ACK (by _on_command_long); a simulated
        message at the next telemetry tick."""
        if not math.isfinite(param1):
            return Reply(MavResult.FAILED)
        msg_id = int(param1)
        if msg_id == MSG_ID_AUTOPILOT_VERSION:
            return Reply(MavResult.ACCEPTED, accepted=True)
        if msg_id not in SIMULATED_MESSAGES or not self._send_message(msg_id, now_s, vehicle):
            return Reply(MavResult.FAILED)
        return Reply(MavResult.ACCEPTED, accepted=True)

    # ---------------------------------------------------------------- parameters

    def _param_message(self, now_s: float, kind: str, msg, addr) -> None:
        """PARAM_REQUEST_LIST (every parameter, by index), PARAM_REQUEST_READ, PARAM_SET; unknown names: silence."""
        store = self.autopilot.parameters
        self._c["param_requests"] += 1
        if kind == "PARAM_REQUEST_LIST":
            for i in range(store.count):
                self._send_param(store.at(i).name, i, addr)
            return
        if kind == "PARAM_REQUEST_READ" and int(msg.param_index) != NO_INDEX:
            spec = store.at(int(msg.param_index))
            if spec is not None:
                self._send_param(spec.name, int(msg.param_index), addr)
            return
        name = str(msg.param_id)
        if store.spec(name) is None:
            return
        if kind == "PARAM_SET":
            if not store.set_float(name, float(msg.param_value)):
                self._c["param_sets_refused"] += 1
                return
            self._c["params_set"] += 1
        self._send_param(name, NO_INDEX, addr)

    def _send_param(self, name: str, index: int, addr) -> None:
        store = self.autopilot.parameters
        spec = store.spec(name)
        assert spec is not None
        self._send(self._tx.param_value_encode(param_id(name), float32(float(store.get(name))), spec.param_type,
                                               store.count, index & 0xFFFF), addr)


__all__ = ["ArduPilotLink", "SIMULATED_MESSAGES", "STREAM_MESSAGES", "flight_sw_version"]
