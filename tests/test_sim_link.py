"""The simulated PX4 over real loopback UDP with pymavlink as the GCS (virtual clock)."""

from __future__ import annotations

import socket

import numpy as np
import pytest

from sim_rig import Rig  # noqa: E402  (sets MAVLINK20 before pymavlink is imported)
from pymavlink.dialects.v20 import common as mav2

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
NAN = float("nan")


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def main_mode(hb) -> int:
    return (hb.custom_mode >> 16) & 0xFF


def test_heartbeat_identifies_a_px4_quadrotor(rig):
    rig.step(1.1)
    hbs = rig.of_type("HEARTBEAT")
    assert 1 <= len(hbs) <= 3
    hb = hbs[-1]
    assert hb.type == mav2.MAV_TYPE_QUADROTOR and hb.autopilot == mav2.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert main_mode(hb) == 1
    assert rig.gcs.WIRE_PROTOCOL_VERSION == "2.0"


def test_telemetry_rates(rig):
    t0 = rig.world.t_s
    rig.step(1.0)
    count = {k: len(rig.of_type(k, t0)) for k in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                                  "ATTITUDE_TARGET")}
    assert 98 <= count["ATTITUDE"] <= 102 and 98 <= count["ATTITUDE_QUATERNION"] <= 102
    assert 49 <= count["LOCAL_POSITION_NED"] <= 52 and 49 <= count["ATTITUDE_TARGET"] <= 52


def test_arming_and_mode_changes_with_acks_and_refusals(rig):
    # Offboard without setpoints: refused, and the reason is said.
    ack = rig.command(176, 1, 6)
    assert ack.result == TEMP_REJECTED
    assert any("Offboard refused" in t for t in rig.texts())
    # Arming outside offboard: denied.
    assert rig.command(400, 1).result == DENIED
    # Half a second of setpoints is not enough ...
    rig.stream(0.5)
    assert rig.command(176, 1, 6).result == TEMP_REJECTED
    # ... one second at 50 Hz is.
    rig.stream(1.0)
    ack = rig.command(176, 1, 6, NAN, NAN, NAN, NAN, NAN)  # NaN in unused params, as real GCSs send
    assert ack.result == ACCEPTED and ack.target_system == 255 and ack.target_component == 190
    rig.stream(1.0)
    assert main_mode(rig.last("HEARTBEAT")) == 6
    ack = rig.command(400, 1, NAN, NAN, NAN, NAN, NAN, NAN)
    assert ack.result == ACCEPTED
    rig.stream(1.0)
    assert rig.last("HEARTBEAT").base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    assert rig.world.autopilot.armed
    # A NaN in a used parameter is refused, and said.
    assert rig.command(176, 1, NAN).result == DENIED
    assert any("NaN" in t for t in rig.texts())
    assert rig.command(400, NAN).result == DENIED
    # Unknown commands are UNSUPPORTED (NaN params or not).
    assert rig.command(512, NAN, NAN).result == UNSUPPORTED
    assert rig.command(31000).result == UNSUPPORTED
    # Another system's commands are ignored: no ACK, no effect.
    assert rig.command(400, 0, target=7) is None and rig.world.autopilot.armed
    # Disarm on the floor is fine (hover throttle as float32 lifts it by well under a millimetre).
    assert rig.world.vehicle.position_m[2] < 1e-3
    assert rig.command(400, 0).result == ACCEPTED
    assert not rig.world.autopilot.armed


def test_disarm_in_flight_needs_force(rig):
    rig.go_offboard_and_arm()
    rig.hover_at()
    rig.stream(0.1)
    assert rig.command(400, 0).result == DENIED
    assert rig.command(400, 0, 21196).result == ACCEPTED


def test_setpoints_with_other_masks_or_nan_are_refused_with_a_reason(rig):
    rig.go_offboard_and_arm()
    n0 = rig.world.link.counters.setpoints_refused
    rig.setpoint(type_mask=7)
    rig.step(0.01)
    rig.setpoint(thrust=NAN)
    rig.step(0.01)
    rig.setpoint(rates_frd=(NAN, 0.0, 0.0))
    rig.step(0.01)
    assert rig.world.link.counters.setpoints_refused == n0 + 3
    texts = rig.texts()
    assert any("type_mask 7" in t and "128" in t for t in texts)
    assert any("NaN" in t for t in texts)
    # Setpoints for another system do not feed the stream.
    before = rig.world.autopilot.last_setpoint_s
    rig.setpoint(target=9)
    rig.step(0.01)
    assert rig.world.autopilot.last_setpoint_s == before


def test_attitude_target_echoes_the_accepted_setpoint(rig):
    rig.go_offboard_and_arm()
    rig.stream(0.1, rates_frd=(0.1, -0.2, 0.3), thrust=0.45)
    tgt = rig.last("ATTITUDE_TARGET")
    assert tgt.type_mask == 128
    assert (tgt.body_roll_rate, tgt.body_pitch_rate, tgt.body_yaw_rate) == pytest.approx((0.1, -0.2, 0.3), abs=1e-6)
    assert tgt.thrust == pytest.approx(0.45)


def test_offboard_loss_failsafe_levels_descends_lands_and_disarms(rig):
    rig.go_offboard_and_arm()
    rig.hover_at((0.5, 0.0, 1.5))
    rig.stream(0.5, rates_frd=(0.4, 0.0, 0.0))  # leave it tilted and drifting
    t_last = rig.world.t_s
    rig.step(0.45)
    assert rig.world.autopilot.mode.name == "OFFBOARD"
    rig.step(0.1)
    assert rig.world.autopilot.mode.name == "AUTO_LAND"
    assert any(t.startswith("Failsafe") for t in rig.texts(t_last))
    rig.step(1.1)
    hb = rig.last("HEARTBEAT")
    assert main_mode(hb) == 4 and (hb.custom_mode >> 24) == 6  # AUTO.LAND
    # Levelled within a second, descending slowly.
    att = rig.last("ATTITUDE")
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05
    zs = [(t, m.z, m.vz) for t, m in rig.msgs if m.get_type() == "LOCAL_POSITION_NED" and t > t_last + 1.5]
    assert all(0.0 <= vz < 0.8 for _, _, vz in zs)  # NED: down is positive
    rig.step(5.0)
    assert rig.world.vehicle.on_floor and not rig.world.autopilot.armed
    assert any("disarmed" in t for t in rig.texts())


def test_hover_at_true_hover_throttle_stays_within_a_millimetre(rig):
    rig.go_offboard_and_arm()
    rig.hover_at((0.0, 0.0, 1.5))
    t0 = rig.world.t_s
    worst = 0.0
    for _ in range(100):  # 2 s at 50 Hz
        rig.setpoint()
        rig.step(0.02)
        worst = max(worst, float(np.linalg.norm(rig.world.vehicle.position_m - [0.0, 0.0, 1.5])))
    assert worst < 1e-3
    pos = rig.of_type("LOCAL_POSITION_NED", t0 + 1e-6)
    assert len(pos) >= 95
    assert all(abs(m.x) < 1e-3 and abs(m.y) < 1e-3 and abs(m.z + 1.5) < 1e-3 for m in pos)


def test_free_fall_at_zero_thrust(rig):
    rig.go_offboard_and_arm()
    rig.hover_at((0.0, 0.0, 3.0))
    rig.stream(0.5, thrust=0.0)
    # latency 10 ms + thrust lag 20 ms: close to g t^2 / 2 from about 30 ms on
    z = rig.world.vehicle.position_m[2]
    assert 3.0 - 0.5 * 9.81 * 0.5 ** 2 < z < 3.0 - 0.5 * 9.81 * 0.45 ** 2
    m = rig.last("LOCAL_POSITION_NED")
    assert m.vz > 4.0  # NED: falling = positive down


# Rate steps in FRD, one axis at a time. Expected signs (arena: x north, y west, z up;
# Motive Y-up: mocap = (x, z, -y) of arena):
#  roll +p  -> right side down: ATTITUDE.roll > 0, moves east  (NED y +, arena y -, mocap z +)
#  pitch +q -> nose up:         ATTITUDE.pitch > 0, moves south (NED x -, arena x -, mocap x -)
#  yaw +r   -> nose right:      ATTITUDE.yaw > 0 (towards east), no translation
@pytest.mark.parametrize("axis", ["roll", "pitch", "yaw"])
def test_rate_step_gives_attitude_and_motion_with_the_right_signs(axis):
    from gcs.io import frames

    r = Rig(mocap=True)
    try:
        r.go_offboard_and_arm()
        r.hover_at((0.0, 0.0, 1.5))
        r.stream(0.3)  # mocap client handshake done meanwhile
        assert r.frames, "no NatNet frames"
        p0_mocap = np.array(r.frames[-1].body("vehicle").position_m)
        rates = {"roll": (0.5, 0, 0), "pitch": (0, 0.5, 0), "yaw": (0, 0, 0.5)}[axis]
        r.stream(0.2, rates_frd=rates)
        r.stream(0.3)  # rates back to zero; angle = 0.5 rad/s * 0.2 s
        att = r.last("ATTITUDE")
        angle = {"roll": att.roll, "pitch": att.pitch, "yaw": att.yaw}[axis]
        assert angle == pytest.approx(0.1, abs=0.005)
        others = [a for k, a in (("roll", att.roll), ("pitch", att.pitch), ("yaw", att.yaw)) if k != axis]
        assert all(abs(a) < 1e-6 for a in others)
        q = r.last("ATTITUDE_QUATERNION")
        R_ned = frames.matrix_from_quat_wxyz([q.q1, q.q2, q.q3, q.q4])
        assert frames.euler_rpy_from_matrix(R_ned)[{"roll": 0, "pitch": 1, "yaw": 2}[axis]] == pytest.approx(angle, abs=1e-5)
        pos = r.last("LOCAL_POSITION_NED")
        body = r.frames[-1].body("vehicle")
        d_mocap = np.array(body.position_m) - p0_mocap
        R_mocap = frames.R_arena_flu_from_mocap_quat(body.orientation_xyzw)
        if axis == "roll":
            assert pos.y > 0.02 and abs(pos.x) < 1e-6
            assert d_mocap[2] > 0.02 and abs(d_mocap[0]) < 1e-6
            assert r.world.vehicle.position_m[1] < -0.02
        elif axis == "pitch":
            assert pos.x < -0.02 and abs(pos.y) < 1e-6
            assert d_mocap[0] < -0.02 and abs(d_mocap[2]) < 1e-6
        else:
            assert abs(pos.x) < 1e-6 and abs(pos.y) < 1e-6 and np.linalg.norm(d_mocap) < 1e-4
            assert frames.yaw_of_R_arena_flu(R_mocap) == pytest.approx(-0.1, abs=0.005)  # arena yaw: x towards y (west)
        # the mocap attitude is the true one
        assert np.allclose(R_mocap, r.world.vehicle.R_arena_flu, atol=1e-6)
    finally:
        r.close()


def test_garbage_datagrams_are_counted_and_survived(rig):
    addr = rig.world.mavlink_address
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        rng = np.random.default_rng(0)
        good = mav2.MAVLink(None, srcSystem=255, srcComponent=190).command_long_encode(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
        frame = good.pack(mav2.MAVLink(None, srcSystem=255, srcComponent=190))
        bad_crc = bytearray(frame)
        bad_crc[-1] ^= 0xFF
        payloads = [bytes(rng.integers(0, 256, 40, dtype=np.uint8)) for _ in range(20)]
        payloads += [frame[:7], frame[:-3], bytes(bad_crc), b"\xfd" * 3, b"", b"\x00" * 5000]
        for p in payloads:
            s.sendto(p, addr)
        rig.step(0.05)
        c = rig.world.link.counters
        assert c.datagrams_received >= len(payloads)
        assert c.oversized_dropped == 1
        assert c.truncated_dropped >= 2
        assert c.garbage_dropped >= 20
        # still alive and answering
        assert rig.command(400, 1).result == DENIED
        rig.step(1.0)
        assert len(rig.of_type("HEARTBEAT")) >= 2
    finally:
        s.close()


def test_replies_go_to_whoever_sends_commands(rig):
    """A second GCS on another port gets its own ACK (PX4 answers the sender)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", 0))
        s.setblocking(False)
        enc = mav2.MAVLink(None, srcSystem=250, srcComponent=1)
        s.sendto(enc.command_long_encode(1, 1, 31000, 0, 0, 0, 0, 0, 0, 0, 0).pack(enc), rig.world.mavlink_address)
        rig.step(0.01)
        dec = mav2.MAVLink(None)
        got = []
        while True:
            try:
                data = s.recv(4096)
            except BlockingIOError:
                break
            got += dec.parse_buffer(data) or []
        acks = [m for m in got if m.get_type() == "COMMAND_ACK"]
        assert acks and acks[0].result == UNSUPPORTED and acks[0].target_system == 250
    finally:
        s.close()
