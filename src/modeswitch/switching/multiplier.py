"""The Lagrange multiplier of the constrained problem, fitted to the learned Q heads: the greedy
policy's task success at a given lambda, and the smallest lambda whose greedy policy meets the
target (docs/switching.md)."""

from __future__ import annotations

from statistics import NormalDist
from typing import NamedTuple

import numpy as np

from modeswitch.switching.env import CompletionLike, EnvArrays, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.qnetwork import DQNPolicy, QNetwork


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
