"""Datagram transports: real UDP sockets, or an in-memory network for lockstep runs.

Everything that speaks over UDP (NatNet client and server, the simulator's
MAVLink endpoint, the GCS MAVLink link in lockstep mode) takes a
:class:`DatagramTransport`, so the same protocol code runs over loopback
sockets in real time or over :class:`MemoryNetwork` on a virtual clock.
"""

from __future__ import annotations

import collections
import errno
import socket
from typing import Deque, Protocol

Address = tuple[str, int]

#: Largest UDP payload over IPv4.
MAX_DATAGRAM = 65507


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago (the OS picks it; for tests and SITL wiring)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
        return s.getsockname()[1]
    finally:
        s.close()


class DatagramTransport(Protocol):
    """Non-blocking datagram endpoint."""

    @property
    def address(self) -> Address: ...

    def sendto(self, data: bytes, addr: Address) -> None: ...

    def recvfrom(self) -> tuple[bytes, Address] | None:
        """The next datagram, or None when nothing is waiting."""

    def close(self) -> None: ...


class UdpTransport:
    """A non-blocking UDP socket bound to ``bind`` (port 0 = any free port)."""

    def __init__(self, bind: Address = ("127.0.0.1", 0), rcvbuf: int = 1 << 20) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self._sock.bind(bind)
        self._sock.setblocking(False)
        self.send_errors = 0

    @property
    def address(self) -> Address:
        host, port = self._sock.getsockname()[:2]
        return host, port

    def fileno(self) -> int:
        return self._sock.fileno()

    def sendto(self, data: bytes, addr: Address) -> None:
        try:
            self._sock.sendto(data, addr)
        except OSError:
            # An unreachable peer (ICMP refused) or a full buffer must not stop the loop.
            self.send_errors += 1

    def recvfrom(self) -> tuple[bytes, Address] | None:
        while True:
            try:
                data, addr = self._sock.recvfrom(MAX_DATAGRAM + 1)
            except BlockingIOError:
                return None
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue  # a previous send bounced; not a datagram for us
                return None
            return data, (addr[0], addr[1])

    def close(self) -> None:
        self._sock.close()


class MemoryNetwork:
    """An in-process 'network': endpoints addressed like UDP, instant delivery, no loss."""

    def __init__(self) -> None:
        self._queues: dict[Address, Deque[tuple[bytes, Address]]] = {}
        self._next_port = 40000

    def endpoint(self, address: Address | None = None) -> "MemoryTransport":
        if address is None or address[1] == 0:
            host = address[0] if address else "127.0.0.1"
            while (host, self._next_port) in self._queues:
                self._next_port += 1
            address = (host, self._next_port)
        if address in self._queues:
            raise OSError(errno.EADDRINUSE, f"address {address} in use")
        self._queues[address] = collections.deque()
        return MemoryTransport(self, address)

    def _deliver(self, data: bytes, src: Address, dst: Address) -> None:
        q = self._queues.get(dst)
        if q is not None:  # like UDP: sending to nobody is silent
            q.append((bytes(data), src))

    def _close(self, address: Address) -> None:
        self._queues.pop(address, None)


class MemoryTransport:
    """One endpoint of a :class:`MemoryNetwork`."""

    def __init__(self, net: MemoryNetwork, address: Address) -> None:
        self._net = net
        self._address = address
        self._closed = False

    @property
    def address(self) -> Address:
        return self._address

    def sendto(self, data: bytes, addr: Address) -> None:
        if len(data) > MAX_DATAGRAM:
            raise OSError(errno.EMSGSIZE, "datagram too large")
        self._net._deliver(data, self._address, (addr[0], int(addr[1])))

    def recvfrom(self) -> tuple[bytes, Address] | None:
        q = self._net._queues.get(self._address)
        if not q:
            return None
        return q.popleft()

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._net._close(self._address)
