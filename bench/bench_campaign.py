"""The same small campaign on the local process pool (the baseline) and on a Dask LocalCluster whose
workers run in another, empty working directory and write their runs to a file:// URL (no directory
shared with the client): wall time of each (median over --repeats), the ratio, and whether the two
campaign.json are the same in every field but where the runs went and how long they took
(`runs[].out`, `runs[].wall_s`, the `deployment` path under --out).

    .venv/bin/python bench/bench_campaign.py [--repeats 1] [--duration 5] [--pairs 1] [--seeds 1]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path
from typing import Any

from fsw.cli import main as fsw
from fsw.provenance import banner

MATRIX = """
[faults.stereo_camera_failure]
target = "right"
start_s = 1.5
params = { mode = "no_frames" }
expect = ["degrade"]

[faults.excessive_tilt]
start_s = 1.5
params = { roll_deg = 35.0, ramp_s = 0.5 }
expect = ["stop", "safe_mode"]

[faults.imu_bias_step]
start_s = 1.0
params = { gyro_rad_s = [0.0, 0.0, 0.05] }
expect = ["warn", "stop"]

[pairs]
stagger_s = [0.5, 1.5]
"""
IGNORED = ("runs[].out", "runs[].wall_s", "deployment")


def comparable(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    data.pop("deployment")
    for run in data["runs"]:
        run.pop("out")
        run.pop("wall_s")
    return data


def timed(argv: list[str]) -> float:
    started = time.perf_counter()
    code = fsw(argv)
    if code not in (0, 1):
        raise SystemExit(f"fsw {' '.join(argv)}: exit {code}")
    return time.perf_counter() - started


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--duration", type=float, default=5.0)
    parser.add_argument("--pairs", type=int, default=1)
    parser.add_argument("--seeds", type=int, default=1)
    args = parser.parse_args()
    from distributed import Client, LocalCluster

    with tempfile.TemporaryDirectory(prefix="bench-campaign-") as tmp_name:
        tmp = Path(tmp_name)
        (tmp / "matrix.toml").write_text(MATRIX)
        empty = tmp / "worker-cwd"
        empty.mkdir()
        common = ["campaign", "--scenario", "flat", "--matrix", str(tmp / "matrix.toml"), "--seeds", str(args.seeds),
                  "--duration", str(args.duration), "--nominal", "1", "--no-progress"]
        variants = {"singles": [], "pairs": ["--pairs", str(args.pairs)]} if args.pairs else {"singles": []}
        local: dict[str, list[float]] = {k: [] for k in variants}
        cluster_s: dict[str, list[float]] = {k: [] for k in variants}
        equal: dict[str, bool] = {}
        runs: dict[str, int] = {}
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                          local_directory=str(tmp / "dask")) as cluster, Client(cluster) as client:
            client.run(os.chdir, str(empty))
            for i in range(args.repeats):
                for name, extra in variants.items():
                    a, b = tmp / f"local-{name}-{i}", tmp / f"cluster-{name}-{i}"
                    local[name].append(timed([*common, *extra, "--out", str(a), "--workers", "2"]))
                    cluster_s[name].append(timed([*common, *extra, "--out", str(b), "--dask", cluster.scheduler_address,
                                                  "--results-url", f"file://{tmp / f'url-{name}-{i}'}"]))
                    same = comparable(a / "campaign.json") == comparable(b / "campaign.json")
                    equal[name] = equal.get(name, True) and same
                    runs[name] = len(json.loads((a / "campaign.json").read_text())["runs"])
        print(f"campaign on flat, --duration {args.duration:g}, --seeds {args.seeds}, {args.repeats} repeat(s); "
              f"compared: every field of campaign.json but {', '.join(IGNORED)}")
        for name in variants:
            lm, cm = statistics.median(local[name]), statistics.median(cluster_s[name])
            print(f"{name:8s} ({runs[name]} runs): local pool {lm:6.1f} s (baseline)  LocalCluster, other cwd, "
                  f"file:// URL {cm:6.1f} s  ratio x{cm / lm:.2f}  "
                  f"campaign.json equal: {'yes' if equal[name] else 'NO'}")


if __name__ == "__main__":
    print(banner("bench_campaign"))
    main()
