"""Visual odometry from optical flow: stereo 3D-2D VO and the monocular ground-plane fallback.

Both return a ``VOResult``: ``X_prev = R @ X_curr + t`` (camera frame x right, y down, z forward; metres)
with a 6x6 covariance over (tx, ty, tz, rx, ry, rz).
"""

from components.visual_odometry.geometry import (
    Pose,
    accumulate,
    compose,
    identity_pose,
    invert,
    so3_exp,
    so3_log,
    trajectory_drift,
)
from components.visual_odometry.mono import mono_ground_vo
from components.visual_odometry.result import VOParams, VOResult
from components.visual_odometry.stereo import stereo_vo

__all__ = [
    "Pose",
    "VOParams",
    "VOResult",
    "accumulate",
    "compose",
    "identity_pose",
    "invert",
    "mono_ground_vo",
    "so3_exp",
    "so3_log",
    "stereo_vo",
    "trajectory_drift",
]
