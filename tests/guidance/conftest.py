"""A tiny kinematic closed loop for guidance tests: integrate the commanded motion, feed the pose back."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import pytest

from components.guidance.geometry import quaternion_from_yaw
from fsw.msgs.foxglove import Pose, PoseInFrame, Quaternion, Vector3
from fsw.msgs.vehicle import LocomotionCommand
from fsw.testing import ComponentHarness


@dataclass
class Unicycle:
    """The rover as a unicycle that does exactly what it is told (drive: v and v*k; point turn: w)."""

    x: float = 0.0
    y: float = 0.0
    yaw: float = 0.0
    distance: float = 0.0

    def apply(self, cmd: LocomotionCommand, dt: float) -> None:
        if cmd.mode == "drive":
            v, w = cmd.speed_m_s, cmd.speed_m_s * cmd.curvature_1_m
        elif cmd.mode == "point_turn":
            v, w = 0.0, cmd.turn_rate_rad_s
        else:
            v, w = 0.0, 0.0
        mid = self.yaw + 0.5 * w * dt
        self.x += v * dt * math.cos(mid)
        self.y += v * dt * math.sin(mid)
        self.yaw = (self.yaw + w * dt + math.pi) % (2 * math.pi) - math.pi
        self.distance += abs(v) * dt

    def pose_message(self) -> PoseInFrame:
        qx, qy, qz, qw = quaternion_from_yaw(self.yaw)
        return PoseInFrame(pose=Pose(position=Vector3(self.x, self.y, 0.0), orientation=Quaternion(qx, qy, qz, qw)))


def _close_loop(h: ComponentHarness, rover: Unicycle, seconds: float, *, dt: float = 0.1,
                each_step: Any = None) -> None:
    """Run guidance for `seconds`: pose in, one step, command applied to the rover."""
    for _ in range(int(round(seconds / dt))):
        h.send("pose", rover.pose_message())
        if each_step is not None:
            each_step(h, rover)
        h.step()
        rover.apply(h.last("cmd"), dt)


@pytest.fixture
def unicycle() -> Unicycle:
    return Unicycle()


@pytest.fixture
def close_loop() -> Any:
    """`close_loop(harness, rover, seconds, each_step=None)`: pose in, step, command applied."""
    return _close_loop
