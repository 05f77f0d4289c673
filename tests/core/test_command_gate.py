"""The scheduler's command gate: commands verified as they arrive, so a flood of forgeries cannot push a
valid command out; refusals answered, counted and reported within budget; executed commands recorded
with who sent them; the authenticator's counters published as telemetry; fault injection only in a test
deployment."""

from __future__ import annotations

from typing import Any

import pytest

from bus.inprocess import InProcessBus
from fsw.clock import SimClock
from fsw.examples import Counter, CounterParams
from fsw.messages import Header
from fsw.msgs.core import Command, CommandResponse, ComponentFault, Event, TelemetryFrame
from fsw.scheduler import (
    COMMAND_TOPIC,
    FAULT_PORT_TOPIC,
    RESPONSE_TOPIC,
    SECURITY_TOPIC,
    RateGroupSpec,
    RestartPolicy,
    Scheduler,
)
from fsw.security import AdmissionPolicy, CommandAuthenticator, CommandGate, KeyRing, key_fingerprint, sign_command

KEY = bytes(range(32))
WRONG_KEY = bytes(range(50, 82))
ROVER = "rover_t"
LIFETIME = 30_000_000_000
BASE_HZ = 100
FLOOD = 1000


class Rover:
    """A scheduler (100 Hz base, a 10 Hz `ctrl` group holding a counter) behind a command gate."""

    def __init__(self, tmp_path: Any, *, allow_faults: bool = False, policy: AdmissionPolicy | None = None) -> None:
        self.bus = InProcessBus()
        self.seen: list[tuple[str, Any]] = []
        self.bus.tap(lambda topic, msg: self.seen.append((topic, msg)))
        self.sched = Scheduler(self.bus, base_rate_hz=BASE_HZ, groups=[RateGroupSpec("ctrl", 10)], clock=SimClock(),
                               allow_fault_injection=allow_faults, health_period_s=1.0)
        self.sched.add(Counter("counter", CounterParams()), group="ctrl", restart=RestartPolicy("never"))
        self.auth = CommandAuthenticator(KeyRing(keys={"ground1": KEY}), rover_id=ROVER,
                                         state_path=tmp_path / "marks.json", policy=policy)
        self.sched.use_command_gate(CommandGate(self.auth, lambda: self.sched.time_ns))

    def signed(self, seq: int, opcode: str, args: dict[str, Any] | None = None, *, key: bytes = KEY,
               session: str = "ground1") -> Command:
        return sign_command(key, session, ROVER, opcode, args, seq, self.sched.time_ns + LIFETIME)

    def send(self, cmd: Command) -> None:
        self.bus.publish(COMMAND_TOPIC, cmd)

    def responses(self) -> list[CommandResponse]:
        return [m for t, m in self.seen if t == RESPONSE_TOPIC]

    def events(self, event_id: str) -> list[Event]:
        return [m for t, m in self.seen if t == "/fsw/events" and m.event_id == event_id]

    def security_frames(self) -> list[TelemetryFrame]:
        return [m for t, m in self.seen if t == SECURITY_TOPIC]


def forgeries(rover: Rover, count: int) -> list[Command]:
    """Every kind of forgery, in turn: unsigned, wrong key, unknown session, tampered opcode, garbage."""
    made = []
    for i in range(count):
        kind = i % 5
        if kind == 0:
            made.append(Command(opcode="fsw.DISABLE", args={"component": "counter"}, cmd_seq=10_000 + i))
        elif kind == 1:
            made.append(rover.signed(100 + i, "fsw.DISABLE", {"component": "counter"}, key=WRONG_KEY))
        elif kind == 2:
            made.append(rover.signed(100 + i, "fsw.DISABLE", {"component": "counter"}, session="intruder"))
        elif kind == 3:
            good = rover.signed(100 + i, "fsw.NOOP")
            made.append(Command(header=good.header, opcode="fsw.DISABLE", args={"component": "counter"},
                                cmd_seq=good.cmd_seq, session=good.session, nonce=good.nonce,
                                signature=good.signature))
        else:
            made.append(Command(opcode="x" * 5000, cmd_seq=i, session="ground1", nonce="v1:" + "9" * 200,
                                signature="f" * 64))
    return made


@pytest.mark.parametrize("position", [0, FLOOD // 2, FLOOD])
def test_a_valid_command_in_a_flood_of_1000_forgeries_runs_in_the_same_cycle(tmp_path, position):
    rover = Rover(tmp_path)
    rover.sched.run(max_ticks=10)          # the ctrl group stepped once, at tick 0; next at tick 10
    flood = forgeries(rover, FLOOD)
    valid = rover.signed(1, "counter.RESET", {"value": 42.0})
    for cmd in [*flood[:position], valid, *flood[position:]]:
        rover.send(cmd)
    arrival_ns = rover.sched.time_ns
    rover.sched.run(max_ticks=1)           # the first tick after arrival, in which ctrl steps
    ok = [r for r in rover.responses() if r.cmd_seq == valid.cmd_seq and r.opcode == "counter.RESET"]
    assert [r.status for r in ok] == ["OK"] and ok[0].header.stamp_ns - arrival_ns <= 100_000_000
    assert rover.sched.runners["counter"].component.value == pytest.approx(42.0 + 1.0)
    assert str(rover.sched.runners["counter"].state) == "OK"   # no forged DISABLE ran
    stats = rover.auth.stats()
    assert stats.refused == FLOOD and stats.admitted == 1 and stats.dropped == 0
    refused = [r for r in rover.responses() if r.status == "UNAUTHORISED"]
    assert len(refused) == rover.sched.command_gate.answer_depth and all(len(r.opcode) <= 128 for r in refused)
    assert stats.responses_suppressed == FLOOD - len(refused)
    reported = rover.events("security_command_refused")
    assert 0 < len(reported) <= 5 * len(stats.refused_by_reason)
    assert stats.events_suppressed == FLOOD - len(reported)


def test_every_executed_command_is_recorded_with_its_sender(tmp_path):
    rover = Rover(tmp_path)
    rover.send(rover.signed(1, "fsw.GET_PARAMS", {"component": "counter"}))
    rover.send(rover.signed(2, "counter.RESET", {"value": 3.0}))
    rover.send(rover.signed(3, "counter.RESET", {"value": 2e5}))      # refused by the component: recorded
    rover.send(rover.signed(4, "counter.NOPE"))
    rover.sched.run(max_ticks=1)
    records = rover.events("command_executed")
    assert [(e.args["cmd_seq"], e.args["status"]) for e in records] == [
        (1, "OK"), (4, "INVALID_OPCODE"), (2, "OK"), (3, "VALIDATION_ERROR")]
    fingerprint = key_fingerprint(KEY)
    assert all(e.args["session"] == "ground1" and e.args["key_fingerprint"] == fingerprint for e in records)
    assert [e.args["seq"] for e in records] == [1, 4, 2, 3]
    assert "from session 'ground1'" in records[0].message and fingerprint in records[0].message


def test_two_valid_commands_in_a_row_run_and_a_replayed_one_is_refused(tmp_path):
    rover = Rover(tmp_path)
    first, second = rover.signed(1, "counter.RESET", {"value": 5.0}), rover.signed(2, "fsw.NOOP")
    rover.send(first)
    rover.send(second)
    rover.sched.run(max_ticks=1)
    rover.send(first)
    rover.sched.run(max_ticks=1)
    assert [(r.cmd_seq, r.status) for r in rover.responses()] == [(2, "OK"), (1, "OK"), (1, "UNAUTHORISED")]
    assert "replayed" in rover.responses()[-1].message
    assert rover.auth.stats().refused_by_reason == {"replayed": 1}


def test_the_authenticators_counters_are_published_every_health_period(tmp_path):
    rover = Rover(tmp_path)
    rover.send(Command(opcode="fsw.NOOP", cmd_seq=1))
    rover.send(rover.signed(1, "fsw.NOOP"))
    rover.sched.run(2.0)
    frames = rover.security_frames()
    assert [f.header.stamp_ns for f in frames] == [990_000_000, 1_990_000_000]
    values = frames[-1].values
    assert frames[-1].component == "fsw.security"
    assert values["admitted"] == 1 and values["refused"] == 1 and values["refused_unsigned"] == 1
    assert values["refused_bad_signature"] == 0 and values["fault_injections_refused"] == 0


def test_a_per_session_rate_limit_refuses_the_excess_and_counts_it(tmp_path):
    rover = Rover(tmp_path, policy=AdmissionPolicy(max_per_window=3))
    for seq in range(1, 6):
        rover.send(rover.signed(seq, "fsw.NOOP"))
    rover.sched.run(max_ticks=1)
    assert [r.status for r in rover.responses()] == ["OK"] * 3 + ["UNAUTHORISED"] * 2
    assert rover.auth.stats().refused_by_reason == {"rate_limited": 2}


def crash(sender: str = "sim") -> ComponentFault:
    return ComponentFault(header=Header(source=sender), component="counter", kind="crash")


def test_the_fault_port_is_refused_and_logged_outside_a_test_deployment(tmp_path):
    rover = Rover(tmp_path, allow_faults=False)
    rover.bus.publish(FAULT_PORT_TOPIC, crash("intruder_node"))
    rover.sched.run(1.0)
    assert str(rover.sched.runners["counter"].state) == "OK" and rover.sched.runners["counter"].failures == 0
    (event,) = rover.events("fault_injection_refused")
    assert "intruder_node" in event.message and event.severity == "WARNING_HI"
    assert rover.security_frames()[-1].values["fault_injections_refused"] == 1


def test_live_fault_injection_is_refused_outside_a_test_deployment_and_names_the_sender(tmp_path):
    rover = Rover(tmp_path, allow_faults=False)
    rover.send(rover.signed(1, "fsw.INJECT_FAULT", {"component": "counter", "kind": "crash"}))
    rover.sched.run(max_ticks=11)
    (response,) = rover.responses()
    assert response.status == "VALIDATION_ERROR" and "not marked for testing" in response.message
    (event,) = rover.events("fault_injection_refused")
    assert "session 'ground1'" in event.message
    assert rover.sched.runners["counter"].failures == 0


def test_live_fault_injection_and_clearing_in_a_test_deployment(tmp_path):
    rover = Rover(tmp_path, allow_faults=True)
    rover.send(rover.signed(1, "fsw.INJECT_FAULT", {"component": "counter", "kind": "hang"}))
    rover.sched.run(max_ticks=1)
    assert rover.responses()[-1].status == "OK" and rover.sched.runners["counter"].injected is not None
    rover.send(rover.signed(2, "fsw.INJECT_FAULT", {"component": "counter", "kind": "clear"}))
    rover.sched.run(max_ticks=1)
    assert rover.responses()[-1].status == "OK" and rover.sched.runners["counter"].injected is None
    rover.send(rover.signed(3, "fsw.INJECT_FAULT", {"component": "counter", "kind": "melt"}))
    rover.sched.run(max_ticks=1)
    assert rover.responses()[-1].status == "VALIDATION_ERROR"
    rover.send(rover.signed(4, "fsw.INJECT_FAULT", {"component": "counter", "kind": "crash"}))
    rover.sched.run(max_ticks=20)
    assert rover.sched.runners["counter"].failures == 1 and not rover.events("fault_injection_refused")


def test_a_closed_fault_port_leaves_faults_for_another_parts_components_to_that_part(tmp_path):
    """In a split run the hardware part's port is closed; a fault aimed at a flight component is not its to
    refuse (the flight part judges it), so it is neither applied nor reported there."""
    rover = Rover(tmp_path, allow_faults=False)
    rover.bus.publish(FAULT_PORT_TOPIC, ComponentFault(header=Header(source="sim"), component="loc", kind="crash"))
    rover.sched.run(1.0)
    assert not rover.events("fault_injection_refused") and rover.sched.fault_injections_refused == 0
