"""Scenario files: the shipped ones load; a bad file is refused naming the key and the reason; what
`fsw run --scenario` is given."""

from __future__ import annotations

import itertools
from pathlib import Path

import pytest

from fsw.cli import main
from hil_sim import scenario
from hil_sim.faults import FAULT_KINDS

SHIPPED = {"flat", "rockfield", "slope", "target", "default", "long"}

MINIMAL = """
[scenario]
name = "tiny"
time_limit_s = 5.0

[world.terrain]
size_x_m = 10.0
size_y_m = 10.0

[goal]
x = 2.0
y = 0.0
"""


def write(tmp_path: Path, text: str) -> Path:
    path = tmp_path / "scenario.toml"
    path.write_text(text)
    return path


def test_shipped_scenarios_are_listed_and_valid():
    rows = dict(scenario.list_scenarios())
    assert set(rows) >= SHIPPED
    for name in SHIPPED:
        assert not rows[name].startswith("(invalid"), rows[name]
        s = scenario.load(name)
        assert s.name == name and s.file.scenario.mode in scenario.MODES
        assert s.deployment_path.name in ("sil.toml", "sil_open_loop.toml")


def test_shipped_scenarios_have_what_they_promise():
    default = scenario.load("default")
    assert default.file.target is not None
    assert any(f.kind == "stereo_camera_failure" for f in default.faults)
    route = [(default.file.start.x, default.file.start.y), *default.route()]
    length = sum(((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5 for a, b in itertools.pairwise(route))
    assert 45.0 < length < 60.0
    long = scenario.load("long")
    route = [(long.file.start.x, long.file.start.y), *long.route()]
    assert sum(((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2) ** 0.5 for a, b in itertools.pairwise(route)) > 100
    assert long.terrain.size_x_m > 120 and long.terrain.hills
    assert scenario.load("slope").terrain.ramps
    assert scenario.load("flat").file.scenario.time_limit_s <= 10.0


def test_check_file_one_line_ok(tmp_path):
    line = scenario.check_file(write(tmp_path, MINIMAL))
    assert "'tiny' OK" in line and "\n" not in line


@pytest.mark.parametrize(("patch", "key", "reason"), [
    (("[scenario]", "[scenario]\nmode = \"joyride\""), "scenario.mode", "joyride"),
    (("time_limit_s = 5.0", "time_limit_s = -1.0"), "scenario.time_limit_s", ">"),
    (("[goal]", "[goal]\ncolour = \"red\""), "goal", "colour"),
    (("x = 2.0", "x = \"east\""), "goal.x", "float"),
    (("x = 2.0", "x = 40.0"), "goal", "outside"),
    (("size_y_m = 10.0", "size_y_m = 10.0\nbumpiness = 3"), "world.terrain.bumpiness", "unknown"),
    (("size_y_m = 10.0", "size_y_m = -10.0"), "world.terrain", "size_y_m"),
    (("[scenario]", "[scenario]\ndeployment = \"nowhere\""), "scenario.deployment", "nowhere"),
    (("[goal]", "[[faults]]\nkind = \"gremlins\"\nstart_s = 1.0\n[goal]"), "faults[0].kind", "gremlins"),
    (("[goal]", "[[faults]]\nkind = \"imu_dropout\"\nstart_s = 2.0\nend_s = 1.0\n[goal]"), "faults[0].end_s",
     "after"),
    (("[goal]", "[[faults]]\nkind = \"dust\"\nstart_s = 1.0\nparams = { opacity = 2.0 }\n[goal]"),
     "faults[0].params.opacity", "<= 1.0"),
    (("[goal]", "[[faults]]\nkind = \"motor_stall\"\nstart_s = 1.0\ntarget = \"XX\"\n[goal]"), "faults[0].target",
     "wheel"),
    (("[goal]", "[[faults]]\nkind = \"component_crash\"\nstart_s = 1.0\n[goal]"), "faults[0].target", "component"),
    (("[goal]", "[[faults]]\nkind = \"frozen_camera\"\nstart_s = 1.0\ntarget = \"middle\"\n[goal]"),
     "faults[0].target", "left"),
    (("name = \"tiny\"", "name = \"tiny\"\n[scenario"), "", "TOML"),
])
def test_bad_files_are_refused_naming_key_and_reason(tmp_path, patch, key, reason):
    old, new = patch
    assert old in MINIMAL
    path = write(tmp_path, MINIMAL.replace(old, new, 1))
    with pytest.raises(ValueError) as info:
        scenario.check_file(path)
    message = str(info.value)
    assert str(path) in message
    assert f"{key}:" in message or not key, message
    assert reason in message, message


def test_fsw_check_reports_a_bad_scenario_with_exit_code_2(tmp_path, capsys):
    path = write(tmp_path, MINIMAL.replace("x = 2.0", "x = \"east\""))
    assert main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert "goal.x" in err and "Traceback" not in err
    assert main(["check", str(write(tmp_path, MINIMAL))]) == 0


def test_every_fault_kind_has_a_parameter_type_and_defaults_validate():
    for kind, (params_type, rule) in FAULT_KINDS.items():
        target = {"camera_side": "left", "wheel": "FL", "component": "open_loop", "none": ""}[rule]
        text = MINIMAL.replace("[goal]", f"[[faults]]\nkind = \"{kind}\"\nstart_s = 1.0\nend_s = 2.0\n"
                                         f"target = \"{target}\"\n[goal]")
        s = scenario.parse(text, Path("inline.toml"))
        assert isinstance(s.faults[0].params, params_type)


def test_prepare_run_gives_deployment_overrides_seed_and_time_limit():
    run = scenario.prepare_run("flat", None)
    assert run.name == "flat" and run.seed == 1 and run.time_limit_s == 10.0
    assert run.deployment_path.exists() and run.deployment_path.name == "sil.toml"
    assert Path(run.overrides["sim"]["scenario"]).name == "flat.toml"
    assert run.overrides["sim"]["run_seed"] == 1
    assert run.overrides["open_loop"]["waypoints"][-1] == [1.2, 0.0]
    assert scenario.prepare_run("flat", 42).seed == 42
    with pytest.raises(ValueError, match="no scenario 'atlantis'"):
        scenario.prepare_run("atlantis", None)


def test_world_seed_defaults_to_the_run_seed(tmp_path):
    s = scenario.load(write(tmp_path, MINIMAL))
    assert s.terrain_config(7).seed == 7
    assert scenario.load("flat").terrain_config(7).seed == 11
