"""Numba kernels: heightfield ray casting with a max mipmap, exact bilinear-patch hits, shading.

Coordinates inside the kernels: x and y in grid cells (gx = (x - x0) / res), z in metres. A primary
ray is o + t d with d = R (xn, yn, 1), so the ray parameter t IS the camera-frame depth z.

Ray casting (after Tevs et al., "Maximum mipmaps for fast, accurate, and scalable dynamic height field
rendering", 2008): the ray is first clipped to the terrain's bounding box (x, y extent, z up to the
highest vertex), so sky rays and rays leaving the terrain end at once. It then walks a quadtree of
cell maxima: a node the ray segment passes entirely above is skipped in one step, otherwise the walk
descends; after leaving a node it climbs one level if it also left the node's parent (Tevs' policy:
climbing straight to the largest untested ancestor costs more descents than it saves, as rays start
near the surface). In a level-0 cell the ray is intersected with the cell's bilinear patch exactly:
along the ray the patch height is quadratic in t, so the hit is the smallest root of a quadratic
within the cell — no stepping error.

Coherence: before single rays, each 16x16 pixel tile walks the same quadtree as one cone (against a
3x3-dilated max mipmap), then its halves and quarters down to 4x4, each starting where its parent
stopped; single rays start from their 4x4 cone's result (cones down to 2x2 cost more than the steps
they save the rays). A cone is bounded exactly from its pixel rectangle: laterally by the largest
horizontal offset of a corner ray from the central ray (which keeps every ray in the 3x3 neighbourhood
of the central ray's node while it is at most a node wide), vertically by the smallest vertical
direction component of the corner rays (the lowest ray bounds all; for rays in one vertical plane
this is the "voxel space" argument that a higher ray cannot hit before a lower one). All of this only
skips space that provably holds no hit, so depth stays exact (the float32 depth is bit-identical to
that of a plain trace from t = 0 on the bench and test scenes).

Each 4x4 leaf is rendered in two passes, first tracing its rays, then shading them: keeping the
shading out of the trace's hard-to-predict branches lets the CPU overlap the shading of neighbouring
pixels. Array indices are cast to unsigned (numba then skips negative-index wraparound) and powers of
two come from tables; both only save instructions.

Shading: per sun direction, a lit-ground map (albedo x Lambert sun x cast shadow + sky ambient, per
vertex; shadows from a line sweep towards the sun) is precomputed and mipmapped; a pixel reads it and
the fine detail texture at the level of its footprint, so texture is sharp near and never aliases far.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange, uint64

FloatArray = np.ndarray

_INF = np.inf

# LLVM flags for the per-frame kernels: fused multiply-add, reciprocal multiplies, no signed zeros and
# approximate libm calls (log2, sqrt) speed them up by about 5 % and leave depth bit-identical on the
# bench scenes (radiance moves by ~1e-8). Deliberately absent: `nnan` and `ninf` (sky rays are inf) and
# `reassoc`, which would let depth drift by ~1e-5 m.
FRAME_FASTMATH = {"contract", "arcp", "nsz", "afn"}

# Indices into the float64 `shade` parameter vector passed to the kernels.
SHADE_SUN_X, SHADE_SUN_Y, SHADE_SUN_Z = 0, 1, 2
SHADE_SUN_IRRADIANCE, SHADE_AMBIENT, SHADE_CONTRAST = 3, 4, 5
SHADE_DETAIL_COS, SHADE_DETAIL_SIN, SHADE_DETAIL_TEXEL = 6, 7, 8
SHADE_SKY_HORIZON, SHADE_SKY_ZENITH, SHADE_SKY_GLOW = 9, 10, 11
SHADE_SHADOWS = 12
SHADE_LOG2_RES, SHADE_LOG2_TEXEL = 13, 14
SHADE_COUNT = 15

# Indices into the float64 `geo` vector: grid origin, cell size, and height bounds.
GEO_X0, GEO_Y0, GEO_RES, GEO_ZMIN, GEO_ZMAX = 0, 1, 2, 3, 4

_MAX_STEPS = 200000

# Exact powers of two 2**level and 2**-level (node sizes, mip level coordinates) without a conversion,
# a division or a libm call.
_POW2 = 2.0 ** np.arange(64, dtype=np.float64)
_POW2_NEG = 2.0 ** -np.arange(64, dtype=np.float64)

# Sub-tiles of at most this many pixels per side are not split into smaller cones.
_SMALLEST_CONE = 4


@njit(cache=True, fastmath=FRAME_FASTMATH, inline="always")
def _cell_hit(
    heights: FloatArray, ci: int, cj: int,
    ogx: float, ogy: float, oz: float, dgx: float, dgy: float, dz: float, t: float, t_exit: float,
) -> float:
    """Smallest t in [t, t_exit] where the ray meets the bilinear patch of cell (ci, cj), or -1."""
    i0 = uint64(ci)
    i1 = uint64(ci + 1)
    j0 = uint64(cj)
    j1 = uint64(cj + 1)
    h00 = float(heights[i0, j0])
    h01 = float(heights[i0, j1])
    h10 = float(heights[i1, j0])
    h11 = float(heights[i1, j1])
    a = ogx + t * dgx - cj
    b = ogy + t * dgy - ci
    ha = h01 - h00
    hb = h10 - h00
    e = h00 - h01 - h10 + h11
    f0 = oz + t * dz - (h00 + ha * a + hb * b + e * a * b)
    if f0 <= 0.0:
        return t
    # f(s) = z(t + s) - h(t + s) = A s^2 + B s + f0, first root in (0, length].
    B = dz - (ha * dgx + hb * dgy + e * (a * dgy + b * dgx))
    A = -e * dgx * dgy
    length = t_exit - t
    if A == 0.0:
        if B < 0.0:
            s = -f0 / B
            if s <= length:
                return t + s
        return -1.0
    disc = B * B - 4.0 * A * f0
    if disc < 0.0:
        return -1.0
    q = -0.5 * (B + math.copysign(math.sqrt(disc), B))
    r1 = q / A
    r2 = f0 / q if q != 0.0 else _INF
    lo = min(r1, r2)
    hi = max(r1, r2)
    if 0.0 <= lo <= length:
        return t + lo
    if 0.0 <= hi <= length:
        return t + hi
    return -1.0


@njit(cache=True, fastmath=FRAME_FASTMATH)
def trace(
    heights: FloatArray, mflat: FloatArray, moff: np.ndarray, mw: np.ndarray, zmin: float, zmax: float,
    ogx: float, ogy: float, oz: float, dgx: float, dgy: float, dz: float, t_start: float, start_level: int,
) -> float:
    """First ray parameter t >= t_start at which the ray hits the heightfield, inf if it never does.
    The walk begins at quadtree level `start_level` (any level is correct; a good guess saves steps)."""
    ncx = heights.shape[1] - 1
    ncy = heights.shape[0] - 1
    # Axis-parallel rays get a vanishing slope instead of zero, so that no step below needs a branch.
    dgx = dgx if dgx != 0.0 else 1e-300
    dgy = dgy if dgy != 0.0 else 1e-300
    dz = dz if dz != 0.0 else 1e-300
    inv_x = 1.0 / dgx
    inv_y = 1.0 / dgy
    inv_z = 1.0 / dz
    ta = -ogx * inv_x
    tb = (ncx - ogx) * inv_x
    t0 = max(t_start, min(ta, tb))
    t1 = max(ta, tb)
    ta = -ogy * inv_y
    tb = (ncy - ogy) * inv_y
    t0 = max(t0, min(ta, tb))
    t1 = min(t1, max(ta, tb))
    ta = (zmin - oz) * inv_z
    tb = (zmax - oz) * inv_z
    t0 = max(t0, min(ta, tb))
    t1 = min(t1, max(ta, tb))
    if not t0 <= t1:
        return _INF
    step_x = 1.0 if dgx > 0.0 else 0.0
    step_y = 1.0 if dgy > 0.0 else 0.0
    bias_x = 1e-7 if dgx > 0.0 else -1e-7
    bias_y = 1e-7 if dgy > 0.0 else -1e-7
    top = moff.shape[0] - 1
    level = min(max(start_level, 0), top)
    t = t0
    cj = min(max(int(ogx + t * dgx + bias_x), 0), ncx - 1)
    ci = min(max(int(ogy + t * dgy + bias_y), 0), ncy - 1)
    for _ in range(_MAX_STEPS):
        nj = cj >> level
        ni = ci >> level
        lu = uint64(level)
        size = _POW2[lu]
        tx = ((nj + step_x) * size - ogx) * inv_x
        ty = ((ni + step_y) * size - ogy) * inv_y
        t_exit = min(min(tx, ty), t1)
        z_low = min(oz + t * dz, oz + t_exit * dz)
        if z_low <= mflat[uint64(moff[lu] + ni * mw[lu] + nj)]:
            if level > 0:
                level -= 1
                continue
            hit = _cell_hit(heights, ci, cj, ogx, ogy, oz, dgx, dgy, dz, t, t_exit)
            if hit >= 0.0:
                return hit
        # Leave the node: advance to its exit, and climb one level if the walk also left the parent.
        # Rounding can leave the walk at (or clamped just behind) a node boundary: always make progress.
        t = t_exit if t_exit > t else t + 1e-9 * (1.0 + t)
        if t >= t1:
            return _INF
        new_cj = min(max(int(ogx + t * dgx + bias_x), 0), ncx - 1)
        new_ci = min(max(int(ogy + t * dgy + bias_y), 0), ncy - 1)
        if level < top and (
            (new_cj >> (level + 1)) != (cj >> (level + 1)) or (new_ci >> (level + 1)) != (ci >> (level + 1))
        ):
            level += 1
        cj = new_cj
        ci = new_ci
    return _INF


@njit(cache=True, fastmath=FRAME_FASTMATH, inline="always")
def _bilinear(flat: FloatArray, off: int, w: int, h: int, u: float, v: float, wrap: bool) -> float:
    """Bilinear lookup in one level; texel centres at integer (u, v); clamp or wrap (w, h powers of 2)."""
    fu0 = math.floor(u)
    fv0 = math.floor(v)
    fu = u - fu0
    fv = v - fv0
    j0 = int(fu0)
    i0 = int(fv0)
    if wrap:
        j1 = (j0 + 1) & (w - 1)
        i1 = (i0 + 1) & (h - 1)
        j0 &= w - 1
        i0 &= h - 1
    else:
        j1 = min(max(j0 + 1, 0), w - 1)
        i1 = min(max(i0 + 1, 0), h - 1)
        j0 = min(max(j0, 0), w - 1)
        i0 = min(max(i0, 0), h - 1)
    row0 = off + i0 * w
    row1 = off + i1 * w
    top = flat[uint64(row0 + j0)] * (1.0 - fu) + flat[uint64(row0 + j1)] * fu
    bottom = flat[uint64(row1 + j0)] * (1.0 - fu) + flat[uint64(row1 + j1)] * fu
    return top * (1.0 - fv) + bottom * fv


@njit(cache=True, fastmath=FRAME_FASTMATH, inline="always")
def _trilinear(
    flat: FloatArray, offs: np.ndarray, ws: np.ndarray, hs: np.ndarray, u0: float, v0: float, lod: float, wrap: bool
) -> float:
    """Mipmapped lookup at level-0 texel coordinates (u0, v0) and level of detail `lod` (log2 of the
    footprint in level-0 texels), blending the two nearest levels."""
    last = offs.shape[0] - 1
    if lod <= 0.0:
        return _bilinear(flat, offs[0], ws[0], hs[0], u0, v0, wrap)
    if lod >= last:
        scale = _POW2_NEG[last]
        return _bilinear(flat, offs[last], ws[last], hs[last], (u0 + 0.5) * scale - 0.5, (v0 + 0.5) * scale - 0.5, wrap)
    level = int(lod)
    blend = lod - level
    scale = _POW2_NEG[level]
    fine = _bilinear(flat, offs[level], ws[level], hs[level], (u0 + 0.5) * scale - 0.5, (v0 + 0.5) * scale - 0.5, wrap)
    scale *= 0.5
    coarse = _bilinear(
        flat, offs[level + 1], ws[level + 1], hs[level + 1], (u0 + 0.5) * scale - 0.5, (v0 + 0.5) * scale - 0.5, wrap
    )
    return fine + blend * (coarse - fine)


@njit(cache=True, fastmath=FRAME_FASTMATH, inline="always")
def _sky(dx: float, dy: float, dz: float, shade: FloatArray) -> float:
    """Sky radiance: brighter towards the horizon and around the sun (dusty Mars sky)."""
    norm = math.sqrt(dx * dx + dy * dy + dz * dz)
    elevation = max(dz / norm, 0.0)
    base = shade[SHADE_SKY_HORIZON] + (shade[SHADE_SKY_ZENITH] - shade[SHADE_SKY_HORIZON]) * math.sqrt(elevation)
    cos_sun = (dx * shade[SHADE_SUN_X] + dy * shade[SHADE_SUN_Y] + dz * shade[SHADE_SUN_Z]) / norm
    towards_sun = max(cos_sun, 0.0)
    towards_sun *= towards_sun
    towards_sun *= towards_sun
    glow = shade[SHADE_SKY_GLOW] * towards_sun * towards_sun
    return base + glow


@njit(cache=True, fastmath=FRAME_FASTMATH, inline="always")
def _shade_hit(
    heights: FloatArray, rflat: FloatArray, roff: np.ndarray, rw: np.ndarray, rh: np.ndarray,
    dflat: FloatArray, doff: np.ndarray, dw: np.ndarray, dh: np.ndarray, shade: FloatArray,
    x0: float, y0: float, res: float, gx: float, gy: float, dx: float, dy: float, dz: float, footprint_m: float,
) -> float:
    """Radiance at a hit: the lit-ground map (albedo x sunlight, precomputed per vertex) times the fine
    detail texture, both mipmapped by the pixel footprint on the surface (stretched by the viewing
    angle against the hit cell's patch normal) so that nothing aliases."""
    ny, nx = heights.shape
    cj = min(max(int(gx), 0), nx - 2)
    ci = min(max(int(gy), 0), ny - 2)
    a = gx - cj
    b = gy - ci
    i0 = uint64(ci)
    i1 = uint64(ci + 1)
    j0 = uint64(cj)
    j1 = uint64(cj + 1)
    h00 = heights[i0, j0]
    h01 = heights[i0, j1]
    h10 = heights[i1, j0]
    h11 = heights[i1, j1]
    dhdx = ((h01 - h00) * (1.0 - b) + (h11 - h10) * b) / res
    dhdy = ((h10 - h00) * (1.0 - a) + (h11 - h01) * a) / res
    norms = (dhdx * dhdx + dhdy * dhdy + 1.0) * (dx * dx + dy * dy + dz * dz)
    # log2 of the footprint on the surface: footprint / sqrt(cos(view angle)), cos^2 clamped at 0.0025
    # (one division: cos^2 = (n . d)^2 / norms).
    squared = max(footprint_m, 1e-6) ** 2
    log_footprint = 0.25 * math.log2(squared * squared * norms / max((dz - dhdx * dx - dhdy * dy) ** 2, 0.0025 * norms))
    lit = _trilinear(rflat, roff, rw, rh, gx, gy, log_footprint - shade[SHADE_LOG2_RES], False)
    x = x0 + gx * res
    y = y0 + gy * res
    scale = 1.0 / shade[SHADE_DETAIL_TEXEL]
    c = shade[SHADE_DETAIL_COS] * scale
    s = shade[SHADE_DETAIL_SIN] * scale
    detail = _trilinear(
        dflat, doff, dw, dh, c * x - s * y, s * x + c * y, log_footprint - shade[SHADE_LOG2_TEXEL], True
    )
    return lit * max(1.0 + shade[SHADE_CONTRAST] * detail, 0.0)


@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def lit_ground(
    heights: FloatArray, albedo: FloatArray, shadow: FloatArray, res: float, shade: FloatArray, out: FloatArray
) -> None:
    """Per-vertex ground radiance for the current sun: albedo x (Lambert sun, zero where the vertex lies
    below the shadow height map, plus hemispherical sky ambient). Normals from central differences."""
    ny, nx = heights.shape
    sun_x = shade[SHADE_SUN_X]
    sun_y = shade[SHADE_SUN_Y]
    sun_z = shade[SHADE_SUN_Z]
    for i in prange(ny):
        i_lo = max(i - 1, 0)
        i_hi = min(i + 1, ny - 1)
        for j in range(nx):
            j_lo = max(j - 1, 0)
            j_hi = min(j + 1, nx - 1)
            dhdx = (heights[i, j_hi] - heights[i, j_lo]) / ((j_hi - j_lo) * res)
            dhdy = (heights[i_hi, j] - heights[i_lo, j]) / ((i_hi - i_lo) * res)
            inv_n = 1.0 / math.sqrt(dhdx * dhdx + dhdy * dhdy + 1.0)
            nz = inv_n
            lambert = (-dhdx * sun_x - dhdy * sun_y + sun_z) * inv_n
            direct = 0.0
            if lambert > 0.0 and sun_z > 0.0:
                lit = 1.0
                if shade[SHADE_SHADOWS] > 0.0:
                    below = shadow[i, j] - heights[i, j]
                    lit = min(max(1.0 - (below - 0.002) / 0.01, 0.0), 1.0)
                direct = shade[SHADE_SUN_IRRADIANCE] * lambert * lit
            out[i, j] = albedo[i, j] * (direct + shade[SHADE_AMBIENT] * (0.5 + 0.5 * nz))


@njit(cache=True, fastmath=FRAME_FASTMATH)
def cone_start(
    mflat: FloatArray, dilated: FloatArray, moff: np.ndarray, mw: np.ndarray, ncx: int, ncy: int, res: float,
    zmax: float, ogx: float, ogy: float, oz: float, dgx: float, dgy: float, spread: float, dz_min: float,
    t_start: float, start_level: int,
) -> tuple[float, int]:
    """Walk a cone of rays (a tile of pixels) through the quadtree at once, from t_start (a parameter
    before which no ray of the cone hits): (t, level) such that no ray of the cone hits before t. The
    cone is every ray whose horizontal position at parameter t is within `spread * t` metres of the
    central ray's and whose vertical direction component is at least `dz_min`.

    Sound because, while the lateral radius rho = spread * t <= node size, every ray of the cone stays
    inside the 3x3 neighbourhood of the central ray's node, whose max height is `dilated`, and no ray is
    lower than oz + t * dz_min. Returns t = inf when the whole cone rises above the highest point (sky
    tile)."""
    top = moff.shape[0] - 1
    px = ogx + t_start * dgx
    py = ogy + t_start * dgy
    if px < 0.0 or px > ncx or py < 0.0 or py > ncy:
        return t_start, top
    dgx = dgx if dgx != 0.0 else 1e-300
    dgy = dgy if dgy != 0.0 else 1e-300
    inv_x = 1.0 / dgx
    inv_y = 1.0 / dgy
    t_grid = min(max(-ogx * inv_x, (ncx - ogx) * inv_x), max(-ogy * inv_y, (ncy - ogy) * inv_y))
    step_x = 1.0 if dgx > 0.0 else 0.0
    step_y = 1.0 if dgy > 0.0 else 0.0
    bias_x = 1e-7 if dgx > 0.0 else -1e-7
    bias_y = 1e-7 if dgy > 0.0 else -1e-7
    level = min(max(start_level, 0), top)
    t = t_start
    cj = min(max(int(px + bias_x), 0), ncx - 1)
    ci = min(max(int(py + bias_y), 0), ncy - 1)
    for _ in range(_MAX_STEPS):
        if dz_min >= 0.0 and oz + t * dz_min > zmax:
            return _INF, top
        nj = cj >> level
        ni = ci >> level
        lu = uint64(level)
        size = _POW2[lu]
        tx = ((nj + step_x) * size - ogx) * inv_x
        ty = ((ni + step_y) * size - ogy) * inv_y
        t_exit = min(min(tx, ty), t_grid)
        rho = spread * t_exit
        if rho > size * res:
            if level == top:
                return t, level
            level += 1
            continue
        z_low = min(oz + t * dz_min, oz + t_exit * dz_min)
        if z_low <= dilated[uint64(moff[lu] + ni * mw[lu] + nj)]:
            if level > 0 and 0.5 * size * res >= rho:
                level -= 1
                continue
            return t, level
        t = t_exit if t_exit > t else t + 1e-9 * (1.0 + t)
        if t >= t_grid:
            return t_grid, level
        new_cj = min(max(int(ogx + t * dgx + bias_x), 0), ncx - 1)
        new_ci = min(max(int(ogy + t * dgy + bias_y), 0), ncy - 1)
        while level < top and (
            (new_cj >> (level + 1)) != (cj >> (level + 1)) or (new_ci >> (level + 1)) != (ci >> (level + 1))
        ):
            level += 1
        cj = new_cj
        ci = new_ci
    return t, level


@njit(cache=True, fastmath=FRAME_FASTMATH)
def _tile_cone(
    r: FloatArray, fx: float, fy: float, cx: float, cy: float, u_lo: int, u_hi: int, v_lo: int, v_hi: int,
    mflat: FloatArray, dilated: FloatArray, moff: np.ndarray, mw: np.ndarray, ncx: int, ncy: int, res: float,
    zmax: float, ogx: float, ogy: float, oz: float, t_start: float, start_level: int,
) -> tuple[float, int]:
    """Cone walk for the pixels [u_lo, u_hi) x [v_lo, v_hi): central ray through the tile centre. The
    ray offsets from it are linear in the pixel position, so their extremes are at the corner pixels:
    spread = the largest horizontal offset of a corner ray, dz_min = the smallest vertical component
    (both widened by a relative 1e-9 and an absolute 1e-12 against rounding)."""
    xc = (0.5 * (u_lo + u_hi - 1) - cx) / fx
    yc = (0.5 * (v_lo + v_hi - 1) - cy) / fy
    half_u = 0.5 * (u_hi - 1 - u_lo) / fx
    half_v = 0.5 * (v_hi - 1 - v_lo) / fy
    ax = half_u * r[0]
    ay = half_u * r[3]
    bx = half_v * r[1]
    by = half_v * r[4]
    spread2 = max((ax + bx) ** 2 + (ay + by) ** 2, (ax - bx) ** 2 + (ay - by) ** 2)
    spread = math.sqrt(spread2) * (1.0 + 1e-9) + 1e-12
    dz_min = r[6] * xc + r[7] * yc + r[8] - (half_u * abs(r[6]) + half_v * abs(r[7])) * (1.0 + 1e-9) - 1e-12
    return cone_start(
        mflat, dilated, moff, mw, ncx, ncy, res, zmax, ogx, ogy, oz,
        (r[0] * xc + r[1] * yc + r[2]) / res, (r[3] * xc + r[4] * yc + r[5]) / res, spread, dz_min,
        t_start, start_level,
    )


@njit(cache=True, fastmath=FRAME_FASTMATH)
def _push(stack: FloatArray, k: int, u_lo: int, u_hi: int, v_lo: int, v_hi: int, t: float, level: int) -> None:
    stack[k, 0] = u_lo
    stack[k, 1] = u_hi
    stack[k, 2] = v_lo
    stack[k, 3] = v_hi
    stack[k, 4] = t
    stack[k, 5] = level


@njit(cache=True, fastmath=FRAME_FASTMATH)
def _render_tile(
    radiance: FloatArray, depth: FloatArray, cam: int, r: FloatArray, fx: float, fy: float, cx: float, cy: float,
    u_lo: int, u_hi: int, v_lo: int, v_hi: int, heights: FloatArray, geo: FloatArray, mflat: FloatArray,
    dilated: FloatArray, moff: np.ndarray, mw: np.ndarray, rflat: FloatArray, roff: np.ndarray, rw: np.ndarray,
    rh: np.ndarray, dflat: FloatArray, doff: np.ndarray, dw: np.ndarray, dh: np.ndarray,
    shade: FloatArray, ogx: float, ogy: float, oz: float, ncx: int, ncy: int, stack: FloatArray, hits: FloatArray,
) -> None:
    """Render one tile: cone walks on successively halved sub-tiles (each starting where its parent
    stopped), then every pixel traced from its smallest cone's result, then shaded (two passes per
    sub-tile, see the module docstring). `stack` (64 x 6) and `hits` (tile x tile) are scratch space."""
    res = geo[GEO_RES]
    inv_res = 1.0 / res
    inv_fx = 1.0 / fx
    zmax = geo[GEO_ZMAX]
    top = moff.shape[0] - 1
    t_tile, l_tile = _tile_cone(r, fx, fy, cx, cy, u_lo, u_hi, v_lo, v_hi, mflat, dilated, moff, mw, ncx, ncy,
                                res, zmax, ogx, ogy, oz, 0.0, top)
    # Stack of sub-tiles to refine: (u_lo, u_hi, v_lo, v_hi, t, level); depth-first over halvings.
    _push(stack, 0, u_lo, u_hi, v_lo, v_hi, t_tile, l_tile)
    count = 1
    while count > 0:
        count -= 1
        su_lo = int(stack[count, 0])
        su_hi = int(stack[count, 1])
        sv_lo = int(stack[count, 2])
        sv_hi = int(stack[count, 3])
        t_sub = stack[count, 4]
        l_sub = int(stack[count, 5])
        size = max(su_hi - su_lo, sv_hi - sv_lo)
        if size > _SMALLEST_CONE and t_sub < _INF:
            half = (size + 1) // 2
            for qv in range(sv_lo, sv_hi, half):
                for qu in range(su_lo, su_hi, half):
                    qu_hi = min(qu + half, su_hi)
                    qv_hi = min(qv + half, sv_hi)
                    t_q, l_q = _tile_cone(r, fx, fy, cx, cy, qu, qu_hi, qv, qv_hi, mflat, dilated, moff, mw,
                                          ncx, ncy, res, zmax, ogx, ogy, oz, t_sub, l_sub)
                    _push(stack, count, qu, qu_hi, qv, qv_hi, t_q, l_q)
                    count += 1
            continue
        # Pass 1: trace. A ray starts one level above its cone's level: without the cone's margins it
        # often passes above that larger node at once.
        k = 0
        for v in range(sv_lo, sv_hi):
            yn = (v - cy) / fy
            for u in range(su_lo, su_hi):
                t = _INF
                if t_sub < _INF:
                    xn = (u - cx) / fx
                    t = trace(heights, mflat, moff, mw, geo[GEO_ZMIN], zmax, ogx, ogy, oz,
                              (r[0] * xn + r[1] * yn + r[2]) * inv_res, (r[3] * xn + r[4] * yn + r[5]) * inv_res,
                              r[6] * xn + r[7] * yn + r[8], t_sub, l_sub + 1)
                hits[k] = t
                k += 1
        # Pass 2: shade.
        k = 0
        for v in range(sv_lo, sv_hi):
            yn = (v - cy) / fy
            for u in range(su_lo, su_hi):
                xn = (u - cx) / fx
                dx = r[0] * xn + r[1] * yn + r[2]
                dy = r[3] * xn + r[4] * yn + r[5]
                dz = r[6] * xn + r[7] * yn + r[8]
                t = hits[k]
                k += 1
                if t == _INF:
                    radiance[cam, v, u] = _sky(dx, dy, dz, shade)
                    depth[cam, v, u] = _INF
                else:
                    radiance[cam, v, u] = _shade_hit(
                        heights, rflat, roff, rw, rh, dflat, doff, dw, dh, shade, geo[GEO_X0], geo[GEO_Y0], res,
                        ogx + t * dx * inv_res, ogy + t * dy * inv_res, dx, dy, dz, t * inv_fx,
                    )
                    depth[cam, v, u] = t


@njit(cache=True, fastmath=FRAME_FASTMATH, parallel=True, nogil=True)
def render_kernel(
    radiance: FloatArray, depth: FloatArray, cameras: FloatArray, intrinsics: FloatArray, tile_order: np.ndarray,
    tile: int, heights: FloatArray, geo: FloatArray, mflat: FloatArray, dilated: FloatArray, moff: np.ndarray,
    mw: np.ndarray, rflat: FloatArray, roff: np.ndarray, rw: np.ndarray, rh: np.ndarray,
    dflat: FloatArray, doff: np.ndarray, dw: np.ndarray, dh: np.ndarray, shade: FloatArray,
) -> None:
    """Render n cameras at once. cameras[c] = (R_world_from_cam row-major (9), position (3));
    intrinsics = (fx, fy, cx, cy); radiance and depth are (n, H, W) float32 outputs. Work is split in
    tiles of `tile` x `tile` pixels, each rendered by `_render_tile`: `tile_order` lists the tile ids
    (camera, tile row, tile column in row-major order), ordered so that numba's equal static split of
    the list gives every thread every other tile of each row (neighbouring tiles cost about the same)."""
    height, width = radiance.shape[1], radiance.shape[2]
    fx = intrinsics[0]
    fy = intrinsics[1]
    cx = intrinsics[2]
    cy = intrinsics[3]
    x0 = geo[GEO_X0]
    y0 = geo[GEO_Y0]
    res = geo[GEO_RES]
    ncx = heights.shape[1] - 1
    ncy = heights.shape[0] - 1
    tiles_y = (height + tile - 1) // tile
    tiles_x = (width + tile - 1) // tile
    for job in prange(tile_order.shape[0]):
        row = tile_order[job] // tiles_x
        u_lo = (tile_order[job] - row * tiles_x) * tile
        cam = row // tiles_y
        v_lo = (row - cam * tiles_y) * tile
        r = cameras[cam]
        _render_tile(
            radiance, depth, cam, r, fx, fy, cx, cy, u_lo, min(u_lo + tile, width), v_lo, min(v_lo + tile, height),
            heights, geo, mflat, dilated, moff, mw, rflat, roff, rw, rh, dflat, doff, dw, dh, shade,
            (r[9] - x0) / res, (r[10] - y0) / res, r[11], ncx, ncy, np.empty((64, 6)), np.empty(tile * tile),
        )


@njit(cache=True, fastmath=False, parallel=True)
def dilate3x3(flat: FloatArray, offs: np.ndarray, ws: np.ndarray, hs: np.ndarray, out: FloatArray) -> None:
    """Per level, the max over each node's 3x3 neighbourhood (clamped at the borders), into `out`."""
    for level in range(offs.shape[0]):
        off = offs[level]
        w = ws[level]
        h = hs[level]
        for i in prange(h):
            for j in range(w):
                best = flat[off + i * w + j]
                for ii in range(max(i - 1, 0), min(i + 2, h)):
                    for jj in range(max(j - 1, 0), min(j + 2, w)):
                        best = max(best, flat[off + ii * w + jj])
                out[off + i * w + j] = best


@njit(cache=True, fastmath=False)
def _sweep(
    heights: FloatArray, res: float, sun_along: float, sun_across: float, tan_elevation: float, out: FloatArray
) -> None:
    """Shadow height map when the sun's horizontal direction is dominated by the row axis (axis 0):
    sweeping rows from the sun side, s(i, j) = max(h(i, j), s(upstream) - drop), where the upstream point
    lies one row towards the sun (linearly interpolated between columns)."""
    ny, nx = heights.shape
    step = 1 if sun_along > 0.0 else -1
    columns_per_row = sun_across / abs(sun_along)
    drop = res * math.sqrt(1.0 + columns_per_row * columns_per_row) * tan_elevation
    first = ny - 1 if step > 0 else 0
    for j in range(nx):
        out[first, j] = heights[first, j]
    for k in range(1, ny):
        i = first - step * k
        ip = i + step
        for j in range(nx):
            x = j + columns_per_row
            best = heights[i, j]
            if 0.0 <= x <= nx - 1.0:
                j0 = min(int(x), nx - 2)
                f = x - j0
                upstream = out[ip, j0] * (1.0 - f) + out[ip, j0 + 1] * f - drop
                best = max(best, upstream)
            out[i, j] = best


def shadow_height_map(heights: FloatArray, res: float, sun: FloatArray) -> FloatArray:
    """For a sun direction (unit, ENU), the height below which a point at each vertex is in shadow:
    the highest terrain towards the sun, lowered by the sun's slope over the distance. Rows are y."""
    horizontal = math.hypot(float(sun[0]), float(sun[1]))
    if horizontal < 1e-6 or sun[2] <= 0.0:
        return np.ascontiguousarray(heights, dtype=np.float32)
    tan_elevation = float(sun[2]) / horizontal
    sx = float(sun[0]) / horizontal
    sy = float(sun[1]) / horizontal
    if abs(sy) >= abs(sx):
        out = np.empty(heights.shape, dtype=np.float32)
        _sweep(np.ascontiguousarray(heights, dtype=np.float32), res, sy, sx, tan_elevation, out)
        return out
    transposed = np.empty(heights.T.shape, dtype=np.float32)
    _sweep(np.ascontiguousarray(heights.T, dtype=np.float32), res, sx, sy, tan_elevation, transposed)
    return np.ascontiguousarray(transposed.T)
