"""Planning: per-axis time-optimal maneuvers and the 3D interception plan (pure, no I/O)."""

from gcs.planning.axis import (AxisManeuver, intercept, intercept_batch, reachable_interval, to_rest,
                               to_rest_duration)
from gcs.planning.limits import VehicleLimits, Volume
from gcs.planning.spatial import (AxisBounds, InterceptionPlan, PlanStatus, axis_bounds, max_body_rate,
                                  plan_continued, plan_interception, plan_nearest, plan_to_rest, plan_with_bounds,
                                  reach_screen, split_feasible, stopping_point, thrust_and_rates)
from gcs.planning.warm import warm_up
from gcs.planning.finish import (StopCheck, plan_arrival, plan_arrival_along, plan_interception_with_stop,
                                 simulate_stop, stop_after_interception)

__all__ = ["AxisManeuver", "to_rest", "to_rest_duration", "reachable_interval", "intercept",
           "intercept_batch", "VehicleLimits", "Volume", "AxisBounds", "InterceptionPlan", "PlanStatus",
           "axis_bounds", "max_body_rate", "plan_continued", "plan_interception", "plan_nearest", "plan_to_rest",
           "plan_with_bounds", "reach_screen", "split_feasible", "stopping_point", "thrust_and_rates", "warm_up"]
__all__ += ["StopCheck", "plan_arrival", "plan_arrival_along", "plan_interception_with_stop", "simulate_stop",
            "stop_after_interception"]
