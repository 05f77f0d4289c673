"""Simulated time across processes (as ROS `/clock`), kept lock-step so a split run matches one process.

The clock leader (the part holding the simulator) runs tick k, then announces `go k` on `/clock/go`;
each follower runs tick k after seeing `go k` and answers `done k` on `/clock/done`; the leader starts
tick k+1 only when every follower is done. So the processes take turns exactly as their components
would within one tick of a single process, provided the leader's components come first in that order
(the simulator's rate group is declared first) and every follower's come after.

Nothing a peer sent may be missing when a process steps. Zenoh orders samples per key, not across keys,
so each clock message carries how many messages its sender has published on every topic, and the
receiver waits until it has all of those it subscribes to. CAN frames do not travel on zenoh: a
`CanLedger` wraps each python-can bus shared with another process (udp_multicast), counts the frames
sent, and before a step reads the socket until every frame the peer announced (under the key
`can:<channel>:<port>` of the same clock message) has arrived; the gateway then receives exactly those.
A follower also holds remote samples of the scheduler's intake topics (commands, fault injection)
until its next tick: in one process, what the simulator publishes in tick k is taken in tick k+1.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import can

from bus.base import KEEP_ALL, Subscription
from fsw.messages import Header
from fsw.msgs.core import ClockTick

GO_TOPIC = "/clock/go"
DONE_TOPIC = "/clock/done"
STOP_TICK = -1


class LockstepTimeout(RuntimeError):
    """A peer did not answer within the timeout (dead, hung, or never started)."""


class LockstepBus(Protocol):
    """What the clock needs from a bus (bus.zenoh_bus.ZenohBus has it)."""

    sent_by_topic: dict[str, int]

    def publish(self, topic: str, msg: Any) -> None: ...

    def subscribe(self, topic: str, *, depth: int = 10, policy: str = ..., name: str = "") -> Subscription: ...

    def delivered(self, sender: str, sent_by_topic: dict[str, int]) -> bool: ...

    def add_arrival_listener(self, listener: Callable[[], None]) -> None: ...


def frame_key(frame: can.Message) -> tuple[int, bool, bytes]:
    return frame.arbitration_id, frame.is_extended_id, bytes(frame.data)


class CanLedger:
    """The frames of one python-can channel shared with another lock-stepped process.

    Counts the frames this process sent (announced to the peer under `key`), reads the peer's frames
    off the socket when the clock says how many there are (`fill`), and releases exactly those to the
    gateway. Frames the interface loops back to their sender (udp_multicast does, although python-can's
    `receive_own_messages` is False) are dropped, as python-can's virtual bus would never deliver them:
    they are recognised as the oldest frame sent and not yet seen again (DBC ids name the sending node,
    so a peer's frame never equals one of ours). Datagrams python-can cannot unpack are counted in
    `unreadable` and skipped (they are no frame of the peer's).
    """

    def __init__(self, key: str) -> None:
        self.key = key
        self.sent = 0
        self.peer_received = 0
        self.expected = 0
        self.echoes_dropped = 0
        self.unreadable = 0
        self._released = 0
        self._delivered = 0
        self._own: deque[tuple[int, bool, bytes]] = deque()
        self._frames: deque[can.Message] = deque()
        self._inner: can.BusABC | None = None

    def attach(self, inner: can.BusABC) -> LedgeredCanBus:
        """Wrap a freshly opened bus. Frames announced before it opened are gone (as on a new virtual
        bus), so counting starts from what the peer has announced so far."""
        self._inner = inner
        self._own.clear()
        self._frames.clear()
        self.peer_received = self._released = self._delivered = self.expected
        return LedgeredCanBus(inner, self)

    def counts(self) -> dict[str, int]:
        return {self.key: self.sent}

    def fill(self, expected: int, deadline: float) -> None:
        """Read the socket until `expected` frames from the peer (in all) have arrived, then release them."""
        self.expected = max(self.expected, expected)
        inner = self._inner
        while inner is not None and self.peer_received < self.expected:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                raise LockstepTimeout(f"CAN {self.key}: {self.peer_received} of {self.expected} frames "
                                      f"from the peer arrived")
            try:
                frame = inner.recv(timeout=min(remaining, 0.1))
            except can.CanError:
                self.unreadable += 1
                continue
            if frame is not None:
                self._take(frame)
        self._released = max(self._released, self.expected)

    def _take(self, frame: can.Message) -> None:
        if self._own and frame_key(frame) == self._own[0]:
            self._own.popleft()
            self.echoes_dropped += 1
            return
        self.peer_received += 1
        self._frames.append(frame)

    def on_sent(self, frame: can.Message) -> None:
        self.sent += 1
        self._own.append(frame_key(frame))

    def next_released(self) -> can.Message | None:
        """The oldest peer frame released for delivery (None when all released ones were delivered)."""
        if self._delivered >= self._released or not self._frames:
            return None
        self._delivered += 1
        return self._frames.popleft()


class LedgeredCanBus(can.BusABC):
    """A python-can bus whose frames are counted and released by a `CanLedger` (see there)."""

    def __init__(self, inner: can.BusABC, ledger: CanLedger) -> None:
        self.inner = inner
        self.ledger = ledger
        self.channel_info = f"lock-stepped {inner.channel_info}"
        super().__init__(channel=ledger.key)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.inner.send(msg, timeout)
        self.ledger.on_sent(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.ledger.next_released(), False

    def fileno(self) -> int:
        return int(self.inner.fileno())

    def shutdown(self) -> None:
        super().shutdown()
        self.inner.shutdown()


class LockstepClock:
    """A `fsw.clock.Clock` for one process of a split, lock-stepped simulation."""

    realtime = False

    def __init__(self, bus: LockstepBus, *, name: str, leader: bool, followers: list[str], period_ns: int,
                 timeout_s: float = 30.0, on_stop: Callable[[str], None] | None = None,
                 ledgers: list[CanLedger] | None = None, before_done: Callable[[], Any] | None = None) -> None:
        self.bus = bus
        self.name = name
        self.leader = leader
        self.followers = set(followers)
        self.period_ns = period_ns
        self.timeout_s = timeout_s
        self.on_stop = on_stop
        self.ledgers = list(ledgers or [])
        self.before_done = before_done
        self.waited_s = 0.0
        self._now = 0
        self._go = -2
        self._go_sent: dict[str, int] = {}
        self._leader_name = ""
        self._done: dict[str, int] = {f: -1 for f in self.followers}
        self._done_sent: dict[str, dict[str, int]] = {f: {} for f in self.followers}
        self._cond = threading.Condition()
        self._waiting = False
        self._announced = -1
        self._aborted = ""
        self._clock_sub = bus.subscribe(DONE_TOPIC if leader else GO_TOPIC, depth=4096, policy=KEEP_ALL,
                                        name=f"lockstep:{name}")
        bus.add_arrival_listener(self._poke)

    def abort(self, reason: str) -> None:
        """A peer died or hung: stop waiting for it (the waiting call raises LockstepTimeout)."""
        with self._cond:
            self._aborted = reason
            self._cond.notify_all()

    def _poke(self) -> None:
        """A remote sample arrived: wake the waiting step (message counts changed)."""
        if self._waiting:
            with self._cond:
                self._cond.notify_all()

    def _take_clock_messages(self) -> None:
        """Drain the clock subscription: the newest `go` (follower) or each follower's newest `done`."""
        for msg in self._clock_sub.drain():
            if not isinstance(msg, ClockTick):
                continue
            if not self.leader:
                self._go = msg.tick
                self._go_sent = dict(msg.sent)
                self._leader_name = msg.header.source
            elif msg.header.source in self._done and msg.tick >= self._done[msg.header.source]:
                self._done[msg.header.source] = msg.tick
                self._done_sent[msg.header.source] = dict(msg.sent)

    def now_ns(self) -> int:
        return self._now

    def _publish(self, topic: str, tick: int) -> None:
        sent = dict(self.bus.sent_by_topic)
        for ledger in self.ledgers:
            sent.update(ledger.counts())
        self.bus.publish(topic, ClockTick(header=Header(seq=tick + 1, stamp_ns=max(tick, 0) * self.period_ns,
                                                        source=self.name),
                                          tick=tick, time_ns=max(tick, 0) * self.period_ns, sent=sent))

    def _wait(self, predicate: Callable[[], bool], what: str) -> float:
        """Wait for `predicate` (re-checked whenever a remote sample arrives); returns the deadline."""
        start = time.monotonic()
        deadline = start + self.timeout_s
        with self._cond:
            self._waiting = True
            try:
                while not self._aborted:
                    self._take_clock_messages()
                    if predicate():
                        break
                    if time.monotonic() > deadline:
                        raise LockstepTimeout(f"{self.name}: no {what} within {self.timeout_s} s")
                    self._cond.wait(0.05)
            finally:
                self._waiting = False
            if self._aborted:
                raise LockstepTimeout(f"{self.name}: waiting for {what}: {self._aborted}")
        self.waited_s += time.monotonic() - start
        return deadline

    def _fill_ledgers(self, announced: list[dict[str, int]], deadline: float) -> None:
        start = time.monotonic()
        for ledger in self.ledgers:
            ledger.fill(sum(sent.get(ledger.key, 0) for sent in announced), deadline)
        self.waited_s += time.monotonic() - start

    def wait_until(self, t_ns: int) -> None:
        tick = t_ns // self.period_ns
        if self.leader:
            if tick > 0:
                self._release(tick - 1)
        else:
            if tick > 0:
                if self.before_done is not None:
                    self.before_done()
                self._publish(DONE_TOPIC, tick - 1)
            deadline = self._wait(lambda: self._go == STOP_TICK or (
                self._go >= tick and self.bus.delivered(self._leader_name, self._go_sent)), f"go for tick {tick}")
            if self._go == STOP_TICK:
                if self.on_stop is not None:
                    self.on_stop("clock leader stopped")
            else:
                self._fill_ledgers([self._go_sent], deadline)
        self._now = t_ns

    def _release(self, tick: int) -> None:
        """Leader: let followers run `tick` and wait until they all did."""
        self._publish(GO_TOPIC, tick)
        self._announced = tick
        deadline = self._wait(lambda: all(d >= tick and self.bus.delivered(f, self._done_sent[f])
                                          for f, d in self._done.items()), f"done for tick {tick} from followers")
        self._fill_ledgers(list(self._done_sent.values()), deadline)

    def finish(self, last_tick: int) -> None:
        """After the last tick: leader releases it and tells followers to stop; follower reports done."""
        if self.leader:
            if last_tick >= 0 and self._announced < last_tick:
                self._release(last_tick)
            self._publish(GO_TOPIC, STOP_TICK)
        elif last_tick >= 0:
            self._publish(DONE_TOPIC, last_tick)
