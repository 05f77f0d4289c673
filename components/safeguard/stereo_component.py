"""StereoHazards: the GESTALT-like hazard map of each new stereo pair, for the safeguard.

Takes the left and right NavCam frames (`/sim/navcam/left/image`, `/sim/navcam/right/image`, mono8,
rectified) and their calibrations; for every new pair (same frame index, or stamps within
`max_pair_skew_s`) it computes the disparity with StereoSGBM at no more than `max_width` pixels wide,
turns it into depth and judges the ground cells ahead (`hazard_map_from_disparity`) in the level frame
of the body's attitude (`/nav/state` or `/nav/pose`, when connected: slopes are then judged against
gravity, not the rover's own lean), publishing a `HazardMap` on `/stereo/hazards`. Without calibration
messages it uses `hfov_deg` and `baseline_m`. The mount (height, tilt, position) is a parameter:
calibrations carry no extrinsics. A pair whose right frame never comes (a dead camera) simply produces
nothing. One component per stereo pair: the SIL deployment runs one on the NavCam and one (`hazstereo`)
on the low front HazCam, whose mount it sets in params. Rate group: ctrl (the SIL sends pairs at 1 Hz).
"""

from __future__ import annotations

import math
from typing import Annotated, Literal

import msgspec
import numpy as np

from components.safeguard.hazard_map import CameraMount, HazardGrid, HazardLimits, hazard_map_from_disparity
from components.safeguard.nav_map import roll_pitch_from_quaternion
from components.safeguard.stereo import SgbmSettings, StereoMatcher, baseline_from_projection, downscale_to
from fsw.component import Component, Input, Output, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import PoseInFrame, Time
from fsw.msgs.nav import HazardMap, NavState
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.params import Params

Positive = Annotated[float, msgspec.Meta(gt=0.0)]


class StereoHazardsParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Matching (`num_disparities`, `block_size`, `sgbm_mode`, `max_width`), the left camera's mount (rig
    centre `rig_x_m`/`rig_y_m`, `camera_height_m`, `pitch_down_deg`; the left camera sits half a
    baseline left of the rig centre), the grid (`resolution_m`, `x_min_m`..`x_max_m`, `half_width_m`),
    the hazard limits, the height that stands for a cell (`cell_height_quantile` of its points; SGBM
    reads a rock's top low, by a quarter at the median, but higher quantiles raise climbable rocks and
    rough ground as much as the rocks that matter: bench/bench_hazard_step.py), and the pixel sampling
    (`stride`; `near_stride` below the image centre, where the near ground gives hundreds of pixels per
    cell). Defaults: the 2 m mast NavCam of `hil_sim.camera.navcam_rig`, whose view reaches the ground
    1.27 m ahead: cells nearer than `x_min_m` would hold only stray points."""

    max_width: Annotated[int, msgspec.Meta(ge=32, le=4096)] = 256
    num_disparities: Annotated[int, msgspec.Meta(ge=16, le=256, multiple_of=16)] = 48
    block_size: Annotated[int, msgspec.Meta(ge=1, le=15)] = 7
    sgbm_mode: Literal["sgbm", "3way", "hh", "hh4"] = "hh"
    camera_height_m: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 2.0
    pitch_down_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)] = 25.0
    rig_x_m: float = 0.0
    rig_y_m: float = 0.0
    hfov_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=180.0)] = 65.0
    baseline_m: Positive = 0.15
    resolution_m: Annotated[float, msgspec.Meta(ge=0.05, le=1.0)] = 0.2
    x_min_m: Annotated[float, msgspec.Meta(ge=0.0, le=50.0)] = 1.2
    x_max_m: Annotated[float, msgspec.Meta(gt=0.0, le=50.0)] = 6.0
    half_width_m: Annotated[float, msgspec.Meta(gt=0.0, le=50.0)] = 3.6
    max_step_m: Positive = 0.3
    max_tilt_deg: Annotated[float, msgspec.Meta(gt=0.0, lt=90.0)] = 25.0
    max_roughness_m: Positive = 0.1
    safe_fraction: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.5
    min_cell_points: Annotated[int, msgspec.Meta(ge=1)] = 3
    min_cells: Annotated[int, msgspec.Meta(ge=3)] = 10
    cell_height_quantile: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.5
    stride: Annotated[int, msgspec.Meta(ge=1, le=8)] = 1
    near_stride: Annotated[int, msgspec.Meta(ge=1, le=8)] = 2
    max_pair_skew_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.02
    attitude_timeout_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 0.5


def _rounded(values: np.ndarray) -> np.ndarray:
    """Millimetres / thousandths are plenty, and short numbers keep the recorded JSON small (3.5x)."""
    return np.round(values.astype(np.float64), 3)


class StereoHazards(Component):
    """Stereo pair -> disparity (SGBM) -> hazard map. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = StereoHazardsParams

    left = Input(Image, doc="/sim/navcam/left/image (mono8, rectified)")
    right = Input(Image, doc="/sim/navcam/right/image (mono8, rectified)")
    left_calibration = Input(CameraCalibration, required=False, doc="/sim/navcam/left/calibration")
    right_calibration = Input(CameraCalibration, required=False, doc="/sim/navcam/right/calibration")
    state = Input(NavState, required=False, doc="/nav/state: the body's roll and pitch, to level the map")
    pose = Input(PoseInFrame, required=False, doc="/nav/pose: the same from the pose alone")

    hazards = Output(HazardMap, topic="/stereo/hazards")

    pairs = Telemetry(int, doc="stereo pairs processed")
    valid_fraction = Telemetry(float, doc="fraction of left pixels with a disparity in the last pair")
    known_cells = Telemetry(int, doc="hazard cells judged in the last pair")
    blocked_cells = Telemetry(int, doc="hazard cells judged impassable (goodness 0) in the last pair")
    levelled = Telemetry(bool, doc="the last map was levelled with a recent attitude estimate")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        self._configure()
        self.last_pair: tuple[int, int] | None = None
        self.count = 0

    @property
    def p(self) -> StereoHazardsParams:
        """The parameters in force (a SET_PARAM replaces `params`; nothing keeps a copy)."""
        assert isinstance(self.params, StereoHazardsParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        self._configure()

    def _configure(self) -> None:
        """The matcher, grid and limits the parameters give (none of them holds state between pairs)."""
        p = self.p
        settings = SgbmSettings(num_disparities=p.num_disparities, block_size=p.block_size, mode=p.sgbm_mode)
        grid = HazardGrid(resolution_m=p.resolution_m, x_min_m=p.x_min_m, x_max_m=p.x_max_m,
                          half_width_m=p.half_width_m)
        limits = HazardLimits(max_step_m=p.max_step_m, max_tilt_deg=p.max_tilt_deg,
                              max_roughness_m=p.max_roughness_m, safe_fraction=p.safe_fraction,
                              min_cell_points=p.min_cell_points, min_cells=p.min_cells,
                              cell_height_quantile=p.cell_height_quantile)
        self.matcher, self.grid, self.limits = StereoMatcher(settings), grid, limits

    def step(self, ctx: StepContext) -> None:
        left, right = ctx.latest(self.left), ctx.latest(self.right)
        if left is None or right is None:
            return
        key = (left.frame_index, left.header.stamp_ns)
        if key == self.last_pair or not self._same_capture(left, right):
            return
        self.last_pair = key
        if left.encoding != "mono8" or right.encoding != "mono8":
            ctx.event(Severity.WARNING_LO, "stereo_encoding", f"stereo pair skipped: encodings {left.encoding}, "
                      f"{right.encoding} (mono8 expected)")
            return
        fx, fy, cx, cy, baseline = self._intrinsics(ctx, left)
        left_small, scale = downscale_to(left.data, self.p.max_width)
        right_small, _ = downscale_to(right.data, self.p.max_width)
        disparity = self.matcher.disparity(left_small, right_small)
        mount = CameraMount(height_m=self.p.camera_height_m, pitch_down_rad=math.radians(self.p.pitch_down_deg),
                            x_m=self.p.rig_x_m, y_m=self.p.rig_y_m + 0.5 * baseline)
        attitude = self._attitude(ctx)
        cells = hazard_map_from_disparity(disparity, fx=fx * scale, fy=fy * scale, cx=(cx + 0.5) * scale - 0.5,
                                          cy=(cy + 0.5) * scale - 0.5, baseline_m=baseline, mount=mount,
                                          grid=self.grid, limits=self.limits, stride=self.p.stride,
                                          near_stride=self.p.near_stride, attitude=attitude or (0.0, 0.0))
        ctx.emit(self.hazards, HazardMap(
            timestamp=left.timestamp if left.timestamp.to_ns() else Time.from_ns(ctx.time_ns),
            resolution_m=cells.resolution_m, origin_x_m=cells.origin_x_m, origin_y_m=cells.origin_y_m,
            step_m=_rounded(cells.step_m), tilt_deg=_rounded(cells.tilt_deg),
            roughness_m=_rounded(cells.roughness_m), goodness=_rounded(cells.goodness)))
        self.count += 1
        known = np.isfinite(cells.goodness)
        ctx.tlm(self.pairs, self.count)
        ctx.tlm(self.valid_fraction, float(np.isfinite(disparity).mean()))
        ctx.tlm(self.known_cells, int(known.sum()))
        ctx.tlm(self.blocked_cells, int((cells.goodness[known] <= 0.0).sum()))
        ctx.tlm(self.levelled, attitude is not None)

    def _attitude(self, ctx: StepContext) -> tuple[float, float] | None:
        """The body's (roll, pitch) from the newest recent /nav/state or /nav/pose; None without one."""
        best: tuple[float, tuple[float, float]] | None = None
        state = ctx.latest(self.state)
        if state is not None and ctx.age_s(self.state) <= self.p.attitude_timeout_s:
            best = (ctx.age_s(self.state), roll_pitch_from_quaternion(*state.orientation))
        pose = ctx.latest(self.pose)
        if pose is not None and ctx.age_s(self.pose) <= self.p.attitude_timeout_s:
            q = pose.pose.orientation
            if best is None or ctx.age_s(self.pose) < best[0]:
                best = (ctx.age_s(self.pose), roll_pitch_from_quaternion(q.x, q.y, q.z, q.w))
        return best[1] if best is not None else None

    def _same_capture(self, left: Image, right: Image) -> bool:
        if left.frame_index and right.frame_index:
            return left.frame_index == right.frame_index
        return abs(left.header.stamp_ns - right.header.stamp_ns) <= self.p.max_pair_skew_s * 1e9

    def _intrinsics(self, ctx: StepContext, left: Image) -> tuple[float, float, float, float, float]:
        """(fx, fy, cx, cy, baseline) from the calibrations, else from `hfov_deg` and `baseline_m`."""
        left_cal, right_cal = ctx.latest(self.left_calibration), ctx.latest(self.right_calibration)
        if left_cal is not None and left_cal.width == left.width and left_cal.height == left.height:
            fx, fy, cx, cy = left_cal.K[0], left_cal.K[4], left_cal.K[2], left_cal.K[5]
            baseline = self.p.baseline_m
            if right_cal is not None:
                baseline = baseline_from_projection(right_cal.P, right_cal.P[0] or fx)
            return fx, fy, cx, cy, baseline
        focal = (left.width / 2.0) / math.tan(math.radians(self.p.hfov_deg) / 2.0)
        return focal, focal, (left.width - 1) / 2.0, (left.height - 1) / 2.0, self.p.baseline_m
