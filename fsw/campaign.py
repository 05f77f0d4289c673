"""`fsw campaign`: the fault-injection matrix (fault kinds x seeds) run in parallel processes or on a
Dask cluster, each run a full scenario through the same code as `fsw run`; one table at the end.

Each run injects one fault into a copy of the base scenario (its own faults removed) and is judged on
its summary: was the fault detected (a `/fdir/detections` entry of the same kind after it started), how
fast, which response won, did the mission succeed, collisions, telemetry lost (published - logged), and
the run's own verdict (`run_passed`, `run_reasons`: fsw.verdict, as `fsw run` exits). A run that fails
its checks is a result of the campaign, not an error of it. Nominal runs (no fault) check that FDIR does
not trigger.

Detection latency is measured from the injection, in seconds and in the units of the targets: camera
frames (the simulator's NavCam rate) and control cycles (the rate group of the FDIR manager). For a
detection by a table actionpoint the run also replays its telemetry through that actionpoint offline
(`fdir.breach`) to find when the breach was complete in the samples as stamped: `breach_latency_cycles`
is FDIR's own delay from that sample to its detection (the "same control cycle" target), and
`raw_breach_latency_cycles` the delay from the first sample over the threshold (persistence included).

A matrix file (`--matrix`, e.g. `fsw/campaigns/full.toml`) has `[faults.<kind>]` tables (scenario
fault fields plus `expect`, `detect_as` and `latency = { frames = 2 }` or `{ breach_cycles = 1 }`),
and may list `[[deployment.components]]` / `[[deployment.connections]]` to add to the scenario's
deployment for the campaign: monitors under test that the shipped deployment does not carry yet
(entries it already has are left as they are).
"""

from __future__ import annotations

import argparse
import importlib
import json
import multiprocessing
import statistics
import time
import tomllib
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import tomli_w
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from fsw import deployment as deployment_mod
from fsw.cli import EXIT_FAILED, EXIT_OK, UsageError, check_at_least, check_duration
from fsw.msgs.core import TelemetryFrame
from fsw.runtime import System, write_summary
from fsw.verdict import run_verdict

# One representative fault per kind: when, where, how strong, which FDIR responses answer it right, and
# (`detect_as`) which FDIR fault labels count as detecting it: FDIR isolates a symptom (a crashed
# component is a `component_failure`, a hung one a `rate_group_overrun`, lost CAN frames a silent bus).
DEFAULT_MATRIX: dict[str, dict[str, Any]] = {
    "stereo_camera_failure": {"target": "right", "start_s": 20.0, "params": {"mode": "no_frames"},
                              "expect": ["degrade"], "latency": {"frames": 2}},
    "frozen_camera": {"target": "left", "start_s": 20.0, "expect": ["degrade"], "latency": {"frames": 2}},
    "image_noise": {"target": "left", "start_s": 20.0, "end_s": 40.0, "params": {"sigma_dn": 40.0},
                    "expect": ["warn", "degrade"], "latency": {"frames": 2}},
    "dust": {"target": "both", "start_s": 20.0, "end_s": 40.0, "params": {"opacity": 0.8},
             "expect": ["warn", "degrade", "hold", "stop"], "latency": {"frames": 2}},
    "imu_bias_step": {"start_s": 20.0, "params": {"gyro_rad_s": [0.0, 0.0, 0.05]}, "expect": ["warn", "stop"]},
    "imu_dropout": {"start_s": 20.0, "end_s": 30.0, "expect": ["hold", "stop"]},
    "stuck_encoder": {"target": "FL", "start_s": 20.0, "expect": ["warn", "degrade"]},
    "motor_stall": {"target": "ML", "start_s": 20.0, "expect": ["stop", "hold"], "latency": {"breach_cycles": 1}},
    "can_corruption": {"start_s": 20.0, "end_s": 30.0, "params": {"rate": 0.2}, "expect": ["warn"]},
    "can_loss": {"start_s": 20.0, "end_s": 30.0, "params": {"rate": 1.0}, "expect": ["warn", "hold", "stop"],
                 "detect_as": ["can_loss", "can_bus_failure", "imu_dropout"]},
    "bus_delay": {"start_s": 20.0, "end_s": 30.0, "params": {"delay_s": 0.5}, "expect": ["warn", "degrade", "hold"],
                  "detect_as": ["imu_dropout", "stereo_camera_failure"]},
    "bus_loss": {"start_s": 20.0, "end_s": 30.0, "params": {"rate": 0.9}, "expect": ["warn", "degrade", "hold"],
                 "detect_as": ["imu_dropout", "stereo_camera_failure"]},
    "component_crash": {"target": "loc", "start_s": 20.0, "end_s": 21.0, "expect": ["warn", "hold", "safe_mode"],
                        "detect_as": ["component_failure"]},
    "component_hang": {"target": "of", "start_s": 20.0, "end_s": 25.0, "expect": ["warn", "degrade", "hold"],
                       "detect_as": ["component_hang", "rate_group_overrun"]},
    "cpu_overload": {"target": "vo", "start_s": 20.0, "end_s": 30.0, "params": {"factor": 3.0},
                     "expect": ["warn", "degrade"], "detect_as": ["rate_group_overrun"]},
    "excessive_tilt": {"start_s": 20.0, "params": {"roll_deg": 35.0, "ramp_s": 2.0}, "expect": ["stop", "safe_mode"],
                       "latency": {"breach_cycles": 1}},
    "obstacle_in_path": {"start_s": 20.0, "params": {"distance_m": 2.5}, "expect": ["stop", "hold"],
                         "detect_as": ["obstacle_in_path", "collision_risk"], "latency": {"breach_cycles": 1}},
}

# Matrix keys that judge a run rather than describe the fault.
JUDGING_KEYS = ("expect", "detect_as", "latency")
LATENCY_UNITS = {"frames": "frames from injection", "breach_cycles": "cycles from breach"}


@dataclass(frozen=True)
class Matrix:
    """The faults to inject, and what the campaign adds to the scenario's deployment."""

    faults: dict[str, dict[str, Any]]
    components: tuple[dict[str, Any], ...] = ()
    connections: tuple[dict[str, Any], ...] = ()


@dataclass(frozen=True)
class RunSpec:
    kind: str
    seed: int
    scenario_file: str
    out_dir: str
    duration_s: float | None
    expect: tuple[str, ...]
    detect_as: tuple[str, ...] = ()
    latency_target: tuple[tuple[str, float], ...] = ()


@dataclass(frozen=True)
class RunTiming:
    """Rates that turn seconds into the targets' units, and when the breach behind a detection was."""

    control_hz: float | None = None
    frame_hz: float | None = None
    breach_s: float | None = None
    raw_breach_s: float | None = None


@dataclass
class TelemetryTap:
    """Collects the TelemetryFrames of some components during a run, for the offline breach replay."""

    components: frozenset[str]
    frames: list[tuple[float, str, dict[str, Any]]] = field(default_factory=list)

    def record(self, topic: str, msg: Any) -> None:
        if isinstance(msg, TelemetryFrame) and msg.component in self.components:
            self.frames.append((msg.header.stamp_ns * 1e-9, msg.component, dict(msg.values)))


def _check_latency(where: str, value: Any) -> None:
    if not isinstance(value, dict) or len(value) != 1:
        raise UsageError(f"{where}: latency must be one of {{ frames = N }} or {{ breach_cycles = N }}")
    (unit, limit), = value.items()
    if unit not in LATENCY_UNITS or not isinstance(limit, int | float) or isinstance(limit, bool) or limit < 0:
        raise UsageError(f"{where}: latency {value!r}: unit one of {', '.join(LATENCY_UNITS)}, a number >= 0")


def _entries(path: str, deployment: dict[str, Any], key: str, required: tuple[str, ...]) -> tuple[dict[str, Any], ...]:
    entries = deployment.get(key, [])
    if not isinstance(entries, list):
        raise UsageError(f"--matrix {path}: deployment.{key} must be an array of tables ([[deployment.{key}]])")
    for i, entry in enumerate(entries):
        missing = [k for k in required if not isinstance(entry, dict) or not isinstance(entry.get(k), str)]
        if missing:
            raise UsageError(f"--matrix {path}: deployment.{key}[{i}]: needs {', '.join(missing)} (text)")
    return tuple(entries)


def load_matrix(path: str | None) -> Matrix:
    if path is None:
        return Matrix(DEFAULT_MATRIX)
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"--matrix {path}: {exc}") from exc
    faults = data.get("faults")
    if not isinstance(faults, dict):
        raise UsageError(f"--matrix {path}: needs [faults.<kind>] tables")
    for kind, fault in faults.items():
        if "latency" in fault:
            _check_latency(f"--matrix {path}: faults.{kind}", fault["latency"])
    deployment = data.get("deployment", {})
    if not isinstance(deployment, dict):
        raise UsageError(f"--matrix {path}: deployment must be a table")
    return Matrix(faults, _entries(path, deployment, "components", ("name", "type")),
                  _entries(path, deployment, "connections", ("from", "to")))


def deployment_variant(deployment: Path, matrix: Matrix, out: Path) -> Path:
    """The scenario's deployment with the matrix's components and connections added (those it already
    has are left out), written to `out`; the deployment itself when the matrix adds nothing."""
    if not matrix.components and not matrix.connections:
        return deployment
    data = deployment_mod.read_table(deployment)
    have = {c.get("name") for c in data.get("components", [])}
    data["components"] = [*data.get("components", []), *(c for c in matrix.components if c["name"] not in have)]
    wired = {(c.get("from"), c.get("to")) for c in data.get("connections", [])}
    data["connections"] = [*data.get("connections", []),
                           *(c for c in matrix.connections if (c["from"], c["to"]) not in wired)]
    data["description"] = f"{data.get('description', '')} (+ campaign additions)".strip()
    path = out / f"deployment-{deployment.stem}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def scenario_variant(base: Path, kind: str, fault: dict[str, Any] | None, out: Path,
                     deployment: Path | None = None) -> Path:
    """A copy of the base scenario with exactly one fault (or none, for nominal runs), on `deployment`
    (an absolute path) when given."""
    data = tomllib.loads(base.read_text())
    data.pop("faults", None)
    if fault is not None:
        entry = {k: v for k, v in fault.items() if k not in JUDGING_KEYS}
        entry["kind"] = kind
        entry.setdefault("id", f"campaign-{kind}")
        data["faults"] = [entry]
    data.setdefault("scenario", {})["name"] = f"{data.get('scenario', {}).get('name', base.stem)}+{kind}"
    if deployment is not None:
        data["scenario"]["deployment"] = str(deployment.resolve())
    path = out / f"scenario-{kind}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def _fdir_plan(dep: deployment_mod.Deployment) -> deployment_mod.ComponentPlan | None:
    manager = importlib.import_module("fdir.component").FdirManager
    return next((p for p in dep.plans if issubclass(p.cls, manager)), None)


def _rates(dep: deployment_mod.Deployment) -> tuple[float | None, float | None]:
    """(FDIR manager's rate, NavCam frame rate) of a deployment; None where it has none."""
    rates = {g.name: g.rate_hz for g in dep.groups}
    fdir = _fdir_plan(dep)
    control = rates.get(fdir.group) if fdir is not None else None
    frames = next((float(p.params.navcam_rate_hz) for p in dep.plans if hasattr(p.params, "navcam_rate_hz")), None)
    return control, frames


def _fdir_table(dep: deployment_mod.Deployment) -> Any:
    plan = _fdir_plan(dep)
    if plan is None:
        return None
    p: Any = plan.params
    return importlib.import_module("fdir.config").load(p.table, limits=p.limits, states=p.states)


def first_match(spec: RunSpec, summary: dict[str, Any]) -> tuple[float | None, dict[str, Any] | None]:
    """(injection time, first detection of a matching label at or after it)."""
    labels = set(spec.detect_as or (spec.kind,))
    starts = [f["start_s"] for f in summary["faults_injected"] if f["kind"] == spec.kind]
    start = min(starts) if starts else None
    match = next((d for d in summary.get("detections", [])
                  if start is not None and d["t"] >= start - 1e-9 and d["fault_kind"] in labels), None)
    return start, match


def _breach_times(spec: RunSpec, summary: dict[str, Any], table: Any,
                  frames: list[tuple[float, str, dict[str, Any]]]) -> tuple[float | None, float | None]:
    start, match = first_match(spec, summary)
    if table is None or start is None or match is None:
        return None, None
    breach = importlib.import_module("fdir.breach")
    monitor = match["monitor"]
    channels = breach.channels_of(table, monitor)
    if not channels or all(c.startswith("fsw.") for c in channels):
        return None, None
    upto = [f for f in frames if f[0] <= match["t"] + 1e-9]
    return (breach.breach_time(table, monitor, upto, after_s=start),
            breach.breach_time(table, monitor, upto, after_s=start, raw=True))


def run_one(spec: RunSpec) -> dict[str, Any]:
    """One campaign run in this process (called in worker processes or Dask workers)."""
    scenario = importlib.import_module("hil_sim.scenario")
    prepared = scenario.prepare_run(spec.scenario_file, spec.seed)
    dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
    control_hz, frame_hz = _rates(dep)
    table = _fdir_table(dep)
    out = Path(spec.out_dir)
    system = System(dep, seed=prepared.seed, out_dir=out, label=prepared.name)
    watched = frozenset(c.split(".", 1)[0] for c in table.channels()) if table is not None else frozenset()
    tap = TelemetryTap(watched)
    system.bus.tap(tap.record)
    started = time.perf_counter()
    try:
        system.run(spec.duration_s if spec.duration_s is not None else prepared.time_limit_s)
    finally:
        system.close()
    summary = system.summary()
    write_summary(summary, out)
    breach_s, raw_breach_s = _breach_times(spec, summary, table, tap.frames)
    return judge(spec, summary, time.perf_counter() - started,
                 RunTiming(control_hz, frame_hz, breach_s, raw_breach_s))


def _in_units(seconds: float | None, rate_hz: float | None) -> float | None:
    return round(seconds * rate_hz, 2) if seconds is not None and rate_hz else None


def latency_verdict(spec: RunSpec, latency_frames: float | None, breach_cycles: float | None) -> bool | None:
    """Whether the run met its latency target (None when it has none; not detected or not measured fails)."""
    if not spec.latency_target:
        return None
    ok = True
    for unit, limit in spec.latency_target:
        value = latency_frames if unit == "frames" else breach_cycles
        ok = ok and value is not None and value <= limit + 1e-6
    return ok


def judge(spec: RunSpec, summary: dict[str, Any], wall_s: float, timing: RunTiming | None = None) -> dict[str, Any]:
    timing = timing or RunTiming()
    start, match = first_match(spec, summary)
    detected = match is not None
    latency = round(match["t"] - start, 6) if match is not None and start is not None else None
    detect_t = match["t"] if match is not None else None
    breach = round(detect_t - timing.breach_s, 6) if detect_t is not None and timing.breach_s is not None else None
    raw = (round(detect_t - timing.raw_breach_s, 6)
           if detect_t is not None and timing.raw_breach_s is not None else None)
    latency_frames = _in_units(latency, timing.frame_hz)
    breach_cycles = _in_units(breach, timing.control_hz)
    response = match["response"] if match is not None else None
    verdict = run_verdict(summary)
    responses_seen = sorted({d["response"] for d in summary.get("detections", [])})
    nominal = spec.kind == "nominal"
    return {
        "kind": spec.kind, "seed": spec.seed, "out": spec.out_dir,
        "detected": detected if not nominal else None,
        "monitor": match["monitor"] if match is not None else None,
        "latency_s": latency,
        "latency_frames": latency_frames,
        "latency_cycles": _in_units(latency, timing.control_hz),
        "breach_latency_cycles": breach_cycles,
        "raw_breach_latency_cycles": _in_units(raw, timing.control_hz),
        "latency_target": dict(spec.latency_target),
        "latency_ok": None if nominal else latency_verdict(spec, latency_frames, breach_cycles),
        "response": response,
        "response_ok": (response in spec.expect) if not nominal else None,
        "fdir_triggers": len(summary.get("detections", [])),
        "responses_seen": responses_seen,
        "goal_reached": summary["goal_reached"], "outcome": summary.get("outcome", ""),
        "collisions": summary["collisions"],
        "telemetry_lost": summary["messages_published"] - summary["messages_logged"] - summary["messages_excluded"],
        "run_passed": verdict.passed, "run_reasons": list(verdict.reasons),
        "position_error_pct": summary.get("position_error_pct"),
        "distance_m": summary.get("distance_m"),
        "wall_s": round(wall_s, 2), "sim_time_s": summary["sim_time_s"],
    }


def _run_local(specs: list[RunSpec], workers: int, tick: Callable[[dict[str, Any]], None]) -> list[dict[str, Any]]:
    """Runs in worker processes started fresh ("spawn"): forking a process whose OpenMP, numba or zenoh
    threads are running can leave the child hung or the pool broken."""
    results = []
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_one, s) for s in specs]
        for fut in as_completed(futures):
            results.append(fut.result())
            tick(results[-1])
    return results


def _run_dask(specs: list[RunSpec], address: str, tick: Callable[[dict[str, Any]], None]) -> list[dict[str, Any]]:
    from distributed import Client
    from distributed import as_completed as dask_completed

    results = []
    with Client(address) as client:
        futures = client.map(run_one, specs, pure=False)
        for fut in dask_completed(futures):
            results.append(fut.result())
            tick(results[-1])
    return results


def _median_max(values: list[float | None]) -> tuple[float | None, float | None]:
    known = [v for v in values if v is not None]
    return (statistics.median(known), max(known)) if known else (None, None)


def aggregate(results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_kind.setdefault(r["kind"], []).append(r)
    rows = []
    for kind, rs in sorted(by_kind.items()):
        nominal = kind == "nominal"
        lat_med, lat_max = _median_max([r["latency_s"] for r in rs])
        target = rs[0].get("latency_target") or {}
        unit = next(iter(target), None)
        key = "latency_frames" if unit == "frames" else "breach_latency_cycles"
        unit_med, unit_max = _median_max([r.get(key) for r in rs]) if unit else (None, None)
        cyc_med, cyc_max = _median_max([r.get("latency_cycles") for r in rs])
        verdicts = [r.get("latency_ok") for r in rs]
        rows.append({
            "kind": kind, "runs": len(rs),
            "detection_rate": None if nominal else sum(1 for r in rs if r["detected"]) / len(rs),
            "latency_median_s": lat_med,
            "latency_max_s": lat_max,
            "latency_cycles_median": cyc_med,
            "latency_cycles_max": cyc_max,
            "latency_target": target,
            "latency_target_median": unit_med,
            "latency_target_max": unit_max,
            "latency_ok_rate": (sum(1 for v in verdicts if v) / len(rs)) if unit and not nominal else None,
            "monitors": sorted({r["monitor"] for r in rs if r.get("monitor")}),
            "responses": sorted({r["response"] for r in rs if r["response"]}),
            "response_ok_rate": None if nominal else sum(1 for r in rs if r["response_ok"]) / len(rs),
            "fdir_triggers": sum(r["fdir_triggers"] for r in rs),
            "goal_reached": sum(1 for r in rs if r["goal_reached"]),
            "collisions": sum(r["collisions"] for r in rs),
            "telemetry_lost": sum(r["telemetry_lost"] for r in rs),
        })
    return rows


def _pair(median: float | None, maximum: float | None, digits: int = 2) -> str:
    if median is None or maximum is None:
        return "-"
    return f"{median:.{digits}f} / {maximum:.{digits}f}"


def _target_text(target: dict[str, float]) -> str:
    return ", ".join(f"<= {limit:g} {LATENCY_UNITS[unit]}" for unit, limit in target.items()) or "-"


def print_table(rows: list[dict[str, Any]], console: Console) -> None:
    table = Table(title="Fault-injection campaign")
    for col in ("fault kind", "runs", "detected", "latency s med/max", "cycles med/max", "target",
                "in target med/max", "latency ok", "response", "response ok", "goal reached", "collisions",
                "telemetry lost"):
        table.add_column(col)
    for r in rows:
        nominal = r["kind"] == "nominal"
        ok_rate = r.get("latency_ok_rate")
        table.add_row(r["kind"], str(r["runs"]),
                      f"FDIR triggers: {r['fdir_triggers']}" if nominal else f"{100 * r['detection_rate']:.0f}%",
                      _pair(r["latency_median_s"], r["latency_max_s"]),
                      _pair(r.get("latency_cycles_median"), r.get("latency_cycles_max"), 1),
                      _target_text(r.get("latency_target") or {}),
                      _pair(r.get("latency_target_median"), r.get("latency_target_max")),
                      "-" if ok_rate is None else f"{100 * ok_rate:.0f}%",
                      ", ".join(r["responses"]) or "-",
                      "-" if nominal else f"{100 * r['response_ok_rate']:.0f}%",
                      f"{r['goal_reached']}/{r['runs']}", str(r["collisions"]), str(r["telemetry_lost"]))
    console.print(table)


def campaign_ok(rows: list[dict[str, Any]]) -> bool:
    """Every fault detected and answered right, within its latency target; no FDIR trigger when nominal."""
    faults_ok = all(r["detection_rate"] == 1.0 and r["response_ok_rate"] == 1.0
                    and r.get("latency_ok_rate") in (None, 1.0) for r in rows if r["kind"] != "nominal")
    nominal_ok = all(r["fdir_triggers"] == 0 for r in rows if r["kind"] == "nominal")
    return faults_ok and nominal_ok


def _latency_target(where: str, fault: dict[str, Any] | None) -> tuple[tuple[str, float], ...]:
    if fault is None or "latency" not in fault:
        return ()
    _check_latency(where, fault["latency"])
    return tuple((unit, float(limit)) for unit, limit in fault["latency"].items())


def check_options(args: argparse.Namespace) -> None:
    """The numeric options, before anything is read or written."""
    check_at_least("--seeds", args.seeds, 1)
    check_at_least("--workers", args.workers, 1)
    check_at_least("--nominal", args.nominal, 0)
    check_duration("--duration", args.duration)


def main(args: argparse.Namespace) -> int:
    check_options(args)
    scenario = importlib.import_module("hil_sim.scenario")
    base = scenario.resolve(args.scenario)
    matrix = load_matrix(args.matrix)
    kinds = list(matrix.faults) if args.faults == "all" else [k.strip() for k in args.faults.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in matrix.faults]
    if unknown:
        raise UsageError(f"--faults: unknown fault kinds {', '.join(unknown)} (known: {', '.join(matrix.faults)})")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    deployment = deployment_variant(scenario.load(base).deployment_path, matrix, out)
    try:
        deployment_mod.load(deployment)
    except ValueError as exc:
        raise UsageError(f"campaign deployment {deployment}: {exc}") from exc
    specs = []
    for kind in kinds + (["nominal"] if args.nominal else []):
        fault = matrix.faults.get(kind) if kind != "nominal" else None
        variant = scenario_variant(base, kind, fault, out, deployment)
        n = args.nominal if kind == "nominal" else args.seeds
        for seed in range(1, n + 1):
            specs.append(RunSpec(kind, seed, str(variant), str(out / "runs" / f"{kind}-{seed}"), args.duration,
                                 tuple(fault.get("expect", [])) if fault else (),
                                 tuple(fault.get("detect_as", [])) if fault else (),
                                 _latency_target(f"faults.{kind}", fault)))
    console = Console()
    with Progress(console=console, disable=args.no_progress) as progress:
        task = progress.add_task(f"campaign ({len(specs)} runs)", total=len(specs))

        def tick(result: dict[str, Any]) -> None:
            progress.advance(task)

        results = (_run_dask(specs, args.dask, tick) if args.dask else _run_local(specs, args.workers, tick))
    results.sort(key=lambda r: (r["kind"], r["seed"]))
    rows = aggregate(results)
    (out / "campaign.json").write_text(json.dumps({"scenario": str(base), "deployment": str(deployment),
                                                   "seeds": args.seeds, "rows": rows, "runs": results},
                                                  indent=2, default=str) + "\n")
    print_table(rows, console if console.is_terminal else Console(width=200))
    console.print(f"campaign: {out / 'campaign.json'}")
    return EXIT_OK if campaign_ok(rows) else EXIT_FAILED

