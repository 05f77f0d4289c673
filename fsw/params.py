"""Typed component parameters with ranges and defaults, validated when a deployment is loaded.

A parameter set is a frozen msgspec Struct; ranges are `Annotated[float, msgspec.Meta(ge=..., le=...)]`.
A bad value is refused with an error naming the component, the parameter and the allowed range.

Parameters change at run time (`fsw.SET_PARAM`) and act from the next step. One that a component can
only take when it is built (the size of a buffer, a table file) is marked
`Annotated[T, msgspec.Meta(...), RESTART_ONLY]`: a run-time change of it is refused, never accepted and
ignored.
"""

from __future__ import annotations

import functools
import re
from typing import Any, TypeVar

import msgspec

P = TypeVar("P", bound="Params")

RESTART_ONLY = msgspec.Meta(extra={"restart_only": True})
"""Marks a parameter that takes effect only when its component is built: `Annotated[T, ..., RESTART_ONLY]`."""


class Params(msgspec.Struct, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """Base of every component's parameters (subclass and add annotated fields with defaults)."""


class NoParams(Params, frozen=True, kw_only=True, forbid_unknown_fields=True):
    """For components without parameters."""


class ParameterError(ValueError):
    """A parameter value was refused: says which component, which parameter, and what is allowed."""

    def __init__(self, component: str, parameter: str, detail: str) -> None:
        super().__init__(f"component '{component}': parameter '{parameter}': {detail}")
        self.component = component
        self.parameter = parameter
        self.detail = detail


_PATH = re.compile(r"at `\$\.([A-Za-z0-9_]+)")
_UNKNOWN = re.compile(r"unknown field `([^`]+)`")
_NAMED = re.compile(r"^(([A-Za-z_][A-Za-z0-9_]*)[A-Za-z0-9_.\[\]]*): (.+)$", re.DOTALL)


def allowed_range(params_type: type[Params], name: str) -> str:
    """Human-readable constraint of one parameter, e.g. `float in [0.0, 10.0]`."""
    info = msgspec.inspect.type_info(params_type)
    assert isinstance(info, msgspec.inspect.StructType)
    for field in info.fields:
        if field.name == name:
            return _describe(field.type)
    return "unknown parameter"


def _describe(t: msgspec.inspect.Type) -> str:
    if isinstance(t, msgspec.inspect.Metadata):
        return _describe(t.type)
    kind = type(t).__name__.removesuffix("Type").lower()
    bounds = []
    for attr, symbol in (("ge", ">="), ("gt", ">"), ("le", "<="), ("lt", "<")):
        value = getattr(t, attr, None)
        if value is not None:
            bounds.append(f"{symbol} {value}")
    if isinstance(t, msgspec.inspect.LiteralType):
        return "one of " + ", ".join(repr(v) for v in t.values)
    if isinstance(t, msgspec.inspect.EnumType):
        return "one of " + ", ".join(repr(m.value) for m in t.cls)
    return kind + (" " + " and ".join(bounds) if bounds else "")


def load_params(component: str, params_type: type[P], values: dict[str, Any]) -> P:
    """Build a parameter set from raw values (a deployment table), refusing bad ones clearly."""
    try:
        return msgspec.convert(values, params_type, strict=False)
    except msgspec.ValidationError as exc:
        text = str(exc)
        unknown = _UNKNOWN.search(text)
        if unknown:
            known = ", ".join(params_type.__struct_fields__) or "none"
            raise ParameterError(component, unknown.group(1), f"unknown parameter (known: {known})") from exc
        path = _PATH.search(text)
        if path is None:
            name, reason = _checked_field(params_type, text)
            raise ParameterError(component, name, reason) from exc
        name = path.group(1)
        given = values.get(name, "<missing>")
        allowed = allowed_range(params_type, name)
        raise ParameterError(component, name, f"value {given!r} refused: {text}; allowed: {allowed}") from exc


def _checked_field(params_type: type[Params], text: str) -> tuple[str, str]:
    """(parameter, reason) of an error raised by a parameter set's own checks (`__post_init__`), which
    msgspec reports without a path: the parameter named at the start of the message (`name: reason` or
    `name.sub: reason`) when it is one of the set's fields, else `params` with the whole message."""
    named = _NAMED.match(text)
    if named and named.group(2) in params_type.__struct_fields__:
        return named.group(1), named.group(3)
    return "params", text


class RestartOnlyParameter(ParameterError):
    """A run-time change of a parameter that takes effect only when the component is built."""

    def __init__(self, component: str, parameter: str) -> None:
        super().__init__(component, parameter, "restart-only: it takes effect only when the component is built "
                         "(set it in the deployment; RESTART builds the component from there); not changed")


@functools.cache
def restart_only_fields(params_type: type) -> frozenset[str]:
    """The fields of a parameter set marked RESTART_ONLY (on the field's type, or on one member of a union)."""
    info = msgspec.inspect.type_info(params_type)
    if not isinstance(info, msgspec.inspect.StructType):
        raise ValueError(f"restart_only_fields: {params_type!r} is not a parameter set (a msgspec Struct)")
    return frozenset(field.name for field in info.fields if _restart_only(field.type))


def _restart_only(t: msgspec.inspect.Type) -> bool:
    if isinstance(t, msgspec.inspect.Metadata):
        return bool((t.extra or {}).get("restart_only")) or _restart_only(t.type)
    if isinstance(t, msgspec.inspect.UnionType):
        return any(_restart_only(member) for member in t.types)
    return False


def update_params(component: str, current: P, name: str, value: Any) -> P:
    """A copy of `current` with one parameter changed, validated like a fresh load; a restart-only
    parameter is refused (RestartOnlyParameter)."""
    if name not in current.__struct_fields__:
        known = ", ".join(current.__struct_fields__) or "none"
        raise ParameterError(component, name, f"unknown parameter (known: {known})")
    if name in restart_only_fields(type(current)):
        raise RestartOnlyParameter(component, name)
    values = msgspec.structs.asdict(current)
    values[name] = value
    return load_params(component, type(current), values)
