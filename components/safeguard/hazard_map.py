"""A GESTALT-like local hazard map from a depth (or disparity) image, as pure numpy.

The pixels are back-projected to 3-D points in the rover body frame (x forward, y left, z up, origin on
the ground under the rover centre), levelled with the body's roll and pitch when given (so a slope's
tilt is measured from gravity, not from the rover's own lean) and binned into square cells on the
ground; each cell is summarised by its point centroid and a quantile of its heights
(`cell_height_quantile`: the median shrugs off stereo mismatches but reads a rock top low, a higher
quantile keeps most of the top). Each cell is then
judged over patches around it, as MER's GESTALT does with rover-sized patches:

- a least-squares plane z = a + b x + c y is fitted to the cell heights of a rover-sized patch (7x7
  cells = 1.4 m by default): `tilt_deg` is the angle of its normal from vertical;
- `step_m` is the height range about that plane of the cells close by (3x3), highest minus lowest, so
  a rock or a ledge shows its height while a smooth slope does not; `roughness_m` is their RMS;
- each of the three gives a goodness: 1 up to `safe_fraction` of its limit, falling linearly to 0 at
  the limit; the cell's `goodness` is the smallest (0 = impassable).

Cells with too few points are unknown (NaN). The grid convention is `fsw.msgs.nav.HazardMap`'s: rows
along body x from `origin_x_m`, columns along body y from `origin_y_m`, both the lower corner of cell
(0, 0), so cell (i, j) is centred at (origin_x + (i + 0.5) res, origin_y + (j + 0.5) res).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class CameraMount:
    """Where the (left) camera sits on the rover: optical centre `height_m` above the ground, `x_m`
    forward and `y_m` left of the body origin, looking forward tilted down by `pitch_down_rad`."""

    height_m: float
    pitch_down_rad: float
    x_m: float = 0.0
    y_m: float = 0.0

    def __post_init__(self) -> None:
        for name in ("height_m", "pitch_down_rad", "x_m", "y_m"):
            if not math.isfinite(getattr(self, name)):
                raise ValueError(f"CameraMount.{name} must be finite, got {getattr(self, name)}")
        if not -math.pi / 2 <= self.pitch_down_rad <= math.pi / 2:
            raise ValueError(f"CameraMount.pitch_down_rad must be in [-pi/2, pi/2], got {self.pitch_down_rad}")

    def rotation_body_from_camera(self) -> FloatArray:
        """Camera (x right, y down, z forward) to body (x forward, y left, z up) rotation."""
        c, s = math.cos(self.pitch_down_rad), math.sin(self.pitch_down_rad)
        z_axis = np.array([c, 0.0, -s])
        x_axis = np.array([0.0, -1.0, 0.0])
        y_axis = np.cross(z_axis, x_axis)
        return np.column_stack([x_axis, y_axis, z_axis])


@dataclass(frozen=True)
class HazardGrid:
    """The cells judged: `resolution_m` squares from `x_min_m` to `x_max_m` ahead, `half_width_m` to each
    side."""

    resolution_m: float = 0.2
    x_min_m: float = 0.8
    x_max_m: float = 7.0
    half_width_m: float = 3.6

    def __post_init__(self) -> None:
        if not (self.resolution_m > 0 and math.isfinite(self.resolution_m)):
            raise ValueError(f"HazardGrid.resolution_m must be > 0, got {self.resolution_m}")
        if not self.x_max_m > self.x_min_m:
            raise ValueError(f"HazardGrid: x_max_m ({self.x_max_m}) must exceed x_min_m ({self.x_min_m})")
        if not self.half_width_m > 0:
            raise ValueError(f"HazardGrid.half_width_m must be > 0, got {self.half_width_m}")

    @property
    def shape(self) -> tuple[int, int]:
        rows = math.ceil((self.x_max_m - self.x_min_m) / self.resolution_m - 1e-9)
        cols = math.ceil(2.0 * self.half_width_m / self.resolution_m - 1e-9)
        return rows, cols

    @property
    def origin(self) -> tuple[float, float]:
        return self.x_min_m, -self.half_width_m


@dataclass(frozen=True)
class HazardLimits:
    """What the rover can cross: steps and slopes up to these limits; goodness starts falling at
    `safe_fraction` of each. The ground plane of a cell is fitted over the square of cells within
    `plane_radius_cells` (3: 7x7 cells, 1.4 m at 0.2 m cells, about the rover's footprint, so the tilt is
    close to the one the body would take there); step and
    roughness are taken over the cells within `step_radius_cells` (1: 3x3) about that plane. A cell
    counts when it holds `min_cell_points` points; it is known when it counts and so do `min_cells` of
    its plane patch. A cell's height is the `cell_height_quantile` of its points' heights (0.5: the
    median)."""

    max_step_m: float = 0.3
    max_tilt_deg: float = 25.0
    max_roughness_m: float = 0.1
    safe_fraction: float = 0.5
    min_cell_points: int = 3
    min_cells: int = 10
    plane_radius_cells: int = 3
    step_radius_cells: int = 1
    cell_height_quantile: float = 0.5

    def __post_init__(self) -> None:
        for name in ("max_step_m", "max_tilt_deg", "max_roughness_m"):
            value = getattr(self, name)
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"HazardLimits.{name} must be a finite number > 0, got {value}")
        if not 0 <= self.safe_fraction < 1:
            raise ValueError(f"HazardLimits.safe_fraction must be in [0, 1), got {self.safe_fraction}")
        if not 0.0 <= self.cell_height_quantile <= 1.0:
            raise ValueError(f"HazardLimits.cell_height_quantile must be in [0, 1], got {self.cell_height_quantile}")
        if self.min_cell_points < 1:
            raise ValueError(f"HazardLimits.min_cell_points must be >= 1, got {self.min_cell_points}")
        for name in ("plane_radius_cells", "step_radius_cells"):
            if not 1 <= getattr(self, name) <= 5:
                raise ValueError(f"HazardLimits.{name} must be in [1, 5], got {getattr(self, name)}")
        patch = (2 * self.plane_radius_cells + 1) ** 2
        if not 3 <= self.min_cells <= patch:
            raise ValueError(f"HazardLimits.min_cells must be in [3, {patch}] (a plane over the patch), got "
                             f"{self.min_cells}")


@dataclass(frozen=True)
class HazardCells:
    """The fields of a `fsw.msgs.nav.HazardMap`, plus the number of points seen per cell."""

    resolution_m: float
    origin_x_m: float
    origin_y_m: float
    step_m: FloatArray
    tilt_deg: FloatArray
    roughness_m: FloatArray
    goodness: FloatArray
    points: NDArray[np.int64]

    def cell_centres(self) -> tuple[FloatArray, FloatArray]:
        """Body-frame x (per row) and y (per column) of the cell centres."""
        rows, cols = self.goodness.shape
        xs = self.origin_x_m + (np.arange(rows, dtype=np.float64) + 0.5) * self.resolution_m
        ys = self.origin_y_m + (np.arange(cols, dtype=np.float64) + 0.5) * self.resolution_m
        return xs.astype(np.float64), ys.astype(np.float64)


def _check_image(name: str, image: np.ndarray) -> FloatArray:
    arr = np.asarray(image)
    if arr.ndim != 2 or arr.shape[0] < 2 or arr.shape[1] < 2:
        raise ValueError(f"{name}: expected a 2-D image of at least 2x2, got shape {arr.shape}")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name}: expected numbers, got dtype {arr.dtype}")
    return arr.astype(np.float64, copy=False)


def _check_intrinsics(fx: float, fy: float, cx: float, cy: float) -> None:
    for name, value in (("fx", fx), ("fy", fy)):
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"intrinsics: {name} must be a finite number > 0, got {value}")
    for name, value in (("cx", cx), ("cy", cy)):
        if not math.isfinite(value):
            raise ValueError(f"intrinsics: {name} must be finite, got {value}")


def depth_from_disparity(disparity: np.ndarray, *, fx: float, baseline_m: float,
                         min_disparity_px: float = 0.5) -> FloatArray:
    """Depth Z = fx baseline / d (metres along the optical axis); NaN where d < `min_disparity_px`."""
    disp = _check_image("depth_from_disparity: disparity", disparity)
    if not (math.isfinite(fx) and fx > 0):
        raise ValueError(f"depth_from_disparity: fx must be a finite number > 0, got {fx}")
    if not (math.isfinite(baseline_m) and baseline_m > 0):
        raise ValueError(f"depth_from_disparity: baseline_m must be a finite number > 0, got {baseline_m}")
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = np.where(disp >= min_disparity_px, fx * baseline_m / disp, np.nan)
    return depth


def level_from_body(roll_rad: float, pitch_rad: float) -> FloatArray:
    """Rotation from the body frame to the level frame (same heading, z along gravity's up): the body
    attitude R = Rz(yaw) Ry(pitch) Rx(roll) without its yaw (positive pitch = nose down)."""
    for name, value in (("roll_rad", roll_rad), ("pitch_rad", pitch_rad)):
        if not math.isfinite(value):
            raise ValueError(f"level_from_body: {name} must be finite, got {value}")
    cp, sp = math.cos(pitch_rad), math.sin(pitch_rad)
    cr, sr = math.cos(roll_rad), math.sin(roll_rad)
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return ry @ rx


def points_from_depth(depth: np.ndarray, *, fx: float, fy: float, cx: float, cy: float, mount: CameraMount,
                      stride: int = 1, near_stride: int | None = None, max_range_m: float = 30.0,
                      attitude: tuple[float, float] = (0.0, 0.0)) -> FloatArray:
    """Points (N, 3) of the valid pixels (finite, 0 < Z <= `max_range_m`) in the body frame, or with
    the body's `attitude` (roll, pitch in rad) in the level frame (heading-aligned, z up along gravity),
    where a slope's tilt is the slope itself whatever the rover's own lean. Every `stride`-th pixel in
    each direction; below the principal point's row (the near ground of a camera tilted down, where a
    cell holds hundreds of pixels) every `near_stride`-th (default: `stride`)."""
    z_img = _check_image("points_from_depth: depth", depth)
    _check_intrinsics(fx, fy, cx, cy)
    near = stride if near_stride is None else near_stride
    if stride < 1 or near < 1:
        raise ValueError(f"points_from_depth: stride and near_stride must be >= 1, got {stride}, {near}")
    split = min(max(int(math.ceil(cy)), 0), z_img.shape[0])
    vs_parts, us_parts = [], []
    for first, last, step in ((0, split, stride), (split, z_img.shape[0], near)):
        z_sub = z_img[first:last:step, ::step]
        rows, cols = np.nonzero(np.isfinite(z_sub) & (z_sub > 0) & (z_sub <= max_range_m))
        vs_parts.append(first + rows * step)
        us_parts.append(cols * step)
    v = np.concatenate(vs_parts)
    u = np.concatenate(us_parts)
    z = z_img[v, u]
    cam = np.empty((len(z), 3))
    cam[:, 0] = (u - cx) / fx * z
    cam[:, 1] = (v - cy) / fy * z
    cam[:, 2] = z
    body: FloatArray = cam @ mount.rotation_body_from_camera().T
    body += np.array([mount.x_m, mount.y_m, mount.height_m])
    if attitude != (0.0, 0.0):
        body = body @ level_from_body(*attitude).T
    return body


def _box(grid: FloatArray, radius: int) -> FloatArray:
    """Sum over each cell's (2 radius + 1)^2 neighbourhood (zero outside), by an integral image."""
    rows, cols = grid.shape
    integral = np.zeros((rows + 2 * radius + 1, cols + 2 * radius + 1))
    integral[1:, 1:] = np.pad(grid, radius).cumsum(axis=0).cumsum(axis=1)
    k = 2 * radius + 1
    return integral[k:, k:] - integral[:-k, k:] - integral[k:, :-k] + integral[:-k, :-k]


def _goodness(value: FloatArray, limit: float, safe_fraction: float) -> FloatArray:
    safe = safe_fraction * limit
    return np.clip((limit - value) / (limit - safe), 0.0, 1.0)


def _cell_quantiles(flat: NDArray[np.int64], z: FloatArray, n_cells: int, q: float) -> FloatArray:
    """The `q` quantile of `z` per cell index (linear between order statistics, as numpy's default; NaN
    for empty cells), by one sort on cell + normalised height."""
    quantiles = np.full(n_cells, np.nan)
    if len(z) == 0:
        return quantiles
    low_z, span = float(z.min()), float(np.ptp(z))
    key = flat + 0.999 * (z - low_z) / (span if span > 0 else 1.0)
    order = np.argsort(key, kind="stable")
    cells_sorted = flat[order]
    z_sorted = z[order]
    starts = np.flatnonzero(np.r_[True, cells_sorted[1:] != cells_sorted[:-1]])
    counts = np.diff(np.r_[starts, len(z_sorted)])
    rank = q * (counts - 1)
    below = np.floor(rank).astype(np.int64)
    above = np.minimum(below + 1, counts - 1)
    frac = rank - below
    quantiles[cells_sorted[starts]] = (1.0 - frac) * z_sorted[starts + below] + frac * z_sorted[starts + above]
    return quantiles


def hazard_cells_from_points(points: np.ndarray, *, grid: HazardGrid | None = None,
                             limits: HazardLimits | None = None) -> HazardCells:
    """Judge every cell of `grid` from body-frame points (N, 3): step, tilt, roughness and goodness.

    Each cell is summarised by its point centroid (x, y) and the `limits.cell_height_quantile` of its
    heights (robust to stereo outliers below 1);
    the patch plane is fitted to the known cells of the patch, and step/roughness are the range/RMS of
    their heights about it.
    """
    grid = grid or HazardGrid()
    limits = limits or HazardLimits()
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"hazard_cells_from_points: points must have shape (N, 3), got {pts.shape}")
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    rows, cols = grid.shape
    ox, oy = grid.origin
    res = grid.resolution_m
    ii = np.floor((pts[:, 0] - ox) / res).astype(np.int64)
    jj = np.floor((pts[:, 1] - oy) / res).astype(np.int64)
    inside = (ii >= 0) & (ii < rows) & (jj >= 0) & (jj < cols)
    pts, flat = pts[inside], ii[inside] * cols + jj[inside]
    n_cells = rows * cols
    count = np.bincount(flat, minlength=n_cells).reshape(rows, cols)
    cell_ok = count >= limits.min_cell_points
    with np.errstate(divide="ignore", invalid="ignore"):
        cx = np.bincount(flat, weights=pts[:, 0], minlength=n_cells).reshape(rows, cols) / count
        cy = np.bincount(flat, weights=pts[:, 1], minlength=n_cells).reshape(rows, cols) / count
    cz = _cell_quantiles(flat, pts[:, 2], n_cells, limits.cell_height_quantile).reshape(rows, cols)
    w = cell_ok.astype(np.float64)
    x = np.where(cell_ok, cx, 0.0)
    y = np.where(cell_ok, cy, 0.0)
    z = np.where(cell_ok, cz, 0.0)

    rt, rs = limits.plane_radius_cells, limits.step_radius_cells
    n = _box(w, rt)
    px, py, pz = _box(x, rt), _box(y, rt), _box(z, rt)
    with np.errstate(divide="ignore", invalid="ignore"):
        mx, my, mz = px / n, py / n, pz / n
        cxx = _box(x * x, rt) - px * mx
        cxy = _box(x * y, rt) - px * my
        cyy = _box(y * y, rt) - py * my
        cxz = _box(x * z, rt) - px * mz
        cyz = _box(y * z, rt) - py * mz
        det = cxx * cyy - cxy * cxy
        well_posed = (n >= 3) & (det > 1e-6 * res**4)
        b = np.where(well_posed, (cyy * cxz - cxy * cyz) / det, 0.0)
        c = np.where(well_posed, (cxx * cyz - cxy * cxz) / det, 0.0)
    mx, my, mz = (np.where(well_posed, m, 0.0) for m in (mx, my, mz))
    tilt = np.degrees(np.arctan(np.hypot(b, c)))

    top = np.full((rows, cols), -np.inf)
    bottom = np.full((rows, cols), np.inf)
    squares = np.zeros((rows, cols))
    n_step = np.zeros((rows, cols))
    pw, pxx, pyy, pzz = (np.pad(a, rs) for a in (w, x, y, z))
    for di in range(-rs, rs + 1):
        for dj in range(-rs, rs + 1):
            window = (slice(rs + di, rs + di + rows), slice(rs + dj, rs + dj + cols))
            seen = pw[window] > 0
            height = pzz[window] - (mz + b * (pxx[window] - mx) + c * (pyy[window] - my))
            top = np.where(seen, np.maximum(top, height), top)
            bottom = np.where(seen, np.minimum(bottom, height), bottom)
            squares += np.where(seen, height * height, 0.0)
            n_step += seen
    step = top - bottom
    with np.errstate(divide="ignore", invalid="ignore"):
        roughness = np.sqrt(squares / n_step)

    known = (n >= limits.min_cells) & (n_step >= 3) & cell_ok & well_posed
    goodness = np.minimum.reduce([
        _goodness(step, limits.max_step_m, limits.safe_fraction),
        _goodness(tilt, limits.max_tilt_deg, limits.safe_fraction),
        _goodness(roughness, limits.max_roughness_m, limits.safe_fraction),
    ])
    nan = np.nan
    return HazardCells(
        resolution_m=res, origin_x_m=ox, origin_y_m=oy,
        step_m=np.where(known, step, nan), tilt_deg=np.where(known, tilt, nan),
        roughness_m=np.where(known, roughness, nan), goodness=np.where(known, goodness, nan),
        points=count.astype(np.int64),
    )


def hazard_map_from_depth(depth: np.ndarray, *, fx: float, fy: float, cx: float, cy: float, mount: CameraMount,
                          grid: HazardGrid | None = None, limits: HazardLimits | None = None, stride: int = 1,
                          near_stride: int | None = None, max_range_m: float = 30.0,
                          attitude: tuple[float, float] = (0.0, 0.0)) -> HazardCells:
    """The hazard map seen in a depth image (metres along the optical axis; NaN, inf or <= 0 = no data),
    in the level frame of a body with `attitude` (roll, pitch; zero: the body frame)."""
    points = points_from_depth(depth, fx=fx, fy=fy, cx=cx, cy=cy, mount=mount, stride=stride,
                               near_stride=near_stride, max_range_m=max_range_m, attitude=attitude)
    return hazard_cells_from_points(points, grid=grid, limits=limits)


def hazard_map_from_disparity(disparity: np.ndarray, *, fx: float, fy: float, cx: float, cy: float,
                              baseline_m: float, mount: CameraMount, grid: HazardGrid | None = None,
                              limits: HazardLimits | None = None, stride: int = 1, near_stride: int | None = None,
                              min_disparity_px: float = 0.5, attitude: tuple[float, float] = (0.0, 0.0)
                              ) -> HazardCells:
    """The hazard map seen in a left-camera disparity image (pixels; below `min_disparity_px` = no data)."""
    depth = depth_from_disparity(disparity, fx=fx, baseline_m=baseline_m, min_disparity_px=min_disparity_px)
    return hazard_map_from_depth(depth, fx=fx, fy=fy, cx=cx, cy=cy, mount=mount, grid=grid, limits=limits,
                                 stride=stride, near_stride=near_stride, attitude=attitude)
