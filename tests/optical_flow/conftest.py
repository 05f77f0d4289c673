"""Image makers for the optical-flow tests: real photographs, smooth random textures, exact warps."""

from __future__ import annotations

from collections.abc import Callable

import cv2
import numpy as np
import pytest

from components.optical_flow.synthetic import gray_photo


def _texture(seed: int, shape: tuple[int, int], blur: float = 1.5) -> np.ndarray:
    """Smooth random texture in [0.1, 0.9] (isotropic, textured everywhere)."""
    rng = np.random.default_rng(seed)
    noise = cv2.GaussianBlur(rng.random(shape, dtype=np.float32), (0, 0), blur)
    low, high = float(noise.min()), float(noise.max())
    return (0.1 + 0.8 * (noise - low) / max(high - low, 1e-6)).astype(np.float32)


def _warp(image: np.ndarray, homography: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(prev, curr) with curr(H p) = prev(p): Lanczos warp at 2x, area-averaged back, float32 [0, 1]."""
    height, width = image.shape
    big = cv2.resize(image, (2 * width, 2 * height), interpolation=cv2.INTER_LANCZOS4)
    to_big = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(big, to_big @ homography @ np.linalg.inv(to_big), (2 * width, 2 * height),
                                 flags=cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REFLECT)

    def down(frame: np.ndarray) -> np.ndarray:
        return np.clip(cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA), 0.0, 1.0)

    return down(big), down(warped)


def _homography_flow(homography: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """True flow H p - p at every pixel."""
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    mapped = np.stack([xs, ys, np.ones_like(xs)], axis=-1) @ homography.T
    return np.stack([mapped[..., 0] / mapped[..., 2] - xs, mapped[..., 1] / mapped[..., 2] - ys], axis=-1)


def _similarity(shape: tuple[int, int], *, shift: tuple[float, float] = (0.0, 0.0), angle_deg: float = 0.0,
                scale: float = 1.0, centre: tuple[float, float] | None = None) -> np.ndarray:
    """Homography p -> centre + scale R (p - centre) + shift."""
    cx, cy = centre if centre is not None else ((shape[1] - 1) / 2.0, (shape[0] - 1) / 2.0)
    angle = np.deg2rad(angle_deg)
    rotation = scale * np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    homography = np.eye(3)
    homography[:2, :2] = rotation
    homography[:2, 2] = np.array([cx, cy]) - rotation @ np.array([cx, cy]) + np.array(shift)
    return homography


@pytest.fixture(scope="session")
def photo() -> Callable[[str, int], np.ndarray]:
    return gray_photo


@pytest.fixture(scope="session")
def texture() -> Callable[..., np.ndarray]:
    return _texture


@pytest.fixture(scope="session")
def warp() -> Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]:
    return _warp


@pytest.fixture(scope="session")
def homography_flow() -> Callable[[np.ndarray, tuple[int, int]], np.ndarray]:
    return _homography_flow


@pytest.fixture(scope="session")
def similarity() -> Callable[..., np.ndarray]:
    return _similarity


def interior(shape: tuple[int, int], border: int) -> np.ndarray:
    mask = np.zeros(shape, bool)
    mask[border:shape[0] - border, border:shape[1] - border] = True
    return mask


@pytest.fixture(scope="session")
def interior_mask() -> Callable[[tuple[int, int], int], np.ndarray]:
    return interior
