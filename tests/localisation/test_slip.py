"""Sliding-window slip ratio from VO against wheel distances."""

import math

import pytest

from components.localisation.slip import SlipEstimator


def _drive(estimator, true_speed, slip, t_start, t_end, wheel_dt=0.02, vo_dt=0.5):
    """Feed wheel samples claiming ``true_speed / (1 - slip)`` and VO frames seeing ``true_speed``."""
    wheel_speed = true_speed / (1.0 - slip)
    steps = round((t_end - t_start) / wheel_dt)
    every = round(vo_dt / wheel_dt)
    for k in range(steps + 1):
        t = t_start + k * wheel_dt
        estimator.add_wheel_speed(t, wheel_speed)
        if k > 0 and k % every == 0:
            estimator.add_visual_motion(t - vo_dt, t, true_speed * vo_dt)


def test_constant_slip_is_recovered():
    estimator = SlipEstimator(window_s=5.0, min_wheel_distance_m=0.2)
    _drive(estimator, 0.1, 0.3, 0.0, 20.0)
    estimate = estimator.estimate()
    assert estimate.valid
    assert estimate.ratio == pytest.approx(0.3, abs=1e-9)


def test_window_forgets_old_slip():
    estimator = SlipEstimator(window_s=5.0, min_wheel_distance_m=0.2)
    _drive(estimator, 0.1, 0.5, 0.0, 20.0)
    _drive(estimator, 0.1, 0.0, 20.02, 40.0)
    assert estimator.estimate().ratio == pytest.approx(0.0, abs=1e-9)


def test_skidding_gives_negative_slip():
    estimator = SlipEstimator(window_s=5.0, min_wheel_distance_m=0.2)
    _drive(estimator, 0.12, -0.2, 0.0, 10.0)
    assert estimator.estimate().ratio == pytest.approx(-0.2, abs=1e-9)


def test_invalid_when_barely_moving():
    estimator = SlipEstimator(window_s=5.0, min_wheel_distance_m=0.2)
    _drive(estimator, 0.01, 0.3, 0.0, 10.0)
    estimate = estimator.estimate()
    assert not estimate.valid
    assert math.isnan(estimate.ratio)
    assert 0.0 < estimate.wheel_distance_m < 0.2


def test_vo_before_any_wheel_data_is_ignored_and_bad_args_raise():
    estimator = SlipEstimator()
    estimator.add_visual_motion(0.0, 0.5, 0.1)
    assert estimator.estimate().wheel_distance_m == 0.0
    with pytest.raises(ValueError, match="t_prev"):
        estimator.add_visual_motion(1.0, 1.0, 0.1)
    with pytest.raises(ValueError, match="window_s"):
        SlipEstimator(window_s=0.0)
    estimator.add_wheel_speed(2.0, 0.1)
    with pytest.raises(ValueError, match="backwards"):
        estimator.add_wheel_speed(1.0, 0.1)
