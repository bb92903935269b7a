"""Baselines for the switching agent: conventional teleoperation, a threshold rule, an oracle.

- ``conventional_policy``: never switch (P_o = P_mu, no load saved).
- ``ThresholdPolicy``: in teleoperation, switch when max L(t) >= tau and T(t) >= x (T in the
  environment's time feature: by default observed slots over the training set's mean length);
  tuned by grid search on the training split to maximise load reduction subject to the task
  completion requirement (mean P_o >= psi, or success rate >= psi in the sampled outcome mode;
  mean task success >= psi for the constrained problem).
- ``oracle_results``: in hindsight, per episode, the best of every "teleoperate until s, then
  switch" policy (staying teleoperated after a fallback, or switching straight back) played in
  the environment with its error detection: the largest load reduction that still completes the
  task (analytic: P_o > psi; sampled: this episode's draws succeed; constrained: this episode's
  task success > psi, which needs the intention at every switch to be right).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from tqdm import tqdm

from modeswitch.errors import ModeswitchError
from modeswitch.switching.env import N_UNIFORMS, TELE, CompletionLike, EnvArrays, EnvConfig
from modeswitch.switching.episodes import EpisodeTable
from modeswitch.switching.evaluate import SUMMARY_KEYS, rollout, summarise
from modeswitch.switching.vector_env import ModeSwitchVectorEnv
from modeswitch.typed_fields import is_whole


def conventional_policy(obs: np.ndarray) -> np.ndarray:
    """Conventional teleoperation: always stay (the system starts and remains teleoperated)."""
    return np.zeros(obs.shape[0], dtype=np.int64)


def _fits_float(value: object) -> bool:
    """A whole number a float holds: JSON's integers have no bound."""
    return is_whole(value) and abs(value) < 2**1023


@dataclass(frozen=True)
class ThresholdPolicy:
    """Switch to autonomy when the leading belief >= tau after observation length >= min_time.

    ``tau`` and ``min_time`` may be arrays with one value per environment.
    """

    tau: float | np.ndarray
    min_time: float | np.ndarray
    n_classes: int

    @classmethod
    def from_agent_meta(cls, meta: dict[str, Any], where: str, n_classes: int) -> ThresholdPolicy:
        """The rule tuned beside an agent, from its agent.json (``where`` names the file)."""
        rule = meta.get("threshold")
        if not isinstance(rule, dict) or not {"tau", "min_time"} <= set(rule):
            raise ModeswitchError(
                f"{where}: field 'threshold' with 'tau' and 'min_time' is missing; train the "
                f"agent with 'modeswitch agent train' to tune one"
            )
        values = [rule["tau"], rule["min_time"]]
        numbers = all(isinstance(v, float) or _fits_float(v) for v in values)
        if not numbers or not (
            np.all(np.isfinite(values)) and 0 <= values[0] <= 1 and values[1] >= 0
        ):
            raise ModeswitchError(
                f"{where}: field 'threshold': 'tau' must be a belief in [0, 1] and 'min_time' "
                f"a finite number >= 0, got {values}"
            )
        return cls(float(rule["tau"]), float(rule["min_time"]), n_classes)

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


def fit_threshold(
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None = None,
    *,
    taus: np.ndarray | None = None,
    min_times: np.ndarray | None = None,
    seed: int = 0,
    max_envs: int = 200_000,
) -> ThresholdFit:
    """Grid search of (tau, min_time) on ``table``: max load reduction with P_o >= psi."""
    config = env_config or EnvConfig()
    taus = np.round(np.linspace(0.3, 0.99, 12), 3) if taus is None else np.asarray(taus, float)
    min_times = (
        np.round(np.arange(0.0, 1.21, 0.1), 3)
        if min_times is None
        else np.asarray(min_times, float)
    )
    grid_tau, grid_time = (a.ravel() for a in np.meshgrid(taus, min_times, indexing="ij"))
    reduction = np.empty(grid_tau.size)
    completion_metric = np.empty(grid_tau.size)
    arrays = EnvArrays(table, completion, replace(config, episode_order="sequential"))
    per_pass = max(1, max_envs // table.n_episodes)
    for start in range(0, grid_tau.size, per_pass):
        sl = slice(start, min(start + per_pass, grid_tau.size))
        copies = sl.stop - sl.start
        policy = ThresholdPolicy(
            np.repeat(grid_tau[sl], table.n_episodes),
            np.repeat(grid_time[sl], table.n_episodes),
            table.n_classes,
        )
        res = rollout(policy, table, completion, config, copies=copies, seed=seed, arrays=arrays)
        res = {k: v.reshape(copies, -1) for k, v in res.items()}
        reduction[sl] = res["load_reduction"].mean(axis=1)
        measure = _completion_measure(res, config)
        completion_metric[sl] = measure.mean(axis=1)
    feasible = completion_metric >= config.psi
    best = (
        int(np.argmax(np.where(feasible, reduction, -np.inf)))
        if feasible.any()
        else int(np.argmax(completion_metric))
    )
    return ThresholdFit(
        float(grid_tau[best]),
        float(grid_time[best]),
        float(reduction[best]),
        float(completion_metric[best]),
        bool(feasible.any()),
        {
            "tau": grid_tau.tolist(),
            "min_time": grid_time.tolist(),
            "comm_load_reduction": reduction.tolist(),
            "task_completion": completion_metric.tolist(),
        },
    )


def _completion_measure(results: dict[str, np.ndarray], config: EnvConfig) -> np.ndarray:
    """What the constraint is on: task success for the constrained problem, else the paper's
    P_o (analytic) or sampled success."""
    if config.reward == "constrained":
        measure = results["task_success"]
    else:
        measure = results["P_o"] if config.outcome == "analytic" else results["success"]
    return np.asarray(measure, dtype=np.float64)  # sampled success is boolean


def episode_uniforms(n_episodes: int, seed: int) -> np.ndarray:
    """The per-episode draws the evaluation rollout uses (environment i seeded seed + i)."""
    out = np.empty((n_episodes, N_UNIFORMS))
    for i in range(n_episodes):
        rng = seeding.np_random(seed + i)[0]
        rng.integers(n_episodes)
        out[i] = rng.random(N_UNIFORMS)
    return out


def oracle_results(
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None = None,
    *,
    seed: int = 0,
    progress: bool = False,
) -> dict[str, np.ndarray]:
    """Per-episode results (the keys of ``rollout``) of the hindsight oracle.

    For each episode it plays, in the environment itself (error detection included), every
    policy of the family "teleoperate until slot s, then switch", for every s, in two
    variants: *keep* (after an error-detection fallback stay teleoperated) and *persist* (switch
    straight back after every fallback, which is what a confident threshold rule or the DQN does).
    It keeps, per episode, the one with the largest load reduction among those that complete the
    task (analytic: P_o > psi; sampled: this episode's own draws, the draws every evaluated policy
    faces, succeed; constrained reward: its task success > psi), ties broken by the higher P_o
    (task success); conventional teleoperation when none does.
    """
    # Every slot is a decision for the oracle, whatever the agents' interval: the bound holds
    # for any policy.
    config = replace(env_config or EnvConfig(), episode_order="sequential", decision_interval=1)
    if config.reference_length is None:
        config = replace(config, reference_length=table.mean_length)
    uniforms = episode_uniforms(table.n_episodes, seed)
    arrays = EnvArrays(table, completion, config)
    rows: list[dict[str, float]] = []
    with tqdm(total=table.n_episodes, desc="oracle", disable=not progress) as bar:
        for chunk in _oracle_chunks(table.lengths):
            rows.extend(_oracle_chunk(arrays, chunk, uniforms))
            bar.update(chunk.size)
    return {key: np.array([row[key] for row in rows]) for key in rows[0]}


# Sub-environments stepped at once by the oracle; bounds its memory, not its results.
ORACLE_BATCH_ENVS = 1 << 16


def _oracle_chunks(lengths: np.ndarray) -> list[np.ndarray]:
    """Consecutive episodes whose candidates (2 Z - 1 each) fill about ORACLE_BATCH_ENVS."""
    batch = ORACLE_BATCH_ENVS
    sizes = 2 * np.asarray(lengths, dtype=np.int64) - 1
    chunks, start, filled = [], 0, 0
    for i, size in enumerate(sizes):
        if filled and filled + size > batch:
            chunks.append(np.arange(start, i))
            start, filled = i, 0
        filled += int(size)
    chunks.append(np.arange(start, sizes.size))
    return chunks


def _oracle_chunk(
    arrays: EnvArrays, episodes: np.ndarray, uniforms: np.ndarray
) -> list[dict[str, float]]:
    """Every candidate of every episode in ``episodes`` played side by side, one
    sub-environment each: per episode, switch first at decision s for s = 0 .. Z-2 (keep),
    the same (persist), and never; each sub-environment's result is read when its episode ends.
    """
    decisions = arrays.lengths[episodes].astype(np.int64) - 1
    sizes = 2 * decisions + 1
    episode = np.repeat(episodes, sizes)
    local = np.arange(episode.size) - np.repeat(np.cumsum(sizes) - sizes, sizes)
    span = np.repeat(decisions, sizes)
    first = np.where(local < span, local, np.minimum(local - span, span))
    persist = local >= span  # the last candidate (first = Z-1) never switches
    envs = ModeSwitchVectorEnv(
        arrays.table, None, episode.size, arrays.config, arrays=arrays, autoreset=False
    )
    envs.reset(options={"episodes": episode, "uniforms": uniforms[episode]})
    results: dict[str, np.ndarray] = {}
    returns = np.zeros(episode.size)
    for t in range(int(decisions.max())):
        tele = envs.mode == TELE
        actions = (tele & ((first == t) | (persist & (first <= t)))).astype(np.int64)
        _, rewards, ended, _, infos = envs.step(actions)
        returns += rewards
        if ended.any():
            for key in SUMMARY_KEYS:
                column = results.setdefault(key, np.zeros(episode.size, infos[key].dtype))
                column[ended] = infos[key][ended]
    ends = np.cumsum(sizes)
    return [
        _oracle_best(
            {key: values[end - size : end] for key, values in results.items()},
            returns[end - size : end],
            arrays.config,
            int(i),
        )
        for i, size, end in zip(episodes, sizes, ends, strict=True)
    ]


def _oracle_best(
    results: dict[str, np.ndarray], returns: np.ndarray, config: EnvConfig, index: int
) -> dict[str, float]:
    """The candidate with the largest load reduction among those that complete the task."""
    measure = _completion_measure(results, config)
    good = (
        measure > config.psi
        if config.outcome == "analytic" or config.reward == "constrained"
        else results["success"].astype(bool)
    )
    good[-1] = True
    score = np.where(good, results["load_reduction"], -np.inf)
    best = int(np.lexsort((-measure, -score))[0])
    row = {key: results[key][best] for key in SUMMARY_KEYS}
    row["episode"], row["return"] = index, returns[best]
    return row


def oracle_summary(
    table: EpisodeTable,
    completion: CompletionLike,
    env_config: EnvConfig | None = None,
    *,
    seed: int = 0,
) -> dict[str, float]:
    config = env_config or EnvConfig()
    return summarise(oracle_results(table, completion, config, seed=seed), config.psi)
