"""Navigation messages: the localisation state, visual-odometry motion, flow summaries."""

from __future__ import annotations

import numpy as np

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


class FlowSummary(Message, frozen=True, kw_only=True):
    """What one optical-flow step says (`/of/summary`, every frame): the seed's characteristic features.

    `ttc_frames` is time to contact in frame intervals (inf when not approaching), `ttc_s` the same in
    seconds; `balance` = (right - left) / (right + left) mean flow magnitude (the insects' balance
    strategy: steer away from the side with more flow); `windows` are object windows [x, y, w, h].
    """

    timestamp: Time = Time()
    camera: str = ""
    frame_stamp_ns: int = 0
    width: int
    height: int
    valid_fraction: float
    mean_flow: tuple[float, float]
    divergence: float
    ttc_frames: float
    ttc_s: float
    foe: tuple[float, float] | None = None
    left_flow: float = 0.0
    right_flow: float = 0.0
    balance: float = 0.0
    windows: list[tuple[float, float, float, float]] = []
    n_landmarks: int = 0


class DenseFlow(Message, frozen=True, kw_only=True):
    """The dense flow field, published only when asked (parameter): flow [H, W, 2] float32, valid [H, W]."""

    timestamp: Time = Time()
    camera: str = ""
    flow: np.ndarray
    valid: np.ndarray


class HazardMap(Message, frozen=True, kw_only=True):
    """A local rover-centred hazard map from stereo (MER GESTALT-like): per cell step (m), tilt (deg),
    roughness (m) and a goodness 0 (impassable) .. 1 (clear); NaN where unknown.

    Grid rows run along body x (forward) from `origin_x_m`, columns along body y (left) from `origin_y_m`.
    """

    timestamp: Time = Time()
    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    step_m: np.ndarray
    tilt_deg: np.ndarray
    roughness_m: np.ndarray
    goodness: np.ndarray


class TargetTrack(Message, frozen=True, kw_only=True):
    """The science target in the image (`/tracker/target`): box, state, and its estimated range/bearing."""

    timestamp: Time = Time()
    ok: bool
    state: str
    bbox: tuple[float, float, float, float]
    confidence: float = 0.0
    range_m: float = float("inf")
    bearing_rad: float = 0.0
