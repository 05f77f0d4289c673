"""Zenoh backend: the same bus across processes and hosts (eclipse-zenoh 1.x).

Keys are `rover/<id>/<topic>`. Safe defaults: peer mode, listening on loopback only, multicast scouting
off (a zenoh peer otherwise listens on every interface and announces itself); peers find each other by
`connect` endpoints and gossip. Large payloads travel through zenoh's shared-memory transport
optimisation. Local subscribers are served in-process without copying; zenoh subscribers take only
remote samples, decode them (MessagePack + the type named in the attachment), and a malformed sample is
counted in `decode_errors` and dropped — it never takes the receiver down.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable
from typing import Any

import zenoh

from bus.base import KEEP_LATEST, Bus, BusClosed, Subscription, Tap
from fsw.messages import MessageDecodeError, decode, encode, type_name
from fsw.telemetry_file import TelemetryFileError, message_type

ALIVE_PREFIX = "@alive"


def make_config(*, mode: str = "peer", listen: list[str] | None = None, connect: list[str] | None = None,
                multicast_scouting: bool = False, lease_ms: int = 1000, shm: bool = True,
                shm_pool_bytes: int = 64 << 20) -> zenoh.Config:
    """A zenoh config with this project's safe defaults (values are JSON5 strings)."""
    if mode not in ("peer", "client", "router"):
        raise ValueError(f"zenoh mode must be peer, client or router, got {mode!r}")
    if lease_ms < 100 or lease_ms > 1000:
        raise ValueError(f"zenoh lease must be within 100..1000 ms so a dead node is seen within 1 s, got {lease_ms}")
    conf = zenoh.Config()
    conf.insert_json5("mode", json.dumps(mode))
    if mode != "client":
        conf.insert_json5("listen/endpoints", json.dumps(listen if listen is not None else ["tcp/127.0.0.1:0"]))
    conf.insert_json5("connect/endpoints", json.dumps(connect or []))
    conf.insert_json5("scouting/multicast/enabled", json.dumps(multicast_scouting))
    conf.insert_json5("transport/link/tx/lease", str(lease_ms))
    conf.insert_json5("transport/link/tx/keep_alive", "4")
    conf.insert_json5("transport/shared_memory/enabled", json.dumps(shm))
    if shm:
        conf.insert_json5("transport/shared_memory/transport_optimization/pool_size", str(shm_pool_bytes))
    return conf


class ZenohBus(Bus):
    """A bus whose topics are zenoh keys under `rover/<rover_id>/`."""

    def __init__(self, *, rover_id: str = "rover0", mode: str = "peer", listen: list[str] | None = None,
                 connect: list[str] | None = None, multicast_scouting: bool = False, lease_ms: int = 1000,
                 shm: bool = True, node: str = "", announce_now: bool = True) -> None:
        super().__init__()
        self.rover_id = rover_id
        self.prefix = f"rover/{rover_id}"
        self.session = zenoh.open(make_config(mode=mode, listen=listen, connect=connect,
                                              multicast_scouting=multicast_scouting, lease_ms=lease_ms, shm=shm))
        self._by_topic: dict[str, list[Subscription]] = {}
        self._zsubs: dict[str, Any] = {}
        self._publishers: dict[str, Any] = {}
        self._taps: list[Tap] = []
        self._tap_sub: Any = None
        self._lock = threading.RLock()
        self._types: dict[str, type] = {}
        self.node = node
        self.sent_by_topic: dict[str, int] = {}
        self.received_from: dict[tuple[str, str], int] = {}
        self.decode_errors = 0
        self.last_decode_error = ""
        self.received_remote = 0
        self._token: Any = None
        if node and announce_now:
            self.announce(node)

    def announce(self, node: str) -> None:
        """Declare this process alive as `node` (a liveliness token: peers see it vanish within the lease).

        Declare it after the subscriptions, so a peer that sees the token also knows them.
        """
        if self._token is None:
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/{ALIVE_PREFIX}/{node}")

    def key(self, topic: str) -> str:
        return self.prefix + topic

    def endpoints(self) -> list[str]:
        """Locators this session listens on (to give to peers' `connect`)."""
        return [str(loc) for loc in self.session.info.locators()] if hasattr(self.session.info, "locators") else []

    def publish(self, topic: str, msg: Any) -> None:
        if self.closed:
            raise BusClosed(f"publish on {topic}: bus is closed")
        self.published[topic] = self.published.get(topic, 0) + 1
        for sub in self._by_topic.get(topic, ()):
            sub.push(msg)
        with self._lock:
            for tap in self._taps:
                tap(topic, msg)
        publisher = self._publishers.get(topic)
        if publisher is None:
            publisher = self.session.declare_publisher(self.key(topic),
                                                       congestion_control=zenoh.CongestionControl.BLOCK)
            self._publishers[topic] = publisher
        self.sent_by_topic[topic] = self.sent_by_topic.get(topic, 0) + 1
        publisher.put(encode(msg), attachment=f"{type_name(type(msg))}|{self.node}")

    def _decode(self, sample: zenoh.Sample) -> tuple[str, Any] | None:
        topic = str(sample.key_expr)[len(self.prefix):]
        try:
            name = sample.attachment.to_string().partition("|")[0] if sample.attachment is not None else ""
            cls = self._types.get(name)
            if cls is None:
                cls = message_type(name)
                self._types[name] = cls
            return topic, decode(sample.payload.to_bytes(), cls, where=topic)
        except (MessageDecodeError, TelemetryFileError, ValueError, UnicodeDecodeError) as exc:
            self.decode_errors += 1
            self.last_decode_error = f"{topic}: {exc}"
            return None

    def _remote_handler(self, subs: list[Subscription]) -> Callable[[zenoh.Sample], None]:
        def handle(sample: zenoh.Sample) -> None:
            decoded = self._decode(sample)
            if decoded is None:
                return
            self.received_remote += 1
            for sub in list(subs):
                sub.push(decoded[1])
            sender = sample.attachment.to_string().partition("|")[2] if sample.attachment is not None else ""
            key = (sender, decoded[0])
            self.received_from[key] = self.received_from.get(key, 0) + 1

        return handle

    def subscribe(self, topic: str, *, depth: int = 10, policy: str = KEEP_LATEST, name: str = "") -> Subscription:
        if self.closed:
            raise BusClosed(f"subscribe to {topic}: bus is closed")
        sub = Subscription(topic, depth, policy, name)
        subs = self._by_topic.setdefault(topic, [])
        subs.append(sub)
        self.subscriptions.append(sub)
        if topic not in self._zsubs:
            self._zsubs[topic] = self.session.declare_subscriber(self.key(topic), self._remote_handler(subs),
                                                                 allowed_origin=zenoh.Locality.REMOTE)
        return sub

    def delivered(self, sender: str, sent_by_topic: dict[str, int]) -> bool:
        """Has every message `sender` says it published, on the topics this bus subscribes to, arrived?"""
        return all(self.received_from.get((sender, topic), 0) >= count
                   for topic, count in sent_by_topic.items() if topic in self._zsubs)

    def tap(self, callback: Tap) -> None:
        with self._lock:
            self._taps.append(callback)
        if self._tap_sub is None:
            def handle(sample: zenoh.Sample) -> None:
                decoded = self._decode(sample)
                if decoded is None:
                    return
                with self._lock:
                    for tap in self._taps:
                        tap(*decoded)

            self._tap_sub = self.session.declare_subscriber(f"{self.prefix}/**", handle,
                                                            allowed_origin=zenoh.Locality.REMOTE)

    def watch_liveliness(self, on_change: Callable[[str, bool], None]) -> Any:
        """Call `on_change(node, alive)` when a node's liveliness token appears or disappears."""
        prefix = f"{self.prefix}/{ALIVE_PREFIX}/"

        def handle(sample: zenoh.Sample) -> None:
            node = str(sample.key_expr)[len(prefix):]
            on_change(node, sample.kind == zenoh.SampleKind.PUT)

        return self.session.liveliness().declare_subscriber(f"{prefix}**", handle, history=True)

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()
