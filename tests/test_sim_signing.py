"""The simulated PX4 with a signing key, over real loopback UDP: a pymavlink GCS that signs with pymavlink's
own signing flies it; unsigned, wrongly signed, replayed and stale packets from an attacker's socket do nothing
and are counted and logged."""

from __future__ import annotations

import logging
import secrets
import socket
import time

import pytest

from gcs.harness.loopback import LoopbackRig as Rig  # noqa: E402  (sets MAVLINK20 before pymavlink is imported)
from pymavlink.dialects.v20 import common as mav2

from gcs.io import signing as sg
from support.signing import KEY, PacketSink, write_key

ARM, DISARM, SET_MODE = 400, 400, 176



class Attacker:
    """Another host on the network: its own socket, GCS ids 255/190, optionally its own signing."""

    def __init__(self, target, key: bytes | None = None, clock=time.time) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.target = target
        self.mav = mav2.MAVLink(PacketSink(), 255, 190)
        if key is not None:
            sg.LinkSigning(key, clock=clock).attach(self.mav)

    @property
    def address(self):
        return self.sock.getsockname()

    def send(self, packet: bytes) -> None:
        self.sock.sendto(packet, self.target)

    def setpoint(self, rates_frd=(6.0, 0.0, 0.0), thrust: float = 0.0) -> bytes:
        self.mav.set_attitude_target_send(0, 1, 1, 128, [1.0, 0.0, 0.0, 0.0], *rates_frd, thrust)
        self.send(self.mav.file.packets[-1])
        return self.mav.file.packets[-1]

    def command(self, cmd: int, *params: float) -> bytes:
        p = list(params) + [0.0] * (7 - len(params))
        self.mav.command_long_send(1, 1, cmd, 0, *p)
        self.send(self.mav.file.packets[-1])
        return self.mav.file.packets[-1]

    def heartbeat(self) -> None:
        self.mav.heartbeat_send(mav2.MAV_TYPE_GCS, mav2.MAV_AUTOPILOT_INVALID, 0, 0, 4)
        self.send(self.mav.file.packets[-1])

    def received(self) -> int:
        n = 0
        while True:
            try:
                self.sock.recv(4096)
            except BlockingIOError:
                return n
            n += 1

    def close(self) -> None:
        self.sock.close()


def _signed_rig(tmp_path, **link) -> Rig:
    link = dict(signing_key_file=write_key(tmp_path / "key"), **link)
    r = Rig({"sim": {"link": link}})
    r.gcs.setup_signing(KEY, sign_outgoing=True, link_id=0)
    return r


@pytest.fixture
def rig(tmp_path):
    r = _signed_rig(tmp_path)
    yield r
    r.close()


@pytest.fixture
def attacker(rig):
    a = Attacker(rig.world.mavlink_address)
    yield a
    a.close()


def _hovering(rig) -> None:
    rig.go_offboard_and_arm()
    rig.hover_at()
    rig.stream(0.2)


def test_the_vehicle_signs_what_it_sends(rig):
    rig.msgs.clear()  # what came before setup_signing was parsed without the key
    rig.step(1.1)
    got = [m for _, m in rig.msgs]
    assert len(got) > 100 and all(m.get_signed() for m in got)  # verified by pymavlink's own check
    assert {m.get_type() for m in got} >= {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED"}
    assert rig.world.link.signing.timestamp >= sg.timestamp_now() - 10


def test_spoofed_unsigned_setpoints_and_commands_are_ignored(rig, attacker, caplog):
    _hovering(rig)
    ap, link = rig.world.autopilot, rig.world.link
    with caplog.at_level(logging.WARNING, logger="sim_bridge.vehicle_link"):
        for _ in range(50):  # 1 s of spoofed full-roll, zero-thrust setpoints at 50 Hz, beside the real stream
            rig.setpoint()
            attacker.setpoint(rates_frd=(6.0, 0.0, 0.0), thrust=0.0)  # after the real one: it would win
            rig.step(0.02)
            assert ap.setpoint.throttle == pytest.approx(rig.world.params.hover_throttle, rel=1e-6)
            assert max(abs(x) for x in ap.setpoint.rates_flu_radps) < 1e-6
        attacker.command(DISARM, 0, 21196)  # a forced disarm in flight
        attacker.command(SET_MODE, 1, 1)  # to manual
        rig.stream(0.2)
    assert ap.armed and ap.mode.name == "OFFBOARD"
    s = rig.world.vehicle
    assert abs(s.position_m[2] - 1.5) < 0.02 and max(abs(x) for x in s.rates_flu_radps) < 0.05
    c = link.signing.counters
    assert c.rejected_unsigned == 52 and c.rejected == 52 and link.counters.signature_rejected == 52
    assert link.counters.garbage_dropped == 0
    assert attacker.received() == 0  # no ACK and no telemetry went to the spoofer
    last = link.rejections[-1]
    assert (last.reason, last.msg_name, last.src_system, last.address) == ("unsigned", "COMMAND_LONG", 255,
                                                                          attacker.address)
    logged = [r.getMessage() for r in caplog.records]
    assert any("rejected unsigned SET_ATTITUDE_TARGET from system 255" in m for m in logged)
    assert 1 <= len(logged) <= 4  # the first rejection, then at most one summary line a second


def test_wrongly_signed_commands_are_rejected(rig):
    _hovering(rig)
    other = Attacker(rig.world.mavlink_address, key=secrets.token_bytes(32))
    try:
        other.command(DISARM, 0, 21196)
        other.setpoint()
        rig.stream(0.1)
    finally:
        other.close()
    assert rig.world.autopilot.armed
    assert rig.world.link.signing.counters.rejected_bad_signature == 2


def test_a_replayed_signed_command_is_rejected(rig, attacker):
    rig.stream(1.0)
    assert rig.command(SET_MODE, 1, 6).result == 0
    arm = rig.gcs.mav.command_long_encode(1, 1, ARM, 0, 1, 0, 0, 0, 0, 0, 0).pack(rig.gcs.mav)  # signed
    rig.gcs.write(arm)
    rig.stream(0.1)
    assert rig.world.autopilot.armed
    assert rig.command(DISARM, 0).result == 0 and not rig.world.autopilot.armed
    attacker.send(arm)  # the captured, validly signed ARM, sent again
    rig.stream(0.1)
    assert not rig.world.autopilot.armed
    assert rig.world.link.signing.counters.rejected_replay == 1
    assert rig.command(ARM, 1).result == 0 and rig.world.autopilot.armed  # a fresh signed ARM still works


def test_a_signed_packet_recorded_two_minutes_ago_is_refused_by_a_fresh_vehicle(rig):
    rig.stream(1.0)
    assert rig.command(SET_MODE, 1, 6).result == 0
    old = Attacker(rig.world.mavlink_address, key=KEY, clock=lambda: time.time() - 120.0)
    try:
        old.mav.srcSystem = 77  # a stream the vehicle has not heard
        old.command(ARM, 1)
        rig.stream(0.1)
    finally:
        old.close()
    assert not rig.world.autopilot.armed
    assert rig.world.link.signing.counters.rejected_old_timestamp == 1


def test_an_unsigned_heartbeat_is_allowed_but_does_not_take_the_telemetry(rig, attacker):
    peer = rig.world.link.peer
    attacker.heartbeat()
    rig.step(0.1)
    assert rig.world.link.signing.counters.accepted_unsigned == 1
    assert rig.world.link.peer == peer and attacker.received() == 0


def test_without_signing_the_same_spoofs_take_effect():
    """The control: what the signed vehicle refused, an unsigned one obeys."""
    r = Rig()
    a = Attacker(r.world.mavlink_address)
    try:
        r.go_offboard_and_arm()
        r.hover_at()
        a.setpoint(rates_frd=(6.0, 0.0, 0.0), thrust=0.0)
        r.step(0.02)
        assert r.world.autopilot.setpoint.throttle == 0.0
        a.heartbeat()
        r.step(0.02)
        assert r.world.link.peer == a.address
    finally:
        a.close()
        r.close()


def test_an_empty_allowlist_refuses_unsigned_heartbeats(tmp_path):
    r = _signed_rig(tmp_path, signing_accept_unsigned=[])
    a = Attacker(r.world.mavlink_address)
    try:
        a.heartbeat()
        r.step(0.05)
        assert r.world.link.signing.counters.rejected_unsigned == 1
    finally:
        a.close()
        r.close()
