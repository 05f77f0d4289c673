"""`fsw campaign` end to end on the short `flat` scenario: a local process pool and a Dask LocalCluster
whose workers run in another, empty working directory and write their runs to a URL (no directory
shared with the client) give the same campaign.json for a fault pair and a nominal run; bad options
are refused before anything is written."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import pytest

from fsw.cli import main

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

[pairs]
stagger_s = [0.5, 1.0]
"""

# Fields that differ between two campaigns of the same seeds by design: where the output went, and wall
# time. Everything else in campaign.json (rows, pair rows, pairs, every run's record) must be equal.
WHERE_AND_WHEN = ("out", "wall_s")


def comparable(path: Path) -> dict[str, Any]:
    data = json.loads(path.read_text())
    data.pop("deployment")
    for run in data["runs"]:
        for key in WHERE_AND_WHEN:
            run.pop(key)
    return data


def rows(out: Path) -> dict[str, dict[str, Any]]:
    data = json.loads((out / "campaign.json").read_text())
    return {r["kind"]: r for r in data["rows"] + data.get("pair_rows", [])}


@pytest.mark.slow
def test_a_local_cluster_in_another_directory_gives_the_same_campaign_json_as_local(tmp_path):
    from distributed import Client, LocalCluster

    matrix = tmp_path / "matrix.toml"
    matrix.write_text(MATRIX)
    common = ["campaign", "--scenario", "flat", "--faults", "all", "--matrix", str(matrix), "--seeds", "1",
              "--pairs", "1", "--nominal", "1", "--duration", "4", "--no-progress"]
    local, remote, url = tmp_path / "local", tmp_path / "remote", tmp_path / "bucket"
    empty = tmp_path / "worker-cwd"
    empty.mkdir()
    assert main([*common, "--out", str(local), "--workers", "2"]) in (0, 1)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      local_directory=str(tmp_path / "dask")) as cluster, Client(cluster) as client:
        client.run(os.chdir, str(empty))
        assert set(client.run(os.getcwd).values()) == {str(empty)}
        assert main([*common, "--out", str(remote), "--dask", cluster.scheduler_address,
                     "--results-url", f"file://{url}", "--keep-recordings"]) in (0, 1)
    assert comparable(local / "campaign.json") == comparable(remote / "campaign.json")
    assert (url / "campaign.json").read_text() == (remote / "campaign.json").read_text()
    assert not (remote / "runs").exists()
    assert sorted(p.name for p in (url / "runs" / "nominal-1").iterdir()) == ["summary.json", "telemetry.mcap"]
    assert sorted(p.name for p in (local / "runs" / "nominal-1").iterdir()) == ["summary.json"]
    assert list(empty.iterdir()) == []
    found = rows(local)
    assert found["nominal"]["fdir_triggers"] == 0
    (pair,) = (r for r in found.values() if r["kind"] != "nominal")
    assert {pair["first"], pair["second"]} == {"stereo_camera_failure", "excessive_tilt"}
    assert 0.5 <= pair["stagger_s"] <= 1.0 and pair["detection_rate"] == 1.0 and pair["answered_rate"] == 1.0


def test_a_single_fault_campaign_on_the_test_deployment_keeps_its_table_and_sends_summaries_back(tmp_path, capsys):
    matrix = tmp_path / "matrix.toml"
    matrix.write_text(MATRIX)
    out = tmp_path / "c"
    assert main(["campaign", "--scenario", "flat", "--faults", "excessive_tilt", "--matrix", str(matrix),
                 "--seeds", "1", "--duration", "3", "--workers", "1", "--no-progress", "--out", str(out)]) == 0
    assert "Fault-injection campaign" in capsys.readouterr().out
    data = json.loads((out / "campaign.json").read_text())
    assert [r["kind"] for r in data["rows"]] == ["excessive_tilt"] and "pair_rows" not in data
    assert data["rows"][0]["detection_rate"] == 1.0 and data["runs"][0]["out"] == str(out / "runs" / "excessive_tilt-1")
    assert sorted(p.name for p in (out / "runs" / "excessive_tilt-1").iterdir()) == ["summary.json"]
    assert Path(data["deployment"]).name == "deployment-sil_test.toml"
    assert 'test_deployment = true' in Path(data["deployment"]).read_text()


def test_unknown_fault_kind_is_refused(capsys):
    assert main(["campaign", "--scenario", "flat", "--faults", "nosuch", "--out", "/tmp/x"]) == 2
    assert "unknown fault kinds nosuch" in capsys.readouterr().err


@pytest.mark.parametrize(("options", "expected"), [
    (["--workers", "0"], "--workers: must be >= 1, got 0"),
    (["--seeds", "0"], "--seeds: must be >= 1, got 0"),
    (["--nominal", "-1"], "--nominal: must be >= 0, got -1"),
    (["--duration", "-5"], "--duration: must be a finite number > 0, got -5.0"),
    (["--duration", "nan"], "--duration: must be a finite number > 0, got nan"),
    (["--pairs", "-1"], "--pairs: must be >= 0, got -1"),
])
def test_bad_numeric_options_are_refused_before_the_output_folder_is_made(tmp_path, capsys, options, expected):
    out = tmp_path / "campaign"
    assert main(["campaign", "--scenario", "flat", "--out", str(out), *options]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()
