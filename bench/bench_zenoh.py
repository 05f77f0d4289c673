"""Zenoh across processes on 127.0.0.1: our bus beside raw zenoh, measured in the same run.

- one-way latency of a 64 B payload (half the round trip through an echo process), median;
- a 1 MB image across processes (one way = round trip minus the small reply's one-way time).

Run: .venv/bin/python bench/bench_zenoh.py
"""

from __future__ import annotations

import socket
import statistics
import subprocess
import sys
import threading
import time

import numpy as np
import zenoh

from bus.zenoh_bus import ZenohBus, make_config
from fsw.examples import Sample
from fsw.msgs.sensors import Image

ROUNDS = 2000


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def echo_raw(port: int) -> None:
    session = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"]))
    pub = session.declare_publisher("bench/pong")
    session.declare_subscriber("bench/ping", lambda s: pub.put(s.payload.to_bytes()[:64]))
    time.sleep(3600)


def echo_bus(port: int) -> None:
    bus = ZenohBus(rover_id="bench", connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"])
    bus.tap(lambda topic, msg: bus.publish("/pong", Sample(value=0.0)) if topic in ("/ping", "/image") else None)
    time.sleep(3600)


def rtts(send: object, wait: threading.Event, rounds: int) -> list[float]:
    out = []
    for _ in range(rounds):
        wait.clear()
        t0 = time.perf_counter()
        send()  # type: ignore[operator]
        if not wait.wait(2.0):
            raise RuntimeError("no echo")
        out.append(time.perf_counter() - t0)
    return out


def measure_raw(port: int) -> float:
    session = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    got = threading.Event()
    session.declare_subscriber("bench/pong", lambda s: got.set())
    child = subprocess.Popen([sys.executable, __file__, "echo-raw", str(port)])
    try:
        pub = session.declare_publisher("bench/ping")
        payload = bytes(64)
        deadline = time.time() + 20
        while time.time() < deadline:
            got.clear()
            pub.put(payload)
            if got.wait(0.2):
                break
        samples = rtts(lambda: pub.put(payload), got, ROUNDS)
    finally:
        child.kill()
        session.close()
    return statistics.median(samples) / 2


def measure_bus(port: int) -> tuple[float, float]:
    bus = ZenohBus(rover_id="bench", listen=[f"tcp/127.0.0.1:{port}"])
    got = threading.Event()
    bus.tap(lambda topic, msg: got.set() if topic == "/pong" else None)
    child = subprocess.Popen([sys.executable, __file__, "echo-bus", str(port)])
    try:
        small = Sample(value=1.0)
        deadline = time.time() + 20
        while time.time() < deadline:
            got.clear()
            bus.publish("/ping", small)
            if got.wait(0.2):
                break
        one_way = statistics.median(rtts(lambda: bus.publish("/ping", small), got, ROUNDS)) / 2
        image = Image(width=1024, height=1024, data=np.zeros((1024, 1024), np.uint8))
        image_rtt = statistics.median(rtts(lambda: bus.publish("/image", image), got, 200))
    finally:
        child.kill()
        bus.close()
    return one_way, image_rtt - one_way


def main() -> None:
    raw = measure_raw(free_port())
    ours, image = measure_bus(free_port())
    print(f"zenoh across processes, 64 B one-way: raw zenoh {raw * 1e6:.0f} us, our bus (typed message, codec) "
          f"{ours * 1e6:.0f} us, ratio {ours / raw:.2f} (target <= 1.3)")
    print(f"1 MB image across processes (our bus, SHM transport optimisation): {image * 1e3:.2f} ms one-way "
          f"(target <= 1 ms)")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "echo-raw":
        echo_raw(int(sys.argv[2]))
    elif len(sys.argv) == 3 and sys.argv[1] == "echo-bus":
        echo_bus(int(sys.argv[2]))
    else:
        main()
