"""Import a user's own recordings: a folder of CSV files, one trajectory per file.

Each file has a header row, a time column, any number of numeric channel columns (the same in
every file), and the label either as a ``label`` column or as the name of the sub-folder the file
sits in. Optional columns ``ee_x, ee_y, ee_z`` give an end-effector path and ``pen_down`` (0/1)
a contact intent; they are kept apart from the channels. See docs/data-format.md.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modeswitch.data.format import FLOAT32_MAX, MIN_SLOTS, Dataset, Episode
from modeswitch.errors import DataError, renamed_names

TIME_COLUMNS = ("time", "t", "timestamp", "time_s")
LABEL_COLUMN = "label"
EE_COLUMNS = ("ee_x", "ee_y", "ee_z")
PEN_COLUMN = "pen_down"


@dataclass(frozen=True)
class ImportConfig:
    time_column: str | None = None  # None: the first of TIME_COLUMNS present
    # None: a "label" column where a file has one, else the file's sub-folder; a column named
    # here must be in every file
    label_column: str | None = None
    classes: tuple[str, ...] | None = None  # None: every label found is a class

    def __post_init__(self) -> None:
        check_classes(self.classes)
        for name in ("time_column", "label_column"):
            if getattr(self, name) is not None and not getattr(self, name).strip():
                raise DataError(None, "expected a column name, got an empty one", field=name)


def check_classes(classes: Sequence[str] | None) -> None:
    """The allowed labels given by the user (None: any) are unique and non-empty."""
    if classes is not None and (len(set(classes)) != len(classes) or not all(classes)):
        raise DataError(
            None,
            f"the class names must be unique and non-empty, got {list(classes)}",
            field="classes",
        )


@dataclass(frozen=True)
class _Table:
    path: Path
    header: list[str]
    rows: list[list[str]]
    first_line: int


def read_table(path: Path) -> _Table:
    try:
        # utf-8-sig: spreadsheet programs put a byte-order mark before the first header
        with open(path, newline="", encoding="utf-8-sig") as handle:
            reader = csv.reader(handle)
            lines = [row for row in reader]
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DataError(path, f"cannot be read as CSV ({exc})") from None
    lines = [row for row in lines if any(cell.strip() for cell in row)]
    if not lines:
        raise DataError(path, "the file is empty; expected a header row and data rows")
    header = [cell.strip() for cell in lines[0]]
    if len(set(header)) != len(header):
        raise DataError(path, f"duplicate column names in the header {header}", row=1)
    return _Table(path, header, lines[1:], first_line=2)


def _time_column(table: _Table, options: ImportConfig) -> str:
    if options.time_column is not None:
        if options.time_column not in table.header:
            raise DataError(
                table.path,
                f"no time column {options.time_column!r}; the columns are {table.header}",
                column=options.time_column,
            )
        return options.time_column
    for name in TIME_COLUMNS:
        if name in table.header:
            return name
    raise DataError(
        table.path,
        f"no time column: expected one named {' or '.join(TIME_COLUMNS)}"
        f", the columns are {table.header}",
    )


def parse_number(table: _Table, text: str, row: int, column: str, hint: str = "") -> float:
    try:
        value = float(text)
    except ValueError:
        raise DataError(
            table.path, f"{text!r} is not a number{hint}", row=row, column=column
        ) from None
    if not math.isfinite(value):
        raise DataError(
            table.path,
            f"{text!r} is not finite; NaN and infinite values are not allowed",
            row=row,
            column=column,
        )
    if abs(value) > FLOAT32_MAX:
        raise DataError(
            table.path,
            f"{text!r} is outside the range the data set stores "
            f"(float32, |x| <= {FLOAT32_MAX:.3g})",
            row=row,
            column=column,
        )
    return value


def _numeric_block(table: _Table, columns: Sequence[str], channels: bool = False) -> np.ndarray:
    index = [table.header.index(c) for c in columns]
    out = np.empty((len(table.rows), len(columns)))
    for r, cells in enumerate(table.rows):
        line = table.first_line + r
        if len(cells) != len(table.header):
            raise DataError(
                table.path,
                f"{len(cells)} cells, expected {len(table.header)} as in the header",
                row=line,
            )
        for c, (col, name) in enumerate(zip(index, columns, strict=True)):
            # every column but the reserved ones is a channel: a column of labels under another
            # name than the label column's lands here
            hint = f" (a column of labels is named with --label-column {name})" if channels else ""
            out[r, c] = parse_number(table, cells[col].strip(), line, name, hint)
    return out


def label_column(options: ImportConfig) -> str:
    return options.label_column or LABEL_COLUMN


def _label(table: _Table, root: Path, options: ImportConfig) -> str:
    name = label_column(options)
    if options.label_column is not None and name not in table.header:
        raise DataError(
            table.path,
            f"no column {name!r}, given as the label column; its columns are {table.header}",
            column=name,
        )
    if name in table.header:
        col = table.header.index(name)
        values = {cells[col].strip() for cells in table.rows if len(cells) > col}
        if len(values) != 1 or "" in values:
            raise DataError(
                table.path,
                f"expected one non-empty label in every row, found {sorted(values)}",
                column=name,
            )
        label = values.pop()
    else:
        relative = table.path.relative_to(root)
        if len(relative.parts) < 2:
            raise DataError(
                table.path,
                f"missing label: add a {name!r} column "
                "or put the file in a sub-folder named after its label",
            )
        label = relative.parts[0]
    if options.classes is not None and label not in options.classes:
        raise DataError(
            table.path,
            f"unknown label {label!r}; expected one of {list(options.classes)}",
            column=name,
        )
    return label


def _episode(table: _Table, root: Path, options: ImportConfig, channels: list[str]) -> Episode:
    time_name = _time_column(table, options)
    if len(table.rows) < MIN_SLOTS:
        raise DataError(table.path, f"{len(table.rows)} slots, expected at least {MIN_SLOTS}")
    t = _numeric_block(table, [time_name])[:, 0]
    steps = np.diff(t)
    if np.any(steps <= 0):
        bad = int(np.argmax(steps <= 0))
        raise DataError(
            table.path,
            f"timestamps must increase: {t[bad + 1]} follows {t[bad]}",
            row=table.first_line + bad + 1,
            column=time_name,
        )
    extra = [c for c in EE_COLUMNS if c in table.header]
    if extra and len(extra) != len(EE_COLUMNS):
        raise DataError(
            table.path, f"an end-effector path needs all of {list(EE_COLUMNS)}, found {extra}"
        )
    k = _numeric_block(table, channels, channels=True).T
    ee = _numeric_block(table, list(EE_COLUMNS)).T if extra else None
    pen = _numeric_block(table, [PEN_COLUMN])[:, 0] > 0.5 if PEN_COLUMN in table.header else None
    return Episode(
        label=_label(table, root, options),
        k=k,
        t=t - t[0],
        slot_period_s=float(np.median(steps)),
        ee=ee,
        pen_down=pen,
        operator=table.path.stem,
        seed=-1,
    )


def _channel_columns(table: _Table, time_name: str, options: ImportConfig) -> list[str]:
    reserved = {time_name, label_column(options), *EE_COLUMNS, PEN_COLUMN}
    channels = [c for c in table.header if c not in reserved]
    if not channels:
        found = sorted(reserved & set(table.header))
        raise DataError(table.path, f"no channel columns besides {found}")
    return channels


def import_csv_folder(folder: str | Path, options: ImportConfig | None = None) -> Dataset:
    """Read every ``*.csv`` under ``folder`` (recursively, in sorted order) into a Dataset."""
    options = options or ImportConfig()
    root = Path(folder)
    if not root.is_dir():
        raise DataError(root, "not a folder; expected a folder of CSV files")
    files = sorted(p for p in root.rglob("*.csv") if p.is_file())
    if not files:
        raise DataError(root, "the folder holds no .csv files")
    first = read_table(files[0])
    time_name = _time_column(first, options)
    channels = _channel_columns(first, time_name, options)
    episodes = []
    for path in files:
        table = first if path == files[0] else read_table(path)
        if table.header != first.header:
            raise DataError(
                path,
                f"columns {table.header} differ from {first.header} in "
                f"{files[0].name}; every file needs the same columns",
                row=1,
            )
        episodes.append(_episode(table, root, options, channels))
    classes = options.classes or tuple(sorted({e.label for e in episodes}))
    metadata = {
        "task_set": "import",
        "source": str(root.resolve()),
        "seed": None,
        "episodes": len(episodes),
        "files": [str(p.relative_to(root)) for p in files],
    }
    return Dataset(episodes, tuple(channels), classes, metadata)


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"ImportOptions": "ImportConfig"})
