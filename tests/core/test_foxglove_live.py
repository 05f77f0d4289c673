"""The live Foxglove server on 127.0.0.1: a WebSocket client receives the advertised channels and data."""

from __future__ import annotations

import json
import socket

import websocket

from fsw.examples import Sample
from fsw.foxglove_live import LiveServer
from fsw.messages import Header


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_client_receives_advertised_channels_and_messages() -> None:
    server = LiveServer(port=free_port())
    try:
        server.record("/counter/count", Sample(header=Header(seq=1, stamp_ns=5), value=1.0))
        ws = websocket.create_connection(f"ws://127.0.0.1:{server.port}", timeout=10,
                                         subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
        texts: list[dict] = []
        while not {"serverInfo", "advertise"} <= {t["op"] for t in texts}:
            frame = ws.recv()
            if isinstance(frame, str):
                texts.append(json.loads(frame))
        advert = next(t for t in texts if t["op"] == "advertise")
        channel = next(c for c in advert["channels"] if c["topic"] == "/counter/count")
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel["id"]}]}))
        assert server.subscriptions.wait_for("/counter/count", timeout_s=10.0)
        server.record("/counter/count", Sample(header=Header(seq=2, stamp_ns=20), value=2.0))
        frame = ws.recv()
        while not (isinstance(frame, bytes) and frame[0] == 1):
            frame = ws.recv()
        assert b'"value":2.0' in frame
        assert server.sent == 2
        ws.close()
    finally:
        server.close()
