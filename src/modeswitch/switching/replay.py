"""The replay buffer and the n-step window that feeds it (numpy, vectorised over envs)."""

from __future__ import annotations

import numpy as np
import torch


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
        self._k = np.arange(n)  # reward offsets within a window
        self._discount = np.array([gamma**i for i in range(n)])[:, None]  # gamma^k per offset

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
        # The entries that complete, ordered by age (0: the one just pushed), then by env: every
        # pending entry of an env whose episode ended, the oldest of a full window otherwise.
        ages = np.arange(n)[:, None]
        ready = (self.pending[None, :] > ages) & (terminated[None, :] | (ages == n - 1))
        age, env = np.nonzero(ready)
        slot = (h - age) % n
        # The reward k slots after each entry while within its age, summed in order of k (an
        # accumulate, not a pairwise sum: the same floats as adding them one by one).
        k = self._k
        later = self.rewards[(slot[:, None] + k[None, :]) % n, env[:, None]]  # (m, n, returns)
        terms = np.where((k[None, :] <= age[:, None])[:, :, None], self._discount * later, 0.0)
        returns = np.add.accumulate(terms, axis=1)[:, -1] + 0.0  # + 0.0: a sum from +0.0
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
