"""`fsw campaign`: the fault-injection matrix (fault kinds x seeds, or pairs of faults x seeds) run in
parallel processes or on a Dask cluster, each run a full scenario through the same code as `fsw run`;
one table at the end.

Each run injects one fault (or, with `--pairs N`, two faults with staggered starts) into a copy of the
base scenario (its own faults removed) and is judged on its summary: was the fault detected (a
`/fdir/detections` entry of the same kind after it started), how fast, which response won, did the
mission succeed, collisions, telemetry lost (published - logged), and the run's own verdict
(`run_passed`, `run_reasons`: fsw.verdict, as `fsw run` exits). A run that fails its checks is a result
of the campaign, not an error of it. Nominal runs (no fault) check that FDIR does not trigger. A pair is
answered when either fault was detected, or tolerated: the goal reached within 2 % of the distance;
its record keeps each fault's detection, latency (seconds, frames, cycles from that fault's start) and
response, and the stops (latency targets and the breach replay are judged for single faults only).

Workers get contents, not paths (`RunBundle`): the scenario variant, the merged deployment (its
`extends` resolved, the campaign's additions in) and the files its parameters name (FDIR tables and
any other file), as bytes, plus the digest of the CAN DBC the client's package ships. A worker builds
the run in a temporary directory of its own and sends back its judged record and summary.json (and,
with `--keep-recordings`, telemetry.mcap) as bytes, or writes them under `--results-url` (fsspec), so a
cluster needs no shared filesystem.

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
(entries it already has are left as they are). A fault table may set `kind` to inject another
strength of a scenario fault kind under its own name (`[faults.imu_bias_small]` with
`kind = "imu_bias_step"`; its fault id is `campaign-<name>`). A `[pairs]` table sets how `--pairs N`
draws:

```toml
[pairs]
seed = 0                    # the draw is a function of this seed and the fault kinds alone
stagger_s = [2.0, 6.0]      # the second fault starts this long after the first (a number, or a range)
list = [["imu_bias_step", "stereo_camera_failure"], ["can_loss", "frozen_camera"]]   # taken first
```

A campaign runs a deployment marked for testing (`scheduler.test_deployment`): the scenario's own when
it is one, else its `<name>_test.toml` variant beside it (`sil` -> `sil_test`).
"""

from __future__ import annotations

import argparse
import hashlib
import importlib
import importlib.resources
import json
import multiprocessing
import statistics
import tempfile
import time
import tomllib
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field, replace
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np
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
TOLERATED_ERROR_PCT = 2.0
"""A fault pair is tolerated when the goal is reached with a final error at most this % of the distance."""
DEFAULT_STAGGER_S = (2.0, 6.0)
PAIR_SEPARATOR = "+"


@dataclass(frozen=True)
class PairPlan:
    """How `--pairs N` draws: the listed pairs first (in order), then distinct pairs drawn with `seed`;
    the second fault of each starts `stagger_s` (a range, drawn) after the first."""

    listed: tuple[tuple[str, str], ...] = ()
    seed: int = 0
    stagger_s: tuple[float, float] = DEFAULT_STAGGER_S


@dataclass(frozen=True)
class Matrix:
    """The faults to inject, what the campaign adds to the scenario's deployment, and how pairs are drawn."""

    faults: dict[str, dict[str, Any]]
    components: tuple[dict[str, Any], ...] = ()
    connections: tuple[dict[str, Any], ...] = ()
    pairs: PairPlan = PairPlan()


@dataclass(frozen=True)
class FaultPair:
    """Two different fault kinds: `first` at its matrix start, `second` `stagger_s` later."""

    first: str
    second: str
    stagger_s: float

    @property
    def kind(self) -> str:
        return f"{self.first}{PAIR_SEPARATOR}{self.second}"


@dataclass(frozen=True)
class FaultCheck:
    """What answers one injected fault right: its matrix name, the responses, the labels, the latency
    target, and the scenario fault it is (`fault_kind`, `fault_id`; by default the name and
    `campaign-<name>`)."""

    kind: str
    expect: tuple[str, ...] = ()
    detect_as: tuple[str, ...] = ()
    latency_target: tuple[tuple[str, float], ...] = ()
    fault_kind: str = ""
    fault_id: str = ""


@dataclass(frozen=True)
class RunBundle:
    """Everything a worker needs to build a run, as contents (no path of the client's machine): the
    scenario variant, the merged deployment, the files its parameters name (`files`: bundle name ->
    bytes, `file_params`: (component, parameter, bundle name)) and the client's DBC digest."""

    scenario_toml: bytes
    deployment_toml: bytes
    files: tuple[tuple[str, bytes], ...] = ()
    file_params: tuple[tuple[str, str, str], ...] = ()
    dbc_sha256: str = ""


@dataclass(frozen=True)
class RunSpec:
    """One campaign run: its kind (a fault kind, `nominal`, or `a+b` for a pair), seed, contents and the
    checks of its faults (one, two for a pair, none when nominal)."""

    kind: str
    seed: int
    bundle: RunBundle
    duration_s: float | None
    checks: tuple[FaultCheck, ...] = ()
    keep_recording: bool = False
    results_url: str | None = None

    @property
    def name(self) -> str:
        return f"{self.kind}-{self.seed}"


@dataclass(frozen=True)
class RunOutcome:
    """What a worker sends back: the judged record, and summary.json / telemetry.mcap as bytes (None when
    written to the results URL, or the recording not kept)."""

    name: str
    record: dict[str, Any]
    summary_json: bytes | None = None
    recording: bytes | None = None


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


def _is_number(value: Any) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool) and bool(np.isfinite(value))


def _stagger(where: str, value: Any) -> tuple[float, float]:
    if _is_number(value) and value >= 0:
        return float(value), float(value)
    if (isinstance(value, list) and len(value) == 2 and all(_is_number(v) for v in value)
            and 0 <= value[0] <= value[1]):
        return float(value[0]), float(value[1])
    raise UsageError(f"{where}.stagger_s: a number >= 0 or a range [low, high] with 0 <= low <= high, got {value!r}")


def load_pair_plan(where: str, table: Any, faults: dict[str, dict[str, Any]]) -> PairPlan:
    """A matrix's `[pairs]` table (`where` names it in errors); every listed kind must be in `faults`."""
    if not isinstance(table, dict):
        raise UsageError(f"{where}: must be a table ([pairs])")
    unknown = sorted(set(table) - {"seed", "stagger_s", "list"})
    if unknown:
        raise UsageError(f"{where}: unknown keys {', '.join(unknown)} (known: seed, stagger_s, list)")
    seed = table.get("seed", 0)
    if not isinstance(seed, int) or isinstance(seed, bool) or seed < 0:
        raise UsageError(f"{where}.seed: an integer >= 0, got {seed!r}")
    listed = table.get("list", [])
    if not isinstance(listed, list):
        raise UsageError(f"{where}.list: an array of [first, second] fault kinds, got {listed!r}")
    pairs: list[tuple[str, str]] = []
    for i, entry in enumerate(listed):
        if not (isinstance(entry, list) and len(entry) == 2 and all(isinstance(k, str) for k in entry)):
            raise UsageError(f"{where}.list[{i}]: a [first, second] pair of fault kinds, got {entry!r}")
        first, second = entry
        if first == second:
            raise UsageError(f"{where}.list[{i}]: a pair of two different faults, got {first!r} twice")
        missing = [k for k in entry if k not in faults]
        if missing:
            raise UsageError(f"{where}.list[{i}]: unknown fault kinds {', '.join(missing)} "
                             f"(known: {', '.join(faults)})")
        if frozenset(entry) in {frozenset(p) for p in pairs}:
            raise UsageError(f"{where}.list[{i}]: the pair {first!r}, {second!r} is listed twice")
        pairs.append((first, second))
    return PairPlan(tuple(pairs), seed, _stagger(where, table.get("stagger_s", list(DEFAULT_STAGGER_S))))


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
        if PAIR_SEPARATOR in kind:
            raise UsageError(f"--matrix {path}: faults.{kind}: a fault kind has no {PAIR_SEPARATOR!r} (it names pairs)")
        if "latency" in fault:
            _check_latency(f"--matrix {path}: faults.{kind}", fault["latency"])
    deployment = data.get("deployment", {})
    if not isinstance(deployment, dict):
        raise UsageError(f"--matrix {path}: deployment must be a table")
    pairs = load_pair_plan(f"--matrix {path}: pairs", data.get("pairs", {}), faults)
    return Matrix(faults, _entries(path, deployment, "components", ("name", "type")),
                  _entries(path, deployment, "connections", ("from", "to")), pairs)


def draw_pairs(kinds: Sequence[str], n: int, plan: PairPlan = PairPlan()) -> list[FaultPair]:
    """`n` pairs of two different kinds of `kinds`: the plan's listed pairs first, then distinct pairs
    (unordered: never both a+b and b+a) in an order, with a first fault and a stagger, drawn from
    `plan.seed` alone, so that the same seed and kinds give the same pairs everywhere."""
    rng = np.random.default_rng(plan.seed)
    low, high = plan.stagger_s
    listed = [p for p in plan.listed if p[0] in kinds and p[1] in kinds]
    taken = {frozenset(p) for p in listed}
    rest = [c for c in combinations(sorted(set(kinds)), 2) if frozenset(c) not in taken]
    if n > len(listed) + len(rest):
        raise UsageError(f"--pairs: {n} pairs asked, but {len(set(kinds))} fault kinds make only "
                         f"{len(listed) + len(rest)} different pairs")
    chosen = list(listed[:n])
    order = rng.permutation(len(rest))
    for index in order[: n - len(chosen)]:
        a, b = rest[int(index)]
        chosen.append((a, b) if rng.random() < 0.5 else (b, a))
    return [FaultPair(first, second, round(float(rng.uniform(low, high)), 2)) for first, second in chosen]


def testing_variant(path: Path) -> Path:
    """The deployment a campaign runs: `path` when it is marked for testing (`scheduler.test_deployment`),
    else its `<name>_test.toml` variant beside it (fault injection is refused outside a test deployment)."""
    table = deployment_mod.read_table(path)
    scheduler = table.get("scheduler", {})
    if isinstance(scheduler, dict) and scheduler.get("test_deployment") is True:
        return path
    variant = path.with_name(f"{path.stem}_test.toml")
    if variant.exists():
        return variant
    raise UsageError(f"campaign deployment {path}: not marked for testing (scheduler.test_deployment) and no "
                     f"{variant.name} beside it: campaigns inject faults, which only a test deployment allows")


def with_additions(table: dict[str, Any], matrix: Matrix) -> dict[str, Any]:
    """A deployment table with the matrix's components and connections added (those it already has are
    left out)."""
    if not matrix.components and not matrix.connections:
        return table
    data = dict(table)
    have = {c.get("name") for c in data.get("components", [])}
    data["components"] = [*data.get("components", []), *(c for c in matrix.components if c["name"] not in have)]
    wired = {(c.get("from"), c.get("to")) for c in data.get("connections", [])}
    data["connections"] = [*data.get("connections", []),
                           *(c for c in matrix.connections if (c["from"], c["to"]) not in wired)]
    data["description"] = f"{data.get('description', '')} (+ campaign additions)".strip()
    return data


def deployment_variant(deployment: Path, matrix: Matrix, out: Path) -> Path:
    """The merged deployment a campaign runs (`extends` resolved, the matrix's additions in), written to
    `out` as `deployment-<name>.toml`: the file the runs are built from, for the record."""
    path = out / f"deployment-{deployment.stem}.toml"
    path.write_text(tomli_w.dumps(with_additions(deployment_mod.read_table(deployment), matrix)))
    return path


def _fault_entry(name: str, fault: dict[str, Any]) -> dict[str, Any]:
    """The scenario fault of a matrix entry: its `kind` (by default its name), id `campaign-<name>`."""
    entry = {k: v for k, v in fault.items() if k not in JUDGING_KEYS}
    entry.setdefault("kind", name)
    entry.setdefault("id", f"campaign-{name}")
    return entry


def staggered(first: dict[str, Any], second: dict[str, Any], stagger_s: float) -> dict[str, Any]:
    """`second` moved to start `stagger_s` after `first` starts (an end moved with it: same length)."""
    start = float(first.get("start_s", 0.0)) + stagger_s
    moved = {**second, "start_s": round(start, 6)}
    if "end_s" in second:
        moved["end_s"] = round(float(second["end_s"]) + start - float(second.get("start_s", 0.0)), 6)
    return moved


def scenario_text(base: Path, name: str, faults: list[dict[str, Any]], deployment: Path | None = None) -> str:
    """The base scenario with exactly `faults` (kind-named entries; none for nominal runs), named
    `<base>+<name>`, on `deployment` (an absolute path) when given."""
    data = tomllib.loads(base.read_text())
    data.pop("faults", None)
    if faults:
        data["faults"] = faults
    data.setdefault("scenario", {})["name"] = f"{data.get('scenario', {}).get('name', base.stem)}+{name}"
    if deployment is not None:
        data["scenario"]["deployment"] = str(deployment.resolve())
    return tomli_w.dumps(data)


def scenario_variant(base: Path, kind: str, fault: dict[str, Any] | None, out: Path,
                     deployment: Path | None = None) -> Path:
    """A copy of the base scenario with exactly one fault (or none, for nominal runs), on `deployment`
    (an absolute path) when given, written to `out`."""
    path = out / f"scenario-{kind}.toml"
    path.write_text(scenario_text(base, kind, [_fault_entry(kind, fault)] if fault is not None else [], deployment))
    return path


def pair_variant(base: Path, pair: FaultPair, matrix: Matrix, out: Path, deployment: Path | None = None) -> Path:
    """A copy of the base scenario with the pair's two faults, the second staggered, written to `out`."""
    first = matrix.faults[pair.first]
    second = staggered(first, matrix.faults[pair.second], pair.stagger_s)
    path = out / f"scenario-{pair.kind}.toml"
    path.write_text(scenario_text(base, pair.kind, [_fault_entry(pair.first, first),
                                                    _fault_entry(pair.second, second)], deployment))
    return path


def dbc_digest() -> str:
    """SHA-256 of the CAN DBC this installation ships (a package resource, named by no parameter)."""
    frames = importlib.import_module("bus.can.frames")
    data = importlib.resources.files("bus.can").joinpath(frames.DBC_RESOURCE).read_bytes()
    return hashlib.sha256(data).hexdigest()


def _fdir_plan(dep: deployment_mod.Deployment) -> deployment_mod.ComponentPlan | None:
    manager = importlib.import_module("fdir.component").FdirManager
    return next((p for p in dep.plans if issubclass(p.cls, manager)), None)


def _named_file(value: str, where: Path | None) -> Path | None:
    """The file a string parameter names, read as its component would (from the working directory) or
    beside the deployment file; None when it names no file. Only a value that looks like a path (a
    folder or a suffix: `tables/x.toml`, `rover.dbc`) is looked up, so that a name (`rover0`, `left`)
    is never taken for a file that happens to have it."""
    if not value or "\0" in value or len(value) > 4096 or not ("/" in value or Path(value).suffix):
        return None
    for candidate in (Path(value), *((where / value,) if where is not None else ())):
        try:
            if candidate.is_file():
                return candidate.resolve()
        except OSError:
            continue
    return None


def referenced_files(dep: deployment_mod.Deployment, where: Path | None) -> list[tuple[str, str, Path]]:
    """(component, parameter, file) for every file a deployment's parameters name: FDIR tables (a
    shipped table's name too) and any string parameter that is a file's path. The `scenario` parameter
    is left out: the scenario travels as the run's own."""
    found: list[tuple[str, str, Path]] = []
    fdir = _fdir_plan(dep)
    for plan in dep.plans:
        for param in getattr(plan.params, "__struct_fields__", ()):
            value = getattr(plan.params, param)
            if param == "scenario" or not isinstance(value, str):
                continue
            path = _named_file(value, where)
            if path is None and plan is fdir and param == "table":
                path = Path(importlib.import_module("fdir.config").table_path(value)).resolve()
            if path is not None:
                found.append((plan.entry.name, param, path))
    return found


def make_bundle(scenario_toml: str, deployment_table: dict[str, Any], deployment_source: Path) -> RunBundle:
    """The contents of a run: the scenario text, the merged deployment (its own folder `deployment_source`
    for relative file parameters) and the files that deployment names, as bytes."""
    text = tomli_w.dumps(deployment_table)
    try:
        dep = deployment_mod.loads(text, source=str(deployment_source), path=deployment_source)
    except ValueError as exc:
        raise UsageError(f"campaign deployment {deployment_source}: {exc}") from exc
    files: dict[str, bytes] = {}
    params: list[tuple[str, str, str]] = []
    for component, param, path in referenced_files(dep, deployment_source.parent):
        name = f"files/{component}.{param}/{path.name}"
        try:
            files[name] = path.read_bytes()
        except OSError as exc:
            raise UsageError(f"campaign deployment: {component}.{param}: cannot read {path}: {exc.strerror}") from exc
        params.append((component, param, name))
    return RunBundle(scenario_toml.encode(), text.encode(), tuple(sorted(files.items())), tuple(params),
                     dbc_digest())


def materialise(bundle: RunBundle, folder: Path) -> Path:
    """Write a bundle into `folder` (the worker's own): its files, the deployment with its file
    parameters pointing at them, and the scenario on that deployment. Returns the scenario's path.
    Refuses a worker whose DBC differs from the client's."""
    if bundle.dbc_sha256 and bundle.dbc_sha256 != dbc_digest():
        raise RuntimeError("this worker's CAN DBC (bus/can/rover.dbc) differs from the campaign client's: "
                           "install the same version of the project on every worker")
    for name, data in bundle.files:
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)
    table = tomllib.loads(bundle.deployment_toml.decode())
    components = {c.get("name"): c for c in table.get("components", []) if isinstance(c, dict)}
    for component, param, name in bundle.file_params:
        entry = components[component]
        entry["params"] = {**entry.get("params", {}), param: str(folder / name)}
    deployment = folder / "deployment.toml"
    deployment.write_text(tomli_w.dumps(table))
    scenario_table = tomllib.loads(bundle.scenario_toml.decode())
    scenario_table.setdefault("scenario", {})["deployment"] = str(deployment)
    scenario = folder / "scenario.toml"
    scenario.write_text(tomli_w.dumps(scenario_table))
    return scenario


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


def first_match(check: FaultCheck, summary: dict[str, Any]) -> tuple[float | None, dict[str, Any] | None]:
    """(injection time, first detection of a matching label at or after it). The fault is found by its
    id when the check names one, else by kind."""
    kind = check.fault_kind or check.kind
    labels = set(check.detect_as or (kind,))
    injected = summary["faults_injected"]
    by_id = [f["start_s"] for f in injected if check.fault_id and f.get("id") == check.fault_id]
    starts = by_id or [f["start_s"] for f in injected if f["kind"] == kind]
    start = min(starts) if starts else None
    match = next((d for d in summary.get("detections", [])
                  if start is not None and d["t"] >= start - 1e-9 and d["fault_kind"] in labels), None)
    return start, match


def _breach_times(check: FaultCheck, summary: dict[str, Any], table: Any,
                  frames: list[tuple[float, str, dict[str, Any]]]) -> tuple[float | None, float | None]:
    start, match = first_match(check, summary)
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


def _write_url(url: str, name: str, files: dict[str, bytes]) -> None:
    """Write a run's files under `<url>/runs/<name>/` with fsspec (from the worker)."""
    import fsspec

    fs, root = fsspec.core.url_to_fs(url)
    folder = f"{root.rstrip('/')}/runs/{name}"
    fs.makedirs(folder, exist_ok=True)
    for file_name, data in files.items():
        fs.pipe_file(f"{folder}/{file_name}", data)


def run_one(spec: RunSpec) -> RunOutcome:
    """One campaign run in this process (called in worker processes or Dask workers): built from the
    spec's contents in a temporary directory of its own, which is gone when it returns."""
    scenario = importlib.import_module("hil_sim.scenario")
    with tempfile.TemporaryDirectory(prefix="fsw-campaign-") as tmp:
        folder = Path(tmp)
        prepared = scenario.prepare_run(materialise(spec.bundle, folder), spec.seed)
        dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
        control_hz, frame_hz = _rates(dep)
        table = _fdir_table(dep)
        out = folder / "run"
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
        wall_s = time.perf_counter() - started
        if len(spec.checks) == 2:
            record = judge_pair(spec, summary, wall_s, RunTiming(control_hz, frame_hz))
        else:
            check = spec.checks[0] if spec.checks else FaultCheck("nominal")
            breach_s, raw_breach_s = _breach_times(check, summary, table, tap.frames)
            record = judge(spec, summary, wall_s, RunTiming(control_hz, frame_hz, breach_s, raw_breach_s))
        files = {"summary.json": (out / "summary.json").read_bytes()}
        if spec.keep_recording and (out / "telemetry.mcap").exists():
            files["telemetry.mcap"] = (out / "telemetry.mcap").read_bytes()
    if spec.results_url is not None:
        _write_url(spec.results_url, spec.name, files)
        return RunOutcome(spec.name, record)
    return RunOutcome(spec.name, record, files["summary.json"], files.get("telemetry.mcap"))


def _in_units(seconds: float | None, rate_hz: float | None) -> float | None:
    return round(seconds * rate_hz, 2) if seconds is not None and rate_hz else None


def latency_verdict(check: FaultCheck, latency_frames: float | None, breach_cycles: float | None) -> bool | None:
    """Whether the run met its latency target (None when it has none; not detected or not measured fails)."""
    if not check.latency_target:
        return None
    ok = True
    for unit, limit in check.latency_target:
        value = latency_frames if unit == "frames" else breach_cycles
        ok = ok and value is not None and value <= limit + 1e-6
    return ok


def _outcome_fields(summary: dict[str, Any], wall_s: float) -> dict[str, Any]:
    verdict = run_verdict(summary)
    return {
        "goal_reached": summary["goal_reached"], "outcome": summary.get("outcome", ""),
        "collisions": summary["collisions"],
        "telemetry_lost": summary["messages_published"] - summary["messages_logged"] - summary["messages_excluded"],
        "run_passed": verdict.passed, "run_reasons": list(verdict.reasons),
        "position_error_pct": summary.get("position_error_pct"),
        "distance_m": summary.get("distance_m"),
        "wall_s": round(wall_s, 2), "sim_time_s": summary["sim_time_s"],
    }


def judge(spec: RunSpec, summary: dict[str, Any], wall_s: float, timing: RunTiming | None = None) -> dict[str, Any]:
    """The record of a single-fault (or nominal) run."""
    timing = timing or RunTiming()
    check = spec.checks[0] if spec.checks else FaultCheck(spec.kind)
    start, match = first_match(check, summary)
    detected = match is not None
    latency = round(match["t"] - start, 6) if match is not None and start is not None else None
    detect_t = match["t"] if match is not None else None
    breach = round(detect_t - timing.breach_s, 6) if detect_t is not None and timing.breach_s is not None else None
    raw = (round(detect_t - timing.raw_breach_s, 6)
           if detect_t is not None and timing.raw_breach_s is not None else None)
    latency_frames = _in_units(latency, timing.frame_hz)
    breach_cycles = _in_units(breach, timing.control_hz)
    response = match["response"] if match is not None else None
    responses_seen = sorted({d["response"] for d in summary.get("detections", [])})
    nominal = spec.kind == "nominal"
    return {
        "kind": spec.kind, "seed": spec.seed, "out": spec.name,
        "detected": detected if not nominal else None,
        "monitor": match["monitor"] if match is not None else None,
        "latency_s": latency,
        "latency_frames": latency_frames,
        "latency_cycles": _in_units(latency, timing.control_hz),
        "breach_latency_cycles": breach_cycles,
        "raw_breach_latency_cycles": _in_units(raw, timing.control_hz),
        "latency_target": dict(check.latency_target),
        "latency_ok": None if nominal else latency_verdict(check, latency_frames, breach_cycles),
        "response": response,
        "response_ok": (response in check.expect) if not nominal else None,
        "fdir_triggers": len(summary.get("detections", [])),
        "responses_seen": responses_seen,
        **_outcome_fields(summary, wall_s),
    }


def tolerated(summary: dict[str, Any]) -> bool:
    """The mission went on despite the faults: goal reached, final error within 2 % of the distance."""
    error = summary.get("position_error_pct")
    return bool(summary["goal_reached"]) and error is not None and error <= TOLERATED_ERROR_PCT


def judge_pair(spec: RunSpec, summary: dict[str, Any], wall_s: float,
               timing: RunTiming | None = None) -> dict[str, Any]:
    """The record of a fault-pair run: each fault's detection, and the pair's answer: the earliest
    detection of either (its response, and its latency from that fault's start), or tolerated."""
    timing = timing or RunTiming()
    faults: list[dict[str, Any]] = []
    for check in spec.checks:
        start, match = first_match(check, summary)
        faults.append({"kind": check.kind, "start_s": start, "detected": match is not None,
                       "detect_t": match["t"] if match is not None else None,
                       "monitor": match["monitor"] if match is not None else None,
                       "latency_s": round(match["t"] - start, 6) if match is not None and start is not None else None,
                       "response": match["response"] if match is not None else None,
                       "response_ok": match is not None and match["response"] in check.expect})
    detected = [f for f in faults if f["detected"]]
    first = min(detected, key=lambda f: (f["detect_t"], f["kind"])) if detected else None
    latency = first["latency_s"] if first is not None else None
    is_tolerated = tolerated(summary)
    return {
        "kind": spec.kind, "seed": spec.seed, "out": spec.name,
        "first": spec.checks[0].kind, "second": spec.checks[1].kind,
        "stagger_s": (round(faults[1]["start_s"] - faults[0]["start_s"], 6)
                      if faults[0]["start_s"] is not None and faults[1]["start_s"] is not None else None),
        "detected": first is not None, "detected_by": first["kind"] if first is not None else None,
        "monitor": first["monitor"] if first is not None else None,
        "latency_s": latency,
        "latency_frames": _in_units(latency, timing.frame_hz),
        "latency_cycles": _in_units(latency, timing.control_hz),
        "response": first["response"] if first is not None else None,
        "response_ok": first["response_ok"] if first is not None else None,
        "tolerated": is_tolerated,
        "answered": first is not None or is_tolerated,
        "faults": [{k: v for k, v in f.items() if k != "detect_t"} for f in faults],
        "stops": [{"t": stop.get("t"), "kind": stop.get("kind") or "", "source": stop.get("source") or ""}
                  for stop in summary.get("stops") or []],
        "fdir_triggers": len(summary.get("detections", [])),
        "responses_seen": sorted({d["response"] for d in summary.get("detections", [])}),
        **_outcome_fields(summary, wall_s),
    }


def collect(outcome: RunOutcome, out: Path, results_url: str | None = None) -> dict[str, Any]:
    """Client side: write what a worker sent back under `out/runs/<name>/` and return its record, its
    `out` naming where the run's files are."""
    record = dict(outcome.record)
    if results_url is not None:
        record["out"] = f"{results_url.rstrip('/')}/runs/{outcome.name}"
    else:
        folder = out / "runs" / outcome.name
        folder.mkdir(parents=True, exist_ok=True)
        if outcome.summary_json is not None:
            (folder / "summary.json").write_bytes(outcome.summary_json)
        if outcome.recording is not None:
            (folder / "telemetry.mcap").write_bytes(outcome.recording)
        record["out"] = str(folder)
    return record


Tick = Callable[[RunOutcome], None]


def _run_local(specs: list[RunSpec], workers: int, tick: Tick) -> None:
    """Runs in worker processes started fresh ("spawn"): forking a process whose OpenMP, numba or zenoh
    threads are running can leave the child hung or the pool broken."""
    with ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        futures = [pool.submit(run_one, s) for s in specs]
        for fut in as_completed(futures):
            tick(fut.result())


def _run_dask(specs: list[RunSpec], address: str, tick: Tick) -> None:
    from distributed import Client
    from distributed import as_completed as dask_completed

    with Client(address) as client:
        futures = client.map(run_one, specs, pure=False)
        for fut in dask_completed(futures):
            tick(fut.result())


def _median_max(values: list[float | None]) -> tuple[float | None, float | None]:
    known = [v for v in values if v is not None]
    return (statistics.median(known), max(known)) if known else (None, None)


def _by_kind(results: Iterable[dict[str, Any]]) -> list[tuple[str, list[dict[str, Any]]]]:
    by_kind: dict[str, list[dict[str, Any]]] = {}
    for r in results:
        by_kind.setdefault(r["kind"], []).append(r)
    return sorted(by_kind.items())


def aggregate(results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    rows = []
    for kind, rs in _by_kind(results):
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


def aggregate_pairs(results: Iterable[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per fault pair: how often it was detected (by either fault), tolerated, or either."""
    rows = []
    for kind, rs in _by_kind(results):
        lat_med, lat_max = _median_max([r["latency_s"] for r in rs])
        detected = [r for r in rs if r["detected"]]
        errors = [r["position_error_pct"] for r in rs if r["goal_reached"] and r.get("position_error_pct") is not None]
        rows.append({
            "kind": kind, "first": rs[0]["first"], "second": rs[0]["second"], "stagger_s": rs[0]["stagger_s"],
            "runs": len(rs),
            "detection_rate": len(detected) / len(rs),
            "both_detected_rate": sum(1 for r in rs if all(f["detected"] for f in r["faults"])) / len(rs),
            "tolerated_rate": sum(1 for r in rs if r["tolerated"]) / len(rs),
            "answered_rate": sum(1 for r in rs if r["answered"]) / len(rs),
            "detected_by": sorted({r["detected_by"] for r in detected}),
            "latency_median_s": lat_med,
            "latency_max_s": lat_max,
            "monitors": sorted({r["monitor"] for r in detected if r.get("monitor")}),
            "responses": sorted({r["response"] for r in detected if r["response"]}),
            "response_ok_rate": (sum(1 for r in detected if r["response_ok"]) / len(detected)) if detected else None,
            "goal_reached": sum(1 for r in rs if r["goal_reached"]),
            "max_error_pct": max(errors) if errors else None,
            "stops": sorted({stop["kind"] for r in rs for stop in r["stops"] if stop["kind"]}),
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


def _rate(value: float | None) -> str:
    return "-" if value is None else f"{100 * value:.0f}%"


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


def print_pair_table(rows: list[dict[str, Any]], console: Console) -> None:
    table = Table(title=f"Fault-pair campaign (answered: detected by either fault, or tolerated: goal reached "
                        f"within {TOLERATED_ERROR_PCT:g} % of distance)")
    for col in ("fault pair (second starts +s)", "runs", "detected", "both", "detected by", "latency s med/max",
                "response", "response ok", "stops", "tolerated", "answered", "goal reached", "error % at goal (max)",
                "collisions", "telemetry lost"):
        table.add_column(col)
    for r in rows:
        stagger = f" (+{r['stagger_s']:g})" if r["stagger_s"] is not None else ""
        table.add_row(f"{r['first']} + {r['second']}{stagger}", str(r["runs"]), _rate(r["detection_rate"]),
                      _rate(r["both_detected_rate"]), ", ".join(r["detected_by"]) or "-",
                      _pair(r["latency_median_s"], r["latency_max_s"]), ", ".join(r["responses"]) or "-",
                      _rate(r["response_ok_rate"]), ", ".join(r["stops"]) or "-", _rate(r["tolerated_rate"]),
                      _rate(r["answered_rate"]),
                      f"{r['goal_reached']}/{r['runs']}",
                      "-" if r["max_error_pct"] is None else f"{r['max_error_pct']:.2f}",
                      str(r["collisions"]), str(r["telemetry_lost"]))
    console.print(table)


def campaign_ok(rows: list[dict[str, Any]]) -> bool:
    """Every fault detected and answered right, within its latency target; no FDIR trigger when nominal."""
    faults_ok = all(r["detection_rate"] == 1.0 and r["response_ok_rate"] == 1.0
                    and r.get("latency_ok_rate") in (None, 1.0) for r in rows if r["kind"] != "nominal")
    nominal_ok = all(r["fdir_triggers"] == 0 for r in rows if r["kind"] == "nominal")
    return faults_ok and nominal_ok


def pairs_ok(rows: list[dict[str, Any]]) -> bool:
    """Every run of every pair detected (by either fault) or tolerated."""
    return all(r["answered_rate"] == 1.0 for r in rows)


def _latency_target(where: str, fault: dict[str, Any] | None) -> tuple[tuple[str, float], ...]:
    if fault is None or "latency" not in fault:
        return ()
    _check_latency(where, fault["latency"])
    return tuple((unit, float(limit)) for unit, limit in fault["latency"].items())


def fault_check(name: str, fault: dict[str, Any]) -> FaultCheck:
    """How a run judges the matrix entry `name` (see `_fault_entry` for the scenario fault it becomes)."""
    entry = _fault_entry(name, fault)
    return FaultCheck(name, tuple(fault.get("expect", [])), tuple(fault.get("detect_as", [])),
                      _latency_target(f"faults.{name}", fault), str(entry["kind"]), str(entry["id"]))


def check_options(args: argparse.Namespace) -> None:
    """The numeric options, before anything is read or written."""
    check_at_least("--seeds", args.seeds, 1)
    check_at_least("--workers", args.workers, 1)
    check_at_least("--nominal", args.nominal, 0)
    check_at_least("--pairs", getattr(args, "pairs", 0), 0)
    check_duration("--duration", args.duration)
    url = getattr(args, "results_url", None)
    if url is not None:
        try:
            import fsspec

            fsspec.core.url_to_fs(url)
        except ImportError as exc:
            raise UsageError("--results-url: needs fsspec (pip install fsspec)") from exc
        except ValueError as exc:
            raise UsageError(f"--results-url {url}: {exc}") from exc


@dataclass(frozen=True)
class CampaignPlan:
    """What a campaign runs, prepared on the client: the merged deployment it wrote, and the runs."""

    base: Path
    deployment: Path
    specs: list[RunSpec]
    pairs: list[FaultPair]


def plan_campaign(args: argparse.Namespace, out: Path) -> CampaignPlan:
    """Resolve the scenario, matrix and deployment, write the variants to `out` for the record, and make
    each run's spec with its contents bundled."""
    scenario = importlib.import_module("hil_sim.scenario")
    base = scenario.resolve(args.scenario)
    matrix = load_matrix(args.matrix)
    kinds = list(matrix.faults) if args.faults == "all" else [k.strip() for k in args.faults.split(",") if k.strip()]
    unknown = [k for k in kinds if k not in matrix.faults]
    if unknown:
        raise UsageError(f"--faults: unknown fault kinds {', '.join(unknown)} (known: {', '.join(matrix.faults)})")
    n_pairs = getattr(args, "pairs", 0)
    pairs = draw_pairs(kinds, n_pairs, matrix.pairs) if n_pairs else []
    source = testing_variant(scenario.load(base).deployment_path)
    out.mkdir(parents=True, exist_ok=True)
    deployment = deployment_variant(source, matrix, out)
    table = tomllib.loads(deployment.read_text())
    keep = bool(getattr(args, "keep_recordings", False))
    url = getattr(args, "results_url", None)
    runs: list[tuple[str, Path, tuple[FaultCheck, ...], int]] = []
    if pairs:
        for pair in pairs:
            pair_checks = (fault_check(pair.first, matrix.faults[pair.first]),
                           fault_check(pair.second, matrix.faults[pair.second]))
            runs.append((pair.kind, pair_variant(base, pair, matrix, out, deployment), pair_checks, args.seeds))
    else:
        for kind in kinds:
            fault = matrix.faults[kind]
            runs.append((kind, scenario_variant(base, kind, fault, out, deployment), (fault_check(kind, fault),),
                         args.seeds))
    if args.nominal:
        runs.append(("nominal", scenario_variant(base, "nominal", None, out, deployment), (), args.nominal))
    contents = make_bundle("", table, source)
    specs: list[RunSpec] = []
    for kind, variant, checks, n in runs:
        try:
            scenario.load(variant)
        except ValueError as exc:
            raise UsageError(f"campaign scenario {variant}: {exc}") from exc
        bundle = replace(contents, scenario_toml=variant.read_bytes())
        specs.extend(RunSpec(kind, seed, bundle, args.duration, checks, keep, url) for seed in range(1, n + 1))
    return CampaignPlan(base, deployment, specs, pairs)


def campaign_record(plan: CampaignPlan, args: argparse.Namespace, results: list[dict[str, Any]]) -> dict[str, Any]:
    """campaign.json: single-fault (and nominal) rows, pair rows when pairs ran, and every run's record."""
    singles = [r for r in results if r["kind"] == "nominal" or "first" not in r]
    paired = [r for r in results if "first" in r]
    record: dict[str, Any] = {"scenario": str(plan.base), "deployment": str(plan.deployment), "seeds": args.seeds,
                              "rows": aggregate(singles), "runs": results}
    if plan.pairs:
        record["pairs"] = [{"first": p.first, "second": p.second, "stagger_s": p.stagger_s} for p in plan.pairs]
        record["pair_rows"] = aggregate_pairs(paired)
    return record


def main(args: argparse.Namespace) -> int:
    check_options(args)
    out = Path(args.out)
    plan = plan_campaign(args, out)
    url = getattr(args, "results_url", None)
    console = Console()
    results: list[dict[str, Any]] = []
    with Progress(console=console, disable=args.no_progress) as progress:
        task = progress.add_task(f"campaign ({len(plan.specs)} runs)", total=len(plan.specs))

        def tick(outcome: RunOutcome) -> None:
            results.append(collect(outcome, out, url))
            progress.advance(task)

        if args.dask:
            _run_dask(plan.specs, args.dask, tick)
        else:
            _run_local(plan.specs, args.workers, tick)
    results.sort(key=lambda r: (r["kind"], r["seed"]))
    record = campaign_record(plan, args, results)
    text = json.dumps(record, indent=2, default=str) + "\n"
    (out / "campaign.json").write_text(text)
    if url is not None:
        import fsspec

        fs, root = fsspec.core.url_to_fs(url)
        fs.makedirs(root, exist_ok=True)
        fs.pipe_file(f"{root.rstrip('/')}/campaign.json", text.encode())
    if record["rows"]:
        print_table(record["rows"], console if console.is_terminal else Console(width=200))
    if plan.pairs:
        print_pair_table(record["pair_rows"], console if console.is_terminal else Console(width=280))
    console.print(f"campaign: {out / 'campaign.json'}")
    ok = campaign_ok(record["rows"]) and (pairs_ok(record["pair_rows"]) if plan.pairs else True)
    return EXIT_OK if ok else EXIT_FAILED
