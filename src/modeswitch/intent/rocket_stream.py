"""Slot-by-slot inference of the feature recogniser and its tensors in a model file."""

from __future__ import annotations

import sys
from typing import Any

import numpy as np
import torch

from modeswitch.errors import ModeswitchError
from modeswitch.intent.inputs import step_streams, stream_selection
from modeswitch.intent.rocket import RocketModel
from modeswitch.intent.rocket_features import (
    MAX_DILATION,
    MAX_SLOTS,
    N_KERNELS,
    PADDINGS,
    POOLINGS,
    TRIPLES,
    RocketFeatures,
    causal_lags,
)
from modeswitch.intent.stream_kernels import rocket_step
from modeswitch.typed_fields import is_whole


# ------------------------------------------------------------------------------- streaming
class RocketStream:
    """L(t) of the feature recogniser for ``n_streams`` streams, one slot each per update."""

    def __init__(
        self, model: RocketModel, mean: np.ndarray, std: np.ndarray, n_streams: int
    ) -> None:
        if int(n_streams) < 1:
            raise ModeswitchError(f"n_streams must be >= 1, got {n_streams}")
        if sys.byteorder != "little":
            raise ModeswitchError("the feature recogniser's stream needs a little-endian machine")
        f = model.features
        self.n_streams = int(n_streams)
        self.n_channels = int(f.views.shape[1])
        self._mean, self._std = mean.astype(np.float32), std.astype(np.float32)
        self._views = np.ascontiguousarray(f.views, dtype=np.float64)
        self._reach = f.reach
        # Every value is written at p and p + reach, so the last `reach` slots are always one
        # contiguous run ending at p + reach; tap rows are fixed offsets back from there.
        self._buffer = np.zeros((self.n_streams, 2 * self._reach, len(f.views)))
        self._position = np.zeros(1, dtype=np.int64)
        lags = np.concatenate([causal_lags(int(d)) for d in f.dilations])  # dilation-major
        # the buffer rows of every tap, for each write position p (newest slot at p + reach)
        self._rows = np.arange(self._reach)[:, None] + self._reach - lags[None, :]
        self._biases = np.ascontiguousarray(f.biases, dtype=np.float64)
        self._coef = model.indicator_coef()  # (F, gates * poolings * classes) float32
        self._intercept = np.ascontiguousarray(model.intercept, dtype=np.float64)
        self.n_classes = int(self._intercept.shape[1])
        self._elapsed = np.ascontiguousarray(model.elapsed_coef(), dtype=np.float64)
        self._gate_table = model.gate_table()
        columns = model.column_pooling()
        self._decay, self._gain = columns["decay"], columns["gain"]
        self._scale, self._is_mean = columns["scale"], columns["is_mean"]
        self._pooled = np.zeros((self.n_streams, self._coef.shape[1]))
        # whole 8-byte words per stream: follow_flips reads them 8 indicators at a time
        self._indicators = np.zeros((self.n_streams, -(-len(self._coef) // 8) * 8), np.bool_)
        self._share = np.zeros_like(self._pooled)
        self._count = np.zeros(self.n_streams, dtype=np.int64)
        self._zero_past = f.padding == "zero"
        # rocket_step's arguments between the slot and the output: the same arrays every slot
        self.kernel_state = (
            self._mean, self._std, self._views, self._buffer, self._position, self._rows,
            TRIPLES, self._biases, self._coef, self._indicators, self._share, self._pooled,
            self._decay, self._gain, self._scale, self._is_mean, self._count, self._zero_past,
            self._intercept, self._elapsed, self._gate_table,
        )  # fmt: skip

    @property
    def slots_seen(self) -> np.ndarray:
        return self._count.copy()

    @property
    def indicators(self) -> np.ndarray:
        """(n_streams, features) bool: each stream's indicators at its last slot."""
        return self._indicators[:, : len(self._coef)].copy()

    def reset(self, stream_index: Any = None) -> None:
        index = stream_selection(stream_index, self.n_streams)
        self._pooled[index] = 0.0
        self._count[index] = 0

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        return step_streams(
            rocket_step, k_t, self.n_streams, self.n_channels, self.n_classes, self.kernel_state
        )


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
            _whole(description, "reference_length", MAX_SLOTS),
            _whole(description, "recent", MAX_SLOTS),
            _whole(description, "gates", 16),
            # files written before the choice repeated the first slot
            description.get("padding", "edge"),
        )
        model = RocketModel(features, arrays["coef"].astype(np.float64), arrays["intercept"])
        _check_rocket(model, channels, classes)
    except (KeyError, TypeError, ValueError, OverflowError) as exc:
        raise ModelFileError(f"{path}: the feature recogniser is not valid ({exc})") from None
    return model


def _whole(description: dict[str, Any], key: str, most: int) -> int:
    """The whole number in [1, ``most``] at ``key`` (JSON's integers only, no text or 3.7)."""
    value = description[key]
    if not is_whole(value) or not 1 <= value <= most:
        raise ValueError(f"'{key}' must be a whole number in [1, {most}], got {value!r}")
    return value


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
    if not np.isin(f.views, (0.0, 1.0)).all() or not f.views.any(axis=1).all():
        raise ValueError("'rocket.views' must be rows of 0 and 1, each with a 1 (channel subsets)")
    if f.dilations.max() > MAX_DILATION:
        raise ValueError(f"'rocket.dilations' must be at most {MAX_DILATION}")
    if f.padding not in PADDINGS:
        raise ValueError(f"'padding' must be one of {list(PADDINGS)}, got {f.padding!r}")
    for name, value in (("biases", f.biases), ("coef", model.coef), ("intercept", model.intercept)):
        if not np.all(np.isfinite(value)):
            raise ValueError(f"'rocket.{name}' holds NaN or infinite values")
