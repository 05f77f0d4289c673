"""Components through the harness: outputs, ctx.new vs ctx.latest, events, telemetry, commands, params."""

from __future__ import annotations

import pytest

from fsw.examples import Counter, Integrator, Sample, ThresholdMonitor
from fsw.msgs.core import Severity
from fsw.params import ParameterError, Params, load_params
from fsw.testing import ComponentHarness


def test_counter_emits_each_step_with_header_and_telemetry():
    h = ComponentHarness(Counter, params={"increment": 2.0})
    h.step(3)
    out = h.outputs("count")
    assert [m.value for m in out] == [2.0, 4.0, 6.0]
    assert [m.header.seq for m in out] == [1, 2, 3]
    assert [m.header.stamp_ns for m in out] == [0, 100_000_000, 200_000_000]
    assert out[0].header.source == "uut"
    assert h.telemetry("value_tlm") == [2.0, 4.0, 6.0]


def test_integrator_takes_all_queued_samples_since_last_step():
    h = ComponentHarness(Integrator, rate_hz=1.0)
    for v in (1.0, 2.0, 3.0):
        h.send("samples", Sample(value=v))
    h.step()
    assert h.telemetry("received") == [3]
    h.step()
    assert h.telemetry("received") == [3, 0]


def test_threshold_monitor_sees_latest_and_raises_event():
    h = ComponentHarness(ThresholdMonitor, params={"limit": 5.0})
    h.send("sample", Sample(value=1.0))
    h.send("sample", Sample(value=9.0))
    h.step()
    events = h.events("over_limit")
    assert len(events) == 1 and events[0].severity == "WARNING_HI" and events[0].level == 4
    assert "9.00" in events[0].message
    h.step()
    assert h.telemetry("over") == [True, True]


def test_repeating_events_are_throttled_and_summarised():
    h = ComponentHarness(ThresholdMonitor, params={"limit": 5.0}, rate_hz=10)
    h.send("sample", Sample(value=9.0))
    h.run_for(5.0)
    assert len(h.events("over_limit")) == 5
    h.run_for(6.0)
    later = h.events("over_limit")
    assert len(later) == 10
    assert "similar events suppressed" in later[5].message


def test_command_ok_validation_error_refused_and_invalid_opcode():
    h = ComponentHarness(Counter)
    h.step(2)
    assert h.command("RESET", value=10.0).status == "OK"
    h.step()
    assert [m.value for m in h.outputs("count")][-2:] == [11.0, 12.0]
    bad = h.command("RESET", value="ten")
    assert bad.status == "VALIDATION_ERROR" and "value" in bad.message
    out_of_range = h.command("RESET", value=1e7)
    assert out_of_range.status == "VALIDATION_ERROR"
    refused = h.command("RESET", value=2e5)
    assert refused.status == "VALIDATION_ERROR" and "refused" in refused.message
    assert h.command("LAUNCH").status == "INVALID_OPCODE"
    assert h.command("nosuch.RESET").status == "INVALID_OPCODE"


def test_parameter_changed_at_run_time_by_command():
    h = ComponentHarness(Counter, params={"increment": 1.0})
    r = h.command("fsw.SET_PARAM", component="uut", name="increment", value=3.0)
    assert r.status == "OK"
    h.step()
    values = [m.value for m in h.outputs("count")]
    assert values[-1] - values[-2] == 3.0
    bad = h.command("fsw.SET_PARAM", component="uut", name="increment", value=1000.0)
    assert bad.status == "VALIDATION_ERROR" and "increment" in bad.message and "<= 100.0" in bad.message
    unknown = h.command("fsw.SET_PARAM", component="uut", name="gain", value=1.0)
    assert unknown.status == "VALIDATION_ERROR" and "unknown parameter" in unknown.message


def test_bad_parameter_refused_naming_component_parameter_and_range():
    with pytest.raises(ParameterError) as err:
        ComponentHarness(Counter, params={"increment": 500.0}, name="odo")
    text = str(err.value)
    assert "'odo'" in text and "'increment'" in text and "<= 100.0" in text and ">= -100.0" in text
    with pytest.raises(ParameterError, match="unknown parameter"):
        ComponentHarness(Counter, params={"gain": 1.0})


class _CheckedParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Parameters whose own check (`__post_init__`) names the field, as component parameter sets do."""

    span: tuple[float, float] = (0.0, 1.0)

    def __post_init__(self) -> None:
        if self.span[0] > self.span[1]:
            raise ValueError(f"span: must be ordered, got {self.span!r}")
        if self.span[1] > 100.0:
            raise ValueError("the span is too long")


def test_parameter_check_errors_name_the_component_and_field_without_bogus_parts():
    with pytest.raises(ParameterError) as err:
        load_params("gauge", _CheckedParams, {"span": [2.0, 1.0]})
    assert str(err.value) == "component 'gauge': parameter 'span': must be ordered, got (2.0, 1.0)"
    assert err.value.parameter == "span"
    with pytest.raises(ParameterError) as err:
        load_params("gauge", _CheckedParams, {"span": [0.0, 500.0]})
    assert str(err.value) == "component 'gauge': parameter 'params': the span is too long"


def test_seeded_rng_is_reproducible_and_seed_dependent():
    def run(seed: int) -> list[float]:
        h = ComponentHarness(Counter, params={"noise": 1.0}, seed=seed)
        h.step(5)
        return [m.value for m in h.outputs("count")]

    assert run(1) == run(1)
    assert run(1) != run(2)


def test_events_have_severity_order():
    assert Severity.FATAL > Severity.WARNING_HI > Severity.WARNING_LO > Severity.ACTIVITY_HI > Severity.DIAGNOSTIC
