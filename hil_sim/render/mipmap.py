"""Image pyramids packed into one flat array, so numba kernels can index any level cheaply.

Two kinds:

- max mipmap of a heightfield's cells (level 0: the max of each cell's four corner heights, which
  bounds the bilinear patch; level L: the max over 2^L x 2^L cells), for empty-space skipping;
- average mipmap of a texture (level L texel = mean of 2x2 texels of level L - 1), for filtering
  texture lookups by the pixel footprint (trilinear sampling) so that textures do not alias.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit, prange

FloatArray = np.ndarray


@dataclass(frozen=True)
class MipChain:
    """Levels stored back to back: level L is `flat[offsets[L]: offsets[L] + heights[L] * widths[L]]`,
    row-major."""

    flat: FloatArray
    offsets: np.ndarray
    widths: np.ndarray
    heights: np.ndarray

    @property
    def levels(self) -> int:
        return int(self.offsets.shape[0])

    def level(self, index: int) -> FloatArray:
        """A 2D view of one level."""
        start = int(self.offsets[index])
        h, w = int(self.heights[index]), int(self.widths[index])
        return self.flat[start : start + h * w].reshape(h, w)


def _level_shapes(height: int, width: int, stop_at_one: bool) -> list[tuple[int, int]]:
    """Level sizes, halving (rounding up) until 1x1 (stop_at_one) or until the smaller side is 1."""
    shapes = [(height, width)]

    def more(shape: tuple[int, int]) -> bool:
        return shape != (1, 1) if stop_at_one else min(shape) > 1

    while more(shapes[-1]):
        h, w = shapes[-1]
        shapes.append(((h + 1) // 2, (w + 1) // 2))
    return shapes


def _allocate(shapes: list[tuple[int, int]]) -> MipChain:
    sizes = [h * w for h, w in shapes]
    offsets = np.concatenate(([0], np.cumsum(sizes)[:-1])).astype(np.int64)
    return MipChain(
        np.empty(int(sum(sizes)), dtype=np.float32),
        offsets,
        np.array([w for _, w in shapes], dtype=np.int64),
        np.array([h for h, _ in shapes], dtype=np.int64),
    )


@njit(cache=True, fastmath=False, parallel=True)
def _cell_max(heights: FloatArray, out: FloatArray) -> None:
    ny, nx = heights.shape
    for i in prange(ny - 1):
        for j in range(nx - 1):
            out[i * (nx - 1) + j] = max(
                max(heights[i, j], heights[i, j + 1]), max(heights[i + 1, j], heights[i + 1, j + 1])
            )


@njit(cache=True, fastmath=False, parallel=True)
def _reduce_level(flat: FloatArray, src: int, sh: int, sw: int, dst: int, dh: int, dw: int, use_max: bool) -> None:
    """Level dst from level src by 2x2 max or mean (edge texels repeat where the source is odd)."""
    for i in prange(dh):
        i0 = 2 * i
        i1 = min(2 * i + 1, sh - 1)
        for j in range(dw):
            j0 = 2 * j
            j1 = min(2 * j + 1, sw - 1)
            a = flat[src + i0 * sw + j0]
            b = flat[src + i0 * sw + j1]
            c = flat[src + i1 * sw + j0]
            d = flat[src + i1 * sw + j1]
            if use_max:
                flat[dst + i * dw + j] = max(max(a, b), max(c, d))
            else:
                flat[dst + i * dw + j] = 0.25 * (a + b + c + d)


def _fill_levels(chain: MipChain, use_max: bool) -> None:
    for level in range(1, chain.levels):
        _reduce_level(
            chain.flat,
            int(chain.offsets[level - 1]), int(chain.heights[level - 1]), int(chain.widths[level - 1]),
            int(chain.offsets[level]), int(chain.heights[level]), int(chain.widths[level]),
            use_max,
        )


def build_max_mip(heights: FloatArray) -> MipChain:
    """Max mipmap of the cells of a vertex heightfield (ny, nx) -> levels down to a single node."""
    ny, nx = heights.shape
    if ny < 2 or nx < 2:
        raise ValueError(f"build_max_mip: heightfield needs at least 2x2 vertices, got {heights.shape}")
    chain = _allocate(_level_shapes(ny - 1, nx - 1, stop_at_one=True))
    _cell_max(np.ascontiguousarray(heights, dtype=np.float32), chain.flat)
    _fill_levels(chain, use_max=True)
    return chain


def build_average_mip(texture: FloatArray) -> MipChain:
    """Average (box-filter) mipmap of a 2D texture down to a level whose smaller side is 1."""
    if texture.ndim != 2 or min(texture.shape) < 1:
        raise ValueError(f"build_average_mip: expected a non-empty 2D texture, got shape {texture.shape}")
    chain = _allocate(_level_shapes(texture.shape[0], texture.shape[1], stop_at_one=False))
    chain.flat[: texture.size] = np.ascontiguousarray(texture, dtype=np.float32).ravel()
    _fill_levels(chain, use_max=False)
    return chain
