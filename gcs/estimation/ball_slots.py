"""Which ball estimator each ball track of the marker tracker feeds (pure).

Several balls may be in flight at once (``ball_markers.max_balls``); each has its own
:class:`gcs.estimation.ball.BallEstimator`, a *slot*. A ball keeps its slot while the tracker keeps
it; a newly confirmed ball takes the slot free the longest (see :meth:`BallSlots.assign`); with one
slot every ball goes to it, exactly as with a single estimator. Rigid-body
balls need none of this: the k-th body of ``natnet.ball_body`` is slot k.
"""

from __future__ import annotations

import math
from typing import Sequence

__all__ = ["BallSlots"]


class BallSlots:
    """Tracker ball track id -> slot index, for ``slots`` estimators."""

    def __init__(self, slots: int) -> None:
        if slots < 1:
            raise ValueError(f"BallSlots needs at least one slot, got {slots}")
        self.tracks: list[int | None] = [None] * slots
        """The tracker's track id each slot holds (None: none yet)."""
        self.free_since: list[float] = [-math.inf] * slots
        """When (in frames assigned) each slot's ball was last seen gone (-inf: never used; +inf: in use)."""
        self.frames = 0
        self.refused = 0
        """Confirmed balls that found no free slot (more kept by the tracker than there are slots)."""

    def assign(self, kept: Sequence[int], new: Sequence[int]) -> dict[int, int]:
        """Slots of the balls the tracker keeps after a frame (``kept``, its track ids) given the ones
        confirmed in it (``new``): {track id: slot}. A new ball takes the free slot free the longest
        (never used first, then the lowest): the slot of a ball that just ended keeps its lifecycle's
        wait for that ball to come to rest (a ball hit and knocked away) out of the next ball's way.
        One slot: every ball goes to it. A ball with no free slot is counted as refused."""
        self.frames += 1
        live = set(kept)
        for k, tid in enumerate(self.tracks):
            if tid is not None and (tid not in live or tid in new) and self.free_since[k] == math.inf:
                self.free_since[k] = self.frames
        self.tracks = [None if tid is not None and tid in new else tid for tid in self.tracks]
        out = {tid: k for k, tid in enumerate(self.tracks) if tid is not None and tid in live}
        for tid in new:
            free = [k for k, held in enumerate(self.tracks) if held is None or held not in live]
            if not free:
                self.refused += 1
                continue
            k = min(free, key=lambda q: (self.free_since[q], q))
            self.tracks[k] = tid
            self.free_since[k] = math.inf
            out[tid] = k
        return out
