"""Rotation helpers for the localisation filter.

Conventions (used everywhere in this package):

* Quaternions are Hamilton, scalar first ``[w, x, y, z]``, unit norm.
* A rover attitude quaternion ``q`` maps body vectors to world vectors: ``v_world = R(q) @ v_body``
  (world ENU: x east, y north, z up; body: x forward, y left, z up).
* Attitude errors are *local* (body-frame) small rotations: ``R_true = R_nominal @ exp([dθ]×)``.
* Euler angles are intrinsic Z-Y-X (yaw, then pitch, then roll); ``R = Rz(yaw) @ Ry(pitch) @ Rx(roll)``.

The hot-path functions take plain floats or short arrays and skip validation; the public helpers that
users call with their own data validate and raise ``ValueError``.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

_SMALL_ANGLE = 1e-8


def skew(v: FloatArray) -> FloatArray:
    """Cross-product matrix ``[v]×`` so that ``skew(a) @ b == cross(a, b)``."""
    x, y, z = float(v[0]), float(v[1]), float(v[2])
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(phi: FloatArray) -> FloatArray:
    """Rotation matrix of the rotation vector ``phi`` (Rodrigues' formula)."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    angle_sq = x * x + y * y + z * z
    if angle_sq < _SMALL_ANGLE**2:
        a, b = 1.0, 0.5
    else:
        angle = math.sqrt(angle_sq)
        a = math.sin(angle) / angle
        b = (1.0 - math.cos(angle)) / angle_sq
    return np.array(
        [
            [1.0 - b * (y * y + z * z), -a * z + b * x * y, a * y + b * x * z],
            [a * z + b * x * y, 1.0 - b * (x * x + z * z), -a * x + b * y * z],
            [-a * y + b * x * z, a * x + b * y * z, 1.0 - b * (x * x + y * y)],
        ]
    )


def so3_log(R: FloatArray) -> FloatArray:
    """Rotation vector of the rotation matrix ``R`` (inverse of :func:`so3_exp`), robust near π."""
    cos_angle = max(-1.0, min(1.0, 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)))
    vee = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    angle = math.acos(cos_angle)
    if angle < 1e-6:
        return 0.5 * vee
    if math.pi - angle > 1e-4:
        return vee * (angle / (2.0 * math.sin(angle)))
    # Near π the antisymmetric part vanishes: read the axis from the symmetric part.
    symmetric = 0.5 * (R + R.T) - cos_angle * np.eye(3)
    column = int(np.argmax(np.diag(symmetric)))
    axis = symmetric[:, column] / float(np.linalg.norm(symmetric[:, column]))
    if float(axis @ vee) < 0.0:
        axis = -axis
    return axis * angle


def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``, as for rotation matrices)."""
    aw, ax, ay, az = float(a[0]), float(a[1]), float(a[2]), float(a[3])
    bw, bx, by, bz = float(b[0]), float(b[1]), float(b[2]), float(b[3])
    return np.array(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ]
    )


def quat_from_rotvec(phi: FloatArray) -> FloatArray:
    """Unit quaternion of the rotation vector ``phi``."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < _SMALL_ANGLE:
        return np.array([1.0, 0.5 * x, 0.5 * y, 0.5 * z])
    s = math.sin(0.5 * angle) / angle
    return np.array([math.cos(0.5 * angle), s * x, s * y, s * z])


def quat_integrate(q: FloatArray, phi: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Rotate attitude ``q`` by the body-frame rotation vector ``phi``: ``q ⊗ exp(phi)``.

    Returns the normalised new quaternion, its rotation matrix and ``exp(phi)`` as a matrix, in one
    pass over plain floats (this is the filter's per-IMU-sample hot path).
    """
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < _SMALL_ANGLE:
        dw, s = 1.0, 0.5
    else:
        dw, s = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle
    dx, dy, dz = s * x, s * y, s * z
    aw, ax, ay, az = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    w = aw * dw - ax * dx - ay * dy - az * dz
    qx = aw * dx + ax * dw + ay * dz - az * dy
    qy = aw * dy - ax * dz + ay * dw + az * dx
    qz = aw * dz + ax * dy - ay * dx + az * dw
    norm = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    if w < 0.0:
        norm = -norm
    w, qx, qy, qz = w / norm, qx / norm, qy / norm, qz / norm
    q_new = np.array([w, qx, qy, qz])
    return q_new, _matrix_from_floats(w, qx, qy, qz), _matrix_from_floats(dw, dx, dy, dz)


def quat_rotate(q: FloatArray, phi: FloatArray) -> FloatArray:
    """``q ⊗ exp(phi)``, normalised: apply a body-frame rotation vector to an attitude."""
    x, y, z = float(phi[0]), float(phi[1]), float(phi[2])
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < _SMALL_ANGLE:
        dw, s = 1.0, 0.5
    else:
        dw, s = math.cos(0.5 * angle), math.sin(0.5 * angle) / angle
    dx, dy, dz = s * x, s * y, s * z
    aw, ax, ay, az = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    w = aw * dw - ax * dx - ay * dy - az * dz
    qx = aw * dx + ax * dw + ay * dz - az * dy
    qy = aw * dy - ax * dz + ay * dw + az * dx
    qz = aw * dz + ax * dy - ay * dx + az * dw
    norm = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    if w < 0.0:
        norm = -norm
    return np.array([w / norm, qx / norm, qy / norm, qz / norm])


def _matrix_from_floats(w: float, x: float, y: float, z: float) -> FloatArray:
    xx, yy, zz, xy, xz, yz, wx, wy, wz = x * x, y * y, z * z, x * y, x * z, y * z, w * x, w * y, w * z
    return np.array(
        [
            [1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)],
            [2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)],
            [2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)],
        ]
    )


def quat_normalize(q: FloatArray) -> FloatArray:
    """``q`` scaled to unit norm with a non-negative scalar part (one sign per rotation)."""
    norm = math.sqrt(float(q @ q))
    return q / norm if q[0] >= 0.0 else -q / norm


def quat_to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrix of the unit quaternion ``q`` (body to world for an attitude)."""
    return _matrix_from_floats(float(q[0]), float(q[1]), float(q[2]), float(q[3]))


def quat_from_matrix(R: ArrayLike) -> FloatArray:
    """Unit quaternion (scalar part >= 0) of a rotation matrix; raises ``ValueError`` if not a rotation."""
    R = as_rotation_matrix(R, "R")
    trace = float(R[0, 0] + R[1, 1] + R[2, 2])
    if trace > 0.0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = np.array([0.25 * s, (R[2, 1] - R[1, 2]) / s, (R[0, 2] - R[2, 0]) / s, (R[1, 0] - R[0, 1]) / s])
    else:
        i = int(np.argmax(np.diag(R)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = 2.0 * math.sqrt(max(1.0 + R[i, i] - R[j, j] - R[k, k], 1e-300))
        q = np.empty(4)
        q[0] = (R[k, j] - R[j, k]) / s
        q[1 + i] = 0.25 * s
        q[1 + j] = (R[j, i] + R[i, j]) / s
        q[1 + k] = (R[k, i] + R[i, k]) / s
    return quat_normalize(q)


def quat_from_euler(roll: float, pitch: float, yaw: float) -> FloatArray:
    """Attitude quaternion from Z-Y-X Euler angles in radians."""
    cr, sr = math.cos(0.5 * roll), math.sin(0.5 * roll)
    cp, sp = math.cos(0.5 * pitch), math.sin(0.5 * pitch)
    cy, sy = math.cos(0.5 * yaw), math.sin(0.5 * yaw)
    q = np.array(
        [
            cr * cp * cy + sr * sp * sy,
            sr * cp * cy - cr * sp * sy,
            cr * sp * cy + sr * cp * sy,
            cr * cp * sy - sr * sp * cy,
        ]
    )
    return quat_normalize(q)


def euler_from_quat(q: ArrayLike) -> tuple[float, float, float]:
    """Z-Y-X Euler angles ``(roll, pitch, yaw)`` in radians of an attitude quaternion."""
    q = as_unit_quaternion(q, "q")
    w, x, y, z = (float(c) for c in q)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def attitude_from_gravity(accel_body: ArrayLike, yaw: float = 0.0) -> FloatArray:
    """Attitude quaternion of a rover at rest from its accelerometer reading and a known yaw.

    At rest the accelerometer measures the reaction to gravity, ``R^T @ [0, 0, g]``, which fixes roll and
    pitch; yaw is not observable from gravity and must come from elsewhere (sun sensor, map, zero).
    """
    a = np.asarray(accel_body, dtype=float)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"attitude_from_gravity: accel_body must be 3 finite values, got {a!r}")
    if float(a @ a) < 1e-12:
        raise ValueError("attitude_from_gravity: accel_body is zero, so gravity direction is unknown")
    roll = math.atan2(a[1], a[2])
    pitch = math.atan2(-a[0], math.hypot(a[1], a[2]))
    return quat_from_euler(roll, pitch, yaw)


def as_rotation_matrix(R: ArrayLike, name: str, tolerance: float = 1e-6) -> FloatArray:
    """``R`` as a float 3x3 rotation matrix; raises ``ValueError`` naming ``name`` if it is not one."""
    matrix = np.asarray(R, dtype=float)
    if matrix.shape != (3, 3) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name} must be a finite 3x3 matrix, got shape {matrix.shape}")
    if float(np.max(np.abs(matrix.T @ matrix - np.eye(3)))) > tolerance or np.linalg.det(matrix) <= 0.0:
        raise ValueError(f"{name} is not a rotation matrix (R^T R != I or det <= 0)")
    return matrix


def as_unit_quaternion(q: ArrayLike, name: str, tolerance: float = 1e-6) -> FloatArray:
    """``q`` as a float unit quaternion ``[w, x, y, z]``; raises ``ValueError`` naming ``name`` otherwise."""
    quaternion = np.asarray(q, dtype=float)
    if quaternion.shape != (4,) or not np.all(np.isfinite(quaternion)):
        raise ValueError(f"{name} must be 4 finite values [w, x, y, z], got {quaternion!r}")
    if abs(float(quaternion @ quaternion) - 1.0) > tolerance:
        raise ValueError(f"{name} must have unit norm, got norm {math.sqrt(float(quaternion @ quaternion))}")
    return quat_normalize(quaternion)
