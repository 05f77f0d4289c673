"""IMU consistency monitor: wheel odometry, the yaw and rest checks, the component, and the FDIR table
entries that read it (imu_bias_stop, obstacle_stop)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fdir.component import FdirManager
from fdir.imu_monitor import (
    MARS_GRAVITY_M_S2,
    ConsistencyLimits,
    ImuConsistency,
    ImuConsistencyMonitor,
    wheel_odometry,
    wheel_positions,
)
from fsw.msgs.core import TelemetryFrame
from fsw.msgs.vehicle import ImuSample, SteeringAngles, WheelEncoders
from fsw.testing import ComponentHarness

XY = wheel_positions(1.3, 1.2)
RADIUS = 0.1425
GRAVITY = (0.0, 0.0, MARS_GRAVITY_M_S2)


def wheels_for(v: float, w: float) -> tuple[np.ndarray, np.ndarray]:
    """Encoder speeds (rad/s) and steering (rad) of an all-wheel-steered rover moving at (v, w), each wheel
    steered within +/- 90 deg (turning backwards when its velocity points behind)."""
    vx, vy = v - w * XY[:, 1], w * XY[:, 0]
    angle = np.arctan2(vy, vx)
    backwards = np.abs(angle) > 0.5 * math.pi
    steering = np.where(backwards, angle - np.sign(angle) * math.pi, angle)
    speeds = np.where(backwards, -np.hypot(vx, vy), np.hypot(vx, vy)) / RADIUS
    return speeds, steering


motion = st.tuples(st.floats(-0.3, 0.3), st.floats(-0.4, 0.4))


@given(motion)
def test_odometry_recovers_any_rigid_motion(vw):
    v, w = vw
    speeds, steering = wheels_for(v, w)
    got = wheel_odometry(speeds, steering, XY, RADIUS, outlier_m_s=0.03)
    assert got.forward_m_s == pytest.approx(v, abs=1e-9) and got.yaw_rate_rad_s == pytest.approx(w, abs=1e-9)
    assert got.excluded == -1


@given(st.floats(0.1, 0.3), st.floats(-0.1, 0.1), st.integers(0, 5))
def test_a_wheel_reading_zero_does_not_look_like_a_turn(v, w, stuck):
    """A stuck encoder or stalled motor: left out when it is clearly off the fit (exact answer), and
    never worth more than a small yaw-rate error when it is not."""
    speeds, steering = wheels_for(v, w)
    true_ground_speed = abs(speeds[stuck]) * RADIUS
    speeds[stuck] = 0.0
    got = wheel_odometry(speeds, steering, XY, RADIUS, outlier_m_s=0.03)
    assert abs(got.yaw_rate_rad_s - w) < 0.01
    if true_ground_speed >= 0.1:
        assert got.excluded == stuck
        assert got.yaw_rate_rad_s == pytest.approx(w, abs=1e-9) and got.forward_m_s == pytest.approx(v, abs=1e-9)


def test_odometry_refuses_bad_input():
    with pytest.raises(ValueError, match="need 6 wheel speeds"):
        wheel_odometry([0.0] * 5, [0.0] * 6, XY, RADIUS, 0.03)
    with pytest.raises(ValueError, match="finite"):
        wheel_odometry([math.nan] + [0.0] * 5, [0.0] * 6, XY, RADIUS, 0.03)
    with pytest.raises(ValueError, match="wheelbase_m and track_m"):
        wheel_positions(0.0, 1.2)


def feed(check: ImuConsistency, t0: float, seconds: float, *, gyro_z: float, odo_yaw: float,
         wheel_rad_s: float = 1.4, gyro_xy: tuple[float, float] = (0.0, 0.0),
         accel: tuple[float, float, float] = GRAVITY, rng: np.random.Generator | None = None) -> float:
    """IMU at 100 Hz and wheel odometry at 50 Hz for `seconds` from `t0`; returns the end time."""
    rng = rng or np.random.default_rng(0)
    for i in range(round(seconds * 100)):
        t = t0 + 0.01 * (i + 1)
        noise = rng.normal(0.0, 0.0015, 3)
        check.add_imu(t, (gyro_xy[0] + noise[0], gyro_xy[1] + noise[1], gyro_z + noise[2]), accel)
        if i % 2 == 1:
            check.add_wheels(t, odo_yaw, wheel_rad_s)
    return t0 + seconds


@given(st.floats(-0.4, 0.4), st.floats(0.0, 0.25), st.floats(-0.0015, 0.0015))
def test_nominal_turns_with_slip_and_a_small_bias_are_consistent(odo_yaw, slip, bias):
    check = ImuConsistency(ConsistencyLimits())
    feed(check, 0.0, 1.5, gyro_z=odo_yaw * (1.0 - slip) + bias, odo_yaw=odo_yaw)
    result = check.evaluate()
    assert result is not None and result.yaw_inconsistency is not None
    assert result.yaw_inconsistency < 1.0 and not result.still and result.rest_inconsistency is None


@given(st.floats(0.05, 0.5), st.floats(-0.04, 0.04), st.sampled_from([-1.0, 1.0]))
def test_a_bias_step_while_driving_straight_or_compensating_is_inconsistent(bias, odo_yaw, sign):
    check = ImuConsistency(ConsistencyLimits())
    feed(check, 0.0, 1.5, gyro_z=odo_yaw + sign * bias, odo_yaw=odo_yaw)
    result = check.evaluate()
    assert result is not None and result.yaw_inconsistency is not None and result.yaw_inconsistency > 1.0
    assert result.yaw_residual_rad_s == pytest.approx(sign * bias, abs=0.002)


def test_a_terrain_skid_the_wheels_do_not_see_is_not_a_bias():
    """`default` seed 3: the body turned at 0.021 rad/s on a slip patch while the wheels drove straight."""
    check = ImuConsistency(ConsistencyLimits())
    feed(check, 0.0, 1.5, gyro_z=-0.021, odo_yaw=0.0)
    result = check.evaluate()
    assert result is not None and result.yaw_inconsistency is not None and result.yaw_inconsistency < 0.8


def test_the_window_follows_a_step_in_about_half_a_window():
    check = ImuConsistency(ConsistencyLimits(window_s=1.0))
    t = feed(check, 0.0, 2.0, gyro_z=0.0, odo_yaw=0.0)
    t = feed(check, t, 0.4, gyro_z=0.05, odo_yaw=0.0)
    before = check.evaluate()
    feed(check, t, 0.2, gyro_z=0.05, odo_yaw=0.0)
    after = check.evaluate()
    assert before is not None and before.yaw_inconsistency is not None and before.yaw_inconsistency < 1.0
    assert after is not None and after.yaw_inconsistency is not None and after.yaw_inconsistency > 1.0


def test_rest_check_sees_gyro_and_accelerometer_biases_only_when_still():
    still = ImuConsistency(ConsistencyLimits())
    feed(still, 0.0, 1.5, gyro_z=0.0, odo_yaw=0.0, wheel_rad_s=0.0)
    nominal = still.evaluate()
    assert nominal is not None and nominal.still and nominal.rest_inconsistency is not None
    assert nominal.rest_inconsistency < 0.5
    for kw in ({"gyro_xy": (0.03, 0.0)}, {"accel": (0.0, 0.0, MARS_GRAVITY_M_S2 + 0.4)}):
        biased = ImuConsistency(ConsistencyLimits())
        feed(biased, 0.0, 1.5, gyro_z=0.0, odo_yaw=0.0, wheel_rad_s=0.0, **kw)
        result = biased.evaluate()
        assert result is not None and result.rest_inconsistency is not None and result.rest_inconsistency > 1.0, kw
    moving = ImuConsistency(ConsistencyLimits())
    feed(moving, 0.0, 1.5, gyro_z=0.0, odo_yaw=0.0, wheel_rad_s=1.4, gyro_xy=(0.03, 0.0))
    result = moving.evaluate()
    assert result is not None and not result.still and result.rest_inconsistency is None


def test_rest_needs_a_whole_window_of_still_wheels():
    check = ImuConsistency(ConsistencyLimits())
    feed(check, 0.0, 0.5, gyro_z=0.0, odo_yaw=0.0, wheel_rad_s=0.0)
    result = check.evaluate()
    assert result is not None and not result.still


def test_yaw_check_is_skipped_while_the_body_rolls_fast():
    check = ImuConsistency(ConsistencyLimits())
    feed(check, 0.0, 1.5, gyro_z=0.15, odo_yaw=0.0, gyro_xy=(0.3, -0.3))
    result = check.evaluate()
    assert result is not None and result.tilting and result.yaw_inconsistency is None


def test_no_result_without_enough_samples_of_both_streams():
    check = ImuConsistency(ConsistencyLimits())
    assert check.evaluate() is None
    for i in range(100):
        check.add_imu(0.01 * i, (0.0, 0.0, 0.0), GRAVITY)
    assert check.evaluate() is None
    check.add_wheels(1.0, 0.0, 0.0)
    assert check.evaluate() is None


def test_non_finite_samples_are_refused_naming_the_sample():
    check = ImuConsistency(ConsistencyLimits())
    with pytest.raises(ValueError, match=r"IMU sample at 2.000 s: gyro and accel must be 3 finite"):
        check.add_imu(2.0, (math.nan, 0.0, 0.0), GRAVITY)
    with pytest.raises(ValueError, match=r"IMU sample at 2.000 s"):
        check.add_imu(2.0, (0.0, 0.0), GRAVITY)
    with pytest.raises(ValueError, match=r"wheel odometry at 1.000 s"):
        check.add_wheels(1.0, math.inf, 0.0)


def test_a_lagging_stream_is_compared_over_the_time_both_cover():
    check = ImuConsistency(ConsistencyLimits())
    feed(check, 0.0, 2.0, gyro_z=0.0, odo_yaw=0.0)
    for i in range(50):
        check.add_imu(2.0 + 0.01 * (i + 1), (0.0, 0.0, 0.5), GRAVITY)
    result = check.evaluate()
    assert result is not None and result.yaw_inconsistency is not None and result.yaw_inconsistency < 1.0


# -- the component --------------------------------------------------------------------------------------


def drive(h: ComponentHarness, seconds: float, *, gyro_z: float, v: float = 0.2, w: float = 0.0) -> None:
    """100 Hz IMU, 50 Hz wheels and steering for a rover moving at (v, w), stepping the 10 Hz monitor."""
    speeds, steering = wheels_for(v, w)
    for tick in range(round(seconds * 100)):
        h.send("imu", ImuSample(gyro=(0.0, 0.0, gyro_z), accel=GRAVITY))
        if tick % 2 == 0:
            h.send("steering", SteeringAngles(angles_rad=[float(a) for a in steering]))
            h.send("wheels", WheelEncoders(positions_rad=[0.0] * 6, speeds_rad_s=[float(s) for s in speeds]))
        if tick % 10 == 9:
            h.step()


def monitor() -> ComponentHarness:
    return ComponentHarness(ImuConsistencyMonitor, rate_hz=10, name="imu_check")


def test_monitor_publishes_consistency_telemetry_and_flags_a_bias():
    h = monitor()
    drive(h, 2.0, gyro_z=0.1, w=0.1)
    assert max(h.telemetry("yaw_inconsistency")) < 0.1
    assert h.telemetry("forward_speed_m_s")[-1] == pytest.approx(0.2)
    assert h.telemetry("odometry_yaw_rate_rad_s")[-1] == pytest.approx(0.1)
    assert h.telemetry("excluded_wheel")[-1] == "" and h.telemetry("still")[-1] is False
    drive(h, 1.5, gyro_z=0.05, w=0.0)
    assert h.telemetry("yaw_inconsistency")[-1] > 1.5
    assert h.telemetry("yaw_residual_rad_s")[-1] == pytest.approx(0.05)


def test_monitor_reports_bad_samples_and_goes_on():
    h = monitor()
    h.send("steering", SteeringAngles(angles_rad=[0.0] * 6))
    h.send("wheels", WheelEncoders(positions_rad=[0.0] * 6, speeds_rad_s=[0.0] * 5))
    h.send("imu", ImuSample(gyro=(math.nan, 0.0, 0.0), accel=GRAVITY))
    h.step()
    assert h.events("imu_check_bad_wheels") and h.events("imu_check_bad_imu")
    drive(h, 1.5, gyro_z=0.0)
    assert h.telemetry("yaw_inconsistency")


def test_monitor_at_rest_publishes_the_rest_check():
    h = monitor()
    drive(h, 1.5, gyro_z=0.0, v=0.0)
    assert h.telemetry("still")[-1] is True and h.telemetry("rest_inconsistency")[-1] < 0.5


# -- the FDIR table entries -------------------------------------------------------------------------------


def fdir() -> ComponentHarness:
    return ComponentHarness(FdirManager, rate_hz=10, name="fdir")


def test_imu_bias_stop_needs_five_inconsistent_samples_then_stops():
    h = fdir()
    for _ in range(4):
        h.send("telemetry", TelemetryFrame(component="imu_check", values={"yaw_inconsistency": 2.0}))
        h.step()
    assert h.outputs("stops") == []
    h.send("telemetry", TelemetryFrame(component="imu_check", values={"yaw_inconsistency": 2.0}))
    h.step()
    detection = h.last("detections")
    assert detection.monitor == "imu_bias_stop" and detection.fault_kind == "imu_bias_step"
    assert detection.response == "stop" and len(h.outputs("stops")) == 1


def test_imu_rest_inconsistency_also_trips_imu_bias_stop():
    h = fdir()
    for _ in range(5):
        h.send("telemetry", TelemetryFrame(component="imu_check", values={"rest_inconsistency": 3.0}))
        h.step()
    assert h.last("detections").monitor == "imu_bias_stop"


@pytest.mark.parametrize(("speed", "free", "trips"), [(0.2, 0.3, True), (0.0, 0.3, False), (0.2, 0.6, False),
                                                      (-0.1, 0.3, False)])
def test_obstacle_stop_when_driving_into_a_hazard_in_the_same_step(speed, free, trips):
    h = fdir()
    h.send("telemetry", TelemetryFrame(component="imu_check", values={"forward_speed_m_s": speed}))
    h.send("telemetry", TelemetryFrame(component="safeguard", values={"commanded_free_m": free, "ttc_s": math.inf}))
    h.step()
    stops = h.outputs("stops")
    assert bool(stops) is trips
    if trips:
        assert h.last("detections").fault_kind == "obstacle_in_path" and "obstacle_stop" in stops[0].reason
