"""Stereo VO on exact synthetic scenes: accuracy, covariance, every failure check, argument errors."""

from __future__ import annotations

import numpy as np
import pytest

from components.visual_odometry import VOParams, VOResult, compose, so3_log, stereo_vo
from components.visual_odometry.geometry import Pose, rotation_angle
from components.visual_odometry.synthetic import camera_pose, relative_motion, render_stereo, stereo_frames

BASELINE = 0.15
HEIGHT = 1.0
PITCH = np.radians(25.0)
START = camera_pose((0.0, -HEIGHT, 0.0), pitch_down=PITCH)

# (name, curr pose): forward drives, turns, a side step with tilt changes, reversing, turning on the spot.
MOTIONS = {
    "forward 10 cm": camera_pose((0.0, -HEIGHT, 0.10), pitch_down=PITCH),
    "forward 15 cm, yaw 3 deg": camera_pose((0.01, -HEIGHT, 0.15), yaw=np.radians(3.0), pitch_down=PITCH),
    "side step, tilt change": camera_pose(
        (0.05, -HEIGHT + 0.01, 0.04), yaw=np.radians(-4.0), pitch_down=PITCH + np.radians(1.0), roll=np.radians(1.0)
    ),
    "reverse 8 cm": camera_pose((0.0, -HEIGHT, -0.08), yaw=np.radians(-1.0), pitch_down=PITCH),
}


def run_vo(frames, camera, params: VOParams | None = None) -> VOResult:
    return stereo_vo(*frames, fx=camera.fx, fy=camera.fy, cx=camera.cx, cy=camera.cy, baseline=BASELINE, params=params)


def errors(result: VOResult, truth: Pose) -> tuple[float, float, np.ndarray]:
    """(translation error m, rotation error deg, 6-vector error in the covariance's coordinates)."""
    dt = truth.t - result.t
    dr = so3_log(result.R.T @ truth.R)
    return float(np.linalg.norm(dt)), float(np.degrees(np.linalg.norm(dr))), np.concatenate([dt, dr])


@pytest.fixture(scope="module")
def gravel_frames(gravel_scene, camera):
    return {name: stereo_frames(gravel_scene, camera, START, pose, BASELINE) for name, pose in MOTIONS.items()}


@pytest.mark.parametrize("name", list(MOTIONS))
def test_recovers_motion_on_textured_ground_with_wall(name, gravel_frames, camera):
    truth = relative_motion(START, MOTIONS[name])
    result = run_vo(gravel_frames[name], camera)
    assert result.ok, result.reason
    assert result.reason == ""
    translation_error, rotation_error, _ = errors(result, truth)
    assert translation_error <= 0.03 * np.linalg.norm(truth.t)
    assert rotation_error < 0.2
    assert result.n_inliers >= 0.8 * result.n_tracked


def test_recovers_motion_on_a_single_plane_of_random_texture(noise_scene, camera):
    curr = MOTIONS["forward 15 cm, yaw 3 deg"]
    truth = relative_motion(START, curr)
    result = run_vo(stereo_frames(noise_scene, camera, START, curr, BASELINE), camera)
    assert result.ok, result.reason
    translation_error, rotation_error, _ = errors(result, truth)
    assert translation_error <= 0.03 * np.linalg.norm(truth.t)
    assert rotation_error < 0.2


def test_turning_on_the_spot_gives_no_translation(gravel_scene, camera):
    # The camera turns about its own optical centre: truth is pure rotation.
    curr = Pose(START.R @ camera_pose((0, 0, 0), yaw=np.radians(5.0)).R, START.t)
    result = run_vo(stereo_frames(gravel_scene, camera, START, curr, BASELINE), camera)
    assert result.ok, result.reason
    translation_error, rotation_error, _ = errors(result, relative_motion(START, curr))
    assert translation_error < 0.003
    assert rotation_error < 0.2


def test_covariance_is_symmetric_positive_definite_and_consistent(gravel_frames, camera):
    nees = []
    for name, curr in MOTIONS.items():
        result = run_vo(gravel_frames[name], camera)
        assert result.ok, result.reason
        np.testing.assert_array_equal(result.cov, result.cov.T)
        assert np.all(np.linalg.eigvalsh(result.cov) > 0.0)
        _, _, error = errors(result, relative_motion(START, curr))
        nees.append(error @ np.linalg.solve(result.cov, error))
    # Normalised estimation error squared averages 6 for a consistent 6-D covariance: neither grossly
    # overconfident nor uselessly loose.
    assert 6.0 / 4.0 < np.mean(nees) < 6.0 * 4.0


def test_swapping_prev_and_curr_gives_the_inverse_motion(gravel_scene, camera):
    curr = MOTIONS["forward 15 cm, yaw 3 deg"]
    prev_left, prev_right, curr_left, curr_right = stereo_frames(gravel_scene, camera, START, curr, BASELINE)
    forward = run_vo((prev_left, prev_right, curr_left, curr_right), camera)
    backward = run_vo((curr_left, curr_right, prev_left, prev_right), camera)
    assert forward.ok and backward.ok
    round_trip = compose(Pose(forward.R, forward.t), Pose(backward.R, backward.t))
    assert np.linalg.norm(round_trip.t) < 0.003
    assert np.degrees(rotation_angle(round_trip.R)) < 0.1


def test_is_deterministic(gravel_frames, camera):
    first = run_vo(gravel_frames["forward 10 cm"], camera)
    second = run_vo(gravel_frames["forward 10 cm"], camera)
    np.testing.assert_array_equal(first.R, second.R)
    np.testing.assert_array_equal(first.t, second.t)
    np.testing.assert_array_equal(first.cov, second.cov)


def test_float_images_in_unit_range_give_the_same_motion(gravel_frames, camera):
    frames = gravel_frames["forward 10 cm"]
    as_uint8 = run_vo(frames, camera)
    as_float = run_vo(tuple(frame.astype(np.float32) / 255.0 for frame in frames), camera)
    np.testing.assert_allclose(as_float.t, as_uint8.t, atol=1e-12)


# --- failures return ok=False with a reason -------------------------------------------------------------


def assert_failed(result: VOResult, reason_start: str) -> None:
    assert not result.ok
    assert result.reason.startswith(reason_start), result.reason
    np.testing.assert_array_equal(result.R, np.eye(3))
    np.testing.assert_array_equal(result.t, np.zeros(3))


def test_textureless_images_fail_with_too_few_features(camera):
    rng = np.random.default_rng(0)
    # Flat grey with one grey level of independent sensor noise per image.
    frames = tuple(
        np.clip(128.0 + rng.normal(0.0, 1.0, (camera.height, camera.width)), 0, 255).astype(np.uint8) for _ in range(4)
    )
    result = run_vo(frames, camera)
    assert_failed(result, "too few features")
    assert "(detected)" in result.reason
    assert result.n_features < 20


def test_an_unrelated_curr_scene_fails(gravel_frames, noise_scene, camera):
    prev_left, prev_right, _, _ = gravel_frames["forward 10 cm"]
    other_left, other_right = render_stereo(noise_scene, camera, MOTIONS["forward 10 cm"], BASELINE)
    result = run_vo((prev_left, prev_right, other_left, other_right), camera)
    assert not result.ok
    assert result.reason


def test_a_tile_shuffled_curr_image_fails(gravel_frames, camera):
    prev_left, prev_right, curr_left, curr_right = gravel_frames["forward 10 cm"]
    tile = 32
    tiles = [
        curr_left[r : r + tile, c : c + tile]
        for r in range(0, camera.height, tile)
        for c in range(0, camera.width, tile)
    ]
    order = np.random.default_rng(1).permutation(len(tiles))
    per_row = camera.width // tile
    shuffled = np.vstack([np.hstack([tiles[i] for i in order[k : k + per_row]]) for k in range(0, len(order), per_row)])
    result = run_vo((prev_left, prev_right, shuffled, curr_right), camera)
    assert not result.ok
    assert result.reason


def test_a_blank_right_camera_fails_at_stereo_matching(gravel_frames, camera):
    prev_left, prev_right, curr_left, curr_right = gravel_frames["forward 10 cm"]
    blank = np.full_like(prev_right, 90)
    assert_failed(run_vo((prev_left, blank, curr_left, curr_right), camera), "too few features")
    assert "stereo matched" in run_vo((prev_left, blank, curr_left, curr_right), camera).reason


def test_motion_beyond_the_per_frame_limits_is_implausible(gravel_frames, camera):
    frames = gravel_frames["forward 15 cm, yaw 3 deg"]
    assert_failed(run_vo(frames, camera, VOParams(max_translation_m=0.1)), "implausible motion: translation")
    assert_failed(run_vo(frames, camera, VOParams(max_rotation_deg=2.0)), "implausible motion: rotation")


def test_a_fit_that_cannot_converge_in_time_fails(gravel_frames, camera):
    result = run_vo(gravel_frames["side step, tilt change"], camera, VOParams(max_iterations=1))
    assert_failed(result, "fit did not converge within 1 iterations")


def test_residuals_above_the_rms_limit_fail(gravel_frames, camera):
    result = run_vo(gravel_frames["forward 10 cm"], camera, VOParams(max_rms_px=0.01))
    assert_failed(result, "residual RMS too high")


def test_a_demanding_inlier_ratio_fails_on_real_outliers(gravel_frames, camera):
    # With a 0.05 px RANSAC threshold most tracks (~0.1-0.2 px noise) count as outliers.
    result = run_vo(gravel_frames["forward 10 cm"], camera, VOParams(ransac_threshold_px=0.05))
    assert_failed(result, "inlier ratio too low")


def test_a_wrong_curr_right_image_fails_the_3d3d_check(gravel_scene, gravel_frames, camera):
    prev_left, prev_right, curr_left, _ = gravel_frames["forward 10 cm"]
    # A right image from a camera 40% further away: disparities no longer fit the 3D-2D motion.
    _, wrong_right = render_stereo(gravel_scene, camera, MOTIONS["forward 10 cm"], BASELINE * 1.4)
    frames = (prev_left, prev_right, curr_left, wrong_right)
    assert_failed(run_vo(frames, camera), "3D-3D check failed")
    assert run_vo(frames, camera, VOParams(check_3d3d=False)).ok


# --- bad arguments raise ValueError naming the argument --------------------------------------------------


@pytest.fixture(scope="module")
def good(gravel_frames):
    return gravel_frames["forward 10 cm"]


@pytest.mark.parametrize(
    ("index", "replacement", "message"),
    [
        (2, np.zeros((128, 256), np.uint8), "curr_left: shape"),
        (1, np.zeros((0, 0), np.uint8), "prev_right: image is empty"),
        (0, np.full((256, 256), np.nan, np.float32), "prev_left: contains NaN"),
        (3, np.zeros((256, 256), np.int64), "curr_right: unsupported dtype"),
        (0, np.zeros((256, 256, 3), np.uint8), "prev_left: expected a 2-D"),
        (2, np.full((256, 256), 2.0), r"curr_left: float images must lie in \[0, 1\]"),
        (1, [[0, 1], [2, 3]], "prev_right: expected a numpy array"),
    ],
)
def test_bad_images_raise(good, camera, index, replacement, message):
    frames = list(good)
    frames[index] = replacement
    with pytest.raises(ValueError, match=message):
        run_vo(frames, camera)


@pytest.mark.parametrize(
    ("keyword", "value"),
    [("fx", 0.0), ("fy", -200.0), ("baseline", 0.0), ("baseline", np.nan), ("cx", np.inf), ("fx", True)],
)
def test_bad_intrinsics_raise(good, camera, keyword, value):
    arguments = {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy, "baseline": BASELINE}
    arguments[keyword] = value
    with pytest.raises(ValueError, match=keyword):
        stereo_vo(*good, **arguments)


def test_wrong_params_type_raises(good, camera):
    with pytest.raises(ValueError, match="params"):
        stereo_vo(*good, fx=200.0, fy=200.0, cx=127.5, cy=127.5, baseline=BASELINE, params={"min_features": 5})


@pytest.mark.parametrize(
    ("field", "value"),
    [
        ("min_features", 3),
        ("min_inlier_ratio", 1.5),
        ("max_translation_m", 0.0),
        ("lk_window_px", -1),
        ("ransac_confidence", 1.0),
        ("max_rms_px", float("nan")),
        ("max_features", 3.5),
        ("check_3d3d", 1),
        ("mono_vertical_sigma_m", 0.0),
    ],
)
def test_bad_params_raise(field, value):
    with pytest.raises(ValueError, match=f"VOParams.{field}"):
        VOParams(**{field: value})
