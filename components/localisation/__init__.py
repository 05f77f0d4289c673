"""Rover localisation: an error-state Kalman filter fusing IMU, wheel odometry and visual odometry.

Pure filter maths, and the `Localiser` framework component in `component.py`. Start with
:class:`RoverEKF` (its predict and update run on filterpy's ``KalmanFilter``); the simulator used by the
tests and the benchmark is in :mod:`components.localisation.simulate`; the filter as it was before filterpy
is kept in :mod:`components.localisation.reference_ekf` for the switch-over tests and benches only.
"""

from .chi2 import chi2_quantile
from .ekf import (
    REASON_ACCEPTED,
    REASON_BAD_S,
    REASON_GATE,
    REASON_MOVING,
    REASON_NO_IMU,
    REASON_NO_REFERENCE,
    REASON_READMITTED,
    REASON_STALE,
    SENSOR_ACCEL,
    SENSOR_IMU,
    SENSOR_VO,
    SENSOR_WHEEL,
    SENSORS,
    FilterState,
    HealthReport,
    RoverEKF,
    SensorStatus,
    UpdateResult,
)
from .models import STATE_LABELS
from .params import FORWARD_CAMERA_TO_BODY, MARS_GRAVITY_M_S2, InitialState, RoverEKFParams
from .rotations import attitude_from_gravity, euler_from_quat, quat_from_euler
from .slip import SlipEstimate, SlipEstimator
from .wheel_odometry import WHEEL_NAMES, wheel_commands, wheel_odometry

__all__ = [
    "FORWARD_CAMERA_TO_BODY",
    "MARS_GRAVITY_M_S2",
    "REASON_ACCEPTED",
    "REASON_BAD_S",
    "REASON_GATE",
    "REASON_MOVING",
    "REASON_NO_IMU",
    "REASON_NO_REFERENCE",
    "REASON_READMITTED",
    "REASON_STALE",
    "SENSORS",
    "SENSOR_ACCEL",
    "SENSOR_IMU",
    "SENSOR_VO",
    "SENSOR_WHEEL",
    "STATE_LABELS",
    "WHEEL_NAMES",
    "FilterState",
    "HealthReport",
    "InitialState",
    "RoverEKF",
    "RoverEKFParams",
    "SensorStatus",
    "SlipEstimate",
    "SlipEstimator",
    "UpdateResult",
    "attitude_from_gravity",
    "chi2_quantile",
    "euler_from_quat",
    "quat_from_euler",
    "wheel_commands",
    "wheel_odometry",
]
