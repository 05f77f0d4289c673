"""Split deployment over zenoh on 127.0.0.1: three processes give the single-process result; a killed
flight process is reported by the ground within 1 s and the telemetry written so far is readable."""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.resim import _bytes
from fsw.telemetry_file import TelemetryFile

COMPARED = ("/counter/count", "/integrator/total", "/tlm/integrator", "/tlm/monitor", "/camera/image")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def split_deployment(tmp_path: Path, duration: float) -> Path:
    text = (DEPLOYMENTS_DIR / "toy_split.toml").read_text()
    text = re.sub(r"tcp/127\.0\.0\.1:\d+", f"tcp/127.0.0.1:{free_port()}", text)
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration}", text, flags=re.M)
    text = text.replace('rover_id = "toy"', f'rover_id = "t{os.getpid()}"')
    path = tmp_path / "split.toml"
    path.write_text(text)
    return path


def node(dep: Path, part: str, *extra: str) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "fsw.cli", "node", "--deployment", str(dep), "--part", part,
                             *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def outputs(mcap: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {t: [] for t in COMPARED}
    for topic, _, msg in TelemetryFile(mcap).iter_messages(topics=set(COMPARED)):
        out[topic].append(_bytes(msg))
    return out


def test_three_processes_match_the_single_process_run(tmp_path):
    dep = split_deployment(tmp_path, 3.0)
    ground = node(dep, "ground", "--out", str(tmp_path / "ground"))
    flight = node(dep, "flight")
    hw = node(dep, "hw")
    for p in (hw, flight, ground):
        assert p.wait(timeout=60) == 0, p.stdout.read() if p.stdout else ""
    single = tmp_path / "single"
    assert main(["run", "--deployment", "toy", "--duration", "3", "--out", str(single), "--no-progress"]) == 0
    split_out = outputs(tmp_path / "ground" / "telemetry.mcap")
    single_out = outputs(single / "telemetry.mcap")
    assert len(split_out["/counter/count"]) == 300 and len(split_out["/integrator/total"]) == 30
    for topic in COMPARED:
        assert split_out[topic] == single_out[topic], topic


@pytest.mark.slow
def test_killed_flight_process_is_reported_within_a_second(tmp_path):
    dep = split_deployment(tmp_path, 600.0)
    ground = node(dep, "ground", "--out", str(tmp_path / "ground"))
    flight = node(dep, "flight")
    hw = node(dep, "hw")
    time.sleep(4.0)
    assert flight.poll() is None and hw.poll() is None
    killed_at = time.monotonic()
    flight.send_signal(signal.SIGKILL)
    assert ground.stdout is not None
    line = ""
    while "node 'flight' lost" not in line:
        line = ground.stdout.readline()
        assert line, "ground exited without reporting the lost node"
    latency = time.monotonic() - killed_at
    assert latency < 1.0, latency
    hw.wait(timeout=30)
    ground.wait(timeout=30)
    tf = TelemetryFile(tmp_path / "ground" / "telemetry.mcap")
    assert sum(1 for _ in tf.iter_messages(topics={"/counter/count"})) > 100


def test_fsw_node_all_launches_every_part_and_the_ground_records(tmp_path):
    dep = split_deployment(tmp_path, 2.0)
    out = tmp_path / "all"
    assert main(["node", "--deployment", str(dep), "--all", "--out", str(out)]) == 0
    assert {p.name for p in out.iterdir() if p.suffix == ".log"} == {"ground.log", "flight.log", "hw.log"}
    recorded = outputs(out / "ground" / "telemetry.mcap")
    assert len(recorded["/counter/count"]) == 200


def test_fsw_node_needs_a_part_or_all(tmp_path, capsys):
    dep = split_deployment(tmp_path, 1.0)
    with pytest.raises(SystemExit):
        main(["node", "--deployment", str(dep)])
    assert main(["node", "--deployment", str(dep), "--all"]) == 2
    assert "--out DIR is required" in capsys.readouterr().err
