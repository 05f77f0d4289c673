"""`make bench` runs every benchmark with no arguments: none may require a positional argument (a
benchmark that needed a file stopped `make bench` before the nine after it), and each names the commit
it measured."""

from __future__ import annotations

import contextlib
import io
import re
import runpy
import sys
from pathlib import Path

import pytest

BENCH_DIR = Path(__file__).resolve().parents[2] / "bench"
BENCHES = sorted(BENCH_DIR.glob("bench_*.py"))


def usage_of(path: Path) -> str:
    """The benchmark's argparse usage line, read by running it with --help in this process."""
    out = io.StringIO()
    argv = sys.argv
    sys.argv = [str(path), "--help"]
    try:
        with contextlib.redirect_stdout(out), pytest.raises(SystemExit) as stop:
            runpy.run_path(str(path), run_name="__main__")
    finally:
        sys.argv = argv
    assert stop.value.code in (0, None), f"{path.name} --help exited {stop.value.code}"
    return out.getvalue()


@pytest.mark.parametrize("path", BENCHES, ids=lambda p: p.name)
def test_benchmark_needs_no_positional_argument_and_prints_its_commit(path):
    source = path.read_text()
    assert "banner(" in source or "source_commit(" in source, f"{path.name} does not print the commit it measured"
    if "argparse" not in source:
        return
    text = usage_of(path)
    usage = " ".join(text[text.index("usage:"):].split("\n\n")[0].split())
    options = re.sub(r"\[[^\[\]]*(\[[^\[\]]*\])*[^\[\]]*\]", "", usage.removeprefix("usage:")).split()[1:]
    assert options == [], f"{path.name} requires {options}: `make bench` cannot run it without input"
