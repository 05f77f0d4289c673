"""The stop-and-go cadence (the long range traverse's stop, observe, proceed) through the harness, in the
kinematic closed loop of conftest, and the cadence's own bookkeeping."""

from __future__ import annotations

import copy
import math
from typing import Any

import pytest

from components.guidance.cadence import StopAndGo
from components.guidance.component import Guidance
from fsw.params import ParameterError
from fsw.testing import ComponentHarness

ROUTE: dict[str, Any] = {"start": [0.0, 0.0, 0.0], "waypoints": [[4.0, 1.5], [8.0, -1.0]], "goal": [11.0, 0.0, 0.3],
                         "speed_m_s": 0.2}
DT_S = 0.1


def guidance(**params: Any) -> ComponentHarness:
    return ComponentHarness(Guidance, params={**ROUTE, **params}, rate_hz=10, name="guidance")


def drive(h: ComponentHarness, rover: Any, close_loop: Any, seconds: float) -> list[tuple[float, str, float]]:
    """Close the loop; per step: distance driven so far, command mode, commanded speed."""
    record: list[tuple[float, str, float]] = []

    def note(harness: ComponentHarness, unicycle: Any) -> None:
        if harness.outputs("cmd"):
            cmd = harness.last("cmd")
            record.append((unicycle.distance, cmd.mode, cmd.speed_m_s))

    close_loop(h, rover, seconds, each_step=note)
    return record


def stops_of(record: list[tuple[float, str, float]]) -> list[tuple[float, int]]:
    """(distance at the stop, control steps it lasted) for every run of stop commands that follows motion."""
    runs: list[tuple[float, int]] = []
    previous_mode = ""
    for distance, mode, _ in record:
        if mode == "stop" and previous_mode == "drive":
            runs.append((distance, 1))
        elif mode == "stop" and previous_mode == "stop" and runs:
            runs[-1] = (runs[-1][0], runs[-1][1] + 1)
        previous_mode = mode if mode in ("stop", "drive") else previous_mode
    return runs


def test_cadence_stops_after_each_step_waits_then_proceeds(unicycle: Any, close_loop: Any) -> None:
    h = guidance(step_length_m=1.0, observe_s=2.0, step_turn_deg=180.0)  # steps end by distance alone
    record = drive(h, unicycle, close_loop, 150.0)
    assert h.telemetry("state")[-1] == "goal_reached"
    stops = stops_of(record)[:-1]  # the last one is the goal
    assert len(stops) >= 9
    previous = 0.0
    for distance, steps in stops:
        assert 0.98 <= distance - previous <= 1.1   # a step of the set length (plus one control step)
        assert steps == round(2.0 / DT_S)           # still for observe_s, then on
        previous = distance
    assert "observing" in h.telemetry("state")
    assert [s.kind for s in h.outputs("stops")] == ["goal_reached"]  # cadence stops are not anomalies


def test_cadence_off_by_default_gives_identical_commands(unicycle: Any, close_loop: Any) -> None:
    """Default, explicit 0 and 0 with another observe_s: the same command sequence, with no stop on the way."""
    sequences = []
    for params in ({}, {"step_length_m": 0.0}, {"step_length_m": 0.0, "observe_s": 9.0}):
        h = guidance(**params)
        rover = copy.deepcopy(unicycle)
        drive(h, rover, close_loop, 90.0)
        sequences.append([(c.mode, c.speed_m_s, c.curvature_1_m, c.turn_rate_rad_s) for c in h.outputs("cmd")])
        assert "observing" not in h.telemetry("state")
    assert sequences[0] == sequences[1] == sequences[2]
    modes = [mode for mode, *_ in sequences[0]]
    first_drive, last_drive = modes.index("drive"), len(modes) - 1 - modes[::-1].index("drive")
    assert "stop" not in modes[first_drive:last_drive]


def test_cadence_holds_from_where_the_observation_ended() -> None:
    """0.05 m per 0.1 s step: 10 steps to cover 0.48 m, 10 still for 1 s, and the next step starts at rest."""
    cadence = StopAndGo(step_length_m=0.48, observe_s=1.0)
    x, holds = 0.0, ""
    for i in range(60):
        hold = cadence.hold(0.1 * i + 0.05, x, 0.0)
        holds += "H" if hold else "."
        x += 0.0 if hold else 0.05
    assert holds == 3 * (10 * "." + 10 * "H")
    assert cadence.steps_done == 3


def test_a_turn_in_place_ends_a_step_at_step_turn_deg() -> None:
    """2 deg per 0.1 s on the spot: a step ends after 16 deg (>= 15), though no distance was driven."""
    cadence = StopAndGo(step_length_m=1.0, observe_s=1.0, step_turn_deg=15.0)
    yaw, holds = 3.0, ""
    for i in range(36):
        hold = cadence.hold(0.1 * i + 0.05, 2.0, 1.0, math.remainder(yaw, math.tau))
        holds += "H" if hold else "."
        yaw += 0.0 if hold else math.radians(2.0)
    assert holds == 2 * (8 * "." + 10 * "H")  # across the +-pi wrap too


def test_cadence_off_never_holds() -> None:
    cadence = StopAndGo(step_length_m=0.0, observe_s=3.0)
    assert not any(cadence.hold(0.1 * i, 0.1 * i, 0.0) for i in range(100))
    assert not cadence.enabled


@pytest.mark.parametrize(("field", "value"), [("step_length_m", -1.0), ("observe_s", -0.5),
                                              ("step_length_m", 51.0), ("step_turn_deg", 0.0)])
def test_bad_cadence_parameters_refused(field: str, value: float) -> None:
    with pytest.raises(ParameterError, match=field):
        guidance(**{field: value})


def test_bad_cadence_refused_by_the_pure_class() -> None:
    with pytest.raises(ValueError, match="observe_s"):
        StopAndGo(step_length_m=1.0, observe_s=math.inf)
