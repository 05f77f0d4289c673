"""Single-target visual tracker: template alignment by sparse Lucas-Kanade, with re-detection.

Design (chosen for speed and for zero drift):

* `init` cuts one template patch around the box (sampled down to at most ``max_template_side`` pixels)
  and picks Shi-Tomasi corners inside the box.
* Each `update` predicts the template's patch-to-frame warp from a constant-velocity model (or from the
  caller's motion prior), warps the current frame back into template coordinates with it, and tracks the
  template corners into that patch with pyramidal LK, forward-backward checked. A RANSAC fit of the
  matches (affine, or similarity) corrects the warp; a second pass starts from the corrected warp.
  Every frame is aligned against the first frame's template, so errors do not accumulate; the warp
  already undoes the predicted zoom, roll and slant, so LK only sees small residual motion and the cost
  per frame does not grow as the target grows.
* Normalised cross-correlation of the aligned box against the template gives the confidence. When the
  alignment fails or the correlation is low the tracker keeps predicting (OCCLUDED, ok=False), searches
  a growing window with multi-scale template matching, and re-acquires only on a strict correlation.
  After ``max_occluded_frames`` missed frames, or when the target's centre leaves the image, it reports
  LOST and (optionally) searches the whole frame on each update.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from components.frames import wrap_angle
from components.tracker.geometry import (
    Affine,
    PatchGeometry,
    Pose,
    anisotropy,
    compose,
    moved_about_centre,
    patch_geometry,
    pose_warp,
    shifted_origin,
    warp_axes,
    warp_point,
    warp_pose,
)
from components.tracker.params import TrackerParams, TrackState
from components.tracker.patches import (
    GrayImage,
    box_slice,
    correlation,
    match_brightness,
    sample_patch,
    sampling_step,
    search_template,
)
from components.tracker.validation import BBox, check_bbox, check_scale, check_shift, to_gray

Points = npt.NDArray[np.float32]  # [N, 1, 2] as OpenCV's LK wants them


@dataclass(frozen=True)
class _Template:
    """What `init` stores about the target: the patch, its box part, and the corners to track."""

    geometry: PatchGeometry
    patch: GrayImage
    box: GrayImage
    box_mean: float
    box_std: float
    points: Points
    frame_shape: tuple[int, int]


@dataclass(frozen=True)
class _Measurement:
    warp: Affine
    correlation: float


@dataclass(frozen=True)
class _Velocity:
    """Per-frame motion of the target: centre shift (px), log of the size ratio, roll change (rad)."""

    dx: float = 0.0
    dy: float = 0.0
    log_scale: float = 0.0
    dangle: float = 0.0

    @staticmethod
    def between(old: Pose, new: Pose, frames: int) -> _Velocity:
        return _Velocity((new.cx - old.cx) / frames, (new.cy - old.cy) / frames,
                         math.log(new.scale / old.scale) / frames, wrap_angle(new.angle - old.angle) / frames)

    def blended(self, newest: _Velocity, weight: float) -> _Velocity:
        keep = 1.0 - weight
        return _Velocity(keep * self.dx + weight * newest.dx, keep * self.dy + weight * newest.dy,
                         keep * self.log_scale + weight * newest.log_scale,
                         keep * self.dangle + weight * newest.dangle)


class TargetTracker:
    """Follows one target through a frame sequence; OpenCV-style ``init(frame, bbox)`` / ``update(frame)``.

    Boxes are (x, y, w, h) in pixels, axis-aligned in the image: the centre is the tracked centre of the
    first box, w and h are the first box's width and height stretched as the target's own axes stretch
    (zoom, slant). The target's roll is reported separately as `rotation_deg`.
    """

    def __init__(self, params: TrackerParams | None = None) -> None:
        self.params = params if params is not None else TrackerParams()
        self._template: _Template | None = None
        self._warp: Affine = np.eye(2, 3)
        self._last_seen: Affine = self._warp
        self._frames_since_seen = 0
        self._velocity = _Velocity()
        self._state = TrackState.LOST
        self._confidence = 0.0

    @property
    def state(self) -> TrackState:
        """TRACKING, OCCLUDED or LOST after the last update (LOST before `init`)."""
        return self._state

    @property
    def confidence(self) -> float:
        """Template correlation of the last update, in [0, 1]."""
        return self._confidence

    @property
    def scale(self) -> float:
        """Target size relative to the `init` box (square root of the area ratio)."""
        return self._pose().scale

    @property
    def rotation_deg(self) -> float:
        """Target roll since `init`, degrees, clockwise on screen."""
        return math.degrees(self._pose().angle)

    @property
    def frames_since_seen(self) -> int:
        """Updates since the target was last measured (0 while TRACKING)."""
        return self._frames_since_seen

    def init(self, frame: object, bbox: object) -> None:
        """Start tracking the target inside ``bbox`` = (x, y, w, h) of ``frame`` (uint8 gray or BGR)."""
        gray = to_gray("frame", frame)
        x, y, w, h = check_bbox(bbox, gray.shape, self.params.min_box_side_px)
        p = self.params
        geometry = patch_geometry(w, h, p.max_template_side, p.margin_ratio, p.min_margin)
        warp = pose_warp(Pose(x + w / 2.0, y + h / 2.0, 1.0, 0.0), geometry.sampling, geometry.centre)
        patch = sample_patch(gray, warp, geometry.size)
        box = np.ascontiguousarray(box_slice(patch, geometry))
        points = self._corners(patch, geometry)
        if len(points) < p.min_features:
            raise ValueError(f"bbox: the box holds {len(points)} trackable corners, fewer than "
                             f"min_features={p.min_features}; pick a textured target")
        mean, std = cv2.meanStdDev(box)
        self._template = _Template(geometry, patch, box, float(mean[0, 0]), float(std[0, 0]), points,
                                   (gray.shape[0], gray.shape[1]))
        self._warp = warp
        self._last_seen = warp
        self._frames_since_seen = 0
        self._velocity = _Velocity()
        self._state = TrackState.TRACKING
        self._confidence = 1.0

    def update(self, frame: object, predicted_shift: object = None,
               predicted_scale: object = None) -> tuple[bool, BBox]:
        """Find the target in ``frame``; returns (ok, bbox), ok=False when it is not seen in this frame.

        ``predicted_shift`` (dx, dy) px and ``predicted_scale`` (size ratio) forecast the target's motion
        since the previous frame (e.g. from the rover's own motion); without them the tracker extrapolates
        its recent motion. When ok is False the box is the prediction (OCCLUDED) or the last one (LOST).
        """
        template = self._require_template()
        gray = to_gray("frame", frame)
        if gray.shape != template.frame_shape:
            raise ValueError(f"frame: shape {gray.shape} differs from the init frame's {template.frame_shape}")
        shift = check_shift(predicted_shift) if predicted_shift is not None else None
        ratio = check_scale(predicted_scale) if predicted_scale is not None else None
        predicted = self._predict(template, shift, ratio)
        if self._state is TrackState.LOST:
            found = self._search_whole_frame(gray, template) if self.params.search_whole_frame_when_lost else None
        else:
            found = self._measure_or_search(gray, template, predicted)
        if found is not None and self._inside(found.warp, template):
            self._accept(found, template)
        else:
            self._miss(predicted, template)
        return self._state is TrackState.TRACKING, self._bbox(template)

    def _require_template(self) -> _Template:
        if self._template is None:
            raise ValueError("update: called before init(frame, bbox)")
        return self._template

    def _pose(self) -> Pose:
        if self._template is None:
            return Pose(0.0, 0.0, 1.0, 0.0)
        geometry = self._template.geometry
        return warp_pose(self._warp, geometry.sampling, geometry.centre)

    def _corners(self, patch: GrayImage, geometry: PatchGeometry) -> Points:
        p = self.params
        mask = np.zeros_like(patch)
        u0, v0 = geometry.box_origin
        bw, bh = geometry.box_size
        mask[v0:v0 + bh, u0:u0 + bw] = 255
        corners = cv2.goodFeaturesToTrack(patch, maxCorners=p.max_features, qualityLevel=p.feature_quality,
                                          minDistance=p.feature_min_distance, mask=mask, blockSize=3)
        if corners is None:
            return np.zeros((0, 1, 2), dtype=np.float32)
        return np.ascontiguousarray(corners, dtype=np.float32).reshape(-1, 1, 2)

    def _predict(self, template: _Template, shift: tuple[float, float] | None, ratio: float | None) -> Affine:
        v = self._velocity
        dx, dy = shift if shift is not None else (v.dx, v.dy)
        scale_ratio = ratio if ratio is not None else math.exp(v.log_scale)
        return moved_about_centre(self._warp, template.geometry.centre, dx, dy, scale_ratio, v.dangle)

    def _measure_or_search(self, gray: GrayImage, template: _Template, predicted: Affine) -> _Measurement | None:
        """Align at the prediction; if that fails, re-detect in a window that grows while the target is missed."""
        p = self.params
        measured = self._measure(gray, template, predicted)
        if measured is not None and measured.correlation >= p.track_ncc:
            return measured
        radius = min(p.max_search_radius, p.search_radius + p.search_growth * self._frames_since_seen)
        bw, bh = template.geometry.box_size
        centre = warp_point(predicted, *template.geometry.centre)
        return self._redetect(gray, template, centre, (bw + 2 * radius, bh + 2 * radius), predicted)

    def _search_whole_frame(self, gray: GrayImage, template: _Template) -> _Measurement | None:
        """Re-detection over the whole image, with the last known zoom, roll and slant."""
        rows, cols = gray.shape
        to_patch = np.linalg.inv(self._warp[:, :2])
        corners = np.array([[-cols, -rows], [cols, -rows], [-cols, rows], [cols, rows]], dtype=np.float64) / 2.0
        span = np.abs(corners @ to_patch.T).max(axis=0) * 2.0
        bw, bh = template.geometry.box_size
        region = (math.ceil(span[0]) + bw, math.ceil(span[1]) + bh)
        return self._redetect(gray, template, ((cols - 1) / 2.0, (rows - 1) / 2.0), region, self._warp)

    def _redetect(self, gray: GrayImage, template: _Template, centre: tuple[float, float],
                  region: tuple[int, int], warp: Affine) -> _Measurement | None:
        p = self.params
        factors = (1.0 / p.search_scale_step, 1.0, p.search_scale_step)
        hit = search_template(gray, template.box, template.geometry, centre, warp[:, :2], region, factors)
        self._confidence = max(0.0, hit.score) if hit is not None else 0.0
        if hit is None or hit.score < p.reacquire_ncc:
            return None
        measured = self._measure(gray, template, hit.warp)
        if measured is None or measured.correlation < p.reacquire_ncc:
            return None
        return measured

    def _measure(self, gray: GrayImage, template: _Template, start: Affine) -> _Measurement | None:
        """Refine ``start`` by LK alignment; None when the alignment fails or the motion is implausible."""
        warp: Affine | None = None
        for attempt in range(self.params.refine_passes):
            refining = attempt > 0
            refined = self._align(gray, template, warp if warp is not None else start, refining)
            if refined is None:
                break
            warp = refined
        if warp is None or not self._plausible(warp, template):
            return None
        geometry = template.geometry
        box_warp = shifted_origin(warp, float(geometry.box_origin[0]), float(geometry.box_origin[1]))
        box = sample_patch(gray, box_warp, geometry.box_size)
        return _Measurement(warp, correlation(box, template.box))

    def _align(self, gray: GrayImage, template: _Template, warp: Affine, refining: bool) -> Affine | None:
        """One LK pass: track template corners into the frame warped by ``warp``; fit the residual motion.

        Matches must survive a forward-backward check. The first pass uses the full pyramid and fits a
        similarity. Refining passes start from a warp already within a pixel or so, so they track on the
        base level only and fit the full affine when the motion model is "affine" (the two extra degrees
        of freedom are only trusted once the similarity has brought the warp close).
        """
        p = self.params
        geometry = template.geometry
        points = self._visible_points(template, warp, gray.shape)
        if len(points) < p.min_inliers:
            return None
        patch = match_brightness(sample_patch(gray, warp, geometry.size), template.box_mean, template.box_std,
                                 geometry)
        window = (p.lk_window, p.lk_window)
        criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, p.lk_iterations, 0.01)
        levels = p.refine_levels if refining else p.lk_levels
        forward, status_f, _ = cv2.calcOpticalFlowPyrLK(template.patch, patch, points, None, winSize=window,
                                                        maxLevel=levels, criteria=criteria)
        backward, status_b, _ = cv2.calcOpticalFlowPyrLK(patch, template.patch, forward, None, winSize=window,
                                                         maxLevel=levels, criteria=criteria)
        round_trip = np.linalg.norm((backward - points).reshape(-1, 2), axis=1)
        good = (status_f.ravel() == 1) & (status_b.ravel() == 1) & (round_trip < p.fb_max_error)
        count = int(good.sum())
        if count < p.min_inliers:
            return None
        fit = cv2.estimateAffine2D if refining and p.motion_model == "affine" else cv2.estimateAffinePartial2D
        correction, inliers = fit(points[good], forward[good], method=cv2.RANSAC,
                                  ransacReprojThreshold=p.ransac_threshold, maxIters=500, confidence=0.995,
                                  refineIters=10)
        if correction is None or inliers is None:
            return None
        kept = int(inliers.sum())
        if kept < p.min_inliers or kept < p.min_inlier_ratio * count:
            return None
        return compose(warp, np.asarray(correction, dtype=np.float64))

    def _visible_points(self, template: _Template, warp: Affine, shape: tuple[int, ...]) -> Points:
        """Template corners whose LK window lands fully inside the frame under ``warp``."""
        flat = template.points.reshape(-1, 2).astype(np.float64)
        in_frame = flat @ warp[:, :2].T + warp[:, 2]
        margin = sampling_step(warp) * (self.params.lk_window // 2 + 1)
        rows, cols = shape[:2]
        keep = ((in_frame[:, 0] >= margin) & (in_frame[:, 0] <= cols - 1 - margin)
                & (in_frame[:, 1] >= margin) & (in_frame[:, 1] <= rows - 1 - margin))
        return np.ascontiguousarray(template.points[keep])

    def _plausible(self, warp: Affine, template: _Template) -> bool:
        """Reject fits whose zoom, roll or stretch since the last sighting exceeds what the scene can do."""
        p = self.params
        geometry = template.geometry
        gap = self._frames_since_seen + 1
        new = warp_pose(warp, geometry.sampling, geometry.centre)
        old = warp_pose(self._last_seen, geometry.sampling, geometry.centre)
        log_ratio = abs(math.log(new.scale / old.scale))
        turn = abs(wrap_angle(new.angle - old.angle))
        return (log_ratio <= gap * math.log(p.max_scale_step)
                and turn <= gap * math.radians(p.max_rotation_step_deg)
                and float(np.linalg.det(warp[:, :2])) > 0.0
                and anisotropy(warp) <= p.max_anisotropy)

    def _inside(self, warp: Affine, template: _Template) -> bool:
        rows, cols = template.frame_shape
        cx, cy = warp_point(warp, *template.geometry.centre)
        return 0.0 <= cx <= cols and 0.0 <= cy <= rows

    def _accept(self, measured: _Measurement, template: _Template) -> None:
        geometry = template.geometry
        if self._state is TrackState.LOST:
            self._velocity = _Velocity()
        else:
            newest = _Velocity.between(warp_pose(self._last_seen, geometry.sampling, geometry.centre),
                                       warp_pose(measured.warp, geometry.sampling, geometry.centre),
                                       self._frames_since_seen + 1)
            self._velocity = self._velocity.blended(newest, self.params.velocity_smoothing)
        self._warp = measured.warp
        self._last_seen = measured.warp
        self._frames_since_seen = 0
        self._state = TrackState.TRACKING
        self._confidence = min(1.0, max(0.0, measured.correlation))

    def _miss(self, predicted: Affine, template: _Template) -> None:
        self._frames_since_seen += 1
        if self._state is TrackState.LOST:
            return
        self._warp = predicted
        if not self._inside(predicted, template) or self._frames_since_seen > self.params.max_occluded_frames:
            self._state = TrackState.LOST
            self._velocity = _Velocity()
        else:
            self._state = TrackState.OCCLUDED

    def _bbox(self, template: _Template) -> BBox:
        geometry = template.geometry
        cx, cy = warp_point(self._warp, *geometry.centre)
        stretch_x, stretch_y = warp_axes(self._warp, geometry.sampling)
        w, h = geometry.box_wh_px[0] * stretch_x, geometry.box_wh_px[1] * stretch_y
        return (cx - w / 2.0, cy - h / 2.0, w, h)
