"""The live Foxglove server: time follows sim time, parameters are listed, and a set from a client becomes
a signed `fsw.SET_PARAM` through the rover's normal command path only when the server holds an operator key.

Every wait is on a WebSocket frame or a count (a socket timeout only guards against a hang).
"""

from __future__ import annotations

import json
import logging
import re
import struct
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, Any

import foxglove
import msgspec
import numpy as np
import pytest
import websocket

from bus.inprocess import InProcessBus
from fsw.component import Component, Output
from fsw.console import sequence_file_for
from fsw.context import StepContext
from fsw.examples import Counter, CounterParams, Sample
from fsw.foxglove_live import (
    SET_PARAM_OPCODE,
    LiveServer,
    OperatorSigner,
    component_parameters,
    default_sequence_path,
    parameter_values,
    split_parameter_name,
)
from fsw.keys import make_key
from fsw.messages import Header
from fsw.msgs.core import Command, CommandResponse
from fsw.params import RESTART_ONLY, Params
from fsw.scheduler import COMMAND_TOPIC, RESPONSE_TOPIC, RateGroupSpec, Scheduler
from fsw.security import CommandAuthenticator, CommandGate, load_key_ring

TIME_OPCODE = 2
RECV_GUARD_S = 10.0
TIME_WARNING = "does not support time capability"


class TunedParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    window: Annotated[int, msgspec.Meta(ge=1, le=64), RESTART_ONLY] = 8
    gains: tuple[float, float] = (1.0, 2.0)
    label: str = "a"
    enabled: bool = True


class Tuned(Component):
    """A component with a restart-only parameter and non-scalar ones."""

    rate_group = "fast"
    params_type = TunedParams
    out = Output(Sample)

    def step(self, ctx: StepContext) -> None:
        ctx.emit(self.out, Sample(value=1.0))


class Client:
    """A Foxglove WebSocket client that keeps every frame it read, and reads on until one matches."""

    def __init__(self, port: int) -> None:
        self.ws = websocket.create_connection(f"ws://127.0.0.1:{port}", timeout=RECV_GUARD_S,
                                              subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
        self.texts: list[dict[str, Any]] = []
        self.times: list[int] = []
        self.info = self.until(lambda t: t["op"] == "serverInfo")

    def _read(self) -> dict[str, Any] | None:
        frame = self.ws.recv()
        if isinstance(frame, str):
            text: dict[str, Any] = json.loads(frame)
            self.texts.append(text)
            return text
        if frame[0] == TIME_OPCODE:
            self.times.append(struct.unpack_from("<Q", frame, 1)[0])
        return None

    def until(self, match: Callable[[dict[str, Any]], bool]) -> dict[str, Any]:
        """The first text frame (already read or next) for which `match` holds."""
        for text in self.texts:
            if match(text):
                return text
        while True:
            read = self._read()
            if read is not None and match(read):
                return read

    def until_time(self, time_ns: int) -> list[int]:
        while time_ns not in self.times:
            self._read()
        return self.times

    def send(self, **message: Any) -> None:
        self.ws.send(json.dumps(message))

    def close(self) -> None:
        self.ws.close()


def status_about(name: str) -> Callable[[dict[str, Any]], bool]:
    return lambda t: t["op"] == "status" and t["message"].startswith(name)


def values_with(request_id: str) -> Callable[[dict[str, Any]], bool]:
    return lambda t: t["op"] == "parameterValues" and t.get("id") == request_id


def update_of(name: str, value: Any) -> Callable[[dict[str, Any]], bool]:
    return lambda t: (t["op"] == "parameterValues" and "id" not in t
                      and {"name": name, "value": value} in [{k: p[k] for k in ("name", "value")}
                                                             for p in t["parameters"]])


def by_name(values: dict[str, Any]) -> dict[str, Any]:
    return {p["name"]: p["value"] for p in values["parameters"]}


class Rover:
    """A scheduler with two components on an in-process bus, the live server tapping it, and a record
    of every command seen on /cmd and every response on /cmd/response."""

    def __init__(self, *, keys: Path | None = None, gate: bool = True, **live_options: Any) -> None:
        self.bus = InProcessBus()
        self.scheduler = Scheduler(self.bus, base_rate_hz=10.0, groups=[RateGroupSpec("fast", 10.0)])
        self.scheduler.add(Counter("counter", CounterParams()))
        self.scheduler.add(Tuned("tuned", TunedParams()))
        self.auth: CommandAuthenticator | None = None
        if keys is not None:
            self.auth = CommandAuthenticator(load_key_ring(keys), now_ns=self._now)
            if gate:
                self.scheduler.use_command_gate(CommandGate(self.auth, self._now))
            else:
                self.scheduler.command_filter = self.auth
        self.commands: list[Command] = []
        self.responses: list[CommandResponse] = []
        self.bus.tap(self._watch)
        self.live = LiveServer(port=0, parameters=component_parameters(self.scheduler), publish=self.bus.publish,
                               **live_options)
        self.bus.tap(self.live.record)

    def _watch(self, topic: str, msg: Any) -> None:
        if topic == COMMAND_TOPIC:
            self.commands.append(msg)
        if topic == RESPONSE_TOPIC:
            self.responses.append(msg)

    def tick_until(self, done: Callable[[], bool], *, max_ticks: int = 20) -> None:
        for _ in range(max_ticks):
            if done():
                return
            self.scheduler.run_tick()
        assert done(), f"not done after {max_ticks} ticks"

    def _now(self) -> int:
        return self.scheduler.time_ns

    def params(self, name: str) -> Any:
        return self.scheduler.runners[name].component.params


@pytest.fixture
def keys_file(tmp_path: Path) -> Path:
    path = tmp_path / "keys" / "ground.toml"
    make_key(path, "ops1")
    return path


@pytest.fixture
def read_only_rover() -> Iterator[Rover]:
    rover = Rover()
    yield rover
    rover.live.close()


@pytest.fixture(params=["gate", "filter"])
def keyed_rover(request: pytest.FixtureRequest, keys_file: Path, tmp_path: Path) -> Iterator[Rover]:
    """The rover trusts the operator's key; commands checked by the arrival gate or the dispatch filter."""
    rover = Rover(keys=keys_file, gate=request.param == "gate", keys_file=keys_file,
                  sequence_file=tmp_path / "seq.json")
    yield rover
    rover.live.close()


# -- time ------------------------------------------------------------------------------------------------


def test_server_advertises_time_and_broadcasts_sim_time_forward_only() -> None:
    live = LiveServer(port=0)
    try:
        client = Client(live.port)
        assert "time" in client.info["capabilities"]
        assert "clientPublish" not in client.info["capabilities"]
        for seq, stamp in enumerate([5, 20, 20, 10, 35, 30, 50]):
            live.record("/counter/count", Sample(header=Header(seq=seq, stamp_ns=stamp), value=1.0))
        assert client.until_time(50) == [5, 20, 35, 50]
        assert live.sim_time_ns == 50
        client.close()
    finally:
        live.close()


def test_time_follows_a_running_scheduler(read_only_rover: Rover) -> None:
    client = Client(read_only_rover.live.port)
    read_only_rover.tick_until(lambda: read_only_rover.scheduler.tick == 5)
    times = client.until_time(400_000_000)
    assert times == sorted(set(times)) and times[-1] == 400_000_000
    assert 100_000_000 in times
    client.close()


def test_sdk_logs_no_time_capability_warning(caplog: pytest.LogCaptureFixture) -> None:
    caplog.set_level(logging.WARNING)
    bare = foxglove.start_server(port=0, context=foxglove.Context())
    try:
        bare.broadcast_time(1)
    finally:
        bare.stop()
    assert any(TIME_WARNING in r.getMessage() for r in caplog.records), "the SDK's log is not captured"
    caplog.clear()
    live = LiveServer(port=0)
    try:
        for seq in range(200):
            live.record("/counter/count", Sample(header=Header(seq=seq, stamp_ns=seq * 10), value=1.0))
    finally:
        live.close()
    assert live.sim_time_ns == 1990
    assert not [r for r in caplog.records if TIME_WARNING in r.getMessage()]


# -- parameters: listing, read-only -------------------------------------------------------------------


def test_parameters_are_listed_per_component(read_only_rover: Rover) -> None:
    client = Client(read_only_rover.live.port)
    assert "parameters" in client.info["capabilities"]
    assert "clientPublish" not in client.info["capabilities"]
    client.send(op="getParameters", parameterNames=[], id="all")
    listed = client.until(values_with("all"))
    assert by_name(listed) == {"counter.increment": 1.0, "counter.noise": 0.0, "tuned.window": 8,
                               "tuned.gains": [1.0, 2.0], "tuned.label": "a", "tuned.enabled": True}
    types = {p["name"]: p.get("type") for p in listed["parameters"]}
    assert types["counter.increment"] == "float64" and types["tuned.window"] is None
    client.send(op="getParameters", parameterNames=["tuned.label", "nobody.nothing"], id="some")
    assert by_name(client.until(values_with("some"))) == {"tuned.label": "a"}
    client.close()


def test_set_without_key_is_refused_and_nothing_reaches_cmd(read_only_rover: Rover) -> None:
    rover = read_only_rover
    assert not rover.live.settable
    client = Client(rover.live.port)
    client.send(op="setParameters", parameters=[{"name": "counter.increment", "value": 5.0}], id="s1")
    status = client.until(status_about("counter.increment"))
    assert "read-only" in status["message"] and "operator key" in status["message"]
    assert by_name(client.until(values_with("s1"))) == {"counter.increment": 1.0}
    assert rover.live.sets_refused == 1
    rover.tick_until(lambda: rover.scheduler.tick == 10)
    assert rover.commands == [] and rover.bus.published.get(COMMAND_TOPIC, 0) == 0
    assert rover.live.commands_sent == 0
    assert rover.params("counter").increment == 1.0
    client.close()


def test_client_publishing_is_refused_and_never_forwarded(keyed_rover: Rover) -> None:
    rover = keyed_rover
    client = Client(rover.live.port)
    assert "clientPublish" not in client.info["capabilities"]
    client.send(op="advertise", channels=[{"id": 1, "topic": COMMAND_TOPIC, "encoding": "json",
                                           "schemaName": "fsw.msgs.core.Command"}])
    client.until(lambda t: t["op"] == "status" and "clientPublish" in t["message"])
    client.ws.send_binary(bytes([1]) + struct.pack("<I", 1) + b'{"opcode": "fsw.DISABLE", "args": {}}')
    client.until(lambda t: t["op"] == "status" and "channel" in t["message"].lower())
    rover.tick_until(lambda: rover.scheduler.tick == 5)
    assert rover.commands == []
    client.close()


# -- parameters: set with a key, through the command path ----------------------------------------------


def test_set_with_key_becomes_a_signed_set_param_and_the_answer_is_relayed(keyed_rover: Rover, keys_file: Path) -> None:
    rover = keyed_rover
    assert rover.live.settable
    client = Client(rover.live.port)
    client.send(op="subscribeParameterUpdates", parameterNames=["counter.increment"])
    client.send(op="setParameters", parameters=[{"name": "counter.increment", "value": 2.5}], id="s1")
    assert by_name(client.until(values_with("s1"))) == {"counter.increment": 1.0}, "changes only once accepted"
    rover.tick_until(lambda: len(rover.responses) == 1)
    [cmd] = rover.commands
    assert cmd.opcode == SET_PARAM_OPCODE and cmd.session == "ops1"
    assert cmd.args == {"component": "counter", "name": "increment", "value": 2.5}
    verifier = CommandAuthenticator(load_key_ring(keys_file))
    assert verifier.admit(cmd, rover.scheduler.time_ns).accepted
    forged = msgspec.structs.replace(cmd, args={**cmd.args, "value": 99.0})
    refusal = CommandAuthenticator(load_key_ring(keys_file)).admit(forged, rover.scheduler.time_ns)
    assert refusal.reason == "bad_signature"
    assert rover.auth is not None and rover.auth.stats().admitted == 1
    assert rover.responses[0].status == "OK" and rover.responses[0].cmd_seq == cmd.cmd_seq
    assert rover.params("counter").increment == 2.5
    status = client.until(status_about("counter.increment"))
    assert status["level"] == 0 and "OK" in status["message"]
    client.until(update_of("counter.increment", 2.5))
    client.close()


@pytest.mark.parametrize(("name", "value", "status", "why"), [
    ("counter.increment", 1000.0, "VALIDATION_ERROR", "<= 100"),
    ("tuned.window", 16, "VALIDATION_ERROR", "restart-only"),
    ("nobody.gain", 1.0, "VALIDATION_ERROR", "unknown component"),
])
def test_rover_refusals_are_relayed_and_nothing_changes(keyed_rover: Rover, name: str, value: Any, status: str,
                                                        why: str) -> None:
    rover = keyed_rover
    before = {c: rover.params(c) for c in ("counter", "tuned")}
    client = Client(rover.live.port)
    client.send(op="setParameters", parameters=[{"name": name, "value": value}], id="s1")
    client.until(values_with("s1"))
    rover.tick_until(lambda: len(rover.responses) == 1)
    assert len(rover.commands) == 1 and rover.responses[0].status == status
    relayed = client.until(status_about(name))
    assert relayed["level"] == 2 and status in relayed["message"] and why in relayed["message"]
    assert {c: rover.params(c) for c in ("counter", "tuned")} == before
    client.close()


def test_security_gate_applies_to_live_sets(keys_file: Path, tmp_path: Path) -> None:
    rover_keys = tmp_path / "rover" / "keys.toml"
    make_key(rover_keys, "someone_else")
    rover = Rover(keys=rover_keys, keys_file=keys_file, sequence_file=tmp_path / "seq.json")
    try:
        client = Client(rover.live.port)
        client.send(op="setParameters", parameters=[{"name": "counter.increment", "value": 3.0}], id="s1")
        client.until(values_with("s1"))
        rover.tick_until(lambda: len(rover.responses) == 1)
        assert rover.responses[0].status == "UNAUTHORISED"
        relayed = client.until(status_about("counter.increment"))
        assert relayed["level"] == 2 and "unknown_session" in relayed["message"]
        assert rover.params("counter").increment == 1.0
        client.close()
    finally:
        rover.live.close()


def test_values_without_a_canonical_encoding_are_refused_before_signing(keyed_rover: Rover) -> None:
    client = Client(keyed_rover.live.port)
    client.send(op="setParameters", parameters=[{"name": "counter", "value": 1.0}], id="s1")
    assert "not '<component>.<parameter>'" in client.until(status_about("counter"))["message"]
    client.send(op="setParameters", parameters=[{"name": "counter.increment", "value": "AAE=",
                                                 "type": "byte_array"}], id="s2")
    assert "no canonical encoding" in client.until(status_about("counter.increment"))["message"]
    client.until(values_with("s2"))
    keyed_rover.tick_until(lambda: keyed_rover.scheduler.tick == 5)
    assert keyed_rover.commands == [] and keyed_rover.live.sets_refused == 2
    client.close()


def test_subscribed_parameters_follow_changes_made_elsewhere(read_only_rover: Rover) -> None:
    rover = read_only_rover
    client = Client(rover.live.port)
    client.send(op="subscribeParameterUpdates", parameterNames=["counter.noise"])
    client.send(op="getParameters", parameterNames=["counter.noise"], id="g1")
    client.until(values_with("g1"))
    rover.tick_until(lambda: rover.scheduler.time_ns >= 1_500_000_000)
    rover.scheduler.dispatch(Command(opcode=SET_PARAM_OPCODE, args={"component": "counter", "name": "noise",
                                                                    "value": 0.5}))
    rover.tick_until(lambda: rover.scheduler.time_ns >= 2_600_000_000)
    client.until(update_of("counter.noise", 0.5))
    assert not [t for t in client.texts if update_of("counter.noise", 0.0)(t)], "unchanged values re-sent"
    assert rover.live.commands_sent == 0
    client.close()


# -- pieces ----------------------------------------------------------------------------------------------


def test_operator_sequence_numbers_rise_across_restarts(keys_file: Path, tmp_path: Path) -> None:
    seq_file = tmp_path / "seq.json"
    first = OperatorSigner.from_keys_file(keys_file, sequence_file=seq_file)
    a = first.sign(SET_PARAM_OPCODE, {"component": "c", "name": "p", "value": 1}, rover_time_ns=5)
    b = first.sign(SET_PARAM_OPCODE, {"component": "c", "name": "p", "value": 2}, rover_time_ns=6)
    again = OperatorSigner.from_keys_file(keys_file, sequence_file=seq_file)
    c = again.sign(SET_PARAM_OPCODE, {"component": "c", "name": "p", "value": 3}, rover_time_ns=7)
    assert [a.cmd_seq, b.cmd_seq, c.cmd_seq] == [1, 2, 3]
    auth = CommandAuthenticator(load_key_ring(keys_file))
    assert [auth.admit(cmd, 7).accepted for cmd in (a, b, c)] == [True, True, True]
    assert not auth.admit(b, 8).accepted
    assert c.header.stamp_ns == 7 and c.nonce.endswith(f":{7 + first.lifetime_ns}")


def test_default_sequence_file_is_the_consoles(keys_file: Path) -> None:
    assert default_sequence_path(keys_file) == sequence_file_for(keys_file)
    signer = OperatorSigner.from_keys_file(keys_file)
    signer.sign(SET_PARAM_OPCODE, {"component": "c", "name": "p", "value": 1}, rover_time_ns=0)
    assert json.loads(sequence_file_for(keys_file).read_text()) == {"ops1": 1}


def test_operator_key_needs_a_parameter_source_and_publish(keys_file: Path) -> None:
    with pytest.raises(ValueError, match="parameters="):
        LiveServer(port=0, keys_file=keys_file)


def test_parameter_values_and_names() -> None:
    class ArrayParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
        table: np.ndarray = msgspec.field(default_factory=lambda: np.array([1.0, 2.0]))

    class OddParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
        thing: Any = msgspec.field(default_factory=object)
        gain: float = 0.5

    assert parameter_values({"a": ArrayParams(), "b": CounterParams(increment=2.0), "c": OddParams()}) == {
        "a.table": [1.0, 2.0], "b.increment": 2.0, "b.noise": 0.0, "c.gain": 0.5}
    assert split_parameter_name("guidance.max_speed") == ("guidance", "max_speed")
    for bad in ("guidance", ".x", "x."):
        with pytest.raises(ValueError, match=re.escape("'<component>.<parameter>'")):
            split_parameter_name(bad)
