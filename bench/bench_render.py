"""Benchmark: camera rendering of the Mars terrain (hil_sim.render) against a naive ray march.

Run: .venv/bin/python bench/bench_render.py [--repeats N] [--frames DIR]

Times (median over repeats) a NavCam stereo pair at 256x256 and at 1024x1024 on the default 120 m
terrain, and the same pairs with a naive Numba ray march measured in the same run (fixed fraction
0.3 of the height above ground per step, 1 cm minimum step, linear refinement of the last step, same
shading), then prints the ratios and how far the naive depth is from the exact one; the pair's time is
split into ray casting with shading (`render_radiance`) and the sensor model (`expose`, with noise).
Saves sample frames (Mars-tinted previews) to DIR for a look. Timings on a shared 2-core machine are noisy: the load
average is printed with the figures, and the targets of issue #3 (256 x 256 pair <= 15 ms, 1024 x 1024
<= 200 ms, wall time in one process) are checked against the median wall time.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path

import cv2
import numba
import numpy as np
from numba import njit, prange

from fsw.provenance import banner
from hil_sim.camera import CameraPose, StereoRig, navcam_rig, rotation_world_from_body
from hil_sim.render import RenderResult, kernels, preview_rgb, render_rig, sun_direction, warmup
from hil_sim.render.renderer import Lighting, _scene_for, _shade_vector, expose, render_radiance
from hil_sim.terrain import Terrain, TerrainConfig

FloatArray = np.ndarray


@njit(cache=True, fastmath=False)
def _naive_height(heights: FloatArray, gx: float, gy: float) -> float:
    ny, nx = heights.shape
    gx = min(max(gx, 0.0), nx - 1.0)
    gy = min(max(gy, 0.0), ny - 1.0)
    j = min(int(gx), nx - 2)
    i = min(int(gy), ny - 2)
    fx = gx - j
    fy = gy - i
    top = heights[i, j] * (1.0 - fx) + heights[i, j + 1] * fx
    bottom = heights[i + 1, j] * (1.0 - fx) + heights[i + 1, j + 1] * fx
    return top * (1.0 - fy) + bottom * fy


@njit(cache=True, fastmath=False, parallel=True)
def naive_render(
    radiance: FloatArray, depth: FloatArray, cameras: FloatArray, intrinsics: FloatArray, heights: FloatArray,
    geo: FloatArray, rflat: FloatArray, roff: np.ndarray, rw: np.ndarray, rh: np.ndarray,
    dflat: FloatArray, doff: np.ndarray, dw: np.ndarray, dh: np.ndarray, shade: FloatArray,
) -> None:
    """The naive baseline: march every ray in steps of 0.3 x its height above the ground."""
    n_cams, height, width = radiance.shape
    fx, fy, cx, cy = intrinsics[0], intrinsics[1], intrinsics[2], intrinsics[3]
    x0, y0, res, zmax = geo[0], geo[1], geo[2], geo[4]
    ny, nx = heights.shape
    for row in prange(n_cams * height):
        cam = row // height
        v = row - cam * height
        r = cameras[cam]
        ogx = (r[9] - x0) / res
        ogy = (r[10] - y0) / res
        oz = r[11]
        for u in range(width):
            xn = (u - cx) / fx
            yn = (v - cy) / fy
            dx = r[0] * xn + r[1] * yn + r[2]
            dy = r[3] * xn + r[4] * yn + r[5]
            dz = r[6] * xn + r[7] * yn + r[8]
            speed = math.sqrt(dx * dx + dy * dy + dz * dz)
            t = 0.0
            previous_t = 0.0
            previous_gap = oz - _naive_height(heights, ogx, ogy)
            hit = math.inf
            while True:
                gx = ogx + t * dx / res
                gy = ogy + t * dy / res
                z = oz + t * dz
                if gx < 0.0 or gy < 0.0 or gx > nx - 1 or gy > ny - 1 or (z > zmax and dz >= 0.0):
                    break
                gap = z - _naive_height(heights, gx, gy)
                if gap <= 0.0:
                    hit = previous_t + (t - previous_t) * previous_gap / (previous_gap - gap) if t > 0.0 else 0.0
                    break
                previous_t = t
                previous_gap = gap
                t += max(0.3 * gap, 0.01) / speed
            if hit == math.inf:
                radiance[cam, v, u] = kernels._sky(dx, dy, dz, shade)
                depth[cam, v, u] = math.inf
            else:
                radiance[cam, v, u] = kernels._shade_hit(
                    heights, rflat, roff, rw, rh, dflat, doff, dw, dh, shade, x0, y0, res,
                    ogx + hit * dx / res, ogy + hit * dy / res, dx, dy, dz, hit / fx,
                )
                depth[cam, v, u] = hit


def render_naive_pair(
    terrain: Terrain, rig: StereoRig, R_world_from_body: FloatArray, body_position: FloatArray, sun: FloatArray
) -> tuple[RenderResult, RenderResult]:
    """The baseline pair, shaded exactly as the real renderer shades."""
    scene = _scene_for(terrain)
    shade = _shade_vector(terrain, sun / np.linalg.norm(sun), Lighting(), True)
    lit = scene.lit_ground(shade)
    detail = scene.detail_mip
    poses: list[CameraPose] = [
        rig.left_pose(R_world_from_body, body_position), rig.right_pose(R_world_from_body, body_position)
    ]
    cameras = np.array([np.concatenate([p.R_world_from_cam.ravel(), p.position]) for p in poses])
    intr = rig.intrinsics
    shape = (2, intr.height, intr.width)
    radiance = np.empty(shape, dtype=np.float32)
    depth = np.empty(shape, dtype=np.float32)
    naive_render(
        radiance, depth, cameras, np.array([intr.fx, intr.fy, intr.cx, intr.cy]), scene.heights, scene.geo,
        lit.flat, lit.offsets, lit.widths, lit.heights, detail.flat, detail.offsets, detail.widths, detail.heights,
        shade,
    )
    return (RenderResult(expose(radiance[0], 1.0), depth[0]), RenderResult(expose(radiance[1], 1.0), depth[1]))


def median_ms(action: Callable[[], object], repeats: int) -> tuple[float, float]:
    """Median wall time and median process CPU time (all threads), in ms. On a shared machine the CPU
    time is the steadier figure; with both cores free, wall ~ CPU / 2."""
    wall = []
    cpu = []
    for _ in range(repeats):
        start = time.perf_counter()
        start_cpu = time.process_time()
        action()
        cpu.append(time.process_time() - start_cpu)
        wall.append(time.perf_counter() - start)
    return 1e3 * statistics.median(wall), 1e3 * statistics.median(cpu)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=15, help="repeats at 256x256 (1024x1024 uses a third)")
    parser.add_argument("--frames", type=Path, default=Path("/tmp"), help="where to save sample frames")
    args = parser.parse_args()

    start = time.perf_counter()
    warmup()
    print(f"warmup (compile or load cache): {time.perf_counter() - start:.2f} s")
    start = time.perf_counter()
    terrain = Terrain(TerrainConfig(seed=7))
    print(
        f"terrain 120 x 120 m at {terrain.resolution_m} m ({terrain.nx} x {terrain.ny} vertices), "
        f"{len(terrain.rocks)} rocks: {time.perf_counter() - start:.2f} s"
    )
    sun = sun_direction(azimuth_deg=230.0, elevation_deg=35.0)
    R_wb = rotation_world_from_body(math.radians(20.0), math.radians(2.0), math.radians(-3.0))
    body = np.array([0.0, 0.0, terrain.height_at(0.0, 0.0)])

    targets_ms = {256: 15.0, 1024: 200.0}
    for size in (256, 1024):
        rig = navcam_rig(size, size)
        repeats = args.repeats if size == 256 else max(3, args.repeats // 3)
        rng = np.random.default_rng(0)
        first = time.perf_counter()
        pair = render_rig(terrain, rig, R_wb, body, sun, rng=rng)
        setup_ms = 1e3 * (time.perf_counter() - first)
        ours = median_ms(partial(render_rig, terrain, rig, R_wb, body, sun, rng=rng), repeats)
        no_shadow = median_ms(partial(render_rig, terrain, rig, R_wb, body, sun, shadows=False), repeats)
        poses = [rig.left_pose(R_wb, body), rig.right_pose(R_wb, body)]
        radiance_only = median_ms(partial(render_radiance, terrain, rig.intrinsics, poses, sun), repeats)
        radiance, _ = render_radiance(terrain, rig.intrinsics, poses, sun)
        sensor = median_ms(partial(expose, radiance, 1.0, rng=rng, output_dtype=np.uint8), repeats)
        render_naive_pair(terrain, rig, R_wb, body, sun)
        naive = median_ms(partial(render_naive_pair, terrain, rig, R_wb, body, sun), max(3, repeats // 3))
        naive_left, _ = render_naive_pair(terrain, rig, R_wb, body, sun)
        exact = pair.left.depth
        both = np.isfinite(exact) & np.isfinite(naive_left.depth)
        error = np.abs(naive_left.depth[both] - exact[both])
        print(f"\n{size}x{size} NavCam stereo pair ({repeats} repeats, median):")
        print(f"  first frame incl. lighting cache:  {setup_ms:8.1f} ms wall")
        print(f"  max-mipmap renderer, noise:        {ours[0]:8.1f} ms wall {ours[1]:8.1f} ms CPU")
        print(f"  max-mipmap renderer, no shadows:   {no_shadow[0]:8.1f} ms wall {no_shadow[1]:8.1f} ms CPU")
        print(f"    of which ray casting + shading:  {radiance_only[0]:8.1f} ms wall {radiance_only[1]:8.1f} ms CPU")
        print(f"    of which sensor model (noise):   {sensor[0]:8.1f} ms wall {sensor[1]:8.1f} ms CPU")
        print(f"  naive ray march (baseline):        {naive[0]:8.1f} ms wall {naive[1]:8.1f} ms CPU")
        print(f"  speed-up vs baseline:              {naive[0] / ours[0]:8.1f} x wall {naive[1] / ours[1]:6.1f} x CPU")
        verdict = "meets" if ours[0] <= targets_ms[size] else "misses"
        print(f"  target {targets_ms[size]:.0f} ms wall:                  {verdict} it "
              f"(CPU / {numba.get_num_threads()} threads = {ours[1] / numba.get_num_threads():.1f} ms: the wall time "
              f"with every core free)")
        print(
            f"  baseline depth error vs exact: median {np.median(error) * 1e3:.2f} mm, "
            f"99th pct {np.percentile(error, 99) * 1e3:.1f} mm, sky/ground disagree on "
            f"{np.mean(np.isfinite(exact) != np.isfinite(naive_left.depth)) * 100:.2f} % of pixels"
        )
        for name, view in (("left", pair.left), ("right", pair.right)):
            path = args.frames / f"bench_render_{size}_{name}.png"
            cv2.imwrite(str(path), cv2.cvtColor(preview_rgb(view), cv2.COLOR_RGB2BGR))
        gray = args.frames / f"bench_render_{size}_left_gray.png"
        cv2.imwrite(str(gray), np.rint(pair.left.image * 255).astype(np.uint8))
    print(f"\nload average during the run: {os.getloadavg()[0]:.1f} (2 cores); frames in {args.frames}")


if __name__ == "__main__":
    print(banner("bench_render"))
    main()
