"""``modeswitch intent train / eval / plot`` end to end on a small data set file."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest

from modeswitch.cli import main
from modeswitch.data import Dataset, Episode, load_dataset

FAST = ["--filters", "8", "--batch-size", "8", "--epochs", "3", "--quiet"]


@pytest.fixture(scope="module")
def data_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    rng = np.random.default_rng(0)
    episodes = []
    for i in range(12):
        n = int(rng.integers(15, 25))
        k = rng.standard_normal((2, n)) + (i % 3)
        episodes.append(Episode(label="abc"[i % 3], k=k, t=0.02 * np.arange(n), slot_period_s=0.02))
    path = tmp_path_factory.mktemp("data") / "set.npz"
    Dataset(episodes, ("u", "w"), ("a", "b", "c")).save(path)
    return path


def test_train_then_eval_the_model(
    data_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    model = tmp_path / "m.safetensors"
    assert main(["intent", "train", "--data", str(data_file), "--out", str(model), *FAST]) == 0
    assert model.is_file()
    capsys.readouterr()
    assert main(["intent", "eval", "--data", str(data_file), "--model", str(model), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["mode"] == "model" and len(result["accuracy_mean"]) == 10
    assert all(0.0 <= a <= 1.0 for a in result["accuracy_mean"])
    # one model: its accuracy alone, no std column of zeros
    assert main(["intent", "eval", "--data", str(data_file), "--model", str(model)]) == 0
    table = capsys.readouterr().out.splitlines()
    assert table[1] == "observation %  accuracy" and len(table) == 12
    assert table[2].split() == ["10", f"{result['accuracy_mean'][0]:.4f}"]
    # the same recordings with their channels swapped: the error names both files and the order
    dataset = load_dataset(data_file)
    swapped = tmp_path / "swapped.npz"
    flipped = [dataclasses.replace(e, k=e.k[::-1]) for e in dataset.episodes]
    Dataset(flipped, ("w", "u"), dataset.classes).save(swapped)
    assert main(["intent", "eval", "--data", str(swapped), "--model", str(model)]) == 2
    err = capsys.readouterr().err
    assert f"model {model} on {swapped}: the data set's channels ['w', 'u']" in err
    assert "in another order" in err


def test_cross_validation_writes_results_curve_and_plot(
    data_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results, curve, png = tmp_path / "r.json", tmp_path / "eps_c.json", tmp_path / "acc.png"
    assert (
        main(
            [
                "intent",
                "eval",
                "--data",
                str(data_file),
                "--folds",
                "3",
                "--out",
                str(results),
                "--curve-out",
                str(curve),
                *FAST,
            ]
        )
        == 0
    )
    saved = json.loads(results.read_text())
    assert saved["mode"] == "cross-validation" and len(saved["accuracy_per_fold"]) == 3
    assert "observation %  accuracy mean  std (3 folds)" in capsys.readouterr().out
    eps_c = json.loads(curve.read_text())
    assert eps_c["name"] == "eps_c" and len(eps_c["error_std"]) == 10
    assert main(["intent", "plot", "--results", str(results), str(curve), "--out", str(png)]) == 0
    assert png.read_bytes()[:4] == b"\x89PNG"


def test_user_errors_exit_2_with_a_message(
    data_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a model")
    assert main(["intent", "eval", "--data", str(data_file), "--model", str(bad)]) == 2
    assert "bad.safetensors" in capsys.readouterr().err
    assert main(["intent", "eval", "--data", str(data_file), "--folds", "5", *FAST]) == 2
    assert "folds" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stopped:  # argparse's one-line error
        main(["intent", "train", "--data", str(data_file), "--out", str(bad), "--kernels", "3,x"])
    assert stopped.value.code == 2
    assert "--kernel-sizes/--kernels: expected an integer, got 'x'" in capsys.readouterr().err
    assert (
        main(
            [
                "intent",
                "plot",
                "--results",
                str(tmp_path / "none.json"),
                "--out",
                str(tmp_path / "p.png"),
            ]
        )
        == 2
    )


def test_one_fold_of_the_split_with_a_training_option(
    data_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    results = tmp_path / "fold1.json"
    assert (
        main(
            [
                "intent",
                "eval",
                "--data",
                str(data_file),
                "--folds",
                "3",
                "--fold",
                "1",
                "--min-prefix-fraction",
                "0.5",
                "--recent-window",
                "4",
                "--prefix-weight-power",
                "2",
                "--out",
                str(results),
                *FAST,
            ]
        )
        == 0
    )
    saved = json.loads(results.read_text())
    assert len(saved["accuracy_per_fold"]) == 1 and saved["folds_run"] == [1]
    assert saved["params"]["training"]["min_prefix_fraction"] == 0.5
    assert saved["params"]["network"]["recent_window"] == 4
    assert saved["params"]["training"]["prefix_weight_power"] == 2.0
    assert "fold 1" in saved["source"]
    capsys.readouterr()
    assert (
        main(["intent", "eval", "--data", str(data_file), "--folds", "3", "--fold", "3", *FAST])
        == 2
    )
    assert "0..2" in capsys.readouterr().err
    argv = ["intent", "eval", "--data", str(data_file), "--min-prefix-fraction", "1.5", *FAST]
    assert main(argv) == 2  # the settings refuse it, naming the option
    err = capsys.readouterr().err
    assert "--min-prefix-fraction" in err and "min_prefix_fraction must be in [0, 1]" in err


def test_quiet_is_the_progress_switch_here_too_and_no_progress_still_works() -> None:
    from modeswitch.cli import build_parser

    parser = build_parser()
    base = ["intent", "train", "--data", "d.npz", "--out", "m.safetensors"]
    assert parser.parse_args([*base, "--quiet"]).quiet is True
    assert parser.parse_args([*base, "--no-progress"]).quiet is True
    assert parser.parse_args(base).quiet is False
