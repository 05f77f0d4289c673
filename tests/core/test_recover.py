"""`fsw recover` turns a file cut by a crash (SIGKILL, a full disk) into a finalised MCAP that the standard
mcap readers read, with every message of every complete chunk, byte for byte; a damaged or truncated
chunk is reported by index and time range and never written as good."""

from __future__ import annotations

import io
import signal
import subprocess
import sys
import textwrap
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import Writer

from fsw.cli import main
from fsw.examples import Sample
from fsw.messages import Header, encode_json, with_header
from fsw.msgs.core import Event
from fsw.msgs.sensors import Image
from fsw.recorder import McapRecorder
from fsw.recover import recover

Msg = tuple[str, int, int, bytes]
"""(topic, log time, sequence, payload) of one message."""


def record_run(path: Path, *, messages: int = 400, chunk_size: int = 4096, compression: str = "lz4") -> None:
    """A real recording: samples, events and small camera images, in many chunks, with run metadata."""
    rng = np.random.default_rng(7)
    rec = McapRecorder(path, chunk_size=chunk_size, compression=compression, metadata={"seed": "7", "run": "t"})
    for i in range(messages):
        stamp = 10_000_000 * i
        rec.record("/counter", with_header(Sample(value=float(i)), Header(seq=i, stamp_ns=stamp, source="c")))
        if i % 10 == 0:
            rec.record("/fsw/events", with_header(Event(message=f"event {i}"), Header(seq=i, stamp_ns=stamp)))
        if i % 25 == 0:
            pixels = rng.integers(0, 255, (8, 8), dtype=np.uint8)
            image = Image(camera="navcam", width=8, height=8, encoding="mono8", data=pixels)
            rec.record("/cam", with_header(image, Header(seq=i, stamp_ns=stamp, source="cam")))
    rec.close()
    assert rec.lost == 0 and rec.finalised


def chunks_of(data: bytes) -> list[tuple[int, int, list[Msg]]]:
    """(start offset, end offset, messages) of every chunk of a finalised file, in file order."""
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None
    topics = {cid: ch.topic for cid, ch in summary.channels.items()}
    out = []
    for index in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
        record = next(iter(StreamReader(io.BytesIO(data[index.chunk_start_offset:]), skip_magic=True,
                                        emit_chunks=True).records))
        assert isinstance(record, Chunk)
        msgs = [(topics[r.channel_id], r.log_time, r.sequence, r.data) for r in breakup_chunk(record)
                if isinstance(r, Message)]
        out.append((index.chunk_start_offset, index.chunk_start_offset + index.chunk_length, msgs))
    return out


def standard_read(path: Path) -> list[Msg]:
    """Messages as the standard readers see them: the indexed reader (with the summary) and the streaming
    reader with CRC checks must agree."""
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        indexed = [(ch.topic, m.log_time, m.sequence, m.data) for _, ch, m in reader.iter_messages()]
        assert summary.statistics.message_count == len(indexed)
    with open(path, "rb") as f:
        streamed = [(ch.topic, m.log_time, m.sequence, m.data)
                    for _, ch, m in NonSeekingReader(f, validate_crcs=True).iter_messages()]
    assert Counter(indexed) == Counter(streamed)
    return indexed


def expected_after_cut(chunks: list[tuple[int, int, list[Msg]]], cut: int) -> tuple[list[Msg], bool]:
    """Messages of the chunks wholly before `cut`, and whether a chunk was cut through."""
    kept = [m for start, end, msgs in chunks if end <= cut for m in msgs]
    return kept, any(start < cut < end for start, end, _ in chunks)


@pytest.fixture(scope="module")
def recording(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    path = tmp_path_factory.mktemp("rec") / "telemetry.mcap"
    record_run(path)
    return path.read_bytes()


def recover_cut(data: bytes, cut: int, tmp_path: Path) -> tuple[int, list[Msg], str]:
    source, out = tmp_path / f"cut{cut}.mcap", tmp_path / f"cut{cut}.recovered.mcap"
    source.write_bytes(data[:cut])
    code = main(["recover", str(source), "-o", str(out)])
    return code, standard_read(out), str(out)


def test_the_standard_readers_cannot_read_a_cut_file_but_its_recovery_they_can(recording: bytes, tmp_path: Path):
    cut = len(recording) * 2 // 3
    with pytest.raises(McapError):
        list(make_reader(io.BytesIO(recording[:cut])).iter_messages())
    code, messages, _ = recover_cut(recording, cut, tmp_path)
    kept, partial = expected_after_cut(chunks_of(recording), cut)
    assert len(kept) > 100 and partial and code == 1
    assert sorted(messages) == sorted(kept)


def test_every_cut_point_keeps_every_message_of_every_complete_chunk(recording: bytes, tmp_path: Path,
                                                                     capsys: pytest.CaptureFixture[str]):
    chunks = chunks_of(recording)
    start, end, _ = chunks[3]
    cuts = [start, start + 1, (start + end) // 2, end - 1, end, end + 5, chunks[-1][1], len(recording) - 1,
            len(recording)]
    for cut in cuts:
        code, messages, out = recover_cut(recording, cut, tmp_path)
        kept, partial = expected_after_cut(chunks, cut)
        assert sorted(messages) == sorted(kept), cut
        assert code == (1 if partial else 0), cut
        report = capsys.readouterr().out
        assert f"recovered: {len(kept)} messages" in report and out in report
        if partial:
            lost = next(i for i, (s, e, _) in enumerate(chunks) if s < cut < e)
            assert f"lost: chunk #{lost} at byte {chunks[lost][0]}" in report and "truncated" in report


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(fraction=st.floats(0.0, 1.0))
def test_any_truncation_recovers_exactly_the_complete_chunks(recording: bytes, tmp_path: Path, fraction: float):
    cut = 8 + round(fraction * (len(recording) - 8))
    source, out = tmp_path / "cut.mcap", tmp_path / "out.mcap"
    source.write_bytes(recording[:cut])
    report = recover(source, out)
    kept, partial = expected_after_cut(chunks_of(recording), cut)
    assert sorted(standard_read(out)) == sorted(kept)
    assert report.messages == len(kept) and bool(report.lost_chunks) == partial


def test_a_flipped_bit_in_a_chunk_is_reported_with_its_time_range_and_left_out(recording: bytes, tmp_path: Path,
                                                                               capsys: pytest.CaptureFixture[str]):
    chunks = chunks_of(recording)
    start, end, lost_msgs = chunks[5]
    damaged = bytearray(recording)
    damaged[(start + end) // 2] ^= 0x10
    source, out = tmp_path / "flipped.mcap", tmp_path / "flipped.recovered.mcap"
    source.write_bytes(bytes(damaged))
    assert main(["recover", str(source), "-o", str(out)]) == 1
    report = capsys.readouterr().out
    first, last = min(m[1] for m in lost_msgs), max(m[1] for m in lost_msgs)
    assert (f"lost: chunk #5 at byte {start}, log time {first / 1e9:.3f} s .. {last / 1e9:.3f} s, "
            f"{len(lost_msgs)} messages (per its message index): ") in report
    assert "CRC mismatch" in report or "does not decompress" in report
    expected = [m for i, (_, _, msgs) in enumerate(chunks) if i != 5 for m in msgs]
    assert sorted(standard_read(out)) == sorted(expected)


def test_a_damaged_record_length_resynchronises_on_the_next_good_chunk(recording: bytes, tmp_path: Path):
    chunks = chunks_of(recording)
    start, _, _ = chunks[4]
    damaged = bytearray(recording)
    damaged[start + 8] ^= 0x40  # the high byte of the chunk record's length: it now runs past the end
    source, out = tmp_path / "length.mcap", tmp_path / "out.mcap"
    source.write_bytes(bytes(damaged))
    report = recover(source, out)
    assert [c.index for c in report.lost_chunks] == [4] and "skipped" in report.lost_chunks[0].reason
    expected = [m for i, (_, _, msgs) in enumerate(chunks) if i != 4 for m in msgs]
    assert sorted(standard_read(out)) == sorted(expected)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(position=st.floats(0.0, 1.0), bit=st.integers(0, 7))
def test_a_flipped_bit_anywhere_never_yields_changed_messages(recording: bytes, tmp_path: Path, position: float,
                                                              bit: int):
    damaged = bytearray(recording)
    offset = 8 + round(position * (len(recording) - 9))
    damaged[offset] ^= 1 << bit
    source, out = tmp_path / "flip.mcap", tmp_path / "flip.out.mcap"
    source.write_bytes(bytes(damaged))
    recover(source, out)
    original = Counter(m for _, _, msgs in chunks_of(recording) for m in msgs)
    recovered = Counter(standard_read(out))
    assert not recovered - original


WRITER = textwrap.dedent("""
    import sys
    from fsw.examples import Sample
    from fsw.messages import Header, encode_json, with_header
    from fsw.recorder import McapRecorder

    rec = McapRecorder(sys.argv[1], chunk_size=4096)
    reported = 0
    for i in range(int(sys.argv[2])):
        rec.record("/counter", with_header(Sample(value=float(i)), Header(seq=i, stamp_ns=1000 * i, source="w")))
        if rec.messages_in_file != reported:
            reported = rec.messages_in_file
            print(reported, flush=True)
    rec.close()
""")


def test_a_writer_killed_with_sigkill_is_recovered_with_every_message_it_had_written(tmp_path: Path):
    path = tmp_path / "killed.mcap"
    limit, wanted = 2_000_000, 3000
    proc = subprocess.Popen([sys.executable, "-c", WRITER, str(path), str(limit)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None
        seen = 0
        for line in proc.stdout:
            seen = int(line)
            if seen >= wanted:
                break
        proc.send_signal(signal.SIGKILL)
    finally:
        proc.kill()
        proc.wait()
    assert proc.returncode == -signal.SIGKILL and seen >= wanted
    out = tmp_path / "killed.recovered.mcap"
    assert main(["recover", str(path)]) in (0, 1)
    messages = standard_read(out)
    count = len(messages)
    assert count >= seen
    assert sorted(messages) == [("/counter", 1000 * i, i, encode_json(with_header(
        Sample(value=float(i)), Header(seq=i, stamp_ns=1000 * i, source="w")))) for i in range(count)]


def test_attachments_metadata_schemas_and_channels_are_kept(tmp_path: Path):
    out = io.BytesIO()
    writer = Writer(out, chunk_size=200)
    writer.start("ros2", "test-lib")
    schema = writer.register_schema("S", "jsonschema", b"{}")
    channel = writer.register_channel("/a", "json", schema, {"k": "v"})
    writer.add_metadata("run", {"seed": "3"})
    writer.add_attachment(1, 2, "calib.yaml", "text/yaml", b"fx: 100\n")
    for i in range(40):
        writer.add_message(channel, i, b'{"i": %d}' % i, i, i)
    writer.finish()
    data = out.getvalue()
    source, target = tmp_path / "a.mcap", tmp_path / "a.recovered.mcap"
    source.write_bytes(data[: len(data) - 60])  # into the summary: every chunk complete
    report = recover(source, target)
    assert not report.lost
    with open(target, "rb") as f:
        reader = make_reader(f)
        assert reader.get_header().profile == "ros2"
        assert [(a.name, a.data) for a in reader.iter_attachments()] == [("calib.yaml", b"fx: 100\n")]
        assert [(m.name, m.metadata) for m in reader.iter_metadata()] == [("run", {"seed": "3"})]
        summary = reader.get_summary()
        assert summary is not None and summary.channels[channel].metadata == {"k": "v"}
        assert summary.schemas[schema].name == "S"
        assert [m.data for _, _, m in reader.iter_messages()] == [b'{"i": %d}' % i for i in range(40)]


def test_messages_whose_channel_was_in_a_lost_chunk_are_counted_lost(tmp_path: Path):
    out = io.BytesIO()
    writer = Writer(out, chunk_size=300)
    writer.start("", "")
    channel = writer.register_channel("/a", "json", writer.register_schema("S", "jsonschema", b"{}"))
    for i in range(60):
        writer.add_message(channel, i, b'{"i": %d}' % i, i, i)
    writer.finish()
    data = bytearray(out.getvalue())
    data[chunks_of(bytes(data))[0][1] - 10] ^= 0x01
    finalised, unfinalised = tmp_path / "f.mcap", tmp_path / "u.mcap"
    finalised.write_bytes(bytes(data))
    unfinalised.write_bytes(bytes(data[: chunks_of(out.getvalue())[-1][1]]))
    # With the input's summary, the channel is known: only the damaged chunk is lost.
    report = recover(finalised, tmp_path / "f.out.mcap")
    assert [c.index for c in report.lost_chunks] == [0] and not report.lost_records
    later = [m for _, _, msgs in chunks_of(out.getvalue())[1:] for m in msgs]
    assert sorted(standard_read(tmp_path / "f.out.mcap")) == sorted(later)
    # Without it, the later messages have no channel: counted lost, never written.
    report = recover(unfinalised, tmp_path / "u.out.mcap")
    assert report.lost_records and "whose channel record was lost" in report.lost_records[0]
    assert standard_read(tmp_path / "u.out.mcap") == []


@pytest.mark.parametrize("content, reason", [(None, "no such file"), (b"", "not an MCAP file (an empty file)"),
                                             (b"hello, not an mcap", "not an MCAP file (it starts with")])
def test_bad_input_exits_2_naming_the_path(tmp_path: Path, capsys: pytest.CaptureFixture[str], content: bytes | None,
                                           reason: str):
    path = tmp_path / "in.mcap"
    if content is not None:
        path.write_bytes(content)
    assert main(["recover", str(path)]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"fsw recover: error: {path}: {reason}")
    assert not (tmp_path / "in.recovered.mcap").exists()


def test_the_output_never_overwrites_the_input(recording: bytes, tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    path = tmp_path / "in.mcap"
    path.write_bytes(recording)
    assert main(["recover", str(path), "-o", str(path)]) == 2
    assert "would overwrite the input" in capsys.readouterr().err and path.read_bytes() == recording


def test_a_file_cut_right_after_its_magic_recovers_to_an_empty_readable_file(recording: bytes, tmp_path: Path):
    code, messages, _ = recover_cut(recording, 8, tmp_path)
    assert messages == [] and code == 0


@pytest.mark.parametrize("compression", ["zstd", "none"])
def test_every_compression_is_checked_and_copied(compression: str, tmp_path: Path):
    source = tmp_path / f"{compression}.mcap"
    record_run(source, messages=120, compression=compression)
    data = source.read_bytes()
    chunks = chunks_of(data)
    damaged = bytearray(data[: (chunks[-2][0] + chunks[-2][1]) // 2])  # cut through the last but one chunk
    damaged[(chunks[1][0] + chunks[1][1]) // 2] ^= 0x04
    source.write_bytes(bytes(damaged))
    report = recover(source, tmp_path / "out.mcap")
    assert [c.index for c in report.lost_chunks] == [1, len(chunks) - 2]
    expected = [m for i, (_, _, msgs) in enumerate(chunks) if i not in (1, len(chunks) - 2, len(chunks) - 1)
                for m in msgs]
    assert sorted(standard_read(tmp_path / "out.mcap")) == sorted(expected)


@settings(max_examples=80, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(which=st.integers(0, 10**6), position=st.floats(0.0, 1.0), bit=st.integers(0, 7))
def test_a_flipped_bit_in_a_chunk_loses_that_chunk_only_and_always_says_so(recording: bytes, tmp_path: Path,
                                                                           which: int, position: float, bit: int):
    chunks = chunks_of(recording)
    k = which % len(chunks)
    start, end, lost_msgs = chunks[k]
    damaged = bytearray(recording)
    damaged[start + round(position * (end - start - 1))] ^= 1 << bit
    source, out = tmp_path / "flip.mcap", tmp_path / "flip.out.mcap"
    source.write_bytes(bytes(damaged))
    report = recover(source, out)
    everything = Counter(m for _, _, msgs in chunks for m in msgs)
    recovered = Counter(standard_read(out))
    assert recovered in (everything, everything - Counter(lost_msgs))
    if recovered != everything:
        assert report.lost and report.chunks == len(chunks) - 1


def test_an_output_directory_that_does_not_exist_exits_2_naming_it(recording: bytes, tmp_path: Path,
                                                                   capsys: pytest.CaptureFixture[str]):
    path = tmp_path / "in.mcap"
    path.write_bytes(recording)
    assert main(["recover", str(path), "-o", str(tmp_path / "nowhere" / "out.mcap")]) == 2
    assert f"{tmp_path / 'nowhere'}: no such directory" in capsys.readouterr().err
