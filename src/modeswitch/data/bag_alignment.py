"""Alignment and labels of the bag importer: the episodes' segments (label topic, sidecar CSV)
and the resampling of every stream onto one slot grid, with its gap checks."""

from __future__ import annotations

import itertools
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from modeswitch.data.bag_mapping import JointStateSource, WrenchSource
from modeswitch.data.bag_messages import Series, counted
from modeswitch.data.bag_reading import Recording
from modeswitch.data.importer import parse_number, read_table
from modeswitch.errors import DataError

SEGMENT_COLUMNS = ("start", "end", "label")
SEGMENT_BAG_COLUMN = "bag"
MAX_GAPS_LISTED = 5
_EPS = 1e-9  # seconds: one nanosecond, the resolution of ROS timestamps


@dataclass(frozen=True)
class Segment:
    """Slots with start <= t < end (seconds from the bag's start) are one episode; None is the
    start or end of the data. ``where`` names the segment in messages."""

    start: float | None
    end: float | None
    label: str
    where: str


@dataclass(frozen=True)
class CsvSegment:
    bag: str | None
    segment: Segment


def read_segments(path: str | Path) -> list[CsvSegment]:
    """The rows of a segments CSV: start, end, label (seconds from the bag's start) and,
    optionally, the bag (file or folder name) a row belongs to."""
    table = read_table(Path(path))
    known = (*SEGMENT_COLUMNS, SEGMENT_BAG_COLUMN)
    missing = [c for c in SEGMENT_COLUMNS if c not in table.header]
    unknown = [c for c in table.header if c not in known]
    if missing or unknown:
        raise DataError(
            table.path,
            f"the columns are {table.header}; expected start, end, label and optionally bag",
            row=1,
        )
    col = {name: table.header.index(name) for name in table.header}
    out = []
    for r, cells in enumerate(table.rows):
        line = table.first_line + r
        if len(cells) != len(table.header):
            raise DataError(
                table.path, f"{len(cells)} cells, expected {len(table.header)}", row=line
            )
        start, end = (parse_number(table, cells[col[c]].strip(), line, c) for c in ("start", "end"))
        label = cells[col["label"]].strip()
        if end <= start:
            raise DataError(table.path, f"end {end} is not after start {start}", row=line)
        if not label:
            raise DataError(table.path, "the label is empty", row=line, column="label")
        bag = cells[col[SEGMENT_BAG_COLUMN]].strip() if SEGMENT_BAG_COLUMN in col else None
        out.append(CsvSegment(bag, Segment(start, end, label, f"row {line} of {table.path}")))
    if not out:
        raise DataError(table.path, "no segments; expected a row start,end,label per episode")
    return out


def csv_segments_for(bag: Path, rows: list[CsvSegment], n_bags: int, csv: Path) -> list[Segment]:
    if rows[0].bag is None and n_bags > 1:
        raise DataError(
            csv,
            f"{n_bags} bags are imported; add a {SEGMENT_BAG_COLUMN!r} column naming the bag "
            "(file or folder name) of each row",
        )
    mine = [r.segment for r in rows if r.bag is None or r.bag in (bag.name, bag.stem)]
    if not mine:
        raise DataError(csv, f"no rows for the bag {bag.name!r}", column=SEGMENT_BAG_COLUMN)
    mine.sort(key=lambda s: s.start if s.start is not None else -math.inf)
    for before, after in itertools.pairwise(mine):
        if (after.start or 0.0) < (before.end if before.end is not None else math.inf):
            raise DataError(
                csv, f"segments overlap: {after.where} starts before {before.where} ends"
            )
    return mine


def check_bag_column(paths: Sequence[Path], rows: list[CsvSegment], csv: Path) -> None:
    """Every row's bag names exactly one of the bags imported."""
    for row in rows:
        if row.bag is None:
            continue
        named = [str(p) for p in paths if row.bag in (p.name, p.stem)]
        if len(named) != 1:
            problem = (
                f"no bag {row.bag!r} is imported (the bags are {[p.name for p in paths]})"
                if not named
                else f"{row.bag!r} names {len(named)} of the bags imported ({named}); "
                "give the bags distinct file or folder names"
            )
            raise DataError(csv, f"{row.segment.where}: {problem}", column=SEGMENT_BAG_COLUMN)


def warn_unlabelled_start(path: Path, segments: list[Segment], slot_period_s: float) -> None:
    """Say so when the recording starts before its first label: those seconds are in no
    episode (a label starts a segment), and a user should not find out by counting slots."""
    first = segments[0].start if segments else None
    if first is not None and first >= slot_period_s:
        warnings.warn(
            f"{path}: the {first:.3f} s before the first label ({segments[0].where}) are in "
            "no episode and were not imported",
            stacklevel=3,
        )


def label_segments(labels: list[tuple[float, str]]) -> list[Segment]:
    """A label message starts a segment that lasts until the next one; an empty label only
    ends the current segment."""
    out = []
    for i, (start, label) in enumerate(labels):
        end = labels[i + 1][0] if i + 1 < len(labels) else None
        if label:
            out.append(Segment(start, end, label, f"label {label!r} at {start:.3f} s"))
    return out


# ----------------------------------------------------------------------------------------------
# Resampling onto the slot grid


def _gaps(t: np.ndarray, start: float, end: float, limit: float) -> list[tuple[float, float]]:
    """Stretches longer than ``limit`` without a sample that the grid on [start, end] needs."""
    before = int(np.searchsorted(t, start, side="right")) - 1  # last sample at or before start
    after = int(np.searchsorted(t, end, side="left"))  # first sample at or after end
    first = t[before] if before >= 0 else start
    last = t[after] if after < len(t) else end
    points = np.concatenate([[first], t[before + 1 : after], [last]])
    steps = np.diff(points)
    return [(points[i], points[i + 1]) for i in np.flatnonzero(steps > limit + _EPS)]


def check_gaps(
    rec: Recording, series: list[Series], window: tuple, max_gap_s: float, where: str
) -> None:
    start, end = window
    for s in series:
        gaps = _gaps(s.t, start, end, max_gap_s)
        if gaps:
            listed = ", ".join(
                f"{b - a:.3f} s from {a:.3f} s to {b:.3f} s" for a, b in gaps[:MAX_GAPS_LISTED]
            )
            more = f" and {len(gaps) - MAX_GAPS_LISTED} more" if len(gaps) > MAX_GAPS_LISTED else ""
            raise DataError(
                rec.path,
                f"topic {s.topic!r} has {counted(len(gaps), 'gap')} longer than the limit of "
                f"{max_gap_s:g} s (--max-gap) in {where}: {listed}{more} "
                "(seconds from the bag's start)",
            )


def data_window(series: list[Series], segment: Segment) -> tuple[float, float, float]:
    """(gap check start, grid start, grid end): the segment clipped to where every topic has
    data; the grid ends before an explicit segment end, or at the data's end inclusive."""
    first = max(float(s.t[0]) for s in series)
    last = min(float(s.t[-1]) for s in series)
    start = first if segment.start is None else segment.start
    return start, max(start, first), last


def slot_grid(start: float, last: float, end: float | None, period: float) -> np.ndarray:
    n = math.floor((last - start) / period + _EPS) + 1 if last >= start else 0
    if end is not None:
        n = min(n, max(0, math.ceil((end - start) / period - _EPS)))
    return start + np.arange(n) * period


def resample(series: Series, name: str, grid: np.ndarray) -> np.ndarray:
    """(n, grid) linear interpolation of one field onto the grid."""
    values = series.values[name]
    return np.stack([np.interp(grid, series.t, values[:, c]) for c in range(values.shape[1])])


def _difference(x: np.ndarray, period: float, order: int) -> np.ndarray:
    """Backward difference over one slot (``order`` times, along time); the first slots, which
    have no predecessor, repeat the first difference."""
    d = np.diff(x, n=order, axis=1) / period**order
    return np.concatenate([np.repeat(d[:, :1], order, axis=1), d], axis=1)


def joint_arrays(source: JointStateSource, series: Series, grid: np.ndarray, period: float) -> list:
    q = resample(series, "position", grid)
    if "velocity" in series.values:
        v = resample(series, "velocity", grid)
        a = _difference(v, period, 1)
    else:
        v, a = _difference(q, period, 1), _difference(q, period, 2)
    fields_ = ((source.position, q), (source.velocity, v), (source.acceleration, a))
    return [values for names, values in fields_ if names]


def wrench_arrays(source: WrenchSource, series: Series, grid: np.ndarray) -> list:
    fields_ = ((source.force, "force"), (source.torque, "torque"))
    return [resample(series, name, grid) for names, name in fields_ if names]
