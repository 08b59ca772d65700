"""Frame conversions: the place where sign errors hide."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gcs.io import frames


def test_rates_frd_flip_pitch_and_yaw():
    assert np.allclose(frames.frd_from_flu_rates([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    assert np.allclose(frames.flu_from_frd_rates(frames.frd_from_flu_rates([0.3, -0.2, 0.1])), [0.3, -0.2, 0.1])


def test_rate_floats_match_the_array_form():
    rng = np.random.default_rng(3)
    for w in rng.normal(0.0, 3.0, (200, 3)).tolist() + [[0.0, 0.0, 0.0]]:
        ours = frames.frd_from_flu_rate_floats(*w)
        assert np.array_equal(np.array(ours), frames.frd_from_flu_rates(w))
        assert all(type(x) is float for x in ours)


def test_default_arena_to_ned():
    # arena x north, y west, z up
    assert np.allclose(frames.ned_from_arena([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    assert np.allclose(frames.arena_from_ned(frames.ned_from_arena([0.4, -1.0, 2.5])), [0.4, -1.0, 2.5])


def test_default_mocap_is_y_up():
    # Motive Y-up: mocap y is arena z (up); arena y = -mocap z
    assert np.allclose(frames.arena_from_mocap([0.0, 1.0, 0.0]), [0.0, 0.0, 1.0])
    assert np.allclose(frames.arena_from_mocap([0.0, 0.0, 1.0]), [0.0, -1.0, 0.0])
    assert np.allclose(frames.arena_from_mocap([1.0, 0.0, 0.0]), [1.0, 0.0, 0.0])
    p = np.array([0.3, -0.7, 1.9])
    assert np.allclose(frames.arena_from_mocap(frames.mocap_from_arena(p)), p)


@pytest.mark.parametrize("seed", range(20))
def test_attitude_round_trips(seed):
    R = Rotation.random(random_state=seed).as_matrix()
    q = frames.mocap_quat_from_R_arena_flu(R)
    assert np.allclose(frames.R_arena_flu_from_mocap_quat(q), R, atol=1e-12)
    Rn = frames.R_ned_frd_from_arena_flu(R)
    assert np.allclose(frames.R_arena_flu_from_ned_frd(Rn), R, atol=1e-12)
    assert np.allclose(frames.matrix_from_quat_wxyz(frames.quat_wxyz_from_matrix(R)), R, atol=1e-12)


def test_level_vehicle_is_identity_everywhere():
    I = np.eye(3)
    assert np.allclose(frames.R_ned_frd_from_arena_flu(I), I)
    assert np.allclose(frames.R_arena_flu_from_mocap_quat([0, 0, 0, 1]), I)


def test_roll_right_in_flu_is_positive_roll_in_frd():
    # A rotation about body x by +phi in FLU (left side up) ...
    phi = 0.2
    R_flu = Rotation.from_euler("x", phi).as_matrix()
    roll, pitch, yaw = frames.euler_rpy_from_matrix(frames.R_ned_frd_from_arena_flu(R_flu))
    # ... is the same physical rotation about the forward axis: in FRD it is +phi too.
    assert roll == pytest.approx(phi) and abs(pitch) < 1e-12 and abs(yaw) < 1e-12
    # nose up in FLU is a negative rotation about y_left; in FRD (y right) positive pitch
    R_flu = Rotation.from_euler("y", -0.3).as_matrix()
    roll, pitch, yaw = frames.euler_rpy_from_matrix(frames.R_ned_frd_from_arena_flu(R_flu))
    assert pitch == pytest.approx(0.3)
    # turning left (towards arena +y = west) is negative yaw in NED
    R_flu = Rotation.from_euler("z", 0.5).as_matrix()
    assert frames.yaw_of_R_arena_flu(R_flu) == pytest.approx(0.5)
    roll, pitch, yaw = frames.euler_rpy_from_matrix(frames.R_ned_frd_from_arena_flu(R_flu))
    assert yaw == pytest.approx(-0.5)


def test_rejects_bad_matrix():
    with pytest.raises(ValueError):
        frames.as_matrix3(np.diag([1.0, 1.0, -1.0]), "m")
    with pytest.raises(ValueError):
        frames.as_matrix3([[1, 0], [0, 1]], "m")


# ---------------------------------------------------------------- the float forms against scipy


def _quats(seed, n):
    """Unit quaternions (scipy's random rotations), rescaled (not unit: both normalise) and with either sign."""
    rng = np.random.default_rng(seed)
    q = Rotation.random(n, random_state=seed).as_quat()
    q *= rng.uniform(0.5, 2.0, (n, 1)) * rng.choice([-1.0, 1.0], (n, 1))
    # near the formula switches of from_matrix: rotations by ~pi about each axis, and the identity
    special = [[1, 0, 0, 1e-9], [0, 1, 0, 1e-9], [0, 0, 1, 1e-9], [0, 0, 0, 1], [1, 1, 0, 0], [0.5, 0.5, 0.5, 0.5]]
    return np.vstack([q, special])


@pytest.mark.parametrize("seed", range(5))
def test_quaternion_to_matrix_matches_scipy(seed):
    for q in _quats(seed, 400):
        assert np.allclose(np.array(frames.matrix_rows_from_quat_xyzw(q)), Rotation.from_quat(q).as_matrix(),
                           rtol=0, atol=2e-15)


@pytest.mark.parametrize("seed", range(5))
def test_matrix_to_quaternion_matches_scipy_sign_included(seed):
    for q in _quats(seed, 400):
        R = Rotation.from_quat(q).as_matrix()
        ours = np.array(frames.quat_xyzw_from_matrix_rows(R))
        assert np.allclose(ours, Rotation.from_matrix(R).as_quat(), rtol=0, atol=2e-15), q


@pytest.mark.parametrize("seed", range(3))
def test_mocap_conversions_match_scipy_for_any_proper_frame_matrix(seed):
    M = Rotation.random(random_state=100 + seed).as_matrix()
    Mr = frames.rotation_rows(M)
    rng = np.random.default_rng(seed)
    for q in _quats(seed, 200):
        expected = M @ Rotation.from_quat(q).as_matrix() @ M.T
        assert np.allclose(np.array(frames.R_arena_flu_rows_from_mocap_quat(q, Mr)), expected, rtol=0, atol=1e-14)
        assert np.allclose(frames.R_arena_flu_from_mocap_quat(q, M), expected, rtol=0, atol=1e-14)
        p = rng.normal(0.0, 3.0, 3)
        assert np.allclose(frames.arena_point_from_mocap_rows(p, Mr), frames.arena_from_mocap(p, M), rtol=0, atol=1e-14)
        R = Rotation.from_quat(q).as_matrix()
        assert np.allclose(frames.mocap_quat_from_R_arena_flu(R, M), Rotation.from_matrix(M.T @ R @ M).as_quat(),
                           rtol=0, atol=1e-14)
        assert np.allclose(frames.quat_wxyz_from_matrix(R), np.roll(Rotation.from_matrix(R).as_quat(), 1),
                           rtol=0, atol=2e-15)
        assert np.allclose(frames.matrix_from_quat_wxyz(np.roll(q, 1)), Rotation.from_quat(q).as_matrix(),
                           rtol=0, atol=2e-15)


@pytest.mark.parametrize("q", [[0, 0, 0, 0], [np.nan, 0, 0, 1], [np.inf, 0, 0, 1]])
def test_a_quaternion_without_direction_is_refused(q):
    with pytest.raises(ValueError, match="no direction"):
        frames.matrix_rows_from_quat_xyzw(q)
    with pytest.raises(ValueError):
        frames.R_arena_flu_from_mocap_quat(q)


def test_matrix_to_quaternion_refuses_reflections_like_scipy():
    with pytest.raises(ValueError):
        Rotation.from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="determinant"):
        frames.quat_xyzw_from_matrix_rows(np.diag([1.0, 1.0, -1.0]))


def test_rotation_rows_validates():
    assert frames.rotation_rows(frames.DEFAULT_ARENA_FROM_MOCAP) == ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
    with pytest.raises(ValueError):
        frames.rotation_rows(np.diag([1.0, 1.0, -1.0]))
