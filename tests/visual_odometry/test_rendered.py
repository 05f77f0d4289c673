"""VO on NavCam frames rendered by hil_sim from known poses: a 2.5 m drive over gently rolling, rocky terrain.

Monocular ground-plane VO assumes the ground ahead lies in the plane of the wheels, so the terrain here
rolls gently (a quarter of the default scenario's relief, no ridges) and its rocks are sparse enough that
the rover does not rock over them; rocks in view are outliers it must reject. It cannot see vertical
motion, so its translation is scored in the horizontal plane. Stereo does not care (bench_vo_drive.py
drives ~50 m over the default relief).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np
import pytest

from components.visual_odometry import VOResult, mono_ground_vo, so3_log, stereo_vo, trajectory_drift
from components.visual_odometry.component import (
    MODE_OF_ONLY,
    MODE_STEREO,
    VisualOdometry,
    VisualOdometryParams,
    mono_geometry,
)
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import NavState
from fsw.msgs.vehicle import LocomotionCommand
from fsw.params import load_params
from fsw.testing import ComponentHarness
from hil_sim.camera import CameraPose, navcam_rig
from hil_sim.render import sun_direction
from hil_sim.rover import Rover
from hil_sim.sensors import StereoCamera
from hil_sim.terrain import Terrain, TerrainConfig

DT_S = 0.02
FRAME_EVERY_STEPS = 50  # one pair per second at 0.25 m/s: 0.25 m apart
N_FRAMES = 11
PARAMS = load_params("vo", VisualOdometryParams, {})


@dataclass(frozen=True)
class Shot:
    """A rendered pair and the rover pose it was taken from."""

    left: np.ndarray
    right: np.ndarray
    R_world_from_body: np.ndarray
    position: np.ndarray
    left_pose: CameraPose


def quaternion_xyzw(R: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation matrix with a positive trace (small tilts, any heading up to +-90 deg)."""
    w = 0.5 * math.sqrt(1.0 + float(np.trace(R)))
    return ((R[2, 1] - R[1, 2]) / (4 * w), (R[0, 2] - R[2, 0]) / (4 * w), (R[1, 0] - R[0, 1]) / (4 * w), w)


@pytest.fixture(scope="module")
def camera() -> StereoCamera:
    return StereoCamera(navcam_rig(256, 256), sun_direction=sun_direction(120.0, 35.0),
                        rng=np.random.default_rng(3))


@pytest.fixture(scope="module")
def drive(camera: StereoCamera) -> list[Shot]:
    """Frames every 0.25 m of a gently curving drive; the rover follows the terrain (slip, suspension)."""
    terrain = Terrain(TerrainConfig(seed=8, size_x_m=16.0, size_y_m=16.0, center_x_m=4.0, relief_amplitude_m=0.2,
                                    ridge_amplitude_m=0.0, rock_abundance_k=0.02, sand_fraction=0.2,
                                    detail_size_px=512))
    terrain.clear_area(0.0, 0.0, 1.0)
    rover = Rover(terrain, x=0.0, y=0.0, yaw=0.0, rng=np.random.default_rng(0))
    shots = []
    for step in range(FRAME_EVERY_STEPS * (N_FRAMES - 1) + 1):
        if step % FRAME_EVERY_STEPS == 0:
            R, p = rover.rotation(), rover.position()
            frame = camera.capture(terrain, R, p)
            shots.append(Shot(frame.left, frame.right, R, p, camera.rig.left_pose(R, p)))
        rover.command(LocomotionCommand(mode="drive", speed_m_s=0.25, curvature_1_m=0.1), step * DT_S)
        rover.step(DT_S)
    return shots


def true_motion(prev: CameraPose, curr: CameraPose) -> tuple[np.ndarray, np.ndarray]:
    """``X_prev = R @ X_curr + t`` between two camera poses."""
    return prev.R_world_from_cam.T @ curr.R_world_from_cam, prev.cam_from_world(curr.position)


def step_errors(result: VOResult, prev: CameraPose, curr: CameraPose, *, horizontal: bool = False
                ) -> tuple[float, float]:
    """(translation error as % of the motion, in 3-D or in the world's horizontal plane; rotation error deg)."""
    assert result.ok, result.reason
    R, t = true_motion(prev, curr)
    rotation_deg = math.degrees(float(np.linalg.norm(so3_log(result.R.T @ R))))
    if horizontal:
        estimated = (prev.R_world_from_cam @ result.t)[:2]
        truth = (curr.position - prev.position)[:2]
        return 100.0 * float(np.linalg.norm(estimated - truth) / np.linalg.norm(truth)), rotation_deg
    return 100.0 * float(np.linalg.norm(result.t - t) / np.linalg.norm(t)), rotation_deg


def chained_drift(results: list[VOResult], shots: list[Shot]) -> float:
    """Drift (% of distance) of the left camera's path chained from the VO motions."""
    R, p = shots[0].left_pose.R_world_from_cam, shots[0].left_pose.position
    estimated, truth = [p[:2]], [p[:2]]
    for result, shot in zip(results, shots[1:], strict=True):
        p = p + R @ result.t
        R = R @ result.R
        estimated.append(p[:2])
        truth.append(shot.left_pose.position[:2])
    return trajectory_drift(np.array(estimated), np.array(truth))


def intrinsics(camera: StereoCamera) -> dict[str, float]:
    k = camera.rig.intrinsics
    return {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy}


def test_the_drive_covers_a_few_metres(drive):
    distance = sum(float(np.linalg.norm(b.position - a.position)) for a, b in itertools.pairwise(drive))
    assert 2.0 < distance < 3.0


def test_stereo_vo_follows_the_rendered_drive(drive, camera):
    results = [
        stereo_vo(a.left, a.right, b.left, b.right, baseline=camera.rig.baseline_m, **intrinsics(camera))
        for a, b in itertools.pairwise(drive)
    ]
    for result, a, b in zip(results, drive, drive[1:], strict=False):
        translation_pct, rotation_deg = step_errors(result, a.left_pose, b.left_pose)
        assert translation_pct < 3.0
        assert rotation_deg < 0.3
    assert chained_drift(results, drive) < 1.0


def test_mono_ground_vo_follows_the_rendered_drive(drive, camera):
    results = []
    for a, b in itertools.pairwise(drive):
        geometry = mono_geometry(a.R_world_from_body, b.R_world_from_body, PARAMS, "left")
        results.append(mono_ground_vo(
            a.left, b.left, camera_height=geometry.height_m, R_level_from_cam_prev=geometry.R_level_from_cam_prev,
            R_level_from_cam_curr=geometry.R_level_from_cam_curr, **intrinsics(camera),
        ))
    for result, a, b in zip(results, drive, drive[1:], strict=False):
        translation_pct, rotation_deg = step_errors(result, a.left_pose, b.left_pose, horizontal=True)
        assert translation_pct < 4.0
        assert rotation_deg < 0.3
    assert chained_drift(results, drive) < 2.0


def test_component_on_rendered_frames_switches_to_of_only_when_the_right_camera_dies(drive, camera):
    h = ComponentHarness(VisualOdometry, rate_hz=10.0)
    for side in ("left", "right"):
        h.send(f"{side}_calibration", camera.calibration(side, 0))
    lost_from = 4
    for index, shot in enumerate(drive[:7]):
        stamp = h.scheduler.tick * 100_000_000
        h.send("nav_state", NavState(timestamp=Time.from_ns(stamp), position=(0.0, 0.0, 0.0),
                                     velocity=(0.0, 0.0, 0.0), orientation=quaternion_xyzw(shot.R_world_from_body),
                                     dim=0, covariance=[], position_cov_xy=(0.0, 0.0, 0.0, 0.0)), stamp_ns=stamp)
        h.send("left", camera.image("left", shot.left, stamp, index), stamp_ns=stamp)
        if index < lost_from:
            h.send("right", camera.image("right", shot.right, stamp, index), stamp_ns=stamp)
        h.run_for(1.0)
    motions = h.outputs("motion")
    assert [m.mode for m in motions] == [MODE_STEREO] * (lost_from - 1) + [MODE_OF_ONLY] * (7 - lost_from)
    for index, motion in enumerate(motions):
        assert motion.ok, motion.reason
        result = VOResult(ok=True, R=np.asarray(motion.R).reshape(3, 3), t=np.asarray(motion.t))
        translation_pct, rotation_deg = step_errors(result, drive[index].left_pose, drive[index + 1].left_pose,
                                                    horizontal=motion.mode == MODE_OF_ONLY)
        assert translation_pct < 4.0
        assert rotation_deg < 0.3
    assert h.telemetry("success_rate")[-1] == 1.0
