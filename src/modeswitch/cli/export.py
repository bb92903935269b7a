"""``modeswitch export onnx``: the models as ONNX graphs a robot computer runs on onnxruntime.

- ``--intent MODEL``: the recogniser's streaming step, ``intent_step.onnx`` + ``.json`` (its
  state as explicit inputs and outputs, run slot by slot).
- ``--trajectory DIR``: an LSTM/CNN predictor's completion call, ``trajectory_predict.onnx`` +
  ``.json`` (a task_space predictor is not a network and is refused).

Every graph is checked against our own implementation on random inputs before anything is
written; the files are written atomically into ``--out``. See docs/runtime.md, "Running the
models on onnxruntime".
"""

from __future__ import annotations

import argparse
import hashlib
from pathlib import Path
from typing import Any

from modeswitch.atomic import json_text
from modeswitch.cli import arguments
from modeswitch.errors import ModeswitchError

TOLERANCE = 1e-5


def register(subparsers: Any) -> None:
    parser = subparsers.add_parser(
        "export",
        description=__doc__,
        help="export the models (ONNX)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    commands = parser.add_subparsers(dest="export_command", metavar="FORMAT")
    commands.required = True
    onnx = commands.add_parser("onnx", help="ONNX graphs + JSON sidecars for onnxruntime")
    onnx.add_argument("--intent", type=Path, default=None, help="intention recogniser model file")
    onnx.add_argument(
        "--trajectory", type=Path, default=None, help="trajectory predictor folder (lstm or cnn)"
    )
    onnx.add_argument("--out", type=arguments.output_dir, required=True, help="output folder")
    onnx.add_argument("--json", action="store_true", help="print what was written as JSON")
    onnx.set_defaults(func=_onnx)


def _file_sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _intent(path: Path) -> tuple[Any, float]:
    from modeswitch.intent import IntentRecogniser
    from modeswitch.intent.onnx_export import export_intent, verify_intent

    model = IntentRecogniser.load(path)
    export = export_intent(model, {"model": str(path), "model_sha256": _file_sha256(path)})
    return export, verify_intent(model, export)


def _trajectory(path: Path) -> tuple[Any, float]:
    from modeswitch.trajectory import load_predictor
    from modeswitch.trajectory.onnx_export import export_trajectory, verify_trajectory

    predictor = load_predictor(path)
    try:
        export = export_trajectory(predictor, {"model": str(path)})
    except ModeswitchError as exc:
        raise ModeswitchError(f"{path}: {exc}") from None
    return export, verify_trajectory(predictor, export)


def _onnx(args: argparse.Namespace) -> int:
    from modeswitch.onnx_support import require_onnxruntime, write_exports

    if args.intent is None and args.trajectory is None:
        raise ModeswitchError("give --intent MODEL and/or --trajectory DIR: nothing to export")
    require_onnxruntime()
    exports, checks = [], {}
    for path, export_one in ((args.intent, _intent), (args.trajectory, _trajectory)):
        if path is None:
            continue
        export, worst = export_one(path)
        if not worst <= TOLERANCE:
            raise ModeswitchError(
                f"{path}: onnxruntime differs from modeswitch by {worst:.3g} "
                f"(> {TOLERANCE:g}) on random inputs; nothing written"
            )
        exports.append(export)
        checks[export.stem] = worst
    written = write_exports(args.out, exports)
    if args.json:
        print(json_text({"out": str(args.out), "files": [str(p) for p in written], **_max(checks)}))
        return 0
    for path in written:
        print(f"wrote {path}")
    for stem, worst in checks.items():
        print(f"{stem}: onnxruntime matches modeswitch to {worst:.2g} on random inputs")
    return 0


def _max(checks: dict[str, float]) -> dict[str, Any]:
    return {"max_abs_difference": checks, "tolerance": TOLERANCE}
