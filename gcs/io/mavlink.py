"""The MAVLink adapter at the edge of the GCS: PX4 offboard over MAVLink 2.

:class:`MavlinkLink` owns no thread and never blocks. The caller's tick calls
``poll(now_s)``, which drains everything waiting, decodes it with pymavlink's
MAVLink 2 codec (``pymavlink.dialects.v20.common``) and folds it into a frozen
:class:`VehicleLinkState` snapshot; ``send_*`` encode and write at once. Time is
injected (``now_s``, seconds on the caller's clock), so lockstep runs use a
virtual clock.

Two ways to reach the vehicle, one message handling:

- :meth:`MavlinkLink.from_url`: any pymavlink connection string (``udpin:``,
  ``udpout:``, ``tcp:``, a serial device...) so ``gcs fly`` talks to any PX4.
  mavutil is used as the byte pipe only; decoding and encoding are ours.
- :meth:`MavlinkLink.from_transport`: a :class:`gcs.io.transport.DatagramTransport`
  (UDP or :class:`~gcs.io.transport.MemoryNetwork`) plus the vehicle address;
  when the address is None it is learnt from the first packet of the vehicle
  (as PX4 SITL sends from an ephemeral port).

Everything sent and received can be copied to a .tlog (:class:`gcs.log.TlogWriter`).

Parameters: :meth:`MavlinkLink.request_parameter` sends PARAM_REQUEST_READ
and the PARAM_VALUE answers land in ``VehicleLinkState.parameters``, decoded
with the encoding the vehicle's autopilot uses (``gcs.io.mavparam``: PX4
puts an integer's bytes in the float field). :func:`read_parameters` is the
one blocking helper (for ``gcs fly``'s preflight): it waits for the vehicle,
asks, retries what did not come, and reports what is still missing.

Frames: telemetry is kept as MAVLink sends it (NED world, FRD body);
``gcs.io.frames`` converts. Commands take FLU body rates and mass-normalised
thrust [m/s^2] and convert through ``frames.frd_from_flu_rate_floats`` and
:class:`gcs.io.thrust_map.ThrustMap`, the only places that do so.

Bad input never raises out of ``poll``: garbage, bad CRCs, truncated
datagrams, unknown message ids, packets from other systems or components and
non-finite telemetry are dropped and counted in :class:`LinkCounters`.
Non-finite commands raise ValueError before anything is sent.

Signing (``mavlink.signing_key_file``, :mod:`gcs.io.signing`): everything sent
is signed and only verified packets are accepted (nothing unsigned: a spoofed
heartbeat could fake the armed state). A key mismatch shows as the vehicle's
packets failing verification (or arriving unsigned) while no heartbeat
verifies; :meth:`MavlinkLink.signing_problem` then says so in one sentence.
"""

from __future__ import annotations

import collections
import hashlib
import math
import numbers
import os
import struct
import time
import types
from dataclasses import dataclass, field
from typing import Any, Deque, Iterable, Mapping, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav2

from gcs.io import frames
from gcs.io.mavparam import (ParamValueError, decode_param, encoding_for_autopilot, param_field_bytes,
                             param_id_bytes)
from gcs.io.signing import (BAD_SIGNATURE, UNSIGNED, LinkSigning, packet_source, rejection_reason,
                            signing_from_file)
from gcs.io.thrust_map import ThrustMap
from gcs.io.transport import Address, DatagramTransport

#: PX4 custom main mode (HEARTBEAT.custom_mode bits 16-23, DO_SET_MODE param2).
PX4_CUSTOM_MAIN_MODE_OFFBOARD = 6
#: MAV_CMD_COMPONENT_ARM_DISARM param2 that overrides PX4's checks (flight termination only).
FORCE_ARM_DISARM_MAGIC = 21196.0
#: SET_ATTITUDE_TARGET type_mask: ignore the attitude quaternion, use body rates + thrust.
TYPE_MASK_BODY_RATES_THRUST = mav2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE  # 128
_IDENTITY_Q_WXYZ = (1.0, 0.0, 0.0, 0.0)
_READ_CHUNK = 4096
#: time_boot_ms going back by more than this [ms] is a vehicle restart, not a late packet.
RESTART_BACKSTEP_MS = 1000
SIGNING_DIAGNOSIS_S = 2.0
"""Refused packets from the vehicle for this long with no heartbeat accepted = a signing mismatch [s]
(two PX4 heartbeat periods)."""


class TlogSink(Protocol):
    """What the link needs from a .tlog writer (see :class:`gcs.log.TlogWriter`)."""

    def write(self, packet: bytes | bytearray, t_s: float) -> None: ...


# =========================================================================== snapshots


def _empty_mapping() -> Mapping[Any, Any]:
    return types.MappingProxyType({})


@dataclass(frozen=True)
class LinkSettings:
    """Who we are, whom we talk to, and the link's timing.

    heartbeat_timeout_s: vehicle heartbeat older than this = link lost [s];
    heartbeat_period_s: our GCS heartbeat period [s] (MAVLink wants 1 Hz)."""

    target_system: int = 1
    target_component: int = 1
    """Autopilot component; 0 = accept every component of target_system."""
    source_system: int = 255
    source_component: int = 190
    heartbeat_timeout_s: float = 3.0
    heartbeat_period_s: float = 1.0
    statustext_keep: int = 100
    """STATUSTEXT messages kept in the snapshot (oldest dropped)."""
    max_reads_per_poll: int = 2000
    """Datagrams / stream chunks read per poll, so a flood cannot stall the tick."""

    def __post_init__(self) -> None:
        for name, lo in (("target_system", 1), ("target_component", 0), ("source_system", 1),
                         ("source_component", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= 255:
                raise ValueError(f"LinkSettings.{name} must be an integer in [{lo}, 255], got {v!r}")
        for name in ("heartbeat_timeout_s", "heartbeat_period_s"):
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or not math.isfinite(v) or v <= 0:
                raise ValueError(f"LinkSettings.{name} (s) must be finite and > 0, got {v!r}")
        for name in ("statustext_keep", "max_reads_per_poll"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"LinkSettings.{name} must be an integer >= 1, got {v!r}")

    @classmethod
    def from_config(cls, mavlink_config: Any, **overrides: Any) -> "LinkSettings":
        """From ``gcs.config.MavlinkConfig`` (read by attribute)."""
        kw: dict[str, Any] = dict(
            target_system=mavlink_config.target_system, target_component=mavlink_config.target_component,
            source_system=mavlink_config.source_system, source_component=mavlink_config.source_component,
            heartbeat_timeout_s=mavlink_config.heartbeat_timeout_s)
        kw.update(overrides)
        return cls(**kw)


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
class ParameterValue:
    """A PARAM_VALUE from the vehicle, decoded; received_s on our clock [s]."""

    name: str
    value: int | float
    """As the parameter's type says: int for the integer MAV_PARAM_TYPEs, float for REAL32."""
    param_type: int
    """MAV_PARAM_TYPE."""
    index: int
    count: int
    received_s: float


@dataclass(frozen=True)
class LinkCounters:
    """What the link saw and did, since it was opened."""

    received: int = 0
    """Valid packets decoded (any system)."""
    sent: int = 0
    garbage: int = 0
    """Runs of bytes that are no MAVLink packet (bad prefix, bad length, bad signature...)."""
    bad_crc: int = 0
    truncated: int = 0
    """Datagrams that ended inside a packet."""
    unknown: int = 0
    """Packets with a message id the common dialect does not define."""
    other_system: int = 0
    """Packets from a system id other than target_system (ignored)."""
    other_component: int = 0
    """Packets from target_system but another component than target_component (ignored)."""
    not_for_us: int = 0
    """COMMAND_ACKs addressed to another system (ignored)."""
    non_finite: int = 0
    """Telemetry messages with NaN/inf in a used field (dropped)."""
    unsent: int = 0
    """Packets not sent: no vehicle address known yet, or the socket failed."""
    wire_errors: int = 0
    """Read errors of the underlying connection."""
    thrust_clipped: int = 0
    """Setpoints whose thrust the thrust map had to clip."""
    bad_param: int = 0
    """PARAM_VALUEs dropped: undecodable value or type, or no vehicle HEARTBEAT yet to tell the encoding."""
    signature_rejected: int = 0
    """Packets refused by signing: unsigned, bad signature, replay... (MavlinkLink.signing.counters by reason)."""
    signed_unchecked: int = 0
    """Signed packets from the vehicle while we have no key (signing is on at the vehicle)."""
    vehicle_restarts: int = 0
    """Times the vehicle's boot clock (time_boot_ms) went back by more than RESTART_BACKSTEP_MS: it rebooted."""


@dataclass(frozen=True)
class VehicleLinkState:
    """Everything known about the vehicle from the link, as of the last poll (times on our clock [s])."""

    last_heartbeat_s: float | None = None
    heartbeats: int = 0
    vehicle_type: int | None = None
    """MAV_TYPE from HEARTBEAT."""
    autopilot: int | None = None
    """MAV_AUTOPILOT from HEARTBEAT (12 = PX4)."""
    base_mode: int = 0
    custom_mode: int = 0
    custom_main_mode: int = 0
    """PX4 main mode: custom_mode bits 16-23 (6 = offboard)."""
    custom_sub_mode: int = 0
    """PX4 sub mode: custom_mode bits 24-31."""
    armed: bool = False
    offboard: bool = False
    system_status: int | None = None
    """MAV_STATE from HEARTBEAT."""
    acks: Mapping[int, CommandAck] = field(default_factory=_empty_mapping)
    """Last COMMAND_ACK per MAV_CMD."""
    commands_sent_s: Mapping[int, float] = field(default_factory=_empty_mapping)
    """When each MAV_CMD was last sent."""
    statustexts: tuple[StatusText, ...] = ()
    statustexts_total: int = 0
    attitude: AttitudeTelemetry | None = None
    attitude_quaternion: AttitudeQuaternionTelemetry | None = None
    local_position: LocalPositionNed | None = None
    attitude_target: AttitudeTargetTelemetry | None = None
    parameters: Mapping[str, ParameterValue] = field(default_factory=_empty_mapping)
    """The latest PARAM_VALUE per parameter name."""
    counters: LinkCounters = LinkCounters()

    def ack(self, command: int) -> CommandAck | None:
        """The last ACK for a MAV_CMD, or None."""
        return self.acks.get(command)

    def ack_since(self, command: int, t_s: float) -> CommandAck | None:
        """The last ACK for a MAV_CMD if it arrived at or after t_s [s] (answers a command sent then)."""
        a = self.acks.get(command)
        return a if a is not None and a.received_s >= t_s else None


@dataclass(frozen=True)
class SentAttitudeTarget:
    """What :meth:`MavlinkLink.send_attitude_target` put on the wire."""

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


# =========================================================================== wires


class _Wire(Protocol):
    datagram: bool
    """True: each read() is one datagram (a partial packet at its end is dropped)."""

    def write(self, buf: bytes) -> bool: ...

    def read(self) -> tuple[bytes, Address | None] | None: ...

    def close(self) -> None: ...


class _TransportWire:
    """A DatagramTransport and the vehicle's address (learnt when None)."""

    datagram = True

    def __init__(self, transport: DatagramTransport, remote: Address | None, owns: bool) -> None:
        self.transport = transport
        self.remote = remote
        self.learn = remote is None
        self._owns = owns

    def write(self, buf: bytes) -> bool:
        if self.remote is None:
            return False
        try:
            self.transport.sendto(buf, self.remote)
        except OSError:
            return False
        return True

    def read(self) -> tuple[bytes, Address | None] | None:
        return self.transport.recvfrom()

    def close(self) -> None:
        if self._owns:
            self.transport.close()


class _MavutilWire:
    """A pymavlink mavutil connection used as a byte pipe (its own codec stays idle)."""

    def __init__(self, conn: Any) -> None:
        from pymavlink import mavutil

        self.conn = conn
        self.datagram = isinstance(conn, (mavutil.mavudp, mavutil.mavmcast))
        self.errors = 0

    def write(self, buf: bytes) -> bool:
        try:
            self.conn.write(buf)
        except OSError:
            return False
        return True

    def read(self) -> tuple[bytes, Address | None] | None:
        try:
            data = self.conn.recv(_READ_CHUNK)
        except OSError:
            self.errors += 1
            return None
        if not data:
            return None
        return (data if isinstance(data, (bytes, bytearray)) else str(data).encode("latin-1")), None

    def close(self) -> None:
        self.conn.close()


class _Parser:
    """pymavlink's MAVLink 2 decoder with datagram framing and robust parsing (bad data -> BAD_DATA)."""

    def __init__(self, datagram: bool, signing: LinkSigning | None = None) -> None:
        self.datagram = datagram
        self.truncated = 0
        self._signing = signing
        self._mav = self._new()

    def _new(self) -> Any:
        m = mav2.MAVLink(None, 0, 0)
        m.robust_parsing = True
        if self._signing is not None:
            self._signing.attach(m)  # the stream table lives in the LinkSigning: a reset keeps replay protection
        return m

    def feed(self, data: bytes) -> list[Any]:
        msgs = self._mav.parse_buffer(data) or []
        if self.datagram and self._mav.buf_len() > 0:
            # A packet never spans datagrams: what is left would corrupt the next one.
            self.truncated += 1
            self._mav = self._new()
        return msgs


class _Sink:
    """File-like object the encoder writes each packed packet to: the wire, then the tlog."""

    def __init__(self, link: "MavlinkLink") -> None:
        self._link = link

    def write(self, buf: bytes) -> None:
        self._link._on_packet_out(bytes(buf))


# =========================================================================== the link


class MavlinkLink:
    """PX4 offboard link: poll telemetry, send heartbeats, commands and attitude-rate setpoints.

    Build it with :meth:`from_url`, :meth:`from_transport` or :meth:`from_config`."""

    def __init__(self, wire: _Wire, settings: LinkSettings, thrust_map: ThrustMap,
                 tlog: TlogSink | None = None, signing: LinkSigning | None = None) -> None:
        self.settings = settings
        self.thrust_map = thrust_map
        self.tlog = tlog
        self.signing = signing
        """None: signing off (we send unsigned and accept signed packets unchecked)."""
        self._wire = wire
        self._parser = _Parser(wire.datagram, signing)
        self._codec = mav2.MAVLink(_Sink(self), settings.source_system, settings.source_component)
        if signing is not None:
            signing.attach(self._codec)
        self._refused_since_s: float | None = None  # first refused vehicle packet since its last heartbeat
        self._refused: collections.Counter[str] = collections.Counter()
        self._first_request_s: float | None = None
        self._now_s = 0.0
        self._last_write_ok = True
        self._last_write_realtime_ns: int | None = None
        self._last_heartbeat_sent_s: float | None = None
        self._confirmation: dict[int, int] = {}
        self._statustext_chunks: dict[int, list[str]] = {}
        self._c = collections.Counter()  # type: collections.Counter[str]
        self._statustexts: Deque[StatusText] = collections.deque(maxlen=settings.statustext_keep)
        self._f: dict[str, Any] = {}
        self._acks: dict[int, CommandAck] = {}
        self._sent_s: dict[int, float] = {}
        self._acks_view: Mapping[int, CommandAck] | None = None
        self._sent_view: Mapping[int, float] | None = None
        self._params: dict[str, ParameterValue] = {}
        self._params_view: Mapping[str, ParameterValue] | None = None
        self._snapshot: VehicleLinkState | None = VehicleLinkState()
        self._closed = False

    # ------------------------------------------------------------------ constructors

    @classmethod
    def from_url(cls, url: str, settings: LinkSettings, thrust_map: ThrustMap,
                 tlog: TlogSink | None = None, signing: LinkSigning | None = None) -> "MavlinkLink":
        """Open a pymavlink connection string (udpin:/udpout:/tcp:/serial device); MAVLink 2 only."""
        from pymavlink import mavutil

        # mavutil picks its dialect module from this variable; our codec is v2 regardless.
        os.environ.setdefault("MAVLINK20", "1")
        conn = mavutil.mavlink_connection(url, source_system=settings.source_system,
                                          source_component=settings.source_component, dialect="common")
        return cls(_MavutilWire(conn), settings, thrust_map, tlog, signing)

    @classmethod
    def from_transport(cls, transport: DatagramTransport, remote: Address | None, settings: LinkSettings,
                       thrust_map: ThrustMap, tlog: TlogSink | None = None,
                       owns_transport: bool = False, signing: LinkSigning | None = None) -> "MavlinkLink":
        """Speak over a datagram transport to ``remote`` (None: learn it from the vehicle's first packet).

        The caller keeps ownership of the transport unless owns_transport."""
        if remote is not None:
            remote = (str(remote[0]), int(remote[1]))
        return cls(_TransportWire(transport, remote, owns_transport), settings, thrust_map, tlog, signing)

    @classmethod
    def from_config(cls, config: Any, transport: DatagramTransport | None = None,
                    remote: Address | None = None, tlog: TlogSink | None = None,
                    owns_transport: bool = False) -> "MavlinkLink":
        """From a ``gcs.config.Config``: over ``transport`` if given, else ``config.mavlink.url``.

        Raises gcs.io.signing.SigningKeyError when mavlink.signing_key_file is set but unusable."""
        settings = LinkSettings.from_config(config.mavlink)
        tm = ThrustMap.from_config(config.vehicle.thrust_map)
        signing = signing_from_file(config.mavlink.signing_key_file)
        if transport is not None:
            return cls.from_transport(transport, remote, settings, tm, tlog, owns_transport=owns_transport,
                                      signing=signing)
        return cls.from_url(config.mavlink.url, settings, tm, tlog, signing)

    def close(self) -> None:
        """Close a connection opened by from_url (or an owned transport). The tlog stays the caller's."""
        if not self._closed:
            self._closed = True
            self._wire.close()

    def __enter__(self) -> "MavlinkLink":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def remote(self) -> Address | None:
        """The vehicle's datagram address (transport links), None if not known / not applicable."""
        return getattr(self._wire, "remote", None)

    # ------------------------------------------------------------------ receiving

    @property
    def state(self) -> VehicleLinkState:
        """Snapshot as of the last poll."""
        if self._snapshot is None:
            self._snapshot = self._build_snapshot()
        return self._snapshot

    def poll(self, now_s: float) -> VehicleLinkState:
        """Read and handle everything waiting (bounded by max_reads_per_poll); never blocks."""
        self._set_now(now_s)
        if self._closed:
            return self.state
        got = False
        for _ in range(self.settings.max_reads_per_poll):
            item = self._wire.read()
            if item is None:
                break
            got = True
            data, addr = item
            self._on_bytes(bytes(data), addr)
        errors = getattr(self._wire, "errors", 0)
        if got or errors != self._c["wire_errors"]:
            self._c["truncated"] = self._parser.truncated
            self._c["wire_errors"] = errors
            self._snapshot = None  # rebuilt on demand; an idle poll keeps the old snapshot
        return self.state

    def heartbeat_age(self, now_s: float) -> float:
        """Seconds since the vehicle's last heartbeat (inf if none yet)."""
        last = self._f.get("last_heartbeat_s")
        return math.inf if last is None else now_s - last

    def vehicle_alive(self, now_s: float) -> bool:
        """A vehicle heartbeat arrived within heartbeat_timeout_s."""
        return self.heartbeat_age(now_s) <= self.settings.heartbeat_timeout_s

    def armed_and_offboard(self) -> tuple[bool, bool]:
        """(armed, in offboard) as the last heartbeat says: ``state``'s two flags without building a
        snapshot (the loop asks after each command's sendto)."""
        f = self._f
        return bool(f.get("armed", False)), bool(f.get("offboard", False))

    def _on_bytes(self, data: bytes, addr: Address | None) -> None:
        s = self.settings
        from_vehicle = False
        for msg in self._parser.feed(data):
            mtype = msg.get_type()
            if mtype == "BAD_DATA":
                refused = rejection_reason(msg)
                if refused is not None:
                    self._on_refused(refused, msg)
                    continue
                reason = str(getattr(msg, "reason", ""))
                self._c["bad_crc" if "CRC" in reason else "garbage"] += 1
                continue
            self._log(msg.get_msgbuf())
            if mtype.startswith("UNKNOWN_"):
                self._c["unknown"] += 1
                continue
            self._c["received"] += 1
            if msg.get_srcSystem() != s.target_system:
                self._c["other_system"] += 1
                continue
            from_vehicle = True
            if self.signing is None and msg._header.incompat_flags & mav2.MAVLINK_IFLAG_SIGNED:
                self._c["signed_unchecked"] += 1
            if s.target_component and msg.get_srcComponent() != s.target_component:
                self._c["other_component"] += 1
                continue
            boot_ms = getattr(msg, "time_boot_ms", None)
            if isinstance(boot_ms, int):
                last = self._f.get("time_boot_ms")
                if last is not None and boot_ms + RESTART_BACKSTEP_MS < last:
                    self._c["vehicle_restarts"] += 1
                self._f["time_boot_ms"] = boot_ms
            handler = self._handlers.get(mtype)
            if handler is not None:
                handler(self, msg)
        wire = self._wire
        if from_vehicle and addr is not None and isinstance(wire, _TransportWire) and wire.learn:
            wire.remote = (addr[0], int(addr[1]))

    def _on_refused(self, reason: str, bad: Any) -> None:
        """A packet signing refused; from the vehicle it counts towards a mismatch diagnosis."""
        self._c["signature_rejected"] += 1
        src = packet_source(bad.data)
        if src is not None and src.src_system == self.settings.target_system:
            if self._refused_since_s is None:
                self._refused_since_s = self._now_s
            self._refused[reason] += 1

    def signing_problem(self, now_s: float) -> str | None:
        """Why signing keeps the vehicle from being heard or obeyed, in one sentence; None when it does not.

        With a key: the vehicle's packets have been refused for SIGNING_DIAGNOSIS_S with no heartbeat
        accepted (bad signatures: another key; unsigned: signing off at the vehicle). Without a key:
        the vehicle signs and has answered none of our commands or parameter requests for that long. Once the vehicle is
        armed this stays None: a flying vehicle's link loss is the failsafe's business."""
        if self._f.get("armed"):
            return None
        sysid = self.settings.target_system
        if self.signing is not None:
            since = self._refused_since_s
            if since is None or now_s - since < SIGNING_DIAGNOSIS_S or self.vehicle_alive(now_s):
                return None
            n, dt = sum(self._refused.values()), now_s - since
            why = self._refused.most_common(1)[0][0]
            if why == BAD_SIGNATURE:
                return (f"MAVLink signing: the vehicle (system {sysid}) does not share our key: {n} of its packets "
                        f"in {dt:.1f} s failed verification with the {self.signing.source} and none of its "
                        f"heartbeats verified (give both ends the same key)")
            if why == UNSIGNED:
                return (f"MAVLink signing: the vehicle (system {sysid}) sends unsigned packets ({n} refused in "
                        f"{dt:.1f} s) while mavlink.signing_key_file is set: signing is off at the vehicle "
                        f"(give it the key, or clear mavlink.signing_key_file)")
            return (f"MAVLink signing: {n} packets of the vehicle (system {sysid}) verified but were refused "
                    f"({why.replace('_', ' ')}) in {dt:.1f} s and no heartbeat was accepted: its signing "
                    f"timestamps are more than a minute behind ours or repeat")
        first = self._first_request_s
        if (self._c["signed_unchecked"] and first is not None and not self._acks and not self._params
                and now_s - first >= SIGNING_DIAGNOSIS_S):
            return (f"MAVLink signing: the vehicle (system {sysid}) signs its packets and has answered none of "
                    f"our unsigned commands or parameter requests in {now_s - first:.1f} s: signing is on at the "
                    f"vehicle but mavlink.signing_key_file is empty (set it to the vehicle's key)")
        return None

    def _on_heartbeat(self, m: Any) -> None:
        self._refused_since_s = None  # heard (and, with a key, verified): no mismatch
        self._refused.clear()
        f = self._f
        f["last_heartbeat_s"] = self._now_s
        f["heartbeats"] = f.get("heartbeats", 0) + 1
        f["vehicle_type"] = int(m.type)
        f["autopilot"] = int(m.autopilot)
        f["base_mode"] = int(m.base_mode)
        f["custom_mode"] = int(m.custom_mode)
        f["custom_main_mode"] = (int(m.custom_mode) >> 16) & 0xFF
        f["custom_sub_mode"] = (int(m.custom_mode) >> 24) & 0xFF
        f["armed"] = bool(m.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED)
        f["offboard"] = bool(m.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED) and \
            f["custom_main_mode"] == PX4_CUSTOM_MAIN_MODE_OFFBOARD
        f["system_status"] = int(m.system_status)

    def _on_command_ack(self, m: Any) -> None:
        target = int(getattr(m, "target_system", 0))
        if target not in (0, self.settings.source_system):
            self._c["not_for_us"] += 1
            return
        cmd = int(m.command)
        self._acks_view = None
        self._acks[cmd] = CommandAck(command=cmd, result=int(m.result), received_s=self._now_s,
                                     progress=int(getattr(m, "progress", 0)),
                                     result_param2=int(getattr(m, "result_param2", 0)))
        if int(m.result) != mav2.MAV_RESULT_IN_PROGRESS:
            self._confirmation.pop(cmd, None)

    def _on_statustext(self, m: Any) -> None:
        text = m.text if isinstance(m.text, str) else bytes(m.text).split(b"\0", 1)[0].decode("ascii", "replace")
        chunk_id = int(getattr(m, "id", 0))
        if chunk_id:
            # MAVLink 2 splits long texts into 50-char chunks sharing an id; the last one is shorter.
            parts = self._statustext_chunks.setdefault(chunk_id, [])
            parts.append(text)
            if len(text) >= 50 and len(parts) < 20:
                return
            text = "".join(self._statustext_chunks.pop(chunk_id))
            if len(self._statustext_chunks) > 16:
                self._statustext_chunks.clear()
        self._statustexts.append(StatusText(received_s=self._now_s, severity=int(m.severity), text=text))
        self._c["statustexts_total"] += 1

    def _on_attitude(self, m: Any) -> None:
        vals = (m.roll, m.pitch, m.yaw, m.rollspeed, m.pitchspeed, m.yawspeed)
        if not _all_finite(vals):
            self._c["non_finite"] += 1
            return
        self._f["attitude"] = AttitudeTelemetry(
            received_s=self._now_s, time_boot_ms=int(m.time_boot_ms), roll_rad=float(m.roll),
            pitch_rad=float(m.pitch), yaw_rad=float(m.yaw),
            rates_frd_radps=(float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)))

    def _on_attitude_quaternion(self, m: Any) -> None:
        vals = (m.q1, m.q2, m.q3, m.q4, m.rollspeed, m.pitchspeed, m.yawspeed)
        if not _all_finite(vals):
            self._c["non_finite"] += 1
            return
        self._f["attitude_quaternion"] = AttitudeQuaternionTelemetry(
            received_s=self._now_s, time_boot_ms=int(m.time_boot_ms),
            q_wxyz=(float(m.q1), float(m.q2), float(m.q3), float(m.q4)),
            rates_frd_radps=(float(m.rollspeed), float(m.pitchspeed), float(m.yawspeed)))

    def _on_local_position_ned(self, m: Any) -> None:
        vals = (m.x, m.y, m.z, m.vx, m.vy, m.vz)
        if not _all_finite(vals):
            self._c["non_finite"] += 1
            return
        self._f["local_position"] = LocalPositionNed(
            received_s=self._now_s, time_boot_ms=int(m.time_boot_ms),
            position_ned_m=(float(m.x), float(m.y), float(m.z)),
            velocity_ned_mps=(float(m.vx), float(m.vy), float(m.vz)))

    def _on_attitude_target(self, m: Any) -> None:
        vals = (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate, m.thrust)
        if not _all_finite(vals):
            self._c["non_finite"] += 1
            return
        q = tuple(float(x) for x in m.q)
        self._f["attitude_target"] = AttitudeTargetTelemetry(
            received_s=self._now_s, time_boot_ms=int(m.time_boot_ms), type_mask=int(m.type_mask),
            q_wxyz=(q[0], q[1], q[2], q[3]),
            body_rates_frd_radps=(float(m.body_roll_rate), float(m.body_pitch_rate), float(m.body_yaw_rate)),
            thrust=float(m.thrust))

    def _on_param_value(self, m: Any) -> None:
        autopilot = self._f.get("autopilot")
        if autopilot is None:
            self._c["bad_param"] += 1  # the encoding of integers depends on the autopilot
            return
        try:
            value = decode_param(param_field_bytes(m), int(m.param_type), encoding_for_autopilot(autopilot))
        except ParamValueError:
            self._c["bad_param"] += 1
            return
        name = str(m.param_id)
        self._params_view = None
        self._params[name] = ParameterValue(name=name, value=value, param_type=int(m.param_type),
                                            index=int(m.param_index), count=int(m.param_count),
                                            received_s=self._now_s)

    _handlers = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_ACK": _on_command_ack,
        "STATUSTEXT": _on_statustext,
        "ATTITUDE": _on_attitude,
        "ATTITUDE_QUATERNION": _on_attitude_quaternion,
        "LOCAL_POSITION_NED": _on_local_position_ned,
        "ATTITUDE_TARGET": _on_attitude_target,
        "PARAM_VALUE": _on_param_value,
    }

    def _build_snapshot(self) -> VehicleLinkState:
        if self._acks_view is None:
            self._acks_view = types.MappingProxyType(dict(self._acks))
        if self._sent_view is None:
            self._sent_view = types.MappingProxyType(dict(self._sent_s))
        if self._params_view is None:
            self._params_view = types.MappingProxyType(dict(self._params))
        c = self._c
        counters = LinkCounters(**{name: int(c[name]) for name in LinkCounters.__dataclass_fields__})
        f = self._f
        return VehicleLinkState(
            last_heartbeat_s=f.get("last_heartbeat_s"), heartbeats=f.get("heartbeats", 0),
            vehicle_type=f.get("vehicle_type"), autopilot=f.get("autopilot"),
            base_mode=f.get("base_mode", 0), custom_mode=f.get("custom_mode", 0),
            custom_main_mode=f.get("custom_main_mode", 0), custom_sub_mode=f.get("custom_sub_mode", 0),
            armed=f.get("armed", False), offboard=f.get("offboard", False),
            system_status=f.get("system_status"),
            acks=self._acks_view, commands_sent_s=self._sent_view,
            statustexts=tuple(self._statustexts), statustexts_total=int(c["statustexts_total"]),
            attitude=f.get("attitude"), attitude_quaternion=f.get("attitude_quaternion"),
            local_position=f.get("local_position"), attitude_target=f.get("attitude_target"),
            parameters=self._params_view, counters=counters)

    # ------------------------------------------------------------------ sending

    def send_heartbeat(self, now_s: float) -> bool:
        """Send the GCS heartbeat if heartbeat_period_s has passed since the last; call it every tick.

        Returns True when one was due and written (False when not due, or unsent)."""
        self._set_now(now_s)
        last = self._last_heartbeat_sent_s
        if last is not None and now_s - last < self.settings.heartbeat_period_s and now_s >= last:
            return False
        self._last_heartbeat_sent_s = now_s
        return self._send(self._codec.heartbeat_encode(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0,
                                                       mav2.MAV_STATE_ACTIVE))

    def send_attitude_target(self, now_s: float, thrust_mps2: float,
                             body_rates_flu_radps: Iterable[float] | np.ndarray) -> SentAttitudeTarget:
        """Send SET_ATTITUDE_TARGET (type_mask 128: body rates FRD + normalised thrust).

        thrust_mps2: mass-normalised collective thrust [m/s^2], scaled by the thrust map
        (clipped to 0..1, counted); body_rates_flu_radps: (p, q, r) in FLU [rad/s].
        Raises ValueError, before sending anything, on non-finite or malformed input."""
        if not (type(now_s) is float and math.isfinite(now_s)) and (  # the common case without ABC checks
                not isinstance(now_s, numbers.Real) or not math.isfinite(now_s)):
            raise ValueError(f"now_s (s) must be finite, got {now_s!r}")
        if not (type(thrust_mps2) is float and math.isfinite(thrust_mps2)) and (
                isinstance(thrust_mps2, bool) or not isinstance(thrust_mps2, numbers.Real)
                or not math.isfinite(thrust_mps2)):
            raise ValueError(f"thrust_mps2 (m/s^2) must be a finite number, got {thrust_mps2!r}")
        p, q, r = _finite_rates(body_rates_flu_radps)
        throttle, clipped = self.thrust_map.throttle_clipped(float(thrust_mps2))
        p, q, r = frames.frd_from_flu_rate_floats(p, q, r)
        self._set_now(now_s)
        time_boot_ms = int(math.floor(now_s * 1000.0)) % (1 << 32)
        s = self.settings
        if clipped:
            self._c["thrust_clipped"] += 1
        w, x, y, z = _IDENTITY_Q_WXYZ
        ok = self._send_packed(pack_v2(self._codec, _SAT.id, _SAT.crc_extra, _SAT.unpacker.pack(
            time_boot_ms, w, x, y, z, p, q, r, throttle, s.target_system, s.target_component,
            TYPE_MASK_BODY_RATES_THRUST)))
        return SentAttitudeTarget(time_boot_ms=time_boot_ms, thrust_mps2=float(thrust_mps2), throttle=throttle,
                                  throttle_clipped=clipped, body_rates_frd_radps=(p, q, r), sent=ok,
                                  written_realtime_ns=self._last_write_realtime_ns if ok else None)

    def send_command_long(self, command: int, params: Iterable[float] = (), now_s: float | None = None) -> bool:
        """COMMAND_LONG to the autopilot; params (up to 7) padded with 0. The confirmation
        field counts re-sends of a command that has not been answered yet."""
        ps = [float(x) for x in params]
        if len(ps) > 7:
            raise ValueError("COMMAND_LONG takes at most 7 params")
        ps += [0.0] * (7 - len(ps))
        if now_s is not None:
            self._set_now(now_s)
        self._note_request()
        conf = self._confirmation.get(command, -1) + 1
        self._confirmation[command] = min(conf, 255)
        self._sent_s[command] = self._now_s
        self._sent_view = None
        s = self.settings
        return self._send(self._codec.command_long_encode(s.target_system, s.target_component, command,
                                                          min(conf, 255), *ps))

    def arm(self, now_s: float | None = None) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM (400), param1 = 1."""
        return self.send_command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), now_s)

    def disarm(self, now_s: float | None = None, force: bool = False) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM (400), param1 = 0; force (param2 = 21196) disarms in flight."""
        return self.send_command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM,
                                      (0.0, FORCE_ARM_DISARM_MAGIC if force else 0.0), now_s)

    def land(self, now_s: float | None = None) -> bool:
        """MAV_CMD_NAV_LAND (21): land where it is (PX4 switches to AUTO.LAND, its own estimator lands it)."""
        return self.send_command_long(mav2.MAV_CMD_NAV_LAND, (), now_s)

    def set_offboard(self, now_s: float | None = None) -> bool:
        """MAV_CMD_DO_SET_MODE (176): param1 = MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 = 6 (offboard).

        PX4 casts param1..3 to uint8 (base mode, main mode, sub mode), so the unused
        ones are 0, not NaN. PX4 accepts offboard only while setpoints stream (> 2 Hz)."""
        return self.send_command_long(mav2.MAV_CMD_DO_SET_MODE,
                                      (float(mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED),
                                       float(PX4_CUSTOM_MAIN_MODE_OFFBOARD), 0.0), now_s)

    def request_parameter(self, name: str, now_s: float | None = None) -> bool:
        """PARAM_REQUEST_READ by name (param_index -1); the answer arrives in ``state.parameters``.

        Raises ValueError for a name that param_id (char[16], ASCII) cannot carry."""
        raw = param_id_bytes(name)
        if now_s is not None:
            self._set_now(now_s)
        self._note_request()
        s = self.settings
        return self._send(self._codec.param_request_read_encode(s.target_system, s.target_component, raw, -1))

    def request_parameter_list(self, now_s: float | None = None) -> bool:
        """PARAM_REQUEST_LIST: the vehicle answers with a PARAM_VALUE for every parameter."""
        if now_s is not None:
            self._set_now(now_s)
        self._note_request()
        s = self.settings
        return self._send(self._codec.param_request_list_encode(s.target_system, s.target_component))

    def request_message_interval(self, message_id: int, rate_hz: float, now_s: float | None = None) -> bool:
        """MAV_CMD_SET_MESSAGE_INTERVAL (511): stream message_id at rate_hz [Hz] (0 = stop)."""
        if isinstance(rate_hz, bool) or not isinstance(rate_hz, numbers.Real) or not math.isfinite(rate_hz) \
                or rate_hz < 0:
            raise ValueError(f"rate_hz (Hz) must be finite and >= 0, got {rate_hz!r}")
        interval_us = -1.0 if rate_hz == 0 else 1e6 / float(rate_hz)
        return self.send_command_long(mav2.MAV_CMD_SET_MESSAGE_INTERVAL, (float(message_id), interval_us), now_s)

    # ------------------------------------------------------------------ internals

    def _note_request(self) -> None:
        """A command or parameter request went out: the vehicle should answer (see signing_problem)."""
        if self._first_request_s is None:
            self._first_request_s = self._now_s

    def _set_now(self, now_s: float) -> None:
        if type(now_s) is float and math.isfinite(now_s):
            self._now_s = now_s
            return
        if not isinstance(now_s, numbers.Real) or not math.isfinite(now_s):
            raise ValueError(f"now_s (s) must be finite, got {now_s!r}")
        self._now_s = float(now_s)

    def _send(self, msg: Any) -> bool:
        if self._closed:
            self._c["unsent"] += 1
            self._snapshot = None
            return False
        self._codec.send(msg)  # packs, then calls _Sink.write -> _on_packet_out
        self._snapshot = None
        return self._last_write_ok

    def _send_packed(self, buf: bytes) -> bool:
        """_send for a packet already framed by :func:`pack_v2`."""
        if self._closed:
            self._c["unsent"] += 1
            self._snapshot = None
            return False
        self._on_packet_out(buf)
        self._snapshot = None
        return self._last_write_ok

    def _on_packet_out(self, buf: bytes) -> None:
        ok = self._wire.write(buf)
        self._last_write_ok = ok
        self._last_write_realtime_ns = time.time_ns() if ok else None  # before the tlog write
        if ok:
            self._c["sent"] += 1
            self._log(buf)
        else:
            self._c["unsent"] += 1

    def _log(self, buf: bytes | bytearray) -> None:
        if self.tlog is not None:
            self.tlog.write(buf, self._now_s)


_SAT = mav2.MAVLink_set_attitude_target_message
_V2_HEADER = struct.Struct("<BBBBBBBHB")
_SIGN_BLOCK = struct.Struct("<BQ")
_CRC16 = struct.Struct("<H")


def pack_v2(codec: Any, msg_id: int, crc_extra: int, payload: bytes) -> bytes:
    """One MAVLink 2 packet from a message's packed payload, byte for byte what pymavlink's
    ``MAVLink_message._pack`` makes (trailing zero bytes trimmed, CRC with the message's extra byte,
    signed when the codec signs), with ``MAVLink.send``'s sequence number and counters.

    The per-tick setpoint goes through this instead of pymavlink's message object (about 3x less
    time; tests compare the packets with pymavlink's, signed and unsigned). ``codec`` is the link's
    pymavlink ``MAVLink``; it has no send callback (the link never sets one)."""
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


def _finite_rates(rates: Any) -> tuple[float, float, float]:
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


def _all_finite(vals: Iterable[Any]) -> bool:
    return all(math.isfinite(float(v)) for v in vals)


@dataclass(frozen=True)
class ParameterReadout:
    """What :func:`read_parameters` got: the values, the names still missing, and whether the vehicle spoke."""

    values: Mapping[str, ParameterValue]
    missing: tuple[str, ...]
    heartbeat: bool
    attempts: int
    """Request rounds sent."""


def read_parameters(link: MavlinkLink, names: Iterable[str], *, link_wait_s: float = 10.0,
                    timeout_s: float = 1.0, attempts: int = 3, clock: Any = time.monotonic,
                    sleep: Any = time.sleep, poll_period_s: float = 0.01) -> ParameterReadout:
    """Read parameters by name, blocking: wait up to link_wait_s [s] for a vehicle HEARTBEAT (its
    autopilot decides how integers are encoded), then send PARAM_REQUEST_READ for each missing name,
    wait up to timeout_s [s] for the answers, and ask again for what is missing, up to attempts rounds.

    Sends our GCS heartbeat meanwhile. A name never answered is reported in ``missing``, never guessed."""
    wanted = list(dict.fromkeys(names))
    for name in wanted:
        param_id_bytes(name)  # validates before anything is sent
    if not timeout_s > 0 or not link_wait_s >= 0 or attempts < 1:
        raise ValueError("read_parameters: timeout_s (s) must be > 0, link_wait_s (s) >= 0, attempts >= 1")

    def tick() -> VehicleLinkState:
        now = clock()
        link.send_heartbeat(now)
        return link.poll(now)

    start = clock()
    state = tick()
    while state.autopilot is None and clock() - start < link_wait_s:
        sleep(poll_period_s)
        state = tick()
    if state.autopilot is None:
        return ParameterReadout(types.MappingProxyType({}), tuple(wanted), False, 0)
    got: dict[str, ParameterValue] = {}
    rounds = 0
    while rounds < attempts:
        missing = [n for n in wanted if n not in got]
        if not missing:
            break
        rounds += 1
        asked_s = clock()
        for name in missing:
            link.request_parameter(name, asked_s)
        while clock() - asked_s < timeout_s and any(n not in got for n in missing):
            sleep(poll_period_s)
            state = tick()
            for name in missing:
                p = state.parameters.get(name)
                if p is not None and p.received_s >= asked_s:  # an answer to this round, not an old value
                    got[name] = p
    return ParameterReadout(types.MappingProxyType(dict(got)), tuple(n for n in wanted if n not in got), True,
                            rounds)
