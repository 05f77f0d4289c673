"""The composition root of a run: a validated deployment becomes a bus, a scheduler, components, a
recorder and a mission probe; `run` drives it and returns the summary."""

from __future__ import annotations

import json
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bus import Bus, create_bus
from fsw.clock import Clock, RealTimeClock, SimClock
from fsw.deployment import Deployment
from fsw.recorder import McapRecorder
from fsw.scheduler import Scheduler
from fsw.security import CommandAuthenticator, load_keys
from fsw.summary import MissionProbe


class System:
    """A deployment (or one part of it) assembled and ready to run."""

    def __init__(self, deployment: Deployment, *, seed: int | None = None, out_dir: str | Path | None = None,
                 realtime: bool = False, bus: Bus | None = None, clock: Clock | None = None,
                 components: list[str] | None = None, record: bool = True, label: str = "") -> None:
        spec = deployment.spec
        self.deployment = deployment
        self.label = label or spec.name
        self.seed = spec.seed if seed is None else seed
        self.bus = bus or create_bus(spec.bus.backend, **spec.bus.options)
        self.clock = clock or (RealTimeClock() if realtime else SimClock())
        self.scheduler = Scheduler(self.bus, base_rate_hz=spec.scheduler.base_rate_hz, groups=deployment.groups,
                                   clock=self.clock, seed=self.seed, health_period_s=spec.scheduler.health_period_s,
                                   allow_fault_injection=spec.scheduler.allow_fault_injection)
        sec = spec.security
        if sec.require_signed_commands:
            if not sec.keys_file:
                raise ValueError(f"{deployment.source}: security.require_signed_commands needs security.keys_file")
            keys_path = Path(sec.keys_file)
            if not keys_path.is_absolute() and deployment.source and Path(deployment.source).exists():
                keys_path = Path(deployment.source).parent / keys_path
            self.scheduler.command_filter = CommandAuthenticator(load_keys(keys_path))
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.recorder: McapRecorder | None = None
        self.probe = MissionProbe()
        self.bus.tap(self.probe.record)
        if record and spec.recorder.enabled and self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            r = spec.recorder
            self.recorder = McapRecorder(self.out_dir / "telemetry.mcap", compression=r.compression,
                                         chunk_size=r.chunk_size, flush_interval_s=r.flush_interval_s,
                                         exclude=r.exclude,
                                         metadata={"deployment": spec.name, "seed": str(self.seed),
                                                   "label": self.label, "deployment_toml": deployment.text,
                                                   "overrides": json.dumps(deployment.overrides),
                                                   "realtime": str(realtime).lower()})
            self.bus.tap(self.recorder.record)
        chosen = set(components) if components is not None else None
        for plan in deployment.plans:
            if chosen is not None and plan.entry.name not in chosen:
                continue
            self.scheduler.add(plan.build(), group=plan.group, inputs=plan.inputs, outputs=plan.outputs,
                               restart=plan.restart, factory=plan.build)
        self.wall_time_s = 0.0

    def run(self, duration_s: float | None = None, *, on_tick: Callable[[int], None] | None = None) -> dict[str, Any]:
        """Run until the duration (default: the deployment's), a stop request, or Ctrl-C; then summarise."""
        duration = self.deployment.spec.duration_s if duration_s is None else duration_s
        start = time.perf_counter()
        interrupted = False
        try:
            self.scheduler.run(duration, on_tick=on_tick)
        except KeyboardInterrupt:
            interrupted = True
        finally:
            self.wall_time_s = time.perf_counter() - start
        summary = self.summary()
        summary["interrupted"] = interrupted
        return summary

    def close(self) -> None:
        """Release components' resources (those with a `close()`: CAN buses, files), the recorder, the bus."""
        for runner in self.scheduler.runners.values():
            close = getattr(runner.component, "close", None)
            if callable(close):
                close()
        if self.recorder is not None:
            self.recorder.close()
        self.bus.close()

    def summary(self) -> dict[str, Any]:
        sched = self.scheduler
        sim_time = sched.tick * sched.base_period_ns * 1e-9
        published = self.bus.total_published()
        logged = self.recorder.logged if self.recorder else 0
        out: dict[str, Any] = {
            "scenario": self.label,
            "deployment": self.deployment.spec.name,
            "seed": self.seed,
            "sim_time_s": round(sim_time, 6),
            "wall_time_s": round(self.wall_time_s, 4),
            "realtime_factor": round(sim_time / self.wall_time_s, 2) if self.wall_time_s > 0 else None,
            "stop_reason": sched.stop_reason,
        }
        out.update(self.probe.summary())
        out.update({
            "messages_published": published,
            "messages_logged": logged,
            "messages_excluded": self.recorder.skipped if self.recorder else 0,
            "recorder_errors": dict(self.recorder.errors) if self.recorder else {},
            "messages_dropped": self.bus.dropped_by_subscriber(),
            "deadline_misses": sched.total_overruns,
            "events_suppressed": sched.throttle.total_suppressed(),
            "components": {name: {"state": str(r.state), "steps": r.steps, "failures": r.failures,
                                  "restarts": r.restarts, "overruns": r.overruns,
                                  "exec_mean_us": round(r.stats.total_ns / r.stats.count / 1e3, 1)
                                  if r.stats.count else 0.0,
                                  "exec_max_us": round(r.stats.max_ns / 1e3, 1), "last_error": r.last_error}
                           for name, r in sched.runners.items()},
            "host": platform.node(),
        })
        return out


def write_summary(summary: dict[str, Any], out_dir: Path) -> Path:
    path = out_dir / "summary.json"
    path.write_text(json.dumps(summary, indent=2, default=str) + "\n")
    return path
