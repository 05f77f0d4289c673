"""Command security: only signed commands from known sessions run; replayed, forged, unsigned and
malformed ones are refused, never executed, and logged as security events."""

from __future__ import annotations

import msgspec
import pytest
from hypothesis import given
from hypothesis import strategies as st

from fsw.examples import Counter
from fsw.msgs.core import Command
from fsw.scheduler import COMMAND_TOPIC, RESPONSE_TOPIC
from fsw.security import CommandAuthenticator, CommandSigner, SecurityConfigError, load_keys
from fsw.testing import ComponentHarness

KEY = bytes(range(32))


def harness() -> tuple[ComponentHarness, CommandAuthenticator]:
    h = ComponentHarness(Counter, params={"increment": 1.0})
    auth = CommandAuthenticator({"ground1": KEY}, now_ns=lambda: h.scheduler.time_ns)
    h.scheduler.command_filter = auth
    return h, auth


def send(h: ComponentHarness, cmd: Command) -> str:
    h.bus.publish(COMMAND_TOPIC, cmd)
    h.step()
    return [m for t, m in h.messages if t == RESPONSE_TOPIC][-1].status


def test_signed_command_runs_and_replay_is_refused():
    h, auth = harness()
    signer = CommandSigner("ground1", KEY)
    cmd = signer.sign("uut.RESET", {"value": 100.0})
    assert send(h, cmd) == "OK"
    assert send(h, cmd) == "UNAUTHORISED"
    events = h.events("security_command_refused")
    assert len(events) == 1 and "replayed" in events[0].message and events[0].severity == "WARNING_HI"
    assert auth.refused == 1


def test_forged_unsigned_unknown_and_malformed_are_never_executed():
    h, _ = harness()
    h.step(3)
    good = CommandSigner("ground1", KEY).sign("uut.RESET", {"value": 1000.0})
    forged = msgspec.structs.replace(good, args={"value": 5000.0})
    intruder = CommandSigner("mallory", bytes(32)).sign("uut.RESET", {"value": 7.0})
    unsigned = Command(opcode="uut.RESET", args={"value": 9.0}, session="ground1", nonce="5")
    malformed = msgspec.structs.replace(good, nonce="five")
    for cmd, why in ((forged, "bad_signature"), (intruder, "unknown_session"), (unsigned, "unsigned"),
                     (malformed, "malformed")):
        assert send(h, cmd) == "UNAUTHORISED"
        assert why in h.events("security_command_refused")[-1].message
    values = [m.value for m in h.outputs("count")]
    assert values == [float(i) for i in range(1, len(values) + 1)]


@given(nonces=st.lists(st.integers(1, 50), min_size=1, max_size=20))
def test_only_strictly_increasing_nonces_are_accepted(nonces):
    auth = CommandAuthenticator({"g": KEY}, now_ns=lambda: 0)
    accepted = []
    for n in nonces:
        signer = CommandSigner("g", KEY, start_seq=n - 1)
        ok, _ = auth(signer.sign("x.Y"))
        if ok:
            accepted.append(n)
    assert accepted == sorted(set(accepted)) and accepted[0] == nonces[0]


def test_keys_file_errors_are_clear(tmp_path):
    f = tmp_path / "keys.toml"
    f.write_text('[sessions]\nground1 = "abcd"\n')
    with pytest.raises(SecurityConfigError, match="at least 16 bytes"):
        load_keys(f)
    f.write_text('[sessions]\nground1 = "zz"\n')
    with pytest.raises(SecurityConfigError, match="not hex"):
        load_keys(f)
    f.write_text(f'[sessions]\nground1 = "{KEY.hex()}"\n')
    assert load_keys(f) == {"ground1": KEY}
