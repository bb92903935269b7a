"""Atomic file output: write to a temporary file beside the target, then rename.

A reader (or a crashed run) never sees a half-written file.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import tempfile
import zipfile
import zlib
from collections.abc import Iterator
from pathlib import Path
from typing import IO, Any

import numpy as np


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_path(target: str | Path, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path in the target's folder; rename it onto the target on success."""
    target = Path(target)
    target.parent.mkdir(parents=True, exist_ok=True)
    try:
        fd, tmp = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=f".tmp{suffix}", dir=target.parent
        )
    except OSError as exc:  # name the file the user asked for, not the temporary one
        raise OSError(exc.errno, exc.strerror, str(target)) from None
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.chmod(tmp_path, 0o666 & ~_umask())
        _fsync(tmp_path)
        os.replace(tmp_path, target)
        _fsync_folder(target.parent)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def _fsync(path: Path) -> None:
    """Flush a file to the disk, so that the rename never exposes an empty file after a crash."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_folder(folder: Path) -> None:
    """Make a rename durable; a file system that cannot sync folders is left as it is."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def temporary_folder_beside(target: Path) -> Path:
    """A new empty folder next to ``target``, to be renamed onto it once complete; created with
    the permissions of any other folder (``mkdtemp`` alone makes it private, 0700)."""
    target.parent.mkdir(parents=True, exist_ok=True)
    folder = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
    os.chmod(folder, 0o777 & ~_umask())
    return folder


class Scratch:
    """A folder for a computation's intermediate files: ``folder`` (the caller's: made when
    missing, never removed here) or, when None, a new temporary one that ``remove`` deletes
    (what a job still running writes into it after that stays on disk)."""

    def __init__(self, folder: Path | None, prefix: str) -> None:
        self._own = None
        if folder is None:
            self._own = tempfile.TemporaryDirectory(prefix=prefix, ignore_cleanup_errors=True)
            folder = Path(self._own.name)
        folder.mkdir(parents=True, exist_ok=True)
        self.path = folder

    def remove(self) -> None:
        if self._own is not None:
            self._own.cleanup()


@contextlib.contextmanager
def atomic_open(target: str | Path, mode: str = "w") -> Iterator[IO[Any]]:
    """Open a temporary file for writing; it replaces ``target`` only if the block succeeds."""
    with atomic_path(target) as tmp, open(tmp, mode) as handle:
        yield handle


def json_safe(obj: Any) -> Any:
    """``obj`` with NaN and infinities as None: JSON has no such numbers (``null`` it has)."""
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {key: json_safe(value) for key, value in obj.items()}
    if isinstance(obj, list | tuple):
        return [json_safe(value) for value in obj]
    return obj


def json_text(obj: Any, indent: int | None = 2) -> str:
    """Strict JSON text (no bare NaN), for files and for ``--json`` output alike."""
    return json.dumps(json_safe(obj), indent=indent, allow_nan=False)


def write_json(target: str | Path, obj: Any) -> None:
    text = json_text(obj)
    with atomic_open(target, "w") as handle:
        handle.write(text + "\n")


def write_bytes(target: str | Path, data: bytes) -> None:
    with atomic_open(target, "wb") as handle:
        handle.write(data)


def save_npz(target: str | Path, **arrays: np.ndarray) -> None:
    """Compressed NPZ written atomically; no object arrays allowed (loadable without pickle)."""
    for key, value in arrays.items():
        if np.asarray(value).dtype == object:
            raise TypeError(f"array {key!r} has dtype object; it could only be read with pickle")
    with atomic_path(target, suffix=".npz") as tmp, open(tmp, "wb") as handle:
        np.savez_compressed(handle, **arrays)


def load_npz(source: str | Path) -> dict[str, np.ndarray]:
    """Every array of an NPZ file (``save_npz``'s), read without unpickling. A missing or
    unreadable file raises OSError; a damaged or foreign one ValueError (or what zipfile
    raises for a damaged archive: BadZipFile, EOFError)."""
    with open(source, "rb") as handle:
        if not zipfile.is_zipfile(handle):
            # else numpy reads a .npy as one array, and any other file as a pickle it refuses
            raise ValueError("not an NPZ archive (a .npz file is a zip archive of arrays)")
        _check_member_sizes(handle)
    try:
        with np.load(source, allow_pickle=False) as npz:
            arrays = {key: npz[key] for key in npz.files}
    # a member compressed by an unknown method, encrypted, or whose data do not inflate
    except (zlib.error, NotImplementedError, RuntimeError) as exc:
        raise ValueError(f"a damaged member ({exc})") from None
    for key, value in arrays.items():
        if not isinstance(value, np.ndarray):  # numpy hands a member that is no .npy as bytes
            raise ValueError(f"member {key!r} is not a numpy array")
    return arrays


_HEADER_READERS = {
    (1, 0): np.lib.format.read_array_header_1_0,
    (2, 0): np.lib.format.read_array_header_2_0,
}


def _check_member_sizes(handle: IO[bytes]) -> None:
    """Each .npy member's header declares no more data than the member holds: numpy would
    allocate the declared size before it reads a byte."""
    with zipfile.ZipFile(handle) as archive:
        for info in archive.infolist():
            if not info.filename.endswith(".npy"):
                continue
            try:
                with archive.open(info) as member:
                    version = np.lib.format.read_magic(member)
                    read_header = _HEADER_READERS.get(version)
                    if read_header is None:
                        continue  # a newer header: numpy checks it
                    shape, _, dtype = read_header(member)
                    declared = math.prod(shape) * dtype.itemsize
                    header = member.tell()
            except (ValueError, OSError, EOFError, zlib.error, NotImplementedError, RuntimeError):
                continue  # not a .npy, or damaged: the read below says so
            if declared > info.file_size - header:
                raise ValueError(
                    f"member {info.filename!r} declares shape {shape} ({declared} bytes) but "
                    f"holds {info.file_size - header} bytes of data"
                )


def save_figure(fig: Any, target: str | Path, dpi: int = 120) -> None:
    """Save a matplotlib figure as PNG atomically."""
    with atomic_path(target, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=dpi, bbox_inches="tight", format="png")
