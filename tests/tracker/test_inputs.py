"""Bad input raises ValueError naming what is wrong."""

from __future__ import annotations

import numpy as np
import pytest

from components.tracker import TargetTracker, TrackerParams


@pytest.fixture()
def frame(texture: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(texture[:120, :160])


@pytest.fixture()
def tracker(frame: np.ndarray) -> TargetTracker:
    tracker = TargetTracker()
    tracker.init(frame, (60, 40, 30, 30))
    return tracker


@pytest.mark.parametrize(
    ("bad_frame", "message"),
    [
        (np.zeros((120, 160), dtype=np.float32), "dtype uint8"),
        (np.zeros((0, 160), dtype=np.uint8), "empty"),
        (np.zeros((120, 160, 2), dtype=np.uint8), "shape"),
        (np.zeros((2, 120, 160, 3), dtype=np.uint8), "shape"),
        ([[1, 2], [3, 4]], "numpy array"),
    ],
    ids=["float32", "empty", "two-channel", "4-d", "list"],
)
def test_bad_frame_is_rejected_by_init_and_update(tracker: TargetTracker, bad_frame: object, message: str) -> None:
    with pytest.raises(ValueError, match=f"frame: .*{message}"):
        TargetTracker().init(bad_frame, (10, 10, 20, 20))
    with pytest.raises(ValueError, match=f"frame: .*{message}"):
        tracker.update(bad_frame)


@pytest.mark.parametrize(
    ("bbox", "message"),
    [
        ((150, 40, 30, 30), "not inside"),
        ((-1, 40, 30, 30), "not inside"),
        ((60, 100, 30, 30), "not inside"),
        ((60, 40, 0, 30), "positive"),
        ((60, 40, 30, -5), "positive"),
        ((60, 40, 5, 5), ">= 8"),
        ((60, 40, 30), "4 numbers"),
        ((60, 40, float("nan"), 30), "finite"),
        ("box", "4 numbers"),
        (None, "4 numbers"),
    ],
)
def test_bad_bbox_is_rejected(frame: np.ndarray, bbox: object, message: str) -> None:
    with pytest.raises(ValueError, match=f"bbox: .*{message}"):
        TargetTracker().init(frame, bbox)


def test_textureless_box_is_rejected() -> None:
    flat = np.full((120, 160), 90, dtype=np.uint8)
    with pytest.raises(ValueError, match=r"bbox: .*corners"):
        TargetTracker().init(flat, (60, 40, 30, 30))


def test_update_before_init_is_rejected(frame: np.ndarray) -> None:
    with pytest.raises(ValueError, match="before init"):
        TargetTracker().update(frame)


def test_frame_size_change_is_rejected(tracker: TargetTracker, texture: np.ndarray) -> None:
    with pytest.raises(ValueError, match=r"frame: shape \(100, 100\) differs"):
        tracker.update(np.ascontiguousarray(texture[:100, :100]))


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"predicted_shift": (1.0,)}, "predicted_shift"),
        ({"predicted_shift": (1.0, float("inf"))}, "predicted_shift"),
        ({"predicted_shift": "ab"}, "predicted_shift"),
        ({"predicted_scale": 0.0}, "predicted_scale"),
        ({"predicted_scale": -1.2}, "predicted_scale"),
        ({"predicted_scale": "big"}, "predicted_scale"),
    ],
)
def test_bad_motion_prior_is_rejected(tracker: TargetTracker, frame: np.ndarray, kwargs: dict,
                                      message: str) -> None:
    with pytest.raises(ValueError, match=message):
        tracker.update(frame, **kwargs)


def test_accepts_every_documented_frame_layout(frame: np.ndarray) -> None:
    layouts = [frame, frame[:, :, None], np.dstack([frame] * 3), np.dstack([frame] * 4)]
    for layout in layouts:
        tracker = TargetTracker()
        tracker.init(layout, (60, 40, 30, 30))
        ok, box = tracker.update(layout)
        assert ok
        assert box == pytest.approx((60, 40, 30, 30), abs=0.05)


@pytest.mark.parametrize(
    ("field", "value"),
    [("lk_window", 4), ("lk_window", 16), ("min_inlier_ratio", 0.0), ("reacquire_ncc", 0.2),
     ("motion_model", "homography"), ("max_scale_step", 1.0), ("search_radius", -1), ("margin_ratio", float("nan"))],
)
def test_bad_params_are_rejected(field: str, value: object) -> None:
    with pytest.raises(ValueError, match=f"TrackerParams.{field}"):
        TrackerParams(**{field: value})  # type: ignore[arg-type]
