"""Rigid-motion helpers: SO(3) exp/log, compose/invert, accumulate, trajectory drift."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from components.visual_odometry import (
    Pose,
    VOResult,
    accumulate,
    compose,
    identity_pose,
    invert,
    so3_exp,
    so3_log,
    trajectory_drift,
)
from components.visual_odometry.geometry import rotation_about_y, rotation_angle, skew

finite = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)
vectors = st.tuples(finite, finite, finite).map(np.array)
# Rotation vectors with angle below pi, so that log(exp(r)) == r.
rotation_vectors = vectors.filter(lambda r: np.linalg.norm(r) < np.pi - 1e-3)
poses = st.tuples(rotation_vectors, vectors).map(lambda rt: Pose(so3_exp(rt[0]), rt[1]))


def assert_same_pose(a: Pose, b: Pose, atol: float = 1e-9) -> None:
    np.testing.assert_allclose(a.R, b.R, atol=atol)
    np.testing.assert_allclose(a.t, b.t, atol=atol)


@given(rotation_vectors)
def test_exp_gives_proper_rotation_and_log_inverts_it(r):
    R = so3_exp(r)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    np.testing.assert_allclose(so3_log(R), r, atol=1e-7)


def test_log_near_pi_recovers_axis():
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    r = axis * (np.pi - 1e-6)
    np.testing.assert_allclose(so3_exp(so3_log(so3_exp(r))), so3_exp(r), atol=1e-9)


@given(vectors, vectors)
def test_skew_is_the_cross_product(a, b):
    np.testing.assert_allclose(skew(a) @ b, np.cross(a, b), atol=1e-12)


@given(poses)
def test_motion_composed_with_its_inverse_is_identity(pose):
    assert_same_pose(compose(pose, invert(pose)), identity_pose())
    assert_same_pose(compose(invert(pose), pose), identity_pose())


@given(poses, poses, poses)
def test_compose_is_associative(a, b, c):
    assert_same_pose(compose(compose(a, b), c), compose(a, compose(b, c)), atol=1e-8)


@given(poses, poses, vectors)
def test_compose_maps_points_through_both_frames(first, second, x):
    chained = compose(first, second)
    via_b = second.R @ x + second.t
    np.testing.assert_allclose(chained.R @ x + chained.t, first.R @ via_b + first.t, atol=1e-9)


def test_accumulate_chains_motions_into_a_trajectory():
    step = VOResult(ok=True, R=rotation_about_y(np.radians(90.0)), t=np.array([0.0, 0.0, 1.0]))
    trajectory: list[Pose] = []
    for _ in range(4):
        trajectory = accumulate(trajectory, step)
    # Forward 1 m then turn 90 degrees, four times: a square back to the start.
    positions = np.array([pose.t for pose in trajectory])
    np.testing.assert_allclose(positions[-1], [0.0, 0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(positions[0], [0.0, 0.0, 1.0], atol=1e-12)
    assert rotation_angle(trajectory[-1].R) == pytest.approx(0.0, abs=1e-7)
    assert len(trajectory) == 4


def test_accumulate_refuses_a_failed_result():
    with pytest.raises(ValueError, match=r"result.*too few features"):
        accumulate([], VOResult.failure("too few features: 3 < 20 (detected)"))


def test_trajectory_drift_is_final_error_over_distance():
    truth = np.array([[0.0, 0.0], [3.0, 0.0], [3.0, 4.0]])
    estimate = np.array([[0.0, 0.0], [3.0, 0.1], [3.0, 4.14]])
    assert trajectory_drift(estimate, truth) == pytest.approx(100.0 * 0.14 / 7.0)
    assert trajectory_drift(truth, truth) == 0.0


@given(st.floats(min_value=0.01, max_value=100.0))
def test_trajectory_drift_does_not_depend_on_scale(scale):
    truth = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 2.0], [0.0, 3.0]])
    estimate = truth + np.array([[0.0, 0.0], [0.02, 0.01], [0.05, -0.03], [0.07, 0.02]])
    assert trajectory_drift(estimate * scale, truth * scale) == pytest.approx(trajectory_drift(estimate, truth))


@pytest.mark.parametrize(
    ("estimated", "true", "message"),
    [
        (np.zeros((3, 3)), np.zeros((3, 3)), "estimated_xy"),
        (np.zeros((3, 2)), np.zeros((4, 2)), "true_xy"),
        (np.zeros((1, 2)), np.zeros((1, 2)), "at least 2"),
        (np.array([[0.0, 0.0], [np.nan, 1.0]]), np.array([[0.0, 0.0], [0.0, 1.0]]), "NaN"),
        (np.zeros((3, 2)), np.zeros((3, 2)), "zero length"),
    ],
)
def test_trajectory_drift_rejects_bad_arguments(estimated, true, message):
    with pytest.raises(ValueError, match=message):
        trajectory_drift(estimated, true)
