"""Stereo visual odometry, MER-style: corners -> stereo 3-D points -> LK tracks -> robust 3D-2D pose fit.

One update (prev pair -> curr pair, rectified, right camera at +baseline along the left camera's x):

1. Shi-Tomasi corners in ``prev_left``; stereo match to ``prev_right`` along the row; triangulate.
2. Track the corners into ``curr_left`` with LK and a forward-backward check.
3. ``cv2.solvePnPRansac`` for an outlier-free initial pose, then Huber Levenberg-Marquardt on the inliers
   with each residual whitened by the depth uncertainty of its stereo point.
4. Checks (each failure returns ok=False with a reason): enough features at every stage, inlier ratio,
   convergence and residual RMS, plausible motion, and a 3D-3D check against the curr stereo pair.

Large steps (the seed's long range traverse: 0.5 m and 1-2 m between frames): with ``prior``, the
motion predicted by wheel odometry and IMU (as MER's VO uses it), step 2 starts each track where the
prediction projects its stereo point, and the per-frame limits of "plausible motion" scale with the
predicted step (``prior_step_factor``) instead of staying at MER's fixed 0.75 m / 18 deg.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

from components.visual_odometry.camera import Intrinsics, project, projection_jacobian, triangulate
from components.visual_odometry.checks import (
    DEGENERATE,
    convergence_check,
    inlier_ratio_check,
    motion_check,
    too_few_features,
)
from components.visual_odometry.features import Image8, Mask, Points, detect_features, stereo_match, track_points
from components.visual_odometry.geometry import Pose, rotation_angle, so3_exp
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

PRIOR_CANDIDATES = 2
"""With a predicted motion, corners detected per corner kept (the rest are predicted to leave the view)."""


@dataclass(frozen=True)
class Correspondences:
    """Stereo points of the previous frame, their disparities, and where they were seen in curr left.

    ``n_features`` counts the corners detected before stereo matching and tracking (for telemetry).
    """

    points_prev: Array
    disparity_prev: Array
    pixels_curr: Array
    n_features: int = 0

    def subset(self, mask: Mask) -> Correspondences:
        """The correspondences selected by a boolean mask."""
        return Correspondences(
            self.points_prev[mask], self.disparity_prev[mask], self.pixels_curr[mask], self.n_features
        )


def _skew_rows(v: Array) -> Array:
    out = np.zeros((len(v), 3, 3))
    out[:, 0, 1], out[:, 0, 2] = -v[:, 2], v[:, 1]
    out[:, 1, 0], out[:, 1, 2] = v[:, 2], -v[:, 0]
    out[:, 2, 0], out[:, 2, 1] = -v[:, 1], v[:, 0]
    return out


def depth_whitening(pose: Pose, data: Correspondences, camera: Intrinsics) -> Array:
    """Per point ``(I + q q^T)^(-1/2)`` ``[N, 2, 2]``, q the curr-image shift from one pixel of disparity error.

    Far points, whose stereo depth is uncertain, count less. The same noise level is assumed for
    tracking and disparity; the common scale is estimated from the residuals. Held fixed during one
    refinement so the least-squares model is exact and Gauss-Newton converges quadratically.
    """
    R, t = pose
    in_curr = (data.points_prev - t) @ R
    point_shift_per_pixel = -data.points_prev / data.disparity_prev[:, None]
    q = np.einsum("nij,nj->ni", projection_jacobian(in_curr, camera) @ R.T, point_shift_per_pixel)
    length_sq = np.sum(q**2, axis=1)
    unit = q / np.sqrt(np.maximum(length_sq, 1e-300))[:, None]
    shrink = 1.0 - 1.0 / np.sqrt(1.0 + length_sq)
    return np.eye(2)[None, :, :] - shrink[:, None, None] * unit[:, :, None] * unit[:, None, :]


def reprojection_model(pose: Pose, data: Correspondences, camera: Intrinsics, whitening: Array) -> tuple[Array, Array]:
    """Whitened reprojection residuals ``[N, 2]`` of the prev points in curr, and their Jacobian ``[N, 2, 6]``.

    Step order (dt, dr) with ``t <- t + dt`` and ``R <- R exp([dr]x)``, the order of the covariance contract.
    """
    R, t = pose
    in_curr = (data.points_prev - t) @ R
    jac_projection = projection_jacobian(in_curr, camera)
    raw = project(in_curr, camera) - data.pixels_curr
    jac_t = jac_projection @ (-R.T)
    jac_r = jac_projection @ _skew_rows(in_curr)
    residuals = np.einsum("nij,nj->ni", whitening, raw)
    jacobian = whitening @ np.concatenate([jac_t, jac_r], axis=2)
    return residuals, jacobian


def _retract(pose: Pose, step: Array) -> Pose:
    return Pose(pose.R @ so3_exp(step[3:]), pose.t + step[:3])


def refine_pose(initial: Pose, data: Correspondences, camera: Intrinsics, params: VOParams) -> FitOutcome[Pose]:
    """Huber Levenberg-Marquardt refinement of the motion on the given correspondences."""
    whitening = depth_whitening(initial, data, camera)
    return robust_least_squares(
        initial,
        lambda pose: reprojection_model(pose, data, camera, whitening),
        _retract,
        huber_threshold=params.huber_px,
        max_iterations=params.max_iterations,
        tolerance=params.convergence_tolerance,
    )


def ransac_initial_pose(data: Correspondences, camera: Intrinsics, params: VOParams) -> tuple[Pose, Mask] | None:
    """Outlier-robust initial motion and inlier mask from ``cv2.solvePnPRansac`` (OpenCV seeds it: repeatable)."""
    try:
        found, rvec, tvec, inliers = cv2.solvePnPRansac(
            data.points_prev,
            data.pixels_curr,
            camera.matrix(),
            None,
            iterationsCount=params.ransac_iterations,
            reprojectionError=params.ransac_threshold_px,
            confidence=params.ransac_confidence,
            flags=cv2.SOLVEPNP_AP3P,
        )
    except cv2.error:
        # OpenCV rejects some degenerate point sets (e.g. all points coincident): no consensus.
        return None
    if not found or inliers is None:
        return None
    R_curr_from_prev = so3_exp(np.asarray(rvec, dtype=np.float64).reshape(3))
    t_curr_from_prev = np.asarray(tvec, dtype=np.float64).reshape(3)
    mask = np.zeros(len(data.points_prev), bool)
    mask[np.asarray(inliers).reshape(-1)] = True
    return Pose(R_curr_from_prev.T, -(R_curr_from_prev.T @ t_curr_from_prev)), mask


def disparity_consistency(
    pose: Pose,
    data: Correspondences,
    curr_pair: tuple[Image8, Image8],
    camera: Intrinsics,
    baseline: float,
    params: VOParams,
) -> tuple[int, float]:
    """3D-3D check: median |predicted - measured| disparity of the fitted points in the curr stereo pair.

    Returns ``(number of points matched in the curr pair, median error in pixels)``.
    """
    measured, valid = stereo_match(curr_pair[0], curr_pair[1], data.pixels_curr.astype(np.float32), params)
    if not np.any(valid):
        return 0, float("nan")
    depth_in_curr = ((data.points_prev[valid] - pose.t) @ pose.R)[:, 2]
    predicted = camera.fx * baseline / depth_in_curr
    return int(np.count_nonzero(valid)), float(np.median(np.abs(predicted - measured[valid])))


def stereo_vo(
    prev_left: NDArray[np.generic],
    prev_right: NDArray[np.generic],
    curr_left: NDArray[np.generic],
    curr_right: NDArray[np.generic],
    *,
    fx: float,
    fy: float,
    cx: float,
    cy: float,
    baseline: float,
    params: VOParams | None = None,
    prior: tuple[NDArray[np.floating], NDArray[np.floating]] | None = None,
) -> VOResult:
    """Motion of a rectified stereo camera between two frames: ``X_prev = R @ X_curr + t``.

    Images: 2-D, one shape, uint8 / uint16 / float in [0, 1]. Returns ok=False with a reason for
    ordinary bad data; raises ValueError naming the argument for bad arguments. ``prior``: the
    predicted motion ``(R, t)`` in the same convention (e.g. a ``Pose`` from wheel odometry); it seeds
    the tracks and scales the per-frame limits to the predicted step (:func:`prediction_check`).
    None: as before, tracks start at the corners and the limits are ``max_translation_m`` and
    ``max_rotation_deg``.
    """
    images = {
        "prev_left": image_as_gray_u8(prev_left, "prev_left"),
        "prev_right": image_as_gray_u8(prev_right, "prev_right"),
        "curr_left": image_as_gray_u8(curr_left, "curr_left"),
        "curr_right": image_as_gray_u8(curr_right, "curr_right"),
    }
    same_shape(images)
    camera = Intrinsics(
        positive_scalar(fx, "fx"), positive_scalar(fy, "fy"), finite_scalar(cx, "cx"), finite_scalar(cy, "cy")
    )
    baseline_m = positive_scalar(baseline, "baseline")
    if params is None:
        params = VOParams()
    elif not isinstance(params, VOParams):
        raise ValueError(f"params: expected VOParams, got {type(params).__name__}")
    return _stereo_vo(images, camera, baseline_m, params, None if prior is None else checked_prior(prior))


def checked_prior(prior: object) -> Pose:
    """A predicted motion ``(R, t)``: a proper rotation and a finite 3-vector, else ValueError."""
    if not isinstance(prior, tuple) or len(prior) != 2:
        raise ValueError(f"prior: expected a (R, t) pair such as a Pose, got {type(prior).__name__}")
    R = rotation_matrix(prior[0], "prior.R")
    t = np.asarray(prior[1], dtype=np.float64)
    if t.shape != (3,) or not np.all(np.isfinite(t)):
        raise ValueError(f"prior.t: expected a finite 3-vector, got shape {t.shape}")
    return Pose(R, t)


def predicted_view(points_prev: Array, prior: Pose, camera: Intrinsics, shape: tuple[int, ...], border: int
                   ) -> tuple[Points, Mask]:
    """Where the predicted motion puts prev's stereo points in curr (clamped to the image), and whether
    each stays in view (in front of the camera, ``border`` px inside the image)."""
    in_curr = (points_prev - prior.t) @ prior.R
    ahead = in_curr[:, 2] > 1e-6
    pixels = project(np.where(ahead[:, None], in_curr, 1.0), camera)
    in_view = (ahead & (pixels[:, 0] >= border) & (pixels[:, 0] <= shape[1] - 1.0 - border)
               & (pixels[:, 1] >= border) & (pixels[:, 1] <= shape[0] - 1.0 - border))
    pixels[:, 0] = np.clip(pixels[:, 0], 0.0, shape[1] - 1.0)
    pixels[:, 1] = np.clip(pixels[:, 1], 0.0, shape[0] - 1.0)
    return np.ascontiguousarray(pixels, dtype=np.float32), np.asarray(in_view, dtype=np.bool_)


def prediction_check(pose: Pose, prior: Pose, params: VOParams) -> str:
    """'' if the fitted motion is within the per-frame limits scaled to the predicted step, else why not.

    Limits: translation ``max(max_translation_m, prior_step_factor * |t_predicted|)``, rotation
    ``max(max_rotation_deg, prior_step_factor * angle(R_predicted))``. The bound is on the measured motion,
    not on its disagreement with the prediction: wheel slip (up to a stuck rover) is what VO must
    measure, and the localisation filter's gate judges the agreement with its own covariance.
    """
    limit_m = max(params.max_translation_m, params.prior_step_factor * float(np.linalg.norm(prior.t)))
    translation = float(np.linalg.norm(pose.t))
    if translation > limit_m:
        return (f"implausible motion: translation {translation:.3f} m > {limit_m:.3f} m "
                f"(the predicted step x {params.prior_step_factor:g}, at least {params.max_translation_m} m)")
    limit_deg = max(params.max_rotation_deg, params.prior_step_factor * float(np.degrees(rotation_angle(prior.R))))
    rotation = float(np.degrees(rotation_angle(pose.R)))
    if rotation > limit_deg:
        return (f"implausible motion: rotation {rotation:.2f} deg > {limit_deg:.2f} deg "
                f"(the predicted turn x {params.prior_step_factor:g}, at least {params.max_rotation_deg} deg)")
    return ""


def _stereo_correspondences(
    images: dict[str, Image8], camera: Intrinsics, baseline: float, params: VOParams, prior: Pose | None
) -> Correspondences | VOResult:
    """Steps 1-2: stereo points of prev and their tracks in curr, or the failed result saying where it stopped.

    With a prediction, ``PRIOR_CANDIDATES`` times more corners are detected and the strongest
    ``max_features`` of those predicted to stay in view are kept: on a 1-2 m step much of the near
    ground leaves the picture, and corners there cannot be tracked.
    """
    budget = params.max_features if prior is None else PRIOR_CANDIDATES * params.max_features
    corners = detect_features(images["prev_left"], dataclasses.replace(params, max_features=budget))
    n_features = len(corners)
    if n_features < params.min_features:
        return VOResult.failure(too_few_features(n_features, "detected", params), n_features=n_features)
    disparity, matched = stereo_match(images["prev_left"], images["prev_right"], corners, params)
    n_matched = int(np.count_nonzero(matched))
    if n_matched < params.min_features:
        return VOResult.failure(too_few_features(n_matched, "stereo matched", params), n_features=n_features)
    pixels_prev, disparity = corners[matched], disparity[matched]
    points = triangulate(pixels_prev, disparity, camera, baseline)
    guess = None
    if prior is not None:
        guess, in_view = predicted_view(points, prior, camera, images["curr_left"].shape, params.border_px)
        keep = np.flatnonzero(in_view)[:params.max_features]
        if len(keep) < params.min_features:
            return VOResult.failure(too_few_features(len(keep), "predicted in view", params), n_features=n_features)
        pixels_prev, disparity, points, guess = pixels_prev[keep], disparity[keep], points[keep], guess[keep]
    tracked, ok_track = track_points(images["prev_left"], images["curr_left"], pixels_prev, params, guess)
    n_tracked = int(np.count_nonzero(ok_track))
    if n_tracked < params.min_features:
        reason = too_few_features(n_tracked, "tracked", params)
        return VOResult.failure(reason, n_features=n_features, n_tracked=n_tracked)
    return Correspondences(points[ok_track], disparity[ok_track], tracked[ok_track].astype(np.float64), n_features)


def _stereo_vo(images: dict[str, Image8], camera: Intrinsics, baseline: float, params: VOParams,
               prior: Pose | None) -> VOResult:
    data = _stereo_correspondences(images, camera, baseline, params, prior)
    if isinstance(data, VOResult):
        return data
    n_features, n_tracked = data.n_features, len(data.points_prev)
    initial = ransac_initial_pose(data, camera, params)
    if initial is None:
        return VOResult.failure(
            "robust fit failed: RANSAC found no consensus pose", n_features=n_features, n_tracked=n_tracked
        )
    pose, inliers = initial
    reason = inlier_ratio_check(int(np.count_nonzero(inliers)), n_tracked, params)
    if reason:
        return VOResult.failure(
            reason, n_features=n_features, n_tracked=n_tracked, n_inliers=int(np.count_nonzero(inliers))
        )

    def residuals_of_all(state: Pose) -> Array:
        return reprojection_model(state, data, camera, depth_whitening(state, data, camera))[0]

    fit, inliers, iterations = refit_with_inlier_gate(
        pose,
        inliers,
        lambda state, mask: refine_pose(state, data.subset(mask), camera, params),
        residuals_of_all,
        max_threshold=params.ransac_threshold_px,
        median_factor=params.inlier_gate_median_factor,
        min_inliers=params.min_features,
    )
    n_inliers = int(np.count_nonzero(inliers))
    rms = residual_rms(fit.residuals)
    plausible = motion_check(fit.state, params) if prior is None else prediction_check(fit.state, prior, params)
    reason = convergence_check(fit.converged, rms, params) or plausible
    if not reason and params.check_3d3d:
        n_checked, error = disparity_consistency(
            fit.state, data.subset(inliers), (images["curr_left"], images["curr_right"]), camera, baseline, params
        )
        if n_checked >= params.min_features and error > params.max_disparity_error_px:
            reason = f"3D-3D check failed: median disparity error {error:.2f} px > {params.max_disparity_error_px} px"
    noise = within(residuals_of_all(fit.state), params.ransac_threshold_px)
    cov = None if reason else fit_covariance(fit, params.min_pixel_sigma, noise)
    if cov is None:
        return VOResult.failure(
            reason or DEGENERATE,
            n_features=n_features,
            n_tracked=n_tracked,
            n_inliers=n_inliers,
            rms_px=rms,
            iterations=iterations,
        )
    return VOResult(
        ok=True,
        R=fit.state.R,
        t=fit.state.t,
        cov=cov,
        n_features=n_features,
        n_tracked=n_tracked,
        n_inliers=n_inliers,
        rms_px=rms,
        iterations=iterations,
    )
