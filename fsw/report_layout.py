"""Layout of the report's plots, as pure functions: timeline lanes whose labels never overlap, and the
trajectory's view fitted to the drive at equal scale."""

from __future__ import annotations

import itertools
import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

LABEL_CHAR_PX = 6.5
"""Width of one label character (10 px sans-serif), for the time a label spans on the timeline."""
LABEL_GAP_PX = 8.0


@dataclass(frozen=True)
class TimelineItem:
    """One thing on the timeline: an interval (end > start) or an instant (end == start), with its short
    label and the detail its tooltip shows. `lane` groups items (mode, navigation, faults, ...)."""

    lane: str
    start: float
    end: float
    label: str
    detail: str
    kind: str = "interval"


@dataclass(frozen=True)
class PlacedItem:
    """A timeline item in its row; `extent` is where its bar or marker and its label end (seconds)."""

    item: TimelineItem
    row: int
    extent: float


def label_seconds(label: str, seconds_per_px: float) -> float:
    """The time a label spans on the axis, gap included."""
    return (len(label) * LABEL_CHAR_PX + LABEL_GAP_PX) * seconds_per_px


def assign_rows(items: Sequence[TimelineItem], seconds_per_px: float) -> list[PlacedItem]:
    """Each item in the first row of its lane where it and its label fit after the previous item (greedy
    interval partitioning in start order): within a row, no bar, marker or label overlaps another."""
    placed: list[PlacedItem] = []
    for lane in dict.fromkeys(item.lane for item in items):
        row_ends: list[float] = []
        for item in sorted((i for i in items if i.lane == lane), key=lambda i: (i.start, i.end)):
            extent = max(item.end, item.start + label_seconds(item.label, seconds_per_px))
            row = next((k for k, end in enumerate(row_ends) if end <= item.start), len(row_ends))
            if row == len(row_ends):
                row_ends.append(extent)
            else:
                row_ends[row] = extent
            placed.append(PlacedItem(item, row, extent))
    return placed


def overlapping(placed: Sequence[PlacedItem]) -> list[tuple[PlacedItem, PlacedItem]]:
    """Pairs of items in the same lane and row whose extents overlap (empty for a good layout)."""
    out = []
    by_row: dict[tuple[str, int], list[PlacedItem]] = {}
    for p in placed:
        by_row.setdefault((p.item.lane, p.row), []).append(p)
    for row in by_row.values():
        row.sort(key=lambda p: p.item.start)
        out += [(a, b) for a, b in itertools.pairwise(row) if b.item.start < a.extent]
    return out


def timeline_items(summary: dict[str, Any], end_s: float) -> list[TimelineItem]:
    """Modes, navigation modes, injected faults, FDIR detections and stops of a run summary."""
    items: list[TimelineItem] = []
    modes = list(summary.get("mode_timeline") or [])
    for lane, key in (("mode", "mode"), ("navigation", "navigation")):
        changes = [m for i, m in enumerate(modes) if i == 0 or m.get(key) != modes[i - 1].get(key)]
        for i, m in enumerate(changes):
            t1 = float(changes[i + 1]["t"]) if i + 1 < len(changes) else end_s
            items.append(TimelineItem(lane, float(m["t"]), max(t1, float(m["t"])), str(m.get(key, "")),
                                      f"{m.get(key, '')} at {float(m['t']):.2f} s: {m.get('cause', '')}"))
    for f in summary.get("faults_injected") or []:
        end = float(f["end_s"]) if f.get("end_s") is not None else end_s
        target = f" ({f['target']})" if f.get("target") else ""
        items.append(TimelineItem("faults", float(f["start_s"]), max(end, float(f["start_s"])),
                                  f"{f['kind']}{target}",
                                  f"{f.get('id', '')}: {f['kind']}{target} {float(f['start_s']):.2f}-"
                                  f"{'end' if f.get('end_s') is None else f'{end:.2f}'} s"))
    for d in summary.get("detections") or []:
        items.append(TimelineItem("detections", float(d["t"]), float(d["t"]),
                                  f"{d.get('monitor', '')} → {d.get('response', '')}",
                                  f"{float(d['t']):.2f} s {d.get('monitor', '')} ({d.get('fault_kind', '')}) → "
                                  f"{d.get('response', '')}: {d.get('cause', '')}", kind="instant"))
    for s in summary.get("stops") or []:
        label = str(s.get("kind") or s.get("reason", ""))
        items.append(TimelineItem("stops", float(s["t"]), float(s["t"]), label[:48],
                                  f"{float(s['t']):.2f} s by {s.get('source', '')}: {s.get('reason', '')}",
                                  kind="instant"))
    return items


Bounds = tuple[float, float, float, float]
"""(x min, x max, y min, y max) in metres."""


def drive_bounds(paths: Iterable[Sequence[tuple[float, float]]], frame_width: int, frame_height: int,
                 pad_fraction: float = 0.08, min_span_m: float = 2.0) -> Bounds:
    """The view of the trajectory plot: the bounding box of the drive (all points of `paths`), padded,
    at least `min_span_m` across, widened along one axis so one metre is as long on both axes of a
    `frame_width` x `frame_height` pixel frame."""
    xs = [p[0] for path in paths for p in path if math.isfinite(p[0]) and math.isfinite(p[1])]
    ys = [p[1] for path in paths for p in path if math.isfinite(p[0]) and math.isfinite(p[1])]
    if not xs:
        xs, ys = [0.0], [0.0]
    if frame_width <= 0 or frame_height <= 0:
        raise ValueError(f"drive_bounds: frame must be positive, got {frame_width} x {frame_height} px")
    cx, cy = (min(xs) + max(xs)) / 2, (min(ys) + max(ys)) / 2
    width = max(max(xs) - min(xs), min_span_m) * (1 + 2 * pad_fraction)
    height = max(max(ys) - min(ys), min_span_m) * (1 + 2 * pad_fraction)
    aspect = frame_width / frame_height
    if width / height < aspect:
        width = height * aspect
    else:
        height = width / aspect
    return cx - width / 2, cx + width / 2, cy - height / 2, cy + height / 2


def trajectory_frame(paths: Iterable[Sequence[tuple[float, float]]], width: int, min_height: int,
                     max_height: int, min_span_m: float = 2.0) -> tuple[int, int]:
    """Pixel size of the trajectory's frame: `width` wide, as tall as the drive's shape asks (within
    `min_height`..`max_height`), so a long thin drive is not drawn in a mostly empty square."""
    xs = [p[0] for path in paths for p in path if math.isfinite(p[0]) and math.isfinite(p[1])]
    ys = [p[1] for path in paths for p in path if math.isfinite(p[0]) and math.isfinite(p[1])]
    if not xs:
        return width, min_height
    ratio = max(max(ys) - min(ys), min_span_m) / max(max(xs) - min(xs), min_span_m)
    return width, int(min(max(width * ratio, min_height), max_height))
