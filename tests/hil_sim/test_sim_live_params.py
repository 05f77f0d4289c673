"""Live parameters of the simulator: a SET_PARAM that answers OK acts from the next step (rates, exposure,
time limit, slip noise, the motor watchdog); the world-building ones are restart-only and refused."""

from __future__ import annotations

from typing import Any

import pytest

from fsw.msgs.vehicle import LocomotionCommand
from fsw.params import restart_only_fields
from fsw.testing import ComponentHarness
from hil_sim.simulator import SimParams, Simulator

RATE_HZ = 100


def sim(**params: Any) -> ComponentHarness:
    return ComponentHarness(Simulator, params={"scenario": "flat", "navcam_rate_hz": 0.0, **params},
                            rate_hz=RATE_HZ, name="sim")


def set_param(h: ComponentHarness, name: str, value: Any) -> Any:
    return h.command("fsw.SET_PARAM", component="sim", name=name, value=value)


def test_truth_rate_changes_from_the_next_step():
    h = sim()
    h.run_for(1.0)
    assert set_param(h, "truth_rate_hz", 5.0).status == "OK"
    before = len(h.outputs("truth_pose"))
    h.run_for(2.0)
    assert len(h.outputs("truth_pose")) - before == pytest.approx(10, abs=1)


def test_a_time_limit_set_at_run_time_ends_the_mission():
    h = sim()
    h.run_for(1.0)
    assert set_param(h, "time_limit_s", 2.0).status == "OK"
    h.run_for(3.0)
    assert h.last("mission").outcome == "time_limit"


def test_exposure_reaches_the_camera_from_the_next_frame():
    h = sim(navcam_rate_hz=10.0, navcam_width=32, navcam_height=32)
    h.run_for(0.5)
    assert h.last("navcam_left").exposure_s == pytest.approx(0.005)
    assert set_param(h, "exposure", 2.0).status == "OK"
    h.run_for(0.3)
    assert h.last("navcam_left").exposure_s == pytest.approx(0.010)


def test_slip_noise_and_the_watchdog_timeout_reach_the_rover():
    h = sim()
    h.step(2)
    assert set_param(h, "slip_noise", False).status == "OK"
    assert set_param(h, "motor_command_timeout_s", 0.3).status == "OK"
    rover = h.component.rover  # type: ignore[attr-defined]
    assert rover.slip_noise is False and rover.limits.command_timeout_s == 0.3
    h.send("cmd", LocomotionCommand(mode="drive", speed_m_s=0.1))
    h.run_for(0.5)
    assert rover.watchdog_tripped


@pytest.mark.parametrize(("name", "value"), [("scenario", "slope"), ("run_seed", 3), ("navcam_width", 512),
                                             ("image_noise", False), ("camera_latency_s", 0.2)])
def test_world_building_parameters_are_restart_only(name, value):
    h = sim()
    h.step()
    response = set_param(h, name, value)
    assert response.status == "VALIDATION_ERROR" and "restart-only" in response.message
    assert getattr(h.component.params, name) != value


def test_which_parameters_are_restart_only():
    assert restart_only_fields(SimParams) == {
        "scenario", "run_seed", "navcam_rate_hz", "navcam_width", "navcam_height", "loccam_rate_hz",
        "loccam_width", "loccam_height", "image_noise", "imu_noise", "scene_min_rock_height_m", "camera_latency_s"}
