"""The agent command line: synthetic beliefs -> train -> eval -> plot, and bad inputs."""

from __future__ import annotations

import json

from modeswitch.cli import main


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
    assert main(["agent", "eval", "--agent", str(agent), "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert set(report["policies"]) == {"dqn", "conventional", "threshold", "oracle"}
    assert report["policies"]["conventional"]["comm_load_reduction"] == 0.0
    assert all(0.0 <= r["comm_load_reduction"] <= 1.0 for r in report["policies"].values())
    assert report["goals"]["dqn_vs_oracle_reduction"] >= 0.0
    assert main(["agent", "plot", "--agent", str(agent), "--out", str(tmp_path / "png")]) == 0
    assert sorted(p.suffix for p in (tmp_path / "png").iterdir()) == [".png", ".png"]


def test_eval_without_an_agent_is_a_clear_error(tmp_path, capsys):
    assert main(["agent", "eval", "--agent", str(tmp_path / "none")]) == 2
    assert "agent.json" in capsys.readouterr().err
