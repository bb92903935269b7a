"""The agent stage: the DQN against conventional teleoperation, the threshold rule and the oracle.

The agent trains on the out-of-fold beliefs of every episode outside fold 0 and is evaluated on
fold 0's episodes, the same held-out episodes the closed-loop sessions use.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from modeswitch.atomic import write_json
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import ModeswitchError
from modeswitch.parallel import map_jobs, out_of_process
from modeswitch.switching import EnvConfig, EpisodeTable, recipe
from modeswitch.switching.baselines import (
    ThresholdPolicy,
    conventional_policy,
    fit_threshold,
    oracle_results,
)
from modeswitch.switching.dqn import DQNConfig, DQNPolicy, QNetwork, save_agent, train
from modeswitch.switching.evaluate import evaluate_policies, trace_episode
from modeswitch.switching.plots import plot_task_example, plot_training_curve


@dataclass(frozen=True)
class AgentStageConfig:
    dqn: dict[str, Any] = field(default_factory=dict)  # DQNConfig overrides
    env: dict[str, Any] = field(default_factory=dict)  # EnvConfig overrides
    rho: float = 0.85
    eps_d: float = 1e-5
    eps_q: float = 1e-5
    # The closed-loop task failure of the completion (the trajectory stage's executed eps_t):
    # the outcome the sessions measure; "rrmse" is the paper's mapping.
    eps_t_mapping: str = "executed"
    test_fold: int = 0
    # "constrained": mean task success >= psi by a learned Lagrange multiplier (switching.recipe);
    # "paper": the paper's reward, its slot reward scaled (recipe.PAPER_SLOT_REWARD_TOTAL).
    reward: str = "constrained"
    form: str = "corrected"  # the completion model's: "corrected" or the paper's
    seeds: tuple[int, ...] = (0,)  # the first is the agent the sessions use
    workers: int = 2  # seeds trained at once, one process and one torch thread each
    other_mapping_seeds: int = 1  # how many of them the agent on the other eps_t mapping trains

    def __post_init__(self) -> None:
        """A typo in a profile's ``dqn`` or ``env`` overrides fails here, when the profile is
        read, not when the agent stage starts after the stages before it."""
        _check_keys("dqn", self.dqn, DQNConfig)
        _check_keys("env", self.env, EnvConfig)
        try:
            env = recipe.env_options(1.0, self.reward, **self.env)
        except (ModeswitchError, TypeError, ValueError) as exc:
            raise ModeswitchError(f"profile field agent.env: {exc}") from None
        try:
            DQNConfig(**recipe.dqn_overrides(env, **self.dqn))
        except (ModeswitchError, TypeError, ValueError) as exc:
            raise ModeswitchError(f"profile field agent.dqn: {exc}") from None


def _check_keys(name: str, overrides: dict[str, Any], config: type) -> None:
    valid = sorted(f.name for f in fields(config))
    unknown = sorted(set(overrides) - set(valid))
    if unknown:
        raise ModeswitchError(
            f"profile field agent.{name}: unknown {config.__name__} key(s) {unknown}; "
            f"valid keys: {', '.join(valid)}"
        )


def belief_table(
    beliefs: list[np.ndarray],
    labels: np.ndarray,
    classes: tuple[str, ...],
    completion_grid: np.ndarray | None = None,
    completion_ok: np.ndarray | None = None,
) -> EpisodeTable:
    return EpisodeTable.from_trajectories(beliefs, labels, classes, completion_grid, completion_ok)


def stage_model(
    eps_c: ErrorCurve,
    eps_t: ErrorCurve,
    train_table: EpisodeTable,
    config: AgentStageConfig,
    env_config: EnvConfig,
) -> CompletionModel:
    return recipe.completion_model(
        eps_c,
        eps_t,
        train_table,
        env_config,
        rho=config.rho,
        eps_d=config.eps_d,
        eps_q=config.eps_q,
        form=config.form,
    )


def run_agent_stage(
    table: EpisodeTable,
    fold: np.ndarray,
    eps_c: ErrorCurve,
    eps_t: ErrorCurve,
    config: AgentStageConfig,
    work: Path,
    progress: bool = True,
) -> dict[str, Any]:
    if not config.seeds:
        raise ModeswitchError("AgentStageConfig.seeds must name at least one training seed")
    test_idx = np.flatnonzero(fold == config.test_fold)
    train_idx = np.flatnonzero(fold != config.test_fold)
    train_table, test_table = table.subset(train_idx), table.subset(test_idx)
    env_config = recipe.env_config(train_table, config.reward, **config.env)
    model = stage_model(eps_c, eps_t, train_table, config, env_config)
    dqn_config = DQNConfig(**recipe.dqn_overrides(env_config, **config.dqn))
    agent_dir = work / "agent"
    fit = fit_threshold(train_table, model, env_config, seed=dqn_config.seed)
    oracle = oracle_results(test_table, model, env_config)
    jobs = [
        _SeedJob(
            replace(dqn_config, seed=seed),
            train_table,
            model,
            env_config,
            agent_dir if seed == config.seeds[0] else work / f"agent_seed{seed}",
            progress and not out_of_process(config.workers),
        )
        for seed in config.seeds
    ]
    seeds: dict[str, dict[str, float]] = {}
    policy, log = None, []
    trained_seeds = map_jobs(_train_seed, jobs, config.workers, "DQN seeds", "seed", progress)
    for job, (weights, seed_log) in zip(jobs, trained_seeds, strict=True):
        trained = weights.policy(job.config)
        held_out = evaluate_policies({"dqn": trained}, test_table, model, env_config)["dqn"]
        seeds[str(job.config.seed)] = _seed_row(held_out, trained, oracle)
        if policy is None:
            policy, log, dqn_config = trained, seed_log, job.config
    assert policy is not None
    policies = {
        "dqn": policy,
        "conventional": conventional_policy,
        "threshold": ThresholdPolicy(fit.tau, fit.min_time, test_table.n_classes),
        "oracle": oracle,
    }
    results = evaluate_policies(policies, test_table, model, env_config)
    agent_dir.mkdir(parents=True, exist_ok=True)
    table.save(agent_dir / "beliefs.npz")  # so that 'modeswitch agent eval' finds its episodes
    extra = {
        "split": {"test_fold": config.test_fold, "test_episodes": test_idx.tolist()},
        "inputs": {"beliefs": "beliefs.npz"},
        "completion": model.describe(),
        "threshold": {"tau": fit.tau, "min_time": fit.min_time, "feasible": fit.feasible},
        "classes": list(table.classes),
    }
    save_agent(agent_dir, policy, dqn_config, env_config, extra)
    write_json(agent_dir / "training_log.json", log)  # where 'modeswitch agent plot' reads it
    plot_training_curve(log, work / "fig4_dqn_training.png", env_config.psi)
    example, trace = _example_episode(policy, test_table, model, env_config)
    plot_task_example(trace, work / "fig5_task_example.png")
    oracle_reduction = results["oracle"]["comm_load_reduction"]
    return {
        "policies": results,
        "psi": env_config.psi,
        "eps_f": model.eps_f,
        "eps_t_mapping": eps_t.mapping,
        "reward": env_config.reward,
        "form": model.form,
        "lagrange_multiplier": policy.lagrange,
        "completion": model.describe(),
        "test_episodes": int(test_idx.size),
        "train_episodes": int(train_idx.size),
        "example_episode": int(test_idx[example]),
        "training_log_rows": len(log),
        "dqn_vs_oracle_reduction": results["dqn"]["comm_load_reduction"]
        / max(oracle_reduction, 1e-12),
        "seeds": seeds,
        "seed_spread": _spread(seeds),
        "dqn_config": dqn_config.to_dict(),
        "env_config": env_config.to_dict(),
        "threshold": {"tau": fit.tau, "min_time": fit.min_time},
    }


@dataclass(frozen=True)
class _SeedJob:
    config: DQNConfig
    train_table: EpisodeTable
    model: CompletionModel
    env_config: EnvConfig
    out_dir: Path
    progress: bool


def _train_seed(job: _SeedJob) -> tuple[_Weights, list[Any]]:
    """Train one seed (in a worker process); the weights come back as plain arrays, shaped as
    the parent's ``_policy`` rebuilds them."""
    policy, log = train(
        job.config,
        job.train_table,
        job.model,
        job.env_config,
        out_dir=job.out_dir,
        progress=job.progress,
    )
    q = policy.q_network
    tensors = {k: v.detach().numpy().copy() for k, v in q.state_dict().items()}
    return _Weights(tensors, q.obs_dim, q.returns, policy.lagrange), log


@dataclass(frozen=True)
class _Weights:
    tensors: dict[str, np.ndarray]
    obs_dim: int
    returns: int
    lagrange: float | None

    def policy(self, config: DQNConfig) -> DQNPolicy:
        q = QNetwork(
            self.obs_dim, config.hidden_sizes, dueling=config.dueling, returns=self.returns
        )
        q.load_state_dict({k: torch.from_numpy(v) for k, v in self.tensors.items()})
        return DQNPolicy(q, self.lagrange)


def _seed_row(
    held_out: dict[str, float], policy: DQNPolicy, oracle: dict[str, np.ndarray]
) -> dict[str, float]:
    reduction = held_out["comm_load_reduction"]
    return {
        "comm_load_reduction": reduction,
        "task_completion_probability": held_out["task_completion_probability"],
        "task_success": held_out["task_success"],
        "vs_oracle_reduction": reduction / max(float(np.mean(oracle["load_reduction"])), 1e-12),
        "lagrange_multiplier": policy.lagrange if policy.lagrange is not None else float("nan"),
    }


def _spread(seeds: dict[str, dict[str, float]]) -> dict[str, dict[str, float]]:
    out = {}
    for key in ("comm_load_reduction", "task_completion_probability", "task_success"):
        values = np.array([row[key] for row in seeds.values()])
        out[key] = {
            "mean": float(values.mean()),
            "std": float(values.std()),
            "min": float(values.min()),
            "max": float(values.max()),
        }
    return out


def _example_episode(
    policy: Any, table: EpisodeTable, model: CompletionModel, env_config: EnvConfig
) -> tuple[int, dict[str, Any]]:
    """The first held-out episode with an error-detection fallback, as in the paper's fig. 5
    (episode 0 when none has one), and its trace."""
    first = trace_episode(policy, table, model, env_config, 0)
    for i in range(table.n_episodes):
        trace = first if i == 0 else trace_episode(policy, table, model, env_config, i)
        if trace["fallback"].any():
            return i, trace
    return 0, first
