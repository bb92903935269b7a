"""The channel mapping of the bag importer: which topics and fields become which channels.

A small TOML file (``load_mapping``); the default reads a bag's only ``JointState`` and only
``WrenchStamped`` topic as the 27 Panda channels. See docs/data-format.md, "ROS 2 bags and MCAP".
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from modeswitch.data.format import PANDA_CHANNELS
from modeswitch.errors import DataError

JOINT_STATE = "sensor_msgs/msg/JointState"
WRENCH = "geometry_msgs/msg/WrenchStamped"
POSE = "geometry_msgs/msg/PoseStamped"
LABEL = "std_msgs/msg/String"
PANDA_JOINTS: tuple[str, ...] = tuple(f"panda_joint{i}" for i in range(1, 8))
TIME_SOURCES = ("header", "log")
_UNITS = {
    "position": "rad",
    "velocity": "rad/s",
    "acceleration": "rad/s^2",
    "force": "N",
    "torque": "N*m",
}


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


SECTIONS: dict[str, type[JointStateSource | WrenchSource | PoseSource]] = {
    "joint_state": JointStateSource,
    "wrench": WrenchSource,
    "pose": PoseSource,
}
MESSAGE_TYPES = {"joint_state": JOINT_STATE, "wrench": WRENCH, "pose": POSE, "label": LABEL}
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
    allowed = ("time", *SECTIONS)
    for key in data:
        if key not in allowed:
            raise DataError(path, f"unknown key; expected one of {list(allowed)}", field=key)
    time = data.get("time", "header")
    if time not in TIME_SOURCES:
        raise DataError(path, f"{time!r}, expected one of {list(TIME_SOURCES)}", field="time")
    sources = {name: _source(name, data[name], path) for name in SECTIONS if name in data}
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
    cls = SECTIONS[section]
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
