"""Argument checks shared by the VO entry points: bad arguments raise ValueError naming the argument."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

Image8 = NDArray[np.uint8]

_ROTATION_TOLERANCE = 1e-5


def image_as_gray_u8(image: object, name: str) -> Image8:
    """Check one camera image and return it as 8-bit grayscale (what pyramidal LK needs).

    Accepted: 2-D arrays of uint8, uint16 (scaled by 1/257) or float32/float64 with values in [0, 1].
    """
    if not isinstance(image, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(image).__name__}")
    if image.ndim != 2:
        raise ValueError(f"{name}: expected a 2-D grayscale image, got shape {image.shape}")
    if image.size == 0:
        raise ValueError(f"{name}: image is empty (shape {image.shape})")
    if image.dtype == np.uint8:
        return np.ascontiguousarray(image)
    if image.dtype == np.uint16:
        return np.ascontiguousarray((image.astype(np.uint32) * 255 + 32767) // 65535).astype(np.uint8)
    if image.dtype in (np.float32, np.float64):
        if not np.all(np.isfinite(image)):
            raise ValueError(f"{name}: contains NaN or infinity")
        low, high = float(image.min()), float(image.max())
        if low < 0.0 or high > 1.0:
            raise ValueError(f"{name}: float images must lie in [0, 1], got range [{low:g}, {high:g}]")
        return np.ascontiguousarray(np.rint(image * 255.0)).astype(np.uint8)
    raise ValueError(f"{name}: unsupported dtype {image.dtype} (use uint8, uint16, float32 or float64)")


def same_shape(images: dict[str, Image8]) -> None:
    """All images of one call must share one size."""
    names = list(images)
    reference = images[names[0]].shape
    for name in names[1:]:
        if images[name].shape != reference:
            raise ValueError(f"{name}: shape {images[name].shape} differs from {names[0]} shape {reference}")


def positive_scalar(value: object, name: str) -> float:
    """A finite, strictly positive real number."""
    number = finite_scalar(value, name)
    if number <= 0.0:
        raise ValueError(f"{name}: must be > 0, got {number}")
    return number


def finite_scalar(value: object, name: str) -> float:
    """A finite real number (not bool)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise ValueError(f"{name}: expected a real number, got {type(value).__name__}")
    number = float(value)
    if not math.isfinite(number):
        raise ValueError(f"{name}: must be finite, got {number}")
    return number


def rotation_matrix(value: object, name: str) -> NDArray[np.float64]:
    """A 3x3 proper rotation matrix (orthonormal, determinant +1)."""
    matrix = np.asarray(value)
    if matrix.shape != (3, 3):
        raise ValueError(f"{name}: expected shape (3, 3), got {matrix.shape}")
    if not np.issubdtype(matrix.dtype, np.floating) and not np.issubdtype(matrix.dtype, np.integer):
        raise ValueError(f"{name}: expected a real matrix, got dtype {matrix.dtype}")
    R = matrix.astype(np.float64)
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name}: contains NaN or infinity")
    if np.max(np.abs(R.T @ R - np.eye(3))) > _ROTATION_TOLERANCE or np.linalg.det(R) < 0.0:
        raise ValueError(f"{name}: not a proper rotation matrix (R^T R != I or det(R) != +1)")
    return R
