"""Early stopping on a monitored loss, shared by the recogniser's and the predictor's training.

It keeps a copy of the weights of the best epoch and says when ``patience`` epochs in a row have
not improved on it by more than ``min_improvement`` (relative; 0: any decrease counts).
"""

from __future__ import annotations

import copy
import math
from typing import Any, Protocol


class HasStateDict(Protocol):
    def state_dict(self) -> dict[str, Any]: ...


class EarlyStopping:
    def __init__(
        self,
        patience: int,
        min_improvement: float = 0.0,
        initial_state: dict[str, Any] | None = None,
    ) -> None:
        self.patience, self.min_improvement = patience, min_improvement
        self.best_loss = math.inf
        self.best_state = initial_state  # the weights to restore if no epoch ever improves
        self.best_epoch = 0
        self.waited = 0  # epochs since the best one

    def update(self, epoch: int, loss: float, module: HasStateDict) -> bool:
        """Record an epoch's monitored loss; True (and ``module``'s weights kept) when it
        improves on the best so far."""
        if loss < self.best_loss * (1.0 - self.min_improvement):
            self.best_loss, self.best_epoch, self.waited = loss, epoch, 0
            self.best_state = copy.deepcopy(module.state_dict())
            return True
        self.waited += 1
        return False

    @property
    def should_stop(self) -> bool:
        return self.waited >= self.patience
