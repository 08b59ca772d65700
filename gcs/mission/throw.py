"""The throw lifecycle: no throw -> in flight -> ended, each end with a stated reason. Pure, time in.

A *throw* is one flight of the ball, from the first tick the ball estimator
judges its track in free flight to one of these ends (:class:`EndReason`):

* ``LANDED``: the estimator saw the ball on the ground;
* ``INTERCEPTION_PASSED``: the controller's interception time passed and it is
  coming to rest (the controller says so with :meth:`ThrowTracker.end`);
* ``LEFT_ARENA``: the predicted ball is below the floor, or outside the ball
  arena (the flight volume grown by ``mission.ball_arena_margin_m``) and
  moving away;
* ``STALE``: no in-flight sample for longer than the prediction is worth
  (``ball.prediction_worth_s``);
* ``REPLACED``: a ball track in free flight that the throw's prediction does
  not explain (farther than ``mission.track_match_m``): a new flight, so a
  new throw starts at once.

Within a throw the prediction comes from the last state the estimator judged
in free flight (a *snapshot*), so tracking-invalid frames, occlusions and a
restart of the ball filter do not end it: the snapshot simply ages until a
track in flight refreshes it. A restarted track that agrees with the
prediction continues the throw under the same id.

After an end with the ball still possibly in the air (interception passed,
left the arena) a new throw waits until that ball has been seen landed or out
of free flight for ``ball.prediction_worth_s``: the ball knocked away by the
vehicle, or a miss flying on, is not a new throw.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from gcs.config import Config
from gcs.estimation.ball import COV_GAUSS_X, BallState, position_covariances, propagate_ball, propagate_fan


class ThrowPhase(enum.Enum):
    NONE = "no throw"
    IN_FLIGHT = "in flight"
    ENDED = "ended"


class EndReason(enum.Enum):
    """Why a throw ended (the value is the logged text)."""

    LANDED = "seen landed"
    INTERCEPTION_PASSED = "interception time passed; recovering"
    LEFT_ARENA = "prediction left the arena"
    STALE = "no in-flight sample for longer than the prediction is worth"
    REPLACED = "a new ball flight the prediction does not explain"


@dataclass(frozen=True, eq=False)
class BallView:
    """What the ball estimator says at one tick (host clock, arena frame). Built by the loop."""

    t_s: float                 #: the tick time [s]
    in_flight: bool            #: the estimator's current track is judged in free flight
    landed: bool               #: the estimator's current track rests on the ground
    state: BallState | None    #: its filtered state (None without a track)
    track: int                 #: tracks the estimator has started so far (changes on every restart)


@dataclass(frozen=True)
class BallPrediction:
    """The throw's ball predicted to the first of some times, and its position's covariance at each."""

    position_m: np.ndarray
    """(3,) at the first time."""
    velocity_mps: np.ndarray
    """(3,) at the first time."""
    covariances_m2: np.ndarray
    """(N, 3, 3) of the predicted position at each time."""


_LEAD_AND_NODES = np.concatenate(((1.0,), COV_GAUSS_X))  # each lead's own time, then its quadrature nodes


@dataclass(frozen=True, eq=False)
class ThrowStatus:
    """The lifecycle after one update: what the controller may believe about the ball."""

    t_s: float
    phase: ThrowPhase
    throw_id: int                      #: 0 before the first throw; the current (or last) throw otherwise
    snapshot: BallState | None         #: the in-flight state the prediction starts from (None unless in flight)
    g_mps2: float = 9.81
    step_s: float = 0.01
    end_reason: EndReason | None = None  #: why the last throw ended (phase ENDED)
    events: tuple[str, ...] = ()       #: what changed in this update, one logged line each
    ended: tuple[tuple[int, EndReason], ...] = ()  #: (throw id, reason) of the throws that ended in this update
    started_s: float = math.nan        #: tick the throw in flight started [s]

    @property
    def in_flight(self) -> bool:
        return self.phase is ThrowPhase.IN_FLIGHT

    @property
    def prediction_age_s(self) -> float:
        """Time since the snapshot's sample [s] (inf without one)."""
        return math.inf if self.snapshot is None else self.t_s - self.snapshot.t_s

    def predict_states(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Predicted ball positions and velocities (N, 3) at host-clock times (N,) [s]."""
        st = self.snapshot
        if st is None:
            raise ValueError("no throw in flight: nothing to predict")
        t = np.atleast_1d(np.asarray(times_s, dtype=float))
        return propagate_ball(st.position, st.velocity, st.drag, t - st.t_s, self.g_mps2, self.step_s)

    def predict(self, times_s: np.ndarray) -> np.ndarray:
        """Predicted ball positions (N, 3) [m] at host-clock times (N,) [s]."""
        return self.predict_states(times_s)[0]

    def position_covariances(self, times_s: np.ndarray) -> BallPrediction:
        """The predicted ball at ``times_s[0]`` and the covariance of its predicted position at each of
        ``times_s`` (N,) [s], from the snapshot's covariance over (position, velocity, drag k).

        Cheap enough for every flight-log record: one call of the predictor (for the path's velocities
        at the quadrature nodes) and a compiled kernel of microseconds
        (:func:`gcs.estimation.ball.position_covariances`)."""
        st = self.snapshot
        if st is None:
            raise ValueError("no throw in flight: nothing to predict")
        tau = np.asarray(times_s, dtype=float) - st.t_s  # leads from the snapshot [s], (N,)
        offsets = np.multiply.outer(tau, _LEAD_AND_NODES).ravel()
        offsets += st.t_s
        offsets[0] = times_s[0]  # exactly: the ball now is the controller's prediction for now
        pos, vel = self.predict_states(offsets)  # (N * (1 + M), 3): at each time, then at its nodes
        return BallPrediction(pos[0], vel[0], position_covariances(tau, vel, st.velocity, st.drag, st.covariance))

    def position_std_m(self, t_s: float, floor_height_m: float, min_lead_s: float) -> float:
        """Standard deviation [m] (root of the covariance's trace) of the predicted ball position at the
        middle of the candidate interception times: from ``t_s + min_lead_s`` until the ball falls below
        ``floor_height_m`` (drag-free estimate of that time). The snapshot's covariance over (position,
        velocity, drag k) is carried through the drag model's sensitivities, by central differences of
        the predictor over velocity and k (position enters with the identity; the drag term is what a
        young track knows least). inf without a snapshot."""
        st = self.snapshot
        if st is None:
            return math.inf
        z, vz = float(st.position[2]), float(st.velocity[2])
        age = t_s - st.t_s
        disc = vz * vz + 2.0 * self.g_mps2 * max(z - floor_height_m, 0.0)
        t_end = (vz + math.sqrt(disc)) / self.g_mps2  # from the snapshot, drag-free
        dt = max(age + min_lead_s, 0.5 * (age + min_lead_s + t_end))
        k = float(st.drag)
        h_v, h_k = 1e-3, 1e-3  # [m/s], [1/m]: the maps are smooth; steps far above round-off, far below sigma
        fan = propagate_fan(st.position, st.velocity, k, dt, h_v, h_k, self.g_mps2, self.step_s)  # (8, 3)
        J = np.zeros((3, 7))
        J[:, :3] = np.eye(3)
        for i in range(3):
            J[:, 3 + i] = (fan[2 * i] - fan[2 * i + 1]) / (2.0 * h_v)
        J[:, 6] = (fan[6] - fan[7]) / (k + h_k - max(k - h_k, 0.0))
        P = np.asarray(st.covariance, dtype=float)
        return float(math.sqrt(max(float(np.trace(J @ P @ J.T)), 0.0)))


@dataclass(frozen=True)
class ThrowRules:
    """The lifecycle's parameters (from the config: ball.*, mission.*, arena.*)."""

    prediction_worth_s: float
    track_match_m: float
    floor_z_m: float                       #: a predicted ball below this is on the floor
    arena_lo_m: tuple[float, float]        #: horizontal ball-arena box
    arena_hi_m: tuple[float, float]
    g_mps2: float = 9.81
    step_s: float = 0.01

    @classmethod
    def from_config(cls, cfg: Config) -> "ThrowRules":
        a, m = cfg.arena, cfg.mission
        lo = tuple(float(x) - m.ball_arena_margin_m for x in a.volume_min_m[:2])
        hi = tuple(float(x) + m.ball_arena_margin_m for x in a.volume_max_m[:2])
        return cls(cfg.ball.prediction_worth_s, m.track_match_m, cfg.ball.landed_height_m,
                   (lo[0], lo[1]), (hi[0], hi[1]), cfg.vehicle.g_mps2, cfg.ball.step_s)


@dataclass
class _Memory:
    phase: ThrowPhase = ThrowPhase.NONE
    throw_id: int = 0
    snapshot: BallState | None = None
    track: int = -1                     # estimator track the snapshot came from
    end_reason: EndReason | None = None
    awaiting_rest: bool = False         # an ended throw's ball may still fly: no new throw yet
    last_flying_s: float = -math.inf    # last tick the estimator said in flight
    started_s: float = math.nan         # tick the throw in flight started
    events: list = field(default_factory=list)
    ended: list = field(default_factory=list)


class ThrowTracker:
    """The lifecycle's state machine. ``update`` once per tick, ``end`` when the controller ends a throw."""

    def __init__(self, rules: ThrowRules) -> None:
        if not (rules.prediction_worth_s > 0 and rules.track_match_m > 0):
            raise ValueError("ThrowRules: prediction_worth_s and track_match_m must be > 0")
        self.rules = rules
        self.m = _Memory()
        self._next_id: Callable[[], int] | None = None  # ids shared with other lifecycles (None: its own count)
        self._new_track_ends_wait = False

    def end_wait_on_new_track(self) -> None:
        """From now on a new estimator track in free flight also ends the wait for an ended throw's ball
        to come to rest: with several estimators, a new track in this one is another ball (the next
        thrown; a ball knocked away by a hit is told apart by the controller, gcs.mission.chaining)."""
        self._new_track_ends_wait = True

    def share_ids(self, next_id: Callable[[], int]) -> None:
        """Take new throw ids from ``next_id()`` from now on: several lifecycles at once (one per ball
        estimator) number their throws in one sequence."""
        self._next_id = next_id

    @classmethod
    def from_config(cls, cfg: Config) -> "ThrowTracker":
        return cls(ThrowRules.from_config(cfg))

    @property
    def throw_id(self) -> int:
        return self.m.throw_id

    @property
    def phase(self) -> ThrowPhase:
        return self.m.phase

    def update(self, view: BallView | None, t_s: float) -> ThrowStatus:
        """Advance the lifecycle to ``t_s`` [s] with what the estimator says now (None: no estimator)."""
        m, r = self.m, self.rules
        m.events, m.ended = [], []
        flying = view is not None and view.in_flight and view.state is not None
        if flying:
            m.last_flying_s = t_s
        if m.phase is ThrowPhase.IN_FLIGHT:
            assert m.snapshot is not None
            if flying and view.track != m.track:
                err = self._mismatch(view.state)
                if err > r.track_match_m:
                    self._end(t_s, EndReason.REPLACED, f"track {view.track} is {err:.2f} m from the prediction")
                else:
                    m.events.append(f"throw {m.throw_id}: ball track restarted (track {view.track}, "
                                    f"{100 * err:.1f} cm from the prediction): same throw")
                    m.snapshot, m.track = view.state, view.track
            elif flying:
                m.snapshot = view.state
            if m.phase is ThrowPhase.IN_FLIGHT:
                self._check_end(view, t_s)
        if m.phase is ThrowPhase.ENDED and m.awaiting_rest:
            if view is not None and view.landed:
                m.awaiting_rest = False
            elif t_s - m.last_flying_s > r.prediction_worth_s:
                m.awaiting_rest = False
            elif self._new_track_ends_wait and flying and view.track != m.track:
                m.awaiting_rest = False
        if m.phase is not ThrowPhase.IN_FLIGHT and not m.awaiting_rest and flying:
            m.throw_id = self._next_id() if self._next_id is not None else m.throw_id + 1
            m.phase = ThrowPhase.IN_FLIGHT
            m.started_s = t_s
            m.snapshot, m.track = view.state, view.track
            m.end_reason = None
            p = view.state.position
            m.events.append(f"throw {m.throw_id} in flight (ball track {view.track} at "
                            f"({p[0]:.2f}, {p[1]:.2f}, {p[2]:.2f}) m)")
        return self._status(t_s)

    def end(self, t_s: float, reason: EndReason, detail: str = "") -> ThrowStatus:
        """End the throw in flight (the controller: interception time passed). No-op otherwise."""
        self.m.events, self.m.ended = [], []
        if self.m.phase is ThrowPhase.IN_FLIGHT:
            self._end(t_s, reason, detail)
        return self._status(t_s)

    # ------------------------------------------------------------------ helpers

    def _check_end(self, view: BallView | None, t_s: float) -> None:
        m, r = self.m, self.rules
        st = m.snapshot
        assert st is not None
        if view is not None and view.landed:
            self._end(t_s, EndReason.LANDED)
            return
        age = t_s - st.t_s
        if age > r.prediction_worth_s:
            self._end(t_s, EndReason.STALE, f"last in-flight sample {age:.2f} s ago")
            return
        (p,), (v,) = propagate_ball(st.position, st.velocity, st.drag, np.array([max(age, 0.0)]), r.g_mps2,
                                    r.step_s)
        if p[2] < r.floor_z_m:
            self._end(t_s, EndReason.LEFT_ARENA, f"predicted below the floor (z {p[2]:.2f} m)")
            return
        for k, axis in enumerate("xy"):
            if (p[k] < r.arena_lo_m[k] and v[k] < 0.0) or (p[k] > r.arena_hi_m[k] and v[k] > 0.0):
                self._end(t_s, EndReason.LEFT_ARENA, f"predicted at {axis} = {p[k]:.2f} m, moving away")
                return

    def _mismatch(self, state: BallState) -> float:
        """Distance [m] between a new track's position and the throw's prediction at its time."""
        st = self.m.snapshot
        assert st is not None
        (p,), _ = propagate_ball(st.position, st.velocity, st.drag, np.array([state.t_s - st.t_s]),
                                 self.rules.g_mps2, self.rules.step_s)
        return float(np.linalg.norm(p - state.position))

    def _end(self, t_s: float, reason: EndReason, detail: str = "") -> None:
        m = self.m
        m.phase = ThrowPhase.ENDED
        m.end_reason = reason
        m.snapshot = None
        m.awaiting_rest = reason in (EndReason.INTERCEPTION_PASSED, EndReason.LEFT_ARENA)
        m.ended.append((m.throw_id, reason))
        m.events.append(f"throw {m.throw_id} ended: {reason.value}" + (f" ({detail})" if detail else ""))

    def _status(self, t_s: float) -> ThrowStatus:
        m, r = self.m, self.rules
        return ThrowStatus(t_s, m.phase, m.throw_id, m.snapshot if m.phase is ThrowPhase.IN_FLIGHT else None,
                           r.g_mps2, r.step_s, m.end_reason, tuple(m.events), tuple(m.ended), m.started_s)
