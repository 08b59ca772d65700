"""The ArduPilot Copter dialect, and a MavlinkLink speaking it over real UDP on 127.0.0.1.

The peer is a small scripted copter (tests/support/scripted_copter.py) written from ArduPilot's
documented behaviour (HEARTBEAT autopilot 3 with the mode number as custom_mode, COMMAND_ACKs, "PreArm:"
STATUSTEXTs before a refused arm, PARAM_VALUE integers as plain floats), not from gcs.io; the mode numbers
are held to pymavlink's ``mavutil.mode_mapping_acm``.
"""

from __future__ import annotations

import os
import time
from typing import Any, Callable

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m2  # noqa: E402

from gcs.io import ardupilot  # noqa: E402
from gcs.io.ardupilot import ARDUPILOT_COPTER  # noqa: E402
from gcs.io.mavlink import LinkSettings, MavlinkLink, write_parameter  # noqa: E402
from gcs.io.mavlink.link import HEARTBEAT_GAP_S, TELEMETRY_RETRY_S  # noqa: E402
from gcs.io.mavlink.autopilots import AUTO, dialect_for  # noqa: E402
from gcs.io.mavlink.parameters import encoding_for_autopilot  # noqa: E402
from gcs.io.px4 import PX4  # noqa: E402
from gcs.io.thrust_map import ThrustMap  # noqa: E402
from gcs.io.transport import UdpTransport, free_udp_port  # noqa: E402
from gcs.io.vehicle import AutoDialect, ParamEncoding  # noqa: E402
from support.scripted_copter import ScriptedCopter  # noqa: E402

INT32, REAL32 = m2.MAV_PARAM_TYPE_INT32, m2.MAV_PARAM_TYPE_REAL32
ACM_RETIRED_OR_NEWER = {8: "POSITION", 10: "OF_LOITER", 29: "RATE_ACRO"}
"""pymavlink's ArduCopter modes that enum Mode::Number of the mode.h read does not have: two retired, one newer."""


class Rig:
    """A link listening on a free 127.0.0.1 port and a scripted copter sending to it."""

    def __init__(self, dialect: Any = ARDUPILOT_COPTER, autopilot: int = m2.MAV_AUTOPILOT_ARDUPILOTMEGA,
                 over_transport: bool = False) -> None:
        """over_transport: the link on a UdpTransport that learns the copter's address (as gcs sitl's),
        else on a pymavlink udpin connection."""
        tm = ThrustMap("linear", 20.0)
        if over_transport:
            transport = UdpTransport(("127.0.0.1", 0))
            port = transport.address[1]
            self.link = MavlinkLink.from_transport(transport, None, LinkSettings(), tm, owns_transport=True,
                                                   dialect=dialect)
        else:
            port = free_udp_port()
            self.link = MavlinkLink.from_url(f"udpin:127.0.0.1:{port}", LinkSettings(), tm, dialect=dialect)
        self.copter = ScriptedCopter(f"udpout:127.0.0.1:{port}", autopilot)
        self.now_s = 0.0

    def settle(self, until: Callable[[], bool], timeout_s: float = 3.0) -> None:
        """Pump both ends (the link's clock advancing 10 ms a round) until ``until()`` holds."""
        deadline = time.monotonic() + timeout_s
        while not until():
            assert time.monotonic() < deadline, "condition not reached over UDP"
            self.copter.pump()
            self.now_s += 0.01
            self.link.poll(self.now_s)
            time.sleep(0.002)

    def linked(self) -> None:
        """The copter's first heartbeat heard (the link then answers to the copter's address)."""
        self.copter.heartbeat()
        self.settle(lambda: self.link.state.heartbeats >= 1)

    def close(self) -> None:
        self.link.close()
        self.copter.close()


@pytest.fixture
def rig():
    r = Rig()
    yield r
    r.close()


def test_the_copter_dialect_has_pymavlinks_mode_numbers_and_ardupilots_setpoint_semantics() -> None:
    acm = mavutil.mode_mapping_acm
    for (number, sub), name in ARDUPILOT_COPTER.mode_names.items():
        assert sub == 0 and acm[number] == name == ARDUPILOT_COPTER.mode_name(number)
    assert {n: acm[n] for n in set(acm) - {n for n, _ in ARDUPILOT_COPTER.mode_names}} == ACM_RETIRED_OR_NEWER
    assert ARDUPILOT_COPTER.setpoint_main_modes == {n for n, name in acm.items() if name in ("GUIDED", "GUIDED_NOGPS")}
    assert ARDUPILOT_COPTER.set_mode_params == (float(m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(
        next(n for n, name in acm.items() if name == "GUIDED_NOGPS")))
    assert ARDUPILOT_COPTER.attitude_target_type_mask == m2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
    assert ARDUPILOT_COPTER.mav_autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA
    assert ARDUPILOT_COPTER.param_encoding is ParamEncoding.C_CAST is encoding_for_autopilot(3)
    assert PX4.param_encoding is ParamEncoding.BYTEWISE is encoding_for_autopilot(12)
    # custom_mode is the mode number itself: no shift, no sub mode
    assert (ARDUPILOT_COPTER.main_mode(20), ARDUPILOT_COPTER.sub_mode(20)) == (20, 0)
    assert ARDUPILOT_COPTER.flies_setpoints(True, 20) and not ARDUPILOT_COPTER.flies_setpoints(False, 20)
    assert ARDUPILOT_COPTER.mode_name(99) is None


def test_mavlink_autopilot_names_a_dialect_or_the_automatic_choice() -> None:
    assert dialect_for("ardupilot") is ARDUPILOT_COPTER and dialect_for("px4") is PX4
    assert dialect_for("auto") is AUTO and AUTO.for_autopilot(3) is ARDUPILOT_COPTER and AUTO.for_autopilot(12) is PX4
    assert AUTO.for_autopilot(m2.MAV_AUTOPILOT_GENERIC) is None and AUTO.names == "PX4 or ArduPilot Copter"
    with pytest.raises(ValueError, match="one of auto, px4, ardupilot"):
        dialect_for("betaflight")
    with pytest.raises(ValueError, match="distinct"):
        AutoDialect((PX4, PX4))


def test_telemetry_is_asked_for_at_link_up_and_again_after_a_restart(rig: Rig) -> None:
    rig.linked()
    want = sorted((float(mid), 1e6 / hz) for mid, hz in ardupilot.TELEMETRY_HZ.items())

    def asked() -> list[tuple[float, float]]:
        return sorted((c.param1, c.param2) for c in rig.copter.of_type("COMMAND_LONG")
                      if c.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL)
    rig.settle(lambda: len(asked()) == len(want))
    assert asked() == want

    def beat() -> None:
        n = rig.link.state.heartbeats
        rig.copter.heartbeat()
        rig.settle(lambda: rig.link.state.heartbeats > n)
    for _ in range(3):  # more heartbeats ask nothing more
        beat()
    assert len(asked()) == len(want)
    # the autopilot reboots: its boot clock goes back; the next heartbeat asks again
    rig.copter.conn.mav.attitude_send(600_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rig.copter.conn.mav.attitude_send(1_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rig.copter.heartbeat()
    rig.settle(lambda: len(asked()) == 2 * len(want))
    assert rig.link.counters.vehicle_restarts == 1 and asked() == sorted(want * 2)
    # streaming, it is not asked again; its telemetry silent for TELEMETRY_RETRY_S while its heartbeats go on
    # (a reboot shows in no heartbeat), it is
    def beats_for(seconds: float) -> None:
        for _ in range(int(round(seconds))):
            rig.now_s += 1.0
            beat()
    beats_for(TELEMETRY_RETRY_S - 1.0)
    rig.copter.conn.mav.attitude_send(2_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    rig.settle(lambda: rig.link.state.attitude is not None and rig.link.state.attitude.time_boot_ms == 2_000)
    beats_for(TELEMETRY_RETRY_S - 1.0)
    assert len(asked()) == 2 * len(want)
    beats_for(2.0)
    rig.settle(lambda: len(asked()) == 3 * len(want))


@pytest.mark.parametrize("over_transport", [True, False], ids=["learnt-address", "udpin"])
def test_the_first_heartbeat_asks_for_telemetry_at_once(over_transport: bool) -> None:
    # a link that learns the copter's address learns it from that heartbeat: the request it answers with
    # must reach the copter then, not TELEMETRY_RETRY_S later (the link's clock stands still here)
    rig = Rig(over_transport=over_transport)
    try:
        _first_heartbeat_asks_at_once(rig)
    finally:
        rig.close()


def _first_heartbeat_asks_at_once(rig: Rig) -> None:
    rig.copter.heartbeat()
    deadline = time.monotonic() + 3.0
    while rig.link.state.heartbeats < 1:
        assert time.monotonic() < deadline, "heartbeat not heard over UDP"
        rig.link.poll(rig.now_s)
        time.sleep(0.002)
    sent_s = rig.now_s
    deadline = time.monotonic() + 3.0
    while len([c for c in rig.copter.of_type("COMMAND_LONG") if c.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL]) \
            < len(ardupilot.TELEMETRY_HZ):
        assert time.monotonic() < deadline, "no telemetry request reached the copter after its first heartbeat"
        rig.copter.pump()
        time.sleep(0.002)
    assert rig.now_s == sent_s and rig.link.counters.unsent == 0


def test_a_heartbeat_after_a_silence_asks_again_and_a_reboot_then_shows(rig: Rig) -> None:
    rig.linked()

    def asked() -> int:
        return len([c for c in rig.copter.of_type("COMMAND_LONG") if c.command == m2.MAV_CMD_SET_MESSAGE_INTERVAL])
    n = len(ardupilot.TELEMETRY_HZ)
    rig.settle(lambda: asked() == n)
    rig.copter.conn.mav.attitude_send(30_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # streaming, 30 s after its boot
    rig.settle(lambda: rig.link.state.attitude is not None)
    # silent for longer than HEARTBEAT_GAP_S (rebooting: ArduPilot then streams nothing until asked)
    rig.now_s += HEARTBEAT_GAP_S + 0.1
    n_beats = rig.link.state.heartbeats
    rig.copter.heartbeat()
    rig.settle(lambda: rig.link.state.heartbeats > n_beats and asked() == 2 * n)
    rig.copter.conn.mav.attitude_send(200, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)  # the answer, from a fresh boot clock
    rig.settle(lambda: rig.link.counters.vehicle_restarts == 1)
    # the restart seen, the next heartbeat asks once more (a rebooted autopilot forgot the first request);
    # heartbeats at their period ask nothing more
    for _ in range(3):
        n_beats = rig.link.state.heartbeats
        rig.now_s += 1.0
        rig.copter.heartbeat()
        rig.settle(lambda: rig.link.state.heartbeats > n_beats)
    rig.settle(lambda: asked() >= 3 * n)
    assert asked() == 3 * n


def test_guided_nogps_is_asked_for_and_its_heartbeat_read_as_the_setpoint_mode(rig: Rig) -> None:
    rig.linked()
    s = rig.link.state
    assert (s.autopilot, s.mode_name, s.offboard) == (m2.MAV_AUTOPILOT_ARDUPILOTMEGA, "STABILIZE", False)
    assert rig.link.dialect is ARDUPILOT_COPTER
    assert rig.link.set_offboard(rig.now_s)
    rig.settle(lambda: rig.link.state.offboard)
    (cmd,) = [c for c in rig.copter.of_type("COMMAND_LONG") if c.command == m2.MAV_CMD_DO_SET_MODE]
    assert (cmd.param1, cmd.param2, cmd.target_system, cmd.target_component) == (1.0, 20.0, 1, 1)
    s = rig.link.state
    assert s.mode_name == "GUIDED_NOGPS" and s.custom_main_mode == 20 and s.ack(m2.MAV_CMD_DO_SET_MODE).accepted
    # a mode the dialect does not know is no setpoint mode, and has no name
    rig.copter.heartbeat(mode=99)
    rig.settle(lambda: rig.link.state.custom_mode == 99)
    assert rig.link.state.mode_name is None and not rig.link.state.offboard


def test_an_arming_refusal_is_surfaced_with_its_prearm_reasons(rig: Rig) -> None:
    rig.linked()
    rig.copter.text("PreArm: Hardware safety switch")  # an old complaint, before we asked: not the refusal's
    rig.settle(lambda: rig.link.state.statustexts_total == 1)
    rig.copter.prearm = ["Throttle below failsafe", "Need Position Estimate"]
    assert rig.link.arming_refusal() is None
    assert rig.link.arm(rig.now_s)
    rig.settle(lambda: rig.link.arming_refusal() is not None and rig.link.state.statustexts_total == 3)
    assert rig.link.arming_refusal() == ("ArduPilot Copter refused to arm (MAV_RESULT_FAILED): PreArm: Throttle "
                                         "below failsafe; PreArm: Need Position Estimate")
    assert not rig.link.state.armed
    rig.copter.prearm = []
    assert rig.link.arm(rig.now_s)
    rig.settle(lambda: rig.link.state.armed)
    assert rig.link.arming_refusal() is None


def test_setpoints_carry_body_rates_frd_and_the_thrust_as_throttle(rig: Rig) -> None:
    rig.linked()
    sent = rig.link.send_attitude_target(rig.now_s, 10.0, (0.5, -0.25, 0.125))  # FLU; 10 of 20 m/s^2
    clipped = rig.link.send_attitude_target(rig.now_s, 30.0, (0.0, 0.0, 0.0))
    assert sent.sent and sent.throttle == 0.5 and clipped.throttle_clipped
    rig.settle(lambda: len(rig.copter.of_type("SET_ATTITUDE_TARGET")) == 2)
    first, second = rig.copter.of_type("SET_ATTITUDE_TARGET")
    assert first.type_mask == 128 and (first.target_system, first.target_component) == (1, 1)
    assert (first.body_roll_rate, first.body_pitch_rate, first.body_yaw_rate) == (0.5, 0.25, -0.125)
    assert first.thrust == 0.5 and second.thrust == 1.0


def test_parameters_travel_as_plain_floats_both_ways(rig: Rig) -> None:
    rig.copter.params = {"GUID_OPTIONS": (0, INT32), "GUID_TIMEOUT": (0.25, REAL32), "SYSID_MYGCS": (255, INT32)}
    rig.linked()
    for name in rig.copter.params:
        assert rig.link.request_parameter(name, rig.now_s)
    rig.settle(lambda: len(rig.link.state.parameters) == 3)
    got = {n: p.value for n, p in rig.link.state.parameters.items()}
    assert got == {"GUID_OPTIONS": 0, "GUID_TIMEOUT": pytest.approx(0.25), "SYSID_MYGCS": 255}
    assert isinstance(got["SYSID_MYGCS"], int)
    rig.copter.conn.mav.param_value_send(b"HALF", 2.5, INT32, 1, 0)  # not a whole number: cannot be an INT32
    rig.copter.conn.mav.param_value_send(b"WIDE", 1.0, m2.MAV_PARAM_TYPE_INT64, 1, 0)  # does not fit 4 bytes
    rig.settle(lambda: rig.link.counters.bad_param == 2)
    assert "HALF" not in rig.link.state.parameters
    # set: 8 goes out as 8.0 (bytewise it would be 1.1e-44), and the echo confirms it

    def sleep(dt: float) -> None:
        rig.copter.pump()
        time.sleep(dt)
    done = write_parameter(rig.link, "GUID_OPTIONS", 8, INT32, timeout_s=1.0, sleep=sleep)
    (ps,) = rig.copter.of_type("PARAM_SET")
    assert (ps.param_id, ps.param_value, ps.param_type) == ("GUID_OPTIONS", 8.0, INT32)
    assert done is not None and done.value == 8 and rig.copter.params["GUID_OPTIONS"] == (8, INT32)


def test_a_vehicle_whose_autopilot_changes_under_us_is_refused_and_not_armed() -> None:
    r = Rig(dialect=AUTO)
    try:
        assert r.link.dialect is None and not r.link.arm(0.0) and not r.link.set_offboard(0.0)
        r.linked()
        r.settle(lambda: r.link.state.heartbeats == 4)  # the three telemetry requests answered, each with a heartbeat
        before = r.link.state.heartbeats
        assert r.link.dialect is ARDUPILOT_COPTER and r.link.autopilot_problem() is None
        r.copter.autopilot = m2.MAV_AUTOPILOT_PX4
        r.copter.heartbeat()
        r.settle(lambda: r.link.counters.wrong_autopilot == 1)
        problem = r.link.autopilot_problem()
        assert "MAV_AUTOPILOT_PX4 (12), not ArduPilot Copter (its autopilot changed under us)" in problem
        assert r.link.state.heartbeats == before and r.link.state.autopilot == m2.MAV_AUTOPILOT_ARDUPILOTMEGA
        assert not r.link.arm(r.now_s) and not r.link.set_offboard(r.now_s)
        r.copter.autopilot = m2.MAV_AUTOPILOT_ARDUPILOTMEGA  # back again: still refused
        r.copter.heartbeat()
        r.settle(lambda: r.link.counters.wrong_autopilot >= 2)
        assert r.link.autopilot_problem() == problem and r.link.state.heartbeats == before
        r.copter.pump()
        assert not [c for c in r.copter.of_type("COMMAND_LONG")
                    if c.command in (m2.MAV_CMD_COMPONENT_ARM_DISARM, m2.MAV_CMD_DO_SET_MODE)]
    finally:
        r.close()


@pytest.mark.parametrize("dialect, autopilot, says", [
    (AUTO, m2.MAV_AUTOPILOT_GENERIC, "runs MAV_AUTOPILOT_GENERIC (0), neither of PX4 or ArduPilot Copter"),
    (ARDUPILOT_COPTER, m2.MAV_AUTOPILOT_PX4, "not ArduPilot Copter (mavlink.autopilot is ardupilot)"),
])
def test_a_vehicle_of_another_autopilot_is_refused_from_its_first_heartbeat(dialect: Any, autopilot: int,
                                                                             says: str) -> None:
    r = Rig(dialect=dialect, autopilot=autopilot)
    try:
        r.copter.heartbeat()
        r.settle(lambda: r.link.counters.wrong_autopilot == 1)
        assert says in r.link.autopilot_problem()
        s = r.link.state
        assert s.heartbeats == 0 and s.autopilot is None and not r.link.vehicle_alive(r.now_s)
        assert not r.link.arm(r.now_s) and not r.link.set_offboard(r.now_s)
        if dialect is AUTO:  # it never learnt whose setpoints these would be
            assert r.link.dialect is None and not r.link.send_attitude_target(r.now_s, 9.81, (0.0, 0.0, 0.0)).sent
    finally:
        r.close()
