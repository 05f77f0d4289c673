"""`fsw node --deployment FILE --part NAME`: one part of a split deployment, over zenoh.

Parts with components step lock-step on the distributed clock (the `clock_leader` part leads); a part
without components is a passive ground station: it records everything, reports nodes that die or hang
(zenoh liveliness, lease <= 1 s), and writes the run's summary when the leader stops.

So that a split run gives what one process gives: a follower holds the scheduler's intake (commands,
fault injection) back one tick, as one process takes in tick k+1 what the simulator sent in tick k; a
hardware-side part does not open the fault-injection test port (it targets flight components); CAN
gateways of different parts may share a channel only over `udp_multicast` (python-can's virtual bus
exists inside one process), only between the clock leader and one follower, and only in a network
namespace with nothing but loopback: their frames are then counted and released in lock-step
(fsw.lockstep.CanLedger).

The bus between the parts is authenticated (fsw.bus_auth): each run has a private run directory with a
run id (in every key expression), a free 127.0.0.1 port for the clock leader's hub (a zenoh router that
alone listens, checks user/password and applies the run's ACL) and one credential per part; the other
parts are zenoh clients of the hub. `--all` makes the run directory and passes it (`--run DIR`); a part
started alone joins its deployment's default run (`--endpoint` overrides the hub's address). Parts
announce their build (package version + commit) in their liveliness token and refuse a peer that runs
another (exit 2).

`python -m fsw.node --deployment FILE [--scenario S] [--duration D] --out DIR [--netns]` starts every
part in its own `fsw node` process (`--netns`: all inside a new network namespace with only loopback
and a multicast route on it) and waits for them (`launch_parts`).

Exit codes are the run verdict's (fsw.verdict). The part without components owns the run's summary and
judges the whole run (collisions, goal, every component as the health reports show it, every message
that reached it logged, every stepping part finished: the leader stopped, each follower answered its
last `go`); a stepping part judges what it holds (its components, its recording, lock-step). SIGINT,
SIGTERM and SIGHUP stop a part as they stop `fsw run` (a stepping part stops stepping and says so to the
ground in a `part_interrupted` event, the clock leader's stop ends the run everywhere; the ground waits
up to SIGNAL_GRACE_S for the leader's stop, then writes what it has) and it exits 128 + the signal's
number; so does the ground when a part it heard from was interrupted. `--all` forwards those signals to
every part and returns the worst (highest) exit code of its parts.
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import shutil
import signal
import socket
import subprocess
import sys
import threading
import time
from collections import defaultdict
from pathlib import Path
from typing import Any

import can
import msgspec
import zenoh

from bus.can.gateway import CanGateway, CanGatewayParams
from bus.zenoh_bus import ZenohAuth, ZenohBus
from fsw import deployment as deployment_mod
from fsw.bus_auth import (
    RunDirError,
    RunInfo,
    acl_config,
    build_tag,
    bus_rover_id,
    create_run,
    join_default_run,
    leave_default_run,
    load_run,
    make_private_dir,
)
from fsw.cli import EXIT_FAILED, EXIT_OK, UsageError, check_at_least, check_duration, resolve_deployment
from fsw.context import EVENTS_TOPIC
from fsw.deployment import Deployment
from fsw.lockstep import DONE_TOPIC, GO_TOPIC, STOP_TICK, CanLedger, LockstepClock, LockstepTimeout
from fsw.messages import Header
from fsw.msgs.core import ClockTick, Event, Severity
from fsw.msgs.foxglove import Time
from fsw.runtime import STOP_SIGNALS, StopOnSignal, System, with_verdict, write_summary_or_say_why
from fsw.scheduler import COMMAND_TOPIC, FAULT_PORT_TOPIC, FRAMEWORK
from fsw.summary import INTERRUPTED_EVENT
from fsw.verdict import SIGNAL_EXIT_BASE, run_verdict

INTAKE_TOPICS = (COMMAND_TOPIC, FAULT_PORT_TOPIC)
"""Topics the scheduler takes before a tick's rate groups run: a follower holds them back one tick."""


def load_for_node(args: argparse.Namespace) -> tuple[Deployment, str, int, float]:
    overrides: dict[str, dict[str, Any]] = {}
    label = ""
    duration = args.duration
    seed = args.seed
    if args.scenario:
        prepared = importlib.import_module("hil_sim.scenario").prepare_run(args.scenario, args.seed)
        overrides = prepared.overrides
        label, seed = prepared.name, prepared.seed
        duration = duration if duration is not None else prepared.time_limit_s
    dep = deployment_mod.load(resolve_deployment(args.deployment), overrides=overrides)
    if dep.spec.bus.backend != "zenoh":
        raise UsageError(f"{dep.source}: fsw node needs bus.backend = 'zenoh', not {dep.spec.bus.backend!r}")
    return dep, label or dep.spec.name, dep.spec.seed if seed is None else seed, (
        duration if duration is not None else dep.spec.duration_s)


CLIENT_CONNECT_TIMEOUT_MS = 60_000
"""How long a part waits for the clock leader's hub to accept it before it gives up."""


def make_bus(dep: Deployment, part: str, run: RunInfo) -> ZenohBus:
    """The part's zenoh session in run `run`: the clock leader's is the run's router (it alone listens, on
    the run's endpoint, and authenticates and filters the others by fsw.bus_auth's ACL); the others are
    clients of it, authenticated by their own credentials, listening nowhere.

    Only a recording or passive part is sent every topic; a stepping part receives the topics it
    subscribes to (its summary covers what it sees, the ground's is the run's).
    """
    opts = dict(dep.spec.bus.options)
    opts.pop("endpoint", None)
    opts.pop("rover_id", None)
    leader = next((p.name for p in dep.spec.parts if p.clock_leader), "")
    creds = run.credentials(part)
    entry = dep.part(part)
    tap_remote = entry.record or not entry.components
    common: dict[str, Any] = {"rover_id": run.rover_id, "run_id": run.run_id, "node": part, "announce_now": False,
                              "tap_remote": tap_remote, "build": build_tag(), **opts}
    if part == leader:
        auth = ZenohAuth(creds.user, creds.password, dictionary_file=str(run.dictionary_file),
                         access_control=acl_config(dep, run.prefix, leader))
        try:
            return ZenohBus(mode="router", listen=[run.endpoint], connect=[], auth=auth, **common)
        except zenoh.ZError as exc:
            raise UsageError(f"part {part}: cannot open the run's hub on {run.endpoint} (port taken? pass "
                             f"--endpoint): {exc}") from exc
    try:
        return ZenohBus(mode="client", connect=[run.endpoint], auth=ZenohAuth(creds.user, creds.password),
                        connect_timeout_ms=CLIENT_CONNECT_TIMEOUT_MS, **common)
    except zenoh.ZError as exc:
        raise UsageError(f"part {part}: the clock leader's hub at {run.endpoint} did not accept this part within "
                         f"{CLIENT_CONNECT_TIMEOUT_MS // 1000} s (not started, or other credentials): {exc}") from exc


def run_of(dep: Deployment, part: str, args: argparse.Namespace) -> RunInfo:
    """The run this part joins: `--run DIR` (as `fsw node --all` passes it), else the deployment's default
    run (fsw.bus_auth.join_default_run); `--endpoint` overrides the run's endpoint."""
    run_dir = getattr(args, "run", None)
    try:
        run = load_run(Path(run_dir)) if run_dir else join_default_run(dep, part)
    except RunDirError as exc:
        raise UsageError(str(exc)) from exc
    if run.build != build_tag():
        raise UsageError(f"part {part}: the run in {run.directory} was made by rover-fsw {run.build}, this part "
                         f"runs {build_tag()}; every part of a run must run the same version and commit")
    if set(run.parts) != {p.name for p in dep.spec.parts} or run.rover_id != bus_rover_id(dep):
        raise UsageError(f"part {part}: the run in {run.directory} is of parts {', '.join(run.parts)} on rover "
                         f"{run.rover_id}, not of {dep.source}")
    endpoint = getattr(args, "endpoint", None)
    return dataclasses.replace(run, endpoint=endpoint) if endpoint else run


def can_channel_key(p: CanGatewayParams) -> str:
    """The ledger key of a gateway's channel (also its key in the clock messages' counts)."""
    return f"can:{p.channel}:{p.udp_port}" if p.interface == "udp_multicast" else f"{p.interface}:{p.channel}"


def shared_can_channels(dep: Deployment) -> dict[str, list[tuple[str, str]]]:
    """CAN channels used by gateways of more than one part: key -> [(part, gateway)], checked.

    Raises UsageError for a virtual or SocketCAN channel across processes, two gateways of one part on
    a multicast channel, or a multicast channel not between the clock leader and exactly one follower.
    """
    part_of = {name: p.name for p in dep.spec.parts for name in p.components}
    leader = next((p.name for p in dep.spec.parts if p.clock_leader), "")
    users: dict[str, list[tuple[str, str]]] = defaultdict(list)
    kinds: dict[str, str] = {}
    for plan in dep.plans:
        if issubclass(plan.cls, CanGateway) and plan.entry.name in part_of:
            assert isinstance(plan.params, CanGatewayParams)
            key = can_channel_key(plan.params)
            users[key].append((part_of[plan.entry.name], plan.entry.name))
            kinds[key] = plan.params.interface
    shared: dict[str, list[tuple[str, str]]] = {}
    for key, where in users.items():
        parts = sorted({part for part, _ in where})
        names = ", ".join(f"{gw} (part {part})" for part, gw in where)
        if kinds[key] != "udp_multicast":
            if len(parts) > 1:
                raise UsageError(f"{dep.source}: CAN gateways {names} share {kinds[key]} channel {key!r} across "
                                 f"processes; python-can's {kinds[key]} bus cannot be lock-stepped across "
                                 f"processes: use interface 'udp_multicast' or put them in one part")
            continue
        if len(parts) != len(where):
            raise UsageError(f"{dep.source}: CAN gateways {names}: two gateways of one part on multicast channel "
                             f"{key!r} would race; use the virtual interface inside one process")
        if len(parts) > 1 and (len(parts) != 2 or leader not in parts):
            raise UsageError(f"{dep.source}: CAN gateways {names} on {key!r}: a multicast channel across parts "
                             f"must join the clock leader ({leader or 'none'}) and one follower")
        if len(parts) > 1:
            shared[key] = where
    return shared


def loopback_only() -> bool:
    """Is this network namespace's only interface loopback (so multicast cannot leave the host)?"""
    return [name for _, name in socket.if_nameindex()] == ["lo"]


def install_can_ledgers(dep: Deployment, part: str) -> list[CanLedger]:
    """Ledgers for this part's gateways on channels shared with another part, wired into CanGateway.

    CAN over UDP multicast is refused outside a network namespace that has only loopback.
    """
    ledgers = {key: CanLedger(key) for key, where in shared_can_channels(dep).items()
               if any(p == part for p, _ in where)}
    if ledgers and not loopback_only():
        raise UsageError(f"{dep.source}: part {part!r} shares CAN over udp_multicast ({', '.join(ledgers)}); "
                         f"run it only in a network namespace with nothing but loopback "
                         f"(python -m fsw.node --netns ...), so no multicast reaches the host network")

    def wrap(bus: can.BusABC, params: CanGatewayParams) -> can.BusABC:
        ledger = ledgers.get(can_channel_key(params))
        return ledger.attach(bus) if ledger is not None else bus

    CanGateway.bus_wrapper = wrap if ledgers else None
    return list(ledgers.values())


def hardware_side(dep: Deployment, part: str) -> bool:
    """Does the part hold only hardware-side components (the simulator, CAN gateways in role hardware)?"""
    names = set(dep.part(part).components)
    plans = [plan for plan in dep.plans if plan.entry.name in names]
    return bool(plans) and all(
        plan.cls.hardware or (isinstance(plan.params, CanGatewayParams) and plan.params.role == "hardware")
        for plan in plans)


def for_part(dep: Deployment, part: str) -> Deployment:
    """The deployment as one part runs it: the scheduler's fault-injection test port, which targets
    flight components, is closed in a hardware-side part (it would report every such fault as aimed at
    an unknown component, where one process would not)."""
    sched = dep.spec.scheduler
    if not sched.allow_fault_injection or not hardware_side(dep, part):
        return dep
    spec = msgspec.structs.replace(dep.spec, scheduler=msgspec.structs.replace(sched, allow_fault_injection=False))
    return dataclasses.replace(dep, spec=spec)


# Margins, not handshakes (the lock-step clock itself is exact: every clock message carries its sender's
# message counts). SETTLE_S: after the peers' tokens are up, before the first tick, and after the last
# one, before this session closes, so that its final samples leave. GROUND_GRACE_S: after the leader's
# stop, samples a follower sent before its last `done` travel on another link than the stop and may
# still be on their way to the recorder.
SETTLE_S = 0.2
GROUND_GRACE_S = 0.3
SIGNAL_GRACE_S = 5.0
"""After a signal, how long the ground waits for the clock leader's stop before it writes what it has."""


class PeerWatch:
    """Liveliness of the other parts: who is up, and a log of losses with their times."""

    def __init__(self, bus: ZenohBus, expected: set[str], clock: Any = time.monotonic, own: str = "") -> None:
        self.expected = expected
        self.own = own
        self.on_lost: list[Any] = []
        self.alive: set[str] = set()
        self.lost: list[tuple[str, float]] = []
        self._clock = clock
        self.mismatched: list[tuple[str, str]] = []
        self._cond = threading.Condition()
        if isinstance(bus, ZenohBus):
            bus.on_build_mismatch = self._mismatch
        self._sub = bus.watch_liveliness(self._changed)

    def _mismatch(self, node: str, build: str) -> None:
        """A peer runs other code: record it (the part refuses to run) and wake the waiting part."""
        with self._cond:
            self.mismatched.append((node, build))
            print(f"node '{node}' runs build {build}, this part runs {build_tag()}", flush=True)
            self._cond.notify_all()

    def _changed(self, node: str, up: bool) -> None:
        if node == self.own:
            return
        with self._cond:
            if up:
                self.alive.add(node)
            elif node in self.alive:
                self.alive.discard(node)
                self.lost.append((node, self._clock()))
                print(f"node '{node}' lost (liveliness token gone)", flush=True)
                for callback in self.on_lost:
                    callback(node)
            self._cond.notify_all()

    def wait_for_all(self, timeout_s: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.expected <= self.alive or bool(self.mismatched),
                                       timeout=timeout_s) and not self.mismatched


def wait_for_peers(name: str, watch: PeerWatch, timeout_s: float = 30.0) -> bool:
    """Wait until every other part's liveliness token is up, and say so (or who is missing).

    Raises UsageError when a peer runs another build (package version and commit): parts of one run
    must run the same code, or the split would not give what one process gives."""
    ok = watch.wait_for_all(timeout_s=timeout_s)
    if watch.mismatched:
        node, build = watch.mismatched[0]
        raise UsageError(f"part {name}: part '{node}' runs rover-fsw {build}, this part runs {build_tag()}; "
                         f"every part of a run must run the same version and commit")
    if ok:
        print(f"part {name}: peers up: {', '.join(sorted(watch.expected))}", flush=True)
        return True
    missing = ", ".join(sorted(watch.expected - watch.alive))
    print(f"part {name}: peers did not come up within {timeout_s:g} s: {missing}", flush=True)
    return False


def peers_up(name: str, watch: PeerWatch, close: Any) -> bool:
    """`wait_for_peers`, calling `close()` when the part will not run (peers missing or another build)."""
    try:
        up = wait_for_peers(name, watch)
    except UsageError:
        close()
        raise
    if not up:
        close()
    return up


def main(args: argparse.Namespace) -> int:
    check_at_least("--seed", args.seed, 0)
    check_duration("--duration", args.duration)
    if args.all:
        return launch_all(args)
    dep, label, seed, duration = load_for_node(args)
    part = dep.part(args.part)
    ledgers = install_can_ledgers(dep, part.name)
    run = run_of(dep, part.name, args)
    try:
        return _run_part(args, dep, part.name, run, ledgers, label, seed, duration)
    finally:
        if not getattr(args, "run", None):
            leave_default_run(dep, part.name)


def _run_part(args: argparse.Namespace, dep: Deployment, name: str, run: RunInfo, ledgers: list[CanLedger],
              label: str, seed: int, duration: float) -> int:
    part = dep.part(name)
    bus = make_bus(dep, part.name, run)
    others = {p.name for p in dep.spec.parts if p.name != part.name}
    watch = PeerWatch(bus, others, own=part.name)
    out = Path(args.out) if args.out else None
    if not part.components:
        return _ground(dep, part.name, bus, watch, out, label, seed)
    stepping = [p.name for p in dep.spec.parts if p.components]
    leader = next(p.name for p in dep.spec.parts if p.clock_leader)
    is_leader = part.name == leader
    period = round(1e9 / dep.spec.scheduler.base_rate_hz)
    system_box: list[System] = []
    if not is_leader:
        bus.hold_remote(INTAKE_TOPICS)
    clock = LockstepClock(bus, name=part.name, leader=is_leader,
                          followers=[n for n in stepping if n != leader] if is_leader else [],
                          period_ns=period, on_stop=lambda why: system_box[0].scheduler.request_stop(why),
                          ledgers=ledgers, before_done=None if is_leader else bus.release_held)
    system = System(for_part(dep, part.name), seed=seed, out_dir=out, bus=bus, clock=clock,
                    components=part.components, record=part.record, label=label)
    system_box.append(system)
    peers_stepping = set(stepping) - {part.name}
    watch.on_lost.append(lambda node: clock.abort(f"part '{node}' lost") if node in peers_stepping else None)
    bus.announce(part.name)
    if not peers_up(part.name, watch, bus.close):
        return EXIT_FAILED
    time.sleep(SETTLE_S)
    run_errors: list[str] = []

    def announce_running(tick: int) -> None:
        if tick == 1:
            print(f"part {part.name}: running (SIGINT, SIGTERM or SIGHUP stops it and writes its outputs)",
                  flush=True)

    with system.stop_on_signals():
        try:
            system.run(duration, on_tick=announce_running)
            if system.signal is not None:
                announce_interrupted(system, part.name)
            clock.finish(system.scheduler.tick - 1)
            time.sleep(SETTLE_S)
        except LockstepTimeout as exc:
            print(f"part {part.name}: stopped: {exc}", flush=True)
            clock.finish(-1)
            run_errors.append(f"lock-step stopped: {exc}")
        finally:
            system.close()
        summary = system.summary()
        if part.record:
            summary["messages_published"] += bus.received_remote + bus.decode_errors
        summary["run_errors"] = run_errors
        summary["lockstep"] = {"waited_s": round(clock.waited_s, 3),
                               "can_frames": {c.key: {"sent": c.sent, "received": c.peer_received,
                                                      "echoes_dropped": c.echoes_dropped,
                                                      "unreadable": c.unreadable} for c in ledgers},
                               "shm_payloads": bus.shm.sent if bus.shm else 0}
        with_verdict(summary, mission=False)
        if out is not None:
            out.mkdir(parents=True, exist_ok=True)
            write_summary_or_say_why(summary, out, mission=False)
        print(f"part {part.name}: {system.scheduler.tick} ticks in {summary['wall_time_s']} s wall "
              f"(x{summary['realtime_factor']}), waited {clock.waited_s:.2f} s for peers, "
              f"stop: {system.scheduler.stop_reason or 'duration'}", flush=True)
        verdict = run_verdict(summary, mission=False)
        print(verdict.line(), flush=True)
    return verdict.exit_code


def announce_interrupted(system: System, part: str) -> None:
    """Tell the recording part that a signal stopped this part (a FATAL `part_interrupted` event), so the
    run's summary says the run was interrupted even when the recording part itself got no signal."""
    assert system.signal is not None
    name = system.signal.name
    time_ns = system.scheduler.tick * system.scheduler.base_period_ns
    system.bus.publish(EVENTS_TOPIC, Event(
        header=Header(seq=1, stamp_ns=time_ns, source=FRAMEWORK), timestamp=Time.from_ns(time_ns),
        level=Severity.FATAL.log_level, message=f"part '{part}' stopped by {name}", name=FRAMEWORK,
        severity=Severity.FATAL.name, event_id=INTERRUPTED_EVENT, args={"part": part, "signal": name}))


class ClockWatch:
    """The ground's view of the lock-step clock: the leader's last `go`, its stop, and each follower's
    last `done`, so that it tells a part that finished the run from one that was lost during it."""

    def __init__(self, leader: str, followers: set[str]) -> None:
        self.leader = leader
        self.followers = followers
        self.stopped = threading.Event()
        self.last_go = -1
        self.done: dict[str, int] = {}

    def record(self, topic: str, msg: Any) -> None:
        if not isinstance(msg, ClockTick):
            return
        if topic == GO_TOPIC:
            if msg.tick == STOP_TICK:
                self.stopped.set()
            else:
                self.last_go = max(self.last_go, msg.tick)
        elif topic == DONE_TOPIC:
            source = msg.header.source
            self.done[source] = max(self.done.get(source, -1), msg.tick)

    def unfinished(self) -> list[str]:
        """Parts that did not finish: the leader without a stop, a follower that did not answer its last `go`."""
        late = sorted(f for f in self.followers if self.done.get(f, -1) < self.last_go)
        return ([self.leader] if self.leader and not self.stopped.is_set() else []) + late


def _ground(dep: Deployment, name: str, bus: ZenohBus, watch: PeerWatch, out: Path | None, label: str,
            seed: int) -> int:
    """Passive part: record, watch liveliness, stop when the leader says so or every peer is gone."""
    system = System(dep, seed=seed, out_dir=out, bus=bus, components=[], record=True, label=label)
    leader = next((p.name for p in dep.spec.parts if p.clock_leader), "")
    clock = ClockWatch(leader, {p.name for p in dep.spec.parts if p.components and p.name != leader})
    bus.tap(clock.record)
    bus.announce(name)
    if not peers_up(name, watch, system.close):
        return EXIT_FAILED
    signalled: list[float] = []
    with StopOnSignal(lambda why: signalled.append(time.monotonic())) as stopper:
        while not clock.stopped.wait(0.05):
            if (watch.lost and not watch.alive) or any(n == leader for n, _ in watch.lost):
                break
            if signalled and time.monotonic() - signalled[0] > SIGNAL_GRACE_S:
                break
        time.sleep(GROUND_GRACE_S)
        stopper.finalising()
        system.signal = stopper.received
        system.scheduler.tick = clock.last_go + 1
        system.close()
        summary = ground_summary(system, bus, watch, clock)
        if out is not None:
            write_summary_or_say_why(summary, out)
            print(f"telemetry: {out / 'telemetry.mcap'}\nsummary:   {out / 'summary.json'}")
        verdict = run_verdict(summary)
        print(verdict.line(), flush=True)
    return verdict.exit_code


def ground_summary(system: System, bus: ZenohBus, watch: PeerWatch, clock: ClockWatch) -> dict[str, Any]:
    """The run's summary as the recording part without components sees it, judged: components from the
    last health reports, messages published = those that reached it (decode failures included), and the
    stepping parts that did not finish the run (`parts_lost`)."""
    heard = [name for _, name in system.probe.interruptions if name in signal.Signals.__members__]
    if system.signal is None and heard:
        system.signal = signal.Signals[heard[0]]
    summary = system.summary()
    summary["interrupted_parts"] = [{"part": part, "signal": name} for part, name in system.probe.interruptions]
    summary["components"] = system.probe.components_from_health()
    summary["messages_received_remote"] = bus.received_remote
    summary["decode_errors"] = bus.decode_errors
    summary["messages_published"] = bus.total_published() + bus.received_remote + bus.decode_errors
    summary["nodes_lost"] = [{"node": n, "t_wall": t} for n, t in watch.lost]
    summary["parts_lost"] = clock.unfinished()
    summary["run_errors"] = [] if clock.stopped.is_set() or system.signal is not None else [
        "the clock leader never stopped the run"]
    return with_verdict(summary)


def launch_parts(deployment: str, out: Path, *, scenario: str | None = None, seed: int | None = None,
                 duration: float | None = None, timeout_s: float = 900.0) -> dict[str, int]:
    """Run every part of a split deployment in its own `fsw node` process; part -> exit code.

    Passive parts start first and the clock leader last; part NAME writes to `out/NAME` (its log to
    `out/NAME.log`).
    """
    dep = deployment_mod.load(resolve_deployment(deployment))
    order = sorted(dep.spec.parts, key=lambda p: (bool(p.components), p.clock_leader))
    out.mkdir(parents=True, exist_ok=True)
    run_dir = make_private_dir()
    try:
        run = create_run(run_dir, [p.name for p in dep.spec.parts], rover_id=bus_rover_id(dep))
        print(f"run {run.run_id}: hub {run.endpoint}, credentials in {run_dir}", flush=True)
        return _launch_in_run(deployment, out, order, run, scenario=scenario, seed=seed, duration=duration,
                              timeout_s=timeout_s)
    finally:
        shutil.rmtree(run_dir, ignore_errors=True)


def _launch_in_run(deployment: str, out: Path, order: list[Any], run: RunInfo, *, scenario: str | None,
                   seed: int | None, duration: float | None, timeout_s: float) -> dict[str, int]:
    extra = [*(["--scenario", scenario] if scenario else []), *(["--seed", str(seed)] if seed is not None else []),
             *(["--duration", str(duration)] if duration is not None else [])]
    procs: dict[str, subprocess.Popen[bytes]] = {}
    for part in order:
        log = (out / f"{part.name}.log").open("wb")
        procs[part.name] = subprocess.Popen(
            [sys.executable, "-m", "fsw.cli", "node", "--deployment", str(resolve_deployment(deployment)),
             "--part", part.name, "--run", str(run.directory), "--out", str(out / part.name), *extra],
            stdout=log, stderr=subprocess.STDOUT)
        log.close()
    deadline = time.monotonic() + timeout_s
    codes: dict[str, int] = {}
    with forward_signals(list(procs.values())):
        try:
            for name, proc in procs.items():
                codes[name] = exit_code_of(proc.wait(timeout=max(1.0, deadline - time.monotonic())))
        finally:
            for proc in procs.values():
                if proc.poll() is None:
                    proc.kill()
                    proc.wait()
    return codes


def exit_code_of(returncode: int) -> int:
    """A child's exit code as a shell reports it: 128 + N for a child killed by signal N."""
    return SIGNAL_EXIT_BASE - returncode if returncode < 0 else returncode


class forward_signals:  # noqa: N801 (used as a context manager, like contextlib's)
    """While active (main thread only), SIGINT, SIGTERM and SIGHUP are passed on to each running child."""

    def __init__(self, procs: list[subprocess.Popen[bytes]]) -> None:
        self.procs = procs
        self._previous: dict[signal.Signals, Any] = {}

    def __enter__(self) -> forward_signals:
        if threading.current_thread() is threading.main_thread():
            for sig in STOP_SIGNALS:
                self._previous[sig] = signal.signal(sig, self._forward)
        return self

    def _forward(self, signum: int, frame: Any) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.send_signal(signum)

    def __exit__(self, *exc: object) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous.clear()


def _launch_main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="python -m fsw.node",
                                     description="run every part of a split deployment, one process each")
    parser.add_argument("--deployment", required=True, help="the split deployment: a name or TOML file")
    parser.add_argument("--out", required=True, metavar="DIR", help="output directory (each part writes DIR/<part>)")
    parser.add_argument("--scenario", default=None, help="run this scenario on the deployment: a name or TOML file")
    parser.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's or deployment's)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="override the time limit (simulated seconds)")
    parser.add_argument("--netns", action="store_true",
                        help="run in a new network namespace with only loopback (for CAN over udp_multicast)")
    return launch_all(parser.parse_args(argv))


def launch_all(args: argparse.Namespace) -> int:
    """`fsw node --all`: every part in its own process (inside a loopback-only namespace with --netns)."""
    if args.out is None:
        raise UsageError("fsw node --all: --out DIR is required (each part writes to DIR/<part>)")
    if args.netns and not loopback_only():
        argv = ["--deployment", args.deployment, "--out", str(args.out), "--netns",
                *(["--scenario", args.scenario] if args.scenario else []),
                *(["--seed", str(args.seed)] if args.seed is not None else []),
                *(["--duration", str(args.duration)] if args.duration is not None else [])]
        return subprocess.call(["unshare", "-rn", sys.executable, "-m", "fsw.node", *argv])
    if args.netns:
        subprocess.run(["ip", "link", "set", "lo", "up"], check=True)
        subprocess.run(["ip", "route", "add", "224.0.0.0/4", "dev", "lo"], check=True)
    out = Path(args.out)
    start = time.perf_counter()
    codes = launch_parts(args.deployment, out, scenario=args.scenario, seed=args.seed, duration=args.duration)
    wall = time.perf_counter() - start
    for name, code in codes.items():
        print(f"part {name}: exit {code}, log {out / (name + '.log')}")
    print(f"all parts done in {wall:.1f} s wall")
    return max(codes.values(), default=EXIT_OK)


if __name__ == "__main__":
    sys.exit(_launch_main(sys.argv[1:]))
