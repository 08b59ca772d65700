"""NatNet (OptiTrack Motive) stand-in for the simulator: unicast or multicast.

One UDP socket bound to (host, command_port) answers NAT_CONNECT with
NAT_SERVERINFO (which says where the data goes), NAT_REQUEST_MODELDEF with the
configured rigid-body names, takes keep-alives, and `send_frame` streams
NAT_FRAMEOFDATA: in unicast to every connected client (as Motive does in
unicast mode), in multicast to one group and port whoever listens (Motive's
default, 239.255.42.99:1511), from a second socket whose interface, TTL and
loopback are set for it. It speaks bitstreams 3.0, 3.1, 4.0, 4.1 and 4.2
(`sim_bridge.natnet_encoder.ENCODABLE_VERSIONS`) and answers what OptiTrack's SDK clients
ask on connecting (FrameRate, AnalogSamplesPerMocapFrame, Bitstream, echo
requests, discovery); other requests get NAT_UNRECOGNIZED_REQUEST with the
server's sender block, as Motive replies.

It knows no physics: the world hands it poses already in the mocap frame
(Y-up, like Motive's default; the world maps them with `sim_bridge.sim_frames`).
The bytes are the simulator's own (`sim_bridge.natnet_encoder` out,
`sim_bridge.natnet_requests` in), written apart from the GCS client's codec so
that the two check each other.

Non-blocking: the owner calls `service(now_s)` from its loop. Garbage or
truncated datagrams are dropped and counted, never raised.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import Sequence

from gcs.io.transport import Address, DatagramTransport, UdpTransport, is_multicast
from sim_bridge import natnet_encoder as wire
from sim_bridge import natnet_requests as req


@dataclass(frozen=True)
class MocapServerConfig:
    """Server identity, streamed bodies and where frames go. Port 0 binds a free port (tests)."""

    host: str = "127.0.0.1"
    command_port: int = 1510
    version: wire.Version = (4, 1)
    app_name: str = "Motive"
    app_version: wire.Version4 = (3, 1, 0, 0)
    bodies: tuple[tuple[str, int], ...] = (("vehicle", 1), ("ball", 2))
    """(name, id) of every rigid body the server describes and streams."""
    clock_frequency_hz: int = 10_000_000
    """Tick rate of the high-resolution timestamps (Windows QPC is 10 MHz)."""
    client_timeout_s: float = 5.0
    """Clients silent (no connect / keep-alive) this long stop receiving unicast frames."""
    client_data_port: int | None = None
    """Unicast only: if set, frames go to (client host, this port) instead of the
    client's command address: emulates a client with a separate data socket."""
    multicast_group: str | None = None
    """None: unicast. Else frames go to (multicast_group, data_port)."""
    data_port: int = 1511
    multicast_interface: str | None = None
    """IPv4 address of the interface multicast leaves on (None = host)."""
    multicast_ttl: int = 1
    frame_rate_hz: float | None = None
    """Answer to the "FrameRate" request (None: not known, request unrecognized)."""
    max_datagrams_per_service: int = 512
    max_clients: int = 16
    """NAT_CONNECTs from further addresses are refused (counted unexpected)."""

    def __post_init__(self) -> None:
        if tuple(self.version) not in wire.ENCODABLE_VERSIONS:
            raise ValueError(
                f"MocapServerConfig.version must be one of {wire.ENCODABLE_VERSIONS}, got {self.version!r}"
            )
        names = [n for n, _ in self.bodies]
        ids = [i for _, i in self.bodies]
        if len(set(names)) != len(names) or len(set(ids)) != len(ids):
            raise ValueError("MocapServerConfig.bodies: names and ids must be unique")
        if not self.client_timeout_s > 0:
            raise ValueError(f"MocapServerConfig.client_timeout_s must be > 0 s, got {self.client_timeout_s!r}")
        if self.max_clients < 1:
            raise ValueError("MocapServerConfig.max_clients must be >= 1")
        if self.clock_frequency_hz <= 0:
            raise ValueError("MocapServerConfig.clock_frequency_hz must be > 0 Hz")
        if self.multicast_group is not None and not is_multicast(self.multicast_group):
            raise ValueError(f"MocapServerConfig.multicast_group {self.multicast_group!r} is not a multicast address")
        if not 1 <= self.data_port <= 65535:
            raise ValueError(f"MocapServerConfig.data_port must be a UDP port, got {self.data_port!r}")
        if not 0 <= self.multicast_ttl <= 255:
            raise ValueError(f"MocapServerConfig.multicast_ttl must be in 0..255, got {self.multicast_ttl!r}")

    @property
    def multicast(self) -> bool:
        return self.multicast_group is not None


@dataclass(frozen=True)
class BodyPose:
    """A rigid body's pose for one frame, in the mocap frame (Y-up)."""

    name: str
    position_m: wire.Vec3
    orientation_xyzw: wire.Quat = (0.0, 0.0, 0.0, 1.0)
    tracking_valid: bool = True
    mean_error_m: float = 0.0


@dataclass(frozen=True)
class MocapServerCounters:
    """Snapshot of the server's traffic since construction."""

    datagrams_received: int = 0
    garbage_dropped: int = 0
    unexpected_dropped: int = 0
    skipped_bytes: int = 0
    """Unknown bytes in requests (e.g. the NUL OptiTrack's clients add) skipped by the decoder."""
    connects: int = 0
    modeldef_requests: int = 0
    keepalives: int = 0
    requests_answered: int = 0
    requests_unrecognized: int = 0
    frames_sent: int = 0
    """Frames built by `send_frame` and put on the wire (one per call, whatever the client count)."""
    frames_withheld: int = 0
    """Frames numbered but not transmitted (`send_frame(..., transmit=False)`: lost on the wire)."""
    datagrams_sent: int = 0
    send_errors: int = 0
    clients_timed_out: int = 0


class MocapServer:
    """NatNet server on loopback (see module docstring)."""

    def __init__(self, config: MocapServerConfig = MocapServerConfig(), transport: DatagramTransport | None = None,
                 data_transport: DatagramTransport | None = None):
        """`transport` is the command socket; `data_transport` sends multicast
        frames (default: a UDP socket set up for the configured interface and
        TTL). Injected transports stay the caller's."""
        self.config = config
        self._version: wire.Version = (int(config.version[0]), int(config.version[1]))
        self._owned: list[DatagramTransport] = []
        if transport is None:
            transport = UdpTransport((config.host, config.command_port))
            self._owned.append(transport)
        self._sock = transport
        self._data: DatagramTransport | None = None
        if config.multicast:
            if data_transport is None:
                try:
                    sender = UdpTransport((config.host, 0))
                    sender.enable_multicast_send(config.multicast_interface or config.host, config.multicast_ttl)
                except OSError:
                    self.close()
                    raise
                self._owned.append(sender)
                data_transport = sender
            self._data = data_transport
        self._ids = dict(config.bodies)
        self._clients: dict[Address, float] = {}  # address -> last heard [s]
        self._frame_number = 0
        self._last_frame: bytes | None = None
        self._c = dict.fromkeys(MocapServerCounters.__dataclass_fields__, 0)
        self._closed = False

    @property
    def address(self) -> Address:
        """The bound (host, port); with port 0 in the config, the port chosen."""
        return self._sock.address

    @property
    def port(self) -> int:
        return self.address[1]

    @property
    def version(self) -> wire.Version:
        return self._version

    @property
    def data_address(self) -> Address | None:
        """(group, port) frames are multicast to, None in unicast."""
        if self.config.multicast_group is None:
            return None
        return (self.config.multicast_group, self.config.data_port)

    @property
    def clients(self) -> tuple[Address, ...]:
        return tuple(self._clients)

    @property
    def counters(self) -> MocapServerCounters:
        return MocapServerCounters(**self._c)

    @property
    def sender(self) -> wire.Sender:
        app_version: wire.Version4 = tuple(int(x) for x in self.config.app_version)  # type: ignore[assignment]
        return wire.Sender(self.config.app_name, app_version, (self._version[0], self._version[1], 0, 0))

    @property
    def server_info(self) -> wire.ServerInfo:
        c = self.config
        group = tuple(int(x) for x in (c.multicast_group or "239.255.42.99").split("."))
        connection = wire.ConnectionInfo(
            clock_frequency_hz=c.clock_frequency_hz,
            data_port=c.data_port if c.multicast else self.port,  # unicast frames leave from the command socket
            multicast=c.multicast,
            multicast_group=group,  # type: ignore[arg-type]
        )
        return wire.ServerInfo(self.sender, connection)

    @property
    def model(self) -> wire.ModelDef:
        return wire.ModelDef(tuple(wire.RigidBodyDescription(name, body_id) for name, body_id in self.config.bodies))

    # -- loop --------------------------------------------------------------

    def service(self, now_s: float) -> None:
        """Answer every waiting request; forget clients that went silent."""
        if self._closed:
            return
        for _ in range(self.config.max_datagrams_per_service):
            try:
                item = self._sock.recvfrom()
            except OSError:
                self._c["send_errors"] += 1  # a transport that does not swallow ICMP errors
                continue
            if item is None:
                break
            data, addr = item
            self._c["datagrams_received"] += 1
            self._handle(data, addr, now_s)
        for addr, heard in list(self._clients.items()):
            if now_s - heard > self.config.client_timeout_s:
                del self._clients[addr]
                self._c["clients_timed_out"] += 1

    def send_frame(self, bodies: Sequence[BodyPose], t_s: float, transmit: bool = True,
                   markers: Sequence[wire.LabeledMarker] = ()) -> int:
        """Stream one NAT_FRAMEOFDATA with `bodies` at server time `t_s` [s]: to
        the multicast group, or to every connected client. With `transmit`
        False the frame is numbered but lost on the wire (clients see the gap).
        `markers` go into the labeled-marker list (mocap frame, as Motive sends
        unlabeled markers: model id 0 in the id's high 16 bits, params 0x12).
        Every stamp of the frame is `t_s`: pass the capture time, also for a
        frame sent late. Returns the frame number used."""
        if not math.isfinite(t_s) or t_s < 0:
            raise ValueError(f"send_frame: t_s must be finite and >= 0 s, got {t_s!r}")
        labeled = tuple(markers)
        for m in labeled:
            if not isinstance(m, wire.LabeledMarker) or not all(math.isfinite(float(v)) for v in m.position_m):
                raise ValueError(f"send_frame: markers must be natnet_encoder.LabeledMarker with a finite position, "
                                 f"got {m!r}")
        rigid = []
        for b in bodies:
            if b.name not in self._ids:
                raise ValueError(f"send_frame: unknown body {b.name!r}; configured: {sorted(self._ids)}")
            rigid.append(
                wire.RigidBody(
                    body_id=self._ids[b.name],
                    position_m=tuple(float(v) for v in b.position_m),  # type: ignore[arg-type]
                    orientation_xyzw=tuple(float(v) for v in b.orientation_xyzw),  # type: ignore[arg-type]
                    mean_error_m=float(b.mean_error_m),
                    params=1 if b.tracking_valid else 0,
                )
            )
        self._frame_number += 1
        ticks = int(round(t_s * self.config.clock_frequency_hz))
        extra: dict[str, int] = {}
        if self._version >= (4, 1):  # the precision (PTP) timestamp: whole seconds, fraction in 2**-32 s
            whole = int(math.floor(t_s))
            frac = min(int((t_s - whole) * 2**32), 2**32 - 1)
            extra = {"precision_timestamp_s": whole & 0xFFFFFFFF, "precision_timestamp_frac": frac}
        frame = wire.Frame(
            frame_number=self._frame_number,
            rigid_bodies=tuple(rigid),
            labeled_markers=labeled,
            timestamp_s=float(t_s),
            mid_exposure_ticks=ticks,
            data_received_ticks=ticks,
            transmit_ticks=ticks,
            **extra,
        )
        data = wire.encode_frame(frame, self._version)
        self._last_frame = data
        if not transmit:
            self._c["frames_withheld"] += 1
            return self._frame_number
        self._c["frames_sent"] += 1
        if self._data is not None:
            self._sendto(data, (self.config.multicast_group, self.config.data_port), self._data)  # type: ignore[arg-type]
            return self._frame_number
        for addr in list(self._clients):
            dest = addr if self.config.client_data_port is None else (addr[0], self.config.client_data_port)
            self._sendto(data, dest)
        return self._frame_number

    def close(self) -> None:
        """Close the sockets this server opened."""
        self._closed = True
        for t in self._owned:
            try:
                t.close()
            except OSError:
                pass
        self._owned.clear()

    def __enter__(self) -> MocapServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------

    def _sendto(self, data: bytes, addr: Address, transport: DatagramTransport | None = None) -> None:
        try:
            (transport or self._sock).sendto(data, addr)
            self._c["datagrams_sent"] += 1
        except OSError:
            self._c["send_errors"] += 1

    def _answer(self, command: str) -> bytes | None:
        """The NAT_RESPONSE payload for a text request, None if not understood."""
        name = command.split(",", 1)[0].strip().lower()
        if name == "framerate" and self.config.frame_rate_hz is not None:
            return struct.pack("<f", self.config.frame_rate_hz)
        if name == "analogsamplespermocapframe":
            return struct.pack("<i", 0)
        if command.strip().lower() == "bitstream":
            return f"Bitstream,{self._version[0]}.{self._version[1]}".encode() + b"\0"
        return None

    def _handle(self, data: bytes, addr: Address, now_s: float) -> None:
        try:
            parsed = req.parse_request(data)
        except req.NatNetRequestError:
            self._c["garbage_dropped"] += 1
            return
        self._c["skipped_bytes"] += parsed.skipped_bytes
        msg = parsed.message
        if isinstance(msg, req.Connect):
            if addr not in self._clients and len(self._clients) >= self.config.max_clients:
                self._c["unexpected_dropped"] += 1
                return
            self._c["connects"] += 1
            self._clients[addr] = now_s
            self._sendto(wire.encode_server_info(self.server_info), addr)
        elif isinstance(msg, req.RequestModelDef):
            self._c["modeldef_requests"] += 1
            if addr in self._clients:
                self._clients[addr] = now_s
            self._sendto(wire.encode_model(self.model, self._version), addr)
        elif isinstance(msg, req.KeepAlive):
            self._c["keepalives"] += 1
            if addr in self._clients:
                self._clients[addr] = now_s
        elif isinstance(msg, req.Disconnect):
            self._clients.pop(addr, None)
        elif isinstance(msg, req.Discovery):
            self._sendto(wire.encode_server_info(self.server_info), addr)
        elif isinstance(msg, req.EchoRequest):
            ticks = int(now_s * self.config.clock_frequency_hz) & 0xFFFFFFFFFFFFFFFF
            self._sendto(wire.encode_echo_response(msg.request_ticks, ticks), addr)
        elif isinstance(msg, req.RequestFrameOfData) and self._last_frame is not None:
            self._c["requests_answered"] += 1
            self._sendto(self._last_frame, addr)
        elif isinstance(msg, req.Request) and (reply := self._answer(msg.command)) is not None:
            self._c["requests_answered"] += 1
            self._sendto(wire.encode_response(reply), addr)
        elif isinstance(msg, (req.Request, req.RequestFrameOfData)):
            self._c["requests_unrecognized"] += 1
            self._sendto(wire.encode_unrecognized_request(self.sender), addr)
        else:
            self._c["unexpected_dropped"] += 1
