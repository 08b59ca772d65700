"""The loop's clock: host time in, a time that never steps out.

Every belief the GCS keeps (the vehicle and ball tracks, heartbeat age,
setpoint stream, interception time) is stamped with the tick time. If the
host clock steps (an NTP correction, a virtual clock set by hand, a
suspended machine), those stamps would jump with it: a step back puts every
track in the future, a big step forward makes every track stale at once.
:class:`LoopClock` turns such a step into one nominal tick and says so; the
caller logs it. Small forward gaps are kept as they are: they are stalls,
and a stall's time really passed (the vehicle moved on).
"""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass(frozen=True)
class ClockStep:
    """A step of the host clock the loop clock absorbed."""

    host_s: float
    """Host time of the tick that saw it [s]."""
    step_s: float
    """How far the host clock moved between two ticks (negative: backwards) [s]."""


class LoopClock:
    """Maps host time to loop time, absorbing steps (see the module docstring).

    A tick whose host time is earlier than the last one's, or later by more than
    ``max_gap_s``, advances the loop clock by ``period_s`` only.
    """

    def __init__(self, period_s: float, max_gap_s: float) -> None:
        if not (math.isfinite(period_s) and period_s > 0):
            raise ValueError(f"LoopClock: period_s must be finite and > 0 s, got {period_s!r}")
        if not (math.isfinite(max_gap_s) and max_gap_s > period_s):
            raise ValueError(f"LoopClock: max_gap_s must be finite and above period_s, got {max_gap_s!r}")
        self.period_s = float(period_s)
        self.max_gap_s = float(max_gap_s)
        self.offset_s = 0.0
        """Loop time minus host time [s] (sum of the absorbed steps)."""
        self.steps = 0
        self._last_host: float | None = None

    def __call__(self, host_s: float) -> tuple[float, ClockStep | None]:
        """(loop time, the step absorbed at this tick or None)."""
        host_s = float(host_s)
        if not math.isfinite(host_s):
            raise ValueError(f"LoopClock: host time must be finite, got {host_s!r}")
        step = None
        last = self._last_host
        if last is not None:
            gap = host_s - last
            if gap < 0.0 or gap > self.max_gap_s:
                self.offset_s += self.period_s - gap
                self.steps += 1
                step = ClockStep(host_s, gap)
        self._last_host = host_s
        return host_s + self.offset_s, step
