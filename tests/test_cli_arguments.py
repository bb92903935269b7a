"""Odd command-line values are argparse's one-line errors (exit code 2), never tracebacks."""

from __future__ import annotations

import pytest

from modeswitch.cli import main


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["dataset", "build", "--seed", "-1", "--out", "x.npz"], "--seed: must be an integer >= 0"),
        (["intent", "train", "--seed", "-1", "--data", "x", "--out", "y"], "--seed"),
        (["agent", "train", "--seed", "-1", "--out", "a"], "--seed"),
        (["agent", "train", "--test-fraction", "0", "--out", "a"], "strictly between 0 and 1"),
        (
            [
                "session",
                "run",
                "--seed",
                "-1",
                "--data",
                "x",
                "--intent",
                "y",
                "--trajectory",
                "z",
                "--agent",
                "w",
            ],
            "--seed",
        ),
        (["reproduce", "--seed", "-1"], "--seed"),
        (
            [
                "trajectory",
                "plot",
                "--observation",
                "150",
                "--data",
                "x",
                "--model",
                "y",
                "--out",
                "z",
            ],
            "strictly between 0 and 100",
        ),
        (
            ["trajectory", "plot", "--episodes", "0", "--data", "x", "--model", "y", "--out", "z"],
            "integer >= 1",
        ),
        (
            [
                "trajectory",
                "plot",
                "--observation",
                "nan",
                "--data",
                "x",
                "--model",
                "y",
                "--out",
                "z",
            ],
            "finite number",
        ),
    ],
)
def test_odd_values_are_one_line_errors(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


def test_every_help_text_renders(capsys):
    for argv in (
        ["trajectory", "plot", "--help"],
        ["agent", "train", "--help"],
        ["session", "run", "--help"],
        ["reproduce", "--help"],
    ):
        with pytest.raises(SystemExit) as stop:
            main(argv)
        assert stop.value.code == 0
    assert "observed % of the task" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (
            ["trajectory", "eval", "--data", "{j}", "--model", "sub", "--out", "{j}"],
            "--out '{j}' is the file --data",
        ),
        # the same file under another name
        (
            ["intent", "eval", "--data", "{b}", "--model", "{j}", "--curve-out", "{j_other}"],
            "--curve-out '{j_other}' is the file --model",
        ),
        # two outputs, neither there yet, one named through a folder and '..'
        (
            ["intent", "eval", "--data", "{a}", "--out", "sub/../c.json", "--curve-out", "c.json"],
            "--out 'sub/../c.json' is the file --curve-out names (an output",
        ),
        # the input is a link to the file the output names: the write would replace its target
        (
            ["trajectory", "eval", "--data", "link_to_j.json", "--model", "sub", "--out", "{j}"],
            "is the file --data",
        ),
        (["dataset", "import", "{a}", "--out", "{a}"], "is the file SOURCE names"),
        # not paths: a class list that happens to name a file
        (["dataset", "import", "{a}", "--classes", "fcn.npz", "--out", "fcn.npz"], None),
        # an output that is a link to an input replaces the link, not the input
        (["dataset", "import", "{a}", "--out", "link_to_a.npz"], None),
        # a file inside a folder the command reads (here a model folder)
        (
            ["trajectory", "plot", "--data", "{b}", "--model", "sub", "--out", "sub/model.png"],
            None,
        ),
        (
            ["trajectory", "eval", "--data", "{b}", "--model", "sub", "--out", "sub/model.json"],
            "--out 'sub/model.json' is a file inside the folder --model names ('sub'",
        ),
    ],
)
def test_no_output_is_one_of_the_commands_inputs(argv, message, tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "sub").mkdir()
    (tmp_path / "sub" / "model.json").write_text("{}")
    a, b, j = tmp_path / "a.npz", tmp_path / "b.npz", tmp_path / "r.json"
    a.write_bytes(b"the user's file")
    b.write_bytes(b"another")
    j.write_bytes(b"the user's results")
    (tmp_path / "link_to_a.npz").symlink_to(a)
    (tmp_path / "link_to_j.json").symlink_to(j)
    (tmp_path / "fcn.npz").write_bytes(b"a file by that name")
    names = {"a": str(a), "b": str(b), "j": str(j), "j_other": "sub/../r.json"}
    code = main([part.format(**names) for part in argv])
    err = capsys.readouterr().err
    assert a.read_bytes() == b"the user's file"
    assert j.read_bytes() == b"the user's results"
    if message is None:  # refused for what the file holds, not for its name
        assert code == 2 and "is the file" not in err and "not a readable" in err, err
        return
    assert code == 2 and message.format(**names) in err
    assert not (tmp_path / "c.json").exists()
    assert (tmp_path / "sub" / "model.json").read_text() == "{}"


def test_a_picture_or_a_new_file_may_go_into_a_folder_the_command_reads(tmp_path) -> None:
    import argparse
    from pathlib import Path

    from modeswitch.cli.arguments import output_file, outputs_apart
    from modeswitch.errors import ModeswitchError

    model = tmp_path / "model"
    model.mkdir()
    for name in ("model.json", "old.png", "eval.json"):
        (model / name).write_text("held")
    for passes in ("old.png", "new.json", "eval.json"):  # results of an earlier run, a picture
        outputs_apart(argparse.Namespace(model=Path(model), out=output_file(str(model / passes))))
    with pytest.raises(ModeswitchError, match="inside the folder --model names"):
        outputs_apart(
            argparse.Namespace(model=Path(model), out=output_file(str(model / "model.json")))
        )


def test_an_output_folder_and_an_output_file_stay_apart(tmp_path, capsys) -> None:
    curves = tmp_path / "curves"
    argv = ["agent", "synth-beliefs", "--episodes", "20"]
    for out, folder in (
        (tmp_path / "c.npz", tmp_path / "c.npz"),  # the same name for both
        (tmp_path / "t.npz", tmp_path / "t.npz" / "sub"),  # the folder would go below the file
    ):
        assert main([*argv, "--out", str(out), "--curves", str(folder)]) == 2
        assert "expected another file name" in capsys.readouterr().err
        assert not out.exists() and not folder.exists()
    assert main([*argv, "--out", str(tmp_path / "b.npz"), "--curves", str(curves)]) == 0
    assert sorted(p.name for p in curves.iterdir()) == ["eps_c.json", "eps_t.json"]


def test_a_path_with_a_nul_byte_or_an_output_through_a_link_loop(tmp_path, capsys) -> None:
    from modeswitch.data import load_dataset
    from test_importer import good_rows, write_csv

    assert main(["dataset", "import", "a\0.npz", "--out", str(tmp_path / "o.npz")]) == 2
    assert "SOURCE 'a\\x00.npz' holds a NUL byte" in capsys.readouterr().err
    recordings = tmp_path / "recs"
    for label in ("a", "b"):
        for i in range(2):
            write_csv(recordings / label / f"{i}.csv", ["time", "x", "y"], good_rows(6, i))
    loop = tmp_path / "loop.npz"
    loop.symlink_to(tmp_path / "other.npz")
    (tmp_path / "other.npz").symlink_to(loop)
    # the write replaces the link, as for any output that is a link
    assert main(["dataset", "import", str(recordings), "--out", str(loop)]) == 0
    assert not loop.is_symlink() and load_dataset(loop).classes == ("a", "b")
