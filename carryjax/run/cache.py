"""JAX's persistent compilation cache, the lowered programs and kept inputs, in a project folder.

    cache.enable()   # before the first compile: .cache/jax under the working directory
    step = cache.compiled(jitted, (states, specs, n), key="...")   # lowered once, ever
    specs = cache.kept("...", make_specs)   # a host-side result computed once, ever
    with cache.CompileTime() as compiling:  # what JAX spent compiling in the block
        ...

A program compiled once (by a sweep, ``make quick``, the training CLI or the tests) is
loaded from the cache the next time instead of compiled again, and a loaded program is
the same executable, so results are the same bits. ``JAX_COMPILATION_CACHE_DIR`` picks
another folder; delete the folder (``make clean`` does) to start cold.

XLA's cache skips the compile but not the lowering (tracing the training step into
StableHLO, about 2 s a chunk program on one CPU core, in Python). ``compiled`` keeps the
lowered program too (a fit's chunk, init, evaluation and all-starts programs), its
``jax.export`` serialization with its output's structure under ``lowered/`` in the folder,
named by a digest of everything the lowering depends on: carryjax's source, the JAX
version and settings, the caller's key and the arguments' shapes, types and shardings.
Whenever the cache is on, a program runs from its exported form, the first time as every
time after, so a cold and a warm run step the same executable. ``kept`` does the same for
a host-side result that costs many small programs to compute (a fit's run inputs: V* and
the optimal paths of each config), under ``kept/``, named the same way.

Both keep Python objects with ``pickle`` (a lowered program's output structure, a kept
result), read back only from this folder, which holds XLA's compiled executables too:
whoever can write into it can already change what runs.
"""

from __future__ import annotations

import functools
import hashlib
import os
import pickle
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax

from carryjax.run import io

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


def _folder() -> Path | None:
    """The cache folder, or None when the cache is off or the run spans processes (each
    would write the same file)."""
    folder = jax.config.jax_compilation_cache_dir
    if not folder or jax.process_count() > 1:
        return None
    return Path(folder)


def _name(*parts: Any) -> str:
    """A file name for what ``parts`` decide, with carryjax's source and JAX's settings."""
    return hashlib.sha256(repr((_source_digest(), _settings(), *parts)).encode()).hexdigest()


def compiled(jitted: Callable, args: tuple, key: str, donate: bool = True) -> Callable:
    """``jitted`` lowered and compiled for ``args``, donating ``args[0]`` (with ``donate``:
    a chunk, states in and states out). From its exported form under the cache folder
    when the cache is on (``enable``) in a single process; lowered directly otherwise.

    Args:
      key: what else decides ``jitted``'s program (its config, its tiles): the same key
        and arguments must mean the same program.
    """
    folder = _folder()
    if folder is None:
        return jitted.lower(*args).compile()
    leaves, treedef = jax.tree.flatten(args)
    donated = tuple(range(jax.tree.structure(args[0]).num_leaves)) if donate else ()
    avals = [(x.shape, str(x.dtype), str(getattr(x, "sharding", None))) for x in leaves]
    path = folder / "lowered" / f"{_name(key, str(treedef), avals, donated)}.jaxexport"
    if path.is_file():
        data, out_def = pickle.loads(path.read_bytes())
        exported = jax.export.deserialize(bytearray(data))
    else:
        out_defs = []

        def flat(*xs):
            out = jitted(*jax.tree.unflatten(treedef, xs))
            out_defs.append(jax.tree.structure(out))
            return jax.tree.leaves(out)

        exported = jax.export.export(jax.jit(flat, donate_argnums=donated))(*leaves)
        out_def = out_defs[0]
        path.parent.mkdir(parents=True, exist_ok=True)
        io.atomic_write_bytes(path, pickle.dumps((bytes(exported.serialize()), out_def)))

    def run(*xs):  # named as ``jitted``, as its compiles and profiles are
        return exported.call(*xs)

    run.__name__ = run.__qualname__ = getattr(jitted, "__name__", "program")
    program = jax.jit(run, donate_argnums=donated).lower(*leaves).compile()

    def call(*xs):
        return jax.tree.unflatten(out_def, program(*jax.tree.leaves(xs)))

    return call


def kept(key: str, make: Callable[[], Any]) -> Any:
    """``make()``, a host-side result (numpy leaves), computed once, ever, when the cache
    is on in a single process: kept under ``kept/`` by ``key`` (which must name all it
    depends on besides carryjax's source and JAX's settings) and read back the next
    time, the same bits. ``make()`` itself otherwise."""
    folder = _folder()
    if folder is None:
        return make()
    path = folder / "kept" / f"{_name(key)}.pkl"
    if path.is_file():
        return pickle.loads(path.read_bytes())
    value = make()
    path.parent.mkdir(parents=True, exist_ok=True)
    io.atomic_write_bytes(path, pickle.dumps(value))
    return value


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
