"""Consistency of the rover localisation filter: NEES and NIS against their chi-square 95 % bounds.

Two parts, each beside the reference (today's pre-filterpy filter, `components.localisation.reference_ekf`)
measured in the same run on the same data:

1. Simulated drives (`components.localisation.simulate`, truth without rendering) over `--sim-seeds`
   seeds, with a VO scale bias of `--vo-bias` (stereo VO's few tenths of a percent): the flight filter
   (VO scale consider state), the same with that state off, and the reference.
2. Recorded hil_sim runs (`fsw run --scenario S --seed N --duration D --out DIR`, one directory per
   scenario and seed, named `S-N`, under `--runs`): the recorded /vehicle/imu, /vehicle/wheels,
   /vehicle/steering and /vo/motion are replayed, at their recorded times, into a Localiser with the flight
   filter and into one with the reference filter; 2-D position NEES from /nav/state (`position_cov_xy`)
   against /truth/pose, NIS of every gated VO and wheel update. The flight software's own recorded
   /nav/state is measured too (it is the reference's when the run was recorded before the switch-over).

Bounds: NIS is white in a consistent filter, so its time average over K updates of n dof lies in
[chi2(0.025, K n) / K, chi2(0.975, K n) / K]. NEES along one run is strongly correlated in time, so its
time average is judged across seeds: the mean of M runs' averages against [chi2(0.025, 2 M) / M,
chi2(0.975, 2 M) / M] (conservative: it treats each run's average as one chi-square(2) draw).

Run: ``.venv/bin/python bench/bench_filter_consistency.py --runs /tmp/h11/runs [--sim-seeds 10]``
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from scipy.stats import chi2

from components.localisation.component import ImuTriple, Localiser, OutputPredictor, propagate_nominal
from components.localisation.ekf import FilterState, RoverEKF, UpdateResult
from components.localisation.reference_ekf import ReferenceEKF
from components.localisation.simulate import SimConfig, ekf_params_for, run_filter, simulate_drive
from fsw.context import StepContext
from fsw.messages import Message
from fsw.msgs.foxglove import PoseInFrame
from fsw.msgs.nav import NavState
from fsw.provenance import banner
from fsw.telemetry_file import TelemetryFile
from fsw.testing import ComponentHarness

LOC_INPUTS = {"/vehicle/imu": "imu", "/vehicle/wheels": "wheels", "/vehicle/steering": "steering",
              "/vo/motion": "vo"}
LOC_RATE_HZ = 50.0
DOF = {"visual_odometry": 6, "wheel_odometry": 4}
LOCALISER_TYPES = ("loc", "localiser", "components.localisation.component:Localiser")


@dataclass
class Consistency:
    """Time-averaged figures of one run of one filter."""

    nees_xy: float
    nis: dict[str, tuple[float, int]]
    """Per sensor: mean NIS and how many updates it averages."""
    final_error_m: float = float("nan")
    step_us: list[float] = field(default_factory=list)
    readmissions: int = 0
    gyro_bias_resets: int = 0


def nis_bounds(dof: int, count: int) -> tuple[float, float]:
    return float(chi2.ppf(0.025, dof * count) / count), float(chi2.ppf(0.975, dof * count) / count)


def nees_seed_bounds(seeds: int, dof: int = 2) -> tuple[float, float]:
    return float(chi2.ppf(0.025, dof * seeds) / seeds), float(chi2.ppf(0.975, dof * seeds) / seeds)


# -- simulated drives ---------------------------------------------------------------------------------


def simulated(config: SimConfig, seed: int, variant: str) -> Consistency:
    """2-D position NEES (every second) and NIS of one simulated drive for one filter variant."""
    drive = simulate_drive(config, np.random.default_rng(seed))
    overrides: dict[str, Any] = {"vo_timeout_s": None}
    if variant == "no VO-scale state":
        overrides["vo_scale_sigma"] = 0.0
    filter_type = cast(Callable[..., RoverEKF], ReferenceEKF) if variant == "reference" else RoverEKF
    run = run_filter(drive, ekf_params_for(config, **overrides), record_every=100, keep_results=True,
                     initial_error_rng=np.random.default_rng(1000 + seed), filter_type=filter_type)
    error = run.position[:, :2] - drive.truth.position[run.tick, :2]
    P = run.covariance[:, :2, :2]
    nees = np.einsum("ki,kij,kj->k", error, np.linalg.inv(P), error)
    return Consistency(nees_xy=float(np.mean(nees)), nis=_mean_nis(run.results),
                       final_error_m=float(np.linalg.norm(error[-1])),
                       readmissions=run.final.readmissions, gyro_bias_resets=run.final.gyro_bias_resets)


def _mean_nis(results: dict[str, list[UpdateResult]]) -> dict[str, tuple[float, int]]:
    table = {}
    for sensor in DOF:
        values = [r.nis for r in results.get(sensor, []) if np.isfinite(r.nis)]
        table[sensor] = (float(np.mean(values)) if values else float("nan"), len(values))
    return table


# -- recorded runs --------------------------------------------------------------------------------------


def localiser_params(tf: TelemetryFile) -> dict[str, Any]:
    """The flight Localiser's parameters as run (recorded deployment plus scenario overrides). Read from the
    recorded TOML directly: re-validating an old deployment against today's rules is not this bench's job."""
    run = tf.metadata()["run"]
    deployment = tomllib.loads(run["deployment_toml"])
    entries = [c for c in deployment.get("components", []) if c.get("type") in LOCALISER_TYPES]
    if len(entries) != 1:
        raise ValueError(f"{tf.path}: expected one Localiser in the recorded deployment, found {len(entries)}")
    entry = entries[0]
    return dict(entry.get("params", {})) | dict(json.loads(run["overrides"]).get(entry["name"], {}))


class _MeasuredLocaliser(Localiser):
    """A Localiser that keeps every update's NIS and the wall time of each of its steps (bench only)."""

    def __init__(self, name: str, params: Any) -> None:
        super().__init__(name, params)
        self.nis_log: dict[str, list[float]] = {sensor: [] for sensor in DOF}
        self.step_ns: list[int] = []

    def step(self, ctx: StepContext) -> None:
        start = time.perf_counter_ns()
        super().step(ctx)
        self.step_ns.append(time.perf_counter_ns() - start)

    def _report(self, ctx: StepContext, result: UpdateResult) -> None:
        if result.sensor in self.nis_log and np.isfinite(result.nis):
            self.nis_log[result.sensor].append(result.nis)
        super()._report(ctx, result)


class _FullPropagation(OutputPredictor):
    """Today's output predictor: every step integrates all IMU samples newer than the filter afresh."""

    def add(self, stamp_ns: int, gyro: ImuTriple, accel: ImuTriple) -> None:
        return

    def predict(self, state: FilterState, filter_ns: int, samples: Iterable[tuple[int, ImuTriple, ImuTriple]],
                gravity_m_s2: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
        return propagate_nominal(state, samples, gravity_m_s2)


class _ReferenceLocaliser(_MeasuredLocaliser):
    """Today's localiser: the reference filter and the full output propagation."""

    filter_type = ReferenceEKF  # type: ignore[assignment]  # same interface, another class (bench only)

    def __init__(self, name: str, params: Any) -> None:
        super().__init__(name, params)
        self.predictor = _FullPropagation()


def recorded_inputs(tf: TelemetryFile) -> list[tuple[int, str, Message]]:
    inputs = [(msg.header.stamp_ns, LOC_INPUTS[topic], msg) for topic, _t, msg in tf.iter_messages(list(LOC_INPUTS))]
    inputs.sort(key=lambda item: item[0])
    return inputs


def replay(inputs: list[tuple[int, str, Message]], params: dict[str, Any],
           cls: type[_MeasuredLocaliser]) -> tuple[list[NavState], _MeasuredLocaliser]:
    """Feed recorded inputs into a Localiser at their recorded times; its /nav/state and the component."""
    harness = ComponentHarness(cls, params=params, rate_hz=LOC_RATE_HZ)
    period_ns = int(round(1e9 / LOC_RATE_HZ))
    i = 0
    while i < len(inputs):
        now_ns = harness.scheduler.tick * period_ns
        while i < len(inputs) and inputs[i][0] <= now_ns:
            stamp, port, msg = inputs[i]
            harness.send(port, msg, stamp_ns=stamp)
            i += 1
        harness.step()
    component = harness.component
    assert isinstance(component, _MeasuredLocaliser)
    return harness.outputs("state"), component


def truth_track(tf: TelemetryFile) -> tuple[np.ndarray, np.ndarray]:
    stamps, xy = [], []
    for _topic, _t, msg in tf.iter_messages(["/truth/pose"]):
        if isinstance(msg, PoseInFrame):
            stamps.append(msg.timestamp.to_ns())
            xy.append((msg.pose.position.x, msg.pose.position.y))
    return np.asarray(stamps), np.asarray(xy)


def nees_of_states(states: list[NavState], truth_ns: np.ndarray, truth_xy: np.ndarray) -> tuple[float, float]:
    """Time-averaged 2-D position NEES of /nav/state against the truth (linear interpolation), final error."""
    values, error = [], np.zeros(2)
    for state in states:
        stamp = state.timestamp.to_ns()
        if stamp < truth_ns[0] or stamp > truth_ns[-1]:
            continue
        truth = np.array([np.interp(stamp, truth_ns, truth_xy[:, k]) for k in range(2)])
        error = np.asarray(state.position[:2]) - truth
        P = np.asarray(state.position_cov_xy).reshape(2, 2)
        values.append(float(error @ np.linalg.solve(P, error)))
    return float(np.mean(values)), float(np.linalg.norm(error))


def recorded(run_dir: Path) -> dict[str, Consistency]:
    """NEES/NIS of one recording: the flight filter and the reference replayed, and the recorded estimate."""
    tf = TelemetryFile(run_dir / "telemetry.mcap")
    params = localiser_params(tf)
    truth_ns, truth_xy = truth_track(tf)
    inputs = recorded_inputs(tf)
    figures = {}
    for label, cls in (("filterpy", _MeasuredLocaliser), ("reference", _ReferenceLocaliser)):
        states, component = replay(inputs, params, cls)
        nees, final = nees_of_states(states, truth_ns, truth_xy)
        nis = {s: (float(np.mean(v)) if v else float("nan"), len(v)) for s, v in component.nis_log.items()}
        final_state = component.ekf.state() if component.ekf is not None else None
        figures[label] = Consistency(
            nees_xy=nees, nis=nis, final_error_m=final, step_us=[ns / 1e3 for ns in component.step_ns],
            readmissions=getattr(final_state, "readmissions", 0),
            gyro_bias_resets=getattr(final_state, "gyro_bias_resets", 0))
    flown = [msg for _topic, _t, msg in tf.iter_messages(["/nav/state"]) if isinstance(msg, NavState)]
    nees, final = nees_of_states(flown, truth_ns, truth_xy)
    figures["recorded"] = Consistency(nees_xy=nees, nis={}, final_error_m=final)
    return figures


# -- tables -------------------------------------------------------------------------------------------


def _nis_cell(value: tuple[float, int], dof: int) -> str:
    mean, count = value
    if count == 0:
        return f"{'-':>22}"
    low, high = nis_bounds(dof, count)
    mark = "in" if low <= mean <= high else "OUT"
    return f"{mean:6.2f} [{low:4.2f},{high:5.2f}] {mark:>3}"


def print_table(title: str, rows: dict[str, dict[str, list[Consistency]]]) -> None:
    """rows[group][variant] = one Consistency per seed."""
    print(f"\n{title}")
    print(f"{'':16} {'variant':>18} {'seeds':>5} {'NEES_xy mean':>12} {'[bound over seeds]':>18} {'per-seed':>28}"
          f" {'NIS VO (6) mean [bound]':>26} {'NIS wheel (4) mean [bound]':>26} {'final err m':>11}"
          f" {'readmitted':>10} {'bias steps':>10}")
    for group, variants in rows.items():
        for variant, runs in variants.items():
            seeds = len(runs)
            mean_nees = float(np.mean([r.nees_xy for r in runs]))
            low, high = nees_seed_bounds(seeds)
            mark = "in" if low <= mean_nees <= high else "OUT"
            per_seed = " ".join(f"{r.nees_xy:.1f}" for r in runs)
            cells = []
            for sensor, dof in DOF.items():
                pooled = [r.nis[sensor] for r in runs if sensor in r.nis and r.nis[sensor][1] > 0]
                count = sum(c for _, c in pooled)
                mean = sum(m * c for m, c in pooled) / count if count else float("nan")
                cells.append(_nis_cell((mean, count), dof))
            final = statistics.median(r.final_error_m for r in runs)
            readmitted = sum(r.readmissions for r in runs)
            resets = sum(r.gyro_bias_resets for r in runs)
            print(f"{group:16} {variant:>18} {seeds:>5} {mean_nees:12.2f} [{low:5.2f},{high:5.2f}] {mark:>3} "
                  f"{per_seed:>28.28} {cells[0]:>26} {cells[1]:>26} {final:11.3f} {readmitted:>10} {resets:>10}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sim-seeds", type=int, default=10)
    parser.add_argument("--sim-distance", type=float, default=60.0)
    parser.add_argument("--vo-bias", type=float, default=0.0035, help="VO scale bias of the simulated drives")
    parser.add_argument("--runs", type=Path, default=None, help="directory of recorded runs named SCENARIO-SEED")
    args = parser.parse_args()
    print(banner("bench_filter_consistency"), flush=True)
    start = time.perf_counter()

    config = SimConfig(distance_m=args.sim_distance, speed_m_s=0.3, vo_scale_bias=args.vo_bias)
    sim_rows: dict[str, list[Consistency]] = {}
    for variant in ("filterpy", "no VO-scale state", "reference"):
        sim_rows[variant] = [simulated(config, seed, variant) for seed in range(args.sim_seeds)]
    print_table(f"Simulated drives: {args.sim_distance:.0f} m, VO scale bias {100 * args.vo_bias:.2f} %, "
                f"seeds 0..{args.sim_seeds - 1}", {"simulate.py": sim_rows})

    if args.runs is not None:
        by_scenario: dict[str, dict[str, list[Consistency]]] = {}
        for run_dir in sorted(p for p in args.runs.iterdir() if (p / "telemetry.mcap").exists()):
            scenario = run_dir.name.rsplit("-", 1)[0]
            figures = recorded(run_dir)
            for variant, value in figures.items():
                by_scenario.setdefault(scenario, {}).setdefault(variant, []).append(value)
            print(f"  replayed {run_dir.name}: NEES filterpy {figures['filterpy'].nees_xy:.2f}, reference "
                  f"{figures['reference'].nees_xy:.2f}, recorded {figures['recorded'].nees_xy:.2f}", flush=True)
        print_table(f"Recorded hil_sim runs in {args.runs} (replayed through each filter)", by_scenario)
        steps = {v: [us for runs in by_scenario.values() for r in runs.get(v, []) for us in r.step_us]
                 for v in ("filterpy", "reference")}
        if steps["reference"]:
            new, ref = statistics.median(steps["filterpy"]), statistics.median(steps["reference"])
            print(f"\nLocaliser component step (50 Hz) median over every replayed step: filterpy {new:.0f} µs, "
                  f"reference {ref:.0f} µs, ratio {new / ref:.2f} (target <= 200 µs)")
    print(f"\nTotal bench time {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
