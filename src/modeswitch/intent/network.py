"""The causal fully convolutional network (FCN family) behind the intention recogniser.

Causal convolutions (left padding only) make the feature at slot t depend on slots <= t, and the
global average pooling of the prefix ending at t is the running mean of the features up to t. So
one forward pass over a whole episode yields the class logits for every prefix length at once.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from modeswitch.errors import ConfigError
from modeswitch.typed_fields import is_whole

# Bounds far above any sensible network, so that a typo fails here and not in the allocator.
MAX_WINDOW = 100_000
MAX_WIDTH = 4096
MAX_PARAMETERS = 50_000_000  # 200 MB of float32 weights


@dataclass(frozen=True)
class FCNConfig:
    """The network's settings (paper: 128 filters, LeakyReLU, GAP, two dense layers); with the
    data's sizes they make its ``Architecture``."""

    filters: int = 128  # per convolution layer
    kernel_sizes: tuple[int, ...] = (8, 5, 3)  # one per convolution layer
    dilations: tuple[int, ...] = (1, 1, 1)  # one per convolution layer
    dense_units: int = 128  # of the hidden dense layer
    negative_slope: float = 0.01  # LeakyReLU
    recent_window: int = 16  # also pool the features of the last W slots (0: global mean only)

    def __post_init__(self) -> None:
        object.__setattr__(self, "kernel_sizes", whole_numbers("kernel_sizes", self.kernel_sizes))
        object.__setattr__(self, "dilations", whole_numbers("dilations", self.dilations))
        self.architecture(1, 2)  # the checks at the door

    def architecture(self, n_channels: int, n_classes: int) -> Architecture:
        return Architecture(n_channels, n_classes, **asdict(self))


def whole_numbers(name: str, values: Any) -> tuple[int, ...]:
    """``values`` as ints, each a whole number already (not 8.7, not True, not text)."""
    if isinstance(values, str | bytes) or not isinstance(values, list | tuple):
        raise ConfigError(f"{name} must be a list of whole numbers, got {values!r}")
    if not all(is_whole(v) for v in values):
        raise ConfigError(f"{name} must be whole numbers, got {list(values)!r}")
    return tuple(int(v) for v in values)


@dataclass(frozen=True)
class Architecture:
    """Everything needed to rebuild the network (stored in the model file)."""

    n_channels: int
    n_classes: int
    filters: int = FCNConfig.filters
    kernel_sizes: tuple[int, ...] = FCNConfig.kernel_sizes
    dilations: tuple[int, ...] = FCNConfig.dilations
    dense_units: int = FCNConfig.dense_units
    negative_slope: float = FCNConfig.negative_slope
    recent_window: int = FCNConfig.recent_window

    def __post_init__(self) -> None:
        object.__setattr__(self, "kernel_sizes", whole_numbers("kernel_sizes", self.kernel_sizes))
        object.__setattr__(self, "dilations", whole_numbers("dilations", self.dilations))
        for name in ("n_channels", "n_classes", "filters", "dense_units", "recent_window"):
            if not is_whole(getattr(self, name)):
                raise ConfigError(f"{name} must be a whole number, got {getattr(self, name)!r}")
        if self.n_channels < 1 or self.n_classes < 2:
            raise ConfigError(
                f"need at least 1 channel and 2 classes, got {self.n_channels} "
                f"channels and {self.n_classes} classes"
            )
        if not self.kernel_sizes or len(self.kernel_sizes) != len(self.dilations):
            raise ConfigError(
                f"kernel_sizes {self.kernel_sizes} and dilations {self.dilations} "
                "must be non-empty and of equal length"
            )
        if min(self.kernel_sizes) < 1 or min(self.dilations) < 1:
            raise ConfigError("kernel sizes and dilations must be >= 1")
        if self.filters < 1 or self.dense_units < 1:
            raise ConfigError("filters and dense_units must be >= 1")
        if not 0 <= self.recent_window <= MAX_WINDOW:
            raise ConfigError(
                f"recent_window must be in [0, {MAX_WINDOW}] slots (0: global pooling only), "
                f"got {self.recent_window}"
            )
        if max(self.filters, self.dense_units, *self.kernel_sizes, *self.dilations) > MAX_WIDTH:
            raise ConfigError(
                f"filters, dense_units, kernel sizes and dilations must be at most {MAX_WIDTH}"
            )
        if not 0.0 <= self.negative_slope < 1.0:
            raise ConfigError(f"negative_slope must be in [0, 1), got {self.negative_slope}")
        if self.parameter_count() > MAX_PARAMETERS:
            raise ConfigError(
                f"the network would have {self.parameter_count():.3g} parameters, more than "
                f"{MAX_PARAMETERS:.0e}: fewer filters or shorter kernels"
            )

    def parameter_count(self) -> int:
        widths = [self.n_channels] + [self.filters] * len(self.kernel_sizes)
        convs = sum((widths[i] * k + 1) * self.filters for i, k in enumerate(self.kernel_sizes))
        return (
            convs
            + (self.pooled_width + 1) * self.dense_units
            + (self.dense_units + 1) * self.n_classes
        )

    @property
    def pooled_width(self) -> int:
        return self.filters * (2 if self.recent_window else 1)

    @property
    def receptive_field(self) -> int:
        return 1 + sum((k - 1) * d for k, d in zip(self.kernel_sizes, self.dilations, strict=True))


class CausalFCN(nn.Module):
    """Causal conv layers + LeakyReLU, running-mean pooling, two dense layers.

    With ``recent_window`` W > 0 the dense layers also see the mean of the features over the
    last W slots (all slots while fewer have been seen), next to the global mean: an event in
    the latest slots then weighs 1/W, not 1/t, of what the dense layers read.

    ``forward`` maps normalised inputs (batch, channels, time) to logits (batch, time, classes):
    the logits at index t classify the prefix of t + 1 slots. Softmax is applied by the caller
    (cross-entropy on logits in training, softmax at inference).
    """

    def __init__(self, arch: Architecture) -> None:
        super().__init__()
        self.arch = arch
        widths = [arch.n_channels] + [arch.filters] * len(arch.kernel_sizes)
        self.convs = nn.ModuleList(
            nn.Conv1d(widths[i], widths[i + 1], k, dilation=d)
            for i, (k, d) in enumerate(zip(arch.kernel_sizes, arch.dilations, strict=True))
        )
        self.dense = nn.Linear(arch.pooled_width, arch.dense_units)
        self.head = nn.Linear(arch.dense_units, arch.n_classes)

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Per-slot conv features (batch, filters, time), each depending only on the past."""
        h = x
        for conv in self.convs:
            left = (conv.kernel_size[0] - 1) * conv.dilation[0]
            h = F.leaky_relu(conv(F.pad(h, (left, 0))), self.arch.negative_slope)
        return h

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h = self.features(x)
        # float64 running sum: the streaming recogniser accumulates the same way, so both agree
        count = torch.arange(1, h.shape[2] + 1, device=h.device, dtype=torch.float64)
        running = torch.cumsum(h.double(), dim=2)
        pooled = running / count
        window = self.arch.recent_window
        if window:
            earlier = F.pad(running, (window, 0))[:, :, : running.shape[2]]
            recent = (running - earlier) / torch.clamp(count, max=window)
            pooled = torch.cat([pooled, recent], dim=1)
        pooled = pooled.to(h.dtype).transpose(1, 2)
        z = F.leaky_relu(self.dense(pooled), self.arch.negative_slope)
        return self.head(z)
