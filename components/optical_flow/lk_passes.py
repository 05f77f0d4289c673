"""The warp-and-solve passes of the dense Lucas-Kanade solver (see ``lucas_kanade`` for the method).

Every pass solves eq. (4) of the seed paper at each pixel, flow(x) = G^-1 sum W^2 g (g.q - It), where
q(y) is the flow each neighbour y was warped with and It the residual after that warp; all window
sums are separable Gaussian filters over cache-sized strips (``tiling``).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import cv2
import numpy as np

from components.optical_flow.tiling import Block, column_runs, pixel_grids, strips
from components.optical_flow.validation import Array

# Correlation taps of the 7-point central difference: within 0.2% of d/dx up to 1 rad/px.
_DERIVATIVE = np.array([[-1.0, 9.0, -45.0, 0.0, 45.0, -9.0, 1.0]], np.float32) / np.float32(60.0)
# A whole-pixel pass whose fraction |flow - round(start)| exceeds this (px) is redone from its result.
REFINE_FRACTION = 0.8
_REFINE_TILE = 32


@functools.lru_cache(maxsize=64)
def gaussian_kernel(sigma: float, reach: float) -> Array:
    """Normalised 1-D Gaussian column, cut at ``reach`` standard deviations (cached, read-only)."""
    radius = max(1, math.ceil(reach * sigma))
    kernel: Array = cv2.getGaussianKernel(2 * radius + 1, sigma, cv2.CV_32F)
    kernel.flags.writeable = False
    return kernel


def gradients(image: Array) -> tuple[Array, Array]:
    """d/dx and d/dy by 7-point central differences, no cross-axis smoothing."""
    gx = cv2.filter2D(image, cv2.CV_32F, _DERIVATIVE, borderType=cv2.BORDER_REPLICATE)
    gy = cv2.filter2D(image, cv2.CV_32F, _DERIVATIVE.T, borderType=cv2.BORDER_REPLICATE)
    return gx, gy


@dataclass(frozen=True)
class Window:
    """The Gaussian window W^2 of eq. (3), plus the Tikhonov weight that keeps flat regions still."""

    kernel: Array
    regularisation: float

    @property
    def halo(self) -> int:
        return len(self.kernel) // 2

    def sum(self, values: Array, block: Block, delta: float = 0.0) -> Array:
        """Window sums (+ ``delta``) of a block read with its halo, returned for the block's core."""
        summed = cv2.sepFilter2D(values, -1, self.kernel, self.kernel, delta=delta,
                                 borderType=cv2.BORDER_REFLECT)
        return summed[block.inner]


@dataclass(frozen=True)
class Inverse:
    """Inverse of the regularised structure tensor of eq. (4) at every pixel of a level."""

    xx: Array
    xy: Array
    yy: Array

    @classmethod
    def of(cls, gx: Array, gy: Array, window: Window) -> Inverse:
        xx, xy, yy = (np.empty_like(gx) for _ in range(3))
        for block in strips(gx.shape, window.halo):
            bx, by = gx[block.ext], gy[block.ext]
            sxx = window.sum(cv2.multiply(bx, bx), block, window.regularisation)
            neg_sxy = window.sum(cv2.multiply(bx, by, scale=-1.0), block)
            syy = window.sum(cv2.multiply(by, by), block, window.regularisation)
            inv_det = cv2.divide(1.0, cv2.subtract(cv2.multiply(sxx, syy), cv2.multiply(neg_sxy, neg_sxy)))
            cv2.multiply(syy, inv_det, dst=xx[block.core])
            cv2.multiply(neg_sxy, inv_det, dst=xy[block.core])
            cv2.multiply(sxx, inv_det, dst=yy[block.core])
        return cls(xx, xy, yy)


def bilinear_pass(
    prev: Array, curr: Array, level_gradients: tuple[Array, Array], inverse: Inverse,
    window: Window, ux: Array, uy: Array,
) -> tuple[Array, Array]:
    """One coarse-level pass: bilinear warp of ``curr`` by the current flow, then eq. (4).

    Where the sample falls outside ``curr`` (even partly), It is set to 0: such pixels only vote for
    their current flow instead of dragging their neighbours with made-up border values.
    """
    xs, ys = pixel_grids(*prev.shape)
    out_x, out_y = np.empty_like(ux), np.empty_like(uy)
    reg = window.regularisation
    for block in strips(prev.shape, window.halo):
        ext, core = block.ext, block.core
        gx, gy, qx, qy = level_gradients[0][ext], level_gradients[1][ext], ux[ext], uy[ext]
        map_x, map_y = cv2.add(xs[ext], qx), cv2.add(ys[ext], qy)
        warped = cv2.remap(curr, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        outside = cv2.bitwise_not(cv2.bitwise_and(cv2.inRange(map_x, 0.0, prev.shape[1] - 1.0),
                                                  cv2.inRange(map_y, 0.0, prev.shape[0] - 1.0)))
        cv2.copyTo(prev[ext], outside, warped)
        projected = cv2.multiply(gx, qx)
        cv2.accumulateProduct(gy, qy, projected)
        cv2.subtract(projected, cv2.subtract(warped, prev[ext]), dst=projected)
        bx = cv2.scaleAdd(qx[block.inner], reg, window.sum(cv2.multiply(gx, projected), block))
        by = cv2.scaleAdd(qy[block.inner], reg, window.sum(cv2.multiply(gy, projected), block))
        rx, ry = cv2.multiply(inverse.xx[core], bx), cv2.multiply(inverse.yy[core], by)
        cv2.accumulateProduct(inverse.xy[core], by, rx)
        cv2.accumulateProduct(inverse.xy[core], bx, ry)
        out_x[core], out_y[core] = rx, ry
    return out_x, out_y


@dataclass(frozen=True)
class FullResInputs:
    """What every full-resolution block reads: smoothed frames, gradients, window and thresholds."""

    prev: Array
    prev_gradients: tuple[Array, Array]
    curr_channels: tuple[Array, Array, Array]
    window: Window
    min_eigen: float
    max_misfit: float


@dataclass(frozen=True)
class FullResOutputs:
    """Flow components and trust mask (255 = valid)."""

    ux: Array
    uy: Array
    trusted: Array

    @classmethod
    def like(cls, ux: Array) -> FullResOutputs:
        return cls(np.empty_like(ux), np.empty_like(ux), np.empty(ux.shape, np.uint8))


@dataclass(frozen=True)
class _WholePixelSamples:
    """``curr`` sampled at x + round(flow): the shift n, the residual It, the mean gradient g."""

    nx: Array
    ny: Array
    inside: Array
    error: Array
    gx: Array
    gy: Array


def _whole_pixel_samples(inputs: FullResInputs, block: Block, ux: Array, uy: Array) -> _WholePixelSamples:
    """Whole-pixel warp of ``curr`` and of its gradients over the block with halo: exact, no
    interpolation error. Samples outside ``curr`` leave It = 0; ``inside`` (255) is given for the core."""
    prev = inputs.prev
    xs, ys = pixel_grids(*prev.shape)
    ext = block.ext
    nx, ny = np.rint(ux[ext]), np.rint(uy[ext])
    map_x, map_y = cv2.add(xs[ext], nx), cv2.add(ys[ext], ny)
    warped = prev[ext].copy()
    cv2.remap(inputs.curr_channels[0], map_x, map_y, cv2.INTER_NEAREST, dst=warped,
              borderMode=cv2.BORDER_TRANSPARENT)
    gx, gy = (
        cv2.addWeighted(own[ext], 0.5, cv2.remap(other, map_x, map_y, cv2.INTER_NEAREST), 0.5, 0.0)
        for own, other in zip(inputs.prev_gradients, inputs.curr_channels[1:], strict=True)
    )
    inside = cv2.bitwise_and(cv2.inRange(map_x[block.inner], 0.0, prev.shape[1] - 1.0),
                             cv2.inRange(map_y[block.inner], 0.0, prev.shape[0] - 1.0))
    return _WholePixelSamples(nx, ny, inside, cv2.subtract(warped, prev[ext]), gx, gy)


def integer_block(inputs: FullResInputs, block: Block, ux: Array, uy: Array, out: FullResOutputs,
                  report_far: bool) -> Array | None:
    """Solve one block at full resolution: whole-pixel samples, then eq. (4) with the mean of the two
    gradients (efficient second-order minimisation: error third order in the fraction).

    Writes flow and trust into ``out`` for the block's core. Trusted (255): the sample lies inside the
    image, the smaller tensor eigenvalue is >= min_eigen (no aperture problem, not flat), and the
    misfit is <= max_misfit (0 disables): the window's least-squares residual after the fit over its
    gradient energy, in px^2, large when no consistent match exists (wrong local minimum, occlusion,
    motion boundary). With ``report_far``, returns per column of the block whether a measurable
    pixel's fraction |flow - n| exceeded ``REFINE_FRACTION`` (a pass from this estimate would be more
    accurate); pixels within two window radii of the image edge, where windows are cut, never ask.
    """
    window, reg, inner = inputs.window, inputs.window.regularisation, block.inner
    samples = _whole_pixel_samples(inputs, block, ux, uy)
    gx, gy, nx, ny = samples.gx, samples.gy, samples.nx, samples.ny
    projected = cv2.multiply(gx, nx)
    cv2.accumulateProduct(gy, ny, projected)
    cv2.subtract(projected, samples.error, dst=projected)
    sxx = window.sum(cv2.multiply(gx, gx), block, reg)
    neg_sxy = window.sum(cv2.multiply(gx, gy, scale=-1.0), block)
    syy = window.sum(cv2.multiply(gy, gy), block, reg)
    bx = cv2.scaleAdd(nx[inner], reg, window.sum(cv2.multiply(gx, projected), block))
    by = cv2.scaleAdd(ny[inner], reg, window.sum(cv2.multiply(gy, projected), block))
    det = cv2.subtract(cv2.multiply(sxx, syy), cv2.multiply(neg_sxy, neg_sxy))
    rx = cv2.multiply(syy, bx)
    cv2.accumulateProduct(neg_sxy, by, rx)
    ry = cv2.multiply(sxx, by)
    cv2.accumulateProduct(neg_sxy, bx, ry)
    cv2.divide(rx, det, dst=rx)
    cv2.divide(ry, det, dst=ry)
    out.ux[block.core], out.uy[block.core] = rx, ry

    measurable = cv2.bitwise_and(_textured(sxx, neg_sxy, syy, reg, inputs.min_eigen), samples.inside)
    far = None
    if report_far:
        far = (cv2.absdiff(rx, nx[inner]) > REFINE_FRACTION) | (cv2.absdiff(ry, ny[inner]) > REFINE_FRACTION)
        far = _far_columns(far & (measurable != 0), block, inputs.prev.shape, 2 * window.halo)
    if inputs.max_misfit > 0:
        misfit = _misfit_energy(projected, nx[inner], ny[inner], bx, by, rx, ry, window, block)
        allowed = cv2.addWeighted(sxx, inputs.max_misfit, syy, inputs.max_misfit, 0.0)
        cv2.bitwise_and(measurable, cv2.compare(misfit, allowed, cv2.CMP_LE), dst=measurable)
    out.trusted[block.core] = measurable
    return far


def _far_columns(far: Array, block: Block, shape: tuple[int, ...], margin: int) -> Array:
    """Columns of the block holding a far pixel, ignoring a ``margin`` px band along the image edges."""
    height, width = shape[0], shape[1]
    top = max(0, margin - block.rows.start)
    bottom = max(0, min(far.shape[0], height - margin - block.rows.start))
    columns: Array = np.any(far[top:bottom], axis=0) if bottom > top else np.zeros(far.shape[1], bool)
    columns[:max(0, margin - block.cols.start)] = False
    columns[max(0, width - margin - block.cols.start):] = False
    return columns


def _textured(sxx: Array, sxy: Array, syy: Array, regularisation: float, min_eigen: float) -> Array:
    """255 where the smaller eigenvalue of the (unregularised) windowed tensor is >= ``min_eigen``."""
    spread = cv2.magnitude(cv2.addWeighted(sxx, 0.5, syy, -0.5, 0.0), sxy)
    margin = cv2.addWeighted(sxx, 0.5, syy, 0.5, -(min_eigen + regularisation))
    mask: Array = cv2.compare(margin, spread, cv2.CMP_GE)
    return mask


def _misfit_energy(
    projected: Array, nx: Array, ny: Array, bx: Array, by: Array,
    ux: Array, uy: Array, window: Window, block: Block,
) -> Array:
    """Regularised least-squares residual at the solution: sum W^2 projected^2 + reg |n|^2 - u.b."""
    energy = window.sum(cv2.multiply(projected, projected), block)
    shift_sq = cv2.multiply(nx, nx)
    cv2.accumulateProduct(ny, ny, shift_sq)
    cv2.scaleAdd(shift_sq, window.regularisation, energy, dst=energy)
    explained = cv2.multiply(ux, bx)
    cv2.accumulateProduct(uy, by, explained)
    return cv2.subtract(energy, explained)


def full_res_passes(inputs: FullResInputs, ux: Array, uy: Array, passes: int) -> FullResOutputs:
    """Whole-pixel passes at full resolution: every strip once, then, up to ``passes`` in all, again
    where the linearisation had to reach further than ``REFINE_FRACTION`` px (a poor start from the
    coarse levels), from the better estimate: on the strip's rows, over runs of 32 px column tiles."""
    out = FullResOutputs.like(ux)
    shape, halo = inputs.prev.shape, inputs.window.halo

    def solve(blocks: list[Block], start_x: Array, start_y: Array, last: bool) -> list[Block]:
        pending = []
        for block in blocks:
            far = integer_block(inputs, block, start_x, start_y, out, report_far=not last)
            if far is not None:
                pending += column_runs(block, far, _REFINE_TILE, shape, halo)
        return pending

    pending = solve(list(strips(shape, halo)), ux, uy, last=passes == 1)
    for index in range(1, passes):
        if not pending:
            break
        pending = solve(pending, out.ux.copy(), out.uy.copy(), last=index == passes - 1)
    return out
