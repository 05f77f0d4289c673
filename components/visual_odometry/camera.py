"""Pinhole camera maths: projection, its Jacobian, and rectified-stereo triangulation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics (pixels) of an ideal camera, frame x right, y down, z forward."""

    fx: float
    fy: float
    cx: float
    cy: float

    def matrix(self) -> Array:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def rays(self, pixels: NDArray[np.floating]) -> Array:
        """Viewing rays ``[N, 3]`` (z = 1) through pixels ``[N, 2]``."""
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        return np.stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy, np.ones(len(uv))], axis=1)


def project(points: Array, camera: Intrinsics) -> Array:
    """Pinhole projection of camera-frame points ``[..., 3]`` to pixels ``[..., 2]``."""
    Z = points[..., 2]
    return np.stack([camera.fx * points[..., 0] / Z + camera.cx, camera.fy * points[..., 1] / Z + camera.cy], axis=-1)


def projection_jacobian(points: Array, camera: Intrinsics) -> Array:
    """d(pixel)/d(point) of the pinhole projection, ``[N, 2, 3]``."""
    X, Y, Z = points[:, 0], points[:, 1], points[:, 2]
    jac = np.zeros((len(points), 2, 3))
    jac[:, 0, 0] = camera.fx / Z
    jac[:, 0, 2] = -camera.fx * X / Z**2
    jac[:, 1, 1] = camera.fy / Z
    jac[:, 1, 2] = -camera.fy * Y / Z**2
    return jac


def triangulate(
    pixels: NDArray[np.floating], disparity: NDArray[np.floating], camera: Intrinsics, baseline: float
) -> Array:
    """3-D points ``[N, 3]`` in the left camera frame from left pixels and disparities (Z = fx*B/d)."""
    d = np.asarray(disparity, dtype=np.float64).reshape(-1)
    return camera.rays(pixels) * (camera.fx * baseline / d)[:, None]
