"""A run's files and their provenance: what ``fit`` gave, written as plain files.

    write_results(directory, config, result, rows, seeds, run_metadata(...))

writes ``results.npz`` (arrays ``[seed, ...]``), ``params.npz`` (final weights, one
array per layer) and ``run.json`` (config, seeds, versions, devices, machine), each
atomically (``carryjax.io``).
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import os
import platform
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import jax
import numpy as np
from flax import traverse_util

from carryjax import config, io

if TYPE_CHECKING:  # the annotation only: fit does not need results, nor results fit
    from carryjax.fit import FitResult

VERSIONS = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "carryjax")


def versions(names: Sequence[str] = VERSIONS) -> dict[str, str]:
    """The Python version and each installed package's ("not installed" if absent)."""
    out = {"python": platform.python_version()}
    for name in names:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def cpu_model() -> str:
    """The CPU's model name (Linux), else what ``platform`` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    """The CPU model, the core count and the platform string."""
    return {"cpu": cpu_model(), "cores": os.cpu_count(), "platform": platform.platform()}


def run_metadata(
    cfg: config.TrainConfig, seeds: Sequence[int], overrides: Any, devices: list[str]
) -> dict[str, Any]:
    """What a run.json records so the run can be rerun: config, seeds, versions, devices."""
    return {
        "config": dataclasses.asdict(cfg),
        "overrides": overrides,
        "seeds": list(seeds),
        "versions": versions(),
        "devices": devices,
        "processes": jax.process_count(),
        "machine": machine(),
    }


def write_results(
    directory: Path,
    cfg: config.TrainConfig,
    result: FitResult,
    rows: slice,
    seeds: Sequence[int],
    meta: dict,
) -> None:
    """Runs ``rows`` of a ``FitResult``, all of one config, as plain files in ``directory``:
    results.npz (arrays ``[seed, ...]``), params.npz (final weights) and run.json."""
    n_episodes = cfg.total_episodes
    arrays: dict[str, np.ndarray] = {"seeds": np.asarray(seeds)}
    for k, v in result.metrics.items():
        arrays[f"metrics_{k}"] = v[rows, :n_episodes]
    for k, v in result.evals.items():
        arrays[f"eval_{k}"] = v[rows]
    for k, v in result.final.items():
        arrays[f"final_{k}"] = v[rows]
    for k in ("all_starts_success", "failed_episode", "finished_at", "env_steps", "updates"):
        arrays[k] = getattr(result, k)[rows]
    io.atomic_savez(directory / "results.npz", arrays)
    flat = traverse_util.flatten_dict(result.params, sep="/")
    io.atomic_savez(directory / "params.npz", {k: v[rows] for k, v in flat.items()})
    io.atomic_write_json(directory / "run.json", meta)
