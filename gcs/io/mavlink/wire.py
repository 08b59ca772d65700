"""The byte pipes under the MAVLink link, and the parser that frames what they carry.

A :class:`Wire` moves bytes and knows nothing of MAVLink: :class:`TransportWire` over a
:class:`gcs.io.transport.DatagramTransport` (the vehicle's address given, or learnt from its first
packet, as PX4 SITL sends from an ephemeral port), :class:`MavutilWire` over any pymavlink connection
string (mavutil as the pipe only; its own codec stays idle). :class:`PacketParser` is pymavlink's
MAVLink 2 decoder in robust mode: bad bytes come out as BAD_DATA messages, never as exceptions.
"""

from __future__ import annotations

from typing import Any, Protocol

from pymavlink.dialects.v20 import common as mav2

from gcs.io.signing import LinkSigning
from gcs.io.transport import Address, DatagramTransport

READ_CHUNK_BYTES = 4096
"""Bytes asked of a stream connection per read."""


class Wire(Protocol):
    """A byte pipe to the vehicle."""

    datagram: bool
    """True: each read() is one datagram (a partial packet at its end is dropped)."""
    errors: int
    """Read errors of the underlying connection so far."""

    @property
    def remote(self) -> Address | None:
        """The vehicle's datagram address; None while unknown or for a connection without one."""
        ...

    def write(self, buf: bytes) -> bool: ...

    def read(self) -> tuple[bytes, Address | None] | None: ...

    def heard_vehicle_at(self, addr: Address) -> None:
        """A packet of the vehicle came from addr (a wire that learns its address keeps it)."""
        ...

    def close(self) -> None: ...


class TransportWire:
    """A DatagramTransport and the vehicle's address (learnt from the vehicle when None)."""

    datagram = True
    errors = 0
    """The transport drops its own read errors (a bounced send is no datagram)."""

    def __init__(self, transport: DatagramTransport, remote: Address | None, owns: bool) -> None:
        self.transport = transport
        self._remote = remote
        self.learn = remote is None
        self._owns = owns

    @property
    def remote(self) -> Address | None:
        return self._remote

    def write(self, buf: bytes) -> bool:
        if self._remote is None:
            return False
        try:
            self.transport.sendto(buf, self._remote)
        except OSError:
            return False
        return True

    def read(self) -> tuple[bytes, Address | None] | None:
        return self.transport.recvfrom()

    def heard_vehicle_at(self, addr: Address) -> None:
        if self.learn:
            self._remote = (addr[0], int(addr[1]))

    def close(self) -> None:
        if self._owns:
            self.transport.close()


class MavutilWire:
    """A pymavlink mavutil connection used as a byte pipe (its own codec stays idle)."""

    remote = None
    """mavutil keeps the peer address itself."""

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
            data = self.conn.recv(READ_CHUNK_BYTES)
        except OSError:
            self.errors += 1
            return None
        if not data:
            return None
        return (data if isinstance(data, (bytes, bytearray)) else str(data).encode("latin-1")), None

    def heard_vehicle_at(self, addr: Address) -> None:
        """mavutil learns (or was given) the address itself."""

    def close(self) -> None:
        self.conn.close()


class PacketParser:
    """pymavlink's MAVLink 2 decoder with datagram framing and robust parsing (bad data -> BAD_DATA).

    With signing, the verification state lives in the :class:`LinkSigning`, so a reset of the decoder
    keeps replay protection."""

    def __init__(self, datagram: bool, signing: LinkSigning | None = None) -> None:
        self.datagram = datagram
        self.truncated = 0
        """Datagrams that ended inside a packet."""
        self._signing = signing
        self._mav = self._new()

    def _new(self) -> Any:
        m = mav2.MAVLink(None, 0, 0)
        m.robust_parsing = True
        if self._signing is not None:
            self._signing.attach(m)
        return m

    def feed(self, data: bytes) -> list[Any]:
        """The messages (BAD_DATA included) in data."""
        msgs = self._mav.parse_buffer(data) or []
        if self.datagram and self._mav.buf_len() > 0:
            # A packet never spans datagrams: what is left would corrupt the next one.
            self.truncated += 1
            self._mav = self._new()
        return msgs


__all__ = ["READ_CHUNK_BYTES", "Wire", "TransportWire", "MavutilWire", "PacketParser"]
