"""The flight filter on filterpy: switch-over against the reference filter, consistency models, gates.

The reference is today's filter before the switch (``components.localisation.reference_ekf``): with the
three new models off (VO scale consider state, gate re-admission, gyro-bias monitor) the filterpy-based
filter must give its estimates to rounding; with them on, within the VO scale uncertainty it now admits.
"""

import math
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.stats import chi2

from components.localisation import MARS_GRAVITY_M_S2, InitialState, RoverEKF, RoverEKFParams
from components.localisation.component import Localiser, OutputPredictor, propagate_nominal
from components.localisation.ekf import REASON_READMITTED
from components.localisation.models import VO_SCALE
from components.localisation.reference_ekf import ReferenceEKF
from components.localisation.simulate import SimConfig, SlipPatch, ekf_params_for, run_filter, simulate_drive
from fsw.testing import ComponentHarness

NEW_MODELS_OFF = {
    "vo_scale_sigma": 0.0,
    "gyro_bias_monitor_sigmas": 0.0,
    "wheel_readmit_after_rejections": 0,
    "vo_readmit_after_rejections": 0,
    "accel_readmit_after_rejections": 0,
}
SWITCH_OVER_TOLERANCE_M = 1e-9
"""Position agreement with the new models off: filterpy's Joseph form against the reference's P - K S Kᵀ
(identical in arithmetic for the optimal gain) leaves only rounding, 1e-13 m measured."""
DEFAULTS_TOLERANCE_PCT = 0.5
"""With the new models on, positions agree with the reference to 0.5 % of the distance driven: the VO
scale consider state (σ 0.2 %) lets the filter trust VO distance less."""


@pytest.fixture(scope="module")
def slip_drive():
    config = SimConfig(distance_m=20.0, slip_patches=(SlipPatch(5.0, 12.0, 0.3),))
    return config, simulate_drive(config, np.random.default_rng(3))


def test_the_filter_runs_on_a_filterpy_kalman_filter():
    ekf = RoverEKF(RoverEKFParams(vo_timeout_s=None))
    assert isinstance(ekf.kf, KalmanFilter)
    assert ekf.P is ekf.kf.P
    ekf.predict_imu(0.01, np.zeros(3), np.array([0.0, 0.0, MARS_GRAVITY_M_S2]))
    assert np.array_equal(ekf.kf.P_prior, ekf.P)  # filterpy's predict wrote the prior
    result = ekf.update_wheel_odometry(0.01, 0.001, 0.0)
    assert result.accepted
    assert ekf.kf.mahalanobis**2 == pytest.approx(result.nis, rel=1e-12)
    assert np.array_equal(ekf.kf.y, result.innovation)  # the error state is zero: z is the innovation
    assert np.all(ekf.kf.x == 0.0)  # reset after injection
    assert ekf.P is ekf.kf.P and not np.array_equal(ekf.P, ekf.kf.P_prior)


def test_switch_over_same_estimates_as_the_reference_with_the_new_models_off(slip_drive):
    config, drive = slip_drive
    params = ekf_params_for(config, vo_timeout_s=None, **NEW_MODELS_OFF)
    reference = run_filter(drive, params, record_every=50, filter_type=ReferenceEKF)
    flight = run_filter(drive, params, record_every=50)
    assert np.max(np.linalg.norm(flight.position - reference.position, axis=1)) < SWITCH_OVER_TOLERANCE_M
    assert np.max(np.abs(flight.quaternion - reference.quaternion)) < 1e-9
    scale = np.max(np.abs(reference.covariance))
    assert np.max(np.abs(flight.covariance - reference.covariance)) < 1e-9 * scale
    for name, status in reference.final.sensors.items():
        assert (flight.final.sensors[name].accepted, flight.final.sensors[name].rejected) == (
            status.accepted, status.rejected)


def test_switch_over_with_the_new_models_on_stays_within_the_stated_tolerance(slip_drive):
    config, drive = slip_drive
    params = ekf_params_for(config, vo_timeout_s=None)
    reference = run_filter(drive, params, record_every=50, filter_type=ReferenceEKF)
    flight = run_filter(drive, params, record_every=50)
    distance = np.maximum(drive.truth.distance[flight.tick], 1.0)
    difference_pct = 100.0 * np.linalg.norm(flight.position - reference.position, axis=1) / distance
    assert np.max(difference_pct) < DEFAULTS_TOLERANCE_PCT
    assert np.max(difference_pct) > 0.01  # the models do act


class _ReferenceLocaliser(Localiser):
    """Today's localiser: the reference filter and the full output propagation every step."""

    filter_type = ReferenceEKF

    def __init__(self, name, params):
        super().__init__(name, params)
        self.predictor = _FullPropagation()


class _FullPropagation:
    def add(self, stamp_ns, gyro, accel):
        return

    def reset(self):
        return

    def predict(self, state, filter_ns, samples, gravity_m_s2):
        return propagate_nominal(state, samples, gravity_m_s2)


def _replay_states(inputs, cls, params):
    harness = ComponentHarness(cls, params=params, rate_hz=50.0)
    i = 0
    while i < len(inputs):
        now_ns = harness.scheduler.tick * 20_000_000
        while i < len(inputs) and inputs[i][0] <= now_ns:
            stamp, port, msg = inputs[i]
            harness.send(port, msg, stamp_ns=stamp)
            i += 1
        harness.step()
    return harness.outputs("state")


@pytest.mark.slow
def test_switch_over_on_a_recorded_drive(tmp_path):
    """A 20 s `default` run recorded by `fsw run`, its vehicle and VO inputs replayed into today's localiser
    and the flight one: the same /nav/state positions to 20 µm with the new models off (the pre-integrated
    output predictor keeps its anchor's biases until they move by 1e-5 rad/s or 1e-4 m/s²: ½·1e-4·0.3² m
    = 4.5 µm over the 0.3 s fusion delay; 6 µm measured), and within 0.5 % of the distance with them on."""
    from fsw.telemetry_file import TelemetryFile

    completed = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--scenario", "default", "--duration", "20",
                                "--out", str(tmp_path), "--no-progress"], check=False, capture_output=True)
    assert completed.returncode in (0, 1), completed.stderr
    tf = TelemetryFile(tmp_path / "telemetry.mcap")
    topics = {"/vehicle/imu": "imu", "/vehicle/wheels": "wheels", "/vehicle/steering": "steering", "/vo/motion": "vo"}
    inputs = sorted(((m.header.stamp_ns, topics[t], m) for t, _, m in tf.iter_messages(list(topics))),
                    key=lambda item: item[0])
    params = {"ekf": {"wheel_speed_noise": 0.03, "lateral_velocity_noise": 0.1, "vertical_velocity_noise": 0.1}}
    reference = _replay_states(inputs, _ReferenceLocaliser, params)
    off = _replay_states(inputs, Localiser, {"ekf": params["ekf"] | NEW_MODELS_OFF})
    on = _replay_states(inputs, Localiser, params)
    assert len(reference) == len(off) == len(on) > 100
    ref_xy = np.array([s.position[:2] for s in reference])
    off_xy = np.array([s.position[:2] for s in off])
    on_xy = np.array([s.position[:2] for s in on])
    assert np.max(np.linalg.norm(off_xy - ref_xy, axis=1)) < 2e-5
    distance = max(float(np.sum(np.linalg.norm(np.diff(ref_xy, axis=0), axis=1))), 1.0)
    assert 100.0 * np.max(np.linalg.norm(on_xy - ref_xy, axis=1)) / distance < DEFAULTS_TOLERANCE_PCT


def _replay_from_a_wrong_scale(drive, params, scale):
    """A filter knocked off before the drive (an impact): wheel scale 30 % wrong, held confidently."""
    truth = drive.truth
    initial = InitialState(t=0.0, position=tuple(truth.position[0]), quaternion=tuple(truth.quaternion[0]),
                           odometry_scale=scale)
    ekf = RoverEKF(params, initial)
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    results, wheel_index = [], 0
    for i, tick in enumerate(drive.imu.tick):
        t = float(drive.imu.t[i])
        ekf.predict_imu(t, drive.imu.gyro[i], drive.imu.accel[i])
        if tick % 2 == 0:
            ekf.update_wheel_odometry(t, float(drive.wheel.v_forward[wheel_index]),
                                      float(drive.wheel.yaw_rate[wheel_index]))
            wheel_index += 1
        if tick == drive.vo_frame_ticks[0]:
            ekf.mark_camera_frame(t)
        elif tick in vo_by_tick:
            s = vo_by_tick[tick]
            results.append(ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev))
    error = float(np.linalg.norm(ekf.state().position - truth.position[int(drive.imu.tick[-1])]))
    return ekf.state(), results, error


def test_gates_readmit_the_true_motion_after_the_filter_was_knocked_off():
    """Without re-admission (and without the scale re-opening) every later VO is refused; with it, once five
    or more rejections in a row have come and a bounded inflation (at most 64) of the kinematic covariance
    makes the true VO fit, it is admitted, and from then on VO fits again and pulls the scale back."""
    config = SimConfig(distance_m=8.0, vo_translation_sigma_m=0.001, vo_rotation_sigma_rad=0.0005)
    drive = simulate_drive(config, np.random.default_rng(11))
    tuning = {"vo_timeout_s": None, "odometry_scale_time_constant_s": 1e4, "initial_odometry_scale_sigma": 0.005,
              "scale_reset_after_vo_rejections": 10**6}
    locked, locked_results, locked_error = _replay_from_a_wrong_scale(
        drive, ekf_params_for(config, vo_readmit_after_rejections=0, **tuning), 1.3)
    assert sum(r.accepted for r in locked_results) < 0.1 * len(locked_results)
    assert locked.readmissions == 0

    params = ekf_params_for(config, **tuning)
    state, results, error = _replay_from_a_wrong_scale(drive, params, 1.3)
    reasons = [r.reason for r in results]
    assert state.readmissions >= 1
    first = reasons.index(REASON_READMITTED)
    assert first >= params.vo_readmit_after_rejections - 1
    assert all(1.0 < r.inflation <= params.readmit_max_inflation for r in results if r.reason == REASON_READMITTED)
    after = results[first:]
    assert sum(r.accepted for r in after) > 0.9 * len(after)
    assert error < 0.5 * locked_error
    assert state.odometry_scale == pytest.approx(1.0, abs=0.02)


def test_readmission_applies_only_after_the_configured_run_of_rejections():
    ekf = RoverEKF(RoverEKFParams(vo_timeout_s=None, wheel_readmit_after_rejections=3))
    level = np.array([0.0, 0.0, MARS_GRAVITY_M_S2])
    reasons = []
    for k in range(1, 6):
        ekf.predict_imu(0.01 * k, np.zeros(3), level)
        reasons.append(ekf.update_wheel_odometry(0.01 * k, 0.1, 0.0).reason)  # 0.1 m/s while at rest
    assert reasons[:3] == ["nis_gate", "nis_gate", REASON_READMITTED]
    assert np.min(np.linalg.eigvalsh(ekf.P)) >= -1e-12 * np.max(np.linalg.eigvalsh(ekf.P))


def test_the_vo_scale_is_a_consider_state_never_estimated(slip_drive):
    config, drive = slip_drive
    params = ekf_params_for(config, vo_timeout_s=None)
    truth = drive.truth
    ekf = RoverEKF(params, InitialState(position=tuple(truth.position[0]), quaternion=tuple(truth.quaternion[0])))
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    for i, tick in enumerate(drive.imu.tick[:3000]):
        t = float(drive.imu.t[i])
        ekf.predict_imu(t, drive.imu.gyro[i], drive.imu.accel[i])
        if tick == drive.vo_frame_ticks[0]:
            ekf.mark_camera_frame(t)
        elif tick in vo_by_tick:
            s = vo_by_tick[tick]
            ekf.update_visual_odometry(s.t, s.R, s.t_vec, s.cov, s.t_prev)
    assert ekf.checkpoint().x[VO_SCALE] == 0.0
    assert ekf.P[VO_SCALE, VO_SCALE] == pytest.approx(params.vo_scale_sigma**2, rel=1e-12)
    assert np.max(np.abs(ekf.P[VO_SCALE, :3])) > 0.0  # but its variance has reached the position
    assert ekf.state().vo_scale_sigma == pytest.approx(params.vo_scale_sigma)


def _mean_position_nees(config, seeds, **overrides):
    means = []
    for seed in seeds:
        drive = simulate_drive(config, np.random.default_rng(seed))
        run = run_filter(drive, ekf_params_for(config, vo_timeout_s=None, **overrides), record_every=100,
                         initial_error_rng=np.random.default_rng(1000 + seed))
        error = run.position[:, :2] - drive.truth.position[run.tick, :2]
        nees = np.einsum("ki,kij,kj->k", error, np.linalg.inv(run.covariance[:, :2, :2]), error)
        means.append(float(np.mean(nees)))
    return float(np.mean(means))


def test_vo_scale_bias_keeps_the_position_nees_inside_its_bound_and_fails_without_the_state():
    """VO measuring 0.3 % short for a whole 60 m drive: the time-averaged 2-D position NEES, averaged over
    three seeds, inside the chi-square 95 % bound with the consider state (2.9 measured, bound 4.8), above
    it without (6.1)."""
    config = SimConfig(distance_m=60.0, speed_m_s=0.5, vo_scale_bias=-0.003)
    seeds = range(3)
    low, high = chi2.ppf(0.025, 2 * len(seeds)) / len(seeds), chi2.ppf(0.975, 2 * len(seeds)) / len(seeds)
    considered = _mean_position_nees(config, seeds)
    ignored = _mean_position_nees(config, seeds, vo_scale_sigma=0.0)
    assert low < considered < high
    assert ignored > high


def _yaw_bias_run(step_rad_s, **overrides):
    config = SimConfig(distance_m=30.0, speed_m_s=0.3, gyro_bias_step=(40.0, 0.0, 0.0, step_rad_s))
    drive = simulate_drive(config, np.random.default_rng(0))
    run = run_filter(drive, ekf_params_for(config, vo_timeout_s=None, **overrides), record_every=100)
    bias_error = run.gyro_bias[:, 2] - drive.truth.gyro_bias[run.tick, 2]
    t = run.tick / config.imu_rate_hz
    return run, bias_error, t


def test_a_gyro_bias_step_is_detected_and_estimated_away():
    """A 4 mrad/s yaw-gyro bias step at 40 s: the monitor declares it (gyro_bias_resets) and the re-opened
    bias converges within 10 s; the filter alone takes tens of seconds. No declaration without a step."""
    run, bias_error, t = _yaw_bias_run(0.004)
    assert run.final.gyro_bias_resets >= 1
    assert np.max(np.abs(bias_error[(t >= 50.0) & (t <= 60.0)])) < 1e-3
    slow, slow_error, _ = _yaw_bias_run(0.004, gyro_bias_monitor_sigmas=0.0)
    assert slow.final.gyro_bias_resets == 0
    assert np.max(np.abs(slow_error[(t >= 50.0) & (t <= 60.0)])) > 1.5e-3
    quiet, _, _ = _yaw_bias_run(0.0)
    assert quiet.final.gyro_bias_resets == 0


def test_the_localiser_publishes_the_consistency_telemetry():
    from fsw.msgs.vehicle import ImuSample

    harness = ComponentHarness(Localiser, params={}, rate_hz=50.0)
    for k in range(1, 60):
        harness.send("imu", ImuSample(counter=k, gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, MARS_GRAVITY_M_S2)),
                     stamp_ns=k * 10_000_000)
        if k % 2 == 0:
            harness.step()
    for channel in ("gate_readmissions", "gyro_bias_resets", "gyro_bias_monitor", "gyro_bias_mrad_s"):
        values = harness.telemetry(channel)
        assert values and all(math.isfinite(v) for v in values), channel
    assert harness.telemetry("gyro_bias_resets")[-1] == 0


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3), st.floats(-0.3, 0.3),
                          st.floats(-0.5, 0.5), st.floats(-0.5, 0.5), st.floats(3.0, 4.5)), min_size=2, max_size=40),
       st.integers(0, 10))
def test_the_preintegrated_output_predictor_equals_full_propagation(imu, advance):
    """Each sample integrated once, then composed from whichever sample the filter has reached: the same
    pose as integrating all newer samples from the filter state (propagate_nominal)."""
    ekf = RoverEKF(RoverEKFParams(vo_timeout_s=None), InitialState(velocity=(0.2, 0.05, 0.0), gyro_bias=(1e-3, 0, 0)))
    state = ekf.state()
    samples = [((k + 1) * 10_000_000, (g1, g2, g3), (a1, a2, a3)) for k, (g1, g2, g3, a1, a2, a3) in enumerate(imu)]
    predictor = OutputPredictor()
    predictor.predict(state, 0, samples[:1], MARS_GRAVITY_M_S2)  # anchors at the filter time
    for sample in samples[1:]:
        predictor.add(*sample)
    start = min(advance, len(samples) - 1)
    later = replace(state, t=samples[start][0] / 1e9, position=state.position + 0.1, velocity=state.velocity * 0.9)
    newer = samples[start + 1:]
    got = predictor.predict(later, samples[start][0], newer, MARS_GRAVITY_M_S2)
    expected = propagate_nominal(later, newer, MARS_GRAVITY_M_S2)
    assert predictor.rebuilds == 1
    for a, b in zip(got, expected, strict=True):
        assert np.allclose(a, b, rtol=0.0, atol=1e-9)
