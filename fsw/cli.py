"""`fsw`: run scenarios and deployments, check files, replay and report telemetry, run campaigns.

Exit codes: 0 done (a run: passed its checks), 1 the run finished but failed its mission or checks
(fsw.verdict: a collision, the goal missed, a component left FAILED, telemetry lost), 2 bad input (file,
option, parameter), 3 an internal error (one line on stderr; set FSW_DEBUG=1 for the traceback), and
128 + N for a run stopped by signal N (130 SIGINT, 143 SIGTERM, 129 SIGHUP; outputs still written).
"""

from __future__ import annotations

import argparse
import importlib
import importlib.util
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
CAMPAIGNS_DIR = Path(__file__).parent / "campaigns"
"""Campaign scenarios and fault matrices shipped with the package (`fsw campaign --scenario drive`)."""
MCAP_MAGIC = b"\x89MCAP0\r\n"
"""The first bytes of an MCAP file: `fsw check` reads such a file as an outside tool would."""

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


def _package_dir(package: str) -> Path:
    """The folder of an installed package, found without importing it (importing hil_sim loads numba)."""
    spec = importlib.util.find_spec(package)
    if spec is None or not spec.submodule_search_locations:
        raise UsageError(f"package {package!r} is not installed")
    return Path(next(iter(spec.submodule_search_locations)))


def _shipped_scenarios() -> dict[str, Path]:
    """Scenario names -> files: `hil_sim/scenarios/*.toml`, then the campaign scenarios of
    `fsw/campaigns/` (the files there with a `[scenario]` table), a shipped scenario winning a clash."""
    found = {p.stem: p for p in sorted(CAMPAIGNS_DIR.glob("*.toml")) if _is_scenario_file(p)}
    found.update({p.stem: p for p in sorted((_package_dir("hil_sim") / "scenarios").glob("*.toml"))})
    return found


def _is_scenario_file(path: Path) -> bool:
    """A TOML file with a `[scenario]` table (an unreadable one is none: `fsw check` says why when asked)."""
    try:
        return "scenario" in tomllib.loads(path.read_text())
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError):
        return False


def _names(folder: Path) -> str:
    return ", ".join(sorted(p.stem for p in folder.glob("*.toml")))


def resolve_scenario(name: str) -> Path:
    """A scenario given as a TOML path, as the name of a shipped scenario (`fsw scenarios`) or of a
    campaign scenario (`drive`, in fsw/campaigns/)."""
    path = Path(name)
    if path.suffix == ".toml" and path.is_file():
        return path
    shipped = _shipped_scenarios().get(name)
    if shipped is not None:
        return shipped
    if path.suffix == ".toml":
        raise UsageError(f"{path}: no such scenario file")
    raise UsageError(f"no scenario {name!r} (a .toml file, or one of: {', '.join(sorted(_shipped_scenarios()))})")


def resolve_matrix(name: str) -> Path:
    """A campaign fault matrix given as a TOML path or as the name of a shipped one (`full`, `short`)."""
    path = Path(name)
    if path.is_file():
        return path
    shipped = CAMPAIGNS_DIR / f"{name}.toml"
    if shipped.is_file() and not _is_scenario_file(shipped):
        return shipped
    known = ", ".join(sorted(p.stem for p in CAMPAIGNS_DIR.glob("*.toml") if not _is_scenario_file(p)))
    raise UsageError(f"--matrix: no fault matrix {name!r} (a TOML file, or one of: {known})")


def resolve_checked_file(name: str) -> Path:
    """What `fsw check NAME` checks: an existing path, else the shipped scenario (campaign scenarios
    included) or deployment of that name (a name that is both is refused: give the path)."""
    path = Path(name)
    if path.exists() or os.sep in name or path.suffix:
        return path
    candidates = [p for p in (_shipped_scenarios().get(name), DEPLOYMENTS_DIR / f"{name}.toml")
                  if p is not None and p.is_file()]
    if len(candidates) == 1:
        return candidates[0]
    if candidates:
        raise UsageError(f"{name!r} names both {candidates[0]} and {candidates[1]}: give the path")
    raise UsageError(f"{name}: no such file, and no shipped scenario ({', '.join(sorted(_shipped_scenarios()))}) "
                     f"or deployment ({_names(DEPLOYMENTS_DIR)}) of that name")


def _is_mcap(path: Path) -> bool:
    """The file starts with the MCAP magic bytes (whatever its name)."""
    try:
        with path.open("rb") as f:
            return f.read(len(MCAP_MAGIC)) == MCAP_MAGIC
    except OSError as exc:
        raise UsageError(f"{path}: cannot read: {exc.strerror}") from exc


def cmd_run(args: argparse.Namespace) -> int:
    runner: Callable[[argparse.Namespace], int] = _lazy("fsw.run_command", "run")
    return runner(args)


def cmd_check(args: argparse.Namespace) -> int:
    """Refuse (exit 2) what `fsw run` or `fsw node` would refuse or fail on: a scenario is checked with
    the deployment it names, loaded with the scenario's parameters; a split deployment also as its
    parts' processes would start it."""
    path = resolve_checked_file(args.file)
    if not path.exists():
        raise UsageError(f"{path}: no such file")
    if not path.is_file():
        raise UsageError(f"{path}: not a file")
    if _is_mcap(path):
        check_recording: Callable[[Path], int] = _lazy("fsw.mcap_check", "check_file")
        return check_recording(path)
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
    check_fault_injection_allowed(path, [(f.id, f.kind) for f in prepared.scenario.faults], dep)
    _check_split(prepared.deployment_path, dep)


FLIGHT_COMPONENT_FAULTS = ("component_crash", "component_hang", "cpu_overload")
"""Scenario fault kinds that reach flight components through the scheduler's test port."""


def check_fault_injection_allowed(where: Path | str, faults: Sequence[tuple[str, str]],
                                  dep: deployment_mod.Deployment) -> None:
    """A scenario that injects faults into flight components needs a deployment that accepts them (one
    marked for testing): elsewhere the scheduler refuses them, and the run would test nothing."""
    injected = [fault_id for fault_id, kind in faults if kind in FLIGHT_COMPONENT_FAULTS]
    if injected and not dep.spec.scheduler.allow_fault_injection:
        raise UsageError(f"{where}: faults {', '.join(injected)} inject into flight components, but deployment "
                         f"{dep.spec.name!r} refuses fault injection (use a test deployment, e.g. "
                         f"deployment = \"{dep.spec.name}_test\" where one exists)")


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
    shipped = {name for name, _ in rows}
    for name, path in _shipped_scenarios().items():
        if name not in shipped and path.parent == CAMPAIGNS_DIR:
            header = tomllib.loads(path.read_text()).get("scenario", {})
            rows.append((name, f"{header.get('description', '')} (campaign scenario, fsw/campaigns/)"))
    width = max((len(n) for n, _ in rows), default=4)
    for name, description in rows:
        print(f"{name:<{width}}  {description}")
    return EXIT_OK


def version_text() -> str:
    """`fsw --version`: the package version and the commit of the code (fsw.provenance)."""
    provenance = importlib.import_module("fsw.provenance")
    return f"fsw (rover-fsw) {provenance.package_version()} at commit {provenance.source_commit()}"


class _VersionAction(argparse.Action):
    """Print `version_text()` and exit 0; the version is looked up only when asked for (git is a subprocess)."""

    def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace, values: Any,
                 option_string: str | None = None) -> None:
        print(version_text())
        parser.exit(EXIT_OK)


def _resolving_names(module: str) -> Callable[[argparse.Namespace], int]:
    """`_delegate(module)` after turning the scenario, deployment and matrix names of `args` into files."""
    run = _delegate(module)

    def with_files(args: argparse.Namespace) -> int:
        if getattr(args, "scenario", None):
            args.scenario = str(resolve_scenario(args.scenario).resolve())
        if getattr(args, "deployment", None):
            args.deployment = str(resolve_deployment(args.deployment).resolve())
        if getattr(args, "matrix", None):
            args.matrix = str(resolve_matrix(args.matrix).resolve())
        return run(args)

    return with_files


def _delegate(module: str) -> Callable[[argparse.Namespace], int]:
    def run(args: argparse.Namespace) -> int:
        impl: Callable[[argparse.Namespace], int] = _lazy(module, "main")
        return impl(args)

    return run


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="fsw", description="Rover flight software: simulate, check, replay, report.")
    parser.add_argument("--version", action=_VersionAction, help="print the package version and commit, and exit")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    run = sub.add_parser("run", help="run a scenario (simulator + flight software) or a deployment",
                         description="Run a scenario or a deployment; writes DIR/telemetry.mcap and DIR/summary.json.")
    run.add_argument("--scenario", default=None, help="scenario name (see `fsw scenarios`; campaign scenarios "
                                                       "such as 'drive' too) or TOML file (default: 'default')")
    run.add_argument("--deployment", default=None,
                     help="deployment name or TOML file: alone, runs it without a simulator; with --scenario, "
                          "runs the scenario on this deployment instead of the scenario's own")
    run.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's)")
    run.add_argument("--out", default=None, metavar="DIR",
                     help="output directory (default: runs/<scenario>-<seed>, or runs/<scenario>-<seed>.N when "
                          "that holds a run); a DIR that holds a run is refused unless --force")
    run.add_argument("--force", action="store_true",
                     help="overwrite the telemetry.mcap and summary.json of an earlier run in DIR")
    run.add_argument("--from", dest="from_file", default=None, metavar="FILE.mcap",
                     help="rebuild the run recorded in FILE.mcap from the file alone (its deployment, parameters, "
                          "scenario, seed and time limit), run it again and compare the summary figures")
    run.add_argument("--duration", type=float, default=None, help="override the time limit (simulated seconds)")
    run.add_argument("--realtime", action="store_true", help="real-time clock instead of lock-step simulated time")
    run.add_argument("--no-progress", action="store_true", help="no progress bar (it is drawn on stderr)")
    run.add_argument("--set", action="append", default=[], metavar="COMP.PARAM=VALUE",
                     help="override a component parameter (repeatable)")
    run.add_argument("--foxglove", action="store_true", help="serve a live Foxglove WebSocket on 127.0.0.1")
    run.add_argument("--foxglove-port", type=int, default=8765, help="port of the live Foxglove server")
    run.add_argument("--foxglove-key", metavar="FILE", default=None,
                     help="operator key file: lets the live Foxglove server set parameters (signed fsw.SET_PARAM)")
    run.add_argument("--foxglove-session", metavar="NAME", default=None,
                     help="session of --foxglove-key to sign as (default: the file's only one)")
    run.set_defaults(func=cmd_run)

    check = sub.add_parser("check", help="validate a scenario or deployment file without running it, or check a "
                                         "recording as an outside tool would",
                           description="A scenario or deployment (a TOML file or a shipped name): refused (exit 2) "
                                       "when `fsw run` would refuse it. A recording (FILE.mcap): read with the plain "
                                       "mcap library only, its channels, schemas and counts printed; exit 0 when every "
                                       "channel decodes from its own schema, 1 when not.")
    check.add_argument("file", metavar="FILE|NAME",
                       help="a scenario or deployment TOML file, a shipped scenario or deployment name (see "
                            "`fsw scenarios`, fsw/deployments/), or a recording FILE.mcap")
    check.set_defaults(func=cmd_check)

    scen = sub.add_parser("scenarios", help="list the shipped scenarios")
    scen.set_defaults(func=cmd_scenarios)

    replay = sub.add_parser("replay", help="republish a recorded MCAP on the bus (rate, ranges, topics, loop)")
    replay.add_argument("file", metavar="FILE.mcap", help="the recording to play (a run's telemetry.mcap)")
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
    replay.add_argument("--no-progress", action="store_true", help="no progress bar")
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
    campaign.add_argument("--seeds", type=int, default=5, metavar="N", help="seeds per fault kind (default: 5)")
    campaign.add_argument("--out", required=True, metavar="DIR", help="output directory (campaign.json, runs)")
    campaign.add_argument("--scenario", default="default",
                          help="scenario name (a shipped one, or a campaign scenario such as 'drive') or TOML file "
                               "(default: 'default')")
    campaign.add_argument("--workers", type=int, default=2, metavar="N", help="local worker processes (default: 2)")
    campaign.add_argument("--dask", default=None, metavar="ADDRESS", help="run on a Dask cluster")
    campaign.add_argument("--nominal", type=int, default=0, help="also run N fault-free runs")
    campaign.add_argument("--duration", type=float, default=None, metavar="S",
                          help="time limit of each run in simulated seconds (default: the scenario's)")
    campaign.add_argument("--matrix", default=None,
                          help="faults to inject: a matrix name ('full', 'short' in fsw/campaigns/) or TOML file "
                               "(default: built-in matrix)")
    campaign.add_argument("--pairs", type=int, default=0, metavar="N",
                          help="run N pairs of the --faults kinds (the matrix's [pairs] list first, the rest drawn "
                               "from its seed), the second fault staggered, instead of single faults")
    campaign.add_argument("--keep-recordings", action="store_true",
                          help="workers send each run's telemetry.mcap back too (default: summary.json only)")
    campaign.add_argument("--results-url", default=None, metavar="URL",
                          help="workers write their runs under URL/runs/ (fsspec, e.g. s3://bucket/campaign) "
                               "instead of sending them to the client; campaign.json goes there too")
    campaign.add_argument("--no-progress", action="store_true", help="no progress bar")
    campaign.set_defaults(func=_resolving_names("fsw.campaign"))

    node = sub.add_parser("node", help="run one part of a split deployment in this process, or all of them")
    node.add_argument("--deployment", required=True,
                      help="the split deployment: a name (e.g. sil_split, toy_split) or TOML file")
    which = node.add_mutually_exclusive_group(required=True)
    which.add_argument("--part", help="the part to run in this process")
    which.add_argument("--all", action="store_true",
                       help="run every part, one process each (parts write to OUT/<part>; the ground part "
                            "writes the telemetry and summary)")
    node.add_argument("--netns", action="store_true",
                      help="with --all: in a new network namespace with only loopback (CAN over udp_multicast)")
    node.add_argument("--scenario", default=None,
                      help="run this scenario on the deployment: a name (see `fsw scenarios`) or TOML file")
    node.add_argument("--seed", type=int, default=None, help="random seed (default: the scenario's or deployment's)")
    node.add_argument("--out", default=None, metavar="DIR", help="output directory of the recording part")
    node.add_argument("--duration", type=float, default=None, metavar="S",
                      help="override the time limit (simulated seconds)")
    node.add_argument("--run", default=None, metavar="DIR",
                      help="with --part: the run's private directory (run id, endpoint, credentials; `--all` "
                           "passes it); default: the run of this deployment's parts started one by one")
    node.add_argument("--endpoint", default=None, metavar="tcp/127.0.0.1:PORT",
                      help="with --part: the clock leader's hub, instead of the run file's")
    node.set_defaults(func=_resolving_names("fsw.node"))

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

    keys = sub.add_parser("keys", help="make, rotate, revoke and list ground keys (files of mode 0600)",
                          description="Keys files (TOML, mode 0600, never inside a source checkout). The rover's "
                                      "keys file lists the sessions it trusts; an operator's holds their key.")
    keys.add_argument("keys_action", choices=("make", "rotate", "revoke", "list"), metavar="ACTION",
                      help="make (a new key for --session), rotate (a new key for it), revoke (delete it and "
                           "refuse its commands), list (sessions and key fingerprints)")
    keys.add_argument("path", metavar="PATH", help="the keys file")
    keys.add_argument("--session", default=None, help="the session (1-64 of A-Z a-z 0-9 _ -)")
    keys.add_argument("--force", action="store_true", help="make: replace the session's key if it has one")
    keys.set_defaults(func=lambda a: _lazy("fsw.console", "keys_main")(a))

    command = sub.add_parser("command", help="send one signed command to a running rover and print its response",
                             description="Sign OPCODE with the ground key, send it to the rover's console "
                                         "endpoint (printed by `fsw run`), wait for its response. Exit 0 OK, 1 "
                                         "refused, failed or unanswered, 2 bad input.")
    command.add_argument("opcode", nargs="?", default=None, metavar="OPCODE",
                         help="COMPONENT.NAME, e.g. fsw.GET_PARAMS or guidance.RESUME")
    command.add_argument("args", nargs="*", metavar="NAME=VALUE", help="arguments (VALUE as JSON when it parses)")
    command.add_argument("--key", required=True, metavar="FILE", help="the ground keys file to sign with")
    command.add_argument("--endpoint", required=True, metavar="tcp/HOST:PORT", help="the rover's console endpoint")
    command.add_argument("--session", default=None, help="the key's session (default: the file's only one)")
    command.add_argument("--rover", default=None, help="the rover id (default: the one that answers)")
    command.add_argument("--lifetime", type=float, default=60.0, metavar="S",
                         help="the command expires S seconds of rover time after it is signed")
    command.add_argument("--timeout", type=float, default=10.0, metavar="S", help="wait at most S s for the response")
    command.add_argument("--seq", default=None, metavar="FILE",
                         help="send a time-tagged sequence (TOML [[commands]] at_s/opcode/args), checked first")
    command.set_defaults(func=_delegate("fsw.console"))
    return parser


OPTIONAL_EXTRAS = {"bokeh": "report", "foxglove": "live", "dask": "cluster", "distributed": "cluster",
                   "fsspec": "cluster"}
"""Top-level module -> the pyproject extra that installs it (the core install is what `fsw run` needs)."""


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
        extra = OPTIONAL_EXTRAS.get((exc.name or "").partition(".")[0])
        if extra is not None:
            print(f"fsw {args.command}: needs the optional '{extra}' dependencies ({exc.name} is not installed): "
                  f"pip install 'rover-fsw[{extra}]'", file=sys.stderr)
            return EXIT_BAD_INPUT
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
