"""Atomic result files: write to a temporary file beside the target, fsync, then rename.

A reader therefore sees either the old file or the new one, never half of one; a file
that is truncated or corrupt anyway (a copy cut short, a full disk) is named in a
``CorruptFileError`` instead of being loaded silently. Arrays are ``.npz`` loaded with
``allow_pickle=False``; everything else is JSON.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import zipfile
from io import BytesIO
from pathlib import Path
from typing import Any

import numpy as np


class CorruptFileError(RuntimeError):
    """A results or checkpoint file exists but cannot be read back whole."""


def _atomic_write(path: Path | str, write) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        # mkstemp makes the file owner-only; give it the permissions open() would.
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def remove_stale_temps(directory: Path | str) -> list[Path]:
    """Delete the temporary files (``.<name>.*.tmp``) that writers killed mid-write left
    under ``directory``; no reader ever opens one. Call it only while nothing writes there.

    Returns:
      The paths removed.
    """
    stale = [p for p in Path(directory).rglob(".*.tmp") if p.is_file()]
    for p in stale:
        p.unlink(missing_ok=True)
    return stale


def atomic_savez(path: Path | str, arrays: dict[str, Any]) -> None:
    """``np.savez`` of ``arrays`` to ``path``, atomically."""
    _atomic_write(path, lambda f: np.savez(f, **{k: np.asarray(v) for k, v in arrays.items()}))


def atomic_write_bytes(path: Path | str, data: bytes) -> None:
    _atomic_write(path, lambda f: f.write(data))


def atomic_write_figure(out: Path | str, name: str, fig: Any, dpi: int) -> None:
    """A matplotlib figure as ``out/name.png`` and ``out/name.pdf``, each written whole;
    the pdf without a creation date, so the same figure gives the same bytes."""
    for ext in ("png", "pdf"):
        buffer = BytesIO()
        metadata = {"CreationDate": None} if ext == "pdf" else {}
        fig.savefig(buffer, format=ext, dpi=dpi, bbox_inches="tight", metadata=metadata)
        atomic_write_bytes(Path(out) / f"{name}.{ext}", buffer.getvalue())


def atomic_write_json(path: Path | str, obj: Any) -> None:
    text = json.dumps(obj, indent=2, sort_keys=True, default=_json_default) + "\n"
    atomic_write_bytes(path, text.encode())


def _json_default(obj: Any) -> Any:
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    raise TypeError(f"cannot write {type(obj).__name__} as JSON")


def load_npz(path: Path | str) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file, fully read; a damaged file raises ``CorruptFileError``."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as data:
            return {k: data[k] for k in data.files}
    except (zipfile.BadZipFile, EOFError, ValueError, OSError, KeyError) as err:
        if isinstance(err, FileNotFoundError):
            raise
        raise CorruptFileError(f"{path}: truncated or corrupt ({err})") from None


def file_sha256(path: Path | str) -> str:
    """The SHA-256 of a file's bytes, hex (a plan file's, which a sweep records)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


def load_json(path: Path | str) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise CorruptFileError(f"{path}: truncated or corrupt JSON ({err})") from None
