"""The mode-switching environment: Gymnasium contract, the paper's reward, error detection,
outcome modes, and the vector form giving identical transitions."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.errors import DataError, ModeswitchError
from modeswitch.switching import (
    ENV_ID,
    EnvArrays,
    EnvConfig,
    EpisodeTable,
    ModeSwitchEnv,
    ModeSwitchVectorEnv,
)
from modeswitch.switching.synthetic import (
    PAPER_EPS_T,
    PAPER_EPS_T_PCT,
    REALISTIC_EPS_C,
    REALISTIC_EPS_C_PCT,
    SyntheticBeliefs,
)


def flat_model(
    eps_c: float = 0.0, eps_t: float = 0.02, eps_f: float = 0.0, form: str = "paper"
) -> CompletionModel:
    """The paper's formulas unless ``form="corrected"`` (tests/test_switching_rules.py)."""
    return CompletionModel(
        ErrorCurve("eps_c", np.array([0.0, 100.0]), np.array([eps_c, eps_c])),
        ErrorCurve("eps_t", np.array([0.0, 100.0]), np.array([eps_t, eps_t])),
        eps_f,
        form=form,
    )


def realistic_model(eps_f: float = 0.05, form: str = "paper") -> CompletionModel:
    return CompletionModel(
        ErrorCurve("eps_c", np.array(REALISTIC_EPS_C_PCT), np.array(REALISTIC_EPS_C)),
        ErrorCurve("eps_t", np.array(PAPER_EPS_T_PCT), np.array(PAPER_EPS_T)),
        eps_f,
        form=form,
    )


def constant_episode(z: int, label: int = 0, k: int = 2) -> np.ndarray:
    belief = np.full((z, k), 0.1 / (k - 1), dtype=np.float32)
    belief[:, label] = 0.9
    return belief


def run(env: ModeSwitchEnv, actions: dict[int, int], episode: int = 0):
    """Play one episode, taking action 1 at the decision indices in ``actions``."""
    env.reset(seed=0, options={"episode": episode})
    rewards, t = [], 0
    while True:
        _, r, terminated, truncated, info = env.step(actions.get(t, 0))
        rewards.append(r)
        t += 1
        assert not truncated
        if terminated:
            return np.array(rewards), info


@pytest.fixture(scope="module")
def synthetic_table() -> EpisodeTable:
    return SyntheticBeliefs(mean_length=60).table(24, seed=3)


def test_registered_env_passes_gymnasium_check(synthetic_table):
    env = gym.make(ENV_ID, table=synthetic_table, completion=realistic_model())
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=1)
    assert obs.shape == (synthetic_table.n_classes + 2,) and obs.dtype == np.float32


def test_always_teleoperation_earns_nothing_since_p_mu_is_below_psi():
    env = ModeSwitchEnv(EpisodeTable.from_trajectories([constant_episode(10)], [0]), flat_model())
    rewards, info = run(env, {})
    assert rewards.sum() == 0.0 and len(rewards) == 9
    assert info["d"] == 10 and info["P_o"] == pytest.approx(0.85 * (1 - 1e-5) ** 2)
    assert info["bonus"] == 0.0 and info["load_reduction"] == 0.0


@pytest.mark.parametrize("first_auto_slot", [1, 4, 9])
def test_switch_gives_one_per_autonomous_slot_plus_bonus(first_auto_slot):
    z = 10
    env = ModeSwitchEnv(EpisodeTable.from_trajectories([constant_episode(z)], [0]), flat_model())
    rewards, info = run(env, {first_auto_slot - 1: 1})
    assert info["d"] == first_auto_slot
    p_t = first_auto_slot / z
    assert info["P_o"] == pytest.approx(p_t * 0.85 * (1 - 1e-5) ** 2 + (1 - p_t) * 0.98)
    bonus = (z - first_auto_slot) / z * 100
    assert rewards[:-1].sum() + rewards[-1] - bonus == pytest.approx(z - first_auto_slot)
    assert info["bonus"] == pytest.approx(bonus)


def test_no_bonus_when_autonomy_is_too_unreliable():
    env = ModeSwitchEnv(
        EpisodeTable.from_trajectories([constant_episode(10)], [0]), flat_model(eps_t=0.3)
    )
    rewards, info = run(env, {2: 1})
    assert info["P_o"] < 0.85 and info["bonus"] == 0.0
    assert rewards.sum() == pytest.approx(7.0)


def wobbling_episode() -> EpisodeTable:
    belief = constant_episode(12)
    belief[5:7] = [0.2, 0.8]
    return EpisodeTable.from_trajectories([belief], [0])


def test_fallback_when_belief_argmax_moves_away():
    env = ModeSwitchEnv(wobbling_episode(), flat_model())
    rewards, info = run(env, {1: 1})
    # Auto from slot 2; detection on L(5) sends slot 6 onwards back to teleoperation.
    assert info["fallbacks"] == 1 and info["switches"] == 1
    assert info["final_mode"] == 0 and info["d"] == 12 - 4
    assert rewards[0] == 0.0 and rewards[1:5].tolist() == [1.0] * 4
    assert rewards[5:-1].sum() == 0.0


def test_detection_margin_suppresses_small_belief_moves():
    env = ModeSwitchEnv(wobbling_episode(), flat_model(), detection_margin=0.7)
    _, info = run(env, {1: 1})
    assert info["fallbacks"] == 0 and info["d"] == 2


def test_voluntary_switch_back_keeps_the_first_switch_as_the_judged_one():
    env = ModeSwitchEnv(EpisodeTable.from_trajectories([constant_episode(10)], [0]), flat_model())
    _, info = run(env, {1: 1, 3: 1, 5: 1})
    assert info["switches"] == 3 and info["d"] == 2 + 2
    assert info["switch_fraction"] == pytest.approx(2 / 10)


def test_a_fallback_restarts_the_judged_switch():
    env = ModeSwitchEnv(wobbling_episode(), flat_model())
    _, info = run(env, {1: 1, 7: 1})
    assert info["fallbacks"] == 1 and info["switch_fraction"] == pytest.approx(8 / 12)


def test_sampled_outcome_follows_the_episode_draws():
    table = EpisodeTable.from_trajectories(
        [constant_episode(10), constant_episode(10, 1)],
        [0, 0],
        completion_grid=np.array([0.5, 1.0]),
        completion_ok=np.array([[True, True], [True, True]]),
    )
    arrays = EnvArrays(table, flat_model(), EnvConfig(outcome="sampled"))
    # Switch at decision 5 (x = 0.6) in both: right intention in episode 0, wrong in episode 1.
    ep, d, last = np.array([0, 1]), np.array([6.0, 6.0]), np.array([5, 15])
    autonomy_decides = np.array([[0.9, 0.0, 0.0], [0.9, 0.0, 0.0]])
    _, success, _ = arrays.outcome(ep, d, last, last, autonomy_decides)
    assert success.tolist() == [True, False]
    caught = np.array([5, -1])  # episode 1 ended teleoperated after a detection fallback
    _, success, _ = arrays.outcome(ep, d, caught, last, autonomy_decides)
    assert success.tolist() == [True, True]
    tele_fails = np.array([[0.1, 0.99, 0.0], [0.1, 0.99, 0.0]])
    _, success, _ = arrays.outcome(ep, d, last, last, tele_fails)
    assert success.tolist() == [False, False]


def test_measured_completion_grid_is_read_at_the_largest_fraction_below():
    table = EpisodeTable.from_trajectories(
        [constant_episode(10)],
        [0],
        completion_grid=np.array([0.5, 0.8]),
        completion_ok=np.array([[False, True]]),
    )
    arrays = EnvArrays(table, flat_model(), EnvConfig(outcome="sampled"))
    u = np.array([[0.9, 0.0, 0.0]])
    ok = [
        bool(
            arrays.outcome(np.array([0]), np.array([s + 1.0]), np.array([s]), np.array([s]), u)[1][
                0
            ]
        )
        for s in (2, 5, 7)
    ]
    assert ok == [False, False, True]


def test_vector_env_transitions_equal_scalar_envs(synthetic_table):
    n, seed = 5, 11
    cases = [
        ({"outcome": "analytic"}, realistic_model()),
        (
            {"outcome": "sampled", "network_errors": "packet", "detection_margin": 0.1},
            realistic_model(eps_f=0.2),
        ),
        ({"decision_interval": 7}, realistic_model()),
    ]
    for options, model in cases:
        config = EnvConfig(**options)
        vec = ModeSwitchVectorEnv(synthetic_table, model, n, config)
        scalars = [ModeSwitchEnv(synthetic_table, model, config) for _ in range(n)]
        obs_v, _ = vec.reset(seed=seed)
        obs_s = np.stack([e.reset(seed=seed + i)[0] for i, e in enumerate(scalars)])
        np.testing.assert_array_equal(obs_v, obs_s)
        rng = np.random.default_rng(0)
        finished = 0
        for _ in range(400):
            actions = (rng.random(n) < 0.15).astype(np.int64)
            obs_v, rew_v, term_v, _, info_v = vec.step(actions)
            for i, env in enumerate(scalars):
                obs, rew, term, _, info = env.step(actions[i])
                assert rew == rew_v[i] and term == term_v[i]
                if term:
                    finished += 1
                    for key in ("d", "Z", "switches", "fallbacks", "P_o", "success", "episode"):
                        assert info[key] == info_v[key][i], key
                    np.testing.assert_array_equal(obs, info_v["final_obs"][i])
                    obs, _ = env.reset()
                np.testing.assert_array_equal(obs, obs_v[i])
        assert finished >= 2 * n


def test_vector_env_without_autoreset_plays_the_given_episodes_once(synthetic_table):
    model, n = realistic_model(), 6
    reference = ModeSwitchVectorEnv(synthetic_table, model, n)
    reference.reset(seed=4)
    episodes, uniforms = reference.episode.copy(), reference.uniforms.copy()
    once = ModeSwitchVectorEnv(synthetic_table, model, n, autoreset=False)
    assert once.metadata["autoreset_mode"] == gym.vector.AutoresetMode.DISABLED
    once.reset(options={"episodes": episodes, "uniforms": uniforms})
    np.testing.assert_array_equal(once.episode, episodes)
    rng, done = np.random.default_rng(1), np.zeros(n, dtype=bool)
    while not done.all():
        actions = (rng.random(n) < 0.2).astype(np.int64)
        _, r_ref, t_ref, _, i_ref = reference.step(actions)
        t_before = once.t.copy()
        _, r, t, _, info = once.step(actions)
        live = ~done
        np.testing.assert_array_equal(r[live], r_ref[live])
        np.testing.assert_array_equal(t[live], t_ref[live])
        for key in ("d", "P_o", "task_success", "load_reduction") if t.any() else ():
            np.testing.assert_array_equal(info[key][t], i_ref[key][t])
        # a finished sub-environment stays where it ended and is not reported again
        assert not t[done].any() and not r[done].any()
        np.testing.assert_array_equal(once.t[done], t_before[done])
        done |= t
    # a saved state keeps which sub-environments have finished
    once.reset(options={"episodes": episodes, "uniforms": uniforms})
    shortest = int(np.argmin(synthetic_table.lengths[episodes]))
    for _ in range(int(synthetic_table.lengths[episodes[shortest]]) - 1):
        once.step(np.zeros(n, dtype=np.int64))
    assert once.finished[shortest] and not once.finished.all()
    clone = ModeSwitchVectorEnv(synthetic_table, model, n, autoreset=False)
    clone.set_state(once.get_state())
    for _ in range(3):
        np.testing.assert_array_equal(
            clone.step(np.ones(n, dtype=np.int64))[1], once.step(np.ones(n, dtype=np.int64))[1]
        )
    np.testing.assert_array_equal(clone.t, once.t)
    # Gymnasium's partial reset restarts only the masked sub-environments
    t_before, mask = once.t.copy(), np.arange(n) == shortest
    once.reset(options={"reset_mask": mask})
    assert once.t[shortest] == 0 and not once.finished[shortest]
    np.testing.assert_array_equal(once.t[~mask], t_before[~mask])
    with pytest.raises(ValueError, match="episodes"):
        once.reset(options={"episodes": np.zeros(n - 1), "uniforms": uniforms})
    with pytest.raises(ValueError, match="uniforms"):
        once.reset(options={"episodes": episodes, "uniforms": uniforms[:, :2]})


def test_decision_interval_covers_k_slots_per_step_and_sums_their_rewards():
    config = EnvConfig(psi=0.0, slot_reward=1.0, bonus_scale=0.0, decision_interval=4)
    env = ModeSwitchEnv(
        EpisodeTable.from_trajectories([constant_episode(11)], [0]), flat_model(), config
    )
    env.reset(seed=0)
    _, r0, term, _, info = env.step(1)  # slots 1..4 autonomous
    assert (r0, term, info["slots"], info["slot_modes"]) == (4.0, False, 5, [1, 1, 1, 1])
    _, r1, term, _, info = env.step(0)
    assert (r1, term, info["slots"]) == (4.0, False, 9)
    _, r2, term, _, info = env.step(1)  # back to teleoperation; only slots 9, 10 remain
    assert (r2, term, info["slot_modes"], info["d"]) == (0.0, True, [0, 0], 3)


def test_vector_state_round_trip_continues_identically(synthetic_table):
    vec = ModeSwitchVectorEnv(synthetic_table, realistic_model(), 3)
    vec.reset(seed=0)
    actions = np.array([1, 0, 1])
    for _ in range(30):
        vec.step(actions * 0)
    state = vec.get_state()
    a = [vec.step(actions)[1] for _ in range(120)]
    vec.set_state(state)
    b = [vec.step(actions)[1] for _ in range(120)]
    np.testing.assert_array_equal(np.array(a), np.array(b))


def test_bad_inputs_are_rejected():
    with pytest.raises(DataError, match="sum to 1"):
        EpisodeTable.from_trajectories([np.full((5, 2), 0.7)], [0])
    with pytest.raises(DataError, match="labels"):
        EpisodeTable.from_trajectories([constant_episode(5)], [3])
    with pytest.raises(ModeswitchError, match="outcome"):
        EnvConfig(outcome="magic")
    env = ModeSwitchEnv(EpisodeTable.from_trajectories([constant_episode(5)], [0]), flat_model())
    with pytest.raises(RuntimeError):
        env.step(0)
    env.reset(seed=0)
    with pytest.raises(ValueError):
        env.step(2)


def test_table_save_load_round_trip(tmp_path, synthetic_table):
    path = tmp_path / "beliefs.npz"
    synthetic_table.save(path)
    loaded = EpisodeTable.load(path)
    np.testing.assert_array_equal(loaded.beliefs, synthetic_table.beliefs)
    assert loaded.classes == synthetic_table.classes
    train, test = loaded.split(0.25, seed=0)
    assert train.n_episodes + test.n_episodes == loaded.n_episodes
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(DataError, match=r"bad\.npz"):
        EpisodeTable.load(tmp_path / "bad.npz")
