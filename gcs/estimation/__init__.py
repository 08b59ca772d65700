"""gcs/estimation: ball (position, velocity, drag) and vehicle (velocity, acceleration) estimators.

Pure cores: no I/O, no clock; times are arguments on the host clock.
"""

from gcs.estimation.ball import BallEstimator, BallState, UpdateResult, UpdateStatus
from gcs.estimation.vehicle import PoseResult, PoseStatus, VehicleEstimator, VehicleState

__all__ = ["BallEstimator", "BallState", "UpdateResult", "UpdateStatus",
           "VehicleEstimator", "VehicleState", "PoseResult", "PoseStatus"]
