"""DQN for mode switching: the paper's Algorithm 1, CleanRL-style, in one readable file.

Main network Q and target network Q~, replay buffer of capacity kappa, epsilon-greedy with a
linear decay, target copy every C gradient steps, mean-squared Bellman error
Y = R + gamma max_a Q~(S', a) (Y = R at the end of a task). Written for speed: many environments
stepped at once by ``ModeSwitchVectorEnv`` and one gradient step per vector step (so the update
to data ratio is 1 / num_envs), a numpy replay buffer, a small MLP on the CPU.

The loss is the Huber loss on the Bellman error by default (the "error clipping" of Mnih et
al. 2015, and SB3's default), on unscaled rewards. The paper's mean-squared Bellman error is
``loss="mse"``: measured on the default data set it never settled (held-out load reduction
swinging between 0.03 and 0.99 from one evaluation to the next, three seeds, with or without
reward scaling or gradient clipping), while the Huber loss holds the oracle's 0.997 from 30k
steps on (docs/switching.md). Double DQN, dueling heads and n-step targets are options, off by
default. ``n_step`` > 1 bootstraps from the state
n slots later, Y = r_t + ... + gamma^(n-1) r_(t+n-1) + gamma^n max_a Q~(S_(t+n), a) (the n-step
return of Rainbow): with gamma = 1 and the completion bonus paid only after the last of ~340
slots, one-step targets move the bonus back one slot per target copy, too slowly for the values
at the start of a task to converge in the paper's 100k steps.

With ``EnvConfig(reward="constrained")`` the agent solves the constrained problem "most
autonomous slots subject to mean task success >= psi" by a Lagrangian: two Q heads, one for the
slot rewards (load) and one for the task success the environment reports at the end of each
episode, acting greedily on Q_load + lambda Q_task. lambda is learned by dual ascent, from a
greedy pass over the training episodes every ``lagrange_interval`` steps once exploration has
decayed (raised when their mean
task success is below psi + ``constraint_margin``, lowered above), and set at the end
(``fit_multiplier``: a log grid, then bisection) to the smallest value whose greedy policy meets
the target on the training episodes with ``constraint_confidence`` (a one-sided lower bound of
their mean task success, so that the constraint also holds on episodes not trained on).
Keeping the two returns apart means a change of lambda needs no relearning (the targets use the
current lambda only to pick the next action), the way PPO-Lagrangian keeps a cost critic beside
its reward critic.

Checkpoints (``<out>/checkpoints/step-<N>/``) hold the networks and Adam state as safetensors,
the replay buffer and environment state as NPZ and the counters, RNG states and log as JSON; a
checkpoint is written to a temporary folder, renamed, and only then named in ``latest.json``, so
a run killed at any moment (kill -9) resumes from the last complete checkpoint.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import time
import zipfile
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from statistics import NormalDist
from typing import Any, NamedTuple

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as save_safetensors
from torch import nn
from tqdm import tqdm

from modeswitch.atomic import save_npz, write_bytes, write_json
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.switching.env import CompletionLike, EnvArrays, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.rules import AUTO
from modeswitch.switching.vector_env import ModeSwitchVectorEnv

CHECKPOINT_VERSION = 3  # the layout of checkpoints/step-N/ (state.json and its files)
AGENT_VERSION = 3  # the layout of an agent folder's agent.json
LOSSES = ("mse", "huber")


@dataclass(frozen=True)
class DQNConfig:
    """Every hyper-parameter of the agent and its training run (steps count env steps)."""

    total_steps: int = 300_000
    num_envs: int = 128
    learning_rate: float = 5e-4
    buffer_size: int = 100_000  # kappa
    gamma: float = 1.0  # episodic task: the completion bonus at the end must not be discounted away
    target_update_interval: int = 250  # C, in gradient steps
    batch_size: int = 256
    # A random exploratory action switches modes with this probability (1/50: a random run
    # switches about every 50 slots, spreading first switches over the whole task).
    explore_switch_probability: float = 0.02
    start_epsilon: float = 1.0
    end_epsilon: float = 0.02
    exploration_fraction: float = 0.4
    learning_starts: int = 10_000
    updates_per_step: int = 1
    hidden_sizes: tuple[int, ...] = (64, 64)
    loss: str = "huber"
    double_dqn: bool = False
    n_step: int = 1  # 1: the paper's one-step target
    dueling: bool = False
    reward_scale: float = 1.0
    max_grad_norm: float | None = None  # None: no clipping (the paper's plain SGD update)
    seed: int = 0
    torch_threads: int = 1
    log_interval: int = 10_000
    eval_interval: int = 0  # 0: no greedy evaluation during training
    checkpoint_interval: int = 50_000
    # The Lagrange multiplier (reward="constrained" only).
    lagrange_init: float = 1.0
    lagrange_lr: float = 1.0  # log-space step per unit of constraint violation
    lagrange_interval: int = 5_000  # env steps between dual updates
    lagrange_max: float = 1_000.0
    constraint_margin: float = 0.0  # training target: task success >= psi + margin ...
    # ... for the one-sided lower confidence bound of the training episodes' mean at this level
    # (0.5: the mean itself); without it a multiplier that just meets psi on the training
    # episodes misses it on held-out ones about half of the time.
    constraint_confidence: float = 0.95

    def __post_init__(self) -> None:
        object.__setattr__(self, "hidden_sizes", tuple(int(h) for h in self.hidden_sizes))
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


class QNetwork(nn.Module):
    """Q(S, .) for the two actions from the flat state [L(t), T(t), M(t)], one row of action
    values per return (``returns`` heads on one body): output (batch, returns * actions).

    ``dueling``: Q = V(S) + A(S, a) - mean_a A(S, a) (Wang et al. 2016). Switching one slot
    earlier or later changes the return by about 1/Z of it, so the action gap is tiny next to
    the value; a separate advantage head learns it without fighting the value's scale.
    """

    def __init__(
        self,
        obs_dim: int,
        hidden_sizes: tuple[int, ...],
        n_actions: int = 2,
        dueling: bool = False,
        returns: int = 1,
    ) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        width = obs_dim
        for h in hidden_sizes:
            layers += [nn.Linear(width, h), nn.ReLU()]
            width = h
        self.body = nn.Sequential(*layers)
        per_return = n_actions + 1 if dueling else n_actions
        self.head = nn.Linear(width, returns * per_return)
        self.obs_dim, self.dueling, self.returns = obs_dim, dueling, returns
        self.n_actions = n_actions

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        out = self.head(self.body(obs)).reshape(obs.shape[0], self.returns, -1)
        if self.dueling:
            value, advantage = out[:, :, :1], out[:, :, 1:]
            out = value + advantage - advantage.mean(dim=2, keepdim=True)
        return out.reshape(obs.shape[0], -1)

    def per_return(self, obs: torch.Tensor) -> torch.Tensor:
        """(batch, returns, actions)."""
        return self.forward(obs).reshape(obs.shape[0], self.returns, self.n_actions)


def scalarised(q_values: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """sum_h w_h Q_h(S, a) from (batch, returns * actions) values: (batch, actions)."""
    per = q_values.reshape(q_values.shape[0], weights.shape[0], -1)
    return (per * weights[None, :, None]).sum(dim=1)


class ReplayBuffer:
    """Circular numpy buffer of transitions <S, A, R, S', done> with capacity kappa."""

    def __init__(self, capacity: int, obs_dim: int, returns: int = 1) -> None:
        self.capacity = capacity
        self.obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_dim), dtype=np.float32)
        self.actions = np.zeros(capacity, dtype=np.int64)
        self.rewards = np.zeros((capacity, returns), dtype=np.float32)
        self.dones = np.zeros(capacity, dtype=np.float32)
        self.discounts = np.zeros(capacity, dtype=np.float32)  # gamma^k of the bootstrap
        self.pos = 0
        self.size = 0

    def add(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        dones: np.ndarray,
        discounts: np.ndarray,
    ) -> None:
        n = obs.shape[0]
        if n == 0:
            return
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.next_obs[idx] = obs, next_obs
        self.actions[idx], self.dones[idx] = actions, dones
        self.rewards[idx] = np.asarray(rewards).reshape(n, -1)
        self.discounts[idx] = discounts
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> tuple[torch.Tensor, ...]:
        idx = rng.integers(0, self.size, size=batch_size)
        return (
            torch.from_numpy(self.obs[idx]),
            torch.from_numpy(self.actions[idx]),
            torch.from_numpy(self.rewards[idx]),
            torch.from_numpy(self.next_obs[idx]),
            torch.from_numpy(self.dones[idx]),
            torch.from_numpy(self.discounts[idx]),
        )

    def arrays(self) -> dict[str, np.ndarray]:
        n = self.size
        return {
            "obs": self.obs[:n],
            "next_obs": self.next_obs[:n],
            "actions": self.actions[:n],
            "rewards": self.rewards[:n],
            "dones": self.dones[:n],
            "discounts": self.discounts[:n],
            "pos": np.array(self.pos),
            "size": np.array(self.size),
        }

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        n = int(arrays["size"])
        for name in ("obs", "next_obs", "actions", "rewards", "dones", "discounts"):
            getattr(self, name)[:n] = arrays[name]
        self.pos, self.size = int(arrays["pos"]), n


class NStepWindow:
    """The last n transitions of every environment, turned into n-step transitions.

    ``push`` takes one vector step and returns the transitions it completes: for each
    environment whose window is full, the oldest entry with its n-step return and S_(t+n); for
    each environment whose episode just ended, every pending entry with its partial return and
    done = 1. Entries never span two episodes. With n = 1 it returns the step unchanged.
    """

    def __init__(self, n: int, num_envs: int, obs_dim: int, gamma: float, returns: int = 1) -> None:
        self.n, self.gamma = n, gamma
        self.obs = np.zeros((n, num_envs, obs_dim), dtype=np.float32)
        self.actions = np.zeros((n, num_envs), dtype=np.int64)
        self.rewards = np.zeros((n, num_envs, returns), dtype=np.float64)
        self.pending = np.zeros(num_envs, dtype=np.int64)  # entries waiting, <= n - 1 between steps
        self.head = 0  # ring slot the next push writes

    def push(
        self,
        obs: np.ndarray,
        actions: np.ndarray,
        rewards: np.ndarray,
        next_obs: np.ndarray,
        terminated: np.ndarray,
    ) -> tuple[np.ndarray, ...]:
        n, h = self.n, self.head
        self.obs[h], self.actions[h] = obs, actions
        self.rewards[h] = np.asarray(rewards, dtype=np.float64).reshape(self.rewards.shape[1:])
        self.pending += 1
        self.head = (h + 1) % n
        out_env, out_age = [], []
        for age in range(n):  # age 0: the entry just pushed
            ready = (self.pending > age) & (terminated | ((age == n - 1) & ~terminated))
            envs = np.flatnonzero(ready)
            out_env.append(envs)
            out_age.append(np.full(envs.shape, age))
        env = np.concatenate(out_env)
        age = np.concatenate(out_age)
        slot = (h - age) % n
        returns = np.zeros((env.shape[0], self.rewards.shape[2]), dtype=np.float64)
        for k in range(n):  # the reward k slots after each entry, while within its age
            within = (k <= age)[:, None]
            returns += np.where(within, self.gamma**k * self.rewards[(slot + k) % n, env], 0.0)
        dones = terminated[env].astype(np.float32)
        discounts = np.where(dones > 0, 0.0, self.gamma ** (age + 1)).astype(np.float32)
        self.pending = np.where(terminated, 0, np.minimum(self.pending, n - 1))
        out_returns = returns[:, 0] if returns.shape[1] == 1 else returns
        return (
            self.obs[slot, env],
            self.actions[slot, env],
            out_returns.astype(np.float32),
            next_obs[env],
            dones,
            discounts,
        )

    def state(self) -> dict[str, np.ndarray]:
        return {
            "obs": self.obs,
            "actions": self.actions,
            "rewards": self.rewards,
            "pending": self.pending,
            "head": np.array(self.head),
        }

    def restore(self, arrays: dict[str, np.ndarray]) -> None:
        self.obs[:], self.actions[:], self.rewards[:] = (
            arrays["obs"],
            arrays["actions"],
            arrays["rewards"],
        )
        self.pending[:] = arrays["pending"]
        self.head = int(arrays["head"])


class DQNPolicy:
    """The trained agent: greedy actions argmax_a Q(S, a) for a batch of observations (with
    two returns, argmax_a Q_load(S, a) + lagrange Q_task(S, a))."""

    def __init__(self, q_network: QNetwork, lagrange: float | None = None) -> None:
        self.q_network = q_network.eval()
        self.lagrange = lagrange
        self.weights = return_weights(q_network.returns, lagrange)

    @torch.no_grad()
    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return self.q_values(obs).argmax(axis=1)

    @torch.no_grad()
    def q_values(self, obs: np.ndarray) -> np.ndarray:
        q = self.q_network(torch.as_tensor(obs, dtype=torch.float32))
        return scalarised(q, self.weights).numpy()


def return_weights(returns: int, lagrange: float | None) -> torch.Tensor:
    if returns == 1:
        return torch.ones(1)
    if lagrange is None:
        raise ModeswitchError("a two-return Q network needs its Lagrange multiplier")
    return torch.tensor([1.0, float(lagrange)])


@dataclass
class TrainingState:
    """Counters and running statistics that a checkpoint carries besides the big arrays."""

    vector_step: int = 0
    gradient_steps: int = 0
    wall_s: float = 0.0
    log: list[dict[str, float]] = field(default_factory=list)
    window: dict[str, list[float]] = field(default_factory=dict)
    running_return: np.ndarray | None = None
    lagrange: float | None = None

    @property
    def env_steps(self) -> int:
        return self.vector_step


@dataclass
class TrainingRun:
    """Everything a training run changes and a checkpoint saves and restores."""

    q: QNetwork
    target: QNetwork
    optimizer: torch.optim.Optimizer
    buffer: ReplayBuffer
    window: NStepWindow
    envs: ModeSwitchVectorEnv
    state: TrainingState
    rng: np.random.Generator


def train(
    config: DQNConfig,
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None = None,
    *,
    out_dir: str | Path | None = None,
    resume: bool = True,
    eval_table: EpisodeTable | None = None,
    progress: bool = True,
    stop_after_steps: int | None = None,
) -> tuple[DQNPolicy, list[dict[str, float]]]:
    """Train a DQN on the episodes of ``table``; returns the greedy policy and the log rows.

    With ``out_dir`` it checkpoints every ``checkpoint_interval`` env steps and, with
    ``resume``, continues from the latest complete checkpoint there. ``stop_after_steps``
    simulates an interruption: the run stops once it has made that many env steps, with no final
    checkpoint (what a kill leaves behind).
    """
    torch.set_num_threads(config.torch_threads)
    env_config = env_config or EnvConfig()
    torch.manual_seed(config.seed)
    envs = ModeSwitchVectorEnv(table, completion, config.num_envs, env_config)
    obs, _ = envs.reset(seed=config.seed)
    obs_dim = envs.single_observation_space.shape[0]
    returns = 2 if env_config.reward == "constrained" else 1
    mode_column = envs.arrays.n_classes + 1
    q = QNetwork(obs_dim, config.hidden_sizes, dueling=config.dueling, returns=returns)
    target = QNetwork(obs_dim, config.hidden_sizes, dueling=config.dueling, returns=returns)
    target.load_state_dict(q.state_dict())
    optimizer = torch.optim.Adam(q.parameters(), lr=config.learning_rate, fused=True)
    buffer = ReplayBuffer(config.buffer_size, obs_dim, returns)
    window = NStepWindow(config.n_step, config.num_envs, obs_dim, config.gamma, returns)
    rng = np.random.default_rng(config.seed)
    state = TrainingState(lagrange=config.lagrange_init if returns == 2 else None)
    dual_arrays = (
        EnvArrays(table, completion, replace(env_config, episode_order="sequential"))
        if returns == 2
        else None
    )
    run = TrainingRun(q, target, optimizer, buffer, window, envs, state, rng)
    ckpt_dir = Path(out_dir) / "checkpoints" if out_dir is not None else None
    problem = problem_key(table, completion, env_config) if ckpt_dir is not None else None
    if ckpt_dir is not None and resume and (ckpt_dir / "latest.json").is_file():
        obs = load_checkpoint(ckpt_dir, config, run, problem=problem)
    evaluator = _make_evaluator(eval_table, completion, env_config, envs.arrays)
    n = config.num_envs
    bar = tqdm(
        total=config.total_steps,
        initial=state.env_steps,
        unit="step",
        desc="DQN",
        disable=not progress,
        mininterval=0.5,
    )
    started = time.perf_counter() - state.wall_s
    while state.env_steps < config.total_steps:
        if stop_after_steps is not None and state.env_steps >= stop_after_steps:
            break
        epsilon = config.epsilon(state.env_steps)
        weights = return_weights(returns, state.lagrange)
        actions = _epsilon_greedy(
            q,
            obs,
            epsilon,
            rng,
            config.explore_switch_probability,
            weights,
            None if returns == 1 else mode_column,
        )
        next_obs, rewards, terminated, _, infos = envs.step(actions)
        real_next = np.where(terminated[:, None], infos.get("final_obs", next_obs), next_obs)
        buffer.add(
            *window.push(
                obs,
                actions,
                _reward_rows(rewards, terminated, infos, returns, config.reward_scale),
                real_next,
                terminated,
            )
        )
        obs = next_obs
        state.vector_step += n
        _record_episodes(state, rewards, terminated, infos)
        if state.env_steps >= config.learning_starts and buffer.size >= config.batch_size:
            for _ in range(config.updates_per_step):
                loss = _gradient_step(config, q, target, optimizer, buffer, rng, weights)
                state.gradient_steps += 1
                state.window.setdefault("loss", []).append(loss)
                if state.gradient_steps % config.target_update_interval == 0:
                    target.load_state_dict(q.state_dict())
            if (
                returns == 2
                and state.env_steps >= config.exploration_fraction * config.total_steps
                and _crossed(state.env_steps, n, config.lagrange_interval)
            ):
                _dual_step(state, config, q, table, completion, env_config, dual_arrays)
        bar.update(n)
        state.wall_s = time.perf_counter() - started
        if (
            _crossed(state.env_steps, n, config.log_interval)
            or state.env_steps >= config.total_steps
        ):
            logging_started = time.perf_counter()
            row = _statistics_row(state, epsilon)
            if evaluator is not None and _evaluation_due(state, config):
                row.update(_evaluation_columns(evaluator, q, state.lagrange))
            _clear_statistics(state.window)
            state.log.append(row)
            started += time.perf_counter() - logging_started  # wall_s excludes evaluations
            bar.set_postfix(P_o=f"{row.get('P_o', float('nan')):.3f}", eps=f"{epsilon:.2f}")
        if ckpt_dir is not None and _crossed(state.env_steps, n, config.checkpoint_interval):
            save_checkpoint(ckpt_dir, config, run, obs, problem=problem)
    bar.close()
    if returns == 2 and state.env_steps >= config.total_steps:
        state.lagrange = fit_multiplier(
            q,
            table,
            completion,
            env_config,
            env_config.psi + config.constraint_margin,
            config.lagrange_max,
            dual_arrays,
            confidence=config.constraint_confidence,
        )
        if state.log:
            state.log[-1]["lagrange_fitted"] = state.lagrange
    return DQNPolicy(q, state.lagrange), state.log


def _reward_rows(
    rewards: np.ndarray, terminated: np.ndarray, infos: dict[str, Any], returns: int, scale: float
) -> np.ndarray:
    """Per env the rewards of each return: [slot rewards] or [slot rewards, task success]."""
    load = (rewards * scale)[:, None]
    if returns == 1:
        return load
    task = np.where(terminated, np.asarray(infos.get("task_success", 0.0), dtype=float), 0.0)
    return np.concatenate([load, task[:, None]], axis=1)


class GreedyResult(NamedTuple):
    """The greedy policy over every episode once: mean task success, its standard error over
    the episodes, and mean load reduction."""

    success: float
    reduction: float
    success_sem: float = 0.0

    def success_bound(self, confidence: float) -> float:
        """One-sided lower confidence bound of the mean task success (normal approximation)."""
        return self.success - NormalDist().inv_cdf(confidence) * self.success_sem


def greedy_task_success(
    q: QNetwork,
    lagrange: float,
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig,
    arrays: EnvArrays | None = None,
) -> GreedyResult:
    """The greedy policy at ``lagrange`` over every episode of ``table`` once."""
    from modeswitch.switching.evaluate import rollout

    was_training = q.training
    result = rollout(DQNPolicy(q, lagrange), table, completion, env_config, arrays=arrays)
    q.train(was_training)
    task = np.asarray(result["task_success"], dtype=np.float64).reshape(-1)
    sem = float(task.std(ddof=1) / np.sqrt(task.size)) if task.size > 1 else 0.0
    return GreedyResult(float(task.mean()), float(np.mean(result["load_reduction"])), sem)


def _dual_step(
    state: TrainingState,
    config: DQNConfig,
    q: QNetwork,
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig,
    arrays: EnvArrays,
) -> None:
    """lambda <- lambda exp(lr (target - task success)), clipped to [1e-3, lagrange_max]."""
    assert state.lagrange is not None
    result = greedy_task_success(q, state.lagrange, table, completion, env_config, arrays)
    success = result.success
    gap = (
        env_config.psi
        + config.constraint_margin
        - result.success_bound(config.constraint_confidence)
    )
    state.lagrange = float(
        np.clip(state.lagrange * np.exp(config.lagrange_lr * gap), 1e-3, config.lagrange_max)
    )
    state.window.setdefault("greedy_task_success", []).append(success)


def fit_multiplier(
    q: QNetwork,
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig,
    target: float,
    lagrange_max: float = 1_000.0,
    arrays: EnvArrays | None = None,
    grid: int = 25,
    iterations: int = 8,
    confidence: float = 0.5,
) -> float:
    """The smallest lambda whose greedy policy reaches mean task success ``target`` on
    ``table`` (its lower bound at ``confidence``; 0.5: the mean): the dual step made exact for
    the learned Q_load and Q_task.

    Task success is not monotone in lambda once the Q heads are estimates: at very large lambda
    the policy follows Q_task's noise and often never switches (P_mu, below a target above
    psi). So a log grid over [1e-3, lagrange_max] finds the first feasible lambda and a
    bisection refines it against the grid point below. When no grid point is feasible it
    returns the one with the highest task success (the smallest of equals)."""
    lambdas = np.geomspace(1e-3, lagrange_max, grid)

    def success(lagrange: float) -> float:
        result = greedy_task_success(q, lagrange, table, completion, env_config, arrays)
        return result.success_bound(confidence)

    scores = []
    for i, lagrange in enumerate(lambdas):
        scores.append(success(float(lagrange)))
        if scores[-1] >= target:
            if i == 0:
                return float(lagrange)
            low, high = np.log(lambdas[i - 1]), np.log(lagrange)
            for _ in range(iterations):
                mid = 0.5 * (low + high)
                if success(float(np.exp(mid))) >= target:
                    high = mid
                else:
                    low = mid
            return float(np.exp(high))
    return float(lambdas[int(np.argmax(scores))])


def _crossed(step: int, increment: int, interval: int) -> bool:
    return step // interval > (step - increment) // interval


@torch.no_grad()
def _epsilon_greedy(
    q: QNetwork,
    obs: np.ndarray,
    epsilon: float,
    rng: np.random.Generator,
    switch_probability: float = 0.5,
    weights: torch.Tensor | None = None,
    mode_column: int | None = None,
) -> np.ndarray:
    """Greedy actions, or with probability epsilon a random one that is "switch" with
    ``switch_probability``: with 0.5 a random policy toggles the mode every other slot, so it
    never meets an episode that switched once and completed, and never sees the bonus.

    With ``mode_column`` a random action never leaves autonomy: a random return to the operator
    restarts the judged switch at a random later slot, and with Monte-Carlo targets that noise
    lands on every earlier decision of the episode (the constrained problem)."""
    random_actions = (rng.random(obs.shape[0]) < switch_probability).astype(np.int64)
    if mode_column is not None:
        random_actions[obs[:, mode_column] == AUTO] = 0
    explore = rng.random(obs.shape[0]) < epsilon
    if explore.all():  # the warm-up: no need to ask the network
        return random_actions
    weights = torch.ones(1) if weights is None else weights
    greedy = scalarised(q(torch.from_numpy(obs)), weights).argmax(dim=1).numpy()
    return np.where(explore, random_actions, greedy)


def _gradient_step(
    config: DQNConfig,
    q: QNetwork,
    target: QNetwork,
    optimizer: torch.optim.Optimizer,
    buffer: ReplayBuffer,
    rng: np.random.Generator,
    weights: torch.Tensor | None = None,
) -> float:
    """One step on every return's Bellman error; the next action is the greedy one of the
    weighted sum (of the online network with ``double_dqn``), shared by all returns."""
    obs, actions, rewards, next_obs, dones, discounts = buffer.sample(config.batch_size, rng)
    weights = torch.ones(1) if weights is None else weights
    with torch.no_grad():
        next_target = target.per_return(next_obs)  # (B, returns, actions)
        chooser = q(next_obs) if config.double_dqn else next_target.reshape(len(obs), -1)
        best = scalarised(chooser, weights).argmax(dim=1)
        next_value = next_target[torch.arange(len(obs)), :, best]  # (B, returns)
        y = rewards + (discounts * (1.0 - dones))[:, None] * next_value
    predicted = q.per_return(obs)[torch.arange(len(obs)), :, actions]
    if config.loss == "mse":
        loss = torch.nn.functional.mse_loss(predicted, y)
    else:
        loss = torch.nn.functional.smooth_l1_loss(predicted, y)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    if config.max_grad_norm is not None:
        nn.utils.clip_grad_norm_(q.parameters(), config.max_grad_norm)
    optimizer.step()
    return float(loss.detach())


_EPISODE_KEYS = ("P_o", "success", "task_success", "load_reduction", "switches", "fallbacks")
_LOGGED_KEYS = ("loss", "return", *_EPISODE_KEYS, "greedy_task_success")


def _record_episodes(
    state: TrainingState, rewards: np.ndarray, terminated: np.ndarray, infos: dict[str, Any]
) -> None:
    if state.running_return is None:
        state.running_return = np.zeros(rewards.shape[0])
    state.running_return += rewards
    if not terminated.any():
        return
    done = np.flatnonzero(terminated)
    state.window.setdefault("return", []).extend(state.running_return[done].tolist())
    state.running_return[done] = 0.0
    for key in _EPISODE_KEYS:
        state.window.setdefault(key, []).extend(np.asarray(infos[key][done], float).tolist())


def _statistics_row(state: TrainingState, epsilon: float) -> dict[str, float]:
    """A log row: the counters and the means of the statistics gathered since the last row."""
    w = state.window
    row: dict[str, float] = {
        "step": state.env_steps,
        "epsilon": epsilon,
        "gradient_steps": state.gradient_steps,
        "wall_s": round(state.wall_s, 3),
        "steps_per_s": state.env_steps / max(state.wall_s, 1e-9),
        "episodes": len(w.get("return", [])),
    }
    for key in _LOGGED_KEYS:
        values = w.get(key, [])
        row[key] = float(np.mean(values)) if values else float("nan")
    if state.lagrange is not None:
        row["lagrange"] = state.lagrange
    return row


def _evaluation_due(state: TrainingState, config: DQNConfig) -> bool:
    """A greedy evaluation every ``eval_interval`` env steps (0: never) and at the end."""
    return bool(config.eval_interval) and (
        _crossed(state.env_steps, config.num_envs, config.eval_interval)
        or state.env_steps >= config.total_steps
    )


def _evaluation_columns(
    evaluator: Callable[[DQNPolicy], dict[str, float]], q: QNetwork, lagrange: float | None
) -> dict[str, float]:
    """The greedy policy's held-out results as ``eval_*`` log columns (q left in training)."""
    columns = {f"eval_{k}": v for k, v in evaluator(DQNPolicy(q, lagrange)).items()}
    q.train()
    return columns


def _clear_statistics(window: dict[str, list[float]]) -> None:
    """Start the next log row's statistics afresh."""
    for key in _LOGGED_KEYS:
        window.pop(key, None)


def _make_evaluator(
    table: EpisodeTable | None,
    completion: CompletionLike,
    env_config: EnvConfig,
    train_arrays: EnvArrays,
) -> Callable[[DQNPolicy], dict[str, float]] | None:
    if table is None:
        return None
    from modeswitch.switching.evaluate import rollout, summarise

    config = EnvConfig.from_dict(
        {**env_config.to_dict(), "reference_length": train_arrays.reference_length}
    )

    def evaluate(policy: DQNPolicy) -> dict[str, float]:
        result = summarise(rollout(policy, table, completion, config))
        return {
            k: result[k]
            for k in (
                "mean_return",
                "task_completion_probability",
                "success_rate",
                "task_success",
                "comm_load_reduction",
            )
        }

    return evaluate


# ---------------------------------------------------------------------------------------------
# Checkpoints


def problem_key(table: EpisodeTable, completion: CompletionLike, env_config: EnvConfig) -> str:
    """SHA-256 of what a run is trained on: the belief table, the completion model and the
    environment's options (a resumed run must be on the same problem)."""
    digest = hashlib.sha256()
    for array in (table.beliefs, table.offsets, table.labels):
        digest.update(np.ascontiguousarray(array).tobytes())
    describe = getattr(completion, "describe", None)
    model = (
        describe()
        if callable(describe)
        else {"rho": completion.rho, "eps_d": completion.eps_d, "eps_q": completion.eps_q}
    )
    digest.update(
        json.dumps(
            {"env": env_config.to_dict(), "completion": model}, sort_keys=True, default=str
        ).encode()
    )
    return digest.hexdigest()


def save_checkpoint(
    ckpt_dir: Path,
    config: DQNConfig,
    run: TrainingRun,
    obs: np.ndarray,
    keep: int = 2,
    problem: str | None = None,
) -> Path:
    """Write a complete checkpoint folder, then point ``latest.json`` at it (both atomic)."""
    name = f"step-{run.state.env_steps:012d}"
    final = ckpt_dir / name
    tmp = ckpt_dir / f".{name}.tmp"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    tensors = {f"q.{k}": v.contiguous() for k, v in run.q.state_dict().items()}
    tensors.update({f"target.{k}": v.contiguous() for k, v in run.target.state_dict().items()})
    write_bytes(tmp / "networks.safetensors", save_safetensors(tensors))
    opt_tensors, opt_meta = _flatten_optimizer(run.optimizer)
    write_bytes(tmp / "optimizer.safetensors", save_safetensors(opt_tensors))
    env_state = run.envs.get_state()
    save_npz(tmp / "replay.npz", **run.buffer.arrays())
    save_npz(
        tmp / "env.npz",
        obs=obs,
        **{f"env.{k}": v for k, v in env_state["arrays"].items()},
        **{f"nstep.{k}": v for k, v in run.window.state().items()},
    )
    write_json(
        tmp / "state.json",
        {
            "version": CHECKPOINT_VERSION,
            "config": config.to_dict(),
            "problem": problem,
            **_counters(run.state),
            "optimizer": opt_meta,
            "rng": run.rng.bit_generator.state,
            "env_rngs": env_state["rngs"],
        },
    )
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    write_json(ckpt_dir / "latest.json", {"checkpoint": name, "step": run.state.env_steps})
    for old in sorted(ckpt_dir.glob("step-*"))[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _counters(state: TrainingState) -> dict[str, Any]:
    """``state`` as state.json's fields."""
    running = None if state.running_return is None else state.running_return.tolist()
    return {
        "vector_step": state.vector_step,
        "gradient_steps": state.gradient_steps,
        "wall_s": state.wall_s,
        "log": state.log,
        "window": state.window,
        "running_return": running,
        "lagrange": state.lagrange,
    }


def _restore_counters(state: TrainingState, meta: dict[str, Any]) -> None:
    state.vector_step, state.gradient_steps = meta["vector_step"], meta["gradient_steps"]
    state.wall_s, state.log, state.window = meta["wall_s"], meta["log"], meta["window"]
    if meta.get("running_return") is not None:
        state.running_return = np.array(meta["running_return"], dtype=np.float64)
    state.lagrange = meta.get("lagrange")


class _CheckpointFiles(NamedTuple):
    folder: Path
    meta: dict[str, Any]
    networks: dict[str, torch.Tensor]
    optimizer: dict[str, torch.Tensor]
    replay: dict[str, np.ndarray]
    env: dict[str, np.ndarray]


def load_checkpoint(
    ckpt_dir: Path, config: DQNConfig, run: TrainingRun, problem: str | None = None
) -> np.ndarray:
    """Restore everything ``save_checkpoint`` wrote into ``run``; returns the current
    observations."""
    files = _read_checkpoint(ckpt_dir)
    _check_checkpoint(files, config, problem)
    nets, meta = files.networks, files.meta
    try:
        run.q.load_state_dict({k[2:]: v for k, v in nets.items() if k.startswith("q.")})
        run.target.load_state_dict({k[7:]: v for k, v in nets.items() if k.startswith("target.")})
        run.optimizer.load_state_dict(_unflatten_optimizer(files.optimizer, meta["optimizer"]))
    except (RuntimeError, ValueError) as exc:  # another reward, observation or network
        raise ModeswitchError(
            f"{files.folder}: the checkpoint was trained on a different problem "
            f"({exc.__class__.__name__}); use a fresh --out"
        ) from None
    run.buffer.restore(files.replay)
    run.window.restore({k[6:]: v for k, v in files.env.items() if k.startswith("nstep.")})
    run.envs.set_state(
        {
            "arrays": {k[4:]: v for k, v in files.env.items() if k.startswith("env.")},
            "rngs": meta["env_rngs"],
        }
    )
    run.rng.bit_generator.state = meta["rng"]
    _restore_counters(run.state, meta)
    return files.env["obs"]


def _read_checkpoint(ckpt_dir: Path) -> _CheckpointFiles:
    """The files of the checkpoint ``latest.json`` names."""
    try:
        latest = json.loads((ckpt_dir / "latest.json").read_text(encoding="utf-8"))
        folder = ckpt_dir / latest["checkpoint"]
        meta = json.loads((folder / "state.json").read_text(encoding="utf-8"))
        nets = load_file(str(folder / "networks.safetensors"))
        opt_tensors = load_file(str(folder / "optimizer.safetensors"))
        with np.load(folder / "replay.npz", allow_pickle=False) as npz:
            replay = {k: npz[k] for k in npz.files}
        with np.load(folder / "env.npz", allow_pickle=False) as npz:
            env_arrays = {k: npz[k] for k in npz.files}
    except (
        OSError,
        KeyError,
        TypeError,
        ValueError,
        EOFError,
        zipfile.BadZipFile,
        SafetensorError,
    ) as exc:
        raise ModelFileError(f"{ckpt_dir}: cannot read the latest checkpoint ({exc})") from None
    return _CheckpointFiles(folder, meta, nets, opt_tensors, replay, env_arrays)


def _check_checkpoint(files: _CheckpointFiles, config: DQNConfig, problem: str | None) -> None:
    """A run resumes only a checkpoint of its own version, problem and configuration."""
    folder, meta = files.folder, files.meta
    if meta.get("version") != CHECKPOINT_VERSION:
        raise ModelFileError(
            f"{folder}: checkpoint version {meta.get('version')}, expected {CHECKPOINT_VERSION}"
        )
    if problem is not None and meta.get("problem") != problem:
        raise ModeswitchError(
            f"{folder}: the checkpoint was trained on another problem (belief "
            f"table, completion model or environment options differ); use a "
            f"fresh --out, or --no-resume to start afresh"
        )
    saved = DQNConfig.from_dict(meta["config"])
    if _resume_key(saved) != _resume_key(config):
        raise ModeswitchError(
            f"{folder}: the checkpoint was trained with a different "
            f"configuration; use a fresh --out or the same options"
        )


def _resume_key(config: DQNConfig) -> dict[str, Any]:
    """A resumed run may change how long it runs and how it logs, nothing else."""
    out = config.to_dict()
    for name in ("total_steps", "log_interval", "eval_interval", "checkpoint_interval"):
        out.pop(name)
    return out


def _flatten_optimizer(
    optimizer: torch.optim.Optimizer,
) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    sd = optimizer.state_dict()
    tensors: dict[str, torch.Tensor] = {}
    for index, slots in sd["state"].items():
        for key, value in slots.items():
            tensors[f"{index}.{key}"] = torch.as_tensor(value).contiguous()
    return tensors, {"param_groups": sd["param_groups"]}


def _unflatten_optimizer(tensors: dict[str, torch.Tensor], meta: dict[str, Any]) -> dict[str, Any]:
    state: dict[int, dict[str, torch.Tensor]] = {}
    for name, value in tensors.items():
        index, key = name.split(".", 1)
        state.setdefault(int(index), {})[key] = value
    return {"state": state, "param_groups": meta["param_groups"]}


# ---------------------------------------------------------------------------------------------
# Agent files


def save_agent(
    path: str | Path,
    policy: DQNPolicy,
    config: DQNConfig,
    env_config: EnvConfig,
    extra: dict[str, Any] | None = None,
) -> None:
    """An agent folder: ``q_network.safetensors`` (weights only) and ``agent.json``."""
    folder = Path(path)
    folder.mkdir(parents=True, exist_ok=True)
    weights = {k: v.contiguous() for k, v in policy.q_network.state_dict().items()}
    write_bytes(folder / "q_network.safetensors", save_safetensors(weights))
    digest = hashlib.sha256((folder / "q_network.safetensors").read_bytes()).hexdigest()
    write_json(
        folder / "agent.json",
        {
            "format": "modeswitch-dqn-agent",
            "version": AGENT_VERSION,
            "q_network_sha256": digest,
            "obs_dim": policy.q_network.obs_dim,
            "returns": policy.q_network.returns,
            "lagrange_multiplier": policy.lagrange,
            "dqn": config.to_dict(),
            "env": env_config.to_dict(),
            **(extra or {}),
        },
    )


def load_agent(path: str | Path) -> tuple[DQNPolicy, dict[str, Any]]:
    folder = Path(path)
    meta_path, weights_path = folder / "agent.json", folder / "q_network.safetensors"
    try:
        meta = json.loads(meta_path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ModelFileError(
            f"{meta_path}: no agent here (expected agent.json from 'modeswitch agent train')"
        ) from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{meta_path}: not a readable agent description ({exc})") from None
    if not isinstance(meta, dict):
        raise ModelFileError(f"{meta_path}: expected a JSON object, got {type(meta).__name__}")
    version = meta.get("version", 1)
    if not isinstance(version, int) or not 1 <= version <= AGENT_VERSION:
        raise ModelFileError(
            f"{meta_path}: field 'version' is {version!r}; this modeswitch reads agents of "
            f"versions 1..{AGENT_VERSION}"
        )
    if meta.get("format") != "modeswitch-dqn-agent":
        raise ModelFileError(
            f"{meta_path}: field 'format' is {meta.get('format')!r}, expected "
            f"'modeswitch-dqn-agent'"
        )
    expected = meta.get("q_network_sha256")  # absent in agents saved before it was recorded
    if (
        expected is not None
        and weights_path.is_file()
        and hashlib.sha256(weights_path.read_bytes()).hexdigest() != expected
    ):
        raise ModelFileError(
            f"{weights_path}: the weights do not match agent.json's "
            f"q_network_sha256: the file is corrupt"
        )
    try:
        config = DQNConfig.from_dict(meta["dqn"])
        q = QNetwork(
            int(meta["obs_dim"]),
            config.hidden_sizes,
            dueling=config.dueling,
            returns=int(meta.get("returns", 1)),
        )
        q.load_state_dict(load_file(str(weights_path)))
        policy = DQNPolicy(q, meta.get("lagrange_multiplier"))
    except (
        OSError,
        KeyError,
        TypeError,
        RuntimeError,
        ValueError,
        SafetensorError,
        ModeswitchError,
    ) as exc:
        raise ModelFileError(
            f"{weights_path}: weights missing, corrupt or not matching "
            f"agent.json ({exc.__class__.__name__}: {exc})"
        ) from None
    return policy, meta
