"""Slot-by-slot inference of the feature recogniser and its tensors in a model file."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from modeswitch.errors import ModeswitchError
from modeswitch.intent.inputs import check_slot, stream_selection
from modeswitch.intent.rocket import RocketModel, softmax
from modeswitch.intent.rocket_features import (
    KERNEL_LENGTH,
    N_KERNELS,
    PADDINGS,
    POOLINGS,
    WEIGHTS,
    RocketFeatures,
    causal_lags,
)


# ------------------------------------------------------------------------------- streaming
class RocketStream:
    """L(t) of the feature recogniser for ``n_streams`` streams, one slot each per update."""

    def __init__(
        self, model: RocketModel, mean: np.ndarray, std: np.ndarray, n_streams: int
    ) -> None:
        if int(n_streams) < 1:
            raise ModeswitchError(f"n_streams must be >= 1, got {n_streams}")
        f = model.features
        self.n_streams = int(n_streams)
        self.n_channels = int(f.views.shape[1])
        self._mean, self._std = mean.astype(np.float32), std.astype(np.float32)
        self._views_t = np.ascontiguousarray(f.views.T)
        self._reach = f.reach
        # Every value is written at p and p + reach, so the last `reach` slots are always one
        # contiguous run ending at p + reach; tap rows are fixed offsets back from there.
        self._buffer = np.zeros((self.n_streams, 2 * self._reach, len(f.views)))
        self._position = 0
        lags = np.concatenate([causal_lags(int(d)) for d in f.dilations])  # dilation-major
        # the buffer rows of every tap, for each write position p (newest slot at p + reach)
        self._rows = np.arange(self._reach)[:, None] + self._reach - lags[None, :]
        self._n_dilations = len(f.dilations)
        self._biases = f.biases
        n_gates, k = model.intercept.shape
        self._coef = model.indicator_coef()  # (F, gates * poolings * classes)
        self._intercept = model.intercept
        self._elapsed = model.elapsed_coef()
        # the gates' weights by elapsed slots; from the reference length on they stay put
        self._gate_table = f.gate_weights(np.arange(f.reference_length + 1))
        recent = np.array([name == "recent" for name in f.pooling])
        self._decay = np.where(recent, 1.0 - f.ema_rate, 1.0)[:, None]
        self._gain = np.where(recent, f.ema_rate, 1.0)[:, None]  # (poolings, 1)
        # each pooling's pooled contributions are scaled by 1/t ("mean"), 1/L ("sum") or 1
        self._scale = np.array(
            [
                1.0 / f.reference_length if n == "sum" else 0.0 if n == "mean" else 1.0
                for n in f.pooling
            ]
        )
        self._is_mean = np.array([name == "mean" for name in f.pooling], dtype=np.float64)
        self._has_mean = bool(self._is_mean.any())
        self._pooled = np.zeros((self.n_streams, n_gates, len(f.pooling), k))
        self._count = np.zeros(self.n_streams, dtype=np.int64)
        self._fresh = True  # some stream has seen no slot since its reset
        self._zero_past = f.padding == "zero"

    @property
    def slots_seen(self) -> np.ndarray:
        return self._count.copy()

    def reset(self, stream_index: Any = None) -> None:
        index = stream_selection(stream_index, self.n_streams)
        self._pooled[index] = 0.0
        self._count[index] = 0
        self._fresh = True

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        x = check_slot(k_t, self.n_streams, self.n_channels)
        self._write(((x - self._mean) / self._std).astype(np.float64) @ self._views_t)
        ind = self._convolutions() > self._biases  # (n, pairs, biases per pair)
        share = (ind.reshape(self.n_streams, -1).astype(np.float64) @ self._coef).reshape(
            self._pooled.shape
        )
        self._pooled *= self._decay
        share *= self._gain
        self._pooled += share
        self._count += 1
        if self._has_mean:
            scale = self._scale + np.outer(1.0 / self._count, self._is_mean)  # (n, poolings)
            logits = np.einsum("np,nmpk->nmk", scale, self._pooled)
        else:
            logits = np.einsum("p,nmpk->nmk", self._scale, self._pooled)
        logits += self._intercept
        logits += np.multiply.outer(self._count, self._elapsed)
        gates = self._gate_table[np.minimum(self._count, len(self._gate_table) - 1)]
        blended = np.einsum("nm,nmk->nk", gates, logits)
        return softmax(blended).astype(np.float32)

    def _convolutions(self) -> np.ndarray:
        """(n_streams, pairs, 1): every pair's output at the newest slot."""
        n = self.n_streams
        taps = self._buffer[:, self._rows[self._position]]  # (n, D * 9, G)
        taps = taps.reshape(n, self._n_dilations, KERNEL_LENGTH, -1)
        return (WEIGHTS @ taps).reshape(n, -1, 1)  # (n, D, 84, G) in pair order

    def _write(self, x: np.ndarray) -> None:
        """Append one slot of views; a stream's first slot also fills its past: zeros, or the
        slot itself (edge padding)."""
        self._position = (self._position + 1) % self._reach
        if self._fresh:
            fresh = self._count == 0
            self._buffer[fresh] = 0.0 if self._zero_past else x[fresh, None, :]
            self._fresh = False
        self._buffer[:, self._position] = x
        self._buffer[:, self._position + self._reach] = x


# ------------------------------------------------------------------------------ model files
ROCKET_PREFIX = "rocket."
_ROCKET_TENSORS = ("views", "dilations", "biases", "coef", "intercept")


def rocket_tensors(model: RocketModel) -> dict[str, torch.Tensor]:
    f = model.features
    arrays = {
        "views": f.views,
        "dilations": f.dilations,
        "biases": f.biases,
        "coef": model.coef,
        "intercept": model.intercept,
    }
    return {ROCKET_PREFIX + k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in arrays.items()}


def rocket_description(model: RocketModel) -> dict[str, Any]:
    f = model.features
    return {
        "pooling": list(f.pooling),
        "reference_length": f.reference_length,
        "recent": f.recent,
        "gates": f.gates,
        "padding": f.padding,
    }


def rocket_from_file(
    path: Any, tensors: dict[str, torch.Tensor], meta: dict[str, Any], channels: int, classes: int
) -> RocketModel:
    """The feature recogniser from a model file's tensors and its "rocket" description;
    ModelFileError naming the field for anything missing or inconsistent."""
    from modeswitch.errors import ModelFileError

    description = meta.get("rocket")
    if not isinstance(description, dict):
        raise ModelFileError(f"{path}: field 'rocket' is missing from the model description")
    missing = [k for k in _ROCKET_TENSORS if ROCKET_PREFIX + k not in tensors]
    if missing:
        raise ModelFileError(f"{path}: the feature recogniser's weights {missing} are missing")
    arrays = {k: tensors[ROCKET_PREFIX + k].numpy() for k in _ROCKET_TENSORS}
    try:
        features = RocketFeatures(
            np.asarray(arrays["views"], dtype=np.float64),
            np.asarray(arrays["dilations"], dtype=np.int64),
            np.asarray(arrays["biases"], dtype=np.float64),
            tuple(str(p) for p in description["pooling"]),
            int(description["reference_length"]),
            int(description["recent"]),
            int(description["gates"]),
            # files written before the choice repeated the first slot
            description.get("padding", "edge"),
        )
        model = RocketModel(features, arrays["coef"].astype(np.float64), arrays["intercept"])
        _check_rocket(model, channels, classes)
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelFileError(f"{path}: the feature recogniser is not valid ({exc})") from None
    return model


def _check_rocket(model: RocketModel, channels: int, classes: int) -> None:
    f = model.features
    gates = f.gates
    pairs = N_KERNELS * len(f.dilations) * len(f.views)
    expected = {
        "views": ((len(f.views), channels), f.views.shape),
        "biases": ((pairs, f.biases.shape[1] if f.biases.ndim == 2 else -1), f.biases.shape),
        "coef": ((gates, f.n_features, classes), model.coef.shape),
        "intercept": ((gates, classes), model.intercept.shape),
    }
    for name, (want, got) in expected.items():
        if tuple(want) != tuple(got):
            raise ValueError(f"'rocket.{name}' has shape {tuple(got)}, expected {tuple(want)}")
    if not set(f.pooling) <= set(POOLINGS) or not f.pooling:
        raise ValueError(f"'pooling' must name some of {list(POOLINGS)}, got {list(f.pooling)}")
    if f.dilations.ndim != 1 or len(f.dilations) == 0 or f.dilations.min() < 1:
        raise ValueError("'rocket.dilations' must be positive integers")
    if f.padding not in PADDINGS:
        raise ValueError(f"'padding' must be one of {list(PADDINGS)}, got {f.padding!r}")
    if f.reference_length < 1 or f.recent < 1 or gates < 1:
        raise ValueError("'reference_length', 'recent' and 'gates' must be >= 1")
    for name, value in (("biases", f.biases), ("coef", model.coef)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"'rocket.{name}' holds NaN or infinite values")
