"""NatNet (OptiTrack Motive) stand-in for the simulator: a unicast server.

One UDP socket bound to (host, command_port) answers NAT_CONNECT with
NAT_SERVERINFO, NAT_REQUEST_MODELDEF with the configured rigid-body names,
takes keep-alives, and `send_frame` streams NAT_FRAMEOFDATA to every connected
client, as Motive does in unicast mode. It knows no physics: the world hands it
poses already in the mocap frame (Y-up, like Motive's default); the axis
mapping lives in `gcs.io.frames`. The wire format is `gcs.io.natnet`, the same
codec the GCS client uses.

Non-blocking: the owner calls `service(now_s)` from its loop. Garbage,
truncated or oversized datagrams are dropped and counted, never raised.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

from gcs.io import natnet
from gcs.io.transport import Address, DatagramTransport, UdpTransport


@dataclass(frozen=True)
class MocapServerConfig:
    """Server identity and streamed bodies. Port 0 binds a free port (tests)."""

    host: str = "127.0.0.1"
    command_port: int = 1510
    version: natnet.Version = (4, 1)
    app_name: str = "Motive"
    app_version: natnet.Version4 = (3, 1, 0, 0)
    bodies: tuple[tuple[str, int], ...] = (("vehicle", 1), ("ball", 2))
    """(name, id) of every rigid body the server describes and streams."""
    clock_frequency_hz: int = 10_000_000
    """Tick rate of the high-resolution timestamps (Windows QPC is 10 MHz)."""
    client_timeout_s: float = 5.0
    """Clients silent (no connect / keep-alive) this long stop receiving frames."""
    client_data_port: int | None = None
    """If set, frames go to (client host, this port) instead of the client's
    command address: emulates a client with a separate data socket."""
    max_datagrams_per_service: int = 512
    max_clients: int = 16
    """NAT_CONNECTs from further addresses are refused (counted unexpected)."""

    def __post_init__(self) -> None:
        if tuple(self.version) not in natnet.SUPPORTED_VERSIONS:
            raise ValueError(
                f"MocapServerConfig.version must be one of {natnet.SUPPORTED_VERSIONS}, got {self.version!r}"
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


@dataclass(frozen=True)
class BodyPose:
    """A rigid body's pose for one frame, in the mocap frame (Y-up)."""

    name: str
    position_m: natnet.Vec3
    orientation_xyzw: natnet.Quat = (0.0, 0.0, 0.0, 1.0)
    tracking_valid: bool = True
    mean_error_m: float = 0.0


@dataclass(frozen=True)
class MocapServerCounters:
    """Snapshot of the server's traffic since construction."""

    datagrams_received: int = 0
    garbage_dropped: int = 0
    unexpected_dropped: int = 0
    connects: int = 0
    modeldef_requests: int = 0
    keepalives: int = 0
    frames_sent: int = 0
    """Frames built by `send_frame` (one per call, whatever the client count)."""
    datagrams_sent: int = 0
    send_errors: int = 0
    clients_timed_out: int = 0


class MocapServer:
    """NatNet unicast server on loopback (see module docstring)."""

    def __init__(self, config: MocapServerConfig = MocapServerConfig(), transport: DatagramTransport | None = None):
        self.config = config
        self._version: natnet.Version = (int(config.version[0]), int(config.version[1]))
        self._owns = transport is None
        self._sock = UdpTransport((config.host, config.command_port)) if transport is None else transport
        self._ids = dict(config.bodies)
        self._clients: dict[Address, float] = {}  # address -> last heard [s]
        self._frame_number = 0
        self._last_now_s: float | None = None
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
    def clients(self) -> tuple[Address, ...]:
        return tuple(self._clients)

    @property
    def counters(self) -> MocapServerCounters:
        return MocapServerCounters(**self._c)

    @property
    def server_info(self) -> natnet.ServerInfo:
        connection = None
        if self._version[0] >= 4:
            connection = natnet.ConnectionInfo(
                high_res_clock_frequency_hz=self.config.clock_frequency_hz,
                data_port=self.port,  # frames leave from the command socket
                is_multicast=False,
            )
        return natnet.ServerInfo(
            app_name=self.config.app_name,
            app_version=self.config.app_version,
            natnet_version=(self._version[0], self._version[1], 0, 0),
            connection=connection,
        )

    @property
    def model(self) -> natnet.ModelDef:
        return natnet.ModelDef(tuple(natnet.RigidBodyDescription(name, body_id) for name, body_id in self.config.bodies))

    # -- loop --------------------------------------------------------------

    def service(self, now_s: float) -> None:
        """Answer every waiting request; forget clients that went silent."""
        if self._closed:
            return
        self._last_now_s = now_s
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

    def send_frame(self, bodies: Sequence[BodyPose], t_s: float) -> int:
        """Stream one NAT_FRAMEOFDATA with `bodies` at server time `t_s` [s] to
        every connected client. Returns the frame number used."""
        if not math.isfinite(t_s) or t_s < 0:
            raise ValueError(f"send_frame: t_s must be finite and >= 0 s, got {t_s!r}")
        rigid = []
        for b in bodies:
            if b.name not in self._ids:
                raise ValueError(f"send_frame: unknown body {b.name!r}; configured: {sorted(self._ids)}")
            rigid.append(
                natnet.RigidBody(
                    body_id=self._ids[b.name],
                    position_m=tuple(float(v) for v in b.position_m),  # type: ignore[arg-type]
                    orientation_xyzw=tuple(float(v) for v in b.orientation_xyzw),  # type: ignore[arg-type]
                    mean_error_m=float(b.mean_error_m),
                    params=1 if b.tracking_valid else 0,
                )
            )
        self._frame_number += 1
        ticks = int(round(t_s * self.config.clock_frequency_hz))
        whole = int(math.floor(t_s))
        extra: dict[str, int] = {}
        if self._version >= (4, 1):
            frac = min(int((t_s - whole) * 2**32), 2**32 - 1)
            extra = {"precision_timestamp_s": whole & 0xFFFFFFFF, "precision_timestamp_frac": frac}
        frame = natnet.FrameOfData(
            frame_number=self._frame_number,
            rigid_bodies=tuple(rigid),
            timestamp_s=float(t_s),
            camera_mid_exposure_ticks=ticks,
            camera_data_received_ticks=ticks,
            transmit_ticks=ticks,
            **extra,
        )
        data = natnet.encode(frame, self._version)
        self._c["frames_sent"] += 1
        for addr in list(self._clients):
            dest = addr if self.config.client_data_port is None else (addr[0], self.config.client_data_port)
            self._sendto(data, dest)
        return self._frame_number

    def close(self) -> None:
        """Close the socket if this server opened it."""
        self._closed = True
        if self._owns:
            try:
                self._sock.close()
            except OSError:
                pass

    def __enter__(self) -> MocapServer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------

    def _sendto(self, data: bytes, addr: Address) -> None:
        try:
            self._sock.sendto(data, addr)
            self._c["datagrams_sent"] += 1
        except OSError:
            self._c["send_errors"] += 1

    def _handle(self, data: bytes, addr: Address, now_s: float) -> None:
        try:
            msg = natnet.decode(data, self._version)
        except natnet.NatNetDecodeError:
            self._c["garbage_dropped"] += 1
            return
        if isinstance(msg, natnet.ConnectRequest):
            if addr not in self._clients and len(self._clients) >= self.config.max_clients:
                self._c["unexpected_dropped"] += 1
                return
            self._c["connects"] += 1
            self._clients[addr] = now_s
            self._sendto(natnet.encode(self.server_info), addr)
        elif isinstance(msg, natnet.RequestModelDef):
            self._c["modeldef_requests"] += 1
            if addr in self._clients:
                self._clients[addr] = now_s
            self._sendto(natnet.encode(self.model, self._version), addr)
        elif isinstance(msg, natnet.KeepAlive):
            self._c["keepalives"] += 1
            if addr in self._clients:
                self._clients[addr] = now_s
        elif isinstance(msg, natnet.Disconnect):
            self._clients.pop(addr, None)
        elif isinstance(msg, (natnet.Request, natnet.RequestFrameOfData)):
            self._c["unexpected_dropped"] += 1
            self._sendto(natnet.encode(natnet.UnrecognizedRequest()), addr)
        else:
            self._c["unexpected_dropped"] += 1
