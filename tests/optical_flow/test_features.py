"""select_landmarks and moving_pattern_windows: the seed paper's characteristic features."""

import numpy as np
import pytest

from components.optical_flow import ObjectWindow, dense_lk, moving_pattern_windows, select_landmarks


def test_landmarks_are_bounded_spread_and_apart(photo):
    image = photo("astronaut", 256)
    points = select_landmarks(image, 120, border=10, min_distance=8.0)
    assert points.dtype == np.float32 and points.shape[1] == 2
    assert 60 <= len(points) <= 120
    assert (points >= 10).all() and (points <= 256 - 10).all()
    gaps = np.linalg.norm(points[:, None] - points[None], axis=-1) + np.eye(len(points)) * 1e9
    assert gaps.min() >= 8.0
    quadrant = (points[:, 0] >= 128).astype(int) + 2 * (points[:, 1] >= 128).astype(int)
    assert np.bincount(quadrant, minlength=4).min() >= 0.1 * len(points)


def test_landmarks_prefer_each_region_before_a_second_point_anywhere(texture):
    image = np.full((128, 128), 0.5, np.float32)
    image[:, 64:] = texture(0, (128, 64))  # texture only on the right
    image[10:20, 10:20] = 0.9  # one lone corner-rich square on the left
    points = select_landmarks(image, 8, border=4)
    assert ((points[:, 0] < 64).sum()) >= 1  # the weak left region is not starved by the right one


def test_flat_image_has_no_landmarks():
    assert select_landmarks(np.full((64, 64), 128, np.uint8), 50).shape == (0, 2)
    noise = 0.5 + 1e-4 * np.random.default_rng(0).standard_normal((64, 64))
    assert len(select_landmarks(noise.astype(np.float32), 50)) == 0


def test_landmark_edge_cases(texture):
    image = texture(1, (40, 40))
    assert select_landmarks(image, 0).shape == (0, 2)
    assert select_landmarks(image, 10, border=20).shape == (0, 2)
    assert len(select_landmarks(image, 5)) <= 5


@pytest.mark.parametrize(("args", "params", "message"), [
    ((np.zeros((8, 8, 3), np.uint8), 10), {}, "image: expected a 2-D grayscale image"),
    ((np.zeros((8, 8), np.uint8), -1), {}, "max_features: must be an integer >= 0"),
    ((np.zeros((8, 8), np.uint8), 5), {"quality": 0.0}, "quality: must be a finite number > 0"),
    ((np.zeros((8, 8), np.uint8), 5), {"quality": 1.5}, "quality: must be < 1"),
    ((np.zeros((8, 8), np.uint8), 5), {"block_size": 2}, "block_size: must be an integer >= 3"),
    ((np.zeros((8, 8), np.uint8), 5), {"min_distance": -1.0}, "min_distance: must be a finite number >= 0"),
])
def test_bad_landmark_arguments_refused(args, params, message):
    with pytest.raises(ValueError, match=message):
        select_landmarks(*args, **params)


def _scene_with_moving_square(photo, warp, similarity, camera_shift, square_motion):
    """Background moved by the camera, plus a textured 72 px square that moves on its own."""
    background = photo("gravel", 256)
    prev, curr = warp(background, similarity((256, 256), shift=camera_shift))
    patch = photo("astronaut", 256)[100:172, 100:172]
    prev, curr = prev.copy(), curr.copy()
    prev[40:112, 130:202] = patch
    dx, dy = square_motion
    curr[40 + dy:112 + dy, 130 + dx:202 + dx] = patch
    return prev, curr


def test_moving_square_gets_a_window(photo, warp, similarity):
    prev, curr = _scene_with_moving_square(photo, warp, similarity, (1.0, 0.5), (-5, 4))
    flow, valid = dense_lk(prev, curr)
    windows = moving_pattern_windows(flow, valid)
    assert len(windows) == 1
    window = windows[0]
    assert isinstance(window, ObjectWindow)
    x, y, w, h = window.bbox
    overlap_w = max(0, min(x + w, 202) - max(x, 130))
    overlap_h = max(0, min(y + h, 112) - max(y, 40))
    union = w * h + 72 * 72 - overlap_w * overlap_h
    assert overlap_w * overlap_h / union > 0.6
    assert np.allclose(window.mean_flow, (-5, 4), atol=0.2)
    assert window.mean_residual > 5.0


def test_no_window_when_everything_moves_with_the_camera(photo, warp, similarity):
    for homography in (similarity((256, 256), shift=(2.0, -1.0)), similarity((256, 256), scale=1.03),
                       similarity((256, 256), angle_deg=2.0)):
        prev, curr = warp(photo("gravel", 256), homography)
        flow, valid = dense_lk(prev, curr)
        assert moving_pattern_windows(flow, valid) == []


def test_planar_background_absorbs_ground_plane_flow():
    """Flow of a ground plane seen by a forward-moving camera: quadratic in the image, no obstacle."""
    ys, xs = np.mgrid[0:120, 0:160].astype(np.float32)
    x, y = (xs - 80) / 80, (ys - 20) / 80  # horizon above the image
    flow = np.stack([3.0 * x * y, 3.0 * y * y], axis=-1).astype(np.float32)
    valid = np.ones((120, 160), bool)
    assert moving_pattern_windows(flow, valid) == []
    assert len(moving_pattern_windows(flow, valid, background="translation")) >= 1
    flow[30:60, 40:80] += np.float32([2.5, 0.0])  # an obstacle standing out of the plane
    windows = moving_pattern_windows(flow, valid)
    assert len(windows) == 1 and windows[0].bbox == (40, 30, 40, 30)


def test_too_few_valid_vectors_give_no_windows():
    flow = np.zeros((32, 32, 2), np.float32)
    valid = np.zeros((32, 32), bool)
    valid[0, :5] = True
    assert moving_pattern_windows(flow, valid) == []


@pytest.mark.parametrize(("params", "message"), [
    ({"background": "cubic"}, "background: must be one of"),
    ({"residual_threshold": 0.0}, "residual_threshold: must be a finite number > 0"),
    ({"min_area": -0.1}, "min_area: must be a finite number >= 0"),
    ({"max_windows": -1}, "max_windows: must be an integer >= 0"),
])
def test_bad_window_parameters_refused(params, message):
    with pytest.raises(ValueError, match=message):
        moving_pattern_windows(np.zeros((8, 8, 2), np.float32), np.ones((8, 8), bool), **params)


@pytest.mark.parametrize(("flow", "valid", "message"), [
    (np.zeros((8, 8), np.float32), np.ones((8, 8), bool), r"flow: expected shape \[H, W, 2\]"),
    (np.zeros((8, 8, 2), np.int32), np.ones((8, 8), bool), "flow: unsupported dtype int32"),
    (np.zeros((8, 8, 2), np.float32), np.ones((8, 8), np.uint8), "valid: expected a bool mask"),
    (np.zeros((8, 8, 2), np.float32), np.ones((8, 9), bool), r"valid: shape \(8, 9\) does not match"),
    (np.full((8, 8, 2), np.nan, np.float32), np.ones((8, 8), bool), "flow: contains NaN or infinite vectors"),
])
def test_bad_flow_fields_refused(flow, valid, message):
    with pytest.raises(ValueError, match=message):
        moving_pattern_windows(flow, valid)
