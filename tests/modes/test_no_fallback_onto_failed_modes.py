"""Modes follows FDIR's navigation; when FDIR refuses of_only because its components failed, the mode
change says so, and never calls it a cleared degrade."""

from __future__ import annotations

from components.modes.component import ModeManager
from fsw.msgs.fdir import ActiveResponseInfo, FdirResponse
from fsw.testing import ComponentHarness


def modes() -> ComponentHarness:
    return ComponentHarness(ModeManager, rate_hz=10, name="modes")


def test_a_navigation_refused_by_fdir_is_told_as_such_not_as_a_cleared_degrade():
    h = modes()
    h.step()
    degrade = ActiveResponseInfo(actionpoint="stereo_camera_degrade", fault_kind="stereo_camera_failure",
                                 response="degrade", target="degrade", since_s=0.0, cause="right camera bad")
    h.send("fdir", FdirResponse(response="degrade", level=2, navigation="of_only", active=[degrade]))
    h.step()
    assert h.last("mode").navigation == "of_only"
    lost = ActiveResponseInfo(actionpoint="health_navigation_lost", fault_kind="navigation_source_failed",
                              response="stop", target="stop", since_s=1.0, cause="no safe navigation: 'of' is FAILED")
    h.send("fdir", FdirResponse(response="stop", level=4, actionpoint="health_navigation_lost",
                                stop_requested=True, cause="no safe navigation: 'of' is FAILED",
                                navigation="stereo", active=[degrade, lost]))
    h.step()
    change = h.last("mode")
    assert change.navigation == "stereo" and "'of' is FAILED" in change.cause and "cleared" not in change.cause
