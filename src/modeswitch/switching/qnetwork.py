"""The Q network (one head per return) and the greedy policy it defines."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from modeswitch.errors import ModeswitchError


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
