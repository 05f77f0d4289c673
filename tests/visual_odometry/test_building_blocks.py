"""Pieces under the VO pipelines: camera maths, features and tracking, the robust solver, the renderer."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from components.visual_odometry import VOParams
from components.visual_odometry.camera import Intrinsics, project, triangulate
from components.visual_odometry.features import detect_features, stereo_match, track_points
from components.visual_odometry.solver import fit_covariance, huber_weights, robust_least_squares
from components.visual_odometry.synthetic import (
    PinholeCamera,
    TexturedPlane,
    camera_pose,
    ground_plane,
    random_texture,
    render_view,
)
from components.visual_odometry.validation import image_as_gray_u8

CAMERA = Intrinsics(200.0, 210.0, 127.5, 120.0)
PARAMS = VOParams()


@given(
    st.floats(min_value=-100.0, max_value=356.0),
    st.floats(min_value=-100.0, max_value=356.0),
    st.floats(min_value=0.5, max_value=80.0),
)
def test_triangulate_then_project_returns_the_left_pixel_and_right_pixel(u, v, disparity):
    point = triangulate(np.array([[u, v]]), np.array([disparity]), CAMERA, 0.2)
    np.testing.assert_allclose(project(point, CAMERA), [[u, v]], atol=1e-9)
    # The right camera sits 0.2 m along +x: its pixel is shifted left by the disparity.
    np.testing.assert_allclose(project(point - [0.2, 0.0, 0.0], CAMERA), [[u - disparity, v]], atol=1e-9)


def test_corners_are_found_on_texture_and_not_on_flat_or_faint_noise():
    rng = np.random.default_rng(0)
    textured = random_texture(rng, 256)
    faint = np.clip(128 + rng.normal(0.0, 1.0, (256, 256)), 0, 255).astype(np.uint8)
    assert len(detect_features(textured, PARAMS)) == PARAMS.max_features
    assert len(detect_features(np.full((256, 256), 77, np.uint8), PARAMS)) == 0
    assert len(detect_features(faint, PARAMS)) == 0


def test_corners_respect_the_border_and_a_region():
    texture = random_texture(np.random.default_rng(1), 256)
    region = np.zeros((256, 256), bool)
    region[128:, :] = True
    corners = detect_features(texture, PARAMS, region)
    assert len(corners) > 50
    assert np.all(corners[:, 1] >= 128)
    assert np.all((corners >= PARAMS.border_px) & (corners <= 255 - PARAMS.border_px))


def test_tracking_follows_a_known_subpixel_shift():
    texture = random_texture(np.random.default_rng(2), 256)
    shift = np.array([3.25, -1.5])
    moved = cv2.warpAffine(texture, np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]]]), (256, 256))
    corners = detect_features(texture, PARAMS)
    tracked, ok = track_points(texture, moved, corners, PARAMS)
    assert np.count_nonzero(ok) > 0.9 * len(corners)
    np.testing.assert_allclose(np.median(tracked[ok] - corners[ok], axis=0), shift, atol=0.05)


def test_tracking_into_an_unrelated_image_keeps_almost_nothing():
    rng = np.random.default_rng(3)
    first, other = random_texture(rng, 256), random_texture(rng, 256)
    corners = detect_features(first, PARAMS)
    _, ok = track_points(first, other, corners, PARAMS)
    assert np.count_nonzero(ok) < 0.1 * len(corners)


def test_stereo_match_measures_disparity_and_rejects_off_row_matches():
    texture = random_texture(np.random.default_rng(4), 256)
    right = np.roll(texture, -12, axis=1)  # everything 12 px further left: disparity 12
    corners = detect_features(texture, PARAMS)
    corners = corners[corners[:, 0] > 40]
    disparity, ok = stereo_match(texture, right, corners, PARAMS)
    assert np.count_nonzero(ok) > 0.9 * len(corners)
    np.testing.assert_allclose(disparity[ok], 12.0, atol=0.1)
    off_row = np.roll(right, 3, axis=0)  # not rectified: 3 px vertical offset
    _, ok_off_row = stereo_match(texture, off_row, corners, PARAMS)
    assert np.count_nonzero(ok_off_row) == 0


def test_images_of_other_dtypes_convert_to_8_bit():
    ramp = np.linspace(0.0, 1.0, 256).reshape(16, 16)
    np.testing.assert_array_equal(image_as_gray_u8(ramp, "x"), np.rint(ramp * 255).astype(np.uint8))
    np.testing.assert_array_equal(image_as_gray_u8(np.full((4, 4), 65535, np.uint16), "x"), 255)


def line_fit_problem(outlier: float):
    """Fit y = a x + b (as 2-D residuals with a zero second row) to points with one outlier."""
    x = np.linspace(0.0, 10.0, 21)
    y = 2.0 * x + 1.0 + np.where(np.arange(21) % 2 == 0, 0.05, -0.05)
    y[5] += outlier

    def evaluate(state):
        residuals = np.stack([state[0] * x + state[1] - y, np.zeros_like(x)], axis=1)
        jacobian = np.zeros((len(x), 2, 2))
        jacobian[:, 0, 0], jacobian[:, 0, 1] = x, 1.0
        return residuals, jacobian

    return evaluate


def test_solver_converges_and_the_covariance_matches_linear_regression():
    evaluate = line_fit_problem(outlier=0.0)
    fit = robust_least_squares(
        np.zeros(2), evaluate, lambda s, d: s + d, huber_threshold=10.0, max_iterations=10, tolerance=1e-12
    )
    assert fit.converged and fit.iterations <= 3
    np.testing.assert_allclose(fit.state, [2.0, 1.0], atol=0.01)
    _, J = evaluate(fit.state)
    A = J[:, 0, :]
    residuals = fit.residuals[:, 0]
    expected = residuals @ residuals / (2 * len(residuals) - 2) * np.linalg.inv(A.T @ A)
    np.testing.assert_allclose(fit_covariance(fit, 0.0), expected, rtol=1e-9)


def test_huber_weights_limit_an_outlier():
    evaluate = line_fit_problem(outlier=30.0)
    robust = robust_least_squares(
        np.zeros(2), evaluate, lambda s, d: s + d, huber_threshold=0.1, max_iterations=50, tolerance=1e-10
    )
    plain = robust_least_squares(
        np.zeros(2), evaluate, lambda s, d: s + d, huber_threshold=1e6, max_iterations=50, tolerance=1e-10
    )
    assert robust.converged
    assert abs(robust.state[1] - 1.0) < 0.1 < abs(plain.state[1] - 1.0)
    assert huber_weights(robust.residuals, 0.1)[5] < 0.01


def test_solver_reports_no_convergence_when_out_of_iterations():
    evaluate = line_fit_problem(outlier=30.0)
    fit = robust_least_squares(
        np.zeros(2), evaluate, lambda s, d: s + d, huber_threshold=0.1, max_iterations=1, tolerance=1e-12
    )
    assert not fit.converged


def test_renderer_puts_a_ground_texel_where_the_camera_projects_it():
    texture = np.zeros((201, 201), np.uint8)
    texture[98:103, 98:103] = 255  # a bright 5x5 texel patch centred on texel (100, 100)
    plane = ground_plane(texture, metres_per_texel=0.01, centre=(0.3, 0.0, 3.0))
    camera_world = camera_pose((0.1, -1.2, 0.2), yaw=np.radians(10.0), pitch_down=np.radians(20.0))
    camera = PinholeCamera(200.0, 200.0, 127.5, 127.5, 256, 256)
    image = render_view([plane], camera, camera_world, sky=0.0).astype(np.float64)
    spot = plane.origin + 100 * plane.axis_col + 100 * plane.axis_row
    in_camera = camera_world.R.T @ (spot - camera_world.t)
    expected = project(in_camera[None, :], Intrinsics(200.0, 200.0, 127.5, 127.5))[0]
    rows, cols = np.indices(image.shape)
    weight = image.sum()
    centroid = np.array([(cols * image).sum() / weight, (rows * image).sum() / weight])
    np.testing.assert_allclose(centroid, expected, atol=0.15)


def test_textured_plane_rejects_skewed_axes():
    with pytest.raises(ValueError, match="orthogonal"):
        TexturedPlane(np.zeros(3), np.array([1.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.0]), np.zeros((4, 4), np.uint8))


def test_covariance_is_refused_when_the_geometry_is_degenerate():
    # All samples at x = 3: slope and intercept cannot be separated.
    x = np.full(10, 3.0)

    def evaluate(state):
        residuals = np.stack([state[0] * x + state[1] - 7.0, np.zeros_like(x)], axis=1)
        jacobian = np.zeros((len(x), 2, 2))
        jacobian[:, 0, 0], jacobian[:, 0, 1] = x, 1.0
        return residuals, jacobian

    fit = robust_least_squares(
        np.zeros(2), evaluate, lambda s, d: s + d, huber_threshold=1.0, max_iterations=10, tolerance=1e-12
    )
    assert fit_covariance(fit, 0.05) is None
