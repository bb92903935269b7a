"""Reading one recording for the bag importer: rosbag2 folders, ROS 1 bags, plain MCAP files.

rosbags reads bag folders and ROS 1 bags, the ``mcap`` package reads plain MCAP files (with
rosbags' type system decoding their CDR messages); both are the optional extra ``ros``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from modeswitch.errors import DataError, ModeswitchError

BAG_SUFFIXES = (".bag", ".mcap", ".db3")
_KIND_NAMES = {"rosbag2": "a rosbag2 recording", "rosbag1": "a ROS 1 bag", "mcap": "an MCAP file"}
_INSTALL = "reading ROS bags and MCAP files needs the extra 'ros': pip install 'modeswitch[ros]'"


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
class Recording:
    path: Path
    topics: dict[str, str]  # topic -> message type
    start_ns: int  # the bag's first message, any topic
    messages: dict[str, list[tuple[int, Any]]]  # topic -> (log time ns, message), in bag order


# (topic -> message type, "" where a channel has no schema) -> the topics to read, each with the
# message type it is decoded as
Select = Callable[[dict[str, str]], dict[str, str]]


def read_recording(path: Path, select: Select) -> Recording:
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


def _read_rosbags(path: Path, select: Select) -> Recording:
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
    return Recording(path, topics, start, messages)


def _read_mcap(path: Path, select: Select) -> Recording:
    with path.open("rb") as stream:
        topics, schemas, start, linear = _mcap_index(stream)
        wanted = select(topics)
        decode = _mcap_decoders(path, {t: schemas[t] for t in wanted}, wanted)
        messages: dict[str, list[tuple[int, Any]]] = {topic: [] for topic in wanted}
        reader = _mcap_reader(stream, linear)
        for _, channel, message in reader.iter_messages(topics=list(wanted), log_time_order=False):
            messages[channel.topic].append((message.log_time, decode[channel.topic](message.data)))
    return Recording(path, topics, start, messages)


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
