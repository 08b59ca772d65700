"""Where a lockstep tick's time goes: named methods of the loop's collaborators, timed in place.

For the benchmarks (benchmarks/latency.py, benchmarks/detection_ticks.py), never for a flight that
reports figures: each wrapped call costs a few microseconds of its own.
"""

from __future__ import annotations

import time
from typing import Any, Callable, Sequence


class PartTimes:
    """Wall and thread-CPU time [s] spent in each named part since :meth:`clear`; a part called inside
    another counts in the innermost one only (its time is taken off the outer part's)."""

    def __init__(self) -> None:
        self.wall: dict[str, float] = {}
        self.cpu: dict[str, float] = {}
        self._stack: list[str] = []

    def wrap(self, parts: Sequence[tuple[str, Any, str]]) -> None:
        """Replace each ``obj.attr`` of the (name, obj, attr) ``parts`` by a timed version of itself."""
        for name, obj, attr in parts:
            setattr(obj, attr, self._timed(name, getattr(obj, attr)))

    def clear(self) -> None:
        self.wall.clear()
        self.cpu.clear()

    def _timed(self, name: str, fn: Callable) -> Callable:
        stack, wall, cpu = self._stack, self.wall, self.cpu

        def wrapper(*args, **kwargs):
            outer = stack[-1] if stack else None
            stack.append(name)
            w0, c0 = time.perf_counter(), time.thread_time()
            try:
                return fn(*args, **kwargs)
            finally:
                dw, dc = time.perf_counter() - w0, time.thread_time() - c0
                stack.pop()
                wall[name] = wall.get(name, 0.0) + dw
                cpu[name] = cpu.get(name, 0.0) + dc
                if outer is not None:
                    wall[outer] = wall.get(outer, 0.0) - dw
                    cpu[outer] = cpu.get(outer, 0.0) - dc
        return wrapper
