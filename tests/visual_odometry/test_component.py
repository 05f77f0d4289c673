"""The VisualOdometry component through the harness, fed exact synthetic NavCam frames.

The synthetic scenes (conftest) live in a y-down world; `ENU_FROM_SYNTHETIC` turns their camera poses
into the rover attitude the component reads from /nav/state (world ENU, body x fwd, y left, z up).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from components.frames import body_from_camera, rotation_from_quaternion
from components.visual_odometry import so3_log
from components.visual_odometry.component import (
    MODE_OF_ONLY,
    MODE_STEREO,
    AttitudeHistory,
    FramePairer,
    VisualOdometry,
    mono_geometry,
    vo_params,
)
from components.visual_odometry.geometry import Pose
from components.visual_odometry.synthetic import PinholeCamera, camera_pose, relative_motion, render_stereo
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.foxglove import Time
from fsw.msgs.mission import ModeChange
from fsw.msgs.nav import NavState, VisualMotion
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.params import ParameterError
from fsw.testing import ComponentHarness

BASELINE = 0.15
HEIGHT = 1.0
PITCH_DEG = 25.0
RATE_HZ = 10.0
TICK_NS = 100_000_000
PARAMS = {"rig_position_body": (0.0, 0.0, HEIGHT), "pitch_down_deg": PITCH_DEG, "baseline_m": BASELINE}
ENU_FROM_SYNTHETIC = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])

# The left camera at three instants: a drive forward with a small turn.
POSES = [
    camera_pose((0.0, -HEIGHT, 0.0), pitch_down=math.radians(PITCH_DEG)),
    camera_pose((0.01, -HEIGHT, 0.12), yaw=math.radians(2.0), pitch_down=math.radians(PITCH_DEG)),
    camera_pose((0.03, -HEIGHT, 0.25), yaw=math.radians(3.5), pitch_down=math.radians(PITCH_DEG)),
]


def world_from_body(left_camera: Pose) -> np.ndarray:
    """ENU-from-body rotation of a rover whose left NavCam has this synthetic pose."""
    return ENU_FROM_SYNTHETIC @ left_camera.R @ body_from_camera(math.radians(PITCH_DEG)).T


def calibration(camera: PinholeCamera, side: str) -> CameraCalibration:
    tx = -camera.fx * BASELINE if side == "right" else 0.0
    return CameraCalibration(
        frame_id=f"navcam_{side}", width=camera.width, height=camera.height,
        K=[camera.fx, 0.0, camera.cx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 1.0],
        P=[camera.fx, 0.0, camera.cx, tx, 0.0, camera.fy, camera.cy, 0.0, 0.0, 0.0, 1.0, 0.0],
    )


def image(data: np.ndarray, side: str, stamp_ns: int) -> Image:
    return Image(timestamp=Time.from_ns(stamp_ns), camera=f"navcam_{side}", frame_id=f"navcam_{side}",
                 width=data.shape[1], height=data.shape[0], data=data)


def nav_state(R_world_from_body: np.ndarray, stamp_ns: int) -> NavState:
    x, y, z, w = Rotation.from_matrix(R_world_from_body).as_quat()
    return NavState(timestamp=Time.from_ns(stamp_ns), position=(0.0, 0.0, 0.0), velocity=(0.0, 0.0, 0.0),
                    orientation=(float(x), float(y), float(z), float(w)), dim=0, covariance=[],
                    position_cov_xy=(0.0, 0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def pairs(gravel_scene, camera):
    """Left/right images at each of POSES."""
    return [render_stereo(gravel_scene, camera, pose, BASELINE) for pose in POSES]


class Rig:
    """A harnessed VisualOdometry with calibrations sent, and helpers to feed frames on tick boundaries."""

    def __init__(self, camera: PinholeCamera, **params: object) -> None:
        self.h = ComponentHarness(VisualOdometry, params={**PARAMS, **params}, rate_hz=RATE_HZ)
        for side in ("left", "right"):
            self.h.send(f"{side}_calibration", calibration(camera, side))

    def now_ns(self) -> int:
        return self.h.scheduler.tick * TICK_NS

    def frame(self, left: np.ndarray | None, right: np.ndarray | None, pose: Pose | None = None) -> int:
        """Send one frame (and the rover attitude at it when `pose` is given), then run one second."""
        stamp = self.now_ns()
        if pose is not None:
            self.h.send("nav_state", nav_state(world_from_body(pose), stamp), stamp_ns=stamp)
        for side, data in (("left", left), ("right", right)):
            if data is not None:
                self.h.send(side, image(data, side, stamp), stamp_ns=stamp)
        self.h.run_for(1.0)
        return stamp

    def motions(self) -> list[VisualMotion]:
        return self.h.outputs("motion")


def errors(motion: VisualMotion, truth: Pose) -> tuple[float, float]:
    R = np.asarray(motion.R).reshape(3, 3)
    translation = float(np.linalg.norm(np.asarray(motion.t) - truth.t))
    rotation = float(np.degrees(np.linalg.norm(so3_log(R.T @ truth.R))))
    return translation, rotation


def test_stereo_motion_is_close_to_truth(pairs, camera):
    rig = Rig(camera)
    first = rig.frame(*pairs[0])
    second = rig.frame(*pairs[1])
    [motion] = rig.motions()
    truth = relative_motion(POSES[0], POSES[1])
    assert motion.ok, motion.reason
    assert (motion.mode, motion.camera, motion.reason) == (MODE_STEREO, "navcam_left", "")
    assert (motion.prev_stamp_ns, motion.timestamp.to_ns()) == (first, second)
    translation_error, rotation_error = errors(motion, truth)
    assert translation_error < 0.02 * np.linalg.norm(truth.t)
    assert rotation_error < 0.1
    cov = np.asarray(motion.cov).reshape(6, 6)
    assert np.allclose(cov, cov.T) and np.all(np.linalg.eigvalsh(cov) > 0.0)
    assert motion.n_inliers >= 20 and motion.n_features >= motion.n_inliers
    assert rig.h.telemetry("ok") == [True]
    assert rig.h.telemetry("mode") == [MODE_STEREO]
    assert rig.h.telemetry("success_rate") == [1.0]
    assert rig.h.telemetry("reason") == [""]
    assert rig.h.telemetry("n_inliers") == [motion.n_inliers]
    assert 0.0 < rig.h.telemetry("rms_px")[0] < 1.0


def test_switches_to_of_only_on_the_left_camera_when_right_frames_stop(pairs, camera):
    rig = Rig(camera)
    rig.frame(*pairs[0], pose=POSES[0])
    rig.frame(pairs[1][0], None, pose=POSES[1])
    rig.frame(pairs[2][0], None, pose=POSES[2])
    motions = rig.motions()
    assert [(m.ok, m.mode, m.camera) for m in motions] == [(True, MODE_OF_ONLY, "navcam_left")] * 2
    for motion, (prev, curr) in zip(motions, [(0, 1), (1, 2)], strict=True):
        truth = relative_motion(POSES[prev], POSES[curr])
        translation_error, rotation_error = errors(motion, truth)
        assert translation_error < 0.03 * np.linalg.norm(truth.t), motion
        assert rotation_error < 0.2
    [announcement] = rig.h.events("vo_mode")
    assert "of_only" in announcement.message and "left camera" in announcement.message


def test_uses_the_right_camera_when_the_left_one_stops(pairs, camera, gravel_scene):
    rig = Rig(camera)
    rig.frame(*pairs[0], pose=POSES[0])
    rig.frame(None, pairs[1][1], pose=POSES[1])
    [motion] = rig.motions()
    assert (motion.ok, motion.mode, motion.camera) == (True, MODE_OF_ONLY, "navcam_right")
    right_prev = Pose(POSES[0].R, POSES[0].t + POSES[0].R @ np.array([BASELINE, 0.0, 0.0]))
    right_curr = Pose(POSES[1].R, POSES[1].t + POSES[1].R @ np.array([BASELINE, 0.0, 0.0]))
    truth = relative_motion(right_prev, right_curr)
    translation_error, _ = errors(motion, truth)
    assert translation_error < 0.03 * np.linalg.norm(truth.t)


def test_a_lost_partner_is_noticed_before_the_timeout_when_the_other_side_moves_on(pairs, camera):
    rig = Rig(camera, pair_timeout_s=5.0)
    rig.frame(*pairs[0], pose=POSES[0])
    rig.frame(pairs[1][0], None, pose=POSES[1])
    assert rig.motions() == []
    rig.frame(*pairs[2], pose=POSES[2])
    assert [m.mode for m in rig.motions()] == [MODE_OF_ONLY, MODE_OF_ONLY]
    assert all(m.ok for m in rig.motions())


@pytest.mark.parametrize("port, message", [
    ("fdir_response", FdirResponse(response="degrade", navigation="of_only", actionpoint="stereo_camera_degrade")),
    ("fsw_mode", ModeChange(mode="traverse", navigation="of_only")),
])
def test_of_only_when_fdir_or_the_mode_says_so(pairs, camera, port, message):
    rig = Rig(camera)
    rig.h.send(port, message)
    rig.frame(*pairs[0], pose=POSES[0])
    rig.frame(*pairs[1], pose=POSES[1])
    [motion] = rig.motions()
    assert (motion.ok, motion.mode, motion.camera) == (True, MODE_OF_ONLY, "navcam_left")
    assert rig.h.telemetry("mode") == [MODE_OF_ONLY]


def test_back_to_stereo_once_the_request_is_lifted(pairs, camera):
    rig = Rig(camera)
    rig.h.send("fdir_response", FdirResponse(navigation="of_only"))
    rig.frame(*pairs[0], pose=POSES[0])
    rig.frame(*pairs[1], pose=POSES[1])
    rig.h.send("fdir_response", FdirResponse(navigation="stereo"))
    rig.frame(*pairs[2], pose=POSES[2])
    assert [m.mode for m in rig.motions()] == [MODE_OF_ONLY, MODE_STEREO]
    assert [e.args["mode"] for e in rig.h.events("vo_mode")] == [MODE_OF_ONLY, MODE_STEREO]


def test_frozen_right_camera_means_of_only(pairs, camera):
    rig = Rig(camera)
    rig.frame(*pairs[0], pose=POSES[0])
    rig.frame(pairs[1][0], pairs[0][1].copy(), pose=POSES[1])
    [motion] = rig.motions()
    assert (motion.ok, motion.mode) == (True, MODE_OF_ONLY)
    assert any("frozen" in e.message for e in rig.h.events("vo_image_unusable"))


def assert_failed(rig: Rig, fragment: str) -> VisualMotion:
    motion = rig.motions()[-1]
    assert not motion.ok
    assert fragment in motion.reason
    assert motion.cov == [0.0] * 36 and motion.R == [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
    assert rig.h.telemetry("ok")[-1] is False
    assert rig.h.telemetry("reason")[-1] == motion.reason
    assert any(fragment in e.message for e in rig.h.events("vo_failed"))
    return motion


def test_mono_without_an_attitude_fails_with_its_reason(pairs, camera):
    rig = Rig(camera)
    rig.frame(*pairs[0])
    rig.frame(pairs[1][0], None)
    assert_failed(rig, "no rover attitude")


def test_textureless_frames_fail_with_too_few_features(pairs, camera):
    rig = Rig(camera)
    ramp = np.tile(np.linspace(40, 200, camera.width).astype(np.uint8), (camera.height, 1))
    rig.frame(*pairs[0])
    rig.frame(ramp, ramp.copy())
    motion = assert_failed(rig, "too few features")
    assert motion.mode == MODE_STEREO


def test_blank_frames_are_unusable_and_the_update_fails(pairs, camera):
    rig = Rig(camera)
    black = np.zeros((camera.height, camera.width), np.uint8)
    rig.frame(*pairs[0])
    rig.frame(black, black.copy())
    assert_failed(rig, "no camera usable")
    assert len(rig.h.events("vo_image_unusable")) == 2


def test_missing_calibration_fails_with_its_reason(pairs, camera):
    h = ComponentHarness(VisualOdometry, params=PARAMS, rate_hz=RATE_HZ)
    for k, (left, right) in enumerate(pairs[:2]):
        stamp = h.scheduler.tick * TICK_NS
        h.send("left", image(left, "left", stamp), stamp_ns=stamp)
        h.send("right", image(right, "right", stamp), stamp_ns=stamp)
        h.run_for(1.0 + k)
    [motion] = h.outputs("motion")
    assert not motion.ok and "no calibration" in motion.reason


def test_success_rate_runs_over_the_attempts(pairs, camera):
    rig = Rig(camera, success_window=10)
    black = np.zeros((camera.height, camera.width), np.uint8)
    rig.frame(*pairs[0])
    rig.frame(*pairs[1])
    rig.frame(black, black.copy())
    rig.frame(*pairs[2])
    assert rig.h.telemetry("success_rate") == [1.0, 0.5, pytest.approx(1 / 3)]


def test_frames_closer_than_min_interval_are_skipped(pairs, camera):
    rig = Rig(camera, min_interval_s=1.5)
    rig.frame(*pairs[0])
    rig.frame(*pairs[1])
    rig.frame(*pairs[2])
    [motion] = rig.motions()
    assert motion.ok and motion.prev_stamp_ns == 0
    truth = relative_motion(POSES[0], POSES[2])
    assert errors(motion, truth)[0] < 0.02 * np.linalg.norm(truth.t)


def test_params_are_validated():
    with pytest.raises(ParameterError, match=r"vo\.no_such_field"):
        ComponentHarness(VisualOdometry, params={"vo": {"no_such_field": 1}})
    with pytest.raises(ParameterError, match="max_rms_px"):
        ComponentHarness(VisualOdometry, params={"vo": {"max_rms_px": -1.0}})
    with pytest.raises(ParameterError, match="ground_plane"):
        ComponentHarness(VisualOdometry, params={"ground_plane": "sideways"})
    h = ComponentHarness(VisualOdometry, params={"vo": {"max_features": 150.0}})
    assert vo_params(h.params).max_features == 150


# -- building blocks ------------------------------------------------------------------------------


def test_quaternion_matches_scipy():
    rng = np.random.default_rng(1)
    for q in rng.standard_normal((20, 4)):
        expected = Rotation.from_quat(q).as_matrix()
        assert np.allclose(rotation_from_quaternion(tuple(q)), expected, atol=1e-12)
    with pytest.raises(ValueError, match="quaternion"):
        rotation_from_quaternion((0.0, 0.0, 0.0, 0.0))


def test_attitude_history_interpolates_and_refuses_stale_stamps():
    history = AttitudeHistory()
    for k, yaw in enumerate([0.0, 0.1, 0.2]):
        history.add(k * 100, tuple(Rotation.from_euler("z", yaw).as_quat()))
    middle = history.at(150, max_age_ns=60)
    assert middle is not None
    assert Rotation.from_matrix(middle).as_euler("zyx")[0] == pytest.approx(0.15, abs=1e-4)
    assert history.at(260, max_age_ns=60) is not None
    assert history.at(300, max_age_ns=60) is None


def test_pairer_matches_within_tolerance_and_releases_singles():
    pairer = FramePairer()
    data = np.zeros((4, 4), np.uint8)
    pairer.add("left", image(data, "left", 1000))
    pairer.add("right", image(data, "right", 1400))
    pairer.add("left", image(data, "left", 5000))
    frames = pairer.ready(now_ns=5000, tolerance_ns=500, timeout_ns=10_000)
    assert [(f.stamp_ns, sorted(f.images)) for f in frames] == [(1000, ["left", "right"])]
    frames = pairer.ready(now_ns=20_000, tolerance_ns=500, timeout_ns=10_000)
    assert [(f.stamp_ns, sorted(f.images)) for f in frames] == [(5000, ["left"])]


@pytest.mark.parametrize("ground_plane", ["wheels", "gravity"])
def test_mono_geometry_of_a_level_rover_is_the_mounting(ground_plane):
    h = ComponentHarness(VisualOdometry, params={"ground_plane": ground_plane})
    yaw = Rotation.from_euler("z", 0.7).as_matrix()
    geometry = mono_geometry(yaw, yaw, h.params, "left")
    assert geometry.height_m == pytest.approx(2.0)
    pitch = math.radians(25.0)
    expected = np.array([[1.0, 0.0, 0.0], [0.0, math.cos(pitch), math.sin(pitch)],
                         [0.0, -math.sin(pitch), math.cos(pitch)]])
    assert np.allclose(geometry.R_level_from_cam_prev, expected)
    assert np.allclose(geometry.R_level_from_cam_curr, expected)
