"""What the operator's report shows, read from one recording: one pass over the channels it needs.

The report decodes only its channels (poses, modes, faults, detections, stops, events, health, timing,
localisation and CAN telemetry, slip, rocks); counts come from the file's statistics. Periodic counters
(CAN gateways) are decoded once per `COUNTER_PERIOD_S` and the 50 Hz poses and true slip once per
`PATH_PERIOD_S` (the first message of each period, on the same grid for truth and estimate, so the
errors compare like with like), plus each channel's last message: plots show trends, the run's own
summary.json has the exact figures, and a long run reads in seconds. Camera frames are read afterwards,
only around each fault's start, by time through the file's index.

Times are seconds from the start of the run: header stamps for structured messages; for camera frames
(which carry no JSON header) the recording's log time, shifted by the offset between log time and header
stamps seen on the structured channels (zero unless the recording uses a mission epoch).
"""

from __future__ import annotations

import base64
import bisect
import itertools
import json
import math
import tomllib
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import msgspec
import numpy as np
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap_protobuf.decoder import DecoderFactory

from components.localisation.chi2 import chi2_quantile
from components.localisation.params import RoverEKFParams
from fsw.messages import Message, type_name
from fsw.msgs.core import Event, GroupTiming, Severity, TelemetryFrame
from fsw.msgs.foxglove import PoseInFrame, SceneUpdate
from fsw.msgs.nav import NavState
from fsw.msgs.sensors import Image
from fsw.summary import (
    DETECTIONS,
    EVENTS,
    FAULTS,
    HEALTH,
    MISSION,
    MODE,
    NAV_POSE,
    STOPS,
    TARGET,
    TRUTH_POSE,
    MissionProbe,
)
from fsw.telemetry_file import TelemetryFile
from fsw.verdict import run_verdict

COUNTER_PERIOD_S = 0.25
"""Periodic counter frames (CAN gateways, other telemetry) are decoded at most this often."""
PATH_PERIOD_S = 0.1
"""True and estimated poses and true slip are decoded at most this often."""
THUMBNAIL_WIDTH = 192
THUMBNAIL_WINDOW_S = (3.0, 30.0)
"""Camera frames are looked for this far either side of a fault's start (the wider window if none)."""
MAX_THUMBNAIL_FAULTS = 12
NIS_BAND = (0.025, 0.975)
"""The two-sided 95 % band a consistent filter's NIS stays in most of the time."""
LOCALISER_TYPES = frozenset({"loc"})
CAN_GATEWAY_TYPES = frozenset({"can.gateway"})
NIS_SENSORS = {"nis_wheel": ("wheel odometry", 4, "wheel_gate_probability"),
               "nis_vo": ("visual odometry", 6, "vo_gate_probability")}
"""Localiser telemetry channel -> (sensor, degrees of freedom, gate parameter of RoverEKFParams)."""
CAN_COUNTERS = ("rejected", "error_frames", "tx_errors", "rx_errors", "incomplete_samples", "encode_refused",
                "wire_faults", "rejected_unknown_id", "rejected_bad_length", "rejected_out_of_range",
                "rejected_bad_checksum", "rejected_bad_mux", "rejected_bad_counter", "rejected_unsupported")

_WANTED_TOPICS = {TRUTH_POSE, NAV_POSE, MODE, FAULTS, DETECTIONS, STOPS, MISSION, TARGET, EVENTS, HEALTH}
_WANTED_TYPES = {type_name(t) for t in (NavState, SceneUpdate, GroupTiming)}
_SCENE_TYPE = type_name(SceneUpdate)
"""Scenes are read from the simulator's truth only (rocks), not the flight software's hazard maps."""


@dataclass(frozen=True)
class EventRow:
    """One /fsw/events entry as the event table shows it."""

    t: float
    severity: str
    rank: int
    source: str
    event_id: str
    message: str


@dataclass(frozen=True)
class NisBounds:
    """Chi-square bounds of one sensor's NIS: the 95 % band and the filter's rejection gate."""

    sensor: str
    dof: int
    low: float
    high: float
    gate: float


@dataclass(frozen=True)
class Thumbnail:
    """A camera frame near a fault's start, as a small JPEG data URI."""

    fault_id: str
    fault_kind: str
    fault_t: float
    camera: str
    frame_t: float
    uri: str


@dataclass
class RunData:
    """Everything the report shows about one run."""

    source: Path
    label: str = ""
    probe: MissionProbe = field(default_factory=MissionProbe)
    truth: list[tuple[float, float, float]] = field(default_factory=list)
    nav: list[tuple[float, float, float]] = field(default_factory=list)
    nav_std: list[tuple[float, float]] = field(default_factory=list)
    nav_slip: list[tuple[float, float]] = field(default_factory=list)
    true_slip: list[tuple[float, float]] = field(default_factory=list)
    nis: dict[str, list[tuple[float, float]]] = field(default_factory=lambda: defaultdict(list))
    nis_bounds: dict[str, NisBounds] = field(default_factory=dict)
    rejections: list[tuple[float, str, float]] = field(default_factory=list)
    events: list[EventRow] = field(default_factory=list)
    rocks: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    waypoints: list[tuple[float, float]] = field(default_factory=list)
    goal: tuple[float, float, float] | None = None
    exec_mean: dict[str, list[tuple[float, float]]] = field(default_factory=lambda: defaultdict(list))
    exec_max: dict[str, float] = field(default_factory=lambda: defaultdict(float))
    group_overruns: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    can: dict[str, dict[str, list[tuple[float, float]]]] = field(default_factory=dict)
    can_final: dict[str, dict[str, Any]] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=lambda: defaultdict(int))
    rows: dict[str, list[dict[str, Any]]] = field(default_factory=lambda: defaultdict(list))
    thumbnails: list[Thumbnail] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    recorded_summary: dict[str, Any] | None = None
    summary: dict[str, Any] = field(default_factory=dict)
    verdict: dict[str, Any] = field(default_factory=dict)
    damage: list[str] = field(default_factory=list)
    recovered: bool = False
    recovery_note: str = ""
    log_offset_ns: int | None = None
    """log time - header stamp, from the first structured message (None before one is seen)."""

    @property
    def end_s(self) -> float:
        """The last time the report knows of (at least 1 s, so empty runs still plot)."""
        last = [self.truth[-1][0]] if self.truth else []
        last += [self.nav[-1][0]] if self.nav else []
        last += [float(self.summary.get("sim_time_s") or 0.0)]
        return max([*last, 1.0])


def flatten(prefix: str, value: Any, out: dict[str, Any]) -> None:
    """Nested dicts and short lists as `a.b[0]` columns (for CSV)."""
    if isinstance(value, dict):
        for k, v in value.items():
            flatten(f"{prefix}.{k}" if prefix else str(k), v, out)
    elif isinstance(value, (list, tuple)) and len(value) <= 16 and all(not isinstance(v, (dict, list)) for v in value):
        for i, v in enumerate(value):
            out[f"{prefix}[{i}]"] = v
    else:
        out[prefix] = json.dumps(value) if isinstance(value, (list, tuple)) else value


def deployment_components(metadata: dict[str, dict[str, str]]) -> dict[str, dict[str, Any]]:
    """The recorded deployment's components by name (type, params), from the `run` metadata; {} if absent."""
    text = metadata.get("run", {}).get("deployment_toml", "")
    if not text:
        return {}
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        return {}
    return {str(c.get("name")): c for c in doc.get("components", []) if isinstance(c, dict)}


def run_overrides(metadata: dict[str, dict[str, str]]) -> dict[str, Any]:
    """The per-component parameter overrides the scenario set (goal, waypoints, ...); {} if absent."""
    try:
        value = json.loads(metadata.get("run", {}).get("overrides", "{}"))
    except json.JSONDecodeError:
        return {}
    return value if isinstance(value, dict) else {}


Route = tuple[list[tuple[float, float]], tuple[float, float, float] | None]
"""Waypoints, and the goal (x, y, tolerance) when there is one."""


def route_from_overrides(overrides: dict[str, Any]) -> Route:
    """Waypoints and goal (x, y, tolerance) the run was given, from guidance's (or modes') overrides."""
    guidance = overrides.get("guidance", {}) if isinstance(overrides.get("guidance"), dict) else {}
    waypoints = [(float(p[0]), float(p[1])) for p in guidance.get("waypoints", []) if len(p) >= 2]
    goal = None
    for name in ("guidance", "modes"):
        entry = overrides.get(name)
        raw = entry.get("goal") if isinstance(entry, dict) else None
        if isinstance(raw, list) and len(raw) >= 2:
            goal = (float(raw[0]), float(raw[1]), float(raw[2]) if len(raw) > 2 else 0.0)
            break
    return waypoints, goal


def nis_bounds(localiser: dict[str, Any] | None) -> dict[str, NisBounds]:
    """Bounds of each NIS channel, with the localiser's gate probabilities (deployment overrides, else the
    filter's defaults)."""
    ekf = (localiser or {}).get("params", {}).get("ekf", {})
    defaults = RoverEKFParams()
    out = {}
    for channel, (sensor, dof, gate_name) in NIS_SENSORS.items():
        probability = float(ekf.get(gate_name, getattr(defaults, gate_name)))
        out[channel] = NisBounds(sensor, dof, chi2_quantile(NIS_BAND[0], dof), chi2_quantile(NIS_BAND[1], dof),
                                 chi2_quantile(probability, dof))
    return out


def severity_rank(event: Event) -> int:
    """The event's severity as a number, least severe 0 (an unknown name ranks by its foxglove level)."""
    try:
        return int(Severity[event.severity])
    except KeyError:
        return {1: 0, 2: 1, 3: 3, 4: 4, 5: 5}.get(event.level, 1)


class _Reader:
    """One pass over a recording's report channels, filling a RunData."""

    def __init__(self, tf: TelemetryFile, data: RunData, csv_topics: set[str]) -> None:
        self.tf = tf
        self.data = data
        self.csv_topics = csv_topics
        components = deployment_components(data.metadata)
        self.localisers = {n for n, c in components.items() if c.get("type") in LOCALISER_TYPES} or {"loc"}
        self.gateways = {n for n, c in components.items() if c.get("type") in CAN_GATEWAY_TYPES}
        self.known_deployment = bool(components)
        self.wanted: dict[int, bool] = {}
        self.periods: dict[int, int | None] = {}
        self.next_ns: dict[int, int] = {}
        self.pending: dict[int, tuple[Channel, int, int, bytes]] = {}

    def wants(self, channel: Channel) -> bool:
        """Whether the report decodes this channel (JSON only: images are read per fault later)."""
        verdict = self.wanted.get(channel.id)
        if verdict is None:
            topic, kind = channel.topic, channel.metadata.get("fsw_type", "")
            verdict = channel.message_encoding == "json" and (
                topic in _WANTED_TOPICS or topic in self.csv_topics or topic.startswith("/truth/slip")
                or (kind in _WANTED_TYPES and (kind != _SCENE_TYPE or topic.startswith("/truth/")))
                or self._telemetry_wanted(topic))
            self.wanted[channel.id] = verdict
        return verdict

    def _telemetry_wanted(self, topic: str) -> bool:
        if not topic.startswith("/tlm/"):
            return False
        name = topic.removeprefix("/tlm/")
        return name in self.localisers or name in self.gateways or not self.known_deployment

    def read(self) -> None:
        counts = self.tf.topic_counts()
        if counts is not None:
            self.data.counts.update(counts)
        select = None if counts is None else self.wants
        next_ns = self.next_ns
        for channel, seq, log_time, _publish, raw in self.tf.iter_records(select=select):
            if counts is None:
                self.data.counts[channel.topic] += 1
            if not self.wants(channel):
                continue
            period = self._period_ns(channel)
            if period is not None:  # sampled: the first message at or after each multiple of the period
                if log_time < next_ns.get(channel.id, -1):
                    self.pending[channel.id] = (channel, seq, log_time, raw)  # decoded at the end if last
                    continue
                next_ns[channel.id] = (log_time // period + 1) * period
                self.pending.pop(channel.id, None)
            self._decode(channel, seq, log_time, raw)
        for channel, seq, log_time, raw in self.pending.values():
            self._decode(channel, seq, log_time, raw)

    def _period_ns(self, channel: Channel) -> int | None:
        """How often a channel is sampled (None: every message is decoded)."""
        if channel.id not in self.periods:
            topic = channel.topic
            period: float | None = None
            if topic in self.csv_topics:
                period = None
            elif topic.startswith("/tlm/") and topic.removeprefix("/tlm/") not in self.localisers:
                period = COUNTER_PERIOD_S
            elif topic in (TRUTH_POSE, NAV_POSE) or topic.startswith("/truth/slip"):
                period = PATH_PERIOD_S
            self.periods[channel.id] = None if period is None else round(period * 1e9)
        return self.periods[channel.id]

    def _decode(self, channel: Channel, seq: int, log_time: int, raw: bytes) -> None:
        msg = self.tf.decode_record(None, channel, seq, log_time, raw)
        if msg is None:
            return
        data, topic = self.data, channel.topic
        if data.log_offset_ns is None:
            data.log_offset_ns = log_time - msg.header.stamp_ns
        data.probe.record(topic, msg)
        if topic in self.csv_topics:
            row: dict[str, Any] = {"log_time_s": log_time * 1e-9}
            flatten("", msgspec.to_builtins(msg, enc_hook=lambda o: o.tolist()), row)
            data.rows[topic].append(row)
        self._collect(topic, msg.header.stamp_ns * 1e-9, msg)

    def _collect(self, topic: str, t: float, msg: Message) -> None:
        data = self.data
        if topic == TRUTH_POSE and isinstance(msg, PoseInFrame):
            data.truth.append((t, msg.pose.position.x, msg.pose.position.y))
        elif topic == NAV_POSE and isinstance(msg, PoseInFrame):
            data.nav.append((t, msg.pose.position.x, msg.pose.position.y))
        elif isinstance(msg, Event):
            data.events.append(EventRow(t, msg.severity, severity_rank(msg), msg.header.source, msg.event_id,
                                        msg.message))
            if msg.event_id.endswith("_rejected") and isinstance(msg.args.get("nis"), (int, float)):
                data.rejections.append((t, str(msg.args.get("sensor", "")), float(msg.args["nis"])))
        elif isinstance(msg, NavState):
            cov = msg.position_cov_xy
            data.nav_std.append((t, math.sqrt(max(cov[0] + cov[3], 0.0))))
            if msg.slip_valid:
                data.nav_slip.append((t, msg.slip))
        elif isinstance(msg, SceneUpdate):
            for entity in msg.entities:
                for i, s in enumerate(entity.spheres):
                    data.rocks[f"{entity.id}/{i}"] = (s.pose.position.x, s.pose.position.y, s.size.x)
            for d in msg.deletions:
                data.rocks.pop(d.id, None)
        elif isinstance(msg, GroupTiming):
            for comp, v in msg.exec_mean_us.items():
                data.exec_mean[comp].append((t, v))
            for comp, v in msg.exec_max_us.items():
                data.exec_max[comp] = max(data.exec_max[comp], v)
            data.group_overruns[msg.group] += msg.overruns
        elif isinstance(msg, TelemetryFrame):
            self._telemetry(msg.component or topic.removeprefix("/tlm/"), t, msg.values)
        elif topic.startswith("/truth/slip"):
            value = getattr(msg, "slip", getattr(msg, "ratio", None))
            if isinstance(value, (int, float)):
                data.true_slip.append((t, float(value)))

    def _telemetry(self, component: str, t: float, values: dict[str, Any]) -> None:
        data = self.data
        if component in self.localisers:
            for channel in NIS_SENSORS:
                value = values.get(channel)
                series = data.nis[channel]
                # the localiser repeats a sensor's last NIS every step: keep each update once
                if isinstance(value, (int, float)) and (not series or series[-1][1] != value):
                    series.append((t, float(value)))
        elif "rx_frames" in values and "rejected" in values:
            series_of = data.can.setdefault(component, {})
            for name in CAN_COUNTERS:
                value = values.get(name)
                if isinstance(value, (int, float)):
                    series_of.setdefault(name, []).append((t, float(value)))
            data.can_final[component] = dict(values)


def read_run(file: str | Path, csv_topics: set[str] | None = None, *, thumbnails: bool = True,
             summary_path: Path | None = None) -> RunData:
    """Read one recording for the report: its channels, its summary.json (beside it, unless
    `summary_path` names another) and verdict, and (when `thumbnails`) camera frames at fault times."""
    file = Path(file)
    tf = TelemetryFile(file)
    data = RunData(source=file)
    data.metadata = tf.metadata() if tf.seekable else {}
    data.label = data.metadata.get("run", {}).get("label", "") or file.parent.name
    data.waypoints, data.goal = route_from_overrides(run_overrides(data.metadata))
    components = deployment_components(data.metadata)
    localiser = next((c for c in components.values() if c.get("type") in LOCALISER_TYPES), None)
    data.nis_bounds = nis_bounds(localiser)
    with ThreadPoolExecutor(max_workers=1) as pool:
        # the report reads only its channels but answers for the whole file: every chunk is checked
        # meanwhile, by a reader of its own (decompression and CRCs run outside the GIL)
        whole_file = pool.submit(_whole_file_damage, file) if tf.seekable else None
        _Reader(tf, data, csv_topics or set()).read()
        damage = tf.damage_warnings()
        data.recovered, data.recovery_note = tf.stats.recovered, tf.stats.stopped_reason
        if whole_file is not None:
            damage += [line for line in whole_file.result() if line not in damage]
    data.damage = damage
    data.recorded_summary = _load_summary(summary_path or file.with_name("summary.json"))
    data.summary = build_summary(data)
    data.verdict = judge(data)
    if thumbnails:
        data.thumbnails = fault_thumbnails(tf, data)
    return data


def _whole_file_damage(file: Path) -> list[str]:
    """Damage warnings of every chunk of the file (framing, CRC, index), nothing decoded."""
    checker = TelemetryFile(file)
    checker.check()
    return checker.damage_warnings()


def _load_summary(path: Path) -> dict[str, Any] | None:
    if not path.is_file():
        return None
    try:
        value = json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None
    return value if isinstance(value, dict) else None


def build_summary(data: RunData) -> dict[str, Any]:
    """The run's figures: recomputed from the recording, completed by the recorded summary.json (its
    wall time, messages published, components...) where it has them."""
    recomputed = data.probe.summary()
    recomputed["components"] = data.probe.components_from_health()
    run = data.metadata.get("run", {})
    recomputed.update({"scenario": run.get("label", ""), "seed": run.get("seed"),
                       "sim_time_s": round(max([t for t, _, _ in data.truth] + [0.0]), 3),
                       "messages_in_file": sum(data.counts.values()), "recovered": data.recovered,
                       "recovery_note": data.recovery_note, "topics": dict(data.counts), "damage": data.damage})
    if data.recorded_summary is None:
        return recomputed
    merged = dict(data.recorded_summary)
    for key in ("messages_in_file", "recovered", "recovery_note", "topics", "damage"):
        merged[key] = recomputed[key]
    for key, value in recomputed.items():
        merged.setdefault(key, value)
    return merged


def judge(data: RunData) -> dict[str, Any]:
    """The verdict: summary.json's when it has one, else `fsw.verdict.run_verdict` over the figures;
    damage found in the file (messages lost) always fails it."""
    recorded = data.recorded_summary or {}
    stored = recorded.get("verdict")
    if isinstance(stored, dict) and "passed" in stored:
        passed, reasons, source = bool(stored["passed"]), [str(r) for r in stored.get("reasons", [])], "summary.json"
    else:
        verdict = run_verdict(data.summary)
        passed, reasons = verdict.passed, list(verdict.reasons)
        source = "recomputed from summary.json" if data.recorded_summary else "recomputed from the recording"
    if data.damage:
        passed = False
        reasons = [r for r in reasons if r != "goal reached"] + [
            f"recording damaged: {len(data.damage)} part(s), see the damage list"]
    return {"passed": passed, "reasons": reasons, "source": source}


def nearest_index(times: list[float], target: float) -> int | None:
    """Index of the time nearest `target` in a sorted list (the later one on a tie); None if empty."""
    if not times:
        return None
    j = bisect.bisect_left(times, target)
    if j == 0:
        return 0
    if j == len(times):
        return len(times) - 1
    return j if times[j] - target <= target - times[j - 1] else j - 1


def camera_channels(counts: dict[str, int]) -> list[str]:
    """NavCam image topics (any camera's when there is no NavCam) that hold messages, in name order."""
    topics = sorted(t for t, n in counts.items() if "image" in t.rsplit("/", 2)[-1] + t and n > 0
                    and not t.endswith("calibration"))
    navcam = [t for t in topics if "navcam" in t]
    return navcam or topics


def fault_thumbnails(tf: TelemetryFile, data: RunData) -> list[Thumbnail]:
    """For each injected fault (the first `MAX_THUMBNAIL_FAULTS`), the frame of each NavCam nearest its start."""
    offset = data.log_offset_ns or 0
    topics = camera_channels(data.counts)
    faults = sorted(data.probe.faults.values(), key=lambda f: float(f["start_s"]))[:MAX_THUMBNAIL_FAULTS]
    out = []
    for fault in faults:
        start = float(fault["start_s"])
        for topic in topics:
            thumb = _thumbnail_near(tf, topic, start, offset)
            if thumb is not None:
                camera, frame_t, uri = thumb
                out.append(Thumbnail(str(fault["id"]), str(fault["kind"]), start, camera, frame_t, uri))
    return out


def _thumbnail_near(tf: TelemetryFile, topic: str, start_s: float, offset_ns: int) -> tuple[str, float, str] | None:
    """(camera, frame time, data URI) of the frame on `topic` nearest `start_s`, looked for in a narrow
    window first, then a wide one; None when neither holds a frame that decodes."""
    for window in THUMBNAIL_WINDOW_S:
        lo = max(int((start_s - window) * 1e9) + offset_ns, 0)
        hi = int((start_s + window) * 1e9) + offset_ns
        frames = list(tf.iter_raw([topic], lo, hi))
        k = nearest_index([(m.log_time - offset_ns) * 1e-9 for _, _, m in frames], start_s)
        if k is None:
            continue
        schema, channel, message = frames[k]
        uri = _frame_uri(tf, schema, channel, message)
        if uri is not None:
            camera = channel.metadata.get("camera", "") or topic.removeprefix("/sim/").removesuffix("/image")
            return camera, (message.log_time - offset_ns) * 1e-9, uri
    return None


_COMPRESSED = DecoderFactory()


def _frame_uri(tf: TelemetryFile, schema: Schema | None, channel: Channel, message: McapMessage) -> str | None:
    """A recorded frame as a thumbnail: foxglove.CompressedImage bytes as they are, RawImage through the
    project's decoder."""
    if schema is not None and schema.name == "foxglove.CompressedImage" and channel.message_encoding == "protobuf":
        decode = _COMPRESSED.decoder_for("protobuf", schema)
        return compressed_thumbnail_uri(bytes(decode(message.data).data)) if decode is not None else None
    msg = tf.decode_record(schema, channel, message.sequence, message.log_time, message.data)
    return thumbnail_uri(msg.data) if isinstance(msg, Image) else None


def thumbnail_uri(pixels: np.ndarray, width: int = THUMBNAIL_WIDTH) -> str:
    """A frame (mono, or 3-channel RGB) scaled to `width` pixels wide, as a JPEG data URI."""
    frame = np.asarray(pixels, dtype=np.uint8)
    image = cv2.cvtColor(frame, cv2.COLOR_RGB2BGR) if frame.ndim == 3 else frame
    height = max(1, round(image.shape[0] * width / max(image.shape[1], 1)))
    small = cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA)
    ok, encoded = cv2.imencode(".jpg", small, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise ValueError(f"thumbnail: JPEG encoding of a {image.shape} frame failed")
    return "data:image/jpeg;base64," + base64.b64encode(encoded.tobytes()).decode()


def compressed_thumbnail_uri(data: bytes, width: int = THUMBNAIL_WIDTH) -> str | None:
    """A foxglove.CompressedImage's JPEG/PNG bytes as a thumbnail URI (None when they do not decode)."""
    image = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None:
        return None
    return thumbnail_uri(cv2.cvtColor(image, cv2.COLOR_BGR2RGB) if image.ndim == 3 else image, width)


def decimate(points: list[tuple[float, float]], max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """(t, value) arrays of at most about `max_points` points: each of `max_points // 2` time-ordered
    buckets keeps its lowest and highest value (in time order), so spikes survive and the plot is small."""
    if not points:
        return np.zeros(0), np.zeros(0)
    arr = np.asarray(points, dtype=float)
    if len(arr) <= max_points:
        return arr[:, 0], arr[:, 1]
    buckets = max(max_points // 2, 1)
    edges = np.linspace(0, len(arr), buckets + 1).astype(int)
    keep: list[int] = []
    for lo, hi in itertools.pairwise(edges.tolist()):
        if hi <= lo:
            continue
        values = arr[lo:hi, 1]
        finite = np.where(np.isfinite(values), values, np.nanmax(values) if np.isfinite(values).any() else 0.0)
        keep.extend(sorted({lo + int(np.argmin(finite)), lo + int(np.argmax(finite))}))
    index = np.asarray(keep)
    return arr[index, 0], arr[index, 1]


def thin_path(points: list[tuple[float, float, float]], max_points: int) -> np.ndarray:
    """A (t, x, y) path with at most `max_points` rows, evenly strided, the last row always kept."""
    arr = np.asarray(points, dtype=float).reshape(-1, 3)
    if len(arr) <= max_points:
        return arr
    index = np.unique(np.append(np.linspace(0, len(arr) - 1, max_points - 1).astype(int), len(arr) - 1))
    return arr[index]
