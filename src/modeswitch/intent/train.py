"""Training loop: Adam on the cross-entropy averaged over many prefix lengths per episode.

One forward pass gives logits for every prefix; the loss of an episode is the cross-entropy over
its prefixes of at least ``min_prefix_fraction`` of its length (padding masked out), the prefix
of t of L slots weighted (t / L) ** ``prefix_weight_power``, so the single model learns every
observation length. Early stopping on a stratified validation split
restores the best weights after ``patience`` epochs without improvement.
"""

from __future__ import annotations

import copy
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from tqdm.auto import tqdm

from modeswitch.data.splits import stratified_split
from modeswitch.early_stopping import EarlyStopping
from modeswitch.errors import ConfigError, ModeswitchWarning, renamed_names
from modeswitch.intent.network import CausalFCN


@dataclass(frozen=True)
class TrainingConfig:
    batch_size: int = 64  # episodes per gradient step
    learning_rate: float = 1e-3  # Adam
    max_epochs: int = 200  # epochs at most
    patience: int = 10  # epochs without a validation improvement before stopping
    validation_fraction: float = 0.1  # share of the episodes kept for early stopping
    min_prefix_fraction: float = 0.05  # shortest training prefix, as a fraction of its episode
    lr_patience: int = 0  # epochs without improvement before the rate falls (0: constant rate)
    lr_factor: float = 0.5  # the learning rate's factor when it falls
    prefix_weight_power: float = 2.0  # a prefix of t of L slots weighs (t/L) ** this in the loss
    weight_ema: float = 0.0  # exponential average of the weights kept (0: off)
    # Augmentation of every training batch (all off: none helped on the open benchmark's sets).
    augment_scale: float = 0.0  # std s of a gain 1 + N(0, s) on each normalised channel
    augment_noise: float = 0.0  # std of white noise added to the normalised inputs
    augment_warp: float = 0.0  # resample each episode to L * U[1 - this, 1 + this] slots

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.max_epochs < 1 or self.patience < 1:
            raise ConfigError("batch_size, max_epochs and patience must be >= 1")
        if not self.learning_rate > 0:
            raise ConfigError(f"learning_rate must be positive, got {self.learning_rate}")
        if not 0.0 <= self.validation_fraction < 1.0:
            raise ConfigError(
                f"validation_fraction must be in [0, 1), got {self.validation_fraction}"
            )
        if not 0.0 <= self.min_prefix_fraction <= 1.0:
            raise ConfigError(
                f"min_prefix_fraction must be in [0, 1], got {self.min_prefix_fraction}"
            )
        if self.lr_patience < 0:
            raise ConfigError(
                f"lr_patience must be >= 0 (0: constant rate), got {self.lr_patience}"
            )
        if not 0.0 <= self.prefix_weight_power <= 4.0:
            raise ConfigError(
                f"prefix_weight_power must be in [0, 4], got {self.prefix_weight_power}"
            )
        if not 0.0 <= self.weight_ema < 1.0:
            raise ConfigError(f"weight_ema must be in [0, 1) (0: off), got {self.weight_ema}")
        if not 0.0 < self.lr_factor < 1.0:
            raise ConfigError(f"lr_factor must be in (0, 1), got {self.lr_factor}")
        # at 0.3 a gain 1 + N(0, s) is negative (a channel flipped) once in 2 500 episodes
        if not 0.0 <= self.augment_scale <= 0.3:
            raise ConfigError(
                f"augment_scale must be in [0, 0.3] (0: off), got {self.augment_scale}"
            )
        if not 0.0 <= self.augment_noise <= 1.0:
            raise ConfigError(f"augment_noise must be in [0, 1] (0: off), got {self.augment_noise}")
        if not 0.0 <= self.augment_warp < 0.5:
            raise ConfigError(f"augment_warp must be in [0, 0.5) (0: off), got {self.augment_warp}")

    @property
    def augments(self) -> bool:
        return bool(self.augment_scale or self.augment_noise or self.augment_warp)


@dataclass
class History:
    train_loss: list[float] = field(default_factory=list)
    val_loss: list[float] = field(default_factory=list)
    best_epoch: int = 0

    @property
    def epochs(self) -> int:
        return len(self.train_loss)


MIN_VALIDATION_EPISODES = 10  # fewer cannot tell a better epoch from noise
MIN_STEPS_PER_EPOCH = 4


class SmallValidationWarning(ModeswitchWarning):
    """The validation split is too small to stop early on; training monitors its own loss."""


def small_validation_message(held_out: int, episodes: int) -> str:
    held = {0: "no episode", 1: "1 episode"}.get(held_out, f"{held_out} episodes")
    return (
        f"the validation split holds {held} (fewer than {MIN_VALIDATION_EPISODES}), too few "
        f"to stop early on: training on all {episodes} episodes and stopping when the "
        "training loss stops falling"
    )


def require_every_class_trains(
    y: np.ndarray,
    train_idx: np.ndarray,
    fraction: float,
    class_names: Sequence[str] | None = None,
) -> None:
    """A validation fraction that holds out every episode of a class leaves the network
    nothing to learn it from."""
    classes = np.unique(y)
    missing = np.setdiff1d(classes, y[train_idx]).tolist()
    if missing:
        names = [class_names[i] for i in missing] if class_names is not None else missing
        which = "every class" if len(missing) == classes.size else f"the classes {names}"
        raise ConfigError(
            f"validation_fraction (--validation-fraction) {fraction} holds out every episode "
            f"of {which}, leaving none to train on; expected a smaller fraction"
        )


def batch_size_for(n_train: int, batch_size: int) -> int:
    """The batch size, smaller on a few dozen episodes so that an epoch makes at least
    MIN_STEPS_PER_EPOCH updates (with 45 episodes and batches of 64, an epoch is one step and
    early stopping ends training after a handful of them)."""
    return max(1, min(batch_size, math.ceil(n_train / MIN_STEPS_PER_EPOCH)))


def prefix_mask(lengths: torch.Tensor, time: int, min_fraction: float) -> torch.Tensor:
    """(batch, time) float mask of the prefixes that enter the loss."""
    start = torch.clamp(torch.ceil(lengths.double() * min_fraction).long() - 1, min=0)
    t = torch.arange(time)[None, :]
    return ((t >= start[:, None]) & (t < lengths[:, None])).float()


def prefix_loss(
    net: CausalFCN,
    x: torch.Tensor,
    lengths: torch.Tensor,
    y: torch.Tensor,
    min_fraction: float,
    weight_power: float = 0.0,
) -> torch.Tensor:
    """Mean over episodes of the weighted mean cross-entropy over each episode's prefixes.

    The prefix of t slots of an episode of L slots weighs (t / L) ** weight_power (0: all equal).
    """
    time = int(lengths.max())
    logits = net(x[:, :, :time])
    ce = F.cross_entropy(logits.transpose(1, 2), y[:, None].expand(-1, time), reduction="none")
    weight = prefix_mask(lengths, time, min_fraction)
    if weight_power:
        fraction = torch.arange(1, time + 1)[None, :] / lengths[:, None].double()
        weight = weight * fraction.float() ** weight_power
    return ((ce * weight).sum(1) / weight.sum(1)).mean()


def length_batches(
    indices: np.ndarray,
    lengths: np.ndarray,
    batch_size: int,
    rng: np.random.Generator,
    jitter: float = 0.1,
) -> list[np.ndarray]:
    """Shuffled batches of similar length: little padding, different batches every epoch.

    Episodes are sorted by length times a random factor in [1 - jitter, 1 + jitter], cut into
    batches, and the batches shuffled.
    """
    keys = lengths[indices] * rng.uniform(1 - jitter, 1 + jitter, len(indices))
    ordered = indices[np.argsort(keys, kind="stable")]
    batches = [ordered[i : i + batch_size] for i in range(0, len(ordered), batch_size)]
    return [batches[i] for i in rng.permutation(len(batches))]


def augmented(
    x: torch.Tensor, lengths: torch.Tensor, params: TrainingConfig, rng: np.random.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """A perturbed copy of a batch of normalised episodes (batch, channels, time) and their
    lengths: each episode resampled to a random length (a faster or slower operator), each
    channel of each episode scaled by a random gain, white noise added; padding stays zero."""
    if params.augment_warp:
        factors = rng.uniform(1 - params.augment_warp, 1 + params.augment_warp, len(lengths))
        warped_lengths = np.maximum(2, np.rint(lengths.numpy() * factors)).astype(np.int64)
        warped = torch.zeros(x.shape[0], x.shape[1], int(warped_lengths.max()), dtype=x.dtype)
        for i, (old, new) in enumerate(zip(lengths.tolist(), warped_lengths.tolist(), strict=True)):
            warped[i, :, :new] = F.interpolate(
                x[i : i + 1, :, :old], size=new, mode="linear", align_corners=True
            )[0]
        x, lengths = warped, torch.from_numpy(warped_lengths).to(lengths.dtype)
    if params.augment_scale:
        gain = 1 + params.augment_scale * rng.standard_normal((x.shape[0], x.shape[1], 1))
        x = x * torch.from_numpy(gain).to(x.dtype)
    if params.augment_noise:
        noise = torch.from_numpy(params.augment_noise * rng.standard_normal(x.shape))
        inside = (torch.arange(x.shape[2])[None, :] < lengths[:, None])[:, None, :]
        x = x + noise.to(x.dtype) * inside
    return x, lengths


def _mean_loss(
    net: CausalFCN, x: torch.Tensor, lengths: torch.Tensor, y: torch.Tensor, params: TrainingConfig
) -> float:
    net.eval()
    total = 0.0
    order = torch.argsort(lengths)
    with torch.no_grad():
        for start in range(0, len(y), params.batch_size):
            sl = order[start : start + params.batch_size]
            loss = prefix_loss(
                net,
                x[sl],
                lengths[sl],
                y[sl],
                params.min_prefix_fraction,
                params.prefix_weight_power,
            )
            total += float(loss) * len(sl)
    return total / len(y)


def train_network(
    net: CausalFCN,
    x: np.ndarray,
    lengths: np.ndarray,
    y: np.ndarray,
    params: TrainingConfig,
    seed: int,
    progress: bool = True,
    class_names: Sequence[str] | None = None,
) -> History:
    """Train ``net`` in place on normalised inputs; returns the loss history. ``class_names``
    (by label index) name the classes in errors."""
    rng = np.random.default_rng(seed)
    train_idx, val_idx = stratified_split(y, params.validation_fraction, rng)
    if params.validation_fraction > 0 and len(val_idx) < MIN_VALIDATION_EPISODES:
        message = small_validation_message(len(val_idx), len(y))
        warnings.warn(message, SmallValidationWarning, stacklevel=2)
        train_idx, val_idx = np.arange(len(y)), np.array([], dtype=np.int64)
    require_every_class_trains(y, train_idx, params.validation_fraction, class_names)
    batch_size = batch_size_for(len(train_idx), params.batch_size)
    xt, lt, yt = (torch.from_numpy(a) for a in (x, lengths, y))
    optimiser = torch.optim.Adam(net.parameters(), lr=params.learning_rate)
    # Wang et al.'s FCN recipe: scale the rate down when the monitored loss stops improving.
    scheduler = (
        torch.optim.lr_scheduler.ReduceLROnPlateau(
            optimiser, factor=params.lr_factor, patience=params.lr_patience
        )
        if params.lr_patience
        else None
    )
    history = History()
    # Polyak averaging: validate (and keep) an exponential moving average of the weights
    averaged = (
        torch.optim.swa_utils.AveragedModel(
            net, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(params.weight_ema)
        )
        if params.weight_ema
        else None
    )
    monitored = net if averaged is None else averaged.module
    stopper = EarlyStopping(params.patience, initial_state=copy.deepcopy(net.state_dict()))
    bar = tqdm(
        range(params.max_epochs),
        desc="intent train",
        unit="epoch",
        disable=not progress,
        leave=False,
    )
    for epoch in bar:
        net.train()
        losses = []
        for batch_idx in length_batches(train_idx, lengths, batch_size, rng):
            batch = torch.from_numpy(batch_idx)
            xb, lb = xt[batch], lt[batch]
            if params.augments:
                xb, lb = augmented(xb, lb, params, rng)
            loss = prefix_loss(
                net,
                xb,
                lb,
                yt[batch],
                params.min_prefix_fraction,
                params.prefix_weight_power,
            )
            optimiser.zero_grad()
            loss.backward()
            optimiser.step()
            if averaged is not None:
                averaged.update_parameters(net)
            losses.append(float(loss.detach()) * len(batch))
        history.train_loss.append(sum(losses) / len(train_idx))
        monitor_idx, monitor_name = (val_idx, "val") if len(val_idx) else (train_idx, "monitored")
        monitor = _mean_loss(monitored, xt[monitor_idx], lt[monitor_idx], yt[monitor_idx], params)
        history.val_loss.append(monitor)
        if scheduler is not None:
            scheduler.step(monitor)
        # with no validation split the monitored loss is the training loss itself
        bar.set_postfix({"loss": f"{history.train_loss[-1]:.4f}", monitor_name: f"{monitor:.4f}"})
        stopper.update(epoch, monitor, monitored)
        if stopper.should_stop:
            break
    bar.close()
    history.best_epoch = stopper.best_epoch
    assert stopper.best_state is not None
    net.load_state_dict(stopper.best_state)
    net.eval()
    return history


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"TrainingParams": "TrainingConfig"})
