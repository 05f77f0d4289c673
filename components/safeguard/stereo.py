"""Dense disparity of a rectified stereo pair with OpenCV's semi-global block matching (StereoSGBM).

OpenCV leaves the leftmost `num_disparities` columns of the left image without a match, a quarter of a
256-pixel image; both images are padded on the left by that many black columns first, so every real
column is searched over the full range, and the padding is cropped off again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import NDArray

_MODES = {"sgbm": cv2.StereoSGBM_MODE_SGBM, "3way": cv2.StereoSGBM_MODE_SGBM_3WAY,
          "hh": cv2.StereoSGBM_MODE_HH, "hh4": cv2.StereoSGBM_MODE_HH4}


@dataclass(frozen=True)
class SgbmSettings:
    """StereoSGBM settings; P1 and P2 are given per pixel of the block (scaled by block_size^2).

    The default is the full eight-direction mode ("hh") with 7x7 blocks: on the simulator's noisy
    256x256 NavCam frames it flags 1-4 % of clear ground cells out to 5 m where the faster five-direction
    "3way" flags 13-36 % (its sub-pixel disparities lock to whole pixels), at about twice the cost."""

    num_disparities: int = 48
    block_size: int = 7
    p1_per_pixel: int = 8
    p2_per_pixel: int = 32
    uniqueness_ratio: int = 10
    speckle_window: int = 50
    speckle_range: int = 2
    max_lr_diff: int = 1
    mode: str = "hh"

    def __post_init__(self) -> None:
        if self.num_disparities < 16 or self.num_disparities % 16:
            raise ValueError(f"SgbmSettings.num_disparities must be a multiple of 16 >= 16, got "
                             f"{self.num_disparities}")
        if self.block_size < 1 or self.block_size % 2 == 0:
            raise ValueError(f"SgbmSettings.block_size must be odd and >= 1, got {self.block_size}")
        if not 0 < self.p1_per_pixel < self.p2_per_pixel:
            raise ValueError(f"SgbmSettings: need 0 < p1_per_pixel < p2_per_pixel, got {self.p1_per_pixel}, "
                             f"{self.p2_per_pixel}")
        if self.mode not in _MODES:
            raise ValueError(f"SgbmSettings.mode must be one of {sorted(_MODES)}, got {self.mode!r}")


class StereoMatcher:
    """Computes left-image disparities (pixels, float32; NaN where no match was found)."""

    def __init__(self, settings: SgbmSettings | None = None) -> None:
        self.settings = settings or SgbmSettings()
        s = self.settings
        area = s.block_size * s.block_size
        self._sgbm = cv2.StereoSGBM.create(
            minDisparity=0, numDisparities=s.num_disparities, blockSize=s.block_size,
            P1=s.p1_per_pixel * area, P2=s.p2_per_pixel * area, disp12MaxDiff=s.max_lr_diff,
            uniquenessRatio=s.uniqueness_ratio, speckleWindowSize=s.speckle_window,
            speckleRange=s.speckle_range, mode=_MODES[s.mode])

    def disparity(self, left: np.ndarray, right: np.ndarray) -> NDArray[np.float32]:
        """Disparity d = u_left - u_right of every left pixel, for mono8 images of equal size."""
        for name, image in (("left", left), ("right", right)):
            if not isinstance(image, np.ndarray) or image.ndim != 2 or image.dtype != np.uint8:
                shape = getattr(image, "shape", None)
                dtype = getattr(image, "dtype", None)
                raise ValueError(f"StereoMatcher.disparity: {name} image must be a 2-D uint8 array, got "
                                 f"shape {shape} dtype {dtype}")
        if left.shape != right.shape:
            raise ValueError(f"StereoMatcher.disparity: left {left.shape} and right {right.shape} differ in size")
        if min(left.shape) < self.settings.block_size:
            raise ValueError(f"StereoMatcher.disparity: image {left.shape} smaller than the block")
        pad = self.settings.num_disparities
        padded_left = cv2.copyMakeBorder(left, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        padded_right = cv2.copyMakeBorder(right, 0, 0, pad, 0, cv2.BORDER_CONSTANT, value=0)
        raw = self._sgbm.compute(padded_left, padded_right)[:, pad:]
        disparity = raw.astype(np.float32) / 16.0
        disparity[raw <= 0] = np.nan
        return disparity


def downscale_to(image: np.ndarray, max_width: int) -> tuple[np.ndarray, float]:
    """The image shrunk (area interpolation) so its width is at most `max_width`, and the scale used."""
    if max_width < 16:
        raise ValueError(f"downscale_to: max_width must be >= 16, got {max_width}")
    width = image.shape[1]
    if width <= max_width:
        return image, 1.0
    scale = max_width / width
    height = max(1, int(round(image.shape[0] * scale)))
    small = cv2.resize(image, (max_width, height), interpolation=cv2.INTER_AREA)
    return small, scale


def baseline_from_projection(P: list[float], fx: float) -> float:
    """Stereo baseline (m) from the right camera's projection matrix: P[3] = -fx * baseline (ROS)."""
    if len(P) != 12:
        raise ValueError(f"baseline_from_projection: P must have 12 entries, got {len(P)}")
    baseline = -float(P[3]) / fx
    if not (math.isfinite(baseline) and baseline > 0):
        raise ValueError(f"baseline_from_projection: P[3] = {P[3]} gives no positive baseline (fx {fx})")
    return baseline
