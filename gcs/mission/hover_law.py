"""The command laws: the linear hover law, the command read from a plan, and the command clamp.

Near the hover point the time-optimal bang-bang law chatters (a limit cycle from switching on tiny
errors), so inside a small capture region the command comes from a linear law instead: a PID on
position with a triple pole, its integral a learnt acceleration offset (thrust-map error), the thrust
axis steered by attitude feedback. Outside it ``plan_to_rest``; the two are switched with hysteresis
(:meth:`HoverLaw.go_to`). Planned flight reads thrust and body rates of eqs. (5)-(8) at the plan's
start, plus an attitude-error term (``controller.attitude_gain_per_s``) and a yaw-rate law.

Every command is made from a :class:`~gcs.mission.boundary.CommandLaw` of the attitude and the
time, and the law of each tick's command is kept: :meth:`HoverLaw.reflex` evaluates it on a fresh
attitude without a tick (the loop's command first).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from gcs.config import Config
from gcs.io import frames
from gcs.mission.boundary import CommandLaw, LawKind, TickInput, TickOutput, VehicleEstimate
from gcs.planning import InterceptionPlan, VehicleLimits, Volume, plan_to_rest, thrust_and_rates

if TYPE_CHECKING:
    from gcs.mission.modes import Mode

HOVER_ENTER_M = 0.15
HOVER_EXIT_M = 0.35
HOVER_ENTER_SPEED = 0.5
HOVER_ACC_LIMIT = 4.0  # m/s^2, linear-law acceleration clip
COMMAND_RATE_FACTOR = 1.5
"""Roll/pitch-rate commands are clamped to this times vehicle.body_rate_max_radps: plans keep to the
limit, the attitude feedback on top may pass it (over the limit on 16-21 % of interception
ticks, at the clamp on about 1 % or fewer: docs/results.md), and the preflight warns when the
airframe's rate limits lie below it."""
OFFSET_FF_MAX_MPS2 = 1.0  # per axis: the learnt offset fed forward into planned flight (a thrust map
# wrong by more than ~10 % of g is a config error; a larger feed-forward, wrong, outruns the to-rest plans)

LAW_MAX_AGE_S = 0.05
"""A law more than this [s] from its effect time is not used by :meth:`HoverLaw.reflex`: it
described the vehicle as a tick saw it that long ago (ticks come at least every two control
periods, so only a stalled loop leaves one this old)."""

_ZERO3 = np.zeros(3)
_ZERO3.setflags(write=False)


@dataclass
class LawState:
    """What the command laws carry from tick to tick (mutable, inside the controller only)."""

    ref_plan: InterceptionPlan | None = None
    """The last plan flown: the acceleration reference new plans start from (None: none)."""
    ref_t0_s: float = 0.0
    """The effect time ``ref_plan`` was made for [s]."""
    integral: np.ndarray = field(default_factory=lambda: np.zeros(3))
    """The hover law's integral of the position error [m s]: times ki, a learnt acceleration offset."""
    integral_t_s: float | None = None
    """When the integral last learnt [s] (None: it restarts its clock on the next linear-law tick)."""
    in_control: bool = False
    """This tick, our setpoints are what the vehicle flies (armed, offboard, link)."""
    hover_linear: bool = False
    """The linear law, not plan_to_rest, is flying the goal (:meth:`HoverLaw.go_to`'s hysteresis)."""
    kept: CommandLaw | None = None
    """How the last tick's command was made (None: it sent nothing)."""
    made: tuple[CommandLaw, float, tuple] | None = None
    """This tick's last (law, thrust, rates): checked against the command the tick sends."""
    mismatches: int = 0
    """Ticks whose command no law reproduced (a bug: logged, the command held)."""


class HoverLaw:
    """The command laws and what they learn; pure (time comes in the arguments)."""

    def __init__(self, config: Config, limits: VehicleLimits, plan_volume: Volume) -> None:
        c = config.controller
        self.limits = limits
        self.plan_volume = plan_volume
        self.g = config.vehicle.g_mps2
        self.att_gain = c.attitude_gain_per_s
        self.lookahead = c.lookahead_s
        self.yaw_gain = c.yaw_gain_per_s
        self.yaw_sp = math.radians(c.yaw_setpoint_deg)
        w = 2.5 * c.hover_position_gain  # triple pole of the linear hover law [rad/s]
        self.kp, self.kd, self.ki = 3.0 * w * w, 3.0 * w, w ** 3
        self.state = LawState()

    # ------------------------------------------------------------------ the kept law

    def reflex(self, t_s: float, R: object) -> tuple[float, tuple[float, float, float]] | None:
        """The last tick's command law on a fresh attitude (see ``Controller.reflex``)."""
        law = self.state.kept
        if law is None or not abs(t_s - law.t0_s) <= LAW_MAX_AGE_S:
            return None
        return self.law_command(law, t_s, R)

    def begin_tick(self, in_control: bool) -> None:
        """A tick starts: no command made yet; control (re)gained forgets what was learnt before the
        gap (the integral may have wound up while the vehicle, unknown to us yet, flew its own failsafe)."""
        s = self.state
        s.made = None
        if in_control and not s.in_control:
            self.forget_learnt()
        s.in_control = in_control

    def keep_law(self, out: TickOutput) -> str:
        """The law that made this tick's command, kept for :meth:`reflex`; checked to be the one
        that made the command sent (a command made otherwise is held fixed, and said: a bug). The
        event text of a mismatch, else ""."""
        s = self.state
        if not out.send:
            s.kept = None
            return ""
        made = s.made
        if made is not None and made[1] == out.thrust_mps2 and made[2] == out.body_rates_flu_radps:
            s.kept = made[0]
            return ""
        s.mismatches += 1
        s.kept = CommandLaw(LawKind.FIXED, out.t_s, thrust=out.thrust_mps2, rates=out.body_rates_flu_radps)
        return "command law: no law made this tick's command; held fixed until the next tick"

    # ------------------------------------------------------------------ what is learnt

    def forget_learnt(self) -> None:
        """Drop the hover law's learnt offset and the previous plan's acceleration reference."""
        s = self.state
        s.integral = np.zeros(3)
        s.integral_t_s = None
        s.ref_plan = None

    def suspend(self) -> None:
        """Drop the plan reference and the integral's clock, keeping the integral (a FAILSAFE)."""
        self.state.ref_plan = None
        self.state.integral_t_s = None

    def offset_ff(self) -> np.ndarray:
        """The learnt acceleration offset fed forward into planned flight [m/s^2], bounded."""
        return np.clip(self.ki * self.state.integral, -OFFSET_FF_MAX_MPS2, OFFSET_FF_MAX_MPS2)

    # ------------------------------------------------------------------ commands

    def go_to(self, inp: TickInput, goal: np.ndarray, mode: Mode, reason: str,
              use_volume: bool = True, limits: VehicleLimits | None = None) -> TickOutput:
        """plan_to_rest far from the goal (within ``limits``, default the vehicle's), the linear law near it
        (with hysteresis)."""
        s = self.state
        v = inp.vehicle
        assert v is not None
        err = float(np.linalg.norm(v.position - goal))
        speed = float(np.linalg.norm(v.velocity))
        if s.hover_linear and err > HOVER_EXIT_M:
            s.hover_linear = False
        elif not s.hover_linear and err < HOVER_ENTER_M and speed < HOVER_ENTER_SPEED:
            s.hover_linear = True
        if s.hover_linear:
            return self.linear_to(inp, goal, mode, reason)
        a0 = self.a0(v)
        lim = self.limits if limits is None else limits
        plan = plan_to_rest(v.position, v.velocity, a0, goal, lim,
                            self.plan_volume.grown_to(v.position) if use_volume else None)
        if not plan.ok and use_volume:
            plan = plan_to_rest(v.position, v.velocity, a0, goal, lim, None)
        if not plan.ok:
            thrust, rates = self.linear_law(v, goal, np.zeros(3))
            return TickOutput(inp.t_s, mode, f"{reason}: to-rest plan failed ({plan.reason}); linear law", True,
                              thrust, rates, plan=plan, target_m=tuple(map(float, goal)))
        thrust, rates = self.command_from_plan(plan, v)
        return TickOutput(inp.t_s, mode, reason, True, thrust, rates, plan=plan, target_m=tuple(map(float, goal)))

    def linear_to(self, inp: TickInput, goal: np.ndarray, mode: Mode, reason: str) -> TickOutput:
        """The linear law to ``goal`` at rest, as this tick's output (the vehicle estimate must be there)."""
        assert inp.vehicle is not None
        thrust, rates = self.linear_law(inp.vehicle, goal, np.zeros(3))
        return TickOutput(inp.t_s, mode, reason + " (linear law)", True, thrust, rates,
                          target_m=tuple(map(float, goal)))

    def a0(self, v: VehicleEstimate) -> np.ndarray:
        """Initial acceleration for a plan: the previous plan's reference at this instant.

        Planning from the measured (lagged) acceleration makes successive plans
        fight the vehicle's thrust and rate lag; position and velocity come
        from the estimate, so the loop is closed through them (DESIGN 10).
        """
        s = self.state
        if s.ref_plan is None:
            return v.acceleration
        return np.asarray(s.ref_plan.sample(max(v.t_s - s.ref_t0_s, 0.0))[2])

    def command_from_plan(self, plan: InterceptionPlan, v: VehicleEstimate) -> tuple[float, tuple]:
        """The command from a new plan made from ``v``: it becomes the reference, read at its start."""
        s = self.state
        s.ref_plan, s.ref_t0_s = plan, v.t_s
        s.integral_t_s = None
        return self.command_from_ref(v)

    def command_from_ref(self, v: VehicleEstimate) -> tuple[float, tuple]:
        """The command read from the last plan at this instant (no new plan this tick)."""
        s = self.state
        plan = s.ref_plan
        assert plan is not None
        return self.command(CommandLaw(LawKind.PLAN, s.ref_t0_s, plan, offset=tuple(self.offset_ff().tolist())),
                            v.t_s, v.R)

    def command(self, law: CommandLaw, t_s: float, R: object) -> tuple[float, tuple]:
        """The command of ``law`` at the effect time ``t_s`` and attitude ``R``, noted as this tick's."""
        if law.kind in (LawKind.FIXED, LawKind.LEVEL):
            law = dataclasses.replace(law, t0_s=t_s)  # the time it was made at, so that it expires
        thrust, rates = self.law_command(law, t_s, R)
        self.state.made = (law, thrust, rates)
        return thrust, rates

    def law_command(self, law: CommandLaw, t_s: float, R: object) -> tuple[float, tuple]:
        """Thrust [m/s^2] and FLU rates [rad/s] of a command law (see :class:`CommandLaw`)."""
        kind = law.kind
        if kind is LawKind.FIXED:
            return law.thrust, law.rates
        if kind is LawKind.LEVEL:
            _, rates = thrust_and_rates(_ZERO3, _ZERO3, R, self.g, self.att_gain)
            return law.thrust, (float(rates[0]), float(rates[1]), 0.0)
        if kind is LawKind.PLAN:
            assert law.plan is not None
            # read the plan slightly ahead so the command leads the vehicle's thrust and rate lag; the
            # acceleration offset learnt by the hover law's integral (thrust-map error) is fed forward
            _, _, acc, jerk = law.plan.sample(max(t_s - law.t0_s, 0.0) + self.lookahead)
            acc = np.asarray(acc) - np.asarray(law.offset)
        elif kind is LawKind.LINEAR:  # its acceleration carried along its own jerk
            h = t_s - law.t0_s
            (ax, ay, az), jerk = law.acc, law.jerk
            acc = (ax + jerk[0] * h, ay + jerk[1] * h, az + jerk[2] * h)
        else:
            raise ValueError(f"unknown command law kind {kind!r}")
        thrust, rates = thrust_and_rates(acc, jerk, R, self.g, self.att_gain)
        return self.clamp(thrust, rates, R)

    def linear_law(self, v: VehicleEstimate, goal: np.ndarray, v_goal: np.ndarray) -> tuple[float, tuple]:
        """PID on position (triple pole), thrust axis steered by attitude feedback; no bang-bang.

        The integral learns only while the vehicle flies our setpoints: while it lands or holds on
        its own (offboard lost, link down) the error says nothing about the thrust map, and an
        integral wound up there and fed forward into the next take-off climbed past the ceiling
        (fault campaign). It is kept between engagements within one spell of control."""
        s = self.state
        s.ref_plan = None
        e = v.position - goal
        if s.integral_t_s is not None and s.in_control:
            dt = min(max(v.t_s - s.integral_t_s, 0.0), 0.05)
            s.integral = np.clip(s.integral + e * dt, -0.5 / max(self.ki, 1e-9) * 4.0,
                                 0.5 / max(self.ki, 1e-9) * 4.0)
        s.integral_t_s = v.t_s if s.in_control else None
        a_des = -self.kp * e - self.kd * (v.velocity - v_goal) - self.ki * s.integral
        n = float(np.linalg.norm(a_des))
        if n > HOVER_ACC_LIMIT:
            a_des *= HOVER_ACC_LIMIT / n
        j_des = -self.kp * (v.velocity - v_goal) - self.kd * v.acceleration - self.ki * e
        return self.command(CommandLaw(LawKind.LINEAR, v.t_s, acc=tuple(a_des.tolist()), jerk=tuple(j_des.tolist())),
                            v.t_s, v.R)

    def clamp(self, thrust: float, rates: np.ndarray, R: object) -> tuple[float, tuple]:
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
