"""The ``modeswitch`` command-line tool: one subcommand group per concern."""

from __future__ import annotations

import argparse
import sys
import warnings
from collections.abc import Sequence
from typing import TextIO

from modeswitch import __version__
from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError, ModeswitchWarning

# Each module exposes ``register(subparsers)``; its parsers set ``func`` to a handler(args) -> int.
_GROUPS = (
    "dataset",
    "reproduce",
    "intent",
    "trajectory",
    "agent",
    "session",
    "serve",
    "export",
    "sweep",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="modeswitch",
        description="Intelligent mode-switching framework for teleoperation.",
    )
    parser.add_argument("--version", action="version", version=f"modeswitch {__version__}")
    subparsers = parser.add_subparsers(dest="group", metavar="COMMAND")
    subparsers.required = True
    import importlib

    for name in _GROUPS:
        importlib.import_module(f"modeswitch.cli.{name}").register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        arguments.outputs_apart(args, positional_dests(parser))
        with warnings.catch_warnings():
            warnings.showwarning = _show_warning
            return int(args.func(args) or 0)
    except ModeswitchError as exc:
        print(f"modeswitch: error: {_one_line(str(exc))}", file=sys.stderr)
        return 2
    except OSError as exc:  # a file system error the checks could not foresee (disk full, ...)
        print(f"modeswitch: error: {_one_line(_describe(exc))}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("modeswitch: interrupted", file=sys.stderr)
        return 130


def positional_dests(parser: argparse.ArgumentParser) -> dict[str, str]:
    """The metavar of every argument given without an option, by destination, in every
    subcommand."""
    found: dict[str, str] = {}
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                found |= positional_dests(sub)
        elif not action.option_strings:
            found[action.dest] = str(action.metavar or action.dest.upper())
    return found


def _show_warning(
    message: Warning | str,
    category: type[Warning],
    filename: str,
    lineno: int,
    file: TextIO | None = None,
    line: str | None = None,
) -> None:
    """The tool's own warnings on one line; any other warning as Python prints it."""
    if issubclass(category, ModeswitchWarning):
        print(f"modeswitch: warning: {_one_line(str(message))}", file=sys.stderr)
    else:
        print(
            warnings.formatwarning(message, category, filename, lineno, line),
            end="",
            file=sys.stderr,
        )


def _one_line(text: str) -> str:
    """A message quoting another library's (torch's size mismatches span lines) on one line."""
    return " ".join(text.split())


def _describe(exc: OSError) -> str:
    reason = exc.strerror or str(exc)
    names = [str(name) for name in (exc.filename, exc.filename2) if name is not None]
    return f"{' -> '.join(names)}: {reason}" if names else reason


if __name__ == "__main__":
    sys.exit(main())
