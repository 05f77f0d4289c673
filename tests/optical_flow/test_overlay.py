"""draw_flow_overlay: the seed's picture of flow vectors and object windows."""

import numpy as np
import pytest

from components.optical_flow import ObjectWindow, draw_flow_overlay

ORANGE = np.array([0, 200, 255])


def test_overlay_draws_vectors_and_windows_on_a_copy():
    image = np.full((64, 80), 100, np.uint8)
    flow = np.zeros((64, 80, 2), np.float32)
    flow[..., 0] = 3.0
    valid = np.ones((64, 80), bool)
    window = ObjectWindow(10, 12, 30, 20, 600, (3.0, 0.0), 2.0)
    before = image.copy()
    picture = draw_flow_overlay(image, flow, valid, [window, (50, 40, 10, 10)], step=8, scale=1.0)
    assert picture.shape == (64, 80, 3) and picture.dtype == np.uint8
    assert np.array_equal(image, before)
    greenish = (picture[..., 1] > 200) & (picture[..., 0] < 60) & (picture[..., 2] < 60)  # anti-aliased
    assert greenish[4, 5:8].all() and not greenish[4, :4].any()  # the arrow from (4, 4) points right
    assert (picture[12, 10] == ORANGE).all() and (picture[31, 39] == ORANGE).all()
    assert (picture[40, 55] == ORANGE).all()
    assert (picture[30, 60] == 100).all()  # untouched background stays the frame


def test_invalid_grid_points_marked_and_can_be_hidden():
    image = np.zeros((32, 32), np.float32)
    flow = np.zeros((32, 32, 2), np.float32)
    valid = np.zeros((32, 32), bool)
    shown = draw_flow_overlay(image, flow, valid, step=8)
    hidden = draw_flow_overlay(image, flow, valid, step=8, show_invalid=False)
    assert shown[4, 4, 2] == 255 and shown[4, 4, 1] == 0
    assert not hidden.any()


def test_zoom_and_color_input():
    image = np.zeros((20, 30, 3), np.uint8)
    flow = np.ones((20, 30, 2), np.float32)
    picture = draw_flow_overlay(image, flow, np.ones((20, 30), bool), [(0, 0, 5, 5)], zoom=3)
    assert picture.shape == (60, 90, 3)
    assert (picture[0, 0] == ORANGE).all()


@pytest.mark.parametrize(("image", "kwargs", "message"), [
    (np.zeros((10, 12), np.uint8), {}, r"image: expected shape \(10, 10\)"),
    (np.zeros((10, 10), np.int32), {}, "image: unsupported dtype int32"),
    (np.zeros((10, 10)), {"zoom": 0}, "zoom: must be an integer >= 1"),
    (np.zeros((10, 10)), {"step": 0}, "step: must be an integer >= 1"),
    (np.zeros((10, 10)), {"scale": -1.0}, "scale: must be a finite number > 0"),
    (np.zeros((10, 10)), {"windows": [(1, 2, 3)]}, r"windows: each must be an ObjectWindow or \(x, y, w, h\)"),
])
def test_bad_arguments_refused(image, kwargs, message):
    flow = np.zeros((10, 10, 2), np.float32)
    valid = np.ones((10, 10), bool)
    with pytest.raises(ValueError, match=message):
        draw_flow_overlay(image, flow, valid, **kwargs)
