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

import functools
import time
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path
from typing import Any, ParamSpec, TypeVar

import numpy as np
import torch
from torch import nn
from tqdm import tqdm

from modeswitch.errors import ModeswitchError
from modeswitch.switching.agent_files import AGENT_VERSION, load_agent, save_agent
from modeswitch.switching.checkpoints import (
    CHECKPOINT_VERSION,
    TrainingRun,
    TrainingState,
    load_checkpoint,
    problem_key,
    save_checkpoint,
)
from modeswitch.switching.dqn_config import LOSSES, DQNConfig
from modeswitch.switching.env import CompletionLike, EnvArrays, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.multiplier import GreedyResult, fit_multiplier, greedy_task_success
from modeswitch.switching.qnetwork import DQNPolicy, QNetwork, return_weights, scalarised
from modeswitch.switching.replay import NStepWindow, ReplayBuffer
from modeswitch.switching.rules import AUTO
from modeswitch.switching.vector_env import ModeSwitchVectorEnv

P = ParamSpec("P")
R = TypeVar("R")

__all__ = [
    "AGENT_VERSION",
    "CHECKPOINT_VERSION",
    "LOSSES",
    "DQNConfig",
    "DQNPolicy",
    "GreedyResult",
    "NStepWindow",
    "QNetwork",
    "ReplayBuffer",
    "TrainingRun",
    "TrainingState",
    "fit_multiplier",
    "greedy_task_success",
    "load_agent",
    "load_checkpoint",
    "problem_key",
    "return_weights",
    "save_agent",
    "save_checkpoint",
    "scalarised",
    "train",
]


def _forked_torch_rng(function: Callable[P, R]) -> Callable[P, R]:
    """``function`` on a fork of torch's global RNG: it may seed it, the caller's stays as it
    was (the convention of every seeded fit here)."""

    @functools.wraps(function)
    def forked(*args: P.args, **kwargs: P.kwargs) -> R:
        with torch.random.fork_rng(devices=[]):
            return function(*args, **kwargs)

    return forked


@_forked_torch_rng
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
        # a run ends on the first block of num_envs steps that reaches total_steps
        if state.env_steps >= config.total_steps + config.num_envs:
            raise ModeswitchError(
                f"{ckpt_dir}: the latest checkpoint is at step {state.env_steps}, past the "
                f"{config.total_steps} steps asked for (--steps); ask for at least that many, "
                "or start afresh (--no-resume)"
            )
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
