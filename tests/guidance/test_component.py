"""Guidance through the harness, in a small kinematic closed loop (tests/guidance/conftest.py)."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from components.guidance.component import Guidance
from components.modes.messages import ModeFunctions
from components.safeguard.messages import Avoidance, NavigationMap
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.foxglove import SceneUpdate
from fsw.msgs.mission import ModeChange, StopCommanded
from fsw.msgs.nav import TargetTrack
from fsw.params import ParameterError
from fsw.testing import ComponentHarness

ROUTE: dict[str, Any] = {"start": [0.0, 0.0, 0.0], "waypoints": [[4.0, 1.5], [8.0, -1.0]], "goal": [11.0, 0.0, 0.3]}
FAN = [-0.5, -0.25, 0.0, 0.25, 0.5]


def guidance(**params: Any) -> ComponentHarness:
    return ComponentHarness(Guidance, params={**ROUTE, **params}, rate_hz=10, name="guidance")


def test_reaches_the_goal_along_the_waypoints(unicycle: Any, close_loop: Any) -> None:
    h = guidance()
    close_loop(h, unicycle, 110.0)
    assert h.telemetry("state")[-1] == "goal_reached"
    assert math.hypot(unicycle.x - 11.0, unicycle.y) <= 0.3
    assert max(h.telemetry("cross_track_m")) < 0.8
    assert h.telemetry("distance_to_goal_m")[-1] <= 0.3
    assert h.telemetry("tilt_deg")[-1] == 0.0
    assert len(h.telemetry("heading_error_deg")) > 100
    stops = h.outputs("stops")
    assert len(stops) == 1 and isinstance(stops[0], StopCommanded) and "goal reached" in stops[0].reason
    assert stops[0].kind == "goal_reached"
    assert h.last("cmd").mode == "stop"
    path: SceneUpdate = h.outputs("path")[0]
    assert len(path.entities[0].lines[0].points) == 4


@pytest.mark.parametrize("fraction", [0.5, 1.0])
def test_arrival_drives_into_the_tolerance_until_its_fraction(unicycle: Any, close_loop: Any, fraction: float) -> None:
    """With a 1 m tolerance the rover stops on entering it (fraction 1) or drives on to half of it."""
    h = guidance(goal=[11.0, 0.0, 1.0], goal_arrival_fraction=fraction)
    close_loop(h, unicycle, 110.0)
    assert h.telemetry("state")[-1] == "goal_reached"
    final = math.hypot(unicycle.x - 11.0, unicycle.y)
    assert final <= fraction * 1.0 + 0.05
    if fraction == 1.0:
        assert final > 0.8


def test_fdir_stop_is_obeyed_in_the_same_step_and_held_until_cleared(unicycle: Any, close_loop: Any) -> None:
    h = guidance()
    close_loop(h, unicycle, 3.0)
    assert h.last("cmd").mode == "drive"
    h.send("fdir", FdirResponse(response="stop", stop_requested=True, fault_kind="excessive_tilt"))
    close_loop(h, unicycle, 0.1)
    assert h.last("cmd").mode == "stop"
    assert h.telemetry("state")[-1] == "fdir_stop"
    x = unicycle.x
    close_loop(h, unicycle, 2.0)
    assert unicycle.x == x
    h.send("fdir", FdirResponse(response="none", stop_requested=False))
    close_loop(h, unicycle, 0.1)
    assert h.last("cmd").mode == "drive"


def test_no_pose_no_motion() -> None:
    h = guidance()
    h.step(3)
    assert {c.mode for c in h.outputs("cmd")} == {"stop"}
    assert h.telemetry("state")[-1] == "waiting_pose"


def test_direct_control_latches_a_safeguard_stop_until_resume(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="direct_control")
    close_loop(h, unicycle, 2.0)
    h.send("avoidance", Avoidance(stop=True, stop_source="stereo", reason="rock"))
    close_loop(h, unicycle, 0.1)
    assert h.last("cmd").mode == "stop"
    h.send("avoidance", Avoidance(stop=False))
    close_loop(h, unicycle, 3.0)
    assert h.last("cmd").mode == "stop" and h.telemetry("state")[-1] == "hazard_stop"
    assert h.command("RESUME").status == "OK"
    close_loop(h, unicycle, 0.2)
    assert h.last("cmd").mode == "drive"


def test_safeguarded_drives_the_clear_arc_nearest_the_path(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="safeguarded", waypoints=[], goal=[20.0, 0.0, 0.3])
    blocked_ahead = Avoidance(arcs=FAN, arc_free_m=[3.0, 3.0, 0.6, 0.9, 3.0], clear_arcs=[-0.5, -0.25, 0.5],
                              steer_bias=0.0)
    close_loop(h, unicycle, 1.0, each_step=lambda hh, _: hh.send("avoidance", blocked_ahead))
    cmd = h.last("cmd")
    assert cmd.mode == "drive" and cmd.curvature_1_m == -0.5, "-0.25 is clear but borders the blocked arcs"
    assert h.telemetry("state")[-1] == "avoiding"


def test_safeguarded_stops_then_evades_when_flow_says_contact(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="safeguarded", waypoints=[], goal=[20.0, 0.0, 0.3], hazard_hold_s=0.5)
    close_loop(h, unicycle, 1.0)
    h.send("avoidance", Avoidance(stop=True, stop_source="flow", reason="time to contact 2.0 s", steer_bias=-0.6))
    close_loop(h, unicycle, 0.1)
    assert h.last("cmd").mode == "stop" and h.telemetry("state")[-1] == "hazard_stop"
    calm = Avoidance(steer_bias=-0.6)
    close_loop(h, unicycle, 0.6, each_step=lambda hh, _: hh.send("avoidance", calm))
    cmd = h.last("cmd")
    assert cmd.mode == "point_turn" and cmd.turn_rate_rad_s < 0, "turns away to the right as the bias says"
    close_loop(h, unicycle, 8.0, each_step=lambda hh, _: hh.send("avoidance", calm))
    assert math.degrees(abs(unicycle.yaw)) > 20.0
    assert "evading" in h.telemetry("state")


def test_no_clear_arc_at_all_stops_the_rover(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="safeguarded", waypoints=[], goal=[20.0, 0.0, 0.3])
    walled = Avoidance(arcs=FAN, arc_free_m=[0.5] * 5)
    close_loop(h, unicycle, 0.3, each_step=lambda hh, _: hh.send("avoidance", walled))
    assert h.last("cmd").mode == "stop" and h.telemetry("state")[-1] == "hazard_stop"
    assert h.outputs("stops")


def test_science_target_reaching_stops_at_stop_range(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="science_target_reaching", waypoints=[], goal=None, target=[6.0, 0.5])

    def track(hh: ComponentHarness, rover: Any) -> None:
        dx, dy = 6.0 - rover.x, 0.5 - rover.y
        bearing = math.atan2(dy, dx) - rover.yaw
        hh.send("target", TargetTrack(ok=True, state="tracking", bbox=(0, 0, 10, 10), range_m=math.hypot(dx, dy),
                                      bearing_rad=bearing))

    close_loop(h, unicycle, 60.0, each_step=track)
    assert h.telemetry("state")[-1] == "target_reached"
    distance = math.hypot(6.0 - unicycle.x, 0.5 - unicycle.y)
    assert 1.6 < distance <= 1.8
    assert h.telemetry("target_range_m")[-1] == pytest.approx(distance, abs=0.05)


def nav_map_with_rock() -> NavigationMap:
    pct = np.full((150, 150), 100, dtype=np.uint8)
    xs = -5.0 + (np.arange(150) + 0.5) * 0.2
    ys = -15.0 + (np.arange(150) + 0.5) * 0.2
    pct[(np.abs(xs[:, None] - 6.0) < 0.8) & (np.abs(ys[None, :]) < 0.8)] = 0
    return NavigationMap(resolution_m=0.2, origin_x_m=-5.0, origin_y_m=-15.0, goodness_pct=pct)


def test_long_range_traverse_plans_around_a_mapped_rock(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="long_range_traverse", waypoints=[], goal=[12.0, 0.0, 0.5])
    nav_map = nav_map_with_rock()
    closest = math.inf

    def feed(hh: ComponentHarness, rover: Any) -> None:
        nonlocal closest
        hh.send("nav_map", nav_map)
        closest = min(closest, math.hypot(rover.x - 6.0, rover.y))

    close_loop(h, unicycle, 120.0, each_step=feed)
    assert h.telemetry("state")[-1] == "goal_reached"
    assert closest > 0.8 + 0.5, "the rover centre keeps off the rock by more than the rock and half its width"
    assert h.telemetry("replans")[-1] >= 3
    assert h.events("path_planned")


def test_long_range_without_a_map_heads_straight_for_the_goal(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="long_range_traverse", waypoints=[[3.0, 3.0]], goal=[6.0, 0.0, 0.4])
    close_loop(h, unicycle, 120.0)
    assert h.telemetry("state")[-1] == "goal_reached"


def test_mode_and_designation_from_the_mode_manager(unicycle: Any, close_loop: Any) -> None:
    h = guidance(goal=None, waypoints=[])
    h.send("pose", unicycle.pose_message())
    h.step()
    assert h.telemetry("state")[-1] == "idle"
    h.send("mode", ModeChange(mode="safeguarded", previous="direct_control"))
    h.send("functions", ModeFunctions(mode="safeguarded", goal=(3.0, 0.0, 0.3)))
    close_loop(h, unicycle, 40.0)
    assert h.telemetry("state")[-1] == "goal_reached"
    assert h.events("guidance_reset")


def test_bad_parameters_are_refused() -> None:
    with pytest.raises(ValueError, match="mode"):
        guidance(mode="warp_drive")
    with pytest.raises(ParameterError, match="stop_range_m"):
        guidance(stop_range_m=2.5)


def test_safeguarded_detours_round_a_mapped_rock_and_rejoins(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="safeguarded", waypoints=[], goal=[12.0, 0.0, 0.3])
    nav_map = nav_map_with_rock()
    closest = math.inf

    def feed(hh: ComponentHarness, rover: Any) -> None:
        nonlocal closest
        hh.send("nav_map", nav_map)
        closest = min(closest, math.hypot(rover.x - 6.0, rover.y))

    close_loop(h, unicycle, 120.0, each_step=feed)
    assert h.telemetry("state")[-1] == "goal_reached"
    assert closest > 0.8 + 0.5
    assert h.events("detour_planned")
    assert abs(unicycle.y) < 0.3, "back on the operator's trajectory at the goal"


def test_no_point_turn_beside_a_mapped_hazard(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="safeguarded", waypoints=[], goal=[-5.0, 0.0, 0.3])
    cramped = Avoidance(arcs=FAN, arc_free_m=[3.0] * 5, turn_clear=False)
    close_loop(h, unicycle, 0.5, each_step=lambda hh, _: hh.send("avoidance", cramped))
    cmd = h.last("cmd")
    assert cmd.mode == "drive" and abs(cmd.curvature_1_m) == 0.5, "turns on the tightest clear arc instead"


def test_evasion_backs_up_when_there_is_no_room_to_turn(unicycle: Any, close_loop: Any) -> None:
    h = guidance(mode="safeguarded", waypoints=[], goal=[20.0, 0.0, 0.3], hazard_hold_s=0.2)
    walled = Avoidance(arcs=FAN, arc_free_m=[0.2] * 5, turn_clear=False)
    close_loop(h, unicycle, 0.5, each_step=lambda hh, _: hh.send("avoidance", walled))
    assert h.telemetry("state")[-1] == "evading"
    cmd = h.last("cmd")
    assert cmd.mode == "drive" and cmd.speed_m_s < 0
    close_loop(h, unicycle, 8.0, each_step=lambda hh, _: hh.send("avoidance", walled))
    assert unicycle.x < -0.5
    assert h.telemetry("state")[-1] in ("hazard_stop", "blocked", "evading")
