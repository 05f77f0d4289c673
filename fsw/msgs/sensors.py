"""Sensor messages that cross the bus from (simulated) hardware to the flight software."""

from __future__ import annotations

from typing import ClassVar

import msgspec
import numpy as np

from fsw.messages import Message
from fsw.msgs.foxglove import Time


class Image(Message, frozen=True, kw_only=True):
    """A camera frame. Recorded as foxglove.RawImage (protobuf) so Foxglove's Image panel shows it.

    `data` is [height, width] uint8 (`mono8`) or [height, width, 3] (`rgb8`/`bgr8`); `camera` names the
    camera (`navcam_left`, ...); `exposure_s` and `frame_index` help detect frozen or black frames.
    """

    foxglove_schema: ClassVar[str | None] = "foxglove.RawImage"
    timestamp: Time = Time()
    frame_id: str = ""
    camera: str = ""
    width: int
    height: int
    encoding: str = "mono8"
    data: np.ndarray
    frame_index: int = 0
    exposure_s: float = 0.0


class CameraCalibration(Message, frozen=True, kw_only=True):
    """foxglove.CameraCalibration: pinhole intrinsics K, rectification R, projection P (row-major).

    For the right camera of a rectified pair, P[3] = -fx * baseline (ROS convention).
    """

    foxglove_schema: ClassVar[str | None] = "foxglove.CameraCalibration"
    timestamp: Time = Time()
    frame_id: str = ""
    width: int
    height: int
    distortion_model: str = "plumb_bob"
    D: list[float] = []
    K: list[float]
    R: list[float] = msgspec.field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    P: list[float]
