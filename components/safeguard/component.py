"""The safeguard: obstacle detection from optical flow and stereo hazard maps, for guidance to obey.

Every ctrl step it publishes an `Avoidance` (`/safeguard/avoidance`):
- from the flow summaries (`/of/summary`): the confirmed time to contact (stop under `ttc_stop_s`),
  the divergence, and the balance strategy's steering bias;
- from the stereo hazard maps (`/stereo/hazards`), fused into a world-frame map with the pose: how far
  each arc of a fan can be driven, which are clear, and a stop when the commanded arc
  (`/vehicle/locomotion_cmd`) meets a hazard within `stop_distance_m` of the rover's front.
While navigation is "of_only" (`/fsw/mode`) stereo maps are ignored. The map itself goes out on
`/safeguard/map` at `map_rate_hz` for the planners, and its impassable cells within `scene_radius_m` as
a SceneUpdate for Foxglove (`/safeguard/scene`). Rate group: ctrl (10 Hz).
"""

from __future__ import annotations

import math
from typing import Annotated, Any

import msgspec
import numpy as np

from components.safeguard.flow_monitor import TtcMonitor, balance_steer, free_space_steer
from components.safeguard.messages import Avoidance, NavigationMap
from components.safeguard.nav_map import (
    ArcGeometry,
    Pose2D,
    TraversabilityGrid,
    arc_fan,
    arc_free_lengths,
    blocked_within,
    yaw_from_quaternion,
)
from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import (
    Color,
    CubePrimitive,
    Pose,
    PoseInFrame,
    SceneEntity,
    SceneUpdate,
    Time,
    Vector3,
)
from fsw.msgs.mission import ModeChange
from fsw.msgs.nav import FlowSummary, HazardMap, NavState
from fsw.msgs.vehicle import LocomotionCommand
from fsw.params import RESTART_ONLY, Params

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Fraction = Annotated[float, msgspec.Meta(ge=0.0, le=1.0)]


class SafeguardParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Flow: `ttc_stop_s` (stop under it), `ttc_window_s`, `ttc_confirm_frames`, `ttc_min_closing` (see
    flow_monitor.TtcMonitor), `min_valid_fraction`,
    balance `balance_gain`/`balance_deadband` (ignored while turning faster than `balance_max_turn_rate`).
    Map and arcs: `map_*`, fan of `arc_count` arcs up to `max_curvature`, judged `arc_length_m` ahead of
    the front (`front_m` ahead of the centre) over a swath of `half_width_m`; cells under
    `min_goodness` block; an arc is clear when free for `clear_distance_m`; stop when the commanded arc,
    swept by the wheels' footprint alone (`envelope_half_width_m`: the planning swath's margin keeps a
    flickering cell at its edge from stopping an arc guidance chose), is free for less than
    `stop_distance_m`; a point turn is clear when no obstacle (a step over
    `obstacle_step_m`: a slope does not hit the wheels) lies within `turn_radius_m` (the footprint's
    half diagonal, 1.06 m, and a margin). The map's resolution and size are fixed when the safeguard is
    built (restart-only): they shape the map it has gathered."""

    ttc_stop_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 5.0
    ttc_window_s: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.5
    ttc_confirm_frames: Annotated[int, msgspec.Meta(ge=1, le=10)] = 2
    ttc_min_closing: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.5
    min_valid_fraction: Fraction = 0.2
    min_forward_speed_m_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.02
    balance_gain: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 1.0
    balance_deadband: Annotated[float, msgspec.Meta(ge=0.0, lt=1.0)] = 0.15
    balance_max_turn_rate: Annotated[float, msgspec.Meta(ge=0.0, le=2.0)] = 0.05
    steer_smoothing: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.3
    stereo_steer_weight: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.5
    map_resolution_m: Annotated[float, msgspec.Meta(ge=0.05, le=1.0), RESTART_ONLY] = 0.2
    map_size_m: Annotated[float, msgspec.Meta(ge=5.0, le=200.0), RESTART_ONLY] = 30.0
    map_forget: Fraction = 0.9
    map_range_scale_m: Positive = 2.5
    map_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 1.0
    hazard_timeout_s: Positive = 1.0
    pose_timeout_s: Positive = 1.0
    arc_count: Annotated[int, msgspec.Meta(ge=1, le=101)] = 15
    max_curvature: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.5
    arc_length_m: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 3.0
    half_width_m: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.8
    envelope_half_width_m: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.7
    front_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.8
    min_goodness: Fraction = 0.3
    clear_distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=20.0)] = 2.0
    stop_distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.4
    turn_radius_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 1.15
    obstacle_step_m: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.25
    scene_max_cubes: Annotated[int, msgspec.Meta(ge=0, le=20000)] = 400
    scene_radius_m: Annotated[float, msgspec.Meta(gt=0.0, le=100.0)] = 8.0


def _ttc_settings(p: SafeguardParams) -> dict[str, Any]:
    return {"window_s": p.ttc_window_s, "confirm_frames": p.ttc_confirm_frames,
            "min_valid_fraction": p.min_valid_fraction, "min_closing": p.ttc_min_closing}


def _arc_geometries(p: SafeguardParams) -> tuple[ArcGeometry, ArcGeometry]:
    """How the fan's arcs are swept (the planning swath) and how the commanded arc is (the wheels alone)."""
    sample_m = min(0.1, 0.5 * p.map_resolution_m)
    swath = ArcGeometry(length_m=p.arc_length_m, half_width_m=p.half_width_m, front_m=p.front_m, sample_m=sample_m)
    envelope = ArcGeometry(length_m=p.arc_length_m, half_width_m=min(p.envelope_half_width_m, p.half_width_m),
                           front_m=p.front_m, sample_m=sample_m)
    return swath, envelope


class Safeguard(Component):
    """Stops or steers the rover before it meets an obstacle. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = SafeguardParams

    flow = Input(FlowSummary, required=False, depth=16, overflow=Overflow.KEEP_ALL, doc="/of/summary")
    hazards = Input(HazardMap, required=False, depth=4, overflow=Overflow.KEEP_ALL, doc="/stereo/hazards")
    pose = Input(PoseInFrame, required=False, doc="/nav/pose")
    state = Input(NavState, required=False, doc="/nav/state")
    cmd = Input(LocomotionCommand, required=False, doc="/vehicle/locomotion_cmd: the motion being driven")
    mode = Input(ModeChange, required=False, doc="/fsw/mode: navigation stereo or of_only")

    avoidance = Output(Avoidance, topic="/safeguard/avoidance")
    nav_map = Output(NavigationMap, topic="/safeguard/map")
    scene = Output(SceneUpdate, topic="/safeguard/scene")

    ttc_s = Telemetry(float, units="s", doc="confirmed time to contact, min over recent frames; inf if none")
    divergence = Telemetry(float, units="1/frame", doc="flow divergence of the last summary")
    balance = Telemetry(float, doc="flow balance (right - left) / (right + left) of the last summary")
    hazard_ahead = Telemetry(bool, doc="the commanded arc is not clear, or time to contact is short")
    steer_bias = Telemetry(float, doc="-1..1, positive = steer left")
    stop = Telemetry(bool, doc="the safeguard asks for a stop")
    clear_arcs = Telemetry(int, doc="number of clear arcs in the fan")
    commanded_free_m = Telemetry(float, units="m", doc="free length ahead on the commanded arc; inf when no forward "
                                 "drive is commanded (stop, point turn, reverse)")
    map_known_cells = Telemetry(int, doc="cells of the navigation map observed so far")
    turn_clear = Telemetry(bool, doc="no mapped hazard within the disc a point turn sweeps")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        p = self.p
        self.ttc = TtcMonitor(**_ttc_settings(p))
        self.grid = TraversabilityGrid(resolution_m=p.map_resolution_m, size_m=p.map_size_m,
                                       recentre_margin_m=min(8.0, 0.3 * p.map_size_m), forget=p.map_forget,
                                       range_scale_m=p.map_range_scale_m)
        self.obstacles = TraversabilityGrid(resolution_m=p.map_resolution_m, size_m=p.map_size_m,
                                            recentre_margin_m=min(8.0, 0.3 * p.map_size_m), forget=p.map_forget,
                                            range_scale_m=p.map_range_scale_m)
        self.geometry, self.envelope = _arc_geometries(p)
        self.fan = arc_fan(p.arc_count, p.max_curvature)
        self.flow_bias = 0.0
        self.last_divergence = math.nan
        self.last_balance = math.nan
        self.last_hazard_t = -math.inf
        self.next_map_t = 0.0
        self.stopped_for = ""
        self.last_z = 0.0
        self.last_xy = (0.0, 0.0)

    @property
    def p(self) -> SafeguardParams:
        """The parameters in force (a SET_PARAM replaces `params`; nothing keeps a copy)."""
        assert isinstance(self.params, SafeguardParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        """Rebuild the arcs; the time-to-contact monitor and the maps keep what they have seen and take
        the new settings."""
        p = self.p
        fan = arc_fan(p.arc_count, p.max_curvature)
        self.geometry, self.envelope = _arc_geometries(p)
        self.fan = fan
        self.ttc.configure(**_ttc_settings(p))
        for grid in (self.grid, self.obstacles):
            grid.forget, grid.range_scale_m = p.map_forget, p.map_range_scale_m

    def step(self, ctx: StepContext) -> None:
        p = self.p
        pose = self._pose(ctx)
        cmd = ctx.latest(self.cmd)
        forward, turn_rate, commanded_k = self._motion(ctx, cmd)
        self._take_flow(ctx, forward, turn_rate)
        stereo_on = self._navigation(ctx) == "stereo"
        self._take_hazards(ctx, pose, stereo_on)

        min_ttc = self.ttc.min_ttc(ctx.t)
        map_fresh = stereo_on and ctx.t - self.last_hazard_t <= p.hazard_timeout_s
        arcs: list[float] = []
        free: list[float] = []
        commanded_free = math.inf
        turn_clear = True
        if pose is not None and self.grid.observations > 0:
            turn_clear = not blocked_within(self.obstacles, pose, p.turn_radius_m, min_goodness=0.5)
            arcs = list(self.fan)
            free = [float(f) for f in arc_free_lengths(self.grid, pose, arcs, geometry=self.geometry,
                                                       min_goodness=p.min_goodness)]
            if forward:
                commanded_free = float(arc_free_lengths(self.grid, pose, [commanded_k], geometry=self.envelope,
                                                        min_goodness=p.min_goodness)[0])
        clear = [k for k, f in zip(arcs, free, strict=True) if f >= p.clear_distance_m]

        source, reason = "", ""
        if min_ttc < p.ttc_stop_s:
            source, reason = "flow", f"time to contact {min_ttc:.1f} s < {p.ttc_stop_s:.1f} s"
        elif commanded_free < p.stop_distance_m:
            source, reason = "stereo", (f"hazard {commanded_free:.2f} m ahead of the front on the commanded "
                                        f"arc (curvature {commanded_k:+.2f} 1/m)")
        stop = bool(source)
        self._announce(ctx, source, reason)

        stereo_bias = free_space_steer(arcs, free) if arcs and not clear else 0.0
        bias = max(-1.0, min(1.0, self.flow_bias + p.stereo_steer_weight * stereo_bias))
        hazard = stop or commanded_free < p.clear_distance_m or min_ttc < 2.0 * p.ttc_stop_s
        ctx.emit(self.avoidance, Avoidance(
            timestamp=Time.from_ns(ctx.time_ns), stop=stop, stop_source=source, reason=reason, steer_bias=bias,
            clear_arcs=clear, arcs=arcs, arc_free_m=free, clear_distance_m=p.clear_distance_m, min_ttc_s=min_ttc,
            hazard_ahead=hazard, map_fresh=map_fresh, turn_clear=turn_clear))
        if p.map_rate_hz > 0 and ctx.t >= self.next_map_t and self.grid.observations > 0:
            self.next_map_t = ctx.t + 1.0 / p.map_rate_hz
            self._publish_map(ctx)
        ctx.tlm(self.ttc_s, min_ttc)
        ctx.tlm(self.divergence, self.last_divergence)
        ctx.tlm(self.balance, self.last_balance)
        ctx.tlm(self.hazard_ahead, hazard)
        ctx.tlm(self.steer_bias, bias)
        ctx.tlm(self.stop, stop)
        ctx.tlm(self.clear_arcs, len(clear))
        ctx.tlm(self.commanded_free_m, commanded_free)
        ctx.tlm(self.map_known_cells, self.grid.known_cells())
        ctx.tlm(self.turn_clear, turn_clear)

    # -- inputs --------------------------------------------------------------------------------------

    def _pose(self, ctx: StepContext) -> Pose2D | None:
        """The newest planar pose from /nav/pose or /nav/state, if recent enough."""
        candidates: list[tuple[float, Pose2D, float]] = []
        pose_msg = ctx.latest(self.pose)
        if pose_msg is not None and ctx.age_s(self.pose) <= self.p.pose_timeout_s:
            q = pose_msg.pose.orientation
            candidates.append((-ctx.age_s(self.pose), Pose2D(pose_msg.pose.position.x, pose_msg.pose.position.y,
                                                             yaw_from_quaternion(q.x, q.y, q.z, q.w)),
                               pose_msg.pose.position.z))
        state_msg = ctx.latest(self.state)
        if state_msg is not None and ctx.age_s(self.state) <= self.p.pose_timeout_s:
            qx, qy, qz, qw = state_msg.orientation
            candidates.append((-ctx.age_s(self.state), Pose2D(state_msg.position[0], state_msg.position[1],
                                                              yaw_from_quaternion(qx, qy, qz, qw)),
                               state_msg.position[2]))
        if not candidates:
            return None
        newest = max(candidates, key=lambda c: c[0])
        self.last_z = newest[2]
        self.last_xy = (newest[1].x, newest[1].y)
        return newest[1]

    def _motion(self, ctx: StepContext, cmd: LocomotionCommand | None) -> tuple[bool, float, float]:
        """(driving forward, commanded turn rate, commanded curvature) from the last locomotion command;
        without that input the rover is assumed to drive straight ahead."""
        if not ctx.connected(self.cmd):
            return True, 0.0, 0.0
        if cmd is None or cmd.mode == "stop":
            return False, 0.0, 0.0
        if cmd.mode == "point_turn":
            return False, abs(cmd.turn_rate_rad_s), 0.0
        forward = cmd.speed_m_s > self.p.min_forward_speed_m_s
        return forward, abs(cmd.speed_m_s * cmd.curvature_1_m), cmd.curvature_1_m if forward else 0.0

    def _take_flow(self, ctx: StepContext, forward: bool, turn_rate: float) -> None:
        p = self.p
        for summary in ctx.new(self.flow):
            self.ttc.add(summary.header.stamp_ns * 1e-9, summary.ttc_s, valid_fraction=summary.valid_fraction,
                         approaching_possible=forward)
            self.last_divergence = summary.divergence
            self.last_balance = summary.balance
            usable = forward and turn_rate <= p.balance_max_turn_rate and summary.valid_fraction >= p.min_valid_fraction
            target = balance_steer(summary.balance, gain=p.balance_gain, deadband=p.balance_deadband) if usable else 0.0
            self.flow_bias += p.steer_smoothing * (target - self.flow_bias)

    def _navigation(self, ctx: StepContext) -> str:
        mode = ctx.latest(self.mode)
        return mode.navigation if mode is not None else "stereo"

    def _take_hazards(self, ctx: StepContext, pose: Pose2D | None, stereo_on: bool) -> None:
        maps = ctx.new(self.hazards)
        if not maps or not stereo_on:
            return
        if pose is None:
            ctx.event(Severity.WARNING_LO, "hazard_map_without_pose", "hazard map dropped: no recent pose to place it")
            return
        for hazard in maps:
            self.grid.fuse(hazard.goodness, origin_x_m=hazard.origin_x_m, origin_y_m=hazard.origin_y_m,
                           resolution_m=hazard.resolution_m, pose=pose)
            step = np.asarray(hazard.step_m, dtype=np.float64)
            obstacle = np.where(np.isfinite(step), np.where(step > self.p.obstacle_step_m, 0.0, 1.0), np.nan)
            self.obstacles.fuse(obstacle, origin_x_m=hazard.origin_x_m, origin_y_m=hazard.origin_y_m,
                                resolution_m=hazard.resolution_m, pose=pose)
            self.last_hazard_t = ctx.t

    # -- outputs -------------------------------------------------------------------------------------

    def _announce(self, ctx: StepContext, source: str, reason: str) -> None:
        if source == self.stopped_for:
            return
        if source:
            ctx.event(Severity.WARNING_HI, "safeguard_stop", f"safeguard stop ({source}): {reason}", source=source)
        else:
            ctx.event(Severity.ACTIVITY_HI, "safeguard_clear", "safeguard: way ahead clear again")
        self.stopped_for = source

    def _publish_map(self, ctx: StepContext) -> None:
        g = self.grid
        stamp = Time.from_ns(ctx.time_ns)
        ctx.emit(self.nav_map, NavigationMap(timestamp=stamp, resolution_m=g.resolution_m, origin_x_m=g.origin_x,
                                             origin_y_m=g.origin_y, goodness_pct=g.to_percent()))
        rows, cols = np.nonzero(np.isfinite(g.goodness) & (g.goodness < self.p.min_goodness))
        cx = g.origin_x + (rows + 0.5) * g.resolution_m
        cy = g.origin_y + (cols + 0.5) * g.resolution_m
        distance = np.hypot(cx - self.last_xy[0], cy - self.last_xy[1])
        nearest = np.argsort(distance, kind="stable")[: self.p.scene_max_cubes]
        nearest = nearest[distance[nearest] <= self.p.scene_radius_m]
        rows, cols = rows[nearest], cols[nearest]
        size = Vector3(g.resolution_m, g.resolution_m, 0.05)
        red = Color(0.9, 0.15, 0.1, 0.6)
        cubes = [CubePrimitive(pose=Pose(position=Vector3(g.origin_x + (i + 0.5) * g.resolution_m,
                                                          g.origin_y + (j + 0.5) * g.resolution_m, self.last_z)),
                               size=size, color=red) for i, j in zip(rows.tolist(), cols.tolist(), strict=True)]
        entity = SceneEntity(timestamp=stamp, frame_id="world", id="safeguard_hazards", cubes=cubes)
        ctx.emit(self.scene, SceneUpdate(entities=[entity]))
