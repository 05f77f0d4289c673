"""Ground truth for evaluation and visualisation: true pose, slip, rocks, the world -> base_link transform.

These topics (`/truth/*`, `/tf`) are for tests, reports and operators' displays; the flight software
never subscribes to them.
"""

from __future__ import annotations

import math

import numpy as np

from fsw.messages import Message
from fsw.msgs.foxglove import (
    Color,
    CubePrimitive,
    FrameTransform,
    Pose,
    PoseInFrame,
    Quaternion,
    SceneEntity,
    SceneUpdate,
    SpherePrimitive,
    Time,
    Vector3,
)

FloatArray = np.ndarray

ROCK_COLOR = Color(0.45, 0.33, 0.25, 1.0)
TARGET_COLOR = Color(0.2, 0.8, 1.0, 1.0)
OBSTACLE_COLOR = Color(1.0, 0.3, 0.1, 1.0)
GOAL_COLOR = Color(0.1, 1.0, 0.3, 0.6)


class SlipTruth(Message, frozen=True, kw_only=True):
    """True wheel slip (`/truth/slip`): slip = 1 - v_true / v_wheel along the heading (negative when
    skidding downhill), the lateral drift, the commanded and true speeds, soil and slope under the rover."""

    timestamp: Time = Time()
    slip: float
    lateral_speed_m_s: float
    wheel_speed_m_s: float
    true_speed_m_s: float
    soil: str
    pitch_deg: float
    roll_deg: float
    blocked: bool = False


def quaternion_from_rotation(R: FloatArray) -> Quaternion:
    """Unit quaternion (x, y, z, w), w >= 0, of a rotation matrix (Shepperd's method)."""
    m = np.asarray(R, dtype=np.float64)
    trace = float(m[0, 0] + m[1, 1] + m[2, 2])
    if trace > 0:
        s = 2.0 * math.sqrt(1.0 + trace)
        w, x, y, z = 0.25 * s, (m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2])
        w, x, y, z = (m[2, 1] - m[1, 2]) / s, 0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s
    elif m[1, 1] > m[2, 2]:
        s = 2.0 * math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2])
        w, x, y, z = (m[0, 2] - m[2, 0]) / s, (m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s
    else:
        s = 2.0 * math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1])
        w, x, y, z = (m[1, 0] - m[0, 1]) / s, (m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s
    sign = -1.0 if w < 0 else 1.0
    return Quaternion(float(sign * x), float(sign * y), float(sign * z), float(sign * w))


def rotation_from_quaternion(q: Quaternion) -> FloatArray:
    """Rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = q.x, q.y, q.z, q.w
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def pose_of(R: FloatArray, position: FloatArray) -> Pose:
    return Pose(position=Vector3(float(position[0]), float(position[1]), float(position[2])),
                orientation=quaternion_from_rotation(R))


def pose_message(R: FloatArray, position: FloatArray, time_ns: int) -> PoseInFrame:
    """The rover's true pose in `world` (foxglove.PoseInFrame)."""
    return PoseInFrame(timestamp=Time.from_ns(time_ns), frame_id="world", pose=pose_of(R, position))


def transform_message(R: FloatArray, position: FloatArray, time_ns: int, *, parent: str = "world",
                      child: str = "base_link") -> FrameTransform:
    """Pose of `child` in `parent` (foxglove.FrameTransform)."""
    pose = pose_of(R, position)
    return FrameTransform(timestamp=Time.from_ns(time_ns), parent_frame_id=parent, child_frame_id=child,
                          translation=pose.position, rotation=pose.orientation)


def rock_scene(entity_id: str, rocks: FloatArray, ground: FloatArray, time_ns: int, *,
               color: Color = ROCK_COLOR) -> SceneEntity:
    """A SceneEntity of rocks given as an (N, 4) array of x, y, diameter, height: one ellipsoid per rock,
    resting on the ground height given for it in `ground` (N,)."""
    spheres = [SpherePrimitive(pose=Pose(position=Vector3(float(x), float(y), float(z) + 0.5 * float(h))),
                               size=Vector3(float(d), float(d), float(h)), color=color)
               for (x, y, d, h), z in zip(np.asarray(rocks)[:, :4], np.asarray(ground), strict=True)]
    return SceneEntity(timestamp=Time.from_ns(time_ns), frame_id="world", id=entity_id, spheres=spheres)


def goal_entity(x: float, y: float, z: float, tolerance_m: float, time_ns: int) -> SceneEntity:
    """The goal region as a flat disc-like cube of the tolerance's size."""
    size = 2.0 * tolerance_m
    return SceneEntity(timestamp=Time.from_ns(time_ns), frame_id="world", id="goal",
                       cubes=[CubePrimitive(pose=Pose(position=Vector3(x, y, z + 0.02)),
                                            size=Vector3(size, size, 0.04), color=GOAL_COLOR)])


def scene_update(entities: list[SceneEntity]) -> SceneUpdate:
    return SceneUpdate(entities=entities)


__all__ = [
    "SlipTruth",
    "goal_entity",
    "pose_message",
    "quaternion_from_rotation",
    "rock_scene",
    "rotation_from_quaternion",
    "scene_update",
    "transform_message",
]
