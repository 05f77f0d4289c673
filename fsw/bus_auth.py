"""An authenticated bus between the parts of a split run: per-run credentials, endpoint, run id and ACL.

Each split run has a private run directory (mode 0700) holding `run.json` (run id, the hub's endpoint on
a free 127.0.0.1 port, the build that made it), one credential file per part and one for the console
(`<name>.cred`, mode 0600, `user:password`, 32 random bytes each), and the hub's password dictionary
(`users.txt`, mode 0600). The clock leader's session is the zenoh router of the run: it alone listens,
checks every connecting session's user/password (`transport/auth/usrpwd`) and applies the access control
list (`access_control`) to what each one sends it; the other parts are zenoh clients that listen nowhere.
So a process without credentials cannot join, hence neither reads nor publishes, and a part with
credentials publishes only its own topics: its components' outputs and telemetry, the framework's topics
(never the fault-injection port), `/clock/done` for a follower; only the ground part and the console
publish commands; the clock keys `/clock/go` only the leader (locally, it is the router).

Key expressions are `rover/<rover id>/<run id>/<topic>`, so two runs on one host never mix even if one
of them were pointed at the other's endpoint.

`fsw node --all` makes a fresh run directory and passes it to every part (`--run DIR`). A part started
alone without `--run` joins the run of its deployment file in `default_run_dir` (the first one started
makes it, the last one to leave deletes it; a run whose registered parts are all gone is stale and
replaced).
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import os
import secrets
import shutil
import socket
import stat
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from fsw.context import EVENTS_TOPIC
from fsw.deployment import FRAMEWORK_TOPICS, Deployment
from fsw.lockstep import DONE_TOPIC
from fsw.provenance import package_version, source_commit
from fsw.scheduler import COMMAND_TOPIC, FAULT_PORT_TOPIC

RUN_FILE = "run.json"
DICTIONARY_FILE = "users.txt"
CONSOLE_USER = "console"
ALIVE_KEY = "@alive"
RUN_FORMAT = "rover-fsw/run/v1"


class RunDirError(ValueError):
    """A run directory that is missing, malformed, unsafe (not private to this user) or mismatched."""


def build_tag() -> str:
    """This process's build, as parts compare it when they join: `<package version>+<commit>`."""
    return f"{package_version()}+{source_commit()}".replace("/", "_")


@dataclass(frozen=True)
class Credentials:
    user: str
    password: str


@dataclass(frozen=True)
class RunInfo:
    """What `run.json` says: where the hub listens, the run id in the key expressions, who made it."""

    directory: Path
    run_id: str
    endpoint: str
    build: str
    parts: tuple[str, ...]
    rover_id: str = "rover0"

    @property
    def prefix(self) -> str:
        """The run's key prefix, `rover/<rover id>/<run id>` (what a console joining the run uses)."""
        return f"rover/{self.rover_id}/{self.run_id}"

    def credentials(self, name: str) -> Credentials:
        """The credentials of part (or console) `name`, from its 0600 file."""
        path = self.directory / f"{name}.cred"
        text = _read_private(path)
        user, sep, password = text.strip().partition(":")
        if not sep or user != name or not password:
            raise RunDirError(f"{path}: expected '{name}:<password>'")
        return Credentials(user, password)

    @property
    def dictionary_file(self) -> Path:
        return self.directory / DICTIONARY_FILE


def free_loopback_port() -> int:
    """A TCP port free on 127.0.0.1 now (the hub binds it a moment later)."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)


def _read_private(path: Path) -> str:
    try:
        st = path.lstat()
    except OSError as exc:
        raise RunDirError(f"{path}: cannot read: {exc.strerror}") from exc
    if not stat.S_ISREG(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise RunDirError(f"{path}: must be a regular file of this user with mode 0600")
    return path.read_text()


def check_private_dir(path: Path) -> None:
    """Refuse a run directory another user could read or replace (a symlink, group/other access)."""
    try:
        st = path.lstat()
    except OSError as exc:
        raise RunDirError(f"run directory {path}: {exc.strerror}") from exc
    if not stat.S_ISDIR(st.st_mode) or st.st_uid != os.getuid() or st.st_mode & 0o077:
        raise RunDirError(f"run directory {path}: must be a directory of this user with mode 0700")


def create_run(directory: Path, parts: list[str], *, rover_id: str = "rover0", endpoint: str = "") -> RunInfo:
    """Fill the (empty, private) `directory` with a new run: fresh run id, endpoint, one credential each."""
    check_private_dir(directory)
    names = [*parts, CONSOLE_USER]
    creds = {name: secrets.token_hex(32) for name in names}
    for name, password in creds.items():
        _write_private(directory / f"{name}.cred", f"{name}:{password}\n")
    _write_private(directory / DICTIONARY_FILE, "".join(f"{n}:{p}\n" for n, p in creds.items()))
    info = RunInfo(directory, f"r{secrets.token_hex(6)}", endpoint or f"tcp/127.0.0.1:{free_loopback_port()}",
                   build_tag(), tuple(parts), rover_id)
    tmp = directory / (RUN_FILE + ".tmp")
    _write_private(tmp, json.dumps({"format": RUN_FORMAT, "run_id": info.run_id, "endpoint": info.endpoint,
                                    "build": info.build, "parts": list(parts), "rover_id": rover_id}))
    os.replace(tmp, directory / RUN_FILE)
    return info


def load_run(directory: Path) -> RunInfo:
    """The run in `directory` (RunDirError when it is not a complete, private run directory)."""
    check_private_dir(directory)
    try:
        data = json.loads(_read_private(directory / RUN_FILE))
        if data.get("format") != RUN_FORMAT:
            raise RunDirError(f"{directory / RUN_FILE}: not a {RUN_FORMAT} file")
        return RunInfo(directory, str(data["run_id"]), str(data["endpoint"]), str(data["build"]),
                       tuple(str(p) for p in data["parts"]), str(data["rover_id"]))
    except (json.JSONDecodeError, KeyError, TypeError, AttributeError) as exc:
        raise RunDirError(f"{directory / RUN_FILE}: malformed: {exc}") from exc


def make_private_dir(parent: Path | None = None, prefix: str = "run-") -> Path:
    """A new directory of mode 0700 (under this user's private base directory by default)."""
    return Path(tempfile.mkdtemp(prefix=prefix, dir=parent if parent is not None else private_base()))


def private_base() -> Path:
    """`<tmp>/rover-fsw-<uid>` (mode 0700, created if missing, refused if anyone else could use it)."""
    base = Path(tempfile.gettempdir()) / f"rover-fsw-{os.getuid()}"
    with contextlib.suppress(FileExistsError):
        base.mkdir(mode=0o700)
    check_private_dir(base)
    return base


def default_run_dir(dep: Deployment) -> Path:
    """Where parts of `dep` started one by one (no `--run`) meet: one directory per deployment file."""
    digest = hashlib.sha256(f"{Path(dep.source).resolve()}".encode()).hexdigest()[:16]
    return private_base() / f"node-{digest}"


def bus_rover_id(dep: Deployment) -> str:
    """The rover id of the deployment's zenoh keys (`bus.options.rover_id`, default rover0)."""
    return str(dep.spec.bus.options.get("rover_id", "rover0"))


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def join_default_run(dep: Deployment, part: str) -> RunInfo:
    """Join the run of `dep`'s parts started one by one, or make a new one if none of its parts is alive.

    Each part registers its pid (`<part>.pid`); a part whose slot is held by a live process refuses to
    start (that run already has it: pass `--run DIR` to start a second run).
    """
    directory = default_run_dir(dep)
    parts = [p.name for p in dep.spec.parts]
    base = directory.parent
    with (base / f"{directory.name}.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        pids = _registered(directory) if directory.exists() else {}
        live = {name: pid for name, pid in pids.items() if _alive(pid)}
        if part in live:
            raise RunDirError(f"part {part!r} of {dep.source} already runs (pid {live[part]}) in the run at "
                              f"{directory}; start another run with `fsw node --all` or `--run DIR`")
        if not live or not (directory / RUN_FILE).exists():
            if directory.exists():
                for entry in directory.iterdir():
                    entry.unlink()
            else:
                directory.mkdir(mode=0o700)
            info = create_run(directory, parts, rover_id=bus_rover_id(dep))
        else:
            info = load_run(directory)
        _write_private(directory / f"{part}.pid", str(os.getpid()))
    return info


def leave_default_run(dep: Deployment, part: str) -> None:
    """A part of the default run leaves: its pid is unregistered, and the last one out deletes the run
    directory (its credentials are good for that run only)."""
    directory = default_run_dir(dep)
    if not directory.exists():
        return
    with (directory.parent / f"{directory.name}.lock").open("a") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        pids = _registered(directory)
        if pids.get(part) == os.getpid():
            (directory / f"{part}.pid").unlink()
            del pids[part]
        if not any(_alive(pid) for pid in pids.values()):
            shutil.rmtree(directory, ignore_errors=True)


def _registered(directory: Path) -> dict[str, int]:
    out: dict[str, int] = {}
    for path in directory.glob("*.pid"):
        try:
            out[path.stem] = int(path.read_text())
        except (OSError, ValueError):
            continue
    return out


# -- access control -----------------------------------------------------------------------------------------


def published_topics(dep: Deployment, part: str, leader: str) -> list[str]:
    """The topics part `part` may publish: its components' outputs and telemetry, the framework's topics
    (not commands, not the fault-injection port), `/clock/done` for a follower, commands for the ground."""
    entry = dep.part(part)
    topics = {t for t in FRAMEWORK_TOPICS if t not in (COMMAND_TOPIC, FAULT_PORT_TOPIC)}
    topics.add(EVENTS_TOPIC)
    for name in entry.components:
        topics.update(dep.plan(name).outputs.values())
        topics.add(f"/tlm/{name}")
    if entry.components and part != leader:
        topics.add(DONE_TOPIC)
    if not entry.components:
        topics.add(COMMAND_TOPIC)
    return sorted(topics)


ALL_MESSAGES = ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
                "liveliness_token", "declare_liveliness_subscriber", "liveliness_query"]


def acl_config(dep: Deployment, prefix: str, leader: str) -> dict[str, Any]:
    """The hub's `access_control` section: default deny; each part may subscribe under the run's prefix,
    hold its liveliness token, and put on its own topics; the console puts commands only."""
    names = [p.name for p in dep.spec.parts if p.name != leader]
    everything = [f"{prefix}/**", f"{prefix}/{ALIVE_KEY}/**"]  # `@` chunks match only verbatim
    rules: list[dict[str, Any]] = [
        {"id": "to_members", "messages": ALL_MESSAGES, "flows": ["egress"], "permission": "allow",
         "key_exprs": everything},
        {"id": "listen", "messages": ["declare_subscriber", "declare_liveliness_subscriber", "liveliness_query"],
         "flows": ["ingress"], "permission": "allow", "key_exprs": everything},
        {"id": "console_put", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
         "key_exprs": [prefix + COMMAND_TOPIC]},
    ]
    subjects: list[dict[str, Any]] = [{"id": f"s_{CONSOLE_USER}", "usernames": [CONSOLE_USER]}]
    policies: list[dict[str, Any]] = [{"rules": ["to_members", "listen", "console_put"],
                                       "subjects": [f"s_{CONSOLE_USER}"]}]
    for name in names:
        rules.append({"id": f"alive_{name}", "messages": ["liveliness_token"], "flows": ["ingress"],
                      "permission": "allow", "key_exprs": [f"{prefix}/{ALIVE_KEY}/{name}/*"]})
        rules.append({"id": f"put_{name}", "messages": ["put"], "flows": ["ingress"], "permission": "allow",
                      "key_exprs": [prefix + t for t in published_topics(dep, name, leader)]})
        subjects.append({"id": f"s_{name}", "usernames": [name]})
        policies.append({"rules": ["to_members", "listen", f"alive_{name}", f"put_{name}"],
                         "subjects": [f"s_{name}"]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}
