"""The agent command line: synthetic beliefs -> train -> eval -> plot, and bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from modeswitch.cli import main
from modeswitch.cli.agent import _agent_context
from modeswitch.switching import recipe
from modeswitch.switching.baselines import ThresholdPolicy
from modeswitch.switching.evaluate import trace_episode
from modeswitch.switching.rules import TELE


def test_train_eval_plot_round_trip(tmp_path, capsys):
    table, curves, agent = tmp_path / "beliefs.npz", tmp_path / "curves", tmp_path / "agent"
    assert (
        main(
            [
                "agent",
                "synth-beliefs",
                "--out",
                str(table),
                "--episodes",
                "40",
                "--curves",
                str(curves),
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "agent",
                "train",
                "--beliefs",
                str(table),
                "--eps-c",
                str(curves / "eps_c.json"),
                "--eps-t",
                str(curves / "eps_t.json"),
                "--out",
                str(agent),
                "--steps",
                "3000",
                "--num-envs",
                "8",
            ]
        )
        == 0
    )
    capsys.readouterr()
    # the command line trains the recipe's problem, detection margin included
    meta = json.loads((agent / "agent.json").read_text())
    assert meta["env"]["detection_margin"] == recipe.REPLAN_DETECTION_MARGIN
    assert main(["agent", "eval", "--agent", str(agent), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["policies"]) == {"dqn", "conventional", "threshold", "oracle"}
    assert report["policies"]["conventional"]["comm_load_reduction"] == 0.0
    policies = report["policies"]
    for name, reduction in _reductions_from_slot_modes(agent).items():
        assert policies[name]["comm_load_reduction"] == pytest.approx(reduction)
    assert report["goals"]["dqn_vs_oracle_reduction"] == pytest.approx(
        policies["dqn"]["comm_load_reduction"] / policies["oracle"]["comm_load_reduction"]
    )
    assert main(["agent", "plot", "--agent", str(agent), "--out", str(tmp_path / "png")]) == 0
    assert sorted(p.suffix for p in (tmp_path / "png").iterdir()) == [".png", ".png"]
    _damaged_agent_files_are_refused(agent, tmp_path / "bad", capsys)


def _damaged_agent_files_are_refused(agent, bad, capsys):
    """The agent.json fields every reader takes on trust are checked when it loads."""
    import shutil

    cases = [
        (["eval"], lambda m: m.update(completion=[]), "field 'completion' must be an object"),
        (["eval"], lambda m: m["env"].update(psi=float("nan")), "agent.json: field 'env': "),
        (["eval"], lambda m: m.update(lagrange_multiplier=-1), "'lagrange_multiplier' must be"),
        (["eval"], lambda m: m.update(classes=["w", "x"]), "trained on the classes ['w', 'x']"),
        (["eval"], lambda m: m.update(obs_dim="7"), "field 'obs_dim' must be a whole number"),
        # plot takes no --beliefs: it says so
        (["plot"], lambda m: m["inputs"].update(beliefs="gone.npz"), "put it back"),
    ]
    for command, edit, message in cases:
        shutil.rmtree(bad, ignore_errors=True)
        shutil.copytree(agent, bad)
        meta = json.loads((bad / "agent.json").read_text())
        edit(meta)
        (bad / "agent.json").write_text(json.dumps(meta))
        assert main(["agent", *command, "--agent", str(bad)]) == 2
        assert message in capsys.readouterr().err


def _reductions_from_slot_modes(agent):
    """Per policy, the mean over held-out episodes of the share of slots not teleoperated,
    counted slot by slot on the single-episode environment."""
    policy, meta, table, model, env = _agent_context(agent, None)
    threshold = ThresholdPolicy.from_agent_meta(meta, "agent.json", table.n_classes)
    out = {}
    for name, chosen in {"dqn": policy, "threshold": threshold}.items():
        modes = [
            trace_episode(chosen, table, model, env, i)["mode"] for i in range(table.n_episodes)
        ]
        out[name] = float(np.mean([1.0 - np.mean(m == TELE) for m in modes]))
    return out


def test_eval_without_an_agent_is_a_clear_error(tmp_path, capsys):
    assert main(["agent", "eval", "--agent", str(tmp_path / "none")]) == 2
    assert "agent.json" in capsys.readouterr().err
