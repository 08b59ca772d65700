"""The simulator's configuration: the ``sim`` section of a config file.

It sits next to the simulator that reads it; the loader, the field metadata
and the generated reference are the controller's (``gcs.config``), so a file
has one loader and one reference. :class:`SitlConfig` is the whole file as
``gcs sitl`` and ``sim-bridge`` read it: the controller's sections plus
``sim``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar, Mapping

from gcs.config import (Config, ConfigError, check_multicast_address, config_from_mapping, default_config, load_config,
                        section, setting)
from gcs.io.signing import PX4_UNSIGNED_ALLOWLIST, message_ids
from sim_bridge.natnet_encoder import ENCODABLE_VERSIONS


def _check_range(section: object, path: str, *names: str) -> None:
    """[lo, hi] range fields: lo must not exceed hi."""
    for name in names:
        lo, hi = getattr(section, name)
        if lo > hi:
            raise ConfigError(f"{path}.{name} must be [low, high] with low <= high, got {[lo, hi]}")


@dataclass(frozen=True)
class SimVehicleConfig:
    """The simulated vehicle's true dynamics (what the controller does not know exactly)."""

    physics_rate_hz: float = setting(1000.0, "Hz", 200.0, 20000.0, doc="integration rate")
    rate_time_constant_s: float = setting(0.02, "s", 0.0, 0.5, doc="first-order body-rate tracking")
    thrust_time_constant_s: float = setting(0.02, "s", 0.0, 0.5, doc="first-order thrust dynamics")
    command_latency_s: float = setting(0.010, "s", 0.0, 0.2, doc="command-to-effect delay")
    a_full_mps2: float = setting(20.6, "m/s^2", 1.0, 200.0, doc="true thrust at throttle 1 (controller assumes thrust_map)")
    thrust_map_kind: str = setting("linear", choices=("linear", "quadratic"), doc="true shape of the thrust map")
    linear_drag_per_s: float = setting(0.05, "1/s", 0.0, 5.0, doc="small linear air drag")
    body_rate_limit_radps: float = setting(12.0, "rad/s", 0.0, 100.0, lo_open=True, doc="offboard body-rate setpoints are clamped to this (the airframe, not a PX4 parameter)")
    hit_offset_m: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "m", -1.0, 1.0, doc="hit point, body frame FLU")
    start_position_m: tuple[float, float, float] = setting((0.0, 0.0, 0.0), "m", -1e3, 1e3, doc="arena frame, on the floor")


@dataclass(frozen=True)
class SimMocapConfig:
    """The simulated motion-capture system."""

    rate_hz: float = setting(200.0, "Hz", 10.0, 1000.0, doc="frame rate")
    position_noise_m: float = setting(0.0005, "m", 0.0, 0.1, doc="position noise (std)")
    ball_noise_m: float = setting(0.001, "m", 0.0, 0.1, doc="ball position noise (std)")
    attitude_noise_rad: float = setting(0.002, "rad", 0.0, 0.5, doc="attitude noise (std)")
    latency_s: float = setting(0.005, "s", 0.0, 0.2, doc="capture-to-send delay")
    drop_probability: float = setting(0.01, "", 0.0, 0.9, doc="frames not sent")
    invalid_probability: float = setting(0.005, "", 0.0, 0.9, doc="bodies flagged tracking-invalid")
    natnet_version: tuple[int, int] = setting((4, 1), "", 0, 9,
                                              doc="bitstream streamed: [3, 0] and [3, 1] (Motive 2.x), [4, 0], "
                                                  "[4, 1] or [4, 2] (Motive 3.x)")
    server_ip: str = setting("127.0.0.1", doc="bind address")
    command_port: int = setting(1510, "", 0, 65535, doc="command port (0 = any free port)")
    transport: str = setting("unicast", choices=("unicast", "multicast"),
                             doc="unicast = frames to each client's address; multicast = frames to "
                                 "multicast_group:data_port, as Motive does by default")
    multicast_group: str = setting("239.255.42.99", doc="multicast group (Motive's default)")
    data_port: int = setting(1511, "", 1, 65535, doc="multicast destination port")
    multicast_interface: str = setting("", doc="IPv4 address of the interface multicast leaves on ('' = server_ip)")
    multicast_ttl: int = setting(1, "", 0, 255, doc="multicast time-to-live (0 = this host only)")
    ball_occlusion_probability: float = setting(
        0.0, "", 0.0, 0.5, doc="per frame while the ball flies: chance that an occlusion starts (the ball is sent "
                                "tracking-invalid at its last seen position for ball_occlusion_s)")
    ball_occlusion_s: tuple[float, float] = setting((0.05, 0.2), "s", 0.0, 2.0, doc="occlusion duration range")
    ball_invalid_burst_probability: float = setting(
        0.0, "", 0.0, 0.5, doc="per frame while the ball is visible: chance that a burst of tracking-invalid ball "
                                "frames starts (positions off by 0.1-0.3 m, as with mislabelled markers)")
    ball_invalid_burst_frames: tuple[int, int] = setting((2, 10), "", 1, 1000, doc="burst length range [frames]")
    ball_as: str = setting(
        "marker", choices=("rigid_body", "marker"),
        doc="how the ball is streamed: rigid_body (a body named ball, id 2, sent tracking-invalid when unseen) "
            "or marker (as Motive streams a taped ball: one unlabeled entry of the labeled-marker list, model id "
            "0, params 0x12, size twice the ball radius, absent while unseen; no ball body is described)")
    marker_id_change_probability: float = setting(
        0.0, "", 0.0, 0.5, doc="per frame and visible unlabeled marker: chance that Motive gives it a new id "
                                "(a marker lost and found always gets a new one)")
    strays: int = setting(0, "", 0, 64, doc="static stray reflections streamed as unlabeled markers (seeded "
                                             "positions on the floor, on the walls and near the thrower)")
    stray_absent_probability: float = setting(0.05, "", 0.0, 0.9,
                                              doc="per frame and stray: chance that it is not seen (flicker)")
    ghost_rate_hz: float = setting(0.0, "Hz", 0.0, 1000.0,
                                   doc="mean rate of ghost markers (random positions in the arena volume, some "
                                       "near the ball or the vehicle), each 1-3 frames long with its own id")
    stall_every_s: float = setting(0.0, "s", 0.0, 3600.0,
                                   doc="mean interval between delivery stalls (exponential; 0 = none): frames are "
                                       "captured and stamped as usual (truthful timestamps) but not sent")
    stall_s: tuple[float, float] = setting((0.1, 0.2), "s", 0.0, 10.0, lo_open=True,
                                           doc="delivery stall duration range")
    stall_then: str = setting("burst", choices=("burst", "drop"),
                              doc="after a stall: burst (the held frames are sent at once, each with its own "
                                  "capture stamps) or drop (they are numbered but lost on the wire)")

    def validate(self, path: str) -> None:
        if tuple(self.natnet_version) not in ENCODABLE_VERSIONS:
            allowed = ", ".join(str(list(v)) for v in ENCODABLE_VERSIONS)
            raise ConfigError(f"{path}.natnet_version must be one of {allowed}, got {list(self.natnet_version)}")
        check_multicast_address(self.multicast_group, f"{path}.multicast_group")
        _check_range(self, path, "ball_occlusion_s", "ball_invalid_burst_frames", "stall_s")


@dataclass(frozen=True)
class SimThrowerConfig:
    """The simulated ball thrower and hit decision."""

    distance_m: tuple[float, float] = setting((3.0, 5.0), "m", 0.5, 50.0, doc="horizontal release distance range")
    flight_time_s: tuple[float, float] = setting((0.8, 1.5), "s", 0.2, 10.0, doc="time of flight range")
    release_height_m: tuple[float, float] = setting((1.0, 1.6), "m", 0.0, 10.0, doc="release height range")
    drag_per_m: tuple[float, float] = setting((0.02, 0.15), "1/m", 0.0, 5.0, doc="quadratic drag k range")
    aim_radius_m: float = setting(0.8, "m", 0.0, 10.0, doc="throws aim within this radius of the hover point")
    hit_radius_m: float = setting(0.10, "m", 0.0, 2.0, lo_open=True, doc="hit if ball centre passes this close to the hit point")
    interval_s: float = setting(4.0, "s", 0.5, 600.0, doc="time between throws once the vehicle hovers")
    seed: int = setting(1, "", 0, 2**31 - 1, doc="random seed")
    aim_height_span_m: float = setting(0.3, "m", 0.0, 10.0, doc="aim point height within +- this of the hover height")
    hold_s: float = setting(0.5, "s", 0.0, 60.0, doc="ball in the hand this long before release (see before_release)")
    ball_radius_m: float = setting(0.02, "m", 0.0, 0.5, doc="true ball radius: its centre rests this high on the floor")
    before_release: str = setting(
        "hidden", choices=("hidden", "hand"),
        doc="the ball in the hand: hidden (sent tracking-invalid; it appears in flight at release, above the "
            "detection height if released there) or hand (visible, moving non-ballistically: a wobble of "
            "hand_wobble_m, then a wind-up of windup_s accelerating it to the release velocity)")
    reveal_delay_s: float = setting(0.0, "s", 0.0, 1.0,
                                    doc="hidden: the ball stays invisible this long after release (the hand "
                                        "occludes it): it first appears mid-flight")
    hand_wobble_m: float = setting(0.03, "m", 0.0, 0.5, doc="hand: amplitude of the wobble before the wind-up")
    hand_wobble_hz: float = setting(2.0, "Hz", 0.0, 20.0, doc="hand: wobble frequency")
    windup_s: float = setting(0.15, "s", 0.01, 2.0,
                              doc="hand: the wind-up accelerates the ball uniformly from rest to the release "
                                  "velocity over this time (ends at the release point)")
    after_landing: str = setting(
        "visible", choices=("visible", "untracked"),
        doc="the ball after it comes down: lies visible on the floor, or is sent untracked (tracking-valid "
            "cleared, as Motive does for a ball under a net or out of view) from untracked_below_m until the "
            "next throw")
    untracked_below_m: float = setting(0.1, "m", 0.0, 10.0,
                                       doc="untracked: the ball is lost once its centre falls below this height")
    first_throw_after_takeoff_s: float = setting(
        -1.0, "s", -1.0, 600.0,
        doc="< 0: the first throw waits, like the others, until the vehicle hovers; >= 0: the first throw "
            "starts (the ball taken in the hand, hold_s before release) this long after the vehicle first rises "
            "above 0.2 m, whether it hovers yet or not (throws during take-off and settling)")
    hand_marker: bool = setting(
        False, doc="a marker on the thrower's hand, streamed unlabeled: it follows the hand before release (the "
                   "wobble and wind-up of before_release: hand, else it waits at the release point), then "
                   "decelerates from the release velocity within about 0.1 s and stays near the release point")

    burst: int = setting(1, "", 1, 8,
                         doc="balls per throw: the first is the throw a burst of 1 makes, each other one is "
                             "drawn like a throw (its own release point, aim, flight time and drag) and released "
                             "burst_gap_s after the one before; every ball has its own result, hit or miss from "
                             "true states (as a marker or, with sim.mocap.ball_as: rigid_body, the bodies ball, "
                             "ball2, ball3, ...)")
    burst_gap_s: tuple[float, float] = setting((0.8, 0.8), "s", 0.05, 10.0,
                                               doc="time between the releases of a burst's balls (drawn "
                                                   "uniformly in the range)")

    def validate(self, path: str) -> None:
        _check_range(self, path, "distance_m", "flight_time_s", "release_height_m", "drag_per_m", "burst_gap_s")
        if self.before_release == "hand" and self.windup_s > self.hold_s:
            raise ConfigError(f"{path}.windup_s (s) must not exceed hold_s={self.hold_s} with before_release: hand")


@dataclass(frozen=True)
class SimLinkConfig:
    """The simulated autopilot's MAVLink endpoint."""

    gcs_address: str = setting("127.0.0.1:14540", doc="where the vehicle sends (a GCS listens with udpin)")
    system_id: int = setting(1, "", 1, 255, doc="vehicle system id")
    results_file: str = setting("", doc="JSON-lines file for hits and misses ('' = none)")
    bind_address: str = setting("127.0.0.1:0", doc="vehicle's own UDP endpoint (port 0 = ephemeral, like PX4 SITL)")
    attitude_rate_hz: float = setting(100.0, "Hz", 1.0, 1000.0, doc="ATTITUDE and ATTITUDE_QUATERNION rate")
    position_rate_hz: float = setting(50.0, "Hz", 1.0, 1000.0, doc="LOCAL_POSITION_NED rate")
    target_rate_hz: float = setting(50.0, "Hz", 1.0, 1000.0, doc="ATTITUDE_TARGET rate")
    signing_key_file: str = setting("", doc="MAVLink 2 signing like PX4 with a key: file with the key as 64 hex "
                                            "characters ('' = off: everything accepted, nothing signed)")
    signing_accept_unsigned: tuple[str, ...] = setting(
        PX4_UNSIGNED_ALLOWLIST, doc="with signing on, messages accepted unsigned (PX4 v1.18: HEARTBEAT, "
                                    "RADIO_STATUS; [] = none); an unsigned packet never moves the telemetry peer")

    def validate(self, path: str) -> None:
        try:
            message_ids(self.signing_accept_unsigned)
        except ValueError as exc:
            raise ConfigError(f"{path}.signing_accept_unsigned: {exc}") from None


@dataclass(frozen=True)
class SimAutopilotConfig:
    """The simulated autopilot: which one it is, and the PX4 parameters it reports and acts on.

    ``kind`` picks the autopilot the simulator plays: PX4 (the fields below)
    or ArduPilot Copter (``sim.ardupilot``). Each PX4 field is one PX4
    parameter, named after it, in PX4's unit. The defaults are a vehicle set
    up as the README's PX4 section says, not PX4's own defaults (given in each
    doc); a campaign can give the vehicle values that disagree with the
    controller's config. PARAM_SET changes them for the running simulator only.
    """

    kind: str = setting("px4", choices=("px4", "ardupilot"), doc=(
        "the autopilot the simulator plays: px4 (PX4 commander, parameters below) or ardupilot (ArduPilot Copter, "
        "parameters in sim.ardupilot); the vehicle physics is the same"))
    com_of_loss_t_s: float = setting(0.1, "s", 0.0, 60.0, doc=(
        "COM_OF_LOSS_T: newest offboard setpoint older than this = offboard lost; armed, offboard is only entered "
        "with a setpoint younger than this (PX4 default 1.0; 0.1 as docs/failsafe_timeouts.md measured)"))
    com_obl_rc_act: int = setting(4, "", 0, 7, doc=(
        "COM_OBL_RC_ACT: offboard-loss action: 0 Position, 1 Altitude, 2 Stabilized (no RC in the sim: Return, "
        "as PX4 1.17+ does by NAV_RCL_ACT's default), 3 Return, 4 Land, 5 Hold, 6 Terminate, 7 Disarm "
        "(PX4 default 0)"))
    com_rc_in_mode: int = setting(4, "", 0, 8, doc=(
        "COM_RC_IN_MODE: reported only, the sim has no RC (4 = no manual control; PX4 default 3)"))
    ekf2_ev_ctrl: int = setting(11, "", 0, 15, doc=(
        "EKF2_EV_CTRL: reported only (bit values 1 horizontal position, 2 vertical position, 4 velocity, 8 yaw; "
        "PX4 default 0)"))
    mc_rollrate_max_degps: float = setting(720.0, "deg/s", 0.0, 1800.0, doc=(
        "MC_ROLLRATE_MAX: roll-rate limit of the sim's own modes (Hold, Land, Return); offboard rate setpoints "
        "are not clamped by it, as in PX4 (PX4 default 220)"))
    mc_pitchrate_max_degps: float = setting(720.0, "deg/s", 0.0, 1800.0, doc=(
        "MC_PITCHRATE_MAX: pitch-rate limit of the sim's own modes (PX4 default 220)"))
    mc_yawrate_max_degps: float = setting(200.0, "deg/s", 0.0, 1800.0, doc="MC_YAWRATE_MAX: reported only (PX4 default 200)")
    com_disarm_prflt_s: float = setting(10.0, "s", -1.0, 600.0, doc=(
        "COM_DISARM_PRFLT: disarm when no take-off follows arming within this (<= 0: never; PX4 default 10)"))
    com_disarm_land_s: float = setting(2.0, "s", -1.0, 600.0, doc=(
        "COM_DISARM_LAND: disarm after landing for this long, in any mode (<= 0: never; PX4 default 2)"))


@dataclass(frozen=True)
class SimArduPilotConfig:
    """The simulated ArduPilot Copter (``sim.autopilot.kind: ardupilot``): its parameters and set-up.

    Each parameter field is one ArduPilot parameter in ArduPilot's unit. The
    defaults are ArduPilot's own (each doc says so), except for a Copter set up
    to be flown by this ground station without RC: GUID_OPTIONS 8 (thrust as
    throttle), ATC_ANGLE_BOOST 0 (no second tilt compensation), FS_THR_ENABLE 0
    (no RC receiver), ATC_ACCEL_R/P/Y_MAX 0 (body-rate targets not
    acceleration-shaped) and FS_GCS_ENABLE 5 (land when the ground station's
    heartbeat stops). PARAM_SET changes them for the running simulator
    only.
    """

    parameter_names: str = setting("v4.6", choices=("v4.6", "v4.7"), doc=(
        "the parameter names reported: v4.6 (Copter 4.6 and earlier: ANGLE_MAX in cdeg, SYSID_MYGCS, ARMING_CHECK, "
        "SYSID_THISMAV) or v4.7 (Copter 4.7: ATC_ANGLE_MAX in deg, MAV_GCS_SYSID, ARMING_SKIPCHK, MAV_SYSID)"))
    position_estimate: bool = setting(True, doc=(
        "the vehicle's EKF has a position (e.g. mocap fed as external navigation): without one GUIDED, LOITER, RTL "
        "and BRAKE are refused when armed, cannot be armed in, and LAND does not hold position"))
    failing_prearm_check: str = setting("", doc=(
        "a pre-arm check that fails with this text ('PreArm: <text>', 'Arm: <text>' on an arm attempt), e.g. "
        "'Compass not calibrated' ('' = every simulated check passes)"))
    guid_options: int = setting(8, "", 0, 2**31 - 1, doc=(
        "GUID_OPTIONS bitmask: bit 3 (8) = SET_ATTITUDE_TARGET's thrust is throttle; unset, thrust is a climb-rate "
        "demand, 0.5 holding altitude (ArduPilot default 0)"))
    guid_timeout_s: float = setting(3.0, "s", 0.0, 60.0, doc=(
        "GUID_TIMEOUT: no setpoint this long in GUIDED/GUIDED_NOGPS angle control = level, hold altitude, stay in "
        "the mode, say nothing (at least 0.1 s is used; ArduPilot default 3)"))
    fs_gcs_enable: int = setting(5, "", 0, 7, doc=(
        "FS_GCS_ENABLE: action when the SYSID_MYGCS heartbeat is gone FS_GCS_TIMEOUT: 0 none, 1 RTL, 3 SmartRTL or "
        "RTL, 4 SmartRTL or Land, 5 Land, 6 DO_LAND_START or RTL, 7 Brake or Land (ArduPilot default 0)"))
    fs_gcs_timeout_s: float = setting(5.0, "s", 0.0, 120.0, doc="FS_GCS_TIMEOUT: GCS failsafe timeout (ArduPilot default 5)")
    fs_options: int = setting(16, "", 0, 2**31 - 1, doc=(
        "FS_OPTIONS bitmask: 3 (8) continue landing on any failsafe, 4 (16) continue in pilot-controlled modes on "
        "GCS failsafe (ArduPilot default 16)"))
    sysid_mygcs: int = setting(255, "", 1, 255, doc=(
        "SYSID_MYGCS (v4.7: MAV_GCS_SYSID): the ground station whose heartbeats feed the GCS failsafe "
        "(ArduPilot default 255)"))
    fs_thr_enable: int = setting(0, "", 0, 7, doc=(
        "FS_THR_ENABLE: throttle (RC) failsafe; the sim has no RC receiver, so anything but 0 fails the pre-arm "
        "check 'RC not found' (ArduPilot default 1)"))
    arming_check: int = setting(1, "", 0, 2**31 - 1, doc=(
        "ARMING_CHECK (names v4.6): checks run, bitmask: 1 all, 0 none (only the mandatory ones), else bits "
        "4 (16) INS, 5 (32) parameters, 6 (64) RC (ArduPilot default 1)"))
    arming_skipchk: int = setting(0, "", -1, 2**31 - 1, doc=(
        "ARMING_SKIPCHK (names v4.7): checks skipped, bitmask of the same bits; -1 skips all but the mandatory ones "
        "(ArduPilot default 0)"))
    angle_max_deg: float = setting(30.0, "deg", 10.0, 80.0, doc=(
        "ANGLE_MAX (v4.6, reported in cdeg) / ATC_ANGLE_MAX (v4.7, deg): lean limit of the own modes and of the "
        "'Leaning' arming check (ArduPilot default 30 deg)"))
    atc_angle_boost: int = setting(0, "", 0, 1, doc=(
        "ATC_ANGLE_BOOST: throttle divided by the cosine of the tilt (get_throttle_boosted), also a throttle sent "
        "with GUID_OPTIONS bit 3 (ArduPilot default 1; 0 here, as docs/ardupilot.md sets the vehicle up: this "
        "ground station sends a thrust already along the tilted axis, so the boost would compensate twice)"))
    atc_rate_r_max_degps: float = setting(0.0, "deg/s", 0.0, 1080.0, doc=(
        "ATC_RATE_R_MAX: limits the angle loop's roll-rate correction, not a GUIDED body-rate target (0 = off; "
        "ArduPilot default 0)"))
    atc_rate_p_max_degps: float = setting(0.0, "deg/s", 0.0, 1080.0, doc="ATC_RATE_P_MAX: as ATC_RATE_R_MAX, pitch (ArduPilot default 0)")
    atc_rate_y_max_degps: float = setting(0.0, "deg/s", 0.0, 1080.0, doc="ATC_RATE_Y_MAX: as ATC_RATE_R_MAX, yaw (ArduPilot default 0)")
    atc_accel_r_max_cdegps2: float = setting(0.0, "cdeg/s^2", 0.0, 180000.0, doc=(
        "ATC_ACCEL_R_MAX: the roll-rate target ramps at most this fast (input shaping; 0 = off; ArduPilot "
        "default 110000)"))
    atc_accel_p_max_cdegps2: float = setting(0.0, "cdeg/s^2", 0.0, 180000.0, doc="ATC_ACCEL_P_MAX: as ATC_ACCEL_R_MAX, pitch (ArduPilot default 110000)")
    atc_accel_y_max_cdegps2: float = setting(0.0, "cdeg/s^2", 0.0, 72000.0, doc="ATC_ACCEL_Y_MAX: as ATC_ACCEL_R_MAX, yaw (ArduPilot default 27000)")
    atc_rate_ff_enab: int = setting(1, "", 0, 1, doc=(
        "ATC_RATE_FF_ENAB: body-rate feedforward; 0 = the rate target only moves the attitude target, the angle "
        "loop flies it (ArduPilot default 1)"))
    atc_ang_rll_p: float = setting(4.5, "1/s", 0.0, 12.0, doc="ATC_ANG_RLL_P: angle-loop gain, roll (ArduPilot default 4.5)")
    atc_ang_pit_p: float = setting(4.5, "1/s", 0.0, 12.0, doc="ATC_ANG_PIT_P: angle-loop gain, pitch (ArduPilot default 4.5)")
    atc_ang_yaw_p: float = setting(4.5, "1/s", 0.0, 12.0, doc="ATC_ANG_YAW_P: angle-loop gain, yaw (ArduPilot default 4.5)")
    wpnav_speed_up_cmps: float = setting(250.0, "cm/s", 10.0, 1000.0, doc=(
        "WPNAV_SPEED_UP: climb rate at thrust 1 in the climb-rate reading (ArduPilot default 250)"))
    wpnav_speed_dn_cmps: float = setting(150.0, "cm/s", 10.0, 500.0, doc=(
        "WPNAV_SPEED_DN: descent rate at thrust 0 in the climb-rate reading (ArduPilot default 150)"))
    wpnav_accel_cmps2: float = setting(250.0, "cm/s^2", 50.0, 500.0, doc=(
        "WPNAV_ACCEL: horizontal acceleration limit of LAND's position controller, so the deceleration with "
        "which LAND (with a position) stops the vehicle before it descends (ArduPilot default 250)"))
    wpnav_accel_z_cmps2: float = setting(100.0, "cm/s^2", 50.0, 500.0, doc=(
        "WPNAV_ACCEL_Z: vertical acceleration of the climb-rate demand (ArduPilot default 100)"))
    land_speed_cmps: int = setting(50, "cm/s", 30, 200, doc="LAND_SPEED: final descent speed of LAND (ArduPilot default 50)")
    disarm_delay_s: int = setting(10, "s", 0, 127, doc=(
        "DISARM_DELAY: disarm after this long landed with the motors at ground idle (0 = never; LAND disarms at "
        "touch-down; ArduPilot default 10)"))
    mot_thst_hover: float = setting(0.35, "", 0.125, 0.6875, doc=(
        "MOT_THST_HOVER: hover throttle the altitude controller starts from (learned in flight with "
        "MOT_HOVER_LEARN; ArduPilot default 0.35)"))
    mot_hover_learn: int = setting(2, "", 0, 2, doc="MOT_HOVER_LEARN: 0 off, 1 learn, 2 learn and save (ArduPilot default 2)")
    mot_spool_time_s: float = setting(0.5, "s", 0.05, 2.0, doc="MOT_SPOOL_TIME: spool-up before a take-off (ArduPilot default 0.5)")
    initial_mode: int = setting(0, "", 0, 28, doc="INITIAL_MODE: mode at boot (ArduPilot default 0, STABILIZE)")
    scr_enable: int = setting(0, "", 0, 1, doc=(
        "SCR_ENABLE: Lua scripting; 1 runs the repository's ardupilot/scripts/gcs_link_stop.lua on the vehicle (the "
        "on-vehicle stop when our setpoints stop, docs/ardupilot.md), read at boot (ArduPilot default 0)"))


@dataclass(frozen=True)
class SimConfig:
    """The simulator (sim-bridge): true vehicle dynamics, mocap, thrower and autopilot link."""

    vehicle: SimVehicleConfig = section(SimVehicleConfig)
    mocap: SimMocapConfig = section(SimMocapConfig)
    thrower: SimThrowerConfig = section(SimThrowerConfig)
    link: SimLinkConfig = section(SimLinkConfig)
    autopilot: SimAutopilotConfig = section(SimAutopilotConfig)
    ardupilot: SimArduPilotConfig = section(SimArduPilotConfig)


@dataclass(frozen=True)
class SitlConfig(Config):
    """The whole configuration file: the controller's sections and the simulator's ``sim``."""

    foreign_sections: ClassVar[tuple[str, ...]] = ()
    sim: SimConfig = section(SimConfig)


def load_sitl_config(path: str | Path | None = None) -> SitlConfig:
    """Load a YAML file, ``sim`` section included (``configs/default.yaml`` when path is None)."""
    return load_config(path, SitlConfig)


def sitl_config_from_mapping(data: Mapping[str, Any] | None) -> SitlConfig:
    """Build and validate a whole-file config from an already-parsed mapping."""
    return config_from_mapping(data, SitlConfig)


def default_sitl_config() -> SitlConfig:
    """Every default, the simulator's included."""
    return default_config(SitlConfig)
