"""Table loading: the shipped table, and every refusal naming its entry."""

from __future__ import annotations

import math

import pytest

from fdir import config
from fdir.actionpoints import ApState
from fdir.config import ChannelInfo, FdirTableError
from fsw.component import Component, Telemetry

GOOD = """
[limits]
max_tilt_deg = 25.0

[health]
enabled = false

[[watchpoints]]
name = "tilt_high"
channel = "guidance.tilt_deg"
op = ">"
limit = "max_tilt_deg"

[[watchpoints]]
name = "cam_bad"
channel = "camera.left_ok"
op = "=="
threshold = false

[[actionpoints]]
name = "tilt_stop"
expression = "tilt_high"
fault_kind = "excessive_tilt"
response = "stop"

[[actionpoints]]
name = "cam_degrade"
expression = "cam_bad"
fault_kind = "stereo_camera_failure"
response = "degrade"
clear = "not cam_bad"
"""


def test_shipped_default_table_loads_and_lists_unchecked_channels():
    table = config.load("default")
    assert table.name == "default"
    names = {a.name for a in table.actionpoints}
    assert {"tilt_stop", "slip_stop", "localisation_stop", "trajectory_stop", "collision_stop",
            "motor_stall_stop", "stereo_camera_degrade", "frozen_camera_degrade", "imu_dropout_hold",
            "can_stop", "health_critical_failed", "health_heartbeat_fatal"} <= names
    assert "guidance.tilt_deg" in table.unchecked_channels and "camera.left_ok" in table.unchecked_channels
    assert not any(c.startswith("fsw.") for c in table.unchecked_channels)
    assert table.unused_watchpoints == ()
    by_name = {a.name: a for a in table.actionpoints}
    assert by_name["stereo_camera_degrade"].response.label == "degrade"
    assert by_name["imu_dropout_hold"].response.label == "hold"
    assert by_name["health_critical_failed"].response.label == "safe_mode"


def test_default_table_validates_against_the_channels_it_documents():
    table = config.load("default")
    declared = {c: ChannelInfo(object) for c in table.unchecked_channels}
    checked = config.load("default", channels=declared)
    assert checked.unchecked_channels == ()


def test_limits_overrides_and_state_overrides():
    table = config.loads(GOOD, limits={"max_tilt_deg": 30.0}, states={"tilt_stop": "passive"})
    assert table.watchpoints[0].threshold == 30.0
    assert table.actionpoints[0].state is ApState.PASSIVE
    with pytest.raises(FdirTableError, match=r"limits.max_roll: override of an unknown limit"):
        config.loads(GOOD, limits={"max_roll": 1.0})
    with pytest.raises(FdirTableError, match=r"states.nope: no actionpoint 'nope'"):
        config.loads(GOOD, states={"nope": "passive"})
    with pytest.raises(FdirTableError, match=r"states.tilt_stop: unknown actionpoint state 'sleepy'"):
        config.loads(GOOD, states={"tilt_stop": "sleepy"})


def _replace(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new, 1)


@pytest.mark.parametrize(("text", "message"), [
    (_replace('expression = "tilt_high"', 'expression = "tilt_hihg"'),
     "<t>: actionpoints[0] ('tilt_stop'): expression: unknown watchpoint 'tilt_hihg'"),
    (_replace('clear = "not cam_bad"', 'clear = "not cam_bad and"'),
     "<t>: actionpoints[1] ('cam_degrade'): clear: expression ends early"),
    (_replace('clear = "not cam_bad"', 'clear = "not cam_good"'),
     "<t>: actionpoints[1] ('cam_degrade'): clear: unknown watchpoint 'cam_good'"),
    (_replace('response = "degrade"', 'response = "panic"'),
     "<t>: actionpoints[1] ('cam_degrade'): unknown response 'panic'"),
    (_replace('op = ">"', 'op = "=>"'), "<t>: watchpoints[0] ('tilt_high'): comparison '=>'"),
    (_replace('limit = "max_tilt_deg"', 'limit = "max_tilt_deg"\npersistence = 0'),
     "<t>: watchpoints[0] ('tilt_high'): persistence 0"),
    (_replace('limit = "max_tilt_deg"', 'threshold = nan'),
     "<t>: watchpoints[0] ('tilt_high'): threshold nan"),
    (_replace('limit = "max_tilt_deg"', 'limit = "max_roll"'),
     "<t>: watchpoints[0] ('tilt_high'): limit 'max_roll' is not in [limits]"),
    (_replace('limit = "max_tilt_deg"', 'limit = "max_tilt_deg"\nthreshold = 3.0'),
     "<t>: watchpoints[0] ('tilt_high'): give exactly one of 'threshold'"),
    (_replace('name = "cam_bad"', 'name = "tilt_high"'), "<t>: watchpoints[1] ('tilt_high'): duplicate name"),
    (_replace('name = "cam_degrade"', 'name = "tilt_stop"'),
     "<t>: actionpoints[1] ('tilt_stop'): duplicate name"),
    (_replace('limit = "max_tilt_deg"', 'limit = "max_tilt_deg"\npersistance = 2'),
     "<t>: watchpoints[0] ('tilt_high'): Object contains unknown field `persistance`"),
    (_replace('limit = "max_tilt_deg"', 'limit = "max_tilt_deg"\npersistence = "two"'),
     "<t>: watchpoints[0] ('tilt_high'): Expected `int`, got `str`"),
    (_replace('name = "tilt_high"', 'name = "health_tilt"'),
     "<t>: watchpoints[0] ('health_tilt'): names starting"),
    (_replace('channel = "camera.left_ok"', 'channel = "fsw.nothing"'),
     "<t>: watchpoints[1] ('cam_bad'): channel 'fsw.nothing': unknown health channel"),
    (_replace("max_tilt_deg = 25.0", "max_tilt_deg = nan"), "<t>: limits.max_tilt_deg: NaN"),
    (_replace("enabled = false", "fatal_reports = 2"),
     "<t>: health: fatal_reports 2: must be > warn_reports"),
    (_replace("[[watchpoints]]", "oops = [\n[[watchpoints]]"), "<t>: not valid TOML"),
])
def test_errors_name_the_entry(text, message):
    with pytest.raises(FdirTableError) as info:
        config.loads(text, source="<t>")
    assert message in str(info.value)


class Guidance(Component):
    tilt_deg = Telemetry(float, units="deg")
    mode = Telemetry(str)


class CameraMonitor(Component):
    left_ok = Telemetry(bool)


def test_channels_checked_against_deployed_declarations():
    declared = config.declared_channels({"guidance": Guidance, "camera": CameraMonitor})
    assert set(declared) == {"guidance.tilt_deg", "guidance.mode", "camera.left_ok"}
    table = config.loads(GOOD, channels=declared)
    assert table.unchecked_channels == ()
    with pytest.raises(FdirTableError) as info:
        config.loads(GOOD, channels=config.declared_channels({"guidance": Guidance}), source="<t>")
    assert "watchpoints[1] ('cam_bad'): channel 'camera.left_ok' is not declared" in str(info.value)
    typo = GOOD.replace('channel = "guidance.tilt_deg"', 'channel = "guidance.tilt"')
    with pytest.raises(FdirTableError) as info:
        config.loads(typo, channels=declared, source="<t>")
    assert "guidance declares: guidance.mode, guidance.tilt_deg" in str(info.value)


def test_threshold_type_and_declared_range_checked():
    bad_type = GOOD.replace("threshold = false", "threshold = 1.0")
    declared = config.declared_channels({"guidance": Guidance, "camera": CameraMonitor})
    expected = r"watchpoints\[1\] \('cam_bad'\): threshold 1.0 \(number\) cannot be"
    with pytest.raises(FdirTableError, match=expected):
        config.loads(bad_type, channels=declared)
    ranged = dict(declared, **{"guidance.tilt_deg": ChannelInfo(float, minimum=0.0, maximum=20.0)})
    with pytest.raises(FdirTableError, match=r"watchpoints\[0\] \('tilt_high'\): threshold 25.0 is outside"):
        config.loads(GOOD, channels=ranged)
    assert math.isclose(config.loads(GOOD, channels=list(declared)).watchpoints[0].threshold, 25.0)


def test_health_builtins_follow_the_health_section():
    text = GOOD.replace("enabled = false", 'critical = ["loc"]\n[health.responses]\noverrun = "none"\n'
                                           'heartbeat_fatal = "safe_mode"')
    table = config.loads(text)
    names = {a.name: a for a in table.actionpoints}
    assert "health_overrun" not in names and names["health_heartbeat_fatal"].response.label == "safe_mode"
    assert table.health is not None and table.health.critical == ("loc",)
    with pytest.raises(FdirTableError, match=r"health.responses.overrun: unknown response 'later'"):
        config.loads(GOOD.replace("enabled = false", '[health.responses]\noverrun = "later"'))


def test_unreadable_file(tmp_path):
    with pytest.raises(FdirTableError, match="cannot read FDIR table"):
        config.load(tmp_path / "missing.toml")
    path = tmp_path / "mine.toml"
    path.write_text(GOOD)
    assert config.load(str(path)).source == "mine.toml"
