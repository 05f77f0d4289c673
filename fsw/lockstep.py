"""Simulated time across processes (as ROS `/clock`), kept lock-step so a split run matches one process.

The clock leader (the part holding the simulator) runs tick k, then announces `go k` on `/clock/go`;
each follower runs tick k after seeing `go k` and answers `done k` on `/clock/done`; the leader starts
tick k+1 only when every follower is done. Within a tick, the leader's messages precede its `go`, and
the followers' messages precede their `done`, on the same ordered zenoh session, so every process sees
exactly what it would in a single process. Zenoh orders samples per key, not across keys, so each
clock message also carries how many messages its sender has published on every topic; the receiver
waits until it has all of those it subscribes to before it steps.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

from bus.base import Bus
from fsw.messages import Header
from fsw.msgs.core import ClockTick

GO_TOPIC = "/clock/go"
DONE_TOPIC = "/clock/done"
STOP_TICK = -1


class LockstepTimeout(RuntimeError):
    """A peer did not answer within the timeout (dead, hung, or never started)."""


class LockstepClock:
    """A `fsw.clock.Clock` for one process of a split, lock-stepped simulation."""

    realtime = False

    def __init__(self, bus: Bus, *, name: str, leader: bool, followers: list[str], period_ns: int,
                 timeout_s: float = 30.0, on_stop: Callable[[str], None] | None = None) -> None:
        self.bus = bus
        self.name = name
        self.leader = leader
        self.followers = set(followers)
        self.period_ns = period_ns
        self.timeout_s = timeout_s
        self.on_stop = on_stop
        self._now = 0
        self._go = -2
        self._go_sent: dict[str, int] = {}
        self._leader_name = ""
        self._done: dict[str, int] = {f: -1 for f in self.followers}
        self._done_sent: dict[str, dict[str, int]] = {f: {} for f in self.followers}
        self._cond = threading.Condition()
        bus.tap(self._on_message)
        self._announced = -1
        self._aborted = ""

    def abort(self, reason: str) -> None:
        """A peer died or hung: stop waiting for it (the waiting call raises LockstepTimeout)."""
        with self._cond:
            self._aborted = reason
            self._cond.notify_all()

    def _on_message(self, topic: str, msg: object) -> None:
        if not isinstance(msg, ClockTick):
            return
        with self._cond:
            if topic == GO_TOPIC and not self.leader:
                self._go = msg.tick
                self._go_sent = dict(msg.sent)
                self._leader_name = msg.header.source
            elif (topic == DONE_TOPIC and self.leader and msg.header.source in self._done
                  and msg.tick >= self._done[msg.header.source]):
                self._done[msg.header.source] = msg.tick
                self._done_sent[msg.header.source] = dict(msg.sent)
            self._cond.notify_all()

    def now_ns(self) -> int:
        return self._now

    def _publish(self, topic: str, tick: int) -> None:
        sent = dict(getattr(self.bus, "sent_by_topic", {}))
        self.bus.publish(topic, ClockTick(header=Header(seq=tick + 1, stamp_ns=max(tick, 0) * self.period_ns,
                                                        source=self.name),
                                          tick=tick, time_ns=max(tick, 0) * self.period_ns, sent=sent))

    def _delivered(self, sender: str, sent: dict[str, int]) -> bool:
        check = getattr(self.bus, "delivered", None)
        return True if check is None else bool(check(sender, sent))

    def _wait(self, predicate: Callable[[], bool], what: str) -> None:
        """Wait for `predicate` (re-checked every millisecond: message counts change in bus threads)."""
        deadline = time.monotonic() + self.timeout_s
        with self._cond:
            while not (self._aborted or predicate()):
                if time.monotonic() > deadline:
                    raise LockstepTimeout(f"{self.name}: no {what} within {self.timeout_s} s")
                self._cond.wait(0.001)
            if self._aborted:
                raise LockstepTimeout(f"{self.name}: waiting for {what}: {self._aborted}")

    def wait_until(self, t_ns: int) -> None:
        tick = t_ns // self.period_ns
        if self.leader:
            if tick > 0:
                self._release(tick - 1)
        else:
            if tick > 0:
                self._publish(DONE_TOPIC, tick - 1)
            self._wait(lambda: self._go == STOP_TICK or (
                self._go >= tick and self._delivered(self._leader_name, self._go_sent)), f"go for tick {tick}")
            if self._go == STOP_TICK and self.on_stop is not None:
                self.on_stop("clock leader stopped")
        self._now = t_ns

    def _release(self, tick: int) -> None:
        """Leader: let followers run `tick` and wait until they all did."""
        self._publish(GO_TOPIC, tick)
        self._announced = tick
        self._wait(lambda: all(d >= tick and self._delivered(f, self._done_sent[f]) for f, d in self._done.items()),
                   f"done for tick {tick} from followers")

    def finish(self, last_tick: int) -> None:
        """After the last tick: leader releases it and tells followers to stop; follower reports done."""
        if self.leader:
            if last_tick >= 0 and self._announced < last_tick:
                self._release(last_tick)
            self._publish(GO_TOPIC, STOP_TICK)
        elif last_tick >= 0:
            self._publish(DONE_TOPIC, last_tick)
