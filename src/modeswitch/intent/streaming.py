"""Slot-by-slot inference for many streams at once, at a constant cost per slot.

Each causal convolution keeps the last (kernel - 1) * dilation inputs of its stream; the global
average pooling is a running float64 sum and a count. An update is a handful of small matrix
products, independent of how many slots the stream has seen. Pure numpy: for one stream it is
several times faster than a torch call.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from modeswitch.errors import ModeswitchError, renamed_names
from modeswitch.intent.inputs import check_slot, stream_selection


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
        widths = [self.n_channels] + [int(b.shape[0]) for b in weights.conv_b]
        self._windows = [
            np.zeros((self.n_streams, (k - 1) * d + 1, widths[i]), dtype=np.float32)
            for i, (k, d) in enumerate(zip(weights.kernels, weights.dilations, strict=True))
        ]
        self._sum = np.zeros((self.n_streams, widths[-1]), dtype=np.float64)
        self._count = np.zeros(self.n_streams, dtype=np.int64)
        # The last W features of every stream and their sum, for the recent-window mean. Every
        # update feeds all streams one slot, so one ring position serves them all; a reset
        # stream's zeroed entries subtract nothing until they are overwritten.
        self._ring = np.zeros((weights.recent_window, self.n_streams, widths[-1]))
        self._ring_position = 0
        self._recent_sum = np.zeros((self.n_streams, widths[-1]), dtype=np.float64)
        self._pooled = np.zeros((self.n_streams, weights.dense_w.shape[0]), dtype=np.float32)

    @property
    def slots_seen(self) -> np.ndarray:
        """How many slots each stream has received since its last reset."""
        return self._count.copy()

    def reset(self, stream_index: Any = None) -> None:
        """Forget the history of one stream, a list of streams, or (None) all of them."""
        index = stream_selection(stream_index, self.n_streams)
        for window in self._windows:
            window[index] = 0.0
        self._sum[index] = 0.0
        self._count[index] = 0
        self._ring[:, index] = 0.0
        self._recent_sum[index] = 0.0

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        w = self._w
        h = (check_slot(k_t, self.n_streams, self.n_channels) - w.mean) * w.scale
        for window, cw, cb, d in zip(self._windows, w.conv_w, w.conv_b, w.dilations, strict=True):
            window[:, :-1] = window[:, 1:]
            window[:, -1] = h
            taps = window if d == 1 else window[:, ::d]
            h = taps.reshape(self.n_streams, -1) @ cw
            h += cb
            h = np.maximum(h, w.negative_slope * h)
        self._sum += h
        self._count += 1
        pooled, filters = self._pooled, h.shape[1]
        np.divide(self._sum, self._count[:, None], out=pooled[:, :filters], casting="same_kind")
        if w.recent_window:
            self._recent_mean(h, out=pooled[:, filters:])
        z = pooled @ w.dense_w
        z += w.dense_b
        z = np.maximum(z, w.negative_slope * z)
        logits = z @ w.head_w
        logits += w.head_b
        logits -= logits.max(axis=1, keepdims=True)
        np.exp(logits, out=logits)
        logits /= logits.sum(axis=1, keepdims=True)
        return logits

    def _recent_mean(self, h: np.ndarray, out: np.ndarray) -> None:
        """Mean of each stream's last W features (all of them while fewer were seen)."""
        window = self._w.recent_window
        oldest = self._ring[self._ring_position]
        self._recent_sum += h
        self._recent_sum -= oldest
        oldest[:] = h
        self._ring_position = (self._ring_position + 1) % window
        np.divide(
            self._recent_sum, np.minimum(self._count, window)[:, None], out=out, casting="same_kind"
        )


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"StreamingRecognizer": "StreamingRecogniser"})
