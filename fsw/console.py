"""The operator's console: signed commands into a running rover (`fsw command`), ground keys (`fsw keys`),
and the rover-side wiring that makes command security the default.

Rover side (`install_command_security`, called by `fsw.runtime.System`): unless the deployment is a test
deployment that turned signing off, every command is verified on arrival by a `CommandGate` tapping the
bus. The keys the rover trusts come from `security.keys_file`; without one, a single-process run with
`security.local_console` makes a key for its own console (under `fsw.keys.default_key_dir()/runs`, mode
0600, removed when the run's System is collected) and prints where it is, and any other run trusts no key
at all (nobody can command it, which is the safe reading of "no keys").

The local console endpoint (`ConsoleBridge`): the in-process bus cannot be reached from another process, so
a single-process run with `local_console` opens a small zenoh session listening on a free 127.0.0.1 port
(printed at start; never a fixed port, never another interface). It carries three topics only: `/cmd` in
(decoded as Command and published on the in-process bus, where the gate verifies it), `/cmd/response` and
`/fsw/events` out; and it answers one query, `rover/<id>/@console/time`, with the rover id and rover time,
so the console can set an expiry in the rover's clock (sim time in SIL). Its inbox and its queries are
polled by the scheduler at the start of each tick: no zenoh callback thread, so commands enter at a tick
boundary and the process exits cleanly. `FSW_LOCAL_CONSOLE=off` keeps it closed (batch runs).

Console side (`send_command`, `main`): connect to the endpoint, ask for the rover's id and time, sign the
command with the ground key (sequence numbers from a small file beside the key, so they keep rising), send
it, wait for its response by `cmd_seq` and print it with the events that record it. Exit 0 on OK, 1 on a
refusal, a failure or no answer, 2 on bad input.

A time-tagged sequence (`fsw command --seq FILE`, after the F Prime sequencer and cFS stored commands) is
TOML, checked completely before anything is sent (shape, opcodes, arguments, time tags in order):

    rover = "rover0"                  # optional: refuse to run it against another rover
    [[commands]]
    at_s = 0.0                        # seconds of rover time after the sequence starts
    opcode = "fdir.CLEAR"
    args = { name = "stop" }
    [[commands]]
    at_s = 2.0
    opcode = "guidance.RESUME"

In this first version the console releases each command when the rover's clock reaches its tag (signed
then, so its expiry is in rover time) and stops at the first one that is not answered OK.
"""

from __future__ import annotations

import argparse
import json
import os
import queue
import re
import secrets
import socket
import sys
import time
import tomllib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import msgspec
import zenoh

from bus.base import Bus
from bus.zenoh_bus import make_config
from fsw.context import EVENTS_TOPIC
from fsw.deployment import Deployment, rover_id_of
from fsw.keys import GroundSequence, KeyInfo, default_key_dir, list_keys, make_key, read_key, revoke, rotate
from fsw.messages import MessageDecodeError, decode, encode, type_name
from fsw.msgs.core import Command, CommandResponse, CommandStatus, Event
from fsw.scheduler import COMMAND_TOPIC, RESPONSE_TOPIC, Scheduler
from fsw.security import (
    CanonicalEncodingError,
    CommandAuthenticator,
    CommandGate,
    KeyRing,
    canonical_json,
    default_state_path,
    sign_command,
)

CONSOLE_ENV = "FSW_LOCAL_CONSOLE"
"""Set to `off` to keep a single-process run's console endpoint closed whatever the deployment says."""
CONSOLE_SESSION = "console"
"""The session of the key a run makes for its own local console."""
TIME_KEY = "@console/time"
OUTBOUND_TOPICS = (RESPONSE_TOPIC, EVENTS_TOPIC)
INBOX_DEPTH = 4096
"""Commands the bridge holds between two ticks (a flood beyond it waits in zenoh, it is not dropped here)."""
RUN_KEY_DIR = "runs"
MAX_SEQUENCE_COMMANDS = 1000
MAX_SEQUENCE_SPAN_S = 86_400.0
OPCODE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*\.[A-Z][A-Z0-9_]*")
_ENDPOINT = re.compile(r"^tcp/(?P<host>[A-Za-z0-9.\-]+|\[[0-9a-fA-F:]+\]):(?P<port>\d{1,5})$")


# -- rover side ------------------------------------------------------------------------------------------


def run_key_dir() -> Path:
    """Where runs keep the keys they make for their local console (outside any checkout)."""
    return default_key_dir() / RUN_KEY_DIR


def make_run_key(name: str) -> tuple[Path, KeyInfo]:
    """A fresh keys file holding one key (session `console`) for one run; mode 0600."""
    folder = run_key_dir()
    folder.mkdir(parents=True, exist_ok=True, mode=0o700)
    path = folder / f"{name}-{os.getpid()}-{secrets.token_hex(4)}.toml"
    return path, make_key(path, CONSOLE_SESSION)


def free_loopback_port() -> int:
    """A TCP port on 127.0.0.1 free right now (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port: int = probe.getsockname()[1]
        return port


class ConsoleBridge:
    """The local console endpoint of a single-process run (see the module docstring)."""

    def __init__(self, bus: Bus, rover_id: str, now_ns: Callable[[], int], *, attempts: int = 5) -> None:
        self.bus = bus
        self.rover_id = rover_id
        self.now_ns = now_ns
        self.prefix = f"rover/{rover_id}"
        self.decode_errors = 0
        self.received = 0
        last_error = ""
        for _ in range(attempts):
            self.endpoint = f"tcp/127.0.0.1:{free_loopback_port()}"
            try:
                self.session = zenoh.open(make_config(mode="peer", listen=[self.endpoint], connect=[], shm=False))
                break
            except zenoh.ZError as exc:  # the port was taken between probing and listening
                last_error = str(exc)
        else:
            raise OSError(f"cannot open the local console endpoint on 127.0.0.1: {last_error}")
        self._inbox = self.session.declare_subscriber(f"{self.prefix}{COMMAND_TOPIC}",
                                                      zenoh.handlers.FifoChannel(INBOX_DEPTH),
                                                      allowed_origin=zenoh.Locality.REMOTE)
        self._time = self.session.declare_queryable(f"{self.prefix}/{TIME_KEY}", zenoh.handlers.FifoChannel(64),
                                                    allowed_origin=zenoh.Locality.REMOTE)
        self._publishers = {topic: self.session.declare_publisher(f"{self.prefix}{topic}")
                            for topic in OUTBOUND_TOPICS}
        self.closed = False
        bus.tap(self.forward)

    def poll(self) -> None:
        """A scheduler intake: answer time queries, and publish the commands received since the last tick
        on the in-process bus (where the command gate verifies them)."""
        if self.closed:
            return
        while (query := self._time.try_recv()) is not None:
            body = json.dumps({"rover": self.rover_id, "time_ns": self.now_ns()}).encode()
            query.reply(query.key_expr, body)
        while (sample := self._inbox.try_recv()) is not None:
            try:
                cmd = decode(sample.payload.to_bytes(), Command, where=COMMAND_TOPIC)
            except MessageDecodeError:
                self.decode_errors += 1
                continue
            self.received += 1
            self.bus.publish(COMMAND_TOPIC, cmd)

    def forward(self, topic: str, msg: Any) -> None:
        """A bus tap: responses and events go out to the console."""
        publisher = self._publishers.get(topic)
        if publisher is not None and not self.closed:
            publisher.put(encode(msg), attachment=f"{type_name(type(msg))}|rover")

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        self._inbox.undeclare()
        self._time.undeclare()
        for publisher in self._publishers.values():
            publisher.undeclare()
        self.session.close()


@dataclass
class CommandSecurity:
    """What `install_command_security` set up for a run: close it when the run is over."""

    auth: CommandAuthenticator
    gate: CommandGate
    keys_file: Path | None
    run_key: KeyInfo | None = None
    bridge: ConsoleBridge | None = None
    made_files: list[Path] = field(default_factory=list)

    def close(self) -> None:
        """Close the console endpoint and delete the run's own key (it is good for this run only)."""
        if self.bridge is not None:
            self.bridge.close()
        for path in self.made_files:
            path.unlink(missing_ok=True)


def _resolve(deployment: Deployment, name: str) -> Path:
    """A path from the deployment file: `~` expanded, relative to the file it came from."""
    path = Path(name).expanduser()
    source = Path(deployment.source)
    if not path.is_absolute() and deployment.source and source.exists():
        path = source.parent / path
    return path


def install_command_security(deployment: Deployment, scheduler: Scheduler, *, single_process: bool,
                             announce: Callable[[str], None] | None = None) -> CommandSecurity | None:
    """Wire the deployment's `[security]` into `scheduler` (None when it does not sign commands).

    `single_process`: the run owns its bus (not a part of a split run), so it may open the local console
    endpoint; `announce` prints the endpoint and the key (default: stdout, flushed).
    """
    spec = deployment.spec
    sec = spec.security
    if not sec.require_signed_commands:
        return None
    rover = rover_id_of(spec)

    def now_ns() -> int:
        return scheduler.time_ns

    console = single_process and sec.local_console and os.environ.get(CONSOLE_ENV, "").lower() != "off"
    run_key: KeyInfo | None = None
    made: list[Path] = []
    keys_file: Path | None = None
    if sec.keys_file:
        trusted = _resolve(deployment, sec.keys_file)
        state = _resolve(deployment, sec.replay_state_file) if sec.replay_state_file else None
        auth = CommandAuthenticator.from_keys_file(trusted, rover_id=rover, now_ns=now_ns, state_path=state)
        keys_file = trusted
    elif console:
        own, run_key = make_run_key(spec.name)
        made = [own, default_state_path(own, rover), sequence_file_for(own)]   # all good for this run only
        auth = CommandAuthenticator.from_keys_file(own, rover_id=rover, now_ns=now_ns)
        keys_file = own
    else:
        auth = CommandAuthenticator(KeyRing(keys={}), rover_id=rover, now_ns=now_ns)
    gate = CommandGate(auth, now_ns)
    scheduler.use_command_gate(gate)
    security = CommandSecurity(auth, gate, keys_file, run_key, made_files=made)
    if console:
        try:
            security.bridge = ConsoleBridge(scheduler.bus, rover, now_ns)
        except BaseException:
            security.close()
            raise
        scheduler.intakes.append(security.bridge.poll)
        say = announce or (lambda line: print(line, flush=True))
        say(f"console: {security.bridge.endpoint} (rover {rover}); key: {keys_file}"
            + (f" (session {CONSOLE_SESSION}, this run only)" if run_key is not None else ""))
        say(f"console: fsw command --key {keys_file} --endpoint {security.bridge.endpoint} fsw.GET_PARAMS "
            f"component=<name>")
    return security


# -- console side ----------------------------------------------------------------------------------------


class ConsoleError(ValueError):
    """Bad input to the console (an argument, an endpoint, a key): exit 2."""


def parse_endpoint(text: str) -> str:
    """`tcp/HOST:PORT`, as zenoh writes it."""
    match = _ENDPOINT.match(text)
    if match is None or not 0 < int(match["port"]) < 65536:
        raise ConsoleError(f"--endpoint {text!r}: expected tcp/HOST:PORT, e.g. tcp/127.0.0.1:7447")
    return text


def parse_args_list(items: list[str]) -> dict[str, Any]:
    """`NAME=VALUE` command arguments; VALUE as JSON when it parses (numbers, true, lists), else text."""
    args: dict[str, Any] = {}
    for item in items:
        name, sep, raw = item.partition("=")
        if not sep or not name.isidentifier():
            raise ConsoleError(f"argument {item!r}: expected NAME=VALUE")
        if name in args:
            raise ConsoleError(f"argument {name!r} given twice")
        try:
            args[name] = json.loads(raw)
        except json.JSONDecodeError:
            args[name] = raw
    return args


def sequence_file_for(key_file: Path) -> Path:
    """Where the console keeps a key's last used sequence numbers: beside the key."""
    return key_file.with_name(f"{key_file.name}.seq.json")


@dataclass(frozen=True)
class Outcome:
    """What came back for one command: its response (None: no answer in time) and the events about it."""

    response: CommandResponse | None
    events: list[Event]
    rover: str = ""
    rover_time_ns: int = 0


class ConsoleLink:
    """A zenoh session connected to a rover's endpoint, hearing responses and events of any rover id."""

    def __init__(self, endpoint: str) -> None:
        self.session = zenoh.open(make_config(mode="peer", listen=[], connect=[parse_endpoint(endpoint)], shm=False))
        self.responses: queue.Queue[CommandResponse] = queue.Queue()
        self.events: queue.Queue[Event] = queue.Queue()
        self._subs = [self.session.declare_subscriber(f"rover/*{RESPONSE_TOPIC}", self._on_response),
                      self.session.declare_subscriber(f"rover/*{EVENTS_TOPIC}", self._on_event)]

    def _on_response(self, sample: zenoh.Sample) -> None:
        try:
            self.responses.put(decode(sample.payload.to_bytes(), CommandResponse, where=RESPONSE_TOPIC))
        except MessageDecodeError:
            return

    def _on_event(self, sample: zenoh.Sample) -> None:
        try:
            self.events.put(decode(sample.payload.to_bytes(), Event, where=EVENTS_TOPIC))
        except MessageDecodeError:
            return

    def rover_clock(self, rover: str, deadline: float) -> tuple[str, int]:
        """(rover id, rover time ns), asked of the endpoint until it answers or `deadline` (monotonic)."""
        selector = f"rover/{rover or '*'}/{TIME_KEY}"
        while time.monotonic() < deadline:
            timeout = max(0.05, min(1.0, deadline - time.monotonic()))
            for reply in self.session.get(selector, timeout=timeout):
                if reply.ok is None:
                    continue
                try:
                    body = json.loads(reply.ok.payload.to_bytes())
                    return str(body["rover"]), int(body["time_ns"])
                except (ValueError, KeyError, TypeError):
                    continue
        raise TimeoutError(f"no rover answered on the console endpoint (asked for {selector})")

    def send(self, cmd: Command, rover: str) -> None:
        self.session.put(f"rover/{rover}{COMMAND_TOPIC}", encode(cmd), attachment=f"{type_name(Command)}|console")

    def await_response(self, cmd: Command, deadline: float) -> CommandResponse | None:
        while True:
            left = deadline - time.monotonic()
            if left <= 0:
                return None
            try:
                response = self.responses.get(timeout=left)
            except queue.Empty:
                return None
            if response.cmd_seq == cmd.cmd_seq and response.opcode == cmd.opcode:
                return response

    def events_about(self, cmd: Command, deadline: float) -> list[Event]:
        """The events recording `cmd` (by cmd_seq or sequence), waiting for its record until `deadline`."""
        found: list[Event] = []
        while True:
            left = deadline - time.monotonic()
            try:
                event = self.events.get(timeout=max(0.0, left)) if left > 0 else self.events.get_nowait()
            except queue.Empty:
                return found
            args = event.args or {}
            if args.get("cmd_seq") == cmd.cmd_seq or (args.get("session") == cmd.session
                                                      and args.get("seq") == cmd.header.seq):
                found.append(event)
                if event.event_id in ("command_executed", "security_command_refused"):
                    return found

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self.session.close()


def send_command(endpoint: str, key_file: str | Path, opcode: str, args: dict[str, Any], *,
                 session: str | None = None, rover: str = "", lifetime_s: float = 60.0,
                 timeout_s: float = 10.0, sequence_file: str | Path | None = None) -> Outcome:
    """Sign `opcode(args)` with the ground key, send it to the rover at `endpoint`, wait for its response."""
    key_path = Path(key_file).expanduser()
    name, key = read_key(key_path, session)
    if not 0 < lifetime_s <= 3600:
        raise ConsoleError(f"--lifetime: must be in (0, 3600] seconds of rover time, got {lifetime_s}")
    seqs = GroundSequence(sequence_file if sequence_file is not None else sequence_file_for(key_path))
    link = ConsoleLink(endpoint)
    try:
        deadline = time.monotonic() + timeout_s
        rover_id, now_ns = link.rover_clock(rover, deadline)
        seq = seqs.next(name)
        cmd = sign_command(key, name, rover_id, opcode, args, seq, now_ns + round(lifetime_s * 1e9))
        link.send(cmd, rover_id)
        response = link.await_response(cmd, deadline)
        events = link.events_about(cmd, min(deadline, time.monotonic() + 1.0)) if response is not None else []
        return Outcome(response, events, rover_id, now_ns)
    finally:
        link.close()


def _print_outcome(cmd_opcode: str, outcome: Outcome) -> int:
    response = outcome.response
    if response is None:
        print(f"fsw command: no response to {cmd_opcode} in time", file=sys.stderr)
        return 1
    print(f"{response.status} {response.opcode} #{response.cmd_seq}" + (f": {response.message}" if response.message
                                                                         else ""))
    for event in outcome.events:
        print(f"  event {event.severity} {event.event_id}: {event.message}")
    return 0 if response.status == CommandStatus.OK else 1


class SequenceEntry(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    at_s: Annotated[float, msgspec.Meta(ge=0.0, le=MAX_SEQUENCE_SPAN_S)]
    opcode: str
    args: dict[str, Any] = {}


class SequenceFile(msgspec.Struct, frozen=True, forbid_unknown_fields=True):
    commands: list[SequenceEntry]
    rover: str = ""


def check_opcode(opcode: str, where: str) -> None:
    if not OPCODE.fullmatch(opcode):
        raise ConsoleError(f"{where}: opcode {opcode!r}: expected COMPONENT.NAME, e.g. fsw.GET_PARAMS")


def load_sequence(path: str | Path) -> SequenceFile:
    """A time-tagged sequence, checked completely: every error names the file and the entry."""
    p = Path(path)
    try:
        table = tomllib.loads(p.read_text())
    except OSError as exc:
        raise ConsoleError(f"{p}: cannot read sequence: {exc.strerror}") from exc
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConsoleError(f"{p}: not a TOML sequence: {exc}") from exc
    try:
        seq = msgspec.convert(table, SequenceFile)
    except msgspec.ValidationError as exc:
        raise ConsoleError(f"{p}: {exc}") from exc
    if not seq.commands or len(seq.commands) > MAX_SEQUENCE_COMMANDS:
        raise ConsoleError(f"{p}: commands: 1 to {MAX_SEQUENCE_COMMANDS} [[commands]] entries, got "
                           f"{len(seq.commands)}")
    previous = 0.0
    for i, entry in enumerate(seq.commands):
        where = f"{p}: commands[{i}]"
        check_opcode(entry.opcode, where)
        if entry.at_s < previous:
            raise ConsoleError(f"{where}: at_s {entry.at_s} is before the previous command's {previous}: time "
                               f"tags must not decrease")
        previous = entry.at_s
        try:
            canonical_json(entry.args, f"{where}.args")
        except CanonicalEncodingError as exc:
            raise ConsoleError(str(exc)) from exc
    return seq


def run_sequence(endpoint: str, key_file: str | Path, sequence: SequenceFile, *, session: str | None = None,
                 rover: str = "", lifetime_s: float = 60.0, timeout_s: float = 10.0,
                 on_outcome: Callable[[SequenceEntry, Outcome], None] | None = None) -> list[Outcome]:
    """Release each command when the rover's clock reaches its tag; stop at the first not answered OK."""
    key_path = Path(key_file).expanduser()
    name, key = read_key(key_path, session)
    seqs = GroundSequence(sequence_file_for(key_path))
    wanted = rover or sequence.rover
    link = ConsoleLink(endpoint)
    outcomes: list[Outcome] = []
    try:
        rover_id, start_ns = link.rover_clock(wanted, time.monotonic() + timeout_s)
        for entry in sequence.commands:
            due_ns = start_ns + round(entry.at_s * 1e9)
            now_ns = start_ns
            while now_ns < due_ns:
                _, now_ns = link.rover_clock(rover_id, time.monotonic() + timeout_s)
            seq = seqs.next(name)
            cmd = sign_command(key, name, rover_id, entry.opcode, entry.args, seq, now_ns + round(lifetime_s * 1e9))
            link.send(cmd, rover_id)
            deadline = time.monotonic() + timeout_s
            response = link.await_response(cmd, deadline)
            events = link.events_about(cmd, min(deadline, time.monotonic() + 1.0)) if response is not None else []
            outcome = Outcome(response, events, rover_id, now_ns)
            outcomes.append(outcome)
            if on_outcome is not None:
                on_outcome(entry, outcome)
            if response is None or response.status != CommandStatus.OK:
                break
    finally:
        link.close()
    return outcomes


def main(args: argparse.Namespace) -> int:
    """`fsw command --key FILE --endpoint tcp/HOST:PORT (OPCODE [NAME=VALUE ...] | --seq FILE)`."""
    parse_endpoint(args.endpoint)
    if args.seq is not None:
        if args.opcode is not None:
            raise ConsoleError("--seq FILE sends the file's commands: give no OPCODE with it")
        return _main_sequence(args)
    if args.opcode is None:
        raise ConsoleError("give an OPCODE (e.g. fsw.GET_PARAMS component=guidance) or --seq FILE")
    values = parse_args_list(args.args)
    check_opcode(args.opcode, "command")
    try:
        outcome = send_command(args.endpoint, args.key, args.opcode, values, session=args.session,
                               rover=args.rover or "", lifetime_s=args.lifetime, timeout_s=args.timeout)
    except TimeoutError as exc:
        print(f"fsw command: {exc}", file=sys.stderr)
        return 1
    return _print_outcome(args.opcode, outcome)


def _main_sequence(args: argparse.Namespace) -> int:
    sequence = load_sequence(args.seq)
    codes: list[int] = []

    def show(entry: SequenceEntry, outcome: Outcome) -> None:
        print(f"[+{entry.at_s:g} s, rover {outcome.rover_time_ns / 1e9:.3f} s] ", end="")
        codes.append(_print_outcome(entry.opcode, outcome))

    try:
        outcomes = run_sequence(args.endpoint, args.key, sequence, session=args.session, rover=args.rover or "",
                                lifetime_s=args.lifetime, timeout_s=args.timeout, on_outcome=show)
    except TimeoutError as exc:
        print(f"fsw command: {exc}", file=sys.stderr)
        return 1
    done = len(outcomes) == len(sequence.commands) and all(code == 0 for code in codes)
    print(f"sequence {args.seq}: {sum(c == 0 for c in codes)} of {len(sequence.commands)} commands OK")
    return 0 if done else 1


def keys_main(args: argparse.Namespace) -> int:
    """`fsw keys make|rotate|revoke|list PATH [--session S] [--force]`."""
    action = args.keys_action
    if action == "list":
        for info in list_keys(args.path):
            print(f"{info.session}  " + ("revoked" if info.revoked else info.fingerprint))
        return 0
    if not args.session:
        raise ConsoleError(f"fsw keys {action}: needs --session NAME")
    if action == "make":
        info = make_key(args.path, args.session, force=args.force)
    elif action == "rotate":
        info = rotate(args.path, args.session)
    else:
        info = revoke(args.path, args.session)
    what = "revoked" if info.revoked else f"key {info.fingerprint}"
    print(f"{Path(args.path).expanduser()}: session {info.session}: {what} (file mode 0600)")
    return 0

