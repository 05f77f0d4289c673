"""The whole graph is checked at load: topics resolved and type-checked, FDIR channels resolved against
declared telemetry, numbers finite, parts sane; `fsw check` refuses (exit 2) what a run would fail on."""

from __future__ import annotations

from pathlib import Path

import pytest

from fsw import cli
from fsw.deployment import DeploymentError, load, loads

DEPLOYMENTS = Path(cli.__file__).parent / "deployments"
SIL = DEPLOYMENTS / "sil.toml"
TOY = DEPLOYMENTS / "toy.toml"
DEFAULT_TABLE = Path(__file__).parents[2] / "fdir" / "tables" / "default.toml"

IMU_TO_LOC = 'from = "/vehicle/imu"\nto = "loc.imu"'
TLM_LOC = 'from = "/tlm/loc"\nto = "fdir.telemetry"'


def sil_with(old: str, new: str) -> str:
    text = SIL.read_text()
    assert text.count(old) == 1, old
    return text.replace(old, new)


def refused(text: str, path: Path = SIL) -> str:
    with pytest.raises(DeploymentError) as err:
        loads(text, source="bad.toml", path=path)
    return str(err.value)


@pytest.mark.parametrize("path", sorted(DEPLOYMENTS.glob("*.toml")), ids=lambda p: p.name)
def test_every_shipped_deployment_resolves_every_connection(path: Path) -> None:
    dep = load(path)
    assert dep.plans


def test_a_topic_connected_to_an_input_of_another_type_is_refused_naming_both_types() -> None:
    message = refused(sil_with(IMU_TO_LOC, 'from = "/sim/navcam/left/image"\nto = "loc.imu"'))
    assert message.startswith("bad.toml: connections[")
    assert "/sim/navcam/left/image -> loc.imu" in message
    assert "sends Image" in message and "loc.imu takes ImuSample" in message
    assert "sim.navcam_left" in message, "names who publishes the topic"


def test_a_misspelt_topic_is_refused_naming_the_nearest_topics() -> None:
    message = refused(sil_with(IMU_TO_LOC, 'from = "/vehicle/imuu"\nto = "loc.imu"'))
    assert "nothing in this deployment publishes '/vehicle/imuu'" in message
    assert "nearest: /vehicle/imu" in message


def test_framework_topics_resolve_with_their_types() -> None:
    message = refused(sil_with(TLM_LOC, 'from = "/fsw/health"\nto = "fdir.telemetry"'))
    assert "sends HealthReport" in message and "takes TelemetryFrame" in message
    message = refused(sil_with(TLM_LOC, 'from = "/tlm/sim_world"\nto = "fdir.telemetry"'))
    assert "nothing in this deployment publishes '/tlm/sim_world'" in message


def test_a_misspelt_destination_names_the_nearest_component() -> None:
    message = refused(sil_with(IMU_TO_LOC, 'from = "/vehicle/imu"\nto = "locc.imu"'))
    assert "unknown component 'locc' (nearest: loc" in message


FLIGHT_ONLY = """
name = "flight_only"
[[rate_groups]]
name = "fast"
rate_hz = 100
[[components]]
name = "integrator"
type = "example.integrator"
group = "fast"
[[connections]]
from = "/counter/count"
to = "integrator.samples"
"""


def test_a_flight_only_deployment_declares_the_topics_that_come_from_outside() -> None:
    message = refused(FLIGHT_ONLY, TOY)
    assert "not declared in [[externals]]" in message
    sample = load(TOY).plan("counter").cls.outputs()["count"].msg_type
    count_type, qualified = sample.__name__, f"{sample.__module__}.{sample.__qualname__}"
    dep = loads(FLIGHT_ONLY + f'[[externals]]\ntopic = "/counter/count"\ntype = "{qualified}"\n')
    assert dep.plan("integrator").inputs == {"samples": ["/counter/count"]}
    wrong = refused(FLIGHT_ONLY + '[[externals]]\ntopic = "/counter/count"\ntype = "ImuSample"\n', TOY)
    assert f"sends ImuSample, integrator.samples takes {count_type}" in wrong
    unknown = refused(FLIGHT_ONLY + '[[externals]]\ntopic = "/counter/count"\ntype = "ImuSampel"\n', TOY)
    assert "externals[0] ('/counter/count'): type: 'ImuSampel' is not a message type" in unknown
    assert "nearest: ImuSample" in unknown


def test_an_external_that_the_deployment_publishes_itself_is_refused() -> None:
    text = SIL.read_text() + '\n[[externals]]\ntopic = "/vehicle/imu"\ntype = "ImuSample"\n'
    assert "is published in this deployment by can.imu" in refused(text)


def table_file(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_TABLE.read_text()
    assert old in text
    path = tmp_path / "table.toml"
    path.write_text(text.replace(old, new))
    return path


def sil_with_table(table: Path) -> str:
    return sil_with('type = "fdir.manager"', f'type = "fdir.manager"\nparams = {{ table = "{table}" }}')


def test_an_fdir_channel_that_no_component_declares_is_refused_at_load_naming_the_nearest(tmp_path: Path) -> None:
    table = table_file(tmp_path, 'channel = "loc.slip"', 'channel = "loc.slipp"')
    message = refused(sil_with_table(table))
    assert "components[" in message and "('fdir')" in message
    assert "watchpoints[1] ('slip_high'): channel 'loc.slipp' is not declared" in message
    assert "nearest: loc.slip" in message


def test_an_fdir_threshold_of_another_type_than_its_channel_is_refused(tmp_path: Path) -> None:
    table = table_file(tmp_path, 'channel = "loc.slip"', 'channel = "camera.left_ok"')
    message = refused(sil_with_table(table))
    assert "cannot be compared with channel 'camera.left_ok' of type bool" in message


def test_an_fdir_channel_on_fdir_itself_is_refused(tmp_path: Path) -> None:
    table = table_file(tmp_path, 'channel = "loc.slip"', 'channel = "fdir.trips"')
    assert "channels fdir.trips are FDIR's own telemetry, which it does not monitor" in refused(sil_with_table(table))


def test_an_fdir_table_that_does_not_load_is_refused_at_load_not_at_run(tmp_path: Path) -> None:
    message = refused(sil_with_table(tmp_path / "missing.toml"))
    assert "('fdir'): FDIR table: " in message and "cannot read FDIR table" in message


def test_an_fdir_channel_whose_telemetry_never_reaches_fdir_is_refused() -> None:
    message = refused(sil_with(TLM_LOC, 'from = "/tlm/vo"\nto = "fdir.telemetry"'))
    assert "/tlm/loc is not connected to fdir.telemetry" in message and "loc.slip" in message


def test_fdir_health_checks_need_the_health_topic() -> None:
    message = refused(sil_with('from = "/fsw/health"\nto = "fdir.health"', 'from = "/fsw/timing"\nto = "vo.nav_state"'))
    assert "sends GroupTiming" in message
    text = sil_with('[[connections]]\nfrom = "/fsw/health"\nto = "fdir.health"\n', "")
    assert "health checks need /fsw/health connected to fdir.health" in refused(text)


@pytest.mark.parametrize(("old", "new", "key"), [
    ('params = { frame_rate_hz = 1.0 }', 'params = { frame_rate_hz = nan }', "components[3].params.frame_rate_hz"),
    ('type = "vo"', 'type = "vo"\nrestart = { delay_s = inf }', "components[5].restart.delay_s"),
    ('rate_hz = 2\n', 'rate_hz = -inf\n', "rate_groups[4].rate_hz"),
])
def test_non_finite_numbers_anywhere_are_refused_naming_the_key(old: str, new: str, key: str) -> None:
    message = refused(sil_with(old, new))
    assert message.startswith(f"bad.toml: {key}: must be a finite number, got ")


def test_a_non_finite_parameter_override_is_refused() -> None:
    with pytest.raises(DeploymentError, match=r"parameter override vo\.x: must be a finite number, got nan"):
        load(SIL, overrides={"vo": {"x": float("nan")}})


SPLIT = TOY.read_text().replace('name = "toy"', 'name = "toy_parts"') + """
[bus]
backend = "zenoh"
[[parts]]
name = "hw"
components = ["counter", "camera"]
clock_leader = true
[[parts]]
name = "flight"
components = ["integrator", "monitor"]
[[parts]]
name = "ground"
record = true
"""


def test_the_split_used_below_is_valid() -> None:
    assert [p.name for p in loads(SPLIT).spec.parts] == ["hw", "flight", "ground"]


@pytest.mark.parametrize(("old", "new", "expected"), [
    ('name = "ground"', 'name = "../ground"', "parts[2] ('../ground'): name: part names are identifiers"),
    ('name = "ground"', 'name = "flight"', "parts[2] ('flight'): name: part 'flight' declared twice"),
    ("clock_leader = true\n", "", "parts: no part is the clock_leader"),
    ('record = true', 'record = true\nclock_leader = true', "parts: more than one clock_leader (hw, ground)"),
    ('"integrator", "monitor"', '"integrator"', "parts: components in no part, which no process would run: monitor"),
    ('components = ["counter", "camera"]\nclock_leader = true', 'components = ["counter", "camera"]',
     "parts: no part is the clock_leader"),
])
def test_bad_parts_are_refused(old: str, new: str, expected: str) -> None:
    assert SPLIT.count(old) == 1
    assert expected in refused(SPLIT.replace(old, new), TOY)


def test_a_leader_without_components_is_refused() -> None:
    text = SPLIT.replace("clock_leader = true\n", "").replace("record = true", "record = true\nclock_leader = true")
    assert "the clock_leader 'ground' runs no components" in refused(text, TOY)


def test_a_deployment_name_that_is_not_plain_is_refused() -> None:
    assert "name: '../x' is not a plain name" in refused(TOY.read_text().replace('name = "toy"', 'name = "../x"'))


def test_sizes_beyond_what_runs_are_refused() -> None:
    long_run = TOY.read_text().replace("duration_s = 5.0", "duration_s = 1e300")
    assert "duration_s: must be at most 1e+07, got 1e+300" in refused(long_run)
    text = TOY.read_text() + "[recorder]\nchunk_size = 9000000000000000000\n"
    assert "recorder.chunk_size: at most" in refused(text)


def check(capsys: pytest.CaptureFixture[str], path: Path) -> tuple[int, str]:
    code = cli.main(["check", str(path)])
    return code, capsys.readouterr().err


@pytest.mark.parametrize("text", [
    sil_with(IMU_TO_LOC, 'from = "/vehicle/imuu"\nto = "loc.imu"'),
    sil_with('params = { frame_rate_hz = 1.0 }', 'params = { frame_rate_hz = nan }'),
    SPLIT.replace("clock_leader = true\n", ""),
    SPLIT.replace('name = "ground"', 'name = "a..b"'),
], ids=["misspelt_topic", "nan", "no_leader", "dotted_part"])
def test_fsw_check_exits_2_naming_the_file(tmp_path: Path, capsys: pytest.CaptureFixture[str], text: str) -> None:
    path = tmp_path / "bad.toml"
    (tmp_path / "sil.toml").write_text(SIL.read_text())
    path.write_text(text)
    code, err = check(capsys, path)
    assert code == cli.EXIT_BAD_INPUT and f"{path}: " in err


def test_fsw_check_refuses_a_split_deployment_the_nodes_cannot_run(tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "split.toml"
    path.write_text(SPLIT.replace('backend = "zenoh"', 'backend = "inprocess"'))
    code, err = check(capsys, path)
    assert code == cli.EXIT_BAD_INPUT and "a split deployment ([[parts]]) runs its parts over zenoh" in err


def test_fsw_check_of_a_scenario_loads_its_deployment_with_the_scenario_parameters(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    scenario = tmp_path / "s.toml"
    scenario.write_text('[scenario]\nname = "s"\ndeployment = "bad_sil.toml"\n')
    (tmp_path / "bad_sil.toml").write_text(sil_with(IMU_TO_LOC, 'from = "/vehicle/imuu"\nto = "loc.imu"'))
    code, err = check(capsys, scenario)
    assert code == cli.EXIT_BAD_INPUT and "with this scenario's parameters" in err and "/vehicle/imuu" in err


def test_a_scenario_injecting_into_flight_components_needs_a_test_deployment(tmp_path):
    """`fsw check` refuses what the scheduler would silently refuse at run time: a component fault in a
    scenario whose deployment does not accept fault injection."""
    flat = (Path(__file__).resolve().parents[2] / "hil_sim/scenarios/flat.toml").read_text()
    fault = '\n[[faults]]\nkind = "component_crash"\ntarget = "loc"\nstart_s = 3.0\nid = "loc-crash"\n'
    refused = tmp_path / "refused.toml"
    refused.write_text(flat + fault)
    accepted = tmp_path / "accepted.toml"
    accepted.write_text(flat.replace('deployment = "sil"', 'deployment = "sil_test"') + fault)
    assert cli.main(["check", str(refused)]) == 2
    assert cli.main(["check", str(accepted)]) == 0
    assert cli.main(["run", "--scenario", str(refused), "--duration", "1", "--out", str(tmp_path / "r"),
                 "--no-progress"]) == 2
