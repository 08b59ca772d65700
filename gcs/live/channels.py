"""A :class:`~gcs.live.views.TickView` as Foxglove messages, on the channels a viewer subscribes to.

Foxglove's well-known schemas (protobuf) wherever one fits, frames ``arena`` (z up, metres) and
``vehicle``; the time series is one JSON channel, so that a Plot panel takes any of its fields.
The same channels go to every sink of the context: the WebSocket server, an MCAP file, or both.
A channel no sink subscribes to costs nothing beyond its check (``has_sinks``).

Topics (:data:`TOPICS`):

- ``/arena`` SceneUpdate: the flight volume, the hover point, the vehicle's body (in ``vehicle``);
  sent with the first record and every ``ARENA_PERIOD_S`` after it;
- ``/tf`` FrameTransform ``arena`` -> ``vehicle``; ``/vehicle/pose`` PoseInFrame: the vehicle's
  position and attitude (a log without the attitude: its tilt from the acceleration);
- ``/ball`` and ``/plan`` are drawn at the scene rate (``SceneSettings.scene_rate_hz``, the view's
  ``scene_due``), their deletions and a scan's candidates when they come; the rest at every record;
- ``/ball`` SceneUpdate: an entity per throw (``ball/<id>``): the ball, its uncertainty now (the
  ellipsoid of the predicted position's covariance, semi-axes ball radius + 3 std along each
  principal axis), the predicted path with a sphere of ball radius + 3 std at each of the record's
  std points along it; deleted when the throw ends. A log without the covariance: one sphere of
  ball radius + 3 RMS residuals of the fit instead;
- ``/plan`` SceneUpdate: the sampled plan, the interception point, the candidates of a scan;
- ``/series`` JSON (:class:`~gcs.live.views.SeriesSample`'s fields); ``/log`` Log.
"""

from __future__ import annotations

import dataclasses

import foxglove
from foxglove.channels import FrameTransformChannel, LogChannel, PoseInFrameChannel, SceneUpdateChannel
from foxglove.messages import (ArrowPrimitive, Color, CubePrimitive, Duration, FrameTransform, LinePrimitive,
                               LinePrimitiveLineType, Log, LogLevel, Point3, Pose, PoseInFrame, Quaternion,
                               SceneEntity, SceneEntityDeletion, SceneUpdate, SpherePrimitive, Timestamp, Vector3)

from gcs.live.views import SceneSettings, SeriesSample, TickView, Vec3

ARENA_FRAME = "arena"
VEHICLE_FRAME = "vehicle"

TOPICS = {
    "/arena": "foxglove.SceneUpdate",
    "/tf": "foxglove.FrameTransform",
    "/vehicle/pose": "foxglove.PoseInFrame",
    "/ball": "foxglove.SceneUpdate",
    "/plan": "foxglove.SceneUpdate",
    "/series": "gcs.Series",
    "/log": "foxglove.Log",
}
"""Topic -> schema name of every channel, in the order they are made."""

SERIES_FIELDS = tuple(f.name for f in dataclasses.fields(SeriesSample))
SERIES_SCHEMA = {
    "title": "gcs.Series",
    "type": "object",
    "properties": {name: ({"type": "string"} if name == "mode" else {"type": ["number", "null"]})
                   for name in SERIES_FIELDS},
}

CANDIDATE_LIFETIME_S = 2
_VOLUME_COLOR = Color(r=0.6, g=0.6, b=0.6, a=1.0)
_HOVER_COLOR = Color(r=0.2, g=0.6, b=1.0, a=0.8)
_BODY_COLOR = Color(r=0.9, g=0.9, b=0.9, a=1.0)
_BALL_COLOR = Color(r=1.0, g=0.5, b=0.0, a=1.0)
_SPREAD_COLOR = Color(r=1.0, g=0.5, b=0.0, a=0.25)
_PATH_STD_COLOR = Color(r=1.0, g=0.7, b=0.2, a=0.15)
UNCERTAINTY_SIGMAS = 3.0
"""The ball's uncertainty is drawn this many std beyond its radius."""
_BALL_PATH_COLOR = Color(r=1.0, g=0.7, b=0.2, a=0.9)
_PLAN_COLOR = Color(r=0.2, g=0.5, b=1.0, a=1.0)
_INTERCEPT_COLOR = Color(r=0.1, g=0.9, b=0.2, a=1.0)
_FEASIBLE_COLOR = Color(r=0.1, g=0.8, b=0.2, a=0.8)
_INFEASIBLE_COLOR = Color(r=0.9, g=0.1, b=0.1, a=0.5)
_IDENTITY = Quaternion(x=0.0, y=0.0, z=0.0, w=1.0)
BODY_SIZE_M = (0.25, 0.25, 0.04)


class FlightChannels:
    """The channels of :data:`TOPICS` on one Foxglove context, and the messages of a view on them."""

    def __init__(self, context: foxglove.Context, settings: SceneSettings) -> None:
        self.settings = settings
        self.arena = SceneUpdateChannel("/arena", context=context)
        self.tf = FrameTransformChannel("/tf", context=context)
        self.pose = PoseInFrameChannel("/vehicle/pose", context=context)
        self.ball = SceneUpdateChannel("/ball", context=context)
        self.plan = SceneUpdateChannel("/plan", context=context)
        self.series = foxglove.Channel("/series", schema=SERIES_SCHEMA, context=context)
        self.log = LogChannel("/log", context=context)

    def publish(self, view: TickView, log_time_ns: int) -> None:
        """Log every message of ``view`` at ``log_time_ns`` [ns], on the channels a sink takes."""
        stamp = Timestamp(log_time_ns // 1_000_000_000, log_time_ns % 1_000_000_000)
        if view.arena_due and self.arena.has_sinks():
            self.arena.log(self._arena(stamp), log_time=log_time_ns)
        if view.vehicle is not None:
            position = _v3(view.vehicle.position_m)
            x, y, z, w = view.vehicle.orientation_xyzw
            orientation = Quaternion(x=x, y=y, z=z, w=w)
            if self.tf.has_sinks():
                self.tf.log(FrameTransform(timestamp=stamp, parent_frame_id=ARENA_FRAME, child_frame_id=VEHICLE_FRAME,
                                           translation=position, rotation=orientation), log_time=log_time_ns)
            if self.pose.has_sinks():
                self.pose.log(PoseInFrame(timestamp=stamp, frame_id=ARENA_FRAME,
                                          pose=Pose(position=position, orientation=orientation)),
                              log_time=log_time_ns)
        if (view.scene_due and view.ball is not None or view.balls_ended) and self.ball.has_sinks():
            self.ball.log(self._ball(view, stamp), log_time=log_time_ns)
        if (view.scene_due and view.plan is not None or view.plan_ended or view.candidates) \
                and self.plan.has_sinks():
            self.plan.log(self._plan(view, stamp), log_time=log_time_ns)
        if self.series.has_sinks():
            self.series.log(vars(view.series), log_time=log_time_ns)  # its fields, no copy
        if view.log_lines and self.log.has_sinks():
            for line in view.log_lines:
                self.log.log(Log(timestamp=stamp, level=LogLevel.Warning if line.warning else LogLevel.Info,
                                 message=line.text, name="gcs"), log_time=log_time_ns)

    def close(self) -> None:
        """Unadvertise every channel (a viewer still connected sees them go)."""
        for ch in (self.arena, self.tf, self.pose, self.ball, self.plan, self.series, self.log):
            ch.close()

    # ------------------------------------------------------------------ scene entities

    def _arena(self, stamp: Timestamp) -> SceneUpdate:
        s = self.settings
        lo, hi = s.volume_min_m, s.volume_max_m
        corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        edges = [(i, j) for i in range(8) for j in range(i + 1, 8) if bin(i ^ j).count("1") == 1]
        volume = SceneEntity(
            timestamp=stamp, frame_id=ARENA_FRAME, id="flight_volume",
            lines=[LinePrimitive(type=LinePrimitiveLineType.LineList, pose=_origin(), thickness=2.0,
                                 scale_invariant=True, color=_VOLUME_COLOR,
                                 points=[_p3(corners[k]) for e in edges for k in e])],
            spheres=[SpherePrimitive(pose=_at(s.hover_point_m), size=_size(0.05), color=_HOVER_COLOR)])
        body = SceneEntity(
            timestamp=stamp, frame_id=VEHICLE_FRAME, id="vehicle_body", frame_locked=True,
            cubes=[CubePrimitive(pose=_origin(), size=Vector3(x=BODY_SIZE_M[0], y=BODY_SIZE_M[1], z=BODY_SIZE_M[2]),
                                 color=_BODY_COLOR)],
            arrows=[ArrowPrimitive(pose=_origin(), shaft_length=0.2, shaft_diameter=0.02, head_length=0.06,
                                   head_diameter=0.05, color=_PLAN_COLOR)])
        return SceneUpdate(entities=[volume, body])

    def _ball(self, view: TickView, stamp: Timestamp) -> SceneUpdate:
        deletions = [SceneEntityDeletion(timestamp=stamp, id=f"ball/{n}") for n in view.balls_ended]
        entities = []
        b = view.ball if view.scene_due else None
        if b is not None:
            r, n = self.settings.ball_radius_m, UNCERTAINTY_SIGMAS
            spheres = [SpherePrimitive(pose=_at(b.position_m), size=_size(2.0 * r), color=_BALL_COLOR)]
            if b.ellipsoid is not None:
                x, y, z, w = b.ellipsoid.orientation_xyzw
                sx, sy, sz = (2.0 * (r + n * sd) for sd in b.ellipsoid.axes_std_m)
                spheres.append(SpherePrimitive(pose=Pose(position=_v3(b.position_m),
                                                         orientation=Quaternion(x=x, y=y, z=z, w=w)),
                                               size=Vector3(x=sx, y=sy, z=sz), color=_SPREAD_COLOR))
            elif b.spread_m is not None:
                spheres.append(SpherePrimitive(pose=_at(b.position_m), size=_size(2.0 * (r + n * b.spread_m)),
                                               color=_SPREAD_COLOR))
            spheres.extend(SpherePrimitive(pose=_at(q.position_m), size=_size(2.0 * (r + n * q.std_m)),
                                           color=_PATH_STD_COLOR) for q in b.path_std)
            lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_origin(), thickness=0.01,
                                   color=_BALL_PATH_COLOR, points=[_p3(p) for p in b.predicted_path_m])] \
                if len(b.predicted_path_m) >= 2 else []
            entities.append(SceneEntity(timestamp=stamp, frame_id=ARENA_FRAME, id=f"ball/{b.throw_id}",
                                        spheres=spheres, lines=lines))
        return SceneUpdate(deletions=deletions, entities=entities)

    def _plan(self, view: TickView, stamp: Timestamp) -> SceneUpdate:
        deletions = [SceneEntityDeletion(timestamp=stamp, id="plan")] if view.plan_ended else []
        entities = []
        plan = view.plan if view.scene_due else None
        if plan is not None:
            lines = [LinePrimitive(type=LinePrimitiveLineType.LineStrip, pose=_origin(), thickness=0.015,
                                   color=_PLAN_COLOR, points=[_p3(p) for p in plan.path_m])] \
                if len(plan.path_m) >= 2 else []
            spheres = [SpherePrimitive(pose=_at(plan.interception_m), size=_size(0.08), color=_INTERCEPT_COLOR)] \
                if plan.interception_m is not None else []
            entities.append(SceneEntity(timestamp=stamp, frame_id=ARENA_FRAME, id="plan", lines=lines,
                                        spheres=spheres))
        if view.candidates:
            entities.append(SceneEntity(
                timestamp=stamp, frame_id=ARENA_FRAME, id="candidates", lifetime=Duration(CANDIDATE_LIFETIME_S, 0),
                spheres=[SpherePrimitive(pose=_at(c.position_m), size=_size(0.03),
                                         color=_FEASIBLE_COLOR if c.feasible else _INFEASIBLE_COLOR)
                         for c in view.candidates]))
        return SceneUpdate(deletions=deletions, entities=entities)


def _v3(p: Vec3) -> Vector3:
    return Vector3(x=p[0], y=p[1], z=p[2])


def _p3(p: Vec3) -> Point3:
    return Point3(x=p[0], y=p[1], z=p[2])


def _at(p: Vec3) -> Pose:
    return Pose(position=_v3(p), orientation=_IDENTITY)


def _origin() -> Pose:
    return Pose(position=Vector3(x=0.0, y=0.0, z=0.0), orientation=_IDENTITY)


def _size(d_m: float) -> Vector3:
    return Vector3(x=d_m, y=d_m, z=d_m)

