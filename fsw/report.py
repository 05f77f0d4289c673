"""`fsw report FILE.mcap --out DIR [--csv TOPIC] [--baseline B.mcap]`: the operator's view of a drive.

Writes DIR/index.html, one self-contained interactive page (see `fsw.report_page`: verdict, trajectory,
timeline, localisation, events, camera thumbnails at faults, timing, CAN; BokehJS inlined so it opens
offline), DIR/summary.json (the figures the page shows, recomputed from the recording and completed by
the run's own summary.json), and one CSV per `--csv` topic. With `--baseline`, the page compares the two
runs. Only the channels the report uses are decoded (see `fsw.report_data`), so a long run reports in
seconds. Exit code 1 when the file is damaged (the damage is printed), 0 otherwise.
"""

from __future__ import annotations

import argparse
import csv
import json
import re
import sys
from pathlib import Path
from typing import Any

from fsw.report_data import RunData, read_run
from fsw.telemetry_file import TelemetryFile


def write_csv(rows: list[dict[str, Any]], path: Path) -> None:
    columns: list[str] = []
    for row in rows:
        for k in row:
            if k not in columns:
                columns.append(k)
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns)
        writer.writeheader()
        writer.writerows(rows)


def csv_name(topic: str) -> str:
    """The CSV file of a topic: `/counter/count` -> `counter_count.csv`."""
    return re.sub(r"[^A-Za-z0-9]+", "_", topic).strip("_") + ".csv"


def write_csvs(run: RunData, topics: list[str], out: Path) -> list[str]:
    names = []
    for topic in topics:
        name = csv_name(topic)
        write_csv(run.rows.get(topic, []), out / name)
        names.append(name)
    return names


def make_report(file: str | Path, out: str | Path, csv_topics: list[str] | None = None,
                baseline: str | Path | None = None) -> dict[str, Any]:
    """Write the report of `file` (compared with `baseline` when given) into `out`; returns its summary
    (with `verdict`, `messages_in_file`, `recovered`, `damage`, `topics`)."""
    from fsw.report_page import render_page  # Bokeh is the report's own dependency

    out = Path(out)
    topics = list(csv_topics or [])
    if baseline is not None:
        TelemetryFile(baseline)  # a baseline that is not a recording is refused before any work
    run = read_run(file, set(topics))
    for topic in topics:  # refuse a wrong topic before writing anything
        if topic not in run.counts:
            raise ValueError(f"--csv {topic}: no such topic in {file} (topics: {', '.join(sorted(run.counts))})")
    other = read_run(baseline, thumbnails=False) if baseline is not None else None
    out.mkdir(parents=True, exist_ok=True)
    csvs = write_csvs(run, topics, out)
    summary = dict(run.summary)
    summary["verdict"] = run.verdict
    if other is not None:
        summary["baseline"] = {"file": str(other.source), "verdict": other.verdict,
                               "distance_m": other.summary.get("distance_m"),
                               "final_position_error_m": other.summary.get("final_position_error_m")}
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    (out / "index.html").write_text(render_page(run, other, csvs))
    return summary


def main(args: argparse.Namespace) -> int:
    summary = make_report(args.file, args.out, args.csv, getattr(args, "baseline", None))
    print(f"report: {Path(args.out) / 'index.html'}")
    verdict = summary["verdict"]
    print(f"verdict: {'PASSED' if verdict['passed'] else 'FAILED'}: {'; '.join(verdict['reasons'])}")
    if summary["recovered"]:
        print(f"file was damaged: recovered {summary['messages_in_file']} messages ({summary['recovery_note']})")
    for line in summary["damage"]:
        print(line, file=sys.stderr)
    return 1 if summary["damage"] else 0
