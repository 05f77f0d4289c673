"""Flow at large motions (the seed's 0.5-2 m steps between frames): dense LARGE_MOTION, priors, sparse depth.

Synthetic pairs with exact ground truth (photographs warped by known homographies, see conftest), and,
when Debian's opencv-doc is installed, the Middlebury aloe stereo pair with its ground-truth disparity.
"""

import functools
from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from components.optical_flow import dense_lk, select_landmarks, sparse_lk
from components.optical_flow.lucas_kanade import LARGE_MOTION, forward_backward_error
from components.optical_flow.sparse import auto_levels
from components.optical_flow.synthetic import gray_photo

OPENCV_DATA = Path("/usr/share/doc/opencv-doc/examples/data")
SIZE = 512


@functools.lru_cache(maxsize=1)
def _chelsea() -> np.ndarray:
    """The photograph the property tests move around (loaded once)."""
    return gray_photo("chelsea", SIZE)


def _known(truth: np.ndarray, border: int = 16) -> np.ndarray:
    """Pixels away from the border whose true target lies inside the image."""
    height, width = truth.shape[:2]
    ys, xs = np.mgrid[0:height, 0:width]
    tx, ty = xs + truth[..., 0], ys + truth[..., 1]
    mask = (tx >= 0) & (tx <= width - 1) & (ty >= 0) & (ty <= height - 1)
    mask[:border], mask[-border:], mask[:, :border], mask[:, -border:] = False, False, False, False
    return mask


def _dis_error(prev: np.ndarray, curr: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Endpoint error of OpenCV DIS (preset MEDIUM, one thread) on the same pair, the bench's baseline."""
    cv2.setNumThreads(1)
    to_u8 = [np.asarray(np.rint(image * 255.0), np.uint8) for image in (prev, curr)]
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
    flow = dis.calc(to_u8[0], to_u8[1], np.zeros((*prev.shape, 2), np.float32))
    return np.asarray(np.linalg.norm(flow - truth, axis=-1))


@pytest.fixture(scope="module")
def perspective_pair(photo, warp, homography_flow):
    """A 512 px photograph under a homography moving it by 80-125 px (a forward step with a turn)."""
    corners = np.array([[0, 0], [SIZE - 1, 0], [SIZE - 1, SIZE - 1], [0, SIZE - 1]], np.float32)
    moved = corners + np.array([[95, 60], [80, 70], [88, 92], [70, 75]], np.float32)
    homography = cv2.getPerspectiveTransform(corners, moved).astype(np.float64)
    prev, curr = warp(photo("astronaut", SIZE), homography)
    truth = homography_flow(homography, (SIZE, SIZE)).astype(np.float32)
    return prev, curr, truth


def test_large_motion_pair_is_covered_and_as_accurate_as_dis(perspective_pair):
    prev, curr, truth = perspective_pair
    known = _known(truth)
    assert np.linalg.norm(truth, axis=-1)[known].min() > 80.0
    flow, valid = dense_lk(prev, curr, **LARGE_MOTION)
    mask = valid & known
    error = np.linalg.norm(flow - truth, axis=-1)
    assert mask.sum() > 0.8 * known.sum()
    assert np.median(error[mask]) < 0.12
    assert error[mask].mean() <= _dis_error(prev, curr, truth)[mask].mean()
    _, valid_default = dense_lk(prev, curr)  # today's defaults: the misfit test drops most of it
    assert (valid_default & known).sum() < 0.5 * mask.sum()


def test_prior_reaches_a_motion_beyond_the_pyramid(photo, warp, similarity, homography_flow):
    """A 90 px shift of a 128 px image: the coarsest level (8 px) cannot see it; a prior 6 px off can."""
    homography = similarity((128, 128), shift=(-90.0, 20.0))
    prev, curr = warp(photo("chelsea", 512)[::4, ::4].copy(), homography)
    truth = homography_flow(homography, (128, 128)).astype(np.float32)
    known = _known(truth, border=8)
    prior = truth + np.array([6.0, -4.0], np.float32)
    flow, valid = dense_lk(prev, curr, prior=prior, **LARGE_MOTION)
    without, _ = dense_lk(prev, curr, **LARGE_MOTION)
    error = np.linalg.norm(flow - truth, axis=-1)
    assert (valid & known).sum() > 0.5 * known.sum()
    assert np.median(error[valid & known]) < 0.1
    assert np.median(np.linalg.norm(without - truth, axis=-1)[known]) > 5.0


def test_zero_prior_is_no_prior(texture, warp, similarity):
    prev, curr = warp(texture(3, (96, 96)), similarity((96, 96), shift=(2.5, -1.5)))
    flow, valid = dense_lk(prev, curr)
    flow_zero, valid_zero = dense_lk(prev, curr, prior=np.zeros((96, 96, 2), np.float32))
    np.testing.assert_array_equal(flow, flow_zero)
    np.testing.assert_array_equal(valid, valid_zero)


def test_forward_backward_error_of_consistent_and_inconsistent_fields():
    forward = np.zeros((20, 30, 2), np.float32)
    forward[..., 0] = 3.0
    backward = -forward
    error = forward_backward_error(forward, backward)
    assert np.all(error[:, :26] == 0.0)
    assert np.all(np.isinf(error[:, 27:]))  # x + 3 lands outside the 30 px wide image
    off = backward.copy()
    off[..., 1] += 0.5
    assert np.allclose(forward_backward_error(forward, off)[:, :26], 0.5)


def test_forward_backward_check_rejects_an_occluded_patch(texture, warp, similarity):
    prev, curr = warp(texture(5, (128, 128)), similarity((128, 128), shift=(12.0, 7.0)))
    curr = curr.copy()
    curr[50:80, 50:80] = texture(99, (30, 30))
    _, valid = dense_lk(prev, curr, **LARGE_MOTION)
    assert valid[49:67, 44:62].mean() < 0.1  # prev pixels landing in the replaced patch (a few agree by chance)
    assert valid[90:110, 10:40].mean() > 0.9


@pytest.mark.parametrize(("kwargs", "message"), [
    ({"prior": np.zeros((10, 10, 2), np.float32)}, "prior: expected shape"),
    ({"prior": np.zeros((32, 32, 2), np.int32)}, "prior: unsupported dtype"),
    ({"prior": np.full((32, 32, 2), np.nan, np.float32)}, "prior: contains NaN"),
    ({"prior": [[0.0, 0.0]]}, "prior: expected a numpy array"),
    ({"fb_threshold": -1.0}, "fb_threshold"),
    ({"coarse_regularisation_growth": 0.0}, "coarse_regularisation_growth"),
    ({"regularisation": -1e-3}, "regularisation"),
])
def test_bad_large_motion_parameters_refused(texture, kwargs, message):
    image = texture(0, (32, 32))
    with pytest.raises(ValueError, match=message):
        dense_lk(image, image, **kwargs)


@settings(max_examples=8, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(angle=st.floats(0.0, 2 * np.pi), length=st.floats(20.0, 120.0))
def test_random_translations_up_to_120_px_recovered_densely(warp, similarity, angle, length):
    shift = (length * np.cos(angle), length * np.sin(angle))
    prev, curr = warp(_chelsea(), similarity((SIZE, SIZE), shift=shift))
    truth = np.broadcast_to(np.array(shift, np.float32), (SIZE, SIZE, 2))
    known = _known(truth)
    flow, valid = dense_lk(prev, curr, **LARGE_MOTION)
    mask = valid & known
    assert mask.sum() > 0.5 * known.sum()
    assert np.median(np.linalg.norm(flow - truth, axis=-1)[mask]) < 0.1


def test_sparse_pyramid_depth_grows_with_the_image():
    assert auto_levels(128, 128) == 3  # never fewer than before
    assert auto_levels(512, 512) == 5
    assert auto_levels(1024, 768) == 5
    assert auto_levels(1024, 1024) == 6


def test_sparse_tracks_100_px_at_1024_where_three_levels_do_not(photo, warp, similarity):
    shift = (60.0, 80.0)
    prev, curr = warp(photo("astronaut", 1024), similarity((1024, 1024), shift=shift))
    points = select_landmarks(prev, 150, border=24)
    points = points[(points[:, 0] < 1024 - 90) & (points[:, 1] < 1024 - 110)]
    expected = points + np.array(shift, np.float32)
    tracked, status = sparse_lk(prev, curr, points)
    _, status_3 = sparse_lk(prev, curr, points, levels=3)
    assert status.mean() > 0.9
    assert np.median(np.linalg.norm(tracked[status] - expected[status], axis=1)) < 0.05
    assert status_3.mean() < 0.6


@settings(max_examples=10, deadline=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(angle=st.floats(0.0, 2 * np.pi), length=st.floats(0.0, 120.0), guess_error=st.floats(0.0, 8.0))
def test_random_translations_up_to_120_px_tracked_with_a_prior(warp, similarity, angle, length, guess_error):
    shift = np.array([length * np.cos(angle), length * np.sin(angle)], np.float32)
    prev, curr = warp(_chelsea(), similarity((SIZE, SIZE), shift=tuple(shift)))
    points = select_landmarks(prev, 100, border=16)
    target = points + shift
    inside = (target >= 8).all(axis=1) & (target <= SIZE - 9).all(axis=1)
    prior = target + guess_error * np.array([np.cos(1.0 + angle), np.sin(1.0 + angle)], np.float32)
    tracked, status = sparse_lk(prev, curr, points, prior=prior)
    assert status[inside].mean() > 0.85
    assert np.median(np.linalg.norm(tracked[status & inside] - target[status & inside], axis=1)) < 0.05


def test_sparse_prior_shape_checked(texture):
    image = texture(1, (32, 32))
    points = np.array([[10.0, 10.0], [20.0, 20.0]], np.float32)
    with pytest.raises(ValueError, match="prior: shape"):
        sparse_lk(image, image, points, prior=points[:1])


@pytest.mark.skipif(not (OPENCV_DATA / "aloeGT.png").exists(),
                    reason=f"Debian's opencv-doc is not installed ({OPENCV_DATA} missing): no aloe pair")
def test_aloe_stereo_pair_at_half_size():
    """Middlebury aloe, left to right, 22-106 px: LARGE_MOTION covers 4x more pixels than the defaults,
    and beats DIS where it is valid (the patterned background defeats both in places)."""
    left, right = (cv2.imread(str(OPENCV_DATA / name), cv2.IMREAD_GRAYSCALE) for name in ("aloeL.jpg", "aloeR.jpg"))
    disparity = cv2.imread(str(OPENCV_DATA / "aloeGT.png"), cv2.IMREAD_UNCHANGED).astype(np.float32)
    size = (left.shape[1] // 2, left.shape[0] // 2)
    prev, curr = (cv2.resize(image, size, interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
                  for image in (left, right))
    half = cv2.resize(disparity, size, interpolation=cv2.INTER_NEAREST) * 0.5
    truth = np.stack([-half, np.zeros_like(half)], axis=-1)
    known = _known(truth) & (half > 0)
    flow, valid = dense_lk(prev, curr, **LARGE_MOTION)
    _, valid_default = dense_lk(prev, curr)
    mask = valid & known
    error = np.linalg.norm(flow - truth, axis=-1)
    assert mask.sum() > 4 * (valid_default & known).sum()
    assert error[mask].mean() < _dis_error(prev, curr, truth)[mask].mean()
