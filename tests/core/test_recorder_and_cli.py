"""The toy deployment through `fsw run`: MCAP opens with the plain reader and every channel decodes from
its own schema; nothing is lost; the same seed gives identical payloads; exit codes and errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import jsonschema
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from fsw.cli import main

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
