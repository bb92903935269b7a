"""Command-line options generated from the settings dataclasses, so that every setting is
reachable and documented in one place: the dataclass. Each field becomes ``--field-name``
(typed from its annotation, its meaning from the field's comment, its default in the help);
options not given keep the base object's value, and the dataclass validates the result.

``add_settings_options(parser, DQNConfig, skip={"seed"})`` adds them;
``settings_overrides(args, DQNConfig)`` gives the fields given on the command line and
``settings_from_args(args, DQNConfig, base)`` the base object with them applied
(``apply_settings`` when the command adjusts the values first).
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import re
import types
import typing
import warnings
from collections.abc import Callable, Collection, Mapping, Sequence
from functools import cache
from typing import Any

from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError, ModeswitchWarning

_COMMENT = re.compile(r"^\s*#\s?(.*)$")
_FIELD = re.compile(r"^\s*(\w+)\s*:[^#]*?(?:#\s?(.*))?$")


def add_settings_options(
    parser: argparse.ArgumentParser | argparse._ArgumentGroup,
    cls: type,
    *,
    prefix: str = "",
    skip: Collection[str] = (),
    aliases: Mapping[str, Collection[str]] | None = None,
) -> None:
    """One option per field of ``cls`` (less ``skip``), named ``--<prefix><field>`` with
    underscores as dashes, plus any ``aliases[field]`` (older option names)."""
    docs, hints = field_docs(cls), typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        if f.name in skip:
            continue
        parse, metavar, kind = _parser(hints[f.name])
        flags = [_flag(prefix, f.name), *(aliases or {}).get(f.name, ())]
        default = _default(f)
        help_text = f"{docs.get(f.name, '')} (default: {_show(default)})".lstrip()
        options: dict[str, Any] = {"dest": _dest(cls, prefix, f.name), "default": argparse.SUPPRESS}
        if kind == "bool":
            options["action"] = argparse.BooleanOptionalAction
        else:
            options.update(type=parse, metavar=metavar)
        parser.add_argument(*flags, help=help_text.replace("%", "%%"), **options)


def settings_overrides(args: argparse.Namespace, cls: type, prefix: str = "") -> dict[str, Any]:
    """The fields of ``cls`` given on the command line, by field name."""
    given = vars(args)
    names = (f.name for f in dataclasses.fields(cls))
    return {n: given[_dest(cls, prefix, n)] for n in names if _dest(cls, prefix, n) in given}


def given_flags(args: argparse.Namespace, *classes: type) -> list[str]:
    """The generated options of ``classes`` given on the command line."""
    return [_flag("", name) for cls in classes for name in settings_overrides(args, cls)]


def warn_unused(args: argparse.Namespace, classes: Sequence[type], why: str) -> None:
    """A warning naming the options of ``classes`` given where nothing uses them."""
    flags = given_flags(args, *classes)
    if flags:
        warnings.warn(f"{', '.join(flags)} ignored: {why}", ModeswitchWarning, stacklevel=2)


def settings_from_args(
    args: argparse.Namespace, cls: type, base: Any = None, prefix: str = ""
) -> Any:
    """``base`` (default: ``cls()``) with the options given."""
    return apply_settings(cls, base, settings_overrides(args, cls, prefix), prefix)


def apply_settings(cls: type, base: Any, values: dict[str, Any], prefix: str = "") -> Any:
    """``base`` (default: ``cls()``) with ``values``; a value the dataclass refuses is a clear
    error naming the options."""
    try:
        return dataclasses.replace(base if base is not None else cls(), **values)
    except (TypeError, ValueError) as exc:
        given = ", ".join(_flag(prefix, name) for name in values) or "the defaults"
        raise ModeswitchError(f"invalid {cls.__name__} setting ({given}): {exc}") from None


@cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's comment in the class source: the one on its line, else the comment lines
    right above it."""
    try:
        lines = inspect.getsource(cls).splitlines()
    except (OSError, TypeError):
        return {}
    names = {f.name for f in dataclasses.fields(cls)}
    docs: dict[str, str] = {}
    above: list[str] = []
    for line in lines:
        comment, match = _COMMENT.match(line), _FIELD.match(line)
        if comment:
            above.append(comment.group(1).strip())
        elif match and match.group(1) in names and match.group(1) not in docs:
            text = (match.group(2) or "").strip() or " ".join(above)
            docs[match.group(1)] = text.replace("...", "").strip()
            above = []
        else:
            above = []
    return docs


def _flag(prefix: str, name: str) -> str:
    return "--" + (prefix + name).replace("_", "-")


def _dest(cls: type, prefix: str, name: str) -> str:
    return f"settings__{cls.__name__}__{prefix}{name}"


def _default(f: dataclasses.Field[Any]) -> Any:
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return None


def _show(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(_show(v) for v in value) or "none"
    if isinstance(value, float):
        return f"{value:g}"
    return "none" if value is None else str(value)


def _parser(hint: Any) -> tuple[Callable[[str], Any], str, str]:
    """(parse, metavar, kind) for a field's annotation."""
    args = typing.get_args(hint)
    if typing.get_origin(hint) in (typing.Union, types.UnionType) and type(None) in args:
        (inner,) = [a for a in args if a is not type(None)]
        parse, metavar, kind = _parser(inner)
        return _or_none(parse), f"{metavar}|none", kind
    if hint is bool:
        return _boolean, "BOOL", "bool"
    if hint is int:
        return arguments.integer, "INT", "int"
    if hint is float:
        return arguments.finite_float, "FLOAT", "float"
    if hint is str:
        return str, "TEXT", "str"
    if typing.get_origin(hint) is tuple:
        parse, metavar, _ = _parser(args[0])
        if len(args) == 2 and args[1] is Ellipsis:
            return _sequence(parse), f"{metavar},...", "tuple"
        return _sequence(parse, len(args)), ",".join([metavar] * len(args)), "tuple"
    raise TypeError(f"no command-line type for {hint!r}")


def _boolean(text: str) -> bool:
    if text.lower() in ("1", "true", "yes"):
        return True
    if text.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"must be true or false, got {text!r}")


def _or_none(parse: Callable[[str], Any]) -> Callable[[str], Any]:
    def parse_or_none(text: str) -> Any:
        return None if text.lower() == "none" else parse(text)

    return parse_or_none


def _sequence(
    parse: Callable[[str], Any], length: int | None = None
) -> Callable[[str], tuple[Any, ...]]:
    """Comma-separated values: at least one, or exactly ``length``."""

    def parse_all(text: str) -> tuple[Any, ...]:
        values = tuple(parse(v.strip()) for v in text.split(",") if v.strip())
        if not values or (length is not None and len(values) != length):
            wanted = f"{length} comma-separated values" if length else "comma-separated values"
            raise argparse.ArgumentTypeError(f"expected {wanted}, got {text!r}")
        return values

    return parse_all
