"""Camera rendering of the simulated Mars terrain (see `hil_sim.render.renderer`)."""

from hil_sim.render.renderer import (
    Lighting,
    RenderResult,
    SensorNoise,
    StereoRenderResult,
    expose,
    preview_rgb,
    render_radiance,
    render_rig,
    render_stereo,
    render_view,
    sun_direction,
    warmup,
)

__all__ = [
    "Lighting",
    "RenderResult",
    "SensorNoise",
    "StereoRenderResult",
    "expose",
    "preview_rgb",
    "render_radiance",
    "render_rig",
    "render_stereo",
    "render_view",
    "sun_direction",
    "warmup",
]
