"""Property: P stays symmetric positive definite under any sequence of predictions and updates."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from components.localisation import MARS_GRAVITY_M_S2, RoverEKF, RoverEKFParams
from components.localisation.rotations import so3_exp

small = st.floats(-0.3, 0.3, allow_nan=False)
vector = st.tuples(small, small, small).map(np.array)

imu_op = st.tuples(st.just("imu"), st.floats(0.001, 0.05), vector, vector)
wheel_op = st.tuples(st.just("wheel"), st.floats(-0.5, 0.5), st.floats(-0.3, 0.3))
vo_op = st.tuples(st.just("vo"), vector, vector, st.floats(-6.0, -1.0), st.floats(-7.0, -2.0))
accel_op = st.tuples(st.just("accel"), vector)
operations = st.lists(st.one_of(imu_op, imu_op, imu_op, wheel_op, vo_op, accel_op), min_size=1, max_size=60)


def _assert_symmetric(P):
    assert np.all(np.isfinite(P))
    assert np.max(np.abs(P - P.T)) <= 1e-9 * max(1.0, float(np.max(np.abs(P))))


def _assert_positive_definite(P):
    _assert_symmetric(P)
    assert float(np.min(np.linalg.eigvalsh(P))) > 0.0


def _assert_positive_semidefinite(P):
    """The 22x22 filter covariance is singular right after cloning (clone = current pose), never negative."""
    _assert_symmetric(P)
    eigenvalues = np.linalg.eigvalsh(P)
    assert float(np.min(eigenvalues)) >= -1e-12 * float(np.max(eigenvalues))


@settings(max_examples=60, deadline=None, derandomize=True)
@given(operations, st.booleans())
def test_covariance_stays_symmetric_positive_definite(ops, gates_open):
    """With gates open every update is applied, however inconsistent: the hardest case for P."""
    probability = 1.0 if gates_open else 0.999
    params = RoverEKFParams(
        wheel_gate_probability=probability,
        vo_gate_probability=probability,
        accel_gate_probability=probability,
        static_accel_tolerance=10.0,
        static_gyro_tolerance=10.0,
        # Re-admit after every second rejection, so that inflated updates are part of the sequences.
        wheel_readmit_after_rejections=2,
        vo_readmit_after_rejections=2,
        accel_readmit_after_rejections=2,
    )
    ekf = RoverEKF(params)
    t = 0.0
    ekf.predict_imu(0.01, np.zeros(3), np.array([0.0, 0.0, MARS_GRAVITY_M_S2]))
    t = 0.01
    ekf.mark_camera_frame(t)
    last_frame = t
    for op in ops:
        kind = op[0]
        if kind == "imu":
            _, dt, gyro, accel_noise = op
            t += dt
            ekf.predict_imu(t, gyro, np.array([0.0, 0.0, MARS_GRAVITY_M_S2]) + accel_noise)
        elif kind == "wheel":
            ekf.update_wheel_odometry(t, op[1], op[2])
        elif kind == "vo":
            _, rotation, translation, log_t_var, log_r_var = op
            if t <= last_frame:
                continue
            cov = np.diag([10.0**log_t_var] * 3 + [10.0**log_r_var] * 3)
            ekf.update_visual_odometry(t, so3_exp(0.1 * rotation), translation, cov, last_frame)
            last_frame = t
        else:
            ekf.update_attitude_from_accel(t, np.array([0.0, 0.0, MARS_GRAVITY_M_S2]) + op[1])
        _assert_positive_semidefinite(ekf.P)
        _assert_positive_definite(ekf.state().covariance)
