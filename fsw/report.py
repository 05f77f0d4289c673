"""`fsw report FILE.mcap --out DIR`: the operator's view of a drive — summary, plots, one HTML page, CSV.

Plots: trajectory (truth against estimate, covariance ellipses, rocks), position error over time, slip
(true and estimated), the mode and FDIR timeline, execution time and overruns per component. Only the
channels the report uses are read and decoded (one message in ten; counts come from the file's
statistics), and the plots draw rocks and ellipses as one artist each, so a 100 m run reports in seconds.
"""

from __future__ import annotations

import argparse
import csv
import html
import json
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import msgspec
import numpy as np
from matplotlib.collections import EllipseCollection
from mcap.records import Channel

from fsw.messages import Message, type_name
from fsw.msgs.core import GroupTiming
from fsw.msgs.foxglove import PoseInFrame, SceneUpdate
from fsw.msgs.nav import NavState
from fsw.summary import DETECTIONS, FAULTS, MISSION, MODE, NAV_POSE, STOPS, TRUTH_POSE, MissionProbe
from fsw.telemetry_file import TelemetryFile


@dataclass
class ReportData:
    """What the plots need, gathered in one pass over the file."""

    probe: MissionProbe = field(default_factory=MissionProbe)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    nav: list[tuple[float, float, float]] = field(default_factory=list)
    ellipses: list[tuple[float, float, np.ndarray]] = field(default_factory=list)
    rocks: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    nav_slip: list[tuple[float, float]] = field(default_factory=list)
    true_slip: list[tuple[float, float]] = field(default_factory=list)
    exec_mean: dict[str, list[float]] = field(default_factory=lambda: defaultdict(list))
    exec_max: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    overruns: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    rows: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))


def _flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    if isinstance(value, dict):
        for k, v in value.items():
            _flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)) and len(value) <= 16 and all(not isinstance(v, (dict, list)) for v in value):
        for i, v in enumerate(value):
            out[f"{prefix}[{i}]"] = v
    else:
        out[prefix] = json.dumps(value) if isinstance(value, (list, tuple)) else value


# Channels the plots and the summary read, by topic and by message type; the rest (camera images, CAN
# frames, IMU samples, ...: nine messages in ten) is counted from the file's statistics, never decoded.
_REPORT_TOPICS = {TRUTH_POSE, NAV_POSE, MODE, FAULTS, DETECTIONS, STOPS, MISSION}
_REPORT_TYPES = {type_name(t) for t in (NavState, SceneUpdate, GroupTiming)}


def report_channel(channel: Channel, csv_topics: set[str]) -> bool:
    """Whether the report decodes this channel."""
    topic = channel.topic
    return (topic in _REPORT_TOPICS or topic in csv_topics or topic.startswith("/truth/slip")
            or channel.metadata.get("fsw_type", "") in _REPORT_TYPES)


def gather(tf: TelemetryFile, csv_topics: set[str]) -> ReportData:
    """One pass over the channels the report needs. A damaged file has no statistics: every message is
    then read to be counted, and only the needed ones decoded."""
    data = ReportData()
    counts = tf.topic_counts()
    if counts is not None:
        data.counts.update(counts)
    wanted: dict[int, bool] = {}
    select = None if counts is None else (lambda channel: report_channel(channel, csv_topics))
    for channel, seq, log_time, _publish, raw in tf.iter_records(select=select):
        topic = channel.topic
        if counts is None:
            data.counts[topic] += 1
        needed = wanted.get(channel.id)
        if needed is None:
            needed = wanted[channel.id] = channel.message_encoding == "json" and report_channel(channel, csv_topics)
        if not needed:
            continue
        msg = tf.decode_record(None, channel, seq, log_time, raw)
        if msg is None:
            continue
        t = log_time * 1e-9
        data.probe.record(topic, msg)
        if topic in csv_topics:
            row: dict[str, Any] = {"log_time_s": t}
            _flatten("", msgspec.to_builtins(msg, enc_hook=lambda o: o.tolist()), row)
            data.rows[topic].append(row)
        _collect(data, topic, t, msg)
    return data


def _collect(data: ReportData, topic: str, t: float, msg: Message) -> None:
    if topic == "/truth/pose" and isinstance(msg, PoseInFrame):
        data.truth.append((t, msg.pose.position.x, msg.pose.position.y))
    elif topic == "/nav/pose" and isinstance(msg, PoseInFrame):
        data.nav.append((t, msg.pose.position.x, msg.pose.position.y))
    elif isinstance(msg, NavState):
        if msg.slip_valid:
            data.nav_slip.append((t, msg.slip))
        if not data.ellipses or t - data.ellipses[-1][0] >= 5.0:
            data.ellipses.append((t, msg.position[0], np.array(msg.position_cov_xy).reshape(2, 2)))
    elif isinstance(msg, SceneUpdate):
        for entity in msg.entities:
            for i, s in enumerate(entity.spheres):
                data.rocks[f"{entity.id}/{i}"] = (s.pose.position.x, s.pose.position.y, s.size.x)
            for d in msg.deletions:
                data.rocks.pop(d.get("id", ""), None)
    elif isinstance(msg, GroupTiming):
        for comp, v in msg.exec_mean_us.items():
            data.exec_mean[comp].append(v)
        for comp, v in msg.exec_max_us.items():
            data.exec_max[comp] = max(data.exec_max[comp], v)
        data.overruns[msg.group] += msg.overruns
    elif topic.startswith("/truth/slip"):
        value = getattr(msg, "slip", getattr(msg, "ratio", None))
        if isinstance(value, (int, float)):
            data.true_slip.append((t, float(value)))


def _save(fig: Any, path: Path) -> str:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path.name


def plot_trajectory(data: ReportData, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 6))
    if data.rocks:
        rocks = np.array(list(data.rocks.values()), dtype=float)
        ax.add_collection(EllipseCollection(rocks[:, 2], rocks[:, 2], np.zeros(len(rocks)), units="xy",
                                            offsets=rocks[:, :2], offset_transform=ax.transData,
                                            facecolors="saddlebrown", alpha=0.5, linewidths=0))
    if data.truth:
        truth = np.array(data.truth)
        ax.plot(truth[:, 1], truth[:, 2], "k-", lw=1.5, label="truth")
    if data.nav:
        nav = np.array(data.nav)
        ax.plot(nav[:, 1], nav[:, 2], "C0--", lw=1.2, label="estimate")
        _add_covariance_ellipses(ax, nav, data.ellipses)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east (m)")
    ax.set_ylabel("north (m)")
    ax.set_title("Trajectory: truth vs estimate (3-sigma ellipses), rocks")
    if ax.get_legend_handles_labels()[0]:
        ax.legend(loc="best")
    ax.grid(alpha=0.3)
    return _save(fig, out / "trajectory.png")


def _add_covariance_ellipses(ax: Any, nav: np.ndarray, ellipses: list[tuple[float, float, np.ndarray]]) -> None:
    """3-sigma ellipses of the position covariance, each at the estimate nearest in time, as one artist."""
    kept = [(t, cov) for t, _, cov in ellipses if np.all(np.isfinite(cov))]
    if not kept:
        return
    times = np.array([t for t, _ in kept])
    vals, vecs = np.linalg.eigh(np.array([cov for _, cov in kept]))
    vals = np.clip(vals, 0.0, None)
    after = np.clip(np.searchsorted(nav[:, 0], times), 0, len(nav) - 1)
    before = np.clip(after - 1, 0, len(nav) - 1)
    nearest = np.where(np.abs(nav[before, 0] - times) <= np.abs(nav[after, 0] - times), before, after)
    angles = np.degrees(np.arctan2(vecs[:, 1, 1], vecs[:, 0, 1]))
    ax.add_collection(EllipseCollection(6 * np.sqrt(vals[:, 1]), 6 * np.sqrt(vals[:, 0]), angles, units="xy",
                                        offsets=nav[nearest, 1:3], offset_transform=ax.transData,
                                        facecolors="none", edgecolors="C0", alpha=0.6))


def plot_error(data: ReportData, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 3))
    errors = data.probe.position_errors()
    if errors:
        ax.plot([t for t, _ in errors], [e for _, e in errors], "C3-")
    ax.set_xlabel("time (s)")
    ax.set_ylabel("position error (m)")
    ax.set_title("Localisation error against truth")
    ax.grid(alpha=0.3)
    return _save(fig, out / "position_error.png")


def plot_slip(data: ReportData, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 3))
    if data.true_slip:
        ax.plot(*zip(*data.true_slip, strict=True), "k-", label="true slip")
    if data.nav_slip:
        ax.plot(*zip(*data.nav_slip, strict=True), "C1.", ms=3, label="estimated slip")
    ax.axhline(0.4, color="C3", ls=":", label="40% limit")
    ax.set_ylim(-0.1, 1.05)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("slip ratio")
    ax.set_title("Slip")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    return _save(fig, out / "slip.png")


def plot_timeline(data: ReportData, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 3))
    probe = data.probe
    end = max([t for t, _, _ in data.truth] + [1.0])
    modes = probe.modes
    for i, m in enumerate(modes):
        t1 = modes[i + 1]["t"] if i + 1 < len(modes) else end
        ax.barh(2, t1 - m["t"], left=m["t"], color=f"C{i % 10}", alpha=0.6)
        ax.text(m["t"], 2.3, f"{m['mode']}/{m['navigation']}", fontsize=7)
    for f in probe.faults.values():
        t1 = f["end_s"] if f["end_s"] is not None else end
        ax.barh(1, t1 - f["start_s"], left=f["start_s"], color="C3", alpha=0.5)
        ax.text(f["start_s"], 1.3, f["kind"], fontsize=7)
    for d in probe.detections:
        ax.plot(d["t"], 0, "kv")
        ax.text(d["t"], -0.35, d["response"], fontsize=7, rotation=30)
    for s in probe.stops:
        ax.axvline(s["t"], color="C3", lw=0.8, ls="--")
    ax.set_yticks([0, 1, 2], ["FDIR", "faults", "mode"])
    ax.set_xlim(0, end)
    ax.set_ylim(-0.8, 2.8)
    ax.set_xlabel("time (s)")
    ax.set_title("Modes, injected faults, FDIR detections (dashed: stops)")
    return _save(fig, out / "timeline.png")


def plot_timing(data: ReportData, out: Path) -> str:
    fig, ax = plt.subplots(figsize=(7, 3.5))
    comps = sorted(data.exec_mean, key=lambda c: -float(np.mean(data.exec_mean[c])))
    means = [float(np.mean(data.exec_mean[c])) for c in comps]
    maxes = [data.exec_max[c] for c in comps]
    y = np.arange(len(comps))
    ax.barh(y, maxes, color="C1", alpha=0.4, label="max")
    ax.barh(y, means, color="C0", label="mean")
    ax.set_yticks(y, comps)
    ax.set_xscale("log") if means and max(maxes) > 100 * max(min(means), 1e-3) else None
    ax.set_xlabel("execution time per step (us)")
    overruns = ", ".join(f"{g}: {n}" for g, n in data.overruns.items() if n) or "none"
    ax.set_title(f"Execution time per component (overruns: {overruns})")
    ax.legend(loc="lower right")
    return _save(fig, out / "timing.png")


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


def write_html(summary: dict[str, Any], images: list[str], csvs: list[str], out: Path, source: str) -> Path:
    keys = ["scenario", "seed", "sim_time_s", "distance_m", "final_position_error_m", "position_error_pct",
            "max_position_error_m", "goal_reached", "collisions", "messages_in_file", "recovered"]
    rows = "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(summary.get(k)))}</td></tr>" for k in keys)
    none = "<li>none</li>"
    faults = "".join(f"<li>{html.escape(f['kind'])}: detected={f['detected']} latency={f['detection_latency_s']} s "
                     f"response={html.escape(str(f['response']))}</li>" for f in summary["faults_detected"]) or none
    stops = "".join(f"<li>t={s['t']:.2f} s: {html.escape(s['reason'])}</li>" for s in summary["stops"]) or none
    modes = "".join(f"<li>t={m['t']:.2f} s: {html.escape(m['mode'])} / {html.escape(m['navigation'])} "
                    f"({html.escape(m['cause'])})</li>" for m in summary["mode_timeline"]) or none
    figs = "".join(f'<figure><img src="{name}" alt="{name}"><figcaption>{name}</figcaption></figure>'
                   for name in images)
    links = "".join(f'<li><a href="{name}">{name}</a></li>' for name in csvs) or "<li>none requested</li>"
    page = f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>Drive report: {html.escape(str(summary.get('scenario')))}</title>
<link rel="icon" href="data:,">
<style>body{{font-family:sans-serif;max-width:1000px;margin:2em auto}}table{{border-collapse:collapse}}
th,td{{border:1px solid #ccc;padding:4px 8px;text-align:left}}img{{max-width:100%}}figure{{margin:1em 0}}</style>
</head><body>
<h1>Drive report</h1><p>from <code>{html.escape(source)}</code></p>
<table id="summary">{rows}</table>
<h2>Faults and detection</h2><ul id="faults">{faults}</ul>
<h2>Stops</h2><ul id="stops">{stops}</ul>
<h2>Modes</h2><ul id="modes">{modes}</ul>
<h2>Plots</h2>{figs}
<h2>CSV</h2><ul>{links}</ul>
</body></html>
"""
    path = out / "index.html"
    path.write_text(page)
    return path


def make_report(file: str | Path, out: str | Path, csv_topics: list[str] | None = None) -> dict[str, Any]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    tf = TelemetryFile(file)
    data = gather(tf, set(csv_topics or []))
    summary = data.probe.summary()
    run = tf.metadata().get("run", {}) if tf.seekable else {}
    summary.update({"scenario": run.get("label", ""), "seed": run.get("seed"),
                    "sim_time_s": round(max([t for t, _, _ in data.truth] + [0.0]), 3),
                    "messages_in_file": sum(data.counts.values()), "recovered": tf.stats.recovered,
                    "recovery_note": tf.stats.stopped_reason, "topics": dict(data.counts)})
    images = [plot_trajectory(data, out), plot_error(data, out), plot_slip(data, out), plot_timeline(data, out),
              plot_timing(data, out)]
    csvs = []
    for topic in csv_topics or []:
        if topic not in data.counts:
            raise ValueError(f"--csv {topic}: no such topic in {file} (topics: {', '.join(sorted(data.counts))})")
        name = re.sub(r"[^A-Za-z0-9]+", "_", topic).strip("_") + ".csv"
        write_csv(data.rows.get(topic, []), out / name)
        csvs.append(name)
    (out / "summary.json").write_text(json.dumps(summary, indent=2, default=str) + "\n")
    write_html(summary, images, csvs, out, str(file))
    return summary


def main(args: argparse.Namespace) -> int:
    summary = make_report(args.file, args.out, args.csv)
    print(f"report: {Path(args.out) / 'index.html'}")
    if summary["recovered"]:
        print(f"file was damaged: recovered {summary['messages_in_file']} messages ({summary['recovery_note']})")
    return 0
