"""The LSTM/CNN predictor's completion call as an ONNX graph, and a predictor running it.

The paper's predictors are not autoregressive: one network call maps the prepared prefix
(``steps``: (cases, prefix_points, 2 C + classes + 4), see ``trajectory.models``) to the
remainder at ``output_points`` phases, as normalised offsets (cases, channels, output_points).
That call is the graph ``trajectory_predict.onnx``. What surrounds it (resampling the prefix,
the horizon estimate from the class templates, the output unit, the spline that rebuilds the
remainder) is numpy, as in ``TrajectoryPredictor``; the sidecar ``trajectory_predict.json``
holds everything it needs (settings, channels, classes, normalisation, templates), so an
``OnnxTrajectoryPredictor`` loads from the export folder alone.

The default ``task_space`` completion is a nearest-neighbour search over the training
letters' pen paths, not a network: there is no graph to export, and asking for one is an error.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch

from modeswitch import __version__
from modeswitch.errors import ModelFileError, ModeswitchError
from modeswitch.onnx_support import (
    OPSET,
    GraphExport,
    check_sealed,
    check_signature,
    export_module,
    inference_session,
    read_export,
    sealed,
    tensor_spec,
)
from modeswitch.trajectory.io import predictor_description
from modeswitch.trajectory.models import N_HORIZON_FEATURES
from modeswitch.trajectory.task_space import TaskSpaceCompletion
from modeswitch.trajectory.templates import ClassTemplates
from modeswitch.trajectory.train import PredictorConfig, TrajectoryPredictor

FORMAT = "modeswitch-trajectory-onnx"
STEM = "trajectory_predict"
CASES = "cases"


class NotANetworkError(ModeswitchError):
    """An export asked of a predictor that has no network (the task-space completion)."""


def export_trajectory(predictor: Any, source: dict[str, Any] | None = None) -> GraphExport:
    """The completion call of a fitted LSTM or CNN predictor as a graph + its sidecar."""
    if isinstance(predictor, TaskSpaceCompletion):
        raise NotANetworkError(
            "a task_space predictor is a nearest-neighbour match over the training letters' "
            "pen paths, not a network: there is nothing to export to ONNX (only the lstm and "
            "cnn predictors are networks)"
        )
    if not isinstance(predictor, TrajectoryPredictor):
        raise ModeswitchError(f"not a trajectory predictor: {type(predictor).__name__}")
    predictor._check_fitted()
    cfg = predictor.config
    inputs, outputs = signature(cfg, len(predictor.channels_), len(predictor.classes_))
    example = torch.zeros(2, *inputs[0]["shape"][1:])
    dynamic = {"steps": {0: CASES}, "offsets": {0: CASES}}
    graph = export_module(predictor.net_, (example,), ["steps"], ["offsets"], dynamic)
    sidecar = {
        "format": FORMAT,
        "format_version": 1,
        "graph": f"{STEM}.onnx",
        "opset": OPSET,
        "producer": {"modeswitch": __version__, "torch": torch.__version__},
        "usage": (
            "One call per completion: 'steps' is the prepared prefix of each case "
            "(modeswitch.trajectory.train.TrajectoryPredictor._steps), 'offsets' the remainder "
            "at output_points phases in units of the output scale; "
            "modeswitch.trajectory.onnx_export.OnnxTrajectoryPredictor does both sides."
        ),
        "arch": cfg.arch,
        "inputs": inputs,
        "outputs": outputs,
        **_predictor_fields(predictor),
        "source": source or {},
    }
    return sealed(STEM, graph, sidecar)


def signature(
    config: PredictorConfig, n_channels: int, n_classes: int
) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """The completion graph's input and output (``tensor_spec``s), as its sidecar lists them."""
    features = 2 * n_channels + n_classes + N_HORIZON_FEATURES
    return (
        [tensor_spec("steps", "float32", [CASES, config.prefix_points, features])],
        [tensor_spec("offsets", "float32", [CASES, n_channels, config.output_points])],
    )


def _predictor_fields(predictor: TrajectoryPredictor) -> dict[str, Any]:
    return {
        **predictor_description(predictor),
        "normalisation": {
            "mean": np.asarray(predictor.mean_, dtype=np.float64).tolist(),
            "std": np.asarray(predictor.std_, dtype=np.float64).tolist(),
            "scale": np.asarray(predictor.scale_, dtype=np.float64).tolist(),
        },
        "templates": {
            "templates": predictor.templates_.templates.tolist(),
            "mean_length": predictor.templates_.mean_length.tolist(),
        },
    }


class OnnxTrajectoryPredictor(TrajectoryPredictor):
    """A ``TrajectoryPredictor`` whose network call runs on onnxruntime (one thread); the
    same ``predict_many``/``predict``/``predict_kinematics``."""

    def __init__(self, graph: bytes, sidecar: dict[str, Any], origin: str = "export") -> None:
        try:
            super().__init__(PredictorConfig.from_dict(sidecar["config"]))
            self._set_fields(sidecar)
        except (KeyError, TypeError, ValueError, ModeswitchError) as exc:
            raise ModelFileError(
                f"{origin}: the description of the graph is not valid ({exc})"
            ) from None
        self.session = inference_session(graph)
        inputs, outputs = signature(self.config, len(self.channels_), len(self.classes_))
        check_signature(self.session, inputs, outputs, origin)
        check_sealed(self.session, sidecar, origin)
        self.sidecar = sidecar

    def _set_fields(self, sidecar: dict[str, Any]) -> None:
        self.input_channels_ = tuple(str(c) for c in sidecar["input_channels"])
        self.channels_ = tuple(str(c) for c in sidecar["channels"])
        self.classes_ = tuple(str(c) for c in sidecar["classes"])
        self.slot_period_s_ = float(sidecar["slot_period_s"])
        self.mean_length_ = float(sidecar["mean_length"])
        norm = sidecar["normalisation"]
        self.mean_, self.std_, self.scale_ = (
            np.asarray(norm[key], dtype=np.float64).reshape(len(self.channels_))
            for key in ("mean", "std", "scale")
        )
        _check_names(self.channels_, self.input_channels_, self.classes_)
        for key, values in (("mean", self.mean_), ("std", self.std_), ("scale", self.scale_)):
            if not np.all(np.isfinite(values)) or (key != "mean" and not np.all(values > 0)):
                raise ValueError(f"normalisation {key!r} must be finite (and > 0 but the mean)")
        templates = np.asarray(sidecar["templates"]["templates"], dtype=np.float64)
        mean_length = np.asarray(sidecar["templates"]["mean_length"], dtype=np.float64)
        if templates.ndim != 3 or templates.shape[:2] != (len(self.classes_), len(self.channels_)):
            raise ValueError(f"templates of shape {templates.shape}")
        self.templates_ = ClassTemplates(templates, mean_length, self.std_)

    @classmethod
    def load(cls, folder: str | Path) -> OnnxTrajectoryPredictor:
        """The ``trajectory_predict`` graph of an export folder (``modeswitch export onnx``)."""
        graph, sidecar = read_export(folder, STEM, FORMAT)
        return cls(graph, sidecar, str(Path(folder) / f"{STEM}.json"))

    @classmethod
    def from_predictor(cls, predictor: TrajectoryPredictor) -> OnnxTrajectoryPredictor:
        """Export a fitted LSTM/CNN predictor in memory and run it on onnxruntime."""
        export = export_trajectory(predictor)
        return cls(export.graph, export.sidecar)

    def _check_fitted(self) -> None:
        """An exported predictor is always fitted."""

    def _network_offsets(self, steps: torch.Tensor) -> np.ndarray:
        (offsets,) = self.session.run(["offsets"], {"steps": steps.numpy()})
        return offsets.astype(np.float64)


def _check_names(
    channels: tuple[str, ...], input_channels: tuple[str, ...], classes: tuple[str, ...]
) -> None:
    """Distinct channel and class names; the predicted channels are among the inputs."""
    for key, names in (("channels", channels), ("input_channels", input_channels)):
        if len(set(names)) != len(names):
            raise ValueError(f"{key!r} must hold distinct names")
    if len(set(classes)) != len(classes):
        raise ValueError("'classes' must hold distinct names")
    missing = [c for c in channels if c not in input_channels]
    if missing:
        raise ValueError(f"'input_channels' lacks the predicted channels {missing}")


def on_onnxruntime(predictor: Any) -> Any:
    """``predictor`` with its network on onnxruntime; one without a network (task_space, or
    any other object) is returned as it is."""
    if isinstance(predictor, TrajectoryPredictor) and not isinstance(
        predictor, OnnxTrajectoryPredictor
    ):
        return OnnxTrajectoryPredictor.from_predictor(predictor)
    return predictor


def verify_trajectory(
    predictor: TrajectoryPredictor, export: GraphExport, cases: int = 8, seed: int = 0
) -> float:
    """Largest |onnxruntime - torch| difference of the network's offsets on random steps."""
    shape = export.sidecar["inputs"][0]["shape"][1:]
    steps = torch.from_numpy(
        np.random.default_rng(seed).standard_normal((cases, *shape)).astype(np.float32)
    )
    theirs = OnnxTrajectoryPredictor(export.graph, export.sidecar)._network_offsets(steps)
    return float(np.abs(predictor._network_offsets(steps) - theirs).max())
