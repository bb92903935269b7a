"""The type check of a settings dataclass: a model file's JSON or a caller can hold anything."""

from __future__ import annotations

from dataclasses import fields
from numbers import Integral, Real
from typing import Any

# a field annotated with one of these holds that kind of value (the annotations are text)
_KINDS: dict[str, tuple[type, str]] = {
    "int": (Integral, "a whole number"),
    "float": (Real, "a number"),
    "bool": (bool, "true or false"),
    "str": (str, "text"),
}


def is_whole(value: Any) -> bool:
    """A whole number as JSON or Python holds it: no flag (True), no 3.0, no text."""
    return isinstance(value, Integral) and not isinstance(value, bool)


def describe_fields(settings: Any, expected: dict[str, str]) -> str:
    """ "name = value, expected what" for each field of ``expected``, for an error message."""
    return "; ".join(f"{n} = {getattr(settings, n)!r}, expected {e}" for n, e in expected.items())


def wrong_field_types(settings: Any) -> dict[str, str]:
    """What each plainly annotated field (int, float, bool, str) of the dataclass instance
    ``settings`` should hold, for the fields that hold something else (a flag is no number)."""
    wrong = {}
    for f in fields(settings):
        if f.type not in _KINDS:
            continue
        kind, words = _KINDS[str(f.type)]
        value = getattr(settings, f.name)
        if not isinstance(value, kind) or (f.type != "bool" and isinstance(value, bool)):
            wrong[f.name] = words
    return wrong
