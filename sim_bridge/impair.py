"""Impaired datagram transports and faulty datagrams, on the virtual clock.

:class:`ImpairedTransport` wraps the *receiving* side of any
:class:`~gcs.io.transport.TimestampedTransport`: what the wrapped endpoint reads
passes through the impairments active at that moment (total loss, burst loss,
delay with jitter, reordering, duplicates, rewriting) and injected datagrams
(garbage, truncated, oversized, spoofed) are handed out between the real ones.
Wrapping the receiver of each end (the simulator's NatNet server and MAVLink
endpoint, the GCS's NatNet client and MAVLink link) impairs both directions of
both links. Time comes from a clock callable (the simulator's clock in
lockstep), never from the wall.

With nothing active a wrapper hands datagrams straight through. Everything it
does is counted in :attr:`ImpairedTransport.counters`, so a campaign can say
how many datagrams each fault touched.

The datagram makers below build the faulty datagrams: they speak NatNet
through the simulator's own encoder (:mod:`sim_bridge.natnet_encoder`, whose
frames they rewrite) and MAVLink through pymavlink.
"""

from __future__ import annotations

import collections
import dataclasses
import heapq
import math
import struct
from dataclasses import dataclass
from typing import Callable, Deque, Iterable

import numpy as np
from pymavlink.dialects.v20 import common as mav2

from gcs.io.transport import Address, TimestampedTransport
from sim_bridge import natnet_encoder as wire

Clock = Callable[[], float]
Rewrite = Callable[[bytes], "bytes | None"]
"""Datagram in, datagram out (None: leave it as it is)."""

NON_FINITE = (math.nan, math.inf, -math.inf)


@dataclass
class Impairment:
    """What a wrapper does to datagrams while it is active (all off by default).

    ``loss`` drops everything; ``burst_loss`` is the long-run loss fraction of
    a two-state (Gilbert) channel whose bad bursts last ``burst_mean`` datagrams
    on average and at most ``burst_max``; ``delay_max_s`` delays each datagram
    by a uniform [0, delay_max_s] (later ones may overtake: reordering);
    ``reorder`` holds a datagram back behind the next one with this
    probability; ``duplicate`` delivers a datagram twice with this
    probability; ``rewrite`` may replace a datagram (NaN fields, a hidden
    ball, renumbered frames), applied with probability ``rewrite_probability``.
    """

    loss: bool = False
    burst_loss: float = 0.0
    burst_mean: float = 4.0
    burst_max: int = 10
    delay_max_s: float = 0.0
    reorder: float = 0.0
    duplicate: float = 0.0
    rewrite: Rewrite | None = None
    rewrite_probability: float = 1.0

    @property
    def idle(self) -> bool:
        return not (self.loss or self.burst_loss or self.delay_max_s or self.reorder or self.duplicate
                    or self.rewrite)


@dataclass
class ImpairCounters:
    """Datagrams a wrapper read, dropped, delayed, duplicated, held back, rewrote and injected."""

    read: int = 0
    dropped: int = 0
    delayed: int = 0
    duplicated: int = 0
    reordered: int = 0
    rewritten: int = 0
    injected: int = 0


class ImpairedTransport:
    """A DatagramTransport whose inbound datagrams pass through :class:`Impairment` s.

    ``impairment`` may be replaced or edited at any time (the campaign sets it
    when a fault starts and clears it when the fault ends); :meth:`inject`
    queues datagrams to be read at a given time. Outbound datagrams are not
    touched: the peer's wrapper impairs them on arrival.
    """

    def __init__(self, inner: TimestampedTransport, clock: Clock, rng: np.random.Generator,
                 name: str = "") -> None:
        self.inner = inner
        self.clock = clock
        self.rng = rng
        self.name = name
        self.impairment = Impairment()
        self.persistent_rewrite: Rewrite | None = None
        """Applied to every datagram for good (e.g. Motive's frame numbers after a restart)."""
        self.counters = ImpairCounters()
        self.last_peer: Address | None = None
        """Source of the last real datagram read: where injected datagrams pretend to come from."""
        self.recent: Deque[bytes] = collections.deque(maxlen=8)
        """The last real datagrams read: material for truncated and oversized copies."""
        self._held: list[tuple[float, int, bytes, Address, int | None]] = []  # (due, order, data, src, stamp)
        self._order = 0
        self._in_burst = False
        self._burst_len = 0
        self._behind: tuple[bytes, Address] | None = None  # a datagram held back for reordering

    # ------------------------------------------------------------------ DatagramTransport

    @property
    def address(self) -> Address:
        return self.inner.address

    def fileno(self) -> int:
        return self.inner.fileno()  # type: ignore[attr-defined]

    def sendto(self, data: bytes, addr: Address) -> None:
        self.inner.sendto(data, addr)

    def close(self) -> None:
        self.inner.close()

    def recvfrom(self) -> tuple[bytes, Address] | None:
        got = self.recvfrom_timestamped()
        return None if got is None else (got[0], got[1])

    def recvfrom_timestamped(self) -> tuple[bytes, Address, int | None] | None:
        """The next datagram due, its sender and the inner transport's arrival stamp [ns] (None for
        what the wrapper held back, delayed or made up: its arrival is when it is read)."""
        now = self.clock()
        imp = self.impairment
        if imp.idle and not self._held and self._behind is None and self.persistent_rewrite is None:
            item = self._read_inner()
            if item is not None:
                self._note(item)
            return item
        while True:
            item = self._read_inner()
            if item is None:
                break
            self._note(item)
            self._admit(item[0], item[1], item[2], now, imp)
        if self._behind is not None and imp.reorder == 0.0:
            self._push(now, *self._behind, None)  # the fault ended: what was held back goes out now
            self._behind = None
        if self._held and self._held[0][0] <= now + 1e-12:
            _, _, data, src, stamp = heapq.heappop(self._held)
            return data, src, stamp
        return None

    # ------------------------------------------------------------------ faults

    def inject(self, data: bytes, at_s: float | None = None, src: Address | None = None) -> None:
        """Hand ``data`` to the reader at ``at_s`` (default now) as if sent from ``src``
        (default the last real peer, so it reaches the decoder rather than a source check)."""
        src = src or self.last_peer or ("127.0.0.1", 0)
        self.counters.injected += 1
        self._push(self.clock() if at_s is None else at_s, data, src, None)

    def clear(self) -> None:
        """End the current impairment (held and delayed datagrams are still delivered)."""
        self.impairment = Impairment()

    # ------------------------------------------------------------------ internals

    def _read_inner(self) -> tuple[bytes, Address, int | None] | None:
        return self.inner.recvfrom_timestamped()

    def _note(self, item: tuple[bytes, Address, int | None]) -> None:
        self.counters.read += 1
        self.last_peer = item[1]
        self.recent.append(item[0])

    def _push(self, due_s: float, data: bytes, src: Address, stamp: int | None) -> None:
        self._order += 1
        heapq.heappush(self._held, (due_s, self._order, data, src, stamp))

    def _admit(self, data: bytes, src: Address, stamp: int | None, now: float, imp: Impairment) -> None:
        rng, c = self.rng, self.counters
        if self.persistent_rewrite is not None:
            new = self.persistent_rewrite(data)
            data = data if new is None else new
        if imp.loss:
            c.dropped += 1
            return
        if imp.burst_loss > 0.0 and self._burst_drop(imp):
            c.dropped += 1
            return
        if imp.rewrite is not None and rng.random() < imp.rewrite_probability:
            new = imp.rewrite(data)
            if new is not None and new != data:
                data = new
                c.rewritten += 1
        copies = 2 if imp.duplicate > 0.0 and rng.random() < imp.duplicate else 1
        c.duplicated += copies - 1
        for _ in range(copies):
            due = now
            if imp.delay_max_s > 0.0:
                due = now + float(rng.uniform(0.0, imp.delay_max_s))
                c.delayed += 1
                stamp = None
            if imp.reorder > 0.0:
                if self._behind is None and rng.random() < imp.reorder:
                    self._behind = (data, src)
                    c.reordered += 1
                    continue
                self._push(due, data, src, stamp)
                if self._behind is not None:
                    self._push(due, *self._behind, None)  # overtaken: goes out right after this one
                    self._behind = None
                continue
            self._push(due, data, src, stamp)

    def _burst_drop(self, imp: Impairment) -> bool:
        """Two-state channel: bursts of mean ``burst_mean`` (capped at ``burst_max``), long-run
        loss ``burst_loss``: leave a burst with p = 1/mean, enter one with p = loss/(mean (1 - loss))."""
        leave = 1.0 / max(imp.burst_mean, 1.0)
        enter = imp.burst_loss * leave / max(1.0 - imp.burst_loss, 1e-9)
        if self._in_burst:
            if self._burst_len >= imp.burst_max or self.rng.random() < leave:
                self._in_burst = False
        elif self.rng.random() < enter:
            self._in_burst = True
            self._burst_len = 0
        if self._in_burst:
            self._burst_len += 1
        return self._in_burst


# =========================================================================== faulty datagrams


def garbage(rng: np.random.Generator, low: int = 8, high: int = 600) -> bytes:
    """Random bytes that start with no protocol's marker (NatNet ids are < 0x100, MAVLink starts 0xFD/0xFE)."""
    n = int(rng.integers(low, high))
    data = bytearray(rng.integers(0, 256, n, dtype=np.uint8).tobytes())
    data[0] = 0xA5
    data[1] = 0xA5
    return bytes(data)


def truncated(sample: bytes, rng: np.random.Generator) -> bytes:
    """A real datagram cut short (at least one byte kept, at least one byte lost)."""
    if len(sample) < 2:
        return b"\xfd"
    return sample[: int(rng.integers(1, len(sample)))]


def oversized(sample: bytes, rng: np.random.Generator, max_bytes: int = 65507) -> bytes:
    """A real datagram followed by junk, 4 KB up to the largest UDP payload."""
    n = int(rng.integers(4096, max_bytes + 1))
    pad = rng.integers(0, 256, max(n - len(sample), 1), dtype=np.uint8).tobytes()
    return (sample + pad)[:max_bytes]


# --------------------------------------------------------------------------- NatNet

_FRAME_NUMBER = struct.Struct("<i")
NATNET_HEADER_BYTES = 4


def natnet_renumber(offset: int) -> Rewrite:
    """Frames get ``frame_number + offset`` (Motive renumbered or restarted); other messages pass."""
    def rewrite(data: bytes) -> bytes | None:
        if wire.message_id(data) != wire.MessageId.FRAMEOFDATA or len(data) < 8:
            return None
        (n,) = _FRAME_NUMBER.unpack_from(data, NATNET_HEADER_BYTES)
        new = max(min(n + offset, 2 ** 31 - 1), 0)
        out = bytearray(data)
        _FRAME_NUMBER.pack_into(out, NATNET_HEADER_BYTES, new)
        return bytes(out)
    return rewrite


def natnet_hide_body(version: wire.Version, body_id: int, absent: bool) -> Rewrite:
    """The body is sent untracked (tracking-valid cleared, as Motive does) or left out of the frame."""
    def rewrite(data: bytes) -> bytes | None:
        f = wire.read_frame(data, version)
        if f is None:
            return None
        if absent:
            bodies = tuple(b for b in f.rigid_bodies if b.body_id != body_id)
        else:
            bodies = tuple(dataclasses.replace(b, params=b.params & ~0x01) if b.body_id == body_id else b
                           for b in f.rigid_bodies)
        return wire.encode_frame(dataclasses.replace(f, rigid_bodies=bodies), version)
    return rewrite


NATNET_BODY_FIELDS = ("x", "y", "z", "qx", "qy", "qz", "qw", "mean_error")


def natnet_non_finite(version: wire.Version, rng: np.random.Generator, log: list | None = None) -> Rewrite:
    """One numeric field of the frame (a body's position, quaternion or mean error, or the
    frame timestamp) becomes NaN, +inf or -inf; the frame is re-encoded as it is (the codec
    carries non-finite floats: the receiver must judge them). ``log`` collects (field, value)."""
    def rewrite(data: bytes) -> bytes | None:
        f = wire.read_frame(data, version)
        if f is None or not f.rigid_bodies:
            return None
        value = NON_FINITE[int(rng.integers(0, 3))]
        k = int(rng.integers(0, len(f.rigid_bodies) * len(NATNET_BODY_FIELDS) + 1))
        if k == len(f.rigid_bodies) * len(NATNET_BODY_FIELDS):
            out = dataclasses.replace(f, timestamp_s=value)
            name = "timestamp_s"
        else:
            bi, fi = divmod(k, len(NATNET_BODY_FIELDS))
            b = f.rigid_bodies[bi]
            vals = list(b.position_m) + list(b.orientation_xyzw) + [b.mean_error_m]
            vals[fi] = value
            nb = dataclasses.replace(b, position_m=tuple(vals[:3]), orientation_xyzw=tuple(vals[3:7]),
                                     mean_error_m=vals[7])
            bodies = f.rigid_bodies[:bi] + (nb,) + f.rigid_bodies[bi + 1:]
            out = dataclasses.replace(f, rigid_bodies=bodies)
            name = f"body {b.body_id} {NATNET_BODY_FIELDS[fi]}"
        if log is not None:
            log.append((name, value))
        return wire.encode_frame(out, version)
    return rewrite


# --------------------------------------------------------------------------- MAVLink

def _mav_parse(data: bytes) -> list:
    p = mav2.MAVLink(None, 0, 0)
    p.robust_parsing = True
    try:
        return [m for m in (p.parse_buffer(data) or []) if m.get_type() != "BAD_DATA"]
    except Exception:  # pymavlink raises on some malformed input even when robust
        return []


def _mav_repack(msg) -> bytes:
    enc = mav2.MAVLink(None, msg.get_srcSystem(), msg.get_srcComponent())
    enc.seq = msg.get_seq()
    return bytes(msg.pack(enc))


#: The float fields each receiver uses, per message (NaN in them must be refused at the edge).
#: Left out on purpose: ATTITUDE_TARGET.q (PX4 fills it with NaN in rate mode) and
#: SET_ATTITUDE_TARGET.q (ignored with type_mask 128).
MAVLINK_USED_FLOATS: dict[str, tuple[str, ...]] = {
    "ATTITUDE": ("roll", "pitch", "yaw", "rollspeed", "pitchspeed", "yawspeed"),
    "ATTITUDE_QUATERNION": ("q1", "q2", "q3", "q4", "rollspeed", "pitchspeed", "yawspeed"),
    "LOCAL_POSITION_NED": ("x", "y", "z", "vx", "vy", "vz"),
    "ATTITUDE_TARGET": ("body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust"),
    "SET_ATTITUDE_TARGET": ("body_roll_rate", "body_pitch_rate", "body_yaw_rate", "thrust"),
}
#: COMMAND_LONG: the parameters each command uses (elsewhere NaN means "unused" in MAVLink).
MAVLINK_COMMAND_USED_PARAMS: dict[int, tuple[str, ...]] = {
    mav2.MAV_CMD_COMPONENT_ARM_DISARM: ("param1",),
    mav2.MAV_CMD_DO_SET_MODE: ("param1", "param2"),
}


def mavlink_non_finite(rng: np.random.Generator, log: list | None = None) -> Rewrite:
    """One used float field of a MAVLink message becomes NaN, +inf or -inf (the packet is
    re-packed with a valid CRC, same sender and sequence). ``log`` gets (message, field, value)."""
    def rewrite(data: bytes) -> bytes | None:
        msgs = _mav_parse(data)
        if len(msgs) != 1:
            return None
        msg = msgs[0]
        if msg.get_type() == "COMMAND_LONG":
            names = MAVLINK_COMMAND_USED_PARAMS.get(int(msg.command))
        else:
            names = MAVLINK_USED_FLOATS.get(msg.get_type())
        if not names:
            return None
        name = names[int(rng.integers(0, len(names)))]
        value = NON_FINITE[int(rng.integers(0, 3))]
        setattr(msg, name, value)
        if log is not None:
            log.append((msg.get_type(), name, value))
        return _mav_repack(msg)
    return rewrite


def mavlink_message_type(data: bytes) -> str | None:
    msgs = _mav_parse(data)
    return msgs[0].get_type() if len(msgs) == 1 else None


def spoof_encoder(system_id: int, component_id: int = 190) -> mav2.MAVLink:
    """A MAVLink 2 encoder of another system (a second ground station, another vehicle)."""
    return mav2.MAVLink(None, system_id, component_id)


def spoof_disarm(enc: mav2.MAVLink, target_system: int, force: bool) -> bytes:
    """COMMAND_LONG MAV_CMD_COMPONENT_ARM_DISARM param1 = 0 (param2 = 21196 forces it in flight)."""
    msg = enc.command_long_encode(target_system, 1, mav2.MAV_CMD_COMPONENT_ARM_DISARM, 0, 0.0,
                                  21196.0 if force else 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return bytes(msg.pack(enc))


def spoof_setpoint(enc: mav2.MAVLink, target_system: int, time_boot_ms: int, thrust: float,
                   rates_frd_radps: Iterable[float] = (0.0, 0.0, 0.0)) -> bytes:
    """SET_ATTITUDE_TARGET (type_mask 128: body rates FRD + normalised thrust) from ``enc``'s system."""
    p, q, r = (float(x) for x in rates_frd_radps)
    msg = enc.set_attitude_target_encode(time_boot_ms & 0xFFFFFFFF, target_system, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                         p, q, r, float(thrust))
    return bytes(msg.pack(enc))


def spoof_heartbeat(enc: mav2.MAVLink) -> bytes:
    """A PX4 HEARTBEAT from ``enc``'s system: disarmed, in hold (another vehicle on the network)."""
    msg = enc.heartbeat_encode(mav2.MAV_TYPE_QUADROTOR, mav2.MAV_AUTOPILOT_PX4,
                               mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, (4 << 16) | (3 << 24),
                               mav2.MAV_STATE_STANDBY)
    return bytes(msg.pack(enc))
