import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from cfkit.geometry.transforms import (
    Transform,
    matrix_to_quat,
    quat_from_euler,
    quat_multiply,
    quat_to_euler,
    quat_to_matrix,
    rotation_angle,
    slerp,
)

angles = st.floats(-3.1, 3.1, allow_nan=False)
small = st.floats(-1.5, 1.5, allow_nan=False)


@given(angles, small, angles)
def test_euler_round_trip(roll, pitch, yaw):
    q = quat_from_euler(roll, pitch, yaw)
    np.testing.assert_allclose(quat_to_euler(q), [roll, pitch, yaw], atol=1e-9)


@given(angles, small, angles)
def test_matrix_round_trip_and_orthonormal(roll, pitch, yaw):
    q = quat_from_euler(roll, pitch, yaw)
    R = quat_to_matrix(q)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.isclose(np.linalg.det(R), 1.0)
    q2 = matrix_to_quat(R)
    # q and -q are the same rotation
    assert min(np.abs(q - q2).max(), np.abs(q + q2).max()) < 1e-9


def test_euler_convention_is_z_then_y_then_x():
    # Yaw 90 deg maps body x onto world y; pitch 90 deg maps body x onto world -z (nose down).
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(0, 0, np.pi / 2)) @ [1, 0, 0], [0, 1, 0], atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(quat_from_euler(0, np.pi / 2, 0)) @ [1, 0, 0], [0, 0, -1], atol=1e-12)


def test_quat_multiply_composes_like_matrices():
    rng = np.random.default_rng(0)
    a, b = quat_from_euler(*rng.uniform(-1, 1, 3)), quat_from_euler(*rng.uniform(-1, 1, 3))
    np.testing.assert_allclose(quat_to_matrix(quat_multiply(a, b)), quat_to_matrix(a) @ quat_to_matrix(b), atol=1e-12)


def test_slerp_endpoints_midpoint_and_short_arc():
    a = quat_from_euler(0, 0, 0.0)
    b = quat_from_euler(0, 0, 1.0)
    np.testing.assert_allclose(slerp(a, b, 0.0), a, atol=1e-12)
    np.testing.assert_allclose(slerp(a, b, 1.0), b, atol=1e-12)
    np.testing.assert_allclose(quat_to_euler(slerp(a, b, 0.25))[2], 0.25, atol=1e-9)
    # -b is the same rotation: slerp must take the short way, not swing through 2pi - 1 rad.
    np.testing.assert_allclose(quat_to_euler(slerp(a, -b, 0.5))[2], 0.5, atol=1e-9)
    assert rotation_angle(slerp(a, a, 0.3)) < 1e-9


def test_slerp_is_vectorised():
    a = quat_from_euler(np.zeros(5), np.zeros(5), np.zeros(5))
    b = quat_from_euler(np.zeros(5), np.zeros(5), np.linspace(0, 1, 5))
    out = slerp(a, b, np.full(5, 0.5))
    np.testing.assert_allclose(quat_to_euler(out)[:, 2], np.linspace(0, 1, 5) / 2, atol=1e-9)


def test_transform_compose_inverse_apply():
    rng = np.random.default_rng(1)
    T_a_b = Transform(quat_to_matrix(quat_from_euler(*rng.uniform(-1, 1, 3))), rng.normal(size=3))
    T_b_c = Transform(quat_to_matrix(quat_from_euler(*rng.uniform(-1, 1, 3))), rng.normal(size=3))
    p_c = rng.normal(size=(4, 3))
    np.testing.assert_allclose((T_a_b @ T_b_c).apply(p_c), T_a_b.apply(T_b_c.apply(p_c)), atol=1e-12)
    np.testing.assert_allclose(T_a_b.inverse().apply(T_a_b.apply(p_c)), p_c, atol=1e-12)
    np.testing.assert_allclose((T_a_b @ T_a_b.inverse()).as_matrix(), np.eye(4), atol=1e-12)
    back = Transform.from_pose(T_a_b.translation, T_a_b.quaternion)
    np.testing.assert_allclose(back.as_matrix(), T_a_b.as_matrix(), atol=1e-12)
