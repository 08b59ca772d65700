"""OptiTrack NatNet wire codec: bytes in, frozen dataclasses out, and back.

Pure and I/O-free, shared by the GCS client (`gcs.io.natnet_client`) and the
simulator's server (`sim_bridge.mocap_server`), so both sides speak the same
bytes. Layouts follow the NatNet SDK's depacketization samples (PacketClient.cpp
and NatNetClient.py of SDK 3.x/4.x) and were checked against real Motive
captures (`../shared/natnet_captures/`).

Wire conventions: little-endian; every datagram starts with a header
``uint16 message id, uint16 payload size [bytes]``. Positions are metres in the
Motive frame (Y-up by default; converting axes is `gcs.io.frames`' job).
Quaternions are scalar-last ``(qx, qy, qz, qw)``.

Bitstream versions, and what changes with them (frames and model definitions
only; every other message has one layout):

* 2.0-2.11 (Motive 1.x, decode only): frames carry each rigid body's markers,
  a software-latency float in the suffix and no high-resolution timestamps;
  mean error from 2.0, tracking and frame flags from 2.6, skeletons from 2.1, labelled
  markers from 2.3 (marker flags 2.6), force plates 2.9, devices 2.11, double
  timestamp 2.7. Model definitions: marker sets, rigid bodies, skeletons.
* 3.0 and 3.1 (Motive 2.x): one layout. Markers moved out of the frame's rigid
  bodies into their descriptions; labelled markers carry a residual; the suffix
  carries three high-resolution timestamps.
* 4.0 (Motive 3.0): rigid-body descriptions name their markers.
* 4.1 (Motive 3.1): every list of a frame, and every descriptor of a model
  definition, is followed (after its count or type tag) by an int32 byte size of
  what follows; frames carry assets after skeletons; the suffix carries a
  precision (PTP) timestamp.
* 4.2: rigid-body descriptions carry an orientation after their offset.
* 4.3 and later minor versions of 4 (layout not published when this was
  written) are decoded as 4.2, as OptiTrack's own samples do: from 4.1 on every
  list and descriptor is size-prefixed, so data a newer minor version adds
  inside them is skipped by size and counted, never misread. Major versions
  other than 2, 3 and 4 are refused (`NatNetVersionError`).

The decoder skips unknown trailing data and counts it (`decode_datagram`):
bytes after a complete message (OptiTrack's clients end requests and
keep-alives with a NUL the header does not count, or count one the message does
not need), unread bytes inside a 4.1+ sized list or descriptor, and descriptors
of unknown type in a 4.1+ model definition. It never lets `IndexError`,
`struct.error` or `UnicodeDecodeError` out: a malformed datagram raises
`NatNetDecodeError` with a reason. Every count is checked against the bytes
left before anything is allocated for it, so no input makes it allocate more
than a small multiple of the datagram's size.

The encoder speaks 3.0, 3.1, 4.0, 4.1 and 4.2 (`ENCODABLE_VERSIONS`).
"""

from __future__ import annotations

import functools
import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable, TypeVar, Union

# --------------------------------------------------------------------------
# Limits and identifiers

MAX_DATAGRAM_BYTES = 65507
"""Largest UDP/IPv4 payload; nothing larger is accepted or produced."""

HEADER_BYTES = 4
MAX_PAYLOAD_BYTES = MAX_DATAGRAM_BYTES - HEADER_BYTES
"""65503, the SDK's MAX_PACKETSIZE."""

MAX_NAME_BYTES = 256
"""Fixed width of the application-name field of an sSender block."""

SENDER_BYTES = MAX_NAME_BYTES + 8
"""sSender: name, application version, NatNet version (264 bytes)."""

Version = tuple[int, int]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Version4 = tuple[int, int, int, int]

ENCODABLE_VERSIONS: tuple[Version, ...] = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
"""Bitstreams the encoder writes (the simulator's server speaks these)."""

NEWEST_KNOWN_VERSION: Version = (4, 2)
"""Newer minor versions of 4 are decoded with this layout (module docstring)."""

DECODABLE_MAJOR_VERSIONS = (2, 3, 4)


class MessageId(IntEnum):
    """NatNet message ids (header field 1)."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    ECHOREQUEST = 12
    ECHORESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


class DescriptorType(IntEnum):
    """Data-description type tags inside NAT_MODELDEF."""

    MARKER_SET = 0
    RIGID_BODY = 1
    SKELETON = 2
    FORCE_PLATE = 3
    DEVICE = 4
    CAMERA = 5
    ASSET = 6


class NatNetDecodeError(ValueError):
    """A datagram is not a well-formed NatNet message for the given version."""


class NatNetVersionError(NatNetDecodeError):
    """The bitstream version has no known layout (frames and model definitions)."""


class NatNetEncodeError(ValueError):
    """A message cannot be represented on the wire (range, size, version)."""


# --------------------------------------------------------------------------
# Version-dependent layout


@dataclass(frozen=True, slots=True)
class Layout:
    """What a bitstream version puts on the wire (see the module docstring)."""

    version: Version
    layout_version: Version
    """The version whose layout is used: `version`, or NEWEST_KNOWN_VERSION for newer 4.x."""
    sizes: bool
    assets: bool
    precision_timestamp: bool
    rb_marker_names: bool
    rb_orientation: bool
    rb_description_markers: bool
    rb_names: bool
    frame_rb_markers: bool
    frame_rb_marker_ids: bool
    mean_error: bool
    rb_params: bool
    frame_params: bool
    skeletons: bool
    labeled_markers: bool
    marker_params: bool
    marker_residual: bool
    force_plates: bool
    devices: bool
    software_latency: bool
    double_timestamp: bool
    hires_timestamps: bool
    rich_descriptions: bool
    """Force plates, devices, cameras and assets have a known description layout (3.0+)."""

    @property
    def newer_than_known(self) -> bool:
        return self.version != self.layout_version


def _as_version(version: object) -> Version:
    try:
        major, minor = version  # type: ignore[misc]
        v = (int(major), int(minor))
    except (TypeError, ValueError):
        raise NatNetVersionError(f"a NatNet version is (major, minor), got {version!r}") from None
    if v != tuple(version):  # type: ignore[arg-type]
        raise NatNetVersionError(f"a NatNet version is two integers, got {version!r}")
    return v


@functools.lru_cache(maxsize=64)
def layout(version: Version) -> Layout:
    """The layout of bitstream `version`; `NatNetVersionError` if none is known."""
    v = _as_version(version)
    if v[0] not in DECODABLE_MAJOR_VERSIONS or v[1] < 0:
        raise NatNetVersionError(
            f"NatNet {v[0]}.{v[1]}: no known layout (decodable: 2.x, 3.x, 4.x; encodable: "
            f"{', '.join(f'{a}.{b}' for a, b in ENCODABLE_VERSIONS)})"
        )
    lv = min(v, NEWEST_KNOWN_VERSION) if v[0] == 4 else v
    return Layout(
        version=v,
        layout_version=lv,
        sizes=lv >= (4, 1),
        assets=lv >= (4, 1),
        precision_timestamp=lv >= (4, 1),
        rb_marker_names=lv >= (4, 0),
        rb_orientation=lv >= (4, 2),
        rb_description_markers=lv >= (3, 0),
        rb_names=lv >= (2, 0),
        frame_rb_markers=lv < (3, 0),
        frame_rb_marker_ids=(2, 0) <= lv < (3, 0),
        mean_error=lv >= (2, 0),
        rb_params=lv >= (2, 6),
        frame_params=lv >= (2, 6),
        skeletons=lv >= (2, 1),
        labeled_markers=lv >= (2, 3),
        marker_params=lv >= (2, 6),
        marker_residual=lv >= (3, 0),
        force_plates=lv >= (2, 9),
        devices=lv >= (2, 11),
        software_latency=lv < (3, 0),
        double_timestamp=lv >= (2, 7),
        hires_timestamps=lv >= (3, 0),
        rich_descriptions=lv >= (3, 0),
    )


def is_decodable(version: Version) -> bool:
    """True if frames and model definitions of `version` can be decoded."""
    try:
        layout(version)
    except NatNetVersionError:
        return False
    return True


def _encodable(version: Version | None) -> Layout:
    if version is None:
        raise NatNetEncodeError("this message's layout depends on the NatNet version; pass version=")
    v = _as_version(version)
    if v not in ENCODABLE_VERSIONS:
        raise NatNetEncodeError(
            f"NatNet {v[0]}.{v[1]} cannot be encoded; encodable: "
            f"{', '.join(f'{a}.{b}' for a, b in ENCODABLE_VERSIONS)}"
        )
    return layout(v)


# --------------------------------------------------------------------------
# Messages: frozen dataclasses


@dataclass(frozen=True, slots=True)
class Sender:
    """An sSender block: who sent the message."""

    app_name: str = ""
    app_version: Version4 = (0, 0, 0, 0)
    natnet_version: Version4 = (0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class ConnectRequest:
    """NAT_CONNECT: client hello.

    Clients send it in four forms, all accepted: an empty payload
    (PacketClient.cpp), a NUL-terminated name such as ``"Ping"`` (PyPI
    ``natnet``), an sSender block (NatNetLib), or an sSender block followed by
    connection options: a subscribed-data-only flag and the bitstream version
    the client asks for (the SDK's NatNetClient.py). The encoder writes the last
    form."""

    app_name: str = "Ping"
    app_version: Version4 = (0, 0, 0, 0)
    natnet_version: Version4 = (0, 0, 0, 0)
    subscribed_data_only: bool = False
    requested_version: Version4 = (0, 0, 0, 0)


@dataclass(frozen=True, slots=True)
class ConnectionInfo:
    """The sSender_Server tail of NAT_SERVERINFO (NatNet 3.0 and later)."""

    high_res_clock_frequency_hz: int
    data_port: int
    is_multicast: bool
    multicast_group: tuple[int, int, int, int] = (239, 255, 42, 99)

    @property
    def multicast_address(self) -> str:
        return ".".join(str(b) for b in self.multicast_group)


@dataclass(frozen=True, slots=True)
class ServerInfo:
    """NAT_SERVERINFO: tells the client which bitstream version to decode and
    (3.0+) where the data goes: multicast group or unicast, data port."""

    app_name: str
    app_version: Version4
    natnet_version: Version4
    connection: ConnectionInfo | None = None

    @property
    def protocol_version(self) -> Version:
        """(major, minor) of the bitstream the server streams."""
        return (self.natnet_version[0], self.natnet_version[1])


@dataclass(frozen=True, slots=True)
class KeepAlive:
    """NAT_KEEPALIVE: keeps a unicast subscription alive (empty payload)."""


@dataclass(frozen=True, slots=True)
class RequestModelDef:
    """NAT_REQUEST_MODELDEF; `types` is an optional int32 filter some clients send."""

    types: int | None = None


@dataclass(frozen=True, slots=True)
class RequestFrameOfData:
    """NAT_REQUEST_FRAMEOFDATA (empty payload)."""


@dataclass(frozen=True, slots=True)
class Disconnect:
    """NAT_DISCONNECT (empty payload)."""


@dataclass(frozen=True, slots=True)
class UnrecognizedRequest:
    """NAT_UNRECOGNIZED_REQUEST: the server's reply to a request it does not
    know. Motive sends an sSender block with it; older servers send nothing."""

    sender: Sender | None = None


@dataclass(frozen=True, slots=True)
class Request:
    """NAT_REQUEST: a text command (e.g. "FrameRate"). Bytes that are not UTF-8
    (NatNetLib's "service" requests carry binary) decode as U+FFFD."""

    command: str


@dataclass(frozen=True, slots=True)
class Response:
    """NAT_RESPONSE: opaque reply bytes (an int32/float32 or a NUL-ended string)."""

    data: bytes


@dataclass(frozen=True, slots=True)
class MessageString:
    """NAT_MESSAGESTRING: a NUL-terminated text message."""

    text: str


@dataclass(frozen=True, slots=True)
class EchoRequest:
    """NAT_ECHOREQUEST: NatNetLib's clock probe; the server echoes it."""

    request_ticks: int


@dataclass(frozen=True, slots=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the probe's ticks and the server's high-resolution clock."""

    request_ticks: int
    server_ticks: int


@dataclass(frozen=True, slots=True)
class Discovery:
    """NAT_DISCOVERY: a client's broadcast looking for servers (answered with
    NAT_SERVERINFO)."""

    sender: Sender


@dataclass(frozen=True, slots=True)
class RigidBodyMarkerDescription:
    """One marker of a rigid-body description; `name` is sent from 4.0 on."""

    offset_m: Vec3
    active_label: int = 0
    name: str = ""


@dataclass(frozen=True, slots=True)
class RigidBodyDescription:
    """Lets a client find a body id by its Motive name. `markers` from 3.0,
    `orientation_xyzw` from 4.2 (None before)."""

    name: str
    body_id: int
    parent_id: int = -1
    offset_m: Vec3 = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarkerDescription, ...] = ()
    orientation_xyzw: Quat | None = None


@dataclass(frozen=True, slots=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class SkeletonDescription:
    name: str
    skeleton_id: int
    bones: tuple[RigidBodyDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class ForcePlateDescription:
    """A force plate: geometry, 12x12 calibration matrix, four corners."""

    plate_id: int
    serial: str
    width: float
    length: float
    origin: Vec3
    calibration: tuple[tuple[float, ...], ...]
    """12 rows of 12."""
    corners: tuple[Vec3, Vec3, Vec3, Vec3]
    plate_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class DeviceDescription:
    """A peripheral device (e.g. an analog DAQ)."""

    device_id: int
    name: str
    serial: str
    device_type: int
    channel_data_type: int
    channel_names: tuple[str, ...] = ()


@dataclass(frozen=True, slots=True)
class CameraDescription:
    """A camera's name and pose in the mocap frame."""

    name: str
    position_m: Vec3
    orientation_xyzw: Quat


@dataclass(frozen=True, slots=True)
class MarkerDescription:
    """A marker of an asset description."""

    name: str
    marker_id: int
    position_m: Vec3
    size_m: float
    params: int


@dataclass(frozen=True, slots=True)
class AssetDescription:
    """An asset (e.g. a trained markerset, 4.1+): its bodies and markers."""

    name: str
    asset_type: int
    asset_id: int
    bodies: tuple[RigidBodyDescription, ...] = ()
    markers: tuple[MarkerDescription, ...] = ()


@dataclass(frozen=True, slots=True)
class OpaqueDescription:
    """A 4.1+ descriptor of a type this codec does not know, kept byte-exact
    (its size prefix makes it skippable); its bytes count as skipped."""

    type_id: int
    data: bytes


Description = Union[
    MarkerSetDescription,
    RigidBodyDescription,
    SkeletonDescription,
    ForcePlateDescription,
    DeviceDescription,
    CameraDescription,
    AssetDescription,
    OpaqueDescription,
]


@dataclass(frozen=True, slots=True)
class ModelDef:
    """NAT_MODELDEF: the list of data descriptions."""

    descriptions: tuple[Description, ...] = ()

    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """Top-level rigid-body descriptions (not skeleton bones or asset bodies)."""
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))


@dataclass(frozen=True, slots=True)
class MarkerSet:
    name: str
    positions_m: tuple[Vec3, ...] = ()


@dataclass(frozen=True, slots=True)
class RigidBody:
    """One rigid body in a frame: pose in the mocap frame, scalar-last quaternion.

    Values are the wire's: a body Motive lost may carry NaN; the client checks."""

    body_id: int
    position_m: Vec3
    orientation_xyzw: Quat
    mean_error_m: float = 0.0
    params: int = 1
    """int16 flags; bit 0 = tracking valid (2.6+; older streams decode as valid)."""

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True, slots=True)
class Skeleton:
    skeleton_id: int
    bodies: tuple[RigidBody, ...] = ()


@dataclass(frozen=True, slots=True)
class LabeledMarker:
    marker_id: int
    """Raw id: model (asset) id in the high 16 bits, member id in the low 16."""
    position_m: Vec3
    size_m: float = 0.0
    params: int = 0
    """Bits: 0 occluded, 1 point-cloud solved, 2 model solved, 3 has model, 4 unlabelled, 5 active."""
    residual: float = 0.0
    """Raw wire value [m] (the SDK multiplies it by 1000 for display)."""

    @property
    def model_id(self) -> int:
        return (self.marker_id >> 16) & 0xFFFF

    @property
    def member_id(self) -> int:
        return self.marker_id & 0xFFFF


@dataclass(frozen=True, slots=True)
class AssetMarker:
    marker_id: int
    position_m: Vec3
    size_m: float = 0.0
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True, slots=True)
class Asset:
    """4.1+ only (trained markersets); must stay empty for older versions."""

    asset_id: int
    bodies: tuple[RigidBody, ...] = ()
    markers: tuple[AssetMarker, ...] = ()


@dataclass(frozen=True, slots=True)
class AnalogDevice:
    """A force plate or peripheral device: per channel, its sub-frame samples."""

    device_id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True, slots=True)
class FrameOfData:
    """NAT_FRAMEOFDATA. Timestamps: `timestamp_s` is Motive's software
    timestamp [s]; the `*_ticks` fields count the server's high-resolution
    clock (see `ConnectionInfo.high_res_clock_frequency_hz`)."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    marker_sets: tuple[MarkerSet, ...] = ()
    legacy_markers_m: tuple[Vec3, ...] = ()
    """The "other" (unlabelled) marker list."""
    skeletons: tuple[Skeleton, ...] = ()
    assets: tuple[Asset, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[AnalogDevice, ...] = ()
    devices: tuple[AnalogDevice, ...] = ()
    timecode: int = 0
    timecode_sub: int = 0
    timestamp_s: float = 0.0
    camera_mid_exposure_ticks: int = 0
    camera_data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int = 0
    """4.1+: whole seconds of the precision (PTP) timestamp."""
    precision_timestamp_frac: int = 0
    """4.1+: fractional part of the precision timestamp, as sent by the server
    (`sim_bridge.mocap_server` uses units of 2**-32 s)."""
    params: int = 0
    """int16 flags; bit 0 = recording, bit 1 = tracked models changed."""
    end_of_data: int = 0
    software_latency_s: float = 0.0
    """2.x only: Motive's processing latency; removed from the wire in 3.0."""


Message = Union[
    ConnectRequest,
    ServerInfo,
    Request,
    Response,
    RequestModelDef,
    ModelDef,
    RequestFrameOfData,
    FrameOfData,
    MessageString,
    Disconnect,
    KeepAlive,
    EchoRequest,
    EchoResponse,
    Discovery,
    UnrecognizedRequest,
]


@dataclass(frozen=True, slots=True)
class Decoded:
    """A decoded datagram and the unknown bytes skipped on the way."""

    message: Message
    skipped_bytes: int = 0
    """Bytes the decoder did not interpret: beyond the header's payload size,
    after the complete message, slack in 4.1+ sized lists and descriptors, and
    whole descriptors of unknown type."""


# --------------------------------------------------------------------------
# Reading

_I16 = struct.Struct("<h")
_I32 = struct.Struct("<i")
_I32X2 = struct.Struct("<ii")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_U8X4 = struct.Struct("<4B")
_U8 = struct.Struct("<B")
_HEADER = struct.Struct("<HH")
_RIGID_BODY = struct.Struct("<i3f4ffh")  # 3.0+ frame / asset rigid body, 38 bytes
_RB_POSE = struct.Struct("<i3f4f")  # id + pose, 32 bytes (every version)
_MARKER26 = struct.Struct("<i3ffhf")  # 3.0+ labelled / asset marker, 26 bytes
_MARKER20 = struct.Struct("<i3ff")  # 2.x labelled marker without flags and residual
_CONN_INFO = struct.Struct("<QH?4B")  # 15 bytes
_TIMECODE = struct.Struct("<II")
_HIRES = struct.Struct("<3Q")
_CAL_MATRIX = struct.Struct("<144f")
_CORNERS = struct.Struct("<12f")

_CONNECT_OPTIONS_BYTES = 1 + 4  # subscribed-data-only flag + requested version


class _Reader:
    """Bounds-checked cursor over a window [pos, end) of `data`; `tally` is
    shared by the sub-readers of one datagram and counts skipped bytes."""

    __slots__ = ("data", "pos", "end", "tally")

    def __init__(self, data: bytes, pos: int, end: int, tally: list[int]) -> None:
        self.data = data
        self.pos = pos
        self.end = end
        self.tally = tally

    @property
    def remaining(self) -> int:
        return self.end - self.pos

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.pos + n > self.end:
            raise NatNetDecodeError(f"truncated: {what} needs {n} bytes at offset {self.pos}, {self.remaining} left")

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        pos = self.pos
        if pos + st.size > self.end:
            raise NatNetDecodeError(
                f"truncated: {what} needs {st.size} bytes at offset {pos}, {self.end - pos} left"
            )
        self.pos = pos + st.size
        return st.unpack_from(self.data, pos)

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def f32(self, what: str) -> float:
        return self.unpack(_F32, what)[0]

    def raw(self, n: int, what: str) -> bytes:
        self.need(n, what)
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def skip_rest(self) -> None:
        """Skip (and count) whatever is left of this window."""
        self.tally[0] += self.end - self.pos
        self.pos = self.end

    def cstring(self, what: str) -> str:
        idx = self.data.find(b"\0", self.pos, self.end)  # no copy: garbage cannot make this quadratic
        if idx < 0:
            raise NatNetDecodeError(f"truncated: {what} has no NUL terminator")
        raw = self.data[self.pos : idx]
        self.pos = idx + 1
        return raw.decode("utf-8", "replace")

    def _int32(self, what: str, suffix: str) -> int:
        pos = self.pos
        if pos + 4 > self.end:
            raise NatNetDecodeError(f"truncated: {what}{suffix} needs 4 bytes at offset {pos}, {self.end - pos} left")
        self.pos = pos + 4
        return _I32.unpack_from(self.data, pos)[0]

    def count(self, what: str, min_item_bytes: int) -> int:
        """A list count, bounded by what the remaining bytes could hold."""
        n = self._int32(what, " count")
        if n < 0:
            raise NatNetDecodeError(f"negative {what} count {n}")
        if n * min_item_bytes > self.end - self.pos:
            raise NatNetDecodeError(f"truncated: {n} {what}s need >= {n * min_item_bytes} bytes, {self.remaining} left")
        return n

    def sized(self, what: str) -> _Reader:
        """The window of an int32 byte size read here (4.1+ lists and descriptors)."""
        size = self._int32(what, " byte size")
        if size < 0:
            raise NatNetDecodeError(f"negative {what} byte size {size}")
        if self.pos + size > self.end:
            raise NatNetDecodeError(f"truncated: {what} byte size {size} exceeds the {self.remaining} bytes left")
        sub = _Reader(self.data, self.pos, self.pos + size, self.tally)
        self.pos += size
        return sub


T = TypeVar("T")


def _read_list(r: _Reader, lay: Layout, what: str, min_item_bytes: int, item: Callable[[_Reader], T]) -> tuple[T, ...]:
    """count, [4.1+: int32 byte size], items. Items must fit the size; slack is skipped and counted."""
    pos, end = r.pos, r.end
    if lay.sizes:  # fast path: the empty lists most frames are made of
        if pos + 8 <= end:
            n, size = _I32X2.unpack_from(r.data, pos)
            if n == 0 and 0 <= size <= end - pos - 8:
                r.pos = pos + 8 + size
                r.tally[0] += size
                return ()
    elif pos + 4 <= end and _I32.unpack_from(r.data, pos)[0] == 0:
        r.pos = pos + 4
        return ()
    n = r.count(what, min_item_bytes)
    if not lay.sizes:
        return tuple([item(r) for _ in range(n)])
    sub = r.sized(what)
    if n * min_item_bytes > sub.remaining:
        raise NatNetDecodeError(f"{what} list byte size {sub.remaining} too small for {n} items")
    items = tuple([item(sub) for _ in range(n)])
    sub.skip_rest()
    return items


def _fixed_list_span(data: bytes, pos: int, end: int, sizes: bool, item_bytes: int) -> tuple[int, int, int] | None:
    """(count, first item's offset, offset after the list) of the list whose header is at ``pos``:
    its count and byte size (``sizes``, 4.1 on), or its count of ``item_bytes``-sized items. None
    where the header or the list passes ``end`` or is negative, or its items do not fit its byte
    size (``item_bytes`` 0: items of unknown size, only the byte size bounds the list)."""
    if sizes:
        if pos + 8 > end:
            return None
        n, size = _I32X2.unpack_from(data, pos)
        if n < 0 or size < 0 or pos + 8 + size > end or n * item_bytes > size:
            return None
        return n, pos + 8, pos + 8 + size
    if pos + 4 > end:
        return None
    n = _I32.unpack_from(data, pos)[0]
    if n < 0 or pos + 4 + n * item_bytes > end:
        return None
    return n, pos + 4, pos + 4 + n * item_bytes


def _read_fixed_list(r: _Reader, lay: Layout, what: str, st: struct.Struct, build: Callable[..., T],
                     item: Callable[[_Reader], T]) -> tuple[T, ...]:
    """A list of fixed-size items (``st``), all unpacked in one call: the rigid bodies and markers of
    every frame. Decodes exactly as ``_read_list(r, lay, what, st.size, item)``, which it hands any
    list whose header is out of bounds so that the error is that function's."""
    k = st.size
    span = _fixed_list_span(r.data, r.pos, r.end, lay.sizes, k)
    if span is None:
        return _read_list(r, lay, what, k, item)
    n, start, r.pos = span
    r.tally[0] += r.pos - start - n * k  # 4.1+: a newer server's longer items leave slack
    if n == 0:
        return ()
    return tuple([build(*v) for v in st.iter_unpack(r.data[start : start + n * k])])


def _rigid_body(body_id: int, x: float, y: float, z: float, qx: float, qy: float, qz: float, qw: float,
                err: float, params: int) -> RigidBody:
    return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), err, params)


def _labeled_marker(mid: int, x: float, y: float, z: float, size: float, params: int, residual: float) -> LabeledMarker:
    return LabeledMarker(mid, (x, y, z), size, params, residual)


def _vec3_of(x: float, y: float, z: float) -> Vec3:
    return (x, y, z)


def _vec3(r: _Reader) -> Vec3:
    return r.unpack(_VEC3, "marker position")  # type: ignore[return-value]


def _frame_rb_bytes(lay: Layout) -> int:
    """Minimum bytes of one rigid body in a frame of this layout."""
    n = _RB_POSE.size
    if lay.frame_rb_markers:
        n += 4
    if lay.mean_error:
        n += 4
    if lay.rb_params:
        n += 2
    return n


def _rigid_body_reader(lay: Layout) -> Callable[[_Reader], RigidBody]:
    if not lay.frame_rb_markers and lay.mean_error and lay.rb_params:

        def read(r: _Reader) -> RigidBody:
            body_id, x, y, z, qx, qy, qz, qw, err, params = r.unpack(_RIGID_BODY, "rigid body")
            return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), err, params)

        return read

    def read_legacy(r: _Reader) -> RigidBody:
        body_id, x, y, z, qx, qy, qz, qw = r.unpack(_RB_POSE, "rigid body")
        if lay.frame_rb_markers:
            per_marker = 12 + (8 if lay.frame_rb_marker_ids else 0)
            n = r.count("rigid-body marker", per_marker)
            r.raw(n * per_marker, "rigid-body markers")  # positions [, ids, sizes]: not kept
        err = r.f32("mean error") if lay.mean_error else 0.0
        params = r.unpack(_I16, "rigid-body params")[0] if lay.rb_params else 1
        return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), err, params)

    return read_legacy


def _marker_reader(lay: Layout, cls: type) -> Callable[[_Reader], object]:
    if lay.marker_params and lay.marker_residual:

        def read(r: _Reader) -> object:
            mid, x, y, z, size, params, residual = r.unpack(_MARKER26, "marker")
            return cls(mid, (x, y, z), size, params, residual)

        return read

    def read_legacy(r: _Reader) -> object:
        mid, x, y, z, size = r.unpack(_MARKER20, "marker")
        params = r.unpack(_I16, "marker params")[0] if lay.marker_params else 0
        residual = r.f32("marker residual") if lay.marker_residual else 0.0
        return cls(mid, (x, y, z), size, params, residual)

    return read_legacy


def _marker_bytes(lay: Layout) -> int:
    return 20 + (2 if lay.marker_params else 0) + (4 if lay.marker_residual else 0)


def _read_marker_set(r: _Reader) -> MarkerSet:
    name = r.cstring("marker set name")
    n = r.count("marker", 12)
    return MarkerSet(name, tuple([_vec3(r) for _ in range(n)]))


def _read_analog(r: _Reader) -> AnalogDevice:
    dev_id = r.i32("device id")
    nch = r.count("channel", 4)
    channels = []
    for _ in range(nch):
        nf = r.count("channel sample", 4)
        channels.append(r.unpack(struct.Struct(f"<{nf}f"), "channel samples"))
    return AnalogDevice(dev_id, tuple(channels))


@dataclass(frozen=True, slots=True)
class _FrameReaders:
    """The item readers of one layout's frame, built once per layout."""

    rigid_body: Callable[[_Reader], RigidBody]
    rigid_body_bytes: int
    rigid_body_fixed: bool
    """A frame's rigid body is exactly _RIGID_BODY (no marker list, mean error and params present)."""
    skeleton: Callable[[_Reader], Skeleton]
    asset: Callable[[_Reader], Asset]
    labeled_marker: Callable[[_Reader], LabeledMarker]
    marker_bytes: int


@functools.lru_cache(maxsize=64)
def _frame_readers(version: Version) -> _FrameReaders:
    lay = layout(version)
    read_rb = _rigid_body_reader(lay)
    rb_bytes = _frame_rb_bytes(lay)
    read_asset_marker = _marker_reader(lay, AssetMarker)

    def read_skeleton(s: _Reader) -> Skeleton:
        skel_id = s.i32("skeleton id")
        n = s.count("skeleton rigid body", rb_bytes)
        return Skeleton(skel_id, tuple([read_rb(s) for _ in range(n)]))

    def read_asset(s: _Reader) -> Asset:
        asset_id = s.i32("asset id")
        nb = s.count("asset rigid body", _RIGID_BODY.size)
        bodies = tuple([read_rb(s) for _ in range(nb)])
        nm = s.count("asset marker", _MARKER26.size)
        return Asset(asset_id, bodies, tuple([read_asset_marker(s) for _ in range(nm)]))  # type: ignore[misc]

    fixed = not lay.frame_rb_markers and lay.mean_error and lay.rb_params
    return _FrameReaders(read_rb, rb_bytes, fixed, read_skeleton, read_asset,
                         _marker_reader(lay, LabeledMarker), _marker_bytes(lay))  # type: ignore[arg-type]


def _decode_frame(r: _Reader, lay: Layout) -> FrameOfData:
    rd = _frame_readers(lay.version)
    frame_number = r.i32("frame number")
    marker_sets = _read_list(r, lay, "marker set", 5, _read_marker_set)
    legacy = _read_fixed_list(r, lay, "unlabelled marker", _VEC3, _vec3_of, _vec3)
    if rd.rigid_body_fixed:  # 3.0+: a body is a fixed 38 bytes
        rigid = _read_fixed_list(r, lay, "rigid body", _RIGID_BODY, _rigid_body, rd.rigid_body)
    else:
        rigid = _read_list(r, lay, "rigid body", rd.rigid_body_bytes, rd.rigid_body)
    skeletons = _read_list(r, lay, "skeleton", 8, rd.skeleton) if lay.skeletons else ()
    assets = _read_list(r, lay, "asset", 12, rd.asset) if lay.assets else ()
    if not lay.labeled_markers:
        labeled = ()
    elif rd.marker_bytes == _MARKER26.size:  # 3.0+: a marker is a fixed 26 bytes
        labeled = _read_fixed_list(r, lay, "labelled marker", _MARKER26, _labeled_marker, rd.labeled_marker)
    else:
        labeled = _read_list(r, lay, "labelled marker", rd.marker_bytes, rd.labeled_marker)
    plates = _read_list(r, lay, "force plate", 8, _read_analog) if lay.force_plates else ()
    devices = _read_list(r, lay, "device", 8, _read_analog) if lay.devices else ()
    software_latency = r.f32("software latency") if lay.software_latency else 0.0
    timecode, timecode_sub = r.unpack(_TIMECODE, "timecode")
    timestamp = r.unpack(_F64, "timestamp")[0] if lay.double_timestamp else r.f32("timestamp")
    mid = recv = transmit = 0
    if lay.hires_timestamps:
        mid, recv, transmit = r.unpack(_HIRES, "high-resolution timestamps")
    prec_s = prec_frac = 0
    if lay.precision_timestamp:
        prec_s, prec_frac = r.unpack(_TIMECODE, "precision timestamp")
    params = r.unpack(_I16, "frame params")[0] if lay.frame_params else 0
    eod = r.i32("end of data") if r.remaining >= 4 else 0  # some servers end at the params
    return FrameOfData(
        frame_number=frame_number,
        rigid_bodies=rigid,
        marker_sets=marker_sets,
        legacy_markers_m=legacy,
        skeletons=skeletons,
        assets=assets,
        labeled_markers=labeled,
        force_plates=plates,
        devices=devices,
        timecode=timecode,
        timecode_sub=timecode_sub,
        timestamp_s=timestamp,
        camera_mid_exposure_ticks=mid,
        camera_data_received_ticks=recv,
        transmit_ticks=transmit,
        precision_timestamp_s=prec_s,
        precision_timestamp_frac=prec_frac,
        params=params,
        end_of_data=eod,
        software_latency_s=software_latency,
    )


def _rb_description_bytes(lay: Layout) -> int:
    return (1 if lay.rb_names else 0) + 20 + (16 if lay.rb_orientation else 0) + (4 if lay.rb_description_markers else 0)


def _read_rb_description(r: _Reader, lay: Layout) -> RigidBodyDescription:
    name = r.cstring("rigid body name") if lay.rb_names else ""
    body_id = r.i32("rigid body id")
    parent_id = r.i32("parent id")
    offset = _vec3(r)
    orientation = r.unpack(_QUAT, "rigid body orientation") if lay.rb_orientation else None
    markers: tuple[RigidBodyMarkerDescription, ...] = ()
    if lay.rb_description_markers:
        n = r.count("rigid-body marker", 16 + (1 if lay.rb_marker_names else 0))
        positions = [_vec3(r) for _ in range(n)]
        labels = [r.i32("active label") for _ in range(n)]
        names = [r.cstring("marker name") for _ in range(n)] if lay.rb_marker_names else [""] * n
        markers = tuple(RigidBodyMarkerDescription(p, lab, nm) for p, lab, nm in zip(positions, labels, names))
    return RigidBodyDescription(name, body_id, parent_id, offset, markers, orientation)  # type: ignore[arg-type]


_KNOWN_TYPES = frozenset(int(t) for t in DescriptorType)


def _read_names(r: _Reader, what: str) -> tuple[str, ...]:
    n = r.count(what, 1)
    return tuple([r.cstring(what) for _ in range(n)])


def _read_description(r: _Reader, type_id: int, lay: Layout) -> Description:
    if type_id == DescriptorType.MARKER_SET:
        return MarkerSetDescription(r.cstring("marker set name"), _read_names(r, "marker name"))
    if type_id == DescriptorType.RIGID_BODY:
        return _read_rb_description(r, lay)
    if type_id == DescriptorType.SKELETON:
        name = r.cstring("skeleton name")
        skel_id = r.i32("skeleton id")
        n = r.count("skeleton bone", _rb_description_bytes(lay))
        return SkeletonDescription(name, skel_id, tuple([_read_rb_description(r, lay) for _ in range(n)]))
    if not lay.rich_descriptions or type_id not in _KNOWN_TYPES:
        raise NatNetDecodeError(f"descriptor type {type_id} has no known layout in NatNet {lay.version[0]}.{lay.version[1]}")
    if type_id == DescriptorType.FORCE_PLATE:
        plate_id = r.i32("force plate id")
        serial = r.cstring("force plate serial")
        width, length = r.f32("width"), r.f32("length")
        origin = _vec3(r)
        cal = r.unpack(_CAL_MATRIX, "calibration matrix")
        corners = r.unpack(_CORNERS, "corners")
        plate_type, data_type = r.i32("plate type"), r.i32("channel data type")
        return ForcePlateDescription(
            plate_id, serial, width, length, origin,
            tuple(cal[i * 12 : i * 12 + 12] for i in range(12)),
            tuple(corners[i * 3 : i * 3 + 3] for i in range(4)),  # type: ignore[arg-type]
            plate_type, data_type, _read_names(r, "channel name"),
        )
    if type_id == DescriptorType.DEVICE:
        dev_id = r.i32("device id")
        name, serial = r.cstring("device name"), r.cstring("device serial")
        dev_type, data_type = r.i32("device type"), r.i32("channel data type")
        return DeviceDescription(dev_id, name, serial, dev_type, data_type, _read_names(r, "channel name"))
    if type_id == DescriptorType.CAMERA:
        name = r.cstring("camera name")
        return CameraDescription(name, _vec3(r), r.unpack(_QUAT, "camera orientation"))  # type: ignore[arg-type]
    # DescriptorType.ASSET
    name = r.cstring("asset name")
    asset_type, asset_id = r.i32("asset type"), r.i32("asset id")
    nb = r.count("asset rigid body", _rb_description_bytes(lay))
    bodies = tuple([_read_rb_description(r, lay) for _ in range(nb)])
    nm = r.count("asset marker", 23)
    markers = []
    for _ in range(nm):
        mname = r.cstring("asset marker name")
        mid = r.i32("asset marker id")
        pos = _vec3(r)
        size, params = r.f32("asset marker size"), r.unpack(_I16, "asset marker params")[0]
        markers.append(MarkerDescription(mname, mid, pos, size, params))
    return AssetDescription(name, asset_type, asset_id, bodies, tuple(markers))


def _decode_modeldef(r: _Reader, lay: Layout) -> ModelDef:
    n = r.count("descriptor", 8 if lay.sizes else 4)
    out: list[Description] = []
    for _ in range(n):
        type_id = r.i32("descriptor type")
        if not lay.sizes:
            out.append(_read_description(r, type_id, lay))
            continue
        sub = r.sized("descriptor")
        if type_id in _KNOWN_TYPES:
            out.append(_read_description(sub, type_id, lay))
            sub.skip_rest()
        else:
            data = sub.raw(sub.remaining, "descriptor")
            r.tally[0] += len(data)
            out.append(OpaqueDescription(type_id, data))
    return ModelDef(tuple(out))


def _fixed_name(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def _read_sender(r: _Reader) -> Sender:
    name = _fixed_name(r.raw(MAX_NAME_BYTES, "sender name"))
    return Sender(name, r.unpack(_U8X4, "application version"), r.unpack(_U8X4, "NatNet version"))  # type: ignore[arg-type]


def _decode_connect(r: _Reader) -> ConnectRequest:
    if r.remaining < SENDER_BYTES:
        # empty (PacketClient.cpp) or a bare name such as "Ping\0" (PyPI natnet)
        return ConnectRequest(_fixed_name(r.raw(r.remaining, "client name")))
    s = _read_sender(r)
    if r.remaining < _CONNECT_OPTIONS_BYTES:  # NatNetLib: the sSender block alone
        return ConnectRequest(s.app_name, s.app_version, s.natnet_version)
    (sub_only,) = r.unpack(_U8, "subscribed-data-only flag")
    req_v = r.unpack(_U8X4, "requested version")
    return ConnectRequest(s.app_name, s.app_version, s.natnet_version, bool(sub_only), req_v)  # type: ignore[arg-type]


def _decode_serverinfo(r: _Reader) -> ServerInfo:
    if r.remaining < SENDER_BYTES or SENDER_BYTES < r.remaining < SENDER_BYTES + _CONN_INFO.size:
        raise NatNetDecodeError(
            f"server info payload is {r.remaining} bytes; expected {SENDER_BYTES}, or "
            f">= {SENDER_BYTES + _CONN_INFO.size} with connection info"
        )
    s = _read_sender(r)
    conn = None
    if r.remaining:
        freq, port, multicast, a, b, c, d = r.unpack(_CONN_INFO, "connection info")
        conn = ConnectionInfo(freq, port, multicast, (a, b, c, d))
    return ServerInfo(s.app_name, s.app_version, s.natnet_version, conn)


def _text(r: _Reader, what: str) -> str:
    """A NUL-terminated text; one without its NUL takes the rest of the payload."""
    if r.data.find(b"\0", r.pos, r.end) < 0:
        return r.raw(r.remaining, what).decode("utf-8", "replace")
    return r.cstring(what)


_EMPTY = {
    MessageId.KEEPALIVE: KeepAlive,
    MessageId.REQUEST_FRAMEOFDATA: RequestFrameOfData,
    MessageId.DISCONNECT: Disconnect,
}


def decode_datagram(datagram: bytes | bytearray | memoryview, version: Version | None = None) -> Decoded:
    """Decode one datagram; also report how many unknown bytes were skipped.

    `version` is the server's bitstream (major, minor), needed for
    NAT_FRAMEOFDATA and NAT_MODELDEF; other messages do not depend on it (a
    client decodes NAT_SERVERINFO before it knows the version). Raises
    `NatNetDecodeError` on anything malformed (`NatNetVersionError` if
    `version` has no known layout), never anything else.
    """
    buf = bytes(datagram)
    n = len(buf)
    if n > MAX_DATAGRAM_BYTES:
        raise NatNetDecodeError(f"oversized datagram: {n} > {MAX_DATAGRAM_BYTES} bytes")
    if n < HEADER_BYTES:
        raise NatNetDecodeError(f"truncated: {n} bytes is shorter than the 4-byte header")
    msg_id, size = _HEADER.unpack_from(buf, 0)
    if size + HEADER_BYTES > n:
        raise NatNetDecodeError(f"truncated: header says {size} payload bytes, datagram has {n - HEADER_BYTES}")
    try:
        mid = MessageId(msg_id)
    except ValueError:
        raise NatNetDecodeError(f"unknown message id {msg_id}") from None
    tally = [n - HEADER_BYTES - size]  # e.g. the NUL OptiTrack's SDK appends after a 0-byte request
    r = _Reader(buf, HEADER_BYTES, HEADER_BYTES + size, tally)
    msg: Message
    if mid is MessageId.FRAMEOFDATA or mid is MessageId.MODELDEF:
        if version is None:
            raise NatNetDecodeError(f"{mid.name} needs the server's NatNet version, which is not known yet")
        lay = layout(version)
        msg = _decode_frame(r, lay) if mid is MessageId.FRAMEOFDATA else _decode_modeldef(r, lay)
    elif mid is MessageId.CONNECT:
        msg = _decode_connect(r)
    elif mid is MessageId.SERVERINFO:
        msg = _decode_serverinfo(r)
    elif mid is MessageId.REQUEST_MODELDEF:
        msg = RequestModelDef(r.i32("types") if r.remaining == 4 else None)
    elif mid is MessageId.REQUEST:
        msg = Request(_text(r, "request"))
    elif mid is MessageId.MESSAGESTRING:
        msg = MessageString(_text(r, "message"))
    elif mid is MessageId.RESPONSE:
        msg = Response(r.raw(r.remaining, "response"))
    elif mid is MessageId.ECHOREQUEST:
        msg = EchoRequest(r.unpack(_U64, "echo request")[0])
    elif mid is MessageId.ECHORESPONSE:
        msg = EchoResponse(*r.unpack(struct.Struct("<2Q"), "echo response"))
    elif mid is MessageId.DISCOVERY:
        msg = Discovery(_read_sender(r))
    elif mid is MessageId.UNRECOGNIZED_REQUEST:
        msg = UnrecognizedRequest(_read_sender(r) if r.remaining >= SENDER_BYTES else None)
    else:
        msg = _EMPTY[mid]()
    r.skip_rest()
    return Decoded(msg, tally[0])


def decode(datagram: bytes | bytearray | memoryview, version: Version | None = None) -> Message:
    """Decode one datagram (see `decode_datagram`, which also counts skipped bytes)."""
    return decode_datagram(datagram, version).message


def peek_rigid_body(datagram: bytes, version: Version, body_id: int) -> tuple[int, RigidBody] | None:
    """(frame number, the rigid body ``body_id``) of a NAT_FRAMEOFDATA datagram, read without decoding
    the rest: the frame's header and the lists before its rigid bodies are skipped (by their byte
    sizes from 4.1 on, by their counts before), the bodies searched in place. For answering a frame
    the moment it arrives; its full decode follows and is what the estimators take.

    None, never an exception, wherever this is not a well-formed frame up to and including that
    body, the body is absent, or the layout's bodies are not the fixed 38 bytes (2.x, unknown
    layouts): then nothing may be read from it before decode_datagram. Where it returns a body,
    decode_datagram either refuses the datagram (garbage after the body) or reads the same frame
    number and body (tested over the captures and mutated frames)."""
    n = len(datagram)
    if n < 12 or n > MAX_DATAGRAM_BYTES or not is_decodable(version):
        return None
    msg_id, size = _HEADER.unpack_from(datagram, 0)
    if msg_id != MessageId.FRAMEOFDATA or size + HEADER_BYTES > n:
        return None
    rd = _frame_readers(version)
    if not rd.rigid_body_fixed:
        return None
    end = HEADER_BYTES + size
    sizes = layout(version).sizes
    frame_number = _I32.unpack_from(datagram, 4)[0]
    pos = 8
    if sizes:  # marker sets, unlabelled markers: count and byte size, skipped whole
        for _ in range(2):
            span = _fixed_list_span(datagram, pos, end, True, 0)
            if span is None:
                return None
            pos = span[2]
    else:
        if pos + 4 > end:
            return None
        count = _I32.unpack_from(datagram, pos)[0]
        if count < 0 or count * 5 > end - pos - 4:
            return None
        pos += 4
        for _ in range(count):  # marker sets: name, count, positions
            nul = datagram.find(b"\0", pos, end)
            if nul < 0 or nul + 5 > end:
                return None
            markers = _I32.unpack_from(datagram, nul + 1)[0]
            pos = nul + 5 + 12 * markers
            if markers < 0 or pos > end:
                return None
        span = _fixed_list_span(datagram, pos, end, False, _VEC3.size)  # unlabelled markers
        if span is None:
            return None
        pos = span[2]
    span = _fixed_list_span(datagram, pos, end, sizes, _RIGID_BODY.size)
    if span is None:
        return None
    count, pos, _ = span
    found = None
    for k in range(count):  # the last of a repeated id, as the client keeps it
        if _I32.unpack_from(datagram, pos + k * _RIGID_BODY.size)[0] == body_id:
            found = pos + k * _RIGID_BODY.size
    return None if found is None else (frame_number, _rigid_body(*_RIGID_BODY.unpack_from(datagram, found)))


def peek_message_id(datagram: bytes | bytearray | memoryview) -> int | None:
    """Message id of a datagram without decoding it (None if too short)."""
    if len(datagram) < 2:
        return None
    return int.from_bytes(bytes(datagram[:2]), "little")


# --------------------------------------------------------------------------
# Writing


def _pack(st: struct.Struct, *values: object) -> bytes:
    try:
        return st.pack(*values)
    except struct.error as exc:
        raise NatNetEncodeError(f"value out of range for {st.format!r}: {exc}") from None


def _cstr(s: str) -> bytes:
    raw = s.encode("utf-8")
    if b"\0" in raw:
        raise NatNetEncodeError(f"string {s!r} contains NUL")
    return raw + b"\0"


def _fixed(s: str, width: int = MAX_NAME_BYTES) -> bytes:
    raw = s.encode("utf-8")
    if len(raw) >= width or b"\0" in raw:
        raise NatNetEncodeError(f"name {s!r} does not fit {width - 1} bytes without NUL")
    return raw.ljust(width, b"\0")


def _w_list(lay: Layout, items: list[bytes]) -> bytes:
    body = b"".join(items)
    head = _pack(_I32, len(items))
    if lay.sizes:
        head += _pack(_I32, len(body))
    return head + body


def _w_rigid_body(b: RigidBody) -> bytes:
    return _pack(_RIGID_BODY, b.body_id, *b.position_m, *b.orientation_xyzw, b.mean_error_m, b.params)


def _w_marker26(m: LabeledMarker | AssetMarker) -> bytes:
    return _pack(_MARKER26, m.marker_id, *m.position_m, m.size_m, m.params, m.residual)


def _w_analog(d: AnalogDevice) -> bytes:
    out = [_pack(_I32, d.device_id), _pack(_I32, len(d.channels))]
    for ch in d.channels:
        out.append(_pack(_I32, len(ch)))
        out.append(_pack(struct.Struct(f"<{len(ch)}f"), *ch))
    return b"".join(out)


def _encode_frame(f: FrameOfData, lay: Layout) -> bytes:
    if not lay.assets and (f.assets or f.precision_timestamp_s or f.precision_timestamp_frac):
        raise NatNetEncodeError("assets and precision timestamps exist only from NatNet 4.1")
    if f.software_latency_s:
        raise NatNetEncodeError("the software-latency field exists only before NatNet 3.0")
    parts = [_pack(_I32, f.frame_number)]
    parts.append(
        _w_list(
            lay,
            [_cstr(m.name) + _pack(_I32, len(m.positions_m)) + b"".join(_pack(_VEC3, *p) for p in m.positions_m) for m in f.marker_sets],
        )
    )
    parts.append(_w_list(lay, [_pack(_VEC3, *p) for p in f.legacy_markers_m]))
    parts.append(_w_list(lay, [_w_rigid_body(b) for b in f.rigid_bodies]))
    parts.append(
        _w_list(
            lay,
            [_pack(_I32, s.skeleton_id) + _pack(_I32, len(s.bodies)) + b"".join(_w_rigid_body(b) for b in s.bodies) for s in f.skeletons],
        )
    )
    if lay.assets:
        parts.append(
            _w_list(
                lay,
                [
                    _pack(_I32, a.asset_id)
                    + _pack(_I32, len(a.bodies))
                    + b"".join(_w_rigid_body(b) for b in a.bodies)
                    + _pack(_I32, len(a.markers))
                    + b"".join(_w_marker26(m) for m in a.markers)
                    for a in f.assets
                ],
            )
        )
    parts.append(_w_list(lay, [_w_marker26(m) for m in f.labeled_markers]))
    parts.append(_w_list(lay, [_w_analog(d) for d in f.force_plates]))
    parts.append(_w_list(lay, [_w_analog(d) for d in f.devices]))
    parts.append(_pack(_TIMECODE, f.timecode, f.timecode_sub))
    parts.append(_pack(_F64, f.timestamp_s))
    parts.append(_pack(_HIRES, f.camera_mid_exposure_ticks, f.camera_data_received_ticks, f.transmit_ticks))
    if lay.precision_timestamp:
        parts.append(_pack(_TIMECODE, f.precision_timestamp_s, f.precision_timestamp_frac))
    parts.append(_pack(_I16, f.params))
    parts.append(_pack(_I32, f.end_of_data))
    return b"".join(parts)


def _w_rb_description(d: RigidBodyDescription, lay: Layout) -> bytes:
    out = [_cstr(d.name), _pack(_I32, d.body_id), _pack(_I32, d.parent_id), _pack(_VEC3, *d.offset_m)]
    if lay.rb_orientation:
        out.append(_pack(_QUAT, *(d.orientation_xyzw or (0.0, 0.0, 0.0, 1.0))))
    elif d.orientation_xyzw is not None:
        raise NatNetEncodeError("rigid-body description orientations exist only from NatNet 4.2")
    out.append(_pack(_I32, len(d.markers)))
    out.extend(_pack(_VEC3, *m.offset_m) for m in d.markers)
    out.extend(_pack(_I32, m.active_label) for m in d.markers)
    if lay.rb_marker_names:
        out.extend(_cstr(m.name) for m in d.markers)
    elif any(m.name for m in d.markers):
        raise NatNetEncodeError("rigid-body marker names exist only from NatNet 4.0")
    return b"".join(out)


def _w_names(names: tuple[str, ...]) -> bytes:
    return _pack(_I32, len(names)) + b"".join(_cstr(n) for n in names)


def _w_description(d: Description, lay: Layout) -> tuple[int, bytes]:
    if isinstance(d, MarkerSetDescription):
        return DescriptorType.MARKER_SET, _cstr(d.name) + _w_names(d.marker_names)
    if isinstance(d, RigidBodyDescription):
        return DescriptorType.RIGID_BODY, _w_rb_description(d, lay)
    if isinstance(d, SkeletonDescription):
        body = _cstr(d.name) + _pack(_I32, d.skeleton_id) + _pack(_I32, len(d.bones))
        return DescriptorType.SKELETON, body + b"".join(_w_rb_description(b, lay) for b in d.bones)
    if isinstance(d, ForcePlateDescription):
        if len(d.calibration) != 12 or any(len(row) != 12 for row in d.calibration) or len(d.corners) != 4:
            raise NatNetEncodeError("a force plate has a 12x12 calibration matrix and 4 corners")
        body = (
            _pack(_I32, d.plate_id) + _cstr(d.serial) + _pack(_F32, d.width) + _pack(_F32, d.length)
            + _pack(_VEC3, *d.origin) + _pack(_CAL_MATRIX, *(v for row in d.calibration for v in row))
            + _pack(_CORNERS, *(v for c in d.corners for v in c))
            + _pack(_I32, d.plate_type) + _pack(_I32, d.channel_data_type) + _w_names(d.channel_names)
        )
        return DescriptorType.FORCE_PLATE, body
    if isinstance(d, DeviceDescription):
        body = (
            _pack(_I32, d.device_id) + _cstr(d.name) + _cstr(d.serial) + _pack(_I32, d.device_type)
            + _pack(_I32, d.channel_data_type) + _w_names(d.channel_names)
        )
        return DescriptorType.DEVICE, body
    if isinstance(d, CameraDescription):
        return DescriptorType.CAMERA, _cstr(d.name) + _pack(_VEC3, *d.position_m) + _pack(_QUAT, *d.orientation_xyzw)
    if isinstance(d, AssetDescription):
        body = [_cstr(d.name), _pack(_I32, d.asset_type), _pack(_I32, d.asset_id), _pack(_I32, len(d.bodies))]
        body.extend(_w_rb_description(b, lay) for b in d.bodies)
        body.append(_pack(_I32, len(d.markers)))
        for m in d.markers:
            body.append(_cstr(m.name) + _pack(_I32, m.marker_id) + _pack(_VEC3, *m.position_m) + _pack(_F32, m.size_m) + _pack(_I16, m.params))
        return DescriptorType.ASSET, b"".join(body)
    if isinstance(d, OpaqueDescription):
        if not lay.sizes:
            raise NatNetEncodeError("opaque descriptors need the 4.1 size prefix")
        return d.type_id, d.data
    raise NatNetEncodeError(f"not a description: {d!r}")


def _encode_modeldef(m: ModelDef, lay: Layout) -> bytes:
    parts = [_pack(_I32, len(m.descriptions))]
    for d in m.descriptions:
        type_id, body = _w_description(d, lay)
        parts.append(_pack(_I32, int(type_id)))
        if lay.sizes:
            parts.append(_pack(_I32, len(body)))
        parts.append(body)
    return b"".join(parts)


def _w_sender(s: Sender) -> bytes:
    return _fixed(s.app_name) + _pack(_U8X4, *s.app_version) + _pack(_U8X4, *s.natnet_version)


def _encode_payload(msg: Message, version: Version | None) -> tuple[MessageId, bytes]:
    if isinstance(msg, FrameOfData):
        return MessageId.FRAMEOFDATA, _encode_frame(msg, _encodable(version))
    if isinstance(msg, ModelDef):
        return MessageId.MODELDEF, _encode_modeldef(msg, _encodable(version))
    if isinstance(msg, ConnectRequest):
        body = (
            _w_sender(Sender(msg.app_name, msg.app_version, msg.natnet_version))
            + _pack(_U8, int(msg.subscribed_data_only))
            + _pack(_U8X4, *msg.requested_version)
            + b"\0\0"  # the SDK's padding of the options struct
        )
        return MessageId.CONNECT, body
    if isinstance(msg, ServerInfo):
        body = _w_sender(Sender(msg.app_name, msg.app_version, msg.natnet_version))
        if msg.connection is not None:
            c = msg.connection
            body += _pack(_CONN_INFO, c.high_res_clock_frequency_hz, c.data_port, c.is_multicast, *c.multicast_group)
        return MessageId.SERVERINFO, body
    if isinstance(msg, RequestModelDef):
        return MessageId.REQUEST_MODELDEF, b"" if msg.types is None else _pack(_I32, msg.types)
    if isinstance(msg, Request):
        return MessageId.REQUEST, _cstr(msg.command)
    if isinstance(msg, MessageString):
        return MessageId.MESSAGESTRING, _cstr(msg.text)
    if isinstance(msg, Response):
        return MessageId.RESPONSE, bytes(msg.data)
    if isinstance(msg, EchoRequest):
        return MessageId.ECHOREQUEST, _pack(_U64, msg.request_ticks)
    if isinstance(msg, EchoResponse):
        return MessageId.ECHORESPONSE, _pack(struct.Struct("<2Q"), msg.request_ticks, msg.server_ticks)
    if isinstance(msg, Discovery):
        return MessageId.DISCOVERY, _w_sender(msg.sender)
    if isinstance(msg, UnrecognizedRequest):
        return MessageId.UNRECOGNIZED_REQUEST, b"" if msg.sender is None else _w_sender(msg.sender)
    for mid, cls in _EMPTY.items():
        if type(msg) is cls:
            return mid, b""
    raise NatNetEncodeError(f"not a NatNet message: {msg!r}")


def encode(msg: Message, version: Version | None = None) -> bytes:
    """Encode one message as a datagram (header + payload).

    Frames and model definitions need `version`, one of `ENCODABLE_VERSIONS`.
    Raises `NatNetEncodeError` if the message cannot be represented
    (out-of-range integer, name too long, datagram above `MAX_DATAGRAM_BYTES`,
    a field the version does not have)."""
    mid, payload = _encode_payload(msg, version)
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise NatNetEncodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return _HEADER.pack(int(mid), len(payload)) + payload
