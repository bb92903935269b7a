"""Synthetic belief tables and error curves for developing and testing the switching agent.

A synthetic episode's belief starts near uniform and converges to the true class after a random
fraction of the task; some episodes first lean towards a wrong class (the early confusions that
make error detection matter). The default error curves are realistic for the paper's setting:
eps_c falls from about 0.7 at 10 % observation to 0.02 from 60 % on, and eps_t is the paper's
LSTM testing RRMSE (10.93, 9.84, 7.48, 4.93, 2.42 % at 50-90 %).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from modeswitch import paper
from modeswitch.switching.episodes import EpisodeTable

PAPER_EPS_T_PCT = tuple(float(pct) for pct in paper.RRMSE_OBSERVATION_PCT)
PAPER_EPS_T = paper.LSTM_EPS_T
REALISTIC_EPS_C_PCT = (10.0, 20.0, 30.0, 40.0, 50.0, 60.0, 70.0, 80.0, 90.0, 100.0)
REALISTIC_EPS_C = (0.70, 0.50, 0.30, 0.15, 0.06, 0.02, 0.02, 0.02, 0.02, 0.02)


@dataclass(frozen=True)
class SyntheticBeliefs:
    """Parameters of the synthetic belief generator."""

    n_classes: int = 4
    mean_length: int = 330
    length_jitter: float = 0.12
    class_length_spread: float = 0.08
    converge_fraction: tuple[float, float] = (0.15, 0.6)
    confusion_probability: float = 0.3
    confidence: float = 7.0
    noise: float = 0.6
    noise_correlation: float = 0.97
    completion_grid_pct: tuple[float, ...] | None = None

    def table(self, n_episodes: int, seed: int = 0) -> EpisodeTable:
        rng = np.random.default_rng(seed)
        class_scale = 1.0 + self.class_length_spread * np.linspace(-1, 1, self.n_classes)
        labels = np.arange(n_episodes) % self.n_classes
        beliefs = [self._episode(int(y), class_scale[y], rng) for y in labels]
        grid, ok = None, None
        if self.completion_grid_pct is not None:
            grid = np.asarray(self.completion_grid_pct, dtype=np.float64) / 100.0
            fail = np.interp(grid, np.asarray(PAPER_EPS_T_PCT) / 100, PAPER_EPS_T)
            ok = rng.random((n_episodes, grid.size)) >= fail
        return EpisodeTable.from_trajectories(
            beliefs,
            labels,
            [chr(97 + i) if self.n_classes <= 26 else str(i) for i in range(self.n_classes)],
            grid,
            ok,
        )

    def _episode(self, label: int, scale: float, rng: np.random.Generator) -> np.ndarray:
        jitter = 1 + self.length_jitter * rng.standard_normal()
        z = max(8, round(self.mean_length * scale * jitter))
        x = (np.arange(z) + 1) / z
        k = self.n_classes
        logits = np.zeros((z, k))
        lo, hi = self.converge_fraction
        centre = rng.uniform(lo, hi)
        logits[:, label] += self.confidence / (1 + np.exp(-(x - centre) / 0.05))
        if rng.random() < self.confusion_probability:
            wrong = (label + 1 + rng.integers(k - 1)) % k
            bump_at = rng.uniform(0.05, centre)
            logits[:, wrong] += 0.8 * self.confidence * np.exp(-0.5 * ((x - bump_at) / 0.07) ** 2)
        logits += self._correlated_noise(z, k, rng)
        logits -= logits.max(axis=1, keepdims=True)
        p = np.exp(logits)
        return (p / p.sum(axis=1, keepdims=True)).astype(np.float32)

    def _correlated_noise(self, z: int, k: int, rng: np.random.Generator) -> np.ndarray:
        a = self.noise_correlation
        innovations = rng.standard_normal((z, k)) * self.noise * np.sqrt(1 - a * a)
        out = np.empty((z, k))
        out[0] = rng.standard_normal(k) * self.noise
        for t in range(1, z):
            out[t] = a * out[t - 1] + innovations[t]
        return out


def measured_belief_error(table: EpisodeTable, observation_pct: np.ndarray) -> np.ndarray:
    """eps_c at each observation percentage: the error rate of argmax L at that fraction."""
    errors = []
    for pct in np.asarray(observation_pct, dtype=float):
        wrong = 0
        for i in range(table.n_episodes):
            z = int(table.lengths[i])
            slot = min(z - 1, max(0, int(np.ceil(pct / 100 * z)) - 1))
            wrong += int(np.argmax(table.episode_beliefs(i)[slot]) != table.labels[i])
        errors.append(wrong / table.n_episodes)
    return np.array(errors)
