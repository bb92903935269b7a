"""The paper's two trajectory-level predictor networks (its hyper-parameter table).

Both read a sequence of ``prefix_points`` steps: the observed prefix resampled to
``prefix_points - recent_slots`` points followed by its last ``recent_slots`` slots at full
resolution. Each step carries each channel twice (relative to the last observed value in units
of its typical within-episode range, and z-scored), the one-hot task label and four
features (observed phase, observed length and remaining length in mean-episode units, and a
flag marking the full-resolution steps). They output the remainder
at ``output_points`` phases of the remaining time, as normalised offsets from the last observed
value: shape (batch, channels, output_points).
"""

from __future__ import annotations

import torch
from torch import nn

N_HORIZON_FEATURES = 4  # observed phase, observed length, remaining length, detail-step flag


class LSTMPredictorNet(nn.Module):
    """One LSTM layer of 128 cells (tanh), its last hidden state read out by a linear layer."""

    def __init__(
        self, n_channels: int, n_classes: int, output_points: int, hidden: int = 128
    ) -> None:
        super().__init__()
        self.n_channels, self.output_points = n_channels, output_points
        self.lstm = nn.LSTM(
            2 * n_channels + n_classes + N_HORIZON_FEATURES, hidden, num_layers=1, batch_first=True
        )
        self.readout = nn.Linear(hidden, n_channels * output_points)

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        """steps: (batch, prefix_points, features) -> (batch, channels, output_points)."""
        _, (h, _) = self.lstm(steps)
        return self.readout(h[-1]).view(-1, self.n_channels, self.output_points)


class CNNPredictorNet(nn.Module):
    """One convolution layer of 128 filters (ReLU) over the prefix, flattened, read out linearly."""

    def __init__(
        self,
        n_channels: int,
        n_classes: int,
        output_points: int,
        prefix_points: int,
        filters: int = 128,
        kernel_size: int = 5,
    ) -> None:
        super().__init__()
        self.n_channels, self.output_points = n_channels, output_points
        self.conv = nn.Conv1d(
            2 * n_channels + n_classes + N_HORIZON_FEATURES,
            filters,
            kernel_size,
            padding=kernel_size // 2,
        )
        self.readout = nn.Linear(filters * prefix_points, n_channels * output_points)

    def forward(self, steps: torch.Tensor) -> torch.Tensor:
        """steps: (batch, prefix_points, features) -> (batch, channels, output_points)."""
        features = torch.relu(self.conv(steps.transpose(1, 2)))
        return self.readout(features.flatten(1)).view(-1, self.n_channels, self.output_points)


def build_network(
    arch: str,
    n_channels: int,
    n_classes: int,
    output_points: int,
    prefix_points: int,
    hidden: int,
    kernel_size: int,
) -> nn.Module:
    if arch == "lstm":
        return LSTMPredictorNet(n_channels, n_classes, output_points, hidden)
    if arch == "cnn":
        return CNNPredictorNet(
            n_channels, n_classes, output_points, prefix_points, hidden, kernel_size
        )
    raise ValueError(f"arch must be 'lstm' or 'cnn', got {arch!r}")
