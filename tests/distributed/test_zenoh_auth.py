"""The authenticated bus of a split run (fsw.bus_auth), attacked from separate processes that hold nothing
but the zenoh library: without credentials, or with a wrong password, a process joins nothing, hears
nothing, and what it publishes has no effect (the run's topics equal the single-process run's, byte for
byte); a process holding a follower part's credentials that forges the clock leader's `ClockTick(STOP)`
on `/clock/go` is refused by the hub's ACL; a part whose peer runs another build refuses to run.
Everything talks to 127.0.0.1 only; the tests wait for printed lines and process exits, never for time."""

from __future__ import annotations

import json
import os
import re
import selectors
import subprocess
import sys
import time
from pathlib import Path

import pytest

from fsw import deployment as deployment_mod
from fsw.bus_auth import RunInfo, acl_config, create_run, make_private_dir
from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.lockstep import GO_TOPIC, STOP_TICK
from fsw.messages import Header, encode, type_name
from fsw.msgs.core import ClockTick
from fsw.resim import _bytes
from fsw.scheduler import COMMAND_TOPIC, FAULT_PORT_TOPIC
from fsw.telemetry_file import TelemetryFile

COMPARED = ("/counter/count", "/integrator/total", "/tlm/integrator", "/tlm/monitor", "/camera/image")
FORGED_SEQ = 424242
LIMIT_S = 120.0
"""Upper bound for a process to print an awaited line or to exit on a loaded machine (not a pause)."""

ATTACKER = r"""
import json, sys, threading, zenoh
endpoint, prefix, user, password, payload_hex, attachment = sys.argv[1:7]
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("listen/endpoints", "[]")
c.insert_json5("connect/endpoints", json.dumps([endpoint]))
c.insert_json5("scouting/multicast/enabled", "false")
if user:
    c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
    c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
s = zenoh.open(c)
heard = []
s.declare_subscriber(prefix + "/**", lambda sample: heard.append(str(sample.key_expr)),
                     allowed_origin=zenoh.Locality.REMOTE)
stop = threading.Event()
threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()
payload = bytes.fromhex(payload_hex)
keys = [prefix + t for t in ("/clock/go", "/cmd", "/sim/component_faults", "/counter/count")]
puts = 0
joined = False
while not stop.is_set():
    for key in keys:
        s.put(key, payload, attachment=attachment)
        puts += 1
    if puts == len(keys):
        print("attacking", flush=True)
    if not joined and list(s.info.routers_zid()):
        joined = True
        print("joined", flush=True)
    stop.wait(0.005)
print(json.dumps({"heard": len(heard), "keys": sorted(set(heard)), "puts": puts, "joined": joined}), flush=True)
s.close()
"""

IMPOSTOR = r"""
import json, sys, threading, zenoh
endpoint, prefix, build, user, password = sys.argv[1:6]
c = zenoh.Config()
c.insert_json5("mode", '"peer"')
c.insert_json5("listen/endpoints", "[]")
c.insert_json5("connect/endpoints", json.dumps([endpoint]))
c.insert_json5("scouting/multicast/enabled", "false")
c.insert_json5("transport/auth/usrpwd/user", json.dumps(user))
c.insert_json5("transport/auth/usrpwd/password", json.dumps(password))
s = zenoh.open(c)
seen, both = set(), threading.Event()
def changed(sample):
    seen.add(str(sample.key_expr)[len(prefix) + len("/@alive/"):].split("/")[0])
    if {"hw", "ground"} <= seen:
        both.set()
s.liveliness().declare_subscriber(prefix + "/@alive/**", changed, history=True)
both.wait()
token = s.liveliness().declare_token(prefix + "/@alive/flight/" + build)
print("declared", flush=True)
sys.stdin.read()
s.close()
"""


def split_deployment(tmp_path: Path, duration: float) -> Path:
    """toy_split.toml, as shipped (its fixed endpoint is not used: every run has its own), for `duration`."""
    text = (DEPLOYMENTS_DIR / "toy_split.toml").read_text()
    text = re.sub(r"^duration_s = .*$", f"duration_s = {duration}", text, flags=re.M)
    path = tmp_path / "split.toml"
    path.write_text(text)
    return path


def read_until(proc: subprocess.Popen[bytes], text: str) -> str:
    """Read the process's output until it holds `text` (fails if it ends or LIMIT_S passes first)."""
    assert proc.stdout is not None
    selector = selectors.DefaultSelector()
    selector.register(proc.stdout, selectors.EVENT_READ)
    deadline = time.monotonic() + LIMIT_S
    seen = b""
    while text.encode() not in seen:
        left = deadline - time.monotonic()
        assert left > 0 and selector.select(left), f"no {text!r} within {LIMIT_S} s: {seen[-2000:]!r}"
        chunk = os.read(proc.stdout.fileno(), 65536)
        assert chunk, f"the process ended before printing {text!r}: {seen[-2000:]!r}"
        seen += chunk
    return seen.decode()


def node(dep: Path, part: str, run: RunInfo, *extra: str) -> subprocess.Popen[bytes]:
    return subprocess.Popen([sys.executable, "-m", "fsw.cli", "node", "--deployment", str(dep), "--part", part,
                             "--run", str(run.directory), *extra], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def outputs(mcap: Path) -> dict[str, list[bytes]]:
    out: dict[str, list[bytes]] = {t: [] for t in COMPARED}
    for topic, _, msg in TelemetryFile(mcap).iter_messages(topics=set(COMPARED)):
        out[topic].append(_bytes(msg))
    return out


@pytest.fixture(scope="module")
def single(tmp_path_factory: pytest.TempPathFactory) -> dict[str, list[bytes]]:
    out = tmp_path_factory.mktemp("single")
    assert main(["run", "--deployment", "toy", "--duration", "2", "--out", str(out), "--no-progress"]) == 0
    return outputs(out / "telemetry.mcap")


@pytest.fixture
def run(tmp_path: Path) -> RunInfo:
    directory = make_private_dir(tmp_path)
    return create_run(directory, ["hw", "flight", "ground"], rover_id="toy")


def forged_stop() -> tuple[str, str]:
    """A clock leader's STOP as an attacker would forge it: payload hex and attachment."""
    msg = ClockTick(header=Header(seq=FORGED_SEQ, stamp_ns=0, source="hw"), tick=STOP_TICK, time_ns=0, sent={})
    return encode(msg).hex(), f"{type_name(ClockTick)}|hw"


def attacker(run: RunInfo, user: str, password: str) -> subprocess.Popen[bytes]:
    payload, attachment = forged_stop()
    prefix = run.prefix
    return subprocess.Popen([sys.executable, "-c", ATTACKER, run.endpoint, prefix, user, password, payload,
                             attachment], stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)


def attacked_run(tmp_path: Path, run: RunInfo, user: str, password: str, *,
                 wait_for_join: bool) -> tuple[dict[str, object], Path]:
    """A 2 s split run with the attacker at work from before the followers start until the run ends."""
    dep = split_deployment(tmp_path, 2.0)
    hw = node(dep, "hw", run)
    spy = attacker(run, user, password)
    try:
        read_until(spy, "joined" if wait_for_join else "attacking")
        ground = node(dep, "ground", run, "--out", str(tmp_path / "ground"))
        flight = node(dep, "flight", run)
        logs = [proc.communicate(timeout=LIMIT_S)[0].decode() for proc in (hw, flight, ground)]
        assert [hw.returncode, flight.returncode, ground.returncode] == [0, 0, 0], logs
        report, _ = spy.communicate(b"", timeout=LIMIT_S)
    finally:
        if spy.poll() is None:
            spy.kill()
            spy.wait()
    return json.loads(report.decode().strip().splitlines()[-1]), tmp_path / "ground" / "telemetry.mcap"


def test_run_directory_is_private_and_holds_one_credential_per_part(run: RunInfo) -> None:
    assert run.directory.stat().st_mode & 0o777 == 0o700
    for name in ("hw", "flight", "ground", "console"):
        path = run.directory / f"{name}.cred"
        assert path.stat().st_mode & 0o777 == 0o600
        assert run.credentials(name).user == name and len(run.credentials(name).password) == 64
    assert len({run.credentials(n).password for n in ("hw", "flight", "ground", "console")}) == 4
    assert re.fullmatch(r"tcp/127\.0\.0\.1:\d+", run.endpoint)


def test_without_credentials_a_process_hears_nothing_and_its_forged_stop_changes_nothing(
        tmp_path: Path, run: RunInfo, single: dict[str, list[bytes]]) -> None:
    report, mcap = attacked_run(tmp_path, run, "", "", wait_for_join=False)
    assert report["joined"] is False and report["heard"] == 0 and int(str(report["puts"])) > 0
    assert outputs(mcap) == single


def test_with_a_wrong_password_a_process_hears_nothing_and_changes_nothing(
        tmp_path: Path, run: RunInfo, single: dict[str, list[bytes]]) -> None:
    report, mcap = attacked_run(tmp_path, run, "flight", "0" * 64, wait_for_join=False)
    assert report["joined"] is False and report["heard"] == 0 and int(str(report["puts"])) > 0
    assert outputs(mcap) == single


def test_a_follower_forging_the_clock_leaders_stop_is_refused_by_the_acl(
        tmp_path: Path, run: RunInfo, single: dict[str, list[bytes]]) -> None:
    creds = run.credentials("flight")
    report, mcap = attacked_run(tmp_path, run, creds.user, creds.password, wait_for_join=True)
    assert report["joined"] is True and int(str(report["heard"])) > 0
    assert outputs(mcap) == single
    ticks = [msg for _, _, msg in TelemetryFile(mcap).iter_messages(topics={GO_TOPIC}) if isinstance(msg, ClockTick)]
    assert len(ticks) == 201 and all(t.header.source == "hw" for t in ticks)
    stops = [t for t in ticks if t.tick == STOP_TICK]
    assert len(stops) == 1 and stops[0].header.seq != FORGED_SEQ


def test_a_peer_running_another_build_is_refused_when_it_joins(tmp_path: Path, run: RunInfo) -> None:
    """An impostor with the flight part's credentials announces itself as `flight` of another build once
    the hub (hw) and the ground are up: both refuse to run (exit 2) and say why."""
    dep = split_deployment(tmp_path, 2.0)
    hw = node(dep, "hw", run)
    ground = node(dep, "ground", run, "--out", str(tmp_path / "ground"))
    creds = run.credentials("flight")
    impostor = subprocess.Popen([sys.executable, "-c", IMPOSTOR, run.endpoint, run.prefix, "0.0.1+0000000",
                                 creds.user, creds.password],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        read_until(impostor, "declared")
        for proc in (hw, ground):
            out, _ = proc.communicate(timeout=LIMIT_S)
            assert proc.returncode == 2, out
            assert b"part 'flight' runs rover-fsw 0.0.1+0000000, this part runs" in out
            assert b"every part of a run must run the same version and commit" in out
    finally:
        impostor.communicate(b"", timeout=LIMIT_S)


def test_a_part_refuses_a_run_made_by_another_build_or_for_another_deployment(
        tmp_path: Path, run: RunInfo, capsys: pytest.CaptureFixture[str]) -> None:
    dep = split_deployment(tmp_path, 1.0)
    run_file = run.directory / "run.json"
    data = json.loads(run_file.read_text())
    run_file.write_text(json.dumps({**data, "build": "0.0.1+0000000"}))
    assert main(["node", "--deployment", str(dep), "--part", "flight", "--run", str(run.directory)]) == 2
    assert "was made by rover-fsw 0.0.1+0000000, this part runs" in capsys.readouterr().err
    run_file.write_text(json.dumps({**data, "rover_id": "other"}))
    assert main(["node", "--deployment", str(dep), "--part", "flight", "--run", str(run.directory)]) == 2
    assert "is of parts hw, flight, ground on rover other, not of" in capsys.readouterr().err
    run_file.chmod(0o644)
    assert main(["node", "--deployment", str(dep), "--part", "flight", "--run", str(run.directory)]) == 2
    assert "must be a regular file of this user with mode 0600" in capsys.readouterr().err


def test_the_acl_gives_each_part_only_its_own_topics() -> None:
    """sil_split: only the simulator's part may put the fault port (it is the hub, so no rule names it),
    only the ground commands, the flight part answers the clock but never drives it."""
    dep = deployment_mod.load(DEPLOYMENTS_DIR / "sil_split.toml")
    acl = acl_config(dep, "rover/sil/r1", "sim")
    puts = {r["id"]: {k.removeprefix("rover/sil/r1") for k in r["key_exprs"]} for r in acl["rules"]
            if r["messages"] == ["put"]}
    assert set(puts) == {"console_put", "put_flight", "put_ground"} and puts["console_put"] == {COMMAND_TOPIC}
    assert FAULT_PORT_TOPIC not in puts["put_flight"] | puts["put_ground"]
    assert GO_TOPIC not in puts["put_flight"] | puts["put_ground"] and "/clock/done" in puts["put_flight"]
    assert COMMAND_TOPIC in puts["put_ground"] and COMMAND_TOPIC not in puts["put_flight"]
    assert {"/nav/pose", "/vehicle/locomotion_cmd", "/tlm/loc"} <= puts["put_flight"]
    assert "/truth/pose" not in puts["put_flight"] and "/nav/pose" not in puts["put_ground"]
    assert acl["default_permission"] == "deny" and acl["enabled"] is True
