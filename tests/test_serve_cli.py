"""``modeswitch serve``: two processes on localhost, compared with the simulated session."""

from __future__ import annotations

import json
import socket

import pytest
import torch

from modeswitch.cli import main
from modeswitch.intent import FCNConfig, IntentConfig, IntentRecogniser, TrainingConfig
from modeswitch.trajectory.synthetic import synthetic_dataset


@pytest.fixture(scope="module")
def model_files(tmp_path_factory):
    from modeswitch.switching import EnvConfig
    from modeswitch.switching.dqn import DQNConfig, DQNPolicy, QNetwork, save_agent
    from modeswitch.trajectory import TrajectoryPredictor, save_predictor

    data = synthetic_dataset(n_per_class=6, n_classes=3, n_joints=7, seed=1)
    params = IntentConfig(
        network=FCNConfig(filters=8, kernel_sizes=(3, 3), dilations=(1, 1), dense_units=8),
        training=TrainingConfig(max_epochs=2),
    )
    folder = tmp_path_factory.mktemp("models")
    data.save(folder / "data.npz")
    IntentRecogniser(params).fit(data, seed=0).save(folder / "intent.safetensors")
    predictor = TrajectoryPredictor(
        hidden=8, max_epochs=2, prefix_points=12, recent_slots=4, output_points=8
    ).fit(data, progress=False)
    save_predictor(predictor, folder / "trajectory")
    torch.manual_seed(0)
    save_agent(
        folder / "agent",
        DQNPolicy(QNetwork(len(data.classes) + 2, (8,))),
        DQNConfig(hidden_sizes=(8,)),
        EnvConfig(reference_length=110.0),
        {"split": {"test_fraction": 0.2, "seed": 0}, "classes": list(data.classes)},
    )
    return folder


def _models(folder):
    return [
        "--data", str(folder / "data.npz"),
        "--intent", str(folder / "intent.safetensors"),
        "--agent", str(folder / "agent"),
    ]  # fmt: skip


@pytest.mark.slow
def test_serve_both_runs_a_held_out_episode_equal_to_the_simulated_session(model_files, capsys):
    code = main(
        ["serve", "both", *_models(model_files), "--trajectory", str(model_files / "trajectory"),
         "--loss", "0.1", "--burst", "2", "--latency", "1", "--lockstep", "--json"]
    )  # fmt: skip
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert report["held_out"] and report["transport"] == "udp"
    assert report["equal_to_simulation"]["equal"], report["equal_to_simulation"]
    load, sim = report["operator"]["load"], report["simulated"]
    assert load["packets_sent"] == sim["packets_sent"]
    assert load["command_datagrams"] == sim["packets_delivered"]  # the rest: injected losses
    assert load["command_datagram_bits"] == 8 * (22 + 4 * 21)  # q, v, a of 7 joints
    assert load["paper_bits_per_slot"] == pytest.approx(256 * sim["comm_load"])
    assert report["robot"]["ended"] == "done"
    assert set(report["robot"]["drops"]) == {
        "malformed",
        "version",
        "foreign",
        "duplicate",
        "stale",
    }


def test_bad_addresses_and_ports_are_one_line_errors(model_files, capsys):
    for robot, message in [
        ("localhost", "is not HOST:PORT"),
        ("127.0.0.1:70000", "outside 1..65535"),
        ("no.such.host.invalid:4000", "cannot resolve host"),
    ]:
        assert main(["serve", "operator", "--robot", robot, *_models(model_files)]) == 2
        err = capsys.readouterr().err
        assert message in err and err.count("\n") == 1
    taken = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    taken.bind(("127.0.0.1", 0))
    port = taken.getsockname()[1]
    assert main(["serve", "robot", "--port", str(port), "--sessions", "1"]) == 2
    err = capsys.readouterr().err
    assert f"cannot listen on 127.0.0.1:{port}" in err and err.count("\n") == 1
    taken.close()
    # nobody listens: a clear error after the connect timeout
    assert main(["serve", "operator", "--robot", f"127.0.0.1:{port}", *_models(model_files),
                 "--connect-timeout", "0.5"]) == 2  # fmt: skip
    assert "no robot answered at 127.0.0.1" in capsys.readouterr().err
