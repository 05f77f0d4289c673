"""Six-wheel kinematics: known motions, round trips with the inverse, and input validation."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.localisation.wheel_odometry import wheel_commands, wheel_odometry, wheel_positions

RADIUS, TRACK, WHEELBASE = 0.1425, 1.2, 1.4


def test_straight_drive():
    v, yaw_rate = wheel_odometry(np.full(6, 2.0), np.zeros(6), RADIUS, TRACK, WHEELBASE)
    assert v == pytest.approx(2.0 * RADIUS)
    assert yaw_rate == pytest.approx(0.0, abs=1e-15)


def test_skid_turn_on_the_spot_with_straight_wheels():
    left, right = -1.0, 1.0
    speeds = np.array([left, right, left, right, left, right])
    v, yaw_rate = wheel_odometry(speeds, np.zeros(6), RADIUS, TRACK, WHEELBASE)
    assert v == pytest.approx(0.0, abs=1e-15)
    assert yaw_rate == pytest.approx(2.0 * RADIUS / TRACK)


def test_point_turn_with_wheels_tangent_to_a_circle():
    speeds, steering = wheel_commands(0.0, 0.3, RADIUS, TRACK, WHEELBASE)
    x, y = wheel_positions(TRACK, WHEELBASE)
    assert np.allclose(np.abs(speeds) * RADIUS, 0.3 * np.hypot(x, y))
    v, yaw_rate = wheel_odometry(speeds, steering, RADIUS, TRACK, WHEELBASE)
    assert v == pytest.approx(0.0, abs=1e-12)
    assert yaw_rate == pytest.approx(0.3)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-0.5, 0.5), st.floats(-0.4, 0.4))
def test_commands_and_odometry_are_inverses(v, yaw_rate):
    speeds, steering = wheel_commands(v, yaw_rate, RADIUS, TRACK, WHEELBASE)
    assert np.all(np.abs(steering) <= 0.5 * math.pi + 1e-12)
    v_back, yaw_back = wheel_odometry(speeds, steering, RADIUS, TRACK, WHEELBASE)
    assert v_back == pytest.approx(v, abs=1e-9)
    assert yaw_back == pytest.approx(yaw_rate, abs=1e-9)


def test_least_squares_averages_encoder_noise():
    rng = np.random.default_rng(3)
    speeds, steering = wheel_commands(0.2, 0.02, RADIUS, TRACK, WHEELBASE)
    estimates = np.array(
        [wheel_odometry(speeds + rng.normal(0.0, 0.05, 6), steering, RADIUS, TRACK, WHEELBASE) for _ in range(2000)]
    )
    assert np.std(estimates[:, 0]) == pytest.approx(RADIUS * 0.05 / math.sqrt(6.0), rel=0.1)
    assert np.mean(estimates, axis=0) == pytest.approx([0.2, 0.02], abs=1e-3)


def test_bad_input_raises():
    with pytest.raises(ValueError, match="wheel_speeds_rad_s"):
        wheel_odometry(np.zeros(4), np.zeros(6), RADIUS, TRACK, WHEELBASE)
    with pytest.raises(ValueError, match="steering_angles_rad"):
        wheel_odometry(np.zeros(6), [0.0, 0.0, 0.0, 0.0, 0.0, math.nan], RADIUS, TRACK, WHEELBASE)
    with pytest.raises(ValueError, match="wheel_radius"):
        wheel_odometry(np.zeros(6), np.zeros(6), 0.0, TRACK, WHEELBASE)
    with pytest.raises(ValueError, match="undetermined"):
        wheel_odometry(np.ones(6), np.full(6, 0.5 * math.pi), RADIUS, TRACK, WHEELBASE)
