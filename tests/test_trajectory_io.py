"""Trajectory model files: round trip and clear errors for corrupt, truncated or foreign files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from modeswitch.errors import ModelFileError
from modeswitch.trajectory import TrajectoryPredictor, load_predictor, save_predictor
from modeswitch.trajectory.io import MANIFEST, WEIGHTS
from modeswitch.trajectory.synthetic import synthetic_dataset


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    data = synthetic_dataset(n_per_class=6, seed=1)
    predictor = TrajectoryPredictor(arch="cnn", max_epochs=2, patience=2).fit(data, progress=False)
    path = tmp_path_factory.mktemp("models") / "cnn"
    save_predictor(predictor, path)
    return path, predictor, data


def _copy(model_dir, tmp_path):
    import shutil

    target = tmp_path / "copy"
    shutil.copytree(model_dir, target)
    return target


def test_round_trip_predicts_identically(model_dir):
    path, predictor, data = model_dir
    loaded = load_predictor(path)
    prefix = data.episodes[3].k[:, :50]
    np.testing.assert_array_equal(
        loaded.predict(prefix, "a", 20), predictor.predict(prefix, "a", 20)
    )
    np.testing.assert_array_equal(loaded.predict(prefix, "b"), predictor.predict(prefix, "b"))
    assert loaded.channels_ == predictor.channels_ and loaded.classes_ == predictor.classes_


def test_saving_again_replaces_the_folder(model_dir, tmp_path):
    path, predictor, _ = model_dir
    target = _copy(path, tmp_path)
    save_predictor(predictor, target)
    assert sorted(p.name for p in target.iterdir()) == sorted([MANIFEST, WEIGHTS])


def test_a_folder_of_someone_elses_files_is_never_replaced(model_dir, tmp_path):
    from modeswitch.cli import main

    _, predictor, data = model_dir
    target = tmp_path / "mine"
    target.mkdir()
    (target / "thesis.tex").write_text("years of work")
    with pytest.raises(ModelFileError, match="refusing to replace"):
        save_predictor(predictor, target)
    data.save(tmp_path / "data.npz")
    assert (
        main(
            [
                "trajectory",
                "train",
                "--data",
                str(tmp_path / "data.npz"),
                "--model",
                "cnn",
                "--out",
                str(target),
                "--quiet",
            ]
        )
        == 2
    )
    assert (target / "thesis.tex").read_text() == "years of work"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["data.npz", "mine"]  # no leftovers
    empty = tmp_path / "empty"
    empty.mkdir()
    save_predictor(predictor, empty)  # an empty folder is fine
    assert (empty / MANIFEST).is_file()


def test_truncated_weights_are_rejected(model_dir, tmp_path):
    target = _copy(model_dir[0], tmp_path)
    weights = target / WEIGHTS
    weights.write_bytes(weights.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="checksum"):
        load_predictor(target)


def test_corrupt_weights_with_a_matching_checksum_are_rejected(model_dir, tmp_path):
    import hashlib

    target = _copy(model_dir[0], tmp_path)
    (target / WEIGHTS).write_bytes(b"not a safetensors file at all")
    manifest = json.loads((target / MANIFEST).read_text())
    manifest["weights_sha256"] = hashlib.sha256(b"not a safetensors file at all").hexdigest()
    (target / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="unreadable"):
        load_predictor(target)


def test_architecture_mismatch_is_rejected(model_dir, tmp_path):
    target = _copy(model_dir[0], tmp_path)
    manifest = json.loads((target / MANIFEST).read_text())
    manifest["config"]["hidden"] = 64
    (target / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="do not match the architecture"):
        load_predictor(target)


def test_channel_mismatch_is_rejected(model_dir, tmp_path):
    target = _copy(model_dir[0], tmp_path)
    manifest = json.loads((target / MANIFEST).read_text())
    manifest["channels"] = ["q1", "q2"]
    (target / MANIFEST).write_text(json.dumps(manifest))
    with pytest.raises(ModelFileError, match="shape"):
        load_predictor(target)


@pytest.mark.parametrize(
    "content, match",
    [
        ("{not json", "not valid JSON"),
        ('{"format": "something-else", "format_version": 1}', "format"),
        ('{"format": "modeswitch-trajectory-predictor", "format_version": 99}', "format_version"),
        ('{"format": "modeswitch-trajectory-predictor", "format_version": 1}', "missing field"),
    ],
)
def test_bad_manifests_are_rejected(model_dir, tmp_path, content, match):
    target = _copy(model_dir[0], tmp_path)
    (target / MANIFEST).write_text(content)
    with pytest.raises(ModelFileError, match=match):
        load_predictor(target)


def test_missing_folder_or_weights_are_rejected(model_dir, tmp_path):
    with pytest.raises(ModelFileError, match="not a trajectory model folder"):
        load_predictor(tmp_path / "nothing")
    target = _copy(model_dir[0], tmp_path)
    (target / WEIGHTS).unlink()
    with pytest.raises(ModelFileError, match="missing weights"):
        load_predictor(target)


def _edit_manifest(target, edit) -> None:
    manifest = json.loads((target / MANIFEST).read_text())
    edit(manifest)
    (target / MANIFEST).write_text(json.dumps(manifest))


@pytest.mark.parametrize(
    "edit, match",
    [
        (
            lambda m: m["config"].update(output_points=32.5),
            r"field 'config' in model\.json: .*output_points = 32\.5, expected a whole number",
        ),
        (lambda m: m["config"].update(recent_slots=True), "recent_slots = True, expected a whole"),
        (
            lambda m: m["config"].update(horizon_scaling=float("nan")),
            r"field 'config' in model\.json: .*horizon_scaling = nan",
        ),
        (lambda m: m.update(training=[1]), "field 'training' in model.json must be an object"),
        (lambda m: m["training"].update(best_epoch="x"), "'training.best_epoch' .* whole number"),
    ],
)
def test_a_manifest_field_out_of_its_range_names_the_field(model_dir, tmp_path, edit, match):
    target = _copy(model_dir[0], tmp_path)
    _edit_manifest(target, edit)
    with pytest.raises(ModelFileError, match=match):
        load_predictor(target)


@pytest.mark.parametrize(
    "key, value, match",
    [
        ("norm.std", 0.0, "'norm.std' must be positive"),
        ("norm.std", float("nan"), "'norm.std' holds NaN"),
        ("net.", float("nan"), "holds NaN or infinite values"),
    ],
)
def test_weights_that_are_not_finite_or_scales_that_are_not_positive(
    model_dir, tmp_path, key, value, match
):
    import hashlib

    from safetensors.torch import load_file, save_file

    target = _copy(model_dir[0], tmp_path)
    tensors = load_file(str(target / WEIGHTS))
    name = next(k for k in tensors if k.startswith(key))
    tensors[name] = tensors[name].clone()
    tensors[name].view(-1)[0] = value
    save_file(tensors, str(target / WEIGHTS))
    digest = hashlib.sha256((target / WEIGHTS).read_bytes()).hexdigest()
    _edit_manifest(target, lambda m: m.update(weights_sha256=digest))
    with pytest.raises(ModelFileError, match=match):
        load_predictor(target)
