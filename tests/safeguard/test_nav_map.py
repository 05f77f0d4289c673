"""The world-frame traversability grid: fusing hazard maps, re-centring, and judging arcs."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.safeguard.nav_map import (
    UNKNOWN_PCT,
    ArcGeometry,
    Pose2D,
    TraversabilityGrid,
    arc_fan,
    arc_free_lengths,
    arc_points,
    blocked_within,
)


def hazard_with_rock(rock_x: float, rock_y: float, size: float = 0.4) -> np.ndarray:
    """A body-frame hazard grid (rows x from 1 m, columns y from -2 m, 0.2 m) clear but for one rock."""
    goodness = np.ones((25, 20))
    xs = 1.0 + (np.arange(25) + 0.5) * 0.2
    ys = -2.0 + (np.arange(20) + 0.5) * 0.2
    near = (np.abs(xs[:, None] - rock_x) <= size / 2) & (np.abs(ys[None, :] - rock_y) <= size / 2)
    goodness[near] = 0.0
    return goodness


def test_fused_rock_lands_at_its_world_position() -> None:
    grid = TraversabilityGrid(resolution_m=0.2, size_m=20.0)
    pose = Pose2D(2.0, 1.0, math.pi / 2)
    grid.fuse(hazard_with_rock(3.0, 0.0), origin_x_m=1.0, origin_y_m=-2.0, resolution_m=0.2, pose=pose)
    assert grid.sample(np.array([2.0]), np.array([4.0]))[0] == 0.0, "3 m ahead of a rover facing north"
    assert grid.sample(np.array([2.0]), np.array([3.0]))[0] == 1.0
    assert np.isnan(grid.sample(np.array([2.0]), np.array([-3.0]))[0]), "behind the rover: never seen"


def test_near_observations_outweigh_a_far_one() -> None:
    grid = TraversabilityGrid(resolution_m=0.2, size_m=20.0)
    grid.fuse(hazard_with_rock(5.0, 0.0), origin_x_m=1.0, origin_y_m=-2.0, resolution_m=0.2, pose=Pose2D(0, 0, 0))
    clear = np.ones((25, 20))
    grid.fuse(clear, origin_x_m=1.0, origin_y_m=-2.0, resolution_m=0.2, pose=Pose2D(3.0, 0, 0))
    assert grid.sample(np.array([5.0]), np.array([0.0]))[0] > 0.6


def test_recentring_keeps_what_was_seen() -> None:
    grid = TraversabilityGrid(resolution_m=0.2, size_m=12.0, recentre_margin_m=3.0)
    grid.fuse(hazard_with_rock(3.0, 0.0), origin_x_m=1.0, origin_y_m=-2.0, resolution_m=0.2, pose=Pose2D(0, 0, 0))
    assert grid.recentre(4.0, 0.0)
    assert grid.sample(np.array([3.0]), np.array([0.0]))[0] == 0.0
    assert not grid.recentre(4.1, 0.1)
    pct = grid.to_percent()
    assert pct.dtype == np.uint8 and (pct == UNKNOWN_PCT).any() and (pct == 0).any() and (pct == 100).any()


def test_arc_points_follow_circles() -> None:
    px, py = arc_points(np.array([0.0, 0.5]), np.array([0.0, math.pi]), np.array([0.0]))
    assert px[0, 1, 0] == pytest.approx(math.pi) and py[0, 1, 0] == pytest.approx(0.0)
    assert px[1, 1, 0] == pytest.approx(2.0), "a quarter circle of radius 2 m"
    assert py[1, 1, 0] == pytest.approx(2.0)


def test_rock_ahead_blocks_the_straight_arc_but_not_the_turns() -> None:
    grid = TraversabilityGrid(resolution_m=0.2, size_m=20.0)
    pose = Pose2D(0.0, 0.0, 0.0)
    grid.fuse(hazard_with_rock(2.6, 0.0), origin_x_m=1.0, origin_y_m=-2.0, resolution_m=0.2, pose=pose)
    fan = arc_fan(9, 0.5)
    free = arc_free_lengths(grid, pose, fan, geometry=ArcGeometry(length_m=3.0, half_width_m=0.8, front_m=0.8))
    straight = free[4]
    assert straight == pytest.approx(2.6 - 0.2 - 0.8, abs=0.15)
    assert free[0] == 3.0 and free[-1] == 3.0
    assert all(f <= 3.0 for f in free)


def test_unknown_cells_do_not_block() -> None:
    grid = TraversabilityGrid()
    free = arc_free_lengths(grid, Pose2D(0, 0, 0), [0.0, 0.3])
    assert list(free) == [3.0, 3.0]


def test_bad_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="odd"):
        arc_fan(4, 0.5)
    with pytest.raises(ValueError, match="resolution_m"):
        TraversabilityGrid(resolution_m=0.0)
    with pytest.raises(ValueError, match="2-D"):
        TraversabilityGrid().fuse(np.ones(3), origin_x_m=0, origin_y_m=0, resolution_m=0.2, pose=Pose2D(0, 0, 0))


def test_blocked_within_sees_a_rock_beside_the_rover() -> None:
    grid = TraversabilityGrid(resolution_m=0.2, size_m=20.0)
    grid.fuse(hazard_with_rock(1.5, 0.0, size=0.2), origin_x_m=1.0, origin_y_m=-2.0, resolution_m=0.2,
              pose=Pose2D(0.0, 0.0, 0.0))
    assert blocked_within(grid, Pose2D(0.5, 0.0, 0.0), 1.15)
    assert not blocked_within(grid, Pose2D(-1.0, 0.0, 0.0), 1.15)
