"""Reading recorded telemetry back: channels, run metadata, typed messages; damaged files recovered.

An indexed file (it has a summary with chunk and message indexes) is read through its indexes: only the
wanted channels' messages are located, ordered by log time with numpy (ties in file order, as the mcap
reader orders them), and sliced out of chunks that worker threads read and decompress ahead of use (lz4
releases the GIL), so no Python object is made for a message nobody asked for.

A file whose writer was killed has no summary section: it is read with the non-seeking reader up to its
last complete chunk, and `recovered` / `stopped_reason` say how much was read. A file that is not MCAP,
or is corrupt from the start, raises TelemetryFileError with a one-line reason.
"""

from __future__ import annotations

import importlib
import math
import os
import struct
from collections.abc import Callable, Collection, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import lz4.frame
import msgspec
import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, ChunkIndex, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.summary import Summary
from mcap_protobuf.decoder import DecoderFactory

from fsw.messages import Header, Message, MessageDecodeError, _dec_hook
from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import Image

MCAP_MAGIC = b"\x89MCAP0\r\n"
_ALLOWED_TYPE_PREFIXES = ("fsw.", "bus.", "components.", "fdir.", "hil_sim.")

_OP_MESSAGE = 0x05
_OP_MESSAGE_INDEX = 0x07
_RECORD_PREFIX = struct.Struct("<BQ")  # opcode, record length
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel id, sequence, log time, publish time
_MESSAGE_INDEX_HEAD = struct.Struct("<HI")  # channel id, byte length of the (log time, offset) entries
_INDEX_ENTRY = np.dtype([("log_time", "<u8"), ("offset", "<u8")])
_BATCH = 8192  # plan entries turned into Python ints at a time (bounded memory, short pauses)
_CHUNKS_AHEAD = 4  # chunks decompressed ahead of the one in use

ChannelFilter = Callable[[Channel], bool]
RawRecord = tuple[Channel, int, int, int, bytes]  # channel, sequence, log time, publish time, data


class TelemetryFileError(ValueError):
    """The file cannot be read as telemetry; the message says why."""


@dataclass
class ReadStats:
    messages: int = 0
    recovered: bool = False
    stopped_reason: str = ""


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
    for field in t.fields:
        f = nan_fixer(field.type, memo)
        if f is not None:
            fields.append((field.encode_name, f))
    return fix if fields else None


class JsonChannelDecoder:
    """Typed JSON decoding for one channel, with `fsw.messages.decode_json`'s rule (a null where the type
    says float is NaN), the fix for nulls worked out once for the type rather than for every message."""

    def __init__(self, typ: type[Message], where: str) -> None:
        self.typ = typ
        self.where = where
        self._decoder = msgspec.json.Decoder(typ, dec_hook=_dec_hook)
        self._fix = nan_fixer(msgspec.inspect.type_info(typ)) or (lambda v: v)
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


def _decompress(compression: str, data: bytes, uncompressed_size: int, where: str) -> bytes:
    if compression == "lz4":
        out: bytes = lz4.frame.decompress(data)
        return out
    if compression == "zstd":
        return zstandard.ZstdDecompressor().decompress(data, max_output_size=uncompressed_size)
    if compression == "":
        return data
    raise TelemetryFileError(f"{where}: unsupported chunk compression {compression!r}")


def _read_chunk_records(fd: int, index: ChunkIndex, path: Path) -> bytes:
    """The decompressed records of one chunk (runs on a worker thread: pread and lz4 release the GIL)."""
    where = f"{path}: corrupt chunk at byte {index.chunk_start_offset}"
    raw = os.pread(fd, index.chunk_length, index.chunk_start_offset)
    if len(raw) != index.chunk_length:
        raise TelemetryFileError(f"{where}: cut short")
    # Chunk body: start time u64, end time u64, uncompressed size u64, crc u32, compression string, records.
    pos = 9 + 28
    (name_length,) = struct.unpack_from("<I", raw, pos)
    compression = raw[pos + 4: pos + 4 + name_length].decode()
    pos += 4 + name_length
    (records_length,) = struct.unpack_from("<Q", raw, pos)
    records = _decompress(compression, raw[pos + 8: pos + 8 + records_length], index.uncompressed_size, where)
    if len(records) != index.uncompressed_size:
        raise TelemetryFileError(f"{where}: {len(records)} bytes after decompression, the index says "
                                 f"{index.uncompressed_size}")
    return records


class _ChunkLoader:
    """Decompressed chunks, in the order the plan first uses them, prepared ahead on worker threads."""

    def __init__(self, path: Path, chunks: list[ChunkIndex], use_order: list[int]) -> None:
        self._path = path
        self._fd = os.open(path, os.O_RDONLY)
        self._chunks = chunks
        self._use_order = use_order
        self._submitted = 0
        self._pool = ThreadPoolExecutor(max_workers=2, thread_name_prefix="mcap-chunks")
        self._pending: dict[int, Future[bytes]] = {}
        self._ready: dict[int, bytes] = {}

    def _submit_ahead(self) -> None:
        while self._submitted < len(self._use_order) and len(self._pending) < _CHUNKS_AHEAD:
            k = self._use_order[self._submitted]
            self._pending[k] = self._pool.submit(_read_chunk_records, self._fd, self._chunks[k], self._path)
            self._submitted += 1

    def get(self, k: int) -> bytes:
        records = self._ready.get(k)
        if records is None:
            self._submit_ahead()
            future = self._pending.pop(k, None)
            records = future.result() if future else _read_chunk_records(self._fd, self._chunks[k], self._path)
            self._ready[k] = records
            self._submit_ahead()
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
        self._proto = DecoderFactory()
        self._proto_decoders: dict[int, Any] = {}
        self._decoders: dict[int, Callable[[Schema | None, Channel, int, int, bytes], Message] | None] = {}
        self._stream_schemas: dict[int, Schema | None] = {}
        self._summary = self._read_summary()
        self.seekable = self._summary is not None

    def _read_summary(self) -> Summary | None:
        try:
            with self.path.open("rb") as f:
                return make_reader(f).get_summary()
        except (McapError, ValueError, EOFError, OSError, AssertionError, KeyError, IndexError):
            return None

    def metadata(self) -> dict[str, dict[str, str]]:
        """Metadata records by name (the recorder writes `run`: deployment, seed, ...)."""
        out: dict[str, dict[str, str]] = {}
        with self.path.open("rb") as f:
            try:
                for record in StreamReader(f, skip_magic=False).records:
                    if type(record).__name__ == "Metadata":
                        out[record.name] = dict(record.metadata)  # type: ignore[attr-defined]
                    elif type(record).__name__ in ("Chunk", "Message"):
                        break
            except Exception as exc:
                raise TelemetryFileError(f"{self.path}: corrupt before the first chunk: {exc}") from exc
        return out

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
        """Log time of the first message (0 for an empty file)."""
        stats = self._summary.statistics if self._summary else None
        if stats is not None and stats.message_count > 0:
            return stats.message_start_time
        first = next(iter(self.iter_raw()), None)
        return first[2].log_time if first else 0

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
        """(channel, sequence, log time, publish time, data) in log-time order; the cheapest way through."""
        wanted = _channel_filter(topics, select)
        if self._indexable():
            return self._indexed(wanted, start_ns, end_ns)
        return self._unindexed(wanted, start_ns, end_ns)

    def _indexable(self) -> bool:
        summary = self._summary
        return (summary is not None and bool(summary.chunk_indexes)
                and all(ci.message_index_offsets for ci in summary.chunk_indexes))

    def _schema(self, channel: Channel) -> Schema | None:
        if self._summary is None or channel.schema_id == 0:
            return self._stream_schemas.get(channel.id)
        return self._summary.schemas.get(channel.schema_id)

    def _unindexed(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None) -> Iterator[RawRecord]:
        """Through the mcap library: recovered files in file order (stopping at the first damage), files
        without message indexes in log-time order."""
        stats = self.stats = ReadStats(recovered=not self.seekable)
        with self.path.open("rb") as f:
            reader: Any = make_reader(f) if self.seekable else NonSeekingReader(f)
            try:
                for schema, channel, message in reader.iter_messages(log_time_order=self.seekable):
                    self._stream_schemas[channel.id] = schema
                    log_time = message.log_time
                    if not wanted(channel) or (start_ns is not None and log_time < start_ns) or (
                            end_ns is not None and log_time >= end_ns):
                        continue
                    stats.messages += 1
                    yield channel, message.sequence, log_time, message.publish_time, message.data
            except Exception as exc:
                if self.seekable:
                    raise TelemetryFileError(f"{self.path}: corrupt: {exc}") from exc
                stats.stopped_reason = f"{type(exc).__name__}: {exc}"

    def _indexed(self, wanted: ChannelFilter, start_ns: int | None, end_ns: int | None) -> Iterator[RawRecord]:
        """Through the chunk and message indexes: only chunks holding wanted messages in the time range are
        read, and messages are sliced out of them in the order the plan gives."""
        assert self._summary is not None
        stats = self.stats = ReadStats()
        channels = self._summary.channels
        ids = {cid for cid, channel in channels.items() if wanted(channel)}
        lo = 0 if start_ns is None else start_ns
        hi = math.inf if end_ns is None else end_ns
        chunks = sorted((ci for ci in self._summary.chunk_indexes
                         if ci.message_end_time >= lo and ci.message_start_time < hi
                         and not ids.isdisjoint(ci.message_index_offsets)), key=lambda ci: ci.chunk_start_offset)
        try:
            yield from self._slices(self._plan(chunks, ids, start_ns, end_ns), chunks, stats)
        except TelemetryFileError:
            raise
        except Exception as exc:
            raise TelemetryFileError(f"{self.path}: corrupt: {type(exc).__name__}: {exc}") from exc

    def _slices(self, plan: _Plan, chunks: list[ChunkIndex], stats: ReadStats) -> Iterator[RawRecord]:
        """The planned messages, sliced out of chunks decompressed ahead by worker threads."""
        if not len(plan):
            return
        assert self._summary is not None
        channels = self._summary.channels
        first_use, first_at = np.unique(plan.chunk, return_index=True)
        loader = _ChunkLoader(self.path, chunks, first_use[np.argsort(first_at)].tolist())
        last_use = np.zeros(len(chunks), dtype=np.int64)
        from_end, first_from_end = np.unique(plan.chunk[::-1], return_index=True)
        last_use[from_end] = len(plan) - 1 - first_from_end
        unpack = _MESSAGE_HEAD.unpack_from
        try:
            current, records = -1, b""
            for begin in range(0, len(plan), _BATCH):
                stop = begin + _BATCH
                loader.release_unused(last_use, begin)
                for k, offset, log_time in zip(plan.chunk[begin:stop].tolist(), plan.offset[begin:stop].tolist(),
                                               plan.log_time[begin:stop].tolist(), strict=True):
                    if k != current:
                        current, records = k, loader.get(k)
                    opcode, length, cid, seq, stamp, publish_time = unpack(records, offset)
                    if opcode != _OP_MESSAGE or stamp != log_time:
                        raise TelemetryFileError(f"{self.path}: corrupt message index: no message at offset {offset} "
                                                 f"of the chunk at byte {chunks[k].chunk_start_offset}")
                    stats.messages += 1
                    yield channels[cid], seq, log_time, publish_time, records[offset + 31: offset + 9 + length]
        finally:
            loader.close()

    def _plan(self, chunks: list[ChunkIndex], ids: set[int], start_ns: int | None, end_ns: int | None) -> _Plan:
        """Read the wanted channels' message indexes of `chunks` and order their entries by log time."""
        times: list[np.ndarray] = []
        numbers: list[np.ndarray] = []
        offsets: list[np.ndarray] = []
        with self.path.open("rb") as f:
            for k, ci in enumerate(chunks):
                block_start = ci.chunk_start_offset + ci.chunk_length
                f.seek(block_start)
                block = f.read(ci.message_index_length)
                for cid, at in ci.message_index_offsets.items():
                    if cid not in ids:
                        continue
                    entries = _message_index_entries(block, at - block_start, cid, self.path)
                    times.append(entries["log_time"])
                    offsets.append(entries["offset"])
                    numbers.append(np.full(len(entries), k, dtype=np.int64))
        if not times:
            empty = np.zeros(0, dtype=np.uint64)
            return _Plan(empty, np.zeros(0, dtype=np.int64), empty)
        log_time = np.concatenate(times)
        chunk = np.concatenate(numbers)
        offset = np.concatenate(offsets)
        keep = np.ones(len(log_time), dtype=bool)
        if start_ns is not None:
            keep &= log_time >= np.uint64(max(start_ns, 0))
        if end_ns is not None:
            keep &= log_time < np.uint64(max(end_ns, 0))
        order = np.lexsort((offset[keep], chunk[keep], log_time[keep]))
        return _Plan(log_time[keep][order], chunk[keep][order], offset[keep][order])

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
        return None if decoder is None else decoder(schema, channel, seq, log_time, data)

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
        raw = self._proto_decoders[channel.id](data)
        channels = 1 if raw.encoding == "mono8" else 3
        shape = (raw.height, raw.width) if channels == 1 else (raw.height, raw.width, channels)
        pixels = np.frombuffer(raw.data, dtype=np.uint8).reshape(shape)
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


def _message_index_entries(block: bytes, at: int, cid: int, path: Path) -> np.ndarray:
    """The (log time, offset) entries of the message index record at `at` in a chunk's index block."""
    if at < 0 or at + 15 > len(block):
        raise TelemetryFileError(f"{path}: corrupt message index of channel {cid}: outside its block")
    opcode, _length = _RECORD_PREFIX.unpack_from(block, at)
    channel_id, byte_length = _MESSAGE_INDEX_HEAD.unpack_from(block, at + 9)
    if opcode != _OP_MESSAGE_INDEX or channel_id != cid or at + 15 + byte_length > len(block):
        raise TelemetryFileError(f"{path}: corrupt message index record for channel {cid}")
    return np.frombuffer(block, dtype=_INDEX_ENTRY, count=byte_length // _INDEX_ENTRY.itemsize, offset=at + 15)
