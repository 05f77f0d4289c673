"""Frame conventions shared by the navigation components: angles, quaternions, the NavCam mounting and
the time a message refers to.

Body frame: x forward, y left, z up. Camera frame: x right, y down, z forward. Message quaternions are
(x, y, z, w), body to world (Foxglove's order). One definition here so that visual odometry, the tracker,
the localiser and guidance cannot drift apart on a sign.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from fsw.msgs.nav import NavState
from fsw.msgs.sensors import Image

Array = NDArray[np.float64]


def wrap_angle(angle: float) -> float:
    """An angle folded into [-pi, pi)."""
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def rotation_from_quaternion(q: tuple[float, float, float, float]) -> Array:
    """Rotation matrix of a quaternion (x, y, z, w), normalised first; ValueError if it is not usable."""
    x, y, z, w = (float(c) for c in q)
    norm = math.sqrt(x * x + y * y + z * z + w * w)
    if not norm > 1e-9 or not math.isfinite(norm):
        raise ValueError(f"orientation: not a usable quaternion {q!r}")
    x, y, z, w = x / norm, y / norm, z / norm, w / norm
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def body_from_camera(pitch_down_rad: float) -> Array:
    """Camera (x right, y down, z forward) to body (x fwd, y left, z up) for a forward camera tilted down."""
    c, s = math.cos(pitch_down_rad), math.sin(pitch_down_rad)
    z_axis = np.array([c, 0.0, -s])
    x_axis = np.array([0.0, -1.0, 0.0])
    return np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])


def stamp_ns(msg: Image | NavState) -> int:
    """The time a message refers to: its `timestamp` when set, else its header stamp."""
    stamp = msg.timestamp.to_ns()
    return stamp if stamp > 0 else msg.header.stamp_ns
