"""Parameters and initial state of the rover localisation filter."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .rotations import as_rotation_matrix

MARS_GRAVITY_M_S2 = 3.72076
"""Mean surface gravity of Mars."""

FORWARD_CAMERA_TO_BODY = ((0.0, 0.0, 1.0), (-1.0, 0.0, 0.0), (0.0, -1.0, 0.0))
"""Camera-to-body rotation of a camera looking along body x (camera z = body x, x = -body y, y = -body z)."""


@dataclass(frozen=True)
class RoverEKFParams:
    """Noise densities, gates, timeouts and geometry. Densities are continuous-time (per √Hz)."""

    gravity_m_s2: float = MARS_GRAVITY_M_S2
    gyro_noise_density: float = 2.5e-4
    """Gyro white noise, rad/s/√Hz."""
    gyro_bias_random_walk: float = 2e-5
    """Gyro bias random walk, rad/s²/√Hz."""
    accel_noise_density: float = 2e-3
    """Accelerometer white noise, m/s²/√Hz."""
    accel_bias_random_walk: float = 1e-4
    """Accelerometer bias random walk, m/s³/√Hz."""
    odometry_scale_sigma: float = 0.3
    """Stationary σ of the wheel-odometry scale (Gauss-Markov towards 1); 0 removes the state."""
    odometry_scale_time_constant_s: float = 30.0
    """Correlation time of the wheel-odometry scale (how long a slip condition is expected to last)."""
    odometry_scale_vo_window_s: float = 5.0
    """The scale varies (Gauss-Markov) only this long after a VO measurement; otherwise it is held, because
    without VO nothing tells wheel slip apart from accelerometer bias and tilt."""
    scale_reset_after_wheel_rejections: int = 25
    """While VO is arriving, this many consecutive wheel rejections re-open the scale variance to at least
    ``odometry_scale_sigma²`` (the wheels disagree with VO: slip has changed faster than modelled)."""
    scale_reset_after_vo_rejections: int = 3
    """While VO is arriving, this many consecutive VO rejections re-open the scale variance to at least
    ``odometry_scale_sigma²``, together with the velocity it implies (a scale pulled off by bad VO makes
    every good VO look like an outlier). In a consistent filter three in a row at the 0.999 gate happen by
    chance about once in 10⁹ updates; on bench_vo_drive's fused traverses 5 was too slow to unlock one drive."""
    vo_scale_sigma: float = 0.002
    """σ of the VO translation scale error (stereo VO over- or under-measures distance by a few tenths of a
    percent for a whole drive: a bias, which white per-frame noise cannot express). A Schmidt consider
    parameter: never estimated, but its variance is carried into the position covariance along track.
    0 removes it. 0.2 %: on hil_sim's default, long and slope (2 seeds each, bench_filter_consistency) the
    2-D position NEES is inside its bound on all three; 0.4 % made slope under-confident (NEES 0.16)."""
    wheel_readmit_after_rejections: int = 0
    """After this many consecutive gate rejections of the wheels, the next one is admitted with the
    kinematic covariance (position, attitude, velocity, wheel scale, clone) inflated until it fits; 0: never.
    Off by default: wheels refused for a run are most often slipping, and re-admitting them (at 50) threw a
    wheel+IMU-only drive through 30-50 % slip patches 140 % off instead of 17 %."""
    vo_readmit_after_rejections: int = 5
    """The same for VO, on by default: after a gap or an impact it is the filter, not the true motion VO
    measures, that is wrong."""
    accel_readmit_after_rejections: int = 0
    """The same for the gravity-direction update (off: vibration and unmodelled acceleration, not the
    filter, are what it is usually refused for)."""
    readmit_max_inflation: float = 64.0
    """Largest covariance factor a re-admission may apply (σ times 8); a measurement that would need more
    stays out. Unbounded inflation let one re-admitted VO throw a 30 %-wrong filter kilometres off."""
    gyro_bias_monitor_time_s: float = 10.0
    """Window of the gyro-bias monitor: it compares the bias estimate with the one this long ago."""
    gyro_bias_monitor_sigmas: float = 5.0
    """The monitor declares a gyro-bias step when the estimate moved by more than this many σ of what the
    random walk and the two estimates' variances allow; it then re-opens the gyro-bias variance (so the
    step is estimated away quickly) and counts it (`gyro_bias_resets`). 0: off."""
    wheel_speed_noise: float = 0.005
    """σ of the wheel-derived forward speed, m/s."""
    wheel_yaw_rate_noise: float = 0.01
    """σ of the wheel-derived yaw rate, rad/s."""
    lateral_velocity_noise: float = 0.01
    """σ of the non-holonomic pseudo-measurement 'body lateral velocity = 0', m/s."""
    vertical_velocity_noise: float = 0.01
    """σ of the pseudo-measurement 'body vertical velocity = 0', m/s."""
    accel_attitude_noise: float = 0.05
    """σ of vibration and unmodelled acceleration in the gravity-direction measurement, m/s²."""
    static_accel_tolerance: float = 0.1
    """Gravity update only when ``| |a| - g |`` and the wheel-derived acceleration are below this, m/s²."""
    static_gyro_tolerance: float = 0.1
    """Gravity update only when the bias-corrected rotation rate is below this, rad/s."""
    wheel_gate_probability: float = 0.999
    """Chi-square gate probability of the 4-D wheel update (1 disables the gate)."""
    vo_gate_probability: float = 0.999
    """Chi-square gate probability of the 6-D visual odometry update."""
    accel_gate_probability: float = 0.999
    """Chi-square gate probability of the 3-D gravity update."""
    imu_timeout_s: float | None = 0.1
    wheel_timeout_s: float | None = 0.5
    vo_timeout_s: float | None = 5.0
    """Seconds without data before a sensor is reported timed out; None: never (sensor optional)."""
    max_measurement_lag_s: float = 0.05
    """Measurements older than the filter time by more than this are skipped as stale."""
    vo_frame_time_tolerance_s: float = 1e-3
    """How close a VO ``t_prev`` must be to the time of the cloned camera frame."""
    camera_to_body_rotation: tuple[tuple[float, ...], ...] = FORWARD_CAMERA_TO_BODY
    camera_position_body: tuple[float, float, float] = (0.0, 0.0, 0.0)
    slip_window_s: float = 10.0
    slip_min_wheel_distance_m: float = 0.2
    initial_position_sigma: float = 0.01
    initial_tilt_sigma: float = 0.01
    initial_yaw_sigma: float = 0.01
    initial_velocity_sigma: float = 0.01
    initial_gyro_bias_sigma: float = 0.002
    initial_accel_bias_sigma: float = 0.02
    initial_odometry_scale_sigma: float = 0.05

    def __post_init__(self) -> None:
        positive = (
            "gravity_m_s2", "gyro_noise_density", "accel_noise_density", "odometry_scale_time_constant_s",
            "odometry_scale_vo_window_s",
            "wheel_speed_noise", "wheel_yaw_rate_noise", "lateral_velocity_noise", "vertical_velocity_noise",
            "accel_attitude_noise", "static_accel_tolerance", "static_gyro_tolerance",
            "max_measurement_lag_s", "vo_frame_time_tolerance_s", "slip_window_s", "gyro_bias_monitor_time_s",
            "slip_min_wheel_distance_m", "initial_position_sigma", "initial_tilt_sigma",
            "initial_yaw_sigma", "initial_velocity_sigma",
        )  # fmt: skip
        non_negative = (
            "gyro_bias_random_walk", "accel_bias_random_walk", "odometry_scale_sigma",
            "initial_gyro_bias_sigma", "initial_accel_bias_sigma", "initial_odometry_scale_sigma",
            "vo_scale_sigma", "gyro_bias_monitor_sigmas",
        )  # fmt: skip
        for name in positive:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value > 0.0):
                raise ValueError(f"RoverEKFParams.{name} must be positive and finite, got {value!r}")
        for name in non_negative:
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and math.isfinite(value) and value >= 0.0):
                raise ValueError(f"RoverEKFParams.{name} must be non-negative and finite, got {value!r}")
        for name in ("scale_reset_after_wheel_rejections", "scale_reset_after_vo_rejections"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 1):
                raise ValueError(f"RoverEKFParams.{name} must be a positive integer, got {value!r}")
        for name in ("wheel_readmit_after_rejections", "vo_readmit_after_rejections", "accel_readmit_after_rejections"):
            value = getattr(self, name)
            if not (isinstance(value, int) and not isinstance(value, bool) and value >= 0):
                raise ValueError(f"RoverEKFParams.{name} must be a non-negative integer (0: never), got {value!r}")
        if not (math.isfinite(self.readmit_max_inflation) and self.readmit_max_inflation >= 1.0):
            raise ValueError(
                f"RoverEKFParams.readmit_max_inflation must be at least 1, got {self.readmit_max_inflation}"
            )
        for name in ("wheel_gate_probability", "vo_gate_probability", "accel_gate_probability"):
            value = getattr(self, name)
            if not 0.0 < value <= 1.0:
                raise ValueError(f"RoverEKFParams.{name} must be in (0, 1] (1 disables the gate), got {value}")
        for name in ("imu_timeout_s", "wheel_timeout_s", "vo_timeout_s"):
            value = getattr(self, name)
            if value is not None and not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"RoverEKFParams.{name} must be positive or None (no timeout), got {value}")
        as_rotation_matrix(self.camera_to_body_rotation, "RoverEKFParams.camera_to_body_rotation")
        offset = np.asarray(self.camera_position_body, dtype=float)
        if offset.shape != (3,) or not np.all(np.isfinite(offset)):
            raise ValueError(f"RoverEKFParams.camera_position_body must be 3 finite values, got {offset!r}")


@dataclass(frozen=True)
class InitialState:
    """Where the filter starts (time in seconds); uncertainties come from :class:`RoverEKFParams`."""

    t: float = 0.0
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    quaternion: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gyro_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    accel_bias: tuple[float, float, float] = (0.0, 0.0, 0.0)
    odometry_scale: float = 1.0
