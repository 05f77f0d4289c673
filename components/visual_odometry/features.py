"""Feature selection, Lucas-Kanade tracking with a forward-backward check, rectified stereo matching.

``track_points`` is the only place that calls the tracker, so it can move to
``components.optical_flow.sparse_lk`` (same signature and meaning) without touching the VO pipelines.
"""

from __future__ import annotations

import cv2
import numpy as np
from numpy.typing import NDArray

from components.visual_odometry.result import VOParams

Points = NDArray[np.float32]
Mask = NDArray[np.bool_]
Image8 = NDArray[np.uint8]
Array = NDArray[np.float64]


def detect_features(image: Image8, params: VOParams, region: Mask | None = None) -> Points:
    """Shi-Tomasi corners ``[N, 2]`` (x, y) with an absolute texture floor, away from the border.

    The absolute floor on the smallest structure-tensor eigenvalue (intensities scaled to [0, 1]) keeps
    a textureless or noise-only image from yielding corners that goodFeaturesToTrack, whose quality
    threshold is relative to the strongest corner, would otherwise still return.
    """
    strength = cv2.cornerMinEigenVal(image, blockSize=3, ksize=3)
    allowed = strength >= params.min_corner_eigenvalue
    b = params.border_px
    allowed[:b, :] = False
    allowed[:, :b] = False
    if b > 0:
        allowed[-b:, :] = False
        allowed[:, -b:] = False
    if region is not None:
        allowed &= region
    if not np.any(allowed):
        return np.empty((0, 2), np.float32)
    corners = cv2.goodFeaturesToTrack(
        image,
        maxCorners=params.max_features,
        qualityLevel=params.corner_quality,
        minDistance=params.min_corner_distance_px,
        mask=allowed.astype(np.uint8),
        blockSize=3,
    )
    if corners is None:
        return np.empty((0, 2), np.float32)
    return np.ascontiguousarray(corners.reshape(-1, 2), dtype=np.float32)


def _lk(prev: Image8, curr: Image8, points: Points, params: VOParams, guess: Points | None = None
        ) -> tuple[Points, Mask]:
    window = (params.lk_window_px, params.lk_window_px)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, params.lk_max_iterations, params.lk_epsilon)
    initial = None if guess is None else np.array(guess, dtype=np.float32).reshape(-1, 1, 2)
    moved, status, _ = cv2.calcOpticalFlowPyrLK(
        prev,
        curr,
        points.reshape(-1, 1, 2),
        initial,
        winSize=window,
        maxLevel=params.lk_pyramid_levels,
        criteria=criteria,
        flags=0 if guess is None else cv2.OPTFLOW_USE_INITIAL_FLOW,
    )
    return np.asarray(moved, dtype=np.float32).reshape(-1, 2), np.asarray(status).reshape(-1).astype(bool)


def track_points(prev: Image8, curr: Image8, points: Points, params: VOParams, guess: Points | None = None
                 ) -> tuple[Points, Mask]:
    """Track ``points`` from ``prev`` to ``curr``: pyramidal LK, kept only where tracking back returns home.

    Returns ``(points_in_curr [N, 2], status [N])``; a point is valid when both directions converged, the
    forward-backward distance is within ``forward_backward_max_px`` and it lands inside the image.
    ``guess`` ``[N, 2]``: predicted positions in ``curr`` (from a predicted motion) where the search
    starts, so steps larger than the pyramid reaches can be tracked; tracking back then starts from the
    tracked positions moved back by the predicted displacement.
    """
    if len(points) == 0:
        return np.empty((0, 2), np.float32), np.zeros(0, bool)
    forward, ok_forward = _lk(prev, curr, points, params, guess)
    back_guess = None if guess is None else forward - (guess - points)
    backward, ok_backward = _lk(curr, prev, forward, params, back_guess)
    round_trip = np.linalg.norm(backward - points, axis=1)
    height, width = curr.shape
    inside = (
        (forward[:, 0] >= 0.0)
        & (forward[:, 0] <= width - 1.0)
        & (forward[:, 1] >= 0.0)
        & (forward[:, 1] <= height - 1.0)
    )
    status = ok_forward & ok_backward & (round_trip <= params.forward_backward_max_px) & inside
    return forward, status


def stereo_match(left: Image8, right: Image8, points: Points, params: VOParams) -> tuple[Array, Mask]:
    """Disparity ``u_left - u_right`` of each left point in a rectified pair, and whether it is trusted.

    LK searches in 2-D; a match counts only if it stays on the epipolar line (same row within
    ``epipolar_tolerance_px``) and its disparity is at least ``min_disparity_px`` (not at infinity).
    """
    matched, status = track_points(left, right, points, params)
    disparity = (points[:, 0] - matched[:, 0]).astype(np.float64)
    on_row = np.abs(matched[:, 1] - points[:, 1]) <= params.epipolar_tolerance_px
    return disparity, status & on_row & (disparity >= params.min_disparity_px)
