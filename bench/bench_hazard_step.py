"""Benchmark: how tall the stereo hazard map reads the rocks of a scenario's world.

Run: ``.venv/bin/python bench/bench_hazard_step.py [--scenario rockfield] [--size 256] [--true-depth]``

Every rock the wheels cannot climb (> 0.28 m) and `--max-rocks` of the climbable ones (from
`--min-height`) are viewed by the NavCam (rendered with sensor noise) from a level rover standing 2, 3
and 4 m away on three approach headings, matched with the safeguard's SGBM settings and judged by
`hazard_map_from_disparity` as the SIL deployment does; the largest `step_m` over the rock's footprint is
that view's reading. Printed for each per-cell height statistic (`--quantiles`: 0.5 is the median the
safeguard ships, 1 the maximum):

- per view: reading / true height by height class, and views blocked (goodness under guidance's 0.3);
- per rock (median reading over its views, about what the fused map holds): for a range of thresholds
  on the reading, the rocks over 0.28 m caught against the climbable ones (0.2-0.28 m and lower) caught
  with them, i.e. how well any step limit can separate what must be avoided from what need not be;
- per rock, as the step, tilt and roughness limits together judge it (`--max-step`, `--max-roughness`).

The baseline is the truth: every figure is against the rocks' true heights. `--true-depth` judges the
renderer's exact depth instead of SGBM's disparity (what the map algorithm itself reads); `--size`,
`--rig hazcam`, `--block-size`, `--p1`/`--p2` measure other cameras and matcher settings.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from dataclasses import replace
from pathlib import Path

import msgspec
import numpy as np

from components.safeguard.hazard_map import CameraMount, HazardGrid, HazardLimits, hazard_map_from_disparity
from components.safeguard.stereo import SgbmSettings, StereoMatcher
from components.safeguard.stereo_component import StereoHazardsParams
from fsw.provenance import banner
from hil_sim import scenario as scenarios
from hil_sim.camera import hazcam_rig, navcam_rig, rotation_world_from_body
from hil_sim.render import render_rig, sun_direction, warmup
from hil_sim.terrain import Rock

CLIMB_M = 0.28
LOW_M = 0.15
BLOCK_BELOW = 0.3
DISTANCES_M = (2.0, 3.0, 4.0)
HEADINGS_DEG = (0.0, 120.0, 240.0)

Reading = tuple[float, float, float]
"""(true rock height, largest step read over it, smallest goodness over it), one per view."""


def _ratio(group: list[Reading]) -> str:
    return f"{statistics.median(r[1] / r[0] for r in group):.2f}" if group else "-"


def _blocked(group: list[Reading]) -> str:
    return f"{sum(r[2] < BLOCK_BELOW for r in group)}/{len(group)}" if group else "-"


def print_row(q: float, rows: list[Reading]) -> None:
    """One line of the table: read/true ratios and blocked views by true height class."""
    def within(low: float, high: float) -> list[Reading]:
        return [r for r in rows if low <= r[0] < high]

    label = "median" if q == 0.5 else "max" if q == 1.0 else f"q{q:.2f}"
    print(f"{label:>12} {len(rows):>6}             {_ratio(within(0.35, 9.0)):>6} "
          f"{_ratio(within(CLIMB_M, 0.35)):>9} {_ratio(within(LOW_M, CLIMB_M)):>9}           "
          f"{_blocked(within(0.35, 9.0)):>7} {_blocked(within(CLIMB_M, 0.35)):>9} "
          f"{_blocked(within(0.2, CLIMB_M)):>9} {_blocked(within(0.0, 0.2)):>9}")


def print_separation(q: float, per_rock: dict[tuple[float, float], list[float]], rocks: list[Rock]) -> None:
    """Rocks over the climb limit caught against climbable ones caught, per threshold on the reading."""
    heights = {(r.x, r.y): r.height for r in rocks}
    medians = [(heights[key], statistics.median(v)) for key, v in per_rock.items()]
    label = "median" if q == 0.5 else "max" if q == 1.0 else f"q{q:.2f}"
    for threshold in (0.17, 0.19, 0.21, 0.23, 0.25):
        over, climbable, low = (_caught(medians, lo, hi, threshold) for lo, hi in ((CLIMB_M, 9.0), (0.2, CLIMB_M),
                                                                                  (0.0, 0.2)))
        print(f"{label:>12} reading > {threshold:.2f} m: over 0.28 m {over:>7}   0.2-0.28 m {climbable:>7}   "
              f"under 0.2 m {low:>7}")


def print_blocked_rocks(q: float, per_rock: dict[tuple[float, float], list[float]], rocks: list[Rock]) -> None:
    """Rocks blocked by the step, tilt and roughness limits together, by true height class."""
    heights = {(r.x, r.y): r.height for r in rocks}
    blocked = [(heights[key], statistics.median(v) < BLOCK_BELOW) for key, v in per_rock.items()]

    def share(low: float, high: float) -> str:
        group = [b for h, b in blocked if low <= h < high]
        return f"{sum(group)}/{len(group)}"

    label = "median" if q == 0.5 else "max" if q == 1.0 else f"q{q:.2f}"
    print(f"{label:>12} blocked: over 0.28 m {share(CLIMB_M, 9.0):>7}   0.2-0.28 m {share(0.2, CLIMB_M):>7}   "
          f"under 0.2 m {share(0.0, 0.2):>7}")


def _caught(medians: list[tuple[float, float]], low: float, high: float, threshold: float) -> str:
    group = [m for h, m in medians if low <= h < high]
    return f"{sum(m > threshold for m in group)}/{len(group)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="rockfield")
    parser.add_argument("--min-height", type=float, default=0.12)
    parser.add_argument("--max-rocks", type=int, default=60)
    parser.add_argument("--true-depth", action="store_true",
                        help="judge the renderer's exact depth instead of the SGBM disparity (isolates the map)")
    parser.add_argument("--block-size", type=int, help="SGBM block size (default: the safeguard's)")
    parser.add_argument("--p1", type=int, default=SgbmSettings().p1_per_pixel, help="SGBM P1 per block pixel")
    parser.add_argument("--p2", type=int, default=SgbmSettings().p2_per_pixel, help="SGBM P2 per block pixel")
    parser.add_argument("--max-step", type=float, help="step limit, m (default: the safeguard's)")
    parser.add_argument("--max-roughness", type=float, help="roughness limit, m (default: the safeguard's)")
    parser.add_argument("--rig", choices=("navcam", "hazcam"), default="navcam",
                        help="the mast NavCam (2 m, the safeguard's) or the low front HazCam (0.8 m)")
    parser.add_argument("--size", type=int, default=256, help="NavCam render and matching width, px")
    parser.add_argument("--dump", type=Path, help="write every reading per rock to this JSON file")
    parser.add_argument("--quantiles", type=float, nargs="+", default=[0.5, 0.75, 0.9, 1.0])
    args = parser.parse_args()
    warmup()
    s = scenarios.load(args.scenario)
    terrain = scenarios.build_terrain(s, s.file.scenario.seed)
    sun = sun_direction(s.file.world.sun.azimuth_deg, s.file.world.sun.elevation_deg)
    p = StereoHazardsParams()
    if args.block_size is not None:
        p = msgspec.structs.replace(p, block_size=args.block_size)
    if args.max_step is not None:
        p = msgspec.structs.replace(p, max_step_m=args.max_step)
    if args.max_roughness is not None:
        p = msgspec.structs.replace(p, max_roughness_m=args.max_roughness)
    rig = navcam_rig(args.size, args.size) if args.rig == "navcam" else hazcam_rig(args.size, args.size)
    p = msgspec.structs.replace(p, max_width=args.size, num_disparities=16 * math.ceil(p.num_disparities * args.size
                                                                                        / 256 / 16))
    matcher = StereoMatcher(SgbmSettings(num_disparities=p.num_disparities, block_size=p.block_size, mode=p.sgbm_mode,
                                         p1_per_pixel=args.p1, p2_per_pixel=args.p2))
    grid = HazardGrid(resolution_m=p.resolution_m, x_min_m=p.x_min_m, x_max_m=p.x_max_m, half_width_m=p.half_width_m)
    base = HazardLimits(max_step_m=p.max_step_m, max_tilt_deg=p.max_tilt_deg, max_roughness_m=p.max_roughness_m,
                        safe_fraction=p.safe_fraction, min_cell_points=p.min_cell_points, min_cells=p.min_cells)
    intr = rig.intrinsics
    mount = CameraMount(height_m=rig.mount_position_body[2], pitch_down_rad=rig.pitch_down_rad,
                        x_m=rig.mount_position_body[0], y_m=0.5 * rig.baseline_m)
    rng = np.random.default_rng(0)
    rocks = [r for r in terrain.rocks if r.height > CLIMB_M]
    climbable = [r for r in terrain.rocks if args.min_height <= r.height <= CLIMB_M]
    if len(climbable) > args.max_rocks:
        picks = np.linspace(0, len(climbable) - 1, args.max_rocks).round().astype(int)
        climbable = [climbable[i] for i in picks]
    rocks += climbable
    readings: dict[float, list[Reading]] = {q: [] for q in args.quantiles}
    per_rock: dict[tuple[float, float, float], list[float]] = {}
    per_rock_goodness: dict[tuple[float, float, float], list[float]] = {}
    for rock in rocks:
        for distance in DISTANCES_M:
            for heading_deg in HEADINGS_DEG:
                yaw = math.radians(heading_deg)
                x = rock.x - distance * math.cos(yaw)
                y = rock.y - distance * math.sin(yaw)
                if not terrain.contains(x, y):
                    continue
                position = np.array([x, y, float(terrain.height_at(x, y))])
                pair = render_rig(terrain, rig, rotation_world_from_body(yaw), position, sun, rng=rng,
                                  output_dtype=np.uint8)
                if args.true_depth:
                    depth = pair.left.depth.astype(np.float64)
                    disparity = np.where(np.isfinite(depth), intr.fx * rig.baseline_m / depth, np.nan)
                else:
                    disparity = matcher.disparity(pair.left.image, pair.right.image)
                for q in args.quantiles:
                    cells = hazard_map_from_disparity(
                        disparity, fx=intr.fx, fy=intr.fy, cx=intr.cx, cy=intr.cy, baseline_m=rig.baseline_m,
                        mount=mount, grid=grid, limits=replace(base, cell_height_quantile=q), stride=p.stride,
                        near_stride=p.near_stride)
                    xs, ys = cells.cell_centres()
                    near = np.hypot(xs[:, None] - distance, ys[None, :]) <= 0.5 * rock.diameter + 0.1
                    step = cells.step_m[near]
                    good = cells.goodness[near]
                    if not np.isfinite(step).any():
                        continue
                    readings[q].append((rock.height, float(np.nanmax(step)), float(np.nanmin(good))))
                    per_rock.setdefault((q, rock.x, rock.y), []).append(float(np.nanmax(step)))
                    per_rock_goodness.setdefault((q, rock.x, rock.y), []).append(float(np.nanmin(good)))
    views = len(DISTANCES_M) * len(HEADINGS_DEG)
    print(f"{args.scenario}: every rock over {CLIMB_M} m and {len(climbable)} of {args.min_height}-{CLIMB_M} m, "
          f"{views} views each (2-4 m, 3 headings)")
    print(f"{'cell height':>12} {'views':>6}  read/true: {'>0.35':>6} {'0.28-0.35':>9} {'0.15-0.28':>9}  blocked: "
          f"{'>0.35':>7} {'0.28-0.35':>9} {'0.2-0.28':>9} {'<0.2':>9}")
    for q, rows in readings.items():
        print_row(q, rows)
    print("\nper rock (median reading over its views): caught above each threshold on the reading")
    for q in args.quantiles:
        print_separation(q, {k[1:]: v for k, v in per_rock.items() if k[0] == q}, rocks)
    print(f"\nper rock, as the limits judge it (median over its views of the lowest goodness < {BLOCK_BELOW}):")
    for q in args.quantiles:
        print_blocked_rocks(q, {k[1:]: v for k, v in per_rock_goodness.items() if k[0] == q}, rocks)
    if args.dump:
        heights = {(r.x, r.y): r.height for r in rocks}
        args.dump.write_text(json.dumps([{"q": q, "height": heights[(x, y)], "steps": v}
                                         for (q, x, y), v in per_rock.items()]))


if __name__ == "__main__":
    print(banner("bench_hazard_step"))
    main()
