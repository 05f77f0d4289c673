"""`fsw run --foxglove`: a live Foxglove WebSocket server on 127.0.0.1 (foxglove-sdk), fed from the bus.

Channels carry exactly what the MCAP recorder writes (same schemas and encodings), so a layout built
on a recording works live and vice versa. The server's time follows simulated time.
"""

from __future__ import annotations

import threading
from collections import Counter
from typing import Any

import foxglove
from foxglove.websocket import ChannelView, Client, ServerListener

from fsw.recorder import channel_layout


class SubscriptionCount(ServerListener):
    """How many clients subscribe to each topic, and a way to wait for the first one."""

    def __init__(self) -> None:
        self.by_topic: Counter[str] = Counter()
        self._cond = threading.Condition()

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        with self._cond:
            self.by_topic[channel.topic] += 1
            self._cond.notify_all()

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self._cond:
            self.by_topic[channel.topic] = max(self.by_topic[channel.topic] - 1, 0)

    def wait_for(self, topic: str, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.by_topic[topic] > 0, timeout=timeout_s)


class LiveServer:
    """Bus tap that logs every message to a Foxglove WebSocket server in its own SDK context."""

    def __init__(self, *, port: int = 8765, host: str = "127.0.0.1", name: str = "rover-fsw") -> None:
        if host not in ("127.0.0.1", "localhost", "::1"):
            raise ValueError(f"live server binds to loopback only, not {host!r}")
        self.context = foxglove.Context()
        self.subscriptions = SubscriptionCount()
        self.server = foxglove.start_server(name=name, host=host, port=port, context=self.context,
                                            server_listener=self.subscriptions)
        self.port = self.server.port
        self._channels: dict[tuple[str, type], tuple[foxglove.Channel, Any]] = {}
        self._last_time_ns = -1
        self.sent = 0

    def record(self, topic: str, msg: Any) -> None:
        key = (topic, type(msg))
        entry = self._channels.get(key)
        if entry is None:
            layout = channel_layout(type(msg))
            schema = foxglove.Schema(name=layout.schema_name, encoding=layout.schema_encoding,
                                     data=layout.schema_data)
            channel = foxglove.Channel(topic, schema=schema, message_encoding=layout.message_encoding,
                                       context=self.context)
            entry = (channel, layout.encode)
            self._channels[key] = entry
        channel, encode = entry
        stamp = msg.header.stamp_ns
        if stamp > self._last_time_ns:
            self.server.broadcast_time(stamp)
            self._last_time_ns = stamp
        channel.log(encode(msg), log_time=stamp)
        self.sent += 1

    def close(self) -> None:
        self.server.stop()
