"""The flight loop: the adapter that joins mocap, estimators, controller and MAVLink.

One :meth:`FlightLoop.tick` reads what waits on both links, updates the
estimators, runs the controller and sends its command. Time comes in as an
argument (host clock seconds), so the same loop runs in real time
(:func:`run_realtime`) or in lockstep with the simulator on a virtual clock.

Command first (``controller.command_first``, on by default: docs/design.md,
controller decisions): a tick that reads a frame answers it before anything
else, when the frame keeps the frame rhythm (FRAME_RHYTHM_TOLERANCE). The
vehicle's attitude is read from the datagram in place (``NatNetClient.peek``),
before the frame is decoded. The command is the last tick's
command law (``Controller.reflex``: its plan read at this instant, or its
hover law) on that attitude, carried to the command-effect time
with the commanded rates. Only then is the frame decoded, do the estimators
take it and the controller tick (throw lifecycle, modes, the replan); the
law that tick leaves answers the next frame. So the attitude feedback acts on
each frame within the peek and send time, while the planner's position feedback
acts one frame later: the plan a frame's state gives is flown from the next
frame on. To make up for that, a tick that answered its frame plans from the
state predicted to the next tick's command-effect time (one tick interval,
as measured, further ahead: the estimator dead-reckons it with the command
just sent, which is what the vehicle flies until then), so that the law it
leaves starts where the vehicle will be when it is used. Ticks without a
frame plan for their own instant and send their own command.
The loop measures its own latency, from the arrival of the newest mocap
datagram a tick used to the return of the command's sendto (kernel receive
timestamp where the socket gives one, else the moment the frame was read:
``LoopStats.latency_clock`` says which), and its replan time.
"""

from __future__ import annotations

import contextlib
import dataclasses
import gc
import logging
import math
import select
import time
from dataclasses import dataclass, field
from typing import Callable, Iterator

import numpy as np

from gcs.config import Config
from gcs.estimation.ball import BallEstimator
from gcs.estimation.ball_slots import BallSlots
from gcs.estimation.markers import MarkerTracker, MarkerTrackerParams
from gcs.estimation.vehicle import VehicleEstimator
from gcs.io import frames
from gcs.io.clock import LoopClock
from gcs.io.frame_time import FrameClock
from gcs.io.natnet_client import Datagram, MocapFrame, NatNetClient, PeekedBody, ball_roles
from gcs.io.vehicle import VehicleLink
from gcs.mission.controller import Action, Controller, Mode, TickInput, TickOutput, VehicleEstimate
from gcs.mission.throw import BallView
from gcs.streaming_stats import QuantileSketch, RecentLog

WallClock = Callable[[], float]

_log = logging.getLogger(__name__)

FRAME_RHYTHM_TOLERANCE = 0.25
"""Command first answers a frame only when it came alone, next in number to the one before, and
within this fraction of the frame interval (a running mean) of one interval after it: the law it
applies was planned for the frame one interval on. Off the rhythm (delay jitter, bursts, a lost
frame, a stalled loop) the tick sends its own command, as with command first off (docs/design.md:
controller decisions)."""

MOCAP_IDLE_PERIODS = 2.0
"""Ticking on mocap, the loop also ticks when no datagram came for this many
periods of controller.rate_hz (heartbeats, failsafes, a lost mocap)."""


EVENTS_KEPT = 1000  # recent (t, event) pairs kept; stats.events.total counts them all

BALL_SOURCE_REPORT_S = 5.0
"""While the configured ball source (natnet.ball_source) finds nothing to read in the stream, the
loop says so this often [s of loop time], naming what the stream does carry; and once after the
first BALL_SOURCE_FIRST_S of frames."""
BALL_SOURCE_FIRST_S = 2.0

BALL_PATH_STD_POINTS = 4
"""Points along the ball's predicted path whose position std each record holds (``ball_path_std``)."""
BALL_PATH_HORIZON_S = 1.0
"""The ball's predicted path runs to the interception time, or this far ahead when none is [s]."""
_PATH_STD_FRACTIONS = np.linspace(0.0, 1.0, BALL_PATH_STD_POINTS + 1)


@dataclass
class LoopStats:
    """Counters and timings the loop keeps about itself, in memory that does not grow with flight time
    (timings as streaming quantiles: p50/p99 within 0.5 % of the exact value; see gcs.streaming_stats)."""

    ticks: int = 0
    frames: int = 0
    late_ticks: int = 0
    skipped_ticks: int = 0
    rejected_vehicle_poses: int = 0
    rejected_ball_samples: int = 0
    invalid_tracking: int = 0
    send_errors: int = 0
    clock_steps: int = 0
    frames_coalesced: int = 0
    """Frames read in a tick together with a newer one: they got no command of their own."""
    answered_on_arrival: int = 0
    """Frames answered at once with the last tick's command law (controller.command_first)."""
    off_rhythm: int = 0
    """Newest frames of a tick that came off the frame rhythm (FRAME_RHYTHM_TOLERANCE), or with others:
    with controller.command_first, the tick sent its own command for them."""
    mocap_timeouts: int = 0
    """Ticks on the idle deadline when ticking on mocap (no datagram for MOCAP_IDLE_PERIODS)."""
    frames_by_arrival: int = 0
    """Frames timed by their arrival, their server stamp unusable (else: by their mid-exposure stamp)."""
    frame_clock_resets: int = 0
    """Times the server-to-local clock offset was re-based (the server's stamps jumped or went back)."""
    ball_markers_dropped: int = 0
    """Unlabeled markers the marker tracker dropped as bad input (non-finite, absurd, over its bound)."""
    ball_source_silent_s: float = 0.0
    """Longest stretch [s] the configured ball source found nothing in the stream."""
    latency_clock: str = ""
    """Where latency_ms starts: "kernel arrival" (receive timestamp) or "read" (the poll that read the frame)."""
    latency_ms: QuantileSketch = field(default_factory=QuantileSketch)
    replan_ms: QuantileSketch = field(default_factory=QuantileSketch)
    events: RecentLog = field(default_factory=lambda: RecentLog(EVENTS_KEPT))


def percentiles(xs: list | QuantileSketch, qs=(50, 99)) -> dict:
    """{'p50': .., 'p99': ..} of a list of numbers (exact) or of a QuantileSketch; None when empty."""
    if isinstance(xs, QuantileSketch):
        return xs.percentiles(qs)
    if not xs:
        return {f"p{q}": None for q in qs}
    a = np.asarray(xs, dtype=float)
    return {f"p{q}": float(np.percentile(a, q)) for q in qs}


@dataclass(frozen=True)
class Arrivals:
    """What a tick found waiting on the NatNet sockets, not yet decoded."""

    datagrams: list[Datagram]
    read_wall_s: float | None
    """Wall time [s] they were read (None: nothing came)."""


@dataclass(frozen=True)
class Answer:
    """The command sent the moment a frame arrived (command first): the last tick's law on its attitude."""

    thrust_mps2: float
    body_rates_flu_radps: tuple[float, float, float]


@dataclass(frozen=True)
class TakenFrames:
    """The frames a tick decoded and gave to the estimators, as the command's latency needs them."""

    count: int
    newest_arrival_realtime_ns: int | None
    """The newest frame's kernel receive stamp (None: none, or no frames)."""
    read_wall_s: float | None
    """Wall time [s] the frames were read (None: no frames)."""


@dataclass(frozen=True)
class Decision:
    """The controller's tick: what it saw, what it decided, and how long it took."""

    inp: TickInput
    out: TickOutput
    replan_ms: float
    """Wall time of the controller's tick [ms]."""


def perform_action(link: VehicleLink, action: Action) -> None:
    """Make the MAVLink request the controller asked for; every :class:`Action` has its request."""
    match action:
        case Action.ARM:
            link.arm()
        case Action.DISARM:
            link.disarm()
        case Action.OFFBOARD:
            link.set_offboard()
        case Action.LAND:
            link.land()
        case _:
            raise ValueError(f"no request for controller action {action!r}")


class FlightLoop:
    """Estimators + controller between a NatNet client and a vehicle link."""

    def __init__(self, config: Config, natnet: NatNetClient, link: VehicleLink,
                 controller: Controller | None = None, flight_log=None, wall: WallClock = time.perf_counter,
                 log_every: int = 1) -> None:
        self.cfg = config
        self.natnet = natnet
        self.link = link
        self.controller = controller or Controller(config)
        self.ball = BallEstimator.from_config(config)
        self.vehicle = VehicleEstimator.from_config(config)
        self.ball_source = config.natnet.ball_source
        self.markers = MarkerTracker(marker_params(config), config.vehicle.g_mps2) \
            if self.ball_source == "markers" else None
        """The ball among the frame's unlabeled markers (natnet.ball_source: markers), else None."""
        self.ball_roles = [r for r, _ in ball_roles(config.natnet.ball_body)]
        """The rigid-body roles of the balls (natnet.ball_source: rigid_body), slot by slot."""
        n_slots = config.ball_markers.max_balls if self.markers is not None else len(self.ball_roles)
        self.balls = [self.ball] + [BallEstimator.from_config(config) for _ in range(n_slots - 1)]
        """One estimator per ball in flight at once (slot 0 is ``ball``; one slot unless several balls)."""
        self.ball_slots = BallSlots(n_slots)
        """Which estimator each of the marker tracker's balls feeds."""
        self.frame_clock = FrameClock()
        """Frame times from the frames' own mid-exposure stamps (gcs.io.frame_time), not their arrival."""
        self._time_note: str | None = None  # the frame-time fallback last said (said once per change)
        self._ball_read_t: float | None = None  # frame time the ball source last found something
        self._first_frame_t: float | None = None
        self._source_said_t: float | None = None  # when the silent ball source was last reported
        self.flight_log = flight_log
        self.wall = wall
        self.stats = LoopStats()
        self.M_arena_mocap = frames.rotation_rows(config.natnet.arena_from_mocap, "natnet.arena_from_mocap")
        self.M_arena_arr = np.array(self.M_arena_mocap, dtype=float)
        self.cmd_latency = config.controller.command_latency_s
        self.command_first = config.controller.command_first
        self.tick_interval_s = 1.0 / config.controller.rate_hz
        """Time between ticks [s], measured (running mean): how far ahead a tick that answered plans."""
        self._tick_interval_max_s = 2.0 * MOCAP_IDLE_PERIODS / config.controller.rate_hz
        self.frame_interval_s = 1.0 / config.controller.rate_hz
        """Time between frame arrivals [s], measured (running mean): the rhythm command first keeps to."""
        self._last_arrival: tuple[float, int] | None = None  # (arrival [s], frame number) of the last newest frame
        self._last_tick_s: float | None = None
        self._last_pose_t: float | None = None
        self._last_frame_wall: float | None = None
        self._vehicle_restarts = 0
        self._log_every = max(1, int(log_every))
        self.last_output: TickOutput | None = None
        self.clock = LoopClock(1.0 / config.controller.rate_hz, config.controller.clock_jump_s)
        """Host time -> loop time: every time below is loop time (host clock steps absorbed)."""

    # ------------------------------------------------------------------ inputs

    def _frame_time(self, frame: MocapFrame, t_arr: float, now_s: float) -> float:
        """The frame's time on the loop clock: its mid-exposure stamp through the server-to-local offset
        (gcs.io.frame_time.FrameClock), so that frames bunched after a delivery stall keep their true
        spacing; its arrival ``t_arr`` when the server gives no usable stamp (said once per change).
        Like an arrival time, it is what the estimators subtract the known mocap latency from."""
        ft = self.frame_clock.stamp(frame.exposure_server_s, t_arr)
        if ft.reset:
            self.stats.frame_clock_resets += 1
            self.stats.events.append((now_s, f"mocap frame clock re-based: {ft.reason}"))
            _log.warning("mocap frame clock re-based: %s", ft.reason)
        if ft.source == "arrival":
            self.stats.frames_by_arrival += 1
        note = ft.reason if ft.source == "arrival" else None
        if note != self._time_note:
            self._time_note = note
            text = (f"mocap frames timed by their arrival: {note}" if note is not None
                    else "mocap frames timed by their mid-exposure stamps")
            self.stats.events.append((now_s, text))
            (_log.warning if note is not None else _log.info)(text)
        return ft.t_s

    def _ingest(self, frame: MocapFrame, t: float) -> None:
        """One frame at its frame time ``t`` (the estimators subtract the known mocap latency)."""
        vb = frame.body("vehicle")
        if vb is not None:
            if not vb.tracking_valid:
                self.stats.invalid_tracking += 1
            else:
                try:
                    p = frames.arena_point_from_mocap_rows(vb.position_m, self.M_arena_mocap)
                    R = frames.R_arena_flu_rows_from_mocap_quat(vb.orientation_xyzw, self.M_arena_mocap)
                    self.vehicle.update_pose(t, p, R)
                    self._last_pose_t = t
                except ValueError:
                    self.stats.rejected_vehicle_poses += 1
        if self.markers is not None:
            if frame.markers:
                self._ball_read_t = t
            pts = frames.arena_from_mocap(np.array([m.position_m for m in frame.markers], dtype=float).reshape(-1, 3),
                                          self.M_arena_arr)
            upd = self.markers.update(t, pts)
            self.stats.ball_markers_dropped += upd.dropped
            for e in upd.events:
                self.stats.events.append((t, e))
            slot_of = self.ball_slots.assign([b.track_id for b in upd.balls], [b.track_id for b in upd.balls if b.new])
            for b in upd.balls:
                k = slot_of.get(b.track_id)
                if k is None:
                    continue
                est = self.balls[k]
                if b.new:
                    est.reset()  # a new ball: its track starts from the tracker's window
                for ts, p in b.samples:
                    self._ball_sample(ts, p, est)
                if b.new:
                    est.vouch_flight()  # judged ballistic by the tracker: no second wait for a window
            return
        for role, est in zip(self.ball_roles, self.balls):
            bb = frame.body(role)
            if bb is not None:
                self._ball_read_t = t
            if bb is not None and bb.tracking_valid:
                self._ball_sample(t, frames.arena_point_from_mocap_rows(bb.position_m, self.M_arena_mocap), est)

    def _ball_sample(self, t: float, p, est: BallEstimator) -> None:
        try:
            est.update(t, p)
        except ValueError:
            self.stats.rejected_ball_samples += 1

    def _check_ball_source(self, now_s: float) -> None:
        """Say when the configured ball source finds nothing to read: once after the first frames,
        then every BALL_SOURCE_REPORT_S while it lasts, naming what the stream carries and the option
        that would read it (a flight whose ball the stream sends otherwise must not hover in silence)."""
        t = self._last_pose_t
        if t is None:
            return
        if self._first_frame_t is None:
            self._first_frame_t = t
        since = self._ball_read_t if self._ball_read_t is not None else self._first_frame_t
        silent = t - since
        self.stats.ball_source_silent_s = max(self.stats.ball_source_silent_s, silent)
        if silent < BALL_SOURCE_FIRST_S:
            self._source_said_t = None
            return
        if self._source_said_t is not None and t - self._source_said_t < BALL_SOURCE_REPORT_S:
            return
        self._source_said_t = t
        s = self.natnet.stream_summary()
        bodies = ", ".join(f"{n or '?'} (#{i})" for i, n in s.rigid_bodies) or "none"
        if self.ball_source == "markers":
            what = "no unlabeled marker"
            others = [f"{n or '#' + str(i)}" for i, n in s.rigid_bodies
                      if i != self.natnet.body_ids.get("vehicle")]
            hint = (f"; to read the ball from a rigid body, set natnet.ball_source: rigid_body and natnet.ball_body: "
                    f"{others[0]}" if others else "")
        else:
            what = f"no rigid body {self.cfg.natnet.ball_body!r}"
            hint = ("; to read the ball from them, set natnet.ball_source: markers"
                    if s.unlabeled_markers_last_frame else "")
        text = (f"natnet.ball_source is {self.ball_source}, but the stream has carried {what} for {silent:.1f} s; it "
                f"carries rigid bodies: {bodies}, and {s.unlabeled_markers_last_frame} unlabeled markers{hint}")
        self.stats.events.append((now_s, text))
        # a warning where the stream carries what the other source would read; else (no ball yet, e.g. in
        # the thrower's hand out of view) it is said as information
        (_log.warning if hint else _log.info)(text)

    def _tick_input(self, now_s: float, ahead_s: float = 0.0) -> TickInput:
        link = self.link.state
        restarts = link.counters.vehicle_restarts
        if restarts != self._vehicle_restarts:
            self._vehicle_restarts = restarts
            self.stats.events.append((now_s, "vehicle restarted (its boot clock went back)"))
        fresh = (self._last_pose_t is not None
                 and now_s - self._last_pose_t <= self.cfg.natnet.stale_timeout_s)
        est = None
        # past the last pose the estimate is dead-reckoned on the commands; it expires when FAILSAFE stops using it
        # (the FAILSAFE may begin as late as natnet.prediction_bridge_s, in the air)
        horizon = self.cfg.natnet.airborne_stale_s + self.cfg.mission.failsafe_land_after_s
        expired = self._last_pose_t is not None and now_s - self._last_pose_t > horizon
        if self.vehicle.has_track and not expired:
            s = self.vehicle.state_at(now_s + self.cmd_latency + ahead_s)
            est = VehicleEstimate(s.t_s, np.asarray(s.position), np.asarray(s.velocity),
                                  np.asarray(s.acceleration), np.asarray(s.R))
        # the ball track expires with the stream (a ball sent untracked must not stay "in flight");
        # what a throw is, and when it ends, is the controller's throw lifecycle
        views = []
        for b in self.balls:
            b.expire(now_s)
            views.append(BallView(now_s, b.in_flight, b.landed, b.state, b.tracks))
        age = None if self._last_pose_t is None else now_s - self._last_pose_t
        return TickInput(now_s, est, fresh, self.link.vehicle_alive(now_s), bool(link.armed),
                         bool(link.offboard), views[0], age, tuple(views[1:]))

    # ------------------------------------------------------------------ tick

    def tick(self, now_s: float) -> TickOutput:
        """Read, answer, take, estimate, decide, send. ``now_s`` is the host clock [s].

        The stages in order, each a method: the loop clock; the datagrams waiting; command first's
        answer to a frame that keeps the rhythm (before anything else); the frames decoded, stamped
        and given to the estimators; the controller's input; its tick and the actions it asks for;
        its command sent (unless the frame was answered); and what nothing waits for."""
        now_s = self._advance_clock(now_s)
        arrivals = self._receive(now_s)
        answer = self._reflex(arrivals, now_s)
        taken = self._take_frames(arrivals, now_s)
        # link state as of the previous tick: its I/O waits until after the command
        inp = self._tick_input(now_s, self.tick_interval_s if answer is not None else 0.0)
        decision = self._decide(inp)
        self._request_actions(decision.out.actions)
        out = self._send_command(now_s, decision, answer, taken)
        self._after_send(now_s, decision, out)
        return out

    def _advance_clock(self, host_s: float) -> float:
        """Host time to loop time (a host clock step re-bases it, said), and the tick interval's
        running mean. The loop time [s]."""
        now_s, step = self.clock(host_s)
        if step is not None:
            self.stats.clock_steps += 1
            self.stats.events.append((now_s, f"host clock stepped by {step.step_s:+.3f} s: loop clock re-based"))
        if self._last_tick_s is not None and step is None:
            gap = now_s - self._last_tick_s
            if 0.0 < gap <= self._tick_interval_max_s:
                self.tick_interval_s += 0.1 * (gap - self.tick_interval_s)
        self._last_tick_s = now_s
        return now_s

    def _receive(self, now_s: float) -> Arrivals:
        """The datagrams waiting on the NatNet sockets, not yet decoded, and when they were read."""
        datagrams = self.natnet.receive(now_s)
        return Arrivals(datagrams, self.wall() if datagrams else None)

    def _reflex(self, arrivals: Arrivals, now_s: float) -> Answer | None:
        """Command first: a frame that keeps the rhythm is answered before anything else (see the
        module docstring). The answer sent, or None (command first off, no frame, off the rhythm, or
        :meth:`_answer` sent nothing): then the tick sends its own command."""
        if not (self.command_first and arrivals.datagrams):
            return None
        peeked = self.natnet.peek(arrivals.datagrams, "vehicle")
        if peeked is None or not self._fits_rhythm(peeked.frames_waiting, peeked.frame_number, peeked.received_s):
            return None
        return self._answer(peeked, now_s, arrivals.read_wall_s)

    def _take_frames(self, arrivals: Arrivals, now_s: float) -> TakenFrames:
        """Decode the datagrams, keep the frame rhythm, stamp each frame with its frame time and give it
        to the estimators; check the ball source; count the frames."""
        frames_in = self.natnet.take(arrivals.datagrams, now_s)
        if frames_in:
            self._keep_rhythm(frames_in)
        for f, t_arr in zip(frames_in, _arrival_times(frames_in)):
            self._ingest(f, self._frame_time(f, t_arr, now_s))
        if frames_in:
            self._check_ball_source(now_s)
        self.stats.frames += len(frames_in)
        self.stats.frames_coalesced += max(0, len(frames_in) - 1)
        if not frames_in:
            return TakenFrames(0, None, None)
        return TakenFrames(len(frames_in), frames_in[-1].arrival_realtime_ns, arrivals.read_wall_s)

    def _decide(self, inp: TickInput) -> Decision:
        """The controller's tick on ``inp``, timed (wall clock)."""
        w0 = self.wall()
        out = self.controller.tick(inp)
        w1 = self.wall()
        return Decision(inp, out, (w1 - w0) * 1e3)

    def _request_actions(self, actions: tuple[Action, ...]) -> None:
        """The MAVLink requests the controller asked for (arm, offboard, ...), before its command."""
        for action in actions:
            perform_action(self.link, action)

    def _send_command(self, now_s: float, decision: Decision, answer: Answer | None, taken: TakenFrames) -> TickOutput:
        """Tell the estimator whether the vehicle flies our setpoints, then send the tick's command,
        unless the frame was answered on arrival: the output then carries the answer. The output."""
        inp, out = decision.inp, decision.out
        # disarmed or in a mode of its own (as its heartbeat says), the vehicle ignores our setpoints:
        # the estimator must not learn its acceleration offset from them, it predicts without the model
        followed = _follows(inp.link_alive, inp.armed, inp.offboard)
        if not followed:
            try:
                self.vehicle.note_no_command(now_s)
            except ValueError as exc:
                self.stats.events.append((now_s, f"estimator refused the no-command mark: {exc}"))
        if answer is not None:
            return dataclasses.replace(out, thrust_mps2=answer.thrust_mps2,
                                       body_rates_flu_radps=answer.body_rates_flu_radps, on_arrival=True)
        if out.send:
            self._send(now_s, out.thrust_mps2, out.body_rates_flu_radps, taken.newest_arrival_realtime_ns,
                       taken.read_wall_s, lambda: followed)
        return out

    def _after_send(self, now_s: float, decision: Decision, out: TickOutput) -> None:
        """What nothing waits for: statistics, telemetry and acks, heartbeat, the flight log."""
        self.stats.replan_ms.append(decision.replan_ms)
        self.link.poll(now_s)
        self.link.send_heartbeat(now_s)
        if out.event:
            self.stats.events.append((now_s, out.event))
        self.stats.ticks += 1
        self.last_output = out
        if self.flight_log is not None and (self.stats.ticks % self._log_every == 0 or out.event
                                            or out.mode is Mode.INTERCEPT):
            self.flight_log.write(self._record(now_s, decision.inp, out))

    def _fits_rhythm(self, frames_waiting: int, frame_number: int, arrival_s: float) -> bool:
        """Whether a frame came alone, next in number to the last one taken, and one frame interval
        (within FRAME_RHYTHM_TOLERANCE) after it."""
        last = self._last_arrival
        return (last is not None and frames_waiting == 1 and frame_number == last[1] + 1
                and abs(arrival_s - last[0] - self.frame_interval_s) <= FRAME_RHYTHM_TOLERANCE * self.frame_interval_s)

    def _keep_rhythm(self, frames_in: list[MocapFrame]) -> None:
        """After a tick's frames were taken: count a newest frame off the rhythm, keep its arrival and
        number, and the interval's running mean from arrival gaps per frame number (so lost frames do
        not bias it)."""
        f = frames_in[-1]
        if not self._fits_rhythm(len(frames_in), f.frame_number, f.received_s):
            self.stats.off_rhythm += 1
        last, self._last_arrival = self._last_arrival, (f.received_s, f.frame_number)
        if last is not None:
            gap, dn = f.received_s - last[0], f.frame_number - last[1]
            if 1 <= dn <= 10 and 0.0 < gap / dn <= self._tick_interval_max_s:
                self.frame_interval_s += 0.1 * (gap / dn - self.frame_interval_s)

    def _answer(self, peeked: PeekedBody, now_s: float, w_read: float | None) -> Answer | None:
        """Command first: the last tick's law on the newest frame's attitude (read in place, before
        the frame is decoded), sent at once (see the module docstring). The command sent, or None (no
        law, no track yet, the edge refused it): then the tick sends its own."""
        if not self.vehicle.has_track:
            return None
        t_eff = now_s + self.cmd_latency
        try:
            R = frames.R_arena_flu_rows_from_mocap_quat(peeked.body.orientation_xyzw, self.M_arena_mocap)
            R = self.vehicle.carry_attitude(peeked.received_s - self.vehicle.mocap_latency_s, R, t_eff)
        except ValueError:
            return None  # the tick's estimator update rejects and counts the pose
        cmd = self.controller.reflex(t_eff, R)
        if cmd is None:
            return None

        def followed() -> bool:
            return _follows(self.link.vehicle_alive(now_s), *self.link.armed_and_offboard())

        if not self._send(now_s, cmd[0], cmd[1], peeked.arrival_realtime_ns, w_read, followed):
            return None
        self.stats.answered_on_arrival += 1
        return Answer(cmd[0], cmd[1])

    def _send(self, now_s: float, thrust: float, rates: tuple, arrival_realtime_ns: int | None,
              w_read: float | None, followed: Callable[[], bool]) -> bool:
        """Send one command, then note the frame's latency (its kernel arrival stamp, else ``w_read``, the
        wall time it was read; neither: no frame) and, where the vehicle follows our setpoints
        (``followed()``, asked after the sendto: it costs the frame nothing), the estimator's input.
        False when the edge refused the command (counted and logged; nothing was sent)."""
        try:
            sent = self.link.send_attitude_target(now_s, thrust, rates)
        except ValueError as exc:
            self.stats.send_errors += 1
            self.stats.events.append((now_s, f"command refused at the edge: {exc}"))
            return False
        try:
            if w_read is not None and sent.sent:
                self._note_latency(arrival_realtime_ns, w_read, sent.written_realtime_ns)
            if followed():
                self.vehicle.note_command(now_s, thrust, rates)  # the estimator predicts with it
        except ValueError as exc:
            self.stats.send_errors += 1
            self.stats.events.append((now_s, f"command refused at the edge: {exc}"))
        return True

    def _note_latency(self, arrival_realtime_ns: int | None, w_read: float, written_realtime_ns: int | None) -> None:
        """Newest frame's arrival to the return of the command's sendto [ms]: from the kernel's receive
        stamp to the link's stamp at the write (both CLOCK_REALTIME), else from the read to now."""
        if arrival_realtime_ns is not None and written_realtime_ns is not None:
            self.stats.latency_ms.append((written_realtime_ns - arrival_realtime_ns) * 1e-6)
            clock = "kernel arrival"
        else:
            self.stats.latency_ms.append((self.wall() - w_read) * 1e3)
            clock = "read"
        if self.stats.latency_clock != clock:
            if self.stats.latency_clock:
                _log.warning("latency now measured from the frame's %s (was: %s)", clock, self.stats.latency_clock)
            self.stats.latency_clock = clock

    def _record(self, now_s: float, inp: TickInput, out: TickOutput) -> dict:
        """The flight log's line for this tick (also what ``gcs.live`` shows). Arena frame (z up) and SI
        units throughout. Besides the command, the plan and the timings:

        - ``p``, ``v``, ``a``: the vehicle estimate at its time (the command-effect time);
          ``q_xyzw``: its attitude at that time, the rotation of the FLU body in the arena frame as a
          scalar-last unit quaternion (x, y, z, w): the mocap-measured attitude the estimate holds
          (carried with the commanded rates from the frame to that time);
        - several balls (``ball_markers.max_balls``): ``balls``, every ball in flight (throw id, position
          predicted now), and while a chain is flown ``chain``: its path to rest (40 points), its
          interceptions' targets and times [s after ``t0``] and labels;
        - while a throw is in flight: ``ball`` and ``ball_v``, the ball's predicted position [m] and
          velocity [m/s] now (from the throw's snapshot, as the controller predicts), ``ball_drag``
          (k [1/m]), ``throw`` (its id); ``ball_cov``, the 3x3 covariance [m^2] of that position, and
          ``ball_path_std``, ``[t_s, std_m]`` of the predicted position (std: root of the covariance's
          trace) at BALL_PATH_STD_POINTS times evenly spaced from now to the path's end (the
          interception time when it is ahead, else BALL_PATH_HORIZON_S on): the snapshot's
          covariance carried by ``ThrowStatus.position_covariances``.
        """
        v = inp.vehicle
        plan = out.plan
        rec = dict(t_s=now_s, mode=out.mode.value, reason=out.reason, event=out.event or None,
                   thrust=out.thrust_mps2, rates=list(out.body_rates_flu_radps),
                   t_hat=out.t_hat_s, target=list(out.target_m) if out.target_m else None,
                   latency_ms=self.stats.latency_ms.last, replan_ms=self.stats.replan_ms.last)
        if v is not None:
            rec.update(p=v.position.tolist(), v=v.velocity.tolist(), a=v.acceleration.tolist(),
                       q_xyzw=list(frames.quat_xyzw_from_matrix_rows(v.R.tolist())))
        th = out.throw
        if th is not None and th.in_flight:
            t_end = out.t_hat_s if out.t_hat_s is not None and out.t_hat_s > now_s else now_s + BALL_PATH_HORIZON_S
            times = now_s + (t_end - now_s) * _PATH_STD_FRACTIONS
            pred = th.position_covariances(times)
            rec["ball"] = pred.position_m.tolist()
            rec["ball_v"] = pred.velocity_mps.tolist()
            rec["ball_drag"] = float(th.snapshot.drag)
            rec["throw"] = th.throw_id
            cov = pred.covariances_m2.tolist()
            rec["ball_cov"] = cov[0]
            rec["ball_path_std"] = [[t, math.sqrt(max(c[0][0] + c[1][1] + c[2][2], 0.0))]
                                    for t, c in zip(times[1:].tolist(), cov[1:])]
        if out.throws:  # several balls: every lifecycle's ball in flight, predicted now
            rec["balls"] = [dict(throw=st.throw_id, p=st.predict(np.array([now_s]))[0].tolist())
                            for st in out.throws if st.in_flight]
        if out.chain is not None:
            rec["chain"] = dict(path=out.chain.path(40).tolist(), t0=v.t_s if v is not None else now_s,
                                targets=[list(x.target_m) for x in out.chain.interceptions],
                                t_s=[x.t_s for x in out.chain.interceptions],
                                labels=[x.label for x in out.chain.interceptions])
        if plan is not None:
            rec["plan"] = dict(status=plan.status.value, reason=plan.reason, c_x=plan.c_x, c_z=plan.c_z,
                               time_to_rest=plan.time_to_rest, max_body_rate=plan.max_body_rate,
                               path=plan.path(20).tolist() if plan.ok else None,
                               t0=v.t_s if v is not None else now_s)
        if out.timing is not None:
            rec["candidates"] = [dict(t=c.t_s, p=list(c.position), feasible=c.feasible, status=c.status)
                                 for c in out.timing.candidates]
        return rec


def marker_params(config: Config) -> MarkerTrackerParams:
    """The marker tracker's parameters: ball_markers.* from the config, the rest its defaults."""
    bm = config.ball_markers
    return MarkerTrackerParams(noise_std_m=bm.noise_std_m, min_frames=bm.min_frames, min_speed_mps=bm.min_speed_mps,
                               gate_m=bm.gate_m, gate_max_m=max(MarkerTrackerParams.gate_max_m, bm.gate_m),
                               max_fit_frames=max(MarkerTrackerParams.max_fit_frames, bm.min_frames),
                               ball_expiry_s=bm.ball_expiry_s, max_balls=bm.max_balls)


def _follows(link_alive: bool, armed: bool, offboard: bool) -> bool:
    """Whether the vehicle flies our setpoints: armed and in offboard, as its heartbeat says (with the
    heartbeat lost we cannot know, and keep predicting with what we sent)."""
    return not link_alive or (armed and offboard)


def _arrival_times(frames_in: list[MocapFrame]) -> list[float]:
    """Arrival times for frames read in one poll (which all carry the poll's time).

    Frames that queued up while the loop was busy arrived earlier than the
    poll. With kernel receive timestamps their `received_s` already say when;
    without, spread them back by their server timestamps (or by 0.1 ms each
    when those are unusable), so the estimators see strictly increasing times.
    """
    n = len(frames_in)
    if n <= 1:
        return [f.received_s for f in frames_in]
    arrivals = [f.received_s for f in frames_in]
    if all(f.arrival_realtime_ns is not None for f in frames_in) and all(b > a for a, b in zip(arrivals, arrivals[1:])):
        return arrivals
    now = frames_in[-1].received_s
    ts = [f.server_timestamp_s for f in frames_in]
    if all(math.isfinite(x) for x in ts) and all(b > a for a, b in zip(ts, ts[1:])) and ts[-1] - ts[0] < 1.0:
        return [now - (ts[-1] - x) for x in ts]
    return [now - 1e-4 * (n - 1 - i) for i in range(n)]


def run_realtime(loop: FlightLoop, duration_s: float | None, should_stop: Callable[[], bool],
                 clock: WallClock = time.monotonic, on_tick: Callable[[TickOutput], None] | None = None) -> None:
    """Run the loop in real time until `duration_s` or `should_stop()`.

    ``controller.tick_source: mocap``: sleep until a datagram arrives on one of
    the NatNet client's sockets (`NatNetClient.data_filenos`) and tick at once,
    so a frame waits for nothing; with no datagram for MOCAP_IDLE_PERIODS
    periods of ``controller.rate_hz`` tick anyway. Impossible without a socket
    to wait on (an in-memory transport): that raises, it does not fall back.
    ``fixed``: tick at ``rate_hz`` on a drift-free schedule, skipping (and
    counting) ticks rather than queueing them when late.

    The heap as it stands when the flight starts (numpy, scipy, pymavlink, the
    compiled planner: some 150 000 objects) is frozen out of the garbage
    collector until this returns: a full collection of it stalls a tick for
    ~150 ms on the shared 2-core machine (measured; objects made during the
    flight are still collected).
    """
    with frozen_heap():
        if loop.cfg.controller.tick_source == "mocap":
            _run_on_mocap(loop, duration_s, should_stop, clock, on_tick)
        else:
            _run_fixed_rate(loop, duration_s, should_stop, clock, on_tick)


@contextlib.contextmanager
def frozen_heap() -> Iterator[None]:
    """The heap as it stands frozen out of the garbage collector while the block runs (a flight:
    see :func:`run_realtime`); objects made inside are still collected."""
    gc.collect()
    gc.freeze()
    try:
        yield
    finally:
        gc.unfreeze()


def _run_on_mocap(loop: FlightLoop, duration_s: float | None, should_stop: Callable[[], bool],
                  clock: WallClock, on_tick: Callable[[TickOutput], None] | None) -> None:
    idle_s = MOCAP_IDLE_PERIODS / loop.cfg.controller.rate_hz
    fds = loop.natnet.data_filenos()
    if not fds:
        raise RuntimeError("controller.tick_source is mocap, but the NatNet client has no socket to wait on "
                           "(in-memory transport?); use tick_source: fixed or a UDP transport")
    _log.info("ticking on mocap datagrams (sockets %s), idle tick after %.1f ms", fds, idle_s * 1e3)
    t_start = last_tick = clock()
    while not should_stop():
        now = clock()
        if duration_s is not None and now - t_start >= duration_s:
            break
        # asked afresh each time: a multicast join adds a socket, a re-join may reuse a closed one's number
        ready, _, _ = select.select(loop.natnet.data_filenos(), [], [], max(0.0, last_tick + idle_s - now))
        if not ready:
            loop.stats.mocap_timeouts += 1
        last_tick = clock()
        out = loop.tick(last_tick)
        if on_tick is not None:
            on_tick(out)


def _run_fixed_rate(loop: FlightLoop, duration_s: float | None, should_stop: Callable[[], bool],
                    clock: WallClock, on_tick: Callable[[TickOutput], None] | None) -> None:
    period = 1.0 / loop.cfg.controller.rate_hz
    t_start = clock()
    next_t = t_start
    while not should_stop():
        now = clock()
        if duration_s is not None and now - t_start >= duration_s:
            break
        if now < next_t:
            time.sleep(next_t - now)
        now = clock()
        if now - next_t > period:
            missed = int((now - next_t) / period)
            loop.stats.skipped_ticks += missed
            loop.stats.late_ticks += 1
            next_t += missed * period
        next_t += period
        out = loop.tick(now)
        if on_tick is not None:
            on_tick(out)
