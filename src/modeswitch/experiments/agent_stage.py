"""The agent stage: the DQN against conventional teleoperation, the threshold rule and the oracle.

The agent trains on the out-of-fold beliefs of every episode outside fold 0 and is evaluated on
fold 0's episodes, the same held-out episodes the closed-loop sessions use. Cross-fitted, every
seed is also trained once with each other fold held out, so that the seeds are scored on every
episode, each by an agent that never saw it.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch

from modeswitch.atomic import Scratch, write_json
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import ModeswitchError
from modeswitch.parallel import out_of_process, submit_jobs
from modeswitch.switching import EnvConfig, EpisodeTable, recipe
from modeswitch.switching.baselines import (
    ThresholdPolicy,
    conventional_policy,
    fit_threshold,
    oracle_results,
)
from modeswitch.switching.dqn import DQNConfig, DQNPolicy, QNetwork, save_agent, train
from modeswitch.switching.evaluate import evaluate_policies, rollout, summarise, trace_episode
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
    # Also train every seed with each other fold held out and score it on all the episodes
    # (``cross_fit`` in the results): one fold's mean is too noisy to judge psi and the share of
    # the oracle's reduction by (docs/switching.md).
    cross_fit: bool = False

    def __post_init__(self) -> None:
        """A typo in a profile's ``dqn`` or ``env`` overrides fails here, when the profile is
        read, not when the agent stage starts after the stages before it."""
        if len(set(self.seeds)) != len(self.seeds):
            raise ModeswitchError(
                f"profile field agent.seeds: each seed once (they name the output folders), "
                f"got {list(self.seeds)}"
            )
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


@dataclass(frozen=True)
class _Split:
    """One held-out fold: the agent's training problem on the other folds, and its test."""

    fold: int
    test_idx: np.ndarray
    train_table: EpisodeTable
    test_table: EpisodeTable
    env_config: EnvConfig
    model: CompletionModel
    dqn_config: DQNConfig


def _split(
    table: EpisodeTable,
    fold: np.ndarray,
    held_out: int,
    eps_c: ErrorCurve,
    eps_t: ErrorCurve,
    config: AgentStageConfig,
) -> _Split:
    test_idx = np.flatnonzero(fold == held_out)
    train_table = table.subset(np.flatnonzero(fold != held_out))
    env_config = recipe.env_config(train_table, config.reward, **config.env)
    model = stage_model(eps_c, eps_t, train_table, config, env_config)
    dqn_config = DQNConfig(**recipe.dqn_overrides(env_config, **config.dqn))
    return _Split(
        held_out, test_idx, train_table, table.subset(test_idx), env_config, model, dqn_config
    )


def _held_out_folds(fold: np.ndarray, config: AgentStageConfig) -> list[int]:
    if config.test_fold not in fold:
        raise ModeswitchError(
            f"AgentStageConfig.test_fold {config.test_fold} is not one of the folds "
            f"{sorted(set(fold.tolist()))}"
        )
    others = sorted(int(k) for k in set(fold.tolist()) if k != config.test_fold)
    return [config.test_fold, *(others if config.cross_fit else [])]


def _seed_dir(work: Path, split: _Split, seed: int, config: AgentStageConfig) -> Path:
    if split.fold != config.test_fold:
        return work / "cross_fit" / f"fold{split.fold}_seed{seed}"
    return work / "agent" if seed == config.seeds[0] else work / f"agent_seed{seed}"


class AgentUnits:
    """The stage's units (every split's DQN seeds, the threshold fit, every split's oracle),
    handed to the workers when made (``parallel.submit_jobs``): a pipeline can start them
    before the stage runs. The seeds write their checkpoints into ``scratch`` (default: a
    temporary folder), whose contents ``collect`` moves into the stage's folder."""

    def __init__(
        self,
        table: EpisodeTable,
        fold: np.ndarray,
        eps_c: ErrorCurve,
        eps_t: ErrorCurve,
        config: AgentStageConfig,
        progress: bool = True,
        scratch: Path | None = None,
    ) -> None:
        if not config.seeds:
            raise ModeswitchError("AgentStageConfig.seeds must name at least one training seed")
        self.splits = [
            _split(table, fold, k, eps_c, eps_t, config) for k in _held_out_folds(fold, config)
        ]
        main = self.splits[0]
        self.config = config
        self._scratch = Scratch(scratch, "modeswitch-agent-")
        self.seed_jobs = [
            _SeedJob(
                replace(split.dqn_config, seed=seed),
                split.train_table,
                split.model,
                split.env_config,
                _seed_dir(self._scratch.path, split, seed, config),
                progress and not out_of_process(config.workers),
            )
            for split in self.splits
            for seed in config.seeds
        ]
        # The baselines share the DQN seeds' workers: run after them, they fill the last round.
        baseline_jobs: list[Any] = [
            _ThresholdJob(main.train_table, main.model, main.env_config, main.dqn_config.seed)
        ]
        baseline_jobs += [_OracleJob(s.test_table, s.model, s.env_config) for s in self.splits]
        self._batch = submit_jobs(
            _agent_unit,
            [*self.seed_jobs, *baseline_jobs],
            config.workers,
            "DQN seeds and baselines",
            "unit",
            progress,
        )

    def collect(self, work: Path) -> list[Any]:
        """Every unit's result, in order (the seeds, the threshold fit, the oracles); the seeds'
        checkpoints moved into ``work``."""
        try:
            done = list(self._batch.results())
            if self._scratch.path.resolve() != work.resolve():
                for written in self._scratch.path.iterdir():
                    if (work / written.name).exists():
                        raise ModeswitchError(f"{work / written.name} exists: cannot move it in")
                    shutil.move(written, work / written.name)
        finally:
            self._scratch.remove()
        return done

    def cancel(self) -> None:
        """Drop the units that have not started (a run that will not collect them)."""
        self._batch.cancel()
        self._scratch.remove()


def run_agent_stage(
    table: EpisodeTable,
    fold: np.ndarray,
    eps_c: ErrorCurve,
    eps_t: ErrorCurve,
    config: AgentStageConfig,
    work: Path,
    progress: bool = True,
    started: AgentUnits | None = None,
) -> dict[str, Any]:
    """``started``: this stage's units, when the caller made them (same arguments)."""
    if started is not None and started.config != config:
        raise ModeswitchError(
            "run_agent_stage: the units started ahead are another configuration's"
        )
    units = started or AgentUnits(table, fold, eps_c, eps_t, config, progress, scratch=work)
    splits, seed_jobs = units.splits, units.seed_jobs
    main = splits[0]
    test_table, model, env_config = main.test_table, main.model, main.env_config
    agent_dir = work / "agent"
    done = units.collect(work)
    n = len(seed_jobs)
    trained_seeds, fit, oracles = done[:n], done[n], done[n + 1 :]
    oracle = oracles[0]
    trained = [
        weights.policy(job.config)
        for job, (weights, _) in zip(seed_jobs, trained_seeds, strict=True)
    ]
    # every seed's held-out episodes played once: its row, the results' DQN (seed 0) and fold
    # 0 of the cross-fit read the same per-episode results
    main_policies = trained[: len(config.seeds)]
    held_out_runs = [rollout(p, test_table, model, env_config) for p in main_policies]
    seeds: dict[str, dict[str, float]] = {}
    for seed, policy_k, run in zip(config.seeds, main_policies, held_out_runs, strict=True):
        held_out = summarise(run, env_config.psi)
        seeds[str(seed)] = _seed_row(held_out, policy_k, oracle)
    policy, log, dqn_config = trained[0], trained_seeds[0][1], seed_jobs[0].config
    policies = {
        "dqn": held_out_runs[0],
        "conventional": conventional_policy,
        "threshold": ThresholdPolicy(fit.tau, fit.min_time, test_table.n_classes),
        "oracle": oracle,
    }
    results = evaluate_policies(policies, test_table, model, env_config)
    agent_dir.mkdir(parents=True, exist_ok=True)
    table.save(agent_dir / "beliefs.npz")  # so that 'modeswitch agent eval' finds its episodes
    extra = {
        "split": {"test_fold": config.test_fold, "test_episodes": main.test_idx.tolist()},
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
        "test_episodes": int(main.test_idx.size),
        "train_episodes": main.train_table.n_episodes,
        "example_episode": int(main.test_idx[example]),
        "training_log_rows": len(log),
        "dqn_vs_oracle_reduction": results["dqn"]["comm_load_reduction"]
        / max(oracle_reduction, 1e-12),
        "seeds": seeds,
        "seed_spread": _spread(seeds),
        "cross_fit": (
            _cross_fit(splits, trained, held_out_runs, oracles, config)
            if config.cross_fit
            else None
        ),
        "dqn_config": dqn_config.to_dict(),
        "env_config": env_config.to_dict(),
        "threshold": {"tau": fit.tau, "min_time": fit.min_time},
    }


def _cross_fit(
    splits: list[_Split],
    trained: list[Any],
    main_runs: list[dict[str, np.ndarray]],
    oracles: list[dict[str, np.ndarray]],
    config: AgentStageConfig,
) -> dict[str, Any]:
    """Every seed scored on every episode, each episode by the agent that held its fold out:
    the per-episode results of the folds pooled (``main_runs``: each seed's on the first,
    already played), and the oracle's (one per split) the same way."""
    oracle = _pool(oracles)
    oracle_reduction = float(np.mean(oracle["load_reduction"]))
    n_seeds = len(config.seeds)
    seeds: dict[str, dict[str, Any]] = {}
    for i, seed in enumerate(config.seeds):
        per_fold = [main_runs[i]] + [
            rollout(trained[k * n_seeds + i], s.test_table, s.model, s.env_config)
            for k, s in enumerate(splits[1:], start=1)
        ]
        pooled = _pool(per_fold)
        summary = summarise(pooled, splits[0].env_config.psi)
        seeds[str(seed)] = {
            "comm_load_reduction": summary["comm_load_reduction"],
            "comm_load_reduction_se": _standard_error(pooled["load_reduction"]),
            "task_completion_probability": summary["task_completion_probability"],
            "task_success": summary["task_success"],
            "task_success_se": _standard_error(pooled["task_success"]),
            "vs_oracle_reduction": summary["comm_load_reduction"] / max(oracle_reduction, 1e-12),
            "lagrange_multipliers": [
                _multiplier(trained[k * n_seeds + i]) for k in range(len(splits))
            ],
            "folds": {
                str(s.fold): summarise(r, s.env_config.psi)["task_success"]
                for s, r in zip(splits, per_fold, strict=True)
            },
        }
    return {
        "folds": [s.fold for s in splits],
        "episodes": int(sum(s.test_idx.size for s in splits)),
        "psi": splits[0].env_config.psi,
        "oracle": {
            "comm_load_reduction": oracle_reduction,
            "task_success": float(np.mean(oracle["task_success"])),
        },
        "seeds": seeds,
        "seed_spread": _spread(seeds),
    }


def _standard_error(per_episode: np.ndarray) -> float:
    return float(np.std(per_episode, ddof=1) / np.sqrt(per_episode.size))


def _pool(per_fold: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    return {key: np.concatenate([r[key] for r in per_fold]) for key in per_fold[0]}


def _multiplier(policy: Any) -> float:
    """A DQN's lambda; NaN for the paper's reward or a policy without one."""
    lagrange = getattr(policy, "lagrange", None)
    return float("nan") if lagrange is None else float(lagrange)


@dataclass(frozen=True)
class _SeedJob:
    config: DQNConfig
    train_table: EpisodeTable
    model: CompletionModel
    env_config: EnvConfig
    out_dir: Path
    progress: bool


@dataclass(frozen=True)
class _ThresholdJob:
    train_table: EpisodeTable
    model: CompletionModel
    env_config: EnvConfig
    seed: int


@dataclass(frozen=True)
class _OracleJob:
    test_table: EpisodeTable
    model: CompletionModel
    env_config: EnvConfig


def _agent_unit(job: _SeedJob | _ThresholdJob | _OracleJob) -> Any:
    """One unit of the stage, in a worker: a DQN seed, the threshold fit or a split's oracle."""
    if isinstance(job, _SeedJob):
        return _train_seed(job)
    if isinstance(job, _ThresholdJob):
        return fit_threshold(job.train_table, job.model, job.env_config, seed=job.seed)
    return oracle_results(job.test_table, job.model, job.env_config)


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
        # arrays from a Ray worker are read-only; torch wants its own copy
        q.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in self.tensors.items()})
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
        "lagrange_multiplier": _multiplier(policy),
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
