"""Which ball estimator each ball track of the marker tracker feeds (pure).

Several balls may be in flight at once (``ball_markers.max_balls``); each has its own
:class:`gcs.estimation.ball.BallEstimator`, a *slot*. A ball keeps its slot while the tracker keeps
it; a newly confirmed ball takes the lowest slot whose ball the tracker no longer keeps, so that
with one ball at a time every ball goes to slot 0, exactly as with a single estimator. Rigid-body
balls need none of this: the k-th body of ``natnet.ball_body`` is slot k.
"""

from __future__ import annotations

from typing import Sequence

__all__ = ["BallSlots"]


class BallSlots:
    """Tracker ball track id -> slot index, for ``slots`` estimators."""

    def __init__(self, slots: int) -> None:
        if slots < 1:
            raise ValueError(f"BallSlots needs at least one slot, got {slots}")
        self.tracks: list[int | None] = [None] * slots
        """The tracker's track id each slot holds (None: none yet)."""
        self.refused = 0
        """Confirmed balls that found no free slot (more kept by the tracker than there are slots)."""

    def assign(self, kept: Sequence[int], new: Sequence[int]) -> dict[int, int]:
        """Slots of the balls the tracker keeps after a frame (``kept``, its track ids) given the ones
        confirmed in it (``new``): {track id: slot}. A new ball takes the lowest slot not holding a
        kept ball (and counts as refused when there is none)."""
        live = set(kept)
        self.tracks = [None if tid is not None and tid in new else tid for tid in self.tracks]
        out = {tid: k for k, tid in enumerate(self.tracks) if tid is not None and tid in live}
        for tid in new:
            free = next((k for k, held in enumerate(self.tracks) if held is None or held not in live), None)
            if free is None:
                self.refused += 1
                continue
            self.tracks[free] = tid
            out[tid] = free
        return out
