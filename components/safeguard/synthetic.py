"""Synthetic scenes for testing the hazard map and the stereo chain without the simulator: a camera
over a ground plane (optionally tilted) with box obstacles, ray-cast exactly in numpy.

Depth images are metres along the optical axis (inf where a ray misses everything); stereo pairs are
mono8 renders of a procedural texture painted on every surface, seen from a rectified pair whose right
camera sits `baseline_m` to the right of the left one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from components.safeguard.hazard_map import CameraMount

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Box:
    """An axis-aligned box on the ground (body frame): x0..x1 forward, y0..y1 left, height up."""

    x0: float
    x1: float
    y0: float
    y1: float
    height: float


@dataclass(frozen=True)
class Pinhole:
    """Square-pixel pinhole intrinsics of a width x height image from its horizontal field of view."""

    width: int
    height: int
    hfov_deg: float

    @property
    def fx(self) -> float:
        return (self.width / 2.0) / math.tan(math.radians(self.hfov_deg) / 2.0)

    @property
    def cx(self) -> float:
        return (self.width - 1) / 2.0

    @property
    def cy(self) -> float:
        return (self.height - 1) / 2.0


def _rays(camera: Pinhole, mount: CameraMount) -> tuple[FloatArray, FloatArray]:
    """Body-frame ray directions (H, W, 3) with unit optical-axis component, and the camera centre."""
    u = (np.arange(camera.width) - camera.cx) / camera.fx
    v = (np.arange(camera.height) - camera.cy) / camera.fx
    rays_cam = np.ones((camera.height, camera.width, 3))
    rays_cam[..., 0] = u[None, :]
    rays_cam[..., 1] = v[:, None]
    rays = rays_cam @ mount.rotation_body_from_camera().T
    return rays, np.array([mount.x_m, mount.y_m, mount.height_m])


def ray_cast(camera: Pinhole, mount: CameraMount, *, boxes: tuple[Box, ...] = (), ground_slope_deg: float = 0.0
             ) -> tuple[FloatArray, FloatArray]:
    """Depth (H, W) along the optical axis and the hit points (H, W, 3) in the body frame, for a ground
    z = x tan(slope) (rising ahead) carrying `boxes` (standing on z = 0 at their footprint)."""
    rays, origin = _rays(camera, mount)
    slope = math.tan(math.radians(ground_slope_deg))
    dz = rays[..., 2] - slope * rays[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t_ground = (slope * origin[0] - origin[2]) / dz
    t = np.where((dz < 0) & (t_ground > 0), t_ground, np.inf)
    for box in boxes:
        lo = np.array([box.x0, box.y0, 0.0])
        hi = np.array([box.x1, box.y1, box.height])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - origin) / rays
            t2 = (hi - origin) / rays
        t_near = np.nanmax(np.minimum(t1, t2), axis=-1)
        t_far = np.nanmin(np.maximum(t1, t2), axis=-1)
        hit = (t_near <= t_far) & (t_far > 0) & (t_near > 0)
        t = np.where(hit & (t_near < t), t_near, t)
    points = origin + rays * np.where(np.isfinite(t), t, np.nan)[..., None]
    return t, points


def texture(points: FloatArray, seed: int = 0) -> FloatArray:
    """A procedural grey texture (0..255) of 3-D points: random sinusoids of 2-25 cycles per metre."""
    rng = np.random.default_rng(seed)
    value = np.zeros(points.shape[:-1])
    for _ in range(24):
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        frequency = rng.uniform(2.0, 25.0) * 2.0 * math.pi
        value += np.sin(points @ direction * frequency + rng.uniform(0, 2 * math.pi)) / math.sqrt(frequency)
    value = np.nan_to_num(value, nan=0.0)
    spread = float(np.std(value)) or 1.0
    return np.clip(128.0 + 40.0 * value / spread, 0.0, 255.0)


def stereo_pair(camera: Pinhole, mount: CameraMount, baseline_m: float, *, boxes: tuple[Box, ...] = (),
                ground_slope_deg: float = 0.0, seed: int = 0
                ) -> tuple[NDArray[np.uint8], NDArray[np.uint8], FloatArray]:
    """Left and right mono8 images and the left depth; the sky (no hit) is a flat grey."""
    if not baseline_m > 0:
        raise ValueError(f"stereo_pair: baseline_m must be > 0, got {baseline_m}")
    right_axis = mount.rotation_body_from_camera()[:, 0]
    right_mount = CameraMount(height_m=mount.height_m + baseline_m * right_axis[2], pitch_down_rad=mount.pitch_down_rad,
                              x_m=mount.x_m + baseline_m * right_axis[0], y_m=mount.y_m + baseline_m * right_axis[1])
    images = []
    depth_left = np.zeros(0)
    for side_mount in (mount, right_mount):
        depth, points = ray_cast(camera, side_mount, boxes=boxes, ground_slope_deg=ground_slope_deg)
        shade = np.where(np.isfinite(depth), texture(points, seed), 200.0)
        images.append(shade.astype(np.uint8))
        if side_mount is mount:
            depth_left = depth
    return images[0], images[1], depth_left
