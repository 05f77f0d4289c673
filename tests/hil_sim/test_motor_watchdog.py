"""The simulated motor controllers' command watchdog: no locomotion command for longer than the simulator's
`motor_command_timeout_s` and the wheels decelerate to a stop with the steering held, the simulator says so
(event and telemetry), and driving resumes when commands return. A run that commands every cycle never trips."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from fsw.cli import main
from fsw.msgs.vehicle import LocomotionCommand
from fsw.testing import ComponentHarness
from hil_sim.rover import DriveLimits, Rover
from hil_sim.scenario import resolve
from hil_sim.simulator import Simulator

RATE_HZ = 100
ARC = LocomotionCommand(mode="drive", speed_m_s=0.2, curvature_1_m=0.5)


class FlatGround:
    """Level regolith, no rocks."""

    revision = 0

    def height_at(self, x: object, y: object) -> object:
        return np.zeros_like(np.asarray(x, dtype=np.float64))

    def soil_at(self, x: object, y: object) -> object:
        return np.ones_like(np.asarray(x, dtype=np.int64))

    def rock_array(self) -> np.ndarray:
        return np.zeros((0, 4))


def sim_harness(**params: object) -> ComponentHarness:
    return ComponentHarness(Simulator, params={"scenario": "flat", "navcam_rate_hz": 0.0, **params},
                            rate_hz=RATE_HZ, name="sim")


def drive(h: ComponentHarness, seconds: float, cmd: LocomotionCommand = ARC) -> None:
    for _ in range(round(seconds * RATE_HZ)):
        h.send("cmd", cmd)
        h.step()


def rover_of(h: ComponentHarness) -> Rover:
    rover = h.component.rover  # type: ignore[attr-defined]
    assert isinstance(rover, Rover)
    return rover


def test_wheels_stop_within_timeout_plus_deceleration_and_resume_when_commands_return():
    h = sim_harness(motor_command_timeout_s=0.5)
    drive(h, 2.0)
    rover = rover_of(h)
    speed = rover.state.wheel_speed_m_s
    assert speed > 0.15 and not h.events("motor_watchdog_tripped")
    steering = rover.steering.copy()
    limits = rover.limits
    braking_s = max(speed / limits.max_accel_m_s2, abs(rover.state.wheel_yaw_rate_rad_s) / limits.max_yaw_accel_rad_s2)
    h.run_for(0.5 + braking_s + 0.05)
    assert rover.state.wheel_speed_m_s == 0.0 and rover.state.wheel_yaw_rate_rad_s == 0.0
    assert np.allclose(rover.steering, steering, atol=1e-9)          # stopped, wheels not re-steered
    tripped = h.events("motor_watchdog_tripped")
    assert len(tripped) == 1 and "no locomotion command" in tripped[0].message
    assert h.telemetry("motor_watchdog")[-1] is True
    x = rover.state.x
    h.run_for(2.0)
    assert rover.state.x == x                                         # stays stopped
    drive(h, 1.5)
    assert rover.state.wheel_speed_m_s > 0.15 and rover.state.x > x + 0.1
    assert len(h.events("motor_watchdog_cleared")) == 1
    assert h.telemetry("motor_watchdog")[-1] is False


def test_the_watchdog_keeps_the_steering_while_decelerating():
    rover = Rover(FlatGround(), limits=DriveLimits(command_timeout_s=0.3), slip_noise=False)
    t = 0.0
    for _ in range(300):
        rover.command(ARC, t)
        rover.step(0.01)
        t += 0.01
    steering = rover.steering.copy()
    seen = []
    for _ in range(200):
        rover.step(0.01)
        seen.append(rover.steering.copy())
    assert rover.watchdog_tripped and rover.state.wheel_speed_m_s == 0.0
    assert max(float(np.abs(s - steering).max()) for s in seen) < 1e-9


def test_commands_every_cycle_never_trip_and_no_command_yet_is_not_a_trip():
    h = sim_harness()
    h.run_for(3.0)                                                    # nothing ever commanded
    assert not h.events("motor_watchdog_tripped") and not rover_of(h).watchdog_tripped
    for _ in range(30):                                               # guidance's 10 Hz
        h.send("cmd", ARC)
        h.step(RATE_HZ // 10)
    assert not h.events("motor_watchdog_tripped")
    assert rover_of(h).state.wheel_speed_m_s > 0.15


def test_the_timeout_is_a_live_parameter():
    h = sim_harness()
    drive(h, 1.0)
    assert h.command("fsw.SET_PARAM", component="sim", name="motor_command_timeout_s", value=0.2).status == "OK"
    h.run_for(0.35)
    assert rover_of(h).watchdog_tripped and len(h.events("motor_watchdog_tripped")) == 1


@pytest.mark.parametrize("value", [0.0, -1.0, math.inf, math.nan, 11.0])
def test_a_timeout_out_of_range_is_refused(value):
    with pytest.raises(ValueError, match="motor_command_timeout_s"):
        sim_harness(motor_command_timeout_s=value)


@pytest.mark.slow
def test_a_lost_fdir_safe_stops_the_framework_and_the_watchdog_stops_the_wheels(tmp_path: Path):
    """Who watches FDIR, end to end: FDIR crashes for good, the framework inhibits the motion commanders,
    commands stop arriving, and the motor controllers' watchdog stops the rover."""
    text = resolve("default").read_text().split("[[faults]]")[0].replace('name = "default"', 'name = "fdir_lost"')
    text = text.replace('deployment = "sil"', 'deployment = "sil_test"')  # faults need a test deployment
    text += '[[faults]]\nid = "fdir-crash"\nkind = "component_crash"\ntarget = "fdir"\nstart_s = 1.0\n'
    scenario = tmp_path / "fdir_lost.toml"
    scenario.write_text(text)
    out = tmp_path / "run"
    main(["run", "--scenario", str(scenario), "--out", str(out), "--duration", "9", "--no-progress"])
    events: dict[str, float] = {}
    speeds: list[tuple[float, float]] = []
    with (out / "telemetry.mcap").open("rb") as f:
        for _, channel, message in make_reader(f).iter_messages(topics=["/fsw/events", "/truth/slip"]):
            data = json.loads(message.data)
            if channel.topic == "/truth/slip":
                speeds.append((message.log_time * 1e-9, data["wheel_speed_m_s"]))
            else:
                events.setdefault(data["event_id"], message.log_time * 1e-9)
    assert "safe_stop" in events and "motor_watchdog_tripped" in events
    assert events["safe_stop"] < events["motor_watchdog_tripped"] <= events["safe_stop"] + 1.5
    stopped_by = events["motor_watchdog_tripped"] + 0.3 / DriveLimits().max_accel_m_s2
    assert max(abs(v) for t, v in speeds if t >= stopped_by) == 0.0
