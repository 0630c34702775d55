"""JAX's persistent compilation cache, in a folder of the project.

    cache.enable()   # before the first compile: .cache/jax under the working directory

A program compiled once (by a sweep, ``make quick``, the training CLI or the tests) is
loaded from the cache the next time instead of compiled again, and a loaded program is
the same executable, so results are the same bits. ``JAX_COMPILATION_CACHE_DIR`` picks
another folder; delete the folder (``make clean`` does) to start cold.
"""

from __future__ import annotations

import os
from pathlib import Path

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
