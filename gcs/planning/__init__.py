"""Planning: per-axis time-optimal maneuvers and the 3D interception plan (pure, no I/O)."""

from gcs.planning.axis import (AxisManeuver, intercept, intercept_batch, reachable_interval, to_rest,
                               to_rest_duration)

__all__ = ["AxisManeuver", "to_rest", "to_rest_duration", "reachable_interval", "intercept",
           "intercept_batch"]
