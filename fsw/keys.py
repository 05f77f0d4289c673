"""Ground keys: make, rotate, revoke and list the keys that let an operator command a rover (`fsw keys`).

A keys file is TOML, private to its owner (mode 0600), never inside a source checkout:

    # rover-fsw keys: secret, keep mode 0600
    revoked = ["old_console"]

    [sessions]
    ground1 = "<64 hex digits>"

The same format serves both sides: an operator's ground key file holds their session's key; the rover's
keys file (the deployment's `security.keys_file`) holds every session it trusts and the revocation list.
A revoked session's key is deleted and its name kept, so its commands are refused as `revoked`, not as
merely unknown. Keys come from the operating system's cryptographic generator (`secrets`), not from a
seeded generator: a reproducible key is a published key.

`GroundSequence` keeps the ground's next sequence number per session in a small file, so that commands
keep rising above the rover's persisted high-water mark across console restarts.
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path

import msgspec

from fsw.security import NAME_PATTERN, KeyRing, SecurityConfigError, key_fingerprint, parse_keys_text, write_atomically

KEY_BYTES = 32
KEY_FILE_MODE = 0o600
_PROJECT_ROOT = Path(__file__).resolve().parents[1]


class KeyFileError(ValueError):
    """A keys file cannot be made or changed as asked (the message names the file and why)."""


class KeyInfo(msgspec.Struct, frozen=True, kw_only=True):
    """A session as `fsw keys list` shows it: the fingerprint names the key without revealing it."""

    session: str
    fingerprint: str = ""
    revoked: bool = False


def default_key_dir() -> Path:
    """Where keys live unless told otherwise: `$XDG_CONFIG_HOME/rover-fsw/keys` (or ~/.config/...)."""
    base = os.environ.get("XDG_CONFIG_HOME") or str(Path.home() / ".config")
    return Path(base) / "rover-fsw" / "keys"


def checkout_containing(path: Path) -> Path | None:
    """The source checkout `path` would fall in: this project's, or any folder holding `.git`."""
    resolved = path.expanduser().resolve()
    if resolved == _PROJECT_ROOT or _PROJECT_ROOT in resolved.parents:
        return _PROJECT_ROOT
    for folder in resolved.parents:
        if (folder / ".git").exists():
            return folder
    return None


def _check_session(session: str) -> None:
    if not NAME_PATTERN.fullmatch(session):
        raise KeyFileError(f"session {session!r} is not 1-64 of [A-Za-z0-9_-]")


def _read(path: Path) -> KeyRing:
    try:
        text = path.read_text()
    except OSError as exc:
        raise KeyFileError(f"{path}: cannot read keys file: {exc.strerror}") from exc
    try:
        return parse_keys_text(text, str(path))
    except SecurityConfigError as exc:
        raise KeyFileError(str(exc)) from exc


def _write(path: Path, ring: KeyRing) -> None:
    """The keys file, atomically and with mode 0600 from its first byte."""
    lines = ["# rover-fsw keys: secret, keep mode 0600", f"revoked = {json.dumps(sorted(ring.revoked))}", "",
             "[sessions]"]
    lines += [f'{name} = "{key.hex()}"' for name, key in sorted(ring.keys.items())]
    write_atomically(path, ("\n".join(lines) + "\n").encode(), mode=KEY_FILE_MODE)


def _refuse_checkout(path: Path) -> None:
    checkout = checkout_containing(path)
    if checkout is not None:
        raise KeyFileError(f"{path}: refusing to write a key inside the source checkout {checkout} (it could "
                           f"be committed); use a path outside it, e.g. {default_key_dir() / 'ground.toml'}")


def make_key(path: str | Path, session: str, *, force: bool = False) -> KeyInfo:
    """Add a new random key for `session` to the keys file at `path` (created with mode 0600).

    Refuses a path inside a source checkout, and a session that already has a key unless `force`.
    """
    p = Path(path).expanduser()
    _check_session(session)
    _refuse_checkout(p)
    ring = _read(p) if p.exists() else KeyRing(keys={})
    if session in ring.keys and not force:
        raise KeyFileError(f"{p}: session {session!r} already has a key (fingerprint "
                           f"{key_fingerprint(ring.keys[session])}); use rotate, or force to overwrite")
    p.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
    key = secrets.token_bytes(KEY_BYTES)
    _write(p, KeyRing(keys={**ring.keys, session: key}, revoked=ring.revoked - {session}))
    return KeyInfo(session=session, fingerprint=key_fingerprint(key))


def rotate(path: str | Path, session: str) -> KeyInfo:
    """Replace `session`'s key with a new random one; commands signed with the old key are refused."""
    p = Path(path).expanduser()
    _check_session(session)
    _refuse_checkout(p)
    ring = _read(p)
    if session in ring.revoked:
        raise KeyFileError(f"{p}: session {session!r} is revoked; make a key for a new session instead")
    if session not in ring.keys:
        raise KeyFileError(f"{p}: no session {session!r} to rotate (sessions: {sorted(ring.keys)})")
    key = secrets.token_bytes(KEY_BYTES)
    _write(p, KeyRing(keys={**ring.keys, session: key}, revoked=ring.revoked))
    return KeyInfo(session=session, fingerprint=key_fingerprint(key))


def revoke(keys_file: str | Path, session: str) -> KeyInfo:
    """Delete `session`'s key and list it as revoked, so the rover refuses its commands as `revoked`."""
    p = Path(keys_file).expanduser()
    _check_session(session)
    ring = _read(p)
    if session not in ring.keys and session not in ring.revoked:
        raise KeyFileError(f"{p}: no session {session!r} to revoke (sessions: {sorted(ring.keys)})")
    keys = {name: key for name, key in ring.keys.items() if name != session}
    _write(p, KeyRing(keys=keys, revoked=ring.revoked | {session}))
    return KeyInfo(session=session, revoked=True)


def list_keys(keys_file: str | Path) -> list[KeyInfo]:
    """Every session in the file, keyed ones with their fingerprint, then the revoked ones."""
    ring = _read(Path(keys_file).expanduser())
    keyed = [KeyInfo(session=name, fingerprint=key_fingerprint(key)) for name, key in sorted(ring.keys.items())]
    return keyed + [KeyInfo(session=name, revoked=True) for name in sorted(ring.revoked)]


def read_key(keys_file: str | Path, session: str | None = None) -> tuple[str, bytes]:
    """(session, key) to sign with: the named session, or the file's only one."""
    p = Path(keys_file).expanduser()
    ring = _read(p)
    if session is None:
        if len(ring.keys) != 1:
            raise KeyFileError(f"{p}: holds {len(ring.keys)} keyed sessions {sorted(ring.keys)}; name one")
        session = next(iter(ring.keys))
    if session in ring.revoked:
        raise KeyFileError(f"{p}: session {session!r} is revoked")
    key = ring.keys.get(session)
    if key is None:
        raise KeyFileError(f"{p}: no session {session!r} (sessions: {sorted(ring.keys)})")
    return session, key


class GroundSequence:
    """The ground's last used sequence number per session, persisted (atomically) in a JSON file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path).expanduser()

    def _load(self) -> dict[str, int]:
        try:
            data = json.loads(self.path.read_bytes())
        except FileNotFoundError:
            return {}
        except (OSError, ValueError) as exc:
            raise KeyFileError(f"{self.path}: cannot read ground sequence file: {exc}") from exc
        if not isinstance(data, dict) or not all(type(v) is int and v >= 0 for v in data.values()):
            raise KeyFileError(f"{self.path}: ground sequence file must map session names to integers >= 0")
        return data

    def next(self, session: str, *, at_least: int = 0) -> int:
        """A number above every one handed out before for `session` (and >= `at_least`), on disk first."""
        _check_session(session)
        marks = self._load()
        seq = max(marks.get(session, 0) + 1, at_least, 1)
        marks[session] = seq
        write_atomically(self.path, json.dumps(dict(sorted(marks.items()))).encode(), mode=KEY_FILE_MODE)
        return seq
