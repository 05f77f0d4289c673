"""Zenoh across processes on 127.0.0.1: our bus beside raw zenoh, measured in the same run.

- one-way latency of a 64 B payload (half the round trip through an echo process), median;
- a 1 MB image across processes, one way (round trip minus the small reply's one-way time), median:
  raw zenoh putting bytes (zenoh's own SHM transport optimisation), raw zenoh putting a buffer of its
  shared-memory provider, and our bus (typed `Image`, codec, explicit SHM above 64 KiB; and without);
- the cost of the split run's authenticated bus (fsw.bus_auth): our bus peer to peer (as before), through
  a hub (the clock leader's router, the other side a client) without authentication, and through the
  same hub with zenoh user/password authentication and the shipped ACL (toy_split's, the echo holding
  the follower `flight`'s credentials, so every sample it sends is checked on ingress): 64 B one-way
  latency and 1 MB one way as above, and the throughput of a burst of 64 B samples client -> hub;
- with `--kill N`: how long after a part is killed (SIGKILL) the ground reports it lost, N times, on the
  three-process `toy_split` deployment, beside raw zenoh's own liveliness (a child process holding a
  token, killed; the time until the parent sees the token gone), same zenoh configuration;
- with `--sil SECONDS`: the SIL `default` scenario in one process and split over three processes
  (fsw/deployments/sil_split.toml; with `--can` also sil_split_can.toml, CAN over udp_multicast in a
  network namespace), realtime factor of each (median over `--repeats`) and the ratios.

Run: .venv/bin/python bench/bench_zenoh.py [--kill 5] [--sil 20 --repeats 3 [--can]]
"""

from __future__ import annotations

import argparse
import json
import re
import shutil
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import zenoh

from bus.zenoh_bus import ZenohAuth, ZenohBus, make_config
from fsw import deployment as deployment_mod
from fsw.bus_auth import RunInfo, acl_config, create_run, load_run, make_private_dir
from fsw.examples import Sample
from fsw.msgs.sensors import Image
from fsw.provenance import banner

ROUNDS = 2000
IMAGE_ROUNDS = 200
BURST = 5000
BURST_ROUNDS = 5
RUN_ID = "rbench"
PING, IMAGE, BURST_TOPIC, PONG = "/counter/count", "/camera/image", "/counter/burst", "/integrator/total"
"""Topics of toy_split's leader (hw) and of its follower (flight), so the shipped ACL lets the echo answer."""
IMAGE_BYTES = 1 << 20
ROOT = Path(__file__).resolve().parents[1]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def echo_raw(port: int) -> None:
    session = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"]))
    pub = session.declare_publisher("bench/pong")
    session.declare_subscriber("bench/ping", lambda s: pub.put(s.payload.to_bytes()[:64]))
    time.sleep(3600)


def echo_bus(port: int, topology: str, run_dir: str) -> None:
    """The echo side of our bus: a peer (`peer`), or a client of this process's hub, plain (`hub`) or
    authenticated as toy_split's `flight` (`auth`). Answers a ping or an image with one Sample, a burst
    request with as many Samples as it asks for."""
    endpoint = [f"tcp/127.0.0.1:{port}"]
    if topology == "peer":
        bus = ZenohBus(rover_id="bench", run_id=RUN_ID, connect=endpoint, listen=["tcp/127.0.0.1:0"])
    else:
        creds = load_run(Path(run_dir)).credentials("flight") if topology == "auth" else None
        bus = ZenohBus(rover_id="bench", run_id=RUN_ID, mode="client", connect=endpoint,
                       auth=ZenohAuth(creds.user, creds.password) if creds else None, connect_timeout_ms=20_000)
    reply = Sample(value=0.0)

    def answer(topic: str, msg: object) -> None:
        if topic in (PING, IMAGE):
            bus.publish(PONG, reply)
        elif topic == BURST_TOPIC and isinstance(msg, Sample):
            for _ in range(int(msg.value)):
                bus.publish(PONG, reply)

    bus.tap(answer)
    time.sleep(3600)


class Link:
    """One side of a ping-pong with an echo process: sends, and an event set when the echo comes back."""

    def __init__(self, name: str, child: subprocess.Popen[bytes], got: threading.Event,
                 sends: dict[str, Callable[[], None]], close: Callable[[], None]) -> None:
        self.name = name
        self.child = child
        self.got = got
        self.sends = sends
        self.close_session = close
        self.rtts: dict[str, list[float]] = {kind: [] for kind in sends}
        self.rates: list[float] = []
        self.burst: Callable[[], None] | None = None

    def measure(self, kind: str, rounds: int) -> None:
        send = self.sends[kind]
        for _ in range(rounds):
            self.got.clear()
            t0 = time.perf_counter()
            send()
            if not self.got.wait(2.0):
                raise RuntimeError(f"{self.name}: no echo")
            self.rtts[kind].append(time.perf_counter() - t0)

    def warm_up(self) -> None:
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            self.got.clear()
            self.sends["small"]()
            if self.got.wait(0.2):
                for kind in self.sends:
                    self.measure(kind, 3)
                self.rtts = {kind: [] for kind in self.sends}
                return
        raise RuntimeError(f"{self.name}: echo process did not answer within 20 s")

    def measure_burst(self) -> None:
        """Messages per second of one burst of BURST samples from the echo to this process."""
        if self.burst is None:
            return
        self.got.clear()
        t0 = time.perf_counter()
        self.burst()
        if not self.got.wait(30.0):
            raise RuntimeError(f"{self.name}: burst of {BURST} did not arrive")
        self.rates.append(BURST / (time.perf_counter() - t0))

    def median(self, kind: str) -> float:
        return statistics.median(self.rtts[kind])

    def close(self) -> None:
        self.child.kill()
        self.child.wait()
        self.close_session()


def raw_link() -> Link:
    """Raw zenoh: 64 B, 1 MB as bytes (zenoh's SHM transport optimisation), 1 MB in an SHM provider buffer."""
    port = free_port()
    session = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    got = threading.Event()
    session.declare_subscriber("bench/pong", lambda s: got.set())
    child = subprocess.Popen([sys.executable, __file__, "echo-raw", str(port)], cwd=ROOT)
    pub = session.declare_publisher("bench/ping", congestion_control=zenoh.CongestionControl.BLOCK)
    small, image = bytes(64), bytes(IMAGE_BYTES)
    provider = zenoh.shm.ShmProvider.default_backend(16 << 20)
    policy = zenoh.shm.BlockOn(zenoh.shm.GarbageCollect())

    def put_shm() -> None:
        buf = provider.alloc(IMAGE_BYTES, policy=policy)
        buf[:] = image
        pub.put(buf)

    return Link("raw zenoh", child, got, {"small": lambda: pub.put(small), "image": lambda: pub.put(image),
                                          "image_shm": put_shm}, session.close)


def bus_link(shm_threshold: int, topology: str = "peer") -> Link:
    """Our bus: a 64 B `Sample`, a 1 MB `Image`, a burst of 64 B Samples back; `topology` peer, hub or auth
    (this process is then the hub: a router, with toy_split's ACL and a fresh run's dictionary for auth)."""
    port = free_port()
    listen = [f"tcp/127.0.0.1:{port}"]
    run: RunInfo | None = None
    if topology == "peer":
        bus = ZenohBus(rover_id="bench", run_id=RUN_ID, listen=listen, shm_threshold_bytes=shm_threshold)
    else:
        auth = None
        if topology == "auth":
            run = create_run(make_private_dir(), ["hw", "flight", "ground"], rover_id="bench")
            dep = deployment_mod.load(ROOT / "fsw" / "deployments" / "toy_split.toml")
            creds = run.credentials("hw")
            auth = ZenohAuth(creds.user, creds.password, dictionary_file=str(run.dictionary_file),
                             access_control=acl_config(dep, f"rover/bench/{RUN_ID}", "hw"))
        bus = ZenohBus(rover_id="bench", run_id=RUN_ID, mode="router", listen=listen, connect=[], auth=auth,
                       shm_threshold_bytes=shm_threshold)
    got = threading.Event()
    expected = [1]
    seen = [0]

    def on_pong(topic: str, msg: object) -> None:
        if topic == PONG:
            seen[0] += 1
            if seen[0] >= expected[0]:
                got.set()

    def send(topic: str, msg: object, count: int = 1) -> Callable[[], None]:
        def go() -> None:
            seen[0], expected[0] = 0, count
            bus.publish(topic, msg)
        return go

    bus.tap(on_pong)
    child = subprocess.Popen([sys.executable, __file__, "echo-bus", str(port), topology,
                              str(run.directory) if run else ""], cwd=ROOT)
    small = Sample(value=1.0)
    image = Image(width=1024, height=1024, data=np.zeros((1024, 1024), np.uint8))

    def close() -> None:
        bus.close()
        if run is not None:
            shutil.rmtree(run.directory, ignore_errors=True)

    link = Link(f"our bus ({topology})", child, got, {"small": send(PING, small), "image": send(IMAGE, image)},
                close)
    link.burst = send(BURST_TOPIC, Sample(value=float(BURST)), BURST)
    return link


def measure_latencies(blocks: int = 10) -> dict[str, float]:
    """One-way times, median over `blocks` interleaved blocks of each link (load drifts hit all alike)."""
    links = {"raw": raw_link(), "ours": bus_link(64 << 10), "ours_no_shm": bus_link(1 << 40),
             "hub": bus_link(64 << 10, "hub"), "auth": bus_link(64 << 10, "auth")}
    try:
        for link in links.values():
            link.warm_up()
        for block in range(blocks):
            for link in links.values():
                for kind in link.sends:
                    link.measure(kind, ROUNDS // blocks if kind == "small" else IMAGE_ROUNDS // blocks)
                if block < BURST_ROUNDS:
                    link.measure_burst()
    finally:
        for link in links.values():
            link.close()
    out: dict[str, float] = {}
    for name, link in links.items():
        small = link.median("small") / 2
        out[f"{name}_small"] = small
        for kind in link.sends:
            if kind != "small":
                out[f"{name}_{kind}"] = link.median(kind) - small
        if link.rates:
            out[f"{name}_rate"] = statistics.median(link.rates)
    return out


def alive_raw(port: int) -> None:
    """Child of the raw liveliness baseline: hold a token until killed."""
    session = zenoh.open(make_config(connect=[f"tcp/127.0.0.1:{port}"], listen=["tcp/127.0.0.1:0"]))
    session.liveliness().declare_token("bench/alive/child")
    time.sleep(3600)


def raw_loss_latency() -> float:
    """Seconds from killing a child holding a zenoh liveliness token until this process sees it gone."""
    port = free_port()
    session = zenoh.open(make_config(listen=[f"tcp/127.0.0.1:{port}"]))
    up, gone = threading.Event(), threading.Event()

    def changed(sample: zenoh.Sample) -> None:
        (up if sample.kind == zenoh.SampleKind.PUT else gone).set()

    session.liveliness().declare_subscriber("bench/alive/**", changed)
    child = subprocess.Popen([sys.executable, __file__, "alive-raw", str(port)], cwd=ROOT)
    try:
        if not up.wait(30.0):
            raise RuntimeError("raw liveliness: the child's token did not appear within 30 s")
        time.sleep(1.0)
        killed = time.monotonic()
        child.kill()
        if not gone.wait(30.0):
            raise RuntimeError("raw liveliness: the token did not vanish within 30 s")
        return time.monotonic() - killed
    finally:
        child.kill()
        child.wait()
        session.close()


def split_loss_latency(tmp: Path) -> float:
    """Seconds from killing the flight part of a running `toy_split` until the ground prints it lost."""
    text = (ROOT / "fsw" / "deployments" / "toy_split.toml").read_text()
    text = re.sub(r"tcp/127\.0\.0\.1:\d+", f"tcp/127.0.0.1:{free_port()}", text)
    text = re.sub(r"^duration_s = .*$", "duration_s = 600.0", text, flags=re.M)
    dep = tmp / f"split{time.monotonic_ns()}.toml"
    dep.write_text(text.replace('rover_id = "toy"', f'rover_id = "kill{time.monotonic_ns()}"'))

    def part(name: str, *extra: str) -> subprocess.Popen[str]:
        return subprocess.Popen([sys.executable, "-m", "fsw.cli", "node", "--deployment", str(dep), "--part", name,
                                 *extra], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)

    def read_until(proc: subprocess.Popen[str], text: str) -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            if text in line:
                return
        raise RuntimeError(f"ground exited before printing {text!r}")

    procs = {"ground": part("ground", "--out", str(tmp / dep.stem)), "flight": part("flight"), "hw": part("hw")}
    try:
        read_until(procs["ground"], "peers up")
        time.sleep(2.0)
        killed = time.monotonic()
        procs["flight"].kill()
        read_until(procs["ground"], "node 'flight' lost")
        return time.monotonic() - killed
    finally:
        for proc in procs.values():
            proc.kill()
            proc.wait()


def bench_kill(repeats: int) -> None:
    raw, ours = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for _ in range(repeats):
            raw.append(raw_loss_latency())
            ours.append(split_loss_latency(Path(tmp)))
    print(f"killed process reported lost (median of {repeats}): raw zenoh liveliness "
          f"{statistics.median(raw) * 1e3:.0f} ms, our ground (3-process toy_split) "
          f"{statistics.median(ours) * 1e3:.0f} ms (worst {max(ours) * 1e3:.0f} ms), ratio "
          f"{statistics.median(ours) / statistics.median(raw):.2f} (target: reported within 1 s)")


def sil_run(variant: str, seconds: float, out: Path) -> float:
    """Realtime factor of one SIL `default` run: `single` (one process), `split` (sil_split.toml) or
    `split_can` (sil_split_can.toml, in a network namespace). For a split, the clock leader's own figure
    (start-up of the processes excluded)."""
    scenario = ["--scenario", "default", "--duration", str(seconds), "--out", str(out)]
    if variant == "single":
        cmd = [sys.executable, "-m", "fsw.cli", "run", *scenario, "--no-progress"]
        summary = out / "summary.json"
    else:
        netns = ["--netns"] if variant == "split_can" else []
        cmd = [sys.executable, "-m", "fsw.node", *netns, "--deployment", f"sil_{variant}", *scenario]
        summary = out / "sim" / "summary.json"
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True)
    return float(json.loads(summary.read_text())["realtime_factor"])


def bench_sil(seconds: float, repeats: int, variants: list[str]) -> None:
    factors: dict[str, list[float]] = {v: [] for v in variants}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            for variant in variants:
                factors[variant].append(sil_run(variant, seconds, Path(tmp) / f"{variant}{i}"))
    single = statistics.median(factors["single"])
    print(f"SIL default, {seconds:g} s simulated, realtime factor (median of {repeats}): one process x{single:.2f} "
          f"{factors['single']}")
    for variant in variants[1:]:
        median = statistics.median(factors[variant])
        print(f"  {variant} (3 processes): x{median:.2f} {factors[variant]}, "
              f"ratio to one process {median / single:.2f}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--sil", type=float, default=0.0, help="also run the SIL split vs single (sim seconds)")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--kill", type=int, default=0, help="also time N kill-to-reported-lost rounds")
    parser.add_argument("--can", action="store_true",
                        help="with --sil: also the split with CAN over udp_multicast (needs unshare -rn)")
    args = parser.parse_args()
    t = measure_latencies()
    print(f"zenoh across processes, 64 B one-way: raw zenoh {t['raw_small'] * 1e6:.0f} us, our bus (typed message, "
          f"codec) {t['ours_small'] * 1e6:.0f} us, ratio {t['ours_small'] / t['raw_small']:.2f} (target <= 1.3)")
    print(f"1 MB across processes, one-way: raw zenoh bytes {t['raw_image'] * 1e3:.2f} ms, raw zenoh SHM buffer "
          f"{t['raw_image_shm'] * 1e3:.2f} ms; our bus Image {t['ours_image'] * 1e3:.2f} ms with SHM buffers "
          f"(ratio {t['ours_image'] / t['raw_image']:.2f} vs raw bytes, {t['ours_image'] / t['raw_image_shm']:.2f} "
          f"vs raw SHM), {t['ours_no_shm_image'] * 1e3:.2f} ms without (target <= 1 ms)")
    print(f"authenticated bus (median): 64 B one-way peer-to-peer {t['ours_small'] * 1e6:.0f} us, via hub "
          f"{t['hub_small'] * 1e6:.0f} us, via hub with usrpwd+ACL {t['auth_small'] * 1e6:.0f} us (ratio to hub "
          f"{t['auth_small'] / t['hub_small']:.2f}, to peer {t['auth_small'] / t['ours_small']:.2f}); 1 MB one-way "
          f"{t['ours_image'] * 1e3:.2f} / {t['hub_image'] * 1e3:.2f} / {t['auth_image'] * 1e3:.2f} ms; burst of "
          f"{BURST} x 64 B client->hub {t['ours_rate']:.0f} / {t['hub_rate']:.0f} / {t['auth_rate']:.0f} msg/s "
          f"(auth/hub {t['auth_rate'] / t['hub_rate']:.2f})")
    if args.kill > 0:
        bench_kill(args.kill)
    if args.sil > 0:
        bench_sil(args.sil, args.repeats, ["single", "split", *(["split_can"] if args.can else [])])


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "echo-raw":
        echo_raw(int(sys.argv[2]))
    elif len(sys.argv) == 5 and sys.argv[1] == "echo-bus":
        echo_bus(int(sys.argv[2]), sys.argv[3], sys.argv[4])
    elif len(sys.argv) == 3 and sys.argv[1] == "alive-raw":
        alive_raw(int(sys.argv[2]))
    else:
        print(banner("bench_zenoh"))
        main()
