"""TargetTracking component: projection of the designated target, and tracking along rendered approaches.

Frames come from `hil_sim.render` over a small terrain with a bright target rock; NavState messages carry
the true poses, so the projection is exact and what is tested is the tracking and the bookkeeping around
it (designation, motion prior, re-acquisition, range and bearing).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from components.tracker.component import (
    Intrinsics,
    Mounting,
    PoseHistory,
    RoverPose,
    Target,
    TargetTracking,
    TargetTrackingParams,
    project_points,
    project_target,
    visual_range_bearing,
)
from fsw.msgs.foxglove import Time
from fsw.msgs.nav import NavState, TargetTrack
from fsw.msgs.sensors import CameraCalibration, Image
from fsw.params import ParameterError, load_params
from fsw.testing import ComponentHarness
from hil_sim.camera import navcam_rig, project, rotation_world_from_body
from hil_sim.render import sun_direction
from hil_sim.sensors import StereoCamera
from hil_sim.terrain import Terrain, TerrainConfig

TARGET_X, TARGET_Y = 10.0, 0.5
DIAMETER, HEIGHT = 0.5, 0.25
RATE_HZ = 10
TICKS_PER_FRAME = 5  # frames at 2 Hz

RIG = navcam_rig(256, 256)


def calibration() -> CameraCalibration:
    return StereoCamera(RIG, sun_direction=sun_direction(120.0, 35.0)).calibration("left", 0)


INTRINSICS = Intrinsics.from_calibration(calibration())
MOUNTING = Mounting.from_params(TargetTrackingParams())


@dataclass(frozen=True)
class Shot:
    """One NavCam left frame and the true rover pose it was taken from."""

    x: float
    y: float
    z: float
    yaw: float
    image: np.ndarray

    @property
    def true_range(self) -> float:
        return math.hypot(TARGET_X - self.x, TARGET_Y - self.y)

    @property
    def true_bearing(self) -> float:
        return math.remainder(math.atan2(TARGET_Y - self.y, TARGET_X - self.x) - self.yaw, 2.0 * math.pi)


class World:
    """A 24 m x 16 m terrain with the target rock, rendered through the simulator's NavCam."""

    def __init__(self) -> None:
        config = TerrainConfig(seed=41, size_x_m=24.0, size_y_m=16.0, center_x_m=6.0, resolution_m=0.05,
                               relief_amplitude_m=0.15, rock_abundance_k=0.03, detail_size_px=512)
        self.terrain = Terrain(config)
        self.terrain.clear_area(0.0, 0.0, 2.0)
        self.terrain.clear_area(TARGET_X, TARGET_Y, 1.0)
        self.terrain.add_rock(TARGET_X, TARGET_Y, DIAMETER, HEIGHT, albedo=0.6)
        self.ground_z = float(self.terrain.height_at(TARGET_X, TARGET_Y)) - HEIGHT
        self.camera = StereoCamera(RIG, sun_direction=sun_direction(120.0, 35.0), rng=np.random.default_rng(3))

    def shoot(self, x: float, y: float, yaw: float) -> Shot:
        z = float(self.terrain.height_at(x, y))
        frame = self.camera.capture(self.terrain, rotation_world_from_body(yaw), np.array([x, y, z]))
        return Shot(x, y, z, yaw, frame.left)

    def params(self, **extra: object) -> dict[str, object]:
        """The operator's designation: the rock's position and size, and the ground height under it."""
        return {"target_xy": [TARGET_X, TARGET_Y], "target_diameter_m": DIAMETER, "target_height_m": HEIGHT,
                "target_ground_z_m": self.ground_z, **extra}


def quaternion_zyx(yaw: float, pitch: float, roll: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of Rz(yaw) Ry(pitch) Rx(roll), the simulator's body attitude."""
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    return (sr * cp * cy - cr * sp * sy, cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy,
            cr * cp * cy + sr * sp * sy)


def facing_target(x: float, y: float) -> float:
    return math.atan2(TARGET_Y - y, TARGET_X - x)


@pytest.fixture(scope="module")
def world() -> World:
    return World()


def approach_shots(world: World, count: int, noise_seed: int) -> list[Shot]:
    """The first `count` frames of a drive from 10 m to 2 m from the target in 0.25 m steps, weaving a
    little and with heading jitter, with the camera's sensor noise seeded by `noise_seed`."""
    world.camera.rng = np.random.default_rng(noise_seed)
    shots = []
    for k, x in enumerate(np.linspace(0.0, 8.0, 33)[:count]):
        y = 0.1 * math.sin(0.7 * k)
        shots.append(world.shoot(float(x), y, facing_target(float(x), y) + 0.08 * math.sin(1.3 * k)))
    return shots


@pytest.fixture(scope="module")
def approach(world: World) -> list[Shot]:
    return approach_shots(world, 33, noise_seed=3)


def nav_state(shot: Shot, stamp_ns: int) -> NavState:
    q = (0.0, 0.0, math.sin(shot.yaw / 2.0), math.cos(shot.yaw / 2.0))
    return NavState(timestamp=Time.from_ns(stamp_ns), position=(shot.x, shot.y, shot.z), velocity=(0.0, 0.0, 0.0),
                    orientation=q, dim=0, covariance=[], position_cov_xy=(0.0, 0.0, 0.0, 0.0))


def image_message(data: np.ndarray, stamp_ns: int, index: int) -> Image:
    return Image(timestamp=Time.from_ns(stamp_ns), frame_id="navcam_left", camera="navcam_left",
                 width=data.shape[1], height=data.shape[0], data=data, frame_index=index)


def make_harness(params: dict[str, object]) -> ComponentHarness:
    harness = ComponentHarness(TargetTracking, params=params, rate_hz=RATE_HZ)
    harness.send("calibration", calibration())
    return harness


def feed(harness: ComponentHarness, shots: list[Shot], *, with_pose: bool = True) -> list[TargetTrack]:
    """Send each shot's pose and frame and run a frame interval; the TargetTracks published meanwhile."""
    before = len(harness.outputs("target"))
    for index, shot in enumerate(shots):
        now = harness.scheduler.tick * harness.scheduler.base_period_ns
        if with_pose:
            harness.send("nav_state", nav_state(shot, now))
        harness.send("image", image_message(shot.image, now, index))
        harness.step(TICKS_PER_FRAME)
    tracks: list[TargetTrack] = harness.outputs("target")[before:]
    return tracks


def track_each(harness: ComponentHarness, shots: list[Shot], *, with_pose: bool = True) -> list[TargetTrack]:
    """`feed`, checking that every frame gave exactly one TargetTrack."""
    tracks = feed(harness, shots, with_pose=with_pose)
    assert len(tracks) == len(shots)
    return tracks


def hide_target(shot: Shot, grow: float = 1.8) -> Shot:
    """The shot with the target's true box (grown) covered by the ground just below it in the same frame."""
    pose = RoverPose(np.array([shot.x, shot.y, shot.z]), rotation_world_from_body(shot.yaw))
    target = Target(TARGET_X, TARGET_Y, DIAMETER, HEIGHT)
    projection = project_target(target, pose, MOUNTING, INTRINSICS, grow, 1.0)
    assert projection is not None
    x, y, w, h = projection.box
    x0, y0, x1, y1 = math.floor(x), math.floor(y), math.ceil(x + w), math.ceil(y + h)
    covered = shot.image.copy()
    below = 2 * (y1 - y0)
    covered[y0:y1, x0:x1] = shot.image[y0 + below:y1 + below, x0:x1]
    return Shot(shot.x, shot.y, shot.z, shot.yaw, covered)


# -- pure functions ------------------------------------------------------------------------------------


@settings(max_examples=60, deadline=None)
@given(yaw=st.floats(-math.pi, math.pi), pitch=st.floats(-0.2, 0.2), roll=st.floats(-0.2, 0.2),
       forward=st.floats(2.0, 30.0), left=st.floats(-1.0, 1.0), up=st.floats(-0.5, 0.5),
       position=st.tuples(st.floats(-50, 50), st.floats(-50, 50), st.floats(-5, 5)))
def test_world_point_projects_where_the_simulator_camera_model_says(
        yaw: float, pitch: float, roll: float, forward: float, left: float, up: float,
        position: tuple[float, float, float]) -> None:
    R = rotation_world_from_body(yaw, pitch, roll)
    body = np.array(position)
    camera_pose = RIG.left_pose(R, body)
    point = camera_pose.world_from_cam(np.array([left * forward * 0.5, up * forward * 0.5, forward]))
    expected_u, expected_v, expected_z = project(point, RIG.intrinsics, camera_pose)
    q = quaternion_zyx(yaw, pitch, roll)
    history = PoseHistory()
    history.add(0, position, q)
    rover = history.at(0, 0)
    assert rover is not None
    u, v, z = project_points(point, rover, MOUNTING, INTRINSICS)[0]
    assert u == pytest.approx(float(expected_u), abs=1e-6)
    assert v == pytest.approx(float(expected_v), abs=1e-6)
    assert z == pytest.approx(float(expected_z), abs=1e-9)


def test_point_behind_the_camera_does_not_project() -> None:
    rover = RoverPose(np.zeros(3), rotation_world_from_body(0.0))
    u, v, z = project_points(np.array([-5.0, 0.0, 0.0]), rover, MOUNTING, INTRINSICS)[0]
    assert z < 0 and math.isnan(u) and math.isnan(v)
    assert project_target(Target(-5.0, 0.0, 0.5, 0.25), rover, MOUNTING, INTRINSICS, 1.3, 16.0) is None


@settings(max_examples=60, deadline=None)
@given(distance=st.floats(2.0, 15.0), side=st.floats(-0.5, 0.5), yaw=st.floats(-math.pi, math.pi),
       diameter=st.floats(0.2, 1.5), margin=st.floats(1.0, 2.0))
def test_box_width_gives_back_the_range_and_bearing_of_the_designation_box(
        distance: float, side: float, yaw: float, diameter: float, margin: float) -> None:
    rover = RoverPose(np.array([3.0, -2.0, 0.4]), rotation_world_from_body(yaw))
    bearing = side * 0.5
    target = Target(3.0 + distance * math.cos(yaw + bearing), -2.0 + distance * math.sin(yaw + bearing),
                    diameter, 0.5 * diameter)
    projection = project_target(target, rover, MOUNTING, INTRINSICS, margin, 16.0)
    assert projection is not None
    width_m = projection.box[2] * projection.depth_m / INTRINSICS.fx
    seen_range, seen_bearing = visual_range_bearing(projection.box, width_m, INTRINSICS, MOUNTING, rover)
    assert projection.range_m == pytest.approx(distance, rel=1e-9)
    assert projection.bearing_rad == pytest.approx(bearing, abs=1e-9)
    assert seen_range == pytest.approx(distance, rel=1e-9)
    assert seen_bearing == pytest.approx(bearing, abs=1e-9)
    assert projection.box[2] == pytest.approx(max(16.0, margin * INTRINSICS.fx * diameter / projection.depth_m))


def test_undesignated_ground_height_is_the_rovers() -> None:
    rover = RoverPose(np.array([1.0, 2.0, -0.3]), rotation_world_from_body(0.4))
    assert np.allclose(Target(5.0, 6.0, 0.5, 0.2).centre(rover), [5.0, 6.0, -0.2])
    assert np.allclose(Target(5.0, 6.0, 0.5, 0.2, ground_z_m=0.5).centre(rover), [5.0, 6.0, 0.6])


def test_pose_history_interpolates_and_refuses_stale_stamps() -> None:
    history = PoseHistory()
    half = math.radians(45.0)
    history.add(1_000, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0))
    history.add(2_000, (2.0, 4.0, 0.0), (0.0, 0.0, math.sin(half), math.cos(half)))
    middle = history.at(1_500, 500)
    assert middle is not None
    assert np.allclose(middle.position, [1.0, 2.0, 0.0])
    assert middle.yaw == pytest.approx(math.radians(45.0))
    assert history.at(1_500, 499) is None
    assert history.at(5_000, 100) is None
    assert history.at(2_050, 100) is not None


def test_bad_params_are_refused() -> None:
    with pytest.raises(ParameterError, match=r"tracker\.no_such_setting"):
        load_params("tracker", TargetTrackingParams, {"tracker": {"no_such_setting": 1}})
    with pytest.raises(ParameterError, match="target_diameter_m"):
        load_params("tracker", TargetTrackingParams, {"target_diameter_m": -1.0})
    with pytest.raises(ParameterError, match=r"parameter 'target_xy': must be finite, got \(nan, 0\.0\)$"):
        load_params("tracker", TargetTrackingParams, {"target_xy": [float("nan"), 0.0]})
    with pytest.raises(ParameterError, match=r"parameter 'target_ground_z_m': must be finite, got inf$"):
        load_params("tracker", TargetTrackingParams, {"target_ground_z_m": float("inf")})
    params = load_params("tracker", TargetTrackingParams, {"tracker": {"max_occluded_frames": 4.0}})
    assert params.tracker["max_occluded_frames"] == 4.0


# -- the component on rendered approaches ----------------------------------------------------------------


def test_approach_is_tracked_in_every_frame_and_ranged_within_10_percent(world: World,
                                                                           approach: list[Shot]) -> None:
    harness = make_harness(world.params())
    tracks = track_each(harness, approach)
    assert [t.state for t in tracks] == ["TRACKING"] * len(approach)
    assert all(t.ok for t in tracks)
    acquired = harness.events("target_acquired")
    assert len(acquired) == 1 and acquired[0].header.stamp_ns <= TICKS_PER_FRAME * harness.scheduler.base_period_ns
    assert not harness.events("target_lost")
    for shot, track in zip(approach[-4:], tracks[-4:], strict=True):
        assert track.range_m == pytest.approx(shot.true_range, rel=0.10)
        assert track.bearing_rad == pytest.approx(shot.true_bearing, abs=0.05)
    widths = [t.bbox[2] for t in tracks]
    errors = harness.telemetry("centre_error_px")
    assert len(errors) == len(approach)
    assert max(e / w for e, w in zip(errors, widths, strict=True)) < 0.25
    assert harness.telemetry("state")[-1] == "TRACKING"


def test_box_width_alone_ranges_the_target_roughly(world: World, approach: list[Shot]) -> None:
    """Without the pose-based range, the box's growth still tracks the approach (within 15% at 2 m:
    ground at other depths inside the box biases the zoom the tracker measures)."""
    harness = make_harness(world.params(visual_range_weight=1.0))
    tracks = track_each(harness, approach)
    assert all(t.ok for t in tracks)
    for shot, track in zip(approach[-4:], tracks[-4:], strict=True):
        assert track.range_m == pytest.approx(shot.true_range, rel=0.15)


@pytest.mark.parametrize("noise_seed", [3, 2, 11])
def test_occluded_target_is_predicted_then_reacquired(world: World, noise_seed: int) -> None:
    """Three frames hidden at 7.5-7 m; in view again, the target is found at once (under several noise
    draws: the tracker's own re-detection against its older template alone missed in about one in five)."""
    hidden = range(10, 13)
    shots = [hide_target(s) if k in hidden else s for k, s in enumerate(approach_shots(world, 18, noise_seed))]
    harness = make_harness(world.params())
    tracks = track_each(harness, shots)
    assert [t.state for t in tracks[:10]] == ["TRACKING"] * 10
    assert {t.state for t in tracks[10:13]} <= {"OCCLUDED", "LOST"}
    assert not any(t.ok for t in tracks[10:13])
    assert tracks[10].state == "OCCLUDED"
    assert [t.state for t in tracks[13:]] == ["TRACKING"] * 5
    assert harness.events("target_occluded")
    assert harness.events("target_reacquired")
    last = shots[-1]
    assert tracks[-1].range_m == pytest.approx(last.true_range, rel=0.10)


@pytest.fixture(scope="module")
def look_away(world: World) -> list[Shot]:
    """6 m out the rover turns until the target leaves the image, drives 1.5 m on, and turns back."""
    x0 = 4.0
    legs = [(x0, 0.0), (x0, 0.2), (x0, 0.4), (x0, 0.7), (x0, 0.9)]
    legs += [(x0 + d, 0.9) for d in (0.25, 0.5, 0.75, 1.0, 1.25, 1.5)]
    legs += [(x0 + 1.5, turn) for turn in (0.7, 0.4, 0.2, 0.0, 0.0)]
    return [world.shoot(x, 0.0, facing_target(x, 0.0) + turn) for x, turn in legs]


@pytest.mark.parametrize("tracker_searches", [True, False], ids=["tracker-search", "appearance-only"])
def test_target_out_of_view_is_lost_then_reacquired_when_back_in_view(world: World, look_away: list[Shot],
                                                                      tracker_searches: bool) -> None:
    """Either the tracker's own whole-frame search or the component's search of the remembered look,
    rescaled by the depth ratio, near the projection finds the target again (the second alone when the
    tracker's search is off)."""
    harness = make_harness(world.params(tracker={"search_whole_frame_when_lost": tracker_searches}))
    tracks = track_each(harness, look_away)
    states = [t.state for t in tracks]
    assert states[:3] == ["TRACKING"] * 3
    assert states[3:12] == ["LOST"] * 9
    lost = harness.events("target_lost")
    assert len(lost) == 1 and lost[0].args["cause"] == "predicted out of view"
    assert states[-3:] == ["TRACKING"] * 3
    reacquired = harness.events("target_reacquired")
    assert len(reacquired) == 1
    if not tracker_searches:
        assert reacquired[0].args["method"] == "appearance"
    errors = harness.telemetry("centre_error_px")
    assert len(errors) == len(look_away) - states.count("LOST")
    for shot, track, error in zip(look_away[-3:], tracks[-3:], errors[-3:], strict=True):
        assert track.range_m == pytest.approx(shot.true_range, rel=0.10)
        assert error < 0.25 * track.bbox[2]


def test_without_a_pose_nothing_is_designated(world: World, approach: list[Shot]) -> None:
    harness = make_harness(world.params())
    tracks = track_each(harness, approach[:2], with_pose=False)
    assert [t.state for t in tracks] == ["LOST", "LOST"]
    assert all(not t.ok and math.isinf(t.range_m) for t in tracks)
    assert not harness.events("target_acquired")


def test_designate_command_starts_a_track(world: World, approach: list[Shot]) -> None:
    harness = make_harness({"target_ground_z_m": world.ground_z})
    assert feed(harness, approach[:1]) == []
    response = harness.command("DESIGNATE", x=TARGET_X, y=TARGET_Y, diameter_m=DIAMETER, height_m=HEIGHT,
                               ground_z_m=world.ground_z)
    assert response.status == "OK", response
    tracks = track_each(harness, approach[1:3])
    assert [t.state for t in tracks] == ["TRACKING", "TRACKING"]
    assert len(harness.events("target_acquired")) == 1


def test_unusable_frames_are_skipped_with_an_event(world: World, approach: list[Shot]) -> None:
    harness = ComponentHarness(TargetTracking, params=world.params(), rate_hz=RATE_HZ)
    harness.send("image", image_message(approach[0].image, 0, 0))
    harness.step()
    assert harness.events("tracker_no_calibration")
    harness.send("calibration", calibration())
    harness.send("image", image_message(np.full((256, 256), 90, dtype=np.uint8), 0, 1))
    harness.send("image", image_message(approach[0].image[:128], 0, 2))
    harness.step()
    problems = [e.args["problem"] for e in harness.events("tracker_bad_image")]
    assert any("blank" in p for p in problems) and any("does not match" in p for p in problems)
    assert not harness.outputs("target")
