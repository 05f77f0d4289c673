"""Warp maths of the tracker: the template patch layout and the patch-to-frame affine map.

The tracker keeps one template patch cut from the first frame. Its state is the 2 x 3 affine matrix that
maps template-patch pixel coordinates (u, v) to frame pixel coordinates (x, y). Everything the caller sees
(centre, size, scale, roll) is read off that matrix. A full affine (not only a similarity) lets the
template follow the foreshortening of a ground target seen at a changing slant. Rotation uses image axes
(x right, y down), so a positive angle turns the target clockwise on screen.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

Affine = npt.NDArray[np.float64]  # 2 x 3, maps (u, v, 1) to (x, y)
Linear = npt.NDArray[np.float64]  # 2 x 2


@dataclass(frozen=True)
class Pose:
    """A similarity placement: centre in pixels, size relative to a reference, roll in radians."""

    cx: float
    cy: float
    scale: float
    angle: float


@dataclass(frozen=True)
class PatchGeometry:
    """How the template patch relates to the target box of the first frame.

    ``sampling`` is template pixels per frame pixel at scale 1 (at most 1: large boxes are sampled down);
    ``size`` is the patch's (width, height); ``box_size``/``box_origin`` the box's (width, height) and
    top-left pixel inside the patch; ``box_wh_px`` the box's size in first-frame pixels.
    """

    sampling: float
    size: tuple[int, int]
    box_size: tuple[int, int]
    box_origin: tuple[int, int]
    box_wh_px: tuple[float, float]

    @property
    def centre(self) -> tuple[float, float]:
        """The box centre in patch coordinates (pixel centres at integers)."""
        return ((self.size[0] - 1) / 2.0, (self.size[1] - 1) / 2.0)


def patch_geometry(box_w: float, box_h: float, max_side: int, margin_ratio: float, min_margin: int) -> PatchGeometry:
    """Lay out the template patch for a box of ``box_w`` x ``box_h`` frame pixels.

    The box keeps its centre at the patch centre; patch and box widths share parity so the box slice is
    centred exactly.
    """
    sampling = min(1.0, max_side / max(box_w, box_h))
    inner_w = max(3, round(box_w * sampling))
    inner_h = max(3, round(box_h * sampling))
    margin = max(min_margin, math.ceil(margin_ratio * max(inner_w, inner_h)))
    return PatchGeometry(
        sampling=sampling,
        size=(inner_w + 2 * margin, inner_h + 2 * margin),
        box_size=(inner_w, inner_h),
        box_origin=(margin, margin),
        box_wh_px=(box_w, box_h),
    )


def rotation_scale(gain: float, angle: float) -> Linear:
    """``gain`` times the rotation by ``angle`` (image axes)."""
    c, s = gain * math.cos(angle), gain * math.sin(angle)
    return np.array([[c, -s], [s, c]], dtype=np.float64)


def centred_warp(centre: tuple[float, float], linear: Linear, patch_centre: tuple[float, float]) -> Affine:
    """The affine p = centre + linear @ (u - patch_centre)."""
    shift = np.asarray(centre, dtype=np.float64) - linear @ np.asarray(patch_centre, dtype=np.float64)
    return np.column_stack([linear, shift])


def pose_warp(pose: Pose, sampling: float, patch_centre: tuple[float, float]) -> Affine:
    """Patch-to-frame map of a template placed at a similarity ``pose``."""
    return centred_warp((pose.cx, pose.cy), rotation_scale(pose.scale / sampling, pose.angle), patch_centre)


def compose(outer: Affine, inner: Affine) -> Affine:
    """The affine ``outer ∘ inner``: apply ``inner`` first."""
    linear = outer[:, :2] @ inner[:, :2]
    shift = outer[:, :2] @ inner[:, 2] + outer[:, 2]
    return np.column_stack([linear, shift])


def shifted_origin(affine: Affine, du: float, dv: float) -> Affine:
    """The same warp read from a sub-patch whose (0, 0) sits at (du, dv) of the original patch."""
    return compose(affine, np.array([[1.0, 0.0, du], [0.0, 1.0, dv]]))


def warp_point(affine: Affine, u: float, v: float) -> tuple[float, float]:
    """Where patch point (u, v) lands in the frame."""
    return (float(affine[0, 0] * u + affine[0, 1] * v + affine[0, 2]),
            float(affine[1, 0] * u + affine[1, 1] * v + affine[1, 2]))


def warp_pose(affine: Affine, sampling: float, patch_centre: tuple[float, float]) -> Pose:
    """Centre, isotropic scale (sqrt of the area ratio) and roll of a warp.

    The roll is that of the rotation nearest to the linear part (its polar decomposition), which is
    exact for a zoom, roll and slant and, unlike the angle of one axis, is not pulled by shear.
    """
    cx, cy = warp_point(affine, *patch_centre)
    linear = affine[:, :2]
    scale = math.sqrt(abs(float(np.linalg.det(linear)))) * sampling
    angle = math.atan2(linear[1, 0] - linear[0, 1], linear[0, 0] + linear[1, 1])
    return Pose(cx, cy, scale, angle)


def warp_axes(affine: Affine, sampling: float) -> tuple[float, float]:
    """Stretch of the template's x and y axes relative to the first frame (box width and height ratios)."""
    return (float(np.hypot(affine[0, 0], affine[1, 0])) * sampling,
            float(np.hypot(affine[0, 1], affine[1, 1])) * sampling)


def anisotropy(affine: Affine) -> float:
    """Ratio of the larger to the smaller singular value of the warp's linear part (1 for a similarity)."""
    singular = np.linalg.svd(affine[:, :2], compute_uv=False)
    return float(singular[0] / max(singular[1], 1e-12))


def moved_about_centre(affine: Affine, patch_centre: tuple[float, float], dx: float, dy: float,
                       scale_ratio: float, dangle: float) -> Affine:
    """``affine`` followed by a shift of its centre and a zoom/roll about that centre (one frame's motion)."""
    cx, cy = warp_point(affine, *patch_centre)
    step = centred_warp((cx + dx, cy + dy), rotation_scale(scale_ratio, dangle), (cx, cy))
    return compose(step, affine)
