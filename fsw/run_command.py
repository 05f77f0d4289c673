"""`fsw run`: assemble a deployment (with a scenario's simulator when given), run it, write outputs, and
exit with the run's verdict (fsw.verdict): 0 passed, 1 failed its checks, 128 + N after signal N.

stdout carries the results only (where the outputs are, the one-line summary, the verdict; with `--from`,
the comparison with the recorded run); the progress bar, the line saying the run is stepping and the
announcement of numba compilation go to stderr. The simulator's and optical flow's numba kernels are
compiled (first run) or loaded from numba's cache (`fsw.runtime.numba_cache_place`) before the clock
starts, so `wall_time_s` and `realtime_factor` measure the run, and `compile_s` says what compiling or
loading took (a kernel compiled during the run counts there too, not in the wall time). A directory that
holds a run is never overwritten unless `--force`.

`fsw run --from FILE.mcap` rebuilds a run from its recording alone: the deployment as it ran and the
parameter overrides (run metadata), the scenario and the other files the run read (attachments, restored
into OUT/recorded-inputs/), the seed and the time limit; it runs it and prints the recorded and the new
summary figures side by side, and which channels are bit-identical. The recorded figures are measured
from the file (fsw.summary.MissionProbe over its messages), not read from a summary.json beside it.
Bit for bit: the renderer gives the same bytes with any thread count and with its kernels compiled for a
generic CPU; OpenCV's SIMD dispatch does not (optical flow summaries differ in their last bits when it
takes other paths), so bit-identity holds between machines whose OpenCV takes the same SIMD paths.
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import importlib
import json
import math
import sys
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

from fsw import deployment as deployment_mod
from fsw.cli import (
    UsageError,
    _parse_set,
    check_at_least,
    check_duration,
    check_fault_injection_allowed,
    resolve_deployment,
    resolve_scenario,
)
from fsw.runtime import CompileTimer, System, write_summary_or_say_why
from fsw.verdict import run_verdict

RUN_OUTPUTS = ("telemetry.mcap", "summary.json")
"""The files of a run: a directory holding one of them holds a run, which `--force` alone overwrites."""
RECORDED_INPUTS_DIR = "recorded-inputs"
"""Where `--from` restores the files attached to the recording (scenario, tables), inside OUT."""
DURATION_KEY = "duration_s"
"""Run metadata: the time limit the run was given (simulated seconds), so that `--from` runs as long."""
SCENARIO_ATTACHMENT_PREFIX = "scenario/"
FILE_ATTACHMENT_PREFIX = "files/"
"""Attachment names of the files a run read (fsw.recorder.run_files): `scenario/<file>` for the
simulator's scenario, `files/<component>.<param>/<file>` for any other file parameter."""
COMPARED_FIGURES = ("distance_m", "final_position_error_m", "position_error_pct", "max_position_error_m",
                    "goal_reached", "outcome", "collisions", "stops", "faults_injected", "faults_detected",
                    "mode_timeline", "messages_logged")
"""The summary figures `--from` compares between the recorded run and the new one."""
POSE_TOPIC = "/nav/pose"


@dataclass(frozen=True)
class RunPlan:
    """What to run: a loaded deployment, its label (the scenario's name), seed, time limit, and the run
    metadata to record beside the recorder's own."""

    deployment: deployment_mod.Deployment
    label: str
    seed: int
    duration_s: float
    metadata: dict[str, str]


def _scenario_setup(name: str, seed: int | None) -> Any:
    """The simulator decides what a scenario means; imported by name to keep layers apart."""
    module = importlib.import_module("hil_sim.scenario")
    return module.prepare_run(resolve_scenario(name), seed)


def check_set_targets(dep: deployment_mod.Deployment, overrides: dict[str, dict[str, Any]]) -> None:
    """Every `--set` names a component of the deployment (a misspelt one would otherwise change nothing)."""
    known = [p.entry.name for p in dep.plans]
    for comp, values in overrides.items():
        if comp not in known:
            params = ", ".join(f"{comp}.{name}" for name in values)
            raise UsageError(f"--set {params}: no component {comp!r} in deployment {dep.spec.name!r} "
                             f"(components: {', '.join(known) or 'none'})")


def refuse_earlier_run(out: Path, *, force: bool) -> None:
    """A directory that holds a run's outputs is not overwritten unless `force` (exit 2, naming them)."""
    found = [name for name in RUN_OUTPUTS if (out / name).exists()]
    if found and not force:
        raise UsageError(f"{out} holds an earlier run ({', '.join(found)}): pass --force to overwrite it, "
                         f"or give another --out")


def output_dir(given: str | None, default_name: str, *, force: bool) -> Path:
    """`--out DIR` (refused when it holds a run, unless `force`), or the first of runs/<name>,
    runs/<name>.2, runs/<name>.3, ... that holds no run: a run never overwrites another unasked."""
    if given:
        out = Path(given)
        refuse_earlier_run(out, force=force)
        return out
    out = Path("runs") / default_name
    n = 1
    while not force and any((out / name).exists() for name in RUN_OUTPUTS):
        n += 1
        out = Path("runs") / f"{default_name}.{n}"
    return out


def plan_from_options(args: argparse.Namespace) -> RunPlan:
    """The run that --scenario/--deployment/--seed/--duration/--set describe."""
    overrides = _parse_set(args.set)
    world_seed: dict[str, str] = {}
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
        check_fault_injection_allowed(prepared.scenario.path, [(f.id, f.kind) for f in prepared.scenario.faults],
                                      dep)
        label = prepared.name
        seed = prepared.seed
        duration = args.duration if args.duration is not None else prepared.time_limit_s
        world_seed = {"world_seed": str(prepared.scenario.terrain_config(prepared.seed).seed)}
    check_set_targets(dep, overrides)
    return RunPlan(dep, label, seed, duration, {DURATION_KEY: repr(float(duration)), **world_seed})


def run(args: argparse.Namespace) -> int:
    check_at_least("--seed", args.seed, 0)
    check_duration("--duration", args.duration)
    if args.from_file is not None:
        return run_from(args)
    plan = plan_from_options(args)
    out = output_dir(args.out, f"{plan.label}-{plan.seed}", force=args.force)
    summary = execute(plan, out, args)
    return int(summary["exit_code"])


def execute(plan: RunPlan, out: Path, args: argparse.Namespace) -> dict[str, Any]:
    """Warm the kernels, run the plan into `out`, write the summary and print the result lines."""
    compile_s = warm_kernels(plan.deployment)
    system = System(plan.deployment, seed=plan.seed, out_dir=out, realtime=args.realtime, label=plan.label,
                    run_metadata=plan.metadata)
    system.compile_s += compile_s
    live = None
    if args.foxglove:
        fox = importlib.import_module("fsw.foxglove_live")
        live = fox.LiveServer(port=args.foxglove_port, parameters=fox.component_parameters(system.scheduler),
                              publish=system.bus.publish, keys_file=args.foxglove_key,
                              session=args.foxglove_session,
                              rover_id=deployment_mod.rover_id_of(plan.deployment.spec))
        system.bus.tap(live.record)
        access = f"parameters settable as {live.signer.session}" if live.settable else "parameters read-only"
        print(f"Foxglove: connect to ws://127.0.0.1:{live.port} ({access})")
    with system.stop_on_signals():
        try:
            _run_with_progress(system, plan.duration_s, show=not args.no_progress)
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
    return summary


def _warm_simulator() -> None:
    """The simulator's kernels: terrain generation and rendering (hil_sim.render.warmup), the sensor
    model for 8-bit frames, terrain heights at arrays of points."""
    render = importlib.import_module("hil_sim.render")
    terrain = importlib.import_module("hil_sim.terrain")
    render.warmup()
    render.expose(np.zeros((2, 4, 4), np.float32), 1.0, rng=np.random.default_rng(0), output_dtype=np.uint8)
    world = terrain.Terrain(terrain.TerrainConfig(seed=0, size_x_m=4.0, size_y_m=4.0, resolution_m=0.1,
                                                  detail_size_px=16))
    world.height_at(np.zeros(2), np.zeros(2))


def _warm_optical_flow() -> None:
    """The optical-flow fits (flow models, focus of expansion, time to contact) on an expanding field of
    the types `dense_lk` returns (float32 flow, bool validity)."""
    of = importlib.import_module("components.optical_flow")
    rows, cols = np.mgrid[0:48, 0:64].astype(np.float32)
    flow = np.ascontiguousarray(np.stack([(cols - 32.0) * 0.05, (rows - 24.0) * 0.05], axis=-1), np.float32)
    valid = np.ones(flow.shape[:2], dtype=bool)
    of.estimate_ttc(flow, valid)
    of.focus_of_expansion(flow, valid)
    of.divergence(flow, valid)
    of.moving_pattern_windows(flow, valid)


KERNEL_WARMUPS = {"hil_sim.": _warm_simulator, "components.optical_flow.": _warm_optical_flow}
"""Module prefix of a component class -> what compiles (or loads from the cache) its numba kernels."""


def warm_kernels(dep: deployment_mod.Deployment) -> float:
    """Compile (first run) or load from numba's cache the numba kernels of the deployment's simulator and
    optical flow before the clock starts; the seconds it took (the first compile is announced)."""
    modules = {plan.cls.__module__ for plan in dep.plans}
    warmups = [warm for prefix, warm in KERNEL_WARMUPS.items() if any(m.startswith(prefix) for m in modules)]
    if not warmups:
        return 0.0
    start = time.perf_counter()
    with CompileTimer() as jit:
        for warm in warmups:
            warm()
    took = time.perf_counter() - start
    if jit.compiles:
        print(f"compiled {jit.compiles} kernels in {jit.total_s:.1f} s (kept out of the run's speed figures; "
              f"later runs load them from the cache)", file=sys.stderr, flush=True)
    return took


def _started_line(system: System) -> str:
    return f"{system.label}: running (SIGINT, SIGTERM or SIGHUP stops it and writes the outputs)"


def _run_with_progress(system: System, duration: float, *, show: bool) -> None:
    """Run the system; progress (and the line saying it runs) on stderr, so stdout holds results only. A
    bar is drawn only on a terminal: in a log or a pipe it would leave blank lines."""
    console = Console(stderr=True)
    if not show or not console.is_terminal:
        def announce(tick: int) -> None:
            if tick == 1:
                print(_started_line(system), file=sys.stderr, flush=True)

        system.run(duration, on_tick=announce)
        return
    ticks_per_update = max(1, round(system.scheduler.base_rate_hz / 4))
    with Progress(TextColumn("[bold]{task.description}"), BarColumn(), TextColumn("{task.completed:.1f}/"
                  "{task.total:.0f} s sim"), TimeRemainingColumn(), transient=True,
                  console=console) as progress:
        task = progress.add_task(system.label, total=duration)

        def on_tick(tick: int) -> None:
            if tick == 1:
                progress.console.print(_started_line(system))
            if tick % ticks_per_update == 0:
                progress.update(task, completed=tick / system.scheduler.base_rate_hz)

        system.run(duration, on_tick=on_tick)


def _one_line(s: dict[str, Any]) -> str:
    parts = [f"sim {s['sim_time_s']:.1f} s in {s['wall_time_s']:.1f} s wall (x{s['realtime_factor']})"]
    if s.get("compile_s", 0.0) >= 0.1:
        parts[0] += f" + {s['compile_s']:.1f} s compiling or loading numba kernels"
    if s.get("distance_m"):
        parts.append(f"distance {s['distance_m']:.1f} m")
    if s.get("position_error_pct") is not None:
        parts.append(f"position error {s['final_position_error_m']:.2f} m ({s['position_error_pct']:.2f}%)")
    if s.get("outcome"):
        parts.append(f"outcome {s['outcome']}")
    parts.append(f"collisions {s['collisions']}, stops {len(s['stops'])}, deadline misses {s['deadline_misses']}")
    parts.append(f"messages {s['messages_logged']}/{s['messages_published']} logged")
    return "; ".join(parts)


# -- fsw run --from FILE.mcap --------------------------------------------------------------------------

FROM_EXCLUSIVE = ("scenario", "deployment", "seed", "duration", "set", "realtime")
"""Options that would change the recorded run, refused beside --from."""


@dataclass(frozen=True)
class Recording:
    """What a recording says about its run: the run metadata and the attachments by name."""

    path: Path
    run: dict[str, str]
    attachments: dict[str, bytes]


def read_recording(path: Path) -> Recording:
    """The run metadata and attachments of a recording; UsageError when it is not a readable MCAP."""
    telemetry_file = importlib.import_module("fsw.telemetry_file")
    if not path.is_file():
        raise UsageError(f"--from {path}: no such file")
    try:
        tf = telemetry_file.TelemetryFile(path)
        metadata = tf.metadata()
        attachments = {a.name: bytes(a.data) for a in tf.attachments()}
    except telemetry_file.TelemetryFileError as exc:
        raise UsageError(f"--from {exc}") from exc
    return Recording(path, dict(metadata.get("run", {})), attachments)


def _restore(inputs: Path, relative: str, data: bytes) -> Path:
    """Write an attached file under `inputs` (its attachment name made a safe relative path)."""
    parts = [p for p in Path(relative).parts if p not in ("", ".", "..", "/")]
    if not parts:
        raise UsageError(f"attachment {relative!r}: not a file name")
    target = inputs.joinpath(*parts)
    target.parent.mkdir(parents=True, exist_ok=True)
    target.write_bytes(data)
    return target.resolve()


def rebuild(recording: Recording, inputs: Path) -> RunPlan:
    """The run a recording describes, its files restored under `inputs`; UsageError naming everything the
    recording lacks to rebuild it (a recording made before recordings carried their run)."""
    run_meta, where = recording.run, recording.path
    missing = [f"run metadata {key!r}" for key in ("deployment_toml", "overrides", "seed") if key not in run_meta]
    if DURATION_KEY not in run_meta:
        missing.append(f"run metadata {DURATION_KEY!r} (the run's time limit)")
    try:
        overrides: dict[str, dict[str, Any]] = json.loads(run_meta.get("overrides") or "{}")
    except json.JSONDecodeError as exc:
        raise UsageError(f"--from {where}: run metadata 'overrides' is not JSON: {exc}") from exc
    scenario_ref = overrides.get("sim", {}).get("scenario")
    scenarios = {n: d for n, d in recording.attachments.items() if n.startswith(SCENARIO_ATTACHMENT_PREFIX)}
    if scenario_ref is not None and len(scenarios) != 1:
        missing.append(f"the scenario file (an attachment {SCENARIO_ATTACHMENT_PREFIX}<file>; the recording "
                       f"names only {scenario_ref!r})" if not scenarios else
                       f"one scenario attachment (it has {len(scenarios)}: {', '.join(sorted(scenarios))})")
    if missing:
        raise UsageError(f"--from {where}: cannot rebuild the run from this recording alone: it lacks "
                         f"{'; '.join(missing)} (recorded by an fsw that did not record them)")
    for name, data in recording.attachments.items():
        if name.startswith(FILE_ATTACHMENT_PREFIX):
            key, _, file_name = name[len(FILE_ATTACHMENT_PREFIX):].partition("/")
            comp, _, param = key.partition(".")
            if comp and param and file_name:
                overrides.setdefault(comp, {})[param] = str(_restore(inputs, f"{key}/{file_name}", data))
    if scenario_ref is not None:
        name, text = next(iter(scenarios.items()))
        scenario_path = _restore(inputs, name[len(SCENARIO_ATTACHMENT_PREFIX):], text)
        _restore_scenario_deployment(scenario_path, run_meta["deployment_toml"])
        overrides["sim"]["scenario"] = str(scenario_path)
    dep = deployment_mod.loads(run_meta["deployment_toml"], source=f"{where} (recorded deployment)",
                               overrides=overrides)
    if dep.spec.parts:
        raise UsageError(f"--from {where}: recorded by a split run (parts {', '.join(p.name for p in dep.spec.parts)}"
                         f"); `fsw run --from` reruns single-process recordings")
    try:
        seed, duration = int(run_meta["seed"]), float(run_meta[DURATION_KEY])
    except ValueError as exc:
        raise UsageError(f"--from {where}: run metadata seed/{DURATION_KEY}: {exc}") from exc
    label = run_meta.get("label") or dep.spec.name
    return RunPlan(dep, label, seed, duration, {DURATION_KEY: repr(duration), "rerun_of": str(where)})


def _restore_scenario_deployment(scenario_path: Path, deployment_toml: str) -> None:
    """A scenario names its deployment; one that is not shipped here (a file beside the recorded
    scenario) is restored beside it from the recorded deployment, so the scenario loads."""
    try:
        name = tomllib.loads(scenario_path.read_text()).get("scenario", {}).get("deployment", "")
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise UsageError(f"{scenario_path}: the recorded scenario is not valid TOML: {exc}") from exc
    if not isinstance(name, str) or not name:
        return
    try:
        resolve_deployment(name)
        return
    except UsageError:
        pass
    relative = Path(name)
    if relative.suffix == ".toml" and not relative.is_absolute() and ".." not in relative.parts:
        target = scenario_path.parent / relative
        target.parent.mkdir(parents=True, exist_ok=True)
        target.write_text(deployment_toml)


def run_from(args: argparse.Namespace) -> int:
    """`fsw run --from FILE.mcap`: rebuild, run, compare; exit with the new run's verdict."""
    given = [f"--{name.replace('_', '-')}" for name in FROM_EXCLUSIVE if getattr(args, name) not in (None, False, [])]
    if given:
        raise UsageError(f"--from rebuilds the recorded run as it was: {', '.join(given)} cannot be given with it")
    source = Path(args.from_file)
    recording = read_recording(source)
    label = recording.run.get("label") or recording.run.get("deployment") or "run"
    out = output_dir(args.out, f"{label}-{recording.run.get('seed', 0)}-rerun", force=args.force)
    if out.resolve() == source.resolve().parent:
        raise UsageError(f"--out {out}: the recorded run's own directory; give another")
    plan = rebuild(recording, out / RECORDED_INPUTS_DIR)
    recorded = recorded_figures(source)
    summary = execute(plan, out, args)
    new = {key: summary.get(key) for key in COMPARED_FIGURES}
    new["messages_per_topic"] = _topic_counts(out / "telemetry.mcap")
    for line in comparison_lines(recorded, new, channel_identity(source, out / "telemetry.mcap")):
        print(line)
    return int(summary["exit_code"])


def recorded_figures(path: Path) -> dict[str, Any]:
    """The summary figures of a recorded run, measured from its file the way the run measured them
    (fsw.summary.MissionProbe over the recorded messages), and its message counts."""
    telemetry_file = importlib.import_module("fsw.telemetry_file")
    summary_mod = importlib.import_module("fsw.summary")
    tf = telemetry_file.TelemetryFile(path)
    probe = summary_mod.MissionProbe()
    topics = [summary_mod.TRUTH_POSE, summary_mod.NAV_POSE, summary_mod.MODE, summary_mod.STOPS, summary_mod.FAULTS,
              summary_mod.DETECTIONS, summary_mod.MISSION, summary_mod.TARGET, summary_mod.EVENTS, summary_mod.HEALTH]
    for topic, _log_time, msg in tf.iter_messages(topics):
        probe.record(topic, msg)
    for warning in tf.damage_warnings():
        print(f"{warning} (the recorded figures miss what it held)", file=sys.stderr)
    figures = probe.summary()
    counts = tf.topic_counts() or {}
    out = {key: figures.get(key) for key in COMPARED_FIGURES}
    out["messages_logged"] = sum(counts.values())
    out["messages_per_topic"] = counts
    return json.loads(json.dumps(out, default=str))


def _topic_counts(path: Path) -> dict[str, int]:
    tf = importlib.import_module("fsw.telemetry_file").TelemetryFile(path)
    return dict(tf.topic_counts() or {})


def channel_identity(a: Path, b: Path) -> dict[str, tuple[bool, int, int]]:
    """Per deterministic channel (not marked `nondeterministic`): (bit-identical, messages in a, in b),
    comparing every message's run-relative log time and bytes."""
    tf_mod = importlib.import_module("fsw.telemetry_file")

    def digests(path: Path) -> dict[str, tuple[str, int]]:
        hashes: dict[str, Any] = {}
        counts: dict[str, int] = {}
        for channel, _seq, log_time, _publish, data in tf_mod.TelemetryFile(path).iter_records():
            if channel.metadata.get("nondeterministic") == "true":
                continue
            h = hashes.setdefault(channel.topic, hashlib.blake2b(digest_size=16))
            h.update(log_time.to_bytes(8, "little", signed=True))
            h.update(len(data).to_bytes(8, "little"))
            h.update(data)
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
        return {t: (h.hexdigest(), counts[t]) for t, h in hashes.items()}

    da, db = digests(a), digests(b)
    return {t: (da.get(t, ("", 0))[0] == db.get(t, ("-", 0))[0], da.get(t, ("", 0))[1], db.get(t, ("", 0))[1])
            for t in sorted(set(da) | set(db))}


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b):
        return True
    return bool(json.dumps(a, sort_keys=True, default=str) == json.dumps(b, sort_keys=True, default=str))


def _short(value: Any) -> str:
    if isinstance(value, list):
        return f"{len(value)} entries"
    if isinstance(value, dict):
        return f"{len(value)} topics, {sum(v for v in value.values() if isinstance(v, int))} messages"
    return str(value)


def comparison_lines(recorded: dict[str, Any], new: dict[str, Any],
                     identity: dict[str, tuple[bool, int, int]]) -> list[str]:
    """The recorded and the new figures side by side, then which channels are bit-identical."""
    keys = [*COMPARED_FIGURES, "messages_per_topic"]
    width = max(len(k) for k in keys)
    lines = ["compared with the recorded run:"]
    differ = []
    for key in keys:
        same = _same(recorded.get(key), new.get(key))
        if not same:
            differ.append(key)
        lines.append(f"  {key:<{width}}  {'same' if same else 'DIFFERS'}  recorded {_short(recorded.get(key))}, "
                     f"rerun {_short(new.get(key))}")
    identical = [t for t, (same, _, _) in identity.items() if same]
    different = [t for t, (same, _, _) in identity.items() if not same]
    pose = identity.get(POSE_TOPIC)
    if pose is not None:
        lines.append(f"  {POSE_TOPIC}: {'bit-identical' if pose[0] else 'NOT bit-identical'} "
                     f"({pose[1]} recorded, {pose[2]} rerun messages)")
    lines.append(f"  channels bit-identical: {len(identical)} of {len(identity)} deterministic channels"
                 + (f"; differing: {', '.join(different[:12])}{' ...' if len(different) > 12 else ''}"
                    if different else ""))
    lines.append("rerun: same summary figures as the recorded run" if not differ else
                 f"rerun: figures differ from the recorded run: {', '.join(differ)}")
    return lines
