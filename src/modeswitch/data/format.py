"""The modeswitch data set: a list of episodes stored in one compressed NPZ file.

See ``docs/data-format.md``. Per episode arrays are shaped (channels, time); the padded view is
(cases, channels, time) with a length per case, as in aeon and sktime.
"""

from __future__ import annotations

import json
import zipfile
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import load_npz, save_npz
from modeswitch.errors import DataError

FORMAT_VERSION = 1
MIN_SLOTS = 4

PANDA_CHANNELS: tuple[str, ...] = (
    *(f"q{i}" for i in range(1, 8)),
    *(f"v{i}" for i in range(1, 8)),
    *(f"a{i}" for i in range(1, 8)),
    "fx",
    "fy",
    "fz",
    "tqx",
    "tqy",
    "tqz",
)
PANDA_UNITS: dict[str, str] = {
    **{f"q{i}": "rad" for i in range(1, 8)},
    **{f"v{i}": "rad/s" for i in range(1, 8)},
    **{f"a{i}": "rad/s^2" for i in range(1, 8)},
    **{c: "N" for c in ("fx", "fy", "fz")},
    **{c: "N*m" for c in ("tqx", "tqy", "tqz")},
}


@dataclass(frozen=True)
class Episode:
    """One task trajectory: the operator's commands k_t slot by slot.

    k:        (channels, time) float array, the channels of k_t.
    t:        (time,) timestamps in seconds, strictly increasing.
    ee:       (3, time) end-effector (pen tip) path in metres, or None when not recorded.
    pen_down: (time,) bool, the operator's intended pen state, or None when not recorded.
    """

    label: str
    k: np.ndarray
    t: np.ndarray
    slot_period_s: float
    ee: np.ndarray | None = None
    pen_down: np.ndarray | None = None
    operator: str = "unknown"
    seed: int = -1

    @property
    def length(self) -> int:
        return int(self.k.shape[1])


def joint_rows(
    channels: Sequence[str], prefix: str = "q", count: int | None = None
) -> list[int] | None:
    """Rows of the numbered channels prefix1, prefix2, ... in ``channels``, in that order.

    Without ``count``: as many as run consecutively from prefix1 (None when prefix1 is
    missing). With ``count``: prefix1 .. prefix<count>, None unless all of them are there.
    """
    names = list(channels)
    if count is not None:
        wanted = [f"{prefix}{i}" for i in range(1, count + 1)]
        return [names.index(n) for n in wanted] if all(n in names for n in wanted) else None
    rows: list[int] = []
    while f"{prefix}{len(rows) + 1}" in names:
        rows.append(names.index(f"{prefix}{len(rows) + 1}"))
    return rows or None


@dataclass
class Dataset:
    """A list of episodes sharing channel names and a class list."""

    episodes: list[Episode]
    channels: tuple[str, ...]
    classes: tuple[str, ...]
    metadata: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.channels = tuple(self.channels)
        self.classes = tuple(self.classes)
        check_dataset(self)

    def __len__(self) -> int:
        return len(self.episodes)

    def __getitem__(self, index: int) -> Episode:
        return self.episodes[index]

    def __iter__(self) -> Iterator[Episode]:
        return iter(self.episodes)

    @property
    def n_channels(self) -> int:
        return len(self.channels)

    def channel_rows(self, names: Sequence[str], purpose: str = "this step") -> list[int]:
        """Row of each named channel in ``k``; a DataError lists the channels that are missing."""
        missing = [name for name in names if name not in self.channels]
        if missing:
            raise DataError(
                None,
                f"{purpose} needs the channels {missing}, which the data set does not have "
                f"(it has {list(self.channels)})",
                field="channels",
            )
        return [self.channels.index(name) for name in names]

    def joint_rows(self, prefix: str = "q", count: int | None = None) -> list[int] | None:
        """Rows of the numbered channels prefix1, prefix2, ... (module function ``joint_rows``)."""
        return joint_rows(self.channels, prefix, count)

    @property
    def labels(self) -> np.ndarray:
        """Class index per episode (index into ``classes``)."""
        index = {name: i for i, name in enumerate(self.classes)}
        return np.array([index[e.label] for e in self.episodes], dtype=np.int64)

    @property
    def lengths(self) -> np.ndarray:
        return np.array([e.length for e in self.episodes], dtype=np.int64)

    @property
    def has_ee(self) -> bool:
        return bool(self.episodes) and self.episodes[0].ee is not None

    def padded(self, dtype: Any = np.float32) -> tuple[np.ndarray, np.ndarray]:
        """(cases, channels, max_time) array zero-padded at the end, and the lengths."""
        lengths = self.lengths
        out = np.zeros((len(self), self.n_channels, int(lengths.max())), dtype=dtype)
        for i, episode in enumerate(self.episodes):
            out[i, :, : episode.length] = episode.k
        return out, lengths

    def subset(self, indices: Sequence[int] | np.ndarray) -> Dataset:
        return Dataset(
            [self.episodes[int(i)] for i in indices],
            self.channels,
            self.classes,
            dict(self.metadata),
        )

    def save(self, path: str | Path) -> None:
        save_dataset(self, path)


def check_dataset(dataset: Dataset, path: str | Path | None = None) -> None:
    """Raise DataError unless every episode is consistent with the channel and class lists."""
    if not dataset.episodes:
        raise DataError(path, "the data set has no episodes")
    if len(set(dataset.channels)) != len(dataset.channels):
        raise DataError(path, "channel names must be unique", field="channels")
    if len(set(dataset.classes)) != len(dataset.classes) or "" in dataset.classes:
        raise DataError(
            path,
            f"class names must be unique and non-empty, got {list(dataset.classes)}",
            field="classes",
        )
    has_ee = dataset.episodes[0].ee is not None
    has_pen = dataset.episodes[0].pen_down is not None
    for i, e in enumerate(dataset.episodes):
        where = f"episode {i}"
        if e.label not in dataset.classes:
            raise DataError(
                path,
                f"{where}: label {e.label!r} is not one of {list(dataset.classes)}",
                field="labels",
            )
        if e.k.ndim != 2 or e.k.shape[0] != dataset.n_channels:
            raise DataError(
                path,
                f"{where}: k has shape {e.k.shape}, expected ({dataset.n_channels}, time)",
                field="k",
            )
        if e.length < MIN_SLOTS:
            raise DataError(
                path, f"{where}: {e.length} slots, expected at least {MIN_SLOTS}", field="lengths"
            )
        if not np.all(np.isfinite(e.k)):
            raise DataError(path, f"{where}: k holds NaN or infinite values", field="k")
        if np.any(np.abs(e.k) > FLOAT32_MAX):
            raise DataError(
                path,
                f"{where}: k holds values beyond the float32 range the models compute in",
                field="k",
            )
        if e.t.shape != (e.length,):
            raise DataError(
                path, f"{where}: t has shape {e.t.shape}, expected ({e.length},)", field="t"
            )
        if not np.all(np.isfinite(e.t)) or np.any(np.diff(e.t) <= 0):
            raise DataError(
                path, f"{where}: timestamps must be finite and strictly increasing", field="t"
            )
        if not (np.isfinite(e.slot_period_s) and e.slot_period_s > 0):
            raise DataError(
                path,
                f"{where}: slot period {e.slot_period_s} must be positive",
                field="slot_period_s",
            )
        if (e.ee is not None) != has_ee or (e.pen_down is not None) != has_pen:
            raise DataError(
                path, f"{where}: every episode must have ee/pen_down or none", field="ee"
            )
        if e.ee is not None and (e.ee.shape != (3, e.length) or not np.all(np.isfinite(e.ee))):
            raise DataError(
                path, f"{where}: ee must be finite with shape (3, {e.length})", field="ee"
            )
        if e.pen_down is not None and e.pen_down.shape != (e.length,):
            raise DataError(
                path, f"{where}: pen_down must have shape ({e.length},)", field="pen_down"
            )


def save_dataset(dataset: Dataset, path: str | Path) -> None:
    """Write the data set as one compressed NPZ, atomically (see docs/data-format.md)."""
    check_dataset(dataset)
    eps = dataset.episodes
    lengths = dataset.lengths
    metadata = {**dataset.metadata, "format_version": FORMAT_VERSION}
    arrays: dict[str, np.ndarray] = {
        "format_version": np.array(FORMAT_VERSION, dtype=np.int64),
        "metadata_json": np.array(json.dumps(metadata, sort_keys=True)),
        "channels": np.array(dataset.channels, dtype=str),
        "classes": np.array(dataset.classes, dtype=str),
        "labels": dataset.labels,
        "lengths": lengths,
        "slot_period_s": np.array([e.slot_period_s for e in eps], dtype=np.float64),
        "operators": np.array([e.operator for e in eps], dtype=str),
        "seeds": np.array([e.seed for e in eps], dtype=np.int64),
        "k": np.concatenate([e.k for e in eps], axis=1).astype(np.float32),
        "t": np.concatenate([e.t for e in eps]).astype(np.float64),
    }
    if dataset.has_ee:
        arrays["ee"] = np.concatenate([e.ee for e in eps], axis=1).astype(np.float32)  # type: ignore[misc]
    if eps[0].pen_down is not None:
        arrays["pen_down"] = np.concatenate([e.pen_down for e in eps]).astype(np.uint8)  # type: ignore[misc]
    save_npz(path, **arrays)


_REQUIRED = (
    "format_version",
    "metadata_json",
    "channels",
    "classes",
    "labels",
    "lengths",
    "slot_period_s",
    "operators",
    "seeds",
    "k",
    "t",
)


def load_dataset(path: str | Path) -> Dataset:
    """Read a data set written by ``save_dataset``; never unpickles.

    Raises DataError naming the file and the field for anything truncated, foreign or invalid.
    """
    path = Path(path)
    if path.is_dir():
        raise DataError(
            path,
            "is a folder; expected a data set file (.npz); a folder of recordings becomes one "
            "with 'modeswitch dataset import'",
        )
    if not path.is_file():
        raise DataError(path, "no such data set file")
    try:
        arrays = load_npz(path)
    except (zipfile.BadZipFile, EOFError, OSError, ValueError, KeyError) as exc:
        raise DataError(
            path,
            f"not a readable modeswitch data set (truncated or foreign file: {exc}); "
            "'modeswitch dataset build' and 'dataset import' write one (docs/data-format.md)",
        ) from None
    for key in _REQUIRED:
        if key not in arrays:
            raise DataError(
                path,
                "missing; this is not a modeswitch data set (docs/data-format.md); "
                "'modeswitch dataset import' turns recordings into one",
                field=key,
            )
    check_fields(arrays, _KINDS, path)
    version = int(arrays["format_version"])
    if version > FORMAT_VERSION:
        raise DataError(
            path,
            f"format version {version} is newer than this modeswitch reads "
            f"({FORMAT_VERSION}); upgrade modeswitch",
            field="format_version",
        )
    if version < 1:
        raise DataError(path, f"format version {version} is not valid", field="format_version")
    try:
        metadata = json.loads(str(arrays["metadata_json"]))
    except json.JSONDecodeError as exc:
        raise DataError(path, f"not valid JSON ({exc})", field="metadata_json") from None
    if not isinstance(metadata, dict):
        raise DataError(
            path, f"expected a JSON object, got {type(metadata).__name__}", field="metadata_json"
        )
    return _episodes_from_arrays(arrays, metadata, path)


FLOAT32_MAX = float(np.finfo(np.float32).max)

# Field -> (numpy dtype kinds accepted, number of dimensions); "U" is text, "iu" integers.
_KINDS = {
    "format_version": ("iu", 0),
    "metadata_json": ("U", 0),
    "channels": ("U", 1),
    "classes": ("U", 1),
    "labels": ("iu", 1),
    "lengths": ("iu", 1),
    "slot_period_s": ("fiu", 1),
    "operators": ("U", 1),
    "seeds": ("iu", 1),
    "k": ("fiu", 2),
    "t": ("fiu", 1),
    "ee": ("fiu", 2),
    "pen_down": ("biu", 1),
}
_KIND_NAMES = {"iu": "integers", "U": "text", "fiu": "numbers", "biu": "booleans"}


def check_fields(
    arrays: dict[str, np.ndarray], kinds: dict[str, tuple[str, int]], path: str | Path
) -> None:
    """Each stored field has the element type and number of dimensions the format defines.

    ``kinds`` maps a field to (dtype kinds accepted, e.g. "iu" for integers, and ndim)."""
    for key, (accepted, ndim) in kinds.items():
        if key not in arrays:
            continue
        value = arrays[key]
        if value.dtype.kind not in accepted:
            raise DataError(
                path,
                f"holds {value.dtype} values, expected {_KIND_NAMES.get(accepted, accepted)}",
                field=key,
            )
        if value.ndim != ndim:
            shape = "a single value" if ndim == 0 else f"a {ndim}-d array"
            raise DataError(path, f"has shape {value.shape}, expected {shape}", field=key)


def _episodes_from_arrays(
    arrays: dict[str, np.ndarray], metadata: dict[str, Any], path: Path
) -> Dataset:
    lengths = arrays["lengths"].astype(np.int64)
    n = lengths.shape[0]
    total = int(lengths.sum())
    channels = tuple(str(c) for c in arrays["channels"])
    classes = tuple(str(c) for c in arrays["classes"])
    labels = arrays["labels"]
    expected = {
        "labels": (n,),
        "slot_period_s": (n,),
        "operators": (n,),
        "seeds": (n,),
        "k": (len(channels), total),
        "t": (total,),
    }
    if "ee" in arrays:
        expected["ee"] = (3, total)
    if "pen_down" in arrays:
        expected["pen_down"] = (total,)
    for key, shape in expected.items():
        if arrays[key].shape != shape:
            raise DataError(path, f"shape {arrays[key].shape}, expected {shape}", field=key)
    if np.any(lengths < 1):
        raise DataError(path, "every episode needs at least one slot", field="lengths")
    if np.any((labels < 0) | (labels >= len(classes))):
        raise DataError(path, f"labels must index the {len(classes)} classes", field="labels")
    offsets = np.concatenate([[0], np.cumsum(lengths)])
    episodes = []
    for i in range(n):
        sl = slice(int(offsets[i]), int(offsets[i + 1]))
        episodes.append(
            Episode(
                label=classes[int(labels[i])],
                k=arrays["k"][:, sl].astype(np.float64),
                t=arrays["t"][sl].astype(np.float64),
                slot_period_s=float(arrays["slot_period_s"][i]),
                ee=arrays["ee"][:, sl].astype(np.float64) if "ee" in arrays else None,
                pen_down=arrays["pen_down"][sl].astype(bool) if "pen_down" in arrays else None,
                operator=str(arrays["operators"][i]),
                seed=int(arrays["seeds"][i]),
            )
        )
    dataset = Dataset.__new__(Dataset)
    dataset.episodes, dataset.channels, dataset.classes, dataset.metadata = (
        episodes,
        channels,
        classes,
        metadata,
    )
    check_dataset(dataset, path)
    return dataset
