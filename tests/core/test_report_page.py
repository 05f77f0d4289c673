"""`fsw report` on a short faulty drive: what the report reads from the recording (faults, thumbnails
nearest each fault, verdict, NIS, CAN counters), and the page in headless Chromium (verdict, figures,
comparison, plots, the event table's severity filter, thumbnails, no console errors, a screenshot)."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path
from typing import Any

import pytest

from fsw.cli import main
from fsw.msgs.core import Severity
from fsw.report_data import RunData, camera_channels, nearest_index, read_run
from fsw.report_layout import drive_bounds
from fsw.telemetry_file import TelemetryFile
from hil_sim.scenario import SCENARIO_DIR

pytestmark = pytest.mark.slow

FAULTS = """
[[faults]]
id = "right-lost"
kind = "stereo_camera_failure"
target = "right"
start_s = 2.0
params = { mode = "no_frames" }

[[faults]]
id = "can-noise"
kind = "can_corruption"
start_s = 2.5
end_s = 4.5
params = { rate = 0.3 }

[[faults]]
id = "left-noise"
kind = "image_noise"
target = "left"
start_s = 3.0
end_s = 6.0
"""


@pytest.fixture(scope="session")
def faulty_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The `flat` drive (about 1 m to a goal) with three overlapping faults: camera lost, CAN corrupted,
    image noise. Recorded once per test session."""
    base = tmp_path_factory.mktemp("report_faulty")
    scenario = base / "flat_faults.toml"
    scenario.write_text((SCENARIO_DIR / "flat.toml").read_text().replace('name = "flat"', 'name = "flat_faults"')
                        + FAULTS)
    assert main(["run", "--scenario", str(scenario), "--out", str(base / "run"), "--no-progress"]) == 0
    return base / "run"


@pytest.fixture(scope="session")
def baseline_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The plain `flat` drive cut to 4 s: a baseline that differs (no faults, goal not reached)."""
    base = tmp_path_factory.mktemp("report_baseline")
    main(["run", "--scenario", "flat", "--duration", "4", "--out", str(base / "run"), "--no-progress"])
    return base / "run"


@pytest.fixture(scope="session")
def faulty_data(faulty_run: Path) -> RunData:
    return read_run(faulty_run / "telemetry.mcap")


@pytest.fixture(scope="session")
def report_pages(faulty_run: Path, baseline_run: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """The report alone, and against the baseline."""
    out = tmp_path_factory.mktemp("report_pages")
    mcap = str(faulty_run / "telemetry.mcap")
    assert main(["report", mcap, "--out", str(out / "alone")]) == 0
    assert main(["report", mcap, "--out", str(out / "compared"), "--baseline",
                 str(baseline_run / "telemetry.mcap")]) == 0
    return out / "alone", out / "compared"


def test_report_reads_faults_verdict_nis_and_can_counters(faulty_run: Path, faulty_data: RunData):
    recorded = json.loads((faulty_run / "summary.json").read_text())
    data = faulty_data
    assert {f["id"] for f in data.summary["faults_injected"]} == {"right-lost", "can-noise", "left-noise"}
    assert data.verdict["source"] == "summary.json"
    assert data.verdict["passed"] == recorded["verdict"]["passed"]
    assert data.verdict["reasons"] == recorded["verdict"]["reasons"]
    assert len(data.events) == data.counts["/fsw/events"]
    assert data.nis["nis_wheel"] and data.nis["nis_vo"]
    wheel = data.nis_bounds["nis_wheel"]
    assert wheel.dof == 4 and wheel.low < 4 < wheel.high < wheel.gate
    assert sum(data.can_final["can"][k] for k in ("rejected",)) > 0  # corrupted frames refused on the fsw side
    rejections = data.can["can"]["rejected"]
    first = next(t for t, n in rejections if n > 0)
    assert 2.5 <= first <= 3.0  # they start with the CAN fault (counters are sampled every 0.25 s)
    assert data.goal is not None and data.goal[:2] == (1.2, 0.0)


def test_thumbnails_are_the_frames_nearest_each_fault(faulty_run: Path, faulty_data: RunData):
    tf = TelemetryFile(faulty_run / "telemetry.mcap")
    topics = camera_channels(faulty_data.counts)
    assert topics == ["/sim/navcam/left/image", "/sim/navcam/right/image"]
    frame_times = {topic: [m.log_time * 1e-9 for _, _, m in tf.iter_raw([topic])] for topic in topics}
    assert max(frame_times["/sim/navcam/right/image"]) < 2.0  # the right camera is lost at 2 s
    thumbs = {(th.fault_id, th.camera): th for th in faulty_data.thumbnails}
    assert len(thumbs) == 3 * len(topics)
    for fault in faulty_data.summary["faults_injected"]:
        for topic in topics:
            times = frame_times[topic]
            k = nearest_index(times, fault["start_s"])
            assert k is not None
            th = thumbs[(fault["id"], topic.removeprefix("/sim/").removesuffix("/image"))]
            assert th.frame_t == pytest.approx(times[k])
            assert th.uri.startswith("data:image/jpeg;base64,") and len(th.uri) < 60_000


def test_trajectory_view_fits_the_drive(faulty_data: RunData):
    truth = [(x, y) for _, x, y in faulty_data.truth]
    x0, x1, y0, y1 = drive_bounds([truth], 860, 320)
    assert x0 < min(x for x, _ in truth) and max(x for x, _ in truth) < x1
    assert y0 < min(y for _, y in truth) and max(y for _, y in truth) < y1
    assert x1 - x0 < 8.0 and y1 - y0 < 3.0  # the ~1 m drive fills the view, not the 24 m terrain


def test_verdict_is_recomputed_without_summary_json(faulty_run: Path, tmp_path: Path):
    alone = tmp_path / "telemetry.mcap"
    shutil.copyfile(faulty_run / "telemetry.mcap", alone)
    data = read_run(alone, thumbnails=False)
    recorded = json.loads((faulty_run / "summary.json").read_text())
    assert data.recorded_summary is None and data.verdict["source"] == "recomputed from the recording"
    assert data.verdict["passed"] == recorded["verdict"]["passed"]
    assert data.summary["goal_reached"] == recorded["goal_reached"]


def test_report_summary_and_comparison(report_pages: tuple[Path, Path], faulty_run: Path, baseline_run: Path):
    alone, compared = report_pages
    summary = json.loads((compared / "summary.json").read_text())
    assert summary["verdict"]["passed"] == json.loads((faulty_run / "summary.json").read_text())["verdict"]["passed"]
    assert summary["baseline"]["file"] == str(baseline_run / "telemetry.mcap")
    page = (compared / "index.html").read_text()
    assert 'id="comparison-table"' in page and 'id="comparison-table"' not in (alone / "index.html").read_text()
    # self-contained: BokehJS inline, nothing fetched from the network
    assert not re.search(r"<script[^>]+src=", page) and not re.search(r"<link[^>]+href=\"https?:", page)
    assert (compared / "index.html").stat().st_size < 5_000_000


def _launch(p: Any) -> Any:
    """Debian's chromium, headless, with nothing that reaches the network."""
    return p.chromium.launch(executable_path=shutil.which("chromium"),
                             args=["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                                   "--disable-component-update", "--disable-sync", "--no-first-run"])


def test_page_in_headless_chromium(report_pages: tuple[Path, Path], faulty_data: RunData, tmp_path: Path,
                                   chromium: str):
    from playwright.sync_api import sync_playwright

    _, compared = report_pages
    warnings_hi = sum(1 for e in faulty_data.events if e.rank >= Severity.WARNING_HI)
    total = len(faulty_data.events)
    assert 0 < warnings_hi < total
    with sync_playwright() as p:
        browser = _launch(p)
        page = browser.new_page(viewport={"width": 1280, "height": 900})
        problems: list[str] = []
        page.on("console", lambda m: problems.append(m.text) if m.type in ("error", "warning") else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.goto((compared / "index.html").as_uri())
        page.wait_for_function("() => window.Bokeh !== undefined && Bokeh.documents.length > 0 "
                               "&& Bokeh.documents[0].is_idle", timeout=60_000)
        roots = page.evaluate("Bokeh.documents[0].roots().map(r => r.name)")
        verdict = page.locator("#verdict").inner_text()
        figures = page.locator("#figures > div").count()
        comparison_rows = page.locator("#comparison-table tr").count()
        canvases = page.locator("canvas").count()
        shown = "Bokeh.documents[0].get_model_by_name('events_shown').data.t.length"
        all_rows = page.evaluate(shown)
        page.locator("select").select_option(label="WARNING_HI and above")
        page.wait_for_function(f"() => {shown} === {warnings_hi}", timeout=10_000)
        filtered_rows = page.evaluate(shown)
        filtered_text = page.evaluate("Bokeh.documents[0].get_model_by_name('events_count').text")
        page.locator("select").select_option(label="all severities")
        page.wait_for_function(f"() => {shown} === {total}", timeout=10_000)
        thumbs = page.evaluate("Array.from(document.querySelectorAll('#thumbnail-list img'))"
                               ".map(i => [i.complete, i.naturalWidth])")
        page.screenshot(path=str(tmp_path / "report.png"), full_page=True)
        browser.close()
    assert problems == []
    assert roots == ["trajectory", "timeline", "localisation", "events", "timing", "can"]
    assert ("PASSED" if faulty_data.verdict["passed"] else "FAILED") in verdict
    assert figures >= 15 and comparison_rows >= 15 and canvases >= 6
    assert all_rows == total and filtered_rows == warnings_hi and filtered_text == f"{warnings_hi} of {total} events"
    assert len(thumbs) == len(faulty_data.thumbnails) == 6 and all(ok and w == 192 for ok, w in thumbs)
    assert (tmp_path / "report.png").stat().st_size > 100_000
