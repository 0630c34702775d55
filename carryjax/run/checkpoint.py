"""Checkpoints of a lockstep fit: every leaf of the stacked ``TrainState``, plus the
host's own numbers (chunk, elapsed seconds, evaluations so far), in one ``.npz`` file.

A checkpoint carries the fingerprint of the configs and seeds it was written for; a
file that is truncated, corrupt or another fit's raises ``io.CorruptFileError`` naming
it, instead of being resumed from.
"""

from __future__ import annotations

import dataclasses
import hashlib
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np
from jax.experimental import multihost_utils

from carryjax.learn import config
from carryjax.learn.train import TrainState
from carryjax.run import io


def to_host(x: jax.Array) -> np.ndarray:
    """A global array as one numpy array on every process (gathered across hosts)."""
    if isinstance(x, jax.Array) and jax.process_count() > 1 and not x.is_fully_addressable:
        return np.asarray(multihost_utils.process_allgather(x, tiled=True))
    return np.asarray(x)


def _checkpoint_arrays(state: TrainState, host: dict) -> dict[str, np.ndarray]:
    leaves = jax.tree.leaves(state)
    arrays = {f"leaf_{i:04d}": to_host(x) for i, x in enumerate(leaves)}
    for name, value in host.items():
        arrays[f"host_{name}"] = np.asarray(value)
    return arrays


def save_checkpoint(path: Path, state: TrainState, host: dict, fingerprint: str) -> None:
    """Write the whole lockstep state atomically: a temp file, fsync, then rename."""
    arrays = _checkpoint_arrays(state, host)  # every process gathers (a collective) ...
    arrays["fingerprint"] = np.asarray(fingerprint)
    if jax.process_index() == 0:  # ... and one writes
        io.atomic_savez(path, arrays)


def read_checkpoint(path: Path, fingerprint: str) -> dict[str, np.ndarray]:
    """Every array of a checkpoint, after checking it is whole and is this fit's.

    Raises:
      io.CorruptFileError: the file is truncated or corrupt, or belongs to another config
        or seed set (naming the file).
    """
    arrays = io.load_npz(path)
    if str(arrays.get("fingerprint")) != fingerprint:
        raise io.CorruptFileError(
            f"{path}: checkpoint belongs to another config or seed set (or an older carryjax)"
        )
    return arrays


def restore_checkpoint(
    path: Path, arrays: dict[str, np.ndarray], like: TrainState
) -> tuple[TrainState, dict]:
    """The state in ``arrays`` (from ``read_checkpoint``) in the structure of ``like``."""
    leaves, treedef = jax.tree.flatten(like)
    try:
        loaded = [arrays[f"leaf_{i:04d}"] for i in range(len(leaves))]
    except KeyError as err:
        raise io.CorruptFileError(f"{path}: checkpoint is missing {err.args[0]}") from None
    for i, (a, b) in enumerate(zip(loaded, leaves, strict=True)):
        if a.shape != b.shape or a.dtype != b.dtype:
            raise io.CorruptFileError(f"{path}: leaf {i} has shape {a.shape}, expected {b.shape}")
    host = {k[len("host_") :]: v for k, v in arrays.items() if k.startswith("host_")}
    return jax.tree.unflatten(treedef, loaded), host


def load_checkpoint(path: Path, like: TrainState, fingerprint: str) -> tuple[TrainState, dict]:
    """``read_checkpoint`` then ``restore_checkpoint``: a checkpoint into ``like``'s structure.

    Raises:
      io.CorruptFileError: the file is truncated, corrupt or from another config.
    """
    return restore_checkpoint(path, read_checkpoint(path, fingerprint), like)


def fingerprint_of(configs: Sequence[config.TrainConfig], seeds: Sequence[int]) -> str:
    """A hash of the runs' configs (every field, ``dataclasses.asdict``) and seeds: a
    checkpoint or result is of these runs."""
    text = repr([dataclasses.asdict(c) for c in configs]) + repr(list(seeds))
    return hashlib.sha256(text.encode()).hexdigest()
