"""The feature recogniser's per-slot step as a torch module, for ONNX export
(``intent/onnx_export.py``): the same arithmetic as ``RocketStream.update``, with the state
explicit and per session, so that zeroing a session's rows restarts it.

State: the last ``reach`` slots of the views as a float64 shift register (zeros before the
first slot: the "zero" padding; with "edge" padding the first slot fills it), the pooled sums
per (gate, pooling, class) column, and the slot count. Unlike the compiled stream, which
follows only the indicators that flipped, the graph sums every indicator's coefficients each
slot (one matrix product): the same sums in another order (~1e-15).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from modeswitch.intent.rocket import RocketModel
from modeswitch.intent.rocket_features import KERNEL_LENGTH, TRIPLES, causal_lags


def rocket_state_layout(model: RocketModel) -> list[dict[str, Any]]:
    """The step's state tensors, in graph input order: name, dtype, per-session shape."""
    f = model.features
    columns = int(np.prod(model.intercept.shape)) * len(f.pooling)
    return [
        {"name": "rocket_window", "dtype": "float64", "shape": [f.reach, len(f.views)]},
        {"name": "rocket_pooled", "dtype": "float64", "shape": [columns]},
        {"name": "rocket_count", "dtype": "int64", "shape": []},
    ]


class RocketStep(nn.Module):
    """One ``RocketStream.update`` for every session as a pure function of the state."""

    def __init__(self, model: RocketModel, mean: np.ndarray, std: np.ndarray) -> None:
        super().__init__()
        f = model.features
        n_gates, n_classes = model.intercept.shape

        def constant(name: str, array: np.ndarray, dtype: Any = np.float64) -> None:
            self.register_buffer(name, torch.from_numpy(np.array(array, dtype=dtype)))

        constant("mean", mean, np.float32)
        constant("std", std, np.float32)
        constant("views", f.views)
        # the window's rows of every tap, dilation-major (row reach - 1 is the newest slot)
        lags = np.concatenate([causal_lags(int(d)) for d in f.dilations])
        constant("rows", f.reach - 1 - lags, np.int64)
        constant("triples", TRIPLES, np.int64)
        constant("biases", f.biases)
        constant("coef", model.indicator_coef())  # float32 values, summed in float64
        for name, values in model.column_pooling().items():
            constant(name, values)
        constant("intercept", model.intercept)
        constant("elapsed", model.elapsed_coef())
        constant("gate_table", model.gate_table())
        self.zero_past = f.padding == "zero"
        self.shape = (n_gates, len(f.pooling), n_classes)
        self.n_dilations = len(f.dilations)

    def forward(
        self, k_t: torch.Tensor, window: torch.Tensor, pooled: torch.Tensor, count: torch.Tensor
    ) -> tuple[torch.Tensor, ...]:
        n = k_t.shape[0]
        x = ((k_t - self.mean) / self.std).double()
        views = torch.zeros(n, self.views.shape[0], dtype=torch.float64)
        for c in range(self.views.shape[1]):  # channel by channel, as the batch features
            views = views + self.views[:, c] * x[:, c : c + 1]
        if not self.zero_past:  # a fresh session's past is its first slot
            fresh = (count == 0)[:, None, None]
            window = torch.where(fresh, views[:, None, :].expand_as(window), window)
        window = torch.cat([window[:, 1:], views[:, None]], dim=1)
        taps = window[:, self.rows].reshape(n, self.n_dilations, KERNEL_LENGTH, -1)
        everything = taps[:, :, 0]
        for j in range(1, KERNEL_LENGTH):
            everything = everything + taps[:, :, j]
        t = self.triples
        picked = taps[:, :, t[:, 0]] + taps[:, :, t[:, 1]] + taps[:, :, t[:, 2]]
        value = (3.0 * picked - everything[:, :, None]).reshape(n, -1)
        indicators = (value[:, :, None] > self.biases).reshape(n, -1).double()
        pooled = pooled * self.decay + self.gain * (indicators @ self.coef)
        count = count + 1
        slots = count.double()[:, None]
        weighted = ((self.scale + self.is_mean / slots) * pooled).reshape(n, *self.shape)
        logits = self.intercept + slots[:, :, None] * self.elapsed + weighted.sum(dim=2)
        gates = self.gate_table[torch.clamp(count, max=self.gate_table.shape[0] - 1)]
        blended = (gates[:, :, None] * logits).sum(dim=1)
        return torch.softmax(blended, dim=1).float(), window, pooled, count


class EnsembleStep(nn.Module):
    """The mean of the network's and the feature recogniser's steps; the state is the
    network's tensors, then the feature recogniser's."""

    def __init__(self, network: nn.Module, rocket: RocketStep, n_network_state: int) -> None:
        super().__init__()
        self.network, self.rocket, self.split = network, rocket, n_network_state

    def forward(self, k_t: torch.Tensor, *state: torch.Tensor) -> tuple[torch.Tensor, ...]:
        first = self.network(k_t, *state[: self.split])
        second = self.rocket(k_t, *state[self.split :])
        return ((first[0] + second[0]) * 0.5, *first[1:], *second[1:])
