"""Model files: one safetensors file, weights only, with a JSON header entry describing the model.

The JSON (key ``modeswitch_intent`` of the safetensors metadata) holds the format version, the
architecture, the hyper-parameters, the class and channel names and the channel normalisation.
Nothing is ever unpickled; anything truncated, corrupt or inconsistent raises ModelFileError.
"""

from __future__ import annotations

import hashlib
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np
import torch
from safetensors.torch import load as load_safetensors
from safetensors.torch import save as save_safetensors

from modeswitch.atomic import write_bytes
from modeswitch.errors import ModelFileError
from modeswitch.typed_fields import is_whole

MODEL_FORMAT = "modeswitch-intent"
MODEL_FORMAT_VERSION = 1
_META_KEY = "modeswitch_intent"
_MAX_HEADER = 100_000_000


def write_model_file(
    path: str | Path, tensors: dict[str, torch.Tensor], meta: dict[str, Any]
) -> None:
    """Write tensors and the metadata JSON atomically."""
    meta = {"format": MODEL_FORMAT, "format_version": MODEL_FORMAT_VERSION, **meta}
    tensors = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    # The tensor bytes do not depend on the header, so their checksum can go into it.
    unsigned = save_safetensors(tensors, metadata={_META_KEY: json.dumps(meta)})
    meta["weights_sha256"] = hashlib.sha256(_payload(unsigned)).hexdigest()
    blob = save_safetensors(tensors, metadata={_META_KEY: json.dumps(meta)})
    write_bytes(path, blob)


def _payload(blob: bytes) -> bytes:
    (header_len,) = struct.unpack("<Q", blob[:8])
    return blob[8 + header_len :]


def read_model_file(path: str | Path) -> tuple[dict[str, torch.Tensor], dict[str, Any]]:
    """Read (tensors, metadata) from a model file; ModelFileError for anything unexpected."""
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"{path}: no such model file")
    data = path.read_bytes()
    meta = _read_meta(path, data)
    expected = meta.get("weights_sha256")  # absent in files written before it was recorded
    if expected is not None and hashlib.sha256(_payload(data)).hexdigest() != expected:
        raise ModelFileError(
            f"{path}: the weights do not match their checksum (weights_sha256): the file is corrupt"
        )
    try:
        tensors = load_safetensors(data)
    except Exception as exc:  # safetensors raises its own error types for corrupt payloads
        raise ModelFileError(
            f"{path}: the weights cannot be read (truncated or corrupt: {exc})"
        ) from None
    return tensors, meta


def _read_meta(path: Path, data: bytes) -> dict[str, Any]:
    if len(data) < 8:
        raise ModelFileError(f"{path}: {len(data)} bytes; too short for a model file (truncated?)")
    (header_len,) = struct.unpack("<Q", data[:8])
    if header_len > min(len(data) - 8, _MAX_HEADER):
        raise ModelFileError(
            f"{path}: not a modeswitch intent model (no valid safetensors "
            "header; truncated or foreign file)"
        )
    try:
        header = json.loads(data[8 : 8 + header_len])
        meta = json.loads(header["__metadata__"][_META_KEY])
    except (UnicodeDecodeError, json.JSONDecodeError, KeyError, TypeError) as exc:
        raise ModelFileError(
            f"{path}: the model description is missing or not valid JSON "
            f"({exc.__class__.__name__}: {exc})"
        ) from None
    if not isinstance(meta, dict) or meta.get("format") != MODEL_FORMAT:
        raise ModelFileError(
            f"{path}: field 'format' must be {MODEL_FORMAT!r}; this is not an intent model"
        )
    version = meta.get("format_version")
    if not is_whole(version) or version < 1:
        raise ModelFileError(f"{path}: field 'format_version' {version!r} is not valid")
    if version > MODEL_FORMAT_VERSION:
        raise ModelFileError(
            f"{path}: format version {version} is newer than this modeswitch "
            f"reads ({MODEL_FORMAT_VERSION}); upgrade modeswitch"
        )
    return meta


def require(meta: dict[str, Any], key: str, kind: type | tuple[type, ...], path: str | Path) -> Any:
    """meta[key], which must exist and be of ``kind``."""
    if key not in meta:
        raise ModelFileError(f"{path}: field {key!r} is missing from the model description")
    if not isinstance(meta[key], kind):
        raise ModelFileError(
            f"{path}: field {key!r} has the wrong type ({type(meta[key]).__name__})"
        )
    return meta[key]


def float_vector(meta: dict[str, Any], key: str, size: int, path: str | Path) -> np.ndarray:
    values = require(meta, key, list, path)
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise ModelFileError(f"{path}: field {key!r} must be a list of numbers") from None
    if arr.shape != (size,) or not np.all(np.isfinite(arr)):
        raise ModelFileError(
            f"{path}: field {key!r} must hold {size} finite numbers, got shape {arr.shape}"
        )
    return arr


def check_state_dict(
    path: str | Path, tensors: dict[str, torch.Tensor], expected: dict[str, torch.Tensor]
) -> None:
    """The file's tensors must be exactly the network's: same names, shapes, float32, finite."""
    missing = sorted(set(expected) - set(tensors))
    extra = sorted(set(tensors) - set(expected))
    if missing or extra:
        raise ModelFileError(
            f"{path}: the weights do not match the architecture "
            f"(missing {missing}, unexpected {extra})"
        )
    for name, ref in expected.items():
        got = tensors[name]
        if tuple(got.shape) != tuple(ref.shape):
            raise ModelFileError(
                f"{path}: weight {name!r} has shape {tuple(got.shape)}, the "
                f"architecture needs {tuple(ref.shape)}"
            )
        if got.dtype != torch.float32:
            raise ModelFileError(f"{path}: weight {name!r} has dtype {got.dtype}, expected float32")
        if not bool(torch.isfinite(got).all()):
            raise ModelFileError(f"{path}: weight {name!r} holds NaN or infinite values")
