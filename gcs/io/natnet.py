"""OptiTrack NatNet wire codec: bytes in, frozen dataclasses out, and back.

Pure and I/O-free, used by the GCS client (`gcs.io.natnet_client`) and by the
simulator's server (`sim_bridge.mocap_server`), so both sides speak exactly the
same bytes. Layouts follow the NatNet SDK depacketization samples
(NatNetClient.py / PacketClient.cpp) for bitstream versions 3.1 and 4.1.

Wire conventions: little-endian; every datagram starts with a header
``uint16 message id, uint16 payload size [bytes]``. Positions are metres in the
Motive frame (Y-up by default; converting axes is `gcs.io.frames`' job).
Quaternions are scalar-last ``(qx, qy, qz, qw)``.

Protocol 4.1 differs from 3.x in two places that matter here: every list in a
frame of data (and every descriptor in a model definition) is followed, after
its count (or type tag), by an int32 byte size of what follows; the frame suffix
adds two uint32 precision-timestamp fields; frames carry an asset list after
skeletons; rigid-body descriptions carry marker names.

The decoder never lets `IndexError`, `struct.error` or `UnicodeDecodeError`
out: every malformed input raises `NatNetDecodeError` with a reason.
"""

from __future__ import annotations

import math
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
"""Fixed width of the application-name field in NAT_CONNECT / NAT_SERVERINFO."""

Version = tuple[int, int]
SUPPORTED_VERSIONS: tuple[Version, ...] = ((3, 1), (4, 1))

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Version4 = tuple[int, int, int, int]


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


class NatNetEncodeError(ValueError):
    """A message cannot be represented on the wire (range, size, version)."""


def _check_version(version: Version) -> Version:
    v = (int(version[0]), int(version[1]))
    if v not in SUPPORTED_VERSIONS:
        raise ValueError(f"NatNet version {v} not supported; expected one of {SUPPORTED_VERSIONS}")
    return v


def _has_sizes(version: Version) -> bool:
    """4.1+ prefixes every list / descriptor with its byte size."""
    return version >= (4, 1)


# --------------------------------------------------------------------------
# Messages: frozen dataclasses


@dataclass(frozen=True)
class ConnectRequest:
    """NAT_CONNECT: client hello. The SDK sends an sSender block ("Ping" as
    name) followed by connection options (subscribed-data-only flag and the
    bitstream version it would like). A bare ``"Ping\\0"`` is also accepted."""

    app_name: str = "Ping"
    app_version: Version4 = (0, 0, 0, 0)
    natnet_version: Version4 = (0, 0, 0, 0)
    subscribed_data_only: bool = False
    requested_version: Version4 = (0, 0, 0, 0)


@dataclass(frozen=True)
class ConnectionInfo:
    """The sSender_Server tail of NAT_SERVERINFO (NatNet 4.x)."""

    high_res_clock_frequency_hz: int
    data_port: int
    is_multicast: bool
    multicast_group: tuple[int, int, int, int] = (239, 255, 42, 99)


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO: tells the client which bitstream version to decode."""

    app_name: str
    app_version: Version4
    natnet_version: Version4
    connection: ConnectionInfo | None = None

    @property
    def protocol_version(self) -> Version:
        """(major, minor) of the bitstream the server streams."""
        return (self.natnet_version[0], self.natnet_version[1])


@dataclass(frozen=True)
class KeepAlive:
    """NAT_KEEPALIVE: keeps a unicast subscription alive (empty payload)."""


@dataclass(frozen=True)
class RequestModelDef:
    """NAT_REQUEST_MODELDEF; `types` is an optional int32 filter some clients send."""

    types: int | None = None


@dataclass(frozen=True)
class RequestFrameOfData:
    """NAT_REQUEST_FRAMEOFDATA (empty payload)."""


@dataclass(frozen=True)
class Disconnect:
    """NAT_DISCONNECT (empty payload)."""


@dataclass(frozen=True)
class UnrecognizedRequest:
    """NAT_UNRECOGNIZED_REQUEST: server reply to a request it does not know."""


@dataclass(frozen=True)
class Request:
    """NAT_REQUEST: a text command (e.g. "Bitstream")."""

    command: str


@dataclass(frozen=True)
class Response:
    """NAT_RESPONSE: opaque reply bytes (an int32 code or a NUL-ended string)."""

    data: bytes


@dataclass(frozen=True)
class MessageString:
    """NAT_MESSAGESTRING: a NUL-terminated text message."""

    text: str


@dataclass(frozen=True)
class RigidBodyMarkerDescription:
    """One marker of a rigid-body description; `name` is sent from 4.0 on."""

    offset_m: Vec3
    active_label: int = 0
    name: str = ""


@dataclass(frozen=True)
class RigidBodyDescription:
    """Lets a client find a body id by its Motive name."""

    name: str
    body_id: int
    parent_id: int = -1
    offset_m: Vec3 = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarkerDescription, ...] = ()


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class SkeletonDescription:
    name: str
    skeleton_id: int
    bodies: tuple[RigidBodyDescription, ...] = ()


@dataclass(frozen=True)
class OpaqueDescription:
    """A 4.1 descriptor this codec does not interpret, kept byte-exact (its
    size prefix makes it skippable)."""

    type_id: int
    data: bytes


Description = Union[MarkerSetDescription, RigidBodyDescription, SkeletonDescription, OpaqueDescription]


@dataclass(frozen=True)
class ModelDef:
    """NAT_MODELDEF: the list of data descriptions."""

    descriptions: tuple[Description, ...] = ()

    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        """Top-level rigid-body descriptions (not skeleton bones)."""
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))


@dataclass(frozen=True)
class MarkerSet:
    name: str
    positions_m: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class RigidBody:
    """One rigid body in a frame: pose in the mocap frame, scalar-last quaternion."""

    body_id: int
    position_m: Vec3
    orientation_xyzw: Quat
    mean_error_m: float = 0.0
    params: int = 1
    """int16 flags; bit 0 = tracking valid."""

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class Skeleton:
    skeleton_id: int
    bodies: tuple[RigidBody, ...] = ()


@dataclass(frozen=True)
class LabeledMarker:
    marker_id: int
    position_m: Vec3
    size_m: float = 0.0
    params: int = 0
    residual: float = 0.0
    """Raw wire value (the SDK multiplies it by 1000 for display)."""


@dataclass(frozen=True)
class AssetMarker:
    marker_id: int
    position_m: Vec3
    size_m: float = 0.0
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True)
class Asset:
    """4.1+ only (trained markersets); must stay empty for 3.x."""

    asset_id: int
    bodies: tuple[RigidBody, ...] = ()
    markers: tuple[AssetMarker, ...] = ()


@dataclass(frozen=True)
class AnalogDevice:
    """A force plate or peripheral device: per channel, its sub-frame samples."""

    device_id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class FrameOfData:
    """NAT_FRAMEOFDATA. Timestamps: `timestamp_s` is Motive's software
    timestamp [s]; the `*_ticks` fields count the server's high-resolution
    clock (see `ConnectionInfo.high_res_clock_frequency_hz`)."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    marker_sets: tuple[MarkerSet, ...] = ()
    legacy_markers_m: tuple[Vec3, ...] = ()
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
    """4.1 only: whole seconds of the precision (PTP) timestamp."""
    precision_timestamp_frac: int = 0
    """4.1 only: fractional part of the precision timestamp, as sent by the server
    (`sim_bridge.mocap_server` uses units of 2**-32 s)."""
    params: int = 0
    """int16 flags; bit 0 = recording, bit 1 = tracked models changed."""
    end_of_data: int = 0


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
    UnrecognizedRequest,
]

# --------------------------------------------------------------------------
# Reading

_I16 = struct.Struct("<h")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<3f")
_QUAT = struct.Struct("<4f")
_U8X4 = struct.Struct("<4B")
_HEADER = struct.Struct("<HH")
_RIGID_BODY = struct.Struct("<i3f4ffh")  # 38 bytes
_MARKER26 = struct.Struct("<i3ffhf")  # labeled / asset marker, 26 bytes
_CONN_INFO = struct.Struct("<QH?4B")  # 15 bytes

_SENDER_BYTES = MAX_NAME_BYTES + 8  # name + app version + NatNet version
_CONNECT_BYTES = _SENDER_BYTES + 1 + 4 + 2  # + options + SDK padding = 271


class _Reader:
    """Bounds-checked cursor over a payload (a window [pos, end) of `data`)."""

    __slots__ = ("data", "pos", "end")

    def __init__(self, data: bytes, pos: int = 0, end: int | None = None) -> None:
        self.data = data
        self.pos = pos
        self.end = len(data) if end is None else end

    @property
    def remaining(self) -> int:
        return self.end - self.pos

    def need(self, n: int, what: str) -> None:
        if n < 0 or self.pos + n > self.end:
            raise NatNetDecodeError(
                f"truncated: {what} needs {n} bytes at offset {self.pos}, {self.remaining} left"
            )

    def unpack(self, st: struct.Struct, what: str) -> tuple:
        self.need(st.size, what)
        out = st.unpack_from(self.data, self.pos)
        self.pos += st.size
        return out

    def i32(self, what: str) -> int:
        return self.unpack(_I32, what)[0]

    def raw(self, n: int, what: str) -> bytes:
        self.need(n, what)
        out = self.data[self.pos : self.pos + n]
        self.pos += n
        return out

    def cstring(self, what: str) -> str:
        idx = self.data.find(b"\0", self.pos, self.end)  # no copy: garbage cannot make this quadratic
        if idx < 0:
            raise NatNetDecodeError(f"truncated: {what} string has no NUL terminator")
        raw = self.data[self.pos : idx]
        self.pos = idx + 1
        return _utf8(raw, what)

    def count(self, what: str, min_item_bytes: int) -> int:
        """A list count, bounded by what the remaining bytes could hold."""
        n = self.i32(f"{what} count")
        if n < 0:
            raise NatNetDecodeError(f"negative {what} count {n}")
        if n * min_item_bytes > self.remaining:
            raise NatNetDecodeError(
                f"truncated: {n} {what} need >= {n * min_item_bytes} bytes, {self.remaining} left"
            )
        return n


def _utf8(raw: bytes, what: str) -> str:
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise NatNetDecodeError(f"{what} is not UTF-8: {exc.reason}") from None


T = TypeVar("T")


def _sized_list(
    r: _Reader, version: Version, what: str, min_item_bytes: int, item: Callable[[_Reader], T]
) -> tuple[T, ...]:
    """count, [4.1: int32 byte size], items; the size must match exactly."""
    n = r.count(what, min_item_bytes)
    if not _has_sizes(version):
        return tuple(item(r) for _ in range(n))
    size = r.i32(f"{what} byte size")
    if size < 0:
        raise NatNetDecodeError(f"negative {what} byte size {size}")
    r.need(size, f"{what} list")
    sub = _Reader(r.data, r.pos, r.pos + size)
    if n * min_item_bytes > size:
        raise NatNetDecodeError(f"{what} byte size {size} too small for {n} items")
    items = tuple(item(sub) for _ in range(n))
    if sub.pos != sub.end:
        raise NatNetDecodeError(f"{what} byte size {size} disagrees with content ({sub.pos - r.pos})")
    r.pos = sub.end
    return items


def _finite(values: tuple[float, ...], what: str) -> None:
    if not all(math.isfinite(v) for v in values):
        raise NatNetDecodeError(f"non-finite value in {what}: {values}")


def _read_rigid_body(r: _Reader) -> RigidBody:
    body_id, x, y, z, qx, qy, qz, qw, err, params = r.unpack(_RIGID_BODY, "rigid body")
    _finite((x, y, z, qx, qy, qz, qw, err), f"rigid body {body_id}")
    return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), err, params)


def _read_vec3(r: _Reader) -> Vec3:
    return r.unpack(_VEC3, "marker position")  # type: ignore[return-value]


def _read_marker_set(r: _Reader) -> MarkerSet:
    name = r.cstring("marker set name")
    n = r.count("marker", 12)
    return MarkerSet(name, tuple(_read_vec3(r) for _ in range(n)))


def _read_skeleton(r: _Reader) -> Skeleton:
    skel_id = r.i32("skeleton id")
    n = r.count("skeleton rigid body", _RIGID_BODY.size)
    return Skeleton(skel_id, tuple(_read_rigid_body(r) for _ in range(n)))


def _read_marker26(r: _Reader) -> tuple:
    mid, x, y, z, size, params, residual = r.unpack(_MARKER26, "marker")
    return mid, (x, y, z), size, params, residual


def _read_labeled_marker(r: _Reader) -> LabeledMarker:
    return LabeledMarker(*_read_marker26(r))


def _read_asset(r: _Reader) -> Asset:
    asset_id = r.i32("asset id")
    nb = r.count("asset rigid body", _RIGID_BODY.size)
    bodies = tuple(_read_rigid_body(r) for _ in range(nb))
    nm = r.count("asset marker", _MARKER26.size)
    markers = tuple(AssetMarker(*_read_marker26(r)) for _ in range(nm))
    return Asset(asset_id, bodies, markers)


def _read_analog(r: _Reader) -> AnalogDevice:
    dev_id = r.i32("device id")
    nch = r.count("channel", 4)
    channels = []
    for _ in range(nch):
        nf = r.count("channel frame", 4)
        channels.append(tuple(r.unpack(_F32, "channel value")[0] for _ in range(nf)))
    return AnalogDevice(dev_id, tuple(channels))


def _decode_frame(r: _Reader, version: Version) -> FrameOfData:
    frame_number = r.i32("frame number")
    marker_sets = _sized_list(r, version, "marker set", 5, _read_marker_set)
    legacy = _sized_list(r, version, "legacy marker", 12, _read_vec3)
    bodies = _sized_list(r, version, "rigid body", _RIGID_BODY.size, _read_rigid_body)
    skeletons = _sized_list(r, version, "skeleton", 8, _read_skeleton)
    assets: tuple[Asset, ...] = ()
    if version >= (4, 1):
        assets = _sized_list(r, version, "asset", 12, _read_asset)
    labeled = _sized_list(r, version, "labeled marker", _MARKER26.size, _read_labeled_marker)
    plates = _sized_list(r, version, "force plate", 8, _read_analog)
    devices = _sized_list(r, version, "device", 8, _read_analog)
    timecode, timecode_sub = r.unpack(struct.Struct("<II"), "timecode")
    (timestamp_s,) = r.unpack(_F64, "timestamp")
    mid, received, transmit = r.unpack(struct.Struct("<3Q"), "camera timestamps")
    prec_s = prec_frac = 0
    if version >= (4, 1):
        prec_s, prec_frac = r.unpack(struct.Struct("<II"), "precision timestamp")
    (params,) = r.unpack(_I16, "frame params")
    eod = r.i32("end of data")
    if not math.isfinite(timestamp_s):
        raise NatNetDecodeError(f"non-finite frame timestamp {timestamp_s}")
    return FrameOfData(
        frame_number=frame_number,
        rigid_bodies=bodies,
        marker_sets=marker_sets,
        legacy_markers_m=legacy,
        skeletons=skeletons,
        assets=assets,
        labeled_markers=labeled,
        force_plates=plates,
        devices=devices,
        timecode=timecode,
        timecode_sub=timecode_sub,
        timestamp_s=timestamp_s,
        camera_mid_exposure_ticks=mid,
        camera_data_received_ticks=received,
        transmit_ticks=transmit,
        precision_timestamp_s=prec_s,
        precision_timestamp_frac=prec_frac,
        params=params,
        end_of_data=eod,
    )


def _read_rb_description(r: _Reader, version: Version) -> RigidBodyDescription:
    name = r.cstring("rigid body name")
    body_id = r.i32("rigid body id")
    parent_id = r.i32("parent id")
    offset = r.unpack(_VEC3, "rigid body offset")
    n = r.count("rigid body marker", 16)
    positions = [r.unpack(_VEC3, "marker offset") for _ in range(n)]
    labels = [r.i32("marker active label") for _ in range(n)]
    names = [r.cstring("marker name") for _ in range(n)] if version >= (4, 0) else [""] * n
    markers = tuple(RigidBodyMarkerDescription(p, lab, nm) for p, lab, nm in zip(positions, labels, names))
    return RigidBodyDescription(name, body_id, parent_id, offset, markers)


def _read_description_body(r: _Reader, type_id: int, version: Version) -> Description:
    if type_id == DescriptorType.MARKER_SET:
        name = r.cstring("marker set name")
        n = r.count("marker name", 1)
        return MarkerSetDescription(name, tuple(r.cstring("marker name") for _ in range(n)))
    if type_id == DescriptorType.RIGID_BODY:
        return _read_rb_description(r, version)
    if type_id == DescriptorType.SKELETON:
        name = r.cstring("skeleton name")
        skel_id = r.i32("skeleton id")
        n = r.count("skeleton bone", 25)
        return SkeletonDescription(name, skel_id, tuple(_read_rb_description(r, version) for _ in range(n)))
    raise NatNetDecodeError(f"descriptor type {type_id} not decodable in NatNet {version[0]}.{version[1]}")


def _decode_modeldef(r: _Reader, version: Version) -> ModelDef:
    n = r.count("descriptor", 4)
    out: list[Description] = []
    for _ in range(n):
        type_id = r.i32("descriptor type")
        if not _has_sizes(version):
            out.append(_read_description_body(r, type_id, version))
            continue
        size = r.i32("descriptor byte size")
        if size < 0:
            raise NatNetDecodeError(f"negative descriptor byte size {size}")
        r.need(size, "descriptor")
        sub = _Reader(r.data, r.pos, r.pos + size)
        if type_id in (DescriptorType.MARKER_SET, DescriptorType.RIGID_BODY, DescriptorType.SKELETON):
            desc = _read_description_body(sub, type_id, version)
            if sub.pos != sub.end:
                raise NatNetDecodeError(f"descriptor byte size {size} disagrees with content")
        else:
            desc = OpaqueDescription(type_id, sub.raw(size, "descriptor"))
        out.append(desc)
        r.pos = sub.end
    return ModelDef(tuple(out))


def _fixed_name(raw: bytes, what: str) -> str:
    return _utf8(raw.split(b"\0", 1)[0], what)


def _decode_connect(r: _Reader) -> ConnectRequest:
    if r.remaining >= _SENDER_BYTES + 5:
        name = _fixed_name(r.raw(MAX_NAME_BYTES, "client name"), "client name")
        app_v = r.unpack(_U8X4, "client version")
        nn_v = r.unpack(_U8X4, "client NatNet version")
        (sub_only,) = r.unpack(struct.Struct("<B"), "subscribed-data-only")
        req_v = r.unpack(_U8X4, "requested version")
        r.pos = r.end  # SDK pads the options struct; padding is not data
        return ConnectRequest(name, app_v, nn_v, bool(sub_only), req_v)
    name = _fixed_name(r.raw(r.remaining, "client name"), "client name")
    return ConnectRequest(name)


def _decode_serverinfo(r: _Reader) -> ServerInfo:
    if r.remaining not in (_SENDER_BYTES, _SENDER_BYTES + _CONN_INFO.size):
        raise NatNetDecodeError(
            f"server info payload is {r.remaining} bytes; expected {_SENDER_BYTES} or "
            f"{_SENDER_BYTES + _CONN_INFO.size}"
        )
    name = _fixed_name(r.raw(MAX_NAME_BYTES, "server name"), "server name")
    app_v = r.unpack(_U8X4, "server version")
    nn_v = r.unpack(_U8X4, "server NatNet version")
    conn = None
    if r.remaining:
        freq, port, multicast, a, b, c, d = r.unpack(_CONN_INFO, "connection info")
        conn = ConnectionInfo(freq, port, multicast, (a, b, c, d))
    return ServerInfo(name, app_v, nn_v, conn)


def _expect_empty(r: _Reader, what: str) -> None:
    if r.remaining:
        raise NatNetDecodeError(f"{what} must have an empty payload, got {r.remaining} bytes")


def decode(datagram: bytes | bytearray | memoryview, version: Version | None = None) -> Message:
    """Decode one datagram.

    `version` is the server's bitstream (major, minor), needed for
    NAT_FRAMEOFDATA and NAT_MODELDEF; other messages do not depend on it (a
    client decodes NAT_SERVERINFO before it knows the version).
    Raises `NatNetDecodeError` on anything malformed, never anything else.
    """
    if version is not None:
        version = _check_version(version)
    buf = bytes(datagram)
    n = len(buf)
    if n > MAX_DATAGRAM_BYTES:
        raise NatNetDecodeError(f"oversized datagram: {n} > {MAX_DATAGRAM_BYTES} bytes")
    if n < HEADER_BYTES:
        raise NatNetDecodeError(f"truncated: {n} bytes is shorter than the 4-byte header")
    msg_id, size = _HEADER.unpack_from(buf, 0)
    if size + HEADER_BYTES > n:
        raise NatNetDecodeError(f"truncated: header says {size} payload bytes, datagram has {n - HEADER_BYTES}")
    if size + HEADER_BYTES < n:
        raise NatNetDecodeError(f"oversized: header says {size} payload bytes, datagram has {n - HEADER_BYTES}")
    try:
        mid = MessageId(msg_id)
    except ValueError:
        raise NatNetDecodeError(f"unknown message id {msg_id}") from None
    r = _Reader(buf, HEADER_BYTES, n)
    msg: Message
    if mid in (MessageId.FRAMEOFDATA, MessageId.MODELDEF) and version is None:
        raise NatNetDecodeError(f"{mid.name} needs the server's NatNet version, which is not known yet")
    if mid is MessageId.FRAMEOFDATA:
        assert version is not None
        msg = _decode_frame(r, version)
    elif mid is MessageId.MODELDEF:
        assert version is not None
        msg = _decode_modeldef(r, version)
    elif mid is MessageId.CONNECT:
        msg = _decode_connect(r)
    elif mid is MessageId.SERVERINFO:
        msg = _decode_serverinfo(r)
    elif mid is MessageId.REQUEST_MODELDEF:
        if r.remaining not in (0, 4):
            raise NatNetDecodeError(f"model-def request payload must be 0 or 4 bytes, got {r.remaining}")
        msg = RequestModelDef(r.i32("types") if r.remaining else None)
    elif mid is MessageId.REQUEST:
        msg = Request(r.cstring("request"))
    elif mid is MessageId.MESSAGESTRING:
        msg = MessageString(r.cstring("message"))
    elif mid is MessageId.RESPONSE:
        msg = Response(r.raw(r.remaining, "response"))
    else:
        _expect_empty(r, mid.name)
        msg = {
            MessageId.KEEPALIVE: KeepAlive,
            MessageId.REQUEST_FRAMEOFDATA: RequestFrameOfData,
            MessageId.DISCONNECT: Disconnect,
            MessageId.UNRECOGNIZED_REQUEST: UnrecognizedRequest,
        }[mid]()
    if r.pos != r.end:
        raise NatNetDecodeError(f"{r.end - r.pos} trailing bytes after {mid.name}")
    return msg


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


def _list(version: Version, items: list[bytes]) -> bytes:
    body = b"".join(items)
    head = _pack(_I32, len(items))
    if _has_sizes(version):
        head += _pack(_I32, len(body))
    return head + body


def _w_rigid_body(b: RigidBody) -> bytes:
    return _pack(_RIGID_BODY, b.body_id, *b.position_m, *b.orientation_xyzw, b.mean_error_m, b.params)


def _w_marker26(mid: int, pos: Vec3, size: float, params: int, residual: float) -> bytes:
    return _pack(_MARKER26, mid, *pos, size, params, residual)


def _w_analog(d: AnalogDevice) -> bytes:
    out = [_pack(_I32, d.device_id), _pack(_I32, len(d.channels))]
    for ch in d.channels:
        out.append(_pack(_I32, len(ch)))
        out.append(_pack(struct.Struct(f"<{len(ch)}f"), *ch))
    return b"".join(out)


def _encode_frame(f: FrameOfData, version: Version) -> bytes:
    if version < (4, 1) and (f.assets or f.precision_timestamp_s or f.precision_timestamp_frac):
        raise NatNetEncodeError("assets and precision timestamps exist only from NatNet 4.1")
    parts = [_pack(_I32, f.frame_number)]
    parts.append(
        _list(
            version,
            [
                _cstr(m.name) + _pack(_I32, len(m.positions_m)) + b"".join(_pack(_VEC3, *p) for p in m.positions_m)
                for m in f.marker_sets
            ],
        )
    )
    parts.append(_list(version, [_pack(_VEC3, *p) for p in f.legacy_markers_m]))
    parts.append(_list(version, [_w_rigid_body(b) for b in f.rigid_bodies]))
    parts.append(
        _list(
            version,
            [
                _pack(_I32, s.skeleton_id) + _pack(_I32, len(s.bodies)) + b"".join(_w_rigid_body(b) for b in s.bodies)
                for s in f.skeletons
            ],
        )
    )
    if version >= (4, 1):
        parts.append(
            _list(
                version,
                [
                    _pack(_I32, a.asset_id)
                    + _pack(_I32, len(a.bodies))
                    + b"".join(_w_rigid_body(b) for b in a.bodies)
                    + _pack(_I32, len(a.markers))
                    + b"".join(_w_marker26(m.marker_id, m.position_m, m.size_m, m.params, m.residual) for m in a.markers)
                    for a in f.assets
                ],
            )
        )
    parts.append(
        _list(
            version,
            [_w_marker26(m.marker_id, m.position_m, m.size_m, m.params, m.residual) for m in f.labeled_markers],
        )
    )
    parts.append(_list(version, [_w_analog(d) for d in f.force_plates]))
    parts.append(_list(version, [_w_analog(d) for d in f.devices]))
    parts.append(_pack(struct.Struct("<II"), f.timecode, f.timecode_sub))
    parts.append(_pack(_F64, f.timestamp_s))
    parts.append(
        _pack(struct.Struct("<3Q"), f.camera_mid_exposure_ticks, f.camera_data_received_ticks, f.transmit_ticks)
    )
    if version >= (4, 1):
        parts.append(_pack(struct.Struct("<II"), f.precision_timestamp_s, f.precision_timestamp_frac))
    parts.append(_pack(_I16, f.params))
    parts.append(_pack(_I32, f.end_of_data))
    return b"".join(parts)


def _w_rb_description(d: RigidBodyDescription, version: Version) -> bytes:
    out = [_cstr(d.name), _pack(_I32, d.body_id), _pack(_I32, d.parent_id), _pack(_VEC3, *d.offset_m)]
    out.append(_pack(_I32, len(d.markers)))
    out.extend(_pack(_VEC3, *m.offset_m) for m in d.markers)
    out.extend(_pack(_I32, m.active_label) for m in d.markers)
    if version >= (4, 0):
        out.extend(_cstr(m.name) for m in d.markers)
    elif any(m.name for m in d.markers):
        raise NatNetEncodeError("rigid-body marker names exist only from NatNet 4.0")
    return b"".join(out)


def _encode_modeldef(m: ModelDef, version: Version) -> bytes:
    parts = [_pack(_I32, len(m.descriptions))]
    for d in m.descriptions:
        if isinstance(d, MarkerSetDescription):
            type_id, body = DescriptorType.MARKER_SET, (
                _cstr(d.name) + _pack(_I32, len(d.marker_names)) + b"".join(_cstr(n) for n in d.marker_names)
            )
        elif isinstance(d, RigidBodyDescription):
            type_id, body = DescriptorType.RIGID_BODY, _w_rb_description(d, version)
        elif isinstance(d, SkeletonDescription):
            type_id, body = DescriptorType.SKELETON, (
                _cstr(d.name)
                + _pack(_I32, d.skeleton_id)
                + _pack(_I32, len(d.bodies))
                + b"".join(_w_rb_description(b, version) for b in d.bodies)
            )
        elif isinstance(d, OpaqueDescription):
            if not _has_sizes(version):
                raise NatNetEncodeError("opaque descriptors need the 4.1 size prefix")
            type_id, body = d.type_id, d.data
        else:
            raise NatNetEncodeError(f"not a description: {d!r}")
        parts.append(_pack(_I32, int(type_id)))
        if _has_sizes(version):
            parts.append(_pack(_I32, len(body)))
        parts.append(body)
    return b"".join(parts)


def _encode_payload(msg: Message, version: Version | None) -> tuple[MessageId, bytes]:
    if isinstance(msg, FrameOfData):
        return MessageId.FRAMEOFDATA, _encode_frame(msg, _need_version(version))
    if isinstance(msg, ModelDef):
        return MessageId.MODELDEF, _encode_modeldef(msg, _need_version(version))
    if isinstance(msg, ConnectRequest):
        body = (
            _fixed(msg.app_name)
            + _pack(_U8X4, *msg.app_version)
            + _pack(_U8X4, *msg.natnet_version)
            + _pack(struct.Struct("<B"), int(msg.subscribed_data_only))
            + _pack(_U8X4, *msg.requested_version)
            + b"\0\0"
        )
        return MessageId.CONNECT, body
    if isinstance(msg, ServerInfo):
        body = _fixed(msg.app_name) + _pack(_U8X4, *msg.app_version) + _pack(_U8X4, *msg.natnet_version)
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
    empty = {
        KeepAlive: MessageId.KEEPALIVE,
        RequestFrameOfData: MessageId.REQUEST_FRAMEOFDATA,
        Disconnect: MessageId.DISCONNECT,
        UnrecognizedRequest: MessageId.UNRECOGNIZED_REQUEST,
    }
    if type(msg) in empty:
        return empty[type(msg)], b""
    raise NatNetEncodeError(f"not a NatNet message: {msg!r}")


def _need_version(version: Version | None) -> Version:
    if version is None:
        raise ValueError("this message's layout depends on the NatNet version; pass version=")
    return _check_version(version)


def encode(msg: Message, version: Version | None = None) -> bytes:
    """Encode one message as a datagram (header + payload).

    Raises `NatNetEncodeError` if it cannot be represented (out-of-range
    integer, name too long, datagram above `MAX_DATAGRAM_BYTES`, a 4.1-only
    field for 3.1)."""
    mid, payload = _encode_payload(msg, version)
    if len(payload) > MAX_PAYLOAD_BYTES:
        raise NatNetEncodeError(f"payload of {len(payload)} bytes exceeds {MAX_PAYLOAD_BYTES}")
    return _HEADER.pack(int(mid), len(payload)) + payload
