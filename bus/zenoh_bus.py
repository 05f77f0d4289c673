"""Zenoh backend: the same bus across processes and hosts (eclipse-zenoh 1.x).

Keys are `rover/<id>/<topic>`, or `rover/<id>/<run id>/<topic>` for a run's own session. Safe defaults: peer
mode, listening on loopback only, multicast scouting off (a zenoh peer otherwise listens on every interface
and announces itself); peers find each other by `connect` endpoints and gossip. With `auth` (ZenohAuth) a
session authenticates by zenoh's user/password and, as the hub others connect to, accepts only the users of
its dictionary and filters what they send by its access control list (fsw.bus_auth builds both for a split
run). Payloads of `shm_threshold_bytes` or more (images) are written straight into a zenoh shared-memory
buffer, so a peer on the same host maps them instead of receiving a copy over TCP (zenoh falls back to the
network for peers elsewhere). Local subscribers are served in-process without copying; remote samples are
decoded once (MessagePack + the type named in the attachment) and handed to the subscriptions of their topic
and to every tap; a malformed sample (bad payload, nesting beyond the codec's depth limit, a crafted array
header, an unknown type, a bad attachment) is counted in `decode_errors` and dropped — it never takes the
receiver down.

For lock-step across processes (fsw.lockstep) the bus counts messages sent per topic and received per
(sender, topic), tells listeners when remote samples arrive, and can hold remote samples of chosen
topics back until `release_held` (the scheduler's command and fault intake, see fsw.node).
"""

from __future__ import annotations

import json
import threading
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import zenoh

from bus.base import KEEP_LATEST, Bus, BusClosed, Subscription, Tap
from fsw.messages import MessageDecodeError, decode, encode, type_name
from fsw.telemetry_file import TelemetryFileError, message_type

ALIVE_PREFIX = "@alive"
DEFAULT_SHM_THRESHOLD = 64 << 10


@dataclass(frozen=True)
class ZenohAuth:
    """Zenoh's user/password authentication (`transport/auth/usrpwd`) and, for the session others connect
    to, the dictionary of accepted users and its access control list (`access_control`)."""

    user: str
    password: str
    dictionary_file: str = ""
    access_control: dict[str, Any] | None = None


def make_config(*, mode: str = "peer", listen: list[str] | None = None, connect: list[str] | None = None,
                multicast_scouting: bool = False, lease_ms: int = 1000, shm: bool = True,
                shm_pool_bytes: int = 16 << 20, auth: ZenohAuth | None = None,
                connect_timeout_ms: int | None = None) -> zenoh.Config:
    """A zenoh config with this project's safe defaults (values are JSON5 strings).

    With `auth`, the session authenticates as `auth.user` to the sessions it connects to and, given a
    dictionary file, accepts only the users listed there and applies `auth.access_control` to them.
    """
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
    if connect_timeout_ms is not None:
        conf.insert_json5("connect/timeout_ms", str(connect_timeout_ms))
    if auth is not None:
        conf.insert_json5("transport/auth/usrpwd/user", json.dumps(auth.user))
        conf.insert_json5("transport/auth/usrpwd/password", json.dumps(auth.password))
        if auth.dictionary_file:
            conf.insert_json5("transport/auth/usrpwd/dictionary_file", json.dumps(auth.dictionary_file))
        if auth.access_control is not None:
            conf.insert_json5("access_control", json.dumps(auth.access_control))
    return conf


class ShmWriter:
    """Puts large payloads into buffers of a zenoh shared-memory pool (one copy, no TCP for local peers).

    The pool is mapped on the first large payload (that takes milliseconds, once); a payload that does
    not fit (the pool is full of buffers peers still hold) is sent the ordinary way and counted. Where
    the pool cannot be created at all (no POSIX shared memory, e.g. in some namespaces), every payload
    goes the ordinary way and `unavailable` says why.
    """

    def __init__(self, pool_bytes: int) -> None:
        if pool_bytes < 1 << 20:
            raise ValueError(f"shared-memory pool must be at least 1 MiB, got {pool_bytes} bytes")
        self.pool_bytes = pool_bytes
        self.sent = 0
        self.fallbacks = 0
        self.unavailable = ""
        self._provider: Any = None
        self._policy = zenoh.shm.GarbageCollect()

    def payload(self, data: bytes) -> Any:
        """A shared-memory buffer holding `data`, or `data` itself when the pool has no room."""
        if self.unavailable:
            self.fallbacks += 1
            return data
        if self._provider is None:
            try:
                self._provider = zenoh.shm.ShmProvider.default_backend(self.pool_bytes)
            except zenoh.ZError as exc:
                self.unavailable = str(exc)
                self.fallbacks += 1
                return data
        try:
            buf = self._provider.alloc(len(data), policy=self._policy)
        except zenoh.ZError:
            self.fallbacks += 1
            return data
        buf[:] = data
        self.sent += 1
        return buf


class ZenohBus(Bus):
    """A bus whose topics are zenoh keys under `rover/<rover_id>/` (`rover/<rover_id>/<run_id>/` in a run).

    `build` names the code this process runs; it rides in the liveliness token, and a peer whose token
    names another build is reported to `on_build_mismatch(node, build)` instead of coming up.
    """

    def __init__(self, *, rover_id: str = "rover0", mode: str = "peer", listen: list[str] | None = None,
                 connect: list[str] | None = None, multicast_scouting: bool = False, lease_ms: int = 1000,
                 shm: bool = True, shm_pool_bytes: int = 16 << 20,
                 shm_threshold_bytes: int = DEFAULT_SHM_THRESHOLD, tap_remote: bool = True, node: str = "",
                 announce_now: bool = True, run_id: str = "", auth: ZenohAuth | None = None,
                 connect_timeout_ms: int | None = None, build: str = "") -> None:
        super().__init__()
        if shm_threshold_bytes < 1:
            raise ValueError(f"zenoh shm_threshold_bytes must be >= 1, got {shm_threshold_bytes}")
        self.rover_id = rover_id
        self.run_id = run_id
        self.prefix = f"rover/{rover_id}/{run_id}" if run_id else f"rover/{rover_id}"
        self.build = build
        self.on_build_mismatch: Callable[[str, str], None] | None = None
        self.session = zenoh.open(make_config(mode=mode, listen=listen, connect=connect,
                                              multicast_scouting=multicast_scouting, lease_ms=lease_ms, shm=shm,
                                              shm_pool_bytes=shm_pool_bytes, auth=auth,
                                              connect_timeout_ms=connect_timeout_ms))
        self.shm = ShmWriter(shm_pool_bytes) if shm else None
        self.shm_threshold_bytes = shm_threshold_bytes
        self.tap_remote = tap_remote
        self._by_topic: dict[str, list[Subscription]] = {}
        self._zsubs: dict[str, Any] = {}
        self._remote_topics: set[str] = set()
        self._publishers: dict[str, Any] = {}
        self._taps: list[Tap] = []
        self._tap_sub: Any = None
        self._lock = threading.RLock()
        self._types: dict[str, type] = {}
        self._arrival_listeners: list[Callable[[], None]] = []
        self._held_topics: frozenset[str] = frozenset()
        self._held: list[tuple[str, Any]] = []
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
            suffix = f"/{self.build}" if self.build else ""
            self._token = self.session.liveliness().declare_token(f"{self.prefix}/{ALIVE_PREFIX}/{node}{suffix}")

    def key(self, topic: str) -> str:
        return self.prefix + topic

    def endpoints(self) -> list[str]:
        """Locators this session listens on (to give to peers' `connect`)."""
        return [str(loc) for loc in self.session.info.locators()] if hasattr(self.session.info, "locators") else []

    # -- publishing ------------------------------------------------------------------------------------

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
        data = encode(msg)
        payload = self.shm.payload(data) if self.shm is not None and len(data) >= self.shm_threshold_bytes else data
        publisher.put(payload, attachment=f"{type_name(type(msg))}|{self.node}")

    # -- receiving -------------------------------------------------------------------------------------

    def _decode(self, topic: str, sample: zenoh.Sample, type_name_: str) -> Any | None:
        try:
            cls = self._types.get(type_name_)
            if cls is None:
                cls = message_type(type_name_)
                self._types[type_name_] = cls
            return decode(sample.payload.to_bytes(), cls, where=topic)
        except (MessageDecodeError, TelemetryFileError, ValueError) as exc:
            self._count_decode_error(topic, str(exc))
        except Exception as exc:  # anything else a hostile sample provokes is counted the same way
            self._count_decode_error(topic, f"{type(exc).__name__}: {exc}")
        return None

    def _count_decode_error(self, topic: str, reason: str) -> None:
        with self._lock:
            self.decode_errors += 1
            self.last_decode_error = f"{topic}: {reason}"

    def _on_sample(self, sample: zenoh.Sample) -> None:
        """One remote sample: decode it once, then subscriptions (or the held list), counts, taps, listeners."""
        topic = str(sample.key_expr)[len(self.prefix):]
        try:
            attachment = sample.attachment.to_string() if sample.attachment is not None else ""
        except Exception as exc:  # not UTF-8, or not a string at all
            self._count_decode_error(topic, f"attachment: {exc}")
            return
        type_name_, _, sender = attachment.partition("|")
        msg = self._decode(topic, sample, type_name_)
        if msg is None:
            return
        with self._lock:
            self.received_remote += 1
            if topic in self._held_topics:
                self._held.append((topic, msg))
            else:
                for sub in self._by_topic.get(topic, ()):
                    sub.push(msg)
            key = (sender, topic)
            self.received_from[key] = self.received_from.get(key, 0) + 1
            for tap in self._taps:
                tap(topic, msg)
        for listener in self._arrival_listeners:
            listener()

    def subscribe(self, topic: str, *, depth: int = 10, policy: str = KEEP_LATEST, name: str = "") -> Subscription:
        if self.closed:
            raise BusClosed(f"subscribe to {topic}: bus is closed")
        sub = Subscription(topic, depth, policy, name)
        with self._lock:
            self._by_topic.setdefault(topic, []).append(sub)
            self.subscriptions.append(sub)
            self._remote_topics.add(topic)
            if self._tap_sub is None and topic not in self._zsubs:
                self._zsubs[topic] = self.session.declare_subscriber(self.key(topic), self._on_sample,
                                                                     allowed_origin=zenoh.Locality.REMOTE)
        return sub

    def tap(self, callback: Tap) -> None:
        """Every message: local ones as published, remote ones as they arrive.

        With a tap, one wildcard zenoh subscriber serves the taps and every subscription (each remote
        sample is decoded once); the per-topic subscribers are dropped. With `tap_remote=False` the taps
        see only the remote samples of subscribed topics, and this process is not sent the others.
        """
        with self._lock:
            self._taps.append(callback)
            if self._tap_sub is not None or not self.tap_remote:
                return
            self._tap_sub = self.session.declare_subscriber(f"{self.prefix}/**", self._on_sample,
                                                            allowed_origin=zenoh.Locality.REMOTE)
            zsubs, self._zsubs = self._zsubs, {}
        for zsub in zsubs.values():
            zsub.undeclare()

    # -- lock-step support -----------------------------------------------------------------------------

    def delivered(self, sender: str, sent_by_topic: dict[str, int]) -> bool:
        """Has every message `sender` says it published, on the topics this bus subscribes to, arrived?"""
        return all(self.received_from.get((sender, topic), 0) >= count
                   for topic, count in sent_by_topic.items() if topic in self._remote_topics)

    def add_arrival_listener(self, listener: Callable[[], None]) -> None:
        """Call `listener()` (in a zenoh thread) after each remote sample has been delivered and counted."""
        self._arrival_listeners.append(listener)

    def hold_remote(self, topics: Iterable[str]) -> None:
        """Keep remote samples of `topics` from their subscriptions until `release_held` (counted on arrival)."""
        with self._lock:
            self._held_topics = frozenset(topics)

    def release_held(self) -> int:
        """Deliver the held samples to their subscriptions, oldest first; returns how many."""
        with self._lock:
            held, self._held = self._held, []
            for topic, msg in held:
                for sub in self._by_topic.get(topic, ()):
                    sub.push(msg)
        return len(held)

    # -- liveliness and closing ------------------------------------------------------------------------

    def watch_liveliness(self, on_change: Callable[[str, bool], None]) -> Any:
        """Call `on_change(node, alive)` when a node's liveliness token appears or disappears."""
        prefix = f"{self.prefix}/{ALIVE_PREFIX}/"

        def handle(sample: zenoh.Sample) -> None:
            node, _, build = str(sample.key_expr)[len(prefix):].partition("/")
            up = sample.kind == zenoh.SampleKind.PUT
            if up and self.build and build != self.build:
                if self.on_build_mismatch is not None:
                    self.on_build_mismatch(node, build or "an unnamed build")
                return
            on_change(node, up)

        return self.session.liveliness().declare_subscriber(f"{prefix}**", handle, history=True)

    def close(self) -> None:
        if self.closed:
            return
        super().close()
        if self._token is not None:
            self._token.undeclare()
        self.session.close()
