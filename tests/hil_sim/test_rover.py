"""Rover kinematics: attitude from the ground, slip from slope and soil, encoders vs true motion, rock
collisions, stalled motors, limits."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fsw.msgs.vehicle import LocomotionCommand
from hil_sim.rover import (
    DriveLimits,
    Rover,
    SlipModel,
    attitude_from_plane,
    footprint_penetration,
    wheel_kinematics,
)
from hil_sim.terrain import Ramp, Terrain, TerrainConfig

BEDROCK, REGOLITH, SAND = 0, 1, 2


@dataclass
class PlaneTerrain:
    """A tiny terrain: the plane z = gx x + gy y, one soil everywhere, a given rock list."""

    gx: float = 0.0
    gy: float = 0.0
    soil: int = REGOLITH
    rocks: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))
    revision: int = 0

    def height_at(self, x, y):
        return self.gx * np.asarray(x) + self.gy * np.asarray(y)

    def soil_at(self, x, y):
        return np.full(np.shape(x), self.soil, dtype=np.uint8)

    def rock_array(self):
        return self.rocks.copy()


@pytest.fixture(scope="module")
def ramp_terrain() -> Terrain:
    """A real Terrain: flat, no rocks, with a 10 deg planar ramp climbing east over x in [-8, 6]."""
    cfg = TerrainConfig(seed=0, size_x_m=24.0, size_y_m=24.0, resolution_m=0.05, relief_amplitude_m=0.0,
                        ridge_amplitude_m=0.0, rock_abundance_k=0.0, sand_fraction=0.0, bedrock_fraction=0.0,
                        sand_ripple_amplitude_m=0.0, detail_size_px=16,
                        ramps=(Ramp(x_m=-8.0, y_m=0.0, heading_deg=0.0, length_m=14.0, width_m=12.0,
                                    slope_deg=10.0, top_length_m=1.0),))
    return Terrain(cfg)


def drive(rover: Rover, seconds: float, cmd: LocomotionCommand, dt: float = 0.01) -> None:
    for _ in range(round(seconds / dt)):
        rover.command(cmd, rover.state.t)
        rover.step(dt)


FORWARD = LocomotionCommand(mode="drive", speed_m_s=0.2)


@pytest.mark.parametrize(("yaw_deg", "pitch_deg", "roll_deg"),
                         [(0.0, -10.0, 0.0), (180.0, 10.0, 0.0), (90.0, 0.0, -10.0), (-90.0, 0.0, 10.0)])
def test_attitude_on_a_planar_ramp(ramp_terrain, yaw_deg, pitch_deg, roll_deg):
    rover = Rover(ramp_terrain, x=0.0, y=0.0, yaw=math.radians(yaw_deg))
    assert math.degrees(rover.state.pitch) == pytest.approx(pitch_deg, abs=0.05)
    assert math.degrees(rover.state.roll) == pytest.approx(roll_deg, abs=0.05)
    forward, left = rover.rotation()[:, 0], rover.rotation()[:, 1]
    climbs_east = math.sin(math.radians(10.0))
    assert forward[2] == pytest.approx(climbs_east * math.cos(math.radians(yaw_deg)), abs=1e-3)
    assert left[2] == pytest.approx(-climbs_east * math.sin(math.radians(yaw_deg)), abs=1e-3)
    assert rover.state.z == pytest.approx(ramp_terrain.height_at(0.0, 0.0), abs=1e-3)


def test_accelerometer_at_rest_on_the_ramp_sees_tilted_mars_gravity(ramp_terrain):
    rover = Rover(ramp_terrain, x=0.0, y=0.0, yaw=0.0)
    rover.step(0.01)
    f = rover.specific_force_body()
    g = 3.721
    assert f == pytest.approx([g * math.sin(math.radians(10.0)), 0.0, g * math.cos(math.radians(10.0))], abs=1e-3)


@given(st.sampled_from([BEDROCK, REGOLITH, SAND]), st.floats(0.0, 0.6), st.floats(0.0, 0.6))
def test_slip_grows_with_uphill_slope(soil, a, b):
    model = SlipModel()
    low, high = sorted((a, b))
    assert model.longitudinal_slip(soil, low) <= model.longitudinal_slip(soil, high) + 1e-12
    assert -0.5 <= model.longitudinal_slip(soil, low) <= 1.0


@given(st.floats(0.0, 0.6))
def test_sand_slips_more_than_regolith_more_than_bedrock_uphill(slope):
    model = SlipModel()
    assert (model.longitudinal_slip(SAND, slope) >= model.longitudinal_slip(REGOLITH, slope)
            >= model.longitudinal_slip(BEDROCK, slope))


def test_slip_limits_full_on_steep_sand_skid_downhill():
    model = SlipModel()
    assert model.longitudinal_slip(SAND, math.radians(20.0)) == pytest.approx(1.0)
    assert model.longitudinal_slip(SAND, math.radians(30.0)) == 1.0
    assert model.longitudinal_slip(BEDROCK, math.radians(15.0)) < 0.2
    assert model.longitudinal_slip(REGOLITH, math.radians(-15.0)) < 0.0


@pytest.mark.parametrize("soil", [BEDROCK, REGOLITH, SAND])
def test_true_motion_is_wheel_motion_times_one_minus_slip_encoders_follow_the_command(soil):
    grade = math.tan(math.radians(12.0))
    rover = Rover(PlaneTerrain(gx=grade, soil=soil), x=0.0, y=0.0, yaw=0.0, slip_noise=False)
    drive(rover, 20.0, FORWARD)
    expected_slip = SlipModel().longitudinal_slip(soil, math.radians(12.0))
    assert rover.state.slip == pytest.approx(expected_slip, abs=1e-3)
    wheel_distance = float(np.mean(rover.wheel_angles)) * rover.geometry.wheel_radius_m
    commanded = 0.2 * 20.0 - 0.5 * 0.2 * 0.2 / 0.2     # less the ramp-up at 0.2 m/s^2
    assert wheel_distance == pytest.approx(commanded, rel=1e-3)
    assert rover.state.x == pytest.approx(wheel_distance * (1.0 - expected_slip), rel=5e-3)


def test_slip_ordering_in_motion_bedrock_regolith_sand():
    distances = []
    for soil in (BEDROCK, REGOLITH, SAND):
        rover = Rover(PlaneTerrain(gx=math.tan(math.radians(8.0)), soil=soil), slip_noise=False)
        drive(rover, 10.0, FORWARD)
        distances.append(rover.state.x)
    assert distances[0] > distances[1] > distances[2] > 0


def test_steep_sand_stops_the_rover_but_the_wheels_keep_turning():
    rover = Rover(PlaneTerrain(gx=math.tan(math.radians(25.0)), soil=SAND), slip_noise=False)
    drive(rover, 10.0, FORWARD)
    assert rover.state.x == pytest.approx(0.0, abs=1e-9)
    assert rover.state.slip == 1.0
    assert np.all(rover.wheel_rates > 1.0)


def test_side_slope_drifts_downhill():
    rover = Rover(PlaneTerrain(gy=math.tan(math.radians(10.0)), soil=SAND), slip_noise=False)
    assert rover.state.roll > 0          # facing east, north (left) side up
    drive(rover, 10.0, FORWARD)
    assert rover.state.y < -0.1          # drifted south, downhill
    assert rover.state.lateral_m_s < 0


def test_acceleration_limit_ramps_the_wheel_speed():
    rover = Rover(PlaneTerrain(), limits=DriveLimits(max_accel_m_s2=0.1), slip_noise=False)
    drive(rover, 1.0, FORWARD)
    assert rover.state.wheel_speed_m_s == pytest.approx(0.1, abs=1e-9)
    drive(rover, 2.0, FORWARD)
    assert rover.state.wheel_speed_m_s == pytest.approx(0.2)


def test_command_timeout_stops_and_malformed_commands_are_refused():
    rover = Rover(PlaneTerrain(), slip_noise=False)
    assert not rover.command(LocomotionCommand(mode="fly"), 0.0)
    assert not rover.command(LocomotionCommand(mode="drive", speed_m_s=float("nan")), 0.0)
    assert rover.commands_rejected == 2
    rover.command(FORWARD, 0.0)
    for _ in range(300):
        rover.step(0.01)
    assert rover.state.wheel_speed_m_s == 0.0
    assert rover.state.x > 0.05


def test_point_turn_turns_in_place_with_wheels_steered_tangentially():
    rover = Rover(PlaneTerrain(soil=BEDROCK), slip_noise=False)
    drive(rover, 5.0, LocomotionCommand(mode="point_turn", turn_rate_rad_s=0.2))
    assert rover.state.yaw > 0.5
    assert math.hypot(rover.state.x, rover.state.y) < 1e-9
    assert abs(rover.steering[2]) < 1e-9 and abs(rover.steering[0]) > 0.7
    speeds, steering = wheel_kinematics(rover.wheel_xy, 0.0, 0.2, np.zeros(6))
    assert np.all(np.abs(steering) <= math.pi / 2 + 1e-12)
    assert speeds[0] < 0 < speeds[1]     # left wheels back, right wheels forward for a left turn


def test_tall_rock_is_a_collision_and_blocks_motion():
    rocks = np.array([[3.0, 0.0, 0.5, 0.45]])
    rover = Rover(PlaneTerrain(soil=BEDROCK, rocks=rocks), slip_noise=False)
    drive(rover, 30.0, FORWARD)
    assert len(rover.collisions) == 1
    hit = rover.collisions[0]
    assert (hit.rock_x, hit.rock_y, hit.rock_height) == (3.0, 0.0, 0.45)
    front_contact = 3.0 - 0.25 - rover.geometry.footprint_half_extents[0]
    assert rover.state.x == pytest.approx(front_contact, abs=0.01)
    assert rover.state.blocked and rover.state.slip == 1.0
    drive(rover, 5.0, LocomotionCommand(mode="drive", speed_m_s=-0.2))
    assert rover.state.x < front_contact - 0.5       # backing away is allowed
    drive(rover, 20.0, FORWARD)
    assert len(rover.collisions) == 2                # a new contact counts again


def test_climbable_rock_does_not_block():
    rocks = np.array([[3.0, 0.0, 0.4, 0.2]])
    rover = Rover(PlaneTerrain(soil=BEDROCK, rocks=rocks), slip_noise=False)
    drive(rover, 30.0, FORWARD)
    assert rover.collisions == [] and rover.state.x > 5.0


def test_rock_in_a_real_terrain_tilts_the_rover_over_it():
    cfg = TerrainConfig(seed=0, size_x_m=12.0, size_y_m=12.0, relief_amplitude_m=0.0, ridge_amplitude_m=0.0,
                        rock_abundance_k=0.0, sand_fraction=0.0, bedrock_fraction=0.0,
                        sand_ripple_amplitude_m=0.0, detail_size_px=16)
    terrain = Terrain(cfg)
    terrain.add_rock(2.0, 0.6, 0.4, 0.2)           # under the left wheels' track
    rover = Rover(terrain, slip_noise=False)
    rolls = []
    for _ in range(2000):
        rover.command(FORWARD, rover.state.t)
        rover.step(0.01)
        rolls.append(rover.state.roll)
    assert max(rolls) > math.radians(2.0)          # left side lifted while a left wheel was on the rock
    assert rover.collisions == []


def test_footprint_penetration_signs():
    rocks = np.array([[2.0, 0.0, 0.4, 0.5], [0.0, 0.0, 0.2, 0.5]])
    pen = footprint_penetration(rocks, 0.0, 0.0, 0.0, (0.8, 0.7))
    assert pen[0] == pytest.approx(0.2 - 1.2)
    assert pen[1] > 0.7


def test_stalled_motor_drags_slips_more_and_pulls_towards_its_side():
    free = Rover(PlaneTerrain(soil=BEDROCK), slip_noise=False)
    stalled = Rover(PlaneTerrain(soil=BEDROCK), slip_noise=False)
    stalled.set_stalled(0, True)         # front-left
    drive(free, 10.0, FORWARD)
    drive(stalled, 10.0, FORWARD)
    assert stalled.wheel_rates[0] == 0.0 and stalled.wheel_angles[0] == 0.0
    assert stalled.state.slip > free.state.slip + 0.1
    assert stalled.state.yaw > 0.01 and abs(free.state.yaw) < 1e-9
    assert stalled.distance_m < free.distance_m


def test_attitude_from_plane_matches_the_rotation_convention():
    pitch, roll = attitude_from_plane(0.1, -0.2)
    assert pitch == pytest.approx(-math.atan(0.1))
    assert roll == pytest.approx(math.asin(-0.2 / math.sqrt(1.05)))
