"""The MAVLink messages the link speaks: typed records of what the vehicle sends, decoded from
pymavlink messages, and the encoders of what we send that pymavlink's own encoders do not cover.

Telemetry is kept as MAVLink sends it (NED world, FRD body); ``gcs.io.frames`` converts. A decoder
returns None for a message with NaN/inf in a used field (the link counts it as non_finite).

The per-tick setpoint is packed by :func:`pack_v2`, the one place that works on a pymavlink codec's
state (its sequence number, counters and signing state) instead of going through a message object:
pymavlink has no public call that frames an already packed payload, and building the message object
costs about 3x as much per setpoint (5 us against 12 us). Everything else goes through pymavlink's
public ``*_encode`` methods and ``MAVLink.send``.
"""

from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass
from typing import Any, Iterable

import numpy as np
from pymavlink.dialects.v20 import common as mav2

from gcs.io.vehicle import AutopilotDialect

FORCE_ARM_DISARM_MAGIC = 21196.0
"""MAV_CMD_COMPONENT_ARM_DISARM param2 that overrides the autopilot's checks (flight termination only)."""
TYPE_MASK_BODY_RATES_THRUST = mav2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
"""SET_ATTITUDE_TARGET type_mask: ignore the attitude quaternion, use body rates + thrust."""
IDENTITY_Q_WXYZ = (1.0, 0.0, 0.0, 0.0)
COMMAND_LONG_PARAMS = 7
STATUSTEXT_CHUNK_CHARS = 50
"""MAVLink 2 splits longer STATUSTEXTs into chunks of this many characters sharing an id."""


# =========================================================================== records


@dataclass(frozen=True)
class Heartbeat:
    """A vehicle HEARTBEAT, its mode read with the autopilot's dialect."""

    vehicle_type: int
    """MAV_TYPE."""
    autopilot: int
    """MAV_AUTOPILOT (12 = PX4, 3 = ArduPilot)."""
    base_mode: int
    custom_mode: int
    custom_main_mode: int
    custom_sub_mode: int
    mode_name: str | None
    """The dialect's name for the mode; None for one it does not document."""
    armed: bool
    offboard: bool
    """In the mode that flies our setpoints (PX4 offboard)."""
    system_status: int
    """MAV_STATE."""


@dataclass(frozen=True)
class CommandAck:
    """A COMMAND_ACK from the vehicle; received_s on our clock [s]."""

    command: int
    result: int
    """MAV_RESULT (0 = accepted)."""
    received_s: float
    progress: int = 0
    result_param2: int = 0

    @property
    def accepted(self) -> bool:
        return self.result == mav2.MAV_RESULT_ACCEPTED


@dataclass(frozen=True)
class StatusText:
    """A STATUSTEXT (MAV_SEVERITY severity, 0 = emergency); received_s on our clock [s]."""

    received_s: float
    severity: int
    text: str


@dataclass(frozen=True)
class AttitudeTelemetry:
    """ATTITUDE: Euler angles [rad] of FRD body in NED (ZYX), body rates FRD [rad/s]."""

    received_s: float
    time_boot_ms: int
    roll_rad: float
    pitch_rad: float
    yaw_rad: float
    rates_frd_radps: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeQuaternionTelemetry:
    """ATTITUDE_QUATERNION: FRD body in NED, scalar-first (w, x, y, z); body rates FRD [rad/s]."""

    received_s: float
    time_boot_ms: int
    q_wxyz: tuple[float, float, float, float]
    rates_frd_radps: tuple[float, float, float]


@dataclass(frozen=True)
class LocalPositionNed:
    """LOCAL_POSITION_NED: position [m] and velocity [m/s] in the vehicle's NED frame."""

    received_s: float
    time_boot_ms: int
    position_ned_m: tuple[float, float, float]
    velocity_ned_mps: tuple[float, float, float]


@dataclass(frozen=True)
class AttitudeTargetTelemetry:
    """ATTITUDE_TARGET: what the autopilot is tracking; body rates FRD [rad/s], thrust 0..1.

    q_wxyz is passed through unchecked (PX4 may fill it with NaN in rate mode)."""

    received_s: float
    time_boot_ms: int
    type_mask: int
    q_wxyz: tuple[float, float, float, float]
    body_rates_frd_radps: tuple[float, float, float]
    thrust: float


@dataclass(frozen=True)
class SentAttitudeTarget:
    """What :meth:`gcs.io.mavlink.MavlinkLink.send_attitude_target` put on the wire."""

    time_boot_ms: int
    thrust_mps2: float
    """Requested mass-normalised thrust [m/s^2]."""
    throttle: float
    """Normalised thrust sent, 0..1."""
    throttle_clipped: bool
    body_rates_frd_radps: tuple[float, float, float]
    sent: bool
    """False when the packet could not be written (no vehicle address yet / socket error)."""
    written_realtime_ns: int | None = None
    """CLOCK_REALTIME [ns] (as kernel receive timestamps) at the return of the write, taken before
    the tlog records the packet: where a frame-to-command latency ends. None when not written."""


# =========================================================================== decoding


def decode_heartbeat(m: Any, dialect: AutopilotDialect) -> Heartbeat:
    """A HEARTBEAT with its custom mode read as the dialect says (the custom mode counts only with
    MAV_MODE_FLAG_CUSTOM_MODE_ENABLED)."""
    base_mode, custom_mode = int(m.base_mode), int(m.custom_mode)
    return Heartbeat(
        vehicle_type=int(m.type), autopilot=int(m.autopilot), base_mode=base_mode, custom_mode=custom_mode,
        custom_main_mode=dialect.main_mode(custom_mode), custom_sub_mode=dialect.sub_mode(custom_mode),
        mode_name=dialect.mode_name(custom_mode), armed=bool(base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED),
        offboard=dialect.flies_setpoints(bool(base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), custom_mode),
        system_status=int(m.system_status))


def decode_command_ack(m: Any, received_s: float) -> CommandAck:
    return CommandAck(command=int(m.command), result=int(m.result), received_s=received_s,
                      progress=int(m.progress), result_param2=int(m.result_param2))


def _all_finite(vals: Iterable[Any]) -> bool:
    return all(math.isfinite(float(v)) for v in vals)


def decode_attitude(m: Any, received_s: float) -> AttitudeTelemetry | None:
    if not _all_finite((m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)):
        return None
    return AttitudeTelemetry(
        received_s=received_s, time_boot_ms=int(m.time_boot_ms), roll_rad=float(m.roll),
        pitch_rad=float(m.pitch), yaw_rad=float(m.yaw),
        rates_frd_radps=(float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)))


def decode_attitude_quaternion(m: Any, received_s: float) -> AttitudeQuaternionTelemetry | None:
    if not _all_finite((m.q1, m.q2, m.q3, m.q4, m.rollspeed, m.pitchspeed, m.yawspeed)):
        return None
    return AttitudeQuaternionTelemetry(
        received_s=received_s, time_boot_ms=int(m.time_boot_ms),
        q_wxyz=(float(m.q1), float(m.q2), float(m.q3), float(m.q4)),
        rates_frd_radps=(float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)))


def decode_local_position_ned(m: Any, received_s: float) -> LocalPositionNed | None:
    if not _all_finite((m.x, m.y, m.z, m.vx, m.vy, m.vz)):
        return None
    return LocalPositionNed(
        received_s=received_s, time_boot_ms=int(m.time_boot_ms),
        position_ned_m=(float(m.x), float(m.y), float(m.z)),
        velocity_ned_mps=(float(m.vx), float(m.vy), float(m.vz)))


def decode_attitude_target(m: Any, received_s: float) -> AttitudeTargetTelemetry | None:
    if not _all_finite((m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)):
        return None
    q = tuple(float(x) for x in m.q)
    return AttitudeTargetTelemetry(
        received_s=received_s, time_boot_ms=int(m.time_boot_ms), type_mask=int(m.type_mask),
        q_wxyz=(q[0], q[1], q[2], q[3]),
        body_rates_frd_radps=(float(m.body_roll_rate), float(m.body_pitch_rate), float(m.body_yaw_rate)),
        thrust=float(m.thrust))


class StatusTextAssembler:
    """Joins the chunks of a long MAVLink 2 STATUSTEXT (a shared id; the last chunk is shorter)."""

    MAX_CHUNKS = 20
    MAX_OPEN = 16
    """Texts being assembled at once; more and the unfinished ones are dropped."""

    def __init__(self) -> None:
        self._chunks: dict[int, list[str]] = {}

    def add(self, m: Any, received_s: float) -> StatusText | None:
        """The whole text once m completes it (at once for an unchunked one), else None."""
        text = m.text if isinstance(m.text, str) else bytes(m.text).split(b"\0", 1)[0].decode("ascii", "replace")
        chunk_id = int(m.id)
        if chunk_id:
            parts = self._chunks.setdefault(chunk_id, [])
            parts.append(text)
            if len(text) >= STATUSTEXT_CHUNK_CHARS and len(parts) < self.MAX_CHUNKS:
                return None
            text = "".join(self._chunks.pop(chunk_id))
            if len(self._chunks) > self.MAX_OPEN:
                self._chunks.clear()
        return StatusText(received_s=received_s, severity=int(m.severity), text=text)


# =========================================================================== encoding


def time_boot_ms(now_s: float) -> int:
    """A time_boot_ms field [ms] for our clock's now_s [s] (uint32, wraps)."""
    return int(math.floor(now_s * 1000.0)) % (1 << 32)


def finite_rates(rates: Any) -> tuple[float, float, float]:
    """Three finite body rates as floats, or ValueError (a tuple or list of floats skips numpy)."""
    if type(rates) in (tuple, list) and len(rates) == 3 and all(type(w) is float and math.isfinite(w)
                                                                for w in rates):
        return rates[0], rates[1], rates[2]
    try:
        a = np.asarray(rates, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"body_rates_flu_radps (rad/s) must be 3 numbers, got {rates!r}") from None
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"body_rates_flu_radps (rad/s) must be 3 finite numbers, got {rates!r}")
    return float(a[0]), float(a[1]), float(a[2])


def command_long_params(params: Iterable[float]) -> list[float]:
    """COMMAND_LONG's seven params: the given ones as floats, padded with 0."""
    ps = [float(x) for x in params]
    if len(ps) > COMMAND_LONG_PARAMS:
        raise ValueError(f"COMMAND_LONG takes at most {COMMAND_LONG_PARAMS} params")
    return ps + [0.0] * (COMMAND_LONG_PARAMS - len(ps))


_SAT = mav2.MAVLink_set_attitude_target_message
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_SIGN_BLOCK = struct.Struct("<BQ")
_CRC16 = struct.Struct("<H")


def pack_set_attitude_target(codec: Any, time_boot_ms: int, body_rates_frd_radps: tuple[float, float, float],
                             throttle: float, target_system: int, target_component: int, type_mask: int) -> bytes:
    """One SET_ATTITUDE_TARGET packet (identity attitude, ignored under the type mask), from ``codec``."""
    w, x, y, z = IDENTITY_Q_WXYZ
    p, q, r = body_rates_frd_radps
    return pack_v2(codec, _SAT.id, _SAT.crc_extra, _SAT.unpacker.pack(
        time_boot_ms, w, x, y, z, p, q, r, throttle, target_system, target_component, type_mask))


def pack_v2(codec: Any, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """One MAVLink 2 packet from a message's packed payload, byte for byte what pymavlink's
    ``MAVLink_message.pack`` makes (trailing zero bytes trimmed, CRC with the message's extra byte,
    signed when the codec signs), with ``MAVLink.send``'s sequence number and counters.

    ``codec`` is the link's pymavlink ``MAVLink``; it has no send callback (the link never sets one).
    Tests compare the packets with pymavlink's, signed and unsigned (see the module docstring for why
    this exists)."""
    n = len(payload)
    while n > 1 and payload[n - 1] == 0:
        n -= 1
    signing = codec.signing
    signed = bool(signing.sign_outgoing)
    buf = bytearray(_V2_HEADER.pack(253, n, mav2.MAVLINK_IFLAG_SIGNED if signed else 0, 0, codec.seq,
                                    codec.srcSystem, codec.srcComponent, msg_id & 0xFFFF, msg_id >> 16))
    buf += payload[:n]
    crc = mav2.x25crc(buf[1:])
    crc.accumulate(bytes((crc_extra,)))
    buf += _CRC16.pack(crc.crc)
    if signed:
        buf += _SIGN_BLOCK.pack(signing.link_id, signing.timestamp)[:7]
        h = hashlib.sha256()
        h.update(signing.secret_key)
        h.update(buf)
        buf += h.digest()[:6]
        signing.timestamp += 1
    codec.seq = (codec.seq + 1) % 256
    codec.total_packets_sent += 1
    codec.total_bytes_sent += len(buf)
    return bytes(buf)


__all__ = ["FORCE_ARM_DISARM_MAGIC", "TYPE_MASK_BODY_RATES_THRUST", "Heartbeat", "CommandAck", "StatusText",
           "AttitudeTelemetry", "AttitudeQuaternionTelemetry", "LocalPositionNed", "AttitudeTargetTelemetry",
           "SentAttitudeTarget", "decode_heartbeat", "decode_command_ack", "decode_attitude",
           "decode_attitude_quaternion", "decode_local_position_ned", "decode_attitude_target",
           "StatusTextAssembler", "time_boot_ms", "finite_rates", "command_long_params", "pack_set_attitude_target",
           "pack_v2"]
