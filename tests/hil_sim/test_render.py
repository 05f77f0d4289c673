"""Camera model and renderer: projection, exact depth, stereo disparity, occlusion, sky, lighting, noise."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil_sim.camera import (
    CameraIntrinsics,
    CameraPose,
    hazcam_rig,
    look_at,
    navcam_rig,
    project,
    rotation_body_from_camera,
    rotation_world_from_body,
)
from hil_sim.render import (
    SensorNoise,
    kernels,
    render_rig,
    render_stereo,
    render_view,
    sun_direction,
    warmup,
)
from hil_sim.render.renderer import _scene_for
from hil_sim.terrain import Hill, Terrain, TerrainConfig

SUN = sun_direction(azimuth_deg=200.0, elevation_deg=40.0)


def flat_terrain(**overrides: object) -> Terrain:
    settings_: dict[str, object] = {
        "size_x_m": 30.0, "size_y_m": 30.0, "resolution_m": 0.05, "relief_amplitude_m": 0.0,
        "ridge_amplitude_m": 0.0, "rock_abundance_k": 0.0, "sand_fraction": 0.0, "bedrock_fraction": 0.0,
        "detail_size_px": 256,
    }
    settings_.update(overrides)
    return Terrain(TerrainConfig(**settings_))  # type: ignore[arg-type]


@pytest.fixture(scope="module", autouse=True)
def compiled() -> None:
    warmup()


@pytest.fixture(scope="module")
def rough() -> Terrain:
    return Terrain(TerrainConfig(seed=21, size_x_m=40.0, size_y_m=40.0, rock_abundance_k=0.12, detail_size_px=256))


def forward_pose(terrain: Terrain, x: float = 0.0, y: float = 0.0, height: float = 2.0, pitch_deg: float = 25.0,
                 yaw_deg: float = 0.0) -> CameraPose:
    """A forward camera `height` above the ground at (x, y), heading `yaw_deg`, tilted down."""
    R_wb = rotation_world_from_body(math.radians(yaw_deg))
    R_wc = R_wb @ rotation_body_from_camera(math.radians(pitch_deg))
    return CameraPose(R_wc, np.array([x, y, terrain.height_at(x, y) + height]))


def pixel_rays_world(intrinsics: CameraIntrinsics, pose: CameraPose) -> np.ndarray:
    return intrinsics.pixel_rays() @ pose.R_world_from_cam.T


# -- camera model -----------------------------------------------------------------------------------


def test_intrinsics_from_fov_follow_the_convention() -> None:
    intr = CameraIntrinsics.from_fov(1024, 768, 65.0)
    assert intr.fx == pytest.approx(512 / math.tan(math.radians(32.5)))
    assert intr.fy == intr.fx
    assert (intr.cx, intr.cy) == (511.5, 383.5)
    assert intr.K[0, 2] == 511.5
    small = intr.scaled(256, 192)
    assert small.fx == pytest.approx(intr.fx / 4) and small.hfov_rad == pytest.approx(intr.hfov_rad)
    with pytest.raises(ValueError, match="hfov"):
        CameraIntrinsics.from_fov(10, 10, 190.0)


@settings(max_examples=60, deadline=None)
@given(
    x=st.floats(-3, 3), y=st.floats(-3, 3), z=st.floats(0.2, 50),
    yaw=st.floats(-math.pi, math.pi), pitch=st.floats(-0.5, 0.5), roll=st.floats(-0.3, 0.3),
)
def test_project_inverts_the_pixel_ray(x: float, y: float, z: float, yaw: float, pitch: float, roll: float) -> None:
    intr = CameraIntrinsics.from_fov(320, 240, 70.0)
    pose = CameraPose(rotation_world_from_body(yaw, pitch, roll), np.array([1.0, -2.0, 3.0]))
    world = pose.world_from_cam(np.array([x, y, z]))
    u, v, depth = project(world, intr, pose)
    assert depth == pytest.approx(z, rel=1e-9)
    assert u == pytest.approx(intr.fx * x / z + intr.cx, abs=1e-7)
    assert v == pytest.approx(intr.fy * y / z + intr.cy, abs=1e-7)


def test_points_behind_the_camera_do_not_project() -> None:
    intr = CameraIntrinsics.from_fov(64, 64, 60.0)
    pose = look_at((0, 0, 1), (5, 0, 1))
    u, v, depth = project(np.array([[-2.0, 0.0, 1.0], [2.0, 0.0, 1.0]]), intr, pose)
    assert depth[0] < 0 and np.isnan(u[0]) and np.isnan(v[0])
    assert u[1] == pytest.approx(intr.cx) and v[1] == pytest.approx(intr.cy)


def test_stereo_rig_geometry() -> None:
    rig = navcam_rig(512, 512)
    R_wb = rotation_world_from_body(0.4, 0.05, -0.02)
    body = np.array([3.0, 4.0, 1.0])
    left = rig.left_pose(R_wb, body)
    right = rig.right_pose(R_wb, body)
    assert np.allclose(right.position - left.position, rig.baseline_m * left.R_world_from_cam[:, 0])
    assert np.allclose(left.R_world_from_cam, right.R_world_from_cam)
    centre = 0.5 * (left.position + right.position)
    assert np.allclose(centre, body + R_wb @ np.array(rig.mount_position_body))
    level = navcam_rig().left_pose(np.eye(3), np.zeros(3))
    forward = level.R_world_from_cam[:, 2]
    assert math.degrees(math.asin(-forward[2])) == pytest.approx(25.0)
    assert level.R_world_from_cam[:, 0] @ np.array([0.0, -1.0, 0.0]) == pytest.approx(1.0)
    assert rig.intrinsics.width == 512 and rig.native_width == 1024
    haz = hazcam_rig()
    assert haz.mount_position_body[2] < navcam_rig().mount_position_body[2]
    assert haz.intrinsics.hfov_rad > rig.intrinsics.hfov_rad and haz.pitch_down_rad > rig.pitch_down_rad


# -- renderer geometry ------------------------------------------------------------------------------


def test_flat_ground_depth_is_exact_and_sky_is_inf() -> None:
    terrain = flat_terrain()
    rig = navcam_rig(128, 128)
    pose = rig.left_pose(np.eye(3), np.zeros(3))
    result = render_view(terrain, rig.intrinsics, pose.R_world_from_cam, pose.position, SUN)
    rays = pixel_rays_world(rig.intrinsics, pose)
    with np.errstate(divide="ignore"):
        t_plane = -pose.position[2] / rays[..., 2]
    hit_point = pose.position + t_plane[..., None] * rays
    inside = (rays[..., 2] < 0) & (np.abs(hit_point[..., 0]) < 14.9) & (np.abs(hit_point[..., 1]) < 14.9)
    assert inside.mean() > 0.6
    assert np.allclose(result.depth[inside], t_plane[inside], rtol=1e-5)
    assert np.all(np.isinf(result.depth[rays[..., 2] >= 0]))
    assert result.depth.dtype == np.float32 and result.image.shape == (128, 128)
    bottom_row_reach = np.min(t_plane[-1] * np.hypot(rays[-1, :, 0], rays[-1, :, 1]))
    assert 1.0 < bottom_row_reach < 1.5


def reference_depth(terrain: Terrain, origin: np.ndarray, ray: np.ndarray, t_max: float) -> float:
    """Independent check: dense sampling along the ray (2 mm of camera depth) + bisection."""
    ts = np.arange(0.0, t_max, 0.002)
    points = origin + ts[:, None] * ray
    gap = points[:, 2] - terrain.height_at(points[:, 0], points[:, 1])
    outside = ~((points[:, 0] >= terrain.x_min) & (points[:, 0] <= terrain.x_max)
                & (points[:, 1] >= terrain.y_min) & (points[:, 1] <= terrain.y_max))
    below = np.flatnonzero((gap <= 0) & ~outside)
    if below.size == 0 or (np.any(outside[: below[0]])):
        return math.inf
    lo, hi = ts[below[0] - 1], ts[below[0]]
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        p = origin + mid * ray
        if p[2] - terrain.height_at(p[0], p[1]) > 0:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)


def test_depth_matches_an_independent_ray_march_on_rough_terrain(rough: Terrain) -> None:
    intr = CameraIntrinsics.from_fov(96, 96, 70.0)
    pose = forward_pose(rough, -8.0, -3.0, height=1.2, pitch_deg=20.0, yaw_deg=15.0)
    result = render_view(rough, intr, pose.R_world_from_cam, pose.position, SUN)
    rays = pixel_rays_world(intr, pose)
    rng = np.random.default_rng(4)
    pixels = rng.integers(0, 96, size=(150, 2))
    finite = 0
    for v, u in pixels:
        rendered = float(result.depth[v, u])
        expected = reference_depth(rough, pose.position, rays[v, u], 30.0 if math.isinf(rendered) else rendered + 0.05)
        if math.isinf(rendered):
            assert math.isinf(expected) or expected > 29.0, (u, v)
            continue
        finite += 1
        assert rendered == pytest.approx(expected, abs=2e-3), (u, v)
        point = pose.position + rendered * rays[v, u]
        assert point[2] == pytest.approx(rough.height_at(point[0], point[1]), abs=1e-4)
        pu, pv, pz = project(point, intr, pose)
        assert (pu, pv, pz) == pytest.approx((u, v, rendered), abs=1e-4)
    assert finite > 100


def test_terrain_point_renders_where_the_camera_projects_it(rough: Terrain) -> None:
    intr = CameraIntrinsics.from_fov(160, 120, 65.0)
    pose = forward_pose(rough, 2.0, 1.0, height=2.0, pitch_deg=25.0, yaw_deg=-30.0)
    result = render_view(rough, intr, pose.R_world_from_cam, pose.position, SUN)
    rng = np.random.default_rng(8)
    checked = 0
    for _ in range(400):
        distance = rng.uniform(2.0, 10.0)
        bearing = rng.uniform(-0.4, 0.4)
        heading = pose.R_world_from_cam[:, 2]
        angle = math.atan2(heading[1], heading[0]) + bearing
        x = pose.position[0] + distance * math.cos(angle)
        y = pose.position[1] + distance * math.sin(angle)
        point = np.array([x, y, rough.height_at(x, y)])
        u, v, z = project(point, intr, pose)
        iu, iv = round(float(u)), round(float(v))
        if not (0 <= iu < intr.width and 0 <= iv < intr.height):
            continue
        # Move the point to the exact pixel centre along its surface so the comparison is exact.
        ray = pose.R_world_from_cam @ np.array([(iu - intr.cx) / intr.fx, (iv - intr.cy) / intr.fy, 1.0])
        exact = reference_depth(rough, pose.position, ray, float(z) + 0.5)
        if not math.isfinite(exact) or abs(exact - z) > 0.05 * z:
            continue  # the point is hidden behind something nearer: covered by the occlusion test
        assert result.depth[iv, iu] == pytest.approx(exact, abs=2e-3)
        checked += 1
    assert checked > 100


def test_rock_in_front_hides_the_ground_behind_it() -> None:
    terrain = flat_terrain()
    intr = CameraIntrinsics.from_fov(128, 128, 60.0)
    pose = look_at((0.0, 0.0, 1.0), (6.0, 0.0, 0.0))
    before = render_view(terrain, intr, pose.R_world_from_cam, pose.position, SUN)
    behind = np.array([7.0, 0.0, 0.0])
    u, v, z_behind = project(behind, intr, pose)
    iu, iv = round(float(u)), round(float(v))
    assert before.depth[iv, iu] == pytest.approx(z_behind, rel=0.02)
    terrain.add_rock(5.0, 0.0, diameter=1.0, height=0.6)
    after = render_view(terrain, intr, pose.R_world_from_cam, pose.position, SUN)
    assert after.depth[iv, iu] < 0.8 * z_behind
    rays = pixel_rays_world(intr, pose)
    seen = pose.position + float(after.depth[iv, iu]) * rays[iv, iu]
    assert seen[2] > 0.05 and abs(seen[0] - 5.0) < 0.5
    changed = after.depth < before.depth - 1e-3
    assert 20 < changed.sum() < 0.5 * changed.size
    assert np.all(after.depth <= before.depth + 1e-5)


def test_rays_leaving_the_terrain_see_sky() -> None:
    terrain = flat_terrain(size_x_m=10.0, size_y_m=10.0)
    intr = CameraIntrinsics.from_fov(64, 64, 60.0)
    up = look_at((0.0, 0.0, 2.0), (0.0, 0.1, 50.0), up=(0.0, 1.0, 0.0))
    assert np.all(np.isinf(render_view(terrain, intr, up.R_world_from_cam, up.position, SUN).depth))
    outside = look_at((20.0, 0.0, 2.0), (40.0, 0.0, 0.0))
    assert np.all(np.isinf(render_view(terrain, intr, outside.R_world_from_cam, outside.position, SUN).depth))
    grazing = look_at((0.0, 0.0, 0.5), (20.0, 0.0, 0.0))
    depth = render_view(terrain, intr, grazing.R_world_from_cam, grazing.position, SUN).depth
    assert np.isinf(depth[:32]).all() and np.isfinite(depth[-1]).all()


def test_stereo_disparity_matches_depth_on_textured_ground(rough: Terrain) -> None:
    rig = navcam_rig(320, 320)
    R_wb = rotation_world_from_body(math.radians(40.0), math.radians(1.0), math.radians(-2.0))
    body = np.array([-6.0, -4.0, rough.height_at(-6.0, -4.0)])
    pair = render_rig(rough, rig, R_wb, body, SUN)
    left = pair.left.image
    right = pair.right.image
    fx = rig.intrinsics.fx
    half = 7
    errors = []
    for v in range(150, 310, 12):
        for u in range(40, 300, 12):
            depth_patch = pair.left.depth[v - half : v + half + 1, u - half : u + half + 1]
            if not np.all(np.isfinite(depth_patch)):
                continue
            inverse = 1.0 / depth_patch  # linear in the image on a plane, so disparity is too
            if np.abs(np.diff(inverse, 2, axis=0)).max() > 0.01 * inverse.mean() or np.abs(
                np.diff(inverse, 2, axis=1)
            ).max() > 0.01 * inverse.mean():
                continue  # a depth edge (rock outline) inside the patch
            truth = fx * rig.baseline_m / float(pair.left.depth[v, u])
            template = left[v - half : v + half + 1, u - half : u + half + 1]
            if template.std() < 0.01:
                continue
            lo = max(u - half - int(2 * truth) - 6, 0)
            strip = right[v - half : v + half + 1, lo : u + half + 1]
            scores = cv2.matchTemplate(strip, template, cv2.TM_CCOEFF_NORMED)[0]
            best = int(np.argmax(scores))
            if best in (0, len(scores) - 1):
                continue
            a, b, c = scores[best - 1], scores[best], scores[best + 1]
            offset = 0.5 * (a - c) / (a - 2 * b + c)
            measured = u - half - (lo + best + offset)
            errors.append(measured - truth)
    errors_px = np.abs(np.array(errors))
    assert errors_px.size > 60
    assert np.median(errors_px) < 0.15
    assert np.mean(errors_px < 0.5) > 0.95


# -- appearance -------------------------------------------------------------------------------------


def test_lighting_follows_the_sun() -> None:
    terrain = flat_terrain(hills=(Hill(8.0, 0.0, radius_m=4.0, max_slope_deg=30.0),), texture_contrast=0.0)
    intr = CameraIntrinsics.from_fov(96, 96, 60.0)
    pose = look_at((0.0, 0.0, 6.0), (8.0, 0.0, 0.0))
    u_south, v_south, _ = project(np.array([8.0, -2.0, terrain.height_at(8.0, -2.0)]), intr, pose)
    u_north, v_north, _ = project(np.array([8.0, 2.0, terrain.height_at(8.0, 2.0)]), intr, pose)

    def brightness(sun: np.ndarray) -> tuple[float, float]:
        image = render_view(terrain, intr, pose.R_world_from_cam, pose.position, sun).image
        south = image[round(float(v_south)), round(float(u_south))]
        north = image[round(float(v_north)), round(float(u_north))]
        return float(south), float(north)

    south, north = brightness(sun_direction(180.0, 30.0))
    assert south > 1.5 * north
    south, north = brightness(sun_direction(0.0, 30.0))
    assert north > 1.5 * south
    night = render_view(terrain, intr, pose.R_world_from_cam, pose.position, sun_direction(0.0, -10.0)).image
    noon = render_view(terrain, intr, pose.R_world_from_cam, pose.position, sun_direction(0.0, 80.0)).image
    assert 0.0 < night.mean() < 0.6 * noon.mean()


def test_rocks_cast_shadows_away_from_the_sun() -> None:
    terrain = flat_terrain(texture_contrast=0.0)
    terrain.add_rock(0.0, 0.0, diameter=1.0, height=0.8)
    intr = CameraIntrinsics.from_fov(128, 128, 60.0)
    pose = look_at((0.0, -0.01, 8.0), (0.0, 0.0, 0.0), up=(0.0, 1.0, 0.0))
    sun = sun_direction(90.0, 30.0)
    image = render_view(terrain, intr, pose.R_world_from_cam, pose.position, sun).image
    unshadowed = render_view(terrain, intr, pose.R_world_from_cam, pose.position, sun, shadows=False).image

    def pixel(x: float, y: float) -> tuple[int, int]:
        u, v, _ = project(np.array([x, y, 0.0]), intr, pose)
        return round(float(v)), round(float(u))

    down_sun = pixel(-1.0, 0.0)
    up_sun = pixel(1.0, 0.0)
    assert image[down_sun] < 0.6 * image[up_sun]
    assert unshadowed[down_sun] == pytest.approx(unshadowed[up_sun], rel=0.05)


def test_texture_is_present_at_pixel_scale_near_the_camera(rough: Terrain) -> None:
    rig = navcam_rig(512, 512)
    pose = rig.left_pose(rotation_world_from_body(0.2), np.array([0.0, 0.0, rough.height_at(0.0, 0.0)]))
    image = render_view(rough, rig.intrinsics, pose.R_world_from_cam, pose.position, SUN).image
    near = image[-64:, 192:320].astype(np.float64)
    pixel_gradient = np.abs(np.diff(near, axis=1))
    assert np.median(pixel_gradient) > 0.004
    far = image[200:240, :].astype(np.float64)
    assert np.median(np.abs(np.diff(far, axis=1))) > 0.004


def test_noise_is_seeded_and_sized(rough: Terrain) -> None:
    intr = CameraIntrinsics.from_fov(64, 64, 60.0)
    pose = forward_pose(rough)
    args = (rough, intr, pose.R_world_from_cam, pose.position, SUN)
    clean = render_view(*args).image
    assert np.array_equal(clean, render_view(*args).image)
    a = render_view(*args, rng=np.random.default_rng(5)).image
    b = render_view(*args, rng=np.random.default_rng(5)).image
    c = render_view(*args, rng=np.random.default_rng(6)).image
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)
    model = SensorNoise(read_noise=0.02, shot_noise=0.0)
    noisy = render_view(*args, rng=np.random.default_rng(1), noise=model).image
    inside = (clean > 0.1) & (clean < 0.9)
    assert np.std((noisy - clean)[inside]) == pytest.approx(0.02, rel=0.15)


def test_exposure_gain_and_uint8_output(rough: Terrain) -> None:
    intr = CameraIntrinsics.from_fov(48, 48, 60.0)
    pose = forward_pose(rough)
    args = (rough, intr, pose.R_world_from_cam, pose.position, SUN)
    base = render_view(*args, exposure=0.5).image
    brighter = render_view(*args, exposure=0.5, gain=1.5).image
    assert np.allclose(np.minimum(base * 1.5, 1.0), brighter, atol=1e-6)
    as_bytes = render_view(*args, exposure=0.5, output_dtype=np.uint8).image
    assert as_bytes.dtype == np.uint8
    assert np.abs(as_bytes.astype(np.float64) - base * 255).max() <= 0.5 + 1e-6
    with pytest.raises(ValueError, match="exposure"):
        render_view(*args, exposure=0.0)
    with pytest.raises(ValueError, match="sun_direction"):
        render_view(rough, intr, pose.R_world_from_cam, pose.position, np.zeros(3))
    with pytest.raises(ValueError, match="baseline"):
        render_stereo(rough, intr, pose.R_world_from_cam, pose.position, 0.0, SUN)


def test_stereo_left_view_equals_single_view(rough: Terrain) -> None:
    intr = CameraIntrinsics.from_fov(64, 48, 65.0)
    pose = forward_pose(rough, 1.0, 1.0)
    single = render_view(rough, intr, pose.R_world_from_cam, pose.position, SUN)
    pair = render_stereo(rough, intr, pose.R_world_from_cam, pose.position, 0.2, SUN)
    assert np.array_equal(single.image, pair.left.image)
    assert np.array_equal(single.depth, pair.left.depth)
    right_pose = pose.offset_along_x(0.2)
    right = render_view(rough, intr, right_pose.R_world_from_cam, right_pose.position, SUN)
    assert np.array_equal(right.depth, pair.right.depth)


def test_terrain_edits_reach_the_renderer() -> None:
    terrain = flat_terrain()
    intr = CameraIntrinsics.from_fov(48, 48, 50.0)
    pose = look_at((0.0, 0.0, 2.0), (4.0, 0.0, 0.0))
    first = render_view(terrain, intr, pose.R_world_from_cam, pose.position, SUN).depth
    terrain.add_rock(4.0, 0.0, 0.8, 0.5)
    second = render_view(terrain, intr, pose.R_world_from_cam, pose.position, SUN).depth
    assert second[24, 24] < first[24, 24] - 0.1
    terrain.clear_area(4.0, 0.0, 0.1)
    third = render_view(terrain, intr, pose.R_world_from_cam, pose.position, SUN).depth
    assert np.array_equal(first, third)


# -- fast paths (cones, two-pass tiles) against the plain per-ray trace -----------------------------------


@pytest.fixture(scope="module")
def hilly() -> Terrain:
    return Terrain(TerrainConfig(
        seed=5, size_x_m=40.0, size_y_m=40.0, rock_abundance_k=0.1, detail_size_px=64,
        hills=(Hill(4.0, 3.0, 9.0, 28.0), Hill(-9.0, -6.0, 5.0, 35.0)),
    ))


def random_poses(terrain: Terrain, rng: np.random.Generator, count: int) -> list[CameraPose]:
    """Cameras at random places (many on the hills' flanks), 0.3-3 m above the ground, any heading,
    pitched from 10 deg up to 60 deg down and rolled up to +-35 deg."""
    poses = []
    for _ in range(count):
        x, y = rng.uniform(-14.0, 14.0, size=2)
        R_wb = rotation_world_from_body(rng.uniform(-math.pi, math.pi), rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6))
        R_wc = R_wb @ rotation_body_from_camera(math.radians(rng.uniform(-10.0, 60.0)))
        poses.append(CameraPose(R_wc, np.array([x, y, terrain.height_at(x, y) + rng.uniform(0.3, 3.0)])))
    return poses


def plain_trace_depth(terrain: Terrain, intr: CameraIntrinsics, pose: CameraPose) -> np.ndarray:
    """Float64 depth per pixel from the per-ray trace alone: from t = 0 at the quadtree's top level."""
    scene = _scene_for(terrain)
    m, geo = scene.max_mip, scene.geo
    res = float(geo[kernels.GEO_RES])
    origin = ((pose.position[0] - geo[kernels.GEO_X0]) / res, (pose.position[1] - geo[kernels.GEO_Y0]) / res)
    rays = pixel_rays_world(intr, pose)
    depth = np.empty((intr.height, intr.width))
    for v in range(intr.height):
        for u in range(intr.width):
            dx, dy, dz = rays[v, u]
            depth[v, u] = kernels.trace(
                scene.heights, m.flat, m.offsets, m.widths, geo[kernels.GEO_ZMIN], geo[kernels.GEO_ZMAX],
                origin[0], origin[1], float(pose.position[2]), dx / res, dy / res, dz, 0.0, m.levels - 1,
            )
    return depth


def test_rendered_depth_equals_the_plain_trace_on_random_poses(hilly: Terrain) -> None:
    intr = CameraIntrinsics.from_fov(72, 56, 75.0)
    rng = np.random.default_rng(31)
    ground = 0
    for pose in random_poses(hilly, rng, 10):
        rendered = render_view(hilly, intr, pose.R_world_from_cam, pose.position, SUN).depth
        expected = plain_trace_depth(hilly, intr, pose)
        assert np.array_equal(np.isinf(rendered), np.isinf(expected))
        finite = np.isfinite(expected)
        np.testing.assert_allclose(rendered[finite], expected[finite], rtol=1e-6)
        ground += int(finite.sum())
    assert ground > 0.3 * 10 * intr.width * intr.height


def test_tile_cones_never_pass_a_hit(hilly: Terrain) -> None:
    """The cone walk's result is a lower bound of every hit in its tile, and a useful one."""
    intr = CameraIntrinsics.from_fov(64, 64, 70.0)
    scene = _scene_for(hilly)
    m, geo = scene.max_mip, scene.geo
    res = float(geo[kernels.GEO_RES])
    rng = np.random.default_rng(12)
    progress = []
    for pose in random_poses(hilly, rng, 6):
        depth = plain_trace_depth(hilly, intr, pose)
        camera = np.concatenate([pose.R_world_from_cam.ravel(), pose.position])
        for _ in range(40):
            u_lo, v_lo = (int(k) for k in rng.integers(0, 60, size=2))
            u_hi = min(u_lo + int(rng.integers(1, 20)), intr.width)
            v_hi = min(v_lo + int(rng.integers(1, 20)), intr.height)
            t_cone, _ = kernels._tile_cone(
                camera, intr.fx, intr.fy, intr.cx, intr.cy, u_lo, u_hi, v_lo, v_hi, m.flat, scene.dilated_max,
                m.offsets, m.widths, hilly.nx - 1, hilly.ny - 1, res, geo[kernels.GEO_ZMAX],
                (pose.position[0] - geo[kernels.GEO_X0]) / res, (pose.position[1] - geo[kernels.GEO_Y0]) / res,
                float(pose.position[2]), 0.0, m.levels - 1,
            )
            nearest = float(depth[v_lo:v_hi, u_lo:u_hi].min())
            assert t_cone <= nearest, (u_lo, u_hi, v_lo, v_hi)
            if math.isfinite(nearest):
                progress.append(t_cone / nearest)
    assert len(progress) > 100 and np.median(progress) > 0.5
