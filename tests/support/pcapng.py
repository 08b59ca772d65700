"""A small pcapng reader for the NatNet capture tests: UDP/IPv4 datagrams out of a capture file.

pcapng (https://www.ietf.org/archive/id/draft-tuexen-opsawg-pcapng-05.html) is a
sequence of blocks ``type u32, total length u32, body, total length u32``.
Only what a Wireshark capture of NatNet traffic needs is read: the section
header (byte order), interface descriptions (link type, timestamp resolution)
and enhanced/simple packet blocks carrying Ethernet (optionally VLAN-tagged),
raw IPv4 or Linux-cooked frames. IPv4 fragments are reassembled, so a NatNet
datagram larger than the MTU comes out whole. Anything else is skipped.
"""

from __future__ import annotations

import socket
import struct
from dataclasses import dataclass
from pathlib import Path

SHB = 0x0A0D0D0A
IDB = 0x00000001
SPB = 0x00000003
EPB = 0x00000006
BYTE_ORDER_MAGIC = 0x1A2B3C4D

LINKTYPE_ETHERNET = 1
LINKTYPE_RAW = 101
LINKTYPE_LINUX_SLL = 113
LINKTYPE_IPV4 = 228


@dataclass(frozen=True)
class UdpDatagram:
    """One UDP payload with its capture time [s] and endpoints."""

    index: int
    """Position among the UDP datagrams of the file (0-based)."""
    time_s: float
    src: str
    sport: int
    dst: str
    dport: int
    payload: bytes


class PcapngError(ValueError):
    """The file is not a pcapng capture this reader understands."""


@dataclass
class _Interface:
    link_type: int
    ts_resolution_s: float = 1e-6


def _ts_resolution(options: bytes, endian: str) -> float:
    pos = 0
    while pos + 4 <= len(options):
        code, length = struct.unpack_from(endian + "HH", options, pos)
        pos += 4
        if code == 0:
            break
        if code == 9 and length >= 1:  # if_tsresol
            v = options[pos]
            return 2.0 ** -(v & 0x7F) if v & 0x80 else 10.0 ** -v
        pos += (length + 3) & ~3
    return 1e-6


def _ip_payload(frame: bytes, link_type: int) -> bytes | None:
    """The IPv4 packet inside a link-layer frame, None if it is not IPv4."""
    if link_type == LINKTYPE_ETHERNET:
        if len(frame) < 14:
            return None
        ethertype = struct.unpack_from("!H", frame, 12)[0]
        off = 14
        while ethertype in (0x8100, 0x88A8) and len(frame) >= off + 4:  # VLAN tags
            ethertype = struct.unpack_from("!H", frame, off + 2)[0]
            off += 4
        return frame[off:] if ethertype == 0x0800 else None
    if link_type in (LINKTYPE_RAW, LINKTYPE_IPV4):
        return frame if frame[:1] and frame[0] >> 4 == 4 else None
    if link_type == LINKTYPE_LINUX_SLL:
        if len(frame) < 16 or struct.unpack_from("!H", frame, 14)[0] != 0x0800:
            return None
        return frame[16:]
    return None


def read_udp(path: str | Path) -> list[UdpDatagram]:
    """Every UDP/IPv4 datagram in the capture, in file order (fragments reassembled)."""
    data = Path(path).read_bytes()
    out: list[UdpDatagram] = []
    interfaces: list[_Interface] = []
    fragments: dict[tuple, dict[int, bytes]] = {}
    last_seen: dict[tuple, int] = {}
    endian = "<"
    pos = 0
    while pos + 12 <= len(data):
        btype_le = struct.unpack_from("<I", data, pos)[0]
        if btype_le == SHB:
            magic = data[pos + 8 : pos + 12]
            endian = "<" if struct.unpack("<I", magic)[0] == BYTE_ORDER_MAGIC else ">"
            if struct.unpack(endian + "I", magic)[0] != BYTE_ORDER_MAGIC:
                raise PcapngError(f"bad byte-order magic at offset {pos}")
            interfaces = []
        btype, blen = struct.unpack_from(endian + "II", data, pos)
        if blen < 12 or blen % 4 or pos + blen > len(data):
            raise PcapngError(f"bad block length {blen} at offset {pos}")
        body = data[pos + 8 : pos + blen - 4]
        pos += blen
        if btype == IDB:
            link_type = struct.unpack_from(endian + "H", body, 0)[0]
            interfaces.append(_Interface(link_type, _ts_resolution(body[8:], endian)))
            continue
        if btype == EPB:
            iface_id, ts_hi, ts_lo, cap_len, _orig = struct.unpack_from(endian + "5I", body, 0)
            frame = body[20 : 20 + cap_len]
        elif btype == SPB:
            iface_id, ts_hi, ts_lo = 0, 0, 0
            frame = body[4:]
        else:
            continue
        if iface_id >= len(interfaces):
            raise PcapngError(f"packet on undeclared interface {iface_id}")
        iface = interfaces[iface_id]
        ip = _ip_payload(frame, iface.link_type)
        if ip is None or len(ip) < 20:
            continue
        ihl = (ip[0] & 0x0F) * 4
        total_len, ident, flags_frag, _ttl, proto = struct.unpack_from("!HHHBB", ip, 2)
        if proto != 17 or ihl < 20:
            continue
        ip = ip[:total_len]
        src, dst = socket.inet_ntoa(ip[12:16]), socket.inet_ntoa(ip[16:20])
        more, offset = bool(flags_frag & 0x2000), (flags_frag & 0x1FFF) * 8
        chunk = ip[ihl:]
        if more or offset:
            key = (src, dst, ident)
            parts = fragments.setdefault(key, {})
            parts[offset] = chunk
            if not more:
                last_seen[key] = offset + len(chunk)
            total = last_seen.get(key)
            if total is None or sum(len(c) for c in parts.values()) < total:
                continue
            chunk = b"".join(parts[o] for o in sorted(parts))
            del fragments[key], last_seen[key]
        if len(chunk) < 8:
            continue
        sport, dport, ulen = struct.unpack_from("!HHH", chunk, 0)
        time_s = ((ts_hi << 32) | ts_lo) * iface.ts_resolution_s
        out.append(UdpDatagram(len(out), time_s, src, sport, dst, dport, chunk[8:ulen]))
    return out
