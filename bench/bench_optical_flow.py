"""Accuracy and speed of ``components.optical_flow.dense_lk`` against OpenCV DIS and scikit-image iLK.

Accuracy: real photographs shipped with scikit-image, gray, square, resized to 256 and 512 px, moved
by known sub-pixel shifts and random homographies. The second frame is rendered with
``cv2.warpPerspective`` (Lanczos) on a 2x up-sampled copy and area-averaged back down, and the first
frame goes through the same up/down path, so interpolation in the renderer does not leak into the
ground truth. Ground-truth flow at every pixel is H p - p. Endpoint error (EPE) is measured on our
valid pixels (a border excluded); the other methods are scored on the same pixels and, for
reference, on every interior pixel whose true target stays inside the image.

Speed: one OpenCV thread (``cv2.setNumThreads(1)``), median wall and CPU time over repeats, with
ratios to iLK and DIS measured in the same run and to the seed paper's "128 x 128 in under 0.1 s on
a 500 MHz PC".

Run: ``.venv/bin/python bench/bench_optical_flow.py`` (a minute or two; ``--quick`` for a smoke run).
"""

from __future__ import annotations

import argparse
import functools
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from components.optical_flow import dense_lk
from components.optical_flow.synthetic import gray_photo
from fsw.provenance import banner

PHOTOS = ("camera", "astronaut", "coffee", "rocket", "chelsea", "gravel")
SEED_PAPER_SECONDS_128 = 0.1
BORDER_PX = 16
Flow = npt.NDArray[np.float32]
FlowMethod = Callable[[npt.NDArray[np.uint8], npt.NDArray[np.uint8]], Flow]


@dataclass(frozen=True)
class Pair:
    """Two frames and the true flow from the first to the second."""

    photo: str
    prev: npt.NDArray[np.uint8]
    curr: npt.NDArray[np.uint8]
    truth: Flow


def homography_flow(homography: npt.NDArray[np.float64], height: int, width: int) -> Flow:
    """True flow H p - p at every pixel p = (x, y)."""
    ys, xs = np.mgrid[0:height, 0:width].astype(np.float64)
    mapped = np.stack([xs, ys, np.ones_like(xs)], axis=-1) @ homography.T
    flow = np.stack([mapped[..., 0] / mapped[..., 2] - xs, mapped[..., 1] / mapped[..., 2] - ys], axis=-1)
    return flow.astype(np.float32)


def random_homography(rng: np.random.Generator, size: int, max_motion: float,
                      pure_shift: bool) -> npt.NDArray[np.float64]:
    """A homography whose flow stays within ``max_motion`` px: a shift plus corner jitter (none if pure)."""
    corners = np.array([[0, 0], [size - 1, 0], [size - 1, size - 1], [0, size - 1]], np.float64)
    shift = rng.uniform(-1.0, 1.0, 2) * max_motion * (0.7 if not pure_shift else 0.7071)
    jitter = np.zeros((4, 2)) if pure_shift else rng.uniform(-1.0, 1.0, (4, 2)) * max_motion * 0.3
    homography = np.eye(3)
    for _ in range(4):
        homography = np.asarray(cv2.getPerspectiveTransform(corners.astype(np.float32),
                                                            (corners + shift + jitter).astype(np.float32)))
        largest = float(np.abs(homography_flow(homography, size, size)).max())
        if largest <= max_motion:
            break
        shift, jitter = shift * max_motion / largest * 0.98, jitter * max_motion / largest * 0.98
    return np.asarray(homography, np.float64)


def render_pair(image: npt.NDArray[np.float32], homography: npt.NDArray[np.float64]
                ) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    """prev = image, curr(H p) = prev(p); both rendered at 2x and area-averaged, then rounded to uint8."""
    size = image.shape[0]
    big = cv2.resize(image, (2 * size, 2 * size), interpolation=cv2.INTER_LANCZOS4)
    to_big = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    big_homography = to_big @ homography @ np.linalg.inv(to_big)
    warped = cv2.warpPerspective(big, big_homography, (2 * size, 2 * size), flags=cv2.INTER_LANCZOS4,
                                 borderMode=cv2.BORDER_REFLECT)

    def down(frame: np.ndarray) -> npt.NDArray[np.uint8]:
        small = cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA)
        return np.asarray(np.clip(np.rint(small * 255.0), 0, 255), np.uint8)

    return down(big), down(warped)


def make_pairs(size: int, max_motion: float, per_photo: int, seed: int) -> list[Pair]:
    rng = np.random.default_rng(seed)
    pairs = []
    for photo in PHOTOS:
        image = gray_photo(photo, size)
        for index in range(per_photo):
            homography = random_homography(rng, size, max_motion, pure_shift=index == 0)
            prev, curr = render_pair(image, homography)
            pairs.append(Pair(photo, prev, curr, homography_flow(homography, size, size)))
    return pairs


def interior(shape: tuple[int, int], truth: Flow) -> npt.NDArray[np.bool_]:
    """Pixels away from the border whose true target stays inside the image."""
    height, width = shape
    mask = np.zeros(shape, bool)
    mask[BORDER_PX:height - BORDER_PX, BORDER_PX:width - BORDER_PX] = True
    ys, xs = np.mgrid[0:height, 0:width]
    tx, ty = xs + truth[..., 0], ys + truth[..., 1]
    return mask & (tx >= 0) & (tx <= width - 1) & (ty >= 0) & (ty <= height - 1)


def endpoint_error(flow: Flow, truth: Flow) -> npt.NDArray[np.float32]:
    return np.asarray(np.linalg.norm(flow - truth, axis=-1), np.float32)


def dis_flow(prev: npt.NDArray[np.uint8], curr: npt.NDArray[np.uint8]) -> Flow:
    dis = cv2.DISOpticalFlow.create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)  # = cv2.DISOpticalFlow_create
    initial = np.zeros((*prev.shape, 2), np.float32)
    return np.asarray(dis.calc(prev, curr, initial), np.float32)


def ilk_flow(prev: npt.NDArray[np.uint8], curr: npt.NDArray[np.uint8]) -> Flow:
    from skimage.registration import optical_flow_ilk

    rows, cols = optical_flow_ilk(prev.astype(np.float32) / 255.0, curr.astype(np.float32) / 255.0)
    return np.asarray(np.stack([cols, rows], axis=-1), np.float32)


def accuracy(pairs: list[Pair], others: dict[str, FlowMethod]) -> dict[str, float]:
    """Mean EPE per method: on our valid pixels, and for the others also on all interior pixels."""
    scores: dict[str, list[float]] = {"ours": [], "share valid": []}
    for name in others:
        scores[f"{name} (our px)"] = []
        scores[f"{name} (all px)"] = []
    for pair in pairs:
        flow, valid = dense_lk(pair.prev, pair.curr)
        everywhere = interior(pair.prev.shape, pair.truth)
        ours_mask = valid & everywhere
        scores["ours"].append(float(endpoint_error(flow, pair.truth)[ours_mask].mean()))
        scores["share valid"].append(float(ours_mask.sum() / everywhere.sum()))
        for name, method in others.items():
            error = endpoint_error(method(pair.prev, pair.curr), pair.truth)
            scores[f"{name} (our px)"].append(float(error[ours_mask].mean()))
            scores[f"{name} (all px)"].append(float(error[everywhere].mean()))
    return {name: float(np.mean(values)) for name, values in scores.items()}


@dataclass(frozen=True)
class Timing:
    """Median wall and CPU (this process) seconds of one call; CPU < wall means the machine was shared."""

    wall: float
    cpu: float


def median_timing(run: Callable[[], object], repeats: int, warm_up: bool = True) -> Timing:
    if warm_up:
        run()
    walls, cpus = [], []
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        run()
        walls.append(time.perf_counter() - wall)
        cpus.append(time.process_time() - cpu)
    return Timing(statistics.median(walls), statistics.median(cpus))


def timing_pair(size: int) -> tuple[npt.NDArray[np.uint8], npt.NDArray[np.uint8]]:
    image = gray_photo("gravel", 512)
    image = np.asarray(cv2.resize(image, (size, size), interpolation=cv2.INTER_CUBIC), np.float32)
    homography = random_homography(np.random.default_rng(7), size, 2.0 * size / 128.0, pure_shift=False)
    return render_pair(np.clip(image, 0.0, 1.0), homography)


def print_accuracy(quick: bool) -> None:
    per_photo = 1 if quick else 3
    sizes = (256,) if quick else (256, 512)
    others: dict[str, FlowMethod] = {"DIS medium": dis_flow, "skimage iLK": ilk_flow}
    print("Accuracy: mean endpoint error (px) on real photographs, known homographies")
    print(f"  photos: {', '.join(PHOTOS)}; {per_photo} pairs per photo (first: pure sub-pixel shift); "
          f"border {BORDER_PX} px excluded")
    for size in sizes:
        for max_motion in (2.0, 20.0):
            pairs = make_pairs(size, max_motion, per_photo, seed=size + int(max_motion))
            result = accuracy(pairs, others)
            print(f"  {size}x{size}, motion up to {max_motion:4.1f} px ({len(pairs)} pairs): "
                  f"ours {result['ours']:.4f} on {100 * result['share valid']:.1f}% valid px")
            for name in others:
                print(f"      {name:12s} {result[f'{name} (our px)']:.4f} on our valid px, "
                      f"{result[f'{name} (all px)']:.4f} on all px; "
                      f"ours / {name} = {result['ours'] / result[f'{name} (our px)']:.2f}")


def print_speed(quick: bool) -> None:
    print("Speed: one OpenCV thread (cv2.setNumThreads(1)); median wall time and median CPU time of this")
    print("  process per call (on a shared machine CPU < wall: other jobs took the core part of the time)")
    timings: dict[tuple[str, int], Timing] = {}
    for size in (128,) if quick else (128, 1024):
        pair = timing_pair(size)
        small = size == 128
        timings[("dense_lk", size)] = median_timing(functools.partial(dense_lk, *pair), 101 if small else 21)
        timings[("iLK", size)] = median_timing(functools.partial(ilk_flow, *pair), 11 if small else 2,
                                               warm_up=small)
        timings[("DIS medium", size)] = median_timing(functools.partial(dis_flow, *pair), 21 if small else 5)
    for (name, size), timing in timings.items():
        print(f"  {name:10s} {size:5d}x{size:<5d} wall {1e3 * timing.wall:9.2f} ms   cpu {1e3 * timing.cpu:9.2f} ms")
    for size in sorted({size for _, size in timings}):
        ours = timings[("dense_lk", size)]
        ilk, dis = timings[("iLK", size)], timings[("DIS medium", size)]
        print(f"  {size}x{size}: iLK / dense_lk = {ilk.wall / ours.wall:.0f}x wall, {ilk.cpu / ours.cpu:.0f}x cpu; "
              f"DIS medium / dense_lk = {dis.wall / ours.wall:.1f}x wall, {dis.cpu / ours.cpu:.1f}x cpu")
    ours_128 = timings[("dense_lk", 128)]
    print(f"  seed paper, 128x128 in < {SEED_PAPER_SECONDS_128} s on a 500 MHz PC: dense_lk takes "
          f"{ours_128.wall / SEED_PAPER_SECONDS_128:.3f} of that ({SEED_PAPER_SECONDS_128 / ours_128.wall:.0f}x "
          f"faster; a different CPU, so a sanity check, not a comparison of methods)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer pairs and sizes (smoke run)")
    args = parser.parse_args()
    cv2.setNumThreads(1)
    print_speed(args.quick)
    print_accuracy(args.quick)


if __name__ == "__main__":
    print(banner("bench_optical_flow"))
    main()
