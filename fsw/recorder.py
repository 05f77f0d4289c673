"""Every bus message to MCAP, self-describing, in LZ4 chunks flushed often enough that a crash loses
at most about `flush_interval_s` of wall time.

Structured messages are JSON with a JSON schema derived from their type (named after the Foxglove
well-known schema when their shape matches one); camera frames are foxglove.RawImage in protobuf, the
encoding Foxglove's SDK uses, with the schema embedded. Channel metadata names the message type, so
this project's replay tools decode channels back into typed messages.

The file is written by `ChunkedMcapWriter`, a lean MCAP writer made for this hot path (a run logs a
few thousand messages per simulated second): a message costs one struct pack and two appends; chunks,
indexes and the summary are written with the `mcap` package's own record classes, so the file is the
same standard, indexed MCAP that `mcap.writer.Writer` writes.

A recording carries its run. Log and publish times are mission time: the run's time plus a mission epoch
(`epoch_ns`; `mission_epoch_ns` gives the rule: a fixed 2030-01-01T00:00:00Z for simulated runs, so
that two runs stay bit-identical, and the wall-clock start for real-time runs), so viewers show a real
date; the `header.stamp_ns` and `timestamp` fields inside messages stay run time, which the summary, the
reports and re-simulation use (`fsw.telemetry_file` gives run-relative log times back). The metadata
record `run` holds the caller's run metadata (deployment, seed, ...) with the package version, the commit,
the world seed and the epoch; the attachments hold the merged deployment (with the run's parameter
overrides) and the files the run read (`RunFile`).
"""

from __future__ import annotations

import datetime
import errno
import functools
import json
import re
import struct
import time
import tomllib
import zlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import lz4.frame
import tomli_w
import zstandard
from foxglove_schemas_protobuf.RawImage_pb2 import RawImage as RawImageProto
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)
from mcap.writer import MCAP0_MAGIC
from mcap_protobuf.schema import build_file_descriptor_set

from fsw.deployment import Deployment
from fsw.messages import Message, encode_json, json_schema, type_name
from fsw.msgs.sensors import Image
from fsw.provenance import package_version, source_commit

RUN_METADATA = "run"
"""Name of the metadata record: the caller's run metadata plus version, commit, seeds and epoch."""
DEPLOYMENT_ATTACHMENT = "deployment.toml"
TOML_MEDIA_TYPE = "application/toml"
DBC_MEDIA_TYPE = "text/x-dbc"

_COMPRESSION: dict[str, Callable[[bytes], bytes] | None] = {
    "lz4": lz4.frame.compress, "zstd": zstandard.compress, "none": None}

Encoder = Callable[[Any], bytes]


def _encode_image(msg: Image) -> bytes:
    data = msg.data
    step = data.strides[0] if data.ndim >= 2 else msg.width
    image = RawImageProto(frame_id=msg.frame_id or msg.camera, width=msg.width, height=msg.height,
                          encoding=msg.encoding, step=step, data=data.tobytes())
    image.timestamp.seconds, image.timestamp.nanos = msg.timestamp.sec, msg.timestamp.nsec
    return image.SerializeToString()


RAW_IMAGE_SCHEMA = build_file_descriptor_set(RawImageProto).SerializeToString()
"""foxglove.RawImage's protobuf schema, from the light foxglove-schemas-protobuf package (the SDK, with
its WebSocket server, is needed only for `fsw run --foxglove`)."""


def epoch_text(epoch_ns: int) -> str:
    """An epoch as ISO 8601 UTC (`2030-01-01T00:00:00Z`; nanoseconds when not whole seconds)."""
    seconds, ns = divmod(epoch_ns, 1_000_000_000)
    stamp = datetime.datetime.fromtimestamp(seconds, tz=datetime.UTC).strftime("%Y-%m-%dT%H:%M:%S")
    return f"{stamp}.{ns:09d}Z" if ns else f"{stamp}Z"


@dataclass(frozen=True)
class RunFile:
    """A file the run read, to attach to its recording: attachment name, media type and content."""

    name: str
    media_type: str
    data: bytes

    @classmethod
    def read(cls, path: str | Path, media_type: str, name: str | None = None) -> RunFile:
        """The file at `path` (named by its file name unless `name` is given); ValueError if unreadable."""
        p = Path(path)
        try:
            data = p.read_bytes()
        except OSError as exc:
            raise ValueError(f"cannot attach {p} to the recording: {exc.strerror or exc}") from exc
        return cls(name or p.name, media_type, data)


def merged_deployment(deployment_toml: str, overrides: dict[str, dict[str, Any]]) -> str:
    """The deployment as it ran: its merged TOML with the run's parameter overrides written into the
    components' `params` (so the attachment alone describes every parameter)."""
    table = tomllib.loads(deployment_toml)
    for component in table.get("components", []):
        values = overrides.get(component.get("name", "")) if isinstance(component, dict) else None
        if values:
            component["params"] = {**component.get("params", {}), **values}
    return tomli_w.dumps(table)


def run_files(deployment: Deployment) -> list[RunFile]:
    """The files a deployment's components name in their parameters (after overrides): every string
    parameter that is the path of an existing file, as `files/<component>.<param>/<file name>`; a
    parameter named `scenario` as `scenario/<file name>`; and the files each component reads by name
    (a shipped FDIR table, the DBC resource: `Component.files_read`)."""
    out: list[RunFile] = []
    seen: set[Path] = set()
    for plan in deployment.plans:
        for param, value in _param_fields(plan.params):
            if not isinstance(value, str) or not value or "\0" in value or len(value) > 4096:
                continue
            path = Path(value)
            if not path.is_absolute() and deployment.source:
                path = Path(deployment.source).parent / path
            try:
                if not path.is_file():
                    continue
            except OSError:
                continue
            path = path.resolve()
            if path in seen:
                continue
            seen.add(path)
            media = TOML_MEDIA_TYPE if path.suffix == ".toml" else (
                DBC_MEDIA_TYPE if path.suffix == ".dbc" else "application/octet-stream")
            name = f"scenario/{path.name}" if param == "scenario" else f"files/{plan.entry.name}.{param}/{path.name}"
            out.append(RunFile.read(path, media, name))
    for plan in deployment.plans:
        for name, media, data in plan.cls.files_read(plan.params):
            if all(f.name != name for f in out):
                out.append(RunFile(name, media, data))
    return out


def _param_fields(params: Any) -> list[tuple[str, Any]]:
    """(name, value) of a parameter struct's fields."""
    return [(name, getattr(params, name)) for name in getattr(params, "__struct_fields__", ())]


@functools.cache
def _provenance() -> tuple[str, str]:
    """(package version, commit) of the running code, looked up once per process (git is a subprocess)."""
    return package_version(), source_commit()


@dataclass(frozen=True)
class ChannelLayout:
    """How a message type is written: schema name/encoding/data, message encoding, encoder."""

    schema_name: str
    schema_encoding: str
    schema_data: bytes
    message_encoding: str
    encode: Encoder


def channel_layout(typ: type) -> ChannelLayout:
    """Self-describing layout for a message type (shared by the MCAP recorder and the live server)."""
    if not (isinstance(typ, type) and issubclass(typ, Message)):
        raise TypeError(f"{getattr(typ, '__name__', typ)} is not a Message")
    if issubclass(typ, Image):
        return ChannelLayout(RawImageProto.DESCRIPTOR.full_name, "protobuf", RAW_IMAGE_SCHEMA, "protobuf",
                             _encode_image)
    schema = json.dumps(json_schema(typ)).encode()
    return ChannelLayout(typ.foxglove_schema or type_name(typ), "jsonschema", schema, "json", encode_json)


# A Message record's fixed part: opcode, record length, channel id, sequence, log time, publish time.
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")
_MESSAGE_FIXED = _MESSAGE_HEAD.size - 9


class ChunkedMcapWriter:
    """Writes an indexed, chunked MCAP file: header, chunks (each followed by its message indexes),
    data end, and a summary (schemas, channels, statistics, chunk and metadata indexes, summary offsets)
    with the footer's CRC. Schemas and channels are also written into the chunk that first needs them,
    as `mcap.writer.Writer` does. `compression` is "lz4", "zstd" or "none"."""

    def __init__(self, stream: IO[bytes], *, chunk_size: int = 1 << 20, compression: str = "lz4") -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"MCAP compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        self._stream = stream
        self._chunk_size = chunk_size
        self._compression_name = "" if compression == "none" else compression
        self._compress = _COMPRESSION[compression]
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_start_ns = 0
        self._chunk_end_ns = 0
        self._chunk_index: dict[int, list[tuple[int, int]]] = {}
        self._schemas: list[Schema] = []
        self._channels: list[Channel] = []
        self._chunk_indexes: list[ChunkIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._message_counts: dict[int, int] = {}
        self._message_count = 0
        self._start_ns = 0
        self._end_ns = 0
        self._chunk_count = 0
        self._offset = 0
        self._committed = 0

    @property
    def committed_offset(self) -> int:
        """End of the last complete unit written (header, metadata, or a chunk with its message indexes)."""
        return self._committed

    @property
    def pending_messages(self) -> int:
        """Messages in the chunk in progress (not yet in the file)."""
        return self._chunk_messages

    def _write(self, data: bytes) -> None:
        """Write all of `data` (a raw stream may write part of it per call); OSError on failure."""
        view = memoryview(data)
        while view:
            written = self._stream.write(view)
            if written is None or written >= len(view):
                break
            if written <= 0:
                raise OSError(errno.EIO, "the stream wrote nothing")
            view = view[written:]
        self._offset += len(data)

    def _commit(self) -> None:
        self._committed = self._offset

    def start(self, profile: str = "", library: str = "") -> None:
        self._write(MCAP0_MAGIC)
        self._write_records(Header(profile, library))
        self._commit()

    def _write_records(self, *records: Any) -> int:
        builder = RecordBuilder()
        for record in records:
            record.write(builder)
        data = builder.end()
        self._write(data)
        return len(data)

    def _append_to_chunk(self, record: Schema | Channel) -> None:
        builder = RecordBuilder()
        record.write(builder)
        self._chunk += builder.end()
        if len(self._chunk) > self._chunk_size:
            self._finish_chunk()

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        offset = self._offset
        length = self._write_records(Metadata(name=name, metadata=data))
        self._commit()
        self._metadata_indexes.append(MetadataIndex(offset=offset, length=length, name=name))

    def register_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = Schema(id=len(self._schemas) + 1, data=data, encoding=encoding, name=name)
        self._schemas.append(schema)
        self._append_to_chunk(schema)
        return schema.id

    def register_channel(self, topic: str, message_encoding: str, schema_id: int,
                         metadata: dict[str, str] | None = None) -> int:
        channel = Channel(id=len(self._channels) + 1, topic=topic, message_encoding=message_encoding,
                          metadata=dict(metadata or {}), schema_id=schema_id)
        self._channels.append(channel)
        self._append_to_chunk(channel)
        return channel.id

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        """Append one Message record to the current chunk (finished when it exceeds `chunk_size`)."""
        chunk = self._chunk
        index = self._chunk_index.get(channel_id)
        if index is None:
            index = self._chunk_index[channel_id] = []
        index.append((log_time, len(chunk)))
        chunk += _MESSAGE_HEAD.pack(Opcode.MESSAGE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time,
                                    publish_time)
        chunk += data
        if self._chunk_messages:
            if log_time < self._chunk_start_ns:
                self._chunk_start_ns = log_time
            if log_time > self._chunk_end_ns:
                self._chunk_end_ns = log_time
        else:
            self._chunk_start_ns = self._chunk_end_ns = log_time
        self._chunk_messages += 1
        if len(chunk) > self._chunk_size:
            self._finish_chunk()

    def _finish_chunk(self) -> None:
        """Write the chunk in progress and its message indexes (nothing while it holds no message). The
        chunk counts (statistics, chunk index) only once both are written; on an OSError it stays pending."""
        if not self._chunk_messages:
            return
        raw = bytes(self._chunk)
        data = self._compress(raw) if self._compress is not None else raw
        self.write_chunk(Chunk(compression=self._compression_name, data=data,
                               message_start_time=self._chunk_start_ns, message_end_time=self._chunk_end_ns,
                               uncompressed_crc=zlib.crc32(raw), uncompressed_size=len(raw)),
                         self._chunk_index)
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_index = {}

    def write_chunk(self, chunk: Chunk, message_index: dict[int, list[tuple[int, int]]]) -> None:
        """Write a built chunk and its message indexes ((log time, offset in the uncompressed chunk) per
        channel), then count it in the summary. `fsw recover` copies the chunks it keeps with this."""
        chunk_offset = self._offset
        chunk_length = self._write_records(chunk)
        index_start = self._offset
        offsets: dict[int, int] = {}
        builder = RecordBuilder()
        for channel_id, records in message_index.items():
            offsets[channel_id] = index_start + builder.count
            MessageIndex(channel_id=channel_id, records=records).write(builder)
        index_data = builder.end()
        self._write(index_data)
        self._commit()
        counts = self._message_counts
        messages = 0
        for channel_id, records in message_index.items():
            counts[channel_id] = counts.get(channel_id, 0) + len(records)
            messages += len(records)
        self._chunk_indexes.append(ChunkIndex(
            message_start_time=chunk.message_start_time, message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_offset, chunk_length=chunk_length, message_index_offsets=offsets,
            message_index_length=len(index_data), compression=chunk.compression,
            compressed_size=len(chunk.data), uncompressed_size=chunk.uncompressed_size))
        if messages:
            if self._message_count:
                self._start_ns = min(self._start_ns, chunk.message_start_time)
                self._end_ns = max(self._end_ns, chunk.message_end_time)
            else:
                self._start_ns, self._end_ns = chunk.message_start_time, chunk.message_end_time
        self._message_count += messages
        self._chunk_count += 1

    def add_schema_record(self, schema: Schema, *, write: bool) -> None:
        """Add a schema with its own id to the summary; `write`: also into the data section, outside any
        chunk (for `fsw recover`, when the chunk that held it was lost)."""
        if write:
            self._write_records(schema)
            self._commit()
        self._schemas.append(schema)

    def add_channel_record(self, channel: Channel, *, write: bool) -> None:
        """Add a channel with its own id to the summary (see `add_schema_record`)."""
        if write:
            self._write_records(channel)
            self._commit()
        self._channels.append(channel)

    def add_attachment(self, attachment: Attachment) -> None:
        """Write an attachment record (with its CRC) and index it."""
        offset = self._offset
        length = self._write_records(attachment)
        self._commit()
        self._attachment_indexes.append(AttachmentIndex(
            offset=offset, length=length, log_time=attachment.log_time, create_time=attachment.create_time,
            data_size=len(attachment.data), name=attachment.name, media_type=attachment.media_type))

    def flush(self) -> None:
        """Finish the chunk in progress and flush the stream."""
        self._finish_chunk()
        self._stream.flush()

    def discard_pending(self) -> int:
        """Drop the chunk in progress (after a failed write); returns how many messages it held."""
        dropped = self._chunk_messages
        self._chunk = bytearray()
        self._chunk_messages = 0
        self._chunk_index = {}
        return dropped

    def rollback(self) -> bool:
        """Cut the stream back to the last complete unit (a failed write may have left part of a record);
        False when the stream cannot be cut (not seekable, or the cut itself failed)."""
        try:
            if not self._stream.seekable():
                return False
            self._stream.seek(self._committed)
            self._stream.truncate(self._committed)
        except (OSError, ValueError):
            return False
        self._offset = self._committed
        return True

    @property
    def chunk_count(self) -> int:
        """Chunks written completely (with their message indexes)."""
        return self._chunk_count

    @property
    def message_count(self) -> int:
        """Messages in the chunks written completely."""
        return self._message_count

    def finish(self) -> None:
        """Write the last chunk, the summary and the footer (the stream is left open)."""
        self._finish_chunk()
        self.write_summary()

    def write_summary(self) -> None:
        """Write data end, the summary of the complete chunks, the footer and the closing magic."""
        self._write_records(DataEnd(0))
        summary_start = self._offset
        builder = RecordBuilder()
        groups: list[SummaryOffset] = []
        statistics = Statistics(
            attachment_count=len(self._attachment_indexes), channel_count=len(self._channels),
            channel_message_counts=self._message_counts, chunk_count=self._chunk_count,
            message_count=self._message_count, message_end_time=self._end_ns, message_start_time=self._start_ns,
            metadata_count=len(self._metadata_indexes), schema_count=len(self._schemas))
        for opcode, records in ((Opcode.SCHEMA, self._schemas), (Opcode.CHANNEL, self._channels),
                                (Opcode.STATISTICS, [statistics]), (Opcode.CHUNK_INDEX, self._chunk_indexes),
                                (Opcode.ATTACHMENT_INDEX, self._attachment_indexes),
                                (Opcode.METADATA_INDEX, self._metadata_indexes)):
            group_start = builder.count
            for record in records:
                record.write(builder)
            groups.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + group_start,
                                        group_length=builder.count - group_start))
        summary_offset_start = summary_start + builder.count
        for group in groups:
            group.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_records(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                   summary_crc=crc))
        self._write(MCAP0_MAGIC)
        self._stream.flush()


class McapRecorder:
    """Taps a bus and logs each message with its header stamp as log time.

    The recorder owns its errors and never raises into `record()` (the publishing component). A message
    it cannot encode or give a channel is lost: counted in `lost` and `errors[kind]` ("encode",
    "channel"), with the first such error per kind in `error_details`. A failed write (OSError: ENOSPC,
    EIO...) is fatal for the file: `failure` is set to one line naming the path and the OS error,
    `on_failure(failure)` is called once, the messages of the chunk being written and every later message
    are lost (kind "write"), and the file is cut back to its last complete chunk. Messages after `close()`
    are lost too (kind "after_close"). `close()` then writes the summary if it fits, or leaves the file
    recoverable (`fsw recover`) and says so in `failure`. Always `lost == sum(errors.values())`.
    """

    def __init__(self, output: str | Path | IO[bytes], *, compression: str = "lz4", chunk_size: int = 1 << 20,
                 flush_interval_s: float = 1.0, exclude: list[str] | None = None,
                 metadata: dict[str, str] | None = None, wall_clock: Callable[[], float] = time.monotonic,
                 on_failure: Callable[[str], None] | None = None, epoch_ns: int = 0,
                 attachments: Sequence[RunFile] = (), world_seed: int | None = None) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"recorder compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        if not isinstance(epoch_ns, int) or not 0 <= epoch_ns < 1 << 63:
            raise ValueError(f"recorder epoch_ns must be an integer in [0, 2**63), got {epoch_ns!r}")
        self.epoch_ns = epoch_ns
        self._file: IO[bytes] | None = None
        if isinstance(output, (str, Path)):
            self.path = str(output)
            # Unbuffered: a chunk is in the file (and survives a SIGKILL) once its write returns, and a
            # write error belongs to the chunk being written, not to bytes buffered earlier.
            self._file = open(output, "wb", buffering=0)  # noqa: SIM115 (closed in close())
            stream: IO[bytes] = self._file
        else:
            name = getattr(output, "name", None)
            self.path = name if isinstance(name, str) else f"<{type(output).__name__}>"
            stream = output
        self._on_failure = on_failure
        self._writer = ChunkedMcapWriter(stream, chunk_size=chunk_size, compression=compression)
        self._channels: dict[tuple[str, type], tuple[int, Encoder]] = {}
        self._by_topic: dict[str, tuple[type, int, Encoder]] = {}
        self._schemas: dict[type, int] = {}
        self._exclude = [re.compile(p) for p in exclude or []]
        self._excluded_topics: dict[str, bool] = {}
        self._flush_interval = flush_interval_s
        self._wall = wall_clock
        self._last_flush = wall_clock()
        self.logged = 0
        self.skipped = 0
        self.lost = 0
        self.errors: dict[str, int] = {}
        self.error_details: dict[str, str] = {}
        self.failure: str | None = None
        self.finalised = False
        self.closed = False
        self._cut_back = True
        try:
            self._writer.start(profile="", library=f"rover-fsw {package_version()}")
            if metadata is not None or epoch_ns or attachments or world_seed is not None:
                self._writer.add_metadata(RUN_METADATA, {**(metadata or {}),
                                                         **self._recording_metadata(world_seed)})
            for item in self._attachments(metadata or {}, attachments):
                self._writer.add_attachment(Attachment(log_time=epoch_ns, create_time=epoch_ns, name=item.name,
                                                       media_type=item.media_type, data=item.data))
        except OSError as exc:
            self._fail(exc)

    def _recording_metadata(self, world_seed: int | None) -> dict[str, str]:
        """Which code recorded the run, with which seeds, and the epoch its log times start at."""
        version, commit = _provenance()
        out = {"fsw_version": version, "commit": commit, "epoch_ns": str(self.epoch_ns),
               "epoch_utc": epoch_text(self.epoch_ns),
               "time_base": "log time = epoch + run time; message stamps are run time"}
        if world_seed is not None:
            out["world_seed"] = str(world_seed)
        return out

    @staticmethod
    def _attachments(run: dict[str, str], extra: Sequence[RunFile]) -> list[RunFile]:
        """The merged deployment (when the run metadata holds it), then the given files, each name once."""
        out: list[RunFile] = []
        if run.get("deployment_toml"):
            try:
                overrides = json.loads(run.get("overrides") or "{}")
                text = merged_deployment(run["deployment_toml"], overrides if isinstance(overrides, dict) else {})
            except (ValueError, TypeError, tomllib.TOMLDecodeError):
                text = run["deployment_toml"]
            out.append(RunFile(DEPLOYMENT_ATTACHMENT, TOML_MEDIA_TYPE, text.encode()))
        names = {f.name for f in out}
        for item in extra:
            if item.name not in names:
                names.add(item.name)
                out.append(item)
        return out

    def record(self, topic: str, msg: Any) -> None:
        """Bus tap: log one message (skipping excluded topics, counting every message it cannot write)."""
        if self.closed or self.failure is not None:
            self._lose("after_close" if self.closed else "write", 1, topic, "")
            return
        accepted = False
        try:
            typ = type(msg)
            channel = self._by_topic.get(topic)
            if channel is None or channel[0] is not typ:
                if self._is_excluded(topic):
                    self.skipped += 1
                    return
                channel = self._channel_for(topic, typ, msg)
                if channel is None:
                    return
            try:
                data = channel[2](msg)
                header = msg.header
                stamp = header.stamp_ns
                sequence = header.seq & 0xFFFFFFFF
            except Exception as exc:
                self._lose("encode", 1, topic, f"{type(exc).__name__}: {exc}")
                return
            self.logged += 1
            accepted = True
            stamp += self.epoch_ns
            self._writer.add_message(channel[1], stamp, data, stamp, sequence)
            if not self.logged & 0xFF:
                now = self._wall()
                if now - self._last_flush >= self._flush_interval:
                    self._writer.flush()
                    self._last_flush = now
        except OSError as exc:
            if not accepted:
                self._lose("write", 1, topic, "")
            self._fail(exc)

    @property
    def messages_in_file(self) -> int:
        """Messages in complete chunks already written (the rest of `logged` is in the chunk in progress)."""
        return self._writer.message_count

    def _lose(self, kind: str, count: int, topic: str, detail: str) -> None:
        """Count `count` messages lost for `kind`, keeping the first detail of each kind."""
        self.lost += count
        self.errors[kind] = self.errors.get(kind, 0) + count
        if kind not in self.error_details and (detail or topic):
            self.error_details[kind] = f"{topic}: {detail}" if detail else topic

    def _fail(self, exc: OSError) -> None:
        """The file failed: drop the chunk in progress, cut the file back to its last complete chunk, and
        report once (`failure`, `on_failure`)."""
        dropped = self._writer.discard_pending()
        if dropped:
            self.logged -= dropped
            self._lose("write", dropped, "", "")
        self._cut_back = self._cut_back and self._writer.rollback()
        if self.failure is not None:
            return
        self.failure = f"telemetry {self.path}: {_os_error_text(exc)}"
        self.error_details.setdefault("write", self.failure)
        if self._on_failure is not None:
            try:
                self._on_failure(self.failure)
            except Exception as callback_exc:  # the recorder still must not raise into the publisher
                self.error_details["on_failure"] = f"{type(callback_exc).__name__}: {callback_exc}"

    def _is_excluded(self, topic: str) -> bool:
        excluded = self._excluded_topics.get(topic)
        if excluded is None:
            excluded = any(p.search(topic) for p in self._exclude)
            self._excluded_topics[topic] = excluded
        return excluded

    def _channel_for(self, topic: str, typ: type, msg: Any) -> tuple[type, int, Encoder] | None:
        """The channel of (topic, type), registered on first use; None (counted lost) if that fails."""
        channel = self._channels.get((topic, typ))
        if channel is None:
            try:
                channel = self._register(topic, typ, getattr(getattr(msg, "header", None), "source", ""))
            except OSError:
                raise
            except Exception as exc:
                self._lose("channel", 1, topic, f"{type(exc).__name__}: {exc}")
                return None
        entry = (typ, *channel)
        self._by_topic[topic] = entry
        return entry

    def _register(self, topic: str, typ: type, source: str = "") -> tuple[int, Encoder]:
        layout = channel_layout(typ)
        schema_id = self._schemas.get(typ)
        if schema_id is None:
            schema_id = self._writer.register_schema(layout.schema_name, layout.schema_encoding, layout.schema_data)
            self._schemas[typ] = schema_id
        metadata = {"fsw_type": type_name(typ), "source": source if isinstance(source, str) else "",
                    "nondeterministic": "true" if getattr(typ, "nondeterministic", False) else "false"}
        if self.epoch_ns:
            # Each channel names the epoch of its log times: channel records sit in CRC-checked chunks and
            # in the summary, so a reader finds it even when the (unchecked) metadata record is damaged.
            metadata["epoch_ns"] = str(self.epoch_ns)
        channel_id = self._writer.register_channel(topic, layout.message_encoding, schema_id, metadata)
        self._channels[(topic, typ)] = (channel_id, layout.encode)
        return channel_id, layout.encode

    def flush(self) -> None:
        """Write the chunk in progress (a failure is recorded, not raised)."""
        if self.closed or self.failure is not None:
            return
        try:
            self._writer.flush()
        except OSError as exc:
            self._fail(exc)

    def close(self) -> None:
        """Finish the file (last chunk, summary, index) as far as it can; never raises an OSError. Safe to
        call twice. After a failure, the summary of the complete chunks is written if it fits; if not, the
        file is left cut at its last complete chunk for `fsw recover`, and `failure` says which."""
        if self.closed:
            return
        self.closed = True
        if self.failure is None:
            try:
                self._writer.finish()
                self.finalised = True
            except OSError as exc:
                self._fail(exc)
        if not self.finalised and self._cut_back:
            self._finish_after_failure()
        elif not self.finalised:
            self.failure = (f"{self.failure}; not finalised, and the file could not be cut back to its last "
                            f"complete chunk: `fsw recover {self.path}` keeps the complete chunks")
        if self._file is not None:
            try:
                self._file.close()
            except OSError as exc:
                self._fail(exc)

    def _finish_after_failure(self) -> None:
        """The file is cut at its last complete chunk: write the summary of what it holds, if it fits."""
        kept = (f"{self._writer.message_count} messages in {self._writer.chunk_count} chunks kept, "
                f"{self.lost} lost")
        try:
            self._writer.write_summary()
            self.finalised = True
            self.failure = f"{self.failure}; finalised with {kept}"
        except OSError as exc:
            self._writer.rollback()
            self.failure = (f"{self.failure}; summary not written ({_os_error_text(exc)}): {kept}; the file "
                            f"is recoverable with `fsw recover {self.path}`")


def _os_error_text(exc: OSError) -> str:
    """`[Errno 28] No space left on device`: the OS error without the file name (the caller names it)."""
    if exc.errno is not None and exc.strerror:
        return f"[Errno {exc.errno}] {exc.strerror}"
    return f"{type(exc).__name__}: {exc}"
