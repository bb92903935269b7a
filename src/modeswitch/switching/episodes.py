"""The episode table: what the mode-switching environment needs from the upstream models.

Per episode: the recogniser's belief trajectory L (T_i, K) (one row per slot, the probabilities
after observing slots 0..t), the true label index and, optionally, whether an autonomous
completion started at observation fraction x succeeds (bool over a grid of fractions, measured by
the trajectory issue's closed-loop executor). Stored flat so that an environment step is an array
lookup; built from plain numpy arrays, so the environment never touches a torch model.
"""

from __future__ import annotations

import zipfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modeswitch.atomic import load_npz, save_npz
from modeswitch.data.format import check_fields
from modeswitch.errors import DataError

TABLE_FORMAT_VERSION = 1
MIN_EPISODE_SLOTS = 2


@dataclass(frozen=True)
class EpisodeTable:
    """Belief trajectories of many episodes, concatenated along time.

    beliefs:        (sum T_i, K) float32, each row a probability vector.
    offsets:        (n + 1,) int64, episode i is rows offsets[i]:offsets[i+1].
    labels:         (n,) int64 true class index per episode.
    classes:        class names, K of them.
    completion_grid: (G,) increasing observation fractions in (0, 1], or None.
    completion_ok:  (n, G) bool, True when an autonomous completion from that fraction succeeded.
    """

    beliefs: np.ndarray
    offsets: np.ndarray
    labels: np.ndarray
    classes: tuple[str, ...]
    completion_grid: np.ndarray | None = None
    completion_ok: np.ndarray | None = None

    def __post_init__(self) -> None:
        _check_table(self)

    @classmethod
    def from_trajectories(
        cls,
        beliefs: Sequence[np.ndarray],
        labels: Sequence[int] | np.ndarray,
        classes: Sequence[str] | None = None,
        completion_grid: np.ndarray | None = None,
        completion_ok: np.ndarray | None = None,
    ) -> EpisodeTable:
        """Build from a list of (T_i, K) belief arrays, one per episode, and the labels."""
        if len(beliefs) == 0:
            raise DataError(None, "no episodes given", field="beliefs")
        arrays = [np.asarray(b, dtype=np.float32) for b in beliefs]
        for i, b in enumerate(arrays):
            if b.ndim != 2 or b.shape[1] != arrays[0].shape[1]:
                raise DataError(
                    None,
                    f"episode {i}: beliefs shape {b.shape}, expected (T, {arrays[0].shape[1]})",
                    field="beliefs",
                )
        k = arrays[0].shape[1]
        lengths = np.array([b.shape[0] for b in arrays], dtype=np.int64)
        offsets = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        names = tuple(classes) if classes is not None else tuple(str(c) for c in range(k))
        return cls(
            np.concatenate(arrays, axis=0),
            offsets,
            np.asarray(labels, dtype=np.int64),
            names,
            completion_grid,
            completion_ok,
        )

    @property
    def n_episodes(self) -> int:
        return int(self.labels.shape[0])

    @property
    def n_classes(self) -> int:
        return int(self.beliefs.shape[1])

    @property
    def lengths(self) -> np.ndarray:
        return np.diff(self.offsets)

    @property
    def mean_length(self) -> float:
        return float(self.lengths.mean())

    def episode_beliefs(self, index: int) -> np.ndarray:
        return self.beliefs[self.offsets[index] : self.offsets[index + 1]]

    def subset(self, indices: Sequence[int] | np.ndarray) -> EpisodeTable:
        idx = np.asarray(indices, dtype=np.int64)
        ok = None if self.completion_ok is None else self.completion_ok[idx]
        return EpisodeTable.from_trajectories(
            [self.episode_beliefs(int(i)) for i in idx],
            self.labels[idx],
            self.classes,
            self.completion_grid,
            ok,
        )

    def split(self, test_fraction: float = 0.2, seed: int = 0) -> tuple[EpisodeTable, EpisodeTable]:
        """Stratified train/test split by episode, reproducible from the seed."""
        train_idx, test_idx = split_indices(self.labels, test_fraction, seed)
        return self.subset(train_idx), self.subset(test_idx)

    def save(self, path: str | Path) -> None:
        arrays: dict[str, np.ndarray] = {
            "format_version": np.array(TABLE_FORMAT_VERSION, dtype=np.int64),
            "beliefs": self.beliefs,
            "offsets": self.offsets,
            "labels": self.labels,
            "classes": np.array(self.classes, dtype=str),
        }
        if self.completion_ok is not None and self.completion_grid is not None:
            arrays["completion_grid"] = self.completion_grid
            arrays["completion_ok"] = self.completion_ok
        save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> EpisodeTable:
        path = Path(path)
        if not path.is_file():
            raise DataError(path, "no such belief table file")
        try:
            arrays = load_npz(path)
        except (zipfile.BadZipFile, EOFError, OSError, ValueError) as exc:
            raise DataError(
                path, f"not a readable belief table ({exc.__class__.__name__}: {exc})"
            ) from None
        for key in ("format_version", "beliefs", "offsets", "labels", "classes"):
            if key not in arrays:
                raise DataError(
                    path, "missing; expected a belief table written by EpisodeTable.save", field=key
                )
        check_fields(arrays, _TABLE_FIELDS, path)
        if int(arrays["format_version"]) > TABLE_FORMAT_VERSION:
            raise DataError(
                path,
                f"format version {int(arrays['format_version'])} is newer than "
                f"{TABLE_FORMAT_VERSION}",
                field="format_version",
            )
        try:
            return cls(
                arrays["beliefs"].astype(np.float32),
                arrays["offsets"].astype(np.int64),
                arrays["labels"].astype(np.int64),
                tuple(str(c) for c in arrays["classes"]),
                arrays.get("completion_grid"),
                arrays.get("completion_ok"),
            )
        except DataError as exc:
            raise DataError(path, str(exc)) from None


_TABLE_FIELDS = {
    "format_version": ("iu", 0),
    "beliefs": ("fiu", 2),
    "offsets": ("iu", 1),
    "labels": ("iu", 1),
    "classes": ("U", 1),
    "completion_grid": ("fiu", 1),
    "completion_ok": ("biu", 2),
}


def split_indices(
    labels: np.ndarray, test_fraction: float, seed: int
) -> tuple[np.ndarray, np.ndarray]:
    if not 0.0 < test_fraction < 1.0:
        raise ValueError(f"test_fraction must be in (0, 1), got {test_fraction}")
    rng = np.random.default_rng(seed)
    test: list[int] = []
    for c in np.unique(labels):
        members = rng.permutation(np.flatnonzero(labels == c))
        n_test = max(1, round(test_fraction * len(members))) if len(members) > 1 else 0
        test.extend(members[:n_test].tolist())
    test_idx = np.sort(np.array(test, dtype=np.int64))
    train_idx = np.setdiff1d(np.arange(len(labels)), test_idx)
    return train_idx, test_idx


def _check_table(table: EpisodeTable) -> None:
    b, off, lab = table.beliefs, table.offsets, table.labels
    if b.ndim != 2 or b.shape[1] < 2:
        raise DataError(None, f"shape {b.shape}, expected (slots, K>=2)", field="beliefs")
    if not np.all(np.isfinite(b)) or np.any(b < 0) or np.any(b > 1 + 1e-5):
        raise DataError(None, "must be finite probabilities in [0, 1]", field="beliefs")
    if np.any(np.abs(b.sum(axis=1) - 1.0) > 1e-3):
        raise DataError(None, "every row must sum to 1 (softmax output)", field="beliefs")
    if off.ndim != 1 or off[0] != 0 or off[-1] != b.shape[0] or np.any(np.diff(off) <= 0):
        raise DataError(None, f"must rise from 0 to {b.shape[0]}", field="offsets")
    if np.any(np.diff(off) < MIN_EPISODE_SLOTS):
        raise DataError(
            None, f"every episode needs at least {MIN_EPISODE_SLOTS} slots", field="offsets"
        )
    if lab.shape != (off.shape[0] - 1,) or np.any((lab < 0) | (lab >= b.shape[1])):
        raise DataError(
            None, f"expected {off.shape[0] - 1} class indices in [0, {b.shape[1]})", field="labels"
        )
    if len(table.classes) != b.shape[1]:
        raise DataError(
            None, f"{len(table.classes)} names for {b.shape[1]} classes", field="classes"
        )
    if len(set(table.classes)) != len(table.classes):
        raise DataError(None, f"class names repeat: {list(table.classes)}", field="classes")
    if (table.completion_ok is None) != (table.completion_grid is None):
        raise DataError(
            None, "completion_grid and completion_ok go together", field="completion_ok"
        )
    if table.completion_grid is not None and table.completion_ok is not None:
        grid = np.asarray(table.completion_grid)
        if grid.ndim != 1 or np.any(np.diff(grid) <= 0) or grid[0] <= 0 or grid[-1] > 1:
            raise DataError(None, "must be increasing fractions in (0, 1]", field="completion_grid")
        if table.completion_ok.shape != (lab.shape[0], grid.shape[0]):
            raise DataError(
                None,
                f"shape {table.completion_ok.shape}, expected ({lab.shape[0]}, {grid.shape[0]})",
                field="completion_ok",
            )
