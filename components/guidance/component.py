"""Guidance and locomotion control: follow the operator's trajectory (or the planned path) to the goal.

Each ctrl step (10 Hz) it takes the localisation estimate (`/nav/pose` or `/nav/state`) and commands
the rover on `/vehicle/locomotion_cmd` (drive with speed and curvature; point turn when the aim point
is far off the heading; stop), by the operation mode of `/fsw/mode`:

- direct_control: pure pursuit along start + waypoints + goal; a safeguard stop holds the rover until
  `guidance.RESUME` (or a mode change): there is no path planning in this mode;
- safeguarded: the same trajectory checked against the safeguard's map and arcs: where the trajectory
  ahead crosses a mapped obstacle, A* plans a local detour that rejoins it beyond; the clear arc
  nearest the pure-pursuit one is driven (kept within `corridor_m` of the trajectory when possible); when nothing
  is clear, or optical flow says contact is near, stop, then evade (turn away, drive a little, resume;
  back up first when a hazard lies within the disc a point turn sweeps, and never turn in place there);
- science_target_reaching: as safeguarded, aiming at the tracked target when it is in view
  (`/tracker/target`), stopping when its range is down to `stop_range_m`;
- long_range_traverse: grid A* over the safeguard's navigation map to the next waypoint (coarse route)
  or the goal, replanned every `replan_period_s`, then followed as above.

With `step_length_m` > 0 any mode drives in the long range traverse's stop-and-go cadence
(components.guidance.cadence): a step of that length, `observe_s` standing still ("observing": the
frames of the observation are taken at rest), the next step. Off by default.

A stop requested by FDIR (`/fdir/response`) is obeyed in the same step and held until FDIR clears it.
Every mode stops at the goal (within its tolerance). Locomotion monitoring telemetry: `cross_track_m`
(from the reference path), `heading_error_deg`, `tilt_deg` (max |roll|, |pitch|), `distance_to_goal_m`,
`state`. The path goes to Foxglove as a SceneUpdate on `/guidance/path` (1 Hz); the stops guidance
decides itself go to `/fsw/stops`. Rate group: ctrl.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Annotated, Literal

import msgspec
import numpy as np

from components.frames import wrap_angle
from components.guidance.arcs import free_length_at, select_arc
from components.guidance.cadence import StopAndGo
from components.guidance.geometry import RoverPose
from components.guidance.path import Path, PurePursuit, PursuitCommand, PursuitSettings, heading_error
from components.guidance.planner import GridFrame, PlannerSettings, cost_grid, plan_path
from components.modes.messages import ModeFunctions
from components.safeguard.messages import Avoidance, NavigationMap
from fsw.component import Component, Input, Output, Telemetry, command
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.foxglove import (
    Color,
    LinePrimitive,
    Point3,
    Pose,
    PoseInFrame,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Time,
    Vector3,
)
from fsw.msgs.mission import ModeChange, StopCommanded
from fsw.msgs.nav import NavState, TargetTrack
from fsw.msgs.vehicle import LocomotionCommand
from fsw.params import Params

Positive = Annotated[float, msgspec.Meta(gt=0.0)]
Degrees = Annotated[float, msgspec.Meta(gt=0.0, le=180.0)]

PLANNING_MODES = ("safeguarded", "science_target_reaching", "long_range_traverse")
MODES = ("direct_control", *PLANNING_MODES)
TERMINAL = ("goal_reached", "target_reached")


class GuidanceParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """The operator's trajectory: `start` (x, y, yaw_deg; None = the first pose), `waypoints` [(x, y)],
    `goal` (x, y, tolerance_m), `target` (x, y) for science_target_reaching; designations on
    `/fsw/functions` replace `goal`/`target`. `mode` is used until `/fsw/mode` says otherwise."""

    mode: Literal["direct_control", "safeguarded", "science_target_reaching", "long_range_traverse"] = "direct_control"
    start: tuple[float, float, float] | None = None
    waypoints: list[tuple[float, float]] = []
    goal: tuple[float, float, float] | None = None
    target: tuple[float, float] | None = None
    speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.15
    min_speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.04
    turn_rate_rad_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.25
    max_curvature: Annotated[float, msgspec.Meta(gt=0.0, le=5.0)] = 0.5
    lookahead_m: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 2.0
    turn_enter_deg: Degrees = 50.0
    turn_exit_deg: Degrees = 10.0
    slowdown_distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=20.0)] = 1.0
    waypoint_tolerance_m: Positive = 0.3
    goal_arrival_fraction: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.3
    """Inside the goal tolerance, drive on until this fraction of it or the closest approach (the distance
    grows again), so that a pose error up to the rest of the tolerance still ends inside it."""
    subgoal_radius_m: Positive = 2.0
    stop_range_m: Annotated[float, msgspec.Meta(gt=0.0, lt=2.0)] = 1.8
    target_timeout_s: Positive = 1.0
    pose_timeout_s: Positive = 1.0
    avoidance_timeout_s: Positive = 0.5
    arc_clear_m: Annotated[float, msgspec.Meta(ge=0.0, le=20.0)] = 2.0
    corridor_m: Annotated[float, msgspec.Meta(gt=0.0, le=20.0)] = 1.2
    hazard_hold_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 1.0
    evade_turn_deg: Degrees = 30.0
    evade_max_turn_deg: Degrees = 150.0
    evade_distance_m: Annotated[float, msgspec.Meta(ge=0.0, le=20.0)] = 1.0
    evade_back_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.6
    max_evasions: Annotated[int, msgspec.Meta(ge=0, le=100)] = 4
    evasion_reset_m: Positive = 3.0
    replan_period_s: Annotated[float, msgspec.Meta(gt=0.0, le=600.0)] = 2.0
    detour_check_s: Annotated[float, msgspec.Meta(gt=0.0, le=60.0)] = 0.5
    check_ahead_m: Annotated[float, msgspec.Meta(gt=0.0, le=50.0)] = 5.0
    rejoin_margin_m: Annotated[float, msgspec.Meta(ge=0.0, le=20.0)] = 1.5
    planner_cell_m: Annotated[float, msgspec.Meta(ge=0.05, le=2.0)] = 0.4
    planner_inflate_m: Annotated[float, msgspec.Meta(ge=0.0, le=5.0)] = 0.9
    planner_unknown_cost: Annotated[float, msgspec.Meta(ge=1.0, le=10.0)] = 1.5
    map_timeout_s: Positive = 5.0
    path_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 1.0
    step_length_m: Annotated[float, msgspec.Meta(ge=0.0, le=50.0)] = 0.0
    """Stop-and-go cadence (components.guidance.cadence): drive this far, stop for `observe_s`, go on.
    0 (the default): drive continuously."""
    observe_s: Annotated[float, msgspec.Meta(ge=0.0, le=600.0)] = 3.0
    """Time standing still at each stop of the cadence: settling plus the frames taken at rest (at
    least one NavCam period more than the settling)."""
    step_turn_deg: Annotated[float, msgspec.Meta(gt=0.0, le=180.0)] = 15.0
    """A cadence step also ends after this much heading change (point turns drive no distance): the
    frames of one step must overlap (MER ran VO at least every 18 deg)."""

    def __post_init__(self) -> None:
        if self.turn_exit_deg > self.turn_enter_deg:
            raise ValueError(f"turn_exit_deg: {self.turn_exit_deg} must not exceed turn_enter_deg "
                             f"({self.turn_enter_deg})")


def _pursuit_settings(p: GuidanceParams) -> PursuitSettings:
    return PursuitSettings(lookahead_m=p.lookahead_m, max_curvature=p.max_curvature,
                           turn_enter_rad=math.radians(p.turn_enter_deg), turn_exit_rad=math.radians(p.turn_exit_deg))


def _planner_settings(p: GuidanceParams) -> PlannerSettings:
    return PlannerSettings(inflate_m=p.planner_inflate_m, cell_m=p.planner_cell_m, unknown_cost=p.planner_unknown_cost)


def _trajectory(p: GuidanceParams) -> tuple[object, ...]:
    """The parameters that define the operator's trajectory (a change restarts the path)."""
    return p.mode, p.start, tuple(p.waypoints), p.goal, p.target


@dataclass(frozen=True, eq=False)
class _MapGrid:
    """A navigation map as guidance uses it: goodness, where it lies, and the planner's cost grid."""

    key: tuple[int, int]
    goodness: np.ndarray
    frame: GridFrame
    cost: np.ndarray

    def blocked(self, x: float, y: float) -> bool:
        """Within the rover's half width of an obstacle (off the map: not known to be blocked)."""
        i, j = (int(round(v)) for v in self.frame.cell_of(x, y))
        rows, cols = self.cost.shape
        return 0 <= i < rows and 0 <= j < cols and not math.isfinite(self.cost[i, j])


class ResumeArgs(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    """No arguments: release a latched hazard stop or a blocked state."""


class Guidance(Component):
    """Trajectory following, hazard avoidance, planning and locomotion monitoring. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = GuidanceParams

    pose = Input(PoseInFrame, required=False, doc="/nav/pose")
    state_in = Input(NavState, required=False, doc="/nav/state (pose with attitude)")
    mode = Input(ModeChange, required=False, doc="/fsw/mode")
    functions = Input(ModeFunctions, required=False, doc="/fsw/functions: goal and target designations")
    fdir = Input(FdirResponse, required=False, doc="/fdir/response: stop_requested")
    avoidance = Input(Avoidance, required=False, doc="/safeguard/avoidance")
    nav_map = Input(NavigationMap, required=False, doc="/safeguard/map (long range planning)")
    target = Input(TargetTrack, required=False, doc="/tracker/target")

    cmd = Output(LocomotionCommand, topic="/vehicle/locomotion_cmd")
    path = Output(SceneUpdate, topic="/guidance/path")
    stops = Output(StopCommanded, topic="/fsw/stops")

    cross_track_m = Telemetry(float, units="m", doc="distance from the reference path")
    heading_error_deg = Telemetry(float, units="deg", doc="heading minus the path direction")
    tilt_deg = Telemetry(float, units="deg", doc="max(|roll|, |pitch|) of the body")
    distance_to_goal_m = Telemetry(float, units="m", doc="straight distance to the goal (end of the path)")
    state = Telemetry(str, doc="what guidance is doing")
    speed_cmd_m_s = Telemetry(float, units="m/s", doc="commanded speed")
    curvature_cmd_1_m = Telemetry(float, units="1/m", doc="commanded curvature (positive = left)")
    target_range_m = Telemetry(float, units="m", doc="tracked target range (inf when not in view)")
    evasions = Telemetry(int, doc="evasive manoeuvres in a row")
    replans = Telemetry(int, doc="paths planned so far (long range)")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        p = self.p
        self.settings = _pursuit_settings(p)
        self.planner = _planner_settings(p)
        self.trajectory_applied = _trajectory(p)
        self.current_mode: str = p.mode
        self.goal = p.goal
        self.target_xy = p.target
        self.pursuit: PurePursuit | None = None
        self.reference: Path | None = None
        self.map_cache: _MapGrid | None = None
        self.next_check_t = -math.inf
        self.subgoal = 0
        self.next_plan_t = -math.inf
        self.replan_count = 0
        self.status = "waiting_pose"
        self.latched = ""
        self.hazard_since = -math.inf
        self.goal_distance_before = math.inf
        self.evade_phase = ""
        self.evade_dir = 1.0
        self.evade_yaw0 = 0.0
        self.evade_xy = (0.0, 0.0)
        self.backed_up = False
        self.evasion_count = 0
        self.progress_xy: tuple[float, float] | None = None
        self.first_pose: RoverPose | None = None
        self.command_id = 0
        self.last_mode_cmd = ""
        self.next_path_t = 0.0
        self.cadence = StopAndGo(p.step_length_m, p.observe_s, p.step_turn_deg)

    @property
    def p(self) -> GuidanceParams:
        """The parameters in force (a SET_PARAM replaces `params`; nothing keeps a copy)."""
        assert isinstance(self.params, GuidanceParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        """Rebuild what is derived from the parameters; a changed trajectory (mode, start, waypoints,
        goal, target) restarts the path as a new designation does."""
        p = self.p
        self.settings = _pursuit_settings(p)
        self.cadence.step_length_m, self.cadence.observe_s = p.step_length_m, p.observe_s
        self.cadence.step_turn_deg = p.step_turn_deg
        if self.pursuit is not None:
            self.pursuit.settings = self.settings
        planner = _planner_settings(p)
        if planner != self.planner:
            self.planner, self.map_cache = planner, None
        trajectory = _trajectory(p)
        if trajectory == self.trajectory_applied:
            return
        mode, _, _, goal, target = self.trajectory_applied
        self.trajectory_applied = trajectory
        self.current_mode = p.mode if p.mode != mode else self.current_mode
        self.goal = p.goal if p.goal != goal else self.goal
        self.target_xy = p.target if p.target != target else self.target_xy
        self._reset(ctx, "trajectory parameters changed")

    # -- the step ------------------------------------------------------------------------------------

    def step(self, ctx: StepContext) -> None:
        p = self.p
        self._take_mode(ctx)
        pose = self._pose(ctx)
        fdir = ctx.latest(self.fdir)
        if pose is None:
            self._set_status(ctx, "waiting_pose")
            self._emit(ctx, "stop")
            return
        if self.first_pose is None:
            self.first_pose = pose
        ctx.tlm(self.tilt_deg, pose.tilt_deg)
        if self.pursuit is None:
            self._build_path(ctx, pose)
        if self.current_mode == "long_range_traverse" and self.pursuit is not None and ctx.t >= self.next_plan_t:
            self._plan(ctx, pose)
        elif self.current_mode in ("safeguarded", "science_target_reaching"):
            self._check_detour(ctx, pose)
        track = self._target(ctx)
        ctx.tlm(self.target_range_m, track.range_m if track is not None else math.inf)
        if self.pursuit is None:
            self._set_status(ctx, "idle")
            self._emit(ctx, "stop")
            return
        order = self.pursuit.update(pose)
        if self._short_of_goal(pose):
            self.pursuit = PurePursuit(self.reference, self.settings) if self.reference is not None else None
            if self.pursuit is None:
                self.next_plan_t = -math.inf
                self._build_path(ctx, pose)
            assert self.pursuit is not None
            ctx.event(Severity.ACTIVITY_LO, "path_end_short", "planned path ends short of the goal: back on the "
                      "operator's trajectory" if self.reference is not None else "planned path ends short: replanned")
            order = self.pursuit.update(pose)
        self._monitor(ctx, pose, order)
        if p.path_rate_hz > 0 and ctx.t >= self.next_path_t:
            self.next_path_t = ctx.t + 1.0 / p.path_rate_hz
            self._publish_path(ctx, pose)
        ctx.tlm(self.evasions, self.evasion_count)
        ctx.tlm(self.replans, self.replan_count)

        if fdir is not None and fdir.stop_requested:
            self._set_status(ctx, "fdir_stop", f"FDIR {fdir.response}: {fdir.fault_kind or fdir.actionpoint}")
            self._emit(ctx, "stop")
            return
        if self.status in TERMINAL:
            self._emit(ctx, "stop")
            return
        if self._arrived(ctx, pose, track):
            self._emit(ctx, "stop")
            return
        if self.cadence.hold(ctx.t, pose.x, pose.y, pose.yaw):
            self._set_status(ctx, "observing", f"stop-and-go: step {self.cadence.steps_done} driven "
                             f"({p.step_length_m:g} m or {p.step_turn_deg:g} deg), {p.observe_s:g} s still")
            self._emit(ctx, "stop")
            return
        self._drive(ctx, pose, order, track)

    # -- inputs --------------------------------------------------------------------------------------

    def _take_mode(self, ctx: StepContext) -> None:
        change = ctx.latest(self.mode)
        designation = ctx.latest(self.functions)
        mode = change.mode if change is not None and change.mode in MODES else self.current_mode
        goal, target = self.goal, self.target_xy
        if designation is not None:
            goal = designation.goal if designation.goal is not None else goal
            target = designation.target if designation.target is not None else target
        if mode != self.current_mode or goal != self.goal or target != self.target_xy:
            why = f"mode {mode}" if mode != self.current_mode else "new designation"
            self.current_mode, self.goal, self.target_xy = mode, goal, target
            self._reset(ctx, why)

    def _reset(self, ctx: StepContext, why: str) -> None:
        """Start afresh (new mode or designation): rebuild the path, drop latches and evasions."""
        self.pursuit = None
        self.reference = None
        self.next_check_t = -math.inf
        self.subgoal = 0
        self.next_plan_t = -math.inf
        self.latched = ""
        self.evade_phase = ""
        self.evasion_count = 0
        if self.status in TERMINAL or self.status in ("hazard_stop", "blocked", "evading"):
            self.status = "tracking"
        ctx.event(Severity.ACTIVITY_LO, "guidance_reset", f"guidance restarts the path: {why}", mode=self.current_mode)

    def _pose(self, ctx: StepContext) -> RoverPose | None:
        """The newest recent pose from /nav/pose or /nav/state."""
        best: tuple[float, RoverPose] | None = None
        pose_msg = ctx.latest(self.pose)
        if pose_msg is not None and ctx.age_s(self.pose) <= self.p.pose_timeout_s:
            q = pose_msg.pose.orientation
            pos = pose_msg.pose.position
            best = (ctx.age_s(self.pose), RoverPose.from_quaternion(pos.x, pos.y, pos.z, (q.x, q.y, q.z, q.w)))
        state_msg = ctx.latest(self.state_in)
        if state_msg is not None and ctx.age_s(self.state_in) <= self.p.pose_timeout_s:
            age = ctx.age_s(self.state_in)
            if best is None or age < best[0]:
                x, y, z = state_msg.position
                best = (age, RoverPose.from_quaternion(x, y, z, state_msg.orientation))
        return best[1] if best is not None else None

    def _target(self, ctx: StepContext) -> TargetTrack | None:
        """The tracked target when in view (ok, finite range, recent) and the mode tracks targets."""
        track = ctx.latest(self.target)
        if (self.current_mode != "science_target_reaching" or track is None or not track.ok
                or not math.isfinite(track.range_m) or ctx.age_s(self.target) > self.p.target_timeout_s):
            return None
        return track

    def _fresh_avoidance(self, ctx: StepContext) -> Avoidance | None:
        advice = ctx.latest(self.avoidance)
        if advice is None or ctx.age_s(self.avoidance) > self.p.avoidance_timeout_s:
            return None
        return advice

    # -- the path ------------------------------------------------------------------------------------

    def _route(self, pose: RoverPose) -> list[tuple[float, float]]:
        """The operator's trajectory: start, waypoints, then the goal (or the target's stand-off point)."""
        p = self.p
        first = self.first_pose or pose
        start = (p.start[0], p.start[1]) if p.start is not None else (first.x, first.y)
        route = [start, *p.waypoints]
        if self.goal is not None:
            route.append((self.goal[0], self.goal[1]))
        elif self.current_mode == "science_target_reaching" and self.target_xy is not None:
            tx, ty = self.target_xy
            px, py = route[-1]
            d = math.hypot(tx - px, ty - py)
            if d > p.stop_range_m:
                route.append((tx - p.stop_range_m * (tx - px) / d, ty - p.stop_range_m * (ty - py) / d))
        return route

    def _build_path(self, ctx: StepContext, pose: RoverPose) -> None:
        route = self._route(pose)
        if len(route) < 2 and self.current_mode != "long_range_traverse":
            return
        if self.current_mode == "long_range_traverse":
            if self.goal is None:
                return
            self.next_plan_t = -math.inf
            self._plan(ctx, pose)
            return
        self.reference = Path(route)
        self.pursuit = PurePursuit(self.reference, self.settings)
        ctx.event(Severity.ACTIVITY_LO, "path_set", f"following {len(route)} points, {self.pursuit.path.length:.1f} m",
                  mode=self.current_mode)

    def _subgoals(self) -> list[tuple[float, float]]:
        assert self.goal is not None
        return [*self.p.waypoints, (self.goal[0], self.goal[1])]

    def _plan(self, ctx: StepContext, pose: RoverPose) -> None:
        """Long range: A* from the pose to the current subgoal over the latest map, then the rest."""
        p = self.p
        self.next_plan_t = ctx.t + p.replan_period_s
        subgoals = self._subgoals()
        while (self.subgoal < len(subgoals) - 1
               and math.hypot(subgoals[self.subgoal][0] - pose.x, subgoals[self.subgoal][1] - pose.y)
               <= p.subgoal_radius_m):
            self.subgoal += 1
        aim = subgoals[self.subgoal]
        points: list[tuple[float, float]] = [(pose.x, pose.y), aim]
        how = "straight (no map)"
        grid = self._map_grid(ctx, pose)
        if grid is not None:
            points = plan_path(grid.goodness, grid.frame, (pose.x, pose.y), aim, self.planner)
            how = "A*"
        route = points + subgoals[self.subgoal + 1:]
        self.pursuit = PurePursuit(Path(route), self.settings)
        self.replan_count += 1
        ctx.event(Severity.DIAGNOSTIC, "path_planned", f"planned {how} to subgoal {self.subgoal} "
                  f"({aim[0]:.1f}, {aim[1]:.1f}): {self.pursuit.path.length:.1f} m", subgoal=self.subgoal)

    def _short_of_goal(self, pose: RoverPose) -> bool:
        """At the end of a planned path (detour or A*) that stops short of the goal (best effort)."""
        goal = self._goal_xy()
        if goal is None or self.pursuit is None or self.pursuit.path is self.reference:
            return False
        end = self.pursuit.path.end
        at_end = math.hypot(end[0] - pose.x, end[1] - pose.y) <= self.p.waypoint_tolerance_m
        return at_end and math.hypot(end[0] - goal[0], end[1] - goal[1]) > 1e-6

    def _map_grid(self, ctx: StepContext, pose: RoverPose) -> _MapGrid | None:
        """The latest navigation map (goodness 0..1, NaN unknown, and its cost grid) if it is recent and
        the rover stands on it."""
        nav_map = ctx.latest(self.nav_map)
        if nav_map is None or ctx.age_s(self.nav_map) > self.p.map_timeout_s:
            return None
        key = (nav_map.header.seq, nav_map.header.stamp_ns)
        if self.map_cache is None or self.map_cache.key != key:
            goodness = np.where(nav_map.goodness_pct > 100, np.nan, nav_map.goodness_pct / 100.0)
            frame = GridFrame(nav_map.origin_x_m, nav_map.origin_y_m, nav_map.resolution_m)
            self.map_cache = _MapGrid(key, goodness, frame, cost_grid(goodness, frame.resolution_m, self.planner))
        i, j = self.map_cache.frame.cell_of(pose.x, pose.y)
        rows, cols = self.map_cache.goodness.shape
        return self.map_cache if (0 <= i < rows - 0.5 and 0 <= j < cols - 0.5) else None

    def _check_detour(self, ctx: StepContext, pose: RoverPose) -> None:
        """Safeguarded / science: when the path ahead crosses a mapped obstacle (grown by the rover's half
        width), plan a local detour with A* to the operator's trajectory beyond it, and follow that."""
        p = self.p
        if self.pursuit is None or self.reference is None or ctx.t < self.next_check_t:
            return
        self.next_check_t = ctx.t + p.detour_check_s
        grid = self._map_grid(ctx, pose)
        if grid is None:
            return
        path = self.pursuit.path
        start = self.pursuit.progress_s
        ahead = np.arange(start, min(start + p.check_ahead_m, path.length), 0.1)
        blocked = [s for s in ahead if grid.blocked(*path.point_at(float(s)))]
        if not blocked:
            return
        ref = self.reference
        s_ref = ref.project(*path.point_at(float(blocked[-1]))).s
        s_free = s_ref
        while s_free < ref.length and grid.blocked(*ref.point_at(s_free)):
            s_free += 0.1
        s_rejoin = min(ref.length, s_free + p.rejoin_margin_m)
        rejoin = ref.point_at(s_rejoin)
        detour = plan_path(grid.goodness, grid.frame, (pose.x, pose.y), rejoin, self.planner)
        rest = [(float(x), float(y)) for x, y, s in zip(ref.vertices[:, 0], ref.vertices[:, 1], ref.cumulative,
                                                        strict=True) if s > s_rejoin + 1e-6]
        self.pursuit = PurePursuit(Path(detour + rest), self.settings)
        self.replan_count += 1
        ctx.event(Severity.ACTIVITY_LO, "detour_planned", f"path blocked {blocked[0] - start:.1f} m ahead: detour of "
                  f"{Path(detour).length:.1f} m rejoining the trajectory at ({rejoin[0]:.1f}, {rejoin[1]:.1f})")

    # -- monitoring and arrival ------------------------------------------------------------------------

    def _goal_xy(self) -> tuple[float, float] | None:
        if self.goal is not None:
            return self.goal[0], self.goal[1]
        return self.pursuit.path.end if self.pursuit is not None else None

    def _monitor(self, ctx: StepContext, pose: RoverPose, order: PursuitCommand) -> None:
        goal = self._goal_xy()
        ctx.tlm(self.cross_track_m, abs(order.projection.cross_track_m))
        ctx.tlm(self.heading_error_deg, math.degrees(heading_error(pose, order.projection)))
        ctx.tlm(self.distance_to_goal_m, math.hypot(goal[0] - pose.x, goal[1] - pose.y) if goal else math.inf)

    def _arrived(self, ctx: StepContext, pose: RoverPose, track: TargetTrack | None) -> bool:
        """Goal within tolerance, end of a goal-less trajectory, or, with no explicit goal, the target at
        stop range (then only its range counts: the stand-off point is a guess). An explicit goal is the
        operators' stand-off point and wins: the tracker's range is biased by the ground in its box, and
        stopping on it left `default` 0.5-0.6 m short of a 0.5 m goal."""
        if track is not None and self.goal is None and track.range_m <= self.p.stop_range_m:
            self._stop_for(ctx, "target_reached", f"science target at {track.range_m:.2f} m "
                           f"(stop range {self.p.stop_range_m:.2f} m)")
            return True
        if track is not None and self.goal is None:
            return False
        goal = self._goal_xy()
        if goal is None:
            return False
        tolerance = self.goal[2] if self.goal is not None else self.p.waypoint_tolerance_m
        distance = math.hypot(goal[0] - pose.x, goal[1] - pose.y)
        closest = distance > self.goal_distance_before
        self.goal_distance_before = distance
        if distance <= self.p.goal_arrival_fraction * tolerance or (distance <= tolerance and closest):
            self._stop_for(ctx, "goal_reached", f"goal reached: {distance:.2f} m from ({goal[0]:.2f}, {goal[1]:.2f})")
            return True
        return False

    # -- driving ---------------------------------------------------------------------------------------

    def _drive(self, ctx: StepContext, pose: RoverPose, order: PursuitCommand, track: TargetTrack | None) -> None:
        p = self.p
        planning = self.current_mode in PLANNING_MODES
        advice = self._fresh_avoidance(ctx)
        if self.latched == "hazard" and ctx.t - self.hazard_since >= p.hazard_hold_s:
            self.latched = ""
            self._start_evasion(ctx, pose, advice, order)
        elif self.latched:
            self._set_status(ctx, "blocked" if self.latched == "blocked" else "hazard_stop")
            self._emit(ctx, "stop")
            return
        if advice is not None and advice.stop and not planning:
            self._stop_for(ctx, "hazard_stop", f"safeguard: {advice.reason} (direct control: RESUME to go on)")
            self.latched = "direct"
            self._emit(ctx, "stop")
            return
        if advice is not None and advice.stop and advice.stop_source == "flow" and self.evade_phase != "turn":
            self._hazard(ctx, f"safeguard: {advice.reason}", advice)
            return
        if self.evade_phase:
            self._evade(ctx, pose, advice, order)
            return
        desired, aim_distance = order.curvature, order.remaining_m
        if order.turn:
            if self._can_turn(advice):
                self._set_status(ctx, "turning")
                self._turn(ctx, order.alpha)
                return
            desired = math.copysign(p.max_curvature, order.alpha)
        if track is not None:
            desired = max(-p.max_curvature, min(p.max_curvature,
                                                2.0 * math.sin(track.bearing_rad) / max(track.range_m, 1e-3)))
            aim_distance = track.range_m - p.stop_range_m
        required = min(p.arc_clear_m, max(0.3, aim_distance + 0.3))
        if planning and advice is not None and not advice.map_fresh:
            desired = max(-p.max_curvature, min(p.max_curvature, desired + advice.steer_bias * p.max_curvature))
        curvature = desired
        if planning and advice is not None and advice.arcs:
            allowed = self._corridor(pose, advice.arcs) if self.current_mode != "long_range_traverse" else None
            chosen = select_arc(advice.arcs, advice.arc_free_m, desired, required_m=required,
                                steer_bias=advice.steer_bias, allowed=allowed)
            if chosen is None:
                self._hazard(ctx, f"no clear arc for {required:.1f} m ahead", advice)
                return
            curvature = chosen
        if advice is not None and advice.stop and free_length_at(curvature, advice.arcs, advice.arc_free_m) < required:
            self._hazard(ctx, f"safeguard: {advice.reason}", advice)
            return
        self._set_status(ctx, "driving" if abs(curvature - desired) < 1e-6 else "avoiding")
        self._note_progress(pose)
        slow = aim_distance / max(p.slowdown_distance_m, 1e-6)
        speed = p.speed_m_s * min(1.0, max(p.min_speed_m_s / p.speed_m_s, slow))
        self._emit(ctx, "drive", speed=speed, curvature=curvature)

    def _corridor(self, pose: RoverPose, arcs: list[float]) -> list[bool]:
        """Per arc: does its end (lookahead along it) stay within `corridor_m` of the path followed, or
        come closer to it than the rover is now?"""
        assert self.pursuit is not None
        path = self.pursuit.path
        s0 = self.pursuit.progress_s
        now = abs(path.project(pose.x, pose.y, from_s=s0, window_m=self.settings.window_m).cross_track_m)
        length = self.p.lookahead_m
        allowed = []
        for k in arcs:
            if abs(k) < 1e-9:
                bx, by = length, 0.0
            else:
                bx, by = math.sin(k * length) / k, (1.0 - math.cos(k * length)) / k
            wx, wy = pose.to_world(bx, by)
            off = abs(path.project(wx, wy, from_s=s0, window_m=self.settings.window_m).cross_track_m)
            allowed.append(off <= self.p.corridor_m or off < now)
        return allowed

    def _note_progress(self, pose: RoverPose) -> None:
        """Forget past evasions once the rover has driven `evasion_reset_m` without a new one."""
        if self.progress_xy is None:
            self.progress_xy = (pose.x, pose.y)
        elif math.hypot(pose.x - self.progress_xy[0], pose.y - self.progress_xy[1]) >= self.p.evasion_reset_m:
            self.progress_xy = (pose.x, pose.y)
            self.evasion_count = 0

    def _can_turn(self, advice: Avoidance | None) -> bool:
        """A point turn is allowed unless the map shows a hazard within the disc it sweeps."""
        return advice is None or not advice.arcs or advice.turn_clear

    def _turn(self, ctx: StepContext, angle: float) -> None:
        rate = min(self.p.turn_rate_rad_s, max(0.05, abs(angle)))
        self._emit(ctx, "point_turn", turn_rate=math.copysign(rate, angle))

    # -- hazards and evasion ---------------------------------------------------------------------------

    def _hazard(self, ctx: StepContext, why: str, advice: Avoidance | None) -> None:
        """Stop and hold; the evasion starts after `hazard_hold_s`."""
        self.evade_phase = ""
        self.evasion_count += 1
        self.progress_xy = None
        if self.evasion_count > self.p.max_evasions:
            self._stop_for(ctx, "blocked", f"{why}; {self.p.max_evasions} evasions did not get past it "
                           "(RESUME to retry)")
            self.latched = "blocked"
        else:
            self._stop_for(ctx, "hazard_stop", why)
            self.latched = "hazard"
            self.hazard_since = ctx.t
            bias = advice.steer_bias if advice is not None else 0.0
            if abs(bias) > 0.05 and self.evasion_count == 1:
                self.evade_dir = math.copysign(1.0, bias)
        self._emit(ctx, "stop")

    def _start_evasion(self, ctx: StepContext, pose: RoverPose, advice: Avoidance | None,
                       order: PursuitCommand) -> None:
        if self.evasion_count == 1 and (advice is None or abs(advice.steer_bias) <= 0.05):
            self.evade_dir = math.copysign(1.0, order.curvature) if abs(order.curvature) > 1e-3 else 1.0
        self.evade_phase = "turn"
        self.evade_yaw0 = pose.yaw
        self.backed_up = False
        self._set_status(ctx, "evading", f"turning {'left' if self.evade_dir > 0 else 'right'}")

    def _evade(self, ctx: StepContext, pose: RoverPose, advice: Avoidance | None, order: PursuitCommand) -> None:
        """Turn away (until a clear arc shows, or `evade_turn_deg` without a map), then drive a little."""
        p = self.p
        turned = abs(wrap_angle(pose.yaw - self.evade_yaw0))
        has_arcs = advice is not None and bool(advice.arcs)
        if self.evade_phase == "back":
            backed = math.hypot(pose.x - self.evade_xy[0], pose.y - self.evade_xy[1])
            if backed < p.evade_back_m:
                self._set_status(ctx, "evading")
                self._emit(ctx, "drive", speed=-max(p.min_speed_m_s, 0.5 * p.speed_m_s), curvature=0.0)
                return
            self.evade_phase = "turn"
            self.evade_yaw0 = pose.yaw
            self.backed_up = True
        if self.evade_phase == "turn" and not self._can_turn(advice):
            if self.backed_up:
                self._hazard(ctx, "no room to turn in place, even after backing up", advice)
                return
            self.evade_phase = "back"
            self.evade_xy = (pose.x, pose.y)
            self._set_status(ctx, "evading", "backing up: no room to turn")
            self._emit(ctx, "drive", speed=-max(p.min_speed_m_s, 0.5 * p.speed_m_s), curvature=0.0)
            return
        if self.evade_phase == "turn":
            clear = has_arcs and advice is not None and any(f >= p.arc_clear_m for f in advice.arc_free_m)
            found_way = turned >= math.radians(10.0) and clear
            turned_enough = not has_arcs and turned >= math.radians(p.evade_turn_deg)
            if found_way or turned_enough:
                self._begin_evade_drive(pose)
            elif turned >= math.radians(p.evade_max_turn_deg):
                self._stop_for(ctx, "blocked", f"turned {math.degrees(turned):.0f} deg and found no clear way "
                               "(RESUME to retry)")
                self.latched = "blocked"
                self.evade_phase = ""
                self._emit(ctx, "stop")
                return
            else:
                self._set_status(ctx, "evading")
                self._turn(ctx, self.evade_dir * math.pi)
                return
        driven = math.hypot(pose.x - self.evade_xy[0], pose.y - self.evade_xy[1])
        if driven >= p.evade_distance_m:
            self.evade_phase = ""
            self.pursuit = None if self.current_mode == "long_range_traverse" else self.pursuit
            if self.pursuit is None:
                self.next_plan_t = -math.inf
                self._build_path(ctx, pose)
            self._set_status(ctx, "tracking")
            self._emit(ctx, "stop")
            return
        curvature = 0.0
        if has_arcs and advice is not None:
            chosen = select_arc(advice.arcs, advice.arc_free_m, 0.0, required_m=min(p.arc_clear_m, p.evade_distance_m),
                                steer_bias=self.evade_dir)
            if chosen is None:
                self._hazard(ctx, "evasion blocked", advice)
                return
            curvature = chosen
        self._set_status(ctx, "evading")
        self._emit(ctx, "drive", speed=max(p.min_speed_m_s, 0.7 * p.speed_m_s), curvature=curvature)

    def _begin_evade_drive(self, pose: RoverPose) -> None:
        self.evade_phase = "drive"
        self.evade_xy = (pose.x, pose.y)

    # -- outputs ---------------------------------------------------------------------------------------

    def _emit(self, ctx: StepContext, mode: str, *, speed: float = 0.0, curvature: float = 0.0,
              turn_rate: float = 0.0) -> None:
        if mode != self.last_mode_cmd:
            self.last_mode_cmd = mode
            self.command_id += 1
        ctx.emit(self.cmd, LocomotionCommand(mode=mode, speed_m_s=speed, curvature_1_m=curvature,
                                             turn_rate_rad_s=turn_rate, command_id=self.command_id))
        ctx.tlm(self.speed_cmd_m_s, speed)
        ctx.tlm(self.curvature_cmd_1_m, curvature)
        ctx.tlm(self.state, self.status)

    def _set_status(self, ctx: StepContext, status: str, detail: str = "") -> None:
        if status == self.status:
            return
        previous, self.status = self.status, status
        text = f"guidance {previous} -> {status}" + (f": {detail}" if detail else "")
        ctx.event(Severity.ACTIVITY_LO, "guidance_state", text, state=status, previous=previous)

    def _stop_for(self, ctx: StepContext, status: str, reason: str) -> None:
        """Enter a stopping state, announcing it (event and /fsw/stops) once."""
        if status == self.status:
            return
        self._set_status(ctx, status, reason)
        severity = Severity.ACTIVITY_HI if status in TERMINAL else Severity.WARNING_LO
        ctx.event(severity, status, reason)
        ctx.emit(self.stops, StopCommanded(timestamp=Time.from_ns(ctx.time_ns), reason=f"{status}: {reason}",
                                           source=self.name, kind=status))

    def _publish_path(self, ctx: StepContext, pose: RoverPose) -> None:
        assert self.pursuit is not None
        z = pose.z + 0.05
        stamp = Time.from_ns(ctx.time_ns)
        points = [Point3(float(x), float(y), z) for x, y in self.pursuit.path.vertices]
        line = LinePrimitive(type=0, thickness=0.06, points=points, color=Color(0.1, 0.8, 0.3, 0.9))
        spheres = []
        goal = self._goal_xy()
        if goal is not None:
            spheres.append(SpherePrimitive(pose=Pose(position=Vector3(goal[0], goal[1], z)),
                                           size=Vector3(0.3, 0.3, 0.3), color=Color(0.2, 0.4, 1.0, 0.9)))
        ctx.emit(self.path, SceneUpdate(entities=[SceneEntity(timestamp=stamp, frame_id="world", id="guidance_path",
                                                              lines=[line], spheres=spheres)]))

    # -- commands --------------------------------------------------------------------------------------

    @command("RESUME", ResumeArgs)
    def resume(self, ctx: StepContext, args: ResumeArgs) -> str:
        """Release a latched hazard stop or a blocked state (the operator has looked)."""
        was = self.status
        self.latched = ""
        self.evade_phase = ""
        self.evasion_count = 0
        if self.status in ("hazard_stop", "blocked"):
            self.status = "tracking"
        return f"resumed from {was}"
