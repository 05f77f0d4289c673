"""`fsw run --from FILE.mcap` (issue 21 item 2): a run rebuilt from its recording alone — the scenario file
deleted, another working directory — gives the same summary figures and a bit-identical /nav/pose, and
`fsw replay --resim` of either recording reproduces every flight output; a recording that lacks what a
rebuild needs is refused in one line naming what is missing."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from fsw.cli import main

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "hil_sim" / "scenarios" / "flat.toml"
DURATION_S = "2"
COMPARED_FIGURES = ("distance_m", "final_position_error_m", "position_error_pct", "max_position_error_m",
                    "goal_reached", "outcome", "collisions", "stops", "faults_injected", "faults_detected",
                    "mode_timeline", "messages_logged")


def _fsw(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "FSW_LOCAL_CONSOLE": "off"}
    return subprocess.run([sys.executable, "-m", "fsw.cli", *args], capture_output=True, text=True, cwd=cwd,
                          env=env, timeout=600)


def _messages(mcap: Path, topic: str) -> list[tuple[int, bytes]]:
    with mcap.open("rb") as f:
        return [(m.log_time, m.data) for _s, _c, m in make_reader(f).iter_messages(topics=[topic])]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 2 s run of a copy of the flat scenario, the copy deleted afterwards: only the recording holds it."""
    here = tmp_path_factory.mktemp("recorded")
    scenario = here / "flat_copy.toml"
    scenario.write_text(SCENARIO.read_text().replace('name = "flat"', 'name = "flat_copy"'))
    assert main(["run", "--scenario", str(scenario), "--duration", DURATION_S, "--out", str(here / "a"),
                 "--no-progress"]) in (0, 1)
    scenario.unlink()
    return here / "a"


@pytest.fixture(scope="module")
def rerun(recorded: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess[str]]:
    elsewhere = tmp_path_factory.mktemp("elsewhere")
    done = _fsw(["run", "--from", str(recorded / "telemetry.mcap"), "--out", "b", "--no-progress"], cwd=elsewhere)
    return elsewhere / "b", done


def test_a_rerun_from_the_recording_alone_gives_the_same_figures(recorded, rerun):
    out, done = rerun
    first = json.loads((recorded / "summary.json").read_text())
    assert done.returncode == first["exit_code"], done.stderr
    second = json.loads((out / "summary.json").read_text())
    for key in COMPARED_FIGURES:
        assert second[key] == first[key], key
    assert (second["scenario"], second["seed"], second["sim_time_s"]) == (first["scenario"], first["seed"], 2.0)
    assert second["messages_published"] == first["messages_published"]
    assert "rerun: same summary figures as the recorded run" in done.stdout
    assert "/nav/pose: bit-identical" in done.stdout
    assert (out / "recorded-inputs" / "flat_copy.toml").is_file()


def test_a_rerun_gives_a_bit_identical_nav_pose(recorded, rerun):
    out, _done = rerun
    poses = _messages(recorded / "telemetry.mcap", "/nav/pose")
    assert len(poses) > 50
    assert _messages(out / "telemetry.mcap", "/nav/pose") == poses


def test_resim_reproduces_the_rerun_in_another_directory(rerun, tmp_path):
    out, _done = rerun
    done = _fsw(["replay", "--resim", str(out / "telemetry.mcap")], cwd=tmp_path)
    assert done.returncode == 0, done.stdout + done.stderr


def test_from_refuses_options_that_would_change_the_recorded_run(recorded, capsys):
    assert main(["run", "--from", str(recorded / "telemetry.mcap"), "--seed", "3"]) == 2
    assert "--seed cannot be given with it" in capsys.readouterr().err


def test_a_recording_without_its_scenario_is_refused_naming_what_is_missing(tmp_path, capsys):
    old = tmp_path / "old.mcap"
    with old.open("wb") as f:
        writer = Writer(f)
        writer.start()
        writer.add_metadata("run", {"deployment": "sil", "seed": "1", "label": "flat",
                                    "deployment_toml": (ROOT / "fsw" / "deployments" / "toy.toml").read_text(),
                                    "overrides": json.dumps({"sim": {"scenario": "/elsewhere/flat.toml"}})})
        writer.finish()
    assert main(["run", "--from", str(old), "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "lacks" in err and "'duration_s'" in err and "the scenario file" in err and "/elsewhere/flat.toml" in err
    assert not (tmp_path / "b").exists()
