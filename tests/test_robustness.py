"""Hostile inputs to the command line and the file writers (docs/robustness.md): each case is a
one-line error before any work, or a clean result; never a traceback, never a partial file."""

import json
import math
import os
import stat

import numpy as np
import pytest

from modeswitch import atomic
from modeswitch.cli import main
from modeswitch.data import FORMAT_VERSION, load_dataset
from modeswitch.data.importer import ImportConfig
from modeswitch.errors import DataError
from test_data_format import _rewrite, make_dataset
from test_importer import good_rows, write_csv


@pytest.fixture()
def recordings(tmp_path):
    root = tmp_path / "rec"
    write_csv(root / "wave" / "one.csv", ["time", "x", "y"], good_rows(6))
    write_csv(root / "circle" / "two.csv", ["time", "x", "y"], good_rows(7, 2.0))
    return root


def _argparse_error(argv, capsys) -> str:
    with pytest.raises(SystemExit) as stop:
        main(argv)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err


# --- 6: outputs are checked before the work starts -------------------------------------------


@pytest.mark.parametrize(
    "argv",
    [
        ["dataset", "import", "rec", "--out"],
        ["dataset", "build", "--out"],
        ["intent", "train", "--data", "d.npz", "--out"],
        ["intent", "plot", "r.json", "--out"],
        ["trajectory", "plot", "--data", "d.npz", "--model", "m", "--out"],
        ["agent", "synth-beliefs", "--out"],
        ["session", "run", "--intent", "i", "--trajectory", "t", "--agent", "a", "--timeline"],
    ],
    ids=lambda argv: " ".join(argv[:2]),
)
def test_an_existing_folder_where_a_file_is_expected_is_refused(argv, tmp_path, capsys):
    err = _argparse_error([*argv, str(tmp_path)], capsys)
    assert "is a folder; expected a file name" in err


@pytest.mark.parametrize(
    ("argv", "name", "expected"),
    [
        (["dataset", "build", "--out"], "d.txt", "'.npz'"),
        (["dataset", "import", "rec", "--out"], "d.npy", "'.npz'"),
        (["intent", "train", "--data", "d.npz", "--out"], "m.pt", "'.safetensors'"),
        (["intent", "eval", "--data", "d.npz", "--out"], "r.txt", "'.json'"),
        (["intent", "eval", "--data", "d.npz", "--curve-out"], "c", "'.json'"),
        (["intent", "plot", "r.json", "--out"], "f.pdf", "'.png'"),
        (["trajectory", "eval", "--data", "d.npz", "--out"], "r.yaml", "'.json'"),
        (["trajectory", "plot", "--data", "d.npz", "--model", "m", "--out"], "f.jpg", "'.png'"),
        (["agent", "synth-beliefs", "--out"], "b.json", "'.npz'"),
        (
            ["session", "run", "--intent", "i", "--trajectory", "t", "--agent", "a", "--timeline"],
            "t.svg",
            "'.png'",
        ),
    ],
    ids=lambda value: " ".join(value[:2]) if isinstance(value, list) else value,
)
def test_an_output_named_for_another_format_is_refused(argv, name, expected, tmp_path, capsys):
    """Each output has one format: a name that says another (m.pt for safetensors, f.pdf
    for a PNG) is refused before any work, and nothing is written."""
    err = _argparse_error([*argv, str(tmp_path / name)], capsys)
    assert f"expected a file name ending in {expected}" in err
    assert not (tmp_path / name).exists()


def test_an_output_suffix_is_matched_whatever_its_case_and_needs_a_name(tmp_path):
    import argparse

    from modeswitch.cli import arguments

    assert arguments.output_file_of(".png")(str(tmp_path / "F.PNG")).name == "F.PNG"
    with pytest.raises(argparse.ArgumentTypeError, match=r"ending in '\.npz'"):
        arguments.output_file_of(".npz")(str(tmp_path / ".npz"))  # a hidden file, no name


def test_an_output_below_a_regular_file_is_refused(recordings, tmp_path, capsys):
    blocker = tmp_path / "notes.txt"
    blocker.write_text("mine")
    err = _argparse_error(
        ["dataset", "import", str(recordings), "--out", str(blocker / "sub" / "d.npz")], capsys
    )
    assert "is a file, not a folder" in err
    assert blocker.read_text() == "mine"


def test_an_unwritable_output_folder_is_refused_before_the_work(
    recordings, tmp_path, capsys, monkeypatch
):
    folder = tmp_path / "locked"
    folder.mkdir()
    monkeypatch.setattr(os, "access", lambda path, mode: os.fspath(path) != os.fspath(folder))
    err = _argparse_error(
        ["dataset", "import", str(recordings), "--out", str(folder / "new" / "d.npz")], capsys
    )
    assert "is not writable" in err
    assert list(folder.iterdir()) == []


def test_a_folder_output_that_is_a_file_is_refused(tmp_path, capsys):
    target = tmp_path / "model"
    target.write_text("x")
    err = _argparse_error(["trajectory", "train", "--data", "d.npz", "--out", str(target)], capsys)
    assert "is a file; expected a folder" in err


def test_the_default_reproduce_folder_is_checked_too(tmp_path, capsys, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "runs").write_text("a file where the runs folder goes")
    assert main(["reproduce", "--profile", "tiny"]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err


def test_a_failed_write_is_a_one_line_error_and_leaves_no_file(
    recordings, tmp_path, capsys, monkeypatch
):
    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device", str(tmp_path / "d.npz"))

    monkeypatch.setattr(atomic.np, "savez_compressed", full_disk)
    assert main(["dataset", "import", str(recordings), "--out", str(tmp_path / "d.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "No space left on device" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["rec"]


# --- 7: crafted NPZ fields --------------------------------------------------------------------


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("format_version", np.array("two"), "expected integers"),
        ("format_version", np.array([FORMAT_VERSION]), "expected a single value"),
        ("metadata_json", np.array("[1]"), "expected a JSON object"),
        ("metadata_json", np.array(3), "expected text"),
        ("k", np.full((2, 19), "x"), "expected numbers"),
        ("labels", np.array([0.5, 1.0, 0.0]), "expected integers"),
        ("lengths", np.array(["5", "8", "6"]), "expected integers"),
        ("classes", np.array([[b"a"], [b"b"]]), "expected text"),
    ],
)
def test_crafted_npz_fields_name_the_field(tmp_path, field, value, message):
    path = tmp_path / "d.npz"
    make_dataset().save(path)
    _rewrite(path, **{field: value})
    with pytest.raises(DataError, match=f"field '{field}'.*{message}"):
        load_dataset(path)


def test_duplicate_class_names_are_refused(tmp_path, recordings, capsys):
    with pytest.raises(DataError, match="class names must be unique"):
        ImportConfig(classes=("a", "a", "b"))
    assert (
        main(
            [
                "dataset",
                "import",
                str(recordings),
                "--classes",
                "wave,wave,circle",
                "--out",
                str(tmp_path / "d.npz"),
            ]
        )
        == 2
    )
    assert "unique" in capsys.readouterr().err and not (tmp_path / "d.npz").exists()
    path = tmp_path / "dup.npz"
    make_dataset().save(path)
    _rewrite(path, classes=np.array(["a", "a"]))
    with pytest.raises(DataError, match="field 'classes'"):
        load_dataset(path)


# --- 9: JSON, permissions, durability, run length ---------------------------------------------


def test_json_files_hold_null_where_a_value_is_nan(tmp_path):
    target = tmp_path / "r.json"
    atomic.write_json(target, {"a": math.nan, "b": [1.0, np.float64(np.inf)], "c": (2,)})
    text = target.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text) == {"a": None, "b": [1.0, None], "c": [2]}


def test_model_folders_get_the_usual_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        folder = atomic.temporary_folder_beside(tmp_path / "model")
    finally:
        os.umask(old)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o755


def test_every_atomic_write_is_synced_before_the_rename(tmp_path, monkeypatch):
    synced = []
    real_fsync = os.fsync
    monkeypatch.setattr(os, "fsync", lambda fd: synced.append(fd) or real_fsync(fd))
    atomic.save_npz(tmp_path / "a.npz", x=np.arange(3))
    atomic.write_bytes(tmp_path / "b.bin", b"123")
    atomic.write_json(tmp_path / "c.json", {})
    assert len(synced) == 6  # the file and its folder, for each of the three


def test_an_absurd_number_of_training_steps_is_refused(tmp_path, capsys):
    for steps in ("1e15", "1000000000000000"):
        err = _argparse_error(
            [
                "agent",
                "train",
                "--beliefs",
                "b.npz",
                "--out",
                str(tmp_path / "a"),
                "--steps",
                steps,
            ],
            capsys,
        )
        assert "--steps" in err


# --- the hostile pass of session 6 ------------------------------------------------------------


def test_a_multi_line_message_from_a_library_is_printed_on_one_line(tmp_path, capsys, monkeypatch):
    import modeswitch.data.format as data_format
    from modeswitch.errors import ModelFileError

    def fail(path):
        raise ModelFileError("m.safetensors: size mismatch for head.weight:\n\tcopying a param")

    monkeypatch.setattr(data_format, "load_dataset", fail)
    assert main(["dataset", "inspect", str(tmp_path / "d.npz")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "head.weight: copying a param" in err


def test_a_missing_channel_is_named():
    with pytest.raises(DataError, match=r"needs the channels \['q9'\]"):
        make_dataset().channel_rows(["c0", "q9"], "the trajectory predictor")
    assert make_dataset().channel_rows(["c1", "c0"]) == [1, 0]


def test_a_trajectory_model_must_fit_the_data_set():
    from types import SimpleNamespace

    from modeswitch.errors import ModelFileError
    from modeswitch.trajectory.io import check_fits

    model = SimpleNamespace(input_channels_=("c0", "c1"), classes_=("a",))
    with pytest.raises(ModelFileError, match="the model reads the channels"):
        check_fits(
            SimpleNamespace(input_channels_=("q1",), classes_=("a", "b")),
            make_dataset(),
            "m",
            "d.npz",
        )
    with pytest.raises(ModelFileError, match=r"also has \['b'\]"):
        check_fits(model, make_dataset(), "m", "d.npz")


@pytest.mark.parametrize(
    ("testbed", "message"),
    [
        ("a string", "must be an object"),
        ({"slot_period_s": -0.01}, "testbed.slot_period_s"),
        ({"substeps": "5"}, "testbed.substeps"),
        ({"substeps": 2.5}, "testbed.substeps"),
        ({"paper_origin": [0.5]}, "three numbers"),
        ({"pen_mass_kg": float("nan")}, "testbed.pen_mass_kg"),
    ],
)
def test_crafted_testbed_metadata_is_a_clear_error(testbed, message):
    from modeswitch.errors import ModeswitchError
    from modeswitch.testbed.panda import TestbedConfig

    with pytest.raises(ModeswitchError, match=message):
        TestbedConfig.from_metadata(testbed, "d.npz")
    assert TestbedConfig.from_metadata({"paper_origin": [0.5, 0.0, 0.1], "unknown": 1}, "d.npz")


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"mean_length": float("nan")}, "'mean_length'"),
        ({"slot_period_s": 0}, "'slot_period_s'"),
        ({"channels": ["q9"]}, "not input channels"),
        ({"classes": "ab"}, "'classes' must be a list"),
    ],
)
def test_crafted_trajectory_manifests_are_clear_errors(tmp_path, change, message):
    from modeswitch.errors import ModelFileError
    from modeswitch.trajectory.io import FORMAT_NAME, MANIFEST, _read_manifest

    manifest = {
        "format": FORMAT_NAME,
        "format_version": 1,
        "config": {},
        "input_channels": ["q1", "q2"],
        "channels": ["q1"],
        "classes": ["a", "b"],
        "slot_period_s": 0.01,
        "mean_length": 200.0,
        "weights_sha256": "0",
    }
    (tmp_path / MANIFEST).write_text(json.dumps({**manifest, **change}))
    with pytest.raises(ModelFileError, match=message):
        _read_manifest(tmp_path)


def test_intent_windows_and_widths_are_bounded():
    from modeswitch.errors import ConfigError
    from modeswitch.intent import FCNConfig, IntentConfig

    with pytest.raises(ConfigError, match="recent_window"):
        IntentConfig(network=FCNConfig(recent_window=10**8))
    with pytest.raises(ConfigError, match="at most 4096"):
        IntentConfig(network=FCNConfig(filters=10**6))


@pytest.mark.parametrize(
    ("meta", "message"),
    [
        ({}, "field 'threshold'"),
        ({"threshold": {"tau": "0.9", "min_time": 0.2}}, r"'tau' must be a belief in \[0, 1\]"),
        ({"threshold": {"tau": 0.9, "min_time": None}}, "'min_time' a finite number >= 0"),
        ({"threshold": {"tau": -1, "min_time": 0.1}}, r"got \[-1, 0\.1\]"),
        ({"threshold": {"tau": 10**400, "min_time": 0.1}}, "'tau' must be a belief"),
    ],
)
def test_threshold_rules_in_agent_json_are_checked(meta, message):
    from modeswitch.errors import ModeswitchError
    from modeswitch.switching.baselines import ThresholdPolicy

    with pytest.raises(ModeswitchError, match=message):
        ThresholdPolicy.from_agent_meta(meta, "agent.json", 4)
    rule = ThresholdPolicy.from_agent_meta({"threshold": {"tau": 0.9, "min_time": 1}}, "a", 4)
    assert (rule.tau, rule.min_time) == (0.9, 1.0)


def test_a_training_log_with_text_is_a_clear_error(tmp_path):
    from modeswitch.cli.agent import _read_log
    from modeswitch.errors import ModeswitchError

    path = tmp_path / "training_log.json"
    row = {"step": 1, "P_o": "x", "load_reduction": 0.5, "epsilon": 0.1}
    path.write_text(json.dumps([row]))
    with pytest.raises(ModeswitchError, match=r"row 0 .*not numbers \['P_o'\]"):
        _read_log(path)
    path.write_text(json.dumps([{**row, "P_o": None}]))
    assert _read_log(path) == [{**row, "P_o": None}]
    # the curve plots these fields; an empty log plots nothing
    for log, match in (([{"step": 1}], r"missing \['P_o', 'load_reduction'"), ([], "non-empty")):
        path.write_text(json.dumps(log))
        with pytest.raises(ModeswitchError, match=match):
            _read_log(path)


def test_a_damaged_checkpoint_archive_is_a_clear_error(tmp_path):
    from safetensors.torch import save as save_safetensors

    from modeswitch.errors import ModelFileError
    from modeswitch.switching.dqn import load_checkpoint

    folder = tmp_path / "step-1"
    folder.mkdir()
    (tmp_path / "latest.json").write_text(json.dumps({"checkpoint": "step-1", "step": 1}))
    (folder / "state.json").write_text("{}")
    for name in ("networks", "optimizer"):
        (folder / f"{name}.safetensors").write_bytes(save_safetensors({}))
    (folder / "replay.npz").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(ModelFileError, match="cannot read the latest checkpoint"):
        load_checkpoint(tmp_path, None, None)


@pytest.mark.parametrize(
    "argv",
    [
        [
            "session",
            "run",
            "--intent",
            "i",
            "--trajectory",
            "t",
            "--agent",
            "a",
            "--jitter",
            "1000000000000",
        ],
        ["session", "run", "--intent", "i", "--trajectory", "t", "--agent", "a", "--latency", "-1"],
        ["agent", "train", "--beliefs", "b.npz", "--out", "a", "--num-envs", "100000"],
    ],
    ids=["jitter", "latency", "num-envs"],
)
def test_slot_counts_and_environment_counts_are_bounded(argv, capsys):
    err = _argparse_error(argv, capsys)
    assert "must be an integer in" in err


@pytest.mark.parametrize(
    "argv",
    [
        ["intent", "train", "--data", "d.npz", "--out", "m.safetensors", "--learning-rate", "inf"],
        ["agent", "train", "--beliefs", "b.npz", "--out", "a", "--slot-reward", "nan"],
        ["agent", "train", "--beliefs", "b.npz", "--out", "a", "--psi", "1.5"],
        ["session", "run", "--intent", "i", "--trajectory", "t", "--agent", "a", "--rho", "-1"],
        ["agent", "synth-beliefs", "--out", "b.npz/"],
    ],
    ids=["learning-rate", "slot-reward", "psi", "rho", "trailing-slash"],
)
def test_odd_numbers_and_folder_names_are_refused_by_the_parser(argv, capsys):
    _argparse_error(argv, capsys)


def test_an_accuracy_file_with_text_is_a_clear_error(tmp_path):
    from modeswitch.errors import ModeswitchError
    from modeswitch.intent.plots import read_accuracy_json

    path = tmp_path / "acc.json"
    path.write_text(json.dumps({"observation_pct": [10, 20], "accuracy_mean": ["a", 0.5]}))
    with pytest.raises(ModeswitchError, match=r"'accuracy_mean' must be a non-empty list of numb"):
        read_accuracy_json(path)
    # out of range, beyond float, empty, nested past the parser's depth
    for text, field in (
        ('{"observation_pct": [10, 20], "accuracy_mean": [57.0, 0.5]}', "accuracy_mean"),
        ('{"observation_pct": [10, -500], "accuracy_mean": [0.4, 0.5]}', "observation_pct"),
        ('{"observation_pct": [10, 20], "accuracy_mean": [1%s, 0.5]}' % ("0" * 400), "accuracy"),
        ('{"observation_pct": [], "accuracy_mean": []}', "accuracy_mean"),
    ):
        path.write_text(text)
        with pytest.raises(ModeswitchError, match=f"'{field}.*in \\["):
            read_accuracy_json(path)
    path.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(ModeswitchError, match="not valid JSON"):
        read_accuracy_json(path)


# --- the hostile pass of session 6, second round ----------------------------------------------


def test_an_agent_of_a_newer_version_is_refused(tmp_path):
    from modeswitch.errors import ModelFileError
    from modeswitch.switching import EnvConfig
    from modeswitch.switching.dqn import DQNConfig, DQNPolicy, QNetwork, load_agent, save_agent

    save_agent(
        tmp_path,
        DQNPolicy(QNetwork(6, (4,))),
        DQNConfig(hidden_sizes=(4,)),
        EnvConfig(reference_length=100.0),
    )
    meta = json.loads((tmp_path / "agent.json").read_text())
    (tmp_path / "agent.json").write_text(json.dumps({**meta, "version": 99}))
    with pytest.raises(ModelFileError, match="field 'version' is 99"):
        load_agent(tmp_path)


def test_held_out_indices_in_agent_json_are_checked():
    from modeswitch.cli.agent import _episode_indices
    from modeswitch.errors import ModeswitchError
    from modeswitch.switching import synthetic

    table = synthetic.SyntheticBeliefs().table(6, seed=0)
    for bad in ([-1, 2], [1.5], [], "0", [6]):
        with pytest.raises(ModeswitchError, match=r"split\.test_episodes"):
            _episode_indices(bad, table, "agent")
    assert _episode_indices([0, 5], table, "agent").tolist() == [0, 5]


def test_non_finite_accuracies_and_float64_giants_are_refused(tmp_path):
    from modeswitch.errors import ModeswitchError
    from modeswitch.intent.plots import read_accuracy_json

    path = tmp_path / "eps_c.json"
    path.write_text('{"observation_pct": [10, 20], "error_mean": [NaN, 0.1]}')
    with pytest.raises(ModeswitchError, match=r"'error_mean' must be .* numbers in \[0, 1\]"):
        read_accuracy_json(path)
    data = tmp_path / "d.npz"
    make_dataset().save(data)
    with np.load(data) as npz:
        giant = npz["k"].astype(np.float64) * 1e300
    _rewrite(data, k=giant)
    with pytest.raises(DataError, match="beyond the float32 range"):
        load_dataset(data)


def test_networks_and_banks_too_large_for_memory_are_refused():
    from modeswitch.errors import ModeswitchError
    from modeswitch.intent import FCNConfig, IntentConfig
    from modeswitch.trajectory.task_space import TaskSpaceConfig

    with pytest.raises(ModeswitchError, match="parameters"):
        IntentConfig(network=FCNConfig(filters=4096, kernel_sizes=(4096, 4096, 4096)))
    with pytest.raises(ModeswitchError, match="match_points in"):
        TaskSpaceConfig(match_points=10**8)


@pytest.mark.parametrize(
    "argv",
    [
        ["dataset", "plot", "d.npz", "--out", "p", "--per-class", "100000"],
        [
            "session",
            "run",
            "--intent",
            "i",
            "--trajectory",
            "t",
            "--agent",
            "a",
            "--workers",
            "100000",
        ],
        ["agent", "synth-beliefs", "--out", "b.npz", "--episodes", "100000000"],
        ["reproduce", "--data", "."],
    ],
    ids=["per-class", "workers", "synthetic-episodes", "data-is-a-folder"],
)
def test_more_counts_are_bounded(argv, capsys):
    _argparse_error(argv, capsys)


def test_broken_links_long_names_and_virtual_folders_are_refused_before_the_work(tmp_path, capsys):
    (tmp_path / "dangling").symlink_to(tmp_path / "nowhere")
    err = _argparse_error(
        ["dataset", "build", "--out", str(tmp_path / "dangling" / "x.npz")], capsys
    )
    assert "broken symbolic link" in err
    err = _argparse_error(
        ["dataset", "build", "--out", str(tmp_path / ("x" * 250 + ".npz"))], capsys
    )
    assert "file name is longer" in err
    if os.path.isdir("/proc/self"):
        err = _argparse_error(["agent", "synth-beliefs", "--out", "/proc/version"], capsys)
        assert "cannot create a file in '/proc'" in err


def test_a_failed_temporary_file_names_the_target(tmp_path, monkeypatch):
    import tempfile

    def refuse(*args, **kwargs):
        raise OSError(36, "File name too long", str(tmp_path / ".x.npz.abc.tmp"))

    monkeypatch.setattr(tempfile, "mkstemp", refuse)
    with pytest.raises(OSError) as raised:
        atomic.write_json(tmp_path / "x.json", {})
    assert raised.value.filename == str(tmp_path / "x.json")


def test_trajectory_eval_writes_no_output_when_a_later_step_fails(tmp_path, monkeypatch, capsys):
    import modeswitch.cli.trajectory as cli_trajectory
    import modeswitch.data as data_package
    from modeswitch.errors import ModeswitchError

    def fail(args, dataset):
        raise ModeswitchError("no genuine letters of class 'b' to judge against")

    monkeypatch.setattr(data_package, "load_dataset", lambda path: make_dataset())
    monkeypatch.setattr(cli_trajectory, "_measure_model", lambda args, dataset: {"methods": {}})
    monkeypatch.setattr(cli_trajectory, "_executed_curve", fail)
    out, curve = tmp_path / "r.json", tmp_path / "c.json"
    code = main(
        [
            "trajectory",
            "eval",
            "--data",
            "d.npz",
            "--model",
            str(tmp_path),
            "--out",
            str(out),
            "--executed-curve-out",
            str(curve),
        ]
    )
    assert code == 2 and not out.exists() and not curve.exists()


def test_reproduce_refuses_own_data_it_cannot_cross_validate_before_writing(tmp_path, capsys):
    data = tmp_path / "one_class.npz"
    make_dataset(lengths=(8, 8, 8, 8)).save(data)
    _rewrite(data, labels=np.zeros(4, dtype=np.int64))  # every episode of class 'a'
    out = tmp_path / "run"
    assert main(["reproduce", "--profile", "tiny", "--data", str(data), "--out", str(out)]) == 2
    assert "needs two classes or more" in capsys.readouterr().err
    assert not out.exists()


@pytest.mark.parametrize(
    "values, message",
    [
        ({"buffer_size": 99_999_999_999}, r"buffer_size must be in \[1, 10000000\]"),
        ({"n_step": 100_000_000}, r"n_step must be in \[1, 10000\]"),
        ({"torch_threads": 100_000}, r"torch_threads must be in \[1, 512\]"),
        ({"hidden_sizes": (64, -1)}, r"hidden_sizes must be widths in \[1, 8192\], got \[64, -1\]"),
        ({"hidden_sizes": (0,)}, "hidden_sizes must be widths"),
        ({"max_grad_norm": -1.0}, "max_grad_norm must be > 0"),
        ({"learning_starts": -1}, "learning_starts must be >= 0"),
        ({"eval_interval": -1}, "eval_interval must be >= 0"),
        ({"buffer_size": "100000"}, "buffer_size = '100000', expected a whole number"),
        ({"double_dqn": 1}, "double_dqn = 1, expected true or false"),
    ],
)
def test_dqn_sizes_that_would_exhaust_the_machine_are_refused(values, message):
    from modeswitch.errors import ModeswitchError
    from modeswitch.switching.dqn_config import DQNConfig

    with pytest.raises(ModeswitchError, match=message):
        DQNConfig(**values)


def test_a_reward_scale_that_overflows_an_episode_is_refused():
    from modeswitch.errors import ModeswitchError
    from modeswitch.switching import EnvConfig

    with pytest.raises(ModeswitchError, match=r"slot_reward and miss_penalty must be in \[0, 1e"):
        EnvConfig(slot_reward=1e308)


def test_a_belief_table_with_repeated_class_names_is_refused():
    from modeswitch.errors import DataError
    from modeswitch.switching import EpisodeTable

    beliefs = [np.full((12, 2), 0.5), np.full((12, 2), 0.5)]
    with pytest.raises(DataError, match=r"class names repeat: \['a', 'a'\]"):
        EpisodeTable.from_trajectories(beliefs, [0, 1], ("a", "a"))


def test_the_feature_recogniser_trains_only_what_its_file_can_hold():
    from modeswitch.errors import ConfigError
    from modeswitch.intent import RocketConfig

    with pytest.raises(ConfigError, match=r"rocket_recent must be in \[1, 100000000\]"):
        RocketConfig(rocket_recent=2 * 10**8)
