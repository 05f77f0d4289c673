"""Monocular ground-plane VO (the stereo-failed fallback): exact synthetic scenes with rocks and sloped ground,
the sloped two-view model and its relief whitening, and covariance consistency on a rendered rough drive."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.visual_odometry import VOParams, VOResult, mono_ground_vo, so3_log
from components.visual_odometry.camera import Intrinsics
from components.visual_odometry.component import VisualOdometryParams, mono_geometry
from components.visual_odometry.geometry import Pose, rotation_about_x, rotation_about_z
from components.visual_odometry.mono import GroundTracks, ground_whitening, sloped_ground_model
from components.visual_odometry.solver import fit_covariance, robust_least_squares
from components.visual_odometry.synthetic import (
    TexturedPlane,
    camera_pose,
    ground_plane,
    random_texture,
    relative_motion,
    render_view,
)
from fsw.msgs.vehicle import LocomotionCommand
from hil_sim.camera import navcam_rig
from hil_sim.render import sun_direction
from hil_sim.rover import Rover
from hil_sim.sensors import StereoCamera
from hil_sim.terrain import Terrain, TerrainConfig

HEIGHT = 1.0
PITCH = np.radians(25.0)
START = camera_pose((0.0, -HEIGHT, 0.0), pitch_down=PITCH)
MOTIONS = {
    "forward 20 cm, yaw 3 deg": camera_pose((0.01, -HEIGHT, 0.20), yaw=np.radians(3.0), pitch_down=PITCH),
    "forward 10 cm, tilt change": camera_pose(
        (-0.01, -HEIGHT, 0.10), yaw=np.radians(-2.0), pitch_down=PITCH + np.radians(1.5), roll=np.radians(2.0)
    ),
    "reverse 6 cm, turn": camera_pose((0.02, -HEIGHT, -0.06), yaw=np.radians(-5.0), pitch_down=PITCH),
}


def run_vo(prev, curr, camera, prev_pose: Pose, curr_pose: Pose, **overrides) -> VOResult:
    arguments = {
        "fx": camera.fx,
        "fy": camera.fy,
        "cx": camera.cx,
        "cy": camera.cy,
        "camera_height": HEIGHT,
        # The world frame of the synthetic scenes is gravity-levelled with y down: the camera rotation is
        # its attitude relative to a levelled frame, as an IMU would give it.
        "R_level_from_cam_prev": prev_pose.R,
        "R_level_from_cam_curr": curr_pose.R,
    }
    arguments.update(overrides)
    return mono_ground_vo(prev, curr, **arguments)


def errors(result: VOResult, truth: Pose) -> tuple[float, float, np.ndarray]:
    dt = truth.t - result.t
    dr = so3_log(result.R.T @ truth.R)
    return float(np.linalg.norm(dt)), float(np.degrees(np.linalg.norm(dr))), np.concatenate([dt, dr])


@pytest.fixture(scope="module")
def rocky_views(rocky_scene, camera):
    views = {name: render_view(rocky_scene, camera, pose) for name, pose in MOTIONS.items()}
    return {"start": render_view(rocky_scene, camera, START), **views}


@pytest.mark.parametrize("name", list(MOTIONS))
def test_recovers_motion_over_rocky_ground(name, rocky_views, camera):
    truth = relative_motion(START, MOTIONS[name])
    result = run_vo(rocky_views["start"], rocky_views[name], camera, START, MOTIONS[name])
    assert result.ok, result.reason
    translation_error, rotation_error, _ = errors(result, truth)
    assert translation_error <= 0.03 * np.linalg.norm(truth.t)
    assert rotation_error < 0.2


def test_rocks_are_rejected_as_outliers(rocky_views, camera):
    name = "forward 20 cm, yaw 3 deg"
    truth = relative_motion(START, MOTIONS[name])
    robust = run_vo(rocky_views["start"], rocky_views[name], camera, START, MOTIONS[name])
    # Thresholds so wide that nothing is rejected: rock tops then pull the planar fit.
    everything = VOParams(
        ransac_threshold_px=1e3, huber_px=1e3, max_rms_px=1e3, inlier_gate_median_factor=1e6, mono_max_relief_m=1e3
    )
    naive = run_vo(rocky_views["start"], rocky_views[name], camera, START, MOTIONS[name], params=everything)
    assert robust.ok and naive.ok
    assert robust.n_inliers <= robust.n_tracked - 10
    assert naive.n_inliers == naive.n_tracked
    robust_error, _, _ = errors(robust, truth)
    naive_error, _, _ = errors(naive, truth)
    assert robust_error < 0.5 * naive_error


def test_works_on_the_stereo_scene_with_its_wall(gravel_scene, camera):
    curr = MOTIONS["forward 10 cm, tilt change"]
    result = run_vo(
        render_view(gravel_scene, camera, START), render_view(gravel_scene, camera, curr), camera, START, curr
    )
    assert result.ok, result.reason
    translation_error, rotation_error, _ = errors(result, relative_motion(START, curr))
    assert translation_error <= 0.03 * 0.1
    assert rotation_error < 0.2


def test_translation_scales_with_the_assumed_camera_height(rocky_views, camera):
    name = "forward 20 cm, yaw 3 deg"
    prev, curr = rocky_views["start"], rocky_views[name]
    nominal = run_vo(prev, curr, camera, START, MOTIONS[name])
    taller = run_vo(prev, curr, camera, START, MOTIONS[name], camera_height=1.1 * HEIGHT)
    assert nominal.ok and taller.ok
    np.testing.assert_allclose(taller.t, 1.1 * nominal.t, rtol=0.02, atol=1e-3)


def test_covariance_is_symmetric_positive_definite_and_consistent(rocky_views, camera):
    nees = []
    for name, curr in MOTIONS.items():
        result = run_vo(rocky_views["start"], rocky_views[name], camera, START, curr)
        assert result.ok, result.reason
        np.testing.assert_array_equal(result.cov, result.cov.T)
        assert np.all(np.linalg.eigvalsh(result.cov) > 0.0)
        _, _, error = errors(result, relative_motion(START, curr))
        nees.append(error @ np.linalg.solve(result.cov, error))
    assert 6.0 / 6.0 < np.mean(nees) < 6.0 * 4.0


def test_camera_looking_at_the_sky_fails_with_too_few_ground_features(rocky_scene, camera):
    up = camera_pose((0.0, -HEIGHT, 0.0), pitch_down=-np.radians(40.0))
    moved = camera_pose((0.0, -HEIGHT, 0.1), pitch_down=-np.radians(40.0))
    result = run_vo(render_view(rocky_scene, camera, up), render_view(rocky_scene, camera, moved), camera, up, moved)
    assert not result.ok
    assert result.reason.startswith("too few features")
    assert "ground" in result.reason


def test_textureless_ground_fails(camera):
    flat = np.full((camera.height, camera.width), 120, np.uint8)
    result = run_vo(flat, flat, camera, START, START)
    assert not result.ok
    assert result.reason.startswith("too few features")


def test_an_unrelated_curr_image_fails(rocky_views, noise_scene, camera):
    curr = MOTIONS["forward 10 cm, tilt change"]
    result = run_vo(rocky_views["start"], render_view(noise_scene, camera, curr), camera, START, curr)
    assert not result.ok
    assert result.reason


def test_motion_beyond_the_limits_is_implausible(rocky_views, camera):
    name = "forward 20 cm, yaw 3 deg"
    result = run_vo(
        rocky_views["start"], rocky_views[name], camera, START, MOTIONS[name], params=VOParams(max_translation_m=0.1)
    )
    assert not result.ok
    assert result.reason.startswith("implausible motion: translation")


@pytest.mark.parametrize(
    ("keyword", "value", "message"),
    [
        ("camera_height", 0.0, "camera_height"),
        ("camera_height", -1.0, "camera_height"),
        ("R_level_from_cam_prev", np.eye(3) * 2.0, "R_level_from_cam_prev: not a proper rotation"),
        ("R_level_from_cam_curr", -np.eye(3), "R_level_from_cam_curr: not a proper rotation"),
        ("R_level_from_cam_curr", np.eye(2), "R_level_from_cam_curr: expected shape"),
        ("R_level_from_cam_prev", np.full((3, 3), np.nan), "R_level_from_cam_prev: contains NaN"),
        ("fx", -1.0, "fx"),
        ("params", "fast", "params"),
    ],
)
def test_bad_arguments_raise(rocky_views, camera, keyword, value, message):
    with pytest.raises(ValueError, match=message):
        run_vo(rocky_views["start"], rocky_views["start"], camera, START, START, **{keyword: value})


def test_mismatched_images_raise(rocky_views, camera):
    with pytest.raises(ValueError, match="curr: shape"):
        run_vo(rocky_views["start"], rocky_views["start"][:100], camera, START, START)


def test_a_slightly_non_orthonormal_float32_attitude_is_accepted(rocky_views, camera):
    name = "forward 10 cm, tilt change"
    attitude = (MOTIONS[name].R @ rotation_about_x(1e-7)).astype(np.float32)
    result = run_vo(
        rocky_views["start"], rocky_views[name], camera, START, MOTIONS[name], R_level_from_cam_curr=attitude
    )
    assert result.ok, result.reason


# -- sloped ground, the two-view model, the relief whitening, honest covariance ---------------------------

FLAT_GROUND = VOParams(mono_slope_sigma=1e-6, mono_vertical_sigma_m=1e-6, mono_ground_sigma_m=1e-9,
                       mono_ground_sigma_per_m=1e-9)
"""Slopes and vertical motion pinned, no relief: the plain flat-ground planar fit, for comparison."""


@pytest.fixture(scope="module")
def tilted_views(camera):
    """Random-texture ground through the point under START, tilted 3 deg down ahead and 4 deg sideways:
    the assumed (levelled) plane is wrong ahead of the rover, as on rolling terrain."""
    rng = np.random.default_rng(7)
    flat = ground_plane(random_texture(rng, 1024), metres_per_texel=0.012, centre=(0.0, 0.0, 4.0))
    tilt = rotation_about_x(np.radians(3.0)) @ rotation_about_z(np.radians(-4.0))
    scene = [TexturedPlane(tilt @ flat.origin, tilt @ flat.axis_col, tilt @ flat.axis_row, flat.texture)]
    return {"start": render_view(scene, camera, START)} | {
        name: render_view(scene, camera, pose) for name, pose in MOTIONS.items()
    }


@pytest.mark.parametrize("name", list(MOTIONS))
def test_sloped_ground_ahead_does_not_bias_the_heading(name, tilted_views, camera):
    truth = relative_motion(START, MOTIONS[name])
    sloped = run_vo(tilted_views["start"], tilted_views[name], camera, START, MOTIONS[name])
    flat = run_vo(tilted_views["start"], tilted_views[name], camera, START, MOTIONS[name], params=FLAT_GROUND)
    assert sloped.ok and flat.ok, (sloped.reason, flat.reason)
    sloped_translation, sloped_rotation, sloped_error = errors(sloped, truth)
    flat_translation, flat_rotation, _ = errors(flat, truth)
    assert flat_rotation > 0.04
    assert sloped_rotation < 0.25 * flat_rotation
    assert sloped_translation < 0.75 * flat_translation
    assert sloped_error @ np.linalg.solve(sloped.cov, sloped_error) < 16.8  # chi-square(6) 99 %


def test_turning_in_place_is_not_degenerate(rocky_views, rocky_scene, camera):
    """Without translation the ground's slope is unobservable; its prior keeps the fit determined."""
    turned = camera_pose((0.0, -HEIGHT, 0.0), yaw=np.radians(4.0), pitch_down=PITCH)
    result = run_vo(rocky_views["start"], render_view(rocky_scene, camera, turned), camera, START, turned)
    assert result.ok, result.reason
    translation_error, rotation_error, _ = errors(result, relative_motion(START, turned))
    assert translation_error < 0.01
    assert rotation_error < 0.1
    assert np.all(np.isfinite(result.cov)) and np.all(np.linalg.eigvalsh(result.cov) > 0.0)


@given(
    state=st.tuples(
        st.floats(-0.3, 0.3), st.floats(-0.05, 0.05), st.floats(-0.3, 0.3), st.floats(-0.2, 0.2),
        st.floats(-0.15, 0.15), st.floats(-0.15, 0.15),
    ),
    seed=st.integers(0, 1000),
)
@settings(max_examples=25, deadline=None, derandomize=True)
def test_sloped_ground_model_jacobians_match_finite_differences(state, seed):
    rng = np.random.default_rng(seed)
    n = 12
    flat_points = np.column_stack([rng.uniform(-3.0, 3.0, n), np.full(n, HEIGHT), rng.uniform(1.5, 6.0, n)])
    tracks = GroundTracks(rng.uniform(0.0, 256.0, (n, 2)), flat_points, flat_points)
    intrinsics = Intrinsics(200.0, 200.0, 127.5, 127.5)
    R_prev = START.R
    x = np.array(state)
    residuals, jacobian, d_height = sloped_ground_model(x, tracks, intrinsics, R_prev, HEIGHT)
    visible = np.all(np.isfinite(residuals), axis=1)
    step = 1e-6
    for k in range(6):
        dx = np.zeros(6)
        dx[k] = step
        ahead = sloped_ground_model(x + dx, tracks, intrinsics, R_prev, HEIGHT)[0]
        behind = sloped_ground_model(x - dx, tracks, intrinsics, R_prev, HEIGHT)[0]
        numeric = (ahead - behind)[visible] / (2.0 * step)
        np.testing.assert_allclose(jacobian[visible, :, k], numeric, rtol=1e-4, atol=1e-4)
    higher = sloped_ground_model(x, tracks, intrinsics, R_prev, HEIGHT + step)[0]
    lower = sloped_ground_model(x, tracks, intrinsics, R_prev, HEIGHT - step)[0]
    np.testing.assert_allclose(d_height[visible], ((higher - lower) / (2.0 * step))[visible], rtol=1e-4, atol=1e-4)


@given(
    j=st.tuples(st.floats(-50.0, 50.0), st.floats(-50.0, 50.0)).filter(lambda v: np.hypot(*v) > 1e-3),
    pixel=st.floats(0.01, 2.0),
    relief=st.floats(0.0, 5.0),
)
@settings(max_examples=100, deadline=None, derandomize=True)
def test_ground_whitening_turns_the_relief_covariance_into_pixel_noise(j, pixel, relief):
    direction = np.array(j)
    W = ground_whitening(direction[None], pixel, relief)[0]
    covariance = pixel**2 * np.eye(2) + relief**2 * np.outer(direction, direction)
    rounding = 1e-12 * float(np.abs(covariance).max())
    np.testing.assert_allclose(W @ covariance @ W.T, pixel**2 * np.eye(2), rtol=1e-8, atol=rounding)
    across = np.array([-direction[1], direction[0]])
    np.testing.assert_allclose(W @ across, across, rtol=1e-12, atol=1e-12)


def test_a_gaussian_prior_gives_the_posterior_mean_and_covariance():
    """Linear problem r = A x - b (2-D observations, unit noise) with a prior on x[1]: the fit and its
    covariance are the textbook posterior."""
    rng = np.random.default_rng(2)
    A = rng.normal(size=(30, 2, 2))
    b = rng.normal(size=(30, 2))
    prior_sigma = np.array([np.inf, 0.1])
    weight = np.diag(1.0 / prior_sigma)
    fit = robust_least_squares(
        np.zeros(2),
        lambda x: (A @ x - b, A),
        lambda x, step: x + step,
        huber_threshold=1e6,
        max_iterations=10,
        tolerance=1e-12,
        prior=lambda x: (weight @ x, weight),
    )
    information = np.einsum("nik,nil->kl", A, A) + np.diag(1.0 / prior_sigma**2)
    expected_mean = np.linalg.solve(information, np.einsum("nik,ni->k", A, b))
    np.testing.assert_allclose(fit.state, expected_mean, rtol=1e-9, atol=1e-12)
    unit_noise = np.ones((30, 2)) * np.sqrt((2 * 30 - 2) / (2 * 30))
    cov = fit_covariance(fit, 0.0, unit_noise, np.diag(1.0 / prior_sigma**2))
    np.testing.assert_allclose(cov, np.linalg.inv(information), rtol=1e-9)


@pytest.fixture(scope="module")
def rough_drive():
    """Ten NavCam steps of 0.25 m rendered over the default scenario's relief (ridges included)."""
    camera = StereoCamera(navcam_rig(256, 256), sun_direction=sun_direction(120.0, 35.0), rng=np.random.default_rng(3))
    terrain = Terrain(TerrainConfig(seed=3, size_x_m=16.0, size_y_m=16.0, center_x_m=4.0, relief_amplitude_m=0.8,
                                    ridge_amplitude_m=0.5, rock_abundance_k=0.02, sand_fraction=0.2,
                                    detail_size_px=512))
    terrain.clear_area(0.0, 0.0, 1.0)
    rover = Rover(terrain, x=0.0, y=0.0, yaw=0.0, rng=np.random.default_rng(0))
    shots = []
    for step in range(50 * 10 + 1):
        if step % 50 == 0:
            R, p = rover.rotation(), rover.position()
            shots.append((camera.capture(terrain, R, p).left, R, camera.rig.left_pose(R, p)))
        rover.command(LocomotionCommand(mode="drive", speed_m_s=0.25, curvature_1_m=0.1), step * 0.02)
        rover.step(0.02)
    return camera, shots


def test_covariance_is_consistent_on_a_rendered_drive_over_rough_ground(rough_drive):
    """NEES against the true camera motion (attitudes are true here, so about 4 of the 6 dimensions carry
    error): the covariance neither over- nor under-claims by much."""
    camera, shots = rough_drive
    k = camera.rig.intrinsics
    geometry_params = VisualOdometryParams()
    nees = []
    for (left_a, R_a, pose_a), (left_b, R_b, pose_b) in itertools.pairwise(shots):
        geometry = mono_geometry(R_a, R_b, geometry_params, "left")
        result = mono_ground_vo(
            left_a, left_b, fx=k.fx, fy=k.fy, cx=k.cx, cy=k.cy, camera_height=geometry.height_m,
            R_level_from_cam_prev=geometry.R_level_from_cam_prev, R_level_from_cam_curr=geometry.R_level_from_cam_curr,
        )
        assert result.ok, result.reason
        R_true = pose_a.R_world_from_cam.T @ pose_b.R_world_from_cam
        error = np.concatenate([pose_a.cam_from_world(pose_b.position) - result.t, so3_log(result.R.T @ R_true)])
        nees.append(float(error @ np.linalg.solve(result.cov, error)))
    assert max(nees) < 22.5  # chi-square(6) 99.9 %: the localisation filter's VO gate
    assert 1.0 < np.mean(nees) < 12.0
