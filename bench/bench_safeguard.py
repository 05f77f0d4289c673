"""Benchmark of the hazard-avoidance chain: StereoSGBM disparity at 256x256, the hazard map, the map
fusion, the arc fan, and the long-range A* plan, each as a median over repeats and as a ratio to a
baseline measured in the same run (OpenCV's plain block matcher StereoBM on the same pair).

Run: .venv/bin/python bench/bench_safeguard.py
"""

from __future__ import annotations

import math
import statistics
import time
from collections.abc import Callable

import cv2
import numpy as np

from components.guidance.planner import GridFrame, plan_path
from components.safeguard.hazard_map import CameraMount, HazardGrid, hazard_map_from_disparity
from components.safeguard.nav_map import Pose2D, TraversabilityGrid, arc_fan, arc_free_lengths
from components.safeguard.stereo import SgbmSettings, StereoMatcher
from components.safeguard.synthetic import Box, Pinhole, stereo_pair
from fsw.provenance import banner

REPEATS = 30


def median_ms(fn: Callable[[], object], repeats: int = REPEATS) -> float:
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1000.0 * statistics.median(times)


def main() -> None:
    cv2.setNumThreads(1)
    camera = Pinhole(256, 256, 65.0)
    mount = CameraMount(height_m=2.0, pitch_down_rad=math.radians(25.0), y_m=0.075)
    boxes = (Box(3.0, 3.6, -0.3, 0.3, 0.4), Box(4.5, 5.0, 1.0, 1.5, 0.3))
    left, right, _ = stereo_pair(camera, mount, 0.15, boxes=boxes)

    block_matcher = cv2.StereoBM.create(numDisparities=48, blockSize=15)
    baseline = median_ms(lambda: block_matcher.compute(left, right))
    results: list[tuple[str, float]] = []
    for mode in ("hh", "3way", "hh4"):
        matcher = StereoMatcher(SgbmSettings(mode=mode))
        results.append((f"StereoSGBM {mode}, 48 disparities, padded (256x256)",
                        median_ms(lambda m=matcher: m.disparity(left, right))))  # type: ignore[misc]
    disparity = StereoMatcher().disparity(left, right)
    grid = HazardGrid(x_min_m=1.2, x_max_m=6.0)

    def hazard() -> object:
        return hazard_map_from_disparity(disparity, fx=camera.fx, fy=camera.fx, cx=camera.cx, cy=camera.cy,
                                         baseline_m=0.15, mount=mount, grid=grid)

    results.append(("hazard map from disparity, every pixel (24x36 cells)", median_ms(hazard)))
    results.append(("hazard map, every 2nd pixel below the centre row",
                    median_ms(lambda: hazard_map_from_disparity(
                        disparity, fx=camera.fx, fy=camera.fx, cx=camera.cx, cy=camera.cy, baseline_m=0.15,
                        mount=mount, grid=grid, near_stride=2))))
    cells = hazard_map_from_disparity(disparity, fx=camera.fx, fy=camera.fx, cx=camera.cx, cy=camera.cy,
                                      baseline_m=0.15, mount=mount, grid=grid)
    world = TraversabilityGrid(resolution_m=0.2, size_m=30.0)
    pose = Pose2D(1.0, 2.0, 0.3)
    results.append(("fuse into the 30 m world map", median_ms(lambda: world.fuse(
        cells.goodness, origin_x_m=cells.origin_x_m, origin_y_m=cells.origin_y_m, resolution_m=0.2, pose=pose))))
    fan = arc_fan(15, 0.5)
    results.append(("free lengths of 16 arcs", median_ms(lambda: arc_free_lengths(world, pose, [*fan, 0.1]))))
    rng = np.random.default_rng(0)
    goodness = np.where(rng.random((150, 150)) < 0.03, 0.0, 1.0)
    goodness[rng.random((150, 150)) < 0.3] = np.nan
    frame = GridFrame(-15.0, -15.0, 0.2)
    results.append(("A* plan over 30 m map, goal 60 m away", median_ms(
        lambda: plan_path(goodness, frame, (0.0, 0.0), (60.0, 5.0)), repeats=10)))
    results.append(("A* plan over 30 m map, goal on the map", median_ms(
        lambda: plan_path(goodness, frame, (0.0, 0.0), (12.0, 6.0)), repeats=10)))

    print(f"baseline: StereoBM 48 disparities, block 15 (256x256): {baseline:.2f} ms (median of {REPEATS})")
    for name, ms in results:
        print(f"{name:55s} {ms:8.2f} ms   x{ms / baseline:6.2f} baseline")


if __name__ == "__main__":
    print(banner("bench_safeguard"))
    main()
