"""Property tests of the scenario and deployment loaders: shipped files mutated (values replaced by wrong
types, non-finite, huge or negative numbers, unknown keys, deleted keys, misspelt names and topics) are
either accepted or refused with the loader's own error naming the file; never another exception, never
a hang (a watchdog dumps the stacks and fails the run if an example does not return)."""

from __future__ import annotations

import faulthandler
import tomllib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import tomli_w
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from fsw import deployment
from hil_sim import scenario

DEPLOYMENTS = Path(deployment.__file__).parent / "deployments"
HANG_S = 300.0

WEIRD_VALUES = st.one_of(
    st.booleans(),
    st.integers(min_value=-(2**70), max_value=2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1e19, -1e19, 1e300, -1.0, 0.0, -1, 0, 2**63 - 1, 2**64, float("nan"), float("inf"),
                     float("-inf"), "", "..", "../x", "/", "/vehicle/imuu", "sim.nope", "nan", " "]),
    st.text(max_size=12),
    st.lists(st.integers(min_value=-3, max_value=3), max_size=3),
    st.dictionaries(st.text(max_size=4), st.integers(min_value=-3, max_value=3), max_size=2),
)


def _paths(value: Any, prefix: tuple[Any, ...] = ()) -> Iterator[tuple[Any, ...]]:
    """Every path (keys and indices) into a TOML value, the root excluded."""
    items: list[tuple[Any, Any]] = []
    if isinstance(value, dict):
        items = list(value.items())
    elif isinstance(value, list):
        items = list(enumerate(value))
    for key, sub in items:
        yield (*prefix, key)
        yield from _paths(sub, (*prefix, key))


def _parent(table: dict[str, Any], path: tuple[Any, ...]) -> Any:
    node: Any = table
    for key in path[:-1]:
        node = node[key]
    return node


def _misspell(text: str, data: st.DataObject) -> str:
    if not text:
        return "x"
    i = data.draw(st.integers(0, len(text) - 1))
    how = data.draw(st.sampled_from(["drop", "double", "swap", "change"]))
    if how == "drop":
        return text[:i] + text[i + 1:]
    if how == "double":
        return text[:i] + text[i] + text[i:]
    if how == "swap" and i + 1 < len(text):
        return text[:i] + text[i + 1] + text[i] + text[i + 2:]
    return text[:i] + data.draw(st.sampled_from("aeiou_/.x9")) + text[i + 1:]


def mutate(table: dict[str, Any], data: st.DataObject) -> dict[str, Any]:
    """One to three mutations of a (deep-copied) TOML table."""
    table = tomllib.loads(tomli_w.dumps(table))
    for _ in range(data.draw(st.integers(1, 3))):
        paths = list(_paths(table))
        if not paths:
            break
        path = data.draw(st.sampled_from(paths))
        parent, key = _parent(table, path), path[-1]
        op = data.draw(st.sampled_from(["replace", "replace", "unknown_key", "delete", "misspell"]))
        if op == "replace":
            parent[key] = data.draw(WEIRD_VALUES)
        elif op == "unknown_key" and isinstance(parent[key], dict):
            parent[key][data.draw(st.sampled_from(["colour", "x_m", "nmae", "z"]))] = data.draw(WEIRD_VALUES)
        elif op == "delete" and isinstance(parent, dict):
            del parent[key]
        elif op == "misspell" and isinstance(parent[key], str):
            parent[key] = _misspell(parent[key], data)
    return table


def assert_refused_cleanly(load: Callable[[str], object], text: str, error: type[Exception], source: str) -> None:
    faulthandler.dump_traceback_later(HANG_S, exit=True)
    try:
        load(text)
        event("accepted")
    except error as exc:
        assert str(exc).startswith(source), f"the message names the file: {exc}"
        event("refused")
    finally:
        faulthandler.cancel_dump_traceback_later()


# -- deployments -----------------------------------------------------------------------------------------

DEPLOYMENT_BASES = [(p, tomllib.loads(p.read_text())) for p in sorted(DEPLOYMENTS.glob("*.toml"))]
"""Each shipped deployment as written (split variants with their `extends`), mutated next to the file so
that `extends` resolves."""


def _load_deployment(base: Path) -> Callable[[str], object]:
    def load(text: str) -> object:
        return deployment.loads(text, source="fuzz.toml", path=base)
    return load


def _deployment_case(data: st.DataObject) -> None:
    base, table = data.draw(st.sampled_from(DEPLOYMENT_BASES), label="base")
    text = tomli_w.dumps(mutate(table, data))
    assert_refused_cleanly(_load_deployment(base), text, deployment.DeploymentError, "fuzz.toml: ")


@pytest.mark.slow
@pytest.mark.fuzz
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_deployments_load_or_are_refused_with_a_deployment_error(data: st.DataObject) -> None:
    _deployment_case(data)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_deployments_fast(data: st.DataObject) -> None:
    _deployment_case(data)


# -- scenarios -------------------------------------------------------------------------------------------

SCENARIO_BASES = [tomllib.loads(p.read_text()) for p in sorted(scenario.SCENARIO_DIR.glob("*.toml"))]
SCENARIO_PATH = scenario.SCENARIO_DIR / "fuzz.toml"


def _parse_scenario(text: str) -> object:
    return scenario.parse(text, SCENARIO_PATH)


def _scenario_case(data: st.DataObject) -> None:
    table = data.draw(st.sampled_from(SCENARIO_BASES), label="base")
    text = tomli_w.dumps(mutate(table, data))
    assert_refused_cleanly(_parse_scenario, text, ValueError, f"{SCENARIO_PATH}: ")


@pytest.mark.slow
@pytest.mark.fuzz
@settings(max_examples=2000, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_scenarios_load_or_are_refused_with_a_value_error(data: st.DataObject) -> None:
    _scenario_case(data)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(st.data())
def test_mutated_scenarios_fast(data: st.DataObject) -> None:
    _scenario_case(data)


def test_the_mutations_reach_the_checks_of_this_issue() -> None:
    """The misspelt topic and the non-finite values the strategies make are refused, not accepted."""
    sil = tomllib.loads((DEPLOYMENTS / "sil.toml").read_text())
    sil["connections"][0]["from"] = "/sim/vehicle/wheelss"
    with pytest.raises(deployment.DeploymentError, match="nearest: /sim/vehicle/wheels"):
        _load_deployment(DEPLOYMENTS / "sil.toml")(tomli_w.dumps(sil))
    default = tomllib.loads((scenario.SCENARIO_DIR / "default.toml").read_text())
    default["start"]["yaw_deg"] = float("nan")
    with pytest.raises(ValueError, match=r"start\.yaw_deg: must be a finite number, got nan"):
        _parse_scenario(tomli_w.dumps(default))
