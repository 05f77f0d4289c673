"""Localiser component: the rover ESKF (:class:`RoverEKF`) fed by IMU, wheel odometry and visual odometry.

Inputs: `/vehicle/imu` (100 Hz, every queued sample is used), `/vehicle/wheels` with `/vehicle/steering`
(50 Hz, turned into forward speed and yaw rate by :func:`wheel_odometry`) and, optionally, `/vo/motion`.
Outputs: `/nav/pose` (PoseInFrame in `world`), `/nav/state` (NavState with the full covariance), and a
`world -> base_link_est` FrameTransform on `/tf`.

Time handling: a delayed fusion horizon with an output predictor (PX4 EKF2's design). VO reports the
motion between two camera frames well after the second one was taken (the VO component runs at
10 Hz after the simulator, and may wait for the partner image). The filter has no retrodiction, and its
VO update uses a pose cloned at the *previous* frame time against the pose *at* the current frame time,
so it must be at the frame time when a VO measurement is applied, and must have cloned its pose when it
passed the previous frame time. So every measurement is queued by its stamp, and the filter only fuses
up to `now - fusion_delay_s`, in stamp order (IMU, then wheels, then VO, then frame marks at equal
stamps). The published pose is that filter state carried forward to the newest IMU sample by plain
strapdown integration of the queued IMU samples (nominal state only: the published covariance is the
filter's at the fusion horizon, `fusion_delay_s` old). The cost is that corrections act `fusion_delay_s`
late, never the latency of the pose itself. The IMU samples in the delay are pre-integrated once each
(:class:`OutputPredictor`) instead of being integrated afresh at every step (:func:`propagate_nominal`,
83 µs for the 30 samples of 0.3 s). VO that comes later than the horizon is reported (`vo_late`)
and handed to the filter, which applies it within `max_measurement_lag_s` or skips it as stale. Sensor
timeouts (`degraded`, `sensor_timeout`) are judged at the horizon too, so they show `fusion_delay_s`
after the data stopped; `imu_age_s` is measured at the current time.

Camera frames (the cloning): the frames the filter must clone at are exactly the VO references, which
each VisualMotion names (`prev_stamp_ns`; its own `timestamp` is the current frame). A successful VO
update re-clones at its own frame by itself; a failed one (`ok=False`) is queued as a frame mark at its
stamp, so the next measurement, which is measured from that frame, finds its reference. The first
reference frame (which produced no message) is marked from the first message's `prev_stamp_ns` while
it is still ahead of the fusion horizon. Image stamps are deliberately not used: the VO component may
skip frames (`min_interval_s`), and cloning at a frame that is not a reference would orphan the next
measurement.

VO is measured by the left NavCam (stereo) or by either camera alone (monocular). The filter's camera
is the left one; a motion measured by the right camera is re-expressed in the left camera's frame
(:func:`motion_in_reference_camera`) before the update. The NavCam mounting in the parameters defaults
to the simulator's NavCam preset (rig centre 2.0 m above the body origin, 0.15 m baseline, 25 deg down).

The start pose (`start` = x, y, yaw) is a parameter; roll and pitch come from the mean of the first
`align_samples` accelerometer readings (the rover must be at rest then).

Restarts: after every completed step the framework keeps the localiser's `snapshot()` (a
:class:`LocaliserSnapshot`: the whole filter, its estimate and covariance, the measurements waiting for
the fusion horizon and the output predictor's IMU samples), and a restarted localiser is `restore()`d
from it, so it goes on from its last good state, not from `start`. What is lost is what came in during
the step that failed and the inputs its queues could not hold while it was down.
"""

from __future__ import annotations

import heapq
import math
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, fields, replace
from typing import Annotated, ClassVar

import msgspec
import numpy as np
from numpy.typing import NDArray

from components.frames import body_from_camera
from components.localisation.ekf import (
    REASON_ACCEPTED,
    REASON_GATE,
    REASON_READMITTED,
    SENSOR_ACCEL,
    SENSOR_IMU,
    SENSOR_VO,
    SENSOR_WHEEL,
    FilterCheckpoint,
    FilterState,
    HealthReport,
    RoverEKF,
    UpdateResult,
)
from components.localisation.models import STATE_LABELS
from components.localisation.params import InitialState, RoverEKFParams
from components.localisation.rotations import (
    attitude_from_gravity,
    euler_from_quat,
    quat_multiply,
    quat_normalize,
    quat_to_matrix,
)
from components.localisation.rotations import skew as skew_matrix
from components.localisation.wheel_odometry import wheel_odometry
from fsw.component import Component, Input, Output, Overflow, Telemetry
from fsw.context import StepContext
from fsw.msgs.core import Severity
from fsw.msgs.foxglove import FrameTransform, Pose, PoseInFrame, Quaternion, Time, Vector3
from fsw.msgs.nav import NavState, VisualMotion
from fsw.msgs.vehicle import ImuSample, SteeringAngles, WheelEncoders
from fsw.params import RESTART_ONLY, Params

FloatArray = NDArray[np.float64]

_NS = 1_000_000_000
_STEERING_QUEUE = 64
_STEERING_HISTORY = _STEERING_QUEUE
"""As long as the steering queue: every wheel sample a step drains (a second's worth after a restart)
finds the steering sample sent with it."""
_FRAME_HISTORY = 64
_SMALL_ANGLE = 1e-8
"""Below this rotation angle (rad) exp() uses its series (as in :mod:`.rotations`)."""
_CONJUGATE = np.array([1.0, -1.0, -1.0, -1.0])
_STEERING_MATCH_NS = 1_000_000
"""Steering and wheel messages closer than this are the same sample (the simulator sends them together)."""

MANAGED_EKF_FIELDS = frozenset(
    {"imu_timeout_s", "wheel_timeout_s", "vo_timeout_s", "camera_to_body_rotation", "camera_position_body"}
)
"""RoverEKFParams fields set from the Localiser's own parameters, so not overridable through `ekf`."""

SENSOR_LABELS = {SENSOR_IMU: "imu", SENSOR_WHEEL: "wheel", SENSOR_VO: "vo", SENSOR_ACCEL: "accel"}
"""Short sensor names used in event ids (`wheel_rejected`, `vo_rejected`, `accel_rejected`)."""


# -- parameters ---------------------------------------------------------------------------------------


class LocaliserParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Start pose, timing, rover and NavCam geometry, sensor timeouts, and filter tuning overrides."""

    start: Annotated[tuple[float, float, float], RESTART_ONLY] = (0.0, 0.0, 0.0)
    """Start pose in the world (ENU): x m, y m, yaw deg counter-clockwise from east."""
    start_z_m: Annotated[float, RESTART_ONLY] = 0.0
    """Height of the body origin (on the ground under the rover centre) at the start."""
    align_samples: Annotated[int, msgspec.Meta(ge=1, le=1000), RESTART_ONLY] = 10
    """Accelerometer samples averaged for the initial roll and pitch (the rover at rest)."""
    fusion_delay_s: Annotated[float, msgspec.Meta(ge=0.0, le=2.0)] = 0.3
    """How far behind the current time the filter fuses, so late VO still lands at its frame time. The
    default covers the VO component waiting `pair_timeout_s` (0.25 s) for a lost partner camera."""
    pose_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 50.0
    state_rate_hz: Annotated[float, msgspec.Meta(gt=0.0, le=1000.0)] = 10.0
    """Rate of /nav/state and of the FrameTransform."""
    attitude_update_rate_hz: Annotated[float, msgspec.Meta(ge=0.0, le=100.0)] = 10.0
    """Gravity-direction (roll/pitch) updates; the filter applies them only at rest. 0 disables them."""
    wheel_radius_m: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.1425
    track_m: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.2
    wheelbase_m: Annotated[float, msgspec.Meta(gt=0.0, le=10.0)] = 1.3
    camera_rig_position_body: tuple[float, float, float] = (0.0, 0.0, 2.0)
    """Midpoint of the NavCam pair in the body frame (x fwd, y left, z up; origin on the ground), m."""
    camera_baseline_m: Annotated[float, msgspec.Meta(gt=0.0, le=2.0)] = 0.15
    camera_pitch_down_deg: Annotated[float, msgspec.Meta(ge=-90.0, le=90.0)] = 25.0
    left_camera: str = "navcam_left"
    """VisualMotion.camera of the left NavCam (the filter's camera; an empty name also means it)."""
    right_camera: str = "navcam_right"
    imu_timeout_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.1
    wheel_timeout_s: Annotated[float, msgspec.Meta(ge=0.0, le=60.0)] = 0.5
    vo_timeout_s: Annotated[float, msgspec.Meta(ge=0.0, le=600.0)] = 5.0
    uncertainty_min_distance_m: Annotated[float, msgspec.Meta(gt=0.0, le=1e4)] = 10.0
    """`pos_std_pct` divides by at least this distance (so the start of a drive does not read as 100 %)."""
    """Seconds without data before a sensor is timed out (0: never). VO never times out when `vo` is not
    connected."""
    publish_tf: bool = True
    ekf: Annotated[dict[str, float], RESTART_ONLY] = {}
    """Overrides of RoverEKFParams fields by name (noise densities, gates, initial sigmas, gravity...).
    Restart-only: the filter is built with them (its state layout depends on the scale sigma). The start
    pose and the alignment take effect only when the filter starts, so they are restart-only too."""

    def __post_init__(self) -> None:
        ekf_params(self, vo_connected=True)


def ekf_params(params: LocaliserParams, *, vo_connected: bool) -> RoverEKFParams:
    """The filter's parameters: its defaults, the `ekf` overrides, timeouts and the left NavCam mounting."""
    known = {f.name: f for f in fields(RoverEKFParams)}
    overrides: dict[str, float | int] = {}
    for name, value in params.ekf.items():
        if name not in known:
            raise ValueError(f"ekf.{name}: unknown filter parameter (known: {', '.join(sorted(known))})")
        if name in MANAGED_EKF_FIELDS:
            raise ValueError(f"ekf.{name}: set by the Localiser's own parameters, not through ekf")
        default = getattr(RoverEKFParams, name)
        if isinstance(default, int) and not isinstance(default, bool):
            if not float(value).is_integer():
                raise ValueError(f"ekf.{name}: must be a whole number, got {value}")
            overrides[name] = int(value)
        else:
            overrides[name] = float(value)
    R_bc = body_from_camera(math.radians(params.camera_pitch_down_deg))
    left, _ = navcam_positions(params)
    try:
        return replace(
            RoverEKFParams(),
            imu_timeout_s=params.imu_timeout_s or None,
            wheel_timeout_s=params.wheel_timeout_s or None,
            vo_timeout_s=(params.vo_timeout_s or None) if vo_connected else None,
            camera_to_body_rotation=_rows(R_bc),
            camera_position_body=_triple(left),
            **overrides,  # type: ignore[arg-type]
        )
    except ValueError as exc:
        raise ValueError(f"ekf: {exc}") from None


# -- geometry -----------------------------------------------------------------------------------------


def navcam_positions(params: LocaliserParams) -> tuple[FloatArray, FloatArray]:
    """Optical centres of the left and right NavCam in the body frame (half a baseline either side)."""
    x_axis = body_from_camera(math.radians(params.camera_pitch_down_deg))[:, 0]
    centre = np.asarray(params.camera_rig_position_body, dtype=np.float64)
    half = 0.5 * params.camera_baseline_m * x_axis
    return centre - half, centre + half


def right_camera_offset(params: LocaliserParams) -> FloatArray:
    """The right NavCam's origin in the left NavCam's frame."""
    left, right = navcam_positions(params)
    R_cb = body_from_camera(math.radians(params.camera_pitch_down_deg)).T
    return R_cb @ (right - left)


def motion_in_reference_camera(
    R: FloatArray, t: FloatArray, cov: FloatArray, offset: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """A camera's relative motion re-expressed for a rigidly attached camera with the same orientation.

    ``offset`` is the measuring camera's origin in the reference camera's frame (``X_ref = X_cam +
    offset``). ``X_prev = R X_curr + t`` becomes ``X_prev = R X_curr + t + (I - R) offset``; with
    ``R_true = R exp([δr]×)`` the translation error gains ``R [offset]× δr``, so the covariance
    (tx, ty, tz, rx, ry, rz) is carried by ``J = [[I, R [offset]×], [0, I]]``.
    """
    J = np.eye(6)
    J[0:3, 3:6] = R @ skew_matrix(offset)
    return R, t + offset - R @ offset, J @ cov @ J.T


ImuTriple = tuple[float, float, float]


def propagate_nominal(
    state: FilterState, samples: Iterable[tuple[int, ImuTriple, ImuTriple]], gravity_m_s2: float
) -> tuple[FloatArray, FloatArray, FloatArray, float]:
    """Carry the filter's nominal state forward through IMU samples newer than it (output predictor).

    The same strapdown step as the filter's prediction (zero-order hold, a sample stamped ``t_i`` in ns
    covering the interval ending at ``t_i``; position with the mid-step velocity, then velocity, then
    attitude ``q ⊗ exp((ω - bg) dt)``), with the filter's biases. Plain floats rather than numpy, because
    it runs over every sample in the fusion delay at every step. Returns position, quaternion
    [w, x, y, z], velocity and the time reached (s).
    """
    px, py, pz = (float(c) for c in state.position)
    vx, vy, vz = (float(c) for c in state.velocity)
    qw, qx, qy, qz = (float(c) for c in state.quaternion)
    bgx, bgy, bgz = (float(c) for c in state.gyro_bias)
    bax, bay, baz = (float(c) for c in state.accel_bias)
    t = state.t
    for stamp_ns, gyro, accel in samples:
        t_i = stamp_ns / _NS
        dt = t_i - t
        if dt <= 0.0:
            continue
        fx, fy, fz = accel[0] - bax, accel[1] - bay, accel[2] - baz
        xx, yy, zz, xy, xz, yz = qx * qx, qy * qy, qz * qz, qx * qy, qx * qz, qy * qz
        wx, wy, wz = qw * qx, qw * qy, qw * qz
        ax = (1.0 - 2.0 * (yy + zz)) * fx + 2.0 * (xy - wz) * fy + 2.0 * (xz + wy) * fz
        ay = 2.0 * (xy + wz) * fx + (1.0 - 2.0 * (xx + zz)) * fy + 2.0 * (yz - wx) * fz
        az = 2.0 * (xz - wy) * fx + 2.0 * (yz + wx) * fy + (1.0 - 2.0 * (xx + yy)) * fz - gravity_m_s2
        half_dt = 0.5 * dt
        px, py, pz = px + (vx + half_dt * ax) * dt, py + (vy + half_dt * ay) * dt, pz + (vz + half_dt * az) * dt
        vx, vy, vz = vx + ax * dt, vy + ay * dt, vz + az * dt
        rx, ry, rz = (gyro[0] - bgx) * dt, (gyro[1] - bgy) * dt, (gyro[2] - bgz) * dt
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        dw, scale = (1.0, 0.5) if angle < _SMALL_ANGLE else (math.cos(0.5 * angle), math.sin(0.5 * angle) / angle)
        dx, dy, dz = scale * rx, scale * ry, scale * rz
        qw, qx, qy, qz = (qw * dw - qx * dx - qy * dy - qz * dz, qw * dx + qx * dw + qy * dz - qz * dy,
                          qw * dy - qx * dz + qy * dw + qz * dx, qw * dz + qx * dy - qy * dx + qz * dw)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        qw, qx, qy, qz = qw / norm, qx / norm, qy / norm, qz / norm
        t = t_i
    return np.array([px, py, pz]), np.array([qw, qx, qy, qz]), np.array([vx, vy, vz]), t


_Increment = tuple[int, tuple[float, float, float, float], ImuTriple, ImuTriple, float]
"""(stamp ns, ΔR as a quaternion [w, x, y, z], Δv, Δp, T) pre-integrated from the anchor."""


class OutputPredictor:
    """The output predictor of :func:`propagate_nominal`, pre-integrated so that each IMU sample is
    integrated once rather than at every step (IMU pre-integration, Lupton & Sukkarieh 2012).

    From an anchor time and fixed biases it keeps, after each sample, the rotation ``ΔR``, velocity change
    ``Δv`` and displacement ``Δp`` in the anchor's body frame, without gravity. Strapdown integration is
    linear in the start state, so the state after sample ``n`` from the filter state at a later sample
    ``f`` is exactly ``R = R_f ΔR_fn``, ``v = v_f - g T + R_f Δv_fn``, ``p = p_f + v_f T - ½ g T² + R_f Δp_fn``
    with ``ΔR_fn = ΔR_fᵀ ΔR_n``, ``Δv_fn = ΔR_fᵀ (Δv_n - Δv_f)``, ``Δp_fn = ΔR_fᵀ (Δp_n - Δp_f - Δv_f T_fn)``:
    the same sums as :func:`propagate_nominal`, regrouped. It re-anchors (integrating the samples after the
    filter time afresh) when the filter time is not a sample stamp, when the filter's biases have moved
    by more than ``bias_tolerance`` from the anchor's (which would change the sums), or every
    ``max_age_ns``. Derived state only: a restored localiser rebuilds it at its first step.
    """

    def __init__(self, gyro_bias_tolerance: float = 1e-5, accel_bias_tolerance: float = 1e-4,
                 max_age_ns: int = 2 * _NS) -> None:
        self.gyro_bias_tolerance = gyro_bias_tolerance
        self.accel_bias_tolerance = accel_bias_tolerance
        self.max_age_ns = max_age_ns
        self.anchor_ns: int | None = None
        self.gyro_bias = (0.0, 0.0, 0.0)
        self.accel_bias = (0.0, 0.0, 0.0)
        self.increments: deque[_Increment] = deque()
        self.rebuilds = 0

    def add(self, stamp_ns: int, gyro: ImuTriple, accel: ImuTriple) -> None:
        """Integrate one new sample (after the anchor), as :func:`propagate_nominal` does."""
        if self.anchor_ns is None or stamp_ns <= self.anchor_ns:
            return
        if self.increments:
            t_prev, (qw, qx, qy, qz), (vx, vy, vz), (px, py, pz), T = self.increments[-1]
        else:
            t_prev, qw, qx, qy, qz, vx, vy, vz, px, py, pz, T = self.anchor_ns, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, \
                0.0, 0.0, 0.0, 0.0, 0.0
        if stamp_ns <= t_prev:
            return
        dt = (stamp_ns - t_prev) / _NS
        bax, bay, baz = self.accel_bias
        bgx, bgy, bgz = self.gyro_bias
        fx, fy, fz = accel[0] - bax, accel[1] - bay, accel[2] - baz
        xx, yy, zz, xy, xz, yz = qx * qx, qy * qy, qz * qz, qx * qy, qx * qz, qy * qz
        wx, wy, wz = qw * qx, qw * qy, qw * qz
        ax = (1.0 - 2.0 * (yy + zz)) * fx + 2.0 * (xy - wz) * fy + 2.0 * (xz + wy) * fz
        ay = 2.0 * (xy + wz) * fx + (1.0 - 2.0 * (xx + zz)) * fy + 2.0 * (yz - wx) * fz
        az = 2.0 * (xz - wy) * fx + 2.0 * (yz + wx) * fy + (1.0 - 2.0 * (xx + yy)) * fz
        half_dt = 0.5 * dt
        px, py, pz = px + (vx + half_dt * ax) * dt, py + (vy + half_dt * ay) * dt, pz + (vz + half_dt * az) * dt
        vx, vy, vz = vx + ax * dt, vy + ay * dt, vz + az * dt
        rx, ry, rz = (gyro[0] - bgx) * dt, (gyro[1] - bgy) * dt, (gyro[2] - bgz) * dt
        angle = math.sqrt(rx * rx + ry * ry + rz * rz)
        dw, scale = (1.0, 0.5) if angle < _SMALL_ANGLE else (math.cos(0.5 * angle), math.sin(0.5 * angle) / angle)
        dx, dy, dz = scale * rx, scale * ry, scale * rz
        qw, qx, qy, qz = (qw * dw - qx * dx - qy * dy - qz * dz, qw * dx + qx * dw + qy * dz - qz * dy,
                          qw * dy - qx * dz + qy * dw + qz * dx, qw * dz + qx * dy - qy * dx + qz * dw)
        norm = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        self.increments.append((stamp_ns, (qw / norm, qx / norm, qy / norm, qz / norm), (vx, vy, vz),
                                (px, py, pz), T + dt))

    def predict(self, state: FilterState, filter_ns: int, samples: Iterable[tuple[int, ImuTriple, ImuTriple]],
                gravity_m_s2: float) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """:func:`propagate_nominal` of ``state`` (the filter at ``filter_ns``) through ``samples``."""
        while self.increments and self.increments[0][0] < filter_ns:
            self.increments.popleft()
        at_sample = filter_ns == self.anchor_ns or bool(self.increments and self.increments[0][0] == filter_ns)
        if not at_sample or self._biases_moved(state) or filter_ns - (self.anchor_ns or 0) > self.max_age_ns:
            self._rebuild(state, filter_ns, samples)
        if not self.increments or self.increments[-1][0] == filter_ns:
            return state.position.copy(), state.quaternion.copy(), state.velocity.copy(), state.t
        if self.increments[0][0] == filter_ns:
            _, q_f, v_f, p_f, T_f = self.increments[0]
        else:
            q_f, v_f, p_f, T_f = (1.0, 0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), 0.0
        stamp_n, q_n, v_n, p_n, T_n = self.increments[-1]
        R_f_inv = quat_to_matrix(np.asarray(q_f)).T
        T = T_n - T_f
        dq = quat_multiply(np.asarray(q_f) * _CONJUGATE, np.asarray(q_n))
        dv = R_f_inv @ (np.asarray(v_n) - v_f)
        dp = R_f_inv @ (np.asarray(p_n) - p_f - np.asarray(v_f) * T)
        R = quat_to_matrix(state.quaternion)
        gravity = np.array([0.0, 0.0, gravity_m_s2])
        position = state.position + state.velocity * T - (0.5 * T * T) * gravity + R @ dp
        velocity = state.velocity - T * gravity + R @ dv
        quaternion = quat_normalize(quat_multiply(state.quaternion, dq))
        return position, quaternion, velocity, stamp_n / _NS

    def reset(self) -> None:
        """Forget the pre-integration (after a restore): the next prediction rebuilds it."""
        self.anchor_ns = None
        self.increments.clear()

    def _biases_moved(self, state: FilterState) -> bool:
        gyro = max(abs(float(a) - b) for a, b in zip(state.gyro_bias, self.gyro_bias, strict=True))
        accel = max(abs(float(a) - b) for a, b in zip(state.accel_bias, self.accel_bias, strict=True))
        return gyro > self.gyro_bias_tolerance or accel > self.accel_bias_tolerance

    def _rebuild(self, state: FilterState, filter_ns: int,
                 samples: Iterable[tuple[int, ImuTriple, ImuTriple]]) -> None:
        self.anchor_ns = filter_ns
        self.gyro_bias = _triple(state.gyro_bias)
        self.accel_bias = _triple(state.accel_bias)
        self.increments.clear()
        self.rebuilds += 1
        for stamp_ns, gyro, accel in samples:
            self.add(stamp_ns, gyro, accel)


# -- the fusion queue ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class ImuItem:
    """One IMU sample (rad/s, m/s², body), covering the interval that ends at its stamp."""

    gyro: FloatArray
    accel: FloatArray


@dataclass(frozen=True)
class WheelItem:
    """Body forward speed (m/s) and yaw rate (rad/s) from the wheel encoders and steering."""

    v_forward: float
    yaw_rate: float


@dataclass(frozen=True)
class VoItem:
    """A VO measurement in the filter's (left) camera frame, from the frame stamped ``prev_ns``."""

    R: FloatArray
    t: FloatArray
    cov: FloatArray
    prev_ns: int


@dataclass(frozen=True)
class FrameMark:
    """Clone the pose at this stamp: a VO reference frame that no successful update clones."""


Item = ImuItem | WheelItem | VoItem | FrameMark
_PRIORITY = {ImuItem: 0, WheelItem: 1, VoItem: 2, FrameMark: 3}
"""Order at equal stamps: reach the time with the IMU, then measure, then clone (after the VO update
that a mark at the same frame would otherwise orphan)."""


class FusionQueue:
    """Measurements waiting for the fusion horizon, in stamp order."""

    def __init__(self) -> None:
        self._heap: list[tuple[int, int, int, Item]] = []
        self._seq = 0

    def push(self, stamp_ns: int, item: Item) -> None:
        self._seq += 1
        heapq.heappush(self._heap, (stamp_ns, _PRIORITY[type(item)], self._seq, item))

    def pop_until(self, horizon_ns: int) -> list[tuple[int, Item]]:
        """Every item stamped at or before ``horizon_ns``, oldest first."""
        due = []
        while self._heap and self._heap[0][0] <= horizon_ns:
            stamp, _, _, item = heapq.heappop(self._heap)
            due.append((stamp, item))
        return due


class _Every:
    """True once per period of simulated time (catches up without bursts)."""

    def __init__(self, rate_hz: float) -> None:
        self.period_ns = round(_NS / rate_hz) if rate_hz > 0 else 0
        self.next_ns = -1

    def with_rate(self, rate_hz: float) -> _Every:
        """The same schedule at a new rate, from the next due time already planned."""
        every = _Every(rate_hz)
        every.next_ns = self.next_ns
        return every

    def due(self, time_ns: int) -> bool:
        if self.period_ns == 0:
            return False
        if self.next_ns < 0:
            self.next_ns = time_ns
        if time_ns < self.next_ns:
            return False
        self.next_ns += self.period_ns * ((time_ns - self.next_ns) // self.period_ns + 1)
        return True


QueueEntry = tuple[int, int, int, Item]


class LocaliserSnapshot(msgspec.Struct, frozen=True, kw_only=True):
    """The localiser's state after a completed step (:meth:`Localiser.snapshot`): what a restarted
    localiser resumes from. Its arrays are read-only copies; queued items are immutable."""

    filter: FilterCheckpoint | None
    """None before the filter started (still aligning)."""
    vo_connected: bool
    alignment: tuple[tuple[int, FloatArray], ...]
    pending: tuple[QueueEntry, ...]
    """The fusion queue (heap order) and its sequence counter."""
    queue_seq: int
    recent_imu: tuple[tuple[int, ImuTriple, ImuTriple], ...]
    steering: tuple[SteeringAngles, ...]
    frames_scheduled: tuple[int, ...]
    filter_ns: int
    newest_imu_ns: int | None
    first_step_ns: int | None
    next_attitude_ns: int
    last_nis: tuple[tuple[str, float], ...]
    odometer: float
    odometer_xy: tuple[float, float] | None
    pose_next_ns: int
    state_next_ns: int


def stamp_of(msg: VisualMotion) -> int:
    """The current frame's stamp of a VO message: its `timestamp` when set, else its header stamp."""
    stamp = msg.timestamp.to_ns()
    return stamp if stamp > 0 else msg.header.stamp_ns


# -- the component ------------------------------------------------------------------------------------


class Localiser(Component):
    """Rover ESKF localisation from IMU, wheel odometry and visual odometry. Rate group: nav (50 Hz)."""

    rate_group = "nav"
    params_type = LocaliserParams
    filter_type: ClassVar[Callable[..., RoverEKF]] = RoverEKF
    """What builds the filter: the flight filter; benches replay recordings through the reference one."""

    # The queues hold 1.28 s of data, more than the default restart delay (1 s): a localiser restarted
    # from its snapshot then fuses everything that came while it was down (measured on `flat`, a crash
    # at 3 s with 32 IMU samples of queue: 0.079 m worst error after the restart).
    imu = Input(ImuSample, depth=128, overflow=Overflow.KEEP_ALL, doc="/vehicle/imu, 100 Hz, all samples used")
    wheels = Input(WheelEncoders, depth=64, overflow=Overflow.KEEP_ALL, doc="/vehicle/wheels, 50 Hz")
    steering = Input(SteeringAngles, depth=_STEERING_QUEUE, overflow=Overflow.KEEP_ALL, doc="/vehicle/steering, 50 Hz")
    vo = Input(VisualMotion, required=False, depth=16, overflow=Overflow.KEEP_ALL,
               doc="/vo/motion: camera motion between NavCam frames (ok=False ones only mark the frame)")

    pose = Output(PoseInFrame, topic="/nav/pose")
    state = Output(NavState, topic="/nav/state")
    tf = Output(FrameTransform, topic="/tf")

    slip = Telemetry(float, doc="wheel slip 1 - visual distance / wheel distance, in 0..1 (0 when invalid)")
    slip_valid = Telemetry(bool, doc="the slip estimate has enough wheel travel and VO in its window")
    pos_std_m = Telemetry(float, units="m", doc="1-sigma horizontal position uncertainty sqrt(Pxx + Pyy)")
    nis = Telemetry(float, doc="NIS of the last update (any sensor) fused this step (wheel 4, VO 6, accel 3 dof)")
    nis_wheel = Telemetry(float, doc="NIS of the last wheel-odometry update (4 dof)")
    nis_vo = Telemetry(float, doc="NIS of the last visual-odometry update (6 dof)")
    imu_age_s = Telemetry(float, units="s", doc="age of the newest IMU sample received and used")
    degraded = Telemetry(bool, doc="a sensor has timed out: the filter runs on what is left (prediction)")
    rejected_total = Telemetry(int, doc="measurements refused by the NIS gates so far, all sensors")
    yaw_deg = Telemetry(float, units="deg", doc="estimated heading, counter-clockwise from east")
    distance_m = Telemetry(float, units="m", doc="horizontal path length of the estimate since the filter started")
    gate_readmissions = Telemetry(int, doc="measurements re-admitted after a run of gate rejections (the filter, "
                                  "not the sensor, was off: after a gap or an impact), all sensors")
    gyro_bias_resets = Telemetry(int, doc="gyro-bias steps declared by the filter's monitor (each re-opens the bias "
                                 "variance so the step is estimated away); FDIR can watch it for an IMU fault")
    gyro_bias_monitor = Telemetry(float, doc="gyro-bias monitor level: largest mean whitened VO rotation "
                                  "innovation over its alarm level (1 = a bias step is declared)")
    gyro_bias_mrad_s = Telemetry(float, units="mrad/s", doc="norm of the estimated gyro bias")
    pos_std_pct = Telemetry(float, units="%", doc="pos_std_m as a percentage of distance_m (at least "
                            "uncertainty_min_distance_m): dead-reckoning uncertainty grows with distance, so a "
                            "limit on it, unlike one in metres, does not stop every long traverse")

    def __init__(self, name: str, params: Params) -> None:
        super().__init__(name, params)
        assert isinstance(params, LocaliserParams)
        self.ekf: RoverEKF | None = None
        self.queue = FusionQueue()
        self.alignment: list[tuple[int, FloatArray]] = []
        self.recent_imu: deque[tuple[int, ImuTriple, ImuTriple]] = deque()
        """IMU samples newer than the filter time, for the output predictor."""
        self.predictor = OutputPredictor()
        self.steering_history: deque[SteeringAngles] = deque(maxlen=_STEERING_HISTORY)
        self.frames_scheduled: deque[int] = deque(maxlen=_FRAME_HISTORY)
        self.filter_ns = 0
        self.newest_imu_ns: int | None = None
        self.first_step_ns: int | None = None
        self.next_attitude_ns = 0
        self.step_nis: float | None = None
        self.last_nis: dict[str, float] = {}
        self.odometer = 0.0
        self.odometer_xy: tuple[float, float] | None = None
        self.right_offset = right_camera_offset(params)
        """The right camera's origin in the left camera's frame."""
        self.pose_every = _Every(params.pose_rate_hz)
        self.state_every = _Every(params.state_rate_hz)
        self.vo_connected = True

    @property
    def p(self) -> LocaliserParams:
        """The live parameters (a SET_PARAM replaces them; nothing keeps a copy)."""
        assert isinstance(self.params, LocaliserParams)
        return self.params

    def on_params_changed(self, ctx: StepContext) -> None:
        """Rebuild what is derived from the parameters: camera geometry, output rates, the filter's timeouts
        and camera mounting (its own tuning, `ekf`, is restart-only)."""
        self.right_offset = right_camera_offset(self.p)
        self.pose_every = self.pose_every.with_rate(self.p.pose_rate_hz)
        self.state_every = self.state_every.with_rate(self.p.state_rate_hz)
        if self.ekf is not None:
            self.ekf.params = ekf_params(self.p, vo_connected=self.vo_connected)

    # -- restart -----------------------------------------------------------------------------------

    def snapshot(self) -> LocaliserSnapshot | None:
        """The state to resume from; None (keep the previous one) when the filter state is not finite."""
        checkpoint = self.ekf.checkpoint() if self.ekf is not None else None
        if checkpoint is not None and not checkpoint.finite:
            return None
        return LocaliserSnapshot(
            filter=checkpoint, vo_connected=self.vo_connected, alignment=tuple(self.alignment),
            pending=tuple(self.queue._heap), queue_seq=self.queue._seq, recent_imu=tuple(self.recent_imu),
            steering=tuple(self.steering_history), frames_scheduled=tuple(self.frames_scheduled),
            filter_ns=self.filter_ns, newest_imu_ns=self.newest_imu_ns, first_step_ns=self.first_step_ns,
            next_attitude_ns=self.next_attitude_ns, last_nis=tuple(self.last_nis.items()),
            odometer=self.odometer, odometer_xy=self.odometer_xy,
            pose_next_ns=self.pose_every.next_ns, state_next_ns=self.state_every.next_ns)

    def restore(self, state: msgspec.Struct) -> None:
        """Resume from a snapshot of the localiser that failed (ValueError if it is not one)."""
        if not isinstance(state, LocaliserSnapshot):
            raise ValueError(f"Localiser.restore: expected a LocaliserSnapshot, got {type(state).__name__}")
        if state.filter is not None:
            ekf = self.filter_type(ekf_params(self.p, vo_connected=state.vo_connected))
            ekf.resume(state.filter)
            self.ekf = ekf
        self.vo_connected = state.vo_connected
        self.alignment = list(state.alignment)
        self.queue = FusionQueue()
        self.queue._heap = list(state.pending)
        self.queue._seq = state.queue_seq
        self.recent_imu = deque(state.recent_imu)
        self.predictor.reset()
        self.steering_history = deque(state.steering, maxlen=_STEERING_HISTORY)
        self.frames_scheduled = deque(state.frames_scheduled, maxlen=_FRAME_HISTORY)
        self.filter_ns = state.filter_ns
        self.newest_imu_ns = state.newest_imu_ns
        self.first_step_ns = state.first_step_ns
        self.next_attitude_ns = state.next_attitude_ns
        self.last_nis = dict(state.last_nis)
        self.odometer = state.odometer
        self.odometer_xy = state.odometer_xy
        self.pose_every.next_ns = state.pose_next_ns
        self.state_every.next_ns = state.state_next_ns

    # -- inputs ------------------------------------------------------------------------------------

    def _take_inputs(self, ctx: StepContext) -> None:
        for sample in ctx.new(self.imu):
            self._on_imu(ctx, sample)
        self.steering_history.extend(ctx.new(self.steering))
        for encoders in ctx.new(self.wheels):
            self._on_wheels(ctx, encoders)
        for motion in ctx.new(self.vo):
            self._on_vo(ctx, motion)

    def _on_imu(self, ctx: StepContext, sample: ImuSample) -> None:
        gyro = np.asarray(sample.gyro, dtype=np.float64)
        accel = np.asarray(sample.accel, dtype=np.float64)
        stamp = sample.header.stamp_ns
        if gyro.shape != (3,) or accel.shape != (3,) or not (np.all(np.isfinite(gyro)) and np.all(np.isfinite(accel))):
            ctx.event(Severity.WARNING_LO, "imu_bad_sample",
                      f"IMU sample {sample.counter} unusable: gyro and accel must be 3 finite values",
                      counter=sample.counter)
            return
        if self.newest_imu_ns is not None and stamp <= self.newest_imu_ns:
            ctx.event(Severity.WARNING_LO, "imu_out_of_order",
                      f"IMU sample stamped {stamp} ns is not after the previous one ({self.newest_imu_ns} ns)",
                      stamp_ns=stamp, previous_ns=self.newest_imu_ns)
            return
        self.newest_imu_ns = stamp
        if self.ekf is None:
            self.alignment.append((stamp, accel))
            return
        gyro_triple, accel_triple = _triple(gyro), _triple(accel)
        self.recent_imu.append((stamp, gyro_triple, accel_triple))
        self.predictor.add(stamp, gyro_triple, accel_triple)
        self.queue.push(stamp, ImuItem(gyro, accel))

    def _steering_for(self, stamp_ns: int) -> SteeringAngles | None:
        """The steering sample sent with a wheel sample, else the newest one before it, else None."""
        before = [s for s in self.steering_history if s.header.stamp_ns <= stamp_ns + _STEERING_MATCH_NS]
        return max(before, key=lambda s: s.header.stamp_ns) if before else None

    def _on_wheels(self, ctx: StepContext, encoders: WheelEncoders) -> None:
        if self.ekf is None:
            return
        stamp = encoders.header.stamp_ns
        steering = self._steering_for(stamp)
        if steering is None:
            ctx.event(Severity.WARNING_LO, "steering_missing",
                      "wheel sample without a steering sample at or before it: not used", stamp_ns=stamp)
            return
        p = self.p
        try:
            v_forward, yaw_rate = wheel_odometry(encoders.speeds_rad_s, steering.angles_rad, p.wheel_radius_m,
                                                 p.track_m, p.wheelbase_m)
        except ValueError as exc:
            ctx.event(Severity.WARNING_LO, "wheel_bad_input", f"wheel odometry not computed: {exc}", stamp_ns=stamp)
            return
        self.queue.push(stamp, WheelItem(v_forward, yaw_rate))

    def _on_vo(self, ctx: StepContext, motion: VisualMotion) -> None:
        if self.ekf is None:
            return
        stamp = stamp_of(motion)
        self._schedule_frame(ctx, motion.prev_stamp_ns, FrameMark(), report_late=False)
        item: Item = FrameMark()
        if motion.ok:
            try:
                item = self._vo_item(motion)
            except ValueError as exc:
                ctx.event(Severity.WARNING_LO, "vo_bad_input", f"VO message unusable: {exc}", camera=motion.camera)
        self._schedule_frame(ctx, stamp, item, report_late=True)

    def _schedule_frame(self, ctx: StepContext, stamp_ns: int, item: Item, *, report_late: bool) -> None:
        """Queue what happens at a camera frame, once per frame.

        A frame already behind the fusion horizon cannot be cloned any more: its mark is dropped, and a
        VO update for it goes to the filter, which applies it within ``max_measurement_lag_s`` or skips it.
        """
        if stamp_ns in self.frames_scheduled:
            return
        self.frames_scheduled.append(stamp_ns)
        late = stamp_ns < self.filter_ns
        if late and report_late:
            ctx.event(Severity.WARNING_LO, "vo_late",
                      f"VO for the frame at {stamp_ns} ns came after the fusion horizon passed it "
                      f"({self.filter_ns} ns): raise fusion_delay_s", stamp_ns=stamp_ns, horizon_ns=self.filter_ns)
        if late and isinstance(item, FrameMark):
            return
        self.queue.push(stamp_ns, item)

    def _vo_item(self, motion: VisualMotion) -> VoItem:
        """The measurement in the filter's (left) camera frame; ValueError for a malformed message."""
        R = np.asarray(motion.R, dtype=np.float64)
        t = np.asarray(motion.t, dtype=np.float64)
        cov = np.asarray(motion.cov, dtype=np.float64)
        if R.size != 9 or t.size != 3 or cov.size != 36:
            raise ValueError(f"R needs 9, t 3 and cov 36 values, got {R.size}, {t.size}, {cov.size}")
        R, cov = R.reshape(3, 3), cov.reshape(6, 6)
        for name, values in (("R", R), ("t", t), ("cov", cov)):
            bad = np.argwhere(~np.isfinite(values))
            if bad.size:
                index = ", ".join(str(int(i)) for i in bad[0])
                raise ValueError(f"{name}[{index}] must be finite, got {values[tuple(bad[0])]}")
        if motion.prev_stamp_ns >= stamp_of(motion):
            raise ValueError(f"prev_stamp_ns {motion.prev_stamp_ns} is not before the frame {stamp_of(motion)}")
        if motion.camera == self.p.right_camera:
            R, t, cov = motion_in_reference_camera(R, t, cov, self.right_offset)
        elif motion.camera not in ("", self.p.left_camera):
            raise ValueError(f"camera {motion.camera!r} is neither {self.p.left_camera!r} nor {self.p.right_camera!r}")
        return VoItem(R, t, 0.5 * (cov + cov.T), motion.prev_stamp_ns)

    # -- initialisation ----------------------------------------------------------------------------

    def _initialise(self, ctx: StepContext) -> bool:
        """Start the filter once enough IMU samples have come: roll/pitch from gravity, the rest from params."""
        p = self.p
        if len(self.alignment) < p.align_samples:
            return False
        mean_accel = np.mean([accel for _, accel in self.alignment], axis=0)
        x, y, yaw_deg = p.start
        try:
            quaternion = attitude_from_gravity(mean_accel, math.radians(yaw_deg))
        except ValueError as exc:
            ctx.event(Severity.WARNING_HI, "loc_alignment_failed", f"cannot level the filter: {exc}")
            self.alignment.clear()
            return False
        t0_ns = self.alignment[-1][0]
        self.vo_connected = ctx.connected(self.vo)
        self.ekf = self.filter_type(ekf_params(p, vo_connected=self.vo_connected), InitialState(
            t=t0_ns / _NS, position=(x, y, p.start_z_m), quaternion=_quadruple(quaternion)))
        self.filter_ns = t0_ns
        self.next_attitude_ns = t0_ns
        self.alignment.clear()
        roll, pitch, _ = euler_from_quat(quaternion)
        ctx.event(Severity.ACTIVITY_HI, "loc_initialised",
                  f"localisation started at ({x:.2f}, {y:.2f}) m, yaw {yaw_deg:.1f} deg, roll "
                  f"{math.degrees(roll):.2f} deg, pitch {math.degrees(pitch):.2f} deg",
                  x=x, y=y, yaw_deg=yaw_deg, roll_deg=math.degrees(roll), pitch_deg=math.degrees(pitch))
        return True

    # -- fusion ------------------------------------------------------------------------------------

    def _fuse(self, ctx: StepContext, ekf: RoverEKF, horizon_ns: int) -> None:
        attitude_period_ns = round(_NS / self.p.attitude_update_rate_hz) if self.p.attitude_update_rate_hz else 0
        for stamp, item in self.queue.pop_until(horizon_ns):
            t = stamp / _NS
            if isinstance(item, ImuItem):
                if stamp < self.filter_ns:
                    ctx.event(Severity.WARNING_LO, "imu_late", "IMU sample arrived after the fusion horizon",
                              stamp_ns=stamp, horizon_ns=self.filter_ns)
                    continue
                ekf.predict_imu(t, item.gyro, item.accel)
                if attitude_period_ns and stamp >= self.next_attitude_ns:
                    self.next_attitude_ns = stamp + attitude_period_ns
                    self._report(ctx, ekf.update_attitude_from_accel(t))
            elif isinstance(item, WheelItem):
                self._report(ctx, ekf.update_wheel_odometry(t, item.v_forward, item.yaw_rate))
            elif isinstance(item, VoItem):
                try:
                    result = ekf.update_visual_odometry(t, item.R, item.t, item.cov, item.prev_ns / _NS)
                except ValueError as exc:
                    ctx.event(Severity.WARNING_LO, "vo_bad_input", f"VO measurement refused: {exc}", stamp_ns=stamp)
                    ekf.mark_camera_frame(t)
                    continue
                self._report(ctx, result)
            else:
                ekf.mark_camera_frame(t)
            self.filter_ns = max(self.filter_ns, stamp)
        while self.recent_imu and self.recent_imu[0][0] <= self.filter_ns:
            self.recent_imu.popleft()

    def _readmit_count(self, sensor: str) -> int:
        """How many rejections in a row make the filter re-admit a sensor's measurement."""
        assert self.ekf is not None
        return int(getattr(self.ekf.params, f"{SENSOR_LABELS[sensor]}_readmit_after_rejections", 0))

    def _report(self, ctx: StepContext, result: UpdateResult) -> None:
        """Events and NIS telemetry of one update."""
        if result.gyro_bias_reset:
            ctx.event(Severity.WARNING_HI, "gyro_bias_step",
                      "gyro-bias step detected from the VO rotation innovations: bias variance re-opened",
                      sensor=result.sensor)
        label = SENSOR_LABELS[result.sensor]
        if math.isfinite(result.nis):
            self.last_nis[result.sensor] = result.nis
            self.step_nis = result.nis
        if result.reason == REASON_GATE:
            ctx.event(Severity.WARNING_LO, f"{label}_rejected",
                      f"{label} measurement rejected: NIS {result.nis:.1f} over the gate {result.gate:.1f} "
                      f"({result.rejected_count} so far)",
                      sensor=result.sensor, nis=result.nis, gate=result.gate, rejected=result.rejected_count)
        elif result.reason == REASON_READMITTED:
            ctx.event(Severity.WARNING_LO, f"{label}_readmitted",
                      f"{label} measurement re-admitted after {self._readmit_count(result.sensor)} rejections in a "
                      f"row: NIS {result.nis:.1f}, covariance inflated x{result.inflation:g}",
                      sensor=result.sensor, nis=result.nis, inflation=result.inflation)
        elif result.reason != REASON_ACCEPTED and result.sensor == SENSOR_VO:
            ctx.event(Severity.ACTIVITY_LO, "vo_skipped", f"VO measurement not applied: {result.reason}",
                      reason=result.reason)

    def _report_health(self, ctx: StepContext, health: HealthReport) -> None:
        for sensor in health.newly_timed_out:
            ctx.event(Severity.WARNING_HI, "sensor_timeout",
                      f"{sensor} timed out: localisation degraded (prediction without it)", sensor=sensor)
        for sensor in health.recovered:
            ctx.event(Severity.ACTIVITY_HI, "sensor_recovered", f"{sensor} data back", sensor=sensor)

    # -- step --------------------------------------------------------------------------------------

    def step(self, ctx: StepContext) -> None:
        if self.first_step_ns is None:
            self.first_step_ns = ctx.time_ns
        self.step_nis = None
        self._take_inputs(ctx)
        if self.ekf is None and not self._initialise(ctx):
            ctx.tlm(self.imu_age_s, self._imu_age(ctx))
            ctx.tlm(self.degraded, True)
            return
        ekf = self.ekf
        assert ekf is not None
        horizon_ns = ctx.time_ns - round(self.p.fusion_delay_s * _NS)
        self._fuse(ctx, ekf, horizon_ns)
        health = ekf.check_timeouts(max(horizon_ns, self.filter_ns) / _NS)
        self._report_health(ctx, health)
        filtered = ekf.state()
        self._advance_odometer(filtered)
        p, q, v, _ = self.predictor.predict(filtered, self.filter_ns, self.recent_imu, ekf.params.gravity_m_s2)
        if self.pose_every.due(ctx.time_ns):
            ctx.emit(self.pose, PoseInFrame(timestamp=Time.from_ns(ctx.time_ns), frame_id="world",
                                            pose=Pose(position=Vector3(*_triple(p)), orientation=_foxglove(q))))
        if self.state_every.due(ctx.time_ns):
            ctx.emit(self.state, self._nav_state(ctx, filtered, p, q, v, health))
            if self.p.publish_tf:
                ctx.emit(self.tf, FrameTransform(timestamp=Time.from_ns(ctx.time_ns), parent_frame_id="world",
                                                 child_frame_id="base_link_est", translation=Vector3(*_triple(p)),
                                                 rotation=_foxglove(q)))
        self._telemetry(ctx, filtered, q, health)

    def _nav_state(self, ctx: StepContext, filtered: FilterState, p: FloatArray, q: FloatArray, v: FloatArray,
                   health: HealthReport) -> NavState:
        P = filtered.covariance
        slip = filtered.slip
        return NavState(
            timestamp=Time.from_ns(ctx.time_ns),
            position=_triple(p), velocity=_triple(v), orientation=_xyzw(q),
            gyro_bias=_triple(filtered.gyro_bias),
            dim=P.shape[0], state_order=list(STATE_LABELS), covariance=[float(c) for c in P.ravel()],
            position_cov_xy=(float(P[0, 0]), float(P[0, 1]), float(P[1, 0]), float(P[1, 1])),
            slip=float(slip.ratio) if slip.valid else 0.0, slip_valid=slip.valid,
            degraded=health.degraded, sensors=_sensor_status(filtered),
        )

    def _telemetry(self, ctx: StepContext, filtered: FilterState, q: FloatArray, health: HealthReport) -> None:
        P = filtered.covariance
        slip = filtered.slip
        ctx.tlm(self.slip, min(max(float(slip.ratio), 0.0), 1.0) if slip.valid else 0.0)
        ctx.tlm(self.slip_valid, slip.valid)
        pos_std = math.sqrt(max(float(P[0, 0] + P[1, 1]), 0.0))
        ctx.tlm(self.pos_std_m, pos_std)
        ctx.tlm(self.distance_m, self.odometer)
        ctx.tlm(self.pos_std_pct, 100.0 * pos_std / max(self.odometer, self.p.uncertainty_min_distance_m))
        if self.step_nis is not None:
            ctx.tlm(self.nis, self.step_nis)
        for sensor, channel in ((SENSOR_WHEEL, self.nis_wheel), (SENSOR_VO, self.nis_vo)):
            if sensor in self.last_nis:
                ctx.tlm(channel, self.last_nis[sensor])
        ctx.tlm(self.imu_age_s, self._imu_age(ctx))
        ctx.tlm(self.degraded, health.degraded)
        ctx.tlm(self.rejected_total, sum(s.rejected for s in filtered.sensors.values()))
        ctx.tlm(self.yaw_deg, math.degrees(euler_from_quat(q)[2]))
        ctx.tlm(self.gate_readmissions, filtered.readmissions)
        ctx.tlm(self.gyro_bias_resets, filtered.gyro_bias_resets)
        ctx.tlm(self.gyro_bias_monitor, filtered.gyro_bias_monitor)
        bg = filtered.gyro_bias
        ctx.tlm(self.gyro_bias_mrad_s, 1e3 * math.sqrt(float(bg @ bg)))

    def _advance_odometer(self, filtered: FilterState) -> None:
        """Add the horizontal move of the filtered position since the last step to the path length."""
        x, y = float(filtered.position[0]), float(filtered.position[1])
        if self.odometer_xy is not None:
            self.odometer += math.hypot(x - self.odometer_xy[0], y - self.odometer_xy[1])
        self.odometer_xy = (x, y)

    def _imu_age(self, ctx: StepContext) -> float:
        """Seconds since the newest IMU sample's stamp (since this component's first step before any)."""
        reference = self.newest_imu_ns if self.newest_imu_ns is not None else self.first_step_ns
        assert reference is not None
        return max(ctx.time_ns - reference, 0) / _NS


def _sensor_status(filtered: FilterState) -> dict[str, str]:
    """One word per sensor: `timeout`, `no_data`, `ok` (IMU) or the last update's reason."""
    status = {}
    for name, sensor in filtered.sensors.items():
        if sensor.timed_out:
            status[name] = "timeout"
        elif sensor.last_time is None:
            status[name] = "no_data"
        else:
            status[name] = sensor.last_reason or "ok"
    return status


def _triple(values: FloatArray) -> tuple[float, float, float]:
    x, y, z = (float(v) for v in np.asarray(values).reshape(3))
    return x, y, z


def _quadruple(values: FloatArray) -> tuple[float, float, float, float]:
    a, b, c, d = (float(v) for v in np.asarray(values).reshape(4))
    return a, b, c, d


def _rows(matrix: FloatArray) -> tuple[tuple[float, ...], ...]:
    return tuple(tuple(float(v) for v in row) for row in matrix)


def _xyzw(q: FloatArray) -> tuple[float, float, float, float]:
    """Filter quaternion [w, x, y, z] as (x, y, z, w), the order of NavState and Foxglove."""
    return float(q[1]), float(q[2]), float(q[3]), float(q[0])


def _foxglove(q: FloatArray) -> Quaternion:
    x, y, z, w = _xyzw(q)
    return Quaternion(x=x, y=y, z=z, w=w)


__all__ = [
    "Localiser",
    "LocaliserParams",
    "LocaliserSnapshot",
    "body_from_camera",
    "ekf_params",
    "motion_in_reference_camera",
    "navcam_positions",
    "propagate_nominal",
]
