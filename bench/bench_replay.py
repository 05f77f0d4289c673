"""Replay and report on a recorded run, beside a bare read of the same file in the same run.

- replay at 1x for `--seconds` of log: lateness of each message against its recorded offset (p99);
- fastest replay (rate 0) of the whole file: log seconds per wall second;
- `fsw report` wall time; re-simulation: identical outputs or the first divergence.

Run: .venv/bin/python bench/bench_replay.py runs/default-1/telemetry.mcap [--seconds 20]
"""

from __future__ import annotations

import argparse
import tempfile
import time

from fsw.replay import Replayer
from fsw.report import make_report
from fsw.resim import resimulate
from fsw.telemetry_file import TelemetryFile


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("file")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--no-resim", action="store_true")
    args = ap.parse_args()

    t0 = time.perf_counter()
    n = sum(1 for _ in TelemetryFile(args.file).iter_raw())
    bare = time.perf_counter() - t0
    print(f"bare read of {n} messages (no decode): {bare:.2f} s")

    sink: list[int] = []
    r = Replayer(TelemetryFile(args.file), lambda t, m: sink.append(1), rate=1.0, end=str(args.seconds))
    stats = r.run()
    print(f"replay at 1x, first {args.seconds:.0f} s of log: {stats.messages} messages, lateness p99 "
          f"{stats.p99_lateness_ms():.3f} ms (target <= 1 ms)")

    fast = Replayer(TelemetryFile(args.file), lambda t, m: None, rate=0.0)
    stats = fast.run()
    print(f"fastest replay: {stats.span_s:.1f} s of log in {stats.wall_s:.2f} s = x{stats.span_s / stats.wall_s:.0f} "
          f"real time (target >= 50x); {stats.wall_s / bare:.1f}x the bare read")

    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = make_report(args.file, out)
        print(f"fsw report: {time.perf_counter() - t0:.2f} s for {summary['distance_m']:.1f} m, "
              f"{summary['messages_in_file']} messages (target <= 10 s for a 100 m run)")
    if not args.no_resim:
        t0 = time.perf_counter()
        rep = resimulate(TelemetryFile(args.file))
        total = sum(rep.compared.values())
        verdict = "identical" if rep.identical else f"DIVERGED at {rep.first_divergence or rep.missing}"
        print(f"re-simulation: {total} outputs on {len(rep.compared)} topics compared, {verdict} "
              f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
