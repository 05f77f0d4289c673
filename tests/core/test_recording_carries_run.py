"""Recordings that carry their run: attachments (the merged deployment, the scenario, the DBC, the FDIR
table) and metadata (version, commit, seeds, epoch) read back with the plain mcap library; log times
start at the mission epoch while the project's readers, replay and re-simulation keep run time."""

from __future__ import annotations

import functools
import json
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.summary import Summary

import fsw.runtime
from fsw import deployment
from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.epoch import MISSION_EPOCH_NS, epoch_from_setting, mission_epoch_ns
from fsw.messages import Header, with_header
from fsw.msgs.core import ClockTick
from fsw.msgs.foxglove import PoseInFrame
from fsw.provenance import package_version, source_commit
from fsw.recorder import (
    DBC_MEDIA_TYPE,
    TOML_MEDIA_TYPE,
    McapRecorder,
    RunFile,
    epoch_text,
    merged_deployment,
    run_files,
)
from fsw.replay import Replayer
from fsw.resim import resimulate
from fsw.telemetry_file import TelemetryFile

ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "hil_sim" / "scenarios" / "default.toml"
DBC = ROOT / "bus" / "can" / "rover.dbc"
FDIR_TABLE = ROOT / "fdir" / "tables" / "default.toml"
FSW = Path(sys.executable).parent / "fsw"


def sil_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The 10 s default-scenario run of test_foxglove_schemas.py (same place, so made once per session)."""
    out = tmp_path_factory.getbasetemp() / "sil_default_10s"
    if not (out / "summary.json").exists():
        done = subprocess.run([str(FSW), "run", "--scenario", "default", "--duration", "10", "--no-progress",
                               "--out", str(out)], capture_output=True, text=True, timeout=600, check=False)
        assert done.returncode in (0, 1), f"fsw run failed ({done.returncode}): {done.stderr[-2000:]}"
    return out / "telemetry.mcap"


def summary_of(path: Path) -> Summary:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    return summary


def record(path: Path, *, epoch_ns: int, attachments: list[RunFile], world_seed: int | None = None,
           run: dict[str, str] | None = None, chunk_size: int = 1 << 20) -> Path:
    recorder = McapRecorder(path, epoch_ns=epoch_ns, attachments=attachments, world_seed=world_seed,
                            metadata=run if run is not None else {"seed": "4"}, chunk_size=chunk_size)
    for i in range(20):
        recorder.record("/nav/pose", with_header(PoseInFrame(), Header(seq=i, stamp_ns=i * 10_000_000, source="t")))
    recorder.close()
    assert recorder.finalised and recorder.lost == 0
    return path


def test_attachments_and_metadata_read_back_with_the_plain_mcap_library(tmp_path: Path) -> None:
    sil = deployment.load(DEPLOYMENTS_DIR / "sil.toml", overrides={"sim": {"scenario": str(SCENARIO)}})
    files = [*run_files(sil), RunFile.read(DBC, DBC_MEDIA_TYPE, "dbc/rover.dbc"),
             RunFile.read(FDIR_TABLE, TOML_MEDIA_TYPE, "fdir/default.toml")]
    run = {"seed": "4", "deployment_toml": sil.text, "overrides": json.dumps({"sim": {"run_seed": 4}})}
    path = record(tmp_path / "a.mcap", epoch_ns=MISSION_EPOCH_NS, attachments=files, world_seed=11, run=run)
    with path.open("rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a for a in reader.iter_attachments()}
        [meta] = [m.metadata for m in reader.iter_metadata() if m.name == "run"]
    assert list(attachments) == ["deployment.toml", "scenario/default.toml", "dbc/rover.dbc", "fdir/default.toml"]
    assert attachments["scenario/default.toml"].data == SCENARIO.read_bytes()
    assert attachments["dbc/rover.dbc"].data == DBC.read_bytes()
    assert attachments["dbc/rover.dbc"].media_type == "text/x-dbc"
    assert attachments["fdir/default.toml"].data == FDIR_TABLE.read_bytes()
    assert all(a.media_type == "application/toml" for n, a in attachments.items() if n.endswith(".toml"))
    assert all(a.log_time == MISSION_EPOCH_NS for a in attachments.values())
    merged = tomllib.loads(attachments["deployment.toml"].data.decode())
    [sim] = [c for c in merged["components"] if c["name"] == "sim"]
    assert sim["params"]["run_seed"] == 4 and sim["params"]["navcam_rate_hz"] == 1.0
    assert deployment.loads(attachments["deployment.toml"].data, source="attached").spec.name == sil.spec.name
    assert meta["fsw_version"] == package_version() and meta["commit"] == source_commit()
    assert meta["seed"] == "4" and meta["world_seed"] == "11" and meta["deployment_toml"] == sil.text
    assert meta["epoch_ns"] == str(MISSION_EPOCH_NS) and meta["epoch_utc"] == "2030-01-01T00:00:00Z"


def test_log_times_start_at_the_epoch_and_the_project_reader_gives_run_time(tmp_path: Path) -> None:
    path = record(tmp_path / "a.mcap", epoch_ns=MISSION_EPOCH_NS, attachments=[])
    with path.open("rb") as f:
        times = [(m.log_time, m.publish_time) for _s, _c, m in make_reader(f).iter_messages()]
    assert summary_of(path).statistics.message_start_time == MISSION_EPOCH_NS  # type: ignore[union-attr]
    assert times == [(MISSION_EPOCH_NS + i * 10_000_000,) * 2 for i in range(20)]
    tf = TelemetryFile(path)
    assert tf.first_log_time() == 0
    assert [t for _topic, t, _m in tf.iter_messages()] == [i * 10_000_000 for i in range(20)]
    window = [(t, m.header.stamp_ns) for _topic, t, m in tf.iter_messages(start_ns=50_000_000, end_ns=80_000_000)]
    assert window == [(50_000_000, 50_000_000), (60_000_000, 60_000_000), (70_000_000, 70_000_000)]
    assert [m.log_time for _s, _c, m in tf.iter_raw(start_ns=190_000_000)] == [190_000_000]
    assert tf.attachments() == []


def test_a_file_without_a_summary_is_read_in_run_time_too(tmp_path: Path) -> None:
    path = record(tmp_path / "a.mcap", epoch_ns=MISSION_EPOCH_NS, attachments=[], chunk_size=600)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    summary_start = summary_of(path).chunk_indexes[-1].chunk_start_offset
    cut.write_bytes(data[: summary_start + 1])  # the last chunk cut: read by a linear scan
    tf = TelemetryFile(cut)
    assert not tf.seekable
    times = [t for _topic, t, _m in tf.iter_messages(end_ns=150_000_000)]
    assert times == [i * 10_000_000 for i in range(15)]
    assert 15 < len(list(tf.iter_messages())) < 20


def test_the_epoch_rule_and_bad_epochs() -> None:
    assert mission_epoch_ns(realtime=False) == MISSION_EPOCH_NS == 1_893_456_000_000_000_000
    assert mission_epoch_ns(realtime=True, wall_start_ns=1_766_000_000_123_000_000) == 1_766_000_000_123_000_000
    assert epoch_text(MISSION_EPOCH_NS + 5) == "2030-01-01T00:00:00.000000005Z"
    with pytest.raises(ValueError, match="wall-clock start"):
        mission_epoch_ns(realtime=True)
    with pytest.raises(ValueError, match="epoch_ns"):
        McapRecorder(Path("/nonexistent/never.mcap"), epoch_ns=-1)
    with pytest.raises(ValueError, match="cannot attach"):
        RunFile.read("/nonexistent/scenario.toml", TOML_MEDIA_TYPE)


def test_merged_deployment_writes_overrides_into_the_component_params() -> None:
    text = merged_deployment('name = "x"\n[[components]]\nname = "a"\ntype = "t"\nparams = { k = 1, j = 2 }\n'
                             '[[components]]\nname = "b"\ntype = "t"\n', {"a": {"k": 5}, "b": {"m": "v"}})
    assert tomllib.loads(text)["components"] == [{"name": "a", "type": "t", "params": {"k": 5, "j": 2}},
                                                 {"name": "b", "type": "t", "params": {"m": "v"}}]


@pytest.fixture(scope="module")
def toy_on_the_epoch(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The toy deployment run with its recorder on the mission epoch (as the runtime will configure it)."""
    out = tmp_path_factory.mktemp("toy_epoch") / "run"
    patch = pytest.MonkeyPatch()
    patch.setattr(fsw.runtime, "McapRecorder", functools.partial(McapRecorder, epoch_ns=MISSION_EPOCH_NS))
    try:
        assert main(["run", "--deployment", "toy", "--out", str(out), "--no-progress"]) == 0
    finally:
        patch.undo()
    return out


def test_replay_and_resimulation_of_an_epoch_recording_keep_run_time(toy_on_the_epoch: Path) -> None:
    mcap = toy_on_the_epoch / "telemetry.mcap"
    assert summary_of(mcap).statistics.message_start_time >= MISSION_EPOCH_NS  # type: ignore[union-attr]
    summary = json.loads((toy_on_the_epoch / "summary.json").read_text())
    assert 4.9 < summary["sim_time_s"] < 5.1
    seen: list[tuple[str, object]] = []
    Replayer(TelemetryFile(mcap), lambda topic, msg: seen.append((topic, msg)), rate=0, publish_clock=True).run()
    clocks = [m.time_ns for _t, m in seen if isinstance(m, ClockTick)]
    stamps = [m.header.stamp_ns for _t, m in seen if not isinstance(m, ClockTick)]  # type: ignore[attr-defined]
    assert clocks and clocks[0] == 0 and clocks[-1] == max(stamps) < 6_000_000_000
    report = resimulate(TelemetryFile(mcap), hardware=["counter", "camera"])
    assert report.identical and report.compared["/integrator/total"] == 50


def test_a_real_run_carries_its_deployment_version_and_commit(tmp_path_factory: pytest.TempPathFactory) -> None:
    mcap = sil_recording(tmp_path_factory)
    with mcap.open("rb") as f:
        reader = make_reader(f)
        attachments = {a.name: a for a in reader.iter_attachments()}
        [meta] = [m.metadata for m in reader.iter_metadata() if m.name == "run"]
    merged = tomllib.loads(attachments["deployment.toml"].data.decode())
    [sim] = [c for c in merged["components"] if c["name"] == "sim"]
    assert sim["params"]["scenario"].endswith("default.toml") and "run_seed" in sim["params"]
    assert meta["fsw_version"] == package_version() and meta["commit"] == source_commit()
    assert meta["seed"] == str(sim["params"]["run_seed"])
    summary = json.loads((mcap.parent / "summary.json").read_text())
    assert 9.9 < summary["sim_time_s"] < 10.1 and all(s["t"] < 10.1 for s in summary["stops"])


def test_damage_in_an_epoch_recording_is_reported_in_file_time_and_the_rest_read_in_run_time(
        tmp_path: Path) -> None:
    path = record(tmp_path / "a.mcap", epoch_ns=MISSION_EPOCH_NS, attachments=[], chunk_size=600)
    summary = summary_of(path)
    chunks = sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    damaged = bytearray(path.read_bytes())
    middle = chunks[len(chunks) // 2]
    damaged[middle.chunk_start_offset + middle.chunk_length - 12] ^= 0x10  # in the chunk's records
    [meta] = summary.metadata_indexes
    damaged[meta.offset + 40] ^= 0x01  # the unchecked metadata record too: the epoch is in every channel
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(damaged))
    tf = TelemetryFile(bad)
    times = [t for _topic, t, _m in tf.iter_messages()]
    [d] = [d for d in tf.damage if d.lost]
    assert (d.start_ns, d.end_ns) == (middle.message_start_time, middle.message_end_time)
    lost = [i * 10_000_000 for i in range(20) if d.covers(MISSION_EPOCH_NS + i * 10_000_000)]
    assert lost and times == [i * 10_000_000 for i in range(20) if i * 10_000_000 not in lost]


def test_a_deployment_names_its_epoch_and_a_bad_one_is_refused_naming_the_key(tmp_path):
    assert epoch_from_setting("2031-06-01T12:00:00Z", realtime=False, wall_start_ns=0) == 1_938_081_600 * 10**9
    assert epoch_from_setting("", realtime=False, wall_start_ns=7) == MISSION_EPOCH_NS
    assert epoch_from_setting("wall", realtime=False, wall_start_ns=7) == 7
    for bad in ("yesterday", "2031-06-01T12:00:00", "2031-06-01T12:00:00+02:00", "1960-01-01T00:00:00Z"):
        with pytest.raises(ValueError):
            epoch_from_setting(bad, realtime=False, wall_start_ns=0)
    toy = (DEPLOYMENTS_DIR / "toy.toml").read_text()
    bad_file = tmp_path / "bad.toml"
    bad_file.write_text(toy + '\n[recorder]\nepoch = "noon"\n')
    assert main(["check", str(bad_file)]) == 2
    good = tmp_path / "good.toml"
    good.write_text(toy + '\n[recorder]\nepoch = "2031-06-01T12:00:00Z"\n')
    assert main(["run", "--deployment", str(good), "--duration", "1", "--out", str(tmp_path / "run"),
                 "--no-progress"]) == 0
    assert summary_of(tmp_path / "run" / "telemetry.mcap").statistics.message_start_time >= 1_938_081_600 * 10**9  # type: ignore[union-attr]
