"""DQN: learns a small synthetic problem, checkpoints and resumes exactly, agent files."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import ModelFileError
from modeswitch.switching import EnvConfig
from modeswitch.switching.baselines import conventional_policy
from modeswitch.switching.dqn import DQNConfig, load_agent, save_agent, train
from modeswitch.switching.evaluate import evaluate_policies
from modeswitch.switching.synthetic import (
    PAPER_EPS_T,
    PAPER_EPS_T_PCT,
    REALISTIC_EPS_C,
    REALISTIC_EPS_C_PCT,
    SyntheticBeliefs,
)

MODEL = CompletionModel(
    ErrorCurve("eps_c", np.array(REALISTIC_EPS_C_PCT), np.array(REALISTIC_EPS_C)),
    ErrorCurve("eps_t", np.array(PAPER_EPS_T_PCT), np.array(PAPER_EPS_T)), eps_f=0.05)
SMALL = DQNConfig(total_steps=24_000, num_envs=16, learning_starts=2_000, buffer_size=20_000,
                  batch_size=64, target_update_interval=100, exploration_fraction=0.5,
                  log_interval=4_000, checkpoint_interval=8_000, seed=0)


@pytest.fixture(scope="module")
def tables():
    table = SyntheticBeliefs(mean_length=40).table(60, seed=1)
    return table.split(0.25, seed=0)


def test_dqn_beats_never_switching(tables):
    train_t, test_t = tables
    config = EnvConfig(reference_length=train_t.mean_length)
    policy, log = train(SMALL, train_t, MODEL, config, progress=False)
    assert log[-1]["step"] == SMALL.total_steps and np.isfinite(log[-1]["loss"])
    result = evaluate_policies({"dqn": policy, "conventional": conventional_policy}, test_t, MODEL,
                               config)
    dqn, conventional = result["dqn"], result["conventional"]
    assert dqn["comm_load_reduction"] > 0.3
    assert dqn["task_completion_probability"] > config.psi
    assert dqn["mean_return"] > conventional["mean_return"] + 20


def test_resume_after_interruption_gives_the_uninterrupted_result(tmp_path, tables):
    train_t, _ = tables
    config = EnvConfig(reference_length=train_t.mean_length)
    short = DQNConfig(**{**SMALL.to_dict(), "total_steps": 12_000, "checkpoint_interval": 4_000})
    straight, log_a = train(short, train_t, MODEL, config, progress=False)
    out = tmp_path / "run"
    train(short, train_t, MODEL, config, out_dir=out, progress=False, stop_after_steps=9_000)
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert latest["step"] == 8_000
    resumed, log_b = train(short, train_t, MODEL, config, out_dir=out, progress=False)
    for a, b in zip(straight.q_network.state_dict().values(),
                    resumed.q_network.state_dict().values(), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert [r["step"] for r in log_a] == [r["step"] for r in log_b]
    assert log_a[-1]["return"] == pytest.approx(log_b[-1]["return"])


def test_agent_file_round_trip_and_bad_files(tmp_path, tables):
    train_t, _ = tables
    tiny = DQNConfig(**{**SMALL.to_dict(), "total_steps": 2_000, "learning_starts": 500})
    policy, _ = train(tiny, train_t, MODEL, EnvConfig(), progress=False)
    save_agent(tmp_path / "agent", policy, tiny, EnvConfig(), {"note": "test"})
    loaded, meta = load_agent(tmp_path / "agent")
    obs = np.random.default_rng(0).random((7, train_t.n_classes + 2), dtype=np.float32)
    np.testing.assert_array_equal(loaded(obs), policy(obs))
    assert meta["note"] == "test"
    (tmp_path / "agent" / "q_network.safetensors").write_bytes(b"garbage")
    with pytest.raises(ModelFileError, match="q_network"):
        load_agent(tmp_path / "agent")
    with pytest.raises(ModelFileError, match=r"agent\.json"):
        load_agent(tmp_path / "nothing")


def test_oracle_is_an_upper_bound_on_per_episode_load_reduction(tables):
    from modeswitch.switching.baselines import ThresholdPolicy, oracle_results
    from modeswitch.switching.evaluate import rollout

    _, test_t = tables
    config = EnvConfig(reference_length=test_t.mean_length)
    oracle = oracle_results(test_t, MODEL, config)
    switched = oracle["switches"] > 0
    assert switched.any() and np.all(oracle["P_o"][switched] > config.psi)
    for tau, min_time in ((0.5, 0.0), (0.7, 0.3), (0.9, 0.6)):
        rule = rollout(ThresholdPolicy(tau, min_time, test_t.n_classes), test_t, MODEL, config)
        completes = rule["P_o"] > config.psi
        assert np.all(oracle["load_reduction"][completes] >= rule["load_reduction"][completes])
