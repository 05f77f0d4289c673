"""`fsw recover FILE [-o OUT]`: turn an MCAP left unfinalised (a SIGKILL, a full disk, a power cut) into a
finalised, indexed file that every standard MCAP reader reads, as `mcap recover` does.

The input is read record by record from the start, with the `mcap` package's record parsers; its summary,
if readable, only supplies schema and channel records lost with a damaged chunk. Every chunk is checked
before it is kept: its compression, its uncompressed size, its CRC and the records inside it. A chunk
that fails (truncated by the crash, or damaged) is reported by its index in the file, its byte offset and
its log-time range, and left out; it is never written as good.
Kept chunks are copied with their compressed bytes untouched (message payloads byte-identical), with
schemas, channels, metadata and attachments; message indexes, chunk indexes, statistics and the summary
are rebuilt. After a damaged record the reader resynchronises on the next chunk whose CRC holds.

Exit codes: 0 nothing was lost, 1 something was (a chunk, a record, a damaged region), 2 bad input.
"""

from __future__ import annotations

import argparse
import io
import os
import struct
import sys
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import lz4.frame
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, Chunk, Header, Message, MessageIndex, Metadata, Schema
from mcap.writer import MCAP0_MAGIC

from fsw.recorder import _COMPRESSION, ChunkedMcapWriter

EXIT_RECOVERED, EXIT_LOST, EXIT_BAD_INPUT = 0, 1, 2

_HEAD = struct.Struct("<BQ")
_CHUNK_TIMES = struct.Struct("<QQ")
_CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8
"""A chunk record's body without its compression name and data: times, sizes, CRC, lengths."""
_MESSAGE_FIXED = 2 + 4 + 8 + 8
_KNOWN_OPCODES = frozenset(int(op) for op in Opcode)
_NOT_IN_DATA = frozenset(int(op) for op in (Opcode.HEADER, Opcode.CHUNK_INDEX, Opcode.ATTACHMENT_INDEX,
                                            Opcode.STATISTICS, Opcode.METADATA_INDEX, Opcode.SUMMARY_OFFSET)) | {0}
"""Opcodes that cannot start a record of the data section: where they appear, the file is damaged."""
_DECOMPRESS: dict[str, Callable[[bytes], bytes]] = {
    "": bytes, "lz4": lz4.frame.decompress,
    "zstd": lambda data: zstandard.ZstdDecompressor().decompressobj().decompress(data)}
_RESYNC_BLOCK = 1 << 20


class RecoverInputError(ValueError):
    """The input cannot be recovered at all (missing, not an MCAP): exit code 2."""


class _Damaged(Exception):
    """A record that cannot be trusted (the reason is the message)."""


class _StrictBytes(io.BytesIO):
    """A record body that raises _Damaged when a parser asks for more bytes than it holds (the `mcap`
    parsers take a short read as data)."""

    def read(self, size: int | None = -1, /) -> bytes:
        data = super().read(size)
        if size is not None and size >= 0 and len(data) < size:
            raise _Damaged("record shorter than its fields")
        return data


@dataclass(frozen=True)
class LostChunk:
    """A chunk left out: where it was, what time it covered, how many messages (if its index says)."""

    index: int
    offset: int
    start_ns: int | None
    end_ns: int | None
    messages: int | None
    reason: str

    def describe(self) -> str:
        times = (f"log time {_seconds(self.start_ns)} .. {_seconds(self.end_ns)}"
                 if self.start_ns is not None and self.end_ns is not None else "log time unknown")
        count = f"{self.messages} messages (per its message index)" if self.messages is not None \
            else "messages unknown"
        return f"chunk #{self.index} at byte {self.offset}, {times}, {count}: {self.reason}"


@dataclass
class Recovery:
    """What `recover` kept and what it left out."""

    source: str
    output: str
    messages: int = 0
    chunks: int = 0
    start_ns: int | None = None
    end_ns: int | None = None
    schemas: int = 0
    channels: int = 0
    metadata: int = 0
    attachments: int = 0
    input_finalised: bool = False
    ending: str = ""
    lost_chunks: list[LostChunk] = field(default_factory=list)
    lost_records: list[str] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)

    @property
    def lost(self) -> bool:
        return bool(self.lost_chunks or self.lost_records)

    def lines(self) -> list[str]:
        """The human report, one fact per line."""
        span = (f", log time {_seconds(self.start_ns)} .. {_seconds(self.end_ns)}"
                if self.start_ns is not None and self.end_ns is not None else "")
        out = [f"fsw recover: {self.source} -> {self.output}",
               f"  input: {'finalised' if self.input_finalised else 'not finalised (no readable summary)'}; "
               f"{self.ending}",
               f"  recovered: {self.messages} messages in {self.chunks} chunks{span}; {self.schemas} schemas, "
               f"{self.channels} channels, {self.metadata} metadata, {self.attachments} attachments"]
        out += [f"  lost: {chunk.describe()}" for chunk in self.lost_chunks]
        out += [f"  lost: {record}" for record in self.lost_records]
        out += [f"  note: {note}" for note in self.notes]
        if self.lost:
            out.append(f"fsw recover: LOST {_count(len(self.lost_chunks), 'chunk')} and "
                       f"{_count(len(self.lost_records), 'other record or region', 'other records or regions')}; "
                       f"everything else written to {self.output}")
        else:
            out.append(f"fsw recover: everything recovered to {self.output}")
        return out


def _count(n: int, one: str, many: str = "") -> str:
    return f"{n} {one if n == 1 else many or one + 's'}"


def _seconds(ns: int | None) -> str:
    return "?" if ns is None else f"{ns / 1e9:.3f} s"


@dataclass
class _ChunkContent:
    """A checked chunk: its raw (uncompressed) records, ready to copy."""

    chunk: Chunk
    raw: bytes
    records: list[tuple[int, int, int, Any]]
    """(offset, end, opcode, parsed record or None) of each record in `raw`."""


def _check_chunk(body: bytes) -> _ChunkContent:
    """Parse, decompress and verify one chunk record's body; _Damaged says why it cannot be kept."""
    try:
        chunk = Chunk.read(ReadDataStream(_StrictBytes(body)))
    except _Damaged as exc:
        raise _Damaged("chunk record shorter than its data") from exc
    except Exception as exc:
        raise _Damaged(f"unreadable chunk header ({type(exc).__name__})") from exc
    decompress = _DECOMPRESS.get(chunk.compression)
    if decompress is None:
        raise _Damaged(f"unknown compression {chunk.compression[:20]!r}")
    try:
        raw = decompress(chunk.data)
    except Exception as exc:
        raise _Damaged(f"{chunk.compression} data does not decompress ({type(exc).__name__})") from exc
    if len(raw) != chunk.uncompressed_size:
        raise _Damaged(f"uncompressed size {len(raw)}, header says {chunk.uncompressed_size}")
    crc = zlib.crc32(raw)
    if chunk.uncompressed_crc and crc != chunk.uncompressed_crc:
        raise _Damaged(f"CRC mismatch (stored {chunk.uncompressed_crc:#010x}, computed {crc:#010x})")
    return _ChunkContent(chunk, raw, _chunk_records(raw))


def _chunk_records(raw: bytes) -> list[tuple[int, int, int, Any]]:
    """The records of an uncompressed chunk with their offsets (schemas, channels, messages parsed)."""
    records: list[tuple[int, int, int, Any]] = []
    pos = 0
    while pos < len(raw):
        if pos + _HEAD.size > len(raw):
            raise _Damaged(f"record header cut at byte {pos} of the uncompressed chunk")
        opcode, length = _HEAD.unpack_from(raw, pos)
        end = pos + _HEAD.size + length
        if end > len(raw):
            raise _Damaged(f"record at byte {pos} of the uncompressed chunk runs past its end")
        records.append((pos, end, opcode, _parse_record(opcode, raw[pos + _HEAD.size:end])))
        pos = end
    return records


def _parse_record(opcode: int, body: bytes) -> Any:
    """A schema, channel, message, metadata or attachment record parsed from its body (None: other)."""
    stream = ReadDataStream(_StrictBytes(body))
    try:
        if opcode == Opcode.MESSAGE:
            if len(body) < _MESSAGE_FIXED:
                raise _Damaged("message record shorter than its fixed fields")
            return Message.read(stream, len(body))
        if opcode == Opcode.SCHEMA:
            record: Any = Schema.read(stream)
        elif opcode == Opcode.CHANNEL:
            record = Channel.read(stream)
        elif opcode == Opcode.METADATA:
            record = Metadata.read(stream)
        elif opcode == Opcode.ATTACHMENT:
            record = Attachment.read(stream)
            stored = struct.unpack_from("<I", body, stream.count - 4)[0]
            if stored and zlib.crc32(body[:stream.count - 4]) != stored:
                raise _Damaged("attachment CRC mismatch")
        elif opcode == Opcode.MESSAGE_INDEX:
            record = MessageIndex.read(stream)
        elif opcode == Opcode.HEADER:
            record = Header.read(stream)
        else:
            return None
    except _Damaged as exc:
        raise _Damaged(f"{_opcode_name(opcode)} record: {exc}") from exc
    except Exception as exc:
        raise _Damaged(f"unreadable {_opcode_name(opcode)} record ({type(exc).__name__})") from exc
    return record


class _Input:
    """Random access to the input file's bytes (records are read one at a time)."""

    def __init__(self, stream: IO[bytes], size: int) -> None:
        self.stream = stream
        self.size = size

    def read(self, offset: int, length: int) -> bytes:
        self.stream.seek(offset)
        return self.stream.read(max(0, min(length, self.size - offset)))


def _input_summary(path: Path) -> tuple[dict[int, Schema], dict[int, Channel]] | None:
    """Schemas and channels of the input's own summary, if it has a readable one (a finalised file)."""
    try:
        with open(path, "rb") as f:
            summary = make_reader(f).get_summary()
    except Exception:
        return None
    if summary is None:
        return None
    return dict(summary.schemas), dict(summary.channels)


class _Recoverer:
    """Walks the input's data section and copies what holds into a `ChunkedMcapWriter`."""

    def __init__(self, source: _Input, writer: ChunkedMcapWriter, report: Recovery,
                 fallback: tuple[dict[int, Schema], dict[int, Channel]] | None) -> None:
        self.source = source
        self.writer = writer
        self.report = report
        self.fallback_schemas, self.fallback_channels = fallback or ({}, {})
        self.schemas: dict[int, Schema] = {}
        self.channels: dict[int, Channel] = {}
        self.chunk_number = 0
        self.last_lost: LostChunk | None = None
        self.after_chunk = False
        self.loose: list[tuple[Message, bytes]] = []

    def run(self) -> None:
        pos = self._header(len(MCAP0_MAGIC))
        while pos is not None:
            pos = self._step(pos)
        self._flush_loose()
        self._close_lost_count()

    def _header(self, pos: int) -> int | None:
        """Copy the header record (profile, library); where the data starts, or None if nothing follows."""
        head = self.source.read(pos, _HEAD.size)
        if len(head) < _HEAD.size:
            self.writer.start("", "")
            self.report.ending = f"ends before its header record (byte {pos})"
            return None
        opcode, length = _HEAD.unpack(head)
        if opcode != Opcode.HEADER:
            self.writer.start("", "")
            self.report.notes.append(f"no header record at byte {pos}: profile and library unknown")
            return pos
        body = self.source.read(pos + _HEAD.size, length)
        try:
            header = _parse_record(opcode, body) if len(body) == length else None
        except _Damaged as exc:
            self.report.notes.append(f"header record at byte {pos}: {exc}")
            header = None
        if header is None:
            self.writer.start("", "")
        else:
            self.writer.start(header.profile, header.library)
        if len(body) < length:
            self.report.ending = f"ends inside its header record (byte {pos})"
            return None
        return pos + _HEAD.size + length

    def _step(self, pos: int) -> int | None:
        """Handle the record at `pos`; the offset of the next one, or None at the end of the data."""
        size = self.source.size
        if pos >= size:
            self.report.ending = f"ends after a complete record at byte {pos}"
            return None
        head = self.source.read(pos, _HEAD.size)
        if len(head) < _HEAD.size:
            return self._cut(pos, head[0], None)
        opcode, length = _HEAD.unpack(head)
        if opcode in _NOT_IN_DATA or (opcode not in _KNOWN_OPCODES and opcode < 0x80):
            return self._damaged(pos, f"{_opcode_name(opcode)} record where the data section has none")
        end = pos + _HEAD.size + length
        if end > size:
            return self._cut(pos, opcode, length)
        after_chunk, self.after_chunk = self.after_chunk, False
        if opcode == Opcode.DATA_END:
            return self._data_end(pos, length, end)
        if opcode == Opcode.FOOTER and end + len(MCAP0_MAGIC) != size:
            return self._damaged(pos, "footer record before the end of the file")
        if opcode == Opcode.FOOTER:
            self.report.ending = f"footer at byte {pos}, without data end"
            return None
        body = self.source.read(pos + _HEAD.size, length)
        if opcode == Opcode.CHUNK:
            self._chunk(pos, body)
            self.after_chunk = True
            return end
        if opcode not in _KNOWN_OPCODES:
            self._close_lost_count()
            self.report.lost_records.append(f"{_opcode_name(opcode)} record at byte {pos} ({length} bytes): "
                                            f"not a standard record, not copied")
            return end
        try:
            record = _parse_record(opcode, body)
        except _Damaged as exc:
            return self._damaged(pos, str(exc))
        if isinstance(record, MessageIndex):
            if not after_chunk or 6 + 16 * len(record.records) != length:
                return self._damaged(pos, "message index that follows no chunk or does not fill its record")
            self.after_chunk = True
            if self.last_lost is not None:
                self._count_lost(record)
            return end
        self._close_lost_count()
        if isinstance(record, Message):
            self.loose.append((record, head + body))
            return end
        self._flush_loose()
        if isinstance(record, Schema):
            self._add_schema(record, write=True)
        elif isinstance(record, Channel):
            self._add_channel(record, write=True)
        elif isinstance(record, Metadata):
            self.writer.add_metadata(record.name, record.metadata)
            self.report.metadata += 1
        elif isinstance(record, Attachment):
            self.writer.add_attachment(record)
            self.report.attachments += 1
        return end

    def _data_end(self, pos: int, length: int, end: int) -> int | None:
        """The end of the data section, unless a good chunk follows (then the record is damage)."""
        resume = self._resync(end)
        if length != 4 or resume is not None:
            return self._damaged(pos, "data end record before the end of the data", resume)
        self.report.ending = f"data section complete (data end at byte {pos})"
        return None

    def _cut(self, pos: int, opcode: int, length: int | None) -> int | None:
        """A record running past the end of the file (`length` None: even its header is cut): the crash's
        cut, unless a good chunk follows (then its length was damaged)."""
        resume = self._resync(pos + 1) if length is not None else None
        if resume is not None:
            return self._damaged(pos, f"{_opcode_name(opcode)} record length {length} runs past the end of "
                                      f"the file", resume)
        have = self.source.size - pos - _HEAD.size
        reason = (f"truncated: the file ends {have} of {length} bytes into it" if length is not None
                  else f"truncated: the file ends {self.source.size - pos} bytes into its record header")
        self._close_lost_count()
        if opcode == Opcode.CHUNK:
            self._lose_chunk(pos, self.source.read(pos + _HEAD.size, 16), reason)
        elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.METADATA, Opcode.ATTACHMENT, Opcode.MESSAGE):
            self.report.lost_records.append(f"{_opcode_name(opcode)} record at byte {pos}: {reason}")
        self.report.ending = f"ends inside a {_opcode_name(opcode)} record at byte {pos}"
        self._close_lost_count()
        return None

    def _damaged(self, pos: int, reason: str, resume: int | None = None) -> int | None:
        """Damage at `pos`: skip to the next chunk whose CRC holds (or the end), and report the region."""
        if resume is None:
            resume = self._resync(pos + 1)
        stop = self.source.size if resume is None else resume
        region = f"bytes {pos} .. {stop} ({stop - pos} bytes) skipped"
        head = self.source.read(pos, _HEAD.size + 16)
        self._close_lost_count()
        if head[:1] == bytes([Opcode.CHUNK]):
            self._lose_chunk(pos, head[_HEAD.size:], f"damaged: {reason}; {region}")
            self._close_lost_count()
        else:
            self.report.lost_records.append(f"{region}, damaged: {reason}")
        if resume is None:
            self.report.ending = f"damaged from byte {pos} to its end"
        return resume

    def _resync(self, start: int) -> int | None:
        """Offset of the next chunk record at or after `start` that is whole and whose CRC holds."""
        pos = start
        while pos < self.source.size:
            block = self.source.read(pos, _RESYNC_BLOCK)
            found = block.find(bytes([Opcode.CHUNK]))
            if found < 0:
                pos += len(block)
                continue
            candidate = pos + found
            if self._is_good_chunk(candidate):
                return candidate
            pos = candidate + 1
        return None

    def _is_good_chunk(self, pos: int) -> bool:
        head = self.source.read(pos, _HEAD.size + _CHUNK_FIXED)
        if len(head) < _HEAD.size + _CHUNK_FIXED:
            return False
        _, length = _HEAD.unpack_from(head)
        if length < _CHUNK_FIXED or pos + _HEAD.size + length > self.source.size:
            return False
        crc, name_length = struct.unpack_from("<II", head, _HEAD.size + 24)
        if crc == 0 or name_length > 4:
            return False
        try:
            _check_chunk(self.source.read(pos + _HEAD.size, length))
        except _Damaged:
            return False
        return True

    def _chunk(self, pos: int, body: bytes) -> None:
        self._flush_loose()
        self._close_lost_count()
        try:
            content = _check_chunk(body)
        except _Damaged as exc:
            self._lose_chunk(pos, body[:16], str(exc))
            return
        self._keep_chunk(content)
        self.chunk_number += 1

    def _lose_chunk(self, pos: int, times: bytes, reason: str) -> None:
        start, end = _CHUNK_TIMES.unpack_from(times) if len(times) >= _CHUNK_TIMES.size else (None, None)
        self.last_lost = LostChunk(self.chunk_number, pos, start, end, None, reason)
        self.report.lost_chunks.append(self.last_lost)
        self.chunk_number += 1

    def _count_lost(self, index: MessageIndex) -> None:
        """A message index after a lost chunk says how many messages of one channel it held."""
        lost = self.last_lost
        assert lost is not None
        updated = LostChunk(lost.index, lost.offset, lost.start_ns, lost.end_ns,
                            (lost.messages or 0) + len(index.records), lost.reason)
        self.report.lost_chunks[-1] = self.last_lost = updated

    def _close_lost_count(self) -> None:
        self.last_lost = None

    def _keep_chunk(self, content: _ChunkContent) -> None:
        """Copy a checked chunk, leaving out messages whose channel is known nowhere (rebuilt then)."""
        kept: list[tuple[int, int, int, Any]] = []
        orphans = 0
        for offset, end, opcode, record in content.records:
            if isinstance(record, Schema):
                self._add_schema(record, write=False)
            elif isinstance(record, Channel):
                self._add_channel(record, write=False)
            elif isinstance(record, Message) and not self._channel_known(record.channel_id):
                orphans += 1
                continue
            kept.append((offset, end, opcode, record))
        chunk, raw = content.chunk, content.raw
        if orphans:
            self.report.lost_records.append(f"{orphans} messages of chunk #{self.chunk_number} whose channel "
                                            f"record was lost")
            raw = b"".join(content.raw[offset:end] for offset, end, _, _ in kept)
            compress = _COMPRESSION["none" if not chunk.compression else chunk.compression]
            data = compress(raw) if compress is not None else raw
            chunk = Chunk(compression=chunk.compression, data=data, message_start_time=0, message_end_time=0,
                          uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw))
            position = 0
            moved: list[tuple[int, int, int, Any]] = []
            for offset, end, opcode, record in kept:
                moved.append((position, position + end - offset, opcode, record))
                position += end - offset
            kept = moved
        self._write_chunk(chunk, kept)

    def _write_chunk(self, chunk: Chunk, records: list[tuple[int, int, int, Any]]) -> None:
        index: dict[int, list[tuple[int, int]]] = {}
        times: list[int] = []
        for offset, _, _, record in records:
            if isinstance(record, Message):
                index.setdefault(record.channel_id, []).append((record.log_time, offset))
                times.append(record.log_time)
        start, end = (min(times), max(times)) if times else (0, 0)
        self.writer.write_chunk(Chunk(compression=chunk.compression, data=chunk.data, message_start_time=start,
                                      message_end_time=end, uncompressed_crc=chunk.uncompressed_crc,
                                      uncompressed_size=chunk.uncompressed_size), index)
        self.report.chunks += 1
        self.report.messages += len(times)
        if times:
            self.report.start_ns = start if self.report.start_ns is None else min(self.report.start_ns, start)
            self.report.end_ns = end if self.report.end_ns is None else max(self.report.end_ns, end)

    def _flush_loose(self) -> None:
        """Messages outside chunks (an unchunked file) go into one uncompressed chunk per run of them."""
        if not self.loose:
            return
        parts: list[bytes] = []
        records: list[tuple[int, int, int, Any]] = []
        position = 0
        for message, data in self.loose:
            if not self._channel_known(message.channel_id):
                self.report.lost_records.append(f"a message on channel {message.channel_id} whose channel "
                                                f"record was lost")
                continue
            records.append((position, position + len(data), Opcode.MESSAGE, message))
            parts.append(data)
            position += len(data)
        self.loose = []
        raw = b"".join(parts)
        if records:
            self._write_chunk(Chunk(compression="", data=raw, message_start_time=0, message_end_time=0,
                                    uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)), records)

    def _channel_known(self, channel_id: int) -> bool:
        """Whether a channel was seen; one only in the input's summary is written out first."""
        if channel_id in self.channels:
            return True
        channel = self.fallback_channels.get(channel_id)
        if channel is None:
            return False
        self._add_channel(channel, write=True)
        return True

    def _add_schema(self, schema: Schema, *, write: bool) -> None:
        if schema.id in self.schemas:
            return
        self.schemas[schema.id] = schema
        self.writer.add_schema_record(schema, write=write)
        self.report.schemas += 1

    def _add_channel(self, channel: Channel, *, write: bool) -> None:
        if channel.id in self.channels:
            return
        if channel.schema_id and channel.schema_id not in self.schemas:
            schema = self.fallback_schemas.get(channel.schema_id)
            if schema is not None:
                self._add_schema(schema, write=True)
            else:
                self.report.notes.append(f"channel {channel.id} ({channel.topic}) names schema "
                                         f"{channel.schema_id}, which was lost")
        self.channels[channel.id] = channel
        self.writer.add_channel_record(channel, write=write)
        self.report.channels += 1


def _opcode_name(opcode: int) -> str:
    return Opcode(opcode).name.lower() if opcode in _KNOWN_OPCODES else f"opcode {opcode:#04x}"


def default_output(source: Path) -> Path:
    """`run/telemetry.mcap` -> `run/telemetry.recovered.mcap`."""
    return source.with_name(f"{source.stem}.recovered{source.suffix or '.mcap'}")


def recover(source: str | Path, output: str | Path | None = None) -> Recovery:
    """Recover `source` into `output` (default: `default_output`); RecoverInputError if it is no MCAP."""
    source = Path(source)
    target = Path(output) if output is not None else default_output(source)
    if not source.exists():
        raise RecoverInputError(f"{source}: no such file")
    if not source.is_file():
        raise RecoverInputError(f"{source}: not a regular file")
    if target.exists() and target.resolve() == source.resolve():
        raise RecoverInputError(f"{target}: the output would overwrite the input")
    if not target.parent.is_dir():
        raise RecoverInputError(f"{target.parent}: no such directory for the output")
    report = Recovery(source=str(source), output=str(target))
    with open(source, "rb") as f:
        size = os.fstat(f.fileno()).st_size
        magic = f.read(len(MCAP0_MAGIC))
        if magic != MCAP0_MAGIC:
            what = "an empty file" if not magic else f"it starts with {magic[:8]!r}"
            raise RecoverInputError(f"{source}: not an MCAP file ({what})")
        fallback = _input_summary(source)
        report.input_finalised = fallback is not None
        partial = target.with_name(target.name + ".partial")
        try:
            with open(partial, "wb") as out:
                writer = ChunkedMcapWriter(out, compression="none")
                _Recoverer(_Input(f, size), writer, report, fallback).run()
                writer.write_summary()
            os.replace(partial, target)
        finally:
            partial.unlink(missing_ok=True)
    return report


def main(args: argparse.Namespace) -> int:
    """`fsw recover`: print what was kept and lost; 0 nothing lost, 1 something lost, 2 bad input."""
    try:
        report = recover(args.file, args.output)
    except RecoverInputError as exc:
        print(f"fsw recover: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    for line in report.lines():
        print(line)
    return EXIT_LOST if report.lost else EXIT_RECOVERED


__all__ = ["LostChunk", "RecoverInputError", "Recovery", "default_output", "main", "recover"]
