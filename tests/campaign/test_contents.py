"""Workers get contents, not paths: a run is bundled from a scenario, a deployment that extends another
and an FDIR table of its own, the source files are deleted, and a worker process in another (empty)
working directory builds the run from the bytes, runs it and sends back its summary and recording."""

from __future__ import annotations

import multiprocessing
import os
import shutil
import tomllib
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import msgspec
import pytest
import tomli_w

from fsw import campaign
from fsw.cli import UsageError
from hil_sim import scenario

DEPLOYMENTS = Path(campaign.__file__).parent / "deployments"
TABLES = Path(campaign.__file__).parents[1] / "fdir" / "tables"


def own_files(src: Path) -> tuple[Path, Path]:
    """(scenario, deployment) in `src`: flat on a sil_test variant whose FDIR table is a file in `src`."""
    src.mkdir()
    shutil.copy(TABLES / "default.toml", src / "own_table.toml")
    deployment = src / "own_dep.toml"
    deployment.write_text(f'extends = "{DEPLOYMENTS / "sil_test.toml"}"\nname = "own"\n\n'
                          f'[params.fdir]\ntable = "{src / "own_table.toml"}"\n')
    table = tomllib.loads(scenario.resolve("flat").read_text())
    table["scenario"]["deployment"] = "own_dep.toml"
    path = src / "own_scenario.toml"
    path.write_text(tomli_w.dumps(table))
    return path, deployment


def bundle_of(src: Path, out: Path) -> campaign.RunBundle:
    scenario_path, deployment = own_files(src)
    matrix = campaign.Matrix({})
    merged = campaign.deployment_variant(campaign.testing_variant(deployment), matrix, out)
    variant = campaign.scenario_variant(scenario_path, "nominal", None, out, merged)
    return campaign.make_bundle(variant.read_text(), tomllib.loads(merged.read_text()), deployment)


def test_the_bundle_carries_the_merged_deployment_and_the_files_it_names(tmp_path):
    bundle = bundle_of(tmp_path / "src", tmp_path)
    deployment = tomllib.loads(bundle.deployment_toml.decode())
    assert "extends" not in deployment and deployment["name"] == "own"
    assert deployment["scheduler"]["test_deployment"] is True
    files = dict(bundle.files)
    assert ("fdir", "table", "files/fdir.table/own_table.toml") in bundle.file_params
    assert files["files/fdir.table/own_table.toml"] == (TABLES / "default.toml").read_bytes()
    assert str(tmp_path) not in str(bundle.file_params)
    assert len(bundle.dbc_sha256) == 64


def test_materialise_points_the_deployment_at_the_worker_copies(tmp_path):
    bundle = bundle_of(tmp_path / "src", tmp_path)
    shutil.rmtree(tmp_path / "src")
    worker = tmp_path / "worker"
    worker.mkdir()
    path = campaign.materialise(bundle, worker)
    s = scenario.load(path)
    assert s.deployment_path == (worker / "deployment.toml").resolve()
    table = tomllib.loads(s.deployment_path.read_text())
    fdir = next(c for c in table["components"] if c["name"] == "fdir")
    assert fdir["params"]["table"] == str(worker / "files" / "fdir.table" / "own_table.toml")


def test_a_worker_with_another_dbc_is_refused(tmp_path):
    bundle = replace(bundle_of(tmp_path / "src", tmp_path), dbc_sha256="0" * 64)
    with pytest.raises(RuntimeError, match="CAN DBC"):
        campaign.materialise(bundle, tmp_path)


def test_a_scenario_deployment_not_marked_for_testing_runs_its_test_variant():
    assert campaign.testing_variant(DEPLOYMENTS / "sil.toml") == DEPLOYMENTS / "sil_test.toml"
    assert campaign.testing_variant(DEPLOYMENTS / "sil_test.toml") == DEPLOYMENTS / "sil_test.toml"


def test_a_deployment_without_a_test_variant_is_refused(tmp_path):
    plain = tmp_path / "plain.toml"
    plain.write_text((DEPLOYMENTS / "toy.toml").read_text())
    with pytest.raises(UsageError, match="not marked for testing"):
        campaign.testing_variant(plain)


def test_a_worker_in_another_working_directory_runs_the_bundle_after_the_sources_are_gone(tmp_path):
    client = tmp_path / "client"
    client.mkdir()
    bundle = bundle_of(tmp_path / "src", client)
    shutil.rmtree(tmp_path / "src")
    shutil.rmtree(client)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    spec = campaign.RunSpec("nominal", 3, bundle, 2.0, keep_recording=True)
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn"), initializer=os.chdir,
                             initargs=(str(elsewhere),)) as pool:
        outcome = pool.submit(campaign.run_one, spec).result()
    assert outcome.name == "nominal-3" and outcome.record["kind"] == "nominal"
    summary = msgspec.json.decode(outcome.summary_json or b"{}")
    assert summary["seed"] == 3 and summary["sim_time_s"] == pytest.approx(2.0)
    assert summary["scenario"].startswith("flat+nominal")
    assert outcome.recording is not None and outcome.recording.startswith(b"\x89MCAP")
    assert list(elsewhere.iterdir()) == []
    out = tmp_path / "campaign"
    record = campaign.collect(outcome, out)
    assert record["out"] == str(out / "runs" / "nominal-3")
    assert (out / "runs" / "nominal-3" / "telemetry.mcap").read_bytes() == outcome.recording
