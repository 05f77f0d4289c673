"""ChunkedMcapWriter writes the same bytes as the mcap package's Writer, and files any reader indexes."""

from __future__ import annotations

import io

from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, Writer

from fsw.recorder import ChunkedMcapWriter

TOPICS = ("/a", "/b/c", "/tlm/x")
messages = st.lists(
    st.tuples(st.integers(0, len(TOPICS) - 1), st.integers(0, 10**12), st.binary(min_size=0, max_size=3000),
              st.integers(0, 2**32 - 1)),
    max_size=60,
)


def write(writer: Writer | ChunkedMcapWriter, items: list[tuple[int, int, bytes, int]]) -> None:
    writer.start("fsw", "test")
    schema = writer.register_schema("S", "jsonschema", b'{"type": "object"}')
    channels = [writer.register_channel(t, "json", schema, {"source": "c"}) for t in TOPICS]
    writer.add_metadata("run", {"seed": "1"})
    for channel, log_time, data, sequence in sorted(items, key=lambda m: m[1]):
        writer.add_message(channels[channel], log_time, data, log_time, sequence)
    writer.finish()


@settings(max_examples=40, deadline=None)
@given(messages, st.sampled_from([256, 4096, 1 << 20]), st.sampled_from(["lz4", "zstd", "none"]))
def test_bytes_equal_the_mcap_writer(items, chunk_size, compression):
    ours, theirs = io.BytesIO(), io.BytesIO()
    write(ChunkedMcapWriter(ours, chunk_size=chunk_size, compression=compression), items)
    kind = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression]
    write(Writer(theirs, chunk_size=chunk_size, compression=kind), items)
    assert ours.getvalue() == theirs.getvalue()


def test_flushed_chunks_stay_readable_with_an_index():
    out = io.BytesIO()
    w = ChunkedMcapWriter(out, chunk_size=1 << 20)
    w.start("fsw", "test")
    ch = w.register_channel("/a", "json", w.register_schema("S", "jsonschema", b"{}"))
    for k in range(30):
        w.add_message(ch, k * 1000, b'{"k": %d}' % k, k * 1000, k)
        if k % 7 == 0:
            w.flush()
    w.finish()
    reader = make_reader(io.BytesIO(out.getvalue()))
    summary = reader.get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 30 and len(summary.chunk_indexes) == 6
    assert [m.sequence for _, _, m in reader.iter_messages()] == list(range(30))
