"""Datagram transports: real UDP sockets, or an in-memory network for lockstep runs.

Everything that speaks over UDP (NatNet client and server, the simulator's
MAVLink endpoint, the GCS MAVLink link in lockstep mode) takes a
:class:`DatagramTransport`, so the same protocol code runs over loopback
sockets in real time or over :class:`MemoryNetwork` on a virtual clock.

Two additions serve the mocap path: multicast (:class:`MulticastReceiver`
joins a group on one interface; :meth:`UdpTransport.enable_multicast_send`
picks the interface, TTL and loopback of a sender) and kernel receive
timestamps (:meth:`UdpTransport.recvfrom_timestamped`: ``SO_TIMESTAMPNS``
through ``recvmsg`` where the platform has it), so latency can be measured
from a datagram's arrival rather than from when the program got to it.
"""

from __future__ import annotations

import collections
import errno
import logging
import platform
import socket
import struct
import sys
from typing import Deque, Protocol

Address = tuple[str, int]

#: Largest UDP payload over IPv4.
MAX_DATAGRAM = 65507

_log = logging.getLogger(__name__)


def _so_timestamp_ns() -> int | None:
    """SO_TIMESTAMPNS (== SCM_TIMESTAMPNS) on Linux; Python does not export it."""
    value = getattr(socket, "SO_TIMESTAMPNS", None)
    if value is not None:
        return int(value)
    if not sys.platform.startswith("linux"):
        return None
    machine = platform.machine().lower()
    if machine.startswith("sparc"):
        return 0x21
    if machine.startswith("parisc"):
        return 0x4013
    return 35  # asm-generic/socket.h (x86, arm, riscv, powerpc, mips, s390, ...)


SO_TIMESTAMPNS = _so_timestamp_ns()
_TIMESPEC = struct.Struct("@qq")


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port on ``host`` that was free a moment ago (the OS picks it; for tests and SITL wiring)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((host, 0))
        return s.getsockname()[1]
    finally:
        s.close()


def is_multicast(host: str) -> bool:
    """True for an IPv4 address in 224.0.0.0/4."""
    try:
        return 224 <= socket.inet_aton(host)[0] <= 239
    except OSError:
        return False


class DatagramTransport(Protocol):
    """Non-blocking datagram endpoint."""

    @property
    def address(self) -> Address: ...

    def sendto(self, data: bytes, addr: Address) -> None: ...

    def recvfrom(self) -> tuple[bytes, Address] | None:
        """The next datagram, or None when nothing is waiting."""

    def close(self) -> None: ...


class TimestampedTransport(DatagramTransport, Protocol):
    """A transport that can say when each datagram arrived."""

    def recvfrom_timestamped(self) -> tuple[bytes, Address, int | None] | None:
        """The next datagram, its sender and its arrival time [ns, CLOCK_REALTIME]
        as the kernel stamped it (None where the transport has no such stamp);
        None when nothing is waiting."""


class UdpTransport:
    """A non-blocking UDP socket bound to ``bind`` (port 0 = any free port)."""

    def __init__(self, bind: Address = ("127.0.0.1", 0), rcvbuf: int = 1 << 20) -> None:
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._setup(bind, rcvbuf)
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self.send_errors = 0
        self._timestamps: bool | None = None  # None: not asked for yet

    def _setup(self, bind: Address, rcvbuf: int) -> None:
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass  # the kernel caps it; the default buffer still works
        self._sock.bind(bind)

    @property
    def address(self) -> Address:
        host, port = self._sock.getsockname()[:2]
        return host, port

    def fileno(self) -> int:
        return self._sock.fileno()

    @property
    def kernel_timestamps(self) -> bool | None:
        """Whether arrivals carry kernel timestamps (None until `recvfrom_timestamped` was first called)."""
        return self._timestamps

    def enable_multicast_send(self, interface: str, ttl: int = 1, loop: bool = True) -> None:
        """Send multicast out of `interface` (its IPv4 address) with this TTL;
        `loop` delivers copies to members on this host (needed on loopback)."""
        if not 0 <= ttl <= 255:
            raise ValueError(f"multicast TTL must be in 0..255, got {ttl}")
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(interface))
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, ttl)
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, 1 if loop else 0)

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

    def _enable_timestamps(self) -> None:
        ok = SO_TIMESTAMPNS is not None and hasattr(self._sock, "recvmsg")
        if ok:
            try:
                self._sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
            except OSError as exc:
                _log.warning("kernel receive timestamps unavailable (SO_TIMESTAMPNS: %s); "
                             "arrival times are taken when the datagram is read", exc)
                ok = False
        else:
            _log.info("this platform gives no kernel receive timestamps; arrival times are taken when read")
        self._timestamps = ok

    def recvfrom_timestamped(self) -> tuple[bytes, Address, int | None] | None:
        """Like `recvfrom`, plus the kernel's arrival stamp [ns, CLOCK_REALTIME].

        The first call turns the stamps on (``SO_TIMESTAMPNS``); datagrams
        already queued then, and every datagram on a platform without stamps,
        come with None."""
        if self._timestamps is None:
            self._enable_timestamps()
        if not self._timestamps:
            got = self.recvfrom()
            return None if got is None else (got[0], got[1], None)
        while True:
            try:
                data, ancillary, _flags, addr = self._sock.recvmsg(MAX_DATAGRAM + 1, 64)
            except BlockingIOError:
                return None
            except OSError as exc:
                if exc.errno in (errno.ECONNREFUSED, errno.ECONNRESET):
                    continue
                return None
            stamp = None
            for level, kind, payload in ancillary:
                if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(payload) >= _TIMESPEC.size:
                    sec, nsec = _TIMESPEC.unpack_from(payload)
                    stamp = sec * 1_000_000_000 + nsec
            return data, (addr[0], addr[1]), stamp

    def close(self) -> None:
        self._sock.close()


class MulticastReceiver(UdpTransport):
    """A UDP socket that receives a multicast group's datagrams on one interface.

    Several receivers on one host may share the group and port (SO_REUSEADDR),
    as several NatNet clients do. On POSIX the socket binds the group address,
    so unicast traffic to the same port is not mixed in."""

    def __init__(self, group: str, port: int, interface: str, rcvbuf: int = 1 << 20) -> None:
        if not is_multicast(group):
            raise ValueError(f"{group!r} is not an IPv4 multicast address (224.0.0.0/4)")
        self.group = group
        self.interface = interface
        super().__init__((group, port), rcvbuf)

    def _setup(self, bind: Address, rcvbuf: int) -> None:
        group, port = bind
        self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, rcvbuf)
        except OSError:
            pass
        self._sock.bind(("" if sys.platform.startswith("win") else group, port))
        mreq = socket.inet_aton(group) + socket.inet_aton(self.interface)
        self._sock.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP, mreq)

    @property
    def address(self) -> Address:
        return self.group, self._sock.getsockname()[1]


class MemoryNetwork:
    """An in-process 'network': endpoints addressed like UDP, instant delivery, no
    loss; datagrams sent to a multicast group reach every endpoint that joined it."""

    def __init__(self) -> None:
        self._queues: dict[Address, Deque[tuple[bytes, Address]]] = {}
        self._groups: dict[Address, list[Deque[tuple[bytes, Address]]]] = {}
        self._next_port = 40000

    def endpoint(self, address: Address | None = None) -> "MemoryTransport":
        if address is None or address[1] == 0:
            host = address[0] if address else "127.0.0.1"
            while (host, self._next_port) in self._queues:
                self._next_port += 1
            address = (host, self._next_port)
        if address in self._queues:
            raise OSError(errno.EADDRINUSE, f"address {address} in use")
        q: Deque[tuple[bytes, Address]] = collections.deque()
        self._queues[address] = q
        return MemoryTransport(self, address, q)

    def join(self, group: str, port: int) -> "MemoryTransport":
        """An endpoint that receives what is sent to (group, port)."""
        if not is_multicast(group):
            raise ValueError(f"{group!r} is not an IPv4 multicast address")
        q: Deque[tuple[bytes, Address]] = collections.deque()
        self._groups.setdefault((group, int(port)), []).append(q)
        return MemoryTransport(self, (group, int(port)), q, member=True)

    def _deliver(self, data: bytes, src: Address, dst: Address) -> None:
        for q in self._groups.get(dst, ()):
            q.append((bytes(data), src))
        q = self._queues.get(dst)
        if q is not None:  # like UDP: sending to nobody is silent
            q.append((bytes(data), src))

    def _close(self, address: Address, q: Deque, member: bool) -> None:
        if member:
            members = self._groups.get(address, [])
            if any(m is q for m in members):
                members[:] = [m for m in members if m is not q]
        elif self._queues.get(address) is q:
            del self._queues[address]


class MemoryTransport:
    """One endpoint of a :class:`MemoryNetwork` (arrivals carry no kernel stamp)."""

    def __init__(self, net: MemoryNetwork, address: Address, queue: Deque[tuple[bytes, Address]],
                 member: bool = False) -> None:
        self._net = net
        self._address = address
        self._queue = queue
        self._member = member
        self._closed = False

    @property
    def address(self) -> Address:
        return self._address

    def sendto(self, data: bytes, addr: Address) -> None:
        if len(data) > MAX_DATAGRAM:
            raise OSError(errno.EMSGSIZE, "datagram too large")
        self._net._deliver(data, self._address, (addr[0], int(addr[1])))

    def recvfrom(self) -> tuple[bytes, Address] | None:
        if self._closed or not self._queue:
            return None
        return self._queue.popleft()

    def recvfrom_timestamped(self) -> tuple[bytes, Address, int | None] | None:
        got = self.recvfrom()
        return None if got is None else (got[0], got[1], None)

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self._net._close(self._address, self._queue, self._member)
