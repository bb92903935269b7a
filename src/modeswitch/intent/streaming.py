"""Slot-by-slot inference for many streams at once, at a constant cost per slot.

Each causal convolution keeps the last (kernel - 1) * dilation inputs of its stream; the global
average pooling is a running float64 sum and a count. An update is a handful of small matrix
products, independent of how many slots the stream has seen, compiled into one call
(``intent/stream_kernels.py``): for one stream it is several times faster than a torch call or
the same products as numpy calls.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from modeswitch.errors import ModeswitchError, renamed_names
from modeswitch.intent.inputs import step_streams, stream_selection
from modeswitch.intent.stream_kernels import fcn_step


@dataclass(frozen=True)
class StreamWeights:
    """The network as plain float32 arrays, in the layout the streaming update uses."""

    mean: np.ndarray  # (channels,)
    scale: np.ndarray  # (channels,) 1 / std
    conv_w: tuple[np.ndarray, ...]  # each (kernel * in, out): tap-major rows
    conv_b: tuple[np.ndarray, ...]
    kernels: tuple[int, ...]
    dilations: tuple[int, ...]
    dense_w: np.ndarray  # (filters, units)
    dense_b: np.ndarray
    head_w: np.ndarray  # (units, classes)
    head_b: np.ndarray
    negative_slope: float
    recent_window: int = 0


class StreamingRecogniser:
    """L(t) for ``n_streams`` independent streams, one slot of each per ``update`` call."""

    def __init__(self, weights: StreamWeights, n_streams: int) -> None:
        if int(n_streams) < 1:
            raise ModeswitchError(f"n_streams must be >= 1, got {n_streams}")
        self._w = weights
        self.n_streams = int(n_streams)
        self.n_channels = int(weights.mean.shape[0])
        self._layers, self._weights, window_size = _packed_layers(weights, self.n_channels)
        self._windows = np.zeros((self.n_streams, window_size), dtype=np.float32)
        self._positions = np.zeros(len(self._layers), dtype=np.int64)
        filters = int(weights.conv_b[-1].shape[0])
        self._sum = np.zeros((self.n_streams, filters), dtype=np.float64)
        self._count = np.zeros(self.n_streams, dtype=np.int64)
        # The last W features of every stream and their sum, for the recent-window mean. Every
        # update feeds all streams one slot, so one ring position serves them all; a reset
        # stream's zeroed entries subtract nothing until they are overwritten.
        self._ring = np.zeros((weights.recent_window, self.n_streams, filters))
        self._ring_position = np.zeros(1, dtype=np.int64)
        self._recent_sum = np.zeros((self.n_streams, filters), dtype=np.float64)
        w = weights
        # fcn_step's arguments between the slot and the output: the same arrays every slot
        self.kernel_state = (
            w.mean, w.scale, self._layers, self._weights, self._windows, self._positions,
            self._sum, self._count, self._ring, self._ring_position, self._recent_sum, w.dense_w,
            w.dense_b, w.head_w, w.head_b, float(w.negative_slope),
        )  # fmt: skip

    @property
    def slots_seen(self) -> np.ndarray:
        """How many slots each stream has received since its last reset."""
        return self._count.copy()

    def reset(self, stream_index: Any = None) -> None:
        """Forget the history of one stream, a list of streams, or (None) all of them."""
        index = stream_selection(stream_index, self.n_streams)
        self._windows[index] = 0.0
        self._sum[index] = 0.0
        self._count[index] = 0
        self._ring[:, index] = 0.0
        self._recent_sum[index] = 0.0

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        classes = self._w.head_b.shape[0]
        return step_streams(
            fcn_step, k_t, self.n_streams, self.n_channels, classes, self.kernel_state
        )


def _packed_layers(weights: StreamWeights, n_channels: int) -> tuple[np.ndarray, np.ndarray, int]:
    """The convolution layers for ``fcn_step``: a table of (kernel, dilation, in, out, weight
    offset, bias offset, window offset) rows, every weight and bias in one float32 array, and
    the size of one stream's windows."""
    rows, blocks = [], []
    at, window_at, width_in = 0, 0, n_channels
    for cw, cb, k, d in zip(
        weights.conv_w, weights.conv_b, weights.kernels, weights.dilations, strict=True
    ):
        width_out = int(cb.shape[0])
        rows.append((k, d, width_in, width_out, at, at + cw.size, window_at))
        blocks += [cw.ravel(), cb]
        at += cw.size + cb.size
        window_at += 2 * ((k - 1) * d + 1) * width_in  # a ring: see fcn_step
        width_in = width_out
    table = np.array(rows, dtype=np.int64)
    return table, np.concatenate(blocks).astype(np.float32), window_at


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"StreamingRecognizer": "StreamingRecogniser"})
