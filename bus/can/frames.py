"""Single CAN frames of the rover DBC: load the database once, encode and validate one frame at a time.

Every frame of `rover.dbc` follows the same end-to-end scheme: a 4-bit rolling counter (`*_Counter`)
and, in the last byte, a CRC-8 SAE J1850 (`*_Crc`) over the 11-bit arbitration id (2 bytes,
little-endian) and every other payload byte. Multi-frame samples carry a multiplexer page (`*_Page`).
Decoding checks, in this order: supported frame kind, known id, length, CRC, page, signal ranges, so a
corrupted frame is reported as a checksum error rather than as whatever garbage it decodes to.

The DBC is the source of truth: at load time each message becomes a plan of bit fields (start bit,
width, sign, cantools' own scaling) that encodes and decodes a 64-bit little-endian word directly, giving
the same bytes and values as cantools' `Message.encode` / `decode_simple` at a fraction of the cost.
"""

from __future__ import annotations

import enum
import functools
import importlib.resources
from collections.abc import Callable
from dataclasses import dataclass, field

import can
import cantools
from cantools.database.can import Database
from cantools.database.can import Message as DbcMessage
from cantools.database.can import Signal as DbcSignal

DBC_RESOURCE = "rover.dbc"

NODE_HARDWARE = "ROVER_HW"
NODE_FSW = "FSW"


class RejectReason(enum.StrEnum):
    """Why a received frame was refused (also the suffix of the gateway's `rejected_*` telemetry)."""

    UNSUPPORTED = "unsupported"
    UNKNOWN_ID = "unknown_id"
    BAD_LENGTH = "bad_length"
    BAD_CHECKSUM = "bad_checksum"
    BAD_MUX = "bad_mux"
    BAD_COUNTER = "bad_counter"
    OUT_OF_RANGE = "out_of_range"


class CanDecodeError(ValueError):
    """A received frame was refused: names the frame (id and DBC name when known) and the problem."""

    def __init__(self, arbitration_id: int, frame_name: str, reason: RejectReason, detail: str) -> None:
        label = f"0x{arbitration_id:03X}" + (f" ({frame_name})" if frame_name else "")
        super().__init__(f"CAN frame {label}: {reason}: {detail}")
        self.arbitration_id = arbitration_id
        self.frame_name = frame_name
        self.reason = reason
        self.detail = detail


class CanEncodeError(ValueError):
    """A value cannot be put on the bus (wrong count, outside the DBC range, unknown enum name)."""


def _crc8_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


_CRC8_TABLE = _crc8_table()


def _crc8_state(state: int, data: bytes | bytearray) -> int:
    table = _CRC8_TABLE
    for byte in data:
        state = table[state ^ byte]
    return state


def crc8_sae_j1850(data: bytes | bytearray) -> int:
    """CRC-8 SAE J1850 (polynomial 0x1D, initial value 0xFF, final xor 0xFF), as AUTOSAR E2E profile 1."""
    return _crc8_state(0xFF, data) ^ 0xFF


def frame_crc(arbitration_id: int, data: bytes | bytearray, crc_index: int) -> int:
    """The CRC a frame must carry at byte `crc_index`: over the id (2 bytes LE) and the other bytes."""
    covered = arbitration_id.to_bytes(2, "little") + bytes(data[:crc_index]) + bytes(data[crc_index + 1 :])
    return crc8_sae_j1850(covered)


@dataclass(frozen=True)
class SignalRange:
    """The physical range the DBC allows for one signal, its resolution, and the bounds checked (the range
    widened by a millionth of the resolution against rounding, as cantools does)."""

    minimum: float
    maximum: float
    scale: float
    low: float
    high: float

    @classmethod
    def of(cls, minimum: float, maximum: float, scale: float) -> SignalRange:
        slack = abs(scale) * 1e-6
        return cls(minimum, maximum, scale, minimum - slack, maximum + slack)

    def contains(self, value: float) -> bool:
        return self.low <= value <= self.high


@dataclass(frozen=True, slots=True)
class BitField:
    """One little-endian integer signal of a frame as bits of the payload word: its raw value times
    `scale` plus `offset` is the physical value, and `to_raw` the inverse (cantools' conversion of the
    same signal, used as is, so values round exactly as cantools rounds them)."""

    name: str
    start: int
    length: int
    signed: bool
    scale: float
    offset: float
    to_raw: Callable[[float], int | float] = field(repr=False, compare=False)
    mask: int = field(init=False, repr=False)
    sign_bit: int = field(init=False, repr=False)
    modulus: int = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "mask", (1 << self.length) - 1)
        object.__setattr__(self, "sign_bit", 1 << (self.length - 1) if self.signed else 0)
        object.__setattr__(self, "modulus", 1 << self.length)

    def raw(self, word: int) -> int:
        """The signal's raw (two's complement decoded) integer in a payload word."""
        raw = (word >> self.start) & self.mask
        return raw - self.modulus if raw & self.sign_bit else raw


@dataclass(frozen=True)
class FrameLayout:
    """What the codec needs to know about one DBC message, checked against the scheme at load time."""

    name: str
    frame_id: int
    length: int
    sender: str
    message: DbcMessage
    counter_signal: str
    crc_signal: str
    crc_index: int
    page_signal: str | None
    page_shift: int
    page_mask: int
    pages: dict[int, tuple[str, ...]]
    ranges: dict[str, SignalRange] = field(repr=False)
    choices: dict[str, dict[int, str]] = field(repr=False)
    page_sets: dict[int, frozenset[str]] = field(repr=False)
    crc_seed: int = field(repr=False)
    fields: dict[str, BitField] = field(repr=False)
    page_fields: dict[int, tuple[BitField, ...]] = field(repr=False)

    @property
    def page_count(self) -> int:
        return len(self.pages)


@dataclass(frozen=True)
class DecodedFrame:
    """One validated frame: its layout, page (0 for single-page frames), counter and payload signals."""

    layout: FrameLayout
    page: int
    counter: int
    signals: dict[str, float]
    data: bytes


@functools.cache
def load_database() -> Database:
    """The rover DBC shipped with this package, parsed once."""
    text = importlib.resources.files("bus.can").joinpath(DBC_RESOURCE).read_text(encoding="utf-8")
    db = cantools.database.load_string(text, database_format="dbc")
    assert isinstance(db, Database)
    return db


def _layout_of(msg: DbcMessage) -> FrameLayout:
    where = f"DBC message {msg.name}"
    by_suffix = {s.name.rsplit("_", 1)[-1]: s for s in msg.signals if s.multiplexer_ids is None}
    counter = by_suffix.get("Counter")
    crc = by_suffix.get("Crc")
    if counter is None or crc is None:
        raise ValueError(f"{where}: every frame needs a *_Counter and a *_Crc signal")
    if crc.length != 8 or crc.start % 8 or crc.start // 8 != msg.length - 1:
        raise ValueError(f"{where}: {crc.name} must be the last byte")
    if any(s.byte_order != "little_endian" for s in msg.signals):
        raise ValueError(f"{where}: the codec supports little-endian (Intel) signals only")
    if len(msg.senders) != 1:
        raise ValueError(f"{where}: needs exactly one sender node, has {msg.senders}")
    mux = [s for s in msg.signals if s.is_multiplexer]
    if len(mux) > 1:
        raise ValueError(f"{where}: at most one multiplexer page signal is supported")
    fixed = {counter.name, crc.name} | {s.name for s in mux}
    pages: dict[int, list[str]] = {}
    for s in msg.signals:
        if s.name in fixed:
            continue
        for page in s.multiplexer_ids or [0]:
            pages.setdefault(page, []).append(s.name)
    if sorted(pages) != list(range(len(pages))):
        raise ValueError(f"{where}: pages must be numbered 0..{len(pages) - 1}, got {sorted(pages)}")
    ranges = {}
    for s in msg.signals:
        if s.minimum is None or s.maximum is None:
            raise ValueError(f"{where}: signal {s.name} needs a [min|max] range")
        ranges[s.name] = SignalRange.of(float(s.minimum), float(s.maximum), float(s.conversion.scale))
    choices = {s.name: {int(k): str(v) for k, v in s.choices.items()} for s in msg.signals if s.choices}
    fields = {s.name: _bit_field(s, where) for s in msg.signals}
    page_signal = mux[0] if mux else None
    return FrameLayout(
        name=msg.name, frame_id=msg.frame_id, length=msg.length, sender=msg.senders[0], message=msg,
        counter_signal=counter.name, crc_signal=crc.name, crc_index=crc.start // 8,
        page_signal=page_signal.name if page_signal else None,
        page_shift=page_signal.start if page_signal else 0,
        page_mask=(1 << page_signal.length) - 1 if page_signal else 0,
        pages={k: tuple(v) for k, v in sorted(pages.items())}, ranges=ranges, choices=choices,
        page_sets={k: frozenset(v) for k, v in pages.items()},
        crc_seed=_crc8_state(0xFF, msg.frame_id.to_bytes(2, "little")),
        fields=fields, page_fields={k: tuple(fields[n] for n in v) for k, v in sorted(pages.items())})


def _bit_field(signal: DbcSignal, where: str) -> BitField:
    """The bit field of a DBC signal, refusing what the word codec cannot carry exactly: float signals,
    and ranges whose raw values would not fit the signal's width (they would wrap silently)."""
    conversion = signal.conversion
    if conversion.is_float:
        raise ValueError(f"{where}: signal {signal.name} is a float signal; the codec supports integer signals")
    if signal.start + signal.length > 64:
        raise ValueError(f"{where}: signal {signal.name} does not fit in 8 bytes")
    bit_field = BitField(signal.name, signal.start, signal.length, signal.is_signed, conversion.scale,
                         conversion.offset, conversion.numeric_scaled_to_raw)
    low, high = (-(1 << (signal.length - 1)), (1 << (signal.length - 1)) - 1) if signal.is_signed \
        else (0, (1 << signal.length) - 1)
    if signal.minimum is not None and signal.maximum is not None:
        for bound in (signal.minimum, signal.maximum):
            raw = bit_field.to_raw(float(bound))
            if not low <= raw <= high:
                raise ValueError(f"{where}: signal {signal.name} range bound {bound} needs raw value {raw}, "
                                 f"outside its {signal.length} bits")
    return bit_field


@functools.cache
def layouts() -> dict[int, FrameLayout]:
    """Every frame of the DBC by arbitration id."""
    db = load_database()
    found = {}
    for msg in db.messages:
        if msg.is_extended_frame or msg.is_fd or msg.frame_id > 0x7FF:
            raise ValueError(f"DBC message {msg.name}: the rover bus uses classic frames with 11-bit ids")
        found[msg.frame_id] = _layout_of(msg)
    return found


@functools.cache
def layout_by_name(name: str) -> FrameLayout:
    """The layout of DBC message `name` (KeyError naming the known ones otherwise)."""
    for layout in layouts().values():
        if layout.name == name:
            return layout
    known = ", ".join(sorted(lay.name for lay in layouts().values()))
    raise KeyError(f"no CAN frame named {name!r} in {DBC_RESOURCE} (known: {known})")


def encode_frame(layout: FrameLayout, signals: dict[str, float], *, counter: int, page: int = 0,
                 timestamp: float = 0.0) -> can.Message:
    """One frame of `layout`: payload `signals` of `page`, rolling `counter` (mod 16) and its CRC.

    Values are checked against the DBC ranges first, so the error names the signal, its value and range.
    """
    expected = layout.page_sets.get(page)
    if expected is None:
        raise CanEncodeError(f"{layout.name} has no page {page} (pages 0..{layout.page_count - 1})")
    if signals.keys() != expected:
        raise CanEncodeError(f"{layout.name} page {page} carries {', '.join(layout.pages[page])}, "
                             f"got {', '.join(sorted(signals))}")
    ranges = layout.ranges
    for name, value in signals.items():
        span = ranges[name]
        if not isinstance(value, _NUMBER):
            raise CanEncodeError(f"{layout.name}.{name} = {value!r} is not a number")
        if not span.low <= value <= span.high:  # also refuses NaN and infinities
            raise CanEncodeError(f"{layout.name}.{name} = {value:g} is outside the DBC range "
                                 f"[{span.minimum:g}, {span.maximum:g}]")
    fields = layout.fields
    counter_bits = fields[layout.counter_signal]
    word = (counter & 0xF & counter_bits.mask) << counter_bits.start
    if layout.page_signal is not None:
        word |= (page & layout.page_mask) << layout.page_shift
    for name, value in signals.items():
        bits = fields[name]
        word |= (int(bits.to_raw(value)) & bits.mask) << bits.start
    data = bytearray(word.to_bytes(layout.length, "little"))
    data[layout.crc_index] = _crc8_state(layout.crc_seed, data[: layout.crc_index]) ^ 0xFF
    return can.Message(arbitration_id=layout.frame_id, data=data, is_extended_id=False, timestamp=timestamp)


_NUMBER = (int, float)


def decode_frame(frame: can.Message) -> DecodedFrame:
    """Validate and decode one received frame (stateless); raises CanDecodeError saying what is wrong."""
    frame_id = frame.arbitration_id
    if frame.is_error_frame or frame.is_remote_frame or frame.is_fd or frame.is_extended_id:
        kind = ("error" if frame.is_error_frame else "remote" if frame.is_remote_frame
                else "CAN FD" if frame.is_fd else "extended-id")
        raise CanDecodeError(frame_id, "", RejectReason.UNSUPPORTED,
                             f"{kind} frame, the rover bus carries classic data frames with 11-bit ids")
    layout = layouts().get(frame_id)
    if layout is None:
        raise CanDecodeError(frame_id, "", RejectReason.UNKNOWN_ID, f"id not defined in {DBC_RESOURCE}")
    data = bytes(frame.data)
    if len(data) != layout.length or frame.dlc != layout.length:
        raise CanDecodeError(frame_id, layout.name, RejectReason.BAD_LENGTH,
                             f"{len(data)} data bytes (DLC {frame.dlc}), expected {layout.length}")
    expected_crc = _crc8_state(layout.crc_seed, data[: layout.crc_index]) ^ 0xFF
    if data[layout.crc_index] != expected_crc:
        raise CanDecodeError(frame_id, layout.name, RejectReason.BAD_CHECKSUM,
                             f"CRC 0x{data[layout.crc_index]:02X}, computed 0x{expected_crc:02X}")
    word = int.from_bytes(data, "little")
    page = 0
    if layout.page_signal is not None:
        page = (word >> layout.page_shift) & layout.page_mask
        if page not in layout.pages:
            raise CanDecodeError(frame_id, layout.name, RejectReason.BAD_MUX,
                                 f"{layout.page_signal} = {page}, defined pages 0..{layout.page_count - 1}")
    payload: dict[str, float] = {}
    ranges = layout.ranges
    for bits in layout.page_fields[page]:
        raw = (word >> bits.start) & bits.mask
        if raw & bits.sign_bit:
            raw -= bits.modulus
        value = float(raw * bits.scale + bits.offset)
        span = ranges[bits.name]
        if not span.low <= value <= span.high:
            raise CanDecodeError(frame_id, layout.name, RejectReason.OUT_OF_RANGE,
                                 f"{bits.name} = {value:g} outside the DBC range "
                                 f"[{span.minimum:g}, {span.maximum:g}]")
        payload[bits.name] = value
    counter_bits = layout.fields[layout.counter_signal]
    counter = int(counter_bits.raw(word) * counter_bits.scale + counter_bits.offset)
    return DecodedFrame(layout=layout, page=page, counter=counter, signals=payload, data=data)
