"""Vehicle limits and the flight volume: the planner's view of the vehicle and arena."""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import Any

import numpy as np


DEFAULT_CZ_MARGIN = 0.1
"""The planner's c_z slack by default: a plan's c_z lies this fraction of the rest of its range above its
lowest feasible value (paper V-C step 1; ``mission.cz_margin``)."""


def _finite_pos(name: str, x: float) -> float:
    x = float(x)
    if not math.isfinite(x) or x <= 0.0:
        raise ValueError(f"{name} must be finite and > 0, got {x!r}")
    return x


@dataclass(frozen=True)
class VehicleLimits:
    """Limits of the quadrocopter (paper eq. 1 and Section III).

    a_min, a_max: mass-normalised collective thrust bounds [m/s^2];
    j_max: per-axis jerk bound (x, y, z) [m/s^3];
    omega_max: roll/pitch body-rate limit [rad/s];
    g: gravity [m/s^2];
    tilt_max: largest angle between thrust axis and vertical the plan may use
    [rad] (None = only the thrust bounds limit it; see spatial.axis_bounds);
    cz_margin: the planner's c_z slack in [0, 1) (a design choice, not the vehicle's: carried with the
    limits because every plan reads both; :data:`DEFAULT_CZ_MARGIN`).
    """

    a_min: float
    a_max: float
    j_max: tuple[float, float, float]
    omega_max: float
    g: float = 9.81
    tilt_max: float | None = None
    cz_margin: float = DEFAULT_CZ_MARGIN

    def __post_init__(self) -> None:
        _finite_pos("a_min", self.a_min)
        _finite_pos("a_max", self.a_max)
        _finite_pos("omega_max", self.omega_max)
        _finite_pos("g", self.g)
        j = tuple(float(x) for x in self.j_max)
        if len(j) != 3:
            raise ValueError(f"j_max must have 3 elements (x, y, z), got {self.j_max!r}")
        for x in j:
            _finite_pos("j_max", x)
        object.__setattr__(self, "j_max", j)
        if not self.a_min < self.g < self.a_max:
            raise ValueError(f"need a_min < g < a_max, got a_min={self.a_min}, g={self.g}, a_max={self.a_max}")
        if self.tilt_max is not None:
            t = float(self.tilt_max)
            if not (math.isfinite(t) and 0.0 < t < math.pi / 2):
                raise ValueError(f"tilt_max must be in (0, pi/2) rad, got {self.tilt_max!r}")
        c = float(self.cz_margin)
        if not (math.isfinite(c) and 0.0 <= c < 1.0):
            raise ValueError(f"cz_margin must be in [0, 1), got {self.cz_margin!r}")
        object.__setattr__(self, "cz_margin", c)

    @classmethod
    def from_config(cls, vehicle_cfg: Any, cz_margin: float = DEFAULT_CZ_MARGIN) -> "VehicleLimits":
        """From a ``gcs.config.VehicleConfig`` (and the mission's ``cz_margin``)."""
        return cls(a_min=vehicle_cfg.a_min_mps2, a_max=vehicle_cfg.a_max_mps2,
                   j_max=tuple(vehicle_cfg.jerk_max_mps3), omega_max=vehicle_cfg.body_rate_max_radps,
                   g=vehicle_cfg.g_mps2, tilt_max=math.radians(vehicle_cfg.tilt_max_deg), cz_margin=cz_margin)

    @functools.cached_property
    def reach_box(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(lo, hi, jerk) per axis (3 each): the largest acceleration bounds any effort split gives an axis
        (lateral +-sqrt(a_max^2 - g^2), vertical a_min - g .. a_max - g [m/s^2]) and the jerk bounds
        [m/s^3], as the compiled reach screens read them (``gcs.planning.reach_screen``, the chain's
        margins); made once, never written (left writable: the kernels are typed by writability)."""
        lateral = math.sqrt(max(self.a_max ** 2 - self.g ** 2, 0.0))
        return (np.array([-lateral, -lateral, self.a_min - self.g]), np.array([lateral, lateral, self.a_max - self.g]),
                np.array(self.j_max, dtype=np.float64))

    @functools.cached_property
    def as_array(self) -> np.ndarray:
        """(a_min, a_max, g, tan(tilt_max) or 0 for none, omega_max, jx, jy, jz, cz_margin): the limits as
        the compiled search reads them (:func:`gcs.planning.search.plan_search`); made once, never written."""
        tan_tilt = math.tan(self.tilt_max) if self.tilt_max is not None else 0.0
        return np.array([self.a_min, self.a_max, self.g, tan_tilt, self.omega_max, *self.j_max, self.cz_margin])

    def scaled_jerk(self, factor: float) -> "VehicleLimits":
        """Jerk bounds lowered for body-rate replanning: x and y by ``factor``, z by ``sqrt(factor)``.

        Body rates come mostly from lateral jerk while the thrust axis is near
        vertical (|omega| = |f x j| / |f|^2), so x and y give up more; every
        bound still goes to zero with the factor, which is what guarantees a
        feasible plan in the end (paper Section III).
        """
        jx, jy, jz = self.j_max
        return VehicleLimits(self.a_min, self.a_max, (factor * jx, factor * jy, math.sqrt(factor) * jz),
                             self.omega_max, self.g, self.tilt_max, self.cz_margin)


@dataclass(frozen=True)
class Volume:
    """Axis-aligned box [m] in the arena frame that the whole maneuver must stay in."""

    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    def __post_init__(self) -> None:
        lo = tuple(float(x) for x in self.lo)
        hi = tuple(float(x) for x in self.hi)
        if len(lo) != 3 or len(hi) != 3:
            raise ValueError("Volume lo and hi must have 3 elements")
        for i in range(3):
            if not (math.isfinite(lo[i]) and math.isfinite(hi[i]) and lo[i] < hi[i]):
                raise ValueError(f"Volume needs finite lo[{i}] < hi[{i}], got {lo[i]}, {hi[i]}")
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)

    @functools.cached_property
    def as_array(self) -> np.ndarray:
        """(1, lo x3, hi x3): the volume as the compiled search reads it (made once, never written)."""
        return np.array([1.0, *self.lo, *self.hi])

    @classmethod
    def from_config(cls, arena_cfg: Any) -> "Volume":
        return cls(tuple(arena_cfg.volume_min_m), tuple(arena_cfg.volume_max_m))

    def contains(self, p: Any, margin: float = 0.0) -> bool:
        p = np.asarray(p, dtype=float)
        return bool(np.all(p >= np.asarray(self.lo) - margin) and np.all(p <= np.asarray(self.hi) + margin))

    def shrunk(self, margin_m: float) -> "Volume":
        """This box with every face moved ``margin_m`` [m] inwards (a ValueError if nothing is left)."""
        margin_m = float(margin_m)
        if not (math.isfinite(margin_m) and margin_m >= 0.0):
            raise ValueError(f"Volume margin must be finite and >= 0, got {margin_m}")
        return Volume(tuple(x + margin_m for x in self.lo), tuple(x - margin_m for x in self.hi))

    def grown_to(self, p: Any) -> "Volume":
        """The smallest box holding this one and the point ``p`` [m] (itself when ``p`` is inside):
        a maneuver that starts outside may not go farther out than where it starts."""
        x, y, z = (float(c) for c in p)
        if not all(math.isfinite(c) for c in (x, y, z)):
            raise ValueError(f"Volume.grown_to needs a finite point, got {(x, y, z)}")
        lo, hi = self.lo, self.hi
        if lo[0] <= x <= hi[0] and lo[1] <= y <= hi[1] and lo[2] <= z <= hi[2]:
            return self
        return Volume((min(lo[0], x), min(lo[1], y), min(lo[2], z)), (max(hi[0], x), max(hi[1], y), max(hi[2], z)))
