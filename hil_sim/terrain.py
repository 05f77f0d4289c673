"""Procedural Mars terrain: heightfield, rocks, soil patches and albedo, deterministic for a seed.

World frame ENU in metres (x east, y north, z up); the surface is z = h(x, y). The heightfield is a
regular grid of vertices (row index = y, column index = x) sampled bilinearly between vertices.

What is generated, and why:

- relief: multi-octave gradient noise (fBm) for gentle undulation, plus a ridged layer masked to some
  areas for steep slopes, plus optional explicit hills and ramps of a given slope (for slope tests);
- soil patches (`SoilType`): loose sand (smooth, rippled, dark, few rocks), bedrock (bright, rough) and
  regolith elsewhere, thresholded from low-frequency noise so the area fractions match the config;
- rocks: irregular half-buried domes rasterised into the heightfield, diameters drawn from the
  Golombek-Rapp rock-abundance model (cumulative fractional area F_k(D) = k exp(-q(k) D),
  q(k) = 1.79 + 0.152 / k), so there are many small rocks and few large ones;
- albedo: a grid (Mars-like reflectance, 0.15-0.3) plus a tileable 1/f detail texture evaluated
  continuously in world coordinates, so there is image texture at every scale, down to millimetres.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import overload

import numpy as np
from numba import njit, prange

FloatArray = np.ndarray

# Standard deviation of the gradient noise below (unit gradients, quintic fade), measured over 2e5
# samples; used to make amplitudes mean "approximate standard deviation in metres".
_PERLIN_STD = 0.2158

_SOIL_ALBEDO_BEDROCK = 0.29
_SOIL_ALBEDO_REGOLITH = 0.24
_SOIL_ALBEDO_SAND = 0.17

# Number of per-rock shape parameters stored in Terrain._rock_params (see _ROCK_* column indices).
_ROCK_X, _ROCK_Y, _ROCK_D, _ROCK_H, _ROCK_ANGLE, _ROCK_ASPECT = 0, 1, 2, 3, 4, 5
_ROCK_A2, _ROCK_P2, _ROCK_A3, _ROCK_P3, _ROCK_EXPONENT, _ROCK_ALBEDO = 6, 7, 8, 9, 10, 11
_ROCK_PARAM_COUNT = 12

# Physical bounds of the inputs. The numba kernels index the grid with int64 and do not bounds-check, so a
# value beyond them is refused here rather than left to crash the process (a rock of diameter 1e19 made
# the rasteriser write outside its arrays).
MAX_ROCK_DIAMETER_M = 20.0
"""Largest rock: Mars' largest mapped boulders are about this size; anything bigger is a hill."""
MAX_ROCK_HEIGHT_M = 10.0
"""Tallest rock above the ground."""
MIN_ROCK_DIAMETER_M = 0.02
"""Smallest generated rock: the rock count grows as 1 / rock_min_diameter_m."""
MAX_COORDINATE_M = 1e5
"""Terrain centres and features lie within 100 km of the site origin (float32 heights keep mm there)."""
MAX_WAVELENGTH_M = 1e4
"""Longest noise wavelength or patch scale (10 km; the octave count grows with its logarithm)."""
MAX_AMPLITUDE_M = 100.0
"""Largest relief or ridge amplitude (1-sigma height)."""
MAX_RIPPLE_AMPLITUDE_M = 1.0
"""Largest sand-ripple amplitude."""
MAX_FEATURE_M = 1e3
"""Largest hill radius and ramp length, width or top length."""
MAX_DETAIL_SIZE_PX = 4096
"""Largest albedo detail texture side (4096^2 float32 is 64 MiB)."""


def _check_range(owner: str, values: dict[str, float], low: float, high: float, *, open_low: bool = False) -> None:
    """Each value finite and in [low, high] (or (low, high] with `open_low`); ValueError naming it."""
    for name, value in values.items():
        inside = (value > low if open_low else value >= low) and value <= high
        if not (math.isfinite(value) and inside):
            bracket = "(" if open_low else "["
            raise ValueError(f"{owner}.{name} must be a finite number in {bracket}{low:g}, {high:g}], got {value}")


class SoilType(enum.IntEnum):
    """Terrain material under the wheels; values are the codes stored in `Terrain.soil`."""

    BEDROCK = 0
    REGOLITH = 1
    LOOSE_SAND = 2


@dataclass(frozen=True)
class Rock:
    """Ground truth for one rock: centre (x, y), diameter (the disc of this diameter contains the rock's
    footprint) and visible height above the local ground, all in metres."""

    x: float
    y: float
    diameter: float
    height: float


@dataclass(frozen=True)
class Hill:
    """A smooth bump (raised cosine) centred at (x_m, y_m) whose steepest slope is `max_slope_deg`."""

    x_m: float
    y_m: float
    radius_m: float
    max_slope_deg: float

    def __post_init__(self) -> None:
        _check_range("Hill", {"x_m": self.x_m, "y_m": self.y_m}, -MAX_COORDINATE_M, MAX_COORDINATE_M)
        _check_range("Hill", {"radius_m": self.radius_m}, 0.0, MAX_FEATURE_M, open_low=True)
        if not self.radius_m > 0:
            raise ValueError(f"Hill.radius_m must be > 0, got {self.radius_m}")
        if not 0 < self.max_slope_deg < 60:
            raise ValueError(f"Hill.max_slope_deg must be in (0, 60), got {self.max_slope_deg}")


@dataclass(frozen=True)
class Ramp:
    """A planar incline: starts at (x_m, y_m), climbs at `slope_deg` for `length_m` towards
    `heading_deg` (counter-clockwise from east), stays flat for `top_length_m`, then descends at the same
    slope. Full height over `width_m`, blended down to the ground over a shoulder of width_m / 4 each side."""

    x_m: float
    y_m: float
    heading_deg: float
    length_m: float
    width_m: float
    slope_deg: float
    top_length_m: float = 5.0

    def __post_init__(self) -> None:
        _check_range("Ramp", {"x_m": self.x_m, "y_m": self.y_m}, -MAX_COORDINATE_M, MAX_COORDINATE_M)
        _check_range("Ramp", {"heading_deg": self.heading_deg}, -3600.0, 3600.0)
        _check_range("Ramp", {"length_m": self.length_m, "width_m": self.width_m}, 0.0, MAX_FEATURE_M,
                     open_low=True)
        _check_range("Ramp", {"top_length_m": self.top_length_m}, 0.0, MAX_FEATURE_M)
        if not self.length_m > 0 or not self.width_m > 0:
            raise ValueError(f"Ramp length_m and width_m must be > 0, got {self.length_m}, {self.width_m}")
        if not 0 < self.slope_deg < 60:
            raise ValueError(f"Ramp.slope_deg must be in (0, 60), got {self.slope_deg}")
        if self.top_length_m < 0:
            raise ValueError(f"Ramp.top_length_m must be >= 0, got {self.top_length_m}")


@dataclass(frozen=True)
class TerrainConfig:
    """Everything that defines a terrain; the same config always gives the same terrain."""

    seed: int = 0
    size_x_m: float = 120.0
    size_y_m: float = 120.0
    resolution_m: float = 0.05
    center_x_m: float = 0.0
    center_y_m: float = 0.0
    # Gentle relief: fBm from relief_wavelength_m down to two grid cells.
    relief_amplitude_m: float = 0.8
    relief_wavelength_m: float = 40.0
    roughness: float = 0.45
    # Steep relief: ridged noise, present only where a low-frequency mask allows (ridge_coverage of area).
    ridge_amplitude_m: float = 0.5
    ridge_wavelength_m: float = 7.0
    ridge_coverage: float = 0.3
    hills: tuple[Hill, ...] = ()
    ramps: tuple[Ramp, ...] = ()
    # Rocks (Golombek-Rapp): k = total fractional area covered by rocks.
    rock_abundance_k: float = 0.06
    rock_min_diameter_m: float = 0.12
    rock_max_diameter_m: float = 2.0
    rock_height_ratio: float = 0.45
    sand_rock_factor: float = 0.1
    # Soil patches.
    sand_fraction: float = 0.15
    bedrock_fraction: float = 0.12
    soil_patch_scale_m: float = 15.0
    sand_ripple_amplitude_m: float = 0.02
    sand_ripple_wavelength_m: float = 0.9
    # Fine albedo texture: a tileable 1/f texture of detail_size_px^2 texels of detail_texel_m.
    texture_contrast: float = 0.35
    detail_texel_m: float = 0.0025
    detail_size_px: int = 1024

    def __post_init__(self) -> None:
        positive = {
            "size_x_m": self.size_x_m,
            "size_y_m": self.size_y_m,
            "resolution_m": self.resolution_m,
            "relief_wavelength_m": self.relief_wavelength_m,
            "ridge_wavelength_m": self.ridge_wavelength_m,
            "rock_min_diameter_m": self.rock_min_diameter_m,
            "rock_height_ratio": self.rock_height_ratio,
            "soil_patch_scale_m": self.soil_patch_scale_m,
            "sand_ripple_wavelength_m": self.sand_ripple_wavelength_m,
            "detail_texel_m": self.detail_texel_m,
        }
        for name, value in positive.items():
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"TerrainConfig.{name} must be a finite number > 0, got {value}")
        non_negative = {
            "relief_amplitude_m": self.relief_amplitude_m,
            "ridge_amplitude_m": self.ridge_amplitude_m,
            "rock_abundance_k": self.rock_abundance_k,
            "sand_ripple_amplitude_m": self.sand_ripple_amplitude_m,
            "texture_contrast": self.texture_contrast,
        }
        for name, value in non_negative.items():
            if not (value >= 0 and math.isfinite(value)):
                raise ValueError(f"TerrainConfig.{name} must be a finite number >= 0, got {value}")
        fractions = {
            "roughness": self.roughness,
            "ridge_coverage": self.ridge_coverage,
            "sand_rock_factor": self.sand_rock_factor,
            "sand_fraction": self.sand_fraction,
            "bedrock_fraction": self.bedrock_fraction,
        }
        for name, value in fractions.items():
            if not 0 <= value <= 1:
                raise ValueError(f"TerrainConfig.{name} must be in [0, 1], got {value}")
        if self.sand_fraction + self.bedrock_fraction > 1:
            raise ValueError(f"TerrainConfig.sand_fraction + bedrock_fraction must be <= 1, got "
                             f"{self.sand_fraction} + {self.bedrock_fraction}")
        if self.rock_abundance_k > 0.5:
            raise ValueError(f"TerrainConfig.rock_abundance_k must be <= 0.5, got {self.rock_abundance_k}")
        if self.rock_max_diameter_m <= self.rock_min_diameter_m:
            raise ValueError(f"TerrainConfig.rock_max_diameter_m must exceed rock_min_diameter_m, got "
                             f"{self.rock_max_diameter_m} <= {self.rock_min_diameter_m}")
        if self.resolution_m > min(self.size_x_m, self.size_y_m) / 4:
            raise ValueError(f"TerrainConfig.resolution_m is too coarse for the terrain size: got "
                             f"{self.resolution_m} m, at most a quarter of {min(self.size_x_m, self.size_y_m)} m")
        cells = (self.size_x_m / self.resolution_m + 1) * (self.size_y_m / self.resolution_m + 1)
        if cells > 40e6:
            raise ValueError(f"TerrainConfig gives {cells:.3g} grid vertices; the limit is 4e7")
        size = self.detail_size_px
        if size < 16 or size & (size - 1) or size > MAX_DETAIL_SIZE_PX:
            raise ValueError(f"TerrainConfig.detail_size_px must be a power of two in [16, {MAX_DETAIL_SIZE_PX}], "
                             f"got {size}")
        self._check_physical_bounds()

    def _check_physical_bounds(self) -> None:
        """The bounds the generation kernels can hold (see MAX_* above)."""
        owner = "TerrainConfig"
        _check_range(owner, {"center_x_m": self.center_x_m, "center_y_m": self.center_y_m},
                     -MAX_COORDINATE_M, MAX_COORDINATE_M)
        _check_range(owner, {"relief_wavelength_m": self.relief_wavelength_m,
                             "ridge_wavelength_m": self.ridge_wavelength_m,
                             "soil_patch_scale_m": self.soil_patch_scale_m,
                             "sand_ripple_wavelength_m": self.sand_ripple_wavelength_m}, 0.0, MAX_WAVELENGTH_M,
                     open_low=True)
        _check_range(owner, {"relief_amplitude_m": self.relief_amplitude_m,
                             "ridge_amplitude_m": self.ridge_amplitude_m}, 0.0, MAX_AMPLITUDE_M)
        _check_range(owner, {"sand_ripple_amplitude_m": self.sand_ripple_amplitude_m}, 0.0, MAX_RIPPLE_AMPLITUDE_M)
        _check_range(owner, {"rock_min_diameter_m": self.rock_min_diameter_m}, MIN_ROCK_DIAMETER_M,
                     MAX_ROCK_DIAMETER_M)
        _check_range(owner, {"rock_max_diameter_m": self.rock_max_diameter_m}, MIN_ROCK_DIAMETER_M,
                     MAX_ROCK_DIAMETER_M)
        _check_range(owner, {"rock_height_ratio": self.rock_height_ratio}, 0.0, 2.0, open_low=True)
        _check_range(owner, {"detail_texel_m": self.detail_texel_m}, 1e-4, 1.0)


def golombek_rapp_q(k: float) -> float:
    """Decay constant q(k) of the Golombek-Rapp model, in 1/m."""
    return 1.79 + 0.152 / k


def golombek_rapp_area_fraction(diameter_m: FloatArray | float, k: float) -> FloatArray | float:
    """Cumulative fractional area covered by rocks of diameter >= D: F_k(D) = k exp(-q(k) D)."""
    return k * np.exp(-golombek_rapp_q(k) * np.asarray(diameter_m))


# ----------------------------------------------------------------------------------------------------
# Noise kernels (numba).


@njit(cache=True, fastmath=False)
def _hash(ix: int, iy: int, seed: int) -> int:
    """32-bit integer hash of a lattice point, platform independent."""
    h = (ix * 374761393 + iy * 668265263 + (seed & 0xFFFFFFFF) * 362437) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    return h ^ (h >> 16)


_GRADIENT_X = np.cos(np.arange(16) * (2.0 * np.pi / 16.0))
_GRADIENT_Y = np.sin(np.arange(16) * (2.0 * np.pi / 16.0))


@njit(cache=True, fastmath=False)
def _gradient_noise(x: float, y: float, seed: int) -> float:
    """2D gradient (Perlin-style) noise with 16 hashed unit gradients and a quintic fade."""
    fx0 = math.floor(x)
    fy0 = math.floor(y)
    ix = int(fx0)
    iy = int(fy0)
    tx = x - fx0
    ty = y - fy0
    h00 = _hash(ix, iy, seed) & 15
    h10 = _hash(ix + 1, iy, seed) & 15
    h01 = _hash(ix, iy + 1, seed) & 15
    h11 = _hash(ix + 1, iy + 1, seed) & 15
    n00 = _GRADIENT_X[h00] * tx + _GRADIENT_Y[h00] * ty
    n10 = _GRADIENT_X[h10] * (tx - 1.0) + _GRADIENT_Y[h10] * ty
    n01 = _GRADIENT_X[h01] * tx + _GRADIENT_Y[h01] * (ty - 1.0)
    n11 = _GRADIENT_X[h11] * (tx - 1.0) + _GRADIENT_Y[h11] * (ty - 1.0)
    wx = tx * tx * tx * (tx * (tx * 6.0 - 15.0) + 10.0)
    wy = ty * ty * ty * (ty * (ty * 6.0 - 15.0) + 10.0)
    bottom = n00 + wx * (n10 - n00)
    top = n01 + wx * (n11 - n01)
    return bottom + wy * (top - bottom)


@njit(cache=True, fastmath=False, parallel=True)
def _fbm_grid(
    out: FloatArray,
    x0: float,
    y0: float,
    res: float,
    seed: int,
    wavelength: float,
    persistence: float,
    first: int,
    last: int,
    scale: float,
) -> None:
    """Fill `out[i, j]` with scale * fBm at (x0 + j res, y0 + i res): octaves first..last-1, octave o
    of wavelength / 2^o and amplitude persistence^o, each rotated and shifted so that the noise lattices
    of different octaves do not line up."""
    ny, nx = out.shape
    for i in prange(ny):
        y = y0 + i * res
        for j in range(nx):
            out[i, j] = 0.0
        for octave in range(first, last):
            frequency = (2.0**octave) / wavelength
            amplitude = scale * persistence**octave
            angle = 1.13 * octave + 0.37
            ca = math.cos(angle)
            sa = math.sin(angle)
            octave_seed = seed + 7919 * octave
            for j in range(nx):
                x = x0 + j * res
                u = (ca * x - sa * y) * frequency + 17.31 * octave
                v = (sa * x + ca * y) * frequency - 9.77 * octave
                out[i, j] += amplitude * _gradient_noise(u, v, octave_seed)


@njit(cache=True, fastmath=False, parallel=True)
def _ridge_grid(
    out: FloatArray, x0: float, y0: float, res: float, seed: int, wavelength: float, octaves: int
) -> None:
    """Ridged multifractal in [0, 1]: sharp crests and steep flanks."""
    ny, nx = out.shape
    norm = 0.0
    for octave in range(octaves):
        norm += 0.5**octave
    for i in prange(ny):
        y = y0 + i * res
        for j in range(nx):
            out[i, j] = 0.0
        for octave in range(octaves):
            frequency = (2.0**octave) / wavelength
            weight = 0.5**octave / norm
            angle = 1.13 * octave + 0.37
            ca = math.cos(angle)
            sa = math.sin(angle)
            octave_seed = seed + 7919 * octave
            for j in range(nx):
                x = x0 + j * res
                u = (ca * x - sa * y) * frequency + 17.31 * octave
                v = (sa * x + ca * y) * frequency - 9.77 * octave
                ridge = max(1.0 - abs(_gradient_noise(u, v, octave_seed)) / (2.2 * _PERLIN_STD), 0.0)
                out[i, j] += weight * ridge * ridge


@njit(cache=True, fastmath=False, parallel=True)
def _upsample(coarse: FloatArray, factor: int, out: FloatArray) -> None:
    """Bilinear interpolation of a grid sampled every `factor` vertices onto the full grid."""
    ny, nx = out.shape
    inv = 1.0 / factor
    for i in prange(ny):
        ci = i // factor
        fy = (i - ci * factor) * inv
        for j in range(nx):
            cj = j // factor
            fx = (j - cj * factor) * inv
            top = coarse[ci, cj] * (1.0 - fx) + coarse[ci, cj + 1] * fx
            bottom = coarse[ci + 1, cj] * (1.0 - fx) + coarse[ci + 1, cj + 1] * fx
            out[i, j] = top * (1.0 - fy) + bottom * fy


@njit(cache=True, fastmath=False)
def _rock_dome_height(params: FloatArray, r: int, x: float, y: float) -> tuple[float, float]:
    """Height of rock r above the ground at (x, y) and its coverage weight (1 inside, 0 outside)."""
    dx = x - params[r, _ROCK_X]
    dy = y - params[r, _ROCK_Y]
    radius = 0.5 * params[r, _ROCK_D]
    ca = math.cos(params[r, _ROCK_ANGLE])
    sa = math.sin(params[r, _ROCK_ANGLE])
    p = (ca * dx + sa * dy) / radius
    q = (-sa * dx + ca * dy) / (radius * params[r, _ROCK_ASPECT])
    rho2 = p * p + q * q
    if rho2 >= 1.0:
        return 0.0, 0.0
    theta = math.atan2(q, p)
    a2 = params[r, _ROCK_A2]
    a3 = params[r, _ROCK_A3]
    wobble = a2 * math.cos(2.0 * theta + params[r, _ROCK_P2]) + a3 * math.cos(3.0 * theta + params[r, _ROCK_P3])
    outline = (1.0 + wobble) / (1.0 + a2 + a3)
    rho_eff2 = rho2 / (outline * outline)
    if rho_eff2 >= 1.0:
        return 0.0, 0.0
    height = params[r, _ROCK_H] * (1.0 - rho_eff2) ** params[r, _ROCK_EXPONENT]
    coverage = min(1.0, (1.0 - rho_eff2) * 8.0)
    return height, coverage


@njit(cache=True, fastmath=False)
def _rasterise_rocks(
    params: FloatArray,
    rock_layer: FloatArray,
    rock_albedo: FloatArray,
    rock_cover: FloatArray,
    x0: float,
    y0: float,
    res: float,
    i_lo: int,
    i_hi: int,
    j_lo: int,
    j_hi: int,
) -> None:
    """Rasterise every rock that overlaps rows [i_lo, i_hi) x columns [j_lo, j_hi) of the grid into the
    rock height layer (max over rocks), their albedo and coverage. The region arrays are indexed from
    (i_lo, j_lo)."""
    for r in range(params.shape[0]):
        radius = 0.5 * params[r, _ROCK_D]
        ci = (params[r, _ROCK_Y] - y0) / res
        cj = (params[r, _ROCK_X] - x0) / res
        half = radius / res + 1.0
        a = max(int(math.floor(ci - half)), i_lo)
        b = min(int(math.ceil(ci + half)) + 1, i_hi)
        c = max(int(math.floor(cj - half)), j_lo)
        d = min(int(math.ceil(cj + half)) + 1, j_hi)
        for i in range(a, b):
            y = y0 + i * res
            for j in range(c, d):
                height, coverage = _rock_dome_height(params, r, x0 + j * res, y)
                if coverage > 0.0 and height > rock_layer[i - i_lo, j - j_lo]:
                    rock_layer[i - i_lo, j - j_lo] = height
                    rock_albedo[i - i_lo, j - j_lo] = params[r, _ROCK_ALBEDO]
                if coverage > rock_cover[i - i_lo, j - j_lo]:
                    rock_cover[i - i_lo, j - j_lo] = coverage


# ----------------------------------------------------------------------------------------------------


@njit(cache=True, fastmath=False)
def _bilinear_points(grid: FloatArray, x_min: float, y_min: float, res: float, xs: FloatArray, ys: FloatArray,
                     out: FloatArray) -> bool:
    """Bilinear samples of a vertex grid at world points, clamped to the grid (the rover queries a few
    points per step; numpy's per-call overhead would dominate). False if a coordinate is not finite."""
    ny, nx = grid.shape
    for k in range(xs.shape[0]):
        if not (math.isfinite(xs[k]) and math.isfinite(ys[k])):
            return False
        gx = min(max((xs[k] - x_min) / res, 0.0), nx - 1.0)
        gy = min(max((ys[k] - y_min) / res, 0.0), ny - 1.0)
        j = min(int(gx), nx - 2)
        i = min(int(gy), ny - 2)
        fx = gx - j
        fy = gy - i
        top = grid[i, j] * (1.0 - fx) + grid[i, j + 1] * fx
        bottom = grid[i + 1, j] * (1.0 - fx) + grid[i + 1, j + 1] * fx
        out[k] = top * (1.0 - fy) + bottom * fy
    return True


@njit(cache=True, fastmath=False)
def _nearest_points(grid: np.ndarray, x_min: float, y_min: float, res: float, xs: FloatArray, ys: FloatArray,
                    out: np.ndarray) -> bool:
    """Nearest-vertex samples (round half to even, as numpy.rint) at world points, clamped to the grid.
    False if a coordinate is not finite."""
    ny, nx = grid.shape
    for k in range(xs.shape[0]):
        if not (math.isfinite(xs[k]) and math.isfinite(ys[k])):
            return False
        gx = min(max((xs[k] - x_min) / res, 0.0), nx - 1.0)
        gy = min(max((ys[k] - y_min) / res, 0.0), ny - 1.0)
        out[k] = grid[int(np.rint(gy)), int(np.rint(gx))]
    return True


@njit(cache=True, fastmath=False, parallel=True)
def _smoothstep_grid(edge0: float, edge1: float, x: FloatArray) -> FloatArray:
    out = np.empty(x.shape, dtype=np.float32)
    for i in prange(x.shape[0]):
        for j in range(x.shape[1]):
            t = min(max((x[i, j] - edge0) / (edge1 - edge0), 0.0), 1.0)
            out[i, j] = t * t * (3.0 - 2.0 * t)
    return out


def _smoothstep(edge0: float, edge1: float, x: FloatArray) -> FloatArray:
    """Hermite step from 0 (x <= edge0) to 1 (x >= edge1), float32."""
    if x.ndim == 2:
        return _smoothstep_grid(float(edge0), float(edge1), x)
    t = np.clip((x - edge0) / (edge1 - edge0), 0.0, 1.0)
    return (t * t * (3.0 - 2.0 * t)).astype(np.float32)


def _soft_mask(field: FloatArray, threshold: float, blend: float = 0.03) -> FloatArray:
    """0 below threshold - blend, 1 above threshold + blend (all zeros for an infinite threshold)."""
    if not math.isfinite(threshold):
        return np.zeros(field.shape, dtype=np.float32)
    return _smoothstep(threshold - blend, threshold + blend, field)


def _octave_count(wavelength: float, finest: float) -> int:
    """Number of octaves from `wavelength` down to (not below) `finest`."""
    return max(1, int(math.floor(math.log2(wavelength / finest))) + 1)


def _one_over_f_texture(size: int, rng: np.random.Generator) -> FloatArray:
    """Tileable texture with a 1/f amplitude spectrum (equal contrast per octave), zero mean, unit std."""
    fy = np.fft.fftfreq(size)[:, None]
    fx = np.fft.rfftfreq(size)[None, :]
    radius = np.hypot(fx, fy)
    radius[0, 0] = 1.0
    amplitude = 1.0 / radius
    amplitude[0, 0] = 0.0
    phase = rng.uniform(0.0, 2.0 * np.pi, size=amplitude.shape)
    spectrum = amplitude * np.exp(1j * phase)
    texture = np.fft.irfft2(spectrum, s=(size, size))
    texture -= texture.mean()
    texture /= texture.std()
    return texture.astype(np.float32)


def _rock_diameter_sampler(config: TerrainConfig) -> tuple[float, FloatArray, FloatArray]:
    """Golombek-Rapp number density n(D) = (4 k q / pi) exp(-q D) / D^2 (from dF/dD = -pi D^2 n / 4)
    on [D_min, D_max]: returns rocks per m^2 and the tabulated inverse CDF (probabilities, diameters)."""
    k = config.rock_abundance_k
    q = golombek_rapp_q(k)
    diameters = np.geomspace(config.rock_min_diameter_m, config.rock_max_diameter_m, 4001)
    density = 4.0 * k * q / np.pi * np.exp(-q * diameters) / diameters**2
    cumulative = np.concatenate(([0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(diameters))))
    return float(cumulative[-1]), cumulative / cumulative[-1], diameters


class Terrain:
    """A generated terrain and its queries. Build it from a `TerrainConfig`; modify it only with
    `add_rock` and `clear_area` (each bumps `revision`, so caches such as the renderer's can refresh)."""

    def __init__(self, config: TerrainConfig) -> None:
        self.config = config
        self.resolution_m = config.resolution_m
        self.nx = round(config.size_x_m / config.resolution_m) + 1
        self.ny = round(config.size_y_m / config.resolution_m) + 1
        self.x_min = config.center_x_m - 0.5 * (self.nx - 1) * config.resolution_m
        self.y_min = config.center_y_m - 0.5 * (self.ny - 1) * config.resolution_m
        self.x_max = self.x_min + (self.nx - 1) * config.resolution_m
        self.y_max = self.y_min + (self.ny - 1) * config.resolution_m
        self.revision = 0
        rng = np.random.default_rng(config.seed)
        self._noise_seed = int(rng.integers(0, 2**31 - 1))
        self._generate_soil()
        self._generate_ground()
        self._generate_ground_albedo()
        self.detail_texture = _one_over_f_texture(config.detail_size_px, rng)
        self.detail_texel_m = config.detail_texel_m
        self.detail_rotation_rad = float(rng.uniform(0.2, 1.2))
        self._rock_params = self._sample_rocks(rng)
        self.heights = np.empty_like(self._ground)
        self.albedo = np.empty_like(self._ground_albedo)
        self._refresh_region(0, self.ny, 0, self.nx)
        self._rocks_cache: tuple[Rock, ...] | None = None

    # -- generation ---------------------------------------------------------------------------------

    def _grid(self, seed_offset: int, wavelength: float, persistence: float, first: int, last: int) -> FloatArray:
        out = np.empty((self.ny, self.nx), dtype=np.float32)
        _fbm_grid(
            out, self.x_min, self.y_min, self.resolution_m, self._noise_seed + seed_offset,
            wavelength, persistence, first, last, 1.0,
        )
        return out

    def _smooth_grid(
        self, seed_offset: int, wavelength: float, persistence: float, first: int, last: int
    ) -> FloatArray:
        """Like `_grid` for fields smooth at the grid scale (finest wavelength >= 2 m): evaluated on a grid
        of at least 16 samples per finest wavelength, then bilinearly interpolated (4x to 8x faster)."""
        finest = wavelength / 2.0 ** (last - 1)
        factor = max(1, min(8, int(finest / (16.0 * self.resolution_m))))
        if factor == 1:
            return self._grid(seed_offset, wavelength, persistence, first, last)
        coarse = np.empty(((self.ny - 1) // factor + 2, (self.nx - 1) // factor + 2), dtype=np.float32)
        _fbm_grid(
            coarse, self.x_min, self.y_min, self.resolution_m * factor, self._noise_seed + seed_offset,
            wavelength, persistence, first, last, 1.0,
        )
        out = np.empty((self.ny, self.nx), dtype=np.float32)
        _upsample(coarse, factor, out)
        return out

    def _generate_soil(self) -> None:
        """Soil codes and smooth soil weights (used to blend albedo and roughness across patch edges)."""
        cfg = self.config
        sand_field = self._smooth_grid(101, cfg.soil_patch_scale_m, 0.5, 0, 3)
        bed_field = self._smooth_grid(202, cfg.soil_patch_scale_m, 0.5, 0, 3)
        sample = (slice(None, None, 7), slice(None, None, 7))
        sand_threshold = np.inf
        if cfg.sand_fraction > 0:
            sand_threshold = float(np.quantile(sand_field[sample], 1.0 - cfg.sand_fraction))
        not_sand_sample = bed_field[sample][sand_field[sample] <= sand_threshold]
        rest = 1.0 - cfg.sand_fraction
        bed_share = cfg.bedrock_fraction / rest if rest > 0 else 0.0
        bed_threshold = (
            float(np.quantile(not_sand_sample, 1.0 - bed_share)) if bed_share > 0 and not_sand_sample.size else np.inf
        )
        soil = np.full((self.ny, self.nx), SoilType.REGOLITH, dtype=np.uint8)
        sand = sand_field > sand_threshold
        soil[(bed_field > bed_threshold) & ~sand] = SoilType.BEDROCK
        soil[sand] = SoilType.LOOSE_SAND
        self.soil = soil
        self._sand_weight = _soft_mask(sand_field, sand_threshold)
        self._bed_weight = (_soft_mask(bed_field, bed_threshold) * (1.0 - self._sand_weight)).astype(np.float32)

    def _generate_ground(self) -> None:
        """Ground heights without rocks: gentle fBm, masked ridges, sand ripples, hills and ramps."""
        cfg = self.config
        finest = 2.0 * cfg.resolution_m
        octaves = _octave_count(cfg.relief_wavelength_m, finest)
        split = min(octaves, _octave_count(cfg.relief_wavelength_m, 1.0))
        norm = 1.0 / (_PERLIN_STD * math.sqrt(sum(cfg.roughness ** (2 * o) for o in range(octaves))))
        coarse = self._grid(1, cfg.relief_wavelength_m, cfg.roughness, 0, split)
        fine = self._grid(1, cfg.relief_wavelength_m, cfg.roughness, split, octaves)
        fine_gain = 1.0 - 0.75 * self._sand_weight + 0.4 * self._bed_weight
        ground = (coarse + fine * fine_gain) * np.float32(cfg.relief_amplitude_m * norm)
        if cfg.ridge_amplitude_m > 0 and cfg.ridge_coverage > 0:
            ridges = np.empty_like(ground)
            ridge_octaves = _octave_count(cfg.ridge_wavelength_m, 4.0 * finest)
            _ridge_grid(ridges, self.x_min, self.y_min, cfg.resolution_m, self._noise_seed + 303,
                        cfg.ridge_wavelength_m, min(ridge_octaves, 4))
            mask_field = self._grid(404, 3.0 * cfg.soil_patch_scale_m, 0.5, 0, 2)
            threshold = float(np.quantile(mask_field[::7, ::7], 1.0 - cfg.ridge_coverage))
            mask = _smoothstep(threshold - 0.05, threshold + 0.05, mask_field) * (1.0 - self._sand_weight)
            ground += (ridges * mask * cfg.ridge_amplitude_m).astype(np.float32)
        ground += self._sand_ripples()
        xs = self.x_min + np.arange(self.nx) * cfg.resolution_m
        ys = self.y_min + np.arange(self.ny) * cfg.resolution_m
        for hill in cfg.hills:
            ground += _hill_heights(hill, xs, ys)
        for ramp in cfg.ramps:
            ground += _ramp_heights(ramp, xs, ys)
        self._ground = ground.astype(np.float32)

    def _sand_ripples(self) -> FloatArray:
        cfg = self.config
        if cfg.sand_ripple_amplitude_m == 0 or cfg.sand_fraction == 0:
            return np.zeros((self.ny, self.nx), dtype=np.float32)
        direction = (self._noise_seed % 628) / 100.0
        xs = self.x_min + np.arange(self.nx, dtype=np.float32) * cfg.resolution_m
        ys = self.y_min + np.arange(self.ny, dtype=np.float32) * cfg.resolution_m
        along = xs[None, :] * math.cos(direction) + ys[:, None] * math.sin(direction)
        wobble = self._smooth_grid(505, 4.0, 0.5, 0, 2) * np.float32(2.0)
        phase = 2.0 * np.pi * (along / cfg.sand_ripple_wavelength_m + wobble)
        ripple = 0.5 * (1.0 + np.sin(phase)) ** 2 - 0.75
        return (ripple * cfg.sand_ripple_amplitude_m * self._sand_weight).astype(np.float32)

    def _generate_ground_albedo(self) -> None:
        """Soil-dependent reflectance with mottling from 6 m down to two cells."""
        cfg = self.config
        base = (
            _SOIL_ALBEDO_REGOLITH * (1.0 - self._sand_weight - self._bed_weight)
            + _SOIL_ALBEDO_SAND * self._sand_weight
            + _SOIL_ALBEDO_BEDROCK * self._bed_weight
        )
        octaves = _octave_count(6.0, 2.0 * cfg.resolution_m)
        mottle = self._grid(606, 6.0, 0.8, 0, octaves)
        mottle *= np.float32(0.16 / (_PERLIN_STD * math.sqrt(sum(0.8 ** (2 * o) for o in range(octaves)))))
        self._ground_albedo = np.clip(base * (1.0 + mottle), 0.05, 0.6).astype(np.float32)

    def _sample_rocks(self, rng: np.random.Generator) -> FloatArray:
        """Rock positions (uniform, thinned on sand) and shapes, diameters from Golombek-Rapp."""
        cfg = self.config
        if cfg.rock_abundance_k == 0:
            return np.zeros((0, _ROCK_PARAM_COUNT))
        per_m2, cdf, diameters = _rock_diameter_sampler(cfg)
        area = (self.x_max - self.x_min) * (self.y_max - self.y_min)
        count = int(rng.poisson(per_m2 * area))
        d = np.interp(rng.uniform(size=count), cdf, diameters)
        x = rng.uniform(self.x_min, self.x_max, size=count)
        y = rng.uniform(self.y_min, self.y_max, size=count)
        params = np.empty((count, _ROCK_PARAM_COUNT))
        params[:, _ROCK_X] = x
        params[:, _ROCK_Y] = y
        params[:, _ROCK_D] = d
        params[:, _ROCK_H] = d * cfg.rock_height_ratio * rng.uniform(0.6, 1.4, size=count)
        params[:, _ROCK_ANGLE] = rng.uniform(0.0, np.pi, size=count)
        params[:, _ROCK_ASPECT] = rng.uniform(0.65, 1.0, size=count)
        params[:, _ROCK_A2] = rng.uniform(0.0, 0.12, size=count)
        params[:, _ROCK_P2] = rng.uniform(0.0, 2 * np.pi, size=count)
        params[:, _ROCK_A3] = rng.uniform(0.0, 0.08, size=count)
        params[:, _ROCK_P3] = rng.uniform(0.0, 2 * np.pi, size=count)
        params[:, _ROCK_EXPONENT] = rng.uniform(0.35, 0.8, size=count)
        params[:, _ROCK_ALBEDO] = rng.uniform(0.12, 0.24, size=count)
        keep_probability = np.where(self.soil_at(x, y) == SoilType.LOOSE_SAND, cfg.sand_rock_factor, 1.0)
        keep = rng.uniform(size=count) < keep_probability
        return params[keep]

    def _refresh_region(self, i_lo: int, i_hi: int, j_lo: int, j_hi: int) -> None:
        """Recompute heights and albedo (ground + rocks) in rows [i_lo, i_hi) x columns [j_lo, j_hi)."""
        shape = (i_hi - i_lo, j_hi - j_lo)
        rock_layer = np.zeros(shape, dtype=np.float64)
        rock_albedo = np.zeros(shape, dtype=np.float64)
        rock_cover = np.zeros(shape, dtype=np.float64)
        _rasterise_rocks(self._rock_params, rock_layer, rock_albedo, rock_cover,
                         self.x_min, self.y_min, self.resolution_m, i_lo, i_hi, j_lo, j_hi)
        region = (slice(i_lo, i_hi), slice(j_lo, j_hi))
        self.heights[region] = self._ground[region] + rock_layer
        ground_albedo = self._ground_albedo[region]
        self.albedo[region] = ground_albedo * (1.0 - rock_cover) + rock_albedo * rock_cover
        self.revision += 1
        self._rocks_cache = None

    def _region_around(self, x: float, y: float, radius: float) -> tuple[int, int, int, int]:
        res = self.resolution_m
        i_lo = max(int(math.floor((y - radius - self.y_min) / res)) - 1, 0)
        i_hi = min(int(math.ceil((y + radius - self.y_min) / res)) + 2, self.ny)
        j_lo = max(int(math.floor((x - radius - self.x_min) / res)) - 1, 0)
        j_hi = min(int(math.ceil((x + radius - self.x_min) / res)) + 2, self.nx)
        return i_lo, max(i_hi, i_lo), j_lo, max(j_hi, j_lo)

    # -- queries ------------------------------------------------------------------------------------

    @property
    def min_height(self) -> float:
        return float(self.heights.min())

    @property
    def max_height(self) -> float:
        return float(self.heights.max())

    def contains(self, x: float, y: float) -> bool:
        """True when (x, y) lies on the heightfield (queries outside clamp to the edge)."""
        return self.x_min <= x <= self.x_max and self.y_min <= y <= self.y_max

    def _grid_coords(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        gx = np.clip((np.asarray(x, dtype=np.float64) - self.x_min) / self.resolution_m, 0.0, self.nx - 1.0)
        gy = np.clip((np.asarray(y, dtype=np.float64) - self.y_min) / self.resolution_m, 0.0, self.ny - 1.0)
        return gx, gy

    def _points(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray, tuple[int, ...]]:
        """Query coordinates flattened (float64) and the broadcast shape of the result."""
        xa, ya = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
        if xa.shape != ya.shape:
            xa, ya = np.broadcast_arrays(xa, ya)
        return xa.ravel(), ya.ravel(), xa.shape

    def _bilinear(self, grid: FloatArray, x: FloatArray, y: FloatArray) -> FloatArray:
        xs, ys, shape = self._points(x, y)
        out = np.empty(xs.shape[0])
        if not _bilinear_points(grid, self.x_min, self.y_min, self.resolution_m, xs, ys, out):
            raise ValueError("Terrain query: x and y must be finite")
        return out.reshape(shape)

    @overload
    def height_at(self, x: float, y: float) -> float: ...
    @overload
    def height_at(self, x: FloatArray, y: FloatArray) -> FloatArray: ...
    def height_at(self, x: float | FloatArray, y: float | FloatArray) -> float | FloatArray:
        """Surface height z (m), bilinear between grid vertices; arrays broadcast."""
        result = self._bilinear(self.heights, x, y)  # type: ignore[arg-type]
        return float(result) if np.ndim(result) == 0 else result

    def normal_at(self, x: float | FloatArray, y: float | FloatArray) -> FloatArray:
        """Unit upward surface normal(s), shape (..., 3), from central differences one cell wide."""
        step = self.resolution_m
        xa = np.asarray(x, dtype=np.float64)
        ya = np.asarray(y, dtype=np.float64)
        dhdx = (self._bilinear(self.heights, xa + step, ya) - self._bilinear(self.heights, xa - step, ya)) / (2 * step)
        dhdy = (self._bilinear(self.heights, xa, ya + step) - self._bilinear(self.heights, xa, ya - step)) / (2 * step)
        normal = np.stack([-dhdx, -dhdy, np.ones_like(dhdx)], axis=-1)
        return normal / np.linalg.norm(normal, axis=-1, keepdims=True)

    @overload
    def slope_at(self, x: float, y: float) -> float: ...
    @overload
    def slope_at(self, x: FloatArray, y: FloatArray) -> FloatArray: ...
    def slope_at(self, x: float | FloatArray, y: float | FloatArray) -> float | FloatArray:
        """Surface slope angle in radians."""
        result = np.arccos(np.clip(self.normal_at(x, y)[..., 2], -1.0, 1.0))
        return float(result) if np.ndim(result) == 0 else result

    @overload
    def soil_at(self, x: float, y: float) -> SoilType: ...
    @overload
    def soil_at(self, x: FloatArray, y: FloatArray) -> FloatArray: ...
    def soil_at(self, x: float | FloatArray, y: float | FloatArray) -> SoilType | FloatArray:
        """Soil type at (x, y): a `SoilType` for scalars, an array of its uint8 codes for arrays."""
        xs, ys, shape = self._points(x, y)  # type: ignore[arg-type]
        codes = np.empty(xs.shape[0], dtype=self.soil.dtype)
        if not _nearest_points(self.soil, self.x_min, self.y_min, self.resolution_m, xs, ys, codes):
            raise ValueError("Terrain query: x and y must be finite")
        return SoilType(int(codes[0])) if len(shape) == 0 else codes.reshape(shape)

    @overload
    def albedo_at(self, x: float, y: float) -> float: ...
    @overload
    def albedo_at(self, x: FloatArray, y: FloatArray) -> FloatArray: ...
    def albedo_at(self, x: float | FloatArray, y: float | FloatArray) -> float | FloatArray:
        """Full-resolution reflectance: albedo grid (bilinear) times the fine detail texture."""
        coarse = self._bilinear(self.albedo, x, y)  # type: ignore[arg-type]
        detail = self.detail_at(np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64))
        result = coarse * (1.0 + self.config.texture_contrast * detail)
        return float(result) if np.ndim(result) == 0 else result

    def detail_texel_coords(self, x: FloatArray, y: FloatArray) -> tuple[FloatArray, FloatArray]:
        """World (x, y) to texel coordinates of the (tiled, rotated) detail texture."""
        c = math.cos(self.detail_rotation_rad)
        s = math.sin(self.detail_rotation_rad)
        return (c * x - s * y) / self.detail_texel_m, (s * x + c * y) / self.detail_texel_m

    def detail_at(self, x: FloatArray, y: FloatArray) -> FloatArray:
        """Detail texture value (zero mean, unit std), bilinear, tiled."""
        u, v = self.detail_texel_coords(x, y)
        size = self.detail_texture.shape[0]
        j0 = np.floor(u).astype(np.int64)
        i0 = np.floor(v).astype(np.int64)
        fu = u - j0
        fv = v - i0
        tex = self.detail_texture
        a = tex[i0 % size, j0 % size] * (1 - fu) + tex[i0 % size, (j0 + 1) % size] * fu
        b = tex[(i0 + 1) % size, j0 % size] * (1 - fu) + tex[(i0 + 1) % size, (j0 + 1) % size] * fu
        return a * (1 - fv) + b * fv

    # -- rocks --------------------------------------------------------------------------------------

    @property
    def rocks(self) -> tuple[Rock, ...]:
        """Ground truth for every rock."""
        if self._rocks_cache is None:
            p = self._rock_params
            self._rocks_cache = tuple(
                Rock(float(x), float(y), float(d), float(h))
                for x, y, d, h in zip(p[:, _ROCK_X], p[:, _ROCK_Y], p[:, _ROCK_D], p[:, _ROCK_H], strict=True)
            )
        return self._rocks_cache

    def rock_array(self) -> FloatArray:
        """Rocks as an (N, 4) array of x, y, diameter, height (a copy)."""
        return self._rock_params[:, [_ROCK_X, _ROCK_Y, _ROCK_D, _ROCK_H]].copy()

    def rocks_near(self, x: float, y: float, radius: float) -> list[Rock]:
        """Rocks whose footprint disc comes within `radius` of (x, y), nearest first."""
        if radius < 0:
            raise ValueError(f"rocks_near: radius must be >= 0, got {radius}")
        p = self._rock_params
        gap = np.hypot(p[:, _ROCK_X] - x, p[:, _ROCK_Y] - y) - 0.5 * p[:, _ROCK_D]
        indices = np.flatnonzero(gap <= radius)
        indices = indices[np.argsort(gap[indices], kind="stable")]
        rocks = self.rocks
        return [rocks[i] for i in indices]

    def add_rock(self, x: float, y: float, diameter: float, height: float, *, albedo: float = 0.18) -> Rock:
        """Place a rock (a rounded dome) on the ground, e.g. an obstacle appearing in the path."""
        if not 0 < diameter <= MAX_ROCK_DIAMETER_M or not 0 < height <= MAX_ROCK_HEIGHT_M:
            raise ValueError(f"add_rock: diameter must be in (0, {MAX_ROCK_DIAMETER_M:g}] m and height in "
                             f"(0, {MAX_ROCK_HEIGHT_M:g}] m, got {diameter}, {height}")
        if not self.contains(x, y):
            raise ValueError(f"add_rock: ({x}, {y}) is outside the terrain")
        if not 0 < albedo <= 1:
            raise ValueError(f"add_rock: albedo must be in (0, 1], got {albedo}")
        row = np.zeros((1, _ROCK_PARAM_COUNT))
        row[0, [_ROCK_X, _ROCK_Y, _ROCK_D, _ROCK_H]] = (x, y, diameter, height)
        row[0, _ROCK_ASPECT] = 1.0
        row[0, _ROCK_EXPONENT] = 0.5
        row[0, _ROCK_ALBEDO] = albedo
        self._rock_params = np.vstack([self._rock_params, row])
        self._refresh_region(*self._region_around(x, y, 0.5 * diameter))
        return self.rocks[-1]

    def clear_area(self, x: float, y: float, radius: float) -> int:
        """Remove every rock whose footprint disc overlaps the disc of `radius` around (x, y) (e.g. the
        start pose and the goal); returns how many were removed."""
        if radius < 0:
            raise ValueError(f"clear_area: radius must be >= 0, got {radius}")
        p = self._rock_params
        gap = np.hypot(p[:, _ROCK_X] - x, p[:, _ROCK_Y] - y) - 0.5 * p[:, _ROCK_D]
        remove = gap <= radius
        if not remove.any():
            return 0
        reach = float(np.max(np.hypot(p[remove, _ROCK_X] - x, p[remove, _ROCK_Y] - y) + 0.5 * p[remove, _ROCK_D]))
        self._rock_params = p[~remove]
        self._refresh_region(*self._region_around(x, y, reach))
        return int(remove.sum())


def _hill_heights(hill: Hill, xs: FloatArray, ys: FloatArray) -> FloatArray:
    """Raised cosine h = H/2 (1 + cos(pi r / R)); its steepest slope H pi / (2 R) sets H."""
    peak = 2.0 * hill.radius_m * math.tan(math.radians(hill.max_slope_deg)) / math.pi
    r = np.hypot(xs[None, :] - hill.x_m, ys[:, None] - hill.y_m)
    return np.where(r < hill.radius_m, 0.5 * peak * (1.0 + np.cos(np.pi * np.minimum(r / hill.radius_m, 1.0))), 0.0)


def _ramp_heights(ramp: Ramp, xs: FloatArray, ys: FloatArray) -> FloatArray:
    heading = math.radians(ramp.heading_deg)
    dx = xs[None, :] - ramp.x_m
    dy = ys[:, None] - ramp.y_m
    along = dx * math.cos(heading) + dy * math.sin(heading)
    across = np.abs(-dx * math.sin(heading) + dy * math.cos(heading))
    grade = math.tan(math.radians(ramp.slope_deg))
    top = ramp.length_m * grade
    end_top = ramp.length_m + ramp.top_length_m
    profile = np.clip(np.minimum(along * grade, top - (along - end_top) * grade), 0.0, top)
    profile = np.where(along < 0, 0.0, profile)
    shoulder = 0.25 * ramp.width_m
    lateral = 1.0 - _smoothstep(0.5 * ramp.width_m, 0.5 * ramp.width_m + shoulder, across)
    return profile * lateral


__all__ = [
    "Hill",
    "Ramp",
    "Rock",
    "SoilType",
    "Terrain",
    "TerrainConfig",
    "golombek_rapp_area_fraction",
    "golombek_rapp_q",
]
