"""The user intention recogniser (task-level predictor, paper section III-A).

``IntentRecogniser(params).fit(dataset)`` trains one model for every observation length: the
causal FCN (``method="fcn"``), the streaming MiniRocket-style feature recogniser
(``method="rocket"``, ``intent/rocket.py``) or both with their probabilities averaged
(``method="ensemble"``); ``belief_trajectories`` gives L(t) at every slot of every episode;
``stream(n)`` gives a constant-cost slot-by-slot recogniser with the same outputs.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from modeswitch.data import Dataset
from modeswitch.errors import ConfigError, ModelFileError, ModeswitchError, renamed_names
from modeswitch.intent.config import IntentConfig, IntentConfigError, config_from_flat
from modeswitch.intent.inputs import as_batch, check_dataset_matches, step_streams
from modeswitch.intent.io import (
    check_state_dict,
    float_vector,
    read_model_file,
    require,
    write_model_file,
)
from modeswitch.intent.network import CausalFCN
from modeswitch.intent.rocket import RocketModel, fit_rocket
from modeswitch.intent.rocket_stream import (
    ROCKET_PREFIX,
    RocketStream,
    rocket_description,
    rocket_from_file,
    rocket_tensors,
)
from modeswitch.intent.stream_kernels import ensemble_step
from modeswitch.intent.streaming import StreamingRecogniser, StreamWeights
from modeswitch.intent.train import History, train_network

_INFERENCE_BATCH = 64


class IntentRecogniser:
    """Classifies a partial trajectory k_{0:t} into one of the tasks; outputs L(t)."""

    def __init__(self, params: IntentConfig | None = None) -> None:
        if params is not None and not isinstance(params, IntentConfig):
            raise IntentConfigError(f"params must be an IntentConfig, got {type(params).__name__}")
        self.params = params or IntentConfig()
        self.network_: CausalFCN | None = None
        self.rocket_: RocketModel | None = None
        self.classes_: tuple[str, ...] = ()
        self.channels_: tuple[str, ...] = ()
        self.mean_ = np.zeros(0, dtype=np.float32)
        self.std_ = np.ones(0, dtype=np.float32)
        self.history_: History | None = None
        self.training_info_: dict[str, Any] = {}

    # ----------------------------------------------------------------------------- training
    def fit(self, dataset: Dataset, seed: int = 0, progress: bool = False) -> IntentRecogniser:
        """Fit normalisation and network on ``dataset`` (all of it is training data)."""
        if not isinstance(dataset, Dataset):
            raise ModeswitchError(f"fit needs a modeswitch Dataset, got {type(dataset).__name__}")
        if len(set(dataset.labels.tolist())) < 2:
            only = [dataset.classes[i] for i in sorted(set(dataset.labels.tolist()))]
            raise ModeswitchError(
                f"fit needs episodes of at least two classes, got episodes of {only} only"
            )
        started = time.perf_counter()
        X, lengths = dataset.padded(np.float32)
        self.classes_, self.channels_ = tuple(dataset.classes), tuple(dataset.channels)
        self.mean_, self.std_ = channel_statistics(X, lengths)
        normalised = self._normalise(X, lengths)
        self.training_info_ = {
            "seed": int(seed),
            "episodes": len(dataset),
            "method": self.params.method,
        }
        if self.params.uses_fcn:
            self._fit_fcn(normalised, lengths, dataset, seed, progress)
        if self.params.uses_rocket:
            episodes = [normalised[i, :, :n] for i, n in enumerate(lengths.tolist())]
            self.rocket_, info = fit_rocket(
                episodes, dataset.labels, len(self.classes_), self.params.rocket, seed
            )
            self.training_info_["rocket"] = info
        self.training_info_["seconds"] = round(time.perf_counter() - started, 3)
        return self

    def _fit_fcn(
        self, X: np.ndarray, lengths: np.ndarray, dataset: Dataset, seed: int, progress: bool
    ) -> None:
        arch = self.params.architecture(dataset.n_channels, len(dataset.classes))
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            self.network_ = CausalFCN(arch)
        self.history_ = train_network(
            self.network_,
            X,
            lengths,
            dataset.labels,
            self.params.training,
            seed,
            progress,
            class_names=dataset.classes,
        )
        self.training_info_.update(
            epochs=self.history_.epochs,
            best_epoch=self.history_.best_epoch,
            best_val_loss=float(min(self.history_.val_loss)),
        )

    # ---------------------------------------------------------------------------- inference
    def predict_proba(self, X: Any, lengths: Any | None = None) -> np.ndarray:
        """L at the end of each given prefix: (cases, classes). ``X`` a Dataset or an array
        (cases, channels, time) with ``lengths`` (None: the whole time axis)."""
        xs, lens = self._inputs(X, lengths)
        out = np.empty((len(lens), len(self.classes_)), dtype=np.float32)
        for rows, beliefs in self._batched_beliefs(xs, lens):
            out[rows] = beliefs[np.arange(len(rows)), lens[rows] - 1]
        return out

    def predict(self, X: Any, lengths: Any | None = None) -> np.ndarray:
        """Index into ``classes_`` of the most likely task for each prefix."""
        return np.argmax(self.predict_proba(X, lengths), axis=1)

    def belief_trajectories(self, X: Any, lengths: Any | None = None) -> list[np.ndarray]:
        """L(t) at every slot: one (length_i, classes) float32 array per case."""
        xs, lens = self._inputs(X, lengths)
        out: list[np.ndarray] = [np.empty(0)] * len(lens)
        for rows, beliefs in self._batched_beliefs(xs, lens):
            for j, row in enumerate(rows):
                out[row] = beliefs[j, : lens[row]].copy()
        return out

    def stream(self, n_streams: int = 1) -> StreamingRecogniser | RocketStream | EnsembleStream:
        """A slot-by-slot recogniser for ``n_streams`` streams with the same outputs."""
        self._require_fitted()
        fcn = StreamingRecogniser(self._stream_weights(), n_streams) if self.network_ else None
        rocket = (
            RocketStream(self.rocket_, self.mean_, self.std_, n_streams) if self.rocket_ else None
        )
        if fcn is not None and rocket is not None:
            return EnsembleStream(fcn, rocket)
        return fcn or rocket  # type: ignore[return-value]

    # --------------------------------------------------------------------------- model files
    def save(self, path: str | Path) -> None:
        self._require_fitted()
        tensors = dict(self.network_.state_dict()) if self.network_ is not None else {}
        if self.rocket_ is not None:
            tensors.update(rocket_tensors(self.rocket_))
        meta = {
            "architecture": {
                **self.params.to_dict()["network"],
                "n_channels": len(self.channels_),
                "n_classes": len(self.classes_),
            },
            "params": self.params.to_dict(),
            "classes": list(self.classes_),
            "channels": list(self.channels_),
            "normalisation": {"mean": self.mean_.tolist(), "std": self.std_.tolist()},
            "training": self.training_info_,
        }
        if self.rocket_ is not None:
            meta["rocket"] = rocket_description(self.rocket_)
        write_model_file(path, tensors, meta)

    @classmethod
    def load(cls, path: str | Path) -> IntentRecogniser:
        tensors, meta = read_model_file(path)
        try:
            params = IntentConfig.from_dict(require(meta, "params", dict, path))
        except (IntentConfigError, TypeError) as exc:
            newer = "; written by a newer modeswitch? upgrade" if "unknown" in str(exc) else ""
            raise ModelFileError(f"{path}: field 'params' is not valid ({exc}){newer}") from None
        classes = [str(c) for c in require(meta, "classes", list, path)]
        channels = [str(c) for c in require(meta, "channels", list, path)]
        norm = require(meta, "normalisation", dict, path)
        if len(classes) < 2 or len(channels) < 1:
            raise ModelFileError(
                f"{path}: needs >= 2 classes and >= 1 channel, got "
                f"{len(classes)} and {len(channels)}"
            )
        arch = require(meta, "architecture", dict, path)
        if arch.get("n_channels") != len(channels) or arch.get("n_classes") != len(classes):
            raise ModelFileError(
                f"{path}: the architecture's n_channels/n_classes do not match "
                f"its {len(channels)} channels and {len(classes)} classes"
            )
        model = cls(params)
        model.classes_, model.channels_ = tuple(classes), tuple(channels)
        model.mean_ = float_vector(norm, "mean", len(channels), path).astype(np.float32)
        model.std_ = float_vector(norm, "std", len(channels), path).astype(np.float32)
        if np.any(model.std_ <= 0):
            raise ModelFileError(f"{path}: field 'std' must be positive")
        fcn_tensors = {k: v for k, v in tensors.items() if not k.startswith(ROCKET_PREFIX)}
        if params.uses_fcn:
            net = CausalFCN(params.architecture(len(channels), len(classes)))
            check_state_dict(path, fcn_tensors, net.state_dict())
            net.load_state_dict(fcn_tensors)
            model.network_ = net.eval()
        elif fcn_tensors:
            raise ModelFileError(
                f"{path}: method {params.method!r} has no network, but the file holds "
                f"weights {sorted(fcn_tensors)[:3]}"
            )
        if params.uses_rocket:
            model.rocket_ = rocket_from_file(path, tensors, meta, len(channels), len(classes))
            # files written before the padding was a setting say nothing of it: edge padding
            padding = model.rocket_.features.padding
            rocket = dataclasses.replace(params.rocket, rocket_padding=padding)
            model.params = dataclasses.replace(params, rocket=rocket)
        training = meta.get("training")
        model.training_info_ = dict(training) if isinstance(training, dict) else {}
        return model

    # ------------------------------------------------------------------------------ helpers
    def _require_fitted(self) -> None:
        if self.network_ is None and self.rocket_ is None:
            raise ModeswitchError("the intent recogniser is not fitted; call fit() or load()")

    def _require_network(self) -> CausalFCN:
        if self.network_ is None:
            raise ModeswitchError(
                f"the intent recogniser (method {self.params.method!r}) has no network"
            )
        return self.network_

    def _inputs(self, X: Any, lengths: Any | None) -> tuple[np.ndarray, np.ndarray]:
        self._require_fitted()
        if isinstance(X, Dataset):
            if lengths is not None:
                raise ModeswitchError("pass lengths only with an array, not with a Dataset")
            check_dataset_matches(X, self.channels_)
            X, lengths = X.padded(np.float32)
        xs, lens = as_batch(X, lengths, len(self.channels_))
        return self._normalise(xs, lens), lens

    def _normalise(self, X: np.ndarray, lengths: np.ndarray) -> np.ndarray:
        out = (X - self.mean_[None, :, None]) / self.std_[None, :, None]
        out *= (np.arange(X.shape[2])[None, :] < lengths[:, None])[:, None, :]
        return out.astype(np.float32, copy=False)

    def _batched_beliefs(self, xs: np.ndarray, lens: np.ndarray):
        """Yield (rows, beliefs (rows, time, classes)) in batches of similar length; with both
        parts, the mean of their probabilities."""
        order = np.argsort(lens, kind="stable")
        for start in range(0, len(order), _INFERENCE_BATCH):
            rows = order[start : start + _INFERENCE_BATCH]
            horizon = int(lens[rows].max())
            parts = []
            if self.network_ is not None:
                parts.append(self._network_beliefs(xs[rows, :, :horizon]))
            if self.rocket_ is not None:
                parts.append(self._rocket_beliefs(xs[rows, :, :horizon], lens[rows]))
            yield rows, parts[0] if len(parts) == 1 else (parts[0] + parts[1]) / 2

    def _network_beliefs(self, xs: np.ndarray) -> np.ndarray:
        net = self._require_network()
        net.eval()
        with torch.no_grad():
            return torch.softmax(net(torch.from_numpy(xs)), dim=2).numpy()

    def _rocket_beliefs(self, xs: np.ndarray, lens: np.ndarray) -> np.ndarray:
        assert self.rocket_ is not None
        out = np.zeros((len(lens), xs.shape[2], len(self.classes_)), dtype=np.float32)
        for j, n in enumerate(lens.tolist()):
            out[j, :n] = self.rocket_.belief_trajectory(xs[j, :, :n])
        return out

    def _stream_weights(self) -> StreamWeights:
        net = self._require_network()
        arch = net.arch

        def array(t: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(t.detach().cpu().numpy(), dtype=np.float32)

        return StreamWeights(
            mean=self.mean_.astype(np.float32),
            scale=(1.0 / self.std_).astype(np.float32),
            # (out, in, kernel) -> rows ordered tap-major, matching the (tap, in) stream window
            conv_w=tuple(
                array(c.weight.permute(2, 1, 0).reshape(-1, c.out_channels)) for c in net.convs
            ),
            conv_b=tuple(array(c.bias) for c in net.convs),
            kernels=arch.kernel_sizes,
            dilations=arch.dilations,
            dense_w=array(net.dense.weight.T),
            dense_b=array(net.dense.bias),
            head_w=array(net.head.weight.T),
            head_b=array(net.head.bias),
            negative_slope=float(arch.negative_slope),
            recent_window=arch.recent_window,
        )


def channel_statistics(X: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-channel mean and std over the valid slots; a constant channel gets std 1."""
    valid = np.arange(X.shape[2])[None, :] < lengths[:, None]
    slots = X.transpose(1, 0, 2)[:, valid].astype(np.float64)  # (channels, valid slots)
    mean = slots.mean(axis=1)
    std = slots.std(axis=1)
    std[~(std > 1e-8 * np.maximum(1.0, np.abs(mean)))] = 1.0
    return mean.astype(np.float32), std.astype(np.float32)


class EnsembleStream:
    """The mean of the FCN's and the feature recogniser's streaming probabilities."""

    def __init__(self, fcn: StreamingRecogniser, rocket: RocketStream) -> None:
        self._fcn, self._rocket = fcn, rocket
        self.n_streams = fcn.n_streams
        self._member_out = np.empty((self.n_streams, rocket.n_classes), dtype=np.float32)

    @property
    def slots_seen(self) -> np.ndarray:
        return self._fcn.slots_seen

    def reset(self, stream_index: Any = None) -> None:
        self._fcn.reset(stream_index)
        self._rocket.reset(stream_index)

    def update(self, k_t: Any) -> np.ndarray:
        """Feed one slot (n_streams, channels); return L(t) as (n_streams, classes) float32."""
        state = (self._fcn.kernel_state, self._rocket.kernel_state, self._member_out)
        n_classes = self._member_out.shape[1]
        return step_streams(
            ensemble_step, k_t, self.n_streams, self._fcn.n_channels, n_classes, state
        )


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(
    __name__,
    {
        "IntentParams": "IntentConfig",
        "IntentParamError": "modeswitch.errors.ConfigError",
        "IntentRecognizer": "IntentRecogniser",
    },
    # IntentParams took the blocks' fields flat; its errors are now the blocks' ConfigError
    objects={"IntentParams": config_from_flat, "IntentParamError": ConfigError},
)
