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

Motions of 100 px and more (the seed's 0.5-2 m steps between frames): ``prior`` starts the pyramid from
an initial flow (for example the flow predicted from odometry, as MER's VO does), and
``fb_threshold`` adds a forward-backward check, which lets the single-image tests (that reject weakly
textured pixels whose flow the coarse levels did get right) be relaxed: the backward flow from ``curr`` to
``prev``, sampled where the forward flow lands, must return within ``fb_threshold`` px. ``LARGE_MOTION``
is the set of parameters measured for such pairs (bench/bench_large_steps.py).
"""

from __future__ import annotations

import math
from typing import TypedDict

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
from components.optical_flow.tiling import pixel_grids
from components.optical_flow.validation import (
    Array,
    BoolMask,
    FlowField,
    check_image_pair,
    check_prior_flow,
    to_unit_float,
)

_MIN_LEVEL_SIDE = 8
_WINDOW_REACH = 2.0  # the window W^2 is cut at this many standard deviations
_COARSE_REGULARISATION_GROWTH = 4.0  # the Tikhonov weight grows by this per coarser level by default


class LargeMotionParams(TypedDict):
    """The keyword arguments of ``dense_lk`` that ``LARGE_MOTION`` sets."""

    presmooth: float
    coarse_smooth: float
    coarse_regularisation_growth: float
    regularisation: float
    min_eigen: float
    max_misfit: float
    fb_threshold: float


LARGE_MOTION = LargeMotionParams(presmooth=0.0, coarse_smooth=0.0, coarse_regularisation_growth=1.0,
                                 regularisation=2e-7, min_eigen=2e-7, max_misfit=0.0, fb_threshold=0.5)
"""``dense_lk(prev, curr, **LARGE_MOTION)``: parameters for motions of tens to hundreds of pixels.

The Tikhonov weight (2e-7, a tenth of the defaults') no longer grows at coarse levels, so weakly
textured pixels follow the coarse estimate instead of being held at their start; no extra smoothing,
which costs accuracy when the window deforms (perspective); validity from the forward-backward check
(0.5 px) with a texture floor of 2e-7 (defaults: 2e-5) instead of the misfit test, which rejects
correct flow under perspective and exposure changes. It solves twice (forward and back), so it takes
about twice the time of the defaults. Measured in bench/bench_large_steps.py.
"""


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
    prior: np.ndarray | None = None,
    fb_threshold: float = 0.0,
    coarse_regularisation_growth: float = _COARSE_REGULARISATION_GROWTH,
    regularisation: float | None = None,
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

    Large motions: ``prior`` float [H, W, 2] is an initial flow (dx, dy) the pyramid starts from (None:
    zero); the solver then only has to find the residual motion. ``fb_threshold`` > 0 (px) also
    requires the forward-backward check (the backward flow where the forward flow lands returns within
    that many px; it costs a second solve). ``regularisation``: the Tikhonov weight that keeps flat
    pixels at their start (None: 0.1 * min_eigen), multiplied by ``coarse_regularisation_growth`` per
    coarser level (4: the same texture floor per full-resolution pixel; 1: coarse levels move weakly
    textured pixels too). The defaults give the same results as before these parameters existed; see
    ``LARGE_MOTION``.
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
                        ("min_eigen", min_eigen), ("max_misfit", max_misfit), ("fb_threshold", fb_threshold)):
        _check_non_negative(name, value)
    _check_positive("coarse_regularisation_growth", coarse_regularisation_growth)
    if regularisation is not None:
        _check_non_negative("regularisation", regularisation)
    start = None if prior is None else check_prior_flow(prior, prev.shape)
    solver = _Solver(levels, (iterations, coarsest_iterations, half_res_iterations, full_res_iterations), sigma,
                     presmooth, coarse_smooth, min_eigen, max_misfit,
                     coarse_regularisation_growth, 0.1 * min_eigen if regularisation is None else regularisation)
    flow, valid = solver.solve(prev, curr, start)
    if fb_threshold > 0:
        backward_start = None if start is None else -start
        backward, _ = solver.solve(curr, prev, backward_start)
        valid &= forward_backward_error(flow, backward) <= fb_threshold
    return flow, valid


def forward_backward_error(forward: FlowField, backward: FlowField) -> Array:
    """|forward(x) + backward(x + forward(x))| per pixel (px), the backward field sampled bilinearly;
    inf where x + forward(x) falls outside the image."""
    height, width = forward.shape[:2]
    xs, ys = pixel_grids(height, width)
    map_x, map_y = cv2.add(xs, forward[..., 0]), cv2.add(ys, forward[..., 1])
    returned = cv2.remap(backward, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    error: Array = cv2.magnitude(cv2.add(forward[..., 0], returned[..., 0]), cv2.add(forward[..., 1], returned[..., 1]))
    outside = (map_x < 0) | (map_x > width - 1) | (map_y < 0) | (map_y > height - 1)
    error[outside] = np.inf
    return error


def _downsampled_prior(prior: Array, shape: tuple[int, int], halvings: int) -> tuple[Array, Array]:
    """An initial flow taken down ``halvings`` pyramid levels (pyrDown's alignment; vectors halved each time)."""
    ux = np.ascontiguousarray(prior[..., 0], np.float32)
    uy = np.ascontiguousarray(prior[..., 1], np.float32)
    for _ in range(halvings):
        ux, uy = cv2.pyrDown(ux) * np.float32(0.5), cv2.pyrDown(uy) * np.float32(0.5)
    if ux.shape != shape:
        raise AssertionError(f"prior pyramid {ux.shape} does not match the image pyramid {shape}")
    return ux, uy


class _Solver:
    """One configuration of the coarse-to-fine solver, run forward (and backward for the check)."""

    def __init__(self, levels: int | None, passes: tuple[int, int, int, int], sigma: float, presmooth: float,
                 coarse_smooth: float, min_eigen: float, max_misfit: float, growth: float,
                 regularisation: float) -> None:
        self.levels = levels
        self.iterations, self.coarsest_iterations, self.half_res_iterations, self.full_res_iterations = passes
        self.presmooth, self.coarse_smooth = presmooth, coarse_smooth
        self.min_eigen, self.max_misfit, self.growth = min_eigen, max_misfit, growth
        self.window = Window(gaussian_kernel(sigma / math.sqrt(2.0), _WINDOW_REACH), regularisation + 1e-9)

    def solve(self, prev: np.ndarray, curr: np.ndarray, start: Array | None) -> tuple[FlowField, BoolMask]:
        """Flow and trust mask from ``prev`` to ``curr``, from ``start`` (None: zero flow)."""
        window = self.window
        iterations, coarsest_iterations = self.iterations, self.coarsest_iterations
        half_res_iterations, full_res_iterations = self.half_res_iterations, self.full_res_iterations
        coarse_smooth, min_eigen, max_misfit = self.coarse_smooth, self.min_eigen, self.max_misfit
        prev_f = _presmoothed(prev, self.presmooth)
        curr_f = _presmoothed(curr, self.presmooth)

        depth = pyramid_depth(prev_f.shape[0], prev_f.shape[1], self.levels)
        prev_pyr, curr_pyr = [prev_f], [curr_f]
        for _ in range(depth - 1):
            prev_pyr.append(cv2.pyrDown(prev_pyr[-1]))
            curr_pyr.append(cv2.pyrDown(curr_pyr[-1]))

        if start is None:
            ux = np.zeros(prev_pyr[-1].shape, np.float32)
            uy = np.zeros(prev_pyr[-1].shape, np.float32)
        else:
            ux, uy = _downsampled_prior(start, prev_pyr[-1].shape, depth - 1)
        for level in range(depth - 1, 0, -1):
            level_prev = _antialiased(prev_pyr[level], coarse_smooth)
            level_curr = _antialiased(curr_pyr[level], coarse_smooth)
            level_gradients = gradients(level_prev)
            # A gradient per coarse pixel is 2^level gradients per full-resolution pixel: growth 4 keeps
            # the same texture floor.
            level_window = Window(window.kernel, window.regularisation * self.growth**level)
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
