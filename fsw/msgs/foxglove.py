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


class ArrowPrimitive(msgspec.Struct, frozen=True):
    """An arrow along the pose's +x axis."""

    pose: Pose = Pose()
    shaft_length: float = 0.8
    shaft_diameter: float = 0.05
    head_length: float = 0.2
    head_diameter: float = 0.1
    color: Color = Color()


class CylinderPrimitive(msgspec.Struct, frozen=True):
    """A cylinder (or cone) along the pose's z axis; scales apply to the bottom and top faces."""

    pose: Pose = Pose()
    size: Vector3 = Vector3(1.0, 1.0, 1.0)
    bottom_scale: float = 1.0
    top_scale: float = 1.0
    color: Color = Color()


class TriangleListPrimitive(msgspec.Struct, frozen=True):
    """Triangles: every three points (or indices) make one."""

    pose: Pose = Pose()
    points: list[Point3] = []
    color: Color = Color()
    colors: list[Color] = []
    indices: list[int] = []


class TextPrimitive(msgspec.Struct, frozen=True):
    """A text label."""

    pose: Pose = Pose()
    billboard: bool = True
    font_size: float = 12.0
    scale_invariant: bool = True
    color: Color = Color()
    text: str = ""


class ModelPrimitive(msgspec.Struct, frozen=True):
    """A 3D model from a URL or from embedded bytes (`media_type`, e.g. model/gltf-binary)."""

    pose: Pose = Pose()
    scale: Vector3 = Vector3(1.0, 1.0, 1.0)
    color: Color = Color()
    override_color: bool = False
    url: str = ""
    media_type: str = ""
    data: bytes = b""


class KeyValuePair(msgspec.Struct, frozen=True):
    key: str = ""
    value: str = ""


class SceneEntityDeletion(msgspec.Struct, frozen=True, kw_only=True):
    """type: 0 MATCHING_ID (delete the entity `id`), 1 ALL (every entity of the topic)."""

    timestamp: Time = Time()
    type: int = 0
    id: str = ""


class SceneEntity(msgspec.Struct, frozen=True, kw_only=True):
    """foxglove.SceneEntity: every primitive list is written (empty when unused), as the schema requires."""

    timestamp: Time = Time()
    frame_id: str = "world"
    id: str = ""
    lifetime: Time = Time()
    frame_locked: bool = False
    metadata: list[KeyValuePair] = []
    arrows: list[ArrowPrimitive] = []
    cubes: list[CubePrimitive] = []
    spheres: list[SpherePrimitive] = []
    cylinders: list[CylinderPrimitive] = []
    lines: list[LinePrimitive] = []
    triangles: list[TriangleListPrimitive] = []
    texts: list[TextPrimitive] = []
    models: list[ModelPrimitive] = []


class SceneUpdate(Message, frozen=True, kw_only=True):
    """foxglove.SceneUpdate: entities for the 3D panel (rocks, planned path, goal)."""

    foxglove_schema: ClassVar[str | None] = "foxglove.SceneUpdate"
    deletions: list[SceneEntityDeletion] = []
    entities: list[SceneEntity] = []
