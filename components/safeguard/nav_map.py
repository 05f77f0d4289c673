"""The local navigation map: rover-centred hazard maps fused into a world-frame traversability grid,
and the arcs ahead judged on it (MER's GESTALT arc evaluation).

The map remembers what the camera saw, so a rock that has slipped under the camera's field of view
(the NavCam sees the ground only from about 1.3 m ahead) still blocks the arcs that would hit it.
Each observation of a cell is weighted by how close it was seen (stereo is better up close) and older
evidence fades by `forget` per new observation, so one noisy far look does not outvote near ones.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]

UNKNOWN_PCT = 255


@dataclass(frozen=True)
class Pose2D:
    """Planar pose in the world frame: x east, y north (m), yaw counter-clockwise from east (rad)."""

    x: float
    y: float
    yaw: float

    def to_world(self, bx: FloatArray, by: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Body-frame (x forward, y left) points to world coordinates."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * bx - s * by, self.y + s * bx + c * by


def yaw_from_quaternion(x: float, y: float, z: float, w: float) -> float:
    """Heading (rotation about world z) of a body-to-world quaternion (x, y, z, w), Z-Y-X convention."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def roll_pitch_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float]:
    """(roll, pitch) of a unit body-to-world quaternion (x, y, z, w), R = Rz(yaw) Ry(pitch) Rx(roll)."""
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    return roll, pitch


class TraversabilityGrid:
    """A square world-frame grid of goodness (NaN unknown) that follows the rover (re-centres in whole
    cells when the rover comes within `recentre_margin_m` of an edge)."""

    def __init__(self, *, resolution_m: float = 0.2, size_m: float = 30.0, recentre_margin_m: float = 8.0,
                 forget: float = 0.7, range_scale_m: float = 2.5) -> None:
        if not (resolution_m > 0 and math.isfinite(resolution_m)):
            raise ValueError(f"TraversabilityGrid: resolution_m must be > 0, got {resolution_m}")
        if not size_m >= 10 * resolution_m:
            raise ValueError(f"TraversabilityGrid: size_m must be >= 10 cells, got {size_m}")
        if not 0 <= recentre_margin_m < size_m / 2:
            raise ValueError(f"TraversabilityGrid: recentre_margin_m must be in [0, size_m/2), got {recentre_margin_m}")
        if not 0 <= forget <= 1:
            raise ValueError(f"TraversabilityGrid: forget must be in [0, 1], got {forget}")
        if not range_scale_m > 0:
            raise ValueError(f"TraversabilityGrid: range_scale_m must be > 0, got {range_scale_m}")
        self.resolution_m = resolution_m
        self.cells = int(round(size_m / resolution_m))
        self.margin_m = recentre_margin_m
        self.forget = forget
        self.range_scale_m = range_scale_m
        self.goodness = np.full((self.cells, self.cells), np.nan)
        self.weight = np.zeros((self.cells, self.cells))
        self.origin_x = -0.5 * self.cells * resolution_m
        self.origin_y = -0.5 * self.cells * resolution_m
        self.observations = 0

    @property
    def size_m(self) -> float:
        return self.cells * self.resolution_m

    def indices(self, xs: FloatArray, ys: FloatArray) -> tuple[NDArray[np.int64], NDArray[np.int64], NDArray[np.bool_]]:
        """Cell indices of world points and whether each lies on the grid."""
        ii = np.floor((np.asarray(xs) - self.origin_x) / self.resolution_m).astype(np.int64)
        jj = np.floor((np.asarray(ys) - self.origin_y) / self.resolution_m).astype(np.int64)
        inside = (ii >= 0) & (ii < self.cells) & (jj >= 0) & (jj < self.cells)
        return ii, jj, inside

    def recentre(self, x: float, y: float) -> bool:
        """Shift the grid (whole cells) so (x, y) is near its centre if it came close to an edge."""
        lo_x, lo_y = x - self.origin_x, y - self.origin_y
        size = self.size_m
        if min(lo_x, lo_y) >= self.margin_m and max(lo_x, lo_y) <= size - self.margin_m:
            return False
        shift_i = int(round((x - (self.origin_x + 0.5 * size)) / self.resolution_m))
        shift_j = int(round((y - (self.origin_y + 0.5 * size)) / self.resolution_m))
        self.goodness = _shift(self.goodness, shift_i, shift_j, np.nan)
        self.weight = _shift(self.weight, shift_i, shift_j, 0.0)
        self.origin_x += shift_i * self.resolution_m
        self.origin_y += shift_j * self.resolution_m
        return True

    def fuse(self, goodness: np.ndarray, *, origin_x_m: float, origin_y_m: float, resolution_m: float,
             pose: Pose2D) -> int:
        """Fuse one rover-centred hazard map (HazardMap convention: rows along body x, columns along
        body y, origin = lower corner of cell (0, 0)) seen from `pose`. Returns the cells updated."""
        g = np.asarray(goodness, dtype=np.float64)
        if g.ndim != 2:
            raise ValueError(f"TraversabilityGrid.fuse: goodness must be 2-D, got shape {g.shape}")
        if not (resolution_m > 0 and math.isfinite(resolution_m)):
            raise ValueError(f"TraversabilityGrid.fuse: resolution_m must be > 0, got {resolution_m}")
        self.recentre(pose.x, pose.y)
        rows, cols = np.nonzero(np.isfinite(g))
        if len(rows) == 0:
            return 0
        values = g[rows, cols]
        quarter = 0.25 * resolution_m
        sub = np.array([[-quarter, -quarter], [-quarter, quarter], [quarter, -quarter], [quarter, quarter]])
        bx = (origin_x_m + (rows + 0.5) * resolution_m)[:, None] + sub[None, :, 0]
        by = (origin_y_m + (cols + 0.5) * resolution_m)[:, None] + sub[None, :, 1]
        wx, wy = pose.to_world(bx.ravel(), by.ravel())
        ii, jj, inside = self.indices(wx, wy)
        flat = (ii * self.cells + jj)[inside]
        obs_g = np.repeat(values, 4)[inside]
        obs_r = np.hypot(bx.ravel(), by.ravel())[inside]
        n = self.cells * self.cells
        seen_g = np.full(n, np.inf)
        seen_r = np.full(n, np.inf)
        np.minimum.at(seen_g, flat, obs_g)
        np.minimum.at(seen_r, flat, obs_r)
        cells = np.flatnonzero(np.isfinite(seen_g))
        w_new = 1.0 / (1.0 + (seen_r[cells] / self.range_scale_m) ** 2)
        g_flat = self.goodness.reshape(-1)
        w_flat = self.weight.reshape(-1)
        w_old = self.forget * w_flat[cells]
        g_old = np.where(np.isfinite(g_flat[cells]), g_flat[cells], 0.0)
        total = w_old + w_new
        g_flat[cells] = (w_old * g_old + w_new * seen_g[cells]) / total
        w_flat[cells] = total
        self.observations += 1
        return len(cells)

    def sample(self, xs: FloatArray, ys: FloatArray) -> FloatArray:
        """Goodness at world points (NaN where unknown or off the grid)."""
        ii, jj, inside = self.indices(xs, ys)
        out = np.full(np.shape(ii), np.nan)
        out[inside] = self.goodness[ii[inside], jj[inside]]
        return out

    def known_cells(self) -> int:
        return int(np.isfinite(self.goodness).sum())

    def to_percent(self) -> NDArray[np.uint8]:
        """The grid as `NavigationMap.goodness_pct` (0..100, 255 unknown)."""
        pct = np.full(self.goodness.shape, UNKNOWN_PCT, dtype=np.uint8)
        known = np.isfinite(self.goodness)
        pct[known] = np.clip(np.round(self.goodness[known] * 100.0), 0, 100).astype(np.uint8)
        return pct


def _shift(grid: FloatArray, di: int, dj: int, fill: float) -> FloatArray:
    """out[i, j] = grid[i + di, j + dj], `fill` where that falls outside."""
    out = np.full_like(grid, fill)
    rows, cols = grid.shape
    if abs(di) >= rows or abs(dj) >= cols:
        return out
    src_i = slice(max(di, 0), rows + min(di, 0))
    dst_i = slice(max(-di, 0), rows + min(-di, 0))
    src_j = slice(max(dj, 0), cols + min(dj, 0))
    dst_j = slice(max(-dj, 0), cols + min(-dj, 0))
    out[dst_i, dst_j] = grid[src_i, src_j]
    return out


def blocked_within(grid: TraversabilityGrid, pose: Pose2D, radius_m: float, *, min_goodness: float = 0.3) -> bool:
    """Whether any known cell within `radius_m` of the pose is below `min_goodness` (a point turn sweeps
    a disc of the footprint's half diagonal)."""
    if not (radius_m >= 0 and math.isfinite(radius_m)):
        raise ValueError(f"blocked_within: radius_m must be a finite number >= 0, got {radius_m}")
    res = grid.resolution_m
    span = np.arange(-radius_m, radius_m + 1e-9, 0.5 * res)
    dx, dy = np.meshgrid(span, span, indexing="ij")
    inside = np.hypot(dx, dy) <= radius_m
    g = grid.sample(pose.x + dx[inside], pose.y + dy[inside])
    return bool(np.any(np.isfinite(g) & (g < min_goodness)))


@dataclass(frozen=True)
class ArcGeometry:
    """How arcs are swept: the rover centre follows the arc; its swath is `half_width_m` each side; its
    front is `front_m` ahead of the centre; arcs are judged `length_m` beyond the front."""

    length_m: float = 3.0
    half_width_m: float = 0.8
    front_m: float = 0.8
    sample_m: float = 0.1

    def __post_init__(self) -> None:
        for name in ("length_m", "half_width_m", "sample_m"):
            if not (getattr(self, name) > 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"ArcGeometry.{name} must be a finite number > 0, got {getattr(self, name)}")
        if not (self.front_m >= 0 and math.isfinite(self.front_m)):
            raise ValueError(f"ArcGeometry.front_m must be >= 0, got {self.front_m}")


def arc_fan(count: int, max_curvature: float) -> list[float]:
    """`count` (odd) curvatures evenly from -max to +max, straight ahead in the middle."""
    if count < 1 or count % 2 == 0:
        raise ValueError(f"arc_fan: count must be odd and >= 1, got {count}")
    if not (max_curvature >= 0 and math.isfinite(max_curvature)):
        raise ValueError(f"arc_fan: max_curvature must be >= 0, got {max_curvature}")
    if count == 1:
        return [0.0]
    return [float(k) for k in np.linspace(-max_curvature, max_curvature, count)]


def arc_points(curvatures: FloatArray, distances: FloatArray, offsets: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Body-frame points (K, S, L) at arc length `distances` along each arc and `offsets` to its left."""
    k = np.asarray(curvatures, dtype=np.float64)[:, None, None]
    s = np.asarray(distances, dtype=np.float64)[None, :, None]
    lat = np.asarray(offsets, dtype=np.float64)[None, None, :]
    heading = k * s
    straight = np.abs(k) < 1e-9
    safe_k = np.where(straight, 1.0, k)
    cx = np.where(straight, s, np.sin(heading) / safe_k)
    cy = np.where(straight, 0.0, (1.0 - np.cos(heading)) / safe_k)
    px = cx - lat * np.sin(heading)
    py = cy + lat * np.cos(heading)
    return px, py


def arc_free_lengths(grid: TraversabilityGrid, pose: Pose2D, curvatures: list[float], *,
                     geometry: ArcGeometry | None = None, min_goodness: float = 0.3) -> FloatArray:
    """How far (m, measured from the rover's front) each arc can be driven before its swath meets a
    cell with goodness below `min_goodness`; `geometry.length_m` when none does. Unknown cells pass.

    The swath starts halfway along the rover's front half: what lies under the rear of the body cannot
    be hit driving forward, and is most often a stale or wrong map cell.
    """
    geo = geometry or ArcGeometry()
    if not 0 <= min_goodness <= 1:
        raise ValueError(f"arc_free_lengths: min_goodness must be in [0, 1], got {min_goodness}")
    if not curvatures:
        return np.zeros(0)
    distances = np.arange(0.5 * geo.front_m, geo.front_m + geo.length_m + 1e-9, geo.sample_m)
    n_lat = max(2, int(math.ceil(2.0 * geo.half_width_m / geo.sample_m)) + 1)
    offsets = np.linspace(-geo.half_width_m, geo.half_width_m, n_lat)
    bx, by = arc_points(np.asarray(curvatures), distances, offsets)
    wx, wy = pose.to_world(bx, by)
    g = grid.sample(wx, wy)
    blocked = np.any(np.isfinite(g) & (g < min_goodness), axis=2)
    hit = np.where(blocked.any(axis=1), np.argmax(blocked, axis=1), -1)
    free = np.where(hit >= 0, np.maximum(distances[np.maximum(hit, 0)] - geo.front_m, 0.0), geo.length_m)
    return np.minimum(free, geo.length_m)
