"""`fsw replay`: republish recorded telemetry on a bus, with `ros2 bag play`-style controls, and
re-simulation (recorded sensor inputs through the flight software, outputs compared topic by topic)."""

from __future__ import annotations

import argparse
import os
import re
import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Protocol

from mcap.records import Channel

from fsw.messages import Message
from fsw.msgs.core import ClockTick
from fsw.telemetry_file import TelemetryFile, TelemetryFileError

CLOCK_TOPIC = "/clock"


class ReplayClock(Protocol):
    def now(self) -> float: ...

    def sleep_until(self, t: float) -> None: ...


class WallClock:
    """Monotonic wall time; sleeps, then spins the last `spin_s` for sub-ms punctuality (a sleep wakes
    up 50-100 us late on an idle machine, later on a loaded one: see `realtime_priority`)."""

    def __init__(self, spin_s: float = 0.0005) -> None:
        self.spin_s = spin_s

    def now(self) -> float:
        return time.perf_counter()

    def sleep_until(self, t: float) -> None:
        remaining = t - time.perf_counter()
        if remaining > self.spin_s:
            time.sleep(remaining - self.spin_s)
        while time.perf_counter() < t:
            pass


@contextmanager
def realtime_priority(priority: int | None) -> Iterator[None]:
    """Run the calling thread (and the threads it starts) under SCHED_FIFO at `priority` (1-99), then
    restore its policy. On a loaded machine a normal process wakes from its sleep milliseconds late,
    whatever it does; a real-time one is not kept waiting by other processes. Linux; needs CAP_SYS_NICE."""
    if priority is None:
        yield
        return
    if not hasattr(os, "sched_setscheduler"):
        raise ValueError("--rt-priority: real-time scheduling is not available on this system")
    low, high = os.sched_get_priority_min(os.SCHED_FIFO), os.sched_get_priority_max(os.SCHED_FIFO)
    if not low <= priority <= high:
        raise ValueError(f"--rt-priority must be in {low}..{high}, got {priority}")
    policy, param = os.sched_getscheduler(0), os.sched_getparam(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except PermissionError as exc:
        raise ValueError("--rt-priority: not permitted (needs root or CAP_SYS_NICE)") from exc
    try:
        yield
    finally:
        os.sched_setscheduler(0, policy, param)


def parse_time(value: str | None, first_ns: int) -> int | None:
    """`12.5` = offset in seconds from the first message; `1234ns` = absolute log time."""
    if value is None:
        return None
    text = value.strip()
    try:
        if text.endswith("ns"):
            return int(text[:-2])
        return first_ns + round(float(text) * 1e9)
    except ValueError as exc:
        raise ValueError(f"time {value!r}: expected seconds (offset) or an integer followed by 'ns'") from exc


@dataclass
class ReplayStats:
    messages: int = 0
    loops: int = 0
    lateness_s: list[float] = field(default_factory=list)
    wall_s: float = 0.0
    span_s: float = 0.0

    def p99_lateness_ms(self) -> float:
        if not self.lateness_s:
            return 0.0
        ordered = sorted(abs(x) for x in self.lateness_s)
        return 1e3 * ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]


def _topic_pattern(option: str, pattern: str | None) -> re.Pattern[str] | None:
    """The compiled topic regex of an option; ValueError naming the option and the pattern if it is bad."""
    if not pattern:
        return None
    try:
        return re.compile(pattern)
    except re.error as exc:
        raise ValueError(f"{option}: bad pattern {pattern!r}: {exc}") from exc


class Replayer:
    """Plays messages in log-time order at `rate` (0 = as fast as possible), optionally looping."""

    def __init__(self, tf: TelemetryFile, publish: Callable[[str, Message], None], *, rate: float = 1.0,
                 start: str | None = None, end: str | None = None, topics: str | None = None,
                 exclude: str | None = None, loop: bool = False, clock: ReplayClock | None = None,
                 publish_clock: bool = True) -> None:
        if not rate >= 0:
            raise ValueError(f"--rate must be >= 0, got {rate}")
        self.tf = tf
        self.publish = publish
        self.rate = rate
        self.loop = loop
        self.clock = clock or WallClock()
        self.publish_clock = publish_clock
        self.include = _topic_pattern("--topics", topics)
        self.exclude = _topic_pattern("--exclude", exclude)
        self.first_ns = tf.first_log_time()
        self.start_ns = parse_time(start, self.first_ns)
        self.end_ns = parse_time(end, self.first_ns)
        self._resume = threading.Event()
        self._resume.set()
        self._step = threading.Event()
        self._stop = False
        self.stats = ReplayStats()

    def pause(self) -> None:
        self._resume.clear()

    def resume(self) -> None:
        self._resume.set()

    def toggle(self) -> None:
        if self._resume.is_set():
            self.pause()
        else:
            self.resume()

    def step_once(self) -> None:
        """While paused: publish the next message."""
        self._step.set()

    def stop(self) -> None:
        self._stop = True
        self._resume.set()

    @property
    def paused(self) -> bool:
        return not self._resume.is_set()

    def _selected(self, topic: str) -> bool:
        if self.include is not None and not self.include.search(topic):
            return False
        return not (self.exclude is not None and self.exclude.search(topic))

    def run(self) -> ReplayStats:
        self.tf.warm_up(select=self._selected_channel)
        wall_start = self.clock.now()
        while not self._stop:
            self._play_once()
            self.stats.loops += 1
            if not self.loop:
                break
        self.stats.wall_s = self.clock.now() - wall_start
        return self.stats

    def _selected_channel(self, channel: Channel) -> bool:
        return self._selected(channel.topic)

    def _messages(self) -> Iterator[tuple[str, int, Message]]:
        """Selected messages in log-time order. Only their chunks are read, by the file's worker threads;
        decoding happens in this thread, ahead of the deadline (see `_instants`): a reading thread of our
        own would hold the GIL for up to the switch interval (5 ms) whenever the clock wants to publish."""
        return self.tf.iter_messages(start_ns=self.start_ns, end_ns=self.end_ns, select=self._selected_channel)

    def _instants(self) -> Iterator[tuple[int, list[tuple[str, Message]]]]:
        """Messages grouped by log time, each group decoded in full before its deadline, so that the last
        of a burst (70 messages at one instant) is not late by the decoding of the others."""
        group: list[tuple[str, Message]] = []
        group_ns = -1
        for topic, log_time, msg in self._messages():
            if log_time != group_ns and group:
                yield group_ns, group
                group = []
            group_ns = log_time
            group.append((topic, msg))
        if group:
            yield group_ns, group

    def _play_once(self) -> None:
        if self.rate > 0:
            self._play_paced()
        else:
            self._play_fastest()

    def _play_fastest(self) -> None:
        """Rate 0: no deadlines, so no grouping either; the same order, pause, step and clock."""
        origin_ns: int | None = None
        last_clock_ns = -1
        publish = self.publish
        resume = self._resume
        stats = self.stats
        for topic, log_time, msg in self._messages():
            if self._stop:
                return
            if origin_ns is None:
                origin_ns = log_time
            if not resume.is_set():
                self._wait_while_paused()
            if self.publish_clock and log_time != last_clock_ns:
                publish(CLOCK_TOPIC, ClockTick(tick=stats.messages, time_ns=log_time))
                last_clock_ns = log_time
            publish(topic, msg)
            stats.messages += 1
            stats.span_s = (log_time - origin_ns) * 1e-9

    def _play_paced(self) -> None:
        origin_ns: int | None = None
        origin_wall = self.clock.now()
        publish = self.publish
        lateness = self.stats.lateness_s
        for log_time, group in self._instants():
            if origin_ns is None:
                origin_ns = log_time
                origin_wall = self.clock.now()
            clock_due = self.publish_clock
            for topic, msg in group:
                if self._stop:
                    return
                if not self._resume.is_set():
                    origin_wall += self._wait_while_paused()
                target = origin_wall + (log_time - origin_ns) * 1e-9 / self.rate
                self.clock.sleep_until(target)
                if clock_due:
                    publish(CLOCK_TOPIC, ClockTick(tick=self.stats.messages, time_ns=log_time))
                    clock_due = False
                publish(topic, msg)
                lateness.append(self.clock.now() - target)
                self.stats.messages += 1
            self.stats.span_s = (log_time - origin_ns) * 1e-9

    def _wait_while_paused(self) -> float:
        """Block while paused (a step lets one message through); returns how long it waited."""
        paused_at = self.clock.now()
        while self.paused and not self._stop and not self._step.is_set():
            self._resume.wait(0.05)
        self._step.clear()
        return self.clock.now() - paused_at


def _keyboard(replayer: Replayer) -> threading.Thread | None:
    """Space pauses/resumes, s steps, q quits (only when stdin is a terminal)."""
    if not sys.stdin.isatty():
        return None
    import termios
    import tty

    def loop() -> None:
        fd = sys.stdin.fileno()
        saved = termios.tcgetattr(fd)
        try:
            tty.setcbreak(fd)
            while not replayer._stop:
                key = sys.stdin.read(1)
                if key == " ":
                    replayer.toggle()
                    print("[paused]" if replayer.paused else "[playing]", file=sys.stderr)
                elif key == "s":
                    replayer.step_once()
                elif key == "q":
                    replayer.stop()
        finally:
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    thread = threading.Thread(target=loop, daemon=True)
    thread.start()
    return thread


def print_damage(tf: TelemetryFile) -> bool:
    """Print a warning line (stderr) for each damaged part of the file read; True when there was any."""
    for line in tf.damage_warnings():
        print(line, file=sys.stderr)
    return bool(tf.damage)


def main(args: argparse.Namespace) -> int:
    """`fsw replay`: 0 when the whole file was played (or re-simulated identically), 1 when the file was
    damaged (a warning names each damaged chunk and its log-time range) or the re-simulation differed."""
    from bus import create_bus

    tf = TelemetryFile(args.file)
    if args.resim:
        from fsw.resim import print_report, resimulate

        try:
            report = resimulate(tf)
        except TelemetryFileError:
            if print_damage(tf):
                print(f"fsw replay: cannot re-simulate the damaged file {tf.path}", file=sys.stderr)
                return 1
            raise
        print_report(report)
        damaged = print_damage(tf)
        return 0 if report.identical and not damaged else 1
    bus = create_bus(args.backend)
    counts: dict[str, int] = {}

    def publish(topic: str, msg: Any) -> None:
        counts[topic] = counts.get(topic, 0) + 1
        bus.publish(topic, msg)

    replayer = Replayer(tf, publish, rate=args.rate, start=args.start, end=args.end, topics=args.topics,
                        exclude=args.exclude, loop=args.loop)
    if args.interactive:
        _keyboard(replayer)
    try:
        with realtime_priority(getattr(args, "rt_priority", None) if args.rate > 0 else None):
            stats = replayer.run()
    except KeyboardInterrupt:
        stats = replayer.stats
    finally:
        bus.close()
    speed = stats.span_s / stats.wall_s if stats.wall_s > 0 else float("inf")
    print(f"replayed {stats.messages} messages on {len(counts) - (1 if '/clock' in counts else 0)} topics, "
          f"{stats.span_s:.1f} s of log in {stats.wall_s:.2f} s (x{speed:.1f})"
          + (f", lateness p99 {stats.p99_lateness_ms():.3f} ms" if args.rate > 0 else ""))
    if tf.stats.recovered:
        print(f"file was damaged: recovered {tf.stats.messages} messages up to the last complete chunk"
              + (f" ({tf.stats.stopped_reason})" if tf.stats.stopped_reason else ""))
    return 1 if print_damage(tf) else 0


__all__ = ["Replayer", "TelemetryFileError", "WallClock", "main", "parse_time", "print_damage", "realtime_priority"]
