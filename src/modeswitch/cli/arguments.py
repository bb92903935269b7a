"""Argument types for the command line: a bad value is argparse's one-line error (exit 2)."""

from __future__ import annotations

import argparse
import math
import os
import tempfile
from collections.abc import Callable
from pathlib import Path

from modeswitch.errors import ModeswitchError


def seed(text: str) -> int:
    """A random seed: an integer >= 0 (numpy refuses negative seeds)."""
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def positive_int(text: str) -> int:
    value = _integer(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {text!r}")
    return value


def nonnegative_int(text: str) -> int:
    value = _integer(text)
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text!r}")
    return value


def bounded_int(low: int, high: int, what: str) -> Callable[[str], int]:
    """An integer type in [low, high]; ``what`` says why the bound is there."""

    def parse(text: str) -> int:
        value = _integer(text)
        if not low <= value <= high:
            raise argparse.ArgumentTypeError(
                f"must be an integer in [{low}, {high}] ({what}), got {text!r}"
            )
        return value

    return parse


slots = bounded_int(0, 100_000, "at most 1000 s of 10 ms slots")
environments = bounded_int(1, 65_536, "parallel environments")
workers = bounded_int(1, 256, "worker processes")


MAX_TRAINING_STEPS = 10**9  # about four days of DQN training on two cores


def training_steps(text: str) -> int:
    """Environment steps for a learner: at least 1, at most MAX_TRAINING_STEPS."""
    value = positive_int(text)
    if value > MAX_TRAINING_STEPS:
        raise argparse.ArgumentTypeError(
            f"{text!r} steps is more than {MAX_TRAINING_STEPS:.0e} "
            f"(days of training); pass a smaller number"
        )
    return value


def open_fraction(text: str) -> float:
    """A fraction strictly between 0 and 1."""
    value = _number(text)
    if not 0.0 < value < 1.0:
        raise argparse.ArgumentTypeError(f"must lie strictly between 0 and 1, got {text!r}")
    return value


def observed_percent(text: str) -> float:
    """A share of the task observed, in percent: more than 0, less than 100."""
    value = _number(text)
    if not 0.0 < value < 100.0:
        raise argparse.ArgumentTypeError(f"must lie strictly between 0 and 100, got {text!r}")
    return value


def finite_float(text: str) -> float:
    return _number(text)


def integer(text: str) -> int:
    return _integer(text)


def positive_float(text: str) -> float:
    value = _number(text)
    if not value > 0:
        raise argparse.ArgumentTypeError(f"must be a number > 0, got {text!r}")
    return value


def probability(text: str) -> float:
    value = _number(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be a probability in [0, 1], got {text!r}")
    return value


def _integer(text: str) -> int:
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None


def _number(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def input_file(text: str) -> Path:
    """A file the command reads: it must exist and be a file."""
    path = Path(text)
    if not path.is_file():
        what = "is a folder" if path.is_dir() else "does not exist"
        raise argparse.ArgumentTypeError(f"{text!r} {what}; expected a file")
    return path


class OutputFile(type(Path())):  # type: ignore[misc]
    """The path an output-file argument names, marked so that ``outputs_apart`` finds it."""


class OutputFolder(type(Path())):  # type: ignore[misc]
    """The path an output-folder argument names: ``outputs_apart`` does not take it for a
    folder the command reads."""


def output_file(text: str) -> Path:
    """A file the command will write: not a folder, inside a folder it may create and write in.

    Checked when the arguments are read, so that a bad target fails before any work is done.
    """
    path = OutputFile(text)
    if path.is_dir() or text.endswith(("/", "\\")):
        raise argparse.ArgumentTypeError(f"{text!r} is a folder; expected a file name")
    _check_writable_parent(path, text)
    return path


def output_file_of(*suffixes: str) -> Callable[[str], Path]:
    """An ``output_file`` whose name ends in one of ``suffixes`` (case-insensitive): the file's
    format is fixed, and a name that says otherwise (``m.pt`` for a safetensors model, ``f.pdf``
    for a PNG) would mislead whoever opens it."""

    def parse(text: str) -> Path:
        path = output_file(text)
        name = path.name.lower()
        if not any(name.endswith(s) and len(name) > len(s) for s in suffixes):
            expected = " or ".join(repr(s) for s in suffixes)
            raise argparse.ArgumentTypeError(
                f"{text!r}: expected a file name ending in {expected} (the format it is written in)"
            )
        return path

    parse.__name__ = output_file.__name__  # argparse names the type in its messages
    return parse


def outputs_apart(args: argparse.Namespace, positional: dict[str, str] | None = None) -> None:
    """No file the command writes is a file it reads, or a file another of its outputs names:
    writing it would replace the input (or the other output) under the user's feet. Compared
    are the arguments parsed as paths (``type=Path``, ``input_file``, the output types), by the
    directory entry a write replaces: an output that is a symbolic or hard link to an input
    replaces the link, not the input, and passes. ``positional``: the metavar of each
    destination given without an option. An output that would replace a file of a model or
    agent folder, or a recording (``_READ_IN_FOLDERS``, ``_RECORDINGS``), inside a folder the
    command reads is refused too."""
    paths = [
        (name, value)
        for name, given in vars(args).items()
        for value in (given if isinstance(given, list) else [given])
        if isinstance(value, Path)
    ]
    for name, value in paths:
        if "\0" in str(value):  # the operating system takes no such name
            raise ModeswitchError(f"{_named(name, positional)} {str(value)!r} holds a NUL byte")
    for out_name, out in paths:
        if not isinstance(out, OutputFile):
            continue
        for name, value in paths:
            if name != out_name and (clash := _clash(out, value, _named(name, positional))):
                raise ModeswitchError(f"{_option(out_name)} {str(out)!r} {clash}")


def _clash(out: Path, value: Path, given: str) -> str | None:
    """How writing the output file ``out`` would harm ``value``, another path the command
    takes (``given``: as its option or metavar), or None where it would not."""
    if isinstance(value, OutputFolder):
        if Path(written_entry(value)).is_relative_to(written_entry(out)):
            return (
                f"is the folder {given} names or a folder above it (an output of the same "
                "command); expected another file name"
            )
        return None
    if _replaces_a_file_inside(out, value):
        return (
            f"is a file inside the folder {given} names ({str(value)!r}, an input of the same "
            "command); expected a file outside that folder"
        )
    # an input through a link: what the write replaces is the file the link names
    if written_entry(out) not in (written_entry(value), os.path.realpath(value)):
        return None
    if not isinstance(value, OutputFile) and not os.path.lexists(value):
        return None
    what = "an output" if isinstance(value, OutputFile) else "an input"
    return f"is the file {given} names ({what} of the same command); expected another file name"


def _named(dest: str, positional: dict[str, str] | None) -> str:
    """How the user gave the argument of ``dest``: its metavar, or its option."""
    return (positional or {}).get(dest) or _option(dest)


# what the folders a command reads hold: the files of model and agent folders (trajectory/io.py,
# switching/agent_files.py, cli/agent.py) and recordings; results, pictures and new files pass
_READ_IN_FOLDERS = frozenset(
    {"model.json", "weights.safetensors", "agent.json", "q_network.safetensors", "beliefs.npz"}
    | {"training_log.json", "metadata.yaml", "latest.json", "state.json"}
)
_RECORDINGS = (".csv", ".db3", ".mcap", ".bag")


def _replaces_a_file_inside(out: Path, value: Path) -> bool:
    """Whether writing ``out`` replaces an existing model-folder file or recording under
    ``value``, a folder the command reads."""
    if isinstance(value, OutputFile) or not value.is_dir():
        return False
    if not os.path.lexists(out) or os.path.isdir(out):
        return False
    if out.name not in _READ_IN_FOLDERS and out.suffix.lower() not in _RECORDINGS:
        return False
    return Path(written_entry(out)).is_relative_to(os.path.realpath(value))


def written_entry(path: Path) -> str:
    """The directory entry a write to ``path`` replaces (its folder resolved, not the name)."""
    return os.path.join(os.path.realpath(path.parent), path.name)


def _option(dest: str) -> str:
    return f"--{dest.replace('_', '-')}"


def output_dir(text: str) -> Path:
    """A folder the command will create or write into."""
    path = OutputFolder(text)
    if path.exists() and not path.is_dir():
        raise argparse.ArgumentTypeError(f"{text!r} is a file; expected a folder")
    if path.is_dir():
        _check_writable(path, text)
    else:
        _check_writable_parent(path, text)
    return path


def checked(kind: Callable[[str], Path], path: Path) -> Path:
    """Apply an output check to a default path, as argparse applies it to a given one."""
    try:
        return kind(str(path))
    except argparse.ArgumentTypeError as exc:
        raise ModeswitchError(str(exc)) from None


def _check_writable_parent(path: Path, text: str) -> None:
    """The nearest existing ancestor of ``path`` is a folder this process can write in, no
    component is a broken symbolic link, and the file name fits the file system."""
    ancestor = path.absolute().parent
    while not os.path.lexists(ancestor):
        ancestor = ancestor.parent
    if ancestor.is_symlink() and not ancestor.exists():
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: {str(ancestor)!r} is a broken symbolic link"
        )
    if not ancestor.is_dir():
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: {str(ancestor)!r} is a file, not a folder"
        )
    _check_writable(ancestor, text)
    try:
        name_max = os.pathconf(ancestor, "PC_NAME_MAX")
    except (OSError, ValueError):
        name_max = 255
    # the temporary file beside the target adds a dot, 8 random characters and ".tmp.npz"
    if len(path.name.encode()) + TEMPORARY_NAME_EXTRA > name_max:
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: the file name is longer than the "
            f"{name_max - TEMPORARY_NAME_EXTRA} bytes this file system allows"
        )


TEMPORARY_NAME_EXTRA = 24


def _check_writable(folder: Path, text: str) -> None:
    """Writable by permissions, and in fact: root passes every permission check, so a probe
    file is made and removed (it fails on read-only or virtual file systems such as /proc)."""
    if not os.access(folder, os.W_OK | os.X_OK):
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: the folder {str(folder)!r} is not writable"
        )
    try:
        with tempfile.TemporaryFile(dir=folder, prefix=".modeswitch-probe-"):
            pass
    except OSError as exc:
        raise argparse.ArgumentTypeError(
            f"cannot write {text!r}: cannot create a file in {str(folder)!r} ({exc.strerror})"
        ) from None


def add_quiet(parser: argparse.ArgumentParser | argparse._ArgumentGroup, *old: str) -> None:
    """The one progress flag of every command that shows progress: ``--quiet`` (``old``:
    earlier names that still work)."""
    parser.add_argument("--quiet", *old, dest="quiet", action="store_true", help="no progress bars")
