"""SIGINT, SIGTERM and SIGHUP to a running `fsw run`: it stops, finalises the MCAP (the mcap library reads
it, summary section included), writes the summary, and exits 128 + the signal's number; in a split run
(`fsw node`) the signalled clock leader stops every part and the recording part's summary and exit code
say the run was interrupted. The tests wait for the processes to say they are stepping (a printed line),
never for a length of time."""

from __future__ import annotations

import json
import os
import re
import selectors
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parents[2]
STARTUP_LIMIT_S = 120.0
"""Upper bound for a run to start stepping, or to end after a signal, on a loaded machine (not a pause)."""


def read_until(proc: subprocess.Popen[bytes], text: str, limit_s: float = STARTUP_LIMIT_S) -> str:
    """Read the process's output until a line holds `text` (fails if it ends or `limit_s` passes first)."""
    assert proc.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + limit_s
    seen = b""
    while True:
        left = deadline - time.monotonic()
        assert left > 0 and selector.select(left), f"no line with {text!r} within {limit_s} s: {seen[-2000:]!r}"
        chunk = os.read(proc.stdout.fileno(), 65536)
        assert chunk, f"the run ended before printing {text!r}: {seen[-2000:]!r}"
        seen += chunk
        if text.encode() in seen:
            return seen.decode()


@pytest.mark.parametrize(("sig", "code"), [(signal.SIGTERM, 143), (signal.SIGHUP, 129), (signal.SIGINT, 130)])
def test_a_signal_stops_the_run_finalises_the_mcap_and_writes_the_summary(tmp_path, sig, code):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "fsw.cli", "run", "--deployment", "toy", "--duration", "1e6",
                             "--out", str(out), "--no-progress"], cwd=ROOT, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    try:
        read_until(proc, "toy: running")
        proc.send_signal(sig)
        rest = proc.communicate(timeout=STARTUP_LIMIT_S)[0].decode()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == code, rest
    summary = json.loads((out / "summary.json").read_text())
    assert summary["signal"] == sig.name and summary["exit_code"] == code
    assert summary["verdict"]["passed"] is False
    assert summary["verdict"]["reasons"][0].startswith(f"interrupted by {sig.name} at ")
    assert summary["stop_reason"] == f"signal {sig.name}"
    assert rest.strip().splitlines()[-1].startswith(f"FAILED: interrupted by {sig.name} at ")
    with (out / "telemetry.mcap").open("rb") as f:
        reader = make_reader(f)
        file_summary = reader.get_summary()
        assert file_summary is not None and file_summary.statistics is not None
        in_file = sum(1 for _ in reader.iter_messages())
    assert in_file == file_summary.statistics.message_count == summary["messages_logged"] > 0
    assert summary["messages_published"] == summary["messages_logged"]


def split_toy(tmp_path: Path) -> Path:
    """toy_split.toml on a free port, with a duration no test waits for."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    text = (ROOT / "fsw" / "deployments" / "toy_split.toml").read_text()
    text = re.sub(r"tcp/127\.0\.0\.1:\d+", f"tcp/127.0.0.1:{port}", text)
    text = re.sub(r"^duration_s = .*$", "duration_s = 1e6", text, flags=re.M)
    text = text.replace('rover_id = "toy"', f'rover_id = "sig{os.getpid()}"')
    path = tmp_path / "split.toml"
    path.write_text(text)
    return path


def test_sigterm_to_the_clock_leader_of_a_split_run_stops_it_and_the_ground_says_so(tmp_path):
    dep = split_toy(tmp_path)
    procs = {part: subprocess.Popen([sys.executable, "-m", "fsw.cli", "node", "--deployment", str(dep), "--part",
                                     part, *(["--out", str(tmp_path / "ground")] if part == "ground" else [])],
                                    cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
             for part in ("ground", "flight", "hw")}
    try:
        read_until(procs["hw"], "part hw: running")
        procs["hw"].send_signal(signal.SIGTERM)
        logs = {part: proc.communicate(timeout=STARTUP_LIMIT_S)[0].decode() for part, proc in procs.items()}
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    codes = {part: proc.returncode for part, proc in procs.items()}
    assert codes == {"hw": 143, "flight": 0, "ground": 143}, logs
    summary = json.loads((tmp_path / "ground" / "summary.json").read_text())
    assert summary["signal"] == "SIGTERM" and summary["interrupted_parts"] == [{"part": "hw", "signal": "SIGTERM"}]
    assert summary["parts_lost"] == [] and summary["exit_code"] == 143
    assert logs["ground"].strip().splitlines()[-1].startswith("FAILED: interrupted by SIGTERM at ")
    with (tmp_path / "ground" / "telemetry.mcap").open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        assert sum(1 for _ in reader.iter_messages()) == summary["messages_logged"] > 0
    assert summary["messages_logged"] == summary["messages_published"]
