"""Compiled programs kept on disk, in a folder of the project.

    cache.enable()   # before the first compile: .cache/jax under the working directory
    run = cache.compiled(jax.jit(f), x, y, what=("f", shape), devices=devices)

``enable`` turns on JAX's persistent compilation cache, so a program compiled once (by a
sweep, ``make quick``, the training CLI or the tests) is loaded the next time instead of
compiled again. That cache still lowers (traces) the program first, seconds for a
training chunk; ``compiled`` skips that too: it keeps the whole executable under
``executables/`` in the same folder, keyed by everything that fixes it (see
``executable_key``), and loads it without tracing. A loaded program is the same
executable, so results are the same bits. ``JAX_COMPILATION_CACHE_DIR`` picks another
folder; delete the folder (``make clean`` does) to start cold.
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import os
import pickle
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
from jax.experimental import serialize_executable

from carryjax import io

DEFAULT = Path(".cache") / "jax"
EXECUTABLES = "executables"  # subfolder of the cache folder that ``compiled`` keeps
_MAGIC = b"carryjax-executable-1\n"  # first line of every stored executable
# Packages whose code goes into a compiled program besides carryjax's own.
_PACKAGES = ("jax", "jaxlib", "flax", "chex", "numpy")
# JAX settings that change what a traced program computes.
_SETTINGS = (
    "jax_enable_x64",
    "jax_default_matmul_precision",
    "jax_default_prng_impl",
    "jax_threefry_partitionable",
    "jax_numpy_dtype_promotion",
    "jax_numpy_rank_promotion",
)
_state: dict[str, Path] = {}  # "folder": the folder ``enable`` set


def enable(path: Path | str | None = None) -> Path:
    """Cache every compiled program, however small or quick to compile, under ``path``
    (default: ``$JAX_COMPILATION_CACHE_DIR``, else ``.cache/jax`` in the working directory),
    and let ``compiled`` keep executables there.

    Returns:
      The cache folder, created if needed.
    """
    folder = Path(path or os.environ.get("JAX_COMPILATION_CACHE_DIR") or DEFAULT).resolve()
    folder.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(folder))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
    jax.config.update("jax_persistent_cache_min_entry_size_bytes", -1)
    _state["folder"] = folder
    return folder


def disable() -> None:
    """Stop keeping executables (``compiled`` then lowers and compiles every time)."""
    _state.pop("folder", None)


def compiled(
    jitted: Any, *args: Any, what: Any, devices: Sequence[jax.Device]
) -> jax.stages.Compiled:
    """``jitted.lower(*args).compile()``, loaded from the cache folder when that same
    program was compiled before (without ``enable``, or under ``jax.distributed``:
    always compiled).

    Args:
      jitted: a ``jax.jit`` function.
      args: its arguments (arrays, or ``jax.ShapeDtypeStruct`` with shardings).
      what: everything the program closes over that its arguments do not show (a
        program's name, its static shape, ...): part of the key, with ``repr``.
      devices: the devices the program runs on, in its mesh's order.

    A stored executable that cannot be read back whole is named in a one-line warning
    and compiled again (and stored over).
    """
    folder = _state.get("folder")
    if folder is None or jax.process_count() > 1:  # each process loads only its devices
        return _compile(jitted, args)
    key = executable_key(what, args, devices)
    path = folder / EXECUTABLES / f"{key}.bin"
    if path.is_file():
        try:
            return _load(path, key, devices)
        except Exception as err:  # any damage: the program is compiled again below
            print(f"warning: {path}: unreadable ({_short(err)}); compiling again", file=sys.stderr)
    program = _compile(jitted, args)
    try:
        io.atomic_write_bytes(path, _serialised(key, program))
    except Exception as err:  # a program that cannot be stored still runs
        print(f"warning: {path}: not stored ({_short(err)})", file=sys.stderr)
    return program


def _compile(jitted: Any, args: tuple) -> jax.stages.Compiled:
    return jitted.lower(*args).compile()


def executable_key(what: Any, args: Any, devices: Sequence[jax.Device]) -> str:
    """The hex digest that names a stored executable: ``what``, the arguments' tree,
    shapes, dtypes and shardings, the devices (ids, kinds, in order), the process
    count, the versions of JAX and the packages traced into the program, ``XLA_FLAGS``
    and the JAX settings that change a program, and the source of the carryjax package.
    A change to any of them gives another key, so a stale executable is never used."""
    leaves, tree = jax.tree.flatten(args)
    parts = (
        _MAGIC,
        repr(what),
        str(tree),
        [_leaf(x) for x in leaves],
        [(d.id, d.platform, d.device_kind, d.process_index) for d in devices],
        (jax.process_count(), jax.process_index()),
        _environment(),
        source_digest(),
    )
    return hashlib.sha256(repr(parts).encode()).hexdigest()


@functools.cache
def source_digest() -> str:
    """sha256 of every ``.py`` file of the carryjax package, with its relative path."""
    root = Path(__file__).resolve().parent
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()


def _environment() -> tuple:
    versions = tuple(importlib.metadata.version(p) for p in _PACKAGES)
    settings = tuple(repr(getattr(jax.config, s, None)) for s in _SETTINGS)
    client = jax.devices()[0].client
    return versions, settings, os.environ.get("XLA_FLAGS", ""), client.platform_version


def _leaf(x: Any) -> tuple:
    sharding = getattr(x, "sharding", None)
    mesh = getattr(sharding, "mesh", None)
    ids = [d.id for d in mesh.devices.flat] if mesh is not None else None
    weak = bool(getattr(getattr(x, "aval", None), "weak_type", False))
    return tuple(x.shape), str(x.dtype), weak, repr(sharding), ids


def _serialised(key: str, program: jax.stages.Compiled) -> bytes:
    body = pickle.dumps((key, *serialize_executable.serialize(program)))
    return _MAGIC + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def _load(path: Path, key: str, devices: Sequence[jax.Device]) -> jax.stages.Compiled:
    data = path.read_bytes()
    n = len(_MAGIC)  # the header line, then the body's sha256 and a newline
    head, digest, body = data[:n], data[n : n + 64], data[n + 65 :]
    if head != _MAGIC or hashlib.sha256(body).hexdigest().encode() != digest:
        raise ValueError("checksum does not match")
    # Only files this module wrote are read: the folder is the project's own.
    stored_key, payload, in_tree, out_tree = pickle.loads(body)
    if stored_key != key:
        raise ValueError("stored under another key")
    return serialize_executable.deserialize_and_load(
        payload, in_tree, out_tree, execution_devices=list(devices)
    )


def _short(err: Exception) -> str:
    text = str(err).splitlines()[0] if str(err) else ""
    return f"{type(err).__name__}: {text[:120]}" if text else type(err).__name__
