"""Motion characteristics of a flow field (seed paper section 4): focus of expansion, divergence and
time to contact.

When the camera moves toward the scene, the flow radiates from the focus of expansion (FoE) e, and
for a surface at depth Z approached at speed V (per frame) it is flow(p) ~ (p - e) / tau with
tau = Z / V: the time to contact in frame intervals. Since flow is measured from ``prev`` to
``curr``, p is in ``prev`` and tau counts from ``curr``: an image scaled by k between the frames
gives tau = 1 / (k - 1).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from components.optical_flow.flow_models import fit_flow_model, image_frame, sample_valid
from components.optical_flow.validation import BoolMask, FlowField, check_flow

_MIN_VECTORS = 16
_FOE_ROUNDS = 6
_PARALLEL_LINES = 1e-3  # smaller / larger eigenvalue of the line system below which lines are parallel


def _check_finite_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


@njit(cache=True)
def _line_system(normals: np.ndarray, offsets: np.ndarray, use: np.ndarray, system: np.ndarray,
                 rhs: np.ndarray) -> None:
    """Normal equations of the point nearest to the lines flagged in `use`: sum n n^T, sum n (n . p)."""
    sxx = sxy = syy = bx = by = 0.0
    for i in range(normals.shape[0]):
        if use[i]:
            nx = normals[i, 0]
            ny = normals[i, 1]
            sxx += nx * nx
            sxy += nx * ny
            syy += ny * ny
            bx += nx * offsets[i]
            by += ny * offsets[i]
    system[0, 0] = sxx
    system[0, 1] = sxy
    system[1, 0] = sxy
    system[1, 1] = syy
    rhs[0] = bx
    rhs[1] = by


@njit(cache=True)
def _line_distances(normals: np.ndarray, offsets: np.ndarray, fx: float, fy: float, out: np.ndarray) -> None:
    for i in range(normals.shape[0]):
        out[i] = abs(normals[i, 0] * fx + normals[i, 1] * fy - offsets[i])


def _lines_focus(points: np.ndarray, vectors: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Point nearest (least squares) to the lines through ``points`` along ``vectors``, refined by
    trimming lines further than 3 sigma (MAD) from it; returns (point, inlier mask) or None when the
    lines are (nearly) parallel. Each line counts once, whatever its vector's length, so a few long
    vectors of an independently moving object cannot outvote the field."""
    lengths = np.hypot(vectors[:, 0], vectors[:, 1])
    normals = np.ascontiguousarray(np.stack([-vectors[:, 1], vectors[:, 0]], axis=1) / lengths[:, None])
    offsets = np.ascontiguousarray((normals * points).sum(axis=1))
    use = np.ones(len(points), bool)
    focus: np.ndarray = np.zeros(2)
    system, rhs, distance = np.empty((2, 2)), np.empty(2), np.empty(len(points))
    for _ in range(_FOE_ROUNDS):
        _line_system(normals, offsets, use, system, rhs)
        eigen = np.linalg.eigvalsh(system)
        if eigen[0] <= _PARALLEL_LINES * eigen[1]:
            return None
        focus = np.linalg.solve(system, rhs)
        _line_distances(normals, offsets, float(focus[0]), float(focus[1]), distance)
        updated = distance <= max(3.0 * 1.4826 * float(np.median(distance[use])), 0.5)
        if updated.sum() < _MIN_VECTORS or np.array_equal(updated, use):
            break
        use = updated
    return focus, use


def focus_of_expansion(
    flow: FlowField,
    valid: BoolMask,
    *,
    min_magnitude: float = 0.05,
    min_radial_share: float = 0.6,
    max_distance: float = 10.0,
) -> tuple[float, float] | None:
    """The point (x, y) the flow lines radiate from (or converge to), by least squares, else None.

    Each valid vector with length >= ``min_magnitude`` px defines a line through its pixel along the
    flow; the FoE minimises the squared distances to the lines, with lines far from it trimmed (an
    independently moving object does not drag it). None when: fewer than 16 usable vectors; the lines
    are (nearly) parallel, e.g. sideways translation, whose focus lies at infinity; the point is
    further than ``max_distance`` image diagonals from the image centre; or less than
    ``min_radial_share`` of the kept vectors' energy points along the rays from it (e.g. rotation).
    """
    flow_f, valid_b = check_flow(flow, valid)
    _check_finite_positive("min_magnitude", min_magnitude)
    _check_finite_positive("max_distance", max_distance)
    if not 0.0 <= min_radial_share <= 1.0:
        raise ValueError(f"min_radial_share: must lie in [0, 1], got {min_radial_share!r}")
    sample = sample_valid(flow_f, valid_b)
    keep = np.hypot(sample.vectors[:, 0], sample.vectors[:, 1]) >= min_magnitude
    height, width = valid_b.shape
    centre, _ = image_frame(height, width)
    points, vectors = sample.points[keep] - np.asarray(centre), sample.vectors[keep]
    if len(points) < _MIN_VECTORS:
        return None
    found = _lines_focus(points, vectors)
    if found is None:
        return None
    focus, inliers = found
    if math.hypot(focus[0], focus[1]) > max_distance * math.hypot(height, width):
        return None
    rays = points[inliers] - focus
    ray_length = np.maximum(np.hypot(rays[:, 0], rays[:, 1]), 1e-9)
    radial = (vectors[inliers] * rays).sum(axis=1) / ray_length
    if float((radial**2).sum()) < min_radial_share * float((vectors[inliers] ** 2).sum()):
        return None
    return float(focus[0] + centre[0]), float(focus[1] + centre[1])


def divergence(flow: FlowField, valid: BoolMask) -> float:
    """Mean divergence d(dx)/dx + d(dy)/dy of the flow over its valid pixels, per frame.

    Read off a robust affine fit of the valid vectors (the trace of its Jacobian): the least-squares
    mean divergence, unlike finite differences of the field it is not shrunk by the window smoothing
    of the flow estimate. For flow (p - e) / tau it is 2 / tau: > 0 approaching, < 0 receding. NaN
    when fewer than 16 valid vectors exist.
    """
    flow_f, valid_b = check_flow(flow, valid)
    sample = sample_valid(flow_f, valid_b)
    if len(sample.points) < _MIN_VECTORS:
        return math.nan
    centre, scale = image_frame(*valid_b.shape)
    model = fit_flow_model(sample, "affine", centre, scale)
    if model is None:
        return math.nan
    return float(model.params[1] + model.params[5])


def estimate_ttc(flow: FlowField, valid: BoolMask, *, max_ttc: float = 1000.0) -> float:
    """Time to contact in frame intervals (from ``curr``): ``math.inf`` when not approaching.

    Fits flow = s (p - e) + w J (p - e) (expansion s, rotation w about the image axis, any focus e)
    robustly to the valid vectors and returns tau = 1 / s. Sideways translation (s ~ 0), pure
    rotation and receding motion (s < 0) give inf, as does an expansion too weak to stand out:
    s <= 1 / ``max_ttc`` or below three standard errors of the fit. NaN when fewer than 16 valid
    vectors exist (no estimate).
    """
    flow_f, valid_b = check_flow(flow, valid)
    _check_finite_positive("max_ttc", max_ttc)
    sample = sample_valid(flow_f, valid_b)
    if len(sample.points) < _MIN_VECTORS:
        return math.nan
    centre, scale = image_frame(*valid_b.shape)
    model = fit_flow_model(sample, "similarity", centre, scale)
    if model is None:
        return math.nan
    expansion = float(model.params[2])
    spread = (sample.points - centre) / scale
    radial_leverage = float((spread**2).sum()) * model.inliers / max(len(sample.points), 1)
    standard_error = (model.residual_sigma / scale) / math.sqrt(max(radial_leverage, 1e-12))
    if expansion <= max(1.0 / max_ttc, 3.0 * standard_error):
        return math.inf
    return 1.0 / expansion
