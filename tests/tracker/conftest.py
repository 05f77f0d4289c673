"""Shared fixtures of the tracker tests: a seeded synthetic texture to film."""

from __future__ import annotations

import cv2
import numpy as np
import pytest


def make_texture(seed: int, size: int = 400) -> np.ndarray:
    """A rock-like uint8 texture: seeded noise summed over three blur scales, stretched to full range."""
    rng = np.random.default_rng(seed)
    total = np.zeros((size, size), dtype=np.float32)
    for sigma, weight in ((1.0, 0.5), (3.0, 1.0), (8.0, 1.5)):
        noise = rng.normal(0.0, 1.0, size=(size, size)).astype(np.float32)
        layer = cv2.GaussianBlur(noise, (0, 0), sigma)
        total += weight * layer / layer.std()
    total -= total.min()
    return np.clip(total * (255.0 / total.max()), 0, 255).astype(np.uint8)


@pytest.fixture(scope="session")
def texture() -> np.ndarray:
    return make_texture(seed=11)


@pytest.fixture(scope="session")
def other_texture() -> np.ndarray:
    return make_texture(seed=99)
