"""Navigation messages: the localisation state, visual-odometry motion, flow summaries."""

from __future__ import annotations

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class NavState(Message, frozen=True, kw_only=True):
    """Full localisation state with covariance (`/nav/state`); `/nav/pose` carries the pose alone.

    `covariance` is the row-major error-state covariance of dimension `dim` (order in `state_order`);
    `position_cov_xy` is the 2x2 horizontal position block, row-major, for plots and monitors.
    """

    timestamp: Time = Time()
    position: tuple[float, float, float]
    velocity: tuple[float, float, float]
    orientation: tuple[float, float, float, float]
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    dim: int
    state_order: list[str] = []
    covariance: list[float]
    position_cov_xy: tuple[float, float, float, float]
    slip: float = 0.0
    slip_valid: bool = False
    degraded: bool = False
    sensors: dict[str, str] = {}


class VisualMotion(Message, frozen=True, kw_only=True):
    """Camera motion between two frames from visual odometry: X_prev = R @ X_curr + t (camera frame).

    `cov` is 6x6 row-major, ordered (tx, ty, tz, rx, ry, rz). A failed update has ok=False and a reason
    and must never be fed to the filter.
    """

    timestamp: Time = Time()
    ok: bool
    reason: str = ""
    mode: str = "stereo"
    prev_stamp_ns: int
    R: list[float]
    t: tuple[float, float, float]
    cov: list[float]
    n_features: int = 0
    n_inliers: int = 0
    camera: str = ""
