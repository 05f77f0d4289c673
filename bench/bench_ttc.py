"""Time to contact from dense Lucas-Kanade flow: accuracy on approaches, alarms under sideways motion.

Approach: a textured wall (real photographs shipped with scikit-image) approached head-on, seen as an
image scaled by k = Z / (Z - V) about the focus of expansion between two frames, so the true time to
contact after the second frame is tau = 1 / (k - 1) frame intervals. Frames are rendered with a Lanczos
warp at 2x and area-averaged back (the interpolation does not leak into the truth). For each photo, tau
and focus position, `estimate_ttc(*dense_lk(prev, curr))` is compared with the truth.

Sideways: the same photographs shifted (pure sideways translation of a far wall), rolled about the
optical axis, and both, plus receding motion: any finite TTC is a false alarm.

The baseline in the same run is the closed-form estimate from the flow's mean divergence over the valid
pixels (tau = 2 / div, what a method without the robust expansion fit would give).

Target (issue #4): TTC within 5 % on an approach, no alarm under pure sideways translation.
Run: ``.venv/bin/python bench/bench_ttc.py``
"""

from __future__ import annotations

import math
import statistics

import cv2
import numpy as np
from numpy.typing import NDArray

from components.optical_flow import dense_lk, divergence, estimate_ttc
from components.optical_flow.synthetic import gray_photo
from fsw.provenance import banner

Image = NDArray[np.float32]
PHOTOS = ("gravel", "brick", "grass", "camera", "moon")
SIZE = 256
TAUS = (8.0, 15.0, 30.0, 60.0)
FOCI = ((127.5, 127.5), (80.0, 170.0), (200.0, 60.0))
SIDEWAYS = ({"shift": (0.5, 0.0)}, {"shift": (2.0, -1.0)}, {"shift": (5.0, 3.0)}, {"shift": (-9.0, 0.0)},
            {"angle_deg": 1.0}, {"angle_deg": -3.0}, {"shift": (3.0, 0.0), "angle_deg": 1.5},
            {"scale": 0.98}, {"scale": 0.95, "shift": (1.0, 1.0)})


def similarity(shift: tuple[float, float] = (0.0, 0.0), angle_deg: float = 0.0, scale: float = 1.0,
               centre: tuple[float, float] = ((SIZE - 1) / 2.0, (SIZE - 1) / 2.0)) -> NDArray[np.float64]:
    """Homography p -> centre + scale R (p - centre) + shift."""
    angle = math.radians(angle_deg)
    rotation = scale * np.array([[math.cos(angle), -math.sin(angle)], [math.sin(angle), math.cos(angle)]])
    homography = np.eye(3)
    homography[:2, :2] = rotation
    homography[:2, 2] = np.asarray(centre) - rotation @ np.asarray(centre) + np.asarray(shift)
    return homography


def warp_pair(image: Image, homography: NDArray[np.float64]) -> tuple[Image, Image]:
    """(prev, curr) with curr(H p) = prev(p), through the same 2x Lanczos / area path."""
    height, width = image.shape
    big = cv2.resize(image, (2 * width, 2 * height), interpolation=cv2.INTER_LANCZOS4)
    to_big = np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
    warped = cv2.warpPerspective(big, to_big @ homography @ np.linalg.inv(to_big), (2 * width, 2 * height),
                                 flags=cv2.INTER_LANCZOS4, borderMode=cv2.BORDER_REFLECT)

    def down(frame: cv2.typing.MatLike) -> Image:
        small = cv2.resize(frame, (width, height), interpolation=cv2.INTER_AREA)
        return np.asarray(np.clip(small, 0.0, 1.0), dtype=np.float32)

    return down(big), down(warped)


def divergence_ttc(flow: NDArray[np.float32], valid: NDArray[np.bool_]) -> float:
    """Baseline: tau = 2 / mean divergence (inf when not expanding)."""
    d = divergence(flow, valid)
    return 2.0 / d if math.isfinite(d) and d > 0 else math.inf


def relative_error(estimate: float, truth: float) -> float:
    return abs(estimate - truth) / truth if math.isfinite(estimate) else math.inf


def main() -> None:
    photos = {name: gray_photo(name, SIZE) for name in PHOTOS}
    print(f"approach: {len(PHOTOS)} photos x {len(TAUS)} tau x {len(FOCI)} foci, {SIZE} px")
    print(f"{'tau (frames)':>12} {'ours median %':>14} {'ours max %':>11} {'divergence max %':>17} {'<=5% share':>11}")
    all_errors: list[float] = []
    for tau in TAUS:
        ours: list[float] = []
        base: list[float] = []
        for image in photos.values():
            for focus in FOCI:
                prev, curr = warp_pair(image, similarity(scale=1.0 + 1.0 / tau, centre=focus))
                flow, valid = dense_lk(prev, curr)
                ours.append(relative_error(estimate_ttc(flow, valid), tau))
                base.append(relative_error(divergence_ttc(flow, valid), tau))
        all_errors += ours
        within = sum(e <= 0.05 for e in ours) / len(ours)
        print(f"{tau:>12.0f} {100 * statistics.median(ours):>14.2f} {100 * max(ours):>11.2f} "
              f"{100 * max(base):>17.2f} {within:>11.0%}")
    print(f"all approaches: worst {100 * max(all_errors):.2f} %, "
          f"{sum(e <= 0.05 for e in all_errors)}/{len(all_errors)} within 5 % (target: all)")

    alarms = 0
    baseline_alarms = 0
    cases = 0
    for image in photos.values():
        for motion in SIDEWAYS:
            prev, curr = warp_pair(image, similarity(**motion))
            flow, valid = dense_lk(prev, curr)
            cases += 1
            alarms += math.isfinite(estimate_ttc(flow, valid))
            baseline_alarms += math.isfinite(divergence_ttc(flow, valid))
    print(f"sideways / roll / receding: {alarms} false alarms in {cases} pairs "
          f"(divergence baseline: {baseline_alarms}); target 0")


if __name__ == "__main__":
    print(banner("bench_ttc"))
    main()
