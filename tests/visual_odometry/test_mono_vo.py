"""Monocular ground-plane VO (the stereo-failed fallback) on exact synthetic scenes with rocks."""

from __future__ import annotations

import numpy as np
import pytest

from components.visual_odometry import VOParams, VOResult, mono_ground_vo, so3_log
from components.visual_odometry.geometry import Pose, rotation_about_x
from components.visual_odometry.synthetic import camera_pose, relative_motion, render_view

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
    everything = VOParams(ransac_threshold_px=1e3, huber_px=1e3, max_rms_px=1e3, inlier_gate_median_factor=1e6)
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
