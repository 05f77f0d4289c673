"""Tracker settings and track states.

All numbers that shape the tracker's behaviour live in one frozen dataclass so a deployment file can set
them and a test can see them; the defaults suit 320 x 240 to 1024 x 1024 navigation-camera frames.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from enum import Enum


class TrackState(Enum):
    """Where the tracker stands after the last update."""

    TRACKING = "tracking"  # target measured in this frame; the box is a measurement
    OCCLUDED = "occluded"  # target not seen for a few frames; the box is a prediction
    LOST = "lost"  # target gone for too long or out of the image; the box is the last prediction


@dataclass(frozen=True)
class TrackerParams:
    """Settings of `TargetTracker`; sizes are in template-patch pixels unless named ``*_px``."""

    max_template_side: int = 64  # larger boxes are sampled down so the per-frame cost stays flat
    min_box_side_px: float = 8.0  # smaller boxes hold too few pixels for features
    margin_ratio: float = 0.5  # patch margin around the box, as a fraction of the box's longer side
    min_margin: int = 8
    motion_model: str = "affine"  # "affine" follows foreshortening; "similarity" = shift, zoom and roll only
    max_features: int = 80
    feature_quality: float = 0.01  # goodFeaturesToTrack quality level
    feature_min_distance: float = 3.0
    min_features: int = 8  # at init: fewer corners than this means the box has no texture to track
    lk_window: int = 15
    lk_levels: int = 2  # pyramid levels above the base; capture range ~ lk_window * 2**lk_levels / 2
    refine_levels: int = 0  # pyramid levels of the refining passes, which start within a pixel
    lk_iterations: int = 20
    fb_max_error: float = 0.5  # forward-backward round-trip error allowed per point
    ransac_threshold: float = 1.0
    min_inliers: int = 8
    min_inlier_ratio: float = 0.5  # of the points that passed the forward-backward check
    refine_passes: int = 2  # LK alignments per frame; the second starts from the first's result
    max_scale_step: float = 1.5  # largest believable size ratio between two measured frames
    max_rotation_step_deg: float = 30.0
    max_anisotropy: float = 3.0  # largest believable stretch ratio of the template (slant foreshortening)
    track_ncc: float = 0.5  # template correlation needed to keep tracking
    reacquire_ncc: float = 0.7  # stricter correlation needed to re-detect after a miss
    search_radius: int = 16  # re-detection search radius on the first missed frame
    search_growth: int = 8  # added to the radius for every further missed frame
    max_search_radius: int = 96
    search_scale_step: float = 1.15  # re-detection tries scale / step, scale, scale * step
    max_occluded_frames: int = 10  # missed frames before OCCLUDED becomes LOST
    search_whole_frame_when_lost: bool = True
    velocity_smoothing: float = 0.5  # weight of the newest motion in the constant-velocity prediction

    def __post_init__(self) -> None:
        for field in fields(self):
            value = getattr(self, field.name)
            if isinstance(value, bool | str):
                continue
            if not math.isfinite(value) or value < 0:
                raise ValueError(f"TrackerParams.{field.name}: must be finite and >= 0, got {value!r}")
        checks = (
            ("motion_model", self.motion_model in ("affine", "similarity"), 'must be "affine" or "similarity"'),
            ("max_anisotropy", self.max_anisotropy >= 1, "must be >= 1"),
            ("max_template_side", self.max_template_side >= 16, "must be >= 16"),
            ("min_box_side_px", self.min_box_side_px >= 4, "must be >= 4"),
            ("lk_window", self.lk_window >= 5 and self.lk_window % 2 == 1, "must be odd and >= 5"),
            ("min_features", self.min_features >= 3, "must be >= 3 (a similarity needs 2 points + 1)"),
            ("min_inliers", self.min_inliers >= 3, "must be >= 3"),
            ("min_inlier_ratio", 0 < self.min_inlier_ratio <= 1, "must lie in (0, 1]"),
            ("refine_passes", self.refine_passes >= 1, "must be >= 1"),
            ("max_scale_step", self.max_scale_step > 1, "must be > 1"),
            ("track_ncc", -1 <= self.track_ncc <= 1, "must lie in [-1, 1]"),
            ("reacquire_ncc", self.track_ncc <= self.reacquire_ncc <= 1, "must lie in [track_ncc, 1]"),
            ("search_scale_step", self.search_scale_step >= 1, "must be >= 1"),
            ("velocity_smoothing", 0 <= self.velocity_smoothing <= 1, "must lie in [0, 1]"),
        )
        for name, ok, rule in checks:
            if not ok:
                raise ValueError(f"TrackerParams.{name}: {rule}, got {getattr(self, name)!r}")
