"""Secure by default: every shipped deployment requires signed commands, only test deployments allow fault
injection, a shipped deployment refuses an unsigned command, and a single-process run makes its own
console key (mode 0600, outside the checkout) and removes it afterwards."""

from __future__ import annotations

import stat
from pathlib import Path
from typing import Any

import pytest

from fsw import deployment as deployment_mod
from fsw.console import CONSOLE_ENV, CONSOLE_SESSION, run_key_dir
from fsw.keys import checkout_containing, make_key, read_key
from fsw.messages import Header
from fsw.msgs.core import Command, ComponentFault
from fsw.runtime import System
from fsw.scheduler import COMMAND_TOPIC, FAULT_PORT_TOPIC, RESPONSE_TOPIC, SECURITY_TOPIC
from fsw.security import SecurityConfigError, sign_command

DEPLOYMENTS = Path(deployment_mod.__file__).parent / "deployments"
TOY = DEPLOYMENTS / "toy.toml"


@pytest.fixture(autouse=True)
def private_config(tmp_path, monkeypatch):
    """Keys a run makes go under this test's folder, and no console endpoint opens unless a test says so."""
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    monkeypatch.setenv(CONSOLE_ENV, "off")


def shipped() -> list[Path]:
    return sorted(DEPLOYMENTS.glob("*.toml"))


def recorded(system: System) -> list[tuple[str, Any]]:
    seen: list[tuple[str, Any]] = []
    system.bus.tap(lambda topic, msg: seen.append((topic, msg)))
    return seen


@pytest.mark.parametrize("path", shipped(), ids=lambda p: p.stem)
def test_every_shipped_deployment_requires_signed_commands_and_only_test_ones_allow_faults(path):
    spec = deployment_mod.load(path).spec
    assert spec.security.require_signed_commands
    assert spec.scheduler.allow_fault_injection == spec.scheduler.test_deployment
    assert spec.scheduler.test_deployment == path.stem.endswith("_test")


def test_each_deployment_that_injected_faults_has_a_test_variant_of_the_same_graph():
    for base in ("sil", "sil_open_loop"):
        plain = deployment_mod.load(DEPLOYMENTS / f"{base}.toml")
        test = deployment_mod.load(DEPLOYMENTS / f"{base}_test.toml")
        assert [p.entry for p in plain.plans] == [p.entry for p in test.plans]
        assert plain.spec.scheduler.base_rate_hz == test.spec.scheduler.base_rate_hz


def test_a_shipped_deployment_refuses_an_unsigned_command_and_counts_it():
    system = System(deployment_mod.load(TOY), record=False)
    seen = recorded(system)
    system.bus.publish(COMMAND_TOPIC, Command(opcode="fsw.DISABLE", args={"component": "counter"}, cmd_seq=7))
    system.run(1.0)
    system.close()
    (response,) = [m for t, m in seen if t == RESPONSE_TOPIC]
    assert response.status == "UNAUTHORISED" and response.message.startswith("unsigned")
    assert str(system.scheduler.runners["counter"].state) == "OK"
    frame = [m for t, m in seen if t == SECURITY_TOPIC][-1]
    assert frame.values["refused_unsigned"] == 1 and frame.values["admitted"] == 0


def test_without_a_keys_file_or_a_console_no_key_is_trusted():
    """A batch run (no local console) trusts nothing: even a well-signed command has no session to match."""
    system = System(deployment_mod.load(TOY), record=False)
    seen = recorded(system)
    system.bus.publish(COMMAND_TOPIC, sign_command(bytes(32), CONSOLE_SESSION, "rover0", "fsw.NOOP", {}, 1, 10**10))
    system.run(0.1)
    system.close()
    assert [m.message.split(":")[0] for t, m in seen if t == RESPONSE_TOPIC] == ["unknown_session"]
    assert not run_key_dir().exists() and system.command_security is not None
    assert system.command_security.keys_file is None


def test_fault_injection_is_refused_and_logged_outside_a_test_deployment():
    system = System(deployment_mod.load(TOY), record=False)
    seen = recorded(system)
    system.bus.publish(FAULT_PORT_TOPIC, ComponentFault(header=Header(source="rogue"), component="counter",
                                                        kind="crash"))
    system.run(1.0)
    system.close()
    assert system.scheduler.runners["counter"].failures == 0
    (event,) = [m for t, m in seen if t == "/fsw/events" and m.event_id == "fault_injection_refused"]
    assert "'rogue'" in event.message and event.args["sender"] == "test port ('rogue')"


def toy_variant(tmp_path: Path, extra: str, name: str = "toy_variant") -> Path:
    path = tmp_path / f"{name}.toml"
    path.write_text(f'extends = "{TOY}"\nname = "{name}"\n{extra}')
    return path


def test_a_test_variant_honours_fault_injection(tmp_path):
    variant = toy_variant(tmp_path, "[scheduler]\ntest_deployment = true\nallow_fault_injection = true\n")
    system = System(deployment_mod.load(variant), record=False)
    system.bus.publish(FAULT_PORT_TOPIC, ComponentFault(component="counter", kind="crash"))
    system.run(0.1)
    system.close()
    assert system.scheduler.runners["counter"].failures == 1


@pytest.mark.parametrize("extra, key, words", [
    ("[scheduler]\nallow_fault_injection = true\n", "scheduler.allow_fault_injection", "marked for testing"),
    ("[security]\nrequire_signed_commands = false\n", "security.require_signed_commands", "test deployment"),
    ("[security]\nrover_id = \"rover 1\"\n", "security.rover_id", "not 1-64"),
    ("[security]\nreplay_state_file = \"marks.json\"\n", "security.replay_state_file", "needs security.keys_file"),
    ("[scheduler]\ntest_deployment = true\n[security]\nrequire_signed_commands = false\nkeys_file = \"k.toml\"\n",
     "security.keys_file", "not signed"),
    ("[bus]\nbackend = \"inprocess\"\noptions = { rover_id = \"a/b\" }\n", "bus.options.rover_id", "not 1-64"),
])
def test_security_settings_are_validated_with_clear_errors(tmp_path, extra, key, words):
    with pytest.raises(deployment_mod.DeploymentError, match=key) as err:
        deployment_mod.load(toy_variant(tmp_path, extra))
    assert words in str(err.value) and "toy_variant.toml" in str(err.value)


def test_a_test_deployment_may_take_unsigned_commands(tmp_path):
    unsigned = "[scheduler]\ntest_deployment = true\n[security]\nrequire_signed_commands = false\n"
    variant = toy_variant(tmp_path, unsigned)
    system = System(deployment_mod.load(variant), record=False)
    seen = recorded(system)
    system.bus.publish(COMMAND_TOPIC, Command(opcode="fsw.NOOP", cmd_seq=1))
    system.run(0.1)
    system.close()
    assert [m.status for t, m in seen if t == RESPONSE_TOPIC] == ["OK"] and system.command_security is None


def test_a_keys_file_relative_to_the_deployment_is_used_and_must_be_private(tmp_path):
    keys = tmp_path / "rover_keys.toml"
    make_key(keys, "ground1")
    variant = toy_variant(tmp_path, "[security]\nkeys_file = \"rover_keys.toml\"\n")
    system = System(deployment_mod.load(variant), record=False)
    seen = recorded(system)
    _, key = read_key(keys, "ground1")
    system.bus.publish(COMMAND_TOPIC, sign_command(key, "ground1", "rover0", "fsw.NOOP", {}, 1, 10**10))
    system.run(0.1)
    system.close()
    assert [m.status for t, m in seen if t == RESPONSE_TOPIC] == ["OK"]
    assert (tmp_path / "rover_keys.rover0.replay.json").exists()           # the persisted high-water mark
    keys.chmod(0o644)
    with pytest.raises(SecurityConfigError, match="readable or writable by others"):
        System(deployment_mod.load(variant), record=False)


def test_a_single_process_run_makes_its_console_key_outside_the_checkout_and_removes_it(monkeypatch):
    monkeypatch.setenv(CONSOLE_ENV, "on")
    lines: list[str] = []
    monkeypatch.setattr("builtins.print", lambda *a, **k: lines.append(" ".join(map(str, a))))
    system = System(deployment_mod.load(TOY), record=False)
    security = system.command_security
    assert security is not None and security.bridge is not None and security.keys_file is not None
    key_file = security.keys_file
    assert key_file.parent == run_key_dir() and checkout_containing(key_file) is None
    assert stat.S_IMODE(key_file.stat().st_mode) == 0o600
    assert read_key(key_file)[0] == CONSOLE_SESSION
    assert security.bridge.endpoint.startswith("tcp/127.0.0.1:") and not security.bridge.endpoint.endswith(":0")
    assert any(str(key_file) in line and security.bridge.endpoint in line for line in lines)
    system.run(0.1)
    system.close()
    security.close()
    assert not key_file.exists()


def test_a_part_of_a_split_run_opens_no_console(monkeypatch):
    from bus.inprocess import InProcessBus

    monkeypatch.setenv(CONSOLE_ENV, "on")
    system = System(deployment_mod.load(TOY), record=False, bus=InProcessBus())
    assert system.command_security is not None and system.command_security.bridge is None
    system.close()
