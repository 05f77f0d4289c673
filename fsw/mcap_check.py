"""`fsw check FILE.mcap`: read a recording as an outside tool would — the plain `mcap` library (and
`mcap-protobuf-support` for protobuf images), none of this project's decoding — and print what it
decodes: every channel with its message encoding, schema name and encoding, and message count; that
JSON messages parse and hold what their channel's JSON schema says; that images carry the fields of
Foxglove's RawImage or CompressedImage. Exit 0 when every channel decodes from its own schema, 1 when
not (a channel that is not self-describing, a message that does not parse or does not fit its schema,
an image without its fields, a file cut short).

JSON schemas are checked for the parts a viewer relies on: `type`, `properties`, `required`, `items`,
`enum`, `additionalProperties`, `anyOf`/`oneOf`, and local `$ref`s into `$defs`/`definitions`. Every
message is parsed and counted; the first `SAMPLE` of each channel and one in `STRIDE` after them are
checked against the schema (a 280 s run holds half a million messages), long arrays by their first and
last `ARRAY_ENDS` items.
"""

from __future__ import annotations

import json
import sys
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.reader import NonSeekingReader, make_reader

SELF_DESCRIBING = frozenset({"jsonschema", "protobuf", "ros1msg", "ros2msg", "ros2idl", "flatbuffer"})
"""Schema encodings a generic MCAP tool knows how to decode with (MCAP's well-known encodings)."""
SAMPLE = 1000
STRIDE = 10
ARRAY_ENDS = 32
RAW_IMAGE_FIELDS = ("timestamp", "frame_id", "width", "height", "encoding", "step", "data")
COMPRESSED_IMAGE_FIELDS = ("timestamp", "frame_id", "format", "data")
IMAGE_SCHEMAS = {"foxglove.RawImage": RAW_IMAGE_FIELDS, "foxglove.CompressedImage": COMPRESSED_IMAGE_FIELDS}
MAX_PROBLEMS_SHOWN = 3
_JSON_TYPES: dict[str, tuple[type, ...]] = {"object": (dict,), "array": (list,), "string": (str,),
                                           "boolean": (bool,), "null": (type(None),)}


@dataclass
class ChannelCheck:
    """What was found on one channel."""

    topic: str
    message_encoding: str
    schema_name: str
    schema_encoding: str
    count: int = 0
    checked: int = 0
    problems: list[str] = field(default_factory=list)
    problem_count: int = 0

    def problem(self, text: str) -> None:
        self.problem_count += 1
        if len(self.problems) < MAX_PROBLEMS_SHOWN:
            self.problems.append(text)

    def line(self) -> str:
        schema = f"{self.schema_name or '(no schema)'} ({self.schema_encoding or 'none'})"
        what = f"{self.count} messages"
        if self.checked:
            what += f", {self.checked} checked against the schema"
        status = "OK" if not self.problem_count else f"{self.problem_count} problems: {'; '.join(self.problems)}"
        return f"  {self.topic}  {self.message_encoding}  {schema}  {what}  {status}"


def _sampled(count: int) -> bool:
    """Whether the `count`-th message of a channel is checked against its schema."""
    return count <= SAMPLE or count % STRIDE == 0


def schema_problem(value: Any, schema: Any, root: dict[str, Any], where: str = "$", depth: int = 0) -> str | None:
    """The first way `value` breaks `schema` (a JSON-schema subset, see the module docstring), or None."""
    if depth > 64 or not isinstance(schema, dict):
        return None
    if value is None and schema.get("nullable") is True:
        return None
    ref = schema.get("$ref")
    if isinstance(ref, str):
        target = _resolve_ref(ref, root)
        if target is None:
            return f"{where}: unresolvable $ref {ref!r}"
        return schema_problem(value, target, root, where, depth + 1)
    for key in ("anyOf", "oneOf"):
        options = schema.get(key)
        if isinstance(options, list) and options:
            first: str | None = None
            for option in options:
                problem = schema_problem(value, option, root, where, depth + 1)
                if problem is None:
                    break
                first = first or problem
            else:
                return first
    kinds = schema.get("type")
    if kinds is not None:
        allowed = kinds if isinstance(kinds, list) else [kinds]
        if not any(_is_type(value, kind) for kind in allowed):
            return f"{where}: expected {'/'.join(map(str, allowed))}, got {type(value).__name__}"
    enum = schema.get("enum")
    if isinstance(enum, list) and value not in enum:
        return f"{where}: {value!r} is not one of {enum}"
    if isinstance(value, dict):
        for name in schema.get("required", []) or []:
            if name not in value:
                return f"{where}: missing required field {name!r}"
        properties = schema.get("properties", {})
        properties = properties if isinstance(properties, dict) else {}
        others = schema.get("additionalProperties")
        for name, item in value.items():
            sub = properties.get(name, others)
            found_problem = schema_problem(item, sub, root, f"{where}.{name}", depth + 1)
            if found_problem:
                return found_problem
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        for i in _array_sample(len(value)):
            found_problem = schema_problem(value[i], schema["items"], root, f"{where}[{i}]", depth + 1)
            if found_problem:
                return found_problem
    return None


def _array_sample(length: int) -> range | list[int]:
    """Indexes of an array's items to check: all of a short one; the first and last `ARRAY_ENDS` of a long
    one (a hazard map or a depth image holds tens of thousands of numbers)."""
    if length <= 2 * ARRAY_ENDS:
        return range(length)
    return [*range(ARRAY_ENDS), *range(length - ARRAY_ENDS, length)]


def _is_type(value: Any, kind: str) -> bool:
    if kind == "integer":
        whole = isinstance(value, int) and not isinstance(value, bool)
        return whole or (isinstance(value, float) and value.is_integer())
    if kind == "number":
        return isinstance(value, int | float) and not isinstance(value, bool)
    return isinstance(value, _JSON_TYPES.get(kind, (object,)))


def _resolve_ref(ref: str, root: dict[str, Any]) -> Any:
    if not ref.startswith("#"):
        return None
    node: Any = root
    for part in ref[1:].split("/"):
        if not part:
            continue
        if not isinstance(node, dict) or part not in node:
            return None
        node = node[part]
    return node


class RecordingCheck:
    """Reads one recording with the plain mcap library and collects what it decodes."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.channels: dict[int, ChannelCheck] = {}
        self.schemas: dict[int, tuple[str, str, Any]] = {}
        self.file_problems: list[str] = []
        self.metadata: list[str] = []
        self.attachments: list[str] = []
        self.finalised = True
        self._proto: Any = None
        self._proto_decoders: dict[int, Any] = {}

    def _messages(self) -> Iterator[tuple[Any, Any, Any]]:
        """Every message; a file without a readable summary (cut short) is scanned forward and said so."""
        with self.path.open("rb") as f:
            try:
                reader = make_reader(f)
                summary = reader.get_summary()
            except Exception as exc:  # whatever the library makes of a damaged file
                summary = None
                self.file_problems.append(f"no readable summary ({type(exc).__name__}): not finalised?")
            if summary is not None:
                self.metadata = [m.name for m in reader.iter_metadata()]
                self.attachments = [a.name for a in reader.iter_attachments()]
                f.seek(0)
                yield from make_reader(f).iter_messages(log_time_order=False)
                return
            self.finalised = False
            f.seek(0)
            try:
                yield from NonSeekingReader(f).iter_messages(log_time_order=False)
            except Exception as exc:
                self.file_problems.append(f"stopped at a damaged or cut record ({type(exc).__name__}: {exc})")

    def run(self) -> None:
        for schema, channel, message in self._messages():
            check = self.channels.get(channel.id)
            if check is None:
                check = self.channels[channel.id] = ChannelCheck(
                    channel.topic, channel.message_encoding, schema.name if schema else "",
                    schema.encoding if schema else "")
                if check.schema_encoding not in SELF_DESCRIBING:
                    check.problem(f"schema encoding {check.schema_encoding or 'none'!r} is not self-describing")
            check.count += 1
            if channel.message_encoding == "json":
                self._check_json(check, schema, message.data)
            elif check.schema_name in IMAGE_SCHEMAS and _sampled(check.count):
                self._check_image(check, schema, channel, message)

    def _check_json(self, check: ChannelCheck, schema: Any, data: bytes) -> None:
        try:
            value = json.loads(data)
        except (ValueError, UnicodeDecodeError) as exc:
            check.problem(f"message {check.count} does not parse as JSON: {exc}")
            return
        if not _sampled(check.count) or schema is None or schema.encoding != "jsonschema":
            return
        parsed = self.schemas.get(schema.id)
        if parsed is None:
            try:
                parsed = self.schemas[schema.id] = (schema.name, schema.encoding, json.loads(schema.data))
            except (ValueError, UnicodeDecodeError) as exc:
                check.problem(f"schema {schema.name!r} does not parse as JSON: {exc}")
                return
        root = parsed[2] if isinstance(parsed[2], dict) else {}
        check.checked += 1
        problem = schema_problem(value, root, root)
        if problem is not None:
            check.problem(f"message {check.count} does not fit schema {schema.name!r}: {problem}")

    def _check_image(self, check: ChannelCheck, schema: Any, channel: Any, message: Any) -> None:
        if channel.message_encoding != "protobuf":
            check.problem(f"image channel with message encoding {channel.message_encoding!r}")
            return
        decoder = self._proto_decoders.get(schema.id)
        if decoder is None:
            from mcap_protobuf.decoder import DecoderFactory

            self._proto = self._proto or DecoderFactory()
            decoder = self._proto_decoders[schema.id] = self._proto.decoder_for("protobuf", schema)
        try:
            image = decoder(message.data)
        except Exception as exc:  # a protobuf decode error, whatever its class
            check.problem(f"message {check.count} does not decode as {schema.name}: {exc}")
            return
        check.checked += 1
        fields = IMAGE_SCHEMAS[check.schema_name]
        absent = [name for name in fields if not hasattr(image, name)]
        if absent:
            check.problem(f"message {check.count} lacks {', '.join(absent)}")
        elif check.schema_name == "foxglove.RawImage" and len(image.data) != image.step * image.height:
            check.problem(f"message {check.count}: {len(image.data)} data bytes, step x height = "
                          f"{image.step * image.height}")

    @property
    def passed(self) -> bool:
        return not self.file_problems and all(not c.problem_count for c in self.channels.values())

    def lines(self) -> list[str]:
        total = sum(c.count for c in self.channels.values())
        names = {(c.schema_name, c.schema_encoding) for c in self.channels.values()}
        out = [f"{self.path}: {len(self.channels)} channels, {len(names)} schemas, {total} messages"
               + (f"; metadata {', '.join(self.metadata)}" if self.metadata else "")
               + (f"; {len(self.attachments)} attachments ({', '.join(self.attachments)})" if self.attachments else "")]
        out += [c.line() for c in sorted(self.channels.values(), key=lambda c: c.topic)]
        out += [f"  file: {p}" for p in self.file_problems]
        bad = [c.topic for c in self.channels.values() if c.problem_count]
        if self.passed:
            out.append("OK: every channel decodes from its own schema (read with the mcap library only)")
        else:
            out.append(f"FAILED: {len(bad)} channels with problems" + (f" ({', '.join(sorted(bad))})" if bad else "")
                       + (f"; {'; '.join(self.file_problems)}" if self.file_problems else ""))
        return out


def check_file(path: Path) -> int:
    """Print what the recording decodes; 0 when everything does, 1 when not."""
    check = RecordingCheck(Path(path))
    check.run()
    for line in check.lines():
        print(line)
    sys.stdout.flush()
    return 0 if check.passed else 1
