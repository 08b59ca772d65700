"""The MAVLink link to the vehicle: offboard body-rate control over MAVLink 2.

:class:`MavlinkLink` owns no thread and never blocks. The caller's tick calls ``poll(now_s)``,
which drains everything waiting on the wire, decodes it with pymavlink's MAVLink 2 codec
(``pymavlink.dialects.v20.common``) and folds it into a frozen :class:`VehicleLinkState` snapshot;
``send_*`` encode and write at once. Time is injected (``now_s``, seconds on the caller's clock), so
lockstep runs use a virtual clock. It is the :class:`gcs.io.vehicle.VehicleLink` the loop drives.

Two ways to reach the vehicle, one message handling (the wires: :mod:`gcs.io.mavlink.wire`):

- :meth:`MavlinkLink.from_url`: any pymavlink connection string (``udpin:``, ``udpout:``, ``tcp:``,
  a serial device...) so ``gcs fly`` talks to any autopilot.
- :meth:`MavlinkLink.from_transport`: a :class:`gcs.io.transport.DatagramTransport` (UDP or
  :class:`~gcs.io.transport.MemoryNetwork`) plus the vehicle address; when the address is None it
  is learnt from the first packet of the vehicle.

What differs between autopilots (the custom mode, how the setpoint mode is asked for, the setpoint's
type mask, which telemetry to ask for and when, the parameter encoding, where arming refusals are
explained) is the link's :class:`gcs.io.vehicle.AutopilotDialect`: PX4's (:data:`gcs.io.px4.PX4`) by
default, the one ``mavlink.autopilot`` names with :meth:`MavlinkLink.from_config`, or an
:class:`gcs.io.vehicle.AutoDialect` that the vehicle's first HEARTBEAT resolves. A HEARTBEAT from another
autopilot than the link's (or one the automatic choice does not know, or a change of autopilot) is
refused: not counted as the vehicle's, said once by :meth:`MavlinkLink.autopilot_problem`, and the link
arms nothing and asks for no mode from then on; until the autopilot is known the link sends no
setpoint and asks for nothing. Messages and their records: :mod:`gcs.io.mavlink.messages`;
parameters: :mod:`gcs.io.mavlink.parameters`.

Commands take FLU body rates and mass-normalised thrust [m/s^2] and convert through
``frames.frd_from_flu_rate_floats`` and :class:`gcs.io.thrust_map.ThrustMap`, the only places that
do so. Everything sent and received can be copied to a .tlog (:class:`gcs.log.TlogWriter`).

Bad input never raises out of ``poll``: garbage, bad CRCs, truncated datagrams, unknown message ids,
packets from other systems or components and non-finite telemetry are dropped and counted in
:class:`LinkCounters`. Non-finite commands raise ValueError before anything is sent.

Signing (``mavlink.signing_key_file``, :mod:`gcs.io.signing`): everything sent is signed and only
verified packets are accepted (nothing unsigned: a spoofed heartbeat could fake the armed state). A
key mismatch shows as the vehicle's packets failing verification (or arriving unsigned) while no
heartbeat verifies; :meth:`MavlinkLink.signing_problem` then says so in one sentence.
"""

from __future__ import annotations

import collections
import math
import numbers
import os
import time
import types
from dataclasses import dataclass, field
from typing import Any, Callable, Deque, Iterable, Mapping, Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mav2

from gcs.io import frames
from gcs.io.mavlink import messages as msgs
from gcs.io.mavlink.messages import (AttitudeQuaternionTelemetry, AttitudeTargetTelemetry, AttitudeTelemetry,
                                     CommandAck, Heartbeat, LocalPositionNed, SentAttitudeTarget, StatusText)
from gcs.io.mavlink.autopilots import dialect_for
from gcs.io.mavlink.parameters import (ParameterValue, ParamValueError, decode_param_value, encode_param,
                                       param_id_bytes)
from gcs.io.mavlink.wire import MavutilWire, PacketParser, TransportWire, Wire
from gcs.io.px4 import PX4
from gcs.io.signing import (BAD_SIGNATURE, UNSIGNED, LinkSigning, packet_source, rejection_reason,
                            signing_from_file)
from gcs.io.thrust_map import ThrustMap
from gcs.io.transport import Address, DatagramTransport
from gcs.io.vehicle import AutoDialect, AutopilotDialect

RESTART_BACKSTEP_MS = 1000
"""time_boot_ms going back by more than this [ms] is a vehicle restart, not a late packet."""
TELEMETRY_RETRY_S = 5.0
"""A dialect that streams only when asked (``telemetry_at_link_up``) is asked again once neither a request
nor any of its telemetry has been seen for this long [s]: the request or its answer was lost, or the
autopilot rebooted and forgot it (a HEARTBEAT carries no boot clock to tell)."""
HEARTBEAT_GAP_S = 1.5
"""A dialect that streams only when asked is asked again at a heartbeat after this long without one [s] (one
and a half periods of ArduPilot's 1 Hz heartbeat): a silent vehicle may have rebooted and forgotten the
request, and its boot clock then shows the restart."""
SIGNING_DIAGNOSIS_S = 2.0
"""Refused packets from the vehicle for this long with no heartbeat accepted = a signing mismatch [s]
(two PX4 heartbeat periods)."""


class TlogSink(Protocol):
    """What the link needs from a .tlog writer (see :class:`gcs.log.TlogWriter`)."""

    def write(self, packet: bytes | bytearray, t_s: float) -> None: ...


# =========================================================================== settings and snapshots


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
            heartbeat_timeout_s=mavlink_config.heartbeat_timeout_s,
            heartbeat_period_s=mavlink_config.heartbeat_period_s)
        kw.update(overrides)
        return cls(**kw)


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
    wrong_autopilot: int = 0
    """Vehicle HEARTBEATs refused for their MAV_AUTOPILOT (not the link's autopilot; see autopilot_problem)."""


@dataclass(frozen=True)
class VehicleLinkState:
    """Everything known about the vehicle from the link, as of the last poll (times on our clock [s])."""

    last_heartbeat_s: float | None = None
    heartbeats: int = 0
    vehicle_type: int | None = None
    """MAV_TYPE from HEARTBEAT."""
    autopilot: int | None = None
    """MAV_AUTOPILOT from HEARTBEAT (12 = PX4, 3 = ArduPilot)."""
    base_mode: int = 0
    custom_mode: int = 0
    mode_name: str | None = None
    """The autopilot's name for the mode (None: no heartbeat, or a mode the dialect does not document)."""
    custom_main_mode: int = 0
    """The main mode in custom_mode, as the link's autopilot dialect reads it (PX4: bits 16-23, 6 = offboard)."""
    custom_sub_mode: int = 0
    """The sub mode in custom_mode (PX4: bits 24-31)."""
    armed: bool = False
    offboard: bool = False
    """In the autopilot's mode that flies our setpoints (PX4 offboard)."""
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


class _PacketSink:
    """The file-like object pymavlink's encoder writes each packed packet to."""

    def __init__(self, on_packet: Callable[[bytes], None]) -> None:
        self._on_packet = on_packet

    def write(self, buf: bytes) -> None:
        self._on_packet(bytes(buf))


# =========================================================================== the link


class MavlinkLink:
    """Offboard link: poll telemetry, send heartbeats, commands and attitude-rate setpoints.

    Build it with :meth:`from_url`, :meth:`from_transport` or :meth:`from_config`."""

    def __init__(self, wire: Wire, settings: LinkSettings, thrust_map: ThrustMap,
                 tlog: TlogSink | None = None, signing: LinkSigning | None = None,
                 dialect: AutopilotDialect | AutoDialect = PX4) -> None:
        self.settings = settings
        self.thrust_map = thrust_map
        self.tlog = tlog
        self.signing = signing
        """None: signing off (we send unsigned and accept signed packets unchecked)."""
        self._auto = dialect if isinstance(dialect, AutoDialect) else None
        self._dialect: AutopilotDialect | None = None if isinstance(dialect, AutoDialect) else dialect
        self._autopilot_problem: str | None = None
        self._telemetry_asked_s: float | None = None
        self._telemetry_seen_s: float | None = None
        self._arm_sent: tuple[float, int] | None = None  # (when, STATUSTEXTs received until then)
        self._wire = wire
        self._parser = PacketParser(wire.datagram, signing)
        self._codec = mav2.MAVLink(_PacketSink(self._on_packet_out), settings.source_system,
                                   settings.source_component)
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
        self._statustext = msgs.StatusTextAssembler()
        self._c = collections.Counter()  # type: collections.Counter[str]
        self._statustexts: Deque[StatusText] = collections.deque(maxlen=settings.statustext_keep)
        self._heartbeat: Heartbeat | None = None
        self._last_heartbeat_s: float | None = None
        self._heartbeats = 0
        self._time_boot_ms: int | None = None
        self._telemetry: dict[str, Any] = {}  # attitude, attitude_quaternion, local_position, attitude_target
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
                 tlog: TlogSink | None = None, signing: LinkSigning | None = None,
                 dialect: AutopilotDialect | AutoDialect = PX4) -> "MavlinkLink":
        """Open a pymavlink connection string (udpin:/udpout:/tcp:/serial device); MAVLink 2 only."""
        from pymavlink import mavutil

        # mavutil picks its dialect module from this variable; our codec is v2 regardless.
        os.environ.setdefault("MAVLINK20", "1")
        conn = mavutil.mavlink_connection(url, source_system=settings.source_system,
                                          source_component=settings.source_component, dialect="common")
        return cls(MavutilWire(conn), settings, thrust_map, tlog, signing, dialect)

    @classmethod
    def from_transport(cls, transport: DatagramTransport, remote: Address | None, settings: LinkSettings,
                       thrust_map: ThrustMap, tlog: TlogSink | None = None,
                       owns_transport: bool = False, signing: LinkSigning | None = None,
                       dialect: AutopilotDialect | AutoDialect = PX4) -> "MavlinkLink":
        """Speak over a datagram transport to ``remote`` (None: learn it from the vehicle's first packet).

        The caller keeps ownership of the transport unless owns_transport."""
        if remote is not None:
            remote = (str(remote[0]), int(remote[1]))
        return cls(TransportWire(transport, remote, owns_transport), settings, thrust_map, tlog, signing, dialect)

    @classmethod
    def from_config(cls, config: Any, transport: DatagramTransport | None = None,
                    remote: Address | None = None, tlog: TlogSink | None = None,
                    owns_transport: bool = False,
                    dialect: AutopilotDialect | AutoDialect | None = None) -> "MavlinkLink":
        """From a ``gcs.config.Config``: over ``transport`` if given, else ``config.mavlink.url``; the
        autopilot ``mavlink.autopilot`` names unless ``dialect`` is given.

        Raises gcs.io.signing.SigningKeyError when mavlink.signing_key_file is set but unusable."""
        if dialect is None:
            dialect = dialect_for(config.mavlink.autopilot)
        settings = LinkSettings.from_config(config.mavlink)
        tm = ThrustMap.from_config(config.vehicle.thrust_map)
        signing = signing_from_file(config.mavlink.signing_key_file)
        if transport is not None:
            return cls.from_transport(transport, remote, settings, tm, tlog, owns_transport=owns_transport,
                                      signing=signing, dialect=dialect)
        return cls.from_url(config.mavlink.url, settings, tm, tlog, signing, dialect)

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
        return self._wire.remote

    @property
    def dialect(self) -> AutopilotDialect | None:
        """The autopilot the link speaks to; None until the vehicle's first HEARTBEAT chose it (auto)."""
        return self._dialect

    # ------------------------------------------------------------------ receiving

    @property
    def state(self) -> VehicleLinkState:
        """Snapshot as of the last poll."""
        if self._snapshot is None:
            self._snapshot = self._build_snapshot()
        return self._snapshot

    @property
    def counters(self) -> LinkCounters:
        """What the link saw and did since it was opened (the snapshot's counters)."""
        return self.state.counters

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
        errors = self._wire.errors
        if got or errors != self._c["wire_errors"]:
            self._c["truncated"] = self._parser.truncated
            self._c["wire_errors"] = errors
            self._snapshot = None  # rebuilt on demand; an idle poll keeps the old snapshot
        return self.state

    def heartbeat_age(self, now_s: float) -> float:
        """Seconds since the vehicle's last heartbeat (inf if none yet)."""
        last = self._last_heartbeat_s
        return math.inf if last is None else now_s - last

    def vehicle_alive(self, now_s: float) -> bool:
        """A vehicle heartbeat arrived within heartbeat_timeout_s."""
        return self.heartbeat_age(now_s) <= self.settings.heartbeat_timeout_s

    def armed_and_offboard(self) -> tuple[bool, bool]:
        """(armed, in offboard) as the last heartbeat says: ``state``'s two flags without building a
        snapshot (the loop asks after each command's sendto)."""
        hb = self._heartbeat
        return (False, False) if hb is None else (hb.armed, hb.offboard)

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
                self._c["bad_crc" if "CRC" in str(msg.reason) else "garbage"] += 1
                continue
            self._log(msg.get_msgbuf())
            if mtype.startswith("UNKNOWN_"):
                self._c["unknown"] += 1
                continue
            self._c["received"] += 1
            if msg.get_srcSystem() != s.target_system:
                self._c["other_system"] += 1
                continue
            if not from_vehicle and addr is not None:
                self._wire.heard_vehicle_at(addr)  # before any handler answers (the request at the first heartbeat)
            from_vehicle = True
            if self.signing is None and msg.get_header().incompat_flags & mav2.MAVLINK_IFLAG_SIGNED:
                self._c["signed_unchecked"] += 1
            if s.target_component and msg.get_srcComponent() != s.target_component:
                self._c["other_component"] += 1
                continue
            boot_ms = getattr(msg, "time_boot_ms", None)  # only some messages carry the boot clock
            if isinstance(boot_ms, int):
                last = self._time_boot_ms
                if last is not None and boot_ms + RESTART_BACKSTEP_MS < last:
                    self._c["vehicle_restarts"] += 1
                    self._telemetry_asked_s = None  # a rebooted autopilot forgets the intervals asked for
                self._time_boot_ms = boot_ms
            handler = self._handlers.get(mtype)
            if handler is not None:
                handler(self, msg)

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
        if self._heartbeat is not None and self._heartbeat.armed:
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

    def autopilot_problem(self) -> str | None:
        """Why the vehicle's autopilot rules it out, in one sentence; None when it does not. Once said it
        stays: from then on the vehicle's heartbeats are refused and the link arms nothing."""
        return self._autopilot_problem

    def _autopilot_of(self, autopilot: int) -> AutopilotDialect | None:
        """The dialect for a vehicle HEARTBEAT's MAV_AUTOPILOT (the automatic choice made at the first one),
        or None after saying why the vehicle is refused."""
        d = self._dialect
        if self._autopilot_problem is None:
            sysid = self.settings.target_system
            if d is None and self._auto is not None:
                d = self._auto.for_autopilot(autopilot)
                if d is None:
                    self._autopilot_problem = (
                        f"the vehicle (system {sysid}) runs {_autopilot_name(autopilot)}, neither of "
                        f"{self._auto.names} (mavlink.autopilot: auto): its modes and setpoints are unknown here")
                else:
                    self._dialect = d
            elif d is not None and autopilot != d.mav_autopilot:
                was = ("its autopilot changed under us" if self._auto is not None and self._heartbeats
                       else f"mavlink.autopilot is {d.key or d.name}")
                self._autopilot_problem = (
                    f"the vehicle (system {sysid}) says it runs {_autopilot_name(autopilot)}, not {d.name} "
                    f"({was}): its heartbeats are refused and nothing is armed")
        if self._autopilot_problem is not None:
            self._c["wrong_autopilot"] += 1
            return None
        return d

    def _on_heartbeat(self, m: Any) -> None:
        self._refused_since_s = None  # heard (and, with a key, verified): no mismatch
        self._refused.clear()
        dialect = self._autopilot_of(int(m.autopilot))
        if dialect is None:
            return
        silent = self._last_heartbeat_s is not None and self._now_s - self._last_heartbeat_s > HEARTBEAT_GAP_S
        self._last_heartbeat_s = self._now_s
        self._heartbeats += 1
        self._heartbeat = msgs.decode_heartbeat(m, dialect)
        if dialect.telemetry_at_link_up and (silent or self._telemetry_due()) and self.request_telemetry(self._now_s):
            self._telemetry_asked_s = self._now_s  # a request that could not be written is tried at the next heartbeat

    def _telemetry_due(self) -> bool:
        """Never asked (or the vehicle restarted), or neither a request nor telemetry for TELEMETRY_RETRY_S."""
        asked, seen = self._telemetry_asked_s, self._telemetry_seen_s
        if asked is None:
            return True
        return self._now_s - max(asked, seen if seen is not None else asked) >= TELEMETRY_RETRY_S

    def _on_command_ack(self, m: Any) -> None:
        if int(m.target_system) not in (0, self.settings.source_system):
            self._c["not_for_us"] += 1
            return
        ack = msgs.decode_command_ack(m, self._now_s)
        self._acks_view = None
        self._acks[ack.command] = ack
        if ack.result != mav2.MAV_RESULT_IN_PROGRESS:
            self._confirmation.pop(ack.command, None)

    def _on_statustext(self, m: Any) -> None:
        text = self._statustext.add(m, self._now_s)
        if text is not None:
            self._statustexts.append(text)
            self._c["statustexts_total"] += 1

    def _keep_telemetry(self, key: str, record: Any) -> None:
        """The latest decoded telemetry record under key; None (a non-finite message) is counted, dropped."""
        if record is None:
            self._c["non_finite"] += 1
            return
        self._telemetry[key] = record
        self._telemetry_seen_s = self._now_s

    def _on_param_value(self, m: Any) -> None:
        d = self._dialect
        if d is None or self._heartbeat is None or self._autopilot_problem is not None:
            self._c["bad_param"] += 1  # the encoding of integers depends on the autopilot
            return
        try:
            p = decode_param_value(m, d.param_encoding, self._now_s)
        except ParamValueError:
            self._c["bad_param"] += 1
            return
        self._params_view = None
        self._params[p.name] = p

    _handlers = {
        "HEARTBEAT": _on_heartbeat,
        "COMMAND_ACK": _on_command_ack,
        "STATUSTEXT": _on_statustext,
        "ATTITUDE": lambda self, m: self._keep_telemetry("attitude", msgs.decode_attitude(m, self._now_s)),
        "ATTITUDE_QUATERNION": lambda self, m: self._keep_telemetry(
            "attitude_quaternion", msgs.decode_attitude_quaternion(m, self._now_s)),
        "LOCAL_POSITION_NED": lambda self, m: self._keep_telemetry(
            "local_position", msgs.decode_local_position_ned(m, self._now_s)),
        "ATTITUDE_TARGET": lambda self, m: self._keep_telemetry(
            "attitude_target", msgs.decode_attitude_target(m, self._now_s)),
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
        hb, t = self._heartbeat, self._telemetry
        beat: dict[str, Any] = {} if hb is None else dict(
            vehicle_type=hb.vehicle_type, autopilot=hb.autopilot, base_mode=hb.base_mode,
            custom_mode=hb.custom_mode, custom_main_mode=hb.custom_main_mode, custom_sub_mode=hb.custom_sub_mode,
            mode_name=hb.mode_name, armed=hb.armed, offboard=hb.offboard, system_status=hb.system_status)
        return VehicleLinkState(
            last_heartbeat_s=self._last_heartbeat_s, heartbeats=self._heartbeats, **beat,
            acks=self._acks_view, commands_sent_s=self._sent_view,
            statustexts=tuple(self._statustexts), statustexts_total=int(c["statustexts_total"]),
            attitude=t.get("attitude"), attitude_quaternion=t.get("attitude_quaternion"),
            local_position=t.get("local_position"), attitude_target=t.get("attitude_target"),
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
        """Send SET_ATTITUDE_TARGET (the dialect's body-rate type mask: body rates FRD + normalised thrust).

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
        p, q, r = msgs.finite_rates(body_rates_flu_radps)
        throttle, clipped = self.thrust_map.throttle_clipped(float(thrust_mps2))
        rates_frd = frames.frd_from_flu_rate_floats(p, q, r)
        self._set_now(now_s)
        boot_ms = msgs.time_boot_ms(now_s)
        s = self.settings
        if clipped:
            self._c["thrust_clipped"] += 1
        d = self._dialect
        if d is None:  # the autopilot is not known yet: whose type mask and thrust?
            self._c["unsent"] += 1
            self._snapshot = None
            ok = False
        else:
            ok = self._send_packed(msgs.pack_set_attitude_target(
                self._codec, boot_ms, rates_frd, throttle, s.target_system, s.target_component,
                d.attitude_target_type_mask))
        return SentAttitudeTarget(time_boot_ms=boot_ms, thrust_mps2=float(thrust_mps2), throttle=throttle,
                                  throttle_clipped=clipped, body_rates_frd_radps=rates_frd, sent=ok,
                                  written_realtime_ns=self._last_write_realtime_ns if ok else None)

    def send_command_long(self, command: int, params: Iterable[float] = (), now_s: float | None = None) -> bool:
        """COMMAND_LONG to the autopilot; params (up to 7) padded with 0. The confirmation
        field counts re-sends of a command that has not been answered yet."""
        ps = msgs.command_long_params(params)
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
        """MAV_CMD_COMPONENT_ARM_DISARM (400), param1 = 1; not sent (False) while the autopilot is unknown
        or ruled out (:meth:`autopilot_problem`)."""
        if self._dialect is None or self._autopilot_problem is not None:
            return False
        ok = self.send_command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0), now_s)
        self._arm_sent = (self._now_s, int(self._c["statustexts_total"]))
        return ok

    def arming_refusal(self) -> str | None:
        """Why the autopilot refused our last arm request, in one sentence: its COMMAND_ACK result and
        the STATUSTEXTs since the request that begin with one of the dialect's refusal prefixes
        (ArduPilot: "PreArm:", "Arm:"); None while no refusal has come."""
        sent, d = self._arm_sent, self._dialect
        if sent is None or d is None:
            return None
        sent_s, texts_before = sent
        ack = self._acks.get(mav2.MAV_CMD_COMPONENT_ARM_DISARM)
        if ack is None or ack.received_s < sent_s or ack.result in (mav2.MAV_RESULT_ACCEPTED,
                                                                   mav2.MAV_RESULT_IN_PROGRESS):
            return None
        result = mav2.enums["MAV_RESULT"][ack.result].name if ack.result in mav2.enums["MAV_RESULT"] \
            else f"result {ack.result}"
        since = list(self._statustexts)[max(0, len(self._statustexts) - (int(self._c["statustexts_total"])
                                                                       - texts_before)):]
        reasons = list(dict.fromkeys(t.text for t in since if t.text.startswith(d.arming_refusal_prefixes)))
        why = f": {'; '.join(reasons)}" if reasons else " (it gave no reason)"
        return f"{d.name} refused to arm ({result}){why}"

    def disarm(self, now_s: float | None = None, force: bool = False) -> bool:
        """MAV_CMD_COMPONENT_ARM_DISARM (400), param1 = 0; force (param2 = 21196) disarms in flight."""
        return self.send_command_long(mav2.MAV_CMD_COMPONENT_ARM_DISARM,
                                      (0.0, msgs.FORCE_ARM_DISARM_MAGIC if force else 0.0), now_s)

    def land(self, now_s: float | None = None) -> bool:
        """MAV_CMD_NAV_LAND (21): land where it is, on the autopilot's own estimate."""
        return self.send_command_long(mav2.MAV_CMD_NAV_LAND, (), now_s)

    def set_offboard(self, now_s: float | None = None) -> bool:
        """MAV_CMD_DO_SET_MODE (176) to the mode that flies our setpoints, with the dialect's params
        (PX4: MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, main mode 6 = offboard, sub mode 0; ArduPilot: mode 20,
        GUIDED_NOGPS); not sent (False) while the autopilot is unknown or ruled out."""
        if self._dialect is None or self._autopilot_problem is not None:
            return False
        return self.send_command_long(mav2.MAV_CMD_DO_SET_MODE, self._dialect.set_mode_params, now_s)

    def request_parameter(self, name: str, now_s: float | None = None) -> bool:
        """PARAM_REQUEST_READ by name (param_index -1); the answer arrives in ``state.parameters``.

        Raises ValueError for a name that param_id (char[16], ASCII) cannot carry."""
        raw = param_id_bytes(name)
        if now_s is not None:
            self._set_now(now_s)
        self._note_request()
        s = self.settings
        return self._send(self._codec.param_request_read_encode(s.target_system, s.target_component, raw, -1))

    def set_parameter(self, name: str, value: int | float, param_type: int, now_s: float | None = None) -> bool:
        """PARAM_SET of a value of MAV_PARAM_TYPE param_type, encoded as the dialect says; the vehicle's
        PARAM_VALUE echo arrives in ``state.parameters``. False (nothing sent) while the autopilot is
        unknown; ValueError for a name param_id cannot carry or a value its type cannot."""
        raw = param_id_bytes(name)
        d = self._dialect
        if d is None:
            return False
        field = encode_param(value, param_type, d.param_encoding)
        if now_s is not None:
            self._set_now(now_s)
        self._note_request()
        s = self.settings
        return self._send(self._codec.param_set_encode(s.target_system, s.target_component, raw, field,
                                                       int(param_type)))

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

    def request_telemetry(self, now_s: float | None = None) -> int:
        """Ask for every stream of the dialect's telemetry_hz; how many requests were written
        (PX4: none are needed; none either while the autopilot is unknown). A dialect with
        telemetry_at_link_up is asked by the link itself at the first heartbeat and after a restart."""
        d = self._dialect
        if d is None:
            return 0
        return sum(self.request_message_interval(mid, hz, now_s) for mid, hz in d.telemetry_hz.items())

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
        """Pack and write a pymavlink message (MAVLink.send packs it, then writes to _PacketSink)."""
        if self._closed:
            self._c["unsent"] += 1
            self._snapshot = None
            return False
        self._codec.send(msg)
        self._snapshot = None
        return self._last_write_ok

    def _send_packed(self, buf: bytes) -> bool:
        """_send for a packet already framed by :func:`gcs.io.mavlink.messages.pack_v2`."""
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


def _autopilot_name(autopilot: int) -> str:
    """A MAV_AUTOPILOT for messages: its enum name with the number."""
    entry = mav2.enums["MAV_AUTOPILOT"].get(autopilot)
    return f"{entry.name} ({autopilot})" if entry is not None else f"MAV_AUTOPILOT {autopilot}"


__all__ = ["RESTART_BACKSTEP_MS", "TELEMETRY_RETRY_S", "SIGNING_DIAGNOSIS_S", "TlogSink", "LinkSettings", "LinkCounters",
           "VehicleLinkState", "MavlinkLink"]
