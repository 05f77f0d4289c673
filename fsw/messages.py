"""Typed messages: msgspec Structs with a header, numpy payloads, a binary codec and JSON schemas.

In-process, a message object (and the numpy arrays inside it) is handed to every subscriber as is:
nothing is copied, and arrays are made read-only on publish so no subscriber can change another's view.
Across processes, `encode`/`decode` use MessagePack with numpy arrays as an extension type (raw bytes,
decoded without copying). Telemetry uses JSON with a JSON schema derived from the type.

Decoding is a boundary: bytes from another process or from a file are untrusted. Every failure is a
MessageDecodeError naming the type, the place and the reason (never RecursionError, OverflowError, ...):
payloads nested deeper than MAX_NESTING_DEPTH are refused before they are decoded, and array headers
must describe a plain numeric (or non-empty string) dtype whose shape matches the payload bytes exactly.
"""

from __future__ import annotations

import functools
import math
import re
import struct
from typing import Any, ClassVar, TypeVar

import msgspec
import numpy as np

_NDARRAY_EXT = 1
_HEADER_LEN = struct.Struct("<H")
MAX_NESTING_DEPTH = 64  # containers inside containers a decoded payload may hold
MAX_ARRAY_DIMS = 32
_ARRAY_KINDS = frozenset("biufc")  # bool, signed, unsigned, float, complex; plus non-empty S/U strings


class Header(msgspec.Struct, frozen=True, kw_only=True):
    """Stamped by the framework on publish: per-source sequence number, sim/real time, source name."""

    seq: int = 0
    stamp_ns: int = 0
    source: str = ""


class Message(msgspec.Struct, frozen=True, kw_only=True):
    """Base of every bus message. Subclasses add typed fields; `header` is filled in on publish.

    `foxglove_schema` names a Foxglove well-known schema when the JSON shape of the message matches it,
    so Foxglove panels understand the channel without this project's code.
    """

    foxglove_schema: ClassVar[str | None] = None
    header: Header = msgspec.field(default_factory=Header)


M = TypeVar("M", bound=Message)


class MessageDecodeError(ValueError):
    """Raised when bytes cannot be decoded as the expected message type."""

    def __init__(self, type_name: str, reason: str, where: str = "") -> None:
        place = f" on {where}" if where else ""
        super().__init__(f"cannot decode {type_name}{place}: {reason}")
        self.type_name = type_name
        self.reason = reason
        self.where = where


def with_header(msg: M, header: Header) -> M:
    """A shallow copy of `msg` carrying `header` (payload arrays are shared, not copied)."""
    return msgspec.structs.replace(msg, header=header)


def freeze_arrays(msg: Message) -> None:
    """Mark the numpy arrays of a message read-only, so shared in-process payloads stay intact."""
    for name in msg.__struct_fields__:
        value = getattr(msg, name)
        if isinstance(value, np.ndarray):
            value.flags.writeable = False


def _ndarray_to_ext(arr: np.ndarray) -> msgspec.msgpack.Ext:
    if not arr.flags.c_contiguous:  # (np.ascontiguousarray would also turn a 0-d array into 1-d)
        arr = arr.copy(order="C")
    meta = msgspec.msgpack.encode((arr.dtype.str, arr.shape))
    buf = bytearray(_HEADER_LEN.pack(len(meta)))
    buf += meta
    buf += arr.reshape(-1).view(np.uint8).data
    return msgspec.msgpack.Ext(_NDARRAY_EXT, buf)


def _ext_to_ndarray(code: int, data: memoryview) -> Any:
    if code != _NDARRAY_EXT:
        raise ValueError(f"unknown extension type {code}")
    if len(data) < _HEADER_LEN.size:
        raise ValueError(f"array extension of {len(data)} bytes has no header")
    (meta_len,) = _HEADER_LEN.unpack_from(data, 0)
    if _HEADER_LEN.size + meta_len > len(data):
        raise ValueError(f"array header of {meta_len} bytes runs past the {len(data)}-byte extension")
    _check_msgpack_depth(data[2 : 2 + meta_len], limit=2)
    meta = msgspec.msgpack.decode(data[2 : 2 + meta_len])
    if not (isinstance(meta, list) and len(meta) == 2):
        raise ValueError(f"array header must be [dtype, shape], got {meta!r:.80}")
    dtype = _array_dtype(meta[0])
    shape = _array_shape(meta[1])
    count = math.prod(shape)
    body = data[2 + meta_len :]
    if len(body) != count * dtype.itemsize:
        raise ValueError(f"array payload has {len(body)} bytes, shape {shape} of {dtype} needs "
                         f"{count * dtype.itemsize}")
    try:
        return np.frombuffer(body, dtype=dtype, count=count).reshape(shape)
    except (ValueError, TypeError, OverflowError, MemoryError) as exc:
        raise ValueError(f"array of shape {shape} and dtype {dtype}: {exc}") from exc


def _array_dtype(dtype_str: Any) -> np.dtype[Any]:
    """The dtype an array header names: a plain number type, or a string type of non-zero item size
    (no objects, records, sub-arrays or empty items, whose counts and sizes cannot be checked)."""
    if not isinstance(dtype_str, str) or len(dtype_str) > 16:
        raise ValueError(f"array dtype must be a short string, got {dtype_str!r:.40}")
    try:
        dtype = np.dtype(dtype_str)
    except (TypeError, ValueError, OverflowError, SyntaxError) as exc:
        raise ValueError(f"array dtype {dtype_str!r} is not a numpy dtype: {exc}") from exc
    plain = dtype.fields is None and dtype.subdtype is None and not dtype.hasobject
    if not plain or dtype.itemsize == 0 or not (dtype.kind in _ARRAY_KINDS or dtype.kind in "SU"):
        raise ValueError(f"array dtype {dtype_str!r} is not allowed (plain numbers or non-empty strings only)")
    return dtype


def _array_shape(shape: Any) -> list[int]:
    if not isinstance(shape, list) or len(shape) > MAX_ARRAY_DIMS or not all(
            isinstance(n, int) and not isinstance(n, bool) and 0 <= n < 1 << 62 for n in shape):
        raise ValueError(f"array shape must be a list of at most {MAX_ARRAY_DIMS} non-negative integers "
                         f"below 2**62, got {shape!r:.80}")
    return shape


def _enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return _ndarray_to_ext(obj)
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__}")


def _dec_hook(typ: type, obj: Any) -> Any:
    if typ is np.ndarray:
        if isinstance(obj, np.ndarray):
            return obj
        if isinstance(obj, list):
            return _list_to_array(obj)
        raise ValueError(f"expected an array, got {type(obj).__name__}")
    raise NotImplementedError(f"cannot decode {typ}")


def _list_to_array(obj: list[Any]) -> np.ndarray:
    """A JSON array (nested lists) as a numpy array. JSON writes NaN and infinity as null, so a null
    among numbers is NaN; anything that makes an object array (mixed types, ragged rows) is an error."""
    try:
        arr = np.asarray(obj)
        if arr.dtype.hasobject:
            arr = np.array(obj, dtype=np.float64)
    except (ValueError, TypeError, OverflowError) as exc:
        raise ValueError(f"array elements must be numbers in rows of equal length: {exc}") from exc
    if arr.dtype.kind not in _ARRAY_KINDS and arr.dtype.kind != "U":
        raise ValueError(f"array elements of dtype {arr.dtype} are not allowed")
    if arr.dtype.kind == "U" and not all(isinstance(x, str) for x in _leaves(obj)):
        raise ValueError("array mixes strings with other elements")
    return arr


def _leaves(obj: list[Any]) -> list[Any]:
    """The non-list items of nested lists (their depth is already bounded)."""
    out: list[Any] = []
    todo = [obj]
    while todo:
        for item in todo.pop():
            (todo if isinstance(item, list) else out).append(item)
    return out


def _json_enc_hook(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, np.generic):
        return obj.item()
    raise NotImplementedError(f"cannot encode {type(obj).__name__} as JSON")


_msgpack_encoder = msgspec.msgpack.Encoder(enc_hook=_enc_hook)
_json_encoder = msgspec.json.Encoder(enc_hook=_json_enc_hook)
_msgpack_decoders: dict[type, msgspec.msgpack.Decoder[Any]] = {}
_json_decoders: dict[type, msgspec.json.Decoder[Any]] = {}


def encode(msg: Message) -> bytes:
    """Binary encoding for crossing process boundaries (MessagePack, arrays as raw bytes)."""
    return _msgpack_encoder.encode(msg)


def decode(data: bytes | memoryview, typ: type[M], where: str = "") -> M:
    """Decode bytes from `encode`; malformed input raises MessageDecodeError, never anything else."""
    decoder = _msgpack_decoders.get(typ)
    if decoder is None:
        decoder = msgspec.msgpack.Decoder(typ, ext_hook=_ext_to_ndarray, dec_hook=_dec_hook)
        _msgpack_decoders[typ] = decoder
    try:
        if _type_depth(typ) > MAX_NESTING_DEPTH:
            _check_msgpack_depth(data)
        result: M = decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError, struct.error, OverflowError,
            RecursionError, MemoryError) as exc:
        raise MessageDecodeError(typ.__name__, str(exc), where) from exc
    return result


def encode_json(msg: Any) -> bytes:
    """JSON encoding for telemetry (arrays as nested lists)."""
    return _json_encoder.encode(msg)


def decode_json(data: bytes | str, typ: type[M], where: str = "") -> M:
    """Decode JSON telemetry back into a typed message.

    JSON has no infinity or NaN, so the encoder writes non-finite floats as null; where the type
    says float, a null is read back as NaN (infinity cannot be told apart from NaN after the trip).
    """
    decoder = _json_decoders.get(typ)
    if decoder is None:
        decoder = msgspec.json.Decoder(typ, dec_hook=_dec_hook)
        _json_decoders[typ] = decoder
    try:
        if _type_depth(typ) > MAX_NESTING_DEPTH:
            check_json_depth(data)
        result: M = decoder.decode(data)
    except msgspec.ValidationError as exc:
        if "got `null`" not in str(exc):
            raise MessageDecodeError(typ.__name__, str(exc), where) from exc
        try:
            raw = msgspec.json.decode(data)
            fixed = _nulls_to_nan(raw, _type_info(typ))
            result = msgspec.convert(fixed, typ, dec_hook=_dec_hook)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError, OverflowError,
                RecursionError, MemoryError) as exc2:
            raise MessageDecodeError(typ.__name__, str(exc2), where) from exc2
    except (msgspec.DecodeError, ValueError, TypeError, OverflowError, RecursionError, MemoryError) as exc:
        raise MessageDecodeError(typ.__name__, str(exc), where) from exc
    return result


@functools.cache
def _type_depth(typ: type) -> float:
    """How deeply values of `typ` can nest containers (inf where it holds Any, arrays or itself)."""
    return _depth_of(msgspec.inspect.type_info(typ), set())


def _depth_of(t: msgspec.inspect.Type, open_structs: set[type]) -> float:
    if isinstance(t, (msgspec.inspect.AnyType, msgspec.inspect.CustomType)):
        return math.inf
    if isinstance(t, msgspec.inspect.UnionType):
        return max(_depth_of(x, open_structs) for x in t.types)
    if isinstance(t, (msgspec.inspect.StructType, msgspec.inspect.DataclassType, msgspec.inspect.TypedDictType,
                      msgspec.inspect.NamedTupleType)):
        cls = t.cls
        if cls in open_structs:
            return math.inf
        open_structs.add(cls)
        depth = 1 + max((_depth_of(f.type, open_structs) for f in t.fields), default=0)
        open_structs.discard(cls)
        return depth
    if isinstance(t, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType, msgspec.inspect.SetType,
                      msgspec.inspect.FrozenSetType)):
        return 1 + _depth_of(t.item_type, open_structs)
    if isinstance(t, msgspec.inspect.TupleType):
        return 1 + max((_depth_of(x, open_structs) for x in t.item_types), default=0)
    if isinstance(t, msgspec.inspect.DictType):
        return 1 + max(_depth_of(t.key_type, open_structs), _depth_of(t.value_type, open_structs))
    return 0


_JSON_STRING = re.compile(rb'"(?:[^"\\]|\\.)*"')
_JSON_BRACKETS = bytes(range(256)).translate(None, b"[]{}")
_BRACKET_STEP = np.zeros(256, dtype=np.int8)
_BRACKET_STEP[[ord("["), ord("{")]] = 1
_BRACKET_STEP[[ord("]"), ord("}")]] = -1


def check_json_depth(data: bytes | str, limit: int = MAX_NESTING_DEPTH) -> None:
    """ValueError if the JSON text nests arrays and objects deeper than `limit` (strings ignored)."""
    raw = data.encode() if isinstance(data, str) else bytes(data)
    brackets = _JSON_STRING.sub(b"", raw).translate(None, _JSON_BRACKETS)
    if len(brackets) <= 2 * limit:
        return
    depth = np.cumsum(_BRACKET_STEP[np.frombuffer(brackets, dtype=np.uint8)], dtype=np.int64)
    deepest = int(depth.max())
    if deepest > limit:
        raise ValueError(f"payload nests {deepest} levels deep, more than the limit of {limit}")


# MessagePack: bytes that follow the type byte (fixed sizes), and the size fields of str/bin/ext.
_MSGPACK_FIXED = {0xC0: 0, 0xC2: 0, 0xC3: 0, 0xCA: 4, 0xCB: 8, 0xCC: 1, 0xCD: 2, 0xCE: 4, 0xCF: 8, 0xD0: 1,
                  0xD1: 2, 0xD2: 4, 0xD3: 8, 0xD4: 2, 0xD5: 3, 0xD6: 5, 0xD7: 9, 0xD8: 17}
_MSGPACK_SIZED = {0xC4: (1, 0), 0xC5: (2, 0), 0xC6: (4, 0), 0xC7: (1, 1), 0xC8: (2, 1), 0xC9: (4, 1),
                  0xD9: (1, 0), 0xDA: (2, 0), 0xDB: (4, 0)}  # size bytes, extra bytes (ext type)
_MSGPACK_CONTAINERS = {0xDC: (2, 1), 0xDD: (4, 1), 0xDE: (2, 2), 0xDF: (4, 2)}  # size bytes, items per entry


def _check_msgpack_depth(data: bytes | memoryview, limit: int = MAX_NESTING_DEPTH) -> None:
    """ValueError if the MessagePack value nests arrays and maps deeper than `limit`. Walks the item
    headers only (strings, binaries and extensions are skipped whole); stops quietly at a truncation,
    which the decoder then reports."""
    buf = bytes(data)
    pos, end = 0, len(buf)
    remaining: list[int] = []  # items left in each open container
    while pos < end:
        b = buf[pos]
        pos += 1
        items = 0
        if b <= 0x7F or b >= 0xE0:
            pass
        elif b <= 0x8F:
            items = 2 * (b & 0x0F)
        elif b <= 0x9F:
            items = b & 0x0F
        elif b <= 0xBF:
            pos += b & 0x1F
        elif b in _MSGPACK_FIXED:
            pos += _MSGPACK_FIXED[b]
        elif b in _MSGPACK_SIZED:
            size_bytes, extra = _MSGPACK_SIZED[b]
            pos += size_bytes + extra + int.from_bytes(buf[pos: pos + size_bytes], "big")
        elif b in _MSGPACK_CONTAINERS:
            size_bytes, per_entry = _MSGPACK_CONTAINERS[b]
            items = per_entry * int.from_bytes(buf[pos: pos + size_bytes], "big")
            pos += size_bytes
        else:
            return  # 0xC1, never used: the decoder says so
        if remaining:
            remaining[-1] -= 1
        if items:
            remaining.append(items)
            if len(remaining) > limit:
                raise ValueError(f"payload nests more than {limit} levels deep")
        while remaining and remaining[-1] == 0:
            remaining.pop()
        if not remaining:
            return  # the value is complete


@functools.cache
def _type_info(typ: type) -> msgspec.inspect.Type:
    """msgspec's description of a message type, once per type (it costs ~0.5 ms)."""
    return msgspec.inspect.type_info(typ)


def _accepts_none(t: msgspec.inspect.Type) -> bool:
    return isinstance(t, msgspec.inspect.NoneType) or (
        isinstance(t, msgspec.inspect.UnionType) and any(isinstance(x, msgspec.inspect.NoneType) for x in t.types))


def _float_type(t: msgspec.inspect.Type) -> bool:
    if isinstance(t, msgspec.inspect.FloatType):
        return True
    return isinstance(t, msgspec.inspect.UnionType) and any(isinstance(x, msgspec.inspect.FloatType) for x in t.types)


def _nulls_to_nan(value: Any, t: msgspec.inspect.Type) -> Any:
    """Replace JSON nulls by NaN wherever the message type expects a float (and not None)."""
    if value is None:
        return math.nan if _float_type(t) and not _accepts_none(t) else None
    if isinstance(t, msgspec.inspect.UnionType):
        inner = [x for x in t.types if not isinstance(x, msgspec.inspect.NoneType)]
        return _nulls_to_nan(value, inner[0]) if len(inner) == 1 else value
    if isinstance(t, msgspec.inspect.StructType) and isinstance(value, dict):
        fields = {f.encode_name: f.type for f in t.fields}
        return {k: _nulls_to_nan(v, fields[k]) if k in fields else v for k, v in value.items()}
    if isinstance(t, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType)) and isinstance(value, list):
        return [_nulls_to_nan(v, t.item_type) for v in value]
    if isinstance(t, msgspec.inspect.TupleType) and isinstance(value, list):
        return [_nulls_to_nan(v, it) for v, it in zip(value, t.item_types, strict=False)]
    if isinstance(t, msgspec.inspect.DictType) and isinstance(value, dict):
        return {k: _nulls_to_nan(v, t.value_type) for k, v in value.items()}
    return value


ARRAY_SCHEMA_DEPTH = 4  # dimensions a numpy array field's schema describes (arrays here have at most 3)
_SCALAR_SCHEMAS: dict[type, dict[str, Any]] = {
    msgspec.inspect.BoolType: {"type": "boolean"},
    msgspec.inspect.StrType: {"type": "string"},
    msgspec.inspect.BytesType: {"type": "string", "contentEncoding": "base64"},
    msgspec.inspect.ByteArrayType: {"type": "string", "contentEncoding": "base64"},
}


def json_schema(typ: type) -> dict[str, Any]:
    """JSON schema of a message type for MCAP channels, written for Foxglove-family viewers.

    Self-contained (no `$ref`/`$defs`); every object has `properties` and lists its fields as `required`
    (all of them: the encoder writes every field, unless a struct omits defaults); every array has its
    `items` (a tuple is an array of its one item type with its length; a numpy array nested lists, see
    `ndarray_schema`). The schema parsers of Foxglove Studio and Lichtblick take one `type` per field,
    so a field that may hold null keeps its type and says `"nullable": true` (an annotation unknown to
    standard validators, which report such nulls): Optional fields, and floats, which JSON writes as
    null when not finite.
    """
    root = _schema_of(msgspec.inspect.type_info(typ), set())
    foxglove_name = getattr(typ, "foxglove_schema", None)
    root["title"] = foxglove_name if isinstance(foxglove_name, str) else type_name(typ)
    return root


def ndarray_schema(depth: int = ARRAY_SCHEMA_DEPTH) -> dict[str, Any]:
    """What the JSON encoding of a numpy array holds: nested lists (one level per dimension, up to
    `depth`) of numbers, booleans or strings, with null for NaN and infinity (viewers parse no nested
    arrays, so this is written for validators)."""
    leaf: dict[str, Any] = {"type": ["number", "boolean", "string", "null"]}
    schema: dict[str, Any] = {"type": "array", "items": leaf}
    for _ in range(depth - 1):
        schema = {"type": "array", "items": {"anyOf": [leaf, schema]}}
    schema["description"] = f"numpy array as nested lists (up to {depth} dimensions; null for NaN/inf)"
    return schema


def _schema_of(t: msgspec.inspect.Type, open_structs: set[type]) -> dict[str, Any]:
    """The inline schema of one msgspec type description (structs expanded where they are used)."""
    if isinstance(t, msgspec.inspect.StructType):
        return _struct_schema(t, open_structs)
    if isinstance(t, msgspec.inspect.Metadata):  # Annotated[..., msgspec.Meta(...)]
        return {**_schema_of(t.type, open_structs), **(t.extra_json_schema or {})}
    scalar = _SCALAR_SCHEMAS.get(type(t))
    if scalar is not None:
        return dict(scalar)
    if isinstance(t, msgspec.inspect.IntType):
        return _bounded({"type": "integer"}, t)
    if isinstance(t, msgspec.inspect.FloatType):
        return _bounded({"type": "number", "nullable": True}, t)
    if isinstance(t, msgspec.inspect.UnionType):
        return _union_schema(t, open_structs)
    if isinstance(t, (msgspec.inspect.ListType, msgspec.inspect.VarTupleType, msgspec.inspect.SetType,
                      msgspec.inspect.FrozenSetType)):
        return {"type": "array", "items": _schema_of(t.item_type, open_structs)}
    if isinstance(t, msgspec.inspect.TupleType):
        return _tuple_schema(t, open_structs)
    if isinstance(t, msgspec.inspect.DictType):
        return {"type": "object", "properties": {}, "additionalProperties": _schema_of(t.value_type, open_structs)}
    if isinstance(t, (msgspec.inspect.EnumType, msgspec.inspect.LiteralType)):
        values = [m.value for m in t.cls] if isinstance(t, msgspec.inspect.EnumType) else list(t.values)
        kinds = {"string" if isinstance(v, str) else "integer" for v in values}
        return {"type": kinds.pop() if len(kinds) == 1 else sorted(kinds), "enum": values}
    if isinstance(t, msgspec.inspect.CustomType) and t.cls is np.ndarray:
        return ndarray_schema()
    if isinstance(t, msgspec.inspect.AnyType):
        return {}
    if isinstance(t, msgspec.inspect.NoneType):
        return {"type": "null"}
    raise ValueError(f"no JSON schema for {t!r}: message fields must be numbers, strings, bytes, lists, "
                     f"tuples, dicts, structs or numpy arrays")


def _struct_schema(t: msgspec.inspect.StructType, open_structs: set[type]) -> dict[str, Any]:
    if t.cls in open_structs:
        raise ValueError(f"{t.cls.__qualname__} contains itself: an inline JSON schema cannot describe it")
    open_structs.add(t.cls)
    properties = {f.encode_name: _schema_of(f.type, open_structs) for f in t.fields}
    open_structs.discard(t.cls)
    omits_defaults = t.cls.__struct_config__.omit_defaults
    required = [f.encode_name for f in t.fields if f.required or not omits_defaults]
    schema: dict[str, Any] = {"title": t.cls.__qualname__, "type": "object", "properties": properties,
                              "required": required}
    doc = (t.cls.__doc__ or "").strip().split("\n", 1)[0]
    if doc and not doc.startswith(t.cls.__qualname__ + "("):
        schema["description"] = doc
    return schema


def _union_schema(t: msgspec.inspect.UnionType, open_structs: set[type]) -> dict[str, Any]:
    """`X | None` is X's schema, nullable; a union of plain types lists them, null among them when a
    member may be null (viewers parse neither form, but such unions are only dict values here)."""
    others = [x for x in t.types if not isinstance(x, msgspec.inspect.NoneType)]
    if len(others) == 1:
        return {**_schema_of(others[0], open_structs), "nullable": True}
    schemas = [_schema_of(x, open_structs) for x in others]
    takes_null = len(others) < len(t.types) or any(s.get("nullable") for s in schemas)
    if all(set(s) <= {"type", "nullable"} and isinstance(s.get("type"), str) for s in schemas):
        return {"type": sorted({s["type"] for s in schemas} | ({"null"} if takes_null else set()))}
    return {"anyOf": schemas + ([{"type": "null"}] if takes_null else [])}


def _tuple_schema(t: msgspec.inspect.TupleType, open_structs: set[type]) -> dict[str, Any]:
    """A fixed-length tuple: an array of its one item type with its length (what viewers understand);
    a tuple of mixed types keeps `prefixItems`, with `items` for the whole."""
    schemas = [_schema_of(x, open_structs) for x in t.item_types]
    n = len(schemas)
    if schemas and all(s == schemas[0] for s in schemas):
        return {"type": "array", "items": schemas[0], "minItems": n, "maxItems": n}
    return {"type": "array", "prefixItems": schemas, "items": {"anyOf": schemas}, "minItems": n, "maxItems": n}


def _bounded(schema: dict[str, Any], t: msgspec.inspect.IntType | msgspec.inspect.FloatType) -> dict[str, Any]:
    """A number schema with the type's range constraints (msgspec.Meta ge/gt/le/lt)."""
    for name, keyword in (("ge", "minimum"), ("gt", "exclusiveMinimum"), ("le", "maximum"),
                          ("lt", "exclusiveMaximum")):
        value = getattr(t, name, None)
        if value is not None:
            schema[keyword] = value
    return schema


def type_name(typ: type) -> str:
    """Stable, qualified name of a message type (used as schema name and across processes)."""
    return f"{typ.__module__}.{typ.__qualname__}"
