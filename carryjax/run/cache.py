"""JAX's persistent compilation cache in a project folder, and the compile seconds of a block.

    cache.enable()   # before the first compile: .cache/jax under the working directory
    with cache.CompileTime() as compiling:  # what JAX spent compiling in the block
        ...

A program compiled once (by a sweep, ``make quick``, the training command or the tests)
is loaded from the cache the next time instead of compiled again, and a loaded program
is the same executable, so results are the same bits. ``JAX_COMPILATION_CACHE_DIR``
picks another folder; delete the folder (``make clean`` does) to start cold. The cache
skips XLA's compile, not the tracing and lowering in Python (about 2 s a chunk
program): measured side by side, keeping the lowered programs too saved less than 10%
of a warm ``make sweep`` (docs/performance.md), so carryjax does not.
"""

from __future__ import annotations

import os
import threading
from pathlib import Path
from typing import Any

import jax

DEFAULT = Path(".cache") / "jax"


def enable(path: Path | str | None = None) -> Path:
    """Cache every compiled program, however small or quick to compile, under ``path``
    (default: ``$JAX_COMPILATION_CACHE_DIR``, else ``.cache/jax`` in the working directory).

    Returns:
      The cache folder, created if needed.
    """
    folder = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or DEFAULT).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    return folder


# JAX's own timings of a program's lowering to StableHLO and its XLA compile (or load
# from the cache). Tracing is left out: a jitted call traced inside another's tracing
# reports its own time within the outer one's.
_COMPILE_EVENTS = frozenset(
    {
        "/jax/core/compile/jaxpr_to_mlir_module_duration",
        "/jax/core/compile/backend_compile_duration",
    }
)


class CompileTime:
    """The seconds JAX reports lowering and compiling (or loading) programs in this
    thread while the ``with`` block runs, in ``seconds``: the compiles of code that
    makes many small programs on the way, such as a fit's run inputs."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._thread: int | None = None

    def _listen(self, event: str, duration: float, **_: Any) -> None:
        if event in _COMPILE_EVENTS and threading.get_ident() == self._thread:
            self.seconds += duration

    def __enter__(self) -> CompileTime:
        self._thread = threading.get_ident()
        jax.monitoring.register_event_duration_secs_listener(self._listen)
        return self

    def __exit__(self, *exc: object) -> None:
        jax.monitoring.unregister_event_duration_listener(self._listen)
