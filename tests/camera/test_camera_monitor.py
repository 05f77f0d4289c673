"""Camera monitor: black, frozen and missing frames flagged within two frames; healthy frames pass."""

from __future__ import annotations

import numpy as np
import pytest

from components.camera import FrameCheck, check_frame
from components.camera.component import CameraMonitor
from fsw.msgs.sensors import Image
from fsw.testing import ComponentHarness

RNG = np.random.default_rng(0)


def frame(data: np.ndarray) -> Image:
    return Image(width=data.shape[1], height=data.shape[0], data=data)


def live() -> np.ndarray:
    return RNG.integers(40, 200, (32, 32), dtype=np.uint8)


def test_check_frame_black_frozen_and_empty():
    limits = FrameCheck()
    a = live()
    assert not check_frame(a, None, limits).black
    assert check_frame(np.zeros((32, 32), np.uint8), None, limits).black
    assert check_frame(a, a.copy(), limits).frozen and not check_frame(a, live(), limits).frozen
    with pytest.raises(ValueError, match="empty"):
        check_frame(np.zeros((0, 0), np.uint8), None, limits)


def run(sequence: list[tuple[np.ndarray | None, np.ndarray | None]]) -> ComponentHarness:
    """One pair per 0.5 s (2 Hz camera), monitor at 10 Hz."""
    h = ComponentHarness(CameraMonitor, params={"frame_rate_hz": 2.0}, rate_hz=10)
    for left, right in sequence:
        if left is not None:
            h.send("left", frame(left))
        if right is not None:
            h.send("right", frame(right))
        h.step(5)
    return h


def test_healthy_pair_is_ok_and_dead_right_camera_is_flagged_within_two_frames():
    h = run([(live(), live())] * 3 + [(live(), None)] * 3)
    right = h.telemetry("right_ok")
    left = h.telemetry("left_ok")
    assert all(left) and right[:3] == [True] * 3
    first_bad = right.index(False)
    assert first_bad <= 4, right
    assert h.last("status").stereo_ok is False


def test_black_and_frozen_frames():
    black = np.full((32, 32), 2, np.uint8)
    stuck = live()
    h = run([(live(), live()), (black, live()), (stuck, live()), (stuck, live())])
    assert h.telemetry("left_ok") == [True, False, True, True]
    assert h.telemetry("left_frozen") == [False, False, False, True]
    assert not any(h.telemetry("right_frozen"))


def test_noise_and_dust_are_measured_against_the_first_frames():
    import cv2

    base = cv2.GaussianBlur(RNG.integers(0, 256, (64, 64)).astype(np.float32), (0, 0), 2.0)
    scene = np.clip((base - base.mean()) * 4 + 120, 0, 255)

    def shot(noise: float, haze: float = 0.0) -> np.ndarray:
        img = scene * (1 - haze) + 230 * haze + RNG.normal(0, noise, scene.shape)
        return np.clip(img, 0, 255).astype(np.uint8)

    seq = [(shot(2.0), shot(2.0))] * 5 + [(shot(12.0), shot(2.0)), (shot(2.0, haze=0.8), shot(2.0))]
    h = ComponentHarness(CameraMonitor, params={"frame_rate_hz": 2.0}, rate_hz=10)
    for left, right in seq:
        h.send("left", frame(left))
        h.send("right", frame(right))
        h.step(5)
    noise = h.telemetry("left_noise_ratio")
    contrast = h.telemetry("left_contrast_ratio")
    assert all(0.7 < n < 1.4 for n in noise[:5]) and noise[5] > 2.0
    assert contrast[6] < 0.5 and all(c > 0.8 for c in contrast[:5])
    assert all(0.7 < n < 1.4 for n in h.telemetry("right_noise_ratio"))
