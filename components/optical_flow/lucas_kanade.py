"""Dense pyramidal, iterative Lucas-Kanade flow: the seed paper's equations (3)-(4) at every pixel.

At each pixel the flow minimises sum W^2 [Ix vx + Iy vy + It]^2 over a Gaussian window W (eq. 3),
i.e. it solves the 2x2 system of eq. (4). Window sums are Gaussian blurs of per-pixel products, so
the whole image is solved at once with a few OpenCV filters and no per-pixel Python loop.

Large motions: a Gaussian pyramid, coarse to fine; at each level ``curr`` is warped toward ``prev``
with the current dense flow and eq. (4) is re-solved. The warp moves each pixel y by its own flow q(y),
while eq. (3) wants the whole window of x moved by flow(x); to first order the residual of y is then
It(y) + g(y).(flow(x) - q(y)), so each pass solves flow(x) = G^-1 sum W^2 g (g.q - It). Coarse levels
are smoothed a little more than pyrDown does, so textures near their Nyquist limit cannot lock the
estimate onto a wrong period.

Sub-pixel accuracy: interpolating ``curr`` (bilinear or bicubic) costs several hundredths of a pixel
on real photographs. So the full-resolution passes warp by whole pixels only (exact) and take the
fraction from the linearisation, with g the mean of the gradients of ``prev`` and of the warped
``curr`` (efficient second-order minimisation: error third order in the fraction) from a 7-point
derivative. Coarse levels, which only seed the next level, use cheap bilinear warps.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from components.optical_flow.lk_passes import (
    FullResInputs,
    Inverse,
    Window,
    bilinear_pass,
    full_res_passes,
    gaussian_kernel,
    gradients,
)
from components.optical_flow.validation import Array, BoolMask, FlowField, check_image_pair, to_unit_float

_MIN_LEVEL_SIDE = 8
_WINDOW_REACH = 2.0  # the window W^2 is cut at this many standard deviations


def _check_positive(name: str, value: float) -> None:
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name}: must be a finite number > 0, got {value!r}")


def _check_non_negative(name: str, value: float) -> None:
    if not math.isfinite(value) or value < 0:
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")


def _check_count(name: str, value: int, minimum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ValueError(f"{name}: must be an integer >= {minimum}, got {value!r}")


def pyramid_depth(height: int, width: int, levels: int | None) -> int:
    """Pyramid levels used: at most ``levels`` (None: no limit), keeping the coarsest side >= 8 px."""
    depth = 1
    side = min(height, width)
    while (levels is None or depth < levels) and side // 2 >= _MIN_LEVEL_SIDE:
        side //= 2
        depth += 1
    return depth


def _presmoothed(image: np.ndarray, sigma: float) -> Array:
    """float32 in [0, 1], Gaussian-smoothed by ``sigma`` (0: none) in the same pass as the conversion."""
    if sigma <= 0:
        return to_unit_float(image)
    scale = 1.0 / 255.0 if image.dtype == np.uint8 else 1.0
    kernel = gaussian_kernel(sigma, 3.0)
    return cv2.sepFilter2D(image, cv2.CV_32F, kernel * np.float32(scale), kernel,
                           borderType=cv2.BORDER_REFLECT)


def _antialiased(image: Array, sigma: float) -> Array:
    """A coarse pyramid level smoothed by ``sigma`` px (0: as pyrDown left it)."""
    if sigma <= 0:
        return image
    kernel = gaussian_kernel(sigma, 2.5)
    return cv2.sepFilter2D(image, -1, kernel, kernel, borderType=cv2.BORDER_REFLECT)


def _upsample(component: Array, shape: tuple[int, int]) -> Array:
    """One flow component to the next finer level; pyrUp keeps pyrDown's alignment (x_fine = 2 x_coarse)."""
    height, width = shape
    return cv2.pyrUp(component, dstsize=(width, height)) * np.float32(2.0)


def dense_lk(
    prev: np.ndarray,
    curr: np.ndarray,
    *,
    levels: int | None = None,
    iterations: int = 3,
    coarsest_iterations: int = 8,
    half_res_iterations: int = 2,
    full_res_iterations: int = 1,
    sigma: float = 2.5,
    presmooth: float = 1.0,
    coarse_smooth: float = 1.0,
    min_eigen: float = 2e-5,
    max_misfit: float = 0.01,
) -> tuple[FlowField, BoolMask]:
    """Dense Lucas-Kanade flow from ``prev`` to ``curr``.

    Images: 2-D grayscale, uint8 or float in [0, 1], same shape, any size.
    Returns ``flow`` float32 [H, W, 2] as (dx, dy), so ``prev(x) ~ curr(x + flow(x))``, and ``valid``
    bool [H, W]: True where the flow is trustworthy. False where the smaller eigenvalue of the windowed
    structure tensor is below ``min_eigen`` (aperture problem or flat region; units (intensity/px)^2,
    intensity in [0, 1]), where the window's fit leaves a misfit above ``max_misfit`` px^2 (0: no such
    check), or where the flow points outside ``curr`` (x + flow rounded to whole pixels, as sampled).

    Parameters: ``levels`` pyramid levels (None: as many as keep the coarsest side >= 8 px).
    Warp-and-solve passes: ``coarsest_iterations`` at the coarsest level, ``iterations`` at the other
    levels of quarter resolution and below, ``half_res_iterations`` at half resolution, and at full
    resolution one pass plus up to ``full_res_iterations - 1`` more on the tiles whose first pass had
    to reach over 0.6 px (a poor coarse start). ``sigma``: std in px of the window W (the weights W^2
    have std sigma / sqrt 2). ``presmooth``: std of a Gaussian applied to both images first;
    ``coarse_smooth``: std of the extra smoothing of the coarse levels (0 disables either).
    """
    prev, curr = check_image_pair(prev, curr)
    if levels is not None:
        _check_count("levels", levels, 1)
    for name, count in (("iterations", iterations), ("coarsest_iterations", coarsest_iterations),
                        ("half_res_iterations", half_res_iterations),
                        ("full_res_iterations", full_res_iterations)):
        _check_count(name, count, 1)
    _check_positive("sigma", sigma)
    for name, value in (("presmooth", presmooth), ("coarse_smooth", coarse_smooth),
                        ("min_eigen", min_eigen), ("max_misfit", max_misfit)):
        _check_non_negative(name, value)

    prev_f = _presmoothed(prev, presmooth)
    curr_f = _presmoothed(curr, presmooth)
    window = Window(gaussian_kernel(sigma / math.sqrt(2.0), _WINDOW_REACH), 0.1 * min_eigen + 1e-9)

    depth = pyramid_depth(prev_f.shape[0], prev_f.shape[1], levels)
    prev_pyr, curr_pyr = [prev_f], [curr_f]
    for _ in range(depth - 1):
        prev_pyr.append(cv2.pyrDown(prev_pyr[-1]))
        curr_pyr.append(cv2.pyrDown(curr_pyr[-1]))

    ux = np.zeros(prev_pyr[-1].shape, np.float32)
    uy = np.zeros(prev_pyr[-1].shape, np.float32)
    for level in range(depth - 1, 0, -1):
        level_prev = _antialiased(prev_pyr[level], coarse_smooth)
        level_curr = _antialiased(curr_pyr[level], coarse_smooth)
        level_gradients = gradients(level_prev)
        # A gradient per coarse pixel is 2^level gradients per full-resolution pixel: same texture floor.
        level_window = Window(window.kernel, window.regularisation * 4.0**level)
        inverse = Inverse.of(*level_gradients, level_window)
        passes = half_res_iterations if level == 1 else iterations
        if level == depth - 1:
            passes = max(passes, coarsest_iterations)
        for _ in range(passes):
            ux, uy = bilinear_pass(level_prev, level_curr, level_gradients, inverse, level_window, ux, uy)
        ux = _upsample(ux, prev_pyr[level - 1].shape)
        uy = _upsample(uy, prev_pyr[level - 1].shape)

    inputs = FullResInputs(prev_f, gradients(prev_f), (curr_f, *gradients(curr_f)), window, min_eigen,
                           max_misfit)
    result = full_res_passes(inputs, ux, uy, full_res_iterations)
    flow: FlowField = np.asarray(cv2.merge([result.ux, result.uy]), np.float32)
    valid: BoolMask = result.trusted.astype(np.bool_)
    return flow, valid
