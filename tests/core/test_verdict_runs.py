"""Whole runs through the CLI (`fsw run`) exit with their verdict: 0 when the run passed its checks, 1
after a collision, a missed goal, a component left FAILED, or a message published and not logged; the
summary holds the verdict and the last printed line states it. Message counts are checked against the
MCAP file as the mcap library reads it, so a summary or recorder that claims more than the file holds
fails here."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.component import Component, Output
from fsw.context import StepContext
from fsw.messages import Message
from hil_sim.scenario import SCENARIO_DIR

FLAT = (SCENARIO_DIR / "flat.toml").read_text()


class Unencodable(Message, frozen=True, kw_only=True):
    """A message whose payload JSON cannot hold: the recorder cannot write it."""

    payload: Any = None


class UnencodablePublisher(Component):
    """Publishes one message the recorder cannot encode every step."""

    rate_group = "slow"
    blob = Output(Unencodable)

    def step(self, ctx: StepContext) -> None:
        ctx.emit(self.blob, Unencodable(payload=object()))


def run(capsys: pytest.CaptureFixture[str], *args: str) -> tuple[int, dict[str, Any], str]:
    """`fsw run ARGS --no-progress`: exit code, summary.json, last printed line."""
    out = Path(args[args.index("--out") + 1])
    code = main(["run", *args, "--no-progress"])
    last_line = capsys.readouterr().out.strip().splitlines()[-1]
    summary: dict[str, Any] = json.loads((out / "summary.json").read_text())
    assert summary["exit_code"] == code
    assert last_line.startswith("PASSED: " if summary["verdict"]["passed"] else "FAILED: ")
    assert last_line.split(": ", 1)[1] == "; ".join(summary["verdict"]["reasons"])
    return code, summary, last_line


def messages_in_file(mcap: Path) -> int:
    with mcap.open("rb") as f:
        reader = make_reader(f)
        return sum(1 for _ in reader.iter_messages())


def scenario(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(text.replace('name = "flat"', f'name = "{name}"'))
    return path


def open_loop_flat(extra: str = "", deployment: str = "sil_open_loop") -> str:
    return FLAT.replace('deployment = "sil"', f'deployment = "{deployment}"') + extra


def test_a_goal_reached_exits_0_and_says_so(tmp_path, capsys):
    code, summary, line = run(capsys, "--scenario", str(scenario(tmp_path, "flat_ok", open_loop_flat())),
                              "--out", str(tmp_path / "run"))
    assert code == 0 and summary["goal_reached"] and line == "PASSED: goal reached"
    assert summary["verdict"] == {"passed": True, "reasons": ["goal reached"]}


def test_a_collision_exits_1_and_names_the_rock(tmp_path, capsys):
    rock = "\n[[world.rocks]]\nx = 1.0\ny = 0.0\ndiameter_m = 0.5\nheight_m = 0.5\n"
    path = scenario(tmp_path, "into_a_rock", open_loop_flat(rock).replace("[goal]\nx = 1.2", "[goal]\nx = 2.0"))
    code, summary, line = run(capsys, "--scenario", str(path), "--out", str(tmp_path / "run"))
    assert code == 1 and summary["collisions"] >= 1
    assert line.startswith("FAILED: collision with a 0.50 m rock at (1.0, 0.0) at ")
    assert "goal not reached" in line


def test_a_missed_goal_exits_1(tmp_path, capsys):
    path = scenario(tmp_path, "flat_short", open_loop_flat())
    code, summary, _ = run(capsys, "--scenario", str(path), "--duration", "2", "--out", str(tmp_path / "run"))
    assert code == 1 and not summary["goal_reached"] and summary["collisions"] == 0
    assert summary["verdict"]["reasons"] == [f"goal not reached ({summary['goal_distance_m']:.1f} m from the goal, "
                                             f"time limit 2.0 s)"]


def test_a_component_left_failed_after_its_restarts_exits_1(tmp_path, capsys):
    deployment = tmp_path / "with_counter.toml"
    deployment.write_text((DEPLOYMENTS_DIR / "sil_open_loop.toml").read_text().replace(
        "health_period_s = 1.0\n", "health_period_s = 1.0\ntest_deployment = true\nallow_fault_injection = true\n", 1)
        + """
[[components]]
name = "counter"
type = "example.counter"
group = "slow"
restart = { mode = "on_failure", max_restarts = 1, delay_s = 0.1 }
""")
    crash = '\n[[faults]]\nkind = "component_crash"\ntarget = "counter"\nstart_s = 1.0\n'
    path = scenario(tmp_path, "counter_crash", open_loop_flat(crash, deployment=str(deployment)))
    code, summary, line = run(capsys, "--scenario", str(path), "--out", str(tmp_path / "run"))
    assert code == 1 and summary["goal_reached"]
    assert summary["components"]["counter"]["state"] == "FAILED"
    assert line.startswith("FAILED: component 'counter' left FAILED after 1 restart (InjectedCrash: ")
    (fault,) = summary["faults_detected"]
    assert fault["detected"] and fault["detected_by"] == "framework" and fault["component"] == "counter"


def test_the_toy_run_passes_and_logs_every_message_it_publishes(tmp_path, capsys):
    code, summary, line = run(capsys, "--deployment", "toy", "--duration", "1", "--out", str(tmp_path / "run"))
    assert code == 0 and line == "PASSED: ran to its end (1.0 s, no goal)"
    in_file = messages_in_file(tmp_path / "run" / "telemetry.mcap")
    assert in_file == summary["messages_logged"] == summary["messages_published"] > 0


def test_a_message_published_and_not_logged_exits_1_and_the_counts_match_the_file(tmp_path, capsys, monkeypatch):
    monkeypatch.syspath_prepend(str(Path(__file__).parent))
    deployment = tmp_path / "toy_blob.toml"
    deployment.write_text((DEPLOYMENTS_DIR / "toy.toml").read_text()
                          + '\n[[components]]\nname = "blob"\ntype = "test_verdict_runs:UnencodablePublisher"\n')
    code, summary, line = run(capsys, "--deployment", str(deployment), "--duration", "1", "--out",
                              str(tmp_path / "run"))
    blobs = summary["components"]["blob"]["steps"]
    assert code == 1 and blobs == 10
    in_file = messages_in_file(tmp_path / "run" / "telemetry.mcap")
    assert summary["messages_logged"] == in_file
    assert summary["messages_published"] - summary["messages_excluded"] - summary["messages_logged"] == blobs
    assert summary["messages_lost"] == blobs
    assert line == f"FAILED: {blobs} messages published and not logged (recorder errors: encode {blobs})"
