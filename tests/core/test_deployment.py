"""Deployment files are validated before anything starts; errors name the file and the entry."""

from __future__ import annotations

import pytest

from fsw.deployment import DeploymentError, loads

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
