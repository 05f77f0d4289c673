"""The VO result type and the tuning parameters with their MER-style acceptance checks."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass(frozen=True)
class VOParams:
    """Tuning of feature selection, tracking, robust fitting and the acceptance checks.

    The per-frame motion limits follow MER practice (VO updates every <= 75 cm / 18 deg of heading).
    Pixel thresholds assume images of a few hundred pixels across.
    """

    # Feature selection (Shi-Tomasi corners in the previous left image).
    max_features: int = 300
    corner_quality: float = 0.01
    min_corner_distance_px: float = 7.0
    min_corner_eigenvalue: float = 3e-4
    border_px: int = 8
    # Lucas-Kanade tracking.
    lk_window_px: int = 15
    lk_pyramid_levels: int = 3
    lk_max_iterations: int = 20
    lk_epsilon: float = 0.01
    forward_backward_max_px: float = 0.5
    # Stereo matching on rectified images.
    epipolar_tolerance_px: float = 1.0
    min_disparity_px: float = 1.0
    # Robust fitting.
    ransac_threshold_px: float = 1.5
    ransac_iterations: int = 200
    ransac_confidence: float = 0.999
    ransac_seed: int = 0  # seeds the mono 2-point RANSAC; OpenCV seeds its PnP RANSAC itself
    huber_px: float = 1.0
    inlier_gate_median_factor: float = 3.0
    min_pixel_sigma: float = 0.05
    # Acceptance checks.
    min_features: int = 20
    min_inlier_ratio: float = 0.5
    max_iterations: int = 20
    convergence_tolerance: float = 1e-9
    max_rms_px: float = 1.0
    max_translation_m: float = 0.75
    max_rotation_deg: float = 18.0
    prior_step_factor: float = 2.0
    """With a predicted motion, the per-frame limits grow to this multiple of the predicted step (and
    turn) when that is larger than ``max_translation_m`` (``max_rotation_deg``): a 1 m step may measure
    up to 2 m, and a rover stuck in sand (measured 0 m) always passes."""
    check_3d3d: bool = True
    max_disparity_error_px: float = 1.0
    # Monocular ground-plane fallback (see components.visual_odometry.mono). The relief, slope and
    # inflation values were tuned on bench/bench_vo_drive.py's rendered drives (default scenario relief).
    mono_max_range_heights: float = 8.0  # features on ground up to this many camera heights away
    mono_attitude_sigma_rad: float = 0.002  # relative tilt error of the two IMU attitudes
    mono_vertical_sigma_m: float = 0.01  # prior on the vertical camera motion (fitted, well observed)
    mono_height_sigma_fraction: float = 0.03  # camera height above the ground seen, relative (scales t)
    mono_slope_sigma: float = 0.04  # prior on the ground slope ahead relative to the assumed plane
    mono_ground_sigma_m: float = 0.05  # unmodelled relief at the rover, metres...
    mono_ground_sigma_per_m: float = 0.25  # ...growing by this per metre of distance
    mono_covariance_inflation: float = 2.5  # variance factor on the fit: correlated track errors
    mono_max_relief_m: float = 0.2  # tracks implying ground further off the plane (beyond noise) are rocks

    def __post_init__(self) -> None:
        for item in fields(self):
            value = getattr(self, item.name)
            expected = type(getattr(VOParams, item.name))
            if expected is bool or isinstance(value, bool):
                if not isinstance(value, bool) or expected is not bool:
                    raise ValueError(f"VOParams.{item.name}: expected {expected.__name__}, got {value!r}")
                continue
            if expected is int and not isinstance(value, int):
                raise ValueError(f"VOParams.{item.name}: expected an integer, got {value!r}")
            if not isinstance(value, int | float):
                raise ValueError(f"VOParams.{item.name}: expected a number, got {value!r}")
            if not math.isfinite(value):
                raise ValueError(f"VOParams.{item.name}: must be finite, got {value}")
            if item.name != "ransac_seed" and value < 0:
                raise ValueError(f"VOParams.{item.name}: must be >= 0, got {value}")
        positive = (
            "max_features",
            "lk_window_px",
            "lk_max_iterations",
            "lk_epsilon",
            "ransac_threshold_px",
            "ransac_iterations",
            "huber_px",
            "max_iterations",
            "max_rms_px",
            "max_translation_m",
            "max_rotation_deg",
            "prior_step_factor",
            "mono_max_range_heights",
            "mono_attitude_sigma_rad",
            "mono_vertical_sigma_m",
            "mono_height_sigma_fraction",
            "mono_slope_sigma",
            "mono_covariance_inflation",
            "mono_max_relief_m",
            "min_corner_distance_px",
        )
        for name in positive:
            if getattr(self, name) <= 0:
                raise ValueError(f"VOParams.{name}: must be > 0, got {getattr(self, name)}")
        if self.min_features < 6:
            raise ValueError(f"VOParams.min_features: a 6-DOF fit needs at least 6, got {self.min_features}")
        if not 0.0 <= self.min_inlier_ratio <= 1.0:
            raise ValueError(f"VOParams.min_inlier_ratio: must be in [0, 1], got {self.min_inlier_ratio}")
        if not 0.0 < self.ransac_confidence < 1.0:
            raise ValueError(f"VOParams.ransac_confidence: must be in (0, 1), got {self.ransac_confidence}")
        if not 0.0 < self.corner_quality < 1.0:
            raise ValueError(f"VOParams.corner_quality: must be in (0, 1), got {self.corner_quality}")


def _no_information() -> Array:
    return np.diag(np.full(6, np.inf))


@dataclass(frozen=True)
class VOResult:
    """One VO update: ``X_prev = R @ X_curr + t`` with 6x6 covariance over (tx, ty, tz, rx, ry, rz).

    The rotation part of ``cov`` is a small rotation vector dr with ``R_true = R @ exp([dr]x)``.
    A failed update has ``ok=False``, a non-empty ``reason``, identity motion and an infinite diagonal
    covariance (no information). The counters say how far the pipeline got, for telemetry.
    """

    ok: bool
    reason: str = ""
    R: Array = field(default_factory=lambda: np.eye(3))
    t: Array = field(default_factory=lambda: np.zeros(3))
    cov: Array = field(default_factory=_no_information)
    n_features: int = 0
    n_tracked: int = 0
    n_inliers: int = 0
    rms_px: float = math.nan
    iterations: int = 0

    @staticmethod
    def failure(
        reason: str,
        *,
        n_features: int = 0,
        n_tracked: int = 0,
        n_inliers: int = 0,
        rms_px: float = math.nan,
        iterations: int = 0,
    ) -> VOResult:
        """A failed update with its reason and the counters reached so far."""
        return VOResult(
            ok=False,
            reason=reason,
            n_features=n_features,
            n_tracked=n_tracked,
            n_inliers=n_inliers,
            rms_px=rms_px,
            iterations=iterations,
        )
