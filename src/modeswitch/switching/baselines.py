"""Baselines for the switching agent: conventional teleoperation, a threshold rule, an oracle.

- ``conventional_policy``: never switch (P_o = P_mu, no load saved).
- ``ThresholdPolicy``: in teleoperation, switch when max L(t) >= tau and T(t) >= x (T in the
  environment's time feature: by default observed slots over the training set's mean length);
  tuned by grid search on the training split to maximise load reduction subject to the task
  completion requirement (mean P_o >= psi, or success rate >= psi in the sampled outcome mode).
- ``oracle_results``: per episode, the earliest switch from which staying autonomous completes
  the task (analytic: P_o > psi and the intention right; sampled: this episode's draws succeed),
  error detection ignored: the upper bound on load reduction.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from gymnasium.utils import seeding

from modeswitch.switching.env import AUTO, N_UNIFORMS, TELE, CompletionLike, EnvArrays, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.evaluate import rollout, summarize


def conventional_policy(obs: np.ndarray) -> np.ndarray:
    """Conventional teleoperation: always stay (the system starts and remains teleoperated)."""
    return np.zeros(obs.shape[0], dtype=np.int64)


@dataclass(frozen=True)
class ThresholdPolicy:
    """Switch to autonomy when the leading belief >= tau after observation length >= min_time.

    ``tau`` and ``min_time`` may be arrays with one value per environment.
    """

    tau: float | np.ndarray
    min_time: float | np.ndarray
    n_classes: int

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        k = self.n_classes
        confident = obs[:, :k].max(axis=1) >= self.tau
        late_enough = obs[:, k] >= self.min_time
        return ((obs[:, k + 1] == TELE) & confident & late_enough).astype(np.int64)


@dataclass(frozen=True)
class ThresholdFit:
    tau: float
    min_time: float
    comm_load_reduction: float
    task_completion: float
    feasible: bool
    grid: dict[str, list[float]]


def fit_threshold(table: EpisodeTable, completion: CompletionLike,
                  env_config: EnvConfig | None = None, *,
                  taus: np.ndarray | None = None, min_times: np.ndarray | None = None,
                  seed: int = 0, max_envs: int = 200_000) -> ThresholdFit:
    """Grid search of (tau, min_time) on ``table``: max load reduction with P_o >= psi."""
    config = env_config or EnvConfig()
    taus = np.round(np.linspace(0.3, 0.99, 12), 3) if taus is None else np.asarray(taus, float)
    min_times = (np.round(np.arange(0.0, 1.21, 0.05), 3) if min_times is None
                 else np.asarray(min_times, float))
    grid_tau, grid_time = (a.ravel() for a in np.meshgrid(taus, min_times, indexing="ij"))
    reduction = np.empty(grid_tau.size)
    completion_metric = np.empty(grid_tau.size)
    arrays = EnvArrays(table, completion, replace(config, episode_order="sequential"))
    per_pass = max(1, max_envs // table.n_episodes)
    for start in range(0, grid_tau.size, per_pass):
        sl = slice(start, min(start + per_pass, grid_tau.size))
        copies = sl.stop - sl.start
        policy = ThresholdPolicy(np.repeat(grid_tau[sl], table.n_episodes),
                                 np.repeat(grid_time[sl], table.n_episodes), table.n_classes)
        res = rollout(policy, table, completion, config, copies=copies, seed=seed, arrays=arrays)
        res = {k: v.reshape(copies, -1) for k, v in res.items()}
        reduction[sl] = res["load_reduction"].mean(axis=1)
        measure = res["P_o"] if config.outcome == "analytic" else res["success"]
        completion_metric[sl] = measure.mean(axis=1)
    feasible = completion_metric >= config.psi
    best = int(np.argmax(np.where(feasible, reduction, -np.inf))) if feasible.any() else \
        int(np.argmax(completion_metric))
    return ThresholdFit(float(grid_tau[best]), float(grid_time[best]), float(reduction[best]),
                        float(completion_metric[best]), bool(feasible.any()),
                        {"tau": grid_tau.tolist(), "min_time": grid_time.tolist(),
                         "comm_load_reduction": reduction.tolist(),
                         "task_completion": completion_metric.tolist()})


def episode_uniforms(n_episodes: int, seed: int) -> np.ndarray:
    """The per-episode draws the evaluation rollout uses (environment i seeded seed + i)."""
    out = np.empty((n_episodes, N_UNIFORMS))
    for i in range(n_episodes):
        rng = seeding.np_random(seed + i)[0]
        rng.integers(n_episodes)
        out[i] = rng.random(N_UNIFORMS)
    return out


def oracle_results(table: EpisodeTable, completion: CompletionLike,
                   env_config: EnvConfig | None = None, *, seed: int = 0
                   ) -> dict[str, np.ndarray]:
    """Per-episode results (the keys of ``rollout``) of the hindsight oracle."""
    config = env_config or EnvConfig()
    arrays = EnvArrays(table, completion, config)
    uniforms = episode_uniforms(table.n_episodes, seed)
    rows = [_oracle_episode(arrays, i, uniforms[i]) for i in range(table.n_episodes)]
    return {key: np.array([row[key] for row in rows]) for key in rows[0]}


def _oracle_episode(arrays: EnvArrays, i: int, u: np.ndarray) -> dict[str, float]:
    z = int(arrays.lengths[i])
    s = np.arange(z - 1)
    j = arrays.offsets[i] + s
    d = (s + 1).astype(np.float64)
    ep = np.full(s.shape, i)
    guess = arrays.argmax[j]
    p_o, success = arrays.outcome(ep, d, j, j, np.broadcast_to(u, (s.size, N_UNIFORMS)))
    if arrays.config.outcome == "analytic":
        good = (p_o > arrays.config.psi) & (guess == arrays.labels[i])
    else:
        good = success
    if not good.any():
        never_p, never_ok = arrays.outcome(np.array([i]), np.array([float(z)]), np.array([-1]),
                                           np.array([-1]), u[None, :])
        return _row(i, z, z, 0, float(never_p[0]), bool(never_ok[0]), TELE, 1.0, 0, 0.0, 0.0)
    k = int(np.argmax(good))
    bonus = float(arrays.bonus(ep[k:k + 1], d[k:k + 1], p_o[k:k + 1], success[k:k + 1])[0])
    return _row(i, z, int(d[k]), 1, float(p_o[k]), bool(success[k]), AUTO,
                float(arrays.switch_fraction[j[k]]), int(guess[k] != arrays.labels[i]),
                bonus, (z - d[k]) * arrays.config.slot_reward + bonus)


def _row(i: int, z: int, d: int, switches: int, p_o: float, success: bool, final_mode: int,
         switch_fraction: float, wrong: int, bonus: float, ret: float) -> dict[str, float]:
    return {"episode": i, "d": d, "Z": z, "load_reduction": 1.0 - d / z, "switches": switches,
            "fallbacks": 0, "P_o": p_o, "success": success, "final_mode": final_mode,
            "switch_fraction": switch_fraction, "wrong_switches": wrong,
            "caught_wrong_switches": 0, "bonus": bonus, "return": ret}


def oracle_summary(table: EpisodeTable, completion: CompletionLike,
                   env_config: EnvConfig | None = None, *, seed: int = 0) -> dict[str, float]:
    config = env_config or EnvConfig()
    return summarize(oracle_results(table, completion, config, seed=seed), config.psi)
