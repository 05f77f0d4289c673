"""`fsw run --foxglove`: a live Foxglove WebSocket server on 127.0.0.1 (foxglove-sdk), fed from the bus.

Channels carry exactly what the MCAP recorder writes (same schemas and encodings), so a layout built
on a recording works live and vice versa.

Time: the server advertises the time capability and broadcasts simulated time (the newest header stamp
seen on the bus), so the Foxglove view follows sim time, not the wall clock.

Parameters: given a parameter source, the server lists every component's parameters as
`<component>.<param>`. Setting one is possible only for an operator who started the server with a key
(`keys_file`): the server turns the set into an `fsw.SET_PARAM` command signed for that session and sends
it on `/cmd`, so the rover validates it exactly as a ground command (ranges, restart-only refusals, the
security gate). The answer on `/cmd/response` is relayed to the clients as a status message, and the
value the rover now holds is published back. Without a key the parameters are read-only and a set is
refused with a status message; nothing reaches `/cmd`. The server never advertises client publishing,
so no client message is ever forwarded onto the bus.
"""

from __future__ import annotations

import threading
from collections import Counter, OrderedDict, deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import foxglove
import msgspec
from foxglove.websocket import Capability, ChannelView, Client, Parameter, ServerListener, StatusLevel

from fsw.keys import GroundSequence, read_key
from fsw.msgs.core import Command, CommandResponse, CommandStatus
from fsw.recorder import channel_layout
from fsw.scheduler import COMMAND_TOPIC, FRAMEWORK, RESPONSE_TOPIC, Scheduler
from fsw.security import DEFAULT_ROVER_ID, sign_command

SET_PARAM_OPCODE = f"{FRAMEWORK}.SET_PARAM"
DEFAULT_COMMAND_LIFETIME_NS = 60_000_000_000
PARAMETER_REFRESH_NS = 1_000_000_000
"""How often (sim time) subscribed parameters are re-read, so changes made elsewhere show up."""
MAX_PENDING_SETS = 256

ParameterSource = Callable[[], Mapping[str, msgspec.Struct]]
"""Component name -> its current parameter set, read when called."""

Publish = Callable[[str, Any], None]


def component_parameters(scheduler: Scheduler) -> ParameterSource:
    """A parameter source reading the live parameter sets of a scheduler's components."""
    return lambda: {name: runner.component.params for name, runner in scheduler.runners.items()}


def _plain(value: Any) -> Any:
    """numpy arrays in parameter sets become lists (what a Foxglove parameter can hold)."""
    tolist = getattr(value, "tolist", None)
    if tolist is None:
        raise TypeError(f"{type(value).__name__} has no parameter representation")
    return tolist()


def _lists(value: Any) -> Any:
    """Tuples (kept by msgspec.to_builtins) as lists, at any depth: a Foxglove parameter takes no tuple."""
    if isinstance(value, (list, tuple)):
        return [_lists(item) for item in value]
    if isinstance(value, dict):
        return {key: _lists(item) for key, item in value.items()}
    return value


def parameter_values(sets: Mapping[str, msgspec.Struct]) -> dict[str, Any]:
    """`<component>.<param>` -> plain value, for every parameter of every component, in order (one that
    has no plain representation is left out rather than hiding the others)."""
    values: dict[str, Any] = {}
    for component, params in sets.items():
        for name in params.__struct_fields__:
            try:
                value = msgspec.to_builtins(getattr(params, name), enc_hook=_plain)
            except TypeError:
                continue
            values[f"{component}.{name}"] = _lists(value)
    return values


def split_parameter_name(name: str) -> tuple[str, str]:
    """(component, parameter) of `<component>.<param>`; ValueError naming the bad name."""
    component, dot, param = name.partition(".")
    if not dot or not component or not param:
        raise ValueError(f"parameter name {name!r} is not '<component>.<parameter>'")
    return component, param


def default_sequence_path(keys_file: str | Path) -> Path:
    """Where a key's last used sequence numbers are kept: beside the key, the same file `fsw command` uses
    (`fsw.console.sequence_file_for`), so commands from both stay above the rover's high-water mark."""
    p = Path(keys_file).expanduser()
    return p.with_name(f"{p.name}.seq.json")


class OperatorSigner:
    """Signs commands for one ground session, numbering them above every number used before.

    With a `GroundSequence` the numbers are persisted, so they stay above the rover's persisted
    high-water mark when the server restarts; without, they count up from `start_seq` in memory.
    """

    def __init__(self, session: str, key: bytes, *, rover_id: str = DEFAULT_ROVER_ID,
                 sequence: GroundSequence | None = None, start_seq: int = 0,
                 lifetime_ns: int = DEFAULT_COMMAND_LIFETIME_NS) -> None:
        if lifetime_ns <= 0:
            raise ValueError(f"command lifetime must be > 0 ns, got {lifetime_ns}")
        self.session = session
        self.key = key
        self.rover_id = rover_id
        self.sequence = sequence
        self.lifetime_ns = lifetime_ns
        self._seq = start_seq
        self._lock = threading.Lock()

    @classmethod
    def from_keys_file(cls, keys_file: str | Path, *, session: str | None = None,
                       rover_id: str = DEFAULT_ROVER_ID, sequence_file: str | Path | None = None,
                       lifetime_ns: int = DEFAULT_COMMAND_LIFETIME_NS) -> OperatorSigner:
        """The operator's key (the named session, or the file's only one); sequence numbers persisted in
        `sequence_file` (default: `default_sequence_path`)."""
        name, key = read_key(keys_file, session)
        path = sequence_file if sequence_file is not None else default_sequence_path(keys_file)
        return cls(name, key, rover_id=rover_id, sequence=GroundSequence(path), lifetime_ns=lifetime_ns)

    def sign(self, opcode: str, args: dict[str, Any], *, rover_time_ns: int) -> Command:
        """The next command of the session, expiring `lifetime_ns` after `rover_time_ns`."""
        with self._lock:
            self._seq = (self.sequence.next(self.session, at_least=self._seq + 1) if self.sequence is not None
                         else self._seq + 1)
            seq = self._seq
        return sign_command(self.key, self.session, self.rover_id, opcode, args, seq,
                            rover_time_ns + self.lifetime_ns, stamp_ns=rover_time_ns)


@dataclass(frozen=True)
class PendingSet:
    """A parameter change sent as a command and not yet answered."""

    name: str
    value: Any


class SubscriptionCount(ServerListener):
    """How many clients subscribe to each topic, and a way to wait for the first one."""

    def __init__(self) -> None:
        self.by_topic: Counter[str] = Counter()
        self._cond = threading.Condition()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._cond:
            self.by_topic[channel.topic] += 1
            self._cond.notify_all()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._cond:
            self.by_topic[channel.topic] = max(self.by_topic[channel.topic] - 1, 0)

    def wait_for(self, topic: str, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.by_topic[topic] > 0, timeout=timeout_s)


class _Listener(SubscriptionCount):
    """The server's callbacks: topic subscriptions, and parameter requests handed to the LiveServer."""

    def __init__(self, owner: LiveServer) -> None:
        super().__init__()
        self.owner = owner

    def on_get_parameters(self, client: Client, param_names: list[str],
                          request_id: str | None = None) -> list[Parameter]:
        return self.owner.get_parameters(param_names)

    def on_set_parameters(self, client: Client, parameters: list[Parameter],
                          request_id: str | None = None) -> list[Parameter]:
        return self.owner.set_parameters(parameters)

    def on_parameters_subscribe(self, param_names: list[str]) -> None:
        self.owner.subscribe_parameters(param_names)

    def on_parameters_unsubscribe(self, param_names: list[str]) -> None:
        self.owner.unsubscribe_parameters(param_names)


class LiveServer:
    """Bus tap that logs every message to a Foxglove WebSocket server in its own SDK context.

    `parameters`: where to read component parameters (enables the parameters capability, read-only).
    `keys_file` (+ `session`, `rover_id`, `sequence_file`) or `signer`: the operator's key, which makes
    parameters settable; `publish` (the bus's publish) then sends the signed commands. `publish` is called
    only from inside `record`, that is in the bus's own delivery thread, never in the server's thread.
    """

    def __init__(self, *, port: int = 8765, host: str = "127.0.0.1", name: str = "rover-fsw",
                 parameters: ParameterSource | None = None, publish: Publish | None = None,
                 keys_file: str | Path | None = None, session: str | None = None,
                 rover_id: str = DEFAULT_ROVER_ID, sequence_file: str | Path | None = None,
                 signer: OperatorSigner | None = None) -> None:
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"live server binds to loopback only, not {host!r}")
        if keys_file is not None and signer is not None:
            raise ValueError("live server: give keys_file or signer, not both")
        if keys_file is not None:
            signer = OperatorSigner.from_keys_file(keys_file, session=session, rover_id=rover_id,
                                                   sequence_file=sequence_file)
        if signer is not None and (parameters is None or publish is None):
            raise ValueError("live server: an operator key needs parameters= (to list them) and publish= "
                             "(to send the signed commands)")
        self.parameters = parameters
        self.publish = publish
        self.signer = signer
        self.context = foxglove.Context()
        self.subscriptions = _Listener(self)
        capabilities = [Capability.Time] + ([Capability.Parameters] if parameters is not None else [])
        self._lock = threading.Lock()
        self._outbox: deque[tuple[Command, PendingSet]] = deque()
        self._pending: OrderedDict[int, PendingSet] = OrderedDict()
        self._flushing = threading.Lock()
        self._subscribed_params: set[str] = set()
        self._published_values: dict[str, Any] = {}
        self._next_refresh_ns = 0
        self._channels: dict[tuple[str, type], tuple[foxglove.Channel, Any]] = {}
        self._last_time_ns = -1
        self.sent = 0
        self.commands_sent = 0
        self.sets_refused = 0
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                            capabilities=capabilities, server_listener=self.subscriptions)
        self.port = self.server.port

    @property
    def settable(self) -> bool:
        """Whether clients may set parameters (the server was started with an operator key)."""
        return self.signer is not None

    @property
    def sim_time_ns(self) -> int:
        """The newest simulated time seen on the bus (-1 before the first message)."""
        return self._last_time_ns

    # -- bus tap ---------------------------------------------------------------------------------------

    def record(self, topic: str, msg: Any) -> None:
        """Log `msg` to its channel at its stamp, advance the server's time, and act on the rover's
        answers to the commands this server sent."""
        key = (topic, type(msg))
        entry = self._channels.get(key)
        if entry is None:
            layout = channel_layout(type(msg))
            schema = foxglove.Schema(name=layout.schema_name, encoding=layout.schema_encoding,
                                     data=layout.schema_data)
            channel = foxglove.Channel(topic, schema=schema, message_encoding=layout.message_encoding,
                                       context=self.context)
            entry = (channel, layout.encode)
            self._channels[key] = entry
        channel, encode = entry
        stamp = msg.header.stamp_ns
        if stamp > self._last_time_ns:
            self.server.broadcast_time(stamp)
            self._last_time_ns = stamp
        channel.log(encode(msg), log_time=stamp)
        self.sent += 1
        if topic == RESPONSE_TOPIC and isinstance(msg, CommandResponse) and msg.opcode == SET_PARAM_OPCODE:
            self._relay_response(msg)
        self._refresh_subscribed()
        self._flush_outbox()

    def _flush_outbox(self) -> None:
        """Send the signed commands waiting in the outbox (once, even when publishing re-enters `record`)."""
        if self.publish is None or not self._flushing.acquire(blocking=False):
            return
        try:
            while True:
                with self._lock:
                    if not self._outbox:
                        return
                    cmd, pending = self._outbox.popleft()
                    self._pending[cmd.cmd_seq] = pending
                    while len(self._pending) > MAX_PENDING_SETS:
                        self._pending.popitem(last=False)
                self.publish(COMMAND_TOPIC, cmd)
                self.commands_sent += 1
        finally:
            self._flushing.release()

    def _relay_response(self, response: CommandResponse) -> None:
        with self._lock:
            pending = self._pending.pop(response.cmd_seq, None)
        if pending is None:
            return
        ok = response.status == CommandStatus.OK
        text = f"{pending.name} = {pending.value!r}: {response.status}"
        if response.message:
            text += f" ({response.message})"
        self.server.publish_status(text, StatusLevel.Info if ok else StatusLevel.Error, f"param:{pending.name}")
        current = self._current([pending.name])
        with self._lock:
            self._published_values.update({p.name: p.get_value() for p in current})
        self.server.publish_parameter_values(current)

    def _refresh_subscribed(self) -> None:
        """Every PARAMETER_REFRESH_NS of sim time, publish the subscribed parameters that changed."""
        if self.parameters is None or self._last_time_ns < self._next_refresh_ns:
            return
        self._next_refresh_ns = self._last_time_ns + PARAMETER_REFRESH_NS
        with self._lock:
            names = sorted(self._subscribed_params)
        if not names:
            return
        values = parameter_values(self.parameters())
        with self._lock:
            changed = [n for n in names if n in values and self._published_values.get(n) != values[n]]
            self._published_values.update({n: values[n] for n in changed})
        if changed:
            self.server.publish_parameter_values([Parameter(n, value=values[n]) for n in changed])

    # -- parameters (called in the server's thread) ----------------------------------------------------

    def _current(self, names: list[str]) -> list[Parameter]:
        values = parameter_values(self.parameters()) if self.parameters is not None else {}
        wanted = names or list(values)
        return [Parameter(n, value=values[n]) for n in wanted if n in values]

    def get_parameters(self, names: list[str]) -> list[Parameter]:
        """The named parameters (all when `names` is empty), as the rover holds them now."""
        return self._current(names)

    def set_parameters(self, parameters: list[Parameter]) -> list[Parameter]:
        """Each change becomes a signed `fsw.SET_PARAM` waiting to be sent (or is refused with a status
        message); returns the values as they are now: a change shows once the rover has accepted it."""
        for p in parameters:
            self._request_set(p)
        return self._current([p.name for p in parameters])

    def _refuse(self, name: str, why: str) -> None:
        self.sets_refused += 1
        self.server.publish_status(f"{name} not changed: {why}", StatusLevel.Warning, f"param:{name}")

    def _request_set(self, p: Parameter) -> None:
        if self.signer is None:
            self._refuse(p.name, "parameters are read-only on this live server (it was started without an "
                         "operator key; start it with a key file to set them through the rover's commands)")
            return
        try:
            component, param = split_parameter_name(p.name)
            value = p.get_value()
            if value is None:
                raise ValueError("unsetting a parameter is not supported")
            args = {"component": component, "name": param, "value": value}
            cmd = self.signer.sign(SET_PARAM_OPCODE, args, rover_time_ns=max(self._last_time_ns, 0))
        except (ValueError, OSError) as exc:
            self._refuse(p.name, str(exc))
            return
        with self._lock:
            self._outbox.append((cmd, PendingSet(p.name, value)))

    def subscribe_parameters(self, names: list[str]) -> None:
        """The server reports each name once, at its first client subscription (the client asks for the
        values it shows, so only later changes are published)."""
        current = {p.name: p.get_value() for p in self._current(names)}
        with self._lock:
            self._subscribed_params.update(names)
            self._published_values.update(current)

    def unsubscribe_parameters(self, names: list[str]) -> None:
        """The server reports each name once, when its last client subscription ends."""
        with self._lock:
            self._subscribed_params.difference_update(names)

    def close(self) -> None:
        self.server.stop()
