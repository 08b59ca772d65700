"""What NatNet clients send a server, parsed for the simulator's Motive (written from the SDK).

A request is a datagram ``uint16 message id, uint16 payload bytes, payload``.
OptiTrack's own clients are loose about the payload, and a server must take
what they send (DESIGN.md): PacketClient.cpp sends NAT_CONNECT empty, the PyPI
``natnet`` client a NUL-ended name ("Ping"), NatNetLib an sSender block, the
SDK's NatNetClient.py an sSender block followed by connection options (uint8
subscribed-data-only, uint8[4] the bitstream it asks for) and padding; the SDK
ends empty requests and keep-alives with a NUL the header does not count. Bytes
a request does not need are skipped and counted (:attr:`Parsed.skipped_bytes`),
never refused. What cannot be read raises :class:`NatNetRequestError`: shorter
than a header, a header promising more than the datagram holds, an unknown id,
an echo request or discovery too short for its fields.

Messages a server sends are returned as :class:`NotARequest`: a server has no
use for them. Those of a fixed layout are still held to it (server info is an
sSender block, with or without the 15-byte connection tail; an echo reply two
uint64), frames and model definitions are not read at all.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

from sim_bridge.natnet_encoder import HEADER_BYTES, MAX_DATAGRAM_BYTES, NAME_FIELD_BYTES, MessageId, Version4

SENDER_BYTES = NAME_FIELD_BYTES + 8
"""An sSender block: the 256-byte name, uint8[4] application version, uint8[4] NatNet version."""
CONNECT_OPTIONS_BYTES = 5
"""sConnectionOptions as NatNetClient.py sends them: the subscribed-only flag and uint8[4] version."""


class NatNetRequestError(ValueError):
    """A datagram that is no readable NatNet message."""


@dataclass(frozen=True)
class Connect:
    """NAT_CONNECT. ``client_name`` is whatever name the client gave ('' when none)."""

    client_name: str = ""
    app_version: Version4 = (0, 0, 0, 0)
    natnet_version: Version4 = (0, 0, 0, 0)
    subscribed_only: bool = False
    requested_version: Version4 = (0, 0, 0, 0)
    """The bitstream the client asks for (0.0.0.0: the server's current one)."""


@dataclass(frozen=True)
class KeepAlive:
    pass


@dataclass(frozen=True)
class Disconnect:
    pass


@dataclass(frozen=True)
class RequestModelDef:
    """NAT_REQUEST_MODELDEF; some clients add an int32 filter of description types."""

    types: int | None = None


@dataclass(frozen=True)
class RequestFrameOfData:
    pass


@dataclass(frozen=True)
class Request:
    """NAT_REQUEST: a text command such as "FrameRate" (bytes that are not UTF-8 read as U+FFFD)."""

    command: str


@dataclass(frozen=True)
class EchoRequest:
    """NAT_ECHOREQUEST: NatNetLib's clock probe, echoed with the server's clock."""

    request_ticks: int


@dataclass(frozen=True)
class Discovery:
    """NAT_DISCOVERY: a client's broadcast looking for servers (carries its sSender block)."""

    client_name: str


@dataclass(frozen=True)
class NotARequest:
    """A message a server sends (its id), arrived at the server."""

    message_id: int


ClientMessage = Connect | KeepAlive | Disconnect | RequestModelDef | RequestFrameOfData | Request | EchoRequest \
    | Discovery | NotARequest


@dataclass(frozen=True)
class Parsed:
    message: ClientMessage
    skipped_bytes: int = 0
    """Bytes not read: after the header's payload, and inside it past what the message needs."""


CONNECTION_INFO_BYTES = 15
"""sSender_Server's tail: uint64 clock frequency, uint16 data port, uint8 multicast, uint8[4] group."""

_EMPTY = {MessageId.KEEPALIVE: KeepAlive, MessageId.DISCONNECT: Disconnect,
          MessageId.REQUEST_FRAMEOFDATA: RequestFrameOfData}
_SERVER_MESSAGES = {MessageId.SERVERINFO, MessageId.RESPONSE, MessageId.MODELDEF, MessageId.FRAMEOFDATA,
                    MessageId.MESSAGESTRING, MessageId.ECHORESPONSE, MessageId.UNRECOGNIZED_REQUEST}


def _name(raw: bytes) -> str:
    """A name up to its NUL (or the end), UTF-8 with U+FFFD for what is not."""
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def _versions(payload: bytes, at: int) -> tuple[Version4, Version4]:
    return (tuple(payload[at:at + 4]), tuple(payload[at + 4:at + 8]))  # type: ignore[return-value]


def _unneeded_bytes(kind: MessageId, payload: bytes) -> int:
    """Bytes of a server's message past its layout; NatNetRequestError where the layout is not met."""
    size = len(payload)
    if kind is MessageId.SERVERINFO:
        full = SENDER_BYTES + CONNECTION_INFO_BYTES
        if size < SENDER_BYTES or SENDER_BYTES < size < full:
            raise NatNetRequestError(f"server info of {size} bytes: an sSender block is {SENDER_BYTES}, "
                                     f"with connection info {full}")
        return size - full if size > SENDER_BYTES else 0
    if kind is MessageId.ECHORESPONSE:
        if size < 16:
            raise NatNetRequestError(f"an echo reply carries two uint64, got {size} bytes")
        return size - 16
    if kind is MessageId.UNRECOGNIZED_REQUEST:  # an sSender block, or nothing readable
        return size - SENDER_BYTES if size >= SENDER_BYTES else size
    if kind is MessageId.MESSAGESTRING:
        nul = payload.find(b"\0")
        return 0 if nul < 0 else size - nul - 1
    return 0  # a response is opaque; frames and model definitions are not read


def parse_request(datagram: bytes) -> Parsed:
    """One client datagram; NatNetRequestError when it cannot be read (see the module docstring)."""
    data = bytes(datagram)
    if len(data) > MAX_DATAGRAM_BYTES:
        raise NatNetRequestError(f"{len(data)} bytes: larger than a UDP datagram")
    if len(data) < HEADER_BYTES:
        raise NatNetRequestError(f"{len(data)} bytes: shorter than the 4-byte header")
    mid, size = struct.unpack_from("<HH", data)
    if HEADER_BYTES + size > len(data):
        raise NatNetRequestError(f"the header promises {size} payload bytes, {len(data) - HEADER_BYTES} came")
    try:
        kind = MessageId(mid)
    except ValueError:
        raise NatNetRequestError(f"unknown message id {mid}") from None
    payload = data[HEADER_BYTES:HEADER_BYTES + size]
    tail = len(data) - HEADER_BYTES - size
    if kind in _SERVER_MESSAGES:
        return Parsed(NotARequest(mid), tail + _unneeded_bytes(kind, payload))
    if kind in _EMPTY:
        return Parsed(_EMPTY[kind](), tail + size)
    if kind is MessageId.CONNECT:
        if size < SENDER_BYTES:  # empty, or a bare name
            return Parsed(Connect(_name(payload)), tail)
        app, natnet = _versions(payload, NAME_FIELD_BYTES)
        name = _name(payload[:NAME_FIELD_BYTES])
        rest = size - SENDER_BYTES
        if rest < CONNECT_OPTIONS_BYTES:  # the sSender block alone (NatNetLib)
            return Parsed(Connect(name, app, natnet), tail + rest)
        options = payload[SENDER_BYTES:SENDER_BYTES + CONNECT_OPTIONS_BYTES]
        return Parsed(Connect(name, app, natnet, bool(options[0]), tuple(options[1:5])),  # type: ignore[arg-type]
                      tail + rest - CONNECT_OPTIONS_BYTES)
    if kind is MessageId.REQUEST_MODELDEF:
        if size == 4:
            return Parsed(RequestModelDef(struct.unpack("<i", payload)[0]), tail)
        return Parsed(RequestModelDef(), tail + size)
    if kind is MessageId.REQUEST:
        nul = payload.find(b"\0")
        if nul < 0:  # no NUL: the whole payload is the command
            return Parsed(Request(payload.decode("utf-8", "replace")), tail)
        return Parsed(Request(payload[:nul].decode("utf-8", "replace")), tail + size - nul - 1)
    if kind is MessageId.ECHOREQUEST:
        if size < 8:
            raise NatNetRequestError(f"an echo request carries a uint64, got {size} bytes")
        return Parsed(EchoRequest(struct.unpack_from("<Q", payload)[0]), tail + size - 8)
    assert kind is MessageId.DISCOVERY
    if size < SENDER_BYTES:
        raise NatNetRequestError(f"a discovery carries an sSender block ({SENDER_BYTES} bytes), got {size}")
    return Parsed(Discovery(_name(payload[:NAME_FIELD_BYTES])), tail + size - SENDER_BYTES)


__all__ = ["ClientMessage", "Connect", "Disconnect", "Discovery", "EchoRequest", "KeepAlive", "NatNetRequestError",
           "NotARequest", "Parsed", "Request", "RequestFrameOfData", "RequestModelDef", "parse_request"]
