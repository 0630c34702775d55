"""Tests for ``carryjax.cache``: every compiled program lands in the project's folder, and a
stored executable is loaded only under its own key."""

from __future__ import annotations

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.experimental.compilation_cache import compilation_cache

from carryjax import cache


def test_enable__a_tiny_quick_program_is_written_to_the_folder(tmp_path, compile_cache):
    folder = tmp_path / "cache"
    try:
        assert cache.enable(folder) == folder.resolve()
        compilation_cache.reset_cache()
        jax.jit(lambda x: x * 3.0 + 1.0).lower(jnp.ones(7)).compile()
        assert any(folder.iterdir()), "the compiled program was not cached"
    finally:
        cache.enable(compile_cache)  # the session's cache again
        compilation_cache.reset_cache()


def test_enable__the_environment_variable_picks_the_folder(tmp_path, monkeypatch, compile_cache):
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "elsewhere"))
    try:
        assert cache.enable() == (tmp_path / "elsewhere").resolve()
    finally:
        cache.enable(compile_cache)
        compilation_cache.reset_cache()


# ------------------------------------------------------------- stored executables


@pytest.fixture
def executables(tmp_path, compile_cache, monkeypatch):
    """A fresh cache folder for ``cache.compiled``, and a list of the programs it
    compiled (the calls that lowered and compiled rather than loaded)."""
    lowered = []
    compile_ = cache._compile

    def counting(jitted, args):
        lowered.append(args)
        return compile_(jitted, args)

    monkeypatch.setattr(cache, "_compile", counting)
    folder = cache.enable(tmp_path / "cache")
    try:
        yield folder, lowered
    finally:
        cache.enable(compile_cache)
        compilation_cache.reset_cache()


def _affine(x):
    return x * 3.0 + jnp.sin(x)


def test_compiled__a_program_compiled_before_is_loaded_without_lowering(executables):
    folder, lowered = executables
    x, devices = jnp.linspace(0.0, 1.0, 7), jax.devices()[:1]
    first = cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    again = cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    assert len(lowered) == 1, "the stored executable was compiled again"
    assert len(list((folder / cache.EXECUTABLES).iterdir())) == 1
    np.testing.assert_array_equal(np.asarray(again(x)), np.asarray(first(x)))
    np.testing.assert_array_equal(np.asarray(again(x)), np.asarray(jax.jit(_affine)(x)))


def test_compiled__a_changed_key_compiles_again(executables, monkeypatch):
    _, lowered = executables
    x, devices = jnp.ones(7), jax.devices()[:1]
    cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    cache.compiled(jax.jit(_affine), x, what="affine, other static shape", devices=devices)
    cache.compiled(jax.jit(_affine), jnp.ones(8), what="affine", devices=devices)
    cache.compiled(jax.jit(_affine), x.astype(jnp.bfloat16), what="affine", devices=devices)
    on_other = jax.device_put(x, jax.devices()[1])
    cache.compiled(jax.jit(_affine), on_other, what="affine", devices=jax.devices()[1:2])
    monkeypatch.setattr(cache, "source_digest", lambda: "0" * 64)  # the package's code changed
    cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    monkeypatch.setenv(
        "XLA_FLAGS", os.environ.get("XLA_FLAGS", "") + " --xla_cpu_use_thunk_runtime"
    )
    cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    assert len(lowered) == 7


def test_compiled__a_damaged_entry_warns_in_one_line_and_compiles_again(executables, capsys):
    folder, lowered = executables
    x, devices = jnp.ones(7), jax.devices()[:1]
    cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    (entry,) = (folder / cache.EXECUTABLES).iterdir()
    data = bytearray(entry.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one flipped byte in the executable
    entry.write_bytes(bytes(data))
    capsys.readouterr()
    program = cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    err = capsys.readouterr().err
    assert len(lowered) == 2
    assert err.count("\n") == 1 and err.startswith("warning: ") and str(entry) in err
    np.testing.assert_array_equal(np.asarray(program(x)), np.asarray(jax.jit(_affine)(x)))
    entry.write_bytes(entry.read_bytes()[:100])  # cut short
    cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    assert len(lowered) == 3 and "unreadable" in capsys.readouterr().err
    cache.compiled(jax.jit(_affine), x, what="affine", devices=devices)
    assert len(lowered) == 3, "the entry compiled again was not stored over the damaged one"


def test_compiled__without_a_cache_folder_compiles_every_time(executables):
    _, lowered = executables
    cache.disable()
    x = jnp.ones(7)
    for _ in range(2):
        cache.compiled(jax.jit(_affine), x, what="affine", devices=jax.devices()[:1])
    assert len(lowered) == 2
