"""The mission's modes and the machine that moves between them.

WAIT (mocap and heartbeat) -> PRESTREAM (setpoints before offboard) -> OFFBOARD -> ARM -> TAKEOFF ->
HOVER <-> INTERCEPT -> RECOVER -> HOVER ... -> LAND -> DONE. Faults are checked first each tick:
vehicle track stale -> FAILSAFE: hold the position where the track was lost on the dead-reckoned
state, and once it has been gone for ``mission.failsafe_land_after_s`` level and ask the autopilot to
LAND; heartbeat lost with the track still fresh -> FAILSAFE: descend where it is on the track and
disarm on the ground; both resume when track and heartbeat are back (in RECOVER when the FAILSAFE
began in the air above the floor, else the take-off). The vehicle leaving offboard while airborne ->
keep streaming the hover command and ask for offboard again. The vehicle seen outside the flight
volume -> the interception, the learnt hover offset and the plan reference are dropped and it is
flown back inside. Actions (offboard, arm, disarm, land) are asked for in the output, never made here.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gcs.mission.boundary import (FIXED_ZERO, Action, CommandLaw, LawKind, TickInput, TickOutput, VehicleEstimate,
                                  with_event)

if TYPE_CHECKING:
    from gcs.mission.controller import Controller


class Mode(enum.Enum):
    WAIT = "wait"
    PRESTREAM = "prestream"
    OFFBOARD = "offboard"
    ARM = "arm"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    INTERCEPT = "intercept"
    RECOVER = "recover"
    LAND = "land"
    DONE = "done"
    FAILSAFE = "failsafe"


WATCHING_MODES = (Mode.TAKEOFF, Mode.HOVER, Mode.RECOVER)
"""The airborne modes that watch for throws (and keep a scan running across their changes)."""
AIRBORNE_AT_FAULT = (Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER)
"""A FAILSAFE that begins in one of these resumes in the air (RECOVER), if still above the floor."""

TRANSITIONS_KEPT = 1000  # mode changes remembered (t, from, to, reason); bounded for long flights
SETTLED_M = 0.1
SETTLED_SPEED = 0.2
LAND_SPEED_MPS = 0.4
ACTION_RETRY_S = 1.0
AIRBORNE_M = 0.15  # estimated height above the floor over which the vehicle counts as flying
FAILSAFE_INSET_M = 0.5  # the FAILSAFE hold point is kept this far inside the flight volume
GEOFENCE_MARGIN_M = 0.2  # estimated position this far outside the flight volume (sides, ceiling): react


@dataclass
class ModeState:
    """The mission mode and what the machine remembers about it (mutable, inside the controller only)."""

    mode: Mode = Mode.WAIT
    since_s: float = 0.0
    """When the mode was entered [s]."""
    reason: str = ""
    """Why the mode was entered."""
    last_action_s: float = -1e9
    """When an action was last asked for [s] (asked again after ACTION_RETRY_S)."""
    stream_start_s: float | None = None
    """When PRESTREAM began streaming setpoints [s]."""
    settled_since_s: float | None = None
    """Since when the take-off has been settled at the hover point [s]."""
    outside: bool = False
    """The vehicle is outside the flight volume (the excursion was reported)."""
    bridging: bool = False
    """Flying on prediction through a mocap gap (said once)."""
    transitions: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TRANSITIONS_KEPT))
    """The latest mode changes: (t [s], from, to, reason)."""


@dataclass
class FailsafeState:
    """The FAILSAFE in progress (mutable, inside the controller only)."""

    heartbeat: bool = False
    """The current FAILSAFE is for a lost heartbeat (track fresh)."""
    hold: np.ndarray | None = None
    """Where the vehicle was when the FAILSAFE began, kept inside the volume [m]."""
    airborne: bool = False
    """The current FAILSAFE began in HOVER, INTERCEPT or RECOVER."""


class ModeMachine:
    """The mode machine: faults first, then the mode's own tick."""

    def __init__(self, ctl: Controller) -> None:
        self.ctl = ctl
        self.state = ModeState()
        self.failsafe_state = FailsafeState()

    def tick(self, inp: TickInput) -> TickOutput:
        ctl = self.ctl
        m = self.state
        t = inp.t_s
        # ---------------- faults first
        if m.mode not in (Mode.WAIT, Mode.PRESTREAM, Mode.DONE):
            if not inp.link_alive and m.mode is not Mode.FAILSAFE:
                return self.failsafe(inp, "vehicle heartbeat lost")
            if not inp.vehicle_fresh and m.mode is not Mode.FAILSAFE and not self._bridged(inp):
                return self.failsafe(inp, "vehicle mocap track lost or stale")
        mode = m.mode
        if mode is Mode.FAILSAFE:
            if inp.link_alive and inp.vehicle_fresh and inp.vehicle is not None:
                self._resume(inp)
            else:
                return self._failsafe_command(inp)
            mode = m.mode
        if mode is Mode.WAIT:
            if inp.vehicle_fresh and inp.link_alive and inp.vehicle is not None:
                self.enter(Mode.PRESTREAM, t, "mocap and heartbeat present")
                m.stream_start_s = t
            else:
                return self.idle(inp, False, "waiting for " + ", ".join(
                    x for x, ok in (("mocap", inp.vehicle_fresh), ("heartbeat", inp.link_alive)) if not ok))
        if m.mode is Mode.PRESTREAM:
            if t - (m.stream_start_s or t) >= ctl.cfg.mavlink.setpoint_prestream_s:
                self.enter(Mode.OFFBOARD, t, "setpoints streamed; requesting offboard")
            else:
                return self.idle(inp, True, "streaming setpoints before offboard")
        if m.mode is Mode.OFFBOARD:
            if inp.offboard:
                self.enter(Mode.ARM, t, "offboard confirmed; arming")
            else:
                return self._hold_or_idle(inp, "requesting offboard", self._action(t, Action.OFFBOARD))
        if m.mode is Mode.ARM:
            if inp.armed:
                self.enter(Mode.TAKEOFF, t, "armed; taking off to the hover point")
            else:
                return self.idle(inp, True, "arming", self._action(t, Action.ARM))
        if not inp.armed and m.mode not in (Mode.DONE, Mode.LAND):
            self.enter(Mode.WAIT, t, "vehicle disarmed unexpectedly")
            return self.idle(inp, False, m.reason)
        if inp.armed and not inp.offboard and m.mode not in (Mode.DONE, Mode.LAND):
            self.enter(Mode.OFFBOARD, t, "vehicle left offboard; requesting it again")
            return self._hold_or_idle(inp, m.reason, self._action(t, Action.OFFBOARD))
        assert inp.vehicle is not None
        if m.mode in (Mode.TAKEOFF, Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER) and self._geofence(inp):
            if m.mode is Mode.INTERCEPT:
                return ctl.recovery.stop_intercept(inp, "left the flight volume; coming to rest")
        if m.mode is Mode.TAKEOFF:
            return self._takeoff(inp)
        if m.mode is Mode.HOVER:
            return self._hover(inp)
        if m.mode is Mode.INTERCEPT:
            return ctl.interception.intercept(inp)
        if m.mode is Mode.RECOVER:
            return ctl.recovery.recover(inp)
        if m.mode is Mode.LAND:
            return self._land(inp)
        return self.idle(inp, False, "mission done")

    # ------------------------------------------------------------------ modes

    def _takeoff(self, inp: TickInput) -> TickOutput:
        ctl = self.ctl
        out = ctl.interception.watch(
            inp, lambda why: ctl.hover_law.go_to(inp, ctl.hover_point, Mode.TAKEOFF, why, use_volume=False,
                                                 limits=ctl.takeoff_limits),
            "taking off")
        if out.mode is Mode.TAKEOFF and ctl.hover_law.state.hover_linear and self._settled(inp, ctl.hover_point):
            self.enter(Mode.HOVER, inp.t_s, "reached the hover point")
        return out

    def _hover(self, inp: TickInput) -> TickOutput:
        ctl = self.ctl
        t = inp.t_s
        st = ctl.interception.throw
        if not ctl.interception.busy and (
                ctl.stop_requested or (ctl.throws_wanted and ctl.interception.tally.detected >= ctl.throws_wanted
                                       and not st.in_flight and not ctl.interception.multi.others_in_flight())):
            self.enter(Mode.LAND, t, "throws done" if not ctl.stop_requested else "landing requested")
            return self._land(inp)
        return ctl.interception.watch(inp, lambda why: ctl.hover_law.go_to(inp, ctl.hover_point, Mode.HOVER, why),
                                      "hovering")

    def _land(self, inp: TickInput) -> TickOutput:
        ctl = self.ctl
        v = inp.vehicle
        assert v is not None
        above = ctl.home_point + np.array([0.0, 0.0, 0.3])
        horiz = float(np.linalg.norm(v.position[:2] - above[:2]))
        if horiz > 0.1 or v.position[2] > above[2] + 0.1:
            return ctl.hover_law.go_to(inp, above, Mode.LAND, "flying to the landing point", use_volume=False)
        # descend at a constant speed with the linear law on a moving set point
        sp = np.array([above[0], above[1], v.position[2] - LAND_SPEED_MPS * 0.25])
        thrust, rates = ctl.hover_law.linear_law(v, sp, np.array([0.0, 0.0, -LAND_SPEED_MPS]))
        if v.position[2] < ctl.home_point[2] + 0.03 and abs(v.velocity[2]) < 0.1:
            self.enter(Mode.DONE, inp.t_s, "landed; disarming")
            thrust, rates = ctl.hover_law.command(FIXED_ZERO, v.t_s, v.R)
            return TickOutput(inp.t_s, Mode.DONE, "landed", True, thrust, rates, actions=(Action.DISARM,))
        return TickOutput(inp.t_s, Mode.LAND, "descending", True, thrust, rates)

    # ------------------------------------------------------------------ faults

    def _bridged(self, inp: TickInput) -> bool:
        """A mocap gap in the air (take-off, hover, interception, recovery), flown on prediction
        (natnet.prediction_bridge_s); said once per gap. A delivery stall of 100-200 ms (frames then
        bunched, truly stamped) must not end a throw, nor the scan that judges one, while the
        dead-reckoned state still carries the vehicle."""
        m = self.state
        age = inp.vehicle_age_s
        bridge = self.ctl.cfg.natnet.prediction_bridge_s
        ok = ((m.mode in WATCHING_MODES or m.mode is Mode.INTERCEPT) and inp.vehicle is not None
              and age is not None and age <= bridge)
        if ok and not m.bridging:
            self.ctl.events.append(f"mocap silent for {1e3 * age:.0f} ms in {m.mode.value}: flying on "
                                   f"prediction (up to {1e3 * bridge:.0f} ms)")
        m.bridging = ok
        return ok

    def _geofence(self, inp: TickInput) -> bool:
        """True on the tick the vehicle is first seen outside the flight volume (sides or ceiling,
        by GEOFENCE_MARGIN_M; below its floor is take-off and landing). The beliefs that may have
        flown it there expire, so the to-rest plans that follow bring it back on the thrust map."""
        ctl = self.ctl
        v = inp.vehicle
        assert v is not None
        p = np.asarray(v.position)
        lo, hi = np.asarray(ctl.flight_volume.lo), np.asarray(ctl.flight_volume.hi)
        out = max(float(np.max(lo[:2] - p[:2])), float(np.max(p[:2] - hi[:2])), float(p[2] - hi[2]))
        if out <= 0.0:
            self.state.outside = False
            return False
        if self.state.outside or out < GEOFENCE_MARGIN_M:
            return False
        self.state.outside = True
        ctl.hover_law.forget_learnt()
        ctl.events.append(f"outside the flight volume by {out:.2f} m: learnt offset and reference dropped, "
                          f"returning inside")
        return True

    def failsafe(self, inp: TickInput, why: str) -> TickOutput:
        """Enter FAILSAFE: the interception and a first look in progress are given up (see the module
        docstring for what FAILSAFE flies)."""
        ctl = self.ctl
        m, fs = self.state, self.failsafe_state
        ctl.hover_law.suspend()
        ctl.interception.give_up(inp.t_s)
        fs.airborne = m.mode in AIRBORNE_AT_FAULT
        ctl.interception.lose_scan(inp.t_s, why)
        self.enter(Mode.FAILSAFE, inp.t_s, why)
        fs.heartbeat = not inp.link_alive and inp.vehicle_fresh
        # hold where the track was lost, but well inside the volume (an interception may end near its edge)
        lo, hi = np.asarray(ctl.flight_volume.lo), np.asarray(ctl.flight_volume.hi)
        inset = np.minimum(FAILSAFE_INSET_M, 0.5 * (hi - lo))
        fs.hold = None if inp.vehicle is None else np.clip(
            np.asarray(inp.vehicle.position, dtype=float), lo + inset, hi - inset)
        return with_event(self._failsafe_command(inp), f"FAILSAFE: {why}")

    def _resume(self, inp: TickInput) -> None:
        """Track and link back: resume in the air, the take-off, offboard or from the start."""
        ctl = self.ctl
        t = inp.t_s
        assert inp.vehicle is not None
        if inp.armed and inp.offboard:
            ctl.interception.state.t_hat_s = None
            if self.failsafe_state.airborne and self.above_floor(inp.vehicle):
                # come to rest where it can stop soonest, then hover: a throw can be taken as
                # soon as it is slow, not after the take-off's settle at the hover point
                ctl.recovery.state.rest_point = ctl.recovery.quickest_rest(inp.vehicle)
                self.enter(Mode.RECOVER, t, "track and link back: resuming in the air")
            else:
                ctl.recovery.state.rest_point = None
                self.enter(Mode.TAKEOFF, t, "track and link back: resuming the take-off")
        elif inp.armed:
            self.enter(Mode.OFFBOARD, t, "track and link back, vehicle left offboard: requesting it again")
        else:
            self.enter(Mode.WAIT, t, "track and link back, vehicle disarmed: starting over")

    def _failsafe_command(self, inp: TickInput) -> TickOutput:
        """What FAILSAFE sends (see the module docstring): descend on the track when only the
        heartbeat is gone; else hold on dead reckoning, then level and ask the autopilot to land."""
        m, fs = self.state, self.failsafe_state
        t = inp.t_s
        v = inp.vehicle
        if fs.heartbeat and inp.vehicle_fresh and v is not None:
            return self._descend_here(inp)
        if v is not None and fs.hold is not None and t - m.since_s < self.ctl.cfg.mission.failsafe_land_after_s:
            # brake (time-optimal, inside the volume) and hold, on the dead-reckoned state
            return self.ctl.hover_law.go_to(inp, fs.hold, Mode.FAILSAFE, m.reason + ": holding on dead reckoning")
        out = self._level_descend(inp, Mode.FAILSAFE, m.reason)
        actions = self._action(t, Action.LAND) if inp.armed and inp.offboard else ()
        return dataclasses.replace(out, reason=m.reason + ": levelled, LAND requested", actions=actions)

    def _descend_here(self, inp: TickInput) -> TickOutput:
        """Descend at LAND_SPEED_MPS above where the FAILSAFE began; on the floor, idle and disarm."""
        law = self.ctl.hover_law
        m, fs = self.state, self.failsafe_state
        v = inp.vehicle
        assert v is not None and fs.hold is not None
        floor = self.ctl.home_point[2]
        if v.position[2] < floor + 0.03 and abs(v.velocity[2]) < 0.1:
            thrust, rates = law.command(FIXED_ZERO, v.t_s, v.R)
            return TickOutput(inp.t_s, Mode.FAILSAFE, m.reason + ": on the ground, disarming", True, thrust,
                              rates, actions=self._action(inp.t_s, Action.DISARM))
        sp = np.array([fs.hold[0], fs.hold[1], v.position[2] - LAND_SPEED_MPS * 0.25])
        thrust, rates = law.linear_law(v, sp, np.array([0.0, 0.0, -LAND_SPEED_MPS]))
        return TickOutput(inp.t_s, Mode.FAILSAFE, m.reason + ": descending on the mocap track", True, thrust, rates)

    def _level_descend(self, inp: TickInput, mode: Mode, reason: str) -> TickOutput:
        """Failsafe setpoint: level the thrust axis, thrust a little under hover: a slow descent."""
        ctl = self.ctl
        v = inp.vehicle
        thrust, rates = ctl.hover_law.command(CommandLaw(LawKind.LEVEL, thrust=max(ctl.limits.a_min, 0.9 * ctl.g)),
                                              self._effect_time(inp), np.eye(3) if v is None else v.R)
        return TickOutput(inp.t_s, mode, reason + ": levelling and descending", True, thrust, rates)

    # ------------------------------------------------------------------ helpers

    def _hold_or_idle(self, inp: TickInput, reason: str, actions: tuple[Action, ...]) -> TickOutput:
        """While asking for offboard: armed and airborne, stream the hover law towards the hover point;
        on the ground, idle setpoints.

        The vehicle flies a failsafe of its own meanwhile, switches back at any moment and then
        follows our last setpoint, before its heartbeat tells us so. The setpoint must be right
        whether it is flown or not: the linear law is, from the measured state alone, its acceleration
        bounded (HOVER_ACC_LIMIT) and its integral frozen. A to-rest plan is not: each starts from the
        last one's acceleration reference, which nobody flew, and that chain had wound up within 0.3 s
        to full thrust and a 6-8 rad/s roll, which PX4, given offboard back after a 1 s uplink loss,
        flew 0.79 m out of the volume (fault campaign); started from the measured acceleration instead,
        the plans fought the vehicle's lag once it flew them and climbed it to 9-12 m."""
        ctl = self.ctl
        v = inp.vehicle
        if inp.armed and inp.vehicle_fresh and v is not None and v.position[2] > ctl.home_point[2] + AIRBORNE_M:
            out = ctl.hover_law.linear_to(inp, ctl.hover_point, self.state.mode, reason)
            return dataclasses.replace(out, actions=actions)
        return self.idle(inp, True, reason, actions)

    def idle(self, inp: TickInput, send: bool, reason: str, actions: tuple[Action, ...] = ()) -> TickOutput:
        """Setpoints that keep the stream alive without moving: minimum thrust, zero rates."""
        thrust, rates = self.ctl.hover_law.command(FIXED_ZERO, self._effect_time(inp), None)
        return TickOutput(inp.t_s, self.state.mode, reason, send, thrust, rates, actions=actions)

    def _effect_time(self, inp: TickInput) -> float:
        """When this tick's command takes effect [s]: the estimate's time, else tick + command latency."""
        return inp.vehicle.t_s if inp.vehicle is not None else inp.t_s + self.ctl.cfg.controller.command_latency_s

    def _action(self, t: float, action: Action) -> tuple[Action, ...]:
        """``action``, unless one was asked for less than ACTION_RETRY_S ago."""
        if t - self.state.last_action_s >= ACTION_RETRY_S:
            self.state.last_action_s = t
            return (action,)
        return ()

    def _settled(self, inp: TickInput, goal: np.ndarray) -> bool:
        m = self.state
        v = inp.vehicle
        assert v is not None
        ok = (float(np.linalg.norm(v.position - goal)) < SETTLED_M
              and float(np.linalg.norm(v.velocity)) < SETTLED_SPEED)
        if not ok:
            m.settled_since_s = None
            return False
        if m.settled_since_s is None:
            m.settled_since_s = inp.t_s
        return inp.t_s - m.settled_since_s >= self.ctl.cfg.mission.settle_time_s

    def above_floor(self, v: VehicleEstimate) -> bool:
        """Whether the vehicle is above the flight volume's floor (below it is take-off and landing)."""
        return float(v.position[2]) >= float(self.ctl.flight_volume.lo[2])

    def enter(self, mode: Mode, t: float, reason: str) -> None:
        """Change to ``mode`` for ``reason``; leaving the modes that take throws gives up the throw
        being judged."""
        m = self.state
        if mode not in WATCHING_MODES and mode is not Mode.INTERCEPT:
            self.ctl.interception.leave_watching(t, reason)
        if mode is not m.mode:
            m.transitions.append((t, m.mode.value, mode.value, reason))
        m.mode = mode
        m.since_s = t
        m.reason = reason
        m.last_action_s = -1e9
        if mode in (Mode.HOVER, Mode.TAKEOFF, Mode.RECOVER, Mode.LAND):
            m.settled_since_s = None
