"""RoverEKF behaviour: gating, timeouts, VO references, time handling, gravity updates, bad input."""

import math

import numpy as np
import pytest

from components.localisation import (
    MARS_GRAVITY_M_S2,
    REASON_GATE,
    REASON_MOVING,
    REASON_NO_IMU,
    REASON_NO_REFERENCE,
    REASON_STALE,
    SENSOR_VO,
    SENSOR_WHEEL,
    InitialState,
    RoverEKF,
    RoverEKFParams,
    quat_from_euler,
)
from components.localisation.simulate import SimConfig, SlipPatch, ekf_params_for, run_filter, simulate_drive

G = MARS_GRAVITY_M_S2
LEVEL_AT_REST = np.array([0.0, 0.0, G])
NO_ROTATION = np.zeros(3)
IDENTITY_COV = np.diag([1e-6] * 3 + [1e-6] * 3)


def _static_filter(params=None, initial=None, seconds=1.0):
    """A filter on a level rover at rest, fed IMU at 100 Hz and zero wheel odometry at 50 Hz."""
    ekf = RoverEKF(params or RoverEKFParams(vo_timeout_s=None), initial)
    for k in range(1, round(seconds * 100) + 1):
        t = k * 0.01
        ekf.predict_imu(t, NO_ROTATION, LEVEL_AT_REST)
        if k % 2 == 0:
            ekf.update_wheel_odometry(t, 0.0, 0.0)
    return ekf


def _snapshot(ekf):
    s = ekf.state()
    return s.position, s.quaternion, s.velocity, s.gyro_bias, s.accel_bias, s.odometry_scale, s.covariance


def _assert_same_estimate(before, after):
    for a, b in zip(before, after, strict=True):
        assert np.array_equal(a, b)


@pytest.fixture(scope="module")
def short_drive():
    config = SimConfig(distance_m=3.0)
    return config, simulate_drive(config, np.random.default_rng(11))


def _replay_until(drive, params, stop_tick):
    """Feed a simulated drive (IMU, wheels, VO) into a new filter up to ``stop_tick``."""
    truth = drive.truth
    ekf = RoverEKF(
        params,
        InitialState(t=0.0, position=tuple(truth.position[0]), quaternion=tuple(truth.quaternion[0])),
    )
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    wheel_index = 0
    for i, tick in enumerate(drive.imu.tick):
        if tick > stop_tick:
            break
        t = float(drive.imu.t[i])
        ekf.predict_imu(t, drive.imu.gyro[i], drive.imu.accel[i])
        if tick % 2 == 0:
            ekf.update_wheel_odometry(
                t, float(drive.wheel.v_forward[wheel_index]), float(drive.wheel.yaw_rate[wheel_index])
            )
            wheel_index += 1
        if tick == drive.vo_frame_ticks[0]:
            ekf.mark_camera_frame(t)
        elif tick in vo_by_tick:
            s = vo_by_tick[tick]
            assert ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev).accepted
    return ekf


def test_wheel_outlier_is_rejected_counted_and_does_not_move_the_state(short_drive):
    config, drive = short_drive
    ekf = _replay_until(drive, ekf_params_for(config, vo_timeout_s=None), stop_tick=1000)
    before = _snapshot(ekf)
    result = ekf.update_wheel_odometry(ekf.t, 5.0, 0.0)
    assert not result.accepted
    assert result.reason == REASON_GATE
    assert result.nis > result.gate
    assert result.rejected_count == 1
    assert result.innovation[0] == pytest.approx(5.0 - 0.2, abs=0.05)
    _assert_same_estimate(before, _snapshot(ekf))
    status = ekf.state().sensors[SENSOR_WHEEL]
    assert status.rejected == 1 and status.consecutive_rejections == 1 and status.last_reason == REASON_GATE
    speed = float(np.linalg.norm(ekf.state().velocity))
    assert ekf.update_wheel_odometry(ekf.t, speed, 0.0).accepted
    assert ekf.state().sensors[SENSOR_WHEEL].consecutive_rejections == 0


def test_visual_odometry_outlier_is_rejected_and_does_not_move_the_state(short_drive):
    config, drive = short_drive
    ekf = _replay_until(drive, ekf_params_for(config, vo_timeout_s=None), stop_tick=1000)
    sample = next(s for s in drive.vo if s.tick == 1050)
    for i in range(1000, 1050):
        ekf.predict_imu(float(drive.imu.t[i]), drive.imu.gyro[i], drive.imu.accel[i])
    before = _snapshot(ekf)
    result = ekf.update_visual_odometry(
        sample.t, sample.R, sample.t_vec + np.array([0.0, 0.0, 0.5]), sample.cov, sample.t_prev
    )
    assert not result.accepted and result.reason == REASON_GATE
    assert result.innovation[2] == pytest.approx(0.5, abs=0.05)
    _assert_same_estimate(before, _snapshot(ekf))
    assert ekf.state().sensors[SENSOR_VO].rejected == 1


def test_silent_sensor_times_out_and_recovers():
    params = RoverEKFParams(wheel_timeout_s=0.5, vo_timeout_s=None)
    ekf = _static_filter(params, seconds=2.0)
    assert not ekf.check_timeouts(2.0).degraded
    reports = []
    for k in range(201, 301):
        t = k * 0.01
        ekf.predict_imu(t, NO_ROTATION, LEVEL_AT_REST)
        reports.append(ekf.check_timeouts(t))
    newly = [r for r in reports if r.newly_timed_out]
    assert len(newly) == 1 and newly[0].newly_timed_out == (SENSOR_WHEEL,)
    assert newly[0].t == pytest.approx(2.51)
    assert reports[-1].degraded and reports[-1].timed_out == (SENSOR_WHEEL,)
    state = ekf.state()
    assert state.degraded and state.sensors[SENSOR_WHEEL].timed_out
    assert state.t == pytest.approx(3.0)

    assert ekf.update_wheel_odometry(3.0, 0.0, 0.0).accepted
    assert not ekf.state().degraded
    report = ekf.check_timeouts(3.0)
    assert report.recovered == (SENSOR_WHEEL,) and not report.degraded
    assert ekf.check_timeouts(3.01).recovered == ()


def test_vo_times_out_when_it_never_arrives():
    ekf = _static_filter(RoverEKFParams(vo_timeout_s=0.5), seconds=1.0)
    report = ekf.check_timeouts(1.0)
    assert report.timed_out == (SENSOR_VO,)


def test_vo_without_a_reference_frame_is_skipped_then_used():
    ekf = _static_filter(seconds=0.5)
    first = ekf.update_visual_odometry(0.5, np.eye(3), np.zeros(3), IDENTITY_COV, t_prev=0.0)
    assert not first.accepted and first.reason == REASON_NO_REFERENCE
    for k in range(51, 101):
        ekf.predict_imu(k * 0.01, NO_ROTATION, LEVEL_AT_REST)
    second = ekf.update_visual_odometry(1.0, np.eye(3), np.zeros(3), IDENTITY_COV, t_prev=0.5)
    assert second.accepted
    assert second.nis < 1.0
    assert ekf.state().sensors[SENSOR_VO].skipped == 1


def test_stale_measurement_is_skipped_and_early_one_propagates():
    ekf = _static_filter(seconds=1.0)
    stale = ekf.update_wheel_odometry(0.5, 0.0, 0.0)
    assert not stale.accepted and stale.reason == REASON_STALE
    ahead = ekf.update_wheel_odometry(1.005, 0.0, 0.0)
    assert ahead.accepted
    assert ekf.t == pytest.approx(1.005)
    ekf.predict_imu(1.01, NO_ROTATION, LEVEL_AT_REST)
    assert ekf.t == pytest.approx(1.01)


def test_measurement_before_any_imu_sample_is_skipped():
    ekf = RoverEKF()
    assert ekf.update_wheel_odometry(0.1, 0.0, 0.0).reason == REASON_NO_IMU
    assert ekf.update_attitude_from_accel(0.1).reason == REASON_NO_IMU


def test_gravity_update_corrects_roll_and_pitch_at_rest():
    initial = InitialState(quaternion=tuple(quat_from_euler(0.03, -0.02, 0.0)))
    params = RoverEKFParams(initial_tilt_sigma=0.05, vo_timeout_s=None)
    ekf = RoverEKF(params, initial)
    for k in range(1, 201):
        t = k * 0.01
        ekf.predict_imu(t, NO_ROTATION, LEVEL_AT_REST)
        if k % 10 == 0:
            assert ekf.update_attitude_from_accel(t).accepted
    roll, pitch, _ = ekf.state().roll_pitch_yaw
    assert abs(roll) < 2e-3 and abs(pitch) < 2e-3


def test_gravity_update_is_skipped_while_accelerating():
    ekf = _static_filter(seconds=0.5)
    assert ekf.update_attitude_from_accel(0.5).accepted
    accelerating = LEVEL_AT_REST + np.array([0.0, 0.0, 0.5])
    for k in range(51, 61):
        ekf.predict_imu(k * 0.01, NO_ROTATION, accelerating)
    result = ekf.update_attitude_from_accel(0.6)
    assert not result.accepted and result.reason == REASON_MOVING
    explicit = ekf.update_attitude_from_accel(0.6, accel=LEVEL_AT_REST)
    assert explicit.accepted


def test_noise_free_drive_is_tracked_to_millimetres():
    """The simulator's IMU is generated so that the filter's integration reproduces the truth."""
    quiet = SimConfig(
        distance_m=10.0,
        gyro_noise_density=1e-9,
        gyro_bias_random_walk=0.0,
        gyro_bias_sigma=0.0,
        accel_noise_density=1e-9,
        accel_bias_random_walk=0.0,
        accel_bias_sigma=0.0,
        wheel_speed_noise_rad_s=1e-7,
        vo_translation_sigma_m=1e-5,
        vo_rotation_sigma_rad=1e-6,
    )
    drive = simulate_drive(quiet, np.random.default_rng(5))
    # Small but not vanishing process noise: a filter that trusts its IMU perfectly is brittle.
    params = ekf_params_for(
        quiet,
        vo_timeout_s=None,
        gyro_noise_density=1e-5,
        accel_noise_density=1e-4,
        initial_gyro_bias_sigma=1e-6,
        initial_accel_bias_sigma=1e-4,
        # This drive's VO has no scale error: with the default 0.2 % VO-scale consider state the filter
        # (rightly) trusts VO distance only to 0.2 %, i.e. 2 cm over 10 m, not to millimetres.
        vo_scale_sigma=0.0,
    )
    run = run_filter(drive, params, use_accel_attitude=False)
    error = np.linalg.norm(run.position - drive.truth.position[run.tick], axis=1)
    assert error.max() < 5e-3


def test_bad_input_raises():
    ekf = _static_filter(seconds=0.1)
    with pytest.raises(ValueError, match="gyro"):
        ekf.predict_imu(0.2, [0.0, 0.0], LEVEL_AT_REST)
    with pytest.raises(ValueError, match="finite"):
        ekf.predict_imu(0.2, [0.0, math.nan, 0.0], LEVEL_AT_REST)
    with pytest.raises(ValueError, match="backwards"):
        ekf.predict_imu(0.01, NO_ROTATION, LEVEL_AT_REST)
    with pytest.raises(ValueError, match="time in seconds"):
        ekf.predict_imu("0.3", NO_ROTATION, LEVEL_AT_REST)
    with pytest.raises(ValueError, match="v_forward"):
        ekf.update_wheel_odometry(0.1, math.inf, 0.0)
    with pytest.raises(ValueError, match="t_prev"):
        ekf.update_visual_odometry(0.1, np.eye(3), np.zeros(3), IDENTITY_COV, t_prev=0.1)
    with pytest.raises(ValueError, match="not a rotation"):
        ekf.update_visual_odometry(0.1, 2.0 * np.eye(3), np.zeros(3), IDENTITY_COV, t_prev=0.0)
    with pytest.raises(ValueError, match="positive definite"):
        ekf.update_visual_odometry(0.1, np.eye(3), np.zeros(3), -IDENTITY_COV, t_prev=0.0)
    with pytest.raises(ValueError, match="6x6"):
        ekf.update_visual_odometry(0.1, np.eye(3), np.zeros(3), np.eye(3), t_prev=0.0)
    with pytest.raises(ValueError, match="wheel_speed_noise"):
        RoverEKFParams(wheel_speed_noise=0.0)
    with pytest.raises(ValueError, match="vo_gate_probability"):
        RoverEKFParams(vo_gate_probability=1.5)
    with pytest.raises(ValueError, match="camera_to_body_rotation"):
        RoverEKFParams(camera_to_body_rotation=((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 2.0)))
    with pytest.raises(ValueError, match="unit norm"):
        RoverEKF(initial=InitialState(quaternion=(1.0, 1.0, 0.0, 0.0)))


def _replay_from_a_wrong_scale(drive, params, scale):
    """Feed a drive (IMU, wheels, VO) into a filter that starts confidently at a wrong odometry scale."""
    truth = drive.truth
    initial = InitialState(
        t=0.0, position=tuple(truth.position[0]), quaternion=tuple(truth.quaternion[0]), odometry_scale=scale
    )
    ekf = RoverEKF(params, initial)
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    accepted = []
    wheel_index = 0
    for i, tick in enumerate(drive.imu.tick):
        t = float(drive.imu.t[i])
        ekf.predict_imu(t, drive.imu.gyro[i], drive.imu.accel[i])
        if tick % 2 == 0:
            ekf.update_wheel_odometry(
                t, float(drive.wheel.v_forward[wheel_index]), float(drive.wheel.yaw_rate[wheel_index])
            )
            wheel_index += 1
        if tick == drive.vo_frame_ticks[0]:
            ekf.mark_camera_frame(t)
        elif tick in vo_by_tick:
            s = vo_by_tick[tick]
            accepted.append(ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev).accepted)
    error = float(np.linalg.norm(ekf.state().position - truth.position[int(drive.imu.tick[-1])]))
    return ekf.state(), accepted, error


def test_repeated_vo_rejections_reopen_a_wrong_odometry_scale():
    """A scale pulled 30 % off and held confidently (slow scale dynamics) makes every precise VO an outlier;
    three rejections in a row re-open it (with the velocity it implies) and VO pulls it back."""
    config = SimConfig(distance_m=8.0, vo_translation_sigma_m=0.001, vo_rotation_sigma_rad=0.0005)
    drive = simulate_drive(config, np.random.default_rng(11))
    tuning = {"vo_timeout_s": None, "odometry_scale_time_constant_s": 1e4, "initial_odometry_scale_sigma": 0.005}
    locked, locked_accepted, locked_error = _replay_from_a_wrong_scale(
        # Re-admission after a run of rejections (vo_readmit_after_rejections) would unlock this filter
        # too (that is what it is for); off here, so the baseline shows the lock the reopening undoes.
        drive, ekf_params_for(config, scale_reset_after_vo_rejections=10**6, vo_readmit_after_rejections=0,
                              **tuning), 1.3
    )
    assert sum(locked_accepted) < 0.1 * len(locked_accepted)
    assert locked.scale_reopenings == 0
    assert locked_error > 0.6

    recovered, accepted, error = _replay_from_a_wrong_scale(drive, ekf_params_for(config, **tuning), 1.3)
    assert recovered.scale_reopenings >= 1
    assert accepted.index(True) <= 10
    assert sum(accepted) > 0.85 * len(accepted)
    assert recovered.odometry_scale == pytest.approx(1.0, abs=0.02)
    assert error < 0.3 and error < 0.5 * locked_error


def test_scale_reopening_counts_must_be_positive_integers():
    for name in ("scale_reset_after_vo_rejections", "scale_reset_after_wheel_rejections"):
        for value in (0, 2.5, True):
            with pytest.raises(ValueError, match=name):
                RoverEKFParams(**{name: value})


def _first_vo_after(drive, params, first_vo_t):
    """Replay IMU and wheels from the start but VO only from ``first_vo_t`` on (the camera comes late);
    returns the filter and the results of the VO updates that reached it."""
    truth = drive.truth
    ekf = RoverEKF(params, InitialState(t=0.0, position=tuple(truth.position[0]),
                                        quaternion=tuple(truth.quaternion[0])))
    frames = {int(tick) for tick in drive.vo_frame_ticks}
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    results, marked, wheel_index = [], False, 0
    for i, tick in enumerate(drive.imu.tick):
        t = float(drive.imu.t[i])
        ekf.predict_imu(t, drive.imu.gyro[i], drive.imu.accel[i])
        if tick % 2 == 0:
            ekf.update_wheel_odometry(t, float(drive.wheel.v_forward[wheel_index]),
                                      float(drive.wheel.yaw_rate[wheel_index]))
            wheel_index += 1
        if t < first_vo_t or tick not in frames:
            continue
        if not marked:
            ekf.mark_camera_frame(t)
            marked = True
        elif tick in vo_by_tick:
            s = vo_by_tick[tick]
            results.append(ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev))
    return ekf, results


def test_vo_arriving_late_meets_a_scale_uncertainty_grown_over_the_gap():
    """Wheels slipping 25 % from the start and VO only after 8 s: the held scale has been wrong all along.
    Its variance catches up with what the Gauss-Markov model gains over the gap, so the first VO is fused
    (not refused by the gate) and re-fits the scale; with a scale held for ever (tau huge) it is refused."""
    config = SimConfig(distance_m=4.0, slip_patches=(SlipPatch(0.0, 10.0, 0.25),),
                       vo_translation_sigma_m=0.001, vo_rotation_sigma_rad=0.0005)
    drive = simulate_drive(config, np.random.default_rng(5))
    # No VO scale consider state here: this drive's VO has no scale error, and with a 0.4 % one the
    # re-fitted scale was 1.2833 instead of 1.2846, just over this test's margin (which is about the
    # catch-up variance, not the VO scale). No gyro-bias monitor either: 25 % slip before any VO pulls the
    # bias estimate through the wheel yaw rate by more than the monitor allows, so it declares a step
    # (the estimate did jump) and re-opens the bias, which moves the scale to 1.2805.
    params = ekf_params_for(config, vo_timeout_s=None, scale_reset_after_vo_rejections=10**6, vo_scale_sigma=0.0,
                            gyro_bias_monitor_sigmas=0.0)
    ekf, results = _first_vo_after(drive, params, 8.0)
    assert results and results[0].accepted, results[0].nis
    assert sum(r.accepted for r in results) >= len(results) - 1
    assert ekf.state().odometry_scale == pytest.approx(1.0 / 0.75, abs=0.05)

    frozen = ekf_params_for(config, vo_timeout_s=None, scale_reset_after_vo_rejections=10**6,
                            odometry_scale_time_constant_s=1e9)
    _, held = _first_vo_after(drive, frozen, 8.0)
    assert not held[0].accepted and held[0].reason == REASON_GATE
