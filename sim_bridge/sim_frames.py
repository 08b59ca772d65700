"""The simulator's own frame conversions, written from the definitions, not from ``gcs.io.frames``.

The simulator is the second opinion on the controller's conventions: were it to
borrow the controller's conversions, a sign or transpose mistake there would be
made on both sides and cancel out. So these are derived again from the
definitions (DESIGN.md, "Conventions"), and tests hold the two to each other.

Frames:

- arena: right-handed, z up, metres; body FLU (x forward, y left, z up).
- MAVLink: NED world, FRD body. ``ned_from_arena`` N maps an arena vector to
  NED (``v_ned = N v_arena``, config ``arena.ned_from_arena``). FRD is FLU with
  y and z negated: ``v_frd = F v_flu``, ``F = diag(1, -1, -1)``, its own inverse.
  So the attitude MAVLink reports is ``R_ned_frd = N R_arena_flu F``, and body
  rates are ``(p, -q, -r)`` of the FLU rates.
- mocap: what NatNet streams (Motive is Y-up). ``arena_from_mocap`` M maps a
  mocap vector to the arena (``v_arena = M v_mocap``, config
  ``natnet.arena_from_mocap``), so ``v_mocap = M^T v_arena``. A rigid body's
  local axes are the mocap axes of the vehicle sitting level facing arena +x, so
  the same M takes them to FLU, and the pose Motive streams is
  ``R_mocap_local = M^T R_arena_flu M``.

A rotation matrix ``R_a_b`` maps b-frame vectors into frame a. Quaternions are
unit ``(x, y, z, w)``: NatNet sends them scalar-last, MAVLink scalar-first
``(w, x, y, z)``; of ``q`` and ``-q`` the one whose largest component is
positive is given. Results are plain floats (3-tuples, nested 3x3 tuples);
numpy arrays are accepted wherever a sequence is. The vector maps and the
MAVLink attitude are numpy products (whose zero results are +0.0, as the
bytes the simulator has always sent); the mocap attitude is summed out here.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

IDENTITY: Mat3 = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))

DEFAULT_NED_FROM_ARENA: Mat3 = ((1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (0.0, 0.0, -1.0))
"""Arena x north, y west, z up: NED = (x, -y, -z)."""

ROTATION_TOLERANCE = 1e-6
"""How far from orthonormal a configured rotation matrix may be."""

_FLU_FRD = np.diag([1.0, -1.0, -1.0])
"""F: FLU to FRD and back."""
_FLU_FRD_SIGNS = np.array([1.0, -1.0, -1.0])


def _vec(v: Sequence[float]) -> Vec3:
    x, y, z = v
    return float(x), float(y), float(z)


def _mat(m: Sequence[Sequence[float]]) -> Mat3:
    r0, r1, r2 = m
    return _vec(r0), _vec(r1), _vec(r2)


def rotation(m: Sequence[Sequence[float]], name: str = "matrix") -> Mat3:
    """``m`` as a proper rotation (3x3, finite, orthonormal, determinant +1); ValueError naming ``name``."""
    try:
        a = _mat(m)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite 3x3 matrix") from None
    if not all(math.isfinite(x) for row in a for x in row):
        raise ValueError(f"{name} must be a finite 3x3 matrix")
    gram = matmul(a, transpose(a))
    if any(abs(gram[i][j] - IDENTITY[i][j]) > ROTATION_TOLERANCE for i in range(3) for j in range(3)) \
            or determinant(a) < 0.0:
        raise ValueError(f"{name} must be a proper rotation matrix")
    return a


def transpose(a: Sequence[Sequence[float]]) -> Mat3:
    return ((float(a[0][0]), float(a[1][0]), float(a[2][0])),
            (float(a[0][1]), float(a[1][1]), float(a[2][1])),
            (float(a[0][2]), float(a[1][2]), float(a[2][2])))


def matmul(a: Sequence[Sequence[float]], b: Sequence[Sequence[float]]) -> Mat3:
    """``a @ b``: entry (i, j) is row i of a times column j of b."""
    A, B = _mat(a), _mat(b)
    rows = (tuple(A[i][0] * B[0][j] + A[i][1] * B[1][j] + A[i][2] * B[2][j] for j in range(3)) for i in range(3))
    return tuple(rows)  # type: ignore[return-value]


def determinant(a: Sequence[Sequence[float]]) -> float:
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = _mat(a)
    return a00 * (a11 * a22 - a12 * a21) - a01 * (a10 * a22 - a12 * a20) + a02 * (a10 * a21 - a11 * a20)


# ---------------------------------------------------------------- MAVLink: NED / FRD


def ned_from_arena(v_arena: Sequence[float], ned_from_arena_m: Sequence[Sequence[float]] = DEFAULT_NED_FROM_ARENA
                   ) -> Vec3:
    """An arena vector (position [m], velocity [m/s]) in NED: ``N v``."""
    return _vec(np.asarray(ned_from_arena_m, dtype=float) @ np.asarray(v_arena, dtype=float))


def frd_from_flu(v_flu: Sequence[float]) -> Vec3:
    """A body vector (e.g. rates [rad/s]) from FLU to FRD: ``F v`` = (x, -y, -z). F is its own inverse."""
    return _vec(np.asarray(v_flu, dtype=float) * _FLU_FRD_SIGNS)


flu_from_frd = frd_from_flu


def R_ned_frd(R_arena_flu: Sequence[Sequence[float]],
              ned_from_arena_m: Sequence[Sequence[float]] = DEFAULT_NED_FROM_ARENA) -> Mat3:
    """The attitude MAVLink reports: ``N R F`` (an FRD vector to FLU, to the arena, to NED)."""
    return _mat(np.asarray(ned_from_arena_m, dtype=float) @ np.asarray(R_arena_flu, dtype=float) @ _FLU_FRD)


# ---------------------------------------------------------------- NatNet: mocap frame


def mocap_from_arena(v_arena: Sequence[float], arena_from_mocap_m: Sequence[Sequence[float]]) -> Vec3:
    """An arena position [m] in the mocap frame: ``M^T v``."""
    return _vec(np.asarray(arena_from_mocap_m, dtype=float).T @ np.asarray(v_arena, dtype=float))


def mocap_quat_xyzw(R_arena_flu: Sequence[Sequence[float]], arena_from_mocap_m: Sequence[Sequence[float]]) -> Quat:
    """The scalar-last quaternion Motive streams for a vehicle attitude: that of ``M^T R M``."""
    M = _mat(arena_from_mocap_m)
    return quat_xyzw_from_matrix(matmul(matmul(transpose(M), R_arena_flu), M))


# ---------------------------------------------------------------- rotations and angles


def quat_xyzw_from_matrix(R: Sequence[Sequence[float]]) -> Quat:
    """Unit quaternion (x, y, z, w) of a rotation matrix, its largest component positive.

    From ``R`` of a unit quaternion: ``4 w^2 = 1 + tr``, ``4 x^2 = 1 - tr + 2 R00``
    (likewise y, z), and the off-diagonal sums and differences are ``4 xy``,
    ``4 xw`` and so on. Dividing by the largest component (chosen by the largest
    of ``tr, R00, R11, R22``) keeps the division well away from zero; the
    vector is then normalised. ValueError if ``R`` is not a rotation (det <= 0)."""
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = _mat(R)
    det = determinant(((r00, r01, r02), (r10, r11, r12), (r20, r21, r22)))
    if not det > 0.0:
        raise ValueError(f"not a rotation matrix (determinant {det!r})")
    tr = r00 + r11 + r22
    if r00 >= r11 and r00 >= r22 and r00 >= tr:  # x largest: the vector is 4x (x, y, z, w)
        q = (1.0 - tr + 2.0 * r00, r10 + r01, r20 + r02, r21 - r12)
    elif r11 >= r22 and r11 >= tr:  # 4y (x, y, z, w)
        q = (r10 + r01, 1.0 - tr + 2.0 * r11, r21 + r12, r02 - r20)
    elif r22 >= tr:  # 4z (x, y, z, w)
        q = (r20 + r02, r21 + r12, 1.0 - tr + 2.0 * r22, r10 - r01)
    else:  # 4w (x, y, z, w)
        q = (r21 - r12, r02 - r20, r10 - r01, 1.0 + tr)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return q[0] / n, q[1] / n, q[2] / n, q[3] / n


def quat_wxyz_from_matrix(R: Sequence[Sequence[float]]) -> Quat:
    """The same quaternion scalar-first (MAVLink's order)."""
    x, y, z, w = quat_xyzw_from_matrix(R)
    return w, x, y, z


def matrix_from_quat_xyzw(q_xyzw: Sequence[float]) -> Mat3:
    """Rotation matrix of a scalar-last quaternion (normalised first); ValueError without a direction."""
    x, y, z, w = (float(c) for c in q_xyzw)
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"quaternion {(x, y, z, w)!r} has no direction")
    x, y, z, w = x / n, y / n, z / n, w / n
    return ((1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - z * w), 2.0 * (x * z + y * w)),
            (2.0 * (x * y + z * w), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - x * w)),
            (2.0 * (x * z - y * w), 2.0 * (y * z + x * w), 1.0 - 2.0 * (x * x + y * y)))


def euler_rpy(R_ned_frd_m: Sequence[Sequence[float]]) -> Vec3:
    """Roll, pitch, yaw [rad] of ``R = Rz(yaw) Ry(pitch) Rx(roll)`` (MAVLink's ATTITUDE).

    That product has ``R20 = -sin(pitch)``, ``(R21, R22) = cos(pitch) (sin, cos)(roll)``
    and ``(R10, R00) = cos(pitch) (sin, cos)(yaw)``. At pitch +-90 degrees roll and
    yaw turn about the same axis: roll is taken as 0 and the yaw from the
    first column's neighbours (``R01 = -sin(yaw)``, ``R11 = cos(yaw)`` there)."""
    (r00, r01, _), (r10, r11, _), (r20, r21, r22) = _mat(R_ned_frd_m)
    pitch = math.asin(max(-1.0, min(1.0, 0.0 - r20)))  # 0 - r20: a level vehicle's pitch is +0.0, not -0.0
    if math.hypot(r21, r22) < 1e-12:
        return 0.0, pitch, math.atan2(-r01, r11)
    return math.atan2(r21, r22), pitch, math.atan2(r10, r00)


def yaw_of(R_arena_flu: Sequence[Sequence[float]]) -> float:
    """Heading [rad] of the body x axis in the arena x-y plane, from +x towards +y."""
    return math.atan2(float(R_arena_flu[1][0]), float(R_arena_flu[0][0]))


__all__ = ["DEFAULT_NED_FROM_ARENA", "IDENTITY", "Mat3", "Quat", "Vec3", "R_ned_frd", "determinant", "euler_rpy",
           "flu_from_frd", "frd_from_flu", "matmul", "matrix_from_quat_xyzw",
           "mocap_from_arena", "mocap_quat_xyzw", "ned_from_arena", "quat_wxyz_from_matrix", "quat_xyzw_from_matrix",
           "rotation", "transpose", "yaw_of"]
