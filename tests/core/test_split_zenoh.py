"""Split deployment over zenoh on 127.0.0.1: three processes give the single-process result; a killed
flight process is reported by the ground and the telemetry written so far is readable (how fast it is
reported is measured by bench/bench_zenoh.py --kill, not here)."""

from __future__ import annotations

import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message
from mcap.stream_reader import StreamReader

from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.node import PeerWatch, wait_for_peers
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


def read_until(proc: subprocess.Popen[str], text: str) -> None:
    """Read the process's output until a line holds `text` (blocking; fails if the process exits first)."""
    assert proc.stdout is not None
    line = ""
    while text not in line:
        line = proc.stdout.readline()
        assert line, f"process exited before printing {text!r}"


def recorded_count(path: Path, topic: str) -> int:
    """Messages on `topic` in the complete records another process has written to `path` so far."""
    channel_ids: set[int] = set()
    count = 0
    if not path.exists():
        return 0
    with path.open("rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Channel) and record.topic == topic:
                    channel_ids.add(record.id)
                elif isinstance(record, Message) and record.channel_id in channel_ids:
                    count += 1
        except (EndOfFile, McapError, struct.error, ValueError):
            pass
    return count


def wait_for_recorded(path: Path, topic: str, count: int, timeout_s: float) -> None:
    """Wait until another process has recorded `count` messages on `topic` (a count, not a file size)."""
    deadline = time.monotonic() + timeout_s
    pause = threading.Event()
    while recorded_count(path, topic) < count:
        assert time.monotonic() < deadline, f"{path} did not hold {count} {topic} messages within {timeout_s} s"
        pause.wait(0.1)


@pytest.mark.slow
def test_killed_flight_process_is_reported_and_the_telemetry_so_far_is_readable(tmp_path):
    dep = split_deployment(tmp_path, 600.0)
    ground = node(dep, "ground", "--out", str(tmp_path / "ground"))
    flight = node(dep, "flight")
    hw = node(dep, "hw")
    read_until(ground, "peers up: flight, hw")
    wait_for_recorded(tmp_path / "ground" / "telemetry.mcap", "/counter/count", 150, timeout_s=120.0)
    assert flight.poll() is None and hw.poll() is None
    flight.send_signal(signal.SIGKILL)
    read_until(ground, "node 'flight' lost")
    assert hw.wait(timeout=30) != 0, hw.stdout.read() if hw.stdout else ''
    assert ground.wait(timeout=30) == 1
    summary = json.loads((tmp_path / "ground" / "summary.json").read_text())
    assert "flight" in [lost["node"] for lost in summary["nodes_lost"]]
    assert summary["parts_lost"] == ["flight"]
    assert summary["verdict"]["reasons"] == ["part 'flight' did not finish the run"]
    tf = TelemetryFile(tmp_path / "ground" / "telemetry.mcap")
    assert sum(1 for _ in tf.iter_messages(topics={"/counter/count"})) > 100


class FakeLiveliness:
    """Stands in for ZenohBus.watch_liveliness: the test plays the token changes."""

    def __init__(self) -> None:
        self.on_change: Callable[[str, bool], None] = lambda node, up: None

    def watch_liveliness(self, on_change: Callable[[str, bool], None]) -> object:
        self.on_change = on_change
        return object()


def test_peer_watch_logs_each_loss_with_its_time_and_ignores_its_own_token(capsys):
    bus = FakeLiveliness()
    now = [10.0]
    watch = PeerWatch(bus, {"flight", "hw"}, clock=lambda: now[0], own="ground")  # type: ignore[arg-type]
    lost: list[str] = []
    watch.on_lost.append(lost.append)
    assert not wait_for_peers("ground", watch, timeout_s=0.0)
    assert "peers did not come up within 0 s: flight, hw" in capsys.readouterr().out
    for node_name in ("ground", "flight", "hw"):
        bus.on_change(node_name, True)
    assert watch.alive == {"flight", "hw"}
    assert wait_for_peers("ground", watch, timeout_s=0.0)
    assert "part ground: peers up: flight, hw" in capsys.readouterr().out
    now[0] = 12.5
    bus.on_change("flight", False)
    bus.on_change("flight", False)
    bus.on_change("ground", False)
    assert watch.lost == [("flight", 12.5)] and lost == ["flight"] and watch.alive == {"hw"}
    assert "node 'flight' lost (liveliness token gone)" in capsys.readouterr().out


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


def test_fsw_node_refuses_bad_seed_and_duration_before_launching(tmp_path, capsys):
    dep = split_deployment(tmp_path, 1.0)
    out = tmp_path / "never"
    assert main(["node", "--deployment", str(dep), "--all", "--seed", "-1", "--out", str(out)]) == 2
    assert "--seed: must be >= 0, got -1" in capsys.readouterr().err
    assert main(["node", "--deployment", str(dep), "--part", "hw", "--duration", "nan"]) == 2
    assert "--duration: must be a finite number > 0, got nan" in capsys.readouterr().err
    assert not out.exists()
