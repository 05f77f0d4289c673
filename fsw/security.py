"""Command security: commands are accepted only from authenticated ground sessions.

Each ground session holds a key named by the deployment (a keys file). A command carries its session,
a nonce that must increase for that session, and an HMAC-SHA256 over (session, nonce, opcode, canonical
arguments). An unknown session, a missing or wrong signature, a replayed (non-increasing) nonce or a
malformed command is refused: never executed, answered UNAUTHORISED, and logged as a security event.

Why not zenoh's own access control: zenoh 1.x authenticates peers (user/password, TLS) and filters key
expressions per interface, which protects transport but not the command itself; signing makes the
authorisation end-to-end (it survives routers, replay tools and the CAN gateway) and testable here.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import tomllib
from pathlib import Path
from typing import Any

from fsw.messages import Header
from fsw.msgs.core import Command


class SecurityConfigError(ValueError):
    """The keys file is missing or malformed."""


def canonical(session: str, nonce: str, opcode: str, args: dict[str, Any]) -> bytes:
    """The bytes a signature covers."""
    return json.dumps([session, nonce, opcode, args], sort_keys=True, separators=(",", ":")).encode()


def load_keys(path: str | Path) -> dict[str, bytes]:
    """`[sessions]` table of session -> hex key (at least 16 bytes) from a TOML keys file."""
    p = Path(path)
    try:
        data = tomllib.loads(p.read_text())
    except OSError as exc:
        raise SecurityConfigError(f"{p}: cannot read keys file: {exc.strerror}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise SecurityConfigError(f"{p}: not valid TOML: {exc}") from exc
    sessions = data.get("sessions")
    if not isinstance(sessions, dict) or not sessions:
        raise SecurityConfigError(f"{p}: needs a [sessions] table of session = \"hex key\"")
    keys = {}
    for name, value in sessions.items():
        try:
            key = bytes.fromhex(str(value))
        except ValueError as exc:
            raise SecurityConfigError(f"{p}: sessions.{name}: key is not hex") from exc
        if len(key) < 16:
            raise SecurityConfigError(f"{p}: sessions.{name}: key must be at least 16 bytes, got {len(key)}")
        keys[name] = key
    return keys


class CommandSigner:
    """Ground side: builds signed commands for one session."""

    def __init__(self, session: str, key: bytes, *, start_nonce: int = 0) -> None:
        self.session = session
        self.key = key
        self.nonce = start_nonce

    def sign(self, opcode: str, args: dict[str, Any] | None = None, *, cmd_seq: int | None = None) -> Command:
        self.nonce += 1
        args = dict(args or {})
        nonce = str(self.nonce)
        signature = hmac.new(self.key, canonical(self.session, nonce, opcode, args), hashlib.sha256).hexdigest()
        return Command(header=Header(seq=self.nonce, source=self.session), opcode=opcode, args=args,
                       cmd_seq=cmd_seq if cmd_seq is not None else self.nonce, session=self.session, nonce=nonce,
                       signature=signature)


class CommandAuthenticator:
    """Flight side: the scheduler's command filter. Returns (accepted, reason)."""

    def __init__(self, keys: dict[str, bytes]) -> None:
        self.keys = keys
        self.last_nonce: dict[str, int] = {}
        self.refused = 0

    def __call__(self, cmd: Command) -> tuple[bool, str]:
        ok, why = self._check(cmd)
        if not ok:
            self.refused += 1
        return ok, why

    def _check(self, cmd: Command) -> tuple[bool, str]:
        key = self.keys.get(cmd.session)
        if key is None:
            return False, f"unauthenticated session {cmd.session!r}"
        if not cmd.signature:
            return False, "unsigned command"
        try:
            nonce = int(cmd.nonce)
        except ValueError:
            return False, f"malformed nonce {cmd.nonce!r}"
        try:
            expected = hmac.new(key, canonical(cmd.session, cmd.nonce, cmd.opcode, cmd.args), hashlib.sha256)
        except TypeError as exc:
            return False, f"malformed arguments: {exc}"
        if not hmac.compare_digest(expected.hexdigest(), cmd.signature):
            return False, "bad signature"
        last = self.last_nonce.get(cmd.session, 0)
        if nonce <= last:
            return False, f"replayed command (nonce {nonce} <= last accepted {last})"
        self.last_nonce[cmd.session] = nonce
        return True, ""
