"""The toy deployment through `fsw run`: MCAP opens with the plain reader and every channel decodes from
its own schema; nothing is lost; the same seed gives identical payloads; exit codes and errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from fsw.cli import DEBUG_ENV, DEPLOYMENTS_DIR, main

REPO = Path(__file__).resolve().parents[2]


def run_toy(tmp_path: Path, seed: int, name: str) -> Path:
    out = tmp_path / name
    assert main(["run", "--deployment", "toy", "--seed", str(seed), "--out", str(out), "--no-progress"]) == 0
    return out


def payloads(mcap: Path) -> list[tuple[str, int, bytes]]:
    with mcap.open("rb") as f:
        reader = make_reader(f)
        return [(c.topic, m.log_time, m.data) for s, c, m in reader.iter_messages(log_time_order=True)
                if c.metadata.get("nondeterministic") != "true"]


def test_toy_run_writes_self_describing_mcap_and_complete_summary(tmp_path, capsys):
    out = run_toy(tmp_path, 1, "a")
    printed = capsys.readouterr().out
    assert str(out / "telemetry.mcap") in printed and str(out / "summary.json") in printed
    summary = json.loads((out / "summary.json").read_text())
    for key in ("scenario", "seed", "sim_time_s", "wall_time_s", "distance_m", "final_position_error_m",
                "position_error_pct", "max_position_error_m", "goal_reached", "collisions", "stops",
                "faults_injected", "faults_detected", "mode_timeline", "messages_published", "messages_logged",
                "deadline_misses"):
        assert key in summary, key
    assert summary["sim_time_s"] == 5.0 and summary["seed"] == 1
    assert summary["messages_logged"] == summary["messages_published"] > 1000
    counts: dict[str, int] = {}
    with (out / "telemetry.mcap").open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message in reader.iter_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            if channel.message_encoding == "json":
                assert schema.encoding == "jsonschema"
                jsonschema.validate(json.loads(message.data), json.loads(schema.data))
            else:
                assert (schema.name, schema.encoding) == ("foxglove.RawImage", "protobuf")
        images = list(reader.iter_decoded_messages(topics=["/camera/image"]))
    assert images[0][3].width == 128 and len(images[0][3].data) == 128 * 96
    assert counts["/counter/count"] == 500 and counts["/integrator/total"] == 50
    assert counts["/fsw/health"] == 5
    assert sum(counts.values()) == summary["messages_logged"]


def test_same_seed_identical_payloads_different_seed_differs(tmp_path):
    a = payloads(run_toy(tmp_path, 7, "a") / "telemetry.mcap")
    b = payloads(run_toy(tmp_path, 7, "b") / "telemetry.mcap")
    c = payloads(run_toy(tmp_path, 8, "c") / "telemetry.mcap")
    assert a == b
    assert a != c and len(a) == len(c)


def test_cli_help_lists_commands_and_bad_input_exit_code(tmp_path):
    result = subprocess.run([sys.executable, "-m", "fsw.cli", "--help"], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 0
    for command in ("run", "replay", "report", "campaign", "scenarios", "check"):
        assert command in result.stdout
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[[components]]\nname = "c"\ntype = "example.counter"\nparams = { increment = 1e9 }\n')
    result = subprocess.run([sys.executable, "-m", "fsw.cli", "check", str(bad)], capture_output=True, text=True,
                            cwd=REPO)
    assert result.returncode == 2
    assert "bad.toml" in result.stderr and "increment" in result.stderr and "Traceback" not in result.stderr
    assert main(["run", "--deployment", str(tmp_path / "missing.toml")]) == 2


def test_check_of_a_directory_is_bad_input_naming_it(tmp_path, capsys):
    assert main(["check", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert f"{tmp_path}: not a file" in err and "Traceback" not in err


def test_check_tells_a_deployment_from_a_scenario_by_its_tables_not_its_comments(tmp_path, capsys):
    fooled = tmp_path / "commented.toml"
    toy = (DEPLOYMENTS_DIR / "toy.toml").read_text()
    fooled.write_text("# like a [scenario] or a [world], but a deployment\n" + toy)
    assert main(["check", str(fooled)]) == 0
    assert "deployment 'toy' OK" in capsys.readouterr().out
    broken = tmp_path / "broken.toml"
    broken.write_text("name = [")
    assert main(["check", str(broken)]) == 2
    assert f"{broken}: not valid TOML" in capsys.readouterr().err


def test_file_system_errors_are_bad_input_and_anything_else_an_internal_error(monkeypatch, capsys):
    def denied(args: object) -> int:
        raise PermissionError(13, "Permission denied", "/data/telemetry.mcap")

    def broken(args: object) -> int:
        raise RuntimeError("the planner lost its map")

    monkeypatch.setattr("fsw.cli.cmd_scenarios", denied)
    assert main(["scenarios"]) == 2
    assert capsys.readouterr().err == "fsw scenarios: error: /data/telemetry.mcap: Permission denied\n"
    monkeypatch.setattr("fsw.cli.cmd_scenarios", broken)
    monkeypatch.delenv(DEBUG_ENV, raising=False)
    assert main(["scenarios"]) == 3
    err = capsys.readouterr().err
    assert err == (f"fsw scenarios: internal error: RuntimeError: the planner lost its map (set {DEBUG_ENV}=1 "
                   "for the traceback)\n")
    monkeypatch.setenv(DEBUG_ENV, "1")
    assert main(["scenarios"]) == 3
    err = capsys.readouterr().err
    assert "Traceback" in err and "the planner lost its map" in err


@pytest.mark.parametrize(("options", "expected"), [
    (["--duration", "-1"], "--duration: must be a finite number > 0, got -1.0"),
    (["--duration", "nan"], "--duration: must be a finite number > 0, got nan"),
    (["--duration", "inf"], "--duration: must be a finite number > 0, got inf"),
    (["--seed", "-1"], "--seed: must be >= 0, got -1"),
    (["--set", "nosuch.x=1"], "--set nosuch.x: no component 'nosuch' in deployment 'toy' (components: counter, "
                              "integrator, monitor, camera)"),
])
def test_bad_run_options_are_refused_before_running(tmp_path, capsys, options, expected):
    out = tmp_path / "run"
    assert main(["run", "--deployment", "toy", "--out", str(out), "--no-progress", *options]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()


def test_set_of_a_component_not_in_the_scenario_deployment_is_refused(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--scenario", "flat", "--out", str(out), "--no-progress", "--set",
                 "open_loop.speed_m_s=0.1"]) == 2
    assert "--set open_loop.speed_m_s: no component 'open_loop' in deployment 'sil' (components: sim," in (
        capsys.readouterr().err)
    assert not out.exists()


@pytest.mark.parametrize("driver", ["guidance", "open_loop"])
def test_set_of_the_scenario_simulator_and_driver_is_accepted_and_applied(driver):
    from fsw.deployment import load
    from fsw.run_command import check_set_targets
    from hil_sim.scenario import prepare_run

    prepared = prepare_run("flat", None)
    deployment = "sil" if driver == "guidance" else "sil_open_loop"
    user = {"sim": {"run_seed": 3}, driver: {"speed_m_s": 0.05}}
    for comp, values in user.items():
        prepared.overrides.setdefault(comp, {}).update(values)
    dep = load(DEPLOYMENTS_DIR / f"{deployment}.toml", overrides=prepared.overrides)
    check_set_targets(dep, user)
    assert dep.plan("sim").params.run_seed == 3  # type: ignore[attr-defined]
    assert dep.plan(driver).params.speed_m_s == 0.05  # type: ignore[attr-defined]


def test_usage_errors_of_commands_are_bad_input_when_run_as_a_module(tmp_path):
    result = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--deployment", "toy", "--seed", "-1",
                             "--out", str(tmp_path / "run")], capture_output=True, text=True, cwd=REPO)
    assert result.returncode == 2
    assert result.stderr == "fsw run: error: --seed: must be >= 0, got -1\n"
