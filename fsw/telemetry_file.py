"""Reading recorded telemetry back: channels, run metadata, typed messages; damaged files reported.

Times are run times: a recording's log times start at a mission epoch (its channels' `epoch_ns`
metadata, see `fsw.recorder`), which every reading method here takes off, and time filters are in run
time too; damage is reported in the file's own log times, as any MCAP tool shows them.

An indexed file (it has a summary with chunk and message indexes) is read through its indexes: only the
wanted channels' messages are located, ordered by log time with numpy (ties in file order, as the mcap
reader orders them), and sliced out of chunks that worker threads read and decompress ahead of use (lz4
releases the GIL), so no Python object is made for a message nobody asked for.

Nothing read is trusted blindly. The summary is used only when the footer's CRC matches; every chunk's
framing and uncompressed CRC are checked, and its message index must account for exactly the message
records in it. A damaged chunk is skipped, never half-used, and recorded in `ReadStats.damage` with its
chunk number and log-time range (`TelemetryFile.damage_warnings()` gives the lines to print); a message
that does not decode is recorded likewise. A file whose summary is damaged, or whose writer was killed
(no summary), is read by a linear scan that checks each chunk the same way and skips damaged bytes to
the next good chunk. A file that is not MCAP at all raises TelemetryFileError with a one-line reason.
"""

from __future__ import annotations

import functools
import importlib
import io
import math
import mmap
import os
import re
import struct
import zlib
from collections.abc import Callable, Collection, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import lz4.frame
import msgspec
import numpy as np
import zstandard
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Attachment, Channel, ChunkIndex, Metadata, Schema
from mcap.records import Message as McapMessage
from mcap.summary import Summary
from mcap_protobuf.decoder import DecoderFactory

from fsw.messages import Header, Message, MessageDecodeError, _dec_hook
from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import Image

MCAP_MAGIC = b"\x89MCAP0\r\n"
_ALLOWED_TYPE_PREFIXES = ("fsw.", "bus.", "components.", "fdir.", "hil_sim.")

_OP_FOOTER, _OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE, _OP_CHUNK = 0x02, 0x03, 0x04, 0x05, 0x06
_OP_MESSAGE_INDEX, _OP_METADATA, _OP_DATA_END, _OP_HEADER, _OP_ATTACHMENT = 0x07, 0x0C, 0x0F, 0x01, 0x09
_OPCODES = frozenset(range(0x01, 0x10))
_CHUNK_OPCODES = frozenset((_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE))
_COMPRESSIONS = frozenset(("", "lz4", "zstd"))
_RESYNC = re.compile(rb"[\x06\x0f]")  # where a chunk or the data-end record may start
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, record length
# Chunk record up to its compression name: opcode, length, start and end time, uncompressed size and CRC,
# compression name length. Footer: opcode, length, summary start, summary offset start, summary CRC.
_CHUNK_FIXED = struct.Struct("<BQQQQII")
_FOOTER = struct.Struct("<BQQQI")
_LOOSE_RECORDS: dict[int, Any] = {_OP_SCHEMA: Schema, _OP_CHANNEL: Channel, _OP_METADATA: Metadata,
                                  _OP_ATTACHMENT: Attachment}
_STAMP = struct.Struct("<Q")
_CHANNEL_ID = struct.Struct("<H")
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_MESSAGE_INDEX_HEAD = struct.Struct("<HI")  # channel id, byte length of the (log time, offset) entries
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8"), ("channel", "<u2")])
_BATCH = 8192  # plan entries turned into Python ints at a time (bounded memory, short pauses)
_CHUNKS_AHEAD = 4  # chunks decompressed ahead of the one in use

ChannelFilter = Callable[[Channel], bool]
RawRecord = tuple[Channel, int, int, int, bytes]  # channel, sequence, log time, publish time, data


class TelemetryFileError(ValueError):
    """The file cannot be read as telemetry; the message says why."""


def _time_text(ns: int | None, missing: str) -> str:
    return missing if ns is None else f"{ns / 1e9:.9f} s"


@dataclass
class Damage:
    """One damaged part of a file: where it is (chunk number and byte), why it is not used, the log-time
    range its lost messages lie in (None: from the start / to the end of the file), and how many
    messages were lost (None: not known; 0: nothing lost, e.g. a damaged summary read around)."""

    where: str
    reason: str
    chunk: int | None = None
    start_ns: int | None = None
    end_ns: int | None = None
    lost: int | None = None

    def describe(self) -> str:
        if self.lost == 0 and self.start_ns is None and self.end_ns is None:
            return f"{self.where}: {self.reason}; no messages lost"
        span = f"log time {_time_text(self.start_ns, 'start')}..{_time_text(self.end_ns, 'end')}"
        lost = "messages in that range lost" if self.lost is None else f"{self.lost} messages lost"
        return f"{self.where}, {span}: {self.reason}; {lost}"

    def covers(self, log_time: int) -> bool:
        """Whether a message of this log time may be one this damage lost."""
        return (self.start_ns is None or log_time >= self.start_ns) and (self.end_ns is None or log_time <= self.end_ns)


@dataclass
class ReadStats:
    """What the last read returned, and what it found damaged (see `Damage`)."""

    messages: int = 0
    recovered: bool = False
    stopped_reason: str = ""
    damage: list[Damage] = field(default_factory=list)


def message_type(name: str) -> type[Message]:
    """The message class recorded as `name` (channel metadata `fsw_type`), from this project only."""
    if not name.startswith(_ALLOWED_TYPE_PREFIXES):
        raise TelemetryFileError(f"message type {name!r} is not one of this project's")
    module_name, _, qual = name.rpartition(".")
    try:
        cls = getattr(importlib.import_module(module_name), qual)
    except (ImportError, AttributeError) as exc:
        raise TelemetryFileError(f"message type {name!r} not found: {exc}") from exc
    if not (isinstance(cls, type) and issubclass(cls, Message)):
        raise TelemetryFileError(f"{name!r} is not a message type")
    return cls


Fix = Callable[[Any], Any]


def _is_float(t: msgspec.inspect.Type) -> bool:
    return isinstance(t, msgspec.inspect.FloatType) or (
        isinstance(t, msgspec.inspect.UnionType) and any(isinstance(x, msgspec.inspect.FloatType) for x in t.types))


def _takes_none(t: msgspec.inspect.Type) -> bool:
    return isinstance(t, msgspec.inspect.NoneType) or (
        isinstance(t, msgspec.inspect.UnionType) and any(isinstance(x, msgspec.inspect.NoneType) for x in t.types))


def nan_fixer(t: msgspec.inspect.Type, memo: dict[type, Fix] | None = None) -> Fix | None:
    """What `fsw.messages._nulls_to_nan` does to a decoded JSON value of type `t` (a null where the type
    says float, and not None, becomes NaN), worked out once per type: the function visits only the parts
    that can hold a float and changes fresh values in place. None when values of `t` pass unchanged."""
    memo = {} if memo is None else memo
    null = math.nan if _is_float(t) and not _takes_none(t) else None
    inner = _nan_fixer_not_null(t, memo)
    if null is None and inner is None:
        return None
    if inner is None:
        return lambda v: null if v is None else v
    fix_inner = inner
    return lambda v: null if v is None else fix_inner(v)


def _nan_fixer_not_null(t: msgspec.inspect.Type, memo: dict[type, Fix]) -> Fix | None:
    if isinstance(t, msgspec.inspect.UnionType):
        inner = [x for x in t.types if not isinstance(x, msgspec.inspect.NoneType)]
        return nan_fixer(inner[0], memo) if len(inner) == 1 else None
    if isinstance(t, msgspec.inspect.StructType):
        return _struct_fixer(t, memo)
    if isinstance(t, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType)):
        item = nan_fixer(t.item_type, memo)
        return None if item is None else (lambda v: [item(x) for x in v] if isinstance(v, list) else v)
    if isinstance(t, msgspec.inspect.TupleType):  # `_nulls_to_nan` zips, so it always cuts extra items
        items = [nan_fixer(x, memo) or (lambda x: x) for x in t.item_types]
        return lambda v: [f(x) for x, f in zip(v, items, strict=False)] if isinstance(v, list) else v
    if isinstance(t, msgspec.inspect.DictType):
        value = nan_fixer(t.value_type, memo)
        return None if value is None else (lambda v: {k: value(x) for k, x in v.items()} if isinstance(v, dict) else v)
    return None


def _struct_fixer(t: msgspec.inspect.StructType, memo: dict[type, Fix]) -> Fix | None:
    if t.cls in memo:  # a recursive type: the fixer being built
        return memo[t.cls]
    fields: list[tuple[str, Fix]] = []

    def fix(v: Any) -> Any:
        if isinstance(v, dict):
            for name, f in fields:
                if name in v:
                    v[name] = f(v[name])
        return v

    memo[t.cls] = fix
    for struct_field in t.fields:
        f = nan_fixer(struct_field.type, memo)
        if f is not None:
            fields.append((struct_field.encode_name, f))
    return fix if fields else None


@functools.cache
def _type_nan_fixer(typ: type) -> Fix:
    """`nan_fixer` of a message type, worked out once per type (msgspec's type_info costs ~1 ms)."""
    return nan_fixer(msgspec.inspect.type_info(typ)) or (lambda v: v)


class JsonChannelDecoder:
    """Typed JSON decoding for one channel, with `fsw.messages.decode_json`'s rule (a null where the type
    says float is NaN), the fix for nulls worked out once for the type rather than for every message."""

    def __init__(self, typ: type[Message], where: str) -> None:
        self.typ = typ
        self.where = where
        self._decoder = msgspec.json.Decoder(typ, dec_hook=_dec_hook)
        self._fix = _type_nan_fixer(typ)
        self.strict: Callable[[bytes], Message] = self._decoder.decode

    def __call__(self, data: bytes) -> Message:
        try:
            result: Message = self._decoder.decode(data)
        except msgspec.ValidationError as exc:
            if "got `null`" not in str(exc):
                raise MessageDecodeError(self.typ.__name__, str(exc), self.where) from exc
            return self._decode_with_nans(data)
        except (msgspec.DecodeError, ValueError, TypeError) as exc:
            raise MessageDecodeError(self.typ.__name__, str(exc), self.where) from exc
        return result

    def _decode_with_nans(self, data: bytes) -> Message:
        try:
            fixed = self._fix(msgspec.json.decode(data))
            result: Message = msgspec.convert(fixed, self.typ, dec_hook=_dec_hook)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as exc:
            raise MessageDecodeError(self.typ.__name__, str(exc), self.where) from exc
        return result


class _JsonRecordDecoder:
    """A JSON channel's decoder with the record decoders' signature."""

    def __init__(self, json_decoder: JsonChannelDecoder) -> None:
        self.json_decoder = json_decoder

    def __call__(self, _schema: Schema | None, _channel: Channel, _seq: int, _log_time: int, data: bytes) -> Message:
        return self.json_decoder(data)


class ChunkDamaged(TelemetryFileError):
    """A chunk that cannot be trusted: bad framing, bad compression, a CRC mismatch, or records that
    disagree with the chunk's index. `reason` says which, without the place."""

    def __init__(self, where: str, reason: str) -> None:
        super().__init__(f"{where}: {reason}")
        self.reason = reason


@dataclass(frozen=True)
class ChunkHeader:
    """The fixed part of a Chunk record (the records after it are `records_length` bytes from
    `records_at`, both counted from the start of the record)."""

    start_ns: int
    end_ns: int
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    records_at: int
    records_length: int


def parse_chunk_header(record: bytes | memoryview, where: str = "chunk") -> ChunkHeader:
    """The header of one whole Chunk record (opcode, length and body), its framing checked."""
    if len(record) < _CHUNK_FIXED.size + 12:
        raise ChunkDamaged(where, f"chunk record of {len(record)} bytes is too short")
    opcode, length, start_ns, end_ns, size, crc, name_length = _CHUNK_FIXED.unpack_from(record, 0)
    if opcode != _OP_CHUNK or length != len(record) - 9:
        raise ChunkDamaged(where, f"not a chunk record of {len(record)} bytes (opcode {opcode}, length {length})")
    if name_length > 16 or _CHUNK_FIXED.size + name_length + 8 > len(record):
        raise ChunkDamaged(where, f"compression name of {name_length} bytes")
    name_at = _CHUNK_FIXED.size
    try:
        compression = bytes(record[name_at: name_at + name_length]).decode()
    except UnicodeDecodeError as exc:
        raise ChunkDamaged(where, f"compression name is not text: {exc}") from exc
    if compression not in _COMPRESSIONS:
        raise ChunkDamaged(where, f"unknown chunk compression {compression!r}")
    (records_length,) = struct.unpack_from("<Q", record, name_at + name_length)
    records_at = name_at + name_length + 8
    if records_at + records_length != len(record):
        raise ChunkDamaged(where, f"records of {records_length} bytes do not fill the {len(record)}-byte chunk")
    if start_ns > end_ns:
        raise ChunkDamaged(where, f"message start time {start_ns} after end time {end_ns}")
    return ChunkHeader(start_ns, end_ns, size, crc, compression, records_at, records_length)


def chunk_records(record: bytes | memoryview, where: str = "chunk",
                  expect: ChunkIndex | None = None) -> tuple[ChunkHeader, bytes]:
    """The header and the decompressed records of one whole Chunk record, checked: framing, agreement
    with its chunk index (`expect`, when known), size, and the uncompressed CRC when it is not zero.
    Raises ChunkDamaged. Shared by every reader path (and usable by recovery tools)."""
    header = parse_chunk_header(record, where)
    if expect is not None and (
            header.start_ns != expect.message_start_time or header.end_ns != expect.message_end_time
            or header.uncompressed_size != expect.uncompressed_size or header.compression != expect.compression
            or header.records_length != expect.compressed_size):
        raise ChunkDamaged(where, "chunk header disagrees with its chunk index")
    data = record[header.records_at:]
    try:
        records = _decompress(header.compression, data, header.uncompressed_size)
    except Exception as exc:  # every decompressor error means damaged bytes
        raise ChunkDamaged(where, f"{header.compression} decompression failed: {type(exc).__name__}: {exc}") from exc
    if len(records) != header.uncompressed_size:
        raise ChunkDamaged(where, f"{len(records)} bytes after decompression, the header says "
                                  f"{header.uncompressed_size}")
    if header.uncompressed_crc:
        crc = zlib.crc32(records)
        if crc != header.uncompressed_crc:
            raise ChunkDamaged(where, f"CRC mismatch (stored {header.uncompressed_crc:#010x}, computed {crc:#010x})")
    return header, records


def walk_records(records: bytes | memoryview, where: str = "chunk") -> Iterator[tuple[int, int, int]]:
    """(opcode, offset, record length) of the records inside a chunk; ChunkDamaged unless they frame it
    exactly and are of the kinds a chunk may hold (schema, channel, message)."""
    pos, size = 0, len(records)
    while pos < size:
        if pos + 9 > size:
            raise ChunkDamaged(where, f"record at offset {pos} cut short")
        opcode, length = _RECORD_PREFIX.unpack_from(records, pos)
        if opcode not in _CHUNK_OPCODES or pos + 9 + length > size:
            raise ChunkDamaged(where, f"bad record at offset {pos} (opcode {opcode}, length {length})")
        if opcode == _OP_MESSAGE and length < _MESSAGE_HEAD.size - 9:
            raise ChunkDamaged(where, f"message record at offset {pos} of {length} bytes")
        yield opcode, pos, length
        pos += 9 + length


def _decompress(compression: str, data: bytes | memoryview, uncompressed_size: int) -> bytes:
    """Decompressed bytes, never more than one past `uncompressed_size` (damage cannot blow memory up)."""
    if compression == "lz4":
        out: bytes = lz4.frame.LZ4FrameDecompressor().decompress(bytes(data), max_length=uncompressed_size + 1)
        return out
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(bytes(data), max_output_size=uncompressed_size + 1)
    return bytes(data)


def _parse_record(cls: Any, body: bytes | memoryview) -> Any:
    """A Schema, Channel, Metadata or Attachment record from its body (after opcode and length), which it
    must fill exactly (a damaged length or opcode seldom makes a record that parses and fits)."""
    stream = ReadDataStream(io.BytesIO(bytes(body)))
    record = cls.read(stream)
    if stream.count != len(body):
        raise ValueError(f"{cls.__name__} record of {stream.count} bytes in a {len(body)}-byte body")
    return record


def _loose_record_problem(opcode: int, pos: int, body: bytes, channels: dict[int, Channel]) -> str:
    """Why a record outside any chunk cannot be what its opcode says ("" when it can). These records have
    no CRC, so each must at least parse exactly, and a message must name a known channel."""
    try:
        if opcode == _OP_MESSAGE:
            if len(body) < _MESSAGE_HEAD.size - 9:
                return "message record too short"
            (cid,) = _CHANNEL_ID.unpack_from(body, 0)
            return "" if cid in channels else f"message of unknown channel {cid}"
        if opcode == _OP_MESSAGE_INDEX:
            if len(body) < 6:
                return "message index record too short"
            (_cid, byte_length) = _MESSAGE_INDEX_HEAD.unpack_from(body, 0)
            return "" if len(body) == 6 + byte_length and not byte_length % 16 else "bad message index record"
        if opcode == _OP_HEADER:
            return "" if pos == len(MCAP_MAGIC) else "header record out of place"
        if opcode == _OP_DATA_END:
            return "" if len(body) == 4 else "bad data-end record"
        cls = _LOOSE_RECORDS.get(opcode)
        if cls is None:
            return f"opcode {opcode:#04x} has no place in the data section"
        _parse_record(cls, body)
    except Exception as exc:  # whatever the parser makes of damaged bytes
        return f"unreadable record: {type(exc).__name__}: {exc}"
    return ""


def _message_entries(records: bytes, where: str) -> np.ndarray:
    """(log time, offset, channel) of every message record of a chunk's records, found by walking them."""
    rows = [(_STAMP.unpack_from(records, offset + 15)[0], offset, _CHANNEL_ID.unpack_from(records, offset + 9)[0])
            for opcode, offset, _length in walk_records(records, where) if opcode == _OP_MESSAGE]
    return np.array(rows, dtype=_ENTRY)


def _gather(buf: np.ndarray, at: np.ndarray, width: int, dtype: str) -> np.ndarray:
    """The little-endian integers of `width` bytes at byte offsets `at` of `buf`."""
    return buf[at[:, None] + np.arange(width)].copy().view(dtype).ravel()


def verify_index(records: bytes, entries: np.ndarray, where: str) -> np.ndarray:
    """Check a chunk's message index against its records: every entry points at a message record of its
    channel and log time, and the entries account for every message record in the chunk (the bytes
    between them hold only schema and channel records). Returns the data length of each entry's message
    (in entry order). Raises ChunkDamaged."""
    size = len(records)
    at = entries["offset"].astype(np.int64)
    if len(at) and (at.min() < 0 or at.max() + _MESSAGE_HEAD.size > size):
        raise ChunkDamaged(where, "a message index entry points outside the chunk")
    order = np.argsort(at, kind="stable")
    sorted_at = at[order]
    if len(sorted_at) > 1 and (np.diff(sorted_at) == 0).any():
        raise ChunkDamaged(where, "two message index entries point at the same record")
    buf = np.frombuffer(records, dtype=np.uint8)
    opcodes = buf[sorted_at]
    lengths = _gather(buf, sorted_at + 1, 8, "<u8").astype(np.int64)
    channel_ids = _gather(buf, sorted_at + 9, 2, "<u2")
    stamps = _gather(buf, sorted_at + 15, 8, "<u8")
    if (opcodes != _OP_MESSAGE).any() or (lengths < _MESSAGE_HEAD.size - 9).any():
        raise ChunkDamaged(where, "a message index entry does not point at a message record")
    ends = sorted_at + 9 + lengths
    if (ends > size).any() or (len(ends) > 1 and (ends[:-1] > sorted_at[1:]).any()):
        raise ChunkDamaged(where, "message records overlap or run past the chunk")
    if (channel_ids != entries["channel"][order]).any() or (stamps != entries["log_time"][order]).any():
        raise ChunkDamaged(where, "a message record disagrees with its index entry (channel or log time)")
    gap_starts = np.concatenate(([0], ends))
    gap_stops = np.concatenate((sorted_at, [size]))
    for begin, stop in zip(gap_starts[gap_starts != gap_stops].tolist(), gap_stops[gap_starts != gap_stops].tolist(),
                           strict=True):
        for opcode, offset, _length in walk_records(records[begin:stop], where):
            if opcode == _OP_MESSAGE:
                raise ChunkDamaged(where, f"message record at offset {begin + offset} is not in the message index")
    data_length = np.empty(len(at), dtype=np.int64)
    data_length[order] = lengths - (_MESSAGE_HEAD.size - 9)
    return data_length


def _read_chunk(fd: int, index: ChunkIndex, entries: np.ndarray, where: str) -> bytes:
    """The checked records of one chunk (runs on a worker thread: pread, lz4 and numpy release the GIL)."""
    raw = os.pread(fd, index.chunk_length, index.chunk_start_offset)
    if len(raw) != index.chunk_length:
        raise ChunkDamaged(where, f"cut short: {len(raw)} of {index.chunk_length} bytes")
    _header, records = chunk_records(raw, where, expect=index)
    verify_index(records, entries, where)
    return records


class _ChunkLoader:
    """Checked, decompressed chunks, in the order the plan first uses them, prepared ahead on worker
    threads. `get` raises ChunkDamaged for a chunk that fails its checks."""

    def __init__(self, path: Path, chunks: list[ChunkIndex], entries: list[np.ndarray], wheres: list[str],
                 use_order: list[int]) -> None:
        self._fd = os.open(path, os.O_RDONLY)
        self._chunks = chunks
        self._entries = entries
        self._wheres = wheres
        self._use_order = use_order
        self._submitted = 0
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mcap-chunks")
        self._pending: dict[int, Future[bytes]] = {}
        self._ready: dict[int, bytes] = {}

    def _read(self, k: int) -> bytes:
        return _read_chunk(self._fd, self._chunks[k], self._entries[k], self._wheres[k])

    def _submit_ahead(self) -> None:
        while self._submitted < len(self._use_order) and len(self._pending) < _CHUNKS_AHEAD:
            k = self._use_order[self._submitted]
            self._pending[k] = self._pool.submit(self._read, k)
            self._submitted += 1

    def get(self, k: int) -> bytes:
        records = self._ready.get(k)
        if records is None:
            self._submit_ahead()
            future = self._pending.pop(k, None)
            try:
                records = future.result() if future else self._read(k)
            finally:
                self._submit_ahead()
            self._ready[k] = records
        return records

    def release_unused(self, last_use: np.ndarray, position: int) -> None:
        """Forget the chunks whose last message comes before plan `position`."""
        for k in [k for k in self._ready if last_use[k] < position]:
            del self._ready[k]

    def close(self) -> None:
        self._pool.shutdown(wait=True, cancel_futures=True)
        os.close(self._fd)


@dataclass
class _Plan:
    """Where the wanted messages are, in log-time order: chunk number and offset in its records."""

    log_time: np.ndarray
    chunk: np.ndarray
    offset: np.ndarray

    def __len__(self) -> int:
        return len(self.log_time)


@dataclass
class _Gap:
    """Damaged bytes met by the linear scan, until the next good chunk closes them."""

    first_byte: int
    after_ns: int | None
    chunks: list[int] = field(default_factory=list)
    reasons: list[str] = field(default_factory=list)


class TelemetryFile:
    """One MCAP telemetry file."""

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            with self.path.open("rb") as f:
                head = f.read(len(MCAP_MAGIC))
        except OSError as exc:
            raise TelemetryFileError(f"{self.path}: cannot open: {exc.strerror}") from exc
        if head != MCAP_MAGIC:
            raise TelemetryFileError(f"{self.path}: not an MCAP file (bad magic bytes)")
        self.stats = ReadStats()
        self.file_damage: list[Damage] = []
        self._current_chunk: int | None = None
        self._decode_damage: dict[str, Damage] = {}
        self._proto = DecoderFactory()
        self._proto_decoders: dict[int, Any] = {}
        self._decoders: dict[int, Callable[[Schema | None, Channel, int, int, bytes], Message] | None] = {}
        self._stream_schemas: dict[int, Schema | None] = {}
        self._footer_problem = ""
        self._linear_schemas = {}
        self._queued = []
        self._summary = self._read_summary()
        self.seekable = self._summary is not None
        chunks = self._summary.chunk_indexes if self._summary else []
        self._chunks = sorted(chunks, key=lambda ci: ci.chunk_start_offset)

    @property
    def damage(self) -> list[Damage]:
        """Everything found damaged so far: the file's summary or metadata, and the last read's chunks."""
        return self.file_damage + self.stats.damage

    def damage_warnings(self) -> list[str]:
        """One warning line per damaged part, naming the file, the chunk and the log-time range."""
        return [f"warning: {self.path}: {d.describe()}" for d in self.damage]

    # -- summary ---------------------------------------------------------------------------------------

    def _read_summary(self) -> Summary | None:
        """The summary section, when the footer's CRC (if any) and the chunk indexes check out. A damaged
        summary is recorded in `file_damage` and the file is read by a linear scan instead."""
        with self.path.open("rb") as f:
            size = f.seek(0, os.SEEK_END)
            if size < len(MCAP_MAGIC) * 2 + _FOOTER.size:
                self._footer_problem = "no footer: the file was not finalised, or its end is lost"
                return None
            f.seek(size - len(MCAP_MAGIC) - _FOOTER.size)
            tail = f.read()
            if tail[_FOOTER.size:] != MCAP_MAGIC:
                self._footer_problem = "no footer: the file was not finalised, or its end is damaged"
                return None
            opcode, length, summary_start, summary_offset_start, crc = _FOOTER.unpack_from(tail, 0)
            footer_at = size - len(MCAP_MAGIC) - _FOOTER.size
            problem = ""
            if opcode != _OP_FOOTER or length != _FOOTER.size - 9:
                problem = f"bad footer record (opcode {opcode}, length {length})"
            elif summary_start == 0:
                return None
            elif not (len(MCAP_MAGIC) <= summary_start <= footer_at) or (
                    summary_offset_start and not summary_start <= summary_offset_start <= footer_at):
                problem = f"footer points outside the file (summary at byte {summary_start})"
            elif crc:
                f.seek(summary_start)
                computed = zlib.crc32(f.read(footer_at + _FOOTER.size - 4 - summary_start))
                if computed != crc:
                    problem = f"summary CRC mismatch (stored {crc:#010x}, computed {computed:#010x})"
            summary = None
            if not problem:
                try:
                    f.seek(0)
                    summary = make_reader(f).get_summary()
                except Exception as exc:  # any failure of the library's parser means a damaged summary
                    problem = f"unreadable summary: {type(exc).__name__}: {exc}"
            if summary is not None and not problem:
                problem = _summary_problem(summary, summary_start)
        if problem or summary is None:
            reason = f"{problem or 'no summary'}; read by a linear scan"
            self.file_damage.append(Damage(where="summary section", reason=reason, lost=0))
            return None
        return summary

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the recorder writes `run`: deployment, seed, ...). A damaged metadata
        record is left out and recorded in `file_damage`."""
        out: dict[str, dict[str, str]] = {}
        with self.path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            if self._summary is not None and self._summary.metadata_indexes:
                places = [(mi.offset, mi.length) for mi in self._summary.metadata_indexes]
            else:
                places = self._metadata_places(buf)
            for offset, length in places:
                where = f"metadata record at byte {offset}"
                try:
                    opcode, body_length = _RECORD_PREFIX.unpack_from(buf, offset)
                    if opcode != _OP_METADATA or 9 + body_length != length or offset + length > len(buf):
                        raise ValueError(f"not a metadata record (opcode {opcode}, length {body_length})")
                    record = _parse_record(Metadata, buf[offset + 9: offset + length])
                except Exception as exc:  # a damaged record, whatever the parser makes of it
                    self._note_file_damage(Damage(where=where, reason=f"unreadable: {type(exc).__name__}: {exc}",
                                                  lost=0))
                    continue
                out[record.name] = dict(record.metadata)
        return out

    def _metadata_places(self, buf: mmap.mmap) -> list[tuple[int, int]]:
        """(offset, length) of the metadata records before the first chunk, found by walking the records."""
        places: list[tuple[int, int]] = []
        pos = len(MCAP_MAGIC)
        while pos + 9 <= len(buf):
            opcode, length = _RECORD_PREFIX.unpack_from(buf, pos)
            if opcode == _OP_CHUNK or opcode not in _OPCODES or pos + 9 + length > len(buf):
                break
            if opcode == _OP_METADATA:
                places.append((pos, 9 + length))
            pos += 9 + length
        return places

    def _note_file_damage(self, damage: Damage) -> None:
        if damage not in self.file_damage:
            self.file_damage.append(damage)

    def topic_counts(self) -> dict[str, int] | None:
        """Messages per topic from the file's statistics (None when the file has no statistics)."""
        if self._summary is None or self._summary.statistics is None:
            return None
        counts: dict[str, int] = {}
        for cid, n in self._summary.statistics.channel_message_counts.items():
            channel = self._summary.channels.get(cid)
            if channel is not None:
                counts[channel.topic] = counts.get(channel.topic, 0) + n
        return counts

    def first_log_time(self) -> int:
        """Run time of the first message (0 for an empty file)."""
        stats = self._summary.statistics if self._summary else None
        epoch = self._file_epoch()
        if stats is not None and stats.message_count > 0 and epoch is not None:
            return stats.message_start_time - epoch
        first = next(iter(self.iter_raw()), None)
        return first[2].log_time if first else 0

    def _file_epoch(self) -> int | None:
        """The epoch every channel of the summary names (0 when none does; None when they differ or the
        file has no summary, so that each record is translated by its own channel's epoch)."""
        if self._summary is None:
            return None
        epochs = {channel_epoch(c) for c in self._summary.channels.values()}
        return epochs.pop() if len(epochs) == 1 else (0 if not epochs else None)

    def attachments(self) -> list[Attachment]:
        """The attachments (the recorder writes the merged deployment and the files the run read), read
        with the mcap library, which checks each one's CRC. Unreadable ones are recorded in `file_damage`
        and left out (all of them when the file cannot be read that far)."""
        with self.path.open("rb") as f:
            try:
                return list(make_reader(f).iter_attachments())
            except Exception as exc:  # a damaged record, whatever the parser makes of it
                self._note_file_damage(Damage(where="attachments", reason=f"unreadable: {type(exc).__name__}: "
                                              f"{exc}", lost=0))
                return []

    def iter_raw(self, topics: Collection[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None, *, select: ChannelFilter | None = None,
                 ) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
        """Messages in log-time order (file order for recovered files), filtered by topic, channel and time."""
        for channel, seq, log_time, publish_time, data in self.iter_records(topics, start_ns, end_ns, select=select):
            schema = self._schema(channel)
            yield schema, channel, McapMessage(channel_id=channel.id, sequence=seq, log_time=log_time,
                                               publish_time=publish_time, data=data)

    def iter_records(self, topics: Collection[str] | None = None, start_ns: int | None = None,
                     end_ns: int | None = None, *, select: ChannelFilter | None = None) -> Iterator[RawRecord]:
        """(channel, sequence, log time, publish time, data) in log-time order; the cheapest way through.

        Every chunk read is checked (framing, CRC, index); a damaged one is skipped and recorded in
        `stats.damage` with its chunk number and log-time range, so the caller can say what was lost."""
        wanted = _channel_filter(topics, select)
        self._decode_damage = {}
        epoch = self._file_epoch()
        if self._summary is None or not self._chunks or epoch is None:
            return self._linear(wanted, start_ns, end_ns)  # each channel's epoch taken off on the way
        if not epoch:
            return self._indexed(wanted, start_ns, end_ns)
        lo = None if start_ns is None else start_ns + epoch
        hi = None if end_ns is None else end_ns + epoch
        return ((c, seq, t - epoch, p - epoch, d) for c, seq, t, p, d in self._indexed(wanted, lo, hi))

    def _indexable(self) -> bool:
        summary = self._summary
        return (summary is not None and bool(summary.chunk_indexes)
                and all(ci.message_index_offsets for ci in summary.chunk_indexes))

    def _schema(self, channel: Channel) -> Schema | None:
        if self._summary is None or channel.schema_id == 0:
            return self._stream_schemas.get(channel.id)
        return self._summary.schemas.get(channel.schema_id)

    # -- indexed reading -------------------------------------------------------------------------------

    def _indexed(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None) -> Iterator[RawRecord]:
        """Through the chunk and message indexes: only chunks holding wanted messages in the time range are
        read, and messages are sliced out of them in the order the plan gives."""
        assert self._summary is not None
        stats = self.stats = ReadStats()
        channels = self._summary.channels
        ids = {cid for cid, channel in channels.items() if wanted(channel)}
        lo = 0 if start_ns is None else start_ns
        hi = math.inf if end_ns is None else end_ns
        numbers = [k for k, ci in enumerate(self._chunks)
                   if ci.message_end_time >= lo and ci.message_start_time < hi
                   and (not ci.message_index_offsets or not ids.isdisjoint(ci.message_index_offsets))]
        chunks = [self._chunks[k] for k in numbers]
        wheres = [f"chunk {k} at byte {self._chunks[k].chunk_start_offset}" for k in numbers]
        entries = self._chunk_entries(chunks, wheres, numbers, stats)
        plan = _make_plan(entries, ids, start_ns, end_ns)
        yield from self._slices(plan, chunks, entries, wheres, numbers, stats)

    def check(self) -> list[Damage]:
        """Check every chunk of the file (framing, CRC, message index) without decoding a message, for
        callers that read only some channels but answer for the whole file; returns `damage`."""
        if self._summary is None or not self._chunks:
            for _ in self._linear(lambda _channel: True, None, None):
                pass
            return self.damage
        stats = self.stats = ReadStats()
        numbers = list(range(len(self._chunks)))
        wheres = [f"chunk {k} at byte {ci.chunk_start_offset}" for k, ci in enumerate(self._chunks)]
        entries = self._chunk_entries(self._chunks, wheres, numbers, stats)
        known = {d.chunk for d in stats.damage if d.lost != 0}
        fd = os.open(self.path, os.O_RDONLY)
        try:
            for k, ci in enumerate(self._chunks):
                if k in known:
                    continue
                try:
                    _read_chunk(fd, ci, entries[k], wheres[k])
                except ChunkDamaged as exc:
                    stats.damage.append(_chunk_damage(k, wheres[k], ci, exc.reason, lost=len(entries[k])))
                    continue
                stats.messages += len(entries[k])
        finally:
            os.close(fd)
        return self.damage

    def _chunk_entries(self, chunks: list[ChunkIndex], wheres: list[str], numbers: list[int],
                       stats: ReadStats) -> list[np.ndarray]:
        """Every message index entry (all channels) of each chunk; read from the chunk itself where the file
        has no message index or its index is damaged (then recorded), empty where the chunk is lost."""
        out: list[np.ndarray] = []
        with self.path.open("rb") as f:
            for ci, where, number in zip(chunks, wheres, numbers, strict=True):
                try:
                    out.append(_index_block_entries(f, ci, where))
                    continue
                except ChunkDamaged as exc:
                    index_problem: ChunkDamaged | None = exc if ci.message_index_offsets else None
                try:
                    f.seek(ci.chunk_start_offset)
                    _header, records = chunk_records(f.read(ci.chunk_length), where, expect=ci)
                    out.append(_message_entries(records, where))
                except ChunkDamaged as exc:
                    stats.damage.append(_chunk_damage(number, where, ci, exc.reason, lost=None))
                    out.append(np.zeros(0, dtype=_ENTRY))
                    continue
                if index_problem is not None:
                    stats.damage.append(Damage(where=where, reason=f"message index damaged ({index_problem.reason});"
                                               " messages read from the chunk itself", chunk=number,
                                               start_ns=ci.message_start_time, end_ns=ci.message_end_time, lost=0))
        unknown = {int(c) for e in out for c in np.unique(e["channel"])} - set(self._summary.channels if self._summary
                                                                             else {})
        if unknown:
            for k, e in enumerate(out):
                bad = np.isin(e["channel"], list(unknown))
                if bad.any():
                    stats.damage.append(_chunk_damage(numbers[k], wheres[k], chunks[k], f"messages of unknown channels "
                                                      f"{sorted(unknown)}", lost=int(bad.sum())))
                    out[k] = np.zeros(0, dtype=_ENTRY)
        return out

    def _slices(self, plan: _Plan, chunks: list[ChunkIndex], entries: list[np.ndarray], wheres: list[str],
                numbers: list[int], stats: ReadStats) -> Iterator[RawRecord]:
        """The planned messages, sliced out of chunks decompressed and checked ahead by worker threads; the
        messages of a chunk that fails its checks are skipped and the chunk recorded as damaged."""
        if not len(plan):
            return
        assert self._summary is not None
        channels = self._summary.channels
        first_use, first_at = np.unique(plan.chunk, return_index=True)
        loader = _ChunkLoader(self.path, chunks, entries, wheres, first_use[np.argsort(first_at)].tolist())
        last_use = np.zeros(len(chunks), dtype=np.int64)
        from_end, first_from_end = np.unique(plan.chunk[::-1], return_index=True)
        last_use[from_end] = len(plan) - 1 - first_from_end
        planned = np.bincount(plan.chunk, minlength=len(chunks))
        unpack = _MESSAGE_HEAD.unpack_from
        bad: set[int] = set()
        try:
            current, records = -1, b""
            for begin in range(0, len(plan), _BATCH):
                stop = begin + _BATCH
                loader.release_unused(last_use, begin)
                for k, offset, log_time in zip(plan.chunk[begin:stop].tolist(), plan.offset[begin:stop].tolist(),
                                               plan.log_time[begin:stop].tolist(), strict=True):
                    if k in bad:
                        continue
                    if k != current:
                        try:
                            records = loader.get(k)
                        except ChunkDamaged as exc:
                            bad.add(k)
                            stats.damage.append(_chunk_damage(numbers[k], wheres[k], chunks[k], exc.reason,
                                                              lost=int(planned[k])))
                            continue
                        current = k
                        self._current_chunk = numbers[k]
                    _opcode, length, cid, seq, _stamp, publish_time = unpack(records, offset)
                    stats.messages += 1
                    yield channels[cid], seq, log_time, publish_time, records[offset + 31: offset + 9 + length]
        finally:
            loader.close()

    # -- linear reading --------------------------------------------------------------------------------

    def _linear(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None) -> Iterator[RawRecord]:
        """Record by record, in file order, for files without a usable summary (a killed writer's, or one
        whose summary is damaged). Every chunk is checked; damaged bytes are skipped up to the next good
        chunk and recorded with the log times between the good chunks around them."""
        stats = self.stats = ReadStats(recovered=True)
        channels: dict[int, Channel] = {}
        with self.path.open("rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            scan = _LinearScan(buf, stats, self._footer_problem, channels)
            for record in scan.chunks_and_messages():
                if isinstance(record, _GoodChunk):
                    self._current_chunk = record.number
                    yield from self._chunk_messages(record.records, record.number, channels, wanted, start_ns,
                                                    end_ns, stats)
                else:
                    self._top_level(record, channels, wanted, start_ns, end_ns, stats)
                    yield from self._pending_top_level(stats)
        self._current_chunk = None

    def _chunk_messages(self, records: bytes, number: int, channels: dict[int, Channel], wanted: ChannelFilter,
                        start_ns: int | None, end_ns: int | None, stats: ReadStats) -> Iterator[RawRecord]:
        """The wanted messages of one good chunk (its schema and channel records learnt on the way)."""
        where = f"chunk {number}"
        orphans: dict[int, list[int]] = {}
        for opcode, offset, length in walk_records(records, where):
            body = records[offset + 9: offset + 9 + length]
            if opcode == _OP_MESSAGE:
                _op, _len, cid, seq, log_time, publish_time = _MESSAGE_HEAD.unpack_from(records, offset)
                channel = channels.get(cid)
                if channel is None:
                    orphans.setdefault(cid, []).append(log_time)
                    continue
                epoch = channel_epoch(channel)
                log_time, publish_time = log_time - epoch, publish_time - epoch
                if not wanted(channel) or (start_ns is not None and log_time < start_ns) or (
                        end_ns is not None and log_time >= end_ns):
                    continue
                stats.messages += 1
                yield channel, seq, log_time, publish_time, body[_MESSAGE_HEAD.size - 9:]
            else:
                self._learn(opcode, body, channels, where, number, stats)
        for cid, times in orphans.items():
            stats.damage.append(Damage(where=where, reason=f"messages of channel {cid}, whose channel record is lost",
                                       chunk=number, start_ns=min(times), end_ns=max(times), lost=len(times)))

    def _learn(self, opcode: int, body: bytes, channels: dict[int, Channel], where: str, number: int | None,
               stats: ReadStats) -> None:
        """Take in a schema or channel record."""
        try:
            if opcode == _OP_SCHEMA:
                schema = _parse_record(Schema, body)
                self._linear_schemas[schema.id] = schema
            elif opcode == _OP_CHANNEL:
                channel = _parse_record(Channel, body)
                channels[channel.id] = channel
                self._stream_schemas[channel.id] = self._linear_schemas.get(channel.schema_id)
        except Exception as exc:  # a damaged record, whatever the parser makes of it
            stats.damage.append(Damage(where=where, reason=f"unreadable schema or channel record: "
                                       f"{type(exc).__name__}: {exc}", chunk=number))

    def _top_level(self, record: tuple[int, int, bytes], channels: dict[int, Channel], wanted: ChannelFilter,
                   start_ns: int | None, end_ns: int | None, stats: ReadStats) -> None:
        """A record outside any chunk: schemas and channels are learnt, messages queued."""
        opcode, pos, body = record
        if opcode == _OP_MESSAGE:
            cid, seq, log_time, publish_time = struct.unpack_from("<HIQQ", body, 0)
            channel = channels.get(cid)
            if channel is None:
                stats.damage.append(Damage(where=f"message at byte {pos}", reason=f"channel {cid} unknown",
                                           start_ns=log_time, end_ns=log_time, lost=1))
                return
            epoch = channel_epoch(channel)
            log_time, publish_time = log_time - epoch, publish_time - epoch
            if wanted(channel) and (start_ns is None or log_time >= start_ns) and (end_ns is None or log_time < end_ns):
                self._queued.append((channel, seq, log_time, publish_time, body[_MESSAGE_HEAD.size - 9:]))
        else:
            self._learn(opcode, body, channels, f"record at byte {pos}", None, stats)

    def _pending_top_level(self, stats: ReadStats) -> Iterator[RawRecord]:
        queued, self._queued = self._queued, []
        stats.messages += len(queued)
        yield from queued

    _linear_schemas: dict[int, Schema]
    _queued: list[RawRecord]

    def warm_up(self, topics: Collection[str] | None = None, *, select: ChannelFilter | None = None) -> None:
        """Build the decoders of the selected channels now (imports and decoder construction take
        milliseconds), so that the first message of each channel is not late. Indexed files only."""
        if self._summary is None:
            return
        wanted = _channel_filter(topics, select)
        for channel in self._summary.channels.values():
            if wanted(channel) and channel.id not in self._decoders:
                self._decoders[channel.id] = self._decoder_for(self._schema(channel), channel)

    def decode(self, schema: Schema | None, channel: Channel, message: McapMessage) -> Message | None:
        """The typed message (None for channels of types this project does not know)."""
        return self.decode_record(schema, channel, message.sequence, message.log_time, message.data)

    def decode_record(self, schema: Schema | None, channel: Channel, seq: int, log_time: int,
                      data: bytes) -> Message | None:
        """The typed message of one raw record (None for channels of types this project does not know)."""
        decoder = self._decoders.get(channel.id, _UNSET)
        if decoder is _UNSET:
            decoder = self._decoder_for(schema, channel)
            self._decoders[channel.id] = decoder
        if decoder is None:
            return None
        try:
            return decoder(schema, channel, seq, log_time, data)
        except MessageDecodeError as exc:
            self._decode_failed(channel, log_time, exc)
            return None

    def _decode_failed(self, channel: Channel, log_time: int, exc: MessageDecodeError) -> None:
        """Record an undecodable message (one entry per channel and read, with its count and time range)."""
        found = self._decode_damage.get(channel.topic)
        if found is None:
            found = Damage(where=f"channel {channel.topic}", reason=f"undecodable messages ({exc.reason})",
                           chunk=self._current_chunk, start_ns=log_time, end_ns=log_time, lost=0)
            self._decode_damage[channel.topic] = found
            self.stats.damage.append(found)
        found.start_ns = log_time if found.start_ns is None else min(found.start_ns, log_time)
        found.end_ns = log_time if found.end_ns is None else max(found.end_ns, log_time)
        found.lost = (found.lost or 0) + 1

    def _decoder_for(self, schema: Schema | None,
                     channel: Channel) -> Callable[[Schema | None, Channel, int, int, bytes], Message] | None:
        name = channel.metadata.get("fsw_type", "")
        if not name:
            return None
        typ = message_type(name)
        if channel.message_encoding == "protobuf" and issubclass(typ, Image):
            decoder = self._proto.decoder_for("protobuf", schema)
            if decoder is None:
                raise TelemetryFileError(f"{channel.topic}: no protobuf decoder for schema")
            self._proto_decoders[channel.id] = decoder
            return self._decode_image
        return _JsonRecordDecoder(JsonChannelDecoder(typ, channel.topic))

    def _decode_image(self, schema: Schema | None, channel: Channel, seq: int, log_time: int, data: bytes) -> Image:
        try:
            raw = self._proto_decoders[channel.id](data)
            channels = 1 if raw.encoding == "mono8" else 3
            shape = (raw.height, raw.width) if channels == 1 else (raw.height, raw.width, channels)
            pixels = np.frombuffer(raw.data, dtype=np.uint8).reshape(shape)
        except Exception as exc:  # protobuf and numpy errors alike: the bytes are not an image
            raise MessageDecodeError("Image", f"{type(exc).__name__}: {exc}", channel.topic) from exc
        return Image(header=Header(seq=seq, stamp_ns=log_time, source=channel.metadata.get("source", "")),
                     timestamp=Time(sec=raw.timestamp.seconds, nsec=raw.timestamp.nanos), frame_id=raw.frame_id,
                     camera=channel.metadata.get("camera", raw.frame_id), width=raw.width, height=raw.height,
                     encoding=raw.encoding, data=pixels, frame_index=seq)

    def iter_messages(self, topics: Collection[str] | None = None, start_ns: int | None = None,
                      end_ns: int | None = None, *, select: ChannelFilter | None = None,
                      ) -> Iterator[tuple[str, int, Message]]:
        """(topic, log time, typed message), skipping channels of unknown types."""
        strict: dict[int, Callable[[bytes], Message] | None] = {}
        for channel, seq, log_time, _publish, data in self.iter_records(topics, start_ns, end_ns, select=select):
            decode = strict.get(channel.id, _UNSET)
            if decode is _UNSET:
                decode = strict[channel.id] = self._strict_json(channel)
            msg: Message | None = None
            if decode is not None:
                try:
                    msg = decode(data)
                except (msgspec.ValidationError, msgspec.DecodeError, ValueError, TypeError):
                    decode = None  # nulls standing for NaN, or bad data: the careful way below
            if decode is None:
                msg = self.decode_record(self._schema(channel), channel, seq, log_time, data)
            if msg is not None:
                yield channel.topic, log_time, msg

    def _strict_json(self, channel: Channel) -> Callable[[bytes], Message] | None:
        """The bare typed JSON decoder of a channel (fails on nulls standing for NaN), or None."""
        decoder = self._decoders.get(channel.id, _UNSET)
        if decoder is _UNSET:
            decoder = self._decoders[channel.id] = self._decoder_for(self._schema(channel), channel)
        json_decoder = getattr(decoder, "json_decoder", None)
        return json_decoder.strict if isinstance(json_decoder, JsonChannelDecoder) else None


_UNSET: Any = object()


@functools.lru_cache(maxsize=256)
def _epoch_of(text: str) -> int:
    return int(text) if text.isdigit() and len(text) <= 19 else 0


def channel_epoch(channel: Channel) -> int:
    """The epoch a channel's log times start at (its metadata `epoch_ns`; 0 when it names none)."""
    return _epoch_of(channel.metadata.get("epoch_ns", "")) if channel.metadata else 0


def _channel_filter(topics: Collection[str] | None, select: ChannelFilter | None) -> ChannelFilter:
    """One cached predicate for a topic list and a channel filter together."""
    wanted_topics = set(topics) if topics else None
    verdicts: dict[int, bool] = {}

    def wanted(channel: Channel) -> bool:
        verdict = verdicts.get(channel.id)
        if verdict is None:
            verdict = (wanted_topics is None or channel.topic in wanted_topics) and (select is None or select(channel))
            verdicts[channel.id] = verdict
        return verdict

    return wanted


@dataclass
class _GoodChunk:
    number: int
    records: bytes


class _LinearScan:
    """Walks a file's top-level records from its start: good chunks (checked) and loose schema, channel
    and message records are handed on; damaged bytes are skipped to the next good chunk (found by its
    framing and CRC) and recorded in `stats.damage` with the log times of the good chunks around them."""

    def __init__(self, buf: mmap.mmap, stats: ReadStats, footer_problem: str, channels: dict[int, Channel]) -> None:
        self.buf = buf
        self.channels = channels  # known so far (the reader adds those its chunks define)
        self.stats = stats
        self.footer_problem = footer_problem
        self.last_end_ns: int | None = None

    def chunks_and_messages(self) -> Iterator[_GoodChunk | tuple[int, int, bytes]]:
        buf, size = self.buf, len(self.buf)
        pos, number, ended = len(MCAP_MAGIC), 0, False
        gap: _Gap | None = None
        seen: dict[tuple[int, int, int, int], int] = {}
        while pos < size:
            if pos + 9 > size:
                gap = gap or _Gap(pos, self.last_end_ns)
                gap.reasons.append(f"record at byte {pos} cut short by the end of the file")
                break
            opcode, length = _RECORD_PREFIX.unpack_from(buf, pos)
            end = pos + 9 + length
            problem = "" if opcode == _OP_CHUNK or end > size else _loose_record_problem(
                opcode, pos, bytes(buf[pos + 9: end]), self.channels)
            if opcode not in _OPCODES or end > size or problem:
                gap = gap or _Gap(pos, self.last_end_ns)
                resume = self._resync(pos + 1)
                what = f"bytes {pos}..{size if resume is None else resume}"
                if opcode == _OP_CHUNK:
                    gap.chunks.append(number)
                    what = f"chunk {number} at byte {pos}"
                    number += 1
                gap.reasons.append(f"{what}: " + (problem or f"no whole record (opcode {opcode}, length "
                                                             f"{length}, {size - pos} bytes left in the file)"))
                if resume is None:
                    break
                pos = resume
                continue
            if opcode == _OP_CHUNK:
                k, number = number, number + 1
                where = f"chunk {k} at byte {pos}"
                try:
                    header, records = chunk_records(buf[pos:end], where)
                    stamps = _message_entries(records, where)["log_time"]
                except ChunkDamaged as exc:
                    gap = gap or _Gap(pos, self.last_end_ns)
                    gap.chunks.append(k)
                    gap.reasons.append(f"{where}: {exc.reason}")
                    pos = end
                    continue
                # The header's times are outside the CRC: the records' own log times are the truth.
                first_ns = int(stamps.min()) if len(stamps) else None
                last_ns = int(stamps.max()) if len(stamps) else None
                key = (header.uncompressed_crc, header.uncompressed_size, first_ns or 0, last_ns or 0)
                if header.uncompressed_crc and key in seen:
                    self.stats.damage.append(Damage(where=where, reason=f"a copy of chunk {seen[key]}: skipped",
                                                    chunk=k, start_ns=first_ns, end_ns=last_ns, lost=0))
                    pos = end
                    continue
                seen[key] = k
                if gap is not None and first_ns is not None:
                    self._close(gap, pos, first_ns)
                    gap = None
                yield _GoodChunk(k, records)
                if last_ns is not None:
                    self.last_end_ns = last_ns if self.last_end_ns is None else max(self.last_end_ns, last_ns)
            elif opcode in (_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE):
                yield opcode, pos, bytes(buf[pos + 9: end])
            elif opcode == _OP_DATA_END:
                ended = True
                break
            pos = end
        self._finish(gap, ended, size)

    def _finish(self, gap: _Gap | None, ended: bool, size: int) -> None:
        if gap is not None:
            if not ended:
                gap.reasons.append("the file ends there")
                self.stats.stopped_reason = gap.reasons[0]
            self._close(gap, size, None)
        elif not ended:
            self.stats.stopped_reason = f"the file ends at byte {size} without a data-end record"
            self.stats.damage.append(Damage(
                where=f"end of file at byte {size}", start_ns=self.last_end_ns,
                reason="no data-end record: the file was not finalised (its writer stopped or it was cut); "
                       "messages written after the last complete chunk are lost"))
        elif self.footer_problem:
            self.stats.damage.append(Damage(where="footer", reason=f"{self.footer_problem}; read by a linear scan",
                                            lost=0))

    def _close(self, gap: _Gap, stop_byte: int, before_ns: int | None) -> None:
        chunks = gap.chunks
        named = (f"chunk {chunks[0]}" if len(chunks) == 1 else f"chunks {chunks[0]}-{chunks[-1]}" if chunks
                 else "data")
        reasons = "; ".join(gap.reasons[:3]) + (f" (and {len(gap.reasons) - 3} more)" if len(gap.reasons) > 3 else "")
        self.stats.damage.append(Damage(where=f"{named}, bytes {gap.first_byte}..{stop_byte}", reason=reasons,
                                        chunk=chunks[0] if chunks else None, start_ns=gap.after_ns,
                                        end_ns=before_ns))

    def _resync(self, start: int) -> int | None:
        """The byte where the next good chunk (framed, and its CRC right) or the data-end record starts."""
        buf, size = self.buf, len(self.buf)
        found = _RESYNC.search(buf, start)
        while found is not None:
            q = found.start()
            if q + 9 <= size:
                opcode, length = _RECORD_PREFIX.unpack_from(buf, q)
                if opcode == _OP_DATA_END and length == 4 and q + 13 <= size:
                    return q
                if opcode == _OP_CHUNK and q + 9 + length <= size and self._good_chunk(q, length):
                    return q
            found = _RESYNC.search(buf, q + 1)
        return None

    def _good_chunk(self, q: int, length: int) -> bool:
        record = self.buf[q: q + 9 + length]
        try:
            header = parse_chunk_header(record)
            if not header.uncompressed_crc:
                return False
            chunk_records(record)
        except ChunkDamaged:
            return False
        return True


def _summary_problem(summary: Summary, summary_start: int) -> str:
    """What is wrong with a summary whose CRC could not be checked (or passed), or "" when it is sound."""
    for k, ci in enumerate(sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)):
        index_start = ci.chunk_start_offset + ci.chunk_length
        if not (len(MCAP_MAGIC) <= ci.chunk_start_offset and index_start + ci.message_index_length <= summary_start):
            return f"chunk index {k} points outside the data section"
        if ci.compression not in _COMPRESSIONS or ci.message_start_time > ci.message_end_time:
            return f"chunk index {k} is inconsistent"
        for cid, at in ci.message_index_offsets.items():
            if cid not in summary.channels or not index_start <= at < index_start + ci.message_index_length:
                return f"chunk index {k}: message index of channel {cid} is unknown or out of place"
    return ""


def _index_block_entries(f: Any, ci: ChunkIndex, where: str) -> np.ndarray:
    """Every (log time, offset, channel) entry of a chunk's message index block, whose records must frame
    the block exactly and sit where the chunk index says. Raises ChunkDamaged."""
    if not ci.message_index_offsets:
        raise ChunkDamaged(where, "no message index")
    block_start = ci.chunk_start_offset + ci.chunk_length
    f.seek(block_start)
    block = f.read(ci.message_index_length)
    if len(block) != ci.message_index_length:
        raise ChunkDamaged(where, "message index cut short")
    parts: list[np.ndarray] = []
    part_channels: list[int] = []
    found: dict[int, int] = {}
    pos = 0
    while pos < len(block):
        if pos + 15 > len(block):
            raise ChunkDamaged(where, f"message index record at byte {block_start + pos} cut short")
        opcode, length = _RECORD_PREFIX.unpack_from(block, pos)
        cid, byte_length = _MESSAGE_INDEX_HEAD.unpack_from(block, pos + 9)
        if (opcode != _OP_MESSAGE_INDEX or length != 6 + byte_length or byte_length % _INDEX_ENTRY.itemsize
                or pos + 9 + length > len(block) or cid in found):
            raise ChunkDamaged(where, f"bad message index record at byte {block_start + pos}")
        found[cid] = block_start + pos
        parts.append(np.frombuffer(block, dtype=_INDEX_ENTRY, count=byte_length // _INDEX_ENTRY.itemsize,
                                   offset=pos + 15))
        part_channels.append(cid)
        pos += 9 + length
    if found != dict(ci.message_index_offsets):
        raise ChunkDamaged(where, "message index records are not where the chunk index says")
    if not parts:
        return np.zeros(0, dtype=_ENTRY)
    pairs = np.concatenate(parts)
    entries = np.empty(len(pairs), dtype=_ENTRY)
    entries["log_time"], entries["offset"] = pairs["log_time"], pairs["offset"]
    entries["channel"] = np.repeat(np.array(part_channels, dtype=np.uint16), [len(p) for p in parts])
    return entries


def _make_plan(entries: list[np.ndarray], ids: set[int], start_ns: int | None, end_ns: int | None) -> _Plan:
    """The wanted channels' entries of every chunk in log-time order (ties in file order)."""
    times, numbers, offsets = [], [], []
    wanted_ids = np.array(sorted(ids), dtype=np.uint16)
    for k, e in enumerate(entries):
        keep = np.isin(e["channel"], wanted_ids)
        if start_ns is not None:
            keep &= e["log_time"] >= np.uint64(max(start_ns, 0))
        if end_ns is not None:
            keep &= e["log_time"] < np.uint64(max(end_ns, 0))
        times.append(e["log_time"][keep])
        offsets.append(e["offset"][keep])
        numbers.append(np.full(int(keep.sum()), k, dtype=np.int64))
    if not times:
        empty = np.zeros(0, dtype=np.uint64)
        return _Plan(empty, np.zeros(0, dtype=np.int64), empty)
    log_time, chunk, offset = np.concatenate(times), np.concatenate(numbers), np.concatenate(offsets)
    order = np.lexsort((offset, chunk, log_time))
    return _Plan(log_time[order], chunk[order], offset[order])


def _chunk_damage(number: int, where: str, ci: ChunkIndex, reason: str, lost: int | None) -> Damage:
    return Damage(where=where, reason=reason, chunk=number, start_ns=ci.message_start_time,
                  end_ns=ci.message_end_time, lost=lost)
