"""PX4-like autopilot semantics: arming, modes, offboard setpoints, failsafe.

Pure logic, no I/O and no clock: every method takes the time ``now_s`` and the
true vehicle state, and returns what a MAVLink endpoint must say (ACK result,
status texts). :meth:`Autopilot.update` returns the motor input for the quad.

Decisions where the brief left room (PX4 has parameters for each):
- Arming is accepted only in OFFBOARD (arm after switching), else DENIED.
- OFFBOARD needs an unbroken stream of valid setpoints (no gap above 0.5 s,
  i.e. above 2 Hz) that started at least 1 s ago; otherwise
  TEMPORARILY_REJECTED (retry after streaming).
- Setpoint loss in OFFBOARD for longer than the timeout: armed -> AUTO.LAND
  (level, descend at 0.5 m/s, disarm 0.5 s after touch-down); disarmed ->
  MANUAL. Both say so in a STATUSTEXT.
- Disarm in flight needs the PX4 force magic (param2 = 21196), else DENIED.
- Supported target modes: MANUAL (only while disarmed), OFFBOARD, AUTO.LAND.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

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
PX4_SUB_AUTO_LAND = 6

MAV_CMD_NAV_LAND = 21
MAV_CMD_DO_SET_MODE = 176
MAV_CMD_COMPONENT_ARM_DISARM = 400
MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
FORCE_MAGIC = 21196

#: SET_ATTITUDE_TARGET type_mask: attitude ignored, body rates and thrust used.
TYPE_MASK_BODY_RATES = 128

PRESTREAM_S = 1.0
"""Setpoints must have streamed this long before OFFBOARD is accepted [s]."""
MAX_STREAM_GAP_S = 0.5
"""A gap this long or longer breaks the stream (the rate must be above 2 Hz) [s]."""
LAND_SPEED_MPS = 0.5
LAND_DISARM_AFTER_S = 0.5
LEVEL_GAIN_PER_S = 6.0
LAND_VELOCITY_GAIN_PER_S = 3.0
TEXT_REPEAT_S = 1.0
"""The same refusal text is repeated at most once per this period [s]."""


class Mode(IntEnum):
    MANUAL = 1
    AUTO_LAND = 2
    OFFBOARD = 3


def custom_mode_of(mode: Mode) -> int:
    """HEARTBEAT custom_mode for a mode (PX4 layout)."""
    if mode is Mode.OFFBOARD:
        return PX4_MAIN_OFFBOARD << 16
    if mode is Mode.AUTO_LAND:
        return (PX4_MAIN_AUTO << 16) | (PX4_SUB_AUTO_LAND << 24)
    return PX4_MAIN_MANUAL << 16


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

    params: QuadParams
    offboard_timeout_s: float = 0.5
    rate_limit_radps: float = 12.0
    armed: bool = False
    mode: Mode = Mode.MANUAL
    setpoint: Setpoint | None = None
    stream_start_s: float | None = None
    last_setpoint_s: float | None = None
    _landed_since_s: float | None = None
    _said: dict = field(default_factory=dict)
    failsafes: int = 0

    # ---------------------------------------------------------------- helpers

    @property
    def custom_mode(self) -> int:
        return custom_mode_of(self.mode)

    def stream_ok(self, now_s: float) -> bool:
        """Setpoints have streamed above 2 Hz for the last PRESTREAM_S."""
        return (self.last_setpoint_s is not None and self.stream_start_s is not None
                and now_s - self.last_setpoint_s < MAX_STREAM_GAP_S
                and now_s - self.stream_start_s >= PRESTREAM_S - 1e-3)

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
            return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Arm/disarm refused: param1 must be 0 or 1"),))
        force = _finite(param2) and int(param2) == FORCE_MAGIC
        if param1 == 1.0:
            if self.armed:
                return Reply(MavResult.ACCEPTED, accepted=True)
            if self.mode is not Mode.OFFBOARD:
                return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Arming denied: switch to offboard first"),))
            self.armed = True
            self._landed_since_s = None
            return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, "Armed by external command"),), True)
        if not self.armed:
            return Reply(MavResult.ACCEPTED, accepted=True)
        if not landed(vehicle) and not force:
            return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Disarming denied: not landed"),))
        self._disarm()
        return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, "Disarmed by external command"),), True)

    def set_mode(self, now_s: float, param1: float, param2: float, param3: float) -> Reply:
        """MAV_CMD_DO_SET_MODE: param1 base mode (custom flag), param2 PX4 main mode, param3 sub mode."""
        if not _finite(param1, param2):
            return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Mode change refused: NaN in base/main mode"),))
        if not int(param1) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Mode change refused: custom mode flag unset"),))
        main = int(param2)
        if main == PX4_MAIN_OFFBOARD:
            if self.mode is Mode.OFFBOARD:
                return Reply(MavResult.ACCEPTED, accepted=True)
            if not self.stream_ok(now_s):
                return Reply(MavResult.TEMPORARILY_REJECTED,
                             (Text(Severity.WARNING, "Offboard refused: stream setpoints >2 Hz for 1 s"),))
            self.mode = Mode.OFFBOARD
            return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, "Switched to offboard"),), True)
        if main == PX4_MAIN_AUTO:
            if not _finite(param3) or int(param3) != PX4_SUB_AUTO_LAND:
                return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Mode refused: only AUTO.LAND supported"),))
            return self._enter_land(now_s, "Landing on request")
        if main == PX4_MAIN_MANUAL:
            if self.armed:
                return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Manual refused while armed (no RC)"),))
            self.mode = Mode.MANUAL
            return Reply(MavResult.ACCEPTED, accepted=True)
        return Reply(MavResult.DENIED, (Text(Severity.WARNING, f"Mode refused: main mode {main} unsupported"),))

    def land(self, now_s: float) -> Reply:
        """MAV_CMD_NAV_LAND: land where it is."""
        return self._enter_land(now_s, "Landing on request")

    def _enter_land(self, now_s: float, why: str) -> Reply:
        if not self.armed:
            return Reply(MavResult.DENIED, (Text(Severity.WARNING, "Land refused: not armed"),))
        self.mode = Mode.AUTO_LAND
        self._landed_since_s = None
        return Reply(MavResult.ACCEPTED, (Text(Severity.INFO, why),), True)

    def _disarm(self) -> None:
        self.armed = False
        self._landed_since_s = None
        if self.mode is Mode.AUTO_LAND:
            self.mode = Mode.MANUAL

    # ---------------------------------------------------------------- setpoints

    def attitude_target(self, now_s: float, type_mask: int, rates_flu_radps, thrust: float) -> Reply:
        """SET_ATTITUDE_TARGET, body rates already in FLU [rad/s], thrust normalised 0..1."""
        if type_mask != TYPE_MASK_BODY_RATES:
            return Reply(None, self._say_once(now_s, "mask", Severity.WARNING,
                                              f"Setpoint refused: type_mask {type_mask}, need 128"))
        w = tuple(float(x) for x in rates_flu_radps)
        if not _finite(*w, thrust):
            return Reply(None, self._say_once(now_s, "nan", Severity.WARNING, "Setpoint refused: NaN/inf rate or thrust"))
        lim = self.rate_limit_radps
        w = tuple(min(max(x, -lim), lim) for x in w)
        u = min(max(float(thrust), 0.0), 1.0)
        if self.last_setpoint_s is None or now_s - self.last_setpoint_s >= MAX_STREAM_GAP_S:
            self.stream_start_s = now_s
        self.last_setpoint_s = now_s
        self.setpoint = Setpoint(w, u, now_s)  # type: ignore[arg-type]
        return Reply(None, (), True)

    # ---------------------------------------------------------------- the tick

    def update(self, now_s: float, vehicle: QuadState) -> tuple[QuadInput, tuple[Text, ...]]:
        """Failsafe and landing logic, then the motor input for the quad."""
        texts: tuple[Text, ...] = ()
        lost = self.last_setpoint_s is None or now_s - self.last_setpoint_s > self.offboard_timeout_s
        if self.mode is Mode.OFFBOARD and lost:
            self.failsafes += 1
            age = float("inf") if self.last_setpoint_s is None else now_s - self.last_setpoint_s
            if self.armed:
                self.mode = Mode.AUTO_LAND
                self._landed_since_s = None
                texts += (Text(Severity.CRITICAL, f"Failsafe: no offboard setpoint {age:.2f} s, landing"),)
            else:
                self.mode = Mode.MANUAL
                texts += (Text(Severity.WARNING, f"Offboard lost ({age:.2f} s without setpoint)"),)
        if not self.armed:
            return QuadInput(), texts
        if self.mode is Mode.OFFBOARD and self.setpoint is not None:
            return QuadInput(self.setpoint.rates_flu_radps, self.setpoint.throttle), texts
        if self.mode is Mode.AUTO_LAND:
            if landed(vehicle):
                if self._landed_since_s is None:
                    self._landed_since_s = now_s
                elif now_s - self._landed_since_s >= LAND_DISARM_AFTER_S:
                    self._disarm()
                    return QuadInput(), texts + (Text(Severity.INFO, "Landing detected, disarmed"),)
            else:
                self._landed_since_s = None
            return self._land_input(vehicle), texts
        # Armed in MANUAL without RC cannot happen (arming needs offboard); keep motors idle.
        return QuadInput(), texts

    def _land_input(self, s: QuadState) -> QuadInput:
        """Level the vehicle (rate towards the upright) and descend at LAND_SPEED_MPS."""
        R = s.R_arena_flu
        up_body = R.T @ np.array([0.0, 0.0, 1.0])
        w = LEVEL_GAIN_PER_S * np.cross(np.array([0.0, 0.0, 1.0]), up_body)
        w[2] = 0.0
        lim = self.rate_limit_radps
        w = np.clip(w, -lim, lim)
        cos_tilt = max(R[2, 2], 0.5)
        a = (self.params.g_mps2 + LAND_VELOCITY_GAIN_PER_S * (-LAND_SPEED_MPS - s.velocity_mps[2])) / cos_tilt
        a = min(max(a, 0.0), self.params.a_full_mps2)
        return QuadInput((float(w[0]), float(w[1]), 0.0), self.params.throttle_from_thrust(a))
