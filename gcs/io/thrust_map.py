"""The one place thrust is scaled: mass-normalised thrust a [m/s^2] <-> MAVLink throttle 0..1.

The planner thinks in ``a`` (collective thrust divided by mass, m/s^2); PX4's
SET_ATTITUDE_TARGET wants a normalised thrust in [0, 1]. The shape of that map
is a vehicle property (config ``vehicle.thrust_map``):

- linear:    throttle = a / a_full          a = a_full * throttle
- quadratic: throttle = sqrt(a / a_full)    a = a_full * throttle^2
  (thrust ~ rotor speed^2 when the command sets rotor speed)

Requests outside [0, a_full] are clipped to the throttle range, never sent raw;
the caller learns that it happened from :meth:`ThrustMap.throttle_clipped`.
Non-finite input is a bug upstream and raises ValueError.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

KINDS = ("linear", "quadratic")


@dataclass(frozen=True)
class ThrustMap:
    """Map between mass-normalised thrust [m/s^2] and normalised throttle [0, 1].

    kind: "linear" or "quadratic"; a_full_mps2: thrust per mass at throttle 1.0 [m/s^2].
    """

    kind: str
    a_full_mps2: float

    def __post_init__(self) -> None:
        if self.kind not in KINDS:
            raise ValueError(f"ThrustMap.kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        a_full = self.a_full_mps2
        if isinstance(a_full, bool) or not isinstance(a_full, (int, float)) or not math.isfinite(a_full) \
                or a_full <= 0.0:
            raise ValueError(f"ThrustMap.a_full_mps2 (m/s^2) must be a finite number > 0, got {a_full!r}")
        object.__setattr__(self, "a_full_mps2", float(a_full))

    @classmethod
    def from_config(cls, thrust_map_config: Any) -> "ThrustMap":
        """From ``gcs.config.ThrustMapConfig`` (read by attribute: kind, a_full_mps2)."""
        return cls(kind=thrust_map_config.kind, a_full_mps2=thrust_map_config.a_full_mps2)

    # ------------------------------------------------------------------ a -> throttle

    def throttle_clipped(self, a_mps2: float) -> tuple[float, bool]:
        """(throttle in [0, 1], clipped?) for a requested thrust a [m/s^2].

        clipped is True when a < 0 or a > a_full_mps2, i.e. the vehicle will
        not produce what was asked."""
        a = _finite_scalar(a_mps2, "thrust a_mps2 (m/s^2)")
        clipped = a < 0.0 or a > self.a_full_mps2
        ratio = min(max(a / self.a_full_mps2, 0.0), 1.0)
        thr = ratio if self.kind == "linear" else math.sqrt(ratio)
        return thr, clipped

    def throttle(self, a_mps2: float) -> float:
        """Normalised throttle in [0, 1] for thrust a [m/s^2], clipped to the range."""
        return self.throttle_clipped(a_mps2)[0]

    # ------------------------------------------------------------------ throttle -> a

    def accel(self, throttle: float | np.ndarray) -> float | np.ndarray:
        """Mass-normalised thrust [m/s^2] produced by throttle in [0, 1] (scalar or array).

        Out-of-range or non-finite throttle raises ValueError: this direction
        reads telemetry or our own commands, where such a value is an error."""
        t = np.asarray(throttle, dtype=float)
        if not np.all(np.isfinite(t)):
            raise ValueError(f"throttle must be finite, got {throttle!r}")
        if np.any(t < 0.0) or np.any(t > 1.0):
            raise ValueError(f"throttle must lie in [0, 1], got {throttle!r}")
        a = self.a_full_mps2 * (t if self.kind == "linear" else t * t)
        return float(a) if a.ndim == 0 else a

    @property
    def a_max_mps2(self) -> float:
        """Largest thrust the map can command [m/s^2] (throttle 1.0)."""
        return self.a_full_mps2


def _finite_scalar(value: Any, name: str) -> float:
    if type(value) is float and math.isfinite(value):  # the per-tick case, without the ABC checks below
        return value
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    x = float(value)
    if not math.isfinite(x):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return x
