"""Approach sequences with exactly known target boxes, for the tracker's tests and benchmark.

A photograph is warped into each frame by a known similarity (pan, roll, zoom), so the target's true box
follows from the transform: its centre is where the photo's target point lands, its size the photo-pixel
box times the zoom. Gaussian noise and camera shake come from a caller-supplied generator.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from components.tracker.geometry import Pose

Frames = npt.NDArray[np.uint8]
Boxes = npt.NDArray[np.float64]


@dataclass(frozen=True)
class Sequence:
    """Rendered frames [N, H, W] or [N, H, W, 3] and their true boxes [N, 4] as (x, y, w, h)."""

    frames: Frames
    boxes: Boxes


def approach_poses(n_frames: int, frame_size: tuple[int, int], rng: np.random.Generator, *,
                   start_scale: float = 0.75, zoom: float = 2.0, roll_deg: float = 15.0,
                   pan_px: tuple[float, float] = (60.0, 35.0), shake_px: float = 1.0) -> list[Pose]:
    """Target poses of an approach: zoom grows to ``zoom`` x, roll swings to +-``roll_deg``, the view pans.

    The centre starts at the frame centre (width/2, height/2) and follows a smooth path of amplitude
    ``pan_px``, plus Gaussian camera shake of ``shake_px`` from the second frame on (so a constant-velocity
    predictor is never exact while the first box stays on whole pixels for trackers that need them).
    """
    if n_frames < 2:
        raise ValueError(f"n_frames: need at least 2, got {n_frames}")
    width, height = frame_size
    poses = []
    for k in range(n_frames):
        t = k / (n_frames - 1)
        shake = rng.normal(0.0, shake_px, size=2) if shake_px > 0 and k > 0 else np.zeros(2)
        cx = width / 2.0 + pan_px[0] * math.sin(2.0 * math.pi * t) + float(shake[0])
        cy = height / 2.0 + pan_px[1] * (math.sin(math.pi * t + 0.5) - math.sin(0.5)) + float(shake[1])
        angle = math.radians(roll_deg) * math.sin(1.5 * math.pi * t)
        poses.append(Pose(cx, cy, start_scale * zoom**t, angle))
    return poses


def render_sequence(photo: npt.NDArray[np.uint8], target_xy: tuple[float, float], box_wh: tuple[float, float],
                    poses: list[Pose], frame_size: tuple[int, int], noise_sigma: float,
                    rng: np.random.Generator, *, squash: list[float] | None = None,
                    exposure: list[float] | None = None) -> Sequence:
    """Warp ``photo`` so its point ``target_xy`` lands at each pose; the box is ``box_wh`` photo px x scale.

    ``pose.scale`` is frame pixels per photo pixel; the photo is blurred before any down-sampling so the
    frames do not alias. Outside the photo the image is mirrored. Optional per-frame effects outside the
    similarity model: ``squash`` shrinks the photo vertically about the target (the foreshortening of
    ground seen at a changing slant; the box height follows it) and ``exposure`` multiplies brightness.
    """
    frames = []
    boxes = np.zeros((len(poses), 4), dtype=np.float64)
    for k, pose in enumerate(poses):
        source = photo
        if pose.scale < 1.0:
            source = np.asarray(cv2.GaussianBlur(photo, (0, 0), 0.5 * math.sqrt(1.0 / pose.scale**2 - 1.0)),
                                dtype=np.uint8)
        slant = squash[k] if squash is not None else 1.0
        cos_a, sin_a = pose.scale * math.cos(pose.angle), pose.scale * math.sin(pose.angle)
        linear = np.array([[cos_a, -sin_a * slant], [sin_a, cos_a * slant]])
        target = np.array(target_xy, dtype=np.float64)
        warp = np.column_stack([linear, np.array([pose.cx, pose.cy]) - linear @ target])
        frame = np.asarray(cv2.warpAffine(source, warp, frame_size, flags=cv2.INTER_LINEAR,
                                          borderMode=cv2.BORDER_REFLECT101), dtype=np.float32)
        if exposure is not None:
            frame *= np.float32(exposure[k])
        if noise_sigma > 0:
            frame += rng.normal(0.0, noise_sigma, size=frame.shape).astype(np.float32)
        frames.append(np.clip(np.rint(frame), 0, 255).astype(np.uint8))
        w, h = box_wh[0] * pose.scale, box_wh[1] * pose.scale * slant
        boxes[k] = (pose.cx - w / 2.0, pose.cy - h / 2.0, w, h)
    return Sequence(np.stack(frames), boxes)


def cover_box(frame: npt.NDArray[np.uint8], box: tuple[float, float, float, float], patch: npt.NDArray[np.uint8],
              grow: float = 1.3) -> npt.NDArray[np.uint8]:
    """A copy of ``frame`` with ``box`` (grown by ``grow`` about its centre) hidden under ``patch``.

    ``patch`` is resized to the covered area; it plays an occluding rock or the rover's own arm.
    """
    x, y, w, h = box
    cx, cy = x + w / 2.0, y + h / 2.0
    rows, cols = frame.shape[:2]
    x0, x1 = max(0, round(cx - grow * w / 2)), min(cols, round(cx + grow * w / 2))
    y0, y1 = max(0, round(cy - grow * h / 2)), min(rows, round(cy + grow * h / 2))
    covered = frame.copy()
    if x1 > x0 and y1 > y0:
        covered[y0:y1, x0:x1] = cv2.resize(patch, (x1 - x0, y1 - y0), interpolation=cv2.INTER_AREA)
    return covered


def centre_errors(estimated: Boxes, truth: Boxes) -> npt.NDArray[np.float64]:
    """Per-frame distance (px) between the centres of two box lists [N, 4]."""
    est = np.asarray(estimated, dtype=np.float64)
    tru = np.asarray(truth, dtype=np.float64)
    d = (est[:, :2] + est[:, 2:] / 2.0) - (tru[:, :2] + tru[:, 2:] / 2.0)
    return np.asarray(np.hypot(d[:, 0], d[:, 1]), dtype=np.float64)
