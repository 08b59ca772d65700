"""Vehicle velocity and acceleration from mocap poses, with the thrust model as input.

Pure: no I/O, no clock. Arena frame (z up), body FLU, SI units.

Per axis the state is (position, velocity, acceleration offset b): the
acceleration is ``u(t) + b`` with the model input

    u(t) = R(t) e_z * a(t) - g e_z

where ``a`` is the mass-normalised collective thrust the commands ask for
(delayed by the command latency, first-order lagged by
``thrust_time_constant_s``) and ``R`` is the measured attitude carried forward
with the commanded body rates. So a thrust or attitude change shows up in the
acceleration estimate as soon as it takes effect, before the position shows it;
``b`` (a slow random walk) absorbs thrust-map error, drag and hover mismatch.
While no command is known, u = 0 and b becomes a plain acceleration random walk.

Latency: a pose that arrives at host time ``t_s`` describes the vehicle at
``t_s - mocap_latency_s``; :meth:`VehicleEstimator.state_at` predicts from that
instant to the asked time with the commands sent in between (kept in a short
history), which is what the planner must start from (DESIGN section 10).

Filter: filterpy's linear ``KalmanFilter`` (9 states), predict with ``B u`` per
piece of constant command, position update gated at ``gate_sigma``.

Bounded when poses stop (mocap lost while the failsafe keeps commanding):
:meth:`VehicleEstimator.state_at` keeps its prediction at the start of the
latest command it passed (a checkpoint; continuing from it gives bit-identical
states), so each call integrates one command's span, and once a pose could
only restart the track (it would come more than ``reinit_after_s`` after the
last one) commands before the checkpoint are dropped: the history stays about
``reinit_after_s + STALE_MARGIN_S + command_history_s`` long.
"""

from __future__ import annotations

import bisect
import enum
import math
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import KalmanFilter

from gcs.config import VehicleEstimatorConfig, default_config

MAX_RATE_RADPS = 1000.0  # commands beyond this are garbage, not rates (keeps the attitude propagation finite)
STALE_MARGIN_S = 2.0
"""Prediction this far past (last pose + reinit_after_s) [s]: no pose can be that late and continue the track
(arrival times are spread back by at most 1 s, latencies are below 0.2 s), so commands before it go."""

__all__ = ["VehicleEstimator", "VehicleState", "PoseResult", "PoseStatus", "NoTrackError"]

_EZ = np.array([0.0, 0.0, 1.0])
_H = np.hstack([np.eye(3), np.zeros((3, 6))])


class NoTrackError(RuntimeError):
    """Asked for a vehicle state before the first accepted pose."""


class PoseStatus(enum.Enum):
    ACCEPTED = "accepted"
    OUTLIER = "outlier"              #: position jump beyond the gate; ignored
    REINITIALISED = "reinitialised"  #: first pose, long gap, or an outlier streak


@dataclass(frozen=True)
class PoseResult:
    """Outcome of :meth:`VehicleEstimator.update_pose`."""

    status: PoseStatus
    reason: str
    mahalanobis: float = math.nan


@dataclass(frozen=True, eq=False)
class VehicleState:
    """Estimated vehicle state at ``t_s`` (arena frame, FLU body). Arrays are read-only."""

    t_s: float                 #: host-clock time the state is for [s]
    position: np.ndarray       #: (3,) [m]
    velocity: np.ndarray       #: (3,) [m/s]
    acceleration: np.ndarray   #: (3,) [m/s^2], gravity included (zero in hover)
    R: np.ndarray              #: (3, 3) R_arena_flu, carried forward with the commanded rates
    age_s: float               #: t_s minus the capture instant of the last accepted pose [s]


_I3 = np.eye(3)
#: positions beyond this [m] are no arena's: rejected as bad input (keeps the filter arithmetic finite)
MAX_ABS_POSITION_M = 1e4
# (row, col) of the 3x3 diagonal blocks of a 9x9 matrix, block-major: block (a, b) -> (3a+i, 3b+i)
_BLK_R = np.array([3 * a + i for a in range(3) for b in range(3) for i in range(3)])
_BLK_C = np.array([3 * b + i for a in range(3) for b in range(3) for i in range(3)])
_B_R, _B_C = np.array([0, 1, 2, 3, 4, 5]), np.array([0, 1, 2, 0, 1, 2])


def _expm_so3(w: np.ndarray, h: float) -> np.ndarray:
    """exp([w]x h) by Rodrigues' formula (body rates w [rad/s], step h [s])."""
    wx, wy, wz = float(w[0]), float(w[1]), float(w[2])
    th = math.sqrt(wx * wx + wy * wy + wz * wz) * abs(h)
    if th < 1e-12:
        return _I3
    f = h / th
    x, y, z = wx * f, wy * f, wz * f
    s, c = math.sin(th), 1.0 - math.cos(th)
    return np.array([[1.0 - c * (y * y + z * z), -s * z + c * x * y, s * y + c * x * z],
                     [s * z + c * x * y, 1.0 - c * (x * x + z * z), -s * x + c * y * z],
                     [-s * y + c * x * z, s * x + c * y * z, 1.0 - c * (x * x + y * y)]])


def _axis_matrices(h: float, q_acc: float, q_jerk: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F, B, Q (9x9, 9x3, 9x9) for step h: states ordered (p xyz, v xyz, b xyz)."""
    h2, h3, h4, h5 = h * h, h ** 3, h ** 4, h ** 5
    f = np.array([1.0, h, 0.5 * h2, 0.0, 1.0, h, 0.0, 0.0, 1.0])
    F = np.zeros((9, 9))
    F[_BLK_R, _BLK_C] = np.repeat(f, 3)
    B = np.zeros((9, 3))
    B[_B_R, _B_C] = (0.5 * h2, 0.5 * h2, 0.5 * h2, h, h, h)
    q = np.array([q_acc * h3 / 3 + q_jerk * h5 / 20, q_acc * h2 / 2 + q_jerk * h4 / 8, q_jerk * h3 / 6,
                  q_acc * h2 / 2 + q_jerk * h4 / 8, q_acc * h + q_jerk * h3 / 3, q_jerk * h2 / 2,
                  q_jerk * h3 / 6, q_jerk * h2 / 2, q_jerk * h])
    Q = np.zeros((9, 9))
    Q[_BLK_R, _BLK_C] = np.repeat(q, 3)
    return F, B, Q


class VehicleEstimator:
    """Velocity/acceleration estimator with latency compensation (see module docstring)."""

    def __init__(self, config: VehicleEstimatorConfig | None = None, g_mps2: float = 9.81,
                 mocap_latency_s: float | None = None, command_latency_s: float | None = None,
                 max_step_s: float = 0.005) -> None:
        d = default_config()
        self.config: VehicleEstimatorConfig = config if config is not None else d.vehicle_estimator
        self.g_mps2 = float(g_mps2)
        self.mocap_latency_s = float(d.natnet.latency_s if mocap_latency_s is None else mocap_latency_s)
        self.command_latency_s = float(d.controller.command_latency_s if command_latency_s is None
                                       else command_latency_s)
        self.max_step_s = float(max_step_s)
        for name in ("g_mps2", "mocap_latency_s", "command_latency_s", "max_step_s"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0) or (name in ("g_mps2", "max_step_s") and v == 0.0):
                raise ValueError(f"{name} must be a finite {'positive' if name in ('g_mps2', 'max_step_s') else 'non-negative'} number, got {v!r}")
        c = self.config
        self._kf = KalmanFilter(dim_x=9, dim_z=3, dim_u=3)
        self._kf.R = np.eye(3) * c.position_std_m ** 2
        self._kf.H = _H.copy()
        self._q_acc = c.accel_noise_mps2 ** 2
        self._q_bias = c.bias_noise_mps3 ** 2
        self._q_free = c.no_input_jerk_noise_mps3 ** 2
        # command history: effect times (t_cmd + latency), thrust [m/s^2], rates FLU [rad/s]
        self._cmd_t: list[float] = []
        self._cmd_thrust: list[float] = []
        self._cmd_rates: list[np.ndarray] = []
        self._t_last_cmd: float | None = None
        self._tracking = False
        self._t_filter = math.nan        # capture instant of the filter state
        self._R = np.eye(3)              # attitude at _t_filter
        self._thrust = math.nan          # lagged thrust at _t_filter (nan = no command yet)
        self._consecutive = 0
        self._checkpoint: tuple[float, np.ndarray, np.ndarray, float] | None = None  # (t, x, R, thrust)
        self._history_cut = False        # commands after the last pose were dropped: its filter cannot continue
        self.accepted_poses = 0
        self.rejected_poses = 0          #: update_pose calls refused with ValueError
        self.outlier_poses = 0           #: poses gated as position jumps
        self.reinits = 0                 #: track restarts after the first
        self.rejected_commands = 0       #: note_command calls refused with ValueError

    @classmethod
    def from_config(cls, cfg) -> "VehicleEstimator":
        """From the whole :class:`gcs.config.Config` (gravity, mocap and command latency in one place each)."""
        return cls(cfg.vehicle_estimator, g_mps2=cfg.vehicle.g_mps2, mocap_latency_s=cfg.natnet.latency_s,
                   command_latency_s=cfg.controller.command_latency_s)

    # ------------------------------------------------------------ commands

    def note_command(self, t_s: float, thrust_mps2: float, body_rates_flu_radps: object) -> None:
        """Record a command sent at host time ``t_s``; it takes effect ``command_latency_s`` later."""
        try:
            t = float(t_s)
            a = float(thrust_mps2)
            w = np.array(body_rates_flu_radps, dtype=float)
        except (TypeError, ValueError) as exc:
            self.rejected_commands += 1
            raise ValueError(f"note_command: time, thrust and rates must be numbers ({exc})") from None
        if not (math.isfinite(t) and math.isfinite(a)) or a < 0.0:
            self.rejected_commands += 1
            raise ValueError(f"note_command: t_s and thrust_mps2 must be finite, thrust >= 0; got {t_s!r}, {thrust_mps2!r}")
        if w.shape == (3,) and np.all(np.isfinite(w)) and float(np.max(np.abs(w))) > MAX_RATE_RADPS:
            self.rejected_commands += 1
            raise ValueError(f"note_command: body rates above {MAX_RATE_RADPS} rad/s are not physical, got {w.tolist()}")
        if w.shape != (3,) or not np.all(np.isfinite(w)):
            self.rejected_commands += 1
            raise ValueError(f"note_command: body_rates_flu_radps must be 3 finite numbers, got {w.tolist()}")
        if self._t_last_cmd is not None and t <= self._t_last_cmd:
            self.rejected_commands += 1
            raise ValueError(f"note_command: t_s={t!r} is not after the last command (t_s={self._t_last_cmd!r})")
        self._t_last_cmd = t
        w.setflags(write=False)
        self._cmd_t.append(t + self.command_latency_s)
        self._cmd_thrust.append(a)
        self._cmd_rates.append(w)
        self._prune()

    def _prune(self) -> None:
        """Drop commands superseded before (filter time - history span), or before the prediction
        checkpoint once the last pose is too old to be continued by any new one."""
        if not self._tracking:
            keep_from = self._cmd_t[-1] - self.config.command_history_s
        else:
            base = self._t_filter
            ck = self._checkpoint
            if ck is not None and ck[0] - self._t_filter > self.config.reinit_after_s + STALE_MARGIN_S:
                base = ck[0]
            keep_from = min(base, self._cmd_t[-1]) - self.config.command_history_s
        i = bisect.bisect_right(self._cmd_t, keep_from) - 1
        if i > 0:
            if self._tracking and self._cmd_t[i] > self._t_filter:
                self._history_cut = True
            del self._cmd_t[:i], self._cmd_thrust[:i], self._cmd_rates[:i]

    @property
    def commands_kept(self) -> int:
        """Commands in the history (bounded: see the module docstring)."""
        return len(self._cmd_t)

    def _pieces(self, t0: float, t1: float) -> list[tuple[float, float, int]]:
        """[t0, t1] cut at command effect times and at max_step_s: (start, end, command index or -1)."""
        out = []
        i = bisect.bisect_right(self._cmd_t, t0) - 1
        a = t0
        while a < t1:
            nxt = self._cmd_t[i + 1] if i + 1 < len(self._cmd_t) else math.inf
            b = min(t1, nxt)
            n = max(1, int(math.ceil((b - a) / self.max_step_s - 1e-9)))
            h = (b - a) / n
            for j in range(n):
                out.append((a + j * h, a + (j + 1) * h if j < n - 1 else b, i))
            a = b
            if b == nxt:
                i += 1
        return out

    def _step_input(self, idx: int, R: np.ndarray, thrust: float, h: float) -> tuple[np.ndarray | None, np.ndarray, float]:
        """Model acceleration over one piece, attitude and lagged thrust at its end."""
        if idx < 0:
            return None, R, thrust
        tc = self._cmd_thrust[idx]
        w = self._cmd_rates[idx]
        tau = self.config.thrust_time_constant_s
        if not math.isfinite(thrust):
            thrust = tc
        if tau > 0.0:
            e = math.exp(-h / tau)
            mean = tc + (thrust - tc) * tau / h * (1.0 - e) if h > 0 else thrust
            end = tc + (thrust - tc) * e
        else:
            mean = end = tc
        half = _expm_so3(w, 0.5 * h)
        R_mid = R @ half
        u = R_mid[:, 2] * mean - self.g_mps2 * _EZ
        return u, R_mid @ half, end

    def _ground(self, u: np.ndarray | None, x: np.ndarray) -> np.ndarray | None:
        """On the ground the floor, not the thrust model, sets the acceleration: drop the input.

        Idle or sub-hover thrust while sitting at or below ``contact_height_m`` would
        otherwise predict a fall the poses never show (and gate them all).
        """
        if u is not None and x[2] <= self.config.contact_height_m and u[2] + x[8] <= 0.0:
            return None
        return u

    # ------------------------------------------------------------ poses

    def update_pose(self, t_s: float, position_m: object, R_arena_flu: object) -> PoseResult:
        """Feed a mocap pose that arrived at host time ``t_s`` [s] (position [m], attitude R_arena_flu)."""
        t, z, R = self._validate_pose(t_s, position_m, R_arena_flu)
        c = self.config
        if not self._tracking:
            return self._begin(t, z, R, "first pose")
        gap = t - self._t_filter
        if gap > c.reinit_after_s:
            return self._begin(t, z, R, f"gap of {gap:.3f} s > reinit_after_s={c.reinit_after_s} s")
        if self._history_cut:
            return self._begin(t, z, R, "the commands since the last pose were dropped (it was too old)")
        kf = self._kf
        saved = (kf.x, kf.P, kf.x_prior, kf.P_prior)
        R_pred, thrust = self._R, self._thrust
        for a, b, idx in self._pieces(self._t_filter, t):
            h = b - a
            u, R_pred, thrust = self._step_input(idx, R_pred, thrust, h)
            u = self._ground(u, kf.x[:, 0])
            F, B, Q = _axis_matrices(h, self._q_acc, self._q_bias if u is not None else self._q_free)
            kf.predict(u=None if u is None else u.reshape(3, 1), B=B, F=F, Q=Q)
        y = z - kf.x[:3, 0]
        S = kf.P[:3, :3] + kf.R
        d = math.sqrt(max(float(y @ np.linalg.solve(S, y)), 0.0))
        if d > c.gate_sigma:
            kf.x, kf.P, kf.x_prior, kf.P_prior = saved
            self.outlier_poses += 1
            self._consecutive += 1
            if self._consecutive >= c.max_consecutive_outliers:
                return self._begin(t, z, R, f"{self._consecutive} consecutive outlier poses")
            return PoseResult(PoseStatus.OUTLIER, f"position innovation {d:.1f} sigma > gate_sigma={c.gate_sigma}", d)
        kf.update(z.reshape(3, 1))
        self._consecutive = 0
        self._checkpoint = None
        self._t_filter = t
        self._R = R
        self._thrust = thrust
        self.accepted_poses += 1
        if self._cmd_t:
            self._prune()
        return PoseResult(PoseStatus.ACCEPTED, "filter update", d)

    def _begin(self, t: float, z: np.ndarray, R: np.ndarray, reason: str) -> PoseResult:
        if self.accepted_poses > 0 or self._tracking:
            self.reinits += 1
        kf = self._kf
        kf.x = np.concatenate([z, np.zeros(6)]).reshape(9, 1)
        kf.P = np.diag([self.config.position_std_m ** 2] * 3 + [1.0] * 3 + [4.0] * 3)
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()
        self._tracking = True
        self._consecutive = 0
        self._checkpoint = None
        self._history_cut = False
        self._t_filter = t
        self._R = R
        i = bisect.bisect_right(self._cmd_t, t) - 1
        self._thrust = self._cmd_thrust[i] if i >= 0 else math.nan
        self.accepted_poses += 1
        return PoseResult(PoseStatus.REINITIALISED, reason)

    def _validate_pose(self, t_s: object, position_m: object, R_arena_flu: object) -> tuple[float, np.ndarray, np.ndarray]:
        def bad(msg: str) -> ValueError:
            self.rejected_poses += 1
            return ValueError("update_pose: " + msg)
        try:
            t = float(t_s)
            z = np.array(position_m, dtype=float)
            R = np.array(R_arena_flu, dtype=float)
        except (TypeError, ValueError) as exc:
            raise bad(f"time, position and R must be numbers ({exc})") from None
        if not math.isfinite(t):
            raise bad(f"t_s must be finite, got {t_s!r}")
        if z.shape != (3,) or not np.all(np.isfinite(z)):
            raise bad(f"position_m must be 3 finite numbers, got shape {z.shape}")
        if float(np.max(np.abs(z))) > MAX_ABS_POSITION_M:
            raise bad(f"position_m {z.tolist()} is beyond {MAX_ABS_POSITION_M} m: not a position in any arena")
        if R.shape != (3, 3) or not np.all(np.isfinite(R)):
            raise bad(f"R_arena_flu must be a finite 3x3 matrix, got shape {R.shape}")
        if float(np.max(np.abs(R))) > 1.0 + 1e-4 or float(np.max(np.abs(R @ R.T - _I3))) > 1e-4 or np.linalg.det(R) < 0.0:
            raise bad("R_arena_flu must be a proper rotation matrix (orthonormal, det +1)")
        t -= self.mocap_latency_s
        if self._tracking and t <= self._t_filter:
            raise bad(f"t_s={t_s!r} is not after the last accepted pose (t_s={self._t_filter + self.mocap_latency_s!r})")
        R.setflags(write=False)
        return t, z, R

    # ------------------------------------------------------------ read side

    @property
    def has_track(self) -> bool:
        return self._tracking

    def state_at(self, t_s: float) -> VehicleState:
        """State predicted to host time ``t_s`` [s] from the last pose and the commands since."""
        if not self._tracking:
            raise NoTrackError("no vehicle pose yet")
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"state_at: t_s must be finite, got {t_s!r}")
        if t < self._t_filter - 1e-9:
            raise ValueError(f"state_at: t_s={t!r} is before the last pose's capture instant {self._t_filter!r}")
        t0, x, R, thrust = self._t_filter, self._kf.x[:, 0].copy(), self._R, self._thrust
        ck = self._checkpoint
        if ck is not None and ck[0] <= t:
            t0, x, R, thrust = ck[0], ck[1].copy(), ck[2], ck[3]
        cmd_t = self._cmd_t
        u = None
        for a, b, idx in self._pieces(t0, max(t, t0)):
            h = b - a
            u, R, thrust = self._step_input(idx, R, thrust, h)
            u = self._ground(u, x)
            acc = x[6:9] + (u if u is not None else 0.0)
            x[:3] += x[3:6] * h + 0.5 * acc * h * h
            x[3:6] += acc * h
            if idx + 1 < len(cmd_t) and b == cmd_t[idx + 1]:
                ck = (b, x.copy(), R, thrust)  # at a command start: what follows does not depend on t
        self._checkpoint = ck
        # acceleration at t: the input in effect at t (from the lagged thrust and carried attitude)
        i = bisect.bisect_right(self._cmd_t, t) - 1
        u_now = R[:, 2] * thrust - self.g_mps2 * _EZ if i >= 0 and math.isfinite(thrust) else None
        u_now = self._ground(u_now, x)
        acc_now = x[6:9] + u_now if u_now is not None else x[6:9].copy()
        pos, vel = x[:3].copy(), x[3:6].copy()
        R_out = np.array(R)
        for arr in (pos, vel, acc_now, R_out):
            arr.setflags(write=False)
        return VehicleState(t_s=t, position=pos, velocity=vel, acceleration=acc_now, R=R_out,
                            age_s=t - self._t_filter)
