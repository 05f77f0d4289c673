"""Pinhole camera model, poses and stereo rigs (NavCam, HazCam presets).

Conventions (binding for the simulator and the flight software):

- world frame ENU in metres; rover body frame FLU (x forward, y left, z up), origin on the ground
  under the rover centre;
- camera frame OpenCV: x right, y down, z forward; a camera-frame point X projects to
  u = fx X / Z + cx, v = fy Y / Z + cy, pixel centres at integer coordinates;
- intrinsics from the horizontal field of view: fx = fy = (W / 2) / tan(hfov / 2), cx = (W - 1) / 2,
  cy = (H - 1) / 2;
- rectified stereo: the right camera sits at +baseline along the left camera's x axis with the same
  orientation, so disparity d = u_left - u_right = fx baseline / Z.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

FloatArray = np.ndarray


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics of a W x H image (no distortion: images are rectified)."""

    width: int
    height: int
    hfov_rad: float
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"CameraIntrinsics: width and height must be >= 1, got {self.width}x{self.height}")
        if not (self.fx > 0 and self.fy > 0):
            raise ValueError(f"CameraIntrinsics: fx and fy must be > 0, got {self.fx}, {self.fy}")
        if not 0 < self.hfov_rad < math.pi:
            raise ValueError(f"CameraIntrinsics: hfov_rad must be in (0, pi), got {self.hfov_rad}")

    @classmethod
    def from_fov(cls, width: int, height: int, hfov_deg: float) -> CameraIntrinsics:
        """Square pixels, principal point at the image centre, focal length from the horizontal fov."""
        if not 0 < hfov_deg < 180:
            raise ValueError(f"CameraIntrinsics.from_fov: hfov_deg must be in (0, 180), got {hfov_deg}")
        if width < 1 or height < 1:
            raise ValueError(f"CameraIntrinsics.from_fov: width and height must be >= 1, got {width}x{height}")
        hfov = math.radians(hfov_deg)
        focal = (width / 2.0) / math.tan(hfov / 2.0)
        return cls(width, height, hfov, focal, focal, (width - 1) / 2.0, (height - 1) / 2.0)

    def scaled(self, width: int, height: int) -> CameraIntrinsics:
        """The same field of view at another resolution."""
        return CameraIntrinsics.from_fov(width, height, math.degrees(self.hfov_rad))

    @property
    def vfov_rad(self) -> float:
        return 2.0 * math.atan((self.height / 2.0) / self.fy)

    @property
    def K(self) -> FloatArray:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def pixel_rays(self) -> FloatArray:
        """Camera-frame ray directions (x, y, 1) through every pixel centre, shape (H, W, 3)."""
        u = (np.arange(self.width) - self.cx) / self.fx
        v = (np.arange(self.height) - self.cy) / self.fy
        rays = np.ones((self.height, self.width, 3))
        rays[..., 0] = u[None, :]
        rays[..., 1] = v[:, None]
        return rays


def _as_rotation(R: FloatArray, where: str) -> FloatArray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape != (3, 3) or not np.all(np.isfinite(R)):
        raise ValueError(f"{where}: rotation must be a finite 3x3 matrix, got shape {R.shape}")
    if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
        raise ValueError(f"{where}: matrix is not a proper rotation (R R^T != I or det < 0)")
    return R


def _as_vector3(v: FloatArray | tuple[float, float, float], where: str) -> FloatArray:
    v = np.asarray(v, dtype=np.float64)
    if v.shape != (3,) or not np.all(np.isfinite(v)):
        raise ValueError(f"{where}: expected a finite 3-vector, got shape {v.shape}")
    return v


@dataclass(frozen=True, eq=False)
class CameraPose:
    """Extrinsics: camera-to-world rotation (columns = camera axes in world) and camera centre in world."""

    R_world_from_cam: FloatArray
    position: FloatArray

    def __post_init__(self) -> None:
        object.__setattr__(self, "R_world_from_cam", _as_rotation(self.R_world_from_cam, "CameraPose"))
        object.__setattr__(self, "position", _as_vector3(self.position, "CameraPose.position"))

    def cam_from_world(self, points_world: FloatArray) -> FloatArray:
        """World points (..., 3) into the camera frame."""
        return (np.asarray(points_world, dtype=np.float64) - self.position) @ self.R_world_from_cam

    def world_from_cam(self, points_cam: FloatArray) -> FloatArray:
        """Camera-frame points (..., 3) into the world frame."""
        return np.asarray(points_cam, dtype=np.float64) @ self.R_world_from_cam.T + self.position

    def offset_along_x(self, distance_m: float) -> CameraPose:
        """The same orientation, moved `distance_m` along the camera's own x axis (stereo partner)."""
        return CameraPose(self.R_world_from_cam, self.position + distance_m * self.R_world_from_cam[:, 0])


def project(
    points_world: FloatArray, intrinsics: CameraIntrinsics, pose: CameraPose
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Project world points (..., 3) to pixel coordinates (u, v) and camera-frame depth z. Points behind
    the camera (z <= 0) get u = v = nan."""
    cam = pose.cam_from_world(points_world)
    z = cam[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        u = np.where(z > 0, intrinsics.fx * cam[..., 0] / z + intrinsics.cx, np.nan)
        v = np.where(z > 0, intrinsics.fy * cam[..., 1] / z + intrinsics.cy, np.nan)
    return u, v, z


def rotation_world_from_body(yaw_rad: float, pitch_rad: float = 0.0, roll_rad: float = 0.0) -> FloatArray:
    """Body (FLU) to world (ENU) rotation Rz(yaw) Ry(pitch) Rx(roll). Yaw 0 faces east, counter-clockwise
    positive. Rotations about the FLU y axis (left): positive pitch tilts the nose DOWN."""
    cy, sy = math.cos(yaw_rad), math.sin(yaw_rad)
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return rz @ ry @ rx


def rotation_body_from_camera(pitch_down_rad: float) -> FloatArray:
    """Camera (x right, y down, z forward) to body (FLU) rotation for a forward camera tilted down by
    `pitch_down_rad`."""
    c, s = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    z_axis = np.array([c, 0.0, -s])
    x_axis = np.array([0.0, -1.0, 0.0])
    y_axis = np.cross(z_axis, x_axis)
    return np.column_stack([x_axis, y_axis, z_axis])


def look_at(
    position: FloatArray | tuple[float, float, float],
    target: FloatArray | tuple[float, float, float],
    up: FloatArray | tuple[float, float, float] = (0.0, 0.0, 1.0),
) -> CameraPose:
    """Camera at `position` looking at `target`, image 'up' towards `up` (no roll)."""
    eye = _as_vector3(position, "look_at.position")
    z_axis = _as_vector3(target, "look_at.target") - eye
    if np.linalg.norm(z_axis) == 0:
        raise ValueError("look_at: target equals position")
    z_axis /= np.linalg.norm(z_axis)
    x_axis = np.cross(z_axis, _as_vector3(up, "look_at.up"))
    if np.linalg.norm(x_axis) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(z_axis, x_axis)
    return CameraPose(np.column_stack([x_axis, y_axis, z_axis]), eye)


@dataclass(frozen=True)
class StereoRig:
    """A rectified stereo pair mounted on the rover body: the rig centre (midpoint between the cameras)
    at `mount_position_body` (FLU, metres, from the body origin on the ground), looking forward, tilted
    down by `pitch_down_rad`. `intrinsics` is the output resolution; `native_width/height` the sensor's."""

    name: str
    intrinsics: CameraIntrinsics
    baseline_m: float
    mount_position_body: tuple[float, float, float]
    pitch_down_rad: float
    native_width: int
    native_height: int
    R_body_from_cam: FloatArray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.baseline_m > 0:
            raise ValueError(f"StereoRig {self.name}: baseline_m must be > 0, got {self.baseline_m}")
        if not -math.pi / 2 <= self.pitch_down_rad <= math.pi / 2:
            raise ValueError(f"StereoRig {self.name}: pitch_down_rad must be in [-pi/2, pi/2]")
        _as_vector3(self.mount_position_body, f"StereoRig {self.name}.mount_position_body")
        object.__setattr__(self, "R_body_from_cam", rotation_body_from_camera(self.pitch_down_rad))

    def with_resolution(self, width: int, height: int) -> StereoRig:
        """The same rig rendering at another output resolution (same field of view)."""
        return StereoRig(
            self.name, self.intrinsics.scaled(width, height), self.baseline_m, self.mount_position_body,
            self.pitch_down_rad, self.native_width, self.native_height,
        )

    def left_pose(self, R_world_from_body: FloatArray, body_position: FloatArray) -> CameraPose:
        """World pose of the left camera for a body pose (R_world_from_body, body origin in world)."""
        R_wb = _as_rotation(R_world_from_body, f"StereoRig {self.name}.left_pose")
        centre = _as_vector3(body_position, "body_position") + R_wb @ np.asarray(self.mount_position_body)
        R_wc = R_wb @ self.R_body_from_cam
        return CameraPose(R_wc, centre - 0.5 * self.baseline_m * R_wc[:, 0])

    def right_pose(self, R_world_from_body: FloatArray, body_position: FloatArray) -> CameraPose:
        """World pose of the right camera: the left one moved +baseline along its x axis."""
        return self.left_pose(R_world_from_body, body_position).offset_along_x(self.baseline_m)


def navcam_rig(width: int = 256, height: int = 256) -> StereoRig:
    """Mast NavCam: 2.0 m above ground, 65 deg hfov, 0.15 m baseline, 1024x1024 native, tilted 25 deg
    down, so the view spans the ground from about 1.3 m ahead up to 7.5 deg above the horizon."""
    return StereoRig(
        "navcam", CameraIntrinsics.from_fov(width, height, 65.0), 0.15, (0.0, 0.0, 2.0),
        math.radians(25.0), 1024, 1024,
    )


def hazcam_rig(width: int = 256, height: int = 256) -> StereoRig:
    """Front HazCam (LocCam-like low pair): 0.8 m above ground at the body front, 90 deg hfov, 0.10 m
    baseline, tilted 35 deg down: ground from about 0.15 m ahead, horizon at the top."""
    return StereoRig(
        "hazcam", CameraIntrinsics.from_fov(width, height, 90.0), 0.10, (0.6, 0.0, 0.8),
        math.radians(35.0), 1024, 1024,
    )


__all__ = [
    "CameraIntrinsics",
    "CameraPose",
    "StereoRig",
    "hazcam_rig",
    "look_at",
    "navcam_rig",
    "project",
    "rotation_body_from_camera",
    "rotation_world_from_body",
]
