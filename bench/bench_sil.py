"""SIL step cost: how much of a software-in-the-loop tick is the renderer?

Runs the `default` scenario's world (70 x 40 m terrain) with the open-loop driver for a few simulated
seconds per variant, after a warm-up second (terrain generation, numba cache loading), and prints the wall
time per simulated second, per 100 Hz tick, per rendered stereo pair, and the renderer's share of the
SIL wall time. Baseline: the same run with the cameras off. Medians over repeats.

    .venv/bin/python bench/bench_sil.py [--seconds 5] [--repeats 3]
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from typing import Any

from fsw import deployment as deployment_mod
from fsw.provenance import banner
from fsw.runtime import System
from hil_sim import scenario, sensors


class RenderTimer:
    """Wraps the renderer entry point used by the sensors module and sums its wall time."""

    def __init__(self) -> None:
        self.original: Callable[..., Any] = sensors.render_rig
        self.calls: list[float] = []

    def __call__(self, *args: Any, **kwargs: Any) -> Any:
        start = time.perf_counter()
        result = self.original(*args, **kwargs)
        self.calls.append(time.perf_counter() - start)
        return result


def measure(sim: dict[str, Any], seconds: float, timer: RenderTimer) -> dict[str, float]:
    prepared = scenario.prepare_run("default", None)
    prepared.overrides["sim"].update(sim)
    dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
    system = System(dep, seed=prepared.seed, out_dir=None)
    system.run(1.0)                                  # warm-up: terrain, renderer scene, JIT caches
    timer.calls.clear()
    start = time.perf_counter()
    system.scheduler.run(seconds)
    wall = time.perf_counter() - start
    system.close()
    render = sum(timer.calls)
    ticks = seconds * system.scheduler.base_rate_hz
    return {"wall_per_sim_s": wall / seconds, "us_per_tick": 1e6 * wall / ticks,
            "ms_per_pair": 1e3 * statistics.median(timer.calls) if timer.calls else 0.0,
            "render_share": render / wall, "pairs": float(len(timer.calls))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="simulated seconds measured per repeat")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    timer = RenderTimer()
    sensors.render_rig = timer
    variants: dict[str, dict[str, Any]] = {
        "cameras off (baseline)": {"navcam_rate_hz": 0.0},
        "navcam 10 Hz 256x256": {},
        "navcam 10 Hz 128x128": {"navcam_width": 128, "navcam_height": 128},
        "navcam 10 Hz 256x256 + loccam 10 Hz": {"loccam_rate_hz": 10.0},
    }
    results: dict[str, dict[str, float]] = {}
    for name, sim in variants.items():
        runs = [measure(sim, args.seconds, timer) for _ in range(args.repeats)]
        results[name] = {k: statistics.median(r[k] for r in runs) for k in runs[0]}
    base = results["cameras off (baseline)"]["wall_per_sim_s"]
    print(f"SIL step cost, scenario 'default', {args.seconds:g} sim s x {args.repeats} repeats (medians)")
    print(f"{'variant':<38} {'wall/sim s':>10} {'us/tick':>9} {'ms/pair':>8} {'render %':>9} {'x baseline':>11}")
    for name, r in results.items():
        print(f"{name:<38} {r['wall_per_sim_s']:>10.3f} {r['us_per_tick']:>9.0f} {r['ms_per_pair']:>8.1f} "
              f"{100 * r['render_share']:>8.1f}% {r['wall_per_sim_s'] / base:>10.2f}x")


if __name__ == "__main__":
    print(banner("bench_sil"))
    main()
