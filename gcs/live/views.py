"""What a flight-log record shows: the vehicle, the ball and its predicted path, the plan, the series.

Pure (no I/O, no Foxglove): :class:`FlightViewer` turns the records of one flight, in order, into
:class:`TickView` s that :mod:`gcs.live.channels` publishes. It keeps what a single record cannot
say: the previous mode (a change is a log line), the current throw's recent ball estimates, whether
a plan or a ball was shown (its end is a deletion) and when the static arena was last sent.

The record (``gcs.loop.FlightLoop._record``) carries the vehicle's attitude (``q_xyzw``), the
ball's predicted velocity (``ball_v``) and the covariance of its predicted position now and along
its path (``ball_cov``, ``ball_path_std``). Flight logs written before it carried them still show,
with these derived instead, and named for what they are:

- the vehicle's orientation is its tilt from the estimated acceleration (thrust along
  ``a + g e_z``), yaw left at zero;
- the ball's velocity is that of a quadratic fit of the throw's last :data:`FIT_RECORDS` estimates;
- the ball's uncertainty is the RMS residual of that fit [m]: how much the estimate still jumps
  about a smooth flight, not the filter's covariance.

The predicted path integrates the drag model (``propagate_ball``, the controller's own predictor)
from the estimate with the velocity and the estimated drag. The fit's residual is computed for every
log (the series' ``ball_spread_m``).

The scene of the ball and the plan is drawn at ``SceneSettings.scene_rate_hz`` (the first record in
each slot of 1/rate s of flight time, and a record that starts a throw's ball or a plan), the time
series, the vehicle and the log lines at every record: the ball's predicted path and its ellipsoid
are most of the process's work per record (the path's integration alone some 0.3 ms).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from gcs.estimation.ball import propagate_ball
from gcs.io.frames import quat_xyzw_from_matrix_rows

Vec3 = tuple[float, float, float]

FIT_RECORDS = 10
"""Ball estimates of the current throw fitted for its velocity and spread (at 200 Hz: the last 45 ms)."""
FIT_MIN_RECORDS = 4
"""Fewer estimates than this: no velocity, no predicted path, no spread yet."""
PATH_SAMPLES = 15
PATH_HORIZON_S = 1.0
"""The ball's predicted path runs to the interception time, or this far ahead when there is none [s]
(a record with ``ball_path_std``: to its last point, the loop's own rule)."""
ARENA_PERIOD_S = 1.0
"""The static scene (flight volume, hover point) is sent again this often [s of flight time], so that
a viewer that connects mid-flight sees it within a second."""
FLOOR_Z_M = 0.0
"""The predicted path stops at the arena floor [m]."""
Quat = tuple[float, float, float, float]
DEFAULT_SCENE_RATE_HZ = 50.0
"""The ball's and the plan's scene rate of ``--live`` and ``--mcap`` (a quarter of the 200 Hz records)."""


@dataclass(frozen=True)
class SceneSettings:
    """What the records do not carry but the view draws: from the flight's config."""

    volume_min_m: Vec3
    volume_max_m: Vec3
    hover_point_m: Vec3
    ball_radius_m: float
    body_rate_limit_radps: float
    """The planner's roll/pitch rate limit (``vehicle.body_rate_max_radps``)."""
    g_mps2: float
    ball_step_s: float = 0.01
    """RK4 step of the ball's predicted path (``ball.step_s``, as the controller predicts) [s]."""
    scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ
    """The ball's and the plan's scene is drawn this often [Hz of flight time] (0: at every record)."""

    @classmethod
    def from_config(cls, cfg: Any, scene_rate_hz: float = DEFAULT_SCENE_RATE_HZ) -> "SceneSettings":
        """From a ``gcs.config.Config`` (or a ``SitlConfig``)."""
        a = cfg.arena
        return cls(tuple(a.volume_min_m), tuple(a.volume_max_m), tuple(a.hover_point_m), float(cfg.ball.radius_m),
                   float(cfg.vehicle.body_rate_max_radps), float(cfg.vehicle.g_mps2), float(cfg.ball.step_s),
                   float(scene_rate_hz))


@dataclass(frozen=True)
class VehiclePose:
    """The vehicle's estimated position [m] and orientation (FLU body in arena, quaternion x, y, z, w)."""

    position_m: Vec3
    orientation_xyzw: Quat
    attitude_measured: bool
    """True: the record's attitude (mocap-measured); False: a log without it, the tilt from the
    acceleration (yaw zero)."""


@dataclass(frozen=True)
class Ellipsoid:
    """A position covariance as its principal axes: the std along each [m] and their orientation
    (the rotation taking x, y, z to the axes, quaternion x, y, z, w)."""

    axes_std_m: Vec3
    orientation_xyzw: Quat


@dataclass(frozen=True)
class PathStdPoint:
    """A point of the ball's predicted path and the std of the predicted position there [m]."""

    t_s: float
    position_m: Vec3
    std_m: float


@dataclass(frozen=True)
class BallTrackView:
    """One throw's ball: the estimate, the fitted velocity and the predicted path (arena frame)."""

    throw_id: int
    position_m: Vec3
    velocity_mps: Vec3 | None
    """The record's predicted velocity; in a log without it, from the quadratic fit (None with fewer
    than FIT_MIN_RECORDS estimates)."""
    predicted_path_m: tuple[Vec3, ...]
    """Empty in a view whose scene is not drawn (``TickView.scene_due`` False), as are ``ellipsoid``
    (None) and ``path_std``: they are not computed there."""
    spread_m: float | None
    """RMS residual of the fit [m] (None: too few estimates yet)."""
    std_m: float | None = None
    """Std of the predicted position now [m] (root of the covariance's trace; None: a log without it)."""
    ellipsoid: Ellipsoid | None = None
    """The covariance now as an ellipsoid (None: a log without it)."""
    path_std: tuple[PathStdPoint, ...] = ()
    """The record's std points along the predicted path (above the floor)."""


@dataclass(frozen=True)
class PlanView:
    """The plan of this tick: its sampled path and, when intercepting, the interception point."""

    status: str
    path_m: tuple[Vec3, ...]
    interception_m: Vec3 | None
    t_hat_s: float | None
    """Planned interception time [s, flight clock]."""


@dataclass(frozen=True)
class CandidateView:
    """A candidate interception point of the tick that scanned them."""

    position_m: Vec3
    feasible: bool


@dataclass(frozen=True)
class LogLine:
    """A mode change or an event; ``warning`` for those of the FAILSAFE mode."""

    warning: bool
    text: str


@dataclass(frozen=True)
class SeriesSample:
    """The numbers to plot, one sample a record (None where the record has none)."""

    t_s: float
    mode: str
    distance_to_ball_m: float | None
    body_rate_roll_radps: float | None
    body_rate_pitch_radps: float | None
    body_rate_yaw_radps: float | None
    body_rate_roll_pitch_radps: float | None
    """The commanded roll/pitch rate, hypot(p, q): what the limit bounds."""
    body_rate_planned_max_radps: float | None
    body_rate_limit_radps: float
    thrust_mps2: float | None
    tick_latency_ms: float | None
    replan_ms: float | None
    ball_spread_m: float | None
    ball_std_m: float | None
    """Std of the ball's predicted position now [m] (root of the covariance's trace)."""
    ball_path_end_std_m: float | None
    """That std at the end of the predicted path (the interception time, or the horizon) [m]."""


@dataclass(frozen=True)
class TickView:
    """Everything one record shows."""

    t_s: float
    vehicle: VehiclePose | None
    ball: BallTrackView | None
    balls_ended: tuple[int, ...]
    """Throws whose ball was shown until the previous record (to be deleted from the scene)."""
    plan: PlanView | None
    plan_ended: bool
    """The previous record showed a plan and this one has none."""
    candidates: tuple[CandidateView, ...]
    series: SeriesSample
    log_lines: tuple[LogLine, ...]
    arena_due: bool
    """Send the static scene (volume, hover point) with this record."""
    scene_due: bool = True
    """Draw the ball and the plan with this record (the scene rate's slot begins, or a throw's ball or
    a plan starts); their ends (``balls_ended``, ``plan_ended``) and a scan's candidates are sent
    whenever they come."""


class FlightViewer:
    """Records of one flight, in order, to views (see the module docstring for what is derived)."""

    def __init__(self, settings: SceneSettings) -> None:
        self.settings = settings
        self._mode: str | None = None
        self._throw: int | None = None
        self._ball_t: deque[float] = deque(maxlen=FIT_RECORDS)
        self._ball_p: deque[Sequence[float]] = deque(maxlen=FIT_RECORDS)
        self._had_plan = False
        self._arena_t: float | None = None
        self._scene_slot: int | None = None

    def view(self, rec: Mapping[str, Any]) -> TickView:
        t = float(rec["t_s"])
        mode = str(rec.get("mode", ""))
        lines = []
        if mode != self._mode:
            reason = rec.get("reason")
            lines.append(LogLine(mode == "failsafe", f"mode {mode}: {reason}" if reason else f"mode {mode}"))
            self._mode = mode
        if rec.get("event"):
            lines.append(LogLine(mode == "failsafe", str(rec["event"])))
        vehicle = _vehicle_pose(rec, self.settings.g_mps2)
        plan = _plan_view(rec)
        scene_due = self._scene_due(t, plan is not None and not self._had_plan, self._starts_throw(rec))
        ball, ended = self._ball(rec, t, scene_due)
        plan_ended, self._had_plan = self._had_plan and plan is None, plan is not None
        arena_due = self._arena_t is None or not 0.0 <= t - self._arena_t < ARENA_PERIOD_S
        if arena_due:
            self._arena_t = t
        candidates = tuple(CandidateView(_vec(c["p"]), bool(c["feasible"])) for c in rec.get("candidates") or ()
                           if _finite3(c.get("p")))
        return TickView(t, vehicle, ball, ended, plan, plan_ended, candidates, self._series(rec, t, mode, ball),
                        tuple(lines), arena_due, scene_due)

    def _scene_due(self, t: float, plan_starts: bool, throw_starts: bool) -> bool:
        """Whether this record draws the ball and the plan: the first in its slot of the scene rate, or
        one that starts a plan or a throw's ball (so that neither waits a slot to appear)."""
        rate = self.settings.scene_rate_hz
        if rate <= 0.0:
            return True
        slot = math.floor(t * rate)
        new_slot, self._scene_slot = slot != self._scene_slot, slot
        return new_slot or plan_starts or throw_starts

    def _starts_throw(self, rec: Mapping[str, Any]) -> bool:
        """The record shows a throw's ball that the previous record did not."""
        throw = rec.get("throw")
        return throw is not None and _finite3(rec.get("ball")) and throw != self._throw

    def _ball(self, rec: Mapping[str, Any], t: float,
              scene_due: bool) -> tuple[BallTrackView | None, tuple[int, ...]]:
        p = rec.get("ball")
        throw = rec.get("throw")
        ended: tuple[int, ...] = ()
        if self._throw is not None and (p is None or throw != self._throw):
            ended = (self._throw,)
            self._throw = None
            self._ball_t.clear()
            self._ball_p.clear()
        if throw is None or not _finite3(p):
            return None, ended
        self._throw = int(throw)
        self._ball_t.append(t)
        self._ball_p.append(p)
        fitted, spread = _fit(self._ball_t, self._ball_p, t)
        velocity = _vec(rec["ball_v"]) if _finite3(rec.get("ball_v")) else fitted
        cov = _covariance(rec.get("ball_cov"))
        std = math.sqrt(max(float(np.trace(cov)), 0.0)) if cov is not None else None
        if not scene_due:  # the series' figures only: the path and the ellipsoid are not drawn now
            return BallTrackView(self._throw, _vec(p), velocity, (), spread, std), ended
        std_times = [(float(ts), float(sd)) for ts, sd in rec.get("ball_path_std") or ()
                     if _is_num(ts) and _is_num(sd) and ts >= t]
        path: tuple[Vec3, ...] = ()
        path_std: tuple[PathStdPoint, ...] = ()
        if velocity is not None:
            t_hat = rec.get("t_hat")
            end_s = t_hat - t if _is_num(t_hat) and t_hat > t else PATH_HORIZON_S
            if std_times:
                end_s = std_times[-1][0] - t  # the path the record's std points are on, to its end
            path, at_std = _predicted_path(p, velocity, rec.get("ball_drag"), end_s,
                                           [ts - t for ts, _ in std_times], self.settings)
            path_std = tuple(PathStdPoint(ts, q, sd) for (ts, sd), q in zip(std_times, at_std)
                             if q[2] >= FLOOR_Z_M)
        return BallTrackView(self._throw, _vec(p), velocity, path, spread, std,
                             ellipsoid(cov) if cov is not None else None, path_std), ended

    def _series(self, rec: Mapping[str, Any], t: float, mode: str, ball: BallTrackView | None) -> SeriesSample:
        rates = rec.get("rates")
        p = rec.get("p")
        plan = rec.get("plan")
        distance = math.dist(p, ball.position_m) if ball is not None and _finite3(p) else None
        roll = pitch = yaw = None
        if rates is not None and len(rates) == 3:
            roll, pitch, yaw = (_num(x) for x in rates)
        return SeriesSample(
            t_s=t, mode=mode, distance_to_ball_m=distance, body_rate_roll_radps=roll, body_rate_pitch_radps=pitch,
            body_rate_yaw_radps=yaw,
            body_rate_roll_pitch_radps=math.hypot(roll, pitch) if roll is not None and pitch is not None else None,
            body_rate_planned_max_radps=_num(plan.get("max_body_rate")) if plan else None,
            body_rate_limit_radps=self.settings.body_rate_limit_radps, thrust_mps2=_num(rec.get("thrust")),
            tick_latency_ms=_num(rec.get("latency_ms")), replan_ms=_num(rec.get("replan_ms")),
            ball_spread_m=ball.spread_m if ball is not None else None,
            ball_std_m=ball.std_m if ball is not None else None,
            ball_path_end_std_m=_path_end_std(rec) if ball is not None else None)


def _vehicle_pose(rec: Mapping[str, Any], g_mps2: float) -> VehiclePose | None:
    p, a, q = rec.get("p"), rec.get("a"), rec.get("q_xyzw")
    if not _finite3(p):
        return None
    if q is not None and len(q) == 4 and None not in q and math.isfinite(sum(q)) and sum(x * x for x in q) > 0.0:
        n = math.sqrt(sum(x * x for x in q))
        return VehiclePose(_vec(p), (q[0] / n, q[1] / n, q[2] / n, q[3] / n), True)
    tilt = (0.0, 0.0, 0.0, 1.0)
    if _finite3(a):
        tilt = tilt_quaternion((a[0], a[1], a[2] + g_mps2))
    return VehiclePose(_vec(p), tilt, False)


def ellipsoid(cov: np.ndarray) -> Ellipsoid:
    """A 3x3 position covariance [m^2] as its principal axes (a negative eigenvalue of round-off: 0)."""
    w, U = np.linalg.eigh(cov)
    if np.linalg.det(U) < 0.0:
        U[:, 2] = -U[:, 2]  # a rotation, not a reflection: the axes are the same either way
    std = np.sqrt(np.maximum(w, 0.0))
    return Ellipsoid(_vec(std), quat_xyzw_from_matrix_rows(U.tolist()))


def _covariance(c: Any) -> np.ndarray | None:
    """The record's 3x3 covariance, if it has a finite one."""
    if c is None or len(c) != 3 or not all(_finite3(row) for row in c):
        return None
    return np.asarray(c, dtype=float)


def _path_end_std(rec: Mapping[str, Any]) -> float | None:
    pts = rec.get("ball_path_std")
    return _num(pts[-1][1]) if pts else None


def tilt_quaternion(thrust_dir: Sequence[float]) -> tuple[float, float, float, float]:
    """The rotation (x, y, z, w) that takes e_z to ``thrust_dir`` about a horizontal axis (no yaw);
    identity for a direction of zero length or pointing down (a free fall shows no tilt)."""
    n = math.sqrt(thrust_dir[0] ** 2 + thrust_dir[1] ** 2 + thrust_dir[2] ** 2)
    if n < 1e-9:
        return (0.0, 0.0, 0.0, 1.0)
    zx, zy, zz = thrust_dir[0] / n, thrust_dir[1] / n, thrust_dir[2] / n
    # half-way quaternion between e_z and z: (e_z x z, 1 + e_z . z), normalised
    x, y, w = -zy, zx, 1.0 + zz
    m = math.sqrt(x * x + y * y + w * w)
    if m < 1e-9:
        return (0.0, 0.0, 0.0, 1.0)
    return (x / m, y / m, 0.0, w / m)


def _fit(times: Sequence[float], positions: Sequence[Sequence[float]],
         t_now: float) -> tuple[Vec3 | None, float | None]:
    """Velocity at t_now [m/s] and RMS residual [m] of a per-axis quadratic fit (None, None if too few)."""
    if len(times) < FIT_MIN_RECORDS:
        return None, None
    tau = np.asarray(times, dtype=float) - t_now
    if np.ptp(tau) <= 0.0:
        return None, None
    pos = np.asarray(positions, dtype=float)
    basis = np.stack((np.ones_like(tau), tau, tau * tau), axis=1)  # p(tau) = c0 + c1 tau + c2 tau^2, per axis
    coef = np.linalg.solve(basis.T @ basis, basis.T @ pos)  # 3x3 normal equations: tau spans ~50 ms, well posed
    resid = pos - basis @ coef
    spread = math.sqrt(float(np.einsum("ij,ij->", resid, resid)) / len(tau))
    return _vec(coef[1]), spread


def _predicted_path(p: Sequence[float], v: Vec3, drag: Any, horizon_s: float, also_s: Sequence[float],
                    settings: SceneSettings) -> tuple[tuple[Vec3, ...], tuple[Vec3, ...]]:
    """The path's samples to ``horizon_s`` (cut at the floor) and the points at the offsets ``also_s`` [s]."""
    k = float(drag) if _is_num(drag) else 0.0
    offsets = np.concatenate((np.linspace(0.0, horizon_s, PATH_SAMPLES), np.asarray(also_s, dtype=float)))
    pts, _ = propagate_ball(np.asarray(p, dtype=float), np.asarray(v, dtype=float), k, offsets, settings.g_mps2,
                            settings.ball_step_s)
    path, also = pts[:PATH_SAMPLES], pts[PATH_SAMPLES:]
    below = np.nonzero(path[:, 2] < FLOOR_Z_M)[0]
    if below.size:
        path = path[: max(int(below[0]), 1)]
    return tuple(map(tuple, path.tolist())), tuple(map(tuple, also.tolist()))


def warm_up(settings: SceneSettings) -> None:
    """Compile (or load from the cache) the ball path's integrator: its first call takes about a second,
    which the live view's process pays before the flight rather than at the first throw's ball."""
    _predicted_path((0.0, 0.0, 1.0), (1.0, 0.0, 1.0), 0.1, 0.5, [0.1], settings)


def _plan_view(rec: Mapping[str, Any]) -> PlanView | None:
    plan = rec.get("plan")
    if not plan:
        return None
    path: tuple[Vec3, ...] = ()
    if plan.get("path"):
        pts = np.asarray(plan["path"], dtype=float)  # a null (NaN in the JSON log) becomes NaN
        path = tuple(map(tuple, pts[np.isfinite(pts).all(axis=1)].tolist()))
    t_hat, target = rec.get("t_hat"), rec.get("target")
    intercepting = _is_num(t_hat) and _finite3(target)
    return PlanView(str(plan.get("status", "")), path, _vec(target) if intercepting else None,
                    float(t_hat) if intercepting else None)


def _vec(x: Sequence[float]) -> Vec3:
    return (float(x[0]), float(x[1]), float(x[2]))


def _is_num(x: Any) -> bool:
    return (type(x) is float or isinstance(x, (int, float)) and not isinstance(x, bool)) and math.isfinite(x)


def _num(x: Any) -> float | None:
    """A finite number as float, else None (the loop's records may hold NaN, the JSON log null)."""
    return float(x) if _is_num(x) else None


def _finite3(x: Any) -> bool:
    """A 3-vector of finite numbers (not None, no null, NaN or infinity in it)."""
    return x is not None and len(x) == 3 and None not in x and math.isfinite(x[0] + x[1] + x[2])
