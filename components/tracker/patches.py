"""Image pieces of the tracker: sampling a warped patch, correlation, and template search.

Sampling reads only the frame region the patch covers and blurs it first when the patch samples the frame
more coarsely than one pixel per pixel (a zoomed-in target), so the patch matches the template's
resolution instead of aliasing; this keeps the per-frame cost independent of the target's size.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from components.tracker.geometry import Affine, Linear, PatchGeometry, centred_warp, warp_point

GrayImage = npt.NDArray[np.uint8]

_BLUR_FROM_STEP = 1.15  # below this sampling step aliasing is negligible and blurring only loses detail


def sampling_step(affine: Affine) -> float:
    """Frame pixels per patch pixel of a similarity warp."""
    return math.sqrt(abs(float(np.linalg.det(affine[:, :2]))))


def sample_patch(frame: GrayImage, affine: Affine, size: tuple[int, int]) -> GrayImage:
    """The ``size`` = (width, height) patch whose pixel (u, v) shows frame point ``affine @ (u, v, 1)``.

    Pixels that fall outside the frame are 0.
    """
    width, height = size
    step = sampling_step(affine)
    sigma = 0.5 * math.sqrt(step * step - 1.0) if step > _BLUR_FROM_STEP else 0.0
    corners = np.array([[0.0, 0.0, 1.0], [width - 1, 0.0, 1.0], [0.0, height - 1, 1.0],
                        [width - 1, height - 1, 1.0]])
    frame_corners = corners @ affine.T
    pad = 2 + math.ceil(3.0 * sigma)
    rows, cols = frame.shape
    x0 = max(0, math.floor(frame_corners[:, 0].min()) - pad)
    y0 = max(0, math.floor(frame_corners[:, 1].min()) - pad)
    x1 = min(cols, math.ceil(frame_corners[:, 0].max()) + pad + 1)
    y1 = min(rows, math.ceil(frame_corners[:, 1].max()) + pad + 1)
    if x1 <= x0 or y1 <= y0:
        return np.zeros((height, width), dtype=np.uint8)
    roi = frame[y0:y1, x0:x1]
    if sigma > 0.0:
        roi = np.asarray(cv2.GaussianBlur(roi, (0, 0), sigma), dtype=np.uint8)
    local = affine.copy()
    local[0, 2] -= x0
    local[1, 2] -= y0
    patch = cv2.warpAffine(roi, local, (width, height), flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                           borderMode=cv2.BORDER_CONSTANT, borderValue=0)
    return np.asarray(patch, dtype=np.uint8)


def box_slice(image: GrayImage, geometry: PatchGeometry) -> GrayImage:
    """The box part of a full template-sized patch."""
    u0, v0 = geometry.box_origin
    bw, bh = geometry.box_size
    return image[v0:v0 + bh, u0:u0 + bw]


def correlation(a: GrayImage, b: GrayImage) -> float:
    """Normalised cross-correlation of two equal-size images, in [-1, 1] (0 when either is flat)."""
    score = cv2.matchTemplate(a, b, cv2.TM_CCOEFF_NORMED)
    return float(score[0, 0])


def match_brightness(patch: GrayImage, reference_mean: float, reference_std: float,
                     geometry: PatchGeometry) -> GrayImage:
    """``patch`` with gain and offset set so its box part has the template box's mean and spread.

    Lucas-Kanade assumes constant brightness; this absorbs exposure changes between frames.
    """
    mean, std = cv2.meanStdDev(box_slice(patch, geometry))
    spread = float(std[0, 0])
    if spread < 1.0:
        return patch
    gain = reference_std / spread
    offset = reference_mean - gain * float(mean[0, 0])
    return np.asarray(cv2.addWeighted(patch, gain, patch, 0.0, offset), dtype=np.uint8)


@dataclass(frozen=True)
class SearchHit:
    """Best template match of a search: its correlation and the patch-to-frame warp it implies."""

    score: float
    warp: Affine


def search_template(frame: GrayImage, template_box: GrayImage, geometry: PatchGeometry, centre: tuple[float, float],
                    linear: Linear, region_size: tuple[int, int], scale_factors: tuple[float, ...]) -> SearchHit | None:
    """Slide the template box over a frame region warped to template resolution, at several scales.

    The region is ``region_size`` = (width, height) template pixels centred on ``centre`` (frame pixels)
    and warped by ``linear`` (the current patch-to-frame linear part) times each of ``scale_factors``.
    """
    box_w, box_h = geometry.box_size
    width, height = max(box_w, region_size[0]), max(box_h, region_size[1])
    region_centre = ((width - 1) / 2.0, (height - 1) / 2.0)
    best: SearchHit | None = None
    for factor in scale_factors:
        warp = centred_warp(centre, factor * linear, region_centre)
        region = sample_patch(frame, warp, (width, height))
        scores = np.asarray(cv2.matchTemplate(region, template_box, cv2.TM_CCOEFF_NORMED), dtype=np.float32)
        _, peak, _, (px, py) = cv2.minMaxLoc(scores)
        if best is not None and peak <= best.score:
            continue
        du, dv = _subpixel_peak(scores, px, py)
        found = warp_point(warp, px + du + (box_w - 1) / 2.0, py + dv + (box_h - 1) / 2.0)
        best = SearchHit(score=float(peak), warp=centred_warp(found, factor * linear, geometry.centre))
    return best


def _subpixel_peak(scores: npt.NDArray[np.float32], px: int, py: int) -> tuple[float, float]:
    """Parabola-fit offset of a correlation peak from its integer location (0 at the map's edge)."""

    def offset(minus: float, centre: float, plus: float) -> float:
        curvature = minus - 2.0 * centre + plus
        return 0.0 if curvature >= 0.0 else float(np.clip(0.5 * (minus - plus) / curvature, -0.5, 0.5))

    rows, cols = scores.shape
    du = offset(scores[py, px - 1], scores[py, px], scores[py, px + 1]) if 0 < px < cols - 1 else 0.0
    dv = offset(scores[py - 1, px], scores[py, px], scores[py + 1, px]) if 0 < py < rows - 1 else 0.0
    return du, dv
