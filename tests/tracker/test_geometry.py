"""Property tests of the warp maths and an exactness check of the synthetic sequence generator."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from components.frames import wrap_angle
from components.tracker.geometry import (
    Pose,
    anisotropy,
    compose,
    moved_about_centre,
    patch_geometry,
    pose_warp,
    warp_axes,
    warp_point,
    warp_pose,
)
from components.tracker.synthetic import render_sequence

poses = st.builds(
    Pose,
    cx=st.floats(-500, 500),
    cy=st.floats(-500, 500),
    scale=st.floats(0.2, 5.0),
    angle=st.floats(-3.0, 3.0),
)
samplings = st.floats(0.1, 1.0)
centres = st.tuples(st.floats(0, 100), st.floats(0, 100))


@given(poses, samplings, centres)
def test_pose_survives_the_round_trip_through_its_warp(pose: Pose, sampling: float,
                                                       centre: tuple[float, float]) -> None:
    back = warp_pose(pose_warp(pose, sampling, centre), sampling, centre)
    assert back.cx == pytest.approx(pose.cx, abs=1e-6)
    assert back.cy == pytest.approx(pose.cy, abs=1e-6)
    assert back.scale == pytest.approx(pose.scale, rel=1e-9)
    assert wrap_angle(back.angle - pose.angle) == pytest.approx(0.0, abs=1e-9)
    assert anisotropy(pose_warp(pose, sampling, centre)) == pytest.approx(1.0)


@given(poses, st.floats(-50, 50), st.floats(-50, 50), st.floats(0.5, 2.0), st.floats(-0.5, 0.5))
def test_motion_about_centre_moves_the_centre_and_keeps_the_shape(pose: Pose, dx: float, dy: float,
                                                                  ratio: float, dangle: float) -> None:
    centre = (20.5, 20.5)
    moved = warp_pose(moved_about_centre(pose_warp(pose, 1.0, centre), centre, dx, dy, ratio, dangle), 1.0,
                      centre)
    assert moved.cx == pytest.approx(pose.cx + dx, abs=1e-6)
    assert moved.cy == pytest.approx(pose.cy + dy, abs=1e-6)
    assert moved.scale == pytest.approx(pose.scale * ratio, rel=1e-9)
    assert wrap_angle(moved.angle - pose.angle - dangle) == pytest.approx(0.0, abs=1e-9)


@given(poses, poses)
def test_compose_applies_inner_first(outer_pose: Pose, inner_pose: Pose) -> None:
    outer, inner = pose_warp(outer_pose, 1.0, (0.0, 0.0)), pose_warp(inner_pose, 1.0, (0.0, 0.0))
    x, y = warp_point(inner, 3.0, -2.0)
    assert warp_point(compose(outer, inner), 3.0, -2.0) == pytest.approx(warp_point(outer, x, y), abs=1e-6)


def test_slant_shows_as_axis_stretch_not_roll() -> None:
    """A vertical squash before a roll changes the box height, not the reported roll."""
    angle, slant = 0.3, 0.6
    linear = 1.5 * np.array([[math.cos(angle), -math.sin(angle) * slant], [math.sin(angle), math.cos(angle) * slant]])
    warp = np.column_stack([linear, [10.0, 20.0]])
    assert warp_pose(warp, 1.0, (0.0, 0.0)).angle == pytest.approx(angle)
    assert warp_axes(warp, 1.0) == pytest.approx((1.5, 1.5 * slant))
    assert anisotropy(warp) == pytest.approx(1.0 / slant)


@given(st.floats(8, 400), st.floats(8, 400))
def test_patch_layout_centres_the_box(width: float, height: float) -> None:
    layout = patch_geometry(width, height, max_side=64, margin_ratio=0.5, min_margin=8)
    assert max(layout.box_size) <= 64
    for axis in (0, 1):
        box_centre = layout.box_origin[axis] + (layout.box_size[axis] - 1) / 2.0
        assert box_centre == pytest.approx(layout.centre[axis])


@pytest.mark.parametrize("pose", [Pose(80.3, 50.7, 1.0, 0.0), Pose(61.2, 70.9, 1.7, 0.4), Pose(90.0, 40.0, 0.6, -1.0)])
def test_rendered_box_centre_is_where_the_target_lands(pose: Pose) -> None:
    """A bright dot at the photo's target point appears at the centre of the rendered true box."""
    photo = np.zeros((200, 200), dtype=np.uint8)
    photo[99:102, 119:122] = 255  # 3 x 3 dot centred on pixel (120, 100)
    sequence = render_sequence(photo, (120.0, 100.0), (20.0, 20.0), [pose], (160, 120), 0.0,
                               np.random.default_rng(0))
    frame = sequence.frames[0].astype(np.float64)
    ys, xs = np.mgrid[0:frame.shape[0], 0:frame.shape[1]]
    centroid = (float((xs * frame).sum() / frame.sum()), float((ys * frame).sum() / frame.sum()))
    x, y, w, h = sequence.boxes[0]
    assert centroid == pytest.approx((x + w / 2.0, y + h / 2.0), abs=0.05)
    assert (w, h) == pytest.approx((20.0 * pose.scale, 20.0 * pose.scale))
