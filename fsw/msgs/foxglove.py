"""Messages whose JSON shape matches Foxglove's well-known schemas (docs.foxglove.dev/docs/visualization/
message-schemas), so Foxglove's 3D, Log and plot panels read our telemetry natively."""

from __future__ import annotations

from typing import ClassVar

import msgspec

from fsw.messages import Message


class Time(msgspec.Struct, frozen=True):
    """Foxglove timestamp."""

    sec: int = 0
    nsec: int = 0

    @classmethod
    def from_ns(cls, ns: int) -> Time:
        return cls(sec=ns // 1_000_000_000, nsec=ns % 1_000_000_000)

    def to_ns(self) -> int:
        return self.sec * 1_000_000_000 + self.nsec


class Vector3(msgspec.Struct, frozen=True):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(msgspec.Struct, frozen=True):
    """Rotation quaternion (x, y, z, w), Hamilton convention, as in Foxglove and ROS."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class Pose(msgspec.Struct, frozen=True):
    position: Vector3 = Vector3()
    orientation: Quaternion = Quaternion()


class Color(msgspec.Struct, frozen=True):
    r: float = 1.0
    g: float = 1.0
    b: float = 1.0
    a: float = 1.0


class PoseInFrame(Message, frozen=True, kw_only=True):
    """foxglove.PoseInFrame: a pose in a named frame (`world` for rover poses)."""

    foxglove_schema: ClassVar[str | None] = "foxglove.PoseInFrame"
    timestamp: Time = Time()
    frame_id: str = "world"
    pose: Pose = Pose()


class FrameTransform(Message, frozen=True, kw_only=True):
    """foxglove.FrameTransform: pose of `child_frame_id` in `parent_frame_id`."""

    foxglove_schema: ClassVar[str | None] = "foxglove.FrameTransform"
    timestamp: Time = Time()
    parent_frame_id: str = "world"
    child_frame_id: str = "base_link"
    translation: Vector3 = Vector3()
    rotation: Quaternion = Quaternion()


class Log(Message, frozen=True, kw_only=True):
    """foxglove.Log. level: 1 DEBUG, 2 INFO, 3 WARNING, 4 ERROR, 5 FATAL."""

    foxglove_schema: ClassVar[str | None] = "foxglove.Log"
    timestamp: Time = Time()
    level: int = 2
    message: str = ""
    name: str = ""
    file: str = ""
    line: int = 0


class CubePrimitive(msgspec.Struct, frozen=True):
    pose: Pose = Pose()
    size: Vector3 = Vector3(1.0, 1.0, 1.0)
    color: Color = Color()


class SpherePrimitive(msgspec.Struct, frozen=True):
    pose: Pose = Pose()
    size: Vector3 = Vector3(1.0, 1.0, 1.0)
    color: Color = Color()


class Point3(msgspec.Struct, frozen=True):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class LinePrimitive(msgspec.Struct, frozen=True):
    """type: 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST."""

    type: int = 0
    pose: Pose = Pose()
    thickness: float = 0.05
    scale_invariant: bool = False
    points: list[Point3] = []
    color: Color = Color()
    colors: list[Color] = []
    indices: list[int] = []


class SceneEntity(msgspec.Struct, frozen=True, kw_only=True):
    timestamp: Time = Time()
    frame_id: str = "world"
    id: str = ""
    lifetime: Time = Time()
    frame_locked: bool = False
    cubes: list[CubePrimitive] = []
    spheres: list[SpherePrimitive] = []
    lines: list[LinePrimitive] = []


class SceneUpdate(Message, frozen=True, kw_only=True):
    """foxglove.SceneUpdate: entities for the 3D panel (rocks, planned path, goal)."""

    foxglove_schema: ClassVar[str | None] = "foxglove.SceneUpdate"
    deletions: list[dict[str, str]] = []
    entities: list[SceneEntity] = []
