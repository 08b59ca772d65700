"""The controller: a pure tick (time + estimates in, command + reason out) and the mission.

Each tick the whole maneuver is replanned from the estimated state at the
moment the command takes effect (tick time + known command latency): the
planner is the paper's implicit feedback law. Around it:

* Hover: near the hover point the time-optimal bang-bang law chatters (a
  limit cycle from switching on tiny errors), so inside a small capture
  region the command comes from a linear law instead (a PID on position with a
  triple pole, its integral a learnt acceleration offset; thrust axis steered by
  attitude feedback). Outside it, and for
  take-off and return, ``plan_to_rest``. The two are switched with hysteresis.
* Throws: the throw lifecycle (``gcs.mission.throw``) says whether a throw is
  in flight and gives its prediction; it survives tracking-invalid frames,
  occlusions and ball-filter restarts, and every throw ends with a stated
  reason. A throw is detected the first tick its predicted ball is above
  ``mission.detect_height_m``; the interception time is then chosen by a scan
  spread over ticks (``gcs.mission.timing.TimingScan``) while the vehicle
  keeps hovering, so that no tick stalls.
* Interception: ``plan_interception`` towards the ball position predicted at
  the fixed interception time; the time stays fixed while the point moves and
  while it is feasible. If the fixed time becomes infeasible the time is
  chosen again (the same spread scan, flying best effort meanwhile); if
  nothing is feasible, the attempt is abandoned and said so.
* Command: thrust and body rates of eqs. (5)-(8) at the plan's start, plus an
  explicit attitude-error term (``controller.attitude_gain_per_s``) turning
  the measured thrust axis towards the planned one, and a yaw-rate law.
* Command law: every tick also leaves how its command was made, as a
  :class:`CommandLaw` of the attitude and the time (the plan's acceleration
  and jerk read at the time, or the linear law's, or a fixed command).
  :meth:`Controller.reflex` evaluates it on a fresh attitude without a tick:
  the loop sends that the moment a mocap frame arrives and runs the tick
  after it (``controller.command_first``; see ``gcs.loop``). Each tick checks
  that its law reproduces its own command, bit for bit.

Mission: WAIT (mocap and heartbeat) -> PRESTREAM (setpoints before offboard)
-> OFFBOARD -> ARM -> TAKEOFF -> HOVER <-> INTERCEPT -> RECOVER -> HOVER ...
-> LAND -> DONE. Faults (DESIGN section 7, docs/design.md table of failsafes):
vehicle track stale -> FAILSAFE: hold the position where the track was lost
on the dead-reckoned state (the estimator predicts with the commands sent),
and once it has been gone for ``mission.failsafe_land_after_s`` level and ask
the autopilot to LAND (its own estimator lands it); heartbeat lost with the
track still fresh -> FAILSAFE: descend where it is on the track and disarm
on the ground (our setpoints may still reach the vehicle); both resume when
track and heartbeat are back: a FAILSAFE that began in the air (HOVER,
INTERCEPT, RECOVER) with the vehicle still above the volume's floor resumes in
RECOVER to its quickest stop, then HOVER (so a throw released just after the
fault is taken), any other resumes the take-off. The vehicle leaving offboard while airborne
(its own failsafe) -> keep streaming the hover command and ask for offboard
again (never zero thrust in the air). The vehicle seen outside the flight volume
(sides or ceiling) -> the interception, the learnt hover offset and the plan
reference are dropped and it is flown back inside; that offset is also dropped
whenever control is regained (it is learnt only while the vehicle flies our
setpoints). Plan infeasible or out of volume ->
refuse the throw (or abandon it) and keep hovering. Every change of state
carries a reason, and MAVLink actions (offboard, arm, disarm, land) are
requested through the output, never performed here.

Where each part lives: ``gcs.mission.boundary`` (the tick's input and output, the command law, the
actions, the throw record), ``gcs.mission.modes`` (the modes and the mode machine, faults first),
``gcs.mission.interception`` (detection, judgement, the interception tick), ``gcs.mission.recovery``
(stopping after an interception, RECOVER) and ``gcs.mission.hover_law`` (the command laws and the
clamp). :class:`Controller` joins them and is the one entry point.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np

from gcs.config import Config
from gcs.mission.boundary import (FIXED_ZERO, Action, CommandLaw, LawKind, ThrowRecord, TickInput, TickOutput,
                                  VehicleEstimate)
from gcs.mission.hover_law import COMMAND_RATE_FACTOR, LAW_MAX_AGE_S, HoverLaw
from gcs.mission.interception import CHOICE_MARGIN, NO_TIME_LEFT, THROWS_KEPT, Interception
from gcs.mission.modes import TRANSITIONS_KEPT, WATCHING_MODES, Mode, ModeMachine
from gcs.mission.recovery import Recovery
from gcs.mission.throw import ThrowTracker
from gcs.planning import VehicleLimits, Volume

__all__ = ["Action", "COMMAND_RATE_FACTOR", "CommandLaw", "Controller", "FIXED_ZERO", "LAW_MAX_AGE_S", "LawKind",
           "Mode", "NO_TIME_LEFT", "THROWS_KEPT", "TRANSITIONS_KEPT", "ThrowRecord", "TickInput", "TickOutput",
           "VehicleEstimate", "WATCHING_MODES"]


class Controller:
    """The mission state machine around the planner. Pure: no I/O, time comes in the input."""

    def __init__(self, config: Config, throws: int | None = None) -> None:
        self.cfg = config
        self.limits = VehicleLimits.from_config(config.vehicle, config.mission.cz_margin)
        # throws are chosen with a margin below the limits, so the tracking has slack left
        lim = self.limits
        self.choice_limits = VehicleLimits(min(lim.a_min + 0.5, 0.5 * (lim.a_min + lim.g)),
                                           lim.g + CHOICE_MARGIN * (lim.a_max - lim.g),
                                           tuple(CHOICE_MARGIN * j for j in lim.j_max), lim.omega_max, lim.g,
                                           lim.tilt_max, lim.cz_margin)
        # the volume the vehicle must stay in (geofence, failsafe hold) and the smaller one plans keep
        # to: the difference is the room left for tracking error (1 mm over the ceiling was seen
        # with plans made to the full volume, under 50 ms of mocap delay jitter)
        self.flight_volume = Volume.from_config(config.arena)
        self.plan_volume = self.flight_volume.shrunk(config.arena.plan_margin_m)
        self.hover_point = np.array(config.arena.hover_point_m, dtype=float)
        self.home_point = np.array(config.arena.home_point_m, dtype=float)
        self.throws_wanted = config.mission.throws if throws is None else throws
        self.g = config.vehicle.g_mps2
        self.stop_requested = False
        self.events: list[str] = []
        """This tick's one-off happenings, joined into its output's event."""
        self.throws = ThrowTracker.from_config(config)
        self.hover_law = HoverLaw(config, self.limits, self.plan_volume)
        # the take-off's climb below the thrust limit (mission.takeoff_thrust_fraction): no deadline to
        # meet, and room for the thrust-map error not yet learnt
        self.takeoff_limits = dataclasses.replace(
            lim, a_max=lim.g + config.mission.takeoff_thrust_fraction * (lim.a_max - lim.g))
        self.modes = ModeMachine(self)
        self.interception = Interception(self, self.throws)
        self.recovery = Recovery(self)

    # ------------------------------------------------------------------ public

    @property
    def mode(self) -> Mode:
        return self.modes.state.mode

    @property
    def transitions(self) -> list[tuple[float, str, str, str]]:
        """The latest mode changes: (t [s], from, to, reason)."""
        return list(self.modes.state.transitions)

    @property
    def stats(self) -> dict:
        n = self.interception.tally
        return dict(detected=n.detected, feasible_at_detection=n.feasible, attempted=n.attempted,
                    declined=n.declined, throws_seen=self.throws.throw_id, t_hat_rechosen=n.rechosen)

    @property
    def throw_records(self) -> list[ThrowRecord]:
        """One record per detected throw, oldest first (bounded)."""
        return list(self.interception.tally.log)

    def throw_records_after(self, count: int) -> tuple[list[ThrowRecord], int]:
        """(The records made after the first ``count`` that are still kept, oldest first; how many
        were made in all): a reader that keeps the total gets only new ones, even past the bound."""
        log = self.interception.tally.log
        new = min(log.total - count, len(log))
        return list(itertools.islice(reversed(log), max(new, 0)))[::-1], log.total

    def request_land(self) -> None:
        self.stop_requested = True

    @property
    def law(self) -> CommandLaw | None:
        """How the last tick's command was made (None: it sent none)."""
        return self.hover_law.state.kept

    @property
    def law_mismatches(self) -> int:
        """Ticks whose command no law reproduced (a bug: logged, the command held)."""
        return self.hover_law.state.mismatches

    def reflex(self, t_s: float, R: object) -> tuple[float, tuple[float, float, float]] | None:
        """The last tick's command law on a fresh attitude: no planning, no change of state.

        ``t_s`` is the command-effect time [s] (as ``VehicleEstimate.t_s``), ``R`` the attitude
        (R_arena_flu) predicted to it. None when the last tick sent nothing or its law is more than
        LAW_MAX_AGE_S from ``t_s`` (either way: a tick plans ahead to when its law will be used, and
        a frame may come early). The loop sends this the moment a frame arrives; the tick that
        follows replans from the frame and leaves the law for the next one.
        """
        return self.hover_law.reflex(t_s, R)

    def tick(self, inp: TickInput) -> TickOutput:
        """One controller update: the throw lifecycle first, then the mission."""
        self.events = []
        self.interception.begin_tick(inp)
        self.hover_law.begin_tick(inp.armed and inp.offboard and inp.link_alive)
        if inp.vehicle_fresh:
            self.modes.state.bridging = False
        out = self.modes.tick(inp)
        mismatch = self.hover_law.keep_law(out)
        if mismatch:
            self.events.append(mismatch)
        if self.events:
            out = dataclasses.replace(out, event="; ".join(self.events + ([out.event] if out.event else [])))
        ic = self.interception
        if not ic.multi.several:
            return dataclasses.replace(out, throw=ic.throw, scan_step=ic.judging.tick_scan_step)
        return dataclasses.replace(out, throw=ic.throw, scan_step=ic.judging.tick_scan_step,
                                   throws=ic.multi.in_flight(), chain_choice=ic.multi.tick_choice)

    # ------------------------------------------------------------------ shared by the parts

    def plan_volume_at(self, v: VehicleEstimate) -> Volume:
        """The volume a plan from the vehicle state ``v`` keeps to: the planning volume, grown to hold
        the vehicle where tracking error has carried it past it (the plan may not go farther out)."""
        return self.plan_volume.grown_to(v.position)
