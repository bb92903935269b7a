"""The ``reproduce`` profiles (``tiny``, ``quick``, ``paper``: every stage's sizes), the stage
versions that key the cache, and the differences from the paper the report lists."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

from modeswitch.errors import ModeswitchError, renamed_names
from modeswitch.experiments.agent_stage import AgentStageConfig
from modeswitch.experiments.intent_stage import IntentStageConfig
from modeswitch.experiments.session_stage import SessionStageConfig
from modeswitch.experiments.trajectory_stage import TrajectoryStageConfig
from modeswitch.intent import FCNConfig, IntentConfig, TrainingConfig
from modeswitch.trajectory import PredictorConfig


@dataclass(frozen=True)
class ProfileConfig:
    """Sizes of every stage. ``paper`` follows the paper; ``quick`` aims at 10 minutes on 2
    cores; ``tiny`` is for the test suite."""

    name: str
    samples: int
    seed: int = 0
    intent: IntentStageConfig = field(default_factory=IntentStageConfig)
    trajectory: TrajectoryStageConfig = field(default_factory=TrajectoryStageConfig)
    agent: AgentStageConfig = field(default_factory=AgentStageConfig)
    sessions: SessionStageConfig = field(default_factory=SessionStageConfig)


PROFILES = {
    "tiny": ProfileConfig(
        "tiny",
        samples=16,
        intent=IntentStageConfig(
            folds=2,
            model=IntentConfig(
                method="fcn",
                network=FCNConfig(filters=8),
                training=TrainingConfig(max_epochs=2, patience=2),
            ),
        ),
        trajectory=TrajectoryStageConfig(
            folds=2,
            executed_episodes=4,
            executed_pct=(50, 80),
            predictor=PredictorConfig(max_epochs=2),
        ),
        agent=AgentStageConfig(
            dqn={
                "total_steps": 4000,
                "num_envs": 8,
                "learning_starts": 500,
                "log_interval": 1000,
                "checkpoint_interval": 2000,
                "batch_size": 32,
            }
        ),
        # two workers wherever the other profiles have them: the suite runs their paths
        sessions=SessionStageConfig(episodes=2, losses=(1e-5, 0.5), rhos=(0.85,)),
    ),
    # Against session 14's quick profile: the FCN at half the paper's width (64 filters: 0.4 x
    # the time per epoch, and 36 epochs instead of 24, within one or two of 200 test letters at
    # every length on fold 0 and better over the 3 folds), the CNN at 64 filters, 60k DQN steps
    # and no pen-lifted reference, which together pay for the other mapping's 3 seeds
    # (docs/benchmarks.md, "Session 15"). The LSTM keeps its 128 cells: its RRMSE is the
    # paper's eps_t mapping, and at 64 it rose by 10 %, which put that agent below psi.
    # Session 16: 480 letters instead of 600 (0.78 x the work, the same three folds: with two,
    # each agent trains on one recogniser's beliefs and two of three seeds fell below psi on the
    # other fold).
    "quick": ProfileConfig(
        "quick",
        samples=480,
        intent=IntentStageConfig(
            folds=3,
            model=IntentConfig(
                method="fcn",
                network=FCNConfig(filters=64),
                training=TrainingConfig(max_epochs=36, patience=8),
            ),
        ),
        trajectory=TrajectoryStageConfig(
            folds=3,
            executed_episodes=40,
            executed_pct=(5, 10, 30, 50, 70, 90),
            references=("second_human",),
            predictor=PredictorConfig(max_epochs=24),
            cnn_hidden=64,
        ),
        agent=AgentStageConfig(
            dqn={"total_steps": 60_000},
            seeds=(0, 1, 2),
            other_mapping_seeds=3,
            cross_fit=True,
        ),
        sessions=SessionStageConfig(
            episodes=40, sweep_episodes=12, losses=(1e-5, 0.3), rhos=(0.6, 1.0)
        ),
    ),
    "paper": ProfileConfig(
        "paper",
        samples=600,
        intent=IntentStageConfig(
            folds=5,
            model=IntentConfig(
                method="fcn",
                network=FCNConfig(filters=128),
                training=TrainingConfig(max_epochs=200, patience=10),
            ),
        ),
        trajectory=TrajectoryStageConfig(
            folds=5, executed_episodes=120, predictor=PredictorConfig(max_epochs=1000)
        ),
        agent=AgentStageConfig(
            dqn={"total_steps": 300_000}, seeds=(0, 1, 2), other_mapping_seeds=3, cross_fit=True
        ),
        sessions=SessionStageConfig(
            episodes=120,
            sweep_episodes=60,
            losses=(1e-5, 0.01, 0.05, 0.1, 0.2, 0.3, 0.5),
            rhos=(0.5, 0.6, 0.7, 0.8, 0.85, 0.9, 1.0),
        ),
    ),
}

# A stage's cache key covers its configuration, not its code: bump its version here whenever a
# change to the code would change what the stage writes, so old cached results are not reused.
STAGE_VERSIONS = {
    "dataset": 1,
    "intent": 3,
    "trajectory": 11,
    "agent": 14,
    "agent_other_mapping": 13,
    "sessions": 14,
}

DIFFERENCES = [
    "Data: the paper's 600 trajectories came from a physical testbed and are not public; ours "
    "come from a simulated Franka Panda writing a, b, c, d with a spring-loaded pen, driven by a "
    "sigma-lognormal handwriting model on Hershey glyphs (docs/testbed.md). In our letters a, c "
    "and d start with the same bowl, so no recogniser can tell them apart before the stem.",
    "Accuracy is measured at x % of each episode's own length, by k-fold cross-validation by "
    "episode; the recogniser is one causal CNN for every prefix length.",
    "RRMSE is not defined in the paper; ours is the RMSE over the predicted horizon divided by "
    "each joint's range over the episode, averaged over the joint angles (docs/metrics.md).",
    "eps_t below 50 % observation is not in the paper; we measure it down to 5 %.",
    "The paper does not give eps_f; we measure it from the recogniser's beliefs: the share of "
    "wrong-intention switches that error detection never catches.",
    "The agent is trained on out-of-fold beliefs and evaluated on a held-out fold.",
    "The agent solves a constrained problem by default: most autonomous slots subject to mean "
    "task success >= psi, with a learned Lagrange multiplier (docs/switching.md). Under the "
    "paper's reward its optimum is to switch at once, which loses the task. It decides every "
    "10 slots (0.1 s), not every slot.",
    "The completion model is corrected by default: a wrong intention fails the task even when "
    "error detection catches it, and P_o = (1 - P_t (1 - P_mu)) P_sigma. Figs. 6-9 use the "
    "paper's form; the agent, the oracle and the sessions' analytic P_o use the corrected one.",
]


def resolve_profile(name: str, seed: int | None = None) -> ProfileConfig:
    if name not in PROFILES:
        raise ModeswitchError(f"profile {name!r} is unknown; expected one of {', '.join(PROFILES)}")
    profile = PROFILES[name]
    return profile if seed is None else replace(profile, seed=seed)


# The names before #18 (one suffix, one spelling) still work, warning that they moved.
__getattr__ = renamed_names(__name__, {"Profile": "ProfileConfig"})
