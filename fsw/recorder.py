"""Every bus message to MCAP, self-describing, in LZ4 chunks flushed often enough that a crash loses
at most about `flush_interval_s` of wall time.

Structured messages are JSON with a JSON schema derived from their type (named after the Foxglove
well-known schema when their shape matches one); camera frames are foxglove.RawImage in protobuf, the
encoding Foxglove's SDK uses, with the schema embedded. Channel metadata names the message type, so
this project's replay tools decode channels back into typed messages.
"""

from __future__ import annotations

import json
import re
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, Any

import foxglove.messages as fgm
from mcap.writer import CompressionType, Writer

from fsw.messages import Message, encode_json, json_schema, type_name
from fsw.msgs.sensors import Image

_COMPRESSION = {"lz4": CompressionType.LZ4, "zstd": CompressionType.ZSTD, "none": CompressionType.NONE}

Encoder = Callable[[Any], bytes]


def _encode_image(msg: Image) -> bytes:
    data = msg.data
    step = data.strides[0] if data.ndim >= 2 else msg.width
    return fgm.RawImage(timestamp=fgm.Timestamp(sec=msg.timestamp.sec, nsec=msg.timestamp.nsec),
                        frame_id=msg.frame_id or msg.camera, width=msg.width, height=msg.height,
                        encoding=msg.encoding, step=step, data=data.tobytes()).encode()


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
        fg = fgm.RawImage.get_schema()
        return ChannelLayout(fg.name, fg.encoding, fg.data, "protobuf", _encode_image)
    schema = json.dumps(json_schema(typ)).encode()
    return ChannelLayout(typ.foxglove_schema or type_name(typ), "jsonschema", schema, "json", encode_json)


class McapRecorder:
    """Taps a bus and logs each message with its header stamp as log time."""

    def __init__(self, output: str | Path | IO[bytes], *, compression: str = "lz4", chunk_size: int = 1 << 20,
                 flush_interval_s: float = 1.0, exclude: list[str] | None = None,
                 metadata: dict[str, str] | None = None, wall_clock: Callable[[], float] = time.monotonic) -> None:
        if compression not in _COMPRESSION:
            raise ValueError(f"recorder compression must be one of {', '.join(_COMPRESSION)}, got {compression!r}")
        self._file: IO[bytes] | None = None
        if isinstance(output, (str, Path)):
            self._file = open(output, "wb")  # noqa: SIM115 (closed in close())
            stream: IO[bytes] = self._file
        else:
            stream = output
        self._writer = Writer(stream, chunk_size=chunk_size, compression=_COMPRESSION[compression])
        self._writer.start(profile="", library="rover-fsw")
        if metadata:
            self._writer.add_metadata("run", metadata)
        self._channels: dict[tuple[str, type], tuple[int, Encoder]] = {}
        self._schemas: dict[type, int] = {}
        self._exclude = [re.compile(p) for p in exclude or []]
        self._excluded_topics: dict[str, bool] = {}
        self._flush_interval = flush_interval_s
        self._wall = wall_clock
        self._last_flush = wall_clock()
        self.logged = 0
        self.skipped = 0
        self.errors: dict[str, str] = {}
        self.closed = False

    def record(self, topic: str, msg: Any) -> None:
        """Bus tap: log one message (skipping excluded topics, counting encoding failures)."""
        if self.closed:
            return
        excluded = self._excluded_topics.get(topic)
        if excluded is None:
            excluded = any(p.search(topic) for p in self._exclude)
            self._excluded_topics[topic] = excluded
        if excluded:
            self.skipped += 1
            return
        key = (topic, type(msg))
        channel = self._channels.get(key)
        try:
            if channel is None:
                channel = self._register(topic, type(msg), msg.header.source)
            channel_id, encoder = channel
            data = encoder(msg)
        except Exception as exc:
            self.errors[topic] = f"{type(exc).__name__}: {exc}"
            self.skipped += 1
            return
        header = msg.header
        self._writer.add_message(channel_id, log_time=header.stamp_ns, data=data, publish_time=header.stamp_ns,
                                 sequence=header.seq & 0xFFFFFFFF)
        self.logged += 1
        if self.logged % 256 == 0:
            now = self._wall()
            if now - self._last_flush >= self._flush_interval:
                self._writer.flush()
                self._last_flush = now

    def _register(self, topic: str, typ: type, source: str = "") -> tuple[int, Encoder]:
        layout = channel_layout(typ)
        schema_id = self._schemas.get(typ)
        if schema_id is None:
            schema_id = self._writer.register_schema(layout.schema_name, layout.schema_encoding, layout.schema_data)
            self._schemas[typ] = schema_id
        metadata = {"fsw_type": type_name(typ), "source": source,
                    "nondeterministic": "true" if getattr(typ, "nondeterministic", False) else "false"}
        channel_id = self._writer.register_channel(topic, layout.message_encoding, schema_id, metadata)
        self._channels[(topic, typ)] = (channel_id, layout.encode)
        return channel_id, layout.encode

    def flush(self) -> None:
        self._writer.flush()

    def close(self) -> None:
        """Finish the file (summary and index). Safe to call twice."""
        if self.closed:
            return
        self.closed = True
        self._writer.finish()
        if self._file is not None:
            self._file.close()
