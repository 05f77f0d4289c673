"""Re-simulation (copper-rs's A == resim(A)): the recorded inputs of the flight software — everything
its (simulated) hardware published, plus ground commands — are fed back tick by tick through the same
deployment without the hardware, and every flight output is compared with the recording, byte for byte.
"""

from __future__ import annotations

import json
from collections import defaultdict
from dataclasses import dataclass, field
from typing import Any

from bus.inprocess import InProcessBus
from fsw.deployment import loads
from fsw.messages import Message, encode_json
from fsw.msgs.sensors import Image
from fsw.recorder import _encode_image
from fsw.runtime import System
from fsw.scheduler import COMMAND_TOPIC, FAULT_PORT_TOPIC
from fsw.telemetry_file import TelemetryFile, TelemetryFileError


@dataclass
class Divergence:
    topic: str
    index: int
    time_s: float
    recorded: str
    resimulated: str


@dataclass
class ResimReport:
    compared: dict[str, int] = field(default_factory=dict)
    first_divergence: Divergence | None = None
    missing: dict[str, int] = field(default_factory=dict)
    inputs_fed: int = 0
    hardware: list[str] = field(default_factory=list)
    damage: list[str] = field(default_factory=list)

    @property
    def identical(self) -> bool:
        """Every recorded output reproduced, from a file read whole (damage makes the comparison void)."""
        return self.first_divergence is None and not self.missing and not self.damage


def _bytes(msg: Message) -> bytes:
    return _encode_image(msg) if isinstance(msg, Image) else encode_json(msg)


def resimulate(tf: TelemetryFile, *, hardware: list[str] | None = None,
               overrides: dict[str, dict[str, Any]] | None = None) -> ResimReport:
    """Feed recorded hardware outputs through the flight components and compare their outputs.

    `overrides` changes flight parameters ("would it do the same with this setting?").
    """
    run = tf.metadata().get("run")
    if not run or "deployment_toml" not in run:
        damaged = "; ".join(d.describe() for d in tf.damage)
        raise TelemetryFileError(f"{tf.path}: no deployment recorded in the file; cannot re-simulate"
                                 + (f" (damaged: {damaged})" if damaged else ""))
    recorded_overrides: dict[str, dict[str, Any]] = json.loads(run["overrides"])
    for comp, values in (overrides or {}).items():
        recorded_overrides.setdefault(comp, {}).update(values)
    dep = loads(run["deployment_toml"], source=f"{tf.path}:deployment", overrides=recorded_overrides)
    hw = hardware if hardware is not None else [p.entry.name for p in dep.plans if p.cls.hardware]
    flight = [p for p in dep.plans if p.entry.name not in hw]
    input_topics = {t for p in dep.plans if p.entry.name in hw for t in p.outputs.values()}
    input_topics |= {COMMAND_TOPIC, FAULT_PORT_TOPIC}
    output_topics = {t for p in flight for t in p.outputs.values()} | {f"/tlm/{p.entry.name}" for p in flight}
    flight_names = {p.entry.name for p in flight}

    bus = InProcessBus()
    produced: dict[str, list[bytes]] = defaultdict(list)

    def capture(topic: str, msg: Any) -> None:
        if topic in output_topics and msg.header.source in flight_names | {""}:
            produced[topic].append(_bytes(msg))

    system = System(dep, seed=int(run.get("seed", dep.spec.seed)), bus=bus, components=[p.entry.name for p in flight],
                    record=False)
    bus.tap(capture)
    sched = system.scheduler
    recorded: dict[str, list[tuple[int, bytes]]] = defaultdict(list)
    report = ResimReport(hardware=hw)
    pending: list[tuple[int, str, Message]] = []
    for schema, channel, message in tf.iter_raw():
        topic = channel.topic
        if topic in input_topics:
            msg = tf.decode(schema, channel, message)
            if msg is not None:
                pending.append((message.log_time, topic, msg))
        elif topic in output_topics and channel.metadata.get("source", "") in flight_names:
            recorded[topic].append((message.log_time, bytes(message.data)))
    pending.sort(key=lambda item: item[0])
    last_time = max([t for t, _, _ in pending] + [t for v in recorded.values() for t, _ in v] + [0])
    i = 0
    while sched.tick * sched.base_period_ns <= last_time:
        now = sched.tick * sched.base_period_ns
        while i < len(pending) and pending[i][0] <= now:
            bus.publish(pending[i][1], pending[i][2])
            report.inputs_fed += 1
            i += 1
        sched.run_tick()
    for topic, items in sorted(recorded.items()):
        ours = produced.get(topic, [])
        report.compared[topic] = len(items)
        for k, (t, data) in enumerate(items):
            if k >= len(ours):
                report.missing[topic] = len(items) - len(ours)
                break
            if ours[k] != data and report.first_divergence is None:
                report.first_divergence = Divergence(topic, k, t * 1e-9, data[:300].decode(errors="replace"),
                                                     ours[k][:300].decode(errors="replace"))
    report.damage = [d.describe() for d in tf.damage]
    return report


def print_report(report: ResimReport) -> None:
    total = sum(report.compared.values())
    print(f"re-simulation: fed {report.inputs_fed} recorded inputs (hardware: {', '.join(report.hardware) or 'none'}),"
          f" compared {total} outputs on {len(report.compared)} topics")
    if report.identical:
        print("identical: every recorded output was reproduced exactly")
        return
    if report.damage:
        print(f"not comparable: the file is damaged in {len(report.damage)} places (see the warnings)")
    if report.first_divergence:
        d = report.first_divergence
        print(f"first divergence: {d.topic} message #{d.index} at t={d.time_s:.3f} s")
        print(f"  recorded:    {d.recorded}")
        print(f"  resimulated: {d.resimulated}")
    for topic, n in report.missing.items():
        print(f"missing: {topic}: {n} recorded outputs not produced")
