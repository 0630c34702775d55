"""The smoke sweep's results for the analysis tests, swept once per test session.

The smoke sweep (``sweeps/smoke.toml``) takes about a minute; the first module that asks
for it runs it, every later one gets a copy. Set ``CARRYJAX_SMOKE_RUNS`` to an existing
smoke results directory to skip the sweep while iterating locally (it is copied, never
modified).
"""

import os
import shutil
from pathlib import Path

from carryjax.run import io, sweep

FAILED_SEED, FAILED_EPISODE = 0, 3
_SWEPT: list[Path] = []  # the session's first smoke sweep, the source of every copy


def run_smoke_sweep(out: Path) -> Path:
    """Results of ``sweeps/smoke.toml`` under ``out`` (or a copy of $CARRYJAX_SMOKE_RUNS
    or of this session's first sweep)."""
    cached = os.environ.get("CARRYJAX_SMOKE_RUNS") or (_SWEPT[0] if _SWEPT else None)
    if cached:
        shutil.copytree(cached, out)
        return out
    root = Path(__file__).resolve().parent.parent
    sweep.run_sweep(sweep.load_sweep(root / "sweeps" / "smoke.toml"), out, progress=False)
    _SWEPT.append(out)
    return out


def mark_failed(runs: Path, ablation: str, label: str) -> str:
    """Mark the first seed of an arm as failed, as the trainer would; returns its key."""
    summary = io.load_json(runs / "sweep.json")
    key = next(a for a in summary["ablations"] if a["name"] == ablation)["arms"][label]
    path = runs / key / "results.npz"
    arrays = io.load_npz(path)
    arrays["failed_episode"] = arrays["failed_episode"].copy()
    arrays["failed_episode"][FAILED_SEED] = FAILED_EPISODE
    io.atomic_savez(path, arrays)
    return key
