"""Find the thrown ball among unlabeled motion-capture markers (DESIGN sections 5, 7, 11).

Motive streams a taped ball as one UNLABELED marker, in the same list as static
reflections, the thrower's hand and ghosts that live 1-3 frames; unlabeled ids
change when a marker is lost and found, so this tracker never looks at ids. It
keeps candidate tracks of its own, associates each frame's markers to them by
time-aware prediction, and judges a track a ball only on ballistic consistency:
a least-squares quadratic over its recent samples whose acceleration is gravity
(plus at most a drag-like deceleration along the velocity), whose residual is
the mocap noise and whose speed is that of a throw.

Pure: no I/O, no clock, no logging; every time is the frame's ``t_s`` (the
exposure time on the local clock) passed to :meth:`MarkerTracker.update`, so a
delivery stall (frames held, then delivered at once with their true stamps)
changes nothing here, and nothing expires between frames. What changed is
returned as ``events`` (one log line each).

Statistics of the confirmation (why the window is as long as it is): with a
per-axis noise sigma and n samples spaced h, the fitted acceleration has a
per-axis standard deviation

    sigma_a = 2 sigma / h^2 * sqrt(180 / (n (n^2 - 1) (n^2 - 4)))

(1 mm, 200 Hz: 8 samples 5.5 m/s^2, 12 samples 2.3, 16 samples 1.1). A marker
moving at constant velocity differs from a ball by g = 9.81 m/s^2, so a window
can only be judged once ``accel_sigmas * sigma_a <= accel_judge_max_mps2``; the
tracker uses the SHORTEST recent window that can be judged (at least
``min_frames`` frames spanning ``min_span_s``), so the latency of a
confirmation is set by the noise and the frame rate, not by a fixed count, and
samples from before the release (the wind-up) drop out of it as soon as possible.
"""

from __future__ import annotations

import math
from collections import deque
from itertools import islice
from dataclasses import dataclass, fields

import numpy as np

__all__ = ["BallTrackUpdate", "MarkerTracker", "MarkerTrackerParams", "TrackerUpdate", "accel_sigma_uniform"]


def accel_sigma_uniform(noise_std_m: float, n: int, span_s: float) -> float:
    """Per-axis std [m/s^2] of the acceleration of a quadratic LSQ fit to n evenly spaced samples over span_s."""
    if n < 3 or span_s <= 0.0:
        return math.inf
    h = span_s / (n - 1)
    return 2.0 * noise_std_m / (h * h) * math.sqrt(180.0 / (n * (n * n - 1.0) * (n * n - 4.0)))


@dataclass(frozen=True)
class MarkerTrackerParams:
    """Association gates, ballistic bounds and expiries. SI units, stated in each name.

    Association: a candidate predicts its position at the frame time (constant
    velocity while unconfirmed, gravity and ``drag_prior_per_m`` once it is the
    ball) and accepts the nearest marker within
    ``min(gate_max_m, gate_m + gate_speed_mps * dt + 0.5 * accel * dt^2)``,
    dt the time since it was last seen, accel ``gate_accel_mps2`` (unconfirmed)
    or ``gate_ballistic_accel_mps2`` (the ball): a gap of 150 ms still associates.
    """

    gate_m: float = 0.03
    """base gate [m]: prediction error of one frame (hand accelerations up to ~50 m/s^2 at 100 Hz,
    1 mm noise) with room to spare, yet smaller than ball-to-hand spacing a few frames after release"""
    gate_speed_mps: float = 0.5
    """gate growth per second unseen [m/s]: the velocity error of the prediction"""
    gate_accel_mps2: float = 40.0
    """unconfirmed candidates: acceleration the constant-velocity prediction ignores [m/s^2] (a hand)"""
    gate_ballistic_accel_mps2: float = 8.0
    """the ball: acceleration the gravity + drag-prior prediction may miss [m/s^2] (drag k up to
    ``drag_max_per_m`` at 6 m/s gives ~10 m/s^2, half of it is the prior)"""
    gate_max_m: float = 0.3
    """the gate never grows beyond this [m]"""
    init_speed_max_mps: float = 15.0
    """a track with one sample has no velocity: its gate grows with this speed [m/s] instead (a ball that
    appears already in flight moves 4-8 cm a frame at 100-200 Hz); faster releases start a new track each frame"""
    noise_std_m: float = 0.001
    """per-axis mocap noise sigma [m] the statistical bounds are computed with"""
    min_frames: int = 8
    """a window has at least this many samples before it is judged (ghosts of 1-3 frames never reach it)"""
    min_span_s: float = 0.03
    """and spans at least this [s]"""
    max_fit_frames: int = 48
    """the judged window has at most this many samples (work bound; 360 Hz needs ~25 at 1 mm)"""
    accel_tol_mps2: float = 1.5
    """model tolerance of the fitted acceleration beyond the statistics [m/s^2]: g and drag model errors"""
    accel_sigmas: float = 3.5
    """statistical allowance, in per-axis sigmas of the fitted acceleration (from noise_std_m and the times)"""
    accel_judge_max_mps2: float = 3.0
    """a window is judged only when accel_sigmas * sigma_a <= this [m/s^2]: the bound then is at most
    accel_tol + this = 4.5 m/s^2, which leaves >= 2 m/s^2 + 4 sigma_a to a walking person's marker
    (9.81 m/s^2 from gravity, less a head bob of ~3 m/s^2) or the middle of an arm wave; 4.0 let a
    walker through once in 10 simulated minutes (1 mm noise, 200 Hz)"""
    drag_max_per_m: float = 0.3
    """a deceleration along -v of up to drag_max_per_m * |v|^2 [1/m] is allowed besides gravity (drag)"""
    drag_prior_per_m: float = 0.1
    """drag k [1/m] in the ball's prediction (gating only)"""
    residual_max_sigmas: float = 2.0
    """RMS per-axis residual of the quadratic fit <= this * noise_std_m (jerk: a hand, an arm wave, a hit)"""
    min_speed_mps: float = 2.5
    """a throw is faster [m/s] at the end of the judged window (50-100 ms after the release a 4 m/s throw
    still has >= 3 m/s): rejects static strays, a slow hand, a walker; 1.5 let hand waves of 1.6 m/s
    through (10 simulated minutes, 1 mm noise)"""
    max_speed_mps: float = 40.0
    """no throw is faster [m/s]: a mis-association across the arena"""
    static_speed_mps: float = 0.2
    """below this [m/s] a candidate is counted as static (diagnostics only)"""
    expiry_s: float = 0.2
    """a candidate with >= min_frames samples, unseen this long [s], is dropped"""
    young_expiry_s: float = 0.05
    """a candidate with fewer samples (a ghost, a flood of bad markers) is dropped after this [s]"""
    ball_expiry_s: float = 0.25
    """the ball, unseen this long [s], is lost (an occlusion up to ~0.2 s is bridged by prediction)"""
    backlog_fraction: float = 0.5
    """on confirmation the newest this fraction of the judged window (at least 4 samples) is handed over:
    its oldest samples may still be the last of a wind-up, ballistic within the noise but a few mm off"""
    end_frames: int = 3
    """this many judged windows in a row that are not ballistic end the ball (a hit, a catch, a landing)"""
    landed_height_m: float = 0.1
    """the ball below this height [m] and slower than stop_speed_mps has landed"""
    stop_speed_mps: float = 0.5
    """[m/s], see landed_height_m"""
    max_markers: int = 256
    """markers used per frame (work bound); the rest are counted as dropped"""
    max_candidates: int = 64
    """live candidate tracks at most (work bound); markers beyond start no track"""
    max_abs_position_m: float = 1e4
    """a coordinate beyond this [m] is bad input (dropped)"""
    max_balls: int = 1
    """balls kept in flight at once: a further track judged ballistic while fewer are kept becomes a ball of
    its own (several balls thrown one after the other); at the bound the rule of one ball holds (a ball
    seen in that frame is kept, one only coasting is superseded)"""
    duplicate_m: float = 0.3
    """with several balls: a ballistic track within this [m] of a kept ball's prediction is that ball's
    double (a ghost riding along), not a ball of its own; it stays a candidate"""

    def __post_init__(self) -> None:
        positive = ("backlog_fraction", "gate_m", "gate_max_m", "noise_std_m", "min_span_s", "accel_sigmas", "accel_judge_max_mps2",
                    "residual_max_sigmas", "min_speed_mps", "max_speed_mps", "expiry_s", "young_expiry_s",
                    "ball_expiry_s", "stop_speed_mps", "max_abs_position_m", "duplicate_m")
        non_negative = ("gate_speed_mps", "init_speed_max_mps", "gate_accel_mps2", "gate_ballistic_accel_mps2", "accel_tol_mps2",
                        "drag_max_per_m", "drag_prior_per_m", "static_speed_mps")
        counts = {"min_frames": 4, "max_fit_frames": 4, "end_frames": 1, "max_markers": 1, "max_candidates": 1,
                  "max_balls": 1}
        for f in fields(self):
            v = getattr(self, f.name)
            if f.name in counts:
                if isinstance(v, bool) or not isinstance(v, int) or v < counts[f.name]:
                    raise ValueError(f"MarkerTrackerParams.{f.name} must be an integer >= {counts[f.name]}, got {v!r}")
                continue
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"MarkerTrackerParams.{f.name} must be a finite number, got {v!r}")
            if f.name in positive and v <= 0:
                raise ValueError(f"MarkerTrackerParams.{f.name} must be > 0, got {v!r}")
            if f.name in non_negative and v < 0:
                raise ValueError(f"MarkerTrackerParams.{f.name} must be >= 0, got {v!r}")
        if self.backlog_fraction > 1.0:
            raise ValueError(f"MarkerTrackerParams.backlog_fraction must be in (0, 1], got {self.backlog_fraction!r}")
        if self.max_fit_frames < self.min_frames:
            raise ValueError(f"MarkerTrackerParams.max_fit_frames ({self.max_fit_frames}) must be >= min_frames "
                             f"({self.min_frames})")
        if self.gate_max_m < self.gate_m:
            raise ValueError(f"MarkerTrackerParams.gate_max_m ({self.gate_max_m} m) must be >= gate_m ({self.gate_m} m)")
        if self.max_speed_mps <= self.min_speed_mps:
            raise ValueError(f"MarkerTrackerParams.max_speed_mps ({self.max_speed_mps} m/s) must be > min_speed_mps "
                             f"({self.min_speed_mps} m/s)")


@dataclass(frozen=True, eq=False)
class BallTrackUpdate:
    """One ball's part of a frame: its samples for its own ``BallEstimator`` (as ``TrackerUpdate``'s)."""

    track_id: int
    samples: tuple[tuple[float, np.ndarray], ...]
    new: bool
    """confirmed in this update (a new throw for its estimator)"""


@dataclass(frozen=True, eq=False)
class TrackerUpdate:
    """What one frame did. Positions are (3,) arena frame, z up [m]; times the frame's ``t_s`` [s]."""

    ball_samples: tuple[tuple[float, np.ndarray], ...]
    """(t_s, position_m) to feed ``BallEstimator.update``, oldest first: on confirmation the judged
    window (the backlog), then one per frame in which the ball is associated"""
    ball_track_id: int | None
    """the tracker's own id of the ball track (None: no ball)"""
    new_ball: bool
    """a ball was confirmed in this update (a new throw for the estimator)"""
    candidates: int
    """live candidate tracks after this update (the ball included)"""
    dropped: int
    """markers dropped as bad input in this update (non-finite, absurd, over max_markers, or the whole frame)"""
    events: tuple[str, ...]
    """what changed, one log line each"""
    balls: tuple[BallTrackUpdate, ...] = ()
    """every ball kept after this update, oldest confirmation first, with its samples of this update
    (one entry, the same as the fields above, while at most one ball is kept)"""


class _Track:
    __slots__ = ("id", "hist", "ball", "fails", "n_req", "verdict", "n", "state")

    def __init__(self, tid: int, t: float, x: float, y: float, z: float, maxlen: int) -> None:
        self.id = tid
        self.hist: deque[tuple[float, float, float, float]] = deque(((t, x, y, z),), maxlen=maxlen)
        self.ball = False
        self.fails = 0          # consecutive non-ballistic judged windows (the ball)
        self.n_req = 0          # cached shortest judgeable window length
        self.verdict = ""       # a verdict was counted for this track
        self.n = 1              # samples
        self.state: list[float] = []   # t, x, y, z, vx, vy, vz, gate0 [m], gate1 [m/s], gate2 [m/s^2]

    @property
    def t(self) -> float:
        return self.state[0]


_EMPTY: tuple = ()


def _inv3(a: list) -> list | None:
    """Inverse of a symmetric positive 3x3 (nested lists), None if singular."""
    (a00, a01, a02), (_, a11, a12), (_, _, a22) = a
    c00 = a11 * a22 - a12 * a12
    c01 = a02 * a12 - a01 * a22
    c02 = a01 * a12 - a02 * a11
    det = a00 * c00 + a01 * c01 + a02 * c02
    if not (det > 0.0) or not math.isfinite(det):
        return None
    c11 = a00 * a22 - a02 * a02
    c12 = a01 * a02 - a00 * a12
    c22 = a00 * a11 - a01 * a01
    r = 1.0 / det
    return [[c00 * r, c01 * r, c02 * r], [c01 * r, c11 * r, c12 * r], [c02 * r, c12 * r, c22 * r]]


class MarkerTracker:
    """Candidate tracks over unlabeled markers; up to ``max_balls`` of them may be judged balls.

    If a candidate turns ballistic while ``max_balls`` balls are kept, a ball is kept
    when it was seen in that frame (the other stays a candidate, reported in
    ``events``); a ball that is only coasting (unseen) is superseded by it. Below the
    bound it is a ball of its own, unless it is within ``duplicate_m`` of a kept ball.
    Every ball is associated by its own ballistic prediction, never by marker id.
    """

    def __init__(self, params: MarkerTrackerParams | None = None, g_mps2: float = 9.81) -> None:
        self.params = params if params is not None else MarkerTrackerParams()
        if isinstance(g_mps2, bool) or not isinstance(g_mps2, (int, float)) or not (math.isfinite(g_mps2) and g_mps2 > 0):
            raise ValueError(f"g_mps2 must be a positive finite number [m/s^2], got {g_mps2!r}")
        self.g_mps2 = float(g_mps2)
        self._tracks: list[_Track] = []
        self._next_id = 1
        self._t_last: float | None = None
        self._balls: list[_Track] = []   # oldest confirmation first
        self._hist_len = self.params.max_fit_frames
        p = self.params
        # gate = gate0 + gate1 dt + gate2 dt^2 (dt since last seen)
        self._gate_cand = (p.gate_m, p.gate_speed_mps, 0.5 * p.gate_accel_mps2)
        self._gate_ball = (p.gate_m, p.gate_speed_mps, 0.5 * p.gate_ballistic_accel_mps2)
        self._gate_first = (p.gate_m, p.gate_speed_mps + p.init_speed_max_mps, 0.5 * p.gate_accel_mps2)
        self.frames = 0                  #: frames used
        self.markers_seen = 0            #: valid markers used
        self.dropped_markers = 0         #: markers dropped as bad input (all frames)
        self.bad_frames = 0              #: whole frames dropped: non-finite t_s or positions not (N, 3) numbers
        self.backwards_time_dropped = 0  #: whole frames dropped: t_s not after the previous frame's
        self.ghosts_ignored = 0          #: candidates dropped before they had min_frames samples
        self.static_rejected = 0         #: candidates judged static (once each)
        self.slow_rejected = 0           #: candidates judged too slow for a throw (once each)
        self.non_ballistic_rejected = 0  #: fast candidates whose window was not ballistic (once each)
        self.candidates_refused = 0      #: markers that started no track because max_candidates were live
        self.confirmations = 0           #: balls confirmed
        self.balls_ended = 0             #: balls lost, landed, or no longer ballistic

    # ------------------------------------------------------------ read side

    @property
    def candidates(self) -> int:
        return len(self._tracks)

    @property
    def ball_track_id(self) -> int | None:
        return self._balls[0].id if self._balls else None

    @property
    def ball_track_ids(self) -> tuple[int, ...]:
        """The tracker's ids of every ball kept, oldest confirmation first."""
        return tuple(b.id for b in self._balls)

    COUNTERS = ("frames", "markers_seen", "dropped_markers", "bad_frames", "backwards_time_dropped", "ghosts_ignored",
                "static_rejected", "slow_rejected", "non_ballistic_rejected", "candidates_refused", "confirmations",
                "balls_ended")

    def counters(self) -> dict[str, int]:
        """Every counter by name (for summaries)."""
        return {k: int(getattr(self, k)) for k in self.COUNTERS}

    # ------------------------------------------------------------ the frame

    def update(self, t_s: float, positions_m: object) -> TrackerUpdate:
        """One frame: exposure time ``t_s`` [s] (local clock) and positions (N, 3) [m], arena frame, z up."""
        p = self.params
        try:
            t = float(t_s)
        except (TypeError, ValueError):
            t = math.nan
        try:
            pos = np.asarray(positions_m, dtype=float)
            if pos.size == 0:
                pos = pos.reshape(0, 3)
            bad_shape = pos.ndim != 2 or pos.shape[1] != 3
        except (TypeError, ValueError):
            pos, bad_shape = None, True
        if not math.isfinite(t) or bad_shape:
            self.bad_frames += 1
            n = len(pos) if pos is not None and pos.ndim >= 1 else 0
            self.dropped_markers += n
            why = "non-finite t_s" if not math.isfinite(t) else f"positions of shape {getattr(pos, 'shape', None)}"
            return TrackerUpdate(_EMPTY, self.ball_track_id, False, len(self._tracks), n,
                                 (f"frame dropped: {why}",), self._ball_updates({}, set()))
        if self._t_last is not None and t <= self._t_last:
            self.backwards_time_dropped += 1
            self.dropped_markers += len(pos)
            return TrackerUpdate(_EMPTY, self.ball_track_id, False, len(self._tracks), len(pos),
                                 (f"frame dropped: t_s={t!r} not after the previous frame's {self._t_last!r}",),
                                 self._ball_updates({}, set()))
        self._t_last = t
        self.frames += 1
        dropped = 0
        n_pos = len(pos)
        if n_pos:
            ok = (np.abs(pos) <= p.max_abs_position_m).all(axis=1)   # NaN compares False, inf is beyond
            if not ok.all():
                pos = pos[ok]
                dropped = n_pos - len(pos)
                n_pos = len(pos)
            if n_pos > p.max_markers:
                dropped += n_pos - p.max_markers
                pos = pos[:p.max_markers]
                n_pos = p.max_markers
        self.dropped_markers += dropped
        self.markers_seen += n_pos
        events: list[str] = []
        tracks = self._tracks

        # expiry (frame time only)
        if tracks:
            keep = []
            for tr in tracks:
                age = t - tr.t
                if tr.ball:
                    if age > p.ball_expiry_s:
                        self._end_ball(tr, f"lost: unseen for {age:.3f} s > ball_expiry_s", events)
                        continue
                elif age > (p.expiry_s if tr.n >= p.min_frames else p.young_expiry_s):
                    if tr.n < p.min_frames:
                        self.ghosts_ignored += 1
                    continue
                keep.append(tr)
            if len(keep) != len(tracks):
                tracks = self._tracks = keep

        # association: predictions (N markers x C tracks), greedy nearest within each track's gate
        n_tr = len(tracks)
        assigned = [False] * n_pos
        seen: list[tuple[_Track, int]] = []
        if n_tr and n_pos:
            st = np.array([tr.state for tr in tracks])       # (C, 5): t, x, y, z, vx, vy, vz, gate terms
            dt = t - st[:, 0]
            pred = st[:, 1:4] + st[:, 4:7] * dt[:, None]
            gate = np.minimum(st[:, 7] + (st[:, 8] + st[:, 9] * dt) * dt, p.gate_max_m)
            for ball in self._balls:   # gravity and the drag prior
                i = tracks.index(ball)
                vx, vy, vz = ball.state[4:7]
                kv = p.drag_prior_per_m * math.sqrt(vx * vx + vy * vy + vz * vz)
                h2 = 0.5 * dt[i] * dt[i]
                pred[i] += (-kv * vx * h2, -kv * vy * h2, (-kv * vz - self.g_mps2) * h2)
            diff = pos[:, None, :] - pred[None, :, :]
            d2 = (diff * diff).sum(axis=2)
            mi, ci = np.nonzero(d2 <= gate * gate)
            if len(mi):
                mi, ci = mi.tolist(), ci.tolist()
                if len(mi) > 1 and (len(set(mi)) < len(mi) or len(set(ci)) < len(ci)):   # conflicts: nearest first
                    dd = d2[mi, ci].tolist()
                    pairs = sorted(zip(dd, mi, ci))
                    mi = [q[1] for q in pairs]
                    ci = [q[2] for q in pairs]
                taken = [False] * n_tr
                for m, c in zip(mi, ci):
                    if assigned[m] or taken[c]:
                        continue
                    assigned[m] = taken[c] = True
                    seen.append((tracks[c], m))
        rows = pos.tolist() if n_pos else []
        fast: list[_Track] = []
        judge_min2 = (0.5 * p.min_speed_mps) ** 2
        for tr, m in seen:
            x, y, z = rows[m]
            t0, x0, y0, z0, vx, vy, vz = tr.state[:7]
            inv = 1.0 / (t - t0)
            if tr.n == 1:
                vx, vy, vz = (x - x0) * inv, (y - y0) * inv, (z - z0) * inv
            else:
                g = self.VELOCITY_GAIN
                vx += g * ((x - x0) * inv - vx)
                vy += g * ((y - y0) * inv - vy)
                vz += g * ((z - z0) * inv - vz)
            tr.n += 1
            tr.hist.append((t, x, y, z))
            tr.state = [t, x, y, z, vx, vy, vz, *(self._gate_ball if tr.ball else self._gate_cand)]
            if tr.ball or tr.n < p.min_frames:
                continue
            s2 = vx * vx + vy * vy + vz * vz
            if s2 >= judge_min2:
                fast.append(tr)
            elif not tr.verdict:   # a verdict, counted once per track
                tr.verdict = "static" if s2 < p.static_speed_mps ** 2 else "slow"
                if tr.verdict == "static":
                    self.static_rejected += 1
                else:
                    self.slow_rejected += 1
        # new candidates from the unassigned markers
        if not all(assigned):
            for m, a in enumerate(assigned):
                if a:
                    continue
                if len(tracks) >= p.max_candidates:
                    self.candidates_refused += 1
                    continue
                x, y, z = rows[m]
                tr = _Track(self._next_id, t, x, y, z, self._hist_len)
                tr.state = [t, x, y, z, 0.0, 0.0, 0.0, *self._gate_first]
                tracks.append(tr)
                self._next_id += 1

        # judge: the balls (every frame each is seen) and the fast candidates
        per_ball: dict[int, list[tuple[float, np.ndarray]]] = {}
        confirmed: set[int] = set()
        for ball in list(self._balls):
            if ball.t == t:
                self._judge_ball(ball, events)
                if ball.ball:
                    per_ball[ball.id] = [(t, np.array(ball.state[1:4]))]
        for tr in fast:
            if tr.ball:
                continue
            win = self._judge_candidate(tr, events)
            if win is None:
                continue
            if len(self._balls) >= p.max_balls:
                # at the bound: a ball seen in this frame is kept, the oldest coasting one is superseded
                coasting = [b for b in self._balls if b.t != t]
                if not coasting:
                    kept = self._balls[0] if p.max_balls == 1 else None
                    events.append(f"track {tr.id} is ballistic too; ball track {kept.id} kept, {tr.id} stays a "
                                  f"candidate" if kept is not None else
                                  f"track {tr.id} is ballistic too; {p.max_balls} balls kept (max_balls), "
                                  f"{tr.id} stays a candidate")
                    continue
                self._end_ball(coasting[0], f"superseded by ballistic track {tr.id} while unseen", events)
                per_ball.pop(coasting[0].id, None)
            elif self._balls:
                double = self._double_of(tr, t)
                if double is not None:
                    if tr.verdict != "double":
                        tr.verdict = "double"
                        events.append(f"track {tr.id} is ballistic too, within duplicate_m of ball track "
                                      f"{double.id}: its double, {tr.id} stays a candidate")
                    continue
            tr.ball = True
            tr.fails = 0
            tr.state[7:] = self._gate_ball
            self._balls.append(tr)
            self.confirmations += 1
            per_ball[tr.id] = win
            confirmed.add(tr.id)
            vx, vy, vz = tr.state[4:7]
            events.append(f"ball confirmed: track {tr.id}, {len(win)} samples over "
                          f"{win[-1][0] - win[0][0]:.3f} s, speed {math.sqrt(vx * vx + vy * vy + vz * vz):.2f} m/s"
                          + (f" ({len(self._balls)} balls in flight)" if len(self._balls) > 1 else ""))
        balls = self._ball_updates(per_ball, confirmed)
        first = balls[0] if balls else None
        return TrackerUpdate(first.samples if first is not None else _EMPTY, self.ball_track_id,
                             first is not None and first.new, len(self._tracks), dropped, tuple(events), balls)

    def _ball_updates(self, per_ball: dict[int, list], confirmed: set[int]) -> tuple[BallTrackUpdate, ...]:
        return tuple(BallTrackUpdate(b.id, tuple(per_ball.get(b.id, _EMPTY)), b.id in confirmed)
                     for b in self._balls)

    def _double_of(self, tr: _Track, t: float) -> _Track | None:
        """The kept ball whose prediction at ``t`` lies within duplicate_m of track ``tr`` (None: none)."""
        p = self.params
        x, y, z = tr.state[1:4]
        for b in self._balls:
            bt, bx, by, bz, vx, vy, vz = b.state[:7]
            dt = t - bt
            d2 = ((bx + vx * dt - x) ** 2 + (by + vy * dt - y) ** 2
                  + (bz + vz * dt - 0.5 * self.g_mps2 * dt * dt - z) ** 2)
            if d2 <= p.duplicate_m ** 2:
                return b
        return None

    #: velocity smoothing gain of unconfirmed tracks: v += gain (finite difference - v); at 1 mm and 200 Hz
    #: the speed noise is ~0.14 m/s per axis, the lag under acceleration ~1.5 frames
    VELOCITY_GAIN = 0.4

    # ------------------------------------------------------------ judging

    def _window_len(self, tr: _Track) -> int:
        """Shortest recent window that can be judged (0: none yet)."""
        p = self.params
        h = tr.hist
        n_have = len(h)
        if n_have < p.min_frames:
            return 0
        t_end = h[-1][0]
        n = max(p.min_frames, tr.n_req - 2)
        while n <= n_have:
            span = t_end - h[-n][0]
            if span >= p.min_span_s and \
                    p.accel_sigmas * accel_sigma_uniform(p.noise_std_m, n, span) <= p.accel_judge_max_mps2:
                tr.n_req = n
                return n
            n += 1
        return 0

    def _fit(self, tr: _Track, n: int, want_window: bool, min_speed: bool = True) -> tuple[str, list | None]:
        """Judge the last n samples of track i: ('', window or []) if ballistic, else (reason, None).

        Sets the track's velocity to the fit's (at the last sample)."""
        p = self.params
        h = tr.hist
        m = len(h)
        w = list(islice(h, m - n, m))
        te, xe, ye, ze = w[-1]
        # normal equations of [1, tau, tau^2 / 2] (tau = t - t_end) on floats: small n, faster than numpy
        s1 = s2 = s3 = s4 = 0.0
        bx0 = bx1 = bx2 = by0 = by1 = by2 = bz0 = bz1 = bz2 = yy = 0.0
        for tj, xj, yj, zj in w:
            u = tj - te
            q = 0.5 * u * u
            dx, dy, dz = xj - xe, yj - ye, zj - ze
            s1 += u
            s2 += q
            s3 += u * q
            s4 += q * q
            bx0 += dx
            bx1 += u * dx
            bx2 += q * dx
            by0 += dy
            by1 += u * dy
            by2 += q * dy
            bz0 += dz
            bz1 += u * dz
            bz2 += q * dz
            yy += dx * dx + dy * dy + dz * dz
        # X^T X = [[n, s1, s2], [s1, 2 s2, s3], [s2, s3, s4]]
        Ainv = _inv3([[float(n), s1, s2], [s1, 2.0 * s2, s3], [s2, s3, s4]])
        if Ainv is None:
            return "degenerate times", None
        (i00, i01, i02), (i10, i11, i12), (i20, i21, i22) = Ainv
        cx0 = i00 * bx0 + i01 * bx1 + i02 * bx2
        cy0 = i00 * by0 + i01 * by1 + i02 * by2
        cz0 = i00 * bz0 + i01 * bz1 + i02 * bz2
        vx = i10 * bx0 + i11 * bx1 + i12 * bx2
        vy = i10 * by0 + i11 * by1 + i12 * by2
        vz = i10 * bz0 + i11 * bz1 + i12 * bz2
        ax = i20 * bx0 + i21 * bx1 + i22 * bx2
        ay = i20 * by0 + i21 * by1 + i22 * by2
        az = i20 * bz0 + i21 * bz1 + i22 * bz2
        rss = yy - (cx0 * bx0 + vx * bx1 + ax * bx2 + cy0 * by0 + vy * by1 + ay * by2
                    + cz0 * bz0 + vz * bz1 + az * bz2)
        rms = math.sqrt(max(rss, 0.0) / (3.0 * max(n - 3, 1)))
        tr.state[4:7] = (vx, vy, vz)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        if min_speed and speed < p.min_speed_mps:
            return f"speed {speed:.2f} m/s < min_speed_mps", None
        if speed > p.max_speed_mps:
            return f"speed {speed:.1f} m/s > max_speed_mps", None
        if rms > p.residual_max_sigmas * p.noise_std_m:
            return f"fit residual {rms * 1e3:.2f} mm > {p.residual_max_sigmas} x noise_std_m", None
        # distance of a_fit - g_vec from the drag segment {-s u, 0 <= s <= k_max |v|^2}
        rx, ry, rz = ax, ay, az + self.g_mps2
        if speed > 0.0:
            ux, uy, uz = vx / speed, vy / speed, vz / speed
            s = min(max(-(rx * ux + ry * uy + rz * uz), 0.0), p.drag_max_per_m * speed * speed)
            rx, ry, rz = rx + s * ux, ry + s * uy, rz + s * uz
        dev = math.sqrt(rx * rx + ry * ry + rz * rz)
        sigma_a = p.noise_std_m * math.sqrt(max(i22, 0.0))
        bound = p.accel_tol_mps2 + p.accel_sigmas * sigma_a
        if dev > bound:
            return f"acceleration {dev:.1f} m/s^2 from gravity(+drag) > {bound:.1f}", None
        if not want_window:
            return "", []
        k = min(n, max(4, int(math.ceil(p.backlog_fraction * n))))
        return "", [(tj, np.array((xj, yj, zj))) for tj, xj, yj, zj in w[n - k:]]

    def _judge_candidate(self, tr: _Track, events: list[str]) -> list | None:
        n = self._window_len(tr)
        if n == 0:
            return None
        why, win = self._fit(tr, n, True)
        if win is not None:
            return win
        if why.startswith("speed") and "<" in why:
            return None
        if not tr.verdict:
            tr.verdict = "non-ballistic"
            self.non_ballistic_rejected += 1
            events.append(f"track {tr.id} not ballistic: {why}")
        return None

    def _judge_ball(self, tr: _Track, events: list[str]) -> None:
        p = self.params
        n = self._window_len(tr)
        if n == 0:
            return
        why, win = self._fit(tr, n, False, min_speed=False)   # the apex of a steep throw is slow
        if win is not None:
            tr.fails = 0
            return
        vx, vy, vz = tr.state[4:7]
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        z = tr.hist[-1][3]
        if z < p.landed_height_m and speed < p.stop_speed_mps:
            self._end_ball(tr, f"landed: z {z:.3f} m, speed {speed:.2f} m/s", events)
            return
        tr.fails += 1
        if tr.fails >= p.end_frames:
            self._end_ball(tr, f"no longer ballistic ({tr.fails} windows): {why}", events)

    def _end_ball(self, tr: _Track, why: str, events: list[str]) -> None:
        tr.ball = False
        tr.fails = 0
        tr.verdict = "ended ball"
        tr.state[7:] = self._gate_cand
        self._balls.remove(tr)
        self.balls_ended += 1
        events.append(f"ball track {tr.id} ended: {why}")
