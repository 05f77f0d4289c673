"""The pieces that keep a split run in lock-step: the CAN frame ledger (on python-can virtual buses, one
of them looping its own frames back as udp_multicast does), the gateway's bus hook, and the zenoh bus's
counting, holding, arrival notice, remote-tap choice and shared-memory payloads (two sessions on
127.0.0.1 in this process)."""

from __future__ import annotations

import itertools
import os
import socket
import threading
import time
from collections.abc import Callable, Iterator

import can
import numpy as np
import pytest
import zenoh

from bus.can.gateway import CanGateway, CanGatewayParams
from bus.zenoh_bus import ZenohBus
from fsw.examples import Sample
from fsw.lockstep import CanLedger, LedgeredCanBus, LockstepTimeout
from fsw.messages import Header
from fsw.msgs.sensors import Image
from fsw.msgs.vehicle import WheelEncoders
from fsw.testing import ComponentHarness

_ids = itertools.count()


def frame(arbitration_id: int, *data: int) -> can.Message:
    return can.Message(arbitration_id=arbitration_id, data=bytes(data), is_extended_id=False)


@pytest.fixture
def channel() -> str:
    return f"ledger-test-{os.getpid()}-{next(_ids)}"


@pytest.fixture
def peer(channel: str) -> Iterator[can.BusABC]:
    bus = can.Bus(interface="virtual", channel=channel)
    yield bus
    bus.shutdown()


@pytest.fixture
def looped(channel: str) -> Iterator[tuple[CanLedger, LedgeredCanBus]]:
    """A ledger on a virtual bus that receives its own frames, as udp_multicast does."""
    ledger = CanLedger("can:test")
    bus = ledger.attach(can.Bus(interface="virtual", channel=channel, receive_own_messages=True))
    yield ledger, bus
    bus.shutdown()


def received(bus: can.BusABC) -> list[int]:
    ids = []
    while (msg := bus.recv(timeout=0.0)) is not None:
        ids.append(msg.arbitration_id)
    return ids


def soon() -> float:
    return time.monotonic() + 5.0


def test_ledger_releases_exactly_the_announced_frames_and_drops_own_echoes(looped, peer):
    ledger, bus = looped
    bus.send(frame(0x101, 1))
    bus.send(frame(0x102, 2))
    for i in range(4):
        peer.send(frame(0x201 + i, i))
    assert received(bus) == []
    ledger.fill(3, soon())
    assert received(bus) == [0x201, 0x202, 0x203]
    ledger.fill(4, soon())
    assert received(bus) == [0x204]
    assert ledger.counts() == {"can:test": 2}
    assert ledger.peer_received == 4


def test_ledger_echoes_are_recognised_as_the_oldest_frame_sent(looped, peer):
    ledger, bus = looped
    peer.send(frame(0x101, 1))
    bus.send(frame(0x101, 1))
    ledger.fill(1, soon())
    assert received(bus) == [0x101]
    assert ledger.echoes_dropped == 1 and ledger.peer_received == 1


def test_ledger_times_out_when_announced_frames_never_come(looped, peer):
    ledger, _ = looped
    peer.send(frame(0x201, 1))
    ledger.fill(1, soon())
    with pytest.raises(LockstepTimeout, match="1 of 2 frames"):
        ledger.fill(2, time.monotonic())


class ScriptedBus(can.BusABC):
    """A bus whose receives follow a script: frames, or errors as python-can raises for bad datagrams."""

    def __init__(self, script: list[can.Message | can.CanError]) -> None:
        self.script = script
        super().__init__(channel="scripted")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        raise NotImplementedError

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if not self.script:
            return None, False
        item = self.script.pop(0)
        if isinstance(item, can.CanError):
            raise item
        return item, False


def test_unreadable_datagrams_are_counted_and_skipped():
    ledger = CanLedger("can:test")
    bus = ledger.attach(ScriptedBus([can.CanOperationError("could not unpack received message"),
                                     frame(0x201, 1)]))
    ledger.fill(1, soon())
    assert received(bus) == [0x201] and ledger.unreadable == 1


def test_frames_announced_before_the_bus_opened_are_not_awaited(channel, peer):
    ledger = CanLedger("can:test")
    ledger.fill(5, soon())
    bus = ledger.attach(can.Bus(interface="virtual", channel=channel))
    peer.send(frame(0x201, 1))
    ledger.fill(6, soon())
    assert received(bus) == [0x201]
    bus.shutdown()


def test_gateway_opens_its_bus_through_the_wrapper(monkeypatch, channel, peer):
    ledger = CanLedger("can:test")
    seen: list[CanGatewayParams] = []

    def wrap(bus: can.BusABC, params: CanGatewayParams) -> can.BusABC:
        seen.append(params)
        return ledger.attach(bus)

    monkeypatch.setattr(CanGateway, "bus_wrapper", wrap)
    h = ComponentHarness(CanGateway, params={"channel": channel, "role": "hardware", "heartbeat_period_s": 0.0},
                         rate_hz=100)
    h.send("wheels_in", WheelEncoders(positions_rad=[0.1] * 6, speeds_rad_s=[0.2] * 6))
    h.step()
    gateway = h.component
    assert isinstance(gateway, CanGateway) and isinstance(gateway.can_bus, LedgeredCanBus)
    assert seen[0].channel == channel and ledger.sent > 0
    assert len(received(peer)) == ledger.sent
    gateway.close()


# -- zenoh bus ---------------------------------------------------------------------------------------------


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def pair() -> Iterator[tuple[ZenohBus, ZenohBus]]:
    """Bus `a` listening on 127.0.0.1, bus `b` connected to it and seeing only the topics it subscribes to."""
    port = free_port()
    rover = f"lockstep{os.getpid()}x{next(_ids)}"
    a = ZenohBus(rover_id=rover, listen=[f"tcp/127.0.0.1:{port}"], node="a")
    b = ZenohBus(rover_id=rover, connect=[f"tcp/127.0.0.1:{port}"], node="b", tap_remote=False)
    yield a, b
    b.close()
    a.close()


def sample(value: float) -> Sample:
    return Sample(header=Header(seq=0, stamp_ns=0, source="test"), value=value)


class Arrivals:
    """Wakes a waiting test whenever `bus` has delivered and counted a remote sample (no polling)."""

    def __init__(self, bus: ZenohBus) -> None:
        self.cond = threading.Condition()
        bus.add_arrival_listener(self._notify)

    def _notify(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, predicate: Callable[[], bool], what: str, timeout_s: float = 10.0) -> None:
        with self.cond:
            if not self.cond.wait_for(predicate, timeout=timeout_s):
                raise AssertionError(f"no {what} within {timeout_s} s")


def connected(a: ZenohBus, b: ZenohBus) -> None:
    """Wait until `a` sees `b`'s liveliness token, declared after b's subscriptions (so `a` knows them)."""
    up = threading.Event()
    _watch = a.watch_liveliness(lambda node, alive: up.set() if node == "b" and alive else None)
    b.announce("b")
    assert up.wait(10.0), "bus b's liveliness token never reached bus a"


def test_remote_samples_are_counted_by_sender_and_announce_their_arrival(pair):
    a, b = pair
    counts_seen: list[int] = []
    b.add_arrival_listener(lambda: counts_seen.append(b.received_from.get(("a", "/y"), 0)))
    arrivals = Arrivals(b)
    sub = b.subscribe("/y", depth=10, policy="keep_all")
    connected(a, b)
    a.publish("/y", sample(1.0))
    a.publish("/y", sample(2.0))
    arrivals.wait_for(lambda: b.delivered("a", {"/y": 2}) and 2 in counts_seen, "notice of the second sample")
    assert [m.value for m in sub.drain()] == [1.0, 2.0]
    assert counts_seen == sorted(counts_seen) and 0 < len(counts_seen) <= 2
    assert not b.delivered("a", {"/y": 3})
    assert b.delivered("a", {"/not_subscribed": 5})
    assert a.sent_by_topic["/y"] == 2


def test_held_topics_reach_their_subscriptions_only_when_released(pair):
    a, b = pair
    held = b.subscribe("/cmd", depth=10, policy="keep_all")
    free = b.subscribe("/y", depth=10, policy="keep_all")
    b.hold_remote({"/cmd"})
    arrivals = Arrivals(b)
    connected(a, b)
    a.publish("/cmd", sample(1.0))
    a.publish("/y", sample(2.0))
    arrivals.wait_for(lambda: b.delivered("a", {"/cmd": 1, "/y": 1}), "samples")
    assert len(held) == 0 and len(free) == 1
    assert b.release_held() == 1
    assert [m.value for m in held.drain()] == [1.0]
    assert b.release_held() == 0


def test_taps_see_only_subscribed_remote_topics_without_tap_remote(pair):
    a, b = pair
    tapped: list[str] = []
    b.tap(lambda topic, msg: tapped.append(topic))
    b.subscribe("/y")
    arrivals = Arrivals(b)
    connected(a, b)
    a.publish("/x", sample(1.0))
    a.publish("/y", sample(2.0))
    arrivals.wait_for(lambda: "/y" in tapped, "tapped /y")
    assert "/x" not in tapped


def test_a_large_image_goes_through_shared_memory_intact(pair):
    a, b = pair
    sub = b.subscribe("/image")
    arrivals = Arrivals(b)
    connected(a, b)
    pixels = np.random.default_rng(3).integers(0, 256, (1024, 1024), dtype=np.uint8)
    a.publish("/image", Image(header=Header(seq=1, stamp_ns=5, source="cam"), width=1024, height=1024,
                              data=pixels))
    arrivals.wait_for(lambda: len(sub) > 0, "image")
    got = sub.pop_latest()
    assert isinstance(got, Image) and np.array_equal(got.data, pixels) and got.header.stamp_ns == 5
    assert a.shm is not None
    if a.shm.unavailable:
        pytest.skip(f"POSIX shared memory unavailable here: {a.shm.unavailable}")
    assert a.shm.sent == 1 and a.shm.fallbacks == 0


def test_malformed_remote_samples_are_counted_and_dropped(pair):
    a, b = pair
    sub = b.subscribe("/y")
    arrivals = Arrivals(b)
    connected(a, b)
    a.session.put(a.key("/y"), b"\xc1garbage", attachment="fsw.examples.Sample|a")
    a.session.put(a.key("/y"), b"x", attachment=zenoh.ZBytes(b"\xff\xfe"))
    a.publish("/y", sample(3.0))
    arrivals.wait_for(lambda: b.delivered("a", {"/y": 1}), "the good sample")
    assert b.decode_errors == 2
    assert sub.pop_latest().value == 3.0
