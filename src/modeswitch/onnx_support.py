"""ONNX plumbing shared by the exported models: export to bytes, graph folders, onnxruntime.

An exported model is two files in a folder: ``<stem>.onnx`` (the graph, weights inside) and
``<stem>.json`` (the sidecar: what the inputs and outputs are, the SHA-256 of the graph, and
whatever a robot computer needs around the graph). ``onnx`` and ``onnxruntime`` are optional
(``pip install modeswitch[onnx]``); they are imported only when used.
"""

from __future__ import annotations

import contextlib
import hashlib
import io
import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from modeswitch.atomic import atomic_path, json_text
from modeswitch.errors import ModelFileError, ModeswitchError

OPSET = 17
SESSIONS = "sessions"  # the name of every graph's dynamic batch axis
_INSTALL = "pip install 'modeswitch[onnx]' (onnx==1.23.2, onnxruntime==1.31.1)"
_ORT_DTYPES = {"tensor(float)": "float32", "tensor(double)": "float64", "tensor(int64)": "int64"}


@dataclass(frozen=True)
class GraphExport:
    """One exported graph in memory: the ONNX bytes and the sidecar, not yet written."""

    stem: str
    graph: bytes
    sidecar: dict[str, Any]

    def files(self, folder: Path) -> tuple[Path, Path]:
        return folder / f"{self.stem}.onnx", folder / f"{self.stem}.json"


def require_onnxruntime() -> Any:
    try:
        import onnxruntime
    except ImportError:
        raise ModeswitchError(f"the onnx backend needs onnxruntime: {_INSTALL}") from None
    return onnxruntime


def export_module(
    module: Any,
    example: tuple[Any, ...],
    inputs: list[str],
    outputs: list[str],
    dynamic: dict[str, dict[int, str]],
) -> bytes:
    """The ONNX bytes of ``module`` traced on ``example`` by torch's TorchScript exporter
    (offline, no onnxscript needed), constant-folded, weights embedded."""
    import torch

    buffer = io.BytesIO()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the TorchScript exporter's deprecation notice
        torch.onnx.export(
            module.eval(),
            example,
            buffer,
            dynamo=False,
            input_names=inputs,
            output_names=outputs,
            dynamic_axes=dynamic,
            opset_version=OPSET,
        )
    graph = buffer.getvalue()
    _check_graph(graph)
    return graph


def _check_graph(graph: bytes) -> None:
    try:
        import onnx
    except ImportError:
        raise ModeswitchError(f"exporting to ONNX needs the onnx package: {_INSTALL}") from None
    onnx.checker.check_model(onnx.load_from_string(graph), full_check=True)


def sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def tensor_spec(name: str, dtype: str, shape: list[int | str]) -> dict[str, Any]:
    return {"name": name, "dtype": dtype, "shape": shape}


SIDECAR_DIGEST_KEY = "modeswitch_sidecar_sha256"


def sealed(stem: str, graph: bytes, sidecar: dict[str, Any]) -> GraphExport:
    """The export of ``graph`` with ``sidecar``, each naming the other: the graph's metadata
    holds the digest of the sidecar's content and the sidecar the checksum of the graph, so an
    edited sidecar (reordered classes, another normalisation) is refused at load like a foreign
    graph."""
    import onnx

    model = onnx.load_from_string(graph)
    entry = model.metadata_props.add()
    entry.key, entry.value = SIDECAR_DIGEST_KEY, sidecar_digest(sidecar)
    graph = model.SerializeToString()
    return GraphExport(stem, graph, {**sidecar, "graph_sha256": sha256(graph)})


def sidecar_digest(sidecar: dict[str, Any]) -> str:
    """SHA-256 of the sidecar's content (its graph checksum left out), as it reads back."""
    core = {k: v for k, v in sidecar.items() if k != "graph_sha256"}
    canonical = json.loads(json_text(core))
    return sha256(json.dumps(canonical, sort_keys=True, separators=(",", ":")).encode())


def write_exports(folder: Path, exports: list[GraphExport]) -> list[Path]:
    """Write every graph and sidecar, all or nothing: each goes to a temporary file beside its
    target first, and only when all are written are they renamed into place (a failure leaves
    the folder as it was). The seal (the sidecar holds its graph's checksum, the graph its
    sidecar's digest) still detects a mixed folder when it is loaded."""
    written = []
    with contextlib.ExitStack() as staged:
        for export in exports:
            graph_path, sidecar_path = export.files(folder)
            sidecar = (json_text(export.sidecar) + "\n").encode("utf-8")
            for path, data in ((graph_path, export.graph), (sidecar_path, sidecar)):
                staged.enter_context(atomic_path(path)).write_bytes(data)
                written.append(path)
    return written


def read_export(folder: str | Path, stem: str, format_name: str) -> tuple[bytes, dict[str, Any]]:
    """(graph bytes, sidecar) of ``<stem>`` in an export folder; ModelFileError if missing,
    foreign, or if the graph does not match the sidecar's checksum."""
    folder = Path(folder)
    sidecar_path, graph_path = folder / f"{stem}.json", folder / f"{stem}.onnx"
    if not sidecar_path.is_file() or not graph_path.is_file():
        raise ModelFileError(f"{folder}: not an ONNX export folder (no {stem}.json/{stem}.onnx)")
    try:
        sidecar = json.loads(sidecar_path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelFileError(f"{sidecar_path}: not valid JSON ({exc})") from None
    if not isinstance(sidecar, dict) or sidecar.get("format") != format_name:
        raise ModelFileError(f"{sidecar_path}: field 'format' must be {format_name!r}")
    version = sidecar.get("format_version")
    if type(version) is not int or version != 1:
        raise ModelFileError(f"{sidecar_path}: field 'format_version' must be 1")
    graph = graph_path.read_bytes()
    if sha256(graph) != sidecar.get("graph_sha256"):
        raise ModelFileError(
            f"{graph_path}: does not match the checksum in {sidecar_path.name} "
            "(corrupt, truncated or from another export)"
        )
    return graph, sidecar


def check_sealed(session: Any, sidecar: dict[str, Any], origin: str) -> None:
    """ModelFileError unless the sidecar's content is what the session's graph was exported
    with (checked after the structural ones, which say more precisely what is wrong)."""
    sealed_with = session.get_modelmeta().custom_metadata_map.get(SIDECAR_DIGEST_KEY)
    if sealed_with != sidecar_digest(sidecar):
        raise ModelFileError(
            f"{origin}: its content is not what {Path(origin).with_suffix('.onnx').name} was "
            "exported with (edited by hand, or from another export)"
        )


def check_signature(
    session: Any, inputs: list[dict[str, Any]], outputs: list[dict[str, Any]], origin: str
) -> None:
    """The graph on ``session`` has exactly the ``inputs`` and ``outputs`` (``tensor_spec``s:
    names in order, dtypes, shapes with the dynamic axis by name) that its sidecar describes;
    ModelFileError naming the first that differs."""
    for kind, described, actual in (
        ("input", inputs, session.get_inputs()),
        ("output", outputs, session.get_outputs()),
    ):
        graph = [
            tensor_spec(a.name, _ORT_DTYPES.get(a.type, a.type), list(a.shape)) for a in actual
        ]
        for i in range(max(len(graph), len(described))):
            have = graph[i] if i < len(graph) else None
            want = described[i] if i < len(described) else None
            if have != want:
                raise ModelFileError(
                    f"{origin}: {kind} {i + 1} of the graph is {_spec_text(have)}, but the "
                    f"sidecar describes {_spec_text(want)} (a sidecar edited or from another "
                    "export)"
                )


def _spec_text(spec: dict[str, Any] | None) -> str:
    if spec is None:
        return "nothing"
    return f"{spec['name']!r} {spec['dtype']} {spec['shape']}"


def inference_session(graph: bytes) -> Any:
    """An onnxruntime CPU session on one thread (intra- and inter-op), sequential execution."""
    ort = require_onnxruntime()
    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.log_severity_level = 3
    try:
        return ort.InferenceSession(graph, options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own error types for invalid graphs
        raise ModelFileError(f"onnxruntime cannot load the graph ({exc})") from None
