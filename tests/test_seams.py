"""The typed seams between the mission, the loop and the planner kernels.

The controller's actions are a closed enum that the loop requests member by member; the plan status
is defined once, its search-kernel codes taken from it; the controller's parts are re-exported from
``gcs.mission.controller``; the loop's tick runs its stages in order, the command-first answer
before the frames are decoded.
"""

from __future__ import annotations

import numpy as np
import pytest

import gcs.mission.boundary as boundary
import gcs.mission.hover_law as hover_law
import gcs.mission.interception as interception
import gcs.mission.modes as modes
import gcs.planning as planning
import gcs.planning.search as search
import gcs.planning.spatial as spatial
from gcs.config import default_config
from gcs.harness.lockstep import LockstepFlight
from gcs.loop import FlightLoop, perform_action
from gcs.mission.boundary import Action
from gcs.mission.controller import Controller, TickInput, VehicleEstimate
from gcs.planning.status import STATUS_BY_CODE, PlanStatus
from sim_bridge.config import default_sitl_config

LINK_REQUESTS = ("arm", "disarm", "set_offboard", "land")


class RequestLog:
    """A vehicle link that only notes which request was made."""

    def __init__(self) -> None:
        self.made: list[str] = []

    def __getattr__(self, name: str):
        if name not in LINK_REQUESTS:
            raise AttributeError(name)
        return lambda: self.made.append(name)


def test_every_action_has_its_own_request():
    made = {}
    for action in Action:
        link = RequestLog()
        perform_action(link, action)
        assert len(link.made) == 1, (action, link.made)
        made[action] = link.made[0]
    assert sorted(made.values()) == sorted(LINK_REQUESTS)  # one request each, none shared
    assert made[Action.ARM] == "arm" and made[Action.OFFBOARD] == "set_offboard"


@pytest.mark.parametrize("unknown", ["arm", None, modes.Mode.ARM])
def test_an_action_outside_the_enum_is_refused(unknown):
    link = RequestLog()
    with pytest.raises(ValueError, match="no request for controller action"):
        perform_action(link, unknown)
    assert link.made == []


def test_the_controller_asks_for_offboard_then_arming_as_actions():
    cfg = default_config()
    c = Controller(cfg, throws=0)
    ground = np.array(cfg.arena.hover_point_m) * np.array([1.0, 1.0, 0.0])
    asked = []
    dt = 0.005
    t = 0.0
    for armed, offboard in [(False, False)] * (int(cfg.mavlink.setpoint_prestream_s / dt) + 5) + [(False, True)]:
        t += dt
        v = VehicleEstimate(t, ground.copy(), np.zeros(3), np.zeros(3), np.eye(3))
        asked.extend(c.tick(TickInput(t, v, True, True, armed, offboard)).actions)
    assert asked == [Action.OFFBOARD, Action.ARM]
    assert all(isinstance(a, Action) for a in asked)


def test_the_plan_status_codes_are_a_bijection_taken_from_the_one_enum():
    codes = [s.code for s in PlanStatus]
    assert len(set(codes)) == len(PlanStatus) == len(STATUS_BY_CODE)
    for s in PlanStatus:
        assert STATUS_BY_CODE[s.code] is s
        assert getattr(search, s.name) == s.code and type(getattr(search, s.name)) is int  # plain ints for numba
    assert search.BAD_INPUT not in codes
    assert spatial.PlanStatus is planning.PlanStatus is PlanStatus
    assert PlanStatus("ok") is PlanStatus.OK and PlanStatus.BODY_RATES.value.startswith("body rates")


def test_a_refusal_from_the_kernels_names_its_status():
    """The codes the compiled search returns come back as the enum's members."""
    lim = planning.VehicleLimits.from_config(default_config().vehicle)
    z = np.zeros(3)
    p0 = np.array([0.0, 0.0, 1.5])
    assert planning.plan_interception(p0, z, z, [0.0, 0.0, 3.5], 0.3, lim).status is PlanStatus.Z_UNREACHABLE
    assert planning.plan_interception(p0, z, z, [2.5, 0.0, 1.5], 0.3, lim).status is PlanStatus.XY_UNREACHABLE
    assert planning.plan_interception(p0, z, z, [0.3, 0.0, 1.6], 1.0, lim).status is PlanStatus.OK


@pytest.mark.parametrize("name, home", [
    ("Mode", modes), ("TickInput", boundary), ("TickOutput", boundary), ("VehicleEstimate", boundary),
    ("ThrowRecord", boundary), ("CommandLaw", boundary), ("Action", boundary), ("COMMAND_RATE_FACTOR", hover_law),
    ("LAW_MAX_AGE_S", hover_law), ("THROWS_KEPT", interception), ("TRANSITIONS_KEPT", modes)])
def test_the_controller_module_re_exports_its_parts(name, home):
    import gcs.mission.controller as controller
    assert getattr(controller, name) is getattr(home, name)


STAGES = ("_advance_clock", "_receive", "_reflex", "_take_frames", "_tick_input", "_decide", "_request_actions",
          "_send_command", "_after_send")


def test_the_tick_runs_its_stages_in_order_and_answers_a_frame_before_decoding_it():
    flight = LockstepFlight(default_sitl_config())
    try:
        loop = flight.loop
        assert isinstance(loop, FlightLoop)
        calls: list[str] = []

        def noted(name, fn):
            def wrapper(*args, **kwargs):
                calls.append(name)
                return fn(*args, **kwargs)
            return wrapper

        for name in STAGES:
            setattr(loop, name, noted(name, getattr(loop, name)))
        link = loop.link
        link.send_attitude_target = noted("sendto", link.send_attitude_target)
        loop.natnet.take = noted("decode", loop.natnet.take)
        by_answer = {True: [], False: []}
        while flight.t < 5.0 and not (by_answer[True] and by_answer[False]):
            calls.clear()
            out = flight.tick()
            if "sendto" in calls:
                by_answer[out.on_arrival].append(list(calls))
        for answered, ticks in by_answer.items():
            assert ticks, f"no tick with on_arrival={answered} in 5 s"
            for got in ticks:
                assert [c for c in got if c in STAGES] == list(STAGES)
                sent = got.index("sendto")
                if answered:  # the answer goes out inside the reflex, before the frames are decoded
                    assert got.index("_reflex") < sent < got.index("_take_frames") < got.index("decode")
                    assert got.count("sendto") == 1
                else:
                    assert got.index("_send_command") < sent < got.index("_after_send")
    finally:
        flight.close()
