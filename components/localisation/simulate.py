"""Small rover-drive simulator for testing and benchmarking the localisation filter.

It produces a truth trajectory on an analytic terrain (a tilted plane with smooth bumps), driven with a
smoothly varying curvature, and the sensors the filter fuses: an IMU with white noise and random-walk
biases, six wheel encoders and steering angles (with longitudinal slip on patches of the drive), and
frame-to-frame visual odometry with the noise its covariance claims. The IMU samples are generated so
that the filter's discrete integration reproduces the truth exactly when noise is off, so every error the
tests measure comes from the sensors, not the simulator.

This is a test fixture for the filter maths, not the project's world simulator (``hil_sim``).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from .ekf import FilterState, RoverEKF, UpdateResult
from .params import FORWARD_CAMERA_TO_BODY, MARS_GRAVITY_M_S2, InitialState, RoverEKFParams
from .rotations import quat_from_matrix, quat_from_rotvec, quat_multiply, quat_normalize, so3_exp
from .wheel_odometry import wheel_commands, wheel_odometry

FloatArray = NDArray[np.float64]

MAST_CAMERA_TO_BODY = tuple(
    tuple(float(v) for v in row)
    for row in np.asarray(FORWARD_CAMERA_TO_BODY) @ so3_exp(np.array([-math.radians(25.0), 0.0, 0.0]))
)
"""A forward camera pitched 25° down (rotation about the camera x axis)."""


@dataclass(frozen=True)
class SlipPatch:
    """Longitudinal wheel slip ``slip`` between path distances ``start_m`` and ``end_m``."""

    start_m: float
    end_m: float
    slip: float


@dataclass(frozen=True)
class SimConfig:
    """Drive, terrain and sensor-noise settings. Rates must divide the IMU rate."""

    distance_m: float = 100.0
    speed_m_s: float = 0.2
    ramp_s: float = 2.0
    imu_rate_hz: int = 100
    wheel_rate_hz: int = 50
    vo_rate_hz: int = 2
    gravity_m_s2: float = MARS_GRAVITY_M_S2
    slope_deg: float = 4.0
    slope_azimuth_rad: float = 0.6
    bump_amplitude_m: float = 0.15
    bump_wavelength_m: float = 9.0
    curvature_amplitude_per_m: float = 0.08
    initial_yaw_rad: float = 0.3
    slip_patches: tuple[SlipPatch, ...] = ()
    gyro_noise_density: float = 2.5e-4
    gyro_bias_random_walk: float = 2e-5
    gyro_bias_sigma: float = 0.002
    gyro_bias_mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    """Added to the random initial gyro bias (to test a known, large bias)."""
    accel_noise_density: float = 2e-3
    accel_bias_random_walk: float = 1e-4
    accel_bias_sigma: float = 0.02
    wheel_speed_noise_rad_s: float = 0.03
    wheel_radius_m: float = 0.1425
    track_m: float = 1.2
    wheelbase_m: float = 1.4
    vo_translation_sigma_m: float = 0.004
    vo_rotation_sigma_rad: float = 0.002
    vo_scale_bias: float = 0.0
    """VO translation is measured ``(1 + vo_scale_bias)`` times the truth, for the whole drive (stereo VO's
    scale error from calibration and disparity bias, a few tenths of a percent)."""
    gyro_bias_step: tuple[float, float, float, float] = (math.inf, 0.0, 0.0, 0.0)
    """``(t_s, x, y, z)``: the gyro bias jumps by ``(x, y, z)`` rad/s at ``t_s`` (an IMU fault)."""
    camera_to_body_rotation: tuple[tuple[float, ...], ...] = MAST_CAMERA_TO_BODY
    camera_position_body: tuple[float, float, float] = (0.6, 0.0, 1.9)

    def __post_init__(self) -> None:
        for name in ("distance_m", "speed_m_s", "ramp_s", "gravity_m_s2", "wheel_radius_m", "track_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"SimConfig.{name} must be positive, got {getattr(self, name)}")
        for name in ("wheel_rate_hz", "vo_rate_hz"):
            rate = getattr(self, name)
            if rate <= 0 or self.imu_rate_hz % rate != 0:
                raise ValueError(f"SimConfig.{name} ({rate}) must be positive and divide imu_rate_hz")
        for patch in self.slip_patches:
            if not (patch.start_m < patch.end_m and 0.0 <= patch.slip < 1.0):
                raise ValueError(f"SimConfig.slip_patches: bad patch {patch} (need start < end, 0 <= slip < 1)")


@dataclass(frozen=True)
class Truth:
    """True state at every IMU tick ``t[k] = k / imu_rate_hz``."""

    t: FloatArray
    position: FloatArray
    quaternion: FloatArray
    velocity: FloatArray
    gyro_bias: FloatArray
    accel_bias: FloatArray
    distance: FloatArray
    slip: FloatArray


@dataclass(frozen=True)
class ImuSamples:
    """IMU sample ``i`` at ``t[i]`` covers the interval ``(t[i] - dt, t[i]]`` (the tick before)."""

    tick: NDArray[np.int64]
    t: FloatArray
    gyro: FloatArray
    accel: FloatArray


@dataclass(frozen=True)
class WheelSamples:
    """Wheel encoder speeds, steering angles, and the odometry derived from them by ``wheel_odometry``."""

    tick: NDArray[np.int64]
    t: FloatArray
    wheel_speeds: FloatArray
    steering: FloatArray
    v_forward: FloatArray
    yaw_rate: FloatArray
    true_slip: FloatArray


@dataclass(frozen=True)
class VoSample:
    """One VO measurement between the frames at ``t_prev`` and ``t`` (contract of ``stereo_vo``)."""

    tick: int
    t_prev: float
    t: float
    R: FloatArray
    t_vec: FloatArray
    cov: FloatArray


@dataclass(frozen=True)
class SimulatedDrive:
    """Everything one simulated drive produced: its settings, the truth and the sensor streams."""

    config: SimConfig
    truth: Truth
    imu: ImuSamples
    wheel: WheelSamples
    vo_frame_ticks: NDArray[np.int64]
    vo: tuple[VoSample, ...]


def simulate_drive(config: SimConfig, rng: np.random.Generator) -> SimulatedDrive:
    """Truth and sensor data of one drive; all randomness from ``rng``."""
    dt = 1.0 / config.imu_rate_hz
    speed = _speed_profile(config, dt)
    n = speed.size
    phases = rng.uniform(0.0, 2.0 * math.pi, size=4)
    t_all: FloatArray = np.arange(n, dtype=np.float64) * dt
    curvature = config.curvature_amplitude_per_m * (
        0.6 * np.sin(2.0 * math.pi * t_all / 70.0 + phases[0]) + 0.4 * np.sin(2.0 * math.pi * t_all / 27.0 + phases[1])
    )
    yaw = config.initial_yaw_rad + np.concatenate(([0.0], np.cumsum(curvature * speed * dt)[:-1]))
    xy = np.zeros((n, 2))
    xy[1:] = np.cumsum(np.stack([speed * np.cos(yaw), speed * np.sin(yaw)], axis=1) * dt, axis=0)[:-1]
    z, grad = _terrain(config, xy, phases[2:])
    position = np.column_stack([xy, z])
    rotation = _terrain_attitude(yaw, grad)

    # Truth at ticks 0..N; position/rotation carry two extra samples for the finite differences.
    count = n - 2
    velocity = (position[1:] - position[:-1]) / dt
    omega = _log_batch(np.einsum("kji,kjl->kil", rotation[:-1], rotation[1:])) / dt
    gravity = np.array([0.0, 0.0, config.gravity_m_s2])
    specific_force = np.einsum("kji,kj->ki", rotation[:count], (velocity[1:] - velocity[:-1]) / dt + gravity)
    step_length = np.linalg.norm(position[1:] - position[:-1], axis=1)
    distance = np.concatenate(([0.0], np.cumsum(step_length)))[:count]
    slip = _slip_at(config, distance)

    gyro_bias = np.asarray(config.gyro_bias_mean) + _random_walk(
        rng, config.gyro_bias_sigma, config.gyro_bias_random_walk, dt, count
    )
    step_t, *step = config.gyro_bias_step
    gyro_bias[t_all[:count] >= step_t] += np.asarray(step)
    accel_bias = _random_walk(rng, config.accel_bias_sigma, config.accel_bias_random_walk, dt, count)
    truth = Truth(
        t=t_all[:count],
        position=position[:count],
        quaternion=np.array([quat_from_matrix(R) for R in rotation[:count]]),
        velocity=velocity[:count],
        gyro_bias=gyro_bias,
        accel_bias=accel_bias,
        distance=distance,
        slip=slip,
    )
    ticks = np.arange(1, count)
    imu = ImuSamples(
        tick=ticks,
        t=t_all[ticks],
        gyro=omega[ticks - 1]
        + gyro_bias[ticks - 1]
        + rng.normal(0.0, config.gyro_noise_density / math.sqrt(dt), (ticks.size, 3)),
        accel=specific_force[ticks - 1]
        + accel_bias[ticks - 1]
        + rng.normal(0.0, config.accel_noise_density / math.sqrt(dt), (ticks.size, 3)),
    )
    wheel = _wheel_samples(config, rng, truth, rotation[:count], omega[:count])
    frame_ticks, vo = _vo_samples(config, rng, truth, rotation[:count])
    return SimulatedDrive(config=config, truth=truth, imu=imu, wheel=wheel, vo_frame_ticks=frame_ticks, vo=vo)


def ekf_params_for(config: SimConfig, **overrides: object) -> RoverEKFParams:
    """Filter parameters whose noise models match the simulator's sensors (overridable)."""
    half_track = 0.5 * config.track_m
    rolling_sigma = config.wheel_radius_m * config.wheel_speed_noise_rad_s
    matched = RoverEKFParams(
        gravity_m_s2=config.gravity_m_s2,
        gyro_noise_density=config.gyro_noise_density,
        gyro_bias_random_walk=config.gyro_bias_random_walk,
        accel_noise_density=config.accel_noise_density,
        accel_bias_random_walk=config.accel_bias_random_walk,
        initial_gyro_bias_sigma=config.gyro_bias_sigma,
        initial_accel_bias_sigma=config.accel_bias_sigma,
        wheel_speed_noise=rolling_sigma / math.sqrt(6.0),
        wheel_yaw_rate_noise=rolling_sigma / (math.sqrt(6.0) * half_track),
        camera_to_body_rotation=config.camera_to_body_rotation,
        camera_position_body=config.camera_position_body,
    )
    return replace(matched, **overrides)  # type: ignore[arg-type]


@dataclass(frozen=True)
class FilterRun:
    """Estimates recorded every ``record_every`` ticks (``tick`` indexes :class:`Truth`)."""

    tick: NDArray[np.int64]
    position: FloatArray
    quaternion: FloatArray
    covariance: FloatArray
    velocity: FloatArray
    gyro_bias: FloatArray
    odometry_scale: FloatArray
    final: FilterState
    slip_ratio: FloatArray
    slip_valid: NDArray[np.bool_]
    results: dict[str, list[UpdateResult]] = field(default_factory=dict)


def run_filter(
    drive: SimulatedDrive,
    params: RoverEKFParams,
    *,
    use_vo: bool = True,
    use_accel_attitude: bool = True,
    attitude_rate_hz: int = 10,
    record_every: int = 100,
    initial_error_rng: np.random.Generator | None = None,
    keep_results: bool = False,
    filter_type: Callable[[RoverEKFParams, InitialState], RoverEKF] = RoverEKF,
) -> FilterRun:
    """Replay a drive through a :class:`RoverEKF` in time order and record its estimates.

    With ``initial_error_rng`` the filter starts from the truth perturbed by a draw from its own initial
    covariance (position, attitude, velocity); biases always start at zero with the simulator's bias σ.
    ``filter_type`` builds the filter (the reference filter of :mod:`.reference_ekf` for comparisons).
    """
    truth = drive.truth
    initial = _initial_state(truth, params, initial_error_rng)
    ekf = filter_type(params, initial)
    config = drive.config
    wheel_every = config.imu_rate_hz // config.wheel_rate_hz
    attitude_every = config.imu_rate_hz // attitude_rate_hz
    vo_by_tick = {sample.tick: sample for sample in drive.vo}
    first_frame = int(drive.vo_frame_ticks[0]) if drive.vo_frame_ticks.size else -1
    wheel = drive.wheel
    results: dict[str, list[UpdateResult]] = {}
    recorded_ticks: list[int] = []
    positions: list[FloatArray] = []
    quaternions: list[FloatArray] = []
    covariances: list[FloatArray] = []
    velocities: list[FloatArray] = []
    gyro_biases: list[FloatArray] = []
    scales: list[float] = []
    slip_ratio: list[float] = []
    slip_valid: list[bool] = []

    def keep(result: UpdateResult) -> None:
        if keep_results:
            results.setdefault(result.sensor, []).append(result)

    wheel_index = 0
    for i in range(drive.imu.tick.size):
        tick = int(drive.imu.tick[i])
        t = float(drive.imu.t[i])
        ekf.predict_imu(t, drive.imu.gyro[i], drive.imu.accel[i])
        if tick % wheel_every == 0:
            keep(ekf.update_wheel_odometry(t, float(wheel.v_forward[wheel_index]), float(wheel.yaw_rate[wheel_index])))
            wheel_index += 1
        if use_vo and tick == first_frame:
            ekf.mark_camera_frame(t)
        elif use_vo and tick in vo_by_tick:
            sample = vo_by_tick[tick]
            keep(ekf.update_visual_odometry(sample.t, sample.R, sample.t_vec, sample.cov, sample.t_prev))
        if use_accel_attitude and tick % attitude_every == 0:
            keep(ekf.update_attitude_from_accel(t))
        if tick % record_every == 0:
            snapshot = ekf.state()
            recorded_ticks.append(tick)
            positions.append(snapshot.position)
            quaternions.append(snapshot.quaternion)
            covariances.append(snapshot.covariance)
            velocities.append(snapshot.velocity)
            gyro_biases.append(snapshot.gyro_bias)
            scales.append(snapshot.odometry_scale)
            slip_ratio.append(snapshot.slip.ratio)
            slip_valid.append(snapshot.slip.valid)
    return FilterRun(
        tick=np.array(recorded_ticks, dtype=np.int64),
        position=np.array(positions),
        quaternion=np.array(quaternions),
        covariance=np.array(covariances),
        velocity=np.array(velocities),
        gyro_bias=np.array(gyro_biases),
        odometry_scale=np.array(scales),
        final=ekf.state(),
        slip_ratio=np.array(slip_ratio),
        slip_valid=np.array(slip_valid, dtype=bool),
        results=results,
    )


def attitude_error(q_true: FloatArray, q_estimate: FloatArray) -> FloatArray:
    """Local attitude error ``δθ`` with ``R_true = R_est exp([δθ]×)``, for NEES."""
    conjugate = q_estimate * np.array([1.0, -1.0, -1.0, -1.0])
    dq = quat_normalize(quat_multiply(conjugate, q_true))
    half_angle_sin = float(np.linalg.norm(dq[1:]))
    if half_angle_sin < 1e-12:
        return 2.0 * dq[1:]
    angle = 2.0 * math.atan2(half_angle_sin, float(dq[0]))
    return dq[1:] * (angle / half_angle_sin)


def _initial_state(truth: Truth, params: RoverEKFParams, rng: np.random.Generator | None) -> InitialState:
    position = truth.position[0].copy()
    quaternion = truth.quaternion[0].copy()
    velocity = truth.velocity[0].copy()
    if rng is not None:
        position += rng.normal(0.0, params.initial_position_sigma, 3)
        tilt = params.initial_tilt_sigma
        dtheta = rng.normal(0.0, 1.0, 3) * np.array([tilt, tilt, params.initial_yaw_sigma])
        quaternion = quat_normalize(quat_multiply(quaternion, quat_from_rotvec(-dtheta)))
        velocity += rng.normal(0.0, params.initial_velocity_sigma, 3)
    return InitialState(
        t=float(truth.t[0]),
        position=(float(position[0]), float(position[1]), float(position[2])),
        quaternion=(float(quaternion[0]), float(quaternion[1]), float(quaternion[2]), float(quaternion[3])),
        velocity=(float(velocity[0]), float(velocity[1]), float(velocity[2])),
    )


def _speed_profile(config: SimConfig, dt: float) -> FloatArray:
    """Horizontal speed: smooth ramp up, cruise, ramp down, then a short stop; plus two extra samples."""
    cruise_s = max(config.distance_m / config.speed_m_s - config.ramp_s, 0.0)
    ramp_n = round(config.ramp_s / dt)
    ramp = 0.5 * (1.0 - np.cos(np.pi * np.arange(ramp_n) / ramp_n))
    cruise = np.ones(round(cruise_s / dt))
    stop = np.zeros(round(1.0 / dt) + 2)
    return config.speed_m_s * np.concatenate([ramp, cruise, ramp[::-1], stop])


def _terrain(config: SimConfig, xy: FloatArray, phases: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Height and gradient of a tilted plane with smooth bumps."""
    slope = math.tan(math.radians(config.slope_deg))
    sx, sy = slope * math.cos(config.slope_azimuth_rad), slope * math.sin(config.slope_azimuth_rad)
    k = 2.0 * math.pi / config.bump_wavelength_m
    a = config.bump_amplitude_m
    u = k * xy[:, 0] + phases[0]
    w = 0.8 * k * xy[:, 1] + phases[1]
    z = sx * xy[:, 0] + sy * xy[:, 1] + a * np.sin(u) * np.sin(w)
    grad = np.column_stack([sx + a * k * np.cos(u) * np.sin(w), sy + a * 0.8 * k * np.sin(u) * np.cos(w)])
    return z, grad


def _terrain_attitude(yaw: FloatArray, grad: FloatArray) -> FloatArray:
    """Body axes: z along the terrain normal, x the tangent whose horizontal projection is the heading."""
    normal = np.column_stack([-grad[:, 0], -grad[:, 1], np.ones(yaw.size)])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    cos_y, sin_y = np.cos(yaw), np.sin(yaw)
    forward = np.column_stack([cos_y, sin_y, grad[:, 0] * cos_y + grad[:, 1] * sin_y])
    forward /= np.linalg.norm(forward, axis=1, keepdims=True)
    left = np.cross(normal, forward)
    return np.stack([forward, left, normal], axis=2)


def _log_batch(R: FloatArray) -> FloatArray:
    """Rotation vectors of a stack of small rotations (angles well below π)."""
    vee = 0.5 * np.stack([R[:, 2, 1] - R[:, 1, 2], R[:, 0, 2] - R[:, 2, 0], R[:, 1, 0] - R[:, 0, 1]], axis=1)
    sin_angle = np.linalg.norm(vee, axis=1)
    cos_angle = 0.5 * (np.trace(R, axis1=1, axis2=2) - 1.0)
    angle = np.arctan2(sin_angle, cos_angle)
    scale = np.where(sin_angle > 1e-12, angle / np.maximum(sin_angle, 1e-300), 1.0)
    return vee * scale[:, None]


def _slip_at(config: SimConfig, distance: FloatArray) -> FloatArray:
    slip = np.zeros_like(distance)
    for patch in config.slip_patches:
        slip[(distance >= patch.start_m) & (distance < patch.end_m)] = patch.slip
    return slip


def _random_walk(rng: np.random.Generator, sigma0: float, density: float, dt: float, count: int) -> FloatArray:
    start = rng.normal(0.0, sigma0, 3)
    steps = rng.normal(0.0, density * math.sqrt(dt), (count, 3))
    steps[0] = 0.0
    return start + np.cumsum(steps, axis=0)


def _wheel_samples(
    config: SimConfig, rng: np.random.Generator, truth: Truth, rotation: FloatArray, omega: FloatArray
) -> WheelSamples:
    """Encoders see the true motion scaled by ``1 / (1 - slip)``, plus white noise on each wheel speed."""
    every = config.imu_rate_hz // config.wheel_rate_hz
    ticks = np.arange(every, truth.t.size, every)
    body_velocity = np.einsum("kji,kj->ki", rotation[ticks], truth.velocity[ticks])
    speeds = np.zeros((ticks.size, 6))
    steering = np.zeros((ticks.size, 6))
    v_forward = np.zeros(ticks.size)
    yaw_rate = np.zeros(ticks.size)
    geometry = (config.wheel_radius_m, config.track_m, config.wheelbase_m)
    for j, tick in enumerate(ticks):
        scale = 1.0 / (1.0 - truth.slip[tick])
        true_yaw_rate = float(np.mean(omega[tick - every : tick, 2]))
        wheel_speed, wheel_steering = wheel_commands(body_velocity[j, 0] * scale, true_yaw_rate * scale, *geometry)
        speeds[j] = wheel_speed + rng.normal(0.0, config.wheel_speed_noise_rad_s, 6)
        steering[j] = wheel_steering
        v_forward[j], yaw_rate[j] = wheel_odometry(speeds[j], steering[j], *geometry)
    return WheelSamples(
        tick=ticks,
        t=truth.t[ticks],
        wheel_speeds=speeds,
        steering=steering,
        v_forward=v_forward,
        yaw_rate=yaw_rate,
        true_slip=truth.slip[ticks],
    )


def _vo_samples(
    config: SimConfig, rng: np.random.Generator, truth: Truth, rotation: FloatArray
) -> tuple[NDArray[np.int64], tuple[VoSample, ...]]:
    """Camera relative motion between consecutive frames, noise drawn from the covariance it reports."""
    every = config.imu_rate_hz // config.vo_rate_hz
    ticks = np.arange(every, truth.t.size, every)
    R_bc = np.asarray(config.camera_to_body_rotation, dtype=float)
    p_bc = np.asarray(config.camera_position_body, dtype=float)
    cov = np.diag([config.vo_translation_sigma_m**2] * 3 + [config.vo_rotation_sigma_rad**2] * 3)
    chol = np.linalg.cholesky(cov)
    samples = []
    for previous, current in itertools.pairwise(ticks):
        R_wc1, R_wc2 = rotation[previous] @ R_bc, rotation[current] @ R_bc
        p_wc1 = truth.position[previous] + rotation[previous] @ p_bc
        p_wc2 = truth.position[current] + rotation[current] @ p_bc
        R_true = R_wc1.T @ R_wc2
        t_true = R_wc1.T @ (p_wc2 - p_wc1)
        error = chol @ rng.normal(0.0, 1.0, 6)
        samples.append(
            VoSample(
                tick=int(current),
                t_prev=float(truth.t[previous]),
                t=float(truth.t[current]),
                R=R_true @ so3_exp(-error[3:]),
                t_vec=(1.0 + config.vo_scale_bias) * t_true - error[:3],
                cov=cov.copy(),
            )
        )
    return ticks, tuple(samples)
