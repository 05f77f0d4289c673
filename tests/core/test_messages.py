"""Messages and codecs: round trips (property tests), zero-copy, malformed bytes, JSON schema."""

from __future__ import annotations

import json

import jsonschema
import msgspec
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fsw.messages import (
    _HEADER_LEN,
    _NDARRAY_EXT,
    Header,
    Message,
    MessageDecodeError,
    decode,
    encode,
    encode_json,
    json_schema,
    with_header,
)
from fsw.msgs.core import Event, TelemetryFrame
from fsw.msgs.foxglove import Pose, PoseInFrame, Quaternion, Time, Vector3


class Payload(Message, frozen=True, kw_only=True):
    name: str
    values: list[float]
    cov: np.ndarray


dtypes = st.sampled_from([np.uint8, np.int16, np.int32, np.float32, np.float64])


@given(arr=hnp.arrays(dtype=dtypes, shape=hnp.array_shapes(min_dims=1, max_dims=3, max_side=8)),
       name=st.text(max_size=20), values=st.lists(st.floats(allow_nan=False), max_size=5),
       seq=st.integers(0, 2**40), stamp=st.integers(0, 2**62))
def test_binary_codec_round_trips_any_array(arr, name, values, seq, stamp):
    msg = Payload(header=Header(seq=seq, stamp_ns=stamp, source="x"), name=name, values=values, cov=arr)
    back = decode(encode(msg), Payload)
    assert back.header == msg.header
    assert back.name == name and back.values == values
    assert back.cov.dtype == arr.dtype and back.cov.shape == arr.shape
    np.testing.assert_array_equal(back.cov, arr)


@given(data=st.binary(max_size=200))
def test_malformed_bytes_raise_a_decode_error_only(data):
    try:
        decode(data, Payload, where="/x")
    except MessageDecodeError as exc:
        assert "Payload" in str(exc) and "/x" in str(exc)


shapes = st.one_of(
    st.lists(st.integers(-3, 2**64 - 1), max_size=4),
    st.lists(st.one_of(st.floats(), st.text(max_size=2), st.booleans(), st.none()), min_size=1, max_size=3),
    st.integers(-(2**63), 2**64 - 1), st.text(max_size=4), st.none(),
)


@given(dtype=st.one_of(st.sampled_from(["<f8", "|u1", "<i4", "|O", "bogus", ""]), st.integers(-5, 5)),
       shape=shapes, body=st.binary(max_size=64))
def test_crafted_array_headers_raise_a_decode_error_only(dtype, shape, body):
    meta = msgspec.msgpack.encode((dtype, shape))
    ext = msgspec.msgpack.Ext(_NDARRAY_EXT, _HEADER_LEN.pack(len(meta)) + meta + body)
    data = msgspec.msgpack.encode({"name": "a", "values": [], "cov": ext})
    try:
        back = decode(data, Payload, where="/crafted")
    except MessageDecodeError as exc:
        assert "Payload" in str(exc) and "/crafted" in str(exc)
    else:
        assert back.cov.nbytes == len(body) and list(back.cov.shape) == shape


def test_truncated_array_payload_is_refused_with_reason():
    good = encode(Payload(name="a", values=[], cov=np.zeros((4, 4))))
    with pytest.raises(MessageDecodeError, match="cannot decode Payload"):
        decode(good[:-8], Payload)


def test_with_header_shares_the_array_payload():
    arr = np.arange(12.0).reshape(3, 4)
    msg = Payload(name="a", values=[], cov=arr)
    stamped = with_header(msg, Header(seq=3))
    assert stamped.cov is arr and stamped.header.seq == 3


def test_json_matches_its_own_schema():
    pose = PoseInFrame(header=Header(seq=1, stamp_ns=5, source="nav"), timestamp=Time.from_ns(1_500_000_000),
                       pose=Pose(position=Vector3(1, 2, 3), orientation=Quaternion(0, 0, 0, 1)))
    for msg in (pose, TelemetryFrame(component="c", values={"a": 1.0, "b": True}),
                Event(message="hello", level=3, args={"k": 1}),
                Payload(name="p", values=[1.0], cov=np.eye(2))):
        doc = json.loads(encode_json(msg))
        jsonschema.validate(doc, json_schema(type(msg)))
    doc = json.loads(encode_json(pose))
    assert doc["timestamp"] == {"sec": 1, "nsec": 500_000_000}
    assert doc["pose"]["position"] == {"x": 1, "y": 2, "z": 3}


def test_wrong_field_type_is_a_decode_error():
    bad = msgspec.msgpack.encode({"name": 3, "values": [], "cov": None})
    with pytest.raises(MessageDecodeError, match="name"):
        decode(bad, Payload)


class WithFloats(Message, frozen=True, kw_only=True):
    ttc: float
    pair: tuple[float, float]
    maybe: float | None = None
    many: list[float] = []


def test_non_finite_floats_survive_json_as_nan():
    from fsw.messages import decode_json

    msg = WithFloats(ttc=float("inf"), pair=(1.0, float("nan")), maybe=None, many=[float("-inf"), 2.0])
    back = decode_json(encode_json(msg), WithFloats)
    assert np.isnan(back.ttc) and back.pair[0] == 1.0 and np.isnan(back.pair[1])
    assert back.maybe is None and np.isnan(back.many[0]) and back.many[1] == 2.0
