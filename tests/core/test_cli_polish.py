"""CLI polish (issue 21 item 4): `--version`; help on every option; scenario and deployment names wherever
files are taken; progress and status on stderr, results alone on stdout; an earlier run is not
overwritten without --force; numba compilation announced and kept out of the speed figures; `fsw check
FILE.mcap` reads a recording with the mcap library alone; the README names only what ships."""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.writer import Writer

import fsw.runtime
from fsw import provenance
from fsw.cli import DEPLOYMENTS_DIR, build_parser, main

ROOT = Path(__file__).resolve().parents[2]
CAMPAIGNS_DIR = ROOT / "fsw" / "campaigns"
RESULT_PREFIXES = ("telemetry: ", "summary:   ", "sim ", "PASSED", "FAILED")
"""What `fsw run` prints on stdout: where the outputs are, the one-line summary, the verdict."""


def test_version_names_the_package_version_and_the_commit(capsys):
    with pytest.raises(SystemExit) as stop:
        main(["--version"])
    assert stop.value.code == 0
    printed = capsys.readouterr().out.strip()
    assert printed == f"fsw (rover-fsw) {provenance.package_version()} at commit {provenance.source_commit()}"


def _walk(parser: argparse.ArgumentParser, path: str) -> list[str]:
    """`command option` of every argument (positional or optional) that has no help text, recursively."""
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if isinstance(action, argparse._SubParsersAction):
            helped = {choice.dest for choice in action._choices_actions if choice.help}
            missing += [f"{path} {name} (the command)" for name in action.choices if name not in helped]
            for name, sub in action.choices.items():
                missing += _walk(sub, f"{path} {name}")
            continue
        if not action.help or action.help == argparse.SUPPRESS:
            missing.append(f"{path} {'/'.join(action.option_strings) or action.dest}")
    return missing


def test_every_option_of_every_subcommand_has_help():
    assert _walk(build_parser(), "fsw") == []


@pytest.mark.parametrize(("name", "expected"), [
    ("flat", "scenario 'flat' OK"),
    ("drive", "scenario 'drive' OK"),
    ("toy", "deployment 'toy' OK"),
])
def test_check_takes_scenario_and_deployment_names(name, expected, capsys):
    assert main(["check", name]) == 0
    assert expected in capsys.readouterr().out


def test_a_name_that_is_neither_is_bad_input_listing_the_names(capsys):
    assert main(["check", "no_such_thing"]) == 2
    err = capsys.readouterr().err
    assert "no_such_thing" in err and "flat" in err and "drive" in err and "toy" in err


def test_campaign_and_node_get_files_for_names(monkeypatch):
    seen: dict[str, argparse.Namespace] = {}
    monkeypatch.setattr("fsw.campaign.main", lambda args: seen.setdefault("campaign", args) and 0)
    monkeypatch.setattr("fsw.node.main", lambda args: seen.setdefault("node", args) and 0)
    assert main(["campaign", "--scenario", "drive", "--matrix", "full", "--out", "unused"]) == 0
    assert main(["node", "--deployment", "toy_split", "--scenario", "flat", "--all"]) == 0
    assert seen["campaign"].scenario == str((CAMPAIGNS_DIR / "drive.toml").resolve())
    assert seen["campaign"].matrix == str((CAMPAIGNS_DIR / "full.toml").resolve())
    assert seen["node"].deployment == str((DEPLOYMENTS_DIR / "toy_split.toml").resolve())
    assert Path(seen["node"].scenario).name == "flat.toml" and Path(seen["node"].scenario).is_file()


def test_stdout_holds_only_the_result_lines_and_progress_goes_to_stderr(tmp_path):
    env = {**os.environ, "FSW_LOCAL_CONSOLE": "off"}
    done = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--deployment", "toy", "--out", str(tmp_path / "a")],
                          capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert done.returncode == 0, done.stderr
    lines = done.stdout.splitlines()
    assert lines and all(line.startswith(RESULT_PREFIXES) for line in lines), done.stdout
    assert "toy: running" in done.stderr
    assert "" not in done.stderr.splitlines(), "no bar (nor the blank line it leaves) where stderr is no terminal"


def test_an_earlier_run_is_not_overwritten_without_force(tmp_path, capsys):
    out = tmp_path / "run"
    args = ["run", "--deployment", "toy", "--out", str(out), "--no-progress"]
    assert main(args) == 0
    first = (out / "telemetry.mcap").read_bytes()
    capsys.readouterr()
    assert main(args) == 2
    err = capsys.readouterr().err
    assert str(out) in err and "telemetry.mcap" in err and "--force" in err
    assert (out / "telemetry.mcap").read_bytes() == first
    assert main([*args, "--force"]) == 0


JIT_COMPONENT = '''
from numba import njit
from fsw.component import Component, Output
from fsw.examples import Sample

@njit(cache=False)
def _double(x):
    return 2.0 * x

class Doubler(Component):
    """Emits a number doubled by a numba kernel, compiled on its first step."""
    rate_group = "fast"
    out = Output(Sample)

    def step(self, ctx):
        ctx.emit(self.out, Sample(value=_double(float(ctx.tick))))
'''


def test_numba_compilation_is_announced_once_and_kept_out_of_the_speed_figures(tmp_path, monkeypatch, capsys):
    numba_event = pytest.importorskip("numba.core.event")
    assert hasattr(fsw.runtime, "_compile_announced"), "fsw.runtime announces numba compilation"
    module = f"jit_doubler_{os.getpid()}"
    (tmp_path / f"{module}.py").write_text(JIT_COMPONENT)
    monkeypatch.syspath_prepend(str(tmp_path))
    deployment = tmp_path / "jit.toml"
    deployment.write_text(f'name = "jit"\nduration_s = 0.5\n'
                          f'[[rate_groups]]\nname = "fast"\nrate_hz = 100\n'
                          f'[[components]]\nname = "doubler"\ntype = "{module}:Doubler"\n')
    offset = [0.0]
    real = time.perf_counter
    monkeypatch.setattr(time, "perf_counter", lambda: real() + offset[0])

    class SlowCompile(numba_event.Listener):
        """Makes the compile look 1000 s long to the run's clock (listeners end in registration order)."""

        def on_start(self, event):
            pass

        def on_end(self, event):
            offset[0] += 1000.0

    listener = SlowCompile()
    numba_event.register("numba:compile", listener)
    monkeypatch.setattr(fsw.runtime, "_compile_announced", False)
    try:
        assert main(["run", "--deployment", str(deployment), "--out", str(tmp_path / "run"), "--no-progress"]) == 0
    finally:
        numba_event.unregister("numba:compile", listener)
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["compile_s"] >= 1000.0
    assert summary["wall_time_s"] < 1000.0
    assert summary["realtime_factor"] > 0.5 / 1000.0
    err = capsys.readouterr().err
    assert err.count("compiling numba kernels (first run only: cached in") == 1


def test_compile_timer_counts_outermost_compiles_once(monkeypatch):
    now = [0.0]
    said: list[str] = []
    timer = fsw.runtime.CompileTimer(announce=said.append, clock=lambda: now[0])
    monkeypatch.setattr(fsw.runtime, "_compile_announced", False)
    timer.on_start(None)
    now[0] = 1.0
    timer.on_start(None)
    now[0] = 3.0
    timer.on_end()
    now[0] = 4.0
    timer.on_end()
    assert (timer.total_s, timer.compiles) == (4.0, 1)
    assert len(said) == 1 and "compiling numba kernels" in said[0]


def test_check_of_a_recording_reads_it_with_the_mcap_library(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["run", "--deployment", "toy", "--out", str(out), "--no-progress"]) == 0
    capsys.readouterr()
    assert main(["check", str(out / "telemetry.mcap")]) == 0
    printed = capsys.readouterr().out
    assert "/camera/image  protobuf  foxglove.RawImage (protobuf)  50 messages" in printed
    assert "/counter/count  json  fsw.examples.Sample (jsonschema)  500 messages" in printed
    assert printed.rstrip().splitlines()[-1].startswith("OK: every channel decodes")


def _write_mcap(path: Path, schema_encoding: str, schema: dict[str, object], message: bytes) -> None:
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        sid = writer.register_schema("test.Thing", schema_encoding, json.dumps(schema).encode())
        cid = writer.register_channel("/thing", "json", sid)
        writer.add_message(cid, log_time=1, data=message, publish_time=1)
        writer.finish()


@pytest.mark.parametrize(("encoding", "message", "problem"), [
    ("jsonschema", b'{"y": 1}', "missing required field 'x'"),
    ("jsonschema", b'{"x": "one"}', "$.x: expected number, got str"),
    ("jsonschema", b'{"x": 1', "does not parse as JSON"),
    ("", b'{"x": 1}', "is not self-describing"),
])
def test_check_of_a_recording_fails_on_what_an_outside_tool_cannot_decode(tmp_path, capsys, encoding, message,
                                                                           problem):
    path = tmp_path / "bad.mcap"
    _write_mcap(path, encoding, {"type": "object", "properties": {"x": {"type": "number"}}, "required": ["x"]},
                message)
    assert main(["check", str(path)]) == 1
    printed = capsys.readouterr().out
    assert problem in printed and "FAILED: 1 channels with problems (/thing)" in printed


def test_readme_names_only_what_ships():
    readme = (ROOT / "README.md").read_text()
    assert "../shared" not in readme and "shared/checks" not in readme
    assert "fsw check runs/default-1/telemetry.mcap" in readme
    assert "--scenario fsw/campaigns/" not in readme and "fsw campaign --scenario drive" in readme


def test_check_of_a_recording_cut_short_reads_what_it_can_and_fails(truncated_toy_mcap, capsys):
    assert main(["check", str(truncated_toy_mcap)]) == 1
    printed = capsys.readouterr().out
    assert "no readable summary" in printed and "/counter/count  json  fsw.examples.Sample" in printed


def test_the_recording_check_follows_refs_unions_and_maps():
    from fsw.mcap_check import schema_problem

    schema = {"$defs": {"P": {"type": "object", "properties": {"x": {"anyOf": [{"type": "number"}, {"type": "null"}]}},
                              "required": ["x"]}},
              "type": "object", "properties": {"p": {"$ref": "#/$defs/P"}, "v": {"type": "array",
                                                                                 "items": {"type": "integer"}}},
              "additionalProperties": {"type": "string"}}
    assert schema_problem({"p": {"x": None}, "v": [1, 2], "extra": "s"}, schema, schema) is None
    assert schema_problem({"p": {"x": "a"}}, schema, schema) == "$.p.x: expected number, got str"
    assert schema_problem({"p": {}}, schema, schema) == "$.p: missing required field 'x'"
    assert schema_problem({"p": {"x": 1}, "v": [1, 2.5]}, schema, schema) == "$.v[1]: expected integer, got float"
    assert schema_problem({"p": {"x": 1}, "extra": 3}, schema, schema) == "$.extra: expected string, got int"
