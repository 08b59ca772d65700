"""YAML configuration -> frozen, validated dataclasses.

Every field declares its unit and allowed range once, in its metadata; the
loader walks the dataclasses, rejects unknown keys, wrong types, non-finite
numbers and out-of-range values, and names the field, unit and range in the
error. Files only override what they name: defaults live here, and
``configs/default.yaml`` spells them out for the user.
"""

from __future__ import annotations

import dataclasses
import math
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping

import yaml

REPO_ROOT = Path(__file__).resolve().parents[1]
"""The source tree's root (meaningful in a checkout or an editable install only)."""


def shipped_dir(name: str, source: str | None = None) -> Path:
    """A folder of the source tree that the wheel ships inside the package as ``gcs/<name>``
    (``configs``, ``benchmarks``, and ``ardupilot/scripts`` as ``gcs/ardupilot_scripts``: see
    pyproject.toml): the installed copy when there is one, else the source tree's folder ``source``
    (default ``name``; checkout, editable install)."""
    packaged = Path(__file__).resolve().parent / name
    return packaged if packaged.is_dir() else REPO_ROOT / (source or name)


CONFIGS_DIR = shipped_dir("configs")
DEFAULT_CONFIG_PATH = CONFIGS_DIR / "default.yaml"


class ConfigError(ValueError):
    """A configuration value is missing, malformed or out of range."""


def setting(default: Any, unit: str = "", lo: float | None = None, hi: float | None = None,
            lo_open: bool = False, hi_open: bool = False, choices: tuple | None = None,
            doc: str = "") -> Any:
    """A dataclass field with its unit, range and meaning attached."""
    meta = dict(unit=unit, lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
                choices=choices, doc=doc)
    if isinstance(default, (list, dict)):
        raise TypeError("use tuples for sequence defaults")
    return field(default=default, metadata=meta)


def section(cls: type) -> Any:
    """A nested section of the file (its own frozen dataclass of settings)."""
    return field(default_factory=cls, metadata=dict(section=True))


# --------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class ThrustMapConfig:
    """Map between mass-normalised thrust a [m/s^2] and MAVLink's normalised 0..1.

    linear:    throttle = a / a_full_mps2
    quadratic: throttle = sqrt(a / a_full_mps2)   (thrust ~ rotor speed^2 ~ command^2)
    """

    kind: str = setting("linear", choices=("linear", "quadratic"), doc="shape of the map")
    a_full_mps2: float = setting(20.0, "m/s^2", 1.0, 200.0, doc="mass-normalised thrust at throttle 1.0")


@dataclass(frozen=True)
class VehicleConfig:
    """Vehicle limits used by the planner (paper Section II, eq. 1)."""

    a_min_mps2: float = setting(3.0, "m/s^2", 0.0, 100.0, lo_open=True, doc="minimum collective thrust")
    a_max_mps2: float = setting(18.0, "m/s^2", 0.0, 200.0, lo_open=True, doc="maximum collective thrust")
    jerk_max_mps3: tuple[float, float, float] = setting((60.0, 60.0, 60.0), "m/s^3", 0.0, 1e4, lo_open=True,
                                                    doc="per-axis jerk bound x, y, z")
    body_rate_max_radps: float = setting(8.0, "rad/s", 0.0, 100.0, lo_open=True, doc="roll/pitch rate limit")
    tilt_max_deg: float = setting(60.0, "deg", 0.0, 89.0, lo_open=True, doc="largest thrust-axis tilt allowed by the plan")
    g_mps2: float = setting(9.81, "m/s^2", 9.0, 10.5, doc="gravity")
    thrust_map: ThrustMapConfig = section(ThrustMapConfig)

    def validate(self, path: str) -> None:
        if self.a_min_mps2 >= self.g_mps2:
            raise ConfigError(f"{path}.a_min_mps2 (m/s^2) must be below g_mps2={self.g_mps2}, got {self.a_min_mps2}")
        if self.a_max_mps2 <= self.g_mps2:
            raise ConfigError(f"{path}.a_max_mps2 (m/s^2) must exceed g_mps2={self.g_mps2}, got {self.a_max_mps2}")
        if self.thrust_map.a_full_mps2 < self.a_max_mps2:
            raise ConfigError(f"{path}.thrust_map.a_full_mps2 (m/s^2) must be >= a_max_mps2={self.a_max_mps2}, "
                              f"got {self.thrust_map.a_full_mps2}")


@dataclass(frozen=True)
class ArenaConfig:
    """Flight volume and the arena (z-up) to NED mapping."""

    volume_min_m: tuple[float, float, float] = setting((-3.0, -3.0, 0.3), "m", -1e3, 1e3, doc="box corner, arena frame")
    volume_max_m: tuple[float, float, float] = setting((3.0, 3.0, 4.0), "m", -1e3, 1e3, doc="box corner, arena frame")
    hover_point_m: tuple[float, float, float] = setting((0.0, 0.0, 1.5), "m", -1e3, 1e3, doc="where the vehicle waits")
    home_point_m: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "m", -1e3, 1e3, doc="take-off and landing spot")
    plan_margin_m: float = setting(0.05, "m", 0.0, 0.5, doc="plans keep this far inside the volume (every face), "
                                   "so that tracking error does not carry the vehicle out of it")
    ned_from_arena: tuple[tuple[float, float, float], ...] = setting(
        ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0)), "", -1.0, 1.0,
        doc="3x3 rotation: NED vector = M @ arena vector (default: arena x north, y west, z up)")

    def validate(self, path: str) -> None:
        for i, axis in enumerate("xyz"):
            if self.volume_min_m[i] >= self.volume_max_m[i]:
                raise ConfigError(f"{path}.volume_min_m[{i}] ({axis}, m) must be below volume_max_m[{i}]")
        for i, axis in enumerate("xyz"):
            if self.volume_max_m[i] - self.volume_min_m[i] <= 2.0 * self.plan_margin_m:
                raise ConfigError(f"{path}.plan_margin_m ({self.plan_margin_m} m) leaves no room in {axis}: "
                                  f"the volume is {self.volume_max_m[i] - self.volume_min_m[i]:g} m")
            if not (self.volume_min_m[i] + self.plan_margin_m <= self.hover_point_m[i]
                    <= self.volume_max_m[i] - self.plan_margin_m):
                raise ConfigError(f"{path}.hover_point_m[{i}] ({axis}, m) must lie inside the volume, "
                                  f"at least plan_margin_m ({self.plan_margin_m} m) from its faces")
        _check_rotation(self.ned_from_arena, f"{path}.ned_from_arena")


@dataclass(frozen=True)
class MavlinkConfig:
    """The MAVLink link to the autopilot (PX4 offboard, ArduPilot Copter GUIDED_NOGPS)."""

    url: str = setting("udpin:127.0.0.1:14540", doc="pymavlink connection string")
    autopilot: str = setting("auto", choices=("auto", "px4", "ardupilot"),
                             doc="the autopilot's dialect (modes, arming, what the thrust field means, telemetry, "
                                 "parameters, the preflight rules): auto = as the vehicle's HEARTBEAT names it "
                                 "(MAV_AUTOPILOT 12 PX4, 3 ArduPilot); a vehicle that names another autopilot, or "
                                 "changes it, is refused and nothing is armed")
    target_system: int = setting(1, "", 1, 255, doc="vehicle system id")
    target_component: int = setting(1, "", 0, 255, doc="autopilot component id")
    source_system: int = setting(255, "", 1, 255, doc="our (GCS) system id")
    source_component: int = setting(190, "", 0, 255, doc="our component id (MAV_COMP_ID_MISSIONPLANNER)")
    heartbeat_timeout_s: float = setting(3.0, "s", 0.5, 60.0, doc="vehicle heartbeat older than this = link lost")
    heartbeat_period_s: float = setting(1.0, "s", 0.02, 5.0, doc=(
        "our GCS heartbeat's period; ArduPilot's GCS failsafe (FS_GCS_TIMEOUT) counts only these, so a short "
        "FS_GCS_TIMEOUT needs a short period (docs/failsafe_timeouts.md)"))
    setpoint_prestream_s: float = setting(1.5, "s", 1.0, 10.0, doc="setpoints streamed before asking for offboard")
    tlog_dir: str = setting("runs", doc="folder for .tlog files")
    signing_key_file: str = setting("", doc="MAVLink 2 signing: file with the 32-byte key as 64 hex characters "
                                            "('' = signing off); sign all we send, accept only signed packets. "
                                            "Keep it out of the repository, mode 600")


@dataclass(frozen=True)
class PreflightConfig:
    """``gcs fly``'s preflight: how the autopilot's parameters are read and what they must allow
    (the rules are in gcs/mission/preflight.py)."""

    offboard_loss_max_s: float = setting(0.1, "s", 0.05, 10.0, doc=(
        "longest COM_OF_LOSS_T (PX4) / GUID_TIMEOUT (ArduPilot) accepted: the autopilot flies the last body-rate "
        "setpoint this long after gcs stops; 0.1 is the longest the fault campaign's uplink losses ended without "
        "hard touch-downs (docs/failsafe_timeouts.md); a longer one allowed here is flown with a warning"))
    offboard_loss_min_s: float = setting(0.1, "s", 0.0, 5.0, doc=(
        "shortest COM_OF_LOSS_T / GUID_TIMEOUT accepted: below it a short stall of the ground station triggers the "
        "failsafe"))
    link_wait_s: float = setting(10.0, "s", 0.0, 600.0, doc="wait this long for the vehicle's HEARTBEAT")
    read_timeout_s: float = setting(1.0, "s", 0.05, 60.0, doc="wait this long for the answers to one round of requests")
    read_attempts: int = setting(3, "", 1, 100, doc="request rounds before a parameter counts as missing")

    def validate(self, path: str) -> None:
        if self.offboard_loss_min_s > self.offboard_loss_max_s:
            raise ConfigError(f"{path}.offboard_loss_min_s (s) must not be above offboard_loss_max_s="
                              f"{self.offboard_loss_max_s}")


@dataclass(frozen=True)
class NatNetConfig:
    """OptiTrack NatNet client settings and the mocap-to-arena axis mapping."""

    server_ip: str = setting("127.0.0.1", doc="Motive (or sim-bridge) address")
    local_ip: str = setting("127.0.0.1", doc="our address: the command socket binds it and multicast is joined on its interface")
    command_port: int = setting(1510, "", 1, 65535, doc="server command port")
    transport: str = setting("auto", choices=("auto", "unicast", "multicast"),
                             doc="where frames arrive: auto = as NAT_SERVERINFO announces; unicast = on the "
                                 "command socket; multicast = on multicast_group:data_port")
    multicast_group: str = setting("239.255.42.99", doc="multicast group to join when the server does not announce one (Motive's default)")
    data_port: int = setting(1511, "", 1, 65535, doc="multicast data port when the server does not announce one (unicast data arrives on the command socket)")
    vehicle_body: str = setting("vehicle", doc="rigid-body name, or '#<id>' to select by id")
    ball_source: str = setting(
        "markers", choices=("markers", "rigid_body"),
        doc="where the ball comes from: markers = the frame's unlabeled markers (a taped ball is one marker, and "
            "Motive needs three for a rigid body), found among strays, the hand and ghosts by the marker tracker "
            "(ball_markers); rigid_body = the rigid body ball_body")
    ball_body: str = setting("ball", doc="ball_source rigid_body: rigid-body name, or '#<id>' to select by id; "
                                         "several balls in flight at once: a comma-separated list (ball,ball2)")
    arena_from_mocap: tuple[tuple[float, float, float], ...] = setting(
        ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0)), "", -1.0, 1.0,
        doc="3x3 rotation: arena vector = M @ mocap vector (default: Motive Y-up)")
    latency_s: float = setting(0.005, "s", 0.0, 0.2, doc="known mocap latency, compensated by prediction")
    stale_timeout_s: float = setting(0.1, "s", 0.005, 5.0, doc="vehicle track older than this = mocap lost")
    prediction_bridge_s: float = setting(
        0.3, "s", 0.0, 2.0,
        doc="in the air (take-off, hover, interception, recovery) a vehicle track up to this old is flown on "
            "prediction (the estimator dead-reckons on the commands sent) before the mocap-loss failsafe takes "
            "over: a 100-200 ms delivery stall must not end a throw; on the ground and in the failsafe "
            "stale_timeout_s holds")

    @property
    def airborne_stale_s(self) -> float:
        """How old the vehicle track may grow in the air before the mocap-loss FAILSAFE [s]: the
        prediction bridge, never less than the staleness rule."""
        return max(self.stale_timeout_s, self.prediction_bridge_s)

    def validate(self, path: str) -> None:
        _check_rotation(self.arena_from_mocap, f"{path}.arena_from_mocap")
        check_multicast_address(self.multicast_group, f"{path}.multicast_group")


@dataclass(frozen=True)
class ControllerConfig:
    """The tick: rate, latency compensation and the feedback terms around the planner."""

    tick_source: str = setting("mocap", choices=("mocap", "fixed"),
                               doc="mocap: tick as each NatNet datagram arrives; fixed: tick at rate_hz")
    command_first: bool = setting(
        True, doc="answer each mocap frame that keeps the frame rhythm at once with the last tick's command law "
                  "(its plan or hover law) on the frame's attitude, then run the tick (throw lifecycle, modes, "
                  "replan), whose law answers the next frame (about half the latency: docs/results.md); frames off the "
                  "rhythm, and false: send the tick's own command, after the replan")
    rate_hz: float = setting(200.0, "Hz", 10.0, 2000.0,
                             doc="fixed tick rate; ticking on mocap, the loop also ticks after two periods without a datagram")
    command_latency_s: float = setting(0.010, "s", 0.0, 0.2, doc="command-to-effect delay; plans are evaluated this far ahead")
    lookahead_s: float = setting(0.02, "s", 0.0, 0.2,
                            doc="plans are read this far ahead of their start (about the thrust/rate lag) so "
                                "that the command leads the state it was planned from")
    attitude_gain_per_s: float = setting(14.0, "1/s", 0.0, 100.0, doc="turns the measured thrust axis towards the planned one")
    yaw_gain_per_s: float = setting(2.0, "1/s", 0.0, 50.0, doc="yaw-rate law holding yaw")
    yaw_setpoint_deg: float = setting(0.0, "deg", -180.0, 180.0, doc="yaw to hold (arena frame, from x towards y)")
    hover_position_gain: float = setting(1.8, "", 0.0, 10.0, doc="near the hover point, scale of the linear hover law")
    over_rate_factor: float = setting(
        1.1, "", 1.0, 3.0,
        doc="a throw under way whose best effort within the body-rate limit moves the aim 8 cm or more is flown "
            "on a plan up to this factor over the limit instead; 1.0 holds the limit (fewer hits on hard throws)")
    clock_jump_s: float = setting(1.0, "s", 0.2, 60.0,
                                  doc="host time between ticks beyond this (or backwards) is a clock step: the "
                                      "loop clock absorbs it as one tick and logs it")


@dataclass(frozen=True)
class BallConfig:
    """Ball estimator (filterpy) settings."""

    drag_prior_per_m: float = setting(0.1, "1/m", 0.0, 5.0, doc="initial guess for k in dv/dt = -g e_z - k|v|v")
    drag_prior_std_per_m: float = setting(0.1, "1/m", 0.0, 5.0, lo_open=True, doc="its standard deviation")
    measurement_std_m: float = setting(0.002, "m", 0.0, 0.5, lo_open=True, doc="mocap position noise")
    accel_noise_mps2: float = setting(0.1, "m/s^2", 0.0, 50.0, lo_open=True, doc="process noise (unmodelled acceleration)")
    drag_noise_per_m_s: float = setting(0.005, "1/(m s^0.5)", 0.0, 5.0, doc="random walk of k")
    gate_sigma: float = setting(6.0, "", 1.0, 100.0, doc="innovation gate (Mahalanobis distance)")
    reinit_after_s: float = setting(0.3, "s", 0.01, 10.0, doc="no accepted measurement for this long = new throw")
    landed_height_m: float = setting(0.05, "m", -10.0, 10.0, doc="below this the ball is on the ground")
    radius_m: float = setting(0.02, "m", 0.0, 0.5, doc="ball radius")
    init_samples: int = setting(4, "", 3, 20, doc="measurements fitted (position + velocity) to start a track")
    max_speed_mps: float = setting(30.0, "m/s", 0.0, 1000.0, lo_open=True,
                              doc="while starting a track, a jump implying more speed than this is an outlier")
    max_consecutive_outliers: int = setting(10, "", 1, 10000, doc="this many gated samples in a row = new track")
    step_s: float = setting(0.01, "s", 0.0001, 0.05, doc="RK4 step for filter propagation and prediction")
    flight_min_samples: int = setting(10, "", 3, 10000, doc="accepted samples in the window before a track can count as in flight")
    flight_window_s: float = setting(0.12, "s", 0.01, 2.0, doc="recent span checked for free flight")
    flight_accel_tol_mps2: float = setting(4.0, "m/s^2", 0.0, 100.0, lo_open=True,
                                      doc="free flight: the window's fitted acceleration departs from the model by less")
    flight_nis_max: float = setting(12.0, "", 1.0, 1000.0,
                               doc="running mean of the innovation NIS (3 when consistent) below this = free flight")
    prediction_worth_s: float = setting(0.5, "s", 0.05, 5.0,
                                        doc="a throw's prediction is trusted this long after its last in-flight "
                                            "sample: longer without one ends the throw, and after a throw ends "
                                            "with its ball still in the air, the ball must be out of flight this "
                                            "long (or seen landed) before a new throw can start")


@dataclass(frozen=True)
class BallMarkersConfig:
    """The marker tracker (natnet.ball_source: markers): which unlabeled marker is a thrown ball.

    A track of markers is a ball once a least-squares quadratic over its recent frames agrees with
    gravity (within the noise's statistics plus 1.5 m/s^2, drag allowed along the velocity), fits to
    the noise, and moves faster than min_speed_mps: static reflections, a hand and ghosts do not
    (gcs.estimation.markers, where every bound is stated)."""

    noise_std_m: float = setting(0.001, "m", 0.0, 0.1, lo_open=True,
                                 doc="per-axis marker noise the ballistic test's statistics use")
    min_frames: int = setting(8, "", 4, 1000, doc="frames a track needs before it is judged (ghosts live 1-3)")
    min_speed_mps: float = setting(2.5, "m/s", 0.0, 100.0, lo_open=True,
                                   doc="a thrown ball is faster than this (rejects static strays and a slow hand; "
                                       "1.5 let hand waves of 1.6 m/s through in the tracker's no-throw scenes)")
    gate_m: float = setting(0.03, "m", 0.001, 1.0, doc="association gate around a track's predicted position "
                                                       "(it grows with the time the track was unseen)")
    ball_expiry_s: float = setting(0.5, "s", 0.01, 5.0,
                                   doc="the ball unseen this long is lost; until then its ballistic prediction "
                                       "takes it back when it reappears (as long as ball.prediction_worth_s: an "
                                       "occlusion of 0.38 s was lost, and its throw with it, at 0.25 s)")
    max_balls: int = setting(1, "", 1, 8, doc="balls tracked in flight at once, each with its own estimate and throw "
                                              "(several thrown one after the other: the controller plans a chain)")


@dataclass(frozen=True)
class VehicleEstimatorConfig:
    """Vehicle velocity/acceleration estimator (filterpy KF, thrust/attitude input, latency compensation).

    The mocap latency is natnet.latency_s and the command delay controller.command_latency_s (one place each).
    """

    position_std_m: float = setting(0.0005, "m", 0.0, 0.5, lo_open=True, doc="mocap position noise")
    accel_noise_mps2: float = setting(0.3, "m/s^2", 0.0, 100.0, lo_open=True,
                                 doc="white acceleration noise: forces the thrust model does not explain")
    bias_noise_mps3: float = setting(1.0, "m/s^3", 0.0, 1000.0, lo_open=True,
                                doc="random walk of the acceleration offset from the thrust model")
    no_input_jerk_noise_mps3: float = setting(10.0, "m/s^3", 0.0, 10000.0, lo_open=True,
                                         doc="acceleration random walk while no command is known")
    thrust_time_constant_s: float = setting(0.02, "s", 0.0, 0.5, doc="first-order thrust response assumed by the model")
    gate_sigma: float = setting(8.0, "", 1.0, 100.0, doc="position innovation gate (Mahalanobis distance)")
    reinit_after_s: float = setting(0.2, "s", 0.01, 10.0, doc="no accepted pose for this long = restart the track")
    max_consecutive_outliers: int = setting(10, "", 1, 10000, doc="this many gated poses in a row = restart the track")
    command_history_s: float = setting(0.5, "s", 0.05, 10.0, doc="how long sent commands are kept for prediction")
    contact_height_m: float = setting(0.15, "m", -10.0, 10.0,
                                 doc="at or below this, with the thrust model pushing down, the vehicle rests on the "
                                     "ground: thrust input ignored")


@dataclass(frozen=True)
class MissionConfig:
    """Throw detection, interception-time choice and mission flow."""

    strategy: str = setting("middle", choices=("middle", "earliest", "lowest_speed", "largest_margin"),
                       doc="how the interception time is chosen among the feasible candidates")
    window_fraction: float = setting(0.5, "", 0.0, 1.0,
                                     doc="strategy middle: where in the feasible range the time is chosen, 0 its "
                                         "start, 0.5 its middle (the paper's), 1 its end")
    split_criterion: str = setting(
        "min_time_to_rest", choices=("min_time_to_rest", "middle"),
        doc="the effort split of the plan a throw is judged and accepted on (c_x, paper V-C step 2): "
            "min_time_to_rest = the direction whose plan comes to rest first, middle = the middle of the "
            "feasible directions; the maneuver is then continued (keep_split); a fresh search during the "
            "interception, and the chains of several balls, take the middle")
    cz_margin: float = setting(0.1, "", 0.0, 1.0, hi_open=True,
                               doc="the c_z slack (paper V-C step 1): every plan's c_z this fraction of the rest "
                                   "of its range above its lowest feasible value (lower leaves the most thrust for "
                                   "x and y, higher keeps some for tracking in z)")
    detect_height_m: float = setting(1.0, "m", -10.0, 100.0, doc="ball rising above this = throw detected")
    floor_height_m: float = setting(0.5, "m", -10.0, 100.0, doc="candidates stop when the ball falls below this")
    candidate_step_s: float = setting(0.01, "s", 0.001, 0.5, doc="spacing of candidate interception times")
    min_lead_time_s: float = setting(0.05, "s", 0.0, 2.0, doc="earliest candidate after now")
    settle_time_s: float = setting(0.3, "s", 0.0, 60.0, doc="steady at the hover point this long before take-off ends")
    takeoff_thrust_fraction: float = setting(
        0.4, "", 0.0, 1.0, lo_open=True,
        doc="the take-off plans with a thrust ceiling of g + this fraction of (vehicle.a_max_mps2 - g), 1 = the "
            "full limits: a time-optimal climb at full thrust has no room left to absorb a thrust-map error the "
            "hover law has not learnt yet (at 1, a 3 % error overshot the hover point by 28 cm; docs/results.md)")
    scan_steps_per_tick: int = setting(3, "", 1, 100,
                                       doc="steps of the interception-time scan per tick at most (a step: the "
                                           "candidates with the reach screen and split search, which ends its "
                                           "tick, or one full plan, 0.2 ms at p50); 3: a first look that plans "
                                           "18 candidates ends in 7 ticks, not 19, while the throw's window is "
                                           "still open (docs/results.md)")
    scan_evaluations_per_tick: int = setting(
        100, "", 1, 100000,
        doc="a tick's scan steps stop once its plans have made this many search evaluations (a failing plan's "
            "search makes 60-200, 0.4-0.9 ms; a flyable one under 10, 0.1-0.2 ms): a tick plans at most one "
            "failing candidate after cheap ones, about 1.4 ms at most; a chain choice's steps in a tick stop "
            "at the same count of their 3D searches (several balls, docs/multi_interception.md)")
    rescreen_moved_m: float = setting(
        0.05, "m", 0.0, 10.0, lo_open=True,
        doc="a throw's judgement (a first look or a re-judgement, not a re-choice during the interception) about "
            "to plan a candidate whose fresh ball prediction moved farther than this from the one its reach "
            "screen judged screens every candidate again on fresh predictions, from the first stage (at most 3 "
            "times a scan): a young track's drag estimate moves the predicted ball tens of cm a tick, and a first "
            "look planned on its first screen refused throws its later estimate could take (docs/results.md)")
    ball_arena_margin_m: float = setting(3.0, "m", 0.0, 100.0,
                                         doc="the ball's arena: the flight volume grown by this horizontally; a "
                                             "predicted ball outside it and moving away has left the arena (ends "
                                             "the throw)")
    track_match_m: float = setting(0.3, "m", 0.0, 10.0, lo_open=True,
                                   doc="a restarted ball track this close to the throw's prediction continues the "
                                       "throw (same id); farther away it is a new throw")
    failsafe_land_after_s: float = setting(1.0, "s", 0.1, 30.0,
                                           doc="in FAILSAFE with the mocap track gone: hold on the dead-reckoned "
                                               "state this long, then level and ask the autopilot to LAND (the "
                                               "estimate is not predicted further)")
    throws: int = setting(0, "", 0, 100000, doc="land after this many throws (0 = until stopped)")
    finish: str = setting(
        "pass_through", choices=("pass_through", "arrive_hold", "arrive_along"),
        doc="how an interception ends: pass_through = through the point at t_hat (the paper's); arrive_hold = at "
            "rest at the point finish_lead_s before t_hat, then wait, where the vehicle can (else pass_through); "
            "arrive_along = at the point at t_hat moving at finish_along_mps along the ball's path, after at least "
            "finish_lead_s at that speed, where it can (docs/design.md: the finish)")
    finish_lead_s: float = setting(0.15, "s", 0.0, 1.0, doc="arrive_hold / arrive_along: arrive this long before t_hat")
    finish_along_mps: float = setting(0.5, "m/s", 0.0, 5.0,
                                      doc="arrive_along: speed along the ball's predicted velocity at t_hat")
    rechoose_shift_m: float = setting(
        0.1, "m", 0.0, 10.0,
        doc="an accepted t_hat is judged again once the predicted point at it has moved this far since it was "
            "chosen (0 = never); the new time replaces it only when it is clearly better (rechoose_edge_s)")
    rechoose_edge_s: float = setting(
        0.1, "s", 0.0, 2.0,
        doc="clearly better: the time being flown lies within this of an end of the new feasible range (or "
            "outside it), and the new time is at least this far from it")
    keep_split: bool = setting(True, doc="during an interception each tick first plans the maneuver being flown "
                                         "again (its effort split and jerk bounds kept, then the split with the "
                                         "rate held) and searches afresh only where that misses the predicted "
                                         "point by 5 mm; false: a fresh search every tick (the paper's replan)")
    rejudge: bool = setting(True, doc="a refused throw is judged again on the following ticks, on its estimate as "
                                      "it converges, while a candidate interception time is left (the first look's "
                                      "scan budget per tick); false: the first judgement is final")
    judge_position_std_m: float = setting(
        0.6, "m", 0.0, 10.0, lo_open=True,
        doc="a throw is first judged once the std of its predicted position at the middle of the candidate times "
            "(ball EKF covariance, drag included) is below this ... (0.6: a marker ball is judged at its "
            "confirmation, where the std is 0.2-0.55 m, nearly all of it the drag prior; 0.25 waited 25 ms "
            "more and lost the throws whose window closes by then: docs/results.md)")
    judge_wait_max_s: float = setting(0.1, "s", 0.0, 2.0,
                                      doc="... or once it has been in flight this long (it must not wait past "
                                          "its chance)")

    def validate(self, path: str) -> None:
        if self.floor_height_m >= self.detect_height_m:
            raise ConfigError(f"{path}.floor_height_m (m) must be below detect_height_m={self.detect_height_m}")


@dataclass(frozen=True)
class LogConfig:
    """Files written during a flight (besides the .tlog)."""

    flight_log_max_mb: float = setting(100.0, "MB", 0.0, 1e6,
                                       doc="rotate the per-tick flight log when it would pass this size (0 = never)")
    flight_log_keep: int = setting(5, "", 1, 1000, doc="rotated flight logs kept: <log>.1 (newest) .. <log>.N")


@dataclass(frozen=True)
class Config:
    """The controller's sections of a configuration file.

    The same file may carry a ``sim`` section for the simulator; its schema
    lives with the simulator (``sim_bridge.config.SitlConfig`` extends this
    one). The controller passes over that section: ``gcs fly`` does not run
    the simulator, and ``gcs config --check`` validates the whole file.
    """

    foreign_sections: ClassVar[tuple[str, ...]] = ("sim",)
    """Top-level sections another program's schema validates; this one passes over them."""

    vehicle: VehicleConfig = section(VehicleConfig)
    arena: ArenaConfig = section(ArenaConfig)
    mavlink: MavlinkConfig = section(MavlinkConfig)
    preflight: PreflightConfig = section(PreflightConfig)
    natnet: NatNetConfig = section(NatNetConfig)
    controller: ControllerConfig = section(ControllerConfig)
    ball: BallConfig = section(BallConfig)
    ball_markers: BallMarkersConfig = section(BallMarkersConfig)
    vehicle_estimator: VehicleEstimatorConfig = section(VehicleEstimatorConfig)
    mission: MissionConfig = section(MissionConfig)
    log: LogConfig = section(LogConfig)


# --------------------------------------------------------------------------- loading


def check_multicast_address(address: str, path: str) -> None:
    """A dotted-quad IPv4 multicast address, or a ConfigError naming `path`."""
    parts = address.split(".")
    ok = len(parts) == 4 and all(p.isdigit() and int(p) <= 255 for p in parts) and 224 <= int(parts[0]) <= 239
    if not ok:
        raise ConfigError(f"{path} must be an IPv4 multicast address (224.0.0.0 to 239.255.255.255), got {address!r}")


def _check_rotation(m: Any, path: str) -> None:
    rows = [list(r) for r in m]
    if len(rows) != 3 or any(len(r) != 3 for r in rows):
        raise ConfigError(f"{path} must be a 3x3 matrix")
    for i in range(3):
        for j in range(3):
            dot = sum(rows[i][k] * rows[j][k] for k in range(3))
            if abs(dot - (1.0 if i == j else 0.0)) > 1e-6:
                raise ConfigError(f"{path} must be a rotation matrix (orthonormal rows)")
    a, b, c = rows
    det = (a[0] * (b[1] * c[2] - b[2] * c[1]) - a[1] * (b[0] * c[2] - b[2] * c[0])
           + a[2] * (b[0] * c[1] - b[1] * c[0]))
    if det < 0:
        raise ConfigError(f"{path} must be a proper rotation (determinant +1), got a reflection")


def _describe(meta: Mapping[str, Any]) -> str:
    parts = []
    if meta.get("unit"):
        parts.append(meta["unit"])
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None or hi is not None:
        left = "(" if meta.get("lo_open") else "["
        right = ")" if meta.get("hi_open") else "]"
        parts.append(f"range {left}{lo}, {hi}{right}")
    if meta.get("choices"):
        parts.append("one of " + ", ".join(map(str, meta["choices"])))
    return "; ".join(parts)


def _scalar(value: Any, typ: type, path: str, meta: Mapping[str, Any]) -> Any:
    desc = _describe(meta)
    where = f"{path} ({desc})" if desc else path
    if typ is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where} must be true or false, got {value!r}")
        return value
    if typ is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where} must be a string, got {value!r}")
        if meta.get("choices") and value not in meta["choices"]:
            raise ConfigError(f"{where}: {value!r} is not allowed")
        return value
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{where} must be a number, got {value!r}")
    if typ is int:
        if isinstance(value, float) and not value.is_integer():
            raise ConfigError(f"{where} must be a whole number, got {value!r}")
        value = int(value)
    else:
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"{where} must be finite, got {value!r}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        raise ConfigError(f"{where} is out of range: {value!r}")
    if hi is not None and (value > hi or (meta.get("hi_open") and value == hi)):
        raise ConfigError(f"{where} is out of range: {value!r}")
    return value


def _convert(value: Any, typ: Any, path: str, meta: Mapping[str, Any]) -> Any:
    origin = typing.get_origin(typ)
    if origin is tuple:
        args = typing.get_args(typ)
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"{path} must be a list, got {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{path}[{i}]", meta) for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{path} must have {len(args)} elements, got {len(value)}")
        return tuple(_convert(v, a, f"{path}[{i}]", meta) for i, (v, a) in enumerate(zip(value, args)))
    if dataclasses.is_dataclass(typ):
        return _build(typ, value, path)
    return _scalar(value, typ, path, meta)


def _build(cls: type, data: Any, path: str) -> Any:
    if data is None:
        data = {}
    if not isinstance(data, Mapping):
        raise ConfigError(f"{path or 'config'} must be a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"unknown field {path + '.' if path else ''}{unknown[0]} "
                          f"(known: {', '.join(sorted(fields))})")
    kwargs = {}
    for name, f in fields.items():
        sub = f"{path}.{name}" if path else name
        if name in data:
            kwargs[name] = _convert(data[name], hints[name], sub, f.metadata)
        elif f.metadata.get("section"):
            kwargs[name] = _build(hints[name], {}, sub)
    obj = cls(**kwargs)
    if hasattr(obj, "validate"):
        obj.validate(path or "config")
    return obj


def config_from_mapping(data: Mapping[str, Any] | None, schema: type = Config) -> Any:
    """Build and validate a config of ``schema`` (a top-level config class) from a parsed mapping."""
    data = data or {}
    if isinstance(data, Mapping):
        data = {k: v for k, v in data.items() if k not in schema.foreign_sections}
    return _build(schema, data, "")


def load_config(path: str | Path | None = None, schema: type = Config) -> Any:
    """Load a YAML config file (``configs/default.yaml`` when path is None) into ``schema``."""
    p = Path(path) if path is not None else DEFAULT_CONFIG_PATH
    try:
        text = p.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read config file {p}: {exc.strerror or exc}") from exc
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML: {exc}") from exc
    try:
        return config_from_mapping(data, schema)
    except ConfigError as exc:
        raise ConfigError(f"{p}: {exc}") from exc


def default_config(schema: type = Config) -> Any:
    """The built-in defaults (what configs/default.yaml spells out)."""
    return config_from_mapping({}, schema)


def config_reference(schema: type) -> str:
    """A Markdown table of every field of ``schema``: path, default, unit/range, meaning (for docs/config.md).

    docs/config.md's table is made from the whole file's schema, ``sim_bridge.config.SitlConfig``.
    """
    lines = ["| field | default | unit / range | meaning |", "| --- | --- | --- | --- |"]

    def walk(cls: type, prefix: str) -> None:
        hints = typing.get_type_hints(cls)
        for f in dataclasses.fields(cls):
            name = f"{prefix}{f.name}"
            if f.metadata.get("section"):
                walk(hints[f.name], name + ".")
                continue
            item = _list_item_class(hints[f.name])
            if item is not None:  # a list of records: one row for the list, then its records' fields
                lines.append(f"| `{name}` | `{_yaml_value(f.default)}` | list | {f.metadata.get('doc', '')} |")
                walk(item, name + "[].")
                continue
            default = f.default
            lines.append(f"| `{name}` | `{_yaml_value(default)}` | {_describe(f.metadata)} | {f.metadata.get('doc', '')} |")

    walk(schema, "")
    return "\n".join(lines)


def _list_item_class(typ: Any) -> type | None:
    """The record class of a ``tuple[SomeDataclass, ...]`` field, else None."""
    args = typing.get_args(typ)
    if typing.get_origin(typ) is tuple and len(args) == 2 and args[1] is Ellipsis and dataclasses.is_dataclass(args[0]):
        return args[0]
    return None


def default_yaml(schema: type) -> str:
    """configs/default.yaml (from the whole file's schema): every field with its default, unit, range and meaning."""
    out = ["# Interception GCS configuration: every field, with its default.",
           "# Generated by gcs.config.default_yaml(SitlConfig); a file may name only the fields it changes.", ""]

    def walk(cls: type, indent: int) -> None:
        hints = typing.get_type_hints(cls)
        pad = "  " * indent
        for f in dataclasses.fields(cls):
            if f.metadata.get("section"):
                doc = (hints[f.name].__doc__ or "").strip().splitlines()
                if doc and indent == 0:
                    out.append(f"{pad}# {doc[0]}")
                out.append(f"{pad}{f.name}:")
                walk(hints[f.name], indent + 1)
                if indent == 0:
                    out.append("")
                continue
            note = "; ".join(x for x in (f.metadata.get("doc", ""), _describe(f.metadata)) if x)
            out.append(f"{pad}{f.name}: {_yaml_value(f.default)}  # {note}")

    walk(schema, 0)
    return "\n".join(out).rstrip() + "\n"


def _yaml_value(v: Any) -> str:
    if isinstance(v, tuple):
        return "[" + ", ".join(_yaml_value(x) for x in v) + "]"
    if isinstance(v, str):
        return '""' if v == "" else (f'"{v}"' if ":" in v or "#" in v else v)
    return repr(v)


def config_with(cfg: Any, **overrides: Any) -> Any:
    """A validated copy of cfg with nested fields replaced: ``config_with(cfg, natnet__command_port=1600)``."""
    data = config_to_mapping(cfg)
    for key, value in overrides.items():
        node = data
        parts = key.split("__")
        for part in parts[:-1]:
            node = node[part]
        if parts[-1] not in node:
            raise ConfigError(f"unknown field {'.'.join(parts)}")
        node[parts[-1]] = value
    return config_from_mapping(data, type(cfg))


def config_with_settings(cfg: Any, settings: list[str] | tuple[str, ...]) -> Any:
    """A validated copy of cfg with ``section.field=value`` settings applied (a command line's
    ``--set``); each value is read as YAML (``0.2``, ``true``, ``[1, 2]``, ``arrive_hold``)."""
    overrides: dict[str, Any] = {}
    for text in settings:
        key, sep, value = str(text).partition("=")
        key = key.strip()
        if not sep or not key or "__" in key or key.startswith(".") or key.endswith("."):
            raise ConfigError(f"--set {text!r}: expected section.field=value, e.g. mission.finish=arrive_hold")
        try:
            overrides[key.replace(".", "__")] = yaml.safe_load(value)
        except yaml.YAMLError as exc:
            raise ConfigError(f"--set {text!r}: the value is not YAML ({exc})") from None
    try:
        return config_with(cfg, **overrides)
    except (KeyError, TypeError):
        raise ConfigError(f"--set: unknown section in {', '.join(settings)}") from None


def config_to_mapping(cfg: Any) -> dict:
    """Plain dict (lists instead of tuples) suitable for YAML or JSON."""
    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v
    return conv(cfg)
