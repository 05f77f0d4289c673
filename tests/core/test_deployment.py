"""Deployment files are validated before anything starts; errors name the file and the entry."""

from __future__ import annotations

import re

import pytest

from fsw.deployment import RECORDER_COMPRESSIONS, DeploymentError, load, loads, read_table

HEAD = """
name = "t"
[[rate_groups]]
name = "fast"
rate_hz = 100
[[rate_groups]]
name = "slow"
rate_hz = 10
"""

GOOD = HEAD + """
[[components]]
name = "counter"
type = "example.counter"
[[components]]
name = "monitor"
type = "example.threshold"
[[connections]]
from = "counter.count"
to = "monitor.sample"
"""


def test_good_deployment_binds_topics():
    dep = loads(GOOD, source="good.toml")
    monitor = dep.plan("monitor")
    assert monitor.inputs == {"sample": ["/counter/count"]}
    assert dep.plan("counter").group == "fast"


@pytest.mark.parametrize(("text", "expected"), [
    (HEAD + '[[components]]\nname = "x"\ntype = "nosuch.thing"\n', "components[0] ('x'): unknown component type"),
    (HEAD + '[[components]]\nname = "m"\ntype = "example.threshold"\n', "required input 'sample'"),
    (GOOD + '[[components]]\nname = "img"\ntype = "example.image_source"\n[[connections]]\nfrom = "img.image"\n'
     'to = "monitor.sample"\n', "type mismatch: img.image sends Image, monitor.sample takes Sample"),
    (GOOD.replace('type = "example.counter"', 'type = "example.counter"\nparams = { gain = 2 }'),
     "parameter 'gain': unknown parameter"),
    (GOOD.replace('type = "example.counter"', 'type = "example.counter"\nparams = { increment = 1e9 }'),
     "parameter 'increment'"),
    (GOOD.replace('type = "example.counter"', 'type = "example.counter"\ngroup = "medium"'),
     "unknown rate group 'medium'"),
    (GOOD.replace('to = "monitor.sample"', 'to = "monitor.nothing"'), "has no input 'nothing'"),
    (GOOD.replace('from = "counter.count"', 'from = "ghost.count"'), "unknown component 'ghost'"),
    (HEAD.replace("rate_hz = 10\n", "rate_hz = 30\n"), "('slow'): 30.0 Hz does not divide"),
    (GOOD + "\nunknown_key = 1\n", "unknown field `unknown_key`"),
    ("name = [", "not valid TOML"),
])
def test_bad_deployments_are_refused_with_file_and_entry(text, expected):
    with pytest.raises(DeploymentError) as err:
        loads(text, source="bad.toml")
    assert str(err.value).startswith("bad.toml:")
    assert expected in str(err.value)


@pytest.mark.parametrize(("settings", "expected"), [
    ("seed = -1", "bad.toml: seed: expected `int` >= 0, got -1"),
    ("duration_s = -5.0", "bad.toml: duration_s: expected `float` > 0.0, got -5.0"),
    ("duration_s = inf", "bad.toml: duration_s: must be a finite number > 0, got inf"),
    ("[scheduler]\nhealth_period_s = 0.0", "bad.toml: scheduler.health_period_s: expected `float` > 0.0, got 0.0"),
    ("[recorder]\nchunk_size = -1", "bad.toml: recorder.chunk_size: expected `int` >= 1, got -1"),
    ("[recorder]\nflush_interval_s = 0.0", "bad.toml: recorder.flush_interval_s: expected `float` > 0.0, got 0.0"),
    ('[recorder]\ncompression = "bogus"',
     "bad.toml: recorder.compression: must be one of lz4, zstd, none, got 'bogus'"),
    ('[bus]\nbackend = "bogus"', "bad.toml: bus.backend: unknown bus backend 'bogus' (known: inprocess, zenoh)"),
    ('[recorder]\nexclude = ["/ok", "["]', "bad.toml: recorder.exclude[1]: bad pattern '[': unterminated"),
    ("[recorder]\nexclude = [3]", "bad.toml: recorder.exclude[0]: expected `str`, got `int` (3)"),
])
def test_bad_run_settings_are_refused_before_running_naming_the_key_and_value(settings, expected):
    with pytest.raises(DeploymentError) as err:
        text = GOOD + "\n" + settings if settings.startswith("[") else settings + "\n" + GOOD
        loads(text, source="bad.toml")
    assert str(err.value).startswith(expected)


def test_the_compressions_checked_are_the_ones_the_recorder_writes():
    from fsw import recorder

    assert set(RECORDER_COMPRESSIONS) == set(recorder._COMPRESSION)


def test_an_unknown_component_plan_is_a_deployment_error_listing_the_known_ones():
    with pytest.raises(DeploymentError, match=re.escape("good.toml: no component 'ghost' (components: counter, "
                                                        "monitor)")):
        loads(GOOD, source="good.toml").plan("ghost")


# -- extends -------------------------------------------------------------------------------------------


def write(tmp_path, name: str, text: str):
    path = tmp_path / name
    path.write_text(text)
    return path


def test_a_file_extends_another_with_its_own_keys_and_parameters(tmp_path):
    write(tmp_path, "base.toml", GOOD.replace('type = "example.counter"',
                                              'type = "example.counter"\nparams = { increment = 0.5, noise = 0.1 }'))
    child = write(tmp_path, "child.toml", 'extends = "base.toml"\nname = "child"\nduration_s = 2.0\n'
                                          '[params.counter]\nincrement = 2.0\n')
    dep = load(child)
    assert dep.spec.name == "child" and dep.spec.duration_s == 2.0
    assert [c.name for c in dep.spec.components] == ["counter", "monitor"]
    assert dep.spec.components[0].params == {"increment": 2.0, "noise": 0.1}, "merged over the base's"
    assert dep.plan("monitor").inputs == {"sample": ["/counter/count"]}
    assert "extends" not in dep.text and loads(dep.text).spec == dep.spec, "what is recorded stands alone"
    assert read_table(child)["components"][0]["params"]["increment"] == 2.0


def test_extends_chains_and_resolves_relative_to_each_file(tmp_path):
    (tmp_path / "sub").mkdir()
    write(tmp_path, "base.toml", GOOD)
    write(tmp_path, "sub/middle.toml", 'extends = "../base.toml"\nname = "middle"\n[params.monitor]\nlimit = 3.0\n')
    leaf = write(tmp_path, "leaf.toml", 'extends = "sub/middle.toml"\nname = "leaf"\n')
    dep = load(leaf)
    assert dep.spec.name == "leaf" and dep.spec.components[1].params == {"limit": 3.0}


@pytest.mark.parametrize(("files", "expected"), [
    ({"c.toml": 'extends = "missing.toml"\nname = "c"\n'}, "c.toml: extends 'missing.toml': cannot read"),
    ({"c.toml": 'extends = "b.toml"\nname = "c"\n[params.nosuch]\nx = 1\n', "b.toml": GOOD},
     "c.toml: params.nosuch: no such component in b.toml (components: counter, monitor)"),
    ({"c.toml": 'extends = "b.toml"\nname = "c"\n', "b.toml": 'extends = "c.toml"\nname = "b"\n'},
     "a cycle (c.toml -> b.toml -> c.toml)"),
    ({"c.toml": 'extends = "c.toml"\nname = "c"\n'}, "a cycle (c.toml -> c.toml)"),
    ({"c.toml": 'extends = 3\nname = "c"\n'}, "extends: expected a deployment file name, got 3"),
    ({"c.toml": 'extends = "b.toml"\nname = "c"\n[params]\ncounter = 1\n', "b.toml": GOOD},
     "params.counter: expected a table of parameters, got 1"),
    ({"c.toml": 'extends = "b.toml"\nname = "c"\n', "b.toml": "name = ["}, "b.toml: not valid TOML"),
    ({"c.toml": 'extends = "b.toml"\nname = "c"\n[params.counter]\ngain = 2\n', "b.toml": GOOD},
     "parameter 'gain': unknown parameter"),
])
def test_a_bad_extends_is_refused_naming_the_file_and_entry(tmp_path, files, expected):
    for name, text in files.items():
        write(tmp_path, name, text)
    with pytest.raises(DeploymentError, match=re.escape(expected)):
        load(tmp_path / "c.toml")


def test_text_without_a_file_cannot_extend():
    with pytest.raises(DeploymentError, match="only a deployment read from a file can extend another"):
        loads('extends = "sil.toml"\nname = "x"\n', source="<text>")
