"""The two fault kinds FDIR used to miss, through the whole SIL stack on the campaign's `drive` scenario
(short runs): an IMU gyro bias step and an obstacle appearing in the path are detected and answered
with a stop, and a nominal drive trips nothing (the IMU consistency monitor stays well inside its
tolerance)."""

from __future__ import annotations

import re
import tomllib
from pathlib import Path
from typing import Any

import pytest

from fsw import campaign, deployment
from fsw.cli import UsageError
from fsw.msgs.core import TelemetryFrame
from fsw.telemetry_file import TelemetryFile
from hil_sim import scenario

CAMPAIGNS = Path(campaign.__file__).parent / "campaigns"
DRIVE = CAMPAIGNS / "drive.toml"


def run(tmp_path: Path, kind: str, fault: dict[str, Any] | None, duration_s: float) -> dict[str, Any]:
    """One campaign run of `kind` on the drive, built from its bundle as a worker would, collected into
    `tmp_path/runs/<kind>-1` with its recording."""
    matrix = campaign.load_matrix(str(CAMPAIGNS / "full.toml"))
    source = campaign.testing_variant(scenario.load(DRIVE).deployment_path)
    merged = campaign.deployment_variant(source, matrix, tmp_path)
    variant = campaign.scenario_variant(DRIVE, kind, fault, tmp_path, merged)
    bundle = campaign.make_bundle(variant.read_text(), tomllib.loads(merged.read_text()), source)
    checks = (campaign.fault_check(kind, fault),) if fault else ()
    spec = campaign.RunSpec(kind, 1, bundle, duration_s, checks, keep_recording=True)
    return campaign.collect(campaign.run_one(spec), tmp_path)


def test_imu_gyro_bias_step_is_detected_and_stops_the_rover(tmp_path):
    fault = {"start_s": 1.5, "params": {"gyro_rad_s": [0.0, 0.0, 0.05]}, "expect": ["warn", "stop"]}
    result = run(tmp_path, "imu_bias_step", fault, duration_s=4.0)
    assert result["detected"] and result["monitor"] == "imu_bias_stop"
    assert result["response"] == "stop" and result["response_ok"]
    assert result["latency_s"] < 1.5


def test_obstacle_appearing_in_the_path_is_detected_and_stops_the_rover_before_contact(tmp_path):
    fault = {"start_s": 1.0, "params": {"distance_m": 2.2}, "expect": ["stop", "hold"],
             "detect_as": ["obstacle_in_path", "collision_risk"], "latency": {"breach_cycles": 1}}
    result = run(tmp_path, "obstacle_in_path", fault, duration_s=7.0)
    assert result["detected"] and result["monitor"] == "obstacle_stop"
    assert result["response"] == "hold" and result["response_ok"] and result["collisions"] == 0
    assert result["breach_latency_cycles"] is not None and result["latency_ok"]


def test_nominal_drive_trips_nothing_and_the_imu_monitor_stays_consistent(tmp_path):
    result = run(tmp_path, "nominal", None, duration_s=6.0)
    assert result["fdir_triggers"] == 0 and result["collisions"] == 0
    recording = TelemetryFile(tmp_path / "runs" / "nominal-1" / "telemetry.mcap")
    values = [msg.values.get("yaw_inconsistency")
              for _, _, msg in recording.iter_messages({"/tlm/imu_check"})
              if isinstance(msg, TelemetryFrame)]
    published = [v for v in values if v is not None]
    assert len(published) > 40 and max(published) < 0.3


def test_deployment_additions_are_added_once_even_to_a_deployment_that_has_them(tmp_path):
    matrix = campaign.load_matrix(str(CAMPAIGNS / "full.toml"))
    (tmp_path / "once").mkdir()
    (tmp_path / "twice").mkdir()
    once = campaign.deployment_variant(scenario.load(DRIVE).deployment_path, matrix, tmp_path / "once")
    twice = campaign.deployment_variant(once, matrix, tmp_path / "twice")
    for path in (once, twice):
        text = path.read_text()
        assert text.count('name = "imu_check"') == 1 and text.count('to = "imu_check.imu"') == 1
        assert deployment.load(path).plan("imu_check").group == "ctrl"


@pytest.mark.parametrize(("text", "message"), [
    ('[faults.dust]\nstart_s = 1.0\nlatency = { seconds = 2 }\n', "latency"),
    ('[faults.dust]\nstart_s = 1.0\nlatency = { frames = -1 }\n', "latency"),
    ('[faults.dust]\nstart_s = 1.0\n[[deployment.components]]\nname = "x"\n', "deployment.components[0]: needs type"),
    ('[faults.dust]\nstart_s = 1.0\n[deployment]\nconnections = 3\n', "deployment.connections must be"),
])
def test_bad_matrix_files_are_refused_naming_the_entry(tmp_path, text, message):
    path = tmp_path / "matrix.toml"
    path.write_text(text)
    with pytest.raises(UsageError, match=re.escape(message)):
        campaign.load_matrix(str(path))
