"""DQN: learns a small synthetic problem, checkpoints and resumes exactly, agent files."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.switching import EnvConfig
from modeswitch.switching.baselines import conventional_policy
from modeswitch.switching.dqn import (
    AGENT_VERSION,
    CHECKPOINT_VERSION,
    DQNConfig,
    NStepWindow,
    TrainingState,
    _clear_statistics,
    _statistics_row,
    load_agent,
    save_agent,
    train,
)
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
    ErrorCurve("eps_t", np.array(PAPER_EPS_T_PCT), np.array(PAPER_EPS_T)),
    eps_f=0.05,
    form="paper",
)
SMALL = DQNConfig(
    total_steps=24_000,
    num_envs=16,
    learning_starts=2_000,
    buffer_size=20_000,
    batch_size=64,
    target_update_interval=100,
    exploration_fraction=0.5,
    log_interval=4_000,
    checkpoint_interval=8_000,
    seed=0,
)


@pytest.fixture(scope="module")
def tables():
    table = SyntheticBeliefs(mean_length=40).table(60, seed=1)
    return table.split(0.25, seed=0)


def test_dqn_beats_never_switching(tables):
    train_t, test_t = tables
    config = EnvConfig(reference_length=train_t.mean_length)
    policy, log = train(SMALL, train_t, MODEL, config, progress=False)
    assert log[-1]["step"] == SMALL.total_steps and np.isfinite(log[-1]["loss"])
    result = evaluate_policies(
        {"dqn": policy, "conventional": conventional_policy}, test_t, MODEL, config
    )
    dqn, conventional = result["dqn"], result["conventional"]
    assert dqn["comm_load_reduction"] > 0.3
    assert dqn["task_completion_probability"] > config.psi
    assert dqn["mean_return"] > conventional["mean_return"] + 20


def test_n_step_window_sums_rewards_within_episodes_only():
    gamma = 0.5
    window = NStepWindow(3, 2, 1, gamma)
    # env 0 runs 5 steps and ends; env 1 ends after 2 steps, then runs on.
    rewards = np.array([[1.0, 10.0], [2.0, 20.0], [3.0, 30.0], [4.0, 40.0], [5.0, 50.0]])
    ends = np.array([[False, False], [False, True], [False, False], [False, False], [True, False]])
    emitted = []
    for step in range(5):
        obs = np.array([[step], [100 + step]], dtype=np.float32)
        nxt = obs + 1
        o, _, ret, n_obs, done, disc = window.push(
            obs, np.zeros(2, np.int64), rewards[step], nxt, ends[step]
        )
        emitted += [
            (float(a[0]), float(r), float(b[0]), float(d), float(g))
            for a, r, b, d, g in zip(o, ret, n_obs, done, disc, strict=True)
        ]
    expected = {
        (100.0, 10 + gamma * 20, 102.0, 1.0, 0.0),
        (101.0, 20.0, 102.0, 1.0, 0.0),
        (0.0, 1 + gamma * 2 + gamma**2 * 3, 3.0, 0.0, gamma**3),
        (1.0, 2 + gamma * 3 + gamma**2 * 4, 4.0, 0.0, gamma**3),
        (2.0, 3 + gamma * 4 + gamma**2 * 5, 5.0, 1.0, 0.0),
        (3.0, 4 + gamma * 5, 5.0, 1.0, 0.0),
        (4.0, 5.0, 5.0, 1.0, 0.0),
        (102.0, 30 + gamma * 40 + gamma**2 * 50, 105.0, 0.0, gamma**3),
    }
    assert {tuple(round(v, 6) for v in e) for e in emitted} == {
        tuple(round(v, 6) for v in e) for e in expected
    }
    assert len(emitted) == len(expected)


def _loop_window_push(window, obs, actions, rewards, next_obs, terminated):
    """The n-step window written entry by entry (age by age, reward by reward): the reference
    the vectorised ``NStepWindow.push`` must equal bit for bit, in the same order."""
    n, h = window.n, window.head
    window.obs[h], window.actions[h] = obs, actions
    window.rewards[h] = np.asarray(rewards, dtype=np.float64).reshape(window.rewards.shape[1:])
    window.pending += 1
    window.head = (h + 1) % n
    rows = []
    for age in range(n):
        for env in range(len(terminated)):
            if window.pending[env] > age and (terminated[env] or age == n - 1):
                slot = (h - age) % n
                total = np.zeros(window.rewards.shape[2])
                for k in range(age + 1):
                    total = total + window.gamma**k * window.rewards[(slot + k) % n, env]
                done = float(terminated[env])
                discount = 0.0 if done else window.gamma ** (age + 1)
                rows.append(
                    (
                        window.obs[slot, env].copy(),
                        window.actions[slot, env],
                        total,
                        next_obs[env],
                        done,
                        discount,
                    )
                )
    window.pending = np.where(terminated, 0, np.minimum(window.pending, n - 1))
    return rows


@pytest.mark.parametrize(("n", "gamma", "returns"), [(64, 1.0, 2), (5, 0.9, 1), (3, 0.97, 2)])
def test_n_step_window_equals_the_entry_by_entry_sums(n, gamma, returns):
    rng = np.random.default_rng(n)
    envs = 7
    fast = NStepWindow(n, envs, 2, gamma, returns)
    slow = NStepWindow(n, envs, 2, gamma, returns)
    for step in range(4 * n):
        obs = rng.normal(size=(envs, 2)).astype(np.float32)
        rewards = rng.normal(size=(envs, returns)) * rng.random((envs, 1))
        rewards[rng.random((envs, returns)) < 0.2] = -0.0  # a sum from +0.0 gives +0.0
        ends = rng.random(envs) < 0.04
        actions = rng.integers(0, 2, envs)
        o, a, ret, n_obs, done, disc = fast.push(obs, actions, rewards, obs + 1, ends)
        expected = _loop_window_push(slow, obs, actions, rewards, obs + 1, ends)
        assert len(o) == len(expected), step
        for i, (e_obs, e_action, e_ret, e_next, e_done, e_disc) in enumerate(expected):
            assert o[i].tobytes() == e_obs.tobytes() and a[i] == e_action
            assert np.atleast_1d(ret[i]).tobytes() == e_ret.astype(np.float32).tobytes(), step
            assert n_obs[i].tobytes() == e_next.tobytes()
            assert (done[i], disc[i]) == (np.float32(e_done), np.float32(e_disc))


def test_one_step_window_passes_transitions_through():
    window = NStepWindow(1, 3, 2, 0.9)
    obs = np.arange(6, dtype=np.float32).reshape(3, 2)
    out = window.push(
        obs, np.array([0, 1, 0]), np.array([1.0, 2.0, 3.0]), obs + 1, np.array([False, True, False])
    )
    np.testing.assert_array_equal(out[0], obs)
    np.testing.assert_array_equal(out[2], [1.0, 2.0, 3.0])
    np.testing.assert_allclose(out[5], [0.9, 0.0, 0.9])


STATE_JSON_FIELDS = (
    "version",
    "config",
    "problem",
    "vector_step",
    "gradient_steps",
    "wall_s",
    "log",
    "window",
    "running_return",
    "lagrange",
    "optimizer",
    "rng",
    "env_rngs",
)


def test_a_log_row_averages_the_statistics_and_clearing_starts_afresh():
    state = TrainingState(vector_step=64, wall_s=2.0, lagrange=3.0)
    state.window = {"loss": [1.0, 3.0], "return": [0.5], "other": [7.0]}
    row = _statistics_row(state, epsilon=0.25)
    assert (row["step"], row["epsilon"], row["steps_per_s"]) == (64, 0.25, 32.0)
    assert (row["loss"], row["return"], row["episodes"], row["lagrange"]) == (2.0, 0.5, 1, 3.0)
    assert np.isnan(row["P_o"])
    assert state.window["loss"] == [1.0, 3.0]  # building a row changes nothing
    _clear_statistics(state.window)
    assert state.window == {"other": [7.0]}


@pytest.mark.parametrize("n_step", [1, 4])
def test_resume_after_interruption_gives_the_uninterrupted_result(tmp_path, tables, n_step):
    train_t, _ = tables
    config = EnvConfig(reference_length=train_t.mean_length)
    short = DQNConfig(
        **{
            **SMALL.to_dict(),
            "total_steps": 12_000,
            "checkpoint_interval": 4_000,
            "n_step": n_step,
            "dueling": n_step > 1,
        }
    )
    straight, log_a = train(short, train_t, MODEL, config, progress=False)
    out = tmp_path / "run"
    train(short, train_t, MODEL, config, out_dir=out, progress=False, stop_after_steps=9_000)
    latest = json.loads((out / "checkpoints" / "latest.json").read_text())
    assert latest["step"] == 8_000
    state = json.loads((out / "checkpoints" / latest["checkpoint"] / "state.json").read_text())
    assert state["version"] == CHECKPOINT_VERSION
    assert set(state) == set(STATE_JSON_FIELDS)  # the layout older checkpoints have
    resumed, log_b = train(short, train_t, MODEL, config, out_dir=out, progress=False)
    for a, b in zip(
        straight.q_network.state_dict().values(),
        resumed.q_network.state_dict().values(),
        strict=True,
    ):
        torch.testing.assert_close(a, b, rtol=0, atol=0)
    assert [r["step"] for r in log_a] == [r["step"] for r in log_b]
    assert log_a[-1]["return"] == pytest.approx(log_b[-1]["return"])


def test_resume_refuses_a_checkpoint_of_another_problem(tmp_path, tables):
    train_t, _ = tables
    config = EnvConfig(reference_length=train_t.mean_length)
    short = DQNConfig(**{**SMALL.to_dict(), "total_steps": 8_000, "checkpoint_interval": 4_000})
    out = tmp_path / "run"
    train(short, train_t, MODEL, config, out_dir=out, progress=False, stop_after_steps=5_000)
    others = [
        (train_t, MODEL, EnvConfig(reference_length=train_t.mean_length, psi=0.9)),
        (train_t, replace(MODEL, rho=0.6), config),
        (train_t.subset(np.arange(train_t.n_episodes - 1)), MODEL, config),
    ]
    for table, model, env in others:
        with pytest.raises(ModeswitchError, match="another problem"):
            train(short, table, model, env, out_dir=out, progress=False)
    # a finished run that ended past its steps (blocks of 16) is run again from its checkpoint
    odd = DQNConfig(**{**short.to_dict(), "total_steps": 1_000, "checkpoint_interval": 1_000})
    train(odd, train_t, MODEL, config, out_dir=tmp_path / "odd", progress=False)
    latest = tmp_path / "odd" / "checkpoints" / "latest.json"
    assert json.loads(latest.read_text())["step"] == 1008
    train(odd, train_t, MODEL, config, out_dir=tmp_path / "odd", progress=False)
    # fewer steps than the checkpoint holds would write an agent its file misdescribes
    fewer = DQNConfig(**{**short.to_dict(), "total_steps": 2_000})
    with pytest.raises(ModeswitchError, match="at step 4000, past the 2000 steps asked for"):
        train(fewer, train_t, MODEL, config, out_dir=out, progress=False)
    train(short, train_t, MODEL, config, out_dir=out, progress=False)  # the same: resumes
    # and --no-resume starts afresh on the new problem
    train(short, train_t, MODEL, others[0][2], out_dir=out, progress=False, resume=False)
    # latest.json names a checkpoint inside its folder, nothing else
    (out / "checkpoints" / "latest.json").write_text('{"checkpoint": "../../elsewhere"}')
    with pytest.raises(ModelFileError, match="expected step-<N>"):
        train(short, train_t, MODEL, config, out_dir=out, progress=False)


def test_agent_file_round_trip_and_bad_files(tmp_path, tables):
    train_t, _ = tables
    tiny = DQNConfig(**{**SMALL.to_dict(), "total_steps": 2_000, "learning_starts": 500})
    policy, _ = train(tiny, train_t, MODEL, EnvConfig(), progress=False)
    save_agent(tmp_path / "agent", policy, tiny, EnvConfig(), {"note": "test"})
    loaded, meta = load_agent(tmp_path / "agent")
    obs = np.random.default_rng(0).random((7, train_t.n_classes + 2), dtype=np.float32)
    np.testing.assert_array_equal(loaded(obs), policy(obs))
    assert meta["note"] == "test" and meta["version"] == AGENT_VERSION
    weights = tmp_path / "agent" / "q_network.safetensors"
    data = bytearray(weights.read_bytes())
    data[-8:] = bytes(b ^ 0xFF for b in data[-8:])  # flipped bytes inside a tensor
    weights.write_bytes(bytes(data))
    with pytest.raises(ModelFileError, match="q_network_sha256"):
        load_agent(tmp_path / "agent")
    (tmp_path / "agent" / "agent.json").write_text("[1]")
    with pytest.raises(ModelFileError, match="JSON object"):
        load_agent(tmp_path / "agent")
    save_agent(tmp_path / "agent", policy, tiny, EnvConfig(), {"note": "test"})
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


def test_training_is_seeded_on_a_fork_of_torchs_rng(tables):
    train_t, _ = tables
    short = replace(SMALL, total_steps=2_000, learning_starts=500, log_interval=1_000)
    config = EnvConfig()
    torch.manual_seed(123)
    expected = torch.rand(3)
    torch.manual_seed(123)
    first, _ = train(short, train_t, MODEL, config, progress=False)
    assert torch.equal(torch.rand(3), expected)  # the caller's stream goes on where it was
    torch.manual_seed(7)  # and the training does not depend on it
    second, _ = train(short, train_t, MODEL, config, progress=False)
    for a, b in zip(first.q_network.parameters(), second.q_network.parameters(), strict=True):
        assert torch.equal(a, b)
