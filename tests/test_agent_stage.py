"""The pipeline's agent stage trains its seeds on worker processes: the same agents as in one."""

import numpy as np
import pytest

from modeswitch.atomic import json_text
from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import ModeswitchError
from modeswitch.experiments.agent_stage import (
    AgentStageConfig,
    _cross_fit,
    _SeedJob,
    _split,
    _train_seed,
    run_agent_stage,
)
from modeswitch.experiments.report import _cross_fit_table
from modeswitch.experiments.reproduce import PROFILES
from modeswitch.parallel import map_jobs
from modeswitch.switching import EnvConfig, synthetic
from modeswitch.switching.baselines import (
    ThresholdPolicy,
    conventional_policy,
    fit_threshold,
    oracle_results,
)
from modeswitch.switching.dqn import DQNConfig
from modeswitch.switching.evaluate import rollout, summarise


def _synthetic_curves():
    """The synthetic module's realistic eps_c and the paper's eps_t (rrmse mapping)."""
    eps_c = ErrorCurve(
        "eps_c", np.array(synthetic.REALISTIC_EPS_C_PCT), np.array(synthetic.REALISTIC_EPS_C)
    )
    eps_t = ErrorCurve(
        "eps_t",
        np.array(synthetic.PAPER_EPS_T_PCT),
        np.array(synthetic.PAPER_EPS_T),
        mapping="rrmse",
    )
    return eps_c, eps_t


def test_seeds_on_two_processes_equal_the_serial_run(tmp_path):
    table = synthetic.SyntheticBeliefs().table(16, seed=0)
    eps_c, eps_t = _synthetic_curves()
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


TINY_DQN = {
    "total_steps": 600,
    "num_envs": 8,
    "learning_starts": 200,
    "log_interval": 300,
    "checkpoint_interval": 300,
    "batch_size": 32,
}


def _stage_inputs():
    table = synthetic.SyntheticBeliefs().table(18, seed=1)
    fold = np.arange(table.n_episodes) % 3
    return (table, fold, *_synthetic_curves())


def test_cross_fitted_seeds_are_scored_on_every_episode_by_agents_that_held_it_out(tmp_path):
    table, fold, eps_c, eps_t = _stage_inputs()
    config = AgentStageConfig(dqn=TINY_DQN, seeds=(0, 1), workers=1, cross_fit=True)
    summary = run_agent_stage(table, fold, eps_c, eps_t, config, tmp_path, progress=False)
    cross = summary["cross_fit"]
    assert cross["folds"] == [0, 1, 2] and cross["episodes"] == table.n_episodes
    for seed in ("0", "1"):
        row = cross["seeds"][seed]
        # fold 0 is scored by the stage's own agent of this seed
        assert row["folds"]["0"] == pytest.approx(summary["seeds"][seed]["task_success"])
        # equal folds: the pooled success is the mean of the folds'
        assert row["task_success"] == pytest.approx(np.mean(list(row["folds"].values())))
        assert len(row["lagrange_multipliers"]) == 3
        assert 0.0 <= row["task_success_se"] <= 0.5 and 0.0 <= row["comm_load_reduction_se"] <= 0.5
    for k in (1, 2):  # one agent per seed and other held-out fold, each with its checkpoints
        for seed in (0, 1):
            assert any((tmp_path / "cross_fit" / f"fold{k}_seed{seed}").iterdir())
    assert cross["seed_spread"]["task_success"]["min"] <= cross["seeds"]["1"]["task_success"]
    # the baselines ran beside the seeds: each split's oracle on its own held-out fold, the
    # threshold rule fitted on the main split's training episodes
    splits = [_split(table, fold, k, eps_c, eps_t, config) for k in (0, 1, 2)]
    oracles = [oracle_results(s.test_table, s.model, s.env_config) for s in splits]
    pooled = np.concatenate([o["load_reduction"] for o in oracles])
    assert cross["oracle"]["comm_load_reduction"] == pytest.approx(pooled.mean())
    main = splits[0]
    fit = fit_threshold(main.train_table, main.model, main.env_config, seed=main.dqn_config.seed)
    assert summary["threshold"] == {"tau": fit.tau, "min_time": fit.min_time}
    table_html = _cross_fit_table(cross)
    assert table_html.count("<tr>") == 3 and f"all {table.n_episodes} episodes" in table_html


def test_without_cross_fitting_only_the_held_out_fold_is_scored(tmp_path):
    table, fold, eps_c, eps_t = _stage_inputs()
    config = AgentStageConfig(dqn=TINY_DQN, seeds=(0,), workers=1)
    summary = run_agent_stage(table, fold, eps_c, eps_t, config, tmp_path, progress=False)
    assert summary["cross_fit"] is None
    assert summary["test_episodes"] == 6 and summary["train_episodes"] == 12
    assert not (tmp_path / "cross_fit").exists()


def test_a_test_fold_outside_the_folds_is_refused(tmp_path):
    table, fold, eps_c, eps_t = _stage_inputs()
    config = AgentStageConfig(dqn=TINY_DQN, test_fold=5, workers=1)
    with pytest.raises(ModeswitchError, match="test_fold 5"):
        run_agent_stage(table, fold, eps_c, eps_t, config, tmp_path, progress=False)


def test_cross_fitting_scores_each_fold_with_that_folds_agent_model_and_environment():
    """Policies that differ per (fold, seed): each fold's score must be that fold's policy
    played on that fold's episodes, under that fold's completion model and environment."""
    table, fold, eps_c, eps_t = _stage_inputs()
    config = AgentStageConfig(dqn=TINY_DQN, seeds=(0, 1), cross_fit=True)
    splits = [_split(table, fold, k, eps_c, eps_t, config) for k in (0, 1, 2)]
    policies = {  # job order: fold by fold, seed by seed
        (0, 0): conventional_policy,
        (0, 1): ThresholdPolicy(0.0, 0.0, table.n_classes),  # switches at once
        (1, 0): ThresholdPolicy(0.0, 0.0, table.n_classes),
        (1, 1): ThresholdPolicy(0.6, 0.3, table.n_classes),
        (2, 0): ThresholdPolicy(0.6, 0.3, table.n_classes),
        (2, 1): conventional_policy,
    }
    trained = [policies[(k, i)] for k in (0, 1, 2) for i in (0, 1)]
    oracles = [oracle_results(s.test_table, s.model, s.env_config) for s in splits]
    main = splits[0]  # the stage plays each seed's first-fold agent once and passes it in
    main_runs = [rollout(p, main.test_table, main.model, main.env_config) for p in trained[:2]]
    cross = _cross_fit(splits, trained, main_runs, oracles, config)
    expected_reduction = {}
    for i, seed in enumerate(("0", "1")):
        per_fold = [
            rollout(policies[(k, i)], s.test_table, s.model, s.env_config)
            for k, s in enumerate(splits)
        ]
        for k, s in enumerate(splits):
            assert cross["seeds"][seed]["folds"][str(k)] == pytest.approx(
                summarise(per_fold[k], s.env_config.psi)["task_success"]
            )
        expected_reduction[seed] = np.mean(np.concatenate([r["load_reduction"] for r in per_fold]))
        assert cross["seeds"][seed]["comm_load_reduction"] == pytest.approx(
            expected_reduction[seed]
        )
    assert len({round(v, 9) for v in cross["seeds"]["0"]["folds"].values()}) == 3
    pooled_oracle = np.mean(np.concatenate([o["load_reduction"] for o in oracles]))
    assert cross["oracle"]["comm_load_reduction"] == pytest.approx(pooled_oracle)
    assert cross["seeds"]["1"]["vs_oracle_reduction"] == pytest.approx(
        expected_reduction["1"] / pooled_oracle
    )


def test_a_seed_named_twice_is_refused():
    with pytest.raises(ModeswitchError, match=r"agent\.seeds"):
        AgentStageConfig(seeds=(0, 1, 0))
