"""Grid A*, the cost grid, path simplification, and arc voting."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest

from components.guidance.arcs import free_length_at, select_arc
from components.guidance.planner import (
    GridFrame,
    PlannerSettings,
    astar,
    cost_grid,
    downsample_cost,
    plan_path,
    simplify,
)


def test_astar_goes_around_a_blocked_cell() -> None:
    cost = np.ones((5, 5))
    cost[2, 2] = np.inf
    path = astar(cost, (2, 0), (2.0, 4.0))
    assert path is not None and path[0] == (2, 0) and path[-1] == (2, 4)
    assert (2, 2) not in path
    assert len(path) == 5, "one diagonal step round the cell costs no extra cell"


def test_astar_finds_the_gap_in_a_wall_and_reports_no_way_through_a_closed_one() -> None:
    cost = np.ones((9, 9))
    cost[:, 4] = np.inf
    cost[7, 4] = 1.0
    path = astar(cost, (1, 1), (1.0, 7.0))
    assert path is not None and (7, 4) in path
    cost[7, 4] = np.inf
    assert astar(cost, (1, 1), (1.0, 7.0)) is None
    nearest = astar(cost, (1, 1), (1.0, 7.0), best_effort=True)
    assert nearest is not None and nearest[-1][1] == 3, "best effort ends beside the wall"


def test_astar_is_optimal_on_weighted_cells() -> None:
    cost = np.ones((3, 7))
    cost[1, 1:6] = 5.0
    path = astar(cost, (1, 0), (1.0, 6.0))
    assert path is not None
    assert all(cell[0] != 1 for cell in path[1:-1]), "the detour over cheap cells beats the costly middle row"


def test_astar_exits_towards_a_goal_beyond_the_grid() -> None:
    cost = np.ones((10, 10))
    path = astar(cost, (5, 0), (5.0, 100.0), exit_cost=1.5)
    assert path is not None and path[-1] == (5, 9), "unknown ground beyond the grid costs more than known"


def test_cost_grid_inflates_obstacles_and_prices_unknown() -> None:
    goodness = np.ones((21, 21))
    goodness[10, 10] = 0.0
    goodness[0, 0] = np.nan
    cost = cost_grid(goodness, 0.2, PlannerSettings(inflate_m=0.4, clearance_m=0.4))
    assert np.isinf(cost[10, 12]) and np.isinf(cost[12, 10])
    assert np.isfinite(cost[10, 13]) and cost[10, 13] > 1.0, "just outside the inflation: clearance premium"
    assert cost[0, 0] == pytest.approx(1.5) and cost[20, 20] == pytest.approx(1.0)
    assert downsample_cost(cost, 2).shape == (11, 11)


def test_plan_path_avoids_a_rock_between_start_and_goal() -> None:
    goodness = np.ones((100, 100))
    xs = (np.arange(100) + 0.5) * 0.2
    rock = (np.abs(xs[:, None] - 10.0) < 0.4) & (np.abs(xs[None, :] - 10.0) < 0.4)
    goodness[rock] = 0.0
    frame = GridFrame(0.0, 0.0, 0.2)
    points = plan_path(goodness, frame, (4.0, 10.0), (16.0, 10.0))
    assert points[0] == (4.0, 10.0) and points[-1] == (16.0, 10.0)
    dense = np.concatenate([np.linspace(a, b, 50) for a, b in itertools.pairwise(points)])
    clearance = np.hypot(dense[:, 0] - 10.0, dense[:, 1] - 10.0).min()
    assert clearance > 0.4 + 0.8 - 0.3, "keeps the rover's half width off the rock"


def test_plan_path_still_reaches_a_goal_beside_a_rock() -> None:
    goodness = np.ones((100, 100))
    xs = (np.arange(100) + 0.5) * 0.2
    goodness[(np.abs(xs[:, None] - 10.0) < 0.3) & (np.abs(xs[None, :] - 10.4) < 0.3)] = 0.0
    points = plan_path(goodness, GridFrame(0.0, 0.0, 0.2), (4.0, 10.0), (10.0, 9.6))
    assert points[-1] == (10.0, 9.6), "the goal's surroundings are the safeguard's call, not the planner's"


def test_simplify_drops_collinear_points() -> None:
    assert simplify([(0, 0), (1, 0), (2, 0), (2, 1), (2, 2)], 0.01) == [(0, 0), (2, 0), (2, 2)]


def test_select_arc_keeps_a_clear_desired_curvature() -> None:
    arcs = [-0.5, -0.25, 0.0, 0.25, 0.5]
    assert select_arc(arcs, [3.0] * 5, 0.1, required_m=2.0) == 0.1


def test_select_arc_picks_the_clear_arc_nearest_the_desired_one() -> None:
    arcs = [-0.5, -0.25, 0.0, 0.25, 0.5]
    free = [3.0, 3.0, 0.5, 0.6, 3.0]
    assert select_arc(arcs, free, 0.1, required_m=2.0, margin_arcs=0) == -0.25
    assert select_arc(arcs, free, 0.3, required_m=2.0, margin_arcs=0) == 0.5
    assert select_arc(arcs, [0.1] * 5, 0.0, required_m=2.0) is None


def test_select_arc_keeps_a_margin_from_the_edge_of_an_obstacle() -> None:
    arcs = [-0.75, -0.5, -0.25, 0.0, 0.25, 0.5, 0.75]
    free = [3.0, 3.0, 3.0, 0.5, 0.6, 3.0, 3.0]
    assert select_arc(arcs, free, 0.1, required_m=2.0) == -0.5, "-0.25 borders the obstacle"
    assert select_arc(arcs, free, -0.6, required_m=2.0) == -0.6
    assert select_arc(arcs, free, -0.3, required_m=2.0) == -0.5, "-0.3 lies next to a blocked arc"
    only_edges = [3.0, 0.5, 3.0, 0.5, 0.5, 3.0, 0.5]
    assert select_arc(arcs, only_edges, 0.0, required_m=2.0) == -0.25, "no roomy arc: any clear one"


def test_steering_bias_breaks_ties_and_the_corridor_restricts() -> None:
    arcs = [-0.5, -0.25, 0.0, 0.25, 0.5]
    free = [3.0, 3.0, 0.2, 3.0, 3.0]
    assert select_arc(arcs, free, 0.0, required_m=2.0, steer_bias=1.0, margin_arcs=0) == 0.25
    assert select_arc(arcs, free, 0.0, required_m=2.0, steer_bias=-1.0, margin_arcs=0) == -0.25
    allowed = [True, True, True, False, False]
    assert select_arc(arcs, free, 0.0, required_m=2.0, steer_bias=1.0, allowed=allowed, margin_arcs=0) == -0.25
    assert select_arc(arcs, [0.2, 0.2, 0.2, 3.0, 3.0], 0.0, required_m=2.0, allowed=allowed, margin_arcs=0) == 0.25, \
        "a corridor with nothing clear gives way"


def test_free_length_between_fan_arcs_is_the_smaller_neighbour() -> None:
    arcs, free = [-0.5, 0.0, 0.5], [3.0, 1.0, 2.0]
    assert free_length_at(0.25, arcs, free) == 1.0
    assert free_length_at(0.5, arcs, free) == 2.0
    assert free_length_at(2.0, arcs, free) == 2.0
    assert free_length_at(0.0, [], []) == math.inf


def test_bad_arguments_are_refused() -> None:
    with pytest.raises(ValueError, match="free lengths"):
        select_arc([0.0], [], 0.0, required_m=1.0)
    with pytest.raises(ValueError, match="off the"):
        astar(np.ones((3, 3)), (5, 5), (0.0, 0.0))
    with pytest.raises(ValueError, match="unknown_cost"):
        PlannerSettings(unknown_cost=0.5)
