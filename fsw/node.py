"""`fsw node --deployment FILE --part NAME`: one part of a split deployment, over zenoh.

Parts with components step lock-step on the distributed clock (the `clock_leader` part leads); a part
without components is a passive ground station: it records everything, reports nodes that die or hang
(zenoh liveliness, lease <= 1 s), and writes the run's summary when the leader stops.
"""

from __future__ import annotations

import argparse
import importlib
import threading
import time
from pathlib import Path
from typing import Any

from bus.zenoh_bus import ZenohBus
from fsw import deployment as deployment_mod
from fsw.cli import EXIT_FAILED, EXIT_OK, UsageError, resolve_deployment
from fsw.deployment import Deployment
from fsw.lockstep import GO_TOPIC, STOP_TICK, LockstepClock, LockstepTimeout
from fsw.msgs.core import ClockTick
from fsw.runtime import System, write_summary


def load_for_node(args: argparse.Namespace) -> tuple[Deployment, str, int, float]:
    overrides: dict[str, dict[str, Any]] = {}
    label = ""
    duration = args.duration
    seed = args.seed
    if args.scenario:
        prepared = importlib.import_module("hil_sim.scenario").prepare_run(args.scenario, args.seed)
        overrides = prepared.overrides
        label, seed = prepared.name, prepared.seed
        duration = duration if duration is not None else prepared.time_limit_s
    dep = deployment_mod.load(resolve_deployment(args.deployment), overrides=overrides)
    if dep.spec.bus.backend != "zenoh":
        raise UsageError(f"{dep.source}: fsw node needs bus.backend = 'zenoh', not {dep.spec.bus.backend!r}")
    return dep, label or dep.spec.name, dep.spec.seed if seed is None else seed, (
        duration if duration is not None else dep.spec.duration_s)


def make_bus(dep: Deployment, part: str) -> ZenohBus:
    opts = dict(dep.spec.bus.options)
    endpoint = opts.pop("endpoint", "tcp/127.0.0.1:7447")
    leader = next((p.name for p in dep.spec.parts if p.clock_leader), "")
    listen = [endpoint] if part == leader else ["tcp/127.0.0.1:0"]
    connect = [] if part == leader else [endpoint]
    return ZenohBus(listen=listen, connect=connect, node=part, announce_now=False, **opts)


class PeerWatch:
    """Liveliness of the other parts: who is up, and a log of losses with their times."""

    def __init__(self, bus: ZenohBus, expected: set[str], clock: Any = time.monotonic) -> None:
        self.expected = expected
        self.on_lost: list[Any] = []
        self.alive: set[str] = set()
        self.lost: list[tuple[str, float]] = []
        self._clock = clock
        self._cond = threading.Condition()
        self._sub = bus.watch_liveliness(self._changed)

    def _changed(self, node: str, up: bool) -> None:
        with self._cond:
            if up:
                self.alive.add(node)
            elif node in self.alive:
                self.alive.discard(node)
                self.lost.append((node, self._clock()))
                print(f"node '{node}' lost (liveliness token gone)", flush=True)
                for callback in self.on_lost:
                    callback(node)
            self._cond.notify_all()

    def wait_for_all(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.expected <= self.alive, timeout=timeout_s)


def main(args: argparse.Namespace) -> int:
    dep, label, seed, duration = load_for_node(args)
    part = dep.part(args.part)
    bus = make_bus(dep, part.name)
    others = {p.name for p in dep.spec.parts if p.name != part.name}
    watch = PeerWatch(bus, others)
    out = Path(args.out) if args.out else None
    if not part.components:
        return _ground(dep, part.name, bus, watch, out, label, seed)
    stepping = [p.name for p in dep.spec.parts if p.components]
    leader = next(p.name for p in dep.spec.parts if p.clock_leader)
    period = round(1e9 / dep.spec.scheduler.base_rate_hz)
    system_box: list[System] = []
    clock = LockstepClock(bus, name=part.name, leader=part.name == leader,
                          followers=[n for n in stepping if n != leader] if part.name == leader else [],
                          period_ns=period, on_stop=lambda why: system_box[0].scheduler.request_stop(why))
    system = System(dep, seed=seed, out_dir=out, bus=bus, clock=clock, components=part.components,
                    record=part.record, label=label)
    system_box.append(system)
    peers_stepping = set(stepping) - {part.name}
    watch.on_lost.append(lambda node: clock.abort(f"part '{node}' lost") if node in peers_stepping else None)
    bus.announce(part.name)
    if not watch.wait_for_all(timeout_s=30.0):
        missing = ", ".join(sorted(others - watch.alive))
        print(f"part {part.name}: peers did not come up within 30 s: {missing}", flush=True)
        bus.close()
        return EXIT_FAILED
    time.sleep(0.2)
    code = EXIT_OK
    try:
        system.run(duration)
        clock.finish(system.scheduler.tick - 1)
        time.sleep(0.2)
    except LockstepTimeout as exc:
        print(f"part {part.name}: stopped: {exc}", flush=True)
        clock.finish(-1)
        code = EXIT_FAILED
    finally:
        summary = system.summary()
        system.close()
    if out is not None:
        write_summary(summary, out)
    print(f"part {part.name}: {system.scheduler.tick} ticks, stop: {system.scheduler.stop_reason or 'duration'}")
    return code


def _ground(dep: Deployment, name: str, bus: ZenohBus, watch: PeerWatch, out: Path | None, label: str,
            seed: int) -> int:
    """Passive part: record, watch liveliness, stop when the leader says so or every peer is gone."""
    system = System(dep, seed=seed, out_dir=out, bus=bus, components=[], record=True, label=label)
    stopped = threading.Event()
    last_tick = [0]

    def on_clock(topic: str, msg: Any) -> None:
        if topic == GO_TOPIC and isinstance(msg, ClockTick):
            if msg.tick == STOP_TICK:
                stopped.set()
            else:
                last_tick[0] = msg.tick

    bus.tap(on_clock)
    bus.announce(name)
    watch.wait_for_all(timeout_s=30.0)
    leader = next((p.name for p in dep.spec.parts if p.clock_leader), "")
    while not stopped.wait(0.05):
        if (watch.lost and not watch.alive) or any(n == leader for n, _ in watch.lost):
            break
    time.sleep(0.3)
    system.scheduler.tick = last_tick[0] + 1
    summary = system.summary()
    summary["nodes_lost"] = [{"node": n, "t_wall": t} for n, t in watch.lost]
    system.close()
    if out is not None:
        write_summary(summary, out)
        print(f"telemetry: {out / 'telemetry.mcap'}\nsummary:   {out / 'summary.json'}")
    return EXIT_OK if stopped.is_set() else EXIT_FAILED
