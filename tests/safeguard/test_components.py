"""Safeguard and StereoHazards through the component harness."""

from __future__ import annotations

import math

import numpy as np
import pytest

from components.safeguard.component import Safeguard
from components.safeguard.hazard_map import CameraMount
from components.safeguard.messages import Avoidance, NavigationMap
from components.safeguard.stereo_component import StereoHazards
from components.safeguard.synthetic import Box, Pinhole, stereo_pair
from fsw.msgs.foxglove import Pose, PoseInFrame, Vector3
from fsw.msgs.mission import ModeChange
from fsw.msgs.nav import FlowSummary, HazardMap
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.msgs.vehicle import LocomotionCommand
from fsw.testing import ComponentHarness

DRIVE = LocomotionCommand(mode="drive", speed_m_s=0.15)


def summary(ttc_s: float, *, balance: float = 0.0, valid: float = 0.8) -> FlowSummary:
    return FlowSummary(width=256, height=256, valid_fraction=valid, mean_flow=(0.0, 0.0), divergence=2.0 / 10.0,
                       ttc_frames=ttc_s * 10.0, ttc_s=ttc_s, balance=balance)


def rock_map(distance_m: float, width_m: float = 0.6, left_m: float = 0.0) -> HazardMap:
    """A body-frame hazard map, clear but for a rock `distance_m` ahead (its near edge), centred `left_m`
    to the left."""
    rows, cols, res = 30, 30, 0.2
    xs = 0.8 + (np.arange(rows) + 0.5) * res
    ys = -3.0 + (np.arange(cols) + 0.5) * res
    goodness = np.ones((rows, cols), dtype=np.float32)
    along = (xs[:, None] >= distance_m) & (xs[:, None] <= distance_m + 0.4)
    rock = along & (np.abs(ys[None, :] - left_m) <= width_m / 2)
    goodness[rock] = 0.0
    step = np.where(rock, 0.4, 0.02).astype(np.float32)
    zeros = np.zeros_like(goodness)
    return HazardMap(resolution_m=res, origin_x_m=0.8, origin_y_m=-3.0, step_m=step, tilt_deg=zeros,
                     roughness_m=zeros, goodness=goodness)


def slope_map() -> HazardMap:
    """A body-frame hazard map of a steep slope ahead: impassable by tilt, no step."""
    rows, cols, res = 30, 30, 0.2
    goodness = np.zeros((rows, cols), dtype=np.float32)
    zeros = np.zeros_like(goodness)
    return HazardMap(resolution_m=res, origin_x_m=0.8, origin_y_m=-3.0, step_m=zeros + 0.05,
                     tilt_deg=zeros + 30.0, roughness_m=zeros, goodness=goodness)


def harness(**params: object) -> ComponentHarness:
    return ComponentHarness(Safeguard, params=dict(params), rate_hz=10, name="safeguard")


def feed_flow(h: ComponentHarness, ttcs: tuple[float, ...], cmd: LocomotionCommand = DRIVE) -> list[bool]:
    """One step per flow summary, driving `cmd`; whether each step's advice was a stop."""
    stops = []
    for ttc in ttcs:
        h.send("cmd", cmd)
        h.send("flow", summary(ttc))
        h.step()
        stops.append(h.last("avoidance").stop)
    return stops


def test_short_time_to_contact_stops_the_rover() -> None:
    h = harness()
    assert feed_flow(h, (30.0,)) == [False]
    assert h.telemetry("ttc_s")[-1] == math.inf, "one frame is not confirmed yet"
    feed_flow(h, (1.6, 1.5))
    advice: Avoidance = h.last("avoidance")
    assert advice.stop and advice.stop_source == "flow" and "time to contact" in advice.reason
    assert advice.min_ttc_s == pytest.approx(1.6)
    assert h.telemetry("ttc_s")[-1] == pytest.approx(1.6)
    assert h.telemetry("hazard_ahead")[-1] is True
    assert h.events("safeguard_stop")


@pytest.mark.parametrize("ttcs", [(30.0, 1.0, 30.0, 30.0), (30.0, 1.5, 1.5, 1.55)],
                         ids=["one_bad_frame", "tau_does_not_close"])
def test_a_short_time_to_contact_that_is_not_an_approach_does_not_stop(ttcs: tuple[float, ...]) -> None:
    """One bad flow field, or a tau that stays put (expansion from a misfit, not an obstacle closing)."""
    h = harness()
    assert feed_flow(h, ttcs) == [False] * len(ttcs)
    assert min(h.telemetry("ttc_s")) >= 30.0


def test_time_to_contact_is_ignored_while_turning_in_place() -> None:
    h = harness()
    assert feed_flow(h, (1.0, 1.0, 1.0), cmd=LocomotionCommand(mode="point_turn", turn_rate_rad_s=0.2)) == [False] * 3
    assert h.telemetry("ttc_s")[-1] == math.inf


def test_balance_steers_away_from_the_side_with_more_flow() -> None:
    h = harness()
    for _ in range(5):
        h.send("cmd", DRIVE)
        h.send("flow", summary(30.0, balance=0.6))
        h.step()
    assert h.last("avoidance").steer_bias > 0.2
    assert h.telemetry("balance")[-1] == pytest.approx(0.6)


def judge_map(h: ComponentHarness, hazards: HazardMap, *, cmd: LocomotionCommand | None = DRIVE,
              left_m: float = 0.0) -> Avoidance:
    """One step with the rover at (0, left_m) facing +x, driving `cmd` (None: no command), on `hazards`."""
    h.send("pose", PoseInFrame(pose=Pose(position=Vector3(0.0, left_m, 0.0))))
    if cmd is not None:
        h.send("cmd", cmd)
    h.send("hazards", hazards)
    h.step()
    advice: Avoidance = h.last("avoidance")
    return advice


def test_stereo_hazard_on_the_commanded_arc_stops_and_leaves_turns_clear() -> None:
    h = harness()
    advice = judge_map(h, rock_map(1.1))
    assert advice.stop and advice.stop_source == "stereo"
    assert not advice.turn_clear, "the rock lies within the disc a point turn sweeps"
    straight = advice.arcs.index(0.0)
    assert advice.arc_free_m[straight] == pytest.approx(0.2, abs=0.11)
    assert isinstance(h.last("nav_map"), NavigationMap)
    assert h.last("scene").entities[0].cubes


def test_a_rock_further_ahead_leaves_the_sharp_turns_clear_and_no_stop() -> None:
    h = harness()
    advice = judge_map(h, rock_map(2.5))
    assert not advice.stop and advice.hazard_ahead and advice.turn_clear
    assert h.telemetry("commanded_free_m")[-1] == pytest.approx(2.4 - 0.8, abs=0.11)
    assert 0.0 not in advice.clear_arcs
    assert 0.5 in advice.clear_arcs and -0.5 in advice.clear_arcs


def test_a_rock_in_the_planning_margin_blocks_the_fan_but_does_not_stop_the_commanded_arc() -> None:
    h = harness()
    advice = judge_map(h, rock_map(1.0, width_m=0.1, left_m=0.9), left_m=0.05)
    straight = advice.arcs.index(0.0)
    assert advice.arc_free_m[straight] < 1.0, "the planning swath (0.8 m) reaches the rock at 0.85 m"
    assert h.telemetry("commanded_free_m")[-1] == pytest.approx(3.0), "the wheels (0.7 m) pass it"
    assert not advice.stop


NOT_FORWARD = [LocomotionCommand(mode="stop"), LocomotionCommand(mode="point_turn", turn_rate_rad_s=0.2),
               LocomotionCommand(mode="drive", speed_m_s=-0.1)]


@pytest.mark.parametrize("cmd", NOT_FORWARD, ids=["stop", "point_turn", "reverse"])
def test_no_forward_drive_commanded_leaves_no_arc_to_judge(cmd: LocomotionCommand) -> None:
    h = harness()
    advice = judge_map(h, rock_map(1.1), cmd=cmd)
    assert h.telemetry("commanded_free_m")[-1] == math.inf
    assert not advice.stop
    assert advice.arc_free_m[advice.arcs.index(0.0)] < 0.5, "the fan is still judged for guidance"


def test_a_steep_slope_blocks_the_arcs_but_not_a_turn_in_place() -> None:
    advice = judge_map(harness(), slope_map(), cmd=None)
    assert not advice.clear_arcs and advice.turn_clear


def test_optical_flow_only_navigation_ignores_stereo_maps() -> None:
    h = harness()
    h.send("mode", ModeChange(mode="safeguarded", navigation="of_only"))
    h.send("pose", PoseInFrame(pose=Pose(position=Vector3(0.0, 0.0, 0.0))))
    h.send("cmd", DRIVE)
    h.send("hazards", rock_map(1.3))
    h.step()
    advice = h.last("avoidance")
    assert not advice.stop and not advice.arcs and not advice.map_fresh


# -- StereoHazards -------------------------------------------------------------------------------------

CAMERA = Pinhole(256, 256, 65.0)
MOUNT = CameraMount(height_m=2.0, pitch_down_rad=math.radians(25.0), y_m=0.075)


def image(data: np.ndarray, index: int) -> Image:
    return Image(width=data.shape[1], height=data.shape[0], data=data, frame_index=index, camera="navcam_left")


def calibration(side: str) -> CameraCalibration:
    fx = CAMERA.fx
    tx = -fx * 0.15 if side == "right" else 0.0
    return CameraCalibration(width=256, height=256, K=[fx, 0.0, CAMERA.cx, 0.0, fx, CAMERA.cy, 0.0, 0.0, 1.0],
                             P=[fx, 0.0, CAMERA.cx, tx, 0.0, fx, CAMERA.cy, 0.0, 0.0, 0.0, 1.0, 0.0])


@pytest.fixture(scope="module")
def box_pair() -> tuple[np.ndarray, np.ndarray]:
    left, right, _ = stereo_pair(CAMERA, MOUNT, 0.15, boxes=(Box(3.0, 3.6, -0.3, 0.3, 0.4),))
    return left, right


def test_stereo_hazards_finds_the_box(box_pair: tuple[np.ndarray, np.ndarray]) -> None:
    h = ComponentHarness(StereoHazards, rate_hz=10, name="stereo_hazards")
    h.send("left_calibration", calibration("left"))
    h.send("right_calibration", calibration("right"))
    h.send("left", image(box_pair[0], 1))
    h.send("right", image(box_pair[1], 1))
    h.step()
    hazard: HazardMap = h.last("hazards")
    xs = hazard.origin_x_m + (np.arange(hazard.goodness.shape[0]) + 0.5) * hazard.resolution_m
    ys = hazard.origin_y_m + (np.arange(hazard.goodness.shape[1]) + 0.5) * hazard.resolution_m
    xx, yy = np.meshgrid(xs, ys, indexing="ij")
    on_box = (xx > 3.0) & (xx < 3.6) & (np.abs(yy) < 0.3) & np.isfinite(hazard.goodness)
    assert on_box.sum() >= 3 and np.mean(hazard.goodness[on_box] <= 0.15) > 0.6
    near_clear = (xx < 2.6) & (np.abs(yy) < 1.0) & np.isfinite(hazard.goodness)
    assert near_clear.sum() > 20 and np.mean(hazard.goodness[near_clear] > 0.5) > 0.9
    assert h.telemetry("pairs") == [1]
    h.step()
    assert len(h.outputs("hazards")) == 1, "the same pair is not judged twice"


def test_stereo_hazards_needs_both_frames_of_one_capture(box_pair: tuple[np.ndarray, np.ndarray]) -> None:
    h = ComponentHarness(StereoHazards, rate_hz=10, name="stereo_hazards")
    h.send("left", image(box_pair[0], 1))
    h.step()
    h.send("right", image(box_pair[1], 2))
    h.step()
    assert h.outputs("hazards") == []
    h.send("left", image(box_pair[0], 2))
    h.step()
    assert len(h.outputs("hazards")) == 1, "without calibrations the fov and baseline parameters are used"
