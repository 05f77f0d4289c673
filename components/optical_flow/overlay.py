"""The seed paper's picture (Figures 1, 4, 5): flow vectors on a grid and object windows over the frame."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np
import numpy.typing as npt

from components.optical_flow.features import ObjectWindow
from components.optical_flow.validation import BoolMask, FlowField, check_flow

Color = tuple[int, int, int]
_VECTOR_COLOR: Color = (0, 255, 0)
_INVALID_COLOR: Color = (0, 0, 255)
_WINDOW_COLOR: Color = (0, 200, 255)


def _as_bgr(image: np.ndarray, shape: tuple[int, int]) -> npt.NDArray[np.uint8]:
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image: expected a numpy array, got {type(image).__name__}")
    if image.shape[:2] != shape or image.ndim not in (2, 3) or (image.ndim == 3 and image.shape[2] != 3):
        raise ValueError(f"image: expected shape {shape} (gray) or {(*shape, 3)} (BGR), got {image.shape}")
    if image.dtype == np.uint8:
        pixels = image
    elif image.dtype in (np.float32, np.float64):
        if not np.isfinite(image).all():
            raise ValueError("image: contains NaN or infinite values")
        pixels = np.asarray(np.clip(np.rint(image * 255.0), 0, 255), np.uint8)
    else:
        raise ValueError(f"image: unsupported dtype {image.dtype}; use uint8 or float in [0, 1]")
    if pixels.ndim == 2:
        return np.asarray(cv2.cvtColor(pixels, cv2.COLOR_GRAY2BGR), np.uint8)
    return pixels.copy()


def _box(window: ObjectWindow | Sequence[float]) -> tuple[int, int, int, int]:
    if isinstance(window, ObjectWindow):
        return window.bbox
    if len(window) != 4:
        raise ValueError(f"windows: each must be an ObjectWindow or (x, y, w, h), got {window!r}")
    x, y, w, h = (round(float(value)) for value in window)
    return x, y, w, h


def draw_flow_overlay(
    image: np.ndarray,
    flow: FlowField,
    valid: BoolMask,
    windows: Sequence[ObjectWindow | Sequence[float]] = (),
    *,
    step: int | None = None,
    scale: float | None = None,
    zoom: int = 1,
    show_invalid: bool = True,
) -> npt.NDArray[np.uint8]:
    """A new uint8 BGR image: ``image`` with flow arrows on a grid and the object ``windows`` boxed.

    ``image``: gray or BGR, uint8 or float in [0, 1], same height and width as ``flow``.
    Arrows (green) start at every ``step`` px (default: ~24 per side) on valid pixels and are drawn
    ``scale`` times their length (default: so the 95th-percentile vector spans 80% of a grid cell);
    invalid grid points are small red dots (``show_invalid``). Windows
    are ObjectWindow or (x, y, w, h) boxes (orange). ``zoom`` enlarges the frame first so small images
    (the seed's 128 x 128) stay legible.
    """
    flow_f, valid_b = check_flow(flow, valid)
    height, width = valid_b.shape
    canvas = _as_bgr(image, (height, width))
    if isinstance(zoom, bool) or not isinstance(zoom, int) or zoom < 1:
        raise ValueError(f"zoom: must be an integer >= 1, got {zoom!r}")
    grid_step = step if step is not None else max(4, min(height, width) // 24)
    if isinstance(grid_step, bool) or not isinstance(grid_step, int) or grid_step < 1:
        raise ValueError(f"step: must be an integer >= 1, got {step!r}")
    if scale is None:
        lengths = np.hypot(flow_f[..., 0], flow_f[..., 1])[valid_b]
        typical = float(np.percentile(lengths, 95)) if lengths.size else 0.0
        scale = 0.8 * grid_step / typical if typical > 1e-6 else 1.0
    if not np.isfinite(scale) or scale <= 0:
        raise ValueError(f"scale: must be a finite number > 0, got {scale!r}")
    boxes = [_box(window) for window in windows]
    if zoom > 1:
        canvas = np.asarray(cv2.resize(canvas, (width * zoom, height * zoom), interpolation=cv2.INTER_NEAREST),
                            np.uint8)

    offset = grid_step // 2
    for y in range(offset, height, grid_step):
        for x in range(offset, width, grid_step):
            start = (int(round((x + 0.5) * zoom - 0.5)), int(round((y + 0.5) * zoom - 0.5)))
            if not valid_b[y, x]:
                if show_invalid:
                    cv2.circle(canvas, start, max(1, zoom // 2), _INVALID_COLOR, -1)
                continue
            dx, dy = flow_f[y, x] * (scale * zoom)
            end = (int(round(start[0] + dx)), int(round(start[1] + dy)))
            cv2.arrowedLine(canvas, start, end, _VECTOR_COLOR, 1, cv2.LINE_AA, tipLength=0.3)
    for x, y, w, h in boxes:
        cv2.rectangle(canvas, (x * zoom, y * zoom), ((x + w) * zoom - 1, (y + h) * zoom - 1), _WINDOW_COLOR,
                      max(1, zoom))
    return canvas
