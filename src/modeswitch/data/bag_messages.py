"""Topics and messages of the bag importer: which topic plays which role, and the messages of
each as arrays of times and fields (``Series``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.data.bag_mapping import (
    MESSAGE_TYPES,
    SECTIONS,
    ChannelMapping,
    JointStateSource,
    WrenchSource,
)
from modeswitch.data.bag_reading import Recording, Select
from modeswitch.data.format import FLOAT32_MAX
from modeswitch.errors import DataError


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
    expected = MESSAGE_TYPES[role]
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


def topic_selector(
    path: Path, mapping: ChannelMapping, label_topic: str | None
) -> tuple[Select, dict]:
    """A topic selector for the reader; fills ``roles`` (role -> topic) when called."""
    roles: dict[str, str] = {}
    wanted = {
        name: source.topic for name in SECTIONS if (source := getattr(mapping, name)) is not None
    }
    if label_topic is not None:
        wanted["label"] = label_topic

    def select(topics: dict[str, str]) -> dict[str, str]:
        for role, topic in wanted.items():
            roles[role] = _resolve(path, topics, role, topic)
        return {topic: MESSAGE_TYPES[role] for role, topic in sorted(roles.items())}

    return select, roles


@dataclass(frozen=True)
class Series:
    """One topic's samples: times (s, from the bag's start) and fields, (messages, n) each."""

    topic: str
    t: np.ndarray
    values: dict[str, np.ndarray]


def _stamp_ns(message: Any) -> int:
    stamp = message.header.stamp
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def _times(rec: Recording, topic: str, time: str) -> np.ndarray:
    entries = rec.messages[topic]
    if len(entries) < 2:
        raise DataError(
            rec.path, f"topic {topic!r} has {counted(len(entries), 'message')}; expected at least 2"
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


def check_series_values(rec: Recording, series: Series) -> None:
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


def joint_series(rec: Recording, topic: str, source: JointStateSource, time: str) -> Series:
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
    return Series(topic, t, values)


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


def wrench_series(rec: Recording, topic: str, source: WrenchSource, time: str) -> Series:
    """The fields (force, torque) the mapping uses."""
    t = _times(rec, topic, time)
    wrenches = [m.wrench for _, m in rec.messages[topic]]
    used = [name for name in ("force", "torque") if getattr(source, name)]
    return Series(
        topic, t, {name: np.array([_vector(getattr(w, name)) for w in wrenches]) for name in used}
    )


def pose_series(rec: Recording, topic: str, time: str) -> Series:
    t = _times(rec, topic, time)
    position = np.array([_vector(m.pose.position) for _, m in rec.messages[topic]])
    return Series(topic, t, {"position": position})


def label_messages(rec: Recording, topic: str) -> list[tuple[float, str]]:
    labels = [((ns - rec.start_ns) / 1e9, str(m.data).strip()) for ns, m in rec.messages[topic]]
    if not any(label for _, label in labels):
        raise DataError(rec.path, f"the label topic {topic!r} carries no non-empty label")
    return labels


def counted(n: int, noun: str) -> str:
    return f"a {noun}" if n == 1 else f"{'no' if n == 0 else n} {noun}s"
