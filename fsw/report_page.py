"""The operator's report page: one self-contained HTML file (BokehJS inlined, no network needed) with
zoomable, pannable Bokeh plots, and plain HTML for the verdict, tables and camera thumbnails.

Sections, top to bottom: verdict and key figures (and the comparison with a baseline run), trajectory
zoomed to the drive, timeline of modes, faults, detections and stops (labels in rows that never
overlap, details in tooltips), localisation (position error against its 3-sigma bound, NIS of each
sensor against its chi-square band and gate, slip), the event log with a severity filter, camera
thumbnails at fault times, per-component timing and health, CAN counters, damage, CSV exports. Every time
plot shares one time axis, so zooming one zooms all.
"""

from __future__ import annotations

import html
from collections.abc import Sequence
from typing import Any

import numpy as np
from bokeh.core.validation import silenced
from bokeh.core.validation.warnings import MISSING_RENDERERS
from bokeh.embed import file_html
from bokeh.layouts import column
from bokeh.models import ColumnDataSource, CustomJS, FactorRange, FixedTicker, HoverTool, Range1d
from bokeh.models.annotations import BoxAnnotation, Label, Legend, Span
from bokeh.models.layouts import LayoutDOM
from bokeh.models.widgets import DataTable, Div, HTMLTemplateFormatter, NumberFormatter, Select, TableColumn
from bokeh.palettes import Category10, Category20
from bokeh.plotting import figure
from bokeh.resources import INLINE

from fsw.msgs.core import Severity
from fsw.report_data import RunData, decimate, thin_path
from fsw.report_layout import PlacedItem, assign_rows, drive_bounds, timeline_items, trajectory_frame

MAX_SERIES_POINTS = 3000
MAX_PATH_POINTS = 4000
TRAJECTORY_WIDTH = 860
TRAJECTORY_HEIGHTS = (320, 620)
"""Least and most height of the trajectory's frame (pixels), which follows the drive's shape."""
TIME_PLOT_WIDTH = 1100
TIME_FRAME_WIDTH = 960
TIME_BORDER_LEFT = 100
"""Inner width of the time plots in pixels (the timeline's labels are laid out for it)."""
LANE_COLORS = {"mode": "#4c78a8", "navigation": "#72b7b2", "faults": "#e45756", "detections": "#f58518",
               "stops": "#b279a2"}
TOOLS = "pan,wheel_zoom,box_zoom,reset,save"

_TEMPLATE = """
{% block postamble %}
<style>
body{font-family:system-ui,-apple-system,"Segoe UI",Roboto,sans-serif;margin:0 auto;max-width:1180px;
  padding:0 16px 48px;color:#222;background:#fafafa}
h1{font-size:1.5em;margin:.6em 0 .2em} h2{font-size:1.2em;margin:1.6em 0 .4em;border-bottom:1px solid #ddd}
nav{position:sticky;top:0;background:#fafafa;padding:6px 0;z-index:10;font-size:.9em;border-bottom:1px solid #eee}
nav a{margin-right:12px;color:#2a5d9f;text-decoration:none}
.verdict{padding:12px 16px;border-radius:6px;margin:8px 0;color:#fff}
.verdict.passed{background:#2e7d32}.verdict.failed{background:#c62828}
.verdict b{font-size:1.4em;margin-right:12px}.verdict ul{margin:6px 0 0;padding-left:20px}
.verdict small{opacity:.85}
.figures{display:grid;grid-template-columns:repeat(4,1fr);gap:6px;margin:8px 0}
.figures div{background:#fff;border:1px solid #ddd;border-radius:4px;padding:4px 8px}
.figures span{display:block;font-size:.75em;color:#666}.figures b{font-size:1.05em}
table.t{border-collapse:collapse;font-size:.9em;margin:6px 0}
table.t th,table.t td{border:1px solid #ddd;padding:3px 8px;text-align:left}
table.t td.n{text-align:right;font-variant-numeric:tabular-nums}
table.t tr.bad td{background:#fdecea}
.thumbs{display:flex;flex-wrap:wrap;gap:12px}
.thumbs figure{margin:0;background:#fff;border:1px solid #ddd;padding:6px;font-size:.8em}
.thumbs img{display:block;width:192px;image-rendering:auto}
.muted{color:#777;font-size:.9em} code{font-size:.9em}
</style>
{% endblock %}
{% block contents %}
{{ header }}
{{ verdict }}
{{ comparison }}
<h2 id="trajectory">Trajectory</h2>
{{ embed(roots.trajectory) }}
<h2 id="timeline">Timeline</h2>
<p class="muted">Rows of each lane hold labels that do not overlap; hover for details. All time plots
share one time axis: zoom or pan one, the others follow.</p>
{{ embed(roots.timeline) }}
<h2 id="localisation">Localisation</h2>
{{ embed(roots.localisation) }}
<h2 id="events">Event log</h2>
{{ embed(roots.events) }}
<h2 id="thumbnails">Camera at fault times</h2>
{{ thumbnails }}
<h2 id="timing">Timing and health</h2>
{{ components }}
{{ embed(roots.timing) }}
<h2 id="can">CAN</h2>
{{ can_table }}
{{ embed(roots.can) }}
<h2 id="files">Recording</h2>
{{ files }}
{% endblock %}
"""


def esc(value: Any) -> str:
    return html.escape(str(value))


def fmt(value: Any, digits: int = 3) -> str:
    """A figure for a table: floats rounded, None as a dash."""
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{digits}g}" if abs(value) < 1e-3 and value != 0 else f"{round(value, digits):g}"
    return str(value)


# -- figures and verdict -------------------------------------------------------------------------------


def key_figures(run: RunData) -> list[tuple[str, Any]]:
    """The figures an operator compares first, from the run's summary."""
    s = run.summary
    faults = s.get("faults_detected") or []
    components = s.get("components") or {}
    not_ok = [n for n, c in components.items() if str(c.get("state", "OK")) not in ("OK", "DISABLED")]
    latencies = [float(f["detection_latency_s"]) for f in faults if f.get("detection_latency_s") is not None]
    published = s.get("messages_published")
    lost = s.get("messages_lost")
    if lost is None and published is not None:
        lost = int(published) - int(s.get("messages_excluded") or 0) - int(s.get("messages_logged") or 0)
    return [
        ("scenario", s.get("scenario")), ("seed", s.get("seed")), ("sim time (s)", s.get("sim_time_s")),
        ("wall time (s)", s.get("wall_time_s")), ("distance (m)", s.get("distance_m")),
        ("goal reached", s.get("goal_reached")), ("goal distance (m)", s.get("goal_distance_m")),
        ("final position error (m)", s.get("final_position_error_m")),
        ("position error (% of distance)", s.get("position_error_pct")),
        ("max position error (m)", s.get("max_position_error_m")), ("collisions", s.get("collisions")),
        ("stops", len(s.get("stops") or [])), ("mode changes", max(len(s.get("mode_timeline") or []) - 1, 0)),
        ("faults injected", len(s.get("faults_injected") or [])),
        ("faults detected", sum(1 for f in faults if f.get("detected"))),
        ("mean detection latency (s)", round(float(np.mean(latencies)), 3) if latencies else None),
        ("components not OK", ", ".join(not_ok) or "none"), ("deadline misses", s.get("deadline_misses")),
        ("messages in file", s.get("messages_in_file")), ("messages lost", lost),
        ("warnings and worse", sum(1 for e in run.events if e.rank >= Severity.WARNING_LO)),
    ]


def verdict_html(run: RunData) -> str:
    v = run.verdict
    passed = bool(v.get("passed"))
    reasons = "".join(f"<li>{esc(r)}</li>" for r in v.get("reasons", []))
    figures = key_figures(run)
    cells = "".join(f"<div><span>{esc(k)}</span><b>{esc(fmt(val))}</b></div>" for k, val in figures)
    return (f'<div id="verdict" class="verdict {"passed" if passed else "failed"}" data-passed="{str(passed).lower()}">'
            f'<b>{"PASSED" if passed else "FAILED"}</b><small>verdict: {esc(v.get("source", ""))}</small>'
            f'<ul>{reasons}</ul></div><div id="figures" class="figures">{cells}</div>')


def comparison_html(run: RunData, baseline: RunData | None) -> str:
    """Summary figures of the run against the baseline, with differences (A - B) for numbers."""
    if baseline is None:
        return ""
    a, b = dict(key_figures(run)), dict(key_figures(baseline))
    rows = []
    for key in a:
        va, vb = a[key], b.get(key)
        if isinstance(va, (int, float)) and isinstance(vb, (int, float)) and not isinstance(va, bool) \
                and not isinstance(vb, bool):
            diff = fmt(float(va) - float(vb))
        else:
            diff = "" if va == vb else "differs"
        changed = " class='bad'" if diff not in ("", "0") else ""
        rows.append(f"<tr{changed}><th>{esc(key)}</th><td class='n'>{esc(fmt(va))}</td>"
                    f"<td class='n'>{esc(fmt(vb))}</td><td class='n'>{esc(diff)}</td></tr>")
    verdicts = f"<tr><th>verdict</th><td>{_verdict_cell(run)}</td><td>{_verdict_cell(baseline)}</td><td></td></tr>"
    return (f'<h2 id="comparison">Against the baseline</h2><p class="muted">A: <code>{esc(run.source)}</code>, '
            f'B (baseline): <code>{esc(baseline.source)}</code></p><table id="comparison-table" class="t">'
            f'<tr><th>figure</th><th>A</th><th>B</th><th>A − B</th></tr>{verdicts}{"".join(rows)}</table>')


def _verdict_cell(run: RunData) -> str:
    reasons = "; ".join(str(r) for r in run.verdict.get("reasons", []))
    return f"<b>{'PASSED' if run.verdict.get('passed') else 'FAILED'}</b>: {esc(reasons)}"


# -- plots ---------------------------------------------------------------------------------------------


def _time_figure(title: str, x_range: Range1d, height: int, y_label: str, **kwargs: Any) -> Any:
    """A plot on the shared time axis; the same inner width and left border for all, so they line up."""
    fig = figure(title=title, x_range=x_range, frame_width=TIME_FRAME_WIDTH, height=height, tools=TOOLS,
                 active_scroll="wheel_zoom", x_axis_label="time (s)", y_axis_label=y_label,
                 min_border_left=TIME_BORDER_LEFT, **kwargs)
    fig.toolbar.logo = None
    return fig


def _mark_faults_and_stops(fig: Any, run: RunData) -> None:
    """Faults' starts (dotted red) and stops (dashed purple) as vertical lines."""
    for f in run.summary.get("faults_injected") or []:
        fig.add_layout(Span(location=float(f["start_s"]), dimension="height", line_color="#e45756",
                            line_dash="dotted", line_width=1))
    for s in run.summary.get("stops") or []:
        fig.add_layout(Span(location=float(s["t"]), dimension="height", line_color="#b279a2",
                            line_dash="dashed", line_width=1.5))


def trajectory_plot(run: RunData, baseline: RunData | None) -> Any:
    """Truth and estimate (and the baseline's), zoomed to the drive at equal scale, with rocks near it,
    the goal, waypoints, fault starts and stops."""
    truth, nav = thin_path(run.truth, MAX_PATH_POINTS), thin_path(run.nav, MAX_PATH_POINTS)
    paths = [truth[:, 1:3].tolist(), nav[:, 1:3].tolist()]
    other_truth = other_nav = np.zeros((0, 3))
    if baseline is not None:
        other_truth, other_nav = thin_path(baseline.truth, MAX_PATH_POINTS), thin_path(baseline.nav, MAX_PATH_POINTS)
        paths += [other_truth[:, 1:3].tolist(), other_nav[:, 1:3].tolist()]
    width, height = trajectory_frame(paths, TRAJECTORY_WIDTH, *TRAJECTORY_HEIGHTS)
    x0, x1, y0, y1 = drive_bounds(paths, width, height)
    fig = figure(title="Trajectory: truth and estimate (zoomed to the drive; scroll to zoom out)",
                 frame_width=width, frame_height=height, x_range=Range1d(start=x0, end=x1),
                 y_range=Range1d(start=y0, end=y1),
                 tools=TOOLS, active_scroll="wheel_zoom", x_axis_label="east (m)", y_axis_label="north (m)",
                 name="trajectory")
    fig.toolbar.logo = None
    rocks = [r for r in run.rocks.values()
             if x0 - 2 <= r[0] <= x1 + 2 and y0 - 2 <= r[1] <= y1 + 2]
    if rocks:
        arr = np.asarray(rocks)
        fig.circle(arr[:, 0], arr[:, 1], radius=arr[:, 2] / 2, color="saddlebrown", alpha=0.45,
                   legend_label="rocks")
    if baseline is not None:
        fig.line(other_truth[:, 1], other_truth[:, 2], color="#999", line_width=2, legend_label="B truth")
        fig.line(other_nav[:, 1], other_nav[:, 2], color="#999", line_dash="dashed", legend_label="B estimate")
    truth_src = ColumnDataSource({"t": truth[:, 0], "x": truth[:, 1], "y": truth[:, 2]})
    r_truth = fig.line("x", "y", source=truth_src, color="black", line_width=2, legend_label="truth")
    fig.line(nav[:, 1], nav[:, 2], color="#1f77b4", line_dash="dashed", line_width=2, legend_label="estimate")
    fig.add_tools(HoverTool(renderers=[r_truth], tooltips=[("t", "@t{0.0} s"), ("x, y", "@x{0.00}, @y{0.00} m")],
                            mode="mouse"))
    if run.waypoints:
        wp = np.asarray(run.waypoints)
        fig.scatter(wp[:, 0], wp[:, 1], marker="diamond", size=11, color="#4c78a8", legend_label="waypoints")
    if run.goal is not None:
        gx, gy, tol = run.goal
        fig.circle([gx], [gy], radius=max(tol, 0.05), fill_alpha=0.15, color="#2e7d32", legend_label="goal")
        fig.scatter([gx], [gy], marker="star", size=16, color="#2e7d32", legend_label="goal")
    _mark_points(fig, truth, [float(f["start_s"]) for f in run.summary.get("faults_injected") or []],
                 [str(f["kind"]) for f in run.summary.get("faults_injected") or []], "triangle", "#e45756", "fault")
    _mark_points(fig, truth, [float(s["t"]) for s in run.summary.get("stops") or []],
                 [str(s.get("reason", "")) for s in run.summary.get("stops") or []], "square_x", "#b279a2", "stop")
    fig.legend.click_policy = "hide"
    fig.add_layout(fig.legend[0], "right")
    return fig


def _mark_points(fig: Any, truth: np.ndarray, times: list[float], labels: list[str], marker: str, color: str,
                 name: str) -> None:
    """Markers on the true path at the given times, with a tooltip naming what happened."""
    if not times or len(truth) == 0:
        return
    index = np.clip(np.searchsorted(truth[:, 0], times), 0, len(truth) - 1)
    src = ColumnDataSource({"x": truth[index, 1], "y": truth[index, 2], "t": times, "what": labels})
    r = fig.scatter("x", "y", source=src, marker=marker, size=13, color=color, line_color="black",
                    legend_label=name + "s")
    fig.add_tools(HoverTool(renderers=[r], tooltips=[(name, "@what"), ("t", "@t{0.00} s")]))


def timeline_plot(run: RunData, x_range: Range1d, span_s: float) -> Any:
    """Lanes of modes, navigation, faults, detections and stops; each lane split into as many rows as its
    labels need so none overlaps another; full details in tooltips."""
    end = run.end_s
    seconds_per_px = span_s / TIME_FRAME_WIDTH
    placed = assign_rows(timeline_items(run.summary, end), seconds_per_px)
    lanes = [lane for lane in LANE_COLORS if any(p.item.lane == lane for p in placed)] or ["mode"]
    rows_of = {lane: 1 + max([p.row for p in placed if p.item.lane == lane], default=0) for lane in lanes}
    base: dict[str, int] = {}
    y = 0
    for lane in reversed(lanes):
        base[lane] = y
        y += rows_of[lane]
    height = 70 + 24 * y
    fig = _time_figure("Modes, faults, FDIR detections and stops", x_range, height, "", name="timeline",
                       y_range=Range1d(start=-0.6, end=y - 0.4))
    ticks = [base[lane] + (rows_of[lane] - 1) / 2 for lane in lanes]
    fig.yaxis.ticker = FixedTicker(ticks=ticks)
    fig.yaxis.major_label_overrides = {t: lane for t, lane in zip(ticks, lanes, strict=True)}
    fig.ygrid.grid_line_color = None
    for lane in lanes:
        if base[lane] > 0:
            fig.add_layout(Span(location=base[lane] - 0.5, dimension="width", line_color="#ccc"))
    intervals = [p for p in placed if p.item.kind == "interval"]
    instants = [p for p in placed if p.item.kind == "instant"]
    hover = []
    if intervals:
        src = _timeline_source(intervals, base, rows_of)
        hover.append(fig.quad(left="start", right="end", bottom="bottom", top="top", source=src, color="color",
                              alpha=0.55, line_color="white"))
        fig.text(x="start", y="row", text="label", source=src, text_font_size="10px", text_baseline="middle",
                 x_offset=3)
    if instants:
        src = _timeline_source(instants, base, rows_of)
        hover.append(fig.scatter(x="start", y="row", source=src, marker="inverted_triangle", size=11,
                                 color="color"))
        fig.text(x="start", y="row", text="label", source=src, text_font_size="10px", text_baseline="middle",
                 x_offset=8)
    if hover:
        fig.add_tools(HoverTool(renderers=hover, tooltips=[("", "@detail")]))
    return fig


def _timeline_source(placed: Sequence[PlacedItem], base: dict[str, int], rows_of: dict[str, int]) -> ColumnDataSource:
    """Row 0 of a lane at its top, so the earliest items read first."""
    rows = [base[p.item.lane] + rows_of[p.item.lane] - 1 - p.row for p in placed]
    return ColumnDataSource({
        "start": [p.item.start for p in placed], "end": [p.item.end for p in placed], "row": rows,
        "bottom": [r - 0.38 for r in rows], "top": [r + 0.38 for r in rows],
        "label": [p.item.label for p in placed], "detail": [p.item.detail for p in placed],
        "color": [LANE_COLORS.get(p.item.lane, "#888") for p in placed]})


def localisation_plots(run: RunData, baseline: RunData | None, x_range: Range1d) -> list[Any]:
    """Position error against the filter's own 3-sigma, NIS per sensor with its bounds, and slip."""
    err = _time_figure("Position error against truth, and the filter's 3σ (√(Pxx+Pyy))", x_range, 260,
                       "metres", name="error")
    t, e = decimate(run.probe.position_errors(), MAX_SERIES_POINTS)
    err.line(t, e, color="#d62728", line_width=1.5, legend_label="error")
    ts, sd = decimate(run.nav_std, MAX_SERIES_POINTS)
    err.line(ts, 3 * sd, color="#1f77b4", line_dash="dashed", legend_label="3σ")
    if baseline is not None:
        tb, eb = decimate(baseline.probe.position_errors(), MAX_SERIES_POINTS)
        err.line(tb, eb, color="#999", line_width=1.5, legend_label="B error")
    _mark_faults_and_stops(err, run)
    err.legend.location = "top_left"
    err.legend.click_policy = "hide"
    plots = [err]
    for channel, bounds in run.nis_bounds.items():
        fig = _time_figure(f"NIS of {bounds.sensor} updates ({bounds.dof} dof): 95 % band "
                           f"{bounds.low:.2f}–{bounds.high:.2f}, gate {bounds.gate:.1f}", x_range, 240, "NIS",
                           y_axis_type="log", name=f"nis_{channel}")
        fig.add_layout(BoxAnnotation(bottom=bounds.low, top=bounds.high, fill_color="#2ca02c", fill_alpha=0.12))
        fig.add_layout(Span(location=bounds.gate, dimension="width", line_color="#d62728", line_dash="dashed",
                            line_width=1.5))
        tn, vn = decimate(run.nis.get(channel, []), MAX_SERIES_POINTS)
        if len(tn):
            src = ColumnDataSource({"t": tn, "nis": np.maximum(vn, 1e-3)})
            r = fig.scatter("t", "nis", source=src, size=3, color="#1f77b4", legend_label="NIS")
            fig.add_tools(HoverTool(renderers=[r], tooltips=[("t", "@t{0.00} s"), ("NIS", "@nis{0.00}")]))
        rejected = [(t0, n) for t0, sensor, n in run.rejections
                    if sensor.startswith(bounds.sensor.split()[0][:4]) or bounds.sensor.startswith(sensor)]
        if rejected:
            arr = np.asarray(rejected)
            fig.scatter(arr[:, 0], np.maximum(arr[:, 1], 1e-3), marker="x", size=9, color="#d62728",
                        legend_label="rejected")
        low = float(np.min(vn)) if len(vn) else bounds.low
        fig.y_range.start, fig.y_range.end = max(min(low / 2, bounds.low / 2), 1e-3), max(bounds.gate * 20, 100.0)
        _mark_faults_and_stops(fig, run)
        if fig.legend:
            fig.legend.location = "top_left"
        plots.append(fig)
    slip = _time_figure("Wheel slip: true and estimated", x_range, 220, "slip ratio", name="slip")
    t1, v1 = decimate(run.true_slip, MAX_SERIES_POINTS)
    if len(t1):
        slip.line(t1, v1, color="black", legend_label="true slip")
    t2, v2 = decimate(run.nav_slip, MAX_SERIES_POINTS)
    if len(t2):
        slip.scatter(t2, v2, size=3, color="#ff7f0e", legend_label="estimated slip")
    _mark_faults_and_stops(slip, run)
    if slip.legend:
        slip.legend.location = "top_left"
    plots.append(slip)
    return plots


SEVERITY_OPTIONS: list[str | tuple[Any, str]] = [
    (str(int(s)), f"{s.name} and above" if s > 0 else "all severities") for s in Severity]
"""The filter's choices: value the lowest severity rank shown."""


def events_widgets(run: RunData) -> Any:
    """The event log as a table, with a severity filter (at least the chosen severity) run in the browser."""
    rows = run.events
    data: dict[str, list[Any]] = {
        "t": [e.t for e in rows], "severity": [e.severity for e in rows], "rank": [e.rank for e in rows],
        "source": [e.source for e in rows], "event_id": [e.event_id for e in rows],
        "message": [e.message for e in rows]}
    full = ColumnDataSource(data, name="events_all")
    shown = ColumnDataSource({k: list(v) for k, v in data.items()}, name="events_shown")
    count = Div(text=f"{len(rows)} of {len(rows)} events", name="events_count",
                css_classes=["events-count"])
    select = Select(title="Severity", value="0", options=SEVERITY_OPTIONS, width=240, name="severity_filter")
    select.js_on_change("value", CustomJS(args={"full": full, "shown": shown, "count": count}, code="""
        const min = Number(this.value);
        const d = full.data;
        const rank = d['rank'];
        const keep = [];
        for (let i = 0; i < rank.length; i++) { if (rank[i] >= min) { keep.push(i); } }
        const out = {};
        for (const key of Object.keys(d)) { const col = d[key]; out[key] = keep.map((i) => col[i]); }
        shown.data = out;
        count.text = `${keep.length} of ${rank.length} events`;
    """))
    columns = [TableColumn(field="t", title="t (s)", width=70, formatter=NumberFormatter(format="0.00")),
               TableColumn(field="severity", title="severity", width=110),
               TableColumn(field="source", title="source", width=90),
               TableColumn(field="event_id", title="event", width=190),
               TableColumn(field="message", title="message", width=640,  # hover shows a long message whole
                           formatter=HTMLTemplateFormatter(template='<span title="<%- value %>"><%- value %></span>'))]
    table = DataTable(source=shown, columns=columns, width=TIME_PLOT_WIDTH, height=360, index_position=None,
                      reorderable=False, name="events_table")
    return column(select, count, table, name="events")


def timing_plots(run: RunData, x_range: Range1d) -> Any:
    """Per-component execution time: mean and max per step (bars, log scale), and the mean over time."""
    comps = component_rows(run)
    names = [c["name"] for c in comps][::-1]
    bars = figure(title="Execution time per step, per component (µs, log scale)",
                  y_range=FactorRange(factors=names or ["-"]), x_axis_type="log", frame_width=TIME_FRAME_WIDTH,
                  height=60 + 22 * max(len(names), 1), min_border_left=TIME_BORDER_LEFT, tools=TOOLS,
                  name="timing_bars", x_axis_label="µs")
    bars.toolbar.logo = None
    if comps:
        src = ColumnDataSource({"name": names, "mean": [max(c["exec_mean_us"] or 0.1, 0.1) for c in comps][::-1],
                                "max": [max(c["exec_max_us"] or 0.1, 0.1) for c in comps][::-1]})
        r_max = bars.hbar(y="name", left=0.1, right="max", height=0.7, source=src, color="#ff7f0e", alpha=0.45,
                          legend_label="max")
        bars.hbar(y="name", left=0.1, right="mean", height=0.4, source=src, color="#1f77b4", legend_label="mean")
        bars.add_tools(HoverTool(renderers=[r_max], tooltips=[("", "@name"), ("mean", "@mean{0.0} µs"),
                                                              ("max", "@max{0.0} µs")]))
        bars.legend.location = "bottom_right"
    series = _time_figure("Mean execution time per step over time (µs; the six slowest shown, click the legend for "
                          "others)", x_range, 320, "µs",
                          y_axis_type="log", name="timing_series")
    palette = Category20[20]
    items = []
    slowest = set(sorted(run.exec_mean, key=lambda c: -float(np.mean([v for _, v in run.exec_mean[c]])))[:6])
    for k, (comp, points) in enumerate(sorted(run.exec_mean.items())):
        t, v = decimate(points, MAX_SERIES_POINTS)
        r = series.line(t, np.maximum(v, 0.1), color=palette[k % 20], line_width=1.5, visible=comp in slowest)
        items.append((comp, [r]))
    if items:
        series.add_layout(Legend(items=items, click_policy="hide", label_text_font_size="9px"), "right")
    _mark_faults_and_stops(series, run)
    return column(bars, series, name="timing")


def component_rows(run: RunData) -> list[dict[str, Any]]:
    """Each component's state, counters and execution times: summary.json's, else from health reports
    and /fsw/timing."""
    components = run.summary.get("components") or {}
    rows = []
    for name in sorted(set(components) | set(run.exec_mean)):
        entry = components.get(name, {})
        means = [v for _, v in run.exec_mean.get(name, [])]
        rows.append({"name": name, "state": entry.get("state", ""), "steps": entry.get("steps"),
                     "failures": entry.get("failures"), "restarts": entry.get("restarts"),
                     "overruns": entry.get("overruns"),
                     "exec_mean_us": entry.get("exec_mean_us", float(np.mean(means)) if means else None),
                     "exec_max_us": entry.get("exec_max_us", run.exec_max.get(name)),
                     "last_error": entry.get("last_error") or ""})
    return rows


def components_html(run: RunData) -> str:
    rows = []
    for c in component_rows(run):
        bad = " class='bad'" if c["state"] not in ("OK", "DISABLED", "") or c["failures"] else ""
        rows.append(f"<tr{bad}><th>{esc(c['name'])}</th><td>{esc(c['state'])}</td>"
                    + "".join(f"<td class='n'>{esc(fmt(c[k]))}</td>" for k in
                              ("steps", "failures", "restarts", "overruns", "exec_mean_us", "exec_max_us"))
                    + f"<td>{esc(c['last_error'])}</td></tr>")
    overruns = ", ".join(f"{g}: {n}" for g, n in sorted(run.group_overruns.items())) or "none recorded"
    return (f"<p class='muted'>Rate-group overruns: {esc(overruns)}</p><table id='components' class='t'><tr>"
            "<th>component</th><th>state</th><th>steps</th><th>failures</th><th>restarts</th><th>overruns</th>"
            f"<th>mean µs</th><th>max µs</th><th>last error</th></tr>{''.join(rows)}</table>")


def can_plot(run: RunData, x_range: Range1d) -> Any:
    """Each gateway's error counters over time (those not zero at the end, and `rejected`)."""
    fig = _time_figure("CAN gateway counters (cumulative)", x_range, 300, "count", name="can")
    palette = Category10[10]
    items = []
    k = 0
    for gateway, counters in sorted(run.can.items()):
        for name, points in counters.items():
            if name != "rejected" and not (points and points[-1][1] > 0):
                continue
            arr = np.asarray(points)
            r = fig.step(arr[:, 0], arr[:, 1], color=palette[k % 10], line_width=1.5, mode="after")
            items.append((f"{gateway}.{name}", [r]))
            k += 1
    if items:
        fig.add_layout(Legend(items=items, click_policy="hide", label_text_font_size="9px"), "right")
    _mark_faults_and_stops(fig, run)
    return fig


def can_html(run: RunData) -> str:
    if not run.can_final:
        return "<p class='muted'>No CAN gateway telemetry in this recording.</p>"
    gateways = sorted(run.can_final)
    names = [n for n in dict.fromkeys(k for g in gateways for k in run.can_final[g])]
    rows = "".join(f"<tr><th>{esc(n)}</th>" + "".join(f"<td class='n'>{esc(fmt(run.can_final[g].get(n)))}</td>"
                                                      for g in gateways) + "</tr>" for n in names)
    head = "".join(f"<th>{esc(g)}</th>" for g in gateways)
    return (f"<details><summary>Final values of every gateway counter</summary><table id='can-table' class='t'>"
            f"<tr><th>telemetry</th>{head}</tr>{rows}</table></details>")


def thumbnails_html(run: RunData) -> str:
    if not run.thumbnails:
        faults = len(run.summary.get("faults_injected") or [])
        why = "no faults injected" if not faults else "no camera frames recorded near the faults"
        return f"<p class='muted' id='thumbnails-none'>None: {why}.</p>"
    figures = "".join(
        f"<figure class='thumb'><img src='{th.uri}' alt='{esc(th.camera)} at {th.frame_t:.1f} s'>"
        f"<figcaption><b>{esc(th.fault_id)}</b> ({esc(th.fault_kind)}) at {th.fault_t:.2f} s<br>"
        f"{esc(th.camera)}, frame at {th.frame_t:.2f} s</figcaption></figure>" for th in run.thumbnails)
    return f"<div class='thumbs' id='thumbnail-list'>{figures}</div>"


def files_html(run: RunData, csvs: list[str]) -> str:
    damage = "".join(f"<li>{esc(d)}</li>" for d in run.damage) or "<li>none found</li>"
    links = "".join(f'<li><a href="{esc(n)}">{esc(n)}</a></li>' for n in csvs) or "<li>none requested</li>"
    topics = "".join(f"<tr><th>{esc(t)}</th><td class='n'>{n}</td></tr>" for t, n in sorted(run.counts.items()))
    recovered = "<p><b>The file was damaged and recovered:</b> " + esc(run.recovery_note) + "</p>" \
        if run.recovered else ""
    return (f"{recovered}<h3>Damage</h3><ul id='damage'>{damage}</ul><h3>CSV</h3><ul>{links}</ul>"
            f"<details><summary>Messages per topic ({sum(run.counts.values())})</summary>"
            f"<table class='t'>{topics}</table></details>")


def header_html(run: RunData, baseline: RunData | None) -> str:
    links = ["verdict", *(["comparison"] if baseline else []), "trajectory", "timeline", "localisation", "events",
             "thumbnails", "timing", "can", "files"]
    nav = "".join(f'<a href="#{n}">{n}</a>' for n in links)
    against = f" against <code>{esc(baseline.source)}</code>" if baseline else ""
    return (f"<h1>Drive report: {esc(run.label)}</h1><p class='muted'>from <code>{esc(run.source)}</code>"
            f"{against}</p><nav>{nav}</nav>")


def render_page(run: RunData, baseline: RunData | None = None, csvs: Sequence[str] = ()) -> str:
    """The whole report page as HTML text."""
    end = max(run.end_s, baseline.end_s if baseline else 0.0)
    x_range = Range1d(start=0.0, end=end * 1.01, bounds=(0.0, end * 1.01 + 1.0))
    roots: list[LayoutDOM] = [
        trajectory_plot(run, baseline), timeline_plot(run, x_range, end * 1.01),
        column(*localisation_plots(run, baseline, x_range), name="localisation"),
        events_widgets(run), timing_plots(run, x_range), can_plot(run, x_range)]
    variables = {"header": header_html(run, baseline), "verdict": verdict_html(run),
                 "comparison": comparison_html(run, baseline), "thumbnails": thumbnails_html(run),
                 "components": components_html(run), "can_table": can_html(run), "files": files_html(run, list(csvs))}
    title = f"Drive report: {run.label}" + (f" vs {baseline.label}" if baseline else "")
    for fig in roots:
        _note_if_empty(fig)
    with silenced(MISSING_RENDERERS):  # an empty plot says so itself (see `_note_if_empty`)
        page: str = file_html(roots, INLINE, title, template=_TEMPLATE, template_variables=variables)
    return page


def _note_if_empty(model: Any) -> None:
    """A 'no data' label on every plot (in `model`, or its children) that has nothing to draw."""
    for child in getattr(model, "children", []):
        _note_if_empty(child)
    if hasattr(model, "renderers") and not model.renderers:
        model.add_layout(Label(x=10, y=10, x_units="screen", y_units="screen", text="no data in this recording",
                               text_color="#888", text_font_size="12px"))
