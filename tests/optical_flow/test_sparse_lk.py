"""sparse_lk: tracking accuracy, forward-backward rejection, edge cases, input checks."""

import numpy as np
import pytest

from components.optical_flow import select_landmarks, sparse_lk


@pytest.mark.parametrize("name", ["camera", "astronaut", "gravel"])
@pytest.mark.parametrize("shift", [(0.4, -0.3), (3.3, -1.7), (-9.0, 6.5)])
def test_landmarks_tracked_under_known_shift(photo, warp, similarity, name, shift):
    prev, curr = warp(photo(name, 256), similarity((256, 256), shift=shift))
    points = select_landmarks(prev, 150, border=16)
    tracked, status = sparse_lk(prev, curr, points)
    assert tracked.shape == points.shape and tracked.dtype == np.float32
    assert status.shape == (len(points),) and status.dtype == np.bool_
    assert status.mean() > 0.8
    errors = np.linalg.norm(tracked[status] - points[status] - np.array(shift), axis=1)
    assert np.median(errors) < 0.05
    assert np.percentile(errors, 95) < 0.2


def test_rotation_tracked(photo, warp, similarity):
    homography = similarity((256, 256), angle_deg=2.0)
    prev, curr = warp(photo("astronaut", 256), homography)
    points = select_landmarks(prev, 100, border=24)
    tracked, status = sparse_lk(prev, curr, points, window=11)
    mapped = np.c_[points, np.ones(len(points))] @ homography.T
    expected = mapped[:, :2] / mapped[:, 2:]
    assert status.mean() > 0.8
    # a window-constant model: the rotation's flow gradient (0.035 px/px) biases each window a little
    assert np.median(np.linalg.norm(tracked[status] - expected[status], axis=1)) < 0.15


def test_occluded_points_rejected_by_forward_backward_check(photo, warp, similarity):
    prev, curr = warp(photo("astronaut", 256), similarity((256, 256), shift=(2.0, 1.0)))
    curr = curr.copy()
    curr[100:160, 100:160] = np.random.default_rng(0).random((60, 60))  # something else covers this
    points = select_landmarks(prev, 200, border=16)
    _, status = sparse_lk(prev, curr, points)
    covered = ((points[:, 0] > 104) & (points[:, 0] < 154) & (points[:, 1] > 104) & (points[:, 1] < 154))
    assert covered.sum() >= 3
    assert not status[covered].any()
    assert status[~covered].mean() > 0.8


def test_flat_and_outside_points_rejected(texture):
    image = texture(0, (64, 64))
    image[:, :32] = 0.5
    points = np.array([[10.0, 30.0], [16.0, 16.0], [-5.0, 10.0], [70.0, 3.0], [48.0, 32.0]], np.float32)
    _, status = sparse_lk(image, image, points)
    assert status.tolist() == [False, False, False, False, True]


def test_empty_point_list(texture):
    image = texture(1, (32, 32))
    tracked, status = sparse_lk(image, image, np.empty((0, 2), np.float32))
    assert tracked.shape == (0, 2) and status.shape == (0,)


def test_integer_points_and_float_images_accepted(texture):
    image = texture(2, (48, 48))
    tracked, status = sparse_lk(image, image, np.array([[24, 24]]))
    assert status[0] and np.allclose(tracked[0], [24, 24], atol=0.05)


@pytest.mark.parametrize(("points", "message"), [
    (np.zeros((3, 3), np.float32), r"points: expected shape \[N, 2\]"),
    (np.zeros(4, np.float32), r"points: expected shape \[N, 2\]"),
    (np.array([[1.0, np.nan]]), "points: points contain NaN or infinite"),
    (np.array([["a", "b"]]), "points: unsupported dtype"),
    ([[1.0, 2.0]], "points: expected a numpy array"),
])
def test_bad_points_refused(points, message):
    image = np.zeros((16, 16), np.uint8)
    with pytest.raises(ValueError, match=message):
        sparse_lk(image, image, points)


@pytest.mark.parametrize(("params", "message"), [
    ({"window": 4}, "window: must be an odd integer >= 3"),
    ({"window": 1}, "window: must be an odd integer >= 3"),
    ({"levels": -1}, "levels: must be an integer >= 0"),
    ({"max_iterations": 0}, "max_iterations: must be an integer >= 1"),
    ({"fb_threshold": -0.1}, "fb_threshold: must be a finite number >= 0"),
    ({"min_eigen": float("nan")}, "min_eigen: must be a finite number >= 0"),
])
def test_bad_parameters_refused(params, message):
    image = np.zeros((16, 16), np.uint8)
    with pytest.raises(ValueError, match=message):
        sparse_lk(image, image, np.zeros((1, 2), np.float32), **params)


def test_bad_images_refused():
    with pytest.raises(ValueError, match=r"curr: shape \(8, 9\) does not match prev"):
        sparse_lk(np.zeros((8, 8), np.uint8), np.zeros((8, 9), np.uint8), np.zeros((1, 2), np.float32))
    with pytest.raises(ValueError, match="prev: image contains NaN"):
        sparse_lk(np.full((8, 8), np.nan), np.zeros((8, 8)), np.zeros((1, 2), np.float32))
