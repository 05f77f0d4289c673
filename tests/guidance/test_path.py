"""Path projection and pure pursuit: convergence onto a straight and a curved path."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.frames import wrap_angle
from components.guidance.geometry import RoverPose, euler_from_quaternion, quaternion_from_yaw
from components.guidance.path import Path, PurePursuit, PursuitSettings, pursuit_curvature


def simulate(path: Path, pose: RoverPose, seconds: float, *, speed: float = 0.15, dt: float = 0.1,
             settings: PursuitSettings | None = None) -> list[tuple[float, float, float]]:
    """Drive a perfect unicycle with pure pursuit; returns (x, y, cross-track) per step."""
    follower = PurePursuit(path, settings or PursuitSettings(lookahead_m=1.5, max_curvature=1.0))
    x, y, yaw = pose.x, pose.y, pose.yaw
    trace = []
    for _ in range(int(seconds / dt)):
        order = follower.update(RoverPose(x, y, yaw))
        trace.append((x, y, order.projection.cross_track_m))
        if order.turn:
            yaw = wrap_angle(yaw + math.copysign(0.3, order.alpha) * dt)
            continue
        w = speed * order.curvature
        x += speed * dt * math.cos(yaw + 0.5 * w * dt)
        y += speed * dt * math.sin(yaw + 0.5 * w * dt)
        yaw = wrap_angle(yaw + w * dt)
    return trace


def test_converges_onto_a_straight_path_from_an_offset() -> None:
    path = Path([(0.0, 0.0), (30.0, 0.0)])
    trace = simulate(path, RoverPose(0.0, 1.5, 0.0), 120.0)
    assert abs(trace[0][2]) == pytest.approx(1.5)
    late = [abs(c) for x, _, c in trace if x > 10.0]
    assert late and max(late) < 0.03
    overshoot = -min(c for _, _, c in trace)
    assert overshoot < 0.1, "at most a small overshoot, no oscillation about the path"


def test_follows_a_circular_path() -> None:
    radius = 5.0
    angles = np.linspace(-math.pi / 2, math.pi, 60)
    circle = Path([(radius * math.cos(a), radius + radius * math.sin(a)) for a in angles])
    trace = simulate(circle, RoverPose(0.0, 0.4, 0.0), 160.0)
    settled = [abs(c) for i, (_, _, c) in enumerate(trace) if i > 150]
    assert max(settled) < 0.12, "pure pursuit cuts a curve only slightly inside"
    x, y, _ = trace[-1]
    assert math.hypot(x, y - radius) == pytest.approx(radius, abs=0.2)


def test_turns_in_place_when_the_path_is_behind() -> None:
    path = Path([(0.0, 0.0), (-10.0, 0.0)])
    follower = PurePursuit(path)
    order = follower.update(RoverPose(0.0, 0.0, 0.0))
    assert order.turn
    assert not follower.update(RoverPose(0.0, 0.0, math.pi - 0.05)).turn


def test_projection_sign_and_progress() -> None:
    path = Path([(0.0, 0.0), (10.0, 0.0), (10.0, 10.0)])
    left = path.project(5.0, 2.0)
    assert left.cross_track_m == pytest.approx(2.0) and left.s == pytest.approx(5.0)
    right = path.project(12.0, 5.0)
    assert right.cross_track_m == pytest.approx(-2.0) and right.s == pytest.approx(15.0)
    assert path.point_at(12.5) == pytest.approx((10.0, 2.5))
    windowed = path.project(5.0, 0.5, from_s=12.0, window_m=5.0)
    assert windowed.s >= 12.0


def test_pursuit_curvature_of_a_point_on_a_circle() -> None:
    curvature, alpha, distance = pursuit_curvature(RoverPose(0.0, 0.0, 0.0), (2.0, 2.0))
    assert curvature == pytest.approx(0.5)
    assert alpha == pytest.approx(math.pi / 4) and distance == pytest.approx(math.sqrt(8))


@settings(max_examples=50)
@given(st.floats(-3.0, 3.0), st.floats(-1.2, 1.2), st.floats(-1.2, 1.2))
def test_quaternion_round_trip(yaw: float, roll: float, pitch: float) -> None:
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    q = (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy,
         cr * cp * sy - sr * sp * cy, cr * cp * cy + sr * sp * sy)
    r, p, y = euler_from_quaternion(*q)
    assert (r, p, y) == pytest.approx((roll, pitch, yaw), abs=1e-9)
    assert euler_from_quaternion(*quaternion_from_yaw(yaw))[2] == pytest.approx(yaw, abs=1e-12)


def test_tilt_is_the_larger_of_roll_and_pitch() -> None:
    assert RoverPose(0, 0, 0, roll=math.radians(-12), pitch=math.radians(5)).tilt_deg == pytest.approx(12.0)


def test_bad_paths_and_quaternions_are_refused() -> None:
    with pytest.raises(ValueError, match="at least one vertex"):
        Path([])
    with pytest.raises(ValueError, match="finite"):
        Path([(0.0, math.nan)])
    with pytest.raises(ValueError, match="zero quaternion"):
        euler_from_quaternion(0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="lookahead_m"):
        PursuitSettings(lookahead_m=0.0)
