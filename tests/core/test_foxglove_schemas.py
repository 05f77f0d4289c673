"""Foxglove-exact channels: every JSON channel of a real run has a self-contained schema that its messages
validate against, every channel named after a Foxglove schema also validates against Foxglove's official
definition (tests/core/data/foxglove_schemas, see SOURCE.md), and the schemas keep to what the JSON-schema
parser of Foxglove Studio and Lichtblick accepts."""

from __future__ import annotations

import importlib
import json
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

import foxglove.messages as fgm
import jsonschema
import msgspec
import numpy as np
import pytest
from google.protobuf import descriptor_pb2
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory

from fsw.messages import Message, encode_json, json_schema
from fsw.msgs.foxglove import (
    ArrowPrimitive,
    CubePrimitive,
    KeyValuePair,
    ModelPrimitive,
    SceneEntity,
    SceneEntityDeletion,
    SceneUpdate,
    TextPrimitive,
    Time,
)
from fsw.msgs.sensors import Image
from fsw.recorder import channel_layout

OFFICIAL = Path(__file__).parent / "data" / "foxglove_schemas"
FSW = Path(sys.executable).parent / "fsw"
RUN_ARGS = ["run", "--scenario", "default", "--duration", "10", "--no-progress"]
MESSAGE_MODULES = ["fsw.msgs.core", "fsw.msgs.fdir", "fsw.msgs.foxglove", "fsw.msgs.mission", "fsw.msgs.nav",
                   "fsw.msgs.sensors", "fsw.msgs.vehicle", "components.safeguard.messages",
                   "components.modes.messages", "components.camera.component", "hil_sim.truth"]


def _nullable_type(validator: Any, types: Any, instance: Any, schema: dict[str, Any]) -> Iterator[Any]:
    """`type`, except that null is allowed where the schema says `"nullable": true` (see json_schema)."""
    if instance is None and schema.get("nullable") is True:
        return iter(())
    return jsonschema.Draft202012Validator.VALIDATORS["type"](validator, types, instance, schema)


OwnSchemaValidator = jsonschema.validators.extend(jsonschema.Draft202012Validator, {"type": _nullable_type})


def sil_recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 10 s run of the default scenario (the sil deployment publishes nearly every message type), made
    once per session and shared with test_recording_carries_run.py."""
    out = tmp_path_factory.getbasetemp() / "sil_default_10s"
    mcap = out / "telemetry.mcap"
    if not (out / "summary.json").exists():
        done = subprocess.run([str(FSW), *RUN_ARGS, "--out", str(out)], capture_output=True, text=True,
                              timeout=600, check=False)
        assert done.returncode in (0, 1), f"fsw run failed ({done.returncode}): {done.stderr[-2000:]}"
    return mcap


@pytest.fixture(scope="session")
def recording(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return sil_recording(tmp_path_factory)


@pytest.fixture(scope="session")
def channels(recording: Path) -> dict[str, tuple[Any, Any, list[bytes]]]:
    """topic -> (schema, channel, message payloads) as the plain mcap library reads them."""
    out: Channels = {}
    with recording.open("rb") as f:
        for schema, channel, message in make_reader(f).iter_messages():
            out.setdefault(channel.topic, (schema, channel, []))[2].append(bytes(message.data))
    return out


Channels = dict[str, tuple[Any, Any, list[bytes]]]


def official(name: str) -> dict[str, Any]:
    return json.loads((OFFICIAL / f"{name}.json").read_text())


def walk(schema: Any, path: str = "$") -> Iterator[tuple[str, dict[str, Any]]]:
    """Every sub-schema with its place."""
    if isinstance(schema, dict):
        yield path, schema
        for key, value in schema.items():
            yield from walk(value, f"{path}.{key}")
    elif isinstance(schema, list):
        for i, value in enumerate(schema):
            yield from walk(value, f"{path}[{i}]")


def viewer_parse_problem(schema: dict[str, Any], path: str = "") -> str | None:
    """What the JSON-schema parser of Foxglove Studio / Lichtblick (packages/mcap-support/src/
    parseJsonSchema.ts) refuses in a schema, or None: objects need `properties`, each field one `type`
    (or a `oneOf` of numeric constants), arrays `items` of one scalar or object type."""
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return f"{path or 'root'}: not an object with properties"
    for name, field in schema["properties"].items():
        where = f"{path}.{name}" if path else name
        if isinstance(field.get("oneOf"), list):
            if not all(isinstance(alt.get("const"), (int, float)) for alt in field["oneOf"]):
                return f"{where}: oneOf alternatives must be numbers"
            continue
        kind = field.get("type")
        if kind in ("boolean", "number", "integer") or (kind == "string" and field.get("contentEncoding") in (
                None, "base64")):
            continue
        if kind == "object":
            problem = viewer_parse_problem(field, where)
        elif kind == "array" and isinstance(field.get("items"), dict):
            items = field["items"]
            item_kind = items.get("type")
            if item_kind == "object":
                problem = viewer_parse_problem(items, where)
            elif item_kind in ("boolean", "number", "integer") or (item_kind == "string"
                                                                   and "contentEncoding" not in items):
                problem = None
            else:
                problem = f"{where}: array items of type {item_kind!r}"
        else:
            problem = f"{where}: type {kind!r}"
        if problem:
            return problem
    return None


def message_types() -> list[type[Message]]:
    """Every message type of the project's message modules."""
    found: set[type[Message]] = set()
    for name in MESSAGE_MODULES:
        module = importlib.import_module(name)
        for value in vars(module).values():
            if isinstance(value, type) and issubclass(value, Message) and value is not Message:
                found.add(value)
    return sorted(found, key=lambda t: f"{t.__module__}.{t.__qualname__}")


# -- the schemas themselves ----------------------------------------------------------------------------


@pytest.mark.parametrize("typ", message_types(), ids=lambda t: t.__qualname__)
def test_every_message_schema_is_inline_with_items_and_required_fields(typ: type[Message]) -> None:
    schema = json_schema(typ)
    text = json.dumps(schema)
    assert "$ref" not in text and "$defs" not in text
    jsonschema.Draft202012Validator.check_schema(schema)
    for where, sub in walk(schema):
        if sub.get("type") == "array":
            assert isinstance(sub.get("items"), dict) and sub["items"], f"{typ.__qualname__} {where}: no items"
        if sub.get("type") == "object" and "properties" in sub and sub["properties"]:
            assert sub.get("required") == list(sub["properties"]), f"{typ.__qualname__} {where}: required"


@pytest.mark.parametrize("typ", message_types(), ids=lambda t: t.__qualname__)
def test_message_schemas_keep_to_what_the_viewers_parser_accepts(typ: type[Message]) -> None:
    """The parser has no nested arrays: fields that are lists of lists or numpy arrays are its limit
    (FlowSummary.windows, HazardMap, NavigationMap, DenseFlow); everything else must parse."""
    if issubclass(typ, Image):
        pytest.skip("recorded as protobuf foxglove.RawImage")
    problem = viewer_parse_problem(json_schema(typ))
    if problem is not None:
        assert "array items of type" in problem, f"{typ.__qualname__}: {problem}"
        field = problem.split(":", 1)[0].split(".")[0]
        annotation = typ.__annotations__.get(field, "")
        assert "ndarray" in str(annotation) or "list[tuple" in str(annotation), f"{typ.__qualname__}: {problem}"


def test_validator_allows_null_only_where_the_schema_says_nullable() -> None:
    class Probe(Message, frozen=True, kw_only=True):
        count: int
        value: float
        maybe: tuple[float, float] | None = None
        grid: np.ndarray
        names: list[str] = []
        limited: Annotated[float, msgspec.Meta(ge=0.0, description="a bounded value")] = 1.0

    schema = json_schema(Probe)
    validator = OwnSchemaValidator(schema)
    good = json.loads(encode_json(Probe(count=1, value=float("nan"), grid=np.full((2, 3), np.nan))))
    assert good["value"] is None and good["grid"][0][0] is None
    assert schema["properties"]["limited"]["description"] == "a bounded value"
    assert not list(validator.iter_errors(good))
    changes: list[dict[str, Any]] = [{"count": None}, {"count": 1.5}, {"names": [None]}, {"maybe": [1.0]},
                                     {"grid": [[{}]]}, {"limited": -1.0}]
    for change in changes:
        assert list(validator.iter_errors({**good, **change})), change
    assert list(validator.iter_errors({k: v for k, v in good.items() if k != "grid"}))
    assert list(validator.iter_errors({**good, "grid": np.zeros((1,) * 5).tolist()})), "deeper than described"


def test_a_scene_entity_carries_every_array_the_official_schema_requires() -> None:
    entity = SceneEntity(timestamp=Time(3, 5), id="e", cubes=[CubePrimitive()], arrows=[ArrowPrimitive()],
                         texts=[TextPrimitive(text="goal")], metadata=[KeyValuePair("k", "v")],
                         models=[ModelPrimitive(data=b"\x00\x01glb", media_type="model/gltf-binary")])
    update = SceneUpdate(entities=[entity, SceneEntity(id="empty")],
                         deletions=[SceneEntityDeletion(timestamp=Time(3, 0), type=1)])
    data = json.loads(encode_json(update))
    jsonschema.Draft202012Validator(official("foxglove.SceneUpdate")).validate(data)
    OwnSchemaValidator(json_schema(SceneUpdate)).validate(data)
    assert set(official("foxglove.SceneUpdate")["properties"]["entities"]["items"]["required"]) <= set(
        data["entities"][1])
    assert msgspec.json.decode(encode_json(update), type=SceneUpdate) == update


def test_the_vendored_official_schemas_have_the_fields_of_the_installed_sdk() -> None:
    """The JSON files (npm @foxglove/schemas) and foxglove-sdk's protobuf descriptors describe the same
    messages: every object titled foxglove.X has exactly the fields of the SDK's protobuf message X."""
    protos: dict[str, list[str]] = {}
    for name in ("PoseInFrame", "FrameTransform", "SceneUpdate", "Log", "CameraCalibration", "RawImage",
                 "CompressedImage"):
        files = descriptor_pb2.FileDescriptorSet.FromString(getattr(fgm, name).get_schema().data)
        for file in files.file:
            for message in file.message_type:
                protos[f"{file.package}.{message.name}"] = [f.name for f in message.field]
    checked = 0
    for path in sorted(OFFICIAL.glob("foxglove.*.json")):
        for where, sub in walk(json.loads(path.read_text())):
            title = sub.get("title", "")
            if sub.get("type") == "object" and title in protos:
                assert list(sub["properties"]) == protos[title], f"{path.name} {where}"
                checked += 1
    assert checked >= 30


# -- a real run's channels -----------------------------------------------------------------------------


def test_every_recorded_json_message_validates_against_its_channel_schema(channels: Channels) -> None:
    failing: dict[str, str] = {}
    json_topics = [t for t, (_s, c, _m) in channels.items() if c.message_encoding == "json"]
    for topic in json_topics:
        schema, _channel, payloads = channels[topic]
        assert schema.encoding == "jsonschema"
        validator = OwnSchemaValidator(json.loads(schema.data))
        for data in payloads:
            error = next(iter(validator.iter_errors(json.loads(data))), None)
            if error is not None:
                failing[topic] = f"{error.json_path}: {error.message[:160]}"
                break
    passing = 100.0 * (len(json_topics) - len(failing)) / len(json_topics)
    print(f"{len(json_topics) - len(failing)} of {len(json_topics)} JSON channels ({passing:.0f} %) validate")
    assert len(json_topics) >= 40 and not failing, failing


def test_a_standard_validator_objects_only_to_nulls_in_fields_marked_nullable(channels: Channels) -> None:
    """Without the `nullable` annotation's reading, the only errors are nulls standing for non-finite
    floats or absent Optional values, in fields that say so."""
    for topic, (schema, channel, payloads) in channels.items():
        if channel.message_encoding != "json":
            continue
        validator = jsonschema.Draft202012Validator(json.loads(schema.data))
        for data in payloads:
            for error in validator.iter_errors(json.loads(data)):
                assert error.validator == "type" and error.instance is None and error.schema.get("nullable"), (
                    f"{topic}: {error.json_path}: {error.message[:160]}")


def test_foxglove_named_channels_validate_against_the_official_schemas(channels: Channels) -> None:
    seen: set[str] = set()
    for topic, (schema, channel, payloads) in channels.items():
        if not schema.name.startswith("foxglove.") or channel.message_encoding != "json":
            continue
        seen.add(schema.name)
        validator = jsonschema.Draft202012Validator(official(schema.name))
        for data in payloads:
            errors = list(validator.iter_errors(json.loads(data)))
            assert not errors, f"{topic} ({schema.name}): {errors[0].json_path}: {errors[0].message[:200]}"
    assert {"foxglove.PoseInFrame", "foxglove.FrameTransform", "foxglove.Log", "foxglove.SceneUpdate",
            "foxglove.CameraCalibration"} <= seen


def test_image_channels_are_the_sdks_raw_image_and_decode(channels: Channels) -> None:
    """The recorder's RawImage schema comes from foxglove-schemas-protobuf; the SDK's own descriptor must
    read its payloads to the same image."""
    decoders = DecoderFactory()
    sdk = fgm.RawImage.get_schema()
    sdk_decode = DecoderFactory().decoder_for("protobuf", Schema(id=999, name=sdk.name, encoding=sdk.encoding,
                                                                 data=sdk.data))
    assert sdk_decode is not None
    images = {t: v for t, v in channels.items() if v[0].name == "foxglove.RawImage"}
    assert len(images) >= 4
    for topic, (schema, channel, payloads) in images.items():
        assert channel.message_encoding == "protobuf" and schema.name == sdk.name
        decode = decoders.decoder_for("protobuf", schema)
        assert decode is not None
        for data in payloads:
            image = decode(data)
            assert sdk_decode(data).SerializeToString() == image.SerializeToString(), topic
            channels_per_pixel = {"mono8": 1, "rgb8": 3, "bgr8": 3}[image.encoding]
            assert image.step >= image.width * channels_per_pixel, topic
            assert len(image.data) == image.step * image.height > 0, topic


def test_every_recorded_json_channel_schema_parses_in_the_viewers_but_nested_arrays(channels: Channels) -> None:
    refused = {}
    for topic, (schema, channel, _payloads) in channels.items():
        if channel.message_encoding == "json":
            problem = viewer_parse_problem(json.loads(schema.data))
            if problem is not None:
                refused[topic] = problem
    assert all("array items of type" in p for p in refused.values()), refused
    assert len(refused) <= 4, refused


def test_recorded_schemas_are_the_ones_the_types_give(channels: Channels) -> None:
    from fsw.telemetry_file import message_type

    for topic, (schema, channel, _payloads) in channels.items():
        typ = message_type(channel.metadata["fsw_type"])
        assert schema.data == channel_layout(typ).schema_data, topic


def test_the_shipped_outside_tool_check_passes_a_real_sil_recording(recording: Path) -> None:
    """`fsw check FILE.mcap` on a good run says OK: a field the schema marks nullable may hold null (NaN and
    None are written as null), as the viewers' parser allows; before this, it failed every SIL run."""
    from fsw.mcap_check import check_file

    assert check_file(recording) == 0
