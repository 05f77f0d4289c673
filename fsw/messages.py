"""Typed messages: msgspec Structs with a header, numpy payloads, a binary codec and JSON schemas.

In-process, a message object (and the numpy arrays inside it) is handed to every subscriber as is:
nothing is copied, and arrays are made read-only on publish so no subscriber can change another's view.
Across processes, `encode`/`decode` use MessagePack with numpy arrays as an extension type (raw bytes,
decoded without copying). Telemetry uses JSON with a JSON schema derived from the type.
"""

from __future__ import annotations

import functools
import math
import struct
from typing import Any, ClassVar, TypeVar

import msgspec
import numpy as np

_NDARRAY_EXT = 1
_HEADER_LEN = struct.Struct("<H")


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
    arr = np.ascontiguousarray(arr)
    meta = msgspec.msgpack.encode((arr.dtype.str, arr.shape))
    buf = bytearray(_HEADER_LEN.pack(len(meta)))
    buf += meta
    buf += arr.reshape(-1).view(np.uint8).data
    return msgspec.msgpack.Ext(_NDARRAY_EXT, buf)


def _ext_to_ndarray(code: int, data: memoryview) -> Any:
    if code != _NDARRAY_EXT:
        raise ValueError(f"unknown extension type {code}")
    (meta_len,) = _HEADER_LEN.unpack_from(data, 0)
    dtype_str, shape = msgspec.msgpack.decode(data[2 : 2 + meta_len])
    if not isinstance(dtype_str, str):
        raise ValueError(f"array dtype must be a string, got {dtype_str!r}")
    if not isinstance(shape, list) or not all(isinstance(n, int) and not isinstance(n, bool) and n >= 0
                                              for n in shape):
        raise ValueError(f"array shape must be a list of non-negative integers, got {shape!r}")
    dtype = np.dtype(dtype_str)
    if dtype.hasobject:
        raise ValueError("object arrays are not allowed")
    count = math.prod(shape)
    body = data[2 + meta_len :]
    if len(body) != count * dtype.itemsize:
        raise ValueError(f"array payload has {len(body)} bytes, shape {shape} of {dtype} needs "
                         f"{count * dtype.itemsize}")
    return np.frombuffer(body, dtype=dtype, count=count).reshape(shape)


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
            return np.asarray(obj)
        raise ValueError(f"expected an array, got {type(obj).__name__}")
    raise NotImplementedError(f"cannot decode {typ}")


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
        result: M = decoder.decode(data)
    except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError, struct.error) as exc:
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
        result: M = decoder.decode(data)
    except msgspec.ValidationError as exc:
        if "got `null`" not in str(exc):
            raise MessageDecodeError(typ.__name__, str(exc), where) from exc
        try:
            raw = msgspec.json.decode(data)
            fixed = _nulls_to_nan(raw, _type_info(typ))
            result = msgspec.convert(fixed, typ, dec_hook=_dec_hook)
        except (msgspec.DecodeError, msgspec.ValidationError, ValueError, TypeError) as exc2:
            raise MessageDecodeError(typ.__name__, str(exc2), where) from exc2
    except (msgspec.DecodeError, ValueError, TypeError) as exc:
        raise MessageDecodeError(typ.__name__, str(exc), where) from exc
    return result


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


def _schema_hook(typ: type) -> dict[str, Any]:
    if typ is np.ndarray:
        return {"type": "array", "description": "numpy array as nested lists"}
    raise NotImplementedError(f"no JSON schema for {typ}")


def json_schema(typ: type) -> dict[str, Any]:
    """JSON schema of a message type, self-contained, for MCAP channels."""
    schema = msgspec.json.schema(typ, schema_hook=_schema_hook)
    ref = schema.get("$ref")
    if ref:
        name = ref.rsplit("/", 1)[-1]
        defs = schema.get("$defs", {})
        root = dict(defs[name])
        others = {k: v for k, v in defs.items() if k != name}
        if others:
            root["$defs"] = others
        return root
    return schema


def type_name(typ: type) -> str:
    """Stable, qualified name of a message type (used as schema name and across processes)."""
    return f"{typ.__module__}.{typ.__qualname__}"
