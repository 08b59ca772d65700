"""Every frame conversion of the project, in one place.

Frames:
- arena: right-handed, z up, metres (the frame ``gcs`` plans in); body FLU
  (x forward, y left, z up = thrust axis).
- NED / FRD: what MAVLink speaks. ``ned_from_arena`` (config
  ``arena.ned_from_arena``) maps arena vectors to NED; default arena x = north,
  y = west, z = up, i.e. diag(1, -1, -1).
- mocap: what NatNet streams (Motive is Y-up by default). ``arena_from_mocap``
  (config ``natnet.arena_from_mocap``) maps mocap vectors to arena vectors.
  A rigid body's local axes are taken to be defined the same way as the mocap
  axes (create the rigid body in Motive with the vehicle level, facing arena
  +x), so the same matrix maps body-local axes to FLU.

Quaternions: NatNet is scalar-last (x, y, z, w), MAVLink scalar-first
(w, x, y, z). Rotation matrices ``R_a_b`` map b-frame vectors into frame a.

Speed: a controller tick converts one pose, so the quaternion <-> matrix
conversions are written out on plain floats (scipy's ``Rotation`` costs tens of
microseconds per call in object set-up; tests check these against it). The
``*_rows`` forms take and give nested tuples (``Mat3``) for the flight loop's
hot path; the ndarray forms wrap them.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

Vec3 = tuple[float, float, float]
Mat3 = tuple[Vec3, Vec3, Vec3]

#: FLU <-> FRD (its own inverse).
FLU_FRD = np.diag([1.0, -1.0, -1.0])

#: Default arena (x north, y west, z up) -> NED.
DEFAULT_NED_FROM_ARENA = np.diag([1.0, -1.0, -1.0])

#: Default Motive Y-up mocap -> arena z-up: arena = (x_m, -z_m, y_m).
DEFAULT_ARENA_FROM_MOCAP = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]])


def as_matrix3(m: object, name: str = "matrix") -> np.ndarray:
    """A validated proper rotation matrix (3x3, orthonormal, det +1)."""
    a = np.asarray(m, dtype=float)
    if a.shape != (3, 3) or not np.all(np.isfinite(a)):
        raise ValueError(f"{name} must be a finite 3x3 matrix")
    if not np.allclose(a @ a.T, np.eye(3), atol=1e-6) or np.linalg.det(a) < 0:
        raise ValueError(f"{name} must be a proper rotation matrix")
    return a


def rotation_rows(m: object, name: str = "matrix") -> Mat3:
    """A validated proper rotation matrix as nested float tuples (for the ``*_rows`` functions)."""
    a = as_matrix3(m, name)
    return tuple(tuple(float(x) for x in row) for row in a.tolist())  # type: ignore[return-value]


def _matmul_rows(A: Mat3, B: Mat3) -> Mat3:
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    (b00, b01, b02), (b10, b11, b12), (b20, b21, b22) = B
    return ((a00 * b00 + a01 * b10 + a02 * b20, a00 * b01 + a01 * b11 + a02 * b21, a00 * b02 + a01 * b12 + a02 * b22),
            (a10 * b00 + a11 * b10 + a12 * b20, a10 * b01 + a11 * b11 + a12 * b21, a10 * b02 + a11 * b12 + a12 * b22),
            (a20 * b00 + a21 * b10 + a22 * b20, a20 * b01 + a21 * b11 + a22 * b21, a20 * b02 + a21 * b12 + a22 * b22))


def _transpose_rows(A: Mat3) -> Mat3:
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = A
    return ((a00, a10, a20), (a01, a11, a21), (a02, a12, a22))


def matrix_rows_from_quat_xyzw(q_xyzw: object) -> Mat3:
    """Rotation matrix of a scalar-last quaternion, normalised first (as scipy's ``Rotation.from_quat``).

    Raises ValueError for a zero-norm or non-finite quaternion."""
    x, y, z, w = (float(c) for c in q_xyzw)  # type: ignore[attr-defined]
    n = math.sqrt(x * x + y * y + z * z + w * w)
    if not (n > 0.0 and math.isfinite(n)):
        raise ValueError(f"quaternion {(x, y, z, w)!r} has no direction (zero or non-finite norm)")
    x, y, z, w = x / n, y / n, z / n, w / n
    x2, y2, z2, w2 = x * x, y * y, z * z, w * w
    xy, zw, xz, yw, yz, xw = x * y, z * w, x * z, y * w, y * z, x * w
    return ((x2 - y2 - z2 + w2, 2.0 * (xy - zw), 2.0 * (xz + yw)),
            (2.0 * (xy + zw), -x2 + y2 - z2 + w2, 2.0 * (yz - xw)),
            (2.0 * (xz - yw), 2.0 * (yz + xw), -x2 - y2 + z2 + w2))


def quat_xyzw_from_matrix_rows(R: object) -> tuple[float, float, float, float]:
    """Scalar-last unit quaternion of a rotation matrix: scipy's ``Rotation.from_matrix`` method
    (Markley's: the largest of the trace and the diagonal picks the formula; same sign), without its
    SVD re-orthogonalisation (callers pass rotation matrices). Raises ValueError for det <= 0."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = ((float(c) for c in row) for row in R)  # type: ignore[attr-defined]
    det = (m00 * (m11 * m22 - m12 * m21) - m01 * (m10 * m22 - m12 * m20) + m02 * (m10 * m21 - m11 * m20))
    if not det > 0.0:
        raise ValueError(f"not a rotation matrix (determinant {det!r} <= 0)")
    tr = m00 + m11 + m22
    if m00 >= m11 and m00 >= m22 and m00 >= tr:
        q = (1.0 - tr + 2.0 * m00, m10 + m01, m20 + m02, m21 - m12)
    elif m11 >= m22 and m11 >= tr:
        q = (m10 + m01, 1.0 - tr + 2.0 * m11, m21 + m12, m02 - m20)
    elif m22 >= tr:
        q = (m20 + m02, m21 + m12, 1.0 - tr + 2.0 * m22, m10 - m01)
    else:
        q = (m21 - m12, m02 - m20, m10 - m01, 1.0 + tr)
    n = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return (q[0] / n, q[1] / n, q[2] / n, q[3] / n)


# ---------------------------------------------------------------- body rates


def frd_from_flu_rates(omega_flu: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) in FRD from FLU rates: (p, -q, -r)."""
    w = np.asarray(omega_flu, dtype=float)
    return w * np.array([1.0, -1.0, -1.0])


flu_from_frd_rates = frd_from_flu_rates


def frd_from_flu_rate_floats(p: float, q: float, r: float) -> Vec3:
    """:func:`frd_from_flu_rates` on three floats (the per-command form)."""
    return p, -q, -r


# ---------------------------------------------------------------- arena <-> NED


def ned_from_arena(vec_arena: np.ndarray, ned_from_arena_m: np.ndarray = DEFAULT_NED_FROM_ARENA) -> np.ndarray:
    """Arena vectors (..., 3) to NED."""
    return np.asarray(vec_arena, dtype=float) @ np.asarray(ned_from_arena_m).T


def arena_from_ned(vec_ned: np.ndarray, ned_from_arena_m: np.ndarray = DEFAULT_NED_FROM_ARENA) -> np.ndarray:
    """NED vectors (..., 3) to arena."""
    return np.asarray(vec_ned, dtype=float) @ np.asarray(ned_from_arena_m)


def R_ned_frd_from_arena_flu(R_arena_flu: np.ndarray,
                             ned_from_arena_m: np.ndarray = DEFAULT_NED_FROM_ARENA) -> np.ndarray:
    """Attitude as MAVLink sees it (FRD body in NED) from the arena attitude (FLU in arena)."""
    return np.asarray(ned_from_arena_m) @ R_arena_flu @ FLU_FRD


def R_arena_flu_from_ned_frd(R_ned_frd: np.ndarray,
                             ned_from_arena_m: np.ndarray = DEFAULT_NED_FROM_ARENA) -> np.ndarray:
    """Inverse of :func:`R_ned_frd_from_arena_flu`."""
    return np.asarray(ned_from_arena_m).T @ R_ned_frd @ FLU_FRD


# ---------------------------------------------------------------- mocap <-> arena


def arena_from_mocap(vec_mocap: np.ndarray, arena_from_mocap_m: np.ndarray = DEFAULT_ARENA_FROM_MOCAP) -> np.ndarray:
    """Mocap positions (..., 3) to arena."""
    return np.asarray(vec_mocap, dtype=float) @ np.asarray(arena_from_mocap_m).T


def mocap_from_arena(vec_arena: np.ndarray, arena_from_mocap_m: np.ndarray = DEFAULT_ARENA_FROM_MOCAP) -> np.ndarray:
    """Arena positions (..., 3) to mocap."""
    return np.asarray(vec_arena, dtype=float) @ np.asarray(arena_from_mocap_m)


def arena_point_from_mocap_rows(p_mocap: object, arena_from_mocap_rows: Mat3) -> Vec3:
    """One mocap position to arena, on floats (the flight loop's per-frame form of :func:`arena_from_mocap`)."""
    x, y, z = (float(c) for c in p_mocap)  # type: ignore[attr-defined]
    (a00, a01, a02), (a10, a11, a12), (a20, a21, a22) = arena_from_mocap_rows
    return (a00 * x + a01 * y + a02 * z, a10 * x + a11 * y + a12 * z, a20 * x + a21 * y + a22 * z)


def R_arena_flu_rows_from_mocap_quat(q_xyzw: object, arena_from_mocap_rows: Mat3) -> Mat3:
    """Vehicle attitude (FLU in arena) from a NatNet scalar-last quaternion, as nested tuples.

    Raises ValueError for a quaternion of zero or non-finite norm."""
    M = arena_from_mocap_rows
    return _matmul_rows(_matmul_rows(M, matrix_rows_from_quat_xyzw(q_xyzw)), _transpose_rows(M))


def R_arena_flu_from_mocap_quat(q_xyzw: np.ndarray,
                                arena_from_mocap_m: np.ndarray = DEFAULT_ARENA_FROM_MOCAP) -> np.ndarray:
    """Vehicle attitude (FLU in arena) from a NatNet scalar-last quaternion."""
    M = tuple(tuple(row) for row in np.asarray(arena_from_mocap_m, dtype=float).tolist())
    return np.array(R_arena_flu_rows_from_mocap_quat(q_xyzw, M))  # type: ignore[arg-type]


def mocap_quat_from_R_arena_flu(R_arena_flu: np.ndarray,
                                arena_from_mocap_m: np.ndarray = DEFAULT_ARENA_FROM_MOCAP) -> np.ndarray:
    """NatNet scalar-last quaternion for an arena attitude (inverse of the above)."""
    M = tuple(tuple(row) for row in np.asarray(arena_from_mocap_m, dtype=float).tolist())
    R = tuple(tuple(row) for row in np.asarray(R_arena_flu, dtype=float).tolist())
    return np.array(quat_xyzw_from_matrix_rows(_matmul_rows(_matmul_rows(_transpose_rows(M), R), M)))  # type: ignore[arg-type]


# ---------------------------------------------------------------- quaternions


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Scalar-first quaternion (MAVLink order) from a rotation matrix."""
    x, y, z, w = quat_xyzw_from_matrix_rows(np.asarray(R, dtype=float).tolist())
    return np.array([w, x, y, z])


def matrix_from_quat_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix from a scalar-first quaternion (MAVLink order)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return np.array(matrix_rows_from_quat_xyzw((x, y, z, w)))


def euler_rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] (intrinsic z-y-x, aerospace convention) of R_ned_frd."""
    yaw, pitch, roll = Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def yaw_of_R_arena_flu(R_arena_flu: np.ndarray) -> float:
    """Heading [rad] of the body x axis in the arena x-y plane, from +x towards +y."""
    return math.atan2(float(R_arena_flu[1][0]), float(R_arena_flu[0][0]))  # type: ignore[index]
