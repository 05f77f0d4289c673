"""`fsw report` on a run without a simulator (the toy deployment): files exist and hold the right numbers;
CSV export; the page (with its plots empty) in headless chromium; a truncated file."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from fsw.cli import main


@pytest.fixture(scope="module")
def report_dir(tmp_path_factory) -> tuple[Path, Path]:
    base = tmp_path_factory.mktemp("rep")
    assert main(["run", "--deployment", "toy", "--seed", "2", "--out", str(base / "run"), "--no-progress"]) == 0
    assert main(["report", str(base / "run" / "telemetry.mcap"), "--out", str(base / "report"),
                 "--csv", "/counter/count"]) == 0
    return base / "run", base / "report"


def test_report_files_and_numbers(report_dir):
    run, rep = report_dir
    for name in ("index.html", "summary.json", "counter_count.csv"):
        assert (rep / name).stat().st_size > 0, name
    summary = json.loads((rep / "summary.json").read_text())
    recorded = json.loads((run / "summary.json").read_text())
    assert summary["messages_in_file"] == recorded["messages_logged"]
    assert summary["topics"]["/counter/count"] == 500 and summary["recovered"] is False
    with (rep / "counter_count.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 500 and rows[0]["header.source"] == "counter"
    assert float(rows[10]["log_time_s"]) == pytest.approx(0.1)
    assert {k: summary["verdict"][k] for k in ("passed", "reasons")} == recorded["verdict"]
    assert '<a href="counter_count.csv">' in (rep / "index.html").read_text()


def test_unknown_csv_topic_is_refused(report_dir, capsys):
    run, rep = report_dir
    assert main(["report", str(run / "telemetry.mcap"), "--out", str(rep / "x"), "--csv", "/nope"]) == 2
    assert "no such topic" in capsys.readouterr().err


def test_a_baseline_that_is_not_a_recording_is_refused(report_dir, tmp_path, capsys):
    run, _ = report_dir
    not_mcap = tmp_path / "notes.mcap"
    not_mcap.write_text("not telemetry")
    for baseline in (not_mcap, tmp_path / "missing.mcap"):
        code = main(["report", str(run / "telemetry.mcap"), "--out", str(tmp_path / "rep"),
                     "--baseline", str(baseline)])
        assert code == 2
        assert str(baseline) in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()


def test_page_loads_in_headless_chromium_without_console_errors(report_dir, chromium):
    from playwright.sync_api import sync_playwright

    _, rep = report_dir
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=shutil.which("chromium"),
                                    args=["--no-sandbox", "--disable-gpu", "--disable-background-networking",
                                          "--disable-component-update", "--disable-sync", "--no-first-run"])
        page = browser.new_page()
        problems: list[str] = []
        page.on("console", lambda m: problems.append(m.text) if m.type == "error" else None)
        page.on("pageerror", lambda e: problems.append(str(e)))
        page.goto((rep / "index.html").as_uri())
        page.wait_for_function("() => window.Bokeh !== undefined && Bokeh.documents.length > 0 "
                               "&& Bokeh.documents[0].is_idle", timeout=60_000)
        verdict = page.locator("#verdict").inner_text()
        roots = page.evaluate("Bokeh.documents[0].roots().length")
        page.screenshot(path=str(rep / "screenshot.png"), full_page=True)
        browser.close()
    assert problems == []
    assert "PASSED" in verdict and roots == 6
    assert (rep / "screenshot.png").stat().st_size > 10_000


def test_report_on_a_truncated_file_counts_what_was_recovered(tmp_path, truncated_toy_mcap):
    from fsw.report import make_report
    from fsw.telemetry_file import TelemetryFile

    cut = truncated_toy_mcap
    summary = make_report(cut, tmp_path / "report", ["/counter/count"])
    recovered = list(TelemetryFile(cut).iter_records())
    assert summary["recovered"] is True and 0 < summary["messages_in_file"] == len(recovered) < 1220
    assert summary["topics"]["/counter/count"] == sum(1 for c, *_ in recovered if c.topic == "/counter/count")
    with (tmp_path / "report" / "counter_count.csv").open() as f:
        assert len(list(csv.DictReader(f))) == summary["topics"]["/counter/count"]
