"""Whole-filter behaviour on simulated drives: consistency (NEES), slip, yaw drift, VO benefit."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from components.localisation import euler_from_quat
from components.localisation.simulate import (
    SimConfig,
    SlipPatch,
    attitude_error,
    ekf_params_for,
    run_filter,
    simulate_drive,
)

NEES_RUNS = 8


def _average_nees(config, seeds, **param_overrides):
    """Mean over runs of position and attitude NEES at each recorded checkpoint (every 5 s)."""
    position_nees, attitude_nees = [], []
    for seed in seeds:
        drive = simulate_drive(config, np.random.default_rng(seed))
        params = ekf_params_for(config, vo_timeout_s=None, **param_overrides)
        run = run_filter(drive, params, record_every=500, initial_error_rng=np.random.default_rng(1000 + seed))
        position_error = run.position - drive.truth.position[run.tick]
        angle_error = np.array(
            [attitude_error(drive.truth.quaternion[k], q) for k, q in zip(run.tick, run.quaternion, strict=True)]
        )
        P = run.covariance
        position_nees.append(np.einsum("ki,kij,kj->k", position_error, np.linalg.inv(P[:, 0:3, 0:3]), position_error))
        attitude_nees.append(np.einsum("ki,kij,kj->k", angle_error, np.linalg.inv(P[:, 3:6, 3:6]), angle_error))
    return np.mean(position_nees, axis=0), np.mean(attitude_nees, axis=0)


@pytest.mark.slow
def test_position_and_attitude_nees_within_chi_square_bounds():
    config = SimConfig(distance_m=10.0)
    position, attitude = _average_nees(config, range(NEES_RUNS))
    low = chi2.ppf(0.025, 3 * NEES_RUNS) / NEES_RUNS
    high = chi2.ppf(0.975, 3 * NEES_RUNS) / NEES_RUNS
    assert position.size >= 8
    assert np.all((position > low) & (position < high)), position
    assert np.all((attitude > low) & (attitude < high)), attitude


@pytest.mark.slow
def test_nees_check_catches_an_overconfident_filter():
    """The same check fails when the filter is told its VO and wheels are 5x better than they are."""
    config = SimConfig(distance_m=10.0)
    base = ekf_params_for(config)
    position, _ = _average_nees(
        config,
        range(3),
        wheel_speed_noise=base.wheel_speed_noise / 5.0,
        wheel_yaw_rate_noise=base.wheel_yaw_rate_noise / 5.0,
        lateral_velocity_noise=base.lateral_velocity_noise / 5.0,
        vertical_velocity_noise=base.vertical_velocity_noise / 5.0,
    )
    assert np.mean(position) > chi2.ppf(0.975, 3 * NEES_RUNS) / NEES_RUNS


@pytest.fixture(scope="module")
def slip_drive():
    config = SimConfig(distance_m=32.0, slip_patches=(SlipPatch(10.0, 22.0, 0.4),))
    drive = simulate_drive(config, np.random.default_rng(21))
    params = ekf_params_for(config, vo_timeout_s=None)
    with_vo = run_filter(drive, params, record_every=50)
    without_vo = run_filter(drive, params, use_vo=False, record_every=50)
    return drive, with_vo, without_vo


def test_slip_estimate_tracks_a_slip_patch(slip_drive):
    drive, run, _ = slip_drive
    distance = drive.truth.distance[run.tick]
    in_patch = (distance > 14.0) & (distance < 22.0)
    before = (distance > 3.0) & (distance < 10.0)
    assert np.all(run.slip_valid[in_patch | before])
    assert np.max(np.abs(run.slip_ratio[in_patch] - 0.4)) < 0.05
    assert np.max(np.abs(run.slip_ratio[before])) < 0.05
    assert np.mean(np.abs(run.odometry_scale[in_patch] - 1.0 / (1.0 - 0.4))) < 0.05
    assert np.mean(np.abs(run.odometry_scale[before] - 1.0)) < 0.05


def test_slip_estimate_is_invalid_while_standing_still(slip_drive):
    _, run, _ = slip_drive
    assert not run.slip_valid[0]
    assert math.isnan(run.slip_ratio[0])


def test_visual_odometry_removes_most_of_the_slip_error(slip_drive):
    drive, with_vo, without_vo = slip_drive
    final_truth = drive.truth.position[with_vo.tick[-1]]
    error_with_vo = float(np.linalg.norm(with_vo.position[-1] - final_truth))
    error_without_vo = float(np.linalg.norm(without_vo.position[-1] - final_truth))
    wheel_overestimate = 0.4 / 0.6 * 12.0
    assert error_without_vo > 0.5 * wheel_overestimate
    assert error_with_vo < 0.1 * error_without_vo


def _final_yaw_error(drive, run):
    truth_yaw = euler_from_quat(drive.truth.quaternion[run.tick[-1]])[2]
    estimated_yaw = euler_from_quat(run.quaternion[-1])[2]
    return abs(math.remainder(estimated_yaw - truth_yaw, 2.0 * math.pi))


def test_gyro_bias_estimation_bounds_yaw_drift():
    """A 0.17 deg/s yaw gyro bias, unknown at start: wheel yaw rate makes it observable."""
    config = SimConfig(distance_m=30.0, gyro_bias_mean=(0.0, 0.0, 0.003))
    drive = simulate_drive(config, np.random.default_rng(4))
    duration = drive.truth.t[-1]
    estimated = run_filter(drive, ekf_params_for(config, initial_gyro_bias_sigma=0.005), use_vo=False)
    frozen = run_filter(
        drive,
        ekf_params_for(config, initial_gyro_bias_sigma=1e-9, gyro_bias_random_walk=0.0),
        use_vo=False,
    )
    assert duration > 150.0
    assert _final_yaw_error(drive, frozen) > 0.5 * 0.003 * duration
    assert _final_yaw_error(drive, estimated) < 0.02
    assert estimated.final.gyro_bias[2] == pytest.approx(drive.truth.gyro_bias[-1, 2], abs=3e-4)
