"""Six-wheel rover kinematics: body forward speed and yaw rate from wheel encoders and steering angles.

Wheel order (everywhere in this package): front-left, front-right, middle-left, middle-right, rear-left,
rear-right. Wheel contact points in the body frame (x forward, y left, z up): front at
``x = +wheelbase/2``, middle at ``x = 0``, rear at ``x = -wheelbase/2``; left at ``y = +track/2``, right at
``y = -track/2``. A steering angle is the angle of the wheel's rolling direction from body x, positive
counter-clockwise seen from above (towards body +y); a positive wheel speed rolls the wheel forward.

The rover is assumed not to crab (no lateral body velocity), so each wheel's rolling speed is
``r * w_i = v * cos(d_i) + yaw_rate * (x_i * sin(d_i) - y_i * cos(d_i))``; six such equations in two
unknowns are solved by least squares, which averages encoder noise and handles any steering geometry
(Ackermann, point turn) that determines both unknowns.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]

WHEEL_NAMES = ("front_left", "front_right", "middle_left", "middle_right", "rear_left", "rear_right")


def wheel_positions(track: float, wheelbase: float) -> tuple[FloatArray, FloatArray]:
    """Body-frame ``(x, y)`` of the six wheel contact points, in :data:`WHEEL_NAMES` order."""
    _check_geometry(1.0, track, wheelbase)
    half_base, half_track = 0.5 * wheelbase, 0.5 * track
    x = np.array([half_base, half_base, 0.0, 0.0, -half_base, -half_base])
    y = np.array([half_track, -half_track, half_track, -half_track, half_track, -half_track])
    return x, y


def wheel_odometry(
    wheel_speeds_rad_s: ArrayLike,
    steering_angles_rad: ArrayLike,
    wheel_radius: float,
    track: float,
    wheelbase: float,
) -> tuple[float, float]:
    """Body forward speed (m/s) and yaw rate (rad/s) from six wheel speeds and steering angles.

    Raises ``ValueError`` for malformed input, and when the steering geometry leaves the forward speed or
    the yaw rate undetermined (for example all wheels steered sideways).
    """
    speeds = np.asarray(wheel_speeds_rad_s, dtype=float)
    steering = np.asarray(steering_angles_rad, dtype=float)
    if speeds.shape != (6,) or not np.all(np.isfinite(speeds)):
        raise ValueError(f"wheel_odometry: wheel_speeds_rad_s must be 6 finite values, got {speeds!r}")
    if steering.shape != (6,) or not np.all(np.isfinite(steering)):
        raise ValueError(f"wheel_odometry: steering_angles_rad must be 6 finite values, got {steering!r}")
    _check_geometry(wheel_radius, track, wheelbase)
    x, y = wheel_positions(track, wheelbase)
    cos_d, sin_d = np.cos(steering), np.sin(steering)
    a_speed = cos_d
    a_yaw = x * sin_d - y * cos_d
    rolling = wheel_radius * speeds
    n11, n12, n22 = float(a_speed @ a_speed), float(a_speed @ a_yaw), float(a_yaw @ a_yaw)
    det = n11 * n22 - n12 * n12
    lever_arm_scale = float(x @ x + y @ y)
    if n11 <= 1e-9 * x.size or n22 <= 1e-9 * lever_arm_scale or det <= 1e-9 * n11 * n22:
        raise ValueError(
            "wheel_odometry: steering angles leave forward speed and yaw rate undetermined "
            f"(steering_angles_rad={steering.tolist()})"
        )
    b1, b2 = float(a_speed @ rolling), float(a_yaw @ rolling)
    v_forward = (n22 * b1 - n12 * b2) / det
    yaw_rate = (n11 * b2 - n12 * b1) / det
    return v_forward, yaw_rate


def wheel_commands(
    v_forward: float, yaw_rate: float, wheel_radius: float, track: float, wheelbase: float
) -> tuple[FloatArray, FloatArray]:
    """Wheel speeds (rad/s) and steering angles (rad) that drive the body at ``v_forward``, ``yaw_rate``.

    The inverse of :func:`wheel_odometry` (each wheel points along its contact-point velocity, steering
    kept within ±90° by reversing the wheel); used by the simulator and the tests.
    """
    _check_geometry(wheel_radius, track, wheelbase)
    x, y = wheel_positions(track, wheelbase)
    along = v_forward - yaw_rate * y
    across = yaw_rate * x
    steering = np.arctan2(across, along)
    speeds = np.hypot(along, across) / wheel_radius
    reversed_wheel = np.abs(steering) > 0.5 * np.pi
    steering = np.where(reversed_wheel, steering - np.sign(steering) * np.pi, steering)
    speeds = np.where(reversed_wheel, -speeds, speeds)
    return speeds, steering


def _check_geometry(wheel_radius: float, track: float, wheelbase: float) -> None:
    for name, value in (("wheel_radius", wheel_radius), ("track", track), ("wheelbase", wheelbase)):
        if not np.isfinite(value) or value <= 0.0:
            raise ValueError(f"wheel odometry geometry: {name} must be a positive finite length, got {value}")
