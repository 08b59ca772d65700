"""Ball position, velocity and quadratic-drag estimation (paper Section VI-A, DESIGN section 5).

Model, arena frame (z up), SI units::

    dp/dt = v
    dv/dt = -g e_z - k |v| v        k >= 0 [1/m], a random walk

Pure: no I/O, no clock. The caller passes each mocap position with the host time
it arrived; the measurement describes the instant ``t_s - mocap_latency_s``, and
every time in the public API (``state.t_s``, ``predict``) is on that same host
clock, so predictions already include the mocap latency.

Filter choice: filterpy's ``ExtendedKalmanFilter``. The measurement is linear
(position), the dynamics are smooth and the filter step is short (3-10 ms), so
the linearisation error of an EKF is far below the mocap noise, while an UKF
would integrate the drag model 15 times (once per sigma point) per sample. The
Jacobian of the drag term is closed-form. The mean is propagated with RK4; the
covariance with the step's transition matrix (second-order in the step).
"""

from __future__ import annotations

import enum
import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from gcs.config import BallConfig, default_config
from gcs.jit import entry, kernel

__all__ = ["BallEstimator", "BallState", "UpdateResult", "UpdateStatus", "NoTrackError",
           "propagate_ball", "propagate_fan", "ball_accel", "DRAG_CARRY_S", "position_covariances", "COV_NODES",
           "filter_warm_up"]

_H = np.hstack([np.eye(3), np.zeros((3, 4))])
_I3 = np.eye(3)
#: positions beyond this [m] are no arena's: rejected as bad input (keeps the filter arithmetic finite)
MAX_ABS_POSITION_M = 1e4
#: a track that starts within this time [s] of a track last judged in free flight (and not landed) is the
#: same ball, restarted: it inherits that track's drag estimate instead of the prior (a restart inside a
#: throw must not throw away what the filter learnt about k)
DRAG_CARRY_S = 1.0


class NoTrackError(RuntimeError):
    """Asked for a state or a prediction while there is no ball track."""


class UpdateStatus(enum.Enum):
    """What one measurement did to the track."""

    ACCEPTED = "accepted"            #: used (filter update, track start-up or resting on the ground)
    OUTLIER = "outlier"              #: gated (Mahalanobis / speed check) and ignored
    REINITIALISED = "reinitialised"  #: started a new track (first sample, gap, landing, outlier streak)


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of :meth:`BallEstimator.update`, with a human-readable reason."""

    status: UpdateStatus
    reason: str
    mahalanobis: float = math.nan  #: innovation distance in sigmas (nan when the filter was not run)


@dataclass(frozen=True, eq=False)
class BallState:
    """Filtered ball state at ``t_s`` (arena frame). Arrays are read-only copies."""

    t_s: float                #: host-clock time of the state [s]
    position: np.ndarray      #: (3,) [m]
    velocity: np.ndarray      #: (3,) [m/s]
    drag: float               #: k [1/m], >= 0
    covariance: np.ndarray    #: (7, 7) over (position, velocity, k), SI units


# ------------------------------------------------------------------ dynamics (pure)


def ball_accel(velocity: np.ndarray, drag_per_m: float | np.ndarray, g_mps2: float) -> np.ndarray:
    """dv/dt = -g e_z - k|v|v for velocities (..., 3); k scalar or broadcastable (..., 1)."""
    v = np.asarray(velocity, dtype=float)
    a = -np.asarray(drag_per_m) * np.linalg.norm(v, axis=-1, keepdims=True) * v
    a[..., 2] -= g_mps2
    return a


def _rk4_floats(px: float, py: float, pz: float, vx: float, vy: float, vz: float,
                k: float, g: float, h: float) -> tuple[float, float, float, float, float, float]:
    """One RK4 step of the drag model on plain floats (much faster than numpy on 3-vectors)."""
    sqrt = math.sqrt
    s = k * sqrt(vx * vx + vy * vy + vz * vz)
    a1x, a1y, a1z = -s * vx, -s * vy, -s * vz - g
    hh = 0.5 * h
    ux, uy, uz = vx + hh * a1x, vy + hh * a1y, vz + hh * a1z
    s = k * sqrt(ux * ux + uy * uy + uz * uz)
    a2x, a2y, a2z = -s * ux, -s * uy, -s * uz - g
    ux, uy, uz = vx + hh * a2x, vy + hh * a2y, vz + hh * a2z
    s = k * sqrt(ux * ux + uy * uy + uz * uz)
    a3x, a3y, a3z = -s * ux, -s * uy, -s * uz - g
    ux, uy, uz = vx + h * a3x, vy + h * a3y, vz + h * a3z
    s = k * sqrt(ux * ux + uy * uy + uz * uz)
    a4x, a4y, a4z = -s * ux, -s * uy, -s * uz - g
    c = h * h / 6.0
    d = h / 6.0
    return (px + h * vx + c * (a1x + a2x + a3x),
            py + h * vy + c * (a1y + a2y + a3y),
            pz + h * vz + c * (a1z + a2z + a3z),
            vx + d * (a1x + 2.0 * a2x + 2.0 * a3x + a4x),
            vy + d * (a1y + 2.0 * a2y + 2.0 * a3y + a4y),
            vz + d * (a1z + 2.0 * a2z + 2.0 * a3z + a4z))


_rk4_step = kernel(_rk4_floats)  # the same step compiled, for the grid below


@kernel
def _rk4_offsets(px: float, py: float, pz: float, vx: float, vy: float, vz: float, k: float, g: float, h: float,
                 span: np.ndarray) -> np.ndarray:
    """(M, 6) states at the offsets ``span`` (M,) >= 0 [s] in the direction of the step ``h`` (its sign).

    RK4 on a fixed grid of |h| up to the largest offset, then one partial RK4 step from the grid
    point just before each offset (on a grid point: a step of zero, the grid state itself). Compiled:
    the whole prediction of ~100 candidate times costs microseconds instead of half a millisecond.
    """
    step = abs(h)
    sign = 1.0 if h >= 0.0 else -1.0
    m = span.shape[0]
    top = 0.0
    for i in range(m):
        top = max(top, span[i])
    n = int(math.ceil(top / step))
    grid = np.empty((n + 1, 6))
    s = (px, py, pz, vx, vy, vz)
    for c in range(6):
        grid[0, c] = s[c]
    for j in range(1, n + 1):
        s = _rk4_step(s[0], s[1], s[2], s[3], s[4], s[5], k, g, h)
        for c in range(6):
            grid[j, c] = s[c]
    out = np.empty((m, 6))
    last = max(n - 1, 0)
    for i in range(m):
        j = min(int(span[i] / step), last)
        q = _rk4_step(grid[j, 0], grid[j, 1], grid[j, 2], grid[j, 3], grid[j, 4], grid[j, 5], k, g,
                      sign * (span[i] - j * step))
        for c in range(6):
            out[i, c] = q[c]
    return out


@entry
def _rk4_signed(px: float, py: float, pz: float, vx: float, vy: float, vz: float, k: float, g: float, step: float,
                dt: np.ndarray) -> np.ndarray:
    """(M, 6) states at the offsets ``dt`` (M,) of either sign: :func:`_rk4_offsets` once ahead (offsets
    >= 0) and once behind, each on its own grid of ``step``, put back in the offsets' order."""
    m = dt.shape[0]
    ahead = np.empty(m)
    behind = np.empty(m)
    na = 0
    nb = 0
    for i in range(m):
        if dt[i] >= 0.0:
            ahead[na] = dt[i]
            na += 1
        else:
            behind[nb] = -dt[i]
            nb += 1
    if nb == 0:
        return _rk4_offsets(px, py, pz, vx, vy, vz, k, g, step, ahead[:na])
    if na == 0:
        return _rk4_offsets(px, py, pz, vx, vy, vz, k, g, -step, behind[:nb])
    fwd = _rk4_offsets(px, py, pz, vx, vy, vz, k, g, step, ahead[:na])
    bwd = _rk4_offsets(px, py, pz, vx, vy, vz, k, g, -step, behind[:nb])
    out = np.empty((m, 6))
    ia = 0
    ib = 0
    for i in range(m):
        if dt[i] >= 0.0:
            out[i, :] = fwd[ia, :]
            ia += 1
        else:
            out[i, :] = bwd[ib, :]
            ib += 1
    return out


@entry
def _rk4_fan(px: float, py: float, pz: float, vx: float, vy: float, vz: float, k: float, g: float, step: float,
             dt: float, h_v: float, h_k: float) -> np.ndarray:
    """(8, 3) positions at the one offset ``dt`` [s] from the state with its velocity moved by +-h_v
    along x, y, z (rows 0-5: +x, -x, +y, -y, +z, -z) and its k moved to k + h_k and max(k - h_k, 0)
    (rows 6, 7): the central differences of :func:`propagate_ball` that the first look's gate takes
    (``gcs.mission.throw.ThrowStatus.position_std_m``), in one compiled call instead of eight, each the
    same arithmetic as propagate_ball's (k clamped at 0, the grid of ``step`` in the offset's direction)."""
    out = np.empty((8, 3))
    span = np.empty(1)
    span[0] = abs(dt)
    h = step if dt >= 0.0 else -step
    for r in range(8):
        # the velocity moved as v0 + dv is (each component plus its dv, 0.0 off the moved axis)
        d = (h_v if r % 2 == 0 else -h_v) if r < 6 else 0.0
        axis = r // 2
        kk = k if r < 6 else (k + h_k if r == 6 else max(k - h_k, 0.0))
        q = _rk4_offsets(px, py, pz, vx + (d if axis == 0 else 0.0), vy + (d if axis == 1 else 0.0),
                         vz + (d if axis == 2 else 0.0), max(kk, 0.0), g, h, span)
        for c in range(3):
            out[r, c] = q[0, c]
    return out


def propagate_fan(position_m: np.ndarray, velocity_mps: np.ndarray, drag_per_m: float, dt_s: float,
                  h_v_mps: float, h_k_per_m: float, g_mps2: float = 9.81, step_s: float = 0.005) -> np.ndarray:
    """:func:`_rk4_fan`: the (8, 3) positions at ``dt_s`` of the state with each velocity component moved
    by +-``h_v_mps`` and k by +-``h_k_per_m`` (k - h_k clamped at 0), equal to eight calls of
    :func:`propagate_ball` to the last bit and several times cheaper (its per-call cost is Python)."""
    p = [float(x) for x in position_m]
    v = [float(x) for x in velocity_mps]
    return _rk4_fan(*p, *v, float(drag_per_m), float(g_mps2), float(step_s), float(dt_s), float(h_v_mps),
                    float(h_k_per_m))


def propagate_ball(position_m: np.ndarray, velocity_mps: np.ndarray, drag_per_m: float,
                   dt_s: np.ndarray, g_mps2: float = 9.81, step_s: float = 0.005) -> tuple[np.ndarray, np.ndarray]:
    """Integrate the drag model from one state to many offsets ``dt_s`` (M,) (either sign).

    RK4 on a fixed grid of ``step_s``, then one partial RK4 step from the grid point
    just before each requested offset, per direction, in one compiled call
    (:func:`_rk4_signed`): cost grows with the horizon, not with the number of
    times asked for. Returns (M, 3) positions and velocities.
    """
    dt = np.ascontiguousarray(np.atleast_1d(np.asarray(dt_s, dtype=float)))
    k = max(float(drag_per_m), 0.0)
    p0 = [float(x) for x in position_m]
    v0 = [float(x) for x in velocity_mps]
    out = _rk4_signed(*p0, *v0, k, float(g_mps2), float(step_s), dt)
    p_out, v_out = out[:, :3], out[:, 3:]
    return p_out, v_out


# ------------------------------------------------------------------ filterpy EKF with an RK4 mean


COV_NODES = 3
"""Gauss-Legendre nodes per lead time of the predicted position's sensitivity integrals (:func:`_ball_cov_kernel`)."""
COV_GAUSS_X, COV_GAUSS_W = np.polynomial.legendre.leggauss(COV_NODES)
COV_GAUSS_X, COV_GAUSS_W = 0.5 * (COV_GAUSS_X + 1.0), 0.5 * COV_GAUSS_W  # on [0, 1]


def position_covariances(tau: np.ndarray, path_velocities: np.ndarray, v0: np.ndarray, drag_per_m: float,
                         covariance: np.ndarray) -> np.ndarray:
    """(N, 3, 3) covariances [m^2] of the predicted position at the leads ``tau`` (N,) [s] after a state
    with velocity ``v0``, drag k and 7x7 ``covariance`` over (position, velocity, k); ``path_velocities``
    (N * (1 + COV_NODES), 3): the predicted velocities at each lead, then at its quadrature nodes
    ``tau * COV_GAUSS_X`` (see :func:`_ball_cov_kernel`)."""
    # writable C-contiguous arrays, as the warm-up's: the kernel's one compiled signature
    return _ball_cov_kernel(np.asarray(tau, dtype=float), COV_GAUSS_X, COV_GAUSS_W,
                            np.ascontiguousarray(path_velocities, dtype=float), float(v0[0]), float(v0[1]),
                            float(v0[2]), float(drag_per_m), np.array(covariance, dtype=float))


def position_covariance_warm_up() -> None:
    """Compile (or load from the cache) :func:`_ball_cov_kernel` with the argument types
    :func:`position_covariances` passes: :func:`gcs.planning.warm_up` calls it before a flight."""
    position_covariances(np.zeros(1), np.ones((1 + COV_NODES, 3)), np.array([1.0, 0.0, 1.0]), 0.1, np.eye(7))


def filter_warm_up() -> None:
    """Compile (or load from the cache) the filter's kernels (:func:`_step_kernel`, :func:`_window_curvature`)
    with the argument types :class:`BallEstimator` passes: :func:`gcs.planning.warm_up` calls it before a flight."""
    est = BallEstimator()
    for i in range(40):  # 0.2 s of flight at 200 Hz: past the window the free-flight check needs
        t = 0.005 * i
        est.update(t, (1.0 + 2.0 * t, 0.5, 1.5 + 3.0 * t - 4.905 * t * t))


@entry
def _ball_cov_kernel(tau: np.ndarray, gx: np.ndarray, gw: np.ndarray, V: np.ndarray, v0x: float, v0y: float,
                     v0z: float, k: float, P: np.ndarray) -> np.ndarray:
    """(N, 3, 3) covariances ``J P J^T`` of the predicted position at the leads ``tau`` (N,) [s] after
    the snapshot, J its sensitivity to the snapshot's (position, velocity, k): identity in position;
    ``tau I + int_0^tau (tau - u) A(u) Kv(u) du`` in velocity and ``int_0^tau (tau - u) (a(u) + A(u)
    Kk(u)) du`` in k, with ``A = -k (|v| I + v v^T / |v|)`` and ``a = -|v| v`` the drag
    acceleration's derivatives on the predicted path, to second order in the drag's feedback
    (``Kv(u) = I + u (A(0) + A(u)) / 2``, ``Kk(u) = u (a(0) + a(u)) / 2``), by Gauss-Legendre
    quadrature on the nodes ``tau gx`` (weights ``gw``, both on [0, 1]); ``V`` (N * (1 + M), 3) holds
    the path's velocities at each lead, then at its M nodes. Against central differences of the predictor (as
    ``gcs.mission.throw.ThrowStatus.position_std_m`` takes them) on the snapshots of lockstep throws, the std is within
    0.4 % (median; 5 % worst) half a second ahead and 4 % (25 %) a second ahead."""
    n, m = tau.shape[0], gx.shape[0]
    v0 = (v0x, v0y, v0z)
    s0 = math.sqrt(v0x * v0x + v0y * v0y + v0z * v0z)
    A0 = np.empty((3, 3))
    for i in range(3):
        for j in range(3):
            A0[i, j] = -k * ((s0 if i == j else 0.0) + v0[i] * v0[j] / max(s0, 1e-9))
    A = np.empty((3, 3))
    Kv = np.empty((3, 3))
    J = np.empty((3, 7))
    out = np.empty((n, 3, 3))
    for a_ in range(n):
        t = tau[a_]
        for i in range(3):
            for j in range(7):
                J[i, j] = 0.0
            J[i, i] = 1.0
            J[i, 3 + i] = t
        for b in range(m):
            u = t * gx[b]
            w = (t - u) * t * gw[b]
            row = a_ * (m + 1) + 1 + b
            vx, vy, vz = V[row, 0], V[row, 1], V[row, 2]
            v = (vx, vy, vz)
            s = math.sqrt(vx * vx + vy * vy + vz * vz)
            for i in range(3):
                for j in range(3):
                    A[i, j] = -k * ((s if i == j else 0.0) + v[i] * v[j] / max(s, 1e-9))
            hu = 0.5 * u
            for i in range(3):
                for j in range(3):
                    Kv[i, j] = (1.0 if i == j else 0.0) + hu * (A0[i, j] + A[i, j])
            for i in range(3):
                for j in range(3):
                    acc = 0.0
                    for c in range(3):
                        acc += A[i, c] * Kv[c, j]
                    J[i, 3 + j] += w * acc
                acc = -s * v[i]
                for c in range(3):
                    acc += A[i, c] * hu * (-s0 * v0[c] - s * v[c])
                J[i, 6] += w * acc
        for i in range(3):
            for j in range(3):
                acc = 0.0
                for c in range(7):
                    for d in range(7):
                        acc += J[i, c] * P[c, d] * J[j, d]
                out[a_, i, j] = acc
    return out


class _DragEKF(ExtendedKalmanFilter):
    """filterpy's EKF; ``predict_x`` takes the RK4 mean computed together with F and Q."""

    def __init__(self) -> None:
        super().__init__(dim_x=7, dim_z=3)
        self.x_next = self.x

    def predict_x(self, u: object = 0) -> None:  # noqa: D102 - filterpy hook
        self.x = self.x_next


def _step_matrices(x: np.ndarray, dt: float, g: float, step_s: float, q_acc: float,
                   q_drag: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean (RK4), transition F and process noise Q over ``dt`` in sub-steps <= ``step_s``
    (:func:`_step_kernel`, compiled: the numpy form of the same sums cost a fifth of a frame's work)."""
    c = x[:, 0]
    xn, F, Q = _step_kernel(float(c[0]), float(c[1]), float(c[2]), float(c[3]), float(c[4]), float(c[5]),
                            float(c[6]), float(dt), float(g), float(step_s), float(q_acc), float(q_drag))
    return xn.reshape(7, 1), F, Q


@kernel
def _mul7(A: np.ndarray, B: np.ndarray, b_transposed: bool, out: np.ndarray) -> None:
    """out = A B (or A B^T) of 7 x 7 matrices, each entry summed in the order of the shared index."""
    for i in range(7):
        for j in range(7):
            acc = 0.0
            for m in range(7):
                acc += A[i, m] * (B[j, m] if b_transposed else B[m, j])
            out[i, j] = acc


@entry
def _step_kernel(px: float, py: float, pz: float, vx: float, vy: float, vz: float, k_raw: float, dt: float,
                 g: float, step_s: float, q_acc: float, q_drag: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The EKF's prediction over ``dt`` [s] from the state (position, velocity, k): per sub-step of at
    most ``step_s``, the RK4 mean, and the transition Fi = I + A h + (A h)^2 / 2 of the drag model's
    Jacobian A at the sub-step's start (second order in h), chained as F <- Fi F and
    Q <- Fi Q Fi^T + Qd, with Qd the white-acceleration (``q_acc`` [m^2/s^3]) and drag random-walk
    (``q_drag``) noise of one sub-step. k is clipped at 0 for the dynamics, kept as it is in the mean.
    Returns (x_next (7,), F (7, 7), Q (7, 7))."""
    n = max(1, int(math.ceil(dt / step_s - 1e-9)))
    h = dt / n
    k = max(k_raw, 0.0)
    qa, qb, qc, qk = q_acc * h ** 3 / 3.0, q_acc * h * h / 2.0, q_acc * h, q_drag * h
    F = np.eye(7)
    Q = np.zeros((7, 7))
    Ah = np.zeros((7, 7))
    Fi = np.empty((7, 7))
    T = np.empty((7, 7))
    for i in range(3):
        Ah[i, 3 + i] = h
    for _ in range(n):
        v = (vx, vy, vz)
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        for i in range(3):
            for j in range(3):
                Ah[3 + i, 3 + j] = -k * ((speed if i == j else 0.0) + v[i] * v[j] / speed) * h \
                    if speed > 1e-9 else 0.0
            Ah[3 + i, 6] = -speed * v[i] * h
        _mul7(Ah, Ah, False, T)      # Fi = I + Ah + (Ah Ah) / 2
        for i in range(7):
            for j in range(7):
                Fi[i, j] = (1.0 if i == j else 0.0) + Ah[i, j] + 0.5 * T[i, j]
        _mul7(Fi, F, False, T)       # F <- Fi F
        F[:, :] = T
        _mul7(Fi, Q, False, T)       # Q <- (Fi Q) Fi^T + Qd
        _mul7(T, Fi, True, Q)
        for i in range(3):
            Q[i, i] += qa
            Q[i, 3 + i] += qb
            Q[3 + i, i] += qb
            Q[3 + i, 3 + i] += qc
        Q[6, 6] += qk
        px, py, pz, vx, vy, vz = _rk4_step(px, py, pz, vx, vy, vz, k, g, h)
    x_next = np.array([px, py, pz, vx, vy, vz, k_raw])
    return x_next, F, Q


@entry
def _window_curvature(ts: np.ndarray, zs: np.ndarray, px: float, py: float, pz: float, vx: float, vy: float,
                      vz: float, k: float, t0: float, g: float, step_s: float) -> float:
    """|c2| [m/s^2] of the least-squares quadratic c0 + c1 tau + c2 tau^2 / 2 (tau: time from the
    window's mean) through the residuals between the samples ``zs`` (M, 3) at ``ts`` (M,) and the drag
    model's path from the state at ``t0``: the acceleration the model does not explain. The fit is
    solved on tau scaled to [-1, 1] (normal equations, well conditioned there). M >= 3 distinct times."""
    m = ts.shape[0]
    model = _rk4_signed(px, py, pz, vx, vy, vz, k, g, step_s, ts - t0)
    mean = 0.0
    for i in range(m):
        mean += ts[i]
    mean /= m
    scale = 0.0
    for i in range(m):
        scale = max(scale, abs(ts[i] - mean))
    if scale <= 0.0:
        return math.inf
    G = np.zeros((3, 3))
    B = np.zeros((3, 3))
    for i in range(m):
        s = (ts[i] - mean) / scale
        row = (1.0, s, 0.5 * s * s)
        for a in range(3):
            for b in range(3):
                G[a, b] += row[a] * row[b]
            for c in range(3):
                B[a, c] += row[a] * (zs[i, c] - model[i, c])
    coef = np.linalg.solve(G, B)
    c2 = 0.0
    for c in range(3):
        c2 += coef[2, c] * coef[2, c]
    return math.sqrt(c2) / (scale * scale)


# ------------------------------------------------------------------ the estimator


_NONE, _STARTING, _TRACKING, _LANDED = "none", "starting", "tracking", "landed"


class BallEstimator:
    """Tracks one ball at a time from timestamped mocap positions (arena frame).

    Each sample is validated (bad input raises ``ValueError`` and changes nothing
    but the ``rejected`` counter), then either starts a track (a fit over the first
    ``init_samples`` samples gives position and velocity), updates the EKF
    (Mahalanobis-gated at ``gate_sigma``) or holds a landed ball. A gap longer
    than ``reinit_after_s``, a ball leaving the ground after landing, or
    ``max_consecutive_outliers`` gated samples in a row start a new track.

    Every belief expires: :meth:`expire` forgets a track whose last accepted
    sample is older than ``reinit_after_s`` (the next sample would start a new
    track anyway), so ``in_flight`` and ``state`` cannot outlive the ball's
    disappearance from the stream.
    """

    def __init__(self, config: BallConfig | None = None, g_mps2: float = 9.81,
                 mocap_latency_s: float | None = None) -> None:
        defaults = None
        if config is None or mocap_latency_s is None:
            defaults = default_config()
        self.config: BallConfig = config if config is not None else defaults.ball
        self.g_mps2 = float(g_mps2)
        self.mocap_latency_s = float(mocap_latency_s if mocap_latency_s is not None
                                     else defaults.natnet.latency_s)
        if not (math.isfinite(self.g_mps2) and self.g_mps2 > 0):
            raise ValueError(f"g_mps2 must be a positive finite number, got {g_mps2!r}")
        if not (math.isfinite(self.mocap_latency_s) and self.mocap_latency_s >= 0):
            raise ValueError(f"mocap_latency_s must be >= 0 s, got {mocap_latency_s!r}")
        c = self.config
        self._R = np.eye(3) * c.measurement_std_m ** 2
        self._q_acc = c.accel_noise_mps2 ** 2
        self._q_drag = c.drag_noise_per_m_s ** 2
        self._ekf = _DragEKF()
        self._ekf.R = self._R.copy()
        self._mode = _NONE
        self._buffer: list[tuple[float, np.ndarray]] = []
        self._t_last: float | None = None      # last accepted measurement instant (host clock - latency)
        self._t_filter = math.nan               # time of the EKF state
        self._state: BallState | None = None
        self._consecutive = 0
        self._accepted_in_track = 0
        self._nis_mean = math.inf
        self._window: deque[tuple[float, np.ndarray]] = deque()
        self._in_flight = False                 # this track's free-flight verdict (kept while unjudgeable)
        self._vouched = False                   # this track was judged ballistic by the marker tracker
        self._last_flight: tuple[float, float, float] | None = None  # (t, k, var k) last judged in flight
        self.outliers = 0       #: samples gated as outliers (all tracks)
        self.reinits = 0        #: tracks started after the first one
        self.tracks = 0         #: tracks started, the first one included
        self.rejected = 0       #: calls refused with ValueError (bad input)
        self.accepted = 0       #: samples used
        self.expired = 0        #: tracks forgotten by :meth:`expire` (no sample for reinit_after_s)

    @classmethod
    def from_config(cls, cfg) -> "BallEstimator":
        """Build from the whole :class:`gcs.config.Config` (ball section, gravity, mocap latency)."""
        return cls(cfg.ball, g_mps2=cfg.vehicle.g_mps2, mocap_latency_s=cfg.natnet.latency_s)

    # ------------------------------------------------------------ read side

    @property
    def state(self) -> BallState | None:
        """Latest filtered state, or None while there is no (started) track."""
        return self._state

    @property
    def landed(self) -> bool:
        """True while the tracked ball rests below ``landed_height_m``."""
        return self._mode == _LANDED

    @property
    def in_flight(self) -> bool:
        """True when the track is consistent with free flight above the landed height.

        Beyond filter consistency (running NIS) it fits a quadratic to the residual
        between the last ``flight_window_s`` of samples and the model path: a ball
        held or swung by hand shows an acceleration the drag model does not have,
        which the filter itself would absorb for a while. The verdict is made on
        each accepted sample; while the window is too thin to judge (just after a
        short occlusion) the track keeps its last verdict, so a gap the filter
        bridges does not make the flag flicker. It never outlives the track:
        see :meth:`expire`.
        """
        return self._mode == _TRACKING and self._in_flight

    def expire(self, now_s: float) -> bool:
        """Forget the track if no sample was accepted for longer than ``reinit_after_s``; True if it did.

        ``now_s`` is the host clock (arrival time, like :meth:`update`'s ``t_s``).
        """
        if self._mode == _NONE or self._t_last is None:
            return False
        if float(now_s) - self.mocap_latency_s - self._t_last <= self.config.reinit_after_s:
            return False
        self.expired += 1
        self.reset()
        return True

    def _judge_flight(self) -> None:
        """Update this track's free-flight verdict after an accepted filter update."""
        c = self.config
        st = self._state
        if st is None or float(st.position[2]) <= c.landed_height_m or self._nis_mean > c.flight_nis_max:
            self._in_flight = False
        elif len(self._window) >= c.flight_min_samples and \
                self._window[-1][0] - self._window[0][0] >= 0.8 * c.flight_window_s:
            self._in_flight = self._window_is_ballistic()
        elif self._vouched:
            self._in_flight = True  # judged ballistic by the marker tracker on its own window (vouch_flight)
        # else: too few recent samples to judge: keep the verdict
        if self._in_flight:
            self._last_flight = (st.t_s, st.drag, float(st.covariance[6, 6]))

    def _window_is_ballistic(self) -> bool:
        c = self.config
        st = self._state
        ts = np.array([w[0] for w in self._window])
        zs = np.array([w[1] for w in self._window])
        p, v = st.position, st.velocity
        curvature = _window_curvature(ts, zs, float(p[0]), float(p[1]), float(p[2]), float(v[0]), float(v[1]),
                                      float(v[2]), max(float(st.drag), 0.0), float(st.t_s), self.g_mps2,
                                      float(c.step_s))
        return curvature <= c.flight_accel_tol_mps2

    def predict_states(self, times_s: object) -> tuple[np.ndarray, np.ndarray]:
        """Positions and velocities (N, 3) at host-clock times (N,) [s], drag model, RK4."""
        st = self._require_state()
        t = np.atleast_1d(np.asarray(times_s, dtype=float))
        if t.ndim != 1:
            raise ValueError(f"times_s must be a scalar or a 1-D array, got shape {t.shape}")
        if not np.all(np.isfinite(t)):
            raise ValueError("times_s must be finite")
        return propagate_ball(st.position, st.velocity, st.drag, t - st.t_s, self.g_mps2, self.config.step_s)

    def predict(self, times_s: object) -> np.ndarray:
        """Positions (N, 3) [m] at host-clock times (N,) [s]."""
        return self.predict_states(times_s)[0]

    def _require_state(self) -> BallState:
        if self._state is None:
            raise NoTrackError("no ball track yet")
        return self._state

    # ------------------------------------------------------------ write side

    def vouch_flight(self) -> None:
        """The current track is a ball in free flight, as the marker tracker judged it on a window of
        its own (gcs.estimation.markers: a quadratic fit that agrees with gravity within the noise's
        statistics). Until this track's own window is long enough to judge (ball.flight_window_s), that
        verdict stands, so a throw is not judged ~60 ms after the tracker found it; from then on the
        window test judges as for any track. A new track (a restart) is not vouched for."""
        if self._mode in (_STARTING, _TRACKING):
            self._vouched = True
            if self._mode == _TRACKING and self._nis_mean <= self.config.flight_nis_max \
                    and self._state is not None and float(self._state.position[2]) > self.config.landed_height_m:
                self._in_flight = True

    def reset(self) -> None:
        """Forget the track (counters are kept)."""
        self._mode = _NONE
        self._buffer = []
        self._state = None
        self._t_last = None
        self._in_flight = False

    def update(self, t_s: float, position_m: object) -> UpdateResult:
        """Feed one mocap position [m, arena] that arrived at host time ``t_s`` [s]."""
        t, z = self._validate(t_s, position_m)
        c = self.config
        if self._mode == _NONE:
            return self._begin(t, z, "first measurement")
        gap = t - self._t_last
        if gap > c.reinit_after_s:
            return self._begin(t, z, f"gap of {gap:.3f} s > reinit_after_s={c.reinit_after_s} s")
        if self._mode == _LANDED:
            if z[2] > c.landed_height_m + self._lift_margin():
                return self._begin(t, z, "ball left the ground after landing: new throw")
            self._t_last = t
            self.accepted += 1
            return UpdateResult(UpdateStatus.ACCEPTED, "on the ground")
        if self._mode == _STARTING:
            return self._starting(t, z)
        return self._filter(t, z)

    def _lift_margin(self) -> float:
        return max(5.0 * self.config.measurement_std_m, 0.01)

    def _validate(self, t_s: object, position_m: object) -> tuple[float, np.ndarray]:
        try:
            t = float(t_s)
            z = np.array(position_m, dtype=float)
        except (TypeError, ValueError) as exc:
            self.rejected += 1
            raise ValueError(f"ball update: time and position must be numbers ({exc})") from None
        if not math.isfinite(t):
            self.rejected += 1
            raise ValueError(f"ball update: t_s must be finite, got {t_s!r}")
        if z.shape != (3,):
            self.rejected += 1
            raise ValueError(f"ball update: position_m must have shape (3,), got {z.shape}")
        if not np.all(np.isfinite(z)):
            self.rejected += 1
            raise ValueError(f"ball update: position_m must be finite, got {z.tolist()}")
        if float(np.max(np.abs(z))) > MAX_ABS_POSITION_M:
            self.rejected += 1
            raise ValueError(f"ball update: position_m {z.tolist()} is beyond {MAX_ABS_POSITION_M} m")
        t -= self.mocap_latency_s
        if self._t_last is not None and t <= self._t_last:
            self.rejected += 1
            raise ValueError(f"ball update: t_s={t_s!r} is not after the last accepted measurement "
                             f"(t_s={self._t_last + self.mocap_latency_s!r})")
        return t, z

    def _begin(self, t: float, z: np.ndarray, reason: str) -> UpdateResult:
        if self.tracks > 0:
            self.reinits += 1
        self.tracks += 1
        self._state = None
        self._consecutive = 0
        self._accepted_in_track = 0
        self._nis_mean = math.inf
        self._window.clear()
        self._in_flight = False
        self._vouched = False
        self._t_last = t
        self.accepted += 1
        if z[2] <= self.config.landed_height_m:
            self._mode = _LANDED
            self._buffer = []
            self._last_flight = None  # on the ground: the next flight is a new throw, its drag is its own
            return UpdateResult(UpdateStatus.REINITIALISED, reason + "; ball on the ground")
        self._mode = _STARTING
        self._buffer = [(t, z)]
        return UpdateResult(UpdateStatus.REINITIALISED, reason)

    def _starting(self, t: float, z: np.ndarray) -> UpdateResult:
        c = self.config
        tb, zb = self._buffer[-1]
        speed = float(np.linalg.norm(z - zb)) / (t - tb)
        if speed > c.max_speed_mps:
            self.outliers += 1
            self._consecutive += 1
            if self._consecutive >= 2:
                return self._begin(t, z, f"{self._consecutive} implausible jumps while starting a track")
            return UpdateResult(UpdateStatus.OUTLIER, f"jump implies {speed:.1f} m/s > max_speed_mps")
        self._consecutive = 0
        self._buffer.append((t, z))
        self._t_last = t
        self.accepted += 1
        if len(self._buffer) < c.init_samples:
            return UpdateResult(UpdateStatus.ACCEPTED, f"starting track ({len(self._buffer)}/{c.init_samples})")
        self._start_filter()
        self._mode = _TRACKING
        return UpdateResult(UpdateStatus.ACCEPTED, "track started")

    def _start_filter(self) -> None:
        """Least-squares position/velocity at the last buffered sample, gravity and prior drag removed."""
        c = self.config
        ts = np.array([b[0] for b in self._buffer])
        zs = np.array([b[1] for b in self._buffer])
        tau = ts - ts[-1]
        X = np.column_stack([np.ones_like(tau), tau])
        XtX_inv = np.linalg.inv(X.T @ X)
        coef = XtX_inv @ X.T @ zs                     # first pass: no acceleration
        for _ in range(2):                            # then remove gravity + prior drag
            acc = ball_accel(coef[1], c.drag_prior_per_m, self.g_mps2)
            coef = XtX_inv @ X.T @ (zs - 0.5 * np.outer(tau * tau, acc))
        x = np.zeros((7, 1))
        x[:3, 0] = coef[0]
        x[3:6, 0] = coef[1]
        x[6, 0] = c.drag_prior_per_m
        drag_var = c.drag_prior_std_per_m ** 2
        carry = self._last_flight
        if carry is not None and 0.0 <= ts[0] - carry[0] <= DRAG_CARRY_S:
            # the same ball, restarted (outlier streak, long occlusion): keep what was learnt of k
            x[6, 0] = carry[1]
            drag_var = min(carry[2] + self._q_drag * (ts[-1] - carry[0]), drag_var)
        P = np.zeros((7, 7))
        cov = XtX_inv * (4.0 * c.measurement_std_m ** 2)   # x4: hand release, unmodelled drag
        P[:3, :3] = _I3 * cov[0, 0]
        P[:3, 3:6] = P[3:6, :3] = _I3 * cov[0, 1]
        P[3:6, 3:6] = _I3 * cov[1, 1]
        P[6, 6] = drag_var
        ekf = self._ekf
        ekf.x = x
        ekf.P = P
        ekf.x_post, ekf.P_post = x.copy(), P.copy()
        self._t_filter = float(ts[-1])
        self._accepted_in_track = len(ts)
        self._window.extend(self._buffer)
        self._publish()

    def _filter(self, t: float, z: np.ndarray) -> UpdateResult:
        c = self.config
        ekf = self._ekf
        saved = (ekf.x, ekf.P, ekf.x_prior, ekf.P_prior, ekf.F, ekf.Q)
        ekf.x_next, ekf.F, ekf.Q = _step_matrices(ekf.x, t - self._t_filter, self.g_mps2, c.step_s,
                                                  self._q_acc, self._q_drag)
        ekf.predict()
        y = z - ekf.x[:3, 0]
        S = ekf.P[:3, :3] + self._R
        d2 = float(y @ np.linalg.solve(S, y))
        d = math.sqrt(max(d2, 0.0))
        if d > c.gate_sigma:
            ekf.x, ekf.P, ekf.x_prior, ekf.P_prior, ekf.F, ekf.Q = saved
            self.outliers += 1
            self._consecutive += 1
            if self._consecutive >= c.max_consecutive_outliers:
                return self._begin(t, z, f"{self._consecutive} consecutive outliers")
            return UpdateResult(UpdateStatus.OUTLIER, f"innovation {d:.1f} sigma > gate_sigma={c.gate_sigma}", d)
        ekf.update(z.reshape(3, 1), lambda _x: _H, lambda x: x[:3])
        if ekf.x[6, 0] < 0.0:                          # k >= 0: project the mean
            ekf.x[6, 0] = 0.0
        ekf.P = 0.5 * (ekf.P + ekf.P.T)
        self._t_filter = t
        self._t_last = t
        self._consecutive = 0
        self._accepted_in_track += 1
        self.accepted += 1
        self._nis_mean = d2 if not math.isfinite(self._nis_mean) else 0.9 * self._nis_mean + 0.1 * d2
        self._window.append((t, z))
        while self._window and self._window[0][0] < t - c.flight_window_s - 1e-9:
            self._window.popleft()
        self._publish()
        if ekf.x[2, 0] <= c.landed_height_m:
            self._mode = _LANDED
            self._in_flight = False
            self._last_flight = None  # landed: the next flight is a new throw, its drag is its own
            return UpdateResult(UpdateStatus.ACCEPTED, "landed", d)
        self._judge_flight()
        return UpdateResult(UpdateStatus.ACCEPTED, "filter update", d)

    def _publish(self) -> None:
        x, P = self._ekf.x[:, 0], self._ekf.P
        pos, vel, cov = x[:3].copy(), x[3:6].copy(), P.copy()
        for a in (pos, vel, cov):
            a.setflags(write=False)
        self._state = BallState(t_s=self._t_filter, position=pos, velocity=vel, drag=float(x[6]), covariance=cov)
