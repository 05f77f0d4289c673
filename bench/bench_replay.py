"""Replay and report on a recorded run, beside baselines measured in the same run (medians over repeats).

- 1x replay for `--seconds` of log: lateness of each message against its recorded offset (p99), beside the
  bare clock (the same deadlines, nothing read or published: what the machine allows), with normal
  scheduling and with `--rt-priority` (SCHED_FIFO, when permitted);
- fastest replay (rate 0, on the in-process bus, as `fsw replay --rate 0`): log seconds per wall second,
  beside a bare read of the file with the mcap library (log-time order, no decoding);
- `fsw report` wall time (also on `--report-file`, e.g. a 100 m run); re-simulation unless --no-resim.

Run: .venv/bin/python bench/bench_replay.py [runs/default-1/telemetry.mcap] [--seconds 15] [--repeats 3]
     [--report-file runs/long-1/telemetry.mcap] [--rt-priority 10] [--no-resim]
With no file, it first records a fresh `default` run of `--record-seconds` (so `make bench` needs no input).
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from bus.inprocess import InProcessBus
from fsw.cli import main as cli_main
from fsw.provenance import banner
from fsw.replay import Replayer, WallClock, realtime_priority
from fsw.report import make_report
from fsw.resim import resimulate
from fsw.telemetry_file import TelemetryFile


def bare_read_s(path: str) -> float:
    """Seconds to iterate every message with the mcap library alone (log-time order, no decoding)."""
    t0 = time.perf_counter()
    with open(path, "rb") as f:
        for _ in make_reader(f).iter_messages(log_time_order=True):
            pass
    return time.perf_counter() - t0


def clock_only_lateness_ms(path: str, seconds: float) -> np.ndarray:
    """|lateness| of the bare clock on the same deadlines as the replay, nothing read or published."""
    tf = TelemetryFile(path)
    first = tf.first_log_time()
    stamps = np.array([r[2] for r in tf.iter_records(end_ns=first + round(seconds * 1e9))], dtype=np.int64)
    clock = WallClock()
    start = clock.now() + 0.01
    late = []
    for deadline in ((stamps - first) * 1e-9 + start).tolist():
        clock.sleep_until(deadline)
        late.append(clock.now() - deadline)
    return np.abs(np.array(late)) * 1e3


def replay_lateness_ms(path: str, seconds: float) -> np.ndarray:
    bus = InProcessBus()
    stats = Replayer(TelemetryFile(path), bus.publish, rate=1.0, end=str(seconds)).run()
    return np.abs(np.array(stats.lateness_s)) * 1e3


def fastest_replay(path: str) -> tuple[float, float, int]:
    """(wall s, log s, messages) of a rate-0 replay on the in-process bus."""
    bus = InProcessBus()
    stats = Replayer(TelemetryFile(path), bus.publish, rate=0.0).run()
    return stats.wall_s, stats.span_s, stats.messages


def report_s(path: str) -> tuple[float, dict[str, Any]]:
    with tempfile.TemporaryDirectory() as out:
        t0 = time.perf_counter()
        summary = make_report(path, out)
        return time.perf_counter() - t0, summary


def rt_permitted(priority: int) -> bool:
    try:
        with realtime_priority(priority):
            return True
    except ValueError:
        return False


def pct(values: np.ndarray, q: float) -> float:
    return float(np.percentile(values, q)) if len(values) else 0.0


def lateness_line(name: str, runs: list[np.ndarray]) -> str:
    p99 = statistics.median(pct(r, 99) for r in runs)
    p50 = statistics.median(pct(r, 50) for r in runs)
    worst = max(float(r.max()) for r in runs)
    return (f"  {name:<34} p99 {p99:7.3f} ms (median of {len(runs)}; each {[round(pct(r, 99), 3) for r in runs]}), "
            f"p50 {p50:.3f} ms, max {worst:.1f} ms")


def timed_under(priority: int | None, fn: Callable[[], np.ndarray]) -> np.ndarray:
    with realtime_priority(priority):
        return fn()


def record_fresh_run(seconds: float, out_dir: Path) -> str:
    """Record `seconds` of the default scenario with this code and return the MCAP's path."""
    code = cli_main(["run", "--scenario", "default", "--duration", str(seconds), "--out", str(out_dir),
                     "--no-progress"])
    path = out_dir / "telemetry.mcap"
    if not path.exists():
        raise SystemExit(f"bench_replay: the fresh default run (exit {code}) wrote no {path}")
    return str(path)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("file", nargs="?", default=None, help="recording to replay (default: record a fresh run)")
    ap.add_argument("--record-seconds", type=float, default=40.0,
                    help="simulated seconds of the fresh default run recorded when no file is given")
    ap.add_argument("--seconds", type=float, default=15.0, help="log seconds replayed at 1x per repeat")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--rt-priority", type=int, default=10, help="SCHED_FIFO priority for the real-time variant")
    ap.add_argument("--report-file", default=None, help="a second (e.g. 100 m) run to time `fsw report` on")
    ap.add_argument("--no-resim", action="store_true")
    args = ap.parse_args()
    print(banner("bench_replay"))
    if args.file is None:
        args.file = record_fresh_run(args.record_seconds, Path(tempfile.mkdtemp(prefix="bench_replay_")))
        print(f"recorded a fresh {args.record_seconds:.0f} s default run: {args.file}")
    rt = args.rt_priority if rt_permitted(args.rt_priority) else None
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")

    print(f"replay at 1x, first {args.seconds:.0f} s of log (target p99 <= 1 ms):")
    variants: list[tuple[str, int | None, Callable[[], np.ndarray]]] = [
        ("bare clock, normal scheduling", None, lambda: clock_only_lateness_ms(args.file, args.seconds)),
        ("replay, normal scheduling", None, lambda: replay_lateness_ms(args.file, args.seconds))]
    if rt is not None:
        variants += [(f"bare clock, SCHED_FIFO {rt}", rt, lambda: clock_only_lateness_ms(args.file, args.seconds)),
                     (f"replay --rt-priority {rt}", rt, lambda: replay_lateness_ms(args.file, args.seconds))]
    else:
        print(f"  (SCHED_FIFO {args.rt_priority} not permitted here: real-time variants skipped)")
    lateness: dict[str, list[np.ndarray]] = {name: [] for name, _, _ in variants}
    for _ in range(args.repeats):
        for name, priority, fn in variants:
            lateness[name].append(timed_under(priority, fn))
    for name, runs in lateness.items():
        print(lateness_line(name, runs))

    bare, fast, span, messages = [], [], 0.0, 0
    for _ in range(args.repeats):
        bare.append(bare_read_s(args.file))
        wall, span, messages = fastest_replay(args.file)
        fast.append(wall)
    bare_s, fast_s = statistics.median(bare), statistics.median(fast)
    print(f"bare mcap read (no decoding) of {messages} messages: {bare_s:.2f} s = x{span / bare_s:.0f} real time")
    print(f"fastest replay, decoded and published on the in-process bus: {span:.1f} s of log in {fast_s:.2f} s "
          f"= x{span / fast_s:.0f} real time (target >= 50x); {bare_s / fast_s:.2f}x the speed of the bare read "
          f"(each {[round(w, 2) for w in fast]} s)")

    for path in [args.file] + ([args.report_file] if args.report_file else []):
        times: list[float] = []
        summary: dict[str, Any] = {}
        for _ in range(args.repeats):
            seconds, summary = report_s(path)
            times.append(seconds)
        print(f"fsw report: {statistics.median(times):.2f} s (each {[round(t, 2) for t in times]}) for "
              f"{summary['distance_m']:.1f} m, {summary['messages_in_file']} messages, {path} "
              f"(target <= 10 s for a 100 m run); bare mcap read of this file {bare_read_s(path):.2f} s")

    if not args.no_resim:
        t0 = time.perf_counter()
        rep = resimulate(TelemetryFile(args.file))
        total = sum(rep.compared.values())
        verdict = "identical" if rep.identical else f"DIVERGED at {rep.first_divergence or rep.missing}"
        print(f"re-simulation: {total} outputs on {len(rep.compared)} topics compared, {verdict} "
              f"({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()
