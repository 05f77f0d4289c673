"""The open-loop driver component: commands the route from a known start pose and dead reckoning.

It never looks at a sensor: the heading to each waypoint is computed from the pose it integrates from
its own commands (speed x time, turn rate x time). So its error is the plant's: slip, skid, stalls.
Rate group: ctrl (10 Hz).
"""

from __future__ import annotations

import math
from typing import Annotated

import msgspec

from components.open_loop.plan import DeadReckoner, LegPlanner, Motion
from fsw.component import Component, Output, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import Pose, PoseInFrame, Quaternion, Time, Vector3
from fsw.msgs.vehicle import LocomotionCommand
from fsw.params import RESTART_ONLY, Params


class OpenLoopParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """start = (x m, y m, yaw deg counter-clockwise from east; restart-only: dead reckoning starts from
    it); waypoints = [(x, y), ...] in order (a new list is driven from its first waypoint)."""

    start: Annotated[tuple[float, float, float], RESTART_ONLY] = (0.0, 0.0, 0.0)
    waypoints: list[tuple[float, float]] = []
    speed_m_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.2
    turn_rate_rad_s: Annotated[float, msgspec.Meta(gt=0.0, le=1.0)] = 0.2
    start_delay_s: Annotated[float, msgspec.Meta(ge=0.0, le=600.0)] = 0.5
    heading_tolerance_deg: Annotated[float, msgspec.Meta(ge=0.0, le=10.0)] = 0.1


class OpenLoopDriver(Component):
    """Drives the waypoints open loop and publishes its dead-reckoned pose. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = OpenLoopParams
    cmd = Output(LocomotionCommand, topic="/vehicle/locomotion_cmd")
    pose = Output(PoseInFrame, doc="dead-reckoned pose (a deployment may map it to /nav/pose)")

    leg = Telemetry(int, doc="index of the waypoint being driven to")
    phase = Telemetry(str, doc="turn, drive or done")
    x_m = Telemetry(float, units="m", doc="dead-reckoned x")
    y_m = Telemetry(float, units="m", doc="dead-reckoned y")
    yaw_deg = Telemetry(float, units="deg", doc="dead-reckoned heading")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        p = self.p
        x, y, yaw_deg = p.start
        self.reckoner = DeadReckoner(x, y, math.radians(yaw_deg))
        self.planner = LegPlanner(list(p.waypoints), speed_m_s=p.speed_m_s, turn_rate_rad_s=p.turn_rate_rad_s,
                                  heading_tolerance_rad=math.radians(p.heading_tolerance_deg))
        self.last = Motion("stop")
        self.command_id = 0
        self._phase_key = ("", -1)

    @property
    def p(self) -> OpenLoopParams:
        """The parameters in force (a SET_PARAM replaces `params`; nothing keeps a copy)."""
        assert isinstance(self.params, OpenLoopParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        """Speed, turn rate and tolerance act on the leg being driven; a new waypoint list is driven from
        its first waypoint."""
        p = self.p
        if list(p.waypoints) != self.planner.waypoints:
            self.planner = LegPlanner(list(p.waypoints), speed_m_s=p.speed_m_s, turn_rate_rad_s=p.turn_rate_rad_s,
                                      heading_tolerance_rad=math.radians(p.heading_tolerance_deg))
        self.planner.speed, self.planner.turn_rate = p.speed_m_s, p.turn_rate_rad_s
        self.planner.tolerance = math.radians(p.heading_tolerance_deg)

    def step(self, ctx: StepContext) -> None:
        self.reckoner.advance(self.last.speed_m_s, self.last.turn_rate_rad_s, ctx.dt)
        motion = Motion("stop") if ctx.t < self.p.start_delay_s else self.planner.next_motion(self.reckoner, ctx.dt)
        key = (self.planner.phase, self.planner.leg)
        if key != self._phase_key:
            self._phase_key = key
            self.command_id += 1
            self._announce(ctx)
        self.last = motion
        ctx.emit(self.cmd, LocomotionCommand(mode=motion.mode, speed_m_s=motion.speed_m_s,
                                             turn_rate_rad_s=motion.turn_rate_rad_s, command_id=self.command_id))
        r = self.reckoner
        half = 0.5 * r.yaw
        ctx.emit(self.pose, PoseInFrame(timestamp=Time.from_ns(ctx.time_ns), frame_id="world",
                                        pose=Pose(position=Vector3(r.x, r.y, 0.0),
                                                  orientation=Quaternion(0.0, 0.0, math.sin(half), math.cos(half)))))
        ctx.tlm(self.leg, self.planner.leg)
        ctx.tlm(self.phase, self.planner.phase)
        ctx.tlm(self.x_m, r.x)
        ctx.tlm(self.y_m, r.y)
        ctx.tlm(self.yaw_deg, math.degrees(r.yaw))

    def _announce(self, ctx: StepContext) -> None:
        planner = self.planner
        if planner.phase == "done":
            ctx.event(Severity.ACTIVITY_HI, "plan_complete",
                      f"open-loop plan complete after {len(planner.waypoints)} waypoints "
                      f"(dead-reckoned at {self.reckoner.x:.2f}, {self.reckoner.y:.2f})")
            return
        wx, wy = planner.waypoints[planner.leg]
        ctx.event(Severity.ACTIVITY_LO, "leg_phase", f"waypoint {planner.leg} ({wx:.2f}, {wy:.2f}): {planner.phase}",
                  leg=planner.leg, phase=planner.phase)
