"""The recorder owns its errors: a message it cannot encode is counted lost and the next ones are written; a
failed write (a full disk) never reaches the publisher, names the path, is reported once, counts every
later message lost, and the file is left finalised or recoverable."""

from __future__ import annotations

import errno
import io
import os
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader

from bus import create_bus
from fsw.examples import Sample
from fsw.messages import Header, encode_json, with_header
from fsw.msgs.core import Event
from fsw.recorder import McapRecorder
from fsw.recover import recover

ENOSPC_TEXT = f"[Errno {errno.ENOSPC}] {os.strerror(errno.ENOSPC)}"


class FullDisk(io.BytesIO):
    """A file on a disk with `capacity` bytes: a write past it writes what fits, then fails with ENOSPC
    (as write(2) does); truncating frees the space again."""

    def __init__(self, capacity: int, name: str = "/fake/run/telemetry.mcap") -> None:
        super().__init__()
        self.capacity = capacity
        self.name = name
        self.failed_writes = 0

    def write(self, data: Any) -> int:
        data = bytes(data)
        room = max(0, self.capacity - self.tell())
        if len(data) > room:
            super().write(data[:room])
            self.failed_writes += 1
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return super().write(data)


class Pipe(FullDisk):
    """The same disk seen through a stream that cannot seek (a pipe): the file cannot be cut back."""

    def seekable(self) -> bool:
        return False


def sample(i: int) -> Sample:
    return with_header(Sample(value=float(i)), Header(seq=i, stamp_ns=1_000_000 * i, source="counter"))


def read_messages(data: bytes) -> list[tuple[str, int, bytes]]:
    reader = make_reader(io.BytesIO(data))
    return [(channel.topic, message.sequence, message.data) for _, channel, message in reader.iter_messages()]


def expected(indices: range) -> list[tuple[str, int, bytes]]:
    return [("/counter", i, encode_json(sample(i))) for i in indices]


def feed(recorder: McapRecorder, count: int, start: int = 0) -> None:
    for i in range(start, start + count):
        recorder.record("/counter", sample(i))


def test_a_message_it_cannot_encode_is_counted_lost_not_logged_and_later_ones_are_written():
    out = io.BytesIO()
    rec = McapRecorder(out, chunk_size=512)
    feed(rec, 3)
    unencodable = with_header(Event(message="x", args={"handle": object()}), Header(seq=9, stamp_ns=5))
    rec.record("/fsw/events", unencodable)
    rec.record("/fsw/events", with_header(Event(message="fine"), Header(seq=10, stamp_ns=6)))
    feed(rec, 3, start=3)
    rec.close()
    assert rec.lost == 1 and rec.errors == {"encode": 1} and rec.skipped == 0
    assert rec.logged == 7 and rec.failure is None and rec.finalised
    assert rec.error_details["encode"].startswith("/fsw/events: ") and "object" in rec.error_details["encode"]
    messages = read_messages(out.getvalue())
    assert [m for m in messages if m[0] == "/counter"] == expected(range(6))
    assert [m[1] for m in messages if m[0] == "/fsw/events"] == [10]
    assert len(messages) == rec.logged


def test_a_message_that_is_not_a_message_type_is_counted_lost():
    out = io.BytesIO()
    rec = McapRecorder(out)
    rec.record("/odd", {"not": "a Message"})
    feed(rec, 2)
    rec.close()
    assert rec.lost == 1 and rec.errors == {"channel": 1} and rec.logged == 2
    assert read_messages(out.getvalue()) == expected(range(2))


def test_excluded_topics_are_skipped_not_lost():
    rec = McapRecorder(io.BytesIO(), exclude=["^/counter$"])
    feed(rec, 4)
    rec.close()
    assert (rec.skipped, rec.lost, rec.logged) == (4, 0, 0)


def run_until_full(capacity: int, messages: int = 600, stream: FullDisk | None = None, chunk_size: int = 2048,
                   compression: str = "lz4") -> tuple[McapRecorder, FullDisk, list[str]]:
    disk = stream if stream is not None else FullDisk(capacity)
    calls: list[str] = []
    rec = McapRecorder(disk, chunk_size=chunk_size, compression=compression, on_failure=calls.append)
    feed(rec, messages)
    return rec, disk, calls


def test_a_full_disk_never_raises_into_the_publisher_names_the_path_and_is_reported_once():
    rec, disk, calls = run_until_full(capacity=12_000)
    assert disk.failed_writes >= 1
    assert rec.failure == f"telemetry /fake/run/telemetry.mcap: {ENOSPC_TEXT}"
    assert calls == [rec.failure]
    assert rec.logged + rec.lost == 600 and rec.lost > 0
    assert rec.lost == sum(rec.errors.values()) == rec.errors["write"]
    assert rec.logged == rec.messages_in_file
    feed(rec, 10, start=600)
    assert rec.lost + rec.logged == 610 and calls == [rec.failure.split(";")[0]]


def test_after_a_full_disk_close_writes_the_summary_of_the_complete_chunks_when_it_fits():
    # Cutting the file back frees the part of the chunk that did not fit: room for the summary.
    rec, disk, calls = run_until_full(capacity=50_000, messages=2000, chunk_size=16384, compression="none")
    written_before_close = rec.logged
    rec.close()
    assert rec.finalised and len(calls) == 1
    assert rec.failure is not None and rec.failure.startswith(f"telemetry /fake/run/telemetry.mcap: {ENOSPC_TEXT}; ")
    assert "finalised with" in rec.failure and "\n" not in rec.failure
    data = disk.getvalue()
    assert read_messages(data) == expected(range(written_before_close))
    summary = make_reader(io.BytesIO(data)).get_summary()
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == rec.logged == written_before_close


def test_when_even_the_summary_does_not_fit_the_file_is_left_recoverable_and_failure_says_so(tmp_path: Path):
    # Enough for the header, the metadata and two chunks, not for the summary after them.
    probe = FullDisk(1 << 30)
    McapRecorder(probe, chunk_size=2048, metadata={"seed": "1"}).close()
    header_size = len(probe.getvalue())
    rec, disk, calls = run_until_full(capacity=0, stream=FullDisk(header_size + 2 * 1000))
    rec.close()
    assert not rec.finalised and len(calls) == 1
    assert rec.failure is not None and rec.failure.startswith(f"telemetry /fake/run/telemetry.mcap: {ENOSPC_TEXT}; ")
    assert "summary not written" in rec.failure and "fsw recover /fake/run/telemetry.mcap" in rec.failure
    cut = tmp_path / "full.mcap"
    cut.write_bytes(disk.getvalue())
    report = recover(cut, tmp_path / "out.mcap")
    assert not report.lost and report.messages == rec.logged > 0
    assert read_messages((tmp_path / "out.mcap").read_bytes()) == expected(range(rec.logged))


def test_a_stream_that_cannot_be_cut_back_is_reported_and_its_complete_chunks_recovered(tmp_path: Path):
    rec, disk, calls = run_until_full(capacity=0, stream=Pipe(9_000))
    in_file = rec.messages_in_file
    rec.close()
    assert not rec.finalised and len(calls) == 1
    assert rec.failure is not None and "could not be cut back" in rec.failure
    assert rec.logged == in_file and rec.lost == 600 - in_file
    cut = tmp_path / "pipe.mcap"
    cut.write_bytes(disk.getvalue())
    report = recover(cut, tmp_path / "out.mcap")
    assert report.lost and [c.reason.startswith("truncated") for c in report.lost_chunks] == [True]
    assert read_messages((tmp_path / "out.mcap").read_bytes()) == expected(range(in_file))


def test_a_disk_full_before_the_header_loses_everything_and_still_never_raises():
    calls: list[str] = []
    rec = McapRecorder(FullDisk(10), on_failure=calls.append)
    feed(rec, 5)
    rec.close()
    assert len(calls) == 1 and rec.lost == 5 and rec.logged == 0 and rec.errors == {"write": 5}


def test_a_real_device_that_is_always_full_names_its_path():
    calls: list[str] = []
    rec = McapRecorder("/dev/full", chunk_size=512, on_failure=calls.append)
    feed(rec, 50)
    rec.close()
    assert calls and calls[0] == f"telemetry /dev/full: {ENOSPC_TEXT}"
    assert rec.logged == 0 and rec.lost == 50 and not rec.finalised


def test_a_failure_found_by_the_periodic_flush_is_handled_the_same_way():
    ticks = iter(range(10**6))
    disk = FullDisk(6_000)
    calls: list[str] = []
    rec = McapRecorder(disk, chunk_size=1 << 20, flush_interval_s=1.0, wall_clock=lambda: float(next(ticks)),
                       on_failure=calls.append)
    feed(rec, 1024)
    assert len(calls) == 1 and rec.lost > 0 and rec.logged + rec.lost == 1024
    rec.close()
    assert rec.finalised or "fsw recover" in (rec.failure or "")


def test_a_callback_that_raises_does_not_reach_the_publisher():
    def explode(message: str) -> None:
        raise RuntimeError("stop handler broke")

    rec = McapRecorder(FullDisk(3_000), chunk_size=512, on_failure=explode)
    feed(rec, 200)
    rec.close()
    assert rec.failure is not None and "stop handler broke" in rec.error_details["on_failure"]


def test_a_component_publishing_on_a_bus_never_sees_the_recorders_disk_error():
    bus = create_bus("inprocess")
    calls: list[str] = []
    rec = McapRecorder(FullDisk(4_000), chunk_size=512, on_failure=calls.append)
    bus.tap(rec.record)
    for i in range(300):
        bus.publish("/counter", sample(i))
    rec.close()
    assert len(calls) == 1 and bus.total_published() - rec.skipped == rec.logged + rec.lost == 300


def test_messages_after_close_are_counted_lost():
    rec = McapRecorder(io.BytesIO())
    rec.close()
    feed(rec, 3)
    assert rec.lost == 3 and rec.errors == {"after_close": 3}


@pytest.mark.parametrize("capacity", [2_500, 4_000, 7_777, 12_000, 20_000])
def test_whatever_the_capacity_the_counts_add_up_and_the_file_is_readable(capacity: int, tmp_path: Path):
    rec, disk, calls = run_until_full(capacity=capacity)
    rec.close()
    assert rec.logged + rec.lost == 600 and rec.lost == sum(rec.errors.values()) and len(calls) == 1
    if rec.finalised:
        assert read_messages(disk.getvalue()) == expected(range(rec.logged))
    else:
        cut = tmp_path / "cut.mcap"
        cut.write_bytes(disk.getvalue())
        recover(cut, tmp_path / "out.mcap")
        assert read_messages((tmp_path / "out.mcap").read_bytes()) == expected(range(rec.logged))
