"""Two split runs on one host never mix: each run has its own hub port, run id (in every key expression)
and credentials (fsw.bus_auth), so two `fsw node --all` runs of the same deployment file, same rover id,
started together, each record exactly what one process records. Parts started one by one meet in their
deployment's default run; a second copy of a running part is refused, a run whose parts are gone is
replaced; the last part to leave deletes the run's directory."""

from __future__ import annotations

import os
import re
import socket
import subprocess
import sys
from pathlib import Path

import pytest

from fsw import deployment as deployment_mod
from fsw.bus_auth import (
    RunDirError,
    create_run,
    default_run_dir,
    free_loopback_port,
    join_default_run,
    leave_default_run,
    load_run,
    make_private_dir,
)
from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.resim import _bytes
from fsw.telemetry_file import TelemetryFile

COMPARED = ("/counter/count", "/integrator/total", "/tlm/integrator", "/tlm/monitor", "/camera/image")
LIMIT_S = 180.0


def split_deployment(tmp_path: Path, duration: float) -> Path:
    text = (DEPLOYMENTS_DIR / "toy_split.toml").read_text()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration}", text, flags=re.M)
    path = tmp_path / "split.toml"
    path.write_text(text)
    return path


def outputs(mcap: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {t: [] for t in COMPARED}
    for topic, _, msg in TelemetryFile(mcap).iter_messages(topics=set(COMPARED)):
        out[topic].append(_bytes(msg))
    return out


def test_two_split_runs_started_together_each_produce_what_one_process_produces(tmp_path: Path) -> None:
    dep = split_deployment(tmp_path, 3.0)
    runs = [subprocess.Popen([sys.executable, "-m", "fsw.cli", "node", "--deployment", str(dep), "--all", "--out",
                              str(tmp_path / name)], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
            for name in ("a", "b")]
    logs = [proc.communicate(timeout=LIMIT_S)[0].decode() for proc in runs]
    for proc, log in zip(runs, logs, strict=True):
        assert proc.returncode == 0, log
    run_ids = {re.search(r"run (r[0-9a-f]+): hub (tcp/127\.0\.0\.1:\d+)", log).groups() for log in logs}  # type: ignore[union-attr]
    assert len({rid for rid, _ in run_ids}) == 2 and len({hub for _, hub in run_ids}) == 2
    single = tmp_path / "single"
    assert main(["run", "--deployment", "toy", "--duration", "3", "--out", str(single), "--no-progress"]) == 0
    expected = outputs(single / "telemetry.mcap")
    assert len(expected["/counter/count"]) == 300
    for name in ("a", "b"):
        recorded = outputs(tmp_path / name / "ground" / "telemetry.mcap")
        for topic in COMPARED:
            assert recorded[topic] == expected[topic], (name, topic)


def test_parts_started_one_by_one_share_their_deployments_run_and_a_second_copy_is_refused(
        tmp_path: Path) -> None:
    dep = deployment_mod.load(split_deployment(tmp_path, 1.0))
    first = join_default_run(dep, "ground")
    assert join_default_run(dep, "flight") == first
    with pytest.raises(RunDirError, match=r"part 'ground' of .* already runs"):
        join_default_run(dep, "ground")
    assert load_run(default_run_dir(dep)).run_id == first.run_id
    leave_default_run(dep, "ground")
    assert load_run(default_run_dir(dep)).run_id == first.run_id
    leave_default_run(dep, "flight")
    assert not default_run_dir(dep).exists()


def test_a_run_whose_parts_are_all_gone_is_replaced_by_a_new_one(tmp_path: Path) -> None:
    dep = deployment_mod.load(split_deployment(tmp_path, 1.0))
    old = join_default_run(dep, "ground")
    old_hw = old.credentials("hw")
    gone = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                          check=True)
    for part in ("ground", "flight"):
        (old.directory / f"{part}.pid").write_text(gone.stdout.strip())
    new = join_default_run(dep, "hw")
    assert new.run_id != old.run_id and new.credentials("hw") != old_hw
    assert (new.directory / "hw.pid").read_text() == str(os.getpid())
    assert not (new.directory / "ground.pid").exists()
    leave_default_run(dep, "hw")
    assert not new.directory.exists()


def test_parts_given_a_run_directory_and_an_endpoint_meet_there(tmp_path: Path) -> None:
    dep = split_deployment(tmp_path, 1.0)
    run = create_run(make_private_dir(tmp_path), ["hw", "flight", "ground"], rover_id="toy")
    endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
    assert endpoint != run.endpoint
    taken = socket.socket()  # the run file's port is busy: only --endpoint lets the hub listen
    taken.bind(("127.0.0.1", int(run.endpoint.rsplit(":", 1)[1])))
    taken.listen()
    procs = {part: subprocess.Popen([sys.executable, "-m", "fsw.cli", "node", "--deployment", str(dep), "--part",
                                     part, "--run", str(run.directory), "--endpoint", endpoint,
                                     *(["--out", str(tmp_path / "ground")] if part == "ground" else [])],
                                    stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for part in ("ground", "flight", "hw")}
    with taken:
        for part, proc in procs.items():
            log = proc.communicate(timeout=LIMIT_S)[0].decode()
            assert proc.returncode == 0, (part, log)
    assert len(outputs(tmp_path / "ground" / "telemetry.mcap")["/counter/count"]) == 100
