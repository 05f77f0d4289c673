"""Path planning to a goal over the local traversability map: grid A* (8-connected).

The map (goodness 0..1, unknown allowed) becomes a cost grid: cells under `block_below` are obstacles,
grown by the rover's half width (the rover is then planned as a point); known cells cost more the
worse they are, unknown cells a fixed premium, and cells close to an obstacle a little extra so the
path keeps its distance. The goal may lie off the map (the map is local, the goal can be 100 m away):
every border cell is then an exit whose remaining cost is the straight distance to the goal at the
unknown-cell price, which keeps A* exact (the heuristic is the straight distance at the lowest price).
"""

from __future__ import annotations

import heapq
import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
Cell = tuple[int, int]

_MOVES = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


@dataclass(frozen=True)
class PlannerSettings:
    """Costs and the rover size the planner uses (all lengths in metres)."""

    block_below: float = 0.3
    inflate_m: float = 0.8
    clearance_m: float = 0.6
    clearance_cost: float = 1.0
    goodness_cost: float = 2.0
    unknown_cost: float = 1.5
    cell_m: float = 0.4
    heuristic_weight: float = 1.5

    def __post_init__(self) -> None:
        if not 0 <= self.block_below <= 1:
            raise ValueError(f"PlannerSettings.block_below must be in [0, 1], got {self.block_below}")
        for name in ("inflate_m", "clearance_m", "clearance_cost", "goodness_cost"):
            if not (getattr(self, name) >= 0 and math.isfinite(getattr(self, name))):
                raise ValueError(f"PlannerSettings.{name} must be a finite number >= 0, got {getattr(self, name)}")
        if not self.unknown_cost >= 1:
            raise ValueError(f"PlannerSettings.unknown_cost must be >= 1, got {self.unknown_cost}")
        if not self.heuristic_weight >= 1:
            raise ValueError(f"PlannerSettings.heuristic_weight must be >= 1, got {self.heuristic_weight}")
        if not self.cell_m > 0:
            raise ValueError(f"PlannerSettings.cell_m must be > 0, got {self.cell_m}")


def cost_grid(goodness: np.ndarray, resolution_m: float, settings: PlannerSettings | None = None) -> FloatArray:
    """Per-cell traversal cost (>= 1, inf = obstacle) of a goodness grid (0..1, NaN unknown)."""
    st = settings or PlannerSettings()
    g = np.asarray(goodness, dtype=np.float64)
    if g.ndim != 2 or min(g.shape) < 1:
        raise ValueError(f"cost_grid: goodness must be a non-empty 2-D grid, got shape {g.shape}")
    if not (resolution_m > 0 and math.isfinite(resolution_m)):
        raise ValueError(f"cost_grid: resolution_m must be > 0, got {resolution_m}")
    known = np.isfinite(g)
    blocked = known & (g < st.block_below)
    cost = np.where(known, 1.0 + st.goodness_cost * (1.0 - np.clip(g, 0.0, 1.0)), st.unknown_cost)
    if blocked.any():
        free_u8 = np.where(blocked, 0, 255).astype(np.uint8)
        distance = cv2.distanceTransform(free_u8, cv2.DIST_L2, 5) * resolution_m
        near = np.clip(1.0 - (distance - st.inflate_m) / max(st.clearance_m, 1e-9), 0.0, 1.0)
        cost = cost + st.clearance_cost * near
        cost[distance <= st.inflate_m] = np.inf
    return cost


def downsample_cost(cost: FloatArray, factor: int) -> FloatArray:
    """Coarser cost grid: each block of factor x factor cells takes its worst (largest) cost."""
    if factor < 1:
        raise ValueError(f"downsample_cost: factor must be >= 1, got {factor}")
    if factor == 1:
        return cost
    rows, cols = cost.shape
    r, c = -(-rows // factor) * factor, -(-cols // factor) * factor
    padded = np.pad(cost, ((0, r - rows), (0, c - cols)), mode="edge")
    return padded.reshape(r // factor, factor, c // factor, factor).max(axis=(1, 3))


def astar(cost: FloatArray, start: Cell, goal: tuple[float, float], *, exit_cost: float | None = None,
          best_effort: bool = False, heuristic_weight: float = 1.0) -> list[Cell] | None:
    """Cheapest 8-connected cell path from `start` to `goal` (cell coordinates, may be fractional and
    off the grid) over `cost` (per cell, > 0, inf = blocked); a move costs the mean of its two cells
    times its length. With the goal off the grid, the path ends at the border cell whose path cost
    plus `exit_cost` x straight distance to the goal is least. When the goal cannot be reached: None,
    or with `best_effort` the path to the reachable cell nearest the goal. A `heuristic_weight` > 1
    trades optimality (within that factor) for speed."""
    rows, cols = cost.shape
    si, sj = start
    if not (0 <= si < rows and 0 <= sj < cols):
        raise ValueError(f"astar: start {start} is off the {rows}x{cols} grid")
    if not heuristic_weight >= 1:
        raise ValueError(f"astar: heuristic_weight must be >= 1, got {heuristic_weight}")
    if not math.isfinite(cost[si, sj]):
        return None
    finite = cost[np.isfinite(cost)]
    floor = float(finite.min())
    if floor <= 0:
        raise ValueError(f"astar: costs must be positive, got minimum {floor}")
    gi, gj = goal
    goal_i, goal_j = int(round(gi)), int(round(gj))
    goal_inside = 0 <= goal_i < rows and 0 <= goal_j < cols
    goal_flat = goal_i * cols + goal_j if goal_inside else -1
    exit_price = floor if exit_cost is None else max(exit_cost, floor)
    h_scale = floor * heuristic_weight
    flat_cost = cost.ravel().tolist()
    diagonal = math.sqrt(2.0)
    moves = [(di, dj, di * cols + dj, diagonal if di and dj else 1.0) for di, dj in _MOVES]

    def heuristic(i: int, j: int) -> float:
        return h_scale * math.hypot(i - gi, j - gj)

    start_flat = si * cols + sj
    g_cost: dict[int, float] = {start_flat: 0.0}
    parent: dict[int, int] = {}
    heap: list[tuple[float, float, int, bool]] = [(heuristic(si, sj), 0.0, start_flat, False)]
    closed: set[int] = set()
    nearest, nearest_h = start_flat, heuristic(si, sj)
    while heap:
        _, g, cell, is_exit = heapq.heappop(heap)
        if is_exit or cell == goal_flat:
            return _backtrack(parent, cell, cols)
        if cell in closed:
            continue
        closed.add(cell)
        i, j = divmod(cell, cols)
        h = heuristic(i, j)
        if h < nearest_h:
            nearest, nearest_h = cell, h
        if not goal_inside and (i == 0 or j == 0 or i == rows - 1 or j == cols - 1):
            total = g + exit_price * math.hypot(i - gi, j - gj)
            heapq.heappush(heap, (total, total, cell, True))
        here = flat_cost[cell]
        for di, dj, offset, length in moves:
            ni, nj = i + di, j + dj
            if ni < 0 or nj < 0 or ni >= rows or nj >= cols:
                continue
            nxt = cell + offset
            there = flat_cost[nxt]
            if there == math.inf or nxt in closed:
                continue
            new_g = g + 0.5 * (here + there) * length
            if new_g < g_cost.get(nxt, math.inf):
                g_cost[nxt] = new_g
                parent[nxt] = cell
                heapq.heappush(heap, (new_g + heuristic(ni, nj), new_g, nxt, False))
    return _backtrack(parent, nearest, cols) if best_effort else None


def _backtrack(parent: dict[int, int], cell: int, cols: int) -> list[Cell]:
    path = [cell]
    while path[-1] in parent:
        path.append(parent[path[-1]])
    return [divmod(c, cols) for c in reversed(path)]


def simplify(points: list[tuple[float, float]], tolerance: float) -> list[tuple[float, float]]:
    """Ramer-Douglas-Peucker: drop vertices within `tolerance` of the line through their neighbours."""
    if len(points) < 3:
        return list(points)
    pts = np.asarray(points, dtype=np.float64)
    keep = np.zeros(len(pts), dtype=bool)
    keep[0] = keep[-1] = True
    stack = [(0, len(pts) - 1)]
    while stack:
        a, b = stack.pop()
        if b - a < 2:
            continue
        d = pts[b] - pts[a]
        norm = math.hypot(d[0], d[1])
        seg = pts[a + 1:b] - pts[a]
        dist = (np.abs(seg[:, 0] * d[1] - seg[:, 1] * d[0]) / norm if norm > 0
                else np.hypot(seg[:, 0], seg[:, 1]))
        k = int(np.argmax(dist))
        if dist[k] > tolerance:
            keep[a + 1 + k] = True
            stack.extend([(a, a + 1 + k), (a + 1 + k, b)])
    return [(float(x), float(y)) for x, y in pts[keep]]


@dataclass(frozen=True)
class GridFrame:
    """Where a grid lies in the world: rows along world x from `origin_x`, columns along y from
    `origin_y` (lower corner of cell (0, 0)), square cells of `resolution_m`."""

    origin_x: float
    origin_y: float
    resolution_m: float

    def cell_of(self, x: float, y: float) -> tuple[float, float]:
        """Fractional cell coordinates whose integer part is the cell holding (x, y) (centre at .0)."""
        return (x - self.origin_x) / self.resolution_m - 0.5, (y - self.origin_y) / self.resolution_m - 0.5

    def centre(self, cell: Cell) -> tuple[float, float]:
        return self.origin_x + (cell[0] + 0.5) * self.resolution_m, self.origin_y + (cell[1] + 0.5) * self.resolution_m


def plan_path(goodness: np.ndarray, frame: GridFrame, start: tuple[float, float], goal: tuple[float, float],
              settings: PlannerSettings | None = None) -> list[tuple[float, float]]:
    """World waypoints from `start` towards `goal` around the obstacles of a goodness map (NaN unknown),
    planned on cells of about `settings.cell_m`; ends at the goal (beyond the map: straight on from
    where the path leaves it, to be replanned as the map moves along). The rover's own surroundings
    (within the inflation radius) are taken as passable: it is already there; so are the goal's (the
    operator chose it: whether the last metres can be driven is the safeguard's call, not the
    planner's). A walled-off goal gives the path to the reachable cell nearest to it."""
    st = settings or PlannerSettings()
    cost = cost_grid(goodness, frame.resolution_m, st)
    factor = max(1, int(round(st.cell_m / frame.resolution_m)))
    coarse = downsample_cost(cost, factor)
    coarse_frame = GridFrame(frame.origin_x, frame.origin_y, frame.resolution_m * factor)
    rows, cols = coarse.shape
    si, sj = (int(round(v)) for v in coarse_frame.cell_of(*start))
    if not (0 <= si < rows and 0 <= sj < cols):
        raise ValueError(f"plan_path: start {start} is off the map")
    radius = int(math.ceil(st.inflate_m / coarse_frame.resolution_m))
    ii, jj = np.ogrid[:rows, :cols]
    goal_cell = coarse_frame.cell_of(*goal)
    for ci, cj in ((si, sj), goal_cell):
        around = (ii - ci) ** 2 + (jj - cj) ** 2 <= radius * radius
        coarse[around & ~np.isfinite(coarse)] = st.unknown_cost + st.goodness_cost
    cells = astar(coarse, (si, sj), goal_cell, exit_cost=st.unknown_cost, best_effort=True,
                  heuristic_weight=st.heuristic_weight)
    assert cells is not None
    points = [start] + [coarse_frame.centre(c) for c in cells[1:]]
    gi, gj = (int(round(v)) for v in goal_cell)
    if cells[-1] == (gi, gj):
        points[-1] = goal
    elif not (0 <= gi < rows and 0 <= gj < cols):
        points.append(goal)
    return simplify(points, 0.5 * coarse_frame.resolution_m)
