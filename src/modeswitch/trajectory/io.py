"""Trajectory predictor model files: a folder with ``weights.safetensors`` and ``model.json``.

The JSON holds the format name and version, the hyper-parameters, the channels, the classes,
the slot period and the SHA-256 of the weights file; the safetensors file holds the network's
state dict (``net.*``), the channel normalisation (``norm.*``) and the class templates
(``templates.*``). Nothing is unpickled. Any corrupt, truncated, foreign or mismatched file
raises ``ModelFileError`` naming the file and what was expected.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import os
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors import SafetensorError
from safetensors.torch import load_file
from safetensors.torch import save as save_safetensors

from modeswitch.atomic import temporary_folder_beside, write_bytes, write_json
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.testbed.panda_model import TestbedConfig
from modeswitch.trajectory.models import build_network
from modeswitch.trajectory.task_space import JOINT_CHANNELS as TASK_SPACE_JOINTS
from modeswitch.trajectory.task_space import TaskSpaceCompletion, TaskSpaceConfig
from modeswitch.trajectory.templates import ClassTemplates
from modeswitch.trajectory.train import PredictorConfig, TrainingHistory, TrajectoryPredictor
from modeswitch.typed_fields import is_whole

FORMAT_NAME = "modeswitch-trajectory-predictor"
FORMAT_VERSION = 1
TASK_SPACE_FORMAT = "modeswitch-task-space-completion"
MANIFEST, WEIGHTS = "model.json", "weights.safetensors"


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _tensors(predictor: TrajectoryPredictor) -> dict[str, torch.Tensor]:
    out = {f"net.{k}": v.detach().contiguous() for k, v in predictor.net_.state_dict().items()}
    arrays = {
        "norm.mean": predictor.mean_,
        "norm.std": predictor.std_,
        "norm.scale": predictor.scale_,
        "templates.templates": predictor.templates_.templates,
        "templates.mean_length": predictor.templates_.mean_length,
    }
    out.update(
        {k: torch.from_numpy(np.ascontiguousarray(v, dtype=np.float64)) for k, v in arrays.items()}
    )
    return out


def check_model_target(out_dir: str | Path) -> Path:
    """``out_dir`` may be written: it does not exist, is an empty folder, or holds a trajectory
    model this tool wrote. Anything else is refused, so nothing the tool did not write is ever
    replaced."""
    out_dir = Path(out_dir)
    if not out_dir.exists():
        return out_dir
    if not out_dir.is_dir():
        raise ModelFileError(f"{out_dir}: exists and is not a model folder")
    if not any(out_dir.iterdir()):
        return out_dir
    try:
        manifest = json.loads((out_dir / MANIFEST).read_text(encoding="utf-8"))
    except (OSError, ValueError):
        manifest = None
    if not isinstance(manifest, dict) or manifest.get("format") not in (
        FORMAT_NAME,
        TASK_SPACE_FORMAT,
    ):
        raise ModelFileError(
            f"{out_dir}: exists, is not empty and holds no trajectory model "
            f"({MANIFEST}); refusing to replace it, choose another --out"
        )
    return out_dir


def predictor_description(predictor: TrajectoryPredictor) -> dict[str, Any]:
    """A fitted LSTM/CNN predictor's settings and data shape, as its saved files record them."""
    return {
        "config": predictor.config.to_dict(),
        "input_channels": list(predictor.input_channels_),
        "channels": list(predictor.channels_),
        "classes": list(predictor.classes_),
        "slot_period_s": predictor.slot_period_s_,
        "mean_length": predictor.mean_length_,
    }


def save_predictor(
    predictor: TrajectoryPredictor | TaskSpaceCompletion, out_dir: str | Path
) -> Path:
    """Write the model folder atomically: it appears complete or not at all. An existing
    target must be a trajectory model or empty (``check_model_target``)."""
    predictor._check_fitted()
    out_dir = check_model_target(out_dir)
    tmp = temporary_folder_beside(out_dir)
    try:
        if isinstance(predictor, TaskSpaceCompletion):
            _write_task_space(predictor, tmp)
            _replace_dir(tmp, out_dir)
            return out_dir
        write_bytes(tmp / WEIGHTS, save_safetensors(_tensors(predictor)))
        h = predictor.history_
        write_json(
            tmp / MANIFEST,
            {
                "format": FORMAT_NAME,
                "format_version": FORMAT_VERSION,
                **predictor_description(predictor),
                "training": {
                    "epochs": len(h.val_loss),
                    "best_epoch": h.best_epoch,
                    "best_val_loss": min(h.val_loss) if h.val_loss else None,
                    "train_time_s": h.train_time_s,
                },
                "weights_sha256": _sha256(tmp / WEIGHTS),
            },
        )
        _replace_dir(tmp, out_dir)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out_dir


def _replace_dir(new: Path, target: Path) -> None:
    check_model_target(target)
    old = None
    if target.exists():
        old = target.with_name(f".{target.name}.old-{os.getpid()}")
        os.replace(target, old)
    os.replace(new, target)
    if old is not None:
        shutil.rmtree(old)


def _write_task_space(model: TaskSpaceCompletion, folder: Path) -> None:
    tips = np.concatenate(model.tips_, axis=1)
    lengths = np.array([t.shape[1] for t in model.tips_], dtype=np.int64)
    write_bytes(
        folder / WEIGHTS,
        save_safetensors(
            {
                "bank.tips": torch.from_numpy(np.ascontiguousarray(tips)),
                "bank.lengths": torch.from_numpy(lengths),
                "bank.labels": torch.from_numpy(model.labels_.astype(np.int64)),
            }
        ),
    )
    write_json(
        folder / MANIFEST,
        {
            "format": TASK_SPACE_FORMAT,
            "format_version": 1,
            "config": model.config.to_dict(),
            "input_channels": list(model.input_channels_),
            "channels": list(model.channels_),
            "classes": list(model.classes_),
            "slot_period_s": model.slot_period_s_,
            "mean_length": model.mean_length_,
            "testbed": None if model.testbed_ is None else dataclasses.asdict(model.testbed_),
            "weights_sha256": _sha256(folder / WEIGHTS),
        },
    )


def _assemble_task_space(
    path: Path, manifest: dict[str, Any], tensors: dict[str, torch.Tensor]
) -> TaskSpaceCompletion:
    try:
        tips, lengths = tensors["bank.tips"].numpy(), tensors["bank.lengths"].numpy()
        labels = tensors["bank.labels"].numpy()
    except KeyError as exc:
        raise ModelFileError(f"{path}: missing tensor {exc}") from None
    if (
        tips.ndim != 2
        or tips.shape[0] != 3
        or lengths.shape != labels.shape
        or int(lengths.sum()) != tips.shape[1]
        or np.any(lengths < 2)
    ):
        raise ModelFileError(
            f"{path}: the letter bank's tensors do not fit together "
            f"(tips {tips.shape}, {lengths.size} lengths summing to "
            f"{int(lengths.sum())})"
        )
    classes = tuple(manifest["classes"])
    missing = [c for c in TASK_SPACE_JOINTS if c not in manifest["input_channels"]]
    if missing or not isinstance(manifest["config"], dict):
        raise ModelFileError(
            f"{path}: a task-space completion needs a settings object and "
            f"input channels q1..q7 (missing {missing})"
        )
    if np.any((labels < 0) | (labels >= len(classes))):
        raise ModelFileError(f"{path}: bank labels must index the {len(classes)} classes")
    bounds = np.concatenate([[0], np.cumsum(lengths)])
    # files written before the stroke alignment (session 12) averaged on remaining time; those
    # of sessions 12-18 have their alignment but matched without the pen's height
    settings = {"alignment": "time", "height_tolerance_m": None, **manifest["config"]}
    model = TaskSpaceCompletion(TaskSpaceConfig.from_dict(settings))
    # files written before the testbed was kept planned on the default Panda
    try:
        model.testbed_ = TestbedConfig.from_metadata(manifest.get("testbed"), str(path))
    except ModeswitchError as exc:
        raise ModelFileError(str(exc)) from None
    return model._set_bank(
        [tips[:, a:b] for a, b in itertools.pairwise(bounds)],
        labels,
        classes,
        manifest["input_channels"],
        float(manifest["slot_period_s"]),
    )


def _read_manifest(path: Path) -> dict[str, Any]:
    manifest_path = path / MANIFEST
    if not manifest_path.is_file():
        raise ModelFileError(f"{path}: not a trajectory model folder (no {MANIFEST})")
    try:
        manifest = json.loads(manifest_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{manifest_path}: not valid JSON ({exc})") from None
    if not isinstance(manifest, dict) or manifest.get("format") not in (
        FORMAT_NAME,
        TASK_SPACE_FORMAT,
    ):
        raise ModelFileError(
            f"{manifest_path}: field 'format' must be {FORMAT_NAME!r} or {TASK_SPACE_FORMAT!r}"
        )
    version = manifest.get("format_version")
    if not isinstance(version, int) or not 1 <= version <= FORMAT_VERSION:
        raise ModelFileError(
            f"{manifest_path}: field 'format_version' is {version!r}; this "
            f"modeswitch reads versions 1..{FORMAT_VERSION}"
        )
    for key in (
        "config",
        "input_channels",
        "channels",
        "classes",
        "slot_period_s",
        "mean_length",
        "weights_sha256",
    ):
        if key not in manifest:
            raise ModelFileError(f"{manifest_path}: missing field {key!r}")
    for key in ("input_channels", "channels", "classes"):
        names = manifest[key]
        if not isinstance(names, list) or not names or not all(isinstance(n, str) for n in names):
            raise ModelFileError(f"{manifest_path}: field {key!r} must be a list of names")
    if not set(manifest["channels"]) <= set(manifest["input_channels"]):
        raise ModelFileError(
            f"{manifest_path}: field 'channels' names channels that are not input channels"
        )
    for key in ("slot_period_s", "mean_length"):
        value = manifest[key]
        if (
            not isinstance(value, int | float)
            or isinstance(value, bool)
            or not value > 0
            or (not np.isfinite(value))
        ):
            raise ModelFileError(
                f"{manifest_path}: field {key!r} is {value!r}, expected a positive number"
            )
    return manifest


def load_predictor(path: str | Path) -> TrajectoryPredictor | TaskSpaceCompletion:
    """Read a model folder written by ``save_predictor``."""
    path = Path(path)
    manifest = _read_manifest(path)
    weights_path = path / WEIGHTS
    if not weights_path.is_file():
        raise ModelFileError(f"{weights_path}: missing weights file")
    if _sha256(weights_path) != manifest["weights_sha256"]:
        raise ModelFileError(
            f"{weights_path}: contents do not match the checksum in {MANIFEST} "
            "(corrupt, truncated or from another model)"
        )
    task_space = manifest["format"] == TASK_SPACE_FORMAT
    try:
        tensors = load_file(str(weights_path))
        config = None if task_space else PredictorConfig.from_dict(manifest["config"])
    except ModeswitchError as exc:
        raise ModelFileError(f"{path}: field 'config' in {MANIFEST}: {exc}") from None
    except (SafetensorError, OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
        raise ModelFileError(
            f"{path}: unreadable model ({exc.__class__.__name__}: {exc})"
        ) from None
    if task_space:
        try:
            return _assemble_task_space(path, manifest, tensors)
        except ModelFileError:
            raise
        except (ModeswitchError, ValueError, TypeError) as exc:
            raise ModelFileError(f"{path}: unreadable model ({exc})") from None
    assert config is not None
    return _assemble(path, manifest, config, tensors)


def _assemble(
    path: Path, manifest: dict[str, Any], config: PredictorConfig, tensors: dict[str, torch.Tensor]
) -> TrajectoryPredictor:
    channels, classes = tuple(manifest["channels"]), tuple(manifest["classes"])
    predictor = TrajectoryPredictor(config)
    predictor.input_channels_ = tuple(manifest["input_channels"])
    predictor.channels_, predictor.classes_ = channels, classes
    predictor.slot_period_s_ = float(manifest["slot_period_s"])
    predictor.mean_length_ = float(manifest["mean_length"])
    try:
        predictor.mean_ = tensors["norm.mean"].numpy()
        predictor.std_ = tensors["norm.std"].numpy()
        predictor.scale_ = tensors["norm.scale"].numpy()
        templates = tensors["templates.templates"].numpy()
        mean_length = tensors["templates.mean_length"].numpy()
        expected = {
            "norm.mean": (len(channels),),
            "norm.std": (len(channels),),
            "norm.scale": (len(channels),),
            "templates.templates": (len(classes), len(channels), templates.shape[-1]),
            "templates.mean_length": (len(classes),),
        }
        actual = {
            "norm.mean": predictor.mean_.shape,
            "norm.std": predictor.std_.shape,
            "norm.scale": predictor.scale_.shape,
            "templates.templates": templates.shape,
            "templates.mean_length": mean_length.shape,
        }
        for key, shape in expected.items():
            if tuple(actual[key]) != shape:
                raise ModelFileError(
                    f"{path}: tensor {key!r} has shape {tuple(actual[key])}, expected {shape}"
                )
        _check_values(path, tensors)
        predictor.templates_ = ClassTemplates(templates, mean_length, predictor.std_)
        net = build_network(
            config.arch,
            len(channels),
            len(classes),
            config.output_points,
            config.prefix_points,
            config.hidden,
            config.kernel_size,
        )
        net.load_state_dict({k[4:]: v for k, v in tensors.items() if k.startswith("net.")})
    except KeyError as exc:
        raise ModelFileError(f"{path}: missing tensor {exc}") from None
    except RuntimeError as exc:
        raise ModelFileError(
            f"{path}: weights do not match the architecture in {MANIFEST} "
            f"({str(exc).splitlines()[0]})"
        ) from None
    predictor.net_ = net.eval()
    predictor.history_ = _history(path, manifest.get("training", {}))
    return predictor


def _check_values(path: Path, tensors: dict[str, torch.Tensor]) -> None:
    """The network's tensors float32 and the others float64 (as saved), all finite, and the
    channels' scales and the classes' mean lengths positive."""
    for key, tensor in tensors.items():
        want = torch.float32 if key.startswith("net.") else torch.float64
        if tensor.dtype != want:
            raise ModelFileError(f"{path}: tensor {key!r} is {tensor.dtype}, expected {want}")
        if not bool(torch.isfinite(tensor).all()):
            raise ModelFileError(f"{path}: tensor {key!r} holds NaN or infinite values")
    for key in ("norm.std", "norm.scale", "templates.mean_length"):
        if not bool((tensors[key] > 0).all()):
            raise ModelFileError(f"{path}: tensor {key!r} must be positive in every channel")


def _history(path: Path, training: Any) -> TrainingHistory:
    """The training summary of a model folder's manifest (missing fields: zero)."""
    if not isinstance(training, dict):
        raise ModelFileError(f"{path}: field 'training' in {MANIFEST} must be an object")
    best, seconds = training.get("best_epoch", 0), training.get("train_time_s", 0.0)
    if not is_whole(best) or best < 0:
        raise ModelFileError(
            f"{path}: field 'training.best_epoch' in {MANIFEST} must be a whole number >= 0, "
            f"got {best!r}"
        )
    if isinstance(seconds, bool) or not isinstance(seconds, int | float) or not seconds >= 0:
        raise ModelFileError(
            f"{path}: field 'training.train_time_s' in {MANIFEST} must be seconds >= 0, "
            f"got {seconds!r}"
        )
    return TrainingHistory(best_epoch=best, train_time_s=float(seconds))


def check_fits(predictor: Any, dataset: Any, model_path: str | Path, data_path: str | Path) -> None:
    """The data set has the channels, in the order, and the classes the model was trained on."""
    if tuple(dataset.channels) != tuple(predictor.input_channels_):
        raise ModelFileError(
            f"{model_path}: the model reads the channels {list(predictor.input_channels_)}; "
            f"{data_path} has {list(dataset.channels)}"
        )
    unknown = sorted(set(dataset.classes) - set(predictor.classes_))
    if unknown:
        raise ModelFileError(
            f"{model_path}: the model knows the classes {list(predictor.classes_)}; {data_path} "
            f"also has {unknown}"
        )
