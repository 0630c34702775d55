"""The smoke sweep's results for the analysis tests, swept once per test session.

The smoke sweep (``sweeps/smoke.toml``) takes about a minute; the first module that asks
for it runs it, every later one gets a copy. Under pytest-xdist the worker processes
share one sweep (``shared``: the session's temporary folder): the first worker to take
the lock sweeps, the others wait for it, so the cores are not spent compiling the same
programs twice. Set ``CARRYJAX_SMOKE_RUNS`` to an existing smoke results directory to
skip the sweep while iterating locally (it is copied, never modified).
"""

import os
import shutil
import time
from pathlib import Path

from carryjax.run import io, sweep

FAILED_SEED, FAILED_EPISODE = 0, 3
_SWEPT: list[Path] = []  # the session's first smoke sweep, the source of every copy


WAIT_SECONDS = 900  # how long a worker waits for another's smoke sweep


def _sweep_into(out: Path) -> None:
    root = Path(__file__).resolve().parent.parent
    sweep.run_sweep(sweep.load_sweep(root / "sweeps" / "smoke.toml"), out, progress=False)


def _shared_sweep(shared: Path) -> Path:
    """The one smoke sweep of a session's worker processes, in ``shared/smoke-runs``:
    swept by the worker that creates the lock file, waited for by the others."""
    runs, done, failed = (shared / f"smoke-runs{x}" for x in ("", ".done", ".failed"))
    try:
        os.close(os.open(shared / "smoke-runs.lock", os.O_CREAT | os.O_EXCL | os.O_WRONLY))
    except FileExistsError:  # another worker sweeps: wait for its mark
        deadline = time.monotonic() + WAIT_SECONDS
        while not done.exists():
            if failed.exists():
                raise RuntimeError("the smoke sweep failed in another test worker") from None
            if time.monotonic() > deadline:
                raise TimeoutError(f"no smoke sweep in {shared} after {WAIT_SECONDS} s") from None
            time.sleep(0.5)
        return runs
    try:
        _sweep_into(runs)
    except BaseException:
        failed.touch()
        raise
    done.touch()
    return runs


def run_smoke_sweep(out: Path, shared: Path | None = None) -> Path:
    """Results of ``sweeps/smoke.toml`` under ``out``: a copy of $CARRYJAX_SMOKE_RUNS, of
    this process's first sweep, or of the workers' one sweep in ``shared``; else swept."""
    cached = os.environ.get("CARRYJAX_SMOKE_RUNS") or (_SWEPT[0] if _SWEPT else None)
    if cached is None and shared is not None:
        cached = _shared_sweep(shared)
        _SWEPT.append(cached)
    if cached:
        shutil.copytree(cached, out)
        return out
    _sweep_into(out)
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
