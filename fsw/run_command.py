"""`fsw run`: assemble a deployment (with a scenario's simulator when given), run it, write outputs, and
exit with the run's verdict (fsw.verdict): 0 passed, 1 failed its checks, 128 + N after signal N.

The first line once the run is stepping says so (`<label>: running ...`); the last line is the verdict.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
from pathlib import Path
from typing import Any

from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from fsw import deployment as deployment_mod
from fsw.cli import UsageError, _parse_set, check_at_least, check_duration, resolve_deployment
from fsw.runtime import System, write_summary_or_say_why
from fsw.verdict import run_verdict


def _scenario_setup(name: str, seed: int | None) -> Any:
    """The simulator decides what a scenario means; imported by name to keep layers apart."""
    module = importlib.import_module("hil_sim.scenario")
    return module.prepare_run(name, seed)


def check_set_targets(dep: deployment_mod.Deployment, overrides: dict[str, dict[str, Any]]) -> None:
    """Every `--set` names a component of the deployment (a misspelt one would otherwise change nothing)."""
    known = [p.entry.name for p in dep.plans]
    for comp, values in overrides.items():
        if comp not in known:
            params = ", ".join(f"{comp}.{name}" for name in values)
            raise UsageError(f"--set {params}: no component {comp!r} in deployment {dep.spec.name!r} "
                             f"(components: {', '.join(known) or 'none'})")


def run(args: argparse.Namespace) -> int:
    check_at_least("--seed", args.seed, 0)
    check_duration("--duration", args.duration)
    overrides = _parse_set(args.set)
    if args.deployment and not args.scenario:
        dep = deployment_mod.load(resolve_deployment(args.deployment), overrides=overrides)
        label = dep.spec.name
        seed = dep.spec.seed if args.seed is None else args.seed
        duration = args.duration if args.duration is not None else dep.spec.duration_s
    else:
        prepared = _scenario_setup(args.scenario or "default", args.seed)
        if args.deployment:
            prepared = dataclasses.replace(prepared, deployment_path=resolve_deployment(args.deployment))
        for comp, values in overrides.items():
            prepared.overrides.setdefault(comp, {}).update(values)
        dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
        label = prepared.name
        seed = prepared.seed
        duration = args.duration if args.duration is not None else prepared.time_limit_s
    check_set_targets(dep, overrides)
    out = Path(args.out) if args.out else Path("runs") / f"{label}-{seed}"
    system = System(dep, seed=seed, out_dir=out, realtime=args.realtime, label=label)
    live = None
    if args.foxglove:
        live = importlib.import_module("fsw.foxglove_live").LiveServer(port=args.foxglove_port)
        system.bus.tap(live.record)
        print(f"Foxglove: connect to ws://127.0.0.1:{live.port}")
    with system.stop_on_signals():
        try:
            _run_with_progress(system, duration, show=not args.no_progress)
        finally:
            system.close()
            if live is not None:
                live.close()
        summary = system.summary()
        summary_path = write_summary_or_say_why(summary, out)
        print(f"telemetry: {out / 'telemetry.mcap'}")
        print(f"summary:   {summary_path or 'not written (see below)'}")
        print(_one_line(summary))
        verdict = run_verdict(summary)
        print(verdict.line(), flush=True)
    return verdict.exit_code


def _started_line(system: System) -> str:
    return f"{system.label}: running (SIGINT, SIGTERM or SIGHUP stops it and writes the outputs)"


def _run_with_progress(system: System, duration: float, *, show: bool) -> None:
    if not show:
        def announce(tick: int) -> None:
            if tick == 1:
                print(_started_line(system), flush=True)

        system.run(duration, on_tick=announce)
        return
    ticks_per_update = max(1, round(system.scheduler.base_rate_hz / 4))
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed:.1f}/"
                  "{task.total:.0f} s sim"), TimeRemainingColumn(), transient=True) as progress:
        task = progress.add_task(system.label, total=duration)

        def on_tick(tick: int) -> None:
            if tick == 1:
                progress.console.print(_started_line(system))
            if tick % ticks_per_update == 0:
                progress.update(task, completed=tick / system.scheduler.base_rate_hz)

        system.run(duration, on_tick=on_tick)


def _one_line(s: dict[str, Any]) -> str:
    parts = [f"sim {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall (x{s['realtime_factor']})"]
    if s.get("distance_m"):
        parts.append(f"distance {s['distance_m']:.1f} m")
    if s.get("position_error_pct") is not None:
        parts.append(f"position error {s['final_position_error_m']:.2f} m ({s['position_error_pct']:.2f}%)")
    if s.get("outcome"):
        parts.append(f"outcome {s['outcome']}")
    parts.append(f"collisions {s['collisions']}, stops {len(s['stops'])}, deadline misses {s['deadline_misses']}")
    parts.append(f"messages {s['messages_logged']}/{s['messages_published']} logged")
    return "; ".join(parts)
