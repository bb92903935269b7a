"""The switching rules written once: a hand-played episode, the runtime making the training
environment's decisions slot by slot, the corrected outcome by hand, and the constrained learner
keeping psi where the paper's reward does not."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from modeswitch.completion import CompletionModel, ErrorCurve
from modeswitch.runtime.pipeline import OperatorSide, RuntimeConfig
from modeswitch.switching import EnvArrays, EnvConfig, EpisodeTable
from modeswitch.switching.baselines import ThresholdPolicy
from modeswitch.switching.dqn import DQNConfig, train
from modeswitch.switching.evaluate import rollout, trace_episode
from modeswitch.switching.rules import AUTO, TELE, SwitchRules, judged_switch


def flat_model(eps_t: float = 0.0, form: str = "corrected", rho: float = 0.85) -> CompletionModel:
    return CompletionModel(
        ErrorCurve("eps_c", np.array([0.0, 100.0]), np.array([0.0, 0.0])),
        ErrorCurve("eps_t", np.array([0.0, 100.0]), np.array([eps_t, eps_t])),
        0.0,
        rho=rho,
        eps_d=0.0,
        eps_q=0.0,
        form=form,
    )


def beliefs_switching_leader(
    z: int, first: int, second: int, change_at: int, k: int = 3
) -> np.ndarray:
    """Confident in ``first`` until slot ``change_at``, then in ``second``."""
    b = np.full((z, k), 0.05 / (k - 1), dtype=np.float32)
    b[:change_at, first] = 0.95
    b[change_at:, second] = 0.95
    if first != second:
        b[:change_at, second] = b[change_at:, first] = 0.05 / (k - 1)
    return b / b.sum(axis=1, keepdims=True)


def test_rules_on_a_hand_played_episode():
    rules = SwitchRules(reference_length=10.0, detection_margin=0.1, decision_interval=2)
    beliefs = np.array([[0.6, 0.4], [0.46, 0.54], [0.2, 0.8]], dtype=np.float32)
    obs = rules.observation(beliefs, np.array([1, 5, 40]), np.array([TELE, AUTO, AUTO]))
    # T = observed slots / reference length, capped at 3
    assert obs[:, 2].tolist() == pytest.approx([0.1, 0.5, 3.0])
    assert obs[:, 3].tolist() == [TELE, AUTO, AUTO]
    # autonomous on intention 0: falls back only when the leader beats it by more than 0.1
    fires = rules.detection_fires(beliefs, np.array([0, 0, 0]), np.array([True, True, False]))
    assert fires.tolist() == [False, False, False]
    fires = rules.detection_fires(beliefs[[2]], np.array([0]), np.array([True]))
    assert fires.tolist() == [True]
    assert rules.is_decision(np.arange(5)).tolist() == [True, False, True, False, True]
    # judged: the first switch since the last fallback; the last switch when it ended after one
    assert judged_switch([(3, "switch"), (9, "switch_back"), (12, "switch")]) == 3
    assert judged_switch([(3, "switch"), (7, "detection_fallback"), (12, "switch")]) == 12
    assert judged_switch([(3, "switch"), (7, "detection_fallback")]) == 3
    assert judged_switch([]) == -1


class ReplayedBeliefs:
    """A recogniser that returns the table's belief rows, slot after slot."""

    def __init__(self, beliefs: np.ndarray) -> None:
        self.beliefs, self.slot = beliefs, 0

    def update(self, k_t: np.ndarray) -> np.ndarray:
        row = self.beliefs[min(self.slot, len(self.beliefs) - 1)]
        self.slot += 1
        return row[None, :]

    def reset(self, stream_index: object = None) -> None:
        self.slot = 0


class Recorder:
    """A threshold rule that keeps every observation it is asked about."""

    def __init__(self, seen: list[np.ndarray]) -> None:
        self.seen, self.rule = seen, ThresholdPolicy(tau=0.9, min_time=0.1, n_classes=3)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(np.array(obs, dtype=np.float32))
        return self.rule(obs[:, :5])


@pytest.mark.parametrize(("interval", "observe_fallback"), [(1, False), (3, True)])
def test_runtime_makes_the_training_environments_decisions(interval, observe_fallback):
    episodes = [
        beliefs_switching_leader(40, 0, 1, 18),
        beliefs_switching_leader(30, 2, 2, 5),
        beliefs_switching_leader(50, 1, 0, 30),
    ]
    episodes[1][:4] = 1.0 / 3  # undecided at first
    table = EpisodeTable.from_trajectories(episodes, [1, 2, 0])
    env_config = EnvConfig(
        reference_length=40.0, decision_interval=interval, observe_fallback=observe_fallback
    )
    runtime = RuntimeConfig.from_agent_meta({"env": env_config.to_dict()})
    fallbacks = 0
    for i in range(table.n_episodes):
        seen_by_env, seen_by_runtime = [], []
        trace = trace_episode(Recorder(seen_by_env), table, flat_model(), env_config, i)
        side = OperatorSide(
            ReplayedBeliefs(table.episode_beliefs(i)), Recorder(seen_by_runtime), 1, 2, 3, runtime
        )
        modes = [
            int(side.step(np.zeros((1, 2), dtype=np.float32)).mode[0])
            for _ in range(table.lengths[i])
        ]
        assert modes == trace["mode"].tolist(), f"episode {i}"
        # the same observation rows, F(t) included; the runtime, which cannot know Z, also asks
        # at the last slot, where a switch changes nothing
        assert np.array_equal(
            np.concatenate(seen_by_runtime)[: len(seen_by_env)], np.concatenate(seen_by_env)
        ), f"episode {i}"
        caught = sum(e.kind == "detection_fallback" for e in side.events)
        assert caught == int(trace["fallback"].sum()), f"episode {i}"
        fallbacks += caught
    assert fallbacks >= 1  # the first episode's belief moves away after the switch


def always_toggle(obs: np.ndarray) -> np.ndarray:
    return np.ones(obs.shape[0], dtype=np.int64)


@pytest.mark.parametrize("policy_returns", [True, False])
def test_a_toggle_in_autonomy_returns_only_when_the_rules_let_the_policy_return(policy_returns):
    table = EpisodeTable.from_trajectories([beliefs_switching_leader(30, 1, 1, 30)], [1])
    env_config = EnvConfig(
        reference_length=30.0, decision_interval=5, policy_returns=policy_returns
    )
    runtime = RuntimeConfig.from_agent_meta({"env": env_config.to_dict()})
    assert runtime.rules.policy_returns is policy_returns
    trace = trace_episode(always_toggle, table, flat_model(), env_config, 0)
    side = OperatorSide(ReplayedBeliefs(table.episode_beliefs(0)), always_toggle, 1, 2, 3, runtime)
    modes = [int(side.step(np.zeros((1, 2), dtype=np.float32)).mode[0]) for _ in range(30)]
    assert modes == trace["mode"].tolist()
    # decisions at slots 0, 5, 10, ...: each toggle sets the mode from the next slot on
    if policy_returns:
        assert modes[1:6] == [AUTO] * 5 and modes[6:11] == [TELE] * 5
    else:
        assert modes == [TELE] + [AUTO] * 29
    vector = rollout(always_toggle, table, flat_model(), env_config)
    expected_switches = 6 if policy_returns else 1
    assert vector["switches"].reshape(-1).tolist() == [expected_switches]
    assert trace["summary"]["switches"] == expected_switches


def test_replanning_runtime_and_environments_agree_and_a_corrected_intention_can_win():
    # switched on 0 (wrong) at slot 4, the belief moves to the right 1 at slot 18
    table = EpisodeTable.from_trajectories([beliefs_switching_leader(40, 0, 1, 18)], [1])
    outcomes = {}
    for on_detection in ("fallback", "replan"):
        env_config = EnvConfig(
            reference_length=40.0,
            reward="constrained",
            policy_returns=False,
            on_detection=on_detection,
        )
        runtime = RuntimeConfig.from_agent_meta({"env": env_config.to_dict()})
        assert runtime.rules.replans is (on_detection == "replan")
        policy = ThresholdPolicy(tau=0.9, min_time=0.1, n_classes=3)
        trace = trace_episode(policy, table, flat_model(eps_t=0.1), env_config, 0)
        side = OperatorSide(ReplayedBeliefs(table.episode_beliefs(0)), policy, 1, 2, 3, runtime)
        steps = [side.step(np.zeros((1, 2), dtype=np.float32)) for _ in range(40)]
        assert [int(s.mode[0]) for s in steps] == trace["mode"].tolist()
        vector = rollout(policy, table, flat_model(eps_t=0.1), env_config)
        assert vector["task_success"].reshape(-1)[0] == pytest.approx(
            trace["summary"]["task_success"]
        )
        outcomes[on_detection] = trace["summary"]["task_success"], steps, side.events
    task, _, events = outcomes["fallback"]
    # falling back, the wrong intention's ink stays: lost, although it switches again on the 1
    assert task == 0.0 and [e.kind for e in events] == ["switch", "detection_fallback", "switch"]
    task, steps, events = outcomes["replan"]
    assert [(e.slot, e.kind) for e in events] == [(3, "switch"), (18, "replan")]
    assert [int(s.intention[0]) for s in steps[4:]] == [0] * 14 + [1] * 22
    # 4 teleoperated slots (0..3), the rest autonomous, ending on the right intention
    assert task == pytest.approx((1 - 4 / 40 * 0.15) * 0.9)


def test_a_replan_commits_to_an_intention_as_a_switch_does():
    # an "1" whose belief goes 0 -> 1 -> 0 -> 1: three re-plans, two onto a wrong intention
    b = beliefs_switching_leader(60, 0, 1, 18)
    b[30:40] = beliefs_switching_leader(10, 0, 0, 10)
    table = EpisodeTable.from_trajectories([b], [1])
    env_config = EnvConfig(
        reference_length=60.0, reward="constrained", policy_returns=False, on_detection="replan"
    )
    policy = ThresholdPolicy(tau=0.9, min_time=0.05, n_classes=3)
    summary = trace_episode(policy, table, flat_model(), env_config, 0)["summary"]
    vector = rollout(policy, table, flat_model(), env_config)
    # wrong: the switch on 0 and the re-plan back onto 0; each was caught by a later re-plan
    assert (summary["wrong_switches"], summary["caught_wrong_switches"]) == (2, 2)
    assert vector["wrong_switches"].reshape(-1).tolist() == [2]
    assert summary["task_success"] > 0  # it ended on the right intention


def test_corrected_outcome_by_hand():
    right_then_wrong = beliefs_switching_leader(20, 0, 1, 12)
    table = EpisodeTable.from_trajectories([right_then_wrong, right_then_wrong], [0, 1])
    arrays = EnvArrays(table, flat_model(eps_t=0.1), EnvConfig(reward="constrained"))
    ep, d = np.array([0, 1]), np.array([6.0, 6.0])
    anchor = np.array([5, 25])  # switched at decision 5 (x = 0.3) in both, on intention 0
    p_o, _, task = arrays.outcome(ep, d, anchor, anchor, np.zeros((2, 3)), np.array([0, 1]))
    p_tele = 6 / 20
    # right: the teleoperated part and the completion must both succeed
    assert task[0] == pytest.approx((1 - p_tele * 0.15) * 0.9)
    # wrong intention (episode 1 is a "1"): a failed task, caught or not
    assert task[1] == 0.0
    # analytic P_o knows nothing of the outcome: the same for both
    assert p_o[0] == pytest.approx(p_o[1])
    paper = EnvArrays(table, flat_model(eps_t=0.1, form="paper"), EnvConfig())
    caught = np.array([5, -1])  # episode 1 fell back after its wrong switch
    _, _, paper_task = paper.outcome(ep, d, caught, anchor, np.zeros((2, 3)), np.array([0, 1]))
    # the paper counts a caught wrong intention as a success of the autonomous part
    assert paper_task[1] == pytest.approx(p_tele * 0.85 + (1 - p_tele) * 1.0)


def test_corrected_outcome_counts_packets_once_and_needs_no_switch_count():
    table = EpisodeTable.from_trajectories([beliefs_switching_leader(200, 0, 0, 100)], [1])
    model = CompletionModel(
        ErrorCurve("eps_c", np.array([0.0, 100.0]), np.array([0.0, 0.0])),
        ErrorCurve("eps_t", np.array([0.0, 100.0]), np.array([0.0, 0.0])),
        0.0,
        rho=1.0,
        eps_d=0.01,
        eps_q=0.0,
    )
    arrays = EnvArrays(table, model, EnvConfig(network_errors="packet"))
    anchor = np.array([99])  # 100 teleoperated slots, then autonomy on intention 0
    _, _, task = arrays.outcome(
        np.array([0]), np.array([100.0]), anchor, anchor, np.zeros((1, 3)), np.array([0])
    )
    assert task[0] == pytest.approx(0.99**100)  # every teleoperated packet must arrive
    # the episode is a "1": without a count, the judged switch's wrong intention fails it
    _, _, task = arrays.outcome(np.array([0]), np.array([100.0]), anchor, anchor, np.zeros((1, 3)))
    assert task[0] == 0.0


def test_oracle_does_not_depend_on_the_observation_layout():
    from modeswitch.switching.baselines import oracle_results

    table = EpisodeTable.from_trajectories(
        [beliefs_switching_leader(30, 0, 1, 12), beliefs_switching_leader(30, 1, 1, 5)], [1, 1]
    )
    runs = [
        oracle_results(table, flat_model(), EnvConfig(reward="constrained", observe_fallback=flag))
        for flag in (False, True)
    ]
    for key in ("load_reduction", "switches", "task_success"):
        assert runs[0][key].tolist() == runs[1][key].tolist()
    # constrained: the oracle only keeps switches whose task succeeds (never the wrong one)
    assert np.all(runs[1]["task_success"] > 0.85) and runs[1]["load_reduction"][0] > 0.5


def brute_force_oracle(table: EpisodeTable, model: CompletionModel, config: EnvConfig):
    """The oracle by its definition, one scalar episode per candidate: teleoperate until
    decision s, then switch (keep: once; persist: whenever teleoperated), or never switch;
    the largest load reduction that completes, ties to the surer completion."""
    from modeswitch.switching import ModeSwitchEnv
    from modeswitch.switching.baselines import episode_uniforms

    config = replace(config, decision_interval=1, reference_length=table.mean_length)
    uniforms = episode_uniforms(table.n_episodes, 0)
    measure = "task_success" if config.reward == "constrained" else "success"
    best = []
    for i in range(table.n_episodes):
        decisions = int(table.lengths[i]) - 1
        outcomes = []
        for s, persist in [(s, p) for p in (False, True) for s in range(decisions)] + [(-1, 0)]:
            env = ModeSwitchEnv(table, model, config)
            env.reset(seed=0, options={"episode": i})
            env._uniforms = uniforms[i]
            for t in range(decisions):
                switch = s >= 0 and env._mode == TELE and (t == s or (persist and t > s))
                *_, info = env.step(int(switch))
            done = info[measure] > config.psi if measure == "task_success" else info[measure]
            outcomes.append((s < 0 or done, info["load_reduction"], float(info[measure])))
        best.append(max(o[1:] for o in outcomes if o[0]))
    return np.array(best)


@pytest.mark.parametrize("batch", [1, 1 << 16])
@pytest.mark.parametrize(
    "config, model",
    [
        (EnvConfig(reward="constrained", psi=0.8), flat_model(eps_t=0.05)),
        # a caught wrong switch succeeds in the paper's form: switching straight back can win
        (EnvConfig(outcome="sampled"), flat_model(eps_t=0.4, form="paper")),
    ],
)
def test_oracle_is_the_best_candidate_played_one_by_one(monkeypatch, batch, config, model):
    from modeswitch.switching import baselines

    table = ambiguous_table(n=8, z=14, seed=2)
    monkeypatch.setattr(baselines, "ORACLE_BATCH_ENVS", batch)  # one episode per batch, or all
    oracle = baselines.oracle_results(table, model, config)
    expected = brute_force_oracle(table, model, config)
    np.testing.assert_array_equal(oracle["load_reduction"], expected[:, 0])
    assert np.array_equal(oracle["episode"], np.arange(8)) and oracle["load_reduction"].max() > 0


def ambiguous_table(n: int = 80, z: int = 40, seed: int = 0) -> EpisodeTable:
    """Two letters alike for the first half: the belief leans on a coin flip until then (right
    half of the time), then names the right one."""
    rng = np.random.default_rng(seed)
    beliefs, labels = [], []
    for i in range(n):
        label = i % 2
        guess = label if rng.random() < 0.5 else 1 - label
        b = np.zeros((z, 2), dtype=np.float32)
        b[: z // 2, guess] = 0.9
        b[: z // 2, 1 - guess] = 0.1
        b[z // 2 :, label] = 0.99
        b[z // 2 :, 1 - label] = 0.01
        beliefs.append(b)
        labels.append(label)
    return EpisodeTable.from_trajectories(beliefs, labels)


def test_constrained_learner_keeps_psi_where_the_paper_reward_does_not():
    table = ambiguous_table()
    model = flat_model(eps_t=0.02)
    small = dict(
        total_steps=24_000,
        num_envs=16,
        learning_starts=1_000,
        buffer_size=20_000,
        batch_size=64,
        target_update_interval=100,
        log_interval=6_000,
        lagrange_interval=2_000,
        seed=0,
    )
    paper_env = EnvConfig(reference_length=40.0, slot_reward=10.0 / 40)
    paper, _ = train(DQNConfig(**small, n_step=8), table, model, paper_env, progress=False)
    paper_result = rollout(paper, table, model, paper_env)
    constrained_env = EnvConfig(
        reward="constrained",
        reference_length=40.0,
        slot_reward=1 / 40,
        decision_interval=4,
        observe_fallback=True,
    )
    agent, _ = train(
        DQNConfig(
            **small, n_step=16, updates_per_step=4, end_epsilon=0.1, explore_switch_probability=0.1
        ),
        table,
        model,
        constrained_env,
        progress=False,
    )
    result = rollout(agent, table, model, constrained_env)
    # The paper's reward pays for P_o > psi, which the analytic model grants a coin-flip switch.
    assert np.mean(paper_result["task_success"]) < 0.85
    assert np.mean(result["task_success"]) >= 0.85
    # ... and the constrained agent still switches once the letter is known
    assert np.mean(result["load_reduction"]) > 0.3
    assert agent.lagrange is not None and agent.lagrange > 0


def test_multiplier_search_finds_the_first_feasible_lambda_when_success_is_not_monotone(
    monkeypatch,
):
    import modeswitch.switching.multiplier as multiplier

    def success(q, lagrange, *args):  # at huge lambda the policy follows Q_task's noise
        return multiplier.GreedyResult(
            0.5 if lagrange < 1.0 else 0.9 if lagrange < 100.0 else 0.85, 0.4
        )

    monkeypatch.setattr(multiplier, "greedy_task_success", success)
    found = multiplier.fit_multiplier(None, None, None, None, target=0.86)
    assert 1.0 <= found < 1.05
    # nowhere feasible: the most successful lambda
    found = multiplier.fit_multiplier(None, None, None, None, target=0.95)
    assert 1.0 <= found < 100.0


def test_multiplier_search_asks_for_a_confident_success_when_told(monkeypatch):
    import modeswitch.switching.multiplier as multiplier

    def success(q, lagrange, *args):  # success rises with lambda; 0.02 standard error
        return multiplier.GreedyResult(min(0.95, 0.8 + 0.05 * np.log10(lagrange + 1.0)), 0.4, 0.02)

    monkeypatch.setattr(multiplier, "greedy_task_success", success)
    plain = multiplier.fit_multiplier(None, None, None, None, target=0.86)
    confident = multiplier.fit_multiplier(None, None, None, None, target=0.86, confidence=0.95)
    # the mean must clear 0.86 + 1.645 * 0.02 = 0.893
    assert success(None, plain).success == pytest.approx(0.86, abs=2e-3)
    assert success(None, confident).success == pytest.approx(0.893, abs=2e-3)
    assert confident > plain


def test_the_env_carries_every_switching_rule_and_the_runtime_holds_the_same_block():
    import dataclasses

    from modeswitch.switching.rules import SWITCH_RULE_FIELDS

    env_defaults = {f.name: f.default for f in dataclasses.fields(EnvConfig)}
    rule_defaults = {f.name: f.default for f in dataclasses.fields(SwitchRules)}
    for name in SWITCH_RULE_FIELDS:
        assert name in env_defaults, name
        if name != "reference_length":  # the env's None: the table's mean length
            assert env_defaults[name] == rule_defaults[name], name
    runtime_fields = {f.name: f.type for f in dataclasses.fields(RuntimeConfig)}
    assert runtime_fields["rules"] == "SwitchRules"
    assert not set(SWITCH_RULE_FIELDS) & set(runtime_fields)
    chosen = dict(
        time_feature="slots",
        max_time_feature=2.0,
        error_detection=False,
        detection_margin=0.2,
        decision_interval=4,
        observe_fallback=True,
        policy_returns=False,
    )
    env = EnvConfig(reference_length=50.0, **chosen)
    runtime = RuntimeConfig.from_agent_meta({"env": env.to_dict()})
    assert runtime.rules == env.rules(50.0) == SwitchRules(50.0, **chosen)


def test_a_replan_in_the_last_slot_counts_as_in_the_runtime():
    # the belief moves to the right 1 only in the last slot: the robot still re-plans
    table = EpisodeTable.from_trajectories([beliefs_switching_leader(40, 0, 1, 39)], [1])
    env_config = EnvConfig(
        reference_length=40.0, reward="constrained", policy_returns=False, on_detection="replan"
    )
    policy = ThresholdPolicy(tau=0.9, min_time=0.1, n_classes=3)
    trace = trace_episode(policy, table, flat_model(eps_t=0.1), env_config, 0)
    vector = rollout(policy, table, flat_model(eps_t=0.1), env_config)
    runtime = RuntimeConfig.from_agent_meta({"env": env_config.to_dict()})
    side = OperatorSide(ReplayedBeliefs(table.episode_beliefs(0)), policy, 1, 2, 3, runtime)
    steps = [side.step(np.zeros((1, 2), dtype=np.float32)) for _ in range(40)]
    assert [(e.slot, e.kind) for e in side.events] == [(3, "switch"), (39, "replan")]
    assert int(steps[-1].intention[0]) == 1
    expected = (1 - 4 / 40 * 0.15) * 0.9
    assert trace["summary"]["task_success"] == pytest.approx(expected)
    assert vector["task_success"].reshape(-1)[0] == pytest.approx(expected)


def test_a_wrong_switch_handed_back_keeps_its_ink_under_replanning():
    # switched on the wrong 0, the policy hands back, then switches on the right 1
    table = EpisodeTable.from_trajectories([beliefs_switching_leader(30, 0, 1, 12)], [1])
    env_config = EnvConfig(
        reference_length=30.0,
        reward="constrained",
        decision_interval=5,
        policy_returns=True,
        on_detection="replan",
        error_detection=False,
    )
    trace = trace_episode(always_toggle, table, flat_model(), env_config, 0)
    assert trace["summary"]["switches"] > 2 and trace["summary"]["task_success"] == 0.0
    vector = rollout(always_toggle, table, flat_model(), env_config)
    assert vector["task_success"].reshape(-1).tolist() == [0.0]


def test_the_replanning_model_and_recipe():
    from modeswitch.switching import recipe

    eps_c = ErrorCurve("eps_c", np.array([0.0, 100.0]), np.array([0.6, 0.1]))
    eps_t = ErrorCurve("eps_t", np.array([0.0, 100.0]), np.array([0.2, 0.0]))
    plain = CompletionModel(eps_c, eps_t, 0.0)
    replanning = CompletionModel(eps_c, eps_t, 0.0, replanning=True)
    # the task ends on the recogniser's final intention, whatever it believed at the switch
    assert replanning.p_right(0.2) == pytest.approx(0.9)
    assert plain.p_right(0.2) == pytest.approx(0.5)
    assert CompletionModel.from_description(replanning.describe()).replanning is True
    assert recipe.replans("constrained", {}) and not recipe.replans("paper", {})
    assert not recipe.replans("constrained", {"on_detection": "fallback"})
