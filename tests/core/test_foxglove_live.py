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


def test_client_receives_advertised_channels_and_messages():
    server = LiveServer(port=free_port())
    try:
        server.record("/counter/count", Sample(header=Header(seq=1, stamp_ns=5), value=1.0))
        ws = websocket.create_connection(f"ws://127.0.0.1:{server.port}", timeout=5,
                                         subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
        frames = [ws.recv() for _ in range(2)]
        texts = [json.loads(f) for f in frames if isinstance(f, str)]
        ops = {t["op"] for t in texts}
        assert "serverInfo" in ops and "advertise" in ops
        advert = next(t for t in texts if t["op"] == "advertise")
        channel = next(c for c in advert["channels"] if c["topic"] == "/counter/count")
        assert channel["encoding"] == "json" and channel["schemaEncoding"] == "jsonschema"
        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 1, "channelId": channel["id"]}]}))
        server.record("/counter/count", Sample(header=Header(seq=2, stamp_ns=10), value=2.0))
        payload = None
        for _ in range(10):
            frame = ws.recv()
            if isinstance(frame, bytes) and frame[0] == 1:
                payload = frame
                break
        assert payload is not None and b'"value":2.0' in payload
        ws.close()
    finally:
        server.close()
