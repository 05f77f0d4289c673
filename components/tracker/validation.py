"""Input checks of the tracker; each raises ``ValueError`` naming the argument and what is wrong."""

from __future__ import annotations

import math

import cv2
import numpy as np

from components.tracker.patches import GrayImage

BBox = tuple[float, float, float, float]

_CHANNEL_CONVERSIONS = {3: cv2.COLOR_BGR2GRAY, 4: cv2.COLOR_BGRA2GRAY}


def to_gray(name: str, frame: object) -> GrayImage:
    """Check a uint8 frame (gray [H, W] or [H, W, 1], BGR [H, W, 3], BGRA [H, W, 4]) and return it gray."""
    if not isinstance(frame, np.ndarray):
        raise ValueError(f"{name}: expected a numpy array, got {type(frame).__name__}")
    if frame.size == 0:
        raise ValueError(f"{name}: frame is empty (shape {frame.shape})")
    if frame.dtype != np.uint8:
        raise ValueError(f"{name}: expected dtype uint8, got {frame.dtype}")
    if frame.ndim == 2:
        return np.ascontiguousarray(frame)
    if frame.ndim == 3 and frame.shape[2] == 1:
        return np.ascontiguousarray(frame[:, :, 0])
    if frame.ndim == 3 and frame.shape[2] in _CHANNEL_CONVERSIONS:
        return np.asarray(cv2.cvtColor(frame, _CHANNEL_CONVERSIONS[frame.shape[2]]), dtype=np.uint8)
    raise ValueError(f"{name}: expected shape [H, W], [H, W, 1], [H, W, 3] (BGR) or [H, W, 4] (BGRA), "
                     f"got {frame.shape}")


def check_bbox(bbox: object, frame_shape: tuple[int, ...], min_side: float) -> BBox:
    """Check an (x, y, w, h) box that must lie inside a frame of ``frame_shape`` and return it as floats."""
    try:
        values = tuple(float(v) for v in bbox)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as error:
        raise ValueError(f"bbox: expected 4 numbers (x, y, w, h), got {bbox!r}") from error
    if len(values) != 4:
        raise ValueError(f"bbox: expected 4 numbers (x, y, w, h), got {len(values)}: {bbox!r}")
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"bbox: values must be finite, got {values}")
    x, y, w, h = values
    if w <= 0 or h <= 0:
        raise ValueError(f"bbox: width and height must be positive, got w={w:g}, h={h:g}")
    if w < min_side or h < min_side:
        raise ValueError(f"bbox: sides must be >= {min_side:g} px to hold trackable texture, got w={w:g}, h={h:g}")
    rows, cols = frame_shape[:2]
    if x < 0 or y < 0 or x + w > cols or y + h > rows:
        raise ValueError(f"bbox: ({x:g}, {y:g}, {w:g}, {h:g}) is not inside the {cols} x {rows} frame")
    return (x, y, w, h)


def check_shift(predicted_shift: object) -> tuple[float, float]:
    """Check a (dx, dy) motion prior in pixels."""
    try:
        values = tuple(float(v) for v in predicted_shift)  # type: ignore[attr-defined]
    except (TypeError, ValueError) as error:
        raise ValueError(f"predicted_shift: expected (dx, dy) numbers, got {predicted_shift!r}") from error
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"predicted_shift: expected 2 finite numbers (dx, dy), got {predicted_shift!r}")
    return (values[0], values[1])


def check_scale(predicted_scale: object) -> float:
    """Check a size-ratio motion prior (> 0)."""
    try:
        value = float(predicted_scale)  # type: ignore[arg-type]
    except (TypeError, ValueError) as error:
        raise ValueError(f"predicted_scale: expected a number, got {predicted_scale!r}") from error
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"predicted_scale: must be finite and > 0, got {value!r}")
    return value
