"""The rover's CAN bus: the DBC (`rover.dbc`), the frame codec and the gateway component.

The codec maps the typed vehicle messages of `fsw.msgs.vehicle` to frames and back; `CanGateway`
(in `bus.can.gateway`, imported on use so this package does not pull in the component model) bridges a
python-can bus and the framework bus, on the flight side or on the hardware (simulator) side.
"""

from __future__ import annotations

from bus.can.codec import (
    AssembledSample,
    Heartbeat,
    SampleAssembler,
    VehicleCanCodec,
    VehicleMessage,
    sender_of,
)
from bus.can.frames import (
    NODE_FSW,
    NODE_HARDWARE,
    CanDecodeError,
    CanEncodeError,
    DecodedFrame,
    FrameLayout,
    RejectReason,
    crc8_sae_j1850,
    decode_frame,
    encode_frame,
    frame_crc,
    layout_by_name,
    layouts,
    load_database,
)

__all__ = [
    "NODE_FSW",
    "NODE_HARDWARE",
    "AssembledSample",
    "CanDecodeError",
    "CanEncodeError",
    "DecodedFrame",
    "FrameLayout",
    "Heartbeat",
    "RejectReason",
    "SampleAssembler",
    "VehicleCanCodec",
    "VehicleMessage",
    "crc8_sae_j1850",
    "decode_frame",
    "encode_frame",
    "frame_crc",
    "layout_by_name",
    "layouts",
    "load_database",
    "sender_of",
]
