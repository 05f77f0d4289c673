"""`fsw`: run scenarios and deployments, check files, replay and report telemetry, run campaigns.

Exit codes: 0 done (a run: passed its checks), 1 the run finished but failed its mission or checks
(fsw.verdict: a collision, the goal missed, a component left FAILED, telemetry lost), 2 bad input (file,
option, parameter), 3 an internal error (one line on stderr; set FSW_DEBUG=1 for the traceback), and
128 + N for a run stopped by signal N (130 SIGINT, 143 SIGTERM, 129 SIGHUP; outputs still written).
"""

from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import re
import sys
import tomllib
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from fsw import deployment as deployment_mod

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT, EXIT_INTERNAL = 0, 1, 2, 3

DEPLOYMENTS_DIR = Path(__file__).parent / "deployments"

DEBUG_ENV = "FSW_DEBUG"
"""Set (to anything but empty or 0) to print the traceback of an internal error."""

SCENARIO_TABLES = frozenset({"scenario", "world"})
"""Top-level tables that make a TOML file a scenario (for `fsw check`); anything else is a deployment."""


class UsageError(Exception):
    """Bad input from the user: reported in one line, exit code 2."""


def _lazy(module: str, attr: str) -> Any:
    """Import a command implementation only when it is used (keeps `fsw --help` fast)."""
    return getattr(importlib.import_module(module), attr)


def _parse_set(values: Sequence[str]) -> dict[str, dict[str, Any]]:
    """`--set comp.param=value` options -> {comp: {param: value}} (value parsed as TOML/JSON if it can)."""
    overrides: dict[str, dict[str, Any]] = {}
    for item in values:
        key, sep, raw = item.partition("=")
        comp, dot, param = key.partition(".")
        if not sep or not dot or not comp or not param:
            raise UsageError(f"--set {item!r}: expected COMPONENT.PARAM=VALUE")
        try:
            value: Any = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        overrides.setdefault(comp, {})[param] = value
    return overrides


def check_duration(option: str, value: float | None) -> None:
    """A time limit from the command line: None (the file's own) or a finite number > 0."""
    if value is not None and not (math.isfinite(value) and value > 0):
        raise UsageError(f"{option}: must be a finite number > 0, got {value}")


def check_at_least(option: str, value: int | None, minimum: int) -> None:
    """A count or seed from the command line: None (the default) or an integer >= `minimum`."""
    if value is not None and value < minimum:
        raise UsageError(f"{option}: must be >= {minimum}, got {value}")


def resolve_deployment(name: str) -> Path:
    """A deployment given as a path or as the name of a shipped one (`toy`, `sil`)."""
    p = Path(name)
    if p.exists():
        return p
    shipped = DEPLOYMENTS_DIR / f"{name}.toml"
    if shipped.exists():
        return shipped
    known = ", ".join(sorted(f.stem for f in DEPLOYMENTS_DIR.glob("*.toml")))
    raise UsageError(f"no deployment {name!r} (a file, or one of: {known})")


def cmd_run(args: argparse.Namespace) -> int:
    runner: Callable[[argparse.Namespace], int] = _lazy("fsw.run_command", "run")
    return runner(args)


def cmd_check(args: argparse.Namespace) -> int:
    """Refuse (exit 2) what `fsw run` or `fsw node` would refuse or fail on: a scenario is checked with
    the deployment it names, loaded with the scenario's parameters; a split deployment also as its
    parts' processes would start it."""
    path = Path(args.file)
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if not path.is_file():
        raise UsageError(f"{path}: not a file")
    if SCENARIO_TABLES & _top_level_keys(path):
        check_scenario: Callable[[Path], str] = _lazy("hil_sim.scenario", "check_file")
        line = check_scenario(path)
        _check_scenario_deployment(path)
        print(line)
        return EXIT_OK
    dep = deployment_mod.load(path)
    _check_split(path, dep)
    n_conn = sum(len(t) for p in dep.plans for t in p.inputs.values())
    print(f"{path}: deployment {dep.spec.name!r} OK: {len(dep.plans)} components in "
          f"{len(dep.groups)} rate groups, {n_conn} connections")
    return EXIT_OK


def _check_scenario_deployment(path: Path) -> None:
    """The scenario's deployment loads with the parameters the scenario gives its components."""
    prepare_run: Callable[[Path, int | None], Any] = _lazy("hil_sim.scenario", "prepare_run")
    prepared = prepare_run(path.resolve(), None)
    try:
        dep = deployment_mod.load(prepared.deployment_path, overrides=prepared.overrides)
    except deployment_mod.DeploymentError as exc:
        raise UsageError(f"{path}: with this scenario's parameters: {exc}") from exc
    _check_split(prepared.deployment_path, dep)


def _check_split(path: Path, dep: deployment_mod.Deployment) -> None:
    """What `fsw node` checks before its parts start: the zenoh bus, and CAN channels shared by parts."""
    if not dep.spec.parts:
        return
    if dep.spec.bus.backend != "zenoh":
        raise UsageError(f"{path}: bus.backend: a split deployment ([[parts]]) runs its parts over zenoh "
                         f"(`fsw node`), not {dep.spec.bus.backend!r}")
    shared_can_channels: Callable[[deployment_mod.Deployment], Any] = _lazy("fsw.node", "shared_can_channels")
    shared_can_channels(dep)


def _top_level_keys(path: Path) -> set[str]:
    """The top-level keys of a TOML file (what kind of file it is); an unreadable one is bad input."""
    try:
        return set(tomllib.loads(path.read_text()))
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from exc
    except UnicodeDecodeError as exc:
        raise UsageError(f"{path}: not UTF-8 text: {exc}") from exc
    except tomllib.TOMLDecodeError as exc:
        raise UsageError(f"{path}: not valid TOML: {exc}") from exc


def cmd_scenarios(args: argparse.Namespace) -> int:
    list_scenarios: Callable[[], list[tuple[str, str]]] = _lazy("hil_sim.scenario", "list_scenarios")
    rows = list_scenarios()
    width = max((len(n) for n, _ in rows), default=4)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return EXIT_OK


def _delegate(module: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        impl: Callable[[argparse.Namespace], int] = _lazy(module, "main")
        return impl(args)

    return run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fsw", description="Rover flight software: simulate, check, replay, report.")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run a scenario (simulator + flight software) or a deployment",
                         description="Run a scenario or a deployment; writes DIR/telemetry.mcap and DIR/summary.json.")
    run.add_argument("--scenario", default=None, help="scenario name (see `fsw scenarios`) or TOML file "
                                                       "(default: 'default')")
    run.add_argument("--deployment", default=None,
                     help="deployment name or TOML file: alone, runs it without a simulator; with --scenario, "
                          "runs the scenario on this deployment instead of the scenario's own")
    run.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    run.add_argument("--out", default=None, help="output directory (default: runs/<scenario>-<seed>)")
    run.add_argument("--duration", type=float, default=None, help="override the time limit (simulated seconds)")
    run.add_argument("--realtime", action="store_true", help="real-time clock instead of lock-step simulated time")
    run.add_argument("--no-progress", action="store_true", help="no progress bar")
    run.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE",
                     help="override a component parameter (repeatable)")
    run.add_argument("--foxglove", action="store_true", help="serve a live Foxglove WebSocket on 127.0.0.1")
    run.add_argument("--foxglove-port", type=int, default=8765, help="port of the live Foxglove server")
    run.set_defaults(func=cmd_run)

    check = sub.add_parser("check", help="validate a scenario or deployment file without running it")
    check.add_argument("file")
    check.set_defaults(func=cmd_check)

    scen = sub.add_parser("scenarios", help="list the shipped scenarios")
    scen.set_defaults(func=cmd_scenarios)

    replay = sub.add_parser("replay", help="republish a recorded MCAP on the bus (rate, ranges, topics, loop)")
    replay.add_argument("file")
    replay.add_argument("--rate", type=float, default=1.0, help="playback rate (0 = as fast as possible)")
    replay.add_argument("--start", default=None, help="start: offset in seconds, or log time in ns")
    replay.add_argument("--end", default=None, help="end: offset in seconds, or log time in ns")
    replay.add_argument("--topics", default=None, help="regex of topics to play")
    replay.add_argument("--exclude", default=None, help="regex of topics not to play")
    replay.add_argument("--loop", action="store_true", help="play again from the start when done")
    replay.add_argument("--backend", default="inprocess", help="bus to publish on (inprocess or zenoh)")
    replay.add_argument("--interactive", action="store_true", help="space pauses, s steps, q quits")
    replay.add_argument("--resim", action="store_true",
                        help="re-simulate: feed recorded sensor inputs through the flight software and compare")
    replay.add_argument("--rt-priority", type=int, default=None, metavar="N",
                        help="replay under SCHED_FIFO priority N (Linux, needs CAP_SYS_NICE): sub-ms timing on a "
                             "loaded machine")
    replay.add_argument("--no-progress", action="store_true")
    replay.set_defaults(func=_delegate("fsw.replay"))

    report = sub.add_parser("report", help="interactive HTML report (one self-contained page), summary and CSV "
                                           "from a recorded MCAP",
                            description="Write DIR/index.html (verdict, trajectory, timeline, localisation, events, "
                                        "camera at faults, timing, CAN; opens offline), DIR/summary.json and CSVs.")
    report.add_argument("file", help="the run's telemetry.mcap (its summary.json beside it is used when present)")
    report.add_argument("--out", required=True, metavar="DIR", help="output directory (created if needed)")
    report.add_argument("--csv", action="append", default=[], metavar="TOPIC", help="export a topic as CSV")
    report.add_argument("--baseline", default=None, metavar="B.mcap",
                        help="compare with another run: overlaid trajectories and errors, figures A vs B")
    report.set_defaults(func=_delegate("fsw.report"))

    campaign = sub.add_parser("campaign", help="fault-injection campaign: fault kinds x seeds, in parallel")
    campaign.add_argument("--faults", default="all", help="comma-separated fault kinds, or 'all'")
    campaign.add_argument("--seeds", type=int, default=5)
    campaign.add_argument("--out", required=True)
    campaign.add_argument("--scenario", default="default")
    campaign.add_argument("--workers", type=int, default=2)
    campaign.add_argument("--dask", default=None, metavar="ADDRESS", help="run on a Dask cluster")
    campaign.add_argument("--nominal", type=int, default=0, help="also run N fault-free runs")
    campaign.add_argument("--duration", type=float, default=None)
    campaign.add_argument("--matrix", default=None, help="TOML file of faults to inject (default: built-in matrix)")
    campaign.add_argument("--no-progress", action="store_true")
    campaign.set_defaults(func=_delegate("fsw.campaign"))

    node = sub.add_parser("node", help="run one part of a split deployment in this process, or all of them")
    node.add_argument("--deployment", required=True)
    which = node.add_mutually_exclusive_group(required=True)
    which.add_argument("--part", help="the part to run in this process")
    which.add_argument("--all", action="store_true",
                       help="run every part, one process each (parts write to OUT/<part>; the ground part "
                            "writes the telemetry and summary)")
    node.add_argument("--netns", action="store_true",
                      help="with --all: in a new network namespace with only loopback (CAN over udp_multicast)")
    node.add_argument("--scenario", default=None)
    node.add_argument("--seed", type=int, default=None)
    node.add_argument("--out", default=None)
    node.add_argument("--duration", type=float, default=None)
    node.set_defaults(func=_delegate("fsw.node"))

    recover = sub.add_parser("recover", help="finalise an MCAP left unfinalised by a kill, a crash or a full disk",
                             description="Read FILE record by record, keep every complete chunk whose CRC holds, "
                                         "and write a finalised, indexed MCAP. Prints what was recovered and lost. "
                                         "Exit 0 nothing lost, 1 something lost (reported by chunk and time "
                                         "range), 2 bad input.")
    recover.add_argument("file", metavar="FILE", help="the MCAP to recover (a finalised file is checked and copied)")
    recover.add_argument("-o", "--output", default=None, metavar="OUT",
                         help="where to write the finalised file (default: FILE with .recovered before its "
                              "extension, next to it); never FILE itself")
    recover.set_defaults(func=_delegate("fsw.recover"))
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        code: int = args.func(args)
    except (UsageError, ValueError) as exc:
        print(f"fsw {args.command}: error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except re.error as exc:
        print(f"fsw {args.command}: error: bad pattern {exc.pattern!r}: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except OSError as exc:
        print(f"fsw {args.command}: error: {_os_error_text(exc)}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except ModuleNotFoundError as exc:
        print(f"fsw {args.command}: not available in this installation: {exc}", file=sys.stderr)
        return EXIT_INTERNAL
    except Exception as exc:
        if os.environ.get(DEBUG_ENV, "") not in ("", "0"):
            traceback.print_exc()
        print(f"fsw {args.command}: internal error: {type(exc).__name__}: {exc} "
              f"(set {DEBUG_ENV}=1 for the traceback)", file=sys.stderr)
        return EXIT_INTERNAL
    return code


def _os_error_text(exc: OSError) -> str:
    """`path: reason` of a file-system error (both paths of a rename or copy)."""
    reason = exc.strerror or str(exc)
    if exc.filename is None:
        return reason
    if exc.filename2 is not None:
        return f"{exc.filename} -> {exc.filename2}: {reason}"
    return f"{exc.filename}: {reason}"


if __name__ == "__main__":
    # Run as `python -m fsw.cli`, this file is `__main__`; the commands raise `fsw.cli.UsageError`, so run the
    # main of `fsw.cli` itself, whose except clauses know that class.
    sys.exit(importlib.import_module("fsw.cli").main())
