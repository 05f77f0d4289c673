"""Framework core benchmarks, each beside a baseline measured in the same run.

- in-process publish -> delivery of a small message (median), beside a bare Python callback call;
- scheduler overhead per component step, beside calling the same `step` directly in a loop;
- recorder: small messages/s and image MB/s, beside the bare mcap writer writing the same bytes.

Run: .venv/bin/python bench/bench_core.py
"""

from __future__ import annotations

import io
import statistics
import time
from collections.abc import Callable

import numpy as np
from mcap.writer import CompressionType, Writer

from bus.inprocess import InProcessBus
from fsw.clock import SimClock
from fsw.component import Component, Output
from fsw.context import StepContext
from fsw.examples import Sample
from fsw.messages import Header, encode_json
from fsw.msgs.foxglove import Time
from fsw.msgs.sensors import Image
from fsw.params import NoParams
from fsw.provenance import banner
from fsw.recorder import McapRecorder, _encode_image
from fsw.scheduler import RateGroupSpec, Scheduler


def median_ns(fn: Callable[[], None], repeats: int = 20_000) -> float:
    samples = []
    for _ in range(repeats):
        t0 = time.perf_counter_ns()
        fn()
        samples.append(time.perf_counter_ns() - t0)
    return statistics.median(samples)


def bench_publish() -> None:
    bus = InProcessBus()
    sub = bus.subscribe("/x", depth=1)
    msg = Sample(value=1.0)
    box: list[object] = []

    def callback(m: object) -> None:
        box.append(m)
        box.clear()

    def via_bus() -> None:
        bus.publish("/x", msg)
        sub.pop_latest()

    def bare() -> None:
        callback(msg)

    ours = median_ns(via_bus) / 1e3
    base = median_ns(bare) / 1e3
    print(f"publish->delivery (small msg): median {ours:.2f} us   bare callback {base:.2f} us   "
          f"ratio {ours / base:.1f}x   target <= 5 us: {'OK' if ours <= 5 else 'MISSED'}")


class Emitter(Component):
    out = Output(Sample)

    def step(self, ctx: StepContext) -> None:
        ctx.emit(self.out, Sample(value=ctx.t))


class Idle(Component):
    def step(self, ctx: StepContext) -> None:
        pass


def bench_scheduler() -> None:
    n_components, ticks = 20, 2000
    for cls in (Idle, Emitter):
        bus = InProcessBus()
        sched = Scheduler(bus, base_rate_hz=100, groups=[RateGroupSpec("g", 100)], clock=SimClock())
        comps = [cls(f"c{i}", NoParams()) for i in range(n_components)]
        for c in comps:
            sched.add(c, group="g")
        t0 = time.perf_counter_ns()
        sched.run(max_ticks=ticks)
        framework = (time.perf_counter_ns() - t0) / (ticks * n_components)
        ctxs = [sched.runners[c.name].ctx for c in comps]
        t0 = time.perf_counter_ns()
        for _ in range(ticks):
            for c, ctx in zip(comps, ctxs, strict=True):
                c.step(ctx)
        direct = (time.perf_counter_ns() - t0) / (ticks * n_components)
        overhead = (framework - direct) / 1e3
        print(f"scheduler ({cls.__name__} step): {framework / 1e3:.2f} us per step via scheduler, "
              f"{direct / 1e3:.2f} us called directly -> overhead {overhead:.2f} us per step   "
              f"target <= 10 us: {'OK' if overhead <= 10 else 'MISSED'}")


def bench_recorder_small() -> None:
    n = 100_000
    msgs = [Sample(header=Header(seq=i, stamp_ns=i * 1000, source="b"), value=float(i)) for i in range(n)]
    out = io.BytesIO()
    rec = McapRecorder(out, compression="lz4", chunk_size=1 << 20, flush_interval_s=1.0)
    t0 = time.perf_counter()
    for m in msgs:
        rec.record("/small", m)
    rec.close()
    ours = n / (time.perf_counter() - t0)
    payloads = [encode_json(m) for m in msgs]
    out2 = io.BytesIO()
    w = Writer(out2, chunk_size=1 << 20, compression=CompressionType.LZ4)
    w.start()
    sid = w.register_schema("s", "jsonschema", b"{}")
    cid = w.register_channel("/small", "json", sid)
    t0 = time.perf_counter()
    for i, p in enumerate(payloads):
        w.add_message(cid, log_time=i * 1000, data=p, publish_time=i * 1000, sequence=i)
    w.finish()
    bare = n / (time.perf_counter() - t0)
    print(f"recorder small messages: {ours / 1e3:.0f}k msg/s (encode + write)   bare mcap writer of pre-encoded "
          f"bytes {bare / 1e3:.0f}k msg/s   ratio {bare / ours:.2f}   target >= 100k/s: "
          f"{'OK' if ours >= 100e3 else 'MISSED'}")


def bench_recorder_images() -> None:
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, (512, 512), dtype=np.uint8) for _ in range(8)]
    n = 400
    msgs = [Image(header=Header(seq=i, stamp_ns=i * 10**8), timestamp=Time.from_ns(i * 10**8), camera="c",
                  width=512, height=512, data=frames[i % 8]) for i in range(n)]
    nbytes = n * 512 * 512
    out = io.BytesIO()
    rec = McapRecorder(out, compression="lz4", chunk_size=4 << 20)
    t0 = time.perf_counter()
    for m in msgs:
        rec.record("/img", m)
    rec.close()
    ours = nbytes / (time.perf_counter() - t0) / 1e6
    encoded = [_encode_image(m) for m in msgs]
    out2 = io.BytesIO()
    w = Writer(out2, chunk_size=4 << 20, compression=CompressionType.LZ4)
    w.start()
    sid = w.register_schema("foxglove.RawImage", "protobuf", b"")
    cid = w.register_channel("/img", "protobuf", sid)
    t0 = time.perf_counter()
    for i, p in enumerate(encoded):
        w.add_message(cid, log_time=i, data=p, publish_time=i, sequence=i)
    w.finish()
    bare = nbytes / (time.perf_counter() - t0) / 1e6
    print(f"recorder images (512x512 mono8, LZ4): {ours:.0f} MB/s   bare mcap writer {bare:.0f} MB/s   "
          f"ratio {bare / ours:.2f} (target <= 1.3)   target >= 300 MB/s: {'OK' if ours >= 300 else 'MISSED'}")


if __name__ == "__main__":
    print(banner("bench_core"))
    bench_publish()
    bench_scheduler()
    bench_recorder_small()
    bench_recorder_images()
