"""ArduPilot Copter as the simulator plays it: modes, arming, GUIDED/GUIDED_NOGPS angle control, failsafes.

Pure logic, no I/O and no clock, like the PX4 personality
(:mod:`sim_bridge.autopilot`, whose result and text types it shares): every
method takes the time ``now_s`` and the true vehicle state and returns what
the MAVLink endpoint must say; :meth:`ArduCopter.update` returns the motor
input for the same quad physics. Parameters are read every tick from
:class:`~sim_bridge.ardupilot_params.ArduParamStore`, so a PARAM_SET acts at
once. Written from ArduPilot's source (files and functions named; no code
taken over); where the simulator simplifies, it says so.

Modes (ArduCopter/mode.h ``Mode::Number``): every Copter mode number is
known by name; STABILIZE, ALT_HOLD, GUIDED, LOITER, RTL, LAND, BRAKE and
GUIDED_NOGPS are flown. A mode change (Copter::set_mode, mode.cpp) is always
allowed disarmed; armed, a mode that needs a position is refused without one
("Mode change to GUIDED failed: requires position"); an unknown number says
"No such mode N" (AP_Vehicle::notify_no_such_mode); a known mode the
simulator does not fly says "... failed: not simulated" (the simulator's own
words). Boots in INITIAL_MODE.

Arming (AP_Arming::arm, AP_Arming_Copter::arm, GCS_MAVLINK::handle_command_
component_arm_disarm): param2 2989 or 21196 skips all but the mandatory
checks. During an arm attempt every failure is said as "Arm: <reason>" (the
checks run with running_arming_checks set; AP_Arming::check_failed), and the
ACK is FAILED; the same checks said unprompted every 30 s while disarmed
(AP_Arming::update, PREARM_DISPLAY_PERIOD) or on MAV_CMD_RUN_PREARM_CHECKS
read "PreArm: <reason>". The simulated checks: "GCS failsafe on"
(gcs_failsafe_check), "RC not found" when FS_THR_ENABLE is set (the sim has
no RC; rc_throttle_failsafe_checks, RC check), "Need Position Estimate" for a
mode needing one (mandatory_position_checks, always run), the configurable
``sim.ardupilot.failing_prearm_check``, then in arm_checks "<MODE> mode not
armable" (LAND, RTL, BRAKE; always checked unless forced) and "Leaning"
(tilt above ANGLE_MAX, INS check). ARMING_CHECK (4.6: 1 all, 0 none) or
ARMING_SKIPCHK (4.7: bits skipped, -1 all) select them (AP_Arming::
check_enabled). For 2 s after arming the motors stay at idle (ARMING_DELAY_SEC,
Copter::motors_output). Disarming from the ground station in the air is
refused unless forced with 21196 (AP_Arming_Copter::disarm). As ArduPilot's
SITL does, "Arming motors" / "Disarming motors" are said.

GUIDED and GUIDED_NOGPS (ModeGuided::set_angle, angle_control_run;
ModeGuidedNoGPS::init and run call them): SET_ATTITUDE_TARGET is used in
these modes only (GCS_MAVLINK_Copter::handle_message_set_attitude_target).
Attitude ignored (type_mask bit 7): the body rates are flown; with attitude,
the quaternion and the rates as feedforward. A message ignoring thrust,
ignoring some but not all rates, or with a non-unit quaternion resets the
guided controller instead (mode_guided.init); the simulator treats a
non-finite field the same way. Thrust is a climb rate unless GUID_OPTIONS
bit 3 (8, set_attitude_target_provides_thrust): thrust held to 0..1, 0.5 is
0, above climbs at up to WPNAV_SPEED_UP, below descends at up to
WPNAV_SPEED_DN; with the bit it is throttle, held to -1..1, and angle boost
still divides it by the cosine of the tilt (set_throttle_out with boost,
AC_AttitudeControl_Multi::get_throttle_boosted, ATC_ANGLE_BOOST). With no
setpoint for GUID_TIMEOUT (at least 0.1 s, get_timeout_ms) the attitude
target levels, rates and climb go to zero and thrust becomes a climb rate:
the vehicle levels and holds altitude, stays in the mode and says nothing.
On the ground it waits for a positive thrust or climb, then spools up for
MOT_SPOOL_TIME before it leaves the ground. GUIDED without an angle target
holds its position (velaccel control at zero velocity).

Body rates (AC_AttitudeControl::input_rate_bf_roll_pitch_yaw_rads,
attitude_controller_run_quat): with ATC_RATE_FF_ENAB the rate target ramps
at ATC_ACCEL_*_MAX (0 = a step) and is fed forward; the attitude target
integrates it and the angle loop (ATC_ANG_*_P) corrects the error, that
correction alone held to ATC_RATE_*_MAX (ang_vel_limit). So ATC_RATE_*_MAX do
not clip a GUIDED body-rate target; with an attitude they do clip the rates
given with it (input_quaternion). Simplified: a linear angle loop, the given
quaternion taken as the target at once.

Altitude (AC_PosControl's U controller, simplified): the climb rate ramps at
WPNAV_ACCEL_Z and moves a height target (velocity and acceleration fed
forward); position P 1.0, velocity P 5.0 and an acceleration PI (0.5, 1.0;
AC_PosControl defaults) give the throttle about MOT_THST_HOVER, which is learned in level, slow flight (MOT_HOVER_LEARN,
AP_MotorsMulticopter::update_throttle_hover, 10 s).

Land detector and disarming (land_detector.cpp, Copter::auto_disarm_check):
landed after 1 s with the throttle at its lower limit, still and slow;
disarmed DISARM_DELAY after landing with the motors at ground idle; LAND
disarms at once when landed (ModeLand). LAND descends at LAND_SPEED (after a
4 s pause when a failsafe chose it); with a position it first stops at
WPNAV_ACCEL and holds where it stopped (ModeLand::init, init_NE_controller;
:class:`StoppingTarget`), without one it levels and drifts on
(ModeLand::nogps_run: no pilot input). BRAKE stops at BRAKE_MODE_DECEL_RATE
(7.5 m/s^2) and holds there (ModeBrake; a failsafe's Brake stays in BRAKE).
RTL flies above home at its height, then lands (RTL_ALT and the cone are not
simulated); LOITER holds position, ALT_HOLD holds height (no RC: no pilot
input), STABILIZE has zero pilot throttle.

GCS failsafe (Copter::failsafe_gcs_check, failsafe_gcs_on_event, events.cpp),
checked at 3 Hz (three_hz_loop), so it acts up to 1/3 s after the timeout:
with FS_GCS_ENABLE set and a heartbeat from SYSID_MYGCS seen once, none for
FS_GCS_TIMEOUT starts it (the timeout is only held to 0 or more in the code,
the 2-120 s of its documentation are not enforced): disarmed, "GCS Failsafe" only; landed, disarm;
landing with FS_OPTIONS bit 3, continue; in a pilot-controlled mode with
FS_OPTIONS bit 4, continue; else the action (RTL, SmartRTL and DO_LAND_START
unavailable here, so RTL or LAND; Brake or Land). "GCS Failsafe Cleared"
when heartbeats return; the mode stays.

Scripting (SCR_ENABLE 1 at boot; :mod:`sim_bridge.ardupilot_scripting`): the shipped Lua script runs in
the tick when due; its angle targets are ModeGuided::set_angle's (:meth:`ArduCopter.script_angle_target`:
a climb rate, GUID_TIMEOUT restarted, our next setpoint replaces it) and its mode changes Copter::set_mode's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum
from typing import TYPE_CHECKING

import numpy as np

from sim_bridge.ardupilot_params import ArduParamStore
from sim_bridge.autopilot import MavResult, Reply, Setpoint, Severity, Text
from sim_bridge.config import SimArduPilotConfig
from sim_bridge.quad import QuadInput, QuadParams, QuadState, rotation_exp

if TYPE_CHECKING:
    from sim_bridge.ardupilot_scripting import LuaScript


class CopterMode(IntEnum):
    """ArduCopter's mode numbers (ArduCopter/mode.h, Mode::Number): HEARTBEAT custom_mode."""

    STABILIZE = 0
    ACRO = 1
    ALT_HOLD = 2
    AUTO = 3
    GUIDED = 4
    LOITER = 5
    RTL = 6
    CIRCLE = 7
    LAND = 9
    DRIFT = 11
    SPORT = 13
    FLIP = 14
    AUTOTUNE = 15
    POSHOLD = 16
    BRAKE = 17
    THROW = 18
    AVOID_ADSB = 19
    GUIDED_NOGPS = 20
    SMART_RTL = 21
    FLOWHOLD = 22
    FOLLOW = 23
    ZIGZAG = 24
    SYSTEMID = 25
    AUTOROTATE = 26
    AUTO_RTL = 27
    TURTLE = 28


M = CopterMode
FLOWN_MODES = frozenset({M.STABILIZE, M.ALT_HOLD, M.GUIDED, M.LOITER, M.RTL, M.LAND, M.BRAKE, M.GUIDED_NOGPS})
"""The modes the simulator flies; the other mode numbers are known but refused."""
POSITION_MODES = frozenset({M.GUIDED, M.LOITER, M.RTL, M.BRAKE})
"""Flown modes that need a position estimate (Mode::requires_GPS / requires_position)."""
NOT_ARMABLE = frozenset({M.LAND, M.RTL, M.BRAKE})
"""Flown modes whose allows_arming() is false."""
GUIDED_MODES = frozenset({M.GUIDED, M.GUIDED_NOGPS})
"""Where SET_ATTITUDE_TARGET is used (Mode::in_guided_mode)."""
AUTOPILOT_MODES = frozenset({M.GUIDED, M.GUIDED_NOGPS, M.RTL, M.LAND})
"""Flown modes that are not pilot-controlled (Mode::is_autopilot), for FS_OPTIONS bit 4."""

MAV_MODE_FLAG_CUSTOM_MODE_ENABLED = 1
MAV_MODE_FLAG_DECODE_POSITION_SAFETY = 128
FORCE_ARM_MAGIC = 2989
"""param2 that arms without the arming checks (GCS.h magic_force_arm_value)."""
FORCE_ARM_DISARM_MAGIC = 21196
"""param2 that arms without checks or disarms in the air (magic_force_arm_disarm_value)."""

# SET_ATTITUDE_TARGET type_mask bits (ATTITUDE_TARGET_TYPEMASK)
ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE = 1, 2, 4
THRUST_IGNORE, ATTITUDE_IGNORE = 64, 128
GUID_OPTION_THRUST_AS_THRUST = 8
"""GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is thrust, not a climb rate."""
FS_OPTION_CONTINUE_IF_LANDING = 8
FS_OPTION_GCS_CONTINUE_IF_PILOT_CONTROL = 16

ARMING_CHECK_ALL = 1
CHECK_INS, CHECK_PARAMETERS, CHECK_RC = 16, 32, 64
"""AP_Arming::Check bits used by the simulated checks."""
ARMING_DELAY_S = 2.0
"""Motors held at idle this long after arming (ARMING_DELAY_SEC)."""
PREARM_DISPLAY_PERIOD_S = 30.0
"""Failing pre-arm checks are said this often while disarmed (PREARM_DISPLAY_PERIOD)."""
GUIDED_TIMEOUT_MIN_S = 0.1
LAND_WITH_PAUSE_S = 4.0
"""A failsafe's LAND waits this long before it descends (LAND_WITH_DELAY_MS)."""
BRAKE_MODE_DECEL_MPS2 = 7.5
"""BRAKE's horizontal deceleration (BRAKE_MODE_DECEL_RATE, 750 cm/s^2; ModeBrake::init)."""
GCS_FAILSAFE_CHECK_PERIOD_S = 1.0 / 3.0
"""Copter::failsafe_gcs_check runs in three_hz_loop (3 Hz in Copter's scheduler table)."""
LAND_DETECTOR_TRIGGER_S = 1.0
LAND_DETECTOR_ACCEL_MAX_MPS2 = 1.0
LAND_DETECTOR_VEL_Z_MAX_MPS = 1.0
THROTTLE_LOWER_LIMIT = 0.01
"""Below this motor throttle the motors are at their lower limit (the land detector's condition)."""
HOVER_LEARN_TC_S = 10.0
HOVER_MIN, HOVER_MAX = 0.125, 0.6875
"""AP_MOTORS_THST_HOVER_TC, _MIN and _MAX."""
HOVER_LEARN_MAX_VZ_MPS = 0.6
HOVER_LEARN_MAX_TILT_RAD = math.radians(5.0)
"""MOT_THST_HOVER is learned only this slow and this level (Copter::update_throttle_hover)."""
KP_POS_Z, KP_VEL_Z, KP_ACC_Z, KI_ACC_Z, IMAX_ACC_Z = 1.0, 5.0, 0.05, 0.1, 0.8
"""PSC_POSZ_P, PSC_VELZ_P and PSC_ACCZ_P/I/IMAX (0.5, 1.0, 800 in throttle/1000 per cm/s^2) [SI, throttle]."""
POS_Z_ERROR_MAX_M = 1.0
"""The height target stays this close to the vehicle (the simulator's stand-in for AC_PosControl's limits)."""
KP_XY_PER_S2, KD_XY_PER_S = 1.0, 2.0
"""Horizontal position hold of LOITER, BRAKE, RTL, LAND and GUIDED's hold (simplified) [1/s^2], [1/s]."""
PSC_POSXY_P, PSC_VELXY_P = 1.0, 2.0
"""AC_PosControl's horizontal position and velocity gains (defaults) [1/s]: the stopping target's cascade."""
PSC_JERK_XY_MPS3 = 5.0
"""AC_PosControl's horizontal jerk limit (PSC_JERK_XY default) [m/s^3]."""
RTL_ARRIVED_M, RTL_ARRIVED_SPEED_MPS = 0.15, 0.3


def _finite(*xs: float) -> bool:
    return all(isinstance(x, (int, float)) and math.isfinite(x) for x in xs)


def rotation_log(R: np.ndarray) -> np.ndarray:
    """The rotation vector (axis times angle) of R, so that rotation_exp(rotation_log(R)) == R."""
    c = min(max((float(np.trace(R)) - 1.0) * 0.5, -1.0), 1.0)
    angle = math.acos(c)
    v = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-7:
        return 0.5 * v
    s = math.sin(angle)
    if s > 1e-6:
        return v * (angle / (2.0 * s))
    # near pi: the axis from the symmetric part
    axis = np.sqrt(np.maximum((np.diag(R) + 1.0) * 0.5, 0.0))
    i = int(np.argmax(axis))
    for j in range(3):
        if j != i:
            axis[j] = math.copysign(axis[j], R[i, j] + R[j, i])
    return axis / float(np.linalg.norm(axis)) * angle


def yaw_rotation(yaw_rad: float) -> np.ndarray:
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def yaw_of(R: np.ndarray) -> float:
    """Heading of the body x axis in the arena frame."""
    return math.atan2(R[1, 0], R[0, 0])


def attitude_from_thrust(f: np.ndarray, yaw_rad: float) -> np.ndarray:
    """The attitude whose body z axis is along f and whose heading is yaw (attitude_from_thrust_vector)."""
    b3 = f / float(np.linalg.norm(f))
    heading = np.array([math.cos(yaw_rad), math.sin(yaw_rad), 0.0])
    b2 = np.cross(b3, heading)
    n = float(np.linalg.norm(b2))
    b2 = b2 / n if n > 1e-9 else np.array([0.0, 1.0, 0.0])
    return np.column_stack((np.cross(b2, b3), b2, b3))


def ang_vel_limit(w: np.ndarray, roll_max: float, pitch_max: float, yaw_max: float) -> np.ndarray:
    """AC_AttitudeControl::ang_vel_limit: roll and pitch on an ellipse (or each alone), yaw apart; 0 = no limit."""
    w = np.array(w, dtype=float)
    if roll_max <= 0.0 or pitch_max <= 0.0:
        if roll_max > 0.0:
            w[0] = min(max(w[0], -roll_max), roll_max)
        if pitch_max > 0.0:
            w[1] = min(max(w[1], -pitch_max), pitch_max)
    else:
        n = math.hypot(w[0] / roll_max, w[1] / pitch_max)
        if n > 1.0:
            w[0] /= n
            w[1] /= n
    if yaw_max > 0.0:
        w[2] = min(max(w[2], -yaw_max), yaw_max)
    return w


def vertical_acceleration(quad: QuadParams, s: QuadState) -> float:
    """The vehicle's true vertical acceleration (what ArduPilot's EKF measures) [m/s^2]."""
    if s.on_floor:
        return 0.0
    return float(s.thrust_mps2 * s.R_arena_flu[2, 2] - quad.g_mps2 - quad.linear_drag_per_s * s.velocity_mps[2])


@dataclass
class AttitudeController:
    """AC_AttitudeControl, simplified: attitude target, shaped rate target, linear angle loop (body FLU)."""

    R_target: np.ndarray = field(default_factory=lambda: np.eye(3))
    rate_target_radps: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def relax(self, s: QuadState) -> None:
        """Targets onto the vehicle (relax_attitude_controllers: on the ground, disarmed)."""
        self.R_target = np.array(s.R_arena_flu, dtype=float)
        self.rate_target_radps = np.array(s.rates_flu_radps, dtype=float)

    def rates_input(self, p: ArduParamStore, s: QuadState, dt: float, w_desired: np.ndarray) -> np.ndarray:
        """input_rate_bf_roll_pitch_yaw_rads: the body rates wanted; the rate command for the motors."""
        self.R_target = self.R_target @ rotation_exp(self.rate_target_radps * dt)  # update_attitude_target
        if p.field("atc_rate_ff_enab"):
            accel = np.radians(0.01 * np.array([p.field("atc_accel_r_max_cdegps2"), p.field("atc_accel_p_max_cdegps2"),
                                                p.field("atc_accel_y_max_cdegps2")]))
            w = np.array(w_desired, dtype=float)
            for i in range(3):  # input_shaping_ang_vel: acceleration-limited (0 = a step)
                if accel[i] > 0.0:
                    step = accel[i] * dt
                    w[i] = min(max(w[i], self.rate_target_radps[i] - step), self.rate_target_radps[i] + step)
            self.rate_target_radps = w
        else:
            self.R_target = self.R_target @ rotation_exp(np.asarray(w_desired, dtype=float) * dt)
            self.rate_target_radps = np.zeros(3)
        return self._run(p, s)

    def attitude_input(self, p: ArduParamStore, s: QuadState, dt: float, R_desired: np.ndarray,
                       w_desired: np.ndarray) -> np.ndarray:
        """input_quaternion, simplified: the given attitude is the target at once, its rates (limited) fed forward."""
        self.R_target = np.array(R_desired, dtype=float)
        w = ang_vel_limit(np.asarray(w_desired, dtype=float), *self._rate_max(p))
        self.rate_target_radps = w if p.field("atc_rate_ff_enab") else np.zeros(3)
        return self._run(p, s)

    @staticmethod
    def _rate_max(p: ArduParamStore) -> tuple[float, float, float]:
        return (math.radians(p.field("atc_rate_r_max_degps")), math.radians(p.field("atc_rate_p_max_degps")),
                math.radians(p.field("atc_rate_y_max_degps")))

    def _run(self, p: ArduParamStore, s: QuadState) -> np.ndarray:
        """attitude_controller_run_quat: angle-loop correction (held to ATC_RATE_*_MAX) plus the rate feedforward."""
        R_body_target = s.R_arena_flu.T @ self.R_target
        gains = np.array([p.field("atc_ang_rll_p"), p.field("atc_ang_pit_p"), p.field("atc_ang_yaw_p")])
        correction = ang_vel_limit(gains * rotation_log(R_body_target), *self._rate_max(p))
        return correction + R_body_target @ self.rate_target_radps

    def thrust_cos(self) -> float:
        """Cosine of the target thrust vector's tilt (the boost uses the target, _thrust_angle)."""
        return float(self.R_target[2, 2])


@dataclass
class AltitudeController:
    """AC_PosControl's U controller, simplified: a climb rate in, a throttle (before angle boost) out."""

    z_target_m: float = 0.0
    vz_desired_mps: float = 0.0
    integrator: float = 0.0

    def init(self, s: QuadState, throttle_in: float, hover: float) -> None:
        """init_U_controller: targets at the vehicle, integrator so that the throttle carries on."""
        self.z_target_m = float(s.position_m[2])
        self.vz_desired_mps = float(s.velocity_mps[2])
        self.integrator = min(max(throttle_in - hover, -IMAX_ACC_Z), IMAX_ACC_Z)

    def step(self, climb_mps: float, s: QuadState, dt: float, hover: float, accel_max_mps2: float,
             accel_meas_mps2: float) -> float:
        d = accel_max_mps2 * dt
        vz_before = self.vz_desired_mps
        self.vz_desired_mps = min(max(climb_mps, vz_before - d), vz_before + d)
        accel_ff = (self.vz_desired_mps - vz_before) / dt if dt > 0.0 else 0.0
        z, vz = float(s.position_m[2]), float(s.velocity_mps[2])
        self.z_target_m = min(max(self.z_target_m + self.vz_desired_mps * dt, z - POS_Z_ERROR_MAX_M),
                              z + POS_Z_ERROR_MAX_M)
        v_target = self.vz_desired_mps + KP_POS_Z * (self.z_target_m - z)  # velocity fed forward ...
        error = accel_ff + KP_VEL_Z * (v_target - vz) - accel_meas_mps2  # ... and the acceleration
        out = hover + KP_ACC_Z * error + self.integrator
        if not ((out >= 1.0 and error > 0.0) or (out <= 0.0 and error < 0.0)):  # no wind-up against a limit
            self.integrator = min(max(self.integrator + KI_ACC_Z * error * dt, -IMAX_ACC_Z), IMAX_ACC_Z)
        return min(max(out, 0.0), 1.0)


@dataclass
class StoppingTarget:
    """AC_PosControl's horizontal controller brought to zero velocity at a deceleration limit, simplified.

    ModeLand::init with a position (init_NE_controller at the vehicle's position and velocity, the
    acceleration target zero; speed and acceleration WPNAV_SPEED / WPNAV_ACCEL) and ModeBrake::init (at
    BRAKE_MODE_DECEL_RATE) then ask the controller for zero velocity every tick
    (land_run_horizontal_control, ModeBrake::run). The target's acceleration turns from zero
    towards ``decel_mps2`` against its velocity at PSC_JERK_XY, its velocity runs down to zero, and the
    vehicle is held where the target stops, not brought back to where the mode began. Simplified: the
    jerk-limited shaping (shape_vel_accel_xy) as a vector slew, stopping at once when the target's
    velocity would reverse; the deceleration held to what the lean limit (ANGLE_MAX) allows."""

    position_m: np.ndarray
    velocity_mps: np.ndarray
    accel_mps2: np.ndarray
    decel_mps2: float

    @classmethod
    def at(cls, s: QuadState, decel_mps2: float) -> "StoppingTarget":
        """At the vehicle's position and velocity, acceleration zero (init_NE_controller: "raw acceleration
        is prone to noise")."""
        return cls(np.array(s.position_m[:2], dtype=float), np.array(s.velocity_mps[:2], dtype=float),
                   np.zeros(2), float(decel_mps2))

    def step(self, dt: float) -> np.ndarray:
        """Advance the target by dt [s]; its acceleration (fed forward) [m/s^2]."""
        speed = float(np.linalg.norm(self.velocity_mps))
        if speed <= 0.0 or dt <= 0.0:
            self.accel_mps2 = np.zeros(2)
            return self.accel_mps2
        want = -self.decel_mps2 * self.velocity_mps / speed
        change = want - self.accel_mps2
        n = float(np.linalg.norm(change))
        step = PSC_JERK_XY_MPS3 * dt
        self.accel_mps2 = want if n <= step else self.accel_mps2 + change * (step / n)
        v_next = self.velocity_mps + self.accel_mps2 * dt
        if float(np.dot(v_next, self.velocity_mps)) <= 0.0:  # stopped within this step
            v_next = np.zeros(2)
            self.accel_mps2 = -self.velocity_mps / dt
        self.position_m = self.position_m + 0.5 * (self.velocity_mps + v_next) * dt
        self.velocity_mps = v_next
        return self.accel_mps2


@dataclass
class GuidedAngleTarget:
    """guided_angle_state: the attitude (None: rates only), body rates FLU [rad/s], thrust or climb, when set."""

    R_target: np.ndarray | None
    rates_flu_radps: np.ndarray
    use_thrust: bool
    thrust: float
    climb_rate_mps: float
    update_s: float


@dataclass
class Output:
    """One tick's motor demand: body rates FLU, motor throttle, throttle before the boost, spool wanted."""

    rates_flu_radps: np.ndarray
    throttle: float
    throttle_in: float
    spool_up: bool


def _idle() -> Output:
    return Output(np.zeros(3), 0.0, 0.0, False)


@dataclass
class ArduCopter:
    """State machine of the simulated ArduPilot Copter (see the module docstring for its rules)."""

    quad: QuadParams
    parameters: ArduParamStore
    position_estimate: bool = True
    failing_prearm_check: str = ""
    armed: bool = False
    mode: CopterMode = CopterMode.STABILIZE
    land_complete: bool = True
    auto_armed: bool = False
    gcs_failsafe: bool = False
    setpoint: Setpoint | None = None
    """The latest SET_ATTITUDE_TARGET used: body rates FLU, the thrust field as sent, when."""
    guided: GuidedAngleTarget | None = None
    """GUIDED's angle-control target; None in GUIDED: position hold (velaccel control)."""
    throttle_in: float = 0.0
    """The latest throttle before angle boost (ATTITUDE_TARGET's thrust, get_throttle_in)."""
    terminated: bool = False
    _attitude: AttitudeController = field(default_factory=AttitudeController)
    _altitude: AltitudeController = field(default_factory=AltitudeController)
    _last_s: float | None = None
    _armed_s: float = 0.0
    _home_m: np.ndarray | None = None
    _hold_m: np.ndarray | None = None
    _stop: StoppingTarget | None = None
    """LAND's (with a position) and BRAKE's horizontal target."""
    _hold_yaw_rad: float = 0.0
    _returned: bool = False
    _land_pause_until_s: float = -math.inf
    _spool_since_s: float | None = None
    _spooled: bool = False
    _land_count_s: float = 0.0
    _disarm_timer_s: float | None = None
    _gcs_seen_s: float | None = None
    _gcs_check_due_s: float = -math.inf
    _prearm_said_s: float = 0.0
    _altitude_reinit: bool = False
    scripting: "LuaScript | None" = None
    """The Lua script running on the vehicle (SCR_ENABLE 1; :mod:`sim_bridge.ardupilot_scripting`), or None."""

    @classmethod
    def from_config(cls, quad: QuadParams, cfg: SimArduPilotConfig, system_id: int) -> "ArduCopter":
        p = ArduParamStore.from_config(cfg, system_id)
        boot = int(p.field("initial_mode"))
        mode = CopterMode(boot) if boot in CopterMode._value2member_map_ and CopterMode(boot) in FLOWN_MODES \
            else CopterMode.STABILIZE
        return cls(quad, p, position_estimate=cfg.position_estimate, failing_prearm_check=cfg.failing_prearm_check,
                   mode=mode)

    # ---------------------------------------------------------------- state

    @property
    def custom_mode(self) -> int:
        return int(self.mode)

    @property
    def in_failsafe(self) -> bool:
        return self.gcs_failsafe

    @property
    def flying_setpoints(self) -> bool:
        """In a mode that flies the ground station's SET_ATTITUDE_TARGET."""
        return self.mode in GUIDED_MODES

    @property
    def navigating(self) -> bool:
        """The horizontal position controller runs (HEARTBEAT's GUIDED_ENABLED flag, pos_control->is_active_NE)."""
        if self.mode is M.GUIDED:
            return self.guided is None
        if self.mode is M.LAND:
            return self.position_estimate
        return self.mode in (M.LOITER, M.RTL, M.BRAKE)

    @property
    def _landing(self) -> bool:
        """Mode::is_landing: LAND, or RTL once above home."""
        return self.mode is M.LAND or (self.mode is M.RTL and self._returned)

    def controller_target(self) -> tuple[np.ndarray, np.ndarray]:
        """The attitude controller's target attitude (arena from FLU) and body rates FLU [rad/s]."""
        return np.array(self._attitude.R_target), np.array(self._attitude.rate_target_radps)

    def _p(self, name: str) -> float:
        return self.parameters.field(name)

    # ---------------------------------------------------------------- arming

    def _check_enabled(self, bit: int) -> bool:
        """AP_Arming::check_enabled for the name set in use."""
        if self.parameters.name_set == "v4.6":
            checks = int(self._p("arming_check"))
            return bool(checks & ARMING_CHECK_ALL) or bool(checks & bit)
        return not int(self._p("arming_skipchk")) & bit

    def _skip_all_checks(self) -> bool:
        if self.parameters.name_set == "v4.6":
            return int(self._p("arming_check")) == 0
        return int(self._p("arming_skipchk")) == -1

    def _mandatory_failures(self) -> list[str]:
        if self.mode in POSITION_MODES and not self.position_estimate:
            return ["Need Position Estimate"]
        return []

    def _prearm_failures(self) -> list[str]:
        """AP_Arming_Copter::run_pre_arm_checks: every failing check (they all run)."""
        if self._skip_all_checks():
            return self._mandatory_failures()
        out = []
        if self.failing_prearm_check:
            out.append(self.failing_prearm_check)
        if self.gcs_failsafe:
            out.append("GCS failsafe on")
        if self._check_enabled(CHECK_RC) and int(self._p("fs_thr_enable")) != 0:
            out.append("RC not found")
        return out + self._mandatory_failures()

    def _arm_check_failure(self, vehicle: QuadState) -> str | None:
        """AP_Arming_Copter::arm_checks: the first failure."""
        if self.mode in NOT_ARMABLE or self.mode not in FLOWN_MODES:
            return f"{self.mode.name} mode not armable"
        if self._skip_all_checks():
            return None
        tilt = math.acos(min(max(float(vehicle.R_arena_flu[2, 2]), -1.0), 1.0))
        if self._check_enabled(CHECK_INS) and tilt > math.radians(self._p("angle_max_deg")):
            return "Leaning"
        return None

    def arm_disarm(self, now_s: float, param1: float, param2: float, vehicle: QuadState) -> Reply:
        """MAV_CMD_COMPONENT_ARM_DISARM: param1 1 arm, 0 disarm (else UNSUPPORTED); param2 the force magics."""
        forced_arm = _finite(param2) and param2 in (FORCE_ARM_MAGIC, FORCE_ARM_DISARM_MAGIC)
        if _finite(param1) and param1 == 1.0:
            if self.armed:
                return Reply(MavResult.ACCEPTED, accepted=True)
            return self._arm(now_s, vehicle, checks=not forced_arm)
        if _finite(param1) and param1 == 0.0:
            if not self.armed:
                return Reply(MavResult.ACCEPTED, accepted=True)
            if not (_finite(param2) and param2 == FORCE_ARM_DISARM_MAGIC) and not self.land_complete:
                return Reply(MavResult.FAILED)
            return Reply(MavResult.ACCEPTED, self._disarm(), True)
        return Reply(MavResult.UNSUPPORTED)

    def _arm(self, now_s: float, vehicle: QuadState, checks: bool) -> Reply:
        if checks:
            failures = self._prearm_failures()
            if not failures:
                failure = self._arm_check_failure(vehicle)
                failures = [failure] if failure else []
        else:
            failures = self._mandatory_failures()
        if failures:
            return Reply(MavResult.FAILED, tuple(Text(Severity.CRITICAL, f"Arm: {f}"[:50]) for f in failures))
        self.armed = True
        self._armed_s = now_s
        self._home_m = np.array(vehicle.position_m, dtype=float)
        self._spooled, self._spool_since_s = False, None
        self._disarm_timer_s = None
        texts = [Text(Severity.INFO, "Arming motors")]
        if checks and self._skip_all_checks():
            texts.append(Text(Severity.WARNING, "Warning: Arming Checks Disabled"))
        return Reply(MavResult.ACCEPTED, tuple(texts), True)

    def _disarm(self) -> tuple[Text, ...]:
        self.armed = False
        self.auto_armed = False
        self.land_complete = True
        self._spooled, self._spool_since_s = False, None
        return (Text(Severity.INFO, "Disarming motors"),)

    def run_prearm_checks(self, now_s: float) -> Reply:
        """MAV_CMD_RUN_PREARM_CHECKS: the pre-arm checks said now ("PreArm: ..."); refused armed."""
        if self.armed:
            return Reply(MavResult.TEMPORARILY_REJECTED)
        return Reply(MavResult.ACCEPTED, self._prearm_texts(), True)

    def _prearm_texts(self) -> tuple[Text, ...]:
        return tuple(Text(Severity.CRITICAL, f"PreArm: {f}"[:50]) for f in self._prearm_failures())

    # ---------------------------------------------------------------- modes

    def set_mode(self, now_s: float, base_mode: float, custom_mode: float, vehicle: QuadState) -> Reply:
        """MAV_CMD_DO_SET_MODE (param1 base mode, param2 custom mode) and SET_MODE (GCS_MAVLINK::_set_mode_common)."""
        if not _finite(base_mode, custom_mode):
            return Reply(MavResult.DENIED)
        if int(base_mode) & MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            return self._change_mode(now_s, int(custom_mode), vehicle)
        if int(base_mode) == MAV_MODE_FLAG_DECODE_POSITION_SAFETY:
            return Reply(MavResult.UNSUPPORTED)  # the safety switch: none simulated
        return Reply(MavResult.DENIED)

    def land(self, now_s: float, vehicle: QuadState) -> Reply:
        """MAV_CMD_NAV_LAND: LAND mode."""
        return self._change_mode(now_s, int(M.LAND), vehicle)

    def return_to_launch(self, now_s: float, vehicle: QuadState) -> Reply:
        """MAV_CMD_NAV_RETURN_TO_LAUNCH: RTL mode."""
        return self._change_mode(now_s, int(M.RTL), vehicle)

    def _change_mode(self, now_s: float, number: int, vehicle: QuadState) -> Reply:
        ok, texts = self._set_mode(now_s, number, vehicle)
        return Reply(MavResult.ACCEPTED if ok else MavResult.FAILED, texts, ok)

    def _set_mode(self, now_s: float, number: int, vehicle: QuadState) -> tuple[bool, tuple[Text, ...]]:
        """Copter::set_mode: (changed or already there, what is said)."""
        if number not in CopterMode._value2member_map_:
            return False, (Text(Severity.WARNING, f"No such mode {number & 0xFF}"),)
        mode = CopterMode(number)
        if mode is self.mode:
            return True, ()
        if mode not in FLOWN_MODES:
            return False, (Text(Severity.WARNING, f"Mode change to {mode.name} failed: not simulated"[:50]),)
        if self.armed and mode in POSITION_MODES and not self.position_estimate:
            return False, (Text(Severity.WARNING, f"Mode change to {mode.name} failed: requires position"[:50]),)
        self._enter(now_s, mode, vehicle)
        return True, ()

    def _enter(self, now_s: float, mode: CopterMode, s: QuadState) -> None:
        """The new mode's init()."""
        self.mode = mode
        self._hold_m = np.array(s.position_m, dtype=float)
        self._stop = None
        lean_mps2 = self.quad.g_mps2 * math.tan(math.radians(self._p("angle_max_deg")))
        if mode is M.LAND and self.position_estimate:
            self._stop = StoppingTarget.at(s, min(self._p("wpnav_accel_cmps2") * 0.01, lean_mps2))
        elif mode is M.BRAKE:
            self._stop = StoppingTarget.at(s, min(BRAKE_MODE_DECEL_MPS2, lean_mps2))
        self._hold_yaw_rad = yaw_of(self._attitude.R_target)
        self._returned = False
        self._land_pause_until_s = -math.inf
        if mode is M.GUIDED:
            self.guided = None  # ModeGuided::init: velaccel control, zero velocity
        elif mode is M.GUIDED_NOGPS:
            self._angle_control_start(now_s)
        self._altitude.init(s, self.throttle_in, self._p("mot_thst_hover"))

    def _angle_control_start(self, now_s: float) -> None:
        """ModeGuided::angle_control_start: level at the target heading, no rates, climb 0 (use_thrust kept)."""
        prev = self.guided
        self.guided = GuidedAngleTarget(yaw_rotation(yaw_of(self._attitude.R_target)), np.zeros(3),
                                        prev.use_thrust if prev else False, prev.thrust if prev else 0.0, 0.0, now_s)

    # ---------------------------------------------------------------- setpoints

    def set_attitude_target(self, now_s: float, type_mask: int, R_target: np.ndarray | None, rates_flu_radps,
                            thrust: float) -> Reply:
        """SET_ATTITUDE_TARGET, the attitude already arena-from-FLU (None when the quaternion is not unit),
        body rates FLU [rad/s] (handle_message_set_attitude_target, then ModeGuided::set_angle)."""
        if self.mode not in GUIDED_MODES:
            return Reply(None)
        rates = np.array([float(x) for x in rates_flu_radps])
        ignored = [bool(type_mask & b) for b in (ROLL_RATE_IGNORE, PITCH_RATE_IGNORE, YAW_RATE_IGNORE)]
        attitude_ignored = bool(type_mask & ATTITUDE_IGNORE)
        ill_defined = (bool(type_mask & THRUST_IGNORE) or (not attitude_ignored and R_target is None)
                       or (any(ignored) and not all(ignored)) or not _finite(thrust)
                       or (not all(ignored) and not _finite(*rates)))
        if ill_defined:
            self.guided = None if self.mode is M.GUIDED else self.guided  # mode_guided.init(true)
            self._altitude_reinit = True
            return Reply(None)
        if all(ignored):
            rates = np.zeros(3)
        use_thrust = bool(int(self._p("guid_options")) & GUID_OPTION_THRUST_AS_THRUST)
        if use_thrust:
            thrust_cmd, climb = min(max(float(thrust), -1.0), 1.0), 0.0
        else:
            t = min(max(float(thrust), 0.0), 1.0)
            thrust_cmd = 0.0
            if t > 0.5:
                climb = (t - 0.5) * 2.0 * self._p("wpnav_speed_up_cmps") * 0.01
            elif t < 0.5:
                climb = (0.5 - t) * 2.0 * -self._p("wpnav_speed_dn_cmps") * 0.01
            else:
                climb = 0.0
        if self.guided is None:
            self._angle_control_start(now_s)
        elif not use_thrust and self.guided.use_thrust:
            self._altitude_reinit = True  # set_angle: from thrust to climb rate, init_U_controller
        self.guided = GuidedAngleTarget(None if attitude_ignored else np.array(R_target), rates, use_thrust,
                                        thrust_cmd, climb, now_s)
        self.setpoint = Setpoint(tuple(map(float, rates)), float(thrust), now_s)  # type: ignore[arg-type]
        return Reply(None, (), True)

    def script_angle_target(self, now_s: float, R_arena_flu: np.ndarray, climb_mps: float) -> bool:
        """A script's attitude and climb rate (Copter::set_target_angle_and_climbrate: False outside the guided
        modes, else ModeGuided::set_angle with the thrust field unused: a climb rate, as without GUID_OPTIONS
        bit 3). Like our setpoints it restarts GUID_TIMEOUT; our next setpoint replaces it."""
        if self.mode not in GUIDED_MODES:
            return False
        if self.guided is None:
            self._angle_control_start(now_s)
        elif self.guided.use_thrust:
            self._altitude_reinit = True  # set_angle: from thrust to climb rate, init_U_controller
        self.guided = GuidedAngleTarget(np.array(R_arena_flu, dtype=float), np.zeros(3), False, 0.0,
                                        float(climb_mps), now_s)
        return True

    def script_set_mode(self, now_s: float, number: int, vehicle: QuadState) -> tuple[bool, tuple[Text, ...]]:
        """A script's vehicle:set_mode (Copter::set_mode, as from the ground station)."""
        return self._set_mode(now_s, number, vehicle)

    def gcs_heartbeat(self, now_s: float, system_id: int) -> None:
        """A HEARTBEAT from ``system_id``: the GCS failsafe's proof of life when it is SYSID_MYGCS
        (GCS_MAVLINK::handle_heartbeat, sysid_mygcs_seen)."""
        if system_id == int(self._p("sysid_mygcs")):
            self._gcs_seen_s = now_s

    # ---------------------------------------------------------------- the tick

    def update(self, now_s: float, vehicle: QuadState) -> tuple[QuadInput, tuple[Text, ...]]:
        """Failsafes, pre-arm display, the flight mode, land detector and auto-disarm; the motor input."""
        dt = 0.0 if self._last_s is None else max(now_s - self._last_s, 0.0)
        self._last_s = now_s
        texts: tuple[Text, ...] = ()
        if self.scripting is not None:
            texts += self.scripting.run_due(now_s, vehicle)
        if now_s >= self._gcs_check_due_s - 1e-9:  # three_hz_loop
            self._gcs_check_due_s = max(self._gcs_check_due_s + GCS_FAILSAFE_CHECK_PERIOD_S, now_s)
            texts = self._gcs_failsafe_check(now_s, vehicle)
        if not self.armed:
            if now_s - self._prearm_said_s > PREARM_DISPLAY_PERIOD_S:
                self._prearm_said_s = now_s
                texts += self._prearm_texts()
            self._attitude.relax(vehicle)
            self.throttle_in = 0.0
            return QuadInput(), texts
        if self._altitude_reinit:
            self._altitude_reinit = False
            self._altitude.init(vehicle, self.throttle_in, self._p("mot_thst_hover"))
        out = self._fly(now_s, vehicle, dt)
        if now_s - self._armed_s < ARMING_DELAY_S:
            out = Output(out.rates_flu_radps, 0.0, out.throttle_in, False)  # no motor interlock yet
        self._spool(now_s, out.spool_up)
        if not self._spooled:
            out = Output(out.rates_flu_radps, 0.0, out.throttle_in, out.spool_up)
        self.throttle_in = out.throttle_in
        texts += self._land_detector(now_s, vehicle, dt, out)
        if not self.armed:
            return QuadInput(), texts
        return QuadInput(tuple(map(float, out.rates_flu_radps)), float(out.throttle)), texts  # type: ignore[arg-type]

    def _spool(self, now_s: float, wanted: bool) -> None:
        """Ground idle to throttle unlimited in MOT_SPOOL_TIME; back at once."""
        if not wanted:
            self._spooled, self._spool_since_s = False, None
            return
        if self._spool_since_s is None:
            self._spool_since_s = now_s
        self._spooled = now_s - self._spool_since_s >= self._p("mot_spool_time_s") - 1e-9

    def _fly(self, now_s: float, s: QuadState, dt: float) -> Output:
        mode = self.mode
        if mode in GUIDED_MODES and (mode is M.GUIDED_NOGPS or self.guided is not None):
            if self.guided is None:
                self._angle_control_start(now_s)
            return self._angle_control(now_s, s, dt)
        if mode is M.STABILIZE:
            self._attitude.relax(s)
            return _idle()  # no pilot throttle
        if not self.auto_armed or self.land_complete:
            self._attitude.relax(s)
            return _idle()  # no pilot to take off with in the own modes
        if mode is M.ALT_HOLD:
            return self._hold(s, dt, None, 0.0)
        if mode is M.LAND:
            paused = now_s < self._land_pause_until_s
            speed = 0.0 if paused else self._p("land_speed_cmps") * 0.01
            return self._hold(s, dt, None, -speed, self._stop)  # without a position: level (nogps_run)
        if mode is M.RTL:
            return self._rtl(s, dt)
        if mode is M.BRAKE:
            return self._hold(s, dt, None, 0.0, self._stop)
        return self._hold(s, dt, self._hold_m, 0.0)  # LOITER, GUIDED without an angle target

    def _angle_control(self, now_s: float, s: QuadState, dt: float) -> Output:
        """ModeGuided::angle_control_run."""
        g = self.guided
        assert g is not None
        climb = 0.0 if g.use_thrust else min(max(g.climb_rate_mps, -self._p("wpnav_speed_dn_cmps") * 0.01),
                                              self._p("wpnav_speed_up_cmps") * 0.01)
        if now_s - g.update_s > max(self._p("guid_timeout_s"), GUIDED_TIMEOUT_MIN_S):
            g.R_target = yaw_rotation(yaw_of(self._attitude.R_target))
            g.rates_flu_radps = np.zeros(3)
            climb = 0.0
            if g.use_thrust:
                self._altitude.init(s, self.throttle_in, self._p("mot_thst_hover"))
                g.use_thrust = False
            g.climb_rate_mps = 0.0
        positive = (g.thrust > 0.0) if g.use_thrust else (climb > 0.0)
        if positive:
            self.auto_armed = True
        if not self.auto_armed or (self.land_complete and not positive):
            self._attitude.relax(s)
            return _idle()
        if self.land_complete:  # positive demand on the ground: spool up, then leave it
            self._attitude.relax(s)
            if self._spooled:
                self.land_complete = False
                self._land_count_s = 0.0
                self._altitude.init(s, 0.0, self._p("mot_thst_hover"))
            return Output(np.zeros(3), 0.0, 0.0, True)
        if g.R_target is None:
            rates = self._attitude.rates_input(self.parameters, s, dt, g.rates_flu_radps)
        else:
            rates = self._attitude.attitude_input(self.parameters, s, dt, g.R_target, g.rates_flu_radps)
        if g.use_thrust:
            throttle_in = g.thrust
        else:
            throttle_in = self._altitude_step(climb, s, dt)
        return Output(rates, self._boosted(throttle_in, s), throttle_in, True)

    def _altitude_step(self, climb_mps: float, s: QuadState, dt: float) -> float:
        return self._altitude.step(climb_mps, s, dt, self._p("mot_thst_hover"), self._p("wpnav_accel_z_cmps2") * 0.01,
                                   vertical_acceleration(self.quad, s))

    def _boosted(self, throttle_in: float, s: QuadState) -> float:
        """AC_AttitudeControl_Multi::get_throttle_boosted, then the motors' 0..1."""
        out = throttle_in
        if int(self._p("atc_angle_boost")):
            inverted_factor = min(max(10.0 * float(s.R_arena_flu[2, 2]), 0.0), 1.0)
            out = throttle_in * inverted_factor / min(max(self._attitude.thrust_cos(), 0.1), 1.0)
        return min(max(out, 0.0), 1.0)

    def _hold(self, s: QuadState, dt: float, target_m: np.ndarray | None, climb_mps: float,
              stop: StoppingTarget | None = None) -> Output:
        """Level, or lean towards target_m's horizontal position or after a stopping target; at the held
        heading; climb at climb_mps."""
        g = self.quad.g_mps2
        a_xy = np.zeros(2)
        if stop is not None:
            a_ff = stop.step(dt)
            v_target = stop.velocity_mps + PSC_POSXY_P * (stop.position_m - s.position_m[:2])
            a_xy = a_ff + PSC_VELXY_P * (v_target - s.velocity_mps[:2])  # AC_PosControl::update_NE_controller
        elif target_m is not None:
            a_xy = KP_XY_PER_S2 * (target_m[:2] - s.position_m[:2]) - KD_XY_PER_S * s.velocity_mps[:2]
        if stop is not None or target_m is not None:
            a_max = g * math.tan(math.radians(self._p("angle_max_deg")))
            n = float(np.linalg.norm(a_xy))
            if n > a_max:
                a_xy *= a_max / n
        R_desired = attitude_from_thrust(np.array([a_xy[0], a_xy[1], g]), self._hold_yaw_rad)
        rates = self._attitude.attitude_input(self.parameters, s, dt, R_desired, np.zeros(3))
        throttle_in = self._altitude_step(climb_mps, s, dt)
        return Output(rates, self._boosted(throttle_in, s), throttle_in, True)

    def _rtl(self, s: QuadState, dt: float) -> Output:
        """RTL, simplified: above home at the current height, then down at LAND_SPEED."""
        home = self._home_m if self._home_m is not None else np.array(s.position_m, dtype=float)
        target = np.array([home[0], home[1], s.position_m[2]])
        if not self._returned and float(np.linalg.norm(s.position_m[:2] - home[:2])) < RTL_ARRIVED_M \
                and float(np.linalg.norm(s.velocity_mps)) < RTL_ARRIVED_SPEED_MPS:
            self._returned = True
        climb = -self._p("land_speed_cmps") * 0.01 if self._returned else 0.0
        return self._hold(s, dt, target, climb)

    # ---------------------------------------------------------------- land detector, disarm, hover learning

    def _land_detector(self, now_s: float, s: QuadState, dt: float, out: Output) -> tuple[Text, ...]:
        still = (abs(vertical_acceleration(self.quad, s)) <= LAND_DETECTOR_ACCEL_MAX_MPS2
                 and abs(float(s.velocity_mps[2])) < LAND_DETECTOR_VEL_Z_MAX_MPS)
        if not self.land_complete:
            if out.throttle < THROTTLE_LOWER_LIMIT and still:
                self._land_count_s += dt
                if self._land_count_s >= LAND_DETECTOR_TRIGGER_S - 1e-9:
                    self.land_complete = True
            else:
                self._land_count_s = 0.0
        self._learn_hover(s, dt, out)
        if self.land_complete and self._landing:
            return self._disarm()  # LAND (and RTL's landing) disarm when landed
        delay = min(max(int(self._p("disarm_delay_s")), 0), 127)
        if delay == 0 or self._spooled or self._spool_since_s is not None or not self.land_complete:
            self._disarm_timer_s = None
            return ()
        if self._disarm_timer_s is None:
            self._disarm_timer_s = now_s
        if now_s - self._disarm_timer_s >= delay - 1e-9:
            return self._disarm()
        return ()

    def _learn_hover(self, s: QuadState, dt: float, out: Output) -> None:
        """AP_MotorsMulticopter::update_throttle_hover, in Copter::update_throttle_hover's conditions."""
        if not int(self._p("mot_hover_learn")) or self.land_complete or self.mode is M.STABILIZE or not self._spooled:
            return
        tilt = math.acos(min(max(float(s.R_arena_flu[2, 2]), -1.0), 1.0))
        if abs(float(s.velocity_mps[2])) >= HOVER_LEARN_MAX_VZ_MPS or tilt >= HOVER_LEARN_MAX_TILT_RAD or dt <= 0.0:
            return
        hover = self._p("mot_thst_hover")
        hover += dt / (dt + HOVER_LEARN_TC_S) * (out.throttle - hover)
        self.parameters.set_field("mot_thst_hover", min(max(hover, HOVER_MIN), HOVER_MAX))

    # ---------------------------------------------------------------- GCS failsafe

    def _gcs_failsafe_check(self, now_s: float, s: QuadState) -> tuple[Text, ...]:
        if int(self._p("fs_gcs_enable")) == 0 or self._gcs_seen_s is None:
            return ()
        timeout = max(self._p("fs_gcs_timeout_s"), 0.0)
        lost = now_s - self._gcs_seen_s > timeout
        if not lost and self.gcs_failsafe:
            self.gcs_failsafe = False
            return (Text(Severity.WARNING, "GCS Failsafe Cleared"),)
        if not lost or self.gcs_failsafe:
            return ()
        self.gcs_failsafe = True
        return self._gcs_failsafe_on(now_s, s)

    def _gcs_failsafe_on(self, now_s: float, s: QuadState) -> tuple[Text, ...]:
        """Copter::failsafe_gcs_on_event and do_failsafe_action."""
        action = int(self._p("fs_gcs_enable"))
        options = int(self._p("fs_options"))
        if not self.armed:
            return (Text(Severity.WARNING, "GCS Failsafe"),)
        if self._should_disarm_on_failsafe(now_s):
            return (Text(Severity.WARNING, "GCS Failsafe - Disarming"),) + self._disarm()
        if self._landing and options & FS_OPTION_CONTINUE_IF_LANDING:
            return (Text(Severity.WARNING, "GCS Failsafe - Continuing Landing"),) + self._land_with_pause(now_s, s)
        if options & FS_OPTION_GCS_CONTINUE_IF_PILOT_CONTROL and self.mode not in AUTOPILOT_MODES:
            return (Text(Severity.WARNING, "GCS Failsafe - Continuing Pilot Control"),)
        texts = (Text(Severity.WARNING, "GCS Failsafe"),)
        if action in (1, 2):
            return texts + self._rtl_or_land(now_s, s)
        if action == 3:
            return texts + (Text(Severity.WARNING, "SmartRTL Unavailable, Trying RTL Mode"),) + self._rtl_or_land(now_s, s)
        if action == 4:
            return texts + (Text(Severity.WARNING, "SmartRTL Unavailable, Using Land Mode"),) + self._land_with_pause(now_s, s)
        if action == 6:
            return texts + (Text(Severity.WARNING, "Trying RTL Mode"),) + self._rtl_or_land(now_s, s)
        if action == 7:
            ok, said = self._set_mode(now_s, int(M.BRAKE), s)
            if ok:
                return texts + said
            return texts + said + (Text(Severity.WARNING, "Trying Land Mode"),) + self._land_with_pause(now_s, s)
        if action == 5:
            return texts + self._land_with_pause(now_s, s)
        return texts + self._rtl_or_land(now_s, s)  # an invalid value falls back to RTL

    def _should_disarm_on_failsafe(self, now_s: float) -> bool:
        """Copter::should_disarm_on_failsafe: in the arming delay, landed, or in STABILIZE at zero throttle (no RC)."""
        return now_s - self._armed_s < ARMING_DELAY_S or self.land_complete or self.mode is M.STABILIZE

    def _rtl_or_land(self, now_s: float, s: QuadState) -> tuple[Text, ...]:
        """set_mode_RTL_or_land_with_pause."""
        ok, said = self._set_mode(now_s, int(M.RTL), s)
        return said if ok else said + self._land_with_pause(now_s, s)

    def _land_with_pause(self, now_s: float, s: QuadState) -> tuple[Text, ...]:
        """set_mode_land_with_pause: LAND, descending after LAND_WITH_DELAY_MS."""
        _, said = self._set_mode(now_s, int(M.LAND), s)
        self._land_pause_until_s = now_s + LAND_WITH_PAUSE_S
        return said


__all__ = ["ArduCopter", "CopterMode", "FLOWN_MODES", "GUIDED_MODES", "rotation_log", "attitude_from_thrust",
           "ang_vel_limit"]
