"""The tests bite: each signed field is shown to matter (drop it from the signed bytes and a forgery of it
passes), and any change of any signed field of a valid command is refused (hypothesis)."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import msgspec
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import fsw.security as security
from fsw.msgs.core import Command
from fsw.security import SIGNED_FIELDS, AdmissionPolicy, CommandAuthenticator, parse_envelope, sign_command

KEY = bytes(range(32))
ROVER = "rover_a"
NOW = 5_000_000_000
EXPIRES = NOW + 30_000_000_000


def shared_key_rover() -> CommandAuthenticator:
    """Two sessions with the same key, so that only the signed session name tells them apart."""
    return CommandAuthenticator({"ground1": KEY, "ground2": KEY}, rover_id=ROVER)


def signed(seq: int = 1, *, rover: str = ROVER, expires: int = EXPIRES) -> Command:
    return sign_command(KEY, "ground1", rover, "guidance.RESUME", {"speed": 0.5}, seq, expires)


def envelope(cmd: Command, **changes: Any) -> Command:
    return msgspec.structs.replace(cmd, nonce=msgspec.structs.replace(parse_envelope(cmd.nonce), **changes).encode())


def header(cmd: Command, **changes: Any) -> Command:
    return msgspec.structs.replace(cmd, header=msgspec.structs.replace(cmd.header, **changes))


def attack_rover(auth: CommandAuthenticator) -> Command:
    return envelope(signed(rover="rover_b"), rover=ROVER)


def attack_session(auth: CommandAuthenticator) -> Command:
    return msgspec.structs.replace(signed(), session="ground2")


def attack_seq(auth: CommandAuthenticator) -> Command:
    first = signed(1)
    assert auth.admit(first, NOW).accepted
    return envelope(first, seq=2)


def attack_expiry(auth: CommandAuthenticator) -> Command:
    return envelope(signed(expires=NOW - 1), expires_ns=EXPIRES)


def replace(**changes: Any) -> Callable[[CommandAuthenticator], Command]:
    return lambda auth: msgspec.structs.replace(signed(), **changes)


def replace_header(**changes: Any) -> Callable[[CommandAuthenticator], Command]:
    return lambda auth: header(signed(), **changes)


ATTACKS: dict[str, Callable[[CommandAuthenticator], Command]] = {
    "rover": attack_rover,
    "session": attack_session,
    "seq": attack_seq,
    "expires_ns": attack_expiry,
    "cmd_seq": replace(cmd_seq=77),
    "opcode": replace(opcode="fdir.DISABLE"),
    "args": replace(args={"speed": 9.0}),
    "header.seq": replace_header(seq=77),
    "header.stamp_ns": replace_header(stamp_ns=77),
    "header.source": replace_header(source="ground2"),
}


def test_every_signed_field_has_an_attack():
    assert set(ATTACKS) == set(SIGNED_FIELDS)


@pytest.mark.parametrize("field", SIGNED_FIELDS)
def test_the_real_encoding_refuses_the_attack_on(field):
    auth = shared_key_rover()
    assert not auth.admit(ATTACKS[field](auth), NOW).accepted


@pytest.mark.parametrize("field", SIGNED_FIELDS)
def test_leaving_a_field_out_of_the_signed_bytes_lets_its_attack_through(monkeypatch, field):
    monkeypatch.setattr(security, "SIGNED_FIELDS", tuple(f for f in SIGNED_FIELDS if f != field))
    auth = shared_key_rover()
    admission = auth.admit(ATTACKS[field](auth), NOW)
    assert admission.accepted, f"dropping {field} from the signature should open the attack: {admission}"


def test_the_domain_prefix_separates_encodings(monkeypatch):
    cmd = signed()
    monkeypatch.setattr(security, "SIGNED_DOMAIN", b"rover-fsw/cmd/v0")
    assert shared_key_rover().admit(cmd, NOW).reason == "bad_signature"


NAMES = st.from_regex(security.NAME_PATTERN, fullmatch=True)
INT64 = st.integers(0, (1 << 63) - 1)
JSON_SCALARS = st.none() | st.booleans() | st.integers(-(1 << 63), (1 << 63) - 1) | st.floats(
    allow_nan=False, allow_infinity=False) | st.text(max_size=20)
ARGS = st.dictionaries(st.text(max_size=12), st.recursive(JSON_SCALARS, lambda inner: st.lists(inner, max_size=3)
                                                          | st.dictionaries(st.text(max_size=5), inner, max_size=3),
                                                          max_leaves=8), max_size=4)
MUTATIONS: dict[str, st.SearchStrategy[Any]] = {
    "rover": NAMES, "session": NAMES, "seq": st.integers(1, (1 << 63) - 1), "expires_ns": INT64,
    "cmd_seq": st.integers(-(1 << 63), (1 << 63) - 1), "opcode": st.text(max_size=140), "args": ARGS,
    "header.seq": st.integers(-(1 << 63), (1 << 63) - 1), "header.stamp_ns": st.integers(-(1 << 63), (1 << 63) - 1),
    "header.source": st.text(max_size=140),
}


def mutate(cmd: Command, field: str, value: Any) -> Command:
    if field in ("rover", "seq", "expires_ns"):
        return envelope(cmd, **{field: value})
    if field.startswith("header."):
        return header(cmd, **{field.removeprefix("header."): value})
    return msgspec.structs.replace(cmd, **{field: value})


def current(cmd: Command, field: str) -> Any:
    env = parse_envelope(cmd.nonce)
    values = security.signed_values(cmd, env)
    return values[field]


@settings(max_examples=300, deadline=None)
@given(field=st.sampled_from(SIGNED_FIELDS), data=st.data())
def test_any_change_of_any_signed_field_is_refused_and_the_original_still_runs(field, data):
    assert set(MUTATIONS) == set(SIGNED_FIELDS)
    auth = CommandAuthenticator({"ground1": KEY, "ground2": bytes(32)}, rover_id=ROVER,
                                policy=AdmissionPolicy(max_lifetime_ns=1 << 62))
    original = signed(seq=3)
    value = data.draw(MUTATIONS[field].filter(lambda v: v != current(original, field)), label=field)
    forged = mutate(original, field, value)
    assert not auth.admit(forged, NOW).accepted
    assert auth.admit(original, NOW).accepted
