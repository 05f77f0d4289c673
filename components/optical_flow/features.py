"""Characteristic features of the seed paper (Figures 1 and 4): landmarks to track, and the windows of
patterns that move differently from the background.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from components.optical_flow.flow_models import MODELS, fit_flow_model, image_frame, sample_valid
from components.optical_flow.validation import BoolMask, FlowField, check_flow, check_gray_image, to_unit_float

# OpenCV's cornerMinEigenVal (3x3 Sobel) is 4x the mean squared gradient used by dense_lk's min_eigen.
_OPENCV_EIGEN_SCALE = 4.0


def _check_int(name: str, value: int, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")


def _check_number(name: str, value: float, minimum: float, inclusive: bool = True) -> None:
    if not math.isfinite(value) or value < minimum or (not inclusive and value == minimum):
        relation = ">=" if inclusive else ">"
        raise ValueError(f"{name}: must be a finite number {relation} {minimum}, got {value!r}")


def _spread_order(points: npt.NDArray[np.float32], height: int, width: int, cells: int) -> npt.NDArray[np.intp]:
    """Order strongest-first points so each grid cell gives its best point before any gives a second."""
    cell_w, cell_h = width / cells, height / cells
    column = np.minimum((points[:, 0] / cell_w).astype(np.intp), cells - 1)
    row = np.minimum((points[:, 1] / cell_h).astype(np.intp), cells - 1)
    cell = row * cells + column
    by_cell = np.argsort(cell, kind="stable")
    sorted_cells = cell[by_cell]
    group_start = np.searchsorted(sorted_cells, sorted_cells, side="left")
    rank_in_cell = np.empty(len(points), np.intp)
    rank_in_cell[by_cell] = np.arange(len(points)) - group_start
    order: npt.NDArray[np.intp] = np.lexsort((np.arange(len(points)), rank_in_cell))
    return order


def select_landmarks(
    image: np.ndarray,
    max_features: int = 200,
    *,
    quality: float = 0.01,
    min_eigen: float = 1e-4,
    min_distance: float | None = None,
    border: int = 8,
    block_size: int = 5,
) -> npt.NDArray[np.float32]:
    """Corners stable enough to track, spread over the image: float32 [N, 2] of (x, y), N <= max_features.

    Shi-Tomasi: the smaller eigenvalue of the structure tensor over ``block_size`` px must reach
    ``quality`` times the image's best and ``min_eigen`` (mean squared gradient in [0, 1] intensity
    per px, as in ``dense_lk``), so a flat or noisy frame yields few or none. Corners keep
    ``min_distance`` px apart (default: half the spacing of an even grid of ``max_features``), avoid a
    ``border`` px margin, and are taken round-robin over a grid of cells so no region hogs the budget.
    """
    checked = check_gray_image("image", image)
    _check_int("max_features", max_features, 0)
    _check_number("quality", quality, 0.0, inclusive=False)
    if quality >= 1.0:
        raise ValueError(f"quality: must be < 1, got {quality!r}")
    _check_number("min_eigen", min_eigen, 0.0)
    _check_int("border", border, 0)
    _check_int("block_size", block_size, 3)
    height, width = checked.shape
    if min_distance is None:
        min_distance = 0.5 * math.sqrt(height * width / max(max_features, 1))
    _check_number("min_distance", min_distance, 0.0)
    empty = np.empty((0, 2), np.float32)
    if max_features == 0 or height <= 2 * border or width <= 2 * border:
        return empty

    gray = to_unit_float(checked)
    strongest = float(cv2.cornerMinEigenVal(gray, block_size, ksize=3).max())
    floor = _OPENCV_EIGEN_SCALE * min_eigen
    if strongest <= 0 or strongest < floor:
        return empty
    mask = np.zeros((height, width), np.uint8)
    mask[border:height - border, border:width - border] = 255
    corners = cv2.goodFeaturesToTrack(
        gray, maxCorners=4 * max_features, qualityLevel=min(max(quality, floor / strongest), 0.999),
        minDistance=min_distance, mask=mask, blockSize=block_size, useHarrisDetector=False)
    if corners is None:
        return empty
    points = corners.reshape(-1, 2).astype(np.float32)
    cells = max(1, round(math.sqrt(max_features / 4)))
    chosen: npt.NDArray[np.float32] = points[_spread_order(points, height, width, cells)[:max_features]]
    return chosen


@dataclass(frozen=True)
class ObjectWindow:
    """A moving pattern: bounding box (x, y, w, h) in px, its size and how it moves.

    ``mean_flow`` is the pattern's mean (dx, dy); ``mean_residual`` its mean flow difference from the
    background model, in px per frame.
    """

    x: int
    y: int
    w: int
    h: int
    pixel_count: int
    mean_flow: tuple[float, float]
    mean_residual: float

    @property
    def bbox(self) -> tuple[int, int, int, int]:
        """(x, y, w, h), OpenCV's convention (as used by the tracker)."""
        return self.x, self.y, self.w, self.h


def _analysis_step(height: int, width: int) -> int:
    return max(1, round(max(height, width) / 256))


def moving_pattern_windows(
    flow: FlowField,
    valid: BoolMask,
    *,
    background: str = "planar",
    residual_threshold: float = 1.0,
    min_area: float = 0.002,
    max_windows: int = 16,
) -> list[ObjectWindow]:
    """Windows of coherent regions whose flow differs from the dominant (background) flow.

    The background is a flow model fitted robustly to all valid vectors: ``background`` is
    "translation", "similarity", "affine" or "planar" (default: the flow of a plane under camera
    motion, which covers the ground seen by a moving rover). Pixels whose flow differs from it by more
    than ``residual_threshold`` px are opened and closed (3x3) to drop speckle and fill gaps, and
    their 8-connected regions covering at least ``min_area`` of the image become windows, largest
    first, at most ``max_windows``. Large fields are analysed on a grid of every ~max(H, W)/256 px.
    Empty list when too few valid vectors exist to know the background.
    """
    flow_f, valid_b = check_flow(flow, valid)
    if background not in MODELS:
        raise ValueError(f"background: must be one of {MODELS}, got {background!r}")
    _check_number("residual_threshold", residual_threshold, 0.0, inclusive=False)
    _check_number("min_area", min_area, 0.0)
    _check_int("max_windows", max_windows, 0)
    height, width = valid_b.shape
    centre, scale = image_frame(height, width)
    model = fit_flow_model(sample_valid(flow_f, valid_b), background, centre, scale)
    if model is None or max_windows == 0:
        return []

    step = _analysis_step(height, width)
    coarse_flow = flow_f[::step, ::step]
    coarse_valid = valid_b[::step, ::step]
    difference = coarse_flow - model.predict_grid(height, width, step).astype(np.float32)
    residual = np.hypot(difference[..., 0], difference[..., 1])
    outliers = (coarse_valid & (residual > residual_threshold)).astype(np.uint8)
    kernel = np.ones((3, 3), np.uint8)
    moving = cv2.morphologyEx(cv2.morphologyEx(outliers, cv2.MORPH_OPEN, kernel), cv2.MORPH_CLOSE, kernel)
    count, labels, stats, _ = cv2.connectedComponentsWithStats(moving, connectivity=8)
    min_pixels = max(2.0, min_area * moving.size)
    windows = []
    for label in range(1, count):
        if stats[label, cv2.CC_STAT_AREA] < min_pixels:
            continue
        region = (labels == label) & coarse_valid
        if not region.any():
            continue
        x0, y0 = stats[label, cv2.CC_STAT_LEFT] * step, stats[label, cv2.CC_STAT_TOP] * step
        x1 = min(width, (stats[label, cv2.CC_STAT_LEFT] + stats[label, cv2.CC_STAT_WIDTH]) * step)
        y1 = min(height, (stats[label, cv2.CC_STAT_TOP] + stats[label, cv2.CC_STAT_HEIGHT]) * step)
        mean_flow = coarse_flow[region].mean(axis=0, dtype=np.float64)
        windows.append(ObjectWindow(
            int(x0), int(y0), int(x1 - x0), int(y1 - y0), int(stats[label, cv2.CC_STAT_AREA]) * step * step,
            (float(mean_flow[0]), float(mean_flow[1])), float(residual[region].mean(dtype=np.float64))))
    windows.sort(key=lambda window: window.pixel_count, reverse=True)
    return windows[:max_windows]
