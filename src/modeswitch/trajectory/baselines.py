"""Baselines for the trajectory-level predictors, with the predictors' fit/predict interface.

- ``ConstantVelocity``: extrapolates the velocity of the last few observed slots.
- ``ClassMeanTemplate``: the class-mean trajectory on normalised time, continued from the
  prefix's phase and shifted so it starts at the current state.
- ``ProMPBaseline``: a ProMP per class (``movement_primitives``), conditioned on points of the
  observed prefix.

With ``horizons=None`` every method takes the remaining duration from the same template
alignment the networks use (``ClassTemplates.estimate_horizon``); with the true horizon the phase
of the prefix is exact, t'-1 over T-1.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from modeswitch.data import Dataset
from modeswitch.errors import ModeswitchError
from modeswitch.trajectory.features import episode_arrays, select_channels
from modeswitch.trajectory.templates import ClassTemplates, resample_to_phase


class _Baseline:
    name = "baseline"

    def __init__(self, channels: Sequence[str] | None = None) -> None:
        self.channels = None if channels is None else tuple(channels)

    def fit(self, dataset: Dataset, progress: bool = False) -> _Baseline:
        self.input_channels_ = tuple(dataset.channels)
        self.channels_ = tuple(select_channels(dataset.channels, self.channels))
        self.classes_ = tuple(dataset.classes)
        series = episode_arrays(dataset, self.channels_)
        joined = np.concatenate(series, axis=1)
        self.std_ = np.maximum(joined.std(axis=1), 1e-6)
        self.templates_ = ClassTemplates.fit(series, dataset.labels, len(self.classes_), self.std_)
        self._fit_series(series, dataset.labels)
        return self

    def _fit_series(self, series: list[np.ndarray], labels: np.ndarray) -> None:
        """Per-method fitting on the selected channels."""

    def _prepare(
        self,
        prefixes: Sequence[np.ndarray],
        labels: Sequence[int | str] | np.ndarray,
        horizons: Sequence[int] | np.ndarray | None,
    ) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        if not hasattr(self, "templates_"):
            raise ModeswitchError(f"the {self.name} baseline is not fitted; call fit() first")
        index = [self.input_channels_.index(c) for c in self.channels_]
        selected = [np.asarray(p, dtype=np.float64)[index] for p in prefixes]
        label_idx = np.array(
            [self.classes_.index(x) if isinstance(x, str) else int(x) for x in labels],
            dtype=np.int64,
        )
        if horizons is None:
            horizon = self.templates_.estimate_horizon(selected, label_idx)
        else:
            horizon = np.asarray(horizons, dtype=np.int64)
        return selected, label_idx, horizon

    def estimate_horizon(
        self, prefixes: Sequence[np.ndarray], labels: Sequence[int | str] | np.ndarray
    ) -> np.ndarray:
        return self._prepare(prefixes, labels, None)[2]

    def predict_many(
        self,
        prefixes: Sequence[np.ndarray],
        labels: Sequence[int | str] | np.ndarray,
        horizons: Sequence[int] | np.ndarray | None = None,
    ) -> list[np.ndarray]:
        selected, label_idx, horizon = self._prepare(prefixes, labels, horizons)
        return [
            self._predict_one(p, int(c), int(h))
            for p, c, h in zip(selected, label_idx, horizon, strict=True)
        ]

    def predict(
        self, prefix: np.ndarray, label: int | str, horizon: int | None = None
    ) -> np.ndarray:
        return self.predict_many([prefix], [label], None if horizon is None else [horizon])[0]

    def _predict_one(self, prefix: np.ndarray, label: int, horizon: int) -> np.ndarray:
        raise NotImplementedError


def _remaining_phases(prefix_len: int, horizon: int) -> tuple[float, np.ndarray]:
    """Normalised time of the last observed slot and of each remaining slot."""
    total = prefix_len + horizon - 1.0
    return (prefix_len - 1.0) / total, np.arange(prefix_len, prefix_len + horizon) / total


class ConstantVelocity(_Baseline):
    """Holds the mean velocity of the last ``window`` observed slots for the whole horizon."""

    name = "constant_velocity"

    def __init__(self, window: int = 5, channels: Sequence[str] | None = None) -> None:
        super().__init__(channels)
        if window < 1:
            raise ModeswitchError(f"window must be at least 1 slot, got {window}")
        self.window = window

    def _predict_one(self, prefix: np.ndarray, label: int, horizon: int) -> np.ndarray:
        w = min(self.window, prefix.shape[1] - 1)
        velocity = (prefix[:, -1] - prefix[:, -1 - w]) / w
        return prefix[:, -1:] + velocity[:, None] * np.arange(1, horizon + 1)[None, :]


class ClassMeanTemplate(_Baseline):
    """The class-mean template from the prefix's phase on, offset to start at the current state."""

    name = "class_template"

    def _predict_one(self, prefix: np.ndarray, label: int, horizon: int) -> np.ndarray:
        now, later = _remaining_phases(prefix.shape[1], horizon)
        offset = prefix[:, -1] - self.templates_.at_phase(label, np.array([now]))[:, 0]
        return self.templates_.at_phase(label, later) + offset[:, None]


class ProMPBaseline(_Baseline):
    """A ProMP per class on normalised time, conditioned on ``n_conditioning`` prefix points.

    Conditioning is done in channel-normalised units with observation noise ``noise`` (std, in
    units of each channel's std); the prediction is the conditioned mean.
    """

    name = "promp"

    def __init__(
        self,
        n_weights_per_dim: int = 20,
        n_conditioning: int = 8,
        noise: float = 0.01,
        fit_points: int = 100,
        channels: Sequence[str] | None = None,
    ) -> None:
        super().__init__(channels)
        if n_weights_per_dim < 2 or n_conditioning < 1 or noise <= 0 or fit_points < 4:
            raise ModeswitchError(
                "ProMP needs n_weights_per_dim >= 2, n_conditioning >= 1, "
                "noise > 0 and fit_points >= 4"
            )
        self.n_weights_per_dim, self.n_conditioning = n_weights_per_dim, n_conditioning
        self.noise, self.fit_points = noise, fit_points

    def _fit_series(self, series: list[np.ndarray], labels: np.ndarray) -> None:
        from movement_primitives.promp import ProMP

        n_dims = len(self.channels_)
        phases = np.linspace(0.0, 1.0, self.fit_points)
        self.promps_ = []
        for c in range(len(self.classes_)):
            promp = ProMP(n_dims=n_dims, n_weights_per_dim=self.n_weights_per_dim)
            members = [series[i] for i in np.flatnonzero(labels == c)] or series
            normalised = [
                resample_to_phase(s, self.fit_points) / self.std_[:, None] for s in members
            ]
            weights = np.array([promp.weights(phases, y.T) for y in normalised])
            mean = weights.mean(axis=0)
            cov = np.cov(weights.T) if len(weights) > 1 else np.zeros((len(mean), len(mean)))
            cov = cov + 1e-6 * np.eye(len(mean))
            self.promps_.append(promp.from_weight_distribution(mean, cov))

    def _predict_one(self, prefix: np.ndarray, label: int, horizon: int) -> np.ndarray:
        now, later = _remaining_phases(prefix.shape[1], horizon)
        promp = self.promps_[label]
        slots = np.unique(
            np.linspace(0, prefix.shape[1] - 1, self.n_conditioning).round().astype(int)
        )
        noise = self.noise**2 * np.eye(len(self.channels_))
        for slot in slots:
            promp = promp.condition_position(
                prefix[:, slot] / self.std_, y_cov=noise, t=now * slot / max(prefix.shape[1] - 1, 1)
            )
        return promp.mean_trajectory(later).T * self.std_[:, None]


BASELINES = {cls.name: cls for cls in (ConstantVelocity, ClassMeanTemplate, ProMPBaseline)}
