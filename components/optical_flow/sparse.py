"""Sparse pyramidal Lucas-Kanade tracking of chosen points, with a forward-backward consistency check.

The engine is OpenCV's ``calcOpticalFlowPyrLK`` (Bouguet's pyramidal LK: eq. (4) of the seed paper
solved iteratively in a window around each point). A point is kept only if tracking it back from
``curr`` to ``prev`` lands within ``fb_threshold`` px of where it started: this rejects points lost
to occlusion, repeated texture or the aperture problem, which a one-way tracker reports as success.

Large motions: the pyramid is as deep as keeps its coarsest level >= 16 px (at least 3 levels above
full resolution, as before), so a 1024 px frame reaches about 150 px; ``prior`` (predicted positions in
``curr``, e.g. from odometry) starts the search there instead of at the points themselves.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import numpy.typing as npt

from components.optical_flow.validation import BoolMask, check_image_pair, check_points, to_uint8

Points = npt.NDArray[np.float32]

_MIN_LEVEL_SIDE = 16
_MIN_AUTO_LEVELS = 3


def auto_levels(height: int, width: int) -> int:
    """Pyramid levels above full resolution: as many as keep the coarsest side >= 16 px, at least 3."""
    levels, side = 0, min(height, width)
    while side // 2 >= _MIN_LEVEL_SIDE:
        side //= 2
        levels += 1
    return max(_MIN_AUTO_LEVELS, levels)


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
    levels: int | None = None,
    max_iterations: int = 30,
    epsilon: float = 0.01,
    min_eigen: float = 1e-4,
    fb_threshold: float = 0.5,
    prior: np.ndarray | None = None,
) -> tuple[Points, BoolMask]:
    """Track ``points`` (float [N, 2] of (x, y) in ``prev``) into ``curr``.

    Images: 2-D grayscale, uint8 or float in [0, 1] (converted to uint8 for OpenCV), same shape.
    Returns ``points_in_curr`` float32 [N, 2] and ``status`` bool [N]: True where the point was found
    (OpenCV's status and its ``min_eigen`` texture test), both ends lie inside the image and the
    forward-backward error is <= ``fb_threshold`` px. Positions where status is False are not
    meaningful. ``window`` is the odd side of the square search window at each of ``levels`` + 1
    pyramid levels (None: ``auto_levels``, which was 3 before large motions were supported); iteration
    stops after ``max_iterations`` or a step below ``epsilon`` px. ``prior`` float [N, 2]: predicted
    positions in ``curr`` to start from (None: the points themselves); tracking back starts from the
    tracked positions moved back by the predicted displacement.
    """
    prev, curr = check_image_pair(prev, curr)
    start = check_points("points", points)
    _check_window(window)
    if levels is not None and (isinstance(levels, bool) or not isinstance(levels, int) or levels < 0):
        raise ValueError(f"levels: must be an integer >= 0 or None, got {levels!r}")
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, int) or max_iterations < 1:
        raise ValueError(f"max_iterations: must be an integer >= 1, got {max_iterations!r}")
    for name, value in (("epsilon", epsilon), ("min_eigen", min_eigen), ("fb_threshold", fb_threshold)):
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    guess = None if prior is None else check_points("prior", prior)
    if guess is not None and guess.shape != start.shape:
        raise ValueError(f"prior: shape {guess.shape} does not match points shape {start.shape}")
    if len(start) == 0:
        return np.empty((0, 2), np.float32), np.empty(0, np.bool_)

    height, width = prev.shape
    depth = auto_levels(height, width) if levels is None else levels
    prev_u8, curr_u8 = to_uint8(prev), to_uint8(curr)
    track = _Tracker(window, depth, (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, max_iterations, epsilon),
                     min_eigen)
    forward, found = track(prev_u8, curr_u8, start, guess)
    backward_guess = None if guess is None else forward - (guess - start)
    backward, found_back = track(curr_u8, prev_u8, forward, backward_guess)
    tracked = forward
    returned = backward
    fb_error = np.linalg.norm(returned - start, axis=1)
    status: BoolMask = (
        found & found_back & (fb_error <= fb_threshold)
        & _inside(start, height, width) & _inside(tracked, height, width)
    )
    return tracked, status


class _Tracker:
    """One configuration of OpenCV's pyramidal LK, optionally started from guessed positions."""

    def __init__(self, window: int, levels: int, criteria: tuple[int, int, float], min_eigen: float) -> None:
        self.window, self.levels, self.criteria, self.min_eigen = window, levels, criteria, min_eigen

    def __call__(self, prev: np.ndarray, curr: np.ndarray, points: Points, guess: Points | None
                 ) -> tuple[Points, BoolMask]:
        """Positions in ``curr`` [N, 2] and OpenCV's found flag [N]."""
        start = points.reshape(-1, 1, 2)
        initial = None if guess is None else np.ascontiguousarray(guess, np.float32).reshape(-1, 1, 2).copy()
        flags = 0 if guess is None else cv2.OPTFLOW_USE_INITIAL_FLOW
        moved, found, _ = cv2.calcOpticalFlowPyrLK(prev, curr, start, initial, winSize=(self.window, self.window),
                                                   maxLevel=self.levels, criteria=self.criteria, flags=flags,
                                                   minEigThreshold=self.min_eigen)
        ok: BoolMask = np.asarray(found).reshape(-1) == 1
        return np.asarray(moved, np.float32).reshape(-1, 2), ok
