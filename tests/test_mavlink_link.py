"""MavlinkLink against a small PX4-like fake vehicle written with pymavlink.

Four wirings of the same link: a pymavlink URL (udpin and udpout) over real
UDP on 127.0.0.1, a UdpTransport, and the in-memory MemoryNetwork. The GCS
runs on a virtual clock; only the sockets are real.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import socket
import struct
import time
from typing import Any, Callable, Iterator

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")  # the fake vehicle's mavutil codec speaks MAVLink 2

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m2  # noqa: E402

from gcs.config import config_from_mapping  # noqa: E402
from gcs.io.mavlink import LinkSettings, MavlinkLink, VehicleLinkState, read_parameters  # noqa: E402
from gcs.io.px4 import MAIN_MODE_OFFBOARD as PX4_CUSTOM_MAIN_MODE_OFFBOARD  # noqa: E402
from gcs.io.thrust_map import ThrustMap  # noqa: E402
from gcs.io.transport import MemoryNetwork, UdpTransport, free_udp_port  # noqa: E402

LINEAR = ThrustMap("linear", 20.0)
SETTINGS = LinkSettings()  # vehicle 1/1, GCS 255/190


class _TransportFile:
    """File-like object for a pymavlink encoder writing datagrams to one address."""

    def __init__(self, transport: Any, dest: Callable[[], tuple[str, int]]) -> None:
        self.transport, self.dest = transport, dest

    def write(self, buf: bytes) -> None:
        self.transport.sendto(bytes(buf), self.dest())


class FakeVehicle:
    """PX4-like peer: HEARTBEAT (PX4, custom main mode in bits 16-23), ACKs 400 and 176, answers
    PARAM_REQUEST_READ from ``params`` (name -> (value, MAV_PARAM_TYPE)), encoded here with struct as
    PX4 (bytewise) or ArduPilot (C cast) would, independently of gcs.io.mavparam."""

    def __init__(self, mav: Any, recv_messages: Callable[[], list[Any]]) -> None:
        self.mav = mav
        self._recv = recv_messages
        self.armed = False
        self.custom_mode = 0
        self.autopilot = m2.MAV_AUTOPILOT_PX4
        self.params: dict[str, tuple[Any, int]] = {}
        self.ignore_param_requests: dict[str, int] = {}
        """name -> how many requests for it go unanswered (a lossy link)."""
        self.got: list[Any] = []

    def heartbeat(self) -> None:
        base = m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (m2.MAV_MODE_FLAG_SAFETY_ARMED if self.armed else 0)
        self.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, self.autopilot, base, self.custom_mode,
                                m2.MAV_STATE_ACTIVE if self.armed else m2.MAV_STATE_STANDBY)

    def pump(self) -> None:
        for m in self._recv():
            if m.get_type() == "BAD_DATA":
                continue
            self.got.append(m)
            if m.get_type() == "COMMAND_LONG":
                self._command(m)
            elif m.get_type() == "PARAM_REQUEST_READ":
                self._param_request(m)

    def send_param(self, name: str, value: Any, ptype: int, index: int = 0, count: int = 1) -> None:
        if ptype == m2.MAV_PARAM_TYPE_REAL32 or self.autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA:
            f = float(value)
        else:
            fmt = {m2.MAV_PARAM_TYPE_INT32: "<i", m2.MAV_PARAM_TYPE_UINT8: "<B", m2.MAV_PARAM_TYPE_INT16: "<h",
                   m2.MAV_PARAM_TYPE_UINT32: "<I"}[ptype]
            f = struct.unpack("<f", struct.pack(fmt, value).ljust(4, b"\0"))[0]
        self.mav.param_value_send(name.encode(), f, ptype, count, index)

    def _param_request(self, m: Any) -> None:
        name = m.param_id
        if self.ignore_param_requests.get(name, 0) > 0:
            self.ignore_param_requests[name] -= 1
            return
        if name in self.params:
            names = sorted(self.params)
            self.send_param(name, *self.params[name], index=names.index(name), count=len(names))

    def _command(self, m: Any) -> None:
        result = m2.MAV_RESULT_DENIED
        if m.command == m2.MAV_CMD_COMPONENT_ARM_DISARM:
            self.armed = m.param1 == 1.0
            result = m2.MAV_RESULT_ACCEPTED
        elif m.command == m2.MAV_CMD_DO_SET_MODE:
            if int(m.param1) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and int(m.param2) == 6:
                self.custom_mode = 6 << 16
                result = m2.MAV_RESULT_ACCEPTED
        self.mav.command_ack_send(m.command, result, 0, 0, m.get_srcSystem(), m.get_srcComponent())
        self.heartbeat()

    def of_type(self, mtype: str) -> list[Any]:
        return [m for m in self.got if m.get_type() == mtype]


def mavutil_peer(conn: Any) -> Callable[[], list[Any]]:
    def recv() -> list[Any]:
        out = []
        while True:
            m = conn.recv_match(blocking=False)
            if m is None:
                return out
            out.append(m)
    return recv


def transport_peer(transport: Any) -> Callable[[], list[Any]]:
    parser = m2.MAVLink(None)
    parser.robust_parsing = True

    def recv() -> list[Any]:
        out = []
        while (d := transport.recvfrom()) is not None:
            out.extend(parser.parse_buffer(d[0]) or [])
        return out
    return recv


@dataclasses.dataclass
class Rig:
    """A link, its fake vehicle, and ways to reach the link from third parties."""

    kind: str
    link: MavlinkLink
    vehicle: FakeVehicle
    gcs_address: tuple[str, int]
    make_peer: Callable[[int, int], FakeVehicle]
    """Another fake vehicle (system id, component id) talking to the link."""
    inject: Callable[[bytes], None]
    """Send a raw datagram to the link."""
    real: bool
    now_s: float = 0.0

    def settle(self, until: Callable[[], bool], timeout_s: float = 2.0) -> VehicleLinkState:
        """Pump both ends until `until()` holds (real sockets need a moment)."""
        deadline = time.monotonic() + timeout_s
        while True:
            self.vehicle.pump()
            state = self.link.poll(self.now_s)
            if until():
                return state
            if time.monotonic() > deadline:
                raise AssertionError(f"{self.kind}: condition not reached in {timeout_s} s")
            if self.real:
                time.sleep(0.001)

    def drain(self, wait_s: float = 0.05) -> VehicleLinkState:
        """Let in-flight datagrams arrive, then poll once more."""
        if self.real:
            time.sleep(wait_s)
        self.vehicle.pump()
        return self.link.poll(self.now_s)


KINDS = ["url-udpin", "url-udpout", "transport-udp", "memory"]


@pytest.fixture(params=KINDS)
def rig(request: Any) -> Iterator[Rig]:
    yield from _make_rig(request.param)


def _make_rig(kind: str, thrust_map: ThrustMap = LINEAR, tlog: Any = None) -> Iterator[Rig]:
    closers: list[Callable[[], None]] = []
    raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    raw.bind(("127.0.0.1", 0))
    closers.append(raw.close)
    try:
        if kind == "memory":
            net = MemoryNetwork()
            g = net.endpoint(("127.0.0.1", 14540))
            closers.append(g.close)
            link = MavlinkLink.from_transport(g, None, SETTINGS, thrust_map, tlog)

            def make_peer(sysid: int, compid: int) -> FakeVehicle:
                ep = net.endpoint()
                closers.append(ep.close)
                return FakeVehicle(m2.MAVLink(_TransportFile(ep, lambda: g.address), sysid, compid),
                                   transport_peer(ep))
            other = net.endpoint()
            closers.append(other.close)
            inject = lambda data: other.sendto(data, g.address)  # noqa: E731
            gcs_address = g.address
            real = False
        elif kind in ("url-udpin", "transport-udp"):
            if kind == "url-udpin":
                port = free_udp_port()
                link = MavlinkLink.from_url(f"udpin:127.0.0.1:{port}", SETTINGS, thrust_map, tlog)
                gcs_address = ("127.0.0.1", port)
            else:
                t = UdpTransport(("127.0.0.1", 0))
                closers.append(t.close)
                link = MavlinkLink.from_transport(t, None, SETTINGS, thrust_map, tlog)
                gcs_address = t.address

            def make_peer(sysid: int, compid: int) -> FakeVehicle:
                conn = mavutil.mavlink_connection(f"udpout:{gcs_address[0]}:{gcs_address[1]}",
                                                  source_system=sysid, source_component=compid,
                                                  dialect="common")
                closers.append(conn.close)
                return FakeVehicle(conn.mav, mavutil_peer(conn))
            inject = lambda data: raw.sendto(data, gcs_address)  # noqa: E731
            real = True
        elif kind == "url-udpout":
            vport = free_udp_port()
            vconn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{vport}", source_system=1,
                                               source_component=1, dialect="common")
            closers.append(vconn.close)
            link = MavlinkLink.from_url(f"udpout:127.0.0.1:{vport}", SETTINGS, thrust_map, tlog)
            link.send_heartbeat(-100.0)  # a udpin peer answers only once it has heard from us
            gcs_address = link._wire.conn.port.getsockname()  # type: ignore[attr-defined]

            def make_peer(sysid: int, compid: int) -> FakeVehicle:
                conn = mavutil.mavlink_connection(f"udpout:{gcs_address[0]}:{gcs_address[1]}",
                                                  source_system=sysid, source_component=compid,
                                                  dialect="common")
                closers.append(conn.close)
                return FakeVehicle(conn.mav, mavutil_peer(conn))
            inject = lambda data: raw.sendto(data, gcs_address)  # noqa: E731
            real = True
        else:
            raise ValueError(kind)
        closers.append(link.close)
        if kind == "url-udpout":
            vehicle = FakeVehicle(vconn.mav, mavutil_peer(vconn))
        else:
            vehicle = make_peer(1, 1)
        r = Rig(kind, link, vehicle, gcs_address, make_peer, inject, real)
        if kind == "url-udpout":
            r.settle(lambda: len(vehicle.of_type("HEARTBEAT")) == 1)
            vehicle.got.clear()
        vehicle.heartbeat()
        r.settle(lambda: r.link.state.heartbeats >= 1)
        yield r
    finally:
        for close in reversed(closers):
            close()


# --------------------------------------------------------------------------- tests


def test_vehicle_heartbeat_state_and_liveness(rig: Rig) -> None:
    s = rig.link.state
    assert s.heartbeats == 1 and s.last_heartbeat_s == 0.0
    assert s.autopilot == m2.MAV_AUTOPILOT_PX4 and s.vehicle_type == m2.MAV_TYPE_QUADROTOR
    assert not s.armed and not s.offboard and s.system_status == m2.MAV_STATE_STANDBY
    assert rig.link.vehicle_alive(2.9) and rig.link.heartbeat_age(2.5) == pytest.approx(2.5)
    assert not rig.link.vehicle_alive(3.01)
    if rig.kind in ("memory", "transport-udp"):
        assert rig.link.remote is not None  # learnt from the vehicle's first packet


def test_gcs_heartbeat_is_1hz_when_called_every_tick(rig: Rig) -> None:
    sent = [t for t in np.arange(0.0, 5.0, 0.005) if rig.link.send_heartbeat(float(t))]
    assert sent == pytest.approx([0.0, 1.0, 2.0, 3.0, 4.0], abs=0.006)
    rig.settle(lambda: len(rig.vehicle.of_type("HEARTBEAT")) == 5)
    rig.drain()
    hbs = rig.vehicle.of_type("HEARTBEAT")
    assert len(hbs) == 5
    for hb in hbs:
        assert hb.type == m2.MAV_TYPE_GCS and hb.autopilot == m2.MAV_AUTOPILOT_INVALID
        assert (hb.get_srcSystem(), hb.get_srcComponent()) == (255, 190)
        assert hb.get_header().mlen >= 0 and hb.get_header().incompat_flags == 0
    assert all(bytes(hb.get_msgbuf())[0] == 0xFD for hb in hbs)  # MAVLink 2 on the wire


def test_arm_and_offboard_with_acks(rig: Rig) -> None:
    rig.now_s = 1.0
    assert rig.link.armed_and_offboard() == (False, False)
    assert rig.link.arm()
    s = rig.settle(lambda: rig.link.state.ack(m2.MAV_CMD_COMPONENT_ARM_DISARM) is not None
                   and rig.link.state.armed)
    ack = s.ack_since(m2.MAV_CMD_COMPONENT_ARM_DISARM, s.commands_sent_s[m2.MAV_CMD_COMPONENT_ARM_DISARM])
    assert ack is not None and ack.accepted and ack.received_s == 1.0
    (cmd,) = rig.vehicle.of_type("COMMAND_LONG")
    assert (cmd.target_system, cmd.target_component, cmd.command, cmd.confirmation) == (1, 1, 400, 0)
    assert (cmd.param1, cmd.param2) == (1.0, 0.0)

    rig.now_s = 2.0
    assert rig.link.set_offboard()
    s = rig.settle(lambda: rig.link.state.offboard)
    assert s.custom_main_mode == PX4_CUSTOM_MAIN_MODE_OFFBOARD and s.armed
    assert rig.link.armed_and_offboard() == (True, True)  # the snapshot's flags, without one
    ack = s.ack_since(m2.MAV_CMD_DO_SET_MODE, 2.0)
    assert ack is not None and ack.accepted
    cmd = rig.vehicle.of_type("COMMAND_LONG")[-1]
    assert cmd.command == m2.MAV_CMD_DO_SET_MODE
    params = [cmd.param1, cmd.param2, cmd.param3, cmd.param4, cmd.param5, cmd.param6, cmd.param7]
    assert params == [float(m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 6.0, 0.0, 0.0, 0.0, 0.0, 0.0]

    rig.now_s = 3.0
    rig.link.disarm()
    s = rig.settle(lambda: not rig.link.state.armed)
    assert s.ack_since(m2.MAV_CMD_COMPONENT_ARM_DISARM, 3.0) is not None
    assert rig.link.armed_and_offboard() == (s.armed, s.offboard)


def test_unanswered_command_counts_confirmation(rig: Rig) -> None:
    rig.link.arm(now_s=1.0)
    rig.link.arm(now_s=1.5)
    rig.settle(lambda: len(rig.vehicle.of_type("COMMAND_LONG")) == 2)
    assert [c.confirmation for c in rig.vehicle.of_type("COMMAND_LONG")] == [0, 1]
    rig.settle(lambda: rig.link.state.ack(400) is not None)
    rig.drain()
    rig.link.arm(now_s=2.0)  # answered: a new command starts at 0 again
    rig.settle(lambda: len(rig.vehicle.of_type("COMMAND_LONG")) == 3)
    assert rig.vehicle.of_type("COMMAND_LONG")[-1].confirmation == 0


def test_set_attitude_target_contents(rig: Rig) -> None:
    out = rig.link.send_attitude_target(12.345, 9.81, np.array([0.1, 0.2, -0.3]))
    assert out.sent and out.throttle == pytest.approx(9.81 / 20.0) and not out.throttle_clipped
    assert out.body_rates_frd_radps == pytest.approx((0.1, -0.2, 0.3))
    rig.settle(lambda: len(rig.vehicle.of_type("SET_ATTITUDE_TARGET")) == 1)
    (m,) = rig.vehicle.of_type("SET_ATTITUDE_TARGET")
    assert m.type_mask == 128 and (m.target_system, m.target_component) == (1, 1)
    assert list(m.q) == [1.0, 0.0, 0.0, 0.0]
    assert m.time_boot_ms == 12345
    # FLU -> FRD: roll rate kept, pitch and yaw rates flip sign
    assert (m.body_roll_rate, m.body_pitch_rate, m.body_yaw_rate) == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    assert m.thrust == pytest.approx(9.81 / 20.0, abs=1e-6)


def test_thrust_goes_through_the_map_and_clips() -> None:
    for r in _make_rig("memory", thrust_map=ThrustMap("quadratic", 20.0)):
        out = r.link.send_attitude_target(1.0, 5.0, (0.0, 0.0, 0.0))
        assert out.throttle == pytest.approx(0.5)
        out = r.link.send_attitude_target(1.005, 35.0, (0.0, 0.0, 0.0))
        assert out.throttle == 1.0 and out.throttle_clipped
        out = r.link.send_attitude_target(1.01, -2.0, (0.0, 0.0, 0.0))
        assert out.throttle == 0.0 and out.throttle_clipped
        r.drain()
        thrusts = [m.thrust for m in r.vehicle.of_type("SET_ATTITUDE_TARGET")]
        assert thrusts == pytest.approx([0.5, 1.0, 0.0])
        assert r.link.state.counters.thrust_clipped == 2


@pytest.mark.parametrize("thrust, rates", [
    (math.nan, (0.0, 0.0, 0.0)), (math.inf, (0.0, 0.0, 0.0)), (9.81, (0.0, math.nan, 0.0)),
    (9.81, (0.0, 0.0, -math.inf)), (9.81, (0.0, 0.0)), (9.81, "abc"), (None, (0.0, 0.0, 0.0)),
])
def test_non_finite_or_malformed_setpoints_are_refused_before_sending(thrust: Any, rates: Any) -> None:
    for r in _make_rig("memory"):
        sent_before = r.link.state.counters.sent
        with pytest.raises(ValueError):
            r.link.send_attitude_target(1.0, thrust, rates)
        with pytest.raises(ValueError):
            r.link.send_attitude_target(math.nan, 9.81, (0.0, 0.0, 0.0))
        r.drain()
        assert r.vehicle.of_type("SET_ATTITUDE_TARGET") == []
        assert r.link.state.counters.sent == sent_before


def test_another_system_is_ignored_and_counted(rig: Rig) -> None:
    intruder = rig.make_peer(2, 1)
    intruder.armed = True
    intruder.custom_mode = 6 << 16
    intruder.heartbeat()
    intruder.mav.command_ack_send(400, m2.MAV_RESULT_ACCEPTED, 0, 0, 255, 190)
    remote = rig.link.remote
    s = rig.settle(lambda: rig.link.state.counters.other_system >= 2)
    assert not s.armed and not s.offboard and s.heartbeats == 1 and s.ack(400) is None
    assert rig.link.remote == remote  # an intruder never becomes the vehicle address


def test_other_component_and_foreign_ack_are_ignored(rig: Rig) -> None:
    camera = rig.make_peer(1, 100)
    camera.armed = True
    camera.heartbeat()
    s = rig.settle(lambda: rig.link.state.counters.other_component >= 1)
    assert not s.armed and s.heartbeats == 1
    rig.vehicle.mav.command_ack_send(400, m2.MAV_RESULT_ACCEPTED, 0, 0, 42, 190)  # for another GCS
    s = rig.settle(lambda: rig.link.state.counters.not_for_us == 1)
    assert s.ack(400) is None


def _v2_packet(msgid: int, payload: bytes, sysid: int = 1, compid: int = 1) -> bytes:
    header = struct.pack("<BBBBBBBHB", 0xFD, len(payload), 0, 0, 7, sysid, compid, msgid & 0xFFFF, msgid >> 16)
    return header + payload + b"\x00\x00"


def test_garbage_bad_crc_truncated_and_unknown_are_counted(rig: Rig) -> None:
    rng = np.random.default_rng(3)
    good = m2.MAVLink(None, 1, 1).heartbeat_encode(2, 12, 0, 0, 3).pack(m2.MAVLink(None, 1, 1))
    bad_crc = bytearray(good)
    bad_crc[-1] ^= 0x5A
    rig.inject(bytes([0x00, 0x11, 0x22, 0x33]))          # no MAVLink prefix at all
    rig.inject(bytes(bad_crc))                            # damaged in transit
    rig.inject(bytes(good[:7]))                           # cut short
    rig.inject(_v2_packet(0xABCDE, b"\x01\x02\x03"))      # id not in common.xml
    rig.inject(bytes(rng.integers(0, 256, 300, dtype=np.uint8)))  # noise
    rig.inject(b"")
    rig.vehicle.heartbeat()                               # and the link still works
    s = rig.settle(lambda: rig.link.state.heartbeats == 2)
    s = rig.drain()
    c = s.counters
    assert c.garbage >= 2 and c.bad_crc >= 1 and c.truncated >= 1 and c.unknown == 1, c
    assert s.heartbeats == 2 and s.system_status == m2.MAV_STATE_STANDBY


def test_telemetry_and_statustext(rig: Rig) -> None:
    v = rig.vehicle.mav
    rig.now_s = 4.0
    v.attitude_send(1000, 0.1, -0.2, 1.5, 0.01, 0.02, 0.03)
    v.attitude_quaternion_send(1001, 1.0, 0.0, 0.0, 0.0, 0.1, 0.2, 0.3)
    v.local_position_ned_send(1002, 1.0, 2.0, -1.5, 0.1, -0.1, 0.2)
    v.attitude_target_send(1003, 128, [math.nan] * 4, 0.5, -0.5, 0.25, 0.49)
    v.statustext_send(m2.MAV_SEVERITY_WARNING, b"Preflight Fail: baro")
    v.attitude_send(1004, math.nan, 0.0, 0.0, 0.0, 0.0, 0.0)  # dropped, counted
    s = rig.settle(lambda: rig.link.state.counters.non_finite == 1)
    assert s.attitude is not None and s.attitude.time_boot_ms == 1000
    assert (s.attitude.roll_rad, s.attitude.pitch_rad, s.attitude.yaw_rad) == pytest.approx((0.1, -0.2, 1.5))
    assert s.attitude.rates_frd_radps == pytest.approx((0.01, 0.02, 0.03))
    assert s.attitude_quaternion is not None and s.attitude_quaternion.q_wxyz == (1.0, 0.0, 0.0, 0.0)
    lp = s.local_position
    assert lp is not None and lp.position_ned_m == pytest.approx((1.0, 2.0, -1.5))
    assert lp.velocity_ned_mps == pytest.approx((0.1, -0.1, 0.2)) and lp.received_s == 4.0
    at = s.attitude_target
    assert at is not None and at.type_mask == 128 and at.thrust == pytest.approx(0.49)
    assert at.body_rates_frd_radps == pytest.approx((0.5, -0.5, 0.25))
    assert [(t.severity, t.text, t.received_s) for t in s.statustexts] == \
        [(m2.MAV_SEVERITY_WARNING, "Preflight Fail: baro", 4.0)]


def test_long_statustext_chunks_are_joined() -> None:
    for r in _make_rig("memory"):
        text = ("x" * 50) + ("y" * 50) + "end"
        for i in range(3):
            chunk = text[50 * i: 50 * (i + 1)].encode()
            r.vehicle.mav.statustext_send(m2.MAV_SEVERITY_INFO, chunk, id=7, chunk_seq=i)
        s = r.drain()
        assert [t.text for t in s.statustexts] == [text]


def test_snapshot_is_frozen() -> None:
    for r in _make_rig("memory"):
        s = r.link.state
        with pytest.raises(dataclasses.FrozenInstanceError):
            s.armed = True  # type: ignore[misc]
        with pytest.raises(TypeError):
            s.acks[400] = None  # type: ignore[index]
        before = r.link.state
        r.link.arm(now_s=1.0)
        r.drain()
        assert before.ack(400) is None and r.link.state.ack(400) is not None


def test_the_write_stamp_is_taken_at_the_sendto_before_the_tlog_write() -> None:
    """Frame-to-command latency ends at the return of the setpoint's sendto (CLOCK_REALTIME, as the
    kernel's receive stamps), not after the tlog has recorded the packet; unsent: no stamp."""
    events: list[tuple[str, int]] = []

    class StampedUdp(UdpTransport):
        def sendto(self, data: bytes, addr: Any) -> None:
            events.append(("sendto called", time.time_ns()))
            super().sendto(data, addr)
            events.append(("sendto returned", time.time_ns()))

    class RecordingTlog:
        def write(self, packet: bytes, t_s: float) -> None:
            events.append(("tlog write", time.time_ns()))
            time.sleep(0.002)  # a slow disk: must not count

    peer = UdpTransport(("127.0.0.1", 0))
    t = StampedUdp(("127.0.0.1", 0))
    link = MavlinkLink.from_transport(t, peer.address, SETTINGS, LINEAR, RecordingTlog(), owns_transport=True)
    try:
        for _ in range(20):
            events.clear()
            out = link.send_attitude_target(1.0, 9.81, (0.0, 0.1, 0.0))
            called, returned, logged = (ns for _, ns in events)
            assert [k for k, _ in events] == ["sendto called", "sendto returned", "tlog write"]
            assert out.sent and returned <= out.written_realtime_ns <= logged
    finally:
        link.close()
        peer.close()
    assert link.send_attitude_target(2.0, 9.81, (0.0, 0.0, 0.0)).written_realtime_ns is None  # closed: unsent


def test_no_vehicle_address_yet_means_unsent_not_crash() -> None:
    net = MemoryNetwork()
    g = net.endpoint()
    link = MavlinkLink.from_transport(g, None, SETTINGS, LINEAR, owns_transport=True)
    out = link.send_attitude_target(0.0, 9.81, (0.0, 0.0, 0.0))
    assert not out.sent and out.written_realtime_ns is None
    assert not link.send_heartbeat(0.0)
    assert link.state.counters.unsent == 2 and link.state.counters.sent == 0
    link.close()
    assert link.poll(1.0).heartbeats == 0


def test_request_message_interval_and_validation() -> None:
    for r in _make_rig("memory"):
        r.link.request_message_interval(m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION, 200.0, now_s=1.0)
        r.drain()
        cmd = r.vehicle.of_type("COMMAND_LONG")[-1]
        assert cmd.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL
        assert (cmd.param1, cmd.param2) == (float(m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION), 5000.0)
        with pytest.raises(ValueError):
            r.link.request_message_interval(31, math.nan)
        with pytest.raises(ValueError):
            r.link.poll(math.inf)


def test_from_config_uses_mavlink_section() -> None:
    cfg = config_from_mapping({"mavlink": {"target_system": 3, "source_system": 200, "heartbeat_timeout_s": 1.0},
                               "vehicle": {"thrust_map": {"kind": "quadratic", "a_full_mps2": 30.0}}})
    net = MemoryNetwork()
    g = net.endpoint()
    link = MavlinkLink.from_config(cfg, transport=g, remote=("127.0.0.1", 9), owns_transport=True)
    try:
        assert link.settings.target_system == 3 and link.settings.source_system == 200
        assert link.settings.heartbeat_timeout_s == 1.0
        assert link.thrust_map == ThrustMap("quadratic", 30.0)
        assert link.remote == ("127.0.0.1", 9)
    finally:
        link.close()
    net.endpoint(g.address).close()  # the owned endpoint was released by close()


def test_link_settings_validation() -> None:
    for bad in (dict(target_system=0), dict(source_component=256), dict(heartbeat_timeout_s=math.nan),
                dict(heartbeat_period_s=0.0), dict(max_reads_per_poll=0), dict(target_system=True)):
        with pytest.raises(ValueError):
            LinkSettings(**bad)


def test_tcp_url_is_a_stream_packets_may_span_reads() -> None:
    """tcp: URL: a packet split across two TCP segments is reassembled, not counted as truncated."""
    listener = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    listener.bind(("127.0.0.1", 0))
    listener.listen(1)
    link = MavlinkLink.from_url(f"tcp:127.0.0.1:{listener.getsockname()[1]}", SETTINGS, LINEAR)
    peer, _ = listener.accept()
    try:
        peer.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        enc = m2.MAVLink(None, 1, 1)
        hb = enc.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4, 129, 6 << 16, 4).pack(enc)
        peer.sendall(hb[:5])
        time.sleep(0.02)
        assert link.poll(1.0).heartbeats == 0
        peer.sendall(hb[5:] + enc.statustext_encode(6, b"split ok").pack(enc))
        deadline = time.monotonic() + 2.0
        while link.poll(1.1).statustexts_total < 1:
            assert time.monotonic() < deadline
            time.sleep(0.002)
        s = link.state
        assert s.heartbeats == 1 and s.armed and s.offboard and s.counters.truncated == 0
        assert s.statustexts[-1].text == "split ok"
        link.send_attitude_target(2.0, 10.0, (0.0, 0.0, 0.0))
        peer.settimeout(2.0)
        parser = m2.MAVLink(None)
        msgs: list[Any] = []
        while not msgs:
            msgs = parser.parse_buffer(peer.recv(4096)) or []
        assert msgs[0].get_type() == "SET_ATTITUDE_TARGET" and msgs[0].thrust == pytest.approx(0.5)
    finally:
        link.close()
        peer.close()
        listener.close()


# --------------------------------------------------------------------------- parameters

INT32, REAL32 = m2.MAV_PARAM_TYPE_INT32, m2.MAV_PARAM_TYPE_REAL32


def test_parameters_are_requested_by_name_and_px4_integers_decoded_bytewise(rig: Rig) -> None:
    rig.vehicle.params = {"COM_OBL_RC_ACT": (4, INT32), "MC_PITCHRATE_MAX": (220.0, REAL32), "NEG": (-1, INT32),
                          "QNAN_BITS": (2**31 - 1, INT32), "SMALL": (200, m2.MAV_PARAM_TYPE_UINT8)}
    rig.now_s = 5.0
    for name in rig.vehicle.params:
        assert rig.link.request_parameter(name)
    s = rig.settle(lambda: len(rig.link.state.parameters) == 5)
    got = {n: (p.value, p.param_type) for n, p in s.parameters.items()}
    assert got == {"COM_OBL_RC_ACT": (4, INT32), "MC_PITCHRATE_MAX": (220.0, REAL32), "NEG": (-1, INT32),
                   "QNAN_BITS": (2**31 - 1, INT32), "SMALL": (200, m2.MAV_PARAM_TYPE_UINT8)}
    assert isinstance(got["COM_OBL_RC_ACT"][0], int) and isinstance(got["MC_PITCHRATE_MAX"][0], float)
    p = s.parameters["MC_PITCHRATE_MAX"]  # 16 characters: no NUL on the wire
    assert (p.index, p.count, p.received_s) == (1, 5, 5.0)
    req = rig.vehicle.of_type("PARAM_REQUEST_READ")[0]
    assert (req.target_system, req.target_component, req.param_id, req.param_index) == (1, 1, "COM_OBL_RC_ACT", -1)
    with pytest.raises(ValueError, match="1 to 16"):
        rig.link.request_parameter("SEVENTEEN_CHARSXX")
    with pytest.raises(ValueError):
        rig.link.request_parameter("")


@contextlib.contextmanager
def memory_rig() -> Iterator[Rig]:
    yield from _make_rig("memory")


def _virtual_time(r: Rig) -> tuple[Callable[[], float], Callable[[float], None]]:
    """A clock that sleep() advances, the fake vehicle answering meanwhile."""
    def clock() -> float:
        return r.now_s

    def sleep(dt: float) -> None:
        r.now_s += dt
        r.vehicle.pump()
    return clock, sleep


def test_read_parameters_retries_and_reports_what_never_came() -> None:
    with memory_rig() as r:
        r.vehicle.params = {"A": (1, INT32), "B": (2.5, REAL32), "C": (3, INT32)}
        r.vehicle.ignore_param_requests = {"B": 1, "NOPE": 99}
        clock, sleep = _virtual_time(r)
        out = read_parameters(r.link, ["A", "B", "NOPE", "C", "A"], timeout_s=0.5, attempts=3, clock=clock,
                              sleep=sleep)
        assert out.heartbeat and out.attempts == 3 and out.missing == ("NOPE",)
        assert {n: p.value for n, p in out.values.items()} == {"A": 1, "B": 2.5, "C": 3}
        asked = [m.param_id for m in r.vehicle.of_type("PARAM_REQUEST_READ")]
        assert sorted(asked) == ["A", "B", "B", "C", "NOPE", "NOPE", "NOPE"]  # only what is missing, again
        assert 1.5 <= r.now_s < 1.6  # three rounds of 0.5 s (the last one waited out in full)
        assert r.vehicle.of_type("HEARTBEAT")  # our heartbeat went out meanwhile


def test_read_parameters_gives_up_on_a_silent_vehicle() -> None:
    link = MavlinkLink.from_transport(MemoryNetwork().endpoint(), None, SETTINGS, LINEAR)  # nobody there
    now = [0.0]

    def sleep(dt: float) -> None:
        now[0] += dt
    out = read_parameters(link, ["A", "B"], link_wait_s=2.0, clock=lambda: now[0], sleep=sleep)
    assert not out.heartbeat and out.missing == ("A", "B") and out.attempts == 0 and not out.values
    assert 2.0 <= now[0] < 2.02
    with pytest.raises(ValueError):
        read_parameters(link, ["A"], timeout_s=0.0, clock=lambda: now[0], sleep=sleep)
    with pytest.raises(ValueError, match="1 to 16"):
        read_parameters(link, ["NAME_OF_SEVENTEEN"], clock=lambda: now[0], sleep=sleep)
    link.close()


def test_a_px4_link_refuses_a_vehicle_turned_ardupilot_and_decodes_none_of_its_parameters() -> None:
    """(C-cast decoding on an ArduPilot link: tests/test_ardupilot_link.py.)"""
    with memory_rig() as r:
        r.vehicle.autopilot = m2.MAV_AUTOPILOT_ARDUPILOTMEGA
        r.vehicle.heartbeat()
        r.vehicle.send_param("ARMING_CHECK", 4, INT32)
        s = r.drain()
        assert "ARMING_CHECK" not in s.parameters and s.counters.bad_param == 1 and s.counters.wrong_autopilot == 1
        assert "MAV_AUTOPILOT_ARDUPILOTMEGA (3)" in r.link.autopilot_problem() and not r.link.arm()


class _Packets:
    def __init__(self) -> None:
        self.packets: list[bytes] = []

    def write(self, buf: bytes) -> None:
        self.packets.append(bytes(buf))


@pytest.mark.parametrize("signed", [False, True])
def test_the_lean_setpoint_packer_writes_pymavlink_s_bytes(signed: bool) -> None:
    """pack_v2 against pymavlink's own packing, from twin codecs in the same state: seeded setpoints
    (zero and negative fields, rate clipping to float32), heartbeats packed by pymavlink in between (one
    sequence, one signing timestamp), 600 packets (the sequence number wraps twice)."""
    from gcs.io.mavlink import pack_v2
    from gcs.io.signing import LinkSigning

    key = bytes(range(32))
    ours, theirs = m2.MAVLink(_Packets(), 255, 190), m2.MAVLink(_Packets(), 255, 190)
    if signed:
        clock = [1.7e9]
        for c in (ours, theirs):  # both clocks stand still: the timestamps advance by the packets only
            LinkSigning(key, link_id=3, clock=lambda: clock[0]).attach(c)
    rng = np.random.default_rng(21)
    sat = m2.MAVLink_set_attitude_target_message
    for k in range(600):
        if k % 7 == 3:
            for c in (ours, theirs):
                c.heartbeat_send(m2.MAV_TYPE_GCS, m2.MAV_AUTOPILOT_INVALID, 0, 0, m2.MAV_STATE_ACTIVE)
            continue
        t_ms = int(rng.integers(0, 1 << 32))
        rates = [float(x) for x in rng.normal(0.0, 3.0, 3)]
        if k % 11 == 0:
            rates = [0.0, -0.0, 1e-50]  # zeros, a negative zero and a float32 underflow
        thrust = float(rng.uniform(0.0, 1.0)) if k % 5 else 0.0
        sys_, comp = (1, 1) if k % 13 else (0, 0)
        ours.file.write(pack_v2(ours, sat.id, sat.crc_extra, sat.unpacker.pack(
            t_ms, 1.0, 0.0, 0.0, 0.0, *rates, thrust, sys_, comp, 128)))
        theirs.set_attitude_target_send(t_ms, sys_, comp, 128, [1.0, 0.0, 0.0, 0.0], *rates, thrust)
    assert ours.file.packets == theirs.file.packets
    assert (ours.seq, ours.total_packets_sent, ours.total_bytes_sent) == \
        (theirs.seq, theirs.total_packets_sent, theirs.total_bytes_sent)
    if signed:
        assert ours.signing.timestamp == theirs.signing.timestamp
        assert all(p[2] & m2.MAVLINK_IFLAG_SIGNED for p in ours.file.packets)
    # and pymavlink reads them back
    reader = m2.MAVLink(None, 1, 1)
    if signed:
        LinkSigning(key, clock=lambda: clock[0]).attach(reader)
    got = [reader.parse_char(p) for p in ours.file.packets]
    assert [g.get_type() for g in got].count("SET_ATTITUDE_TARGET") == 600 - 86


def test_the_link_sends_the_setpoint_pymavlink_would_send() -> None:
    """send_attitude_target's packet equals pymavlink's set_attitude_target_encode of the same values."""
    for r in _make_rig("memory"):
        twin = m2.MAVLink(_Packets(), SETTINGS.source_system, SETTINGS.source_component)
        sent: list[bytes] = []
        r.link._wire.write = lambda buf, _w=r.link._wire.write: (sent.append(bytes(buf)), _w(buf))[1]
        for k in range(300):
            twin.seq = r.link._codec.seq
            out = r.link.send_attitude_target(1.0 + 0.005 * k, 9.0 + 0.01 * k, (0.3 * math.sin(k), -0.2, 0.01 * k))
            twin.send(twin.set_attitude_target_encode(out.time_boot_ms, 1, 1, 128, [1.0, 0.0, 0.0, 0.0],
                                                      *out.body_rates_frd_radps, out.throttle))
            assert sent[-1] == twin.file.packets[-1]
