"""Whole-stack SIL time budget: where does a simulated second go when `fsw run --scenario X` runs?

Runs the scenario exactly as `fsw run` builds it (deployment, overrides, recorder to a temporary MCAP)
and times, per component, every scheduler step (the step itself, its telemetry frame, and the bus
deliveries it triggers) without the bus taps it triggers, which get their own rows (the recorder, the
mission probe); the scheduler row is the rest (ticks, commands, health), so the rows add up to the run's
wall time. Prints a table in ms per simulated second (wall and CPU), slowest first, with each row's
share of the run, and the realtime factor `sim_time_s / wall_time_s`. The timers themselves cost a few
per cent; `fsw run` is a little faster than the total printed here.

Baseline, measured in the same run: the bare simulator (the `sim` component alone, same scenario and
duration, recorder on, no flight software), so the ratio says what the flight software adds. The
machine is shared (2 cores, other jobs): CPU time (`time.process_time`, all threads) is the steadier
figure; with several repeats the medians are printed.

    .venv/bin/python bench/bench_stack.py [--scenario default] [--duration S] [--repeats N] [--no-baseline]
        [--camera-latency S]
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from fsw import deployment as deployment_mod
from fsw.provenance import banner
from fsw.runtime import System
from fsw.scheduler import RateGroup, Runner
from hil_sim import scenario as scenario_mod
from hil_sim.sensors import StereoCamera

RECORDER = "recorder"
RENDER = "sim: camera rendering"
PROBE = "mission probe"
SCHEDULER = "scheduler"
SETUP = "setup (first steps)"


@dataclass
class Budget:
    """Accumulated wall and CPU nanoseconds per row, and steps per component."""

    wall_ns: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    cpu_ns: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    tap_ns: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    inner_cpu_ns: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    steps: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    current: str = SCHEDULER


def _timed_tap(tap: Callable[[str, Any], None], row: str, budget: Budget) -> Callable[[str, Any], None]:
    """A bus tap that charges its wall time to `row`, noting which part was publishing at the time."""

    def timed(topic: str, msg: Any) -> None:
        start = time.perf_counter_ns()
        tap(topic, msg)
        spent = time.perf_counter_ns() - start
        budget.wall_ns[row] += spent
        budget.tap_ns[budget.current] += spent

    return timed


def _timed_capture(capture: Callable[..., Any], budget: Budget) -> Callable[..., Any]:
    """`StereoCamera.capture` (rendering a pair) timed into its own row, out of its component's."""

    def timed(*args: Any, **kwargs: Any) -> Any:
        wall, cpu = time.perf_counter_ns(), time.process_time_ns()
        try:
            return capture(*args, **kwargs)
        finally:
            spent_cpu = time.process_time_ns() - cpu
            spent = time.perf_counter_ns() - wall
            budget.wall_ns[RENDER] += spent
            budget.cpu_ns[RENDER] += spent_cpu
            budget.tap_ns[budget.current] += spent
            budget.inner_cpu_ns[budget.current] += spent_cpu

    return timed


def _instrument(system: System, budget: Budget) -> None:
    """Wrap the scheduler's per-component step and the recorder/probe taps with timers."""
    sched = system.scheduler
    original_step = sched._step

    def timed_step(runner: Runner, group: RateGroup) -> tuple[int, int]:
        name = runner.component.name if runner.started else SETUP
        budget.current = name
        wall, cpu = time.perf_counter_ns(), time.process_time_ns()
        try:
            return original_step(runner, group)
        finally:
            budget.cpu_ns[name] += time.process_time_ns() - cpu
            budget.wall_ns[name] += time.perf_counter_ns() - wall
            if name != SETUP:
                budget.steps[name] += 1
            budget.current = SCHEDULER

    sched._step = timed_step  # type: ignore[method-assign]
    taps: list[Callable[[str, Any], None]] = system.bus._taps  # type: ignore[attr-defined]
    for i, tap in enumerate(taps):
        owner = getattr(tap, "__self__", None)
        if owner is system.recorder:
            taps[i] = _timed_tap(tap, RECORDER, budget)
        elif owner is system.probe:
            taps[i] = _timed_tap(tap, PROBE, budget)


@dataclass(frozen=True)
class RunResult:
    """One run's figures: rows in ms per simulated second (wall; CPU where measured per component)."""

    sim_s: float
    wall_s: float
    cpu_s: float
    rows_wall_ms: dict[str, float]
    rows_cpu_ms: dict[str, float]
    steps: dict[str, int]
    logged: int


def run_once(scenario: str, duration: float | None, components: list[str] | None,
             camera_latency_s: float = 0.0) -> RunResult:
    """One instrumented run, built as `fsw run --scenario` builds it."""
    prepared = scenario_mod.prepare_run(scenario, None)
    if camera_latency_s:
        prepared.overrides["sim"]["camera_latency_s"] = camera_latency_s
    dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
    run_for = duration if duration is not None else prepared.time_limit_s
    with tempfile.TemporaryDirectory(prefix="bench_stack_") as tmp:
        system = System(dep, seed=prepared.seed, out_dir=Path(tmp), label=prepared.name, components=components)
        budget = Budget()
        _instrument(system, budget)
        original_capture = StereoCamera.capture
        StereoCamera.capture = _timed_capture(original_capture, budget)  # type: ignore[method-assign]
        try:
            wall, cpu = time.perf_counter_ns(), time.process_time_ns()
            system.scheduler.run(run_for)
            wall_total = time.perf_counter_ns() - wall
            cpu_total = time.process_time_ns() - cpu
        finally:
            StereoCamera.capture = original_capture  # type: ignore[method-assign]
        logged = system.recorder.logged if system.recorder else 0
        system.close()
    sim_s = system.scheduler.tick / system.scheduler.base_rate_hz
    per_s = 1e-6 / sim_s
    stepped = [*budget.steps, SETUP]
    rows_wall = {n: (budget.wall_ns[n] - budget.tap_ns[n]) * per_s for n in stepped}
    rows_cpu = {n: (budget.cpu_ns[n] - budget.inner_cpu_ns[n]) * per_s for n in stepped}
    if budget.wall_ns[RENDER]:
        rows_wall[RENDER] = budget.wall_ns[RENDER] * per_s
        rows_cpu[RENDER] = budget.cpu_ns[RENDER] * per_s
    rows_wall[RECORDER] = budget.wall_ns[RECORDER] * per_s
    rows_wall[PROBE] = budget.wall_ns[PROBE] * per_s
    outside = wall_total - sum(budget.wall_ns[n] for n in stepped) - budget.tap_ns[SCHEDULER]
    rows_wall[SCHEDULER] = outside * per_s
    return RunResult(sim_s, wall_total * 1e-9, cpu_total * 1e-9, rows_wall, rows_cpu, dict(budget.steps), logged)


def _median_result(runs: list[RunResult]) -> RunResult:
    def med(get: Callable[[RunResult], dict[str, float]]) -> dict[str, float]:
        return {k: statistics.median(get(r).get(k, 0.0) for r in runs) for k in get(runs[0])}

    return RunResult(runs[0].sim_s, statistics.median(r.wall_s for r in runs), statistics.median(r.cpu_s for r in runs),
                     med(lambda r: r.rows_wall_ms), med(lambda r: r.rows_cpu_ms), runs[0].steps, runs[0].logged)


def print_budget(title: str, r: RunResult) -> None:
    """The table, slowest part first; the rows add up to the run's wall time."""
    print(f"\n{title}: {r.sim_s:.1f} s simulated in {r.wall_s:.1f} s wall, {r.cpu_s:.1f} s CPU -> "
          f"realtime factor x{r.sim_s / r.wall_s:.2f} (x{r.sim_s / r.cpu_s:.2f} by CPU); {r.logged} messages logged")
    total_ms = 1e3 * r.wall_s / r.sim_s
    rows = sorted(r.rows_wall_ms.items(), key=lambda row: -row[1])
    print(f"  {'part':<20} {'wall ms/sim s':>13} {'share':>7} {'CPU ms/sim s':>13} {'steps/sim s':>11} "
          f"{'wall us/step':>12}")
    for name, wall_ms in rows:
        cpu_ms = r.rows_cpu_ms.get(name)
        steps = r.steps.get(name, 0)
        cpu = f"{cpu_ms:13.2f}" if cpu_ms is not None else f"{'':>13}"
        rate = f"{steps / r.sim_s:11.0f}" if steps else f"{'':>11}"
        per_step = f"{1e3 * wall_ms * r.sim_s / steps:12.0f}" if steps else f"{'':>12}"
        print(f"  {name:<20} {wall_ms:13.2f} {100 * wall_ms / total_ms:6.1f}% {cpu} {rate} {per_step}")
    print(f"  {'total':<20} {total_ms:13.2f} {100.0:6.1f}% {1e3 * r.cpu_s / r.sim_s:13.2f}")
    print("  component rows: its steps, telemetry frames and bus deliveries, without the bus taps (recorder, "
          "mission probe),\n  which have their own rows; a component's CPU column includes the taps it triggered; "
          "scheduler: ticks, commands, health;\n  'sim: camera rendering' is the simulator's stereo rendering "
          "(hil_sim.render), taken out of the sim row")
    if RENDER in r.rows_wall_ms:
        print(f"  the renderer takes {100 * r.rows_wall_ms[RENDER] / total_ms:.1f} % of a SIL step's wall time "
              f"({r.rows_wall_ms[RENDER]:.1f} ms per simulated second)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--scenario", default="default")
    parser.add_argument("--duration", type=float, default=None, help="simulated seconds (default: the scenario's)")
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--no-baseline", action="store_true", help="skip the bare-simulator baseline")
    parser.add_argument("--camera-latency", type=float, default=0.0,
                        help="also run the stack with this camera latency (s): frames rendered beside the flight "
                             "software")
    args = parser.parse_args()
    stack = _median_result([run_once(args.scenario, args.duration, None) for _ in range(args.repeats)])
    print_budget(f"whole stack, scenario {args.scenario!r} ({args.repeats} repeat(s), medians)", stack)
    if not args.no_baseline:
        bare = _median_result([run_once(args.scenario, args.duration, ["sim"]) for _ in range(args.repeats)])
        print_budget("baseline: bare simulator (sim component only, no flight software)", bare)
        print(f"\nwhole stack / bare simulator: x{stack.wall_s / bare.wall_s:.2f} wall, "
              f"x{stack.cpu_s / bare.cpu_s:.2f} CPU")
    if args.camera_latency:
        late = _median_result([run_once(args.scenario, args.duration, None, args.camera_latency)
                               for _ in range(args.repeats)])
        print_budget(f"whole stack with a {args.camera_latency} s camera latency (rendering beside the flight "
                     "software)", late)
        print(f"\nrendering beside the flight software / in line: x{stack.wall_s / late.wall_s:.2f} wall")
    print(f"load average at the end: {os.getloadavg()[0]:.1f} (2 cores)")


if __name__ == "__main__":
    print(banner("bench_stack"))
    main()
