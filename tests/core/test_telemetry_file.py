"""The indexed reader against the mcap library: same messages, same order (ties in file order), every
compression, files without message indexes, nulls read back as NaN, corrupt chunks refused cleanly."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from fsw.messages import decode_json, encode_json
from fsw.msgs.core import ClockTick, GroupTiming
from fsw.telemetry_file import JsonChannelDecoder, TelemetryFile

TOPICS = ("/a", "/b", "/c")


def write_mcap(path, messages, *, chunk_size=256, compression=CompressionType.LZ4, index_types=IndexType.ALL):
    """`messages`: (topic index, log time) in write order; each message is a ClockTick naming its position."""
    with path.open("wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=compression, index_types=index_types)
        writer.start()
        schema = writer.register_schema("fsw.msgs.core.ClockTick", "jsonschema", b"{}")
        ids = [writer.register_channel(t, "json", schema, {"fsw_type": "fsw.msgs.core.ClockTick"}) for t in TOPICS]
        for position, (topic, log_time) in enumerate(messages):
            data = encode_json(ClockTick(tick=position, time_ns=log_time))
            writer.add_message(ids[topic], log_time=log_time, data=data, publish_time=log_time + 1,
                               sequence=position)
        writer.finish()
    return path


def library_order(path, topics=None, start=None, end=None):
    with path.open("rb") as f:
        return [(c.topic, m.log_time, m.sequence, m.publish_time, m.data)
                for _, c, m in make_reader(f).iter_messages(topics=topics, starting_at=start, ending_before=end,
                                                            log_time_order=True)]


def our_order(path, topics=None, start=None, end=None):
    return [(c.topic, m.log_time, m.sequence, m.publish_time, m.data)
            for _, c, m in TelemetryFile(path).iter_raw(topics, start, end)]


messages_strategy = st.lists(st.tuples(st.integers(0, 2), st.integers(0, 50)), min_size=0, max_size=120)


@settings(max_examples=40, deadline=None)
@given(messages=messages_strategy, chunk_size=st.sampled_from([64, 300, 4096]))
def test_same_messages_in_the_same_order_as_the_mcap_library(tmp_path_factory, messages, chunk_size):
    path = write_mcap(tmp_path_factory.mktemp("h") / "f.mcap", messages, chunk_size=chunk_size)
    assert TelemetryFile(path).seekable
    assert our_order(path) == library_order(path)
    assert our_order(path, ["/a", "/c"], 10, 40) == library_order(path, ["/a", "/c"], 10, 40)


@pytest.mark.parametrize("compression", [CompressionType.NONE, CompressionType.LZ4, CompressionType.ZSTD])
def test_every_compression_and_typed_messages(tmp_path, compression):
    messages = [(i % 3, (7 * i) % 23) for i in range(200)]
    path = write_mcap(tmp_path / "f.mcap", messages, compression=compression)
    got = list(TelemetryFile(path).iter_messages())
    assert [(t, ns) for t, ns, _ in got] == [(t, ns) for t, ns, *_ in library_order(path)]
    assert all(isinstance(m, ClockTick) and m.time_ns == ns for _, ns, m in got)


def test_file_without_message_indexes_is_read_through_the_library(tmp_path):
    messages = [(i % 3, 100 - i) for i in range(100)]
    path = write_mcap(tmp_path / "f.mcap", messages, index_types=IndexType.CHUNK)
    tf = TelemetryFile(path)
    assert tf.seekable and not tf._indexable()
    assert our_order(path) == library_order(path)
    assert tf.first_log_time() == 1


def test_topic_counts_and_selection_by_channel(tmp_path):
    path = write_mcap(tmp_path / "f.mcap", [(i % 3, i) for i in range(90)])
    tf = TelemetryFile(path)
    assert tf.topic_counts() == {"/a": 30, "/b": 30, "/c": 30}
    picked = [t for t, _, _ in tf.iter_messages(select=lambda channel: channel.topic != "/b")]
    assert len(picked) == 60 and "/b" not in picked and tf.stats.messages == 60


def test_nulls_standing_for_nan_decode_as_decode_json_does():
    msg = GroupTiming(group="nav", cycles=3, overruns=0, exec_mean_us={"a": math.nan, "b": 2.0},
                      exec_max_us={"a": 1.0}, group_max_us=math.inf)
    data = encode_json(msg)
    assert b"null" in data
    ours = JsonChannelDecoder(GroupTiming, "/fsw/timing")(data)
    theirs = decode_json(data, GroupTiming)
    assert encode_json(ours) == encode_json(theirs)
    assert math.isnan(ours.group_max_us) and math.isnan(ours.exec_mean_us["a"]) and ours.exec_mean_us["b"] == 2.0


def test_damaged_chunk_in_an_indexed_file_is_reported_and_skipped(tmp_path):
    path = write_mcap(tmp_path / "f.mcap", [(i % 3, i) for i in range(300)], chunk_size=4096)
    with path.open("rb") as f:
        first_chunk = make_reader(f).get_summary().chunk_indexes[0]
    data = bytearray(path.read_bytes())
    middle = first_chunk.chunk_start_offset + first_chunk.chunk_length // 2
    data[middle: middle + 64] = bytes(64)
    path.write_bytes(bytes(data))
    tf = TelemetryFile(path)
    got = list(tf.iter_messages())
    assert [d.chunk for d in tf.damage] == [0] and "chunk 0" in tf.damage_warnings()[0]
    assert all(ns > first_chunk.message_end_time for _, ns, _ in got) and len(got) > 0


def same_as_nulls_to_nan(typ, msg):
    """The compiled fix and fsw.messages' generic walk give the same value (NaN and None told apart)."""
    import copy

    import msgspec

    from fsw.messages import _nulls_to_nan
    from fsw.telemetry_file import nan_fixer

    info = msgspec.inspect.type_info(typ)
    raw = msgspec.json.decode(encode_json(msg))
    fix = nan_fixer(info) or (lambda v: v)
    assert repr(fix(copy.deepcopy(raw))) == repr(_nulls_to_nan(raw, info))
    assert repr(JsonChannelDecoder(typ, "/x")(encode_json(msg))) == repr(decode_json(encode_json(msg), typ))


floats = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=60, deadline=None)
@given(values=st.lists(floats, max_size=6), value=floats, text=st.text(max_size=3), flag=st.booleans())
def test_compiled_null_fix_matches_the_generic_walk(values, value, text, flag):
    from components.safeguard.messages import Avoidance
    from fsw.msgs.core import TelemetryFrame
    from fsw.msgs.mission import FaultStatus

    same_as_nulls_to_nan(Avoidance, Avoidance(arcs=values, arc_free_m=values[::-1], min_ttc_s=value,
                                              steer_bias=value, reason=text, stop=flag))
    same_as_nulls_to_nan(GroupTiming, GroupTiming(group=text, cycles=1, overruns=0, group_max_us=value,
                                                  exec_mean_us={str(i): v for i, v in enumerate(values)},
                                                  exec_max_us={}))
    same_as_nulls_to_nan(TelemetryFrame, TelemetryFrame(component=text, values={"a": value, "b": text, "c": flag}))
    same_as_nulls_to_nan(FaultStatus, FaultStatus(fault_id=text, kind="k", target="t", start_s=1.0,
                                                  end_s=None if flag else value, active=flag))
