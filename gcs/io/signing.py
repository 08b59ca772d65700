"""MAVLink 2 message signing for both ends of a link (the GCS and the simulated PX4).

A 32-byte secret key, shared by both ends, signs every packet: 13 bytes are
appended (link id, a 48-bit timestamp in 10 us units since 2015-01-01 GMT, and
the first 6 bytes of SHA-256(key + packet + link id + timestamp)). A receiver
with the key accepts a signed packet only if the signature verifies and its
timestamp is later than the last one of its stream (link id, system, component);
a stream it has not seen yet is accepted if its timestamp is at most one minute
behind the receiver's own. Unsigned packets are rejected unless their message
id is on the receiver's allowlist.

pymavlink's codec packs and parses the signature block; :class:`LinkSigning`
replaces its check, because pymavlink's ``MAVLink.check_signature`` records a
stream's timestamp *before* it verifies the signature (one forged packet with a
far-future timestamp would make every genuine packet of that stream a "replay")
and keeps an unbounded stream table. The check here is the MAVLink C library's
(``mavlink_signature_check``, which PX4 uses): signature first, then the
timestamp rules, at most :data:`MAX_STREAMS` streams.

Every rejection is counted (:class:`SigningCounters`) and reaches the caller as
a ``BAD_DATA`` message whose reason starts with :data:`REJECTION_PREFIX`
(see :func:`rejection_reason`), so the links can count and log it.

Key file (``mavlink.signing_key_file``, ``sim.link.signing_key_file``): one
line of 64 hexadecimal characters (the 32 key bytes), e.g. made by
``python3 -c "import secrets; print(secrets.token_hex(32))" > key && chmod 600 key``.
The key is never written anywhere by this program: not in logs, summaries or
.tlog files (:func:`loggable_packet` strips signatures and drops SETUP_SIGNING).
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import os
import stat
import struct
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Iterable

from pymavlink.dialects.v20 import common as mav2

KEY_BYTES = 32
KEY_HEX_CHARS = 2 * KEY_BYTES
MAVLINK_EPOCH_UNIX_S = 1420070400
"""2015-01-01 00:00:00 GMT as Unix time: the zero of signing timestamps."""
TIMESTAMP_UNITS_PER_S = 100_000
"""Signing timestamps count 10 us units."""
NEW_STREAM_MAX_LAG = 60 * TIMESTAMP_UNITS_PER_S
"""A stream not seen before is accepted if its timestamp lags ours by at most this (one minute)."""
MAX_STREAMS = 16
"""Streams remembered for replay protection (MAVLINK_MAX_SIGNING_STREAMS of the C library)."""
SIGNATURE_BLOCK_BYTES = mav2.MAVLINK_SIGNATURE_BLOCK_LEN
REJECTION_PREFIX = "MAVLink signing rejected: "

log = logging.getLogger(__name__)

UNSIGNED = "unsigned"
BAD_SIGNATURE = "bad_signature"
REPLAY = "replay"
OLD_TIMESTAMP = "old_timestamp"
TOO_MANY_STREAMS = "too_many_streams"
REASONS = (UNSIGNED, BAD_SIGNATURE, REPLAY, OLD_TIMESTAMP, TOO_MANY_STREAMS)
"""Why a packet is rejected: no signature; signature does not verify (another key, or forged);
timestamp not after the last of its stream; new stream more than a minute behind; stream table full."""

# PX4 v1.18 (mavlink_sign_control.cpp) accepts these unsigned on every link; PX4 <= v1.17 accepted
# RADIO_STATUS, ADSB_VEHICLE and COLLISION instead. The GCS accepts nothing unsigned.
PX4_UNSIGNED_ALLOWLIST = ("HEARTBEAT", "RADIO_STATUS")


class SigningKeyError(ValueError):
    """The signing key file is missing, unreadable or does not hold one valid key."""


class SigningMismatchError(RuntimeError):
    """The two ends of the link do not share a signing key (the message says how it was seen)."""


@dataclass(frozen=True)
class SigningKey:
    """A key read from a file. The key bytes never appear in repr() or str()."""

    path: str
    key: bytes = field(repr=False)
    warnings: tuple[str, ...] = ()
    """Problems that do not stop signing (the file is readable by other users)."""

    def __str__(self) -> str:
        return f"signing key from {self.path}"


def load_signing_key(path: str | os.PathLike[str]) -> SigningKey:
    """Read and validate a key file (64 hex characters; surrounding whitespace ignored).

    Raises SigningKeyError naming the file and the problem (never the file's content)."""
    p = Path(path)
    where = f"MAVLink signing key file {p}"
    try:
        raw = p.read_bytes()
        mode = p.stat().st_mode
    except OSError as exc:
        raise SigningKeyError(f"cannot read the {where}: {exc.strerror or exc}") from None
    text = raw.strip()
    if len(text) != KEY_HEX_CHARS:
        raise SigningKeyError(f"the {where} must hold one key of {KEY_HEX_CHARS} hexadecimal characters "
                              f"({KEY_BYTES} bytes); it holds {len(text)} characters")
    try:
        key = bytes.fromhex(text.decode("ascii"))
    except (UnicodeDecodeError, ValueError):
        raise SigningKeyError(f"the {where} holds characters that are not hexadecimal digits") from None
    if key == bytes(KEY_BYTES):
        raise SigningKeyError(f"the {where} holds the all-zero key, which MAVLink reserves for 'signing off'")
    warnings: tuple[str, ...] = ()
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        warnings = (f"the {where} can be read by other users (mode {stat.S_IMODE(mode):04o}); "
                    f"make it private with chmod 600",)
        log.warning("%s", warnings[0])
    return SigningKey(str(p), key, warnings)


def timestamp_now(clock: Callable[[], float] = time.time) -> int:
    """The signing timestamp for the Unix time ``clock()`` [10 us units since 2015-01-01, >= 0]."""
    return max(0, int((clock() - MAVLINK_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def message_ids(names: Iterable[str]) -> frozenset[int]:
    """MAVLink message names (common dialect) -> ids; ValueError for an unknown name."""
    ids = set()
    for name in names:
        mid = getattr(mav2, f"MAVLINK_MSG_ID_{name}", None)
        if not isinstance(mid, int):
            raise ValueError(f"{name!r} is not a MAVLink message of the common dialect")
        ids.add(mid)
    return frozenset(ids)


@dataclass(frozen=True)
class SigningCounters:
    """What the receiving side of a signed link accepted and rejected, since it started."""

    accepted_signed: int = 0
    accepted_unsigned: int = 0
    """Packets without a (valid) signature accepted because their message id is allowlisted."""
    rejected_unsigned: int = 0
    rejected_bad_signature: int = 0
    rejected_replay: int = 0
    rejected_old_timestamp: int = 0
    rejected_too_many_streams: int = 0

    @property
    def rejected(self) -> int:
        return (self.rejected_unsigned + self.rejected_bad_signature + self.rejected_replay
                + self.rejected_old_timestamp + self.rejected_too_many_streams)


class _ClockedSigning(mav2.MAVLinkSigning):
    """pymavlink's signing state whose timestamp never falls behind the clock.

    pymavlink reads ``timestamp`` to sign a packet and then adds 1; here the value
    read is max(stored, clock), so it is strictly increasing per packet and follows
    real time even when the clock steps back (the stored value then leads)."""

    def __init__(self, clock: Callable[[], float]) -> None:
        self._clock = clock
        self._stored = 0
        super().__init__()

    @property  # type: ignore[override]
    def timestamp(self) -> int:
        return max(self._stored, timestamp_now(self._clock))

    @timestamp.setter
    def timestamp(self, value: int) -> None:
        self._stored = int(value)


class LinkSigning:
    """Signing and verification for one link: attach it to the link's pymavlink codecs.

    accept_unsigned: message ids accepted without a valid signature (PX4 accepts
    HEARTBEAT and RADIO_STATUS); clock: Unix time [s] for outgoing timestamps."""

    def __init__(self, key: SigningKey | bytes, *, link_id: int = 0, accept_unsigned: Iterable[int] = (),
                 clock: Callable[[], float] = time.time, max_streams: int = MAX_STREAMS) -> None:
        raw = key.key if isinstance(key, SigningKey) else bytes(key)
        if len(raw) != KEY_BYTES:
            raise SigningKeyError(f"a MAVLink signing key has {KEY_BYTES} bytes, got {len(raw)}")
        if not 0 <= int(link_id) <= 255:
            raise ValueError(f"link_id must be in [0, 255], got {link_id!r}")
        self.source = str(key) if isinstance(key, SigningKey) else "signing key"
        self.warnings = key.warnings if isinstance(key, SigningKey) else ()
        self.accept_unsigned = frozenset(int(x) for x in accept_unsigned)
        self.max_streams = int(max_streams)
        self._key = raw
        self._state = _ClockedSigning(clock)
        self._state.secret_key = raw
        self._state.link_id = int(link_id)
        self._state.sign_outgoing = True
        self._state.allow_unsigned_callback = self._allow_unverified
        self._streams: dict[tuple[int, int, int], int] = {}
        self._pending: str | None = None  # why the packet being decoded failed its check
        self._c = dict.fromkeys(SigningCounters.__dataclass_fields__, 0)

    def __repr__(self) -> str:
        return f"LinkSigning({self.source}, link_id={self._state.link_id})"

    def attach(self, mav: mav2.MAVLink) -> None:
        """Make a pymavlink codec sign what it packs and verify what it parses with this link's state."""
        mav.signing = self._state
        mav.check_signature = self._check  # shadows pymavlink's check (see the module docstring)

    @property
    def counters(self) -> SigningCounters:
        return SigningCounters(**self._c)

    @property
    def timestamp(self) -> int:
        """The timestamp the next signed packet will carry."""
        return self._state.timestamp

    @property
    def streams(self) -> int:
        """Streams (link id, system, component) seen with a valid signature."""
        return len(self._streams)

    def _check(self, msgbuf: bytearray, src_system: int, src_component: int) -> bool:
        """Verify one signed packet (pymavlink calls it as ``check_signature``)."""
        expected = hashlib.sha256(self._key + bytes(msgbuf[:-6])).digest()[:6]
        if not hmac.compare_digest(expected, bytes(msgbuf[-6:])):
            return self._fail(BAD_SIGNATURE)
        link_id = msgbuf[-SIGNATURE_BLOCK_BYTES]
        stamp = int.from_bytes(bytes(msgbuf[-12:-6]), "little")
        stream = (int(link_id), int(src_system), int(src_component))
        last = self._streams.get(stream)
        if last is None:
            if len(self._streams) >= self.max_streams:
                return self._fail(TOO_MANY_STREAMS)
            if stamp + NEW_STREAM_MAX_LAG < self._state.timestamp:
                return self._fail(OLD_TIMESTAMP)
        elif stamp <= last:
            return self._fail(REPLAY)
        self._streams[stream] = stamp
        if stamp > self._state.timestamp:
            self._state.timestamp = stamp
        self._pending = None
        self._c["accepted_signed"] += 1
        return True

    def _fail(self, reason: str) -> bool:
        self._pending = reason
        return False

    def _allow_unverified(self, mav: object, msg_id: int) -> bool:
        """pymavlink asks this for every packet without a valid signature."""
        reason, self._pending = self._pending or UNSIGNED, None
        if msg_id in self.accept_unsigned:
            self._c["accepted_unsigned"] += 1
            return True
        self._c[f"rejected_{reason}"] += 1
        # The robust parser turns this into a BAD_DATA message carrying the reason.
        raise mav2.MAVError(f"{REJECTION_PREFIX}{reason}")


def rejection_reason(msg: object) -> str | None:
    """For a pymavlink BAD_DATA message produced by a :class:`LinkSigning` rejection: the reason."""
    reason = str(getattr(msg, "reason", ""))
    return reason[len(REJECTION_PREFIX):] if reason.startswith(REJECTION_PREFIX) else None


@dataclass(frozen=True)
class PacketSource:
    """Who a raw MAVLink packet claims to come from, read from its header."""

    msg_id: int
    src_system: int
    src_component: int
    signed: bool

    @property
    def msg_name(self) -> str:
        cls = mav2.mavlink_map.get(self.msg_id)
        return cls.msgname if cls is not None else f"UNKNOWN_{self.msg_id}"


def packet_source(packet: bytes | bytearray) -> PacketSource | None:
    """Header fields of one raw MAVLink 1 or 2 packet (None if it is too short to have a header)."""
    b = bytes(packet)
    if len(b) >= 10 and b[0] == mav2.PROTOCOL_MARKER_V2:
        return PacketSource(b[7] | (b[8] << 8) | (b[9] << 16), b[5], b[6], bool(b[2] & mav2.MAVLINK_IFLAG_SIGNED))
    if len(b) >= 6 and b[0] == mav2.PROTOCOL_MARKER_V1:
        return PacketSource(b[5], b[3], b[4], False)
    return None


_CRC = struct.Struct("<H")


def loggable_packet(packet: bytes | bytearray) -> bytes | None:
    """The packet as it may go into a telemetry log: None for SETUP_SIGNING (it carries a key);
    a signed packet without its signature block, its signed flag cleared and its CRC recomputed
    (as the MAVLink signing guide asks, so logs do not collect signatures); others unchanged.

    A signed packet of a message this dialect does not know cannot get a new CRC: None."""
    b = bytes(packet)
    src = packet_source(b)
    if src is None:
        return b
    if src.msg_id == mav2.MAVLINK_MSG_ID_SETUP_SIGNING:
        return None
    if not src.signed:
        return b
    cls = mav2.mavlink_map.get(src.msg_id)
    body_end = len(b) - SIGNATURE_BLOCK_BYTES - 2
    if cls is None or body_end < 10:
        return None
    head = bytearray(b[:body_end])
    head[2] &= ~mav2.MAVLINK_IFLAG_SIGNED & 0xFF
    crc = mav2.x25crc(head[1:])
    crc.accumulate(struct.pack("B", cls.crc_extra))
    return bytes(head) + _CRC.pack(crc.crc)


def signing_from_file(path: str, *, accept_unsigned_names: Iterable[str] = (), link_id: int = 0,
                      clock: Callable[[], float] = time.time) -> LinkSigning | None:
    """The LinkSigning for a configured key file, or None when the path is '' (signing off)."""
    if not path:
        return None
    return LinkSigning(load_signing_key(path), link_id=link_id, accept_unsigned=message_ids(accept_unsigned_names),
                       clock=clock)
