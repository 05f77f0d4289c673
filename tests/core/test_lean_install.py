"""The install is lean and honest: everything the packages import is declared (core or an extra), and a
run imports no optional extra, so the core install is enough for `fsw run`."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
PACKAGES = ("fsw", "bus", "components", "fdir", "hil_sim")
DISTRIBUTION_MODULES = {
    "numpy": "numpy", "opencv-python-headless": "cv2", "filterpy": "filterpy", "python-can": "can",
    "cantools": "cantools", "mcap": "mcap", "mcap-protobuf-support": "mcap_protobuf", "protobuf": "google",
    "foxglove-schemas-protobuf": "foxglove_schemas_protobuf", "eclipse-zenoh": "zenoh", "msgspec": "msgspec",
    "rich": "rich", "tomli-w": "tomli_w", "numba": "numba", "lz4": "lz4", "zstandard": "zstandard",
    "bokeh": "bokeh", "foxglove-sdk": "foxglove", "dask": "dask", "distributed": "distributed", "fsspec": "fsspec",
}
"""Distribution name -> the top-level module it installs."""
DEV_ONLY = {"skimage"}
"""Imported lazily by the synthetic-data helpers that tests and benches use (`dev` installs them)."""


def _name(requirement: str) -> str:
    for stop in "<>=![; ":
        requirement = requirement.split(stop)[0]
    return requirement.strip()


def declared() -> tuple[set[str], dict[str, set[str]]]:
    """Top-level modules of the core dependencies, and of each extra (dev excluded)."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    core = {DISTRIBUTION_MODULES[_name(r)] for r in project["dependencies"]}
    extras = {name: {DISTRIBUTION_MODULES[_name(r)] for r in reqs}
              for name, reqs in project["optional-dependencies"].items() if name != "dev"}
    return core, extras


def imported_top_level() -> dict[str, set[str]]:
    """Every top-level module the packages import (at any depth of the code) -> the files importing it."""
    found: dict[str, set[str]] = {}
    for package in PACKAGES:
        for path in (ROOT / package).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                names: list[str] = []
                if isinstance(node, ast.Import):
                    names = [alias.name for alias in node.names]
                elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                    names = [node.module]
                for name in names:
                    found.setdefault(name.partition(".")[0], set()).add(str(path.relative_to(ROOT)))
    return found


def test_every_module_the_packages_import_is_declared():
    core, extras = declared()
    allowed = core | set().union(*extras.values()) | DEV_ONLY | set(PACKAGES) | set(sys.stdlib_module_names)
    undeclared = {name: sorted(files) for name, files in imported_top_level().items() if name not in allowed}
    assert not undeclared, f"imported but not declared in pyproject.toml: {undeclared}"


def test_every_core_dependency_is_imported_by_the_packages():
    core, _ = declared()
    unused = core - set(imported_top_level())
    assert not unused, f"core dependencies nothing imports: {sorted(unused)}"


def test_a_run_imports_no_optional_extra(tmp_path):
    script = (
        "import json, sys\n"
        "from fsw.cli import main\n"
        f"code = main(['run', '--deployment', 'toy', '--duration', '1', '--out', {str(tmp_path / 'run')!r},"
        " '--no-progress'])\n"
        "print(json.dumps({'code': code, 'modules': sorted({m.partition('.')[0] for m in sys.modules})}))\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, cwd=ROOT, check=False,
                          env={"PATH": "/usr/bin:/bin", "FSW_LOCAL_CONSOLE": "off"})
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout.strip().splitlines()[-1])
    assert result["code"] == 0, done.stderr
    _, extras = declared()
    optional = set().union(*extras.values())
    assert not optional & set(result["modules"]), f"a run imported optional extras: {optional & set(result['modules'])}"
