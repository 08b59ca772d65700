"""The vehicle seam: MavlinkLink is a VehicleLink, the PX4 dialect's modes are PX4's, and a link
flies whatever dialect it is given.

PX4's modes come from PX4-Autopilot's src/modules/commander/px4_custom_mode.h: enum
PX4_CUSTOM_MAIN_MODE (MANUAL = 1, ALTCTL, POSCTL, AUTO, ACRO, OFFBOARD, STABILIZED, RATTITUDE),
enum PX4_CUSTOM_SUB_MODE_AUTO (READY = 1, TAKEOFF, LOITER, MISSION, RTL, LAND, ...) and union
px4_custom_mode {struct {uint16_t reserved; uint8_t main_mode; uint8_t sub_mode;}; uint32_t data;}.
pymavlink's mavutil carries the same numbers (PX4_CUSTOM_MAIN_MODE_*, px4_map, interpret_px4_mode).
"""

from __future__ import annotations

import inspect
import os
import struct
import types
from typing import Any

import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as m2  # noqa: E402

from gcs.io import px4  # noqa: E402
from gcs.io.mavlink import LinkSettings, MavlinkLink  # noqa: E402
from gcs.io.mavlink.messages import decode_heartbeat  # noqa: E402
from gcs.io.thrust_map import ThrustMap  # noqa: E402
from gcs.io.transport import MemoryNetwork  # noqa: E402
from gcs.io.vehicle import AutopilotDialect, VehicleLink  # noqa: E402

PX4_HEADER_MAIN_MODES = ["MANUAL", "ALTCTL", "POSCTL", "AUTO", "ACRO", "OFFBOARD", "STABILIZED", "RATTITUDE"]
PX4_HEADER_AUTO_SUB_MODES = ["READY", "TAKEOFF", "LOITER", "MISSION", "RTL", "LAND"]


def _protocol_members() -> list[str]:
    return sorted(n for n in vars(VehicleLink) if not n.startswith("_"))


def test_the_mavlink_link_is_a_vehicle_link_and_a_partial_one_is_not() -> None:
    net = MemoryNetwork()
    with MavlinkLink.from_transport(net.endpoint(), None, LinkSettings(), ThrustMap("linear", 20.0),
                                    owns_transport=True) as link:
        assert isinstance(link, VehicleLink)
        assert link.counters == link.state.counters

    class NoModeChange:
        pass

    for name in _protocol_members():
        if name != "set_offboard":
            setattr(NoModeChange, name, lambda *a, **k: None)
    assert not isinstance(NoModeChange(), VehicleLink)


@pytest.mark.parametrize("name", _protocol_members())
def test_every_vehicle_link_call_has_the_protocol_s_signature(name: str) -> None:
    """Same parameter names, kinds and defaults (extra trailing ones only with defaults), same return type."""
    want, got = getattr(VehicleLink, name), getattr(MavlinkLink, name)
    if isinstance(want, property):
        assert isinstance(got, property)
        want, got = want.fget, got.fget
    ws, gs = inspect.signature(want), inspect.signature(got)
    wp, gp = list(ws.parameters.values()), list(gs.parameters.values())
    assert [(p.name, p.kind, p.default) for p in wp] == [(p.name, p.kind, p.default) for p in gp[:len(wp)]]
    assert all(p.default is not inspect.Parameter.empty for p in gp[len(wp):])
    assert ws.return_annotation == gs.return_annotation


def test_px4_main_and_sub_modes_are_px4_s() -> None:
    for number, name in enumerate(PX4_HEADER_MAIN_MODES, start=1):
        assert getattr(px4, f"MAIN_MODE_{name}") == number == getattr(mavutil, f"PX4_CUSTOM_MAIN_MODE_{name}")
    for number, name in enumerate(PX4_HEADER_AUTO_SUB_MODES, start=1):
        assert getattr(px4, f"SUB_MODE_AUTO_{name}") == number == getattr(mavutil, f"PX4_CUSTOM_SUB_MODE_AUTO_{name}")


def test_px4_custom_mode_is_the_union_s_layout_both_ways() -> None:
    """custom_mode(main, sub) is the union's data (little-endian: reserved, main_mode, sub_mode), and the
    dialect reads back every mode of pymavlink's px4_map, which mavutil names the same way."""
    for name, (_, main, sub) in mavutil.px4_map.items():
        cm = px4.custom_mode(main, sub)
        assert struct.unpack("<HBB", struct.pack("<I", cm)) == (0, main, sub)
        assert (px4.PX4.main_mode(cm), px4.PX4.sub_mode(cm)) == (main, sub)
        assert mavutil.interpret_px4_mode(0, cm) == name
        assert px4.PX4.flies_setpoints(True, cm) == (name == "OFFBOARD")
    # the reserved low half does not change the mode
    assert px4.PX4.main_mode(px4.custom_mode(6) | 0xFFFF) == px4.MAIN_MODE_OFFBOARD
    assert not px4.PX4.flies_setpoints(False, px4.custom_mode(px4.MAIN_MODE_OFFBOARD))


def test_px4_offboard_request_and_setpoint_mask() -> None:
    _, main, sub = mavutil.px4_map["OFFBOARD"]
    param1, param2, param3 = px4.PX4.set_mode_params
    assert int(param1) & m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and (param2, param3) == (main, sub)
    assert px4.PX4.attitude_target_type_mask == m2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE == 128
    assert px4.PX4.mav_autopilot == m2.MAV_AUTOPILOT_PX4 and not px4.PX4.telemetry_hz


def test_a_px4_heartbeat_decodes_to_its_mode() -> None:
    codec = m2.MAVLink(None, 1, 1)
    for (main, sub), offboard in (((px4.MAIN_MODE_OFFBOARD, 0), True),
                                  ((px4.MAIN_MODE_AUTO, px4.SUB_MODE_AUTO_LAND), False)):
        buf = codec.heartbeat_encode(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_PX4,
                                     m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | m2.MAV_MODE_FLAG_SAFETY_ARMED,
                                     px4.custom_mode(main, sub), m2.MAV_STATE_ACTIVE).pack(codec)
        hb = decode_heartbeat(m2.MAVLink(None).parse_char(buf), px4.PX4)
        assert (hb.custom_main_mode, hb.custom_sub_mode, hb.armed, hb.offboard) == (main, sub, True, offboard)


WHOLE_MODE = AutopilotDialect(
    name="whole-number modes", mav_autopilot=m2.MAV_AUTOPILOT_GENERIC, setpoint_mode_name="guided",
    main_mode_shift=0, main_mode_bits=32, sub_mode_shift=0, sub_mode_bits=0,
    setpoint_main_modes=frozenset({4, 20}), set_mode_params=(float(m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), 4.0),
    attitude_target_type_mask=(m2.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE
                               | m2.ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE),
    telemetry_hz=types.MappingProxyType({m2.MAVLINK_MSG_ID_ATTITUDE_QUATERNION: 50.0,
                                         m2.MAVLINK_MSG_ID_LOCAL_POSITION_NED: 25.0}))
"""A dialect unlike PX4's: custom_mode is the mode number itself, no sub modes, two setpoint modes."""


class _Peer:
    """A vehicle end on a MemoryNetwork: a pymavlink encoder writing to the link, and what the link sent."""

    def __init__(self, net: MemoryNetwork, gcs_address: tuple[str, int]) -> None:
        self.transport = net.endpoint(("127.0.0.1", 14556))
        self.gcs_address = gcs_address
        self.mav = m2.MAVLink(self, 1, 1)
        self._parser = m2.MAVLink(None)

    def write(self, buf: bytes) -> None:
        self.transport.sendto(bytes(buf), self.gcs_address)

    def received(self) -> list[Any]:
        out = []
        while (d := self.transport.recvfrom()) is not None:
            out.append(self._parser.parse_char(d[0]))
        return out


def _peer_link(dialect: AutopilotDialect) -> tuple[MavlinkLink, _Peer]:
    net = MemoryNetwork()
    gcs_t = net.endpoint()
    peer = _Peer(net, gcs_t.address)
    link = MavlinkLink.from_transport(gcs_t, peer.transport.address, LinkSettings(), ThrustMap("linear", 20.0),
                                      owns_transport=True, dialect=dialect)
    return link, peer


def test_a_link_reads_modes_and_asks_for_them_with_its_dialect() -> None:
    link, peer = _peer_link(WHOLE_MODE)
    try:
        for mode, in_setpoints in ((4, True), (20, True), (6, False), (4 << 16, False)):
            peer.mav.heartbeat_send(m2.MAV_TYPE_QUADROTOR, m2.MAV_AUTOPILOT_GENERIC,
                                   m2.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, mode, m2.MAV_STATE_ACTIVE)
            s = link.poll(1.0)
            assert (s.custom_main_mode, s.custom_sub_mode, s.offboard) == (mode, 0, in_setpoints)
            assert link.armed_and_offboard() == (False, in_setpoints)
        assert link.set_offboard(2.0)
        assert link.send_attitude_target(2.01, 9.81, (0.0, 0.0, 0.0)).sent
        assert link.request_telemetry(2.02) == 2
        got = peer.received()
        cmds = [g for g in got if g.get_type() == "COMMAND_LONG"]
        (sat,) = [g for g in got if g.get_type() == "SET_ATTITUDE_TARGET"]
        assert (cmds[0].command, cmds[0].param1, cmds[0].param2, cmds[0].param3) == \
            (m2.MAV_CMD_DO_SET_MODE, 1.0, 4.0, 0.0)
        assert sat.type_mask == WHOLE_MODE.attitude_target_type_mask
        assert sorted((c.param1, c.param2) for c in cmds[1:]) == sorted(
            (float(mid), 1e6 / hz) for mid, hz in WHOLE_MODE.telemetry_hz.items())
    finally:
        link.close()


def test_the_px4_link_asks_for_no_telemetry() -> None:
    link, peer = _peer_link(px4.PX4)
    try:
        assert link.request_telemetry(1.0) == 0 and peer.received() == []
        assert link.set_offboard(1.0)
        (cmd,) = peer.received()
        assert (cmd.command, cmd.param1, cmd.param2, cmd.param3) == (m2.MAV_CMD_DO_SET_MODE,
                                                                    *px4.PX4.set_mode_params)
    finally:
        link.close()


@pytest.mark.parametrize("bad", [dict(main_mode_bits=0), dict(sub_mode_shift=33), dict(set_mode_params=(0.0,) * 8)])
def test_a_dialect_that_cannot_be_read_is_refused(bad: dict) -> None:
    fields = {f: getattr(px4.PX4, f) for f in px4.PX4.__dataclass_fields__}
    with pytest.raises(ValueError):
        AutopilotDialect(**{**fields, **bad})
