"""Import recordings held as arrays in the aeon / sktime layout: one NPZ file with

- ``X``: (cases, channels, time) numbers, one recording per case;
- ``y``: (cases,) labels, strings or integers;
- optional ``lengths``: (cases,) the slots of each case that are recorded, the rest padding;
  without it the NaN slots at the end of a case are its padding (NaN padding of unequal
  lengths); a NaN inside a case is an error either way;
- optional ``channels``: (channels,) channel names (default ``c0``, ``c1``, ...).

Every case becomes an episode on a slot grid of ``slot_period_s`` seconds. Read without
unpickling: an object array (a list of unequal-length series saved as is) is refused with what
to do instead. See docs/data-format.md.
"""

from __future__ import annotations

import math
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modeswitch.atomic import load_npz
from modeswitch.data.format import FLOAT32_MAX, MIN_SLOTS, Dataset, Episode
from modeswitch.data.importer import check_classes
from modeswitch.errors import DataError

DEFAULT_SLOT_PERIOD_S = 0.01


@dataclass(frozen=True)
class ArrayImportConfig:
    slot_period_s: float = DEFAULT_SLOT_PERIOD_S  # seconds per time step of X
    classes: tuple[str, ...] | None = None  # None: every label found is a class

    def __post_init__(self) -> None:
        if not (np.isfinite(self.slot_period_s) and self.slot_period_s > 0):
            raise DataError(
                None,
                f"expected a positive number of seconds, got {self.slot_period_s}",
                field="slot_period_s",
            )
        check_classes(self.classes)


def import_arrays(path: str | Path, options: ArrayImportConfig | None = None) -> Dataset:
    """The data set of the cases in the NPZ file at ``path`` (layout in the module docstring)."""
    path, options = Path(path), options or ArrayImportConfig()
    arrays = _read(path)
    X = _cases(arrays, path)
    labels = _labels(arrays, path, len(X))
    lengths = _lengths(arrays, path, X)
    channels = _channel_names(arrays, path, X.shape[1])
    classes = (
        tuple(sorted(set(labels), key=_label_order)) if options.classes is None else options.classes
    )
    if unknown := sorted(set(labels) - set(classes)):
        raise DataError(path, f"unknown labels {unknown}; expected {list(classes)}", field="y")
    period = options.slot_period_s
    if not math.isfinite(period * (X.shape[2] - 1)):
        raise DataError(
            path,
            f"a slot period of {period} s makes the last of {X.shape[2]} timestamps overflow; "
            "expected a period in seconds that keeps them finite",
            field="slot_period_s",
        )
    episodes = [
        Episode(
            label=label,
            k=X[i, :, :n].copy(),
            t=np.arange(n) * period,
            slot_period_s=period,
            operator="imported",
            seed=i,
        )
        for i, (label, n) in enumerate(zip(labels, lengths, strict=True))
    ]
    return Dataset(episodes, channels, classes, {"source": str(path), "layout": "aeon arrays"})


def _label_order(label: str) -> tuple[int, int, str]:
    """Whole-number labels in numeric order (2 before 10), before any other, sorted as text;
    the text breaks ties ("01" and "1")."""
    whole = re.fullmatch(r"-?[0-9]+", label) is not None
    return (0, int(label), label) if whole else (1, 0, label)


def is_array_file(path: Path) -> bool:
    return path.is_file() and path.suffix.lower() == ".npz"


def _read(path: Path) -> dict[str, np.ndarray]:
    if not path.is_file():
        raise DataError(path, "no such file")
    try:
        return load_npz(path)
    except ValueError as exc:
        if "pickle" in str(exc).lower() or "object" in str(exc).lower():
            raise DataError(
                path,
                "holds object arrays, which are never unpickled; save unequal-length cases "
                "as one float array padded with NaN (or with a 'lengths' array)",
            ) from None
        raise DataError(path, f"not a readable NPZ file ({exc})") from None
    except (zipfile.BadZipFile, EOFError, OSError, KeyError) as exc:  # a damaged file
        raise DataError(path, f"not a readable NPZ file ({exc.__class__.__name__})") from None


def _cases(arrays: dict[str, np.ndarray], path: Path) -> np.ndarray:
    if "X" not in arrays and "format_version" in arrays:
        raise DataError(
            path,
            "is a modeswitch data set already (no import needed: pass it as --data); "
            "expected arrays X and y to import",
        )
    if "X" not in arrays:
        raise DataError(
            path,
            f"missing: expected (cases, channels, time) numbers; the file holds {sorted(arrays)}",
            field="X",
        )
    X = arrays["X"]
    if X.ndim == 2:  # (cases, time): one channel
        X = X[:, None, :]
    if X.ndim != 3 or X.dtype.kind not in "iuf":
        raise DataError(
            path,
            f"shape {X.shape} {X.dtype}, expected (cases, channels, time) real numbers",
            field="X",
        )
    if X.shape[0] == 0 or X.shape[1] == 0 or X.shape[2] < MIN_SLOTS:
        raise DataError(
            path,
            f"shape {X.shape}: expected at least one case, one channel and {MIN_SLOTS} time steps",
            field="X",
        )
    X = X.astype(np.float64)
    if np.isinf(X).any() or (np.abs(np.nan_to_num(X)) > FLOAT32_MAX).any():
        raise DataError(path, "holds infinite values or values beyond float32", field="X")
    return X


def _labels(arrays: dict[str, np.ndarray], path: Path, cases: int) -> list[str]:
    if "y" not in arrays:
        raise DataError(path, "missing: expected one label per case", field="y")
    y = arrays["y"]
    if y.shape != (cases,):
        raise DataError(
            path, f"shape {y.shape}, expected ({cases},): one label per case", field="y"
        )
    if y.dtype.kind == "f":
        exact = np.isfinite(y) & (y == np.round(y)) & (np.abs(y) <= 2.0**53)
        if not exact.all():
            raise DataError(path, "expected strings or whole numbers as labels", field="y")
        y = y.astype(np.int64)
    if y.dtype.kind not in "iuUS":
        raise DataError(path, f"dtype {y.dtype}, expected strings or integers", field="y")
    labels = [_text(v, path, "y").strip() for v in y.tolist()]  # as the CSV importer's
    if "" in labels:
        raise DataError(path, f"case {labels.index('')}: an empty label", field="y")
    return labels


def _text(value: object, path: Path, field: str) -> str:
    if not isinstance(value, bytes):
        return str(value)
    try:
        return value.decode()
    except UnicodeDecodeError:
        raise DataError(path, f"{value!r} is not UTF-8 text", field=field) from None


def _lengths(arrays: dict[str, np.ndarray], path: Path, X: np.ndarray) -> np.ndarray:
    cases, _, time = X.shape
    finite = ~np.isnan(X).any(axis=1)  # (cases, time)
    if "lengths" in arrays:
        given = arrays["lengths"]
        if given.shape != (cases,) or given.dtype.kind not in "iu":
            raise DataError(
                path,
                f"shape {given.shape} {given.dtype}, expected ({cases},) integers",
                field="lengths",
            )
        lengths = given.tolist()  # exact Python integers, whatever their dtype
    else:
        # NaN padding: a case ends at its last slot without a NaN (an all-NaN case has none)
        ends = np.where(finite.any(axis=1), time - np.argmax(finite[:, ::-1], axis=1), 0)
        lengths = ends.tolist()
    for i, n in enumerate(lengths):
        if not MIN_SLOTS <= n <= time:
            raise DataError(
                path,
                f"case {i}: {n} slots, expected {MIN_SLOTS} to {time}",
                field="lengths" if "lengths" in arrays else "X",
            )
        if not finite[i, :n].all():
            slot = int(np.argmin(finite[i, :n]))
            raise DataError(path, f"case {i}: NaN at slot {slot} of its {n}", field="X")
    return np.array(lengths, dtype=np.int64)


def _channel_names(arrays: dict[str, np.ndarray], path: Path, count: int) -> tuple[str, ...]:
    if "channels" not in arrays:
        return tuple(f"c{i}" for i in range(count))
    names = arrays["channels"]
    if names.shape != (count,) or names.dtype.kind not in "US":
        raise DataError(
            path, f"shape {names.shape} {names.dtype}, expected ({count},) names", field="channels"
        )
    out = tuple(_text(n, path, "channels").strip() for n in names.tolist())
    if len(set(out)) != count or "" in out:
        raise DataError(
            path, f"expected unique, non-empty names, got {list(out)}", field="channels"
        )
    return out
