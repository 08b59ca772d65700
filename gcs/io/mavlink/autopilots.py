"""The autopilots the link speaks, and the dialect that ``mavlink.autopilot`` names.

``px4`` and ``ardupilot`` fix the dialect; ``auto`` lets the vehicle's first HEARTBEAT choose by its
MAV_AUTOPILOT (12 PX4, 3 ArduPilot), and a vehicle naming neither is refused
(:meth:`gcs.io.mavlink.MavlinkLink.autopilot_problem`).
"""

from __future__ import annotations

from gcs.io.ardupilot import ARDUPILOT_COPTER
from gcs.io.px4 import PX4
from gcs.io.vehicle import AutoDialect, AutopilotDialect

DIALECTS: dict[str, AutopilotDialect] = {d.key: d for d in (PX4, ARDUPILOT_COPTER)}
"""``mavlink.autopilot`` value -> the dialect it fixes."""
AUTO = AutoDialect(tuple(DIALECTS.values()))
"""``mavlink.autopilot: auto``."""
CHOICES = ("auto", *DIALECTS)
"""The values ``mavlink.autopilot`` and ``gcs fly --autopilot`` take."""


def dialect_for(choice: str) -> AutopilotDialect | AutoDialect:
    """The dialect (or the automatic choice) that a ``mavlink.autopilot`` value names; ValueError else."""
    if choice == "auto":
        return AUTO
    try:
        return DIALECTS[choice]
    except KeyError:
        raise ValueError(f"autopilot must be one of {', '.join(CHOICES)}, got {choice!r}") from None


__all__ = ["AUTO", "CHOICES", "DIALECTS", "dialect_for"]
