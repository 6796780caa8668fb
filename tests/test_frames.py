import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from aamr_pipeline.frames import (
    ENU_FROM_NED,
    FLU_FROM_FRD,
    enu_flu_to_ned_frd,
    euler_to_matrix,
    interpolate_poses,
    matrix_to_euler,
    ned_frd_to_enu_flu,
    plane_angles,
    rot_x,
    rot_y,
    wrap_angle,
)

angle = st.floats(-np.pi, np.pi, allow_nan=False)
half = st.floats(-1.55, 1.55, allow_nan=False)


@given(angle, half, angle)
@settings(max_examples=200, deadline=None)
def test_euler_round_trip_and_orthonormal(roll, pitch, yaw):
    R = euler_to_matrix(roll, pitch, yaw)
    assert np.allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    r, p, y = matrix_to_euler(R)
    assert np.allclose(euler_to_matrix(r, p, y), R, atol=1e-9)


def test_sign_conventions():
    # Roll > 0 lifts the left side: body y axis points up-ish.
    assert rot_x(0.1)[2, 1] > 0
    # Pitch > 0 lowers the nose: body x axis points down.
    assert euler_to_matrix(0, 0.1, 0)[2, 0] < 0
    # Yaw counter-clockwise from east: yaw 90 deg points north.
    assert np.allclose(euler_to_matrix(0, 0, np.pi / 2)[:, 0], [0, 1, 0], atol=1e-12)


@given(angle, half, st.floats(0, 2 * np.pi, allow_nan=False, exclude_max=True))
@settings(max_examples=200, deadline=None)
def test_ned_to_enu_matches_frame_algebra(roll, pitch, heading):
    """roll stays, pitch flips, yaw = pi/2 - heading equals T_enu_ned R_ned_frd T_frd_flu."""
    R_ned = euler_to_matrix(roll, pitch, heading)
    expected = ENU_FROM_NED @ R_ned @ FLU_FROM_FRD
    assert np.allclose(
        euler_to_matrix(*ned_frd_to_enu_flu(roll, pitch, heading)), expected, atol=1e-12
    )
    back = enu_flu_to_ned_frd(*ned_frd_to_enu_flu(roll, pitch, heading))
    assert np.allclose(back[:2], (roll, pitch))
    assert np.isclose(wrap_angle(back[2] - heading), 0.0, atol=1e-12)


def test_plane_angles_give_the_normal_as_body_z():
    rng = np.random.default_rng(1)
    n = rng.normal(size=(100, 3))
    n[:, 2] = np.abs(n[:, 2]) + 0.5
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    roll, pitch = plane_angles(n)
    z_axis = (rot_y(pitch) @ rot_x(roll))[:, :, 2]
    assert np.allclose(z_axis, n, atol=1e-12)


def test_interpolate_poses_midpoint_and_span():
    t = np.array([0.0, 1.0])
    p = np.array([[0.0, 0, 0], [2.0, 4, 6]])
    R = euler_to_matrix(np.array([0.0, 0.0]), np.array([0.0, 0.0]), np.array([0.0, 0.8]))
    pos, rot = interpolate_poses(t, p, R, np.array([0.25]))
    assert np.allclose(pos, [[0.5, 1.0, 1.5]])
    assert np.isclose(matrix_to_euler(rot)[2][0], 0.2)
    with pytest.raises(ValueError):
        interpolate_poses(t, p, R, np.array([1.5]))


def test_quaternions_and_matrices_are_scipys():
    """quat_from_matrix and matrix_from_quat (numpy) give scipy's Rotation results on
    random rotations and on the half turns where the trace is smallest; unnormalised
    quaternions are normalised first; any leading shape."""
    from scipy.spatial.transform import Rotation

    from aamr_pipeline.frames import matrix_from_quat, quat_from_matrix

    r = Rotation.random(5000, random_state=3)
    axes = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1], [0.6, 0.8, 0]])
    half_turns = Rotation.from_rotvec(np.pi * axes)
    R = np.concatenate([r.as_matrix(), half_turns.as_matrix(), np.eye(3)[None]])
    np.testing.assert_allclose(quat_from_matrix(R), Rotation.from_matrix(R).as_quat(), atol=1e-15)
    q = r.as_quat() * np.linspace(0.5, 3.0, 5000)[:, None]
    np.testing.assert_allclose(matrix_from_quat(q), Rotation.from_quat(q).as_matrix(), atol=1e-15)
    assert quat_from_matrix(R[:6].reshape(2, 3, 3, 3)).shape == (2, 3, 4)
    assert matrix_from_quat(q[:6].reshape(3, 2, 4)).shape == (3, 2, 3, 3)
