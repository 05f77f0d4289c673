"""Sparse pyramidal Lucas-Kanade tracking of chosen points, with a forward-backward consistency check.

The engine is OpenCV's ``calcOpticalFlowPyrLK`` (Bouguet's pyramidal LK: eq. (4) of the seed paper
solved iteratively in a window around each point). A point is kept only if tracking it back from
``curr`` to ``prev`` lands within ``fb_threshold`` px of where it started: this rejects points lost
to occlusion, repeated texture or the aperture problem, which a one-way tracker reports as success.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from components.optical_flow.validation import BoolMask, check_image_pair, check_points, to_uint8

Points = npt.NDArray[np.float32]


def _check_window(window: int) -> None:
    if isinstance(window, bool) or not isinstance(window, int) or window < 3 or window % 2 == 0:
        raise ValueError(f"window: must be an odd integer >= 3, got {window!r}")


def _inside(points: Points, height: int, width: int) -> BoolMask:
    x, y = points[:, 0], points[:, 1]
    inside: BoolMask = (x >= 0) & (x <= width - 1) & (y >= 0) & (y <= height - 1)
    return inside


def sparse_lk(
    prev: np.ndarray,
    curr: np.ndarray,
    points: np.ndarray,
    *,
    window: int = 21,
    levels: int = 3,
    max_iterations: int = 30,
    epsilon: float = 0.01,
    min_eigen: float = 1e-4,
    fb_threshold: float = 0.5,
) -> tuple[Points, BoolMask]:
    """Track ``points`` (float [N, 2] of (x, y) in ``prev``) into ``curr``.

    Images: 2-D grayscale, uint8 or float in [0, 1] (converted to uint8 for OpenCV), same shape.
    Returns ``points_in_curr`` float32 [N, 2] and ``status`` bool [N]: True where the point was found
    (OpenCV's status and its ``min_eigen`` texture test), both ends lie inside the image and the
    forward-backward error is <= ``fb_threshold`` px. Positions where status is False are not
    meaningful. ``window`` is the odd side of the square search window at each of ``levels`` + 1
    pyramid levels; iteration stops after ``max_iterations`` or a step below ``epsilon`` px.
    """
    prev, curr = check_image_pair(prev, curr)
    start = check_points("points", points)
    _check_window(window)
    if isinstance(levels, bool) or not isinstance(levels, int) or levels < 0:
        raise ValueError(f"levels: must be an integer >= 0, got {levels!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise ValueError(f"max_iterations: must be an integer >= 1, got {max_iterations!r}")
    for name, value in (("epsilon", epsilon), ("min_eigen", min_eigen), ("fb_threshold", fb_threshold)):
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    if len(start) == 0:
        return np.empty((0, 2), np.float32), np.empty(0, np.bool_)

    height, width = prev.shape
    win = (window, window)
    prev_u8, curr_u8 = to_uint8(prev), to_uint8(curr)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iterations, epsilon)
    forward, found, _ = cv2.calcOpticalFlowPyrLK(prev_u8, curr_u8, start.reshape(-1, 1, 2), None, winSize=win,
                                                 maxLevel=levels, criteria=criteria, minEigThreshold=min_eigen)
    backward, found_back, _ = cv2.calcOpticalFlowPyrLK(curr_u8, prev_u8, forward, None, winSize=win,
                                                       maxLevel=levels, criteria=criteria,
                                                       minEigThreshold=min_eigen)
    tracked = forward.reshape(-1, 2).astype(np.float32)
    returned = backward.reshape(-1, 2)
    fb_error = np.linalg.norm(returned - start, axis=1)
    status: BoolMask = (
        (found.ravel() == 1) & (found_back.ravel() == 1) & (fb_error <= fb_threshold)
        & _inside(start, height, width) & _inside(tracked, height, width)
    )
    return tracked, status
