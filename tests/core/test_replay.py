"""Replay controls (fake clock: no sleeping), re-simulation A == resim(A), damaged and corrupt files."""

from __future__ import annotations

import shutil

import pytest

from fsw.cli import main
from fsw.msgs.core import ClockTick
from fsw.replay import Replayer
from fsw.resim import resimulate
from fsw.telemetry_file import TelemetryFile, TelemetryFileError


class FakeClock:
    """Time advances only when the replayer waits."""

    def __init__(self) -> None:
        self.t = 100.0
        self.waits: list[float] = []

    def now(self) -> float:
        return self.t

    def sleep_until(self, t: float) -> None:
        self.waits.append(t)
        self.t = max(self.t, t)


@pytest.fixture(scope="module")
def toy_mcap(tmp_path_factory):
    out = tmp_path_factory.mktemp("toy")
    assert main(["run", "--deployment", "toy", "--seed", "3", "--out", str(out), "--no-progress"]) == 0
    return out / "telemetry.mcap"


def play(path, **kw):
    seen: list = []
    clock = FakeClock()
    r = Replayer(TelemetryFile(path), lambda t, m: seen.append((t, m)), clock=clock, **kw)
    return r, r.run(), seen, clock


def test_replay_keeps_log_order_and_timing_at_rate(toy_mcap):
    _, stats, seen, clock = play(toy_mcap, rate=2.0, topics="^/counter/count$", publish_clock=False)
    assert stats.messages == 500 and all(t == "/counter/count" for t, _ in seen)
    stamps = [m.header.stamp_ns for _, m in seen]
    assert stamps == sorted(stamps)
    assert clock.waits[-1] - clock.waits[0] == pytest.approx(4.99 / 2.0)
    assert stats.p99_lateness_ms() == 0.0


def test_replay_start_end_exclude_and_clock(toy_mcap):
    _, _stats, seen, _ = play(toy_mcap, rate=0.0, start="1.0", end="2.0", exclude="^/(tlm|camera|fsw)/")
    topics = {t for t, _ in seen}
    assert "/clock" in topics and not any(t.startswith(("/tlm", "/camera", "/fsw")) for t in topics)
    data = [m for t, m in seen if t != "/clock"]
    assert min(m.header.stamp_ns for m in data) >= 1_000_000_000
    assert max(m.header.stamp_ns for m in data) < 2_000_000_000
    clocks = [m for t, m in seen if isinstance(m, ClockTick)]
    assert [c.time_ns for c in clocks] == sorted(c.time_ns for c in clocks)
    order = [(m.header.stamp_ns if not isinstance(m, ClockTick) else m.time_ns) for _, m in seen]
    assert order == sorted(order)


def test_replay_loop_and_pause_step(toy_mcap):
    _r, stats, _seen, _ = play(toy_mcap, rate=0.0, topics="^/integrator/total$", loop=False, publish_clock=False)
    assert stats.messages == 50
    seen2: list = []
    looping = Replayer(TelemetryFile(toy_mcap), lambda t, m: (seen2.append(m), len(seen2) == 120 and looping.stop()),
                       rate=0.0, topics="^/integrator/total$", loop=True, clock=FakeClock(), publish_clock=False)
    looping.run()
    assert len(seen2) == 120 and looping.stats.loops == 3
    stepped: list = []
    paused = Replayer(TelemetryFile(toy_mcap), lambda t, m: stepped.append(m), rate=0.0,
                      topics="^/integrator/total$", clock=FakeClock(), publish_clock=False)
    paused.pause()
    paused.step_once()
    import threading

    th = threading.Thread(target=paused.run)
    th.start()
    th.join(timeout=0.5)
    assert len(stepped) == 1 and th.is_alive()
    paused.resume()
    th.join(timeout=10)
    assert len(stepped) == 50


def test_resimulation_reproduces_every_output_and_reports_divergence(toy_mcap):
    tf = TelemetryFile(toy_mcap)
    same = resimulate(tf, hardware=["counter", "camera"])
    assert same.identical and same.compared["/integrator/total"] == 50 and same.compared["/tlm/monitor"] == 50
    changed = resimulate(TelemetryFile(toy_mcap), hardware=["counter", "camera"],
                         overrides={"monitor": {"limit": 1.0}})
    assert not changed.identical
    d = changed.first_divergence
    assert d is not None and d.topic == "/tlm/monitor" and '"over":true' in d.resimulated


def test_truncated_file_is_recovered_up_to_last_chunk(truncated_toy_mcap):
    cut = truncated_toy_mcap
    tf = TelemetryFile(cut)
    assert not tf.seekable
    msgs = list(tf.iter_messages())
    assert 0 < len(msgs) < 1220 and tf.stats.recovered
    assert main(["replay", str(cut), "--rate", "0"]) == 1  # data after the last complete chunk is lost: said so


def test_corrupt_file_gives_a_clear_error(tmp_path, capsys):
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(b"this is not telemetry at all")
    with pytest.raises(TelemetryFileError, match="not an MCAP file"):
        TelemetryFile(bad)
    assert main(["replay", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "not an MCAP file" in err and "Traceback" not in err


def test_copy_of_file_replays_identically(toy_mcap, tmp_path):
    copy = tmp_path / "copy.mcap"
    shutil.copy(toy_mcap, copy)
    from fsw.resim import _bytes

    a = [(t, _bytes(m)) for t, _, m in TelemetryFile(toy_mcap).iter_messages()]
    b = [(t, _bytes(m)) for t, _, m in TelemetryFile(copy).iter_messages()]
    assert a == b and len(a) == 1225   # 1220 + 5 frames of /tlm/fsw.security (one per health period)


class CountingFile(TelemetryFile):
    """Counts the messages read (decoded) from the file, to see when and whether they are read."""

    read = 0

    def iter_messages(self, *args, **kwargs):
        for item in super().iter_messages(*args, **kwargs):
            self.read += 1
            yield item


def test_each_instant_is_decoded_before_its_first_message_is_published(toy_mcap):
    tf = CountingFile(toy_mcap)
    published: list[tuple[int, int]] = []
    r = Replayer(tf, lambda t, m: published.append((m.header.stamp_ns, tf.read)), rate=1.0, clock=FakeClock(),
                 publish_clock=False)
    r.run()
    stamps = [s for s, _ in published]
    last_of_instant = {s: i for i, s in enumerate(stamps)}
    assert len(published) == 1225 and len(last_of_instant) < 1225
    assert all(read >= last_of_instant[stamp] + 1 for stamp, read in published)


def test_unselected_topics_are_never_decoded(toy_mcap):
    tf = CountingFile(toy_mcap)
    r = Replayer(tf, lambda t, m: None, rate=0.0, topics="^/counter/", exclude="total", clock=FakeClock(),
                 publish_clock=False)
    stats = r.run()
    assert stats.messages == 500 and tf.read == 500 and tf.stats.messages == 500


def test_realtime_priority_checks_its_argument():
    from fsw.replay import realtime_priority

    with realtime_priority(None):
        pass
    with pytest.raises(ValueError, match="--rt-priority"), realtime_priority(1000):
        pass


def test_cli_rt_priority_out_of_range_is_a_usage_error(toy_mcap, capsys):
    assert main(["replay", str(toy_mcap), "--rate", "50", "--rt-priority", "1000", "--no-progress"]) == 2
    assert "--rt-priority must be in" in capsys.readouterr().err


@pytest.mark.parametrize("option", ["--topics", "--exclude"])
def test_cli_bad_topic_pattern_is_bad_input_naming_the_option(toy_mcap, capsys, option):
    assert main(["replay", str(toy_mcap), "--rate", "0", option, "[", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"{option}: bad pattern '[': unterminated character set" in err and "Traceback" not in err
