"""`fsw campaign`: the fault-injection matrix (fault kinds x seeds) run in parallel processes or on a
Dask cluster, each run a full scenario through the same code as `fsw run`; one table at the end.

Each run injects one fault into a copy of the base scenario (its own faults removed) and is judged on
its summary: was the fault detected (a `/fdir/detections` entry of the same kind after it started), how
fast, which response won, did the mission succeed, collisions, telemetry lost (published - logged).
Nominal runs (no fault) check that FDIR does not trigger.
"""

from __future__ import annotations

import argparse
import importlib
import json
import statistics
import time
import tomllib
from collections.abc import Callable, Iterable
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import tomli_w
from rich.console import Console
from rich.progress import Progress
from rich.table import Table

from fsw import deployment as deployment_mod
from fsw.cli import EXIT_FAILED, EXIT_OK, UsageError
from fsw.runtime import System, write_summary

# One representative fault per kind: when, where, how strong, which FDIR responses answer it right, and
# (`detect_as`) which FDIR fault labels count as detecting it: FDIR isolates a symptom (a crashed
# component is a `component_failure`, a hung one a `rate_group_overrun`, lost CAN frames a silent bus).
DEFAULT_MATRIX: dict[str, dict[str, Any]] = {
    "stereo_camera_failure": {"target": "right", "start_s": 20.0, "params": {"mode": "no_frames"},
                              "expect": ["degrade"]},
    "frozen_camera": {"target": "left", "start_s": 20.0, "expect": ["degrade"]},
    "image_noise": {"target": "left", "start_s": 20.0, "end_s": 40.0, "params": {"sigma_dn": 40.0},
                    "expect": ["warn", "degrade"]},
    "dust": {"target": "both", "start_s": 20.0, "end_s": 40.0, "params": {"opacity": 0.8},
             "expect": ["warn", "degrade", "hold", "stop"]},
    "imu_bias_step": {"start_s": 20.0, "params": {"gyro_rad_s": [0.0, 0.0, 0.05]}, "expect": ["warn", "stop"]},
    "imu_dropout": {"start_s": 20.0, "end_s": 30.0, "expect": ["hold", "stop"]},
    "stuck_encoder": {"target": "FL", "start_s": 20.0, "expect": ["warn", "degrade"]},
    "motor_stall": {"target": "ML", "start_s": 20.0, "expect": ["stop", "hold"]},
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
    "excessive_tilt": {"start_s": 20.0, "params": {"roll_deg": 35.0, "ramp_s": 2.0}, "expect": ["stop", "safe_mode"]},
    "obstacle_in_path": {"start_s": 20.0, "params": {"distance_m": 2.5}, "expect": ["stop", "hold"]},
}


@dataclass(frozen=True)
class RunSpec:
    kind: str
    seed: int
    scenario_file: str
    out_dir: str
    duration_s: float | None
    expect: tuple[str, ...]
    detect_as: tuple[str, ...] = ()


def load_matrix(path: str | None) -> dict[str, dict[str, Any]]:
    if path is None:
        return DEFAULT_MATRIX
    try:
        data = tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise UsageError(f"--matrix {path}: {exc}") from exc
    faults = data.get("faults")
    if not isinstance(faults, dict):
        raise UsageError(f"--matrix {path}: needs [faults.<kind>] tables")
    return faults


def scenario_variant(base: Path, kind: str, fault: dict[str, Any] | None, out: Path) -> Path:
    """A copy of the base scenario with exactly one fault (or none, for nominal runs)."""
    data = tomllib.loads(base.read_text())
    data.pop("faults", None)
    if fault is not None:
        entry = {k: v for k, v in fault.items() if k not in ("expect", "detect_as")}
        entry["kind"] = kind
        entry.setdefault("id", f"campaign-{kind}")
        data["faults"] = [entry]
    data.setdefault("scenario", {})["name"] = f"{data.get('scenario', {}).get('name', base.stem)}+{kind}"
    deployment = data["scenario"].get("deployment")
    if deployment and not Path(deployment).is_absolute() and not deployment.endswith(".toml"):
        data["scenario"]["deployment"] = deployment
    path = out / f"scenario-{kind}.toml"
    path.write_text(tomli_w.dumps(data))
    return path


def run_one(spec: RunSpec) -> dict[str, Any]:
    """One campaign run in this process (called in worker processes or Dask workers)."""
    scenario = importlib.import_module("hil_sim.scenario")
    prepared = scenario.prepare_run(spec.scenario_file, spec.seed)
    dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
    out = Path(spec.out_dir)
    system = System(dep, seed=prepared.seed, out_dir=out, label=prepared.name)
    started = time.perf_counter()
    try:
        summary = system.run(spec.duration_s if spec.duration_s is not None else prepared.time_limit_s)
    finally:
        system.close()
    write_summary(summary, out)
    return judge(spec, summary, time.perf_counter() - started)


def judge(spec: RunSpec, summary: dict[str, Any], wall_s: float) -> dict[str, Any]:
    labels = set(spec.detect_as or (spec.kind,))
    starts = [f["start_s"] for f in summary["faults_injected"] if f["kind"] == spec.kind]
    start = min(starts) if starts else None
    matching = [d for d in summary.get("detections", [])
                if start is not None and d["t"] >= start - 1e-9 and d["fault_kind"] in labels]
    detected = bool(matching)
    latency = round(matching[0]["t"] - start, 6) if detected and start is not None else None
    response = matching[0]["response"] if detected else None
    responses_seen = sorted({d["response"] for d in summary.get("detections", [])})
    nominal = spec.kind == "nominal"
    return {
        "kind": spec.kind, "seed": spec.seed, "out": spec.out_dir,
        "detected": detected if not nominal else None,
        "latency_s": latency,
        "response": response,
        "response_ok": (response in spec.expect) if not nominal else None,
        "fdir_triggers": len(summary.get("detections", [])),
        "responses_seen": responses_seen,
        "goal_reached": summary["goal_reached"], "outcome": summary.get("outcome", ""),
        "collisions": summary["collisions"],
        "telemetry_lost": summary["messages_published"] - summary["messages_logged"] - summary["messages_excluded"],
        "position_error_pct": summary.get("position_error_pct"),
        "distance_m": summary.get("distance_m"),
        "wall_s": round(wall_s, 2), "sim_time_s": summary["sim_time_s"],
    }


def _run_local(specs: list[RunSpec], workers: int, tick: Callable[[dict[str, Any]], None]) -> list[dict[str, Any]]:
    results = []
    with ProcessPoolExecutor(max_workers=workers) as pool:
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


def aggregate(results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_kind.setdefault(r["kind"], []).append(r)
    rows = []
    for kind, rs in sorted(by_kind.items()):
        lat = [r["latency_s"] for r in rs if r["latency_s"] is not None]
        nominal = kind == "nominal"
        rows.append({
            "kind": kind, "runs": len(rs),
            "detection_rate": None if nominal else sum(1 for r in rs if r["detected"]) / len(rs),
            "latency_median_s": statistics.median(lat) if lat else None,
            "latency_max_s": max(lat) if lat else None,
            "responses": sorted({r["response"] for r in rs if r["response"]}),
            "response_ok_rate": None if nominal else sum(1 for r in rs if r["response_ok"]) / len(rs),
            "fdir_triggers": sum(r["fdir_triggers"] for r in rs),
            "goal_reached": sum(1 for r in rs if r["goal_reached"]),
            "collisions": sum(r["collisions"] for r in rs),
            "telemetry_lost": sum(r["telemetry_lost"] for r in rs),
        })
    return rows


def print_table(rows: list[dict[str, Any]], console: Console) -> None:
    table = Table(title="Fault-injection campaign")
    for col in ("fault kind", "runs", "detected", "latency median/max (s)", "response", "response ok",
                "goal reached", "collisions", "telemetry lost"):
        table.add_column(col)
    for r in rows:
        nominal = r["kind"] == "nominal"
        lat = (f"{r['latency_median_s']:.2f} / {r['latency_max_s']:.2f}" if r["latency_median_s"] is not None else "-")
        table.add_row(r["kind"], str(r["runs"]),
                      f"FDIR triggers: {r['fdir_triggers']}" if nominal else f"{100 * r['detection_rate']:.0f}%",
                      lat, ", ".join(r["responses"]) or "-",
                      "-" if nominal else f"{100 * r['response_ok_rate']:.0f}%",
                      f"{r['goal_reached']}/{r['runs']}", str(r["collisions"]), str(r["telemetry_lost"]))
    console.print(table)


def main(args: argparse.Namespace) -> int:
    scenario = importlib.import_module("hil_sim.scenario")
    base = scenario.resolve(args.scenario)
    matrix = load_matrix(args.matrix)
    kinds = list(matrix) if args.faults == "all" else [k.strip() for k in args.faults.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in matrix]
    if unknown:
        raise UsageError(f"--faults: unknown fault kinds {', '.join(unknown)} (known: {', '.join(matrix)})")
    if args.seeds < 1:
        raise UsageError("--seeds must be >= 1")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    specs = []
    for kind in kinds + (["nominal"] if args.nominal else []):
        fault = matrix.get(kind) if kind != "nominal" else None
        variant = scenario_variant(base, kind, fault, out)
        n = args.nominal if kind == "nominal" else args.seeds
        for seed in range(1, n + 1):
            specs.append(RunSpec(kind, seed, str(variant), str(out / "runs" / f"{kind}-{seed}"), args.duration,
                                 tuple(fault.get("expect", [])) if fault else (),
                                 tuple(fault.get("detect_as", [])) if fault else ()))
    console = Console()
    with Progress(console=console, disable=args.no_progress) as progress:
        task = progress.add_task(f"campaign ({len(specs)} runs)", total=len(specs))

        def tick(result: dict[str, Any]) -> None:
            progress.advance(task)

        results = (_run_dask(specs, args.dask, tick) if args.dask else _run_local(specs, args.workers, tick))
    results.sort(key=lambda r: (r["kind"], r["seed"]))
    rows = aggregate(results)
    (out / "campaign.json").write_text(json.dumps({"scenario": str(base), "seeds": args.seeds, "rows": rows,
                                                   "runs": results}, indent=2, default=str) + "\n")
    print_table(rows, console)
    console.print(f"campaign: {out / 'campaign.json'}")
    faults_ok = all(r["detection_rate"] == 1.0 and r["response_ok_rate"] == 1.0 for r in rows if r["kind"] != "nominal")
    nominal_ok = all(r["fdir_triggers"] == 0 for r in rows if r["kind"] == "nominal")
    return EXIT_OK if faults_ok and nominal_ok else EXIT_FAILED
