"""The intention recogniser's settings, one block per concern: ``IntentConfig(method,
network=FCNConfig(...), training=TrainingConfig(...), rocket=RocketConfig(...))``.

Model files store them nested (``to_dict``); files written before the blocks existed store one
flat list of fields, which ``from_dict`` still reads (each flat name goes to the block that has
it; ``min_prefix_fraction`` fed both the network's training and the feature recogniser's).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from modeswitch.errors import ConfigError
from modeswitch.intent.network import Architecture, FCNConfig
from modeswitch.intent.rocket_features import RocketConfig
from modeswitch.intent.train import TrainingConfig

METHODS = ("fcn", "rocket", "ensemble")
BLOCKS: dict[str, type] = {"network": FCNConfig, "training": TrainingConfig, "rocket": RocketConfig}
# Fields added after format version 1 was first written: flat files without them were trained so.
_FLAT_FIELDS_BEFORE_THEY_EXISTED = {
    "recent_window": 0,
    "lr_patience": 0,
    "lr_factor": 0.5,
    "prefix_weight_power": 0.0,
    "weight_ema": 0.0,
    "method": "fcn",
}
# The flat names whose block field is named otherwise.
_FLAT_ALIASES = {
    "min_prefix_fraction": ("training.min_prefix_fraction", "rocket.rocket_min_prefix_fraction")
}


class IntentConfigError(ConfigError):
    """An invalid hyper-parameter."""


@dataclass(frozen=True)
class IntentConfig:
    """``method``: ``"ensemble"`` (the default: the paper's causal CNN and the streaming
    MiniRocket-style feature recogniser, probabilities averaged; the most accurate of the three
    on the open benchmark's real recordings), ``"fcn"`` (the CNN alone, as the paper) or
    ``"rocket"`` (the feature recogniser alone: fits in seconds); each block holds the
    settings of one part, validated when it is built. Model files and flat settings written
    before the choice existed are the FCN's."""

    method: str = "ensemble"
    network: FCNConfig = field(default_factory=FCNConfig)
    training: TrainingConfig = field(default_factory=TrainingConfig)
    rocket: RocketConfig = field(default_factory=RocketConfig)

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise IntentConfigError(
                f"invalid intent hyper-parameter: method must be one of {list(METHODS)}, "
                f"got {self.method!r}"
            )
        for name, cls in BLOCKS.items():
            if not isinstance(getattr(self, name), cls):
                raise IntentConfigError(
                    f"IntentConfig.{name} must be a {cls.__name__}, "
                    f"got {type(getattr(self, name)).__name__}"
                )

    @property
    def uses_fcn(self) -> bool:
        return self.method in ("fcn", "ensemble")

    @property
    def uses_rocket(self) -> bool:
        return self.method in ("rocket", "ensemble")

    def architecture(self, n_channels: int, n_classes: int) -> Architecture:
        return self.network.architecture(n_channels, n_classes)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: the method and one object per block (tuples as lists)."""
        out: dict[str, Any] = {"method": self.method}
        for name in BLOCKS:
            block = dataclasses.asdict(getattr(self, name))
            out[name] = {k: list(v) if isinstance(v, tuple) else v for k, v in block.items()}
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> IntentConfig:
        """The nested form of ``to_dict``, or the flat one of files before the blocks."""
        flat = set(values) - {"method", *BLOCKS}
        if flat:
            return cls._from_nested(_nest({**_FLAT_FIELDS_BEFORE_THEY_EXISTED, **values}))
        return cls._from_nested(values)

    @classmethod
    def _from_nested(cls, values: dict[str, Any]) -> IntentConfig:
        unknown = sorted(set(values) - {"method", *BLOCKS})
        if unknown:
            raise IntentConfigError(f"unknown intent hyper-parameter(s) {unknown}")
        blocks = {}
        for name, block in BLOCKS.items():
            given = values.get(name, {})
            if not isinstance(given, dict):
                raise IntentConfigError(f"intent setting {name!r} must be an object")
            known = {f.name for f in dataclasses.fields(block)}
            if set(given) - known:
                raise IntentConfigError(
                    f"unknown intent hyper-parameter(s) {sorted(set(given) - known)} in "
                    f"{name!r}; known: {sorted(known)}"
                )
            try:
                blocks[name] = block(**given)
            except (TypeError, ValueError) as exc:
                raise IntentConfigError(f"invalid intent hyper-parameter: {exc}") from None
        return cls(method=values.get("method", "fcn"), **blocks)


def config_from_flat(**values: Any) -> IntentConfig:
    """The settings from the flat keyword arguments of ``IntentParams`` before #18, with its
    defaults (the blocks' own): ``IntentParams(filters=8, max_epochs=3)`` still works."""
    return IntentConfig._from_nested(_nest(values))


def _nest(flat: dict[str, Any]) -> dict[str, Any]:
    """Flat settings (the blocks' fields by name), as blocks."""
    values = dict(flat)
    out: dict[str, Any] = {"method": values.pop("method", "fcn")}
    owners = {
        f.name: (f"{name}.{f.name}",)
        for name, block in BLOCKS.items()
        for f in dataclasses.fields(block)
    }
    owners.update(_FLAT_ALIASES)
    unknown = sorted(set(values) - set(owners))
    if unknown:
        raise IntentConfigError(f"unknown intent hyper-parameter(s) {unknown}")
    for key, value in values.items():
        for target in owners[key]:
            block, name = target.split(".")
            out.setdefault(block, {})[name] = value
    return out
