"""Trajectory-level predictor: hyper-parameters, training with early stopping, prediction.

One readable file in the CleanRL spirit: ``PredictorConfig`` holds every hyper-parameter (the
paper's table: 1 layer, 128 cells, batch 128, Adam, MSE, at most 1000 epochs; tanh for the LSTM,
ReLU for the CNN), ``TrajectoryPredictor`` is a scikit-learn-like fit/predict object.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from modeswitch.data import Dataset
from modeswitch.data.splits import stratified_split
from modeswitch.early_stopping import EarlyStopping
from modeswitch.errors import ModeswitchError
from modeswitch.trajectory.features import (
    derive_rates,
    episode_arrays,
    pad,
    prefix_points,
    rate_channel_names,
    rebuild_remainder,
    recent_slots,
    remainder_phases,
    remainder_points,
    select_channels,
)
from modeswitch.trajectory.models import build_network
from modeswitch.trajectory.templates import ClassTemplates
from modeswitch.typed_fields import describe_fields, wrong_field_types


@dataclass(frozen=True)
class PredictorConfig:
    arch: str = "lstm"  # "lstm" or "cnn"
    hidden: int = 128  # LSTM cells or CNN filters
    kernel_size: int = 5  # CNN only; odd
    batch_size: int = 128  # prefixes per gradient step
    learning_rate: float = 1e-3  # Adam
    max_epochs: int = 1000  # epochs at most
    patience: int = 20  # epochs without a validation improvement before stopping
    lr_patience: int = 8  # epochs without improvement before the learning rate is halved
    min_improvement: float = 1e-3  # relative improvement of the validation loss that counts
    prefix_points: int = 40  # network input steps, the last ``recent_slots`` at full resolution
    recent_slots: int = 8  # the last slots of the prefix kept at full resolution
    output_points: int = 32  # points of the predicted remainder
    residual_to_template: bool = False  # predict the remainder's difference from the template
    horizon_scaling: float = 0.5  # output unit grows as (H / mean length) ** this
    observation_range: tuple[float, float] = (0.1, 0.95)  # prefixes drawn from this fraction
    prefixes_per_episode: int = 8  # fresh random prefixes of each episode per epoch
    validation_fraction: float = 0.15  # share of the episodes kept for early stopping
    channels: tuple[str, ...] | None = None  # None: channels starting with "q", else all
    seed: int = 0  # initialisation, prefixes and the validation split

    def __post_init__(self) -> None:
        if wrong := wrong_field_types(self):
            raise ModeswitchError(
                f"invalid trajectory predictor parameter(s): {describe_fields(self, wrong)}"
            )
        r = self.observation_range
        checks = {  # name: (holds, what is expected)
            "arch": (self.arch in ("lstm", "cnn"), "'lstm' or 'cnn'"),
            "hidden": (1 <= self.hidden <= 8192, "in [1, 8192]"),
            # odd: the CNN's symmetric padding keeps prefix_points outputs (the LSTM has none)
            "kernel_size": (
                self.kernel_size >= 1 and (self.arch != "cnn" or self.kernel_size % 2 == 1),
                ">= 1, and odd for the CNN",
            ),
            "batch_size": (self.batch_size >= 1, ">= 1"),
            "learning_rate": (self.learning_rate > 0, "> 0"),
            "max_epochs": (self.max_epochs >= 1, ">= 1"),
            "patience": (self.patience >= 1, ">= 1"),
            "lr_patience": (self.lr_patience >= 1, ">= 1"),
            "min_improvement": (0 <= self.min_improvement < 1, "in [0, 1)"),
            "recent_slots": (self.recent_slots >= 0, ">= 0"),
            "prefix_points": (
                self.prefix_points >= self.recent_slots + 2,
                f">= recent_slots + 2 = {self.recent_slots + 2}",
            ),
            "output_points": (self.output_points >= 2, ">= 2"),
            "observation_range": (
                len(r) == 2 and 0 < r[0] <= r[1] < 1,
                "two fractions 0 < low <= high < 1",
            ),
            "residual_to_template": (isinstance(self.residual_to_template, bool), "true or false"),
            "horizon_scaling": (0 <= self.horizon_scaling <= 1, "in [0, 1]"),
            "prefixes_per_episode": (self.prefixes_per_episode >= 1, ">= 1"),
            "validation_fraction": (0 < self.validation_fraction < 1, "in (0, 1)"),
        }
        bad = {name: expected for name, (ok, expected) in checks.items() if not ok}
        if bad:
            raise ModeswitchError(
                f"invalid trajectory predictor parameter(s): {describe_fields(self, bad)}"
            )
        object.__setattr__(self, "observation_range", tuple(self.observation_range))
        if self.channels is not None:
            object.__setattr__(self, "channels", tuple(self.channels))

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["observation_range"] = list(self.observation_range)
        out["channels"] = None if self.channels is None else list(self.channels)
        return out

    @classmethod
    def from_dict(cls, values: dict[str, Any]) -> PredictorConfig:
        values = dict(values)
        values["observation_range"] = tuple(values["observation_range"])
        if values.get("channels") is not None:
            values["channels"] = tuple(values["channels"])
        return cls(**values)


@dataclass
class TrainingHistory:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0
    train_time_s: float = 0.0


class TrajectoryPredictor:
    """Predicts the remainder of a task trajectory from its observed prefix and its label.

    ``predict(prefix, label, horizon)`` takes the prefix with all of the data set's channels,
    (channels, t'), and returns the predicted channels (``channels_``) for the next ``horizon``
    slots, (len(channels_), horizon). With ``horizon=None`` the remaining duration is estimated
    by aligning the prefix with the class-mean template (``estimate_horizon``).
    """

    def __init__(self, config: PredictorConfig | None = None, **overrides: Any) -> None:
        base = config or PredictorConfig()
        self.config = PredictorConfig(**{**base.to_dict(), **overrides}) if overrides else base
        self.name = self.config.arch

    # ---- fitting -------------------------------------------------------------------------
    def fit(self, dataset: Dataset, progress: bool = True) -> TrajectoryPredictor:
        cfg = self.config
        self.input_channels_ = tuple(dataset.channels)
        self.channels_ = tuple(select_channels(dataset.channels, cfg.channels))
        self.classes_ = tuple(dataset.classes)
        self.slot_period_s_ = float(np.median([e.slot_period_s for e in dataset.episodes]))
        series = episode_arrays(dataset, self.channels_)
        labels = dataset.labels
        if min(s.shape[1] for s in series) < 3:
            raise ModeswitchError("every training episode needs at least 3 slots")
        joined = np.concatenate(series, axis=1)
        self.mean_ = joined.mean(axis=1)
        self.std_ = np.maximum(joined.std(axis=1), 1e-6)
        # Targets in units of each channel's typical range within an episode, so the MSE weighs
        # the channels as the RRMSE does.
        self.scale_ = np.maximum(np.median([np.ptp(s, axis=1) for s in series], axis=0), 1e-6)
        self.mean_length_ = float(np.mean([s.shape[1] for s in series]))
        self.templates_ = ClassTemplates.fit(series, labels, len(self.classes_), self.std_)
        rng = np.random.default_rng(cfg.seed)
        with torch.random.fork_rng(devices=[]):  # seeded weights, the caller's torch RNG untouched
            torch.manual_seed(cfg.seed)
            self.net_ = build_network(
                cfg.arch,
                len(self.channels_),
                len(self.classes_),
                cfg.output_points,
                cfg.prefix_points,
                cfg.hidden,
                cfg.kernel_size,
            )
        fit_idx, val_idx = stratified_split(labels, cfg.validation_fraction, rng, keep_one=True)
        if len(val_idx) == 0:
            raise ModeswitchError(
                f"{len(labels)} training episodes, no class with two: the validation split that "
                "stops training early is empty; expected at least two episodes of some class"
            )
        self.history_ = self._train(series, labels, fit_idx, val_idx, rng, progress)
        return self

    def _cases(
        self, padded: np.ndarray, lengths: np.ndarray, labels: np.ndarray, fractions: np.ndarray
    ) -> tuple[torch.Tensor, torch.Tensor]:
        prefix_len = np.clip(np.rint(fractions * lengths), 2, lengths - 1).astype(np.float64)
        horizon = lengths - prefix_len
        steps = self._steps(self._input_points(padded, prefix_len), labels, prefix_len, horizon)
        target = remainder_points(padded, prefix_len, horizon, self.config.output_points)
        target = target - self._prior(labels, prefix_len, horizon)
        target = target / self._target_unit(horizon)
        return steps, torch.from_numpy(target.astype(np.float32))

    def _target_unit(self, horizon: np.ndarray) -> np.ndarray:
        """(N, C, 1) unit of the network's output: the channel's typical range times
        sqrt(H / mean length) (clipped to [0.05, 1]). Offsets grow with the horizon; without
        this the MSE would hardly see the short remainders of late switches."""
        power = self.config.horizon_scaling
        factor = np.clip(np.asarray(horizon, dtype=np.float64) / self.mean_length_, 0.05, 1.0)
        return self.scale_[None, :, None] * (factor**power)[:, None, None]

    def _prior(self, labels: np.ndarray, prefix_len: np.ndarray, horizon: np.ndarray) -> np.ndarray:
        """What the network's output is added to: the class template's continuation, or 0."""
        if not self.config.residual_to_template:
            return np.zeros((len(prefix_len), len(self.channels_), self.config.output_points))
        return self.templates_.remainder_offsets(
            np.asarray(labels), prefix_len, horizon, remainder_phases(self.config.output_points)
        )

    def _input_points(self, padded: np.ndarray, prefix_len: np.ndarray) -> np.ndarray:
        """(N, C, prefix_points): the resampled prefix, then its last slots in full."""
        cfg = self.config
        coarse = prefix_points(padded, prefix_len, cfg.prefix_points - cfg.recent_slots)
        return np.concatenate([coarse, recent_slots(padded, prefix_len, cfg.recent_slots)], axis=2)

    def _steps(
        self, points: np.ndarray, labels: np.ndarray, prefix_len: np.ndarray, horizon: np.ndarray
    ) -> torch.Tensor:
        """Network input (N, prefix_points, 2 C + classes + 4) from resampled raw prefixes: each
        channel relative to the last observed value in units of its within-episode range (the
        shape of the motion) and z-scored (the absolute pose)."""
        n, _, n_points = points.shape
        absolute = (points - self.mean_[None, :, None]) / self.std_[None, :, None]
        relative = (points - points[:, :, -1:]) / self.scale_[None, :, None]
        values = np.concatenate([relative, absolute], axis=1)
        onehot = np.eye(len(self.classes_))[np.asarray(labels)]
        horizon_features = np.stack(
            [
                prefix_len / (prefix_len + horizon),
                prefix_len / self.mean_length_,
                horizon / self.mean_length_,
            ],
            axis=1,
        )
        per_case = np.concatenate([onehot, horizon_features], axis=1)
        detail = np.zeros((n, n_points, 1))
        detail[:, n_points - self.config.recent_slots :] = 1.0
        steps = np.concatenate(
            [
                values.transpose(0, 2, 1),
                np.broadcast_to(per_case[:, None], (n, n_points, per_case.shape[1])),
                detail,
            ],
            axis=2,
        )
        return torch.from_numpy(steps.astype(np.float32))

    def _train(
        self,
        series: list[np.ndarray],
        labels: np.ndarray,
        fit_idx: np.ndarray,
        val_idx: np.ndarray,
        rng: np.random.Generator,
        progress: bool,
    ) -> TrainingHistory:
        cfg = self.config
        start = time.perf_counter()
        lengths = np.array([s.shape[1] for s in series], dtype=np.float64)
        fit_pad = pad([series[i] for i in fit_idx])
        lo, hi = cfg.observation_range
        val_reps = np.repeat(val_idx, 8)
        val_fractions = np.tile(np.linspace(lo, hi, 8), len(val_idx))
        val_pad = pad([series[i] for i in val_reps])
        val_x, val_y = self._cases(val_pad, lengths[val_reps], labels[val_reps], val_fractions)
        optimiser = torch.optim.Adam(self.net_.parameters(), lr=cfg.learning_rate)
        schedule = torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, factor=0.5, patience=cfg.lr_patience, threshold=cfg.min_improvement
        )
        loss_fn = nn.MSELoss()
        history = TrainingHistory()
        stopper = EarlyStopping(cfg.patience, cfg.min_improvement)
        bar = tqdm(
            range(cfg.max_epochs),
            desc=f"train {cfg.arch}",
            unit="epoch",
            disable=not progress,
            leave=False,
        )
        for epoch in bar:
            reps = np.repeat(np.arange(len(fit_idx)), cfg.prefixes_per_episode)
            fractions = rng.uniform(lo, hi, len(reps))
            x, y = self._cases(
                fit_pad[reps], lengths[fit_idx][reps], labels[fit_idx][reps], fractions
            )
            history.train_loss.append(self._epoch(x, y, optimiser, loss_fn, rng))
            history.val_loss.append(self._loss(val_x, val_y, loss_fn))
            schedule.step(history.val_loss[-1])
            stopper.update(epoch, history.val_loss[-1], self.net_)
            bar.set_postfix(
                train=f"{history.train_loss[-1]:.4f}",
                val=f"{history.val_loss[-1]:.4f}",
                best=epoch - stopper.waited,
            )
            if stopper.should_stop:
                break
        bar.close()
        history.best_epoch = stopper.best_epoch
        if stopper.best_state is not None:
            self.net_.load_state_dict(stopper.best_state)
        self.net_.eval()
        history.train_time_s = time.perf_counter() - start
        return history

    def _epoch(
        self,
        x: torch.Tensor,
        y: torch.Tensor,
        optimiser: torch.optim.Optimizer,
        loss_fn: nn.Module,
        rng: np.random.Generator,
    ) -> float:
        self.net_.train()
        order = torch.from_numpy(rng.permutation(len(x)))
        total = 0.0
        for batch in order.split(self.config.batch_size):
            optimiser.zero_grad()
            loss = loss_fn(self.net_(x[batch]), y[batch])
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(batch)
        return total / len(x)

    def _loss(self, x: torch.Tensor, y: torch.Tensor, loss_fn: nn.Module) -> float:
        self.net_.eval()
        with torch.inference_mode():
            return float(loss_fn(self.net_(x), y))

    # ---- prediction ----------------------------------------------------------------------
    def _check_fitted(self) -> None:
        if not hasattr(self, "net_"):
            raise ModeswitchError("the trajectory predictor is not fitted; call fit() first")

    def _selected(self, prefixes: Sequence[np.ndarray]) -> list[np.ndarray]:
        index = [self.input_channels_.index(c) for c in self.channels_]
        out = []
        for i, p in enumerate(prefixes):
            p = np.asarray(p, dtype=np.float64)
            if p.ndim != 2 or p.shape[0] != len(self.input_channels_) or p.shape[1] < 2:
                raise ModeswitchError(
                    f"prefix {i} has shape {p.shape}, expected "
                    f"({len(self.input_channels_)}, at least 2)"
                )
            out.append(p[index])
        return out

    def _label_index(self, labels: Sequence[int | str] | np.ndarray) -> np.ndarray:
        out = []
        for label in labels:
            if isinstance(label, str):
                if label not in self.classes_:
                    raise ModeswitchError(f"label {label!r} is not one of {list(self.classes_)}")
                out.append(self.classes_.index(label))
            else:
                if not 0 <= int(label) < len(self.classes_):
                    raise ModeswitchError(
                        f"label index {label} is outside 0..{len(self.classes_) - 1}"
                    )
                out.append(int(label))
        return np.array(out, dtype=np.int64)

    def estimate_horizon(
        self, prefixes: Sequence[np.ndarray], labels: Sequence[int | str] | np.ndarray
    ) -> np.ndarray:
        """Remaining slots after each prefix, estimated from the class-mean template."""
        self._check_fitted()
        return self.templates_.estimate_horizon(self._selected(prefixes), self._label_index(labels))

    def predict_many(
        self,
        prefixes: Sequence[np.ndarray],
        labels: Sequence[int | str] | np.ndarray,
        horizons: Sequence[int] | np.ndarray | None = None,
    ) -> list[np.ndarray]:
        """The predicted remainder (len(channels_), H_i) for each prefix, in one batched call."""
        self._check_fitted()
        selected = self._selected(prefixes)
        label_idx = self._label_index(labels)
        if horizons is None:
            horizon = self.templates_.estimate_horizon(selected, label_idx)
        else:
            horizon = np.asarray(horizons, dtype=np.int64)
            if horizon.shape != (len(selected),) or np.any(horizon < 1):
                raise ModeswitchError(f"horizons must be {len(selected)} integers >= 1")
        prefix_len = np.array([p.shape[1] for p in selected], dtype=np.float64)
        points = self._input_points(pad(selected), prefix_len)
        steps = self._steps(points, label_idx, prefix_len, horizon.astype(np.float64))
        offsets = self._network_offsets(steps) * self._target_unit(horizon.astype(np.float64))
        offsets = offsets + self._prior(label_idx, prefix_len, horizon.astype(np.float64))
        return [
            rebuild_remainder(offsets[i], selected[i][:, -1], int(horizon[i]))
            for i in range(len(selected))
        ]

    def _network_offsets(self, steps: torch.Tensor) -> np.ndarray:
        """The network's completion call: steps (N, prefix_points, features) -> normalised
        offsets (N, channels, output_points) float64 (``OnnxTrajectoryPredictor`` overrides it)."""
        with torch.inference_mode():
            return self.net_(steps).numpy().astype(np.float64)

    def predict(
        self, prefix: np.ndarray, label: int | str, horizon: int | None = None
    ) -> np.ndarray:
        """The predicted remainder (len(channels_), horizon) of one prefix (channels, t')."""
        return self.predict_many([prefix], [label], None if horizon is None else [horizon])[0]

    def predict_kinematics(
        self, prefix: np.ndarray, label: int | str, horizon: int | None = None
    ) -> dict[str, np.ndarray]:
        """Predicted channels by name, plus v<i>, a<i> derived from q<i> by finite differences."""
        remainder = self.predict(prefix, label, horizon)
        out = dict(zip(self.channels_, remainder, strict=True))
        rates = rate_channel_names(self.channels_, self.input_channels_)
        if rates:
            names = list(rates)
            rows = [self.channels_.index(n) for n in names]
            observed = np.asarray(prefix, dtype=np.float64)[
                [self.input_channels_.index(n) for n in names]
            ]
            v, a = derive_rates(observed, remainder[rows], self.slot_period_s_)
            for i, name in enumerate(names):
                out[rates[name][0]], out[rates[name][1]] = v[i], a[i]
        return out
