"""Hazard map maths on exact synthetic depth: a plane, a tilted plane, a box; and the disparity path."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.safeguard.hazard_map import (
    CameraMount,
    HazardCells,
    HazardGrid,
    HazardLimits,
    _cell_quantiles,
    depth_from_disparity,
    hazard_cells_from_points,
    hazard_map_from_depth,
    hazard_map_from_disparity,
    points_from_depth,
)
from components.safeguard.synthetic import Box, Pinhole, ray_cast

CAMERA = Pinhole(256, 256, 65.0)
MOUNT = CameraMount(height_m=2.0, pitch_down_rad=math.radians(25.0), y_m=0.075)
BOX = Box(3.0, 3.6, -0.3, 0.3, 0.35)


def hazard(depth: np.ndarray, **kwargs: Any) -> HazardCells:
    return hazard_map_from_depth(depth, fx=CAMERA.fx, fy=CAMERA.fx, cx=CAMERA.cx, cy=CAMERA.cy, mount=MOUNT,
                                 **kwargs)


def cell_grid(cells: HazardCells) -> tuple[np.ndarray, np.ndarray]:
    xs, ys = cells.cell_centres()
    return np.meshgrid(xs, ys, indexing="ij")


def test_back_projected_ground_points_lie_on_the_ground() -> None:
    depth, _ = ray_cast(CAMERA, MOUNT)
    points = points_from_depth(depth, fx=CAMERA.fx, fy=CAMERA.fx, cx=CAMERA.cx, cy=CAMERA.cy, mount=MOUNT)
    assert len(points) > 30000
    assert np.abs(points[:, 2]).max() < 1e-6
    assert points[:, 0].min() == pytest.approx(2.0 / math.tan(math.radians(25.0 + 32.5)), abs=0.05)


def test_flat_ground_is_clear_and_level() -> None:
    cells = hazard(ray_cast(CAMERA, MOUNT)[0])
    known = np.isfinite(cells.goodness)
    assert known.sum() > 300
    assert np.nanmax(cells.step_m) < 0.01
    assert np.nanmax(cells.tilt_deg) < 0.5
    assert np.nanmin(cells.goodness) == 1.0


def test_tilted_plane_gives_its_slope_and_no_step() -> None:
    cells = hazard(ray_cast(CAMERA, MOUNT, ground_slope_deg=12.0)[0])
    assert np.nanmedian(cells.tilt_deg) == pytest.approx(12.0, abs=0.3)
    assert np.nanmax(cells.step_m) < 0.05
    steep = hazard(ray_cast(CAMERA, MOUNT, ground_slope_deg=24.0)[0], limits=HazardLimits(max_tilt_deg=20.0))
    assert np.nanmax(steep.goodness) == 0.0


def test_box_shows_its_height_as_a_step_and_blocks_only_around_it() -> None:
    depth, _ = ray_cast(CAMERA, MOUNT, boxes=(BOX,))
    cells = hazard(depth)
    xx, yy = cell_grid(cells)
    near_box = (xx > BOX.x0 - 0.4) & (xx < BOX.x1 + 0.4) & (np.abs(yy) < 0.7)
    far = (np.hypot(np.maximum(np.abs(xx - 3.3) - 0.3, 0), np.maximum(np.abs(yy) - 0.3, 0)) > 0.8)
    step, goodness = cells.step_m, cells.goodness
    assert np.nanmax(step[near_box]) == pytest.approx(BOX.height, rel=0.2)
    on_box = (xx > BOX.x0) & (xx < BOX.x1) & (np.abs(yy) < 0.25) & np.isfinite(goodness)
    assert on_box.any() and np.all(goodness[on_box] == 0.0)
    assert np.nanmin(goodness[far]) == 1.0
    occluded = (xx > BOX.x1 + 0.1) & (xx < BOX.x1 + 0.5) & (np.abs(yy) < 0.15)
    assert np.all(np.isnan(goodness[occluded]))


def test_a_low_box_is_not_an_obstacle() -> None:
    low = Box(3.0, 3.6, -0.3, 0.3, 0.06)
    cells = hazard(ray_cast(CAMERA, MOUNT, boxes=(low,))[0])
    assert np.nanmin(cells.goodness) > 0.5


def test_disparity_route_matches_depth_route() -> None:
    depth, _ = ray_cast(CAMERA, MOUNT, boxes=(BOX,))
    disparity = np.where(np.isfinite(depth), CAMERA.fx * 0.15 / depth, 0.0)
    from_disparity = hazard_map_from_disparity(disparity, fx=CAMERA.fx, fy=CAMERA.fx, cx=CAMERA.cx, cy=CAMERA.cy,
                                               baseline_m=0.15, mount=MOUNT)
    from_depth = hazard(depth)
    a, b = from_disparity.goodness, from_depth.goodness
    assert np.array_equal(np.isfinite(a), np.isfinite(b))
    differ = np.abs(np.nan_to_num(a) - np.nan_to_num(b)) > 1e-6
    assert differ.mean() < 0.02, "only cells where a point at a box edge changes cell may differ"


def test_depth_from_disparity_marks_small_disparities_unknown() -> None:
    depth = depth_from_disparity(np.array([[10.0, 0.2], [np.nan, 5.0]]), fx=200.0, baseline_m=0.15)
    assert depth[0, 0] == pytest.approx(3.0)
    assert np.isnan(depth[0, 1]) and np.isnan(depth[1, 0])
    assert depth[1, 1] == pytest.approx(6.0)


def test_grid_convention_matches_hazard_map_message() -> None:
    grid = HazardGrid(resolution_m=0.25, x_min_m=1.0, x_max_m=3.0, half_width_m=1.0)
    assert grid.shape == (8, 8)
    point = np.array([[1.3, 0.6, 0.0]] * 10)
    cells = hazard_cells_from_points(point, grid=grid)
    i, j = np.argwhere(cells.points > 0)[0]
    xs, ys = cells.cell_centres()
    assert xs[i] == pytest.approx(1.375) and ys[j] == pytest.approx(0.625)


@pytest.mark.parametrize("bad, message", [
    (np.zeros(5), "2-D image"),
    (np.zeros((4, 4), dtype=object), "numbers"),
])
def test_bad_depth_is_refused(bad: np.ndarray, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        hazard(bad)


def test_bad_settings_are_refused() -> None:
    with pytest.raises(ValueError, match="fx"):
        hazard_map_from_depth(np.ones((4, 4)), fx=0.0, fy=1.0, cx=0.0, cy=0.0, mount=MOUNT)
    with pytest.raises(ValueError, match="x_max_m"):
        HazardGrid(x_min_m=3.0, x_max_m=2.0)
    with pytest.raises(ValueError, match="max_step_m"):
        HazardLimits(max_step_m=-1.0)
    with pytest.raises(ValueError, match="pitch_down_rad"):
        CameraMount(height_m=1.0, pitch_down_rad=3.0)
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        hazard_cells_from_points(np.zeros((4, 2)))


def test_sparser_near_sampling_keeps_the_verdict() -> None:
    depth, _ = ray_cast(CAMERA, MOUNT, boxes=(BOX,))
    full, sparse = hazard(depth), hazard(depth, near_stride=2)
    both = np.isfinite(full.goodness) & np.isfinite(sparse.goodness)
    assert both.sum() > 0.95 * np.isfinite(full.goodness).sum()
    disagree = (full.goodness[both] < 0.3) != (sparse.goodness[both] < 0.3)
    assert disagree.sum() <= 3, "at most a few cells on the box's edge change verdict"
    assert sparse.points.sum() < 0.6 * full.points.sum()


def test_levelling_with_the_body_attitude_measures_slopes_against_gravity() -> None:
    """A rover pitched nose-up by 8 deg on a 12 deg slope sees the ground tilted 4 deg in its body frame;
    levelled with its attitude, the map shows the 12 deg slope again."""
    pitch = math.radians(-8.0)
    depth, _ = ray_cast(CAMERA, MOUNT, ground_slope_deg=4.0)
    body = hazard(depth)
    level = hazard(depth, attitude=(0.0, pitch))
    assert np.nanmedian(body.tilt_deg) == pytest.approx(4.0, abs=0.3)
    assert np.nanmedian(level.tilt_deg) == pytest.approx(12.0, abs=0.3)


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.integers(0, 5), st.floats(-2.0, 2.0, allow_nan=False)), min_size=1, max_size=60),
       st.floats(0.0, 1.0))
def test_cell_quantiles_match_numpy_per_cell(samples: list[tuple[int, float]], q: float) -> None:
    flat = np.array([cell for cell, _ in samples], dtype=np.int64)
    z = np.array([height for _, height in samples])
    got = _cell_quantiles(flat, z, 6, q)
    for cell in range(6):
        heights = z[flat == cell]
        if len(heights) == 0:
            assert np.isnan(got[cell])
        else:
            assert got[cell] == pytest.approx(float(np.quantile(heights, q)), abs=1e-9)


def test_a_high_cell_quantile_reads_a_peaked_rock_taller_than_the_median() -> None:
    """A peaked rock's top cell holds its summit and its flanks (as SGBM's smoothed view of a dome does):
    the median reads it low."""
    xs, ys = np.meshgrid(np.arange(2.005, 5.0, 0.01), np.arange(-1.495, 1.5, 0.01), indexing="ij")
    radius, height = 0.3, 0.3
    r = np.hypot(xs - 3.5, ys - 0.1)
    zs = height * np.clip(1.0 - r / radius, 0.0, 1.0)
    points = np.column_stack([xs.ravel(), ys.ravel(), zs.ravel()])
    steps = {q: float(np.nanmax(hazard_cells_from_points(points, limits=HazardLimits(cell_height_quantile=q)).step_m))
             for q in (0.5, 0.75, 1.0)}
    assert steps[0.5] < steps[0.75] < steps[1.0] <= height + 1e-9
    assert steps[0.75] > 1.08 * steps[0.5]


def test_cell_height_quantile_outside_zero_to_one_is_refused() -> None:
    with pytest.raises(ValueError, match="cell_height_quantile"):
        HazardLimits(cell_height_quantile=1.5)
