"""Frame conversions: the place where sign errors hide."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gcs.io import frames


def test_rates_frd_flip_pitch_and_yaw():
    assert np.allclose(frames.frd_from_flu_rates([1.0, 2.0, 3.0]), [1.0, -2.0, -3.0])
    assert np.allclose(frames.flu_from_frd_rates(frames.frd_from_flu_rates([0.3, -0.2, 0.1])), [0.3, -0.2, 0.1])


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
