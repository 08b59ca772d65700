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

Filter: a linear Kalman filter over the 9 states, predict with ``B u`` per
piece of constant command, position update gated at ``gate_sigma``. The axes
share F, B, Q, H and an isotropic R, and the covariance starts as the same 3x3
block for each axis, so it stays ``kron(P_axis, I3)`` (no cross-axis terms):
``kalman="lean"`` (the default) runs exactly that maths on plain floats, one
3x3 covariance for all three axes; ``kalman="filterpy"`` runs filterpy's
9-state ``KalmanFilter`` with the full matrices, the reference the lean filter
is tested against (same results to ~1e-12 on seeded flights,
tests/test_vehicle_estimator.py). The attitude and input propagation is
written on floats too (tens of microseconds less per tick than numpy on
3-vectors).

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

KALMAN_BACKENDS = ("lean", "filterpy")

__all__ = ["VehicleEstimator", "VehicleState", "PoseResult", "PoseStatus", "NoTrackError", "KALMAN_BACKENDS"]

Vec3 = tuple[float, float, float]
Mat9 = tuple[float, float, float, float, float, float, float, float, float]
"""A 3x3 matrix, row-major, as 9 floats (the attitude R_arena_flu inside the estimator)."""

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


_I9: Mat9 = (1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0)
#: positions beyond this [m] are no arena's: rejected as bad input (keeps the filter arithmetic finite)
MAX_ABS_POSITION_M = 1e4
# (row, col) of the 3x3 diagonal blocks of a 9x9 matrix, block-major: block (a, b) -> (3a+i, 3b+i)
_BLK_R = np.array([3 * a + i for a in range(3) for b in range(3) for i in range(3)])
_BLK_C = np.array([3 * b + i for a in range(3) for b in range(3) for i in range(3)])
_B_R, _B_C = np.array([0, 1, 2, 3, 4, 5]), np.array([0, 1, 2, 0, 1, 2])


def _expm_so3(w: Vec3, h: float) -> Mat9:
    """exp([w]x h) by Rodrigues' formula (body rates w [rad/s], step h [s]), row-major."""
    wx, wy, wz = w
    th = math.sqrt(wx * wx + wy * wy + wz * wz) * abs(h)
    if th < 1e-12:
        return _I9
    f = h / th
    x, y, z = wx * f, wy * f, wz * f
    s, c = math.sin(th), 1.0 - math.cos(th)
    return (1.0 - c * (y * y + z * z), -s * z + c * x * y, s * y + c * x * z,
            s * z + c * x * y, 1.0 - c * (x * x + z * z), -s * x + c * y * z,
            -s * y + c * x * z, s * x + c * y * z, 1.0 - c * (x * x + y * y))


def _matmul9(A: Mat9, B: Mat9) -> Mat9:
    a00, a01, a02, a10, a11, a12, a20, a21, a22 = A
    b00, b01, b02, b10, b11, b12, b20, b21, b22 = B
    return (a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22,
            a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22,
            a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22)


def _axis_noise(h: float, q_acc: float, q_jerk: float) -> tuple[float, float, float, float, float, float]:
    """Per-axis process noise over a step h, upper triangle (pp, pv, pb, vv, vb, bb)."""
    h2, h3, h4, h5 = h * h, h ** 3, h ** 4, h ** 5
    return (q_acc * h3 / 3 + q_jerk * h5 / 20, q_acc * h2 / 2 + q_jerk * h4 / 8, q_jerk * h3 / 6,
            q_acc * h + q_jerk * h3 / 3, q_jerk * h2 / 2, q_jerk * h)


def _axis_matrices(h: float, q_acc: float, q_jerk: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """F, B, Q (9x9, 9x3, 9x9) for step h: states ordered (p xyz, v xyz, b xyz)."""
    h2 = h * h
    f = np.array([1.0, h, 0.5 * h2, 0.0, 1.0, h, 0.0, 0.0, 1.0])
    F = np.zeros((9, 9))
    F[_BLK_R, _BLK_C] = np.repeat(f, 3)
    B = np.zeros((9, 3))
    B[_B_R, _B_C] = (0.5 * h2, 0.5 * h2, 0.5 * h2, h, h, h)
    pp, pv, pb, vv, vb, bb = _axis_noise(h, q_acc, q_jerk)
    q = np.array([pp, pv, pb, pv, vv, vb, pb, vb, bb])
    Q = np.zeros((9, 9))
    Q[_BLK_R, _BLK_C] = np.repeat(q, 3)
    return F, B, Q


# ------------------------------------------------------------ the two Kalman filters (same maths)


class _LeanFilter:
    """The 9-state filter on floats: state x (p xyz, v xyz, b xyz) and the one per-axis covariance
    P_axis (upper triangle pp, pv, pb, vv, vb, bb) that every axis shares."""

    __slots__ = ("x", "p", "r")

    def __init__(self, r: float) -> None:
        self.r = r
        self.x: list[float] = [0.0] * 9
        self.p: tuple[float, ...] = (0.0,) * 6

    def start(self, z: Vec3, p_diag: Vec3) -> None:
        self.x = [z[0], z[1], z[2], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        self.p = (p_diag[0], 0.0, 0.0, p_diag[1], 0.0, p_diag[2])

    def save(self) -> tuple:
        return list(self.x), self.p

    def restore(self, saved: tuple) -> None:
        self.x, self.p = saved

    def predict(self, h: float, u: Vec3 | None, q_acc: float, q_jerk: float) -> None:
        """x = F x + B u, P = F P F' + Q (F per axis [[1, h, h^2/2], [0, 1, h], [0, 0, 1]], B = (h^2/2, h, 0))."""
        x = self.x
        hh = 0.5 * h * h
        for i in range(3):
            p, v, b = x[i], x[3 + i], x[6 + i]
            if u is None:
                x[i] = p + h * v + hh * b
                x[3 + i] = v + h * b
            else:
                x[i] = p + h * v + hh * b + hh * u[i]
                x[3 + i] = v + h * b + h * u[i]
        a, b, c, d, e, g = self.p
        r00, r01, r02 = a + h * b + hh * c, b + h * d + hh * e, c + h * e + hh * g   # row 0 of F P
        r11, r12 = d + h * e, e + h * g                                              # row 1 (from col 1)
        q = _axis_noise(h, q_acc, q_jerk)
        self.p = (r00 + h * r01 + hh * r02 + q[0], r01 + h * r02 + q[1], r02 + q[2],
                  r11 + h * r12 + q[3], r12 + q[4], g + q[5])

    def mahalanobis2(self, z: Vec3) -> float:
        """y' S^-1 y for the position innovation y; S = (P_pp + R) I3."""
        x = self.x
        yx, yy, yz = z[0] - x[0], z[1] - x[1], z[2] - x[2]
        return (yx * yx + yy * yy + yz * yz) / (self.p[0] + self.r)

    def update(self, z: Vec3) -> None:
        """K = P H' / S, x += K y, P = (I - K H) P (I - K H)' + K R K' (the Joseph form, as filterpy)."""
        a, b, c, d, e, g = self.p
        r = self.r
        s = a + r
        k0, k1, k2 = a / s, b / s, c / s
        x = self.x
        for i in range(3):
            y = z[i] - x[i]
            x[i] += k0 * y
            x[3 + i] += k1 * y
            x[6 + i] += k2 * y
        # M = (I - K H) P, rows: (1 - k0) P0, P1 - k1 P0, P2 - k2 P0; then M (I - K H)' + r k k'
        m00, m01, m02 = (1.0 - k0) * a, (1.0 - k0) * b, (1.0 - k0) * c
        m10, m11, m12 = b - k1 * a, d - k1 * b, e - k1 * c
        m20, m22 = c - k2 * a, g - k2 * c
        self.p = (m00 * (1.0 - k0) + r * k0 * k0, m01 - k1 * m00 + r * k0 * k1, m02 - k2 * m00 + r * k0 * k2,
                  m11 - k1 * m10 + r * k1 * k1, m12 - k2 * m10 + r * k1 * k2, m22 - k2 * m20 + r * k2 * k2)

    def covariance(self) -> np.ndarray:
        """The 9x9 covariance, kron(P_axis, I3) in the state order."""
        a, b, c, d, e, g = self.p
        return np.kron(np.array([[a, b, c], [b, d, e], [c, e, g]]), np.eye(3))


class _FilterpyFilter:
    """filterpy's 9-state KalmanFilter with the full F, B, Q matrices: the reference for _LeanFilter."""

    def __init__(self, r: float) -> None:
        self._kf = KalmanFilter(dim_x=9, dim_z=3, dim_u=3)
        self._kf.R = np.eye(3) * r
        self._kf.H = _H.copy()

    @property
    def x(self) -> list[float]:
        return self._kf.x[:, 0].tolist()

    def start(self, z: Vec3, p_diag: Vec3) -> None:
        kf = self._kf
        kf.x = np.concatenate([z, np.zeros(6)]).reshape(9, 1)
        kf.P = np.diag([p_diag[0]] * 3 + [p_diag[1]] * 3 + [p_diag[2]] * 3)
        kf.x_prior, kf.P_prior = kf.x.copy(), kf.P.copy()

    def save(self) -> tuple:
        kf = self._kf
        return kf.x, kf.P, kf.x_prior, kf.P_prior

    def restore(self, saved: tuple) -> None:
        kf = self._kf
        kf.x, kf.P, kf.x_prior, kf.P_prior = saved

    def predict(self, h: float, u: Vec3 | None, q_acc: float, q_jerk: float) -> None:
        F, B, Q = _axis_matrices(h, q_acc, q_jerk)
        self._kf.predict(u=None if u is None else np.array(u).reshape(3, 1), B=B, F=F, Q=Q)

    def mahalanobis2(self, z: Vec3) -> float:
        kf = self._kf
        y = np.array(z) - kf.x[:3, 0]
        return float(y @ np.linalg.solve(kf.P[:3, :3] + kf.R, y))

    def update(self, z: Vec3) -> None:
        self._kf.update(np.array(z).reshape(3, 1))

    def covariance(self) -> np.ndarray:
        return self._kf.P.copy()


# ------------------------------------------------------------ the estimator


class VehicleEstimator:
    """Velocity/acceleration estimator with latency compensation (see module docstring)."""

    def __init__(self, config: VehicleEstimatorConfig | None = None, g_mps2: float = 9.81,
                 mocap_latency_s: float | None = None, command_latency_s: float | None = None,
                 max_step_s: float = 0.005, kalman: str = "lean") -> None:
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
        if kalman not in KALMAN_BACKENDS:
            raise ValueError(f"kalman must be one of {KALMAN_BACKENDS}, got {kalman!r}")
        c = self.config
        self.kalman = kalman
        self._kf = (_LeanFilter if kalman == "lean" else _FilterpyFilter)(c.position_std_m ** 2)
        self._q_acc = c.accel_noise_mps2 ** 2
        self._q_bias = c.bias_noise_mps3 ** 2
        self._q_free = c.no_input_jerk_noise_mps3 ** 2
        # command history: effect times (t_cmd + latency), thrust [m/s^2], rates FLU [rad/s]
        self._cmd_t: list[float] = []
        self._cmd_thrust: list[float] = []
        self._cmd_rates: list[Vec3] = []
        self._t_last_cmd: float | None = None
        self._tracking = False
        self._t_filter = math.nan        # capture instant of the filter state
        self._R: Mat9 = _I9              # attitude at _t_filter
        self._thrust = math.nan          # lagged thrust at _t_filter (nan = no command yet)
        self._consecutive = 0
        self._checkpoint: tuple[float, list[float], Mat9, float] | None = None  # (t, x, R, thrust)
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
            w = _floats(body_rates_flu_radps)
        except (TypeError, ValueError) as exc:
            self.rejected_commands += 1
            raise ValueError(f"note_command: time, thrust and rates must be numbers ({exc})") from None
        if not (math.isfinite(t) and math.isfinite(a)) or a < 0.0:
            self.rejected_commands += 1
            raise ValueError(f"note_command: t_s and thrust_mps2 must be finite, thrust >= 0; got {t_s!r}, {thrust_mps2!r}")
        finite = all(math.isfinite(v) for v in w)
        if len(w) == 3 and finite and max(abs(v) for v in w) > MAX_RATE_RADPS:
            self.rejected_commands += 1
            raise ValueError(f"note_command: body rates above {MAX_RATE_RADPS} rad/s are not physical, got {list(w)}")
        if len(w) != 3 or not finite:
            self.rejected_commands += 1
            raise ValueError(f"note_command: body_rates_flu_radps must be 3 finite numbers, got {list(w)}")
        if self._t_last_cmd is not None and t <= self._t_last_cmd:
            self.rejected_commands += 1
            raise ValueError(f"note_command: t_s={t!r} is not after the last command (t_s={self._t_last_cmd!r})")
        self._append_command(t, a, w)  # type: ignore[arg-type]

    def note_no_command(self, t_s: float) -> None:
        """From host time ``t_s`` (plus the command latency) the vehicle does not follow our commands
        (disarmed, or flying in a mode of its own): predict without the thrust model until the next
        :meth:`note_command`, so the offset ``b`` learns nothing from setpoints that were ignored."""
        t = float(t_s)
        if not math.isfinite(t) or (self._t_last_cmd is not None and t <= self._t_last_cmd):
            self.rejected_commands += 1
            raise ValueError(f"note_no_command: t_s={t_s!r} must be finite and after the last command")
        if self._cmd_thrust and math.isnan(self._cmd_thrust[-1]):
            return  # already without commands: one marker is enough
        self._append_command(t, math.nan, (0.0, 0.0, 0.0))

    def _append_command(self, t: float, thrust: float, rates: Vec3) -> None:
        self._t_last_cmd = t
        self._cmd_t.append(t + self.command_latency_s)
        self._cmd_thrust.append(thrust)  # nan: no command in effect from then on
        self._cmd_rates.append(rates)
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

    def _step_input(self, idx: int, R: Mat9, thrust: float, h: float) -> tuple[Vec3 | None, Mat9, float]:
        """Model acceleration over one piece, attitude and lagged thrust at its end."""
        if idx < 0:
            return None, R, thrust
        tc = self._cmd_thrust[idx]
        if math.isnan(tc):  # the vehicle is not following our commands (note_no_command)
            return None, R, math.nan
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
        R_mid = _matmul9(R, half)
        u = (R_mid[2] * mean, R_mid[5] * mean, R_mid[8] * mean - self.g_mps2)  # R_mid e_z a - g e_z
        return u, _matmul9(R_mid, half), end

    def _ground(self, u: Vec3 | None, x: list[float]) -> Vec3 | None:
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
        saved = kf.save()
        R_pred, thrust = self._R, self._thrust
        for a, b, idx in self._pieces(self._t_filter, t):
            h = b - a
            u, R_pred, thrust = self._step_input(idx, R_pred, thrust, h)
            u = self._ground(u, kf.x)
            kf.predict(h, u, self._q_acc, self._q_bias if u is not None else self._q_free)
        d = math.sqrt(max(kf.mahalanobis2(z), 0.0))
        if d > c.gate_sigma:
            kf.restore(saved)
            self.outlier_poses += 1
            self._consecutive += 1
            if self._consecutive >= c.max_consecutive_outliers:
                return self._begin(t, z, R, f"{self._consecutive} consecutive outlier poses")
            return PoseResult(PoseStatus.OUTLIER, f"position innovation {d:.1f} sigma > gate_sigma={c.gate_sigma}", d)
        kf.update(z)
        self._consecutive = 0
        self._checkpoint = None
        self._t_filter = t
        self._R = R
        self._thrust = thrust
        self.accepted_poses += 1
        if self._cmd_t:
            self._prune()
        return PoseResult(PoseStatus.ACCEPTED, "filter update", d)

    def _begin(self, t: float, z: Vec3, R: Mat9, reason: str) -> PoseResult:
        if self.accepted_poses > 0 or self._tracking:
            self.reinits += 1
        self._kf.start(z, (self.config.position_std_m ** 2, 1.0, 4.0))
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

    def _validate_pose(self, t_s: object, position_m: object, R_arena_flu: object) -> tuple[float, Vec3, Mat9]:
        def bad(msg: str) -> ValueError:
            self.rejected_poses += 1
            return ValueError("update_pose: " + msg)
        try:
            t = float(t_s)  # type: ignore[arg-type]
            z = _floats(position_m)
            rows = R_arena_flu.tolist() if isinstance(R_arena_flu, np.ndarray) else R_arena_flu
            R = _floats([v for row in rows for v in _floats(row)]) if len(rows) == 3 else ()  # type: ignore[arg-type]
        except (TypeError, ValueError) as exc:
            raise bad(f"time, position and R must be numbers ({exc})") from None
        if not math.isfinite(t):
            raise bad(f"t_s must be finite, got {t_s!r}")
        # a sum is finite exactly when every term is (NaN and inf propagate; terms here are bounded below)
        if len(z) != 3 or not math.isfinite(z[0] + z[1] + z[2]):
            raise bad(f"position_m must be 3 finite numbers, got {list(z)}")
        if max(abs(z[0]), abs(z[1]), abs(z[2])) > MAX_ABS_POSITION_M:
            raise bad(f"position_m {list(z)} is beyond {MAX_ABS_POSITION_M} m: not a position in any arena")
        if len(R) != 9 or not math.isfinite(sum(R)):
            raise bad("R_arena_flu must be a finite 3x3 matrix")
        if max(map(abs, R)) > 1.0 + 1e-4 or not _orthonormal(R):  # type: ignore[arg-type]
            raise bad("R_arena_flu must be a proper rotation matrix (orthonormal, det +1)")
        t -= self.mocap_latency_s
        if self._tracking and t <= self._t_filter:
            raise bad(f"t_s={t_s!r} is not after the last accepted pose (t_s={self._t_filter + self.mocap_latency_s!r})")
        return t, z, R  # type: ignore[return-value]

    # ------------------------------------------------------------ read side

    @property
    def has_track(self) -> bool:
        return self._tracking

    def carry_attitude(self, t0: float, R_rows: tuple, t1: float) -> tuple:
        """A measured attitude (rows of R_arena_flu, captured at host time ``t0``) carried to ``t1`` [s]
        with the commanded rates in effect between, as :meth:`state_at` carries the filter's: the
        attitude of a pose not yet fed to the filter (the loop answers a frame before it updates the
        estimators). Changes nothing. For the loop's own conversion of a mocap quaternion: a rotation
        and t0 <= t1 are not checked again. One rotation per command in effect, on floats."""
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = R_rows
        R: Mat9 = (r00, r01, r02, r10, r11, r12, r20, r21, r22)
        cmd_t, n = self._cmd_t, len(self._cmd_t)
        i = bisect.bisect_right(cmd_t, t0) - 1
        a = t0
        while a < t1:
            nxt = cmd_t[i + 1] if i + 1 < n else math.inf
            b = t1 if t1 < nxt else nxt
            if i >= 0 and not math.isnan(self._cmd_thrust[i]):
                R = _matmul9(R, _expm_so3(self._cmd_rates[i], b - a))
            a = b
            i += 1
        return (R[0:3], R[3:6], R[6:9])

    def state_at(self, t_s: float) -> VehicleState:
        """State predicted to host time ``t_s`` [s] from the last pose and the commands since."""
        if not self._tracking:
            raise NoTrackError("no vehicle pose yet")
        t = float(t_s)
        if not math.isfinite(t):
            raise ValueError(f"state_at: t_s must be finite, got {t_s!r}")
        if t < self._t_filter - 1e-9:
            raise ValueError(f"state_at: t_s={t!r} is before the last pose's capture instant {self._t_filter!r}")
        t0, x, R, thrust = self._t_filter, list(self._kf.x), self._R, self._thrust
        ck = self._checkpoint
        if ck is not None and ck[0] <= t:
            t0, x, R, thrust = ck[0], list(ck[1]), ck[2], ck[3]
        cmd_t = self._cmd_t
        for a, b, idx in self._pieces(t0, max(t, t0)):
            h = b - a
            u, R, thrust = self._step_input(idx, R, thrust, h)
            u = self._ground(u, x)
            for i in range(3):
                acc = x[6 + i] + (u[i] if u is not None else 0.0)
                x[i] += x[3 + i] * h + 0.5 * acc * h * h
                x[3 + i] += acc * h
            if idx + 1 < len(cmd_t) and b == cmd_t[idx + 1]:
                ck = (b, list(x), R, thrust)  # at a command start: what follows does not depend on t
        self._checkpoint = ck
        # acceleration at t: the input in effect at t (from the lagged thrust and carried attitude)
        i = bisect.bisect_right(self._cmd_t, t) - 1
        u_now = ((R[2] * thrust, R[5] * thrust, R[8] * thrust - self.g_mps2)
                 if i >= 0 and math.isfinite(thrust) else None)
        u_now = self._ground(u_now, x)
        acc_now = x[6:9] if u_now is None else [x[6] + u_now[0], x[7] + u_now[1], x[8] + u_now[2]]
        pos, vel, acc_a = np.array(x[:3]), np.array(x[3:6]), np.array(acc_now)
        R_out = np.array(R).reshape(3, 3)
        for arr in (pos, vel, acc_a, R_out):
            arr.setflags(write=False)
        return VehicleState(t_s=t, position=pos, velocity=vel, acceleration=acc_a, R=R_out,
                            age_s=t - self._t_filter)


def _floats(v: object) -> tuple[float, ...]:
    """A flat sequence (list, tuple or 1-D array) as floats; TypeError/ValueError if it is not one."""
    if type(v) is tuple and all(type(c) is float for c in v):  # the loop's poses: already floats
        return v  # type: ignore[return-value]
    if isinstance(v, (str, bytes)):
        raise TypeError(f"expected numbers, got {v!r}")
    if isinstance(v, np.ndarray):
        if v.ndim != 1:
            raise ValueError(f"expected a flat sequence, got shape {v.shape}")
        v = v.tolist()
    return tuple([float(c) for c in v])  # type: ignore[attr-defined]


def _orthonormal(R: Mat9) -> bool:
    """R R' = I within 1e-4 per entry and det > 0 (det >= 0 exactly as before: +1 within the tolerance)."""
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = R
    tol = 1e-4
    for a, b in (((r00, r01, r02), (r00, r01, r02)), ((r10, r11, r12), (r10, r11, r12)),
                 ((r20, r21, r22), (r20, r21, r22))):
        if abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2] - 1.0) > tol:
            return False
    for a, b in (((r00, r01, r02), (r10, r11, r12)), ((r00, r01, r02), (r20, r21, r22)),
                 ((r10, r11, r12), (r20, r21, r22))):
        if abs(a[0] * b[0] + a[1] * b[1] + a[2] * b[2]) > tol:
            return False
    det = r00 * (r11 * r22 - r12 * r21) - r01 * (r10 * r22 - r12 * r20) + r02 * (r10 * r21 - r11 * r20)
    return det >= 0.0
