"""Monocular ground-plane visual odometry: the optical-flow-only fallback when stereo is lost.

With the camera height known and its attitude from the IMU, a pixel below the horizon back-projects to a
point on the ground. Features tracked from prev to curr are related by the homography the ground plane
induces between the two views, which depends on the camera motion (x, y, z, yaw of the gravity- or
wheel-levelled frame; the tilt comes from the IMU) and on the plane. The plane passes through the point
``camera_height`` below the prev camera (the wheel contacts), but its slope ahead is estimated with the
motion: ground that tilts ahead of the rover would otherwise bias the heading and scale.

The fit: a 2-point RANSAC over flat-ground planar motions (tx, tz, yaw) picks the inliers; a first
Huber Levenberg-Marquardt pass on the flat plane (slopes and vertical motion pinned) refines them and
measures the pixel noise; the second refines (tx, ty, tz, yaw, slope_x, slope_z) on reprojection error
in the prev image, with Gaussian priors on the vertical motion and the slopes (unobservable when the
camera only turns), and re-gates all tracks. The vertical motion matters: over bumps the mast swings,
and a camera moving 2-4 cm off the plane in a step, unmodelled, made the worst errors of the flat fit.

Real ground is not a plane: relief moves each track along its epipolar line (its depth is wrong), not
across it. So each track's residual covariance is ``sigma_px^2 I + sigma_g^2 j j^T``, with ``j`` its pixel
shift per metre of ground height and ``sigma_g`` growing with distance (``mono_ground_sigma_m`` +
``mono_ground_sigma_per_m`` * distance), and residuals are whitened by it. The heading then rests on the
epipolar geometry of all tracks, which holds whatever the relief, and the scale mostly on the ground
near the rover. The relief is spatially correlated, so ``sigma_g`` is set (on rendered drives) well above
the ground's actual roughness to discount it. Rocks are relief the whitening would accept, so a track
whose implied ground lies more than ``mono_max_relief_m`` (plus 3 sigma of its pixel noise) off the
fitted plane is rejected as an outlier. The covariance includes the relief; on the rendered drives of
bench/bench_vo_drive.py it was still 1.4-1.8 x too small in sigma (tracking and relief errors correlate
between nearby tracks), so the fitted part is inflated by ``mono_covariance_inflation`` (variance).

On truly flat ground with large rocks this model is less precise than the flat fit it replaced (a few
mm instead of tenths of a mm per 20 cm step on the synthetic rocky scene), and says so in its covariance;
on rolling terrain its heading no longer drifts with the slope of the ground ahead.

Levelled frame: y axis along the plane normal (down), x and z along the plane; for a level camera over
level ground it equals the camera frame. ``R_level_from_cam`` maps camera-frame vectors into it; the
levelled frames of prev and curr may differ in yaw (the fit measures the yaw change), not in tilt.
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
_MIN_VIEW_COSINE = 1e-6
_MIN_SAMPLE_SEPARATION_M = 0.05
_RANSAC_BATCH = 25
_REGION_STRIDE = 4
_N_STATE = 6
"""Fitted state: tx, ty, tz (camera motion in the prev levelled frame), yaw, slope_x, slope_z."""
_CONVERGED_SIGMA_FRACTION = 0.01
"""The refinement stops once a step moves the residuals by less than this fraction of the pixel noise."""
_PINNED = 1e-6
_RELIEF_GATE_SIGMAS = 3.0
"""Prior sigma (m, or slope) that holds a parameter at zero: the flat-ground first pass."""


@dataclass(frozen=True)
class GroundTracks:
    """Tracked features: prev pixels, and their flat-ground points in the prev and curr levelled frames.

    The flat-ground points (on ``y = height``) seed the RANSAC; the sloped model only uses the direction
    of ``ground_curr`` (the curr ray).
    """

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


def motion_to_pose(state: Array, R_level_from_cam_prev: Array, R_level_from_cam_curr: Array) -> Pose:
    """Camera motion ``X_prev = R X_curr + t`` from the fitted state (tx, ty, tz, yaw, ...)."""
    tx, ty, tz, yaw = state[:4]
    R = R_level_from_cam_prev.T @ rotation_about_y(yaw) @ R_level_from_cam_curr
    return Pose(R, R_level_from_cam_prev.T @ np.array([tx, ty, tz]))


def sloped_ground_model(
    state: Array, tracks: GroundTracks, camera: Intrinsics, R_level_from_cam_prev: Array, height: float
) -> tuple[Array, Array, Array]:
    """The sloped-ground two-view model: residuals ``[N, 2]`` (pixels in prev), their Jacobian
    ``[N, 2, 6]``, and each track's pixel shift per metre of ground height there ``[N, 2]``.

    State (tx, ty, tz, yaw, slope_x, slope_z): the curr camera moved by t = (tx, ty, tz) and yawed in
    the prev levelled frame, over the plane ``y = height + slope_x x + slope_z z`` (normal n). A curr ray
    ``r`` (direction of ``tracks.ground_curr``, yawed into the prev orientation) meets the plane at
    ``t + r / rho``, seen from prev along ``r + rho t``, with inverse depth ``rho = (n . r) / (height -
    n . t)``: the plane-induced homography. In this form a ray towards the horizon (rho -> 0) stays
    smooth, so the fit may settle on a slope that puts a distant track at infinity. A point behind the
    prev camera gets an infinite residual (so the fit cannot step there).
    """
    tx, ty, tz, yaw, slope_x, slope_z = state
    normal = np.array([-slope_x, 1.0, -slope_z])
    shift = np.array([tx, ty, tz])
    clearance = height - float(normal @ shift)
    rays = tracks.ground_curr @ rotation_about_y(yaw).T
    # d(R_y(yaw) r)/d yaw = e_y x (R_y(yaw) r) = (z, 0, -x) of the rotated ray.
    d_rays = np.stack([rays[:, 2], np.zeros(len(rays)), -rays[:, 0]], axis=1)
    rho = (rays @ normal) / clearance
    in_prev_cam = (rays + rho[:, None] * shift) @ R_level_from_cam_prev
    visible = (in_prev_cam[:, 2] > _MIN_VIEW_COSINE * np.linalg.norm(in_prev_cam, axis=1)) & (clearance > 0.0)
    safe = np.where(visible[:, None], in_prev_cam, np.array([0.0, 0.0, 1.0]))
    residuals = project(safe, camera) - tracks.pixels_prev
    residuals[~visible] = np.inf
    d_rho = np.stack(
        [
            -rho * slope_x / clearance,
            rho / clearance,
            -rho * slope_z / clearance,
            (d_rays @ normal) / clearance,
            -(rays[:, 0] + rho * tx) / clearance,
            -(rays[:, 2] + rho * tz) / clearance,
        ],
        axis=1,
    )
    d_seen = shift[None, :, None] * d_rho[:, None, :]
    for axis in range(3):
        d_seen[:, axis, axis] += rho
    d_seen[:, :, 3] += d_rays
    to_pixels = projection_jacobian(safe, camera) @ R_level_from_cam_prev.T
    jacobian = to_pixels @ d_seen
    jacobian[~visible] = 0.0
    d_height = (to_pixels @ (-(rho / clearance)[:, None] * shift)[:, :, None])[:, :, 0]
    d_height[~visible] = 0.0
    return residuals, jacobian, d_height


def ground_whitening(d_height: Array, pixel_sigma: float, ground_sigma: Array | float) -> Array:
    """Per-track 2x2 maps ``[N, 2, 2]`` that whiten residuals for the ground's unmodelled relief.

    A track's residual covariance is ``pixel_sigma^2 I + ground_sigma^2 j j^T``, j its pixel shift per
    metre of ground height (``d_height``): relief moves the point along its epipolar line. The map scales
    the residual's component along j by ``1 / sqrt(1 + ground_sigma^2 |j|^2 / pixel_sigma^2)`` and keeps
    the rest, so residuals stay in pixels of noise ``pixel_sigma``.
    """
    length_sq = np.sum(d_height**2, axis=1)
    direction = d_height / np.sqrt(np.maximum(length_sq, 1e-300))[:, None]
    across = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
    along_factor = 1.0 / np.sqrt(1.0 + np.square(ground_sigma) * length_sq / pixel_sigma**2)
    along = along_factor[:, None, None] * direction[:, :, None] * direction[:, None, :]
    return np.asarray(along + across[:, :, None] * across[:, None, :], dtype=np.float64)


def whitened_ground_model(
    state: Array,
    tracks: GroundTracks,
    camera: Intrinsics,
    R_level_from_cam_prev: Array,
    height: float,
    whitening: Array,
) -> tuple[Array, Array]:
    """``sloped_ground_model`` residuals and Jacobian mapped by the per-track ``whitening`` (inf stays inf)."""
    residuals, jacobian, _ = sloped_ground_model(state, tracks, camera, R_level_from_cam_prev, height)
    visible = np.all(np.isfinite(residuals), axis=1)
    whitened = np.full_like(residuals, np.inf)
    whitened[visible] = np.einsum("nij,nj->ni", whitening[visible], residuals[visible])
    return whitened, whitening @ jacobian


def prior_sigmas(params: VOParams, *, pinned: bool = False) -> Array:
    """Prior sigma of each state (inf: none): vertical motion and the two slopes, all zero-mean.

    ``pinned``: so tight that the fit is the flat-ground planar motion (tx, tz, yaw).
    """
    inf = np.inf
    vertical, slope = (_PINNED, _PINNED) if pinned else (params.mono_vertical_sigma_m, params.mono_slope_sigma)
    return np.array([inf, vertical, inf, inf, slope, slope])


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
    """Squared reprojection errors ``[M, N]`` in prev of every track under every flat-ground planar motion
    (tx, tz, yaw); inf where a point lands behind the camera."""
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
    """2-point MSAC over flat-ground planar motions (tx, tz, yaw), scored by reprojection error in prev.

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


def pixel_sigma(squared_errors: Array, floor: float) -> float:
    """Robust per-coordinate pixel noise from squared 2-D residual lengths (Rayleigh median), floored."""
    if len(squared_errors) == 0:
        return floor
    return max(float(np.sqrt(np.median(squared_errors) / (2.0 * np.log(2.0)))), floor)


@dataclass(frozen=True)
class GroundNoise:
    """Noise model of one frame pair: pixel sigma, ground relief sigma per track (m, for the whitening),
    state prior sigmas, and the relief bound per track (m) beyond which a track is a rock."""

    pixel_sigma: float
    relief_sigma: Array
    prior_sigma: Array
    relief_bound: Array

    def subset(self, mask: Mask) -> GroundNoise:
        """The noise model of the tracks selected by a boolean mask."""
        return GroundNoise(self.pixel_sigma, self.relief_sigma[mask], self.prior_sigma, self.relief_bound[mask])


def refine_sloped_motion(
    initial: Array,
    tracks: GroundTracks,
    camera: Intrinsics,
    R_level_from_cam_prev: Array,
    height: float,
    noise: GroundNoise,
    params: VOParams,
) -> FitOutcome[Array]:
    """Huber Levenberg-Marquardt refinement of (tx, ty, tz, yaw, slope_x, slope_z) on the given tracks.

    The relief whitening is taken at ``initial`` and held, so the cost is one fixed function; the priors
    enter in pixel units (``pixel_sigma / prior_sigma``).
    """
    d_height = sloped_ground_model(initial, tracks, camera, R_level_from_cam_prev, height)[2]
    whitening = ground_whitening(d_height, noise.pixel_sigma, noise.relief_sigma)
    prior_weight = np.diag(noise.pixel_sigma / noise.prior_sigma)
    return robust_least_squares(
        initial,
        lambda state: whitened_ground_model(state, tracks, camera, R_level_from_cam_prev, height, whitening),
        lambda state, step: state + step,
        huber_threshold=params.huber_px,
        max_iterations=params.max_iterations,
        tolerance=params.convergence_tolerance,
        prior=lambda state: (prior_weight @ state, prior_weight),
        information_tolerance=(_CONVERGED_SIGMA_FRACTION * noise.pixel_sigma) ** 2,
    )


def whitened_residuals(
    state: Array,
    tracks: GroundTracks,
    camera: Intrinsics,
    R_level_from_cam_prev: Array,
    height: float,
    noise: GroundNoise,
) -> Array:
    """Residuals ``[N, 2]`` of all tracks whitened for the relief, with the whitening taken at ``state``;
    infinite for tracks that imply ground further off the plane than ``noise.relief_bound`` (rocks)."""
    raw, _, d_height = sloped_ground_model(state, tracks, camera, R_level_from_cam_prev, height)
    whitening = ground_whitening(d_height, noise.pixel_sigma, noise.relief_sigma)
    whitened = whitened_ground_model(state, tracks, camera, R_level_from_cam_prev, height, whitening)[0]
    length_sq = np.maximum(np.sum(d_height**2, axis=1), 1e-300)
    with np.errstate(invalid="ignore"):
        offset = -np.sum(raw * d_height, axis=1) / length_sq
    allowance = noise.relief_bound + _RELIEF_GATE_SIGMAS * noise.pixel_sigma / np.sqrt(length_sq)
    whitened[~(np.abs(offset) <= allowance)] = np.inf
    return whitened


def fit_ground_motion(
    initial: Array,
    inliers: Mask,
    tracks: GroundTracks,
    camera: Intrinsics,
    R_level_from_cam_prev: Array,
    height: float,
    noise: GroundNoise,
    params: VOParams,
) -> tuple[FitOutcome[Array], Mask, int]:
    """Refine on ``inliers``, then re-gate all tracks on their whitened residuals and refit (see
    ``refit_with_inlier_gate``). Returns (fit, inlier mask, iterations)."""
    return refit_with_inlier_gate(
        initial,
        inliers,
        lambda start, mask: refine_sloped_motion(
            start, tracks.subset(mask), camera, R_level_from_cam_prev, height, noise.subset(mask), params
        ),
        lambda state: whitened_residuals(state, tracks, camera, R_level_from_cam_prev, height, noise),
        max_threshold=params.ransac_threshold_px,
        median_factor=params.inlier_gate_median_factor,
        min_inliers=params.min_features,
    )


def mono_covariance(
    motion_cov: Array, pose: Pose, R_level_from_cam_prev: Array, R_level_from_cam_curr: Array, params: VOParams
) -> Array:
    """6x6 covariance of (t, dr) from the fitted (tx, ty, tz, yaw) plus what the fit cannot see.

    The fitted part is inflated by ``mono_covariance_inflation`` (variance factor: correlated tracking
    and relief errors between nearby tracks, measured on rendered drives). Added from priors: the camera
    height scale error (``mono_height_sigma_fraction``, scales t) and the relative tilt error of the IMU
    attitudes (``mono_attitude_sigma_rad`` about both horizontal axes).
    """
    ex, ey, ez = np.eye(3)
    to_t = R_level_from_cam_prev.T
    to_r = R_level_from_cam_curr.T
    A = np.zeros((6, 4))
    A[:3, :3] = to_t
    A[3:, 3] = to_r @ ey
    cov = params.mono_covariance_inflation * (A @ motion_cov @ A.T)
    scale = np.concatenate([pose.t, np.zeros(3)])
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
    """Motion of one camera over the ground, ``X_prev = R @ X_curr + t`` (same result as ``stereo_vo``).

    ``camera_height``: metres above the ground plane under the prev camera; ``R_level_from_cam_*``: camera
    attitude relative to a levelled frame (y down along the plane normal), e.g. from the IMU. The slope of
    the ground ahead is estimated. Returns ok=False with a reason for ordinary bad data; raises
    ValueError naming the argument for bad arguments.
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
    flat_motion, ransac_inliers = initial
    n_ransac = int(np.count_nonzero(ransac_inliers))
    if n_ransac < params.min_features:
        return VOResult.failure(
            too_few_features(n_ransac, "RANSAC inliers", params),
            n_features=n_features,
            n_tracked=n_tracked,
            n_inliers=n_ransac,
        )
    flat_errors = _squared_errors(flat_motion[None], tracks, camera, R_prev)[0, ransac_inliers]
    tx, tz, yaw = flat_motion
    flat_noise = GroundNoise(
        pixel_sigma(flat_errors, params.min_pixel_sigma),
        np.zeros(n_tracked),
        prior_sigmas(params, pinned=True),
        np.full(n_tracked, np.inf),
    )
    flat_fit, flat_inliers, flat_iterations = fit_ground_motion(
        np.array([tx, 0.0, tz, yaw, 0.0, 0.0]), ransac_inliers, tracks, camera, R_prev, height, flat_noise, params
    )
    distance = np.hypot(tracks.ground_prev[:, 0], tracks.ground_prev[:, 2])
    noise = GroundNoise(
        pixel_sigma(np.sum(flat_fit.residuals**2, axis=1), params.min_pixel_sigma),
        params.mono_ground_sigma_m + params.mono_ground_sigma_per_m * distance,
        prior_sigmas(params),
        np.full(n_tracked, params.mono_max_relief_m),
    )
    fit, inliers, iterations = fit_ground_motion(
        flat_fit.state, flat_inliers, tracks, camera, R_prev, height, noise, params
    )
    iterations += flat_iterations
    n_inliers = int(np.count_nonzero(inliers))
    rms = residual_rms(fit.residuals)
    pose = motion_to_pose(fit.state, R_prev, R_curr)
    reason = (
        inlier_ratio_check(n_inliers, n_tracked, params)
        or convergence_check(fit.converged, rms, params)
        or motion_check(pose, params)
    )
    full_cov = None
    if not reason:
        all_residuals = whitened_residuals(fit.state, tracks, camera, R_prev, height, noise)
        noise_residuals = within(all_residuals, params.ransac_threshold_px)
        prior_information = np.diag(1.0 / noise.prior_sigma**2)
        full_cov = fit_covariance(fit, params.min_pixel_sigma, noise_residuals, prior_information)
    if full_cov is None:
        return VOResult.failure(
            reason or DEGENERATE,
            n_features=n_features,
            n_tracked=n_tracked,
            n_inliers=n_inliers,
            rms_px=rms,
            iterations=iterations,
        )
    cov = mono_covariance(full_cov[:4, :4], pose, R_prev, R_curr, params)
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
