"""Localiser component through the harness, fed bus messages from the filter's drive simulator."""

import math
from collections.abc import Callable
from dataclasses import dataclass

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.frames import body_from_camera
from components.localisation import InitialState, RoverEKF, euler_from_quat, quat_from_euler
from components.localisation.component import (
    FrameMark,
    FusionQueue,
    ImuItem,
    Localiser,
    VoItem,
    WheelItem,
    motion_in_reference_camera,
    navcam_positions,
    propagate_nominal,
)
from components.localisation.rotations import so3_exp
from components.localisation.simulate import SimConfig, SimulatedDrive, SlipPatch, ekf_params_for, simulate_drive
from fsw.messages import Message
from fsw.msgs.core import TelemetryFrame
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import VisualMotion
from fsw.msgs.vehicle import ImuSample, SteeringAngles, WheelEncoders
from fsw.params import ParameterError
from fsw.testing import ComponentHarness

NS = 1_000_000_000
RATE_HZ = 50
R_BC = body_from_camera(math.radians(25.0))
LEFT_CAMERA_BODY = (0.0, 0.075, 2.0)
"""The simulator's NavCam preset: rig 2.0 m up, 0.15 m baseline, left camera on the body's left."""
MATCHED_NOISE = (
    "gravity_m_s2", "gyro_noise_density", "gyro_bias_random_walk", "accel_noise_density",
    "accel_bias_random_walk", "initial_gyro_bias_sigma", "initial_accel_bias_sigma", "wheel_speed_noise",
    "wheel_yaw_rate_noise",
)  # fmt: skip

VoEdit = Callable[[int, VisualMotion], VisualMotion]


def drive_config(**overrides: object) -> SimConfig:
    """A drive with the simulated rover's wheelbase and the left NavCam as the VO camera."""
    settings: dict[str, object] = {
        "wheelbase_m": 1.3,
        "vo_rate_hz": 10,
        "camera_to_body_rotation": tuple(tuple(float(v) for v in row) for row in R_BC),
        "camera_position_body": LEFT_CAMERA_BODY,
    }
    return SimConfig(**(settings | overrides))  # type: ignore[arg-type]


def localiser_params(drive: SimulatedDrive, **overrides: object) -> dict[str, object]:
    """Start pose from the drive's first truth sample, sensor noise matched to the drive's sensors."""
    truth = drive.truth
    _, _, yaw = euler_from_quat(truth.quaternion[0])
    matched = ekf_params_for(drive.config)
    params: dict[str, object] = {
        "start": [float(truth.position[0, 0]), float(truth.position[0, 1]), math.degrees(yaw)],
        "start_z_m": float(truth.position[0, 2]),
        "align_samples": 1,
        "ekf": {name: float(getattr(matched, name)) for name in MATCHED_NOISE},
    }
    params.update(overrides)
    return params


@dataclass
class Replay:
    """Feeds a drive to the harness as the simulator would: IMU 100 Hz, wheels and steering 50 Hz, VO
    ``vo_latency_s`` after its frame; ``imu_gap`` = (start, end) s withholds the IMU samples in it."""

    drive: SimulatedDrive
    vo_latency_s: float = 0.04
    imu_gap: tuple[float, float] | None = None
    vo_edit: VoEdit | None = None

    def run(self, h: ComponentHarness) -> None:
        drive, imu, wheel = self.drive, self.drive.imu, self.drive.wheel
        imu_i = wheel_i = vo_i = 0
        for n in range(int(drive.truth.t[-1] * RATE_HZ)):
            now = n / RATE_HZ + 1e-9
            while imu_i < imu.t.size and imu.t[imu_i] <= now:
                t = float(imu.t[imu_i])
                if self.imu_gap is None or not self.imu_gap[0] <= t < self.imu_gap[1]:
                    h.send("imu", ImuSample(gyro=_triple(imu.gyro[imu_i]), accel=_triple(imu.accel[imu_i])),
                           stamp_ns=round(t * NS))
                imu_i += 1
            while wheel_i < wheel.t.size and wheel.t[wheel_i] <= now:
                stamp = round(float(wheel.t[wheel_i]) * NS)
                speeds = [float(s) for s in wheel.wheel_speeds[wheel_i]]
                h.send("wheels", WheelEncoders(positions_rad=[0.0] * 6, speeds_rad_s=speeds), stamp_ns=stamp)
                h.send("steering", SteeringAngles(angles_rad=[float(a) for a in wheel.steering[wheel_i]]),
                       stamp_ns=stamp)
                wheel_i += 1
            while vo_i < len(drive.vo) and drive.vo[vo_i].t + self.vo_latency_s <= now:
                motion = vo_message(drive, vo_i)
                h.send("vo", self.vo_edit(vo_i, motion) if self.vo_edit else motion)
                vo_i += 1
            h.step()


def vo_message(drive: SimulatedDrive, index: int, camera: str = "navcam_left") -> VisualMotion:
    sample = drive.vo[index]
    return VisualMotion(
        timestamp=Time.from_ns(round(sample.t * NS)), ok=True, prev_stamp_ns=round(sample.t_prev * NS),
        R=[float(v) for v in sample.R.ravel()], t=_triple(sample.t_vec), cov=[float(v) for v in sample.cov.ravel()],
        camera=camera,
    )


def run_drive(drive: SimulatedDrive, replay_options: dict[str, object] | None = None,
              **param_overrides: object) -> ComponentHarness:
    h = ComponentHarness(Localiser, params=localiser_params(drive, **param_overrides), rate_hz=RATE_HZ, name="loc")
    Replay(drive, **(replay_options or {})).run(h)  # type: ignore[arg-type]
    return h


def series(h: ComponentHarness, channel: str) -> tuple[np.ndarray, np.ndarray]:
    """(times s, values) of one telemetry channel."""
    frames = [(m.header.stamp_ns / NS, m.values[channel]) for _, m in h.messages
              if isinstance(m, TelemetryFrame) and m.component == h.name and channel in m.values]
    return np.array([f[0] for f in frames]), np.array([f[1] for f in frames])


def pose_errors(h: ComponentHarness, drive: SimulatedDrive) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Pose times, horizontal position errors (m) and heading errors (rad) against the truth."""
    times, position_errors, yaw_errors = [], [], []
    for pose in h.outputs("pose"):
        k = round(pose.timestamp.to_ns() / NS * drive.config.imu_rate_hz)
        if k >= drive.truth.t.size:
            break
        q = pose.pose.orientation
        _, _, yaw = euler_from_quat(np.array([q.w, q.x, q.y, q.z]))
        _, _, yaw_true = euler_from_quat(drive.truth.quaternion[k])
        p = pose.pose.position
        times.append(drive.truth.t[k])
        position_errors.append(math.hypot(p.x - drive.truth.position[k, 0], p.y - drive.truth.position[k, 1]))
        yaw_errors.append(math.remainder(yaw - yaw_true, 2.0 * math.pi))
    return np.array(times), np.array(position_errors), np.array(yaw_errors)


def _triple(values: np.ndarray) -> tuple[float, float, float]:
    return float(values[0]), float(values[1]), float(values[2])


# -- a drive across a slip patch ----------------------------------------------------------------------


@pytest.fixture(scope="module")
def slip_drive() -> tuple[SimulatedDrive, ComponentHarness]:
    drive = simulate_drive(drive_config(distance_m=12.0, slip_patches=(SlipPatch(4.0, 11.0, 0.3),)),
                           np.random.default_rng(3))
    return drive, run_drive(drive)


def test_pose_tracks_the_truth(slip_drive):
    drive, h = slip_drive
    poses = h.outputs("pose")
    duration = drive.truth.t[-1]
    assert len(poses) >= 10 * (duration - 1.0)
    assert all(p.frame_id == "world" and p.timestamp.to_ns() == p.header.stamp_ns for p in poses)
    _, position_error, yaw_error = pose_errors(h, drive)
    _, pos_std = series(h, "pos_std_m")
    assert position_error.max() < 0.3, position_error.max()
    assert position_error[-1] < 3.0 * pos_std[-1]
    assert np.abs(yaw_error).max() < math.radians(3.0)
    _, yaw_deg = series(h, "yaw_deg")
    assert abs(math.remainder(math.radians(yaw_deg[-1]) - euler_from_quat(drive.truth.quaternion[-1])[2],
                              2.0 * math.pi)) < math.radians(3.0)


def test_initial_attitude_is_levelled_from_gravity(slip_drive):
    drive, h = slip_drive
    (started,) = h.events("loc_initialised")
    roll, pitch, _ = euler_from_quat(drive.truth.quaternion[1])
    assert math.hypot(roll, pitch) > math.radians(3.0)
    # One accelerometer sample: bias (0.02 m/s^2) and noise give about 0.4 deg (1 sigma) at Mars gravity.
    assert started.args["roll_deg"] == pytest.approx(math.degrees(roll), abs=1.2)
    assert started.args["pitch_deg"] == pytest.approx(math.degrees(pitch), abs=1.2)


def test_every_vo_frame_is_fused_at_its_frame_time(slip_drive):
    """VO 40 ms late still meets its cloned reference: nothing late, nothing without a reference."""
    _, h = slip_drive
    assert not h.events("vo_late") and not h.events("vo_skipped")
    _, nis_vo = series(h, "nis_vo")
    frames = nis_vo[::5]
    assert 4.5 < float(np.mean(frames)) < 7.5
    assert h.last("state").sensors["visual_odometry"] == "accepted"


def test_slip_telemetry_follows_the_slip_patch(slip_drive):
    drive, h = slip_drive
    times, slip = series(h, "slip")
    _, valid = series(h, "slip_valid")
    distance = np.interp(times, drive.truth.t, drive.truth.distance)
    before = (distance > 1.5) & (distance < 4.0)
    inside = (distance > 7.0) & (distance < 11.0)
    assert np.all(valid[inside])
    assert np.all(slip[before] < 0.08)
    assert abs(float(np.mean(slip[inside])) - 0.3) < 0.05
    assert np.all((slip >= 0.0) & (slip <= 1.0))
    assert np.all(slip[~valid] == 0.0)


def test_distance_and_relative_uncertainty_follow_the_drive(slip_drive):
    drive, h = slip_drive
    times, distance = series(h, "distance_m")
    _, pos_std = series(h, "pos_std_m")
    _, pos_std_pct = series(h, "pos_std_pct")
    true_distance = np.interp(times, drive.truth.t, drive.truth.distance)
    assert np.all(np.diff(distance) >= 0.0)
    assert distance[-1] == pytest.approx(true_distance[-1], rel=0.03)
    expected = 100.0 * pos_std / np.maximum(distance, 10.0)
    assert np.allclose(pos_std_pct, expected)
    assert pos_std_pct[-1] < 5.0


def test_nav_state_covariance_is_symmetric_positive_semidefinite(slip_drive):
    _, h = slip_drive
    states = h.outputs("state")
    duration = h.time_s
    assert len(states) >= 10 * (duration - 1.0) - 1
    for state in states[::20]:
        assert state.dim == 16 and len(state.state_order) == 16
        P = np.array(state.covariance).reshape(16, 16)
        np.testing.assert_allclose(P, P.T, atol=1e-15)
        assert np.linalg.eigvalsh(P).min() > -1e-12
        assert state.position_cov_xy == (P[0, 0], P[0, 1], P[1, 0], P[1, 1])
        assert math.isclose(float(np.linalg.norm(state.orientation)), 1.0, rel_tol=1e-9)
        assert not state.degraded
    assert set(states[-1].sensors) == {"imu", "wheel_odometry", "visual_odometry", "accel_attitude"}
    transform = h.last("tf")
    assert (transform.parent_frame_id, transform.child_frame_id) == ("world", "base_link_est")


# -- rejection, timeouts, lateness --------------------------------------------------------------------


@pytest.fixture(scope="module")
def short_drive() -> SimulatedDrive:
    return simulate_drive(drive_config(distance_m=2.5), np.random.default_rng(5))


OUTLIER_INDEX = 60


def test_outlier_vo_is_rejected_and_leaves_the_pose_alone(short_drive):
    def jump(index: int, motion: VisualMotion) -> VisualMotion:
        if index != OUTLIER_INDEX:
            return motion
        return msgspec.structs.replace(motion, t=(motion.t[0] + 0.3, motion.t[1], motion.t[2] - 0.2))

    def failed(index: int, motion: VisualMotion) -> VisualMotion:
        return msgspec.structs.replace(motion, ok=False, reason="test") if index == OUTLIER_INDEX else motion

    with_outlier = run_drive(short_drive, {"vo_edit": jump})
    without = run_drive(short_drive, {"vo_edit": failed})
    (event,) = with_outlier.events("vo_rejected")
    assert event.args["nis"] > event.args["gate"]
    assert series(with_outlier, "rejected_total")[1][-1] == series(without, "rejected_total")[1][-1] + 1
    a, b = with_outlier.outputs("pose"), without.outputs("pose")
    assert len(a) == len(b)
    for pose_a, pose_b in zip(a, b, strict=True):
        assert msgspec.structs.astuple(pose_a.pose.position) == pytest.approx(
            msgspec.structs.astuple(pose_b.pose.position), abs=1e-12)
    _, position_error, _ = pose_errors(with_outlier, short_drive)
    assert position_error.max() < 0.1


def test_silent_imu_times_out_degrades_and_recovers(short_drive):
    gap = (6.0, 7.0)
    h = run_drive(short_drive, {"imu_gap": gap})
    times, age = series(h, "imu_age_s")
    _, degraded = series(h, "degraded")
    assert age.max() == pytest.approx(gap[1] - gap[0], abs=0.03)
    assert np.all(age[times > gap[1] + 0.5] < 0.02)
    assert np.any(degraded[(times > gap[0]) & (times < gap[1] + 0.3)])
    assert not np.any(degraded[times > gap[1] + 0.5])
    assert [e.args["sensor"] for e in h.events("sensor_timeout")] == ["imu"]
    (recovered,) = h.events("sensor_recovered")
    assert recovered.args["sensor"] == "imu" and recovered.header.stamp_ns / NS > gap[1]
    during = [s for s in h.outputs("state") if gap[0] + 0.45 < s.timestamp.to_ns() / NS < gap[1]]
    assert during and all(s.degraded and s.sensors["imu"] == "timeout" for s in during)
    _, position_error, _ = pose_errors(h, short_drive)
    assert position_error.max() < 0.1


def test_vo_later_than_the_fusion_horizon_is_reported_not_misapplied(short_drive):
    h = run_drive(short_drive, {"vo_latency_s": 0.5})
    assert h.events("vo_late")
    assert h.last("state").sensors["visual_odometry"] == "stale"
    assert not series(h, "nis_vo")[1].size
    # Wheels and IMU alone are good to a few mm here, so this also shows the pose is current: the filter
    # state itself is fusion_delay_s (0.3 s, 6 cm of driving) old.
    _, position_error, _ = pose_errors(h, short_drive)
    assert position_error.max() < 0.02


def test_fusion_queue_orders_by_stamp_then_imu_wheel_vo_mark():
    """At one stamp the filter must reach the time (IMU), measure, and only then clone (mark)."""
    queue = FusionQueue()
    imu, wheel = ImuItem(np.zeros(3), np.zeros(3)), WheelItem(0.1, 0.0)
    vo = VoItem(np.eye(3), np.zeros(3), np.eye(6), 0)
    mark = FrameMark()
    for stamp, item in ((20, mark), (20, vo), (30, imu), (20, wheel), (10, mark), (20, imu)):
        queue.push(stamp, item)
    assert [(stamp, type(item)) for stamp, item in queue.pop_until(20)] == [
        (10, FrameMark), (20, ImuItem), (20, WheelItem), (20, VoItem), (20, FrameMark)]
    assert queue.pop_until(29) == []
    assert queue.pop_until(30) == [(30, imu)]


def test_output_predictor_integrates_like_the_filter():
    """Carrying the filter state forward through IMU samples gives what the filter's own prediction gives."""
    rng = np.random.default_rng(4)
    initial = InitialState(t=1.0, position=(1.0, -2.0, 0.5), quaternion=tuple(quat_from_euler(0.05, -0.1, 2.0)),
                           velocity=(0.1, 0.05, 0.0), gyro_bias=(0.001, -0.002, 0.003), accel_bias=(0.01, 0.0, -0.02))
    ekf = RoverEKF(initial=initial)
    start = ekf.state()
    samples = [(round((1.0 + 0.01 * (k + 1)) * NS), _triple(rng.normal(0.0, 0.2, 3)),
                _triple(np.array([0.3, -0.1, 3.7]) + rng.normal(0.0, 0.2, 3))) for k in range(40)]
    for stamp, gyro, accel in samples:
        ekf.predict_imu(stamp / NS, gyro, accel)
    p, q, v, t = propagate_nominal(start, samples, ekf.params.gravity_m_s2)
    end = ekf.state()
    assert t == pytest.approx(end.t)
    np.testing.assert_allclose(p, end.position, atol=1e-12)
    np.testing.assert_allclose(v, end.velocity, atol=1e-12)
    np.testing.assert_allclose(q * np.sign(q[0]), end.quaternion * np.sign(end.quaternion[0]), atol=1e-12)


# -- the right camera, parameters ---------------------------------------------------------------------


def _camera_motion(R_wc1, p1, R_wc2, p2):
    """X_prev = R X_curr + t for a camera moving from pose 1 to pose 2."""
    return R_wc1.T @ R_wc2, R_wc1.T @ (p2 - p1)


vectors = st.lists(st.floats(-0.3, 0.3), min_size=3, max_size=3).map(np.array)


@settings(max_examples=50, deadline=None)
@given(rotation=vectors, translation=vectors, attitude=vectors)
def test_right_camera_motion_becomes_the_left_camera_motion(rotation, translation, attitude):
    """Both cameras of the rigid rig move together: the converted right motion is the left motion."""
    params = Localiser.params_type()
    left, right = navcam_positions(params)
    R_wb1, p_b1 = so3_exp(attitude), np.array([1.0, 2.0, 0.0])
    R_wb2, p_b2 = R_wb1 @ so3_exp(rotation), p_b1 + translation
    motions = {}
    for name, offset in (("left", left), ("right", right)):
        motions[name] = _camera_motion(R_wb1 @ R_BC, p_b1 + R_wb1 @ offset, R_wb2 @ R_BC, p_b2 + R_wb2 @ offset)
    offset_in_left = R_BC.T @ (right - left)
    np.testing.assert_allclose(offset_in_left, [0.15, 0.0, 0.0], atol=1e-12)
    R, t, _ = motion_in_reference_camera(*motions["right"], np.eye(6), offset_in_left)
    np.testing.assert_allclose(R, motions["left"][0], atol=1e-12)
    np.testing.assert_allclose(t, motions["left"][1], atol=1e-12)


def test_right_camera_covariance_follows_the_rotation_error():
    """Finite differences: a rotation error δr moves the converted translation by J[0:3, 3:6] δr."""
    offset = np.array([0.15, 0.0, 0.0])
    R, t = so3_exp(np.array([0.05, -0.2, 0.1])), np.array([0.01, 0.02, 0.3])
    cov = np.diag([1e-6] * 3 + [1e-4] * 3)
    _, t0, converted = motion_in_reference_camera(R, t, cov, offset)
    J = np.zeros((3, 3))
    step = 1e-7
    for i in range(3):
        dr = np.zeros(3)
        dr[i] = step
        _, t_i, _ = motion_in_reference_camera(R @ so3_exp(dr), t, cov, offset)
        J[:, i] = (t_i - t0) / step
    np.testing.assert_allclose(converted[0:3, 0:3], np.diag([1e-6] * 3) + J @ np.diag([1e-4] * 3) @ J.T, rtol=1e-5)
    np.testing.assert_allclose(converted[0:3, 3:6], J * 1e-4, rtol=1e-5, atol=1e-15)
    np.testing.assert_allclose(converted[3:6, 3:6], cov[3:6, 3:6])


def test_right_camera_vo_is_fused_without_rejections():
    right_camera = _triple(navcam_positions(Localiser.params_type())[1])
    config = drive_config(distance_m=1.5, camera_position_body=right_camera)
    drive = simulate_drive(config, np.random.default_rng(8))
    h = ComponentHarness(Localiser, params=localiser_params(drive), rate_hz=RATE_HZ, name="loc")

    def right(index: int, motion: VisualMotion) -> VisualMotion:
        return msgspec.structs.replace(motion, camera="navcam_right")

    Replay(drive, vo_edit=right).run(h)
    assert not h.events("vo_rejected") and not h.events("vo_bad_input")
    assert h.last("state").sensors["visual_odometry"] == "accepted"


def test_vo_from_an_unknown_camera_is_refused_with_an_event():
    drive = simulate_drive(drive_config(distance_m=0.3), np.random.default_rng(2))
    h = ComponentHarness(Localiser, params=localiser_params(drive), rate_hz=RATE_HZ, name="loc")

    def hazcam(index: int, motion: VisualMotion) -> VisualMotion:
        return msgspec.structs.replace(motion, camera="hazcam_left") if index == 5 else motion

    Replay(drive, vo_edit=hazcam).run(h)
    (event,) = h.events("vo_bad_input")
    assert "hazcam_left" in event.message


def test_non_finite_vo_is_refused_naming_the_entry_and_its_value():
    drive = simulate_drive(drive_config(distance_m=0.3), np.random.default_rng(2))
    h = ComponentHarness(Localiser, params=localiser_params(drive), rate_hz=RATE_HZ, name="loc")

    def broken(index: int, motion: VisualMotion) -> VisualMotion:
        return msgspec.structs.replace(motion, t=(motion.t[0], math.nan, motion.t[2])) if index == 5 else motion

    Replay(drive, vo_edit=broken).run(h)
    (event,) = h.events("vo_bad_input")
    assert "t[1] must be finite, got nan" in event.message


def test_filter_overrides_reach_the_filter_and_bad_ones_are_refused():
    overrides = {"vo_gate_probability": 0.99, "scale_reset_after_wheel_rejections": 7}
    params = {"ekf": overrides, "align_samples": 1, "imu_timeout_s": 0.0}
    h = ComponentHarness(Localiser, params=params, rate_hz=RATE_HZ)
    h.send("imu", ImuSample(gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 3.72076)))
    h.step()
    ekf = h.component.ekf  # type: ignore[attr-defined]
    assert ekf.params.vo_gate_probability == 0.99 and ekf.params.scale_reset_after_wheel_rejections == 7
    assert ekf.params.imu_timeout_s is None
    with pytest.raises(ParameterError, match=r"ekf\.no_such_thing"):
        ComponentHarness(Localiser, params={"ekf": {"no_such_thing": 1.0}})
    with pytest.raises(ParameterError, match=r"ekf\.camera_position_body"):
        ComponentHarness(Localiser, params={"ekf": {"camera_position_body": 1.0}})
    with pytest.raises(ParameterError, match="wheel_speed_noise"):
        ComponentHarness(Localiser, params={"ekf": {"wheel_speed_noise": -1.0}})


def test_nothing_is_published_before_the_alignment_samples():
    h = ComponentHarness(Localiser, params={"align_samples": 5}, rate_hz=RATE_HZ, name="loc")
    for k in range(4):
        h.send("imu", ImuSample(gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 3.72)), stamp_ns=k * 10_000_000)
        h.step()
    assert not h.outputs("pose") and not h.events("loc_initialised")
    assert series(h, "imu_age_s")[1][-1] == pytest.approx(0.03)
    h.send("imu", ImuSample(gyro=(0.0, 0.0, 0.0), accel=(0.0, 0.0, 3.72)))
    h.step()
    assert h.events("loc_initialised") and h.outputs("pose")
    assert isinstance(h.last("pose"), Message)
