"""The controller: a pure tick (time + estimates in, command + reason out) and the mission.

Each tick the whole maneuver is replanned from the estimated state at the
moment the command takes effect (tick time + known command latency): the
planner is the paper's implicit feedback law. Around it:

* Hover: near the hover point the time-optimal bang-bang law chatters (a
  limit cycle from switching on tiny errors), so inside a small capture
  region the command comes from a linear law instead (critically damped PD on
  position, thrust axis steered by attitude feedback). Outside it, and for
  take-off and return, ``plan_to_rest``. The two are switched with hysteresis.
* Interception: ``plan_interception`` towards the ball position predicted at
  the fixed interception time; the time stays fixed while the point moves. If
  the fixed time becomes infeasible the time is chosen again among what is
  feasible; if nothing is, the attempt is abandoned and said so.
* Command: thrust and body rates of eqs. (5)-(8) at the plan's start, plus an
  explicit attitude-error term (``controller.attitude_gain_per_s``) turning
  the measured thrust axis towards the planned one, and a yaw-rate law.

Mission: WAIT (mocap and heartbeat) -> PRESTREAM (setpoints before offboard)
-> OFFBOARD -> ARM -> TAKEOFF -> HOVER <-> INTERCEPT -> RECOVER -> HOVER ...
-> LAND -> DONE. Faults (DESIGN section 7, README table of failsafes):
vehicle track stale -> FAILSAFE: hold the position where the track was lost
on the dead-reckoned state (the estimator predicts with the commands sent),
and once it has been gone for ``mission.failsafe_land_after_s`` level and ask
the autopilot to LAND (its own estimator lands it); heartbeat lost with the
track still fresh -> FAILSAFE: descend where it is on the track and disarm
on the ground (our setpoints may still reach the vehicle); both resume when
track and heartbeat are back. The vehicle leaving offboard while airborne
(its own failsafe) -> keep streaming the hover command and ask for offboard
again (never zero thrust in the air). Plan infeasible or out of volume ->
refuse the throw (or abandon it) and keep hovering. Every change of state
carries a reason, and MAVLink actions (offboard, arm, disarm, land) are
requested through the output, never performed here.
"""

from __future__ import annotations

import collections
import dataclasses
import enum
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gcs.config import Config
from gcs.io import frames
from gcs.mission.timing import TimingChoice, candidate_times, choose_interception_time
from gcs.planning import (InterceptionPlan, PlanStatus, VehicleLimits, Volume, plan_interception, plan_to_rest,
                          plan_with_bounds, thrust_and_rates)

Predictor = Callable[[np.ndarray], np.ndarray]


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
    ball_in_flight: bool = False
    ball_position: np.ndarray | None = None
    ball_velocity: np.ndarray | None = None
    ball_predict: Predictor | None = None
    throw_id: int = 0  # changes each time the ball estimator's track enters free flight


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


TRANSITIONS_KEPT = 1000  # mode changes remembered (t, from, to, reason); bounded for long flights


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
    last_target: np.ndarray | None = None
    jerk_scale: float = 1.0  # jerk scale of the last interception plan (warm start of the rate loop)
    bounds: object = None  # per-axis bounds of the last interception plan (best-effort fallback)
    last_target_s: float = 0.0
    rest_point: np.ndarray | None = None
    handled_throw: int | None = None
    throws_done: int = 0
    attempted: int = 0
    declined: int = 0
    reason: str = ""
    failsafe_heartbeat: bool = False  # the current FAILSAFE is for a lost heartbeat (track fresh)
    failsafe_hold: np.ndarray | None = None  # where the vehicle was when the FAILSAFE began
    transitions: collections.deque = field(default_factory=lambda: collections.deque(maxlen=TRANSITIONS_KEPT))


CHOICE_MARGIN = 0.85  # fraction of thrust-above-hover and jerk used when choosing t_hat
PREDICT_HOLD_S = 0.15
BEST_EFFORT_MAX_M = 0.08  # aim shifts up to this are flown at the fixed split (below the hit radius) ...
BEST_EFFORT_HORIZON_S = 0.25  # ... and any shift this close to impact (re-choosing then is pointless)  # keep the last target this long when the ball track drops out
HOVER_ENTER_M = 0.15
HOVER_EXIT_M = 0.35
HOVER_ENTER_SPEED = 0.5
HOVER_ACC_LIMIT = 4.0  # m/s^2, linear-law acceleration clip
SETTLED_M = 0.1
SETTLED_SPEED = 0.2
LAND_SPEED_MPS = 0.4
ACTION_RETRY_S = 1.0
AIRBORNE_M = 0.15  # estimated height above the floor over which the vehicle counts as flying
FAILSAFE_INSET_M = 0.5  # the FAILSAFE hold point is kept this far inside the flight volume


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
        self.volume = Volume.from_config(config.arena)
        self.hover_point = np.array(config.arena.hover_point_m, dtype=float)
        self.home_point = np.array(config.arena.home_point_m, dtype=float)
        self.throws_wanted = config.mission.throws if throws is None else throws
        self.g = config.vehicle.g_mps2
        c = config.controller
        self.att_gain = c.attitude_gain_per_s
        self.lookahead = c.lookahead_s
        self.yaw_gain = c.yaw_gain_per_s
        self.yaw_sp = math.radians(c.yaw_setpoint_deg)
        w = 2.5 * c.hover_position_gain  # triple pole of the linear hover law [rad/s]
        self.kp, self.kd, self.ki = 3.0 * w * w, 3.0 * w, w ** 3
        self.tick_dt = 1.0 / c.rate_hz
        self._ref_plan: InterceptionPlan | None = None  # previous plan: the acceleration reference
        self._ref_t0 = 0.0
        self._integral = np.zeros(3)
        self._integral_t: float | None = None
        self.m = _Memory()
        self.stop_requested = False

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
        return dict(attempted=self.m.attempted, declined=self.m.declined, throws_seen=self.m.throws_done)

    def request_land(self) -> None:
        self.stop_requested = True

    def tick(self, inp: TickInput) -> TickOutput:
        """One controller update."""
        m = self.m
        t = inp.t_s
        # ---------------- faults first
        if m.mode not in (Mode.WAIT, Mode.PRESTREAM, Mode.DONE):
            if not inp.link_alive and m.mode is not Mode.FAILSAFE:
                return self._failsafe(inp, "vehicle heartbeat lost")
            if not inp.vehicle_fresh and m.mode is not Mode.FAILSAFE:
                return self._failsafe(inp, "vehicle mocap track lost or stale")
        mode = m.mode
        if mode is Mode.FAILSAFE:
            if inp.link_alive and inp.vehicle_fresh and inp.vehicle is not None:
                if inp.armed and inp.offboard:
                    self._enter(Mode.RECOVER if m.rest_point is not None else Mode.TAKEOFF, t,
                                "track and link back: resuming")
                    m.rest_point = None
                    m.t_hat_s = None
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
        out = self._go_to(inp, self.hover_point, Mode.TAKEOFF, "taking off", use_volume=False)
        if self.m.hover_linear and self._settled(inp, self.hover_point):
            self._enter(Mode.HOVER, inp.t_s, "reached the hover point")
        return out

    def _hover(self, inp: TickInput) -> TickOutput:
        m = self.m
        t = inp.t_s
        if self.stop_requested or (self.throws_wanted and m.throws_done >= self.throws_wanted
                                   and not inp.ball_in_flight):
            self._enter(Mode.LAND, t, "throws done" if not self.stop_requested else "landing requested")
            return self._land(inp)
        new_throw = (inp.ball_in_flight and inp.ball_predict is not None and inp.ball_position is not None
                     and inp.ball_position[2] > self.cfg.mission.detect_height_m
                     and inp.ball_velocity is not None and inp.ball_velocity[2] > 0.0
                     and m.handled_throw != inp.throw_id)
        if new_throw:
            m.handled_throw = inp.throw_id
            m.throws_done += 1
            choice = self._choose(inp)
            if choice.t_hat_s is not None:
                m.attempted += 1
                m.bounds = None
                m.jerk_scale = 1.0
                m.t_hat_s = choice.t_hat_s
                self._enter(Mode.INTERCEPT, t, f"throw {m.throws_done} accepted: {choice.reason}")
                out = self._intercept(inp, timing=choice)
                return _with_event(out, f"throw {m.throws_done} accepted: {choice.reason}")
            m.declined += 1
            out = self._go_to(inp, self.hover_point, Mode.HOVER, "hovering")
            return _with_event(out, f"throw {m.throws_done} refused: {choice.reason}", timing=choice)
        return self._go_to(inp, self.hover_point, Mode.HOVER, "hovering")

    def _choose(self, inp: TickInput) -> TimingChoice:
        v = inp.vehicle
        assert v is not None and inp.ball_predict is not None
        mc = self.cfg.mission
        times, pos = candidate_times(v.t_s, inp.ball_predict, mc.floor_height_m, mc.candidate_step_s,
                                     mc.min_lead_time_s)
        a0 = self._a0(v)
        choice = choose_interception_time(v.t_s, v.position, v.velocity, a0, times, pos, self.choice_limits,
                                          self.volume, mc.strategy)
        if choice.t_hat_s is None:
            # nothing with the margin: a throw the planner finds feasible at full limits is still taken
            full = choose_interception_time(v.t_s, v.position, v.velocity, a0, times, pos, self.limits,
                                            self.volume, mc.strategy)
            if full.t_hat_s is not None:
                return dataclasses.replace(full, reason=full.reason + " (only at full limits: no margin)")
        return choice

    def _intercept(self, inp: TickInput, timing: TimingChoice | None = None) -> TickOutput:
        m = self.m
        v = inp.vehicle
        assert v is not None and m.t_hat_s is not None
        dt = m.t_hat_s - v.t_s
        if inp.ball_predict is not None:
            target = np.asarray(inp.ball_predict(np.array([m.t_hat_s])), dtype=float).reshape(3)
            m.last_target, m.last_target_s = target, inp.t_s
        elif m.last_target is not None and inp.t_s - m.last_target_s <= PREDICT_HOLD_S:
            target = m.last_target  # the ball track dropped out for a moment: keep the last prediction
        else:
            dt = 0.0
        if dt <= 0.0:
            m.t_hat_s = None
            m.last_target = None
            self._enter(Mode.RECOVER, inp.t_s, "interception time passed (or ball track lost); coming to rest")
            return self._recover(inp)
        plan = plan_interception(v.position, v.velocity, self._a0(v), target, dt, self.limits, self.volume,
                                 jerk_scale_start=min(1.0, 1.1 * m.jerk_scale))
        event = ""
        if plan.flyable_over_rate:
            # committed to this throw: flying over the rate limit beats abandoning it (the autopilot
            # clamps the rates it cannot follow); said in the log
            event = f"flying over the rate limit: {plan.reason}"
            plan = dataclasses.replace(plan, status=PlanStatus.OK)
        best = shift = None
        if not plan.ok and m.bounds is not None:
            # the throw is under way and the target drifted out of reach at the fixed time: keep the
            # last split and aim at the nearest reachable point (the hit radius forgives centimetres)
            best, shift = plan_with_bounds(v.position, v.velocity, self._a0(v), target, dt, m.bounds, self.limits,
                                           self.volume)
            if best.ok and (shift < BEST_EFFORT_MAX_M or dt < BEST_EFFORT_HORIZON_S):
                plan, event = best, f"target {100 * shift:.1f} cm out of reach at the fixed time: best effort"
        if not plan.ok and inp.ball_predict is not None:
            choice = self._choose(inp)
            if choice.t_hat_s is not None and choice.plan is not None:
                event = f"fixed time became infeasible ({plan.reason}); new {choice.reason}"
                m.t_hat_s = choice.t_hat_s
                plan = choice.plan
                target = np.asarray(plan.target)
                timing = choice
            elif best is not None and best.ok:
                # no other time is feasible either: keep flying at the nearest reachable point, the
                # prediction may still come back (the paper saw the point move by 0.55 m)
                plan, event = best, (f"target {100 * shift:.1f} cm out of reach and no other time feasible: "
                                     f"best effort")
            else:
                m.t_hat_s = None
                self._enter(Mode.RECOVER, inp.t_s, f"interception abandoned: {plan.reason}; {choice.reason}")
                return _with_event(self._recover(inp), m.reason)
        if not plan.ok:
            m.t_hat_s = None
            self._enter(Mode.RECOVER, inp.t_s, f"interception abandoned: {plan.reason}")
            return _with_event(self._recover(inp), m.reason)
        if plan.bounds is not None:
            m.bounds = plan.bounds
        m.jerk_scale = plan.jerk_scale
        m.rest_point = np.clip(np.asarray(plan.sample(plan.time_to_rest)[0]), self.volume.lo, self.volume.hi)
        thrust, rates = self._command_from_plan(plan, v)
        return TickOutput(inp.t_s, Mode.INTERCEPT, f"intercepting at t_hat {m.t_hat_s:.3f}", True, thrust,
                          rates, plan=plan, t_hat_s=m.t_hat_s, target_m=tuple(map(float, target)), timing=timing,
                          event=event)

    def _recover(self, inp: TickInput) -> TickOutput:
        m = self.m
        goal = m.rest_point if m.rest_point is not None else self.hover_point
        out = self._go_to(inp, goal, Mode.RECOVER, "coming to rest after interception", use_volume=False)
        v = inp.vehicle
        assert v is not None
        if float(np.linalg.norm(v.velocity)) < 0.3:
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
            return TickOutput(inp.t_s, Mode.DONE, "landed", True, 0.0, (0.0, 0.0, 0.0),
                              actions=("disarm",))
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
        plan = plan_to_rest(v.position, v.velocity, a0, goal, self.limits, self.volume if use_volume else None)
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
        self._ref_plan, self._ref_t0 = plan, v.t_s
        self._integral_t = None
        # read the plan slightly ahead so the command leads the vehicle's thrust and rate lag; the
        # acceleration offset learnt by the hover law's integral (thrust-map error) is fed forward
        _, _, acc, jerk = plan.sample(self.lookahead)
        thrust, rates = thrust_and_rates(np.asarray(acc) - self.ki * self._integral, jerk, v.R, self.g,
                                         self.att_gain)
        return self._finish(thrust, rates, v)

    def _linear_law(self, v: VehicleEstimate, goal: np.ndarray, v_goal: np.ndarray) -> tuple[float, tuple]:
        """PID on position (triple pole), thrust axis steered by attitude feedback; no bang-bang."""
        self._ref_plan = None
        e = v.position - goal
        if self._integral_t is not None:  # the integral is kept between engagements: it is a learnt offset
            dt = min(max(v.t_s - self._integral_t, 0.0), 0.05)
            self._integral = np.clip(self._integral + e * dt, -0.5 / max(self.ki, 1e-9) * 4.0,
                                     0.5 / max(self.ki, 1e-9) * 4.0)
        self._integral_t = v.t_s
        a_des = -self.kp * e - self.kd * (v.velocity - v_goal) - self.ki * self._integral
        n = float(np.linalg.norm(a_des))
        if n > HOVER_ACC_LIMIT:
            a_des *= HOVER_ACC_LIMIT / n
        j_des = -self.kp * (v.velocity - v_goal) - self.kd * v.acceleration - self.ki * e
        thrust, rates = thrust_and_rates(a_des, j_des, v.R, self.g, self.att_gain)
        return self._finish(thrust, rates, v)

    def _finish(self, thrust: float, rates: np.ndarray, v: VehicleEstimate) -> tuple[float, tuple]:
        lim = self.limits
        thrust = float(min(max(thrust, lim.a_min), lim.a_max))
        w = np.array(rates, dtype=float)
        wmax = 1.5 * lim.omega_max
        nxy = float(np.hypot(w[0], w[1]))
        if nxy > wmax:
            w[:2] *= wmax / nxy
        yaw = frames.yaw_of_R_arena_flu(v.R)
        err = (self.yaw_sp - yaw + math.pi) % (2 * math.pi) - math.pi
        w[2] = self.yaw_gain * err
        return thrust, (float(w[0]), float(w[1]), float(w[2]))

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
        R = inp.vehicle.R if inp.vehicle is not None else np.eye(3)
        thrust = max(self.limits.a_min, 0.9 * self.g)
        _, rates = thrust_and_rates(np.zeros(3), np.zeros(3), R, self.g, self.att_gain)
        return TickOutput(inp.t_s, mode, reason + ": levelling and descending", True, thrust,
                          (float(rates[0]), float(rates[1]), 0.0))

    def _failsafe(self, inp: TickInput, why: str) -> TickOutput:
        m = self.m
        self._ref_plan = None
        self._integral_t = None
        m.t_hat_s = None
        self._enter(Mode.FAILSAFE, inp.t_s, why)
        m.failsafe_heartbeat = not inp.link_alive and inp.vehicle_fresh
        # hold where the track was lost, but well inside the volume (an interception may end near its edge)
        lo, hi = np.asarray(self.volume.lo), np.asarray(self.volume.hi)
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
            return TickOutput(inp.t_s, Mode.FAILSAFE, m.reason + ": on the ground, disarming", True, 0.0,
                              (0.0, 0.0, 0.0), actions=self._action(inp.t_s, "disarm"))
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
        return TickOutput(inp.t_s, self.m.mode, reason, send, 0.0, (0.0, 0.0, 0.0), actions=actions)

    def _action(self, t: float, name: str) -> tuple[str, ...]:
        if t - self.m.last_action_s >= ACTION_RETRY_S:
            self.m.last_action_s = t
            return (name,)
        return ()

    def _enter(self, mode: Mode, t: float, reason: str) -> None:
        m = self.m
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
