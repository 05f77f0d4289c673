"""The precompiled bit-field codec gives exactly what cantools gives for the same DBC.

`encode_frame` / `decode_frame` pack and unpack the payload word from a plan built out of the DBC at
load time; these properties check them byte for byte and value for value against cantools' own
`Message.encode` and `Message.decode_simple` on every frame and page of `rover.dbc`.
"""

from __future__ import annotations

import copy

import can
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from bus.can import CanDecodeError, decode_frame, encode_frame, frame_crc, layout_by_name, layouts
from bus.can.frames import FrameLayout, _bit_field

NAMES = sorted(lay.name for lay in layouts().values())


def _page_values(layout: FrameLayout, page: int, draw: st.DrawFn) -> dict[str, float]:
    """Any in-range value, or exactly a multiple of the resolution (the rounding edge cases)."""
    values: dict[str, float] = {}
    for name in layout.pages[page]:
        span = layout.ranges[name]
        steps = round((span.maximum - span.minimum) / span.scale)
        if draw(st.booleans()):
            values[name] = draw(st.floats(span.minimum, span.maximum, allow_nan=False))
        else:
            values[name] = span.minimum + draw(st.integers(0, steps)) * span.scale
    return values


@st.composite
def frame_values(draw: st.DrawFn) -> tuple[FrameLayout, int, int, dict[str, float]]:
    layout = layout_by_name(draw(st.sampled_from(NAMES)))
    page = draw(st.integers(0, layout.page_count - 1))
    counter = draw(st.integers(0, 15))
    return layout, page, counter, _page_values(layout, page, draw)


def _cantools_bytes(layout: FrameLayout, page: int, counter: int, values: dict[str, float]) -> bytes:
    full: dict[str, float] = dict(values)
    full[layout.counter_signal] = counter
    full[layout.crc_signal] = 0
    if layout.page_signal is not None:
        full[layout.page_signal] = page
    data = bytearray(layout.message.encode(full, scaling=True, strict=False))
    data[layout.crc_index] = frame_crc(layout.frame_id, data, layout.crc_index)
    return bytes(data)


@settings(max_examples=400, deadline=None)
@given(case=frame_values())
def test_encode_gives_the_bytes_cantools_gives(case: tuple[FrameLayout, int, int, dict[str, float]]) -> None:
    layout, page, counter, values = case
    frame = encode_frame(layout, values, counter=counter, page=page)
    assert bytes(frame.data) == _cantools_bytes(layout, page, counter, values)


@settings(max_examples=400, deadline=None)
@given(name=st.sampled_from(NAMES), payload=st.binary(min_size=8, max_size=8))
def test_decode_gives_the_values_cantools_gives(name: str, payload: bytes) -> None:
    layout = layout_by_name(name)
    data = bytearray(payload[: layout.length])
    data[layout.crc_index] = frame_crc(layout.frame_id, data, layout.crc_index)
    frame = can.Message(arbitration_id=layout.frame_id, data=data, is_extended_id=False)
    try:
        decoded = decode_frame(frame)
    except CanDecodeError:
        return
    reference = layout.message.decode_simple(bytes(data), decode_choices=False, scaling=True)
    for signal, value in decoded.signals.items():
        assert value == float(reference[signal])  # type: ignore[arg-type]
        assert repr(value) == repr(float(reference[signal]))  # type: ignore[arg-type]  # same sign of zero
    assert decoded.counter == reference[layout.counter_signal]


def test_every_signal_of_the_dbc_has_a_bit_field_within_the_frame() -> None:
    for layout in layouts().values():
        assert set(layout.fields) == {s.name for s in layout.message.signals}
        for bits in layout.fields.values():
            assert bits.start + bits.length <= 8 * layout.length


def test_a_range_wider_than_its_bits_is_refused_at_load() -> None:
    wide = copy.copy(layout_by_name("LOCO_CMD").message.get_signal_by_name("Loco_Speed"))
    wide.maximum = 10.0
    with pytest.raises(ValueError, match=r"Loco_Speed.*outside its 16 bits"):
        _bit_field(wide, "test")
