"""IMU consistency monitor: does the gyro agree with the wheels, and does the IMU read zero rotation and
one gravity when the rover stands still? A bias step, a drifting or a broken gyro/accelerometer shows
as a disagreement that no nominal drive produces.

Checks, over a trailing window of `window_s` (by message stamps, ending at the newest stamp that both
the IMU and the wheels have reached, so a delayed bus does not misalign them):

- yaw: the median gyro z rate against the median yaw rate of the wheel odometry (least squares over the
  six wheel velocities from encoder speeds and steering angles, the worst wheel left out when it
  disagrees: a stuck encoder or a stalled motor is not a gyro fault). Slip makes the body turn slower
  than the wheels, so the tolerance grows with the turn rate:
  `yaw_inconsistency = |gyro - odometry| / (yaw_abs_tol + yaw_rel_tol * max |odometry|)`. The planar
  odometry says nothing about a body that rolls or pitches fast (a rock climb, tipping): while any
  sample of the window reads a roll/pitch rate over `max_tilt_rate`, the yaw check is skipped;
- rest (every wheel still for the whole window): `rest_inconsistency` = the larger of
  |median gyro vector| / `rest_gyro_tol` and ||median accel| - gravity| / `rest_accel_tol`.

Values above 1 are inconsistent; the FDIR table adds the persistence. Published only when the window
holds enough samples (nothing during an IMU or wheel dropout: those have their own monitors), and the
rest channel only at rest. `forward_speed_m_s` (newest odometry) tells FDIR whether the rover moves.
Rate group: ctrl.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, Any, TypeVar

import msgspec
import numpy as np

from fsw.component import Component, Input, Overflow, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.vehicle import WHEELS, ImuSample, SteeringAngles, WheelEncoders
from fsw.params import Params

FloatArray = np.ndarray
Positive = Annotated[float, msgspec.Meta(gt=0.0)]

MARS_GRAVITY_M_S2 = 3.721

Sample = TypeVar("Sample", bound=tuple[Any, ...])


def wheel_positions(wheelbase_m: float, track_m: float) -> FloatArray:
    """Body-frame (x forward, y left) contact points of the six wheels, in `WHEELS` order, shape (6, 2)."""
    if not (wheelbase_m > 0 and track_m > 0):
        raise ValueError(f"wheel_positions: wheelbase_m and track_m must be > 0, got {wheelbase_m}, {track_m}")
    half_l, half_t = 0.5 * wheelbase_m, 0.5 * track_m
    return np.array([[half_l, half_t], [half_l, -half_t], [0.0, half_t], [0.0, -half_t],
                     [-half_l, half_t], [-half_l, -half_t]])


@dataclass(frozen=True)
class WheelMotion:
    """Body forward speed (m/s) and yaw rate (rad/s) from the wheels; `excluded` is the index of the wheel
    left out as inconsistent with the others, or -1."""

    forward_m_s: float
    yaw_rate_rad_s: float
    excluded: int = -1


def _fit(vx: FloatArray, vy: FloatArray, xy: FloatArray) -> tuple[float, float, FloatArray]:
    """Least squares of a rigid planar motion (v forward, w yaw rate) to wheel ground velocities:
    vx_i = v - w y_i, vy_i = w x_i. Returns (v, w, per-wheel residual speed)."""
    n = len(vx)
    a = np.zeros((2 * n, 2))
    a[:n, 0] = 1.0
    a[:n, 1] = -xy[:, 1]
    a[n:, 1] = xy[:, 0]
    b = np.concatenate([vx, vy])
    (v, w), *_ = np.linalg.lstsq(a, b, rcond=None)
    residual = np.hypot(vx - (v - w * xy[:, 1]), vy - w * xy[:, 0])
    return float(v), float(w), residual


def wheel_odometry(speeds_rad_s: Sequence[float], steering_rad: Sequence[float], wheel_xy: FloatArray,
                   wheel_radius_m: float, outlier_m_s: float) -> WheelMotion:
    """Rigid-body motion implied by the wheels; the wheel furthest off the fit is left out when it is more
    than `outlier_m_s` off (one stuck or stalled wheel must not look like a turn)."""
    speeds = np.asarray(speeds_rad_s, dtype=np.float64)
    steering = np.asarray(steering_rad, dtype=np.float64)
    count = len(wheel_xy)
    if speeds.shape != (count,) or steering.shape != (count,):
        raise ValueError(f"wheel_odometry: need {count} wheel speeds and steering angles, "
                         f"got {speeds.shape} and {steering.shape}")
    if not (np.all(np.isfinite(speeds)) and np.all(np.isfinite(steering))):
        raise ValueError("wheel_odometry: wheel speeds and steering angles must be finite")
    ground = speeds * wheel_radius_m
    vx, vy = ground * np.cos(steering), ground * np.sin(steering)
    v, w, residual = _fit(vx, vy, wheel_xy)
    worst = int(np.argmax(residual))
    if residual[worst] <= outlier_m_s:
        return WheelMotion(v, w)
    keep = np.arange(count) != worst
    v, w, _ = _fit(vx[keep], vy[keep], wheel_xy[keep])
    return WheelMotion(v, w, worst)


@dataclass(frozen=True)
class ConsistencyLimits:
    """Tolerances of the checks (see the module docstring)."""

    window_s: float = 1.0
    min_imu_samples: int = 20
    min_wheel_samples: int = 10
    yaw_abs_tol_rad_s: float = 0.03
    yaw_rel_tol: float = 0.35
    max_tilt_rate_rad_s: float = 0.2
    still_wheel_rad_s: float = 0.01
    rest_gyro_tol_rad_s: float = 0.01
    rest_accel_tol_m_s2: float = 0.15
    gravity_m_s2: float = MARS_GRAVITY_M_S2


@dataclass(frozen=True)
class ConsistencyResult:
    """One evaluation: yaw check (rad/s, and the ratio or None when skipped for tilting), rest check
    (ratio, or None when not at rest)."""

    gyro_yaw_rate_rad_s: float
    odometry_yaw_rate_rad_s: float
    yaw_residual_rad_s: float
    yaw_tolerance_rad_s: float
    yaw_inconsistency: float | None
    tilting: bool
    still: bool
    rest_inconsistency: float | None


class ImuConsistency:
    """Windows of IMU samples and wheel odometry, by stamp (seconds), and the checks over them."""

    def __init__(self, limits: ConsistencyLimits) -> None:
        self.limits = limits
        self._imu: deque[tuple[float, FloatArray, FloatArray]] = deque()
        self._wheels: deque[tuple[float, float, float]] = deque()

    def add_imu(self, t: float, gyro: Sequence[float], accel: Sequence[float]) -> None:
        """One IMU sample stamped `t`; ValueError (sample not taken) unless gyro and accel are 3 finite numbers."""
        g, a = np.asarray(gyro, dtype=np.float64), np.asarray(accel, dtype=np.float64)
        if g.shape != (3,) or a.shape != (3,) or not (np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
            raise ValueError(f"IMU sample at {t:.3f} s: gyro and accel must be 3 finite numbers each, "
                             f"got {list(gyro)}, {list(accel)}")
        self._imu.append((t, g, a))
        self._trim(self._imu)

    def add_wheels(self, t: float, yaw_rate_rad_s: float, max_wheel_rad_s: float) -> None:
        """Odometry yaw rate and the fastest wheel's |speed| at `t`; ValueError unless both are finite."""
        if not (math.isfinite(yaw_rate_rad_s) and math.isfinite(max_wheel_rad_s)):
            raise ValueError(f"wheel odometry at {t:.3f} s: yaw rate and wheel speed must be finite, "
                             f"got {yaw_rate_rad_s}, {max_wheel_rad_s}")
        self._wheels.append((t, yaw_rate_rad_s, max_wheel_rad_s))
        self._trim(self._wheels)

    def _trim(self, samples: deque[Sample]) -> None:
        """Keep two windows of history behind the newest sample (the other stream may lag)."""
        newest = samples[-1][0]
        while samples and samples[0][0] < newest - 2.0 * self.limits.window_s:
            samples.popleft()

    def evaluate(self) -> ConsistencyResult | None:
        """The checks over the window ending where both streams have arrived; None without enough data."""
        lim = self.limits
        if not self._imu or not self._wheels:
            return None
        end = min(self._imu[-1][0], self._wheels[-1][0])
        start = end - lim.window_s
        imu = [(g, a) for t, g, a in self._imu if start < t <= end]
        wheels = [(w, m) for t, w, m in self._wheels if start < t <= end]
        if len(imu) < lim.min_imu_samples or len(wheels) < lim.min_wheel_samples:
            return None
        gyro = np.median(np.array([g for g, _ in imu]), axis=0)
        accel = np.median(np.array([a for _, a in imu]), axis=0)
        odo = np.array([w for w, _ in wheels])
        odo_yaw = float(np.median(odo))
        residual = float(gyro[2]) - odo_yaw
        tolerance = lim.yaw_abs_tol_rad_s + lim.yaw_rel_tol * float(np.max(np.abs(odo)))
        tilting = max(math.hypot(float(g[0]), float(g[1])) for g, _ in imu) > lim.max_tilt_rate_rad_s
        covered = self._wheels[0][0] <= start
        still = covered and max(m for _, m in wheels) < lim.still_wheel_rad_s
        rest = None
        if still:
            rest = max(float(np.linalg.norm(gyro)) / lim.rest_gyro_tol_rad_s,
                       abs(float(np.linalg.norm(accel)) - lim.gravity_m_s2) / lim.rest_accel_tol_m_s2)
        ratio = None if tilting else abs(residual) / tolerance
        return ConsistencyResult(float(gyro[2]), odo_yaw, residual, tolerance, ratio, tilting, still, rest)


class ImuMonitorParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Rover geometry (as localisation's: wheel radius, track, wheelbase), the window, and the tolerances
    of the checks (module docstring). `outlier_m_s`: a wheel this far off the rigid-body fit is left out;
    `steering_match_s`: a wheel sample uses the newest steering sample stamped up to this much after it."""

    wheel_radius_m: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.1425
    track_m: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.2
    wheelbase_m: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.3
    window_s: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.0
    min_imu_samples: Annotated[int, msgspec.Meta(ge=1)] = 20
    min_wheel_samples: Annotated[int, msgspec.Meta(ge=1)] = 10
    yaw_abs_tol_rad_s: Positive = 0.03
    """Absolute yaw-rate tolerance: terrain turns the body by up to ~0.021 rad/s that the wheels do not see
    (a slip-patch skid on `default` seed 3 tripped 0.02); a 0.05 rad/s bias step still reads 1.7x over."""
    yaw_rel_tol: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.35
    max_tilt_rate_rad_s: Positive = 0.2
    outlier_m_s: Positive = 0.03
    still_wheel_rad_s: Positive = 0.01
    rest_gyro_tol_rad_s: Positive = 0.01
    rest_accel_tol_m_s2: Positive = 0.15
    gravity_m_s2: Positive = MARS_GRAVITY_M_S2
    steering_match_s: Annotated[float, msgspec.Meta(ge=0.0, le=1.0)] = 0.02


def consistency_limits(p: ImuMonitorParams) -> ConsistencyLimits:
    """The checks' tolerances from the monitor's parameters."""
    return ConsistencyLimits(
        window_s=p.window_s, min_imu_samples=p.min_imu_samples, min_wheel_samples=p.min_wheel_samples,
        yaw_abs_tol_rad_s=p.yaw_abs_tol_rad_s, yaw_rel_tol=p.yaw_rel_tol, max_tilt_rate_rad_s=p.max_tilt_rate_rad_s,
        still_wheel_rad_s=p.still_wheel_rad_s, rest_gyro_tol_rad_s=p.rest_gyro_tol_rad_s,
        rest_accel_tol_m_s2=p.rest_accel_tol_m_s2, gravity_m_s2=p.gravity_m_s2)


class ImuConsistencyMonitor(Component):
    """Gyro against wheel odometry, and the IMU at rest against zero rotation and gravity. Rate group: ctrl."""

    rate_group = "ctrl"
    params_type = ImuMonitorParams

    imu = Input(ImuSample, depth=64, overflow=Overflow.KEEP_ALL, doc="/vehicle/imu, 100 Hz")
    wheels = Input(WheelEncoders, depth=32, overflow=Overflow.KEEP_ALL, doc="/vehicle/wheels, 50 Hz")
    steering = Input(SteeringAngles, depth=32, overflow=Overflow.KEEP_ALL, doc="/vehicle/steering, 50 Hz")

    yaw_inconsistency = Telemetry(float, doc="|gyro z - odometry yaw rate| / tolerance; > 1 is inconsistent")
    yaw_residual_rad_s = Telemetry(float, units="rad/s", doc="median gyro z minus median odometry yaw rate")
    gyro_yaw_rate_rad_s = Telemetry(float, units="rad/s", doc="median gyro z over the window")
    odometry_yaw_rate_rad_s = Telemetry(float, units="rad/s", doc="median wheel-odometry yaw rate")
    rest_inconsistency = Telemetry(float, doc="at rest only: max(|gyro| / tol, ||accel| - g| / tol)")
    tilting = Telemetry(bool, doc="a roll/pitch rate over max_tilt_rate_rad_s in the window: yaw check skipped")
    still = Telemetry(bool, doc="every wheel still for the whole window")
    forward_speed_m_s = Telemetry(float, units="m/s", doc="newest wheel-odometry forward speed")
    excluded_wheel = Telemetry(str, doc="wheel left out of the newest odometry fit, or empty")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        p = self.p
        self.wheel_xy = wheel_positions(p.wheelbase_m, p.track_m)
        self.checks = ImuConsistency(consistency_limits(p))
        self.steering_history: deque[SteeringAngles] = deque(maxlen=64)
        self.last_motion: WheelMotion | None = None

    @property
    def p(self) -> ImuMonitorParams:
        """The parameters in force (a SET_PARAM replaces `params`; nothing keeps a copy)."""
        assert isinstance(self.params, ImuMonitorParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        """New geometry and tolerances from the next step; the windows keep their samples."""
        p = self.p
        self.wheel_xy = wheel_positions(p.wheelbase_m, p.track_m)
        self.checks.limits = consistency_limits(p)

    def step(self, ctx: StepContext) -> None:
        for sample in ctx.new(self.imu):
            try:
                self.checks.add_imu(sample.header.stamp_ns * 1e-9, sample.gyro, sample.accel)
            except ValueError as exc:
                ctx.event(Severity.WARNING_LO, "imu_check_bad_imu", f"IMU sample not used: {exc}")
        self.steering_history.extend(ctx.new(self.steering))
        for encoders in ctx.new(self.wheels):
            self._take_wheels(ctx, encoders)
        if self.last_motion is not None:
            ctx.tlm(self.forward_speed_m_s, self.last_motion.forward_m_s)
            excluded = self.last_motion.excluded
            ctx.tlm(self.excluded_wheel, WHEELS[excluded] if excluded >= 0 else "")
        result = self.checks.evaluate()
        if result is None:
            return
        if result.yaw_inconsistency is not None:
            ctx.tlm(self.yaw_inconsistency, result.yaw_inconsistency)
        ctx.tlm(self.tilting, result.tilting)
        ctx.tlm(self.yaw_residual_rad_s, result.yaw_residual_rad_s)
        ctx.tlm(self.gyro_yaw_rate_rad_s, result.gyro_yaw_rate_rad_s)
        ctx.tlm(self.odometry_yaw_rate_rad_s, result.odometry_yaw_rate_rad_s)
        ctx.tlm(self.still, result.still)
        if result.rest_inconsistency is not None:
            ctx.tlm(self.rest_inconsistency, result.rest_inconsistency)

    def _take_wheels(self, ctx: StepContext, encoders: WheelEncoders) -> None:
        stamp = encoders.header.stamp_ns
        latest = stamp + int(self.p.steering_match_s * 1e9)
        before = [s for s in self.steering_history if s.header.stamp_ns <= latest]
        if not before:
            return
        steering = max(before, key=lambda s: s.header.stamp_ns)
        try:
            motion = wheel_odometry(encoders.speeds_rad_s, steering.angles_rad, self.wheel_xy, self.p.wheel_radius_m,
                                    self.p.outlier_m_s)
        except ValueError as exc:
            ctx.event(Severity.WARNING_LO, "imu_check_bad_wheels", f"wheel sample not used: {exc}", stamp_ns=stamp)
            return
        self.last_motion = motion
        self.checks.add_wheels(stamp * 1e-9, motion.yaw_rate_rad_s,
                               float(np.max(np.abs(np.asarray(encoders.speeds_rad_s, dtype=np.float64)))))
