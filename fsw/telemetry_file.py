"""Reading recorded telemetry back: channels, run metadata, typed messages; damaged files recovered.

A file whose writer was killed has no summary section: it is read with the non-seeking reader up to its
last complete chunk, and `recovered` / `stopped_reason` say how much was read. A file that is not MCAP,
or is corrupt from the start, raises TelemetryFileError with a one-line reason.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from mcap.exceptions import McapError
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

from fsw.messages import Header, Message, decode_json
from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import Image

MCAP_MAGIC = b"\x89MCAP0\r\n"
_ALLOWED_TYPE_PREFIXES = ("fsw.", "bus.", "components.", "fdir.", "hil_sim.")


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
        self._types: dict[int, type[Message] | None] = {}
        self.seekable = self._has_summary()

    def _has_summary(self) -> bool:
        try:
            with self.path.open("rb") as f:
                return make_reader(f).get_summary() is not None
        except (McapError, ValueError, EOFError, OSError, AssertionError, KeyError, IndexError):
            return False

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

    def iter_raw(self, topics: set[str] | None = None, start_ns: int | None = None,
                 end_ns: int | None = None) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
        """Messages in log-time order (file order for recovered files), filtered by topic and time."""
        self.stats = ReadStats(recovered=not self.seekable)
        with self.path.open("rb") as f:
            if self.seekable:
                reader: Any = make_reader(f)
                source = reader.iter_messages(topics=list(topics) if topics else None, starting_at=start_ns,
                                              ending_before=end_ns, log_time_order=True)
            else:
                reader = NonSeekingReader(f)
                source = reader.iter_messages(log_time_order=False)
            try:
                for schema, channel, message in source:
                    if topics and channel.topic not in topics:
                        continue
                    if start_ns is not None and message.log_time < start_ns:
                        continue
                    if end_ns is not None and message.log_time >= end_ns:
                        continue
                    self.stats.messages += 1
                    yield schema, channel, message
            except Exception as exc:
                if self.seekable:
                    raise TelemetryFileError(f"{self.path}: corrupt: {exc}") from exc
                self.stats.stopped_reason = f"{type(exc).__name__}: {exc}"

    def decode(self, schema: Schema | None, channel: Channel, message: McapMessage) -> Message | None:
        """The typed message (None for channels of types this project does not know)."""
        typ = self._types.get(channel.id, Message)
        if typ is Message:
            name = channel.metadata.get("fsw_type", "")
            typ = message_type(name) if name else None
            self._types[channel.id] = typ
        if typ is None:
            return None
        if channel.message_encoding == "protobuf" and issubclass(typ, Image):
            return self._decode_image(schema, channel, message)
        return decode_json(message.data, typ, where=channel.topic)

    def _decode_image(self, schema: Schema | None, channel: Channel, message: McapMessage) -> Image:
        decoder = self._proto_decoders.get(channel.id)
        if decoder is None:
            decoder = self._proto.decoder_for("protobuf", schema)
            if decoder is None:
                raise TelemetryFileError(f"{channel.topic}: no protobuf decoder for schema")
            self._proto_decoders[channel.id] = decoder
        raw = decoder(message.data)
        channels = 1 if raw.encoding == "mono8" else 3
        shape = (raw.height, raw.width) if channels == 1 else (raw.height, raw.width, channels)
        data = np.frombuffer(raw.data, dtype=np.uint8).reshape(shape)
        return Image(header=Header(seq=message.sequence, stamp_ns=message.log_time,
                                   source=channel.metadata.get("source", "")),
                     timestamp=Time(sec=raw.timestamp.seconds, nsec=raw.timestamp.nanos), frame_id=raw.frame_id,
                     camera=channel.metadata.get("camera", raw.frame_id), width=raw.width, height=raw.height,
                     encoding=raw.encoding, data=data, frame_index=message.sequence)

    def iter_messages(self, topics: set[str] | None = None, start_ns: int | None = None,
                      end_ns: int | None = None) -> Iterator[tuple[str, int, Message]]:
        """(topic, log time, typed message), skipping channels of unknown types."""
        for schema, channel, message in self.iter_raw(topics, start_ns, end_ns):
            msg = self.decode(schema, channel, message)
            if msg is not None:
                yield channel.topic, message.log_time, msg
