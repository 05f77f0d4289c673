"""The MCAP reader never returns changed data silently: damaged chunks, indexes, summaries and truncated
files are reported by chunk and log-time range, and the CLI tools say so and exit 1 (never 3)."""

from __future__ import annotations

import struct
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader

from fsw.cli import DEPLOYMENTS_DIR, main
from fsw.messages import Header, Message, with_header
from fsw.msgs.core import ClockTick, Event, TelemetryFrame
from fsw.msgs.nav import HazardMap
from fsw.msgs.sensors import Image
from fsw.recorder import McapRecorder
from fsw.telemetry_file import MCAP_MAGIC, TelemetryFile, TelemetryFileError

Record = tuple[str, int, int, bytes]  # topic, log time, sequence, data


def sample_messages() -> list[tuple[str, Message]]:
    """About 200 messages on five topics and three encodings (JSON, NaN arrays, protobuf images), with
    bursts at one instant, stamped in publish order as a run stamps them."""
    rng = np.random.default_rng(7)
    out: list[tuple[str, Message]] = []
    for i in range(60):
        t = 10_000_000 * (i // 3)  # three messages per instant
        hazard = rng.random((6, 6)).astype(np.float32)
        hazard[rng.random((6, 6)) < 0.3] = np.nan
        items: list[tuple[str, Message]] = [
            ("/clock", ClockTick(tick=i, time_ns=t)),
            ("/tlm/loc", TelemetryFrame(component="loc", values={"nis": float(rng.random()), "ok": i % 2 == 0})),
        ]
        if i % 2 == 0:
            items.append(("/nav/hazard", HazardMap(resolution_m=0.1, origin_x_m=0.0, origin_y_m=-0.3, step_m=hazard,
                                                   tilt_deg=hazard, roughness_m=hazard, goodness=hazard)))
        if i % 3 == 0:
            pixels = rng.integers(0, 256, (12, 16), dtype=np.uint8)
            items.append(("/camera/left", Image(width=16, height=12, data=pixels, camera="navcam_left")))
        if i % 10 == 0:
            items.append(("/fsw/events", Event(message=f"event {i}", event_id="x", args={"i": i})))
        for k, (topic, msg) in enumerate(items):
            out.append((topic, with_header(msg, Header(seq=3 * i + k, stamp_ns=t, source="test"))))
    return out


def record_file(path: Path, *, chunk_size: int = 2048) -> Path:
    recorder = McapRecorder(path, chunk_size=chunk_size, compression="lz4")
    for topic, msg in sample_messages():
        recorder.record(topic, msg)
    recorder.close()
    return path


def library_records(path: Path) -> list[Record]:
    """The messages as the mcap library reads them from an intact file (the reference)."""
    with path.open("rb") as f:
        return [(c.topic, m.log_time, m.sequence, bytes(m.data))
                for _s, c, m in make_reader(f).iter_messages(log_time_order=True)]


def read_back(path: Path) -> tuple[list[Record], TelemetryFile]:
    tf = TelemetryFile(path)
    got = []
    for channel, seq, log_time, _publish, data in tf.iter_records():
        got.append((channel.topic, log_time, seq, bytes(data)))
        tf.decode_record(tf._schema(channel), channel, seq, log_time, data)  # no decoder may raise
    return got, tf


def check_nothing_silent(original: list[Record], data: bytes, path: Path) -> str:
    """Read a damaged copy: what comes back is original data, and whatever is missing lies in a reported
    damaged range. Returns "intact", "reported" or "refused" (not an MCAP file any more)."""
    path.write_bytes(data)
    try:
        got, tf = read_back(path)
    except TelemetryFileError as exc:
        assert data[:8] != MCAP_MAGIC, f"refused a file whose magic is intact: {exc}"
        return "refused"
    damage = tf.damage
    extra = Counter(got) - Counter(original)
    assert not extra, f"returned changed or duplicated data: {list(extra)[:3]} (damage: {damage})"
    missing = Counter(original) - Counter(got)
    if not damage:
        assert got == original, "messages missing or reordered without any damage reported"
        return "intact"
    for topic, log_time, _seq, _data in missing:
        assert any(d.lost != 0 and d.covers(log_time) for d in damage), (
            f"{topic} at {log_time} lost outside every reported range: {[d.describe() for d in damage]}")
    assert all(d.where and d.reason for d in damage)
    return "reported"


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[bytes, list[Record]]:
    path = record_file(tmp_path_factory.mktemp("rec") / "small.mcap")
    original = library_records(path)
    assert len(original) > 150 and len({t for t, *_ in original}) == 5
    return path.read_bytes(), original


def summary_chunks(data: bytes, tmp: Path) -> list:
    path = tmp / "probe.mcap"
    path.write_bytes(data)
    with path.open("rb") as f:
        return sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)


# -- deterministic damage -----------------------------------------------------------------------------


def test_intact_recording_reads_back_exactly_without_damage(recording, tmp_path):
    data, original = recording
    assert check_nothing_silent(original, data, tmp_path / "f.mcap") == "intact"


def test_a_flipped_bit_in_an_image_chunk_is_reported_by_chunk_and_time_never_returned(recording, tmp_path):
    data, original = recording
    chunks = summary_chunks(data, tmp_path)
    k = len(chunks) // 2
    ci = chunks[k]
    damaged = bytearray(data)
    damaged[ci.chunk_start_offset + ci.chunk_length - 20] ^= 0x10  # in the compressed records
    assert check_nothing_silent(original, bytes(damaged), tmp_path / "f.mcap") == "reported"
    got, tf = read_back(tmp_path / "f.mcap")
    [d] = tf.damage
    assert d.chunk == k and (d.start_ns, d.end_ns) == (ci.message_start_time, ci.message_end_time)
    assert d.lost == len(original) - len(got) > 0
    line = tf.damage_warnings()[0]
    assert str(tmp_path / "f.mcap") in line and f"chunk {k} at byte {ci.chunk_start_offset}" in line
    assert f"log time {ci.message_start_time / 1e9:.9f} s" in line and "lost" in line


def test_a_flipped_bit_in_the_summary_falls_back_to_a_linear_scan(recording, tmp_path, capsys):
    data, original = recording
    chunks = summary_chunks(data, tmp_path)
    last = chunks[-1]
    summary_at = last.chunk_start_offset + last.chunk_length + last.message_index_length + 13  # after data end
    damaged = bytearray(data)
    damaged[summary_at + (len(data) - summary_at) // 2] ^= 0x01
    path = tmp_path / "f.mcap"
    assert check_nothing_silent(original, bytes(damaged), path) == "reported"
    got, tf = read_back(path)
    assert Counter(got) == Counter(original)
    assert [d.where for d in tf.damage] == ["summary section"] and "CRC mismatch" in tf.damage[0].reason
    assert main(["replay", str(path), "--rate", "0"]) == 1
    err = capsys.readouterr().err
    assert f"warning: {path}: summary section" in err and "Traceback" not in err


def entry_offsets(data: bytes, ci) -> list[tuple[int, int]]:
    """(byte of the record, entry count) of each message index record after a chunk."""
    pos = ci.chunk_start_offset + ci.chunk_length
    out = []
    while pos < ci.chunk_start_offset + ci.chunk_length + ci.message_index_length:
        _op, length = struct.unpack_from("<BQ", data, pos)
        _cid, byte_length = struct.unpack_from("<HI", data, pos + 9)
        out.append((pos, byte_length // 16))
        pos += 9 + length
    return out


@pytest.mark.parametrize("change", ["offset outside the chunk", "log time", "entry dropped", "offset moved"])
def test_message_index_entries_that_disagree_with_the_chunk_are_reported(recording, tmp_path, change):
    data, original = recording
    chunks = summary_chunks(data, tmp_path)
    k = 5
    ci = chunks[k]
    at, count = max(entry_offsets(data, ci), key=lambda item: item[1])
    assert count >= 2
    damaged = bytearray(data)
    first_entry = at + 15
    if change == "offset outside the chunk":
        struct.pack_into("<Q", damaged, first_entry + 8, ci.uncompressed_size + 100)
    elif change == "log time":
        (t,) = struct.unpack_from("<Q", damaged, first_entry)
        struct.pack_into("<Q", damaged, first_entry, t + 1)
    elif change == "entry dropped":  # one entry fewer, both lengths kept consistent: a message unindexed
        _op, length = struct.unpack_from("<BQ", damaged, at)
        struct.pack_into("<Q", damaged, at + 1, length - 16)
        struct.pack_into("<I", damaged, at + 11, (count - 1) * 16)
        del damaged[at + 15 + (count - 1) * 16: at + 15 + count * 16]
        damaged[at + 15 + (count - 1) * 16: at + 15 + (count - 1) * 16] = bytes(16)  # keep every offset
    else:  # the second entry points at the first entry's record
        (o,) = struct.unpack_from("<Q", damaged, first_entry + 8)
        struct.pack_into("<Q", damaged, first_entry + 24, o)
    outcome = check_nothing_silent(original, bytes(damaged), tmp_path / "f.mcap")
    assert outcome == "reported"
    _got, tf = read_back(tmp_path / "f.mcap")
    assert any(d.chunk == k for d in tf.damage), [d.describe() for d in tf.damage]


def test_a_truncated_recording_reports_what_may_be_lost_after_its_last_good_chunk(recording, tmp_path):
    data, original = recording
    chunks = summary_chunks(data, tmp_path)
    cut = chunks[3].chunk_start_offset + chunks[3].chunk_length // 2
    path = tmp_path / "f.mcap"
    assert check_nothing_silent(original, data[:cut], path) == "reported"
    got, tf = read_back(path)
    assert tf.stats.recovered and len(got) > 0
    [d] = tf.damage
    assert d.chunk == 3 and d.start_ns == chunks[2].message_end_time and d.end_ns is None
    assert "log time" in tf.damage_warnings()[0] and "end" in tf.damage_warnings()[0]


def test_a_duplicated_chunk_is_never_returned_twice(recording, tmp_path):
    data, original = recording
    ci = summary_chunks(data, tmp_path)[2]
    end = ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
    damaged = data[:end] + data[ci.chunk_start_offset:end] + data[end:]
    assert check_nothing_silent(original, damaged, tmp_path / "f.mcap") == "reported"


# -- the command-line tools ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("toy")
    small_chunks = out / "toy_small_chunks.toml"
    small_chunks.write_text((DEPLOYMENTS_DIR / "toy.toml").read_text() + "\n[recorder]\nchunk_size = 16384\n")
    assert main(["run", "--deployment", str(small_chunks), "--out", str(out / "run"), "--no-progress"]) == 0
    return out / "run" / "telemetry.mcap"


def damage_middle_chunk(source: Path, target: Path) -> tuple[int, int, int]:
    data = bytearray(source.read_bytes())
    chunks = summary_chunks(bytes(data), target.parent)
    k = len(chunks) // 2
    ci = chunks[k]
    data[ci.chunk_start_offset + ci.chunk_length // 2] ^= 0x04
    target.write_bytes(bytes(data))
    return k, ci.message_start_time, ci.message_end_time


@pytest.mark.parametrize("command", ["replay", "resim", "report"])
def test_replay_resim_and_report_warn_by_chunk_and_time_and_exit_1(toy_run, tmp_path, capsys, command):
    path = tmp_path / "damaged.mcap"
    k, start_ns, _end_ns = damage_middle_chunk(toy_run, path)
    argv = {"replay": ["replay", str(path), "--rate", "0"], "resim": ["replay", str(path), "--resim"],
            "report": ["report", str(path), "--out", str(tmp_path / "report")]}[command]
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert f"warning: {path}: chunk {k} at byte" in err and f"log time {start_ns / 1e9:.9f} s" in err
    assert "lost" in err and "Traceback" not in err and "internal error" not in err


def test_the_intact_toy_run_still_replays_with_exit_0(toy_run, capsys):
    assert main(["replay", str(toy_run), "--rate", "0"]) == 0
    assert "warning" not in capsys.readouterr().err


# -- property: any damage is returned exactly or reported ---------------------------------------------


Mutation = tuple[str, list[int]]


@st.composite
def mutations(draw: st.DrawFn, n: int) -> Mutation:
    """Flipped bits (byte, bit), a truncation, a zeroed range, or a range copied over or inserted elsewhere
    (described, not applied, so a failing example prints short)."""
    kind = draw(st.sampled_from(["flip", "flips", "truncate", "zero", "copy over", "insert copy"]))
    if kind in ("flip", "flips"):
        count = 1 if kind == "flip" else draw(st.integers(2, 8))
        return kind, [v for _ in range(count) for v in (draw(st.integers(8, n - 1)), draw(st.integers(0, 7)))]
    if kind == "truncate":
        return kind, [draw(st.integers(8, n - 1))]
    return kind, [draw(st.integers(8, n - 1)), draw(st.integers(1, 600)), draw(st.integers(8, n - 1))]


def apply(data: bytes, mutation: Mutation) -> bytes:
    kind, args = mutation
    out = bytearray(data)
    if kind in ("flip", "flips"):
        for at, bit in zip(args[::2], args[1::2], strict=True):
            out[at] ^= 1 << bit
    elif kind == "truncate":
        del out[args[0]:]
    else:
        start, length, source = args
        if kind == "zero":
            out[start: start + length] = bytes(len(out[start: start + length]))
        elif kind == "copy over":
            piece = bytes(out[source: source + length])
            out[start: start + len(piece)] = piece
            del out[len(data):]
        else:
            out[start:start] = out[source: source + length]
    return bytes(out)


def fuzz_reader(recording, tmp_path: Path, outcomes: Counter[str]):  # type: ignore[no-untyped-def]
    data, original = recording

    @given(mutation=mutations(len(data)))
    def run(mutation: Mutation) -> None:
        outcomes[check_nothing_silent(original, apply(data, mutation), tmp_path / "fuzz.mcap")] += 1

    return run


FUZZ = dict(deadline=None, database=None, derandomize=True, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                                   HealthCheck.too_slow])


def test_damaged_files_are_read_exactly_or_reported(recording, tmp_path):
    outcomes: Counter[str] = Counter()
    settings(max_examples=100, **FUZZ)(fuzz_reader(recording, tmp_path, outcomes))()
    assert outcomes["reported"] > 50


@pytest.mark.slow
@pytest.mark.fuzz
def test_damaged_files_are_read_exactly_or_reported_2000_examples(recording, tmp_path):
    outcomes: Counter[str] = Counter()
    settings(max_examples=2000, **FUZZ)(fuzz_reader(recording, tmp_path, outcomes))()
    print("reader fuzz outcomes:", dict(outcomes))
    assert sum(outcomes.values()) >= 2000 and outcomes["reported"] > 1000


def test_a_message_that_does_not_decode_is_reported_with_its_channel_and_time(tmp_path, capsys):
    from mcap.writer import Writer

    path = tmp_path / "bad_payload.mcap"
    with path.open("wb") as f:
        writer = Writer(f)
        writer.start()
        schema = writer.register_schema("fsw.msgs.core.ClockTick", "jsonschema", b"{}")
        channel = writer.register_channel("/clock", "json", schema, {"fsw_type": "fsw.msgs.core.ClockTick"})
        for i, data in enumerate([b'{"tick": 1, "time_ns": 5}', b'{"tick": "one"}', b"[[[["]):
            writer.add_message(channel, log_time=10 + i, data=data, publish_time=10 + i, sequence=i)
        writer.finish()
    tf = TelemetryFile(path)
    got = list(tf.iter_messages())
    assert [m.tick for _, _, m in got] == [1]
    [d] = tf.damage
    assert (d.where, d.start_ns, d.end_ns, d.lost) == ("channel /clock", 11, 12, 2) and "undecodable" in d.reason
    assert main(["replay", str(path), "--rate", "0"]) == 1
    assert "channel /clock, log time 0.000000011 s..0.000000012 s" in capsys.readouterr().err


def test_a_damaged_run_metadata_record_stops_resimulation_with_exit_1(toy_run, tmp_path, capsys):
    data = bytearray(toy_run.read_bytes())
    with toy_run.open("rb") as f:
        [index] = make_reader(f).get_summary().metadata_indexes
    data[index.offset + 1] ^= 0x40  # the record's length
    path = tmp_path / "meta.mcap"
    path.write_bytes(bytes(data))
    assert main(["replay", str(path), "--resim"]) == 1
    err = capsys.readouterr().err
    assert f"warning: {path}: metadata record at byte {index.offset}" in err and "cannot re-simulate" in err
