"""Parametric models of a whole flow field, fitted robustly to the valid vectors.

Used to separate the dominant (camera-induced) motion from what moves differently, and to read
expansion (approach) and rotation off the field. All models are linear in their parameters, so a fit
is a few rounds of trimmed least squares on a deterministic, strided sample of the valid pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from components.optical_flow.validation import BoolMask, FlowField

Float64Array = npt.NDArray[np.float64]

MODELS = ("translation", "similarity", "affine", "planar")
_ROBUST_ROUNDS = 4
_MAD_TO_SIGMA = 1.4826


@dataclass(frozen=True)
class FlowSample:
    """Valid flow vectors on a regular sub-grid: pixel positions (x, y) and vectors (dx, dy)."""

    points: Float64Array
    vectors: Float64Array
    stride: int


def sample_valid(flow: FlowField, valid: BoolMask, max_samples: int = 20000) -> FlowSample:
    """Valid vectors on a strided grid, the stride chosen so at most about ``max_samples`` remain."""
    count = int(np.count_nonzero(valid))
    stride = max(1, math.ceil(math.sqrt(count / max_samples))) if count else 1
    ys, xs = np.nonzero(valid[::stride, ::stride])
    points = np.stack([xs, ys], axis=1).astype(np.float64) * stride
    vectors = flow[::stride, ::stride][ys, xs].astype(np.float64)
    return FlowSample(points, vectors, stride)


@dataclass(frozen=True)
class FlowModel:
    """A fitted flow model: ``kind``, parameters, coordinate frame (centre, scale) and inlier count."""

    kind: str
    params: Float64Array
    centre: tuple[float, float]
    scale: float
    inliers: int
    residual_sigma: float

    def predict(self, points: Float64Array) -> Float64Array:
        """Model flow (dx, dy) at pixel positions [N, 2]."""
        design_u, design_v = _design(self.kind, _normalised(points, self.centre, self.scale))
        return np.stack([design_u @ self.params, design_v @ self.params], axis=1) * self.scale

    def predict_grid(self, height: int, width: int, step: int = 1) -> Float64Array:
        """Model flow on the pixel grid (every ``step`` px), shape [ceil(H/step), ceil(W/step), 2]."""
        ys, xs = np.mgrid[0:height:step, 0:width:step]
        points = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
        return self.predict(points).reshape(*xs.shape, 2)


def _normalised(points: Float64Array, centre: tuple[float, float], scale: float) -> Float64Array:
    result: Float64Array = (points - np.asarray(centre)) / scale
    return result


def _design(kind: str, p: Float64Array) -> tuple[Float64Array, Float64Array]:
    """Rows of the linear systems u = A_u params, v = A_v params in normalised coordinates."""
    x, y = p[:, 0], p[:, 1]
    one, zero = np.ones_like(x), np.zeros_like(x)
    if kind == "translation":
        columns_u, columns_v = [one, zero], [zero, one]
    elif kind == "similarity":  # u = tx + s x - w y, v = ty + w x + s y
        columns_u, columns_v = [one, zero, x, -y], [zero, one, y, x]
    elif kind == "affine":
        columns_u, columns_v = [one, x, y, zero, zero, zero], [zero, zero, zero, one, x, y]
    elif kind == "planar":  # flow of a plane under small camera motion (pseudo-perspective, 8 params)
        columns_u = [one, x, y, zero, zero, zero, x * x, x * y]
        columns_v = [zero, zero, zero, one, x, y, x * y, y * y]
    else:
        raise ValueError(f"model: must be one of {MODELS}, got {kind!r}")
    return np.stack(columns_u, axis=1), np.stack(columns_v, axis=1)


def parameter_count(kind: str) -> int:
    return _design(kind, np.zeros((1, 2)))[0].shape[1]


def fit_flow_model(sample: FlowSample, kind: str, centre: tuple[float, float], scale: float,
                   min_residual: float = 0.05) -> FlowModel | None:
    """Trimmed least squares: refit on vectors within 3 sigma (MAD) of the model, a few rounds.

    Returns None when fewer vectors than twice the parameter count are available.
    ``min_residual`` (px) floors the inlier gate so a near-perfect field is not over-trimmed.
    """
    count = len(sample.points)
    if count < 2 * parameter_count(kind):
        return None
    design_u, design_v = _design(kind, _normalised(sample.points, centre, scale))
    design = np.concatenate([design_u, design_v])
    target = np.concatenate([sample.vectors[:, 0], sample.vectors[:, 1]]) / scale
    inliers = np.ones(count, bool)
    params = np.zeros(design.shape[1])
    sigma = 0.0
    for _ in range(_ROBUST_ROUNDS):
        rows = np.concatenate([inliers, inliers])
        params = np.linalg.lstsq(design[rows], target[rows], rcond=None)[0]
        residual_uv = (design @ params - target).reshape(2, count) * scale
        residual = np.hypot(residual_uv[0], residual_uv[1])
        sigma = _MAD_TO_SIGMA * float(np.median(residual[inliers]))
        updated = residual <= max(3.0 * sigma, min_residual)
        if updated.sum() < 2 * parameter_count(kind) or np.array_equal(updated, inliers):
            break
        inliers = updated
    return FlowModel(kind, params, centre, scale, int(inliers.sum()), sigma)


def image_frame(height: int, width: int) -> tuple[tuple[float, float], float]:
    """Centre and scale used to normalise coordinates, so model parameters are well conditioned."""
    return ((width - 1) / 2.0, (height - 1) / 2.0), max(height, width) / 2.0
