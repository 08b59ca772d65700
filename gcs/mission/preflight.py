"""Preflight: do the autopilot's parameters allow this flight? Parameters in, verdicts out.

``gcs fly`` reads the parameters below from PX4 (``gcs.io.mavlink.read_parameters``)
and hands them here with the config. Nothing here does I/O. Each rule and
its reason (the README's preflight table is this list):

- COM_OF_LOSS_T [s] above ``preflight.offboard_loss_max_s``: refuse. When
  the ground station stops, PX4 keeps flying the last body-rate setpoint
  until this timeout; at interception rates a second of that is a crash.
- COM_OF_LOSS_T below ``preflight.offboard_loss_min_s``: refuse. A short
  stall of the ground station (a GC pause, a busy core) would trigger the
  failsafe; 0 makes offboard impossible.
- COM_OBL_RC_ACT (offboard-loss action): 4 Land and 5 Hold are fine (PX4
  flies them on the mocap position). 0-2 are stick modes (Position,
  Altitude, Stabilized): refuse when COM_RC_IN_MODE is 4 (sticks disabled:
  nobody can fly them), warn otherwise (a pilot must take over). 3 Return:
  warn (it climbs towards RTL_RETURN_ALT: check it against the ceiling).
  6 Terminate and 7 Disarm: warn (the vehicle falls). Other values: refuse.
- COM_RC_IN_MODE: 4 (no manual control) is fine; the other documented
  values 0-8 warn, a judgement call: PX4 then expects a transmitter, and
  losing one that was on at arming triggers NAV_RCL_ACT unless
  COM_RCL_EXCEPT exempts Offboard. Other values: refuse.
- EKF2_EV_CTRL (bitmask): bits 0 and 1 (horizontal and vertical position)
  must be set, else refuse: PX4's own estimate then ignores the mocap, and
  its failsafe modes (Land, Hold) have no position to fly on. Bit 3 (yaw)
  clear: warn (heading from the magnetometer, unreliable indoors).
  Values outside 0-15: refuse.
- MC_ROLLRATE_MAX, MC_PITCHRATE_MAX [deg/s] below
  ``vehicle.body_rate_max_radps``: refuse. They are the rate limits the
  airframe is set up for (gyro range, mixer saturation) and what PX4's own
  modes respect when they take over mid-manoeuvre; PX4 does not clamp
  offboard rate setpoints to them, so planning faster flies past the
  vehicle's own limit without any warning. Below COMMAND_RATE_FACTOR
  (1.5) times it: warn. Plans keep to the limit, but the attitude feedback
  on top of them is clamped only at 1.5x, and reaches it on a good share
  of interception ticks.
- A parameter the vehicle did not report: refuse. It is reported, never
  guessed.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Any, Mapping

from gcs.mission.controller import COMMAND_RATE_FACTOR

PARAMETERS = ("COM_OF_LOSS_T", "COM_OBL_RC_ACT", "COM_RC_IN_MODE", "EKF2_EV_CTRL", "MC_ROLLRATE_MAX",
              "MC_PITCHRATE_MAX")
"""What the preflight reads, in the order it prints them."""

OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return", 4: "Land", 5: "Hold",
               6: "Terminate", 7: "Disarm"}
RC_IN_MODES = {0: "RC only", 1: "MAVLink only", 2: "RC or MAVLink, fallback", 3: "RC or MAVLink, first",
               4: "no manual control", 5: "RC > MAVLink 1 > 2", 6: "MAVLink 1 > 2 > RC", 7: "RC > MAVLink 2 > 1",
               8: "MAVLink 2 > 1 > RC"}
RC_DISABLED = 4
EV_HPOS, EV_VPOS, EV_VEL, EV_YAW = 1, 2, 4, 8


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


def _int(value: Any) -> int | None:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or not float(value).is_integer():
        return None
    return int(value)


def _offboard_loss(v: float, cfg: Any) -> Verdict:
    p = cfg.preflight
    limit = f"{p.offboard_loss_min_s:g} .. {p.offboard_loss_max_s:g} s (preflight.offboard_loss_*)"
    shown = f"{v:g} s"
    if v > p.offboard_loss_max_s:
        return Verdict("COM_OF_LOSS_T", v, shown, limit, Level.REFUSE,
                       f"COM_OF_LOSS_T is {v:g} s, longer than preflight.offboard_loss_max_s = "
                       f"{p.offboard_loss_max_s:g} s: PX4 would fly the last body-rate setpoint that long after "
                       f"the ground station stops")
    if v < p.offboard_loss_min_s:
        return Verdict("COM_OF_LOSS_T", v, shown, limit, Level.REFUSE,
                       f"COM_OF_LOSS_T is {v:g} s, shorter than preflight.offboard_loss_min_s = "
                       f"{p.offboard_loss_min_s:g} s: a short stall of the ground station would trigger the failsafe")
    return Verdict("COM_OF_LOSS_T", v, shown, limit, Level.OK, "offboard loss is noticed in time")


def _enum(param: str, v: Any, names: Mapping[int, str], limit: str) -> tuple[int, str, str] | Verdict:
    """(value, its name, how it is shown), or the refusal of a value PX4 does not document."""
    m = _int(v)
    label = names.get(m) if m is not None else None
    if label is None:
        return Verdict(param, v, repr(v), limit, Level.REFUSE,
                       f"{param} is {v!r}, not a value PX4 documents ({min(names)}-{max(names)})")
    return m, label, f"{m} ({label})"


def _obl_action(v: Any, rc_mode: Any) -> Verdict:
    limit = "4 Land or 5 Hold"
    e = _enum("COM_OBL_RC_ACT", v, OBL_ACTIONS, limit)
    if isinstance(e, Verdict):
        return e
    a, name, shown = e
    if a in (4, 5):
        return Verdict("COM_OBL_RC_ACT", a, shown, limit, Level.OK, f"on offboard loss PX4 flies {name} itself")
    if a in (0, 1, 2):
        if _int(rc_mode) == RC_DISABLED:
            return Verdict("COM_OBL_RC_ACT", a, shown, limit, Level.REFUSE,
                           f"COM_OBL_RC_ACT is {a} ({name}), a stick mode, but COM_RC_IN_MODE is 4 (sticks "
                           f"disabled): after an offboard loss nobody could fly the vehicle")
        return Verdict("COM_OBL_RC_ACT", a, shown, limit, Level.WARN,
                       f"on offboard loss PX4 hands over to {name}: a pilot must be on the sticks")
    if a == 3:
        return Verdict("COM_OBL_RC_ACT", a, shown, limit, Level.WARN,
                       "on offboard loss PX4 returns, climbing towards RTL_RETURN_ALT: check it against the ceiling")
    return Verdict("COM_OBL_RC_ACT", a, shown, limit, Level.WARN,
                   f"on offboard loss PX4 will {name.lower()}: the motors stop and the vehicle falls")


def _rc_in_mode(v: Any) -> Verdict:
    limit = "4 when flying without RC"
    e = _enum("COM_RC_IN_MODE", v, RC_IN_MODES, limit)
    if isinstance(e, Verdict):
        return e
    m, _, shown = e
    if m == RC_DISABLED:
        return Verdict("COM_RC_IN_MODE", m, shown, limit, Level.OK, "no stick input is expected")
    return Verdict("COM_RC_IN_MODE", m, shown, limit, Level.WARN,
                   "PX4 expects a transmitter: keep it on, or set COM_RCL_EXCEPT bit 2 (Offboard), since losing "
                   "it mid-flight triggers NAV_RCL_ACT")


def _ev_ctrl(v: Any) -> Verdict:
    m = _int(v)
    shown = repr(v) if m is None else f"{m} (" + (" + ".join(
        n for b, n in ((EV_HPOS, "hpos"), (EV_VPOS, "vpos"), (EV_VEL, "vel"), (EV_YAW, "yaw")) if m & b) or "none") + ")"
    limit = "bits 0, 1 (positions), 3 (yaw)"
    if m is None or not 0 <= m <= 15:
        return Verdict("EKF2_EV_CTRL", v, shown, limit, Level.REFUSE,
                       f"EKF2_EV_CTRL is {v!r}, not a bitmask PX4 documents (0-15)")
    if (m & (EV_HPOS | EV_VPOS)) != (EV_HPOS | EV_VPOS):
        return Verdict("EKF2_EV_CTRL", m, shown, limit, Level.REFUSE,
                       f"EKF2_EV_CTRL is {m}: PX4 does not fuse the mocap position (bits 0 and 1), so its own "
                       f"failsafe modes would have no position to fly on")
    if not m & EV_YAW:
        return Verdict("EKF2_EV_CTRL", m, shown, limit, Level.WARN,
                       "PX4 takes its heading from the magnetometer, not the mocap (bit 3)")
    return Verdict("EKF2_EV_CTRL", m, shown, limit, Level.OK, "PX4 fuses the mocap pose")


def _rate_max(name: str, v: float, cfg: Any) -> Verdict:
    need = cfg.vehicle.body_rate_max_radps
    have = math.radians(v)
    shown = f"{v:g} deg/s ({have:.2f} rad/s)"
    limit = f">= {need:g} rad/s ({math.degrees(need):.0f} deg/s, vehicle.body_rate_max_radps)"
    if have < need:
        return Verdict(name, v, shown, limit, Level.REFUSE,
                       f"{name} is {v:g} deg/s ({have:.2f} rad/s), below vehicle.body_rate_max_radps = {need:g} "
                       f"rad/s: the planner would command rates the vehicle is not set up for")
    peak = COMMAND_RATE_FACTOR * need
    if have < peak:
        return Verdict(name, v, shown, limit, Level.WARN,
                       f"{name} is {v:g} deg/s ({have:.2f} rad/s): plans keep to {need:g} rad/s, but with the "
                       f"attitude feedback the commands reach {peak:g} rad/s ({COMMAND_RATE_FACTOR:g}x)")
    return Verdict(name, v, shown, limit, Level.OK,
                   f"the planner stays within the vehicle's rate limit, and so do commands ({peak:g} rad/s at most)")


def check_parameters(params: Mapping[str, int | float | None], config: Any) -> tuple[Verdict, ...]:
    """Judge PARAMETERS (name -> value as the vehicle reports it; missing or None = not reported)
    against a ``gcs.config.Config``. One verdict per parameter, in PARAMETERS order."""
    out = []
    for name in PARAMETERS:
        v = params.get(name)
        if v is None:
            out.append(Verdict(name, None, "(not reported)", "", Level.REFUSE,
                               f"the vehicle did not report {name}, so the flight cannot be checked"))
        elif isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
            out.append(Verdict(name, v, repr(v), "", Level.REFUSE, f"{name} is {v!r}, not a finite number"))
        elif name == "COM_OF_LOSS_T":
            out.append(_offboard_loss(float(v), config))
        elif name == "COM_OBL_RC_ACT":
            out.append(_obl_action(v, params.get("COM_RC_IN_MODE")))
        elif name == "COM_RC_IN_MODE":
            out.append(_rc_in_mode(v))
        elif name == "EKF2_EV_CTRL":
            out.append(_ev_ctrl(v))
        else:
            out.append(_rate_max(name, float(v), config))
    return tuple(out)


def refusal(verdicts: tuple[Verdict, ...]) -> str | None:
    """The one sentence that refuses the flight (the first refusing rule; None when the flight may go)."""
    refused = [v for v in verdicts if v.level is Level.REFUSE]
    if not refused:
        return None
    more = f" (and {len(refused) - 1} more problem{'s' if len(refused) > 2 else ''} above)" if len(refused) > 1 else ""
    return f"refusing to arm: {refused[0].reason}{more}."


def table(verdicts: tuple[Verdict, ...]) -> str:
    """The parameters beside the config's limits, one line each."""
    rows = [("parameter", "vehicle", "config / rule", "verdict")]
    rows += [(v.name, v.shown, v.limit, v.level.name + ("" if v.level is Level.OK else ": " + v.reason))
             for v in verdicts]
    w = [max(len(r[i]) for r in rows) for i in range(3)]
    return "\n".join(f"  {a:<{w[0]}}  {b:<{w[1]}}  {c:<{w[2]}}  {d}" for a, b, c, d in rows)
