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
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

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


# ---------------------------------------------------------------- body rates


def frd_from_flu_rates(omega_flu: np.ndarray) -> np.ndarray:
    """Body rates (p, q, r) in FRD from FLU rates: (p, -q, -r)."""
    w = np.asarray(omega_flu, dtype=float)
    return w * np.array([1.0, -1.0, -1.0])


flu_from_frd_rates = frd_from_flu_rates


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


def R_arena_flu_from_mocap_quat(q_xyzw: np.ndarray,
                                arena_from_mocap_m: np.ndarray = DEFAULT_ARENA_FROM_MOCAP) -> np.ndarray:
    """Vehicle attitude (FLU in arena) from a NatNet scalar-last quaternion."""
    M = np.asarray(arena_from_mocap_m)
    R_mocap_local = Rotation.from_quat(np.asarray(q_xyzw, dtype=float)).as_matrix()
    return M @ R_mocap_local @ M.T


def mocap_quat_from_R_arena_flu(R_arena_flu: np.ndarray,
                                arena_from_mocap_m: np.ndarray = DEFAULT_ARENA_FROM_MOCAP) -> np.ndarray:
    """NatNet scalar-last quaternion for an arena attitude (inverse of the above)."""
    M = np.asarray(arena_from_mocap_m)
    return Rotation.from_matrix(M.T @ np.asarray(R_arena_flu) @ M).as_quat()


# ---------------------------------------------------------------- quaternions


def quat_wxyz_from_matrix(R: np.ndarray) -> np.ndarray:
    """Scalar-first quaternion (MAVLink order) from a rotation matrix."""
    x, y, z, w = Rotation.from_matrix(np.asarray(R, dtype=float)).as_quat()
    return np.array([w, x, y, z])


def matrix_from_quat_wxyz(q_wxyz: np.ndarray) -> np.ndarray:
    """Rotation matrix from a scalar-first quaternion (MAVLink order)."""
    w, x, y, z = np.asarray(q_wxyz, dtype=float)
    return Rotation.from_quat([x, y, z, w]).as_matrix()


def euler_rpy_from_matrix(R: np.ndarray) -> tuple[float, float, float]:
    """Roll, pitch, yaw [rad] (intrinsic z-y-x, aerospace convention) of R_ned_frd."""
    yaw, pitch, roll = Rotation.from_matrix(np.asarray(R, dtype=float)).as_euler("ZYX")
    return float(roll), float(pitch), float(yaw)


def yaw_of_R_arena_flu(R_arena_flu: np.ndarray) -> float:
    """Heading [rad] of the body x axis in the arena x-y plane, from +x towards +y."""
    R = np.asarray(R_arena_flu)
    return float(np.arctan2(R[1, 0], R[0, 0]))
