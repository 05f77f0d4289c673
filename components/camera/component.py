"""CameraMonitor: health of the NavCam pair, once per expected frame, for FDIR and the modes.

Channels (FDIR binds them): `left_ok`, `right_ok` (frames arriving and not black), `left_frozen`,
`right_frozen`, plus ages and grey-level statistics. They are reported with every frame and, when
frames stop, just after each frame that should have come (`missing_factor` periods after the last
one, then every period). A side is also missing when the other side delivered a newer frame than it
(a stereo pair's frames come together). A dead camera thus reads not-ok once per missed frame, and
FDIR's persistence of two samples detects it at the second missed frame.
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec
import numpy as np

from components.camera.checks import FrameCheck, check_frame
from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.messages import Message
from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import Image
from fsw.params import Params


class CameraStatus(Message, frozen=True, kw_only=True):
    """`/camera/status`: per side ok / frozen, and whether stereo is usable."""

    timestamp: Time = Time()
    left_ok: bool
    right_ok: bool
    left_frozen: bool
    right_frozen: bool
    stereo_ok: bool


class CameraMonitorParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    frame_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 2.0
    missing_factor: Annotated[float, msgspec.Meta(ge=1.01, le=10.0)] = 1.15
    black_mean_dn: Annotated[float, msgspec.Meta(ge=0.0, le=255.0)] = 8.0
    black_std_dn: Annotated[float, msgspec.Meta(ge=0.0, le=128.0)] = 3.0
    reference_frames: Annotated[int, msgspec.Meta(ge=1, le=1000)] = 2


class _Side:
    def __init__(self) -> None:
        self.previous: np.ndarray | None = None
        self.last_ns = -1
        self.black = False
        self.frozen = False
        self.mean = math.nan
        self.noise = math.nan
        self.contrast = math.nan
        self.reference: list[tuple[float, float]] = []


class CameraMonitor(Component):
    """Frame health of the left and right NavCam. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = CameraMonitorParams
    left = Input(Image, depth=4, overflow=Overflow.KEEP_ALL)
    right = Input(Image, depth=4, overflow=Overflow.KEEP_ALL)
    status = Output(CameraStatus, topic="/camera/status")
    left_ok = Telemetry(bool, doc="left frames arriving and not black")
    right_ok = Telemetry(bool, doc="right frames arriving and not black")
    left_frozen = Telemetry(bool, doc="left frame identical to the previous one")
    right_frozen = Telemetry(bool, doc="right frame identical to the previous one")
    left_age_s = Telemetry(float, units="s")
    right_age_s = Telemetry(float, units="s")
    left_mean_dn = Telemetry(float, units="DN")
    right_mean_dn = Telemetry(float, units="DN")
    left_noise_ratio = Telemetry(float, doc="pixel noise against the camera's first frames (noise fault > 2)")
    right_noise_ratio = Telemetry(float, doc="pixel noise against the camera's first frames (noise fault > 2)")
    left_contrast_ratio = Telemetry(float, doc="image contrast against the first frames (dust on the lens < 0.5)")
    right_contrast_ratio = Telemetry(float, doc="image contrast against the first frames (dust on the lens < 0.5)")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        self.sides = {"left": _Side(), "right": _Side()}
        self.next_report_ns = 0

    @staticmethod
    def _relative(side: _Side, noise: float, contrast: float) -> tuple[float, float]:
        """Noise and contrast as ratios to the median of the camera's first healthy frames."""
        if not side.reference:
            return math.nan, math.nan
        ref_noise = float(np.median([n for n, _ in side.reference]))
        ref_contrast = float(np.median([c for _, c in side.reference]))
        return (noise / ref_noise if ref_noise > 0 else math.nan,
                contrast / ref_contrast if ref_contrast > 0 else math.nan)

    def step(self, ctx: StepContext) -> None:
        p = ctx.params
        assert isinstance(p, CameraMonitorParams)
        limits = FrameCheck(p.black_mean_dn, p.black_std_dn)
        period_ns = round(1e9 / p.frame_rate_hz)
        fresh = False
        for name, port in (("left", self.left), ("right", self.right)):
            side = self.sides[name]
            for frame in ctx.new(port):
                verdict = check_frame(frame.data, side.previous, limits)
                side.previous = frame.data
                side.last_ns = frame.header.stamp_ns
                side.black, side.frozen, side.mean = verdict.black, verdict.frozen, verdict.mean_dn
                if len(side.reference) < p.reference_frames and not verdict.black:
                    side.reference.append((verdict.noise_dn, verdict.std_dn))
                side.noise, side.contrast = self._relative(side, verdict.noise_dn, verdict.std_dn)
                fresh = True
        missing_ns = p.missing_factor * period_ns
        if fresh:
            self.next_report_ns = ctx.time_ns + round(missing_ns)
        elif ctx.time_ns >= self.next_report_ns:
            self.next_report_ns += period_ns
        else:
            return
        ok = {}
        newest_ns = max(side.last_ns for side in self.sides.values())
        for name, side in self.sides.items():
            age_ns = ctx.time_ns - side.last_ns if side.last_ns >= 0 else ctx.time_ns + period_ns
            partner_ahead = newest_ns - side.last_ns > period_ns // 2
            arriving = age_ns <= missing_ns and not partner_ahead
            ok[name] = arriving and not side.black
            ctx.tlm(getattr(self, f"{name}_ok"), ok[name])
            ctx.tlm(getattr(self, f"{name}_frozen"), side.frozen and arriving)
            ctx.tlm(getattr(self, f"{name}_age_s"), age_ns * 1e-9)
            ctx.tlm(getattr(self, f"{name}_mean_dn"), side.mean)
            ctx.tlm(getattr(self, f"{name}_noise_ratio"), side.noise)
            ctx.tlm(getattr(self, f"{name}_contrast_ratio"), side.contrast)
        frozen_l = self.sides["left"].frozen
        frozen_r = self.sides["right"].frozen
        ctx.emit(self.status, CameraStatus(timestamp=Time.from_ns(ctx.time_ns), left_ok=ok["left"],
                                           right_ok=ok["right"], left_frozen=frozen_l, right_frozen=frozen_r,
                                           stereo_ok=ok["left"] and ok["right"] and not (frozen_l or frozen_r)))
