"""Sensor models: IMU noise and bias statistics, encoders, motors, camera images and calibration, image
faults."""

from __future__ import annotations

import math

import numpy as np
import pytest

from fsw.msgs.vehicle import LocomotionCommand
from hil_sim.camera import navcam_rig
from hil_sim.faults import Fault, FaultEntry, apply_image_faults, check_fault
from hil_sim.render import sun_direction
from hil_sim.rover import Rover
from hil_sim.sensors import EncoderModel, ImuModel, ImuNoise, MotorModel, StereoCamera
from hil_sim.terrain import Terrain, TerrainConfig

REST_OMEGA = np.zeros(3)
REST_FORCE = np.array([0.0, 0.0, 3.721])


def collect(imu: ImuModel, n: int, dt: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    samples = [imu.sample(REST_OMEGA, REST_FORCE, dt) for _ in range(n)]
    return np.array([s.gyro for s in samples]), np.array([s.accel for s in samples])


def test_imu_white_noise_and_constant_bias_statistics():
    noise = ImuNoise(gyro_bias_walk_rad_s_per_sqrt_s=0.0, accel_bias_walk_m_s2_per_sqrt_s=0.0)
    imu = ImuModel(noise, np.random.default_rng(3))
    gyro, accel = collect(imu, 20000)
    n = len(gyro)
    assert np.all(np.abs(gyro.mean(axis=0) - imu.gyro_bias) < 4 * noise.gyro_noise_rad_s / math.sqrt(n))
    assert np.all(np.abs(accel.mean(axis=0) - REST_FORCE - imu.accel_bias) < 4 * noise.accel_noise_m_s2 / math.sqrt(n))
    assert gyro.std(axis=0) == pytest.approx([noise.gyro_noise_rad_s] * 3, rel=0.05)
    assert accel.std(axis=0) == pytest.approx([noise.accel_noise_m_s2] * 3, rel=0.05)
    assert accel[:, 2].mean() == pytest.approx(3.721, abs=0.05)      # Mars gravity on z, body z up


def test_imu_bias_is_drawn_per_seed_with_the_configured_spread():
    noise = ImuNoise()
    biases = np.array([ImuModel(noise, np.random.default_rng(seed)).gyro_bias for seed in range(400)])
    assert biases.std() == pytest.approx(noise.gyro_bias_rad_s, rel=0.1)
    assert abs(biases.mean()) < 4 * noise.gyro_bias_rad_s / math.sqrt(biases.size)


def test_imu_bias_random_walk_variance_grows_linearly_in_time():
    walk = 1e-3
    noise = ImuNoise(gyro_noise_rad_s=0.0, gyro_bias_rad_s=0.0, gyro_bias_walk_rad_s_per_sqrt_s=walk,
                     accel_noise_m_s2=0.0, accel_bias_m_s2=0.0, accel_bias_walk_m_s2_per_sqrt_s=0.0)
    ends_1s, ends_4s = [], []
    for seed in range(200):
        gyro, _ = collect(ImuModel(noise, np.random.default_rng(seed)), 400)
        ends_1s.append(gyro[99, 0])
        ends_4s.append(gyro[399, 0])
    assert np.var(ends_1s) == pytest.approx(walk**2 * 1.0, rel=0.3)
    assert np.var(ends_4s) / np.var(ends_1s) == pytest.approx(4.0, rel=0.35)


def test_imu_is_deterministic_for_a_seed_and_counts_samples():
    a = collect(ImuModel(ImuNoise(), np.random.default_rng(5)), 50)
    b = collect(ImuModel(ImuNoise(), np.random.default_rng(5)), 50)
    c = collect(ImuModel(ImuNoise(), np.random.default_rng(6)), 50)
    assert np.array_equal(a[0], b[0]) and not np.array_equal(a[0], c[0])
    imu = ImuModel(ImuNoise(), np.random.default_rng(0))
    assert [imu.sample(REST_OMEGA, REST_FORCE, 0.01).counter for _ in range(3)] == [1, 2, 3]


def test_injected_imu_bias_adds_to_the_measurement():
    noise = ImuNoise(0, 0, 0, 0, 0, 0)
    imu = ImuModel(noise, np.random.default_rng(0))
    imu.extra_gyro_bias = np.array([0.0, 0.0, 0.05])
    sample = imu.sample(REST_OMEGA, REST_FORCE, 0.01)
    assert sample.gyro == (0.0, 0.0, 0.05) and sample.accel == (0.0, 0.0, 3.721)


def test_encoders_quantise_and_a_stuck_encoder_holds():
    enc = EncoderModel(ticks_per_rev=1000)
    step = 2 * math.pi / 1000
    msg = enc.read(np.array([0.4 * step, 1.6 * step, 0, 0, 0, 10.0]), np.ones(6), set())
    assert msg.positions_rad[:2] == [0.0, pytest.approx(2 * step)]
    held = enc.read(np.full(6, 1.0), np.ones(6), {2})
    later = enc.read(np.full(6, 2.0), np.ones(6), {2})
    assert later.positions_rad[2] == held.positions_rad[2] and later.speeds_rad_s[2] == 0.0
    assert later.positions_rad[0] == pytest.approx(2.0, abs=step)
    released = enc.read(np.full(6, 3.0), np.ones(6), set())
    assert released.positions_rad[2] == pytest.approx(3.0, abs=step)


class Flat:
    revision = 0

    def height_at(self, x, y):
        return np.zeros(np.shape(x))

    def soil_at(self, x, y):
        return np.ones(np.shape(x), dtype=np.uint8)

    def rock_array(self):
        return np.zeros((0, 4))


def test_motor_status_reports_stall_current_and_flag():
    rover = Rover(Flat(), slip_noise=False)
    rover.set_stalled(3, True)
    for _ in range(100):
        rover.command(LocomotionCommand(mode="drive", speed_m_s=0.2), rover.state.t)
        rover.step(0.01)
    status = MotorModel().read(rover)
    assert status.stalled == [False, False, False, True, False, False]
    assert status.currents_a[3] == MotorModel().stall_current_a
    assert 0.1 < status.currents_a[0] < status.currents_a[3]


@pytest.fixture(scope="module")
def small_terrain() -> Terrain:
    return Terrain(TerrainConfig(seed=2, size_x_m=16.0, size_y_m=16.0, detail_size_px=64))


def test_stereo_camera_renders_mono8_pairs_with_true_depth_and_calibration(small_terrain):
    camera = StereoCamera(navcam_rig(64, 48), sun_direction=sun_direction(120.0, 35.0), rng=np.random.default_rng(0))
    rover = Rover(small_terrain)
    frame = camera.capture(small_terrain, rover.rotation(), rover.position())
    assert frame.left.dtype == np.uint8 and frame.left.shape == (48, 64)
    assert not np.array_equal(frame.left, frame.right)
    ground = np.isfinite(frame.left_depth)
    assert ground[-1].all() and not ground[0].all()           # ground at the bottom, sky at the top
    assert 1.0 < float(frame.left_depth[-1].mean()) < 6.0      # mast camera tilted down: ground a few m ahead
    msg = camera.image("left", frame.left, 1_500_000_000, camera.frame_index)
    assert (msg.width, msg.height, msg.encoding, msg.frame_id) == (64, 48, "mono8", "navcam_left")
    assert msg.timestamp.sec == 1 and msg.timestamp.nsec == 500_000_000
    right = camera.calibration("right", 0)
    fx = camera.rig.intrinsics.fx
    assert right.P[3] == pytest.approx(-fx * 0.15) and camera.calibration("left", 0).P[3] == 0.0
    assert right.K[0] == fx and right.K[2] == pytest.approx(31.5)


def fault(kind: str, **params) -> Fault:
    return check_fault(FaultEntry(kind=kind, start_s=0.0, end_s=1.0, target="left", params=params), 0)


def test_image_faults_black_none_frozen_noise_dust():
    rng = np.random.default_rng(0)
    image = np.tile(np.arange(64, dtype=np.uint8) * 3, (64, 1))
    last = np.full((64, 64), 7, dtype=np.uint8)
    assert apply_image_faults(image, [fault("stereo_camera_failure", mode="no_frames")], last, rng) is None
    black = apply_image_faults(image, [fault("stereo_camera_failure", mode="black_frames")], last, rng)
    assert black is not None and not black.any()
    frozen = apply_image_faults(image, [fault("frozen_camera")], last, rng)
    assert frozen is last
    noisy = apply_image_faults(image, [fault("image_noise", sigma_dn=10.0)], last, rng)
    assert noisy is not None
    assert float((noisy.astype(float) - image).std()) == pytest.approx(10.0, rel=0.1)
    dusty = apply_image_faults(image, [fault("dust", opacity=0.6, speck_fraction=0.0)], last, rng)
    assert dusty is not None and dusty.std() == pytest.approx(0.4 * image.std(), rel=0.05)
    assert dusty.mean() > image.mean()
