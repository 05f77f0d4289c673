"""OpticalFlow component: the seed paper's OF module on NavCam frames from the bus.

Per frame (at a reduced resolution, the seed ran 128 x 128): dense Lucas-Kanade from the previous frame,
then what the field says — valid share, mean flow, divergence, focus of expansion, object windows
(patterns moving unlike the ground-plane background: rocks), time to contact of the nearest
approaching window, and the left/right flow balance. Publishes a `FlowSummary` every frame, the dense
field only when asked, and the seed's picture (flow vectors and windows over the frame) for Foxglove.
It uses the left camera and falls back to the right one when left frames stop.
"""

from __future__ import annotations

import math
from typing import Annotated

import cv2
import msgspec
import numpy as np

from components.optical_flow import (
    dense_lk,
    divergence,
    draw_flow_overlay,
    estimate_ttc,
    focus_of_expansion,
    moving_pattern_windows,
    select_landmarks,
)
from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import DenseFlow, FlowSummary
from fsw.msgs.sensors import Image
from fsw.params import Params


class OpticalFlowParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    size: Annotated[int, msgspec.Meta(ge=32, le=1024)] = 128
    publish_dense: bool = False
    overlay_every: Annotated[int, msgspec.Meta(ge=0, le=1000)] = 1
    camera_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 1.5
    window_residual_px: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 0.6
    min_window_pixels: Annotated[int, msgspec.Meta(ge=4)] = 40
    max_landmarks: Annotated[int, msgspec.Meta(ge=0, le=2000)] = 100
    max_misfit: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.0
    near_field: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.5


def window_ttc(flow: np.ndarray, valid: np.ndarray, box: tuple[int, int, int, int], min_pixels: int) -> float:
    """Time to contact (frames) of one object window from the flow inside it, inf if not approaching."""
    x, y, w, h = box
    sub_valid = valid[y:y + h, x:x + w]
    if int(sub_valid.sum()) < min_pixels:
        return math.inf
    ttc = estimate_ttc(np.ascontiguousarray(flow[y:y + h, x:x + w]), np.ascontiguousarray(sub_valid))
    return ttc if math.isfinite(ttc) and ttc > 0 else math.inf


def side_flow(flow: np.ndarray, valid: np.ndarray) -> tuple[float, float]:
    """Mean flow magnitude in the left and right halves (the balance strategy's inputs)."""
    mag = np.hypot(flow[..., 0], flow[..., 1])
    half = flow.shape[1] // 2
    out = []
    for cols in (slice(0, half), slice(half, None)):
        v = valid[:, cols]
        out.append(float(mag[:, cols][v].mean()) if v.any() else 0.0)
    return out[0], out[1]


class OpticalFlow(Component):
    """Optical flow on NavCam frames. Rate group: ctrl (runs on each new frame).

    Object windows are kept only when they reach the near field (the lower `near_field` share of the
    image, where the ground is within a few metres of a tilted-down camera): far windows at the horizon
    are parallax of distant relief, not obstacles to react to.
    """

    rate_group = "ctrl"
    params_type = OpticalFlowParams
    left = Input(Image, depth=2, overflow=Overflow.KEEP_LATEST)
    right = Input(Image, depth=2, overflow=Overflow.KEEP_LATEST, required=False)
    summary = Output(FlowSummary, topic="/of/summary")
    overlay = Output(Image, topic="/of/overlay")
    dense = Output(DenseFlow, topic="/of/dense")
    valid_fraction = Telemetry(float)
    ttc_s = Telemetry(float, units="s", doc="time to contact of the nearest approaching object window")
    divergence_tlm = Telemetry(float, units="1/frame")
    balance = Telemetry(float, doc="(right - left) / (right + left) flow magnitude")
    n_windows = Telemetry(int)
    camera = Telemetry(str)

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        self.prev: np.ndarray | None = None
        self.prev_stamp_ns = -1
        self.source = "left"
        self.frames = 0

    def step(self, ctx: StepContext) -> None:
        p = ctx.params
        assert isinstance(p, OpticalFlowParams)
        frame = self._pick_frame(ctx, p)
        if frame is None:
            return
        small = cv2.resize(frame.data if frame.data.ndim == 2 else cv2.cvtColor(frame.data, cv2.COLOR_BGR2GRAY),
                           (p.size, p.size), interpolation=cv2.INTER_AREA)
        prev, prev_stamp = self.prev, self.prev_stamp_ns
        self.prev, self.prev_stamp_ns = small, frame.header.stamp_ns
        if prev is None or prev.shape != small.shape:
            return
        dt = (frame.header.stamp_ns - prev_stamp) * 1e-9
        flow, valid = dense_lk(prev, small, max_misfit=p.max_misfit)
        self._publish(ctx, p, frame, small, flow, valid, dt)

    def _pick_frame(self, ctx: StepContext, p: OpticalFlowParams) -> Image | None:
        left = ctx.latest(self.left)
        right = ctx.latest(self.right) if ctx.connected(self.right) else None
        use_right = ctx.age_s(self.left) > p.camera_timeout_s and right is not None and \
            ctx.age_s(self.right) <= p.camera_timeout_s
        wanted = "right" if use_right else "left"
        if wanted != self.source:
            ctx.event(Severity.WARNING_LO, "of_camera_switch", f"optical flow now uses the {wanted} camera")
            self.source, self.prev = wanted, None
        frame = right if use_right else left
        if frame is None or frame.header.stamp_ns <= self.prev_stamp_ns:
            return None
        return frame

    def _publish(self, ctx: StepContext, p: OpticalFlowParams, frame: Image, small: np.ndarray, flow: np.ndarray,
                 valid: np.ndarray, dt: float) -> None:
        self.frames += 1
        near_row = p.near_field * flow.shape[0]
        windows = [w for w in moving_pattern_windows(flow, valid, residual_threshold=p.window_residual_px)
                   if w.y + w.h >= near_row]
        ttc_frames = min((window_ttc(flow, valid, (w.x, w.y, w.w, w.h), p.min_window_pixels) for w in windows),
                         default=math.inf)
        left_mag, right_mag = side_flow(flow, valid)
        total = left_mag + right_mag
        balance = (right_mag - left_mag) / total if total > 1e-9 else 0.0
        div = divergence(flow, valid)
        div = div if math.isfinite(div) else 0.0
        vf = float(valid.mean())
        ttc_s = ttc_frames * dt if math.isfinite(ttc_frames) else math.inf
        mean = flow[valid].mean(axis=0) if valid.any() else np.zeros(2)
        landmarks = select_landmarks(small, p.max_landmarks) if p.max_landmarks else np.zeros((0, 2))
        ctx.emit(self.summary, FlowSummary(
            timestamp=Time.from_ns(ctx.time_ns), camera=self.source, frame_stamp_ns=frame.header.stamp_ns,
            width=p.size, height=p.size, valid_fraction=vf, mean_flow=(float(mean[0]), float(mean[1])),
            divergence=div, ttc_frames=ttc_frames, ttc_s=ttc_s, foe=focus_of_expansion(flow, valid),
            left_flow=left_mag, right_flow=right_mag, balance=balance,
            windows=[(float(w.x), float(w.y), float(w.w), float(w.h)) for w in windows],
            n_landmarks=len(landmarks)))
        ctx.tlm(self.valid_fraction, vf)
        ctx.tlm(self.ttc_s, ttc_s)
        ctx.tlm(self.divergence_tlm, div)
        ctx.tlm(self.balance, balance)
        ctx.tlm(self.n_windows, len(windows))
        ctx.tlm(self.camera, self.source)
        if p.publish_dense:
            ctx.emit(self.dense, DenseFlow(timestamp=Time.from_ns(ctx.time_ns), camera=self.source,
                                           flow=flow, valid=valid))
        if p.overlay_every and self.frames % p.overlay_every == 0:
            picture = draw_flow_overlay(small, flow, valid, [(w.x, w.y, w.w, w.h) for w in windows], zoom=2)
            ctx.emit(self.overlay, Image(timestamp=Time.from_ns(ctx.time_ns), frame_id=f"navcam_{self.source}",
                                         camera=f"of_{self.source}", width=picture.shape[1],
                                         height=picture.shape[0], encoding="bgr8", data=picture))
