"""Shared synthetic scenes for the VO tests: textured planes rendered exactly by plane homographies."""

from __future__ import annotations

import numpy as np
import pytest
import skimage.data

from components.visual_odometry.synthetic import (
    PinholeCamera,
    TexturedPlane,
    box_planes,
    ground_plane,
    random_texture,
    wall_plane,
)

CAMERA = PinholeCamera(fx=200.0, fy=200.0, cx=127.5, cy=127.5, width=256, height=256)


@pytest.fixture(scope="session")
def camera() -> PinholeCamera:
    """256x256 pinhole camera, about 65 degrees field of view."""
    return CAMERA


@pytest.fixture(scope="session")
def gravel_scene() -> list[TexturedPlane]:
    """Gravel photograph as ground albedo, a brick wall 7 m ahead and one box: depth variation for stereo."""
    planes = [
        ground_plane(np.tile(skimage.data.gravel(), (2, 2)), metres_per_texel=0.012, centre=(0.0, 0.0, 4.0)),
        wall_plane(skimage.data.brick(), metres_per_texel=0.01, distance=7.0),
    ]
    return planes + box_planes(skimage.data.camera(), centre_xz=(0.6, 3.0), size=0.4, height=0.3)


@pytest.fixture(scope="session")
def noise_scene() -> list[TexturedPlane]:
    """Random multi-scale texture on the ground only (all points coplanar)."""
    rng = np.random.default_rng(7)
    return [ground_plane(random_texture(rng, 1024), metres_per_texel=0.012, centre=(0.0, 0.0, 4.0))]


@pytest.fixture(scope="session")
def rocky_scene() -> list[TexturedPlane]:
    """Gravel ground with large, strongly textured rocks near the camera: off-plane outliers for mono VO."""
    rng = np.random.default_rng(3)
    planes = [ground_plane(np.tile(skimage.data.gravel(), (2, 2)), metres_per_texel=0.012, centre=(0.0, 0.0, 4.0))]
    for x, z, size, height in [
        (-0.7, 2.0, 0.6, 0.6),
        (0.6, 2.4, 0.6, 0.5),
        (1.3, 3.5, 0.5, 0.4),
        (-0.2, 3.6, 0.5, 0.5),
    ]:
        planes += box_planes(random_texture(rng, 128), centre_xz=(x, z), size=size, height=height)
    return planes
