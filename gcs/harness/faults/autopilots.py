"""What the fault judges read of the simulated autopilot, whichever autopilot the world flies.

The judges ask the same questions of PX4 and of ArduPilot Copter: does the vehicle fly our
setpoints now, how long after our setpoints stop does it stop flying the last one, is it in its
own landing mode, what is its mode called. Each autopilot answers from what it does, in one
:class:`AutopilotView`; :func:`view_of` picks the one of the flight's config (``sim.autopilot.kind``).

- PX4 (sim_bridge.autopilot): our setpoints are flown in Offboard; COM_OF_LOSS_T after the last one
  the offboard-loss failsafe takes the vehicle out of Offboard (COM_OBL_RC_ACT: Land, Hold, Return);
  it goes back to Offboard when setpoints return. Its landing modes: Land and Return.
- ArduPilot Copter (sim_bridge.ardupilot): our setpoints (body rates, attitude ignored) are flown in
  GUIDED/GUIDED_NOGPS as a rate-only angle target. GUID_TIMEOUT (at least 0.1 s) after the last one
  ModeGuided::angle_control_run levels the target and holds altitude, in the same mode and without a
  message: the target then carries a (level) attitude, which is what is read. The next setpoint makes
  it a rate target again. Our heartbeat gone for FS_GCS_TIMEOUT starts the GCS failsafe
  (FS_GCS_ENABLE: LAND, or RTL); its landing modes: LAND and RTL. Levelled, the vehicle keeps its
  horizontal speed until the GCS failsafe's LAND stops it: uplink losses mid-interception can depart
  whatever the judges say (docs/failsafe_timeouts.md). With the on-vehicle link stop
  (``sim.ardupilot.scr_enable`` 1: ardupilot/scripts/gcs_link_stop.lua) the script's own angle target
  takes over GLS_TIMEOUT after our last setpoint and leans the vehicle against its velocity until it
  stands still, in the same mode: also not our setpoints, so it reads as the same reaction, and our next
  setpoint takes over from it as from the levelled target.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from sim_bridge import ardupilot as ap_copter
from sim_bridge import faults as F
from sim_bridge.autopilot import Mode as Px4Mode
from sim_bridge.config import SitlConfig


@dataclass(frozen=True)
class AutopilotView:
    """The autopilot-neutral reading of one autopilot personality (the base reads nothing: subclass it)."""

    name: str
    setpoint_mode: str
    """The mode our setpoints are flown in, as a sentence's word (Offboard, GUIDED_NOGPS)."""

    def uplink_timeout_s(self, cfg: SitlConfig) -> float:
        """How long [s] after our last setpoint the autopilot stops flying it."""
        raise NotImplementedError

    def flies_setpoints(self, ap: Any) -> bool:
        """True while the autopilot flies the ground station's setpoints (not its own reaction)."""
        raise NotImplementedError

    def landing(self, ap: Any) -> bool:
        """True in the autopilot's own landing or return mode."""
        raise NotImplementedError

    def land_mode(self, ap: Any) -> bool:
        """True in the autopilot's land mode (the one a LAND command or a failsafe's Land selects)."""
        raise NotImplementedError

    def mode_name(self, ap: Any) -> str:
        return ap.mode.name

    def stated(self, reaction: F.Reaction) -> str:
        """The stated reaction as this autopilot carries it out (the catalogue states PX4's)."""
        return reaction.text


@dataclass(frozen=True)
class Px4View(AutopilotView):
    name: str = "PX4"
    setpoint_mode: str = "Offboard"

    def uplink_timeout_s(self, cfg: SitlConfig) -> float:
        return cfg.sim.autopilot.com_of_loss_t_s

    def flies_setpoints(self, ap: Any) -> bool:
        return ap.mode is Px4Mode.OFFBOARD

    def landing(self, ap: Any) -> bool:
        return ap.mode in (Px4Mode.LAND, Px4Mode.RETURN)

    def land_mode(self, ap: Any) -> bool:
        return ap.mode is Px4Mode.LAND


@dataclass(frozen=True)
class ArduCopterView(AutopilotView):
    name: str = "ArduPilot"
    setpoint_mode: str = "GUIDED_NOGPS"

    def uplink_timeout_s(self, cfg: SitlConfig) -> float:
        return max(cfg.sim.ardupilot.guid_timeout_s, ap_copter.GUIDED_TIMEOUT_MIN_S)

    def flies_setpoints(self, ap: Any) -> bool:
        g = ap.guided
        return ap.mode in ap_copter.GUIDED_MODES and g is not None and g.R_target is None

    def landing(self, ap: Any) -> bool:
        return ap.mode in (ap_copter.CopterMode.LAND, ap_copter.CopterMode.RTL)

    def land_mode(self, ap: Any) -> bool:
        return ap.mode is ap_copter.CopterMode.LAND

    def stated(self, reaction: F.Reaction) -> str:
        return ARDUPILOT_STATED.get(reaction.key, reaction.text)


ARDUPILOT_STATED = {
    F.VEHICLE_FAILSAFE_RETAKE.key:
        "the vehicle's guided timeout within GUID_TIMEOUT (sim.ardupilot.guid_timeout_s, at least 0.1 s): it levels "
        "and holds altitude in GUIDED_NOGPS without a message, keeping its horizontal speed (with the link-stop "
        "script, SCR_ENABLE 1: GLS_TIMEOUT after our last setpoint it leans against its velocity until it stands "
        "still, in the mode); a loss longer than "
        "FS_GCS_TIMEOUT also starts the GCS failsafe's LAND (checked at 3 Hz); our setpoints are flown again when they "
        "return (from LAND once our GUIDED_NOGPS request is taken); the flight resumes (or, if the vehicle touched "
        "down and disarmed first, a new flight starts)",
    F.VEHICLE_FAILSAFE_LANDS.key:
        "the vehicle's guided timeout within GUID_TIMEOUT levels it and holds altitude, drifting (with the "
        "link-stop script: stopped by it GLS_TIMEOUT after our last setpoint); FS_GCS_TIMEOUT "
        "without our heartbeat (checked at 3 Hz) the GCS failsafe (FS_GCS_ENABLE: Land) stops it (with a position: "
        "jerk-limited, at WPNAV_ACCEL) and lands it, and LAND disarms it; a new flight starts when the link is back",
    F.DENIED_IN_AIR.key: "refused by the vehicle (COMMAND_ACK FAILED: AP_Arming_Copter::disarm refuses the ground "
                         "station's disarm in the air unless forced); no mode change",
    F.OBEYED_UNSIGNED.key: "obeyed by the vehicle (ArduPilot without signing takes any system's setpoints in "
                           "GUIDED_NOGPS): each acts until our next setpoint; the flight rides through",
}
"""The stated reactions that ArduPilot carries out its own way (the others read as the catalogue says)."""


VIEWS: dict[str, AutopilotView] = {"px4": Px4View(), "ardupilot": ArduCopterView()}
"""The view of each autopilot personality, by ``sim.autopilot.kind``."""


def view_of(cfg: SitlConfig) -> AutopilotView:
    """The view of the autopilot the flight's simulator plays."""
    return VIEWS[cfg.sim.autopilot.kind]
