"""Live parameters of the mode manager: a SET_PARAM that answers OK acts from the next step (goal, target,
functions period); `initial_mode` is restart-only and refused at run time."""

from __future__ import annotations

from typing import Any

from components.modes.component import ModeManager
from fsw.testing import ComponentHarness


def modes(**params: Any) -> ComponentHarness:
    return ComponentHarness(ModeManager, params=params, rate_hz=10, name="modes")


def set_param(h: ComponentHarness, name: str, value: Any) -> Any:
    return h.command("fsw.SET_PARAM", component="modes", name=name, value=value)


def test_a_goal_set_by_parameter_is_published_and_enables_long_range_traverse():
    h = modes()
    h.step(3)
    assert h.last("functions").goal is None
    assert h.command("SET_MODE", mode="long_range_traverse").status != "OK"
    assert set_param(h, "goal", [10.0, 5.0, 0.5]).status == "OK"
    assert h.last("functions").goal == (10.0, 5.0, 0.5)
    assert h.command("SET_MODE", mode="long_range_traverse").status == "OK"


def test_a_target_set_by_parameter_is_published():
    h = modes()
    h.step(2)
    assert set_param(h, "target", [3.0, -1.0]).status == "OK"
    h.step()
    assert h.last("functions").target == (3.0, -1.0)
    assert h.command("SET_MODE", mode="science_target_reaching").status == "OK"


def test_a_shorter_functions_period_acts_from_the_next_step():
    h = modes(functions_period_s=60.0)
    h.step(5)
    before = len(h.outputs("functions"))
    assert set_param(h, "functions_period_s", 0.2).status == "OK"
    h.step(10)                                                       # 1 s: every 0.2 s now
    assert len(h.outputs("functions")) - before >= 4


def test_initial_mode_is_restart_only():
    h = modes()
    h.step()
    response = set_param(h, "initial_mode", "safeguarded")
    assert response.status == "VALIDATION_ERROR" and "restart-only" in response.message
    h.step()
    assert h.last("mode").mode == "direct_control"

