"""stereo_vo at the seed's long-range-traverse steps (0.5 m and 1 m between frames) on hil_sim renders.

NavCam pairs (256 x 256, sensor noise) rendered from poses a fixed step apart over terrain of the
default scenario's style (a 30 m square), at random places and headings with a few degrees of turn. The prediction
(``prior``) is the true motion with the errors of wheel odometry: 5 % of scale, 2 cm, 1 degree.
Converged = ok and translation error below 2 cm + 3 % of the step.
"""

import dataclasses
import functools
import math

import numpy as np
import pytest

from components.visual_odometry import Pose, VOParams, so3_exp, stereo_vo
from components.visual_odometry.stereo import prediction_check
from hil_sim.camera import navcam_rig, rotation_world_from_body
from hil_sim.render import sun_direction
from hil_sim.scenario import load
from hil_sim.sensors import StereoCamera
from hil_sim.terrain import Terrain


@dataclasses.dataclass(frozen=True)
class Step:
    """Two rendered stereo pairs, the true camera motion between them and a noisy prediction of it."""

    images: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    truth: Pose
    predicted: Pose


@functools.lru_cache(maxsize=1)
def _world() -> tuple[Terrain, StereoCamera]:
    scenario = load("default")
    # the default scenario's terrain style on a smaller patch (builds in a fraction of the time)
    terrain = Terrain(dataclasses.replace(scenario.terrain, seed=11, size_x_m=30.0, size_y_m=30.0, center_x_m=0.0))
    camera = StereoCamera(navcam_rig(256, 256), sun_direction=sun_direction(120.0, 35.0),
                          rng=np.random.default_rng(4))
    return terrain, camera


@functools.lru_cache(maxsize=8)
def steps(step_m: float, count: int) -> tuple[Step, ...]:
    terrain, camera = _world()
    rng = np.random.default_rng(round(1000 * step_m) + count)
    out = []
    for _ in range(count):
        x, y = rng.uniform(-6.0, 6.0, 2)
        yaw = rng.uniform(-math.pi, math.pi)
        turn = math.radians(rng.uniform(-4.0, 4.0))
        x2, y2 = x + step_m * math.cos(yaw + 0.5 * turn), y + step_m * math.sin(yaw + 0.5 * turn)
        for px, py in ((x, y), (x2, y2)):
            terrain.clear_area(float(px), float(py), 0.8)
        views = []
        for px, py, heading in ((x, y, yaw), (x2, y2, yaw + turn)):
            R = rotation_world_from_body(heading)
            position = np.array([px, py, float(terrain.height_at(float(px), float(py)))])
            frame = camera.capture(terrain, R, position)
            views.append((frame.left, frame.right, camera.rig.left_pose(R, position)))
        (prev_left, prev_right, prev_pose), (curr_left, curr_right, curr_pose) = views
        R_true = prev_pose.R_world_from_cam.T @ curr_pose.R_world_from_cam
        t_true = prev_pose.cam_from_world(curr_pose.position)
        noise = rng.standard_normal(6)
        predicted = Pose(R_true @ so3_exp(math.radians(1.0) * noise[3:] / math.sqrt(3.0)),
                         t_true * (1.0 + 0.05 * math.copysign(1.0, noise[0])) + 0.02 * noise[:3] / math.sqrt(3.0))
        out.append(Step((prev_left, prev_right, curr_left, curr_right), Pose(R_true, t_true), predicted))
    return tuple(out)


def _calibration() -> dict[str, float]:
    rig = _world()[1].rig
    k = rig.intrinsics
    return {"fx": k.fx, "fy": k.fy, "cx": k.cx, "cy": k.cy, "baseline": rig.baseline_m}


def converged_share(step_m: float, count: int, *, with_prior: bool) -> float:
    good = 0
    for step in steps(step_m, count):
        result = stereo_vo(*step.images, **_calibration(), prior=step.predicted if with_prior else None)
        good += int(result.ok and float(np.linalg.norm(result.t - step.truth.t)) < 0.02 + 0.03 * step_m)
    return good / count


@pytest.mark.parametrize("step_m", [0.5, 1.0])
def test_converges_at_large_steps_with_the_predicted_motion(step_m):
    assert converged_share(step_m, 5, with_prior=True) == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("step_m", [0.5, 1.0])
def test_converges_in_95_percent_of_40_steps(step_m):
    assert converged_share(step_m, 40, with_prior=True) >= 0.95


def test_without_a_prediction_a_1_m_step_fails_the_per_frame_limit():
    """Today's call, unchanged: MER's 0.75 m per-frame limit rejects a 1 m motion as implausible."""
    results = [stereo_vo(*step.images, **_calibration()) for step in steps(1.0, 5)[:3]]
    assert all(not result.ok for result in results)
    assert any("implausible motion: translation" in result.reason for result in results)


def test_prior_changes_nothing_at_small_steps_but_the_start_of_the_tracks():
    step = steps(0.15, 2)[0]
    plain = stereo_vo(*step.images, **_calibration())
    guided = stereo_vo(*step.images, **_calibration(), prior=step.predicted)
    assert plain.ok and guided.ok
    assert np.linalg.norm(plain.t - step.truth.t) < 0.005
    assert np.linalg.norm(guided.t - step.truth.t) < 0.005


def test_a_wrong_prediction_still_gives_the_measured_motion():
    """VO measures what happened, not what was predicted (wheel slip): a prediction 0.9 m off along the
    optical axis is within the scaled limit, and the fit finds the true 0.5 m step."""
    step = steps(0.5, 5)[0]
    wrong = Pose(step.truth.R, step.truth.t + np.array([0.0, 0.0, 0.9]))
    result = stereo_vo(*step.images, **_calibration(), prior=wrong,
                       params=VOParams(lk_pyramid_levels=4))  # tracks found without the guess's help
    assert result.ok
    assert np.linalg.norm(result.t - step.truth.t) < 0.02 + 0.03 * 0.5


def test_a_motion_beyond_the_scaled_limit_is_refused():
    """A 1 m step measured where 0.1 m was predicted: beyond max(0.75 m, 2 x 0.1 m)."""
    step = steps(1.0, 5)[0]
    short = Pose(step.truth.R, 0.1 * step.truth.t)
    result = stereo_vo(*step.images, **_calibration(), prior=short, params=VOParams(lk_pyramid_levels=4))
    assert not result.ok
    assert "implausible motion: translation" in result.reason and "predicted step x 2" in result.reason


@pytest.mark.parametrize(("predicted_m", "measured_m", "plausible"), [
    (0.2, 0.7, True),     # small steps: MER's 0.75 m limit as without a prediction
    (0.2, 0.8, False),
    (1.0, 1.9, True),     # large steps: twice the predicted step
    (1.0, 2.1, False),
    (1.0, 0.0, True),     # a stuck rover (100 % slip) is what VO is for
    (2.0, 3.9, True),
])
def test_prediction_check_scales_the_translation_limit(predicted_m, measured_m, plausible):
    axis = np.array([0.0, -0.42, 0.91]) / np.linalg.norm([0.0, -0.42, 0.91])
    reason = prediction_check(Pose(np.eye(3), measured_m * axis), Pose(np.eye(3), predicted_m * axis), VOParams())
    assert (reason == "") is plausible
    if not plausible:
        assert reason.startswith("implausible motion: translation")


def test_prediction_check_scales_the_rotation_limit():
    predicted = Pose(so3_exp(np.radians([0.0, 12.0, 0.0])), np.zeros(3))
    assert prediction_check(Pose(so3_exp(np.radians([0.0, 23.0, 0.0])), np.zeros(3)), predicted, VOParams()) == ""
    refused = prediction_check(Pose(so3_exp(np.radians([0.0, 25.0, 0.0])), np.zeros(3)), predicted, VOParams())
    assert refused.startswith("implausible motion: rotation")
    small = Pose(np.eye(3), np.zeros(3))
    assert prediction_check(Pose(so3_exp(np.radians([0.0, 17.0, 0.0])), np.zeros(3)), small, VOParams()) == ""
    assert prediction_check(Pose(so3_exp(np.radians([0.0, 19.0, 0.0])), np.zeros(3)), small, VOParams()) != ""


@pytest.mark.parametrize(("prior", "message"), [
    ((np.eye(3), np.zeros(2)), "prior.t: expected a finite 3-vector"),
    ((np.eye(3), np.array([0.0, np.nan, 0.0])), "prior.t: expected a finite 3-vector"),
    ((2 * np.eye(3), np.zeros(3)), "prior.R: not a proper rotation"),
    (np.eye(3), "prior: expected a"),
])
def test_bad_prior_refused(prior, message):
    step = steps(0.15, 2)[0]
    with pytest.raises(ValueError, match=message):
        stereo_vo(*step.images, **_calibration(), prior=prior)
