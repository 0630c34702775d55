"""Facts about the machine the benchmark runs on: CPU, memory, versions, peak memory."""

from __future__ import annotations

import os
import platform
import resource
import subprocess
from pathlib import Path
from typing import Any

import jax
import numpy as np

from carryjax.run import results

CORE_PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "numpy")
PEER_PACKAGES = ("rejax", "gymnax", "distrax", "gymnasium", "stable-baselines3", "torch")


def peak_rss_mib() -> float:
    """Peak resident memory of this process so far, MiB.

    Linux's ``VmHWM``, which starts afresh at ``exec``; ``getrusage``'s ``ru_maxrss``
    does not (a child started by ``subprocess`` inherits the high-water mark of the
    parent it was forked from), so it serves only where ``/proc`` is missing.
    """
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux


def load_average() -> list[float]:
    """1, 5 and 15 minute load averages (empty where the OS has none)."""
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else []


def _memory_gib() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                return int(line.split()[1]) / 2**20
    except OSError:
        pass
    return float("nan")


def _git_commit() -> str:
    try:
        root = Path(__file__).resolve().parents[2]
        return subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            timeout=10,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return ""


def _numpy_blas() -> str:
    try:
        return np.show_config(mode="dicts")["Build Dependencies"]["blas"]["name"]
    except (KeyError, TypeError):
        return ""


def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, Python, package versions, JAX devices, git commit."""
    return {
        "cpu_model": results.cpu_model(),
        "cpu_id": results.cpu_id(),  # a rate here is reused on this CPU only
        "cores": os.cpu_count(),
        "memory_gib": round(_memory_gib(), 1),
        "python": platform.python_version(),
        "platform": platform.platform(),
        "numpy_blas": _numpy_blas(),
        "jax_devices": [str(d) for d in jax.devices()],
        "versions": results.versions(CORE_PACKAGES),
        "git_commit": _git_commit(),
        # Other programs on the machine slow every number down: say how busy it was.
        "load_average_at_start": load_average(),
    }
