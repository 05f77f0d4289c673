"""Planar geometry for guidance: angles, the rover's pose and attitude from a quaternion."""

from __future__ import annotations

import math
from dataclasses import dataclass


def euler_from_quaternion(x: float, y: float, z: float, w: float) -> tuple[float, float, float]:
    """(roll, pitch, yaw) of a body-to-world quaternion (x, y, z, w), R = Rz(yaw) Ry(pitch) Rx(roll).

    Raises ValueError for a non-finite or zero quaternion."""
    values = (x, y, z, w)
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"euler_from_quaternion: non-finite quaternion {values}")
    norm = math.sqrt(sum(v * v for v in values))
    if norm < 1e-9:
        raise ValueError("euler_from_quaternion: zero quaternion")
    x, y, z, w = (v / norm for v in values)
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return roll, pitch, yaw


def quaternion_from_yaw(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by `yaw` about the world z axis."""
    return 0.0, 0.0, math.sin(0.5 * yaw), math.cos(0.5 * yaw)


@dataclass(frozen=True)
class RoverPose:
    """The rover's estimated pose: world position (x east, y north), heading yaw (counter-clockwise
    from east) and attitude roll/pitch (rad)."""

    x: float
    y: float
    yaw: float
    roll: float = 0.0
    pitch: float = 0.0
    z: float = 0.0

    @property
    def tilt_deg(self) -> float:
        """max(|roll|, |pitch|) in degrees (what FDIR's tilt monitor compares with its limit)."""
        return math.degrees(max(abs(self.roll), abs(self.pitch)))

    def to_body(self, wx: float, wy: float) -> tuple[float, float]:
        """A world point in the body frame (x forward, y left)."""
        dx, dy = wx - self.x, wy - self.y
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return c * dx + s * dy, -s * dx + c * dy

    def to_world(self, bx: float, by: float) -> tuple[float, float]:
        """A body-frame point in the world frame."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        return self.x + c * bx - s * by, self.y + s * bx + c * by

    @classmethod
    def from_quaternion(cls, x: float, y: float, z: float, q: tuple[float, float, float, float]) -> RoverPose:
        roll, pitch, yaw = euler_from_quaternion(*q)
        return cls(x=x, y=y, yaw=yaw, roll=roll, pitch=pitch, z=z)
