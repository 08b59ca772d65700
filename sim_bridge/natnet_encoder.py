"""The simulator's own NatNet encoder: what a Motive server puts on the wire, as bytes.

Written for the simulator from OptiTrack's definitions (NatNetTypes.h, the
SDK's PacketClient.cpp and NatNetClient.py depacketization samples) and
DESIGN.md, not from the controller's codec (``gcs.io.natnet``): the simulator
is the second opinion, so a layout mistake in the controller's decoder shows
as a disagreement instead of being mirrored on both sides. It writes the
messages a server sends (frames, model definitions, server info, responses,
unrecognised-request replies, echo replies) and reads back the frames it wrote
(:func:`read_frame`, for the impairments that rewrite frames in flight).

Wire conventions: little-endian; a datagram is ``uint16 message id, uint16
payload bytes`` and the payload. Strings are NUL-terminated UTF-8, except the
fixed 256-byte name of an sSender block. Positions are metres in the mocap frame,
quaternions scalar-last ``(qx, qy, qz, qw)``.

A frame (NAT_FRAMEOFDATA), bitstreams 3.0 and later:

- int32 frame number;
- lists, each an int32 count, from 4.1 on followed by an int32 byte size of the
  items: marker sets (name, int32 count, xyz each), the legacy "other"
  markers (xyz), rigid bodies (int32 id, xyz, qx qy qz qw, float32 mean error,
  int16 params: bit 0 tracking valid; 38 bytes), skeletons, assets (4.1 on),
  labeled markers (int32 id: model id << 16 | marker id, xyz, float32 size,
  int16 params, float32 residual; 26 bytes), force plates, devices. The
  simulator has no skeletons, assets, force plates or devices: their lists go
  out empty;
- suffix: uint32 timecode, uint32 sub-frame, float64 timestamp [s], uint64
  camera mid-exposure, data-received and transmit stamps [high-resolution
  clock ticks], from 4.1 on uint32 precision-timestamp seconds and fraction,
  int16 frame params, int32 end-of-data tag 0.

A model definition (NAT_MODELDEF): int32 count, then per description an int32
type (0 marker set, 1 rigid body), from 4.1 on an int32 byte size, and the
description. A rigid body's: name, int32 id, int32 parent id, offset xyz, from
4.2 on its orientation (qx qy qz qw), int32 marker count, every marker's xyz,
every marker's int32 active label and, from 4.0 on, every marker's name. A
marker set's: name, int32 count, the marker names.

NAT_SERVERINFO is an sSender block (name in 256 bytes, uint8[4] application
version, uint8[4] NatNet version) and, from 3.0 on, the sSender_Server tail:
uint64 clock frequency [Hz], uint16 data port, uint8 multicast flag, uint8[4]
multicast group.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum
from typing import Callable, TypeVar

Version = tuple[int, int]
Version4 = tuple[int, int, int, int]
Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
T = TypeVar("T")

ENCODABLE_VERSIONS: tuple[Version, ...] = ((3, 0), (3, 1), (4, 0), (4, 1), (4, 2))
"""Bitstreams the simulator streams: Motive 2.x (3.0, 3.1) and Motive 3.x (4.0 to 4.2)."""

MAX_DATAGRAM_BYTES = 65507
"""Largest UDP/IPv4 payload."""
HEADER_BYTES = 4
NAME_FIELD_BYTES = 256
"""The fixed name field of an sSender block (MAX_NAMELENGTH)."""


class MessageId(IntEnum):
    """NatNet message ids (NAT_* in the SDK)."""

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


class NatNetEncodeError(ValueError):
    """Something the wire cannot carry (a value out of range, a field the version lacks, too big)."""


# ------------------------------------------------------------------ what a server sends


@dataclass(frozen=True)
class Sender:
    """An sSender block: the server application and the bitstream it speaks."""

    app_name: str
    app_version: Version4
    natnet_version: Version4


@dataclass(frozen=True)
class ConnectionInfo:
    """The sSender_Server tail of NAT_SERVERINFO (3.0 on): where the frames go."""

    clock_frequency_hz: int
    data_port: int
    multicast: bool
    multicast_group: tuple[int, int, int, int] = (239, 255, 42, 99)


@dataclass(frozen=True)
class ServerInfo:
    sender: Sender
    connection: ConnectionInfo | None = None


@dataclass(frozen=True)
class RigidBodyMarker:
    """One marker of a rigid-body description: offset from the body [m], active label, name (4.0 on)."""

    offset_m: Vec3
    active_label: int = 0
    name: str = ""


@dataclass(frozen=True)
class RigidBodyDescription:
    """Names a body id. ``orientation_xyzw`` is sent from 4.2 on (None: aligned, identity)."""

    name: str
    body_id: int
    parent_id: int = -1
    offset_m: Vec3 = (0.0, 0.0, 0.0)
    markers: tuple[RigidBodyMarker, ...] = ()
    orientation_xyzw: Quat | None = None


@dataclass(frozen=True)
class MarkerSetDescription:
    name: str
    marker_names: tuple[str, ...] = ()


Description = RigidBodyDescription | MarkerSetDescription


@dataclass(frozen=True)
class ModelDef:
    descriptions: tuple[Description, ...] = ()


@dataclass(frozen=True)
class RigidBody:
    """A body's pose in one frame (mocap frame). ``params`` bit 0: tracking valid."""

    body_id: int
    position_m: Vec3
    orientation_xyzw: Quat = (0.0, 0.0, 0.0, 1.0)
    mean_error_m: float = 0.0
    params: int = 1

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class LabeledMarker:
    """A marker of the labeled-marker list: id = model id << 16 | marker id (model 0: unlabeled);
    params bits: occluded 0x01, point-cloud solved 0x02, model filled 0x04, has model 0x08,
    unlabeled 0x10, active 0x20; residual [m] as on the wire."""

    marker_id: int
    position_m: Vec3
    size_m: float = 0.0
    params: int = 0
    residual: float = 0.0


@dataclass(frozen=True)
class MarkerSet:
    name: str
    positions_m: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class Frame:
    """One NAT_FRAMEOFDATA. ``*_ticks`` count the server's high-resolution clock; the precision
    timestamp (whole seconds, fraction in units of 2**-32 s) exists from 4.1 on."""

    frame_number: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    marker_sets: tuple[MarkerSet, ...] = ()
    legacy_markers_m: tuple[Vec3, ...] = ()
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp_s: float = 0.0
    mid_exposure_ticks: int = 0
    data_received_ticks: int = 0
    transmit_ticks: int = 0
    precision_timestamp_s: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0
    """int16 flags: bit 0 recording, bit 1 tracked models changed."""


# ------------------------------------------------------------------ layout per bitstream


@dataclass(frozen=True)
class _Layout:
    sized_lists: bool
    """4.1 on: every frame list and model descriptor carries its byte size."""
    assets: bool
    precision_timestamp: bool
    marker_names: bool
    """4.0 on: rigid-body descriptions name their markers."""
    description_orientation: bool
    """4.2 on: rigid-body descriptions carry an orientation."""


def _layout(version: object) -> _Layout:
    v = _version(version)
    if v not in ENCODABLE_VERSIONS:
        raise NatNetEncodeError(f"NatNet {v[0]}.{v[1]} is not one the simulator speaks; it speaks "
                                + ", ".join(f"{a}.{b}" for a, b in ENCODABLE_VERSIONS))
    at_41 = v >= (4, 1)
    return _Layout(sized_lists=at_41, assets=at_41, precision_timestamp=at_41, marker_names=v >= (4, 0),
                   description_orientation=v >= (4, 2))


def _version(version: object) -> Version:
    try:
        major, minor = version  # type: ignore[misc]
    except (TypeError, ValueError):
        raise NatNetEncodeError(f"a NatNet version is (major, minor), got {version!r}") from None
    if isinstance(major, bool) or isinstance(minor, bool) or not (isinstance(major, int) and isinstance(minor, int)):
        raise NatNetEncodeError(f"a NatNet version is two integers, got {version!r}")
    return int(major), int(minor)


# ------------------------------------------------------------------ writing


class _Writer:
    """Appends little-endian fields; out-of-range values raise NatNetEncodeError."""

    def __init__(self) -> None:
        self.parts: list[bytes] = []

    def put(self, fmt: str, *values: object) -> None:
        try:
            self.parts.append(struct.pack("<" + fmt, *values))
        except struct.error as exc:
            raise NatNetEncodeError(f"{values!r} does not fit {fmt!r}: {exc}") from None

    def text(self, s: str) -> None:
        raw = s.encode("utf-8")
        if b"\0" in raw:
            raise NatNetEncodeError(f"{s!r} holds a NUL")
        self.parts.append(raw + b"\0")

    def raw(self, data: bytes) -> None:
        self.parts.append(bytes(data))

    def value(self) -> bytes:
        return b"".join(self.parts)


def _list(w: _Writer, lay: _Layout, items: list[bytes]) -> None:
    """A frame list: count, the byte size from 4.1 on, the items."""
    body = b"".join(items)
    w.put("i", len(items))
    if lay.sized_lists:
        w.put("i", len(body))
    w.raw(body)


def _rigid_body(b: RigidBody) -> bytes:
    w = _Writer()
    w.put("i3f4ffh", b.body_id, *b.position_m, *b.orientation_xyzw, b.mean_error_m, b.params)
    return w.value()


def _labeled_marker(m: LabeledMarker) -> bytes:
    w = _Writer()
    w.put("i3ffhf", m.marker_id, *m.position_m, m.size_m, m.params, m.residual)
    return w.value()


def _marker_set(m: MarkerSet) -> bytes:
    w = _Writer()
    w.text(m.name)
    w.put("i", len(m.positions_m))
    for p in m.positions_m:
        w.put("3f", *p)
    return w.value()


def _datagram(mid: MessageId, payload: bytes) -> bytes:
    if HEADER_BYTES + len(payload) > MAX_DATAGRAM_BYTES:
        raise NatNetEncodeError(f"{mid.name}: {len(payload)} payload bytes do not fit a UDP datagram")
    return struct.pack("<HH", int(mid), len(payload)) + payload


def encode_frame(frame: Frame, version: Version) -> bytes:
    """NAT_FRAMEOFDATA of bitstream ``version`` (one of ENCODABLE_VERSIONS)."""
    lay = _layout(version)
    if not lay.precision_timestamp and (frame.precision_timestamp_s or frame.precision_timestamp_frac):
        raise NatNetEncodeError("a precision timestamp exists only from NatNet 4.1")
    w = _Writer()
    w.put("i", frame.frame_number)
    _list(w, lay, [_marker_set(m) for m in frame.marker_sets])
    _list(w, lay, [struct.pack("<3f", *p) for p in frame.legacy_markers_m])
    _list(w, lay, [_rigid_body(b) for b in frame.rigid_bodies])
    _list(w, lay, [])  # skeletons
    if lay.assets:
        _list(w, lay, [])
    _list(w, lay, [_labeled_marker(m) for m in frame.labeled_markers])
    _list(w, lay, [])  # force plates
    _list(w, lay, [])  # devices
    w.put("IId3Q", frame.timecode, frame.timecode_subframe, frame.timestamp_s, frame.mid_exposure_ticks,
          frame.data_received_ticks, frame.transmit_ticks)
    if lay.precision_timestamp:
        w.put("II", frame.precision_timestamp_s, frame.precision_timestamp_frac)
    w.put("hi", frame.params, 0)
    return _datagram(MessageId.FRAMEOFDATA, w.value())


def _rigid_body_description(d: RigidBodyDescription, lay: _Layout) -> bytes:
    w = _Writer()
    w.text(d.name)
    w.put("ii3f", d.body_id, d.parent_id, *d.offset_m)
    if lay.description_orientation:
        w.put("4f", *(d.orientation_xyzw or (0.0, 0.0, 0.0, 1.0)))
    elif d.orientation_xyzw is not None:
        raise NatNetEncodeError("a rigid-body description carries an orientation only from NatNet 4.2")
    w.put("i", len(d.markers))
    for m in d.markers:
        w.put("3f", *m.offset_m)
    for m in d.markers:
        w.put("i", m.active_label)
    if lay.marker_names:
        for m in d.markers:
            w.text(m.name)
    elif any(m.name for m in d.markers):
        raise NatNetEncodeError("rigid-body markers are named only from NatNet 4.0")
    return w.value()


def encode_model(model: ModelDef, version: Version) -> bytes:
    """NAT_MODELDEF of bitstream ``version``: rigid-body and marker-set descriptions."""
    lay = _layout(version)
    w = _Writer()
    w.put("i", len(model.descriptions))
    for d in model.descriptions:
        if isinstance(d, RigidBodyDescription):
            kind, body = 1, _rigid_body_description(d, lay)
        elif isinstance(d, MarkerSetDescription):
            sub = _Writer()
            sub.text(d.name)
            sub.put("i", len(d.marker_names))
            for name in d.marker_names:
                sub.text(name)
            kind, body = 0, sub.value()
        else:
            raise NatNetEncodeError(f"not a description the simulator sends: {d!r}")
        w.put("i", kind)
        if lay.sized_lists:
            w.put("i", len(body))
        w.raw(body)
    return _datagram(MessageId.MODELDEF, w.value())


def _sender(s: Sender) -> bytes:
    name = s.app_name.encode("utf-8")
    if len(name) >= NAME_FIELD_BYTES or b"\0" in name:
        raise NatNetEncodeError(f"application name {s.app_name!r} does not fit {NAME_FIELD_BYTES - 1} bytes")
    w = _Writer()
    w.raw(name.ljust(NAME_FIELD_BYTES, b"\0"))
    w.put("4B4B", *s.app_version, *s.natnet_version)
    return w.value()


def encode_server_info(info: ServerInfo) -> bytes:
    """NAT_SERVERINFO: the answer to NAT_CONNECT (and to a discovery broadcast)."""
    payload = _sender(info.sender)
    c = info.connection
    if c is not None:
        w = _Writer()
        w.put("QH?4B", c.clock_frequency_hz, c.data_port, c.multicast, *c.multicast_group)
        payload += w.value()
    return _datagram(MessageId.SERVERINFO, payload)


def encode_response(payload: bytes) -> bytes:
    """NAT_RESPONSE: a request's answer (an int32, a float32 or a NUL-ended string)."""
    return _datagram(MessageId.RESPONSE, bytes(payload))


def encode_unrecognized_request(sender: Sender | None) -> bytes:
    """NAT_UNRECOGNIZED_REQUEST; Motive puts its sSender block in it."""
    return _datagram(MessageId.UNRECOGNIZED_REQUEST, b"" if sender is None else _sender(sender))


def encode_echo_response(request_ticks: int, server_ticks: int) -> bytes:
    """NAT_ECHORESPONSE: the client's probe stamp back, with the server's clock [ticks]."""
    w = _Writer()
    w.put("QQ", request_ticks, server_ticks)
    return _datagram(MessageId.ECHORESPONSE, w.value())


# ------------------------------------------------------------------ reading back


def message_id(datagram: bytes) -> int | None:
    """The message id of a datagram (None if shorter than it)."""
    return int.from_bytes(datagram[:2], "little") if len(datagram) >= 2 else None


class _Reader:
    def __init__(self, data: bytes, end: int) -> None:
        self.data, self.pos, self.end = data, HEADER_BYTES, end

    def take(self, fmt: str) -> tuple:
        st = struct.Struct("<" + fmt)
        if self.pos + st.size > self.end:
            raise ValueError("short")
        out = st.unpack_from(self.data, self.pos)
        self.pos += st.size
        return out

    def text(self) -> str:
        nul = self.data.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise ValueError("no NUL")
        out = self.data[self.pos:nul].decode("utf-8")
        self.pos = nul + 1
        return out

    def items(self, lay: _Layout, read_one: Callable[[], T]) -> list[T]:
        """A list: int32 count, from 4.1 an int32 byte size the items must fill exactly, the items."""
        (n,) = self.take("i")
        size = self.take("i")[0] if lay.sized_lists else None
        if n < 0 or n > self.end - self.pos or (size is not None and not 0 <= size <= self.end - self.pos):
            raise ValueError("count")
        start = self.pos
        out = [read_one() for _ in range(n)]
        if size is not None and self.pos - start != size:
            raise ValueError("size")
        return out


def read_frame(datagram: bytes, version: Version) -> Frame | None:
    """A frame this encoder wrote in bitstream ``version``, read back; None for anything else
    (another message, a cut or garbled frame, lists the simulator never fills). The frame is the
    payload the header gives: it must hold the frame exactly; what the datagram has past it is not
    the frame's."""
    try:
        lay = _layout(version)
    except NatNetEncodeError:
        return None
    data = bytes(datagram)
    if len(data) < HEADER_BYTES or message_id(data) != MessageId.FRAMEOFDATA:
        return None
    end = HEADER_BYTES + int.from_bytes(data[2:4], "little")  # bytes past the header's size are not the frame's
    if end > len(data):
        return None
    r = _Reader(data, end)

    def marker_set() -> MarkerSet:
        name = r.text()
        (n,) = r.take("i")
        if not 0 <= n <= r.end - r.pos:
            raise ValueError("count")
        return MarkerSet(name, tuple(r.take("3f") for _ in range(n)))

    def rigid_body() -> RigidBody:
        bid, x, y, z, qx, qy, qz, qw, err, params = r.take("i3f4ffh")
        return RigidBody(bid, (x, y, z), (qx, qy, qz, qw), err, params)

    def labeled_marker() -> LabeledMarker:
        mid, x, y, z, size_m, params, residual = r.take("i3ffhf")
        return LabeledMarker(mid, (x, y, z), size_m, params, residual)

    def none_of_ours() -> None:
        raise ValueError("a list the simulator never fills")

    try:
        (number,) = r.take("i")
        marker_sets = r.items(lay, marker_set)
        legacy = r.items(lay, lambda: r.take("3f"))
        bodies = r.items(lay, rigid_body)
        r.items(lay, none_of_ours)  # skeletons
        if lay.assets:
            r.items(lay, none_of_ours)
        markers = r.items(lay, labeled_marker)
        r.items(lay, none_of_ours)  # force plates
        r.items(lay, none_of_ours)  # devices
        timecode, sub, stamp, mid_ticks, rx_ticks, tx_ticks = r.take("IId3Q")
        prec = r.take("II") if lay.precision_timestamp else (0, 0)
        params, _end_tag = r.take("hi")
    except (ValueError, UnicodeDecodeError):
        return None
    if r.pos != r.end:
        return None
    return Frame(number, tuple(bodies), tuple(markers), tuple(marker_sets), tuple(legacy), timecode, sub, stamp,
                 mid_ticks, rx_ticks, tx_ticks, prec[0], prec[1], params)


__all__ = ["ENCODABLE_VERSIONS", "ConnectionInfo", "Frame", "LabeledMarker", "MarkerSet", "MarkerSetDescription",
           "MessageId", "ModelDef", "NatNetEncodeError", "RigidBody", "RigidBodyDescription", "RigidBodyMarker",
           "Sender", "ServerInfo", "encode_echo_response", "encode_frame", "encode_model", "encode_response",
           "encode_server_info", "encode_unrecognized_request", "message_id", "read_frame"]
