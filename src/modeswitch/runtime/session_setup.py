"""What a session run takes and gives: its models, its ``SessionSetup``, the ``SessionReport``.

``runtime.session`` (the module docstring there) says how the sessions run.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from modeswitch.completion import CompletionModel
from modeswitch.data import Episode
from modeswitch.errors import ModeswitchError
from modeswitch.runtime.config import Policy, Predictor, RuntimeConfig
from modeswitch.runtime.network import (
    BernoulliLoss,
    ChannelConfig,
    GilbertElliottLoss,
    uniform_jitter,
)
from modeswitch.runtime.operators import OperatorErrors, OperatorSkill
from modeswitch.runtime.pipeline import ControlResult
from modeswitch.trajectory.criteria import LetterJudge, TaskCheck
from modeswitch.trajectory.execution import CompletionCheck, CompletionTolerance, Execution

SYSTEMS = ("conventional", "proposed")
BITS_PER_SLOT = 256
# session executor: (episode, joint targets (S, joints)) -> Execution of the whole task
SessionExecutor = Callable[[Episode, np.ndarray], Execution]
PathClassifier = Callable[[np.ndarray], str]


class SessionError(ModeswitchError, ValueError):
    """A session input that does not fit (a ``ValueError`` too)."""


@dataclass(frozen=True)
class SessionModels:
    """The models a session runs: ``recogniser`` has ``stream(n)`` (an IntentRecogniser),
    ``policy`` maps observations (n, K+2) to actions, ``predictor`` predicts remainders."""

    recogniser: Any
    policy: Policy
    predictor: Predictor | None
    classes: tuple[str, ...]


def channel_config(
    loss: float,
    burst: float | None = None,
    latency: int = 0,
    jitter: int = 0,
    delay_bound: int | None = None,
) -> ChannelConfig:
    """Independent loss (``burst`` None or 1) or Gilbert-Elliott loss with that mean burst."""
    if burst is not None and burst > 1 and 0 < loss < 1:
        model: BernoulliLoss | GilbertElliottLoss = GilbertElliottLoss.from_mean(loss, burst)
    else:
        model = BernoulliLoss(loss)
    return ChannelConfig(
        loss=model,
        latency_slots=latency,
        jitter_pmf=uniform_jitter(jitter),
        delay_bound_slots=delay_bound,
    )


def episode_seed(seed: int, index: int) -> int:
    """The network seed of data-set episode ``index``: the same for both systems."""
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])


@dataclass(frozen=True)
class SessionSetup:
    """How sessions run, beside the data, the episodes, the models and the executor.

    ``network``: the packet channel (None: a lossless ``ChannelConfig()``); ``skill``: the
    operators (None: ``OperatorSkill()``); ``runtime``: the runtime options (None: the defaults
    without a stall budget); ``completion``: the model of the analytic P_o beside the measured
    success (None: none for the proposed system); ``classifier``, ``tolerance``: the path check
    (``trajectory.check_completion``); ``letters``: a fitted ``LetterJudge``, success is then
    judged by the ``task`` criterion and ``strict`` is reported beside it; ``seed``: the
    operators' and the network's draws; ``batch_size``: sessions in one control loop;
    ``workers``: processes executing on the robot; ``bits_per_slot`` and
    ``cell_bandwidth_hz``: the load's and the cell analysis' units.
    """

    network: ChannelConfig | None = None
    skill: OperatorSkill | None = None
    runtime: RuntimeConfig | None = None
    completion: CompletionModel | None = None
    classifier: PathClassifier | None = None
    tolerance: CompletionTolerance | None = None
    letters: LetterJudge | None = None
    seed: int = 0
    batch_size: int = 64
    workers: int = 1
    bits_per_slot: int = BITS_PER_SLOT
    cell_bandwidth_hz: float = 20e6
    progress: bool = True

    @classmethod
    def of(cls, setup: SessionSetup | None = None, **options: Any) -> SessionSetup:
        """``setup`` (None: the defaults) with the named fields replaced."""
        return replace(setup or cls(), **options)

    def resolved(self) -> SessionSetup:
        """The same setup with the defaults of ``network``, ``skill`` and ``runtime`` filled in."""
        return replace(
            self,
            network=self.network or ChannelConfig(),
            skill=self.skill or OperatorSkill(),
            runtime=self.runtime or RuntimeConfig(stall_budget_s=math.inf),
        )


@dataclass
class SystemRun:
    """One system's sessions: control results, executions, checks, success per episode
    (``success``: by the session's criterion; ``success_strict``: by ``strict``)."""

    results: list[ControlResult]
    executions: list[Execution]
    checks: list[CompletionCheck]
    operator_error_reached: np.ndarray
    success: np.ndarray
    criterion: str = "strict"
    success_strict: np.ndarray | None = None
    task_checks: list[TaskCheck] | None = None


@dataclass
class SessionReport:
    """What ``run_sessions`` measured; ``summary`` is JSON-ready."""

    indices: np.ndarray
    classes: tuple[str, ...]
    episodes: list[Episode]
    errors: OperatorErrors
    runs: dict[str, SystemRun]
    summary: dict[str, Any] = field(default_factory=dict)
