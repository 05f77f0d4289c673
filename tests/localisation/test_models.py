"""Measurement Jacobians and the error-state transition against finite differences."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.localisation import InitialState, RoverEKF, RoverEKFParams
from components.localisation.models import (
    N_AUGMENTED,
    N_STATE,
    body_motion_from_camera,
    fill_transition,
    gravity_model,
    visual_odometry_model,
    wheel_model,
)
from components.localisation.rotations import quat_from_matrix, quat_from_rotvec, quat_to_matrix, so3_exp, so3_log

EPS = 1e-6
seeds = st.integers(0, 100_000)


def _random_rotation(rng):
    return so3_exp(rng.normal(size=3))


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seeds)
def test_wheel_jacobian(seed):
    rng = np.random.default_rng(seed)
    R, v, c, bg_z, gyro_z = _random_rotation(rng), rng.normal(size=3), rng.uniform(0.5, 2.0), 0.01, 0.2
    h0, H = wheel_model(R, v, c, bg_z, gyro_z)
    numeric = np.zeros_like(H)
    for i in range(N_AUGMENTED):
        dx = np.zeros(N_AUGMENTED)
        dx[i] = EPS
        h, _ = wheel_model(R @ so3_exp(dx[3:6]), v + dx[6:9], c + dx[15], bg_z + dx[11], gyro_z)
        numeric[:, i] = (h - h0) / EPS
    assert np.allclose(numeric, H, atol=1e-5)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seeds)
def test_gravity_jacobian(seed):
    rng = np.random.default_rng(seed)
    R, ba = _random_rotation(rng), rng.normal(0.0, 0.05, 3)
    h0, H = gravity_model(R, ba, 3.72)
    numeric = np.zeros_like(H)
    for i in range(N_AUGMENTED):
        dx = np.zeros(N_AUGMENTED)
        dx[i] = EPS
        h, _ = gravity_model(R @ so3_exp(dx[3:6]), ba + dx[12:15], 3.72)
        numeric[:, i] = (h - h0) / EPS
    assert np.allclose(numeric, H, atol=1e-5)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(seeds)
def test_visual_odometry_jacobian(seed):
    rng = np.random.default_rng(seed)
    R1, R2, R_bc = _random_rotation(rng), _random_rotation(rng), _random_rotation(rng)
    p1, p2, p_bc = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    R_pred, t_pred, H = visual_odometry_model(R1, p1, R2, p2, R_bc, p_bc)
    numeric = np.zeros_like(H)
    for i in range(N_AUGMENTED):
        dx = np.zeros(N_AUGMENTED)
        dx[i] = EPS
        R_i, t_i, _ = visual_odometry_model(
            R1 @ so3_exp(dx[19:22]), p1 + dx[16:19], R2 @ so3_exp(dx[3:6]), p2 + dx[0:3], R_bc, p_bc
        )
        numeric[:3, i] = (t_i - t_pred) / EPS
        numeric[3:, i] = so3_log(R_pred.T @ R_i) / EPS
    assert np.allclose(numeric, H, atol=1e-5)


def test_visual_odometry_model_reproduces_the_camera_motion_convention():
    rng = np.random.default_rng(1)
    R1, R2, R_bc = _random_rotation(rng), _random_rotation(rng), _random_rotation(rng)
    p1, p2, p_bc = rng.normal(size=3), rng.normal(size=3), rng.normal(size=3)
    R_pred, t_pred, _ = visual_odometry_model(R1, p1, R2, p2, R_bc, p_bc)
    point_world = rng.normal(size=3)
    # Camera-frame coordinates of the same world point at both frames.
    x_prev = (R1 @ R_bc).T @ (point_world - (p1 + R1 @ p_bc))
    x_curr = (R2 @ R_bc).T @ (point_world - (p2 + R2 @ p_bc))
    assert np.allclose(R_pred @ x_curr + t_pred, x_prev)
    assert np.allclose(body_motion_from_camera(R_pred, t_pred, R_bc, p_bc), R1.T @ (p2 - p1))


def _error_between(a, b):
    """Error state taking filter state ``a`` to ``b`` (16 entries)."""
    dx = np.zeros(N_STATE)
    dx[0:3] = b.position - a.position
    dx[3:6] = so3_log(quat_to_matrix(a.quaternion).T @ quat_to_matrix(b.quaternion))
    dx[6:9] = b.velocity - a.velocity
    dx[9:12] = b.gyro_bias - a.gyro_bias
    dx[12:15] = b.accel_bias - a.accel_bias
    dx[15] = b.odometry_scale - a.odometry_scale
    return dx


def _perturbed(initial, dx):
    q = quat_to_matrix(np.array(initial.quaternion)) @ so3_exp(dx[3:6])
    return InitialState(
        t=initial.t,
        position=tuple(np.array(initial.position) + dx[0:3]),
        quaternion=tuple(quat_from_matrix(q)),
        velocity=tuple(np.array(initial.velocity) + dx[6:9]),
        gyro_bias=tuple(np.array(initial.gyro_bias) + dx[9:12]),
        accel_bias=tuple(np.array(initial.accel_bias) + dx[12:15]),
        odometry_scale=initial.odometry_scale + dx[15],
    )


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_transition_matrix_matches_propagated_perturbations(seed):
    rng = np.random.default_rng(seed)
    dt = 1e-3
    initial = InitialState(
        t=0.0,
        position=tuple(rng.normal(size=3)),
        quaternion=tuple(quat_from_rotvec(rng.normal(size=3))),
        velocity=tuple(rng.normal(0.0, 0.3, 3)),
        gyro_bias=tuple(rng.normal(0.0, 0.01, 3)),
        accel_bias=tuple(rng.normal(0.0, 0.05, 3)),
        odometry_scale=1.2,
    )
    gyro, accel = rng.normal(0.0, 0.3, 3), rng.normal(0.0, 2.0, 3)
    params = RoverEKFParams()
    nominal = RoverEKF(params, initial)
    nominal.predict_imu(dt, gyro, accel)
    after = nominal.state()

    R0 = quat_to_matrix(np.array(initial.quaternion))
    F = np.eye(N_AUGMENTED)
    omega = gyro - np.array(initial.gyro_bias)
    fill_transition(F, R0, so3_exp(omega * dt), accel - np.array(initial.accel_bias), dt, 1.0)
    numeric = np.zeros((N_STATE, N_STATE))
    for i in range(N_STATE):
        dx = np.zeros(N_STATE)
        dx[i] = EPS
        perturbed = RoverEKF(params, _perturbed(initial, dx))
        perturbed.predict_imu(dt, gyro, accel)
        numeric[:, i] = _error_between(after, perturbed.state()) / EPS
    assert np.allclose(numeric, F[:N_STATE, :N_STATE], atol=1e-4)
