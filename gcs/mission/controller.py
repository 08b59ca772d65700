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
-> LAND -> DONE. Faults (DESIGN section 7, README table of failsafes):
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
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import itertools
import math
from dataclasses import dataclass, field

import numpy as np

from gcs.config import Config
from gcs.io import frames
from gcs.mission.throw import BallView, EndReason, ThrowStatus, ThrowTracker
from gcs.mission.timing import TimingChoice, TimingScan
from gcs.planning import (InterceptionPlan, PlanStatus, VehicleLimits, Volume, plan_interception, plan_to_rest,
                          plan_with_bounds, stopping_point, thrust_and_rates)
from gcs.planning.finish import plan_arrival, plan_arrival_along
from gcs.streaming_stats import RecentLog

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


@dataclass(frozen=True)
class VehicleEstimate:
    """What the controller needs of the vehicle, at ``t_s`` (arena frame, z up)."""

    t_s: float
    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    R: np.ndarray  # FLU body in arena


@dataclass(frozen=True)
class TickInput:
    """Everything one tick sees. ``vehicle`` is predicted to the command-effect time."""

    t_s: float
    vehicle: VehicleEstimate | None
    vehicle_fresh: bool
    link_alive: bool
    armed: bool
    offboard: bool
    ball: BallView | None = None  # what the ball estimator says now (the throw lifecycle reads it)
    vehicle_age_s: float | None = None
    """Time since the last vehicle pose's frame [s] (None: none yet). ``vehicle_fresh`` is the loop's
    natnet.stale_timeout_s rule; in the air the controller flies on up to natnet.prediction_bridge_s
    of silence on the dead-reckoned state."""


@dataclass(frozen=True)
class TickOutput:
    """The command (when ``send``) and why."""

    t_s: float
    mode: Mode
    reason: str
    send: bool
    thrust_mps2: float
    body_rates_flu_radps: tuple[float, float, float]
    actions: tuple[str, ...] = ()
    plan: InterceptionPlan | None = None
    t_hat_s: float | None = None
    target_m: tuple[float, float, float] | None = None
    timing: TimingChoice | None = None
    event: str = ""  # one-off happenings worth a log line (throw accepted / refused / abandoned)
    throw: ThrowStatus | None = None  # the throw lifecycle after this tick
    scan_step: int = 0  # > 0: this tick ran that step of an interception-time scan (detection or re-choice)
    finish: str = ""
    """INTERCEPT: "pass_through" (the paper's plan through the point at t_hat), or the mission.finish
    arrival ("arrive_hold", "arrive_along") this tick flew; "" in other modes."""
    on_arrival: bool = False
    """Set by the loop: the command fields are what it sent when the frame arrived (the previous tick's
    law on this frame's attitude, ``controller.command_first``), not this tick's own command."""


@dataclass(frozen=True)
class CommandLaw:
    """How a tick's command follows from the attitude and the time, until the next tick replaces it.

    ``kind``: "plan" (acceleration and jerk read from ``plan`` at ``t - t0_s + lookahead``, less the
    fed-forward ``offset``), "linear" (the hover law's acceleration ``acc + jerk (t - t0_s)`` and its
    jerk), "level" (thrust ``thrust``, attitude levelled, no yaw rate) or "fixed" (``thrust`` and
    ``rates`` as they are). ``t0_s`` is the command-effect time of the tick that made it [s].
    """

    kind: str
    t0_s: float = 0.0
    plan: InterceptionPlan | None = None
    acc: tuple[float, float, float] = (0.0, 0.0, 0.0)
    jerk: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)
    thrust: float = 0.0
    rates: tuple[float, float, float] = (0.0, 0.0, 0.0)


FIXED_ZERO = CommandLaw("fixed")
"""Minimum thrust, zero rates: the idle setpoint."""

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)

FINISH_TEXT = {"arrive_hold": "arriving at rest before it", "arrive_along": "arriving along the ball's path"}
"""How an interception ends where mission.finish's arrival can be flown (else: through the point at t_hat)."""

WATCHING_MODES = (Mode.TAKEOFF, Mode.HOVER, Mode.RECOVER)
"""The airborne modes that watch for throws (and keep a scan running across their changes)."""
NO_TIME_LEFT = "no candidate time ahead"
"""The scan's verdict when no candidate interception time is left: a refusal that is final."""

LAW_MAX_AGE_S = 0.05
"""A law more than this [s] from its effect time is not used by :meth:`Controller.reflex`: it
described the vehicle as a tick saw it that long ago (ticks come at least every two control
periods, so only a stalled loop leaves one this old)."""


@dataclass(frozen=True)
class ThrowRecord:
    """What the controller did with one throw (for summaries; hits are the simulator's to count)."""

    throw_id: int
    detected_s: float                  #: tick at which the scan started
    decision: str                      #: "accepted", "refused" or "lost" (the throw ended during the scan)
    reason: str
    feasible: bool                     #: the scan found a flyable plan at detection
    reachable: bool                    #: some candidate passed the split search
    t_hat_s: float | None
    scan_steps: int                    #: ticks the scan took (the last judgement's)
    ended: str = ""                    #: the lifecycle's end reason, once known
    judgements: int = 1                #: scans that judged the throw (a refusal is judged again while time is left)
    decided_s: float | None = None     #: tick of the last judgement [s]
    first_reason: str = ""             #: the first judgement's verdict (a later one may differ)
    mode_at_detection: str = ""        #: the mission mode the throw was first seen in (take-off, hover, recover)


TRANSITIONS_KEPT = 1000  # mode changes remembered (t, from, to, reason); bounded for long flights
THROWS_KEPT = 10000  # throw records remembered; bounded for long flights


@dataclass
class _Memory:
    """Mutable mission state (kept inside the controller, never shared)."""

    mode: Mode = Mode.WAIT
    since_s: float = 0.0
    last_action_s: float = -1e9
    stream_start_s: float | None = None
    hover_linear: bool = False
    settled_since_s: float | None = None
    t_hat_s: float | None = None
    bounds: object = None  # per-axis bounds of the last interception plan (best-effort fallback)
    rest_point: np.ndarray | None = None
    handled_throw: int | None = None
    judgements: int = 0  # scans of the handled throw so far (it is judged again while refused and time is left)
    rejudge_reason: str = ""  # the handled throw's last refusal, while it waits to be judged again
    passed_by: int | None = None  # a throw seen while the vehicle could not take it (below the floor), said once
    detect_mode: str = ""  # the mode the handled throw was detected in
    choice_target: np.ndarray | None = None  # the predicted point at t_hat when t_hat was last judged
    rechosen: int = 0  # times an accepted t_hat was chosen again as clearly better
    intercept_throw: int | None = None  # the throw being intercepted
    abandoned: tuple[int, float] | None = None  # (throw, t_hat) of an interception given up before its time
    throws_done: int = 0
    attempted: int = 0
    declined: int = 0
    feasible: int = 0
    reason: str = ""
    failsafe_heartbeat: bool = False  # the current FAILSAFE is for a lost heartbeat (track fresh)
    failsafe_hold: np.ndarray | None = None  # where the vehicle was when the FAILSAFE began
    failsafe_airborne: bool = False  # the current FAILSAFE began in HOVER, INTERCEPT or RECOVER
    transitions: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TRANSITIONS_KEPT))
    throw_log: RecentLog = field(default_factory=lambda: RecentLog(THROWS_KEPT))


CHOICE_MARGIN = 0.85  # fraction of thrust-above-hover and jerk used when choosing t_hat
BEST_EFFORT_MAX_M = 0.08  # aim shifts up to this are flown at the fixed split (below the hit radius) ...
BEST_EFFORT_HORIZON_S = 0.25  # ... and any shift this close to impact (re-choosing then is pointless)
HOVER_ENTER_M = 0.15
HOVER_EXIT_M = 0.35
HOVER_ENTER_SPEED = 0.5
HOVER_ACC_LIMIT = 4.0  # m/s^2, linear-law acceleration clip
COMMAND_RATE_FACTOR = 1.5
"""Roll/pitch-rate commands are clamped to this times vehicle.body_rate_max_radps: plans keep to the
limit, the attitude feedback on top may pass it (17-19 % of interception ticks in the default
profile reach the clamp), and the preflight warns when the airframe's rate limits lie below it."""
SETTLED_M = 0.1
SETTLED_SPEED = 0.2
LAND_SPEED_MPS = 0.4
ACTION_RETRY_S = 1.0
AIRBORNE_M = 0.15  # estimated height above the floor over which the vehicle counts as flying
FAILSAFE_INSET_M = 0.5  # the FAILSAFE hold point is kept this far inside the flight volume
GEOFENCE_MARGIN_M = 0.2  # estimated position this far outside the flight volume (sides, ceiling): react
OFFSET_FF_MAX_MPS2 = 1.0  # per axis: the learnt offset fed forward into planned flight (a thrust map
# wrong by more than ~10 % of g is a config error; a larger feed-forward, wrong, outruns the to-rest plans)


class Controller:
    """The mission state machine around the planner. Pure: no I/O, time comes in the input."""

    def __init__(self, config: Config, throws: int | None = None) -> None:
        self.cfg = config
        self.limits = VehicleLimits.from_config(config.vehicle)
        # throws are chosen with a margin below the limits, so the tracking has slack left
        lim = self.limits
        self.choice_limits = VehicleLimits(min(lim.a_min + 0.5, 0.5 * (lim.a_min + lim.g)),
                                           lim.g + CHOICE_MARGIN * (lim.a_max - lim.g),
                                           tuple(CHOICE_MARGIN * j for j in lim.j_max), lim.omega_max, lim.g,
                                           lim.tilt_max)
        # the volume the vehicle must stay in (geofence, failsafe hold) and the smaller one plans keep
        # to: the difference is the room left for tracking error (1 mm over the ceiling was seen
        # with plans made to the full volume, under 50 ms of mocap delay jitter)
        self.flight_volume = Volume.from_config(config.arena)
        self.plan_volume = self.flight_volume.shrunk(config.arena.plan_margin_m)
        self.hover_point = np.array(config.arena.hover_point_m, dtype=float)
        self.home_point = np.array(config.arena.home_point_m, dtype=float)
        self.throws_wanted = config.mission.throws if throws is None else throws
        self.g = config.vehicle.g_mps2
        c = config.controller
        self.att_gain = c.attitude_gain_per_s
        self.over_rate_factor = c.over_rate_factor
        self.lookahead = c.lookahead_s
        self.yaw_gain = c.yaw_gain_per_s
        self.yaw_sp = math.radians(c.yaw_setpoint_deg)
        w = 2.5 * c.hover_position_gain  # triple pole of the linear hover law [rad/s]
        self.kp, self.kd, self.ki = 3.0 * w * w, 3.0 * w, w ** 3
        self.tick_dt = 1.0 / c.rate_hz
        self._ref_plan: InterceptionPlan | None = None  # previous plan: the acceleration reference
        self._ref_t0 = 0.0
        self._integral = np.zeros(3)  # hover law integral: a learnt acceleration offset (thrust-map error)
        self._integral_t: float | None = None
        self._in_control = False  # this tick, our setpoints are what the vehicle flies (armed, offboard, link)
        self._outside = False     # the vehicle is outside the flight volume (the excursion was reported)
        self._bridging = False    # flying an interception on prediction through a mocap gap (said once)
        self.m = _Memory()
        self.stop_requested = False
        self.throws = ThrowTracker.from_config(config)
        self._throw: ThrowStatus = self.throws.update(None, 0.0)
        self._scan: TimingScan | None = None      # the detection scan in progress
        self._rescan: TimingScan | None = None    # a re-choice in progress during an interception
        self._better: TimingScan | None = None    # a fresh judgement of a moved prediction (mission.rechoose_*)
        self._events: list[str] = []
        self._scan_start_s = 0.0  # tick at which the detection scan in progress started
        self._tick_scan_step = 0  # scan step made in this tick (0: none)
        self._law: CommandLaw | None = None  # how the last tick's command was made (None: it sent nothing)
        self._made: tuple[CommandLaw, float, tuple] | None = None  # this tick's last (law, thrust, rates)
        self.law_mismatches = 0  # ticks whose command no law reproduced (a bug: logged, the command held)

    # ------------------------------------------------------------------ public

    @property
    def mode(self) -> Mode:
        return self.m.mode

    @property
    def transitions(self) -> list[tuple[float, str, str, str]]:
        """The latest mode changes: (t [s], from, to, reason)."""
        return list(self.m.transitions)

    @property
    def stats(self) -> dict:
        m = self.m
        return dict(detected=m.throws_done, feasible_at_detection=m.feasible, attempted=m.attempted,
                    declined=m.declined, throws_seen=self.throws.throw_id, t_hat_rechosen=m.rechosen)

    @property
    def throw_records(self) -> list[ThrowRecord]:
        """One record per detected throw, oldest first (bounded)."""
        return list(self.m.throw_log)

    def throw_records_after(self, count: int) -> tuple[list[ThrowRecord], int]:
        """(The records made after the first ``count`` that are still kept, oldest first; how many
        were made in all): a reader that keeps the total gets only new ones, even past the bound."""
        log = self.m.throw_log
        new = min(log.total - count, len(log))
        return list(itertools.islice(reversed(log), max(new, 0)))[::-1], log.total

    def request_land(self) -> None:
        self.stop_requested = True

    @property
    def law(self) -> CommandLaw | None:
        """How the last tick's command was made (None: it sent none)."""
        return self._law

    def reflex(self, t_s: float, R: object) -> tuple[float, tuple[float, float, float]] | None:
        """The last tick's command law on a fresh attitude: no planning, no change of state.

        ``t_s`` is the command-effect time [s] (as ``VehicleEstimate.t_s``), ``R`` the attitude
        (R_arena_flu) predicted to it. None when the last tick sent nothing or its law is more than
        LAW_MAX_AGE_S from ``t_s`` (either way: a tick plans ahead to when its law will be used, and
        a frame may come early). The loop sends this the moment a frame arrives; the tick that
        follows replans from the frame and leaves the law for the next one.
        """
        law = self._law
        if law is None or not abs(t_s - law.t0_s) <= LAW_MAX_AGE_S:
            return None
        return self._law_command(law, t_s, R)

    def tick(self, inp: TickInput) -> TickOutput:
        """One controller update: the throw lifecycle first, then the mission."""
        self._events = []
        self._made = None
        self._note_throw(self.throws.update(inp.ball, inp.t_s))
        ab = self.m.abandoned
        if ab is not None and (self._throw.throw_id != ab[0] or not self._throw.in_flight):
            self.m.abandoned = None
        elif ab is not None and inp.t_s >= ab[1]:
            # an interception given up early still ends its throw at its time: the ball may have been
            # knocked by the vehicle anyway, and its new flight is not a new throw
            self.m.abandoned = None
            self._note_throw(self.throws.end(inp.t_s, EndReason.INTERCEPTION_PASSED, "after an abandoned attempt"))
        self._tick_scan_step = 0
        in_control = inp.armed and inp.offboard and inp.link_alive
        if in_control and not self._in_control:
            # control (re)gained: what was learnt while flying our setpoints before the gap is stale (the
            # integral may have wound up while the vehicle, unknown to us yet, flew its own failsafe)
            self._forget_learnt()
        self._in_control = in_control
        if inp.vehicle_fresh:
            self._bridging = False
        out = self._tick(inp)
        self._keep_law(out)
        if self._events:
            out = dataclasses.replace(out, event="; ".join(self._events + ([out.event] if out.event else [])))
        return dataclasses.replace(out, throw=self._throw, scan_step=self._tick_scan_step)

    def _keep_law(self, out: TickOutput) -> None:
        """The law that made this tick's command, kept for :meth:`reflex`; checked to be the one
        that made the command sent (a command made otherwise is held fixed, and said: a bug)."""
        if not out.send:
            self._law = None
            return
        made = self._made
        if made is not None and made[1] == out.thrust_mps2 and made[2] == out.body_rates_flu_radps:
            self._law = made[0]
            return
        self.law_mismatches += 1
        self._events.append("command law: no law made this tick's command; held fixed until the next tick")
        self._law = CommandLaw("fixed", out.t_s, thrust=out.thrust_mps2, rates=out.body_rates_flu_radps)

    def _note_throw(self, st: ThrowStatus) -> None:
        self._throw = st
        self._events.extend(st.events)
        log = self.m.throw_log
        for tid, reason in st.ended:  # the end reason goes into the record of that throw
            if log and log[-1].throw_id == tid and not log[-1].ended:
                log[-1] = dataclasses.replace(log[-1], ended=reason.value)

    def _tick(self, inp: TickInput) -> TickOutput:
        m = self.m
        t = inp.t_s
        # ---------------- faults first
        if m.mode not in (Mode.WAIT, Mode.PRESTREAM, Mode.DONE):
            if not inp.link_alive and m.mode is not Mode.FAILSAFE:
                return self._failsafe(inp, "vehicle heartbeat lost")
            if not inp.vehicle_fresh and m.mode is not Mode.FAILSAFE and not self._bridged(inp):
                return self._failsafe(inp, "vehicle mocap track lost or stale")
        mode = m.mode
        if mode is Mode.FAILSAFE:
            if inp.link_alive and inp.vehicle_fresh and inp.vehicle is not None:
                if inp.armed and inp.offboard:
                    m.t_hat_s = None
                    if m.failsafe_airborne and self._above_floor(inp.vehicle):
                        # come to rest where it can stop soonest, then hover: a throw can be taken as
                        # soon as it is slow, not after the take-off's settle at the hover point
                        m.rest_point = self._quickest_rest(inp.vehicle)
                        self._enter(Mode.RECOVER, t, "track and link back: resuming in the air")
                    else:
                        m.rest_point = None
                        self._enter(Mode.TAKEOFF, t, "track and link back: resuming the take-off")
                elif inp.armed:
                    self._enter(Mode.OFFBOARD, t, "track and link back, vehicle left offboard: requesting it again")
                else:
                    self._enter(Mode.WAIT, t, "track and link back, vehicle disarmed: starting over")
            else:
                return self._failsafe_command(inp)
            mode = m.mode
        if mode is Mode.WAIT:
            if inp.vehicle_fresh and inp.link_alive and inp.vehicle is not None:
                self._enter(Mode.PRESTREAM, t, "mocap and heartbeat present")
                m.stream_start_s = t
            else:
                return self._idle(inp, False, "waiting for " + ", ".join(
                    x for x, ok in (("mocap", inp.vehicle_fresh), ("heartbeat", inp.link_alive)) if not ok))
        if m.mode is Mode.PRESTREAM:
            if t - (m.stream_start_s or t) >= self.cfg.mavlink.setpoint_prestream_s:
                self._enter(Mode.OFFBOARD, t, "setpoints streamed; requesting offboard")
            else:
                return self._idle(inp, True, "streaming setpoints before offboard")
        if m.mode is Mode.OFFBOARD:
            if inp.offboard:
                self._enter(Mode.ARM, t, "offboard confirmed; arming")
            else:
                return self._hold_or_idle(inp, "requesting offboard", self._action(t, "offboard"))
        if m.mode is Mode.ARM:
            if inp.armed:
                self._enter(Mode.TAKEOFF, t, "armed; taking off to the hover point")
            else:
                return self._idle(inp, True, "arming", self._action(t, "arm"))
        if not inp.armed and m.mode not in (Mode.DONE, Mode.LAND):
            self._enter(Mode.WAIT, t, "vehicle disarmed unexpectedly")
            return self._idle(inp, False, m.reason)
        if inp.armed and not inp.offboard and m.mode not in (Mode.DONE, Mode.LAND):
            self._enter(Mode.OFFBOARD, t, "vehicle left offboard; requesting it again")
            return self._hold_or_idle(inp, m.reason, self._action(t, "offboard"))
        assert inp.vehicle is not None
        if m.mode in (Mode.TAKEOFF, Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER) and self._geofence(inp):
            if m.mode is Mode.INTERCEPT:
                return self._stop_intercept(inp, "left the flight volume; coming to rest")
        if m.mode is Mode.TAKEOFF:
            return self._takeoff(inp)
        if m.mode is Mode.HOVER:
            return self._hover(inp)
        if m.mode is Mode.INTERCEPT:
            return self._intercept(inp)
        if m.mode is Mode.RECOVER:
            return self._recover(inp)
        if m.mode is Mode.LAND:
            return self._land(inp)
        return self._idle(inp, False, "mission done")

    # ------------------------------------------------------------------ states

    def _takeoff(self, inp: TickInput) -> TickOutput:
        out = self._watch(inp, lambda why: self._go_to(inp, self.hover_point, Mode.TAKEOFF, why, use_volume=False),
                          "taking off")
        if out.mode is Mode.TAKEOFF and self.m.hover_linear and self._settled(inp, self.hover_point):
            self._enter(Mode.HOVER, inp.t_s, "reached the hover point")
        return out

    def _hover(self, inp: TickInput) -> TickOutput:
        m = self.m
        t = inp.t_s
        st = self._throw
        if self._scan is None and not m.rejudge_reason and (
                self.stop_requested or (self.throws_wanted and m.throws_done >= self.throws_wanted
                                        and not st.in_flight)):
            self._enter(Mode.LAND, t, "throws done" if not self.stop_requested else "landing requested")
            return self._land(inp)
        return self._watch(inp, lambda why: self._go_to(inp, self.hover_point, Mode.HOVER, why), "hovering")

    def _watch(self, inp: TickInput, hold, idle_reason: str) -> TickOutput:
        """Watch for throws in an airborne mode (take-off, hover, recover): detect, judge (the scan,
        spread over ticks), judge again after a refusal while time is left, and intercept once a time is
        chosen. ``hold(reason)`` is the mode's own command, flown meanwhile.

        A throw is judged once the vehicle is above the flight volume's floor (a throw seen before
        that, during take-off, waits, and is said once) and once the throw's predicted position at the
        candidate times is known to within mission.judge_position_std_m (or the throw has been seen for
        mission.judge_wait_max_s). A refusal is not final: while the throw flies and a candidate time is
        left, the next tick judges it again on the estimate as it converges (mission.rejudge), with the
        same budget per tick as the first look (one scan step)."""
        m = self.m
        t = inp.t_s
        st = self._throw
        v = inp.vehicle
        assert v is not None
        mc = self.cfg.mission
        if m.rejudge_reason and not (st.in_flight and st.throw_id == m.handled_throw):
            self._refuse_finally(t, f"{m.rejudge_reason} (the throw ended: {self._why_ended(m.handled_throw)})")
        if self._scan is None and m.rejudge_reason:
            self._scan = self._new_scan()  # judged again from this tick's estimate
        if (self._scan is None and st.in_flight and m.handled_throw != st.throw_id
                and (not self.throws_wanted or m.throws_done < self.throws_wanted)
                and float(st.predict(np.array([t]))[0, 2]) > mc.detect_height_m):
            if not self._above_floor(v):
                if m.passed_by != st.throw_id:
                    m.passed_by = st.throw_id
                    self._events.append(f"throw {st.throw_id} seen while the vehicle is below the flight volume's "
                                        f"floor ({m.mode.value}): judged once it is inside")
            elif self._estimate_ready(st, t):
                # detected: the scan starts now and runs over the next ticks while the mode's command flies
                m.handled_throw = st.throw_id
                m.throws_done += 1
                m.judgements = 0
                m.rejudge_reason = ""
                m.detect_mode = m.mode.value
                self._scan = self._new_scan()
                self._scan_start_s = t
        if self._scan is not None:
            return self._scan_tick(inp, hold)
        return hold(idle_reason)

    def _bridged(self, inp: TickInput) -> bool:
        """A mocap gap in the air (take-off, hover, interception, recovery), flown on prediction
        (natnet.prediction_bridge_s); said once per gap. A delivery stall of 100-200 ms (frames then
        bunched, truly stamped) must not end a throw, nor the scan that judges one, while the
        dead-reckoned state still carries the vehicle."""
        age = inp.vehicle_age_s
        bridge = self.cfg.natnet.prediction_bridge_s
        ok = ((self.m.mode in WATCHING_MODES or self.m.mode is Mode.INTERCEPT) and inp.vehicle is not None
              and age is not None and age <= bridge)
        if ok and not self._bridging:
            self._events.append(f"mocap silent for {1e3 * age:.0f} ms in {self.m.mode.value}: flying on "
                                f"prediction (up to {1e3 * bridge:.0f} ms)")
        self._bridging = ok
        return ok

    def _estimate_ready(self, st: ThrowStatus, t: float) -> bool:
        """Whether the throw's prediction is good enough to judge it: its position std at the middle
        of the candidate times below mission.judge_position_std_m, or the throw seen for
        mission.judge_wait_max_s already (a throw must not wait past its chance)."""
        mc = self.cfg.mission
        if st.snapshot is None:
            return False
        if t - st.started_s >= mc.judge_wait_max_s:
            return True
        return st.position_std_m(t, mc.floor_height_m, mc.min_lead_time_s) <= mc.judge_position_std_m

    def _new_scan(self, rechoice_from_s: float | None = None, volume: Volume | None = None) -> TimingScan:
        """The detection scan: the strategy's time, with the margin limits, then the full ones (a throw
        feasible only at full limits is still taken). A re-choice during an interception takes the
        feasible time nearest the current one: the maneuver under way changes least (the middle of the
        feasible range, ticks into a maneuver, asked for a new one that tracking error then lost)."""
        return TimingScan(self.cfg.mission.strategy, [("margin", self.choice_limits), ("full limits", self.limits)],
                          self.plan_volume if volume is None else volume, nearest_to_s=rechoice_from_s)

    def _plan_volume(self, v: VehicleEstimate) -> Volume:
        """The volume a plan from the vehicle state ``v`` keeps to: the planning volume, grown to hold
        the vehicle where tracking error has carried it past it (the plan may not go farther out)."""
        return self.plan_volume.grown_to(v.position)

    def _geofence(self, inp: TickInput) -> bool:
        """True on the tick the vehicle is first seen outside the flight volume (sides or ceiling,
        by GEOFENCE_MARGIN_M; below its floor is take-off and landing). The beliefs that may have
        flown it there expire, so the to-rest plans that follow bring it back on the thrust map."""
        v = inp.vehicle
        assert v is not None
        p = np.asarray(v.position)
        lo, hi = np.asarray(self.flight_volume.lo), np.asarray(self.flight_volume.hi)
        out = max(float(np.max(lo[:2] - p[:2])), float(np.max(p[:2] - hi[:2])), float(p[2] - hi[2]))
        if out <= 0.0:
            self._outside = False
            return False
        if self._outside or out < GEOFENCE_MARGIN_M:
            return False
        self._outside = True
        self._forget_learnt()
        self._events.append(f"outside the flight volume by {out:.2f} m: learnt offset and reference dropped, "
                            f"returning inside")
        return True

    def _forget_learnt(self) -> None:
        """Drop the hover law's learnt offset and the previous plan's acceleration reference."""
        self._integral = np.zeros(3)
        self._integral_t = None
        self._ref_plan = None

    def _scan_step(self, scan: TimingScan, inp: TickInput) -> TimingChoice | None:
        v = inp.vehicle
        assert v is not None
        mc = self.cfg.mission
        a0 = self._a0(v)
        for _ in range(mc.scan_steps_per_tick):
            out = scan.step(v.t_s, v.position, v.velocity, a0, self._throw.predict, mc.floor_height_m,
                            mc.candidate_step_s, mc.min_lead_time_s)
            if out is not None:
                break
        self._tick_scan_step = scan.steps
        return out

    def _scan_tick(self, inp: TickInput, hold) -> TickOutput:
        """One step of the detection scan; the mode's command (``hold``) meanwhile, intercept once a
        time is chosen. A refusal waits to be judged again (see :meth:`_watch`), unless no candidate
        time is left."""
        m = self.m
        t = inp.t_s
        st = self._throw
        scan = self._scan
        assert scan is not None
        tid = m.handled_throw
        if not (st.in_flight and st.throw_id == tid):
            self._scan = None
            if m.rejudge_reason:
                self._refuse_finally(t, f"{m.rejudge_reason} (the throw ended: {self._why_ended(tid)})")
                return hold("hovering" if m.mode is Mode.HOVER else m.reason)
            why = f"throw {tid} ended during the scan ({self._why_ended(tid)})"
            self._record(tid, t, "lost", why, None, scan)
            return _with_event(hold(m.reason if m.mode is not Mode.HOVER else "hovering"), why)
        choice = self._scan_step(scan, inp)
        if choice is None:
            return hold(f"{m.mode.value}; choosing the interception time for throw {tid} (scan step {scan.steps}"
                        + (f", judgement {m.judgements + 1}" if m.judgements else "") + ")")
        self._scan = None
        m.judgements += 1
        accepted = choice.t_hat_s is not None
        self._record(tid, t, "accepted" if accepted else "refused", choice.reason, choice, scan)
        if accepted:
            m.attempted += 1
            m.feasible += 1
            m.bounds = None
            m.t_hat_s = choice.t_hat_s
            m.intercept_throw = tid
            m.rejudge_reason = ""
            m.choice_target = None if choice.plan is None else np.asarray(choice.plan.target, dtype=float)
            self._rescan = None
            self._better = None
            text = (f"throw {tid} accepted: {choice.reason}"
                    + (f" (judgement {m.judgements}, {t - self._scan_start_s:.3f} s after the first)"
                       if m.judgements > 1 else ""))
            self._enter(Mode.INTERCEPT, t, text)
            return _with_event(self._intercept(inp, timing=choice), text)
        out = hold("hovering" if m.mode is Mode.HOVER else m.reason)
        if self.cfg.mission.rejudge and not choice.reason.startswith(NO_TIME_LEFT):
            first = not m.rejudge_reason
            m.rejudge_reason = choice.reason
            if first:
                return _with_event(out, f"throw {tid} not accepted at the first look: {choice.reason}; judged again "
                                        f"as its estimate converges", timing=choice)
            return out
        self._refuse_finally(t, choice.reason)
        return dataclasses.replace(out, timing=choice)

    def _refuse_finally(self, t: float, reason: str) -> None:
        """The handled throw is refused for good (no time left, the throw ended, or mission.rejudge off)."""
        m = self.m
        m.declined += 1
        m.rejudge_reason = ""
        self._scan = None
        n = m.judgements
        self._events.append(f"throw {m.handled_throw} refused: {reason}"
                            + (f" (after {n} judgements over {t - self._scan_start_s:.3f} s)" if n > 1 else ""))

    def _record(self, tid: int | None, t: float, decision: str, reason: str, choice: TimingChoice | None,
                scan: TimingScan) -> None:
        """The throw's record, made at its first judgement and brought up to date by the later ones."""
        m = self.m
        log = m.throw_log
        tid = int(tid or 0)
        prev = log[-1] if log and log[-1].throw_id == tid else None
        rec = ThrowRecord(
            tid, self._scan_start_s, decision, reason,
            (choice is not None and choice.t_hat_s is not None) or (prev is not None and prev.feasible),
            (choice is not None and choice.reachable_found) or (prev is not None and prev.reachable),
            None if choice is None else choice.t_hat_s, scan.steps, judgements=max(m.judgements, 1), decided_s=t,
            first_reason=prev.first_reason if prev is not None else reason, mode_at_detection=m.detect_mode)
        if prev is not None:
            log[-1] = rec
        else:
            log.append(rec)

    def _intercept(self, inp: TickInput, timing: TimingChoice | None = None) -> TickOutput:
        m = self.m
        v = inp.vehicle
        st = self._throw
        assert v is not None and m.t_hat_s is not None
        dt = m.t_hat_s - v.t_s
        if not (st.in_flight and st.throw_id == m.intercept_throw):
            return self._stop_intercept(inp, f"throw {m.intercept_throw} ended "
                                             f"({self._why_ended(m.intercept_throw)}); coming to rest")
        if dt <= 0.0:
            self._note_throw(self.throws.end(inp.t_s, EndReason.INTERCEPTION_PASSED))
            return self._stop_intercept(inp, "interception time passed; coming to rest")
        a0 = self._a0(v)
        vol = self._plan_volume(v)  # one volume for every plan of this tick
        arrival = None
        if timing is not None and timing.plan is not None and timing.planned_at_s == v.t_s:
            target = np.asarray(timing.plan.target)
            arrival = self._arrival(v, a0, target, dt, vol)
            plan = timing.plan if arrival is None else arrival  # made by the scan from this very state
        else:
            target = np.asarray(st.predict(np.array([m.t_hat_s])), dtype=float).reshape(3)
            arrival = self._arrival(v, a0, target, dt, vol)
            plan = arrival if arrival is not None else plan_interception(v.position, v.velocity, a0, target, dt,
                                                                         self.limits, vol)
        event = ""
        best = shift = None
        split = plan.bounds if plan.flyable_over_rate else m.bounds
        if not plan.ok and split is not None:
            # the throw is under way and the target drifted out of reach at the fixed time (or is
            # reachable only over the rate limit): keep a split and aim at the nearest point reachable
            # within the rate limit (the hit radius forgives centimetres)
            best, shift = plan_with_bounds(v.position, v.velocity, a0, target, dt, split, self.limits, vol)
            if best.ok and shift >= BEST_EFFORT_MAX_M and self.over_rate_factor > 1.0:
                # within the rate limit the aim moves past what the hit radius forgives. A miss within
                # the limit is worth less than a hit slightly over it: where the full jerk bounds still
                # reach with a peak rate at most controller.over_rate_factor times the limit (rates the
                # autopilot still nearly follows), fly over the limit, said so; farther over, the miss
                # within it. sim_hard, 200 throws: with 1.25, 1.5 % of interception ticks over the
                # limit and 177/177 hits; with 1.1 (the default), 0.6 % and 177/179; with 1.0 (the
                # limit held), 0.1 % and 175/177 (README: controller decisions)
                if not plan.flyable_over_rate:
                    free, free_shift = plan_with_bounds(v.position, v.velocity, a0, target, dt, split,
                                                        self.limits, vol, hold_rate=False)
                    if free_shift < BEST_EFFORT_MAX_M and self._slightly_over(free):
                        plan, event = free, f"target {100 * shift:.1f} cm out of reach within the rate limit"
                if self._slightly_over(plan):
                    best = None  # flown over the limit below, unless another time is found
            if best is not None and best.ok and (shift < BEST_EFFORT_MAX_M or dt < BEST_EFFORT_HORIZON_S
                                                 or plan.flyable_over_rate):
                why = "only over the rate limit" if plan.flyable_over_rate else "out of reach"
                plan, event = best, f"target {100 * shift:.1f} cm {why} at the fixed time: best effort"
        if plan.ok:
            self._rescan = None
        else:
            # choose the time again (not this close to impact), spread over ticks like the detection scan;
            # fly best effort, or on the last plan, meanwhile
            choice = None
            if self._rescan is None and dt >= BEST_EFFORT_HORIZON_S:
                self._rescan = self._new_scan(rechoice_from_s=m.t_hat_s, volume=vol)
            if self._rescan is not None:
                choice = self._scan_step(self._rescan, inp)
                if choice is not None:
                    self._rescan = None
            if choice is not None and choice.t_hat_s is not None and choice.plan is not None:
                event = f"fixed time became infeasible ({plan.reason}); new {choice.reason}"
                m.t_hat_s = choice.t_hat_s
                m.choice_target = np.asarray(choice.plan.target, dtype=float)
                self._better = None
                timing = choice
                if choice.planned_at_s == v.t_s:
                    plan, target = choice.plan, np.asarray(choice.plan.target)
                else:
                    target = np.asarray(st.predict(np.array([m.t_hat_s])), dtype=float).reshape(3)
                    plan = plan_interception(v.position, v.velocity, a0, target, m.t_hat_s - v.t_s, self.limits,
                                             vol)
            elif best is not None and best.ok:
                # no other time is feasible (yet): keep flying at the nearest reachable point, the
                # prediction may still come back (the paper saw the point move by 0.55 m)
                plan, event = best, (f"target {100 * shift:.1f} cm out of reach; "
                                     + ("choosing the time again" if self._rescan is not None
                                        else "no other time feasible") + ": best effort")
            elif plan.flyable_over_rate:
                pass  # flown below: over the rate limit, closed loop on the prediction
            elif self._ref_plan is not None and self._ref_plan.t_hat is not None and (
                    self._rescan is not None or dt < BEST_EFFORT_HORIZON_S):
                # nothing to plan this tick: the last interception plan still leads to the ball's
                # neighbourhood; flown open loop while the time is chosen again or impact is this close
                thrust, rates = self._command_from_ref(v)
                return TickOutput(inp.t_s, Mode.INTERCEPT, f"intercepting at t_hat {m.t_hat_s:.3f}: on the last "
                                  f"plan", True, thrust, rates, t_hat_s=m.t_hat_s,
                                  target_m=tuple(map(float, target)),
                                  event=f"no plan at the fixed time ({plan.reason}): flying the last plan")
            else:
                why = choice.reason if choice is not None else "no plan to fly"
                self._rescan = None
                return _with_event(self._stop_intercept(inp, f"interception abandoned: {plan.reason}; {why}"),
                                   f"interception abandoned: {plan.reason}; {why}")
        if plan.flyable_over_rate:
            # committed to this throw and nothing within the rate limit intercepts: flying over it
            # beats abandoning the throw (the autopilot clamps the rates it cannot follow); logged
            event = f"flying over the rate limit: {plan.reason}" + (f" ({event})" if event else "")
            plan = dataclasses.replace(plan, status=PlanStatus.OK)
        if not plan.ok:
            self._rescan = None
            return _with_event(self._stop_intercept(inp, f"interception abandoned: {plan.reason}"),
                               f"interception abandoned: {plan.reason}")
        if plan.bounds is not None:
            m.bounds = plan.bounds
        if self._rescan is None:
            event = "; ".join(x for x in (event, self._choose_better(inp, target, vol)) if x)
        thrust, rates = self._command_from_plan(plan, v)
        finish = "pass_through" if plan is not arrival else self.cfg.mission.finish
        how = "" if plan is not arrival else f": {FINISH_TEXT[finish]}"
        return TickOutput(inp.t_s, Mode.INTERCEPT, f"intercepting at t_hat {m.t_hat_s:.3f}{how}", True, thrust,
                          rates, plan=plan, t_hat_s=m.t_hat_s, target_m=tuple(map(float, target)), timing=timing,
                          event=event, finish=finish)

    def _choose_better(self, inp: TickInput, target: np.ndarray, vol: Volume) -> str:
        """Choose t_hat again when the prediction has moved: once the predicted point at t_hat is
        mission.rechoose_shift_m from where it was when the time was chosen, a scan of the strategy's
        own (one step per tick, beside the interception) judges the throw afresh; its time replaces
        t_hat only if it is clearly better: the time being flown lies within mission.rechoose_edge_s of
        an end of the new feasible range (or outside it) and the new time is that far from it. Not in
        the last BEST_EFFORT_HORIZON_S x 2. The event text, or ""."""
        m, mc = self.m, self.cfg.mission
        assert m.t_hat_s is not None
        if mc.rechoose_shift_m <= 0.0 or m.t_hat_s - inp.t_s < 2.0 * BEST_EFFORT_HORIZON_S:
            self._better = None
            return ""
        if self._better is None:
            if m.choice_target is None or float(np.linalg.norm(target - m.choice_target)) < mc.rechoose_shift_m:
                return ""
            self._better = self._new_scan(volume=vol)
        choice = self._scan_step(self._better, inp)
        if choice is None:
            return ""
        self._better = None
        moved = float(np.linalg.norm(target - m.choice_target)) if m.choice_target is not None else 0.0
        m.choice_target = np.asarray(target, dtype=float)  # judged for this prediction: again after a new move
        feas = choice.feasible_times
        if choice.t_hat_s is None or not feas:
            return ""
        edge = mc.rechoose_edge_s
        marginal = not (feas[0] + edge <= m.t_hat_s <= feas[-1] - edge)
        if not marginal or abs(choice.t_hat_s - m.t_hat_s) < edge:
            return ""
        old, m.t_hat_s = m.t_hat_s, choice.t_hat_s
        m.rechosen += 1
        if choice.plan is not None:
            m.choice_target = np.asarray(choice.plan.target, dtype=float)
        return (f"t_hat chosen again: the prediction moved {100 * moved:.0f} cm, t_hat {old - inp.t_s:.3f} s ahead "
                f"lay at the edge of the feasible {feas[0] - inp.t_s:.3f}..{feas[-1] - inp.t_s:.3f} s; now "
                f"{choice.reason}")

    def _arrival(self, v: VehicleEstimate, a0: np.ndarray, target: np.ndarray, dt: float,
                 vol: Volume) -> InterceptionPlan | None:
        """The finish (mission.finish) where it can be flown, else None (the paper's plan through the
        point at t_hat). ``arrive_hold``: at rest at the interception point mission.finish_lead_s
        before t_hat, then wait (forgives timing and along-track error); ``arrive_along``: at the
        point at t_hat moving at mission.finish_along_mps along the ball's predicted velocity, after
        at least the lead at that velocity. Inside the lead the arrival is asked only to end by t_hat."""
        mc = self.cfg.mission
        if mc.finish == "pass_through":
            return None
        lead = mc.finish_lead_s if dt > mc.finish_lead_s else 0.0
        if mc.finish == "arrive_hold":
            return plan_arrival(v.position, v.velocity, a0, target, dt, lead, self.limits, vol)
        assert self.m.t_hat_s is not None
        _, vb = self._throw.predict_states(np.array([self.m.t_hat_s]))
        if not float(np.linalg.norm(vb[0])) > 0.0:
            return None
        return plan_arrival_along(v.position, v.velocity, a0, target, dt, lead, self.limits, vol,
                                  v_along_mps=mc.finish_along_mps, direction=vb[0])

    def _slightly_over(self, plan: InterceptionPlan) -> bool:
        """Flyable only over the rate limit, by at most controller.over_rate_factor."""
        return plan.flyable_over_rate and plan.max_body_rate <= self.over_rate_factor * self.limits.omega_max

    def _why_ended(self, tid: int | None) -> str:
        st = self._throw
        reason = next((r for i, r in st.ended if i == tid), st.end_reason)
        return reason.value if reason is not None else "ended earlier"

    def _stop_intercept(self, inp: TickInput, reason: str) -> TickOutput:
        """End the interception: come to rest where the vehicle's quickest stop ends (in the planning
        volume), then hover. Not at the rest point of the last interception plan: a best effort's
        weak axis may rest metres away, and recovering to it flew a replay of the fault campaign at
        4 m/s into a wall (README, controller decisions: coming to rest after an interception)."""
        m = self.m
        if inp.vehicle is not None:
            m.rest_point = self._quickest_rest(inp.vehicle)
        if m.t_hat_s is not None and m.intercept_throw is not None and m.t_hat_s > inp.t_s:
            m.abandoned = (m.intercept_throw, m.t_hat_s)
        m.t_hat_s = None
        m.intercept_throw = None
        self._rescan = None
        self._better = None
        self._enter(Mode.RECOVER, inp.t_s, reason)
        return self._recover(inp)

    def _above_floor(self, v: VehicleEstimate) -> bool:
        """Whether the vehicle is above the flight volume's floor (below it is take-off and landing)."""
        return float(v.position[2]) >= float(self.flight_volume.lo[2])

    def _quickest_rest(self, v: VehicleEstimate) -> np.ndarray:
        """Where the vehicle's quickest stop from its state ends, inside the planning volume [m]."""
        vol = self._plan_volume(v)
        return np.clip(stopping_point(v.position, v.velocity, self._a0(v), self.limits), vol.lo, vol.hi)

    def _recover(self, inp: TickInput) -> TickOutput:
        m = self.m
        goal = m.rest_point if m.rest_point is not None else self.hover_point
        out = self._watch(inp, lambda why: self._go_to(inp, goal, Mode.RECOVER, why, use_volume=False),
                          "coming to rest after interception")
        v = inp.vehicle
        assert v is not None
        if out.mode is Mode.RECOVER and float(np.linalg.norm(v.velocity)) < 0.3:
            m.rest_point = None
            self._enter(Mode.HOVER, inp.t_s, "at rest; returning to the hover point")
        return out

    def _land(self, inp: TickInput) -> TickOutput:
        v = inp.vehicle
        assert v is not None
        above = self.home_point + np.array([0.0, 0.0, 0.3])
        horiz = float(np.linalg.norm(v.position[:2] - above[:2]))
        if horiz > 0.1 or v.position[2] > above[2] + 0.1:
            return self._go_to(inp, above, Mode.LAND, "flying to the landing point", use_volume=False)
        # descend at a constant speed with the linear law on a moving set point
        sp = np.array([above[0], above[1], v.position[2] - LAND_SPEED_MPS * 0.25])
        thrust, rates = self._linear_law(v, sp, np.array([0.0, 0.0, -LAND_SPEED_MPS]))
        if v.position[2] < self.home_point[2] + 0.03 and abs(v.velocity[2]) < 0.1:
            self._enter(Mode.DONE, inp.t_s, "landed; disarming")
            thrust, rates = self._command(FIXED_ZERO, v.t_s, v.R)
            return TickOutput(inp.t_s, Mode.DONE, "landed", True, thrust, rates, actions=("disarm",))
        return TickOutput(inp.t_s, Mode.LAND, "descending", True, thrust, rates)

    # ------------------------------------------------------------------ helpers

    def _go_to(self, inp: TickInput, goal: np.ndarray, mode: Mode, reason: str,
               use_volume: bool = True) -> TickOutput:
        """plan_to_rest far from the goal, the linear law near it (with hysteresis)."""
        m = self.m
        v = inp.vehicle
        assert v is not None
        err = float(np.linalg.norm(v.position - goal))
        speed = float(np.linalg.norm(v.velocity))
        if m.hover_linear and err > HOVER_EXIT_M:
            m.hover_linear = False
        elif not m.hover_linear and err < HOVER_ENTER_M and speed < HOVER_ENTER_SPEED:
            m.hover_linear = True
        if m.hover_linear:
            thrust, rates = self._linear_law(v, goal, np.zeros(3))
            return TickOutput(inp.t_s, mode, reason + " (linear law)", True, thrust, rates,
                              target_m=tuple(map(float, goal)))
        a0 = self._a0(v)
        plan = plan_to_rest(v.position, v.velocity, a0, goal, self.limits,
                            self._plan_volume(v) if use_volume else None)
        if not plan.ok and use_volume:
            plan = plan_to_rest(v.position, v.velocity, a0, goal, self.limits, None)
        if not plan.ok:
            thrust, rates = self._linear_law(v, goal, np.zeros(3))
            return TickOutput(inp.t_s, mode, f"{reason}: to-rest plan failed ({plan.reason}); linear law", True,
                              thrust, rates, plan=plan, target_m=tuple(map(float, goal)))
        thrust, rates = self._command_from_plan(plan, v)
        return TickOutput(inp.t_s, mode, reason, True, thrust, rates, plan=plan, target_m=tuple(map(float, goal)))

    def _a0(self, v: VehicleEstimate) -> np.ndarray:
        """Initial acceleration for a plan: the previous plan's reference at this instant.

        Planning from the measured (lagged) acceleration makes successive plans
        fight the vehicle's thrust and rate lag; position and velocity come
        from the estimate, so the loop is closed through them (DESIGN 10).
        """
        if self._ref_plan is None:
            return v.acceleration
        return np.asarray(self._ref_plan.sample(max(v.t_s - self._ref_t0, 0.0))[2])

    def _command_from_plan(self, plan: InterceptionPlan, v: VehicleEstimate) -> tuple[float, tuple]:
        """The command from a new plan made from ``v``: it becomes the reference, read at its start."""
        self._ref_plan, self._ref_t0 = plan, v.t_s
        self._integral_t = None
        return self._command_from_ref(v)

    def _command_from_ref(self, v: VehicleEstimate) -> tuple[float, tuple]:
        """The command read from the last plan at this instant (no new plan this tick)."""
        plan = self._ref_plan
        assert plan is not None
        return self._command(CommandLaw("plan", self._ref_t0, plan, offset=tuple(self._offset_ff().tolist())),
                             v.t_s, v.R)

    def _command(self, law: CommandLaw, t_s: float, R: object) -> tuple[float, tuple]:
        """The command of ``law`` at the effect time ``t_s`` and attitude ``R``, noted as this tick's."""
        if law.kind in ("fixed", "level"):
            law = dataclasses.replace(law, t0_s=t_s)  # the time it was made at, so that it expires
        thrust, rates = self._law_command(law, t_s, R)
        self._made = (law, thrust, rates)
        return thrust, rates

    def _law_command(self, law: CommandLaw, t_s: float, R: object) -> tuple[float, tuple]:
        """Thrust [m/s^2] and FLU rates [rad/s] of a command law (see :class:`CommandLaw`)."""
        kind = law.kind
        if kind == "fixed":
            return law.thrust, law.rates
        if kind == "level":
            _, rates = thrust_and_rates(_ZERO3, _ZERO3, R, self.g, self.att_gain)
            return law.thrust, (float(rates[0]), float(rates[1]), 0.0)
        if kind == "plan":
            assert law.plan is not None
            # read the plan slightly ahead so the command leads the vehicle's thrust and rate lag; the
            # acceleration offset learnt by the hover law's integral (thrust-map error) is fed forward
            _, _, acc, jerk = law.plan.sample(max(t_s - law.t0_s, 0.0) + self.lookahead)
            acc = np.asarray(acc) - np.asarray(law.offset)
        else:  # "linear": its acceleration carried along its own jerk
            h = t_s - law.t0_s
            (ax, ay, az), jerk = law.acc, law.jerk
            acc = (ax + jerk[0] * h, ay + jerk[1] * h, az + jerk[2] * h)
        thrust, rates = thrust_and_rates(acc, jerk, R, self.g, self.att_gain)
        return self._finish(thrust, rates, R)

    def _offset_ff(self) -> np.ndarray:
        """The learnt acceleration offset fed forward into planned flight [m/s^2], bounded."""
        return np.clip(self.ki * self._integral, -OFFSET_FF_MAX_MPS2, OFFSET_FF_MAX_MPS2)

    def _linear_law(self, v: VehicleEstimate, goal: np.ndarray, v_goal: np.ndarray) -> tuple[float, tuple]:
        """PID on position (triple pole), thrust axis steered by attitude feedback; no bang-bang.

        The integral learns only while the vehicle flies our setpoints: while it lands or holds on
        its own (offboard lost, link down) the error says nothing about the thrust map, and an
        integral wound up there and fed forward into the next take-off climbed past the ceiling
        (fault campaign, issue 11). It is kept between engagements within one spell of control."""
        self._ref_plan = None
        e = v.position - goal
        if self._integral_t is not None and self._in_control:
            dt = min(max(v.t_s - self._integral_t, 0.0), 0.05)
            self._integral = np.clip(self._integral + e * dt, -0.5 / max(self.ki, 1e-9) * 4.0,
                                     0.5 / max(self.ki, 1e-9) * 4.0)
        self._integral_t = v.t_s if self._in_control else None
        a_des = -self.kp * e - self.kd * (v.velocity - v_goal) - self.ki * self._integral
        n = float(np.linalg.norm(a_des))
        if n > HOVER_ACC_LIMIT:
            a_des *= HOVER_ACC_LIMIT / n
        j_des = -self.kp * (v.velocity - v_goal) - self.kd * v.acceleration - self.ki * e
        return self._command(CommandLaw("linear", v.t_s, acc=tuple(a_des.tolist()), jerk=tuple(j_des.tolist())),
                             v.t_s, v.R)

    def _finish(self, thrust: float, rates: np.ndarray, R: object) -> tuple[float, tuple]:
        """Thrust clamped to the limits, roll/pitch rate to COMMAND_RATE_FACTOR times the rate limit,
        and the yaw-rate law (on floats: the loop's answer to a frame runs this)."""
        lim = self.limits
        thrust = float(min(max(thrust, lim.a_min), lim.a_max))
        wx, wy = float(rates[0]), float(rates[1])
        wmax = COMMAND_RATE_FACTOR * lim.omega_max
        nxy = math.hypot(wx, wy)
        if nxy > wmax:
            wx, wy = wx * (wmax / nxy), wy * (wmax / nxy)
        yaw = frames.yaw_of_R_arena_flu(R)
        err = (self.yaw_sp - yaw + math.pi) % (2 * math.pi) - math.pi
        return thrust, (wx, wy, self.yaw_gain * err)

    def _settled(self, inp: TickInput, goal: np.ndarray) -> bool:
        m = self.m
        v = inp.vehicle
        assert v is not None
        ok = (float(np.linalg.norm(v.position - goal)) < SETTLED_M
              and float(np.linalg.norm(v.velocity)) < SETTLED_SPEED)
        if not ok:
            m.settled_since_s = None
            return False
        if m.settled_since_s is None:
            m.settled_since_s = inp.t_s
        return inp.t_s - m.settled_since_s >= self.cfg.mission.settle_time_s

    def _level_descend(self, inp: TickInput, mode: Mode, reason: str) -> TickOutput:
        """Failsafe setpoint: level the thrust axis, thrust a little under hover: a slow descent."""
        v = inp.vehicle
        thrust, rates = self._command(CommandLaw("level", thrust=max(self.limits.a_min, 0.9 * self.g)),
                                      self._effect_time(inp), np.eye(3) if v is None else v.R)
        return TickOutput(inp.t_s, mode, reason + ": levelling and descending", True, thrust, rates)

    def _failsafe(self, inp: TickInput, why: str) -> TickOutput:
        m = self.m
        self._ref_plan = None
        self._integral_t = None
        if m.t_hat_s is not None and m.intercept_throw is not None and m.t_hat_s > inp.t_s:
            m.abandoned = (m.intercept_throw, m.t_hat_s)  # its throw still ends at its time
        m.t_hat_s = None
        m.intercept_throw = None
        self._rescan = None
        self._better = None
        m.failsafe_airborne = m.mode in (Mode.HOVER, Mode.INTERCEPT, Mode.RECOVER)
        if self._scan is not None and not m.rejudge_reason:
            self._record(m.handled_throw, inp.t_s, "lost", f"failsafe during the scan: {why}", None, self._scan)
            self._scan = None
        self._enter(Mode.FAILSAFE, inp.t_s, why)
        m.failsafe_heartbeat = not inp.link_alive and inp.vehicle_fresh
        # hold where the track was lost, but well inside the volume (an interception may end near its edge)
        lo, hi = np.asarray(self.flight_volume.lo), np.asarray(self.flight_volume.hi)
        inset = np.minimum(FAILSAFE_INSET_M, 0.5 * (hi - lo))
        m.failsafe_hold = None if inp.vehicle is None else np.clip(
            np.asarray(inp.vehicle.position, dtype=float), lo + inset, hi - inset)
        return _with_event(self._failsafe_command(inp), f"FAILSAFE: {why}")

    def _failsafe_command(self, inp: TickInput) -> TickOutput:
        """What FAILSAFE sends (see the module docstring): descend on the track when only the
        heartbeat is gone; else hold on dead reckoning, then level and ask the autopilot to land."""
        m = self.m
        t = inp.t_s
        v = inp.vehicle
        if m.failsafe_heartbeat and inp.vehicle_fresh and v is not None:
            return self._descend_here(inp)
        if v is not None and m.failsafe_hold is not None and t - m.since_s < self.cfg.mission.failsafe_land_after_s:
            # brake (time-optimal, inside the volume) and hold, on the dead-reckoned state
            return self._go_to(inp, m.failsafe_hold, Mode.FAILSAFE, m.reason + ": holding on dead reckoning")
        out = self._level_descend(inp, Mode.FAILSAFE, m.reason)
        actions = self._action(t, "land") if inp.armed and inp.offboard else ()
        return dataclasses.replace(out, reason=m.reason + ": levelled, LAND requested", actions=actions)

    def _descend_here(self, inp: TickInput) -> TickOutput:
        """Descend at LAND_SPEED_MPS above where the FAILSAFE began; on the floor, idle and disarm."""
        m = self.m
        v = inp.vehicle
        assert v is not None and m.failsafe_hold is not None
        floor = self.home_point[2]
        if v.position[2] < floor + 0.03 and abs(v.velocity[2]) < 0.1:
            thrust, rates = self._command(FIXED_ZERO, v.t_s, v.R)
            return TickOutput(inp.t_s, Mode.FAILSAFE, m.reason + ": on the ground, disarming", True, thrust,
                              rates, actions=self._action(inp.t_s, "disarm"))
        sp = np.array([m.failsafe_hold[0], m.failsafe_hold[1], v.position[2] - LAND_SPEED_MPS * 0.25])
        thrust, rates = self._linear_law(v, sp, np.array([0.0, 0.0, -LAND_SPEED_MPS]))
        return TickOutput(inp.t_s, Mode.FAILSAFE, m.reason + ": descending on the mocap track", True, thrust, rates)

    def _hold_or_idle(self, inp: TickInput, reason: str, actions: tuple[str, ...]) -> TickOutput:
        """While asking for offboard: armed and airborne, stream the hover command (the vehicle
        may switch at any moment and follows our last setpoint); on the ground, idle setpoints."""
        v = inp.vehicle
        if inp.armed and inp.vehicle_fresh and v is not None and v.position[2] > self.home_point[2] + AIRBORNE_M:
            out = self._go_to(inp, self.hover_point, self.m.mode, reason, use_volume=False)
            return dataclasses.replace(out, actions=actions)
        return self._idle(inp, True, reason, actions)

    def _idle(self, inp: TickInput, send: bool, reason: str, actions: tuple[str, ...] = ()) -> TickOutput:
        """Setpoints that keep the stream alive without moving: minimum thrust, zero rates."""
        thrust, rates = self._command(FIXED_ZERO, self._effect_time(inp), None)
        return TickOutput(inp.t_s, self.m.mode, reason, send, thrust, rates, actions=actions)

    def _effect_time(self, inp: TickInput) -> float:
        """When this tick's command takes effect [s]: the estimate's time, else tick + command latency."""
        return inp.vehicle.t_s if inp.vehicle is not None else inp.t_s + self.cfg.controller.command_latency_s

    def _action(self, t: float, name: str) -> tuple[str, ...]:
        if t - self.m.last_action_s >= ACTION_RETRY_S:
            self.m.last_action_s = t
            return (name,)
        return ()

    def _enter(self, mode: Mode, t: float, reason: str) -> None:
        m = self.m
        if mode not in WATCHING_MODES and mode is not Mode.INTERCEPT:
            # left the modes that take throws mid-scan (or with a refusal waiting): the throw is not flown
            if self._scan is not None and not m.rejudge_reason:
                self._record(m.handled_throw, t, "lost", f"left {m.mode.value} during the scan: {reason}", None,
                             self._scan)
            elif m.rejudge_reason:
                self._refuse_finally(t, f"{m.rejudge_reason} (left {m.mode.value}: {reason})")
            self._scan = None
        if mode is not m.mode:
            m.transitions.append((t, m.mode.value, mode.value, reason))
        m.mode = mode
        m.since_s = t
        m.reason = reason
        m.last_action_s = -1e9
        if mode in (Mode.HOVER, Mode.TAKEOFF, Mode.RECOVER, Mode.LAND):
            m.settled_since_s = None


def _with_event(out: TickOutput, event: str, timing: TimingChoice | None = None) -> TickOutput:
    from dataclasses import replace
    return replace(out, event=event, timing=timing if timing is not None else out.timing)
