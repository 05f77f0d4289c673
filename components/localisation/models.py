"""Error-state layout, transition matrix and measurement models of the rover ESKF, as pure functions.

Error state (22): ``δp(0:3) δθ(3:6) δv(6:9) δbg(9:12) δba(12:15) δc(15)`` for the current state, then
``δp(16:19) δθ(19:22)`` for the pose cloned at the last camera frame, and (in the flight filter,
``N_FILTER`` = 23 states) ``δs(22)``, the visual-odometry translation scale error, a consider parameter.
Position, velocity and biases are additive; attitude is local, ``R_true = R exp([δθ]×)``; ``c`` is the
wheel-odometry scale (wheel speed = ``c`` × true speed). Each model returns the predicted measurement and
its Jacobian ``H`` with respect to this error state, so the filter and the finite-difference tests use the
very same code.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from .rotations import skew

FloatArray = NDArray[np.float64]

N_STATE = 16
N_AUGMENTED = 22
VO_SCALE = 22
"""VO translation scale error ``s``: VO measures ``(1 + s)`` times the true translation."""
N_FILTER = 23
"""The flight filter's state: the augmented 22 plus the VO scale (the models' ``dim`` argument)."""
POSITION, ATTITUDE, VELOCITY = slice(0, 3), slice(3, 6), slice(6, 9)
GYRO_BIAS, ACCEL_BIAS, SCALE = slice(9, 12), slice(12, 15), 15
CLONE_POSITION, CLONE_ATTITUDE = slice(16, 19), slice(19, 22)
STATE_LABELS = (
    "px", "py", "pz", "roll_err", "pitch_err", "yaw_err", "vx", "vy", "vz",
    "bgx", "bgy", "bgz", "bax", "bay", "baz", "odometry_scale",
)  # fmt: skip
"""Names of the 16 error states, in covariance order (attitude errors are body-frame small angles)."""


def fill_transition(F: FloatArray, R: FloatArray, R_step: FloatArray, specific_force: FloatArray,
                    dt: float, scale_decay: float) -> None:  # fmt: skip
    """Write the first-order error-state transition over ``dt`` into ``F`` (22×22, identity elsewhere).

    ``R`` is the attitude at the start of the step, ``R_step = exp([ω dt]×)`` the body rotation over the
    step, ``specific_force`` the bias-corrected accelerometer reading and ``scale_decay = exp(-dt/τ)``.
    Continuous model: ``δṗ = δv``, ``δθ̇ = -[ω]× δθ - δbg``, ``δv̇ = -R [f]× δθ - R δba``,
    ``δċ = -δc / τ``; the clone rows stay identity.
    """
    F[0, 6] = F[1, 7] = F[2, 8] = dt
    F[ATTITUDE, ATTITUDE] = R_step.T
    F[3, 9] = F[4, 10] = F[5, 11] = -dt
    F[VELOCITY, ATTITUDE] = (R @ skew(specific_force)) * -dt
    F[VELOCITY, ACCEL_BIAS] = R * -dt
    F[SCALE, SCALE] = scale_decay


def wheel_model(
    R: FloatArray, v: FloatArray, c: float, gyro_bias_z: float, gyro_mean_z: float, dim: int = N_AUGMENTED
) -> tuple[FloatArray, FloatArray]:
    """Wheel odometry ``[v_forward, 0, 0, yaw_rate]`` predicted as ``[c v_bx, v_by, v_bz, c (ω̄_z - bg_z)]``.

    ``v_b = Rᵀ v`` is the body velocity; ``ω̄_z`` the mean gyro z rate over the odometry interval. The
    middle two rows are the non-holonomic constraints (no sideways or vertical body velocity).
    """
    Rt = R.T
    v_body = Rt @ v
    yaw_rate = gyro_mean_z - gyro_bias_z
    H = np.zeros((4, dim))
    H[0:3, ATTITUDE] = skew(v_body)
    H[0:3, VELOCITY] = Rt
    H[0] *= c
    H[0, SCALE] = v_body[0]
    H[3, 11] = -c
    H[3, SCALE] = yaw_rate
    h = np.array([c * v_body[0], v_body[1], v_body[2], c * yaw_rate])
    return h, H


def gravity_model(
    R: FloatArray, accel_bias: FloatArray, gravity: float, dim: int = N_AUGMENTED
) -> tuple[FloatArray, FloatArray]:
    """Accelerometer at rest predicted as ``Rᵀ [0, 0, g] + ba`` (observes roll, pitch and the bias)."""
    gravity_body = R[2] * gravity
    H = np.zeros((3, dim))
    H[:, ATTITUDE] = skew(gravity_body)
    H[:, ACCEL_BIAS] = np.eye(3)
    return gravity_body + accel_bias, H


def visual_odometry_model(
    R_prev: FloatArray,
    p_prev: FloatArray,
    R_curr: FloatArray,
    p_curr: FloatArray,
    R_bc: FloatArray,
    p_bc: FloatArray,
    dim: int = N_AUGMENTED,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Camera motion ``X_prev = R @ X_curr + t`` predicted from two body poses (clone, current).

    ``R_bc`` maps camera to body vectors, ``p_bc`` is the camera origin in the body frame. Returns
    ``(R_pred, t_pred, H)`` with ``H`` rows ordered ``(t, δr)`` and ``δr`` a right perturbation of
    ``R_pred`` (the convention of the VO covariance). With ``dim`` > ``VO_SCALE`` the translation rows also
    hold the VO scale column ``∂(1 + s) t / ∂s = t_pred`` (the scale's nominal value is 0).
    """
    R_cb = R_bc.T
    M = R_prev.T @ R_curr
    R_pred = R_cb @ M @ R_bc
    u = R_prev.T @ (p_curr - p_prev + R_curr @ p_bc)
    t_pred = R_cb @ (u - p_bc)
    A = R_cb @ R_prev.T
    H = np.zeros((6, dim))
    H[0:3, POSITION] = A
    H[0:3, ATTITUDE] = -(R_cb @ M @ skew(p_bc))
    H[0:3, CLONE_POSITION] = -A
    H[0:3, CLONE_ATTITUDE] = R_cb @ skew(u)
    H[3:6, ATTITUDE] = R_cb
    H[3:6, CLONE_ATTITUDE] = -(R_cb @ M.T)
    if dim > VO_SCALE:
        H[0:3, VO_SCALE] = t_pred
    return R_pred, t_pred, H


def body_motion_from_camera(R_cam: FloatArray, t_cam: FloatArray, R_bc: FloatArray, p_bc: FloatArray) -> FloatArray:
    """Body displacement between two frames, in the earlier body frame, from the camera motion."""
    M = R_bc @ R_cam @ R_bc.T
    return R_bc @ t_cam - (M - np.eye(3)) @ p_bc
