"""Cache-sized pieces of an image for the dense solver.

A pass over a 1024 x 1024 frame makes a dozen temporaries; done on the whole frame they stream
through memory, done on strips of ~64k pixels they stay in the CPU cache (about 2x faster). Each
piece carries a halo as wide as the window, so window sums over the piece are exact for its core.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from dataclasses import dataclass, field

import numpy as np

STRIP_PIXELS = 1 << 16


@dataclass(frozen=True)
class Block:
    """Core rows/cols to produce, read from ext rows/cols (core plus halo); ``inner`` = core within ext."""

    rows: slice
    cols: slice
    ext_rows: slice
    ext_cols: slice
    core: tuple[slice, slice] = field(init=False)
    ext: tuple[slice, slice] = field(init=False)
    inner: tuple[slice, slice] = field(init=False)

    def __post_init__(self) -> None:
        inner = (slice(self.rows.start - self.ext_rows.start, self.rows.stop - self.ext_rows.start),
                 slice(self.cols.start - self.ext_cols.start, self.cols.stop - self.ext_cols.start))
        object.__setattr__(self, "core", (self.rows, self.cols))
        object.__setattr__(self, "ext", (self.ext_rows, self.ext_cols))
        object.__setattr__(self, "inner", inner)


def _padded(start: int, stop: int, halo: int, size: int) -> slice:
    return slice(max(0, start - halo), min(size, stop + halo))


def strips(shape: tuple[int, ...], halo: int) -> Iterator[Block]:
    """Full-width strips of about ``STRIP_PIXELS`` pixels (at least 16 rows) covering the image."""
    height, width = shape[0], shape[1]
    rows = max(16, STRIP_PIXELS // width)
    for top in range(0, height, rows):
        bottom = min(height, top + rows)
        yield Block(slice(top, bottom), slice(0, width), _padded(top, bottom, halo, height), slice(0, width))


def column_runs(block: Block, columns: np.ndarray, tile: int, shape: tuple[int, ...], halo: int) -> list[Block]:
    """Blocks on ``block``'s rows covering its ``tile``-wide column tiles that hold a True in
    ``columns`` (one flag per column of the block); neighbouring tiles are merged into one block."""
    height, width = shape[0], shape[1]
    count = -(-len(columns) // tile)
    padded = np.zeros(count * tile, bool)
    padded[:len(columns)] = columns
    hit = np.flatnonzero(padded.reshape(count, tile).any(axis=1))
    if hit.size == 0:
        return []
    breaks = np.flatnonzero(np.diff(hit) > 1)
    starts, ends = hit[np.r_[0, breaks + 1]], hit[np.r_[breaks, hit.size - 1]] + 1
    blocks = []
    for first, last in zip(starts, ends, strict=True):
        left = block.cols.start + int(first) * tile
        right = min(block.cols.stop, block.cols.start + int(last) * tile)
        blocks.append(Block(block.rows, slice(left, right), _padded(block.rows.start, block.rows.stop, halo, height),
                            _padded(left, right, halo, width)))
    return blocks


@functools.lru_cache(maxsize=32)
def pixel_grids(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Full [H, W] arrays of pixel x and y coordinates (float32, read-only, cached): adding a flow to
    a same-shape array is about 3x faster than broadcasting a row or column."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float32)
    xs.flags.writeable = False
    ys.flags.writeable = False
    return xs, ys
