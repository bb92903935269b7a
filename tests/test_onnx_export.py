"""ONNX export: onnxruntime reproduces our recogniser and predictor; the CLI and the backend."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
pytest.importorskip("onnx")

from modeswitch.cli import main
from modeswitch.errors import ModelFileError
from modeswitch.intent import FCNConfig, IntentConfig, IntentRecogniser, TrainingConfig
from modeswitch.intent.onnx_export import OnnxIntentModel, export_intent
from modeswitch.intent.rocket_features import POOLINGS, RocketConfig
from modeswitch.onnx_support import write_exports
from modeswitch.trajectory import TrajectoryPredictor, prefix_cases, save_predictor
from modeswitch.trajectory.onnx_export import (
    NotANetworkError,
    OnnxTrajectoryPredictor,
    export_trajectory,
    on_onnxruntime,
)
from modeswitch.trajectory.synthetic import synthetic_dataset

torch.set_num_threads(1)
TRAIN, HELD_OUT = np.arange(0, 18, 2), np.arange(1, 18, 2)
TINY_PREDICTOR = {"hidden": 8, "max_epochs": 2, "prefix_points": 12, "recent_slots": 4}


@pytest.fixture(scope="module")
def data():
    return synthetic_dataset(n_per_class=6, n_classes=3, n_joints=7, seed=1)


@pytest.fixture(scope="module")
def recogniser(data):
    params = IntentConfig(
        method="fcn",  # the method ONNX export covers
        network=FCNConfig(
            filters=8, kernel_sizes=(4, 3), dilations=(1, 2), dense_units=8, recent_window=5
        ),
        training=TrainingConfig(max_epochs=2),
    )
    return IntentRecogniser(params).fit(data.subset(TRAIN), seed=0)


@pytest.fixture(scope="module")
def lstm(data):
    return TrajectoryPredictor(output_points=8, **TINY_PREDICTOR).fit(
        data.subset(TRAIN), progress=False
    )


@pytest.fixture(scope="module")
def exported(recogniser, lstm, tmp_path_factory):
    folder = tmp_path_factory.mktemp("export")
    write_exports(folder, [export_intent(recogniser), export_trajectory(lstm)])
    return folder


def _streams(recogniser, onnx_model, held_out):
    """Every slot of the held-out episodes through both streaming recognisers at once."""
    X, lengths = held_out.padded()
    ours, theirs = recogniser.stream(len(held_out)), onnx_model.stream(len(held_out))
    a = np.stack([ours.update(X[:, :, t]) for t in range(X.shape[2])], axis=1)
    b = np.stack([theirs.update(X[:, :, t]) for t in range(X.shape[2])], axis=1)
    return a, b, lengths


def test_onnx_step_equals_the_streaming_recogniser_and_the_batch_beliefs_on_every_slot(
    data, recogniser, exported
):
    held_out = data.subset(HELD_OUT)
    onnx_model = OnnxIntentModel.load(exported)
    assert onnx_model.classes_ == recogniser.classes_
    assert onnx_model.channels_ == recogniser.channels_
    ours, theirs, lengths = _streams(recogniser, onnx_model, held_out)
    batch = recogniser.belief_trajectories(held_out)
    for i, n in enumerate(lengths):
        assert np.abs(theirs[i, :n] - ours[i, :n]).max() < 1e-5
        assert np.abs(theirs[i, :n] - batch[i]).max() < 1e-5
    assert lengths.max() > 2 * 5  # well past the ring buffers and the recent window
    assert ours.std(axis=1).min() > 1e-4  # the beliefs move: the comparison means something


def test_the_default_architecture_exports_too(data):
    """128 filters, kernels 8-5-3, recent window 16 (random weights, as the benchmark)."""
    from modeswitch.intent.network import CausalFCN

    model = IntentRecogniser(IntentConfig(method="fcn"))
    torch.manual_seed(0)
    model.network_ = CausalFCN(model.params.architecture(data.n_channels, 3)).eval()
    model.classes_, model.channels_ = tuple(data.classes), tuple(data.channels)
    model.mean_ = np.zeros(data.n_channels, dtype=np.float32)
    model.std_ = np.ones(data.n_channels, dtype=np.float32)
    held_out = data.subset(HELD_OUT[:3])
    ours, theirs, lengths = _streams(model, OnnxIntentModel.from_recogniser(model), held_out)
    batch = model.belief_trajectories(held_out)
    for i, n in enumerate(lengths):
        assert np.abs(theirs[i, :n] - ours[i, :n]).max() < 1e-5
        assert np.abs(theirs[i, :n] - batch[i]).max() < 1e-5


FEATURES = RocketConfig(rocket_features=600)


@pytest.mark.filterwarnings("ignore:the validation split holds")
@pytest.mark.parametrize(
    "params",
    [
        IntentConfig(method="rocket", rocket=FEATURES),
        IntentConfig(
            method="rocket",
            rocket=RocketConfig(
                rocket_features=600, rocket_padding="edge", rocket_pooling=POOLINGS, rocket_gates=1
            ),
        ),
        IntentConfig(
            network=FCNConfig(filters=8, kernel_sizes=(4, 3), dilations=(1, 2), dense_units=8),
            training=TrainingConfig(max_epochs=2),
            rocket=FEATURES,
        ),  # the default method: the ensemble
    ],
    ids=["rocket", "rocket-edge-every-pooling", "ensemble"],
)
def test_the_feature_recogniser_and_the_ensemble_export_too(data, params, tmp_path):
    model = IntentRecogniser(params).fit(data.subset(TRAIN), seed=0)
    write_exports(tmp_path, [export_intent(model)])
    onnx_model = OnnxIntentModel.load(tmp_path)
    assert onnx_model.sidecar["method"] == params.method
    assert ("rocket" in onnx_model.sidecar) and (
        ("architecture" in onnx_model.sidecar) == (params.method == "ensemble")
    )
    held_out = data.subset(HELD_OUT)
    ours, theirs, lengths = _streams(model, onnx_model, held_out)
    batch = model.belief_trajectories(held_out)
    for i, n in enumerate(lengths):
        assert np.abs(theirs[i, :n] - ours[i, :n]).max() < 1e-6
        assert np.abs(theirs[i, :n] - batch[i]).max() < 1e-5
    assert ours.std(axis=1).min() > 1e-4
    # one session restarted: it starts over, the other goes on
    X, _ = held_out.padded()
    stream = onnx_model.stream(2)
    for t in range(12):
        stream.update(X[:2, :, t])
    stream.reset(1)
    assert stream.slots_seen.tolist() == [12, 0]
    outs = [stream.update(np.stack([X[0, :, 12 + t], X[1, :, t]])) for t in range(8)]
    np.testing.assert_allclose([o[1] for o in outs], batch[1][:8], atol=1e-5)
    np.testing.assert_allclose([o[0] for o in outs], batch[0][12:20], atol=1e-5)


def test_onnx_stream_reset_restarts_one_session_only(data, recogniser, exported):
    X, _ = data.subset(HELD_OUT[:2]).padded()
    stream = OnnxIntentModel.load(exported).stream(2)
    for t in range(12):
        stream.update(X[:, :, t])
    stream.reset(1)
    assert stream.slots_seen.tolist() == [12, 0]
    outs = [stream.update(np.stack([X[0, :, 12 + t], X[1, :, t]])) for t in range(8)]
    np.testing.assert_allclose(
        [o[1] for o in outs], recogniser.belief_trajectories(X[1:2], [8])[0], atol=1e-5
    )
    np.testing.assert_allclose(
        [o[0] for o in outs], recogniser.belief_trajectories(X[0:1], [20])[0][12:], atol=1e-5
    )


def test_sidecar_describes_the_graph_for_a_robot_computer(recogniser, exported):
    import onnxruntime as ort

    sidecar = json.loads((exported / "intent_step.json").read_text())
    assert sidecar["classes"] == list(recogniser.classes_)
    assert sidecar["normalisation"]["applied_in_graph"] is True
    session = ort.InferenceSession(str(exported / "intent_step.onnx"))
    assert [i.name for i in session.get_inputs()] == [i["name"] for i in sidecar["inputs"]]
    assert [o.name for o in session.get_outputs()] == [o["name"] for o in sidecar["outputs"]]
    # run it with nothing but the sidecar: zeros in, each '<name>_next' fed back as '<name>'
    dtypes = {"float32": np.float32, "float64": np.float64, "int64": np.int64}
    state = {
        s["input"]: np.zeros([5, *s["shape"][1:]], dtype=dtypes[s["dtype"]])
        for s in sidecar["state"]
    }
    slots = np.random.default_rng(0).standard_normal((3, 5, len(recogniser.channels_)))
    ours = recogniser.stream(5)
    for k in slots.astype(np.float32):
        beliefs, *nxt = session.run(None, {"k_t": k, **state})
        state = dict(zip(state, nxt, strict=True))
        np.testing.assert_allclose(beliefs, ours.update(k), atol=1e-5)
    assert state["count"].tolist() == [3] * 5


def test_onnx_lstm_predictor_reproduces_the_torch_one(data, lstm, exported):
    onnx_predictor = OnnxTrajectoryPredictor.load(exported)
    cases = prefix_cases(data, HELD_OUT, 0.5, lstm.channels_)
    for horizons in (cases.horizons, None):
        ours = lstm.predict_many(cases.prefixes, cases.labels, horizons)
        theirs = onnx_predictor.predict_many(cases.prefixes, cases.labels, horizons)
        for a, b in zip(ours, theirs, strict=True):
            assert a.shape == b.shape
            assert np.abs(a - b).max() < 1e-5


def test_cnn_predictor_runs_on_onnxruntime_and_task_space_is_not_a_network(data):
    from modeswitch.trajectory.task_space import TaskSpaceCompletion

    cnn = TrajectoryPredictor(arch="cnn", output_points=6, **TINY_PREDICTOR).fit(
        data.subset(TRAIN), progress=False
    )
    episode = data.episodes[HELD_OUT[0]]
    np.testing.assert_allclose(
        on_onnxruntime(cnn).predict(episode.k[:, :30], episode.label, 20),
        cnn.predict(episode.k[:, :30], episode.label, 20),
        atol=1e-5,
    )
    task_space = TaskSpaceCompletion()
    with pytest.raises(NotANetworkError, match="not a network"):
        export_trajectory(task_space)
    assert on_onnxruntime(task_space) is task_space


def test_a_tampered_graph_is_refused(exported, tmp_path):
    for name in ("intent_step.onnx", "intent_step.json"):
        (tmp_path / name).write_bytes((exported / name).read_bytes())
    (tmp_path / "intent_step.onnx").write_bytes(b"\0" * 64)
    with pytest.raises(ModelFileError, match="checksum"):
        OnnxIntentModel.load(tmp_path)
    with pytest.raises(ModelFileError, match="not an ONNX export folder"):
        OnnxIntentModel.load(tmp_path / "nothing")


def test_cli_exports_both_models(recogniser, lstm, tmp_path, capsys):
    recogniser.save(tmp_path / "intent.safetensors")
    save_predictor(lstm, tmp_path / "trajectory")
    out = tmp_path / "onnx"
    code = main(
        [
            "export",
            "onnx",
            "--intent",
            str(tmp_path / "intent.safetensors"),
            "--trajectory",
            str(tmp_path / "trajectory"),
            "--out",
            str(out),
            "--json",
        ]
    )
    assert code == 0
    report = json.loads(capsys.readouterr().out)
    assert sorted(p.name for p in out.iterdir()) == [
        "intent_step.json",
        "intent_step.onnx",
        "trajectory_predict.json",
        "trajectory_predict.onnx",
    ]
    assert max(report["max_abs_difference"].values()) < 1e-5
    assert OnnxIntentModel.load(out).classes_ == recogniser.classes_


def test_cli_refuses_a_bad_model_and_writes_nothing(data, tmp_path, capsys):
    (tmp_path / "bad.safetensors").write_bytes(b"not a model")
    out = tmp_path / "onnx"
    args = ["export", "onnx", "--intent", str(tmp_path / "bad.safetensors"), "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith("modeswitch: error:") and err.count("\n") == 1
    assert not out.exists()
    from modeswitch.trajectory.task_space import TaskSpaceCompletion, TaskSpaceConfig

    task_space = TaskSpaceCompletion(TaskSpaceConfig()).fit(data.subset([0, 1]), progress=False)
    save_predictor(task_space, tmp_path / "task_space")
    args = ["export", "onnx", "--trajectory", str(tmp_path / "task_space"), "--out", str(out)]
    assert main(args) == 2
    err = capsys.readouterr().err
    assert "not a network" in err and err.count("\n") == 1
    assert not out.exists()
    assert main(["export", "onnx", "--out", str(out)]) == 2
    assert "nothing to export" in capsys.readouterr().err


@pytest.fixture(scope="module")
def session_files(data, recogniser, lstm, tmp_path_factory):
    from modeswitch.switching import EnvConfig
    from modeswitch.switching.dqn import DQNConfig, DQNPolicy, QNetwork, save_agent

    folder = tmp_path_factory.mktemp("session")
    data.save(folder / "data.npz")
    recogniser.save(folder / "intent.safetensors")
    save_predictor(lstm, folder / "trajectory")
    torch.manual_seed(0)
    save_agent(
        folder / "agent",
        DQNPolicy(QNetwork(len(data.classes) + 2, (8,))),
        DQNConfig(hidden_sizes=(8,)),
        EnvConfig(reference_length=110.0),
        {
            "split": {"test_episodes": [1, 3]},
            "classes": list(data.classes),
            "threshold": {"tau": 0.0, "min_time": 0.5},  # switch half-way: the predictor runs
        },
    )
    return folder


def test_session_run_on_the_onnx_backend_gives_the_torch_backends_report(session_files, capsys):
    reports = {}
    for backend in ("torch", "onnx"):
        argv = [
            "session",
            "run",
            *("--data", str(session_files / "data.npz")),
            *("--intent", str(session_files / "intent.safetensors")),
            *("--trajectory", str(session_files / "trajectory")),
            *("--agent", str(session_files / "agent")),
            *("--policy", "threshold", "--backend", backend, "--quiet", "--json"),
        ]
        assert main(argv) == 0
        reports[backend] = json.loads(capsys.readouterr().out)
    assert reports["onnx"]["inputs"]["backend"] == "onnx"
    assert reports["onnx"]["systems"]["proposed"]["switches_per_episode"] >= 1
    assert reports["onnx"]["systems"] == reports["torch"]["systems"]


def _copy_with_sidecar(exported, folder, stem, change):
    """A copy of one graph of ``exported`` in ``folder`` with its sidecar edited by change()."""
    folder.mkdir()
    (folder / f"{stem}.onnx").write_bytes((exported / f"{stem}.onnx").read_bytes())
    sidecar = json.loads((exported / f"{stem}.json").read_text())
    change(sidecar)
    (folder / f"{stem}.json").write_text(json.dumps(sidecar))
    return folder


def _set(path, value):
    def change(sidecar):
        *keys, last = path
        target = sidecar
        for key in keys:
            target = target[key]
        target[last] = value(target[last]) if callable(value) else value

    return change


def test_an_intent_sidecar_that_does_not_describe_its_graph_is_refused_when_loaded(
    exported, tmp_path
):
    """The checksum covers the graph only: a sidecar edited by hand (or from another export)
    must not load and then fail on the first update with onnxruntime's own error."""
    changes = {
        "a class less": (_set(["classes"], lambda c: c[:-1]), r"output 1 .*beliefs"),
        "a channel more": (_set(["channels"], lambda c: [*c, "extra"]), r"input 1 .*k_t"),
        "a window longer": (_set(["state", 0, "shape", 1], lambda n: n + 1), r"input 2"),
        "a state dtype": (_set(["state", 0, "dtype"], "float64"), r"input 2 .*float32"),
        "repeated classes": (_set(["classes"], lambda c: [c[0]] * len(c)), r"classes"),
        "format_version true": (_set(["format_version"], True), r"format_version"),
    }
    for i, (what, (change, pattern)) in enumerate(changes.items()):
        folder = _copy_with_sidecar(exported, tmp_path / str(i), "intent_step", change)
        with pytest.raises(ModelFileError, match=pattern):
            OnnxIntentModel.load(folder)
            pytest.fail(what)


def test_a_trajectory_sidecar_that_does_not_describe_its_graph_is_refused_when_loaded(
    exported, tmp_path
):
    def one_class_less(sidecar):
        sidecar["classes"].pop()
        sidecar["templates"]["templates"].pop()

    changes = {
        "output points": (_set(["config", "output_points"], 5), r"output 1 .*offsets"),
        "prefix points": (_set(["config", "prefix_points"], 10), r"input 1 .*steps"),
        "a class less": (one_class_less, r"input 1 .*steps"),
        "input channels": (_set(["input_channels"], lambda c: c[1:]), r"input_channels"),
        "a zero std": (_set(["normalisation", "std", 0], 0.0), r"std"),
    }
    for i, (what, (change, pattern)) in enumerate(changes.items()):
        folder = _copy_with_sidecar(exported, tmp_path / str(i), "trajectory_predict", change)
        with pytest.raises(ModelFileError, match=pattern):
            OnnxTrajectoryPredictor.load(folder)
            pytest.fail(what)


def test_without_onnxruntime_both_commands_say_what_to_install(
    session_files, tmp_path, monkeypatch, capsys
):
    import sys

    monkeypatch.setitem(sys.modules, "onnxruntime", None)  # import onnxruntime -> ImportError
    intent = str(session_files / "intent.safetensors")
    out = tmp_path / "onnx"
    assert main(["export", "onnx", "--intent", intent, "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "needs onnxruntime" in err and err.count("\n") == 1 and not out.exists()
    argv = [
        "session",
        "run",
        *("--data", str(session_files / "data.npz"), "--intent", intent),
        *("--trajectory", str(session_files / "trajectory")),
        *("--agent", str(session_files / "agent"), "--policy", "threshold"),
        *("--backend", "onnx", "--quiet"),
    ]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert "needs onnxruntime" in err and err.count("\n") == 1


def test_a_sidecar_edited_without_breaking_its_shapes_is_refused(exported, lstm, tmp_path):
    # reversed classes would silently swap the beliefs' labels; another normalisation would
    # silently change every prediction: the graph carries the digest of the sidecar it was made with
    def reversed_classes(sidecar):
        sidecar["classes"] = sidecar["classes"][::-1]

    folder = _copy_with_sidecar(exported, tmp_path / "intent", "intent_step", reversed_classes)
    with pytest.raises(ModelFileError, match=r"not what intent_step\.onnx was exported with"):
        OnnxIntentModel.load(folder)
    OnnxIntentModel.load(exported)  # the untouched export still loads

    def other_mean(sidecar):
        sidecar["normalisation"]["mean"][0] += 1.0

    folder = _copy_with_sidecar(exported, tmp_path / "traj", "trajectory_predict", other_mean)
    with pytest.raises(ModelFileError, match=r"not what trajectory_predict\.onnx was exported"):
        OnnxTrajectoryPredictor.load(folder)


def test_an_export_that_fails_midway_leaves_the_folder_as_it_was(tmp_path, monkeypatch):
    from pathlib import Path

    from modeswitch.onnx_support import GraphExport, write_exports

    old = {"intent_step.onnx": b"old graph", "intent_step.json": b"{}\n"}
    for name, data in old.items():
        (tmp_path / name).write_bytes(data)
    exports = [
        GraphExport("intent_step", b"new graph", {"format": "x"}),
        GraphExport("trajectory_predict", b"another", {"format": "y"}),
    ]
    real, calls = Path.write_bytes, []

    def failing(self, data):
        calls.append(self)
        if len(calls) == 3:  # the second export's graph
            raise OSError(28, "No space left on device")
        return real(self, data)

    monkeypatch.setattr(Path, "write_bytes", failing)
    with pytest.raises(OSError, match="No space"):
        write_exports(tmp_path, exports)
    monkeypatch.setattr(Path, "write_bytes", real)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir()} == old  # no temporaries left
    written = write_exports(tmp_path, exports)
    assert [p.name for p in written] == [
        "intent_step.onnx",
        "intent_step.json",
        "trajectory_predict.onnx",
        "trajectory_predict.json",
    ]
    assert (tmp_path / "intent_step.onnx").read_bytes() == b"new graph"
