"""The report's data extraction and layout as pure functions: timeline rows that never overlap, the
trajectory's view fitted to the drive at equal scale, frames chosen nearest a time, decimation that keeps
spikes, thumbnails, NIS bounds."""

from __future__ import annotations

import base64

import cv2
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from components.localisation.chi2 import chi2_quantile
from fsw.report_data import (
    compressed_thumbnail_uri,
    decimate,
    nearest_index,
    nis_bounds,
    route_from_overrides,
    thin_path,
    thumbnail_uri,
)
from fsw.report_layout import (
    TimelineItem,
    assign_rows,
    drive_bounds,
    label_seconds,
    overlapping,
    timeline_items,
    trajectory_frame,
)

LANES = ("mode", "faults", "detections", "stops")
item = st.builds(
    lambda lane, start, length, label, instant: TimelineItem(lane, start, start if instant else start + length,
                                                             label, "", "instant" if instant else "interval"),
    st.sampled_from(LANES), st.floats(0, 500), st.floats(0, 200), st.text("abcdefgh_ ", min_size=1, max_size=40),
    st.booleans())


@given(st.lists(item, max_size=40), st.floats(0.01, 2.0))
def test_timeline_rows_never_overlap(items, seconds_per_px):
    placed = assign_rows(items, seconds_per_px)
    assert len(placed) == len(items)
    assert overlapping(placed) == []
    for p in placed:  # each extent covers the bar or marker and the label drawn from its start
        assert p.extent >= p.item.end and p.extent >= p.item.start + label_seconds(p.item.label, seconds_per_px)


def test_overlapping_labels_go_to_separate_rows_and_separate_items_share_one():
    close = [TimelineItem("faults", 10.0, 10.0, "can_corruption", "", "instant"),
             TimelineItem("faults", 10.5, 10.5, "image_noise", "", "instant"),
             TimelineItem("faults", 200.0, 200.0, "dust", "", "instant")]
    rows = [p.row for p in assign_rows(close, seconds_per_px=0.5)]
    assert rows == [0, 1, 0]


def test_timeline_items_of_a_summary():
    summary = {"mode_timeline": [{"t": 0.0, "mode": "traverse", "navigation": "stereo", "cause": "start"},
                                 {"t": 5.0, "mode": "traverse", "navigation": "of_only", "cause": "fdir"}],
               "faults_injected": [{"id": "f1", "kind": "dust", "target": "left", "start_s": 3.0, "end_s": None}],
               "detections": [{"t": 4.0, "monitor": "dust_warn", "fault_kind": "dust", "response": "warn",
                               "cause": "x"}],
               "stops": [{"t": 6.0, "reason": "hazard", "source": "safeguard", "kind": "hazard_stop"}]}
    items = timeline_items(summary, end_s=10.0)
    by_lane = {lane: [i for i in items if i.lane == lane] for lane in ("mode", "navigation", "faults", "stops")}
    assert [(i.start, i.end) for i in by_lane["mode"]] == [(0.0, 10.0)]  # a navigation change is not a mode change
    assert [(i.label, i.start, i.end) for i in by_lane["navigation"]] == [("stereo", 0.0, 5.0), ("of_only", 5.0, 10.0)]
    assert by_lane["faults"][0].end == 10.0 and "(left)" in by_lane["faults"][0].label
    assert by_lane["stops"][0].kind == "instant" and by_lane["stops"][0].label == "hazard_stop"


path_point = st.tuples(st.floats(-1000, 1000), st.floats(-1000, 1000))


@given(st.lists(st.lists(path_point, min_size=1, max_size=30), min_size=1, max_size=3),
       st.integers(100, 1500), st.integers(100, 1500))
def test_trajectory_bounds_fit_the_drive_at_equal_scale(paths, width, height):
    x0, x1, y0, y1 = drive_bounds(paths, width, height)
    xs = [p[0] for path in paths for p in path]
    ys = [p[1] for path in paths for p in path]
    assert x0 < min(xs) <= max(xs) < x1 and y0 < min(ys) <= max(ys) < y1
    assert (x1 - x0) / width == pytest.approx((y1 - y0) / height, rel=1e-9)  # one metre as long on both axes
    span = max(max(xs) - min(xs), max(ys) - min(ys), 2.0)
    assert max(x1 - x0, y1 - y0) <= span * 1.2 * max(width / height, height / width) + 1e-9  # not terrain scale


def test_trajectory_bounds_of_a_short_drive_far_from_the_origin():
    x0, x1, y0, y1 = drive_bounds([[(100.0, 50.0), (106.0, 51.0)]], 700, 500)
    assert 98 < x0 < 100 and 106 < x1 < 108 and x1 - x0 < 8
    assert y0 < 50 and y1 > 51 and (x1 - x0) / 700 == pytest.approx((y1 - y0) / 500)
    with pytest.raises(ValueError, match="frame must be positive"):
        drive_bounds([[(0.0, 0.0)]], 0, 500)


@given(st.lists(st.floats(0, 1000), min_size=1, max_size=50), st.floats(-100, 1100))
def test_nearest_index_is_the_nearest_time(times, target):
    times = sorted(times)
    k = nearest_index(times, target)
    assert k is not None and abs(times[k] - target) == min(abs(t - target) for t in times)


def test_nearest_index_prefers_the_later_frame_on_a_tie_and_none_without_frames():
    assert nearest_index([1.0, 2.0, 3.0], 2.5) == 2
    assert nearest_index([], 1.0) is None


def test_decimate_keeps_spikes_and_bounds_the_size():
    points = [(i * 0.01, 1.0) for i in range(100_000)]
    points[54_321] = (543.21, 900.0)
    points[77_777] = (777.77, -50.0)
    t, v = decimate(points, 2000)
    assert len(t) <= 2000 and np.all(np.diff(t) > 0)
    assert v.max() == 900.0 and v.min() == -50.0
    short = [(0.0, 1.0), (1.0, 2.0)]
    assert decimate(short, 2000)[1].tolist() == [1.0, 2.0] and len(decimate([], 10)[0]) == 0


def test_thin_path_keeps_the_ends():
    path = [(float(i), float(i), 0.0) for i in range(10_000)]
    thinned = thin_path(path, 500)
    assert len(thinned) <= 500 and thinned[0, 0] == 0.0 and thinned[-1, 0] == 9999.0


def test_thumbnail_is_a_small_jpeg_of_the_frame():
    frame = np.tile(np.arange(256, dtype=np.uint8), (200, 1))
    uri = thumbnail_uri(frame, width=96)
    assert uri.startswith("data:image/jpeg;base64,")
    small = cv2.imdecode(np.frombuffer(base64.b64decode(uri.split(",", 1)[1]), np.uint8), cv2.IMREAD_GRAYSCALE)
    assert small.shape == (75, 96) and abs(int(small[:, -1].mean()) - 253) < 6  # bright right edge kept
    ok, png = cv2.imencode(".png", np.dstack([frame, frame, frame]))
    assert ok and (compressed_thumbnail_uri(png.tobytes(), width=64) or "").startswith("data:image/jpeg")
    assert compressed_thumbnail_uri(b"not an image") is None


def test_nis_bounds_follow_the_deployment_gate():
    default = nis_bounds(None)["nis_vo"]
    assert default.dof == 6 and default.low < 6 < default.high < default.gate
    assert default.gate == pytest.approx(chi2_quantile(0.999, 6))
    loose = nis_bounds({"params": {"ekf": {"vo_gate_probability": 0.99}}})["nis_vo"]
    assert loose.gate == pytest.approx(chi2_quantile(0.99, 6)) and loose.gate < default.gate


def test_route_from_overrides():
    waypoints, goal = route_from_overrides({"guidance": {"waypoints": [[1, 2], [3, 4]], "goal": [5, 6, 0.5]}})
    assert waypoints == [(1.0, 2.0), (3.0, 4.0)] and goal == (5.0, 6.0, 0.5)
    assert route_from_overrides({"modes": {"goal": [1, 1]}}) == ([], (1.0, 1.0, 0.0))
    assert route_from_overrides({}) == ([], None)


def test_trajectory_frame_follows_the_drive_shape():
    long_thin = [[(0.0, 0.0), (120.0, 10.0)]]
    assert trajectory_frame(long_thin, 860, 320, 620) == (860, 320)
    assert trajectory_frame([[(0.0, 0.0), (10.0, 10.0)]], 860, 320, 620) == (860, 620)
    assert trajectory_frame([[(0.0, 0.0), (100.0, 50.0)]], 860, 320, 620) == (860, 430)
    assert trajectory_frame([], 860, 320, 620) == (860, 320)
