"""Every hyper-parameter of the DQN and its training run, in one validated dataclass."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields
from typing import Any

from modeswitch.errors import ModeswitchError
from modeswitch.typed_fields import describe_fields, wrong_field_types

LOSSES = ("mse", "huber")
# upper bounds of what allocates: the replay buffer, the n-step window, the batches, threads
_MOST = {
    "buffer_size": 10**7,
    "n_step": 10_000,
    "num_envs": 2**16,
    "batch_size": 2**16,
    "torch_threads": 512,
}
_MOST_WIDTH = 8192  # a Q network's hidden layer


@dataclass(frozen=True)
class DQNConfig:
    """Every hyper-parameter of the agent and its training run (steps count env steps)."""

    total_steps: int = 300_000  # environment steps over all parallel environments
    num_envs: int = 128  # parallel environments stepped as one batch
    learning_rate: float = 5e-4  # Adam
    buffer_size: int = 100_000  # kappa
    gamma: float = 1.0  # episodic task: the completion bonus at the end must not be discounted away
    target_update_interval: int = 250  # C, in gradient steps
    batch_size: int = 256  # transitions per gradient step
    # A random exploratory action switches modes with this probability (1/50: a random run
    # switches about every 50 slots, spreading first switches over the whole task).
    explore_switch_probability: float = 0.02
    start_epsilon: float = 1.0  # epsilon-greedy exploration at the start ...
    end_epsilon: float = 0.02  # ... and after exploration_fraction of the steps
    exploration_fraction: float = 0.4  # share of total_steps over which epsilon falls linearly
    learning_starts: int = 10_000  # environment steps of random play before the first update
    updates_per_step: int = 1  # gradient steps per batch of environment steps
    hidden_sizes: tuple[int, ...] = (64, 64)  # widths of the Q network's hidden layers
    loss: str = "huber"  # TD loss: 'huber' or 'mse'
    double_dqn: bool = False  # the online network picks the target's action
    n_step: int = 1  # 1: the paper's one-step target
    dueling: bool = False  # separate value and advantage streams
    reward_scale: float = 1.0  # rewards are multiplied by this before learning
    max_grad_norm: float | None = None  # None: no clipping (the paper's plain SGD update)
    seed: int = 0  # network initialisation, exploration and replay sampling
    torch_threads: int = 1  # torch threads for the learner
    log_interval: int = 10_000  # environment steps between training-log rows
    eval_interval: int = 0  # 0: no greedy evaluation during training
    checkpoint_interval: int = 50_000  # environment steps between resumable checkpoints
    # The Lagrange multiplier (reward="constrained" only).
    lagrange_init: float = 1.0  # the multiplier lambda at the start
    lagrange_lr: float = 1.0  # log-space step per unit of constraint violation
    lagrange_interval: int = 5_000  # env steps between dual updates
    lagrange_max: float = 1_000.0  # the multiplier's upper clip
    constraint_margin: float = 0.0  # training target: task success >= psi + margin ...
    # ... for the one-sided lower confidence bound of the training episodes' mean at this level
    # (0.5: the mean itself); without it a multiplier that just meets psi on the training
    # episodes misses it on held-out ones about half of the time.
    constraint_confidence: float = 0.95

    def __post_init__(self) -> None:
        if wrong := wrong_field_types(self):
            raise ModeswitchError(f"DQNConfig: {describe_fields(self, wrong)}")
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
        self._check_sizes()
        positive = (
            "total_steps",
            "num_envs",
            "buffer_size",
            "target_update_interval",
            "batch_size",
            "updates_per_step",
            "log_interval",
            "checkpoint_interval",
            "torch_threads",
            "n_step",
            "lagrange_interval",
        )
        for name in positive:
            if int(getattr(self, name)) < 1:
                raise ModeswitchError(f"DQNConfig.{name} must be >= 1, got {getattr(self, name)}")
        if self.loss not in LOSSES:
            raise ModeswitchError(
                f"DQNConfig.loss must be one of {list(LOSSES)}, got {self.loss!r}"
            )
        if not 0.0 <= self.gamma <= 1.0 or not 0.0 < self.exploration_fraction <= 1.0:
            raise ModeswitchError(
                "DQNConfig.gamma must be in [0, 1] and exploration_fraction in (0, 1]"
            )
        if not 0.0 < self.explore_switch_probability <= 1.0:
            raise ModeswitchError(
                "DQNConfig.explore_switch_probability must be in (0, 1], got "
                f"{self.explore_switch_probability}"
            )
        if not 0.0 <= self.end_epsilon <= self.start_epsilon <= 1.0:
            raise ModeswitchError("DQNConfig needs 0 <= end_epsilon <= start_epsilon <= 1")
        if (
            not 1e-3 <= self.lagrange_init <= self.lagrange_max
            or self.lagrange_lr < 0
            or not (0.0 <= self.constraint_margin < 1.0)
            or not (0.5 <= self.constraint_confidence < 1.0)
        ):
            raise ModeswitchError(
                "DQNConfig needs 1e-3 <= lagrange_init <= lagrange_max, lagrange_lr >= 0, "
                "constraint_margin in [0, 1) and constraint_confidence in [0.5, 1)"
            )
        if self.learning_rate <= 0 or self.reward_scale <= 0 or not self.hidden_sizes:
            raise ModeswitchError(
                "DQNConfig.learning_rate and reward_scale must be > 0 and hidden_sizes non-empty"
            )

    def _check_sizes(self) -> None:
        """The sizes that allocate memory or threads, and the counts that may be zero."""
        for name, most in _MOST.items():
            value = getattr(self, name)
            if not 1 <= value <= most:
                raise ModeswitchError(f"DQNConfig.{name} must be in [1, {most}], got {value}")
        if not all(1 <= h <= _MOST_WIDTH for h in self.hidden_sizes):
            raise ModeswitchError(
                f"DQNConfig.hidden_sizes must be widths in [1, {_MOST_WIDTH}], "
                f"got {list(self.hidden_sizes)}"
            )
        for name in ("learning_starts", "eval_interval"):
            if getattr(self, name) < 0:
                raise ModeswitchError(f"DQNConfig.{name} must be >= 0, got {getattr(self, name)}")
        if self.max_grad_norm is not None and not 0 < self.max_grad_norm < float("inf"):
            raise ModeswitchError(
                f"DQNConfig.max_grad_norm must be > 0 (or None), got {self.max_grad_norm}"
            )

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> DQNConfig:
        known = {f.name for f in fields(cls)}
        unknown = set(data) - known
        if unknown:
            raise ModeswitchError(
                f"unknown DQN option(s) {sorted(unknown)}; known: {sorted(known)}"
            )
        return cls(**{k: tuple(v) if k == "hidden_sizes" else v for k, v in data.items()})

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        out["hidden_sizes"] = list(self.hidden_sizes)
        return out

    def epsilon(self, step: int) -> float:
        duration = self.exploration_fraction * self.total_steps
        slope = (self.end_epsilon - self.start_epsilon) / duration
        return max(slope * step + self.start_epsilon, self.end_epsilon)
