"""Which ball of a throw a controller's throw record belongs to (pure).

A throw of one ball takes every record detected in its window. A burst (several balls a throw) is
matched ball by ball: a record's track, where it was first seen (time and position), belongs to the
ball whose true path passed nearest that point then, among the balls released by then, unless
every ball was farther than MATCH_GATE_M: then it is no ball's (a track on a ball already knocked
by a hit, or bouncing off the floor, whose free path the truth does not follow); a record whose
track was never seen in a tick's output goes to the last ball released before its detection.
Results may come in any order (a later ball can land first): the balls are matched as a set.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np

RELEASE_SLACK_S = 1e-9
"""A ball released within this of a time counts as released by then (release times lie on the step grid)."""

MATCH_GATE_M = 0.5
"""A track first seen farther than this from every ball's true path then [m] is no ball's (first
sightings of a ball's own track lie within centimetres of its path: mocap noise and the estimate)."""

BY_ONLY_BALL, BY_TRACK, BY_TIME, NO_BALL = "only ball", "track", "time", "no ball near its track"


@dataclass(frozen=True)
class TrackSighting:
    """Where the controller first saw a throw's ball: its snapshot's sample time [s] and position [m]
    (arena frame, the controller's clock: in lockstep the world's)."""

    throw_id: int
    t_s: float
    position_m: tuple[float, float, float]


@dataclass(frozen=True)
class Match:
    """A record's ball: its place in the balls given (None: NO_BALL), how it was chosen, and for
    BY_TRACK and NO_BALL the distance from the sighting to the nearest ball's true position then [m]."""

    ball: int | None
    by: str
    distance_m: float | None = None


BallPosition = Callable[[dict, float], np.ndarray]
"""ball_position(result, t [s]) -> the ball's true position then [m] (from its release state)."""


def assign_records(records: Sequence, balls: Sequence[dict], sightings: Mapping[int, TrackSighting],
                   ball_position: BallPosition | None) -> list[Match]:
    """One Match per record (``throw_id``, ``detected_s``) among ``balls`` (simulator result dicts with
    ``release_time_s``, any order). Every record of a one-ball throw is that ball's; otherwise by the
    track's sighting and the true paths (``ball_position``; NO_BALL beyond MATCH_GATE_M), or by time
    without a sighting."""
    if not balls:
        raise ValueError("assign_records: no balls to assign records to")
    if len(balls) == 1:
        return [Match(0, BY_ONLY_BALL) for _ in records]
    releases = [float(b["release_time_s"]) for b in balls]
    out = []
    for rec in records:
        seen = sightings.get(rec.throw_id)
        if seen is not None and ball_position is not None:
            cands = _released_by(releases, seen.t_s) or _released_by(releases, rec.detected_s)
            if cands:
                p = np.asarray(seen.position_m, dtype=float)
                dist = [float(np.linalg.norm(ball_position(balls[i], seen.t_s) - p)) for i in cands]
                k = int(np.argmin(dist))
                near = dist[k] <= MATCH_GATE_M
                out.append(Match(cands[k] if near else None, BY_TRACK if near else NO_BALL, dist[k]))
                continue
        cands = _released_by(releases, rec.detected_s)
        # the latest released by the detection (the earliest ball if the record precedes every release)
        out.append(Match(max(cands, key=lambda i: releases[i]) if cands else int(np.argmin(releases)), BY_TIME))
    return out


def _released_by(releases: Sequence[float], t_s: float) -> list[int]:
    return [i for i, r in enumerate(releases) if math.isfinite(t_s) and r <= t_s + RELEASE_SLACK_S]
