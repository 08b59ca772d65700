"""The simulated arena: vehicle, ball, thrower, autopilot, MAVLink endpoint, NatNet server.

One :class:`World` owns every part and steps them together at the physics rate
on its own clock: ``step_until(t_s)`` runs lockstep on a virtual clock (tests,
lockstep SITL), :meth:`World.run_realtime` follows the wall clock. Every
socket is a :class:`~gcs.io.transport.DatagramTransport`, so the same world
runs over loopback UDP or over a :class:`~gcs.io.transport.MemoryNetwork`.

The hit decision uses true states on the continuous path between physics
steps (closest approach of the linearised relative motion within each step).
A ball that enters the hit radius flies on until its closest approach to the
hit point, which is the reported distance (the entry distance is kept too);
then it is knocked.

Arena behaviours (``sim.thrower`` / ``sim.mocap`` options, all seeded): the
ball before release hidden or visible in a moving hand, hidden for a while
after release, lying visible after it comes down or sent untracked,
in-flight occlusions and tracking-invalid bursts. As a real OptiTrack arena
streams it (``sim.mocap.ball_as: marker``): the ball as one unlabeled marker of
the labeled-marker list, absent while unseen, with ids that change when it is
lost and found; stray reflections, a marker on the thrower's hand and ghost
markers beside it; delivery stalls after which the held frames come bunched
(or are lost), every frame stamped with its own capture time.

For the harness, each ThrowResult carries the truth at a reaction point
(TRUTH_REACTION_S after release): ball and vehicle state, from which a
feasibility check can be run on the true path.

Bursts (``sim.thrower.burst`` > 1): a throw releases several balls, the first
as a single throw does, each next one ``burst_gap_s`` after the one before.
The later balls fly and are decided like the first (each its own
ThrowResult, hit or miss from true states, knocked after a hit), are hidden
until their release (whatever ``before_release``) and are streamed as further
unlabeled markers or, as rigid bodies, as ``ball2``, ``ball3``, ...; their
mocap noise comes from a stream of their own and the in-flight artefacts
(occlusions, invalid bursts, ghosts beside the ball) act on the first ball
only. The next throw waits until every ball of a burst is decided.
"""

from __future__ import annotations

import collections
import json
import math
import time
from dataclasses import asdict, dataclass
from typing import Callable, Deque, Sequence

import numpy as np

from gcs.io.signing import signing_from_file
from gcs.io.transport import DatagramTransport, MemoryNetwork, UdpTransport
from gcs.streaming_stats import RecentLog
from sim_bridge.ardupilot import ArduCopter
from sim_bridge.ardupilot_link import ArduPilotLink
from sim_bridge.autopilot import Autopilot, Severity
from sim_bridge.ball import BallParams, BallState, step_ball
from sim_bridge.config import SitlConfig, default_sitl_config
from sim_bridge import sim_frames
from sim_bridge.mocap_server import BodyPose, MocapServer, MocapServerConfig
from sim_bridge.natnet_encoder import LabeledMarker
from sim_bridge.quad import Quad, QuadInput, QuadParams, QuadState, rotation_exp
from sim_bridge.thrower import Thrower, Throw
from sim_bridge.vehicle_link import VehicleLink, parse_address

READY_SPEED_MPS = 0.2
"""Automatic throws wait until the vehicle is slower than this [m/s] ..."""
READY_RADIUS_M = 0.3
"""... and this close to the hover point [m] ..."""
READY_MIN_HEIGHT_M = 0.2
"""... and airborne (higher than this) ..."""
READY_SETTLE_S = 0.5
"""... continuously for this long [s]."""
THROW_TIMEOUT_S = 10.0
"""A throw whose ball has not landed after this long ends as a miss [s]."""
RESULTS_KEPT = 1000
"""Latest throw results kept in World.results (results.total and World.hits count them all)."""
TRUTH_REACTION_S = 0.1
"""The truth of a throw (ball and vehicle state) is recorded this long after release [s]: a realistic
reaction point for a feasibility check on true states."""
UNLABELED_PARAMS = 0x12
"""sMarker params of an unlabeled marker Motive solved from the point cloud (unlabeled 0x10 | point-cloud
solved 0x02), as in the Motive 2.1 capture pn_frame_v3."""
MARKER_ID_FIRST = 50000
"""Unlabeled marker ids count up from here (Motive's were 50007 and the like), model id 0 in the high bits."""
MARKER_ID_SPAN = 15000
"""... and wrap after this many, staying within the 16-bit member id."""
HAND_MARKER_OFFSET_M = (0.0, 0.0, -0.07)
"""The hand marker sits this far from the ball's centre while holding it (arena frame) [m]."""
HAND_MARKER_SIZE_M = 0.014
HAND_FOLLOW_THROUGH_S = 0.04
"""After release the hand decelerates from the release velocity with this time constant [s] (it
travels v * this and stops: nothing like a ballistic path)."""
GHOST_NEAR_FRACTION = 0.3
"""Share of ghosts that appear near the ball or the vehicle (the rest anywhere in the arena volume)."""


@dataclass(frozen=True)
class ThrowResult:
    """One result per throw, decided on true states."""

    throw_index: int
    hit: bool
    distance_m: float
    """Closest approach of the ball centre to the hit point on the continuous path [m] (for a hit, the
    ball flies on through the hit radius to it)."""
    time_s: float
    """When the closest approach happened (world clock) [s]."""
    drag_per_m: float
    release_time_s: float
    aim_point_m: tuple[float, float, float]
    entry_distance_m: float | None = None
    """For a hit: the distance in the physics step where the ball entered the hit radius [m] (just inside the
    radius: not a measure of accuracy)."""
    release_position_m: tuple[float, float, float] | None = None
    release_velocity_mps: tuple[float, float, float] | None = None
    truth_time_s: float | None = None
    """World time of the truth record, TRUTH_REACTION_S after release (None: the throw ended before) [s]."""
    truth_ball_position_m: tuple[float, float, float] | None = None
    truth_ball_velocity_mps: tuple[float, float, float] | None = None
    truth_vehicle_position_m: tuple[float, float, float] | None = None
    truth_vehicle_velocity_mps: tuple[float, float, float] | None = None
    truth_vehicle_acceleration_mps2: tuple[float, float, float] | None = None
    """True acceleration: thrust along the body z axis, gravity and the linear drag [m/s^2]."""
    burst_index: int | None = None
    """1-based burst of this ball (None: sim.thrower.burst 1)."""
    ball_in_burst: int | None = None
    """1-based place of the ball in its burst (None: not a burst)."""

    @property
    def text(self) -> str:
        word = "HIT" if self.hit else "MISS"
        entry = f" (entered {self.entry_distance_m:.3f} m)" if self.entry_distance_m is not None else ""
        ball = f" (burst {self.burst_index} ball {self.ball_in_burst})" if self.burst_index is not None else ""
        return f"{word} throw {self.throw_index}{ball} closest {self.distance_m:.3f} m{entry}"


@dataclass(frozen=True)
class StepStart:
    """The true state at the start of a physics step: a frame captured inside the step is interpolated
    from it to its stamp (``World._true_at``)."""

    t_s: float
    vehicle_position_m: np.ndarray
    R_arena_flu: np.ndarray
    ball_position_m: np.ndarray
    burst_positions_m: dict[int, np.ndarray]
    """A burst's later balls in flight, by their index in the burst."""


@dataclass
class BurstBall:
    """A burst's later ball (mutable, the world's): its throw, when it is released (physics step) and
    its flight as the hit decision follows it; ``tracked``: the mocap sees it (from its release)."""

    throw: Throw
    release_k: int
    ball: BallState | None = None
    params: BallParams | None = None
    phase: str = "hold"  # hold (not released yet) -> flight -> done (decided; it falls on, visible)
    tracked: bool = False
    min_dist: float = math.inf
    min_t: float = 0.0
    entry_dist: float | None = None
    truth: dict | None = None


def closest_approach(r0: np.ndarray, r1: np.ndarray) -> tuple[float, float]:
    """Minimum of |r0 + s (r1 - r0)| over s in [0, 1]: (distance, s)."""
    d = r1 - r0
    dd = float(d @ d)
    s = 0.0 if dd <= 0.0 else min(max(-float(r0 @ d) / dd, 0.0), 1.0)
    return float(np.linalg.norm(r0 + s * d)), s


class World:
    """Everything on the vehicle and arena side, stepped on one clock.

    Transports: pass ``network`` to put every endpoint on a MemoryNetwork
    (addresses from the config), or pass ``mavlink_transport`` /
    ``mocap_transport`` explicitly; by default real UDP sockets are bound
    (MAVLink at ``sim.link.bind_address``, NatNet at ``sim.mocap``'s address).
    """

    def __init__(self, cfg: SitlConfig | None = None, *, network: MemoryNetwork | None = None,
                 mavlink_transport: DatagramTransport | None = None,
                 mocap_transport: DatagramTransport | None = None,
                 initial_state: QuadState | None = None, max_throws: int | None = None,
                 results_file: str | None = None, seed: int | None = None) -> None:
        self.cfg = cfg = cfg or default_sitl_config()
        sv, sm, st, sl = cfg.sim.vehicle, cfg.sim.mocap, cfg.sim.thrower, cfg.sim.link
        self.dt_s = 1.0 / sv.physics_rate_hz
        self._k = 0
        self._owned: list[DatagramTransport] = []

        self.params = QuadParams.from_config(cfg)
        start = initial_state or QuadState.at_rest(sv.start_position_m)
        self.quad = Quad(self.params, start)
        self._boot_s = 0.0  # world time of the autopilot's (last) boot: its own clock starts there
        self._booting_until: float | None = None
        self.reboots = 0

        def endpoint(given: DatagramTransport | None, addr: tuple[str, int]) -> DatagramTransport:
            if given is not None:
                return given
            t = network.endpoint(addr) if network is not None else UdpTransport(addr)
            self._owned.append(t)
            return t

        mav_t = endpoint(mavlink_transport, parse_address(sl.bind_address))
        try:
            mocap_t = endpoint(mocap_transport, (sm.server_ip, sm.command_port))
        except OSError:
            self.close()
            raise
        self.ned_from_arena = np.asarray(cfg.arena.ned_from_arena, dtype=float)
        self.arena_from_mocap = np.asarray(cfg.natnet.arena_from_mocap, dtype=float)
        self._boot_vehicle(mav_t)
        multicast = sm.transport == "multicast"
        try:  # in UDP, the server opens and sets up its own multicast sender
            mocap_data_t = endpoint(None, (sm.server_ip, 0)) if multicast and network is not None else None
            self.mocap = MocapServer(
                MocapServerConfig(host=sm.server_ip, command_port=sm.command_port, version=tuple(sm.natnet_version),
                                  bodies=(("vehicle", 1),) if sm.ball_as == "marker" else
                                  (("vehicle", 1), ("ball", 2)) + tuple((f"ball{i}", i + 1)
                                                                          for i in range(2, st.burst + 1)),
                                  frame_rate_hz=sm.rate_hz,
                                  multicast_group=sm.multicast_group if multicast else None,
                                  data_port=sm.data_port, multicast_interface=sm.multicast_interface or None,
                                  multicast_ttl=sm.multicast_ttl),
                transport=mocap_t, data_transport=mocap_data_t)
        except OSError:
            self.close()
            raise

        base_seed = st.seed if seed is None else seed
        self.thrower = Thrower(st, cfg.arena.hover_point_m, cfg.vehicle.g_mps2, self.dt_s, seed=base_seed)
        self._mocap_rng = np.random.default_rng([base_seed, 1])
        self._burst_mocap_rng = np.random.default_rng([base_seed, 6])  # later balls of bursts: their own noise
        self.burst_balls: list[BurstBall] = []
        """The current (or last) burst's later balls (empty with sim.thrower.burst 1)."""
        self.hover_point_m = np.asarray(cfg.arena.hover_point_m, dtype=float)
        self.ball_params = BallParams(cfg.vehicle.g_mps2, 0.0, st.ball_radius_m)
        self.ball = BallState(self.thrower.idle_position_m(), np.zeros(3), on_floor=False)
        self.ball_tracked = False
        """False while the mocap cannot see the ball at all (hidden hand, untracked after landing)."""
        self.throw: Throw | None = None
        """The current (or last) throw."""
        self._phase = "idle"  # idle -> hold -> flight -> idle
        self._release_k = 0
        self._min_dist = math.inf
        self._min_t = 0.0
        self._entry_dist: float | None = None   # set while the ball passes through the hit radius
        self._visible_from_s = 0.0              # hidden-hand reveal delay after release
        self._hand: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # (start, wobble direction, -)
        self._arena_rng = np.random.default_rng([base_seed, 2])  # arena behaviours: own stream
        self._occluded_until_s = -math.inf
        self._occluded_at: np.ndarray | None = None
        self._burst_left = 0
        self._burst_offset = np.zeros(3)
        self._last_ball_sent: np.ndarray | None = None
        self.ball_occlusions = 0
        self.ball_invalid_bursts = 0
        self.results: RecentLog = RecentLog(RESULTS_KEPT)
        """The latest ThrowResults (results.total: every throw finished)."""
        self.hits = 0
        self.max_throws = max_throws
        self.results_file = sl.results_file if results_file is None else results_file
        self.on_result: Callable[[ThrowResult], None] | None = None
        self._ready_since: float | None = None
        self._last_release_s = -math.inf
        self._airborne_since_s: float | None = None  # when the vehicle first rose above READY_MIN_HEIGHT_M

        self._mocap_period_s = 1.0 / sm.rate_hz
        self._next_capture_s = 0.0
        self._step_start: StepStart | None = None  # the true state at the start of the step under way
        self._mocap_queue: Deque[tuple[float, float, tuple[BodyPose, ...], tuple[LabeledMarker, ...], bool]] = \
            collections.deque()
        self.mocap_frames_captured = 0
        self.mocap_frames_dropped = 0
        self._truth: dict | None = None  # the current throw's truth record (TRUTH_REACTION_S after release)

        # unlabeled markers and delivery stalls: streams of their own, so that they change nothing else
        self._marker_rng = np.random.default_rng([base_seed, 4])
        self._stall_rng = np.random.default_rng([base_seed, 3])
        self._marker_count = 0
        self._marker_ids: dict[object, int] = {}  # source -> id of its current visible stretch
        self._ghosts: list[list] = []  # [id, position (arena), size, frames left]
        self.stray_positions_m, self._stray_sizes = self._place_strays(sm.strays)
        self._hand_marker_m = self.thrower.idle_position_m() + np.array(HAND_MARKER_OFFSET_M)
        self._hand_release: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, position, velocity)
        self._stall_start_s = self._stall_end_s = 0.0
        self._stall_counted = -1.0
        self.mocap_stalls = 0
        self.mocap_frames_stalled = 0
        self.ghosts_made = 0

    # ---------------------------------------------------------------- state

    @property
    def t_s(self) -> float:
        """World clock [s] (virtual; follows the wall clock in run_realtime)."""
        return self._k * self.dt_s

    @property
    def vehicle(self) -> QuadState:
        """True vehicle state (arena frame, body FLU)."""
        return self.quad.state

    @property
    def phase(self) -> str:
        """Throw phase: 'idle' (no ball in the air), 'hold' (hidden in the hand), 'flight'."""
        return self._phase

    @property
    def hit_point_m(self) -> np.ndarray:
        return self.quad.state.hit_point_m(self.params.hit_offset_m)

    @property
    def mavlink_address(self) -> tuple[str, int]:
        return self.link.address

    @property
    def mocap_address(self) -> tuple[str, int]:
        return self.mocap.address

    def place_vehicle(self, state: QuadState, hold_input: QuadInput | None = None) -> None:
        """Teleport the vehicle (tests and lockstep starts). ``hold_input`` acts at once,
        e.g. the hover input so the command delay line does not start empty."""
        self.quad.reset(state, hold_input)

    def _boot_vehicle(self, mav_t: DatagramTransport) -> None:
        """A fresh autopilot and MAVLink endpoint: disarmed, in hold, sequence numbers from zero,
        the signing key read again (its replay state starts over, as a rebooted PX4's does)."""
        sv, sl = self.cfg.sim.vehicle, self.cfg.sim.link
        signing = signing_from_file(sl.signing_key_file, accept_unsigned_names=sl.signing_accept_unsigned)
        if self.cfg.sim.autopilot.kind == "ardupilot":
            self.autopilot = ArduCopter.from_config(self.params, self.cfg.sim.ardupilot, sl.system_id)
            link_class: type[VehicleLink] = ArduPilotLink
        else:
            self.autopilot = Autopilot.from_config(self.params, self.cfg.sim.autopilot, sv.body_rate_limit_radps)
            link_class = VehicleLink
        self.link = link_class(mav_t, self.autopilot, system_id=sl.system_id,
                                gcs_address=parse_address(sl.gcs_address), ned_from_arena=self.ned_from_arena,
                                attitude_rate_hz=sl.attitude_rate_hz, position_rate_hz=sl.position_rate_hz,
                                target_rate_hz=sl.target_rate_hz, signing=signing)

    def reboot_vehicle(self, boot_s: float) -> None:
        """The autopilot restarts now: motors off and nothing read or sent for boot_s, then it
        boots disarmed in hold, with its MAVLink sequence and boot clock (time_boot_ms) from zero.
        In the air that drops the vehicle, as a real reboot would."""
        if not (math.isfinite(boot_s) and boot_s >= 0.0):
            raise ValueError(f"reboot_vehicle: boot_s must be finite and >= 0 s, got {boot_s!r}")
        self._booting_until = self.t_s + float(boot_s)
        self.reboots += 1

    @property
    def vehicle_booting(self) -> bool:
        """True while a rebooting autopilot is silent."""
        return self._booting_until is not None

    def _boot_step(self, t: float) -> bool:
        """While booting: drop what arrives, motors off. Returns True while still booting."""
        if t < self._booting_until - 1e-9:
            while self.link.transport.recvfrom() is not None:
                pass
            self.quad.command(t, QuadInput())
            return True
        self._booting_until = None
        self._boot_s = t
        self._boot_vehicle(self.link.transport)
        return False

    # ---------------------------------------------------------------- throws

    def throw_now(self, hold_s: float | None = None) -> Throw:
        """Start a throw now: hidden in the hand for hold_s (default sim.thrower.hold_s), then released."""
        if self._phase == "flight":
            self._finish(False, self._min_dist, self._min_t)  # interrupted by a new throw: a miss
        self._end_burst()
        st = self.cfg.sim.thrower
        hold = st.hold_s if hold_s is None else float(hold_s)
        release_k = self._k + int(round(hold / self.dt_s))
        if st.burst > 1:
            left = None if self.max_throws is None else max(self.max_throws - self.thrower.count, 1)
            first, *later = self.thrower.draw_burst(release_k * self.dt_s, left)
            self.throw = first
            self.burst_balls = [BurstBall(th, int(round(th.release_time_s / self.dt_s))) for th in later]
        else:
            self.throw = self.thrower.draw(release_k * self.dt_s)
        self._release_k = release_k
        self._phase = "hold"
        self.ball_tracked = st.before_release == "hand"
        self._hand = None
        if self.ball_tracked:
            d = self._arena_rng.normal(size=3)
            p_rel, v_rel = np.array(self.throw.release_position_m), np.array(self.throw.release_velocity_mps)
            w = min(st.windup_s, hold)
            self._hand = (p_rel - 0.5 * v_rel * w, d / max(float(np.linalg.norm(d)), 1e-9), np.array([w]))
        self.ball = BallState(self._hand_position(release_k * self.dt_s - self.t_s), np.zeros(3), on_floor=False)
        if release_k <= self._k:
            self._release()
        return self.throw

    def _hand_position(self, tau_s: float) -> np.ndarray:
        """The ball in the hand tau_s before release: wobble, then a uniform wind-up to the release velocity."""
        th = self.throw
        assert th is not None
        p_rel = np.array(th.release_position_m)
        if self._hand is None:
            return p_rel
        start, direction, (w,) = self._hand
        st = self.cfg.sim.thrower
        if tau_s <= w:
            v_rel = np.array(th.release_velocity_mps)
            return p_rel - v_rel * tau_s + 0.5 * (v_rel / w) * tau_s * tau_s
        # zero with zero slope where the wind-up starts: no jump into it
        return start + st.hand_wobble_m * 0.5 * (1.0 - math.cos(2.0 * math.pi * st.hand_wobble_hz * (tau_s - w))) \
            * direction

    def launch_ball(self, position_m, velocity_mps, drag_per_m: float = 0.0) -> Throw:
        """Release a crafted ball now (tests): it counts as a throw with its own result."""
        if self._phase == "flight":
            self._finish(False, self._min_dist, self._min_t)
        self._end_burst()
        self.thrower.count += 1
        p = tuple(map(float, position_m))
        self.throw = Throw(self.thrower.count, self.t_s, p, tuple(map(float, velocity_mps)), p, 0.0,
                           float(drag_per_m), 0.0)
        self._release_k = self._k
        self._release()
        return self.throw

    def occlude_ball(self, duration_s: float) -> None:
        """Hide the ball from the mocap for duration_s from now (sent tracking-invalid at its last seen
        position), as the configured occlusions do (tests and scripted arenas)."""
        if not (math.isfinite(duration_s) and duration_s >= 0.0):
            raise ValueError(f"occlude_ball: duration_s must be >= 0 s, got {duration_s!r}")
        self._occluded_until_s = self.t_s + float(duration_s)
        self._occluded_at = self._last_ball_sent
        self.ball_occlusions += 1

    def _release(self) -> None:
        th = self.throw
        assert th is not None
        st = self.cfg.sim.thrower
        self.ball = BallState(np.array(th.release_position_m), np.array(th.release_velocity_mps), False)
        self.ball_params = BallParams(self.cfg.vehicle.g_mps2, th.drag_per_m, st.ball_radius_m)
        hidden = self._hand is None and st.before_release == "hidden"
        self._visible_from_s = self.t_s + (st.reveal_delay_s if hidden else 0.0)
        self._hand = None
        self._truth = None
        self._hand_release = (self.t_s, np.array(th.release_position_m) + np.array(HAND_MARKER_OFFSET_M),
                              np.array(th.release_velocity_mps))
        self.ball_tracked = True
        self._phase = "flight"
        self._min_dist = math.inf
        self._min_t = self.t_s
        self._entry_dist = None
        self._last_release_s = self.t_s

    def _finish(self, hit: bool, dist: float, t: float) -> None:
        th = self.throw
        assert th is not None
        res = ThrowResult(th.index, hit, float(dist), float(t), th.drag_per_m, th.release_time_s, th.aim_point_m,
                          self._entry_dist if hit else None, th.release_position_m, th.release_velocity_mps,
                          **(self._truth or {}), burst_index=th.burst_index, ball_in_burst=th.ball_in_burst)
        self._phase = "idle"
        self._entry_dist = None
        self._publish(res)

    def _publish(self, res: ThrowResult) -> None:
        """A ball decided: kept, counted, said to the GCS, written to the results file, passed on."""
        self.results.append(res)
        self.hits += res.hit
        if not self.vehicle_booting:
            self.link.send_text(self.t_s - self._boot_s, Severity.NOTICE, res.text)
        if self.results_file:
            try:
                with open(self.results_file, "a") as fh:
                    fh.write(json.dumps(asdict(res)) + "\n")
            except OSError:
                pass  # a full disk must not stop the arena
        if self.on_result is not None:
            self.on_result(res)

    def _ready(self) -> bool:
        s, ap = self.quad.state, self.autopilot
        return (ap.armed and ap.flying_setpoints and not s.on_floor
                and s.position_m[2] > READY_MIN_HEIGHT_M
                and float(np.linalg.norm(s.velocity_mps)) < READY_SPEED_MPS
                and float(np.linalg.norm(s.position_m - self.hover_point_m)) < READY_RADIUS_M)

    def _auto_throw(self) -> None:
        if self.max_throws is not None and self.thrower.count >= self.max_throws:
            return
        first = self.cfg.sim.thrower.first_throw_after_takeoff_s
        if first >= 0.0 and self.thrower.count == 0 and self._phase == "idle":
            # the first throw at a set time after take-off, whether the vehicle hovers yet or not
            s = self.quad.state
            if self._airborne_since_s is None and not s.on_floor and s.position_m[2] > READY_MIN_HEIGHT_M:
                self._airborne_since_s = self.t_s
            if self._airborne_since_s is not None and self.t_s - self._airborne_since_s >= first - 1e-9:
                self.throw_now()
            return
        if self._phase != "idle" or self.burst_busy:
            self._ready_since = None
            return
        if not self._ready():
            self._ready_since = None
            return
        if self._ready_since is None:
            self._ready_since = self.t_s
        if (self.t_s - self._ready_since >= READY_SETTLE_S
                and self.t_s - self._last_release_s >= self.cfg.sim.thrower.interval_s):
            self.throw_now()

    # ---------------------------------------------------------------- bursts

    @property
    def burst_busy(self) -> bool:
        """A burst's later ball is still to be released or in flight (the next throw waits)."""
        return any(f.phase != "done" for f in self.burst_balls)

    def _end_burst(self) -> None:
        """A new throw: the last burst's balls still undecided end as misses (a ball not yet released
        is never thrown and has no result)."""
        for f in self.burst_balls:
            if f.phase == "flight":
                self._finish_burst_ball(f, False)
        self.burst_balls = []

    def _step_burst(self, t: float, h0: np.ndarray, s1: QuadState) -> None:
        """The later balls of a burst over the step from t: released on their step, flown, decided as
        the first ball is (closest approach of the hit point on the continuous path, knocked after a hit)."""
        st = self.cfg.sim.thrower
        h1 = s1.hit_point_m(self.params.hit_offset_m)
        for f in self.burst_balls:
            if f.phase == "hold":
                if self._k >= f.release_k:
                    th = f.throw
                    f.ball = BallState(np.array(th.release_position_m), np.array(th.release_velocity_mps), False)
                    f.params = BallParams(self.cfg.vehicle.g_mps2, th.drag_per_m, st.ball_radius_m)
                    f.phase, f.tracked, f.min_t = "flight", True, self.t_s
                continue
            assert f.ball is not None and f.params is not None
            b0 = f.ball
            b1 = f.ball = step_ball(f.params, b0, self.dt_s)
            if f.phase == "flight":
                if f.truth is None and self.t_s >= f.throw.release_time_s + TRUTH_REACTION_S - 1e-9:
                    f.truth = self._truth_record(s1, b1)
                dist, frac = closest_approach(b0.position_m - h0, b1.position_m - h1)
                if dist < f.min_dist:
                    f.min_dist, f.min_t = dist, t + frac * self.dt_s
                if f.entry_dist is None and dist <= st.hit_radius_m:
                    f.entry_dist = dist
                if f.entry_dist is not None and (frac < 1.0 or b1.on_floor):
                    f.ball = BallState(b1.position_m, np.array(s1.velocity_mps), b1.on_floor)
                    self._finish_burst_ball(f, True)
                elif f.entry_dist is None and (b1.on_floor or self.t_s - f.throw.release_time_s > THROW_TIMEOUT_S):
                    self._finish_burst_ball(f, False)
            if st.after_landing == "untracked" and f.tracked and f.ball.position_m[2] < st.untracked_below_m:
                f.tracked = False

    def _finish_burst_ball(self, f: BurstBall, hit: bool) -> None:
        th = f.throw
        self._publish(ThrowResult(th.index, hit, float(f.min_dist), float(f.min_t), th.drag_per_m, th.release_time_s,
                                  th.aim_point_m, f.entry_dist if hit else None, th.release_position_m,
                                  th.release_velocity_mps, **(f.truth or {}), burst_index=th.burst_index,
                                  ball_in_burst=th.ball_in_burst))
        f.phase = "done"

    def _burst_true_at(self, t: float, f: BurstBall) -> np.ndarray:
        """A burst ball's true position at the capture instant t [s], as :meth:`_true_at` takes the first's."""
        assert f.ball is not None
        b, start, frac = f.ball.position_m, self._step_start, self._step_fraction(t)
        b0 = None if start is None else start.burst_positions_m.get(f.throw.ball_in_burst)
        if b0 is None or frac is None:
            return b
        return b0 + frac * (b - b0)

    def _burst_poses(self, t: float, M: np.ndarray) -> list[tuple[object, np.ndarray, BodyPose]]:
        """The later balls of a burst this frame, ball 2 to ``burst``: (marker source, arena position with
        noise, body pose, tracking-valid when the mocap sees it). A ball not released yet (or not in
        this burst, or before the first) is not seen: its body is sent untracked, as the first ball's is."""
        sm, rng = self.cfg.sim.mocap, self._burst_mocap_rng
        mine = {f.throw.ball_in_burst: f for f in self.burst_balls}
        out = []
        for i in range(2, self.cfg.sim.thrower.burst + 1):
            f = mine.get(i)
            seen = f is not None and f.tracked and f.ball is not None
            pos = self._burst_true_at(t, f) if f is not None and f.ball is not None else self.thrower.idle_position_m()
            if seen and sm.ball_noise_m > 0:
                pos = pos + rng.normal(0.0, sm.ball_noise_m, 3)
            out.append((("ball", i), pos, BodyPose(f"ball{i}", sim_frames.mocap_from_arena(pos, M),
                                                   (0.0, 0.0, 0.0, 1.0), seen)))
        return out

    # ---------------------------------------------------------------- mocap

    def _capture(self, t: float) -> None:
        sm, rng = self.cfg.sim.mocap, self._mocap_rng
        self.mocap_frames_captured += 1
        p_true, R, b = self._true_at(t)
        M = self.arena_from_mocap
        p = p_true + rng.normal(0.0, sm.position_noise_m, 3) if sm.position_noise_m > 0 else p_true
        if sm.attitude_noise_rad > 0:
            R = R @ rotation_exp(rng.normal(0.0, sm.attitude_noise_rad, 3))
        if sm.ball_noise_m > 0:
            b = b + rng.normal(0.0, sm.ball_noise_m, 3)
        veh_valid = rng.random() >= sm.invalid_probability
        ball_valid = self.ball_tracked and rng.random() >= sm.invalid_probability
        b, ball_valid, ball_seen = self._ball_artifacts(t, b, ball_valid)
        dropped = rng.random() < sm.drop_probability
        vehicle = BodyPose("vehicle", sim_frames.mocap_from_arena(p, M), sim_frames.mocap_quat_xyzw(R, M), veh_valid)
        if sm.ball_as == "marker":
            bodies: tuple[BodyPose, ...] = (vehicle,)
        else:
            bodies = (vehicle, BodyPose("ball", sim_frames.mocap_from_arena(b, M), (0.0, 0.0, 0.0, 1.0), ball_valid))
        others = self._burst_poses(t, M) if self.cfg.sim.thrower.burst > 1 else []
        if sm.ball_as != "marker":
            bodies += tuple(pose for _, _, pose in others)
        seen_others = [(src, pos) for src, pos, pose in others if pose.tracking_valid] if sm.ball_as == "marker" else []
        markers = self._markers(t, b if sm.ball_as == "marker" and ball_seen else None, seen_others)
        due, stall_dropped = self._delivery(t + sm.latency_s)
        dropped = dropped or stall_dropped
        self.mocap_frames_dropped += dropped
        self._mocap_queue.append((due, t, bodies, markers, dropped))

    def _ball_artifacts(self, t: float, b: np.ndarray, valid: bool) -> tuple[np.ndarray, bool, bool]:
        """Reveal delay, occlusions and tracking-invalid bursts (sim.mocap / sim.thrower options).

        Returns (position, tracking valid, seen): seen is whether a camera sees a marker there at all
        (False hidden, occluded, untracked or randomly lost; True also in a mislabelled burst, whose
        marker sits off the ball): the ball as a marker is sent only when seen."""
        sm, rng = self.cfg.sim.mocap, self._arena_rng
        visible = self.ball_tracked and t >= self._visible_from_s - 1e-9
        if not visible:
            return b, False, False
        if t < self._occluded_until_s:
            return (self._occluded_at if self._occluded_at is not None else b), False, False
        if self._burst_left > 0:
            self._burst_left -= 1
            return b + self._burst_offset, False, True
        if self._phase == "flight" and sm.ball_occlusion_probability > 0 \
                and rng.random() < sm.ball_occlusion_probability:
            self.ball_occlusions += 1
            self._occluded_until_s = t + rng.uniform(*sm.ball_occlusion_s)
            self._occluded_at = self._last_ball_sent
            return (self._occluded_at if self._occluded_at is not None else b), False, False
        if sm.ball_invalid_burst_probability > 0 and rng.random() < sm.ball_invalid_burst_probability:
            self.ball_invalid_bursts += 1
            lo, hi = sm.ball_invalid_burst_frames
            self._burst_left = int(rng.integers(lo, hi + 1)) - 1
            d = rng.normal(size=3)
            self._burst_offset = rng.uniform(0.1, 0.3) * d / max(float(np.linalg.norm(d)), 1e-9)
            return b + self._burst_offset, False, True
        if valid:
            self._last_ball_sent = b
        return b, valid, valid

    # ---------------------------------------------------------------- unlabeled markers

    def _place_strays(self, n: int) -> tuple[np.ndarray, np.ndarray]:
        """n fixed reflections, in turn on the floor, on a wall (just outside the volume) and near the
        thrower (where throws are released from), seeded."""
        rng = self._marker_rng
        lo, hi = np.asarray(self.cfg.arena.volume_min_m, float), np.asarray(self.cfg.arena.volume_max_m, float)
        st = self.cfg.sim.thrower
        out = np.zeros((n, 3))
        for i in range(n):
            kind = i % 3
            if kind == 0:  # floor: a shiny spot, anywhere under or around the volume
                out[i] = (rng.uniform(lo[0] - 0.5, hi[0] + 0.5), rng.uniform(lo[1] - 0.5, hi[1] + 0.5), 0.003)
            elif kind == 1:  # a wall (a fitting, a screw head) beyond one side of the volume
                axis = int(rng.integers(0, 2))
                side = hi[axis] + 0.3 if rng.random() < 0.5 else lo[axis] - 0.3
                other = 1 - axis
                out[i, axis] = side
                out[i, other] = rng.uniform(lo[other], hi[other])
                out[i, 2] = rng.uniform(0.1, max(hi[2], 0.2))
            else:  # near the thrower: at a release distance from the hover point, around release height
                heading = rng.uniform(-math.pi, math.pi)
                d = rng.uniform(*st.distance_m) + rng.uniform(0.2, 0.6)
                out[i] = (self.hover_point_m[0] + d * math.cos(heading), self.hover_point_m[1] + d * math.sin(heading),
                          rng.uniform(0.3, st.release_height_m[1] + 0.3))
        return out, rng.uniform(0.006, 0.025, n)

    def _marker_id(self, source: object) -> int:
        """The id of source's marker this frame: the id of its visible stretch, a new one when it was
        absent in the last frame or, with marker_id_change_probability, spontaneously."""
        p = self.cfg.sim.mocap.marker_id_change_probability
        cur = self._marker_ids.get(source)
        if cur is None or (p > 0.0 and self._marker_rng.random() < p):
            cur = self._marker_ids[source] = self._new_marker_id()
        return cur

    def _new_marker_id(self) -> int:
        self._marker_count += 1
        return MARKER_ID_FIRST + (self._marker_count - 1) % MARKER_ID_SPAN  # model id 0: the high bits stay 0

    def _hand_marker_position(self, t: float) -> np.ndarray:
        """The hand: with the ball until release (its wobble and wind-up, or waiting at the release point),
        then a short follow-through that stops near the release point; it stays where it stopped."""
        if self._phase == "hold" and self.throw is not None:
            tau = max(self._release_k * self.dt_s - t, 0.0)
            self._hand_marker_m = self._hand_position(tau) + np.array(HAND_MARKER_OFFSET_M)
        elif self._hand_release is not None:
            t_rel, p_rel, v_rel = self._hand_release
            dt = max(t - t_rel, 0.0)
            self._hand_marker_m = p_rel + v_rel * HAND_FOLLOW_THROUGH_S * -math.expm1(-dt / HAND_FOLLOW_THROUGH_S)
        return self._hand_marker_m

    def _markers(self, t: float, ball_m: np.ndarray | None,
                 other_balls: Sequence[tuple[object, np.ndarray]] = ()) -> tuple[LabeledMarker, ...]:
        """This frame's unlabeled markers (mocap frame), ordered by id: the ball (ball_m, arena frame,
        None when unseen), a burst's other balls seen (source, arena position), the hand, the strays
        and the ghosts."""
        sm, st, rng = self.cfg.sim.mocap, self.cfg.sim.thrower, self._marker_rng
        M = self.arena_from_mocap
        seen: list[tuple[object, np.ndarray, float]] = []
        if ball_m is not None:
            seen.append(("ball", ball_m, 2.0 * st.ball_radius_m))
        for src, pos in other_balls:
            seen.append((src, pos, 2.0 * st.ball_radius_m))
        if st.hand_marker:
            seen.append(("hand", self._hand_marker_position(t), HAND_MARKER_SIZE_M))
        for i in range(len(self.stray_positions_m)):
            if not (sm.stray_absent_probability > 0.0 and rng.random() < sm.stray_absent_probability):
                seen.append((("stray", i), self.stray_positions_m[i], float(self._stray_sizes[i])))
        present = {src for src, _, _ in seen}
        for src in [k for k in self._marker_ids if k not in present]:
            del self._marker_ids[src]  # lost: found again, it gets a new id
        out = [LabeledMarker(self._marker_id(src), sim_frames.mocap_from_arena(pos, M), size, UNLABELED_PARAMS, 0.0)
               for src, pos, size in seen]
        out += self._ghost_markers(rng, sm.ghost_rate_hz / sm.rate_hz, ball_m)
        return tuple(sorted(out, key=lambda m: m.marker_id))

    def _ghost_markers(self, rng: np.random.Generator, mean_new: float, ball_m: np.ndarray | None) -> list:
        """Ghosts (a false match of rays): Poisson-many new ones per frame, each 1-3 frames long, each its id."""
        if mean_new > 0.0:
            lo = np.asarray(self.cfg.arena.volume_min_m, float)
            hi = np.asarray(self.cfg.arena.volume_max_m, float)
            for _ in range(int(rng.poisson(mean_new))):
                u = rng.random()
                d = rng.normal(size=3)
                d /= max(float(np.linalg.norm(d)), 1e-9)
                if u < 0.5 * GHOST_NEAR_FRACTION and ball_m is not None:
                    pos = ball_m + rng.uniform(0.03, 0.3) * d
                elif u < GHOST_NEAR_FRACTION:
                    pos = self.quad.state.position_m + rng.uniform(0.1, 0.4) * d
                else:
                    pos = rng.uniform(lo, hi)
                self._ghosts.append([self._new_marker_id(), pos, float(rng.uniform(0.008, 0.02)),
                                     int(rng.integers(1, 4))])
                self.ghosts_made += 1
        M = self.arena_from_mocap
        out = [LabeledMarker(g[0], sim_frames.mocap_from_arena(g[1], M), g[2], UNLABELED_PARAMS, 0.0)
               for g in self._ghosts]
        for g in self._ghosts:
            g[3] -= 1
        self._ghosts = [g for g in self._ghosts if g[3] > 0]
        return out

    # ---------------------------------------------------------------- delivery

    def _delivery(self, due_s: float) -> tuple[float, bool]:
        """Delivery stalls (sim.mocap.stall_*): (when the frame is sent, lost on the wire). A frame due
        inside a stall waits for its end (burst) or is numbered and lost (drop); its stamps stay its
        capture time either way."""
        sm = self.cfg.sim.mocap
        if sm.stall_every_s <= 0.0:
            return due_s, False
        rng = self._stall_rng
        while due_s >= self._stall_end_s:  # the next stall window after this one
            start = self._stall_end_s + float(rng.exponential(sm.stall_every_s))
            self._stall_start_s, self._stall_end_s = start, start + float(rng.uniform(*sm.stall_s))
        if due_s < self._stall_start_s:
            return due_s, False
        self.mocap_frames_stalled += 1
        if self._stall_counted != self._stall_start_s:
            self._stall_counted = self._stall_start_s
            self.mocap_stalls += 1
        if sm.stall_then == "burst":
            return self._stall_end_s, False
        return due_s, True

    def _step_fraction(self, t: float) -> float | None:
        """Where the capture instant t [s] lies in the physics step just taken, 0 at its start; None at its
        end (on the step grid) or before the first step: the step's end state is then taken as it is."""
        start = self._step_start
        if start is None:
            return None
        frac = (t - start.t_s) / self.dt_s
        return None if frac >= 1.0 - 1e-6 else max(frac, 0.0)

    def _true_at(self, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The true vehicle position, attitude and ball position at the capture instant t [s], which lies in
        the physics step just taken: interpolated between the step's ends. A frame is stamped with its
        capture time, so it must show the world at that time: sampled at the step's end instead, a frame
        rate that is not a divisor of the physics rate (240 or 360 Hz against 1 kHz) would show the ball
        up to one step late in a repeating pattern (7 mm at 7 m/s), which an estimator reads as a drag
        that swings with the pattern. On the step grid (frame rates dividing the physics rate) the
        step's end state is taken as it is."""
        s, b = self.quad.state, self.ball.position_m
        start, frac = self._step_start, self._step_fraction(t)
        if start is None or frac is None:
            return s.position_m, s.R_arena_flu, b
        p = start.vehicle_position_m + frac * (s.position_m - start.vehicle_position_m)
        R0 = start.R_arena_flu
        D = R0.T @ s.R_arena_flu  # the step's rotation, milliradians: its small-angle vector is exact enough
        phi = 0.5 * np.array([D[2, 1] - D[1, 2], D[0, 2] - D[2, 0], D[1, 0] - D[0, 1]])
        R = R0 @ rotation_exp(frac * phi)
        return p, R, start.ball_position_m + frac * (b - start.ball_position_m)

    def _mocap_tick(self, t: float) -> None:
        while t >= self._next_capture_s - 1e-9:
            self._capture(self._next_capture_s)
            self._next_capture_s += self._mocap_period_s
        while self._mocap_queue and self._mocap_queue[0][0] <= t + 1e-9:
            _, t_cap, bodies, markers, dropped = self._mocap_queue.popleft()
            # stamped with its capture time, however late it goes; a dropped frame is lost on the wire
            self.mocap.send_frame(bodies, t_cap, transmit=not dropped, markers=markers)

    # ---------------------------------------------------------------- stepping

    def step(self) -> None:
        """One physics step from t to t + dt, with all I/O due at t."""
        t = self.t_s
        s0 = self.quad.state
        booting = self._booting_until is not None and self._boot_step(t)
        tv = t - self._boot_s  # the autopilot's own clock: time since its boot
        if not booting:
            self.link.poll(tv, s0)
            u, texts = self.autopilot.update(tv, s0)
            if texts:
                self.link.emit(tv, texts)
            self.quad.command(t, u)
        self.mocap.service(t)

        h0 = s0.hit_point_m(self.params.hit_offset_m)
        b0 = self.ball
        self._step_start = StepStart(t, s0.position_m, s0.R_arena_flu, b0.position_m,
                                     {f.throw.ball_in_burst: f.ball.position_m for f in self.burst_balls
                                      if f.ball is not None})
        s1 = self.quad.step(t, self.dt_s)
        if self._phase == "hold":  # in the hand: moved by the hand, not by physics
            b1 = BallState(self._hand_position((self._release_k - self._k - 1) * self.dt_s), np.zeros(3), False)
        else:
            b1 = step_ball(self.ball_params, b0, self.dt_s)
        self.ball = b1
        self._k += 1
        if self._phase == "flight" and self._truth is None \
                and self.t_s >= self._last_release_s + TRUTH_REACTION_S - 1e-9:
            self._truth = self._truth_record(s1, b1)
        if self._phase == "flight":
            h1 = s1.hit_point_m(self.params.hit_offset_m)
            dist, frac = closest_approach(b0.position_m - h0, b1.position_m - h1)
            t_ca = t + frac * self.dt_s
            if dist < self._min_dist:
                self._min_dist, self._min_t = dist, t_ca
            radius = self.cfg.sim.thrower.hit_radius_m
            if self._entry_dist is None and dist <= radius:
                # inside the hit radius: a hit (entry distance: the closest approach within this first step)
                self._entry_dist = dist
            if self._entry_dist is not None and (frac < 1.0 or b1.on_floor):
                # past the closest approach: report it, then the ball is knocked (it loses its speed
                # relative to the vehicle and falls from there)
                self.ball = BallState(b1.position_m, np.array(s1.velocity_mps), b1.on_floor)
                self._finish(True, self._min_dist, self._min_t)
            elif self._entry_dist is None and (b1.on_floor or self.t_s - self._last_release_s > THROW_TIMEOUT_S):
                self._finish(False, self._min_dist, self._min_t)
        st = self.cfg.sim.thrower
        if (st.after_landing == "untracked" and self._phase != "hold" and self.ball_tracked
                and self.ball.position_m[2] < st.untracked_below_m):
            self.ball_tracked = False  # under the net / out of view: Motive sends it untracked until the next throw
        if self.burst_balls:
            self._step_burst(t, h0, s1)

        if self._phase == "hold" and self._k >= self._release_k:
            self._release()
        t1 = self.t_s
        if not booting:
            self.link.send_telemetry(t1 - self._boot_s, s1)
        self._mocap_tick(t1)
        self._auto_throw()

    def _truth_record(self, s: QuadState, b: BallState) -> dict:
        """True ball and vehicle state now (ThrowResult's truth_* fields)."""
        acc = np.zeros(3)
        if not s.on_floor:
            acc = s.R_arena_flu[:, 2] * s.thrust_mps2 - np.array([0.0, 0.0, self.params.g_mps2]) \
                - self.params.linear_drag_per_s * s.velocity_mps

        def vec(x) -> tuple[float, float, float]:
            return tuple(map(float, x))  # type: ignore[return-value]
        return dict(truth_time_s=float(self.t_s), truth_ball_position_m=vec(b.position_m),
                    truth_ball_velocity_mps=vec(b.velocity_mps), truth_vehicle_position_m=vec(s.position_m),
                    truth_vehicle_velocity_mps=vec(s.velocity_mps), truth_vehicle_acceleration_mps2=vec(acc))

    def step_until(self, t_s: float) -> None:
        """Step on the virtual clock until the world time reaches t_s (to the step grid)."""
        n = int(math.floor(t_s / self.dt_s + 1e-6)) - self._k
        for _ in range(max(n, 0)):
            self.step()

    def run_for(self, duration_s: float) -> None:
        self.step_until(self.t_s + duration_s)

    def run_realtime(self, duration_s: float | None = None, should_stop: Callable[[], bool] | None = None,
                     sleep_s: float = 0.0005) -> None:
        """Follow the wall clock until duration_s has passed or should_stop() is true.

        After a stall the physics catches up (never skips); the catch-up is capped at
        0.5 s so a suspended process does not spin for minutes.
        """
        start_wall = time.monotonic()
        start_t = self.t_s
        offset = start_t
        while True:
            now = time.monotonic()
            if duration_s is not None and now - start_wall >= duration_s:
                break
            if should_stop is not None and should_stop():
                break
            target = offset + (now - start_wall)
            if target - self.t_s > 0.5:
                offset -= target - self.t_s - 0.5
                target = self.t_s + 0.5
            self.step_until(target)
            time.sleep(sleep_s)

    def close(self) -> None:
        """Close every socket this world opened (a socket whose close fails with OSError is gone
        already; anything else is a bug and is raised)."""
        self.mocap.close()  # closes its own sockets, OSError included
        for t in self._owned:
            try:
                t.close()
            except OSError:
                pass
        self._owned.clear()

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
