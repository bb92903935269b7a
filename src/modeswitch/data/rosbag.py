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
"""

from __future__ import annotations

import functools
import itertools
import math
import tomllib
import warnings
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.data.format import FLOAT32_MAX, MIN_SLOTS, PANDA_CHANNELS, Dataset, Episode
from modeswitch.data.importer import check_classes, parse_number, read_table
from modeswitch.errors import DataError, ModeswitchError

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH = "geometry_msgs/msg/WrenchStamped"
POSE = "geometry_msgs/msg/PoseStamped"
LABEL = "std_msgs/msg/String"
PANDA_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
BAG_SUFFIXES = (".bag", ".mcap", ".db3")
MIN_SLOT_PERIOD_S = 1e-4
TIME_SOURCES = ("header", "log")
SEGMENT_COLUMNS = ("start", "end", "label")
SEGMENT_BAG_COLUMN = "bag"
MAX_GAPS_LISTED = 5
_EPS = 1e-9  # seconds: one nanosecond, the resolution of ROS timestamps
_UNITS = {
    "position": "rad",
    "velocity": "rad/s",
    "acceleration": "rad/s^2",
    "force": "N",
    "torque": "N*m",
}
_KIND_NAMES = {"rosbag2": "a rosbag2 recording", "rosbag1": "a ROS 1 bag", "mcap": "an MCAP file"}
_INSTALL = "reading ROS bags and MCAP files needs the extra 'ros': pip install 'modeswitch[ros]'"


# ----------------------------------------------------------------------------------------------
# The channel mapping


@dataclass(frozen=True)
class JointStateSource:
    """A ``sensor_msgs/msg/JointState`` topic; each field maps the joints, in order, onto
    channels (an empty tuple leaves the field out). topic None: the bag's only such topic."""

    topic: str | None = None
    joints: tuple[str, ...] = PANDA_JOINTS
    position: tuple[str, ...] = PANDA_CHANNELS[0:7]
    velocity: tuple[str, ...] = PANDA_CHANNELS[7:14]
    acceleration: tuple[str, ...] = PANDA_CHANNELS[14:21]

    @property
    def channels(self) -> tuple[str, ...]:
        return (*self.position, *self.velocity, *self.acceleration)


@dataclass(frozen=True)
class WrenchSource:
    """A ``geometry_msgs/msg/WrenchStamped`` topic: force and torque x, y, z onto channels."""

    topic: str | None = None
    force: tuple[str, ...] = PANDA_CHANNELS[21:24]
    torque: tuple[str, ...] = PANDA_CHANNELS[24:27]

    @property
    def channels(self) -> tuple[str, ...]:
        return (*self.force, *self.torque)


@dataclass(frozen=True)
class PoseSource:
    """A ``geometry_msgs/msg/PoseStamped`` topic: its position is the end-effector path."""

    topic: str | None = None


@dataclass(frozen=True)
class ChannelMapping:
    """Which topics and fields become which channels. The default reads the bag's only
    JointState and only WrenchStamped topic as the 27 Panda channels of k_t.

    time: "header" takes each message's ``header.stamp``, "log" the time the bag recorded it.
    """

    joint_state: JointStateSource | None = field(default_factory=JointStateSource)
    wrench: WrenchSource | None = field(default_factory=WrenchSource)
    pose: PoseSource | None = None
    time: str = "header"

    @property
    def channels(self) -> tuple[str, ...]:
        return (
            *(self.joint_state.channels if self.joint_state else ()),
            *(self.wrench.channels if self.wrench else ()),
        )

    @property
    def units(self) -> dict[str, str]:
        units: dict[str, str] = {}
        for source in (self.joint_state, self.wrench):
            for name, unit in _UNITS.items():
                units.update(dict.fromkeys(getattr(source, name, ()), unit))
        return units


_SECTIONS: dict[str, type[JointStateSource | WrenchSource | PoseSource]] = {
    "joint_state": JointStateSource,
    "wrench": WrenchSource,
    "pose": PoseSource,
}
_TYPES = {"joint_state": JOINT_STATE, "wrench": WRENCH, "pose": POSE, "label": LABEL}
_VECTOR_LENGTH = {"force": 3, "torque": 3}


def load_mapping(path: str | Path) -> ChannelMapping:
    """Read a channel mapping TOML file (see docs/data-format.md)."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise DataError(path, f"cannot be read ({exc.strerror or exc})") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise DataError(path, f"not a valid TOML file ({exc})") from None
    return mapping_from_dict(data, path)


def mapping_from_dict(data: dict[str, Any], path: str | Path | None = None) -> ChannelMapping:
    """A ChannelMapping from the parsed TOML; only the sections present are read."""
    allowed = ("time", *_SECTIONS)
    for key in data:
        if key not in allowed:
            raise DataError(path, f"unknown key; expected one of {list(allowed)}", field=key)
    time = data.get("time", "header")
    if time not in TIME_SOURCES:
        raise DataError(path, f"{time!r}, expected one of {list(TIME_SOURCES)}", field="time")
    sources = {name: _source(name, data[name], path) for name in _SECTIONS if name in data}
    if not set(sources) - {"pose"}:
        raise DataError(
            path, "the mapping gives no channels: add a [joint_state] or [wrench] table"
        )
    mapping = ChannelMapping(
        joint_state=sources.get("joint_state"),  # type: ignore[arg-type]
        wrench=sources.get("wrench"),  # type: ignore[arg-type]
        pose=sources.get("pose"),  # type: ignore[arg-type]
        time=time,
    )
    channels = mapping.channels
    repeated = sorted({c for c in channels if channels.count(c) > 1})
    if repeated:
        raise DataError(path, f"channel names must be unique, {repeated} appear more than once")
    return mapping


def _source(section: str, table: Any, path: str | Path | None) -> Any:
    cls = _SECTIONS[section]
    if not isinstance(table, dict):
        raise DataError(path, f"expected a table [{section}]", field=section)
    names = [f.name for f in fields(cls)]
    values: dict[str, Any] = {}
    for key, value in table.items():
        where = f"{section}.{key}"
        if key not in names:
            raise DataError(path, f"unknown key; expected one of {names}", field=where)
        if key == "topic":
            if not isinstance(value, str) or not value.strip():
                raise DataError(path, f"expected a topic name, got {value!r}", field=where)
            values[key] = value.strip()
        else:
            values[key] = _names(value, path, where)
    source = cls(**values)
    _check_lengths(source, section, path)
    return source


def _names(value: Any, path: str | Path | None, where: str) -> tuple[str, ...]:
    if not isinstance(value, list) or not all(isinstance(v, str) and v.strip() for v in value):
        raise DataError(path, f"expected a list of non-empty names, got {value!r}", field=where)
    names = tuple(v.strip() for v in value)
    if len(set(names)) != len(names):
        raise DataError(path, f"names must be unique, got {list(names)}", field=where)
    return names


def _check_lengths(source: Any, section: str, path: str | Path | None) -> None:
    if isinstance(source, PoseSource):
        return
    if isinstance(source, JointStateSource) and not source.joints:
        raise DataError(path, "expected at least one joint name", field=f"{section}.joints")
    for key in ("position", "velocity", "acceleration", "force", "torque"):
        if not hasattr(source, key):
            continue
        names = getattr(source, key)
        size = len(source.joints) if isinstance(source, JointStateSource) else _VECTOR_LENGTH[key]
        if names and len(names) != size:
            raise DataError(
                path,
                f"{len(names)} channel names, expected {size} (one per "
                f"{'joint' if isinstance(source, JointStateSource) else 'axis x, y, z'}) "
                "or an empty list to leave the field out",
                field=f"{section}.{key}",
            )
    if not source.channels:
        raise DataError(path, "maps no field onto a channel", field=section)


# ----------------------------------------------------------------------------------------------
# Options and segments


@dataclass(frozen=True)
class BagOptions:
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
class Segment:
    """Slots with start <= t < end (seconds from the bag's start) are one episode; None is the
    start or end of the data. ``where`` names the segment in messages."""

    start: float | None
    end: float | None
    label: str
    where: str


@dataclass(frozen=True)
class _CsvSegment:
    bag: str | None
    segment: Segment


def read_segments(path: str | Path) -> list[_CsvSegment]:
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
        out.append(_CsvSegment(bag, Segment(start, end, label, f"row {line} of {table.path}")))
    if not out:
        raise DataError(table.path, "no segments; expected a row start,end,label per episode")
    return out


def _segments_for(bag: Path, rows: list[_CsvSegment], n_bags: int, csv: Path) -> list[Segment]:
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


def _check_bag_column(paths: Sequence[Path], rows: list[_CsvSegment], csv: Path) -> None:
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


def _warn_unlabelled_start(path: Path, segments: list[Segment], slot_period_s: float) -> None:
    """Say so when the recording starts before its first label: those seconds are in no
    episode (a label starts a segment), and a user should not find out by counting slots."""
    first = segments[0].start if segments else None
    if first is not None and first >= slot_period_s:
        warnings.warn(
            f"{path}: the {first:.3f} s before the first label ({segments[0].where}) are in "
            "no episode and were not imported",
            stacklevel=3,
        )


def _label_segments(labels: list[tuple[float, str]]) -> list[Segment]:
    """A label message starts a segment that lasts until the next one; an empty label only
    ends the current segment."""
    out = []
    for i, (start, label) in enumerate(labels):
        end = labels[i + 1][0] if i + 1 < len(labels) else None
        if label:
            out.append(Segment(start, end, label, f"label {label!r} at {start:.3f} s"))
    return out


# ----------------------------------------------------------------------------------------------
# Reading a recording


def recording_kind(path: str | Path) -> str | None:
    """What ``path`` is: "rosbag2" (a bag folder, or a lone .db3 file), "rosbag1" (.bag),
    "mcap" (a plain .mcap file), or None when it is none of these."""
    path = Path(path)
    if path.is_dir():
        return "rosbag2" if (path / "metadata.yaml").is_file() else None
    return {".bag": "rosbag1", ".mcap": "mcap", ".db3": "rosbag2"}.get(path.suffix.lower())


def check_bag_folder(path: str | Path) -> None:
    """A DataError for a folder that holds rosbag2 storage files (.db3, .mcap) but neither
    metadata.yaml nor CSV files: what an interrupted ``ros2 bag record`` leaves."""
    path = Path(path)
    if not path.is_dir() or (path / "metadata.yaml").exists() or any(path.glob("*.csv")):
        return
    storage = sorted(p.name for p in path.iterdir() if p.suffix.lower() in (".db3", ".mcap"))
    if storage:
        raise DataError(
            path,
            f"no metadata.yaml, so not a complete rosbag2 folder, but it holds {storage} (an "
            "interrupted recording?): give that file itself, or restore metadata.yaml with "
            "'ros2 bag reindex'",
        )


@dataclass
class _Recording:
    path: Path
    topics: dict[str, str]  # topic -> message type
    start_ns: int  # the bag's first message, any topic
    messages: dict[str, list[tuple[int, Any]]]  # topic -> (log time ns, message), in bag order


# (topic -> message type, "" where a channel has no schema) -> the topics to read, each with the
# message type it is decoded as
Select = Callable[[dict[str, str]], dict[str, str]]


def _read(path: Path, select: Select) -> _Recording:
    kind = recording_kind(path)
    if not path.exists():
        raise DataError(path, "no such file or folder")
    if kind is None:
        check_bag_folder(path)
        raise DataError(
            path,
            "not a recording: expected a rosbag2 folder (with metadata.yaml), "
            "a .bag, .mcap or .db3 file",
        )
    try:
        reader = _read_mcap if kind == "mcap" else _read_rosbags
        return reader(path, select)
    except ModeswitchError:
        raise
    except ImportError:
        raise ModeswitchError(_INSTALL) from None
    except Exception as exc:  # damaged input makes the readers raise anything (struct, apsw, ...)
        raise DataError(
            path,
            f"cannot be read as {_KIND_NAMES[kind]}, it may be truncated or damaged "
            f"({exc.__class__.__name__}: {exc})",
        ) from None


@functools.cache
def _default_typestore() -> Any:
    """ROS 2 Humble's message types, for bags and MCAP files that embed no definitions."""
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS2_HUMBLE)


def _read_rosbags(path: Path, select: Select) -> _Recording:
    from rosbags.highlevel import AnyReader

    default = _default_typestore() if recording_kind(path) == "rosbag2" else None
    with AnyReader([path], default_typestore=default) as reader:
        topics = {name: info.msgtype or "" for name, info in reader.topics.items()}
        wanted = select(topics)
        connections = [c for c in reader.connections if c.topic in wanted]
        messages: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in wanted}
        for connection, ns, raw in reader.messages(connections=connections):
            messages[connection.topic].append((ns, reader.deserialize(raw, connection.msgtype)))
        start = reader.start_time if reader.message_count else 0
    return _Recording(path, topics, start, messages)


def _read_mcap(path: Path, select: Select) -> _Recording:
    with path.open("rb") as stream:
        topics, schemas, start, linear = _mcap_index(stream)
        wanted = select(topics)
        decode = _mcap_decoders(path, {t: schemas[t] for t in wanted}, wanted)
        messages: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in wanted}
        reader = _mcap_reader(stream, linear)
        for _, channel, message in reader.iter_messages(topics=list(wanted), log_time_order=False):
            messages[channel.topic].append((message.log_time, decode[channel.topic](message.data)))
    return _Recording(path, topics, start, messages)


def _mcap_reader(stream: Any, linear: bool) -> Any:
    """A reader from the file's start: one that seeks by the summary's index, or (linear) one
    that reads every record in turn, which needs no summary."""
    from mcap.reader import NonSeekingReader, make_reader

    stream.seek(0)
    return NonSeekingReader(stream) if linear else make_reader(stream)


def _mcap_index(stream: Any) -> tuple[dict[str, str], dict[str, Any], int, bool]:
    """Topic -> type, topic -> (schema, channel), the first log time, and whether the messages
    must be read linearly: from the summary section when it lists the channels and the
    statistics, else from a linear pass over the file."""
    summary = _mcap_reader(stream, linear=False).get_summary()
    linear = summary is None or not summary.channels or summary.statistics is None
    if not linear:
        pairs = [(summary.schemas.get(c.schema_id), c) for c in summary.channels.values()]
        stats = summary.statistics
        start = stats.message_start_time if stats.message_count else 0
    else:
        seen: dict[int, tuple[Any, Any]] = {}
        start = None
        for schema, channel, message in _mcap_reader(stream, True).iter_messages(
            log_time_order=False
        ):
            seen.setdefault(channel.id, (schema, channel))
            start = message.log_time if start is None else min(start, message.log_time)
        pairs, start = list(seen.values()), start or 0
    schemas = {channel.topic: (schema, channel) for schema, channel in pairs}
    topics = {topic: schema.name if schema else "" for topic, (schema, _) in schemas.items()}
    return topics, schemas, start, linear


def _mcap_decoders(
    path: Path, wanted: dict[str, tuple[Any, Any]], types: dict[str, str]
) -> dict[str, Callable]:
    """A CDR decoder per topic, decoding as ``types[topic]``, with the types the file's
    ros2msg / ros2idl schemas define (ROS 2 Humble's for a channel without a schema or with
    an empty one)."""
    from rosbags.typesys import Stores, get_typestore

    own = get_typestore(Stores.EMPTY)
    defined: dict[str, Any] = {}
    for topic, (schema, channel) in wanted.items():
        if channel.message_encoding != "cdr":
            raise DataError(
                path,
                f"topic {topic!r} is encoded as {channel.message_encoding!r}; expected 'cdr' "
                "(ROS 2); read ROS 1 recordings from their .bag file",
            )
        if schema is not None and schema.data:
            defined.update(_schema_types(path, schema))
    own.register(defined)
    decoders = {}
    for topic, (schema, _) in wanted.items():
        store = own if schema is not None and schema.data else _default_typestore()
        decoders[topic] = functools.partial(store.deserialize_cdr, typename=types[topic])
    return decoders


def _schema_types(path: Path, schema: Any) -> dict[str, Any]:
    from rosbags.typesys import get_types_from_idl, get_types_from_msg

    text = schema.data.decode("utf-8")
    if schema.encoding == "ros2msg":
        return get_types_from_msg(text, schema.name)
    if schema.encoding in ("ros2idl", "omgidl"):
        sep = "=" * 80 + "\n"
        if not text.startswith(f"{sep}IDL: "):
            return get_types_from_idl(text)
        types: dict[str, Any] = {}
        for part in text.split(sep)[1:]:
            types.update(get_types_from_idl(part.split("\n", 1)[1]))
        return types
    raise DataError(
        path, f"schema {schema.name!r} is {schema.encoding!r}; expected ros2msg or ros2idl"
    )


# ----------------------------------------------------------------------------------------------
# Topics, messages and arrays


def _topic_list(topics: dict[str, str]) -> str:
    if not topics:
        return "the bag has no topics"
    return "the bag has " + ", ".join(
        f"{t} ({m or 'no schema'})" for t, m in sorted(topics.items())
    )


def _resolve(path: Path, topics: dict[str, str], role: str, topic: str | None) -> str:
    """The topic read for one role (joint_state, wrench, pose, label): the one named, which
    must exist with the expected type (or with none: an MCAP channel without a schema is
    decoded as the expected type), or else the bag's only topic of that type."""
    expected = _TYPES[role]
    what = "--label-topic" if role == "label" else f"[{role}] topic in the mapping"
    if topic is not None:
        if topic not in topics:
            raise DataError(path, f"no topic {topic!r} ({what}); {_topic_list(topics)}")
        if topics[topic] not in (expected, ""):
            raise DataError(
                path, f"topic {topic!r} carries {topics[topic]}, expected {expected} ({what})"
            )
        return topic
    found = sorted(t for t, m in topics.items() if m == expected)
    if len(found) != 1:
        problem = "no topic" if not found else f"{len(found)} topics {found}"
        raise DataError(
            path,
            f"{problem} of type {expected}; name the one to read as the {what}; "
            f"{_topic_list(topics)}",
        )
    return found[0]


def _selector(path: Path, mapping: ChannelMapping, label_topic: str | None) -> tuple[Select, dict]:
    """A topic selector for the reader; fills ``roles`` (role -> topic) when called."""
    roles: dict[str, str] = {}
    wanted = {
        name: source.topic for name in _SECTIONS if (source := getattr(mapping, name)) is not None
    }
    if label_topic is not None:
        wanted["label"] = label_topic

    def select(topics: dict[str, str]) -> dict[str, str]:
        for role, topic in wanted.items():
            roles[role] = _resolve(path, topics, role, topic)
        return {topic: _TYPES[role] for role, topic in sorted(roles.items())}

    return select, roles


@dataclass(frozen=True)
class _Series:
    """One topic's samples: times (s, from the bag's start) and fields, (messages, n) each."""

    topic: str
    t: np.ndarray
    values: dict[str, np.ndarray]


def _stamp_ns(message: Any) -> int:
    stamp = message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _times(rec: _Recording, topic: str, time: str) -> np.ndarray:
    entries = rec.messages[topic]
    if len(entries) < 2:
        raise DataError(
            rec.path, f"topic {topic!r} has {_count(len(entries), 'message')}; expected at least 2"
        )
    ns = np.array([_stamp_ns(m) if time == "header" else log for log, m in entries], np.int64)
    if time == "header" and np.any(ns == 0):
        i = int(np.argmax(ns == 0))
        raise DataError(
            rec.path,
            f'topic {topic!r}: message {i + 1} has no header.stamp (0); set time = "log" '
            "in the mapping to use the times the bag recorded",
        )
    t = (ns - rec.start_ns) / 1e9
    steps = np.diff(ns)
    if np.any(steps <= 0):
        i = int(np.argmax(steps <= 0))
        how = "goes back" if steps[i] < 0 else "repeats"
        raise DataError(
            rec.path,
            f"topic {topic!r}: timestamps must increase, but the {time} time {how} at message "
            f"{i + 2}: {t[i + 1]:.6f} s after {t[i]:.6f} s (seconds from the bag's start)",
        )
    return t


def _check_values(rec: _Recording, series: _Series) -> None:
    for name, values in series.values.items():
        bad = ~np.isfinite(values) | (np.abs(values) > FLOAT32_MAX)
        if np.any(bad):
            i = int(np.argmax(bad.any(axis=1)))
            raise DataError(
                rec.path,
                f"topic {series.topic!r}, field {name!r}: message {i + 1} at "
                f"{series.t[i]:.3f} s holds {values[i][bad[i]][0]}; values must be finite and "
                f"within the float32 range (|x| <= {FLOAT32_MAX:.3g})",
            )


def _joint_series(rec: _Recording, topic: str, source: JointStateSource, time: str) -> _Series:
    """Position and, where the mapping uses it (velocity or acceleration), velocity."""
    t = _times(rec, topic, time)
    rows: dict[str, list[np.ndarray]] = {"position": []}
    if source.velocity or source.acceleration:
        rows["velocity"] = []
    names: list[str] | None = None
    index: list[int] = []
    for i, (_, message) in enumerate(rec.messages[topic]):
        where = f"topic {topic!r}, message {i + 1} at {t[i]:.3f} s"
        if message.name != names:
            names = list(message.name)
            index = _joint_index(rec.path, where, names, source.joints)
        for name in rows:
            values = np.asarray(getattr(message, name), dtype=np.float64)
            if len(values) not in ((0, len(names)) if name == "velocity" else (len(names),)):
                raise DataError(
                    rec.path, f"{where}: {len(values)} {name} values for {len(names)} joints"
                )
            rows[name].append(values[index] if len(values) else values)
    values = {"position": np.stack(rows["position"])}
    if _has_velocity(rec.path, topic, t, rows.get("velocity", [])):
        values["velocity"] = np.stack(rows["velocity"])
    return _Series(topic, t, values)


def _has_velocity(path: Path, topic: str, t: np.ndarray, velocities: list[np.ndarray]) -> bool:
    """Whether every message carries velocities; an error if only some do."""
    has = [len(v) > 0 for v in velocities]
    if any(has) and not all(has):
        i = has.index(False) if has[0] else has.index(True)
        raise DataError(
            path,
            f"topic {topic!r}: message {i + 1} at {t[i]:.3f} s "
            f"{'lacks' if has[0] else 'has'} velocities, unlike message 1; "
            "velocity must be in every message or in none (then it is a difference of position)",
        )
    return bool(has) and all(has)


def _joint_index(path: Path, where: str, names: list[str], joints: tuple[str, ...]) -> list[int]:
    missing = [j for j in joints if j not in names]
    if missing:
        raise DataError(
            path,
            f"{where}: no joints {missing}; the message names {names} "
            "(set joints in [joint_state] of the mapping)",
        )
    return [names.index(j) for j in joints]


def _vector(value: Any) -> list[float]:
    return [float(value.x), float(value.y), float(value.z)]


def _wrench_series(rec: _Recording, topic: str, source: WrenchSource, time: str) -> _Series:
    """The fields (force, torque) the mapping uses."""
    t = _times(rec, topic, time)
    wrenches = [m.wrench for _, m in rec.messages[topic]]
    used = [name for name in ("force", "torque") if getattr(source, name)]
    return _Series(
        topic, t, {name: np.array([_vector(getattr(w, name)) for w in wrenches]) for name in used}
    )


def _pose_series(rec: _Recording, topic: str, time: str) -> _Series:
    t = _times(rec, topic, time)
    position = np.array([_vector(m.pose.position) for _, m in rec.messages[topic]])
    return _Series(topic, t, {"position": position})


def _labels(rec: _Recording, topic: str) -> list[tuple[float, str]]:
    labels = [((ns - rec.start_ns) / 1e9, str(m.data).strip()) for ns, m in rec.messages[topic]]
    if not any(label for _, label in labels):
        raise DataError(rec.path, f"the label topic {topic!r} carries no non-empty label")
    return labels


# ----------------------------------------------------------------------------------------------
# Resampling and episodes


def _gaps(t: np.ndarray, start: float, end: float, limit: float) -> list[tuple[float, float]]:
    """Stretches longer than ``limit`` without a sample that the grid on [start, end] needs."""
    before = int(np.searchsorted(t, start, side="right")) - 1  # last sample at or before start
    after = int(np.searchsorted(t, end, side="left"))  # first sample at or after end
    first = t[before] if before >= 0 else start
    last = t[after] if after < len(t) else end
    points = np.concatenate([[first], t[before + 1 : after], [last]])
    steps = np.diff(points)
    return [(points[i], points[i + 1]) for i in np.flatnonzero(steps > limit + _EPS)]


def _check_gaps(
    rec: _Recording, series: list[_Series], window: tuple, options: BagOptions, where: str
) -> None:
    start, end = window
    for s in series:
        gaps = _gaps(s.t, start, end, options.max_gap_s)
        if gaps:
            listed = ", ".join(
                f"{b - a:.3f} s from {a:.3f} s to {b:.3f} s" for a, b in gaps[:MAX_GAPS_LISTED]
            )
            more = f" and {len(gaps) - MAX_GAPS_LISTED} more" if len(gaps) > MAX_GAPS_LISTED else ""
            raise DataError(
                rec.path,
                f"topic {s.topic!r} has {_count(len(gaps), 'gap')} longer than the limit of "
                f"{options.max_gap_s:g} s (--max-gap) in {where}: {listed}{more} "
                "(seconds from the bag's start)",
            )


def _count(n: int, noun: str) -> str:
    return f"a {noun}" if n == 1 else f"{'no' if n == 0 else n} {noun}s"


def _window(series: list[_Series], segment: Segment) -> tuple[float, float, float]:
    """(gap check start, grid start, grid end): the segment clipped to where every topic has
    data; the grid ends before an explicit segment end, or at the data's end inclusive."""
    first = max(float(s.t[0]) for s in series)
    last = min(float(s.t[-1]) for s in series)
    start = first if segment.start is None else segment.start
    return start, max(start, first), last


def _grid(start: float, last: float, end: float | None, period: float) -> np.ndarray:
    n = math.floor((last - start) / period + _EPS) + 1 if last >= start else 0
    if end is not None:
        n = min(n, max(0, math.ceil((end - start) / period - _EPS)))
    return start + np.arange(n) * period


def _resample(series: _Series, name: str, grid: np.ndarray) -> np.ndarray:
    """(n, grid) linear interpolation of one field onto the grid."""
    values = series.values[name]
    return np.stack([np.interp(grid, series.t, values[:, c]) for c in range(values.shape[1])])


def _difference(x: np.ndarray, period: float, order: int) -> np.ndarray:
    """Backward difference over one slot (``order`` times, along time); the first slots, which
    have no predecessor, repeat the first difference."""
    d = np.diff(x, n=order, axis=1) / period**order
    return np.concatenate([np.repeat(d[:, :1], order, axis=1), d], axis=1)


def _joint_rows(source: JointStateSource, series: _Series, grid: np.ndarray, period: float) -> list:
    q = _resample(series, "position", grid)
    if "velocity" in series.values:
        v = _resample(series, "velocity", grid)
        a = _difference(v, period, 1)
    else:
        v, a = _difference(q, period, 1), _difference(q, period, 2)
    fields_ = ((source.position, q), (source.velocity, v), (source.acceleration, a))
    return [values for names, values in fields_ if names]


def _wrench_rows(source: WrenchSource, series: _Series, grid: np.ndarray) -> list:
    fields_ = ((source.force, "force"), (source.torque, "torque"))
    return [_resample(series, name, grid) for names, name in fields_ if names]


@dataclass(frozen=True)
class _Streams:
    joint: _Series | None
    wrench: _Series | None
    pose: _Series | None

    @property
    def all(self) -> list[_Series]:
        return [s for s in (self.joint, self.wrench, self.pose) if s is not None]


def _episode(rec: _Recording, streams: _Streams, segment: Segment, options: BagOptions) -> Episode:
    series = streams.all
    check_start, start, last = _window(series, segment)
    check_end = last if segment.end is None else segment.end
    _check_gaps(rec, series, (check_start, check_end), options, segment.where)
    period = options.slot_period_s
    grid = _grid(start, last, segment.end, period)
    if len(grid) < MIN_SLOTS:
        raise DataError(
            rec.path,
            f"{segment.where} gives {len(grid)} slots of {period:g} s where every topic has "
            f"data; expected at least {MIN_SLOTS}",
        )
    mapping = options.mapping
    rows = []
    if streams.joint is not None and mapping.joint_state is not None:
        rows += _joint_rows(mapping.joint_state, streams.joint, grid, period)
    if streams.wrench is not None and mapping.wrench is not None:
        rows += _wrench_rows(mapping.wrench, streams.wrench, grid)
    k = np.concatenate(rows, axis=0)
    _check_range(rec, k, mapping.channels, grid, segment, period)
    ee = _resample(streams.pose, "position", grid) if streams.pose is not None else None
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
    rec: _Recording,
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


def _streams(rec: _Recording, roles: dict[str, str], mapping: ChannelMapping) -> _Streams:
    joint = wrench = pose = None
    if mapping.joint_state is not None:
        joint = _joint_series(rec, roles["joint_state"], mapping.joint_state, mapping.time)
    if mapping.wrench is not None:
        wrench = _wrench_series(rec, roles["wrench"], mapping.wrench, mapping.time)
    if mapping.pose is not None:
        pose = _pose_series(rec, roles["pose"], mapping.time)
    streams = _Streams(joint, wrench, pose)
    for series in streams.all:
        _check_values(rec, series)
    return streams


def _bag_label(path: Path, options: BagOptions) -> str:
    if options.label is not None:
        return options.label.strip()
    parent = path.absolute().parent.name
    if not parent:
        raise DataError(
            path, "no label: pass one (--label) or put the bag in a folder named after it"
        )
    return parent


def _bag_episodes(
    path: Path, options: BagOptions, csv_rows: list[_CsvSegment] | None, n_bags: int
) -> list[Episode]:
    select, roles = _selector(path, options.mapping, options.label_topic)
    rec = _read(path, select)
    streams = _streams(rec, roles, options.mapping)
    if options.label_topic is not None:
        segments = _label_segments(_labels(rec, roles["label"]))
        _warn_unlabelled_start(path, segments, options.slot_period_s)
    elif csv_rows is not None and options.segments is not None:
        segments = _segments_for(path, csv_rows, n_bags, options.segments)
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


def import_bags(paths: Sequence[str | Path], options: BagOptions | None = None) -> Dataset:
    """Read ROS bags and MCAP files into one Dataset (see docs/data-format.md)."""
    options = options or BagOptions()
    bags = [Path(p) for p in paths]
    if not bags:
        raise DataError(None, "no bags given")
    if len({p.resolve() for p in bags}) != len(bags):  # resolve: "a/../a", symbolic links
        raise DataError(None, f"a bag is given more than once: {[str(p) for p in bags]}")
    csv_rows = read_segments(options.segments) if options.segments is not None else None
    if csv_rows is not None and options.segments is not None:
        _check_bag_column(bags, csv_rows, options.segments)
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


def _segmentation(options: BagOptions) -> str:
    if options.label_topic is not None:
        return f"label topic {options.label_topic}"
    if options.segments is not None:
        return f"segments file {options.segments}"
    return "one episode per bag"
