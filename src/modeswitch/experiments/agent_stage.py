"""The agent stage: the DQN against conventional teleoperation, the threshold rule and the oracle.

The agent trains on the out-of-fold beliefs of every episode outside fold 0 and is evaluated on
fold 0's episodes, the same held-out episodes the closed-loop sessions use.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from modeswitch.atomic import write_json
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.switching import EnvConfig, EpisodeTable
from modeswitch.switching.baselines import (
    ThresholdPolicy,
    conventional_policy,
    fit_threshold,
    oracle_results,
)
from modeswitch.switching.dqn import DQNConfig, save_agent, train
from modeswitch.switching.evaluate import detection_failure_rate, evaluate_policies, trace_episode
from modeswitch.switching.plots import plot_task_example, plot_training_curve


@dataclass(frozen=True)
class AgentStageConfig:
    dqn: dict[str, Any] = field(default_factory=dict)  # DQNConfig overrides
    env: dict[str, Any] = field(default_factory=dict)  # EnvConfig overrides
    rho: float = 0.85
    eps_d: float = 1e-5
    eps_q: float = 1e-5
    eps_t_mapping: str = "rrmse"
    test_fold: int = 0
    # The paper pays 1 per autonomous slot; over ~340 slots that outweighs its terminal bonus of
    # at most 100, and the agent learns to ignore P_o > psi. Scaling the slot reward so that a
    # whole episode's slot rewards add up to at most ``slot_reward_total`` keeps the bonus
    # decisive; None restores the paper's 1 per slot.
    slot_reward_total: float | None = 10.0


def belief_table(beliefs: list[np.ndarray], labels: np.ndarray, classes: tuple[str, ...],
                 completion_grid: np.ndarray | None = None,
                 completion_ok: np.ndarray | None = None) -> EpisodeTable:
    return EpisodeTable.from_trajectories(beliefs, labels, classes, completion_grid,
                                          completion_ok)


def completion_model(eps_c: ErrorCurve, eps_t: ErrorCurve, train_table: EpisodeTable,
                     config: AgentStageConfig, margin: float) -> CompletionModel:
    measured = detection_failure_rate(train_table, margin)
    eps_f = 0.0 if np.isnan(measured) else float(measured)
    return CompletionModel(eps_c, eps_t, eps_f, rho=config.rho, eps_d=config.eps_d,
                           eps_q=config.eps_q)


def run_agent_stage(table: EpisodeTable, fold: np.ndarray, eps_c: ErrorCurve, eps_t: ErrorCurve,
                    config: AgentStageConfig, work: Path, progress: bool = True
                    ) -> dict[str, Any]:
    test_idx = np.flatnonzero(fold == config.test_fold)
    train_idx = np.flatnonzero(fold != config.test_fold)
    train_table, test_table = table.subset(train_idx), table.subset(test_idx)
    slot_reward = (1.0 if config.slot_reward_total is None
                   else config.slot_reward_total / train_table.mean_length)
    env_config = EnvConfig(**{"reference_length": train_table.mean_length,
                              "slot_reward": slot_reward, **config.env})
    model = completion_model(eps_c, eps_t, train_table, config, env_config.detection_margin)
    dqn_config = DQNConfig(**config.dqn)
    agent_dir = work / "agent"
    policy, log = train(dqn_config, train_table, model, env_config, out_dir=agent_dir,
                        progress=progress)
    fit = fit_threshold(train_table, model, env_config, seed=dqn_config.seed)
    policies = {"dqn": policy, "conventional": conventional_policy,
                "threshold": ThresholdPolicy(fit.tau, fit.min_time, test_table.n_classes),
                "oracle": oracle_results(test_table, model, env_config)}
    results = evaluate_policies(policies, test_table, model, env_config)
    agent_dir.mkdir(parents=True, exist_ok=True)
    table.save(agent_dir / "beliefs.npz")  # so that 'modeswitch agent eval' finds its episodes
    extra = {"split": {"test_fold": config.test_fold, "test_episodes": test_idx.tolist()},
             "inputs": {"beliefs": "beliefs.npz"},
             "completion": {"eps_c": eps_c.to_dict(), "eps_t": eps_t.to_dict(),
                            "eps_f": model.eps_f, "rho": model.rho, "eps_d": model.eps_d,
                            "eps_q": model.eps_q},
             "threshold": {"tau": fit.tau, "min_time": fit.min_time, "feasible": fit.feasible},
             "classes": list(table.classes)}
    save_agent(agent_dir, policy, dqn_config, env_config, extra)
    write_json(work / "training_log.json", log)
    plot_training_curve(log, work / "fig4_dqn_training.png", env_config.psi)
    example, trace = _example_episode(policy, test_table, model, env_config)
    plot_task_example(trace, work / "fig5_task_example.png")
    oracle = results["oracle"]["comm_load_reduction"]
    return {"policies": results, "psi": env_config.psi, "eps_f": model.eps_f,
            "eps_t_mapping": eps_t.mapping,
            "test_episodes": int(test_idx.size), "train_episodes": int(train_idx.size),
            "example_episode": int(test_idx[example]), "training_log_rows": len(log),
            "dqn_vs_oracle_reduction": results["dqn"]["comm_load_reduction"] / max(oracle, 1e-12),
            "dqn_config": dqn_config.to_dict(), "env_config": env_config.to_dict(),
            "threshold": {"tau": fit.tau, "min_time": fit.min_time}}


def _example_episode(policy: Any, table: EpisodeTable, model: CompletionModel,
                     env_config: EnvConfig) -> tuple[int, dict[str, Any]]:
    """The first held-out episode with an error-detection fallback, as in the paper's fig. 5
    (episode 0 when none has one), and its trace."""
    first = trace_episode(policy, table, model, env_config, 0)
    for i in range(table.n_episodes):
        trace = first if i == 0 else trace_episode(policy, table, model, env_config, i)
        if trace["fallback"].any():
            return i, trace
    return 0, first


def load_log(work: Path) -> list[dict[str, float]]:
    return json.loads((work / "training_log.json").read_text())
