"""Typed component parameters with ranges and defaults, validated when a deployment is loaded.

A parameter set is a frozen msgspec Struct; ranges are `Annotated[float, msgspec.Meta(ge=..., le=...)]`.
A bad value is refused with an error naming the component, the parameter and the allowed range.
"""

from __future__ import annotations

import re
from typing import Any, TypeVar

import msgspec

P = TypeVar("P", bound="Params")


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


def update_params(component: str, current: P, name: str, value: Any) -> P:
    """A copy of `current` with one parameter changed, validated like a fresh load."""
    if name not in current.__struct_fields__:
        known = ", ".join(current.__struct_fields__) or "none"
        raise ParameterError(component, name, f"unknown parameter (known: {known})")
    values = msgspec.structs.asdict(current)
    values[name] = value
    return load_params(component, type(current), values)
