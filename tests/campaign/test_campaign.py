"""`fsw campaign` end to end on the short `flat` scenario: local process pool and a local Dask cluster
give the same table; campaign.json holds per-kind detection, latency, response and outcome."""

from __future__ import annotations

import json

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
"""


def rows(out) -> dict[str, dict]:
    data = json.loads((out / "campaign.json").read_text())
    return {r["kind"]: r for r in data["rows"]}


@pytest.mark.slow
def test_campaign_local_and_dask_agree(tmp_path):
    from distributed import LocalCluster

    matrix = tmp_path / "matrix.toml"
    matrix.write_text(MATRIX)
    common = ["campaign", "--scenario", "flat", "--faults", "all", "--matrix", str(matrix), "--seeds", "1",
              "--duration", "5", "--no-progress"]
    local = tmp_path / "local"
    main([*common, "--out", str(local), "--workers", "2"])
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask_out = tmp_path / "dask"
        main([*common, "--out", str(dask_out), "--dask", cluster.scheduler_address])
    a, b = rows(local), rows(dask_out)
    assert set(a) == {"stereo_camera_failure", "excessive_tilt"}
    for kind in a:
        for key in ("detection_rate", "responses", "collisions", "telemetry_lost"):
            assert a[kind][key] == b[kind][key], (kind, key)
    assert a["stereo_camera_failure"]["detection_rate"] == 1.0
    assert a["stereo_camera_failure"]["responses"] == ["degrade"]
    assert a["excessive_tilt"]["detection_rate"] == 1.0
    assert a["stereo_camera_failure"]["telemetry_lost"] == 0


def test_unknown_fault_kind_is_refused(capsys):
    assert main(["campaign", "--scenario", "flat", "--faults", "nosuch", "--out", "/tmp/x"]) == 2
    assert "unknown fault kinds nosuch" in capsys.readouterr().err


@pytest.mark.parametrize(("options", "expected"), [
    (["--workers", "0"], "--workers: must be >= 1, got 0"),
    (["--seeds", "0"], "--seeds: must be >= 1, got 0"),
    (["--nominal", "-1"], "--nominal: must be >= 0, got -1"),
    (["--duration", "-5"], "--duration: must be a finite number > 0, got -5.0"),
    (["--duration", "nan"], "--duration: must be a finite number > 0, got nan"),
])
def test_bad_numeric_options_are_refused_before_the_output_folder_is_made(tmp_path, capsys, options, expected):
    out = tmp_path / "campaign"
    assert main(["campaign", "--scenario", "flat", "--out", str(out), *options]) == 2
    assert expected in capsys.readouterr().err
    assert not out.exists()
