"""Camera rendering of a `Terrain`: geometrically exact ray casting, Lambert shading, sky, sensor model.

`render_view` renders one pinhole camera, `render_stereo` a rectified pair (right camera at +baseline
along the left camera's x axis), `render_rig` a `StereoRig` on a rover body pose. Images are
grayscale (a panchromatic sensor), float32 in [0, 1] or uint8; depth is the camera-frame z of the
surface seen at each pixel centre (inf for sky), exact up to float rounding.
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass

import numba
import numpy as np

from hil_sim.camera import CameraIntrinsics, CameraPose, StereoRig
from hil_sim.render import kernels
from hil_sim.render.mipmap import MipChain, build_average_mip, build_max_mip
from hil_sim.render.sensor_model import SensorNoise, expose
from hil_sim.terrain import Terrain, TerrainConfig

FloatArray = np.ndarray


@dataclass(frozen=True)
class Lighting:
    """Sun and sky. sun_irradiance scales direct light, ambient the sky light (dusty Mars sky is bright);
    sky_* are sky radiances at the horizon, the zenith and the extra glow around the sun."""

    sun_irradiance: float = 1.0
    ambient: float = 0.3
    sky_horizon: float = 0.34
    sky_zenith: float = 0.22
    sky_glow: float = 0.12


@dataclass(frozen=True)
class RenderResult:
    """image: (H, W) float32 in [0, 1] or uint8; depth: (H, W) float32 camera-frame z, inf for sky."""

    image: FloatArray
    depth: FloatArray


@dataclass(frozen=True)
class StereoRenderResult:
    left: RenderResult
    right: RenderResult


@dataclass(frozen=True)
class _Scene:
    """Acceleration and filtering data derived from one terrain revision; lit-ground mipmaps are cached
    per (sun direction, lighting, shadows), as the sun moves rarely."""

    revision: int
    terrain_albedo: FloatArray
    heights: FloatArray
    geo: FloatArray
    max_mip: MipChain
    dilated_max: FloatArray
    detail_mip: MipChain
    lit_maps: dict[tuple[object, ...], MipChain]

    def lit_ground(self, shade: FloatArray) -> MipChain:
        """Mipmap of per-vertex ground radiance for these shading parameters (cached, a few kept)."""
        key = tuple(round(float(value), 9) for value in shade)
        found = self.lit_maps.get(key)
        if found is None:
            if len(self.lit_maps) >= 4:
                self.lit_maps.clear()
            sun = shade[kernels.SHADE_SUN_X : kernels.SHADE_SUN_Z + 1]
            res = float(self.geo[kernels.GEO_RES])
            use_shadows = shade[kernels.SHADE_SHADOWS] > 0 and sun[2] > 0
            shadow = kernels.shadow_height_map(self.heights, res, sun) if use_shadows else self.heights
            lit = np.empty(self.heights.shape, dtype=np.float32)
            kernels.lit_ground(self.heights, self.terrain_albedo, shadow, res, shade, lit)
            found = build_average_mip(lit)
            self.lit_maps[key] = found
        return found


# Pixels per side of the tiles whose rays are first walked together as cones (then halved down to 4x4).
_TILE = 16

_SCENES: weakref.WeakKeyDictionary[Terrain, _Scene] = weakref.WeakKeyDictionary()


def _scene_for(terrain: Terrain) -> _Scene:
    """Cached per terrain; rebuilt when the terrain's revision changes (add_rock, clear_area)."""
    scene = _SCENES.get(terrain)
    if scene is not None and scene.revision == terrain.revision:
        return scene
    heights = np.ascontiguousarray(terrain.heights, dtype=np.float32)
    geo = np.zeros(5)
    geo[kernels.GEO_X0] = terrain.x_min
    geo[kernels.GEO_Y0] = terrain.y_min
    geo[kernels.GEO_RES] = terrain.resolution_m
    geo[kernels.GEO_ZMIN] = float(heights.min()) - 1.0
    geo[kernels.GEO_ZMAX] = float(heights.max())
    max_mip = build_max_mip(heights)
    dilated = np.empty_like(max_mip.flat)
    kernels.dilate3x3(max_mip.flat, max_mip.offsets, max_mip.widths, max_mip.heights, dilated)
    scene = _Scene(
        terrain.revision, np.ascontiguousarray(terrain.albedo, dtype=np.float32), heights, geo, max_mip, dilated,
        build_average_mip(terrain.detail_texture), {},
    )
    _SCENES[terrain] = scene
    return scene


def sun_direction(azimuth_deg: float, elevation_deg: float) -> FloatArray:
    """Unit vector towards the sun in ENU from compass azimuth (0 = north, 90 = east) and elevation."""
    az = math.radians(azimuth_deg)
    el = math.radians(elevation_deg)
    return np.array([math.sin(az) * math.cos(el), math.cos(az) * math.cos(el), math.sin(el)])


def _shade_vector(terrain: Terrain, sun: FloatArray, lighting: Lighting, shadows: bool) -> FloatArray:
    shade = np.zeros(kernels.SHADE_COUNT)
    shade[kernels.SHADE_SUN_X : kernels.SHADE_SUN_Z + 1] = sun
    shade[kernels.SHADE_SUN_IRRADIANCE] = lighting.sun_irradiance
    shade[kernels.SHADE_AMBIENT] = lighting.ambient
    shade[kernels.SHADE_CONTRAST] = terrain.config.texture_contrast
    shade[kernels.SHADE_DETAIL_COS] = math.cos(terrain.detail_rotation_rad)
    shade[kernels.SHADE_DETAIL_SIN] = math.sin(terrain.detail_rotation_rad)
    shade[kernels.SHADE_DETAIL_TEXEL] = terrain.detail_texel_m
    shade[kernels.SHADE_SKY_HORIZON] = lighting.sky_horizon
    shade[kernels.SHADE_SKY_ZENITH] = lighting.sky_zenith
    shade[kernels.SHADE_SKY_GLOW] = lighting.sky_glow
    shade[kernels.SHADE_SHADOWS] = 1.0 if shadows else 0.0
    shade[kernels.SHADE_LOG2_RES] = math.log2(terrain.resolution_m)
    shade[kernels.SHADE_LOG2_TEXEL] = math.log2(terrain.detail_texel_m)
    return shade


def _checked_sun(sun_direction: FloatArray) -> FloatArray:
    sun = np.asarray(sun_direction, dtype=np.float64)
    if sun.shape != (3,) or not np.all(np.isfinite(sun)) or np.linalg.norm(sun) == 0:
        raise ValueError(f"render: sun_direction must be a finite non-zero 3-vector, got {sun_direction!r}")
    return sun / np.linalg.norm(sun)


def _interleaved_jobs(n_cams: int, height: int, width: int) -> np.ndarray:
    """Tile ids (camera, tile row, tile column; row-major) ordered so that numba's equal static split
    of the list gives thread k the tiles k, k + threads, ...: every thread gets tiles from every row
    of every image (sky rows are cheap, rows near the horizon are dear), so the threads finish
    together."""
    jobs = n_cams * ((height + _TILE - 1) // _TILE) * ((width + _TILE - 1) // _TILE)
    threads = max(1, numba.get_num_threads())
    return np.concatenate([np.arange(k, jobs, threads) for k in range(threads)]).astype(np.int64)


def render_radiance(
    terrain: Terrain,
    intrinsics: CameraIntrinsics,
    poses: list[CameraPose],
    sun_direction: FloatArray,
    *,
    lighting: Lighting | None = None,
    shadows: bool = True,
) -> tuple[FloatArray, FloatArray]:
    """Noise-free scene radiance and depth for several cameras sharing intrinsics: (n, H, W) float32 each."""
    if not poses:
        raise ValueError("render_radiance: need at least one camera pose")
    scene = _scene_for(terrain)
    sun = _checked_sun(sun_direction)
    shade = _shade_vector(terrain, sun, lighting or Lighting(), shadows)
    cameras = np.array([np.concatenate([p.R_world_from_cam.ravel(), p.position]) for p in poses])
    camera_intrinsics = np.array([intrinsics.fx, intrinsics.fy, intrinsics.cx, intrinsics.cy])
    shape = (len(poses), intrinsics.height, intrinsics.width)
    radiance = np.empty(shape, dtype=np.float32)
    depth = np.empty(shape, dtype=np.float32)
    m, lit, d = scene.max_mip, scene.lit_ground(shade), scene.detail_mip
    jobs = _interleaved_jobs(len(poses), intrinsics.height, intrinsics.width)
    kernels.render_kernel(
        radiance, depth, cameras, camera_intrinsics, jobs, _TILE,
        scene.heights, scene.geo, m.flat, scene.dilated_max, m.offsets, m.widths,
        lit.flat, lit.offsets, lit.widths, lit.heights,
        d.flat, d.offsets, d.widths, d.heights,
        shade,
    )
    return radiance, depth


def render_view(
    terrain: Terrain,
    intrinsics: CameraIntrinsics,
    cam_R_world_from_cam: FloatArray,
    cam_position: FloatArray,
    sun_direction: FloatArray,
    exposure: float = 1.0,
    *,
    gain: float = 1.0,
    rng: np.random.Generator | None = None,
    noise: SensorNoise | None = None,
    lighting: Lighting | None = None,
    shadows: bool = True,
    output_dtype: type = np.float32,
) -> RenderResult:
    """Render one camera. Noise is added only when a seeded `rng` is passed."""
    pose = CameraPose(cam_R_world_from_cam, cam_position)
    radiance, depth = render_radiance(terrain, intrinsics, [pose], sun_direction, lighting=lighting, shadows=shadows)
    image = expose(radiance[0], exposure, gain=gain, noise=noise, rng=rng, output_dtype=output_dtype)
    return RenderResult(image, depth[0])


def render_stereo(
    terrain: Terrain,
    intrinsics: CameraIntrinsics,
    cam_R_world_from_cam: FloatArray,
    cam_position: FloatArray,
    baseline_m: float,
    sun_direction: FloatArray,
    exposure: float = 1.0,
    *,
    gain: float = 1.0,
    rng: np.random.Generator | None = None,
    noise: SensorNoise | None = None,
    lighting: Lighting | None = None,
    shadows: bool = True,
    output_dtype: type = np.float32,
) -> StereoRenderResult:
    """Render a rectified pair; `cam_*` is the LEFT camera, the right one is at +baseline along its x
    axis. Both images are rendered in one parallel pass; each gets independent noise from `rng`."""
    if not baseline_m > 0:
        raise ValueError(f"render_stereo: baseline_m must be > 0, got {baseline_m}")
    left = CameraPose(cam_R_world_from_cam, cam_position)
    right = left.offset_along_x(baseline_m)
    radiance, depth = render_radiance(
        terrain, intrinsics, [left, right], sun_direction, lighting=lighting, shadows=shadows
    )
    images = expose(radiance, exposure, gain=gain, noise=noise, rng=rng, output_dtype=output_dtype)
    return StereoRenderResult(RenderResult(images[0], depth[0]), RenderResult(images[1], depth[1]))


def render_rig(
    terrain: Terrain,
    rig: StereoRig,
    R_world_from_body: FloatArray,
    body_position: FloatArray,
    sun_direction: FloatArray,
    exposure: float = 1.0,
    **options: object,
) -> StereoRenderResult:
    """Render a rover-mounted stereo rig for a body pose; options as for `render_stereo`."""
    left = rig.left_pose(R_world_from_body, body_position)
    return render_stereo(
        terrain, rig.intrinsics, left.R_world_from_cam, left.position, rig.baseline_m, sun_direction, exposure,
        **options,  # type: ignore[arg-type]
    )


def preview_rgb(result: RenderResult) -> np.ndarray:
    """Visualisation only: tint a grayscale render with Mars colours (reddish-brown ground,
    butterscotch sky) as uint8 (H, W, 3)."""
    image = result.image.astype(np.float32) / (255.0 if result.image.dtype == np.uint8 else 1.0)
    ground = np.array([1.0, 0.62, 0.42], dtype=np.float32)
    sky = np.array([0.95, 0.78, 0.6], dtype=np.float32)
    tint = np.where(np.isinf(result.depth)[..., None], sky, ground)
    return np.clip(image[..., None] * tint * 255.0, 0, 255).astype(np.uint8)


def warmup() -> None:
    """Compile (or load from the numba cache) every kernel used by terrain generation and rendering."""
    terrain = Terrain(TerrainConfig(seed=0, size_x_m=4.0, size_y_m=4.0, resolution_m=0.1, detail_size_px=16))
    intrinsics = CameraIntrinsics.from_fov(8, 8, 60.0)
    pose_R = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    render_stereo(
        terrain, intrinsics, pose_R, np.array([-1.0, 0.0, 1.0]), 0.1, np.array([0.3, 0.2, 0.9]),
        rng=np.random.default_rng(0),
    )
