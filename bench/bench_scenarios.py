"""Closed-loop scenario statistics over seeds: goal reached, collisions, false stops, error, speed.

Each (scenario, seed) is one `fsw run`, on a pool of worker processes, run afresh every time (earlier
outputs in its directory are removed first) unless `--reuse` is given: then a directory that already
holds a summary.json is read as it is (so bench_loc_scenario.py can read the same runs), and the table
says how many runs were reused. Outcomes are judged from each summary; a run that fails its checks
(exit 1: a collision, the goal missed) is a result, any other exit code an error. The first line names
the commit measured. A *false stop* is a stop
that nothing real explains: not the goal, not an injected fault whose answer is a stop, and (for the
safeguard's hazard stops) neither a rock of 0.2 m or more nor a 1.4 m ground patch tilted 20 deg or more
within 3 m ahead of the true pose near the path. FDIR's stops are false but for its obstacle holds
(`obstacle_in_path`: a mapped hazard on the commanded arc within 0.4 m of the front) with such a rock
or patch within 2 m ahead of the rover's centre (1.2 m beyond its front wheels), near the path: those
stop for a real hazard, only later than guidance would have. The `fdir holds` column counts every obstacle hold,
justified or not, so the layer that stopped stays visible;
collisions are the simulator's (rocks taller than the wheels can climb, 0.28 m).

Targets (issue #6): on rockfield, default and long over at least 10 seeds, no collision, at most one
false stop per 100 m, goal reached; the whole stack at least 20x faster than real time.

Run: ``.venv/bin/python bench/bench_scenarios.py --scenarios rockfield default long --seeds 10
--workers 2 --out /tmp/bench_scenarios`` (add ``--reuse`` to read the runs already in --out)
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import statistics
import subprocess
import sys
from bisect import bisect_right
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from fsw.provenance import banner
from fsw.verdict import run_verdict

RUN_EXIT_CODES = (0, 1)
"""`fsw run` exit codes that are outcomes (passed, failed its checks); any other is an error of the run."""
OUTPUTS = ("summary.json", "telemetry.mcap")

HAZARD_HEIGHT_M = 0.2
"""A rock this tall (the rover climbs 0.28 m) justifies a hazard stop when it is ahead, near the path."""
STEEP_TILT_DEG = 20.0
"""A rover-sized (1.4 m) ground patch this steep (the safeguard's limit is 25 deg) justifies one too."""
AHEAD_M = 3.0
HOLD_AHEAD_M = 2.0
"""An FDIR obstacle hold is for a real hazard when a rock or patch as above lies this close ahead."""
FDIR_HAZARD_KIND = "obstacle_in_path"
CORRIDOR_HALF_WIDTH_M = 1.0
PATCH_HALF_M = 0.7


@dataclass(frozen=True)
class RunResult:
    scenario: str
    seed: int
    summary: dict[str, Any]
    explained: tuple[str, ...]
    """Per stop in summary["stops"]: what real explains it, "" when nothing does (a false stop)."""
    reused: bool = False

    @property
    def false_stops(self) -> list[dict[str, Any]]:
        return [stop for stop, why in zip(self.summary["stops"], self.explained, strict=True) if not why]


def _fault_may_stop(kind: str) -> bool:
    """Injected faults whose right answer is a stop (a stereo-camera failure is answered by degrading)."""
    return kind not in {"stereo_camera_failure"}


def is_obstacle_hold(stop: dict[str, Any]) -> bool:
    """An FDIR obstacle hold (a mapped hazard on the commanded arc close ahead of the front)."""
    return stop["source"] == "fdir" and stop.get("kind") == FDIR_HAZARD_KIND


def explain_stops(summary: dict[str, Any], mcap: Path) -> tuple[str, ...]:
    """What real explains each stop ("" for nothing): the goal, an injected fault that calls for a stop,
    or (for a hazard stop) a rock of at least HAZARD_HEIGHT_M within AHEAD_M ahead of the true pose, near
    the path (HOLD_AHEAD_M for FDIR's obstacle holds), or a steep patch there."""
    stops = summary["stops"]
    if not stops:
        return ()
    from fsw.msgs.foxglove import PoseInFrame, SceneUpdate
    from fsw.telemetry_file import TelemetryFile

    rocks: list[tuple[float, float, float, float]] = []
    poses: list[tuple[int, float, float, float]] = []
    for _topic, _t, msg in TelemetryFile(mcap).iter_messages(["/truth/rocks", "/truth/pose"]):
        if isinstance(msg, SceneUpdate):
            rocks += [(e.pose.position.x, e.pose.position.y, 0.5 * e.size.x, e.size.z) for entity in msg.entities
                      for e in entity.spheres if e.size.z >= HAZARD_HEIGHT_M]
        elif isinstance(msg, PoseInFrame):
            q = msg.pose.orientation
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            poses.append((msg.header.stamp_ns, msg.pose.position.x, msg.pose.position.y, yaw))
    stamps = [p[0] for p in poses]
    out = []
    for stop in stops:
        if stop["reason"].startswith(("goal_reached", "target_reached")):
            out.append("goal")
            continue
        fault = next((f["kind"] for f in summary["faults_injected"]
                      if f["start_s"] <= stop["t"] and _fault_may_stop(f["kind"])), "")
        if fault:
            out.append(f"injected {fault}")
            continue
        _, x, y, yaw = poses[max(bisect_right(stamps, round(stop["t"] * 1e9)) - 1, 0)]
        ahead = [(math.cos(yaw) * (rx - x) + math.sin(yaw) * (ry - y),
                  -math.sin(yaw) * (rx - x) + math.cos(yaw) * (ry - y), r, h) for rx, ry, r, h in rocks]
        if stop["source"] == "fdir" and not is_obstacle_hold(stop):
            out.append("")
            continue
        reach = HOLD_AHEAD_M if stop["source"] == "fdir" else AHEAD_M
        tilt = steepest_ahead(terrain(summary), x, y, yaw, ahead_m=reach)
        out.append(rock_within(ahead, reach) or (f"{tilt:.0f} deg patch ahead" if tilt >= STEEP_TILT_DEG else ""))
    return tuple(out)


def rock_within(ahead: list[tuple[float, float, float, float]], distance_m: float) -> str:
    """The nearest rock (along, across, radius, height in the rover's frame) within `distance_m` ahead,
    near the path, in words; "" when there is none."""
    near = [(a, b, h) for a, b, r, h in ahead if 0.0 < a < distance_m + r and abs(b) < CORRIDOR_HALF_WIDTH_M + r]
    if not near:
        return ""
    a, b, h = min(near)
    return f"{h:.2f} m rock {a:.2f} m ahead, {b:+.2f} m left"


@functools.cache
def _terrain(scenario: str, seed: int) -> Any:
    from hil_sim import scenario as scenarios

    return scenarios.build_terrain(scenarios.load(scenario), seed)


def terrain(summary: dict[str, Any]) -> Any:
    return _terrain(summary["scenario"], int(summary["seed"]))


def steepest_ahead(ground: Any, x: float, y: float, yaw: float, *, ahead_m: float = AHEAD_M) -> float:
    """Largest tilt (deg) of a least-squares plane over 1.4 m ground patches centred up to `ahead_m` ahead
    of (x, y) along `yaw`, across the corridor (the true terrain, rocks included)."""
    offsets = np.arange(-PATCH_HALF_M, PATCH_HALF_M + 1e-9, 0.2)
    du, dv = np.meshgrid(offsets, offsets)
    design = np.column_stack([np.ones(du.size), du.ravel(), dv.ravel()])
    worst = 0.0
    c, s = math.cos(yaw), math.sin(yaw)
    for along in np.arange(0.5, ahead_m + 1e-9, 0.5):
        for across in np.arange(-CORRIDOR_HALF_WIDTH_M, CORRIDOR_HALF_WIDTH_M + 1e-9, 0.5):
            cx, cy = x + c * along - s * across, y + s * along + c * across
            if not (ground.contains(cx - PATCH_HALF_M, cy - PATCH_HALF_M)
                    and ground.contains(cx + PATCH_HALF_M, cy + PATCH_HALF_M)):
                continue
            z = np.asarray(ground.height_at(cx + du.ravel(), cy + dv.ravel()), dtype=np.float64)
            _, gx, gy = np.linalg.lstsq(design, z, rcond=None)[0]
            worst = max(worst, math.degrees(math.atan(math.hypot(gx, gy))))
    return worst


def run_dir(out: Path, scenario: str, seed: int) -> Path:
    return out / f"{scenario}-{seed}"


def fresh_run(directory: Path, scenario: str, seed: int) -> None:
    """`fsw run` of (scenario, seed) into `directory`, after removing what an earlier run left there.
    Exit 0 or 1 is an outcome (read from the summary); any other code, or no summary, raises."""
    for name in OUTPUTS:
        (directory / name).unlink(missing_ok=True)
    completed = subprocess.run([sys.executable, "-m", "fsw.cli", "run", "--scenario", scenario, "--seed", str(seed),
                                "--out", str(directory), "--no-progress"], capture_output=True, text=True)
    if completed.returncode not in RUN_EXIT_CODES or not (directory / "summary.json").exists():
        raise RuntimeError(f"fsw run --scenario {scenario} --seed {seed} failed "
                           f"(exit {completed.returncode}): {completed.stderr.strip()[-400:]}")


def run_one(out: Path, scenario: str, seed: int, *, reuse: bool = False) -> RunResult:
    """The summary of a fresh `fsw run` of (scenario, seed), or with `reuse` of the one already there."""
    directory = run_dir(out, scenario, seed)
    summary_path = directory / "summary.json"
    reused = reuse and summary_path.exists()
    if not reused:
        fresh_run(directory, scenario, seed)
    summary = json.loads(summary_path.read_text())
    return RunResult(scenario, seed, summary, explain_stops(summary, directory / "telemetry.mcap"), reused)


def scenario_seed(scenario: str) -> int:
    from hil_sim import scenario as scenarios

    return scenarios.load(scenario).file.scenario.seed


def print_table(results: list[RunResult]) -> None:
    print(f"{'scenario':<10} {'runs':>4} {'passed':>6} {'goal':>5} {'collisions':>10} {'false stops':>11} "
          f"{'per 100 m':>9} {'fdir holds':>10} {'error % median':>14} {'worst':>6} {'distance m':>10} "
          f"{'x realtime':>10}")
    for scenario in dict.fromkeys(r.scenario for r in results):
        rows = [r for r in results if r.scenario == scenario]
        distance = sum(r.summary["distance_m"] for r in rows)
        false_stops = sum(len(r.false_stops) for r in rows)
        holds = sum(is_obstacle_hold(stop) for r in rows for stop in r.summary["stops"])
        errors = [r.summary["position_error_pct"] for r in rows if r.summary["position_error_pct"] is not None]
        print(f"{scenario:<10} {len(rows):>4} {sum(run_passed(r.summary) for r in rows):>6} "
              f"{sum(r.summary['goal_reached'] for r in rows):>5} "
              f"{sum(r.summary['collisions'] for r in rows):>10} {false_stops:>11} "
              f"{100.0 * false_stops / max(distance, 1e-9):>9.2f} {holds:>10} {statistics.median(errors):>14.2f} "
              f"{max(errors):>6.2f} {distance / len(rows):>10.1f} "
              f"{statistics.median(r.summary['realtime_factor'] for r in rows):>10.2f}")
    for r in results:
        for stop, why in zip(r.summary["stops"], r.explained, strict=True):
            if not why:
                print(f"  false stop: {r.scenario} seed {r.seed} at {stop['t']:.1f} s: {stop['reason'][:160]}")
            elif is_obstacle_hold(stop):
                print(f"  obstacle hold: {r.scenario} seed {r.seed} at {stop['t']:.1f} s for a {why}")
        if not r.summary["goal_reached"]:
            print(f"  goal not reached: {r.scenario} seed {r.seed}: {r.summary['outcome']}, "
                  f"{r.summary['goal_distance_m']} m from the goal")
        if not run_passed(r.summary):
            print(f"  run failed its checks: {r.scenario} seed {r.seed}: {'; '.join(run_verdict(r.summary).reasons)}")
    reused = [r for r in results if r.reused]
    if reused:
        print(f"  reused (--reuse): {len(reused)} of {len(results)} runs were read from earlier outputs, not run "
              f"by this commit")


def run_passed(summary: dict[str, Any]) -> bool:
    return run_verdict(summary).passed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["rockfield", "default", "long"])
    parser.add_argument("--seeds", type=int, default=3, help="seeds per scenario, from the scenario's own")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench_scenarios"))
    parser.add_argument("--reuse", action="store_true",
                        help="read runs already in --out (a summary.json there) instead of running them again")
    args = parser.parse_args()
    print(banner("bench_scenarios"), flush=True)
    jobs = [(s, scenario_seed(s) + k) for s in args.scenarios for k in range(args.seeds)]
    with ThreadPoolExecutor(max_workers=args.workers) as pool:
        results = list(pool.map(lambda job: run_one(args.out, *job, reuse=args.reuse), jobs))
    print_table(results)


if __name__ == "__main__":
    main()
