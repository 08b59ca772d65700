"""PX4's commander as the simulator plays it: modes, arming, offboard, failsafe, auto-disarm.

Pure logic, no I/O and no clock: every method takes the time ``now_s`` and
the true vehicle state, and returns what a MAVLink endpoint must say (ACK
result, status texts). :meth:`Autopilot.update` returns the motor input for
the quad. The parameters are PX4's (:class:`~sim_bridge.px4_params.ParamStore`,
from ``sim.autopilot``), read every tick, so a PARAM_SET acts at once.

The rules, each from PX4's documentation or source (commander, failsafe
framework, mode requirements):

- Boots disarmed in Hold (AUTO.LOITER, COM_FLTMODE_BOOT's default). Its
  estimate is the true state and it assumes the EKF origin is set, so Hold
  can run. (A real PX4 fusing mocap without a global origin cannot run Hold,
  and refuses to arm in it: "No valid global position estimate".)
- Arming (MAV_CMD_COMPONENT_ARM_DISARM 400) is accepted in Hold and in
  Offboard (there only while setpoints arrive: newest younger than
  COM_OF_LOSS_T); denied in Land and Return ("mode not suitable for
  arming") and in Manual (the sim has no RC). param2 = 21196 forces it.
- Offboard (DO_SET_MODE 176 main mode 6, or the SET_MODE message) follows
  PX4's code, not its documentation's "a second of setpoints above 2 Hz":
  disarmed, every mode change is accepted (UserModeIntention::change:
  "Always allow mode change while disarmed"); armed, offboard must be able
  to run (HealthAndArmingChecks::canRun), and its one requirement is the
  offboard signal, which OffboardChecks::checkAndReport (checks/
  offboardCheck.cpp) sets from the newest offboard_control_mode being
  younger than COM_OF_LOSS_T, with no count or rate of setpoints. A refused
  switch is TEMPORARILY_REJECTED (Commander::handle_command, DO_SET_MODE).
  So "arm, set a setpoint, start offboard" (MAVSDK's documented flow) and
  "offboard, then arm" both work.
- Auto-disarm: COM_DISARM_PRFLT after arming when no take-off follows,
  COM_DISARM_LAND after landing (in any mode, Offboard included).
- Offboard loss (armed in Offboard, newest setpoint older than
  COM_OF_LOSS_T) runs the COM_OBL_RC_ACT action as PX4's failsafe framework
  does: a mode fallback that clears when setpoints return (the vehicle goes
  back to Offboard), except Disarm and Terminate. The actions:
  0-2 (Position, Altitude, Stabilized: stick modes): the sim has no RC, so it
  does what PX4 1.17+ does then, NAV_RCL_ACT's default: Return.
  3 Return: back above the home position (where it armed) at the current
  height, then land there (RTL_RETURN_ALT and the cone are not simulated).
  4 Land: hold the horizontal position, descend at LAND_SPEED_MPS.
  5 Hold: hold the position where the failsafe began.
  6 Terminate: motors off until restart. 7 Disarm: motors off.
  Its own modes limit roll and pitch rates to MC_ROLLRATE_MAX / MC_PITCHRATE_MAX;
  offboard rate setpoints are not clamped by them (PX4 passes them to the rate
  controller as they are), only by the airframe's ``rate_limit_radps``.
- Disarm in flight needs the force magic (param2 = 21196), else DENIED.
- Land and Return need the vehicle armed; Manual only while disarmed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from sim_bridge.px4_params import ParamStore
from sim_bridge.quad import QuadInput, QuadParams, QuadState


class MavResult(IntEnum):
    """MAV_RESULT values used in COMMAND_ACK."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


class Severity(IntEnum):
    """MAV_SEVERITY values used in STATUSTEXT."""

    CRITICAL = 2
    WARNING = 4
    NOTICE = 5
    INFO = 6


# PX4 custom mode (px4_custom_mode.h): main mode in bits 16-23, sub mode in bits 24-31.
PX4_MAIN_MANUAL = 1
PX4_MAIN_AUTO = 4
PX4_MAIN_OFFBOARD = 6
PX4_SUB_AUTO_LOITER = 3
PX4_SUB_AUTO_RTL = 5
PX4_SUB_AUTO_LAND = 6

MAV_CMD_NAV_RETURN_TO_LAUNCH = 20
MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
FORCE_MAGIC = 21196

#: SET_ATTITUDE_TARGET type_mask: attitude ignored, body rates and thrust used.
TYPE_MASK_BODY_RATES = 128

LAND_SPEED_MPS = 0.5
"""Descent speed of Land and of Return's landing (PX4's MPC_LAND_SPEED, not simulated as a parameter) [m/s]."""
TILT_MAX_RAD = math.radians(20.0)
"""Largest tilt the sim's own modes command [rad]."""
KP_XY_PER_S2, KD_XY_PER_S = 1.0, 2.0
"""Horizontal position hold of the sim's own modes: critically damped, 1 rad/s."""
KP_Z_PER_S2, KD_Z_PER_S = 4.0, 4.0
"""Vertical position hold (Hold, Return's transit) [1/s^2], [1/s]."""
ATTITUDE_GAIN_PER_S = 6.0
"""Body rate per radian between the thrust axis and the wanted one [1/s]."""
RETURN_ARRIVED_M = 0.15
"""Return lands once this close (horizontally) above home and slower than RETURN_ARRIVED_SPEED_MPS [m]."""
RETURN_ARRIVED_SPEED_MPS = 0.3
TEXT_REPEAT_S = 1.0
"""The same refusal text is repeated at most once per this period [s]."""


class Mode(IntEnum):
    """The navigation modes the sim has (what HEARTBEAT reports)."""

    HOLD = 1
    OFFBOARD = 2
    LAND = 3
    RETURN = 4
    MANUAL = 5
    TERMINATED = 6


_CUSTOM_MODE = {
    Mode.HOLD: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LOITER),
    Mode.OFFBOARD: (PX4_MAIN_OFFBOARD, 0),
    Mode.LAND: (PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND),
    Mode.RETURN: (PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL),
    Mode.MANUAL: (PX4_MAIN_MANUAL, 0),
    Mode.TERMINATED: (PX4_MAIN_MANUAL, 0),  # PX4 reports flight termination with the manual main mode
}


def custom_mode_of(mode: Mode) -> int:
    """HEARTBEAT custom_mode for a mode (PX4 layout)."""
    main, sub = _CUSTOM_MODE[mode]
    return (main << 16) | (sub << 24)


#: COM_OBL_RC_ACT value -> fallback mode (None: Terminate / Disarm, handled apart).
_OFFBOARD_LOSS_ACTION = {0: Mode.RETURN, 1: Mode.RETURN, 2: Mode.RETURN, 3: Mode.RETURN, 4: Mode.LAND,
                         5: Mode.HOLD}
OBL_TERMINATE, OBL_DISARM = 6, 7


@dataclass(frozen=True)
class Text:
    """A STATUSTEXT to send (at most 50 characters)."""

    severity: Severity
    text: str


@dataclass(frozen=True)
class Reply:
    """What the endpoint must answer: an ACK result (None for non-commands) and texts."""

    result: MavResult | None = None
    texts: tuple[Text, ...] = ()
    accepted: bool = False


def _denied(text: str, result: MavResult = MavResult.DENIED) -> Reply:
    return Reply(result, (Text(Severity.WARNING, text[:50]),))


@dataclass(frozen=True)
class Setpoint:
    """An accepted rate setpoint: body rates FLU [rad/s] (already converted from FRD), throttle 0..1."""

    rates_flu_radps: tuple[float, float, float]
    throttle: float
    received_s: float


LANDED_HEIGHT_M = 0.02
LANDED_SPEED_MPS = 0.2


def landed(vehicle: QuadState) -> bool:
    """PX4's land detector, simplified: on the floor, or just above it and nearly still."""
    return vehicle.on_floor or (vehicle.position_m[2] <= LANDED_HEIGHT_M
                                and float(np.linalg.norm(vehicle.velocity_mps)) < LANDED_SPEED_MPS)


def _finite(*xs: float) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


@dataclass
class Autopilot:
    """State machine of the simulated PX4 (see the module docstring for its rules)."""

    quad: QuadParams
    parameters: ParamStore
    rate_limit_radps: float = 12.0
    armed: bool = False
    intent: Mode = Mode.HOLD
    """The mode asked for (PX4's user-intended mode); :attr:`mode` is the one flown."""
    fallback: Mode | None = None
    """The offboard-loss failsafe mode while it is active."""
    terminated: bool = False
    setpoint: Setpoint | None = None
    last_setpoint_s: float | None = None
    failsafes: int = 0
    _armed_s: float = 0.0
    _taken_off: bool = False
    _landed_since_s: float | None = None
    _home_m: np.ndarray | None = None
    _target_m: np.ndarray | None = None
    _returned: bool = False
    _said: dict = field(default_factory=dict)

    # ---------------------------------------------------------------- state

    @property
    def mode(self) -> Mode:
        """The mode flown and reported in HEARTBEAT."""
        if self.terminated:
            return Mode.TERMINATED
        return self.fallback if self.fallback is not None else self.intent

    @property
    def custom_mode(self) -> int:
        return custom_mode_of(self.mode)

    @property
    def in_failsafe(self) -> bool:
        return self.terminated or self.fallback is not None

    @property
    def flying_setpoints(self) -> bool:
        """In the mode that flies the ground station's setpoints (Offboard, not a failsafe fallback)."""
        return self.mode is Mode.OFFBOARD

    def offboard_signal(self, now_s: float) -> bool:
        """PX4's offboard proof of life: the newest setpoint is younger than COM_OF_LOSS_T."""
        return (self.last_setpoint_s is not None
                and now_s - self.last_setpoint_s < self.parameters.get("COM_OF_LOSS_T"))

    def _say_once(self, now_s: float, key: str, sev: Severity, text: str) -> tuple[Text, ...]:
        last = self._said.get(key)
        if last is not None and now_s - last < TEXT_REPEAT_S:
            return ()
        self._said[key] = now_s
        return (Text(sev, text[:50]),)

    # ---------------------------------------------------------------- commands

    def arm_disarm(self, now_s: float, param1: float, param2: float, vehicle: QuadState) -> Reply:
        """MAV_CMD_COMPONENT_ARM_DISARM: param1 1 = arm, 0 = disarm; param2 21196 = force."""
        if not _finite(param1) or param1 not in (0.0, 1.0):
            return _denied("Arm/disarm refused: param1 must be 0 or 1")
        force = _finite(param2) and int(param2) == FORCE_MAGIC
        if param1 == 1.0:
            return self._arm(now_s, force, vehicle)
        if not self.armed:
            return Reply(MavResult.ACCEPTED, accepted=True)
        if not landed(vehicle) and not force:
            return _denied("Disarming denied: not landed")
        self._disarm()
        return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, "Disarmed by external command"),), True)

    def _arm(self, now_s: float, force: bool, vehicle: QuadState) -> Reply:
        if self.armed:
            return Reply(MavResult.ACCEPTED, accepted=True)
        if self.terminated:
            return _denied("Arming denied: flight terminated (restart)")
        if not force:
            mode = self.mode
            if mode is Mode.OFFBOARD and not self.offboard_signal(now_s):
                return _denied("Arming denied: no offboard signal", MavResult.TEMPORARILY_REJECTED)
            if mode in (Mode.LAND, Mode.RETURN):
                return _denied("Arming denied: mode not suitable for arming")
            if mode is Mode.MANUAL:
                return _denied("Arming denied: no manual control input")
        self.armed = True
        self._armed_s = now_s
        self._taken_off = False
        self._landed_since_s = None
        self._home_m = np.array(vehicle.position_m, dtype=float)
        self._target_m = None
        return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, "Armed by external command"),), True)

    def set_mode(self, now_s: float, param1: float, param2: float, param3: float) -> Reply:
        """MAV_CMD_DO_SET_MODE: param1 base mode (custom flag), param2 PX4 main mode, param3 sub mode."""
        if not _finite(param1, param2):
            return _denied("Mode change refused: NaN in base/main mode")
        if not int(param1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return _denied("Mode change refused: custom mode flag unset")
        if self.terminated:
            return _denied("Mode change refused: flight terminated")
        main = int(param2)
        if main == PX4_MAIN_OFFBOARD:
            if self.intent is Mode.OFFBOARD and self.fallback is None:
                return Reply(MavResult.ACCEPTED, accepted=True)
            if self.armed and not self.offboard_signal(now_s):
                return _denied("Offboard refused: no setpoint within COM_OF_LOSS_T", MavResult.TEMPORARILY_REJECTED)
            return self._switch(Mode.OFFBOARD, "Switched to offboard")
        if main == PX4_MAIN_AUTO:
            sub = int(param3) if _finite(param3) else -1
            if sub == PX4_SUB_AUTO_LOITER:
                return self._switch(Mode.HOLD, "Holding position" if self.armed else "")
            if sub == PX4_SUB_AUTO_LAND:
                return self._armed_switch(Mode.LAND, "Landing on request")
            if sub == PX4_SUB_AUTO_RTL:
                return self._armed_switch(Mode.RETURN, "Returning on request")
            return _denied(f"Mode refused: AUTO sub mode {sub} not simulated")
        if main == PX4_MAIN_MANUAL:
            if self.armed:
                return _denied("Manual refused while armed (no RC)")
            return self._switch(Mode.MANUAL, "")
        return _denied(f"Mode refused: main mode {main} not simulated")

    def land(self, now_s: float) -> Reply:
        """MAV_CMD_NAV_LAND: land where it is."""
        return self.set_mode(now_s, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_AUTO, PX4_SUB_AUTO_LAND)

    def return_to_launch(self, now_s: float) -> Reply:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH."""
        return self.set_mode(now_s, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, PX4_MAIN_AUTO, PX4_SUB_AUTO_RTL)

    def _armed_switch(self, mode: Mode, why: str) -> Reply:
        if not self.armed:
            return _denied(f"{mode.name.title()} refused: not armed")
        return self._switch(mode, why)

    def _switch(self, mode: Mode, why: str) -> Reply:
        """A mode change by command: it is the new intent, and it ends a failsafe (user takeover)."""
        self.intent = mode
        self.fallback = None
        self._target_m = None
        self._returned = False
        return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, why),) if why else (), True)

    def _disarm(self) -> None:
        self.armed = False
        self.fallback = None  # PX4 clears failsafe actions on disarm
        self._landed_since_s = None
        self._target_m = None

    # ---------------------------------------------------------------- setpoints

    def attitude_target(self, now_s: float, type_mask: int, rates_flu_radps, thrust: float) -> Reply:
        """SET_ATTITUDE_TARGET, body rates already in FLU [rad/s], thrust normalised 0..1.

        In every mode a setpoint is proof of life for offboard; only Offboard flies it."""
        if type_mask != TYPE_MASK_BODY_RATES:
            return Reply(None, self._say_once(now_s, "mask", Severity.WARNING,
                                              f"Setpoint refused: type_mask {type_mask}, need 128"))
        w = tuple(float(x) for x in rates_flu_radps)
        if not _finite(*w, thrust):
            return Reply(None, self._say_once(now_s, "nan", Severity.WARNING, "Setpoint refused: NaN/inf rate or thrust"))
        lim = self.rate_limit_radps
        w = tuple(min(max(x, -lim), lim) for x in w)
        u = min(max(float(thrust), 0.0), 1.0)
        self.last_setpoint_s = now_s
        self.setpoint = Setpoint(w, u, now_s)  # type: ignore[arg-type]
        return Reply(None, (), True)

    # ---------------------------------------------------------------- the tick

    def update(self, now_s: float, vehicle: QuadState) -> tuple[QuadInput, tuple[Text, ...]]:
        """Failsafe, land detection and auto-disarm, then the motor input for the quad."""
        texts = self._offboard_failsafe(now_s)
        if self.armed:
            texts += self._auto_disarm(now_s, vehicle)
        if not self.armed or self.terminated:
            return QuadInput(), texts
        mode = self.mode
        if mode is Mode.OFFBOARD:
            sp = self.setpoint
            return (QuadInput() if sp is None else QuadInput(sp.rates_flu_radps, sp.throttle)), texts
        if mode in (Mode.HOLD, Mode.LAND, Mode.RETURN) and self._taken_off and not landed(vehicle):
            return self._own_mode_input(mode, vehicle), texts
        return QuadInput(), texts  # on the ground (or Manual, force-armed): motors at idle

    def _offboard_failsafe(self, now_s: float) -> tuple[Text, ...]:
        if not self.armed or self.intent is not Mode.OFFBOARD or self.terminated:
            return ()
        signal = self.offboard_signal(now_s)
        if signal and self.fallback is not None:
            self.fallback = None
            return (Text(Severity.INFO, "Offboard setpoints back: offboard again"),)
        if signal or self.fallback is not None:
            return ()
        self.failsafes += 1
        age = math.inf if self.last_setpoint_s is None else now_s - self.last_setpoint_s
        action = int(self.parameters.get("COM_OBL_RC_ACT"))
        if action == OBL_TERMINATE:
            self.terminated = True
            self._disarm()
            return (Text(Severity.CRITICAL, f"Failsafe: no offboard setpoint {age:.2f} s: terminate"),)
        if action == OBL_DISARM:
            self._disarm()
            return (Text(Severity.CRITICAL, f"Failsafe: no offboard setpoint {age:.2f} s: disarm"),)
        self.fallback = _OFFBOARD_LOSS_ACTION[action]
        self._target_m = None
        self._returned = False
        return (Text(Severity.CRITICAL, f"Failsafe: no offboard setpoint {age:.2f} s: {self.fallback.name.lower()}"),)

    def _auto_disarm(self, now_s: float, vehicle: QuadState) -> tuple[Text, ...]:
        """COM_DISARM_PRFLT before take-off, COM_DISARM_LAND after landing (PX4 commander)."""
        p = self.parameters
        on_ground = landed(vehicle)
        if not on_ground:
            self._taken_off = True
            self._landed_since_s = None
            return ()
        if self._landed_since_s is None:
            self._landed_since_s = now_s
        if not self._taken_off:
            limit = p.get("COM_DISARM_PRFLT")
            if limit > 0 and now_s - self._armed_s >= limit:
                self._disarm()
                return (Text(Severity.INFO, "Disarmed by auto preflight disarming"),)
            return ()
        limit = p.get("COM_DISARM_LAND")
        if limit > 0 and now_s - self._landed_since_s >= limit:
            self._disarm()
            return (Text(Severity.INFO, "Landing detected, disarmed"),)
        return ()

    # ---------------------------------------------------------------- own modes

    def _own_mode_input(self, mode: Mode, s: QuadState) -> QuadInput:
        """Hold, Land and Return on the true state (the sim's estimate is perfect)."""
        p = np.asarray(s.position_m, dtype=float)
        if self._target_m is None:
            self._target_m = p.copy()
            if mode is Mode.RETURN and self._home_m is not None:
                self._target_m[:2] = self._home_m[:2]
        target = self._target_m
        if mode is Mode.RETURN and not self._returned:
            v = np.asarray(s.velocity_mps, dtype=float)
            if (float(np.linalg.norm(p[:2] - target[:2])) < RETURN_ARRIVED_M
                    and float(np.linalg.norm(v)) < RETURN_ARRIVED_SPEED_MPS):
                self._returned = True
        descend = mode is Mode.LAND or (mode is Mode.RETURN and self._returned)
        return self._track(s, target, descend)

    def _track(self, s: QuadState, target: np.ndarray, descend: bool) -> QuadInput:
        """PD on position (z: on the descent speed when descending), thrust axis turned by body rates."""
        g = self.quad.g_mps2
        p, v = np.asarray(s.position_m, dtype=float), np.asarray(s.velocity_mps, dtype=float)
        a = np.empty(3)
        a[:2] = KP_XY_PER_S2 * (target[:2] - p[:2]) - KD_XY_PER_S * v[:2]
        a[2] = KD_Z_PER_S * (-LAND_SPEED_MPS - v[2]) if descend else KP_Z_PER_S2 * (target[2] - p[2]) - KD_Z_PER_S * v[2]
        a_xy_max = g * math.tan(TILT_MAX_RAD)
        n = float(np.hypot(a[0], a[1]))
        if n > a_xy_max:
            a[:2] *= a_xy_max / n
        f = a + np.array([0.0, 0.0, g])
        f[2] = max(f[2], 0.3 * g)
        R = s.R_arena_flu
        b3 = R[:, 2]
        b3_want = f / float(np.linalg.norm(f))
        w = ATTITUDE_GAIN_PER_S * (R.T @ np.cross(b3, b3_want))
        lim_roll = math.radians(self.parameters.get("MC_ROLLRATE_MAX"))
        lim_pitch = math.radians(self.parameters.get("MC_PITCHRATE_MAX"))
        roll = float(min(max(w[0], -lim_roll), lim_roll))
        pitch = float(min(max(w[1], -lim_pitch), lim_pitch))
        thrust = min(max(float(f @ b3), 0.0), self.quad.a_full_mps2)
        return QuadInput((roll, pitch, 0.0), self.quad.throttle_from_thrust(thrust))

    @classmethod
    def from_config(cls, quad: QuadParams, autopilot_cfg, rate_limit_radps: float) -> "Autopilot":
        """From ``sim.autopilot`` (its parameters) and the airframe's rate clamp."""
        return cls(quad, ParamStore.from_config(autopilot_cfg), rate_limit_radps=rate_limit_radps)
