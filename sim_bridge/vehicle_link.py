"""The simulated vehicle's MAVLink 2 endpoint: the edge between bytes and the autopilot (PX4's habits).

pymavlink's generated codec (``pymavlink.dialects.v20.common.MAVLink``) does
the encoding and decoding over any :class:`~gcs.io.transport.DatagramTransport`.
It sends from its own (by default ephemeral) port to ``sim.link.gcs_address``
like PX4 SITL's offboard link, and once a valid message arrives it talks to
whoever sent it. Frames are converted here, with the simulator's own
conversions (``sim_bridge.sim_frames``, written apart from the controller's):
the autopilot and the physics speak arena/FLU, the wire speaks NED/FRD.

Each received message type has one handler (``_routes``); the ArduPilot
Copter endpoint (``sim_bridge.ardupilot_link``) is this endpoint with
ArduPilot's handlers, telemetry and parameter encoding put in.

Besides setpoints and commands it answers what PX4 answers a GCS: the
PARAM protocol (PARAM_REQUEST_READ by name or index, PARAM_REQUEST_LIST,
PARAM_SET, each answered with PARAM_VALUE; integers encoded bytewise as PX4
does, by ``sim_bridge.param_encoding``), AUTOPILOT_VERSION on request (its capabilities say bytewise), and
the SET_MODE message besides DO_SET_MODE.

Nothing a peer sends may crash it: garbage, truncated or oversized datagrams
are dropped and counted in :class:`LinkCounters`; a PARAM_SET with the wrong
type or a value out of range is refused with a STATUSTEXT and answered with
the value still in force.

Signing (``sim.link.signing_key_file``), as PX4 does with a key: everything it
sends is signed; unsigned, wrongly signed and replayed packets are rejected
(except the allowlisted message ids, ``sim.link.signing_accept_unsigned``),
counted (``counters.signature_rejected``, ``signing.counters`` by reason), kept
in ``rejections`` (the latest :data:`REJECTIONS_KEPT`) and logged (the first of
each reason, then one summary line per :data:`REJECTION_LOG_PERIOD_S`). Only a
verified packet moves the telemetry peer.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from gcs.io.signing import LinkSigning, packet_source, rejection_reason
from gcs.io.transport import Address, DatagramTransport
from gcs.streaming_stats import RecentLog
from sim_bridge.autopilot import (MAV_CMD_COMPONENT_ARM_DISARM, MAV_CMD_DO_SET_MODE, MAV_CMD_NAV_LAND,
                                  MAV_CMD_NAV_RETURN_TO_LAUNCH, TYPE_MASK_BODY_RATES, Autopilot, MavResult, Reply,
                                  Severity, Text)
from sim_bridge.param_encoding import ParamEncodingError, field_float, field_of, param_id, value_from_field
from sim_bridge.quad import QuadState
from sim_bridge.sim_frames import (DEFAULT_NED_FROM_ARENA, R_ned_frd, euler_rpy, flu_from_frd, frd_from_flu,
                                   ned_from_arena, quat_wxyz_from_matrix, rotation)

#: Largest datagram accepted. A MAVLink 2 frame is at most 280 bytes; PX4 packs
#: several in one datagram but never more than an Ethernet MTU's worth.
MAX_DATAGRAM_BYTES = 2048
MAX_DATAGRAMS_PER_POLL = 256
TEXTS_KEPT = 200
REJECTIONS_KEPT = 100
REJECTION_LOG_PERIOD_S = 1.0

log = logging.getLogger(__name__)

#: What AUTOPILOT_VERSION says the sim supports; PX4 reports these among others. The parameter
#: encoding is PX4's: an integer's bytes in the float field (see sim_bridge.param_encoding).
CAPABILITIES = (mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT | mavlink2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET | mavlink2.MAV_PROTOCOL_CAPABILITY_MAVLINK2)
MAV_CMD_REQUEST_MESSAGE = 512
MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES = 520
MSG_ID_AUTOPILOT_VERSION = 148


@dataclass(frozen=True)
class LinkCounters:
    """Traffic since start. Drops: garbage (no valid frame / bad CRC / unknown id),
    truncated (a frame cut short), oversized (datagram above MAX_DATAGRAM_BYTES)."""

    datagrams_received: int = 0
    messages_received: int = 0
    garbage_dropped: int = 0
    truncated_dropped: int = 0
    oversized_dropped: int = 0
    foreign_target_ignored: int = 0
    setpoints_accepted: int = 0
    setpoints_refused: int = 0
    commands_received: int = 0
    param_requests: int = 0
    params_set: int = 0
    param_sets_refused: int = 0
    messages_sent: int = 0
    signature_rejected: int = 0
    """Packets refused by signing (unsigned, bad signature, replay...; see VehicleLink.signing.counters)."""

    @property
    def dropped(self) -> int:
        return self.garbage_dropped + self.truncated_dropped + self.oversized_dropped


@dataclass(frozen=True)
class Rejection:
    """One packet refused by signing: when [s, vehicle clock], why, what it claimed to be, where from."""

    t_s: float
    reason: str
    msg_name: str
    src_system: int
    src_component: int
    address: Address


def parse_address(text: str) -> Address:
    """'host:port' -> (host, port)."""
    host, _, port = text.rpartition(":")
    return host or "127.0.0.1", int(port)


def _asks_for_version(msg) -> bool:
    """MAV_CMD_REQUEST_MESSAGE for AUTOPILOT_VERSION, or the older MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES."""
    return (msg.command == MAV_CMD_REQUEST_AUTOPILOT_CAPABILITIES
            or (msg.command == MAV_CMD_REQUEST_MESSAGE and msg.param1 == MSG_ID_AUTOPILOT_VERSION))


class _Sink:
    """pymavlink wants a file to write to; we collect the bytes instead."""

    def __init__(self) -> None:
        self.data: list[bytes] = []

    def write(self, b: bytes) -> None:
        self.data.append(bytes(b))


class VehicleLink:
    """MAVLink endpoint of the simulated PX4 (and the base of the ArduPilot one). Time is always an argument."""

    def __init__(self, transport: DatagramTransport, autopilot: Autopilot, *, system_id: int = 1,
                 gcs_address: Address = ("127.0.0.1", 14540),
                 ned_from_arena: np.ndarray = np.array(DEFAULT_NED_FROM_ARENA),
                 attitude_rate_hz: float = 100.0, position_rate_hz: float = 50.0,
                 target_rate_hz: float = 50.0, heartbeat_rate_hz: float = 1.0,
                 signing: LinkSigning | None = None) -> None:
        self.transport = transport
        self.autopilot = autopilot
        self.system_id = int(system_id)
        self.component_id = 1
        self.peer: Address = gcs_address
        self._ned_from_arena = rotation(ned_from_arena, "ned_from_arena")
        self.ned_from_arena = np.array(self._ned_from_arena)
        """NED vector = ned_from_arena @ arena vector (validated proper rotation)."""
        self._sink = _Sink()
        self._tx = mavlink2.MAVLink(self._sink, srcSystem=self.system_id, srcComponent=self.component_id)
        self._rx = mavlink2.MAVLink(None, srcSystem=self.system_id, srcComponent=self.component_id)
        self._rx.robust_parsing = True
        self.signing = signing
        """None: signing off (signed packets are accepted unchecked, as by a PX4 without a key)."""
        if signing is not None:
            signing.attach(self._tx)
            signing.attach(self._rx)
        self.rejections: RecentLog = RecentLog(REJECTIONS_KEPT)
        self._rejections_logged: dict[str, int] = {}
        self._rejection_log_s = -math.inf
        self._periods = {"hb": 1.0 / heartbeat_rate_hz, "att": 1.0 / attitude_rate_hz,
                         "pos": 1.0 / position_rate_hz, "tgt": 1.0 / target_rate_hz}
        self._next = dict.fromkeys(self._periods, 0.0)
        self._c = dict.fromkeys(LinkCounters.__dataclass_fields__, 0)
        self.texts_sent: RecentLog = RecentLog(TEXTS_KEPT)
        """The latest STATUSTEXTs sent: (time [s], severity, text) -- for tests and logs."""
        self.on_message: Callable[[object], None] | None = None
        self._handlers = self._routes()

    @property
    def address(self) -> Address:
        return self.transport.address

    @property
    def counters(self) -> LinkCounters:
        return LinkCounters(**self._c)

    # ---------------------------------------------------------------- sending

    def _send(self, msg: object, addr: Address | None = None) -> None:
        self._sink.data.clear()
        self._tx.send(msg)
        for chunk in self._sink.data:
            try:
                self.transport.sendto(chunk, addr or self.peer)
            except OSError:
                pass
        self._c["messages_sent"] += 1

    def send_text(self, now_s: float, severity: int, text: str, addr: Address | None = None) -> None:
        """STATUSTEXT (ASCII, cut to the 50 characters the message holds)."""
        raw = text.encode("ascii", "replace")[:50]
        self.texts_sent.append((now_s, int(severity), raw.decode("ascii")))
        self._send(self._tx.statustext_encode(int(severity), raw), addr)

    def _send_texts(self, now_s: float, texts: tuple[Text, ...], addr: Address | None = None) -> None:
        for t in texts:
            self.send_text(now_s, t.severity, t.text, addr)

    @staticmethod
    def _ms(now_s: float) -> int:
        return int(now_s * 1000.0) & 0xFFFFFFFF

    def send_telemetry(self, now_s: float, s: QuadState) -> None:
        """Whatever telemetry is due at now_s (HEARTBEAT 1 Hz, attitude, position, target)."""
        due = [k for k, t in self._next.items() if now_s >= t - 1e-9]
        if not due:
            return
        for k in due:
            self._next[k] = max(self._next[k] + self._periods[k], now_s)  # no bursts after a stall
        ms = self._ms(now_s)
        ap = self.autopilot
        if "hb" in due:
            base = mavlink2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            if ap.armed:
                base |= mavlink2.MAV_MODE_FLAG_SAFETY_ARMED
            if ap.terminated:
                status = mavlink2.MAV_STATE_FLIGHT_TERMINATION
            elif ap.in_failsafe:
                status = mavlink2.MAV_STATE_CRITICAL
            else:
                status = mavlink2.MAV_STATE_ACTIVE if ap.armed else mavlink2.MAV_STATE_STANDBY
            self._send(self._tx.heartbeat_encode(mavlink2.MAV_TYPE_QUADROTOR, mavlink2.MAV_AUTOPILOT_PX4,
                                                 base, ap.custom_mode, status))
        R = R_ned_frd(s.R_arena_flu, self._ned_from_arena)
        w_frd = frd_from_flu(s.rates_flu_radps)
        q = list(quat_wxyz_from_matrix(R)) if ("att" in due or "tgt" in due) else []
        if "att" in due:
            roll, pitch, yaw = euler_rpy(R)
            self._send(self._tx.attitude_encode(ms, roll, pitch, yaw, *w_frd))
            self._send(self._tx.attitude_quaternion_encode(ms, *q, *w_frd))
        if "pos" in due:
            p = ned_from_arena(s.position_m, self._ned_from_arena)
            v = ned_from_arena(s.velocity_mps, self._ned_from_arena)
            self._send(self._tx.local_position_ned_encode(ms, *p, *v))
        if "tgt" in due:
            sp = ap.setpoint
            if sp is None:
                rates, thrust = (0.0, 0.0, 0.0), 0.0
            else:
                rates, thrust = frd_from_flu(sp.rates_flu_radps), sp.throttle
            self._send(self._tx.attitude_target_encode(ms, TYPE_MASK_BODY_RATES, q, *rates, float(thrust)))

    # ---------------------------------------------------------------- receiving

    def poll(self, now_s: float, vehicle: QuadState) -> int:
        """Read and handle every waiting datagram; returns how many were read."""
        n = 0
        for _ in range(MAX_DATAGRAMS_PER_POLL):
            try:
                item = self.transport.recvfrom()
            except OSError:
                break
            if item is None:
                break
            n += 1
            data, addr = item
            self._c["datagrams_received"] += 1
            if len(data) > MAX_DATAGRAM_BYTES:
                self._c["oversized_dropped"] += 1
                continue
            for msg in self._decode(data, now_s, addr):
                try:
                    self._handle(now_s, msg, addr, vehicle)
                except Exception:  # a malformed field must never stop the vehicle
                    self._c["garbage_dropped"] += 1
        return n

    def _decode(self, data: bytes, now_s: float, addr: Address) -> list:
        """Every valid message in one datagram; anything else is counted and dropped."""
        rx = self._rx
        rx.buf = bytearray()
        rx.buf_index = 0
        rx.expected_length = mavlink2.HEADER_LEN_V1 + 2
        rx.have_prefix_error = False
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:
            self._c["garbage_dropped"] += 1
            return []
        good = [m for m in msgs if m.get_type() != "BAD_DATA"]
        refused = [m for m in msgs if m.get_type() == "BAD_DATA" and rejection_reason(m) is not None]
        for m in refused:
            self._rejected(now_s, m, addr)
        if len(good) + len(refused) != len(msgs) or (not msgs and rx.buf_len() == 0 and data):
            self._c["garbage_dropped"] += 1
        if rx.buf_len() > 0:
            # A frame started but the datagram ended: UDP does not continue it later.
            if rx.buf[rx.buf_index] in (mavlink2.PROTOCOL_MARKER_V1, mavlink2.PROTOCOL_MARKER_V2):
                self._c["truncated_dropped"] += 1
            else:
                self._c["garbage_dropped"] += 1
        return good

    def _rejected(self, now_s: float, bad: object, addr: Address) -> None:
        """Count, keep and log one packet refused by signing (logging is rate-limited: a flood stays readable)."""
        assert self.signing is not None  # only a LinkSigning refuses packets
        self._c["signature_rejected"] += 1
        reason = str(rejection_reason(bad))
        src = packet_source(bad.data)  # type: ignore[attr-defined]
        assert src is not None  # it passed the header and CRC checks before its signature was
        r = Rejection(now_s, reason, src.msg_name, src.src_system, src.src_component, addr)
        self.rejections.append(r)
        first = reason not in self._rejections_logged
        self._rejections_logged[reason] = self._rejections_logged.get(reason, 0) + 1
        if first:
            log.warning("signing: rejected %s %s from system %d component %d at %s:%d (t=%.3f s)",
                        reason, r.msg_name, r.src_system, r.src_component, addr[0], addr[1], now_s)
            self._rejection_log_s = now_s
        elif not now_s - self._rejection_log_s < REJECTION_LOG_PERIOD_S:
            log.warning("signing: %d packets rejected so far (%s); latest %s %s from system %d at %s:%d",
                        self.signing.counters.rejected,
                        ", ".join(f"{k} {v}" for k, v in sorted(self._rejections_logged.items())),
                        reason, r.msg_name, r.src_system, addr[0], addr[1])
            self._rejection_log_s = now_s

    def _learn_peer(self, msg: object, addr: Address) -> None:
        """The sender of a trusted packet becomes the telemetry peer (with signing: verified packets only)."""
        if self.signing is None or msg._signed:  # type: ignore[attr-defined]
            self.peer = addr

    def _for_us(self, target_system: int) -> bool:
        if target_system in (0, self.system_id):
            return True
        self._c["foreign_target_ignored"] += 1
        return False

    def _routes(self) -> dict[str, Callable]:
        """Message type -> handler(now_s, msg, addr, vehicle). A message with a target_system is handled only
        when it is ours (0 or our id); its sender then becomes the telemetry peer (_learn_peer)."""
        params = self._on_param_message
        return {"COMMAND_LONG": self._on_command_long, "SET_ATTITUDE_TARGET": self._on_set_attitude_target,
                "SET_MODE": self._on_set_mode, "PARAM_REQUEST_READ": params, "PARAM_REQUEST_LIST": params,
                "PARAM_SET": params, "HEARTBEAT": self._on_heartbeat}

    def _handle(self, now_s: float, msg, addr: Address, vehicle: QuadState) -> None:
        self._c["messages_received"] += 1
        if self.on_message is not None:
            self.on_message(msg)
        handler = self._handlers.get(msg.get_type())
        if handler is None:
            return
        if hasattr(msg, "target_system") and not self._for_us(msg.target_system):
            return
        self._learn_peer(msg, addr)
        handler(now_s, msg, addr, vehicle)

    def _ack(self, command: int, reply: Reply, msg, addr: Address) -> None:
        self._send(self._tx.command_ack_encode(command, int(reply.result), 0, 0,
                                               msg.get_srcSystem(), msg.get_srcComponent()), addr)

    def _on_command_long(self, now_s: float, msg, addr: Address, vehicle: QuadState) -> None:
        self._c["commands_received"] += 1
        reply = self._command(now_s, msg, vehicle)
        self._ack(msg.command, reply, msg, addr)
        self._send_texts(now_s, reply.texts, addr)
        if reply.accepted and _asks_for_version(msg):
            self._send_autopilot_version(addr)  # after the ACK, as PX4 does

    @staticmethod
    def _rates_flu(msg) -> tuple[float, float, float]:
        """SET_ATTITUDE_TARGET's body rates in FLU (NaN when any is not finite)."""
        rates_frd = (msg.body_roll_rate, msg.body_pitch_rate, msg.body_yaw_rate)
        if all(isinstance(x, float) and math.isfinite(x) for x in rates_frd):
            return flu_from_frd(rates_frd)
        return (math.nan, math.nan, math.nan)

    def _count_setpoint(self, now_s: float, reply: Reply, addr: Address) -> None:
        self._c["setpoints_accepted" if reply.accepted else "setpoints_refused"] += 1
        self._send_texts(now_s, reply.texts, addr)

    def _on_set_attitude_target(self, now_s: float, msg, addr: Address, vehicle: QuadState) -> None:
        reply = self.autopilot.attitude_target(now_s, int(msg.type_mask), self._rates_flu(msg), float(msg.thrust))
        self._count_setpoint(now_s, reply, addr)

    def _on_set_mode(self, now_s: float, msg, addr: Address, vehicle: QuadState) -> None:
        """The older way to change mode (MAVROS uses it); PX4 answers it as DO_SET_MODE."""
        cm = int(msg.custom_mode)
        reply = self.autopilot.set_mode(now_s, float(msg.base_mode), float((cm >> 16) & 0xFF),
                                        float((cm >> 24) & 0xFF))
        self._ack(MAV_CMD_DO_SET_MODE, reply, msg, addr)
        self._send_texts(now_s, reply.texts, addr)

    def _on_param_message(self, now_s: float, msg, addr: Address, vehicle: QuadState) -> None:
        self._param_message(now_s, msg.get_type(), msg, addr)

    def _on_heartbeat(self, now_s: float, msg, addr: Address, vehicle: QuadState) -> None:
        """A GCS announcing itself becomes the telemetry peer (done by _handle)."""

    def _command(self, now_s: float, msg, vehicle: QuadState) -> Reply:
        ap = self.autopilot
        if msg.command == MAV_CMD_COMPONENT_ARM_DISARM:
            return ap.arm_disarm(now_s, float(msg.param1), float(msg.param2), vehicle)
        if msg.command == MAV_CMD_DO_SET_MODE:
            return ap.set_mode(now_s, float(msg.param1), float(msg.param2), float(msg.param3))
        if msg.command == MAV_CMD_NAV_LAND:
            return ap.land(now_s)
        if msg.command == MAV_CMD_NAV_RETURN_TO_LAUNCH:
            return ap.return_to_launch(now_s)
        if _asks_for_version(msg):
            return Reply(MavResult.ACCEPTED, accepted=True)
        return Reply(MavResult.UNSUPPORTED)

    # ---------------------------------------------------------------- parameters

    def _param_message(self, now_s: float, kind: str, msg, addr: Address) -> None:
        """PARAM_REQUEST_READ (by name, or by index when param_index >= 0), PARAM_REQUEST_LIST, PARAM_SET."""
        store = self.autopilot.parameters
        self._c["param_requests"] += 1
        if kind == "PARAM_REQUEST_LIST":
            for i in range(store.count):
                self._send_param(i, addr)
            return
        name = str(msg.param_id)
        if kind == "PARAM_REQUEST_READ" and int(msg.param_index) >= 0:
            spec = store.at(int(msg.param_index))
            if spec is None:
                self.send_text(now_s, Severity.WARNING, f"unknown param index {int(msg.param_index)}", addr)
                return
            name = spec.name
        spec = store.spec(name)
        if spec is None:
            self.send_text(now_s, Severity.WARNING, f"unknown param: {name}", addr)
            return
        if kind == "PARAM_SET":
            err = None
            if int(msg.param_type) != spec.param_type:
                err = f"{name}: type {int(msg.param_type)}, need {spec.param_type}"
            else:
                try:
                    err = store.set(name, value_from_field(field_of(msg), spec.param_type))
                except ParamEncodingError as exc:
                    err = f"{name}: {exc}"
            self._c["param_sets_refused" if err else "params_set"] += 1
            if err:
                self.send_text(now_s, Severity.WARNING, f"param set refused: {err}", addr)
            # Answered either way: the GCS learns the value now in force (the new one or the old one).
        self._send_param(store.index(name), addr)

    def _send_param(self, index: int, addr: Address) -> None:
        store = self.autopilot.parameters
        spec = store.at(index)
        assert spec is not None
        value = field_float(store.get(spec.name), spec.param_type)
        self._send(self._tx.param_value_encode(param_id(spec.name), value, spec.param_type, store.count, index), addr)

    def _send_autopilot_version(self, addr: Address) -> None:
        self._send(self._tx.autopilot_version_encode(CAPABILITIES, 0, 0, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0,
                                                     self.system_id), addr)

    # ---------------------------------------------------------------- the tick

    def emit(self, now_s: float, texts: tuple[Text, ...]) -> None:
        """Send status texts produced by the autopilot tick (failsafe, landing)."""
        self._send_texts(now_s, texts)

    def close(self) -> None:
        self.transport.close()


__all__ = ["VehicleLink", "LinkCounters", "Rejection", "parse_address", "MAX_DATAGRAM_BYTES", "Severity"]
