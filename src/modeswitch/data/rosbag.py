"""Import ROS recordings: rosbag2 folders (sqlite3 or MCAP storage), ROS 1 ``.bag`` files and
plain ``.mcap`` files.

``sensor_msgs/msg/JointState`` (position, velocity) and ``geometry_msgs/msg/WrenchStamped`` give
the channels of k_t, ``geometry_msgs/msg/PoseStamped`` optionally the end-effector (pen tip)
path. Every stream is resampled by timestamp onto one slot grid; a missing velocity and the
acceleration are differences over one slot, as in the testbed. A bag is one episode, or is cut
into episodes by a label topic (``std_msgs/msg/String``) or a sidecar CSV of (start, end, label).
The channel mapping is a small TOML file. See docs/data-format.md, "ROS 2 bags and MCAP".

rosbags reads bag folders and ROS 1 bags, the ``mcap`` package reads plain MCAP files (with
rosbags' type system decoding their CDR messages); both are the optional extra ``ros``.

This module is the importer (``BagConfig``, ``import_bags``); its parts are ``bag_mapping``
(the channel mapping), ``bag_reading`` (one recording's messages), ``bag_messages`` (topics and
messages as arrays) and ``bag_alignment`` (segments and the slot grid).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from modeswitch.data.bag_alignment import (
    CsvSegment,
    Segment,
    check_bag_column,
    check_gaps,
    csv_segments_for,
    data_window,
    joint_arrays,
    label_segments,
    read_segments,
    resample,
    slot_grid,
    warn_unlabelled_start,
    wrench_arrays,
)
from modeswitch.data.bag_mapping import (
    JOINT_STATE,
    LABEL,
    PANDA_JOINTS,
    POSE,
    TIME_SOURCES,
    WRENCH,
    ChannelMapping,
    JointStateSource,
    PoseSource,
    WrenchSource,
    load_mapping,
    mapping_from_dict,
)
from modeswitch.data.bag_messages import (
    Series,
    check_series_values,
    joint_series,
    label_messages,
    pose_series,
    topic_selector,
    wrench_series,
)
from modeswitch.data.bag_reading import (
    BAG_SUFFIXES,
    Recording,
    check_bag_folder,
    read_recording,
    recording_kind,
)
from modeswitch.data.format import FLOAT32_MAX, MIN_SLOTS, Dataset, Episode
from modeswitch.data.importer import check_classes
from modeswitch.errors import DataError, renamed_names

__all__ = [
    "BAG_SUFFIXES",
    "JOINT_STATE",
    "LABEL",
    "MIN_SLOT_PERIOD_S",
    "PANDA_JOINTS",
    "POSE",
    "TIME_SOURCES",
    "WRENCH",
    "BagConfig",
    "ChannelMapping",
    "JointStateSource",
    "PoseSource",
    "Segment",
    "WrenchSource",
    "check_bag_folder",
    "import_bags",
    "load_mapping",
    "mapping_from_dict",
    "read_segments",
    "recording_kind",
]

MIN_SLOT_PERIOD_S = 1e-4

# ----------------------------------------------------------------------------------------------
# Options


@dataclass(frozen=True)
class BagConfig:
    """How ``import_bags`` reads recordings.

    Episodes: one per bag (labelled ``label``, or else the name of the folder the bag is in),
    or cut by ``label_topic`` or by the sidecar CSV ``segments``.
    """

    mapping: ChannelMapping = field(default_factory=ChannelMapping)
    slot_period_s: float = 0.01
    max_gap_s: float = 0.1
    label_topic: str | None = None
    segments: Path | None = None
    label: str | None = None
    classes: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        check_classes(self.classes)
        for name in ("slot_period_s", "max_gap_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0):
                raise DataError(
                    None, f"must be a positive number of seconds, got {value}", field=name
                )
        if self.slot_period_s < MIN_SLOT_PERIOD_S:
            raise DataError(
                None,
                f"{self.slot_period_s} s is below {MIN_SLOT_PERIOD_S} s (10 kHz): a slot "
                "grid that fine makes millions of slots and no teleoperation link runs at it",
                field="slot_period_s",
            )
        if self.label_topic is not None and self.segments is not None:
            raise DataError(None, "give a label topic or a segments file, not both")
        if self.label is not None and (self.label_topic is not None or self.segments is not None):
            raise DataError(
                None,
                "a label applies to whole-bag episodes; with a label topic or a segments "
                "file the labels come from there",
                field="label",
            )
        if self.label is not None and not self.label.strip():
            raise DataError(None, "the label must not be empty", field="label")


@dataclass(frozen=True)
class _Streams:
    joint: Series | None
    wrench: Series | None
    pose: Series | None

    @property
    def all(self) -> list[Series]:
        return [s for s in (self.joint, self.wrench, self.pose) if s is not None]


def _episode(rec: Recording, streams: _Streams, segment: Segment, options: BagConfig) -> Episode:
    series = streams.all
    check_start, start, last = data_window(series, segment)
    check_end = last if segment.end is None else segment.end
    check_gaps(rec, series, (check_start, check_end), options.max_gap_s, segment.where)
    period = options.slot_period_s
    grid = slot_grid(start, last, segment.end, period)
    if len(grid) < MIN_SLOTS:
        raise DataError(
            rec.path,
            f"{segment.where} gives {len(grid)} slots of {period:g} s where every topic has "
            f"data; expected at least {MIN_SLOTS}",
        )
    mapping = options.mapping
    rows = []
    if streams.joint is not None and mapping.joint_state is not None:
        rows += joint_arrays(mapping.joint_state, streams.joint, grid, period)
    if streams.wrench is not None and mapping.wrench is not None:
        rows += wrench_arrays(mapping.wrench, streams.wrench, grid)
    k = np.concatenate(rows, axis=0)
    _check_range(rec, k, mapping.channels, grid, segment, period)
    ee = resample(streams.pose, "position", grid) if streams.pose is not None else None
    return Episode(
        label=segment.label,
        k=k,
        t=grid - grid[0],
        slot_period_s=period,
        ee=ee,
        pen_down=None,
        operator=rec.path.stem,
        seed=-1,
    )


def _check_range(
    rec: Recording,
    k: np.ndarray,
    channels: tuple[str, ...],
    grid: np.ndarray,
    segment: Segment,
    period: float,
) -> None:
    """The slots (differences included) fit in float32, the precision the models use."""
    bad = np.abs(k) > FLOAT32_MAX
    if np.any(bad):
        c, i = (int(x[0]) for x in np.nonzero(bad))
        raise DataError(
            rec.path,
            f"{segment.where}: channel {channels[c]!r} reaches {k[c, i]:.3g} at {grid[i]:.3f} s "
            f"(a difference over one slot of {period:g} s); values must be within the float32 "
            f"range (|x| <= {FLOAT32_MAX:.3g}): check the topic's values or use a longer "
            "--slot-period",
        )


def _streams(rec: Recording, roles: dict[str, str], mapping: ChannelMapping) -> _Streams:
    joint = wrench = pose = None
    if mapping.joint_state is not None:
        joint = joint_series(rec, roles["joint_state"], mapping.joint_state, mapping.time)
    if mapping.wrench is not None:
        wrench = wrench_series(rec, roles["wrench"], mapping.wrench, mapping.time)
    if mapping.pose is not None:
        pose = pose_series(rec, roles["pose"], mapping.time)
    streams = _Streams(joint, wrench, pose)
    for series in streams.all:
        check_series_values(rec, series)
    return streams


def _bag_label(path: Path, options: BagConfig) -> str:
    if options.label is not None:
        return options.label.strip()
    parent = path.absolute().parent.name
    if not parent:
        raise DataError(
            path, "no label: pass one (--label) or put the bag in a folder named after it"
        )
    return parent


def _bag_episodes(
    path: Path, options: BagConfig, csv_rows: list[CsvSegment] | None, n_bags: int
) -> list[Episode]:
    select, roles = topic_selector(path, options.mapping, options.label_topic)
    rec = read_recording(path, select)
    streams = _streams(rec, roles, options.mapping)
    if options.label_topic is not None:
        segments = label_segments(label_messages(rec, roles["label"]))
        warn_unlabelled_start(path, segments, options.slot_period_s)
    elif csv_rows is not None and options.segments is not None:
        segments = csv_segments_for(path, csv_rows, n_bags, options.segments)
    else:
        segments = [Segment(None, None, _bag_label(path, options), "the whole bag")]
    for segment in segments:
        if options.classes is not None and segment.label not in options.classes:
            raise DataError(
                path,
                f"{segment.where}: unknown label {segment.label!r}; "
                f"expected one of {list(options.classes)}",
            )
    return [_episode(rec, streams, segment, options) for segment in segments]


def import_bags(paths: Sequence[str | Path], options: BagConfig | None = None) -> Dataset:
    """Read ROS bags and MCAP files into one Dataset (see docs/data-format.md)."""
    options = options or BagConfig()
    bags = [Path(p) for p in paths]
    if not bags:
        raise DataError(None, "no bags given")
    if len({p.resolve() for p in bags}) != len(bags):  # resolve: "a/../a", symbolic links
        raise DataError(None, f"a bag is given more than once: {[str(p) for p in bags]}")
    csv_rows = read_segments(options.segments) if options.segments is not None else None
    if csv_rows is not None and options.segments is not None:
        check_bag_column(bags, csv_rows, options.segments)
    episodes = [e for path in bags for e in _bag_episodes(path, options, csv_rows, len(bags))]
    classes = options.classes or tuple(sorted({e.label for e in episodes}))
    metadata = {
        "task_set": "import",
        "source": "ros",
        "seed": None,
        "episodes": len(episodes),
        "files": [str(p) for p in bags],
        "mapping": asdict(options.mapping),
        "segmentation": _segmentation(options),
        "units": options.mapping.units,
    }
    return Dataset(episodes, options.mapping.channels, classes, metadata)


def _segmentation(options: BagConfig) -> str:
    if options.label_topic is not None:
        return f"label topic {options.label_topic}"
    if options.segments is not None:
        return f"segments file {options.segments}"
    return "one episode per bag"


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"BagOptions": "BagConfig"})
