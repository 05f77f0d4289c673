"""Monocular ground-plane visual odometry: the optical-flow-only fallback when stereo is lost.

With the camera height known and its attitude from the IMU, a pixel below the horizon back-projects to a
single point on the (assumed flat) ground. Features tracked from prev to curr thus give two sets of
ground points, related by a planar rigid motion (x, z, yaw) of the gravity-levelled frame. That motion is
fitted with a 2-point RANSAC then Huber Levenberg-Marquardt on reprojection error in the prev image;
points on rocks (off the plane) disagree with it and are rejected as outliers.

Levelled frame: y axis along gravity (down), x and z horizontal; for a level camera it equals the
camera frame. ``R_level_from_cam`` maps camera-frame vectors into it; the levelled frames of prev and
curr may differ in yaw (the fit measures the yaw change), not in tilt.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from components.visual_odometry.camera import Intrinsics, project, projection_jacobian
from components.visual_odometry.checks import (
    DEGENERATE,
    convergence_check,
    inlier_ratio_check,
    motion_check,
    too_few_features,
)
from components.visual_odometry.features import Image8, Mask, detect_features, track_points
from components.visual_odometry.geometry import Pose, rotation_about_y
from components.visual_odometry.result import VOParams, VOResult
from components.visual_odometry.solver import (
    FitOutcome,
    fit_covariance,
    refit_with_inlier_gate,
    residual_rms,
    robust_least_squares,
    within,
)
from components.visual_odometry.validation import (
    finite_scalar,
    image_as_gray_u8,
    positive_scalar,
    rotation_matrix,
    same_shape,
)

Array = NDArray[np.float64]

_MIN_RAY_DOWN = 1e-3
_MIN_SAMPLE_SEPARATION_M = 0.05
_RANSAC_BATCH = 25
_REGION_STRIDE = 4


@dataclass(frozen=True)
class GroundTracks:
    """Tracked features: prev pixels, and their ground points in the prev and curr levelled frames (y = height)."""

    pixels_prev: Array
    ground_prev: Array
    ground_curr: Array

    def subset(self, mask: Mask) -> GroundTracks:
        """The tracks selected by a boolean mask."""
        return GroundTracks(self.pixels_prev[mask], self.ground_prev[mask], self.ground_curr[mask])


def ground_points(
    pixels: NDArray[np.floating], camera: Intrinsics, R_level_from_cam: Array, height: float, max_range: float
) -> tuple[Array, Mask]:
    """Where each pixel's ray meets the ground plane y = ``height`` of the levelled frame.

    Returns ``(points [N, 3] in the levelled frame, valid [N])``; valid when the ray points down and the
    ground point lies within ``max_range`` (horizontal distance, metres) of the camera.
    """
    rays = camera.rays(pixels) @ R_level_from_cam.T
    down = rays[:, 1]
    scale = height / np.where(down > _MIN_RAY_DOWN, down, np.inf)
    points = rays * scale[:, None]
    horizontal = np.hypot(points[:, 0], points[:, 2])
    return points, (down > _MIN_RAY_DOWN) & (horizontal <= max_range)


def ground_region(
    shape: tuple[int, int], camera: Intrinsics, R_level_from_cam: Array, height: float, max_range: float
) -> Mask:
    """Pixels whose rays meet the ground within ``max_range``: where to pick features.

    Evaluated every ``_REGION_STRIDE`` pixels and repeated: the region only needs to be right to a few
    pixels, since each feature is checked exactly afterwards.
    """
    rows, cols = shape
    u, v = np.meshgrid(
        np.arange(0, cols, _REGION_STRIDE, dtype=np.float64), np.arange(0, rows, _REGION_STRIDE, dtype=np.float64)
    )
    _, valid = ground_points(np.stack([u.ravel(), v.ravel()], axis=1), camera, R_level_from_cam, height, max_range)
    coarse = valid.reshape(u.shape)
    return np.repeat(np.repeat(coarse, _REGION_STRIDE, axis=0), _REGION_STRIDE, axis=1)[:rows, :cols]


def planar_motion_to_pose(state: Array, R_level_from_cam_prev: Array, R_level_from_cam_curr: Array) -> Pose:
    """Camera motion ``X_prev = R X_curr + t`` from the levelled-frame motion state (tx, tz, yaw)."""
    tx, tz, yaw = state
    R = R_level_from_cam_prev.T @ rotation_about_y(yaw) @ R_level_from_cam_curr
    return Pose(R, R_level_from_cam_prev.T @ np.array([tx, 0.0, tz]))


def ground_reprojection_model(
    state: Array, tracks: GroundTracks, camera: Intrinsics, R_level_from_cam_prev: Array
) -> tuple[Array, Array]:
    """Residuals ``[N, 2]`` (pixels in prev) of curr ground points moved by (tx, tz, yaw), Jacobian ``[N, 2, 3]``."""
    tx, tz, yaw = state
    rotated = tracks.ground_curr @ rotation_about_y(yaw).T
    in_prev_level = rotated + np.array([tx, 0.0, tz])
    in_prev_cam = in_prev_level @ R_level_from_cam_prev
    residuals = project(in_prev_cam, camera) - tracks.pixels_prev
    to_pixels = projection_jacobian(in_prev_cam, camera) @ R_level_from_cam_prev.T
    # d(R_y(yaw) g)/d yaw = e_y x (R_y(yaw) g) = (z, 0, -x) of the rotated point.
    d_yaw = np.stack([rotated[:, 2], np.zeros(len(rotated)), -rotated[:, 0]], axis=1)
    d_state = np.stack(
        [np.broadcast_to([1.0, 0.0, 0.0], d_yaw.shape), np.broadcast_to([0.0, 0.0, 1.0], d_yaw.shape), d_yaw],
        axis=2,
    )
    return residuals, to_pixels @ d_state


def _hypotheses_from_pairs(tracks: GroundTracks, pairs: NDArray[np.intp]) -> Array:
    """Planar motions ``[M, 3]`` (tx, tz, yaw) from point pairs; yaw about y acts on q = z + i x as e^(i yaw)."""
    q_prev = tracks.ground_prev[:, 2] + 1j * tracks.ground_prev[:, 0]
    q_curr = tracks.ground_curr[:, 2] + 1j * tracks.ground_curr[:, 0]
    i, j = pairs[:, 0], pairs[:, 1]
    rotation = (q_prev[j] - q_prev[i]) / (q_curr[j] - q_curr[i])
    rotation /= np.abs(rotation)
    shift = 0.5 * (q_prev[i] + q_prev[j] - rotation * (q_curr[i] + q_curr[j]))
    return np.stack([shift.imag, shift.real, np.angle(rotation)], axis=1)


def _squared_errors(hypotheses: Array, tracks: GroundTracks, camera: Intrinsics, R_level_from_cam_prev: Array) -> Array:
    """Squared reprojection errors ``[M, N]`` in prev of every track under every planar motion (inf if behind)."""
    cos, sin = np.cos(hypotheses[:, 2:3]), np.sin(hypotheses[:, 2:3])
    g = tracks.ground_curr
    moved = np.stack(
        [
            cos * g[:, 0] + sin * g[:, 2] + hypotheses[:, 0:1],
            np.broadcast_to(g[:, 1], (len(hypotheses), len(g))),
            -sin * g[:, 0] + cos * g[:, 2] + hypotheses[:, 1:2],
        ],
        axis=2,
    )
    in_prev_cam = moved @ R_level_from_cam_prev
    with np.errstate(divide="ignore", invalid="ignore"):
        errors_sq = np.sum((project(in_prev_cam, camera) - tracks.pixels_prev[None]) ** 2, axis=2)
    return np.where((in_prev_cam[..., 2] > 1e-6) & np.isfinite(errors_sq), errors_sq, np.inf)


def ransac_planar_motion(
    tracks: GroundTracks, camera: Intrinsics, R_level_from_cam_prev: Array, params: VOParams
) -> tuple[Array, Mask] | None:
    """2-point MSAC over planar motions, scored by reprojection error in the prev image.

    Hypotheses are drawn in batches and the search stops once ``ransac_confidence`` is reached for the
    best inlier ratio so far (at most ``ransac_iterations`` samples).
    """
    rng = np.random.default_rng(params.ransac_seed)
    n = len(tracks.pixels_prev)
    xz = tracks.ground_curr[:, [0, 2]]
    threshold_sq = params.ransac_threshold_px**2
    best_score, best_state, best_inliers = np.inf, None, np.zeros(n, bool)
    drawn, needed = 0, float(params.ransac_iterations)
    while drawn < min(needed, params.ransac_iterations):
        batch = min(_RANSAC_BATCH, params.ransac_iterations - drawn)
        drawn += batch
        pairs = rng.integers(0, n, (batch, 2))
        pairs = pairs[np.linalg.norm(xz[pairs[:, 0]] - xz[pairs[:, 1]], axis=1) >= _MIN_SAMPLE_SEPARATION_M]
        if len(pairs) == 0:
            continue
        hypotheses = _hypotheses_from_pairs(tracks, pairs)
        errors_sq = _squared_errors(hypotheses, tracks, camera, R_level_from_cam_prev)
        scores = np.sum(np.minimum(errors_sq, threshold_sq), axis=1)
        best = int(np.argmin(scores))
        if scores[best] < best_score:
            best_score, best_state, best_inliers = scores[best], hypotheses[best], errors_sq[best] <= threshold_sq
            inlier_ratio = np.count_nonzero(best_inliers) / n
            miss = 1.0 - inlier_ratio**2
            needed = np.log(1.0 - params.ransac_confidence) / np.log(miss) if 0.0 < miss < 1.0 else drawn
    if best_state is None:
        return None
    return best_state, best_inliers


def refine_planar_motion(
    initial: Array, tracks: GroundTracks, camera: Intrinsics, R_level_from_cam_prev: Array, params: VOParams
) -> FitOutcome[Array]:
    """Huber Levenberg-Marquardt refinement of (tx, tz, yaw) on the given tracks."""
    return robust_least_squares(
        initial,
        lambda state: ground_reprojection_model(state, tracks, camera, R_level_from_cam_prev),
        lambda state, step: state + step,
        huber_threshold=params.huber_px,
        max_iterations=params.max_iterations,
        tolerance=params.convergence_tolerance,
    )


def mono_covariance(
    planar_cov: Array, pose: Pose, R_level_from_cam_prev: Array, R_level_from_cam_curr: Array, params: VOParams
) -> Array:
    """6x6 covariance of (t, dr) from the fitted (tx, tz, yaw) plus what the fit cannot see.

    The unobserved directions come from priors: vertical motion (``mono_vertical_sigma_m``), the camera
    height scale error (``mono_height_sigma_fraction``, scales t) and the relative tilt error of the IMU
    attitudes (``mono_attitude_sigma_rad`` about both horizontal axes).
    """
    ex, ey, ez = np.eye(3)
    to_t = R_level_from_cam_prev.T
    to_r = R_level_from_cam_curr.T
    A = np.zeros((6, 3))
    A[:3, 0] = to_t @ ex
    A[:3, 1] = to_t @ ez
    A[3:, 2] = to_r @ ey
    cov = A @ planar_cov @ A.T
    vertical = np.concatenate([to_t @ ey, np.zeros(3)])
    scale = np.concatenate([pose.t, np.zeros(3)])
    cov += params.mono_vertical_sigma_m**2 * np.outer(vertical, vertical)
    cov += params.mono_height_sigma_fraction**2 * np.outer(scale, scale)
    for axis in (ex, ez):
        tilt = np.concatenate([np.zeros(3), to_r @ axis])
        cov += params.mono_attitude_sigma_rad**2 * np.outer(tilt, tilt)
    return np.asarray(0.5 * (cov + cov.T), dtype=np.float64)


def mono_ground_vo(
    prev: NDArray[np.generic],
    curr: NDArray[np.generic],
    *,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    camera_height: float,
    R_level_from_cam_prev: NDArray[np.floating],
    R_level_from_cam_curr: NDArray[np.floating],
    params: VOParams | None = None,
) -> VOResult:
    """Motion of one camera over flat ground, ``X_prev = R @ X_curr + t`` (same result as ``stereo_vo``).

    ``camera_height``: metres above the ground plane; ``R_level_from_cam_*``: camera attitude relative to
    a gravity-levelled frame (y down), e.g. from the IMU. Returns ok=False with a reason for ordinary
    bad data; raises ValueError naming the argument for bad arguments.
    """
    images = {"prev": image_as_gray_u8(prev, "prev"), "curr": image_as_gray_u8(curr, "curr")}
    same_shape(images)
    camera = Intrinsics(
        positive_scalar(fx, "fx"), positive_scalar(fy, "fy"), finite_scalar(cx, "cx"), finite_scalar(cy, "cy")
    )
    height = positive_scalar(camera_height, "camera_height")
    R_prev = rotation_matrix(R_level_from_cam_prev, "R_level_from_cam_prev")
    R_curr = rotation_matrix(R_level_from_cam_curr, "R_level_from_cam_curr")
    if params is None:
        params = VOParams()
    elif not isinstance(params, VOParams):
        raise ValueError(f"params: expected VOParams, got {type(params).__name__}")
    return _mono_ground_vo(images["prev"], images["curr"], camera, height, (R_prev, R_curr), params)


def _mono_ground_vo(
    prev: Image8, curr: Image8, camera: Intrinsics, height: float, attitudes: tuple[Array, Array], params: VOParams
) -> VOResult:
    R_prev, R_curr = attitudes
    max_range = params.mono_max_range_heights * height
    region = ground_region(prev.shape, camera, R_prev, height, max_range)
    corners = detect_features(prev, params, region)
    n_features = len(corners)
    if n_features < params.min_features:
        return VOResult.failure(too_few_features(n_features, "detected on the ground", params), n_features=n_features)
    tracked, ok_track = track_points(prev, curr, corners, params)
    ground_prev, ok_prev = ground_points(corners, camera, R_prev, height, max_range)
    ground_curr, ok_curr = ground_points(tracked, camera, R_curr, height, np.inf)
    keep = ok_track & ok_prev & ok_curr
    n_tracked = int(np.count_nonzero(keep))
    if n_tracked < params.min_features:
        return VOResult.failure(
            too_few_features(n_tracked, "tracked", params), n_features=n_features, n_tracked=n_tracked
        )
    tracks = GroundTracks(corners[keep].astype(np.float64), ground_prev[keep], ground_curr[keep])
    initial = ransac_planar_motion(tracks, camera, R_prev, params)
    if initial is None:
        return VOResult.failure(
            "robust fit failed: no usable RANSAC sample (features too close together)",
            n_features=n_features,
            n_tracked=n_tracked,
        )
    state, inliers = initial
    reason = inlier_ratio_check(int(np.count_nonzero(inliers)), n_tracked, params)
    if reason:
        return VOResult.failure(
            reason, n_features=n_features, n_tracked=n_tracked, n_inliers=int(np.count_nonzero(inliers))
        )

    def residuals_of_all(state: Array) -> Array:
        return ground_reprojection_model(state, tracks, camera, R_prev)[0]

    fit, inliers, iterations = refit_with_inlier_gate(
        state,
        inliers,
        lambda start, mask: refine_planar_motion(start, tracks.subset(mask), camera, R_prev, params),
        residuals_of_all,
        max_threshold=params.ransac_threshold_px,
        median_factor=params.inlier_gate_median_factor,
        min_inliers=params.min_features,
    )
    n_inliers = int(np.count_nonzero(inliers))
    rms = residual_rms(fit.residuals)
    pose = planar_motion_to_pose(fit.state, R_prev, R_curr)
    reason = convergence_check(fit.converged, rms, params) or motion_check(pose, params)
    noise = within(residuals_of_all(fit.state), params.ransac_threshold_px)
    planar_cov = None if reason else fit_covariance(fit, params.min_pixel_sigma, noise)
    if planar_cov is None:
        return VOResult.failure(
            reason or DEGENERATE,
            n_features=n_features,
            n_tracked=n_tracked,
            n_inliers=n_inliers,
            rms_px=rms,
            iterations=iterations,
        )
    cov = mono_covariance(planar_cov, pose, R_prev, R_curr, params)
    return VOResult(
        ok=True,
        R=pose.R,
        t=pose.t,
        cov=cov,
        n_features=n_features,
        n_tracked=n_tracked,
        n_inliers=n_inliers,
        rms_px=rms,
        iterations=iterations,
    )
