"""``modeswitch trajectory`` train / eval / plot end to end on a tiny synthetic data set."""

from __future__ import annotations

import json

import pytest

from modeswitch.cli import main
from modeswitch.trajectory.synthetic import synthetic_dataset

QUICK = ["--max-epochs", "2", "--patience", "2", "--threads", "1", "--quiet"]


@pytest.fixture(scope="module")
def data_path(tmp_path_factory):
    path = tmp_path_factory.mktemp("data") / "synthetic.npz"
    synthetic_dataset(n_per_class=6, seed=2).save(path)
    return path


def test_train_eval_plot(data_path, tmp_path, capsys):
    model = tmp_path / "cnn"
    assert (
        main(
            [
                "trajectory",
                "train",
                "--data",
                str(data_path),
                "--model",
                "cnn",
                "--out",
                str(model),
                *QUICK,
            ]
        )
        == 0
    )
    assert (model / "model.json").is_file()
    # the file counts epochs from 0, the message from 1
    best = json.loads((model / "model.json").read_text())["training"]["best_epoch"]
    assert f"(best {best + 1}, " in capsys.readouterr().out
    curve = tmp_path / "eps_t.json"
    assert (
        main(
            [
                "trajectory",
                "eval",
                "--data",
                str(data_path),
                "--model",
                "cnn",
                "--folds",
                "2",
                "--baselines",
                "--json",
                "--curve-out",
                str(curve),
                *QUICK,
            ]
        )
        == 0
    )
    results = json.loads(capsys.readouterr().out)
    assert set(results["methods"]) == {"cnn", "constant_velocity", "class_template", "promp"}
    assert len(results["methods"]["cnn"]["test_rrmse_pct"]) == 5
    saved = json.loads(curve.read_text())
    assert saved["name"] == "eps_t" and saved["mapping"] == "rrmse"
    assert len(saved["error_mean"]) == len(saved["observation_pct"]) == 10
    assert main(["trajectory", "eval", "--data", str(data_path), "--model", str(model)]) == 0
    assert "testing RRMSE" in capsys.readouterr().out
    png = tmp_path / "pred.png"
    assert (
        main(
            [
                "trajectory",
                "plot",
                "--data",
                str(data_path),
                "--model",
                str(model),
                "--out",
                str(png),
                "--episodes",
                "2",
            ]
        )
        == 0
    )
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_bad_model_folder_is_a_clear_error(data_path, tmp_path, capsys):
    (tmp_path / "broken").mkdir()
    (tmp_path / "broken" / "model.json").write_text("{oops")
    assert (
        main(
            [
                "trajectory",
                "plot",
                "--data",
                str(data_path),
                "--model",
                str(tmp_path / "broken"),
                "--out",
                str(tmp_path / "x.png"),
            ]
        )
        == 2
    )
    assert "not valid JSON" in capsys.readouterr().err
    assert not (tmp_path / "x.png").exists()


@pytest.mark.parametrize("channels", ["", "q1,,q2", " "])
def test_an_empty_channel_list_is_refused(data_path, tmp_path, capsys, channels):
    argv = ["trajectory", "train", "--data", str(data_path), "--model", "lstm"]
    out = tmp_path / "m"
    assert main([*argv, "--out", str(out), "--channels", channels, *QUICK]) == 2
    assert "expected channel names separated by commas" in capsys.readouterr().err
    assert not out.exists()
