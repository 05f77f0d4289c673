"""The codec's contract: every decode failure is a MessageDecodeError (nesting depth limited, crafted
array headers refused), valid messages round-trip exactly, NaN survives JSON and the zenoh wire, and the
zenoh bus counts every bad sample."""

from __future__ import annotations

import importlib
import itertools
import math
import os
import socket
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import msgspec
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from fsw.messages import (
    _HEADER_LEN,
    MAX_NESTING_DEPTH,
    Header,
    Message,
    MessageDecodeError,
    decode,
    decode_json,
    encode,
    encode_json,
    with_header,
)
from fsw.msgs.core import Event
from fsw.msgs.nav import HazardMap

MESSAGE_MODULES = ["fsw.msgs.core", "fsw.msgs.fdir", "fsw.msgs.foxglove", "fsw.msgs.mission", "fsw.msgs.nav",
                   "fsw.msgs.sensors", "fsw.msgs.vehicle", "fsw.examples", "hil_sim.truth",
                   "components.modes.messages", "components.safeguard.messages", "components.camera.component"]


def message_types() -> list[type[Message]]:
    """Every message type of the project (subclasses of Message in its message modules)."""
    for name in MESSAGE_MODULES:
        importlib.import_module(name)
    found: list[type[Message]] = []
    todo = list(Message.__subclasses__())
    while todo:
        cls = todo.pop()
        found.append(cls)
        todo.extend(cls.__subclasses__())
    return sorted({c for c in found if not c.__module__.startswith("tests")}, key=lambda c: c.__qualname__)


TYPES = message_types()


def test_every_message_module_contributes_types():
    assert len(TYPES) >= 30 and {t.__module__ for t in TYPES} >= {"fsw.msgs.core", "fsw.msgs.nav"}


# -- deterministic cases that failed before -----------------------------------------------------------


def nested_msgpack(depth: int) -> bytes:
    return msgspec.msgpack.encode({"args": {"a": msgspec.Raw(b"\x91" * depth + b"\xc0")}})


def nested_json(depth: int) -> bytes:
    return b'{"args":{"a":' + b"[" * depth + b"]" * depth + b"}}"


@pytest.mark.parametrize("depth", [MAX_NESTING_DEPTH + 1, 5_000, 200_000])
def test_nested_payloads_beyond_the_depth_limit_are_decode_errors(depth):
    for data, decoder in ((nested_msgpack(depth), decode), (nested_json(depth), decode_json)):
        with pytest.raises(MessageDecodeError, match="levels deep") as info:
            decoder(data, Event, where="/fsw/events")
        assert "Event" in str(info.value) and "/fsw/events" in str(info.value)


def test_nesting_up_to_the_limit_still_decodes():
    depth = MAX_NESTING_DEPTH - 3  # message, args, its value: three levels of the budget
    assert decode(nested_msgpack(depth), Event).args["a"] is not None
    assert decode_json(nested_json(depth), Event).args["a"] is not None


def array_ext(header: Any, body: bytes = b"", *, raw_meta: bytes | None = None) -> msgspec.msgpack.Ext:
    meta = raw_meta if raw_meta is not None else msgspec.msgpack.encode(header)
    return msgspec.msgpack.Ext(1, _HEADER_LEN.pack(len(meta)) + meta + body)


def hazard_with(ext: Any) -> bytes:
    return msgspec.msgpack.encode({"resolution_m": 1.0, "origin_x_m": 0.0, "origin_y_m": 0.0, "step_m": ext,
                                   "tilt_deg": ext, "roughness_m": ext, "goodness": ext})


CRAFTED = {
    "huge shape, S0 dtype": array_ext(("|S0", [2**63])),
    "shape times itemsize overflows": array_ext(("<f8", [2**40, 2**40, 2**40])),
    "negative dimension": array_ext(("<f8", [-1]), b"\x00" * 8),
    "strides given (negative)": array_ext(("<f8", [2], [-8]), b"\x00" * 16),
    "empty void dtype": array_ext(("|V0", [5])),
    "object dtype": array_ext(("|O", [1]), b"\x00" * 8),
    "sub-array dtype": array_ext(("(1000000000,)i4", [1])),
    "structured dtype": array_ext(("i4,f8", [1]), b"\x00" * 12),
    "empty unicode dtype": array_ext(("<U0", [3])),
    "dtype not a string": array_ext((123, [1])),
    "not a dtype": array_ext(("float128x", [1])),
    "shape not a list": array_ext(("<f8", "x")),
    "bool dimension": array_ext(("<f8", [True]), b"\x00" * 8),
    "too many dimensions": array_ext(("<f8", [1] * 40), b"\x00" * 8),
    "header longer than the extension": msgspec.msgpack.Ext(1, _HEADER_LEN.pack(500) + b"\x92"),
    "extension without header": msgspec.msgpack.Ext(1, b"\x01"),
    "deeply nested header": array_ext(None, raw_meta=b"\x91" * 30_000 + b"\xc0"),
    "payload shorter than the shape": array_ext(("<f8", [4]), b"\x00" * 8),
    "unknown extension": msgspec.msgpack.Ext(9, b""),
}


@pytest.mark.parametrize("name", sorted(CRAFTED))
def test_crafted_array_headers_are_decode_errors(name):
    with pytest.raises(MessageDecodeError, match="HazardMap"):
        decode(hazard_with(CRAFTED[name]), HazardMap, where="/nav/hazard")


def hazard_with_nans() -> HazardMap:
    grid = np.arange(16, dtype=np.float32).reshape(4, 4)
    grid[1, 2] = grid[3, 0] = np.nan
    return HazardMap(header=Header(seq=1, stamp_ns=5, source="stereo"), resolution_m=0.2, origin_x_m=0.0,
                     origin_y_m=float("nan"), step_m=grid, tilt_deg=grid, roughness_m=grid, goodness=grid)


def test_nan_arrays_come_back_from_json_as_nan_and_go_on_the_wire():
    msg = hazard_with_nans()
    back = decode_json(encode_json(msg), HazardMap)
    assert back.step_m.dtype.kind == "f" and np.array_equal(back.step_m, msg.step_m, equal_nan=True)
    assert math.isnan(back.origin_y_m)
    wire = decode(encode(back), HazardMap)
    assert np.array_equal(wire.goodness, msg.goodness, equal_nan=True)


@pytest.mark.parametrize("bad", [b'[[1, "a"]]', b"[[1, 2], [3]]", b'[{"a": 1}]'])
def test_json_arrays_that_are_not_numbers_are_decode_errors(bad):
    data = encode_json(hazard_with_nans()).replace(b'"goodness":[', b'"goodness":' + bad + b',"x":[', 1)
    with pytest.raises(MessageDecodeError, match="HazardMap"):
        decode_json(data, HazardMap)


# -- zenoh: every bad sample counted; replay of a real recording with NaN ----------------------------

_ids = itertools.count()


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture
def pair() -> Iterator[tuple[Any, Any]]:
    from bus.zenoh_bus import ZenohBus

    port = free_port()
    rover = f"codec{os.getpid()}x{next(_ids)}"
    a = ZenohBus(rover_id=rover, listen=[f"tcp/127.0.0.1:{port}"], node="a")
    b = ZenohBus(rover_id=rover, connect=[f"tcp/127.0.0.1:{port}"], node="b", tap_remote=False)
    yield a, b
    b.close()
    a.close()


class Arrivals:
    """Wakes the test whenever bus `b` has delivered a remote sample (no polling, no sleeping)."""

    def __init__(self, bus: Any) -> None:
        self.cond = threading.Condition()
        bus.add_arrival_listener(self._notify)

    def _notify(self) -> None:
        with self.cond:
            self.cond.notify_all()

    def wait_for(self, predicate: Callable[[], bool], what: str, timeout_s: float = 20.0) -> None:
        with self.cond:
            assert self.cond.wait_for(predicate, timeout=timeout_s), f"no {what} within {timeout_s} s"


def connected(a: Any, b: Any) -> None:
    up = threading.Event()
    a.watch_liveliness(lambda node, alive: up.set() if node == "b" and alive else None)
    b.announce("b")
    assert up.wait(20.0), "bus b never reached bus a"


def test_the_zenoh_bus_counts_every_bad_sample(pair):
    a, b = pair
    sub = b.subscribe("/nav/hazard", depth=10, policy="keep_all")
    arrivals = Arrivals(b)
    connected(a, b)
    a.publish("/nav/hazard", hazard_with_nans())
    arrivals.wait_for(lambda: b.delivered("a", {"/nav/hazard": 1}), "the first good sample")
    publisher = a._publishers["/nav/hazard"]
    attachment = "fsw.msgs.nav.HazardMap|a"
    for payload in (b"\xc1garbage", hazard_with(CRAFTED["huge shape, S0 dtype"]), nested_msgpack(100_000)):
        publisher.put(payload, attachment=attachment)
    publisher.put(msgspec.msgpack.encode({"args": {"a": msgspec.Raw(b"\x91" * 100_000 + b"\xc0")}}),
                  attachment="fsw.msgs.core.Event|a")
    a.publish("/nav/hazard", hazard_with_nans())
    arrivals.wait_for(lambda: b.delivered("a", {"/nav/hazard": 2}), "the second good sample")
    assert b.decode_errors == 4, b.last_decode_error
    assert len(sub.drain()) == 2


def recording_with_nans(path: Path) -> Path:
    from fsw.recorder import McapRecorder

    recorder = McapRecorder(path, chunk_size=4096)
    for i in range(5):
        msg = with_header(hazard_with_nans(), Header(seq=i, stamp_ns=1_000_000 * i, source="stereo"))
        recorder.record("/nav/hazard", msg)
        recorder.record("/nav/event", with_header(Event(message="m", args={"x": float("nan")}),
                                                  Header(seq=i, stamp_ns=1_000_000 * i, source="stereo")))
    recorder.close()
    return path


def test_fsw_replay_over_zenoh_plays_a_recording_holding_nan(tmp_path, capsys):
    from fsw.cli import main

    path = recording_with_nans(tmp_path / "nan.mcap")
    assert main(["replay", str(path), "--backend", "zenoh", "--rate", "0"]) == 0
    assert "replayed 10 messages" in capsys.readouterr().out


def test_replayed_nan_arrays_arrive_intact_over_zenoh(pair, tmp_path):
    from fsw.replay import Replayer
    from fsw.telemetry_file import TelemetryFile

    a, b = pair
    sub = b.subscribe("/nav/hazard", depth=10, policy="keep_all")
    arrivals = Arrivals(b)
    connected(a, b)
    stats = Replayer(TelemetryFile(recording_with_nans(tmp_path / "nan.mcap")), a.publish, rate=0).run()
    assert stats.messages == 10
    arrivals.wait_for(lambda: b.delivered("a", {"/nav/hazard": 5}), "five hazard maps")
    got = sub.drain()
    expected = hazard_with_nans()
    assert len(got) == 5 and all(np.array_equal(m.goodness, expected.goodness, equal_nan=True) for m in got)
    assert all(math.isnan(m.origin_y_m) for m in got) and b.decode_errors == 0


# -- properties over every message type ---------------------------------------------------------------

scalars = st.none() | st.booleans() | st.integers(-(2**63), 2**63 - 1) | st.floats() | st.text(max_size=8)
json_values = st.recursive(scalars, lambda inner: st.lists(inner, max_size=3)
                           | st.dictionaries(st.text(max_size=4), inner, max_size=3), max_leaves=8)
array_dtypes = st.sampled_from([np.float32, np.float64, np.uint8, np.int16, np.int64, np.bool_])
arrays = hnp.arrays(array_dtypes, hnp.array_shapes(min_dims=0, max_dims=3, max_side=4))


def bounded(lo: Any, hi: Any, gt: Any, lt: Any) -> dict[str, Any]:
    out: dict[str, Any] = {}
    if lo is not None or gt is not None:
        out["min_value"] = lo if lo is not None else gt
    if hi is not None or lt is not None:
        out["max_value"] = hi if hi is not None else lt
    return out


def strategy_for(t: msgspec.inspect.Type) -> st.SearchStrategy[Any]:
    """Valid values of a msgspec type (constraints respected)."""
    mi = msgspec.inspect
    if isinstance(t, mi.BoolType):
        return st.booleans()
    if isinstance(t, mi.IntType):
        b = bounded(t.ge, t.le, None if t.gt is None else t.gt + 1, None if t.lt is None else t.lt - 1)
        return st.integers(b.get("min_value", -(2**63)), b.get("max_value", 2**63 - 1))
    if isinstance(t, mi.FloatType):
        b = bounded(t.ge, t.le, t.gt, t.lt)
        if b:
            return st.floats(**b, exclude_min=t.gt is not None, exclude_max=t.lt is not None)
        return st.floats(allow_nan=True, allow_infinity=True)
    if isinstance(t, mi.StrType):
        return st.text(min_size=t.min_length or 0, max_size=min(t.max_length or 12, 12))
    if isinstance(t, mi.NoneType):
        return st.none()
    if isinstance(t, mi.BytesType):
        return st.binary(max_size=16)
    if isinstance(t, mi.AnyType):
        return json_values
    if isinstance(t, mi.CustomType) and t.cls is np.ndarray:
        return arrays
    if isinstance(t, mi.EnumType):
        return st.sampled_from(list(t.cls))
    if isinstance(t, mi.LiteralType):
        return st.sampled_from(list(t.values))
    if isinstance(t, mi.UnionType):
        return st.one_of([strategy_for(x) for x in t.types])
    if isinstance(t, mi.ListType):
        return st.lists(strategy_for(t.item_type), max_size=3)
    if isinstance(t, mi.VarTupleType):
        return st.lists(strategy_for(t.item_type), max_size=3).map(tuple)
    if isinstance(t, mi.TupleType):
        return st.tuples(*[strategy_for(x) for x in t.item_types])
    if isinstance(t, mi.DictType):
        return st.dictionaries(strategy_for(t.key_type), strategy_for(t.value_type), max_size=3)
    if isinstance(t, mi.StructType):
        return st.fixed_dictionaries({f.name: strategy_for(f.type) for f in t.fields}).map(lambda kw: t.cls(**kw))
    raise AssertionError(f"no strategy for {t}")


messages = st.sampled_from(TYPES).flatmap(lambda typ: strategy_for(msgspec.inspect.type_info(typ)))


def canonical(value: Any) -> Any:
    """A comparable form: floats by their bits (NaN equal to itself), arrays by dtype, shape and bytes."""
    if isinstance(value, np.ndarray):
        return ("array", value.dtype.str, value.shape, value.tobytes())
    if isinstance(value, float):
        return ("float", "nan" if math.isnan(value) else value.hex())
    if isinstance(value, msgspec.Struct):
        return (type(value).__name__, tuple((f, canonical(getattr(value, f))) for f in value.__struct_fields__))
    if isinstance(value, (list, tuple)):
        return (type(value).__name__, tuple(canonical(v) for v in value))
    if isinstance(value, dict):
        return ("dict", tuple((canonical(k), canonical(v)) for k, v in value.items()))
    return (type(value).__name__, value)


def mutate(data: bytes, how: str, at: int, value: int) -> bytes:
    at = at % (len(data) + 1)
    if how == "flip" and data:
        return data[:at % len(data)] + bytes([data[at % len(data)] ^ (1 << (value % 8))]) + data[at % len(data) + 1:]
    if how == "truncate":
        return data[:at]
    if how == "nest":
        return data[:at] + b"\x91" * (value * 7) + data[at:]
    if how == "json nest":
        return data[:at] + b"[" * (value * 7) + data[at:]
    return data[:at] + bytes([value % 256]) * (value % 9) + data[at:]


FUZZ = dict(deadline=None, database=None, derandomize=True,
            suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


def only_decode_errors(data: bytes, typ: type[Message]) -> None:
    for decoder in (decode, decode_json):
        try:
            decoder(data, typ, where="/fuzz")
        except MessageDecodeError as exc:
            assert typ.__name__ in str(exc) and exc.reason


def decode_contract(examples: int) -> Callable[[], None]:
    @settings(max_examples=examples, **FUZZ)
    @given(msg=messages, how=st.sampled_from(["flip", "truncate", "nest", "json nest", "insert"]),
           at=st.integers(0, 1 << 16), value=st.integers(0, 4000), noise=st.binary(max_size=64),
           other=st.sampled_from(TYPES))
    def check(msg: Message, how: str, at: int, value: int, noise: bytes, other: type[Message]) -> None:
        typ = type(msg)
        wire = encode(msg)
        back = decode(wire, typ)
        assert canonical(back) == canonical(msg), f"{typ.__name__} did not round-trip exactly"
        only_decode_errors(mutate(wire, how, at, value), typ)
        only_decode_errors(mutate(encode_json(msg), how, at, value), typ)
        only_decode_errors(noise, other)
        only_decode_errors(wire, other)

    return check


def test_codec_round_trips_and_refuses_bad_bytes_only_with_decode_errors():
    decode_contract(100)()


@pytest.mark.slow
@pytest.mark.fuzz
def test_codec_round_trips_and_refuses_bad_bytes_only_with_decode_errors_2000_examples():
    decode_contract(2000)()
