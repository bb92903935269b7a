"""The tiny profile runs the whole pipeline end to end, writes the documented results keys, and
its cache skips finished stages and reruns a stage whose configuration changed."""

import json
from dataclasses import replace

import numpy as np
import pytest

from modeswitch.atomic import json_text
from modeswitch.experiments import reproduce as rep
from modeswitch.experiments.browser_check import check_report_in_browser, find_chromium
from modeswitch.stats import binomial_interval


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    results = rep.reproduce("tiny", out, progress=False)
    return out, results


def test_results_json_has_the_documented_keys(tiny_run):
    out, _ = tiny_run
    results = json.loads((out / "results.json").read_text())
    intent = results["intent"]
    assert len(intent["observation_pct"]) == len(intent["accuracy_mean"]) == 10
    per_fold = _accuracy_per_fold_from_oof_beliefs(out, results)
    assert intent["accuracy_mean"] == pytest.approx(np.mean(per_fold, axis=0), abs=1e-6)
    assert intent["accuracy_std"] == pytest.approx(np.std(per_fold, axis=0, ddof=1), abs=1e-6)
    traj = results["trajectory"]
    assert traj["observation_pct"] == [50, 60, 70, 80, 90]
    for name in ("lstm", "cnn"):
        for key in ("train_rrmse_pct", "test_rrmse_pct"):
            assert len(traj[name][key]) == 5 and all(v > 0 for v in traj[name][key])
    policies = results["agent"]["policies"]
    assert set(policies) == {"dqn", "conventional", "threshold", "oracle"}
    assert policies["conventional"]["comm_load_reduction"] == 0.0
    assert policies["conventional"]["task_completion_probability"] == pytest.approx(
        0.85 * (1 - 1e-5) ** 2
    )
    assert results["config"]["profile"]["name"] == "tiny"
    assert set(results["timings_s"]) >= {"dataset", "intent", "trajectory", "agent"}
    agent = results["agent"]
    assert agent["eps_t_mapping"] == "executed"
    assert (agent["reward"], agent["form"]) == ("constrained", "corrected")
    assert agent["lagrange_multiplier"] > 0 and set(agent["seeds"]) == {"0"}
    assert set(agent["seeds"]["0"]) >= {
        "comm_load_reduction",
        "task_completion_probability",
        "task_success",
        "vs_oracle_reduction",
    }
    assert agent["completion"]["calibration"]["format"] == "modeswitch-intent-calibration"
    first_seed = agent["seeds"]["0"]  # the agent the sessions use is the first seed's
    for key in ("comm_load_reduction", "task_completion_probability", "task_success"):
        assert policies["dqn"][key] == first_seed[key]
    oracle_reduction = policies["oracle"]["comm_load_reduction"]
    assert agent["dqn_vs_oracle_reduction"] == pytest.approx(
        policies["dqn"]["comm_load_reduction"] / max(oracle_reduction, 1e-12)
    )
    other = results["agent_other_mapping"]
    assert other["eps_t_mapping"] == "rrmse" and set(other["policies"]) >= {"dqn", "oracle"}
    sessions = results["sessions"]
    assert sessions["summary"]["episodes"] == 2
    variant = sessions["variants"]["threshold"]
    assert variant["comm_load"] == variant["packets_sent"] / variant["slots"]
    assert variant["success_rate"] == variant["successes"] / sessions["summary"]["episodes"]
    conventional = sessions["summary"]["systems"]["conventional"]
    assert conventional["comm_load"] == pytest.approx(1.0, abs=0.02)
    assert sessions["summary"]["criterion"] == "task"
    assert "success_rate_strict" in conventional


def test_the_replanned_completions_follow_the_agents_detection_rule(tiny_run):
    """The trajectory stage measures the re-planned completions under the detection margin the
    agent trains with and the sessions run with, the recipe's."""
    from modeswitch.switching import recipe

    out, results = tiny_run
    keys = results["stage_keys"]
    stage = json.loads(
        (out / "stages" / f"trajectory-{keys['trajectory']}" / "stage.json").read_text()
    )
    agent = json.loads(
        (out / "stages" / f"agent-{keys['agent']}" / "agent" / "agent.json").read_text()
    )
    assert recipe.REPLAN_DETECTION_MARGIN > 0
    assert stage["config"]["replan_margin"] == recipe.REPLAN_DETECTION_MARGIN
    assert agent["env"]["detection_margin"] == recipe.REPLAN_DETECTION_MARGIN
    assert results["agent"]["env_config"]["on_detection"] == "replan"


def _accuracy_per_fold_from_oof_beliefs(out, results):
    """(folds, observation lengths) accuracy recomputed from the out-of-fold beliefs the intent
    stage wrote."""
    from modeswitch.experiments.intent_stage import load_oof_beliefs
    from modeswitch.intent.evaluate import correct_at_observation

    folder = out / "stages" / f"intent-{results['stage_keys']['intent']}"
    beliefs, labels, fold, _ = load_oof_beliefs(folder / "oof_beliefs.npz")
    pct = results["intent"]["observation_pct"]
    per_fold = [
        correct_at_observation([beliefs[i] for i in members], labels[members], pct).mean(axis=0)
        for members in (np.flatnonzero(fold == f) for f in np.unique(fold))
    ]
    return np.array(per_fold)


def test_completion_results_name_both_criteria_and_the_floor(tiny_run):
    completion = tiny_run[1]["trajectory"]["completion"]
    assert completion["methods"] == ["task_space", "lstm"]
    assert completion["default_method"] == "task_space"
    assert isinstance(completion["default_is_best"], bool)
    assert set(completion["calibration"]) >= {
        "genuine_accepted",
        "slip_rejected",
        "swapped_rejected",
    }
    judge = completion["judge"]
    assert judge["slip_threshold"] > 0 and set(judge["thresholds"]) == set(judge["neighbours"])
    assert judge["criterion"]["slip_percentile"] == 99
    for criterion in ("task", "strict"):
        assert set(completion[criterion]) == {"task_space", "lstm", "second_human", "pen_lifted"}
        assert set(completion[criterion]) >= {"pen_lifted"}
        for table in completion[criterion].values():
            assert table["observation_pct"] == [50, 80] and table["episodes"] == 4
            for rate, interval in zip(table["failure_rate"], table["ci95"], strict=True):
                failures = round(rate * 4)
                assert rate == failures / 4
                assert interval == pytest.approx(binomial_interval(failures, 4, z=1.96), abs=1e-6)
        recognised = completion[f"{criterion}_recognised_intention"]
        assert list(recognised) == [completion["default_method"]]
    # the curve the agent and the sessions use is task of the default method
    executed = tiny_run[1]["trajectory"]["eps_t_executed"]
    default = completion["task"][completion["default_method"]]
    # nothing credited before the first measured length, nothing left to do at 100 %
    assert executed["observation_pct"] == [0, *default["observation_pct"], 100]
    assert executed["error_mean"] == [1.0, *default["failure_rate"], 0.0]
    details = json.loads(
        next(tiny_run[0].glob("stages/trajectory-*/executed_details.json")).read_text()
    )
    assert len(details["second_human"]) == 8 and "reasons" in details["lstm"][0]["task"]


def test_report_embeds_every_figure(tiny_run):
    out, _ = tiny_run
    page = (out / "report.html").read_text()
    assert page.count("data:image/png;base64,") >= 9
    assert "missing figure" not in page
    assert "Where and why our results differ" in page
    assert "proposed (threshold)" in page
    # the first table is the measured headline, the analytic beside it
    assert page.index("Headline: measured in closed-loop sessions") < page.index(
        "Where and why our results differ"
    )


@pytest.mark.skipif(find_chromium() is None, reason="Chromium is not installed")
def test_report_renders_in_a_real_browser(tiny_run):
    out, _ = tiny_run
    counts = check_report_in_browser(out / "report.html")
    assert counts["images"] >= 9 and counts["loaded"] == counts["images"]


def test_rerun_skips_finished_stages_and_reruns_a_changed_one(tiny_run, monkeypatch):
    out, first = tiny_run
    calls = []

    def counting(name):
        original = getattr(rep, name)

        def run(*args, **kwargs):
            calls.append(name)
            return original(*args, **kwargs)

        monkeypatch.setattr(rep, name, run)

    counting("run_agent_stage")
    counting("run_session_stage")
    counting("start_cross_validation")  # what a run starts ahead: not for a cached stage
    counting("AgentUnits")
    again = rep.reproduce("tiny", out, progress=False)
    assert calls == [] and again["stage_keys"] == first["stage_keys"]
    tiny = rep.PROFILES["tiny"]
    changed = replace(tiny, sessions=replace(tiny.sessions, rhos=(0.9,)))
    monkeypatch.setitem(rep.PROFILES, "tiny", changed)
    third = rep.reproduce("tiny", out, progress=False)
    assert calls == ["run_session_stage"]  # the changed stage only, not the ones above it
    assert third["stage_keys"]["agent"] == first["stage_keys"]["agent"]
    assert third["stage_keys"]["sessions"] != first["stage_keys"]["sessions"]


def test_agent_eval_cli_reads_a_pipeline_agent(tiny_run, capsys):
    from modeswitch.cli import main

    out, results = tiny_run
    agent = out / "stages" / f"agent-{results['stage_keys']['agent']}" / "agent"
    assert main(["agent", "eval", "--agent", str(agent), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["episodes"] == results["agent"]["test_episodes"]
    assert set(report["policies"]) == {"dqn", "conventional", "threshold", "oracle"}
    expected = json.loads(json_text(results["agent"]["policies"]["dqn"]))  # NaN is null
    assert report["policies"]["dqn"] == pytest.approx(expected)


def test_unknown_profile_is_a_clear_error():
    with pytest.raises(rep.ModeswitchError, match="profile 'huge' is unknown"):
        rep.resolve_profile("huge")


def test_agent_plot_cli_reads_a_pipeline_agent(tiny_run, tmp_path, capsys):
    from modeswitch.cli import main

    out, results = tiny_run
    agent = out / "stages" / f"agent-{results['stage_keys']['agent']}" / "agent"
    assert main(["agent", "plot", "--agent", str(agent), "--out", str(tmp_path)]) == 0
    assert (tmp_path / "training_curve.png").stat().st_size > 0
    assert (tmp_path / "task_example.png").stat().st_size > 0


def test_paper_eps_t_is_the_papers_lstm_testing_rrmse_row():
    from modeswitch import paper
    from modeswitch.switching import synthetic

    curve = rep._paper_eps_t()
    assert curve.observation_pct.tolist() == [50, 60, 70, 80, 90, 100]
    assert curve.error_mean.tolist() == [0.1093, 0.0984, 0.0748, 0.0493, 0.0242, 0.0]
    assert synthetic.PAPER_EPS_T == tuple(curve.error_mean[:-1].tolist()) == paper.LSTM_EPS_T
    assert tuple(curve.observation_pct[:-1].tolist()) == synthetic.PAPER_EPS_T_PCT


def test_completion_references_are_checked_when_the_profile_is_read():
    from modeswitch.experiments.trajectory_stage import TrajectoryStageConfig

    assert TrajectoryStageConfig(references=["second_human"]).references == ("second_human",)
    for bad in (("pen_lifted",), ("second_human", "robot")):
        with pytest.raises(rep.ModeswitchError, match=r"trajectory\.references"):
            TrajectoryStageConfig(references=bad)
    assert rep.resolve_profile("quick").trajectory.references == ("second_human",)
    assert rep.resolve_profile("paper").trajectory.references == ("second_human", "pen_lifted")
