"""The operator's console end to end: `fsw keys` through the CLI, and `fsw command` against a real
`fsw run` subprocess over its printed 127.0.0.1 endpoint, with attackers in separate processes (no
credentials, the wrong key, a flood, a replay after the rover restarts). Waits on printed lines and
responses, never on the clock."""

from __future__ import annotations

import json
import os
import queue
import re
import signal
import stat
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from fsw.cli import main
from fsw.console import ConsoleLink, sequence_file_for
from fsw.keys import GroundSequence, list_keys, read_key
from fsw.msgs.core import Command
from fsw.security import sign_command
from fsw.telemetry_file import TelemetryFile

REPO = Path(__file__).resolve().parents[2]
TOY = REPO / "fsw" / "deployments" / "toy.toml"
LINE_TIMEOUT_S = 120.0
"""A guard only: the tests wait for lines and responses, and fail if one never comes."""


@pytest.fixture
def env(tmp_path) -> dict[str, str]:
    """The environment of every process here: keys under the test's folder, the console allowed."""
    values = {k: v for k, v in os.environ.items() if k != "FSW_LOCAL_CONSOLE"}
    values["XDG_CONFIG_HOME"] = str(tmp_path / "config")
    return values


# -- fsw keys --------------------------------------------------------------------------------------------


def test_fsw_keys_make_list_rotate_revoke(tmp_path, capsys):
    path = tmp_path / "keys" / "ground.toml"
    assert main(["keys", "make", str(path), "--session", "ground1"]) == 0
    made = capsys.readouterr().out
    assert stat.S_IMODE(path.stat().st_mode) == 0o600 and "session ground1: key " in made
    (first,) = list_keys(path)
    assert first.fingerprint in made
    assert main(["keys", "make", str(path), "--session", "ground1"]) == 2
    assert "already has a key" in capsys.readouterr().err
    assert main(["keys", "rotate", str(path), "--session", "ground1"]) == 0
    (rotated,) = list_keys(path)
    assert rotated.fingerprint != first.fingerprint and rotated.fingerprint in capsys.readouterr().out
    assert main(["keys", "make", str(path), "--session", "ground2"]) == 0
    assert main(["keys", "revoke", str(path), "--session", "ground1"]) == 0
    capsys.readouterr()
    assert main(["keys", "list", str(path)]) == 0
    listing = capsys.readouterr().out.splitlines()
    assert listing[0].startswith("ground2  ") and listing[1] == "ground1  revoked"
    assert main(["keys", "rotate", str(path), "--session", "ground1"]) == 2
    assert "is revoked" in capsys.readouterr().err


@pytest.mark.parametrize("argv, words", [
    (["keys", "make", str(REPO / "tmp_ground_key.toml"), "--session", "g"], "inside the source checkout"),
    (["keys", "make", "{tmp}/k.toml"], "needs --session"),
    (["keys", "make", "{tmp}/k.toml", "--session", "bad name"], "is not 1-64"),
    (["keys", "list", "{tmp}/missing.toml"], "cannot read keys file"),
    (["command", "--key", "{tmp}/missing.toml", "--endpoint", "tcp/127.0.0.1:9", "fsw.NOOP"], "cannot read keys"),
    (["command", "--key", "k", "--endpoint", "udp/127.0.0.1:9", "fsw.NOOP"], "expected tcp/HOST:PORT"),
    (["command", "--key", "k", "--endpoint", "tcp/127.0.0.1:9", "fsw.GET_PARAMS", "component"], "NAME=VALUE"),
    (["command", "--key", "k", "--endpoint", "tcp/127.0.0.1:9", "get_params"], "expected COMPONENT.NAME"),
])
def test_bad_input_exits_2_with_the_reason(tmp_path, capsys, argv, words):
    assert main([a.replace("{tmp}", str(tmp_path)) for a in argv]) == 2
    assert words in capsys.readouterr().err
    assert not (REPO / "tmp_ground_key.toml").exists()


SEQUENCE = """
[[commands]]
at_s = 0.0
opcode = "fsw.NOOP"

[[commands]]
at_s = 0.5
opcode = "counter.RESET"
args = { value = 7.0 }
"""


@pytest.mark.parametrize("edit, words", [
    (("fsw.NOOP", "noop"), "commands[0]: opcode 'noop': expected COMPONENT.NAME"),
    (("at_s = 0.5", "at_s = -1.0"), "Expected `float` >= 0.0"),
    (("at_s = 0.0", "at_s = 1.0"), "commands[1]: at_s 0.5 is before the previous command's 1.0"),
    (("value = 7.0", "value = nan"), "commands[1].args.value: nan has no canonical encoding"),
    (("opcode = \"fsw.NOOP\"", "opcode = \"fsw.NOOP\"\nwhen = 3"), "unknown field `when`"),
    (("[[commands]]", "[[orders]]"), "unknown field `orders`"),
])
def test_a_sequence_is_checked_before_anything_is_sent(tmp_path, capsys, edit, words):
    path = tmp_path / "seq.toml"
    path.write_text(SEQUENCE.replace(*edit, 1))
    # the sequence is checked before the key is read or the endpoint tried (neither exists here)
    assert main(["command", "--key", str(tmp_path / "k.toml"), "--endpoint", "tcp/127.0.0.1:9", "--seq",
                 str(path)]) == 2
    err = capsys.readouterr().err
    assert words in err and str(path) in err


# -- a real rover ------------------------------------------------------------------------------------------


class RoverProcess:
    """`fsw run` of a deployment in real time, in its own process; its stdout read line by line."""

    def __init__(self, deployment: Path, out: Path, env: dict[str, str]) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "fsw.cli", "run", "--deployment", str(deployment), "--realtime", "--duration",
             "600", "--no-progress", "--out", str(out)], cwd=REPO, env=env, stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT, text=True)
        self.out = out
        self.lines: queue.Queue[str] = queue.Queue()
        self.log: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()
        console = self.wait_for("console: tcp/")
        match = re.search(r"console: (tcp/127\.0\.0\.1:\d+) \(rover (\w+)\); key: (\S+)", console)
        assert match is not None, console
        self.endpoint, self.rover, self.key = match[1], match[2], Path(match[3])
        self.wait_for(": running")

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, text: str) -> str:
        while True:
            try:
                line = self.lines.get(timeout=LINE_TIMEOUT_S)
            except queue.Empty:
                raise AssertionError(f"no line with {text!r}; output so far: {self.log}") from None
            self.log.append(line)
            if text in line:
                return line

    def stop(self) -> int:
        self.proc.send_signal(signal.SIGTERM)
        self.wait_for("telemetry:")
        return self.proc.wait(timeout=LINE_TIMEOUT_S)


def fsw_command(env: dict[str, str], *argv: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "fsw.cli", "command", *argv], cwd=REPO, env=env,
                          capture_output=True, text=True, timeout=LINE_TIMEOUT_S)


ATTACKER = """
import json, sys
from fsw.console import ConsoleLink
from fsw.keys import read_key
from fsw.msgs.core import Command
from fsw.security import sign_command
import time
endpoint, rover, key_file, flood = sys.argv[1], sys.argv[2], sys.argv[3], int(sys.argv[4])
link = ConsoleLink(endpoint)
_, now = link.rover_clock(rover, time.monotonic() + 60)
wrong = bytes(32)
for i in range(flood):
    forged = sign_command(wrong, "console", rover, "fsw.DISABLE", {"component": "counter"}, 10**6 + i,
                          now + 10**10) if i % 2 else Command(opcode="fsw.DISABLE", args={"component": "counter"},
                                                              cmd_seq=10**6 + i)
    link.send(forged, rover)
last = None
if key_file != "-":
    session, key = read_key(key_file)
    last = sign_command(key, session, rover, "fsw.GET_PARAMS", {"component": "counter"}, int(sys.argv[5]),
                        now + 10**10, cmd_seq=424242)
else:
    last = Command(opcode="fsw.DISABLE", args={"component": "counter"}, cmd_seq=424242)
link.send(last, rover)
response = link.await_response(last, time.monotonic() + 60)
print(json.dumps({"status": response.status if response else None,
                  "message": response.message if response else None}))
link.close()
"""


def attack(env: dict[str, str], rover: RoverProcess, *, flood: int, key: str = "-", seq: int = 0) -> dict[str, Any]:
    run = subprocess.run([sys.executable, "-c", ATTACKER, rover.endpoint, rover.rover, key, str(flood), str(seq)],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=LINE_TIMEOUT_S)
    assert run.returncode == 0, run.stderr
    result: dict[str, Any] = json.loads(run.stdout.strip().splitlines()[-1])
    return result


def security_counters(out: Path) -> dict[str, Any]:
    frames = [json.loads(data) for _, _, _, _, data in TelemetryFile(out / "telemetry.mcap")
              .iter_records(["/tlm/fsw.security"])]
    return dict(frames[-1]["values"])


def stamp_ns(event: dict[str, Any]) -> int:
    return int(event["timestamp"]["sec"]) * 10**9 + int(event["timestamp"]["nsec"])


def events(out: Path, event_id: str) -> list[dict[str, Any]]:
    found = [json.loads(data) for _, _, _, _, data in TelemetryFile(out / "telemetry.mcap")
             .iter_records(["/fsw/events"])]
    return [e for e in found if e["event_id"] == event_id]


@pytest.mark.slow
def test_fsw_command_against_a_running_rover_and_the_attackers(tmp_path, env):
    rover = RoverProcess(TOY, tmp_path / "run", env)
    try:
        assert rover.key.is_relative_to(Path(env["XDG_CONFIG_HOME"])) and rover.rover == "rover0"
        ok = fsw_command(env, "--key", str(rover.key), "--endpoint", rover.endpoint, "fsw.GET_PARAMS",
                         "component=counter")
        assert ok.returncode == 0, ok.stderr
        assert ok.stdout.startswith('OK fsw.GET_PARAMS #1: {"increment":0.5,"noise":0.1}')
        assert "command_executed" in ok.stdout and "from session 'console'" in ok.stdout
        # with credentials but the wrong key: a key of the same session made elsewhere
        wrong_key = tmp_path / "elsewhere" / "wrong.toml"
        assert main(["keys", "make", str(wrong_key), "--session", "console"]) == 0
        GroundSequence(sequence_file_for(wrong_key)).next("console", at_least=100)   # above the rover's mark
        wrong = fsw_command(env, "--key", str(wrong_key), "--endpoint", rover.endpoint, "fsw.DISABLE",
                            "component=counter")
        assert wrong.returncode == 1 and wrong.stdout.startswith("UNAUTHORISED fsw.DISABLE #101: bad_signature")
        # with no credentials at all, from a raw zenoh session
        assert attack(env, rover, flood=0) == {"status": "UNAUTHORISED",
                                               "message": "unsigned: command has no signature"}
        # flooding: 1,000 forgeries, then the operator's valid command, all from one other process
        flooded = attack(env, rover, flood=1000, key=str(rover.key), seq=GroundSequence(
            sequence_file_for(rover.key)).next("console"))
        assert flooded["status"] == "OK" and '"increment":0.5' in flooded["message"]
        # live fault injection is refused in a deployment that is not marked for testing
        fault = fsw_command(env, "--key", str(rover.key), "--endpoint", rover.endpoint, "fsw.INJECT_FAULT",
                            "component=counter", "kind=crash")
        assert fault.returncode == 1 and "not marked for testing" in fault.stdout
        # a time-tagged sequence, released at its rover times
        sequence = tmp_path / "seq.toml"
        sequence.write_text(SEQUENCE)
        ran = fsw_command(env, "--key", str(rover.key), "--endpoint", rover.endpoint, "--seq", str(sequence))
        assert ran.returncode == 0, ran.stdout + ran.stderr
        released = re.findall(r"^\[\+([\d.]+) s, rover ([\d.]+) s\] (.*)$", ran.stdout, re.MULTILINE)
        assert [(tag, line) for tag, _, line in released] == [
            ("0", "OK fsw.NOOP #4: no-op"), ("0.5", "OK counter.RESET #5: count reset to 7.0")]
        assert float(released[1][1]) - float(released[0][1]) >= 0.5           # released at its time tag
        assert ran.stdout.splitlines()[-1].endswith("2 of 2 commands OK")
    finally:
        code = rover.stop()
    assert code == 143
    assert not rover.key.exists() and not sequence_file_for(rover.key).exists()   # gone with the run
    assert not list(rover.key.parent.iterdir())
    counters = security_counters(tmp_path / "run")
    assert counters["admitted"] == 5 and counters["refused"] == 1 + 1 + 1000
    assert counters["refused_unsigned"] == 1 + 500 and counters["refused_bad_signature"] == 1 + 500
    logged = events(tmp_path / "run", "security_command_refused")
    assert len(logged) >= 2 and len(logged) + counters["events_suppressed"] == counters["refused"]
    executed = events(tmp_path / "run", "command_executed")
    assert [e["args"]["cmd_seq"] for e in executed] == [1, 424242, 3, 4, 5]
    assert stamp_ns(executed[4]) >= round(float(released[1][1]) * 1e9)        # and run after it
    (refused_fault,) = events(tmp_path / "run", "fault_injection_refused")
    assert "session 'console'" in refused_fault["message"]


@pytest.mark.slow
def test_a_command_replayed_after_the_rover_restarts_is_refused(tmp_path, env):
    keys = tmp_path / "rover_keys.toml"
    assert main(["keys", "make", str(keys), "--session", "ground1"]) == 0
    deployment = tmp_path / "toy_keyed.toml"
    deployment.write_text(f'extends = "{TOY}"\nname = "toy_keyed"\n[security]\nkeys_file = "rover_keys.toml"\n'
                          f'local_console = true\n')
    session, key = read_key(keys)
    first = RoverProcess(deployment, tmp_path / "first", env)
    try:
        link = ConsoleLink(first.endpoint)
        try:
            _, now = link.rover_clock(first.rover, _deadline())
            seq = GroundSequence(sequence_file_for(keys)).next(session)
            recorded: Command = sign_command(key, session, first.rover, "fsw.NOOP", {}, seq, now + 600 * 10**9)
            link.send(recorded, first.rover)
            response = link.await_response(recorded, _deadline())
            assert response is not None and response.status == "OK"
        finally:
            link.close()
    finally:
        first.stop()
    second = RoverProcess(deployment, tmp_path / "second", env)
    try:
        link = ConsoleLink(second.endpoint)
        try:
            link.rover_clock(second.rover, _deadline())
            link.send(recorded, second.rover)
            replayed = link.await_response(recorded, _deadline())
        finally:
            link.close()
        assert replayed is not None and replayed.status == "UNAUTHORISED" and "replayed" in replayed.message
        fresh = fsw_command(env, "--key", str(keys), "--endpoint", second.endpoint, "fsw.NOOP")
        assert fresh.returncode == 0 and fresh.stdout.startswith("OK fsw.NOOP #2")
    finally:
        second.stop()
    assert keys.exists() and (tmp_path / "rover_keys.rover0.replay.json").exists()


def _deadline() -> float:
    import time

    return time.monotonic() + LINE_TIMEOUT_S
