"""Pure pieces of the open-loop driver: dead reckoning of commanded motion and the turn-then-drive plan."""

from __future__ import annotations

import math
from dataclasses import dataclass

from components.frames import wrap_angle


@dataclass
class DeadReckoner:
    """Pose (x, y, yaw) integrated from the commanded body motion only."""

    x: float
    y: float
    yaw: float

    def advance(self, speed_m_s: float, yaw_rate_rad_s: float, dt: float) -> None:
        """Apply a constant (speed, yaw rate) for `dt` seconds (exact arc, not Euler)."""
        dyaw = yaw_rate_rad_s * dt
        if abs(dyaw) < 1e-9:
            self.x += speed_m_s * dt * math.cos(self.yaw)
            self.y += speed_m_s * dt * math.sin(self.yaw)
        else:
            radius = speed_m_s / yaw_rate_rad_s
            self.x += radius * (math.sin(self.yaw + dyaw) - math.sin(self.yaw))
            self.y -= radius * (math.cos(self.yaw + dyaw) - math.cos(self.yaw))
        self.yaw = wrap_angle(self.yaw + dyaw)


@dataclass(frozen=True)
class Motion:
    """One control period's command: mode `point_turn`, `drive` or `stop`, with its rate or speed."""

    mode: str
    speed_m_s: float = 0.0
    turn_rate_rad_s: float = 0.0


class LegPlanner:
    """Turn in place towards the next waypoint, then drive straight to it; the last period of each phase
    is shortened so the dead-reckoned pose lands exactly on the heading and the waypoint."""

    def __init__(self, waypoints: list[tuple[float, float]], *, speed_m_s: float, turn_rate_rad_s: float,
                 heading_tolerance_rad: float) -> None:
        if speed_m_s <= 0 or turn_rate_rad_s <= 0:
            raise ValueError(f"LegPlanner: speed and turn rate must be > 0, got {speed_m_s}, {turn_rate_rad_s}")
        self.waypoints = list(waypoints)
        self.speed = speed_m_s
        self.turn_rate = turn_rate_rad_s
        self.tolerance = heading_tolerance_rad
        self.leg = 0
        self.phase = "turn" if self.waypoints else "done"

    def next_motion(self, pose: DeadReckoner, dt: float) -> Motion:
        """What to command for the next `dt` seconds, given the dead-reckoned pose."""
        while self.phase != "done":
            wx, wy = self.waypoints[self.leg]
            dx, dy = wx - pose.x, wy - pose.y
            if self.phase == "turn":
                remaining = wrap_angle(math.atan2(dy, dx) - pose.yaw)
                if math.hypot(dx, dy) < 1e-3 or abs(remaining) <= self.tolerance:
                    self.phase = "drive"
                    continue
                rate = min(self.turn_rate, abs(remaining) / dt)
                return Motion("point_turn", turn_rate_rad_s=math.copysign(rate, remaining))
            along = dx * math.cos(pose.yaw) + dy * math.sin(pose.yaw)
            if along <= 1e-3:
                self.leg += 1
                self.phase = "turn" if self.leg < len(self.waypoints) else "done"
                continue
            return Motion("drive", speed_m_s=min(self.speed, along / dt))
        return Motion("stop")
