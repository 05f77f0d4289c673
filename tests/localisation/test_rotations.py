"""Rotation helpers: round trips and agreement between the quaternion and matrix forms."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.localisation.rotations import (
    attitude_from_gravity,
    euler_from_quat,
    quat_from_euler,
    quat_from_matrix,
    quat_from_rotvec,
    quat_integrate,
    quat_multiply,
    quat_rotate,
    quat_to_matrix,
    skew,
    so3_exp,
    so3_log,
)

finite = st.floats(-3.0, 3.0, allow_nan=False)
rotvec = st.tuples(finite, finite, finite).map(np.array)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(rotvec)
def test_so3_log_inverts_exp(phi):
    R = so3_exp(phi)
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.allclose(so3_exp(so3_log(R)), R, atol=1e-9)


def test_so3_log_near_pi_keeps_the_axis():
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    phi = axis * (math.pi - 1e-7)
    assert np.allclose(so3_log(so3_exp(phi)), phi, atol=1e-6)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(rotvec, rotvec)
def test_quaternion_and_matrix_forms_agree(a, b):
    qa, qb = quat_from_rotvec(a), quat_from_rotvec(b)
    assert np.allclose(quat_to_matrix(qa), so3_exp(a), atol=1e-12)
    assert np.allclose(quat_to_matrix(quat_multiply(qa, qb)), so3_exp(a) @ so3_exp(b), atol=1e-12)
    assert np.allclose(quat_to_matrix(quat_from_matrix(so3_exp(a))), so3_exp(a), atol=1e-9)
    q_new, R_new, R_step = quat_integrate(qa, b)
    assert np.allclose(R_new, so3_exp(a) @ so3_exp(b), atol=1e-12)
    assert np.allclose(R_step, so3_exp(b), atol=1e-12)
    assert np.allclose(quat_to_matrix(quat_rotate(qa, b)), R_new, atol=1e-12)
    assert q_new[0] >= 0.0 and math.isclose(float(q_new @ q_new), 1.0, rel_tol=1e-12)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-3.0, 3.0), st.floats(-1.5, 1.5), st.floats(-3.1, 3.1))
def test_euler_round_trip(roll, pitch, yaw):
    r, p, y = euler_from_quat(quat_from_euler(roll, pitch, yaw))
    R = quat_to_matrix(quat_from_euler(roll, pitch, yaw))
    assert np.allclose(quat_to_matrix(quat_from_euler(r, p, y)), R, atol=1e-9)
    assert math.isclose(R[2, 0], -math.sin(pitch), abs_tol=1e-12)


def test_skew_is_the_cross_product():
    a, b = np.array([1.0, -2.0, 0.5]), np.array([0.3, 0.7, -1.1])
    assert np.allclose(skew(a) @ b, np.cross(a, b))


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.floats(-0.6, 0.6), st.floats(-0.6, 0.6), st.floats(-3.1, 3.1))
def test_attitude_from_gravity_recovers_roll_and_pitch(roll, pitch, yaw):
    R = quat_to_matrix(quat_from_euler(roll, pitch, yaw))
    accel = R.T @ np.array([0.0, 0.0, 3.71])
    estimate = quat_to_matrix(attitude_from_gravity(accel, yaw))
    assert np.allclose(estimate, R, atol=1e-9)


def test_bad_inputs_raise():
    with pytest.raises(ValueError, match="accel_body"):
        attitude_from_gravity([0.0, 0.0])
    with pytest.raises(ValueError, match="zero"):
        attitude_from_gravity([0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="not a rotation"):
        quat_from_matrix(np.diag([1.0, 1.0, -1.0]))
    with pytest.raises(ValueError, match="unit norm"):
        euler_from_quat([2.0, 0.0, 0.0, 0.0])
