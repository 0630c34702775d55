"""JAX's persistent compilation cache, and the lowered chunk programs, in a project folder.

    cache.enable()   # before the first compile: .cache/jax under the working directory
    step = cache.compiled(jitted, (states, specs, n), key="...")   # lowered once, ever

A program compiled once (by a sweep, ``make quick``, the training CLI or the tests) is
loaded from the cache the next time instead of compiled again, and a loaded program is
the same executable, so results are the same bits. ``JAX_COMPILATION_CACHE_DIR`` picks
another folder; delete the folder (``make clean`` does) to start cold.

XLA's cache skips the compile but not the lowering (tracing the training step into
StableHLO, about 2 s a chunk program on one CPU core, in Python). ``compiled`` keeps the
lowered program too, as a ``jax.export`` file under ``lowered/`` in the same folder,
named by a digest of everything the lowering depends on: carryjax's source, the JAX
version and settings, the caller's key and the arguments' shapes, types and shardings.
Whenever the cache is on, a program runs from its exported form, the first time as every
time after, so a cold and a warm run step the same executable.
"""

from __future__ import annotations

import functools
import hashlib
import os
from collections.abc import Callable
from pathlib import Path

import jax

from carryjax import io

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


@functools.cache
def _source_digest() -> str:
    """A digest of every Python file of the package: any change lowers anew."""
    digest = hashlib.sha256(jax.__version__.encode())
    for path in sorted(Path(__file__).resolve().parent.rglob("*.py")):
        digest.update(path.as_posix().encode() + path.read_bytes())
    return digest.hexdigest()


def _settings() -> str:
    """JAX's settings that can change a lowering (not the cache's own)."""
    values = jax.config.values
    return repr(sorted((k, repr(v)) for k, v in values.items() if "cache" not in k))


def compiled(jitted: Callable, args: tuple, key: str) -> Callable:
    """``jitted`` lowered and compiled for ``args``: a program that donates ``args[0]``
    and returns a tree of its structure (a chunk: states in, states out). From its
    exported form under the cache folder when the cache is on (``enable``) in a single
    process; lowered directly otherwise.

    Args:
      key: what else decides ``jitted``'s program (its config, its tiles): the same key
        and arguments must mean the same program.
    """
    folder = jax.config.jax_compilation_cache_dir
    if not folder or jax.process_count() > 1:
        return jitted.lower(*args).compile()
    leaves, treedef = jax.tree.flatten(args)
    out_def = jax.tree.structure(args[0])
    donated = tuple(range(out_def.num_leaves))  # args[0]'s leaves come first
    avals = [(x.shape, str(x.dtype), str(getattr(x, "sharding", None))) for x in leaves]
    name = hashlib.sha256(
        repr((_source_digest(), _settings(), key, str(treedef), avals)).encode()
    ).hexdigest()
    path = Path(folder) / "lowered" / f"{name}.jaxexport"
    if path.is_file():
        exported = jax.export.deserialize(bytearray(path.read_bytes()))
    else:

        def flat(*xs):
            return jax.tree.leaves(jitted(*jax.tree.unflatten(treedef, xs)))

        exported = jax.export.export(jax.jit(flat, donate_argnums=donated))(*leaves)
        path.parent.mkdir(parents=True, exist_ok=True)
        io.atomic_write_bytes(path, bytes(exported.serialize()))

    def run(*xs):  # named as ``jitted``, as its compiles and profiles are
        return exported.call(*xs)

    run.__name__ = run.__qualname__ = getattr(jitted, "__name__", "program")
    program = jax.jit(run, donate_argnums=donated).lower(*leaves).compile()

    def call(*xs):
        return jax.tree.unflatten(out_def, program(*jax.tree.leaves(xs)))

    return call
