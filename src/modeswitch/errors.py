"""The one exception type the command-line tool turns into a clear message and exit code 2."""

from __future__ import annotations

import functools
import sys
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

P = ParamSpec("P")
R = TypeVar("R")


class ModeswitchWarning(UserWarning):
    """Something the user should know that does not stop the run; the CLI prints it on one
    line as ``modeswitch: warning: ...``."""


class ModeswitchError(Exception):
    """A user-facing error: bad input, a bad file or a bad parameter.

    The message names the file, the field (row, column, key) and what was expected.
    """


class DataError(ModeswitchError):
    """A data set or recording that cannot be read or does not follow the format."""

    def __init__(
        self,
        path: str | Path | None,
        problem: str,
        *,
        row: int | None = None,
        column: str | None = None,
        field: str | None = None,
    ) -> None:
        where = []
        if path is not None:
            where.append(str(path))
        if row is not None:
            where.append(f"row {row}")
        if column is not None:
            where.append(f"column {column!r}")
        if field is not None:
            where.append(f"field {field!r}")
        self.path = path
        self.row = row
        self.column = column
        self.field = field
        super().__init__(f"{', '.join(where)}: {problem}" if where else problem)


class ConfigError(ModeswitchError, ValueError):
    """A setting out of its range: raised when a settings dataclass is built."""


class ModelFileError(ModeswitchError):
    """A model file that is missing, corrupt, truncated or does not match what is expected."""


def renamed(function: Callable[P, R], old_name: str) -> Callable[P, R]:
    """``function`` under its old name, warning (DeprecationWarning) that it was renamed."""

    @functools.wraps(function)
    def old(*args: P.args, **kwargs: P.kwargs) -> R:
        warnings.warn(
            f"{function.__module__}.{old_name} was renamed {function.__name__}; the old name "
            f"will be removed",
            DeprecationWarning,
            stacklevel=2,
        )
        return function(*args, **kwargs)

    old.__name__ = old.__qualname__ = old_name
    return old


def renamed_names(
    module: str, names: dict[str, str], objects: dict[str, Any] | None = None
) -> Callable[[str], Any]:
    """A module ``__getattr__`` (PEP 562) that serves each old name of ``names`` (old -> new)
    as the new object (or as ``objects[old]``, where the old name needs an adapter), warning
    (DeprecationWarning) that it was renamed."""

    def __getattr__(name: str) -> Any:
        if name not in names:
            raise AttributeError(f"module {module!r} has no attribute {name!r}")
        warnings.warn(
            f"{module}.{name} was renamed {names[name]}; the old name will be removed",
            DeprecationWarning,
            stacklevel=2,
        )
        if objects and name in objects:
            return objects[name]
        return getattr(sys.modules[module], names[name])

    return __getattr__
