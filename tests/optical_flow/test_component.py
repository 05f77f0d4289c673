"""The OpticalFlow component through the harness, on frames rendered by hil_sim: approaching a rock
gives a finite, shrinking time to contact and an object window; driving sideways past it does not."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.optical_flow.component import OpticalFlow
from fsw.msgs.sensors import Image
from fsw.testing import ComponentHarness
from hil_sim.camera import navcam_rig, rotation_world_from_body
from hil_sim.render import render_rig, sun_direction, warmup
from hil_sim.terrain import Terrain, TerrainConfig

SUN = sun_direction(azimuth_deg=200.0, elevation_deg=40.0)
RIG = navcam_rig(128, 128)


@pytest.fixture(scope="module")
def terrain() -> Terrain:
    warmup()
    t = Terrain(TerrainConfig(size_x_m=30.0, size_y_m=30.0, resolution_m=0.05, relief_amplitude_m=0.0,
                              ridge_amplitude_m=0.0, rock_abundance_k=0.0, sand_fraction=0.0, bedrock_fraction=0.0,
                              detail_size_px=256))
    t.add_rock(5.0, 0.0, 0.8, 0.5)
    return t


def frame(terrain: Terrain, x: float, y: float) -> Image:
    """The NavCam left image of a rover at (x, y) heading east (the simulator's own camera geometry)."""
    body = np.array([x, y, terrain.height_at(x, y)])
    img = render_rig(terrain, RIG, rotation_world_from_body(0.0), body, SUN).left.image
    data = np.clip(img * 255.0 if img.dtype != np.uint8 else img, 0, 255).astype(np.uint8)
    return Image(width=128, height=128, data=data)


def drive(terrain: Terrain, poses: list[tuple[float, float]]) -> ComponentHarness:
    h = ComponentHarness(OpticalFlow, params={"size": 128, "overlay_every": 2}, rate_hz=10)
    for x, y in poses:
        h.send("left", frame(terrain, x, y))
        h.step(5)
    return h


def test_approaching_a_rock_gives_a_window_on_it_and_a_time_to_contact(terrain):
    h = drive(terrain, [(x, 0.0) for x in np.arange(1.0, 4.01, 0.15)])
    summaries = h.outputs("summary")
    assert len(summaries) == 20
    assert all(s.valid_fraction > 0.3 for s in summaries)
    close = summaries[-8:]
    on_rock = [any(x <= 64 <= x + w for x, _, w, _ in s.windows) for s in close]
    assert all(on_rock), [s.windows for s in close]
    assert sum(math.isfinite(s.ttc_s) for s in close) >= 6
    assert all(s.ttc_s < 20.0 for s in close if math.isfinite(s.ttc_s))
    overlay = h.last("overlay")
    assert overlay.encoding == "bgr8" and overlay.data.shape == (256, 256, 3)


def test_sideways_translation_raises_no_time_to_contact(terrain):
    h = drive(terrain, [(2.5, y) for y in np.arange(-1.0, 1.01, 0.15)])
    assert all(not math.isfinite(s.ttc_s) for s in h.outputs("summary"))


def test_falls_back_to_the_right_camera_when_left_stops(terrain):
    h = ComponentHarness(OpticalFlow, params={"size": 128, "camera_timeout_s": 1.0}, rate_hz=10)
    for i, x in enumerate(np.arange(0.0, 1.6, 0.25)):
        img = frame(terrain, float(x), 0.0)
        if i < 2:
            h.send("left", img)
        h.send("right", img)
        h.step(5)
    assert h.outputs("summary")[-1].camera == "right"
    assert h.events("of_camera_switch")
