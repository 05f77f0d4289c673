"""Error-state Kalman filter (ESKF) for a planetary rover: IMU prediction, wheel odometry, visual odometry.

Frames: world ENU (x east, y north, z up); body x forward, y left, z up; camera x right, y down, z forward.
Quaternions are ``[w, x, y, z]``, body to world (see :mod:`.rotations`). Time is float seconds, always
passed in by the caller; the filter never reads a clock.

Nominal state: position ``p`` (world), attitude ``q``, velocity ``v`` (world), gyro bias ``bg``, accel bias
``ba``, wheel-odometry scale ``c`` (wheel speed = ``c`` × true speed, so ``c = 1 / (1 - slip)``). The
error state and the models are in :mod:`.models`; ``P`` is 22×22 because six error states hold a clone of
position and attitude at the last camera frame.

Why stochastic cloning for VO rather than a VO-derived velocity: VO measures the relative pose between
two image times. Turned into a velocity over ``dt``, it would be applied as if independent of the
filter's own estimate of that same motion, which wheel odometry and the gyro have already corrected at
50-100 Hz; the two are correlated, so the velocity form double-counts and is over-confident, most of all
on rotation (VO's best quantity). Cloning the pose at the previous frame and applying
``h(x_clone, x_now)`` with the VO covariance as given is the consistent treatment (MSCKF-style, one clone),
costs six error states, and needs no tuning.

Why the odometry scale is held constant without VO: with only wheels and IMU, a slowly changing scale
and an accelerometer bias (or tilt error) explain the same data, so a freely varying ``c`` wanders and
drags the velocity with it (an EKF on the bilinear ``c·v`` even drifts systematically there). So ``c`` is
estimated, and gets process noise, only while VO is arriving (``odometry_scale_vo_window_s``); otherwise
it is held at its last value and treated as known, exactly like a plain wheel-odometry filter (its
variance is not folded into the wheel noise). When VO returns, or arrives for the first time, the scale
first gets the variance its Gauss-Markov model gained over the gap, along the velocity and position it
implies, so that VO can correct what the held scale got wrong instead of being refused by the gate.

Why the wheel yaw-rate row does not estimate the odometry scale: its Jacobian with respect to ``c`` is the
measured gyro rate, which is noisy; regressing on a noisy regressor biases ``c`` low (errors-in-variables),
so that row treats ``c`` as a *consider* parameter (its uncertainty is added to the row's noise) and ``c``
is estimated from the forward speed against VO and the accelerometer only.

The Kalman filter itself is filterpy's: one :class:`filterpy.kalman.KalmanFilter` over the error state
(``kf.x``, zero between steps, and ``kf.P``) does every prediction (``kf.predict(F=F, Q=Q)`` with this step's
error-state transition and noise) and every update (``kf.update(y, R=R, H=H)``: the error state is zero, so
its measurement is the innovation ``y`` itself; filterpy's Joseph form). Around it stays what makes it an
error-state filter: the nominal state is integrated here, and ``kf.x = K y`` is injected into it and reset
to zero after each update. Consider (Schmidt) states are handled after filterpy's update: for the optimal
gain the Joseph form is ``P - K S Kᵀ``, and a Schmidt update differs from it only in keeping the consider
block of ``P`` and not moving the consider states, so those are put back. Today's own numpy version of the
filter is :mod:`.reference_ekf` (tests and benches only).

Why a VO scale consider state: stereo VO measures distance a few tenths of a percent long or short for a
whole drive (calibration, disparity bias), and the wheel scale ``c`` is fitted to it, so every position
source shares that error. White per-frame noise averages it away and the filter became over-confident
along track (2-D position NEES 14 on hil_sim's default, about 50 on long). The VO translation is modelled
as ``(1 + s) t`` with ``s`` a random constant of σ ``vo_scale_sigma``, never estimated (nothing on board
observes it) but considered: its variance flows through the cross-covariances into the position.

Every measurement is gated on its NIS, filterpy's Mahalanobis distance squared (``kf.mahalanobis²``), before
it is kept: over the chi-square gate of its dimension (robot_localization's Mahalanobis gate, PX4 EKF2's
innovation test) the update is undone (filterpy's prior ``P`` restored, ``kf.x`` zeroed), counted as
rejected, and the state is left untouched. A run of rejections says the filter itself is off:
``scale_reset_after_wheel_rejections`` wheel or ``scale_reset_after_vo_rejections`` VO rejections in a row
re-open the odometry-scale variance (for VO together with the velocity it implies), and after
``*_readmit_after_rejections`` in a row the next measurement is re-admitted: the kinematic part of ``P``
(position, attitude, velocity, wheel scale and the clone) is inflated by the smallest power of two that
brings its NIS to the dimension's mean, at most ``readmit_max_inflation``, and it is applied (reason
``"readmitted"``); one needing more stays out, and the next is tried. After a gap or an impact the true
motion is then taken back instead of being rejected from then on.

A gyro-bias step (a few mrad/s, far outside the bias random walk) is estimated away by the filter itself,
slowly (the wheel yaw rate and VO rotation observe it; tens of seconds), and caught by a monitor: the bias
estimate now against the one ``gyro_bias_monitor_time_s`` ago, in units of what the random walk and the
two estimates' variances allow. (Whitened innovations were tried first: the filter absorbs a 4 mrad/s step
so quickly that they stay within noise.) Over ``gyro_bias_monitor_sigmas`` the gyro-bias variance is
re-opened to its initial value, so the rest of the step is estimated within seconds, and the step is
counted (``FilterState.gyro_bias_resets``, the localiser's `gyro_bias_resets` telemetry) for FDIR to watch.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field
from typing import cast

import numpy as np
from filterpy.kalman import KalmanFilter
from numpy.typing import ArrayLike, NDArray

from .chi2 import chi2_quantile
from .models import (
    ACCEL_BIAS,
    ATTITUDE,
    CLONE_ATTITUDE,
    CLONE_POSITION,
    GYRO_BIAS,
    N_FILTER,
    N_STATE,
    POSITION,
    SCALE,
    VELOCITY,
    VO_SCALE,
    body_motion_from_camera,
    fill_transition,
    gravity_model,
    visual_odometry_model,
    wheel_model,
)
from .params import InitialState, RoverEKFParams
from .rotations import (
    as_rotation_matrix,
    as_unit_quaternion,
    euler_from_quat,
    quat_integrate,
    quat_rotate,
    quat_to_matrix,
    so3_log,
)
from .slip import SlipCheckpoint, SlipEstimate, SlipEstimator

FloatArray = NDArray[np.float64]

SENSOR_IMU = "imu"
SENSOR_WHEEL = "wheel_odometry"
SENSOR_VO = "visual_odometry"
SENSOR_ACCEL = "accel_attitude"
SENSORS = (SENSOR_IMU, SENSOR_WHEEL, SENSOR_VO, SENSOR_ACCEL)

REASON_ACCEPTED = "accepted"
REASON_GATE = "nis_gate"
REASON_STALE = "stale"
REASON_NO_IMU = "no_imu"
REASON_MOVING = "moving"
REASON_NO_REFERENCE = "no_reference_frame"
REASON_BAD_S = "bad_innovation_covariance"
REASON_READMITTED = "readmitted"
APPLIED_REASONS = frozenset({REASON_ACCEPTED, REASON_READMITTED})

_CLONED = slice(0, 6)
_CLONE = slice(16, 22)
_NOT_CLONE = np.r_[0:16, 22:N_FILTER]
_KINEMATIC = np.r_[0:9, SCALE, 16:22]
"""Position, attitude, velocity, the wheel-odometry scale and the clone: what a re-admission inflates (the
biases are left: they change slowly, and inflating them would let one measurement drag them)."""
_MONITOR_PERIOD_S = 0.5
"""The gyro-bias monitor samples the bias estimate at most this often."""
_NOMINAL_IMU_RATE_HZ = 100.0
"""Used only to weigh a single IMU sample when no averaging interval is available."""


@dataclass(frozen=True)
class UpdateResult:
    """Outcome of one measurement update, for telemetry and events.

    ``reason`` is ``"accepted"``, ``"readmitted"`` (over the gate after a run of rejections, applied with the
    kinematic covariance inflated), or why it was not applied: ``"nis_gate"`` (rejected as an outlier),
    ``"stale"``, ``"no_imu"``, ``"moving"``, ``"no_reference_frame"``, ``"bad_innovation_covariance"``.
    ``innovation`` (``y``), ``innovation_covariance`` (``S``) and ``nis`` are ``nan`` when the update was
    skipped before they could be computed.
    """

    sensor: str
    accepted: bool
    nis: float
    innovation: FloatArray
    innovation_covariance: FloatArray
    reason: str
    gate: float
    rejected_count: int
    """Total NIS-gate rejections of this sensor so far (so the caller can raise an event)."""
    inflation: float = 1.0
    """Factor applied to the kinematic covariance to re-admit this measurement (1 otherwise)."""
    gyro_bias_reset: bool = False
    """This update made the gyro-bias monitor declare a bias step (and re-open the bias variance)."""


@dataclass(frozen=True)
class SensorStatus:
    """Per-sensor counters and last-update telemetry."""

    name: str
    last_time: float | None
    timed_out: bool
    accepted: int
    rejected: int
    skipped: int
    consecutive_rejections: int
    last_nis: float
    last_innovation: FloatArray
    last_reason: str


@dataclass(frozen=True)
class HealthReport:
    """Result of :meth:`RoverEKF.check_timeouts`: which sensors are silent, and what changed."""

    t: float
    degraded: bool
    timed_out: tuple[str, ...]
    newly_timed_out: tuple[str, ...]
    recovered: tuple[str, ...]


@dataclass(frozen=True)
class FilterState:
    """Snapshot of the estimate. ``covariance`` is the full 16×16 error-state ``P`` (``models.STATE_LABELS``)."""

    t: float
    position: FloatArray
    quaternion: FloatArray
    velocity: FloatArray
    gyro_bias: FloatArray
    accel_bias: FloatArray
    odometry_scale: float
    covariance: FloatArray
    sensors: dict[str, SensorStatus]
    degraded: bool
    slip: SlipEstimate
    scale_reopenings: int = 0
    """How often repeated wheel or VO rejections have re-opened the odometry-scale variance."""
    readmissions: int = 0
    """Measurements re-admitted after a run of gate rejections (all sensors)."""
    gyro_bias_resets: int = 0
    """Gyro-bias steps declared by the monitor (each re-opened the gyro-bias variance)."""
    gyro_bias_monitor: float = 0.0
    """Largest |mean whitened innovation| of the gyro-bias monitor, in units of its threshold (1 = alarm)."""
    vo_scale_sigma: float = 0.0
    """σ of the VO scale consider parameter (constant)."""

    @property
    def roll_pitch_yaw(self) -> tuple[float, float, float]:
        """Z-Y-X Euler angles of :attr:`quaternion`, radians."""
        return euler_from_quat(self.quaternion)


@dataclass(frozen=True)
class FilterCheckpoint:
    """Everything the filter carries from one call to the next, copied and read-only
    (:meth:`RoverEKF.checkpoint`): a filter resumed from it (:meth:`RoverEKF.resume`) goes on exactly as the
    one it was taken from. ``x`` and ``covariance`` are the augmented state and ``P`` (camera clone included)."""

    t: float
    x: FloatArray
    quaternion: FloatArray
    covariance: FloatArray
    clone_quaternion: FloatArray
    clone_t: float | None
    last_imu: FloatArray | None
    imu_integral: FloatArray
    imu_time: float
    wheel_mark: tuple[FloatArray, float]
    static_mark: tuple[FloatArray, float]
    wheel_speed_sum: float
    wheel_speed_count: int
    previous_mean_wheel_speed: float | None
    sensors: tuple[SensorStatus, ...]
    start_time: float
    last_vo_time: float
    scale_reopenings: int
    reported_timed_out: frozenset[str]
    slip: SlipCheckpoint
    readmissions: int = 0
    gyro_bias_resets: int = 0
    monitor_history: tuple[tuple[float, FloatArray, FloatArray], ...] = ()
    monitor_level: float = 0.0

    @property
    def finite(self) -> bool:
        """Whether the state and covariance are all finite (a state worth resuming from). One sum, as a
        nan or inf anywhere makes it non-finite (and so does an overflow, which is no state to keep either)."""
        return math.isfinite(float(self.x.sum()) + float(self.covariance.sum()) + float(self.quaternion.sum()))


@dataclass
class _SensorRecord:
    name: str
    timeout_s: float | None
    last_time: float | None = None
    timed_out: bool = False
    accepted: int = 0
    rejected: int = 0
    skipped: int = 0
    consecutive_rejections: int = 0
    last_nis: float = math.nan
    last_innovation: FloatArray = field(default_factory=lambda: np.zeros(0))
    last_reason: str = ""

    def snapshot(self) -> SensorStatus:
        return SensorStatus(
            name=self.name,
            last_time=self.last_time,
            timed_out=self.timed_out,
            accepted=self.accepted,
            rejected=self.rejected,
            skipped=self.skipped,
            consecutive_rejections=self.consecutive_rejections,
            last_nis=self.last_nis,
            last_innovation=self.last_innovation.copy(),
            last_reason=self.last_reason,
        )


class RoverEKF:
    """Error-state EKF fusing IMU, wheel odometry, visual odometry and gravity direction, on filterpy.

    ``kf`` is the :class:`filterpy.kalman.KalmanFilter` that holds the error state and its covariance and
    runs every predict and update; ``P`` is ``kf.P``.
    """

    def __init__(self, params: RoverEKFParams | None = None, initial: InitialState | None = None) -> None:
        self.params = params if params is not None else RoverEKFParams()
        initial = initial if initial is not None else InitialState()
        p = self.params
        self.t = _as_time(initial.t, "InitialState.t")
        # Additive parts of the nominal state, laid out like the error state so one ``+=`` injects a
        # correction; the attitude slots stay zero (attitudes live in the quaternions).
        self._x = np.zeros(N_FILTER)
        self._p, self._v = self._x[POSITION], self._x[VELOCITY]
        self._bg, self._ba = self._x[GYRO_BIAS], self._x[ACCEL_BIAS]
        self._clone_p = self._x[CLONE_POSITION]
        self._p[:] = _as_vector3(initial.position, "InitialState.position")
        self._v[:] = _as_vector3(initial.velocity, "InitialState.velocity")
        self._bg[:] = _as_vector3(initial.gyro_bias, "InitialState.gyro_bias")
        self._ba[:] = _as_vector3(initial.accel_bias, "InitialState.accel_bias")
        if not (math.isfinite(initial.odometry_scale) and initial.odometry_scale > 0.0):
            raise ValueError(f"InitialState.odometry_scale must be positive, got {initial.odometry_scale}")
        self._x[SCALE] = initial.odometry_scale
        self._q = as_unit_quaternion(initial.quaternion, "InitialState.quaternion")
        self._R = quat_to_matrix(self._q)
        self._scale_enabled = p.odometry_scale_sigma > 0.0

        variances = np.zeros(N_STATE)
        variances[POSITION] = p.initial_position_sigma**2
        variances[ATTITUDE] = (p.initial_tilt_sigma**2, p.initial_tilt_sigma**2, p.initial_yaw_sigma**2)
        variances[VELOCITY] = p.initial_velocity_sigma**2
        variances[GYRO_BIAS] = p.initial_gyro_bias_sigma**2
        variances[ACCEL_BIAS] = p.initial_accel_bias_sigma**2
        variances[SCALE] = p.initial_odometry_scale_sigma**2 if self._scale_enabled else 0.0
        self._zero_dx = np.zeros(N_FILTER)
        self._zero_dx.flags.writeable = False
        self.kf = KalmanFilter(dim_x=N_FILTER, dim_z=6)
        self.kf.x = self._zero_dx
        P = np.zeros((N_FILTER, N_FILTER))
        P[:N_STATE, :N_STATE] = np.diag(variances)
        P[VO_SCALE, VO_SCALE] = p.vo_scale_sigma**2
        self.kf.P = P
        self._clone_q = self._q.copy()
        self._clone_t: float | None = None
        self._clone_current_frame(None)

        self._F = np.eye(N_FILTER)
        noise_rates = np.zeros(N_FILTER)
        noise_rates[ATTITUDE] = p.gyro_noise_density**2
        noise_rates[VELOCITY] = p.accel_noise_density**2
        noise_rates[GYRO_BIAS] = p.gyro_bias_random_walk**2
        noise_rates[ACCEL_BIAS] = p.accel_bias_random_walk**2
        self._Q_rate = np.diag(noise_rates)
        self._Q_dt, self._Q = 0.0, np.zeros((N_FILTER, N_FILTER))
        self._wheel_noise = np.diag(
            [p.wheel_speed_noise**2, p.lateral_velocity_noise**2, p.vertical_velocity_noise**2, 0.0]
        )
        self._R_bc = np.asarray(p.camera_to_body_rotation, dtype=float)
        self._p_bc = np.asarray(p.camera_position_body, dtype=float)
        self._gates = {
            SENSOR_WHEEL: chi2_quantile(p.wheel_gate_probability, 4),
            SENSOR_VO: chi2_quantile(p.vo_gate_probability, 6),
            SENSOR_ACCEL: chi2_quantile(p.accel_gate_probability, 3),
        }
        self._readmit_after = {
            SENSOR_WHEEL: p.wheel_readmit_after_rejections,
            SENSOR_VO: p.vo_readmit_after_rejections,
            SENSOR_ACCEL: p.accel_readmit_after_rejections,
        }
        self._consider_always = (VO_SCALE,) if p.vo_scale_sigma > 0.0 else ()
        self._readmissions = 0
        self._gyro_bias_resets = 0
        self._monitor_history: deque[tuple[float, FloatArray, FloatArray]] = deque()
        """(t, gyro-bias estimate, its variances) every ``_MONITOR_PERIOD_S`` over the monitor window."""
        self._monitor_level = 0.0

        self._last_imu: FloatArray | None = None
        self._imu_integral = np.zeros(6)
        self._imu_time = 0.0
        self._wheel_mark = (np.zeros(6), 0.0)
        self._static_mark = (np.zeros(6), 0.0)
        self._wheel_speed_sum = 0.0
        self._wheel_speed_count = 0
        self._previous_mean_wheel_speed: float | None = None

        self._sensors = {
            SENSOR_IMU: _SensorRecord(SENSOR_IMU, p.imu_timeout_s),
            SENSOR_WHEEL: _SensorRecord(SENSOR_WHEEL, p.wheel_timeout_s),
            SENSOR_VO: _SensorRecord(SENSOR_VO, p.vo_timeout_s),
            SENSOR_ACCEL: _SensorRecord(SENSOR_ACCEL, None),
        }
        self._start_time = self.t
        self._last_vo_time = -math.inf
        self._scale_reopenings = 0
        self._reported_timed_out: set[str] = set()
        self._slip = SlipEstimator(p.slip_window_s, p.slip_min_wheel_distance_m)

    @property
    def P(self) -> FloatArray:
        """The error-state covariance: filterpy's ``kf.P`` (23×23, ``models`` order)."""
        return cast(FloatArray, self.kf.P)

    @P.setter
    def P(self, value: FloatArray) -> None:
        self.kf.P = value

    # ------------------------------------------------------------------ prediction

    def predict_imu(self, t: float, gyro: ArrayLike, accel: ArrayLike) -> None:
        """Propagate to ``t`` with an IMU sample (rad/s, m/s², body) covering the interval ending at ``t``.

        A sample at or slightly before the filter time (after a measurement moved the filter ahead) only
        becomes the latest sample; one older than ``max_measurement_lag_s`` raises ``ValueError``.
        """
        t = _as_time(t, "predict_imu: t")
        sample = _as_imu_sample(gyro, accel)
        if t < self.t - self.params.max_measurement_lag_s:
            raise ValueError(f"predict_imu: time went backwards (t={t} s, filter at {self.t} s)")
        if t > self.t:
            self._propagate(t - self.t, sample)
            self.t = t
        self._last_imu = sample
        record = self._sensors[SENSOR_IMU]
        self._mark_received(record, t)
        record.accepted += 1

    def _propagate(self, dt: float, sample: FloatArray) -> None:
        """Nominal-state integration and ``P = F P Fᵀ + Q`` over ``dt`` with a zero-order-hold sample."""
        R = self._R
        specific_force = sample[3:] - self._ba
        accel_world = R @ specific_force
        accel_world[2] -= self.params.gravity_m_s2
        self._p += (self._v + (0.5 * dt) * accel_world) * dt
        self._v += accel_world * dt
        self._q, self._R, R_step = quat_integrate(self._q, (sample[:3] - self._bg) * dt)
        scale_varies = self._scale_varies()
        decay = math.exp(-dt / self.params.odometry_scale_time_constant_s) if scale_varies else 1.0
        self._x[SCALE] = 1.0 + (self._x[SCALE] - 1.0) * decay

        F = self._F
        fill_transition(F, R, R_step, specific_force, dt, decay)
        if dt != self._Q_dt:
            self._Q_dt, self._Q = dt, self._Q_rate * dt
        Q = self._Q
        if scale_varies:
            Q = Q.copy()
            Q[SCALE, SCALE] += self.params.odometry_scale_sigma**2 * (1.0 - decay * decay)
        self.kf.predict(F=F, Q=Q)
        self._imu_integral += sample * dt
        self._imu_time += dt

    # ------------------------------------------------------------------ measurements

    def update_wheel_odometry(self, t: float, v_forward: float, yaw_rate: float) -> UpdateResult:
        """Wheel forward speed (m/s) and yaw rate (rad/s), with the non-holonomic constraints.

        Measurement ``[v_forward, 0, 0, yaw_rate]`` against :func:`.models.wheel_model`, using the mean
        gyro rate since the previous wheel update (so the yaw rate observes the gyro z bias).
        """
        t = _as_time(t, "update_wheel_odometry: t")
        v_forward = _as_finite(v_forward, "update_wheel_odometry: v_forward")
        yaw_rate = _as_finite(yaw_rate, "update_wheel_odometry: yaw_rate")
        record = self._sensors[SENSOR_WHEEL]
        self._mark_received(record, t)
        skip = self._align_time(t)
        if skip is not None:
            return self._skip(record, skip, 4)
        self._slip.add_wheel_speed(t, v_forward)
        self._wheel_speed_sum += v_forward
        self._wheel_speed_count += 1
        imu_mean, averaging_time = self._imu_mean_since(self._wheel_mark)
        self._wheel_mark = (self._imu_integral.copy(), self._imu_time)

        c = float(self._x[SCALE])
        gyro_rate_z = float(imu_mean[2])
        h, H = wheel_model(self._R, self._v, c, float(self._bg[2]), gyro_rate_z, N_FILTER)
        p = self.params
        yaw_rate_body = gyro_rate_z - float(self._bg[2])
        yaw_variance = p.wheel_yaw_rate_noise**2 + c * c * p.gyro_noise_density**2 / averaging_time
        if self._scale_varies():
            yaw_variance += yaw_rate_body * yaw_rate_body * float(self.P[SCALE, SCALE])
        H[3, SCALE] = 0.0
        if not self._scale_varies():
            H[0, SCALE] = 0.0
        R_meas = self._wheel_noise.copy()
        R_meas[3, 3] = yaw_variance
        y = np.array([v_forward - h[0], -h[1], -h[2], yaw_rate - h[3]])
        return self._apply(record, y, H, R_meas)

    def update_attitude_from_accel(self, t: float, accel: ArrayLike | None = None) -> UpdateResult:
        """Roll and pitch from the gravity direction, while the rover is nearly unaccelerated.

        ``accel`` defaults to the mean accelerometer reading since the previous call (averaging cuts noise
        and vibration). The linear acceleration implied by wheel odometry (change of mean forward speed,
        and centripetal ``v·ω``) is subtracted; the update is skipped with reason ``"moving"`` when that
        acceleration, ``| |a| − g |`` or the rotation rate exceed the static tolerances.
        """
        t = _as_time(t, "update_attitude_from_accel: t")
        record = self._sensors[SENSOR_ACCEL]
        self._mark_received(record, t)
        if self._last_imu is None:
            return self._skip(record, REASON_NO_IMU, 3)
        imu_mean, averaging_time = self._imu_mean_since(self._static_mark)
        self._static_mark = (self._imu_integral.copy(), self._imu_time)
        gyro_b = imu_mean[:3]
        accel_b = imu_mean[3:]
        if accel is not None:
            accel_b = _as_vector3(accel, "update_attitude_from_accel: accel")
            averaging_time = 1.0 / _NOMINAL_IMU_RATE_HZ
        linear_accel, linear_accel_variance = self._wheel_linear_acceleration(gyro_b, averaging_time)
        skip = self._align_time(t)
        if skip is not None:
            return self._skip(record, skip, 3)
        p = self.params
        rotation_rate = float(np.linalg.norm(gyro_b - self._bg))
        accel_error = abs(math.sqrt(float(accel_b @ accel_b)) - p.gravity_m_s2)
        if (
            accel_error > p.static_accel_tolerance
            or float(np.linalg.norm(linear_accel)) > p.static_accel_tolerance
            or rotation_rate > p.static_gyro_tolerance
        ):
            return self._skip(record, REASON_MOVING, 3)

        h, H = gravity_model(self._R, self._ba, p.gravity_m_s2, N_FILTER)
        y = accel_b - linear_accel - h
        R_meas = np.diag(p.accel_attitude_noise**2 + p.accel_noise_density**2 / averaging_time + linear_accel_variance)
        return self._apply(record, y, H, R_meas)

    def mark_camera_frame(self, t: float) -> None:
        """Make the current pose the reference for the next VO measurement (its ``t_prev`` will be ``t``).

        :meth:`update_visual_odometry` does this itself after every measurement; call this for the first
        frame, and after a frame on which VO failed.
        """
        t = _as_time(t, "mark_camera_frame: t")
        if self._align_time(t) is None:
            self._clone_current_frame(t)

    def update_visual_odometry(
        self, t: float, R: ArrayLike, t_vec: ArrayLike, cov: ArrayLike, t_prev: float
    ) -> UpdateResult:
        """Relative camera motion from the frame at ``t_prev`` to the frame at ``t``.

        ``X_prev = R @ X_curr + t_vec`` in the camera frame; ``cov`` is 6×6 over ``(tx, ty, tz, rx, ry, rz)``
        with the rotation error ``δr`` defined by ``R_true = R exp([δr]×)``. Applied against the pose
        cloned at ``t_prev``; then the current pose is cloned as the reference for the next frame (also
        when this measurement is not applied).
        """
        t = _as_time(t, "update_visual_odometry: t")
        t_prev = _as_time(t_prev, "update_visual_odometry: t_prev")
        if not t_prev < t:
            raise ValueError(f"update_visual_odometry: t_prev ({t_prev}) must be before t ({t})")
        R_meas = as_rotation_matrix(R, "update_visual_odometry: R")
        t_meas = _as_vector3(t_vec, "update_visual_odometry: t_vec")
        R_noise = _as_covariance(cov, 6, "update_visual_odometry: cov")
        record = self._sensors[SENSOR_VO]
        self._mark_received(record, t)
        skip = self._align_time(t)
        if skip is not None:
            return self._skip(record, skip, 6)
        if self._clone_t is None or abs(self._clone_t - t_prev) > self.params.vo_frame_time_tolerance_s:
            self._clone_current_frame(t)
            return self._skip(record, REASON_NO_REFERENCE, 6)
        if not self._scale_varies():
            self._catch_up_scale_variance(t - t_prev)
        # Only a measurement that reaches the gate makes the scale observable (stale ones say nothing).
        self._last_vo_time = max(self._last_vo_time, t)

        R_pred, t_pred, H = visual_odometry_model(
            quat_to_matrix(self._clone_q), self._clone_p, self._R, self._p, self._R_bc, self._p_bc, N_FILTER
        )
        y = np.concatenate((t_meas - t_pred, so3_log(R_pred.T @ R_meas)))
        result = self._apply(record, y, H, R_noise)
        if result.accepted:
            body_motion = body_motion_from_camera(R_meas, t_meas, self._R_bc, self._p_bc)
            self._slip.add_visual_motion(t_prev, t, float(np.linalg.norm(body_motion)))
        self._clone_current_frame(t)
        return result

    # ------------------------------------------------------------------ health and output

    def check_timeouts(self, t: float) -> HealthReport:
        """Flag sensors silent for longer than their timeout at time ``t``; report changes since last call.

        A sensor that has never reported counts from the filter's start time. Data arriving again clears
        its flag at once; the change shows in ``recovered`` on the next call.
        """
        t = _as_time(t, "check_timeouts: t")
        for record in self._sensors.values():
            if record.timeout_s is None:
                continue
            last = record.last_time if record.last_time is not None else self._start_time
            record.timed_out = t - last > record.timeout_s
        timed_out = {name for name, record in self._sensors.items() if record.timed_out}
        newly = tuple(sorted(timed_out - self._reported_timed_out))
        recovered = tuple(sorted(self._reported_timed_out - timed_out))
        self._reported_timed_out = timed_out
        return HealthReport(
            t=t,
            degraded=bool(timed_out),
            timed_out=tuple(sorted(timed_out)),
            newly_timed_out=newly,
            recovered=recovered,
        )

    def state(self) -> FilterState:
        """A copy of the current estimate, covariance and sensor status."""
        return FilterState(
            t=self.t,
            position=self._p.copy(),
            quaternion=self._q.copy(),
            velocity=self._v.copy(),
            gyro_bias=self._bg.copy(),
            accel_bias=self._ba.copy(),
            odometry_scale=float(self._x[SCALE]),
            covariance=self.P[:N_STATE, :N_STATE].copy(),
            sensors={name: record.snapshot() for name, record in self._sensors.items()},
            degraded=any(record.timed_out for record in self._sensors.values()),
            slip=self._slip.estimate(),
            scale_reopenings=self._scale_reopenings,
            readmissions=self._readmissions,
            gyro_bias_resets=self._gyro_bias_resets,
            gyro_bias_monitor=self._monitor_level,
            vo_scale_sigma=math.sqrt(float(self.P[VO_SCALE, VO_SCALE])),
        )

    def checkpoint(self) -> FilterCheckpoint:
        """A read-only copy of the whole filter state, to resume from after a restart."""
        return FilterCheckpoint(
            t=self.t, x=_frozen(self._x), quaternion=_frozen(self._q), covariance=_frozen(self.P),
            clone_quaternion=_frozen(self._clone_q), clone_t=self._clone_t,
            last_imu=None if self._last_imu is None else _frozen(self._last_imu),
            imu_integral=_frozen(self._imu_integral), imu_time=self._imu_time,
            wheel_mark=(_frozen(self._wheel_mark[0]), self._wheel_mark[1]),
            static_mark=(_frozen(self._static_mark[0]), self._static_mark[1]),
            wheel_speed_sum=self._wheel_speed_sum, wheel_speed_count=self._wheel_speed_count,
            previous_mean_wheel_speed=self._previous_mean_wheel_speed,
            sensors=tuple(record.snapshot() for record in self._sensors.values()),
            start_time=self._start_time, last_vo_time=self._last_vo_time,
            scale_reopenings=self._scale_reopenings, reported_timed_out=frozenset(self._reported_timed_out),
            slip=self._slip.checkpoint(), readmissions=self._readmissions,
            gyro_bias_resets=self._gyro_bias_resets, monitor_level=self._monitor_level,
            monitor_history=tuple((t, _frozen(b), _frozen(v)) for t, b, v in self._monitor_history),
        )

    def resume(self, checkpoint: FilterCheckpoint) -> None:
        """Take the state of ``checkpoint`` (from a filter with the same parameters); ValueError if it is
        malformed or not finite, and then the filter is left as it was."""
        shapes = {"x": (checkpoint.x, (N_FILTER,)), "quaternion": (checkpoint.quaternion, (4,)),
                  "covariance": (checkpoint.covariance, (N_FILTER, N_FILTER)),
                  "clone_quaternion": (checkpoint.clone_quaternion, (4,)),
                  "imu_integral": (checkpoint.imu_integral, (6,))}
        for name, (value, shape) in shapes.items():
            if np.shape(value) != shape:
                raise ValueError(f"RoverEKF.resume: {name} must have shape {shape}, got {np.shape(value)}")
        if not checkpoint.finite:
            raise ValueError("RoverEKF.resume: the checkpoint's state or covariance is not finite")
        unknown = {status.name for status in checkpoint.sensors} - set(self._sensors)
        if unknown:
            raise ValueError(f"RoverEKF.resume: unknown sensors {sorted(unknown)} (known: {sorted(self._sensors)})")
        self._slip.restore(checkpoint.slip)
        self.t = checkpoint.t
        self._x[:] = checkpoint.x
        self._q = checkpoint.quaternion.copy()
        self._R = quat_to_matrix(self._q)
        self.P = checkpoint.covariance.copy()
        self.kf.x = self._zero_dx
        self._clone_q = checkpoint.clone_quaternion.copy()
        self._clone_t = checkpoint.clone_t
        self._last_imu = None if checkpoint.last_imu is None else checkpoint.last_imu.copy()
        self._imu_integral = checkpoint.imu_integral.copy()
        self._imu_time = checkpoint.imu_time
        self._wheel_mark = (checkpoint.wheel_mark[0].copy(), checkpoint.wheel_mark[1])
        self._static_mark = (checkpoint.static_mark[0].copy(), checkpoint.static_mark[1])
        self._wheel_speed_sum = checkpoint.wheel_speed_sum
        self._wheel_speed_count = checkpoint.wheel_speed_count
        self._previous_mean_wheel_speed = checkpoint.previous_mean_wheel_speed
        for status in checkpoint.sensors:
            record = self._sensors[status.name]
            record.last_time, record.timed_out = status.last_time, status.timed_out
            record.accepted, record.rejected, record.skipped = status.accepted, status.rejected, status.skipped
            record.consecutive_rejections = status.consecutive_rejections
            record.last_nis, record.last_reason = status.last_nis, status.last_reason
            record.last_innovation = status.last_innovation.copy()
        self._start_time = checkpoint.start_time
        self._last_vo_time = checkpoint.last_vo_time
        self._scale_reopenings = checkpoint.scale_reopenings
        self._reported_timed_out = set(checkpoint.reported_timed_out)
        self._readmissions = checkpoint.readmissions
        self._gyro_bias_resets = checkpoint.gyro_bias_resets
        self._monitor_history = deque((t, b.copy(), v.copy()) for t, b, v in checkpoint.monitor_history)
        self._monitor_level = checkpoint.monitor_level

    # ------------------------------------------------------------------ internals

    def _align_time(self, t: float) -> str | None:
        """Bring the filter to a measurement at ``t``; returns a skip reason, or None if it can be applied.

        A measurement ahead of the filter is reached by propagating with the latest IMU sample held; one
        behind by up to ``max_measurement_lag_s`` is applied at the current time (no retrodiction).
        """
        if t > self.t:
            if self._last_imu is None:
                return REASON_NO_IMU
            self._propagate(t - self.t, self._last_imu)
            self.t = t
            return None
        if self.t - t > self.params.max_measurement_lag_s:
            return REASON_STALE
        return None

    def _apply(self, record: _SensorRecord, y: FloatArray, H: FloatArray, R: FloatArray) -> UpdateResult:
        """Update on filterpy, gate on its Mahalanobis distance, undo it if rejected, else inject ``K y``."""
        gate = self._gates[record.name]
        prior = self.P
        nis = self._filterpy_update(prior, y, H, R)
        inflation = 1.0
        S = self.kf.S
        record.last_nis = nis
        record.last_innovation = y
        applied_from = prior
        if math.isfinite(nis) and nis > gate and self._readmission_due(record):
            inflation = self._readmission_inflation(prior, H, R, y, gate)
            if inflation > 1.0:
                applied_from = _inflated(prior, inflation)
                self._filterpy_update(applied_from, y, H, R)
        if not math.isfinite(nis):
            self._undo_update(prior)
            record.skipped += 1
            record.last_reason = REASON_BAD_S
        elif nis > gate and inflation == 1.0:
            self._undo_update(prior)
            record.rejected += 1
            record.consecutive_rejections += 1
            record.last_reason = REASON_GATE
            self._reopen_scale_after_rejections(record)
        else:
            self._keep_update(applied_from)
            record.accepted += 1
            record.consecutive_rejections = 0
            record.last_reason = REASON_ACCEPTED if inflation == 1.0 else REASON_READMITTED
            self._readmissions += inflation > 1.0
        bias_reset = record.last_reason == REASON_ACCEPTED and self._monitor_gyro_bias()
        return UpdateResult(
            sensor=record.name,
            accepted=record.last_reason in APPLIED_REASONS,
            nis=nis,
            innovation=y.copy(),
            innovation_covariance=S,
            reason=record.last_reason,
            gate=gate,
            rejected_count=record.rejected,
            inflation=inflation,
            gyro_bias_reset=bias_reset,
        )

    def _filterpy_update(self, prior: FloatArray, y: FloatArray, H: FloatArray, R: FloatArray) -> float:
        """``kf.update`` from ``prior`` with the innovation as measurement (the error state is zero); NIS."""
        kf = self.kf
        kf.P = prior
        kf.x = self._zero_dx
        try:
            kf.update(y, R=R, H=H)
        except np.linalg.LinAlgError:
            kf.S = np.full((y.size, y.size), math.nan)
            return math.nan
        try:
            nis = float(kf.mahalanobis) ** 2
        except ValueError:  # yᵀ S⁻¹ y < 0: S is not positive definite
            return math.nan
        return nis if math.isfinite(nis) else math.nan

    def _undo_update(self, prior: FloatArray) -> None:
        """A measurement not applied: filterpy's prior covariance back, error state zero."""
        self.kf.P = prior
        self.kf.x = self._zero_dx

    def _keep_update(self, prior: FloatArray) -> None:
        """Schmidt-correct filterpy's posterior for the consider states, inject ``kf.x``, reset it."""
        kf = self.kf
        dx = kf.x
        P = kf.P
        consider = self._consider_always if self._scale_varies() else (*self._consider_always, SCALE)
        for i in consider:
            dx[i] = 0.0
            for j in consider:
                P[i, j] = prior[i, j]
        kf.P = 0.5 * (P + P.T)
        kf.x = self._zero_dx
        self._inject(dx)

    def _readmission_due(self, record: _SensorRecord) -> bool:
        every = self._readmit_after.get(record.name, 0)
        return every > 0 and record.consecutive_rejections + 1 >= every

    def _readmission_inflation(
        self, prior: FloatArray, H: FloatArray, R: FloatArray, y: FloatArray, gate: float
    ) -> float:
        """The smallest power of two by which the kinematic covariance must grow for this measurement's NIS
        to reach its mean (the dimension); 1 if even ``readmit_max_inflation`` is not enough."""
        factor = 2.0
        while factor <= self.params.readmit_max_inflation:
            S_inflated = H @ _inflated(prior, factor) @ H.T + R
            try:
                nis = float(y @ np.linalg.solve(S_inflated, y))
            except np.linalg.LinAlgError:
                return 1.0
            if nis <= min(float(y.size), gate):
                return factor
            factor *= 2.0
        return 1.0

    def _monitor_gyro_bias(self) -> bool:
        """Compare the gyro-bias estimate with the one ``gyro_bias_monitor_time_s`` ago; True on a bias step.

        The random walk lets the true bias move by ``σ_rw² W`` in that window and each estimate is uncertain
        by its own variance; the sum of the three is a conservative variance of the difference (the two
        estimates share information, so the true one is smaller). A change larger than
        ``gyro_bias_monitor_sigmas`` of it is a step. Only while VO is arriving: without it wheel slip is
        not estimated, and slip while turning pulls the bias estimate through the wheel yaw rate like a step
        would (8 false alarms on a wheel+IMU drive through 30-50 % slip patches).
        """
        p = self.params
        window = p.gyro_bias_monitor_time_s
        history = self._monitor_history
        if not self._scale_varies():
            history.clear()
            return False
        if p.gyro_bias_monitor_sigmas <= 0.0 or (history and self.t - history[-1][0] < _MONITOR_PERIOD_S):
            return False
        variance = np.diag(self.P)[GYRO_BIAS].copy()
        history.append((self.t, self._bg.copy(), variance))
        while len(history) > 1 and history[1][0] <= self.t - window:
            history.popleft()
        t0, bias0, variance0 = history[0]
        if self.t - t0 < window:
            return False
        allowed = variance0 + variance + p.gyro_bias_random_walk**2 * (self.t - t0)
        level = float(np.max(np.abs(self._bg - bias0) / np.sqrt(allowed))) / p.gyro_bias_monitor_sigmas
        self._monitor_level = level
        if level <= 1.0:
            return False
        self._reopen_gyro_bias()
        return True

    def _reopen_gyro_bias(self) -> None:
        """A gyro-bias step: raise its variance to at least the initial one (a PSD addition), so the next
        measurements re-estimate it quickly; restart the monitor's history."""
        floor = self.params.initial_gyro_bias_sigma**2
        P = self.P
        for i in range(GYRO_BIAS.start, GYRO_BIAS.stop):
            P[i, i] = max(float(P[i, i]), floor)
        self._monitor_history.clear()
        self._monitor_level = 0.0
        self._gyro_bias_resets += 1

    def _reopen_scale_after_rejections(self, record: _SensorRecord) -> None:
        """Every N consecutive wheel or VO rejections while VO is arriving, re-open the scale variance.

        Wheel rejections (the wheels disagree with a scale VO set: slip changed faster than modelled) raise
        ``P[c, c]`` to at least ``odometry_scale_sigma²``, so the next wheel update re-fits ``c`` against
        the velocity VO and the IMU hold. VO rejections mean the scale was pulled off (e.g. by monocular VO
        over uneven ground) and is now too confident for good VO to pass the gate; there the velocity
        follows the scale (the wheels measure ``c·v``), so the variance is added along the direction that
        keeps the wheel speed explained, ``δv_forward = -(v_forward / c) δc``, and the next VO can correct
        both. Either way a rank-one positive term is added, so ``P`` stays positive semi-definite, and the
        state itself is left alone.
        """
        every = {
            SENSOR_WHEEL: self.params.scale_reset_after_wheel_rejections,
            SENSOR_VO: self.params.scale_reset_after_vo_rejections,
        }.get(record.name)
        if every is None or record.consecutive_rejections % every != 0 or not self._scale_varies():
            return
        added = self.params.odometry_scale_sigma**2 - float(self.P[SCALE, SCALE])
        if added <= 0.0:
            return
        direction = np.zeros(N_FILTER)
        direction[SCALE] = 1.0
        if record.name == SENSOR_VO:
            forward = self._R[:, 0]
            direction[VELOCITY] = -(float(forward @ self._v) / float(self._x[SCALE])) * forward
        self.P += added * np.outer(direction, direction)
        self._scale_reopenings += 1

    def _catch_up_scale_variance(self, frame_interval: float) -> None:
        """VO is back after a gap (or here for the first time): give the held scale the variance its
        Gauss-Markov model would have gained while nobody could observe it.

        While held, the scale kept its variance although the real slip went on changing; the wheels
        measure ``c·v``, so the velocity was off along ``δv_forward = -(v_forward / c) δc`` all along, and
        the position since the cloned frame by that times the frame interval. The variance is added along
        that direction (rank one, ``P`` stays positive semi-definite), so this VO, which sees the error,
        is weighed against an honest prediction instead of being refused by the gate, and re-fits ``c``.
        On hil_sim's `default` start (a 17 deg downhill skid of -18 % before the first VO) the first
        three VO were refused and 0.13 m were lost at a claimed 0.03 m.
        """
        if not self._scale_enabled:
            return
        p = self.params
        gap = self.t - max(self._last_vo_time, self._start_time)
        kept = math.exp(-2.0 * max(gap, 0.0) / p.odometry_scale_time_constant_s)
        current = float(self.P[SCALE, SCALE])
        added = current * kept + p.odometry_scale_sigma**2 * (1.0 - kept) - current
        if added <= 0.0:
            return
        forward = self._R[:, 0]
        velocity_per_scale = -(float(forward @ self._v) / float(self._x[SCALE])) * forward
        direction = np.zeros(N_FILTER)
        direction[SCALE] = 1.0
        direction[VELOCITY] = velocity_per_scale
        direction[POSITION] = velocity_per_scale * frame_interval
        self.P += added * np.outer(direction, direction)

    def _scale_varies(self) -> bool:
        """Whether the odometry scale is estimated now: only while VO is arriving (see module notes)."""
        return self._scale_enabled and self.t - self._last_vo_time <= self.params.odometry_scale_vo_window_s

    def _inject(self, dx: FloatArray) -> None:
        """ESKF injection: fold ``dx`` into the nominal state.

        The reset Jacobian ``G = I - [½ δθ]×`` is taken as identity (as in most ESKF implementations):
        corrections are milliradians, so it would change ``P`` by about one part in a thousand.
        """
        self._x += dx
        self._x[ATTITUDE] = 0.0
        self._x[CLONE_ATTITUDE] = 0.0
        self._q = quat_rotate(self._q, dx[ATTITUDE])
        self._R = quat_to_matrix(self._q)
        if self._clone_t is not None:
            self._clone_q = quat_rotate(self._clone_q, dx[CLONE_ATTITUDE])

    def _imu_mean_since(self, mark: tuple[FloatArray, float]) -> tuple[FloatArray, float]:
        """Mean IMU sample (gyro, accel) since ``mark`` and the time it covers (latest sample if none)."""
        integral, time = mark
        elapsed = self._imu_time - time
        if elapsed > 0.0:
            return (self._imu_integral - integral) / elapsed, elapsed
        if self._last_imu is None:
            return np.concatenate((self._bg, self._R[2] * self.params.gravity_m_s2 + self._ba)), math.inf
        return self._last_imu, 1.0 / _NOMINAL_IMU_RATE_HZ

    def _wheel_linear_acceleration(self, gyro_b: FloatArray, interval: float) -> tuple[FloatArray, FloatArray]:
        """Body linear acceleration implied by wheel odometry since the last gravity update, and its variance.

        Forward: change of the mean wheel speed between consecutive intervals; lateral: centripetal
        ``v·ω_z``. Zero (no information) when no wheel data arrived in the interval.
        """
        if self._wheel_speed_count == 0:
            return np.zeros(3), np.zeros(3)
        mean_speed = self._wheel_speed_sum / self._wheel_speed_count
        previous = self._previous_mean_wheel_speed
        forward = 0.0 if previous is None else (mean_speed - previous) / interval
        yaw_rate = float(gyro_b[2] - self._bg[2])
        centripetal = mean_speed * yaw_rate
        speed_variance = self.params.wheel_speed_noise**2 / self._wheel_speed_count
        forward_variance = 0.0 if previous is None else 2.0 * speed_variance / (interval * interval)
        variance = np.array([forward_variance, speed_variance * yaw_rate * yaw_rate, 0.0])
        self._previous_mean_wheel_speed = mean_speed
        self._wheel_speed_sum = 0.0
        self._wheel_speed_count = 0
        return np.array([forward, centripetal, 0.0]), variance

    def _clone_current_frame(self, t: float | None) -> None:
        """Copy the current position and attitude (and their covariance) into the clone slots."""
        self._clone_p[:] = self._p
        self._clone_q = self._q.copy()
        self._clone_t = t
        P = self.P
        P[_CLONE, _NOT_CLONE] = P[_CLONED, _NOT_CLONE]
        P[_NOT_CLONE, _CLONE] = P[_NOT_CLONE, _CLONED]
        P[_CLONE, _CLONE] = P[_CLONED, _CLONED]

    def _mark_received(self, record: _SensorRecord, t: float) -> None:
        record.last_time = t if record.last_time is None else max(record.last_time, t)
        record.timed_out = False

    def _skip(self, record: _SensorRecord, reason: str, dim: int) -> UpdateResult:
        record.skipped += 1
        record.last_reason = reason
        return UpdateResult(
            sensor=record.name,
            accepted=False,
            nis=math.nan,
            innovation=np.full(dim, math.nan),
            innovation_covariance=np.full((dim, dim), math.nan),
            reason=reason,
            gate=self._gates.get(record.name, math.inf),
            rejected_count=record.rejected,
        )


def _inflated(P: FloatArray, factor: float) -> FloatArray:
    """``D P D`` with ``D`` = sqrt(factor) on the kinematic states, 1 elsewhere: positive semi-definite
    whenever ``P`` is (a congruence), the kinematic block times ``factor``, its cross terms times sqrt."""
    return _cross_inflation(P, math.sqrt(factor))


def _cross_inflation(P: FloatArray, root: float) -> FloatArray:
    scale = np.ones(P.shape[0])
    scale[_KINEMATIC] = root
    return P * np.outer(scale, scale)


def _frozen(array: FloatArray) -> FloatArray:
    """A read-only copy."""
    copy = array.copy()
    copy.flags.writeable = False
    return copy


def _as_time(t: float, name: str) -> float:
    if type(t) is float:
        value = t
    elif isinstance(t, (int, np.floating, np.integer)) and not isinstance(t, bool):
        value = float(t)
    else:
        raise ValueError(f"{name} must be a time in seconds (float), got {type(t).__name__}")
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value


def _as_finite(value: float, name: str) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(number):
        raise ValueError(f"{name} must be finite, got {value}")
    return number


def _as_imu_sample(gyro: ArrayLike, accel: ArrayLike) -> FloatArray:
    """``[gyro, accel]`` as one float 6-vector, validated (the per-sample hot path)."""
    gyro_b = np.asarray(gyro, dtype=float)
    accel_b = np.asarray(accel, dtype=float)
    if gyro_b.shape != (3,):
        raise ValueError(f"predict_imu: gyro must be 3 values (rad/s), got shape {gyro_b.shape}")
    if accel_b.shape != (3,):
        raise ValueError(f"predict_imu: accel must be 3 values (m/s^2), got shape {accel_b.shape}")
    sample = np.concatenate((gyro_b, accel_b))
    if not math.isfinite(float(sample @ sample)):
        raise ValueError(f"predict_imu: gyro and accel must be finite, got {sample!r}")
    return sample


def _as_vector3(value: ArrayLike, name: str) -> FloatArray:
    try:
        vector = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be 3 finite numbers, got {value!r}") from None
    if vector.shape != (3,) or not math.isfinite(float(vector @ vector)):
        raise ValueError(f"{name} must be 3 finite values, got {vector!r}")
    return vector


def _as_covariance(value: ArrayLike, dim: int, name: str) -> FloatArray:
    matrix = np.array(value, dtype=float)
    if matrix.shape != (dim, dim) or not np.all(np.isfinite(matrix)):
        raise ValueError(f"{name} must be a finite {dim}x{dim} matrix, got shape {matrix.shape}")
    if float(np.max(np.abs(matrix - matrix.T))) > 1e-9 * max(1.0, float(np.max(np.abs(matrix)))):
        raise ValueError(f"{name} must be symmetric")
    try:
        np.linalg.cholesky(matrix)
    except np.linalg.LinAlgError:
        raise ValueError(f"{name} must be positive definite") from None
    return matrix
