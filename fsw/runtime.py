"""The composition root of a run: a validated deployment becomes a bus, a scheduler, components, a
recorder and a mission probe; `run` drives it and returns the summary, which carries the run's verdict.

SIGINT, SIGTERM and SIGHUP (under `System.stop_on_signals()`, in the main thread) request a stop of the run
after the current tick, so the recorder finalises the MCAP and the summary is written as after any other
stop; a second signal while the run is still stepping interrupts it at once (KeyboardInterrupt), and one
that comes after the run has ended is ignored, so finalising is never cut short. A recorder failure (a
full disk) requests a stop too, naming the path.
"""

from __future__ import annotations

import contextlib
import json
import os
import platform
import signal
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from types import FrameType, TracebackType
from typing import Any

from bus import Bus, create_bus
from fsw.clock import Clock, RealTimeClock, SimClock
from fsw.deployment import Deployment
from fsw.epoch import epoch_from_setting
from fsw.recorder import McapRecorder, run_files
from fsw.scheduler import Scheduler
from fsw.security import CommandAuthenticator
from fsw.summary import MissionProbe
from fsw.verdict import RECORDER_STOP, run_verdict

STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

NUMBA_COMPILE_EVENT = "numba:compile"
"""numba's event for compiling a kernel for a signature (fired on a cache miss, not on a cache load)."""
_compile_announced = False
"""Whether this process has said that it compiles numba kernels (said once, at the first compile)."""


def numba_cache_place(dispatcher: Any = None) -> str:
    """Where numba keeps its compiled kernels: NUMBA_CACHE_DIR when set, else the `__pycache__` folder
    beside each kernel's source (the default, in a checkout and in an installed wheel alike; numba falls
    back to a per-user cache folder where that one is not writable)."""
    configured = os.environ.get("NUMBA_CACHE_DIR", "")
    if configured:
        return configured
    path = getattr(getattr(dispatcher, "_cache", None), "_cache_path", None)
    example = f", e.g. {path}" if isinstance(path, str) else ""
    return f"the __pycache__ folder beside each kernel's source{example}"


class CompileTimer:
    """While active (a context manager), the seconds numba spends compiling kernels (outermost compiles
    only; loading one from the cache is not a compile), so a run can keep JIT compilation out of its speed
    figures. The first compile in the process is announced through `announce` (default: stderr). Does
    nothing until numba is imported: what has not imported numba compiles nothing."""

    def __init__(self, announce: Callable[[str], None] | None = None,
                 clock: Callable[[], float] | None = None) -> None:
        self.total_s = 0.0
        self.compiles = 0
        self._announce = announce or _say_on_stderr
        self._clock = clock or _perf_counter
        self._depth = 0
        self._started = 0.0
        self._listener: Any = None

    def on_start(self, dispatcher: Any) -> None:
        """A compile begins (nested ones, of kernels a kernel calls, count in their caller's time)."""
        global _compile_announced
        if self._depth == 0:
            if not _compile_announced:
                _compile_announced = True
                self._announce(f"compiling numba kernels (first run only: cached in {numba_cache_place(dispatcher)})")
            self._started = self._clock()
        self._depth += 1

    def on_end(self) -> None:
        self._depth -= 1
        if self._depth == 0:
            self.total_s += self._clock() - self._started
            self.compiles += 1

    def __enter__(self) -> CompileTimer:
        if "numba" in sys.modules:
            from numba.core import event

            timer = self

            class _Listener(event.Listener):
                def on_start(self, ev: Any) -> None:
                    timer.on_start(ev.data.get("dispatcher") if isinstance(ev.data, dict) else None)

                def on_end(self, ev: Any) -> None:
                    timer.on_end()

            self._listener = _Listener()
            event.register(NUMBA_COMPILE_EVENT, self._listener)
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if self._listener is not None:
            from numba.core import event

            event.unregister(NUMBA_COMPILE_EVENT, self._listener)
            self._listener = None


def _perf_counter() -> float:
    """`time.perf_counter`, looked up at each call (the run's own clock of wall time)."""
    return time.perf_counter()


def _say_on_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


class StopOnSignal:
    """While active (a context manager), SIGINT, SIGTERM and SIGHUP call `request_stop` with the signal's
    name; a second one raises KeyboardInterrupt until `finalising()` is called, after which signals are
    ignored. Does nothing outside the main thread (Python delivers signals there only)."""

    def __init__(self, request_stop: Callable[[str], None]) -> None:
        self._request_stop = request_stop
        self.received: signal.Signals | None = None
        self._finalising = False
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> StopOnSignal:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        if self._finalising:
            return
        if self.received is not None:
            raise KeyboardInterrupt(f"second signal ({signal.Signals(signum).name}) during the run")
        self.received = signal.Signals(signum)
        self._request_stop(f"signal {self.received.name}")

    def finalising(self) -> None:
        """The run has ended: from now on, signals neither stop nor interrupt (the outputs are being written)."""
        self._finalising = True

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


class System:
    """A deployment (or one part of it) assembled and ready to run."""

    def __init__(self, deployment: Deployment, *, seed: int | None = None, out_dir: str | Path | None = None,
                 realtime: bool = False, bus: Bus | None = None, clock: Clock | None = None,
                 components: list[str] | None = None, record: bool = True, label: str = "",
                 run_metadata: dict[str, str] | None = None) -> None:
        spec = deployment.spec
        self.deployment = deployment
        self.label = label or spec.name
        self.seed = spec.seed if seed is None else seed
        self.bus = bus or create_bus(spec.bus.backend, **spec.bus.options)
        self.clock = clock or (RealTimeClock() if realtime else SimClock())
        self.scheduler = Scheduler(self.bus, base_rate_hz=spec.scheduler.base_rate_hz, groups=deployment.groups,
                                   clock=self.clock, seed=self.seed, health_period_s=spec.scheduler.health_period_s,
                                   allow_fault_injection=spec.scheduler.allow_fault_injection)
        import weakref

        from fsw.console import install_command_security  # opens zenoh for a local console: imported here only

        security = install_command_security(deployment, self.scheduler, single_process=bus is None)
        self.command_security = security
        self.authenticator: CommandAuthenticator | None = security.auth if security is not None else None
        if security is not None:
            weakref.finalize(self, security.close)
        self.out_dir = Path(out_dir) if out_dir is not None else None
        self.recorder: McapRecorder | None = None
        self.probe = MissionProbe()
        self.bus.tap(self.probe.record)
        if record and spec.recorder.enabled and self.out_dir is not None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            r = spec.recorder
            self.recorder = McapRecorder(self.out_dir / "telemetry.mcap", compression=r.compression,
                                         chunk_size=r.chunk_size, flush_interval_s=r.flush_interval_s,
                                         exclude=r.exclude, on_failure=self._recorder_failed,
                                         metadata={"deployment": spec.name, "seed": str(self.seed),
                                                   "label": self.label, "deployment_toml": deployment.text,
                                                   "overrides": json.dumps(deployment.overrides),
                                                   "realtime": str(realtime).lower(), **(run_metadata or {})},
                                         attachments=run_files(deployment),
                                         epoch_ns=epoch_from_setting(r.epoch, realtime=realtime,
                                                                     wall_start_ns=time.time_ns()))
            self.bus.tap(self.recorder.record)
        chosen = set(components) if components is not None else None
        for plan in deployment.plans:
            if chosen is not None and plan.entry.name not in chosen:
                continue
            self.scheduler.add(plan.build(), group=plan.group, inputs=plan.inputs, outputs=plan.outputs,
                               restart=plan.restart, factory=plan.build)
        self.wall_time_s = 0.0
        self.compile_s = 0.0
        """Seconds spent compiling numba kernels, or loading them from the cache, before the clock started
        (added by the caller that warms them) and while running (kept out of `wall_time_s`)."""
        self.interrupted = False
        self.signal: signal.Signals | None = None
        self.stopper: StopOnSignal | None = None

    def _recorder_failed(self, message: str) -> None:
        """The recorder's first fatal error (e.g. a full disk): stop the run safely, naming the path."""
        self.scheduler.request_stop(f"{RECORDER_STOP}: {message}")

    def stop_on_signals(self) -> StopOnSignal:
        """A context manager under which SIGINT/SIGTERM/SIGHUP stop this run (see the module docstring)."""
        self.stopper = StopOnSignal(self.scheduler.request_stop)
        return self.stopper

    def run(self, duration_s: float | None = None, *, on_tick: Callable[[int], None] | None = None) -> dict[str, Any]:
        """Run until the duration (default: the deployment's), a stop request, a signal or Ctrl-C; then
        summarise (call `summary()` again after `close()` for the final recorder counts). Kernels compiled
        during the run count in `compile_s`, not in `wall_time_s`."""
        duration = self.deployment.spec.duration_s if duration_s is None else duration_s
        start = time.perf_counter()
        with CompileTimer() as jit:
            try:
                self.scheduler.run(duration, on_tick=on_tick)
            except KeyboardInterrupt:
                self.interrupted = True
            finally:
                self.wall_time_s = max(0.0, time.perf_counter() - start - jit.total_s)
                self.compile_s += jit.total_s
            if self.stopper is not None:
                self.stopper.finalising()
                self.signal = self.stopper.received
        if self.interrupted and self.signal is None:
            self.signal = signal.SIGINT
        return self.summary()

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
        recorder = self.recorder
        logged = recorder.logged if recorder else 0
        out: dict[str, Any] = {
            "scenario": self.label,
            "deployment": self.deployment.spec.name,
            "seed": self.seed,
            "sim_time_s": round(sim_time, 6),
            "wall_time_s": round(self.wall_time_s, 4),
            "realtime_factor": round(sim_time / self.wall_time_s, 2) if self.wall_time_s > 0 else None,
            "compile_s": round(self.compile_s, 3),
            "stop_reason": sched.stop_reason,
        }
        out.update(self.probe.summary())
        out.update({
            "messages_published": published,
            "messages_logged": logged,
            "messages_excluded": recorder.skipped if recorder else 0,
            "messages_lost": recorder.lost if recorder else 0,
            "recording": recorder is not None,
            "recorder_failure": recorder.failure if recorder else None,
            "recorder_errors": dict(recorder.errors) if recorder else {},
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
            "interrupted": self.interrupted or self.signal is not None,
            "signal": self.signal.name if self.signal is not None else None,
        })
        return with_verdict(out)


def with_verdict(summary: dict[str, Any], *, mission: bool = True) -> dict[str, Any]:
    """The summary with its `verdict` ({passed, reasons}) and `exit_code` (fsw.verdict), judged now."""
    verdict = run_verdict(summary, mission=mission)
    summary["verdict"] = verdict.as_dict()
    summary["exit_code"] = verdict.exit_code
    return summary


def write_summary(summary: dict[str, Any], out_dir: Path) -> Path:
    """Write `out_dir/summary.json` whole or not at all (through a temporary file and a rename), so a
    full disk leaves no empty or cut summary; OSError (with the path) when it cannot be written."""
    path = out_dir / "summary.json"
    partial = out_dir / "summary.json.partial"
    try:
        partial.write_text(json.dumps(summary, indent=2, default=str) + "\n")
        os.replace(partial, path)
    except OSError as exc:
        with contextlib.suppress(OSError):
            partial.unlink(missing_ok=True)
        raise OSError(exc.errno, exc.strerror, str(path)) from exc
    return path


def write_summary_or_say_why(summary: dict[str, Any], out_dir: Path, *, mission: bool = True) -> Path | None:
    """`write_summary`, or (on a full disk, say) None with the reason added to the summary's
    `run_errors` and its verdict judged again: a run whose summary is lost has not passed."""
    try:
        return write_summary(summary, out_dir)
    except OSError as exc:
        summary.setdefault("run_errors", []).append(f"summary {exc.filename}: not written: {exc.strerror}")
        with_verdict(summary, mission=mission)
        return None
