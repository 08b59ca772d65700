"""NatNet unicast client: the mocap adapter at the edge of the GCS.

It owns no thread and never blocks: the caller's tick calls `poll(now_s)`,
which drives the handshake (NAT_CONNECT -> NAT_SERVERINFO -> NAT_REQUEST_MODELDEF
-> NAT_MODELDEF), sends NAT_KEEPALIVE every `keepalive_period_s`, drains every
datagram waiting on its socket(s) and returns the decoded frames. Time is
injected (`now_s`) and so are the datagram transports, so tests run the whole
client on an in-memory transport or on real loopback sockets.

In unicast mode Motive sends NAT_FRAMEOFDATA to the address the client's
NAT_CONNECT came from, so by default frames are read from the command socket.
Optionally a second socket bound to `data_port` is read as well.

Poses stay in the mocap frame (Motive: Y-up); `gcs.io.frames` converts them.
Bad datagrams are dropped and counted, never raised.
"""

from __future__ import annotations

import socket
from dataclasses import dataclass, field
from typing import Mapping

from gcs.io import natnet
from gcs.io.transport import Address, DatagramTransport, UdpTransport


@dataclass(frozen=True)
class NatNetClientConfig:
    """Where the server is and which bodies to report.

    `bodies` maps a role (e.g. "vehicle", "ball") to a Motive rigid-body name
    (str, resolved through the model definitions) or a rigid-body id (int)."""

    server_host: str = "127.0.0.1"
    command_port: int = 1510
    local_host: str = "127.0.0.1"
    local_port: int = 0
    data_port: int | None = None
    """If set, also bind (local_host, data_port) and read frames there."""
    bodies: Mapping[str, str | int] = field(default_factory=lambda: {"vehicle": "vehicle", "ball": "ball"})
    keepalive_period_s: float = 1.0
    connect_retry_s: float = 0.5
    """Resend NAT_CONNECT / NAT_REQUEST_MODELDEF this often until answered."""
    server_timeout_s: float = 3.0
    """No datagram from the server for this long -> handshake starts over."""
    max_datagrams_per_poll: int = 512
    """Bound on work per poll, so a flood cannot stall the tick."""
    version_override: natnet.Version | None = None
    """Decode with this (major, minor) whatever NAT_SERVERINFO says, and ask for
    it in NAT_CONNECT: for a Motive whose streaming bitstream was set by hand."""

    def __post_init__(self) -> None:
        for name in ("keepalive_period_s", "connect_retry_s", "server_timeout_s"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"NatNetClientConfig.{name} must be > 0 s, got {value!r}")
        if self.version_override is not None and tuple(self.version_override) not in natnet.SUPPORTED_VERSIONS:
            raise ValueError(
                f"NatNetClientConfig.version_override must be one of {natnet.SUPPORTED_VERSIONS}, "
                f"got {self.version_override!r}"
            )
        if self.max_datagrams_per_poll < 1:
            raise ValueError("NatNetClientConfig.max_datagrams_per_poll must be >= 1")
        for role, sel in self.bodies.items():
            if isinstance(sel, bool) or not isinstance(sel, (str, int)):
                raise ValueError(f"NatNetClientConfig.bodies[{role!r}] must be a rigid-body name or id")


def _resolve(host: str) -> str:
    """Numeric IPv4 of `host`, so replies can be matched by source address."""
    try:
        return socket.gethostbyname(host)
    except OSError:
        return host


def parse_body_selector(selector: str | int) -> str | int:
    """Config convention: ``"#3"`` selects rigid-body id 3, any other text is a
    Motive rigid-body name."""
    if isinstance(selector, int) and not isinstance(selector, bool):
        return selector
    text = str(selector).strip()
    if text.startswith("#"):
        try:
            return int(text[1:])
        except ValueError:
            raise ValueError(f"rigid-body selector {selector!r}: expected '#<integer id>' or a name") from None
    if not text:
        raise ValueError("rigid-body selector is empty: expected a name or '#<id>'")
    return text


def client_config_from(natnet_config: object, **overrides: object) -> NatNetClientConfig:
    """Build the client config from `gcs.config.NatNetConfig` (read by
    attribute: server_ip, local_ip, command_port, vehicle_body, ball_body).
    Its `data_port` is the server's and is not bound here: in unicast, frames
    arrive on the command socket."""
    c = natnet_config
    kwargs: dict[str, object] = dict(
        server_host=getattr(c, "server_ip"),
        local_host=getattr(c, "local_ip"),
        command_port=int(getattr(c, "command_port")),
        bodies={
            "vehicle": parse_body_selector(getattr(c, "vehicle_body")),
            "ball": parse_body_selector(getattr(c, "ball_body")),
        },
    )
    kwargs.update(overrides)
    return NatNetClientConfig(**kwargs)  # type: ignore[arg-type]


@dataclass(frozen=True)
class MocapBody:
    """One selected rigid body of a frame, in the mocap frame (Y-up)."""

    role: str
    body_id: int
    name: str | None
    position_m: natnet.Vec3
    orientation_xyzw: natnet.Quat
    mean_error_m: float
    tracking_valid: bool


@dataclass(frozen=True)
class MocapFrame:
    """A frame of the selected bodies. `received_s` is the caller's clock at
    `poll`; `server_timestamp_s` and the tick fields are Motive's clocks."""

    frame_number: int
    received_s: float
    server_timestamp_s: float
    camera_mid_exposure_ticks: int
    transmit_ticks: int
    bodies: tuple[MocapBody, ...]

    def body(self, role: str) -> MocapBody | None:
        """The body reported for `role`, None if absent from this frame."""
        for b in self.bodies:
            if b.role == role:
                return b
        return None


@dataclass(frozen=True)
class NatNetClientCounters:
    """Snapshot of what the client saw; all counts since construction."""

    datagrams_received: int = 0
    frames_received: int = 0
    garbage_dropped: int = 0
    """Datagrams that failed to decode (truncated, oversized, unknown id, ...)."""
    unexpected_dropped: int = 0
    """Well-formed but unwanted: wrong sender, frame before server info, ..."""
    stale_frames_dropped: int = 0
    """Frames whose number is not newer than the last one (duplicate / reordered)."""
    frames_lost: int = 0
    """Gaps in the frame-number sequence: frames the network dropped."""
    connects_sent: int = 0
    modeldef_requests_sent: int = 0
    keepalives_sent: int = 0
    send_errors: int = 0
    reconnects: int = 0


class NatNetClient:
    """Non-blocking NatNet unicast client (see module docstring)."""

    def __init__(
        self,
        config: NatNetClientConfig = NatNetClientConfig(),
        transport: DatagramTransport | None = None,
        data_transport: DatagramTransport | None = None,
    ) -> None:
        self.config = config
        self._owned: list[DatagramTransport] = []
        if transport is None:
            transport = UdpTransport((config.local_host, config.local_port))
            self._owned.append(transport)
        self._cmd = transport
        if data_transport is None and config.data_port is not None:
            try:
                data_transport = UdpTransport((config.local_host, config.data_port))
            except OSError:
                self.close()
                raise
            self._owned.append(data_transport)
        self._data = data_transport
        self._server: Address = (_resolve(config.server_host), config.command_port)
        self._server_info: natnet.ServerInfo | None = None
        self._model: natnet.ModelDef | None = None
        self._ids: dict[str, int] = {r: s for r, s in config.bodies.items() if isinstance(s, int)}
        self._names_by_id: dict[int, str] = {}
        self._last_connect_s: float | None = None
        self._last_modeldef_s: float | None = None
        self._last_keepalive_s: float | None = None
        self._last_heard_s: float | None = None
        self._last_frame_number: int | None = None
        self._c = dict.fromkeys(NatNetClientCounters.__dataclass_fields__, 0)
        self._closed = False

    # -- state -------------------------------------------------------------

    @property
    def server_info(self) -> natnet.ServerInfo | None:
        return self._server_info

    @property
    def version(self) -> natnet.Version | None:
        """The bitstream (major, minor) frames are decoded with, once
        NAT_SERVERINFO arrived (the override, if configured)."""
        if self._server_info is None:
            return None
        if self.config.version_override is not None:
            return (int(self.config.version_override[0]), int(self.config.version_override[1]))
        return self._server_info.protocol_version

    @property
    def connected(self) -> bool:
        return self._server_info is not None

    @property
    def model(self) -> natnet.ModelDef | None:
        return self._model

    @property
    def body_ids(self) -> Mapping[str, int]:
        """role -> rigid-body id for the roles resolved so far."""
        return dict(self._ids)

    @property
    def unresolved_roles(self) -> tuple[str, ...]:
        return tuple(r for r in self.config.bodies if r not in self._ids)

    @property
    def counters(self) -> NatNetClientCounters:
        return NatNetClientCounters(**self._c)

    @property
    def local_address(self) -> Address:
        return self._cmd.address

    @property
    def data_address(self) -> Address | None:
        return None if self._data is None else self._data.address

    # -- tick --------------------------------------------------------------

    def poll(self, now_s: float) -> list[MocapFrame]:
        """Handle all waiting datagrams and due sends; return new frames, oldest first."""
        if self._closed:
            return []
        frames: list[MocapFrame] = []
        for transport in (self._cmd, self._data):
            if transport is not None:
                self._drain(transport, now_s, frames)
        self._timers(now_s)
        return frames

    def close(self) -> None:
        """Close the sockets this client opened (injected ones stay the caller's)."""
        self._closed = True
        for t in self._owned:
            try:
                t.close()
            except OSError:
                pass
        self._owned.clear()

    def __enter__(self) -> NatNetClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # -- internals ---------------------------------------------------------

    def _send(self, msg: natnet.Message, counter: str) -> None:
        try:
            self._cmd.sendto(natnet.encode(msg), self._server)
            self._c[counter] += 1
        except OSError:
            self._c["send_errors"] += 1

    def _timers(self, now_s: float) -> None:
        cfg = self.config
        if (
            self._server_info is not None
            and self._last_heard_s is not None
            and now_s - self._last_heard_s > cfg.server_timeout_s
        ):
            self._server_info = None
            self._last_connect_s = None
            self._model = None  # a restarted Motive may have renumbered bodies: ask again
            self._last_modeldef_s = None
            self._c["reconnects"] += 1
        if self._server_info is None:
            if self._last_connect_s is None or now_s - self._last_connect_s >= cfg.connect_retry_s:
                self._send(self._hello(), "connects_sent")
                self._last_connect_s = now_s
            return
        if self._needs_modeldef() and (
            self._last_modeldef_s is None or now_s - self._last_modeldef_s >= cfg.connect_retry_s
        ):
            self._send(natnet.RequestModelDef(), "modeldef_requests_sent")
            self._last_modeldef_s = now_s
        if self._last_keepalive_s is None or now_s - self._last_keepalive_s >= cfg.keepalive_period_s:
            self._send(natnet.KeepAlive(), "keepalives_sent")
            self._last_keepalive_s = now_s

    def _hello(self) -> natnet.ConnectRequest:
        v = self.config.version_override
        return natnet.ConnectRequest(requested_version=(0, 0, 0, 0) if v is None else (v[0], v[1], 0, 0))

    def _needs_modeldef(self) -> bool:
        return self._model is None and any(isinstance(s, str) for s in self.config.bodies.values())

    def _drain(self, transport: DatagramTransport, now_s: float, frames: list[MocapFrame]) -> None:
        for _ in range(self.config.max_datagrams_per_poll):
            try:
                item = transport.recvfrom()
            except OSError:
                self._c["send_errors"] += 1  # a transport that does not swallow ICMP errors
                continue
            if item is None:
                return
            data, addr = item
            self._c["datagrams_received"] += 1
            self._handle(data, addr, now_s, frames)

    def _handle(self, data: bytes, addr: Address, now_s: float, frames: list[MocapFrame]) -> None:
        if addr[0] != self._server[0]:
            self._c["unexpected_dropped"] += 1
            return
        mid = natnet.peek_message_id(data)
        version = self.version
        if mid in (natnet.MessageId.FRAMEOFDATA, natnet.MessageId.MODELDEF) and version is None:
            # Well-formed or not, we cannot read it before the server info.
            self._c["unexpected_dropped"] += 1
            return
        try:
            msg = natnet.decode(data, version)
        except natnet.NatNetDecodeError:
            self._c["garbage_dropped"] += 1
            return
        self._last_heard_s = now_s
        if isinstance(msg, natnet.ServerInfo):
            self._on_server_info(msg)
        elif isinstance(msg, natnet.ModelDef):
            self._on_modeldef(msg)
        elif isinstance(msg, natnet.FrameOfData):
            frame = self._on_frame(msg, now_s)
            if frame is not None:
                frames.append(frame)
        elif isinstance(msg, (natnet.Response, natnet.MessageString, natnet.UnrecognizedRequest)):
            pass  # harmless replies
        else:
            self._c["unexpected_dropped"] += 1

    def _on_server_info(self, info: natnet.ServerInfo) -> None:
        if self.config.version_override is None and info.protocol_version not in natnet.SUPPORTED_VERSIONS:
            self._c["unexpected_dropped"] += 1
            return
        if self._server_info is None:
            self._last_frame_number = None  # a new session may number frames afresh
        elif self._server_info != info:
            self._model = None  # layout changed: descriptions must be re-read
            self._last_modeldef_s = None
        self._server_info = info

    def _on_modeldef(self, model: natnet.ModelDef) -> None:
        self._model = model
        by_name = {d.name: d.body_id for d in model.rigid_bodies()}
        self._names_by_id = {v: k for k, v in by_name.items()}
        ids: dict[str, int] = {}
        for role, sel in self.config.bodies.items():
            if isinstance(sel, int):
                ids[role] = sel
            elif sel in by_name:
                ids[role] = by_name[sel]
        self._ids = ids

    def _on_frame(self, f: natnet.FrameOfData, now_s: float) -> MocapFrame | None:
        last = self._last_frame_number
        if last is not None and f.frame_number <= last and last - f.frame_number < 1000:
            self._c["stale_frames_dropped"] += 1
            return None
        if last is not None and f.frame_number > last + 1:
            self._c["frames_lost"] += f.frame_number - last - 1
        self._last_frame_number = f.frame_number
        self._c["frames_received"] += 1
        by_id = {b.body_id: b for b in f.rigid_bodies}
        bodies = []
        for role, body_id in self._ids.items():
            b = by_id.get(body_id)
            if b is None:
                continue
            bodies.append(
                MocapBody(
                    role=role,
                    body_id=body_id,
                    name=self._names_by_id.get(body_id),
                    position_m=b.position_m,
                    orientation_xyzw=b.orientation_xyzw,
                    mean_error_m=b.mean_error_m,
                    tracking_valid=b.tracking_valid,
                )
            )
        return MocapFrame(
            frame_number=f.frame_number,
            received_s=now_s,
            server_timestamp_s=f.timestamp_s,
            camera_mid_exposure_ticks=f.camera_mid_exposure_ticks,
            transmit_ticks=f.transmit_ticks,
            bodies=tuple(bodies),
        )
