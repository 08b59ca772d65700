"""Preflight: do the autopilot's parameters allow this flight? Parameters in, verdicts out.

``gcs fly`` reads the parameters of the rule table its autopilot's dialect names
(``AutopilotDialect.key``: :data:`TABLES`, :func:`rules_for`) with
``gcs.io.mavlink.read_parameters`` and hands them here with the config. Nothing here does I/O. A rule
stays only where the parameter does what the rule assumes, checked in the autopilot's source
(docs/ardupilot.md for ArduPilot; gcs/io/px4.py for the PX4 rate limits that have no rule).

PX4 (:data:`PX4_RULES`):

- COM_OF_LOSS_T [s] above ``preflight.offboard_loss_max_s``: refuse. When the ground station stops,
  PX4 keeps flying the last body-rate setpoint until this timeout; at interception rates a fifth of a
  second of that already ended uplink losses in hard touch-downs (the timeout study of
  docs/failsafe_timeouts.md: 0.1 s none, 0.2 s and longer some). A value above that measured bound
  (:data:`UPLINK_LOSS_MEASURED_MAX_S`) that the config allows by a larger ``offboard_loss_max_s``:
  warn, naming the risk. Below ``preflight.offboard_loss_min_s``: refuse. A short stall of the ground
  station (a GC pause, a busy core) would trigger the failsafe; 0 makes offboard impossible.
- COM_OBL_RC_ACT (offboard-loss action): 4 Land and 5 Hold are fine (PX4 flies them on the mocap
  position). 0-2 are stick modes (Position, Altitude, Stabilized): refuse when COM_RC_IN_MODE is 4
  (sticks disabled: nobody can fly them), warn otherwise (a pilot must take over). 3 Return: warn (it
  climbs towards RTL_RETURN_ALT: check it against the ceiling). 6 Terminate and 7 Disarm: warn (the
  vehicle falls). Other values: refuse.
- COM_RC_IN_MODE: 4 (no manual control) is fine; the other documented values 0-8 warn, a judgement
  call: PX4 then expects a transmitter, and losing one that was on at arming triggers NAV_RCL_ACT
  unless COM_RCL_EXCEPT exempts Offboard. Other values: refuse.
- EKF2_EV_CTRL (bitmask): bits 0 and 1 (horizontal and vertical position) must be set, else refuse:
  PX4's own estimate then ignores the mocap, and its failsafe modes (Land, Hold) have no position to
  fly on. Bit 3 (yaw) clear: warn (heading from the magnetometer, unreliable indoors). Values outside
  0-15: refuse.
- No rule on MC_ROLLRATE_MAX / MC_PITCHRATE_MAX: they clamp PX4's attitude loop
  (AttitudeControl::setRateLimit), not an offboard body-rate setpoint, which nothing in PX4 limits
  (MulticopterRateControl::Run); a rule on them checked nothing.

ArduPilot Copter (:data:`ARDUPILOT_RULES`; ArduCopter/... and libraries/... files of ArduPilot):

- GUID_OPTIONS bit 3 (8) clear: refuse (``--set-params`` sets it). Without it
  GCS_MAVLINK_Copter::handle_message_set_attitude_target reads the thrust field as a climb-rate
  demand (0.5 holds altitude), not throttle (ModeGuided::set_attitude_target_provides_thrust).
- GUID_TIMEOUT [s] (taken as at least 0.1 s, ModeGuided::get_timeout_ms) outside
  ``preflight.offboard_loss_min_s`` .. ``offboard_loss_max_s``: refuse; above the measured bound
  within a larger window: warn, as COM_OF_LOSS_T. Until it runs out ArduPilot flies the last
  body-rate setpoint; then angle_control_run levels the vehicle and holds altitude in the mode; too
  short, a stall of the ground station levels it mid-interception.
- FS_GCS_ENABLE: 5 Land is fine (with a position, ModeLand stops the vehicle and lands where it
  stopped); 7 Brake-or-Land warns (ModeBrake stops it as soon, but a failsafe's Brake hovers until
  another failsafe lands it); 1-4 and 6 (RTL and its variants) warn (RTL climbs to RTL_ALT where it
  has a position); 0 refuses: after an uplink loss the vehicle would only level and hold altitude
  after GUID_TIMEOUT, drifting, with nothing to land it (Copter::failsafe_gcs_check). Other values:
  refuse.
- FS_GCS_TIMEOUT [s]: below three of our heartbeat periods (``mavlink.heartbeat_period_s``):
  refuse, one or two late heartbeats would start the failsafe (it counts heartbeats, RC overrides
  and MANUAL_CONTROL, not setpoints: GCS_MAVLINK::handle_heartbeat, sysid_mygcs_seen). Above
  :data:`GCS_FAILSAFE_MEASURED_MAX_S`: warn. After GUID_TIMEOUT the vehicle levels but keeps its speed
  (ModeGuided::angle_control_run holds no position), and nothing but the GCS failsafe, checked at
  3 Hz (three_hz_loop), stops that drift; the code takes any value of 0 or more (the documented
  2-120 s are not enforced). Not much lower either: LAND's own stop (jerk-limited, at WPNAV_ACCEL)
  is gentler than ours, so a loss shorter than FS_GCS_TIMEOUT is better ridden through and recovered
  by us. No value measured removed the departures (docs/failsafe_timeouts.md).
- SYSID_MYGCS (4.7: MAV_GCS_SYSID) not our ``mavlink.source_system``: refuse (``--set-params`` sets
  it). The GCS failsafe counts only heartbeats from that system (sysid_mygcs_last_seen_time_ms), so
  losing us would never trigger it.
- ATC_ANGLE_BOOST 1: refuse (``--set-params`` sets 0). set_throttle_out applies
  AC_AttitudeControl_Multi::get_throttle_boosted, which divides the throttle by the cosine of the
  thrust angle; our thrust already is the collective thrust along the tilted axis, so it would fly
  1/cos(tilt) too much. Not compensated in the thrust map instead: the boost uses ArduPilot's own lean
  angle as its attitude controller last computed it, at its own loop rate, which the link does not know.
- ATC_RATE_FF_ENAB 0: refuse. input_rate_bf_roll_pitch_yaw then only turns our rates into an attitude
  target that the angle loop chases, its correction clipped to ATC_RATE_R/P_MAX.
- ATC_ACCEL_R_MAX, ATC_ACCEL_P_MAX [cdeg/s^2]: warn with the time a rate command takes to reach
  ``vehicle.body_rate_max_radps`` (the input shaping limits the acceleration of our rate target;
  0 means no limit before 4.7 and 1800 deg/s^2 in 4.7's attitude_command_model). ATC_RATE_R/P_MAX do
  not clip a GUIDED body-rate target (they limit the angle loop's correction), so no rule on them.

- SCR_ENABLE not 1, or not reported, and the GLS_ parameters of ardupilot/scripts/gcs_link_stop.lua
  (GLS_ENABLE, GLS_TIMEOUT) not reported: warn, naming what is missing and how to install it. The
  script is the only stop that does not depend on the uplink: after an uplink loss it leans the vehicle
  against its velocity GLS_TIMEOUT after our last setpoint (docs/ardupilot.md); without it the vehicle
  drifts until the GCS failsafe. GLS_ENABLE 0: warn. GLS_TIMEOUT outside ``preflight.offboard_loss_min_s``
  .. ``offboard_loss_max_s``: warn (too short: a stall of the ground station stops the vehicle; too long:
  the drift before the stop). Warnings, not refusals: a vehicle without the script flies as before.
- WPNAV_ACCEL_Z [cm/s^2] below 500 (or not reported): warn. After an uplink loss GUIDED_NOGPS holds a
  climb rate of 0 (GUID_TIMEOUT, the link stop), and ModeGuided::angle_control_start gives its altitude
  controller WPNAV_ACCEL_Z: at the default 100 a 2 m/s climb rises 2 m more (through the ceiling in the
  fault campaign); our own setpoints never use it. 0 or less: refuse.

A parameter the vehicle did not report: refuse (it is reported, never guessed), except where a rule
says what its absence means (the link stop's parameters above).
"""

from __future__ import annotations

import enum
import math
import struct
from dataclasses import dataclass
from typing import Any, Callable, Mapping

Params = Mapping[str, "int | float | None"]


class Level(enum.IntEnum):
    OK = 0
    WARN = 1
    REFUSE = 2


@dataclass(frozen=True)
class Verdict:
    """One parameter judged: its value as the vehicle reports it, what the config asks, and why."""

    name: str
    value: int | float | None
    """None: not reported."""
    shown: str
    """The value with its unit or meaning."""
    limit: str
    """The config's limit (or the rule) it is compared with."""
    level: Level
    reason: str
    """One sentence."""
    fix: int | float | None = None
    """The value ``gcs fly --set-params`` writes to lift a refusal (None: none is offered)."""


Judge = Callable[[str, "int | float", Params, Any], Verdict]
"""(the name reported, its value, every parameter read, the config) -> the verdict."""


Absent = Callable[[str, Params, Any], "Verdict"]
"""(the names, every parameter read, the config) -> the verdict on a parameter the vehicle did not report."""


@dataclass(frozen=True)
class Rule:
    """A rule on one parameter. Several names: the names it has had across firmware versions; the
    first one the vehicle reports is judged. ``absent``: the verdict when none is reported (None: refuse,
    it is reported, never guessed); for a parameter that exists only with an optional part, such as a
    script's."""

    names: tuple[str, ...]
    judge: Judge
    absent: Absent | None = None


@dataclass(frozen=True)
class RuleTable:
    """One autopilot's preflight rules, in the order they are printed."""

    autopilot: str
    rules: tuple[Rule, ...]

    @property
    def parameters(self) -> tuple[str, ...]:
        """Every name to read (each name of a renamed parameter)."""
        return tuple(n for r in self.rules for n in r.names)

    @property
    def alternatives(self) -> tuple[tuple[str, ...], ...]:
        """The groups of names that are one parameter (one of them reported is enough)."""
        return tuple(r.names for r in self.rules if len(r.names) > 1)


def _int(value: Any) -> int | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not float(value).is_integer():
        return None
    return int(value)


def _enum(param: str, v: Any, names: Mapping[int, str], limit: str, autopilot: str) -> tuple[int, str, str] | Verdict:
    """(value, its name, how it is shown), or the refusal of a value the autopilot does not document."""
    m = _int(v)
    label = names.get(m) if m is not None else None
    if label is None:
        return Verdict(param, v, repr(v), limit, Level.REFUSE,
                       f"{param} is {v!r}, not a value {autopilot} documents ({', '.join(map(str, sorted(names)))})")
    return m, label, f"{m} ({label})"


UPLINK_LOSS_MEASURED_MAX_S = 0.1
"""The longest uplink-loss timeout (COM_OF_LOSS_T, GUID_TIMEOUT) [s] under which the fault campaign's
uplink losses ended without hard touch-downs (docs/failsafe_timeouts.md: the timeout study); the default
of ``preflight.offboard_loss_max_s``. A longer one the config allows is flown with a warning that says so."""


def _float32(x: float) -> float:
    """x as a 32-bit float: parameters travel so, and 0.1 s comes back as 0.10000000149 s; a bound is
    compared at the precision of the value it bounds."""
    return struct.unpack("<f", struct.pack("<f", x))[0]


def _link_loss_window(param: str, autopilot: str, v: float, shown: str, effective: float, cfg: Any,
                      after: str) -> Verdict:
    """A timeout after which the autopilot stops flying our last setpoint, against preflight.offboard_loss_*
    and against what the fault campaign measured (:data:`UPLINK_LOSS_MEASURED_MAX_S`)."""
    p = cfg.preflight
    limit = f"{p.offboard_loss_min_s:g} .. {p.offboard_loss_max_s:g} s (preflight.offboard_loss_*)"
    t = _float32(effective)
    risk = (f"{autopilot} flies the last body-rate setpoint that long after the ground station stops, and in the "
            f"fault campaign uplink losses under timeouts above {UPLINK_LOSS_MEASURED_MAX_S:g} s ended in hard "
            f"touch-downs and departures from the flight volume (docs/failsafe_timeouts.md)")
    if t > _float32(p.offboard_loss_max_s):
        return Verdict(param, v, shown, limit, Level.REFUSE,
                       f"{param} is {v:g} s, longer than preflight.offboard_loss_max_s = {p.offboard_loss_max_s:g} s: "
                       f"{risk}; set {param} to {UPLINK_LOSS_MEASURED_MAX_S:g} s or less, or accept the risk by "
                       f"raising preflight.offboard_loss_max_s in the config")
    if t < _float32(p.offboard_loss_min_s):
        return Verdict(param, v, shown, limit, Level.REFUSE,
                       f"{param} is {v:g} s, shorter than preflight.offboard_loss_min_s = {p.offboard_loss_min_s:g} s: "
                       f"a short stall of the ground station would {after}")
    if t > _float32(UPLINK_LOSS_MEASURED_MAX_S):
        return Verdict(param, v, shown, limit, Level.WARN,
                       f"{param} is {v:g} s, allowed by preflight.offboard_loss_max_s = {p.offboard_loss_max_s:g} s "
                       f"but longer than the {UPLINK_LOSS_MEASURED_MAX_S:g} s measured: {risk}")
    return Verdict(param, v, shown, limit, Level.OK, "a lost uplink is noticed in time")


# --------------------------------------------------------------------------- PX4

OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
               6: "Terminate", 7: "Disarm"}
RC_IN_MODES = {0: "RC only", 1: "MAVLink only", 2: "RC or MAVLink, fallback", 3: "RC or MAVLink, first",
               4: "no manual control", 5: "RC > MAVLink 1 > 2", 6: "MAVLink 1 > 2 > RC", 7: "RC > MAVLink 2 > 1",
               8: "MAVLink 2 > 1 > RC"}
RC_DISABLED = 4
EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8


def _offboard_loss(name: str, v: float, params: Params, cfg: Any) -> Verdict:
    return _link_loss_window(name, "PX4", v, f"{v:g} s", v, cfg, "trigger the failsafe")


def _obl_action(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    limit = "4 Land or 5 Hold"
    e = _enum(name, v, OBL_ACTIONS, limit, "PX4")
    if isinstance(e, Verdict):
        return e
    a, label, shown = e
    if a in (4, 5):
        return Verdict(name, a, shown, limit, Level.OK, f"on offboard loss PX4 flies {label} itself")
    if a in (0, 1, 2):
        if _int(params.get("COM_RC_IN_MODE")) == RC_DISABLED:
            return Verdict(name, a, shown, limit, Level.REFUSE,
                           f"{name} is {a} ({label}), a stick mode, but COM_RC_IN_MODE is 4 (sticks "
                           f"disabled): after an offboard loss nobody could fly the vehicle")
        return Verdict(name, a, shown, limit, Level.WARN,
                       f"on offboard loss PX4 hands over to {label}: a pilot must be on the sticks")
    if a == 3:
        return Verdict(name, a, shown, limit, Level.WARN,
                       "on offboard loss PX4 returns, climbing towards RTL_RETURN_ALT: check it against the ceiling")
    return Verdict(name, a, shown, limit, Level.WARN,
                   f"on offboard loss PX4 will {label.lower()}: the motors stop and the vehicle falls")


def _rc_in_mode(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    limit = "4 when flying without RC"
    e = _enum(name, v, RC_IN_MODES, limit, "PX4")
    if isinstance(e, Verdict):
        return e
    m, _, shown = e
    if m == RC_DISABLED:
        return Verdict(name, m, shown, limit, Level.OK, "no stick input is expected")
    return Verdict(name, m, shown, limit, Level.WARN,
                   "PX4 expects a transmitter: keep it on, or set COM_RCL_EXCEPT bit 2 (Offboard), since losing "
                   "it mid-flight triggers NAV_RCL_ACT")


def _ev_ctrl(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    m = _int(v)
    shown = repr(v) if m is None else f"{m} (" + (" + ".join(
        n for b, n in ((EV_HPOS, "hpos"), (EV_VPOS, "vpos"), (EV_VEL, "vel"), (EV_YAW, "yaw")) if m & b)
        or "none") + ")"
    limit = "bits 0, 1 (positions), 3 (yaw)"
    if m is None or not 0 <= m <= 15:
        return Verdict(name, v, shown, limit, Level.REFUSE, f"{name} is {v!r}, not a bitmask PX4 documents (0-15)")
    if (m & (EV_HPOS | EV_VPOS)) != (EV_HPOS | EV_VPOS):
        return Verdict(name, m, shown, limit, Level.REFUSE,
                       f"{name} is {m}: PX4 does not fuse the mocap position (bits 0 and 1), so its own "
                       f"failsafe modes would have no position to fly on")
    if not m & EV_YAW:
        return Verdict(name, m, shown, limit, Level.WARN,
                       "PX4 takes its heading from the magnetometer, not the mocap (bit 3)")
    return Verdict(name, m, shown, limit, Level.OK, "PX4 fuses the mocap pose")


PX4_RULES = RuleTable("PX4", (
    Rule(("COM_OF_LOSS_T",), _offboard_loss),
    Rule(("COM_OBL_RC_ACT",), _obl_action),
    Rule(("COM_RC_IN_MODE",), _rc_in_mode),
    Rule(("EKF2_EV_CTRL",), _ev_ctrl),
))

# --------------------------------------------------------------------------- ArduPilot Copter

GUID_OPTIONS_THRUST_AS_THRUST = 8
"""GUID_OPTIONS bit 3: SET_ATTITUDE_TARGET's thrust is throttle (ModeGuided::Option, ArduCopter/mode.h)."""
GUID_TIMEOUT_MIN_S = 0.1
"""ModeGuided::get_timeout_ms takes GUID_TIMEOUT as at least this [s]."""
FS_GCS_ACTIONS = {0: "disabled", 1: "RTL", 2: "RTL, or continue a mission (before 4.0)", 3: "SmartRTL or RTL",
                  4: "SmartRTL or Land", 5: "Land", 6: "DO_LAND_START or RTL", 7: "Brake or Land"}
"""FS_GCS_ENABLE's values (ArduCopter/Parameters.cpp)."""
FS_GCS_CHECK_PERIOD_S = 1.0 / 3.0
"""Copter::failsafe_gcs_check runs in three_hz_loop: the GCS failsafe acts up to this long after FS_GCS_TIMEOUT [s]."""
GCS_FAILSAFE_HEARTBEATS_MIN = 3
"""FS_GCS_TIMEOUT must span this many of our heartbeat periods, or one or two late heartbeats start the failsafe."""
GCS_FAILSAFE_MEASURED_MAX_S = 1.5
"""FS_GCS_TIMEOUT [s] above which the ArduPilot uplink-loss study (docs/failsafe_timeouts.md; FS_GCS_ENABLE 5,
a position estimate) saw a link lost for good drift more than twice as far (10.8 m out of the flight volume
at 5 s, 4.7 m at 1.5 s); a longer one is flown with a warning that names that drift."""
ACCEL_DEFAULT_47_DEGPS2 = 1800.0
"""What ArduPilot 4.7's attitude_command_model uses for an ATC_ACCEL_*_MAX of 0 [deg/s^2]."""
SYSID_NAMES = ("SYSID_MYGCS", "MAV_GCS_SYSID")
"""The ground station's system id, before and from ArduPilot 4.7."""


def _guid_options(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    m = _int(v)
    limit = "bit 3 (8) set: thrust is throttle"
    if m is None or m < 0:
        return Verdict(name, v, repr(v), limit, Level.REFUSE, f"{name} is {v!r}, not a bitmask ArduPilot documents")
    on = bool(m & GUID_OPTIONS_THRUST_AS_THRUST)
    shown = f"{m} (bit 3 {'set' if on else 'clear'})"
    if on:
        return Verdict(name, m, shown, limit, Level.OK, "SET_ATTITUDE_TARGET's thrust is flown as throttle")
    fixed = m | GUID_OPTIONS_THRUST_AS_THRUST
    return Verdict(name, m, shown, limit, Level.REFUSE,
                   f"{name} is {m}: bit 3 (8) is clear, so ArduPilot reads SET_ATTITUDE_TARGET's thrust as a "
                   f"climb-rate demand (0.5 holds altitude), not as throttle: set {name} to {fixed} (or let gcs fly "
                   f"--set-params set it)", fix=fixed)


def _guid_timeout(name: str, v: float, params: Params, cfg: Any) -> Verdict:
    eff = max(v, GUID_TIMEOUT_MIN_S)
    shown = f"{v:g} s" + (f" (taken as {GUID_TIMEOUT_MIN_S:g} s)" if v < GUID_TIMEOUT_MIN_S else "")
    return _link_loss_window(name, "ArduPilot", v, shown, eff, cfg, "level the vehicle mid-flight")


def _fs_gcs_enable(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    limit = "5 Land"
    e = _enum(name, v, FS_GCS_ACTIONS, limit, "ArduPilot")
    if isinstance(e, Verdict):
        return e
    a, label, shown = e
    if a == 5:
        return Verdict(name, a, shown, limit, Level.OK, f"without our heartbeat ArduPilot flies {label} itself")
    if a == 7:
        return Verdict(name, a, shown, limit, Level.WARN,
                       f"without our heartbeat ArduPilot brakes and then hovers in BRAKE (Land only without a "
                       f"position): it stops no sooner than LAND does, but a link lost for good leaves it in the air "
                       f"until another failsafe lands it; set {name} to 5 (Land)")
    if a == 0:
        return Verdict(name, a, shown, limit, Level.REFUSE,
                       f"{name} is 0 (GCS failsafe off): after an uplink loss ArduPilot would only level the "
                       f"vehicle after GUID_TIMEOUT and hold altitude in GUIDED_NOGPS, drifting, with nothing to "
                       f"land it: set {name} to 5 (Land)")
    return Verdict(name, a, shown, limit, Level.WARN,
                   f"without our heartbeat ArduPilot flies {label}: RTL climbs to RTL_ALT where it has a position "
                   f"(check it against the ceiling) and lands where it has none")


def _fs_gcs_timeout(name: str, v: float, params: Params, cfg: Any) -> Verdict:
    period = cfg.mavlink.heartbeat_period_s
    least = GCS_FAILSAFE_HEARTBEATS_MIN * period
    best = GCS_FAILSAFE_MEASURED_MAX_S
    limit = (f"{least:g} s ({GCS_FAILSAFE_HEARTBEATS_MIN} x mavlink.heartbeat_period_s) .. {best:g} s (measured)")
    shown = f"{v:g} s"
    if _float32(v) < _float32(least):
        return Verdict(name, v, shown, limit, Level.REFUSE,
                       f"{name} is {v:g} s, less than {GCS_FAILSAFE_HEARTBEATS_MIN} of our heartbeat periods "
                       f"(mavlink.heartbeat_period_s = {period:g} s): ArduPilot's GCS failsafe counts our heartbeats, "
                       f"not our setpoints (it also counts RC overrides and MANUAL_CONTROL, which we do not send), "
                       f"so one or two late ones would land the vehicle mid-flight; raise {name} or "
                       f"shorten mavlink.heartbeat_period_s")
    if _float32(v) > _float32(best):
        return Verdict(name, v, shown, limit, Level.WARN,
                       f"{name} is {v:g} s: after an uplink loss ArduPilot levels the vehicle after GUID_TIMEOUT "
                       f"but does not stop it (GUIDED_NOGPS holds no position), so it drifts at the interception's "
                       f"speed until the GCS failsafe lands it, {name} to {name} + 1/3 s after our last heartbeat; "
                       f"in the fault campaign a link lost for good drifted up to 10.8 m out of the flight volume "
                       f"at 5 s, 4.7 m at 1.5 s (docs/failsafe_timeouts.md). Set {name} to {best:g} s (below the "
                       f"2 s ArduPilot documents, which its code does not enforce) and mavlink.heartbeat_period_s to "
                       f"{best / GCS_FAILSAFE_HEARTBEATS_MIN:.2g} s or less, with FS_GCS_ENABLE 5 and the mocap fed "
                       f"to the EKF, so that LAND can stop the vehicle")
    return Verdict(name, v, shown, limit, Level.OK,
                   "a link lost for good is landed soon; a shorter loss rides through on the level attitude")


def _gcs_sysid(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    ours = cfg.mavlink.source_system
    m = _int(v)
    limit = f"= {ours} (mavlink.source_system)"
    if m == ours:
        return Verdict(name, m, str(m), limit, Level.OK, "ArduPilot's GCS failsafe watches our heartbeat")
    return Verdict(name, v, repr(v) if m is None else str(m), limit, Level.REFUSE,
                   f"{name} is {v!r}, but we are system {ours} (mavlink.source_system): ArduPilot's GCS failsafe "
                   f"counts only that system's heartbeats, so losing us would never trigger it", fix=ours)


def _switch(want: int, ok: str, refused: str, fix: int | None = None) -> Judge:
    """A rule on an ArduPilot on/off parameter that must be ``want``: ``refused`` says why otherwise
    ("{name}" in it is the parameter); ``fix``: the value ``--set-params`` writes."""
    limit = f"{want} ({'on' if want else 'off'})"

    def judge(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
        e = _enum(name, v, {0: "off", 1: "on"}, limit, "ArduPilot")
        if isinstance(e, Verdict):
            return e
        m, _, shown = e
        if m == want:
            return Verdict(name, m, shown, limit, Level.OK, ok)
        return Verdict(name, m, shown, limit, Level.REFUSE, refused.format(name=name), fix=fix)
    return judge


_angle_boost = _switch(
    0, "our throttle is flown as sent",
    "{name} is 1: ArduPilot divides our throttle by the cosine of the tilt (get_throttle_boosted), but our thrust "
    "already is the collective thrust along the tilted axis, so it would fly 1/cos(tilt) too much (twice at 60 "
    "deg): set {name} to 0 (or let gcs fly --set-params set it)", fix=0)
_rate_ff = _switch(
    1, "our body rates are fed forward to the rate loop",
    "{name} is 0: ArduPilot then only turns our body rates into an attitude target that its angle loop chases, "
    "the correction clipped to ATC_RATE_R/P_MAX, instead of flying the rates: set {name} to 1")


def _accel_max(name: str, v: float, params: Params, cfg: Any) -> Verdict:
    need = cfg.vehicle.body_rate_max_radps
    axis = "roll" if name.endswith("_R_MAX") else "pitch"
    limit = f"time to {need:g} rad/s (vehicle.body_rate_max_radps)"
    if v < 0:
        return Verdict(name, v, f"{v:g} cdeg/s^2", limit, Level.REFUSE, f"{name} is {v:g}, not a limit ArduPilot "
                       f"documents (0 or more cdeg/s^2)")
    v47 = any(params.get(n) is not None for n in SYSID_NAMES[1:])
    if v == 0 and not v47:
        return Verdict(name, v, "0 (no limit)", limit, Level.OK,
                       f"ArduPilot passes our {axis}-rate commands on without an acceleration limit")
    accel_degps2 = v / 100.0 if v > 0 else ACCEL_DEFAULT_47_DEGPS2
    ramp_s = need / math.radians(accel_degps2)
    shown = f"{v:g} cdeg/s^2" if v > 0 else f"0 ({ACCEL_DEFAULT_47_DEGPS2:g} deg/s^2 in ArduPilot 4.7)"
    return Verdict(name, v, shown, limit, Level.WARN,
                   f"ArduPilot slews our {axis}-rate commands at {accel_degps2:g} deg/s^2, so one takes {ramp_s:.2f} s "
                   f"to reach {need:g} rad/s from rest (raise {name}, up to 180000)")


LINK_STOP_SCRIPT = "ardupilot/scripts/gcs_link_stop.lua"
"""The on-vehicle stop this repository ships (docs/ardupilot.md): it stops the Copter when our setpoints stop."""
LINK_STOP_PREFIX = "GLS_"
LINK_STOP_INSTALL = (f"copy {LINK_STOP_SCRIPT} to the SD card's APM/scripts/, set SCR_ENABLE 1 and reboot "
                     f"(docs/ardupilot.md)")
LINK_STOP_MISSING = ("without it an uplink loss leaves the vehicle levelled but moving at the interception's speed "
                     "until the GCS failsafe (FS_GCS_TIMEOUT) lands it: in the fault campaign up to 6.7 m out of the "
                     "flight volume (docs/failsafe_timeouts.md)")


def _scr_enable(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    limit = f"1 (Lua), to run {LINK_STOP_SCRIPT}"
    m = _int(v)
    if m == 1:
        return Verdict(name, m, "1 (Lua)", limit, Level.OK, "Lua scripts run on the vehicle")
    return Verdict(name, v, repr(v) if m is None else str(m), limit, Level.WARN,
                   f"{name} is {v!r}, so the on-vehicle link stop ({LINK_STOP_SCRIPT}) cannot run: "
                   f"{LINK_STOP_MISSING}; {LINK_STOP_INSTALL}")


def _scr_enable_absent(names: str, params: Params, cfg: Any) -> Verdict:
    return Verdict(names, None, "(not reported)", f"1 (Lua), to run {LINK_STOP_SCRIPT}", Level.WARN,
                   f"the vehicle did not report {names} (firmware without Lua scripting?), so the on-vehicle link "
                   f"stop ({LINK_STOP_SCRIPT}) cannot run: {LINK_STOP_MISSING}")


def _link_stop_absent(names: str, params: Params, cfg: Any) -> Verdict:
    why = ("SCR_ENABLE is 1, but the script did not add its parameters: it is not in APM/scripts/, failed "
           "(its STATUSTEXT says why), or the vehicle was not rebooted since SCR_ENABLE was set"
           if _int(params.get("SCR_ENABLE")) == 1 else "the script is not running")
    return Verdict(names, None, "(not reported)", LINK_STOP_SCRIPT, Level.WARN,
                   f"the vehicle did not report {names}: {why}; {LINK_STOP_MISSING}; {LINK_STOP_INSTALL}")


def _link_stop_enable(name: str, v: Any, params: Params, cfg: Any) -> Verdict:
    limit = "1 (the script stops the vehicle)"
    if v >= 0.5:
        return Verdict(name, v, f"{v:g}", limit, Level.OK,
                       f"{LINK_STOP_SCRIPT} stops the vehicle when our setpoints stop for {LINK_STOP_PREFIX}TIMEOUT")
    return Verdict(name, v, f"{v:g}", limit, Level.WARN,
                   f"{name} is {v:g}: {LINK_STOP_SCRIPT} runs but never acts; {LINK_STOP_MISSING}; set {name} to 1")


def _link_stop_timeout(name: str, v: float, params: Params, cfg: Any) -> Verdict:
    lo, hi = cfg.preflight.offboard_loss_min_s, cfg.preflight.offboard_loss_max_s
    limit = f"{lo:g} .. {hi:g} s (preflight.offboard_loss_min_s .. max_s)"
    shown = f"{v:g} s"
    if _float32(v) < _float32(lo):
        return Verdict(name, v, shown, limit, Level.WARN,
                       f"{name} is {v:g} s, shorter than preflight.offboard_loss_min_s: a stall of the ground "
                       f"station that long stops the vehicle mid-interception (our next setpoint takes over again)")
    if _float32(v) > _float32(hi):
        return Verdict(name, v, shown, limit, Level.WARN,
                       f"{name} is {v:g} s: after an uplink loss the vehicle flies levelled at the interception's "
                       f"speed that long before the script stops it; set {name} to {hi:g} s")
    return Verdict(name, v, shown, limit, Level.OK,
                   "the script stops the vehicle this long after our last setpoint, on the vehicle")


CLIMB_STOP_ACCEL_MIN_CMPS2 = 500.0
"""WPNAV_ACCEL_Z [cm/s^2] (its documented maximum) below which a climb caught by an uplink loss overshoots: the fault
campaign with the link stop and the default 100 saw vehicles rise up to 0.8 m through the ceiling."""
CLIMB_EXAMPLE_MPS = 2.0


def _climb_stop_accel(name: str, v: float, params: Params, cfg: Any) -> Verdict:
    limit = f">= {CLIMB_STOP_ACCEL_MIN_CMPS2:g} cm/s^2"
    shown = f"{v:g} cm/s^2"
    if v <= 0.0:
        return Verdict(name, v, shown, limit, Level.REFUSE, f"{name} is {v:g}, not an acceleration ArduPilot can use")
    rise_m = CLIMB_EXAMPLE_MPS ** 2 / (2.0 * v * 0.01)
    if _float32(v) < _float32(CLIMB_STOP_ACCEL_MIN_CMPS2):
        return Verdict(name, v, shown, limit, Level.WARN,
                       f"{name} is {v:g} cm/s^2: after an uplink loss GUIDED_NOGPS's altitude controller (its limits "
                       f"set in ModeGuided::angle_control_start) stops a climb at only that, so a vehicle climbing at "
                       f"{CLIMB_EXAMPLE_MPS:g} m/s rises {rise_m:.1f} m more; in the fault campaign with the link stop "
                       f"and 100 cm/s^2 climbs went up to 0.8 m through the ceiling (docs/failsafe_timeouts.md): set "
                       f"{name} to {CLIMB_STOP_ACCEL_MIN_CMPS2:g}")
    return Verdict(name, v, shown, limit, Level.OK,
                   f"after an uplink loss a {CLIMB_EXAMPLE_MPS:g} m/s climb is stopped within {rise_m:.1f} m")


def _climb_stop_accel_absent(names: str, params: Params, cfg: Any) -> Verdict:
    return Verdict(names, None, "(not reported)", f">= {CLIMB_STOP_ACCEL_MIN_CMPS2:g} cm/s^2", Level.WARN,
                   f"the vehicle did not report {names}, so how fast it stops a climb after an uplink loss is unknown")


ARDUPILOT_RULES = RuleTable("ArduPilot Copter", (
    Rule(("GUID_OPTIONS",), _guid_options),
    Rule(("GUID_TIMEOUT",), _guid_timeout),
    Rule(("FS_GCS_ENABLE",), _fs_gcs_enable),
    Rule(("FS_GCS_TIMEOUT",), _fs_gcs_timeout),
    Rule(SYSID_NAMES, _gcs_sysid),
    Rule(("ATC_ANGLE_BOOST",), _angle_boost),
    Rule(("ATC_RATE_FF_ENAB",), _rate_ff),
    Rule(("ATC_ACCEL_R_MAX",), _accel_max),
    Rule(("ATC_ACCEL_P_MAX",), _accel_max),
    Rule(("SCR_ENABLE",), _scr_enable, _scr_enable_absent),
    Rule((LINK_STOP_PREFIX + "ENABLE",), _link_stop_enable, _link_stop_absent),
    Rule((LINK_STOP_PREFIX + "TIMEOUT",), _link_stop_timeout, _link_stop_absent),
    Rule(("WPNAV_ACCEL_Z",), _climb_stop_accel, _climb_stop_accel_absent),
))

TABLES: Mapping[str, RuleTable] = {"px4": PX4_RULES, "ardupilot": ARDUPILOT_RULES}
"""``AutopilotDialect.key`` -> its rule table."""
PARAMETERS = PX4_RULES.parameters
"""What the PX4 preflight reads, in the order it prints them."""


def rules_for(key: str) -> RuleTable:
    """The rule table of the autopilot a dialect key names; ValueError for one without a table."""
    try:
        return TABLES[key]
    except KeyError:
        raise ValueError(f"no preflight rules for autopilot {key!r} (known: {', '.join(TABLES)})") from None


def check_parameters(params: Params, config: Any, rules: RuleTable = PX4_RULES) -> tuple[Verdict, ...]:
    """Judge a rule table's parameters (name -> value as the vehicle reports it; missing or None = not
    reported) against a ``gcs.config.Config``. One verdict per rule, in the table's order."""
    out = []
    for rule in rules.rules:
        name = next((n for n in rule.names if params.get(n) is not None), None)
        if name is None:
            names = " / ".join(rule.names)
            if rule.absent is not None:
                out.append(rule.absent(names, params, config))
                continue
            out.append(Verdict(names, None, "(not reported)", "", Level.REFUSE,
                               f"the vehicle did not report {names}, so the flight cannot be checked"))
            continue
        v = params[name]
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            out.append(Verdict(name, v, repr(v), "", Level.REFUSE, f"{name} is {v!r}, not a finite number"))
        else:
            out.append(rule.judge(name, v, params, config))
    return tuple(out)


def refusal(verdicts: tuple[Verdict, ...]) -> str | None:
    """The one sentence that refuses the flight (the first refusing rule; None when the flight may go)."""
    refused = [v for v in verdicts if v.level is Level.REFUSE]
    if not refused:
        return None
    more = f" (and {len(refused) - 1} more problem{'s' if len(refused) > 2 else ''} above)" if len(refused) > 1 else ""
    return f"refusing to arm: {refused[0].reason}{more}."


def fixes(verdicts: tuple[Verdict, ...]) -> tuple[Verdict, ...]:
    """The refusals that ``gcs fly --set-params`` can lift by writing ``Verdict.fix``."""
    return tuple(v for v in verdicts if v.level is Level.REFUSE and v.fix is not None)


def table(verdicts: tuple[Verdict, ...]) -> str:
    """The parameters beside the config's limits, one line each."""
    rows = [("parameter", "vehicle", "config / rule", "verdict")]
    rows += [(v.name, v.shown, v.limit, v.level.name + ("" if v.level is Level.OK else ": " + v.reason))
             for v in verdicts]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"  {a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows)


__all__ = ["ARDUPILOT_RULES", "LINK_STOP_SCRIPT", "Level", "PARAMETERS", "PX4_RULES", "Rule", "RuleTable", "TABLES", "Verdict",
           "check_parameters", "fixes", "refusal", "rules_for", "table"]
