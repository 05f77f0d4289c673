"""Exact synthetic views of textured planes, for testing and benchmarking VO without a simulator.

A plane seen by a pinhole camera maps to the image by a homography, so ``cv2.warpPerspective`` renders
it exactly (up to interpolation). Several planes (ground, wall, box faces standing in for rocks) are
composited with a per-pixel depth test computed analytically from the ray-plane intersection.
World frame used here: x right, y down (along gravity), z forward; the ground is the plane y = 0.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from components.visual_odometry.geometry import (
    Pose,
    invert,
    rotation_about_x,
    rotation_about_y,
    rotation_about_z,
)

Array = NDArray[np.float64]
Image8 = NDArray[np.uint8]


@dataclass(frozen=True)
class PinholeCamera:
    """Intrinsics and image size of an ideal (distortion-free) camera."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def matrix(self) -> Array:
        """The 3x3 camera matrix K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, factor: int) -> PinholeCamera:
        """The same camera sampled ``factor`` times finer (pixel centres at integer coordinates)."""
        offset = (factor - 1) / 2.0
        return PinholeCamera(
            self.fx * factor,
            self.fy * factor,
            self.cx * factor + offset,
            self.cy * factor + offset,
            self.width * factor,
            self.height * factor,
        )


@dataclass(frozen=True)
class TexturedPlane:
    """A rectangle in the world: texel (col, row) sits at ``origin + col * axis_col + row * axis_row``.

    ``axis_col`` and ``axis_row`` are orthogonal world displacements per texel (metres).
    """

    origin: Array
    axis_col: Array
    axis_row: Array
    texture: Image8

    def __post_init__(self) -> None:
        if abs(float(self.axis_col @ self.axis_row)) > 1e-9 * float(
            np.linalg.norm(self.axis_col) * np.linalg.norm(self.axis_row)
        ):
            raise ValueError("TexturedPlane: axis_col and axis_row must be orthogonal")
        if self.texture.ndim != 2 or self.texture.dtype != np.uint8:
            raise ValueError(
                f"TexturedPlane.texture: expected 2-D uint8, got {self.texture.dtype} {self.texture.shape}"
            )


def camera_pose(position: Sequence[float], *, yaw: float = 0.0, pitch_down: float = 0.0, roll: float = 0.0) -> Pose:
    """World-from-camera pose: heading ``yaw`` (about world y, positive turns right), then pitch, roll."""
    R = rotation_about_y(yaw) @ rotation_about_x(-pitch_down) @ rotation_about_z(roll)
    return Pose(R, np.asarray(position, dtype=np.float64))


def right_camera_pose(left: Pose, baseline: float) -> Pose:
    """Pose of the right camera of a rectified pair: ``baseline`` metres along the left camera's x."""
    return Pose(left.R, left.t + left.R @ np.array([baseline, 0.0, 0.0]))


def relative_motion(prev_world_from_cam: Pose, curr_world_from_cam: Pose) -> Pose:
    """True VO motion ``X_prev = R @ X_curr + t`` between two camera poses."""
    prev_from_world = invert(prev_world_from_cam)
    return Pose(
        prev_from_world.R @ curr_world_from_cam.R,
        prev_from_world.R @ curr_world_from_cam.t + prev_from_world.t,
    )


def ground_plane(
    texture: Image8, *, metres_per_texel: float, centre: Sequence[float] = (0.0, 0.0, 0.0)
) -> TexturedPlane:
    """A horizontal textured plane y = centre[1], centred on ``centre``."""
    rows, cols = texture.shape
    c = np.asarray(centre, dtype=np.float64)
    origin = c + np.array([-cols / 2.0 * metres_per_texel, 0.0, rows / 2.0 * metres_per_texel])
    return TexturedPlane(
        origin, np.array([metres_per_texel, 0.0, 0.0]), np.array([0.0, 0.0, -metres_per_texel]), texture
    )


def wall_plane(texture: Image8, *, metres_per_texel: float, distance: float, bottom: float = 0.0) -> TexturedPlane:
    """A vertical plane z = ``distance`` facing the origin, its lower edge at y = ``bottom``."""
    rows, cols = texture.shape
    origin = np.array([-cols / 2.0 * metres_per_texel, bottom - rows * metres_per_texel, distance])
    return TexturedPlane(
        origin, np.array([metres_per_texel, 0.0, 0.0]), np.array([0.0, metres_per_texel, 0.0]), texture
    )


def box_planes(texture: Image8, *, centre_xz: Sequence[float], size: float, height: float) -> list[TexturedPlane]:
    """Five faces (top and four sides) of a box standing on the ground: a crude rock."""
    rows, cols = texture.shape
    x0, z0 = float(centre_xz[0]) - size / 2.0, float(centre_xz[1]) - size / 2.0
    col_scale, row_scale = size / (cols - 1), height / (rows - 1)
    top_row = size / (rows - 1)
    ex, ey, ez = np.eye(3)
    return [
        TexturedPlane(np.array([x0, -height, z0]), ex * col_scale, ez * top_row, texture),
        TexturedPlane(np.array([x0, -height, z0]), ex * col_scale, ey * row_scale, texture),
        TexturedPlane(np.array([x0, -height, z0 + size]), ex * col_scale, ey * row_scale, texture),
        TexturedPlane(np.array([x0, -height, z0]), ez * col_scale, ey * row_scale, texture),
        TexturedPlane(np.array([x0 + size, -height, z0]), ez * col_scale, ey * row_scale, texture),
    ]


def _plane_homography(plane: TexturedPlane, camera: PinholeCamera, world_from_cam: Pose) -> Array:
    """Homography from texel (col, row, 1) to pixel (u, v, 1)."""
    cam_from_world = invert(world_from_cam)
    origin = cam_from_world.R @ plane.origin + cam_from_world.t
    columns = np.stack([cam_from_world.R @ plane.axis_col, cam_from_world.R @ plane.axis_row, origin], axis=1)
    return camera.matrix() @ columns


def _plane_depth(plane: TexturedPlane, camera: PinholeCamera, world_from_cam: Pose) -> Array:
    """Camera-frame depth Z of the plane at each pixel; +inf where the ray misses the rectangle.

    Depth and texel coordinates are ratios of affine functions of (u, v), so broadcasting a row of u
    against a column of v evaluates them cheaply for the whole image.
    """
    u = np.arange(camera.width, dtype=np.float64)[None, :]
    v = np.arange(camera.height, dtype=np.float64)[:, None]
    cam_from_world = invert(world_from_cam)
    normal = cam_from_world.R @ np.cross(plane.axis_col, plane.axis_row)
    origin = cam_from_world.R @ plane.origin + cam_from_world.t
    if abs(float(normal @ origin)) <= 1e-12 * float(np.linalg.norm(normal)):
        # The plane passes through the optical centre: seen edge-on, it covers no pixel.
        return np.full((camera.height, camera.width), np.inf)
    along_normal = normal[0] * (u - camera.cx) / camera.fx + normal[1] * (v - camera.cy) / camera.fy + normal[2]
    to_texel = np.linalg.inv(_plane_homography(plane, camera, world_from_cam))
    h0, h1, h2 = (to_texel[i, 0] * u + to_texel[i, 1] * v + to_texel[i, 2] for i in range(3))
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = (normal @ origin) / along_normal
        col, row = h0 / h2, h1 / h2
    rows, cols = plane.texture.shape
    inside = (depth > 1e-6) & (col >= 0.0) & (col <= cols - 1.0) & (row >= 0.0) & (row <= rows - 1.0)
    return np.where(inside, depth, np.inf)


def _plane_image(plane: TexturedPlane, camera: PinholeCamera, world_from_cam: Pose) -> Array:
    warped = cv2.warpPerspective(
        plane.texture.astype(np.float32),
        _plane_homography(plane, camera, world_from_cam),
        (camera.width, camera.height),
        flags=cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_REPLICATE,
    )
    return np.asarray(warped, dtype=np.float64)


def render_view(
    planes: Sequence[TexturedPlane],
    camera: PinholeCamera,
    world_from_cam: Pose,
    *,
    supersample: int = 2,
    sky: float = 170.0,
) -> Image8:
    """Render the nearest plane at every pixel, supersampled then area-averaged against aliasing."""
    fine = camera.scaled(supersample)
    image = np.full((fine.height, fine.width), sky)
    nearest = np.full((fine.height, fine.width), np.inf)
    for plane in planes:
        depth = _plane_depth(plane, fine, world_from_cam)
        closer = depth < nearest
        if np.any(closer):
            image[closer] = _plane_image(plane, fine, world_from_cam)[closer]
            nearest[closer] = depth[closer]
    coarse = cv2.resize(image, (camera.width, camera.height), interpolation=cv2.INTER_AREA)
    return np.clip(np.rint(coarse), 0, 255).astype(np.uint8)


def render_stereo(
    planes: Sequence[TexturedPlane],
    camera: PinholeCamera,
    left_world_from_cam: Pose,
    baseline: float,
    *,
    supersample: int = 2,
) -> tuple[Image8, Image8]:
    """Left and right images of a rectified stereo pair whose left camera has the given pose."""
    right = right_camera_pose(left_world_from_cam, baseline)
    return (
        render_view(planes, camera, left_world_from_cam, supersample=supersample),
        render_view(planes, camera, right, supersample=supersample),
    )


def random_texture(rng: np.random.Generator, size: int, *, octaves: int = 6) -> Image8:
    """Multi-scale value-noise texture (rich in corners at every scale), ``size x size`` uint8."""
    texture = np.zeros((size, size))
    for octave in range(octaves):
        cells = max(2, size >> (octaves - 1 - octave))
        noise = rng.standard_normal((cells, cells))
        layer = cv2.resize(noise, (size, size), interpolation=cv2.INTER_CUBIC)
        texture += layer * (0.7**octave)
    texture -= texture.min()
    texture *= 255.0 / max(float(texture.max()), 1e-12)
    return texture.astype(np.uint8)


def stereo_frames(
    planes: Sequence[TexturedPlane],
    camera: PinholeCamera,
    prev_world_from_cam: Pose,
    curr_world_from_cam: Pose,
    baseline: float,
    *,
    supersample: int = 2,
) -> tuple[Image8, Image8, Image8, Image8]:
    """``(prev_left, prev_right, curr_left, curr_right)`` for a stereo camera moving between two poses."""
    prev_left, prev_right = render_stereo(planes, camera, prev_world_from_cam, baseline, supersample=supersample)
    curr_left, curr_right = render_stereo(planes, camera, curr_world_from_cam, baseline, supersample=supersample)
    return prev_left, prev_right, curr_left, curr_right
