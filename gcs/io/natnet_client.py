"""NatNet client: the mocap adapter at the edge of the GCS.

It owns no thread and never blocks. A tick reads in two steps so that a frame
can be answered before it is decoded: `receive(now_s)` drains every datagram
waiting on its sockets, decoding nothing; `peek(datagrams, role)` reads one
rigid body of the newest frame in place (the loop's command first answers the
frame with it); `take(datagrams, now_s)` decodes them, drives the handshake
(NAT_CONNECT -> NAT_SERVERINFO -> NAT_REQUEST_MODELDEF -> NAT_MODELDEF), sends
NAT_KEEPALIVE every `keepalive_period_s` and returns the decoded frames.
`poll(now_s)` is `take(receive(now_s))`. Time is injected (`now_s`) and so are
the datagram transports, so tests run the whole client on an in-memory network
or on real loopback sockets.

Where frames arrive (`mode`):

* unicast: the server sends NAT_FRAMEOFDATA to the address our NAT_CONNECT came
  from, so frames are read from the command socket (and, optionally, from a
  socket bound to `data_port`, for servers that send to a fixed port);
* multicast: the client joins `multicast_group` on the interface `local_host`
  and reads the group on `data_port` (Motive's default is 239.255.42.99:1511);
  when NAT_SERVERINFO announces another group or port, it joins that one;
* auto (default): whatever NAT_SERVERINFO says (3.0+ servers announce it); a
  2.x server says nothing, so the configured group is joined as well as the
  command socket read.

A configuration that contradicts the server (unicast here, multicast there) is
logged as an error and counted, never silently patched over.

Each frame carries the moment its datagram arrived: the kernel's receive
timestamp where the platform gives one (`TimestampedTransport`), so latency is
measured from the arrival, not from when the loop got to read it.
`data_filenos()` lists the sockets to wait on.

Poses stay in the mocap frame (Motive: Y-up); `gcs.io.frames` converts them.
Bad datagrams are dropped and counted, never raised.

Unlabeled markers (a thrown ball is one: DESIGN.md section 11) are reported in
`MocapFrame.markers` when `NatNetClientConfig.unlabeled_markers` is set. The
field is off by default (the frame path then costs nothing for them), and
`client_config_from` sets it whenever `natnet.ball_source` is markers, the
GCS's default. Which list of the frame holds them depends on the bitstream
version:

* 3.0 and later: the labeled-marker list. An entry is unlabeled when its params
  have bit 0x10 set or its model id (high 16 bits of the id) is 0 (`sMarker`,
  NatNetTypes.h). The legacy "other markers" list is NOT read: in the real
  Motive 2.1 frame (``pn_frame_v3`` in ../shared/natnet_captures) it holds the
  rigid body's five markers, while the one unlabeled marker (id 50007, params
  0x12, 0.020 m) is in the labeled list; OptiTrack's SampleClient printed that
  frame the same way (``raw/SampleClient_output.txt``: "Other Markers
  [Count=5]" at the body's marker positions, "ModelID=0, MarkerID=50007").
* 2.x (Motive 1.x): the legacy "other markers" list is the set, and the
  labeled list is used only to annotate it. Sources: NatNetTypes.h 2.10
  (NatNet SDK, mirrored in mje-nz/natnet-sdk-mirror) calls ``OtherMarkers``
  "undefined marker data" and ``LabeledMarkers`` "labeled markers not
  associated with a MarkerSet"; the SDK changelog adds "Stream ID of unlabeled
  markers over NatNet" only in 2.9. The captures agree: in Motive 1.5 and
  1.7.2 frames (NatNet 2.5, 2.7; optirx) the other-markers list holds two
  markers away from the rigid body, while the labeled list holds the rigid
  body's three markers *with model id 0* (so the 3.x rule would report the
  body's markers as the ball); in the Motive 1.10 frame (NatNet 2.10,
  python_natnet) the four other markers are repeated, bit for bit, in the
  labeled list as model id 0 with ids and sizes. So in 2.x a marker comes from
  the other-markers list (never twice), and takes the id, size and params of
  a model-id-0 labeled entry at exactly the same position when there is one
  (2.9+); otherwise its id is `NO_MARKER_ID` and its size 0.0 (unknown).

Bad markers (non-finite position, negative or non-finite size, an id already
seen in the frame) are dropped and counted, beyond `MAX_MARKERS_PER_FRAME` the
rest of the list is dropped and counted, each kind logged once; a frame is
never refused because of a marker. `stream_summary()` says what the stream
carries (rigid bodies seen, unlabeled markers in the last frame), so the loop
can tell the user when the configured ball source finds nothing.

Frame time: each frame carries `exposure_server_s`, its camera mid-exposure
stamp in seconds of the server's high-resolution clock (ticks / the frequency
NAT_SERVERINFO announces; None from a 2.x server, which announces none, or for
a zero stamp). The client does not map it to the local clock: that is
`gcs.io.frame_time.FrameClock`'s job, in the loop. (4.1+ frames also carry a
precision (PTP) timestamp, `natnet.FrameOfData.precision_timestamp_*`; the
mid-exposure stamp is used because every 3.x and 4.x server sends it.)
"""

from __future__ import annotations

import logging
import math
import socket
import time
from dataclasses import dataclass, field
from typing import Callable, Mapping

from gcs.io import natnet
from gcs.io.transport import Address, MulticastReceiver, TimestampedTransport, UdpTransport, is_multicast

_log = logging.getLogger(__name__)

MODES = ("auto", "unicast", "multicast")
DEFAULT_MULTICAST_GROUP = "239.255.42.99"

MulticastOpener = Callable[[str, int, str], TimestampedTransport]
"""(group, port, interface) -> a transport receiving that group."""


@dataclass(frozen=True)
class NatNetClientConfig:
    """Where the server is, where frames arrive and which bodies to report.

    `bodies` maps a role (e.g. "vehicle", "ball") to a Motive rigid-body name
    (str, resolved through the model definitions) or a rigid-body id (int)."""

    server_host: str = "127.0.0.1"
    command_port: int = 1510
    local_host: str = "127.0.0.1"
    """Our address: the command socket binds it, and multicast is joined on its interface."""
    local_port: int = 0
    mode: str = "auto"
    """"auto", "unicast" or "multicast" (module docstring)."""
    multicast_group: str = DEFAULT_MULTICAST_GROUP
    data_port: int | None = None
    """Multicast: the group's port (None = 1511). Unicast: if set, also bind
    (local_host, data_port) and read frames there."""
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
    unlabeled_markers: bool = False
    """Report each frame's unlabeled markers in `MocapFrame.markers` (the ball
    as a marker); off, `markers` stays empty and costs nothing."""

    def __post_init__(self) -> None:
        for name in ("keepalive_period_s", "connect_retry_s", "server_timeout_s"):
            value = getattr(self, name)
            if not value > 0:
                raise ValueError(f"NatNetClientConfig.{name} must be > 0 s, got {value!r}")
        if self.mode not in MODES:
            raise ValueError(f"NatNetClientConfig.mode must be one of {MODES}, got {self.mode!r}")
        if not is_multicast(self.multicast_group):
            raise ValueError(f"NatNetClientConfig.multicast_group {self.multicast_group!r} is not a multicast address")
        if self.data_port is not None and not 0 <= self.data_port <= 65535:
            raise ValueError(f"NatNetClientConfig.data_port must be a UDP port, got {self.data_port!r}")
        if self.version_override is not None and not natnet.is_decodable(tuple(self.version_override)):
            raise ValueError(f"NatNetClientConfig.version_override {self.version_override!r} has no known layout")
        if self.max_datagrams_per_poll < 1:
            raise ValueError("NatNetClientConfig.max_datagrams_per_poll must be >= 1")
        if not isinstance(self.unlabeled_markers, bool):
            raise ValueError("NatNetClientConfig.unlabeled_markers must be true or false, "
                             f"got {self.unlabeled_markers!r}")
        for role, sel in self.bodies.items():
            if isinstance(sel, bool) or not isinstance(sel, (str, int)):
                raise ValueError(f"NatNetClientConfig.bodies[{role!r}] must be a rigid-body name or id")

    @property
    def group_port(self) -> int:
        return 1511 if self.data_port is None else self.data_port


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


def ball_roles(ball_body: str) -> list[tuple[str, str]]:
    """(role, selector) of each ball rigid body in ``natnet.ball_body`` (comma-separated: several balls
    in flight at once): the first is role "ball", the k-th (k >= 2) "ball<k>"."""
    names = [x.strip() for x in str(ball_body).split(",")]
    if any(not x for x in names):
        raise ValueError(f"natnet.ball_body: expected a name, '#<id>' or a comma-separated list, got {ball_body!r}")
    return [("ball" if k == 0 else f"ball{k + 1}", x) for k, x in enumerate(names)]


def client_config_from(natnet_config: object, **overrides: object) -> NatNetClientConfig:
    """Build the client config from `gcs.config.NatNetConfig`. Its `data_port`
    is the group's port in multicast; in unicast frames arrive on the command
    socket and it is not bound. With `ball_source` markers the frames carry the
    unlabeled markers and only the vehicle is a rigid-body role; with rigid_body
    the ball is the body `ball_body`. `overrides` replace fields of the result."""
    c = natnet_config
    mode = str(getattr(c, "transport"))
    markers = str(getattr(c, "ball_source")) == "markers"
    bodies: dict[str, str | int] = {"vehicle": parse_body_selector(getattr(c, "vehicle_body"))}
    if not markers:
        for role, selector in ball_roles(getattr(c, "ball_body")):
            bodies[role] = parse_body_selector(selector)
    kwargs: dict[str, object] = dict(
        server_host=getattr(c, "server_ip"),
        local_host=getattr(c, "local_ip"),
        command_port=int(getattr(c, "command_port")),
        mode=mode,
        multicast_group=str(getattr(c, "multicast_group")),
        data_port=None if mode == "unicast" else int(getattr(c, "data_port")),
        bodies=bodies,
        unlabeled_markers=markers,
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


NO_MARKER_ID = -1
"""`MocapMarker.marker_id` of a 2.x other-marker that no labeled entry names."""

UNLABELED_PARAM = 0x10
"""`sMarker.params` bit: the marker is unlabeled (NatNetTypes.h)."""

MAX_MARKERS_PER_FRAME = 1000
"""Unlabeled markers reported per frame at most; the rest are dropped and
counted (`marker_lists_truncated`). NatNetTypes.h caps both marker lists at
1000 per frame (MAX_LABELED_MARKERS, MAX_UNLABELED_MARKERS), so more is not a
stream Motive sends; a ball tracker needs a handful."""


@dataclass(frozen=True, slots=True)
class MocapMarker:
    """One unlabeled marker of a frame, as received (mocap frame, Y-up).

    `marker_id` is the wire id (model id << 16 | member id; an unlabeled marker
    has model id 0, so it is the member id, e.g. 50007), or `NO_MARKER_ID` for
    a 2.x other-marker without one. Motive gives a marker a new id when it
    loses and finds it again. `size_m` is Motive's marker diameter estimate [m]
    (0.0 = unknown); `params` the wire's `sMarker.params` bits (occluded 0x01,
    point-cloud solved 0x02, model filled 0x04, has model 0x08, unlabeled
    0x10, active 0x20; 0 before 2.6)."""

    marker_id: int
    position_m: natnet.Vec3
    size_m: float
    params: int


@dataclass(frozen=True)
class StreamSummary:
    """What the stream carries (``NatNetClient.stream_summary``)."""

    frames_received: int
    last_frame_number: int | None
    rigid_bodies: tuple[tuple[int, str | None], ...]
    """(id, name or None) of every rigid body in the frames of the last
    `window_s` of arrival time, sorted by id; name from the model definitions."""
    missing_roles: tuple[str, ...]
    """Configured roles whose body was not in those frames (or is not resolved)."""
    unlabeled_markers_last_frame: int
    """Unlabeled-marker entries in the last frame, by the rules above, before
    the bad-marker checks (counted even with `unlabeled_markers` off)."""


@dataclass(frozen=True)
class MocapFrame:
    """A frame of the selected bodies.

    `received_s` is when its datagram arrived, on the caller's clock (the
    `now_s` of `poll`, moved back by the datagram's age when the kernel
    stamped its arrival); `arrival_realtime_ns` is that kernel stamp
    (CLOCK_REALTIME ns), None without one. `server_timestamp_s` and the tick
    fields are Motive's clocks. `exposure_server_s` is the camera mid-exposure
    on the server's high-resolution clock [s] (ticks / its frequency), None
    when the server announced no frequency (2.x) or sent a zero stamp; map it
    to the local clock with `gcs.io.frame_time.FrameClock`. `markers` are the
    frame's unlabeled markers (only with `NatNetClientConfig.unlabeled_markers`)."""

    frame_number: int
    received_s: float
    server_timestamp_s: float
    camera_mid_exposure_ticks: int
    transmit_ticks: int
    bodies: tuple[MocapBody, ...]
    arrival_realtime_ns: int | None = None
    exposure_server_s: float | None = None
    markers: tuple[MocapMarker, ...] = ()

    def body(self, role: str) -> MocapBody | None:
        """The body reported for `role`, None if absent from this frame."""
        for b in self.bodies:
            if b.role == role:
                return b
        return None


@dataclass(frozen=True, slots=True)
class Datagram:
    """One datagram as ``NatNetClient.receive`` read it: bytes, sender, arrival on the caller's clock
    (as ``MocapFrame.received_s``) and the kernel's CLOCK_REALTIME stamp [ns] (None without one)."""

    data: bytes
    addr: Address
    received_s: float
    stamp_ns: int | None


PEEK_QUAT_NORM_TOL = 1e-3
"""A peeked body's quaternion must have a norm within this of 1 (Motive's are unit to float32
precision): a corrupted datagram is not answered before its decode refuses it."""


@dataclass(frozen=True, slots=True)
class PeekedBody:
    """A body read from the newest frame datagram before decoding (``NatNetClient.peek``)."""

    frame_number: int
    received_s: float
    arrival_realtime_ns: int | None
    body: natnet.RigidBody
    frames_waiting: int
    """Frame datagrams in that receive (more than one: the loop fell behind)."""


@dataclass(frozen=True)
class NatNetClientCounters:
    """Snapshot of what the client saw; all counts since construction."""

    datagrams_received: int = 0
    frames_received: int = 0
    garbage_dropped: int = 0
    """Datagrams that failed to decode (truncated, unknown id, ...)."""
    unexpected_dropped: int = 0
    """Well-formed but unwanted: wrong sender, frame before server info, ..."""
    stale_frames_dropped: int = 0
    """Frames whose number is not newer than the last one (duplicate / reordered)."""
    frames_lost: int = 0
    """Gaps in the frame-number sequence: frames the network dropped."""
    nonfinite_bodies_dropped: int = 0
    """Selected bodies left out of a frame because a pose value was NaN or infinite."""
    skipped_bytes: int = 0
    """Unknown bytes the decoder skipped (see `natnet.decode_datagram`)."""
    datagrams_with_skipped_bytes: int = 0
    unsupported_server_info: int = 0
    """NAT_SERVERINFO with a bitstream version that has no known layout."""
    mode_mismatches: int = 0
    """NAT_SERVERINFO announcing multicast to a client configured for unicast."""
    multicast_joins: int = 0
    connects_sent: int = 0
    modeldef_requests_sent: int = 0
    keepalives_sent: int = 0
    send_errors: int = 0
    reconnects: int = 0
    markers_reported: int = 0
    """Unlabeled markers delivered in frames (with `unlabeled_markers` on)."""
    markers_dropped_nonfinite: int = 0
    """Unlabeled markers left out because a position value was NaN or infinite."""
    markers_dropped_size: int = 0
    """... because the size was negative or not finite."""
    markers_dropped_duplicate: int = 0
    """... because another marker of the same frame had that id (the first is kept)."""
    marker_lists_truncated: int = 0
    """Frames with more than MAX_MARKERS_PER_FRAME unlabeled markers (the rest dropped)."""
    markers_dropped_truncated: int = 0
    """Markers dropped by that cap."""


class NatNetClient:
    """Non-blocking NatNet client, unicast or multicast (see module docstring)."""

    def __init__(
        self,
        config: NatNetClientConfig = NatNetClientConfig(),
        transport: TimestampedTransport | None = None,
        data_transport: TimestampedTransport | None = None,
        open_multicast: MulticastOpener | None = None,
        realtime_ns: Callable[[], int] = time.time_ns,
    ) -> None:
        """`transport` is the command socket, `data_transport` an extra unicast
        data socket; `open_multicast` opens a group receiver (default: a real
        `MulticastReceiver`; an in-memory network passes its own). `realtime_ns`
        is the clock kernel stamps are compared with (CLOCK_REALTIME)."""
        self.config = config
        self._owned: list[TimestampedTransport] = []
        self._realtime_ns = realtime_ns
        self._open_multicast = open_multicast or (lambda g, p, i: MulticastReceiver(g, p, i))
        if transport is None:
            transport = UdpTransport((config.local_host, config.local_port))
            self._owned.append(transport)
        self._cmd = transport
        if data_transport is None and config.mode == "unicast" and config.data_port is not None:
            try:
                data_transport = UdpTransport((config.local_host, config.data_port))
            except OSError:
                self.close()
                raise
            self._owned.append(data_transport)
        self._data = data_transport
        self._group: TimestampedTransport | None = None
        self._group_address: Address | None = None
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
        self._warned: set[str] = set()
        self._c = dict.fromkeys(NatNetClientCounters.__dataclass_fields__, 0)
        self._clock_hz: int | None = None
        self._last_msg: natnet.FrameOfData | None = None
        self._last_msg_version: natnet.Version | None = None
        self._last_frame_s: float | None = None
        self._rb_seen: dict[int, float] = {}  # rigid-body id -> arrival of the last frame carrying it [s]
        self._closed = False
        if config.mode == "multicast":
            self._join(config.multicast_group, config.group_port)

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
    def server_clock_frequency_hz(self) -> int | None:
        """Ticks per second of the server's high-resolution clock, from NAT_SERVERINFO (3.0+); None
        before it (or after the server went silent), from a 2.x server (which does not say) or when
        the server announced 0."""
        return None if self._server_info is None else self._clock_hz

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

    @property
    def multicast_address(self) -> Address | None:
        """(group, port) joined, None when not receiving multicast."""
        return self._group_address

    def data_filenos(self) -> tuple[int, ...]:
        """File descriptors of every socket this client reads (frames arrive on
        one of them: the command socket in unicast, the group socket in
        multicast), for a loop that sleeps until a datagram arrives. Transports
        without a descriptor (in-memory) are left out; the set changes when a
        multicast group is joined, so ask again after `poll`."""
        out = []
        for t in self._transports():
            fileno = getattr(t, "fileno", None)
            if fileno is not None:
                out.append(int(fileno()))
        return tuple(out)

    # -- tick --------------------------------------------------------------

    def poll(self, now_s: float) -> list[MocapFrame]:
        """Handle all waiting datagrams and due sends; return new frames, oldest first."""
        return self.take(self.receive(now_s), now_s)

    def receive(self, now_s: float) -> list[Datagram]:
        """Read what waits on every socket, decoding nothing (``poll`` is ``take(receive(..))``; in
        between, ``peek`` may read one body of the newest frame)."""
        if self._closed:
            return []
        out: list[Datagram] = []
        for transport in self._transports():
            self._drain(transport, now_s, out)
        return out

    def take(self, datagrams: list[Datagram], now_s: float) -> list[MocapFrame]:
        """Handle datagrams from ``receive`` and the due sends; the new frames, oldest first."""
        if self._closed:
            return []
        frames: list[MocapFrame] = []
        for d in datagrams:
            self._handle(d.data, d.addr, d.received_s, d.stamp_ns, frames)
        self._timers(now_s)
        return frames

    def peek(self, datagrams: list[Datagram], role: str) -> PeekedBody | None:
        """``role``'s body in the newest frame datagram of a ``receive``, read in place before any
        decoding (natnet.peek_rigid_body), for answering the frame the moment it came. None unless
        that datagram is a frame from the server, in a known layout, newer than the last frame
        taken, with the body present, tracking valid, finite and with a unit quaternion (within
        PEEK_QUAT_NORM_TOL). Changes nothing: ``take`` decodes and counts these datagrams as always."""
        version, body_id = self.version, self._ids.get(role)
        if version is None or body_id is None:
            return None
        newest, count = None, 0
        for d in datagrams:
            if d.addr[0] == self._server[0] and natnet.peek_message_id(d.data) == natnet.MessageId.FRAMEOFDATA:
                newest, count = d, count + 1
        if newest is None:
            return None
        got = natnet.peek_rigid_body(newest.data, version, body_id)
        if got is None:
            return None
        number, body = got
        last = self._last_frame_number
        (x, y, z), (qx, qy, qz, qw) = body.position_m, body.orientation_xyzw
        if (last is not None and number <= last) or not body.tracking_valid or not math.isfinite(x + y + z) or \
                not abs(qx * qx + qy * qy + qz * qz + qw * qw - 1.0) <= PEEK_QUAT_NORM_TOL:
            return None
        return PeekedBody(number, newest.received_s, newest.stamp_ns, body, count)

    def stream_summary(self, window_s: float = 2.0) -> StreamSummary:
        """What the stream carried lately: the rigid bodies of the frames that arrived within
        `window_s` [s] of the last one, the configured roles not among them, and the unlabeled
        markers of the last frame. Cheap enough for a status line, not meant for every tick."""
        latest = self._last_frame_s
        seen: list[int] = []
        if latest is not None:
            for body_id, t in list(self._rb_seen.items()):
                if latest - t <= window_s:
                    seen.append(body_id)
                elif latest - t > max(window_s, 60.0):
                    del self._rb_seen[body_id]  # forget bodies long gone
        seen.sort()
        seen_set = set(seen)
        missing = tuple(r for r in self.config.bodies if self._ids.get(r) not in seen_set)
        msg, version = self._last_msg, self._last_msg_version
        unlabeled = len(_unlabeled_entries(msg, version)) if msg is not None and version is not None else 0
        return StreamSummary(
            frames_received=self._c["frames_received"],
            last_frame_number=self._last_frame_number,
            rigid_bodies=tuple((i, self._names_by_id.get(i)) for i in seen),
            missing_roles=missing,
            unlabeled_markers_last_frame=unlabeled,
        )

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

    def _transports(self) -> tuple[TimestampedTransport, ...]:
        return tuple(t for t in (self._group, self._cmd, self._data) if t is not None)

    def _warn_once(self, key: str, level: int, msg: str, *args: object) -> None:
        if key not in self._warned:
            self._warned.add(key)
            _log.log(level, msg, *args)

    def _join(self, group: str, port: int) -> None:
        """Receive (group, port), leaving a previous group."""
        if self._group_address == (group, port):
            return
        if self._group is not None:
            self._owned = [t for t in self._owned if t is not self._group]
            try:
                self._group.close()
            except OSError:
                pass
            self._group = None
        self._group = self._open_multicast(group, port, self.config.local_host)
        self._owned.append(self._group)
        self._group_address = (group, port)
        self._c["multicast_joins"] += 1
        _log.info("NatNet: joined multicast %s:%d on %s", group, port, self.config.local_host)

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

    def _drain(self, transport: TimestampedTransport, now_s: float, out: list[Datagram]) -> None:
        for _ in range(self.config.max_datagrams_per_poll):
            try:
                item = transport.recvfrom_timestamped()
            except OSError:
                self._c["send_errors"] += 1  # a transport that does not swallow ICMP errors
                continue
            if item is None:
                return
            data, addr, stamp_ns = item
            received_s = now_s
            if stamp_ns is not None:
                received_s = now_s - max(0.0, (self._realtime_ns() - stamp_ns) * 1e-9)
            self._c["datagrams_received"] += 1
            out.append(Datagram(data, addr, received_s, stamp_ns))

    def _handle(self, data: bytes, addr: Address, received_s: float, stamp_ns: int | None,
                frames: list[MocapFrame]) -> None:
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
            decoded = natnet.decode_datagram(data, version)
        except natnet.NatNetDecodeError:
            self._c["garbage_dropped"] += 1
            return
        msg = decoded.message
        if decoded.skipped_bytes:
            self._c["skipped_bytes"] += decoded.skipped_bytes
            self._c["datagrams_with_skipped_bytes"] += 1
            if isinstance(msg, (natnet.FrameOfData, natnet.ModelDef)):
                self._warn_once("skipped", logging.WARNING,
                                "NatNet %s: %d unknown bytes skipped (decoding as %s); further ones are only counted",
                                type(msg).__name__, decoded.skipped_bytes, version)
        self._last_heard_s = received_s
        if isinstance(msg, natnet.ServerInfo):
            self._on_server_info(msg)
        elif isinstance(msg, natnet.ModelDef):
            self._on_modeldef(msg)
        elif isinstance(msg, natnet.FrameOfData):
            frame = self._on_frame(msg, received_s, stamp_ns)
            if frame is not None:
                frames.append(frame)
        elif isinstance(msg, (natnet.Response, natnet.MessageString, natnet.UnrecognizedRequest,
                              natnet.EchoResponse)):
            pass  # harmless replies
        else:
            self._c["unexpected_dropped"] += 1

    def _on_server_info(self, info: natnet.ServerInfo) -> None:
        override = self.config.version_override
        decode_as = info.protocol_version if override is None else (int(override[0]), int(override[1]))
        if not natnet.is_decodable(decode_as):
            self._c["unsupported_server_info"] += 1
            self._warn_once(f"version{info.protocol_version}", logging.ERROR,
                            "NatNet: %s %s streams bitstream %d.%d, which has no known layout; frames are "
                            "dropped (set Motive's streaming bitstream to 3.x or 4.x)",
                            info.app_name, ".".join(map(str, info.app_version)), *info.protocol_version)
            return
        lay = natnet.layout(decode_as)
        if lay.newer_than_known:
            self._warn_once(f"newer{lay.version}", logging.WARNING,
                            "NatNet %d.%d is newer than the newest known layout; decoding it as %d.%d",
                            *lay.version, *lay.layout_version)
        if self._server_info is None:
            self._last_frame_number = None  # a new session may number frames afresh
        elif self._server_info != info:
            self._model = None  # layout changed: descriptions must be re-read
            self._last_modeldef_s = None
        self._server_info = info
        hz = None if info.connection is None else info.connection.high_res_clock_frequency_hz
        self._clock_hz = hz if isinstance(hz, int) and hz > 0 else None
        if self._clock_hz is None and info.connection is not None:
            self._warn_once("clock_hz", logging.WARNING,
                            "NatNet: the server announces no high-resolution clock frequency (%r); frames carry no "
                            "exposure time, the loop will time them by their arrival", hz)
        self._follow_announcement(info)

    def _follow_announcement(self, info: natnet.ServerInfo) -> None:
        """Join the group the server announces (auto and multicast modes)."""
        conn, mode = info.connection, self.config.mode
        if conn is None:
            if mode == "auto":  # a 2.x server does not say; Motive's default is multicast
                self._join(self.config.multicast_group, self.config.group_port)
            return
        if conn.is_multicast:
            if mode == "unicast":
                self._c["mode_mismatches"] += 1
                self._warn_once("mode", logging.ERROR,
                                "NatNet: the server streams multicast to %s:%d but natnet.transport is unicast: "
                                "no frames will arrive (set natnet.transport to auto or multicast)",
                                conn.multicast_address, conn.data_port)
                return
            if self._group_address is not None and self._group_address != (conn.multicast_address, conn.data_port):
                _log.info("NatNet: the server announces %s:%d (configured %s:%d); following the server",
                          conn.multicast_address, conn.data_port, *self._group_address)
            self._join(conn.multicast_address, conn.data_port)
        elif mode == "multicast":
            self._c["mode_mismatches"] += 1
            self._warn_once("mode", logging.ERROR,
                            "NatNet: the server streams unicast but natnet.transport is multicast; reading the "
                            "command socket, where a unicast server sends")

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

    def _on_frame(self, f: natnet.FrameOfData, received_s: float, stamp_ns: int | None) -> MocapFrame | None:
        last = self._last_frame_number
        if last is not None and f.frame_number <= last and last - f.frame_number < 1000:
            self._c["stale_frames_dropped"] += 1
            return None
        if last is not None and f.frame_number > last + 1:
            self._c["frames_lost"] += f.frame_number - last - 1
        self._last_frame_number = f.frame_number
        self._c["frames_received"] += 1
        by_id = {b.body_id: b for b in f.rigid_bodies}
        if len(self._rb_seen) > 4096:  # a stream of ever new ids cannot grow this without bound
            self._rb_seen.clear()
        self._rb_seen.update(dict.fromkeys(by_id, received_s))
        version = self.version
        self._last_msg, self._last_msg_version, self._last_frame_s = f, version, received_s
        hz, ticks = self._clock_hz, f.camera_mid_exposure_ticks
        exposure = ticks / hz if hz is not None and ticks > 0 else None
        markers = self._markers(f, version) if self.config.unlabeled_markers and version is not None else ()
        bodies = []
        for role, body_id in self._ids.items():
            b = by_id.get(body_id)
            if b is None:
                continue
            (x, y, z), (qx, qy, qz, qw) = b.position_m, b.orientation_xyzw
            if not math.isfinite(x + y + z + qx + qy + qz + qw + b.mean_error_m):  # float32 values: no overflow
                self._c["nonfinite_bodies_dropped"] += 1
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
            received_s=received_s,
            server_timestamp_s=f.timestamp_s,
            camera_mid_exposure_ticks=f.camera_mid_exposure_ticks,
            transmit_ticks=f.transmit_ticks,
            bodies=tuple(bodies),
            arrival_realtime_ns=stamp_ns,
            exposure_server_s=exposure,
            markers=markers,
        )

    def _markers(self, f: natnet.FrameOfData, version: natnet.Version) -> tuple[MocapMarker, ...]:
        """The frame's unlabeled markers (module docstring), bad ones dropped and counted."""
        entries = _unlabeled_entries(f, version)
        if not entries:
            return ()
        c = self._c
        if len(entries) > MAX_MARKERS_PER_FRAME:
            c["marker_lists_truncated"] += 1
            c["markers_dropped_truncated"] += len(entries) - MAX_MARKERS_PER_FRAME
            self._warn_once("markers_truncated", logging.WARNING,
                            "NatNet: frame %d has %d unlabeled markers; only the first %d are kept (further such "
                            "frames are only counted)", f.frame_number, len(entries), MAX_MARKERS_PER_FRAME)
            entries = entries[:MAX_MARKERS_PER_FRAME]
        out: list[MocapMarker] = []
        ids: set[int] = set()
        inf = math.inf
        for m in entries:
            x, y, z = m.position_m
            if not math.isfinite(x + y + z):  # float32 values: no overflow
                c["markers_dropped_nonfinite"] += 1
                self._warn_once("marker_nonfinite", logging.WARNING,
                                "NatNet: unlabeled marker %d with a non-finite position dropped (further ones are "
                                "only counted)", m.marker_id)
                continue
            size = m.size_m
            if not 0.0 <= size < inf:
                c["markers_dropped_size"] += 1
                self._warn_once("marker_size", logging.WARNING,
                                "NatNet: unlabeled marker %d with size %r m dropped (further ones are only counted)",
                                m.marker_id, size)
                continue
            mid = m.marker_id
            if mid != NO_MARKER_ID:
                mid &= 0xFFFFFFFF
                if mid in ids:
                    c["markers_dropped_duplicate"] += 1
                    self._warn_once("marker_duplicate", logging.WARNING,
                                    "NatNet: frame %d has unlabeled marker id %d twice; the first is kept (further "
                                    "duplicates are only counted)", f.frame_number, mid)
                    continue
                ids.add(mid)
            out.append(MocapMarker(mid, m.position_m, size, m.params))
        c["markers_reported"] += len(out)
        return tuple(out)


def _unlabeled_entries(f: natnet.FrameOfData, version: natnet.Version) -> list[natnet.LabeledMarker]:
    """A frame's unlabeled-marker entries, unchecked (module docstring: 3.0+ from the labeled list,
    2.x from the other-markers list, annotated by a model-id-0 labeled entry at the same position)."""
    if version >= (3, 0):
        return [m for m in f.labeled_markers if m.params & UNLABELED_PARAM or not (m.marker_id >> 16) & 0xFFFF]
    legacy = f.legacy_markers_m
    if not legacy:
        return []
    named = {m.position_m: m for m in f.labeled_markers if not (m.marker_id >> 16) & 0xFFFF}
    out = []
    for p in legacy:
        m = named.get(p)
        out.append(m if m is not None else natnet.LabeledMarker(NO_MARKER_ID, p, 0.0, 0))
    return out
