"""The dataset command group end to end on a small build."""

import json

import numpy as np

from modeswitch.cli import main
from modeswitch.data import load_dataset


def test_build_inspect_and_plot(tmp_path, capsys):
    out = tmp_path / "letters.npz"
    assert (
        main(
            [
                "dataset",
                "build",
                "--samples",
                "4",
                "--seed",
                "5",
                "--workers",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert main(["dataset", "inspect", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["episodes"] == 4
    assert summary["classes"] == {"a": 1, "b": 1, "c": 1, "d": 1}
    assert len(summary["channels"]) == 27 and summary["channels"][-1] == "tqz"
    assert summary["slot_period_s"] == 0.01
    assert 150 < summary["length"]["mean"] < 700
    assert 1.0 < summary["force_n"]["median"] < 8.0
    assert main(["dataset", "plot", str(out), "--out", str(tmp_path / "plots")]) == 0
    for name in ("letters.png", "channels.png"):
        assert (tmp_path / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    dataset = load_dataset(out)
    assert dataset.metadata["task_set"] == "letters" and dataset.metadata["seed"] == 5
    assert all(np.isfinite(e.k).all() for e in dataset)


def test_lasa_builds_offline(tmp_path, capsys):
    out = tmp_path / "lasa.npz"
    assert (
        main(
            [
                "dataset",
                "build",
                "--task-set",
                "lasa",
                "--shapes",
                "Sshape",
                "--samples",
                "2",
                "--workers",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    dataset = load_dataset(out)
    assert dataset.classes == ("Sshape",) and len(dataset) == 2
    assert dataset.metadata["task_set"] == "lasa"


def test_unknown_lasa_shape_is_a_clear_error(tmp_path, capsys):
    code = main(
        [
            "dataset",
            "build",
            "--task-set",
            "lasa",
            "--shapes",
            "Nope",
            "--out",
            str(tmp_path / "x.npz"),
        ]
    )
    assert code == 2
    assert "unknown LASA shape" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()
