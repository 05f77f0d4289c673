"""Localisation on whole closed-loop scenario runs: fused (wheel + IMU + VO) against wheel + IMU alone.

For each seed, `fsw run --scenario S --seed N` drives the SIL stack, afresh every time (what an earlier
run left in its directory is removed first) unless `--reuse` is given: then a directory that already holds
a summary.json is read as it is, and the table marks those rows "reused". A run that fails its checks
(exit 1) is still measured; any other exit code is an error. The first line names the commit measured.
The fused figure is the flight software's own estimate (/nav/state) against
/truth/pose. The baseline is measured on the same run: the recorded /vehicle/imu, /vehicle/wheels and
/vehicle/steering (exactly what the flight Localiser received) are fed, at their recorded times, into a
second Localiser with the same parameters and no visual odometry. Slip: the filter's windowed slip
estimate (when valid) against the truth slip averaged over the same window (distance-weighted).

Targets (issue #5): final position error <= 1% of distance on `long`; slip within 5 percentage points.

Run: ``.venv/bin/python bench/bench_loc_scenario.py --scenario long --seeds 6 7 8 --out /tmp/bench_long``
(add ``--reuse`` to read the runs already in --out)
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
from bisect import bisect_left
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from components.localisation.component import Localiser
from fsw.deployment import loads
from fsw.messages import Message
from fsw.msgs.foxglove import PoseInFrame
from fsw.msgs.nav import NavState
from fsw.provenance import banner
from fsw.telemetry_file import TelemetryFile
from fsw.testing import ComponentHarness
from fsw.verdict import run_verdict
from hil_sim.truth import SlipTruth

LOC_INPUTS = {"/vehicle/imu": "imu", "/vehicle/wheels": "wheels", "/vehicle/steering": "steering"}
LOC_RATE_HZ = 50.0
RUN_EXIT_CODES = (0, 1)
"""`fsw run` exit codes that are outcomes (passed, failed its checks); any other is an error of the run."""
OUTPUTS = ("summary.json", "telemetry.mcap")


@dataclass
class RunFigures:
    seed: int
    distance_m: float
    fused_error_m: float
    wheel_imu_error_m: float
    slip_abs_error_pp: list[float]
    verdict: str = ""
    reused: bool = False

    @property
    def fused_pct(self) -> float:
        return 100.0 * self.fused_error_m / self.distance_m

    @property
    def wheel_imu_pct(self) -> float:
        return 100.0 * self.wheel_imu_error_m / self.distance_m


def ensure_run(scenario: str, seed: int, out: Path, *, reuse: bool = False) -> tuple[Path, bool]:
    """The run directory of (scenario, seed) after a fresh run, or (with `reuse`) the earlier one when it
    holds a summary; and whether it was reused. Exit 0 or 1 is an outcome; any other code raises."""
    run_dir = out / f"{scenario}-{seed}"
    if reuse and (run_dir / "summary.json").exists():
        return run_dir, True
    for name in OUTPUTS:
        (run_dir / name).unlink(missing_ok=True)
    completed = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--scenario", scenario, "--seed", str(seed),
                                "--out", str(run_dir), "--no-progress"], check=False)
    if completed.returncode not in RUN_EXIT_CODES or not (run_dir / "summary.json").exists():
        raise RuntimeError(f"fsw run --scenario {scenario} --seed {seed} failed (exit {completed.returncode})")
    return run_dir, False


def localiser_params(tf: TelemetryFile) -> dict[str, Any]:
    """The flight Localiser's parameters as run (deployment plus scenario overrides), from the recording."""
    run = tf.metadata()["run"]
    dep = loads(run["deployment_toml"], source=f"{tf.path}:deployment", overrides=json.loads(run["overrides"]))
    plans = [p for p in dep.plans if p.cls is Localiser]
    if len(plans) != 1:
        raise ValueError(f"{tf.path}: expected one Localiser in the recorded deployment, found {len(plans)}")
    return dict(plans[0].entry.params) | dict(json.loads(run["overrides"]).get(plans[0].entry.name, {}))


def wheel_imu_estimate(tf: TelemetryFile, params: dict[str, Any]) -> tuple[float, float]:
    """Final (x, y) of a Localiser fed the recorded vehicle inputs and no VO."""
    harness = ComponentHarness(Localiser, params=params | {"vo_timeout_s": 0.0}, rate_hz=LOC_RATE_HZ)
    period_ns = int(round(1e9 / LOC_RATE_HZ))
    inputs: list[tuple[int, str, Message]] = [
        (msg.header.stamp_ns, LOC_INPUTS[topic], msg) for topic, _t, msg in tf.iter_messages(list(LOC_INPUTS))
    ]
    inputs.sort(key=lambda item: item[0])
    i = 0
    while i < len(inputs):
        now_ns = harness.scheduler.tick * period_ns
        while i < len(inputs) and inputs[i][0] <= now_ns:
            stamp, port, msg = inputs[i]
            harness.send(port, msg, stamp_ns=stamp)
            i += 1
        harness.step()
    state = harness.last("state")
    return float(state.position[0]), float(state.position[1])


def slip_errors(tf: TelemetryFile, window_s: float) -> list[float]:
    """|filter slip - truth slip over the filter's window| in percentage points, at every valid estimate."""
    truth_t: list[int] = []
    truth_wheel: list[float] = []
    truth_true: list[float] = []
    estimates: list[tuple[int, float]] = []
    for _topic, _t, msg in tf.iter_messages(["/truth/slip", "/nav/state"]):
        if isinstance(msg, SlipTruth):
            truth_t.append(msg.header.stamp_ns)
            truth_wheel.append(float(msg.wheel_speed_m_s))
            truth_true.append(float(msg.true_speed_m_s))
        elif isinstance(msg, NavState) and msg.slip_valid:
            estimates.append((msg.header.stamp_ns, float(msg.slip)))
    wheel = np.cumsum(truth_wheel)
    true = np.cumsum(truth_true)
    errors = []
    for stamp, slip in estimates:
        end = bisect_left(truth_t, stamp)
        start = bisect_left(truth_t, stamp - int(window_s * 1e9))
        if end >= len(truth_t) or end - start < 2:
            continue
        wheel_distance = wheel[end] - wheel[start]
        if wheel_distance <= 1e-6:
            continue
        truth_slip = 1.0 - (true[end] - true[start]) / wheel_distance
        errors.append(100.0 * abs(slip - truth_slip))
    return errors


def final_truth_xy(tf: TelemetryFile) -> tuple[float, float]:
    last: PoseInFrame | None = None
    for _topic, _t, msg in tf.iter_messages(["/truth/pose"]):
        if isinstance(msg, PoseInFrame):
            last = msg
    if last is None:
        raise ValueError(f"{tf.path}: no /truth/pose")
    return last.pose.position.x, last.pose.position.y


def measure(run_dir: Path, seed: int, *, reused: bool = False) -> RunFigures:
    summary = json.loads((run_dir / "summary.json").read_text())
    verdict = run_verdict(summary)
    tf = TelemetryFile(run_dir / "telemetry.mcap")
    params = localiser_params(tf)
    tx, ty = final_truth_xy(tf)
    wx, wy = wheel_imu_estimate(tf, params)
    window = float(params.get("ekf", {}).get("slip_window_s", 10.0))
    return RunFigures(seed=seed, distance_m=float(summary["distance_m"]),
                      fused_error_m=float(summary["final_position_error_m"]),
                      wheel_imu_error_m=float(np.hypot(wx - tx, wy - ty)),
                      slip_abs_error_pp=slip_errors(tf, window), verdict=verdict.line(), reused=reused)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="long")
    parser.add_argument("--seeds", type=int, nargs="+", default=[6, 7, 8])
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench_loc_scenario"))
    parser.add_argument("--reuse", action="store_true",
                        help="read runs already in --out (a summary.json there) instead of running them again")
    args = parser.parse_args()
    print(banner("bench_loc_scenario"), flush=True)
    rows = []
    for seed in args.seeds:
        run_dir, reused = ensure_run(args.scenario, seed, args.out, reuse=args.reuse)
        rows.append(measure(run_dir, seed, reused=reused))
    print(f"scenario {args.scenario}: final position error, % of distance driven")
    print(f"{'seed':>5} {'distance m':>10} {'fused %':>8} {'wheel+IMU %':>12} {'ratio':>6} "
          f"{'slip |err| pp: median':>22} {'p95':>6} {'<=5pp':>6}")
    for r in rows:
        slip = r.slip_abs_error_pp or [float("nan")]
        within = float(np.mean(np.asarray(slip) <= 5.0))
        print(f"{r.seed:>5} {r.distance_m:>10.1f} {r.fused_pct:>8.2f} {r.wheel_imu_pct:>12.2f} "
              f"{r.wheel_imu_pct / max(r.fused_pct, 1e-9):>6.1f} {statistics.median(slip):>22.2f} "
              f"{float(np.percentile(slip, 95)):>6.2f} {within:>6.1%}{'  reused' if r.reused else ''}")
        if not r.verdict.startswith("PASSED"):
            print(f"      seed {r.seed} run {r.verdict}")
    fused = [r.fused_pct for r in rows]
    wheel = [r.wheel_imu_pct for r in rows]
    print(f"median fused {statistics.median(fused):.2f}% (worst {max(fused):.2f}%), "
          f"wheel+IMU alone {statistics.median(wheel):.2f}% (worst {max(wheel):.2f}%); target fused <= 1%")


if __name__ == "__main__":
    main()
