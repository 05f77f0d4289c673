"""The SIL stack split over three processes (simulator | flight software | ground recorder) on zenoh over
127.0.0.1 gives what one process gives, message for message: with both CAN gateways in the flight
process (sil_split.toml) and with the CAN frames crossing processes over udp_multicast inside a network
namespace that has only loopback (sil_split_can.toml). Also: the split files stay the sil deployment,
and CAN channels that cannot be lock-stepped across processes are refused before anything runs."""

from __future__ import annotations

import json
import os
import re
import shutil
import socket
import subprocess
import sys
from collections import defaultdict
from pathlib import Path
from typing import Any

import msgspec
import pytest

from fsw import deployment as deployment_mod
from fsw.cli import DEPLOYMENTS_DIR, UsageError
from fsw.msgs.core import HealthReport
from fsw.msgs.vehicle import CanFrame
from fsw.node import for_part, install_can_ledgers, launch_parts, loopback_only, shared_can_channels
from fsw.resim import _bytes
from fsw.telemetry_file import TelemetryFile

ROOT = Path(__file__).resolve().parents[2]
SIM_SECONDS = 20.0
PER_PROCESS = ("/clock/go", "/clock/done", "/fsw/health", "/fsw/timing", "/tlm/fsw.security")
"""Topics that exist per process (lock-step clock, each scheduler's health, wall-clock timing and command
security counters)."""
MISSION_KEYS = ("sim_time_s", "distance_m", "final_position_error_m", "max_position_error_m", "goal_reached",
                "goal_distance_m", "outcome", "collisions", "collision_log", "stops", "faults_injected",
                "faults_detected", "detections", "mode_timeline")
CAN_GATEWAY_FIELDS = ("interface", "channel", "udp_port")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def split_file(tmp_path: Path, name: str) -> Path:
    """A copy of a shipped split deployment on a free port under a rover id no other run uses."""
    text = (DEPLOYMENTS_DIR / f"{name}.toml").read_text()
    text = re.sub(r"tcp/127\.0\.0\.1:\d+", f"tcp/127.0.0.1:{free_port()}", text)
    text = re.sub(r'rover_id = "\w+"', f'rover_id = "t{os.getpid()}{name}"', text)
    text = text.replace('extends = "sil.toml"', f'extends = "{DEPLOYMENTS_DIR / "sil.toml"}"')
    path = tmp_path / f"{name}.toml"
    path.write_text(text)
    return path


def moved(name: str, component: str, to_part: str) -> deployment_mod.Deployment:
    """A shipped split deployment with one component moved to another part."""
    dep = deployment_mod.load(DEPLOYMENTS_DIR / f"{name}.toml")
    parts = [msgspec.structs.replace(p, components=[c for c in p.components if c != component]
                                     + ([component] if p.name == to_part else [])) for p in dep.spec.parts]
    return deployment_mod.validate(msgspec.structs.replace(dep.spec, parts=parts), source=name)


# -- the files ---------------------------------------------------------------------------------------------


def component_view(dep: deployment_mod.Deployment, drop_can_fields: bool) -> list[tuple[Any, ...]]:
    out = []
    for e in dep.spec.components:
        params = {k: v for k, v in e.params.items()
                  if not (drop_can_fields and e.type == "can.gateway" and k in CAN_GATEWAY_FIELDS)}
        out.append((e.name, e.type, e.group, params, e.outputs, e.restart))
    return out


@pytest.mark.parametrize("name", ["sil_split", "sil_split_can"])
def test_split_files_are_the_sil_deployment_plus_parts(name):
    sil = deployment_mod.load(DEPLOYMENTS_DIR / "sil.toml")
    split = deployment_mod.load(DEPLOYMENTS_DIR / f"{name}.toml")
    can = name.endswith("_can")
    assert component_view(split, can) == component_view(sil, can)
    for field in ("connections", "rate_groups", "scheduler", "recorder", "security"):
        assert getattr(split.spec, field) == getattr(sil.spec, field), field
    assert split.spec.bus.backend == "zenoh"
    placed = [c for p in split.spec.parts for c in p.components]
    assert sorted(placed) == sorted(e.name for e in sil.spec.components)
    leader = [p for p in split.spec.parts if p.clock_leader]
    assert len(leader) == 1 and "sim" in leader[0].components
    assert [p.name for p in split.spec.parts if p.record] == ["ground"]


def test_only_the_can_split_shares_a_can_channel_across_processes():
    assert shared_can_channels(deployment_mod.load(DEPLOYMENTS_DIR / "sil_split.toml")) == {}
    shared = shared_can_channels(deployment_mod.load(DEPLOYMENTS_DIR / "sil_split_can.toml"))
    assert shared == {"can:239.74.163.10:43120": [("sim", "hw_can"), ("flight", "can")]}


def test_a_virtual_can_channel_across_processes_is_refused():
    with pytest.raises(UsageError, match=r"virtual channel 'virtual:rover0' across processes.*udp_multicast"):
        shared_can_channels(moved("sil_split", "hw_can", "sim"))


def test_a_multicast_channel_between_two_followers_is_refused():
    with pytest.raises(UsageError, match="must join the clock leader"):
        shared_can_channels(moved("sil_split_can", "hw_can", "ground"))


def test_two_gateways_of_one_part_on_a_multicast_channel_are_refused():
    with pytest.raises(UsageError, match="two gateways of one part"):
        shared_can_channels(moved("sil_split_can", "hw_can", "flight"))


@pytest.mark.skipif(loopback_only(), reason="this network namespace has only loopback")
def test_can_over_multicast_is_refused_on_the_host_network():
    with pytest.raises(UsageError, match="network namespace with nothing but loopback"):
        install_can_ledgers(deployment_mod.load(DEPLOYMENTS_DIR / "sil_split_can.toml"), "sim")


def test_the_fault_injection_test_port_is_closed_on_the_hardware_side():
    for name in ("sil_split", "sil_split_can"):
        shipped = deployment_mod.load(DEPLOYMENTS_DIR / f"{name}.toml")
        assert not shipped.spec.scheduler.allow_fault_injection  # secure by default: a test variant allows it
        testing = msgspec.structs.replace(shipped.spec.scheduler, test_deployment=True, allow_fault_injection=True)
        dep = deployment_mod.validate(msgspec.structs.replace(shipped.spec, scheduler=testing), source=name)
        assert not for_part(dep, "sim").spec.scheduler.allow_fault_injection
        assert for_part(dep, "flight").spec.scheduler.allow_fault_injection


# -- the runs ----------------------------------------------------------------------------------------------


def streams(mcap: Path) -> dict[tuple[str, str], list[bytes]]:
    """Every message by (topic, publishing component), in order; the CAN channel name left out (the
    multicast split names its group, one process its virtual channel)."""
    out: dict[tuple[str, str], list[bytes]] = defaultdict(list)
    for topic, _, msg in TelemetryFile(mcap).iter_messages():
        if topic in PER_PROCESS:
            continue
        if isinstance(msg, CanFrame):
            msg = msgspec.structs.replace(msg, channel="")
        out[(topic, msg.header.source)].append(_bytes(msg))
    return out


def health(mcap: Path) -> list[tuple[int, list[bytes]]]:
    """Each health instant with every component's entry, merged over the processes that reported it."""
    merged: dict[int, list[bytes]] = defaultdict(list)
    for _, _, msg in TelemetryFile(mcap).iter_messages(topics={"/fsw/health"}):
        assert isinstance(msg, HealthReport)
        merged[msg.header.stamp_ns] += [msgspec.json.encode(c) for c in msg.components]
    return sorted((t, sorted(entries)) for t, entries in merged.items())


def run_single(out: Path, scenario: str, seconds: float) -> dict[str, Any]:
    """One process, cut short: the goal is not reached, so the run exits 1 (fsw.verdict) with its summary."""
    done = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--scenario", scenario, "--duration", str(seconds),
                           "--out", str(out), "--no-progress"], cwd=ROOT, capture_output=True, timeout=600)
    assert done.returncode == 1, done.stdout.decode()[-2000:] + done.stderr.decode()[-2000:]
    return dict(json.loads((out / "summary.json").read_text()))


def part_summaries(out: Path) -> dict[str, dict[str, Any]]:
    return {p: json.loads((out / p / "summary.json").read_text()) for p in ("sim", "flight", "ground")}


def assert_same_run(single_out: Path, single: dict[str, Any], split_out: Path) -> None:
    parts = part_summaries(split_out)
    for key in MISSION_KEYS:
        assert parts["ground"][key] == single[key], key
    components = {**parts["sim"]["components"], **parts["flight"]["components"]}
    for name, entry in single["components"].items():
        for key in ("state", "steps", "failures", "restarts", "overruns", "last_error"):
            assert components[name][key] == entry[key], (name, key)
    one, split = streams(single_out / "telemetry.mcap"), streams(split_out / "ground" / "telemetry.mcap")
    assert sorted(split) == sorted(one)
    for stream, messages in one.items():
        assert split[stream] == messages, stream
    assert health(split_out / "ground" / "telemetry.mcap") == health(single_out / "telemetry.mcap")


@pytest.fixture(scope="module")
def single_default(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("single") / "run"
    return out, run_single(out, "default", SIM_SECONDS)


@pytest.mark.slow
def test_default_scenario_split_over_three_processes_matches_one_process(tmp_path, single_default):
    codes = launch_parts(str(split_file(tmp_path, "sil_split")), tmp_path / "split", scenario="default",
                         duration=SIM_SECONDS, timeout_s=600)
    assert codes == {"ground": 1, "flight": 0, "sim": 0}, (tmp_path / "split" / "sim.log").read_text()
    single_out, single = single_default
    assert single["sim_time_s"] == SIM_SECONDS and single["distance_m"] > 1.0
    assert_same_run(single_out, single, tmp_path / "split")


@pytest.mark.slow
def test_a_component_fault_from_the_simulator_lands_on_the_same_tick(tmp_path):
    scenario = (ROOT / "hil_sim" / "scenarios" / "default.toml").read_text() + """
[[faults]]
id = "loc-crash"
kind = "component_crash"
target = "loc"
start_s = 1.0
end_s = 1.5
"""
    path = tmp_path / "crash.toml"
    path.write_text(scenario.replace('deployment = "sil"', f'deployment = "{DEPLOYMENTS_DIR / "sil_test.toml"}"'))
    single = run_single(tmp_path / "single", str(path), 3.0)
    assert single["components"]["loc"]["failures"] == 1 and single["components"]["loc"]["restarts"] == 1
    split = split_file(tmp_path, "sil_split")  # marked for testing, as sil_test.toml: it injects a fault
    split.write_text(split.read_text() + "\n[scheduler]\ntest_deployment = true\nallow_fault_injection = true\n")
    codes = launch_parts(str(split), tmp_path / "split", scenario=str(path), duration=3.0, timeout_s=600)
    assert codes == {"ground": 1, "flight": 0, "sim": 0}, (tmp_path / "split" / "flight.log").read_text()
    assert_same_run(tmp_path / "single", single, tmp_path / "split")


def namespace_unavailable() -> str | None:
    """Why a network namespace with only loopback cannot be made here (None when it can)."""
    for tool in ("unshare", "ip"):
        if shutil.which(tool) is None:
            return f"'{tool}' is not installed"
    try:
        probe = subprocess.run(["unshare", "-rn", "sh", "-c",
                                "ip link set lo up && ip route add 224.0.0.0/4 dev lo"],
                               capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.TimeoutExpired) as exc:
        return f"unshare -rn failed: {exc}"
    if probe.returncode != 0:
        return f"unshare -rn / ip route is not permitted here: {probe.stderr.strip()}"
    return None


@pytest.mark.slow
def test_default_scenario_with_can_across_processes_matches_one_process(tmp_path, single_default):
    reason = namespace_unavailable()
    if reason is not None:
        pytest.skip(f"network namespaces unavailable (CAN over udp_multicast is never tried on the host "
                    f"network): {reason}")
    run = subprocess.run([sys.executable, "-m", "fsw.node", "--netns", "--deployment",
                          str(split_file(tmp_path, "sil_split_can")), "--scenario", "default",
                          "--duration", str(SIM_SECONDS), "--out", str(tmp_path / "split")],
                         cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert run.returncode == 1, run.stdout + run.stderr + (tmp_path / "split" / "sim.log").read_text()
    parts = part_summaries(tmp_path / "split")
    key = "can:239.74.163.10:43120"
    sim, flight = parts["sim"]["lockstep"]["can_frames"][key], parts["flight"]["lockstep"]["can_frames"][key]
    assert sim["sent"] > 1000 and flight["sent"] > 100
    assert flight["received"] == sim["sent"] and sim["received"] == flight["sent"]
    single_out, single = single_default
    assert_same_run(single_out, single, tmp_path / "split")
