"""Simulated sessions: both systems on the same operators and network, counted not computed."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from modeswitch.intent import FCNConfig, IntentConfig, IntentRecogniser, TrainingConfig
from modeswitch.runtime import (
    OperatorSkill,
    SessionModels,
    channel_config,
    plot_timeline,
    run_sessions,
    success_vs_loss,
)
from modeswitch.runtime.session import PandaSessionExecutor, SessionError
from modeswitch.trajectory import Execution
from modeswitch.trajectory.synthetic import planar_fk, synthetic_dataset

torch.set_num_threads(1)
PERFECT = OperatorSkill(rho=1.0)
LIMITS = (50.0,) * 7


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(n_per_class=6, n_classes=3, n_joints=7, seed=1)


@pytest.fixture(scope="module")
def recogniser(data):
    params = IntentConfig(
        network=FCNConfig(filters=8, kernel_sizes=(3, 3), dilations=(1, 1), dense_units=8),
        training=TrainingConfig(max_epochs=2),
    )
    return IntentRecogniser(params).fit(data, seed=0)


class TruthPredictor:
    """The true remainder of whichever episode the prefix belongs to (perfect prediction)."""

    channels_ = tuple(f"q{i}" for i in range(1, 8))

    def __init__(self, data):
        self.data = data

    def predict_many(self, prefixes, labels, horizons=None):
        out = []
        for prefix in prefixes:
            n = prefix.shape[1]
            episode = min(
                self.data,
                key=lambda e: np.abs(e.k[:, :n] - prefix).sum() if e.length >= n else np.inf,
            )
            out.append(episode.k[:7, n:])
        return out


def switch_at(fraction_of_reference):
    def policy(obs):
        return ((obs[:, -2] >= fraction_of_reference) & (obs[:, -1] == 0)).astype(np.int64)

    return policy


def fk_executor(episode, q_targets):
    return Execution(
        ee=planar_fk(np.asarray(q_targets).T), pen_contact=np.ones(len(q_targets), dtype=bool)
    )


def models(data, recogniser, policy):
    return SessionModels(recogniser, policy, TruthPredictor(data), tuple(data.classes))


def runtime():
    from modeswitch.runtime import RuntimeConfig
    from modeswitch.switching.rules import SwitchRules

    return RuntimeConfig(
        rules=SwitchRules(reference_length=110.0, error_detection=False),
        joint_velocity_limits=LIMITS,
        stall_budget_s=float("inf"),
    )


def test_perfect_network_and_operator_complete(data, recogniser):
    report = run_sessions(
        data,
        range(6),
        models(data, recogniser, switch_at(0.5)),
        fk_executor,
        network=channel_config(0.0),
        skill=PERFECT,
        runtime=runtime(),
        progress=False,
    )
    for system in ("conventional", "proposed"):
        assert report.summary["systems"][system]["success_rate"] == 1.0
    conv, prop = report.summary["systems"]["conventional"], report.summary["systems"]["proposed"]
    assert conv["comm_load"] == 1.0
    assert prop["comm_load"] < 0.7
    assert prop["switches_per_episode"] == 1.0
    assert report.summary["load_reduction"] == pytest.approx(1 - prop["comm_load"])
    json.dumps(report.summary)  # JSON-ready


def test_total_loss_fails_conventional_and_proposed_never_leaves_the_operator(data, recogniser):
    report = run_sessions(
        data,
        range(6),
        models(data, recogniser, switch_at(0.5)),
        fk_executor,
        network=channel_config(1.0),
        skill=PERFECT,
        runtime=runtime(),
        progress=False,
    )
    conv = report.summary["systems"]["conventional"]
    prop = report.summary["systems"]["proposed"]
    assert conv["success_rate"] == 0.0
    assert conv["packets_delivered"] == 0
    assert prop["lost_switch_commands"] == 6  # every switch command lost: the robot never moved
    for run in report.runs.values():
        for result in run.results:
            assert np.all(np.isfinite(result.q_targets))
            assert np.allclose(result.q_targets, result.q_targets[0])  # held its start posture


def test_measured_load_equals_packets_sent_and_channel_counts(data, recogniser):
    report = run_sessions(
        data,
        range(6),
        models(data, recogniser, switch_at(0.4)),
        fk_executor,
        network=channel_config(0.2, burst=3.0),
        skill=PERFECT,
        runtime=runtime(),
        seed=3,
        progress=False,
    )
    for name, run in report.runs.items():
        row = report.summary["systems"][name]
        sent = sum(int(r.sent.sum()) for r in run.results)
        slots = sum(r.slots for r in run.results)
        assert row["packets_sent"] == sent
        assert row["comm_load"] == sent / slots
        assert row["bits_per_slot"] == pytest.approx(256 * sent / slots)
        # Sent in every teleoperated slot, and in autonomy only the switch command's repeats:
        # the first RuntimeConfig.switch_repeats autonomous slots after each switch.
        for r in run.results:
            repeats = np.zeros(r.slots, dtype=bool)
            for e in r.events:
                if e.kind == "switch":
                    repeats[e.slot + 1 : e.slot + 3] = True
            assert np.array_equal(r.sent, (r.mode == 0) | (repeats & (r.mode == 1)))


def lossy_setup():
    """A lossy network and slipping operators, seeded: the sessions' options."""
    return dict(
        network=channel_config(0.3),
        skill=OperatorSkill(rho=0.5),
        runtime=runtime(),
        seed=7,
        progress=False,
    )


def test_same_network_draws_for_both_systems_and_deterministic(data, recogniser):
    kwargs = lossy_setup()
    first = run_sessions(
        data, range(6), models(data, recogniser, switch_at(0.5)), fk_executor, **kwargs
    )
    again = run_sessions(
        data, range(6), models(data, recogniser, switch_at(0.5)), fk_executor, **kwargs
    )
    assert first.summary == again.summary
    conv, prop = first.runs["conventional"].results, first.runs["proposed"].results
    for c, p in zip(conv, prop, strict=True):
        both = c.sent & p.sent
        assert np.array_equal(c.delivered[both], p.delivered[both])  # same fate, same slot


def test_the_proposed_system_alone_equals_its_run_beside_the_conventional(data, recogniser):
    kwargs = lossy_setup()
    both = run_sessions(
        data, range(6), models(data, recogniser, switch_at(0.5)), fk_executor, **kwargs
    )
    alone = run_sessions(
        data,
        range(6),
        models(data, recogniser, switch_at(0.5)),
        fk_executor,
        systems=("proposed",),
        **kwargs,
    )
    assert set(alone.runs) == set(alone.summary["systems"]) == {"proposed"}
    assert "cell" not in alone.summary and "load_reduction" not in alone.summary
    assert alone.summary["systems"]["proposed"] == both.summary["systems"]["proposed"]
    with pytest.raises(SessionError, match="systems must be some of"):
        run_sessions(
            data,
            range(6),
            models(data, recogniser, switch_at(0.5)),
            fk_executor,
            systems=("teleoperation",),
            **kwargs,
        )


def test_operator_error_reaching_the_robot_fails_the_task(data, recogniser):
    report = run_sessions(
        data,
        range(6),
        models(data, recogniser, switch_at(10.0)),
        fk_executor,
        network=channel_config(0.0),
        skill=OperatorSkill(rho=0.0),
        runtime=runtime(),
        progress=False,
    )
    run = report.runs["conventional"]
    assert run.operator_error_reached.all()
    assert report.summary["systems"]["conventional"]["success_rate"] == 0.0


def test_sweep_and_timeline_png(data, recogniser, tmp_path):
    m = models(data, recogniser, switch_at(0.5))
    sweep = success_vs_loss(
        data,
        range(3),
        m,
        fk_executor,
        losses=(0.0, 1.0),
        rho=1.0,
        png=tmp_path / "loss.png",
        progress=False,
        runtime=runtime(),
    )
    assert sweep["conventional"]["success"] == [1.0, 0.0]
    assert sweep["conventional"]["analytic_p_o"] == pytest.approx([1.0, 0.0])
    assert all(
        lo <= s <= hi
        for s, lo, hi in zip(
            sweep["proposed"]["success"],
            sweep["proposed"]["ci95_low"],
            sweep["proposed"]["ci95_high"],
            strict=True,
        )
    )
    assert (tmp_path / "loss.png").stat().st_size > 1000
    report = run_sessions(
        data,
        range(2),
        m,
        fk_executor,
        network=channel_config(0.1),
        skill=PERFECT,
        runtime=runtime(),
        progress=False,
    )
    plot_timeline(report, tmp_path / "timeline.png", episode=1)
    assert (tmp_path / "timeline.png").read_bytes()[:4] == b"\x89PNG"


def test_bad_session_inputs_are_clear_errors(data, recogniser):
    m = models(data, recogniser, switch_at(0.5))
    with pytest.raises(SessionError, match="empty"):
        run_sessions(data, [], m, fk_executor, progress=False)
    with pytest.raises(SessionError, match=r"0\.\.17"):
        run_sessions(data, [99], m, fk_executor, progress=False)
    with pytest.raises(SessionError, match=r"q1\.\.q7"):
        PandaSessionExecutor(("q1", "q2"))


@pytest.fixture(scope="module")
def model_files(data, recogniser, tmp_path_factory):
    from modeswitch.switching import EnvConfig
    from modeswitch.switching.dqn import DQNConfig, DQNPolicy, QNetwork, save_agent
    from modeswitch.trajectory import TrajectoryPredictor, save_predictor

    folder = tmp_path_factory.mktemp("models")
    data.save(folder / "data.npz")
    recogniser.save(folder / "intent.safetensors")
    predictor = TrajectoryPredictor(
        hidden=8, max_epochs=2, prefix_points=12, recent_slots=4, output_points=8
    ).fit(data, progress=False)
    save_predictor(predictor, folder / "trajectory")
    torch.manual_seed(0)
    policy = DQNPolicy(QNetwork(len(data.classes) + 2, (8,)))
    save_agent(
        folder / "agent",
        policy,
        DQNConfig(hidden_sizes=(8,)),
        EnvConfig(reference_length=110.0),
        {"split": {"test_fraction": 0.2, "seed": 0}, "classes": list(data.classes)},
    )
    return folder


def _cli(folder, *extra):
    from modeswitch.cli import main

    return main(
        [
            "session",
            "run",
            "--data",
            str(folder / "data.npz"),
            "--intent",
            str(folder / "intent.safetensors"),
            "--trajectory",
            str(folder / "trajectory"),
            "--agent",
            str(folder / "agent"),
            "--quiet",
            *extra,
        ]
    )


def test_cli_session_run_json_reports_both_systems(model_files, capsys):
    (model_files / "idx.txt").write_text("2, 7\n")
    code = _cli(
        model_files,
        "--episodes-from",
        str(model_files / "idx.txt"),
        "--loss",
        "0.1",
        "--burst",
        "2",
        "--rho",
        "0.9",
        "--json",
        "--timeline",
        str(model_files / "t.png"),
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["indices"] == [2, 7]
    assert report["network"]["loss_model"] == "GilbertElliottLoss"
    for system in ("conventional", "proposed"):
        row = report["systems"][system]
        assert row["success_rate"] == row["successes"] / len(report["indices"])
        assert row["comm_load"] == row["packets_sent"] / row["slots"]
    assert report["systems"]["conventional"]["comm_load"] == 1.0
    assert "switching" in report["cell"]
    cell, systems = report["cell"], report["systems"]
    # the cell counts operators whose tasks succeed: sustained operators x measured success
    assert cell["successful_operators"]["switching"] == pytest.approx(
        cell["switching"]["max_operators"] * systems["proposed"]["success_rate"]
    )
    assert cell["successful_operators"]["conventional"] == pytest.approx(
        cell["conventional"]["max_operators"] * systems["conventional"]["success_rate"]
    )
    assert (model_files / "t.png").is_file()


def test_cli_bad_inputs_are_clear_errors(model_files, capsys):
    with pytest.raises(SystemExit) as stop:
        _cli(model_files, "--loss", "1.5")
    assert stop.value.code == 2
    assert "must be a probability in [0, 1]" in capsys.readouterr().err
    (model_files / "bad.txt").write_text("[999]")
    assert _cli(model_files, "--episodes-from", str(model_files / "bad.txt")) == 2
    assert "outside the data set's 0..17" in capsys.readouterr().err
    assert _cli(model_files, "--policy", "threshold") == 2  # this agent.json has no rule
    assert "field 'threshold'" in capsys.readouterr().err


def test_cli_threshold_policy_switches_where_its_rule_says(model_files, capsys):
    meta_path = model_files / "agent" / "agent.json"
    meta = json.loads(meta_path.read_text())
    (model_files / "idx2.txt").write_text("3")
    try:
        meta_path.write_text(json.dumps({**meta, "threshold": {"tau": 0.0, "min_time": 0.5}}))
        assert (
            _cli(
                model_files,
                "--episodes-from",
                str(model_files / "idx2.txt"),
                "--policy",
                "threshold",
                "--json",
            )
            == 0
        )
    finally:
        meta_path.write_text(json.dumps(meta))
    report = json.loads(capsys.readouterr().out)
    proposed = report["systems"]["proposed"]
    assert report["inputs"]["policy"] == "threshold"
    # tau 0 switches at the first slot with T >= 0.5, so about half the slots go unsent
    assert proposed["switches_per_episode"] >= 1 and proposed["comm_load"] < 0.7


@pytest.mark.parametrize(
    ("content", "message"),
    [
        (b"[1.9, 2.2]", "found 1.9"),
        (b"[true]", "found True"),
        (b"\xff\xfe1, 2", "not a UTF-8 text file"),
        (b"1, two", "found 'two'"),
        (b"[1, 1, 1, 2]", r"episodes \[1\] are listed more than once"),
    ],
)
def test_episode_index_files_hold_integers_only(tmp_path, content, message):
    from modeswitch.cli.session import read_indices
    from modeswitch.errors import ModeswitchError

    path = tmp_path / "idx.txt"
    path.write_bytes(content)
    with pytest.raises(ModeswitchError, match=message):
        read_indices(path)
    path.write_bytes(b'\xef\xbb\xbf[3, "4"]')  # a spreadsheet's byte-order mark, a quoted index
    assert read_indices(path) == [3, 4]


def test_a_timeline_episode_outside_the_run_is_refused_before_the_sessions(
    model_files, capsys, monkeypatch
):
    import modeswitch.runtime.session as session

    monkeypatch.setattr(session, "run_sessions", lambda *a, **k: pytest.fail("sessions ran"))
    (model_files / "idx3.txt").write_text("2 7")
    assert (
        _cli(
            model_files,
            "--episodes-from",
            str(model_files / "idx3.txt"),
            "--timeline",
            str(model_files / "late.png"),
            "--timeline-episode",
            "2",
        )
        == 2
    )
    assert "not among the 2 episodes" in capsys.readouterr().err
