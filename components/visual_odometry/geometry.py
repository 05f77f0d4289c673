"""Rigid-motion maths for visual odometry: SO(3) exp/log, composing frame-to-frame motions, drift.

Convention everywhere: a motion (R, t) maps a point from the current camera frame to the previous one,
``X_prev = R @ X_curr + t``; equivalently it is the pose of the current camera in the previous camera's
frame. Chaining such motions therefore gives the pose of camera k in the frame of camera 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]

_SMALL_ANGLE = 1e-8


class Pose(NamedTuple):
    """A rigid motion: ``X_a = R @ X_b + t`` (pose of frame b in frame a)."""

    R: Array
    t: Array


class HasMotion(Protocol):
    """Anything carrying a rigid motion and a validity flag (a ``VOResult``)."""

    @property
    def ok(self) -> bool: ...

    @property
    def reason(self) -> str: ...

    @property
    def R(self) -> Array: ...

    @property
    def t(self) -> Array: ...


def skew(v: ArrayLike) -> Array:
    """The cross-product matrix ``[v]x`` such that ``skew(v) @ w == cross(v, w)``."""
    x, y, z = np.asarray(v, dtype=np.float64).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def so3_exp(rotation_vector: ArrayLike) -> Array:
    """Rotation matrix ``exp([r]x)`` of a rotation vector (axis times angle, radians), Rodrigues' formula."""
    r = np.asarray(rotation_vector, dtype=np.float64).reshape(3)
    angle = float(np.linalg.norm(r))
    K = skew(r)
    if angle < _SMALL_ANGLE:
        return np.eye(3) + K + 0.5 * (K @ K)
    return np.eye(3) + (np.sin(angle) / angle) * K + ((1.0 - np.cos(angle)) / angle**2) * (K @ K)


def so3_log(R: ArrayLike) -> Array:
    """Rotation vector r with ``so3_exp(r) == R`` and ``|r| <= pi``."""
    M = np.asarray(R, dtype=np.float64).reshape(3, 3)
    cos_angle = float(np.clip((np.trace(M) - 1.0) / 2.0, -1.0, 1.0))
    angle = float(np.arccos(cos_angle))
    axis_times_sin = 0.5 * np.array([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    if angle < 1e-6:
        return axis_times_sin
    if np.pi - angle > 1e-4:
        return axis_times_sin * (angle / np.sin(angle))
    # Near pi the antisymmetric part vanishes: take the axis from the symmetric part, a a^T exactly.
    outer = (0.5 * (M + M.T) - cos_angle * np.eye(3)) / (1.0 - cos_angle)
    column = int(np.argmax(np.diag(outer)))
    axis = outer[:, column] / np.sqrt(outer[column, column])
    if axis @ axis_times_sin < 0.0:
        axis = -axis
    return axis / np.linalg.norm(axis) * angle


def rotation_angle(R: ArrayLike) -> float:
    """Angle of a rotation matrix, radians in [0, pi]."""
    M = np.asarray(R, dtype=np.float64).reshape(3, 3)
    return float(np.arccos(np.clip((np.trace(M) - 1.0) / 2.0, -1.0, 1.0)))


def rotation_about_x(angle: float) -> Array:
    """Right-handed rotation by ``angle`` radians about the x axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rotation_about_y(angle: float) -> Array:
    """Right-handed rotation by ``angle`` radians about the y axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def rotation_about_z(angle: float) -> Array:
    """Right-handed rotation by ``angle`` radians about the z axis."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def compose(first: Pose, second: Pose) -> Pose:
    """Chain two motions: if ``first`` maps b->a and ``second`` maps c->b, the result maps c->a."""
    R_ab, t_ab = first
    R_bc, t_bc = second
    return Pose(R_ab @ R_bc, R_ab @ t_bc + t_ab)


def invert(motion: Pose) -> Pose:
    """The inverse motion: if ``motion`` maps b->a, the result maps a->b."""
    R, t = motion
    return Pose(R.T, -(R.T @ t))


def identity_pose() -> Pose:
    """The motion that changes nothing."""
    return Pose(np.eye(3), np.zeros(3))


def accumulate(poses: Sequence[Pose], result: HasMotion) -> list[Pose]:
    """Append the pose reached by one more VO motion to a trajectory of poses in the frame of camera 0.

    ``poses[-1]`` is the pose of the previous camera; an empty trajectory starts at the identity. A failed
    result carries no motion, so accumulating it is a caller error (``ValueError``): skip it or substitute
    another odometry source instead.
    """
    if not result.ok:
        raise ValueError(f"result: cannot accumulate a failed VO result ({result.reason})")
    last = poses[-1] if poses else identity_pose()
    step = Pose(np.asarray(result.R, dtype=np.float64), np.asarray(result.t, dtype=np.float64))
    return [*poses, compose(last, step)]


def path_length(xy: ArrayLike) -> float:
    """Length of a polyline of points ``[N, 2]`` (or ``[N, 3]``)."""
    points = np.asarray(xy, dtype=np.float64)
    return float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))


def trajectory_drift(estimated_xy: ArrayLike, true_xy: ArrayLike) -> float:
    """Final position error as a percentage of the true distance travelled (the usual VO drift figure).

    Both trajectories are ``[N, 2]`` arrays sampled at the same instants and starting from the same point.
    """
    estimated = np.asarray(estimated_xy, dtype=np.float64)
    truth = np.asarray(true_xy, dtype=np.float64)
    if estimated.ndim != 2 or estimated.shape[1] != 2:
        raise ValueError(f"estimated_xy: expected shape [N, 2], got {estimated.shape}")
    if truth.shape != estimated.shape:
        raise ValueError(f"true_xy: shape {truth.shape} differs from estimated_xy shape {estimated.shape}")
    if estimated.shape[0] < 2:
        raise ValueError(f"estimated_xy: need at least 2 points, got {estimated.shape[0]}")
    if not (np.all(np.isfinite(estimated)) and np.all(np.isfinite(truth))):
        raise ValueError("estimated_xy/true_xy: contain NaN or infinity")
    distance = path_length(truth)
    if distance <= 0.0:
        raise ValueError("true_xy: the true trajectory has zero length, drift is undefined")
    final_error = float(np.linalg.norm(estimated[-1] - truth[-1]))
    return 100.0 * final_error / distance
