"""Key management (`fsw keys`): keys are private files outside the checkout, never silently overwritten;
rotation retires the old key, revocation makes the rover refuse the session as `revoked`."""

from __future__ import annotations

import stat
from pathlib import Path

import pytest

import fsw
from fsw.keys import GroundSequence, KeyFileError, list_keys, make_key, read_key, revoke, rotate
from fsw.msgs.core import Command
from fsw.security import (
    CommandAuthenticator,
    RefusalReason,
    SecurityConfigError,
    default_state_path,
    load_key_ring,
    sign_command,
)

ROVER = "rover_a"
NOW = 1_000_000_000


def signed(key: bytes, seq: int, session: str = "ground1") -> Command:
    return sign_command(key, session, ROVER, "fsw.NOOP", {}, seq, NOW + 10_000_000_000)


def test_make_key_writes_a_private_file_and_refuses_to_overwrite(tmp_path):
    path = tmp_path / "ground" / "keys.toml"
    info = make_key(path, "ground1")
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    session, key = read_key(path)
    assert session == "ground1" and len(key) == 32 and info.fingerprint and info.fingerprint not in path.read_text()
    with pytest.raises(KeyFileError, match="already has a key"):
        make_key(path, "ground1")
    assert read_key(path) == (session, key)
    again = make_key(path, "ground1", force=True)
    assert again.fingerprint != info.fingerprint
    make_key(path, "ground2")
    assert [k.session for k in list_keys(path)] == ["ground1", "ground2"]
    assert sorted(p.name for p in path.parent.iterdir()) == ["keys.toml"]


def test_make_key_refuses_the_source_checkout_and_any_git_work_tree(tmp_path):
    repo_root = Path(fsw.__file__).resolve().parents[1]
    with pytest.raises(KeyFileError, match="inside the source checkout"):
        make_key(repo_root / "keys.toml", "ground1")
    assert not (repo_root / "keys.toml").exists()
    (tmp_path / "other" / ".git").mkdir(parents=True)
    with pytest.raises(KeyFileError, match="inside the source checkout"):
        make_key(tmp_path / "other" / "deep" / "keys.toml", "ground1")
    with pytest.raises(KeyFileError, match="session"):
        make_key(tmp_path / "keys.toml", "has space")


def test_rover_accepts_a_made_key_and_refuses_it_after_rotation(tmp_path):
    keys = tmp_path / "keys.toml"
    make_key(keys, "ground1")
    _, old = read_key(keys)
    auth = CommandAuthenticator.from_keys_file(keys, rover_id=ROVER, now_ns=lambda: NOW)
    assert auth.admit(signed(old, 1), NOW).accepted
    rotate(keys, "ground1")
    _, new = read_key(keys)
    assert new != old
    auth.replace_keys(load_key_ring(keys))
    assert auth.admit(signed(old, 2), NOW).reason == RefusalReason.BAD_SIGNATURE
    assert auth.admit(signed(new, 1), NOW).reason == RefusalReason.REPLAYED
    assert auth.admit(signed(new, 2), NOW).accepted
    assert default_state_path(keys, ROVER).exists()
    with pytest.raises(KeyFileError, match="no session"):
        rotate(keys, "nobody")


def test_a_revoked_session_is_refused_as_revoked_even_after_a_restart(tmp_path):
    keys = tmp_path / "keys.toml"
    make_key(keys, "ground1")
    make_key(keys, "ground2")
    _, key1 = read_key(keys, "ground1")
    _, key2 = read_key(keys, "ground2")
    revoke(keys, "ground1")
    assert key1.hex() not in keys.read_text()
    auth = CommandAuthenticator.from_keys_file(keys, rover_id=ROVER, now_ns=lambda: NOW)
    assert auth.admit(signed(key1, 1), NOW).reason == RefusalReason.REVOKED
    assert auth.admit(signed(key2, 1, "ground2"), NOW).accepted
    assert [(k.session, k.revoked) for k in list_keys(keys)] == [("ground2", False), ("ground1", True)]
    revoke(keys, "ground1")
    with pytest.raises(KeyFileError, match="revoked"):
        rotate(keys, "ground1")
    with pytest.raises(KeyFileError, match="revoked"):
        read_key(keys, "ground1")
    revoke(keys, "ground2")
    assert load_key_ring(keys).keys == {}
    with pytest.raises(KeyFileError, match="no session"):
        revoke(keys, "ground3")


def test_the_rover_refuses_a_keys_file_others_can_read(tmp_path):
    keys = tmp_path / "keys.toml"
    make_key(keys, "ground1")
    keys.chmod(0o644)
    with pytest.raises(SecurityConfigError, match="chmod 600"):
        load_key_ring(keys)
    with pytest.raises(SecurityConfigError, match="chmod 600"):
        CommandAuthenticator.from_keys_file(keys, rover_id=ROVER, now_ns=lambda: NOW)


@pytest.mark.parametrize("text, match", [
    ('[sessions]\ng = "abcd"\n', "at least 16 bytes"),
    ('[sessions]\ng = "zz"\n', "not hex"),
    ('revoked = "g"\n', "revoked must be a list"),
    ('[sessions]\ng = "' + "00" * 16 + '"\n[extra]\n', "unknown entries"),
    ('revoked = ["g"]\n[sessions]\ng = "' + "00" * 16 + '"\n', "both keyed and revoked"),
    ("", "needs a \\[sessions\\] table"),
    ('[sessions]\n"a.b" = "' + "00" * 16 + '"\n', "name is not"),
])
def test_keys_file_errors_name_the_file_and_the_problem(tmp_path, text, match):
    keys = tmp_path / "keys.toml"
    keys.write_text(text)
    keys.chmod(0o600)
    with pytest.raises(SecurityConfigError, match=match) as info:
        load_key_ring(keys)
    assert str(keys) in str(info.value)


def test_ground_sequence_keeps_rising_across_console_restarts(tmp_path):
    path = tmp_path / "ground.seq.json"
    assert [GroundSequence(path).next("ground1") for _ in range(3)] == [1, 2, 3]
    assert GroundSequence(path).next("ground2") == 1
    assert GroundSequence(path).next("ground1", at_least=10) == 10
    assert GroundSequence(path).next("ground1") == 11
    assert stat.S_IMODE(path.stat().st_mode) == 0o600
    path.write_text("[]")
    with pytest.raises(KeyFileError, match="must map"):
        GroundSequence(path).next("ground1")
