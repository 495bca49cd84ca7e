"""The building block of every configuration: a dataclass field with unit, source and bounds.

`param` attaches metadata to a field so that the loader can validate values and
the docs can list every value of the paper with its unit and where it comes from.
"""

from __future__ import annotations

import dataclasses
from typing import Any


class ConfigError(ValueError):
    """A configuration value is unknown, of the wrong type or out of range (one line)."""


def param(
    default: Any,
    unit: str = "",
    source: str = "",
    *,
    lo: float | None = None,
    hi: float | None = None,
    lo_open: bool = False,
    hi_open: bool = False,
    choices: tuple[Any, ...] | None = None,
    doc: str = "",
) -> Any:
    """A configuration field.

    unit:    physical unit ("m", "m/s", "s", "" for dimensionless).
    source:  the paper's equation or table, or "DECISIONS.md", or "ours" with a reason in `doc`.
    lo, hi:  inclusive bounds (``lo_open`` / ``hi_open`` make them strict).
    choices: the allowed values for strings and enumerations.
    """
    meta = {"unit": unit, "source": source, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open, "choices": choices, "doc": doc}
    if isinstance(default, (list, dict, set)):
        raise TypeError("mutable defaults are not allowed in a frozen configuration")
    return dataclasses.field(default=default, metadata=meta)


def section(factory: type) -> Any:
    """A nested configuration section (itself a frozen dataclass)."""
    return dataclasses.field(default_factory=factory, metadata={"section": True})


def check_value(name: str, value: Any, field: dataclasses.Field, annotation: Any) -> Any:
    """Check one value against its field's type and bounds; returns the value (ints widened to float)."""
    meta = field.metadata
    kind = annotation if isinstance(annotation, type) else None
    if kind is None:  # annotations are strings under `from __future__ import annotations`
        kind = {"float": float, "int": int, "bool": bool, "str": str, "tuple[str, ...]": tuple}.get(str(annotation))
    if kind is tuple:  # a list of strings (a TOML array); stored as a tuple, as a frozen config must be
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            raise ConfigError(f"{name}: expected a list of strings, got {value!r}")
        return tuple(value)
    if kind is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{name}: expected true or false, got {value!r}")
    elif kind is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{name}: expected an integer, got {value!r}")
    elif kind is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"{name}: expected a number, got {value!r}")
        value = float(value)
        if value != value or value in (float("inf"), float("-inf")):
            raise ConfigError(f"{name}: expected a finite number, got {value!r}")
    elif kind is str:
        if not isinstance(value, str):
            raise ConfigError(f"{name}: expected a string, got {value!r}")
    choices = meta.get("choices")
    if choices is not None and value not in choices:
        raise ConfigError(f"{name}: {value!r} is not one of {', '.join(map(repr, choices))}")
    lo, hi = meta.get("lo"), meta.get("hi")
    if lo is not None and (value < lo or (meta.get("lo_open") and value == lo)):
        op = ">" if meta.get("lo_open") else ">="
        raise ConfigError(f"{name}: {value!r} is out of range (must be {op} {lo})")
    if hi is not None and (value > hi or (meta.get("hi_open") and value == hi)):
        op = "<" if meta.get("hi_open") else "<="
        raise ConfigError(f"{name}: {value!r} is out of range (must be {op} {hi})")
    return value
