"""The pipeline's agent stage trains its seeds on worker processes: the same agents as in one."""

import numpy as np
import pytest

from modeswitch.atomic import json_text
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import ModeswitchError
from modeswitch.experiments.agent_stage import AgentStageConfig, _SeedJob, _train_seed
from modeswitch.experiments.reproduce import PROFILES
from modeswitch.parallel import map_jobs
from modeswitch.switching import EnvConfig, synthetic
from modeswitch.switching.dqn import DQNConfig


def test_seeds_on_two_processes_equal_the_serial_run(tmp_path):
    table = synthetic.SyntheticBeliefs().table(16, seed=0)
    eps_c = ErrorCurve(
        "eps_c", np.array(synthetic.REALISTIC_EPS_C_PCT), np.array(synthetic.REALISTIC_EPS_C)
    )
    eps_t = ErrorCurve(
        "eps_t",
        np.array(synthetic.PAPER_EPS_T_PCT),
        np.array(synthetic.PAPER_EPS_T),
        mapping="rrmse",
    )
    model = CompletionModel(eps_c, eps_t, eps_f=0.1)
    env = EnvConfig(reference_length=float(np.mean(np.diff(table.offsets))))

    def jobs(folder):
        return [
            _SeedJob(
                DQNConfig(
                    total_steps=800,
                    num_envs=8,
                    learning_starts=200,
                    log_interval=400,
                    checkpoint_interval=400,
                    batch_size=32,
                    seed=seed,
                ),
                table,
                model,
                env,
                tmp_path / folder / str(seed),
                False,
            )
            for seed in (0, 1)
        ]

    serial = map_jobs(_train_seed, jobs("serial"), 1, "seeds", progress=False)
    parallel = map_jobs(_train_seed, jobs("parallel"), 2, "seeds", progress=False)
    obs = np.random.default_rng(0).random((64, serial[0][0].obs_dim)).astype(np.float32)
    for (a, log_a), (b, log_b), config in zip(serial, parallel, jobs("x"), strict=True):
        assert a.tensors.keys() == b.tensors.keys()
        for key in a.tensors:
            np.testing.assert_array_equal(a.tensors[key], b.tensors[key])
        assert _untimed(log_a) == _untimed(log_b)
        np.testing.assert_array_equal(
            a.policy(config.config).q_values(obs), b.policy(config.config).q_values(obs)
        )
    assert not np.array_equal(
        serial[0][0].tensors["body.0.weight"], serial[1][0].tensors["body.0.weight"]
    )  # the seeds differ


def _untimed(log):
    return json_text(
        [{k: v for k, v in row.items() if k not in ("wall_s", "steps_per_s")} for row in log]
    )


@pytest.mark.parametrize(
    ("overrides", "field", "valid"),
    [
        ({"dqn": {"total_step": 10}}, "agent.dqn", "total_steps"),
        ({"env": {"psy": 0.9}}, "agent.env", "psi"),
    ],
)
def test_a_typo_in_a_profile_fails_when_the_profile_is_built(overrides, field, valid):
    with pytest.raises(ModeswitchError, match="unknown") as caught:
        AgentStageConfig(**overrides)
    message = str(caught.value)
    assert field in message and f" {valid}," in message


@pytest.mark.parametrize(
    ("overrides", "field"),
    [({"dqn": {"loss": "l3"}}, "agent.dqn"), ({"env": {"psi": 2.0}}, "agent.env")],
)
def test_a_bad_value_in_a_profile_fails_when_the_profile_is_built(overrides, field):
    with pytest.raises(ModeswitchError, match=field):
        AgentStageConfig(**overrides)


def test_every_built_in_profile_passes_the_checks():
    for profile in PROFILES.values():
        assert AgentStageConfig(**vars(profile.agent)) == profile.agent
