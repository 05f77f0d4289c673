"""Command security: the rover runs only commands that a known, unrevoked ground session signed for it.

What a command must prove, checked in this order (cheapest first, so a flood of forgeries costs little):

1. shape: a 64-hex-digit signature, short strings, a well-formed envelope (see below);
2. who: its session has a key in the keys file and is not on the file's revocation list;
3. where: the envelope names this rover;
4. when: it has not expired in the rover's time (sim time in SIL) and does not claim an expiry further
   ahead than `AdmissionPolicy.max_lifetime_ns`;
5. order: its sequence number is above the session's high-water mark, which is persisted (written
   atomically and fsynced before the command is accepted), so a command recorded in an MCAP and replayed
   into a restarted process is refused;
6. authenticity: HMAC-SHA256 (compared with `hmac.compare_digest`) over every field of the command;
7. rate: at most `max_per_window` authenticated commands per session per window of rover time.

The envelope rides in the `Command.nonce` field, so the message type needs no new fields:
`v1:<rover id>:<sequence number>:<expiry, rover time ns>` (canonical decimal integers, sequence >= 1).

The signed bytes are `SIGNED_DOMAIN + b"\\n" + canonical JSON` of an object holding each field named in
`SIGNED_FIELDS` (rover, session, seq, expires_ns, cmd_seq, opcode, args, header.seq, header.stamp_ns,
header.source); canonical JSON is sorted keys, no spaces, ASCII only, finite floats, string keys only,
integers within int64. A new encoding gets a new domain (`rover-fsw/cmd/v2`), never a silent change.

Why not zenoh's own access control alone: it protects transport, not the command; a signature makes the
authorisation end-to-end (it survives routers, replay tools and the CAN gateway) and testable here.
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import json
import math
import os
import re
import threading
import tomllib
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import msgspec

from fsw.events import EventThrottle
from fsw.messages import Header
from fsw.msgs.core import Command

SIGNED_DOMAIN = b"rover-fsw/cmd/v1"
ENVELOPE_VERSION = "v1"
SIGNED_FIELDS: tuple[str, ...] = ("rover", "session", "seq", "expires_ns", "cmd_seq", "opcode", "args",
                                  "header.seq", "header.stamp_ns", "header.source")
STATE_FORMAT = "rover-fsw/replay-state/v1"
DEFAULT_ROVER_ID = "rover0"

NAME_PATTERN = re.compile(r"[A-Za-z0-9_-]{1,64}")
SIGNATURE_HEX_LEN = 64
MAX_OPCODE_LEN = 128
MAX_NONCE_LEN = 160
MAX_SOURCE_LEN = 128
MAX_SIGNED_BYTES = 16_384
MAX_ARGS_DEPTH = 16
_INT64 = 1 << 63


class SecurityConfigError(ValueError):
    """The keys file or the replay-state file is missing, malformed or unsafe."""


class CanonicalEncodingError(ValueError):
    """Command arguments that have no canonical encoding (NaN, non-string keys, huge integers, ...)."""


class RefusalReason(enum.StrEnum):
    """Why a command was refused: a stable code for telemetry, tests and operators."""

    UNSIGNED = "unsigned"
    BAD_LENGTH = "bad_length"
    MALFORMED = "malformed"
    UNKNOWN_SESSION = "unknown_session"
    REVOKED = "revoked"
    WRONG_ROVER = "wrong_rover"
    EXPIRED = "expired"
    EXPIRY_TOO_FAR = "expiry_too_far"
    REPLAYED = "replayed"
    BAD_SIGNATURE = "bad_signature"
    RATE_LIMITED = "rate_limited"
    STATE_WRITE_FAILED = "state_write_failed"


# -- signed bytes ------------------------------------------------------------------------------------------


class Envelope(msgspec.Struct, frozen=True, kw_only=True):
    """What the `nonce` field carries: the target rover, the session's sequence number and the expiry."""

    rover: str
    seq: int
    expires_ns: int

    def encode(self) -> str:
        return f"{ENVELOPE_VERSION}:{self.rover}:{self.seq}:{self.expires_ns}"


def parse_envelope(nonce: str) -> Envelope:
    """The envelope in a command's `nonce` field; ValueError naming what is wrong."""
    parts = nonce.split(":")
    if len(parts) != 4 or parts[0] != ENVELOPE_VERSION:
        raise ValueError(f"nonce {nonce[:40]!r} is not '{ENVELOPE_VERSION}:<rover>:<seq>:<expires_ns>'")
    _, rover, seq_text, expires_text = parts
    if not NAME_PATTERN.fullmatch(rover):
        raise ValueError(f"envelope rover id {rover[:40]!r} is not 1-64 of [A-Za-z0-9_-]")
    seq = _canonical_uint(seq_text, "sequence number")
    if seq < 1:
        raise ValueError("envelope sequence number must be >= 1")
    return Envelope(rover=rover, seq=seq, expires_ns=_canonical_uint(expires_text, "expiry"))


def _canonical_uint(text: str, what: str) -> int:
    if not (text.isascii() and text.isdigit()) or len(text) > 19 or (len(text) > 1 and text[0] == "0"):
        raise ValueError(f"envelope {what} {text[:24]!r} is not a canonical decimal integer")
    value = int(text)
    if value >= _INT64:
        raise ValueError(f"envelope {what} {value} does not fit in int64")
    return value


def _check_canonical(value: Any, where: str, depth: int) -> None:
    """Refuse values whose JSON encoding would not be one-to-one (so two commands never share bytes)."""
    if depth > MAX_ARGS_DEPTH:
        raise CanonicalEncodingError(f"{where}: nested deeper than {MAX_ARGS_DEPTH}")
    if value is None or isinstance(value, (bool, str)):
        return
    if isinstance(value, int):
        if not -_INT64 <= value < _INT64:
            raise CanonicalEncodingError(f"{where}: integer {value} does not fit in int64")
        return
    if isinstance(value, float):
        if not math.isfinite(value):
            raise CanonicalEncodingError(f"{where}: {value} has no canonical encoding")
        return
    if isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            _check_canonical(item, f"{where}[{i}]", depth + 1)
        return
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                raise CanonicalEncodingError(f"{where}: key {key!r} is not a string")
            _check_canonical(item, f"{where}.{key}", depth + 1)
        return
    raise CanonicalEncodingError(f"{where}: {type(value).__name__} has no canonical encoding")


def canonical_json(value: Any, where: str = "args") -> bytes:
    """Canonical JSON of plain data: sorted keys, no spaces, ASCII, finite floats, string keys."""
    _check_canonical(value, where, 0)
    return json.dumps(value, sort_keys=True, separators=(",", ":"), ensure_ascii=True,
                      allow_nan=False).encode("ascii")


def signed_values(cmd: Command, envelope: Envelope) -> dict[str, Any]:
    """Every field a signature covers, by the names in SIGNED_FIELDS."""
    return {"rover": envelope.rover, "session": cmd.session, "seq": envelope.seq,
            "expires_ns": envelope.expires_ns, "cmd_seq": cmd.cmd_seq, "opcode": cmd.opcode,
            "args": cmd.args, "header.seq": cmd.header.seq, "header.stamp_ns": cmd.header.stamp_ns,
            "header.source": cmd.header.source}


_INT_FIELDS = ("seq", "expires_ns", "cmd_seq", "header.seq", "header.stamp_ns")
_STR_FIELDS = ("rover", "session", "opcode", "header.source")


def signed_bytes(cmd: Command, envelope: Envelope) -> bytes:
    """The bytes a signature covers: the domain, a newline, canonical JSON of the SIGNED_FIELDS."""
    values = signed_values(cmd, envelope)
    for name in _INT_FIELDS:
        if type(values[name]) is not int or not -_INT64 <= values[name] < _INT64:
            raise CanonicalEncodingError(f"{name}: {values[name]!r} is not an int64")
    for name in _STR_FIELDS:
        if type(values[name]) is not str:
            raise CanonicalEncodingError(f"{name}: {type(values[name]).__name__} is not a string")
    if not isinstance(values["args"], dict):
        raise CanonicalEncodingError(f"args: {type(values['args']).__name__} is not a table")
    _check_canonical(values["args"], "args", 0)
    body = json.dumps({name: values[name] for name in SIGNED_FIELDS}, sort_keys=True, separators=(",", ":"),
                      ensure_ascii=True, allow_nan=False)
    return SIGNED_DOMAIN + b"\n" + body.encode("ascii")


def signature_of(key: bytes, cmd: Command, envelope: Envelope) -> str:
    return hmac.digest(key, signed_bytes(cmd, envelope), "sha256").hex()


def sign_command(key: bytes, session: str, rover_id: str, opcode: str, args: dict[str, Any] | None,
                 seq: int, expires_ns: int, *, cmd_seq: int | None = None, stamp_ns: int = 0) -> Command:
    """Ground side: a command for `rover_id`, signed by `session`, valid until `expires_ns` rover time.

    `seq` must increase for every command of the session (the rover refuses any at or below the highest
    it accepted); `cmd_seq` (default `seq`) is the operator's own number, echoed in the response.
    """
    if not NAME_PATTERN.fullmatch(session):
        raise ValueError(f"session {session!r} is not 1-64 of [A-Za-z0-9_-]")
    if not NAME_PATTERN.fullmatch(rover_id):
        raise ValueError(f"rover id {rover_id!r} is not 1-64 of [A-Za-z0-9_-]")
    if not 1 <= seq < _INT64 or not 0 <= expires_ns < _INT64:
        raise ValueError(f"sequence number {seq} must be in [1, 2**63) and expiry {expires_ns} in [0, 2**63)")
    envelope = Envelope(rover=rover_id, seq=seq, expires_ns=expires_ns)
    unsigned = Command(header=Header(seq=seq, stamp_ns=stamp_ns, source=session), opcode=opcode,
                       args=dict(args or {}), cmd_seq=seq if cmd_seq is None else cmd_seq, session=session,
                       nonce=envelope.encode())
    return msgspec.structs.replace(unsigned, signature=signature_of(key, unsigned, envelope))


class CommandSigner:
    """Ground side, one session: numbers its commands and sets each expiry `lifetime_ns` ahead."""

    def __init__(self, session: str, key: bytes, *, rover_id: str = DEFAULT_ROVER_ID, start_seq: int = 0,
                 lifetime_ns: int = 60_000_000_000) -> None:
        self.session = session
        self.key = key
        self.rover_id = rover_id
        self.seq = start_seq
        self.lifetime_ns = lifetime_ns

    def sign(self, opcode: str, args: dict[str, Any] | None = None, *, rover_time_ns: int = 0,
             cmd_seq: int | None = None) -> Command:
        """The next command; it expires `lifetime_ns` after `rover_time_ns` (the rover's clock now)."""
        self.seq += 1
        return sign_command(self.key, self.session, self.rover_id, opcode, args, self.seq,
                            rover_time_ns + self.lifetime_ns, cmd_seq=cmd_seq)


# -- keys file -------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class KeyRing:
    """The rover's view of the keys file: session -> key, and the sessions revoked."""

    keys: dict[str, bytes]
    revoked: frozenset[str] = frozenset()


def key_fingerprint(key: bytes) -> str:
    """A short public name of a key (first 8 bytes of its SHA-256), safe to print and record."""
    return hashlib.sha256(key).hexdigest()[:16]


def parse_keys_text(text: str, where: str) -> KeyRing:
    """`[sessions]` session = "hex key" (>= 16 bytes) and an optional `revoked = [session, ...]`."""
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise SecurityConfigError(f"{where}: not valid TOML: {exc}") from exc
    sessions = data.get("sessions", {})
    revoked = data.get("revoked", [])
    if not isinstance(sessions, dict):
        raise SecurityConfigError(f"{where}: [sessions] must be a table of session = \"hex key\"")
    if not isinstance(revoked, list) or not all(isinstance(s, str) for s in revoked):
        raise SecurityConfigError(f"{where}: revoked must be a list of session names")
    unknown = sorted(set(data) - {"sessions", "revoked"})
    if unknown:
        raise SecurityConfigError(f"{where}: unknown entries {unknown} (expected [sessions] and revoked)")
    if not sessions and not revoked:
        raise SecurityConfigError(f"{where}: needs a [sessions] table of session = \"hex key\"")
    keys = {}
    for name, value in sessions.items():
        if not NAME_PATTERN.fullmatch(name):
            raise SecurityConfigError(f"{where}: sessions.{name}: name is not 1-64 of [A-Za-z0-9_-]")
        try:
            key = bytes.fromhex(str(value))
        except ValueError as exc:
            raise SecurityConfigError(f"{where}: sessions.{name}: key is not hex") from exc
        if len(key) < 16:
            raise SecurityConfigError(f"{where}: sessions.{name}: key must be at least 16 bytes, got {len(key)}")
        keys[name] = key
    both = sorted(set(keys) & set(revoked))
    if both:
        raise SecurityConfigError(f"{where}: sessions {both} are both keyed and revoked")
    return KeyRing(keys=keys, revoked=frozenset(revoked))


def load_key_ring(path: str | Path, *, require_private: bool = True) -> KeyRing:
    """The keys file the rover trusts; with `require_private`, refused when others may read it."""
    p = Path(path)
    try:
        mode = p.stat().st_mode
        text = p.read_text()
    except OSError as exc:
        raise SecurityConfigError(f"{p}: cannot read keys file: {exc.strerror}") from exc
    if require_private and mode & 0o077:
        raise SecurityConfigError(f"{p}: keys file is readable or writable by others (mode {mode & 0o777:o}); "
                                  f"run chmod 600 {p}")
    return parse_keys_text(text, str(p))


def load_keys(path: str | Path) -> dict[str, bytes]:
    """Session -> key from a keys file (no permission check: kept for existing callers)."""
    return load_key_ring(path, require_private=False).keys


# -- persisted replay state ------------------------------------------------------------------------------


def write_atomically(path: Path, data: bytes, *, mode: int = 0o600) -> None:
    """Write `data` so that `path` holds either the old or the new bytes, even across a crash:
    a temporary file in the same folder, fsynced, renamed over `path`, then the folder fsynced."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.{threading.get_ident()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, mode)
    try:
        os.fchmod(fd, mode)
        view = memoryview(data)
        while view:
            view = view[os.write(fd, view):]
        os.fsync(fd)
    except BaseException:
        os.close(fd)
        tmp.unlink(missing_ok=True)
        raise
    os.close(fd)
    try:
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    dir_fd = os.open(path.parent, os.O_RDONLY)
    try:
        os.fsync(dir_fd)
    finally:
        os.close(dir_fd)


def default_state_path(keys_file: str | Path, rover_id: str) -> Path:
    """Where a rover keeps its high-water marks by default: beside its keys file."""
    p = Path(keys_file)
    return p.with_name(f"{p.stem}.{rover_id}.replay.json")


class ReplayState:
    """Per-session high-water marks of accepted sequence numbers, persisted in a small JSON file:
    `{"format": "rover-fsw/replay-state/v1", "rover": "<id>", "high_water": {"<session>": <seq>}}`.

    A missing file is a first start (every mark 0). A file that cannot be read or parsed, or that belongs
    to another rover, is an error: starting with forgotten marks would re-open every recorded command.
    """

    def __init__(self, rover_id: str, path: str | Path | None) -> None:
        self.rover_id = rover_id
        self.path = Path(path) if path is not None else None
        self.high_water: dict[str, int] = self._load() if self.path is not None else {}

    def _load(self) -> dict[str, int]:
        assert self.path is not None
        try:
            raw = self.path.read_bytes()
        except FileNotFoundError:
            return {}
        except OSError as exc:
            raise SecurityConfigError(f"{self.path}: cannot read replay state: {exc.strerror}") from exc
        try:
            data = json.loads(raw)
        except (ValueError, UnicodeDecodeError) as exc:
            raise SecurityConfigError(f"{self.path}: replay state is not JSON ({exc}); restore it from a "
                                      f"backup or remove it knowing that recorded commands become valid") from exc
        if not isinstance(data, dict) or data.get("format") != STATE_FORMAT:
            raise SecurityConfigError(f"{self.path}: replay state format is not {STATE_FORMAT!r}")
        if data.get("rover") != self.rover_id:
            raise SecurityConfigError(f"{self.path}: replay state belongs to rover {data.get('rover')!r}, "
                                      f"not {self.rover_id!r}")
        marks = data.get("high_water")
        if not isinstance(marks, dict) or not all(
                isinstance(k, str) and type(v) is int and v >= 0 for k, v in marks.items()):
            raise SecurityConfigError(f"{self.path}: high_water must map session names to integers >= 0")
        return dict(marks)

    def get(self, session: str) -> int:
        return self.high_water.get(session, 0)

    def advance(self, session: str, seq: int) -> None:
        """Raise the session's mark to `seq`, durably (on disk, fsynced) before returning."""
        marks = {**self.high_water, session: seq}
        if self.path is not None:
            body = {"format": STATE_FORMAT, "rover": self.rover_id, "high_water": dict(sorted(marks.items()))}
            write_atomically(self.path, json.dumps(body, indent=1).encode() + b"\n")
        self.high_water = marks


# -- admission -------------------------------------------------------------------------------------------


class AdmissionPolicy(msgspec.Struct, frozen=True, kw_only=True):
    """Limits of admission. Times are rover time (sim time in SIL)."""

    max_per_window: int = 20          # authenticated commands per session per window
    window_ns: int = 1_000_000_000
    max_lifetime_ns: int = 3_600_000_000_000   # an expiry further ahead than this is refused
    event_limit: int = 5              # refusal events reported per reason per event window
    event_window_ns: int = 10_000_000_000


class Admission(msgspec.Struct, frozen=True, kw_only=True):
    """The verdict on one command. `session` is who sent it (trusted only when accepted)."""

    accepted: bool
    reason: str = ""                  # a RefusalReason value when refused
    detail: str = ""
    session: str = ""
    seq: int = 0
    key_fingerprint: str = ""
    log_event: bool = False           # refused and within the event budget: report it as an event

    @property
    def message(self) -> str:
        """One line for responses and events: `reason: detail`."""
        return f"{self.reason}: {self.detail}" if self.detail else self.reason


class SecurityStats(msgspec.Struct, frozen=True, kw_only=True):
    """Counters since start, for the scheduler to publish as telemetry."""

    admitted: int
    refused: int
    refused_by_reason: dict[str, int]
    admitted_by_session: dict[str, int]
    dropped: int                      # admitted but not executed (queue full), as reported by the caller
    events_suppressed: int            # refusals not reported as individual events (throttled)
    responses_suppressed: int         # refusals not answered individually (gate's answer queue full)

    def as_telemetry(self) -> dict[str, int]:
        """Flat channel -> value, every reason present (0 when none), for a TelemetryFrame."""
        values = {"admitted": self.admitted, "refused": self.refused, "dropped": self.dropped,
                  "events_suppressed": self.events_suppressed, "responses_suppressed": self.responses_suppressed}
        for reason in RefusalReason:
            values[f"refused_{reason.value}"] = self.refused_by_reason.get(reason.value, 0)
        return values


@dataclass
class _Window:
    start_ns: int
    count: int


@dataclass
class _Counters:
    admitted: int = 0
    refused: dict[str, int] = field(default_factory=dict)
    by_session: dict[str, int] = field(default_factory=dict)
    dropped: int = 0
    events_suppressed: int = 0
    responses_suppressed: int = 0


class CommandAuthenticator:
    """Flight side: decides, before anything is queued, whether a command may run.

    `admit(cmd, now_ns)` is the API; calling the object (`auth(cmd) -> (accepted, message)`) is kept for
    the scheduler's `command_filter`, reading the rover time from `now_ns` given at construction.
    Thread-safe: a bus callback thread may admit while the scheduler reads `stats()`.
    """

    def __init__(self, keys: dict[str, bytes] | KeyRing, *, rover_id: str = DEFAULT_ROVER_ID,
                 state_path: str | Path | None = None, now_ns: Callable[[], int] | None = None,
                 policy: AdmissionPolicy | None = None) -> None:
        if not NAME_PATTERN.fullmatch(rover_id):
            raise SecurityConfigError(f"rover id {rover_id!r} is not 1-64 of [A-Za-z0-9_-]")
        self.ring = keys if isinstance(keys, KeyRing) else KeyRing(keys=dict(keys))
        self.rover_id = rover_id
        self.state = ReplayState(rover_id, state_path)
        self.now_ns = now_ns
        self.policy = policy or AdmissionPolicy()
        self._windows: dict[str, _Window] = {}
        self._events = EventThrottle(limit=self.policy.event_limit, window_ns=self.policy.event_window_ns)
        self._counters = _Counters()
        self._lock = threading.Lock()

    @classmethod
    def from_keys_file(cls, keys_file: str | Path, *, rover_id: str, now_ns: Callable[[], int],
                       state_path: str | Path | None = None,
                       policy: AdmissionPolicy | None = None) -> CommandAuthenticator:
        """The rover's authenticator: keys and revocations from `keys_file` (mode 0600), high-water marks
        in `state_path` (default: beside the keys file, see `default_state_path`)."""
        state = Path(state_path) if state_path is not None else default_state_path(keys_file, rover_id)
        return cls(load_key_ring(keys_file), rover_id=rover_id, state_path=state, now_ns=now_ns, policy=policy)

    @property
    def refused(self) -> int:
        """Commands refused since start (all reasons)."""
        return sum(self._counters.refused.values())

    def replace_keys(self, ring: KeyRing) -> None:
        """Adopt a re-read keys file (after a rotation or revocation) without losing high-water marks."""
        with self._lock:
            self.ring = ring

    def __call__(self, cmd: Command) -> tuple[bool, str]:
        if self.now_ns is None:
            raise TypeError("CommandAuthenticator used as a command filter needs now_ns= (the rover's clock)")
        admission = self.admit(cmd, self.now_ns())
        return admission.accepted, admission.message

    def admit(self, cmd: Command, now_ns: int) -> Admission:
        """Accept or refuse `cmd` at rover time `now_ns`; an accepted command's sequence number is on disk
        as the session's high-water mark before this returns."""
        with self._lock:
            admission = self._decide(cmd, now_ns)
            if admission.accepted:
                self._counters.admitted += 1
                self._counters.by_session[admission.session] = self._counters.by_session.get(admission.session, 0) + 1
                return admission
            self._counters.refused[admission.reason] = self._counters.refused.get(admission.reason, 0) + 1
            report, _ = self._events.admit("security", admission.reason, now_ns)
            if not report:
                self._counters.events_suppressed += 1
            return msgspec.structs.replace(admission, log_event=report)

    def note_dropped(self, count: int = 1) -> None:
        """Count admitted commands the caller could not execute (for example a full queue)."""
        with self._lock:
            self._counters.dropped += count

    def note_response_suppressed(self, count: int = 1) -> None:
        with self._lock:
            self._counters.responses_suppressed += count

    def stats(self) -> SecurityStats:
        with self._lock:
            c = self._counters
            return SecurityStats(admitted=c.admitted, refused=sum(c.refused.values()),
                                 refused_by_reason=dict(sorted(c.refused.items())),
                                 admitted_by_session=dict(sorted(c.by_session.items())), dropped=c.dropped,
                                 events_suppressed=c.events_suppressed,
                                 responses_suppressed=c.responses_suppressed)

    def _decide(self, cmd: Command, now_ns: int) -> Admission:
        session = cmd.session
        if not cmd.signature:
            return _refuse(RefusalReason.UNSIGNED, "command has no signature", session)
        if (len(cmd.signature) != SIGNATURE_HEX_LEN or len(cmd.nonce) > MAX_NONCE_LEN
                or len(cmd.opcode) > MAX_OPCODE_LEN or len(session) > 64
                or len(cmd.header.source) > MAX_SOURCE_LEN):
            return _refuse(RefusalReason.BAD_LENGTH, "signature, nonce, opcode, session or source has a bad "
                           "length", session)
        try:
            envelope = parse_envelope(cmd.nonce)
        except ValueError as exc:
            return _refuse(RefusalReason.MALFORMED, str(exc), session)
        if session in self.ring.revoked:
            return _refuse(RefusalReason.REVOKED, f"session {session!r} is revoked", session, envelope.seq)
        key = self.ring.keys.get(session)
        if key is None:
            return _refuse(RefusalReason.UNKNOWN_SESSION, f"no key for session {session!r}", session,
                           envelope.seq)
        if envelope.rover != self.rover_id:
            return _refuse(RefusalReason.WRONG_ROVER, f"command is for rover {envelope.rover!r}, this is "
                           f"{self.rover_id!r}", session, envelope.seq)
        if now_ns > envelope.expires_ns:
            return _refuse(RefusalReason.EXPIRED, f"expired at {envelope.expires_ns} ns, rover time is "
                           f"{now_ns} ns", session, envelope.seq)
        if envelope.expires_ns - now_ns > self.policy.max_lifetime_ns:
            return _refuse(RefusalReason.EXPIRY_TOO_FAR, f"expiry {envelope.expires_ns} ns is more than "
                           f"{self.policy.max_lifetime_ns} ns after rover time {now_ns} ns", session, envelope.seq)
        mark = self.state.get(session)
        if envelope.seq <= mark:
            return _refuse(RefusalReason.REPLAYED, f"sequence {envelope.seq} <= high-water mark {mark}",
                           session, envelope.seq)
        try:
            body = signed_bytes(cmd, envelope)
        except CanonicalEncodingError as exc:
            return _refuse(RefusalReason.MALFORMED, str(exc), session, envelope.seq)
        if len(body) > MAX_SIGNED_BYTES:
            return _refuse(RefusalReason.BAD_LENGTH, f"signed content is {len(body)} bytes, limit "
                           f"{MAX_SIGNED_BYTES}", session, envelope.seq)
        expected = hmac.digest(key, body, "sha256").hex()
        if not hmac.compare_digest(expected, cmd.signature):
            return _refuse(RefusalReason.BAD_SIGNATURE, "signature does not match the command", session,
                           envelope.seq)
        if not self._within_rate(session, now_ns):
            return _refuse(RefusalReason.RATE_LIMITED, f"more than {self.policy.max_per_window} commands in "
                           f"{self.policy.window_ns} ns", session, envelope.seq)
        try:
            self.state.advance(session, envelope.seq)
        except OSError as exc:
            return _refuse(RefusalReason.STATE_WRITE_FAILED, f"cannot persist high-water mark: {exc}", session,
                           envelope.seq)
        return Admission(accepted=True, session=session, seq=envelope.seq, key_fingerprint=key_fingerprint(key))

    def _within_rate(self, session: str, now_ns: int) -> bool:
        window = self._windows.get(session)
        if window is None or now_ns - window.start_ns >= self.policy.window_ns or now_ns < window.start_ns:
            self._windows[session] = _Window(start_ns=now_ns, count=1)
            return True
        if window.count >= self.policy.max_per_window:
            return False
        window.count += 1
        return True


def _refuse(reason: RefusalReason, detail: str, session: str, seq: int = 0) -> Admission:
    return Admission(accepted=False, reason=reason.value, detail=detail, session=session, seq=seq)


class CommandGate:
    """Verification at arrival: `offer` (from the bus callback) admits or refuses each command at once,
    so forged commands never take queue room; `take()` (from the scheduler's tick) hands over the
    admitted ones to execute and the refused ones to answer. Both queues are bounded; what overflows is
    counted (`dropped`, `responses_suppressed` in the authenticator's stats)."""

    def __init__(self, auth: CommandAuthenticator, now_ns: Callable[[], int], *, depth: int = 64,
                 answer_depth: int = 64, topic: str = "/cmd") -> None:
        self.auth = auth
        self.topic = topic
        self.now_ns = now_ns
        self._admitted: deque[tuple[Command, Admission]] = deque()
        self._refused: deque[tuple[Command, Admission]] = deque()
        self.depth = depth
        self.answer_depth = answer_depth
        self._lock = threading.Lock()

    def offer(self, cmd: Command) -> Admission:
        admission = self.auth.admit(cmd, self.now_ns())
        with self._lock:
            if admission.accepted:
                if len(self._admitted) >= self.depth:
                    self.auth.note_dropped()
                else:
                    self._admitted.append((cmd, admission))
            elif len(self._refused) >= self.answer_depth:
                self.auth.note_response_suppressed()
            else:
                self._refused.append((cmd, admission))
        return admission

    def tap(self, topic: str, msg: object) -> None:
        """A bus tap (`bus.tap(gate.tap)`): offers every Command seen on the command topic."""
        if topic == self.topic and isinstance(msg, Command):
            self.offer(msg)

    def offer_all(self, cmds: Iterable[Command]) -> None:
        for cmd in cmds:
            self.offer(cmd)

    def take(self) -> tuple[list[tuple[Command, Admission]], list[tuple[Command, Admission]]]:
        """(admitted, refused) since the last call, oldest first."""
        with self._lock:
            admitted, refused = list(self._admitted), list(self._refused)
            self._admitted.clear()
            self._refused.clear()
        return admitted, refused
