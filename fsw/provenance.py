"""Which code produced a figure or a recording: the package version and, in a checkout, the git commit
(with `-dirty` when the work tree has uncommitted changes), so that a benchmark never passes off an old
result as a measurement of the current code."""

from __future__ import annotations

import subprocess
from importlib import metadata
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parents[1]


def package_version() -> str:
    """The installed distribution's version, or "unknown" when running from an uninstalled tree."""
    try:
        return metadata.version("rover-fsw")
    except metadata.PackageNotFoundError:
        return "unknown"


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(PROJECT_ROOT), *args], capture_output=True, text=True,
                              timeout=10, check=False)
    except (OSError, subprocess.TimeoutExpired):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def source_commit() -> str:
    """Short commit of the checkout this code runs from, `-dirty` when it has changes; "unknown" outside git."""
    commit = _git("rev-parse", "--short", "HEAD")
    if commit is None:
        return "unknown"
    status = _git("status", "--porcelain", "--untracked-files=no")
    return f"{commit}-dirty" if status else commit


def banner(what: str) -> str:
    """One line naming what was measured and the code that measured it."""
    return f"{what}: rover-fsw {package_version()} at commit {source_commit()}"
