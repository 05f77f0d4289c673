"""The VisualOdometry component at the seed's long-range-traverse steps (0.5 m and 1 m between frames).

Rendered hil_sim NavCam pairs (256 x 256, sensor noise) over terrain of the default scenario's style go
through the harness as the running stack gives them: calibrations, the two frames, and /nav/state. The
state at the first frame is the true pose; at the second it is what wheel odometry and IMU predict (the
true displacement with 5 % of scale error, 2 cm and 1 degree of heading error), so the component builds
its prior from /nav/state. Converged = ok and translation error below 2 cm + 3 % of the step.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from components.visual_odometry.component import (
    AttitudeHistory,
    VisualOdometry,
    VisualOdometryParams,
    predicted_camera_motion,
)
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import NavState, VisualMotion
from fsw.testing import ComponentHarness
from hil_sim.camera import navcam_rig, rotation_world_from_body
from hil_sim.render import sun_direction
from hil_sim.scenario import load
from hil_sim.sensors import StereoCamera
from hil_sim.terrain import Terrain

FRAME_GAP_S = 5.0
NS = 1_000_000_000


@dataclasses.dataclass(frozen=True)
class RenderedStep:
    """Two stereo frames ``step_m`` apart, the true camera motion, and the body poses /nav/state gives."""

    frames: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]
    true_t: np.ndarray
    nav_poses: tuple[tuple[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


@functools.lru_cache(maxsize=1)
def _world() -> tuple[Terrain, StereoCamera]:
    terrain_config = dataclasses.replace(load("default").terrain, seed=13, size_x_m=30.0, size_y_m=30.0,
                                         center_x_m=0.0)
    camera = StereoCamera(navcam_rig(256, 256), sun_direction=sun_direction(120.0, 35.0),
                          rng=np.random.default_rng(9))
    return Terrain(terrain_config), camera


@functools.lru_cache(maxsize=4)
def rendered_steps(step_m: float, count: int) -> tuple[RenderedStep, ...]:
    terrain, camera = _world()
    rng = np.random.default_rng(round(100 * step_m) + 17)
    out = []
    for _ in range(count):
        x, y = rng.uniform(-6.0, 6.0, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        turn = math.radians(rng.uniform(-4.0, 4.0))
        heading = yaw + 0.5 * turn
        x2, y2 = x + step_m * math.cos(heading), y + step_m * math.sin(heading)
        poses = []
        for px, py in ((x, y), (x2, y2)):
            terrain.clear_area(float(px), float(py), 0.8)
        for px, py, pyaw in ((x, y, yaw), (x2, y2, yaw + turn)):
            poses.append((rotation_world_from_body(pyaw), np.array([px, py, float(terrain.height_at(px, py))])))
        frames = tuple((f.left, f.right) for f in (camera.capture(terrain, R, p) for R, p in poses))
        left = [camera.rig.left_pose(R, p) for R, p in poses]
        true_t = left[0].cam_from_world(left[1].position)
        noise = rng.standard_normal(4)
        displacement = poses[1][1] - poses[0][1]
        predicted_position = (poses[0][1] + displacement * (1.0 + 0.05 * math.copysign(1.0, noise[0]))
                              + 0.02 * noise[1:] / math.sqrt(3.0))
        predicted_R = rotation_world_from_body(yaw + turn + math.radians(1.0) * float(np.sign(noise[1])))
        out.append(RenderedStep((frames[0], frames[1]), true_t, (poses[0], (predicted_R, predicted_position))))
    return tuple(out)


def nav_state(pose: tuple[np.ndarray, np.ndarray], stamp_ns: int) -> NavState:
    R, p = pose
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return NavState(timestamp=Time.from_ns(stamp_ns), position=(float(p[0]), float(p[1]), float(p[2])),
                    velocity=(0.0, 0.0, 0.0), orientation=(float(x), float(y), float(z), float(w)), dim=0,
                    covariance=[], position_cov_xy=(0.0, 0.0, 0.0, 0.0))


def run_step(step: RenderedStep, **params: object) -> tuple[VisualMotion, list[float]]:
    """One VO update through the harness: calibrations, /nav/state at both frames, the two stereo frames."""
    _, camera = _world()
    h = ComponentHarness(VisualOdometry, params=dict(params), rate_hz=10.0)
    for side in ("left", "right"):
        h.send(f"{side}_calibration", camera.calibration(side, 0))
    for index, ((left, right), pose) in enumerate(zip(step.frames, step.nav_poses, strict=True)):
        stamp = h.scheduler.tick * NS // 10
        h.send("nav_state", nav_state(pose, stamp), stamp_ns=stamp)
        h.send("left", camera.image("left", left, stamp, index), stamp_ns=stamp)
        h.send("right", camera.image("right", right, stamp, index), stamp_ns=stamp)
        h.run_for(FRAME_GAP_S)
    motions = h.outputs("motion")
    assert len(motions) == 1
    return motions[0], [float(v) for v in h.telemetry("predicted_step_m")]


def converged(motion: VisualMotion, step: RenderedStep, step_m: float) -> bool:
    return motion.ok and float(np.linalg.norm(np.asarray(motion.t) - step.true_t)) < 0.02 + 0.03 * step_m


@pytest.mark.parametrize("step_m", [0.5, 1.0])
def test_component_converges_at_large_steps_with_the_nav_state_prior(step_m: float) -> None:
    results = [run_step(step) for step in rendered_steps(step_m, 4)]
    assert all(converged(motion, step, step_m) for (motion, _), step in zip(results, rendered_steps(step_m, 4),
                                                                            strict=True))
    for _, predicted in results:
        assert len(predicted) == 1 and abs(predicted[0] - step_m) < 0.08 * step_m + 0.03


@pytest.mark.slow
@pytest.mark.parametrize("step_m", [0.5, 1.0])
def test_component_converges_in_95_percent_of_20_steps(step_m: float) -> None:
    steps = rendered_steps(step_m, 20)
    share = sum(converged(run_step(step)[0], step, step_m) for step in steps) / len(steps)
    assert share >= 0.95


def test_without_the_prior_a_1_m_step_is_refused_by_the_fixed_limit() -> None:
    """prior_min_step_m above the step: today's call, whose 0.75 m per-frame limit refuses 1 m."""
    motion, predicted = run_step(rendered_steps(1.0, 4)[0], prior_min_step_m=5.0)
    assert not motion.ok and "implausible motion: translation" in motion.reason
    assert predicted == []


def test_predicted_camera_motion_is_the_true_one_for_true_body_poses() -> None:
    step = rendered_steps(0.5, 4)[0]
    (R0, p0), _ = step.nav_poses
    _, camera = _world()
    R1 = rotation_world_from_body(0.3)
    p1 = p0 + np.array([0.4, -0.2, 0.05])
    R, t = predicted_camera_motion((R0, p0), (R1, p1), VisualOdometryParams())
    left0, left1 = camera.rig.left_pose(R0, p0), camera.rig.left_pose(R1, p1)
    np.testing.assert_allclose(t, left0.cam_from_world(left1.position), atol=1e-9)
    np.testing.assert_allclose(R, left0.R_world_from_cam.T @ left1.R_world_from_cam, atol=1e-9)


def test_history_gives_pose_and_motion_between_samples() -> None:
    history = AttitudeHistory()
    q0 = (0.0, 0.0, 0.0, 1.0)
    yaw = math.radians(2.0)
    q1 = (0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2))
    history.add(0, q0, (0.0, 0.0, 0.0), (0.2, 0.0, 0.0))
    history.add(NS, q1, (0.2, 0.0, 0.0), (0.0, 0.0, 0.0))
    found = history.pose_at(NS // 4, NS)
    assert found is not None
    np.testing.assert_allclose(found[1], [0.05, 0.0, 0.0])
    motion = history.motion_at(NS // 4, NS)
    assert motion is not None
    assert motion[0] == pytest.approx(0.15) and motion[1] == pytest.approx(yaw)
    assert history.motion_at(5 * NS, NS) is None
