"""Whole scenarios through `fsw run`: the SIL stack drives itself (issue #6 and #7 behaviours).

Each scenario runs once per module (slow: tens of seconds each) and the tests read its summary.json and
telemetry.mcap as an operator would.
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pytest

from fsw.cli import main
from fsw.msgs.foxglove import PoseInFrame
from fsw.telemetry_file import TelemetryFile
from hil_sim import scenario as scenarios

pytestmark = pytest.mark.slow


def run_scenario(out: Path, name: str) -> dict[str, Any]:
    assert main(["run", "--scenario", name, "--out", str(out), "--no-progress"]) == 0
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert summary["messages_logged"] == summary["messages_published"]
    assert summary["recorder_errors"] == {}
    return summary


def final_truth_xy(out: Path) -> tuple[float, float]:
    last = None
    for _topic, _t, msg in TelemetryFile(out / "telemetry.mcap").iter_messages(["/truth/pose"]):
        if isinstance(msg, PoseInFrame):
            last = msg
    assert last is not None
    return last.pose.position.x, last.pose.position.y


@pytest.fixture(scope="module")
def target_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("target")
    return out, run_scenario(out, "target")


def test_target_drive_ends_within_2_m_of_the_target_with_it_in_view(target_run):
    out, summary = target_run
    assert summary["outcome"] == "goal_reached" and summary["collisions"] == 0 and not summary["stops"]
    target = scenarios.load("target").file.target
    assert target is not None
    x, y = final_truth_xy(out)
    assert math.hypot(target.x - x, target.y - y) <= 2.0
    track = summary["target_track"]
    assert track["ok"] and track["state"] == "TRACKING"
    assert 1.0 < track["range_m"] < 2.5
    assert summary["mode_timeline"][0]["mode"] == "science_target_reaching"


def test_target_tracker_stays_on_the_rock_all_the_way(target_run):
    """The box centre stays within a box width of where the (well localised) pose projects the target."""
    out, _ = target_run
    frames = [dict(msg.values) for _t, _s, msg in TelemetryFile(out / "telemetry.mcap").iter_messages(["/tlm/tracker"])]
    tracked = [f for f in frames if f.get("state") == "TRACKING"]
    assert len(tracked) >= len(frames) - 2
    assert max(f["centre_error_px"] for f in tracked) < 15.0


def test_rockfield_reaches_its_goal_without_collision(tmp_path):
    """Hazard stops of the safeguard (stop, then evade) are part of driving through rocks, and so are FDIR's
    obstacle holds when the HazCam map shows a rock close ahead of the front (here 0.25 and 0.28 m rocks,
    about a metre ahead); any other FDIR stop would be a false alarm (no fault is injected)."""
    summary = run_scenario(tmp_path, "rockfield")
    assert summary["outcome"] == "goal_reached"
    assert summary["collisions"] == 0
    fdir = [s for s in summary["stops"] if s["source"] == "fdir"]
    assert all(s["kind"] == "obstacle_in_path" and "obstacle_in_path" in s["reason"] for s in fdir), fdir
    assert len(summary["stops"]) <= 3
    assert summary["position_error_pct"] < 2.0


def test_default_traverse_survives_the_stereo_failure_on_optical_flow_alone(tmp_path):
    summary = run_scenario(tmp_path, "default")
    assert summary["outcome"] == "goal_reached"
    assert summary["collisions"] == 0 and summary["stops"] == []
    (fault,) = [f for f in summary["faults_detected"] if f["kind"] == "stereo_camera_failure"]
    assert fault["detected"] and fault["response"] == "degrade"
    navigation = [m["navigation"] for m in summary["mode_timeline"]]
    assert navigation[0] == "stereo" and navigation[-1] == "of_only"
    assert summary["distance_m"] > 45.0
    assert summary["position_error_pct"] <= 2.0
