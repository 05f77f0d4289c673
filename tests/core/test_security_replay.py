"""Anti-replay survives restarts: the per-session high-water mark is on disk (atomically, fsynced) before a
command is accepted, so signed commands recorded in an MCAP and replayed into a restarted rover are refused."""

from __future__ import annotations

import json
import os
import stat

import msgspec
import pytest
from mcap.reader import make_reader

import fsw.security as security
from fsw.examples import Counter
from fsw.msgs.core import Command
from fsw.recorder import McapRecorder
from fsw.scheduler import COMMAND_TOPIC, RESPONSE_TOPIC
from fsw.security import (
    STATE_FORMAT,
    CommandAuthenticator,
    CommandSigner,
    RefusalReason,
    ReplayState,
    SecurityConfigError,
    sign_command,
)
from fsw.testing import ComponentHarness

KEY = bytes(range(32))
ROVER = "rover_a"
NOW = 1_000_000_000


def rover(state_path) -> CommandAuthenticator:
    return CommandAuthenticator({"ground1": KEY}, rover_id=ROVER, state_path=state_path)


def command(seq: int, value: float = 10.0) -> Command:
    return sign_command(KEY, "ground1", ROVER, "uut.RESET", {"value": value}, seq, NOW + 60_000_000_000)


def test_a_restarted_rover_refuses_every_command_it_accepted_before(tmp_path):
    state = tmp_path / "replay.json"
    first = rover(state)
    sent = [command(seq) for seq in (1, 2, 5)]
    assert all(first.admit(cmd, NOW).accepted for cmd in sent)
    restarted = rover(state)
    for cmd in sent:
        assert restarted.admit(cmd, NOW).reason == RefusalReason.REPLAYED
    assert restarted.admit(command(6), NOW).accepted
    assert rover(state).state.get("ground1") == 6


def test_the_state_file_is_versioned_private_and_written_without_leftovers(tmp_path):
    state = tmp_path / "replay.json"
    auth = rover(state)
    auth.admit(command(3), NOW)
    assert json.loads(state.read_text()) == {"format": STATE_FORMAT, "rover": ROVER, "high_water": {"ground1": 3}}
    assert stat.S_IMODE(state.stat().st_mode) == 0o600
    assert sorted(p.name for p in tmp_path.iterdir()) == ["replay.json"]


def test_the_mark_is_on_disk_before_the_command_is_accepted(tmp_path, monkeypatch):
    state = tmp_path / "replay.json"
    auth = rover(state)
    seen: list[bytes] = []
    real_replace = os.replace

    def replace_then_look(src, dst):
        real_replace(src, dst)
        seen.append(state.read_bytes())

    synced: list[int] = []
    real_fsync = os.fsync

    def fsync_and_count(fd):
        synced.append(fd)
        real_fsync(fd)

    monkeypatch.setattr(security.os, "replace", replace_then_look)
    monkeypatch.setattr(security.os, "fsync", fsync_and_count)
    assert auth.admit(command(4), NOW).accepted
    assert len(seen) == 1 and json.loads(seen[0])["high_water"] == {"ground1": 4}
    assert len(synced) == 2  # the file's bytes, then the folder's entry


def test_a_mark_that_cannot_be_persisted_refuses_the_command(tmp_path, monkeypatch):
    auth = rover(tmp_path / "replay.json")

    def disk_full(path, data, *, mode=0o600):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(security, "write_atomically", disk_full)
    admission = auth.admit(command(1), NOW)
    assert admission.reason == RefusalReason.STATE_WRITE_FAILED and "No space left" in admission.detail
    monkeypatch.undo()
    assert auth.admit(command(1), NOW).accepted


@pytest.mark.parametrize("text, match", [
    ("not json", "not JSON"),
    ('{"format": "other", "rover": "rover_a", "high_water": {}}', "format"),
    (f'{{"format": "{STATE_FORMAT}", "rover": "rover_b", "high_water": {{}}}}', "belongs to rover"),
    (f'{{"format": "{STATE_FORMAT}", "rover": "rover_a", "high_water": {{"g": -1}}}}', "integers"),
    (f'{{"format": "{STATE_FORMAT}", "rover": "rover_a", "high_water": {{"g": "5"}}}}', "integers"),
])
def test_a_damaged_or_foreign_state_file_stops_the_start_instead_of_forgetting_marks(tmp_path, text, match):
    state = tmp_path / "replay.json"
    state.write_text(text)
    with pytest.raises(SecurityConfigError, match=match):
        ReplayState(ROVER, state)


def recorded_commands(path) -> list[Command]:
    with open(path, "rb") as f:
        return [msgspec.json.decode(m.data, type=Command)
                for _, ch, m in make_reader(f).iter_messages() if ch.topic == COMMAND_TOPIC]


def statuses(h: ComponentHarness) -> list[str]:
    return [m.status for t, m in h.messages if t == RESPONSE_TOPIC]


def test_commands_recorded_in_an_mcap_are_refused_by_a_restarted_process(tmp_path):
    state = tmp_path / "replay.json"
    mcap_path = tmp_path / "telemetry.mcap"
    h = ComponentHarness(Counter, params={"increment": 1.0})
    h.scheduler.command_filter = CommandAuthenticator({"ground1": KEY}, rover_id=ROVER, state_path=state,
                                                      now_ns=lambda: h.scheduler.time_ns)
    recorder = McapRecorder(mcap_path)
    h.bus.tap(recorder.record)
    signer = CommandSigner("ground1", KEY, rover_id=ROVER)
    for value in (100.0, 200.0, 300.0, 400.0):
        h.bus.publish(COMMAND_TOPIC, signer.sign("uut.RESET", {"value": value}))
        h.step()
    recorder.close()
    assert statuses(h) == ["OK"] * 4

    recorded = recorded_commands(mcap_path)
    assert len(recorded) == 4 and recorded[0].args == {"value": 100.0}
    restarted = ComponentHarness(Counter, params={"increment": 1.0})
    auth = CommandAuthenticator({"ground1": KEY}, rover_id=ROVER, state_path=state,
                                now_ns=lambda: restarted.scheduler.time_ns)
    restarted.scheduler.command_filter = auth
    restarted.step(2)
    for cmd in recorded:
        restarted.bus.publish(COMMAND_TOPIC, cmd)
        restarted.step()
    assert statuses(restarted) == ["UNAUTHORISED"] * 4
    assert auth.stats().refused_by_reason == {"replayed": 4}
    assert max(m.value for m in restarted.outputs("count")) < 100.0
    fresh = signer.sign("uut.RESET", {"value": 500.0})
    restarted.bus.publish(COMMAND_TOPIC, fresh)
    restarted.step()
    assert statuses(restarted)[-1] == "OK"
