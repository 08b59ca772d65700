"""Why a plan is (not) flyable: defined once, for the Python side and the compiled search kernels.

Each status has its text (the enum's value, what plans and logs say) and its code, the plain int
the numba kernels of :mod:`gcs.planning.search` return in their output vector (a kernel can return
no enum). The search module takes its codes from here, and :data:`STATUS_BY_CODE` turns a code back
into its status.
"""

from __future__ import annotations

import enum


class PlanStatus(enum.Enum):
    """Why a plan is (not) flyable. ``value``: its text; ``code``: the search kernels' int for it."""

    OK = "ok", 0
    Z_UNREACHABLE = "z unreachable at t_hat", 1
    XY_UNREACHABLE = "x/y unreachable at t_hat", 2
    Z_LEAVES_VOLUME = "z maneuver leaves the volume", 3
    XY_LEAVES_VOLUME = "x/y maneuver leaves the volume", 4
    BODY_RATES = "body rates above the limit even with reduced jerk", 5

    code: int

    def __new__(cls, text: str, code: int) -> PlanStatus:
        member = object.__new__(cls)
        member._value_ = text
        member.code = code
        return member


STATUS_BY_CODE: tuple[PlanStatus, ...] = tuple(sorted(PlanStatus, key=lambda s: s.code))
"""The status of each search code, indexed by the code (the codes are 0, 1, ... in order)."""
if [s.code for s in STATUS_BY_CODE] != list(range(len(STATUS_BY_CODE))):
    raise ValueError("PlanStatus codes must be 0, 1, ..., n-1 (STATUS_BY_CODE is indexed by them)")
