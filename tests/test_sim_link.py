"""The simulated PX4 over real loopback UDP with pymavlink as the GCS (virtual clock).

Modes, arming in both orders, offboard entry as PX4's code has it, auto-disarm,
offboard-loss failsafes, the PARAM protocol and AUTOPILOT_VERSION, as PX4 behaves.
"""

from __future__ import annotations

import socket
import struct

import numpy as np
import pytest

from gcs.harness.loopback import LoopbackRig as Rig, merge  # noqa: E402  (sets MAVLINK20 before pymavlink is imported)
from pymavlink.dialects.v20 import common as mav2

ACCEPTED, TEMP_REJECTED, DENIED, UNSUPPORTED = 0, 1, 2, 3
NAN = float("nan")


#: For tests that fly many simulated seconds: 250 Hz physics, fewer mocap frames and telemetry (the
#: physics and frame encoding dominate the run time).
FAST = {"sim": {"vehicle": {"physics_rate_hz": 250.0}, "mocap": {"rate_hz": 20.0},
                "link": {"attitude_rate_hz": 25.0, "position_rate_hz": 25.0, "target_rate_hz": 10.0}}}


#: The timings below are written for COM_OF_LOSS_T 0.5 s (the simulator's default is 0.1 s).
LOSS_T = {"com_of_loss_t_s": 0.5}


def fast_rig(autopilot: dict | None = None) -> Rig:
    return Rig(merge(FAST, {"sim": {"autopilot": {**LOSS_T, **(autopilot or {})}}}))


@pytest.fixture
def rig():
    r = Rig({"sim": {"autopilot": LOSS_T}})
    yield r
    r.close()


@pytest.fixture
def fast():
    r = fast_rig()
    yield r
    r.close()


def main_mode(hb) -> int:
    return (hb.custom_mode >> 16) & 0xFF


def sub_mode(hb) -> int:
    return (hb.custom_mode >> 24) & 0xFF


HOLD, OFFBOARD, LAND, RTL = (4, 3), (6, 0), (4, 6), (4, 5)


def modes(hb) -> tuple[int, int]:
    return main_mode(hb), sub_mode(hb)


def armed(hb) -> bool:
    return bool(hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED)


def test_heartbeat_identifies_a_px4_quadrotor(rig):
    rig.step(1.1)
    hbs = rig.of_type("HEARTBEAT")
    assert 1 <= len(hbs) <= 3
    hb = hbs[-1]
    assert hb.type == mav2.MAV_TYPE_QUADROTOR and hb.autopilot == mav2.MAV_AUTOPILOT_PX4
    assert hb.base_mode & mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    assert not hb.base_mode & mav2.MAV_MODE_FLAG_SAFETY_ARMED
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == 1
    assert modes(hb) == HOLD  # boots disarmed in Hold (AUTO.LOITER), PX4's COM_FLTMODE_BOOT default
    assert hb.system_status == mav2.MAV_STATE_STANDBY
    assert rig.gcs.WIRE_PROTOCOL_VERSION == "2.0"


def test_telemetry_rates(rig):
    t0 = rig.world.t_s
    rig.step(1.0)
    count = {k: len(rig.of_type(k, t0)) for k in ("ATTITUDE", "ATTITUDE_QUATERNION", "LOCAL_POSITION_NED",
                                                  "ATTITUDE_TARGET")}
    assert 98 <= count["ATTITUDE"] <= 102 and 98 <= count["ATTITUDE_QUATERNION"] <= 102
    assert 49 <= count["LOCAL_POSITION_NED"] <= 52 and 49 <= count["ATTITUDE_TARGET"] <= 52


def test_offboard_then_arm_with_acks_and_refusals(rig):
    # Disarmed, PX4 takes every mode change (UserModeIntention::change), offboard with no setpoint yet included;
    # NaN in unused params, as MAVSDK sends them.
    ack = rig.command(176, 1, 6, NAN, NAN, NAN, NAN, NAN, keep_streaming=False)
    assert ack.result == ACCEPTED and ack.target_system == 255 and ack.target_component == 190
    rig.step(1.0)
    assert modes(rig.last("HEARTBEAT")) == OFFBOARD and not armed(rig.last("HEARTBEAT"))
    # Arming there waits for the offboard signal, and says so ...
    assert rig.command(400, 1, keep_streaming=False).result == TEMP_REJECTED
    assert any("no offboard signal" in t for t in rig.texts())
    # ... which one setpoint younger than COM_OF_LOSS_T is: no count or rate of setpoints.
    rig.setpoint()
    rig.step(0.4)
    ack = rig.command(400, 1, NAN, NAN, NAN, NAN, NAN, NAN, keep_streaming=False)
    assert ack.result == ACCEPTED
    rig.stream(1.0)
    assert armed(rig.last("HEARTBEAT")) and rig.last("HEARTBEAT").system_status == mav2.MAV_STATE_ACTIVE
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


def test_arm_in_hold_then_offboard_flies(rig):
    """MAVSDK's order: arm on the ground in Hold (motors idle), stream, switch to offboard, climb."""
    assert rig.command(400, 1).result == ACCEPTED
    rig.step(1.0)
    hb = rig.last("HEARTBEAT")
    assert armed(hb) and modes(hb) == HOLD
    assert rig.world.vehicle.on_floor  # Hold on the ground does not take off
    climb = rig.world.params.hover_throttle * 1.3
    rig.stream(1.0, thrust=0.0)
    assert rig.command(176, 1 | mav2.MAV_MODE_FLAG_SAFETY_ARMED, 6).result == ACCEPTED  # MAVSDK adds the armed flag
    rig.stream(1.0, thrust=climb)
    assert modes(rig.last("HEARTBEAT")) == OFFBOARD and rig.world.autopilot.armed
    assert rig.world.vehicle.position_m[2] > 0.3


@pytest.mark.parametrize("loss_t", [0.5, 0.2])
def test_armed_offboard_needs_one_setpoint_younger_than_com_of_loss_t(loss_t):
    """PX4's code (OffboardChecks::checkAndReport, then canRun): armed, offboard is entered while the newest
    setpoint is younger than COM_OF_LOSS_T, whatever came before it; not on the documented second of setpoints."""
    r = Rig({"sim": {"autopilot": {"com_of_loss_t_s": loss_t}}})
    try:
        assert r.command(400, 1, keep_streaming=False).result == ACCEPTED  # in Hold, on the ground
        t0 = r.world.t_s
        assert r.command(176, 1, 6, keep_streaming=False).result == TEMP_REJECTED  # no setpoint ever
        assert any("Offboard refused" in t and "COM_OF_LOSS_T" in t for t in r.texts(t0))
        r.setpoint()
        r.step(loss_t + 0.06)  # one setpoint, now older than COM_OF_LOSS_T
        assert r.command(176, 1, 6, keep_streaming=False).result == TEMP_REJECTED
        r.setpoint()
        r.step(loss_t - 0.06)  # one setpoint, younger than COM_OF_LOSS_T
        assert r.command(176, 1, 6, keep_streaming=False).result == ACCEPTED
        assert r.world.autopilot.mode.name == "OFFBOARD" and r.world.autopilot.armed
    finally:
        r.close()


def test_arming_refused_where_px4_refuses_it(rig):
    # Land and Return need the vehicle armed; Manual can be selected on the ground but not armed (no RC).
    assert rig.command(21).result == DENIED and rig.command(20).result == DENIED
    assert rig.command(176, 1, 4, 6).result == DENIED
    assert rig.command(176, 1, 1).result == ACCEPTED
    rig.step(1.0)
    assert main_mode(rig.last("HEARTBEAT")) == 1
    assert rig.command(400, 1).result == DENIED
    assert any("no manual control" in t for t in rig.texts())
    assert rig.command(176, 1, 3).result == DENIED  # POSCTL: not simulated, said so
    # Offboard stays selected while disarmed when the setpoints stop; arming then waits for them.
    rig.stream(1.0)
    assert rig.command(176, 1, 6).result == ACCEPTED
    rig.step(1.0)
    assert modes(rig.last("HEARTBEAT")) == OFFBOARD
    assert rig.command(400, 1, wait_s=0.02, keep_streaming=False).result == TEMP_REJECTED
    assert any("no offboard signal" in t for t in rig.texts())
    rig.stream(0.1)
    assert rig.command(400, 1).result == ACCEPTED
    # Hold is accepted armed, and again Offboard (the stream still runs).
    assert rig.command(176, 1, 4, 3).result == ACCEPTED
    rig.stream(1.0)
    assert modes(rig.last("HEARTBEAT")) == HOLD and armed(rig.last("HEARTBEAT"))
    assert rig.command(176, 1, 6).result == ACCEPTED


def test_auto_disarm_when_no_takeoff_follows(fast):
    assert fast.command(400, 1).result == ACCEPTED
    t_armed = fast.world.t_s
    fast.step(9.8)
    assert fast.world.autopilot.armed  # COM_DISARM_PRFLT = 10 s
    fast.step(0.4)
    assert not fast.world.autopilot.armed
    assert any("auto preflight disarming" in t for t in fast.texts(t_armed))


def test_auto_disarm_time_is_the_parameter_and_can_be_disabled():
    r = fast_rig({"com_disarm_prflt_s": -1.0})
    try:
        assert r.command(400, 1).result == ACCEPTED
        r.step(12.0)
        assert r.world.autopilot.armed
        # PARAM_SET acts at once: 2 s from arming.
        assert r.param_set("COM_DISARM_PRFLT", 2.0, mav2.MAV_PARAM_TYPE_REAL32).param_value == 2.0
        assert r.command(400, 0).result == ACCEPTED and r.command(400, 1).result == ACCEPTED
        r.step(1.9)
        assert r.world.autopilot.armed
        r.step(0.2)
        assert not r.world.autopilot.armed
    finally:
        r.close()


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


def _lose_offboard_while_drifting(r: Rig) -> float:
    """Armed in offboard, hovering at (0.5, 0, 1.5), left tilted and drifting; then the setpoints stop."""
    r.go_offboard_and_arm()
    r.hover_at((0.5, 0.0, 1.5))
    r.stream(0.5, rates_frd=(0.4, 0.0, 0.0))
    return r.world.t_s


def _horizontal_speed(r: Rig) -> float:
    return float(np.linalg.norm(r.world.vehicle.velocity_mps[:2]))


def test_offboard_loss_lands_holding_position_then_disarms(fast):
    """COM_OBL_RC_ACT = 4 (Land): level, stop drifting, descend at 0.5 m/s, disarm COM_DISARM_LAND after touch-down."""
    rig = fast
    t_last = _lose_offboard_while_drifting(rig)
    rig.step(0.45)
    assert rig.world.autopilot.mode.name == "OFFBOARD"  # COM_OF_LOSS_T = 0.5 s
    rig.step(0.1)
    assert rig.world.autopilot.mode.name == "LAND"
    assert any(t.startswith("Failsafe") and "land" in t for t in rig.texts(t_last))
    p_fs = rig.world.vehicle.position_m.copy()
    rig.step(1.0)
    hb = rig.last("HEARTBEAT")
    assert modes(hb) == LAND and armed(hb) and hb.system_status == mav2.MAV_STATE_CRITICAL
    rig.step(1.0)  # 2 s into the landing: level, descending at the land speed
    att = rig.last("ATTITUDE")
    assert abs(att.roll) < 0.05 and abs(att.pitch) < 0.05
    vz = [m.vz for t, m in rig.msgs if m.get_type() == "LOCAL_POSITION_NED" and t > rig.world.t_s - 0.3]
    assert vz and all(0.45 < x < 0.55 for x in vz)  # NED: down at 0.5 m/s
    t_down = None
    for _ in range(80):
        rig.step(0.1)
        if rig.world.vehicle.on_floor and t_down is None:
            t_down = rig.world.t_s
            # It was drifting at 1.8 m/s: a descent without position hold would land metres away.
            assert np.linalg.norm(rig.world.vehicle.position_m[:2] - p_fs[:2]) < 0.5
        if not rig.world.autopilot.armed:
            break
    assert t_down is not None and not rig.world.autopilot.armed
    assert 1.9 < rig.world.t_s - t_down < 2.3  # COM_DISARM_LAND = 2 s
    assert any("disarmed" in t for t in rig.texts())
    rig.step(1.1)
    assert modes(rig.last("HEARTBEAT")) == OFFBOARD  # the failsafe clears on disarm: the intent was offboard


def test_offboard_failsafe_clears_when_setpoints_return(rig):
    _lose_offboard_while_drifting(rig)
    rig.step(0.6)
    assert rig.world.autopilot.mode.name == "LAND"
    rig.hover_at((0.5, 0.0, 1.5))
    rig.stream(0.1)
    assert rig.world.autopilot.mode.name == "OFFBOARD"
    assert any("offboard again" in t for t in rig.texts())


def test_offboard_loss_hold_holds_the_position():
    r = fast_rig({"com_obl_rc_act": 5})
    try:
        _lose_offboard_while_drifting(r)
        r.step(0.6)
        assert r.world.autopilot.mode.name == "HOLD"
        p_fs = r.world.vehicle.position_m.copy()
        r.step(6.0)
        assert modes(r.last("HEARTBEAT")) == HOLD and r.world.autopilot.armed
        p = r.world.vehicle.position_m
        assert abs(p[2] - p_fs[2]) < 0.1 and np.linalg.norm(p[:2] - p_fs[:2]) < 1.0
        assert _horizontal_speed(r) < 0.05 and abs(r.world.vehicle.velocity_mps[2]) < 0.05
    finally:
        r.close()


@pytest.mark.parametrize("action", [3, 0])  # Return; Position with no RC -> Return (NAV_RCL_ACT's default)
def test_offboard_loss_return_flies_home_and_lands(action):
    r = fast_rig({"com_obl_rc_act": action})
    try:
        r.go_offboard_and_arm()  # armed on the floor at the home position (0, 0, 0)
        r.hover_at((1.5, -1.0, 1.2))
        r.stream(0.2)
        r.step(0.6)
        assert r.world.autopilot.mode.name == "RETURN"
        r.step(8.0)
        assert modes(r.last("HEARTBEAT")) == RTL
        p = r.world.vehicle.position_m
        assert np.linalg.norm(p[:2]) < 0.2 and p[2] < 1.2
        r.step(4.0)
        assert r.world.vehicle.on_floor and not r.world.autopilot.armed
        assert np.linalg.norm(r.world.vehicle.position_m[:2]) < 0.2
    finally:
        r.close()


@pytest.mark.parametrize("action, name", [(6, "terminate"), (7, "disarm")])
def test_offboard_loss_terminate_or_disarm_stops_the_motors(action, name):
    r = fast_rig({"com_obl_rc_act": action})
    try:
        r.go_offboard_and_arm()
        r.hover_at((0.0, 0.0, 1.5))
        r.stream(0.2)
        r.step(0.6)
        assert not r.world.autopilot.armed and any(name in t for t in r.texts())
        r.step(1.0)
        assert r.world.vehicle.on_floor  # fell
        hb = r.last("HEARTBEAT")
        if action == 6:
            assert hb.system_status == mav2.MAV_STATE_FLIGHT_TERMINATION
            r.stream(1.0)
            assert r.command(400, 1).result == DENIED  # terminated until restart
            assert r.command(176, 1, 4, 3).result == DENIED
        else:
            assert modes(hb) == OFFBOARD and hb.system_status == mav2.MAV_STATE_STANDBY
            r.stream(0.2)
            assert r.command(400, 1).result == ACCEPTED
    finally:
        r.close()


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
        assert rig.command(400, 31).result == DENIED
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


# ---------------------------------------------------------------------- PARAM protocol

PX4_NAMES = ["COM_DISARM_LAND", "COM_DISARM_PRFLT", "COM_OBL_RC_ACT", "COM_OF_LOSS_T", "COM_RC_IN_MODE",
             "EKF2_EV_CTRL", "MC_PITCHRATE_MAX", "MC_ROLLRATE_MAX", "MC_YAWRATE_MAX"]
INT32, REAL32 = mav2.MAV_PARAM_TYPE_INT32, mav2.MAV_PARAM_TYPE_REAL32


def field_bytes(m) -> bytes:
    """param_value's wire bytes, cut from the frame by the MAVLink 2 layout (10-byte header, float first)."""
    buf = bytes(m.get_msgbuf())
    assert buf[0] == 0xFD
    return buf[10:10 + buf[1]][:4].ljust(4, b"\0")


def as_int(m) -> int:
    """PX4's bytewise encoding: the int32's bytes in the float field."""
    return struct.unpack("<i", field_bytes(m))[0]


def bytewise(value: int) -> float:
    return struct.unpack("<f", struct.pack("<i", value))[0]


def test_param_list_reports_every_parameter_with_index_count_and_type():
    r = Rig({"sim": {"autopilot": {"com_obl_rc_act": 2, "ekf2_ev_ctrl": 15, "mc_rollrate_max_degps": 300.0,
                                   "com_of_loss_t_s": 0.7}}})
    try:
        got = r.param_list()
        assert [m.param_id for m in got] == PX4_NAMES
        assert [m.param_index for m in got] == list(range(9)) and {m.param_count for m in got} == {9}
        by = {m.param_id: m for m in got}
        assert {n for n, m in by.items() if m.param_type == INT32} == {"COM_OBL_RC_ACT", "COM_RC_IN_MODE",
                                                                        "EKF2_EV_CTRL"}
        assert as_int(by["COM_OBL_RC_ACT"]) == 2 and as_int(by["EKF2_EV_CTRL"]) == 15
        assert as_int(by["COM_RC_IN_MODE"]) == 4
        assert by["COM_OBL_RC_ACT"].param_value < 1e-40  # bytewise, not a C cast (2.0)
        assert by["MC_ROLLRATE_MAX"].param_value == 300.0 and by["MC_PITCHRATE_MAX"].param_value == 720.0
        assert by["COM_OF_LOSS_T"].param_value == pytest.approx(0.7)
    finally:
        r.close()


def test_param_value_frame_matches_the_mavlink_layout_byte_for_byte(rig):
    """Golden bytes from the message definition: float value, uint16 count, uint16 index, char[16] id, uint8 type."""
    m = rig.param_read("MC_PITCHRATE_MAX")  # 16 characters: no terminating NUL on the wire
    assert m is not None and m.param_id == "MC_PITCHRATE_MAX"
    buf = bytes(m.get_msgbuf())
    assert buf[:2] == bytes([0xFD, 25]) and buf[7:10] == (22).to_bytes(3, "little")  # PARAM_VALUE, id 22
    assert buf[10:35] == struct.pack("<fHH16sB", 720.0, 9, 6, b"MC_PITCHRATE_MAX", REAL32)
    m = rig.param_read("COM_OBL_RC_ACT")
    assert bytes(m.get_msgbuf())[10:35] == struct.pack("<iHH16sB", 4, 9, 2, b"COM_OBL_RC_ACT", INT32)


def test_param_read_by_index_and_unknown_names(rig):
    m = rig.param_read(index=3)
    assert m.param_id == "COM_OF_LOSS_T" and m.param_index == 3 and m.param_value == pytest.approx(0.5)
    t0 = rig.world.t_s
    assert rig.param_read("NO_SUCH_PARAM") is None
    assert rig.param_read(index=9) is None
    assert any("unknown param: NO_SUCH_PARAM" in t for t in rig.texts(t0))
    assert any("unknown param index 9" in t for t in rig.texts(t0))
    # Another system's request gets nothing.
    since = rig.world.t_s
    rig.gcs.mav.param_request_read_send(9, 1, b"COM_OF_LOSS_T", -1)
    rig.step(0.02)
    assert not rig.of_type("PARAM_VALUE", since)


def test_param_set_changes_the_behaviour_and_refuses_bad_values(fast):
    rig = fast
    m = rig.param_set("COM_OBL_RC_ACT", bytewise(5), INT32)
    assert m is not None and as_int(m) == 5 and rig.world.autopilot.parameters.get("COM_OBL_RC_ACT") == 5
    t0 = rig.world.t_s
    # Wrong type, out of range, C-cast 5.0 (read bytewise it is 1084227584): refused, the value in force echoed.
    for value, ptype in ((5.0, REAL32), (bytewise(9), INT32), (5.0, INT32)):
        m = rig.param_set("COM_OBL_RC_ACT", value, ptype)
        assert m is not None and as_int(m) == 5
    m = rig.param_set("COM_OF_LOSS_T", NAN, REAL32)
    assert m is not None and m.param_value == pytest.approx(0.5)
    assert len([t for t in rig.texts(t0) if "param set refused" in t]) == 4
    assert rig.world.link.counters.param_sets_refused == 4 and rig.world.link.counters.params_set == 1
    # The new action is what the failsafe does: Hold.
    _lose_offboard_while_drifting(rig)
    rig.step(0.6)
    assert rig.world.autopilot.mode.name == "HOLD"


def test_autopilot_version_says_bytewise_parameters(rig):
    since = rig.world.t_s
    assert rig.command(512, 148, NAN, NAN, NAN, NAN, NAN, NAN).result == ACCEPTED  # as MAVSDK asks
    assert rig.command(520, 1).result == ACCEPTED
    versions = rig.of_type("AUTOPILOT_VERSION", since)
    assert len(versions) == 2
    caps = versions[0].capabilities
    assert caps & mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    assert not caps & mav2.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    assert caps & mav2.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET and caps & mav2.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    assert rig.command(512, 245).result == UNSUPPORTED


def test_set_mode_message_is_answered_like_do_set_mode(rig):
    rig.stream(1.0)
    since = rig.world.t_s
    rig.gcs.mav.set_mode_send(rig.sysid, mav2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, 6 << 16)
    rig.setpoint()
    rig.step(0.02)
    acks = [m for m in rig.of_type("COMMAND_ACK", since) if m.command == 176]
    assert acks and acks[-1].result == ACCEPTED
    rig.stream(1.0)
    assert modes(rig.last("HEARTBEAT")) == OFFBOARD
