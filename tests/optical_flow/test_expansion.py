"""focus_of_expansion, divergence, estimate_ttc: exact fields, image sequences, properties, checks."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.optical_flow import dense_lk, divergence, estimate_ttc, focus_of_expansion


def field(shape, *, foe=(0.0, 0.0), expansion=0.0, rotation=0.0, shift=(0.0, 0.0)):
    """Exact flow s (p - e) + w J (p - e) + t on a pixel grid."""
    ys, xs = np.mgrid[0:shape[0], 0:shape[1]].astype(np.float64)
    px, py = xs - foe[0], ys - foe[1]
    u = expansion * px - rotation * py + shift[0]
    v = expansion * py + rotation * px + shift[1]
    return np.stack([u, v], axis=-1).astype(np.float32), np.ones(shape, bool)


@pytest.mark.parametrize("foe", [(64.0, 48.0), (10.5, 90.2), (-40.0, 30.0), (200.0, -50.0)])
def test_foe_of_exact_expansion(foe):
    flow, valid = field((96, 128), foe=foe, expansion=0.02)
    assert focus_of_expansion(flow, valid) == pytest.approx(foe, abs=0.05)


def test_focus_of_contraction_found_too():
    flow, valid = field((96, 128), foe=(70.0, 40.0), expansion=-0.03)
    assert focus_of_expansion(flow, valid) == pytest.approx((70.0, 40.0), abs=0.05)


@pytest.mark.parametrize("kind", ["sideways", "rotation", "still", "far away"])
def test_no_foe_without_a_focus(kind):
    flow, valid = {
        "sideways": field((96, 128), shift=(2.0, 0.5)),
        "rotation": field((96, 128), foe=(64.0, 48.0), rotation=0.02),
        "still": field((96, 128)),
        "far away": field((96, 128), foe=(1e5, 0.0), expansion=1e-4),
    }[kind]
    assert focus_of_expansion(flow, valid) is None


def test_foe_ignores_invalid_pixels_and_outliers():
    flow, valid = field((96, 128), foe=(50.0, 60.0), expansion=0.02)
    flow[:20, :20] = 40.0  # garbage where invalid
    valid[:20, :20] = False
    flow[60:70, 90:100] = np.float32([-3.0, 2.0])  # a small independently moving object
    assert focus_of_expansion(flow, valid) == pytest.approx((50.0, 60.0), abs=0.2)


@pytest.mark.parametrize(("kwargs", "expected"), [
    ({"expansion": 0.02, "foe": (30.0, 20.0)}, 0.04),
    ({"expansion": -0.05}, -0.10),
    ({"rotation": 0.03, "foe": (64.0, 48.0)}, 0.0),
    ({"shift": (3.0, -1.0)}, 0.0),
])
def test_divergence_of_exact_fields(kwargs, expected):
    flow, valid = field((96, 128), **kwargs)
    assert divergence(flow, valid) == pytest.approx(expected, abs=1e-6)


def test_divergence_and_ttc_need_valid_vectors():
    flow, valid = field((32, 32), expansion=0.1)
    valid[:] = False
    assert math.isnan(divergence(flow, valid))
    assert math.isnan(estimate_ttc(flow, valid))
    assert focus_of_expansion(flow, valid) is None


@pytest.mark.parametrize("tau", [5.0, 20.0, 150.0])
def test_ttc_of_exact_expansion(tau):
    flow, valid = field((96, 128), foe=(40.0, 70.0), expansion=1.0 / tau, rotation=0.01)
    assert estimate_ttc(flow, valid) == pytest.approx(tau, rel=1e-4)


@pytest.mark.parametrize("kwargs", [
    {"shift": (4.0, 1.0)},
    {"rotation": 0.02, "foe": (64.0, 48.0)},
    {"expansion": -0.02},
    {"expansion": 1e-4},
    {},
])
def test_no_alarm_when_not_approaching(kwargs):
    flow, valid = field((96, 128), **kwargs)
    assert estimate_ttc(flow, valid) == math.inf


def _approach_sequence(photo, warp, similarity, frames, depth, speed, focus):
    """Frames of a textured wall approached at ``speed`` per frame from ``depth``, FoE at ``focus``."""
    image = photo("gravel", 256)
    sequence = []
    for index in range(frames):
        scale = depth / (depth - speed * index)
        sequence.append(warp(image, similarity((256, 256), scale=scale, centre=focus))[1])
    return sequence


def test_ttc_of_an_approach_within_5_percent(photo, warp, similarity):
    depth, speed = 60.0, 1.0
    frames = _approach_sequence(photo, warp, similarity, 5, depth, speed, (110.0, 140.0))
    for index in range(len(frames) - 1):
        flow, valid = dense_lk(frames[index], frames[index + 1])
        expected = (depth - speed * (index + 1)) / speed  # frames left after the second image
        assert estimate_ttc(flow, valid) == pytest.approx(expected, rel=0.05)
        assert focus_of_expansion(flow, valid) == pytest.approx((110.0, 140.0), abs=1.0)
        assert divergence(flow, valid) == pytest.approx(2.0 / expected, rel=0.05)


@pytest.mark.parametrize("motion", [{"shift": (3.5, -1.2)}, {"angle_deg": 2.0}, {"scale": 0.98}])
def test_no_alarm_on_real_images_not_approaching(photo, warp, similarity, motion):
    prev, curr = warp(photo("gravel", 256), similarity((256, 256), **motion))
    flow, valid = dense_lk(prev, curr)
    assert estimate_ttc(flow, valid) == math.inf


def test_bad_arguments_refused():
    flow, valid = field((16, 16), expansion=0.1)
    with pytest.raises(ValueError, match="max_ttc: must be a finite number > 0"):
        estimate_ttc(flow, valid, max_ttc=0.0)
    with pytest.raises(ValueError, match=r"min_radial_share: must lie in \[0, 1\]"):
        focus_of_expansion(flow, valid, min_radial_share=2.0)
    with pytest.raises(ValueError, match=r"flow: expected shape \[H, W, 2\]"):
        divergence(flow[..., 0], valid)


@settings(max_examples=40, deadline=None)
@given(
    tau=st.floats(2.0, 400.0),
    foe_x=st.floats(-50.0, 150.0), foe_y=st.floats(-50.0, 150.0),
    rotation=st.floats(-0.02, 0.02),
)
def test_ttc_recovers_any_exact_approach(tau, foe_x, foe_y, rotation):
    flow, valid = field((64, 80), foe=(foe_x, foe_y), expansion=1.0 / tau, rotation=rotation)
    assert estimate_ttc(flow, valid) == pytest.approx(tau, rel=1e-3)


@settings(max_examples=40, deadline=None)
@given(dx=st.floats(-20.0, 20.0), dy=st.floats(-20.0, 20.0), rotation=st.floats(-0.05, 0.05))
def test_never_an_alarm_for_translation_and_roll(dx, dy, rotation):
    flow, valid = field((64, 80), foe=(40.0, 32.0), rotation=rotation, shift=(dx, dy))
    assert estimate_ttc(flow, valid) == math.inf


def test_independently_moving_object_does_not_drag_foe_or_ttc(photo, warp, similarity):
    prev, curr = warp(photo("gravel", 128), similarity((128, 128), scale=1.03, centre=(64.0, 40.0)))
    patch = photo("astronaut", 128)[40:76, 40:76]
    prev, curr = prev.copy(), curr.copy()
    prev[70:106, 20:56] = patch
    curr[72:108, 24:60] = patch  # moves (4, 2) px on its own
    flow, valid = dense_lk(prev, curr)
    assert focus_of_expansion(flow, valid) == pytest.approx((64.0, 40.0), abs=0.5)
    assert estimate_ttc(flow, valid) == pytest.approx(1.0 / 0.03, rel=0.05)
