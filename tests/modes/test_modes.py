"""Operation modes (seed paper Table 1), mode changes by command, refusals, and FDIR's navigation."""

from __future__ import annotations

from typing import Any

import pytest

from components.modes.component import ModeManager
from components.modes.messages import ModeFunctions
from components.modes.table import MODES, functions_of, precondition_failure
from fsw.msgs.fdir import FdirResponse
from fsw.msgs.mission import ModeChange
from fsw.params import ParameterError
from fsw.testing import ComponentHarness


def modes(**params: Any) -> ComponentHarness:
    return ComponentHarness(ModeManager, params=params, rate_hz=10, name="modes")


def test_table_one() -> None:
    assert MODES == ("direct_control", "safeguarded", "science_target_reaching", "long_range_traverse")
    assert functions_of("direct_control") == ["environment_data_acquisition", "localisation", "locomotion_control"]
    safeguarded = functions_of("safeguarded")
    assert "path_planning" in safeguarded and "navigation_map_building" not in safeguarded
    assert set(functions_of("science_target_reaching")) >= {"navigation_map_building", "target_tracking"}
    assert "target_tracking" not in functions_of("long_range_traverse")
    with pytest.raises(ValueError, match="unknown operation mode"):
        functions_of("cruise")


def test_preconditions() -> None:
    assert precondition_failure("safeguarded", has_goal=False, has_target=False) == ""
    assert "designated target" in precondition_failure("science_target_reaching", has_goal=True, has_target=False)
    assert "goal" in precondition_failure("long_range_traverse", has_goal=False, has_target=True)
    assert "FDIR" in precondition_failure("safeguarded", has_goal=True, has_target=True, fdir_stop="stop: slip")


def test_initial_mode_is_published_at_start() -> None:
    h = modes(initial_mode="safeguarded", goal=[5.0, 0.0, 0.5])
    h.step()
    change: ModeChange = h.last("mode")
    assert (change.mode, change.previous, change.navigation) == ("safeguarded", "", "stereo")
    assert "initial" in change.cause
    functions: ModeFunctions = h.last("functions")
    assert functions.functions == functions_of("safeguarded") and functions.goal == (5.0, 0.0, 0.5)
    h.step(30)
    assert len(h.outputs("mode")) == 1, "ModeChange only at start and on changes"
    assert len(h.outputs("functions")) >= 3, "functions repeat every second"
    assert h.telemetry("current")[-1] == "safeguarded"


def test_set_mode_changes_the_mode_with_its_cause() -> None:
    h = modes()
    h.step()
    response = h.command("SET_MODE", mode="safeguarded")
    assert response.status == "OK"
    change = h.last("mode")
    assert (change.mode, change.previous) == ("safeguarded", "direct_control")
    assert "SET_MODE" in change.cause
    assert h.command("SET_MODE", mode="safeguarded").status == "OK"
    assert len(h.outputs("mode")) == 2


def test_refusals_name_the_precondition() -> None:
    h = modes()
    h.step()
    refused = h.command("SET_MODE", mode="science_target_reaching")
    assert refused.status == "VALIDATION_ERROR" and "designated target" in refused.message
    assert "goal" in h.command("SET_MODE", mode="long_range_traverse").message
    assert "unknown operation mode" in h.command("SET_MODE", mode="cruise").message
    assert h.last("mode").mode == "direct_control"
    assert h.command("DESIGNATE_TARGET", x=10.0, y=1.0).status == "OK"
    assert h.last("functions").target == (10.0, 1.0)
    assert h.command("SET_MODE", mode="science_target_reaching").status == "OK"
    assert h.command("SET_GOAL", x=50.0, y=0.0, tolerance_m=1.0).status == "OK"
    assert h.command("SET_MODE", mode="long_range_traverse").status == "OK"


def test_no_mode_change_while_fdir_holds_the_rover() -> None:
    h = modes(goal=[5.0, 0.0, 0.5])
    h.send("fdir", FdirResponse(response="stop", stop_requested=True, fault_kind="slip", cause="slip 0.6 > 0.4"))
    h.step()
    refused = h.command("SET_MODE", mode="long_range_traverse")
    assert refused.status == "VALIDATION_ERROR" and "FDIR" in refused.message and "slip" in refused.message
    h.send("fdir", FdirResponse(response="none"))
    assert h.command("SET_MODE", mode="long_range_traverse").status == "OK"


def test_navigation_follows_fdir_degrade_with_the_cause() -> None:
    h = modes(initial_mode="safeguarded")
    h.step()
    h.send("fdir", FdirResponse(response="degrade", navigation="of_only", fault_kind="stereo_camera_failure",
                                cause="right camera gives no frames"))
    h.step()
    change = h.last("mode")
    assert change.navigation == "of_only" and change.mode == "safeguarded"
    assert "stereo_camera_failure" in change.cause and "right camera" in change.cause
    assert h.last("functions").navigation == "of_only"
    h.step(5)
    assert len(h.outputs("mode")) == 2
    h.send("fdir", FdirResponse(response="none", navigation="stereo"))
    h.step()
    assert h.last("mode").navigation == "stereo" and len(h.outputs("mode")) == 3
    assert h.telemetry("changes")[-1] == 2


def test_initial_mode_needs_its_preconditions() -> None:
    with pytest.raises(ValueError, match="designated target"):
        modes(initial_mode="science_target_reaching")
    with pytest.raises(ParameterError, match="initial_mode"):
        modes(initial_mode="cruise")
