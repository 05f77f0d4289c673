"""Parametric models of a whole flow field, fitted robustly to the valid vectors.

Used to separate the dominant (camera-induced) motion from what moves differently, and to read
expansion (approach) and rotation off the field. All models are linear in their parameters, so a fit
is a few rounds of trimmed least squares on a deterministic, strided sample of the valid pixels.

Each round solves the normal equations (a P x P system, P <= 8, accumulated by a numba kernel in one pass
over the vectors, coordinates normalised to [-1, 1] so it is well conditioned) rather than calling LAPACK's
least-squares solver on the 2N x P design: the same solution up to rounding, without building the
design matrix or waking a multithreaded BLAS for a tiny problem.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from numba import njit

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
        au, av = _design(self.kind, _normalised(np.asarray(points, dtype=np.float64), self.centre, self.scale))
        out = np.empty((au.shape[1], 2))
        _model_flow(au, av, np.ascontiguousarray(self.params, dtype=np.float64), self.scale, out)
        return out

    def predict_grid(self, height: int, width: int, step: int = 1) -> Float64Array:
        """Model flow on the pixel grid (every ``step`` px), shape [ceil(H/step), ceil(W/step), 2]."""
        ys, xs = np.mgrid[0:height:step, 0:width:step]
        points = np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float64)
        return self.predict(points).reshape(*xs.shape, 2)


def _normalised(points: Float64Array, centre: tuple[float, float], scale: float) -> Float64Array:
    result: Float64Array = (points - np.asarray(centre)) / scale
    return result


_KIND_CODES = {kind: code for code, kind in enumerate(MODELS)}
_PARAMETERS = (2, 4, 6, 8)
# Columns of the u and v design rows that are not identically zero, per model (see `_design_rows`).
_NONZERO_U = (np.array([0]), np.array([0, 2, 3]), np.array([0, 1, 2]), np.array([0, 1, 2, 6, 7]))
_NONZERO_V = (np.array([1]), np.array([1, 2, 3]), np.array([3, 4, 5]), np.array([3, 4, 5, 6, 7]))


@njit(cache=True)
def _design_rows(kind: int, px: Float64Array, py: Float64Array, au: Float64Array, av: Float64Array) -> None:
    """The linear systems u = params . au[:, i], v = params . av[:, i] at normalised (px, py); the
    design is stored transposed ([P, N]) so that the sums below run over contiguous memory."""
    au[:, :] = 0.0
    av[:, :] = 0.0
    for i in range(px.shape[0]):
        x = px[i]
        y = py[i]
        if kind == 0:  # translation
            au[0, i] = 1.0
            av[1, i] = 1.0
        elif kind == 1:  # similarity: u = tx + s x - w y, v = ty + w x + s y
            au[0, i] = 1.0
            au[2, i] = x
            au[3, i] = -y
            av[1, i] = 1.0
            av[2, i] = y
            av[3, i] = x
        elif kind == 2:  # affine
            au[0, i] = 1.0
            au[1, i] = x
            au[2, i] = y
            av[3, i] = 1.0
            av[4, i] = x
            av[5, i] = y
        else:  # planar: flow of a plane under small camera motion (pseudo-perspective, 8 params)
            au[0, i] = 1.0
            au[1, i] = x
            au[2, i] = y
            au[6, i] = x * x
            au[7, i] = x * y
            av[3, i] = 1.0
            av[4, i] = x
            av[5, i] = y
            av[6, i] = x * y
            av[7, i] = y * y


@njit(cache=True, fastmath={"reassoc", "contract"})
def _weighted_dot(a: Float64Array, b: Float64Array, weight: Float64Array) -> float:
    """sum(weight * a * b), vectorised (summation order left to the compiler: deterministic, but not
    the left-to-right order)."""
    total = 0.0
    for i in range(a.shape[0]):
        total += weight[i] * a[i] * b[i]
    return total


@njit(cache=True)
def _normal_equations(au: Float64Array, av: Float64Array, cu: npt.NDArray[np.int64], cv: npt.NDArray[np.int64],
                      tu: Float64Array, tv: Float64Array, weight: Float64Array, ata: Float64Array,
                      atb: Float64Array) -> None:
    """A^T W A and A^T W b of the rows of both flow components, W = diag(weight) (1 for inliers, 0 for
    the others); only the columns `cu` / `cv` that can be non-zero are summed."""
    ata[:, :] = 0.0
    atb[:] = 0.0
    for design, columns, target in ((au, cu, tu), (av, cv, tv)):
        for ia in range(columns.shape[0]):
            a = columns[ia]
            atb[a] += _weighted_dot(design[a], target, weight)
            for ib in range(ia, columns.shape[0]):
                b = columns[ib]
                ata[a, b] += _weighted_dot(design[a], design[b], weight)
    for a in range(ata.shape[0]):
        for b in range(a):
            ata[a, b] = ata[b, a]


@njit(cache=True)
def _model_flow(au: Float64Array, av: Float64Array, params: Float64Array, scale: float,
                out: Float64Array) -> None:
    """Model flow (px) at every point: (params . au[:, i], params . av[:, i]) x scale."""
    for i in range(au.shape[1]):
        mu = 0.0
        mv = 0.0
        for a in range(params.shape[0]):
            mu += au[a, i] * params[a]
            mv += av[a, i] * params[a]
        out[i, 0] = mu * scale
        out[i, 1] = mv * scale


@njit(cache=True)
def _residuals(au: Float64Array, av: Float64Array, cu: npt.NDArray[np.int64], cv: npt.NDArray[np.int64],
               tu: Float64Array, tv: Float64Array, params: Float64Array, scale: float, out: Float64Array) -> None:
    """Length (px) of each vector's difference from the model."""
    for i in range(au.shape[1]):
        mu = 0.0
        for a in cu:
            mu += au[a, i] * params[a]
        mv = 0.0
        for a in cv:
            mv += av[a, i] * params[a]
        du = (mu - tu[i]) * scale
        dv = (mv - tv[i]) * scale
        out[i] = math.sqrt(du * du + dv * dv)


def _design(kind: str, p: Float64Array) -> tuple[Float64Array, Float64Array]:
    """The transposed design ([P, N] each, u and v systems) at normalised positions [N, 2]."""
    code = _KIND_CODES.get(kind)
    if code is None:
        raise ValueError(f"model: must be one of {MODELS}, got {kind!r}")
    n_params = _PARAMETERS[code]
    au, av = np.empty((n_params, len(p))), np.empty((n_params, len(p)))
    _design_rows(code, np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1]), au, av)
    return au, av


def parameter_count(kind: str) -> int:
    if kind not in _KIND_CODES:
        raise ValueError(f"model: must be one of {MODELS}, got {kind!r}")
    return _PARAMETERS[_KIND_CODES[kind]]


def _solve(ata: Float64Array, atb: Float64Array) -> Float64Array:
    """The least-squares parameters from the normal equations (minimum norm if they are singular)."""
    try:
        return np.asarray(np.linalg.solve(ata, atb), dtype=np.float64)
    except np.linalg.LinAlgError:
        return np.asarray(np.linalg.lstsq(ata, atb, rcond=None)[0], dtype=np.float64)


def fit_flow_model(sample: FlowSample, kind: str, centre: tuple[float, float], scale: float,
                   min_residual: float = 0.05) -> FlowModel | None:
    """Trimmed least squares: refit on vectors within 3 sigma (MAD) of the model, a few rounds.

    Returns None when fewer vectors than twice the parameter count are available.
    ``min_residual`` (px) floors the inlier gate so a near-perfect field is not over-trimmed.
    """
    count = len(sample.points)
    n_params = parameter_count(kind)
    if count < 2 * n_params:
        return None
    code = _KIND_CODES[kind]
    au, av = _design(kind, _normalised(sample.points, centre, scale))
    cu, cv = _NONZERO_U[code], _NONZERO_V[code]
    tu = np.ascontiguousarray(sample.vectors[:, 0]) / scale
    tv = np.ascontiguousarray(sample.vectors[:, 1]) / scale
    inliers = np.ones(count, bool)
    params = np.zeros(n_params)
    ata, atb = np.empty((n_params, n_params)), np.empty(n_params)
    residual = np.empty(count)
    sigma = 0.0
    for _ in range(_ROBUST_ROUNDS):
        _normal_equations(au, av, cu, cv, tu, tv, inliers.astype(np.float64), ata, atb)
        params = _solve(ata, atb)
        _residuals(au, av, cu, cv, tu, tv, params, scale, residual)
        sigma = _MAD_TO_SIGMA * float(np.median(residual[inliers]))
        updated = residual <= max(3.0 * sigma, min_residual)
        if updated.sum() < 2 * n_params or np.array_equal(updated, inliers):
            break
        inliers = updated
    return FlowModel(kind, params, centre, scale, int(inliers.sum()), sigma)


def image_frame(height: int, width: int) -> tuple[tuple[float, float], float]:
    """Centre and scale used to normalise coordinates, so model parameters are well conditioned."""
    return ((width - 1) / 2.0, (height - 1) / 2.0), max(height, width) / 2.0
